"""Tests of tlfsd_torch.geometry: the oriented box and the one clearance implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tlfsd_torch.errors import DimensionMismatchError, InputError, NonFiniteInputError
from tlfsd_torch.geometry import (
    Box,
    box_tensors,
    polyline_clearance,
    random_rotation,
    segment_distance,
    segment_intersects,
    segments_clearance,
    signed_distance,
)
from tlfsd_torch.metrics import box_clearance
from tlfsd_torch.tasks import Task


def _brute_signed_distance(box: Box, P: np.ndarray, m: int = 400) -> np.ndarray:
    """Sample the box surface densely; sign from the box-frame coordinates."""
    n, h = box.n, box.half_extents
    g = np.linspace(-1.0, 1.0, m)
    faces = []
    for j in range(n):
        for sgn in (-1.0, 1.0):
            grids = np.meshgrid(*[g if k != j else np.array([sgn]) for k in range(n)], indexing="ij")
            faces.append(np.stack([x.ravel() for x in grids], axis=1) * h)
    S = np.concatenate(faces) @ box.rotation.T + box.center
    dist = np.min(np.linalg.norm(P[:, None, :] - S[None, :, :], axis=2), axis=1)
    q = (P - box.center) @ box.rotation
    inside = np.all(np.abs(q) < h, axis=1)
    return np.where(inside, -dist, dist)


@pytest.mark.parametrize("n", [2, 3])
def test_signed_distance_brute_force(n):
    rng = np.random.default_rng(11 + n)
    box = Box(rng.normal(size=n), rng.uniform(0.2, 1.0, n), random_rotation(rng, n))
    k = 41 if n == 2 else 9
    axes = [np.linspace(-2.0, 2.0, k) + c for c in box.center]
    P = np.stack([x.ravel() for x in np.meshgrid(*axes, indexing="ij")], axis=1)
    sd = box.signed_distance(P)
    m = 1000 if n == 2 else 60
    brute = _brute_signed_distance(box, P, m)
    step = 2.0 * box.half_extents.max() / (m - 1)
    assert np.all(np.sign(sd[np.abs(brute) > step]) == np.sign(brute[np.abs(brute) > step]))
    assert np.max(np.abs(sd - brute)) < step  # sampling resolution of the surface
    # inside <=> transformed coordinates inside the half extents
    q = (P - box.center) @ box.rotation
    assert np.array_equal(sd < 0, np.all(np.abs(q) < box.half_extents, axis=1))


def test_signed_distance_known_values():
    box = Box(np.zeros(2), np.array([1.0, 0.5]), np.eye(2))
    P = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5], [0.0, 0.25], [-1.0, 0.5]])
    np.testing.assert_allclose(box.signed_distance(P), [-0.5, 1.0, np.sqrt(2.0), -0.25, 0.0], atol=1e-15)


def test_clearance_detects_corner_crossing_segment():
    """A segment through a thin corner of a rotated box, with both end points (far) outside."""
    ang = np.deg2rad(30.0)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    box = Box(np.array([3.0, -1.0]), np.array([1.0, 0.4]), R)
    corner = box.center + R @ np.array([1.0, 0.4])
    outward = R @ np.array([1.0, 1.0]) / np.sqrt(2.0)
    tangent = np.array([-outward[1], outward[0]])
    for depth, crosses in [(1e-4, True), (-1e-4, False)]:
        mid = corner - depth * outward  # depth > 0: the segment's midpoint is inside
        X = np.stack([mid - 5.0 * tangent, mid + 5.0 * tangent])
        assert np.all(box.signed_distance(X) > 1.0)  # both end points far outside
        task = Task("multimodal", [X], [X], {0: X[0], -1: X[-1]}, box, 1.0)
        assert task.is_clear(X) is (not crosses)
        assert bool(box.segment_intersects(X[0], X[1])[0]) is crosses
        c = task.clearance(X)
        if crosses:
            assert c <= 0.0
        else:
            np.testing.assert_allclose(c, 1e-4, rtol=1e-6)


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(5)
    for n in (2, 3):
        box = Box(np.zeros(n), rng.uniform(0.3, 1.0, n), random_rotation(rng, n))
        P0 = rng.uniform(-2, 2, (200, n))
        P1 = rng.uniform(-2, 2, (200, n))
        t = np.linspace(0.0, 1.0, 20001)
        dense = np.array([box.signed_distance(a + t[:, None] * (b - a)).min() for a, b in zip(P0, P1, strict=True)])
        exact = box.segment_distance(P0, P1)
        assert np.all(exact <= dense + 1e-12)
        # 1-Lipschitz: dense sampling overestimates the minimum by at most half a step's length
        L = np.linalg.norm(P1 - P0, axis=1)
        assert np.all(dense - exact <= 0.5 * L / 20000 + 1e-12)
        hit = box.segment_intersects(P0, P1)
        assert np.array_equal(hit, dense <= 0.0) or np.all(exact[hit != (dense <= 0)] < 1e-6)


def test_polyline_clearance_equals_segment_min():
    rng = np.random.default_rng(9)
    box = Box(np.zeros(3), np.array([0.5, 0.2, 0.3]), random_rotation(rng, 3))
    X = np.cumsum(rng.normal(0.0, 0.1, (300, 3)), axis=0) - 0.5
    a = box.polyline_clearance(X)
    b = float(np.min(box.segment_distance(X[:-1], X[1:])))
    assert a == pytest.approx(b, abs=1e-12)


def test_box_validation():
    with pytest.raises(DimensionMismatchError):
        Box(np.zeros(2), np.ones(3), np.eye(2))
    with pytest.raises(InputError):
        Box(np.zeros(2), np.array([1.0, 0.0]), np.eye(2))
    box = Box(np.zeros(2), np.ones(2), np.eye(2))
    with pytest.raises(DimensionMismatchError):
        box.signed_distance(np.zeros((4, 3)))
    with pytest.raises(DimensionMismatchError):
        box_tensors([0.0, 0.0], [1.0, 1.0], n=3)
    with pytest.raises(NonFiniteInputError):
        box_tensors([0.0, np.nan], [1.0, 1.0], n=2)
    with pytest.raises(InputError):
        box_tensors([0.0, 0.0], [1.0, -1.0], n=2)


@pytest.mark.parametrize("n", [2, 3])
def test_box_methods_agree_with_the_tensor_functions_and_metrics(n):
    """One implementation: Box (NumPy), the tensor functions and metrics.box_clearance give the same numbers."""
    rng = np.random.default_rng(40 + n)
    box = Box(rng.normal(size=n), rng.uniform(0.2, 1.0, n), random_rotation(rng, n))
    bt = box_tensors(box.center, box.half_extents, box.rotation, n=n)
    X = np.cumsum(rng.normal(0.0, 0.2, (4, 60, n)), axis=1) + box.center - 1.0
    Xt = torch.from_numpy(X)
    want = polyline_clearance(bt, Xt)
    assert want.shape == (4,)
    for b in range(4):
        assert box.polyline_clearance(X[b]) == want[b].item()
        assert box_clearance(X[b], box.center, box.half_extents, box.rotation).item() == want[b].item()
        # pruned search == min over every segment
        assert want[b].item() == pytest.approx(float(box.segment_distance(X[b, :-1], X[b, 1:]).min()), abs=1e-12)
        assert box.segments_clearance(X[b, :-1], X[b, 1:]) == want[b].item()
    assert torch.equal(box_clearance(X, box.center, box.half_extents, box.rotation), want)
    assert torch.equal(segments_clearance(bt, Xt[:, :-1], Xt[:, 1:]), want)
    np.testing.assert_array_equal(box.signed_distance(X), signed_distance(bt, Xt).numpy())
    np.testing.assert_array_equal(box.segment_intersects(X[0, :-1], X[0, 1:]),
                                  segment_intersects(bt, Xt[0, :-1], Xt[0, 1:]).numpy())
    np.testing.assert_array_equal(box.segment_distance(X[0, :-1], X[0, 1:]),
                                  segment_distance(bt, Xt[0, :-1], Xt[0, 1:]).numpy())


def test_single_point_and_read_only_input():
    box = Box(np.zeros(2), np.array([1.0, 0.5]), np.eye(2))
    assert box.polyline_clearance(np.array([[4.0, 4.5]])) == pytest.approx(5.0, abs=1e-12)
    X = np.array([[-3.0, 2.0], [3.0, 2.0]])
    X.setflags(write=False)
    assert box.polyline_clearance(X) == pytest.approx(1.5, abs=1e-9)
    assert box.signed_distance(X[0]).shape == ()
    assert box.segment_intersects(X[0], X[1]).shape == (1,)


def test_clearance_has_gradients():
    """The tensor functions are differentiable in the points (where the minimum is attained)."""
    bt = box_tensors([0.0, 0.0], [1.0, 0.5], n=2)
    X = torch.tensor([[-3.0, 2.0], [3.0, 2.0]], dtype=torch.float64, requires_grad=True)
    c = polyline_clearance(bt, X)
    c.backward()
    assert c.item() == pytest.approx(1.5, abs=1e-9)
    assert X.grad is not None and torch.isfinite(X.grad).all()
    assert X.grad[:, 1].sum().item() == pytest.approx(1.0, abs=1e-6)  # moving the line up by d adds d


def test_corners_extent_transformed():
    box = Box(np.array([1.0, 2.0]), np.array([1.0, 0.5]), np.eye(2))
    assert box.corners().shape == (4, 2)
    assert box.extent_along(np.array([0.0, 1.0])) == pytest.approx(0.5)
    th = 0.3
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    big = box.transformed(2.0, R, np.array([5.0, 0.0]))
    P = np.array([[0.0, 0.0], [3.0, 1.0]])
    np.testing.assert_allclose(big.signed_distance(np.array([5.0, 0.0]) + 2.0 * P @ R.T),
                               2.0 * box.signed_distance(P), rtol=1e-12, atol=1e-12)
