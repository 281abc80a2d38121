"""Paper Fig. 1 and Sec. IV-B: reaching past an obstacle that only the failed demos reveal.

``reaching_obstacle_2d``: two successful demos go around a square obstacle, two failed ones go
through it. The obstacle is never given to the model; it only judges the result. The problem
(demos, constraints, obstacle box) comes from :func:`fig1_problem`, the same as
``python -m tlfsd_torch demo``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..geometry import Box
from ..metrics import box_clearance
from ..model import TLFSD
from ..plotting import plot_model_2d
from .common import (
    Claim,
    ExperimentResult,
    data_dir_env,
    mark_constraints,
    new_figure,
    resolve_data_dir,
    save_figure,
    to_np,
)
from .data import find_data_dir, load_paper_data

__all__ = ["run", "fig1_problem"]



def fig1_problem():
    """``(successful, failed, constraints, obstacle Box, n_points, source)`` of the Fig. 1 experiment."""
    if find_data_dir() is not None:
        d = load_paper_data("reaching_obstacle_2d")
        ob = d.meta["obstacle"]
        half = np.array([ob["width"], ob["height"]]) / 2
        box = Box(np.array([ob["x_min"], ob["y_min"]]) + half, half, np.eye(2))
        cons = {(-1 if i == d.n_points - 1 else i): v for i, v in d.constraints.items()}
        return d.successful, d.failed, cons, box, d.n_points, "../shared/data/reaching_obstacle_2d (paper data)"
    from ..tasks import make_multimodal_task

    task = make_multimodal_task(np.random.default_rng(1), n=2)
    return task.successful, task.failed, task.constraints, task.obstacle, 50, "generated (tlfsd_torch.tasks, seed 1)"

def run(out_dir: str | Path = "out", data_dir: str | Path | None = None, *, figure: bool = True) -> ExperimentResult:
    """Successful-only vs successful + failed TLFSD (library defaults) on the Fig. 1 data.

    ``values``: per reproduction name, ``X`` (50, 2), points inside the obstacle, whether a segment
    crosses it, the clearance (signed distance of the polyline to the box, data units; < 0 inside).
    """
    t0 = time.perf_counter()
    d = resolve_data_dir(data_dir)
    with data_dir_env(d):  # fig1_problem searches $TLFSD_DATA first
        S, F, cons, box, T, source = fig1_problem()
    recs, models, vals = {}, {}, {}
    rows = []
    for name, failed in (("successful only", None), ("successful + failed", F)):
        m = TLFSD(n_points=T).fit(successful=S, failed=failed)
        X, info = m.reproduce(cons, return_info=True)
        Xn = to_np(X)
        inside = int(box.contains(Xn).sum())
        crosses = bool(box.segment_intersects(Xn[:-1], Xn[1:]).any())
        clear = float(box_clearance(Xn, box.center, box.half_extents, box.rotation))
        recs[name], models[name] = Xn, m
        vals[name] = {"inside": inside, "crosses": crosses, "clearance": clear,
                      "constraint_error": float(info["constraint_error"])}
        rows.append([name, inside, crosses, clear, float(info["constraint_error"]), float(info["eta"]),
                     float(info["eta_critical"])])
    so, both = vals["successful only"], vals["successful + failed"]
    claims = [
        Claim("Successful-only reproduction passes through the obstacle (paper Fig. 1)",
              so["crosses"], f"{so['inside']} of {T} points inside, clearance {so['clearance']:.2f}"),
        Claim("Using both sets it avoids the obstacle (paper Fig. 1)",
              not both["crosses"], f"{both['inside']} of {T} points inside, no segment crossing: "
              f"{not both['crosses']}, clearance {both['clearance']:.2f}"),
        Claim("Both reproductions meet the start and goal constraints (to 1e-6)",
              max(so["constraint_error"], both["constraint_error"]) <= 1e-6,
              f"max constraint error {max(so['constraint_error'], both['constraint_error']):.1e}"),
    ]
    notes = [f"data: {source}; TLFSD library defaults (n_components='bic', smoothness='auto', trust-region eta)",
             "the paper's published code still crosses the obstacle with both sets (10 of 50 points inside, "
             "../shared/data/README.md)"]
    fig_path = None
    if figure:
        fig, axes = new_figure(2, width=5.6, height=4.6)
        for ax, name in zip(axes, recs, strict=True):
            plot_model_2d(ax, models[name], successful=S, failed=F, reproductions={f"TLFSD, {name}": recs[name]},
                          obstacle=box, title=f"Fig. 1: TLFSD from {name} demos")
            mark_constraints(ax, cons, T)
            ax.legend(fontsize=7, loc="lower left")
        fig_path = save_figure(fig, out_dir, "reaching_obstacle.png")
    return ExperimentResult(
        name="reaching_obstacle_2d", title="Fig. 1: successful-only vs both sets, hidden obstacle",
        headers=["reproduction", "pts inside", "crosses", "clearance", "constraint err", "eta", "eta*"],
        rows=rows, claims=claims, notes=notes, figure=fig_path,
        values={"X": recs, **vals}, seconds=time.perf_counter() - t0,
    )
