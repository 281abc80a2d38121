"""The rows of the clearance problem (:mod:`tlfsd_torch.clearance.active_set`) and the rows at a point.

:class:`ClearanceRows` holds ``R`` problems' rows (repellers and radii, fixed linear rows),
:class:`ClearanceSolution` what the solvers return; :func:`geometry` evaluates every row at a point
(:class:`Geometry`: unit normals, half-space offsets, values, distances), and :func:`working_set`
and :func:`take` gather a subset of the rows per problem, padded over the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["ClearanceRows", "ClearanceSolution", "Geometry", "dot", "geometry", "row_norm", "select_geo", "take",
           "working_set"]


@dataclass(frozen=True)
class ClearanceRows:
    """The rows of ``R`` clearance problems (:mod:`tlfsd_torch.clearance.active_set`), data units.

    Attributes
    ----------
    m : Tensor
        ``(R, K, T, n)`` repellers.
    r : Tensor
        ``(R, K, T)`` radii ``>= 0``.
    mask : Tensor
        ``(R, K, T)`` bool: clearance rows present.
    fallback : Tensor
        ``(R, K, T, n)`` unit direction to push a point that sits exactly on a repeller.
    lin_a, lin_b, lin_mask : Tensor
        ``(R, L, T, n)`` unit normals, ``(R, L, T)`` bounds, ``(R, L, T)`` bool (``L`` may be 0).
    length : Tensor
        ``(R,)`` length scale of each problem (``> 0``): tolerances are relative to it.
    """

    m: Tensor
    r: Tensor
    mask: Tensor
    fallback: Tensor
    lin_a: Tensor
    lin_b: Tensor
    lin_mask: Tensor
    length: Tensor

    def select(self, idx: Tensor) -> ClearanceRows:
        """The rows of problems ``idx``."""
        return ClearanceRows(*(getattr(self, f)[idx] for f in ("m", "r", "mask", "fallback", "lin_a", "lin_b",
                                                                "lin_mask", "length")))


@dataclass(frozen=True)
class ClearanceSolution:
    """Result of :func:`~tlfsd_torch.clearance.active_set.solve_clearance_qp` (residuals:
    :mod:`tlfsd_torch.clearance.kkt`).

    Attributes
    ----------
    x : Tensor
        ``(R, T, n)``.
    mu : Tensor
        ``(R, K + L, T)`` multipliers of ``J`` (0 off the active set).
    active : Tensor
        ``(R, K + L, T)`` bool.
    steps : Tensor
        ``(R,)`` long, outer steps taken.
    converged : Tensor
        ``(R,)`` bool: every residual below ``tol``.
    stationarity, feasibility, complementarity, dual : Tensor
        ``(R,)`` normalised residuals.
    second_order : Tensor
        ``(R,)`` bool: strict local minimiser (Lagrangian PD on the active rows' tangent space).
    sqp_steps : Tensor
        ``(R,)`` long, how many of the steps used the Lagrangian's Hessian.
    """

    x: Tensor
    mu: Tensor
    active: Tensor
    steps: Tensor
    converged: Tensor
    stationarity: Tensor
    feasibility: Tensor
    complementarity: Tensor
    dual: Tensor
    second_order: Tensor
    sqp_steps: Tensor


@dataclass(frozen=True)
class Geometry:
    """Every row at a point, flattened over ``Q = (K + L) T`` (clearance rows first, row major).

    Attributes
    ----------
    a : Tensor
        ``(R, Q, n)`` unit normals.
    b : Tensor
        ``(R, Q)`` half-space offsets (the linearised row is ``a^T x_t >= b``).
    c : Tensor
        ``(R, Q)`` values, ``|x - m| - r`` or ``a^T x - b`` (``>= 0``: feasible).
    dist : Tensor
        ``(R, Q)`` distances ``|x - m|`` (``inf`` for the linear rows).
    mask : Tensor
        ``(R, Q)`` bool: the row is present.
    clear : Tensor
        ``(R, Q)`` bool: a clearance row (not a linear one).
    """

    a: Tensor
    b: Tensor
    c: Tensor
    dist: Tensor
    mask: Tensor
    clear: Tensor


def row_norm(v: Tensor) -> Tensor:
    """``|v|`` over the last (short) axis: a product of the squares with ones, several times faster than
    ``Tensor.norm`` or a sum there (measured on ``(1000, 100, 3)``)."""
    return ((v * v) @ v.new_ones(v.shape[-1])).sqrt()


def dot(a: Tensor, b: Tensor) -> Tensor:
    """Dot products over the last axis.

    Parameters
    ----------
    a, b : Tensor
        ``(..., n)``, broadcasting.

    Returns
    -------
    Tensor
        ``(...)``, ``(a * b).sum(-1)`` (an einsum: several times faster over a short last axis).
    """
    return torch.einsum("...i,...i->...", a, b)


def geometry(x: Tensor, rows: ClearanceRows) -> Geometry:
    """Every row at the points ``x``.

    Parameters
    ----------
    x : Tensor
        ``(R, T, n)`` points.
    rows : ClearanceRows
        The rows of the ``R`` problems.

    Returns
    -------
    Geometry
        Normals, offsets, values and distances of the ``(K + L) T`` rows; a point that sits on a
        repeller (closer than ``1e-14 * length``) takes the row's ``fallback`` direction.
    """
    R, n = x.shape[0], x.shape[-1]
    d = x[:, None] - rows.m
    dist = torch.linalg.vector_norm(d, dim=-1)
    near = dist > 1e-14 * rows.length[:, None, None]
    u = torch.where(near[..., None], d / dist.clamp_min(1e-300)[..., None], rows.fallback)
    b, c = dot(u, rows.m) + rows.r, dist - rows.r
    a, mask = u, rows.mask
    if rows.lin_a.shape[1]:
        a, mask = torch.cat([u, rows.lin_a], 1), torch.cat([rows.mask, rows.lin_mask], 1)
        b = torch.cat([b, rows.lin_b], 1)
        c = torch.cat([c, dot(rows.lin_a, x[:, None]) - rows.lin_b], 1)
        dist = torch.cat([dist, torch.full_like(rows.lin_b, math.inf)], 1)
    clear = torch.zeros_like(mask)
    clear[:, : rows.m.shape[1]] = True
    return Geometry(a.reshape(R, -1, n), b.reshape(R, -1), c.reshape(R, -1), dist.reshape(R, -1),
                    mask.reshape(R, -1), clear.reshape(R, -1))


def select_geo(geo: Geometry, idx: Tensor) -> Geometry:
    """The rows of problems ``idx``.

    Parameters
    ----------
    geo : Geometry
        Rows of ``R`` problems.
    idx : Tensor
        ``(R',)`` long indices (or ``(R,)`` bool).

    Returns
    -------
    Geometry
        Rows of the ``R'`` selected problems.
    """
    return Geometry(geo.a[idx], geo.b[idx], geo.c[idx], geo.dist[idx], geo.mask[idx], geo.clear[idx])


def working_set(sel: Tensor) -> tuple[Tensor, Tensor]:
    """Indices ``(R, w)`` of the selected entries of ``sel (R, Q)`` (padded with unselected ones) and
    their validity ``(R, w)`` bool; ``w >= 1``."""
    count = sel.sum(-1)
    w = max(int(count.max()), 1) if sel.numel() else 1
    Q = sel.shape[-1]
    # the selected entries in order, then the others in order (a stable argsort's first w): the top w
    # of 2Q - j (selected) and Q - j (not), about twice as fast as the sort for w << Q
    score = torch.where(sel, 2 * Q, Q) - torch.arange(Q, device=sel.device)
    order = torch.topk(score, min(w, Q), dim=-1).indices
    valid = torch.arange(w, device=sel.device)[None, :] < count[:, None]
    return order, valid


def take(v: Tensor, idx: Tensor) -> Tensor:
    """``v[r, idx[r, j]]`` for ``v (R, Q, ...)``."""
    return v[torch.arange(v.shape[0], device=v.device)[:, None], idx]
