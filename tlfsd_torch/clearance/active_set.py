"""A batched active-set SQP solver for the clearance problem (issue 13), in data units.

Problem (``R`` problems, batched)
---------------------------------
    ``min_x J(x) = (x - x0)^T H (x - x0)``  over ``x (R, T, n)``
    ``s.t.  |x_t - m_kt| >= r_kt``  on ``rows.mask`` (``K`` repellers: reverse-convex rows),
    ``lin_a_lt^T x_t >= lin_b_lt``  on ``rows.lin_mask`` (``L`` fixed linear rows).

``H`` is symmetric positive definite (pinned points as identity blocks, mask False there).
Multipliers ``mu (R, K + L, T)`` of ``J``: ``2 H (x - x0) = sum_i mu_i a_i(x)`` with ``a_i`` the
unit normal ``(x_t - m)/|x_t - m|`` (or ``lin_a``).

Method
------
Every step solves one QP on the linearisation at the (feasible) iterate ``x_k``: the rows become
half-spaces ``a_i(x_k)^T x_t >= b_i``, which lie *inside* the feasible set (``|x - m|`` is convex,
so it is above its linearisation), hence every step's point is feasible. The QP's Hessian is the
Lagrangian's, ``2 H - U C U^T`` (``C`` the clearances' curvature ``mu (I - a a^T) / |x - m|``, an
SQP step, quadratic convergence; ``C`` scaled down where ``2 H - U C U^T`` is not positive
definite), else ``2 H`` (the convex-concave step, monotone in ``J``). The iterates are feasible, so
no merit function trades feasibility for ``J``: the SQP step is kept where the KKT residual at
least halves, or, backtracking along it with the points put back on their balls (a second-order
correction), where ``J`` decreases; else the step is the convex-concave one. The QP is solved in its
dual on a *working set* of rows (active or near-active, padded over the batch; rows it violates
are added, constraint generation): with ``S = U^T H^{-1} U`` (``H^{-1}``'s blocks at the rows'
times, :meth:`DenseInverse.blocks`) the curvature is a low-rank (Woodbury) update on the rows'
tangent projectors, ``M = A Z A^T`` a small LCP in ``mu``, solved by a primal-dual active set
method warm-started from the last step (1-2 iterations once the set settles). The point is
``x = x0 + H^{-1} U F / 2`` (one product with ``H^{-1}``, :meth:`DenseInverse.apply`).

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
implicit-function-theorem one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputError
from ..quadratic.solver import BandedCholesky, band_to_dense

__all__ = ["ClearanceRows", "ClearanceSolution", "DenseInverse", "BandedInverse", "solve_clearance_qp",
           "implicit_step", "certificate", "kkt_matrix", "working_set", "take", "row_norm", "h_scale", "stationarity",
           "second_order_test"]

# memory bound of one batch chunk: problems * (working rows * n)^2 elements of the gathered blocks
_CHUNK_ELEMENTS = 2**24


@dataclass(frozen=True)
class ClearanceRows:
    """The rows of ``R`` clearance problems (module docstring), data units.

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
    """Result of :func:`solve_clearance_qp` (residuals: module docstring).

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


class DenseInverse:
    """``H^{-1}`` held densely, ``(B, T n, T n)`` with ``B == 1`` (shared) or ``B == R``.

    Parameters
    ----------
    inv : Tensor
        ``(B, T n, T n)`` symmetric positive definite.
    T, n : int
    """

    def __init__(self, inv: Tensor, T: int, n: int) -> None:
        if inv.ndim != 3 or inv.shape[-1] != T * n or inv.shape[-2] != T * n:
            raise InputError(f"the inverse must have shape (B, {T * n}, {T * n}), got {tuple(inv.shape)}")
        self.inv, self.T, self.n = inv, T, n

    @classmethod
    def from_band(cls, Hb: Tensor) -> DenseInverse:
        """From the band ``Hb (B, T, p+1, n, n)`` (:mod:`tlfsd_torch.quadratic.solver` layout); differentiable."""
        if Hb.ndim != 5:
            raise InputError(f"Hb must have shape (B, T, p+1, n, n), got {tuple(Hb.shape)}")
        L, info = torch.linalg.cholesky_ex(band_to_dense(Hb))
        if bool((info != 0).any()):
            raise InputError("H is not positive definite: make the band's matrix symmetric positive definite")
        return cls(torch.cholesky_inverse(L), Hb.shape[1], Hb.shape[-1])

    @property
    def batch(self) -> int:
        """``B``."""
        return self.inv.shape[0]

    def _five(self) -> Tensor:
        return self.inv.reshape(-1, self.T, self.n, self.T, self.n)

    def apply(self, v: Tensor) -> Tensor:
        """``H^{-1} v`` for ``v (R, T, n)``."""
        R = v.shape[0]
        flat = v.reshape(R, -1)
        out = flat @ self.inv[0] if self.batch == 1 else (self.inv @ flat[..., None])[..., 0]
        return out.reshape(v.shape)

    def apply_at(self, t: Tensor, f: Tensor) -> Tensor:
        """``H^{-1} sum_j e_{t_j} f_j`` for ``t (R, k)`` long and ``f (R, k, n)``: ``(R, T, n)``.

        Shared inverse: one product of the coefficients at the distinct times with the inverse's rows
        there (a batch of starts touches few distinct times); else the rows of each problem's own.
        """
        R, k = t.shape
        n = self.n
        ar = torch.arange(n, device=t.device)
        if self.batch == 1 and R * k > 16:  # (a few rows: gathered directly)
            uniq, pos = torch.unique(t, return_inverse=True)
            coef = f.new_zeros(R, uniq.numel(), n).index_put_(
                (torch.arange(R, device=t.device)[:, None].expand_as(t), pos), f, accumulate=True)
            return (coef.reshape(R, -1) @ self.inv[0][(uniq[:, None] * n + ar).reshape(-1)]).reshape(R, self.T, n)
        flat = (t[:, :, None] * n + ar).reshape(R, k * n)
        rows = self.inv[0][flat] if self.batch == 1 else self.inv[torch.arange(R, device=t.device)[:, None], flat]
        return (f.reshape(R, 1, k * n) @ rows)[:, 0].reshape(R, self.T, n)

    def columns(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, T, n, k, n)``: the columns ``H^{-1}[:, :, t_j, :]``."""
        X5 = self._five()
        if self.batch == 1:
            return X5[0][:, :, t, :].permute(2, 0, 1, 3, 4)
        b = torch.arange(t.shape[0], device=t.device)
        return X5[b[:, None], :, :, t, :].permute(0, 2, 3, 1, 4)

    def blocks(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, k, n, k, n)``: ``H^{-1}[t_i, :, t_j, :]``."""
        R, k = t.shape
        n = self.n
        flat = (t[:, :, None] * n + torch.arange(n, device=t.device)).reshape(R, k * n)
        if self.batch == 1:
            return self.inv[0][flat[:, :, None], flat[:, None, :]].reshape(R, k, n, k, n)
        b = torch.arange(R, device=t.device)[:, None, None]
        return self.inv[b, flat[:, :, None], flat[:, None, :]].reshape(R, k, n, k, n)

    def select(self, idx: Tensor) -> DenseInverse:
        """The inverses of problems ``idx`` (itself for ``B == 1``)."""
        return self if self.batch == 1 else DenseInverse(self.inv[idx], self.T, self.n)

    def detach(self) -> DenseInverse:
        """The same inverse without its autograd graph."""
        return DenseInverse(self.inv.detach(), self.T, self.n)


class BandedInverse:
    """``H^{-1}`` through a banded factor (:class:`tlfsd_torch.quadratic.solver.BandedCholesky`, batch ``(B,)``).

    For large ``T n``: columns and blocks are solves with unit right-hand sides.
    """

    def __init__(self, factor: BandedCholesky) -> None:
        if len(factor.batch_shape) != 1:
            raise InputError(f"the factor must have batch shape (B,), got {tuple(factor.batch_shape)}")
        if not factor.all_ok:
            raise InputError("H is not positive definite: make the band's matrix symmetric positive definite")
        self.factor, self.T, self.n = factor, factor.T, factor.n

    @classmethod
    def from_band(cls, Hb: Tensor) -> BandedInverse:
        """From the band ``Hb (B, T, p+1, n, n)``."""
        from ..quadratic.solver import banded_cholesky

        return cls(banded_cholesky(Hb))

    @property
    def batch(self) -> int:
        """``B``."""
        return self.factor.batch_shape[0]

    def apply(self, v: Tensor) -> Tensor:
        """``H^{-1} v`` for ``v (R, T, n)``."""
        return self.factor.solve(v, columns=False)

    def apply_at(self, t: Tensor, f: Tensor) -> Tensor:
        """``H^{-1} sum_j e_{t_j} f_j`` for ``t (R, k)`` long and ``f (R, k, n)``: ``(R, T, n)``."""
        R = t.shape[0]
        ar = torch.arange(R, device=t.device)[:, None].expand_as(t)
        return self.apply(f.new_zeros(R, self.T, self.n).index_put((ar, t), f, accumulate=True))

    def columns(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, T, n, k, n)``."""
        R, k = t.shape
        T, n = self.T, self.n
        E = torch.zeros(R, T, n, k, n, dtype=self.factor.logdet().dtype, device=t.device)
        eye = torch.eye(n, dtype=E.dtype, device=E.device)
        E[torch.arange(R, device=t.device)[:, None], t, :, torch.arange(k, device=t.device)[None, :], :] = eye
        return self.factor.solve(E.reshape(R, T, n, k * n), columns=True).reshape(R, T, n, k, n)

    def blocks(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, k, n, k, n)``."""
        cols = self.columns(t)  # (R, T, n, k, n)
        b = torch.arange(t.shape[0], device=t.device)
        return cols[b[:, None], t]  # (R, k, n, k, n)

    def select(self, idx: Tensor) -> BandedInverse:
        """The factors of problems ``idx`` (itself for ``B == 1``)."""
        return self if self.batch == 1 else BandedInverse(self.factor.select(idx))

    def detach(self) -> BandedInverse:
        """Itself (the factor's graph, if any, is kept: use a detached band to drop it)."""
        return self


Inverse = DenseInverse | BandedInverse


# ----------------------------------------------------------------------------------------------
# Rows, working sets, the dual QP
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Geometry:
    """Every row at a point, flattened over ``(K + L) T``: normals ``a (R, Q, n)``, half-space offsets
    ``b`` (``a^T x_t >= b``), values ``c`` (``|x - m| - r`` / ``a^T x - b``), distances ``dist`` (``inf``
    for the linear rows), ``mask`` and ``clear`` (bool: a clearance row)."""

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


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """``(a * b).sum(-1)`` (an einsum: several times faster over a short last axis)."""
    return torch.einsum("...i,...i->...", a, b)


def _geometry(x: Tensor, rows: ClearanceRows) -> _Geometry:
    R, n = x.shape[0], x.shape[-1]
    d = x[:, None] - rows.m
    dist = torch.linalg.vector_norm(d, dim=-1)
    near = dist > 1e-14 * rows.length[:, None, None]
    u = torch.where(near[..., None], d / dist.clamp_min(1e-300)[..., None], rows.fallback)
    b, c = _dot(u, rows.m) + rows.r, dist - rows.r
    a, mask = u, rows.mask
    if rows.lin_a.shape[1]:
        a, mask = torch.cat([u, rows.lin_a], 1), torch.cat([rows.mask, rows.lin_mask], 1)
        b = torch.cat([b, rows.lin_b], 1)
        c = torch.cat([c, _dot(rows.lin_a, x[:, None]) - rows.lin_b], 1)
        dist = torch.cat([dist, torch.full_like(rows.lin_b, math.inf)], 1)
    clear = torch.zeros_like(mask)
    clear[:, : rows.m.shape[1]] = True
    return _Geometry(a.reshape(R, -1, n), b.reshape(R, -1), c.reshape(R, -1), dist.reshape(R, -1),
                     mask.reshape(R, -1), clear.reshape(R, -1))


def _push_out(x: Tensor, rows: ClearanceRows, rounds: int = 20) -> Tensor:
    """Push points out of the balls (radially, deepest violation first): a start feasible for the clearances."""
    n = x.shape[-1]
    for _ in range(rounds):
        d = x[:, None] - rows.m
        dist = d.norm(dim=-1)
        u = torch.where((dist > 1e-14 * rows.length[:, None, None])[..., None], d / dist.clamp_min(1e-300)[..., None],
                        rows.fallback)
        viol = torch.where(rows.mask, rows.r - dist, torch.zeros_like(dist))
        worst, k = viol.amax(1), viol.argmax(1, keepdim=True)
        if not bool((worst > 0).any()):
            break
        uk = torch.gather(u, 1, k[..., None].expand(-1, -1, -1, n))[:, 0]
        rk = torch.gather(rows.r, 1, k)[:, 0]
        x = x + (worst.clamp_min(0) + torch.where(worst > 0, 1e-12 * rk, 0.0))[..., None] * uk
    return x


def working_set(sel: Tensor) -> tuple[Tensor, Tensor]:
    """Indices ``(R, w)`` of the selected entries of ``sel (R, Q)`` (padded with unselected ones) and
    their validity ``(R, w)`` bool; ``w >= 1``."""
    count = sel.sum(-1)
    w = max(int(count.max()), 1) if sel.numel() else 1
    order = torch.argsort((~sel).to(torch.int8), dim=-1, stable=True)[:, :w]
    valid = torch.arange(w, device=sel.device)[None, :] < count[:, None]
    return order, valid


def take(v: Tensor, idx: Tensor) -> Tensor:
    """``v[r, idx[r, j]]`` for ``v (R, Q, ...)``."""
    return v[torch.arange(v.shape[0], device=v.device)[:, None], idx]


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


def _blockdiag(v: Tensor) -> Tensor:
    """``(R, w, n, m)`` -> the block-diagonal ``(R, w n, w m)`` with blocks ``v[:, i]``."""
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
    Eb = _blockdiag(E)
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


def _qp(x0: Tensor, xk: Tensor, inv: Inverse, rows: ClearanceRows, geo: _Geometry, mu: Tensor, I: Tensor,
        curvature: bool, near: float, max_lcp: int) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One QP step from ``xk`` (module docstring) on a working set grown until no row is violated.

    ``mu, I (R, Q)``: the last multipliers and active set (warm start, curvature).
    Returns ``(x, mu, I, ok, sqp)`` (``ok``: the dual solve converged and no row is violated).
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
        Ab = _blockdiag(aW[..., None])  # (R, w n, w)
        ZA = Z @ Ab
        q = torch.where(valid, (Ab.mT @ zu)[..., 0] - take(geo.b, idx), 0.0)
        muW, IW, ok = _pdas(Ab.mT @ ZA, q, valid, take(I, idx), tol, max_lcp)
        F = Ab @ muW[..., None]
        if Eb is not None:
            F = F + Eb @ (Eb.mT @ (zu + ZA @ muW[..., None] - zk))
        Ff = x0.new_zeros(R, T, n).index_put_((ar.expand_as(t), t), F.reshape(R, w, n), accumulate=True)
        x = x0 + 0.5 * inv.apply(Ff)
        lin = _dot(geo.a, x.repeat(1, geo.a.shape[1] // T, 1)) - geo.b
        viol = geo.mask & ~sel & (lin < -tol[:, None])
        if not bool(viol.any()):
            break
        sel = sel | viol
    mu_f = torch.zeros_like(geo.c).scatter_(1, idx, torch.where(valid, muW, 0.0))
    I_f = torch.zeros_like(geo.mask).scatter_(1, idx, IW & valid)
    return x, mu_f, I_f, ok & ~viol.any(-1), sqp & curvature


# ----------------------------------------------------------------------------------------------
# Residuals and the second-order test
# ----------------------------------------------------------------------------------------------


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


def _cost(Hb: Tensor, d: Tensor) -> Tensor:
    return (d * _hmul(Hb, d)).sum((-1, -2))


def stationarity(Hb: Tensor, x: Tensor, x0: Tensor, force: Tensor, length: Tensor) -> Tensor:
    """``(R,)`` ``max_t |2 (H (x - x0))_t - force_t| / (h l)`` (``h`` the mean diagonal of ``H``): the
    stationarity residual, with ``H`` applied from its band ``Hb (B, T, p+1, n, n)``; ``force (R, T, n)``
    the rows' ``sum_i mu_i a_i``."""
    h = h_scale(Hb).expand(x.shape[0])
    return row_norm(2.0 * _hmul(Hb, x - x0) - force).amax(-1) / (h * length)


def _residuals(x: Tensor, x0: Tensor, Hb: Tensor, rows: ClearanceRows, mu: Tensor,
               geo: _Geometry | None = None) -> tuple[Tensor, ...]:
    """``(stationarity, feasibility, complementarity, dual)`` at ``x`` with ``mu (R, Q)`` (module docstring;
    ``geo``: the rows at ``x``, if at hand)."""
    R, T, n = x.shape
    geo = _geometry(x, rows) if geo is None else geo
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


def _second_order(x: Tensor, inv: Inverse, rows: ClearanceRows, mu: Tensor, active: Tensor) -> Tensor:
    """Lagrangian's Hessian PD on the active rows' tangent space, ``(R,)`` bool (module docstring):
    :func:`second_order_test` on the active rows at ``x``."""
    R, T, n = x.shape
    geo = _geometry(x, rows)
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
    return Sinv + _blockdiag(G.reshape(R, u, n, n)), info == 0


# ----------------------------------------------------------------------------------------------
# The solver
# ----------------------------------------------------------------------------------------------


def _check(x0: Tensor, inverse: Inverse, Hb: Tensor, rows: ClearanceRows, x_init: Tensor | None) -> None:
    """Raise :class:`InputError` on shapes or values that do not fit (the message says what to fix)."""
    if not isinstance(x0, Tensor) or x0.ndim != 3 or not x0.is_floating_point():
        raise InputError(f"x0 must be a floating (R, T, n) tensor, got {getattr(x0, 'shape', type(x0))}")
    R, T, n = x0.shape
    K, L = rows.m.shape[1] if rows.m.ndim == 4 else -1, rows.lin_a.shape[1] if rows.lin_a.ndim == 4 else -1
    want = {"m": (R, K, T, n), "r": (R, K, T), "mask": (R, K, T), "fallback": (R, K, T, n),
            "lin_a": (R, L, T, n), "lin_b": (R, L, T), "lin_mask": (R, L, T), "length": (R,)}
    for name, shape in want.items():
        v = getattr(rows, name)
        if not isinstance(v, Tensor) or tuple(v.shape) != shape or min(shape) < 0:
            raise InputError(f"rows.{name} must have shape {shape} (R, K, L, T, n from x0 {tuple(x0.shape)} "
                             f"and rows.m / rows.lin_a), got {tuple(getattr(v, 'shape', ()))}")
        if name in ("mask", "lin_mask") and v.dtype != torch.bool:
            raise InputError(f"rows.{name} must be a bool tensor, got {v.dtype}")
        if name not in ("mask", "lin_mask") and not bool(torch.isfinite(v).all()):
            raise InputError(f"rows.{name} holds NaN or inf: pass finite values")
    if not bool((rows.length > 0).all()) or bool((rows.r < 0).any()):
        raise InputError("rows.length must be > 0 and rows.r >= 0")
    if Hb.ndim != 5 or Hb.shape[0] not in (1, R) or tuple(Hb.shape[1:2] + Hb.shape[3:]) != (T, n, n):
        raise InputError(f"Hb must have shape (B, {T}, p+1, {n}, {n}) with B in (1, {R}), got {tuple(Hb.shape)}")
    if (inverse.T, inverse.n) != (T, n) or inverse.batch not in (1, R):
        raise InputError(f"the inverse is for T={inverse.T}, n={inverse.n}, batch {inverse.batch}; "
                         f"the problem has T={T}, n={n}, R={R}")
    for name, v in (("x0", x0), ("Hb", Hb)) + ((("x_init", x_init),) if x_init is not None else ()):
        if tuple(v.shape) != tuple(x0.shape) and name == "x_init":
            raise InputError(f"x_init must have the shape of x0 {tuple(x0.shape)}, got {tuple(v.shape)}")
        if not bool(torch.isfinite(v).all()):
            raise InputError(f"{name} holds NaN or inf: pass finite values")


def _select_geo(geo: _Geometry, idx: Tensor) -> _Geometry:
    return _Geometry(geo.a[idx], geo.b[idx], geo.c[idx], geo.dist[idx], geo.mask[idx], geo.clear[idx])


def _kkt(r: tuple[Tensor, ...]) -> Tensor:
    """The KKT residual that rates a step: the largest of the four normalised residuals."""
    return torch.stack(r).amax(0)


def _project(x: Tensor, rows: ClearanceRows, active: Tensor) -> Tensor:
    """Points with exactly one active row, a clearance, moved radially onto its ball where that keeps
    every row feasible (a second-order correction: the step's point lies outside the balls by the
    square of the move). ``active (R, (K + L) T)``."""
    R, T, n = x.shape
    K = rows.m.shape[1]
    act = active.reshape(R, -1, T)
    one = act[:, :K].sum(1) == 1
    one = one & ~act[:, K:].any(1)
    k = act[:, :K].to(torch.int8).argmax(1)  # (R, T)
    m = torch.gather(rows.m, 1, k[:, None, :, None].expand(R, 1, T, n))[:, 0]
    r = torch.gather(rows.r, 1, k[:, None])[:, 0]
    d = x - m
    dist = d.norm(dim=-1)
    xp = torch.where((one & (dist > r) & (dist > 0))[..., None], m + d * (r / dist.clamp_min(1e-300))[..., None], x)
    g = _geometry(xp, rows)
    okt = (~g.mask | (g.c >= 0)).reshape(R, -1, T).all(1)
    return torch.where(okt[..., None], xp, x)


def _step(x0: Tensor, x: Tensor, geo: _Geometry, inv: Inverse, Hb: Tensor, rows: ClearanceRows, mu: Tensor,
          I: Tensor, moved: Tensor, res: Tensor | None, near: float) -> tuple:
    """One outer step of the live problems: the SQP step where accepted, else the convex-concave one.

    Both keep the iterate feasible (the rows' linearisations lie inside the feasible set). The SQP
    step ``d`` (``res (R,)``: the KKT residual at ``x``; ``None``: the first step, convex-concave) is
    accepted where positive definite, no point moved farther than ``clamp(2 moved, 0.05 l, 0.1 l)``
    and either the residual at least halves or, backtracking ``x + s d`` (``s = 1, 1/2, ... 1/16``,
    each point with one active clearance put back on its ball, :func:`_project`), ``J`` decreases.
    ``geo``: the rows at ``x``. Returns ``(x, geometry, mu, I, ok, sqp, residuals)``.
    """
    max_lcp = 10 + 3 * int(geo.mask.sum(-1).max()) if geo.mask.numel() else 10
    xn, mun, In, ok, sqp = _qp(x0, x, inv, rows, geo, mu, I, res is not None, near, max_lcp)
    gn = _geometry(xn, rows)
    r = _residuals(xn, x0, Hb, rows, mun, gn)
    if res is None:
        return xn, gn, mun, In, ok, sqp, r
    L = rows.length
    cap = torch.minimum(torch.maximum(2.0 * moved, 0.05 * L), 0.1 * L)
    good = sqp & ok & ((xn - x).norm(dim=-1).amax(-1) <= cap)  # False where not finite
    done = good & (_kkt(r) <= 0.5 * res)
    if bool((done | ~good).all()):
        lazy = ~done
    else:
        j0, act, d = _cost(Hb, x - x0), In & (mun > 0), xn - x
        for s in (1.0, 0.5, 0.25, 0.125, 0.0625):
            xs = _project(x + s * d, rows, act)
            take = good & ~done & (_cost(Hb, xs - x0) < j0)
            xn = torch.where(take[:, None, None], xs, xn)
            done = done | take
            if bool((done | ~good).all()):
                break
        gn = _geometry(xn, rows)
        r = _residuals(xn, x0, Hb, rows, mun, gn)
        lazy = ~done
    if not bool(lazy.any()):
        return xn, gn, mun, In, ok, sqp, r
    bad = torch.nonzero(lazy)[:, 0]
    xc, muc, Ic, okc, _ = _qp(x0[bad], x[bad], inv.select(bad), rows.select(bad), _select_geo(geo, bad), mu[bad],
                              I[bad], False, near, max_lcp)
    sub = rows.select(bad)
    gc = _geometry(xc, sub)
    rc = _residuals(xc, x0[bad], Hb if Hb.shape[0] == 1 else Hb[bad], sub, muc, gc)
    xn, mun, In, ok, sqp = xn.clone(), mun.clone(), In.clone(), ok.clone(), sqp & done
    xn[bad], mun[bad], In[bad], ok[bad] = xc, muc, Ic, okc
    fields = ("a", "b", "c", "dist", "mask", "clear")
    gn = _Geometry(*(getattr(gn, f).index_put((bad,), getattr(gc, f)) for f in fields))
    r = tuple(v.index_put((bad,), w) for v, w in zip(r, rc, strict=True))
    return xn, gn, mun, In, ok, sqp, r


class _Live:
    """The live (unconverged) problems' data, selected again only when the live set shrinks."""

    def __init__(self, x0: Tensor, inv: Inverse, Hb: Tensor, rows: ClearanceRows) -> None:
        self.full = (x0, inv, Hb, rows)
        self.idx = torch.arange(x0.shape[0], device=x0.device)
        self.x0, self.inv, self.Hb, self.rows = x0, inv, Hb, rows

    def keep(self, keep: Tensor) -> None:
        """Keep the live problems where ``keep`` (over the live ones)."""
        self.idx = self.idx[keep]
        x0, inv, Hb, rows = self.full
        i = self.idx
        self.x0, self.inv, self.rows = x0[i], inv.select(i), rows.select(i)
        self.Hb = Hb if Hb.shape[0] == 1 else Hb[i]


def _solve_batch(x0: Tensor, inv: Inverse, Hb: Tensor, rows: ClearanceRows, x: Tensor, tol: float,
                 max_steps: int, near: float) -> ClearanceSolution:
    """:func:`solve_clearance_qp` on one chunk of problems; converged problems leave the batch."""
    R, T, n = x0.shape
    x = _push_out(x, rows)
    geo = _geometry(x, rows)
    Q = geo.c.shape[1]
    mu = x0.new_zeros(R, Q)
    I = geo.c <= 1e-9 * rows.length[:, None]  # the pushed-out rows: a warm start
    steps = torch.zeros(R, dtype=torch.long, device=x0.device)
    sqp_n = torch.zeros_like(steps)
    res = torch.full((4, R), math.inf, dtype=x0.dtype, device=x0.device)
    conv = torch.zeros(R, dtype=torch.bool, device=x0.device)
    moved = x0.new_full((R,), math.inf)
    lv = _Live(x0, inv, Hb, rows)
    xl, ml, Il, rl = x, mu, I, None
    for _ in range(max_steps):
        xn, geo, ml, Il, ok, sqp, r = _step(lv.x0, xl, geo, lv.inv, lv.Hb, lv.rows, ml, Il, moved,
                                            None if rl is None else _kkt(rl), near)
        rl = torch.stack(r)
        fin = torch.isfinite(rl).all(0)  # NaN or inf in x or mu shows in the stationarity
        if not bool(fin.all()):
            xn, ml = torch.where(fin[:, None, None], xn, xl), torch.where(fin[:, None], ml, 0.0)
        moved = (xn - xl).norm(dim=-1).amax(-1)
        xl, live = xn, lv.idx
        if live.numel() == R:  # nothing has left yet: no copies
            x, mu, I = xn, ml, Il
        else:
            x[live], mu[live], I[live] = xn, ml, Il
        steps[live] += 1
        sqp_n[live] += sqp.long()
        res[:, live] = rl
        c = ok & fin & (rl <= tol).all(0)
        conv[live] = c
        keep = ~c & fin
        if not bool(keep.any()):
            break
        if not bool(keep.all()):
            lv.keep(keep)
            xl, ml, Il, moved, rl, geo = xl[keep], ml[keep], Il[keep], moved[keep], rl[:, keep], _select_geo(geo, keep)
        rl = tuple(rl)
    active = I & (mu > 0)
    Qs = (R, -1, T)
    so = _second_order(x, inv, rows, mu, active)
    return ClearanceSolution(x, mu.reshape(Qs), active.reshape(Qs), steps, conv, *res, so, sqp_n)


def solve_clearance_qp(x0: Tensor, inverse: Inverse, Hb: Tensor, rows: ClearanceRows, *,
                       x_init: Tensor | None = None, tol: float = 1e-9, max_steps: int = 60,
                       near: float = 1e-3) -> ClearanceSolution:
    """Solve ``R`` clearance problems (module docstring), batched.

    Parameters
    ----------
    x0 : Tensor
        ``(R, T, n)`` the unconstrained minimiser (pinned values at pinned rows).
    inverse : DenseInverse or BandedInverse
        ``H^{-1}`` (batch 1, shared, or ``R``).
    Hb : Tensor
        ``(B, T, p+1, n, n)`` band of ``H`` (``B`` in ``{1, R}``), for the residuals and ``J``.
    rows : ClearanceRows
    x_init : Tensor, optional
        ``(R, T, n)`` start (default ``x0``), first pushed out of the balls.
    tol : float
        On the normalised residuals.
    max_steps : int
        Bound on the outer steps.
    near : float
        Rows within ``near * length`` of their bound start in the working set.

    Returns
    -------
    ClearanceSolution

    Raises
    ------
    InputError
        Shapes that do not fit, NaN or inf, non-positive lengths, negative radii.
    """
    _check(x0, inverse, Hb, rows, x_init)
    with torch.no_grad():
        R, T, n = x0.shape
        x0d = x0.detach().contiguous()  # a transposed layout slows every row-wise reduction tenfold
        rows = ClearanceRows(*(getattr(rows, f).detach() for f in ("m", "r", "mask", "fallback", "lin_a", "lin_b",
                                                                   "lin_mask", "length")))
        inv, Hb = inverse.detach(), Hb.detach()
        x = (x0d if x_init is None else x_init.detach()).clone(memory_format=torch.contiguous_format)
        Q = rows.m.shape[1] + rows.lin_a.shape[1]
        per = max(1, _CHUNK_ELEMENTS // max(1, (Q * T * n) ** 2 // 4))
        if R <= per:
            return _solve_batch(x0d, inv, Hb, rows, x, tol, max_steps, near)
        parts = []
        for s in range(0, R, per):
            idx = torch.arange(s, min(R, s + per), device=x0.device)
            parts.append(_solve_batch(x0d[idx], inv.select(idx), Hb if Hb.shape[0] == 1 else Hb[idx],
                                      rows.select(idx), x[idx], tol, max_steps, near))
        fields = ClearanceSolution.__dataclass_fields__
        return ClearanceSolution(*(torch.cat([getattr(p, f) for p in parts]) for f in fields))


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
    r = _residuals(x, x0, Hb, rows, mu)
    conv = (torch.stack(r) <= tol).all(0)  # False where not finite
    return conv, r, _second_order(x, inverse, rows, mu, active)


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
    geo = _geometry(xs, rows)  # carries the rows' graphs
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
