"""Benchmark: TLFSD fit and reproduction at real dataset sizes, with the mode-discovery checks.

For every (n, true modes, M) a generated obstacle task
(:func:`tlfsd_torch.tasks.scale_tasks.make_scale_task`: M successful demos around the box on
``modes`` sides, M // 3 failed ones straight through it, about 200 raw points each) is fitted with
``TLFSD(n_points=100).fit(S, F)``, then measured:

- ``fit``: wall time of the fit, and the child's peak RSS (``ru_maxrss``; the RSS before the fit,
  torch and the task, is listed too);
- ``repro``: one reproduction from the nominal start to the goal with no cached plan (the state right
  after a fit; reset with ``model.to(model.dtype)``), median of ``--repeats`` after one untimed call
  (the process's first solve pays one-time costs that do not depend on M); ``warm``: one
  reproduction from a new start once the plan is cached; ``1000 starts``: one batched call;
- ``modes``: ``len(model.modes_)``, the modes the model keeps (mode 0 is the whole set);
- ``ARI``: adjusted Rand index of ``model.mode_labels_`` (the discovered mode of each successful
  demo) against the true labels, ``n/a`` while the model has no ``mode_labels_``;
- ``clear``: the fraction of 100 random starts (``task.sample_starts``) whose reproduction to the goal
  stays out of the box (``not task.hits_box``).

Every case runs in its own subprocess with one thread (``OMP_NUM_THREADS=1``, ``MKL_NUM_THREADS=1``,
``torch.set_num_threads(1)``) under an address-space cap (``resource.setrlimit(RLIMIT_AS)``,
``--mem-gb``) and a timeout (``--timeout``), so that a blow-up is a row of the table, not a dead
machine. Goals (printed as pass/FAIL columns, ``-`` where a goal does not apply to the row):

- ``fit<20s`` and ``RSS<4GB``: M = 1000, n = 7;
- ``x/100<=12``: fit(M = 1000) / fit(M = 100) at the same n and modes;
- ``rep<=2x``: the cold reproduction within 2x of its M = 10 time (same n and modes);
- ``ARI>=.9`` and ``clear>=95%``: every row.

    .venv/bin/python benchmarks/bench_scale.py                  # M = 10 .. 1000, n = 3, 7, 2 and 3 modes
    .venv/bin/python benchmarks/bench_scale.py --quick          # M <= 100 only
    .venv/bin/python benchmarks/bench_scale.py --sizes 10 100 --dims 7 --modes 3 --timeout 120 --mem-gb 8

Writes ``benchmarks/results/scale.json`` (``--json``), with the git commit and the files that were
modified when it ran.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from _timing import timeit  # benchmarks/ is on sys.path when run as a script

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
QUICK_SIZES = [10, 30, 100]


# ----------------------------------------------------------------------------------------------- child


def _reproduction_times(model, task, repeats: int) -> dict:
    """Cold and warm single reproductions, and one call with 1000 starts (ms)."""
    import torch

    start = torch.as_tensor(task.start, dtype=model.dtype)
    goal = torch.as_tensor(task.goal, dtype=model.dtype)

    def cold():
        model.to(model.dtype)  # drops the cached plans and the typed view: the state right after fit()
        model.reproduce({0: start, -1: goal})

    cold()  # once untimed: the process's first solve pays one-time costs (lazy imports, allocator) of any M
    out = {"repro_cold_ms": timeit(cold, repeats, warmup=0)}
    others = torch.as_tensor(task.sample_starts(repeats, seed=7), dtype=model.dtype)
    it = iter(others)
    out["repro_warm_ms"] = timeit(lambda: model.reproduce({0: next(it), -1: goal}), repeats, warmup=0)
    many = torch.as_tensor(task.sample_starts(1000, seed=8), dtype=model.dtype)
    model.reproduce({0: many[:2], -1: goal})  # the batched path's plan, once
    out["starts_1000_ms"] = timeit(lambda: model.reproduce({0: many, -1: goal}), max(1, repeats), warmup=0)
    return out


def _quality(model, task) -> dict:
    """ARI of the discovered modes (or None) and the fraction of 100 random starts that clear the box."""
    import numpy as np
    import torch

    out: dict = {"n_modes_found": len(model.modes_) if hasattr(model, "modes_") else None, "ari": None}
    labels = getattr(model, "mode_labels_", None)
    if labels is not None:
        from sklearn.metrics import adjusted_rand_score

        pred = labels.cpu().numpy() if hasattr(labels, "cpu") else np.asarray(labels)
        out["ari"] = float(adjusted_rand_score(task.labels, pred))
        out["n_labels"] = int(len(np.unique(pred)))
    starts = torch.as_tensor(task.sample_starts(100, seed=9), dtype=model.dtype)
    X = model.reproduce({0: starts, -1: torch.as_tensor(task.goal, dtype=model.dtype)}).cpu().numpy()
    out["clear"] = float(np.mean([not task.hits_box(x) for x in X]))
    return out


def child(M: int, n: int, modes: int, mem_gb: float, repeats: int) -> dict:
    """One case in this process, under the memory cap; returns its measurements."""
    import resource

    cap = int(mem_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    import torch

    from tlfsd_torch import TLFSD
    from tlfsd_torch.tasks.scale_tasks import make_scale_task

    torch.set_num_threads(1)
    task = make_scale_task(M, n, modes, seed=1000 + 10 * n + modes)
    res = {"M": M, "N": len(task.failed), "n": n, "modes": modes}
    res["rss_before_fit_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    try:
        model = TLFSD(n_points=100).fit(task.successful, task.failed)
        res["fit_s"] = time.perf_counter() - t0
        res["peak_rss_fit_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        res.update(_reproduction_times(model, task, repeats))
        res.update(_quality(model, task))
    except (MemoryError, RuntimeError) as e:  # torch reports a failed allocation as RuntimeError
        res.update(status="out of memory at the cap" if "memory" in str(e).lower() or isinstance(e, MemoryError)
                   else "error", error=str(e).splitlines()[0][:200])
    else:
        res["status"] = "ok"
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return res


# ------------------------------------------------------------------------------------------------ parent


def run_one(M: int, n: int, modes: int, args) -> dict:
    """:func:`child` in a subprocess with one thread, a memory cap and a timeout."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, __file__, "--child", str(M), str(n), str(modes), str(args.mem_gb), str(args.repeats)]
    base = {"M": M, "n": n, "modes": modes}
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {**base, "status": f"timeout after {args.timeout:g} s"}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode or not lines:
        tail = (out.stderr or out.stdout).strip().splitlines()[-1:] or [""]
        return {**base, "status": f"exit {out.returncode}", "error": tail[0][:200]}
    return {**json.loads(lines[-1]), "case_wall_s": time.perf_counter() - t0}


