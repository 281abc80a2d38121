"""The reproduction as a differentiable function of ``alpha``, ``smoothness`` and ``failure_strength``.

The discrete choices (the mode, and the divergence-budget fraction of ``eta*`` when no
``failure_strength`` is given) are made exactly as a plain reproduction makes them, on detached
values (:func:`~tlfsd_torch.tlfsd.solve.solve` with the overrides); the solution is then
recomputed with autograd: the bands, ``eta*`` (its differentiable twin,
:func:`~tlfsd_torch.tlfsd.certificate.critical_eta_smooth`), the factorisation and the banded
solves. The result is differentiable in the constraint values as well.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..config import check_weights
from ..errors import IndefiniteObjectiveError, InputError
from ..quadratic.solver import banded_cholesky
from .certificate import critical_eta_smooth
from .plan import treatment_of
from .problem import Problem
from .solve import Solution, parse, reference_line, solve
from .terms import build_terms

__all__ = ["Overrides", "reproduce_direct"]


def _detach(v: Any) -> Any:
    return v.detach() if isinstance(v, Tensor) else v


@dataclass(frozen=True)
class Overrides:
    """Settings given to one reproduction instead of the model's (tensors may require grad).

    Attributes
    ----------
    alpha : Tensor or None
        ``(len(coordinates),)`` coordinate weights.
    smoothness : float or Tensor or None
        ``()``, positive.
    failure_strength : float or Tensor or None
        ``()``, in ``[0, 1)``.
    """

    alpha: Tensor | None = None
    smoothness: Any = None
    failure_strength: Any = None

    @classmethod
    def checked(cls, problem: Problem, alpha: Any = None, smoothness: Any = None,
                failure_strength: Any = None) -> Overrides:
        """Validated overrides (``alpha`` as a tensor of the problem's dtype); :class:`InputError` else."""
        cfg = problem.config
        if alpha is not None:
            if not isinstance(alpha, Tensor):
                alpha = torch.as_tensor(alpha, dtype=problem.dtype, device=problem.device)
            if alpha.ndim != 1:
                raise InputError(f"alpha must be a 1-D tensor of {len(cfg.coordinates)} weights, got shape "
                                 f"{tuple(alpha.shape)}")
            check_weights(alpha, cfg.coordinates)
        if smoothness is not None and not float(_detach(smoothness)) > 0:
            raise InputError(f"smoothness must be positive, got {float(_detach(smoothness))}")
        if failure_strength is not None and not 0.0 <= float(_detach(failure_strength)) < 1.0:
            raise InputError(f"failure_strength must be in [0, 1), got {float(_detach(failure_strength))}")
        return cls(alpha, smoothness, failure_strength)

    @property
    def given(self) -> bool:
        return any(v is not None for v in (self.alpha, self.smoothness, self.failure_strength))

    def detached(self) -> dict[str, Any]:
        """The given overrides, detached, as keywords of :func:`~tlfsd_torch.tlfsd.plan.build_plan`."""
        items = (("alpha", self.alpha), ("smoothness", self.smoothness), ("failure_strength", self.failure_strength))
        return {k: _detach(v) for k, v in items if v is not None}


def _failure_weight(problem: Problem, sol: Solution, eta_c: Tensor, ov: Overrides) -> Tensor:
    """``(R,)`` the differentiable failure weight: the chosen fraction of the differentiable ``eta*``."""
    cfg = problem.config
    eta_c0 = sol.eta_critical
    R = eta_c0.shape[0]
    if cfg.strict:
        return torch.full((R,), float(cfg.eta_limit), dtype=problem.dtype, device=problem.device)
    finite = torch.isfinite(eta_c0)
    if ov.failure_strength is not None:
        frac = torch.as_tensor(ov.failure_strength, dtype=problem.dtype, device=problem.device).expand(R)
    else:
        frac = torch.where(finite & (eta_c0 > 0), sol.eta / eta_c0, torch.zeros_like(eta_c0))
    eta = torch.where(finite, frac * torch.where(finite, eta_c, torch.zeros_like(eta_c)), torch.zeros_like(eta_c))
    if cfg.eta_limit is not None:
        eta = eta.clamp(max=float(cfg.eta_limit))
    return eta


def reproduce_direct(problem: Problem, constraints: Any, ov: Overrides) -> Solution:
    """The reproduction with overrides, differentiable in them (module docstring).

    Returns a :class:`~tlfsd_torch.tlfsd.solve.Solution` whose ``X (R, T, n)``, ``eta (R,)`` and
    ``eta_critical (R,)`` carry the autograd graph (its ``plan`` is the detached one that chose).
    """
    with torch.no_grad():
        chosen = solve(problem, constraints, ov.detached())
    # parsed again outside no_grad: the values keep their graph
    cons = parse(problem, constraints)
    R = cons.value.shape[0]
    ref_line = reference_line(cons, problem.state.t) if not problem.modes else None
    pidx = chosen.candidate
    terms = build_terms(problem, ref_line, alpha=ov.alpha, smoothness=ov.smoothness)
    A, a, F, f = terms.A[pidx], terms.a[pidx], terms.F[pidx], terms.f[pidx]
    treatment = treatment_of(problem)
    eta_c0 = chosen.eta_critical
    if problem.config.strict:
        eta_c = eta_c0
    else:
        eta_c = torch.where(torch.isfinite(eta_c0), critical_eta_smooth(A, F, cons, treatment, eta_c0), eta_c0)
    eta = _failure_weight(problem, chosen, eta_c, ov)
    H = A - eta[:, None, None, None, None] * F
    h = a - eta[:, None, None] * f
    band = treatment.matrix(H, cons)
    factor = banded_cholesky(band)
    if not bool(factor.ok.all()):
        raise IndefiniteObjectiveError("internal: the differentiable solve did not factor below eta*",
                                       eta_critical=float(eta_c0.min()))
    ar = torch.arange(R, device=problem.device)
    X = factor.solve(treatment.rhs(H, h, cons)[ar, :, :, ar])  # problem r with its own values
    return Solution(cons, chosen.plan, X, chosen.mode, chosen.grid, pidx, eta, eta_c, band)
