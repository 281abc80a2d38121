"""Rescue tasks, failed-only refinement and failed-only scenes, library defaults vs the alternatives.

Rescue tasks (:func:`tlfsd_torch.tasks.rescue.make_rescue_suite`, 2-D and 3-D alternating): every
method fits the task's demos and reproduces under ``{0: start, -1: goal}``; the table gives the
fraction of reproductions that are clear of the hidden box, inside ``1.3 x`` the demonstrated
envelope (all demos and starts, :meth:`RescueTask.demo_excursion`), meet the constraints, and all
three ("good"), with the median time per task (fit + reproduce), and for the clearance the
fraction *certified* (``info["clearance"]["certified"]``: KKT conditions and the second-order
sufficient condition where the clearance was solved, feasible where it was not).

Methods: ``tlfsd`` (library defaults: ``failure="clearance"``), ``successful_only`` (defaults,
``failed=None``), ``weight`` (``failure="weight"``: the failed term's budgeted weight alone, the
paper's way), ``weight_strength_0.9`` (and ``failure_strength=0.9``) and
``smoother_successful_only`` (``failed=None``, ``smoothness=0.0005``, 20x smaller than the default).

Failed-only layouts (:func:`tlfsd_torch.tasks.rescue.make_failed_only_suite`): a model fitted
on the one failed demo; ``refine`` is ``model.refine(constraints, layout.label, max_iterations=3)``
with defaults, ``one_shot`` the first reproduction, ``weight_*`` the same with
``failure="weight"``; the fraction clear (the label), bounded (no point farther from the
start-goal segment than half its length), constraints met, and the mean number of iterations.
With the paper data present (``../shared/data``), ``iterate_from_failure_2d`` is run the same way,
and the ``scene`` part checks that failed-only one-shot reproductions of ``curves_2d`` and
``iterate_from_failure_2d`` stay inside the demos' bounding box grown by 50 %.

Results go to ``benchmarks/results/rescue.json`` (each ``--parts`` entry replaced, the others kept).

Examples
--------
::

    python benchmarks/bench_rescue.py --n 100 --parts rescue
    python benchmarks/bench_rescue.py --n 100 --parts failed_only,paper
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

import torch  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.geometry import Box  # noqa: E402
from tlfsd_torch.tasks.rescue import (  # noqa: E402
    FailedOnlyLayout,
    RescueTask,
    make_failed_only_suite,
    make_rescue_suite,
)

RescueMethod = Callable[[RescueTask], Any]


def tlfsd_method(use_failed: bool = True, **kwargs: Any) -> RescueMethod:
    """``TLFSD(**kwargs).fit(successful, failed or None).reproduce(constraints)`` as a method, with the
    clearance's certificate (``failure="clearance"``) among the measures."""

    def run(task: RescueTask) -> Any:
        model = TLFSD(**kwargs).fit(task.successful, task.failed if use_failed else None)
        X, info = model.reproduce(task.constraints, return_info=True)
        return {"X": X, **certified(info)}

    return run


def certified(info: dict[str, Any]) -> dict[str, Any]:
    """The clearance certificate of a reproduction as JSON-able measures (empty without a clearance):
    ``certified`` (KKT and second order where solved, feasible where not), ``solved``, ``steps``."""
    c = info.get("clearance")
    if c is None:
        return {}
    return {"certified": bool(c["certified"]), "solved": bool(c["solved"]), "steps": int(c["steps"])}


def rescue_methods() -> dict[str, RescueMethod]:
    """The rescue methods of the module docstring."""
    return {
        "tlfsd": tlfsd_method(),
        "successful_only": tlfsd_method(use_failed=False),
        "weight": tlfsd_method(failure="weight"),
        "weight_strength_0.9": tlfsd_method(failure="weight", failure_strength=0.9),
        "smoother_successful_only": tlfsd_method(use_failed=False, smoothness=0.0005),
    }


def _numpy(X: Any) -> np.ndarray:
    return np.asarray(X.detach().cpu().numpy() if hasattr(X, "detach") else X, dtype=np.float64)


def run_rescue(tasks: list[RescueTask], methods: dict[str, RescueMethod]) -> dict[str, Any]:
    """Every method on every task; per method the fractions of the module docstring and per-task records."""
    def one(method: RescueMethod, task: RescueTask) -> dict[str, Any]:
        got = method(task)
        extra = {k: v for k, v in got.items() if k != "X"} if isinstance(got, dict) else {}
        return {**task.evaluate(_numpy(got["X"] if isinstance(got, dict) else got)), **extra}

    keys = ("clear", "within", "constraints_met", "good")
    return {name: _records(tasks, lambda task, m=method: one(m, task), keys) for name, method in methods.items()}


