"""The critical failure weight ``eta*``: certified by bisection, and its differentiable twin.

Where the paper's objective has no minimum (the failed term is concave), the failure weight is
kept below ``eta*``, the largest ``eta`` for which ``A - eta F`` is positive definite under the
constraints. :func:`critical_eta` finds it by bisection on batched banded factorisations, sped up
by a Rayleigh quotient once the bracket is narrow, so the returned value is certified from below
(its factorisation succeeded).

:func:`critical_eta_smooth` gives the same value as a differentiable function of the bands, for
gradients of a reproduction in ``alpha`` / ``smoothness``: the derivative of a generalised
eigenvalue is ``d eta* = v^T (dA - eta* dF) v / v^T F v`` with ``v`` the critical mode; here ``v``
comes from inverse iteration with the factor at the certified ``eta*`` and the value is the
Rayleigh quotient ``v^T A v / v^T F v``. At an eigenvector the quotient is stationary in ``v``,
so detaching ``v`` is exact to first order.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ..quadratic.constraints import Constraints, ConstraintTreatment
from ..quadratic.solver import band_matvec, banded_cholesky

__all__ = ["critical_eta", "critical_eta_smooth", "rayleigh_bound", "BISECTION_CANDIDATES", "BISECTION_ROUNDS",
           "QUOTIENT_RTOL", "QUOTIENT_STEPS"]

BISECTION_CANDIDATES = 16  # failure weights factored per round
BISECTION_ROUNDS = 12
BISECTION_RTOL = 1e-9
# bracket width at which bisection hands over to inverse iteration and a Rayleigh-quotient check
QUOTIENT_RTOL = 0.1
QUOTIENT_STEPS = 6


def rayleigh_bound(Ae: Tensor, Fe: Tensor) -> Tensor:
    """``max_t lambda_max(A_tt^{-1} F_tt)``, ``(C,)``: ``eta* <= 1 / that`` (a Rayleigh quotient on
    one diagonal block). ``Ae``, ``Fe``: treated bands ``(C, T, p+1, n, n)``."""
    n = Ae.shape[-1]
    L, _ = torch.linalg.cholesky_ex(Ae[:, :, 0])
    eye = torch.eye(n, dtype=Ae.dtype, device=Ae.device).expand_as(L)
    Li = torch.linalg.solve_triangular(L, eye, upper=False)
    Mloc = Li @ Fe[:, :, 0] @ Li.transpose(-1, -2)
    return torch.linalg.eigvalsh(0.5 * (Mloc + Mloc.transpose(-1, -2)))[..., -1].amax(-1)


def critical_eta(A: Tensor, F: Tensor, cons: Constraints, treatment: ConstraintTreatment) -> Tensor:
    """Largest ``eta`` with ``A - eta F`` positive definite under the constraints, ``(C,)``.

    Parameters
    ----------
    A, F : Tensor
        ``(C, T, p+1, n, n)`` successful + elastic and failed bands (:class:`~tlfsd_torch.tlfsd.terms.Terms`).
    cons : Constraints
    treatment : ConstraintTreatment

    Returns
    -------
    Tensor
        ``(C,)``: bisection with :data:`BISECTION_CANDIDATES` candidates per round, a log-spaced
        bracket under :func:`rayleigh_bound` first, then linear refinement. Once the bracket is
        within :data:`QUOTIENT_RTOL`, :data:`QUOTIENT_STEPS` steps of inverse iteration with the
        factor at its lower end give the critical vector ``v`` and its Rayleigh quotient
        ``q = v^T A v / v^T F v``, an upper bound of ``eta*`` (``eta*`` is the smallest such
        quotient); ``q (1 - 1e-9)`` is kept where it factors, the bisection goes on elsewhere.
        Either way the bracket ends within 1e-9 relative and the returned value is its lower end,
        where the factorisation succeeds. ``inf`` where the failed term vanishes.
    """
    Ae = treatment.matrix(A, cons)
    Fe = treatment.curvature(F, cons)
    lmax = rayleigh_bound(Ae, Fe)
    has_f = lmax > 1e-300
    hi = torch.where(has_f, 1.0 / lmax.clamp_min(1e-300), torch.ones_like(lmax))
    lo = torch.zeros_like(hi)
    G = BISECTION_CANDIDATES
    ar = torch.arange(G, device=A.device)
    # every candidate follows its own sequence (frozen once converged, the quotient tried once it is
    # narrow), so that a candidate gets the same eta* in any batch
    tried = torch.zeros_like(has_f)
    for rnd in range(BISECTION_ROUNDS):
        live = (hi - lo) > BISECTION_RTOL * hi
        if not bool(live.any()):
            break
        ready = live & ~tried & ((hi - lo) <= QUOTIENT_RTOL * hi) & (lo > 0)
        if bool(ready.any()):
            k = ready.nonzero()[:, 0]
            lo[k], hi[k] = _quotient_step(Ae[k], Fe[k], lo[k], hi[k])
            tried = tried | ready
            live = (hi - lo) > BISECTION_RTOL * hi
            if not bool(live.any()):
                break
        k = live.nonzero()[:, 0]
        if rnd == 0:
            etas = hi[k, None] * torch.logspace(-12, 0, G, dtype=A.dtype, device=A.device)
        else:
            frac = torch.linspace(0, 1, G + 2, dtype=A.dtype, device=A.device)[1:-1]
            etas = lo[k, None] + (hi[k] - lo[k])[:, None] * frac
        ok = banded_cholesky(Ae[k, None] - etas[..., None, None, None, None] * Fe[k, None]).ok
        first_bad = torch.where(~ok, ar, G).amin(-1)
        below = (first_bad - 1).clamp(min=0)
        lo[k] = torch.where(first_bad > 0, etas.gather(1, below[:, None])[:, 0], lo[k])
        hi[k] = torch.where(first_bad < G, etas.gather(1, first_bad.clamp(max=G - 1)[:, None])[:, 0], hi[k])
    return torch.where(has_f, lo, torch.full_like(lo, math.inf))


def _quotient_step(Ae: Tensor, Fe: Tensor, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """The bracket ``[lo, hi]`` of ``eta*`` narrowed by a Rayleigh quotient where it certifies
    (:func:`critical_eta`); ``Ae, Fe`` treated bands, ``lo`` factors."""
    with torch.no_grad():
        fac = banded_cholesky(Ae - lo[:, None, None, None, None] * Fe)
        v = torch.ones(Ae.shape[0], Ae.shape[1], Ae.shape[-1], dtype=Ae.dtype, device=Ae.device)
        for _ in range(QUOTIENT_STEPS):
            v = fac.solve(band_matvec(Fe, v))
            v = v / v.flatten(1).norm(dim=-1).clamp_min(1e-300)[:, None, None]
        q = (v * band_matvec(Ae, v)).sum((-1, -2)) / (v * band_matvec(Fe, v)).sum((-1, -2))
        cand = q * (1.0 - BISECTION_RTOL)
        usable = torch.isfinite(q) & (cand > lo) & (q <= hi)
        cand = torch.where(usable, cand, lo)
        ok = banded_cholesky(Ae - cand[:, None, None, None, None] * Fe).ok & usable
    return torch.where(ok, cand, lo), torch.where(ok, q, hi)


def critical_eta_smooth(A: Tensor, F: Tensor, cons: Constraints, treatment: ConstraintTreatment,
                        eta0: Tensor) -> Tensor:
    """``eta*`` of each ``(A_r, F_r)`` as a differentiable Rayleigh quotient, ``(R,)``.

    ``eta0 (R,)`` is the certified lower bound from :func:`critical_eta`; ``A - eta0 F`` is positive
    definite and nearly singular along the critical generalised eigenvector ``v``, so four steps
    of inverse iteration with its factor converge to ``v`` at a rate ``~(eta* - eta0) / eta*``.
    The quotient ``v^T A v / v^T F v`` is an upper bound of ``eta*`` accurate to second order in
    the error of ``v`` and has the exact first-order derivative (module docstring).
    """
    Ae = treatment.matrix(A, cons)
    Fe = treatment.curvature(F, cons)
    with torch.no_grad():
        fac = banded_cholesky(Ae.detach() - eta0[:, None, None, None, None] * Fe.detach())
        v = torch.ones(A.shape[0], A.shape[1], A.shape[-1], dtype=A.dtype, device=A.device)
        if treatment.exact and cons.index.numel():
            v[:, cons.index] = 0.0
        for _ in range(4):
            v = fac.solve(band_matvec(Fe.detach(), v))
            v = v / v.flatten(1).norm(dim=-1)[:, None, None]
    num = (v * band_matvec(Ae, v)).sum((-1, -2))
    den = (v * band_matvec(Fe, v)).sum((-1, -2))
    return num / den
