"""The failed set as a hazard: keep a clearance from the failed mean (``failure="clearance"``).

``failure="auto"`` (the default) uses it for Cartesian-only models; models with shape coordinates
keep the failed term's weight alone (:class:`~tlfsd_torch.config.TLFSDConfig`).

What is solved
--------------
The model's own reproduction ``x0`` (its mode, its budgeted failure weight; affine in the
constraint values, :mod:`~tlfsd_torch.tlfsd.solve`) minimises the TLFSD cost of that mode and
weight, ``J(x) = (x - x0)^T H (x - x0) + const`` with ``H`` the plan's *treated* Hessian (pinned
points eliminated in ``"exact"`` mode). Where ``x0`` comes closer to a repeller than its clearance,
the reproduction is instead

    ``min J(x)  s.t.  |x_t - m_k(t)| >= r_kt  (every free t, every repeller k),
    a_l^T x_t >= b_l  (the bound, failed-only models)``

Repeller 0 is the failed GMR mean ``m_f``, with the clearance

    ``r_t = max(rho |m_s(t) - m_f(t)| - s_t, floor L) * ramp_t``

at least as far from where the failed demos were as the successful demos are (``rho = 1``): the
successful mean ``m_s`` of the reproduction's mode, less a slack ``s_t`` = the successful tube's
half-width towards ``m_f`` (``sqrt(tube2) sigma_t``, ``sigma_t`` the successful GMR's standard
deviation along ``m_s - m_f``, ``tube2`` the largest squared Mahalanobis distance of a successful
demo point) plus how far the model's own reproduction pinned on ``m_s`` (same indices, values
``m_s(t_i)``) strays from ``m_s``, so that neither the successful demos nor the model's smoothing
of them violate it. ``ramp_t = u^2 (3 - 2 u)``, ``u = min_i(1, |t - t_i| / (ramp_i (T - 1)))``
grows from 0 at every constrained index ``t_i``: over ``clearance_ramp`` (3 %) of the motion after
the start and before the goal (a start among the failed demos must leave them at once) and over
:data:`VIA_RAMP` (10 %) around via points (which keep their demonstrated shape). ``L`` is the chord
``|c_last - c_first|`` (with fewer than two constraints, the successful mean's). With a positive
floor every failed demonstration is one more repeller at ``floor L`` (refinement adds its failed
reproductions to them and doubles the floor). Without successful demos ``m_s`` is the straight
line between the first and last constraint, the failed term's weight is 0 (the concave term is
what overshoots), the clearance is the floor alone (default 0.1 L), and the bound keeps every
point inside a prism inscribed in the capsule of radius ``0.5 L`` around the chord: bounded by
construction. Lengths are relative to the data: scale-free; phases relative to ``T``.

Where nothing is violated the reproduction is ``x0`` itself, bit for bit (the fast path costs one
distance test). The clearance problem is not convex; its solution is certified as a strict local
minimiser (KKT conditions and the second-order sufficient condition,
:class:`~tlfsd_torch.clearance.active_set.ClearanceSolution`) of the basin ``x0`` lies in, and it is
differentiable (one implicit Newton step, :func:`~tlfsd_torch.clearance.active_set.implicit_step`).
Problems with the failed mean as the only repeller and no bound (models with successful demos and
no floor: the default) are solved by contact Newton (:mod:`~tlfsd_torch.clearance.contact`, a few
contacts, each a small dense Newton solve); what it does not certify (a saddle, a Newton solve
that fails) and every other problem goes to the general solver
(:func:`~tlfsd_torch.clearance.active_set.solve_clearance_qp`). Both return the same certified point
where both certify (tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from ..quadratic.constraints import Constraints
from ..quadratic.objective import Stencil, quadratic_band
from ..quadratic.solver import banded_cholesky
from ..tlfsd.budget import affine
from ..tlfsd.plan import treatment_of
from ..tlfsd.problem import Problem
from ..tlfsd.solve import Solution, reference_line
from .active_set import solve_clearance_qp
from .contact import applies, solve_contacts
from .inverse import BandedInverse, DenseInverse
from .kkt import implicit_step
from .rows import ClearanceRows, ClearanceSolution, row_norm

__all__ = ["Cleared", "clearance_ramp", "bound_rows", "clearance_rows", "crossing_radii", "violation", "clear",
           "DENSE_MAX", "VIA_RAMP", "BENDING", "bending_band", "default_floor", "clearance_info"]

# the clearance ramp at interior (via) constraints, a fraction of the motion
VIA_RAMP = 0.1
# failed-only: the bending weight relative to the elastic one (the bends span ~sqrt of it of the motion)
BENDING = 0.01
# above this many unknowns (T n) the inverse is applied by banded solves instead of kept dense
DENSE_MAX = 2048


@dataclass(frozen=True)
class Cleared:
    """What the clearance did to ``R`` problems.

    Attributes
    ----------
    rows : ClearanceRows
        The clearances and the bound (data units).
    solved : Tensor
        ``(R,)`` bool: problems whose model reproduction violated a clearance (solved again).
    parts : list of (Tensor, ClearanceSolution)
        The solved problems' indices ``(k,)`` and their clearance solutions, one entry per group of
        problems sharing a factorisation.
    """

    rows: ClearanceRows
    solved: Tensor
    parts: list[tuple[Tensor, ClearanceSolution]]


def clearance_ramp(index: Tensor, T: int, ramp: float, like: Tensor, via_ramp: float | None = None) -> Tensor:
    """``u^2 (3 - 2 u)``, ``u = min_i(1, steps to constrained index i / (ramp_i (T - 1)))``, ``(T,)``.

    ``ramp_i`` is ``ramp`` at the first and last constraint (the robot is there: its first move
    must leave the failed side) and ``max(ramp, via_ramp)`` (default :data:`VIA_RAMP`) at interior
    ones (the user wants the path to pass there: it keeps its demonstrated shape through them).
    Smooth and flat at a constraint: a path that leaves a pinned point along a straight line does
    not touch the first clearances, so they are not all active together. Ones without constraints.
    """
    if index.numel() == 0 or ramp <= 0:
        return like.new_ones(T)
    via = VIA_RAMP if via_ramp is None else via_ramp
    idx = index.to(like.device)
    widths = torch.full((idx.numel(),), max(ramp, via), dtype=like.dtype, device=like.device)
    widths[idx == idx.min()] = ramp
    widths[idx == idx.max()] = ramp
    t = torch.arange(T, device=like.device)
    steps = (t[:, None] - idx[None, :]).abs().to(like.dtype)
    u = (steps / (widths * (T - 1)).clamp_min(1e-12)).amin(-1).clamp(max=1.0)
    return u * u * (3.0 - 2.0 * u)


def _frame(e1: Tensor, away: Tensor) -> list[Tensor]:
    """Orthonormal frames ``(R, n)`` x n: ``e1``, then ``away``'s part across it, then whatever completes them."""
    R, n = e1.shape
    eye = torch.eye(n, dtype=e1.dtype, device=e1.device)
    basis: list[Tensor] = []
    for v in [e1, away] + [e.expand(R, n) for e in eye]:
        for u in basis:
            v = v - (v * u).sum(-1, keepdim=True) * u
        if len(basis) < n and bool((v.norm(dim=-1) > 1e-8).all()):
            basis.append(v / v.norm(dim=-1, keepdim=True))
    return basis


