"""Tests of the discrete DMP baseline (Pastor et al. 2009)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.baselines.base import TrajectoryLearner
from tlfsd_torch.baselines.dmp import DMP
from tlfsd_torch.errors import ConstraintError, NoDemonstrationsError, NotFittedError
from tlfsd_torch.paper.data import find_data_dir, load_paper_data


def synthetic_demo(T=100):
    t = np.linspace(0.0, 1.0, T)
    return np.stack([np.sin(3 * t) + 0.3 * t, t**2 - 0.5 * np.sin(5 * t)], axis=1)


def size(y):
    return float(np.ptp(y, axis=0).max())


def test_interface_and_shapes():
    d = DMP(n_points=50).fit([synthetic_demo(80)], failed=[synthetic_demo(80) + 1])
    assert isinstance(d, TrajectoryLearner)
    assert d.reproduce().shape == (50, 2)
    assert d.reproduce({0: torch.zeros(3, 2)}).shape == (3, 50, 2)
    assert d.D == pytest.approx(2 * np.sqrt(d.K))


def test_reproduces_demo_with_its_own_start_and_goal():
    y = synthetic_demo()
    for method, tol in (("lstsq", 0.01), ("lwr", 0.05)):
        X = DMP(fit_method=method).fit([y]).reproduce({0: y[0], -1: y[-1]}).numpy()
        err = np.abs(X - y).max() / size(y)
        print(f"{method}: max error / demo size = {err:.4f}")
        assert err < tol


@pytest.mark.skipif(find_data_dir() is None, reason="../shared/data (paper demonstrations) is absent")
def test_reproduces_writing_demo():
    y = load_paper_data("writing_2d").successful[0]
    X = DMP().fit([y]).reproduce().numpy()
    err = np.abs(X - y).max() / size(y)
    print(f"writing_2d: max error / demo size = {err:.4f}")
    assert err < 0.02


def test_reaches_goal():
    y = synthetic_demo()
    d = DMP().fit([y])
    X = d.reproduce().numpy()
    assert np.linalg.norm(X[-1] - y[-1]) / size(y) < 1e-3
    # a new goal: integrated past tau the system settles on it
    g = y[-1] + np.array([0.7, -0.4])
    Xg = d.rollout(y[0], g, n_steps=3 * d.n_points)[0].numpy()
    assert np.linalg.norm(Xg[-1] - g) / size(y) < 1e-3
    assert np.linalg.norm(d.reproduce({-1: g}).numpy()[-1] - g) / size(y) < 1e-2


def test_translation_equivariance_and_smooth_adaptation():
    y = synthetic_demo()
    d = DMP().fit([y])
    s, g = y[0] + np.array([0.2, 0.1]), y[-1] + np.array([-0.3, 0.25])
    X = d.reproduce({0: s, -1: g})
    v = torch.tensor([5.0, -3.0], dtype=torch.float64)
    Xv = d.reproduce({0: torch.as_tensor(s) + v, -1: torch.as_tensor(g) + v})
    assert torch.allclose(Xv, X + v, atol=1e-8, rtol=0)
    assert torch.allclose(X[0], torch.as_tensor(s))
    # smooth: no step larger than a few times the demo's largest step
    step = torch.linalg.vector_norm(torch.diff(X, dim=0), dim=-1).max()
    assert step < 3 * np.linalg.norm(np.diff(y, axis=0), axis=-1).max()


def test_batch_equals_loop():
    y = synthetic_demo()
    d = DMP().fit([y])
    rng = np.random.default_rng(0)
    S = torch.as_tensor(y[0] + rng.normal(size=(4, 2)))
    G = torch.as_tensor(y[-1] + rng.normal(size=(4, 2)))
    Xb = d.reproduce({0: S, -1: G})
    for b in range(4):
        assert torch.allclose(Xb[b], d.reproduce({0: S[b], -1: G[b]}), atol=1e-12, rtol=0)
    Xg = d.reproduce({-1: G})  # start the demo's, batched goal
    assert Xg.shape == (4, 100, 2) and torch.allclose(Xg[:, 0], torch.as_tensor(y[0]).expand(4, 2))


def test_errors():
    with pytest.raises(NotFittedError):
        DMP().reproduce()
    with pytest.raises(NoDemonstrationsError):
        DMP().fit([], failed=[synthetic_demo()])
    d = DMP().fit([synthetic_demo()])
    with pytest.raises(ConstraintError, match="start .* and a goal"):
        d.reproduce({50: [0.0, 0.0]})
    with pytest.raises(ConstraintError):
        d.reproduce({0: [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError):
        DMP(K=-1.0)
