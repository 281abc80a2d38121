"""Figures of tasks: :func:`plot_task` (needs matplotlib)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import Box
from .task import Task

__all__ = ["plot_task"]

_COLOURS = ["tab:blue", "tab:purple", "tab:orange", "tab:cyan", "tab:brown", "tab:pink", "tab:olive"]


def plot_task(task: Task, reproductions: dict[str, Any] | None = None, ax: Any = None,
              show_witness: bool = False, legend: bool = True) -> Any:
    """Draw a task: successful demos green, failed red, the box grey, reproductions in colour.

    Parameters
    ----------
    task : Task
    reproductions : dict of str to array_like, shape (T, n), optional
        Named reproductions (NumPy arrays or CPU tensors), drawn with the start/goal markers.
    ax : matplotlib Axes, optional
        Where to draw (3-D axes for a 3-D task); a new figure is made when omitted.
    show_witness : bool
        Also draw the task's witness reproduction (dashed).
    legend : bool
        Add a legend.

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt

    n = task.n
    if ax is None:
        fig = plt.figure(figsize=(6.4, 5.2))
        ax = fig.add_subplot(111, projection="3d" if n == 3 else None)

    def line(X: Any, **kw: Any) -> None:
        X = np.asarray(X.detach().cpu() if hasattr(X, "detach") else X, dtype=np.float64)
        ax.plot(*[X[:, j] for j in range(n)], **kw)

    _draw_box(ax, task.obstacle)
    for i, D in enumerate(task.successful):
        line(D, color="tab:green", lw=1.4, alpha=0.85, label="successful" if i == 0 else None)
    for i, D in enumerate(task.failed):
        line(D, color="tab:red", lw=1.4, alpha=0.85, label="failed" if i == 0 else None)
    if show_witness and task.witness is not None:
        line(task.witness, color="k", lw=1.2, ls="--", label="witness")
    for i, (name, X) in enumerate((reproductions or {}).items()):
        line(X, color=_COLOURS[i % len(_COLOURS)], lw=2.0, label=name)
    st, gl = task.start, task.goal
    ax.plot(*[[st[j]] for j in range(n)], "o", color="k", ms=7, label="start")
    ax.plot(*[[gl[j]] for j in range(n)], "*", color="k", ms=11, label="goal")
    _set_limits(ax, task)
    variant = task.info.get("variant")
    ax.set_title(f"{task.kind}{' (' + variant + ')' if variant else ''}, n={n}, seed={task.seed}, "
                 f"scale={task.scale:.3g}", fontsize=9)
    if legend:
        ax.legend(fontsize=7, loc="best")
    return ax


def _draw_box(ax: Any, box: Box) -> None:
    """The hidden box: a polygon in 2-D, six faces in 3-D."""
    C = box.corners()
    if box.n == 2:
        from matplotlib.patches import Polygon

        ax.add_patch(Polygon(C[[0, 1, 3, 2]], closed=True, facecolor="0.6", edgecolor="0.35", alpha=0.6,
                             label="hidden obstacle"))
        return
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    faces = []
    for j in range(3):
        for sgn in (0, 1):
            idx = [k for k in range(8) if ((k >> (2 - j)) & 1) == sgn]
            quad = C[idx]
            # order the 4 corners of a face around its centre
            c = quad.mean(axis=0)
            ax_u = quad[1] - quad[0]
            ax_u /= np.linalg.norm(ax_u)
            nrm = box.rotation[:, j]
            ax_v = np.cross(nrm, ax_u)
            ang = np.arctan2((quad - c) @ ax_v, (quad - c) @ ax_u)
            faces.append(quad[np.argsort(ang)])
    ax.add_collection3d(Poly3DCollection(faces, facecolor="0.6", edgecolor="0.35", alpha=0.35))


def _set_limits(ax: Any, task: Task) -> None:
    """Equal aspect in 2-D; in 3-D a cube around the demos and the box."""
    if task.n == 2:
        ax.set_aspect("equal", adjustable="datalim")
        return
    pts = np.concatenate([*task.successful, *task.failed, task.obstacle.corners()])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, r = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    ax.set_xlim(mid[0] - r, mid[0] + r)
    ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
