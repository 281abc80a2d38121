"""The outcome of a trajectory IK: the per-point :class:`IKStatus` codes, the :class:`IKResult`, and
the :class:`~tlfsd_torch.kinematics.IKError` a failed result raises."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import torch
from torch import Tensor

from .description import JOINT_NAMES, UR5E_DH
from .exceptions import DiscontinuityError, IKError, JointLimitError, UnreachableError

__all__ = ["IKResult", "IKStatus"]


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


# ik_failure serves UR5e.trajectory_ik and is not part of tlfsd_torch.kinematics' API.
def ik_failure(res: IKResult, P: Tensor, raw: Tensor, lower: Tensor, upper: Tensor, max_joint_step: float | None,
               position_tol: float, orientation_tol: float) -> IKError:
    """The :class:`IKError` that :meth:`UR5e.trajectory_ik` raises for a failed ``res``.

    Its class and message come from the first failed point of the first failing kind (UNREACHABLE,
    NOT_CONVERGED, JOINT_LIMIT, DISCONTINUOUS). ``P`` ``(B, T, 3)``: the target positions (m);
    ``raw`` ``(B, T, 6)``: the joints (rad) before the NaN masking; ``lower``, ``upper`` ``(6,)``: the
    joint limits (rad); the rest as passed to :meth:`UR5e.trajectory_ik`.
    """
    st = res.status.reshape(-1, res.status.shape[-1]) if res.status.ndim > 1 else res.status.unsqueeze(0)
    counts = {s.name: int((st == s).sum()) for s in IKStatus if s != IKStatus.OK and bool((st == s).any())}
    shoulder = torch.tensor([0.0, 0.0, UR5E_DH["d"][0]], dtype=P.dtype, device=P.device)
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
                j = int(((qv - upper).clamp_min(0) + (lower - qv).clamp_min(0)).argmax())
                what += (
                    f": {JOINT_NAMES[j]} = {float(qv[j]):.3f} rad, limits [{float(lower[j]):.3f}, "
                    f"{float(upper[j]):.3f}]"
                )
            return cls(
                f"trajectory IK failed at {sum(counts.values())} point(s) {counts}; first: {where} at "
                f"{[round(v, 4) for v in pt.tolist()]} m ({dist:.3f} m from the shoulder; the UR5e reaches about "
                f"0.85 m): {what}. Pass on_failure='report' to get the per-point status instead.",
                result=res,
            )
    return IKError("trajectory IK failed", result=res)  # pragma: no cover - every non-OK code is handled
