"""tlfsd_torch.clearance.active_set: the batched clearance solver vs the prototype, scipy, its own certificate."""

import numpy as np
import pytest
import torch
from clearance_oracle import build_problem, clearance_reproduce

from tlfsd_torch import TLFSD
from tlfsd_torch.clearance.active_set import (
    BandedInverse,
    ClearanceRows,
    DenseInverse,
    implicit_step,
    solve_clearance_qp,
)
from tlfsd_torch.clearance.contact import solve_contacts
from tlfsd_torch.errors import InputError
from tlfsd_torch.quadratic.solver import band_matvec, banded_cholesky, dense_to_band
from tlfsd_torch.tasks.rescue import make_rescue_suite

D = torch.float64


def toy(R=1, T=12, n=2, seed=0, lam=3.0, radius=0.22):
    """``R`` random problems: a near-straight x0 from (0,0) to (1,0) through a ball; H = lam D^T D + diag."""
    g = torch.Generator().manual_seed(seed)
    Dm = torch.zeros(T - 1, T, dtype=D)
    Dm[torch.arange(T - 1), torch.arange(T - 1)] = -1.0
    Dm[torch.arange(T - 1), torch.arange(1, T)] = 1.0
    Ht = lam * (T - 1) * Dm.T @ Dm + torch.diag(0.5 + torch.rand(T, generator=g, dtype=D))
    H = torch.kron(Ht, torch.eye(n, dtype=D))
    Hb = dense_to_band(H, n, 1)[None]
    s = torch.linspace(0, 1, T, dtype=D)
    x0 = torch.zeros(R, T, n, dtype=D)
    x0[..., 0] = s
    x0[..., 1:] = 0.03 * torch.randn(R, 1, n - 1, generator=g, dtype=D) * torch.sin(np.pi * s)[None, :, None]
    m = torch.zeros(R, 1, T, n, dtype=D)
    m[..., 0] = 0.5
    m[..., 1] = -0.04
    r = torch.full((R, 1, T), radius, dtype=D)
    mask = torch.ones(R, 1, T, dtype=torch.bool)
    fb = torch.zeros(R, 1, T, n, dtype=D)
    fb[..., 1] = 1.0
    rows = ClearanceRows(m, r, mask, fb, torch.zeros(R, 0, T, n, dtype=D), torch.zeros(R, 0, T, dtype=D),
                         torch.zeros(R, 0, T, dtype=torch.bool), torch.ones(R, dtype=D))
    return x0, Hb, rows


def first_order(sol, x0, Hb, rows):
    """Independent KKT residuals: stationarity, feasibility, min mu, complementarity (data units)."""
    x, mu = sol.x, sol.mu
    K = rows.m.shape[1]
    d = x[:, None] - rows.m
    dist = d.norm(dim=-1)
    a = d / dist[..., None]
    force = (mu[:, :K, ..., None] * a).sum(1)
    if rows.lin_a.shape[1]:
        force = force + (mu[:, K:, ..., None] * rows.lin_a).sum(1)
    stat = (2 * band_matvec(Hb, x - x0) - force).abs().max()
    c = torch.where(rows.mask, dist - rows.r, torch.inf)
    comp = (mu[:, :K] * torch.where(rows.mask, dist - rows.r, 0)).abs().max()
    return float(stat), float(c.min()), float(mu.min()), float(comp)


@pytest.fixture(scope="module")
def rescue():
    out = []
    for task in make_rescue_suite(3, 0):
        model = TLFSD().fit(task.successful, task.failed)
        prob, X0, _ = build_problem(model, task.constraints)
        ref = clearance_reproduce(model, task.constraints)
        y0 = banded_cholesky(prob.Hb).solve(prob.rhs)
        rows = ClearanceRows(prob.m, prob.r, prob.mask, prob.fallback, prob.lin_a, prob.lin_b, prob.lin_mask,
                             torch.ones(1, dtype=D))
        start = (X0 - prob.origin[:, None]) / prob.length[:, None, None]
        yref = (ref.X[None] - prob.origin[:, None]) / prob.length[:, None, None]
        out.append((prob.Hb, y0, rows, start, yref, ref))
    return out


