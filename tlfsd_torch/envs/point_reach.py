"""A point robot reaching a goal past a hidden box obstacle, in 2-D or 3-D.

Default layout (units: the start-goal distance is 1): nominal start ``A = 0``, goal ``B = e1``,
an axis-aligned box centred at ``0.5 e1`` straddling the straight line ``A-B`` (half extents
``(0.1, 0.15)`` in 2-D, ``(0.1, 0.15, 0.15)`` in 3-D), starts drawn uniformly from the ball of
radius 0.1 around ``A``, workspace ``[-0.5, 1.5] x [-0.75, 0.75]^(n-1)``, horizon 50 steps, speed
limit 0.25 per step, goal tolerance 0.02. The obstacle is not in the observation; it is drawn in
the rendered frames. See :mod:`tlfsd_torch.envs.base` for the step semantics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry import Box
from .base import ReachEnv

__all__ = ["PointReachEnv", "default_obstacle", "scene_kwargs", "MAX_STEP", "GOAL_TOLERANCE"]

MAX_STEP = 0.25  # default speed limit per step, in units of the start-goal distance
GOAL_TOLERANCE = 0.02  # default distance to the goal that counts as reached, same units


def default_obstacle(dim: int) -> Box:
    """The default hidden box of :class:`PointReachEnv` for ``dim`` = 2 or 3."""
    if dim == 2:
        return Box(center=[0.5, 0.0], half_extents=[0.1, 0.15], rotation=np.eye(2))
    return Box(center=[0.5, 0.0, 0.0], half_extents=[0.1, 0.15, 0.15], rotation=np.eye(3))


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _hull(P: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points ``(m, 2)`` in counter-clockwise order (monotone chain)."""
    P = np.unique(P, axis=0)
    if P.shape[0] < 3:
        return P

    def half(points):
        out: list[np.ndarray] = []
        for p in points:
            while len(out) >= 2 and _cross(out[-1] - out[-2], p - out[-2]) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(P), half(P[::-1])
    return np.array(lower[:-1] + upper[:-1])


