"""Held-out task benchmark: reproduce generated obstacle/hazard tasks and score the reproductions.

Builds a suite of tasks with :func:`tlfsd_torch.tasks.make_suite` (``--n`` tasks per family,
2-D and 3-D mixed, seeded by ``--seed``), runs every requested method on every task, and prints
one table per family: the fraction of reproductions that are clear of the hidden box, within
``1.3 x`` the successful demos' excursion, meet the constraints (``1e-6 * scale``), and are good
(all three), with the median time per task (fit + reproduce, milliseconds). Results go to
``benchmarks/results/heldout.json``; ``--plot DIR`` writes a figure per failing case (the first
10 per method and family).

A method is any callable ``method(task) -> array (T, n)``: it sees ``task.successful``,
``task.failed`` and ``task.constraints`` only (never ``task.obstacle``). Register more in
:data:`METHODS`.

Examples
--------
::

    python benchmarks/heldout.py --methods straight_line,nearest_successful --n 50
    python benchmarks/heldout.py --methods tlfsd,successful_only --plot /tmp/heldout_figs
    python benchmarks/heldout.py --kinds near_miss --n 100 --seed 12345
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

import torch  # noqa: E402

from tlfsd_torch.preprocess import resample_arclength  # noqa: E402
from tlfsd_torch.tasks import ALL_KINDS, Task, make_suite, plot_task  # noqa: E402

Method = Callable[[Task], Any]


# --------------------------------------------------------------------------------------------------
# Trivial reference methods (no learning)
# --------------------------------------------------------------------------------------------------


def straight_line(task: Task, n_points: int = 100) -> np.ndarray:
    """The straight line from ``constraints[0]`` to ``constraints[-1]``, shape ``(n_points, n)``."""
    return np.linspace(task.constraints[0], task.constraints[-1], n_points)


def nearest_successful(task: Task, n_points: int = 100) -> np.ndarray:
    """The successful demo whose start is nearest the new start, moved onto the constraints.

    The demo is resampled to ``n_points`` equally spaced in arc length, and the start and goal
    offsets are blended in linearly along arc length (a follower of the successful demos).

    Returns
    -------
    ndarray, shape (n_points, n)
    """
    start, goal = task.constraints[0], task.constraints[-1]
    k = int(np.argmin([np.linalg.norm(np.asarray(D)[0] - start) for D in task.successful]))
    X = resample_arclength(torch.as_tensor(np.asarray(task.successful[k], dtype=np.float64)), n_points).numpy()
    s = np.linspace(0.0, 1.0, n_points)  # arc-length fractions of the resampled points
    X = X + (1.0 - s)[:, None] * (start - X[0]) + s[:, None] * (goal - X[-1])
    X[0], X[-1] = start, goal
    return X


# --------------------------------------------------------------------------------------------------
# TLFSD-based methods
# --------------------------------------------------------------------------------------------------


class TLFSDMethod:
    """``TLFSD(**kwargs).fit(successful, failed).reproduce({0: start, -1: goal})`` as a method.

    Parameters
    ----------
    use_failed : bool
        Pass the failed demos to ``fit`` (``False``: ``failed=None``, successful-only).
    **kwargs
        Constructor arguments of ``tlfsd_torch.TLFSD``.
    """

    def __init__(self, use_failed: bool = True, **kwargs: Any):
        self.use_failed = use_failed
        self.kwargs = kwargs

    def check(self) -> str | None:
        """Try to build the model once; a message saying why it cannot be used, or None."""
        try:
            from tlfsd_torch import TLFSD
        except Exception as exc:  # noqa: BLE001 - any import problem makes the method unavailable
            return f"cannot import tlfsd_torch.TLFSD ({type(exc).__name__}: {exc})"
        try:
            TLFSD(**self.kwargs)
        except TypeError as exc:
            return f"TLFSD does not accept {self.kwargs} ({exc}); fix the entry in METHODS"
        except Exception as exc:  # noqa: BLE001
            return f"TLFSD({self.kwargs}) failed: {type(exc).__name__}: {exc}"
        return None

    def __call__(self, task: Task) -> Any:
        from tlfsd_torch import TLFSD

        model = TLFSD(**self.kwargs)
        model.fit(successful=task.successful, failed=task.failed if self.use_failed else None)
        return model.reproduce({k: v for k, v in task.constraints.items()})

    def __repr__(self) -> str:
        return f"TLFSDMethod(use_failed={self.use_failed}, {self.kwargs})"


#: Registry of methods by name: ``name -> callable(task) -> (T, n) array or tensor``.
METHODS: dict[str, Method] = {
    "straight_line": straight_line,
    "nearest_successful": nearest_successful,
    "tlfsd": TLFSDMethod(),
    "successful_only": TLFSDMethod(use_failed=False),
    # Paper-faithful quadratic with eta a fixed fraction of eta* (kwargs to be settled with the model).
    # paper-faithful: one quadratic per set (no modes), eta a fixed fraction of eta*
    "paper_fraction": TLFSDMethod(failure_strength=0.5, modes="none"),
    "paper_fraction_0.9": TLFSDMethod(failure_strength=0.9, modes="none"),
}


# --------------------------------------------------------------------------------------------------
# Running and scoring
# --------------------------------------------------------------------------------------------------


def _to_numpy(X: Any) -> np.ndarray:
    if hasattr(X, "detach"):
        X = X.detach().cpu().numpy()
    return np.asarray(X, dtype=np.float64)


def run_method(method: Method, tasks: list[Task]) -> list[dict[str, Any]]:
    """Run ``method`` on every task; one record per task (an exception counts as a failure).

    Returns
    -------
    list of dict
        ``kind``, ``n``, ``seed``, ``variant``, ``time_s`` and the measures of
        :meth:`tlfsd_torch.tasks.Task.evaluate` (or ``error`` with the exception text).
    """
    records = []
    for task in tasks:
        rec: dict[str, Any] = {"kind": task.kind, "n": task.n, "seed": task.seed,
                               "variant": task.info.get("variant")}
        t0 = time.perf_counter()
        try:
            X = _to_numpy(method(task))
            rec["time_s"] = time.perf_counter() - t0
            if X.ndim != 2 or X.shape[1] != task.n or not np.all(np.isfinite(X)):
                raise ValueError(f"method returned an array of shape {X.shape} (finite: "
                                 f"{bool(np.all(np.isfinite(X)))}); expected finite (T, {task.n})")
            rec.update(task.evaluate(X))
            rec["_X"] = X
        except Exception as exc:  # noqa: BLE001 - one task failing must not stop the run
            rec["time_s"] = time.perf_counter() - t0
            rec.update({"clear": False, "within": False, "constraints_met": False, "good": False,
                        "error": f"{type(exc).__name__}: {exc}"})
            if len([r for r in records if "error" in r]) < 2:
                traceback.print_exc(limit=3)
        records.append(rec)
    return records


def summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Fractions clear / within / constraints met / good, errors and median time of some records."""
    if not records:
        return {"n_tasks": 0}

    def frac(key: str) -> float:
        return float(np.mean([bool(r.get(key, False)) for r in records]))

    times = [r["time_s"] for r in records if "error" not in r]
    return {
        "n_tasks": len(records),
        "clear": frac("clear"),
        "within": frac("within"),
        "constraints_met": frac("constraints_met"),
        "good": frac("good"),
        "errors": int(sum("error" in r for r in records)),
        "median_time_ms": float(np.median(times) * 1e3) if times else float("nan"),
    }