def _records(items: list[Any], run: Callable[[Any], dict[str, Any]], keys: tuple[str, ...]) -> dict[str, Any]:
    """``run(item)`` timed on every item (an exception counts as a failure on every key; the run goes on),
    with its summary."""
    recs = []
    for item in items:
        t0 = time.perf_counter()
        try:
            ev = run(item)
        except Exception as exc:  # noqa: BLE001 - a failing task counts as a failure, the run goes on
            ev = {**dict.fromkeys(keys, False), "error": f"{type(exc).__name__}: {exc}"}
        ev.update({"seed": item.seed, "n": item.n, "time_s": time.perf_counter() - t0})
        recs.append(ev)
    return {"summary": _summary(recs, keys), "records": recs}


def _summary(recs: list[dict[str, Any]], keys: tuple[str, ...]) -> dict[str, Any]:
    s: dict[str, Any] = {"n_tasks": len(recs)}
    for k in keys:
        s[k] = float(np.mean([bool(r.get(k, False)) for r in recs]))
    for dim in (2, 3):
        sub = [r for r in recs if r.get("n") == dim]
        if sub:
            s[f"good_{dim}d"] = float(np.mean([bool(r.get("good", False)) for r in sub]))
    s["errors"] = int(sum("error" in r for r in recs))
    s["median_time_ms"] = float(np.median([r["time_s"] for r in recs]) * 1e3)
    if any("iterations" in r for r in recs):
        s["mean_iterations"] = float(np.mean([r.get("iterations", 0) for r in recs]))
    if any("certified" in r for r in recs):
        s["certified"] = float(np.mean([bool(r.get("certified", False)) for r in recs]))
    return s


def _failed_only_one(lay: FailedOnlyLayout, method: str) -> dict[str, Any]:
    """One failed-only method on one layout: its last reproduction's measures and the iterations used."""
    model = TLFSD(failure="weight" if method.startswith("weight") else "clearance").fit(None, lay.failed)
    cert: dict[str, Any] = {}
    if method.endswith("one_shot"):
        X, info = model.reproduce(lay.constraints, return_info=True)
        its, cert = 1, certified(info)
    else:
        hist = model.refine(lay.constraints, lay.label, max_iterations=3)
        X = hist.solution if hist.succeeded else hist.reproductions[-1].trajectory
        its = hist.n_iterations
        cert = certified(model.reproduce(lay.constraints, return_info=True)[1])
    return {**lay.evaluate(_numpy(X)), "iterations": its, **cert}


FAILED_ONLY_METHODS = ("one_shot", "refine", "weight_one_shot", "weight_refine")


def run_failed_only(layouts: list[FailedOnlyLayout]) -> dict[str, Any]:
    """The failed-only methods on every layout (module docstring)."""
    keys = ("clear", "bounded", "constraints_met", "good")
    return {name: _records(layouts, lambda lay, m=name: _failed_only_one(lay, m), keys)
            for name in FAILED_ONLY_METHODS}


def run_paper() -> dict[str, Any] | None:
    """``iterate_from_failure_2d`` (paper Fig. 5) as a failed-only layout, or None without the data."""
    from tlfsd_torch.paper.data import find_data_dir, load_paper_data

    d = find_data_dir()
    if d is None or not (d / "iterate_from_failure_2d.npz").is_file():
        return None
    data = load_paper_data("iterate_from_failure_2d")
    o = data.meta["obstacle"]
    box = Box(np.array([o["x_min"] + o["width"] / 2, o["y_min"] + o["height"] / 2]),
              np.array([o["width"] / 2, o["height"] / 2]), np.eye(2))
    cons = {int(k): np.asarray(v, dtype=np.float64) for k, v in data.constraints.items()}
    fixed = {0: cons[min(cons)], -1: cons[max(cons)]}
    lay = FailedOnlyLayout([np.asarray(f) for f in data.failed], fixed, box, float(o["success_margin"]),
                           float(np.linalg.norm(fixed[-1] - fixed[0])))
    return {name: _failed_only_one(lay, name) for name in FAILED_ONLY_METHODS}