def bound_rows(first: Tensor, last: Tensor, away: Tensor, bound: float, T: int, faces: int = 8
               ) -> tuple[Tensor, Tensor]:
    """Rows ``a^T x >= b`` of a prism inside the capsule ``{dist(x, [first, last]) <= bound |last - first|}``.

    Along the chord ``e1``: ``-h <= e1^T (x - first) <= L + h``; across it (the first axis along
    ``away``, e.g. the failed mean's largest excursion) a slab (2-D) or a regular polygon with
    ``faces`` sides (3-D) of half-width ``w = 0.97 b``, ``h = b sqrt(1 - 0.97^2)``,
    ``b = 0.999 bound L``: its corners lie just inside ``bound L`` from the segment.
    ``first, last, away (R, n)``, data units. Returns
    ``a (R, P, T, n)`` unit normals and ``b (R, P, T)`` (``P = 0`` for an infinite bound).
    """
    R, n = first.shape
    if not math.isfinite(bound):
        return first.new_zeros(R, 0, T, n), first.new_zeros(R, 0, T)
    chord = last - first
    L = chord.norm(dim=-1)
    basis = _frame(chord / L[:, None], away)
    inner = 0.999 * bound * L  # corners just inside the capsule, so that solver tolerances keep points in it
    w, h = 0.97 * inner, inner * math.sqrt(1.0 - 0.97**2)
    o1 = (basis[0] * first).sum(-1)
    rows = [(basis[0], o1 - h), (-basis[0], -(o1 + L + h))]
    across = [basis[1], -basis[1]] if n == 2 else [
        math.cos(2 * math.pi * j / faces) * basis[1] + math.sin(2 * math.pi * j / faces) * basis[2]
        for j in range(faces)]
    half = w if n == 2 else w * math.cos(math.pi / faces)
    rows += [(u, (u * first).sum(-1) - half) for u in across]
    a = torch.stack([u for u, _ in rows], 1)  # (R, P, n)
    b = torch.stack([c for _, c in rows], 1)  # (R, P)
    P = a.shape[1]
    return a[:, :, None].expand(R, P, T, n), b[..., None].expand(R, P, T)


