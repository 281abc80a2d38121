"""The reproduction as a differentiable function of ``alpha``, ``smoothness`` and ``failure_strength``.

Settings given to one reproduction as tensors (:attr:`~tlfsd_torch.config.TLFSDConfig.DIFFERENTIABLE_FIELDS`)
take this path. The discrete choices (the mode, and the divergence-budget fraction of ``eta*``
when no ``failure_strength`` is given) are made exactly as a plain reproduction makes them, on
the detached values: the problem's config already holds them
(:meth:`~tlfsd_torch.config.TLFSDConfig.for_call`), so its plan is the memo's. The solution is
then recomputed with autograd: the bands, the penalty weight, ``eta*`` (its differentiable twin,
:func:`~tlfsd_torch.tlfsd.certificate.critical_eta_smooth`), the factorisation and the banded
solves. The result is differentiable in the constraint values as well.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import IndefiniteObjectiveError
from ..quadratic.constraints import Constraints, ConstraintTreatment
from ..quadratic.solver import banded_cholesky
from .budget import failure_weights
from .certificate import critical_eta_smooth
from .problem import Problem
from .solve import Solution, reference_line, solve
from .terms import Terms, build_terms, penalty_reference

__all__ = ["reproduce_direct"]


def _fraction(problem: Problem, chosen: Solution, tensors: dict[str, Tensor]) -> Tensor:
    """``(R,)`` the fraction of ``eta*`` the chosen solution uses: the given tensor, else the
    plain reproduction's (its budget's choice, or the configured strength)."""
    eta_c0 = chosen.eta_critical
    R = eta_c0.shape[0]
    if "failure_strength" in tensors:
        return torch.as_tensor(tensors["failure_strength"], dtype=problem.dtype, device=problem.device).expand(R)
    finite = torch.isfinite(eta_c0)
    return torch.where(finite & (eta_c0 > 0), chosen.eta / eta_c0, torch.zeros_like(eta_c0))


def _treatment(problem: Problem, terms: Terms) -> ConstraintTreatment:
    """The constraint treatment with a penalty weight that follows the (differentiable) bands."""
    if problem.config.constraint_mode == "exact":
        return ConstraintTreatment("exact")
    return ConstraintTreatment("penalty", problem.config.penalty * penalty_reference(problem, terms))


def reproduce_direct(problem: Problem, cons: Constraints, tensors: dict[str, Tensor]) -> Solution:
    """The reproduction with the per-call settings ``tensors``, differentiable in them (module docstring).

    Returns a :class:`~tlfsd_torch.tlfsd.solve.Solution` whose ``X (R, T, n)``, ``eta (R,)`` and
    ``eta_critical (R,)`` carry the autograd graph (its ``plan`` is the detached one that chose).
    """
    with torch.no_grad():
        chosen = solve(problem, cons)
    R = cons.value.shape[0]
    ref_line = reference_line(cons, problem.state.t) if not problem.modes else None
    # the bands are built for every mode (or every problem, failed-only)
    pidx = chosen.mode if problem.modes else chosen.candidate
    terms = build_terms(problem, ref_line, alpha=tensors.get("alpha"), smoothness=tensors.get("smoothness"))
    treatment = _treatment(problem, terms)
    A, a, F, f = terms.A[pidx], terms.a[pidx], terms.F[pidx], terms.f[pidx]
    eta_c0 = chosen.eta_critical
    if problem.config.strict:
        eta_c = eta_c0
    else:
        eta_c = torch.where(torch.isfinite(eta_c0), critical_eta_smooth(A, F, cons, treatment, eta_c0), eta_c0)
    eta = failure_weights(eta_c, _fraction(problem, chosen, tensors), problem.config)
    H = A - eta[:, None, None, None, None] * F
    h = a - eta[:, None, None] * f
    band = treatment.matrix(H, cons)
    factor = banded_cholesky(band)
    if not bool(factor.ok.all()):
        raise IndefiniteObjectiveError("internal: the differentiable solve did not factor below eta*",
                                       eta_critical=float(eta_c0.min()))
    ar = torch.arange(R, device=problem.device)
    X = factor.solve(treatment.rhs(H, h, cons)[ar, :, :, ar])  # problem r with its own values
    return Solution(cons, chosen.plan, X, chosen.mode, chosen.grid, chosen.candidate, eta, eta_c, band)
