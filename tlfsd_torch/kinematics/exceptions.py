"""Exception classes of :mod:`tlfsd_torch.kinematics`.

All are subclasses of :class:`tlfsd_torch.errors.InputError` (hence of :class:`ValueError`): the
target, the seed or the requested timing is what the caller has to change.
"""

from __future__ import annotations

from typing import Any

from ..errors import InputError

__all__ = [
    "KinematicsError",
    "IKError",
    "UnreachableError",
    "JointLimitError",
    "DiscontinuityError",
    "VelocityLimitError",
]


class KinematicsError(InputError):
    """Base class of the kinematics errors."""


class IKError(KinematicsError):
    """Inverse kinematics failed on some points of a trajectory.

    Attributes
    ----------
    result : IKResult or None
        The full per-point report (joints of failed points are NaN), as ``on_failure="report"``
        would have returned it.
    """

    def __init__(self, message: str, result: Any = None):
        super().__init__(message)
        self.result = result


class UnreachableError(IKError):
    """No joint configuration reaches the pose (out of reach, too close to the base axis, or not
    reached within tolerance)."""


class JointLimitError(IKError):
    """The continuous joint trajectory leaves the joint limits (or the seed is outside them)."""


class DiscontinuityError(IKError):
    """Consecutive points need a joint step larger than ``max_joint_step`` (a branch switch at a
    singularity, or a path sampled too coarsely)."""


class VelocityLimitError(KinematicsError):
    """The requested duration would need joint speeds above the velocity limits."""
