"""TLFSD through LeRobot's own command line: ``tlfsd_torch fit --policy-out`` then ``lerobot-eval``.

Needs the two plugin distributions (``plugins/``), installed into the same environment::

    python -m pip install --no-build-isolation --no-deps -e plugins/lerobot_env_tlfsd -e plugins/lerobot_policy_tlfsd
"""

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("lerobot")

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT / "data" / "reaching_2d_obstacle"
PLUGINS = ("lerobot_env_tlfsd", "lerobot_policy_tlfsd")
INSTALL = ("python -m pip install --no-build-isolation --no-deps -e plugins/lerobot_env_tlfsd "
           "-e plugins/lerobot_policy_tlfsd")


def _missing_plugins() -> list[str]:
    missing = []
    for name in PLUGINS:
        try:
            importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
    return missing


pytestmark = pytest.mark.skipif(bool(_missing_plugins()),
                                reason=f"LeRobot plugin distributions not installed ({', '.join(_missing_plugins())});"
                                       f" install them with: {INSTALL}")


def _lerobot_eval_exe() -> str:
    exe = Path(sys.executable).parent / "lerobot-eval"
    found = str(exe) if exe.is_file() else shutil.which("lerobot-eval")
    if not found:
        pytest.skip("the lerobot-eval command is not installed")
    return found


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-6000:]}"
    return r


def test_plugins_register_env_and_policy_types():
    import lerobot_env_tlfsd  # noqa: F401
    import lerobot_policy_tlfsd
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.policies.factory import get_policy_class

    known = EnvConfig.get_known_choices()
    for name, gym_id, n in (("tlfsd_point_reach_2d", "lerobot_env_tlfsd/PointReach2D-v0", 2),
                            ("tlfsd_point_reach_3d", "lerobot_env_tlfsd/PointReach3D-v0", 3),
                            ("tlfsd_ur5e_reach", "lerobot_env_tlfsd/UR5eReach-v0", 6)):
        cfg = known[name]()
        assert cfg.gym_id == gym_id
        assert cfg.features["agent_pos"].shape == (n,) and cfg.features_map["agent_pos"] == "observation.state"
        assert cfg.features["action"].shape == (n,)
    assert "tlfsd" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("tlfsd") is lerobot_policy_tlfsd.TLFSDLeRobotPolicy


def test_fit_policy_out_then_lerobot_eval_matches_evaluate_policy(tmp_path):
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    lerobot_eval = _lerobot_eval_exe()
    policy_dir, out_dir = tmp_path / "policy", tmp_path / "eval"
    _run([sys.executable, "-m", "tlfsd_torch", "fit", "--dataset", str(DATASET), "--n-points", "51",
          "--policy-out", str(policy_dir), "--policy-env", "tlfsd_torch/PointReach2D-v0", "--no-progress"], 120)
    assert {"config.json", "model.safetensors", "policy_preprocessor.json",
            "policy_postprocessor.json"} <= set(os.listdir(policy_dir))

    n, seed = 12, 3
    _run([lerobot_eval, f"--policy.path={policy_dir}", "--env.type=tlfsd_point_reach_2d",
          f"--eval.n_episodes={n}", f"--eval.batch_size={n}", "--eval.use_async_envs=false",
          "--eval.recording=true", f"--output_dir={out_dir}", "--policy.device=cpu", f"--seed={seed}"], 180)
    info = json.loads((out_dir / "eval_info.json").read_text())
    per = _per_episode(info, seed)
    lr = np.array([e["success"] for e in per], dtype=bool)

    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    assert policy.config.goal == [1.0, 0.0] and policy.config.horizon == 50  # from --policy-env
    gym_eval = evaluate_policy(policy.model, "tlfsd_torch/PointReach2D-v0", n, seed=seed, goal=policy.config.goal)
    assert [e["seed"] for e in per] == gym_eval.seeds == list(range(seed, seed + n))
    np.testing.assert_array_equal(lr, gym_eval.successes)  # episode by episode
    assert info["overall"]["pc_success"] == pytest.approx(100 * gym_eval.success_rate)
    assert 0 < lr.sum() < n  # a dataset of another layout than the env: both outcomes occur


