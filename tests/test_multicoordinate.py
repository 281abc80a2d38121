"""Multi-coordinate TLFSD (paper Sec. V): assembly, optimality, invariances, and the paper's Fig. 6 data."""

import math

import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.metrics import curvature_difference
from tlfsd_torch.paper.data import find_data_dir, load_paper_data
from tlfsd_torch.quadratic.objective import stencil_apply, tangent_stencil
from tlfsd_torch.tasks import make_task
from tlfsd_torch.tlfsd.terms import alpha_likelihood, default_alpha, ml_temperatures, weights_in_force
from tlfsd_torch.tuning import crv_to_set, failed_distance, tune

ALL = ("cartesian", "tangent", "laplacian")


@pytest.fixture(scope="module")
def task():
    return make_task("multimodal", 3, n=2)


@pytest.fixture(scope="module")
def model(task):
    return TLFSD(n_points=40, coordinates=ALL, alpha=(0.2, 0.3, 0.5)).fit(task.successful, task.failed)


def free_grad(model, X, cons):
    X = X.clone().requires_grad_(True)
    J = model.objective(X, cons)
    (g,) = torch.autograd.grad(J, X)
    mask = torch.ones(X.shape[0], dtype=torch.bool)
    mask[[i % X.shape[0] for i in cons]] = False
    return g[mask]


def test_bandwidth_two_with_laplacian(model):
    assert model.config.bandwidth == 2
    assert TLFSD(coordinates=("cartesian", "tangent")).config.bandwidth == 1


def test_reproduction_is_the_stationary_point_of_the_objective(model, task):
    # objective() evaluates J directly (stencils applied to X); reproduce() solves the assembled
    # banded system: the gradient of the first at the solution of the second must vanish
    X = model.reproduce(task.constraints)
    g = free_grad(model, X, task.constraints)
    J0 = model.objective(X, task.constraints)
    # a backward-stable solve leaves a residual of rounding times the size of the gradients that
    # cancel at the solution (the successful + elastic terms' alone, ~5e5 here): measured ~1e-11 of it
    Xg = X.clone().requires_grad_(True)
    (g0,) = torch.autograd.grad(model.objective(Xg, task.constraints, eta=0.0), Xg)
    assert float(g.abs().max()) < 1e-10 * float(g0.abs().max())
    # and it is a minimum: random free perturbations increase J
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        D = torch.randn(X.shape, generator=gen, dtype=X.dtype) * 0.01 * float(X.std())
        D[[0, -1]] = 0
        assert float(model.objective(X + D, task.constraints)) > float(J0)


def test_alpha_scale_does_not_matter(task, model):
    m2 = TLFSD(n_points=40, coordinates=ALL, alpha=(2.0, 3.0, 5.0)).fit(task.successful, task.failed)
    X1, X2 = model.reproduce(task.constraints), m2.reproduce(task.constraints)
    assert torch.allclose(X1, X2, rtol=0, atol=1e-9 * float(X1.abs().max()))


def test_equivariance_rotation_scale_translation(task, model):
    th = 0.7
    R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
    s, b = 3.5, torch.tensor([10.0, -4.0], dtype=torch.float64)

    def tf(x):
        return s * torch.as_tensor(x, dtype=torch.float64) @ R.T + b

    m2 = TLFSD(n_points=40, coordinates=ALL, alpha=(0.2, 0.3, 0.5)).fit(
        [tf(d) for d in task.successful], [tf(d) for d in task.failed])
    X1 = model.reproduce(task.constraints)
    X2 = m2.reproduce({k: tf(v) for k, v in task.constraints.items()})
    assert torch.allclose(tf(X1), X2, atol=1e-6 * s * float(X1.abs().max()))


def test_batch_equals_loop_and_penalty_close_to_exact(task, model):
    gen = torch.Generator().manual_seed(1)
    start = torch.as_tensor(task.constraints[0], dtype=torch.float64)
    starts = start + 0.05 * torch.randn(4, 2, generator=gen, dtype=torch.float64) * float(start.norm() + 1)
    goal = task.constraints[-1] if -1 in task.constraints else task.constraints[max(task.constraints)]
    Xb = model.reproduce({0: starts, -1: goal})
    for i in range(4):
        assert torch.allclose(Xb[i], model.reproduce({0: starts[i], -1: goal}), atol=1e-10)
    mp = TLFSD(n_points=40, coordinates=ALL, alpha=(0.2, 0.3, 0.5), constraint_mode="penalty", failure_strength=0.5
               ).fit(task.successful, task.failed)
    me = TLFSD(n_points=40, coordinates=ALL, alpha=(0.2, 0.3, 0.5), failure_strength=0.5
               ).fit(task.successful, task.failed)
    Xp, Xe = mp.reproduce(task.constraints), me.reproduce(task.constraints)
    assert float((Xp - Xe).abs().max()) < 1e-3 * float(Xe.abs().max())


