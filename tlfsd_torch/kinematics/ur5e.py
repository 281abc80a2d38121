"""UR5e forward kinematics (pytorch-kinematics, float64) and trajectory inverse kinematics.

Frames (see ``ur5e.urdf``, shipped with the package):

- ``base``: Universal Robots' controller base frame = DH frame 0 of the published DH table.
- ``base_link``: ROS REP-103 root (as in ROS ``ur_description``) = ``base`` rotated by pi about z,
  so a point ``(x, y, z)`` in ``base`` is ``(-x, -y, z)`` in ``base_link``.
- ``tool0``: DH frame 6 exactly (z out of the flange, UR's flange with zero TCP offset). An optional
  ``tool_offset`` (a transform from ``tool0``) gives the tool centre point that every method uses.

Joint angles are UR's (DH ``theta`` with zero offsets), in radians, in the order
``shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3``.

Inverse kinematics is closed form (the UR5e has three parallel axes and a spherical-like wrist
offset, so all eight solutions of a pose follow from a few atan2/acos, see :meth:`UR5e.ik_solutions`).
We chose that over pytorch-kinematics' iterative IK (and over our own damped least squares) because
it is exact (errors ~1e-15 m), it decides reachability exactly instead of "did not converge",
it enumerates every branch so that the branch continuous with the previous point can be picked, and
one batched evaluation for all points of all trajectories is far cheaper than Newton iterations.
Every returned solution is then verified by pytorch-kinematics' forward kinematics (the errors
reported are measured, not assumed), and points that miss the tolerance get a few damped
least-squares steps on the pytorch-kinematics Jacobian before they are declared failed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError
from .branches import continue_branches, ik_status, planar_3r, shoulder_and_wrist
from .description import HOME, JOINT_NAMES, build_chain, urdf_text
from .exceptions import JointLimitError
from .result import IKResult, IKStatus, ik_failure
from .transforms import TWO_PI, inv_h, rotation_angle, tool_down, wrap

__all__ = ["UR5e"]


_BASE_FRAMES = ("base_link", "base")


class UR5e:
    """Universal Robots UR5e: batched FK, Jacobian and trajectory IK, float64 by default.

    Parameters
    ----------
    tool_offset : array-like (3,) or (4, 4), optional
        Tool centre point relative to ``tool0``: a translation (m, in ``tool0`` axes) or a rigid
        transform. FK, Jacobian and IK then refer to that point. Default: ``tool0`` itself.
    base_frame : {"base_link", "base"}
        Frame in which poses are given and returned: ROS ``base_link`` (default) or UR's controller
        ``base`` (= DH frame 0, ``base_link`` rotated by pi about z).
    joint_limits : (lower, upper) array-likes (6,), optional
        Override the URDF's +-2 pi (rad), e.g. ``elbow +-pi`` as ROS ur_description does.
    device, dtype :
        Where the chain and every returned tensor live. Inputs are moved there.

    Attributes
    ----------
    chain : pytorch_kinematics.SerialChain
        ``base_frame`` -> ``tool0``, float64 joint offsets rebuilt from the URDF (see module doc).
    lower, upper : Tensor (6,)
        Joint limits (rad). velocity_limits : Tensor (6,), rad/s (pi for every joint).
    """

    joint_names = JOINT_NAMES

    def __init__(
        self,
        tool_offset: Any = None,
        *,
        base_frame: Literal["base_link", "base"] = "base_link",
        joint_limits: tuple[Any, Any] | None = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
    ):
        if base_frame not in _BASE_FRAMES:
            raise InputError(f"base_frame must be one of {_BASE_FRAMES}, got {base_frame!r}")
        if dtype not in (torch.float32, torch.float64):
            raise InputError(f"dtype must be torch.float64 (default) or torch.float32, got {dtype}")
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.base_frame = base_frame
        self.urdf = urdf_text()
        self.chain = build_chain(self.urdf, base_frame, dtype, self.device)
        lo, hi = self.chain.get_joint_limits()
        _, vhi = self.chain.get_joint_velocity_limits()
        self.velocity_limits = torch.tensor(vhi, dtype=dtype, device=self.device)
        if joint_limits is not None:
            lo, hi = (self._vec6(v, "joint_limits") for v in joint_limits)
            if not bool((lo < hi).all()):
                raise InputError("joint_limits: every lower limit must be below its upper limit")
        self.lower = torch.as_tensor(lo, dtype=dtype, device=self.device)
        self.upper = torch.as_tensor(hi, dtype=dtype, device=self.device)
        self.tool = self._tool_matrix(tool_offset)
        # base_frame -> DH frame 0 (UR "base"): identity, or Rz(pi) (its own inverse) for base_link
        self._to_dh = torch.eye(4, dtype=dtype, device=self.device)
        if base_frame == "base_link":
            self._to_dh[0, 0] = self._to_dh[1, 1] = -1.0

    def _tool_matrix(self, tool_offset: Any) -> Tensor | None:
        if tool_offset is None:
            return None
        t = torch.as_tensor(tool_offset, dtype=self.dtype).to(self.device)
        if t.shape == (3,):
            m = torch.eye(4, dtype=self.dtype, device=self.device)
            m[:3, 3] = t
            t = m
        if t.shape != (4, 4):
            raise DimensionMismatchError(
                f"tool_offset must be a (3,) translation or a (4, 4) transform, got {tuple(t.shape)}"
            )
        if not bool(torch.isfinite(t).all()):
            raise NonFiniteInputError("tool_offset holds NaN or inf")
        R = t[:3, :3]
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        if (
            (R.T @ R - eye).abs().max() > 1e-6
            or torch.linalg.det(R) < 0
            or (t[3] - eye.new_tensor([0, 0, 0, 1])).abs().max() > 0
        ):
            raise InputError("tool_offset must be a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)")
        return t

    def _vec6(self, v: Any, name: str) -> Tensor:
        t = torch.as_tensor(v, dtype=self.dtype).to(self.device)
        if t.shape != (6,):
            raise DimensionMismatchError(f"{name}: expected 6 values, got shape {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise NonFiniteInputError(f"{name} holds NaN or inf")
        return t

    def _joints(self, q: Any) -> Tensor:
        return self._as_input(q, lambda t: t.ndim > 0 and t.shape[-1] == 6,
                              "joint angles must have shape (..., 6)", "joint angles hold NaN or inf")

    def _as_input(self, x: Any, shape_ok: Callable[[Tensor], bool], shape_error: str, nan_error: str) -> Tensor:
        """``x`` as a tensor of the robot's dtype and device; ``DimensionMismatchError(shape_error + ", got
        <shape>")`` unless ``shape_ok(x)``, ``NonFiniteInputError(nan_error)`` where it holds NaN or inf."""
        t = torch.as_tensor(x, dtype=self.dtype) if not isinstance(x, Tensor) else x
        t = t.to(device=self.device, dtype=self.dtype)
        if not shape_ok(t):
            raise DimensionMismatchError(f"{shape_error}, got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise NonFiniteInputError(nan_error)
        return t

    def __repr__(self) -> str:
        tool = "tool0" if self.tool is None else f"tool0 + offset {self.tool[:3, 3].tolist()}"
        return f"UR5e(base_frame={self.base_frame!r}, tcp={tool}, dtype={self.dtype}, device={self.device})"

    # ------------------------------------------------------------------ forward kinematics
    def fk(self, q: Any) -> Tensor:
        """Tool poses.

        Parameters
        ----------
        q : array-like (..., 6)
            Joint angles (rad).

        Returns
        -------
        Tensor (..., 4, 4)
            Homogeneous transform of the tool (``tool0`` + ``tool_offset``) in ``base_frame`` (m).
            Differentiable in ``q`` (pytorch-kinematics' analytic backward).
        """
        return self._per_configuration(q, self._fk_flat, (4, 4))

    def _fk_flat(self, qf: Tensor) -> Tensor:
        """Tool poses ``(N, 4, 4)`` of flat joints ``(N, 6)``."""
        T = self.chain.forward_kinematics(qf).get_matrix()
        if self.tool is not None:
            T = T @ self.tool
        return T

    def fk_position(self, q: Any) -> Tensor:
        """Tool positions ``(..., 3)`` (m) in ``base_frame`` for joints ``(..., 6)`` (rad)."""
        return self.fk(q)[..., :3, 3]

    def jacobian(self, q: Any) -> Tensor:
        """Geometric Jacobian at the tool point, for joint angles ``q`` ``(..., 6)`` (rad).

        Returns
        -------
        Tensor (..., 6, 6)
            Rows 0-2: linear velocity of the tool point (m/s per rad/s), rows 3-5: angular velocity
            (rad/s per rad/s), both in ``base_frame`` axes; column j is joint j.
        """
        return self._per_configuration(q, self._jacobian_flat, (6, 6))

    def _jacobian_flat(self, qf: Tensor) -> Tensor:
        """Jacobians ``(N, 6, 6)`` of flat joints ``(N, 6)``."""
        if self.tool is None:
            return self.chain.jacobian(qf)
        import pytorch_kinematics.transforms as tf

        return self.chain.jacobian(qf, locations=tf.Transform3d(matrix=self.tool.unsqueeze(0)))

    def _per_configuration(self, q: Any, fn: Any, tail: tuple[int, int]) -> Tensor:
        """``fn`` applied to joints ``q`` ``(..., 6)`` flattened to ``(N, 6)``; its ``(N, *tail)`` result reshaped."""
        q = self._joints(q)
        lead = q.shape[:-1]
        qf = q.reshape(-1, 6)
        if qf.shape[0] == 0:
            return q.new_zeros(*lead, *tail)
        return fn(qf).reshape(*lead, *tail)

    # ------------------------------------------------------------------ closed-form IK
    def ik_solutions(self, pose: Any, q6_ref: Any = None) -> tuple[Tensor, Tensor]:
        """All eight closed-form IK solutions of tool poses.

        Parameters
        ----------
        pose : array-like (..., 4, 4)
            Tool poses in ``base_frame`` (m).
        q6_ref : array-like (...), optional
            Wrist-3 angle (rad) used where the wrist is singular (``sin q5 = 0``: q4 and q6 then only
            matter through their sum); default 0.

        Returns
        -------
        q : Tensor (..., 8, 6)
            Joint angles in ``[-pi, pi)`` (rad); branch ``4 i + 2 j + k``: shoulder ``i``, wrist
            ``j`` (sign of q5), elbow ``k`` (sign of q3).
        valid : Tensor (..., 8) bool
            The branch exists (the pose is within reach for that shoulder/wrist choice).
        """
        T = self._as_input(pose, lambda t: t.ndim >= 2 and t.shape[-2:] == (4, 4),
                           "pose must have shape (..., 4, 4)", "pose holds NaN or inf")
        lead = T.shape[:-2]
        T = T.reshape(-1, 4, 4)
        N = T.shape[0]
        if q6_ref is None:
            ref6 = T.new_zeros(N)
        else:
            ref6 = torch.as_tensor(q6_ref, dtype=self.dtype).to(self.device).expand(lead).reshape(N)
        # tool0 pose in DH frame 0
        T0 = self._to_dh @ T
        if self.tool is not None:
            T0 = T0 @ inv_h(self.tool)
        q1, q5, q6, shoulder_ok = shoulder_and_wrist(T0, ref6)
        q2, q3, q4, elbow_ok = planar_3r(T0, q1, q5, q6)
        shape = q3.shape
        q = torch.stack(
            [
                q1.view(N, 2, 1, 1).expand(shape),
                q2,
                q3,
                q4,
                q5.unsqueeze(-1).expand(shape),
                q6.unsqueeze(-1).expand(shape),
            ],
            dim=-1,
        )
        valid = (shoulder_ok.view(N, 1, 1, 1) & elbow_ok.unsqueeze(-1)).expand(shape)
        return wrap(q).reshape(*lead, 8, 6), valid.reshape(*lead, 8)

    # ------------------------------------------------------------------ trajectory IK
    def _orientations(self, orientation: Any, lead: torch.Size) -> Tensor:
        if orientation is None or (isinstance(orientation, str) and orientation == "down"):
            R = tool_down(dtype=self.dtype, device=self.device)
        elif isinstance(orientation, str):
            raise InputError(
                f"orientation must be None/'down', a (3, 3) rotation or per-point (..., T, 3, 3); got {orientation!r}"
            )
        else:
            R = self._as_input(orientation, lambda t: t.ndim >= 2 and t.shape[-2:] == (3, 3),
                               "orientation must be (3, 3) or (..., T, 3, 3)", "orientation holds NaN or inf")
        try:
            R = R.expand(*lead, 3, 3)
        except RuntimeError as e:
            raise DimensionMismatchError(
                f"orientation of shape {tuple(R.shape)} does not match the {tuple(lead)} points"
            ) from e
        eye = torch.eye(3, dtype=self.dtype, device=self.device)
        if (R.transpose(-1, -2) @ R - eye).abs().amax() > 1e-6 or bool((torch.linalg.det(R) <= 0).any()):
            raise InputError("orientation must hold rotation matrices (orthonormal, det +1, within 1e-6)")
        return R

    def _seed(self, seed: Any, B: int, sols0: Tensor, valid0: Tensor) -> Tensor:
        if seed is None:
            # Default: at the first point, the branch most like HOME in joints 2-6 (elbow up, wrist
            # down), whatever way the base has to turn to face the target (q1 in [-pi, pi)).
            home = torch.tensor(HOME, dtype=self.dtype, device=self.device)
            d = wrap(sols0 - home)  # (B, 8, 6)
            cost = torch.where(valid0, (d[..., 1:] ** 2).sum(-1), torch.inf)
            k = cost.argmin(-1)
            s = home + d[torch.arange(B, device=self.device), k]
            s[:, 0] = sols0[torch.arange(B, device=self.device), k, 0]
            return s
        s = torch.as_tensor(seed, dtype=self.dtype) if not isinstance(seed, Tensor) else seed
        s = s.to(device=self.device, dtype=self.dtype)
        if s.shape not in ((6,), (B, 6)):
            raise DimensionMismatchError(f"seed must have shape (6,) or ({B}, 6), got {tuple(s.shape)}")
        if not bool(torch.isfinite(s).all()):
            raise NonFiniteInputError("seed holds NaN or inf")
        if bool(((s < self.lower) | (s > self.upper)).any()):
            raise JointLimitError(f"seed {s.tolist()} is outside the joint limits")
        return s.expand(B, 6).clone()

    def trajectory_ik(
        self,
        positions: Any,
        orientation: Any = None,
        *,
        seed: Any = None,
        on_failure: Literal["raise", "report"] = "raise",
        max_joint_step: float | None = 0.5,
        position_tol: float = 1e-6,
        orientation_tol: float = 1e-6,
    ) -> IKResult:
        """Cartesian trajectory -> continuous joint trajectory.

        Parameters
        ----------
        positions : array-like (T, 3) or (B, T, 3)
            Tool positions (m) in ``base_frame``.
        orientation : None, "down", array-like (3, 3), (T, 3, 3) or (B, T, 3, 3)
            Tool orientation (rotation matrix, tool axes in ``base_frame``), fixed or per point.
            Default: pointing down, :func:`tool_down` ``(yaw=0)``.
        seed : array-like (6,) or (B, 6), optional
            Configuration (rad) the first point is matched to: of the eight closed-form solutions,
            the one nearest to it (angle differences wrapped to ``[-pi, pi)``), unwrapped to lie
            within pi of it. Every later point takes the solution nearest to the previous valid
            point, so the trajectory is continuous and never jumps by 2 pi. The seed only selects
            the branch (the first point may be far from it). Default: the first point's solution
            nearest to :data:`HOME` in joints 2-6 (elbow up, wrist down); each joint of the
            resulting trajectory is then shifted by the multiple of 2 pi that centres its range
            within the limits. Where the wrist is singular the seed's q6 is kept (default 0).
        on_failure : {"raise", "report"}
            ``"raise"``: any failed point raises :class:`UnreachableError`, :class:`JointLimitError`
            or :class:`DiscontinuityError` (all :class:`IKError`, carrying ``.result``).
            ``"report"``: return the result; failed points have NaN joints and a ``status`` code.
        max_joint_step : float or None
            Largest allowed change of any joint (rad) between consecutive points; a larger one marks
            the later point DISCONTINUOUS (a branch switch through a singularity, or a path sampled
            too coarsely). ``None`` disables the check.
        position_tol, orientation_tol : float
            A solution counts only if its FK is within these (m, rad) of the target.

        Returns
        -------
        IKResult
            Leading shape ``()`` for a ``(T, 3)`` input, ``(B,)`` for ``(B, T, 3)``.
        """
        if on_failure not in ("raise", "report"):
            raise InputError(f"on_failure must be 'raise' or 'report', got {on_failure!r}")
        P = self._positions(positions, max_joint_step, position_tol, orientation_tol)
        single = P.ndim == 2
        P = P.unsqueeze(0) if single else P
        B, T, _ = P.shape
        poses = self._target_poses(P, orientation, single)
        q6_ref = None
        if seed is not None:
            q6_ref = self._seed(seed, B, None, None)[:, 5:6].expand(B, T)
        sols, valid = self.ik_solutions(poses, q6_ref=q6_ref)  # (B, T, 8, 6), (B, T, 8)
        reachable = valid.any(-1)
        seed_t = self._seed(seed, B, sols[:, 0], valid[:, 0])
        joints, step = continue_branches(sols, valid, reachable, seed_t)
        if seed is None:
            shift = self._centring_shift(joints, reachable)
            joints = joints + shift.unsqueeze(1)
            seed_t = seed_t + shift
        within = ((joints >= self.lower - 1e-12) & (joints <= self.upper + 1e-12)).all(-1)
        pos_err, rot_err, joints = self.verify_solutions(joints, poses, reachable, position_tol=position_tol,
                                                         orientation_tol=orientation_tol)
        status = ik_status(reachable, within, pos_err, rot_err, step, max_joint_step, position_tol, orientation_tol)
        okm = status == IKStatus.OK
        pos_err = torch.where(reachable, pos_err, torch.nan)
        rot_err = torch.where(reachable, rot_err, torch.nan)
        raw = joints
        joints = torch.where(okm.unsqueeze(-1), joints, torch.nan)
        max_step = self._max_step(joints, okm)
        res = IKResult(joints, pos_err, rot_err, status, reachable, within, max_step, seed_t)
        if single:
            res = IKResult(*(getattr(res, f).squeeze(0) for f in res.__dataclass_fields__))
        if on_failure == "raise" and not res.success:
            raise ik_failure(res, P, raw, self.lower, self.upper, max_joint_step, position_tol,
                             orientation_tol)
        return res

    def _positions(self, positions: Any, max_joint_step: float | None, position_tol: float,
                   orientation_tol: float) -> Tensor:
        """Check :meth:`trajectory_ik`'s positions ``(T, 3)`` / ``(B, T, 3)`` and tolerances; positions as a tensor."""
        P = self._as_input(positions, lambda t: t.ndim in (2, 3) and t.shape[-1] == 3,
                           "positions must have shape (T, 3) or (B, T, 3)", "positions hold NaN or inf")
        if P.shape[-2] == 0:
            raise InputError("positions holds no points")
        for name, v in (("position_tol", position_tol), ("orientation_tol", orientation_tol)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v!r}")
        if max_joint_step is not None and not (math.isfinite(max_joint_step) and max_joint_step > 0):
            raise InputError(f"max_joint_step must be positive or None, got {max_joint_step!r}")
        return P

    def _target_poses(self, P: Tensor, orientation: Any, single: bool) -> Tensor:
        """Tool poses ``(B, T, 4, 4)`` from positions ``P`` ``(B, T, 3)`` and :meth:`trajectory_ik`'s orientation."""
        B, T, _ = P.shape
        R = self._orientations(orientation, torch.Size((B, T)) if not single else torch.Size((T,)))
        R = R.unsqueeze(0) if single else R
        poses = torch.zeros(B, T, 4, 4, dtype=self.dtype, device=self.device)
        poses[..., :3, :3] = R
        poses[..., :3, 3] = P
        poses[..., 3, 3] = 1.0
        return poses

    def _centring_shift(self, joints: Tensor, reachable: Tensor) -> Tensor:
        """Multiples of 2 pi ``(B, 6)`` that centre each joint's range over a trajectory within its limits.

        Without a seed the 2 pi representative of each joint is free (FK is 2 pi periodic): a path that
        fits the limits is then not refused only because it started near one of them.
        """
        big = torch.tensor(float("inf"), dtype=self.dtype, device=self.device)
        r3 = reachable.unsqueeze(-1)
        hi = torch.where(r3, joints, -big).amax(1)
        lo = torch.where(r3, joints, big).amin(1)
        mid = torch.where(torch.isfinite(hi) & torch.isfinite(lo), 0.5 * (hi + lo), 0.0)
        return TWO_PI * torch.round((0.5 * (self.lower + self.upper) - mid) / TWO_PI)  # (B, 6)

    def verify_solutions(
        self,
        joints: Tensor,
        poses: Tensor,
        reachable: Tensor | None = None,
        *,
        position_tol: float = 1e-6,
        orientation_tol: float = 1e-6,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Measure IK solutions with pytorch-kinematics' FK, polishing those that miss the tolerance.

        Points whose FK misses ``position_tol`` or ``orientation_tol`` get 20 damped least-squares
        steps on the Jacobian (only expected next to singularities: the closed form is exact).
        :meth:`trajectory_ik` runs this on its chosen solutions.

        Parameters
        ----------
        joints : Tensor (B, T, 6)
            Joint angles (rad), in the robot's dtype and device.
        poses : Tensor (B, T, 4, 4)
            Target tool poses in ``base_frame`` (m).
        reachable : Tensor (B, T) bool, optional
            Points with a solution; the others are measured at zero joints and not polished.
            Default: every point.
        position_tol, orientation_tol : float
            Tolerances (m, rad) below which a point is left as it is.

        Returns
        -------
        position_error : Tensor (B, T)
            ``|p_fk - p_target|`` (m) after polishing.
        orientation_error : Tensor (B, T)
            Angle of ``R_fk^T R_target`` (rad) after polishing.
        joints : Tensor (B, T, 6)
            The polished joint angles (zero where not reachable).
        """
        if reachable is None:
            reachable = torch.ones(joints.shape[:-1], dtype=torch.bool, device=joints.device)
        q = torch.where(reachable.unsqueeze(-1), joints, 0.0)

        def errors(q):
            Tf = self.fk(q)
            pe = (Tf[..., :3, 3] - poses[..., :3, 3]).norm(dim=-1)
            re = rotation_angle(Tf[..., :3, :3].transpose(-1, -2) @ poses[..., :3, :3])
            return Tf, pe, re

        Tf, pe, re = errors(q)
        bad = reachable & ((pe > position_tol) | (re > orientation_tol))
        if bool(bad.any()):
            qb, target = q[bad], poses[bad]
            for _ in range(20):
                Tb = self.fk(qb)
                dp = target[:, :3, 3] - Tb[:, :3, 3]
                Re = target[:, :3, :3] @ Tb[:, :3, :3].transpose(-1, -2)  # error rotation in base axes
                w = 0.5 * torch.stack(
                    [Re[:, 2, 1] - Re[:, 1, 2], Re[:, 0, 2] - Re[:, 2, 0], Re[:, 1, 0] - Re[:, 0, 1]], -1
                )
                J = self.jacobian(qb)
                e = torch.cat([dp, w], -1).unsqueeze(-1)
                JJt = J @ J.transpose(-1, -2) + 1e-8 * torch.eye(6, dtype=self.dtype, device=self.device)
                qb = qb + (J.transpose(-1, -2) @ torch.linalg.solve(JJt, e)).squeeze(-1)
            q = q.clone()
            q[bad] = qb
            Tf, pe, re = errors(q)
        return pe, re, q

    @staticmethod
    def _max_step(joints: Tensor, okm: Tensor) -> Tensor:
        """Largest joint change between consecutive OK points, per trajectory ``(B,)``."""
        out = []
        for b in range(joints.shape[0]):
            qb = joints[b][okm[b]]
            out.append(qb.diff(dim=0).abs().amax() if qb.shape[0] > 1 else qb.new_zeros(()))
        return torch.stack(out) if out else joints.new_zeros(0)
