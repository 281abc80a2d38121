"""The behaviour-cloning MLP baseline (tlfsd_torch.baselines.bc)."""

import numpy as np
import pytest
import torch

from tlfsd_torch.baselines.bc import MLPPolicy
from tlfsd_torch.errors import DimensionMismatchError, InputError, NonFiniteInputError


def _data(n=400, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, size=(n, 3)) * np.array([1.0, 10.0, 0.1])   # uneven units: the inputs are scaled
    W = np.array([[0.8, -0.5], [0.03, 0.06], [4.0, 2.0]])
    return X, np.tanh(X @ W)


def test_fits_a_smooth_map_and_generalises():
    X, Y = _data()
    bc = MLPPolicy(hidden=(64, 64), steps=1500, seed=0).fit(X, Y)
    Xt, Yt = _data(200, seed=1)
    err = np.sqrt(np.mean((bc.predict(Xt) - Yt) ** 2))
    baseline = np.sqrt(np.mean((Yt - Y.mean(0)) ** 2))   # predicting the mean action
    assert bc.loss_ < 1e-3 and err < 0.1 * baseline
    assert bc.predict(Xt[0]).shape == (2,) and np.all(np.abs(bc.predict(Xt)) <= 1.0)


def test_seeded_and_float64():
    X, Y = _data(100)
    a = MLPPolicy(hidden=(16,), steps=50, seed=3).fit(X, Y).predict(X)
    b = MLPPolicy(hidden=(16,), steps=50, seed=3).fit(X, Y).predict(X)
    c = MLPPolicy(hidden=(16,), steps=50, seed=4).fit(X, Y).predict(X)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-6
    assert next(MLPPolicy(hidden=(4,), steps=1).fit(X, Y).parameters()).dtype == torch.float64


def test_bad_input():
    X, Y = _data(10)
    with pytest.raises(DimensionMismatchError):
        MLPPolicy(steps=1).fit(X, Y[:5])
    with pytest.raises(NonFiniteInputError):
        MLPPolicy(steps=1).fit(np.r_[X[:9], [[np.nan, 0, 0]]], Y)
    with pytest.raises(InputError):
        MLPPolicy(hidden=())
    with pytest.raises(RuntimeError, match="not fitted"):
        MLPPolicy().predict(X)
    bc = MLPPolicy(hidden=(4,), steps=1).fit(X, Y)
    with pytest.raises(DimensionMismatchError):
        bc.predict(np.zeros(5))