def test_sample_covariance_matches_the_objective_hessian(task):
    m = TLFSD(n_points=12, coordinates=ALL, alpha=(0.2, 0.3, 0.5), failure_strength=0.5).fit(task.successful,
                                                                                          task.failed)
    cons = {0: task.constraints[0], -1: task.constraints[max(task.constraints)]}
    mean, cov = m.trajectory_distribution(cons)
    # J = X^T Q X - 2 q^T X: the Gaussian exp(-J / 2) has covariance Q^{-1} = 2 (d2J/dX2)^{-1} on free points
    Hs = torch.autograd.functional.hessian(lambda x: m.objective(x.reshape(12, 2), cons), mean.reshape(-1))
    free = torch.ones(12, 2, dtype=torch.bool)
    free[[0, -1]] = False
    free = free.reshape(-1)
    ref = 2 * torch.linalg.inv(Hs[free][:, free])
    assert torch.allclose(cov[free][:, free], ref, rtol=1e-7, atol=1e-12 * float(ref.abs().max()))


def test_bad_coordinates_and_alpha():
    with pytest.raises(InputError):
        TLFSD(coordinates=("cartesian", "polar"))
    with pytest.raises(InputError):
        TLFSD(coordinates=ALL, alpha=(1.0, 2.0))
    with pytest.raises(InputError):
        TLFSD(coordinates=ALL, alpha=(0.0, 1.0, 1.0))  # smoothness is relative to the Cartesian term
    with pytest.raises(InputError):
        TLFSD(coordinates=("tangent", "laplacian"))
    TLFSD(coordinates=("tangent", "laplacian"), lam=10.0)


def test_gmr_per_coordinate(model, task):
    m, c = model.gmr("successful", coordinate="tangent")
    assert m.shape == (40, 2) and c.shape == (40, 2, 2)
    with pytest.raises(InputError):
        TLFSD(n_points=40).fit(task.successful, task.failed).gmr(coordinate="laplacian")


# --------------------------------------------------------------------------- paper Fig. 6 data
@pytest.fixture(scope="module")
def fig6():
    if find_data_dir() is None:
        pytest.skip("../shared/data not found (set TLFSD_DATA): the paper's multicoordinate_2d set is needed")
    d = load_paper_data("multicoordinate_2d")
    return d, torch.tensor(d.successful), torch.tensor(d.failed)


def _scores(X, S, F):
    G = tangent_stencil(X.shape[0], last="backward")
    tan = float((stencil_apply(G, X[None]) - stencil_apply(G, S)).norm(dim=-1).mean())
    return crv_to_set(X, S), tan, float(failed_distance(X, F))


def test_fig6_multicoordinate_beats_cartesian_and_tuning_beats_paper_alpha(fig6):
    d, S, F = fig6
    # the paper's comparison, of the coordinates alone: one quadratic per set (with modes, the set-aside of
    # candidates beside a failure, tlfsd.modes.failure_side, lets the two models run through different subsets)
    cart = TLFSD(resample="time", modes="none").fit(S, F)
    Xc, ic = cart.reproduce(d.constraints, return_info=True)
    mc = TLFSD(resample="time", coordinates=ALL, alpha=(0.001, 0.009, 0.99), modes="none").fit(S, F)
    Xm, im = mc.reproduce(d.constraints, return_info=True)
    assert float(ic["constraint_error"]) < 1e-9 and float(im["constraint_error"]) < 1e-9
    crv_c, tan_c, fd_c = _scores(Xc, S, F)
    crv_m, tan_m, fd_m = _scores(Xm, S, F)
    assert crv_m < crv_c and tan_m < tan_c and fd_m >= fd_c
    res = tune(mc, d.constraints, params=("alpha", "smoothness"), steps=40, lr=0.2)
    res.apply(mc)
    Xt, it = mc.reproduce(d.constraints, return_info=True)
    crv_t, tan_t, fd_t = _scores(Xt, S, F)
    assert float(it["constraint_error"]) < 1e-9
    assert res.loss <= res.initial_loss
    assert crv_t <= crv_m and tan_t <= tan_m and fd_t >= fd_c


# --------------------------------------------------------------------------- default alpha (maximum likelihood)
@pytest.fixture(scope="module")
def default_model(task):
    return TLFSD(n_points=40, coordinates=ALL).fit(task.successful, task.failed)


def test_default_alpha_is_the_likelihood_optimum(default_model):
    pr = default_model.problem()
    a = ml_temperatures(pr)
    u = a.log().clone().requires_grad_(True)
    (g,) = torch.autograd.grad(alpha_likelihood(pr, u.exp()), u)
    assert float(g.abs().max()) < 1e-6  # nats per demo: the moment conditions E_alpha[r_k] = mean r_k hold
    f0 = float(alpha_likelihood(pr, a))
    gen = torch.Generator().manual_seed(3)
    for _ in range(5):
        d = 0.3 * torch.randn(3, generator=gen, dtype=torch.float64)
        assert float(alpha_likelihood(pr, a * d.exp())) > f0
    w = default_alpha(pr)
    assert abs(sum(w) - 1) < 1e-12 and all(x >= 0 for x in w)
    assert torch.allclose(torch.tensor(w, dtype=torch.float64), a / a.sum(), rtol=0, atol=1e-15)


