"""The default smoothness chosen from the data (tlfsd_torch.tlfsd.smoothing), against direct computations."""

import math

import numpy as np
import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.geometry import random_rotation
from tlfsd_torch.tasks import make_task
from tlfsd_torch.tlfsd.smoothing import GRID, tube_excess
from tlfsd_torch.tlfsd.terms import mode_smoothness


def _excess_by_dense_solve(model: TLFSD, mode: int, s: float) -> float:
    """Independently, in numpy: the success-only cost ``sum_t (x_t - mu_t)^T P_t (x_t - mu_t) +
    (lambda / 2) sum_t |x_t - x_{t-1}|^2`` with ``lambda = s (T - 1)^2 / s2`` as one dense matrix, each
    member demo's own ends pinned by elimination, solved densely; then the tube point by point."""
    st = model.fitted()
    mean, cov = (v.numpy() for v in model.gmr("successful", mode))
    T, n = mean.shape
    P = np.linalg.inv(cov)
    S = st.successful.numpy()[list(st.encodings.modes[mode].members)]
    d2 = lambda X: np.einsum("ti,tij,tj->t", X - mean, P, X - mean)  # noqa: E731
    radius2 = max(d2(D).max() for D in S)
    lam = s * (T - 1) ** 2 / np.mean(np.diagonal(cov, axis1=1, axis2=2))
    D1 = np.diff(np.eye(T), axis=0)
    H = np.zeros((T * n, T * n))
    for t in range(T):
        H[t * n:(t + 1) * n, t * n:(t + 1) * n] = P[t]
    H += lam / 2 * np.kron(D1.T @ D1, np.eye(n))
    q = np.concatenate([P[t] @ mean[t] for t in range(T)])
    free = np.r_[n:(T - 1) * n]
    pinned = np.r_[:n, (T - 1) * n:T * n]
    worst = 0.0
    for D in S:
        x = np.zeros(T * n)
        x[pinned] = np.r_[D[0], D[-1]]
        x[free] = np.linalg.solve(H[np.ix_(free, free)], q[free] - H[np.ix_(free, pinned)] @ x[pinned])
        worst = max(worst, d2(x.reshape(T, n)).max() / radius2)
    return worst


@pytest.fixture(scope="module")
def near_miss():
    task = make_task("near_miss", 11, n=2)
    return task, TLFSD(n_points=60).fit(task.successful, task.failed)


def test_auto_is_the_largest_grid_value_that_keeps_the_tube(near_miss):
    _, model = near_miss
    chosen = mode_smoothness(model.problem())
    assert len(chosen) == len(model.fitted().encodings.modes)
    s = chosen[0]
    assert s in GRID and s < GRID[0]  # a near miss: the fixed default would pull the plan out of the tube
    assert _excess_by_dense_solve(model, 0, s) <= 1 + 1e-6
    larger = GRID[GRID.index(s) - 1]
    assert _excess_by_dense_solve(model, 0, larger) > 1  # the next larger value leaves it: the largest that keeps it
    # the reproduction uses it: info's lambda is the formula's at the chosen smoothness
    X, info = model.reproduce(near_miss[0].constraints, return_info=True)
    used = chosen[int(info["mode"])]
    cov = model.gmr("successful", int(info["mode"]))[1]
    lam = used * (model.n_points - 1) ** 2 / float(torch.diagonal(cov, dim1=-2, dim2=-1).mean())
    assert math.isclose(float(info["smoothness"]), lam, rel_tol=1e-12)


def test_auto_is_free_of_units_rotations_and_translations(near_miss):
    task, model = near_miss
    R = random_rotation(np.random.default_rng(3), 2)
    move = lambda D: 250.0 * np.asarray(D) @ R.T + np.array([3e3, -40.0])  # noqa: E731
    other = TLFSD(n_points=60).fit([move(D) for D in task.successful], [move(D) for D in task.failed])
    assert mode_smoothness(other.problem()) == mode_smoothness(model.problem())


def test_a_given_smoothness_is_used_as_is_and_bad_values_are_refused(near_miss):
    task, model = near_miss
    fixed = TLFSD(n_points=60, smoothness=0.01).fit(task.successful, task.failed)
    assert set(mode_smoothness(fixed.problem())) == {0.01}
    assert TLFSD().smoothness == "auto" and TLFSD(**TLFSD().hyperparameters()).smoothness == "auto"
    for bad in ("fast", -1.0, math.nan):
        with pytest.raises(InputError, match="smoothness"):
            TLFSD(smoothness=bad)
    # a tensor per call stays differentiable with the auto default configured
    s = torch.tensor(0.004, dtype=torch.float64, requires_grad=True)
    X = model.reproduce(task.constraints, smoothness=s)
    (g,) = torch.autograd.grad(X.square().sum(), s)
    assert torch.isfinite(g) and float(g) != 0.0


def test_tube_excess_equals_a_direct_formula():
    g = torch.Generator().manual_seed(0)
    X = torch.randn(4, 7, 3, generator=g, dtype=torch.float64)
    mean = torch.randn(7, 3, generator=g, dtype=torch.float64)
    A = torch.randn(7, 3, 3, generator=g, dtype=torch.float64)
    P = A @ A.transpose(-1, -2) + torch.eye(3, dtype=torch.float64)
    want = [max(float((x - m) @ p @ (x - m)) for x, m, p in zip(Xi, mean, P, strict=True)) / 2.5 for Xi in X]
    np.testing.assert_allclose(tube_excess(X, mean, P, 2.5).numpy(), want, rtol=1e-12)
