"""One QP step of the clearance solver, in its dual on a working set of rows.

:func:`qp` linearises the rows at the iterate (the "Method" of
:mod:`tlfsd_torch.clearance.active_set`), grows a working set until no row is violated, and solves
the dual LCP by primal-dual active sets, warm-started; the clearances' curvature enters as a
low-rank (Woodbury) update of ``H^{-1}``'s blocks at the rows' times.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .inverse import Inverse
from .rows import ClearanceRows, Geometry, dot, take, working_set

__all__ = ["blockdiag", "qp"]


def _pdas(M: Tensor, q: Tensor, valid: Tensor, I: Tensor, tol: Tensor, max_iter: int) -> tuple[Tensor, Tensor, Tensor]:
    """The LCP ``w = M mu + q >= 0, mu >= 0, mu w = 0`` by primal-dual active sets (warm start ``I``).

    Full swaps first; after 10 rounds one flip at a time (Murty's least-index rule, finite for
    positive definite ``M``). Returns ``(mu, I, ok)``; ``tol (R,)``: slack tolerance on ``w``.
    """
    R, w = q.shape
    eye = torch.eye(w, dtype=M.dtype, device=M.device)
    dscale = torch.diagonal(M, dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1e-300)[:, None, None]
    I = I & valid
    ok = torch.zeros(R, dtype=torch.bool, device=M.device)
    mu = torch.zeros_like(q)
    for it in range(max_iter):
        both = I[:, :, None] & I[:, None, :]
        A = torch.where(both, M, 0.0) + eye * torch.where(I[:, None, :], 1e-13, 1.0) * dscale
        L, info = torch.linalg.cholesky_ex(A)
        if bool((info != 0).any()):
            mu = torch.linalg.lstsq(A, torch.where(I, -q, 0.0)[..., None]).solution[..., 0]
        else:
            mu = torch.cholesky_solve(torch.where(I, -q, 0.0)[..., None], L)[..., 0]
        mu = torch.where(I, mu, 0.0)
        wv = (M @ mu[..., None])[..., 0] + q
        bad_in, bad_out = I & (mu < 0), valid & ~I & (wv < -tol[:, None])
        ok = ~(bad_in | bad_out).any(-1)
        if bool(ok.all()):
            break
        if it < 10:
            I = (I & ~bad_in) | bad_out
        else:  # least index flip
            first = torch.argmax((bad_in | bad_out).to(torch.int8), -1, keepdim=True)
            flip = torch.zeros_like(I).scatter_(-1, first, True) & ~ok[:, None]
            I = I ^ flip
    return mu, I, ok


def blockdiag(v: Tensor) -> Tensor:
    """The block-diagonal matrix of a batch of blocks.

    Parameters
    ----------
    v : Tensor
        ``(R, w, n, m)`` blocks.

    Returns
    -------
    Tensor
        ``(R, w n, w m)`` block-diagonal, with blocks ``v[:, i]``.
    """
    R, w, n, m = v.shape
    eye = torch.eye(w, dtype=v.dtype, device=v.device)
    return (v[:, :, :, None, :] * eye[:, None, :, None]).reshape(R, w * n, w * m)


def _reduced(S: Tensor, E: Tensor | None, z0: Tensor, zk: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """The QP's reduced inverse ``Z = U^T Q^{-1} U`` and unconstrained point ``z_u`` at the working rows.

    ``Q = 2 H - U E E^T U^T`` (curvature ``C = E E^T`` per row, ``E (R, w, n, n)``), by Woodbury:
    ``Z = S/2 + Y K^{-1} Y^T`` with ``Y = (S/2) E`` and ``K = I - E^T (S/2) E``;
    ``z_u = z0 + Y K^{-1} E^T z0 - Z C zk``. Where ``K`` is not positive definite (``Q`` indefinite)
    the curvature is scaled down until it is (``0.9 / lambda_max(E^T (S/2) E)``). Flat layout:
    ``S, Z (R, w n, w n)``, ``z0, zk, z_u (R, w n, 1)``. Returns ``(Z, z_u, pd, Eb)`` (``Eb``: the
    block-diagonal curvature factor used, 0 where not positive definite; ``None`` without curvature).
    """
    R, wn = z0.shape[:2]
    Z = 0.5 * S
    pd = torch.ones(R, dtype=torch.bool, device=S.device)
    if E is None or E.shape[2] == 1:
        return Z, z0, pd & (E is None), None
    Eb = blockdiag(E)
    Y = Z @ Eb
    G = Eb.mT @ Y
    top = torch.linalg.eigvalsh(G)[:, -1]
    theta = torch.where(top < 0.99, 1.0, 0.9 / top.clamp_min(1e-300))  # curvature scaled down where Q is not PD
    st = theta.sqrt()[:, None, None]
    Eb, Y, G = Eb * st, Y * st, G * theta[:, None, None]
    eye = torch.eye(G.shape[-1], dtype=S.dtype, device=S.device)
    Lk, info = torch.linalg.cholesky_ex(eye - G)
    pd = info == 0
    Eb = torch.where(pd[:, None, None], Eb, 0.0)
    Lk = torch.where(pd[:, None, None], Lk, eye)
    W = torch.linalg.solve_triangular(Lk, (Y * pd[:, None, None]).mT, upper=False)  # L^{-1} Y^T  (R, wm, wn)
    Z = Z + W.mT @ W
    corr = W.mT @ torch.linalg.solve_triangular(Lk, Eb.mT @ z0, upper=False)  # Y K^{-1} E^T z0
    zu = z0 + corr - Z @ (Eb @ (Eb.mT @ zk))
    return Z, zu, pd, Eb


def qp(x0: Tensor, xk: Tensor, inv: Inverse, rows: ClearanceRows, geo: Geometry, mu: Tensor, I: Tensor,
       curvature: bool, near: float, max_lcp: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One QP step from ``xk`` (:mod:`tlfsd_torch.clearance.active_set`) on a working set grown until no
    row is violated.

    Parameters
    ----------
    x0 : Tensor
        ``(R, T, n)`` the unconstrained minimiser.
    xk : Tensor
        ``(R, T, n)`` the (feasible) iterate the rows are linearised at.
    inv : DenseInverse or BandedInverse
        ``H^{-1}`` (batch 1 or ``R``).
    rows : ClearanceRows
    geo : Geometry
        The rows at ``xk``.
    mu, I : Tensor
        ``(R, Q)`` the last multipliers and active set (warm start, curvature).
    curvature : bool
        Use the Lagrangian's Hessian (the SQP step); else ``2 H`` (the convex-concave step).
    near : float
        Rows within ``near * length`` of their bound start in the working set.
    max_lcp : int
        Bound on the primal-dual active-set iterations of the dual.

    Returns
    -------
    x : Tensor
        ``(R, T, n)`` the step's point.
    mu, I : Tensor
        ``(R, Q)`` its multipliers and active set.
    ok : Tensor
        ``(R,)`` bool: the dual solve converged and no row is violated.
    sqp : Tensor
        ``(R,)`` bool: the step used the curvature (the Lagrangian was positive definite).
    """
    R, T, n = x0.shape
    L = rows.length
    sel = geo.mask & ((geo.c <= near * L[:, None]) | I)
    tol = 1e-12 * L
    ar = torch.arange(R, device=x0.device)[:, None]
    for _ in range(8):
        idx, valid = working_set(sel)
        t, w = idx % T, idx.shape[1]
        aW = torch.where(valid[..., None], take(geo.a, idx), 0.0)
        z0, zk = take(x0, t).reshape(R, w * n, 1), take(xk, t).reshape(R, w * n, 1)
        E = None
        if curvature:
            c = torch.where(valid & take(geo.clear, idx), take(mu, idx) / take(geo.dist, idx), 0.0).clamp_min(0)
            eye = torch.eye(n, dtype=aW.dtype, device=aW.device)
            E = (eye - aW[..., :, None] * aW[..., None, :]) * c.sqrt()[..., None, None]  # C = E E^T
        Z, zu, sqp, Eb = _reduced(inv.blocks(t).reshape(R, w * n, w * n), E, z0, zk)
        Ab = blockdiag(aW[..., None])  # (R, w n, w)
        ZA = Z @ Ab
        q = torch.where(valid, (Ab.mT @ zu)[..., 0] - take(geo.b, idx), 0.0)
        muW, IW, ok = _pdas(Ab.mT @ ZA, q, valid, take(I, idx), tol, max_lcp)
        F = Ab @ muW[..., None]
        if Eb is not None:
            F = F + Eb @ (Eb.mT @ (zu + ZA @ muW[..., None] - zk))
        Ff = x0.new_zeros(R, T, n).index_put_((ar.expand_as(t), t), F.reshape(R, w, n), accumulate=True)
        x = x0 + 0.5 * inv.apply(Ff)
        lin = dot(geo.a, x.repeat(1, geo.a.shape[1] // T, 1)) - geo.b
        viol = geo.mask & ~sel & (lin < -tol[:, None])
        if not bool(viol.any()):
            break
        sel = sel | viol
    mu_f = torch.zeros_like(geo.c).scatter_(1, idx, torch.where(valid, muW, 0.0))
    I_f = torch.zeros_like(geo.mask).scatter_(1, idx, IW & valid)
    return x, mu_f, I_f, ok & ~viol.any(-1), sqp & curvature
