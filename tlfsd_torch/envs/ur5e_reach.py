"""A kinematic UR5e whose tool must reach a goal past a hidden box, driven in joint space.

The planning state is the six joint angles (rad, UR order, see :mod:`tlfsd_torch.kinematics`);
the action is the next joint target (rad), moved to with a speed limit of ``max_step`` rad per
step (Euclidean norm over the six joints). The tool (``tool0``, pointing down) starts in a ball of
radius 4 cm around ``A = (0.45, -0.2, 0.3)`` m and must reach ``B = (0.45, 0.2, 0.3)`` m (in ROS
``base_link``) within 1 cm, without the tool point touching a box centred on the chord,
``(0.45, 0, 0.3)`` m with half extents ``(0.06, 0.04, 0.06)`` m (x across, y along the chord, z
up). Only the tool point is checked against the box (the links are not); a step's tool path is
the FK of the straight joint-space move, checked on ``substeps`` sub-segments.

Observation: ``"agent_pos"`` joints (6,), ``"tool_pos"`` tool position (3,) m, ``"phase"`` (1,).
``goal`` is the joint configuration of the goal (closed-form IK of ``B`` with the tool down, on
the branch of the nominal start), so that a joint-space plan can pin it.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from ..errors import InputError
from ..geometry import Box
from ..kinematics import UR5E_DH, UR5e
from .base import ReachEnv, sample_ball

__all__ = ["UR5eReachEnv"]

_A = np.array([0.45, -0.2, 0.3])
_B = np.array([0.45, 0.2, 0.3])


@functools.lru_cache(maxsize=1)
def _shared_robot() -> UR5e:
    """One UR5e model per process: building its chain costs ~50 ms, and a vector env makes many envs."""
    return UR5e(base_frame="base_link")


_NOMINAL: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # (start, goal) -> their joints (_nominal_joints)


def _dh_positions(Q: np.ndarray) -> np.ndarray:
    """Origins of DH frames 0..6 (frame 6 = ``tool0``) in ROS ``base_link`` (m), ``(..., 7, 3)``.

    Same product as :func:`tlfsd_torch.kinematics.dh_transform` over the UR5e table, batched in
    NumPy; ``base_link`` is DH frame 0 rotated by pi about z.
    """
    lead = Q.shape[:-1]
    T = np.broadcast_to(np.eye(4), (*lead, 4, 4)).copy()
    pts = [T[..., :3, 3].copy()]
    for i in range(6):
        d, a, al = UR5E_DH["d"][i], UR5E_DH["a"][i], UR5E_DH["alpha"][i]
        ct, st = np.cos(Q[..., i]), np.sin(Q[..., i])
        ca, sa = math.cos(al), math.sin(al)
        A = np.zeros((*lead, 4, 4))
        A[..., 0, 0], A[..., 0, 1], A[..., 0, 2], A[..., 0, 3] = ct, -st * ca, st * sa, a * ct
        A[..., 1, 0], A[..., 1, 1], A[..., 1, 2], A[..., 1, 3] = st, ct * ca, -ct * sa, a * st
        A[..., 2, 1], A[..., 2, 2], A[..., 2, 3] = sa, ca, d
        A[..., 3, 3] = 1.0
        T = T @ A
        pts.append(T[..., :3, 3].copy())
    return np.stack(pts, axis=-2) * np.array([-1.0, -1.0, 1.0])


class UR5eReachEnv(ReachEnv):
    """Kinematic UR5e reaching task in joint space (see the module doc).

    Parameters
    ----------
    horizon : int
        Nominal steps ``H``.
    start_center, goal_position : array-like (3,), optional
        Nominal tool start ``A`` and goal ``B`` (m, ``base_link``).
    obstacle : Box, optional
        The hidden box (m).
    start_radius : float
        Radius (m) of the ball the tool start is drawn from.
    max_step : float
        Largest joint move per step (rad, Euclidean over the joints).
    goal_tolerance : float
        Tool distance to ``B`` (m) that counts as reached.
    substeps : int
        Sub-segments of each step's tool path checked against the box.
    render_mode : {"rgb_array", None}
    """

    def __init__(self, *, horizon: int = 50, start_center: Any = None, goal_position: Any = None,
                 obstacle: Box | None = None, start_radius: float = 0.04, max_step: float = 0.2,
                 goal_tolerance: float = 0.01, substeps: int = 4, render_mode: str | None = None):
        self.robot = _shared_robot()
        self._fk_cache: tuple[bytes, np.ndarray] = (b"", np.zeros(3))
        self.start_position = _A.copy() if start_center is None else np.asarray(start_center, dtype=np.float64)
        self.goal_position = _B.copy() if goal_position is None else np.asarray(goal_position, dtype=np.float64)
        self.obstacle = obstacle if obstacle is not None else Box(
            center=0.5 * (self.start_position + self.goal_position), half_extents=[0.06, 0.04, 0.06],
            rotation=np.eye(3))
        if self.obstacle.n != 3:
            raise InputError("the UR5e obstacle must be a 3-D Box")
        if not isinstance(substeps, int) or substeps < 1:
            raise InputError(f"substeps must be a positive int, got {substeps!r}")
        self.substeps = substeps
        self.cartesian_radius = float(start_radius)
        q_a, q_b = self._nominal_joints(tuple(self.start_position), tuple(self.goal_position))
        self._q_a = q_a
        # guard: the NumPy FK of the env agrees with the kinematics module's (pytorch-kinematics) FK
        q_test = np.stack([q_a, q_b, q_a + 0.3])
        ref = self.robot.fk_position(torch.as_tensor(q_test)).cpu().numpy()
        if not np.allclose(self.to_cartesian(q_test), ref, atol=1e-12, rtol=0):
            raise RuntimeError("UR5eReachEnv: DH forward kinematics disagrees with tlfsd_torch.kinematics.UR5e")
        lim = 2.0 * math.pi
        super().__init__(q_a, q_b, np.full(6, -lim), np.full(6, lim), horizon=horizon, start_radius=0.0,
                         max_step=max_step, goal_tolerance=goal_tolerance, render_mode=render_mode)
        self.start_radius = float(start_radius)  # Cartesian (m): the tool start ball

    # ------------------------------------------------------------------ kinematics
    def _nominal_joints(self, a: tuple, b: tuple) -> tuple[np.ndarray, np.ndarray]:
        """Joints of the nominal start and of the goal (cached per layout: every vector sub-env asks)."""
        if (a, b) not in _NOMINAL:
            q_a = self._ik(np.array(a)[None])[0]
            q_b = self._ik(np.stack([np.array(a), np.array(b)]), dense=True)[-1]
            _NOMINAL[(a, b)] = (q_a, q_b)
        q_a, q_b = _NOMINAL[(a, b)]
        return q_a.copy(), q_b.copy()

    def _ik(self, P: np.ndarray, dense: bool = False) -> np.ndarray:
        """Joint trajectory ``(T, 6)`` for tool positions ``(T, 3)`` (tool down, start branch)."""
        P = np.asarray(P, dtype=np.float64)
        if dense and P.shape[0] > 1:  # fine steps so that the IK continues on one branch
            s = np.linspace(0.0, 1.0, 64)[:, None]
            P = np.concatenate([P[i] * (1 - s) + P[i + 1] * s for i in range(P.shape[0] - 1)])
        seed = getattr(self, "_q_a", None)
        res = self.robot.trajectory_ik(torch.as_tensor(P), seed=None if seed is None else torch.as_tensor(seed),
                                       on_failure="raise", max_joint_step=None)
        return res.joints.cpu().numpy()

    def to_cartesian(self, Q: np.ndarray) -> np.ndarray:
        """Tool positions ``(..., 3)`` (m) of joint configurations ``(..., 6)`` (rad).

        The env steps call this several times per step, so it multiplies the UR5e's DH table
        (:data:`~tlfsd_torch.kinematics.UR5E_DH`) in NumPy rather than going through
        pytorch-kinematics (about 50x faster per call); the constructor checks it against
        :meth:`UR5e.fk_position` to 1e-12 m.
        """
        Q = np.asarray(Q, dtype=np.float64)
        if Q.ndim == 1:  # a step asks for the new state's tool position up to three times: keep the last one
            key = Q.tobytes()
            if self._fk_cache[0] != key:
                self._fk_cache = (key, _dh_positions(Q)[-1])
            return self._fk_cache[1].copy()
        return _dh_positions(Q)[..., -1, :]

    def to_planning(self, X: np.ndarray) -> np.ndarray:
        """Joint trajectory ``(T, 6)`` (rad) of a tool path ``(T, 3)`` (m), tool down, continuous."""
        return self._ik(np.asarray(X, dtype=np.float64))

    def sample_start(self, rng: np.random.Generator) -> np.ndarray:
        """Joint start ``(6,)``: IK of a tool position uniform in the start ball, float32-exact."""
        for _ in range(100):
            p = sample_ball(rng, self.start_position, self.cartesian_radius)
            q = self._ik(p[None])[0].astype(np.float32).astype(np.float64)
            if self._start_ok(q):
                return q
        raise InputError("could not draw a start outside the obstacle")

    def demo_geometry(self) -> dict[str, Any]:
        return {"start_center": self.start_position.copy(), "start_radius": self.cartesian_radius,
                "goal": self.goal_position.copy(), "obstacle": self.obstacle}

    @property
    def goal_tolerance_cartesian(self) -> float:
        return self.goal_tolerance

    def _reached(self, q: np.ndarray) -> bool:
        return bool(np.linalg.norm(self.to_cartesian(q) - self.goal_position) <= self.goal_tolerance)

    def _tool_path(self, X: np.ndarray) -> np.ndarray:
        """Tool positions along straight joint moves between the rows of ``X (T, 6)``: ``(substeps (T-1) + 1, 3)``."""
        if X.shape[0] == 1:
            return self.to_cartesian(X)
        s = np.linspace(0.0, 1.0, self.substeps + 1)[:-1]
        Q = (X[:-1, None] * (1 - s)[None, :, None] + X[1:, None] * s[None, :, None]).reshape(-1, 6)
        return self.to_cartesian(np.concatenate([Q, X[-1:]]))

    def _path_hits(self, X: np.ndarray) -> bool:
        P = self._tool_path(X)
        if P.shape[0] == 1:
            return bool(self.obstacle.contains(P[0]))
        return bool(np.any(self.obstacle.segment_intersects(P[:-1], P[1:])))

    def _segment_hits(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        return self._path_hits(np.stack([q0, q1]))

    # ------------------------------------------------------------------ observation
    def _extra_spaces(self) -> dict[str, spaces.Space]:
        return {"tool_pos": spaces.Box(-1.5, 1.5, shape=(3,), dtype=np.float64)}

    def _extra_obs(self, q: np.ndarray) -> dict[str, np.ndarray]:
        return {"tool_pos": np.clip(self.to_cartesian(q), -1.5, 1.5)}

    # ------------------------------------------------------------------ rendering
    def _joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Origins of the DH frames 0..6 in ``base_link`` (m), ``(7, 3)``, for drawing the arm."""
        return _dh_positions(np.asarray(q, dtype=np.float64))

    def _figsize(self) -> tuple[float, float]:
        return (7.0, 3.2)

    def _setup_axes(self, fig: Any) -> Any:
        from matplotlib.patches import Rectangle

        axes = fig.subplots(1, 2, squeeze=False)[0]
        views = [(1, 0, "top view"), (1, 2, "side view")]
        arts = []
        c, h = self.obstacle.center, self.obstacle.half_extents  # axis-aligned by default; drawn as its bounds
        lo = c - np.abs(self.obstacle.rotation) @ h
        hi = c + np.abs(self.obstacle.rotation) @ h
        names = "xyz"
        for ax, (i, j, title) in zip(axes, views, strict=True):
            ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], color="0.45", alpha=0.8))
            ax.plot(self.goal_position[i], self.goal_position[j], "*", color="tab:green", ms=12)
            (arm,) = ax.plot([], [], "-o", color="0.2", lw=2, ms=3)
            (line,) = ax.plot([], [], "-", color="tab:blue", lw=1.5)
            (dot,) = ax.plot([], [], "o", color="tab:blue", ms=6)
            ax.set_xlim(-0.5, 0.5)
            ax.set_ylim(-0.1, 0.9) if j == 0 else ax.set_ylim(-0.1, 0.9)
            ax.set_aspect("equal")
            ax.set_xlabel(f"{names[i]} (m)")
            ax.set_ylabel(f"{names[j]} (m)")
            ax.set_title(title, fontsize=9)
            arts.append((arm, line, dot, i, j))
        title = fig.suptitle("")
        fig.tight_layout()
        return arts, title

    def _draw(self, artists: Any) -> None:
        arts, title = artists
        P = self.to_cartesian(self.path)
        J = self._joint_positions(self._q)
        for arm, line, dot, i, j in arts:
            arm.set_data(J[:, i], J[:, j])
            line.set_data(P[:, i], P[:, j])
            dot.set_data(P[-1:, i], P[-1:, j])
            dot.set_color("tab:red" if self._collided else "tab:blue")
        state = "collided" if self._collided else ("reached" if self._done else "")
        title.set_text(f"step {self._k}/{self.horizon} {state}")
