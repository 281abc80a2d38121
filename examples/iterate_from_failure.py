"""Paper Fig. 5 / Sec. IV-E: iterate from a single failed demonstration to a collision-free reproduction.

The model starts from the one failed demo (no successful ones), reproduces between its start and
end, labels the reproduction automatically (failed when any point lies in the obstacle rectangle
grown by its ``success_margin``; the obstacle is never shown to the model) and repeats
(``model.refine``): with the paper's failed term it adds the failed reproduction to the failed
set and refits; with the clearance it doubles the clearance from the failed demo. Writes
``out/iterate_from_failure.png``: the library defaults (left, with the crossing ball the refined
model keeps clear of) and the paper's settings with the paper's failed term (right).

Measured (``python examples/iterate_from_failure.py``; points of the reproduction inside the grown
rectangle per iteration):

* library defaults (``TLFSD()``, 100 points, ``failure="auto"``, the clearance: the failed-only
  reproduction keeps 0.1 of the chord from the failed mean and the failed demo at the same phase,
  inside half the chord of the start-goal segment; each failure doubles that clearance, without a
  refit, and keeps clear at every phase of where the failed reproduction met the failed demo, the
  *crossing balls*): clear at iteration 2 (34, 0 points inside), the same fitted first
  (``TLFSD().fit(None, d.failed).refine(...)``, ``benchmarks/bench_rescue.py --parts paper``); at
  the data's 75 points also at iteration 2 (24, 0). The first reproduction crosses the failed demo
  inside the box, at a phase where the demo is elsewhere; the crossing ball (dashed circle in the
  figure) is what the second one avoids;
* the paper's settings where they carry over (:data:`PAPER_SETTINGS`: 8 GMM components, the demo
  indexed by time, not re-sampled by arc length, ``failure_strength=0.8``, and the paper's failed
  term alone, ``failure="weight"``): clear at iteration 2 (2, 0), as the paper's 3;
* the paper's settings with the clearance (``failure="auto"``): clear at iteration 4 (3, 5, 5, 0);
* ``failure="weight"`` with the library's other defaults (BIC, arc length, budgeted weight): not
  clear within 5 iterations (13, 16, 19, 20, 20; 75 points): each failed reproduction lies near the straight
  line and pulls the failed mean towards it, which weakens the repulsion.

Run time: a little over a minute on one CPU thread (73 s measured), most of it the paper
settings with the clearance (``failure_strength=0.8`` without successful demos pushes the
quadratic's solution against the bound, and the clearance solves take many steps).

    OMP_NUM_THREADS=1 .venv/bin/python examples/iterate_from_failure.py

The data's constraints are indexed in its own 75 samples; every run here uses
``d.constraints_at(n_points)`` so that they sit at the same phase for the model's ``n_points``
(passing ``d.constraints`` to ``TLFSD()``, 100 points, would pin the goal at index 74 of 100).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tlfsd_torch import TLFSD
from tlfsd_torch.geometry import Box
from tlfsd_torch.paper.data import find_data_dir, load_paper_data


def obstacle_box(meta: dict, grow: bool = True) -> Box:
    o = meta["obstacle"]
    m = o["success_margin"] if grow else 0.0
    c = [o["x_min"] + o["width"] / 2, o["y_min"] + o["height"] / 2]
    return Box(center=c, half_extents=[o["width"] / 2 + m, o["height"] / 2 + m], rotation=np.eye(2))


PAPER_SETTINGS = {"n_components": 8, "resample": "time", "failure_strength": 0.8, "failure": "weight"}
N_POINTS = 75  # the data's own sampling


def run(settings: dict | None = None, max_iterations: int = 5, verbose: bool = True, n_points: int = N_POINTS):
    """Run the refinement on the paper data with ``TLFSD(n_points=n_points, **settings)``.

    ``settings`` defaults to :data:`PAPER_SETTINGS`; the constraints are the data's, re-indexed to
    ``n_points`` (``d.constraints_at(n_points)``). Returns ``(history, data, box)``.
    """
    settings = dict(PAPER_SETTINGS if settings is None else settings)
    n_points = settings.pop("n_points", n_points)
    d = load_paper_data("iterate_from_failure_2d")
    box = obstacle_box(d.meta)
    cons = d.constraints_at(n_points)

    def label(X) -> bool:
        return not bool(box.contains(X.detach().cpu().numpy()).any())

    model = TLFSD(n_points=n_points, **settings)
    hist = model.refine(cons, label, max_iterations=max_iterations, failed=d.failed)
    if verbose:
        print(f"TLFSD({', '.join([f'n_points={n_points}'] + [f'{k}={v!r}' for k, v in settings.items()])})")
        print(f"{'iteration':>9} {'label':>8} {'points inside':>14} {'constraint error':>17}")
        for s in hist.steps:
            X = s.trajectory.detach().cpu().numpy()
            err = max(float(np.linalg.norm(X[i] - v)) for i, v in cons.items())
            print(f"{s.iteration:>9} {'success' if s.label else 'failed':>8} {int(box.contains(X).sum()):>14} "
                  f"{err:>17.3g}")
        print(f"succeeded: {hist.succeeded} after {hist.n_iterations} iteration(s)\n")
    return hist, d, box


RUNS = {  # printed in this order; the first and the last are drawn
    "library defaults": {"n_points": TLFSD().n_points},
    "library defaults at the data's 75 points": {},
    'failure="weight", other defaults': {"failure": "weight"},
    "paper settings, default clearance": {**PAPER_SETTINGS, "failure": "auto"},
    'paper settings, failure="weight"': {**PAPER_SETTINGS, "failure": "weight"},
}


def main() -> int:
    if find_data_dir() is None or not (find_data_dir() / "iterate_from_failure_2d.npz").is_file():
        print("skipped: paper data iterate_from_failure_2d not found (../shared/data or $TLFSD_DATA)")
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tlfsd_torch.plotting import draw_box_2d, draw_crossings_2d

    hists = {}
    for name, settings in RUNS.items():
        print(f"== {name}")
        hists[name], d, _ = run(settings=settings)
    print("summary: " + "; ".join(
        f"{n}: {'clear at iteration ' + str(h.n_iterations) if h.succeeded else 'not clear in ' + str(h.n_iterations)}"
        for n, h in hists.items()))
    o = d.meta["obstacle"]
    drawn = [next(iter(RUNS)), list(RUNS)[-1]]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax, name in zip(axes, drawn, strict=True):
        hist = hists[name]
        draw_box_2d(ax, (o["x_min"], o["y_min"], o["width"], o["height"]), label="obstacle (hidden)")
        for X in d.failed:
            ax.plot(X[:, 0], X[:, 1], color="red", lw=2.5, label="failed demo")
        hist.plot(ax, demos=False)
        if draw_crossings_2d(ax, hist.model, hist.constraints):
            ax.legend(loc="best", fontsize=8)
        ax.set_title(f"{name}: {'success' if hist.succeeded else 'no success'} "
                     f"after {hist.n_iterations} iteration(s)", fontsize=10)
    out = Path(__file__).resolve().parents[1] / "out"
    out.mkdir(exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "iterate_from_failure.png", dpi=150, bbox_inches="tight")
    print(f"wrote {out / 'iterate_from_failure.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
