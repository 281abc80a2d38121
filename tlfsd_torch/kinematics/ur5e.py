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
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError
from .exceptions import DiscontinuityError, IKError, JointLimitError, UnreachableError

__all__ = [
    "UR5e",
    "IKResult",
    "IKStatus",
    "UR5E_DH",
    "JOINT_NAMES",
    "HOME",
    "urdf_text",
    "tool_down",
    "dh_transform",
    "rotation_angle",
]

# Universal Robots' published standard DH parameters of the UR5e (metres, radians); theta offsets 0.
UR5E_DH = {
    "d": (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996),
    "a": (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
    "alpha": (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0),
}
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
# A common UR "home" pose (tool pointing down, elbow up); the default IK seed picks the branch nearest to it.
HOME = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
_BASE_FRAMES = ("base_link", "base")
_TWO_PI = 2.0 * math.pi


class IKStatus(IntEnum):
    """Per-point outcome of :meth:`UR5e.trajectory_ik`."""

    OK = 0
    UNREACHABLE = 1  # no joint configuration reaches the pose
    JOINT_LIMIT = 2  # the continuous solution leaves the joint limits
    DISCONTINUOUS = 3  # the step from the previous valid point exceeds max_joint_step
    NOT_CONVERGED = 4  # a solution exists on paper but misses the tolerance (at a singularity)


@dataclass
class IKResult:
    """Outcome of :meth:`UR5e.trajectory_ik`. Leading shape ``(...)`` is ``()`` or ``(B,)``.

    Attributes
    ----------
    joints : Tensor (..., T, 6)
        Joint angles (rad), continuous along each trajectory (no 2 pi jumps). Rows of points whose
        ``status`` is not OK are NaN, so a failed point cannot be executed by mistake.
    position_error : Tensor (..., T)
        ``|p_fk - p_target|`` (m), measured with pytorch-kinematics' FK of the solution before the
        NaN masking; NaN where no solution exists.
    orientation_error : Tensor (..., T)
        Angle of ``R_fk^T R_target`` (rad); NaN where no solution exists.
    status : Tensor (..., T) int64
        :class:`IKStatus` codes.
    reachable : Tensor (..., T) bool
        A joint configuration reaching the pose exists (limits and continuity aside).
    within_limits : Tensor (..., T) bool
        The chosen solution is inside the joint limits.
    max_step : Tensor (...)
        Largest absolute joint change (rad) between consecutive OK points.
    seed : Tensor (..., 6)
        The configuration the first point was matched to.
    """

    joints: Tensor
    position_error: Tensor
    orientation_error: Tensor
    status: Tensor
    reachable: Tensor
    within_limits: Tensor
    max_step: Tensor
    seed: Tensor

    @property
    def ok(self) -> Tensor:
        """``(..., T)`` bool: the point's joints are valid (reached, within limits, continuous)."""
        return self.status == IKStatus.OK

    @property
    def success(self) -> bool:
        """Every point of every trajectory is OK."""
        return bool(self.ok.all())


def urdf_text() -> str:
    """The UR5e URDF shipped with the package (``tlfsd_torch/kinematics/ur5e.urdf``), as a string."""
    return resources.files("tlfsd_torch.kinematics").joinpath("ur5e.urdf").read_text(encoding="utf-8")


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF ``rpy`` -> rotation ``Rz(yaw) Ry(pitch) Rx(roll)``, in float64."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _urdf_joint_origins(text: str) -> dict[str, np.ndarray]:
    """Joint name -> its ``<origin>`` as a float64 4x4 matrix, parsed from the URDF ourselves.

    pytorch-kinematics 0.10 builds joint origins in float32 (``cos(pi/2)`` = -4.4e-8, i.e. ~6e-8 m
    of error at the tool); we rebuild them in float64 from the same text.
    """
    out = {}
    for j in ET.fromstring(text).iter("joint"):
        o = j.find("origin")
        xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
        rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
        m = np.eye(4)
        m[:3, :3] = _rpy_matrix(rpy)
        m[:3, 3] = xyz
        out[j.get("name")] = m
    return out


def dh_transform(theta: Tensor, d: float, a: float, alpha: float) -> Tensor:
    """Standard DH step ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``.

    Parameters
    ----------
    theta : Tensor (...)
        Joint angle (rad).
    d, a : float
        Offsets (m). alpha : float, twist (rad).

    Returns
    -------
    Tensor (..., 4, 4)
    """
    ct, st = torch.cos(theta), torch.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    z, o = torch.zeros_like(theta), torch.ones_like(theta)
    rows = [
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [z, z + sa, z + ca, z + d],
        [z, z, z, o],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def _inv_h(T: Tensor) -> Tensor:
    """Inverse of homogeneous transforms ``(..., 4, 4)`` (rigid: ``[R^T, -R^T p]``)."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4]).squeeze(-1)
    out[..., 3, 3] = 1.0
    return out


def _wrap(x: Tensor) -> Tensor:
    """Angles to ``[-pi, pi)``."""
    return torch.remainder(x + math.pi, _TWO_PI) - math.pi


def rotation_angle(R: Tensor) -> Tensor:
    """Angle (rad) of rotation matrices ``(..., 3, 3)``, accurate near 0 (atan2, not acos)."""
    s = 0.5 * torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], dim=-1
    ).norm(dim=-1)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    return torch.atan2(s, c)


def tool_down(yaw: float = 0.0, *, dtype: torch.dtype = torch.float64, device: Any = None) -> Tensor:
    """Tool orientation pointing straight down: tool z = -base z, tool x = ``Rz(yaw)`` base x.

    Returns
    -------
    Tensor (3, 3)
        ``Rz(yaw) diag(1, -1, -1)``, the default orientation of :meth:`UR5e.trajectory_ik`.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    return torch.tensor([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]], dtype=dtype, device=device)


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
        self.chain = self._build_chain()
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

    # ------------------------------------------------------------------ construction
    def _build_chain(self):
        try:
            import pytorch_kinematics as pk
            import pytorch_kinematics.transforms as tf
        except ImportError as e:  # optional dependency
            raise ImportError(
                "tlfsd_torch.kinematics needs pytorch-kinematics: pip install 'tlfsd_torch[kinematics]'"
            ) from e
        chain32 = pk.build_serial_chain_from_urdf(self.urdf, "tool0", self.base_frame)
        origins = _urdf_joint_origins(self.urdf)
        # Replace the float32 offsets that pytorch-kinematics parsed by float64 ones from our own parse,
        # then let SerialChain recompute its precomputed tables from the patched frames.
        for name in chain32.get_frame_names(exclude_fixed=False):
            fr = chain32.find_frame(name)
            fr.link.offset = None  # our links carry no origin
            if fr.joint.name in origins and name != self.base_frame:
                m = torch.tensor(origins[fr.joint.name], dtype=torch.float64)
                fr.joint.offset = tf.Transform3d(matrix=m.unsqueeze(0))
            else:
                fr.joint.offset = None
            fr.joint.axis = fr.joint.axis.to(torch.float64)
        chain = pk.SerialChain(chain32, "tool0", dtype=torch.float64)
        chain = chain.to(dtype=self.dtype, device=self.device)
        names = tuple(chain.get_joint_parameter_names())
        if names != JOINT_NAMES:
            raise RuntimeError(f"unexpected joint order {names} in the UR5e chain")
        # Guard against a pytorch-kinematics version that ignores the patched offsets: compare its FK
        # with the plain product of our float64 origins at a fixed configuration.
        q = torch.tensor([0.3, -1.1, 1.4, -0.7, 0.9, 2.1], dtype=torch.float64)
        T = np.eye(4)
        for jname, qi in zip(JOINT_NAMES, q.tolist(), strict=True):
            T = T @ origins[jname] @ _rz4(qi)
        T = T @ origins["wrist_3-tool0_fixed_joint"]
        if self.base_frame == "base_link":
            T = origins["base_link-base_fixed_joint"] @ T
        got = chain.forward_kinematics(q.to(self.device, self.dtype).unsqueeze(0)).get_matrix()[0].cpu().double()
        tol = 1e-12 if self.dtype == torch.float64 else 1e-5
        if not np.allclose(got.numpy(), T, atol=tol, rtol=0):
            raise RuntimeError("pytorch-kinematics FK disagrees with the URDF's float64 offsets; unsupported version?")
        return chain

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
            T0 = T0 @ _inv_h(self.tool)
        q1, q5, q6, shoulder_ok = _shoulder_and_wrist(T0, ref6)
        q2, q3, q4, elbow_ok = _planar_3r(T0, q1, q5, q6)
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
        return _wrap(q).reshape(*lead, 8, 6), valid.reshape(*lead, 8)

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
            d = _wrap(sols0 - home)  # (B, 8, 6)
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
        joints, step = _continue_branches(sols, valid, reachable, seed_t)
        if seed is None:
            shift = self._centring_shift(joints, reachable)
            joints = joints + shift.unsqueeze(1)
            seed_t = seed_t + shift
        within = ((joints >= self.lower - 1e-12) & (joints <= self.upper + 1e-12)).all(-1)
        pos_err, rot_err, joints = self.verify_solutions(joints, poses, reachable, position_tol=position_tol,
                                                         orientation_tol=orientation_tol)
        status = _ik_status(reachable, within, pos_err, rot_err, step, max_joint_step, position_tol, orientation_tol)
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
            raise self._failure(res, P, raw, max_joint_step, position_tol, orientation_tol)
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
        return _TWO_PI * torch.round((0.5 * (self.lower + self.upper) - mid) / _TWO_PI)  # (B, 6)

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

    def _failure(self, res: IKResult, P: Tensor, raw: Tensor, max_joint_step, position_tol, orientation_tol) -> IKError:
        st = res.status.reshape(-1, res.status.shape[-1]) if res.status.ndim > 1 else res.status.unsqueeze(0)
        counts = {s.name: int((st == s).sum()) for s in IKStatus if s != IKStatus.OK and bool((st == s).any())}
        shoulder = torch.tensor([0.0, 0.0, UR5E_DH["d"][0]], dtype=self.dtype, device=self.device)
        for code, cls, what in (
            (
                IKStatus.UNREACHABLE,
                UnreachableError,
                "no joint configuration reaches the pose (out of reach or on the base axis)",
            ),
            (
                IKStatus.NOT_CONVERGED,
                UnreachableError,
                f"not reached within {position_tol:g} m / {orientation_tol:g} rad (at a singularity)",
            ),
            (IKStatus.JOINT_LIMIT, JointLimitError, "the continuous solution leaves the joint limits"),
            (
                IKStatus.DISCONTINUOUS,
                DiscontinuityError,
                f"a joint would move more than max_joint_step={max_joint_step} "
                "rad from the previous point (singularity or coarse path)",
            ),
        ):
            idx = (st == code).nonzero()
            if idx.shape[0]:
                b, t = idx[0].tolist()
                pt = P[b, t]
                where = f"trajectory {b}, point {t}" if st.shape[0] > 1 or res.status.ndim > 1 else f"point {t}"
                dist = float((pt - shoulder).norm())
                if code == IKStatus.JOINT_LIMIT:
                    qv = raw[b, t]
                    j = int(((qv - self.upper).clamp_min(0) + (self.lower - qv).clamp_min(0)).argmax())
                    what += (
                        f": {JOINT_NAMES[j]} = {float(qv[j]):.3f} rad, limits [{float(self.lower[j]):.3f}, "
                        f"{float(self.upper[j]):.3f}]"
                    )
                return cls(
                    f"trajectory IK failed at {sum(counts.values())} point(s) {counts}; first: {where} at "
                    f"{[round(v, 4) for v in pt.tolist()]} m ({dist:.3f} m from the shoulder; the UR5e reaches about "
                    f"0.85 m): {what}. Pass on_failure='report' to get the per-point status instead.",
                    result=res,
                )
        return IKError("trajectory IK failed", result=res)  # pragma: no cover - every non-OK code is handled


def _rz4(q: float) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(q), math.sin(q)
    m[:2, :2] = [[c, -s], [s, c]]
    return m


# Closed-form IK in two steps (UR5e: three parallel axes 2-4, the wrist offset d4 along z1).


def _shoulder_and_wrist(T0: Tensor, ref6: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Joints 1, 5 and 6 of ``tool0`` poses ``T0`` ``(N, 4, 4)`` in DH frame 0.

    Returns ``q1`` ``(N, 2)`` (shoulder branches), ``q5`` and ``q6`` ``(N, 2, 2)`` (shoulder x wrist
    branches; ``q6 = ref6`` where the wrist is singular) and ``shoulder_ok`` ``(N,)``.
    """
    N = T0.shape[0]
    d4, d6 = UR5E_DH["d"][3], UR5E_DH["d"][5]
    x6, y6, z6, p = T0[:, :3, 0], T0[:, :3, 1], T0[:, :3, 2], T0[:, :3, 3]
    # q1: the wrist centre p5 = p - d6 z6 must lie at distance d4 from the plane of joints 2-4,
    # whose normal is z1 = (sin q1, -cos q1, 0): r sin(q1 - phi) = d4 -> two shoulder branches.
    p5 = p - d6 * z6
    r = torch.hypot(p5[:, 0], p5[:, 1])
    shoulder_ok = r >= d4
    s = torch.asin((d4 / r.clamp_min(1e-300)).clamp(max=1.0))
    phi = torch.atan2(p5[:, 1], p5[:, 0])
    q1 = torch.stack([phi + s, phi + math.pi - s], dim=-1)  # (N, 2)
    s1, c1 = torch.sin(q1), torch.cos(q1)

    def dot_z1(v: Tensor) -> Tensor:  # (N, 3) -> (N, 2): v . z1 for both shoulder branches
        return v[:, 0:1] * s1 - v[:, 1:2] * c1

    # q5: z6 . z1 = cos q5 -> two wrist branches
    c5 = dot_z1(z6).clamp(-1.0, 1.0)
    q5 = torch.stack([torch.acos(c5), -torch.acos(c5)], dim=-1)  # (N, 2, 2)
    s5 = torch.sin(q5)
    # q6: z1 in tool0 axes is (s5 c6, -s5 s6, c5)
    xz, yz = dot_z1(x6).unsqueeze(-1), dot_z1(y6).unsqueeze(-1)
    singular = s5.abs() < 1e-10
    sg = torch.where(s5 < 0, -1.0, 1.0).to(T0.dtype)
    q6 = torch.atan2(-yz * sg, xz * sg)
    q6 = torch.where(singular, ref6.view(N, 1, 1).expand_as(q6), q6)
    return q1, q5, q6, shoulder_ok


def _planar_3r(T0: Tensor, q1: Tensor, q5: Tensor, q6: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Joints 2-4 (a planar 3R arm) for every shoulder/wrist branch: ``(N, 2, 2, 2)`` each (last: elbow
    branch), and ``elbow_ok`` ``(N, 2, 2)``."""
    N = T0.shape[0]
    d1, d5, d6 = UR5E_DH["d"][0], UR5E_DH["d"][4], UR5E_DH["d"][5]
    a2, a3 = UR5E_DH["a"][1], UR5E_DH["a"][2]
    # T14 = A1^-1 T06 A6^-1 A5^-1
    Q1 = q1.unsqueeze(-1).expand_as(q5)
    A1 = dh_transform(Q1, d1, 0.0, math.pi / 2)
    A5 = dh_transform(q5, d5, 0.0, -math.pi / 2)
    A6 = dh_transform(q6, d6, 0.0, 0.0)
    T14 = _inv_h(A1) @ T0.view(N, 1, 1, 4, 4) @ _inv_h(A6) @ _inv_h(A5)  # (N, 2, 2, 4, 4)
    px, py = T14[..., 0, 3], T14[..., 1, 3]  # frame 3's origin in frame 1 (d4 runs along z1)
    c3 = (px * px + py * py - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
    elbow_ok = c3.abs() <= 1.0 + 1e-10  # rounding at full stretch; the FK check catches the rest
    acos3 = torch.acos(c3.clamp(-1.0, 1.0))
    q3 = torch.stack([acos3, -acos3], dim=-1)  # (N, 2, 2, 2)
    s3, cc3 = torch.sin(q3), torch.cos(q3)
    q2 = torch.atan2(py, px).unsqueeze(-1) - torch.atan2(a3 * s3, a2 + a3 * cc3)
    q234 = torch.atan2(T14[..., 1, 0], T14[..., 0, 0]).unsqueeze(-1)
    q4 = q234 - q2 - q3
    return q2, q3, q4, elbow_ok


def _continue_branches(sols: Tensor, valid: Tensor, reachable: Tensor, seed: Tensor) -> tuple[Tensor, Tensor]:
    """Greedy continuation along each trajectory: at every point the branch nearest to the previous valid point.

    Sequential in T (the choice depends on the previous one) but batched over B and the 8 branches;
    the wrapped difference added to the reference is the unwrapping. ``sols`` ``(B, T, 8, 6)``,
    ``valid`` ``(B, T, 8)``, ``reachable`` ``(B, T)``, ``seed`` ``(B, 6)``. Returns the joints
    ``(B, T, 6)`` and the largest joint step from the previous reference ``(B, T)`` (0 at ``t = 0``).
    """
    B, T = sols.shape[:2]
    joints = torch.empty(B, T, 6, dtype=sols.dtype, device=sols.device)
    step = torch.zeros(B, T, dtype=sols.dtype, device=sols.device)
    ref = seed
    ar = torch.arange(B, device=sols.device)
    inf = torch.tensor(float("inf"), dtype=sols.dtype, device=sols.device)
    for t in range(T):
        d = _wrap(sols[:, t] - ref.unsqueeze(1))  # (B, 8, 6)
        cost = torch.where(valid[:, t], (d * d).sum(-1), inf)
        dk = d[ar, cost.argmin(-1)]
        qt = ref + dk
        ok_t = reachable[:, t]
        joints[:, t] = qt
        if t > 0:  # the seed only selects the branch: the first point may lie far from it
            step[:, t] = dk.abs().amax(-1)
        ref = torch.where(ok_t.unsqueeze(-1), qt, ref)
    return joints, step


def _ik_status(reachable: Tensor, within: Tensor, pos_err: Tensor, rot_err: Tensor, step: Tensor,
               max_joint_step: float | None, position_tol: float, orientation_tol: float) -> Tensor:
    """:class:`IKStatus` codes ``(B, T)``; where several apply, the later in this order wins:
    NOT_CONVERGED, DISCONTINUOUS, JOINT_LIMIT, UNREACHABLE."""
    status = torch.full(reachable.shape, int(IKStatus.OK), dtype=torch.int64, device=reachable.device)
    converged = (pos_err <= position_tol) & (rot_err <= orientation_tol)
    status[reachable & ~converged] = int(IKStatus.NOT_CONVERGED)
    if max_joint_step is not None:
        status[reachable & converged & (step > max_joint_step)] = int(IKStatus.DISCONTINUOUS)
    status[reachable & ~within] = int(IKStatus.JOINT_LIMIT)
    status[~reachable] = int(IKStatus.UNREACHABLE)
    return status
