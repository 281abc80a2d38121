"""The main job (``make demo`` / ``python -m tlfsd_torch demo``): the paper's Fig. 1 experiment.

Reaching past an obstacle that only the failed demonstrations reveal. Uses
``../shared/data/reaching_obstacle_2d`` where present, else a generated equivalent from
:mod:`tlfsd_torch.tasks` (same layout: two successful demos around the obstacle, two failed
ones through it).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .geometry import Box
from .model import TLFSD
from .paper.reaching import fig1_problem

__all__ = ["run_demo", "fig1_problem"]


def _inside(box: Box, X: np.ndarray) -> tuple[int, bool]:
    pts = int(box.contains(X).sum())
    seg = bool(box.segment_intersects(X[:-1], X[1:]).any())
    return pts, seg


def run_demo(out_dir: str | Path = "out") -> Path:
    """Run Fig. 1, print a table, write the figure; returns the figure's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plotting import plot_model_2d

    S, F, cons, box, T, source = fig1_problem()
    rows = []
    recs = {}
    for name, failed in (("successful only", None), ("successful + failed", F)):
        t0 = time.perf_counter()
        model = TLFSD(n_points=T).fit(successful=S, failed=failed)
        t_fit = time.perf_counter() - t0
        model.reproduce(cons)  # warm the per-constraint-index cache, as a robot loop would
        t0 = time.perf_counter()
        X, info = model.reproduce(cons, return_info=True)
        t_rep = time.perf_counter() - t0
        Xn = X.numpy()
        pts, seg = _inside(box, Xn)
        rows.append((name, pts, "yes" if seg else "no", float(info["constraint_error"]), float(info["eta"]),
                     float(info["eta_critical"]), t_fit * 1e3, t_rep * 1e3))
        recs[name] = (Xn, model)
    print(f"TLFSD Fig. 1 (reaching past a hidden obstacle); data: {source}")
    hdr = ("reproduction", "pts inside", "crosses", "constraint err", "eta", "eta*", "fit ms", "reproduce ms")
    print("{:<22}{:>11}{:>9}{:>16}{:>10}{:>10}{:>9}{:>14}".format(*hdr))
    for r in rows:
        print("{:<22}{:>11}{:>9}{:>16.2e}{:>10.3g}{:>10.3g}{:>9.1f}{:>14.2f}".format(*r))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 5.5))
    both = recs["successful + failed"][1]
    plot_model_2d(ax, both, reproductions={k: v[0] for k, v in recs.items()}, constraints=cons, obstacle=box,
                  title="TLFSD, Fig. 1: failed demonstrations reveal the obstacle")
    path = out / "demo_reaching_obstacle.png"
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    print(f"figure: {path.resolve()}")
    return path
