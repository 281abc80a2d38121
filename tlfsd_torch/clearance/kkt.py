"""The certificate of a clearance solution (KKT residuals, the second-order test) and the implicit step.

Residuals (``(R,)``, all ``>= 0``; ``h`` = mean diagonal of ``H``, ``l = rows.length``)
-------------------------------------------------------------------------------------
``stationarity = max_t |2 (H (x - x0))_t - sum_i mu_i a_i(x)| / (h l)`` (the band ``Hb``),
``feasibility = max(0, -min_i c_i) / l`` (``c = |x - m| - r`` or ``a^T x - b``),
``complementarity = max_i |mu_i c_i| / (h l^2)``, ``dual = max(0, -min mu) / (h l)``;
``converged`` where all are below ``tol``. ``second_order``: the Lagrangian's Hessian is positive
definite on the tangent space of the active rows, tested as ``(S_A / 2)^{-1} - C + sigma N N^T``
positive definite at the active times (Debreu's lemma; ``S_A`` the blocks at those times): with
the first-order conditions, a strict local minimiser.

:func:`implicit_step` makes the solution differentiable: one Newton step of the KKT system on the
active set from the detached solution, whose value is the solution and whose gradient is the
implicit-function-theorem one; :func:`kkt_matrix` is that system's Jacobian.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .inverse import Inverse
from .qp import blockdiag
from .rows import ClearanceRows, ClearanceSolution, Geometry, geometry, row_norm, take, working_set

__all__ = ["certificate", "cost", "h_scale", "implicit_step", "kkt_matrix", "residuals", "second_order",
           "second_order_test", "stationarity"]


def _hmul(Hb: Tensor, v: Tensor) -> Tensor:
    """``H v`` for the band ``Hb (B, T, p+1, n, n)`` (``B`` in ``{1, R}``) and ``v (R, T, n)``: every
    block row ``H[t, t-p : t+p]`` against a window of ``v`` (one einsum; a shared band is not copied)."""
    B, T, p1, n, _ = Hb.shape
    p = min(p1 - 1, T - 1)
    rowb = Hb.new_zeros(B, T, 2 * p + 1, n, n)
    D = Hb[:, :, 0]
    rowb[:, :, p] = 0.5 * (D + D.mT)
    for j in range(1, p + 1):
        rowb[:, j:, p - j] = Hb[:, j:, j]
        rowb[:, : T - j, p + j] = Hb[:, j:, j].mT
    win = torch.nn.functional.pad(v, (0, 0, p, p)).unfold(1, 2 * p + 1, 1)  # (R, T, n, 2p+1)
    return torch.einsum("tkiq,rtqk->rti" if B == 1 else "rtkiq,rtqk->rti", rowb[0] if B == 1 else rowb, win)


def h_scale(Hb: Tensor) -> Tensor:
    """Mean diagonal entry of ``H``, ``(B,)``: the scale of ``H`` in the residuals."""
    return torch.diagonal(Hb[:, :, 0], dim1=-2, dim2=-1).mean((-1, -2))


def cost(Hb: Tensor, d: Tensor) -> Tensor:
    """The objective ``J = d^T H d``.

    Parameters
    ----------
    Hb : Tensor
        ``(B, T, p+1, n, n)`` band of ``H`` (``B`` in ``{1, R}``).
    d : Tensor
        ``(R, T, n)`` displacements ``x - x0``.

    Returns
    -------
    Tensor
        ``(R,)``.
    """
    return (d * _hmul(Hb, d)).sum((-1, -2))


def stationarity(Hb: Tensor, x: Tensor, x0: Tensor, force: Tensor, length: Tensor) -> Tensor:
    """``(R,)`` ``max_t |2 (H (x - x0))_t - force_t| / (h l)`` (``h`` the mean diagonal of ``H``): the
    stationarity residual, with ``H`` applied from its band ``Hb (B, T, p+1, n, n)``; ``force (R, T, n)``
    the rows' ``sum_i mu_i a_i``."""
    h = h_scale(Hb).expand(x.shape[0])
    return row_norm(2.0 * _hmul(Hb, x - x0) - force).amax(-1) / (h * length)


