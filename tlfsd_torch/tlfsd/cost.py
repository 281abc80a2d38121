"""The TLFSD cost ``J(X)`` evaluated directly (stencils applied to ``X``), differentiable in ``X``.

``J = sum_t (x_t - m_s)^T P_s (x_t - m_s) - eta sum_t w_t (x_t - m_f)^T P_f (x_t - m_f)
+ (lambda / 2) sum_t |x_t - x_{t-1}|^2`` (+ the penalty terms in ``"penalty"`` mode); with several
coordinates, the first two terms are summed over them with weights ``alpha_k / sum(alpha)``,
``x`` replaced by ``M_k X`` and ``w_t`` by its value in that coordinate. A reproduction minimises
exactly this (the assembled bands of :mod:`~tlfsd_torch.tlfsd.terms` are its Hessian).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..quadratic.constraints import Constraints
from ..quadratic.objective import quadratic_value
from .plan import treatment_of
from .problem import Problem
from .solve import reference_line
from .terms import coordinate_weight, elastic_weight, failed_weight, weight_sum, weights_in_force

__all__ = ["objective_value"]


def objective_value(problem: Problem, X: Tensor, cons: Constraints, eta: float, mode: int) -> Tensor:
    """``J(X)`` for ``X (..., T, n)`` at failure weight ``eta`` and successful mode ``mode``; ``(...)``.

    ``cons``: single (unbatched) constraints (the penalty terms, and the reference line of a
    failed-only model).
    """
    cfg, enc = problem.config, problem.state.encodings
    J = 0.5 * elastic_weight(problem, mode) * (torch.diff(X, dim=-2) ** 2).sum(dim=(-1, -2))
    alpha = weights_in_force(problem)
    norm = weight_sum(cfg, alpha)
    for coord in cfg.coordinates:
        wk = coordinate_weight(cfg, coord, alpha) / norm
        st = problem.stencil(coord)
        if problem.modes:
            e = enc.successful[coord][mode]
            J = J + wk * quadratic_value(st, e.precision, e.mean, X)
            w = failed_weight(problem, mode, coordinate=coord) if problem.failed is not None else None
        else:
            w = failed_weight(problem, None, reference_line(cons, problem.state.t), coordinate=coord)[0]
        if problem.failed is not None and eta:
            fe = enc.failed[coord]
            J = J - eta * wk * quadratic_value(st, fe.precision, fe.mean, X, w)
    if cfg.constraint_mode == "penalty" and cons.index.numel():
        weight = treatment_of(problem).weight
        J = J + weight * ((X[..., cons.index, :] - cons.value[0]) ** 2).sum(dim=(-1, -2))
    return J
