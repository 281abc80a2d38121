"""TLFSD model: dense cross-checks, certified eta*, properties, the paper's Fig. 1, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from toydata import arcs as toy

from tlfsd_torch import (
    TLFSD,
    ConstraintError,
    DimensionMismatchError,
    IndefiniteObjectiveError,
    NoDemonstrationsError,
    NonFiniteInputError,
    TooFewPointsError,
)
from tlfsd_torch.paper.data import find_data_dir, load_paper_data
from tlfsd_torch.tasks import Box, make_task

DATA = find_data_dir()
needs_data = pytest.mark.skipif(DATA is None, reason="paper data ../shared/data is absent (set TLFSD_DATA)")


def dense_objective(model, info, cons, T, n):
    """The documented objective built densely from gmr() outputs and info: returns (Q, q) of J = x'Qx - 2q'x."""
    mode = int(info["mode"])
    eta = float(info["eta"])
    lam = float(info["smoothness"])
    w = info["failed_weight"].numpy()
    Q = np.zeros((T * n, T * n))
    q = np.zeros(T * n)
    if model.encodings_:
        ms, Ss = (a.numpy() for a in model.gmr("successful", mode=mode))
        for t in range(T):
            P = np.linalg.inv(Ss[t])
            Q[t * n:(t + 1) * n, t * n:(t + 1) * n] += P
            q[t * n:(t + 1) * n] += P @ ms[t]
    if model.failed_encoding_ is not None:
        mf, Sf = (a.numpy() for a in model.gmr("failed"))
        for t in range(T):
            P = np.linalg.inv(Sf[t])
            Q[t * n:(t + 1) * n, t * n:(t + 1) * n] -= eta * w[t] * P
            q[t * n:(t + 1) * n] -= eta * w[t] * P @ mf[t]
    D = np.zeros((T - 1, T))
    D[np.arange(T - 1), np.arange(T - 1)] = -1
    D[np.arange(T - 1), np.arange(1, T)] = 1
    Q += lam / 2 * np.kron(D.T @ D, np.eye(n))
    return Q, q


def dense_constrained_solve(Q, q, cons, T, n):
    pinned = sorted(i % T for i in cons)
    x = np.zeros(T * n)
    fixed = np.zeros(T * n, dtype=bool)
    for i, v in cons.items():
        t = i % T
        x[t * n:(t + 1) * n] = np.asarray(v)
        fixed[t * n:(t + 1) * n] = True
    free = ~fixed
    assert len(pinned) == len(cons)
    x[free] = np.linalg.solve(Q[np.ix_(free, free)], q[free] - Q[np.ix_(free, fixed)] @ x[fixed])
    return x.reshape(T, n), free


@pytest.mark.parametrize("failed", [True, False])
@pytest.mark.parametrize("strength", [None, 0.5])
def test_solution_equals_dense_solve(failed, strength):
    succ, fail = toy(1)
    T, n = 40, 2
    # the quadratic TLFSD objective alone (failure="weight"; the clearance is tested in tests/tlfsd/test_hazard.py)
    m = TLFSD(n_points=T, failure_strength=strength, failure="weight").fit(succ, fail if failed else None)
    cons = {0: np.array([0.3, -0.4]), 20: np.array([5.0, 2.0]), -1: np.array([10.0, 0.2])}
    X, info = m.reproduce(cons, return_info=True)
    Q, q = dense_objective(m, info, cons, T, n)
    Xd, free = dense_constrained_solve(Q, q, cons, T, n)
    np.testing.assert_allclose(X.numpy(), Xd, rtol=1e-7, atol=1e-7 * np.abs(Xd).max())
    # the returned solution is a certified minimum: the free Hessian is positive definite
    assert np.linalg.eigvalsh(Q[np.ix_(free, free)]).min() > 0
    # objective() agrees with the formula x'Qx - 2q'x + const, up to the constant: compare differences
    rng = np.random.default_rng(0)
    Y = X.numpy() + 0.1 * rng.standard_normal((T, n))
    J = lambda Z: float(m.objective(torch.as_tensor(Z), cons))
    quad = lambda Z: Z.ravel() @ Q @ Z.ravel() - 2 * q @ Z.ravel()
    assert J(Y) - J(X.numpy()) == pytest.approx(quad(Y) - quad(X.numpy()), rel=1e-8)


def test_objective_is_differentiable_and_minimal_at_solution():
    succ, fail = toy(2)
    m = TLFSD(n_points=40, failure="weight").fit(succ, fail)  # the quadratic alone: stationary at free points
    cons = {0: [0.0, 0.0], -1: [10.0, 0.0]}
    X = m.reproduce(cons).clone().requires_grad_(True)
    J = m.objective(X, cons)
    (g,) = torch.autograd.grad(J, X)
    # gradient vanishes at free points (exact constraints pin the ends)
    assert g[1:-1].abs().max() < 1e-6 * g.abs().max().clamp_min(1.0) + 1e-6


def test_eta_critical_is_certified_against_dense_eigenvalues():
    succ, fail = toy(3)
    T, n = 40, 2
    m = TLFSD(n_points=T, failure_strength=0.5).fit(succ, fail)
    cons = {0: [0.0, 0.0], -1: [10.0, 0.0]}
    _, info = m.reproduce(cons, return_info=True)
    ec = float(info["eta_critical"])
    assert math.isfinite(ec) and ec > 0

    def min_eig(eta):
        inf = dict(info)
        inf["eta"] = torch.tensor(eta)
        Q, _ = dense_objective(m, inf, cons, T, n)
        free = np.ones(T * n, dtype=bool)
        free[:n] = free[-n:] = False
        return np.linalg.eigvalsh(Q[np.ix_(free, free)]).min()

    assert min_eig(ec * (1 - 1e-6)) > 0
    assert min_eig(ec * (1 + 1e-5)) < 0


def test_strict_mode_raises_naming_eta_star():
    succ, fail = toy(4)
    m = TLFSD(n_points=40, strict=True, eta=1e6).fit(succ, fail)
    with pytest.raises(IndefiniteObjectiveError) as e:
        m.reproduce({0: [0.0, 0.0], -1: [10.0, 0.0]})
    assert isinstance(e.value, ValueError)
    assert "eta*" in str(e.value) and e.value.eta_critical < 1e6
    ok = TLFSD(n_points=40, strict=True, eta=0.5 * e.value.eta_critical).fit(succ, fail)
    X, info = ok.reproduce({0: [0.0, 0.0], -1: [10.0, 0.0]}, return_info=True)
    assert float(info["eta"]) == pytest.approx(0.5 * e.value.eta_critical)


def test_batch_equals_loop_and_shared_indices():
    succ, fail = toy(5)
    m = TLFSD(n_points=40).fit(succ, fail)
    rng = np.random.default_rng(0)
    starts = rng.normal(0, 0.5, (6, 2))
    goal = np.array([10.0, 0.0])
    Xb, info = m.reproduce({0: starts, -1: goal}, return_info=True)
    assert Xb.shape == (6, 40, 2)
    for i in range(6):
        Xi = m.reproduce({0: starts[i], -1: goal})
        torch.testing.assert_close(Xb[i], Xi, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(Xb[:, 0].numpy(), starts, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_translation_scale_rotation_equivariance(seed):
    succ, fail = toy(seed)
    cons = {0: np.array([0.2, 0.1]), -1: np.array([10.0, 0.0])}
    X = TLFSD(n_points=40).fit(succ, fail).reproduce(cons).numpy()
    th = 0.7
    Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    for s, shift in ((1000.0, np.zeros(2)), (1e-3, np.array([5.0, -3.0])), (1.0, np.array([100.0, 7.0]))):
        f = lambda Z, s=s, shift=shift: s * Z @ Rm.T + shift
        Y = TLFSD(n_points=40).fit([f(d) for d in succ], [f(d) for d in fail]).reproduce(
            {k: f(v) for k, v in cons.items()}).numpy()
        np.testing.assert_allclose(Y, f(X), rtol=1e-6, atol=1e-6 * s * np.abs(X).max())


def test_resolution_independence():
    succ, fail = toy(6, T=300)
    cons = {0: np.array([0.2, 0.1]), -1: np.array([10.0, 0.0])}
    Xa = TLFSD(n_points=50).fit(succ, fail).reproduce(cons).numpy()
    Xb = TLFSD(n_points=200).fit(succ, fail).reproduce(cons).numpy()
    # compare at common phases by interpolating the fine curve
    s = np.linspace(0, 1, 50)
    Xb50 = np.stack([np.interp(s, np.linspace(0, 1, 200), Xb[:, d]) for d in range(2)], -1)
    length = np.linalg.norm(np.diff(Xa, axis=0), axis=1).sum()
    assert np.abs(Xa - Xb50).max() < 0.01 * length


def test_penalty_mode_close_to_exact():
    succ, fail = toy(7)
    cons = {0: np.array([0.2, 0.1]), -1: np.array([10.0, 0.0])}
    Xe = TLFSD(n_points=40, failure_strength=0.5).fit(succ, fail).reproduce(cons)
    Xp, info = TLFSD(n_points=40, failure_strength=0.5, constraint_mode="penalty").fit(succ, fail).reproduce(
        cons, return_info=True)
    assert float(info["constraint_error"]) < 1e-4 * 10
    assert (Xe - Xp).abs().max() < 1e-3 * 10


def test_failed_only_and_successful_only():
    succ, fail = toy(8)
    cons = {0: np.array([0.0, 0.0]), -1: np.array([10.0, 0.0])}
    Xf, info = TLFSD(n_points=40).fit(None, fail).reproduce(cons, return_info=True)
    assert float(info["constraint_error"]) < 1e-12
    mf = TLFSD(n_points=40).fit(None, fail).gmr("failed")[0]
    # pushed away from the failed mean compared with the straight line it starts from
    line = np.linspace(cons[0], cons[-1], 40)
    assert np.abs(Xf.numpy() - mf.numpy()).mean() > np.abs(line - mf.numpy()).mean()
    Xs = TLFSD(n_points=40).fit(succ, []).reproduce(cons)
    assert torch.isfinite(Xs).all()


def test_bad_input_errors():
    succ, fail = toy(9)
    with pytest.raises(NoDemonstrationsError, match="no demonstrations"):
        TLFSD().fit(None, [])
    bad = [d.copy() for d in succ]
    bad[0][3, 1] = np.nan
    with pytest.raises(NonFiniteInputError, match="NaN"):
        TLFSD().fit(bad, fail)
    with pytest.raises(DimensionMismatchError, match="n=3"):
        TLFSD().fit(succ, [np.zeros((20, 3))])
    with pytest.raises(TooFewPointsError, match="at least 3"):
        TLFSD(n_points=2)
    m = TLFSD(n_points=40).fit(succ, fail)
    with pytest.raises(ConstraintError, match="out of range"):
        m.reproduce({40: [0.0, 0.0]})
    with pytest.raises(ConstraintError, match=r"expected \(2,\)"):
        m.reproduce({0: [0.0, 0.0, 0.0]})
    with pytest.raises(NonFiniteInputError):
        m.reproduce({0: [np.inf, 0.0]})
    for exc in (NoDemonstrationsError, NonFiniteInputError, DimensionMismatchError, TooFewPointsError,
                ConstraintError, IndefiniteObjectiveError):
        assert issubclass(exc, ValueError)


def test_different_lengths_are_resampled():
    succ, fail = toy(10, T=60)
    succ[0] = succ[0][::2]
    m = TLFSD(n_points=30).fit(succ, fail)
    assert m.successful_.shape == (3, 30, 2)


def _fig1():
    d = load_paper_data("reaching_obstacle_2d")
    ob = d.meta["obstacle"]
    half = np.array([ob["width"], ob["height"]]) / 2
    box = Box(np.array([ob["x_min"], ob["y_min"]]) + half, half, np.eye(2))
    cons = {0: d.constraints[0], -1: d.constraints[49]}
    return d, box, cons


@needs_data
def test_fig1_successful_only_crosses_both_avoids():
    d, box, cons = _fig1()
    Xs = TLFSD(n_points=50).fit(d.successful, None).reproduce(cons).numpy()
    assert box.contains(Xs).any(), "successful-only should pass through the obstacle (the paper's claim)"
    Xb, info = TLFSD(n_points=50).fit(d.successful, d.failed).reproduce(cons, return_info=True)
    Xb = Xb.numpy()
    assert not box.contains(Xb).any()
    assert not box.segment_intersects(Xb[:-1], Xb[1:]).any()
    scale = np.abs(d.successful).max()
    assert float(info["constraint_error"]) <= 1e-9 * scale
    from tlfsd_torch.tasks import chord_excursion

    demo_exc = max(chord_excursion(s) for s in d.successful)
    assert chord_excursion(Xb) <= 1.3 * demo_exc


@pytest.mark.parametrize("kind,need", [("multimodal", 0.85), ("hazard", 0.8)])
def test_generated_tasks(kind, need):
    """Default settings on generated tasks (2D and 3D, random units and rotations): clear and in the envelope."""
    good = []
    for seed in range(20):
        task = make_task(kind, seed=1000 + seed, n=2 + seed % 2)
        X = TLFSD().fit(task.successful, task.failed).reproduce(task.constraints)
        assert torch.isfinite(X).all()
        good.append(task.is_good(X.numpy()))
    assert np.mean(good) >= need, f"{kind}: {np.mean(good):.2f} good"


def test_demo_fallback_runs_without_paper_data(tmp_path, monkeypatch):
    import tlfsd_torch.demo as demo
    import tlfsd_torch.paper.reaching as reaching

    monkeypatch.setattr(reaching, "find_data_dir", lambda: None)
    path = demo.run_demo(tmp_path)
    assert path.is_file() and path.stat().st_size > 10_000


def test_gradient_wrt_constraint_values_matches_finite_differences():
    succ, fail = toy(1)
    m = TLFSD(n_points=40).fit(succ, fail)
    s = torch.tensor([0.3, -0.4], dtype=torch.float64, requires_grad=True)
    g = torch.tensor([10.0, 0.2], dtype=torch.float64)
    w = torch.linspace(0, 1, 40, dtype=torch.float64)[:, None]
    loss = lambda X: (w * X ** 2).sum()
    loss(m.reproduce({0: s, -1: g})).backward()
    # the clearance is active here and solved to 1e-9 relative: a step of 1e-6 would read that
    # tolerance (and rounding, the loss is ~1e3) as derivative; 1e-4 keeps the central difference's
    # own error (O(eps^2)) and the noise both under 1e-7 relative
    eps = 1e-4
    for i in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[i] = eps
        with torch.no_grad():
            fd = (loss(m.reproduce({0: s + e, -1: g})) - loss(m.reproduce({0: s - e, -1: g}))) / (2 * eps)
        assert float(s.grad[i]) == pytest.approx(float(fd), rel=1e-5)


def test_failed_only_batched_info_is_per_problem():
    _, fail = toy(8)
    m = TLFSD(n_points=40).fit(None, fail)
    starts = np.array([[0.0, 0.0], [0.0, 2.0], [1.0, -1.0]])
    X, info = m.reproduce({0: starts, -1: np.array([10.0, 0.0])}, return_info=True)
    for i in range(3):
        Xi, ii = m.reproduce({0: starts[i], -1: np.array([10.0, 0.0])}, return_info=True)
        torch.testing.assert_close(X[i], Xi)
        assert float(info["eta"][i]) == pytest.approx(float(ii["eta"]))
        torch.testing.assert_close(info["failed_weight"][i], ii["failed_weight"])
