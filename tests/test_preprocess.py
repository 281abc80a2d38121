"""Resampling and demonstration-set validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import DimensionMismatchError, InputError, NonFiniteInputError, TooFewPointsError
from tlfsd_torch.preprocess import as_demo_set, resample


def test_arclength_resampling_is_uniform_in_length_and_keeps_ends():
    s = np.linspace(0, 1, 400) ** 3  # very uneven speed
    demo = torch.as_tensor(np.stack([np.cos(np.pi * s), np.sin(np.pi * s)], -1))
    X = resample(demo, 50, "arclength")
    seg = torch.linalg.vector_norm(torch.diff(X, dim=0), dim=-1)
    assert seg.std() / seg.mean() < 1e-3
    torch.testing.assert_close(X[0], demo[0])
    torch.testing.assert_close(X[-1], demo[-1])


def test_time_resampling_identity_and_custom():
    demo = torch.randn(30, 3, dtype=torch.float64)
    torch.testing.assert_close(resample(demo, 30, "time"), demo)
    out = resample(demo, 10, lambda d, T: d[:T])
    torch.testing.assert_close(out, demo[:10])
    with pytest.raises(InputError):
        resample(demo, 10, lambda d, T: d[: T - 1])
    with pytest.raises(InputError, match="unknown resampler"):
        resample(demo, 10, "spline")


def test_stationary_demo_does_not_produce_nan():
    demo = torch.ones(20, 2, dtype=torch.float64)
    assert torch.isfinite(resample(demo, 50)).all()


def test_demo_set_validation():
    S = as_demo_set([np.zeros((10, 2)), np.ones((25, 2))], name="successful", n_points=15)
    assert S.shape == (2, 15, 2)
    assert as_demo_set(np.zeros((3, 10, 2)), name="successful", n_points=10).shape == (3, 10, 2)
    assert as_demo_set(None, name="failed", n_points=10, n_dims=2).shape == (0, 10, 2)
    with pytest.raises(DimensionMismatchError):
        as_demo_set([np.zeros((10, 2)), np.zeros((10, 3))], name="successful", n_points=10)
    with pytest.raises(TooFewPointsError):
        as_demo_set([np.zeros((1, 2))], name="failed", n_points=10)
    with pytest.raises(NonFiniteInputError):
        as_demo_set([np.full((5, 2), np.inf)], name="failed", n_points=10)
    with pytest.raises(InputError):
        as_demo_set("abc", name="failed", n_points=10)