def test_explicit_alpha_is_used_as_given(task, default_model):
    m = TLFSD(n_points=40, coordinates=ALL, alpha=(1.0, 1.0, 1.0)).fit(task.successful, task.failed)
    assert weights_in_force(m.problem()) == (1.0, 1.0, 1.0)
    assert weights_in_force(default_model.problem(), (0.2, 0.3, 0.5)) == (0.2, 0.3, 0.5)
    assert weights_in_force(default_model.problem()) == default_alpha(default_model.problem())
    # the default is the data-driven weights, and an override with them is the same reproduction
    a = torch.tensor(default_alpha(default_model.problem()), dtype=torch.float64)
    X0 = default_model.reproduce(task.constraints)
    X1 = default_model.reproduce(task.constraints, alpha=a)
    assert torch.allclose(X0, X1, atol=1e-9 * float(X0.abs().max()))
    assert not torch.allclose(X0, m.reproduce(task.constraints), atol=1e-6 * float(X0.abs().max()))
    assert default_alpha(TLFSD(n_points=40).fit(task.successful, task.failed).problem()) == (1.0,)


def test_default_alpha_units_rotation_translation_invariant(task, default_model):
    # fixed K: BIC's choice of K may flip on a near-tie between frames, which is the encoding's, not the rule's
    th = -1.1
    R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=torch.float64)
    m1 = TLFSD(n_points=40, coordinates=ALL, n_components=4).fit(task.successful, task.failed)
    X1 = m1.reproduce(task.constraints)
    w1 = torch.tensor(default_alpha(m1.problem()))
    for s, b in ((1e-3, torch.tensor([5.0, -3.0])), (1e3, torch.tensor([1e4, 7.0]))):
        def tf(x, s=s, b=b):
            return s * torch.as_tensor(x, dtype=torch.float64) @ R.T + b.to(torch.float64)
        m2 = TLFSD(n_points=40, coordinates=ALL, n_components=4).fit([tf(d) for d in task.successful],
                                                                      [tf(d) for d in task.failed])
        w2 = torch.tensor(default_alpha(m2.problem()))
        assert torch.allclose(w1, w2, rtol=1e-6, atol=1e-9)
        X2 = m2.reproduce({k: tf(v) for k, v in task.constraints.items()})
        assert torch.allclose(tf(X1), X2, atol=1e-5 * s * float(X1.abs().max()))


def test_default_alpha_failed_only_and_without_cartesian(task):
    m = TLFSD(n_points=40, coordinates=ALL).fit(None, task.failed)
    w = default_alpha(m.problem())
    assert len(w) == 3 and abs(sum(w) - 1) < 1e-12
    cons = {0: task.constraints[0], -1: task.constraints[max(task.constraints)]}
    assert torch.isfinite(m.reproduce(cons)).all()
    m2 = TLFSD(n_points=40, coordinates=("tangent", "laplacian"), lam=10.0).fit(task.successful, task.failed)
    assert default_alpha(m2.problem()) == (0.5, 0.5)  # no Cartesian term: the likelihood is not normalisable


@pytest.mark.xfail(reason="known gap of the maximum-likelihood default: on demos with white point noise the "
                          "tangent/Laplacian statistics change with T, so T=50 and T=200 differ by 2-5% of the "
                          "length (equal weights: 0.5%)", strict=False)
def test_default_alpha_resolution_independence():
    from toydata import arcs

    succ, fail = arcs(6, T=300)
    cons = {0: torch.tensor([0.2, 0.1]), -1: torch.tensor([10.0, 0.0])}
    Xa = TLFSD(n_points=50, coordinates=ALL).fit(succ, fail).reproduce(cons)
    Xb = TLFSD(n_points=200, coordinates=ALL).fit(succ, fail).reproduce(cons)
    idx = torch.linspace(0, 199, 50, dtype=torch.float64)
    i0 = idx.floor().long().clamp(max=198)
    f = (idx - i0)[:, None]
    Xb50 = Xb[i0] * (1 - f) + Xb[i0 + 1] * f
    length = float(torch.diff(Xa, dim=0).norm(dim=-1).sum())
    assert float((Xa - Xb50).abs().max()) < 0.01 * length


@pytest.mark.parametrize("resample", ["arclength", "time"])
def test_fig6_default_multicoordinate_beats_cartesian(fig6, resample):
    # with the library's default alpha (no hand-set weights), the
    # multi-coordinate reproduction is closer in curvature (CRV) to the nearest successful demo
    d, S, F = fig6
    Xc = TLFSD(resample=resample).fit(S, F).reproduce(d.constraints)
    Xm = TLFSD(resample=resample, coordinates=ALL).fit(S, F).reproduce(d.constraints)
    crv_c = float(curvature_difference(Xc, S).min())
    crv_m = float(curvature_difference(Xm, S).min())
    assert crv_m < crv_c, (resample, crv_m, crv_c)
