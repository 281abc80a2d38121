"""The rescue / failed-only generators (tlfsd_torch.tasks.rescue) and the
clearance prototype (clearance_oracle): its rebuilt objective, KKT certificate, a
cross-check against scipy.optimize, batching, scale invariance and what it does on the tasks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from clearance_oracle import (
    ClearanceConfig,
    build_problem,
    certificate,
    clearance_refine,
    clearance_reproduce,
    interior_point_qp,
)

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.quadratic.solver import band_matvec, band_to_dense, banded_cholesky, dense_to_band
from tlfsd_torch.tasks import chord_excursion
from tlfsd_torch.tasks.rescue import (
    FailedOnlyLayout,
    RescueTask,
    decay_blend,
    make_failed_only_layout,
    make_failed_only_suite,
    make_rescue_suite,
    make_rescue_task,
    segment_deviation,
)


def _same(a, b) -> bool:
    xs = a.failed + list(a.constraints.values()) + [a.obstacle.center, a.obstacle.rotation]
    ys = b.failed + list(b.constraints.values()) + [b.obstacle.center, b.obstacle.rotation]
    if isinstance(a, RescueTask):
        xs, ys = xs + a.successful, ys + b.successful
    return len(xs) == len(ys) and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(xs, ys, strict=True))


@pytest.fixture(scope="module")
def rescue_tasks():
    return make_rescue_suite(12, seed=4)


@pytest.fixture(scope="module")
def layouts():
    return make_failed_only_suite(8, seed=4)


# --------------------------------------------------------------------------------------------------
# Generators
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3])
def test_deterministic_by_seed(n):
    a = make_rescue_task(np.random.default_rng(5), n, seed=5)
    assert _same(a, make_rescue_task(np.random.default_rng(5), n, seed=5))
    assert not _same(a, make_rescue_task(np.random.default_rng(6), n, seed=6))
    f = make_failed_only_layout(np.random.default_rng(5), n, seed=5)
    assert _same(f, make_failed_only_layout(np.random.default_rng(5), n, seed=5))
    assert not _same(f, make_failed_only_layout(np.random.default_rng(6), n, seed=6))
    s1, s2 = make_rescue_suite(3, seed=1), make_rescue_suite(3, seed=1)
    assert all(_same(x, y) for x, y in zip(s1, s2, strict=True))
    t = s1[1]
    assert _same(t, make_rescue_task(np.random.default_rng(t.seed), t.n, seed=t.seed))


def test_rescue_task_layout(rescue_tasks):
    assert [t.n for t in rescue_tasks[:4]] == [2, 3, 2, 3]
    for t in rescue_tasks:
        assert isinstance(t, RescueTask) and t.kind == "rescue"
        assert 1e-2 <= t.scale <= 1e3
        assert t.is_good(t.witness)
        assert all(t.is_clear(D) for D in t.successful) and not any(t.is_clear(D) for D in t.failed)
        assert t.obstacle.polyline_clearance(np.concatenate(t.successful)) > 0.02 * t.scale
        assert len({len(D) for D in t.successful + t.failed}) > 1 or len(t.successful + t.failed) < 3
        # the start lies among the failed starts, deep on their side, far from the successful starts
        d_f = min(np.linalg.norm(D[0] - t.start) for D in t.failed)
        d_s = min(np.linalg.norm(D[0] - t.start) for D in t.successful)
        assert d_f < 0.06 * t.scale and d_s > 0.2 * t.scale
        # the box begins right after the start
        assert 0 < t.obstacle.signed_distance(t.start) < 0.12 * t.scale
        # the envelope: every demo point and start, from the task's chord
        pts = np.vstack([t.start[None], *t.successful, *t.failed, t.goal[None]])
        assert t.demo_excursion() == pytest.approx(chord_excursion(pts))
        assert 0.0 < t.evaluate(t.witness)["excursion_ratio"] <= 1.3


def test_rescue_scale_free():
    a = make_rescue_task(np.random.default_rng(9), 2, seed=9, scale=1.0)
    b = make_rescue_task(np.random.default_rng(9), 2, seed=9, scale=1000.0)
    Q, ta, tb = a.info["rotation"], a.info["translation"], b.info["translation"]
    for Da, Db in zip(a.successful + a.failed, b.successful + b.failed, strict=True):
        np.testing.assert_allclose((Da - ta) @ Q, (Db - tb) @ Q / 1000.0, atol=1e-10)


def test_decay_blend_and_deviation():
    X = np.linspace([0.0, 0.0], [1.0, 0.0], 50)
    Y = decay_blend(X, np.array([0.0, 1.0]), np.array([1.0, 0.0]), 0.05)
    np.testing.assert_allclose(Y[[0, -1]], [[0.0, 1.0], [1.0, 0.0]], atol=1e-12)
    assert abs(Y[20, 1]) < 1e-3  # the offset is gone after a few decay lengths (s = 0.41)
    assert segment_deviation(np.array([[0.5, 0.25]]), np.zeros(2), np.array([1.0, 0.0])) == pytest.approx(0.25)


def test_failed_only_layouts(layouts):
    for lay in layouts:
        assert isinstance(lay, FailedOnlyLayout) and len(lay.failed) == 1
        D = lay.failed[0]
        np.testing.assert_array_equal(lay.constraints[0], D[0])
        np.testing.assert_array_equal(lay.constraints[-1], D[-1])
        assert not lay.label(D) and lay.label(lay.witness) and lay.is_bounded(lay.witness)
        ev = lay.evaluate(lay.witness)
        assert ev["good"] and ev["deviation_ratio"] < 0.5
        # the label box is the obstacle grown by the margin
        np.testing.assert_allclose(lay.label_box.half_extents, lay.obstacle.half_extents + lay.margin)
    assert np.mean([lay.info["line_hits"] for lay in layouts]) >= 0.5


def test_successful_only_in_trouble_and_tasks_solvable(rescue_tasks):
    """Successful-only TLFSD (defaults) clips the box on many tasks; 20x smaller smoothness clears most."""
    plain, smooth = [], []
    for t in rescue_tasks:
        plain.append(t.evaluate(TLFSD().fit(t.successful).reproduce(t.constraints).numpy())["good"])
        smooth.append(t.evaluate(TLFSD(smoothness=5e-4).fit(t.successful).reproduce(t.constraints).numpy())["good"])
    assert np.mean(plain) <= 0.7
    assert np.mean(smooth) >= 0.8


# --------------------------------------------------------------------------------------------------
# The clearance prototype
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fitted(rescue_tasks):
    return [(t, TLFSD().fit(t.successful, t.failed)) for t in rescue_tasks[:4]]


def test_rebuilt_objective_is_the_models(fitted):
    """base="model": the bands rebuilt from ``info`` give the model's reproduction and gradient."""
    for t, model in fitted:
        prob, X0, _ = build_problem(model, t.constraints, ClearanceConfig(base="model"))
        y = banded_cholesky(prob.Hb).solve(prob.rhs)
        assert float((prob.to_data(y) - X0).abs().amax() / prob.length[0]) < 1e-9
        X = (X0[0] + 0.01 * prob.length[0] * torch.randn_like(X0[0])).requires_grad_(True)
        model.objective(X, t.constraints).backward()
        yy = ((X.detach() - prob.origin[0]) / prob.length[0])[None]
        g = 2 * (band_matvec(prob.Qb, yy) - prob.q)[0] * prob.kappa[0] / prob.length[0]
        free = torch.ones(X.shape[0], dtype=torch.bool)
        free[prob.index] = False
        assert float((g[free] - X.grad[free]).abs().amax() / X.grad[free].abs().amax()) < 1e-10


