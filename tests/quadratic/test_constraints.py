"""Constraint parsing and exact elimination against a dense reduced solve."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import ConstraintError, NonFiniteInputError
from tlfsd_torch.quadratic.constraints import apply_exact, apply_penalty, parse_constraints
from tlfsd_torch.quadratic.solver import band_to_dense, dense_to_band


def spd_band(T, n, p, seed=0):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(T * n, T * n, generator=g, dtype=torch.float64)
    H = A @ A.T + T * n * torch.eye(T * n, dtype=torch.float64)
    # keep only the band
    idx = torch.arange(T * n) // n
    H = torch.where((idx[:, None] - idx[None, :]).abs() <= p, H, torch.zeros_like(H))
    return dense_to_band(H, n, p)


@pytest.mark.parametrize("p", [1, 2])
def test_exact_elimination_equals_dense_reduced_solve(p):
    T, n = 12, 2
    Hb = spd_band(T, n, p)
    q = torch.randn(T, n, dtype=torch.float64)
    cons = parse_constraints({0: [1.0, 2.0], 5: np.array([[0.0, 1.0], [3.0, -1.0]]), -1: [4.0, 4.0]}, T, n)
    He, rhs = apply_exact(Hb, q, cons.index, cons.value)
    X = torch.linalg.solve(band_to_dense(He), rhs.reshape(T * n, -1)).reshape(T, n, -1)
    H = band_to_dense(Hb).numpy()
    for r in range(2):
        x = np.zeros(T * n)
        fixed = np.zeros(T * n, dtype=bool)
        for i, t in enumerate(cons.index.tolist()):
            x[t * n:(t + 1) * n] = cons.value[r, i].numpy()
            fixed[t * n:(t + 1) * n] = True
        free = ~fixed
        x[free] = np.linalg.solve(H[np.ix_(free, free)], q.numpy().ravel()[free] - H[np.ix_(free, fixed)] @ x[fixed])
        np.testing.assert_allclose(X[..., r].numpy().ravel(), x, rtol=1e-10, atol=1e-12)


def test_penalty_converges_to_exact():
    T, n = 10, 2
    Hb = spd_band(T, n, 1)
    q = torch.randn(T, n, dtype=torch.float64)
    cons = parse_constraints({0: [1.0, 2.0], -1: [4.0, 4.0]}, T, n)
    He, rhs = apply_exact(Hb, q, cons.index, cons.value)
    Xe = torch.linalg.solve(band_to_dense(He), rhs.reshape(-1))
    Hp, rp = apply_penalty(Hb, q, cons.index, cons.value, 1e8)
    Xp = torch.linalg.solve(band_to_dense(Hp), rp.reshape(-1))
    assert (Xe - Xp).abs().max() < 1e-5


def test_parse_errors_and_negative_indices():
    c = parse_constraints({-1: [1.0, 2.0], 0: [0.0, 0.0]}, 10, 2)
    assert c.index.tolist() == [0, 9] and c.value.shape == (1, 2, 2) and not c.batched
    with pytest.raises(ConstraintError, match="out of range"):
        parse_constraints({10: [0.0, 0.0]}, 10, 2)
    with pytest.raises(ConstraintError, match="twice"):
        parse_constraints({9: [0.0, 0.0], -1: [1.0, 1.0]}, 10, 2)
    with pytest.raises(ConstraintError, match="batch size"):
        parse_constraints({0: np.zeros((3, 2)), -1: np.zeros((4, 2))}, 10, 2)
    with pytest.raises(NonFiniteInputError):
        parse_constraints({0: [np.nan, 0.0]}, 10, 2)
    with pytest.raises(ConstraintError, match="dict"):
        parse_constraints([0, 1], 10, 2)
    with pytest.raises(ConstraintError, match="not an array of numbers"):
        parse_constraints({0: ["a", "b"]}, 10, 2)
    with pytest.raises(ConstraintError, match="not an array of numbers"):
        parse_constraints({0: [[0.0, 1.0], [2.0]]}, 10, 2)


def test_python_lists_are_parsed_in_float64_not_through_float32():
    c = parse_constraints({0: [0.1, 1 / 3], -1: [[1e-9, 2.0]], 5: np.float32([0.1, 0.2])}, 10, 2)
    assert c.value.dtype == torch.float64
    assert c.value[0, 0].tolist() == [0.1, 1 / 3]  # exact, as Python holds them
    assert c.value[0, 2].tolist() == [1e-9, 2.0]
    assert c.value[0, 1].tolist() == [float(np.float32(0.1)), float(np.float32(0.2))]  # float32 given: kept
    assert parse_constraints({0: [1, 2]}, 10, 2, dtype=torch.float32).value.dtype == torch.float32
