"""Plans: what a reproduction needs that depends on the constraint *indices* but not their values.

A :class:`Plan` holds, for every candidate (mode) and every failure weight of its grid, the
bands, ``eta*``, the treated Hessian ``H`` and its banded factor. Since the solution is affine in
the constraint values, ``X(c) = X(0) + sum_j (X(e_j) - X(0)) c_j``, the plan also solves once for
the ``1 + k n`` unit value sets (``basis0``, ``basisK``): every later reproduction, for any number
of start points, is then a small matrix product. The budget's metrics are precomputed in the same
basis: ``trust`` (the trust region's quadratic in the values) or ``white0``/``whiteK`` (the
solution whitened by the tube's metric).

:class:`PlanCache` keeps the plans of one fitted state under one config, by constraint indices:
its key is ``(state, config, indices)``, so a changed setting or a refit can never meet a stale
plan.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from ..errors import IndefiniteObjectiveError
from ..quadratic.constraints import Constraints, ConstraintTreatment
from ..quadratic.solver import BandedCholesky, band_matvec, banded_cholesky
from .budget import eta_grid
from .certificate import critical_eta
from .terms import Terms, build_terms, penalty_reference

if TYPE_CHECKING:
    from ..config import TLFSDConfig
    from .problem import Problem
    from .state import FittedState

__all__ = ["Plan", "PlanCache", "build_plan", "treatment_of", "check_factor"]


@dataclass(frozen=True)
class Plan:
    """Factorisations of every candidate ``C`` at every failure weight ``G`` of its grid.

    Attributes
    ----------
    terms : Terms
        The bands (``A, a, F, f``, lambdas, ``w``).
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
    trust : Tensor or None
        ``(C, G, 1 + k n, 1 + k n)``: ``D(c) = [1 c]^T trust [1 c]`` (``budget="trust"``).
    white0, whiteK : Tensor or None
        ``(C, G, T, n)``, ``(C, G, T, n, k n)``: ``L_t^T (x_t - m_t)`` affine in the values
        (``budget="tube"``).
    """

    terms: Terms
    eta_critical: Tensor
    etas: Tensor
    H: Tensor
    factor: BandedCholesky
    basis0: Tensor | None = None
    basisK: Tensor | None = None
    trust: Tensor | None = None
    white0: Tensor | None = None
    whiteK: Tensor | None = None


class PlanCache:
    """Plans (and other derived values) of one fitted state under one config.

    :meth:`get` keys on ``(state, config, key)``: the state by identity, the config by value
    (:class:`~tlfsd_torch.config.TLFSDConfig` is frozen and hashable), ``key`` by value (the
    constraint indices). A lookup under another state or config first drops every entry, so the
    cache holds one setting's plans at a time.
    """

    def __init__(self) -> None:
        self._scope: tuple[Any, Any] | None = None
        self._entries: dict[Hashable, Any] = {}

    def get(self, state: FittedState, config: TLFSDConfig, key: Hashable, build: Callable[[], Any]) -> Any:
        """The entry of ``key`` under ``(state, config)``, built by ``build()`` when absent."""
        if self._scope is None or self._scope[0] is not state or self._scope[1] != config:
            self._scope, self._entries = (state, config), {}
        if key not in self._entries:
            self._entries[key] = build()
        return self._entries[key]

    def clear(self) -> None:
        self._scope, self._entries = None, {}

    def __len__(self) -> int:
        return len(self._entries)


def treatment_of(problem: Problem, terms: Terms | None = None) -> ConstraintTreatment:
    """The constraint treatment of ``problem`` (the penalty weight is cached per state and config).

    ``terms``: the config's own bands, to derive the penalty reference from without building them.
    """
    cfg = problem.config
    if cfg.constraint_mode == "exact":
        return ConstraintTreatment("exact")
    ref = problem.cache.get(problem.state, cfg, ("penalty_reference",), lambda: penalty_reference(problem, terms))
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
    k, n = cons.index.numel(), problem.n
    dt, dev = problem.dtype, problem.device
    unit = torch.zeros(1 + k * n, k * n, dtype=dt, device=dev)
    unit[1:] = torch.eye(k * n, dtype=dt, device=dev)
    vals = Constraints(cons.index, unit.reshape(1 + k * n, k, n), True)
    tm = plan.terms
    h = tm.a[:, None] - plan.etas[..., None, None] * tm.f[:, None]  # (C, G, T, n)
    Z = plan.factor.solve(treatment.rhs(plan.H, h, vals))  # (C, G, T, n, 1 + k n)
    out = {"basis0": Z[..., 0], "basisK": Z[..., 1:] - Z[..., :1]}
    if problem.config.budget == "trust" and problem.modes:
        # D(c) = (X - X0)^T A (X - X0) with X - X0 = U + V c is a quadratic in the values:
        # a + 2 b^T c + c^T M c, so the trust region costs nothing per reproduction.
        U = out["basis0"] - out["basis0"][:, :1]
        V = out["basisK"] - out["basisK"][:, :1]
        W = torch.cat([U[..., None], V], -1)  # (C, G, T, n, 1 + k n)
        AW = band_matvec(tm.A[:, None], W)
        Q = torch.einsum("cgtia,cgtib->cgab", W, AW)  # (C, G, 1 + k n, 1 + k n)
        out["trust"] = 0.5 * (Q + Q.transpose(-1, -2))
    if problem.config.budget == "tube" and problem.modes:
        # whitened by the tube metric (P = L L^T): maha_t = |L_t^T (x_t - m_t)|^2 = |w0 + W c|^2
        e = problem.modes[0]
        Lt = torch.linalg.cholesky(e.precision).transpose(-1, -2)  # (T, n, n)
        out["white0"] = (Lt @ (out["basis0"] - e.mean)[..., None])[..., 0]
        out["whiteK"] = Lt @ out["basisK"]
    return out


def build_plan(problem: Problem, cons: Constraints, ref_line: Tensor | None = None, *, alpha: Any = None,
               smoothness: Any = None, failure_strength: float | None = None) -> Plan:
    """The plan of ``cons``'s indices (module docstring); uncached (see :class:`PlanCache`).

    Parameters
    ----------
    problem : Problem
    cons : Constraints
    ref_line : Tensor, optional
        ``(R, T, n)`` reference lines of a failed-only model (then the candidates are the problems
        and no affine basis is built).
    alpha, smoothness, failure_strength : optional
        Detached overrides of the config's settings.
    """
    own = alpha is None and smoothness is None
    terms = build_terms(problem, ref_line, alpha=alpha, smoothness=smoothness)
    treatment = treatment_of(problem, terms if own else None)
    C = terms.A.shape[0]
    dt, dev = problem.dtype, problem.device
    if problem.failed is None:
        eta_c = torch.full((C,), math.inf, dtype=dt, device=dev)
        etas = torch.zeros(C, 1, dtype=dt, device=dev)
    else:
        eta_c = critical_eta(terms.A, terms.F, cons, treatment)
        fs = problem.config.failure_strength if failure_strength is None else failure_strength
        etas = eta_grid(eta_c, problem.config, has_successful=bool(problem.modes), failure_strength=fs)
    H = terms.A[:, None] - etas[..., None, None, None, None] * terms.F[:, None]
    factor = banded_cholesky(treatment.matrix(H, cons))
    check_factor(factor, eta_c, problem.config)
    plan = Plan(terms=terms, eta_critical=eta_c, etas=etas, H=H, factor=factor)
    if ref_line is not None:
        return plan
    return Plan(terms=terms, eta_critical=eta_c, etas=etas, H=H, factor=factor,
                **_affine_basis(problem, plan, cons, treatment))