def test_certificate_at_the_returned_point(fitted):
    for t, model in fitted:
        res = clearance_reproduce(model, t.constraints)
        c = res.certificate
        assert float(c["stationarity"]) < 1e-8
        assert float(c["feasibility"]) > -1e-10
        assert float(c["complementarity"]) < 1e-9
        assert float(c["dual"]) > -1e-12
        assert bool(c["second_order"])
        assert t.meets_constraints(res.X.numpy(), tol=1e-12)
        # the same certificate from the point alone (multipliers by least squares)
        prob, _, _ = build_problem(model, t.constraints)
        own = certificate(prob, ((res.X - prob.origin[0]) / prob.length[0])[None], active_tol=1e-5)
        assert float(own["stationarity"]) < 1e-6
        # every clearance holds, in data units
        assert bool((res.distance >= res.radius - 1e-9 * float(prob.length[0])).all())


def test_against_scipy_slsqp():
    """On a small case (T = 20) SLSQP from two starts finds the same point to 1e-6 (chord units)."""
    from scipy.optimize import minimize

    t = make_rescue_task(np.random.default_rng(1), 3, seed=1)
    model = TLFSD(n_points=20).fit(t.successful, t.failed)
    prob, X0, _ = build_problem(model, t.constraints)
    res = clearance_reproduce(model, t.constraints)
    T, n = 20, t.n
    Q, q = band_to_dense(prob.Qb[0]).numpy(), prob.q[0].reshape(-1).numpy()
    free = np.ones(T, bool)
    free[prob.index.numpy()] = False
    y = ((res.X - prob.origin[0]) / prob.length[0]).numpy()
    M, R, mask = prob.m[0].numpy(), prob.r[0].numpy(), prob.mask[0].numpy()

    def full(v):
        Y = y.copy()
        Y[free] = v.reshape(-1, n)
        return Y.reshape(-1)

    def f(v):
        Y = full(v)
        return Y @ Q @ Y - 2 * q @ Y

    def grad(v):
        return (2 * (Q @ full(v)) - 2 * q).reshape(T, n)[free].reshape(-1)

    # every clearance ||Y_s - M_ks|| >= R_ks as one vector constraint, with its exact Jacobian (SLSQP's
    # finite differences of each scalar constraint in every free coordinate took 90 % of this test's time)
    ks, ss = np.nonzero(mask)
    col = np.cumsum(free) - 1  # the row of v's (free points, n) layout holding time s
    rows = np.arange(len(ks))

    def clear(v):
        return np.linalg.norm(full(v).reshape(T, n)[ss] - M[ks, ss], axis=-1) - R[ks, ss]

    def clear_jac(v):
        d = full(v).reshape(T, n)[ss] - M[ks, ss]
        J = np.zeros((len(ks), free.sum(), n))
        on = free[ss]  # a clearance at a pinned point does not depend on v
        J[rows[on], col[ss[on]]] = (d / np.linalg.norm(d, axis=-1, keepdims=True))[on]
        return J.reshape(len(ks), -1)

    cons = [{"type": "ineq", "fun": clear, "jac": clear_jac}]
    v0 = y[free].reshape(-1)
    starts = [v0 + 1e-3 * np.random.default_rng(0).standard_normal(v0.shape),
              ((X0[0] - prob.origin[0]) / prob.length[0]).numpy()[free].reshape(-1)]
    for start in starts:
        r = minimize(f, start, jac=grad, constraints=cons, method="SLSQP", options={"ftol": 1e-16, "maxiter": 2000})
        assert r.success
        assert np.abs(r.x - v0).max() < 1e-6
        assert f(v0) <= f(r.x) + 1e-12