def _per_episode(info: dict, seed: int) -> list[dict]:
    """``[{"seed", "success"}]`` from lerobot-eval's eval_info.json: 0.7 lists episodes with their seeds;
    0.6 lists the successes only (its episodes use seeds ``seed, seed + 1, ...``)."""
    out: list[dict] = []
    for task in info["per_task"]:
        m = task["metrics"]
        if "per_episode" in m:
            out += [{"seed": e["seed"], "success": bool(e["success"])} for e in m["per_episode"]]
        else:
            out += [{"seed": seed + len(out) + i, "success": bool(v)} for i, v in enumerate(m["successes"])]
    return out


def _eval(policy_dir: Path, out_dir: Path, env_type: str, n: int, seed: int, *extra: str) -> tuple[dict, np.ndarray]:
    """``lerobot-eval`` of a checkpoint: its eval_info.json and per-episode successes."""
    _run([_lerobot_eval_exe(), f"--policy.path={policy_dir}", f"--env.type={env_type}", *extra,
          f"--eval.n_episodes={n}", f"--eval.batch_size={n}", "--eval.use_async_envs=false",
          "--eval.recording=true", f"--output_dir={out_dir}", "--policy.device=cpu", f"--seed={seed}"], 240)
    info = json.loads((out_dir / "eval_info.json").read_text())
    per = _per_episode(info, seed)
    assert [e["seed"] for e in per] == list(range(seed, seed + n))
    return info, np.array([e["success"] for e in per], dtype=bool)


def test_lerobot_demo_on_the_dataset_scene(tmp_path):
    """What ``make lerobot-demo`` runs: the policy fitted on the dataset, judged in the
    env of the dataset's scene (``--env.scene``), >= 90 % over 20 episodes, episode by episode the same as
    ``evaluate_policy`` on the same seeds."""
    from tlfsd_torch.envs import scene_kwargs
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    policy_dir = tmp_path / "policy"
    _run([sys.executable, "-m", "tlfsd_torch", "fit", "--dataset", str(DATASET), "--n-points", "51",
          "--policy-out", str(policy_dir), "--no-progress"], 120)
    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    scene = scene_kwargs(str(DATASET))
    np.testing.assert_allclose(policy.config.goal, scene["goal"])  # the dataset's tlfsd_task.json goal
    info, lr = _eval(policy_dir, tmp_path / "eval", "tlfsd_point_reach_2d", 20, 0, f"--env.scene={DATASET}")
    assert info["overall"]["pc_success"] >= 90
    ref = evaluate_policy(policy.model, "tlfsd_torch/PointReach2D-v0", 20, seed=0, env_kwargs=scene)
    np.testing.assert_array_equal(lr, ref.successes)


@pytest.mark.parametrize("env_type,gym_id", [("tlfsd_point_reach_3d", "tlfsd_torch/PointReach3D-v0"),
                                             ("tlfsd_ur5e_reach", "tlfsd_torch/UR5eReach-v0")])
def test_lerobot_eval_3d_and_ur5e(tmp_path, env_type, gym_id):
    """Scripted demos of the env exported as a LeRobot dataset, ``fit --policy-out``,
    ``lerobot-eval`` (4 episodes): the per-episode successes equal ``evaluate_policy``'s."""
    import gymnasium as gym

    import tlfsd_torch.envs  # noqa: F401  (registers the ids)
    from tlfsd_torch.envs.demonstrators import export_demonstrations, scripted_demonstrations
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    env = gym.make(gym_id)
    try:
        root = export_demonstrations(scripted_demonstrations(env, 6, 3, seed=0), tmp_path / "demos")
    finally:
        env.close()
    policy_dir = tmp_path / "policy"
    _run([sys.executable, "-m", "tlfsd_torch", "fit", "--dataset", str(root), "--n-points", "51",
          "--policy-out", str(policy_dir), "--policy-env", gym_id, "--no-progress"], 120)
    info, lr = _eval(policy_dir, tmp_path / "eval", env_type, 4, 7)
    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    ref = evaluate_policy(policy.model, gym_id, 4, seed=7, goal=policy.config.goal)
    np.testing.assert_array_equal(lr, ref.successes)
    assert info["overall"]["pc_success"] == pytest.approx(100 * ref.success_rate)


def test_fit_needs_an_output(tmp_path):
    from tlfsd_torch import cli

    assert cli.main(["fit", "--dataset", str(DATASET), "--no-progress"]) == 2
