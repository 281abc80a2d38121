"""Tests of tlfsd_torch.mixture.trajectory: fit_trajectory_gmm against a hand-built fit_gmm call."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import DimensionMismatchError, InputError, NoDemonstrationsError
from tlfsd_torch.mixture import GMMParams, fit_gmm, fit_trajectory_gmm, gmr, select_n_components

FIELDS = ("weights", "means", "covariances", "active", "log_likelihood", "n_iter", "converged", "n_samples")


def demo_sets(sizes=(3, 1, 5, 2), T=40, n=2, seed=0):
    """Sets of noisy arcs, (M_i, T, n) each, sampled at t = linspace(0, 1, T)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    sets = []
    for M in sizes:
        base = np.stack([10 * t, 3 * np.sin(np.pi * t)] + [t**2] * (n - 2), -1)
        demos = [base * (1 + 0.1 * rng.standard_normal()) + 0.05 * rng.standard_normal(base.shape) for _ in range(M)]
        sets.append(torch.tensor(np.stack(demos)))
    return sets, torch.tensor(t)


def hand_built(sets, t, ppd=50.0, weights=None, isotropic=True):
    """The design matrix, weights and regulariser reference written out as TLFSD._encode did."""
    T, n = t.shape[0], sets[0].shape[-1]
    Nmax = max(s.shape[0] for s in sets) * T
    X = torch.zeros(len(sets), Nmax, 1 + n, dtype=torch.float64)
    W = torch.zeros(len(sets), Nmax, dtype=torch.float64)
    for i, s in enumerate(sets):
        N = s.shape[0] * T
        X[i, :N, 0] = t.repeat(s.shape[0])
        X[i, :N, 1:] = s.reshape(-1, n)
        per_point = 1.0 if ppd is None else ppd / T
        W[i, :N] = per_point if weights is None else (weights[i] * per_point).repeat_interleave(T)
    if not isotropic:
        return X, W, None
    Wn = W / W.sum(-1, keepdim=True)
    mu = (Wn[..., None] * X).sum(1, keepdim=True)
    var = (Wn[..., None] * (X - mu) ** 2).sum(1)
    ref = torch.cat([var[:, :1], var[:, 1:].mean(-1, keepdim=True).expand(-1, n)], -1)
    return X, W, ref.clamp_min(torch.finfo(torch.float64).tiny)


def assert_params_close(a: GMMParams, b: GMMParams, atol=1e-12):
    assert a.batch_size == b.batch_size and a.max_components == b.max_components
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        if x.is_floating_point():
            torch.testing.assert_close(x, y, rtol=0, atol=atol * max(1.0, float(y.abs().max())))
        else:
            assert torch.equal(x, y), f


def test_bic_equals_hand_built_fit_gmm():
    sets, t = demo_sets()
    X, W, ref = hand_built(sets, t)
    Ks = list(range(1, 9))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = select_n_components(fit_gmm(X, Ks, sample_weight=W, reg_covar=1e-4, reg_reference=ref), "bic",
                                   n_candidates=len(Ks))
    got = fit_trajectory_gmm(sets, t, n_components="bic")
    assert_params_close(got, want)
    assert got.n_candidates == 1
    m1, c1 = gmr(got, t)
    m2, c2 = gmr(want, t)
    assert m1.shape == (len(sets), t.shape[0], 2) and c1.shape == (len(sets), t.shape[0], 2, 2)
    torch.testing.assert_close(m1, m2, rtol=0, atol=1e-12)
    torch.testing.assert_close(c1, c2, rtol=0, atol=1e-12)


def test_fixed_k_equals_hand_built_fit_gmm():
    sets, t = demo_sets(sizes=(4, 2, 3), n=3, seed=1)
    X, W, ref = hand_built(sets, t, ppd=20.0)
    want = fit_gmm(X, 3, sample_weight=W, reg_covar=1e-3, reg_reference=ref)
    got = fit_trajectory_gmm(sets, t, n_components=3, reg_covar=1e-3, points_per_demo=20.0)
    assert_params_close(got, want)


