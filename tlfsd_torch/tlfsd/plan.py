"""Plans: what a reproduction needs that depends on the constraint *indices* but not their values.

A :class:`Plan` holds, for some candidates (successful modes) and every failure weight of their
grid, the bands, ``eta*``, the treated Hessian ``H`` and its banded factor. Since the solution is
affine in the constraint values, ``X(c) = X(0) + sum_j (X(e_j) - X(0)) c_j``, the plan also solves
once for the ``1 + k n`` unit value sets (``basis0``, ``basisK``): every later reproduction, for
any number of start points, is then a small matrix product. The divergence budget's metric is
precomputed in the same basis (:func:`~tlfsd_torch.tlfsd.budget.budget_metric`).

Plans are built lazily, in two stages, because only the modes a reproduction chooses need their
grid: :func:`build_selection` solves every mode at ``eta = 0`` (one factorisation each: what the
mode choice reads), and :func:`build_plan` then builds ``eta*``, the grid and its basis for the
chosen modes only (``Plan.modes``). The selection equals every plan's ``eta = 0`` column (to
rounding: the same band, factored in another batch), and a plan of some modes equals those rows of
the plan of all (tests).

Both are kept in the model's memo (:meth:`~tlfsd_torch.tlfsd.problem.Problem.cached`) by
constraint indices (and chosen modes), under the settings they were built with: a changed
setting or a refit can never meet a stale plan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..errors import IndefiniteObjectiveError
from ..quadratic.constraints import Constraints, ConstraintTreatment
from ..quadratic.solver import BandedCholesky, banded_cholesky
from .budget import BudgetMetric, budget_metric, eta_grid
from .certificate import critical_eta
from .problem import Problem
from .terms import Terms, build_terms, penalty_reference

__all__ = ["Plan", "Selection", "build_selection", "build_plan", "model_terms", "treatment_of", "check_factor"]


@dataclass(frozen=True)
class Plan:
    """Factorisations of ``C`` candidates at every failure weight ``G`` of their grid.

    Attributes
    ----------
    terms : Terms
        The bands (``A, a, F, f``, lambdas, ``w``) of the candidates.
    eta_critical : Tensor
        ``(C,)`` certified ``eta*`` (``inf`` without a failed term).
    etas : Tensor
        ``(C, G)`` failure weights.
    H : Tensor
        ``(C, G, T, p+1, n, n)`` Hessian bands ``A - eta F`` before the constraint treatment.
    factor : BandedCholesky
        Of the treated ``H``, batch ``(C, G)``.
    basis0, basisK : Tensor or None
        ``(C, G, T, n)`` solution at zero values and ``(C, G, T, n, k n)`` its change per value
        (``None`` for failed-only plans, solved per problem).
    metric : BudgetMetric or None
        The divergence budget's metric in that basis (models with successful demos).
    modes : Tensor or None
        ``(C,)`` long, increasing: the successful mode of every candidate (``None`` for failed-only
        plans, whose candidates are the problems).
    """

    terms: Terms
    eta_critical: Tensor
    etas: Tensor
    H: Tensor
    factor: BandedCholesky
    basis0: Tensor | None = None
    basisK: Tensor | None = None
    metric: BudgetMetric | None = None
    modes: Tensor | None = None


@dataclass(frozen=True)
class Selection:
    """Every successful mode's solution at ``eta = 0``, affine in the constraint values.

    Attributes
    ----------
    basis0 : Tensor
        ``(C, T, n)`` at zero values.
    basisK : Tensor
        ``(C, T, n, k n)`` its change per value.
    """

    basis0: Tensor
    basisK: Tensor


def model_terms(problem: Problem) -> Terms:
    """The bands of every successful mode under ``problem``'s settings (kept in the memo)."""
    return problem.cached(("terms",), lambda: build_terms(problem))


def _select_terms(terms: Terms, idx: Tensor) -> Terms:
    """The bands of candidates ``idx (C',)``."""
    rows = idx.tolist()
    return Terms(terms.A[idx], terms.a[idx], terms.F[idx], terms.f[idx], tuple(terms.lams[i] for i in rows),
                 terms.w[idx])


def _unit_values(cons: Constraints, problem: Problem) -> Constraints:
    """The ``1 + k n`` unit value sets: zero, then each value coordinate set to one."""
    k, n = cons.index.numel(), problem.n
    unit = torch.zeros(1 + k * n, k * n, dtype=problem.dtype, device=problem.device)
    unit[1:] = torch.eye(k * n, dtype=problem.dtype, device=problem.device)
    return Constraints(cons.index, unit.reshape(1 + k * n, k, n), True)


