"""The MetaWorld adapter (tlfsd_torch.envs.metaworld): seeded layouts, labels, demos, plan following."""

import functools
import os

import numpy as np
import pytest

pytest.importorskip("metaworld")
mujoco = pytest.importorskip("mujoco")

import torch  # noqa: E402

from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs import metaworld as mw  # noqa: E402
from tlfsd_torch.errors import InputError  # noqa: E402

os.environ.setdefault("OMP_NUM_THREADS", "1")
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def reach():
    return mw.MetaWorldTask("reach-wall-v3")


@pytest.fixture(scope="module")
def reach_demos(reach):
    return mw.demonstrations(reach, n_successful=3, n_failed=3, seed=1000, demonstrator="expert")


@pytest.fixture(scope="module")
def push():
    return mw.MetaWorldTask("push-wall-v3")


@functools.cache
def _replayer(name):
    """The env replays (and the layouts test) run in: built once per name (a MetaWorldTask takes ~1.5 s:
    gym.make and MetaWorld's block of layouts), never one that recorded, reset to the seed before each use."""
    return mw.MetaWorldTask(name)


def _replay(name, seed, actions):
    """Replay ``actions`` in another env than the recorder's (reset to ``seed``), judged independently of
    MetaWorldTask.step/wall_contact: success from the env's info, wall contact by geom *names* of the
    wall's geoms and the table's, and the geoms' own margins."""
    task = _replayer(name)
    task.reset(seed)
    env = task.env
    m, d = env.model, env.data
    wall = {g for g in range(m.ngeom) if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) == "wall"}
    table = {g for g in range(m.ngeom)
             if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) == "tablelink"}
    ok = touch = False
    for a in actions:
        _, _, _, _, info = env.step(np.asarray(a, dtype=np.float32))
        ok |= bool(info["success"])
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            # active while closer than the pair's margin (mujoco: the larger geom margin less the larger gap)
            margin = max(m.geom_margin[g] for g in pair) - max(m.geom_gap[g] for g in pair)
            touch |= bool(pair & wall and not pair & table and c.dist < margin)
    return ok, touch


def test_seeded_layouts(reach):
    a, b, c = reach.reset(3).copy(), reach.reset(3).copy(), reach.reset(53).copy()
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a[36:39] - c[36:39]) > 1e-3   # another block of 50 is another MT1 draw
    goals = np.array([reach.reset(s)[36:39] for s in range(50)])
    assert len(np.unique(goals.round(6), axis=0)) == 50
    with pytest.raises(InputError):
        reach.reset(-1)


@pytest.mark.parametrize("name", sorted(mw.TASKS))
def test_layouts_are_metaworlds(name):
    """Our layouts come from the same distribution as the official MT1 env's: its 50 variants' box
    holds 50 of ours, and ours span most of it."""
    import gymnasium as gym

    env = gym.make("Meta-World/MT1", env_name=name, seed=0)
    official = np.array([np.r_[o[4:7], o[36:39]] for o in (env.reset(seed=s)[0] for s in range(50))])
    task = _replayer(name)  # a task only reset here, as in the replays
    ours = np.array([np.r_[o[4:7], o[36:39]] for o in (task.reset(s) for s in range(100, 150))])
    lo, hi = official.min(0), official.max(0)
    span = hi - lo
    assert np.all(ours >= lo - 0.1 * span - 5e-3) and np.all(ours <= hi + 0.1 * span + 5e-3)
    wide = span > 0.02
    assert np.all((ours.max(0) - ours.min(0))[wide] > 0.6 * span[wide])


def test_demos_are_labelled_as_the_env_says(reach, reach_demos):
    kinds = set(reach_demos.kinds)
    assert "expert" in kinds and kinds & {"straight", "careless"}
    assert sum(reach_demos.labels) == 3 and len(reach_demos) == 6
    for ep, label in zip(reach_demos.episodes, reach_demos.labels, strict=True):
        if len(ep.actions) < ep.steps:   # stalled recordings stop early; replay the full episode below
            continue
        ok, touch = _replay("reach-wall-v3", ep.seed, ep.actions)
        assert (ok, touch) == (ep.success, ep.wall_contact)
        assert label == (ok and not touch)


def test_straight_controller_touches_the_wall_on_a_low_goal(reach):
    low = next(s for s in range(200) if reach.reset(s)[38] < 0.08)
    ep = reach.run(mw.straight_controller(reach), low, stall=None)
    assert ep.wall_contact and not ep.label
    ok, touch = _replay("reach-wall-v3", low, ep.actions)
    assert touch and not (ok and not touch)
    assert reach.run(mw.expert_controller(reach), low).label