def test_per_demo_weights_relative_regulariser():
    """GMR-wEM's setting: one set, a weight per demonstration, fit_gmm's relative regulariser."""
    sets, t = demo_sets(sizes=(4,), seed=2)
    w = [torch.tensor([0.1, 1.6, 8.1, 25.6], dtype=torch.float64)]
    X, W, _ = hand_built(sets, t, ppd=None, weights=w, isotropic=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = select_n_components(fit_gmm(X, range(1, 5), sample_weight=W, reg_covar=1e-6))
    got = fit_trajectory_gmm(sets, t, n_components="bic", k_range=(1, 4), reg_covar=1e-6, points_per_demo=None,
                             isotropic=False, sample_weight=w)
    assert_params_close(got, want)


def test_sets_are_fitted_independently_of_order():
    """No chunking or cross-talk: a permuted list of sets gives every set the same mixture.

    Discrete fields exactly; floating ones to 1e-14 relative: torch 2.14.1's batched kernels may
    round a set's covariance differently by one ulp at another batch position (seen here), while
    any cross-talk between sets would change it at the data's scale."""
    sets, t = demo_sets(sizes=(3, 1, 5, 2, 4))
    perm = [3, 0, 4, 2, 1]
    a = fit_trajectory_gmm(sets, t, n_components="bic")
    b = fit_trajectory_gmm([sets[i] for i in perm], t, n_components="bic")
    for j, i in enumerate(perm):
        for f in FIELDS:
            x, y = getattr(b, f)[j], getattr(a, f)[i]
            if x.is_floating_point():
                torch.testing.assert_close(x, y, rtol=1e-14, atol=1e-14 * float(y.abs().max()), msg=f"{f} {i}")
            else:
                assert torch.equal(x, y), (f, i)


def test_rotation_equivariance_of_isotropic_reference():
    sets, t = demo_sets(sizes=(3, 2), n=2, seed=3)
    c, s = np.cos(0.7), np.sin(0.7)
    R = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    p = fit_trajectory_gmm(sets, t, n_components=3)
    q = fit_trajectory_gmm([x @ R.T for x in sets], t, n_components=3)
    torch.testing.assert_close(q.means[..., 1:], p.means[..., 1:] @ R.T, rtol=0, atol=1e-8)
    torch.testing.assert_close(q.covariances[..., 1:, 1:], R @ p.covariances[..., 1:, 1:] @ R.T, rtol=0, atol=1e-8)


def test_errors():
    sets, t = demo_sets(sizes=(2, 3))
    with pytest.raises(NoDemonstrationsError):
        fit_trajectory_gmm([], t, n_components=2)
    with pytest.raises(DimensionMismatchError):
        fit_trajectory_gmm([sets[0], sets[1][:, :-1]], t, n_components=2)
    with pytest.raises(InputError):
        fit_trajectory_gmm(sets, t, n_components=0)
    with pytest.raises(InputError):
        fit_trajectory_gmm(sets, t, n_components="aic")
    with pytest.raises(InputError):
        fit_trajectory_gmm(sets, t, n_components="bic", k_range=(3, 2))
    with pytest.raises(InputError):
        fit_trajectory_gmm(sets, t, n_components=2, sample_weight=[torch.ones(2)])
    with pytest.raises(InputError):
        fit_trajectory_gmm(sets, t, n_components=2, reg_reference=torch.ones(3))


def test_thinned_design_keeps_every_demo_and_its_weight():
    from tlfsd_torch.mixture import trajectory_design

    gen = torch.Generator().manual_seed(0)
    T, n = 20, 2
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    big = torch.randn(25, T, n, generator=gen, dtype=torch.float64)
    small = torch.randn(4, T, n, generator=gen, dtype=torch.float64)
    w = torch.rand(25, generator=gen, dtype=torch.float64) + 0.5
    X, W = trajectory_design([big, small], t, points_per_demo=10.0, sample_weight=[w, torch.ones(4)], max_demos=10)
    X0, W0 = trajectory_design([big, small], t, points_per_demo=10.0, sample_weight=[w, torch.ones(4)])
    # the small set is untouched, bit for bit
    assert torch.equal(X[1, : 4 * T], X0[1, : 4 * T]) and torch.equal(W[1, : 4 * T], W0[1, : 4 * T])
    # the big one: stride ceil(25 / 10) = 3, every demo keeps its weight, every phase ~25 / 3 demos
    N = int((W[0] > 0).sum())
    assert N <= 10 * T + 25 and N == sum(len(range(j % 3 and 3 - j % 3, T, 3)) for j in range(25))
    rows = X[0, :N]
    for j in range(25):
        mine = torch.isin(rows[:, 1:], big[j]).all(-1)
        assert torch.allclose(W[0, :N][mine].sum(), 10.0 * w[j], rtol=1e-12)
    counts = torch.bincount(torch.round(rows[:, 0] * (T - 1)).long(), minlength=T)
    assert int(counts.min()) >= 25 // 3 and int(counts.max()) <= -(-25 // 3)
    # the weighted phase mean is unbiased: equal to the full design's
    assert torch.allclose((W[0] * X[0, :, 0]).sum() / W[0].sum(), (W0[0] * X0[0, :, 0]).sum() / W0[0].sum(),
                          rtol=0, atol=0.02)