def test_interior_point_qp_against_scipy():
    """The banded QP solver on a random convex QP with one half-space per time point."""
    from scipy.optimize import minimize

    g = torch.Generator().manual_seed(0)
    T, n = 8, 2
    A = torch.randn(T * n, T * n, generator=g, dtype=torch.float64)
    H = torch.zeros(T * n, T * n, dtype=torch.float64)
    for i in range(T):  # block tridiagonal, positive definite
        for j in range(max(0, i - 1), min(T, i + 2)):
            H[i * n:(i + 1) * n, j * n:(j + 1) * n] = A[i * n:(i + 1) * n, j * n:(j + 1) * n]
    H = H @ H.T + torch.eye(T * n, dtype=torch.float64)
    Hd = torch.zeros_like(H)
    for i in range(T):
        for j in range(max(0, i - 1), min(T, i + 2)):
            Hd[i * n:(i + 1) * n, j * n:(j + 1) * n] = H[i * n:(i + 1) * n, j * n:(j + 1) * n]
    Hb = dense_to_band(Hd, n, 1)[None]
    rhs = torch.randn(1, T, n, generator=g, dtype=torch.float64)
    a = torch.nn.functional.normalize(torch.randn(1, 1, T, n, generator=g, dtype=torch.float64), dim=-1)
    b = torch.randn(1, 1, T, generator=g, dtype=torch.float64)
    mask = torch.ones(1, 1, T, dtype=torch.bool)
    z, nu, _ = interior_point_qp(Hb, rhs, a, b, mask, torch.zeros(1, T, n, dtype=torch.float64))
    Hn, rn, an, bn = Hd.numpy(), rhs.reshape(-1).numpy(), a[0, 0].numpy(), b[0, 0].numpy()
    cons = [{"type": "ineq", "fun": lambda x, t=t: an[t] @ x.reshape(T, n)[t] - bn[t]} for t in range(T)]
    r = minimize(lambda x: x @ Hn @ x - 2 * rn @ x, np.zeros(T * n), jac=lambda x: 2 * Hn @ x - 2 * rn,
                 constraints=cons, method="SLSQP", options={"ftol": 1e-16, "maxiter": 1000})
    np.testing.assert_allclose(z.reshape(-1).numpy(), r.x, atol=1e-7)
    assert float(nu.min()) >= 0