def _verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("pass" if ok else "FAIL")


def goals(results: list[dict]) -> None:
    """Add the goal verdicts (True / False / None: not applicable or not measured) to every row."""
    ok = {(r["n"], r["modes"], r["M"]): r for r in results if r.get("status") == "ok"}
    for r in results:
        key, good = (r["n"], r["modes"]), r.get("status") == "ok"
        big = r["M"] == 1000 and r["n"] == 7
        g = {"fit<20s": (good and r["fit_s"] < 20.0) if big else None,
             "RSS<4GB": (good and r["peak_rss_mb"] < 4096.0) if big else None}
        base = ok.get((*key, 100))
        g["x/100<=12"] = (good and base is not None and r["fit_s"] / base["fit_s"] <= 12.0) if r["M"] == 1000 else None
        ref = ok.get((*key, 10))
        g["rep<=2x"] = (good and r["repro_cold_ms"] <= 2.0 * ref["repro_cold_ms"]) if ref and r["M"] != 10 else None
        g["ARI>=.9"] = (r["ari"] >= 0.9) if good and r.get("ari") is not None else None
        g["clear>=95%"] = (r["clear"] >= 0.95) if good else False
        r["goals"] = g
        if good and base is not None and r["M"] == 1000:
            r["fit_ratio_1000_100"] = r["fit_s"] / base["fit_s"]
        if good and ref is not None:
            r["repro_ratio_to_M10"] = r["repro_cold_ms"] / ref["repro_cold_ms"]


