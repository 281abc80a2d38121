"""One reproduction: take (or build) the plan, choose mode and weight, solve.

The constraints arrive parsed (:func:`parse`, once, at the facade), as
:class:`~tlfsd_torch.quadratic.constraints.Constraints`.

1. the mode: each mode's success-only solution (``eta = 0``, the selection of the constraint
   indices, :func:`~tlfsd_torch.tlfsd.plan.build_selection`), farthest from the hazard
   (:func:`~tlfsd_torch.tlfsd.modes.select_mode`);
2. the plan of the chosen modes (:mod:`~tlfsd_torch.tlfsd.plan`; both kept in the memo);
3. the failure weight within that mode: the divergence budget over the eta grid
   (:func:`~tlfsd_torch.tlfsd.budget.budget_choice`);
4. the solution, affine in the constraint values (a matrix product with the plan's basis).

A model fitted on failed demos only has no successful mode: each problem then has its own
reference line (the straight line between its first and last constraint), its own candidate in
the plan and its own banded solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..errors import ConstraintError
from ..quadratic.constraints import Constraints, parse_constraints
from .budget import affine, budget_choice
from .modes import demo_cover, select_mode
from .plan import Plan, Selection, build_plan, build_selection, treatment_of
from .problem import Problem

__all__ = ["Solution", "reference_line", "parse", "selection_for", "plan_for", "solve", "reproduction_info"]


@dataclass(frozen=True)
class Solution:
    """``R`` solved problems.

    Attributes
    ----------
    cons : Constraints
    plan : Plan
    X : Tensor
        ``(R, T, n)`` reproductions, data units.
    mode : Tensor
        ``(R,)`` long: the successful mode of every problem (0 for failed-only models).
    grid : Tensor
        ``(R,)`` long: the index into that mode's eta grid.
    candidate : Tensor
        ``(R,)`` long: the plan's candidate of every problem (the position of its mode in
        ``plan.modes``, or for failed-only models the problem itself).
    eta, eta_critical : Tensor
        ``(R,)`` the failure weight used and ``eta*``.
    band : Tensor, optional
        ``(R, T, p+1, n, n)`` the treated Hessian band of every problem, set where it carries an
        autograd graph (differentiable overrides); else the plan's is used.
    """

    cons: Constraints
    plan: Plan
    X: Tensor
    mode: Tensor
    grid: Tensor
    candidate: Tensor
    eta: Tensor
    eta_critical: Tensor
    band: Tensor | None = None

    @property
    def flat(self) -> Tensor:
        """``(R,)`` index of every problem's factor in the plan's flattened ``(C G)`` batch."""
        return self.candidate * self.plan.etas.shape[1] + self.grid


def reference_line(cons: Constraints, t: Tensor) -> Tensor:
    """Straight line between the first and last constraint, ``(R, T, n)`` (failed-only models)."""
    first, last = cons.value[:, 0], cons.value[:, -1]
    s = t[None, :, None]
    return first[:, None] * (1 - s) + last[:, None] * s


def parse(problem: Problem, constraints: Any) -> Constraints:
    """Validated constraints of ``problem``'s resolution, dimension, dtype and device."""
    return parse_constraints(constraints, problem.T, problem.n, dtype=problem.dtype, device=problem.device)


def selection_for(problem: Problem, cons: Constraints) -> Selection:
    """Every mode's ``eta = 0`` basis for ``cons``'s indices (kept in the memo)."""
    return problem.cached((cons.key, "selection"), lambda: build_selection(problem, cons))


def plan_for(problem: Problem, cons: Constraints, modes: Tensor | None = None) -> tuple[Plan, Tensor | None]:
    """The plan of ``cons`` (of successful ``modes (C,)``, increasing; default all) and the
    reference lines (failed-only models, else ``None``).

    Plans are kept in the memo under the problem's settings and modes; failed-only plans (which
    depend on the values through the reference lines) are built for every call.
    """
    if problem.modes:
        if modes is None:
            modes = torch.arange(len(problem.modes), device=problem.device)
        key = (cons.key, "plan", tuple(modes.tolist()))
        return problem.cached(key, lambda: build_plan(problem, cons, modes=modes)), None
    if cons.index.numel() == 0:
        raise ConstraintError("a model fitted on failed demos only needs at least one constraint, "
                              "e.g. {0: start, -1: goal}")
    ref_line = reference_line(cons, problem.state.t)
    return build_plan(problem, cons, ref_line), ref_line


