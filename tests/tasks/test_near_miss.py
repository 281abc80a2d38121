"""Tests of the near-miss task family (tlfsd_torch.tasks.near_miss): a few tasks, kept fast."""

from __future__ import annotations

import numpy as np
import pytest

from tlfsd_torch.errors import InputError
from tlfsd_torch.tasks import ALL_KINDS, KINDS, make_near_miss_task, make_suite, make_task


def _same_task(a, b) -> bool:
    if len(a.successful) != len(b.successful) or len(a.failed) != len(b.failed):
        return False
    pairs = list(zip(a.successful + a.failed, b.successful + b.failed, strict=True))
    pairs += [(a.constraints[k], b.constraints[k]) for k in (0, -1)]
    pairs += [(a.obstacle.center, b.obstacle.center), (a.obstacle.rotation, b.obstacle.rotation),
              (a.obstacle.half_extents, b.obstacle.half_extents)]
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in pairs) and a.scale == b.scale


@pytest.fixture(scope="module")
def suite():
    """10 tasks, 2-D and 3-D in turn."""
    return make_suite(10, seed=99, kinds=("near_miss",))


def test_kinds():
    assert "near_miss" not in KINDS  # the default suite (and its parametrised tests) are unchanged
    assert ALL_KINDS[: len(KINDS)] == KINDS and "near_miss" in ALL_KINDS


def test_sanity_per_task(suite):
    assert [t.n for t in suite] == [2, 3] * 5
    for task in suite:
        n, s = task.n, task.scale
        assert task.kind == "near_miss" and task.info["variant"] in ("centred", "skewed")
        assert 2 <= len(task.successful) <= 4 and 1 <= len(task.failed) <= 3
        assert all(60 <= D.shape[0] <= 200 and D.shape[1] == n and D.dtype == np.float64
                   for D in task.successful + task.failed)
        assert 1e-2 <= s <= 1e3
        # every successful demo clears the box, the nearest at the generated gap (1-3 % of the chord)
        gaps = [task.clearance(D) / s for D in task.successful]
        assert all(task.is_clear(D) for D in task.successful), task.seed
        assert 0.01 <= task.info["gap"] <= 0.03
        assert min(gaps) == pytest.approx(task.info["gap"], abs=2e-3)
        # every failed demo enters it, a little (they clip it)
        for D in task.failed:
            assert not task.is_clear(D), task.seed
            assert -0.05 < task.clearance(D) / s < -0.004
        # constraints: start and goal near the demos' ends, outside the box
        assert set(task.constraints) == {0, -1}
        A = np.mean([D[0] for D in task.successful], axis=0)
        B = np.mean([D[-1] for D in task.successful], axis=0)
        assert np.linalg.norm(B - A) == pytest.approx(s, rel=0.05)
        assert np.linalg.norm(task.start - A) < 0.05 * s and np.linalg.norm(task.goal - B) < 0.05 * s
        assert np.all(task.obstacle.signed_distance(np.stack([task.start, task.goal])) > 0)
        # solvable: a reproduction as far from the box as the demos passes
        assert task.witness is not None and task.is_good(task.witness)
        # the shortcut is blocked: the straight line between the constraints crosses the box
        assert not task.is_clear(np.linspace(task.start, task.goal, 50))
        # the demos pass the box at the apex of their bump: it lies just inside (within 10 %) their farthest points
        assert task.demo_excursion() > 0.07 * s
        e = (task.goal - task.start) / np.linalg.norm(task.goal - task.start)
        for D in task.successful:
            off = (D - task.start) - np.outer((D - task.start) @ e, e)
            apex = D[int(np.argmax(np.linalg.norm(off, axis=1)))]
            assert float(task.obstacle.signed_distance(apex)) < 0.1 * s, task.seed


def test_reproducible_from_seed(suite):
    t = suite[3]
    again = make_task("near_miss", t.seed, t.n)
    assert _same_task(t, again)
    assert _same_task(again, make_near_miss_task(np.random.default_rng(t.seed), t.n, seed=t.seed))
    assert not _same_task(t, make_task("near_miss", t.seed + 1, t.n))
    assert all(_same_task(a, b) for a, b in zip(suite[:2], make_suite(2, seed=99, kinds=("near_miss",)), strict=True))


def test_units_and_rotation():
    """The forced scale gives the same task in another unit (the random stream does not depend on it)."""
    a = make_task("near_miss", 5, 3, scale=1.0)
    b = make_task("near_miss", 5, 3, scale=250.0)
    assert b.scale == 250.0
    for X, Y in zip(a.successful + a.failed, b.successful + b.failed, strict=True):
        np.testing.assert_allclose(Y, 250.0 * X, rtol=1e-12, atol=1e-9)
    assert a.info["gap"] == b.info["gap"]
    assert b.clearance(b.successful[0]) == pytest.approx(250.0 * a.clearance(a.successful[0]), rel=1e-6)
    # the world frame is rotated (the chord is not along an axis)
    e = (a.goal - a.start) / np.linalg.norm(a.goal - a.start)
    assert np.max(np.abs(e)) < 0.999


def test_arguments():
    assert make_task("near_miss", 1, 2, variant="skewed").info["variant"] == "skewed"
    t = make_task("near_miss", 1, 3, variant="centred", n_successful=4, n_failed=2, gap=(0.02, 0.02))
    assert t.info["variant"] == "centred" and len(t.successful) == 4 and len(t.failed) == 2
    assert t.info["gap"] == 0.02
    with pytest.raises(InputError):
        make_task("near_miss", 1, 2, variant="tent")
    with pytest.raises(InputError):
        make_task("near_miss", 1, 4)
    with pytest.raises(InputError):
        make_task("near_miss", 1, 2, gap=(0.03, 0.01))