def _reference(problem: Problem, sol: Solution) -> Tensor:
    """``(R, T, n)`` the successful mean of every problem's mode (failed-only: the straight line)."""
    if not problem.modes:
        return reference_line(sol.cons, problem.state.t)
    means = torch.stack([e.mean for e in problem.modes])  # (C, T, n)
    return means[sol.mode]


def _slack(problem: Problem, sol: Solution, ref: Tensor, mf: Tensor) -> Tensor:
    """``(R, T)`` how much closer to the failed mean than the successful mean a reproduction may come.

    What the successful set itself does: its tube's half-width towards the failed mean,
    ``sqrt(tube2) sigma_t`` (``sigma_t`` the successful GMR's standard deviation along
    ``m_s - m_f``; ``tube2`` the largest squared Mahalanobis distance of a successful demo
    point), plus how far the model's own reproduction pinned on the successful mean (the same
    constraint indices, the values ``m_s(t_i)``) strays from it (the elastic term rounds corners).
    It depends on the problem's mode and failure weight only (:func:`_mode_rows` calls it once per
    distinct pair).
    """
    t2 = float(problem.state.tube2)
    k = math.sqrt(t2 if math.isfinite(t2) and t2 > 0 else 1.0)
    cov = torch.stack([e.cov for e in problem.modes])[sol.mode].detach()  # (R, T, n, n)
    u = ref - mf
    u = u / row_norm(u)[..., None].clamp_min(1e-300)
    slack = k * torch.einsum("uti,utij,utj->ut", u, cov, u).clamp_min(0).sqrt()
    plan = sol.plan
    if plan.basis0 is not None and sol.cons.index.numel():
        cv = ref[:, sol.cons.index].reshape(ref.shape[0], -1)
        own = affine(plan.basis0.detach(), plan.basisK.detach(), sol.candidate, sol.grid, cv)
        slack = slack + row_norm(own - ref)
    return slack


def _length(cons: Constraints, ref: Tensor, extent: Tensor | None = None) -> Tensor:
    """``(R,)`` the chord of the first and last constraint (else of the reference), never 0.

    ``extent (R,)``: the diagonal of each reference's bounding box, if at hand (else computed)."""
    if cons.index.numel() >= 2:
        L = (cons.value[:, -1] - cons.value[:, 0]).norm(dim=-1)
    else:
        L = (ref[:, -1] - ref[:, 0]).norm(dim=-1)
    if extent is None:
        extent = (ref.amax(1) - ref.amin(1)).norm(dim=-1)
    L = torch.where(L > 1e-9 * extent, L, extent)
    return torch.where(L > 0, L, torch.ones_like(L))