def run_scene() -> dict[str, Any] | None:
    """Failed-only one-shot reproductions of ``curves_2d`` and ``iterate_from_failure_2d`` (defaults and
    ``failure="weight"``): inside the bounding box of all the set's demos grown by 50 % (half-widths
    times 1.5)? None without the data."""
    from tlfsd_torch.paper.data import find_data_dir, load_paper_data

    if find_data_dir() is None:
        return None
    out: dict[str, Any] = {}
    for name in ("curves_2d", "iterate_from_failure_2d"):
        data = load_paper_data(name)
        pts = np.concatenate([np.asarray(d).reshape(-1, 2) for d in list(data.successful) + list(data.failed)])
        lo, hi = pts.min(0), pts.max(0)
        c, h = (lo + hi) / 2, 1.5 * (hi - lo) / 2
        for failure in ("clearance", "weight"):
            model = TLFSD(failure=failure).fit(None, list(data.failed))
            X = _numpy(model.reproduce(data.constraints_at(model.n_points)))  # the data's indices, by phase
            excess = float((np.abs(X - c) / h).max())
            out[f"{name}/{failure}"] = {"inside": excess <= 1.0, "max_over_half_width": excess,
                                        "x_range": [float(X[:, 0].min()), float(X[:, 0].max())],
                                        "y_range": [float(X[:, 1].min()), float(X[:, 1].max())],
                                        "box_lo": (c - h).tolist(), "box_hi": (c + h).tolist()}
    return out


def _table(title: str, rows: dict[str, Any], keys: tuple[str, ...]) -> str:
    head = f"{'method':<28}{'tasks':>6}" + "".join(f"{k[:8]:>9}" for k in keys) + f"{'errors':>7}{'med ms':>9}"
    lines = [f"== {title} ==", head, "-" * len(head)]
    for name, r in rows.items():
        s = r["summary"]
        cells = "".join(f"{'':>9}" if k not in s else f"{s[k]:>9.2f}" if k == "mean_iterations" else f"{s[k]:>9.1%}"
                        for k in keys)
        lines.append(f"{name:<28}{s['n_tasks']:>6}{cells}{s['errors']:>7}{s['median_time_ms']:>9.0f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=100, help="rescue tasks and failed-only layouts (default 100)")
    p.add_argument("--seed", type=int, default=13, help="suite seed (default 13)")
    p.add_argument("--parts", default="rescue,failed_only,paper,scene", help="which parts to run (default all)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "rescue.json"))
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    parts = [x.strip() for x in args.parts.split(",") if x.strip()]
    path = Path(args.out)
    result: dict[str, Any] = {}
    if "rescue" in parts:
        tasks = make_rescue_suite(args.n, seed=args.seed)
        rows = run_rescue(tasks, rescue_methods())
        print(_table(f"rescue tasks ({args.n}, seed {args.seed})", rows,
                     ("clear", "within", "constraints_met", "good", "good_2d", "good_3d", "certified")))
        result["rescue"] = {"n": args.n, "seed": args.seed, "methods": rows}
    if "failed_only" in parts:
        rows = run_failed_only(make_failed_only_suite(args.n, seed=args.seed))
        print(_table(f"failed-only layouts ({args.n}, seed {args.seed}, max_iterations=3)", rows,
                     ("clear", "bounded", "constraints_met", "good", "mean_iterations", "certified")))
        result["failed_only"] = {"n": args.n, "seed": args.seed, "methods": rows}
    if "paper" in parts:
        paper = run_paper()
        if paper is not None:
            for name, r in paper.items():
                print(f"iterate_from_failure_2d {name:<20} clear={r['clear']} bounded={r['bounded']} "
                      f"iterations={r['iterations']} deviation={r['deviation_ratio']:.2f} "
                      f"certified={r.get('certified', '-')}")
        result["paper_iterate_from_failure_2d"] = paper
    if "scene" in parts:
        scene = run_scene()
        for name, r in (scene or {}).items():
            print(f"failed-only one shot {name:<36} inside={r['inside']} (max |x - c| / half-width "
                  f"{r['max_over_half_width']:.2f}), y in [{r['y_range'][0]:.1f}, {r['y_range'][1]:.1f}]")
        result["scene"] = scene
    path.parent.mkdir(parents=True, exist_ok=True)
    # read the other parts only now: several runs with different --parts may share the file
    kept = json.loads(path.read_text()) if path.is_file() else {}
    path.write_text(json.dumps({**kept, **result}, indent=1, default=float))
    print(f"wrote {path}")
    return result


if __name__ == "__main__":
    main()
