"""Chunked EM (tlfsd_torch.mixture.chunks / chunked) equals the batched one-chunk path to 1e-10."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import InputError
from tlfsd_torch.mixture import GMMParams, fit_gmm, fit_trajectory_gmm
from tlfsd_torch.mixture.chunked import ChunkedEM
from tlfsd_torch.mixture.chunks import BATCHED_MAX_ROWS, plan_chunks
from tlfsd_torch.mixture.em import EM

FLOATS = ("weights", "means", "covariances", "log_likelihood", "n_samples")
EXACT = ("active", "n_iter", "converged")


def two_mode_sets(sizes=(6, 2, 4), T=50, n=2, seed=0):
    """Sets of demos (M_i, T, n) that pass an obstacle above or below (alternating), and t (T,)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    sets = []
    for M in sizes:
        demos = []
        for i in range(M):
            side = 1.0 if i % 2 == 0 else -1.0
            base = np.stack([4 * t, side * (1 + 0.1 * rng.standard_normal()) * np.sin(np.pi * t)]
                            + [0.5 * t**2] * (n - 2), -1)
            demos.append(base + 0.03 * rng.standard_normal(base.shape))
        sets.append(torch.tensor(np.stack(demos)))
    return sets, torch.tensor(t)


def design(sizes=(6, 2, 4), seed=0):
    """Batched (B, N, 3) samples (t, x, y), padded with zero-weight rows, and random weights (B, N)."""
    sets, t = two_mode_sets(sizes, seed=seed)
    T = t.shape[0]
    N = max(sizes) * T
    X = torch.zeros(len(sets), N, 3, dtype=torch.float64)
    W = torch.zeros(len(sets), N, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    for i, s in enumerate(sets):
        X[i, :s.shape[0] * T, 0] = t.repeat(s.shape[0])
        X[i, :s.shape[0] * T, 1:] = s.reshape(-1, 2)
        W[i, :s.shape[0] * T] = 0.5 + torch.rand(s.shape[0] * T, generator=g, dtype=torch.float64)
    W[0, 10:20] = 0.0  # zero weight inside a set, not only as trailing padding
    return X, W


def assert_same_fit(p: GMMParams, q: GMMParams, tol: float = 1e-10) -> None:
    """Equal selections and iteration counts; every float within ``tol`` (relative to its scale)."""
    for f in EXACT:
        assert torch.equal(getattr(p, f), getattr(q, f)), f
    for f in FLOATS:
        a, b = getattr(p, f), getattr(q, f)
        scale = float(b.abs().max())
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=0, atol=tol * max(scale, 1.0), err_msg=f)


@pytest.fixture(scope="module")
def batched_sweep():
    X, W = design()
    return X, W, fit_gmm(X, list(range(1, 7)), W, reg_covar=1e-4, chunk_size=None)


@pytest.mark.parametrize("chunk_size", [13, 97, 256, 300, 10**9])
def test_bic_sweep_weighted_padded(batched_sweep, chunk_size):
    """Chunk sizes that do and do not divide N; zero weights inside and after the sets."""
    X, W, ref = batched_sweep
    p = fit_gmm(X, list(range(1, 7)), W, reg_covar=1e-4, chunk_size=chunk_size)
    assert_same_fit(p, ref)


@pytest.mark.parametrize("kw", [
    dict(n_components=[2, 4], n_init=3),
    dict(n_components=3, init="kmeans++"),
    dict(n_components=[1, 3], init="time_bins"),
    dict(n_components=[2, 5], accelerate=False, max_iter=40),
    dict(n_components=[1, 2, 4], reg_reference=torch.tensor([1.0, 3.0, 3.0]), prune_after=None),
    dict(n_components=4, tol=0.0, max_iter=7),
], ids=["n_init", "kmeans++", "time_bins", "plain_em", "reference", "fixed_iterations"])
def test_starts_and_options(kw):
    X, W = design(seed=1)
    ref = fit_gmm(X, sample_weight=W, chunk_size=None, **kw)
    assert_same_fit(fit_gmm(X, sample_weight=W, chunk_size=71, **kw), ref)


def test_warm_start():
    X, W = design(seed=2)
    init = fit_gmm(X, 3, W, max_iter=3, chunk_size=None)
    init.active[1, 1] = False  # a non-prefix active mask
    ref = fit_gmm(X, None, W, init=init, chunk_size=None)
    assert_same_fit(fit_gmm(X, None, W, init=init, chunk_size=64), ref)


@pytest.mark.parametrize("chunk_size", [37, 400])
def test_trajectory_sets_of_different_sizes(chunk_size):
    """The TLFSD encoding: BIC sweep over padded sets with per-demo weights."""
    sets, t = two_mode_sets(sizes=(5, 1, 3, 8), seed=3)
    sw = [torch.linspace(0.5, 1.5, s.shape[0], dtype=torch.float64) for s in sets]
    kw = dict(n_components="bic", k_range=(1, 6), sample_weight=sw)
    ref = fit_trajectory_gmm(sets, t, chunk_size=None, **kw)
    assert_same_fit(fit_trajectory_gmm(sets, t, chunk_size=chunk_size, **kw), ref)


