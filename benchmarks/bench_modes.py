"""Mode discovery at scale: time, agreement with the true modes, candidate count, memory.

For every number of successful demos ``M``, dimension ``n`` and number of true modes, a generated
scale task (``tlfsd_torch.tasks.scale_tasks``, demos of about 200 points, resampled by arc length
to ``T`` points as the model does) goes through ``discover_modes``. Columns:

- ``discover ms``: median wall time of ``discover_modes`` (distances, linkage, silhouettes);
- ``dist ms``: median wall time of the distance step alone;
- ``ARI``: adjusted Rand index of the discovered labels against the true modes;
- ``modes``, ``cand``: modes found, candidate groups to encode;
- ``dist MiB``, ``total MiB``: peak resident memory added by the distance step and by the whole
  ``discover_modes`` call, measured in a fresh process per ``(M, n)`` (Linux ``VmHWM`` after
  resetting it through ``/proc/self/clear_refs``), since a process's peak cannot be reset
  otherwise and the allocator keeps freed memory. Memory does not depend on the number of modes.

    OMP_NUM_THREADS=1 python benchmarks/bench_modes.py [--repeats 3] [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _timing import timeit  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from sklearn.metrics import adjusted_rand_score  # noqa: E402

from tlfsd_torch.preprocess import as_demo_set  # noqa: E402
from tlfsd_torch.tasks.scale_tasks import make_scale_task  # noqa: E402
from tlfsd_torch.tlfsd.discovery import discover_modes, pairwise_rms_distances  # noqa: E402

SIZES = (10, 30, 100, 300, 1000)
DIMS = (3, 7)
MODES = (2, 3)


def _status_kib(field: str) -> int:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def _peak_mib(fn) -> float:
    """Peak resident memory (MiB) that ``fn()`` adds to the current resident size."""
    Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current VmRSS
    base = _status_kib("VmRSS")
    fn()
    return (_status_kib("VmHWM") - base) / 1024.0


def memory_child(M: int, n: int, T: int, whole: int) -> None:
    """Run in a fresh process: print the peak (MiB) of the distance step (or of the whole call)."""
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    S = torch.randn(M, T, n, generator=g, dtype=torch.float64)
    discover_modes(S[:3])  # load scipy and warm torch up outside the measurement
    print(json.dumps(_peak_mib(lambda: discover_modes(S) if whole else pairwise_rms_distances(S))))


def measure_memory(M: int, n: int, T: int) -> dict:
    """Peak memory of one ``(M, n)`` case, each step in its own fresh process."""
    peaks = []
    for whole in (0, 1):  # separately: the allocator would otherwise reuse the first step's memory
        out = subprocess.run(
            [sys.executable, __file__, "--memory-child", str(M), str(n), str(T), str(whole)],
            capture_output=True, text=True, check=True,
        )
        peaks.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {"dist_mib": peaks[0], "total_mib": peaks[1]}


def run_case(M: int, n: int, k: int, T: int, repeats: int) -> dict:
    """Time and score discovery on one generated task."""
    task = make_scale_task(M, n, k, seed=1000 * M + 10 * n + k, scale=2.5)
    S = as_demo_set(task.successful, name="successful", n_points=T)
    part = discover_modes(S)
    return {
        "M": M, "n": n, "true_modes": k,
        "discover_ms": timeit(lambda: discover_modes(S), repeats, warmup=1),
        "dist_ms": timeit(lambda: pairwise_rms_distances(S), repeats, warmup=1),
        "ari": float(adjusted_rand_score(task.labels, part.labels.numpy())),
        "modes": part.n_modes, "candidates": len(part.candidates), "silhouette": part.score,
    }


def main() -> None:
    """Print the table (and write JSON when asked)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--points", type=int, default=100, help="T after resampling (the model's n_points)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="numbers M of successful demos")
    ap.add_argument("--dims", type=int, nargs="+", default=list(DIMS))
    ap.add_argument("--memory-child", nargs=4, type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child:
        memory_child(*args.memory_child)
        return
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    mem = {(M, n): measure_memory(M, n, args.points) for M in args.sizes for n in args.dims}
    rows = []
    head = f"{'M':>5} {'n':>2} {'true':>4} {'discover ms':>11} {'dist ms':>8} {'ARI':>5} {'modes':>5} " \
           f"{'cand':>4} {'silh':>5} {'dist MiB':>8} {'total MiB':>9}"
    print(head)
    for M in args.sizes:
        for n in args.dims:
            for k in MODES:
                r = run_case(M, n, k, args.points, args.repeats) | mem[(M, n)]
                rows.append(r)
                print(f"{M:>5} {n:>2} {k:>4} {r['discover_ms']:>11.1f} {r['dist_ms']:>8.1f} {r['ari']:>5.2f} "
                      f"{r['modes']:>5} {r['candidates']:>4} {r['silhouette']:>5.2f} {r['dist_mib']:>8.1f} "
                      f"{r['total_mib']:>9.1f}", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s in all; T = {args.points}, {args.threads} torch thread(s))")
    if args.json:
        args.json.write_text(json.dumps({"threads": args.threads, "points": args.points, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
