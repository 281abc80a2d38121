"""Closed-form IK in two steps (UR5e: three parallel axes 2-4, the wrist offset d4 along z1), the
greedy continuation that picks one of the eight branches per point along a trajectory, and the
per-point :class:`~tlfsd_torch.kinematics.IKStatus` codes.

Used by :class:`~tlfsd_torch.kinematics.UR5e`; none of it is part of :mod:`tlfsd_torch.kinematics`' API.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .description import UR5E_DH
from .result import IKStatus
from .transforms import dh_transform, inv_h, wrap

__all__ = ["shoulder_and_wrist", "planar_3r", "continue_branches", "ik_status"]


def shoulder_and_wrist(T0: Tensor, ref6: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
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


def planar_3r(T0: Tensor, q1: Tensor, q5: Tensor, q6: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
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
    T14 = inv_h(A1) @ T0.view(N, 1, 1, 4, 4) @ inv_h(A6) @ inv_h(A5)  # (N, 2, 2, 4, 4)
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


def continue_branches(sols: Tensor, valid: Tensor, reachable: Tensor, seed: Tensor) -> tuple[Tensor, Tensor]:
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
        d = wrap(sols[:, t] - ref.unsqueeze(1))  # (B, 8, 6)
        cost = torch.where(valid[:, t], (d * d).sum(-1), inf)
        dk = d[ar, cost.argmin(-1)]
        qt = ref + dk
        ok_t = reachable[:, t]
        joints[:, t] = qt
        if t > 0:  # the seed only selects the branch: the first point may lie far from it
            step[:, t] = dk.abs().amax(-1)
        ref = torch.where(ok_t.unsqueeze(-1), qt, ref)
    return joints, step


def ik_status(reachable: Tensor, within: Tensor, pos_err: Tensor, rot_err: Tensor, step: Tensor,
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