def test_tlfsd_plan_reaches_the_goal(reach, reach_demos):
    model = TLFSD(resample="time").fit(reach_demos.successful, reach_demos.failed)
    policy = mw.PlanFollower(model, reach_demos)
    for seed in (0, 1, 2):
        ep = reach.run(policy, seed)
        np.testing.assert_allclose(policy.plan[0], ep.hand[0], atol=1e-9)
        np.testing.assert_allclose(policy.plan[-1], ep.goal + reach_demos.goal_offset(), atol=1e-9)
        assert ep.label, f"seed {seed}: success {ep.success}, contact {ep.wall_contact}"
        # independently: replay, and MetaWorld's tool centre (between the fingers) comes within 5 cm of the goal
        fresh = _replayer("reach-wall-v3")
        fresh.reset(seed)
        near = []
        for a in ep.actions:
            fresh.env.step(a.astype(np.float32))
            near.append(np.linalg.norm(fresh.env.tcp_center - ep.goal))
        assert min(near) <= 0.05


def test_push_via_points_and_gripper_profile(push):
    task = push
    demos = mw.demonstrations(task, n_successful=2, n_failed=1, seed=1000, demonstrator="expert")
    (p_hover, hover), (p_grasp, grasp) = demos.via_points(approach=())
    assert 0 < p_hover < p_grasp < 1
    assert abs(grasp[2]) < 0.06 and hover[2] > grasp[2] + 0.03   # over the puck, then down to it
    # the approach points: each demo's hand f of the way (in its own steps) from hover to grasp
    via = demos.via_points(approach=(0.5, 0.75))
    assert [p for p, _ in via][0] == p_hover and via[-1][0] == p_grasp
    np.testing.assert_array_equal(via[0][1], hover)
    np.testing.assert_array_equal(via[-1][1], grasp)
    eps = demos.successful_episodes()
    for (p, off), f in zip(via[1:3], (0.5, 0.75), strict=True):
        ks = [int(round(h + f * (g - h))) for h, g in (demos.event_steps(e) for e in eps)]
        assert p == pytest.approx(np.mean([k / len(e.gripper) for k, e in zip(ks, eps, strict=True)]), abs=1e-15)
        np.testing.assert_allclose(off, np.mean([e.hand[k] - e.obj[0] for k, e in zip(ks, eps, strict=True)], axis=0),
                                   rtol=0, atol=1e-15)
        assert p_hover < p < p_grasp
    with pytest.raises(InputError, match="approach"):
        demos.via_points(approach=(1.0,))
    prof = demos.gripper_profile(201)
    s = np.linspace(0, 1, 201)
    assert prof[s < p_hover * 0.5].max() == 0.0 and prof[s > p_grasp].min() > 0.3
    policy = mw.PlanFollower(TLFSD(resample="time").fit(demos.successful), demos)
    obs = task.reset(5)
    c = policy.constraints(obs)
    assert len(c) == 4 + len(mw.APPROACH)
    np.testing.assert_allclose(c[int(round(p_grasp * 99))], obs[4:7] + grasp)


def test_export_round_trip(tmp_path, reach_demos):
    pytest.importorskip("lerobot")
    from tlfsd_torch.datasets import load_labelled_episodes

    root = mw.export_metaworld_demos(reach_demos, tmp_path / "ds")
    back = load_labelled_episodes(root)
    assert len(back.successful) == 3 and len(back.failed) == 3
    want = sorted((len(x), bool(lab)) for x, lab in zip(reach_demos.trajectories, reach_demos.labels, strict=True))
    got = sorted([(len(x), True) for x in back.successful] + [(len(x), False) for x in back.failed])
    assert got == want


def test_bad_arguments(reach, reach_demos):
    with pytest.raises(InputError, match="unknown MetaWorld task"):
        mw.MetaWorldTask("reach-v3")
    with pytest.raises(InputError):
        mw.demonstrations(reach, n_successful=0)
    with pytest.raises(InputError):
        mw.demonstrations(reach, demonstrator="robot")
    with pytest.raises(InputError):
        reach.step(np.array([np.nan, 0, 0, 0]))
    with pytest.raises(InputError):
        mw.PlanFollower(TLFSD(resample="time").fit(reach_demos.successful), reach_demos, gain=-1.0)
    with pytest.raises(InputError, match="lead"):
        mw.PlanFollower(TLFSD(resample="time").fit(reach_demos.successful), reach_demos, lead=-1.0)


