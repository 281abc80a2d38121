"""The Gaussian over trajectories that the TLFSD objective defines: samples, mean and covariance.

Where the objective is positive definite (always, unless ``strict=True`` raised),
``J(X) = X^T Q X - 2 q^T X + c`` with ``Q`` the Hessian a reproduction factors (at the failure
weight ``eta`` and mode it chose for these constraints). With ``"exact"`` constraints the pinned
points are eliminated: they equal their constraint values in every sample, and the free points
``X_f`` follow

    ``X_f ~ N(X*_f, Q_ff^{-1})``,  density ``∝ exp(-J(X) / 2)``,

where ``X*`` is the reproduction (the mean and mode) and ``Q_ff`` is ``Q`` restricted to the free
points. With ``"penalty"`` constraints no point is pinned and the whole trajectory follows
``N(X*, Q^{-1})`` (``Q`` including the penalty). A draw is ``X = X* + U^{-1} z`` with
``z ~ N(0, I)`` and ``Q_elim = U^T U`` the plan's banded factor (one banded triangular solve for
all samples); the pinned rows of ``U^{-1} z`` are set to zero, which is exact because they are
decoupled identity blocks of ``Q_elim``.

The clearance from the failed set (:mod:`~tlfsd_torch.clearance.hazard`) is not part of this
Gaussian: ``X*`` is the quadratic's minimiser, which equals :meth:`TLFSD.reproduce` wherever the
clearance is not active (always with ``failure="weight"``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InputError
from ..quadratic.constraints import Constraints
from ..quadratic.solver import band_to_dense
from .plan import treatment_of
from .problem import Problem
from .solve import Solution, solve

__all__ = ["solved", "sample", "trajectory_distribution"]


def solved(problem: Problem, cons: Constraints) -> Solution:
    """The solution whose distribution is drawn from; raises where it is not finite."""
    sol = solve(problem, cons)
    if not torch.isfinite(sol.X).all():
        raise FloatingPointError("non-finite reproduction; please report this with your data")
    return sol


def sample(problem: Problem, cons: Constraints, n_samples: int, generator: torch.Generator | None
           ) -> tuple[Tensor, Solution]:
    """``n_samples`` draws per problem, ``(R, n_samples, T, n)``, and the solution (module docstring)."""
    if not isinstance(n_samples, int) or n_samples < 1:
        raise InputError(f"n_samples must be a positive int, got {n_samples!r}")
    sol = solved(problem, cons)
    R, T, n = sol.X.shape
    fac = sol.plan.factor.select(sol.flat)
    z = torch.randn(R, T, n, n_samples, generator=generator, dtype=problem.dtype, device=problem.device)
    Y = fac.solve_sqrt_t(z, columns=True).permute(0, 3, 1, 2)  # (R, S, T, n)
    X = sol.X[:, None] + Y
    cons = sol.cons
    if problem.config.constraint_mode == "exact" and cons.index.numel():
        X[:, :, cons.index] = cons.value[:, None]
    if not torch.isfinite(X).all():
        raise FloatingPointError("non-finite sample; please report this with your data")
    return X, sol


def trajectory_distribution(problem: Problem, cons: Constraints) -> tuple[Tensor, Tensor, Solution]:
    """Mean ``(R, T, n)``, dense covariance ``(R, T n, T n)`` (point-major; zero rows and columns at
    pinned points of ``"exact"`` constraints) and the solution (module docstring)."""
    sol = solved(problem, cons)
    R, T, n = sol.X.shape
    plan = sol.plan
    C, G = plan.etas.shape
    H = plan.H.reshape(C * G, *plan.H.shape[2:])[sol.flat]
    Q = band_to_dense(treatment_of(problem).matrix(H, cons))
    cov = torch.linalg.inv(Q)
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    if problem.config.constraint_mode == "exact" and cons.index.numel():
        pinned = torch.zeros(T, n, dtype=torch.bool, device=problem.device)
        pinned[cons.index] = True
        pinned = pinned.reshape(-1)
        cov[:, pinned] = 0.0
        cov[:, :, pinned] = 0.0
    return sol.X, cov, sol