def test_set_order_does_not_matter():
    sets, t = two_mode_sets(sizes=(4, 2, 6), seed=4)
    p = fit_trajectory_gmm(sets, t, n_components="bic", k_range=(1, 5), chunk_size=50)
    q = fit_trajectory_gmm(sets[::-1], t, n_components="bic", k_range=(1, 5), chunk_size=50)
    assert_same_fit(p.select([2, 1, 0]), q, tol=1e-13)


def test_auto_chunks_large_data():
    """Above BATCHED_MAX_ROWS rows "auto" takes the chunked path; it equals the batched one."""
    sets, t = two_mode_sets(sizes=(110, 30), T=50, seed=5)
    assert sets[0].shape[0] * t.shape[0] > BATCHED_MAX_ROWS
    kw = dict(n_components="bic", k_range=(1, 4))
    assert_same_fit(fit_trajectory_gmm(sets, t, **kw), fit_trajectory_gmm(sets, t, chunk_size=None, **kw))


def test_float32():
    """The chunked path keeps the dtype (float32 rounding moves EM's stops, so no values pinned)."""
    X, W = design(seed=6)
    p = fit_gmm(X, [1, 2, 3], W, dtype=torch.float32, chunk_size=100)
    assert p.means.dtype == p.log_likelihood.dtype == torch.float32
    assert bool(torch.isfinite(p.covariances).all() & torch.isfinite(p.log_likelihood).all())
    np.testing.assert_allclose(p.weights.sum(-1).numpy(), 1.0, rtol=1e-5)


def random_em_inputs(B=3, N=230, D=3, G=5, K=4, seed=0):
    """Standardised data, weights with trailing padding, a non-prefix active mask, and parameters."""
    g = torch.Generator().manual_seed(seed)
    Xs = torch.randn(B, N, D, generator=g, dtype=torch.float64)
    w = torch.rand(B, N, generator=g, dtype=torch.float64)
    w[1, 150:] = 0.0
    active = torch.rand(B, G, K, generator=g) < 0.6
    active[..., 0] = True
    reg = torch.full((B,), 1e-3, dtype=torch.float64)
    em = EM(Xs, w, active, reg)
    R = torch.rand(B, N, G * K, generator=g, dtype=torch.float64) * em.active[:, None, :]
    eye = torch.eye(D, dtype=torch.float64).expand(B, G * K, D, D)
    prev = em.pack(torch.zeros(B, G * K, dtype=torch.float64), torch.zeros(B, G * K, D, dtype=torch.float64), eye)
    theta = em.update(R.mT @ em.Fw, prev)
    return Xs, w, active, reg, em, theta


@pytest.mark.parametrize("chunk_size", [1, 50, 10**6])
def test_statistics_of_live_mixtures(chunk_size):
    """The chunked E-step's statistics and log-likelihoods equal the batched ones on live mixtures."""
    Xs, w, active, reg, em, theta = random_em_inputs()
    cem = ChunkedEM(Xs, w, active, reg, plan_chunks(Xs, w, chunk_size, em.C))
    live = torch.rand(3, 5, generator=torch.Generator().manual_seed(1)) < 0.7
    live[0] = True
    S, ll = em.statistics(theta)
    Sc, llc = cem.statistics(theta, live)
    comp = (live[..., None] & active).reshape(3, -1)
    np.testing.assert_allclose(Sc[comp].numpy(), S[comp].numpy(), rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(llc[live].numpy(), ll[live].numpy(), rtol=1e-12)
    assert cem.statistics(theta, need_stats=False)[0] is None


def test_plan_chunks():
    X, W = design()
    assert plan_chunks(X, W, "auto", 64).batched
    assert plan_chunks(X, W, None, 64).batched
    ch = plan_chunks(X, W, 128, 64)
    assert not ch.batched
    ends = [int(torch.nonzero(W[b]).max()) + 1 for b in range(W.shape[0])]
    for b in range(W.shape[0]):  # every used row once, padding never
        rows = [(lo, hi) for sets, lo, hi in ch.spans if sets.start == b]
        assert rows[0][0] == 0 and rows[-1][1] == ends[b] == ch.end(b)
        starts = [0] + [hi for _, hi in rows[:-1]]  # contiguous
        assert all(hi - lo <= 128 and lo == prev for (lo, hi), prev in zip(rows, starts, strict=True))
    big = torch.zeros(2, BATCHED_MAX_ROWS + 1, 3, dtype=torch.float64)
    assert not plan_chunks(big, torch.ones(2, BATCHED_MAX_ROWS + 1, dtype=torch.float64), "auto", 64).batched
    for bad in (0, -3, 2.5, True, "big"):
        with pytest.raises(InputError):
            plan_chunks(X, W, bad, 64)