def clearance_rows(problem: Problem, sol: Solution) -> ClearanceRows:
    """The clearances and the bound of ``sol``'s problems (module docstring), data units, detached.

    Repeller 0 is the failed mean; with a positive floor every failed demonstration (refinement
    adds its failed reproductions to them) is one more, at the floor. What depends on a problem's
    mode and failure weight only (the radii before the floor, the push directions) is computed once
    per distinct pair and, for plan-based solutions of models with successful demos, cached with the
    plan (it does not depend on the constraint values).
    """
    cfg, cons = problem.config, sol.cons
    R, T, n = sol.X.shape
    fl = default_floor(problem.config, bool(problem.modes))
    base, fb, ref = _mode_rows(problem, sol, fl > 0)
    mf = problem.failed.mean.detach()
    if problem.modes:  # the references are the modes' means: their extents once per mode
        ext = problem.cached(("mode_extents",), lambda: torch.stack(
            [(e.mean.amax(0) - e.mean.amin(0)).norm() for e in problem.modes]), per_config=False)
        L = _length(cons, ref, ext[sol.mode]).detach()
    else:
        L = _length(cons, ref).detach()
    ramp = problem.cached((cons.key, "ramp"), lambda: clearance_ramp(cons.index, T, cfg.clearance_ramp, sol.X.detach()))
    r0 = torch.maximum(base, fl * L[:, None]) if fl > 0 else base.clamp_min(0.0)
    m = _repellers(problem, R, fl > 0)
    K = m.shape[1]
    r = r0[:, None] if K == 1 else torch.cat([r0[:, None], (fl * L)[:, None, None].expand(R, K - 1, T)], 1)
    r = r * ramp
    free = torch.ones(T, dtype=torch.bool, device=sol.X.device)
    free[cons.index] = False
    mask = (r > 0) & free
    if problem.state.crossings is not None:
        m, r, mask, fb = _with_crossings(problem.state.crossings, cons, ref, fl, L, ramp, free,
                                         (m, r, mask, fb))
    bound = cfg.bound if cfg.bound is not None else (math.inf if problem.modes else 0.5)
    if cons.index.numel() < 2:
        bound = math.inf
    la, lb = _bound(cons, ref, mf.expand(R, T, n), L, bound)
    lmask = free.expand(R, la.shape[1], T).clone()
    return ClearanceRows(m=m, r=r, mask=mask, fallback=fb, lin_a=la, lin_b=lb, lin_mask=lmask, length=L)


