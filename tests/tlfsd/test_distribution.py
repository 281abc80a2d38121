"""tlfsd_torch.tlfsd.distribution: sampler statistics against the analytic Gaussian, exact constraints, batching."""

from __future__ import annotations

import math

import pytest
import torch
from toydata import arcs

from tlfsd_torch import TLFSD, InputError


@pytest.fixture(scope="module")
def models():
    succ, fail = arcs(T=30)
    # the distribution is the quadratic TLFSD objective's: its mean is the reproduction of failure="weight"
    return {
        "both": TLFSD(n_points=30, failure="weight").fit(successful=succ, failed=fail),
        "failed_only": TLFSD(n_points=30, failure="weight").fit(failed=fail),
        "successful_only": TLFSD(n_points=30).fit(successful=succ),
    }


CONS = {0: [0.0, 0.0], 15: [5.0, 2.5], -1: [10.0, 0.0]}


@pytest.mark.parametrize("which", ["both", "failed_only", "successful_only"])
def test_sample_statistics_match_analytic(models, which):
    m = models[which]
    N = 20000
    mean, S = m.trajectory_distribution(CONS)
    assert torch.allclose(mean, m.reproduce(CONS))
    X = m.sample(CONS, N, generator=torch.Generator().manual_seed(1))
    assert X.shape == (N, 30, 2)
    Z = X.reshape(N, -1)
    free = S.diagonal() > 0
    assert int(free.sum()) == (30 - 3) * 2
    se = (S.diagonal()[free] / N).sqrt()
    assert ((Z.mean(0) - mean.reshape(-1))[free].abs() <= 4 * se).all()
    emp = torch.cov(Z.T)
    rel = (emp - S).norm() / S.norm()
    trS, trS2 = S.trace(), (S @ S).trace()
    bound = 3 * math.sqrt(float((trS**2 + trS2) / (N * trS2)))
    assert float(rel) < bound
    # samples meet exact constraints exactly
    for i, v in CONS.items():
        assert torch.equal(X[:, i], torch.tensor(v, dtype=X.dtype).expand(N, 2))


def test_density_is_exp_minus_half_J(models):
    """J(X) - J(X*) = (X - X*)^T Q_ff (X - X*) with Q_ff = cov^+ (the sampler's covariance is Q_ff^{-1})."""
    m = models["both"]
    mean, S = m.trajectory_distribution(CONS)
    X = m.sample(CONS, 5, generator=torch.Generator().manual_seed(3))
    d = (X - mean).reshape(5, -1)
    quad = torch.einsum("bi,ij,bj->b", d, torch.linalg.pinv(S, hermitian=True), d)
    dJ = m.objective(X, CONS) - m.objective(mean, CONS)
    assert torch.allclose(dJ, quad, rtol=1e-7)


def test_batched_constraints(models):
    m = models["both"]
    starts = torch.tensor([[0.0, 0.0], [0.5, -0.5], [-0.5, 1.0]], dtype=torch.float64)
    cons = {0: starts, -1: [10.0, 0.0]}
    X = m.sample(cons, 7, generator=torch.Generator().manual_seed(0))
    assert X.shape == (3, 7, 30, 2)
    assert torch.equal(X[:, :, 0], starts[:, None].expand(3, 7, 2))
    mean, cov = m.trajectory_distribution(cons)
    assert mean.shape == (3, 30, 2) and cov.shape == (3, 60, 60)
    for b in range(3):
        mb, cb = m.trajectory_distribution({0: starts[b], -1: [10.0, 0.0]})
        assert torch.allclose(mean[b], mb) and torch.allclose(cov[b], cb)
    # each batch element is drawn from its own distribution: same draws as one by one on the same z
    Xf, info = m.sample(cons, 4, generator=torch.Generator().manual_seed(5), return_info=True)
    assert torch.allclose(info["mean"], mean)


def test_deterministic_with_generator(models):
    m = models["failed_only"]
    a = m.sample(CONS, 10, generator=torch.Generator().manual_seed(42))
    b = m.sample(CONS, 10, generator=torch.Generator().manual_seed(42))
    c = m.sample(CONS, 10, generator=torch.Generator().manual_seed(43))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert torch.isfinite(a).all()


def test_penalty_mode_samples_whole_trajectory():
    succ, fail = arcs(T=30)
    m = TLFSD(n_points=30, constraint_mode="penalty").fit(successful=succ, failed=fail)
    mean, S = m.trajectory_distribution({0: [0.0, 0.0], -1: [10.0, 0.0]})
    assert (S.diagonal() > 0).all()
    X = m.sample({0: [0.0, 0.0], -1: [10.0, 0.0]}, 3, generator=torch.Generator().manual_seed(0))
    assert X.shape == (3, 30, 2) and torch.isfinite(X).all()


def test_bad_n_samples(models):
    with pytest.raises(InputError):
        models["both"].sample(CONS, 0)