def test_matches_the_prototype_on_rescue_tasks(rescue):
    close = 0
    for Hb, y0, rows, start, yref, ref in rescue:
        sol = solve_clearance_qp(y0, DenseInverse.from_band(Hb), Hb, rows, x_init=start)
        assert bool(sol.converged.all()) and bool(sol.second_order.all())
        err = float((sol.x - yref).norm() / yref.norm())
        if err < 1e-6:
            close += 1
        else:  # another local minimiser: both certified
            assert bool(ref.certificate["second_order"]) and float(ref.certificate["stationarity"]) < 1e-6
    assert close >= 2


def test_first_order_conditions_hold_independently(rescue):
    for Hb, y0, rows, start, _, _ in rescue:
        sol = solve_clearance_qp(y0, DenseInverse.from_band(Hb), Hb, rows, x_init=start)
        stat, feas, mumin, comp = first_order(sol, y0, Hb, rows)
        h = float(torch.diagonal(Hb[0, :, 0], dim1=-2, dim2=-1).mean())
        assert stat < 1e-8 * h and feas > -1e-10 and mumin >= 0 and comp < 1e-8 * h
        assert int(sol.active.sum()) > 0 and float(sol.stationarity.max()) < 1e-9


def slsqp(x0, Hb, rows, start):
    """scipy SLSQP on ``min (z - z0)^T H (z - z0)  s.t.  |z_t - m_t| >= r_t`` (one problem, dense H) from
    ``start (T, n)``: the minimiser ``(T n,)`` (independent of our solvers)."""
    from scipy.optimize import minimize

    T, n = x0.shape[1:]
    H = torch.linalg.inv(DenseInverse.from_band(Hb).inv[0]).numpy()
    z0, m, r = x0[0].reshape(-1).numpy(), rows.m[0, 0].numpy(), rows.r[0, 0].numpy()
    cons = {"type": "ineq", "fun": lambda z: np.linalg.norm(z.reshape(T, n) - m, axis=1) - r}
    res = minimize(lambda z: (z - z0) @ H @ (z - z0), start, jac=lambda z: 2 * H @ (z - z0),
                   constraints=[cons], method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    return res.x


def test_against_scipy_slsqp():
    for seed in range(3):
        x0, Hb, rows = toy(seed=seed)
        sol = solve_clearance_qp(x0, DenseInverse.from_band(Hb), Hb, rows)
        assert bool(sol.converged.all()) and bool(sol.second_order.all()) and int(sol.active.sum()) >= 2
        start = sol.x[0].reshape(-1).numpy() + 1e-3 * np.random.default_rng(seed).standard_normal(sol.x[0].numel())
        assert np.abs(slsqp(x0, Hb, rows, start) - sol.x[0].reshape(-1).numpy()).max() < 1e-6


@pytest.mark.parametrize("solver", [solve_clearance_qp, solve_contacts], ids=["general", "contact"])
def test_batch_equals_loop_and_banded_equals_dense(solver):
    x0, Hb, rows = toy(R=4, seed=3)
    batch = solver(x0, DenseInverse.from_band(Hb), Hb, rows)
    banded = solver(x0, BandedInverse(banded_cholesky(Hb)), Hb, rows)
    assert bool(batch.converged.all())
    assert float((banded.x - batch.x).abs().max()) < 1e-10
    for i in range(4):
        one = solver(x0[i:i + 1], DenseInverse.from_band(Hb), Hb, rows.select(torch.tensor([i])))
        assert float((one.x[0] - batch.x[i]).abs().max()) < 1e-10
        assert torch.equal(one.active[0], batch.active[i])
    # a per-problem H
    HbR = Hb.expand(4, -1, -1, -1, -1) * torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=D)[:, None, None, None, None]
    perR = solver(x0, DenseInverse.from_band(HbR), HbR, rows)
    assert float((perR.x - batch.x).abs().max()) < 1e-9
    scale = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=D)[:, None, None]
    assert torch.allclose(perR.mu, batch.mu * scale, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("solver", [solve_clearance_qp, solve_contacts], ids=["general", "contact"])
def test_scale_and_translation_equivariance(solver):
    x0, Hb, rows = toy(R=2, seed=5)
    base = solver(x0, DenseInverse.from_band(Hb), Hb, rows)
    s, shift, k = 37.0, torch.tensor([3.0, -2.0], dtype=D), 1e3
    moved = ClearanceRows(rows.m * s + shift, rows.r * s, rows.mask, rows.fallback, rows.lin_a, rows.lin_b,
                          rows.lin_mask, rows.length * s)
    sol = solver(x0 * s + shift, DenseInverse.from_band(k * Hb), k * Hb, moved)
    assert bool(sol.converged.all())
    assert float(((sol.x - shift) / s - base.x).abs().max()) < 1e-10
    assert torch.equal(sol.active, base.active)


def test_implicit_step_value_and_gradients():
    x0, Hb, rows = toy(seed=1)
    inv = DenseInverse.from_band(Hb)
    sol = solve_clearance_qp(x0, inv, Hb, rows, tol=1e-12)
    assert bool(sol.converged.all()) and int(sol.active.sum()) >= 2
    x0g = x0.clone().requires_grad_(True)
    rg = rows.r.clone().requires_grad_(True)
    grow = ClearanceRows(rows.m, rg, rows.mask, rows.fallback, rows.lin_a, rows.lin_b, rows.lin_mask, rows.length)
    w = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0), dtype=D)
    X = implicit_step(sol, x0g, inv, grow)
    assert float((X.detach() - sol.x).abs().max()) < 1e-11  # the solution's KKT residual
    gx0, gr = torch.autograd.grad((X * w).sum(), (x0g, rg))

    def f(x0_, r_):
        rr = ClearanceRows(rows.m, r_, rows.mask, rows.fallback, rows.lin_a, rows.lin_b, rows.lin_mask, rows.length)
        return float((solve_clearance_qp(x0_, inv, Hb, rr, tol=1e-12).x * w).sum())

    h = 1e-6
    for j in [(0, 3, 1), (0, 5, 0), (0, 6, 1)]:
        e = torch.zeros_like(x0)
        e[j] = h
        fd = (f(x0 + e, rows.r) - f(x0 - e, rows.r)) / (2 * h)
        assert abs(fd - float(gx0[j])) <= 1e-5 * max(1.0, abs(fd))
    act = torch.nonzero(sol.active[0, 0])[:, 0]
    for t in (int(act[0]), int(act[len(act) // 2])):
        e = torch.zeros_like(rows.r)
        e[0, 0, t] = h
        fd = (f(x0, rows.r + e) - f(x0, rows.r - e)) / (2 * h)
        assert abs(fd - float(gr[0, 0, t])) <= 1e-5 * max(1.0, abs(fd))
    assert float(gr.abs().sum()) > 0


def test_bad_input_raises():
    x0, Hb, rows = toy()
    inv = DenseInverse.from_band(Hb)
    with pytest.raises(InputError, match="rows.r must have shape"):
        solve_clearance_qp(x0, inv, Hb, ClearanceRows(rows.m, rows.r[:, :, :-1], rows.mask, rows.fallback,
                                                       rows.lin_a, rows.lin_b, rows.lin_mask, rows.length))
    bad = x0.clone()
    bad[0, 3, 0] = float("nan")
    with pytest.raises(InputError, match="x0 holds NaN"):
        solve_clearance_qp(bad, inv, Hb, rows)
    with pytest.raises(InputError, match="Hb must have shape"):
        solve_clearance_qp(torch.zeros(1, 13, 2, dtype=D), inv, Hb, toy(T=13)[2])
    with pytest.raises(ValueError):
        DenseInverse.from_band(-Hb)


def test_failed_only_problems_are_certified():
    """Bound rows and several repellers, from the straight line: the convex-concave steps
    alone creep here (seed 292677358 stopped at stationarity 7e-5 after 60 steps); the SQP steps,
    rated by the KKT residual or by ``J`` after putting points back on their balls, finish it."""
    from tlfsd_torch.tasks.rescue import make_failed_only_suite

    for lay in make_failed_only_suite(6, seed=3)[2:4]:
        model = TLFSD().fit(None, lay.failed)
        _, info = model.reproduce(lay.constraints, return_info=True)
        c = info["clearance"]
        assert bool(c["solved"]) and bool(c["certified"]), lay.seed
        assert float(c["stationarity"]) < 1e-9 and int(c["steps"]) <= 20 and float(c["min_margin"]) > -1e-9
