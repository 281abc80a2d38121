"""Benchmark: the TLFSD encoding EM at real dataset sizes, chunked (default) vs one chunk.

For M successful demonstrations of a generated 3-mode obstacle task
(:func:`tlfsd_torch.tasks.scale_tasks.make_scale_task`, demos of about 200 points resampled to T = 100) the
encoding fits, in one batched call, ``fit_trajectory_gmm(sets, t, n_components="bic",
k_range=(1, 8), reg_covar=1e-4, points_per_demo=50)`` with sets = [all M successful demos, the
demos of each of the 3 true modes, the M/3 failed demos]. ``chunk_size="auto"`` (the default: the
chunked path above a few thousand rows per set) is compared with ``chunk_size=None`` (everything in
one batched evaluation).

Every (M, n, path) runs in its own subprocess with one torch thread and an address-space cap
(``--cap-gb``), so a memory blow-up is reported as "out of memory at the cap" instead of stopping
the machine; the one-chunk path is skipped above ``--batched-max``. Time is the wall time of the
fit alone; peak RSS is the child's high-water mark (``ru_maxrss``), the RSS before the fit (torch,
the task) is listed too. Where both paths ran, the largest difference of their fitted means and
log-likelihoods (relative to their scale) is reported: the two must agree to 1e-10.

    python benchmarks/bench_em_scale.py [--sizes 10 30 100 300 1000] [--dims 3 7] [--cap-gb 8]

Writes benchmarks/results/em_scale.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def child(M: int, n: int, chunk: str, cap_gb: float, out_npz: str) -> dict:
    """One fit in this process (under the memory cap); returns its measurements."""
    import resource

    cap = int(cap_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    import torch

    from tlfsd_torch.mixture import fit_trajectory_gmm
    from tlfsd_torch.preprocess import as_demo_set
    from tlfsd_torch.tasks.scale_tasks import make_scale_task

    torch.set_num_threads(1)
    task = make_scale_task(M, n, 3, seed=1)
    S = as_demo_set(task.successful, name="successful", n_points=100)
    F = as_demo_set(task.failed, name="failed", n_points=100)
    modes = [S[torch.as_tensor(np.flatnonzero(task.labels == j))] for j in range(task.n_modes)]
    sets = [S, *modes, F]
    t = torch.linspace(0, 1, 100, dtype=torch.float64)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res = {"M": M, "n": n, "chunk_size": chunk, "rows": [int(s.shape[0]) * 100 for s in sets]}
    t0 = time.perf_counter()
    try:
        p = fit_trajectory_gmm(sets, t, n_components="bic", k_range=(1, 8), reg_covar=1e-4, points_per_demo=50.0,
                               chunk_size=None if chunk == "none" else chunk)
    except (MemoryError, RuntimeError) as e:  # torch reports a failed allocation as RuntimeError
        res.update(status="out of memory at the cap", error=str(e).splitlines()[0][:160])
    else:
        res.update(status="ok", time_s=time.perf_counter() - t0, K=p.n_components().tolist(),
                   n_iter=p.n_iter.tolist())
        np.savez(out_npz, means=p.means.numpy(), ll=p.log_likelihood.numpy(), covariances=p.covariances.numpy())
    res["rss_before_fit_mb"] = rss_before
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


def run_one(M: int, n: int, chunk: str, args, npz: str) -> dict:
    """:func:`child` in a subprocess with one thread and a timeout."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, __file__, "--child", str(M), str(n), chunk, str(args.cap_gb), npz]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"M": M, "n": n, "chunk_size": chunk, "status": f"timeout after {args.timeout} s"}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode or not lines:
        tail = (out.stderr or out.stdout).strip().splitlines()[-1:] or [""]
        return {"M": M, "n": n, "chunk_size": chunk, "status": f"exit {out.returncode}", "error": tail[0][:160]}
    return json.loads(lines[-1])


def difference(a: str, b: str) -> float:
    """Largest difference of the fitted means, covariances and log-likelihoods, relative to their scale."""
    pa, pb = np.load(a), np.load(b)
    keys = ("means", "ll", "covariances")
    return max(float(np.abs(pa[k] - pb[k]).max() / max(np.abs(pb[k]).max(), 1.0)) for k in keys)


def row(r: dict) -> str:
    """One table cell: time and peak RSS, or the status."""
    if r.get("status") != "ok":
        return f"{r.get('status', '?'):>28s}"
    return f"{r['time_s']:8.2f} s {r['peak_rss_mb']:7.0f} MB ({r['rss_before_fit_mb']:5.0f})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100, 300, 1000])
    ap.add_argument("--dims", type=int, nargs="+", default=[3, 7])
    ap.add_argument("--cap-gb", type=float, default=8.0, help="address-space cap of every child (GiB)")
    ap.add_argument("--timeout", type=float, default=400.0, help="seconds per child")
    ap.add_argument("--batched-max", type=int, default=1000, help="largest M run with chunk_size=None")
    ap.add_argument("--out", default=str(HERE / "results" / "em_scale.json"))
    args = ap.parse_args()
    results = []
    print(f"fit_trajectory_gmm, 3 modes, T=100, sets [all, 3 modes, failed], 1 thread, cap {args.cap_gb} GiB")
    print("time, peak RSS (RSS before the fit)")
    print(f"{'n':>2s} {'M':>5s} | {'chunked (auto)':>28s} | {'one chunk (None)':>28s} | ratio | max diff")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.dims:
            for M in args.sizes:
                a, b = f"{tmp}/a{n}_{M}.npz", f"{tmp}/b{n}_{M}.npz"
                ra = run_one(M, n, "auto", args, a)
                rb = (run_one(M, n, "none", args, b) if M <= args.batched_max
                      else {"M": M, "n": n, "chunk_size": "none", "status": "skipped"})
                both = ra.get("status") == rb.get("status") == "ok"
                diff = difference(a, b) if both else None
                ratio = rb["time_s"] / ra["time_s"] if both else None
                results.append({"n": n, "M": M, "chunked": ra, "one_chunk": rb, "max_rel_diff": diff,
                                "speedup": ratio})
                tail = f"{ratio:5.1f} | {diff:.1e}" if both else "    - | -"
                print(f"{n:2d} {M:5d} | {row(ra)} | {row(rb)} | {tail}", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    import torch

    out.write_text(json.dumps({"setup": {"task": "make_scale_task(M, n, 3, seed=1)", "T": 100, "k_range": [1, 8],
                                         "reg_covar": 1e-4, "points_per_demo": 50.0, "cap_gb": args.cap_gb,
                                         "threads": 1, "torch": torch.__version__, "cpus": os.cpu_count()},
                               "results": results}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        M, n, chunk, cap, npz = sys.argv[2:7]
        print(json.dumps(child(int(M), int(n), chunk, float(cap), npz)))
    else:
        main()
