"""Paper Fig. 5 / Sec. IV-E: iterate from a single failed demonstration to a collision-free reproduction.

The model starts from the one failed demo (no successful ones), reproduces between its start and
end, labels the reproduction automatically (failed when any point lies in the obstacle rectangle
grown by its ``success_margin``; the obstacle is never shown to the model), adds it to the failed
set, refits and repeats. Writes ``out/iterate_from_failure.png``.

The library's default failure weight for failed-only models (0.9 eta*) does not clear this
obstacle (its reproductions stay on the straight line through it); ``failure_strength=0.99``
does, in two iterations. Both runs are printed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tlfsd_torch import TLFSD
from tlfsd_torch.paper_data import find_data_dir, load_paper_data
from tlfsd_torch.tasks import Box


def obstacle_box(meta: dict, grow: bool = True) -> Box:
    o = meta["obstacle"]
    m = o["success_margin"] if grow else 0.0
    c = [o["x_min"] + o["width"] / 2, o["y_min"] + o["height"] / 2]
    return Box(center=c, half_extents=[o["width"] / 2 + m, o["height"] / 2 + m], rotation=np.eye(2))


def run(failure_strength: float | None = 0.99, max_iterations: int = 5, verbose: bool = True):
    """Run the refinement on the paper data; returns ``(history, data, box)``."""
    d = load_paper_data("iterate_from_failure_2d")
    box = obstacle_box(d.meta)

    def label(X) -> bool:
        return not bool(box.contains(X.detach().cpu().numpy()).any())

    model = TLFSD(n_points=75, failure_strength=failure_strength)
    hist = model.refine(d.constraints, label, max_iterations=max_iterations, failed=d.failed)
    if verbose:
        print(f"TLFSD(n_points=75, failure_strength={failure_strength})")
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

    run(failure_strength=None)  # the default failure weight, for comparison
    hist, d, _ = run(failure_strength=0.99)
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
