"""Shared mechanics of the reaching environments: a kinematic state stepped towards target points.

Every environment here has a *planning state* ``q`` (a point's position, or a UR5e's joint angles)
that a trajectory model plans in, a fixed goal ``q*`` in that space, a hidden obstacle, and a
nominal horizon of ``H`` steps. The action is the **next target** state (absolute, same units as
``q``): the state moves to it, limited to ``max_step`` per step (a speed limit, Euclidean norm in
the planning space), and clipped to the workspace. A policy that follows a planned trajectory
``X`` of ``H + 1`` points therefore sends ``X[k + 1]`` at step ``k``.

Observation (a :class:`gymnasium.spaces.Dict`, float64):

``"agent_pos"``
    The planning state ``q``, shape ``(n,)``. (The key is the one LeRobot maps to
    ``observation.state``.)
``"phase"``
    ``k / H`` clipped to ``[0, 1]``, shape ``(1,)``: the step counter as a phase.

plus environment-specific keys (the UR5e's tool position).

An episode *terminates* when the state comes within ``goal_tolerance`` of the goal (success,
unless it touched the obstacle before) or when a step touches the obstacle (failure, at once).
``info["is_success"]`` is True only on the step that reaches the goal without any contact. The
registered ids wrap the env in a TimeLimit of ``H + H // 5`` steps (slack for a speed-limited
follower). Reward: 1 on success, 0 otherwise.

The start is drawn on ``reset`` from a ball around the nominal start (``start_radius``) and
rounded to float32, so that a float32 pipeline (LeRobot) sees exactly the start a float64 policy
sees.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError

__all__ = ["ReachEnv", "sample_ball"]


def sample_ball(rng: np.random.Generator, center: np.ndarray, radius: float) -> np.ndarray:
    """A point uniformly distributed in the ball ``|x - center| <= radius``, shape ``(n,)``."""
    n = center.shape[0]
    v = rng.standard_normal(n)
    v /= max(float(np.linalg.norm(v)), 1e-300)
    return center + radius * rng.uniform() ** (1.0 / n) * v


class ReachEnv(gym.Env):
    """Base class: subclasses define the geometry (``_segment_hits``, ``_extra_obs``, drawing).

    Parameters
    ----------
    start_center, goal : ndarray ``(n,)``
        Nominal start and the goal, planning-space units.
    low, high : ndarray ``(n,)``
        Workspace bounds of the planning state (and of the action).
    horizon : int
        Nominal number of steps ``H``; a plan of ``H + 1`` points is followed one point per step.
    start_radius : float
        Radius of the ball the start is drawn from (planning-space units).
    max_step : float
        Largest move per step (planning-space units, Euclidean).
    goal_tolerance : float
        Distance to the goal that counts as reached.
    render_mode : {"rgb_array", None}
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    task_description = "reach the goal without touching the hidden obstacle"

    def __init__(self, start_center: np.ndarray, goal: np.ndarray, low: np.ndarray, high: np.ndarray, *,
                 horizon: int, start_radius: float, max_step: float, goal_tolerance: float,
                 render_mode: str | None = None):
        self.start_center = np.asarray(start_center, dtype=np.float64).reshape(-1)
        self.goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        n = self.start_center.shape[0]
        if self.goal.shape != (n,):
            raise DimensionMismatchError(f"goal has shape {self.goal.shape}; the start has {n} coordinates")
        if not isinstance(horizon, int | np.integer) or horizon < 2:
            raise InputError(f"horizon must be an int >= 2 (steps per episode), got {horizon!r}")
        for name, v in (("start_radius", start_radius), ("max_step", max_step), ("goal_tolerance", goal_tolerance)):
            if not np.isfinite(v) or v < 0 or (name != "start_radius" and v == 0):
                raise InputError(f"{name} must be a finite {'non-negative' if name == 'start_radius' else 'positive'} "
                                 f"number, got {v!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.n = n
        self.horizon = int(horizon)
        self.start_radius = float(start_radius)
        self.max_step = float(max_step)
        self.goal_tolerance = float(goal_tolerance)
        self.render_mode = render_mode
        self.low = np.asarray(low, dtype=np.float64).reshape(n)
        self.high = np.asarray(high, dtype=np.float64).reshape(n)
        self.action_space = spaces.Box(self.low, self.high, dtype=np.float64)
        obs = {"agent_pos": spaces.Box(self.low, self.high, dtype=np.float64),
               "phase": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64)}
        obs.update(self._extra_spaces())
        self.observation_space = spaces.Dict(obs)
        self._q = self.start_center.copy()
        self._path: list[np.ndarray] = [self._q.copy()]
        self._k = 0
        self._collided = False
        self._done = False
        self._figure: Any = None

    # ------------------------------------------------------------------ geometry hooks
    def _extra_spaces(self) -> dict[str, spaces.Space]:
        return {}

    def _extra_obs(self, q: np.ndarray) -> dict[str, np.ndarray]:
        return {}

    def _segment_hits(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """Whether moving the state from ``q0`` to ``q1`` (straight in the planning space) touches the obstacle."""
        raise NotImplementedError

    def _path_hits(self, X: np.ndarray) -> bool:
        """Whether the polyline ``X (T, n)`` touches the obstacle (default: segment by segment)."""
        return any(self._segment_hits(X[i], X[i + 1]) for i in range(X.shape[0] - 1))

    def _reached(self, q: np.ndarray) -> bool:
        """Whether state ``q`` counts as at the goal (default: within ``goal_tolerance`` in the planning space)."""
        return bool(np.linalg.norm(q - self.goal) <= self.goal_tolerance)

    def _start_ok(self, q: np.ndarray) -> bool:
        return not self._segment_hits(q, q)

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start state ``(n,)``: uniform in the start ball, in the workspace, off the obstacle, float32-exact."""
        for _ in range(100):
            q = sample_ball(rng, self.start_center, self.start_radius)
            q = np.clip(q, self.low, self.high).astype(np.float32).astype(np.float64)
            if self._start_ok(q):
                return q
        raise InputError("could not draw a start outside the obstacle: the start ball lies inside it")

    # ------------------------------------------------------------------ Cartesian view (demonstrators)
    def to_cartesian(self, Q: np.ndarray) -> np.ndarray:
        """Cartesian positions ``(..., d)`` of planning states ``(..., n)`` (identity for a point)."""
        return np.asarray(Q, dtype=np.float64)

    def to_planning(self, X: np.ndarray) -> np.ndarray:
        """Planning-space trajectory ``(T, n)`` of a Cartesian one ``(T, d)`` (identity for a point)."""
        return np.asarray(X, dtype=np.float64)

    def cartesian_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start drawn like :meth:`reset` draws one, in Cartesian coordinates ``(d,)``."""
        return self.to_cartesian(self.sample_start(rng))

    @property
    def goal_tolerance_cartesian(self) -> float:
        """Goal tolerance in Cartesian units (the planning-space one for a point)."""
        return self.goal_tolerance

    def demo_geometry(self) -> dict[str, Any]:
        """What a person sees: ``start_center``, ``start_radius``, ``goal`` (Cartesian) and ``obstacle`` (Box)."""
        return {"start_center": self.to_cartesian(self.start_center), "start_radius": self.start_radius,
                "goal": self.to_cartesian(self.goal), "obstacle": self.obstacle}

    # ------------------------------------------------------------------ success test
    def path_success(self, X: Any) -> bool:
        """The environment's success test on a whole trajectory.

        Parameters
        ----------
        X : array-like ``(T, n)``
            Planning-space states, visited in order (straight moves between them).

        Returns
        -------
        bool
            True when no move touches the obstacle and the last state is within ``goal_tolerance``
            of the goal. This is the test :meth:`step` applies step by step (speed limit aside).
        """
        X = np.asarray(X.detach().cpu() if hasattr(X, "detach") else X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n:
            raise DimensionMismatchError(f"trajectory has shape {X.shape}; expected (T, {self.n})")
        if not np.all(np.isfinite(X)):
            raise NonFiniteInputError("trajectory holds NaN or inf")
        if self._path_hits(X):
            return False
        return self._reached(X[-1])

    # ------------------------------------------------------------------ gym API
    def _obs(self) -> dict[str, np.ndarray]:
        o = {"agent_pos": self._q.copy(),
             "phase": np.array([min(self._k / self.horizon, 1.0)], dtype=np.float64)}
        o.update(self._extra_obs(self._q))
        return o

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw a start (``options={"start": q0}`` fixes it) and return ``(observation, info)``."""
        super().reset(seed=seed)
        if options and options.get("start") is not None:
            q = np.asarray(options["start"], dtype=np.float64).reshape(-1)
            if q.shape != (self.n,):
                raise DimensionMismatchError(f"options['start'] has shape {q.shape}; expected ({self.n},)")
        else:
            q = self.sample_start(self.np_random)
        self._q = q
        self._path = [q.copy()]
        self._k = 0
        self._collided = False
        self._done = False
        return self._obs(), {"is_success": False}

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.n,):
            raise DimensionMismatchError(f"action has shape {np.shape(action)}; expected ({self.n},): the next target")
        if not np.all(np.isfinite(a)):
            raise NonFiniteInputError("action holds NaN or inf")
        target = np.clip(a, self.low, self.high)
        d = target - self._q
        dist = float(np.linalg.norm(d))
        if dist > self.max_step:  # speed limit: move max_step towards the target
            d *= self.max_step / dist
        q1 = np.clip(self._q + d, self.low, self.high)
        hit = self._segment_hits(self._q, q1)
        self._collided = self._collided or hit
        self._q = q1
        self._path.append(q1.copy())
        self._k += 1
        reached = self._reached(q1)
        success = reached and not self._collided
        terminated = bool(hit or reached)
        self._done = terminated
        info = {"is_success": success, "collided": self._collided}
        return self._obs(), float(success), terminated, False, info

    @property
    def task(self) -> str:
        """Task string (LeRobot's rollout reads ``task`` / ``task_description``)."""
        return self.task_description

    @property
    def path(self) -> np.ndarray:
        """States visited in this episode, ``(k + 1, n)``."""
        return np.stack(self._path)

    # ------------------------------------------------------------------ rendering
    def render(self):
        """An ``(H_px, W_px, 3)`` uint8 frame (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        if self._figure is None:
            import matplotlib

            matplotlib.use("Agg", force=False)
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=self._figsize(), dpi=80)
            FigureCanvasAgg(fig)
            self._figure = (fig, self._setup_axes(fig))
        fig, artists = self._figure
        self._draw(artists)
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def _figsize(self) -> tuple[float, float]:
        return (4.0, 3.0)

    def _setup_axes(self, fig: Any) -> Any:
        raise NotImplementedError

    def _draw(self, artists: Any) -> None:
        raise NotImplementedError

    def close(self):
        self._figure = None
        super().close()