def build_selection(problem: Problem, cons: Constraints) -> Selection:
    """Every mode's ``eta = 0`` solution basis (:class:`Selection`; what the mode choice reads)."""
    terms = model_terms(problem)
    treatment = treatment_of(problem, terms)
    factor = banded_cholesky(treatment.matrix(terms.A, cons))
    check_factor(factor, torch.full((terms.A.shape[0],), math.inf, dtype=problem.dtype, device=problem.device),
                 problem.config)
    Z = factor.solve(treatment.rhs(terms.A, terms.a, _unit_values(cons, problem)))  # (C, T, n, 1 + k n)
    return Selection(Z[..., 0], Z[..., 1:] - Z[..., :1])


def treatment_of(problem: Problem, terms: Terms | None = None) -> ConstraintTreatment:
    """The constraint treatment of ``problem`` (the penalty weight is kept in the memo).

    ``terms``: the config's own bands, to derive the penalty reference from without building them.
    """
    cfg = problem.config
    if cfg.constraint_mode == "exact":
        return ConstraintTreatment("exact")
    ref = problem.cached(("penalty_reference",), lambda: float(penalty_reference(problem, terms)))
    return ConstraintTreatment("penalty", cfg.penalty * ref)


def check_factor(factor: BandedCholesky, eta_critical: Tensor, config: TLFSDConfig) -> None:
    """Raise :class:`IndefiniteObjectiveError` where a factorisation failed (strict: naming ``eta*``)."""
    if bool(factor.ok.all()):
        return
    ec = float(eta_critical.min())
    if config.strict:
        eta = float(config.eta_limit)
        raise IndefiniteObjectiveError(
            f"the TLFSD objective has no minimum at eta={eta:g}: its Hessian is indefinite for "
            f"any eta above eta*={ec:.6g}. Use eta < {ec:.6g} (e.g. TLFSD(strict=True, eta={0.9 * ec:.4g})), "
            "or strict=False to let the model choose a bounded failure weight.",
            eta=eta, eta_critical=ec,
        )
    # cannot happen below eta*, but never hand out an unbounded solve
    raise IndefiniteObjectiveError("internal: a failure weight below eta* did not factor", eta_critical=ec)


def _affine_basis(problem: Problem, plan: Plan, cons: Constraints, treatment: ConstraintTreatment) -> dict:
    """``basis0``, ``basisK`` and the budget's metric in that basis (module docstring)."""
    vals = _unit_values(cons, problem)
    tm = plan.terms
    h = tm.a[:, None] - plan.etas[..., None, None] * tm.f[:, None]  # (C, G, T, n)
    Z = plan.factor.solve(treatment.rhs(plan.H, h, vals))  # (C, G, T, n, 1 + k n)
    basis0, basisK = Z[..., 0], Z[..., 1:] - Z[..., :1]
    metric = budget_metric(problem.config, tm.A, basis0, basisK, problem.modes[0]) if problem.modes else None
    return {"basis0": basis0, "basisK": basisK, "metric": metric}


def build_plan(problem: Problem, cons: Constraints, ref_line: Tensor | None = None,
               modes: Tensor | None = None) -> Plan:
    """The plan of ``cons``'s indices under ``problem``'s settings (module docstring); not kept
    (:func:`~tlfsd_torch.tlfsd.solve.plan_for` keeps it).

    Parameters
    ----------
    problem : Problem
    cons : Constraints
    ref_line : Tensor, optional
        ``(R, T, n)`` reference lines of a failed-only model (then the candidates are the problems
        and no affine basis is built).
    modes : Tensor, optional
        ``(C,)`` long, increasing: the successful modes to plan (default: all of them).
    """
    if ref_line is None:
        full = model_terms(problem)
        treatment = treatment_of(problem, full)
        modes = torch.arange(full.A.shape[0], device=problem.device) if modes is None else modes
        terms = full if modes.numel() == full.A.shape[0] else _select_terms(full, modes)
    else:
        terms = build_terms(problem, ref_line)
        treatment = treatment_of(problem, terms)
    C = terms.A.shape[0]
    dt, dev = problem.dtype, problem.device
    if problem.failed is None:
        eta_c = torch.full((C,), math.inf, dtype=dt, device=dev)
        etas = torch.zeros(C, 1, dtype=dt, device=dev)
    else:
        eta_c = critical_eta(terms.A, terms.F, cons, treatment)
        etas = eta_grid(eta_c, problem.config, has_successful=bool(problem.modes))
    H = terms.A[:, None] - etas[..., None, None, None, None] * terms.F[:, None]
    factor = banded_cholesky(treatment.matrix(H, cons))
    check_factor(factor, eta_c, problem.config)
    plan = Plan(terms=terms, eta_critical=eta_c, etas=etas, H=H, factor=factor)
    if ref_line is not None:
        return plan
    return Plan(terms=terms, eta_critical=eta_c, etas=etas, H=H, factor=factor, modes=modes,
                **_affine_basis(problem, plan, cons, treatment))
