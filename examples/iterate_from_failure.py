"""Paper Fig. 5 / Sec. IV-E: iterate from a single failed demonstration to a collision-free reproduction.

The model starts from the one failed demo (no successful ones), reproduces between its start and
end, labels the reproduction automatically (failed when any point lies in the obstacle rectangle
grown by its ``success_margin``; the obstacle is never shown to the model), adds it to the failed
set, refits and repeats. Writes ``out/iterate_from_failure.png``.

Settings: the paper's for this experiment where they carry over (8 GMM components; the demo is
already the paper's 75-point spline, so it is indexed by time, not re-sampled by arc length) and
``failure_strength=0.8`` (``eta = 0.8 eta*``; the paper's ``eta = 1`` has no minimum here). The
library's defaults (BIC, arc length, 0.9 eta*) are printed for comparison: they do not clear the
obstacle within 5 iterations, because each failed reproduction lies near the straight line and
pulls the failed mean towards it, which weakens the repulsion (see the README's status section).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tlfsd_torch import TLFSD
from tlfsd_torch.geometry import Box
from tlfsd_torch.paper_data import find_data_dir, load_paper_data


def obstacle_box(meta: dict, grow: bool = True) -> Box:
    o = meta["obstacle"]
    m = o["success_margin"] if grow else 0.0
    c = [o["x_min"] + o["width"] / 2, o["y_min"] + o["height"] / 2]
    return Box(center=c, half_extents=[o["width"] / 2 + m, o["height"] / 2 + m], rotation=np.eye(2))


PAPER_SETTINGS = {"n_components": 8, "resample": "time", "failure_strength": 0.8}


def run(settings: dict | None = None, max_iterations: int = 5, verbose: bool = True):
    """Run the refinement on the paper data with ``TLFSD(n_points=75, **settings)``.

    ``settings`` defaults to :data:`PAPER_SETTINGS`. Returns ``(history, data, box)``.
    """
    settings = PAPER_SETTINGS if settings is None else settings
    d = load_paper_data("iterate_from_failure_2d")
    box = obstacle_box(d.meta)

    def label(X) -> bool:
        return not bool(box.contains(X.detach().cpu().numpy()).any())

    model = TLFSD(n_points=75, **settings)
    hist = model.refine(d.constraints, label, max_iterations=max_iterations, failed=d.failed)
    if verbose:
        print(f"TLFSD({', '.join(['n_points=75'] + [f'{k}={v!r}' for k, v in settings.items()])})")
        print(f"{'iteration':>9} {'label':>8} {'points inside':>14} {'constraint error':>17}")
        for s in hist.steps:
            X = s.trajectory.detach().cpu().numpy()
            err = max(float(np.linalg.norm(X[i] - v)) for i, v in d.constraints.items())
            print(f"{s.iteration:>9} {'success' if s.label else 'failed':>8} {int(box.contains(X).sum()):>14} "
                  f"{err:>17.3g}")
        print(f"succeeded: {hist.succeeded} after {hist.n_iterations} iteration(s)\n")
    return hist, d, box


def main() -> int:
    if find_data_dir() is None or not (find_data_dir() / "iterate_from_failure_2d.npz").is_file():
        print("skipped: paper data iterate_from_failure_2d not found (../shared/data or $TLFSD_DATA)")
        return 0
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tlfsd_torch.plotting import draw_box_2d

    run(settings={})  # the library's defaults, for comparison
    hist, d, _ = run()
    o = d.meta["obstacle"]
    fig, ax = plt.subplots(figsize=(7, 5))
    draw_box_2d(ax, (o["x_min"], o["y_min"], o["width"], o["height"]), label="obstacle (hidden)")
    for X in d.failed:
        ax.plot(X[:, 0], X[:, 1], color="red", lw=2.5, label="failed demo")
    hist.plot(ax, demos=False)
    ax.set_title(f"Iterating from failure: {'success' if hist.succeeded else 'no success'} "
                 f"after {hist.n_iterations} iteration(s)")
    out = Path(__file__).resolve().parents[1] / "out"
    out.mkdir(exist_ok=True)
    fig.savefig(out / "iterate_from_failure.png", dpi=150, bbox_inches="tight")
    print(f"wrote {out / 'iterate_from_failure.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
