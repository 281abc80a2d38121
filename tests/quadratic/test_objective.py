"""Objective assembly: stencils and banded quadratics against dense matrices."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.quadratic.objective import (
    elastic_band,
    identity_stencil,
    laplacian_stencil,
    quadratic_band,
    quadratic_value,
    stencil_apply,
    tangent_stencil,
)
from tlfsd_torch.quadratic.solver import band_to_dense


def random_spd(T, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(T, n, n, generator=g, dtype=torch.float64)
    return A @ A.transpose(-1, -2) + 0.1 * torch.eye(n, dtype=torch.float64)


def test_stencil_matrices_match_the_paper():
    T = 6
    G = tangent_stencil(T).dense().numpy()
    Gref = -np.eye(T) + np.eye(T, k=1)
    np.testing.assert_array_equal(G, Gref)  # forward differences, last row -1
    L = laplacian_stencil(T).dense().numpy()
    Lref = 2 * np.eye(T) - np.eye(T, k=1) - np.eye(T, k=-1)
    Lref[0, :2] = [2, -2]
    Lref[-1, -2:] = [-2, 2]
    np.testing.assert_array_equal(L, Lref / 2)
    np.testing.assert_array_equal(laplacian_stencil(T, halved=False).dense().numpy(), Lref)


@pytest.mark.parametrize("make", [identity_stencil, tangent_stencil, laplacian_stencil])
def test_stencil_apply_equals_dense(make):
    T, n = 9, 3
    st = make(T)
    X = torch.randn(2, T, n, dtype=torch.float64)
    np.testing.assert_allclose(stencil_apply(st, X).numpy(), (st.dense() @ X).numpy(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("make", [identity_stencil, tangent_stencil, laplacian_stencil])
def test_quadratic_band_equals_dense_form(make):
    T, n = 8, 2
    st = make(T)
    P = random_spd(T, n)
    m = torch.randn(T, n, dtype=torch.float64)
    w = torch.rand(T, dtype=torch.float64)
    Qb, q = quadratic_band(st, P, m, w, p=2)
    M = np.kron(st.dense().numpy(), np.eye(n))
    Pd = np.zeros((T * n, T * n))
    for t in range(T):
        Pd[t * n:(t + 1) * n, t * n:(t + 1) * n] = w[t].item() * P[t].numpy()
    Qd = M.T @ Pd @ M
    qd = M.T @ Pd @ m.numpy().ravel()
    np.testing.assert_allclose(band_to_dense(Qb).numpy(), Qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q.numpy().ravel(), qd, rtol=1e-12, atol=1e-12)
    # the value agrees with x'Qx - 2q'x + m'Pm
    X = torch.randn(T, n, dtype=torch.float64)
    x = X.numpy().ravel()
    const = sum(w[t].item() * m[t].numpy() @ P[t].numpy() @ m[t].numpy() for t in range(T))
    assert float(quadratic_value(st, P, m, X, w)) == pytest.approx(x @ Qd @ x - 2 * qd @ x + const, rel=1e-10)


def test_elastic_band():
    T, n = 7, 3
    Qb = elastic_band(T, n, 4.0, p=1)
    D = np.diff(np.eye(T), axis=0)
    np.testing.assert_allclose(band_to_dense(Qb).numpy(), 2.0 * np.kron(D.T @ D, np.eye(n)), atol=1e-14)
    batched = elastic_band(T, n, torch.tensor([1.0, 2.0], dtype=torch.float64), p=2)
    assert batched.shape == (2, T, 3, n, n)
    torch.testing.assert_close(batched[1], 2 * batched[0])