def _with_crossings(crossings: Tensor, cons: Constraints, X: Tensor, fl: float, L: Tensor, ramp: Tensor,
                    free: Tensor, rows: tuple[Tensor, Tensor, Tensor, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The rows ``(m, r, mask, fallback)`` with the crossing balls ``(P, n + 1)`` appended as repellers at every
    time: radius ``extra + floor L`` (times the ramp), left out where a ball holds the first or last constraint
    (within 1.2 radii: a path pinned there could not leave it in time)."""
    m, r, mask, fb = rows
    R, _, T, n = m.shape
    ends = (cons.value[:, 0].detach().expand(R, n), cons.value[:, -1].detach().expand(R, n)) if cons.index.numel() \
        else ()
    rad, keep = crossing_radii(crossings.to(m), fl * L, ends)
    mc = crossings[:, :n].to(m)[None, :, None].expand(R, crossings.shape[0], T, n)
    rc = rad[..., None] * ramp
    fc = _unit_away(X, mc, L)
    return (torch.cat([m, mc], 1), torch.cat([r, rc], 1), torch.cat([mask, keep[..., None] & (rc > 0) & free], 1),
            torch.cat([fb, fc], 1))


def crossing_radii(crossings: Tensor, floor_length: Tensor, ends: tuple[Tensor, ...] = ()) -> tuple[Tensor, Tensor]:
    """The radius each crossing ball is kept at, and whether it is kept, for ``R`` problems.

    Parameters
    ----------
    crossings : Tensor
        ``(P, n + 1)``: centres, then the radius beyond the floor (data units).
    floor_length : Tensor
        ``(R,)`` the clearance floor times the chord (data units).
    ends : tuple of Tensor
        ``(R, n)`` each: the first and last constraint values. A ball that holds one within 1.2 of
        its radius is left out (a path pinned there could not leave it in time).

    Returns
    -------
    radius, kept : Tensor
        ``(R, P)``: the ball's radius plus the floor; bool.
    """
    n = crossings.shape[1] - 1
    rad = crossings[:, n][None] + floor_length[:, None]
    keep = rad > 0
    for v in ends:
        keep = keep & ((v[:, None] - crossings[:, :n]).norm(dim=-1) > 1.2 * rad)
    return rad, keep


def _unit_away(ref: Tensor, m: Tensor, scale: Tensor) -> Tensor:
    """``(R, K, T, n)`` unit directions from the repellers ``m`` to the reference ``ref (R, T, n)`` (to push a
    point that sits exactly on a repeller), ``e_0`` where the two coincide (within ``1e-12 scale (R,)``)."""
    d = ref[:, None] - m
    dn = row_norm(d)[..., None]
    e0 = torch.zeros_like(d)
    e0[..., 0] = 1.0
    return torch.where(dn > 1e-12 * scale[:, None, None, None], d / dn.clamp_min(1e-300), e0)


def _mode_rows(problem: Problem, sol: Solution, demos: bool) -> tuple[Tensor, Tensor, Tensor]:
    """``base (R, T)`` (failed mean's radius before the floor and the ramp: ``rho |m_s - m_f| - s_t``, or 0
    without successful demos), ``fallback (R, K, T, n)`` (unit push directions, ``K = 1 + N`` with
    ``demos``) and the reference ``(R, T, n)``; per distinct (mode, grid), cached where it can be."""
    ref = _reference(problem, sol).detach()
    R, T, n = ref.shape
    if not problem.modes:  # the straight line depends on the constraint values: nothing to share
        return ref.new_zeros(R, T), _push_directions(problem, ref, demos), ref
    key = sol.mode * sol.plan.etas.shape[1] + sol.grid
    uniq, inverse = torch.unique(key, return_inverse=True)
    ar = torch.arange(R, device=key.device)
    first = ar.new_full((uniq.numel(),), R).scatter_reduce(0, inverse, ar, reduce="amin")  # one problem each

    def compute(j: Tensor) -> tuple[Tensor, Tensor]:
        one = replace(sol, X=sol.X[j], mode=sol.mode[j], grid=sol.grid[j], candidate=sol.candidate[j],
                      eta=sol.eta[j], eta_critical=sol.eta_critical[j])
        r1 = ref[j]
        mf = problem.failed.mean.detach().expand_as(r1)
        base = problem.config.clearance * row_norm(r1 - mf) - _slack(problem, one, r1, mf)
        return base, _push_directions(problem, r1, demos)

    if sol.band is None:
        parts = [problem.cached((sol.cons.key, "clearance", int(k), demos), lambda j=j: compute(j[None]))
                 for k, j in zip(uniq.tolist(), first, strict=True)]
        base, fb = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
    else:
        base, fb = compute(first)
    return base[inverse], fb[inverse], ref


def _repellers(problem: Problem, R: int, demos: bool) -> Tensor:
    """``(R, K, T, n)``: the failed mean, then (``demos``) every failed demonstration; expanded views."""
    mf = problem.failed.mean.detach()
    T, n = mf.shape[-2:]
    m = mf.expand(R, 1, T, n)
    if demos:
        m = torch.cat([m, problem.state.failed.detach()[None].expand(R, -1, T, n)], 1)
    return m


def _push_directions(problem: Problem, ref: Tensor, demos: bool) -> Tensor:
    """``(R, K, T, n)`` unit directions from each repeller to the reference (to push a point that sits
    exactly on a repeller), ``e_0`` where the two coincide."""
    extent = (ref.amax(1) - ref.amin(1)).norm(dim=-1).clamp_min(1e-300)
    return _unit_away(ref, _repellers(problem, ref.shape[0], demos), extent)


def _bound(cons: Constraints, ref: Tensor, mf: Tensor, L: Tensor, bound: float) -> tuple[Tensor, Tensor]:
    """:func:`bound_rows` around the chord of every problem, the first axis across it towards the failed
    mean's largest excursion (nothing computed for an infinite bound)."""
    R, T, n = ref.shape
    if not math.isfinite(bound):
        return bound_rows(ref[:, 0], ref[:, -1], ref[:, 0], bound, T)
    first, last = (cons.value[:, 0], cons.value[:, -1]) if cons.index.numel() >= 2 else (ref[:, 0], ref[:, -1])
    first, last = first.detach().expand(R, n), last.detach().expand(R, n)
    dev = mf - first[:, None]
    e1 = (last - first) / L[:, None]
    perp = dev - (dev * e1[:, None]).sum(-1, keepdim=True) * e1[:, None]
    away = perp[torch.arange(R), perp.norm(dim=-1).argmax(-1)]
    return bound_rows(first, last, away, bound, T)


def _bound_violation(rows: ClearanceRows, X: Tensor) -> Tensor:
    """``(R,)`` the largest violation of a bound row at ``X``, relative to the chord (``-inf`` without one)."""
    if rows.lin_b.shape[1] == 0:
        return X.new_full((X.shape[0],), -math.inf)
    lin = rows.lin_b - torch.einsum("rltn,rtn->rlt", rows.lin_a, X.detach())
    return torch.where(rows.lin_mask, lin, torch.full_like(lin, -math.inf)).flatten(1).amax(-1) / rows.length


def default_floor(config: Any, has_successful: bool) -> float:
    """The clearance floor in force (a fraction of the chord): the config's, else 0 with successful
    demos, 0.1 without."""
    if config.clearance_floor is not None:
        return float(config.clearance_floor)
    return 0.0 if has_successful else 0.1


def violation(rows: ClearanceRows, X: Tensor) -> Tensor:
    """``(R,)`` the largest violation of a clearance or bound row at ``X (R, T, n)``, relative to the chord."""
    d = row_norm(X.detach().contiguous()[:, None] - rows.m)
    v = torch.where(rows.mask, rows.r - d, torch.full_like(d, -math.inf)).flatten(1).amax(-1)
    return torch.maximum(v / rows.length, _bound_violation(rows, X))


def _band(problem: Problem, sol: Solution, idx: Tensor) -> Tensor:
    """``(len(idx), T, p+1, n, n)`` the treated Hessian band of each selected problem (with its graph when
    ``sol`` carries one, e.g. a reproduction with differentiable overrides)."""
    if sol.band is not None:
        return sol.band[idx]
    plan = sol.plan
    H = plan.H[sol.candidate[idx], sol.grid[idx]]
    return treatment_of(problem).matrix(H, sol.cons)


def _inverse(problem: Problem, sol: Solution, idx: Tensor) -> tuple[Any, Tensor]:
    """The inverse operator and band of problems ``idx``, which share one factor (or carry their own bands)."""
    own = sol.band is not None
    T, n = sol.X.shape[-2:]
    if T * n <= DENSE_MAX and not own and problem.modes and not sol.plan.H.requires_grad:
        # by mode and weight, not by the plan's candidate: plans of other mode sets share it
        key = (sol.cons.key, "inverse", int(sol.mode[idx[0]]), int(sol.grid[idx[0]]))

        def build() -> tuple[Any, Tensor]:
            Hb = _band(problem, sol, idx[:1])
            return _operator(Hb), Hb

        return problem.cached(key, build)
    Hb = _band(problem, sol, idx if own else idx[:1])
    return _operator(Hb), Hb


def _operator(Hb: Tensor) -> DenseInverse | BandedInverse:
    """``H^{-1}`` of a band: dense up to :data:`DENSE_MAX` unknowns, else by banded solves."""
    if Hb.shape[-4] * Hb.shape[-1] <= DENSE_MAX:
        return DenseInverse.from_band(Hb)
    return BandedInverse(banded_cholesky(Hb))


def bending_band(T: int, n: int, weight: float, like: Tensor) -> Tensor:
    """``(T, 3, n, n)`` band of ``weight sum_t |x_{t-1} - 2 x_t + x_{t+1}|^2`` (interior rows only: zero on
    any straight line traversed at a constant speed)."""
    c = like.new_zeros(T, 3)
    c[1:-1] = torch.tensor([1.0, -2.0, 1.0], dtype=like.dtype, device=like.device)
    eye = torch.eye(n, dtype=like.dtype, device=like.device).expand(T, n, n)
    B, _ = quadratic_band(Stencil((-1, 0, 1), c), eye, like.new_zeros(T, n), p=2)
    return weight * B


def _failed_only_base(problem: Problem, sol: Solution, idx: Tensor) -> tuple[Tensor, Tensor] | None:
    """Failed-only problems without a failed term: the elastic band plus a bending term
    (:data:`BENDING`) and its minimiser, ``(band (1, T, 3, n, n), x0 (k, T, n))``; ``None`` otherwise.

    The elastic term alone is a taut string: pulled round the clearances it has a corner at every
    contact. The bending term (``BENDING (lambda / 2) (T - 1)^2 sum |second differences|^2``, so the
    bends span about ``sqrt(BENDING)`` of the motion whatever ``T``) rounds them; it vanishes on the
    straight line, which therefore stays the reproduction wherever it is clear.
    """
    if problem.modes or sol.band is not None or not bool((sol.eta[idx] == 0).all()):
        return None
    plan, cons = sol.plan, sol.cons
    c = int(sol.candidate[idx[0]])
    H = plan.H[c, int(sol.grid[idx[0]])]  # (T, 2, n, n), untreated
    T, n = H.shape[0], H.shape[-1]
    lam = float(plan.terms.lams[c])
    H2 = torch.cat([H, H.new_zeros(T, 1, n, n)], 1) + bending_band(T, n, BENDING * 0.5 * lam * (T - 1) ** 2, H)
    treatment = treatment_of(problem)
    sub = Constraints(cons.index, cons.value[idx], True)
    rhs = treatment.rhs(H2[None], plan.terms.a[c][None], sub)[0]  # (T, n, k)
    band = treatment.matrix(H2[None], sub)
    x0 = banded_cholesky(band).solve(rhs, columns=True)[0].permute(2, 0, 1)
    return band, x0


def _groups(problem: Problem, sol: Solution, idx: Tensor) -> list[Tensor]:
    """Problems ``idx`` grouped by the factor they share (one group when every problem carries its own band,
    or for failed-only plans without a failed term, whose bands are all the same elastic band)."""
    if sol.band is not None or (not problem.modes and bool((sol.eta[idx] == 0).all())):
        return [idx]
    flat = sol.flat[idx]
    return [idx[flat == f] for f in torch.unique(flat)]


def _solve(x0: Tensor, inv: Any, Hb: Tensor, rows: ClearanceRows, x_init: Tensor) -> ClearanceSolution:
    """The clearance solution of problems sharing one factor: contact Newton where it applies and certifies
    (:mod:`~tlfsd_torch.clearance.contact`), the general solver for the rest."""
    if not applies(rows):
        return solve_clearance_qp(x0, inv, Hb, rows, x_init=x_init)
    res = solve_contacts(x0, inv, Hb, rows)
    bad = ~(res.converged & res.second_order)
    if not bool(bad.any()):
        return res
    k = bad.nonzero()[:, 0]
    slow = solve_clearance_qp(x0[k], inv.select(k), Hb if Hb.shape[0] == 1 else Hb[k], rows.select(k),
                              x_init=x_init[k])
    fields = ClearanceSolution.__dataclass_fields__
    return ClearanceSolution(*(getattr(res, f).index_put((k,), getattr(slow, f)) for f in fields))


def clear(problem: Problem, sol: Solution) -> tuple[Solution, Cleared | None]:
    """Apply the clearance to ``sol`` (module docstring): the new solution and what was done.

    Returns ``(sol, None)`` unchanged where the config does not clear (``failure="weight"``, strict
    mode, no failed demos).
    """
    if not problem.config.clearing or problem.failed is None:
        return sol, None
    rows = clearance_rows(problem, sol)
    solved = violation(rows, sol.X) > 1e-12
    if not bool(solved.any()):
        return sol, Cleared(rows, solved, [])
    X = sol.X.clone()
    parts = []
    R = sol.X.shape[0]
    for idx in _groups(problem, sol, solved.nonzero()[:, 0]):
        every = idx.numel() == R  # (all problems: no copies)
        sub = rows if every else rows.select(idx)
        xi = sol.X if every else sol.X[idx]
        bent = _failed_only_base(problem, sol, idx)
        if bent is None:
            inv, Hb = _inverse(problem, sol, idx)
            x0 = xi
        else:
            Hb, x0 = bent
            inv = _operator(Hb)
        with torch.no_grad():
            res = _solve(x0.detach(), inv, Hb.detach(), sub, xi.detach())
        graph = torch.is_grad_enabled() and (x0.requires_grad or Hb.requires_grad)
        new = implicit_step(res, x0, inv, sub) if graph else res.x
        if every:
            X = new.clone() if new is res.x else new
        else:
            X[idx] = new
        out_of_bound = _bound_violation(sub, res.x) > 1e-9
        if bool(out_of_bound.any()):  # an unconverged solve never leaves the bound: keep x0, flagged uncertified
            keep = idx[out_of_bound]
            X[keep] = sol.X[keep]
            res = replace(res, converged=res.converged & ~out_of_bound)
        parts.append((idx, res))
    return replace(sol, X=X), Cleared(rows, solved, parts)


def clearance_info(cleared: Cleared | None, X: Tensor, batched: bool) -> dict[str, Any] | None:
    """The ``info["clearance"]`` of a reproduction (``None`` where the model does not clear).

    Keys (per problem; leading ``(B,)`` when batched): ``solved`` (bool: the model's own
    reproduction violated a clearance and was solved again), ``radius`` ``(K, T)`` and
    ``distance`` ``(K, T)`` (data units; repeller 0 is the failed mean), ``min_margin`` (smallest
    ``distance - radius`` over the clearance rows, relative to the chord; ``>= 0``: clear),
    ``multipliers`` ``(K + P, T)`` (the clearances', then the bound's rows; 0 where not solved),
    ``certified`` (bool: solved problems satisfy the KKT conditions and the second-order
    sufficient condition, unsolved ones are feasible), ``stationarity`` (normalised KKT residual,
    0 where not solved) and ``steps``.
    """
    if cleared is None:
        return None
    rows = cleared.rows
    R = X.shape[0]
    d = row_norm(X.detach().contiguous()[:, None] - rows.m)
    margin = torch.where(rows.mask, d - rows.r, torch.full_like(d, math.inf)).flatten(1).amin(-1) / rows.length
    mu = X.new_zeros(R, rows.m.shape[1] + rows.lin_a.shape[1], X.shape[1])
    cert = ~cleared.solved  # unsolved problems met every row (that is why they were not solved)
    stat = X.new_zeros(R)
    steps = torch.zeros(R, dtype=torch.long, device=X.device)
    for idx, res in cleared.parts:
        mu[idx] = res.mu.to(mu)
        cert[idx] = res.converged & res.second_order
        stat[idx] = res.stationarity.to(stat)
        steps[idx] = res.steps
    out = {"solved": cleared.solved, "radius": rows.r, "distance": d, "min_margin": margin, "multipliers": mu,
           "certified": cert, "stationarity": stat, "steps": steps}
    return out if batched else {k: v[0] for k, v in out.items()}
