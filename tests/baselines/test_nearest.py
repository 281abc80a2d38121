"""The single-demo baseline NearestDemo: the nearest successful demo, warped through the constraints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.baselines import NearestDemo
from tlfsd_torch.baselines.base import TrajectoryLearner
from tlfsd_torch.baselines.nearest import warp_through
from tlfsd_torch.errors import NoDemonstrationsError, NotFittedError, TooFewPointsError


def demos(T=50, n=3):
    t = np.linspace(0, 1, T)[:, None]
    base = np.concatenate([np.cos(3 * t), np.sin(2 * t) + t ** 2, t * (1 - t)], 1)[:, :n]
    return [base + k * np.ones(n) + 0.1 * k * np.sin(5 * t) for k in range(3)]


def test_is_a_trajectory_learner_and_ignores_failed():
    m = NearestDemo(50, resample="time").fit(demos(), failed=[np.zeros((10, 3))])
    assert isinstance(m, TrajectoryLearner) and m.demos.shape == (3, 50, 3)


@pytest.mark.parametrize("idx", [(0, -1), (0, 20, 30, -1), (0,), (10, 40)])
def test_own_points_return_the_demo_itself(idx):
    D = demos()
    m = NearestDemo(50, resample="time").fit(D)
    for j, d in enumerate(D):
        X, info = m.reproduce({i: d[i] for i in idx}, return_info=True)
        assert X.dtype == torch.float64 and X.shape == d.shape
        np.testing.assert_allclose(X.numpy(), d, atol=1e-12)
        assert info["mode_members"] == (j,) and float(info["distance"][0]) == 0.0


def test_constraints_met_exactly_and_the_shape_kept_between():
    D = demos()
    m = NearestDemo(50, resample="time").fit(D)
    c = {0: D[1][0] + [0.2, -0.1, 0.0], 25: D[1][25] + [0.0, 0.3, 0.1], -1: D[1][-1] - 0.2}
    X, info = m.reproduce(c, return_info=True)
    assert info["mode_members"] == (1,)
    X = X.numpy()
    for i, p in c.items():
        np.testing.assert_array_equal(X[i], p)
    # on each segment the offset is the linear blend of its ends: second differences of X - D vanish
    E = X - D[1]
    assert np.abs(np.diff(E[:26], 2, axis=0)).max() < 1e-12
    assert np.abs(np.diff(E[25:], 2, axis=0)).max() < 1e-12


def test_offsets_held_outside_the_constrained_indices():
    D = torch.as_tensor(np.stack(demos()[:1]))
    v = D[:, [10, 30]] + torch.tensor([[[1.0, 0, 0], [0, 2.0, 0]]], dtype=D.dtype)
    X = warp_through(D, torch.tensor([10, 30]), v)
    np.testing.assert_allclose((X - D)[0, :11].numpy(), np.tile([1.0, 0, 0], (11, 1)), atol=1e-12)
    np.testing.assert_allclose((X - D)[0, 30:].numpy(), np.tile([0, 2.0, 0], (20, 1)), atol=1e-12)
    np.testing.assert_allclose((X - D)[0, 20].numpy(), [0.5, 1.0, 0], atol=1e-12)


def test_nearest_is_chosen_by_the_match_indices():
    D = demos()
    # start near demo 0, goal at demo 2's goal: all indices pick by the sum, match=(-1,) by the goal
    c = {0: D[0][0], -1: D[2][-1]}
    chosen = lambda match: NearestDemo(50, resample="time", match=match).fit(D).reproduce(
        c, return_info=True)[1]["mode_members"]
    assert chosen((-1,)) == (2,) and chosen((0,)) == (0,)


def test_batched_constraints():
    D = demos()
    m = NearestDemo(50, resample="time").fit(D)
    starts = np.stack([D[0][0], D[2][0]])
    X, info = m.reproduce({0: starts, -1: D[1][-1]}, return_info=True)
    assert X.shape == (2, 50, 3) and info["demo"].tolist() == [0, 2] and "mode_members" not in info
    np.testing.assert_array_equal(X[:, 0].numpy(), starts)
    np.testing.assert_array_equal(X[:, -1].numpy(), np.tile(D[1][-1], (2, 1)))


def test_errors():
    with pytest.raises(TooFewPointsError):
        NearestDemo(2)
    with pytest.raises(NotFittedError):
        NearestDemo().reproduce({0: [0.0, 0.0]})
    with pytest.raises(NoDemonstrationsError):
        NearestDemo().fit([])