def residuals(x: Tensor, x0: Tensor, Hb: Tensor, rows: ClearanceRows, mu: Tensor,
              geo: Geometry | None = None) -> tuple[Tensor, ...]:
    """The four normalised KKT residuals (module docstring).

    Parameters
    ----------
    x, x0 : Tensor
        ``(R, T, n)`` the point and the unconstrained minimiser.
    Hb : Tensor
        ``(B, T, p+1, n, n)`` band of ``H`` (``B`` in ``{1, R}``).
    rows : ClearanceRows
    mu : Tensor
        ``(R, Q)`` multipliers (flat layout).
    geo : Geometry, optional
        The rows at ``x``, if at hand.

    Returns
    -------
    tuple of Tensor
        ``(stationarity, feasibility, complementarity, dual)``, each ``(R,)``.
    """
    R, T, n = x.shape
    geo = geometry(x, rows) if geo is None else geo
    h, L = h_scale(Hb).expand(R), rows.length
    mu = torch.where(geo.mask, mu, 0.0)
    force = torch.einsum("rkt,rktn->rtn", mu.reshape(R, -1, T), geo.a.reshape(R, -1, T, n))
    stat = stationarity(Hb, x, x0, force, L)
    if geo.c.shape[1] == 0:
        zero = x.new_zeros(R)
        return stat, zero, zero, zero
    feas = (-torch.where(geo.mask, geo.c, math.inf).amin(-1)).clamp_min(0) / L
    comp = (mu * torch.where(geo.mask, geo.c, 0.0)).abs().amax(-1) / (h * L * L)
    dual = (-mu.amin(-1)).clamp_min(0) / (h * L)
    return stat, feas, comp, dual


def second_order(x: Tensor, inv: Inverse, rows: ClearanceRows, mu: Tensor, active: Tensor) -> Tensor:
    """Whether the Lagrangian's Hessian is positive definite on the active rows' tangent space (module
    docstring): :func:`second_order_test` on the active rows at ``x``.

    Parameters
    ----------
    x : Tensor
        ``(R, T, n)`` the point.
    inv : DenseInverse or BandedInverse
        ``H^{-1}`` (batch 1 or ``R``).
    rows : ClearanceRows
    mu, active : Tensor
        ``(R, Q)`` multipliers and active set (flat layout).

    Returns
    -------
    Tensor
        ``(R,)`` bool (True where no row is active).
    """
    R, T, n = x.shape
    geo = geometry(x, rows)
    act = active & geo.mask
    if not bool(act.any()):
        return torch.ones(R, dtype=torch.bool, device=x.device)
    idx, valid = working_set(act)
    a = torch.where(valid[..., None], take(geo.a, idx), 0.0)
    c = torch.where(valid & take(geo.clear, idx), take(mu, idx) / take(geo.dist, idx), 0.0)
    return second_order_test(inv, idx % T, a, c, valid)


