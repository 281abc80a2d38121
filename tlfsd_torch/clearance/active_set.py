"""A batched active-set SQP solver for the clearance problem, in data units.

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

The residuals that decide ``converged``, the ``second_order`` test, the certificate and the
implicit step that makes the solution differentiable live in :mod:`tlfsd_torch.clearance.kkt`;
the rows in :mod:`~tlfsd_torch.clearance.rows`, ``H^{-1}`` in :mod:`~tlfsd_torch.clearance.inverse`,
one QP step in :mod:`~tlfsd_torch.clearance.qp`. Their public names stay importable from here.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import InputError
from .inverse import BandedInverse, DenseInverse, Inverse
from .kkt import (
    certificate,
    cost,
    h_scale,
    implicit_step,
    kkt_matrix,
    residuals,
    second_order,
    second_order_test,
    stationarity,
)
from .qp import qp
from .rows import ClearanceRows, ClearanceSolution, Geometry, geometry, row_norm, select_geo, take, working_set

__all__ = ["ClearanceRows", "ClearanceSolution", "DenseInverse", "BandedInverse", "solve_clearance_qp",
           "implicit_step", "certificate", "kkt_matrix", "working_set", "take", "row_norm", "h_scale", "stationarity",
           "second_order_test"]

# memory bound of one batch chunk: problems * (working rows * n)^2 elements of the gathered blocks
_CHUNK_ELEMENTS = 2**24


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


def _kkt(r: tuple[Tensor, ...]) -> Tensor:
    """The KKT residual that rates a step: the largest of the four normalised residuals."""
    return torch.stack(r).amax(0)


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
    g = geometry(xp, rows)
    okt = (~g.mask | (g.c >= 0)).reshape(R, -1, T).all(1)
    return torch.where(okt[..., None], xp, x)


def _step(x0: Tensor, x: Tensor, geo: Geometry, inv: Inverse, Hb: Tensor, rows: ClearanceRows, mu: Tensor,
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
    xn, mun, In, ok, sqp = qp(x0, x, inv, rows, geo, mu, I, res is not None, near, max_lcp)
    gn = geometry(xn, rows)
    r = residuals(xn, x0, Hb, rows, mun, gn)
    if res is None:
        return xn, gn, mun, In, ok, sqp, r
    L = rows.length
    cap = torch.minimum(torch.maximum(2.0 * moved, 0.05 * L), 0.1 * L)
    good = sqp & ok & ((xn - x).norm(dim=-1).amax(-1) <= cap)  # False where not finite
    done = good & (_kkt(r) <= 0.5 * res)
    if bool((done | ~good).all()):
        lazy = ~done
    else:
        j0, act, d = cost(Hb, x - x0), In & (mun > 0), xn - x
        for s in (1.0, 0.5, 0.25, 0.125, 0.0625):
            xs = _project(x + s * d, rows, act)
            take = good & ~done & (cost(Hb, xs - x0) < j0)
            xn = torch.where(take[:, None, None], xs, xn)
            done = done | take
            if bool((done | ~good).all()):
                break
        gn = geometry(xn, rows)
        r = residuals(xn, x0, Hb, rows, mun, gn)
        lazy = ~done
    if not bool(lazy.any()):
        return xn, gn, mun, In, ok, sqp, r
    bad = torch.nonzero(lazy)[:, 0]
    xc, muc, Ic, okc, _ = qp(x0[bad], x[bad], inv.select(bad), rows.select(bad), select_geo(geo, bad), mu[bad],
                             I[bad], False, near, max_lcp)
    sub = rows.select(bad)
    gc = geometry(xc, sub)
    rc = residuals(xc, x0[bad], Hb if Hb.shape[0] == 1 else Hb[bad], sub, muc, gc)
    xn, mun, In, ok, sqp = xn.clone(), mun.clone(), In.clone(), ok.clone(), sqp & done
    xn[bad], mun[bad], In[bad], ok[bad] = xc, muc, Ic, okc
    fields = ("a", "b", "c", "dist", "mask", "clear")
    gn = Geometry(*(getattr(gn, f).index_put((bad,), getattr(gc, f)) for f in fields))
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
    geo = geometry(x, rows)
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
            xl, ml, Il, moved, rl, geo = xl[keep], ml[keep], Il[keep], moved[keep], rl[:, keep], select_geo(geo, keep)
        rl = tuple(rl)
    active = I & (mu > 0)
    Qs = (R, -1, T)
    so = second_order(x, inv, rows, mu, active)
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
