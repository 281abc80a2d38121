"""Gymnasium environments and scripted demonstrators (tlfsd_torch.envs)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import tlfsd_torch.envs as te  # noqa: E402
from tlfsd_torch.envs.demonstrators import ScriptedDemonstrator, scripted_demonstrations  # noqa: E402
from tlfsd_torch.errors import DimensionMismatchError, InputError  # noqa: E402

te.register_envs()
POINT_IDS = ("tlfsd_torch/PointReach2D-v0", "tlfsd_torch/PointReach3D-v0")


def _ids():
    ids = list(POINT_IDS)
    try:
        import tlfsd_torch.kinematics  # noqa: F401

        ids.append("tlfsd_torch/UR5eReach-v0")
    except ImportError:  # pragma: no cover - kinematics extra missing
        pass
    return ids


@pytest.fixture(scope="module")
def gymnasium_first():
    """ONE new interpreter (nothing imported yet), from the repository root: ``import gymnasium, tlfsd_torch``
    and the ``tlfsd_torch/`` ids then registered (a JSON line), then Gymnasium's ``module:id`` form
    (a second line). The package is imported before the ``gym.make`` as that make would import it (gymnasium
    first, then the package, then its ``envs``); that ``envs`` was not imported until then is checked."""
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    code = ("import json, sys, gymnasium, tlfsd_torch; "
            "print(json.dumps([sorted(k for k in gymnasium.registry if k.startswith('tlfsd_torch/')), "
            "'tlfsd_torch.envs' in sys.modules]), flush=True); "
            "import gymnasium as gym; env = gym.make('tlfsd_torch.envs:tlfsd_torch/PointReach2D-v0'); "
            "obs, _ = env.reset(seed=0); print(env.spec.id, obs['agent_pos'].shape, "
            "gym.make('tlfsd_torch/PointReach3D-v0').spec.max_episode_steps)")
    return subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
                          timeout=300)


def test_importing_the_package_registers_nothing(fresh_imports, gymnasium_first):
    """``import tlfsd_torch`` has no side effect on gymnasium: it is not even imported, and registers no id."""
    assert "gymnasium" not in fresh_imports.modules_after("import tlfsd_torch")  # a fresh interpreter's
    r = gymnasium_first
    lines = r.stdout.splitlines()
    assert lines, r.stderr
    registered, _ = json.loads(lines[0])
    assert registered == []


def test_make_in_a_fresh_process_without_importing_the_package(gymnasium_first):
    """Gymnasium's ``module:id`` form imports tlfsd_torch.envs, which registers the ids."""
    r = gymnasium_first
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert json.loads(lines[0]) == [[], False]  # tlfsd_torch.envs not imported (nor any id) before the make
    assert lines[1].split() == ["tlfsd_torch/PointReach2D-v0", "(2,)", str(te.HORIZON + te.HORIZON // 5)]


def test_register_idempotent():
    assert te.register_envs() == te.ENV_IDS
    assert te.register_envs() == te.ENV_IDS
    for env_id in te.ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == te.HORIZON + te.HORIZON // 5


@pytest.mark.parametrize("env_id", _ids())
def test_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, render_mode="rgb_array")
    with pytest.warns(UserWarning, match="symmetric"):  # absolute targets in env units, by design
        check_env(env.unwrapped)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info["is_success"] is False
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()


@pytest.mark.parametrize("env_id", _ids())
def test_reset_random_start_deterministic_and_float32_exact(env_id):
    env = gym.make(env_id)
    a = env.reset(seed=5)[0]["agent_pos"]
    b = env.reset(seed=5)[0]["agent_pos"]
    c = env.reset(seed=6)[0]["agent_pos"]
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0
    np.testing.assert_array_equal(a, a.astype(np.float32).astype(np.float64))


@pytest.mark.parametrize("env_id", POINT_IDS)
def test_step_semantics(env_id):
    env = gym.make(env_id)
    u = env.unwrapped
    obs, _ = env.reset(seed=0, options={"start": u.start_center})
    # straight at the goal: the box straddles the chord, so the point hits it and the episode ends
    for _ in range(100):
        obs, r, term, trunc, info = env.step(u.goal)
        if term or trunc:
            break
    assert term and info["collided"] and not info["is_success"] and r == 0.0
    # the speed limit caps every move
    obs, _ = env.reset(seed=0, options={"start": u.start_center})
    obs2, *_ = env.step(u.goal)
    assert np.linalg.norm(obs2["agent_pos"] - obs["agent_pos"]) == pytest.approx(u.max_step)
    assert obs2["phase"][0] == pytest.approx(1 / u.horizon)
    # around the box: success on the step that reaches the goal
    side = np.zeros(u.n)
    side[1] = 0.4
    path = [u.start_center + side, u.goal + side, u.goal]
    obs, _ = env.reset(seed=0, options={"start": u.start_center})
    for p in path:
        for _ in range(10):
            obs, r, term, trunc, info = env.step(p)
            if term or np.allclose(obs["agent_pos"], p):
                break
    assert term and info["is_success"] and r == 1.0
    assert u.path_success(np.stack([u.start_center] + path))
    assert not u.path_success(np.stack([u.start_center, u.goal]))


def test_bad_inputs_raise_input_errors():
    env = gym.make(POINT_IDS[0])
    env.reset(seed=0)
    with pytest.raises(DimensionMismatchError):
        env.unwrapped.step(np.zeros(3))
    with pytest.raises(InputError):
        te.PointReachEnv(dim=4)
    with pytest.raises(InputError):
        te.PointReachEnv(horizon=1)
    with pytest.raises(DimensionMismatchError):
        env.unwrapped.path_success(np.zeros((5, 3)))
    with pytest.raises(InputError):
        ScriptedDemonstrator(env).demonstrate("sideways")


@pytest.mark.parametrize("env_id", POINT_IDS)
def test_demonstrators_like_a_person(env_id):
    env = gym.make(env_id)
    u = env.unwrapped
    d = scripted_demonstrations(env, n_around=6, n_through=3, seed=1)
    assert len(d) == 9 and len(d.successful) >= 4 and len(d.failed) >= 2
    assert len({x.shape[0] for x in d.trajectories}) > 3  # different lengths
    for x, ok in zip(d.trajectories, d.labels, strict=True):
        assert ok == u.path_success(x)  # labelled by the env's own test
        assert np.linalg.norm(x[0] - u.start_center) <= u.start_radius + 0.05  # own, noisy start
    # the successful ones go around on different sides (2-D: both signs of the sideways excursion)
    ext = [x[np.argmax(np.abs(x[:, 1:]).sum(1)), 1:] for x in d.successful]
    signs = {tuple(np.sign(e[np.argmax(np.abs(e))]) * (np.arange(len(e)) == np.argmax(np.abs(e)))) for e in ext}
    assert len(signs) >= 2
    # noisy: two demonstrations of the same kind and side differ
    a = ScriptedDemonstrator(env, seed=0)
    x1, x2 = a.demonstrate("around", a.side(0)), a.demonstrate("around", a.side(0))
    assert x1.shape != x2.shape or np.abs(x1 - x2).max() > 1e-3


def test_ur5e_env_kinematics():
    pytest.importorskip("pytorch_kinematics")
    import torch

    from tlfsd_torch.kinematics import UR5e

    env = gym.make("tlfsd_torch/UR5eReach-v0")
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    q = obs["agent_pos"]
    ref = UR5e(base_frame="base_link").fk_position(torch.as_tensor(q)).numpy()
    np.testing.assert_allclose(obs["tool_pos"], ref, atol=1e-12)
    assert np.linalg.norm(ref - u.start_position) <= u.cartesian_radius + 1e-6
    np.testing.assert_allclose(u.to_cartesian(u.goal), u.goal_position, atol=1e-9)
    d = scripted_demonstrations(env, 4, 2, seed=0)
    assert all(x.shape[1] == 6 for x in d.trajectories)
    for xq, xc in zip(d.trajectories, d.cartesian, strict=True):
        np.testing.assert_allclose(u.to_cartesian(xq), xc, atol=1e-8)  # IK of the drawn tool path
    assert any(d.labels) and not all(d.labels)
