"""Trajectory metrics against independent NumPy / loop implementations and known values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import DimensionMismatchError, InputError, NonFiniteInputError
from tlfsd_torch.metrics import (
    box_clearance,
    curvature_difference,
    dtw_distance,
    frechet_distance,
    sse,
    swept_error_area,
)


def curves(B=3, T=20, n=2, seed=0):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(size=(B, T, n)), axis=1)
    Y = np.cumsum(rng.normal(size=(B, T, n)), axis=1)
    return X, Y


# --- independent references -------------------------------------------------------------------

def ref_sse(X, Y, mean=True):
    s = sum(float(np.dot(x - y, x - y)) for x, y in zip(X, Y, strict=True))
    return s / X.size if mean else s


def ref_tri(p, q, r):
    a, b, c = np.linalg.norm(p - q), np.linalg.norm(q - r), np.linalg.norm(r - p)
    s = (a + b + c) / 2
    return math.sqrt(max(s * (s - a) * (s - b) * (s - c), 0.0))


def ref_sea(X, Y):
    N = len(X)
    return sum(ref_tri(X[i], X[i + 1], Y[i + 1]) + ref_tri(X[i], Y[i + 1], Y[i]) for i in range(N - 1)) / N


def ref_L(T):
    L = 2 * np.eye(T) - np.eye(T, k=1) - np.eye(T, k=-1)
    L[0, :2] = [2, -2]
    L[-1, -2:] = [-2, 2]
    return L


def ref_crv(X, Y):
    L = ref_L(len(X))
    return float(np.abs(L @ X - L @ Y).sum())


def ref_dp(X, Y, frechet):
    T, M = len(X), len(Y)
    C = np.zeros((T, M))
    for i in range(T):
        for j in range(M):
            d = np.linalg.norm(X[i] - Y[j])
            if i == 0 and j == 0:
                C[i, j] = d
                continue
            prev = min(C[i - 1, j] if i else np.inf, C[i - 1, j - 1] if i and j else np.inf,
                       C[i, j - 1] if j else np.inf)
            C[i, j] = max(d, prev) if frechet else d + prev
    return C[-1, -1]


def ref_box(X, c, h, R, samples=20001):
    t = np.linspace(0, 1, samples)[:, None]
    best = np.inf
    for p0, p1 in zip(X[:-1], X[1:], strict=True):
        P = p0 + t * (p1 - p0)
        q = (P - c) @ R
        d = np.abs(q) - h
        sd = np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0)
        best = min(best, sd.min())
    return best


# --- agreement with the references, batch = loop ----------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 3])
def test_pointwise_metrics_match_references_and_batch_equals_loop(n):
    X, Y = curves(n=n)
    for b in range(X.shape[0]):
        assert sse(X[b], Y[b]).item() == pytest.approx(ref_sse(X[b], Y[b]), rel=1e-12)
        assert sse(X[b], Y[b], reduction="sum").item() == pytest.approx(ref_sse(X[b], Y[b], False), rel=1e-12)
        assert swept_error_area(X[b], Y[b]).item() == pytest.approx(ref_sea(X[b], Y[b]), rel=1e-10)
        assert curvature_difference(X[b], Y[b]).item() == pytest.approx(ref_crv(X[b], Y[b]), rel=1e-12)
    for f in (sse, swept_error_area, curvature_difference, frechet_distance, dtw_distance):
        batch = f(torch.tensor(X), torch.tensor(Y))
        assert batch.shape == (X.shape[0],) and batch.dtype == torch.float64
        loop = torch.stack([f(X[b], Y[b]) for b in range(X.shape[0])])
        torch.testing.assert_close(batch, loop, rtol=1e-12, atol=1e-12)


def test_frechet_and_dtw_match_loop_references_with_different_lengths():
    rng = np.random.default_rng(1)
    for T, M in [(7, 7), (5, 9), (12, 4)]:
        X = rng.normal(size=(T, 2))
        Y = rng.normal(size=(M, 2))
        assert frechet_distance(X, Y).item() == pytest.approx(ref_dp(X, Y, True), rel=1e-12)
        assert dtw_distance(X, Y).item() == pytest.approx(ref_dp(X, Y, False), rel=1e-12)


def test_symmetry():
    X, Y = curves()
    for f in (sse, curvature_difference, frechet_distance, dtw_distance):
        torch.testing.assert_close(f(X, Y), f(Y, X), rtol=1e-12, atol=1e-12)
    # SEA is not symmetric in general: swapping X and Y changes the diagonal the paper's code splits
    # each quadrilateral along. It is symmetric where every quadrilateral is convex (parallel strips).
    s = np.linspace(0, 1, 9)
    A = np.stack([s, 0 * s], 1)
    B = np.stack([s, 1 + s**2], 1)
    assert swept_error_area(A, B).item() == pytest.approx(swept_error_area(B, A).item(), rel=1e-12)


# --- known values ------------------------------------------------------------------------------

def test_sea_of_unit_square_is_its_area_over_n():
    X = np.array([[0.0, 0.0], [1.0, 0.0]])
    Y = np.array([[0.0, 1.0], [1.0, 1.0]])
    assert swept_error_area(X, Y).item() * 2 == pytest.approx(1.0, abs=1e-14)
    # the same unit square refined into 11 points: total swept area 1, divided by N = 11
    s = np.linspace(0, 1, 11)
    X = np.stack([s, 0 * s], 1)
    Y = np.stack([s, 0 * s + 1], 1)
    assert swept_error_area(X, Y).item() * 11 == pytest.approx(1.0, abs=1e-12)


def test_identical_curves_give_zero():
    X, _ = curves(B=1)
    X = X[0]
    assert curvature_difference(X, X).item() == 0.0
    assert dtw_distance(X, X).item() == 0.0
    assert frechet_distance(X, X).item() == 0.0
    assert sse(X, X).item() == 0.0
    assert swept_error_area(X, X).item() == 0.0


def test_crv_is_translation_invariant_and_frechet_of_shift_is_shift():
    X, _ = curves(B=1)
    X = X[0]
    v = np.array([3.0, -4.0])
    assert curvature_difference(X, X + v).item() == pytest.approx(0.0, abs=1e-10)
    assert frechet_distance(X, X + v).item() == pytest.approx(5.0, abs=1e-12)
    assert sse(X, X + v).item() == pytest.approx(25.0 / 2, abs=1e-10)
    assert sse(X, X + v, reduction="sum").item() == pytest.approx(25.0 * len(X), abs=1e-8)


def test_box_clearance_points_segments_and_rotation():
    c, h = np.array([0.0, 0.0]), np.array([1.0, 0.5])
    # a single point outside, at a corner distance
    assert box_clearance(np.array([[4.0, 4.5]]), c, h).item() == pytest.approx(5.0, abs=1e-12)
    # a point inside: minus the depth
    assert box_clearance(np.array([[0.0, 0.1]]), c, h).item() == pytest.approx(-0.4, abs=1e-12)
    # a segment crossing with both end points outside is negative
    X = np.array([[-3.0, 0.0], [3.0, 0.0]])
    assert box_clearance(X, c, h).item() == pytest.approx(-0.5, abs=1e-9)
    # a segment passing above at height 2
    X = np.array([[-3.0, 2.0], [3.0, 2.0]])
    assert box_clearance(X, c, h).item() == pytest.approx(1.5, abs=1e-9)
    # rotated box and a random polyline against a sampled reference; batch equals loop
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    Xs, _ = curves(B=3, T=8)
    got = box_clearance(torch.tensor(Xs), c + 1.0, h * 3, R)
    for b in range(3):
        ref = ref_box(Xs[b], c + 1.0, h * 3, R)  # sampled: an upper bound, within ~1e-4 here
        assert ref - 1e-4 <= got[b].item() <= ref + 1e-12
        assert got[b].item() == pytest.approx(box_clearance(Xs[b], c + 1.0, h * 3, R).item(), abs=1e-14)


def test_box_clearance_3d():
    c, h = np.zeros(3), np.ones(3)
    X = np.array([[2.0, 2.0, 2.0], [2.0, 2.0, 3.0]])
    assert box_clearance(X, c, h).item() == pytest.approx(math.sqrt(3.0), abs=1e-12)
    X = np.array([[-2.0, 0.2, 0.3], [2.0, 0.2, 0.3]])
    assert box_clearance(X, c, h).item() == pytest.approx(-0.7, abs=1e-9)


# --- devices, dtypes and validation ------------------------------------------------------------

def test_float64_output_on_input_device():
    X = torch.zeros(5, 2, dtype=torch.float32)
    Y = torch.ones(5, 2, dtype=torch.float32)
    out = sse(X, Y)
    assert out.dtype == torch.float64 and out.device == X.device and out.shape == ()


def test_validation():
    X = np.zeros((5, 2))
    with pytest.raises(DimensionMismatchError):
        sse(X, np.zeros((6, 2)))
    with pytest.raises(DimensionMismatchError):
        frechet_distance(X, np.zeros((5, 3)))
    with pytest.raises(DimensionMismatchError):
        sse(np.zeros((2, 5, 2)), np.zeros((3, 5, 2)))
    bad = X.copy()
    bad[2, 1] = np.nan
    with pytest.raises(NonFiniteInputError):
        swept_error_area(bad, X)
    with pytest.raises(InputError):
        curvature_difference(np.zeros(5), X)
    with pytest.raises(InputError):
        sse(X, X, reduction="median")
    with pytest.raises(DimensionMismatchError):
        box_clearance(X, [0, 0, 0], [1, 1, 1])
    with pytest.raises(InputError):
        box_clearance(X, [0, 0], [1, -1])
    assert issubclass(DimensionMismatchError, ValueError)
