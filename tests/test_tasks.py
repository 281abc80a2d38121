"""Tests of the synthetic task generators and their success test (tlfsd_torch.tasks)."""

from __future__ import annotations

import numpy as np
import pytest

from tlfsd_torch.errors import DimensionMismatchError, InputError
from tlfsd_torch.tasks import (
    Box,
    Task,
    make_hazard_task,
    make_multimodal_task,
    make_suite,
    make_task,
    plot_task,
    random_rotation,
)

KINDS = ("multimodal", "hazard")


def _same_task(a: Task, b: Task) -> bool:
    if len(a.successful) != len(b.successful) or len(a.failed) != len(b.failed):
        return False
    pairs = list(zip(a.successful + a.failed, b.successful + b.failed, strict=True))
    pairs += [(a.constraints[k], b.constraints[k]) for k in (0, -1)]
    pairs += [(a.obstacle.center, b.obstacle.center), (a.obstacle.rotation, b.obstacle.rotation)]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs) and a.scale == b.scale


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_deterministic_from_seed(kind, n):
    a, b = make_task(kind, 7, n), make_task(kind, 7, n)
    assert _same_task(a, b)
    c = make_task(kind, 8, n)
    assert not _same_task(a, c)
    # The rng-taking generators agree with make_task.
    gen = make_multimodal_task if kind == "multimodal" else make_hazard_task
    d = gen(np.random.default_rng(7), n, seed=7)
    assert _same_task(a, d)


def test_suite_is_reproducible_and_mixed():
    s1 = make_suite(4, seed=3)
    s2 = make_suite(4, seed=3)
    assert len(s1) == 8
    assert all(_same_task(a, b) for a, b in zip(s1, s2, strict=True))
    assert [t.kind for t in s1] == ["multimodal"] * 4 + ["hazard"] * 4
    assert [t.n for t in s1] == [2, 3, 2, 3] * 2
    # every task can be rebuilt alone from its own seed
    t = s1[5]
    assert _same_task(t, make_task(t.kind, t.seed, t.n))


@pytest.fixture(scope="module")
def suites():
    return {(kind, n): make_suite(50, seed=2024 + n, kinds=(kind,), dims=(n,)) for kind in KINDS for n in (2, 3)}


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_sanity_properties(suites, kind, n):
    variants = set()
    for task in suites[(kind, n)]:
        assert task.kind == kind and task.n == n
        assert 2 <= len(task.successful) <= 4 and 1 <= len(task.failed) <= 3
        lengths = [D.shape[0] for D in task.successful + task.failed]
        assert all(60 <= T <= 200 for T in lengths)
        assert all(D.shape[1] == n and D.dtype == np.float64 for D in task.successful + task.failed)
        assert 1e-2 <= task.scale <= 1e3
        for D in task.successful:
            assert task.is_clear(D), f"successful demo hits the box (seed {task.seed})"
        for D in task.failed:
            assert not task.is_clear(D), f"failed demo misses the box (seed {task.seed})"
            assert task.clearance(D) < 0
        sd = task.obstacle.signed_distance(np.stack([task.start, task.goal]))
        assert np.all(sd > 0)
        # demos start and end near A and B (the chord has length `scale`)
        ends = np.stack([D[0] for D in task.successful])
        assert np.max(np.linalg.norm(ends - ends.mean(0), axis=1)) < 0.1 * task.scale
        # the task is solvable
        assert task.witness is not None and task.is_good(task.witness)
        if kind == "multimodal":
            # the straight line between the constraints crosses the box
            line = np.linspace(task.start, task.goal, 100)
            assert not task.is_clear(line)
        else:
            variants.add(task.info["variant"])
    if kind == "hazard":
        assert variants == {"a", "b"}
        clip = np.mean([t.info["follower_clips"] for t in suites[(kind, n)]])
        assert clip > 0.6


def test_multimodal_sides_differ():
    """At least two successful demos pass the box on clearly different sides."""
    for seed in range(10):
        for n in (2, 3):
            task = make_task("multimodal", seed, n)
            a, b = task.successful[0][0], task.successful[0][-1]
            e = (b - a) / np.linalg.norm(b - a)
            dirs = []
            for D in task.successful:
                # direction of the demo's largest perpendicular offset from the chord A-B
                v = (D - a) - np.outer((D - a) @ e, e)
                k = np.argmax(np.linalg.norm(v, axis=1))
                dirs.append(v[k] / np.linalg.norm(v[k]))
            cos = np.array([[x @ y for y in dirs] for x in dirs])
            assert cos.min() < np.cos(np.deg2rad(75)), (seed, n)