def second_order_test(inv: Inverse, t: Tensor, a: Tensor, c: Tensor, valid: Tensor, distinct: bool = False) -> Tensor:
    """The second-order sufficient condition at ``w`` active rows, ``(R,)`` bool.

    ``t (R, w)`` the rows' times, ``a (R, w, n)`` their unit normals, ``c (R, w)`` their curvature
    factor ``mu / |x_t - m|`` (0 for linear rows), ``valid (R, w)``. At the active times:
    ``(S / 2)^{-1} - C + sigma N`` positive definite (``S`` the inverse's blocks there, ``C`` the
    curvature ``c (I - a a^T)``, ``N = sum a a^T`` of the active rows, ``sigma = 1e6`` times the largest
    diagonal entry of ``(S / 2)^{-1}``; Debreu's lemma), by Cholesky. ``distinct``: the valid rows are
    at distinct times (one row per time; nothing to gather).
    """
    R, w, n = a.shape
    eye = torch.eye(n, dtype=a.dtype, device=a.device)
    aa = a[..., :, None] * a[..., None, :]
    if distinct:
        tidx, tval, u = t, valid, w
        C, N = c[..., None, None] * (eye - aa), aa
    else:
        ar = torch.arange(R, device=a.device)[:, None].expand_as(t)
        tsel = a.new_zeros(R, inv.T).index_put_((ar, t), valid.to(a.dtype), accumulate=True) > 0
        tidx, tval = working_set(tsel)  # the active times, ascending
        u = tidx.shape[1]
        pos = (tsel.long().cumsum(-1) - 1).clamp_min(0).gather(1, t)  # each row's place among them
        C = a.new_zeros(R, u, n, n).index_put_((ar, pos), c[..., None, None] * (eye - aa), accumulate=True)
        N = a.new_zeros(R, u, n, n).index_put_((ar, pos), aa, accumulate=True)
    M, ok = _reduced_hessian(inv, tidx, tval, C, N)
    _, info = torch.linalg.cholesky_ex(M)
    return ok & (info == 0)


def _reduced_hessian(inv: Inverse, tidx: Tensor, tval: Tensor, C: Tensor, N: Tensor) -> tuple[Tensor, Tensor]:
    """``(S / 2)^{-1} - C + sigma N`` at the active times ``tidx (R, u)`` (:func:`second_order_test`),
    ``(R, u n, u n)``, and whether ``S / 2`` was positive definite ``(R,)``."""
    R, u, n = C.shape[:3]
    both = (tval[:, :, None] & tval[:, None, :])[:, :, None, :, None].expand(R, u, n, u, n).reshape(R, u * n, u * n)
    big = torch.eye(u * n, dtype=C.dtype, device=C.device)
    S = torch.where(both, 0.5 * inv.blocks(tidx).reshape(R, u * n, u * n), big)
    Ls, info = torch.linalg.cholesky_ex(S)
    Sinv = torch.cholesky_inverse(Ls)
    sigma = 1e6 * torch.diagonal(Sinv, dim1=-2, dim2=-1).amax(-1)
    G = torch.where(tval[..., None, None], sigma[:, None, None, None] * N - C, 0.0)
    return Sinv + blockdiag(G.reshape(R, u, n, n)), info == 0


def kkt_matrix(S: Tensor, a: Tensor, C: Tensor, valid: Tensor) -> Tensor:
    """The Jacobian of the contact KKT system in ``H^{-1}`` form, ``(R, w (n + 1), w (n + 1))``.

    For ``F1 = z - x0_A - S (mu * a(z)) / 2`` and ``F2 = c_A(z)`` at ``w`` rows (one per time):
    ``[[I - S C / 2, -S a / 2], [a^T, 0]]``; ``S (R, w, n, w, n)`` the inverse's blocks at the rows'
    times, ``a (R, w, n)`` the rows' unit normals, ``C (R, w, n, n)`` their curvature
    ``mu (I - a a^T) / |z - m|`` (0 for linear rows), ``valid (R, w)`` (padding rows are identity).
    """
    R, w, n = a.shape
    S = S * (valid[:, :, None, None, None] & valid[:, None, None, :, None])
    top = torch.eye(w * n, dtype=a.dtype, device=a.device) - 0.5 * torch.einsum(
        "ripjq,rjqs->ripjs", S, C).reshape(R, w * n, w * n)
    right = -0.5 * torch.einsum("ripjq,rjq->ripj", S, a).reshape(R, w * n, w)
    low = a.new_zeros(R, w, w, n)
    ar = torch.arange(w, device=a.device)
    low[:, ar, ar] = a
    corner = torch.diag_embed((~valid).to(a.dtype))
    return torch.cat([torch.cat([top, right], -1), torch.cat([low.reshape(R, w, w * n), corner], -1)], -2)