GOALS = ("fit<20s", "RSS<4GB", "x/100<=12", "rep<=2x", "ARI>=.9", "clear>=95%")
HEAD = (f"{'n':>2s} {'k':>1s} {'M':>5s} {'N':>4s} | {'fit s':>7s} {'RSS MB':>7s} {'modes':>5s} | {'repro':>8s} "
        f"{'warm':>7s} {'1000 st':>8s} | {'ARI':>5s} {'clear':>5s} | " + " ".join(f"{g:>10s}" for g in GOALS))


def fmt(r: dict) -> str:
    """One table row."""
    lead = f"{r['n']:2d} {r['modes']:1d} {r['M']:5d} {r.get('N', r['M'] // 3):4d} | "
    if r.get("status") != "ok":
        return lead + f"{r.get('status', '?')}: {r.get('error', '')}"[:90]
    ari = "n/a" if r.get("ari") is None else f"{r['ari']:.3f}"
    found = "-" if r.get("n_modes_found") is None else str(r["n_modes_found"])
    body = (f"{r['fit_s']:7.2f} {r['peak_rss_mb']:7.0f} {found:>5s} | {r['repro_cold_ms']:6.1f}ms "
            f"{r['repro_warm_ms']:5.1f}ms {r['starts_1000_ms']:6.1f}ms | {ari:>5s} {100 * r['clear']:4.0f}% | ")
    return lead + body + " ".join(f"{_verdict(r['goals'][g]):>10s}" for g in GOALS)


def code_state() -> dict:
    """The commit and the modified files of the checkout the benchmark ran on."""
    def git(*a: str) -> str:
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=ROOT, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"commit": git("rev-parse", "HEAD"), "modified": git("status", "--short").splitlines()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100, 300, 1000], help="successful demos M")
    ap.add_argument("--dims", type=int, nargs="+", default=[3, 7], help="spatial dimensions n")
    ap.add_argument("--modes", type=int, nargs="+", default=[2, 3], help="true modes")
    ap.add_argument("--quick", action="store_true", help=f"only M in {QUICK_SIZES} (of --sizes)")
    ap.add_argument("--timeout", type=float, default=150.0, help="seconds per case (default 150)")
    ap.add_argument("--mem-gb", type=float, default=8.0, help="address-space cap of every case, GiB (default 8)")
    ap.add_argument("--repeats", type=int, default=3, help="repetitions of each reproduction timing (median)")
    ap.add_argument("--json", default=str(HERE / "results" / "scale.json"), help="where to write the results")
    args = ap.parse_args(argv)
    sizes = [m for m in args.sizes if m in QUICK_SIZES] if args.quick else args.sizes
    print(f"TLFSD(n_points=100).fit(S, F), make_scale_task, ~200 raw points, N = M // 3 failed; one thread per case "
          f"(OMP_NUM_THREADS=1), cap {args.mem_gb:g} GiB, timeout {args.timeout:g} s; k = true modes")
    print(HEAD, flush=True)
    results, t0 = [], time.perf_counter()
    for n in args.dims:
        for k in args.modes:
            rows = [run_one(M, n, k, args) for M in sizes]
            goals(rows)  # per (n, k): the M = 10 and M = 100 references are in the same group
            for r in rows:
                print(fmt(r), flush=True)
            results += rows
    goals(results)
    import torch

    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    setup = {"task": "make_scale_task(M, n, modes, seed=1000 + 10 n + modes)", "points": 200, "n_points": 100,
             "threads": 1, "mem_cap_gb": args.mem_gb, "timeout_s": args.timeout, "repeats": args.repeats,
             "torch": torch.__version__, "python": platform.python_version(), "cpus": os.cpu_count(),
             "total_wall_s": time.perf_counter() - t0, **code_state()}
    out.write_text(json.dumps({"setup": setup, "results": results}, indent=2))
    print(f"wrote {out} ({setup['total_wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        M, n, k, cap, rep = sys.argv[2:7]
        print(json.dumps(child(int(M), int(n), int(k), float(cap), int(rep))))
    else:
        sys.exit(main())