def test_hazard_one_side():
    """Hazard tasks: successful demos never touch the box, and all lie on the same side of it."""
    for seed in range(10):
        task = make_task("hazard", seed, 2)
        c = task.obstacle.center
        a, b = task.successful[0][0], task.successful[0][-1]
        e = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-e[1], e[0]])
        # the side on which each demo passes: at its point nearest to the box centre
        sides = [np.sign((D[np.argmin(np.linalg.norm(D - c, axis=1))] - c) @ nrm) for D in task.successful]
        assert len(set(sides)) == 1


def test_variant_argument():
    assert make_task("hazard", 1, 2, variant="a").info["variant"] == "a"
    assert make_task("hazard", 1, 3, variant="b").info["variant"] == "b"
    with pytest.raises(InputError):
        make_task("hazard", 1, 2, variant="c")
    with pytest.raises(ValueError):
        make_task("nope", 1, 2)
    with pytest.raises(ValueError):
        make_task("multimodal", 1, 4)


# ------------------------------------------------------------------ Box geometry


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


# ------------------------------------------------------------------ metrics


def test_excursion_of_straight_line_is_zero():
    task = make_task("multimodal", 0, 3)
    line = np.linspace(task.start, task.goal, 57)
    assert task.excursion(line) == pytest.approx(0.0, abs=1e-12 * task.scale)
    # a triangle with apex at height h has excursion h
    tri = np.array([[0.0, 0.0], [0.5, 0.3], [1.0, 0.0]])
    t2 = make_task("hazard", 0, 2)
    assert t2.excursion(tri) == pytest.approx(0.3)


def test_demo_excursion_and_envelope():
    task = make_task("hazard", 3, 2)
    env = task.demo_excursion()
    assert env == pytest.approx(max(task.excursion(D) for D in task.successful))
    assert all(task.within_envelope(D) for D in task.successful)
    line = np.linspace(task.start, task.goal, 100)
    assert task.within_envelope(line)
    # blow up the witness perpendicular to its chord: leaves the envelope
    W = task.witness
    chord = np.linspace(W[0], W[-1], W.shape[0])
    big = chord + 3.0 * (W - chord)
    assert not task.within_envelope(big)


def test_is_good_checks_constraints():
    task = make_task("multimodal", 4, 2)
    W = task.witness.copy()
    assert task.is_good(W)
    W2 = W.copy()
    W2[0] = W2[0] + 1e-5 * task.scale
    assert not task.is_good(W2)
    ev = task.evaluate(W)
    assert ev["good"] and ev["clear"] and ev["within"] and ev["constraints_met"]
    assert not task.evaluate(np.linspace(task.start, task.goal, 50))["clear"]


def test_metric_input_errors():
    task = make_task("multimodal", 0, 2)
    with pytest.raises(DimensionMismatchError):
        task.clearance(np.zeros((10, 3)))
    with pytest.raises(ValueError):
        task.is_clear(np.full((10, 2), np.nan))


# ------------------------------------------------------------------ scale equivariance


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [2, 3])
def test_scale_equivariance(kind, n):
    a = make_task(kind, 21, n, scale=1.0)
    b = make_task(kind, 21, n, scale=1000.0)
    assert a.scale == 1.0 and b.scale == 1000.0
    for X, Y in zip(a.successful + a.failed, b.successful + b.failed, strict=True):
        np.testing.assert_allclose(Y, 1000.0 * X, rtol=1e-12, atol=1e-12 * 1000.0)
    np.testing.assert_allclose(b.start, 1000.0 * a.start, rtol=1e-12)
    np.testing.assert_allclose(b.obstacle.half_extents, 1000.0 * a.obstacle.half_extents, rtol=1e-12)
    np.testing.assert_allclose(b.obstacle.rotation, a.obstacle.rotation, atol=1e-15)
    assert b.demo_excursion() == pytest.approx(1000.0 * a.demo_excursion(), rel=1e-12)
    assert b.clearance(b.witness) == pytest.approx(1000.0 * a.clearance(a.witness), rel=1e-9)


def test_plot_task_runs(tmp_path):
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for kind, n in [("multimodal", 2), ("hazard", 3)]:
        task = make_task(kind, 1, n)
        ax = plot_task(task, {"witness": task.witness, "line": np.linspace(task.start, task.goal, 20)})
        ax.figure.savefig(tmp_path / f"{kind}{n}.png")
        plt.close(ax.figure)
        assert (tmp_path / f"{kind}{n}.png").stat().st_size > 1000
