"""Tests of the GMM/GMR weighted-EM baseline (Argall et al. 2010)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from tlfsd_torch.baselines.base import TrajectoryLearner
from tlfsd_torch.baselines.gmr_wem import GMRwEM, paper_wem_weights
from tlfsd_torch.errors import ConstraintError, InputError, NoDemonstrationsError, NotFittedError
from tlfsd_torch.mixture import fit_gmm, gmr
from tlfsd_torch.paper.data import find_data_dir, load_paper_data


def demos(T=60):
    t = np.linspace(0.0, 1.0, T)
    base = np.stack([t, np.sin(np.pi * t)], axis=1)
    return [base + np.array([0.0, 0.1 * j]) + 0.02 * np.stack([np.zeros(T), np.sin(7 * t + j)], 1) for j in range(3)]


def stacked(ds, T):
    t = np.linspace(0.0, 1.0, T)
    return np.concatenate([np.column_stack([t, d]) for d in ds])


def test_paper_weights_and_interface():
    assert paper_wem_weights(3) == [0.1, 1.6, 8.1]
    m = GMRwEM(60, 3).fit(demos())
    assert isinstance(m, TrajectoryLearner)
    assert m.reproduce().shape == (60, 2)
    assert torch.allclose(m.demo_weights_, torch.tensor([0.1, 1.6, 8.1], dtype=torch.float64))


def test_equal_weights_equal_plain_em():
    ds, T = demos(), 60
    m = GMRwEM(T, 4, weights=[3.0, 3.0, 3.0]).fit(ds)
    p = fit_gmm(stacked(ds, T), 4)
    for a in ("weights", "means", "covariances"):
        assert torch.allclose(getattr(m.params_, a), getattr(p, a), atol=1e-8, rtol=0)
    ref = gmr(p, torch.linspace(0, 1, T, dtype=torch.float64))[0][0]
    assert torch.allclose(m.reproduce(), ref, atol=1e-8, rtol=0)


def test_weight_two_equals_duplicate():
    ds, T = demos(), 60
    a = GMRwEM(T, 4, weights=[1.0, 2.0, 1.0]).fit(ds).reproduce()
    b = GMRwEM(T, 4, weights=[1.0, 1.0, 1.0, 1.0]).fit([ds[0], ds[1], ds[1], ds[2]]).reproduce()
    assert torch.allclose(a, b, atol=1e-8, rtol=0)


def test_heavier_weight_pulls_towards_demo():
    ds, T = demos(), 60
    eq = GMRwEM(T, 3, weights=[1.0, 1.0, 1.0]).fit(ds).reproduce().numpy()
    heavy = GMRwEM(T, 3, weights=[1.0, 1.0, 20.0]).fit(ds).reproduce().numpy()
    d_eq, d_heavy = np.abs(eq - ds[2]).mean(), np.abs(heavy - ds[2]).mean()
    assert d_heavy < 0.5 * d_eq


def test_bic_and_constraints():
    ds = demos()
    m = GMRwEM(60, "bic", max_components=4).fit(ds)
    assert 1 <= int(m.params_.n_components()[0]) <= 4
    X = m.reproduce()
    with pytest.warns(UserWarning, match="no constraints"):
        Xc = m.reproduce({0: [0.0, 5.0]})
    assert torch.equal(X, Xc)
    s = GMRwEM(60, "bic", max_components=4, constraint_mode="shift").fit(ds)
    Xs = s.reproduce({0: [0.0, 5.0], -1: torch.tensor([[1.0, 1.0], [2.0, 2.0]])})
    assert Xs.shape == (2, 60, 2)
    assert torch.allclose(Xs[:, 0], torch.tensor([0.0, 5.0], dtype=torch.float64).expand(2, 2))
    assert torch.allclose(Xs[1, -1], torch.tensor([2.0, 2.0], dtype=torch.float64))
    with pytest.raises(ConstraintError):
        s.reproduce({30: [0.0, 0.0]})


def test_errors():
    with pytest.raises(NotFittedError):
        GMRwEM().reproduce()
    with pytest.raises(NoDemonstrationsError):
        GMRwEM().fit([], failed=demos())
    with pytest.raises(InputError, match="weights"):
        GMRwEM(60, 2, weights=[1.0]).fit(demos())
    with pytest.raises(InputError):
        GMRwEM(60, 2, weights=[1.0, -1.0, 1.0]).fit(demos())
    with pytest.raises(InputError):
        GMRwEM(n_components=0)


@pytest.mark.skipif(find_data_dir() is None, reason="../shared/data (paper demonstrations) is absent")
def test_pushing_2d_ends_level():
    """The paper: wEM needs 3 successful demos to end level. Checks what the data shows."""
    d = load_paper_data("pushing_2d")
    S, F = d.successful, d.failed  # recording order: failed_0..2, then successful_0..2
    T = S.shape[1]
    tail = slice(int(round(0.8 * T)), T)
    lo, hi = S[:, tail, 1].min(), S[:, tail, 1].max()
    print(f"\npushing_2d band of the successful demos' y over the last 20%: [{lo:.4f}, {hi:.4f}]")

    def tail_y(successful, include_failed):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = GMRwEM(T, 6, include_failed=include_failed).fit(list(successful), failed=list(F))
        y = m.reproduce().numpy()[tail, 1]
        inside = bool((y >= lo).all() and (y <= hi).all())
        return y.min(), y.max(), inside

    res = {}
    for inc in (False, True):
        for k in (1, 3):
            ymin, ymax, inside = tail_y(S[:k], inc)
            res[inc, k] = (ymin, ymax, inside)
            what = "3 failed (older) + " if inc else ""
            print(f"wEM on {what}{k} successful, weights n**4/10: tail y in [{ymin:.4f}, {ymax:.4f}], "
                  f"within band: {inside} (below by {max(lo - ymin, 0):.4f}, above by {max(ymax - hi, 0):.4f})")
    # what the data shows: with 3 successful demos the mean ends level, with or without the failed ones
    assert res[False, 3][2] and res[True, 3][2]
    # with the failed demos as older demos and only 1 successful, the end rises above the band
    assert res[True, 1][1] > hi