def test_batched_equals_single(fitted):
    t, model = fitted[0]
    starts = np.stack([t.start, t.start + 0.01 * t.scale * np.ones(t.n)])
    batch = clearance_reproduce(model, {0: starts, -1: t.goal})
    for i in range(2):
        one = clearance_reproduce(model, {0: starts[i], -1: t.goal})
        assert float((batch.X[i] - one.X).abs().amax()) < 1e-7 * t.scale


def test_scale_invariance():
    a = make_rescue_task(np.random.default_rng(3), 2, seed=3, scale=1.0)
    b = make_rescue_task(np.random.default_rng(3), 2, seed=3, scale=1000.0)
    Xa = clearance_reproduce(TLFSD().fit(a.successful, a.failed), a.constraints).X.numpy()
    Xb = clearance_reproduce(TLFSD().fit(b.successful, b.failed), b.constraints).X.numpy()
    Q = a.info["rotation"]
    np.testing.assert_allclose((Xa - a.info["translation"]) @ Q, (Xb - b.info["translation"]) @ Q / 1000.0,
                               atol=1e-6)


def test_clearance_rescues(rescue_tasks):
    """Where the default reproduction clips the box, the clearance reproduction clears it (most tasks)."""
    base, ours = [], []
    for t in rescue_tasks:
        model = TLFSD(failure="weight").fit(t.successful, t.failed)  # the quadratic alone
        base.append(t.evaluate(model.reproduce(t.constraints).numpy())["good"])
        ours.append(t.evaluate(clearance_reproduce(model, t.constraints).X.numpy())["good"])
    assert np.mean(ours) >= 0.8 and np.mean(ours) > np.mean(base)


def test_clearance_refine_failed_only(layouts):
    """Failed-only: the floor grows until the label accepts; every step bounded by construction."""
    cleared = []
    for lay in layouts[:2]:
        model = TLFSD().fit(None, lay.failed)
        steps = clearance_refine(model, lay.constraints, lay.label, max_iterations=3)
        for res, ok in steps:
            ev = lay.evaluate(res.X)
            assert ev["bounded"] and ev["constraints_met"] and ok == ev["clear"]
            assert float(res.certificate["feasibility"]) > -1e-9
        assert bool(steps[-1][0].certificate["second_order"])
        cleared.append(steps[-1][1])
    assert any(cleared)


def test_refuses_what_it_does_not_support(rescue_tasks):
    t = rescue_tasks[0]
    with pytest.raises(InputError):
        clearance_reproduce(TLFSD(coordinates=("cartesian", "tangent")).fit(t.successful, t.failed), t.constraints)
    with pytest.raises(InputError):
        clearance_reproduce(TLFSD().fit(t.successful), t.constraints)
    with pytest.raises(InputError):
        ClearanceConfig(rho=-1.0)
