"""Tests of tlfsd_torch.mixture.gmr against a direct loop implementation of the formulas."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import InputError, NonFiniteInputError
from tlfsd_torch.mixture import GMR, GMMParams, fit_gmm, gmr


def random_params(B=2, K=4, D=4, seed=0, pad=0):
    rng = np.random.default_rng(seed)
    w = rng.random((B, K)) + 0.1
    w /= w.sum(-1, keepdims=True)
    mu = rng.standard_normal((B, K, D))
    A = rng.standard_normal((B, K, D, D))
    cov = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(D)
    active = np.ones((B, K), bool)
    if pad:
        w = np.concatenate([w, np.zeros((B, pad))], 1)
        mu = np.concatenate([mu, np.full((B, pad, D), 1e3)], 1)
        cov = np.concatenate([cov, np.broadcast_to(np.eye(D), (B, pad, D, D))], 1)
        active = np.concatenate([active, np.zeros((B, pad), bool)], 1)
    t = lambda a: torch.tensor(a)
    z = torch.zeros(B, dtype=torch.float64)
    return GMMParams(weights=t(w), means=t(mu), covariances=t(cov), active=t(active), log_likelihood=z,
                     n_iter=torch.zeros(B, dtype=torch.long), converged=torch.zeros(B, dtype=torch.bool),
                     n_samples=z + 1)


def gauss(x, m, S):
    d = x - m
    return np.exp(-0.5 * d @ np.linalg.inv(S) @ d) / np.sqrt(np.linalg.det(2 * np.pi * S))


def reference(w, mu, cov, ts, d, kind):
    """Loop over t and k, straight from the formulas."""
    K = len(w)
    out_m, out_c = [], []
    for t in ts:
        t = np.atleast_1d(t)
        h = np.array([w[k] * gauss(t, mu[k, :d], cov[k, :d, :d]) for k in range(K)])
        beta = h / h.sum()
        mk, Ck = [], []
        for k in range(K):
            inv = np.linalg.inv(cov[k, :d, :d])
            mk.append(mu[k, d:] + cov[k, d:, :d] @ inv @ (t - mu[k, :d]))
            Ck.append(cov[k, d:, d:] - cov[k, d:, :d] @ inv @ cov[k, :d, d:])
        m = sum(beta[k] * mk[k] for k in range(K))
        if kind == "paper":
            C = sum(beta[k] ** 2 * Ck[k] for k in range(K))
        else:
            C = sum(beta[k] * (Ck[k] + np.outer(mk[k], mk[k])) for k in range(K)) - np.outer(m, m)
        out_m.append(m)
        out_c.append(C)
    return np.array(out_m), np.array(out_c)


@pytest.mark.parametrize("kind", ["moment", "paper"])
@pytest.mark.parametrize("d", [1, 2])
def test_matches_loop_reference(kind, d):
    p = random_params()
    rng = np.random.default_rng(1)
    ts = rng.standard_normal((9, d))
    mean, cov = gmr(p, ts if d > 1 else ts[:, 0], in_dims=d, covariance=kind)
    assert mean.shape == (2, 9, 4 - d) and cov.shape == (2, 9, 4 - d, 4 - d)
    for b in range(2):
        m_ref, c_ref = reference(p.weights[b].numpy(), p.means[b].numpy(), p.covariances[b].numpy(),
                                 ts, d, kind)
        np.testing.assert_allclose(mean[b].numpy(), m_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(cov[b].numpy(), c_ref, rtol=0, atol=1e-10)


def test_batch_equals_loop_and_batched_queries():
    p = random_params(B=3)
    ts = torch.linspace(-1, 1, 11, dtype=torch.float64)
    mean, cov = gmr(p, ts)
    for b in range(3):
        mb, cb = gmr(p.select(b), ts)
        np.testing.assert_allclose(mean[b].numpy(), mb[0].numpy(), atol=1e-13)
        np.testing.assert_allclose(cov[b].numpy(), cb[0].numpy(), atol=1e-13)
    tb = torch.stack([ts, 2 * ts, ts - 0.5])[..., None]  # (B, T, 1)
    mean2, _ = gmr(p, tb)
    for b in range(3):
        np.testing.assert_allclose(mean2[b].numpy(), gmr(p.select(b), tb[b])[0][0].numpy(), atol=1e-13)


@pytest.mark.parametrize("kind", ["moment", "paper"])
def test_symmetric_psd(kind):
    p = random_params(B=2, K=5, seed=4)
    _, cov = gmr(p, torch.linspace(-3, 3, 41, dtype=torch.float64), covariance=kind)
    assert torch.equal(cov, cov.mT)
    assert (torch.linalg.eigvalsh(cov) > -1e-12).all()


def test_moment_dominates_within_component_part_and_paper():
    p = random_params(K=5, seed=5)
    ts = torch.linspace(-2, 2, 25, dtype=torch.float64)
    r = GMR(p)(ts)
    _, paper = gmr(p, ts, covariance="paper")
    d = 1
    cov = p.covariances
    A = cov[..., d:, :d] @ torch.linalg.inv(cov[..., :d, :d])
    Ck = cov[..., d:, d:] - A @ cov[..., :d, d:]
    within = torch.einsum("btk,bkij->btij", r.responsibilities, Ck)
    # moment = within + between (PSD); within >= paper because beta >= beta^2
    assert (torch.linalg.eigvalsh(r.covariance - within) > -1e-10).all()
    assert (torch.linalg.eigvalsh(within - paper) > -1e-10).all()
    np.testing.assert_allclose(r.responsibilities.sum(-1).numpy(), 1.0)


@pytest.mark.parametrize("kind", ["moment", "paper"])
def test_single_component_is_conditional_gaussian(kind):
    p = random_params(B=1, K=1, seed=7)
    mu, S = p.means[0, 0].numpy(), p.covariances[0, 0].numpy()
    ts = np.linspace(-1, 1, 5)
    mean, cov = gmr(p, ts, covariance=kind)
    for i, t in enumerate(ts):
        m_ref = mu[1:] + S[1:, :1] @ np.linalg.solve(S[:1, :1], [t - mu[0]])
        c_ref = S[1:, 1:] - S[1:, :1] @ np.linalg.solve(S[:1, :1], S[:1, 1:])
        np.testing.assert_allclose(mean[0, i].numpy(), m_ref, atol=1e-12)
        np.testing.assert_allclose(cov[0, i].numpy(), c_ref, atol=1e-12)


def test_inactive_components_are_ignored():
    p, q = random_params(seed=2), random_params(seed=2, pad=3)
    ts = torch.linspace(0, 1, 13, dtype=torch.float64)
    for kind in ("moment", "paper"):
        a, b = gmr(p, ts, covariance=kind), gmr(q, ts, covariance=kind)
        np.testing.assert_allclose(a[0].numpy(), b[0].numpy(), atol=1e-13)
        np.testing.assert_allclose(a[1].numpy(), b[1].numpy(), atol=1e-13)
    assert torch.all(GMR(q)(ts).responsibilities[..., 4:] == 0)


def test_far_queries_stay_finite():
    p = random_params()
    mean, cov = gmr(p, torch.tensor([-1e6, 1e6, 1e150], dtype=torch.float64))
    assert torch.isfinite(mean[:, :2]).all() and torch.isfinite(cov).all()
    beta = GMR(p)(torch.tensor([1e6], dtype=torch.float64)).responsibilities
    assert torch.isfinite(beta).all()
    np.testing.assert_allclose(beta.sum(-1).numpy(), 1.0)


def test_on_fitted_mixture_and_errors():
    rng = np.random.default_rng(0)
    t = np.tile(np.linspace(0, 1, 80), 3)
    X = np.stack([t, np.sin(3 * t) + 0.01 * rng.standard_normal(t.size), t**2], 1)
    p = fit_gmm(X, [3, 5])
    mean, cov = gmr(p, np.linspace(0, 1, 50))
    assert mean.shape == (2, 50, 2)
    np.testing.assert_allclose(mean[1, :, 0].numpy(), np.sin(3 * np.linspace(0, 1, 50)), atol=0.05)
    with pytest.raises(InputError):
        gmr(p, np.linspace(0, 1, 5), covariance="bogus")
    with pytest.raises(InputError):
        gmr(p, np.linspace(0, 1, 5), in_dims=3)
    with pytest.raises(InputError):
        gmr(p, np.zeros((5, 2)))
    with pytest.raises(NonFiniteInputError):
        gmr(p, [0.0, np.nan])
