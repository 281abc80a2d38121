"""Homogeneous transforms and rotations: the standard DH step, the rigid inverse, the angle of a
rotation, the tool-down orientation, and angle wrapping (all batched over leading dimensions)."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

__all__ = ["tool_down", "dh_transform", "rotation_angle"]


# inv_h, wrap and TWO_PI serve the sibling modules and are not part of tlfsd_torch.kinematics' API.
TWO_PI = 2.0 * math.pi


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


def inv_h(T: Tensor) -> Tensor:
    """Inverse of homogeneous transforms ``(..., 4, 4)`` (rigid: ``[R^T, -R^T p]``)."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4]).squeeze(-1)
    out[..., 3, 3] = 1.0
    return out


def wrap(x: Tensor) -> Tensor:
    """Angles to ``[-pi, pi)``."""
    return torch.remainder(x + math.pi, TWO_PI) - math.pi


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