def solve(problem: Problem, cons: Constraints) -> Solution:
    """Reproduce under ``cons`` (module docstring): a :class:`Solution` of ``R`` problems."""
    R = cons.value.shape[0]
    ar = torch.arange(R, device=problem.device)
    zeros = torch.zeros(R, dtype=torch.long, device=problem.device)
    if not problem.modes:
        plan, ref_line = plan_for(problem, cons)
        # failed-only: candidate r is the problem of constraint set r (its own reference line)
        tm = plan.terms
        h = tm.a[:, None] - plan.etas[..., None, None] * tm.f[:, None]  # (C, G, T, n)
        rhs = treatment_of(problem).rhs(plan.H, h, cons)  # (C, G, T, n, R)
        X = plan.factor.solve(rhs[ar, :, :, :, ar])[:, 0]  # (R, T, n)
        mode, grid, cand = zeros, zeros, ar
    else:
        cv = cons.value.reshape(R, -1)  # (R, k n)
        # the demos the mode test compares with: a bounded cover, once per fitted state
        cover = problem.cached("demo_cover", lambda: demo_cover(problem.state.successful), per_config=False)
        failed_cover = problem.cached("failed_cover", lambda: demo_cover(problem.state.failed), per_config=False)
        sel = selection_for(problem, cons)
        mode = select_mode(sel.basis0, sel.basisK, cv, problem.state.hazard,
                           problem.state.encodings.mode_size, cover, failed_cover)
        # only the chosen modes need eta*, the grid and its basis (the plan's candidates)
        chosen = torch.unique(mode)
        plan, _ = plan_for(problem, cons, chosen)
        cand = torch.searchsorted(chosen, mode)
        grid = budget_choice(plan.metric, plan.etas.shape[1], cand, cv, problem.config, problem.state.tube2,
                             problem.T)
        X = affine(plan.basis0, plan.basisK, cand, grid, cv)
    return Solution(cons, plan, X, mode, grid, cand, plan.etas[cand, grid], plan.eta_critical[cand])


def reproduction_info(problem: Problem, sol: Solution, time_s: float) -> dict[str, Any]:
    """The ``info`` dict of ``TLFSD.reproduce(return_info=True)`` (see there for its keys)."""
    cons, enc = sol.cons, problem.state.encodings
    R = cons.value.shape[0]
    Xb = sol.X
    err = (Xb[:, cons.index] - cons.value).norm(dim=-1).amax(-1) if cons.index.numel() else Xb.new_zeros(R)
    lams = torch.tensor(sol.plan.terms.lams, dtype=problem.dtype, device=problem.device)[sol.candidate]
    eta, ec = sol.eta, sol.eta_critical
    modes = sol.mode.tolist()

    def out(v):
        return v if cons.batched else v[0]

    members = [enc.modes[c].members if enc.modes else () for c in modes]
    fe = problem.failed
    return {
        "eta": out(eta),
        "eta_critical": out(ec),
        "failure_strength": out(torch.where(torch.isfinite(ec) & (ec > 0), eta / ec, torch.zeros_like(eta))),
        "smoothness": out(lams),
        "mode": out(sol.mode),
        "mode_members": members if cons.batched else members[0],
        "failed_weight": out(sol.plan.terms.w[sol.candidate]),
        # the exact terms of the solved objective (see TLFSD.objective), for cross-checks
        "successful_mean": out(torch.stack([enc.modes[c].mean for c in modes])) if enc.modes else None,
        "successful_cov": out(torch.stack([enc.modes[c].cov for c in modes])) if enc.modes else None,
        "failed_mean": fe.mean if fe is not None else None,
        "failed_cov": fe.cov if fe is not None else None,
        "constraint_error": out(err),
        "positive_definite": True,
        "constraint_mode": problem.config.constraint_mode,
        "time_s": time_s,
    }
