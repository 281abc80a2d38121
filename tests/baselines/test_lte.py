"""Laplacian Trajectory Editing (Nierhoff et al. 2016): known answers and the paper's Table I row."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.baselines.base import TrajectoryLearner
from tlfsd_torch.baselines.lte import LTE
from tlfsd_torch.errors import ConstraintError, NoDemonstrationsError, NotFittedError
from tlfsd_torch.metrics import curvature_difference, sse, swept_error_area
from tlfsd_torch.paper.data import find_data_dir, load_paper_data


def demo(T=60, n=2):
    t = np.linspace(0, 1, T)
    cols = [np.cos(3 * t) * (1 + t), np.sin(2 * t) + t**2, t * (1 - t)][:n]
    return np.stack(cols, 1)


def ref_lte(D, cons):
    """Independent NumPy reference: exact elimination solved by lstsq on the free points."""
    T = len(D)
    L = 2 * np.eye(T) - np.eye(T, k=1) - np.eye(T, k=-1)
    L[0, :2] = [2, -2]
    L[-1, -2:] = [-2, 2]
    idx = sorted(i % T for i in cons)
    C = np.array([cons[i] if i in cons else cons[i - T] for i in idx])
    free = [i for i in range(T) if i not in idx]
    X = np.empty_like(D)
    X[idx] = C
    X[free] = np.linalg.lstsq(L[:, free], L @ D - L[:, idx] @ C, rcond=None)[0]
    return X


@pytest.mark.parametrize("weight", [None, 1e9])
@pytest.mark.parametrize("n", [2, 3])
def test_own_endpoints_return_the_demo(weight, n):
    D = demo(n=n)
    m = LTE(60, resample="time", weight=weight).fit(successful=[D])
    X = m.reproduce({0: D[0], -1: D[-1]})
    assert X.shape == D.shape and X.dtype == torch.float64
    np.testing.assert_allclose(X.numpy(), D, atol=1e-8)
    X = m.reproduce({0: D[0], 25: D[25], -1: D[-1]})
    np.testing.assert_allclose(X.numpy(), D, atol=1e-8)


@pytest.mark.parametrize("weight", [None, 1e9])
def test_matches_reference_and_meets_constraints(weight):
    D = demo()
    cons = {0: np.array([0.5, -1.0]), 30: np.array([1.0, 2.0]), -1: np.array([2.0, 2.5])}
    X = LTE(60, resample="time", weight=weight).fit(successful=[D]).reproduce(cons).numpy()
    np.testing.assert_allclose(X, ref_lte(D, cons), atol=1e-6 if weight else 1e-10)
    tol = 1e-6 if weight else 1e-12
    for i, c in cons.items():
        np.testing.assert_allclose(X[i], c, atol=tol)


def test_translation_equivariance():
    D = demo()
    m = LTE(60, resample="time").fit(successful=[D])
    cons = {0: np.array([0.5, -1.0]), -1: np.array([2.0, 2.5])}
    v = np.array([10.0, -3.0])
    X = m.reproduce(cons)
    Xv = m.reproduce({k: c + v for k, c in cons.items()})
    np.testing.assert_allclose(Xv.numpy(), X.numpy() + v, atol=1e-10)
    # one pinned point: the demo translated
    Y = m.reproduce({10: D[10] + v}).numpy()
    np.testing.assert_allclose(Y, D + v, atol=1e-10)


def test_batched_constraints_equal_loop():
    D = demo()
    m = LTE(60).fit(successful=[D], failed=[D + 1])
    starts = np.array([[0.0, 0.0], [1.0, -1.0], [2.0, 0.5], [-1.0, 3.0]])
    goal = np.array([2.0, 2.5])
    Xb = m.reproduce({0: starts, -1: goal})
    assert Xb.shape == (4, 60, 2)
    for b in range(4):
        torch.testing.assert_close(Xb[b], m.reproduce({0: starts[b], -1: goal}), rtol=0, atol=1e-12)


def test_interface_resampling_and_errors():
    D = demo(T=137)
    m = LTE(50)
    assert isinstance(m, TrajectoryLearner)
    with pytest.raises(NotFittedError):
        m.reproduce({0: D[0]})
    with pytest.raises(NoDemonstrationsError):
        m.fit(successful=None, failed=[D])
    m.fit(successful=[D, D * 2])  # keeps the first successful demo only, resampled to 50 points
    assert m.demo.shape == (50, 2)
    np.testing.assert_allclose(m.reproduce().numpy(), m.demo.numpy())
    np.testing.assert_allclose(m.demo[[0, -1]].numpy(), D[[0, -1]], atol=1e-12)
    with pytest.raises(ConstraintError):
        m.reproduce({50: D[0]})
    with pytest.raises(ConstraintError):
        m.reproduce({0: np.zeros(3)})


@pytest.mark.skipif(find_data_dir() is None, reason="paper data ../shared/data is absent (set TLFSD_DATA)")
def test_paper_table_I_lte_row():
    """Table I, LTE row: SSE(mean) 154.0, SEA 5.58, CRV 1.0 against the successful writing demo."""
    d = load_paper_data("writing_2d")
    D = d.successful[0]
    m = LTE(100, resample="time").fit(successful=[D], failed=d.failed)
    np.testing.assert_array_equal(m.demo.numpy(), D)  # "time" at 100 points leaves the demo as is
    assert sorted(d.constraints) == [0, 99]
    X = m.reproduce(d.constraints)
    for i, c in d.constraints.items():
        np.testing.assert_allclose(X[i].numpy(), c, atol=1e-12)
    assert sse(X, D).item() == pytest.approx(154.0, abs=0.05)
    assert swept_error_area(X, D).item() == pytest.approx(5.58, abs=0.01)
    assert curvature_difference(X, D).item() == pytest.approx(1.0, abs=0.05)
