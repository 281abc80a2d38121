"""PointMaze with random start and goal cells (tlfsd_torch.envs.pointmaze_random) and a crowd's demos."""

import collections
import os

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import torch  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.baselines import NearestDemo  # noqa: E402
from tlfsd_torch.envs import pointmaze as pm  # noqa: E402
from tlfsd_torch.envs import pointmaze_random as pr  # noqa: E402
from tlfsd_torch.errors import InputError  # noqa: E402

os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def task():
    return pr.RandomCellsMazeTask()


@pytest.fixture(scope="module")
def demos(task):
    return pr.crowd_maze_demonstrations(task, n_successful=4, n_failed=4, seed=4000)


def test_cells_are_seeded_and_cover_both_arms(task):
    draws = [task.cells(s) for s in range(200)]
    assert draws == [task.cells(s) for s in range(200)]
    counts = collections.Counter(draws)
    assert set(counts) == {(s, g) for s in pr.START_CELLS for g in pr.GOAL_CELLS}
    assert min(counts.values()) > 30
    for seed in range(8):
        start, goal = task.cells(seed)
        obs = task.reset(seed)
        assert tuple(task.start_cell) == start and tuple(task.goal_cell) == goal
        np.testing.assert_array_less(np.abs(obs[0:2] - task.cell_xy(start)), 0.25 + 1e-9)
        np.testing.assert_array_less(np.abs(obs[4:6] - task.cell_xy(goal)), 0.25 + 1e-9)
        # every pair goes round the U with the same two turns
        np.testing.assert_allclose([c for c, _ in task.corners()], [[1.0, -1.0], [1.0, 1.0]])


def test_labels_are_strict_and_the_crowd_has_both(task, demos):
    assert sum(demos.labels) == 4 and len(demos) == 8
    assert set(demos.kinds) <= {"crowd", "straight"}
    for ep, label in zip(demos.episodes, demos.labels, strict=True):
        assert label == ep.label == (ep.success and not ep.wall_contact)
    # some failed demos are people who went round but grazed the wall (the env's success, a contact)
    assert any(k == "crowd" and not ok and e.success and e.wall_contact
               for e, k, ok in zip(demos.episodes, demos.kinds, demos.labels, strict=True))
    assert len({task.cells(e.seed) for e in demos.episodes}) > 1


def test_followers_drive_tlfsd_and_the_nearest_demo(task, demos):
    for model in (TLFSD().fit(demos.successful, demos.failed), NearestDemo().fit(demos.successful)):
        follower = pm.MazePlanFollower(model, demos)
        ep = task.run(follower, 0)
        np.testing.assert_array_equal(follower.plan[0], ep.xy[0])
        np.testing.assert_array_equal(follower.plan[-1], ep.goal)


def test_bad_arguments(task):
    with pytest.raises(InputError):
        pr.RandomCellsMazeTask(start_cells=[(2, 1)])
    with pytest.raises(InputError):
        pr.RandomCellsMazeTask(start_cells=[])
    with pytest.raises(InputError):
        task.reset(-1)
    with pytest.raises(InputError):
        pr.crowd_maze_demonstrations(task, n_successful=0)
    with pytest.raises(InputError):
        pr.MazeCrowd(task, np.random.default_rng(0), cut=(0.5, 0.1))
