"""The simulator protocol (tlfsd_torch.envs.simulator): plan interpolation, labels, demo quotas."""

from dataclasses import dataclass

import numpy as np
import pytest

from tlfsd_torch.envs.simulator import EpisodeBase, EpisodeDemos, collect, plan_at


@dataclass
class _Strict(EpisodeBase):
    xy: np.ndarray
    actions: np.ndarray
    success: bool
    wall_contact: bool

    @property
    def path(self) -> np.ndarray:
        return self.xy


@dataclass
class _Lenient(_Strict):
    contact_fails = False


def _episode(cls, success, contact, steps=3):
    return cls(np.zeros((steps + 1, 2)), np.zeros((steps, 2)), success, contact)


def test_plan_at_interpolates_linearly_and_holds_the_ends():
    plan = np.arange(12.0).reshape(6, 2)   # point i at phase i / 5
    np.testing.assert_array_equal(plan_at(plan, 0.0), plan[0])
    np.testing.assert_array_equal(plan_at(plan, 0.4), plan[2])
    np.testing.assert_allclose(plan_at(plan, 0.5), 0.5 * (plan[2] + plan[3]), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(plan_at(plan, 1.0), plan[-1])
    np.testing.assert_array_equal(plan_at(plan, 7.0), plan[-1])
    np.testing.assert_array_equal(plan_at(plan, -1.0), plan[0])


def test_label_follows_the_tasks_contact_rule():
    assert _episode(_Strict, True, False).label and not _episode(_Strict, True, True).label
    assert _episode(_Lenient, True, True).label and not _episode(_Lenient, True, True).clean
    assert not _episode(_Lenient, False, False).label


def test_collect_fills_both_quotas_and_says_when_it_cannot():
    def attempt(i, need):
        ok = i % 2 == 0
        return ("good" if ok else "bad"), _episode(_Strict, ok, False, steps=i + 1), ok

    demos = collect(EpisodeDemos(), 2, 1, attempt, max_tries=10)
    assert demos.labels == [True, False, True] and demos.kinds == ["good", "bad", "good"]
    assert demos.mean_steps() == 2.0   # the successful demos ran 1 and 3 steps
    assert demos.trajectories[0] is demos.episodes[0].path
    with pytest.raises(RuntimeError, match="task: got 1 successful and 1 failed"):
        collect(EpisodeDemos(), 2, 1, attempt, max_tries=2, name="task")