class PointReachEnv(ReachEnv):
    """Point robot in ``dim`` = 2 or 3 dimensions; the action is the next target position.

    Parameters
    ----------
    dim : {2, 3}
    horizon : int
        Steps ``H`` of the nominal motion (a plan of ``H + 1`` points).
    obstacle : Box, optional
        The hidden box (default :func:`default_obstacle`).
    start_center, goal : array-like ``(dim,)``, optional
        Nominal start (default origin) and goal (default ``e1``), in the task's units.
    start_radius, max_step, goal_tolerance : float
        See :class:`~tlfsd_torch.envs.base.ReachEnv` (units of the positions).
    render_mode : {"rgb_array", None}
    """

    def __init__(self, dim: int = 2, *, horizon: int = 50, obstacle: Box | None = None,
                 start_center: Any = None, goal: Any = None, start_radius: float = 0.1, max_step: float = MAX_STEP,
                 goal_tolerance: float = GOAL_TOLERANCE, render_mode: str | None = None):
        if dim not in (2, 3):
            raise InputError(f"dim must be 2 or 3, got {dim!r}")
        self.obstacle = obstacle if obstacle is not None else default_obstacle(dim)
        if self.obstacle.n != dim:
            raise InputError(f"obstacle is {self.obstacle.n}-dimensional, the env {dim}-dimensional")
        a = np.zeros(dim) if start_center is None else np.asarray(start_center, dtype=np.float64)
        b = np.eye(dim)[0] if goal is None else np.asarray(goal, dtype=np.float64)
        low = np.array([-0.5] + [-0.75] * (dim - 1))
        high = np.array([1.5] + [0.75] * (dim - 1))
        super().__init__(a, b, low, high, horizon=horizon, start_radius=start_radius, max_step=max_step,
                         goal_tolerance=goal_tolerance, render_mode=render_mode)
        if self.obstacle.contains(self.goal):
            raise InputError("the goal lies inside the obstacle")

    def _segment_hits(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        return bool(self.obstacle.segment_intersects(q0, q1)[0])

    def _path_hits(self, X: np.ndarray) -> bool:
        return bool(np.any(self.obstacle.segment_intersects(X[:-1], X[1:]))) if X.shape[0] > 1 else \
            self._segment_hits(X[0], X[0])

    # ------------------------------------------------------------------ rendering
    def _views(self) -> list[tuple[int, int]]:
        return [(0, 1)] if self.n == 2 else [(0, 1), (0, 2)]

    def _figsize(self) -> tuple[float, float]:
        return (4.0, 3.0) if self.n == 2 else (7.0, 3.0)

    def _setup_axes(self, fig: Any) -> Any:
        from matplotlib.patches import Polygon

        views = self._views()
        axes = fig.subplots(1, len(views), squeeze=False)[0]
        arts = []
        names = "xyz"
        corners = self.obstacle.corners()
        for ax, (i, j) in zip(axes, views, strict=True):
            ax.add_patch(Polygon(_hull(corners[:, [i, j]]), closed=True, color="0.45", alpha=0.8))
            ax.plot(self.goal[i], self.goal[j], "*", color="tab:green", ms=12)
            ax.add_patch(_circle(self.start_center[[i, j]], self.start_radius))
            (line,) = ax.plot([], [], "-", color="tab:blue", lw=1.5)
            (dot,) = ax.plot([], [], "o", color="tab:blue", ms=6)
            ax.set_xlim(self.low[i], self.high[i])
            ax.set_ylim(self.low[j], self.high[j])
            ax.set_aspect("equal")
            ax.set_xlabel(names[i])
            ax.set_ylabel(names[j])
            arts.append((line, dot, i, j))
        title = fig.suptitle("")
        fig.tight_layout()
        return arts, title

    def _draw(self, artists: Any) -> None:
        arts, title = artists
        P = self.path
        for line, dot, i, j in arts:
            line.set_data(P[:, i], P[:, j])
            dot.set_data(P[-1:, i], P[-1:, j])
            dot.set_color("tab:red" if self._collided else "tab:blue")
        state = "collided" if self._collided else ("reached" if self._done else "")
        title.set_text(f"step {self._k}/{self.horizon} {state}")


def _circle(c: np.ndarray, r: float) -> Any:
    from matplotlib.patches import Circle

    return Circle(tuple(c), r, fill=False, ls="--", color="0.5")


def scene_kwargs(scene: Any) -> dict[str, Any]:
    """:class:`PointReachEnv` keyword arguments for the scene of a dataset the project generated.

    ``scene`` is the dataset folder or its ``tlfsd_task.json`` (``data/generate.py`` writes it):
    the hidden box, the goal, the start ball (centre the novel starts' mean, radius their largest
    distance from it), and :data:`MAX_STEP` and :data:`GOAL_TOLERANCE` times the scene's
    start-goal distance ``scale_m``. Raises :class:`~tlfsd_torch.errors.InputError` for a missing
    or incomplete file.
    """
    import json
    from pathlib import Path

    path = Path(scene)
    path = path / "tlfsd_task.json" if path.is_dir() else path
    if not path.is_file():
        raise InputError(f"no scene file at {path} (give a generated dataset folder or its tlfsd_task.json)")
    meta = json.loads(path.read_text())
    try:
        box, starts = meta["obstacle_box"], np.asarray(meta["novel_starts"], dtype=np.float64)
        goal, scale = np.asarray(meta["goal"], dtype=np.float64), float(meta["scale_m"])
    except KeyError as e:
        raise InputError(f"{path} lacks {e} (not a scene of the project's generators)") from None
    centre = starts.mean(0)
    return {"obstacle": Box(np.asarray(box["center"]), np.asarray(box["half_extents"]), np.asarray(box["rotation"])),
            "start_center": centre, "goal": goal,
            "start_radius": float(np.linalg.norm(starts - centre, axis=-1).max()),
            "max_step": MAX_STEP * scale, "goal_tolerance": GOAL_TOLERANCE * scale}
