"""Paper-style figures (matplotlib, headless): demos, GMR bands, reproductions, constraints, obstacles."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["plot_model_2d", "draw_box_2d", "draw_crossings_2d"]

_COLORS = ["#1f4e9c", "#d17a00", "#7b2d8b", "#008b8b", "#444444"]


def _np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def draw_box_2d(ax, box, label: str = "obstacle (hidden)", **kw) -> None:
    """Draw an oriented 2D box (``tlfsd_torch.geometry.Box``) or ``(x_min, y_min, width, height)``."""
    from matplotlib.patches import Polygon, Rectangle

    style = dict(facecolor="0.6", edgecolor="0.25", alpha=0.6, hatch="//", label=label, zorder=1)
    style.update(kw)
    if isinstance(box, tuple | list):
        x, y, w, h = box
        ax.add_patch(Rectangle((x, y), w, h, **style))
        return
    c = box.corners()
    if c.shape[0] == 4:
        # order the corners around the centre for the polygon
        ang = np.arctan2(c[:, 1] - box.center[1], c[:, 0] - box.center[0])
        ax.add_patch(Polygon(c[np.argsort(ang)], closed=True, **style))


def draw_crossings_2d(ax, model: Any, constraints: Mapping[int, Any], **kw) -> int:
    """Draw the crossing balls a refined model keeps clear of (``model.crossings_``), at the radius kept.

    The radius and the balls left out (those that hold the start or the goal) are the clearance's
    (:func:`tlfsd_torch.clearance.hazard.crossing_radii`, the floor in force times the chord). Dashed purple
    circles by default (``kw`` overrides the style). Returns the number drawn.
    """
    import torch
    from matplotlib.patches import Circle

    from .clearance.hazard import crossing_radii, default_floor

    balls = model.crossings_
    if balls is None or not model.config.clearing or len(constraints) < 2:
        return 0
    ends = tuple(torch.as_tensor(_np(constraints[k]).reshape(1, -1), dtype=balls.dtype)
                 for k in (min(constraints), max(constraints)))
    fl = default_floor(model.config, model.successful_.shape[0] > 0)
    rad, keep = crossing_radii(balls.detach().cpu(), fl * (ends[1] - ends[0]).norm(dim=-1), ends)
    style = dict(fill=False, ls="--", color="tab:purple", lw=1.3, zorder=5)
    style.update(kw)
    kept = keep[0].nonzero()[:, 0].tolist()
    for i, j in enumerate(kept):
        ax.add_patch(Circle(_np(balls[j, :2]), float(rad[0, j]), label="crossing ball (kept clear)" if i == 0 else None,
                            **style))
    return len(kept)


def _band(ax, mean: np.ndarray, cov: np.ndarray, color: str, label: str, nsig: float = 1.0) -> None:
    """Covariance band: the union of 1-sigma ellipses along the mean, drawn as a filled strip."""
    from matplotlib.patches import Ellipse

    ax.plot(mean[:, 0], mean[:, 1], "--", color=color, lw=1.5, label=label, zorder=3)
    for t in range(0, mean.shape[0], max(1, mean.shape[0] // 60)):
        vals, vecs = np.linalg.eigh(cov[t, :2, :2])
        vals = np.clip(vals, 0, None)
        ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
        ax.add_patch(Ellipse(mean[t, :2], 2 * nsig * np.sqrt(vals[1]), 2 * nsig * np.sqrt(vals[0]), angle=ang,
                             facecolor=color, edgecolor="none", alpha=0.07, zorder=2))


def plot_model_2d(
    ax,
    model=None,
    *,
    successful: Any = None,
    failed: Any = None,
    reproductions: Mapping[str, Any] | None = None,
    constraints: Mapping[int, Any] | None = None,
    obstacle: Any = None,
    show_gmr: bool = True,
    title: str | None = None,
) -> None:
    """Draw a 2D TLFSD scene on ``ax``.

    Successful demos green, failed red, GMR means dashed with 1-sigma bands, reproductions in
    solid colours, constraints as black markers, the (hidden) obstacle hatched grey.
    """
    S = _np(successful if successful is not None else (model.successful_ if model is not None else np.zeros((0, 1, 2))))
    F = _np(failed if failed is not None else (model.failed_ if model is not None else np.zeros((0, 1, 2))))
    if obstacle is not None:
        draw_box_2d(ax, obstacle)
    for i, d in enumerate(S):
        ax.plot(d[:, 0], d[:, 1], color="#2ca02c", lw=1.2, alpha=0.9, label="successful demos" if i == 0 else None)
    for i, d in enumerate(F):
        ax.plot(d[:, 0], d[:, 1], color="#d62728", lw=1.2, alpha=0.9, label="failed demos" if i == 0 else None)
    if model is not None and show_gmr and model.is_fitted:
        if model.successful_.shape[0]:
            m, c = model.gmr("successful")
            _band(ax, _np(m), _np(c), "#2ca02c", "successful GMR mean ±1σ")
        if model.failed_.shape[0]:
            m, c = model.gmr("failed")
            _band(ax, _np(m), _np(c), "#d62728", "failed GMR mean ±1σ")
    for k, (name, X) in enumerate((reproductions or {}).items()):
        X = _np(X)
        ax.plot(X[:, 0], X[:, 1], color=_COLORS[k % len(_COLORS)], lw=2.4, label=name, zorder=5)
    if constraints:
        pts = np.stack([_np(v) for v in constraints.values()])
        ax.plot(pts[:, 0], pts[:, 1], "ko", ms=7, mfc="white", mew=2, label="constraints", zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