def test_follower_steers_at_the_plan_ahead_by_the_controllers_lag(reach, reach_demos):
    model = TLFSD(resample="time").fit(reach_demos.successful)
    f = mw.PlanFollower(model, reach_demos)
    from tlfsd_torch.envs.metaworld.follower import GRASP_LEAD

    assert f.lead == pytest.approx(1.0 / (mw.GAIN * mw.MOCAP_STEP) + GRASP_LEAD) == pytest.approx(5.0)
    obs = reach.reset(3)
    f.reset(obs)
    for k in (0, 10, f.horizon - 2, f.horizon + 5):
        want = np.clip(mw.GAIN * (f.target((k + 1 + 5.0) / f.horizon) - obs[0:3]), -1, 1)
        np.testing.assert_allclose(f.act(obs, k)[:3], want, rtol=0, atol=1e-12)
    # steered ahead, the hand is where the plan is at the clock (the gripper's time): tracking
    # error 25.6 -> 8.1 mm over 20 reach episodes; here one episode, at least halved
    def tracking_error(follower):
        ep = reach.run(follower, 3)
        K = min(len(ep.hand) - 1, follower.horizon)
        return np.mean([np.linalg.norm(ep.hand[k] - follower.target(k / follower.horizon)) for k in range(1, K + 1)])

    assert tracking_error(f) < 0.5 * tracking_error(mw.PlanFollower(model, reach_demos, lead=0))


def test_route_controller_goes_round_either_end(reach, push):
    """A person round the low or the high end of the wall (reach), clear of it with a wide margin,
    into it with a negative one; the push route round the high end carries the puck past x = 0.22."""
    lo, hi = mw.WALL_BOX
    low_goal = next(s for s in range(200) if reach.reset(s)[38] < 0.08)
    for route, side in (("low", lambda x: x < lo[0]), ("high", lambda x: x > hi[0])):
        ep = reach.run(mw.route_controller(reach, route, 0.08), low_goal)
        band = ep.hand[(ep.hand[:, 1] > lo[1] - 0.01) & (ep.hand[:, 1] < hi[1] + 0.01)]
        assert ep.label and band.size and side(band[:, 0]).all()
        assert reach.run(mw.route_controller(reach, route, -0.03), low_goal, stall=None).wall_contact
    ep = push.run(mw.route_controller(push, "high", 0.08), 1000)
    assert ep.label and ep.obj[ep.obj[:, 1] > lo[1], 0].max() > hi[0]
    with pytest.raises(InputError):
        mw.route_controller(push, "over", 0.05)
    with pytest.raises(InputError):
        mw.route_controller(reach, "low", float("nan"))


def test_crowd_demos_are_labelled_as_the_env_says(reach):
    demos = mw.demonstrations(reach, n_successful=4, n_failed=2, seed=1000, demonstrator="crowd")
    assert sum(demos.labels) == 4 and len(demos) == 6
    assert set(demos.kinds) <= {"crowd-over", "crowd-low", "crowd-high", "straight"}
    assert any(k.startswith("crowd-") for k in demos.kinds)
    for ep, label in zip(demos.episodes, demos.labels, strict=True):
        assert label == (ep.success and not ep.wall_contact)
    ep = next(e for e in demos.episodes if len(e.actions) == e.steps)
    assert _replay("reach-wall-v3", ep.seed, ep.actions) == (ep.success, ep.wall_contact)
    sub = demos.mode([1, 3])   # a mode's view: those successful demos and every failed one
    succ = demos.successful_episodes()
    assert sub.successful_episodes() == [succ[1], succ[3]] and len(sub) == 4
    with pytest.raises(InputError):
        demos.mode([7])
    with pytest.raises(InputError):
        mw.demonstrations(reach, demonstrator="crowd", margin=(0.1, 0.0))


def test_follower_plays_the_nearest_demo_with_its_own_timing(push):
    # the single-demo baseline: the follower reads the chosen demo as a one-demo mode and plans again
    # with that demo's horizon, via phases and gripper profile; the plan meets every constraint exactly
    from tlfsd_torch.baselines import NearestDemo

    demos = mw.demonstrations(push, n_successful=3, n_failed=1, seed=1000, demonstrator="expert")
    nearest = NearestDemo(100, resample="time").fit(demos.successful)
    policy = mw.PlanFollower(nearest, demos)
    obs = push.reset(0)
    policy.reset(obs)
    _, info = nearest.reproduce(policy.constraints(obs), return_info=True)
    (j,) = info["mode_members"]
    own = demos.mode([j])
    assert policy.horizon == round(own.mean_steps())
    np.testing.assert_allclose(policy.profile, own.gripper_profile())
    for i, p in policy.constraints(obs).items():
        np.testing.assert_array_equal(policy.plan[i], p)
    # from a demo's own layout the plan is that demo (resampled), and the episode succeeds like it
    e = demos.successful_episodes()[j]
    policy.reset(push.reset(e.seed))
    own_plan = nearest.demos[j].numpy()
    assert np.abs(policy.plan - own_plan).max() < 0.02
