"""tlfsd_torch.clearance.contact: contact Newton vs the general solver, scipy, its certificate, batching."""

import numpy as np
import pytest
import torch
from test_active_set import first_order, slsqp, toy

from tlfsd_torch import TLFSD
from tlfsd_torch.clearance.active_set import (
    BandedInverse,
    ClearanceRows,
    DenseInverse,
    certificate,
    implicit_step,
    solve_clearance_qp,
)
from tlfsd_torch.clearance.contact import applies, solve_contacts
from tlfsd_torch.clearance.hazard import clearance_rows, violation
from tlfsd_torch.errors import InputError
from tlfsd_torch.quadratic.solver import banded_cholesky
from tlfsd_torch.tasks.rescue import make_rescue_task
from tlfsd_torch.tlfsd.plan import treatment_of
from tlfsd_torch.tlfsd.solve import parse, solve

D = torch.float64


def rescue_problem(seed: int, n: int):
    """The default model's own reproduction of a rescue task and its clearance rows, ``None`` if clear."""
    task = make_rescue_task(np.random.default_rng(seed), n, seed=seed)
    model = TLFSD().fit(task.successful, task.failed)
    problem = model.problem()
    with torch.no_grad():
        sol = solve(problem, parse(problem, task.constraints))
        rows = clearance_rows(problem, sol)
        if not bool(violation(rows, sol.X)[0] > 1e-12):
            return None
        H = sol.plan.H[sol.candidate[:1], sol.grid[:1]]
        Hb = treatment_of(problem).matrix(H, sol.cons)
    return sol.X, Hb, rows


@pytest.fixture(scope="module")
def rescue():
    out = [rescue_problem(300 + k, 2 + k % 2) for k in range(8)]
    return [p for p in out if p is not None]


def test_matches_the_general_solver_on_rescue_tasks(rescue):
    assert len(rescue) >= 5
    for x0, Hb, rows in rescue:
        assert applies(rows)
        inv = DenseInverse.from_band(Hb)
        fast = solve_contacts(x0, inv, Hb, rows)
        ref = solve_clearance_qp(x0, inv, Hb, rows, x_init=x0)
        assert bool(fast.converged.all()) and bool(fast.second_order.all())
        assert bool(ref.converged.all()) and bool(ref.second_order.all())
        assert float((fast.x - ref.x).abs().max() / rows.length[0]) < 1e-6
        assert torch.equal(fast.active, ref.active)
        torch.testing.assert_close(fast.mu, ref.mu, rtol=1e-5, atol=1e-8 * float(ref.mu.abs().max()))


def test_its_certificate_is_the_general_one(rescue):
    for x0, Hb, rows in rescue:
        inv = DenseInverse.from_band(Hb)
        fast = solve_contacts(x0, inv, Hb, rows)
        R = x0.shape[0]
        conv, res, so = certificate(fast.x, x0, inv, Hb, rows, fast.mu.reshape(R, -1), fast.active.reshape(R, -1),
                                    1e-9)
        assert torch.equal(conv, fast.converged) and torch.equal(so, fast.second_order)
        for mine, theirs in zip((fast.stationarity, fast.feasibility, fast.complementarity, fast.dual), res,
                                strict=True):
            torch.testing.assert_close(mine, theirs, rtol=1e-6, atol=1e-13)
        stat, feas, mumin, comp = first_order(fast, x0, Hb, rows)  # independent KKT residuals (band_matvec)
        h = float(torch.diagonal(Hb[0, :, 0], dim1=-2, dim2=-1).mean())
        L = float(rows.length[0])
        assert stat < 1e-8 * h * L and feas > -1e-10 * L and mumin >= 0 and comp < 1e-8 * h * L * L


def test_against_scipy_slsqp():
    for seed in range(3):
        x0, Hb, rows = toy(seed=seed)
        sol = solve_contacts(x0, DenseInverse.from_band(Hb), Hb, rows)
        assert bool(sol.converged.all()) and bool(sol.second_order.all()) and int(sol.active.sum()) >= 2
        start = sol.x[0].reshape(-1).numpy() + 1e-3 * np.random.default_rng(seed).standard_normal(sol.x[0].numel())
        assert np.abs(slsqp(x0, Hb, rows, start) - sol.x[0].reshape(-1).numpy()).max() < 1e-6


def test_a_feasible_start_is_returned_unchanged():
    x0, Hb, rows = toy(R=2, seed=2, radius=0.01)
    rows = ClearanceRows(rows.m - torch.tensor([0.0, 1.0], dtype=D), rows.r, rows.mask, rows.fallback, rows.lin_a,
                         rows.lin_b, rows.lin_mask, rows.length)  # the ball far below the path
    sol = solve_contacts(x0, DenseInverse.from_band(Hb), Hb, rows)
    assert torch.equal(sol.x, x0) and bool(sol.converged.all()) and not bool(sol.active.any())
    assert int(sol.steps.sum()) == 0


