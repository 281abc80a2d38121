"""Reference: the clearance reproduction by sequential interior-point QPs.

What is solved
--------------
With the fitted model's own terms at the reproduction's mode (``info`` of
``TLFSD.reproduce(..., return_info=True)``: GMR means ``m_s, m_f``, covariances, elastic weight
``lambda``, failed weights ``w_t``, ``eta``), the base cost is the TLFSD quadratic

    ``J(X) = sum_t (x_t - m_s)^T P_s (x_t - m_s) - eta_b sum_t w_t (x_t - m_f)^T P_f (x_t - m_f)
    + (lambda / 2) sum_t |x_t - x_{t-1}|^2``

(``J = X^T Q X - 2 q^T X + const``, :mod:`tlfsd_torch.quadratic.objective`), with ``eta_b = 0`` by default
(``base="successful"``: the successful + elastic cost, strictly convex; ``base="model"`` keeps
the model's own ``eta < eta*``). Without successful demos the successful term is absent (the
elastic term alone: the straight line). The reproduction is

    ``min J(X)  s.t.  x_{t_i} = c_i (the point constraints, exact),
    |x_t - m_k(t)| >= r_kt  at every free t (the clearances),
    A_b x_t >= b_b  at every free t (the bound, failed-only models)``

with the repellers ``m_k``: the failed mean ``m_f`` (and, in :func:`clearance_refine`, every
earlier failed reproduction). The clearance from the failed mean at the same phase, in data units:

    ``r_t = max(rho |m_s(t) - m_f(t)|, floor |c_last - c_first|) * ramp_t``,  ``ramp_t = u^2 (3 - 2 u)``,
    ``u = min(1, d_t / (ramp (T - 1)))``

``rho = 1``: at least as far from where the failed demos were as the successful mean is (which
the successful mean itself satisfies); ``d_t`` the number of steps to the nearest constrained
index, so the clearance grows from 0 over ``ramp`` of the motion next to a pinned point that
lies among the failed demos (the rescue tasks' start; default 3 % of the motion). Without
successful demos the clearance is the floor alone (default 0.1 of the chord; the straight line
between the first and last constraint, the failed-only reference, is no demonstration), and the
*bound* keeps every point inside a prism inscribed in the capsule of radius ``0.5 |c_last -
c_first|`` around the chord segment (:func:`_bound_rows`): bounded by construction.
:func:`clearance_refine` doubles the floor after each failed label (a failed reproduction
proves its deviation was too small). Scale-free (lengths relative to the data) and ``T``-free.

How it is solved (sequential convex steps, each a banded solve)
---------------------------------------------------------------
The clearance ``|x - m| >= r`` is a reverse-convex constraint; at the iterate ``X_k`` it is
replaced by its linearisation ``n_t^T (x_t - m_t) >= r_t`` (``n_t`` the unit vector from ``m_t``
to ``x_t^k``), a half-space *inside* the ball's complement (convex-concave procedure), so every
step's point is feasible. Each step is a convex QP with ``K + L`` linear inequalities per time
point, solved by a primal-dual interior point method (Mehrotra predictor-corrector) whose Newton
systems are ``(Q + sum_k D_kt n_kt n_kt^T) dX = ...``: the model's band plus ``n x n`` diagonal
blocks, one banded Cholesky (:func:`tlfsd_torch.quadratic.solver.banded_cholesky`) per iteration, then an
exact active-set polish (one factorisation of ``Q`` and a dense solve in the active multipliers).
Near the solution the step uses the Lagrangian's Hessian ``Q - sum nu (I - n n^T) / |x - m|``
(an SQP step, still banded, accepted while it keeps ``J`` and the move in check), which
converges quadratically where the convex-concave step creeps linearly. The start is the model's
own reproduction with every point pushed out of the balls it is in. Batched over problems.

What is certified
-----------------
At the returned ``X*`` (:func:`certificate`), with the solver's multipliers as a candidate
certificate (or, without them, multipliers recovered from ``X*`` alone): the KKT conditions in
normalised units (stationarity over the free points, primal feasibility, ``mu >= 0``,
complementarity), and the second-order sufficient condition: the Lagrangian's Hessian
``2 Q - sum mu (I - n n^T) / |x - m|`` positive definite on the directions that keep the active
rows (banded Cholesky of ``lag + sigma N^T N``, Debreu's lemma), which makes ``X*`` a strict local
minimiser. The problem is not convex (each clearance excludes a ball), so the certificate is
local: the minimiser of the basin the start lies in. Cross-checked against scipy's SLSQP (tests).

Limits of the prototype: Cartesian coordinate only and ``constraint_mode="exact"``; not
differentiable (it runs under ``no_grad``); 0.1-1 s per reproduction. The library's clearance
(``failure="clearance"``) is :mod:`tlfsd_torch.clearance.hazard` with the active-set solver of
:mod:`tlfsd_torch.clearance.active_set`; this module stays as the independent interior-point reference
it is tested against (:func:`reference_solve`), and its functions start from the model's quadratic
reproduction (``failure="weight"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from tlfsd_torch.errors import InputError
from tlfsd_torch.quadratic.constraints import apply_exact, eliminate_matrix, parse_constraints
from tlfsd_torch.quadratic.objective import elastic_band, identity_stencil, quadratic_band
from tlfsd_torch.quadratic.solver import band_matvec, banded_cholesky

if TYPE_CHECKING:
    from tlfsd_torch.model import TLFSD

__all__ = ["ClearanceConfig", "ClearanceProblem", "ClearanceResult", "build_problem", "solve_clearance",
           "certificate", "clearance_reproduce", "clearance_refine", "interior_point_qp", "reference_solve"]


@dataclass(frozen=True)
class ClearanceConfig:
    """Settings of the clearance reproduction (module docstring).

    Attributes
    ----------
    rho : float
        Clearance as a fraction of the successful-failed mean distance ``|m_s(t) - m_f(t)|``.
    floor : float, optional
        Clearance floor as a fraction of the chord ``|c_last - c_first|``; ``None``: 0 with
        successful demos, 0.1 without.
    ramp : float
        Phase fraction over which the clearance grows from 0 next to a constrained index.
    base : {"successful", "model"}
        The base cost: successful + elastic (``eta = 0``), or the model's own weight ``eta``.
    max_steps : int
        Bound on the sequential convex steps.
    step_tol : float
        Stop when no point moves more than this (relative to the chord) in a step.
    newton : bool
        Use the Lagrangian's Hessian in a step (an SQP step, quadratic convergence near the
        solution) where it is positive definite and the step lowers ``J``; else the
        convex-concave step.
    ip_tol : float
        Interior-point tolerance on the normalised KKT residuals.
    ip_max_iter : int
        Bound on interior-point iterations per step.
    bound : float, optional
        Keep every point within ``bound`` times the chord of the chord segment, by construction:
        linear constraints of a box inside that capsule (:func:`_bound_rows`). ``None``: 0.5
        for failed-only models, no bound with successful demos (their term bounds the problem);
        ``inf``: none.
    """

    rho: float = 1.0
    floor: float | None = None
    ramp: float = 0.03
    base: str = "successful"
    max_steps: int = 100
    step_tol: float = 1e-10
    newton: bool = True
    ip_tol: float = 1e-10
    ip_max_iter: int = 80
    bound: float | None = None

    def __post_init__(self) -> None:
        if not self.rho >= 0 or (self.floor is not None and not self.floor >= 0) or not self.ramp >= 0:
            raise InputError(f"rho, floor and ramp must be >= 0, got {self.rho}, {self.floor}, {self.ramp}")
        if self.base not in ("successful", "model"):
            raise InputError(f"base must be 'successful' or 'model', got {self.base!r}")


@dataclass(frozen=True)
class ClearanceProblem:
    """``R`` clearance problems with ``K`` repellers each, in normalised units ``y = (x - origin) / length``.

    Repeller 0 is the failed mean; the others are extra trajectories (failed reproductions in
    :func:`clearance_refine`).

    Attributes
    ----------
    Qb : Tensor
        ``(R, T, 2, n, n)`` base band ``Q`` (not eliminated), scaled: ``J(x) = kappa (y^T Qn y - 2 qn^T y) + const``.
    q : Tensor
        ``(R, T, n)`` its right-hand side ``qn``.
    Hb : Tensor
        ``(R, T, 2, n, n)`` the band with the pinned points eliminated (identity blocks).
    rhs : Tensor
        ``(R, T, n)`` the eliminated right-hand side (pinned values at pinned rows).
    m : Tensor
        ``(R, K, T, n)`` the repellers (normalised).
    r : Tensor
        ``(R, K, T)`` clearance radii (normalised); 0 where there is no constraint.
    fallback : Tensor
        ``(R, K, T, n)`` unit directions to move a point that sits on a repeller (towards ``m_s``).
    mask : Tensor
        ``(R, K, T)`` bool: free points with a positive radius (the clearance rows).
    origin, length, kappa : Tensor
        ``(R, n)``, ``(R,)``, ``(R,)``: the normalisation (data units; cost units).
    index : Tensor
        ``(k,)`` pinned indices.
    lin_a, lin_b, lin_mask : Tensor
        ``(R, L, T, n)``, ``(R, L, T)``, ``(R, L, T)``: fixed linear rows ``lin_a^T y_t >= lin_b``
        (the bound; ``L = 0`` without one).
    """

    Qb: Tensor
    q: Tensor
    Hb: Tensor
    rhs: Tensor
    m: Tensor
    r: Tensor
    fallback: Tensor
    mask: Tensor
    origin: Tensor
    length: Tensor
    kappa: Tensor
    index: Tensor
    lin_a: Tensor
    lin_b: Tensor
    lin_mask: Tensor

    def to_data(self, y: Tensor) -> Tensor:
        """Normalised ``(R, T, n)`` points back in data units."""
        return self.origin[:, None] + self.length[:, None, None] * y

    def cost(self, y: Tensor) -> Tensor:
        """``J / kappa`` up to a constant, ``(R,)`` (pinned rows at their values)."""
        return (y * (band_matvec(self.Hb, y) - 2.0 * self.rhs)).sum((-1, -2))


@dataclass
class ClearanceResult:
    """A clearance reproduction.

    Attributes
    ----------
    X : Tensor
        ``(T, n)`` (``(R, T, n)`` batched), data units.
    X0 : Tensor
        The model's own reproduction, same shape.
    radius : Tensor
        ``(K, T)`` / ``(R, K, T)`` the clearances ``r_t`` of the repellers (data units).
    distance : Tensor
        ``(K, T)`` / ``(R, K, T)`` ``|x_t - m_k(t)|`` at ``X`` (data units).
    multipliers : Tensor
        ``(K, T)`` / ``(R, K, T)`` KKT multipliers ``mu_t`` of the clearances (cost per data unit).
    steps : int
        Sequential convex steps taken (``newton_steps`` of them with the Lagrangian's Hessian).
    newton_steps : int
    ip_iterations : int
        Interior-point iterations over all steps.
    certificate : dict
        :func:`certificate` at ``X``.
    info : dict
        The model's ``info`` for ``X0`` (its mode, ``eta``, ...).
    """

    X: Tensor
    X0: Tensor
    radius: Tensor
    distance: Tensor
    multipliers: Tensor
    steps: int
    newton_steps: int
    ip_iterations: int
    certificate: dict
    info: dict


def _batched(v: Any, R: int, extra: int) -> Tensor | None:
    """``v`` with a leading batch dim of size ``R`` (``extra`` trailing dims after it)."""
    if v is None:
        return None
    v = torch.as_tensor(v)
    return v.expand(R, *v.shape[-extra:]) if v.ndim == extra else v


def _base_band(info: dict, R: int, T: int, n: int, base: str, like: Tensor) -> tuple[Tensor, Tensor]:
    """The base cost's band ``(R, T, 2, n, n)`` and right-hand side ``(R, T, n)`` from a reproduction's info."""
    st = identity_stencil(T, dtype=like.dtype, device=like.device)
    lam = _batched(info["smoothness"], R, 0).to(like)
    Qb = elastic_band(T, n, lam, p=1, dtype=like.dtype, device=like.device)
    q = like.new_zeros(R, T, n)
    ms, Ss = _batched(info["successful_mean"], R, 2), _batched(info["successful_cov"], R, 3)
    if ms is not None:
        A, a = quadratic_band(st, torch.linalg.inv(Ss), ms, p=1)
        Qb, q = Qb + A, q + a
    mf = info["failed_mean"]
    if base == "model" and mf is not None:
        eta = _batched(info["eta"], R, 0).to(like)
        w = _batched(info["failed_weight"], R, 1)
        F, f = quadratic_band(st, torch.linalg.inv(info["failed_cov"]).expand(R, T, n, n), mf.expand(R, T, n), w, p=1)
        Qb, q = Qb - eta[:, None, None, None, None] * F, q - eta[:, None, None] * f
    return Qb, q


def _ramp(index: Tensor, T: int, ramp: float, like: Tensor) -> Tensor:
    """``u^2 (3 - 2 u)`` with ``u = min(1, steps to the nearest constrained index / (ramp (T - 1)))``, ``(T,)``.

    Smooth and flat at a constraint: a path that leaves a pinned point along a straight line
    (distance linear in the steps) does not touch the first clearances, so they are not all
    active together (which made the active set degenerate with a linear ramp).
    """
    t = torch.arange(T, device=like.device)
    steps = (t[:, None] - index[None, :]).abs().amin(-1)
    u = (steps.to(like.dtype) / max(ramp * (T - 1), 1e-12)).clamp(max=1.0)
    return u * u * (3.0 - 2.0 * u)


def _repellers(info: dict, value: Tensor, extra: list[tuple[Any, float]], T: int, config: ClearanceConfig
               ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Repellers ``(R, K, T, n)``, unramped radii ``(R, K, T)``, the reference ``m_s`` and the chords (data units)."""
    first, last = value[:, 0], value[:, -1]
    chord = (last - first).norm(dim=-1)
    R, n = value.shape[0], value.shape[-1]
    ms = _batched(info["successful_mean"], R, 2)
    if ms is None:
        s = torch.linspace(0, 1, T, dtype=value.dtype, device=value.device)[None, :, None]
        ms = first[:, None] * (1 - s) + last[:, None] * s
    floor = config.floor if config.floor is not None else (0.0 if info["successful_mean"] is not None else 0.1)
    mf = info["failed_mean"].expand(R, T, n)
    reps = [mf] + [torch.as_tensor(Y, dtype=value.dtype, device=value.device).expand(R, T, n) for Y, _ in extra]
    if info["successful_mean"] is None:  # the straight line is no demonstration: the floor alone
        radii = [(floor * chord)[:, None].expand(R, T)]
    else:
        radii = [torch.maximum(config.rho * (ms - mf).norm(dim=-1), floor * chord[:, None])]
    radii += [(f * chord)[:, None].expand(R, T) for _, f in extra]
    return torch.stack(reps, 1), torch.stack(radii, 1), ms, chord


def build_problem(model: TLFSD, constraints: dict, config: ClearanceConfig | None = None,
                  extra: list[tuple[Any, float]] | None = None) -> tuple[ClearanceProblem, Tensor, dict]:
    """The clearance problem of a fitted model under ``constraints``, and the model's reproduction.

    Parameters
    ----------
    model : TLFSD
    constraints : dict
        At least two (the first and last define the chord).
    config : ClearanceConfig, optional
    extra : list of (array-like (T, n), float), optional
        More repellers: a trajectory (data units) and its clearance as a fraction of the chord.

    Returns
    -------
    problem : ClearanceProblem
    X0 : Tensor
        ``(R, T, n)`` the model's own reproduction (data units).
    info : dict
        Its ``info``.

    Raises
    ------
    InputError
        Other coordinates than Cartesian, ``constraint_mode="penalty"``, no failed demos, fewer
        than two constraints.
    """
    config = config or ClearanceConfig()
    if tuple(model.coordinates) != ("cartesian",) or model.constraint_mode != "exact":
        raise InputError("the clearance prototype supports coordinates=('cartesian',) and constraint_mode='exact'")
    failure = model.config.failure
    try:  # the model's quadratic reproduction (its own clearance off), restored afterwards
        model.configure(failure="weight")
        with torch.no_grad():
            X0, info = model.reproduce(constraints, return_info=True)
    finally:
        model.configure(failure=failure)
    if info["failed_mean"] is None:
        raise InputError("the clearance reproduction needs failed demonstrations")
    X0 = X0 if X0.ndim == 3 else X0[None]
    R, T, n = X0.shape
    cons = parse_constraints(constraints, T, n, dtype=X0.dtype, device=X0.device)
    if cons.index.numel() < 2:
        raise InputError("the clearance reproduction needs at least two constraints (e.g. start and goal)")
    value = cons.value.expand(R, -1, -1)
    Qb, q = _base_band(info, R, T, n, config.base, X0)
    m, r, ms, chord = _repellers(info, value, list(extra or []), T, config)
    r = r * _ramp(cons.index, T, config.ramp, X0)
    length = torch.where(chord > 0, chord, X0.new_ones(R))
    origin = value[:, 0]
    kappa = length**2 * torch.diagonal(Qb[:, :, 0], dim1=-2, dim2=-1).mean((-1, -2))
    Qn = Qb * (length**2 / kappa)[:, None, None, None, None]
    qn = (q - band_matvec(Qb, origin[:, None].expand(R, T, n))) * (length / kappa)[:, None, None]
    Hb, rhs = apply_exact(Qn, qn, cons.index, (value - origin[:, None]) / length[:, None, None])
    fb = (ms[:, None] - m)
    fb = fb / fb.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    mask = r > 0
    mask[..., cons.index] = False
    bound = config.bound if config.bound is not None else (0.5 if info["successful_mean"] is None else math.inf)
    mn = (m - origin[:, None, None]) / length[:, None, None, None]
    la, lb = _bound_rows((value[:, -1] - origin) / length[:, None], mn[:, 0], bound)
    lmask = torch.ones_like(lb, dtype=torch.bool)
    lmask[..., cons.index] = False
    prob = ClearanceProblem(Qn, qn, Hb, rhs.diagonal(dim1=0, dim2=-1).permute(2, 0, 1), mn,
                            r / length[:, None, None], fb, mask, origin, length, kappa, cons.index, la, lb, lmask)
    return prob, X0, info


def _bound_rows(end: Tensor, mf: Tensor, bound: float, faces: int = 8) -> tuple[Tensor, Tensor]:
    """Rows ``a^T y >= b`` of a prism inside the capsule ``{dist(y, [0, end]) <= bound}`` (normalised, ``|end| = 1``).

    Along the chord ``e1``: ``-h <= e1^T y <= 1 + h``; across it (``n - 1`` orthonormal axes, the
    first along the failed mean's largest excursion from the chord) a regular polygon with
    ``faces`` sides and vertices at ``w`` (3-D; in 2-D the slab ``|e2^T y| <= w``), with
    ``w = 0.97 bound`` and ``h = bound sqrt(1 - 0.97^2)``, so that its corners are ``bound`` from
    the segment. Returns ``a (R, L, T, n)`` and ``b (R, L, T)`` (``L = 0`` for an infinite bound).
    """
    R, T, n = mf.shape
    if not math.isfinite(bound):
        return mf.new_zeros(R, 0, T, n), mf.new_zeros(R, 0, T)
    e1 = end / end.norm(dim=-1, keepdim=True)
    perp = mf - (mf @ e1[:, :, None]) * e1[:, None, :]  # (R, T, n)
    eye = torch.eye(n, dtype=mf.dtype, device=mf.device)
    cols = [e1, perp[torch.arange(R), perp.norm(dim=-1).argmax(-1)]] + [e.expand(R, n) for e in eye]
    basis: list[Tensor] = []
    for v in cols:  # Gram-Schmidt: e1, the excursion's direction, then whatever completes the frame
        for u in basis:
            v = v - (v * u).sum(-1, keepdim=True) * u
        if len(basis) < n and bool((v.norm(dim=-1) > 1e-8).all()):
            basis.append(v / v.norm(dim=-1, keepdim=True))
    w, h = 0.97 * bound, bound * math.sqrt(1.0 - 0.97**2)
    rows = [(basis[0], -h), (-basis[0], -(1.0 + h))]
    if n == 2:
        rows += [(basis[1], -w), (-basis[1], -w)]
    else:
        for j in range(faces):
            th = 2.0 * math.pi * j / faces
            rows.append((math.cos(th) * basis[1] + math.sin(th) * basis[2], -w * math.cos(math.pi / faces)))
    a = torch.stack([u for u, _ in rows], 1)  # (R, L, n)
    b = torch.tensor([c for _, c in rows], dtype=mf.dtype, device=mf.device)
    return a[:, :, None].expand(R, len(rows), T, n), b.expand(R, len(rows))[..., None].expand(R, len(rows), T)


def _directions(prob: ClearanceProblem, y: Tensor) -> tuple[Tensor, Tensor]:
    """Unit directions from every repeller to ``y`` (the fallback where they coincide) and the distances."""
    d = y[:, None] - prob.m
    dist = d.norm(dim=-1)
    u = torch.where(dist[..., None] > 1e-12, d / dist[..., None].clamp_min(1e-300), prob.fallback)
    return u, dist


def _project(prob: ClearanceProblem, y: Tensor, rounds: int = 20) -> Tensor:
    """Push points out of the clearance balls (radially, the deepest violation first): a feasible start."""
    for _ in range(rounds):
        u, dist = _directions(prob, y)
        viol = torch.where(prob.mask, prob.r - dist, torch.zeros_like(dist))
        worst = viol.amax(1)
        if float(worst.amax()) <= 0:
            break
        k = viol.argmax(1, keepdim=True)  # (R, 1, T)
        uk = torch.gather(u, 1, k[..., None].expand(-1, -1, -1, y.shape[-1]))[:, 0]
        push = (worst.clamp_min(0) * (1 + 1e-9))[..., None] * uk
        y = y + push
    return y


def _rows(prob: ClearanceProblem, y: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Every inequality row at ``y``: the clearances linearised (half-spaces inside them), then the fixed rows.

    Returns ``a (R, K + L, T, n)`` (unit normals), ``b (R, K + L, T)`` (``a^T y_t >= b``), the mask,
    the constraint values ``c`` (``|y_t - m| - r`` and ``a^T y_t - b``) and the distances to the
    repellers (``inf`` for the fixed rows, which have no curvature).
    """
    u, dist = _directions(prob, y)
    a = torch.cat([u, prob.lin_a], 1)
    b = torch.cat([(u * prob.m).sum(-1) + prob.r, prob.lin_b], 1)
    c = torch.cat([dist - prob.r, (prob.lin_a * y[:, None]).sum(-1) - prob.lin_b], 1)
    dist = torch.cat([dist, torch.full_like(prob.lin_b, math.inf)], 1)
    return a, b, torch.cat([prob.mask, prob.lin_mask], 1), c, dist


def _with_blocks(Hb: Tensor, blocks: Tensor) -> Tensor:
    """``Hb`` with ``blocks (R, T, n, n)`` added to its diagonal blocks."""
    out = Hb.clone()
    out[:, :, 0] = out[:, :, 0] + blocks
    return out


def _curvature(a: Tensor, dist: Tensor, nu: Tensor, mask: Tensor) -> Tensor:
    """``sum_k nu_k (I - a_k a_k^T) / dist_k`` per time point, ``(R, T, n, n)``: the clearances' curvature."""
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    w = torch.where(mask, nu / dist.clamp_min(1e-300), torch.zeros_like(nu))
    return (w[..., None, None] * (eye - a[..., :, None] * a[..., None, :])).sum(1)


def _newton(Hb: Tensor, a: Tensor, mask: Tensor, s: Tensor, nu: Tensor, rd: Tensor, rp: Tensor, rc: Tensor,
            fac: Any = None) -> tuple[Tensor, Tensor, Tensor, Any]:
    """One Newton direction ``(dz, ds, dnu)`` of the interior-point KKT system.

    ``(Q + A^T D A) dz = -rd - A^T ((rc + nu rp) / s)`` with ``D = nu / s``: the band plus
    ``sum_k D_k a_k a_k^T`` on the diagonal blocks; ``fac`` reuses the factorisation.
    """
    zero = torch.zeros_like(s)
    if fac is None:
        D = torch.where(mask, nu / s, zero)
        fac = banded_cholesky(_with_blocks(Hb, (D[..., None, None] * a[..., :, None] * a[..., None, :]).sum(1)))
    w = torch.where(mask, (rc + nu * rp) / s, zero)
    dz = fac.solve(-rd - (a * w[..., None]).sum(1))
    Adz = (a * dz[:, None]).sum(-1)
    ds = torch.where(mask, Adz + rp, zero)
    dnu = torch.where(mask, -(rc + nu * (Adz + rp)) / s, zero)
    return dz, ds, dnu, fac


def _max_step(v: Tensor, dv: Tensor, mask: Tensor) -> Tensor:
    """Largest ``alpha <= 1`` per problem with ``v + alpha dv >= 0`` on the mask, ``(R,)``."""
    ratio = torch.where(mask & (dv < 0), -v / dv.clamp(max=-1e-300), torch.full_like(v, float("inf")))
    return ratio.flatten(1).amin(-1).clamp(max=1.0)


def interior_point_qp(Hb: Tensor, rhs: Tensor, a: Tensor, b: Tensor, mask: Tensor, z: Tensor,
                      nu: Tensor | None = None, *, tol: float = 1e-10, max_iter: int = 80
                      ) -> tuple[Tensor, Tensor, int]:
    """``min z^T Q z - 2 rhs^T z  s.t.  a_kt^T z_t >= b_kt`` (on ``mask``): interior point, then an active-set polish.

    Mehrotra predictor-corrector (each iteration one banded factorisation of
    ``Q + sum_k D_k a_k a_k^T``) until the residuals are below ``tol``; then the equality problem
    on the clearances it found active is solved exactly (:func:`_polish`, one factorisation of
    ``Q`` and a dense solve in the active multipliers) and kept where its multipliers are
    non-negative and the other inequalities hold. This gives the QP's solution to rounding where
    the interior point alone stalls (its Newton systems get ill-conditioned as ``mu -> 0``).

    Parameters
    ----------
    Hb : Tensor
        ``(R, T, p+1, n, n)`` band of ``Q`` (positive definite; pinned points as identity blocks).
    rhs : Tensor
        ``(R, T, n)``.
    a, b : Tensor
        ``(R, K, T, n)`` constraint normals, ``(R, K, T)`` bounds: ``K`` inequalities per time point.
    mask : Tensor
        ``(R, K, T)`` bool: which inequalities are present.
    z : Tensor
        ``(R, T, n)`` start (pinned rows at their values; need not be feasible).
    nu : Tensor, optional
        ``(R, K, T)`` start multipliers (warm start).
    tol, max_iter
        Interior-point stop: the dual and primal residuals and the mean complementarity below
        ``tol`` (relative to ``1 + max |rhs|``).

    Returns
    -------
    z : Tensor
        ``(R, T, n)`` the minimiser.
    nu : Tensor
        ``(R, K, T)`` multipliers of the halved cost: ``Q z - rhs = sum_kt nu_kt a_kt`` (0 off the mask).
    iterations : int
    """
    z, s, nu, its = _ip_iterate(Hb, rhs, a, b, mask, z, nu, tol, max_iter)
    zp, nup, ok = _polish(Hb, rhs, a, b, mask, nu > s)
    # the polish corrects the interior point's rounding-level errors; a large change means a wrong active set
    ok = ok & ((zp - z).norm(dim=-1).amax(-1) <= 1e-4) & (nup.flatten(1).abs().amax(-1) <= 1e3 * (1 + nu.abs().amax()))
    z = torch.where(ok[:, None, None], zp, z)
    nu = torch.where(ok[:, None, None], nup, nu)
    return z, nu, its


def _ip_iterate(Hb: Tensor, rhs: Tensor, a: Tensor, b: Tensor, mask: Tensor, z: Tensor, nu: Tensor | None,
                tol: float, max_iter: int) -> tuple[Tensor, Tensor, Tensor, int]:
    """The interior-point iterations of :func:`interior_point_qp`: ``(z, s, nu, iterations)``."""
    fmask = mask.to(z.dtype)
    m = fmask.flatten(1).sum(-1).clamp_min(1.0)
    unit = 1.0 + float(rhs.abs().amax())
    s = torch.where(mask, ((a * z[:, None]).sum(-1) - b).clamp_min(1e-3), torch.ones_like(b))
    nu = torch.where(mask, torch.full_like(b, 1e-2) if nu is None else nu.clamp_min(1e-6), torch.zeros_like(b))
    best = (float("inf"), z, s, nu)
    for it in range(1, max_iter + 1):
        rd = band_matvec(Hb, z) - rhs - (a * nu[..., None]).sum(1)
        rp = torch.where(mask, (a * z[:, None]).sum(-1) - s - b, torch.zeros_like(b))
        mu = (s * nu * fmask).flatten(1).sum(-1) / m
        err = max(float(rd.abs().amax()), float(rp.abs().amax()), float(mu.amax())) / unit
        if (not err < 10.0 * best[0] and best[0] < 1e-6) or not err < 1e12:  # ill-conditioned or infeasible
            return best[1], best[2], best[3], it - 1
        if err < best[0]:
            best = (err, z, s, nu)
        if err <= tol:
            return z, s, nu, it - 1
        dz, ds, dnu, fac = _newton(Hb, a, mask, s, nu, rd, rp, s * nu)
        alpha = torch.minimum(_max_step(s, ds, mask), _max_step(nu, dnu, mask))
        ex = alpha[:, None, None]
        mu_aff = (((s + ex * ds) * (nu + ex * dnu)) * fmask).flatten(1).sum(-1) / m
        sigma = (mu_aff / mu.clamp_min(1e-300)).clamp(max=1.0) ** 3
        rc = s * nu + ds * dnu - (sigma * mu)[:, None, None]
        dz, ds, dnu, _ = _newton(Hb, a, mask, s, nu, rd, rp, rc, fac)
        alpha = (0.995 * torch.minimum(_max_step(s, ds, mask), _max_step(nu, dnu, mask))).clamp(max=1.0)
        ex = alpha[:, None, None]
        z = z + ex * dz
        s = torch.where(mask, s + ex * ds, s)
        nu = torch.where(mask, nu + ex * dnu, nu)
    return best[1], best[2], best[3], max_iter


def _polish(Hb: Tensor, rhs: Tensor, a: Tensor, b: Tensor, mask: Tensor, active: Tensor
            ) -> tuple[Tensor, Tensor, Tensor]:
    """The QP with the ``active`` inequalities as equalities: ``(z, nu, ok)``, ``ok (R,)`` where that solves the QP.

    ``z = Q^{-1} (rhs + C^T lam)`` with ``(C Q^{-1} C^T) lam = b_A - C Q^{-1} rhs`` (``C`` the
    active rows): one banded factorisation of ``Q``, ``|A|`` right-hand sides, a dense solve.
    ``ok``: ``lam >= 0`` and every other inequality holds (to ``1e-12``); False where the active
    rows are dependent (then the interior point's solution is kept).
    """
    R, K, T, n = a.shape
    active = active & mask
    fac = banded_cholesky(Hb)
    z0 = fac.solve(rhs)
    z, nu = z0.clone(), torch.zeros_like(b)
    ok = torch.zeros(R, dtype=torch.bool, device=a.device)
    for r in range(R):
        kk, tt = torch.nonzero(active[r], as_tuple=True)
        if kk.numel() == 0:
            ok[r] = bool(((a[r] * z0[r]).sum(-1) >= b[r] - 1e-12)[mask[r]].all())
            continue
        C = a.new_zeros(T, n, kk.numel())
        C[tt, :, torch.arange(kk.numel())] = a[r, kk, tt]
        Y = fac.select(torch.tensor([r])).solve(C[None], columns=True)[0]  # (T, n, |A|)
        S = torch.einsum("tni,tnj->ij", C, Y)
        lam, info = torch.linalg.solve_ex(S, b[r, kk, tt] - torch.einsum("tni,tn->i", C, z0[r]))
        if int(info) != 0 or not bool(torch.isfinite(lam).all()):  # dependent active rows: keep the IP's
            continue
        z[r] = z0[r] + Y @ lam
        nu[r, kk, tt] = lam
        slack = (a[r] * z[r]).sum(-1) - b[r]
        ok[r] = bool((lam >= -1e-12).all()) and bool((slack >= -1e-12)[mask[r]].all())
    return z, nu, ok


def _step(prob: ClearanceProblem, y: Tensor, nu: Tensor | None, config: ClearanceConfig, max_move: float
          ) -> tuple[Tensor, Tensor, int, bool]:
    """One sequential convex step from ``y``: the SQP step where accepted, else the convex-concave one.

    Every step's point is feasible (the half-spaces lie outside the balls). The SQP step (the
    Lagrangian's Hessian where positive definite, else with an augmented-Lagrangian term on the
    active rows, else its curvature damped to 30 %) need not lower ``J`` at once; it is accepted
    when it raises ``J / kappa`` by at most ``1e-3 (1 + |J / kappa|)`` and moves no point farther
    than ``max_move`` (twice the previous step, between 5 % and 10 % of the chord): the
    convex-concave step otherwise, which lowers ``J`` monotonically.

    Returns ``(y_new, nu, interior-point iterations, whether the SQP step was taken)``.
    """
    a, b, mask, _, dist = _rows(prob, y)
    its = 0
    if config.newton and nu is not None:
        C = _curvature(a, dist, nu, mask)
        # augmented-Lagrangian term sigma (a^T (z - y))^2 on the rows the last step found active: zero
        # where they stay active, and it makes the Hessian definite where the reduced one is (Debreu)
        act = mask & (nu > 1e-9 * (1.0 + nu.abs().amax()))
        Nn = torch.where(act[..., None, None], a[..., :, None] * a[..., None, :], 0.0).sum(1)
        sigma = 10.0 * float(torch.diagonal(C, dim1=-2, dim2=-1).amax()) + 1e-6
        j0 = prob.cost(y)
        for theta, aug in ((1.0, 0.0), (1.0, sigma), (0.3, 0.0)):  # full curvature, augmented, damped
            M = aug * Nn - theta * C
            Hn = _with_blocks(prob.Hb, M)
            if not banded_cholesky(Hn).all_ok:
                continue
            rhs = prob.rhs + (M @ y[..., None])[..., 0]
            y_n, nu_n, k = interior_point_qp(Hn, rhs, a, b, mask, y, nu, tol=config.ip_tol,
                                             max_iter=config.ip_max_iter)
            its += k
            move = float((y_n - y).norm(dim=-1).amax())
            if (bool((prob.cost(y_n) <= j0 + 1e-3 * (1 + j0.abs())).all()) and move <= max_move
                    and bool(torch.isfinite(y_n).all())):
                return y_n, nu_n, its, True
    y_c, nu_c, its_c = interior_point_qp(prob.Hb, prob.rhs, a, b, mask, y, nu, tol=config.ip_tol,
                                         max_iter=config.ip_max_iter)
    return y_c, nu_c, its + its_c, False


def solve_clearance(prob: ClearanceProblem, y0: Tensor, config: ClearanceConfig
                    ) -> tuple[Tensor, Tensor, int, int, int]:
    """Sequential convex steps from ``y0`` (normalised, ``(R, T, n)``), projected onto the clearances.

    Returns ``(y, nu, steps, newton_steps, ip_iterations)``: the normalised solution, the
    multipliers of the last step (those of the clearances at convergence) and the work done.
    """
    y = _project(prob, y0)
    nu = None
    total = newton_steps = 0
    moved = float("inf")
    for step in range(1, config.max_steps + 1):
        y_new, nu, its, used = _step(prob, y, nu, config, min(max(2.0 * moved, 0.05), 0.1))
        total += its
        newton_steps += int(used)
        moved = float((y_new - y).norm(dim=-1).amax())
        y = y_new
        if moved <= config.step_tol:
            return y, nu, step, newton_steps, total
    return y, nu, config.max_steps, newton_steps, total


def _solve_bounded(prob: ClearanceProblem, y0: Tensor, config: ClearanceConfig) -> tuple[Tensor, Tensor, int, int, int]:
    """:func:`solve_clearance`; where a bound's rows make the steps from ``y0`` infeasible or stall
    them (the half-spaces linearised on the wrong side), solve without the bound first and start
    from there."""
    y, nu, steps, newton_steps, its = solve_clearance(prob, y0, config)
    feasible = float(torch.where(_rows(prob, y)[2], _rows(prob, y)[3], 0.0).amin()) > -1e-9
    stationary = float(certificate(prob, y, 2.0 * nu)["stationarity"].amax()) < 1e-6
    if prob.lin_b.shape[1] == 0 or (feasible and stationary):
        return y, nu, steps, newton_steps, its
    free = replace(prob, lin_a=prob.lin_a[:, :0], lin_b=prob.lin_b[:, :0], lin_mask=prob.lin_mask[:, :0])
    y1, _, s1, n1, i1 = solve_clearance(free, y0, config)
    y, nu, s2, n2, i2 = solve_clearance(prob, y1, config)
    return y, nu, steps + s1 + s2, newton_steps + n1 + n2, its + i1 + i2


def certificate(prob: ClearanceProblem, y: Tensor, mu: Tensor | None = None, active_tol: float = 1e-7
                ) -> dict[str, Any]:
    """First- and second-order optimality of ``y`` (normalised ``(R, T, n)``) for the clearance problem.

    ``mu`` (``(R, K + L, T)``, multipliers of ``J / kappa``, e.g. twice the solver's ``nu``) is a
    candidate certificate: every condition is checked at ``y`` with it, nothing else is taken from
    the solver. Without it, the multipliers are recovered from ``y`` alone (least squares on the
    clearances within ``active_tol`` of their bound).

    Returns
    -------
    dict
        Per problem ``(R,)``: ``stationarity`` (``max_t |grad_t J - sum_k mu_kt n_kt|`` over free
        points, in units of ``J / kappa`` per normalised length), ``feasibility``
        (``min (|y_t - m_kt| - r_kt)`` relative to the chord; ``>= 0`` feasible),
        ``complementarity`` (``max |mu c|``), ``dual`` (``min mu``; ``>= 0``), ``second_order``
        (bool: the Lagrangian's Hessian is positive definite on the free points' directions that
        keep the active clearances, tested as ``lag + 1e6 max|diag| sum n n^T`` by Debreu's lemma:
        with the first-order conditions, a strict local minimiser), ``second_order_full`` (positive
        definite on every free direction, stronger), ``n_active`` (clearances with
        ``mu > 1e-9 (1 + max mu)``); and ``mu`` (``(R, K + L, T)`` multipliers of ``J / kappa``:
        the clearances, then the bound's rows).
    """
    g = 2.0 * (band_matvec(prob.Qb, y) - prob.q)  # gradient of J / kappa in normalised units
    nrm, _, mask, c, dist = _rows(prob, y)
    if mu is None:
        active = mask & (c <= active_tol)
        N = torch.where(active[..., None], nrm, torch.zeros_like(nrm)).permute(0, 2, 3, 1)  # (R, T, n, K)
        mu = torch.linalg.lstsq(N, g[..., None]).solution[..., 0].permute(0, 2, 1)  # (R, K, T)
    mu = torch.where(mask, mu, torch.zeros_like(mu))
    active = mu > 1e-9 * (1.0 + mu.abs().amax())
    free = torch.ones(y.shape[:2], dtype=torch.bool, device=y.device)
    free[:, prob.index] = False
    res = torch.where(free[..., None], g - (mu[..., None] * nrm).sum(1), torch.zeros_like(g)).norm(dim=-1)
    lag = _with_blocks(eliminate_matrix(2.0 * prob.Qb, prob.index), -_curvature(nrm, dist, mu, active))
    # the Hessian on the tangent space of the active clearances: PD iff lag + sigma N^T N is, sigma large (Debreu)
    sigma = 1e6 * float(torch.diagonal(lag[:, :, 0], dim1=-2, dim2=-1).abs().amax())
    nn = torch.where(active[..., None, None], nrm[..., :, None] * nrm[..., None, :], 0.0).sum(1)
    return {
        "stationarity": res.amax(-1),
        "feasibility": torch.where(mask, c, torch.full_like(c, float("inf"))).flatten(1).amin(-1),
        "complementarity": (mu * c).abs().flatten(1).amax(-1),
        "dual": mu.flatten(1).amin(-1),
        "second_order": banded_cholesky(_with_blocks(lag, sigma * nn)).ok,
        "second_order_full": banded_cholesky(lag).ok,
        "n_active": active.flatten(1).sum(-1),
        "mu": mu,
    }


def clearance_reproduce(model: TLFSD, constraints: dict, config: ClearanceConfig | None = None, *,
                        extra: list[tuple[Any, float]] | None = None, init: Tensor | None = None,
                        **changes: Any) -> ClearanceResult:
    """The clearance reproduction of a fitted model (module docstring).

    Parameters
    ----------
    model : TLFSD
        Fitted with failed demonstrations; Cartesian coordinates, exact constraints.
    constraints : dict
        As for :meth:`TLFSD.reproduce` (batched values allowed).
    config : ClearanceConfig, optional
    extra : list of (array-like (T, n), float), optional
        More repellers (see :func:`build_problem`).
    init : Tensor, optional
        ``(T, n)`` / ``(R, T, n)`` start of the sequential steps (data units; projected onto the
        clearances first); by default the model's own reproduction.
    **changes
        Fields of :class:`ClearanceConfig` to change (e.g. ``rho=0.75``).

    Returns
    -------
    ClearanceResult
    """
    config = replace(config or ClearanceConfig(), **changes)
    prob, X0, info = build_problem(model, constraints, config, extra)
    start = X0 if init is None else torch.as_tensor(init, dtype=X0.dtype, device=X0.device).expand_as(X0).clone()
    start[:, prob.index] = X0[:, prob.index]
    y0 = (start - prob.origin[:, None]) / prob.length[:, None, None]
    with torch.no_grad():
        y, nu, steps, newton_steps, its = _solve_bounded(prob, y0, config)
        cert = certificate(prob, y, 2.0 * nu)
        own = certificate(prob, y)  # multipliers from the point alone: any valid set certifies it
        if float(own["stationarity"].amax()) < float(cert["stationarity"].amax()):
            cert = own
    X = prob.to_data(y)
    X[:, prob.index] = X0[:, prob.index]  # the pinned values exactly
    one = not parse_constraints(constraints, X0.shape[1], X0.shape[2], dtype=X0.dtype).batched

    def out(v: Tensor) -> Tensor:
        return v[0] if one else v

    L = prob.length[:, None, None]
    dist = _directions(prob, y)[1] * L
    mu = cert["mu"][:, : prob.m.shape[1]] * (prob.kappa / prob.length)[:, None, None]
    return ClearanceResult(out(X), out(X0), out(prob.r * L), out(dist), out(mu), steps, newton_steps, its,
                           {k: out(v) for k, v in cert.items()}, info)


def clearance_refine(model: TLFSD, constraints: dict, label: Any, *, max_iterations: int = 3,
                     growth: float = 2.0, config: ClearanceConfig | None = None
                     ) -> list[tuple[ClearanceResult, bool]]:
    """Refinement that uses what a failed label proves: the deviation was too small.

    Iteration ``k`` (from 0) keeps the clearance floor ``f_k = floor * growth**k`` (of the
    chord) from the failed mean and from every earlier (failed) reproduction; the model is not
    refitted. Where ``f_k`` does not fit inside the bound (the returned point violates a row),
    ``f_k`` is bisected towards ``f_{k-1}`` (3 halvings at most). Single (unbatched) constraints.
    Returns ``[(result, label), ...]`` up to the first success or ``max_iterations``.
    """
    config = config or ClearanceConfig()
    f_prev = f = config.floor if config.floor is not None else 0.1
    out: list[tuple[ClearanceResult, bool]] = []
    for k in range(max_iterations):
        f = f_prev * growth if k else f
        for _ in range(4):
            res = clearance_reproduce(model, constraints, config, floor=f, extra=[(r.X, f) for r, _ in out])
            if float(res.certificate["feasibility"]) > -1e-9 and bool(torch.isfinite(res.X).all()):
                break
            f = 0.5 * (f + f_prev)
        ok = bool(label(res.X))
        out.append((res, ok))
        f_prev = f
        if ok:
            break
    return out


def reference_solve(x0: Tensor, Hb: Tensor, rows: Any, index: Tensor, config: ClearanceConfig | None = None
                    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """The clearance problem of :mod:`tlfsd_torch.clearance.hazard` solved by this module's interior point.

    An independent solver for cross-checks (and the reference the active-set solver is tested
    against): ``min (x - x0)^T H (x - x0)`` under ``rows`` (a
    :class:`~tlfsd_torch.clearance.active_set.ClearanceRows`, data units), ``H`` the treated band ``Hb``
    (``(1 or R, T, p+1, n, n)``, pinned points ``index`` as identity rows).

    Returns ``(x (R, T, n), mu (R, K + P, T), certificate)``: the solution in data units, the
    multipliers of ``J`` (``2 H (x - x0) = sum mu a``) and :func:`certificate` at it.
    """
    config = config or ClearanceConfig()
    R, T, n = x0.shape
    Hb = Hb.expand(R, *Hb.shape[1:])
    length = rows.length
    origin = x0[:, 0]
    kappa = length**2 * torch.diagonal(Hb[:, :, 0], dim1=-2, dim2=-1).mean((-1, -2))
    Hn = Hb * (length**2 / kappa)[:, None, None, None, None]
    y0 = (x0 - origin[:, None]) / length[:, None, None]
    rhs = band_matvec(Hn, y0)
    L3 = length[:, None, None]
    lin_b = (rows.lin_b - (rows.lin_a * origin[:, None, None]).sum(-1)) / L3
    prob = ClearanceProblem(Hn, rhs, Hn, rhs, (rows.m - origin[:, None, None]) / length[:, None, None, None],
                            rows.r / L3, rows.fallback, rows.mask, origin, length, kappa, index, rows.lin_a, lin_b,
                            rows.lin_mask)
    with torch.no_grad():
        y, nu, *_ = _solve_bounded(prob, y0, config)
        cert = certificate(prob, y, 2.0 * nu)
    x = prob.to_data(y)
    x[:, index] = x0[:, index]
    mu = cert["mu"] * (kappa / length)[:, None, None]
    return x, mu, cert