def certificate(x: Tensor, x0: Tensor, inverse: Inverse, Hb: Tensor, rows: ClearanceRows, mu: Tensor,
                active: Tensor, tol: float) -> tuple[Tensor, tuple[Tensor, ...], Tensor]:
    """The certificate of a candidate solution (module docstring), independent of how it was found.

    ``mu, active (R, (K + L) T)`` (flat layout). Returns ``(converged, (stationarity, feasibility,
    complementarity, dual), second_order)``: ``converged (R,)`` where all four residuals are below
    ``tol`` (and finite), ``second_order (R,)`` the second-order sufficient condition.
    """
    r = residuals(x, x0, Hb, rows, mu)
    conv = (torch.stack(r) <= tol).all(0)  # False where not finite
    return conv, r, second_order(x, inverse, rows, mu, active)


def _scatter_times(v: Tensor, t: Tensor, T: int) -> Tensor:
    """``sum_j e_{t_j} v_j``: ``v (R, w, n)`` at times ``t (R, w)`` -> ``(R, T, n)``."""
    R = v.shape[0]
    ar = torch.arange(R, device=v.device)[:, None].expand_as(t)
    return v.new_zeros(R, T, v.shape[-1]).index_put((ar, t), v, accumulate=True)


def implicit_step(sol: ClearanceSolution, x0: Tensor, inverse: Inverse, rows: ClearanceRows) -> Tensor:
    """One Newton step of the KKT system on ``sol``'s active set from the detached solution.

    The KKT system in ``H^{-1}`` form, ``F1 = x - x0 - H^{-1} sum_A mu_i a_i(x) / 2 = 0``,
    ``F2 = c_A(x) = 0``, is linearised at the detached ``(sol.x, sol.mu)`` with a detached
    Jacobian; its residuals carry the graphs of ``x0``, ``inverse``, ``rows.m``, ``rows.r``
    (and ``rows.lin_a``, ``rows.lin_b``). The value equals ``sol.x`` to rounding and the gradient
    is the implicit-function-theorem gradient of the solution (its active set held).

    Returns
    -------
    Tensor
        ``(R, T, n)``.
    """
    xs = sol.x.detach()
    R, T, n = xs.shape
    mu = sol.mu.detach().reshape(R, -1)
    geo = geometry(xs, rows)  # carries the rows' graphs
    act = sol.active.reshape(R, -1) & geo.mask
    idx, valid = working_set(act)
    t, w = idx % T, idx.shape[1]
    e1 = xs - x0 - 0.5 * inverse.apply((torch.where(act, mu, 0.0)[..., None] * geo.a).reshape(R, -1, T, n).sum(1))
    e2 = torch.where(valid, take(geo.c, idx), 0.0)
    with torch.no_grad():
        a = torch.where(valid[..., None], take(geo.a, idx).detach(), 0.0)
        c = torch.where(valid & take(geo.clear, idx), take(mu, idx) / take(geo.dist.detach(), idx), 0.0)
        C = c[..., None, None] * (torch.eye(n, dtype=xs.dtype, device=xs.device) - a[..., :, None] * a[..., None, :])
        inv_d = inverse.detach()
        K = kkt_matrix(inv_d.blocks(t), a, C, valid)
    rhs = torch.cat([-take(e1, t).reshape(R, w * n), -e2], -1)
    sol_ = torch.linalg.solve(K, rhs[..., None])[..., 0]
    dz, dmu = sol_[:, : w * n].reshape(R, w, n), sol_[:, w * n:]
    force = (C @ dz[..., None])[..., 0] + a * dmu[..., None]
    return xs - e1 + 0.5 * inv_d.apply(_scatter_times(force, t, T))