def test_unfinished_problems_are_flagged_not_certified():
    x0, Hb, rows = toy(R=3, seed=4)
    inv = DenseInverse.from_band(Hb)
    full = solve_contacts(x0, inv, Hb, rows)
    assert bool(full.converged.all()) and int(full.active.sum(-1).amax()) >= 2  # needs a contact set change
    short = solve_contacts(x0, inv, Hb, rows, max_changes=1)
    assert not bool(short.converged.any())
    one_step = solve_contacts(x0, inv, Hb, rows, newton_steps=1)
    assert not bool(one_step.converged.any())


def test_implicit_step_gives_its_gradients():
    x0, Hb, rows = toy(seed=1)
    inv = DenseInverse.from_band(Hb)
    sol = solve_contacts(x0, inv, Hb, rows)
    ref = solve_clearance_qp(x0, inv, Hb, rows)
    xg = x0.clone().requires_grad_(True)
    w = torch.randn_like(x0)
    g1 = torch.autograd.grad((implicit_step(sol, xg, inv, rows) * w).sum(), xg)[0]
    g2 = torch.autograd.grad((implicit_step(ref, xg, inv, rows) * w).sum(), xg)[0]
    torch.testing.assert_close(g1, g2, rtol=1e-6, atol=1e-9)


def test_apply_at_equals_the_scattered_product():
    x0, Hb, rows = toy(R=3, seed=6, T=15, n=3)
    T, n = x0.shape[1:]
    g = torch.Generator().manual_seed(0)
    t = torch.randint(0, T, (3, 4), generator=g)
    f = torch.randn(3, 4, n, generator=g, dtype=D)
    dense = torch.zeros(3, T, n, dtype=D).index_put((torch.arange(3)[:, None].expand_as(t), t), f, accumulate=True)
    HbR = Hb.expand(3, -1, -1, -1, -1) * torch.tensor([1.0, 2.0, 3.0], dtype=D)[:, None, None, None, None]
    for inv in (DenseInverse.from_band(Hb), DenseInverse.from_band(HbR), BandedInverse(banded_cholesky(Hb)),
                BandedInverse(banded_cholesky(HbR))):
        torch.testing.assert_close(inv.apply_at(t, f), inv.apply(dense), rtol=1e-10, atol=1e-12)


def test_rows_it_does_not_take_raise():
    x0, Hb, rows = toy(R=1, seed=0)
    two = ClearanceRows(rows.m.expand(1, 2, -1, -1), rows.r.expand(1, 2, -1), rows.mask.expand(1, 2, -1),
                        rows.fallback.expand(1, 2, -1, -1), rows.lin_a, rows.lin_b, rows.lin_mask, rows.length)
    assert not applies(two)
    with pytest.raises(InputError, match="one repeller"):
        solve_contacts(x0, DenseInverse.from_band(Hb), Hb, two)
    with pytest.raises(InputError, match="do not fit"):
        solve_contacts(x0[:, :-1], DenseInverse.from_band(Hb), Hb, rows)


def test_a_saddle_is_flagged_and_the_model_falls_back_to_the_general_solver():
    """On this hazard task one start of 1000 lands contact Newton on a KKT point that is no minimum (the
    path pushed straight out of a tiny ball next to the start); the reproduction is the general solver's."""
    from tlfsd_torch.tasks import make_task

    task = make_task("hazard", seed=3, n=3)
    model = TLFSD(n_points=100).fit(task.successful, task.failed)
    cons = task.constraints
    starts = cons[0] + 0.05 * task.scale * np.random.default_rng(0).standard_normal((1000, 3))
    many = {0: starts[[31, 351, 929]], -1: cons[-1]}
    problem = model.problem()
    with torch.no_grad():
        sol = solve(problem, parse(problem, many))
        rows = clearance_rows(problem, sol)
        assert bool((violation(rows, sol.X) > 1e-12).all())
        Hb = treatment_of(problem).matrix(sol.plan.H[sol.candidate[:1], sol.grid[:1]], sol.cons)
        inv = DenseInverse.from_band(Hb)
        fast = solve_contacts(sol.X, inv, Hb, rows)
        ref = solve_clearance_qp(sol.X, inv, Hb, rows, x_init=sol.X)
    assert bool(fast.converged.all()) and fast.second_order.tolist() == [True, False, True]
    assert bool(ref.converged.all()) and bool(ref.second_order.all())
    X, info = model.reproduce(many, return_info=True)
    assert bool(info["clearance"]["certified"].all())
    torch.testing.assert_close(X.detach(), ref.x, rtol=0, atol=1e-9 * float(rows.length.max()))


def test_working_set_is_a_stable_sorts_first_columns():
    from tlfsd_torch.clearance.rows import working_set

    g = torch.Generator().manual_seed(0)
    for p in (0.0, 0.03, 0.5, 1.0):
        sel = torch.rand(50, 40, generator=g) < p
        sel[0] = False
        idx, valid = working_set(sel)
        w = max(int(sel.sum(-1).max()), 1)
        ref = torch.argsort((~sel).to(torch.int8), dim=-1, stable=True)[:, :w]
        assert torch.equal(idx, ref)
        assert torch.equal(valid, torch.arange(w)[None] < sel.sum(-1)[:, None])