def _table(kind: str, rows: dict[str, dict[str, Any]]) -> str:
    head = f"{'method':<22}{'tasks':>6}{'clear':>8}{'within':>8}{'constr':>8}{'good':>8}{'errors':>8}{'med ms':>10}"
    lines = [f"== {kind} ==", head, "-" * len(head)]
    for name, s in rows.items():
        if s.get("n_tasks", 0) == 0:
            continue
        lines.append(f"{name:<22}{s['n_tasks']:>6}{s['clear']:>8.1%}{s['within']:>8.1%}"
                     f"{s['constraints_met']:>8.1%}{s['good']:>8.1%}{s['errors']:>8}{s['median_time_ms']:>10.2f}")
    return "\n".join(lines)


def _plot_failures(name: str, tasks: list[Task], records: list[dict[str, Any]], out_dir: Path,
                   max_per_kind: int = 10) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written, count = [], {}
    for task, rec in zip(tasks, records, strict=True):
        if rec.get("good", False):
            continue
        if count.get(task.kind, 0) >= max_per_kind:
            continue
        count[task.kind] = count.get(task.kind, 0) + 1
        repro = {name: rec["_X"]} if "_X" in rec else None
        ax = plot_task(task, repro)
        why = rec.get("error") or ", ".join(
            k for k in ("clear", "within", "constraints_met") if not rec.get(k, False)) + " failed"
        ax.figure.suptitle(f"{name}: {why}"[:110], fontsize=8)
        path = out_dir / f"{name}_{task.kind}_{task.n}d_seed{task.seed}.png"
        ax.figure.savefig(path, dpi=90)
        plt.close(ax.figure)
        written.append(str(path))
    return written


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", default="straight_line,nearest_successful,successful_only,tlfsd",
                   help=f"comma-separated names from: {', '.join(METHODS)}")
    p.add_argument("--n", type=int, default=100, help="tasks per family (default 100)")
    p.add_argument("--seed", type=int, default=12345, help="suite seed (default 12345)")
    p.add_argument("--kinds", default="multimodal,hazard",
                   help=f"comma-separated families from: {', '.join(ALL_KINDS)} (default multimodal,hazard)")
    p.add_argument("--dims", default="2,3", help="dimensions, used in turn (default 2,3)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "heldout.json"),
                   help="JSON output path")
    p.add_argument("--plot", default=None, metavar="DIR", help="write a PNG per failing case (first 10)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: these problems are small, and extra threads fight for busy cores)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        p.error(f"unknown method(s) {unknown}; known: {', '.join(METHODS)}")
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    dims = tuple(int(d) for d in args.dims.split(","))

    t0 = time.perf_counter()
    tasks = make_suite(args.n, seed=args.seed, kinds=kinds, dims=dims)
    print(f"suite: {len(tasks)} tasks ({args.n} per family: {', '.join(kinds)}; dims {dims}; "
          f"seed {args.seed}) built in {time.perf_counter() - t0:.1f} s")

    results: dict[str, Any] = {"seed": args.seed, "n_per_family": args.n, "kinds": list(kinds),
                               "dims": list(dims), "methods": {}, "skipped": {}, "tasks": []}
    per_task: dict[str, list[dict[str, Any]]] = {}
    for name in names:
        method = METHODS[name]
        problem = method.check() if hasattr(method, "check") else None
        if problem:
            print(f"[skip] {name}: {problem}")
            results["skipped"][name] = problem
            continue
        recs = run_method(method, tasks)
        per_task[name] = recs
        summary: dict[str, Any] = {}
        for kind in kinds:
            kr = [r for r in recs if r["kind"] == kind]
            s = summarise(kr)
            s["by_dim"] = {str(n): summarise([r for r in kr if r["n"] == n]) for n in dims}
            variants = sorted({r["variant"] for r in kr if r["variant"]})
            if variants:
                s["by_variant"] = {v: summarise([r for r in kr if r["variant"] == v]) for v in variants}
            summary[kind] = s
        results["methods"][name] = summary
        if args.plot:
            files = _plot_failures(name, tasks, recs, Path(args.plot))
            if files:
                print(f"[plot] {name}: {len(files)} figures in {args.plot}")

    for kind in kinds:
        print()
        print(_table(kind, {m: results["methods"][m][kind] for m in results["methods"]}))
        extra = []
        for m, summ in results["methods"].items():
            s = summ[kind]
            dims_txt = " ".join(f"{d}D {s['by_dim'][str(d)]['good']:.0%}" for d in dims
                                if s["by_dim"][str(d)].get("n_tasks"))
            var_txt = " ".join(f"({v}) {vs['good']:.0%}" for v, vs in s.get("by_variant", {}).items())
            extra.append(f"  {m:<20} good by dim: {dims_txt}" + (f"; by variant: {var_txt}" if var_txt else ""))
        if extra:
            print("\n".join(extra))

    for i, task in enumerate(tasks):
        row = {"kind": task.kind, "n": task.n, "seed": task.seed, "variant": task.info.get("variant"),
               "scale": task.scale}
        for name, recs in per_task.items():
            r = recs[i]
            row[name] = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                         for k, v in r.items() if k in ("good", "clear", "within", "constraints_met",
                                                        "clearance", "excursion_ratio", "time_s", "error")}
        results["tasks"].append(row)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
    print(f"\nwrote {out}")
    return results


if __name__ == "__main__":
    main()
