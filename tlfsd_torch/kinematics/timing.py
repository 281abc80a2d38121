"""Time parameterisation of joint paths: waypoints -> a timed trajectory within velocity limits.

The geometric path is the piecewise-linear interpolation of the joint waypoints. Its path
parameter ``sigma`` in [0, 1] advances on each segment in proportion to the segment's minimum time
under the velocity limits, ``c_k = max_j |dq_jk| / v_j``, so that one time law ``sigma(t)`` loads
every segment equally. With ``profile="min_jerk"`` (default) ``sigma(t) = 10 u^3 - 15 u^4 + 6 u^5``,
``u = t / D``: the arm starts and ends at rest, and the peak joint speed is ``1.875 C / D`` times the
limit (``C = sum_k c_k``); ``profile="linear"`` runs at constant ``sigma`` rate (speed ``C / D`` times
the limit, non-zero at both ends). Acceleration limits are not modelled (Universal Robots publishes
none per joint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError, TooFewPointsError
from .exceptions import VelocityLimitError

__all__ = ["JointTrajectory", "time_parameterize", "UR5E_MAX_JOINT_VELOCITY"]

# UR5e technical specification: 180 deg/s for every joint (also ur_description's joint_limits.yaml).
UR5E_MAX_JOINT_VELOCITY = math.pi

_PEAK = {"min_jerk": 1.875, "linear": 1.0}  # max of d sigma / d u


def _sigma(u: Tensor, profile: str) -> Tensor:
    u = u.clamp(0.0, 1.0)
    if profile == "linear":
        return u
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _dsigma(u: Tensor, profile: str) -> Tensor:
    inside = (u >= 0) & (u <= 1)
    if profile == "linear":
        return torch.where(inside, torch.ones_like(u), torch.zeros_like(u))
    uc = u.clamp(0.0, 1.0)
    return torch.where(inside, 30.0 * uc * uc * (1.0 - uc) ** 2, torch.zeros_like(u))


@dataclass
class JointTrajectory:
    """A timed joint trajectory.

    Attributes
    ----------
    times : Tensor (N,)
        Seconds from the start, non-decreasing (equal where consecutive waypoints coincide).
    positions : Tensor (N, 6)
        Joint angles (rad).
    velocities : Tensor (N, 6)
        Joint velocities (rad/s) of the time law at ``times`` (mean of the two adjacent segments'
        directions at a waypoint).
    duration : float
        Total time (s).
    velocity_limits : Tensor (6,)
        The limits (rad/s) the trajectory was built to respect.
    """

    times: Tensor
    positions: Tensor
    velocities: Tensor
    duration: float
    velocity_limits: Tensor
    _sigma_knots: Tensor
    _profile: str
    _path_time: float  # C = sum_k c_k (s): the path's duration at the limits with a linear time law

    def sample(self, t: Any) -> tuple[Tensor, Tensor]:
        """Joint positions ``(M, 6)`` (rad) and velocities ``(M, 6)`` (rad/s) at times ``t`` ``(M,)`` (s).

        Times outside ``[0, duration]`` hold the end points (zero velocity).
        """
        q = self.positions
        tt = torch.as_tensor(t, dtype=q.dtype).to(q.device).reshape(-1)
        if not bool(torch.isfinite(tt).all()):
            raise NonFiniteInputError("sample times hold NaN or inf")
        D = self.duration
        if D == 0:
            return q[-1:].expand(tt.shape[0], -1).clone(), q.new_zeros(tt.shape[0], q.shape[1])
        u = tt / D
        sig = _sigma(u, self._profile)
        knots = self._sigma_knots
        k = torch.searchsorted(knots, sig.contiguous(), right=True).clamp(1, knots.shape[0] - 1) - 1
        # skip zero-length segments (coincident waypoints): searchsorted(right=True) already lands past them
        width = knots[k + 1] - knots[k]
        safe = torch.where(width > 0, width, torch.ones_like(width))
        w = torch.where(width > 0, (sig - knots[k]) / safe, torch.zeros_like(sig)).unsqueeze(-1)
        pos = q[k] + w * (q[k + 1] - q[k])
        slope = torch.where((width > 0).unsqueeze(-1), (q[k + 1] - q[k]) / safe.unsqueeze(-1), 0.0)
        vel = slope * (_dsigma(u, self._profile) / D).unsqueeze(-1)
        return pos, vel

    def resample(self, fps: float) -> JointTrajectory:
        """The trajectory at a fixed rate: ``ceil(duration * fps) + 1`` frames at ``i / fps`` s, the last
        one clamped to ``duration`` (so the end pose is reached exactly).

        Returns
        -------
        JointTrajectory
            Uniform ``times`` (except possibly the last interval), ready for a fixed-fps dataset.
        """
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise InputError(f"fps must be a positive number, got {fps!r}")
        n = int(math.ceil(self.duration * fps - 1e-9)) + 1
        t = torch.arange(n, dtype=self.positions.dtype, device=self.positions.device) / fps
        t = t.clamp(max=self.duration)
        pos, vel = self.sample(t)
        return JointTrajectory(
            t, pos, vel, self.duration, self.velocity_limits, self._sigma_knots, self._profile, self._path_time
        )

    def to_lerobot_frames(self, fps: float) -> dict[str, Tensor]:
        """Frames for a LeRobot dataset at ``fps``: ``timestamp`` (N,) s, ``observation.state`` (N, 6) rad
        (the joints at each frame) and ``action`` (N, 6) rad (the joints commanded for the next frame;
        the last frame repeats its own). float32, as LeRobot stores them."""
        r = self.resample(fps)
        action = torch.cat([r.positions[1:], r.positions[-1:]], dim=0)
        return {
            "timestamp": r.times.to(torch.float32),
            "observation.state": r.positions.to(torch.float32),
            "action": action.to(torch.float32),
        }

    @property
    def peak_velocity_ratio(self) -> float:
        """Bound on ``|velocity| / limit`` over the trajectory (1 = at the limit): the segment that
        saturates the limits soonest, passed at the time law's peak rate. It is attained when that
        segment lies at the peak (mid-time for ``"min_jerk"``, anywhere for ``"linear"``)."""
        return self._path_time * _PEAK[self._profile] / self.duration if self.duration > 0 else 0.0


def time_parameterize(
    joints: Any,
    *,
    duration: float | None = None,
    max_velocity: Any = None,
    profile: Literal["min_jerk", "linear"] = "min_jerk",
) -> JointTrajectory:
    """Time a joint path (e.g. :attr:`IKResult.joints` of a reproduction).

    Parameters
    ----------
    joints : array-like (T, 6)
        Joint waypoints (rad), finite (no NaN rows: fix or drop failed IK points first).
    duration : float, optional
        Total time (s). Must not need more than ``max_velocity``; raises
        :class:`VelocityLimitError` naming the shortest feasible duration otherwise.
        Default: the shortest duration that respects ``max_velocity``.
    max_velocity : float or array-like (6,), optional
        Joint speed limits (rad/s); default the UR5e's 180 deg/s = pi rad/s for every joint. Pass a
        fraction of it (e.g. ``0.25 * pi``) for a slower, safer run.
    profile : {"min_jerk", "linear"}
        Time law, see the module doc. ``"min_jerk"`` starts and ends at rest.

    Returns
    -------
    JointTrajectory
        ``times`` (T,) s, ``positions`` (T, 6) rad (the waypoints), ``velocities`` (T, 6) rad/s.
    """
    if profile not in _PEAK:
        raise InputError(f"profile must be one of {tuple(_PEAK)}, got {profile!r}")
    q = torch.as_tensor(joints) if not isinstance(joints, Tensor) else joints
    if not q.is_floating_point():
        q = q.to(torch.float64)
    if q.ndim != 2 or q.shape[1] != 6:
        raise DimensionMismatchError(f"joints must have shape (T, 6), got {tuple(q.shape)}")
    if q.shape[0] < 2:
        raise TooFewPointsError(f"a joint path needs at least 2 waypoints, got {q.shape[0]}")
    if not bool(torch.isfinite(q).all()):
        raise NonFiniteInputError("joints hold NaN or inf (failed IK points?); fix or drop them before timing")
    vmax = torch.as_tensor(UR5E_MAX_JOINT_VELOCITY if max_velocity is None else max_velocity, dtype=q.dtype)
    vmax = vmax.to(q.device).expand(6).clone() if vmax.ndim == 0 else vmax.to(q.device)
    if vmax.shape != (6,) or not bool(torch.isfinite(vmax).all()) or not bool((vmax > 0).all()):
        raise InputError(f"max_velocity must be a positive number or 6 positive numbers (rad/s), got {vmax.tolist()}")
    c = (q.diff(dim=0).abs() / vmax).amax(-1)  # (T-1,) minimum time of each segment at the limits
    C = float(c.sum())
    D_min = C * _PEAK[profile]
    if duration is None:
        if C == 0:
            raise InputError("the joint path does not move; give duration= explicitly")
        D = D_min
    else:
        if not (isinstance(duration, int | float) and math.isfinite(duration) and duration >= 0):
            raise InputError(f"duration must be a non-negative number of seconds, got {duration!r}")
        D = float(duration)
        if D < D_min * (1 - 1e-12):
            raise VelocityLimitError(
                f"duration {D:.4g} s is too short: the path needs at least {D_min:.4g} s at max_velocity "
                f"{vmax.tolist()} rad/s with profile {profile!r}"
            )
    knots = (
        torch.cat([c.new_zeros(1), c.cumsum(0)]) / C
        if C > 0
        else torch.linspace(0, 1, q.shape[0], dtype=q.dtype, device=q.device)
    )
    knots[-1] = 1.0
    # waypoint times: invert sigma(u) = knot by bisection (sigma is monotone), batched over waypoints
    lo, hi = torch.zeros_like(knots), torch.ones_like(knots)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        below = _sigma(mid, profile) < knots
        lo, hi = torch.where(below, mid, lo), torch.where(below, hi, mid)
    u = 0.5 * (lo + hi)
    u[0], u[-1] = 0.0, 1.0
    times = u * D
    # velocity at waypoints: mean direction of the adjacent segments times the time law's rate
    dk = knots.diff()
    seg = torch.where((dk > 0).unsqueeze(-1), q.diff(dim=0) / torch.where(dk > 0, dk, 1.0).unsqueeze(-1), 0.0)
    slope = torch.cat([seg[:1], 0.5 * (seg[1:] + seg[:-1]), seg[-1:]], dim=0)
    vel = slope * (_dsigma(u, profile) / D).unsqueeze(-1) if D > 0 else torch.zeros_like(q)
    return JointTrajectory(times, q, vel, D, vmax, knots, profile, C)
