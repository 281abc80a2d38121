"""Paper Fig. 2(a) and Sec. IV-A: TLFSD from successful-only, failed-only and both sets (``curves_2d``).

Two successful and two failed mouse-drawn curves; three constraints: the start (near the failed
demos' starts), a via-point at t=25 and the end. The paper: successful-only follows the successful
mean but passes through the failed set near the start; failed-only avoids the failed set but loses
the shape; both avoids the failed set and keeps the shape; all meet the three constraints.

"Near the start" is measured as the mean, over the first 20% of the points, of the distance from
each reproduction point to the failed GMR mean curve (nearest point of its polyline, data units).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..model import TLFSD
from ..plotting import plot_model_2d
from .common import Claim, ExperimentResult, mark_constraints, new_figure, resolve_data_dir, save_figure, to_np
from .data import load_paper_data

__all__ = ["run", "distance_to_polyline"]


def distance_to_polyline(P: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Distance of each point of ``P (k, n)`` to the polyline ``C (m, n)``, shape ``(k,)``, in data units."""
    a, b = C[:-1], C[1:]  # (m-1, n) segments
    ab = b - a
    L2 = np.maximum((ab * ab).sum(-1), 1e-300)
    s = np.clip(((P[:, None] - a[None]) * ab[None]).sum(-1) / L2, 0.0, 1.0)  # (k, m-1)
    q = a[None] + s[..., None] * ab[None]
    return np.linalg.norm(P[:, None] - q, axis=-1).min(-1)


def run(out_dir: str | Path = "out", data_dir: str | Path | None = None, *, figure: bool = True) -> ExperimentResult:
    """Fig. 2(a): three TLFSD models (library defaults), the three constraints of the data.

    ``values``: ``X`` (name -> (50, 2)), ``constraint_error`` (name -> max distance to a
    constraint), ``near_failed`` (name -> mean distance to the failed mean over the first 20%),
    ``to_successful`` (name -> mean pointwise distance to the successful GMR mean).
    """
    t0 = time.perf_counter()
    d = load_paper_data("curves_2d", resolve_data_dir(data_dir))
    S, F, T = d.successful, d.failed, d.n_points
    cons = {(-1 if i == T - 1 else i): v for i, v in d.constraints.items()}
    sets = {"successful only": (S, None), "failed only": (None, F), "both": (S, F)}
    recs, models, err, eta, mode, cleared = {}, {}, {}, {}, {}, {}
    for name, (s, f) in sets.items():
        m = TLFSD(n_points=T).fit(successful=s, failed=f)
        X, info = m.reproduce(cons, return_info=True)
        recs[name], models[name] = to_np(X), m
        err[name] = float(info["constraint_error"])
        eta[name] = (float(info["eta"]), float(info["eta_critical"]))
        c = info.get("clearance")  # None without a failed set or with failure="weight"
        cleared[name] = c is not None and bool(c["solved"])
        # which successful demos the reproduction's mode holds (the model may split them, see model docs)
        mode[name] = ",".join(str(j) for j in info["mode_members"]) if s is not None else "-"
    # the reference curves come from the both-sets model: the same GMR as each single-set model
    m_f = to_np(models["both"].gmr("failed")[0])
    m_s = to_np(models["both"].gmr("successful")[0])
    k = max(2, int(round(0.2 * T)))
    near = {n: float(distance_to_polyline(X[:k], m_f).mean()) for n, X in recs.items()}
    to_s = {n: float(np.linalg.norm(X - m_s, axis=-1).mean()) for n, X in recs.items()}
    rows = [[n, err[n], near[n], to_s[n], eta[n][0], eta[n][1], mode[n]] for n in recs]
    worst = max(err.values())
    # the scene: the demos' bounding box grown by 50 % of its size on every side
    pts = np.concatenate([*S, *F])
    lo, hi = pts.min(0), pts.max(0)
    grow = 0.5 * (hi - lo)
    fo = recs["failed only"]
    fo_inside = bool(((fo >= lo - grow) & (fo <= hi + grow)).all())
    fo_out = float(np.max(np.maximum(lo - fo, fo - hi) / (hi - lo)))  # largest excursion beyond the box / its size
    claims = [
        Claim("All three reproductions meet the three constraints (start, via-point, end) to 1e-6",
              worst <= 1e-6, "max constraint error " + ", ".join(f"{n} {e:.1e}" for n, e in err.items())),
        Claim("The successful-only reproduction passes closer to the failed mean near the start than the "
              "both-sets one", near["successful only"] < near["both"],
              f"mean distance to the failed mean over the first {k} points: successful-only "
              f"{near['successful only']:.1f}, both {near['both']:.1f}, failed-only {near['failed only']:.1f}"),
        Claim("The failed-only reproduction stays in the scene: inside the demos' bounding box grown by 50 %",
              fo_inside, f"largest excursion beyond the demos' bounding box: {max(fo_out, 0.0):.1%} of its size "
              f"(y from {fo[:, 1].min():.1f} to {fo[:, 1].max():.1f}; demos {lo[1]:.1f} to {hi[1]:.1f})"),
    ]
    how = {n: ("the default clearance was active: the model's own reproduction came closer to the failed mean "
               + ("than that" if n == "failed only" else "than the successful demos are")
               + " and was replaced by the certified clearance solution")
           if cleared[n] else "the model's own reproduction was kept (no clearance solved)" for n in recs}
    notes = ["TLFSD library defaults for all three models (the paper used lambda 1e4 / 1e3 / 1e3 and 4 components)",
             f"both: the model's mode selection keeps successful demo(s) {mode['both']}, eta = {eta['both'][0]:.3g}; "
             f"{how['both']}",
             "failed-only: no successful set, so the failed term's weight is 0 (the concave term is what "
             "overshoots) and the reproduction keeps 0.1 of the chord from the failed mean and each failed demo, "
             f"inside half the chord of the first-to-last-constraint segment; {how['failed only']}"]
    fig_path = None
    if figure:
        fig, axes = new_figure(3, width=4.8, height=4.6)
        for ax, (name, X) in zip(axes, recs.items(), strict=True):
            # every panel shows both demo sets; the GMR bands are those of the sets the model saw
            plot_model_2d(ax, models[name], successful=S, failed=F, reproductions={f"TLFSD, {name}": X},
                          title=f"Fig. 2(a): {name}")
            mark_constraints(ax, cons, T)
            ax.legend(fontsize=7, loc="best")
        fig_path = save_figure(fig, out_dir, "curves.png")
    return ExperimentResult(
        name="curves_2d", title="Fig. 2(a): successful-only, failed-only and both",
        headers=["reproduction", "constraint err", "dist. to failed mean, first 20%", "mean dist. to successful mean",
                 "eta", "eta*", "successful demos in mode"],
        rows=rows, claims=claims, notes=notes, figure=fig_path,
        values={"X": recs, "constraint_error": err, "near_failed": near, "to_successful": to_s, "mode": mode,
                "eta": eta},
        seconds=time.perf_counter() - t0,
    )
