"""The PointMaze (gymnasium-robotics PointMaze_UMaze-v3) adapter: labels, demonstrators, plan following."""

import os

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import torch  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs import pointmaze as pm  # noqa: E402
from tlfsd_torch.errors import InputError  # noqa: E402
from tlfsd_torch.policies import GMRMeanPlanner  # noqa: E402

os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def task():
    return pm.PointMazeTask()


@pytest.fixture(scope="module")
def demos(task):
    return pm.maze_demonstrations(task, n_successful=5, n_failed=5, seed=1000)


@pytest.fixture(scope="module")
def model(demos):
    return TLFSD(resample="time").fit(demos.successful, demos.failed)


def _raw_success(task, seed, actions=None, controller=None, steps=300):
    """Step the gymnasium env directly (not through PointMazeTask.run): (xy path, env success at any step)."""
    obs, _ = task.gym_env.reset(seed=seed, options={"reset_cell": np.array([3, 1]), "goal_cell": np.array([1, 1])})
    xy, ok = [obs["observation"][:2].copy()], False
    n = len(actions) if actions is not None else steps
    for k in range(n):
        flat = np.r_[obs["observation"], obs["desired_goal"]]
        a = actions[k] if actions is not None else controller(flat, k)
        obs, _, _, _, info = task.gym_env.step(a)
        xy.append(obs["observation"][:2].copy())
        ok |= bool(info["success"])
    return np.array(xy), ok


def test_route_goes_round_the_u(task):
    assert task.route_cells() == [(3, 1), (3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1)]
    corners = task.corners()
    np.testing.assert_allclose([c for c, _ in corners], [[1.0, -1.0], [1.0, 1.0]])
    np.testing.assert_allclose(task.cell_xy((3, 1)), [-1.0, -1.0])


def test_straight_controller_fails_and_round_the_u_succeeds(task):
    person = pm.RoundTheUDemonstrator(task, np.random.default_rng(0))
    for seed in range(3):
        ep = task.run(pm.straight_controller(), seed)
        assert not ep.label and ep.steps == 300
        assert ep.xy[-1, 1] < -0.5  # stuck under the wall block (y in [-0.5, 0.5])
        _, ok = _raw_success(task, seed, controller=pm.straight_controller())
        assert not ok
        ep = task.run(person, seed)
        assert ep.label and ep.steps < 300
        assert ep.xy.shape == (ep.actions.shape[0] + 1, 2) and ep.vel.shape == ep.xy.shape
        assert np.linalg.norm(ep.xy[-1] - ep.goal) < pm.SUCCESS_RADIUS


def test_a_ball_resting_against_a_wall_is_in_contact(task):
    # pinned under the wall block by the straight controller, the ball rests inside the 2 mm contact
    # margin (about 1.4 mm off the wall): the wall pushes it, so it is a contact
    obs = task.reset(0)
    assert not task.wall_contact()
    ctrl = pm.straight_controller()
    for k in range(100):
        obs, _, touching = task.step(ctrl(obs, k))
    assert touching and abs(obs[2]) + abs(obs[3]) < 1e-3
    assert -0.6 - 2e-3 < obs[1] < -0.6 - 1e-3  # ball radius 0.1 below the block's face y = -0.5


def test_demonstrations_are_labelled_as_the_env_says(task, demos):
    assert sum(demos.labels) == 5 and len(demos) == 10
    assert len(demos.successful) == 5 and len(demos.failed) == 5
    for ep, kind, label in zip(demos.episodes, demos.kinds, demos.labels, strict=True):
        if kind == "straight":  # deterministic: run it again, for the whole episode
            _, ok = _raw_success(task, ep.seed, controller=pm.straight_controller())
        else:                   # replay the recorded forces open loop
            xy, ok = _raw_success(task, ep.seed, actions=ep.actions)
            np.testing.assert_allclose(xy, ep.xy, atol=1e-9)
        assert ok == label == ep.success
    assert 100 < demos.mean_steps() < 300


def test_tlfsd_plan_reaches_the_goal(task, demos, model):
    for seed in (0, 1, 2):
        follower = pm.MazePlanFollower(model, demos)
        ep = task.run(follower, seed)
        np.testing.assert_allclose(follower.plan[0], ep.xy[0], atol=1e-9)   # constraints met exactly
        np.testing.assert_allclose(follower.plan[-1], ep.goal, atol=1e-9)
        assert ep.label, f"seed {seed}: ended at {ep.xy[-1]}, goal {ep.goal}"
        assert np.linalg.norm(ep.xy[-1] - ep.goal) < pm.SUCCESS_RADIUS


def test_gmr_mean_planner_is_followed(task, demos, model):
    follower = pm.MazePlanFollower(GMRMeanPlanner(model), demos, horizon=150)
    ep = task.run(follower, 0)
    assert follower.plan.shape == (model.n_points, 2)
    np.testing.assert_allclose(follower.target(10**6), follower.plan[-1])  # the last point is held
    assert ep.xy.shape[1] == 2


def test_bad_arguments_raise_input_errors(task, demos, model):
    with pytest.raises(InputError, match="not a free cell"):
        pm.PointMazeTask(start_cell=(2, 1))
    with pytest.raises(InputError):
        pm.PointMazeTask(max_steps=0)
    with pytest.raises(InputError):
        pm.maze_demonstrations(task, n_successful=0)
    with pytest.raises(InputError):
        pm.maze_demonstrations(task, label="maybe")
    with pytest.raises(InputError):
        pm.MazePlanFollower(object(), demos)
    with pytest.raises(InputError):
        pm.MazePlanFollower(model, demos, horizon=0)
    task.reset(0)
    with pytest.raises(InputError):
        task.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError):  # InputError is a ValueError
        task.run(pm.straight_controller(), 0, settle=-1)


def test_tlfsd_plans_from_the_whole_bundle_of_people(task, demos):
    # the default people go round the U in one bundle: the whole set's plan runs among them, so
    # TLFSD plans from all of them (a corner-cutting pair chosen by the relative hazard score
    # touched a wall in 44% of the episodes), like successful-only
    model = TLFSD().fit(demos.successful, demos.failed)
    cons = [pm.MazePlanFollower.constraints(task.reset(seed)) for seed in range(40)]
    batch = {k: torch.tensor(np.stack([c[k] for c in cons])) for k in (0, -1)}
    X, info = model.reproduce(batch, return_info=True)
    assert all(tuple(m) == tuple(range(5)) for m in info["mode_members"])
    X_so = TLFSD().fit(demos.successful).reproduce(batch)
    torch.testing.assert_close(X, X_so, rtol=0, atol=1e-9)
