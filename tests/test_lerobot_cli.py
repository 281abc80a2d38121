"""TLFSD through LeRobot's own command line: ``tlfsd_torch fit --policy-out`` then ``lerobot-eval``.

Needs the two plugin distributions (``plugins/``), installed into the same environment::

    python -m pip install --no-build-isolation --no-deps -e plugins/lerobot_env_tlfsd -e plugins/lerobot_policy_tlfsd

The commands run once, in the module fixture ``runs``, and each test asserts on its part. What ``make
lerobot-demo`` runs is run as it does: ``python -m tlfsd_torch fit`` and the ``lerobot-eval`` executable, each
its own process (in a thread, beside the rest). The other fits call :func:`tlfsd_torch.cli.main` (the
function behind ``python -m tlfsd_torch``) in this process, and the other evaluations call lerobot-eval's
console entry point, one run after the other in ONE fresh interpreter (:mod:`batch_runs`): each with its
own ``sys.argv``, output and exit status, lerobot and torch imported once.
"""

import contextlib
import importlib.metadata
import io
import json
import os
import shutil
import subprocess
import sys
import threading
import traceback
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local datasets and checkpoints never need the hub
pytest.importorskip("gymnasium")
pytest.importorskip("lerobot")

from batch_runs import Result, Run, run_in_one_interpreter  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATASET = ROOT / "data" / "reaching_2d_obstacle"
PLUGINS = ("lerobot_env_tlfsd", "lerobot_policy_tlfsd")
INSTALL = ("python -m pip install --no-build-isolation --no-deps -e plugins/lerobot_env_tlfsd "
           "-e plugins/lerobot_policy_tlfsd")
ENV = {"OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}  # on top of os.environ, for every subprocess
# the evaluations besides the demo's: (fit's --policy-env and evaluate_policy's env id, lerobot-eval
# --env.type, episodes, seed)
EVAL_2D = ("tlfsd_torch/PointReach2D-v0", "tlfsd_point_reach_2d", 12, 3)
EVALS_3D_UR5E = {"tlfsd_point_reach_3d": ("tlfsd_torch/PointReach3D-v0", "tlfsd_point_reach_3d", 4, 7),
                 "tlfsd_ur5e_reach": ("tlfsd_torch/UR5eReach-v0", "tlfsd_ur5e_reach", 4, 7)}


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
    if not importlib.metadata.entry_points(group="console_scripts", name="lerobot-eval"):
        pytest.skip("no lerobot-eval console entry point in the installed distributions")
    return found


def _subprocess(name: str, cmd: list[str], timeout: float) -> dict:
    """``cmd`` in its own process, from the repository root: a :class:`batch_runs.Result` (as a dict)."""
    try:
        r = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **ENV}, capture_output=True, text=True,
                           timeout=timeout)
        rc, out, err = r.returncode, r.stdout, r.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = None, str(e.stdout or ""), f"{e.stderr or ''}\nran past {timeout} s"
    return Result(name, " ".join(cmd), rc, out, err).to_dict()


def _in_process(name: str, what: str, func) -> dict:
    """``func() -> exit status`` here, its stdout and stderr kept: a :class:`batch_runs.Result` (as a dict)."""
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = func()
    except (Exception, SystemExit):  # noqa: BLE001 - reported by the test that reads this run
        err.write(traceback.format_exc())
        rc = 1
    return Result(name, what, rc, out.getvalue(), err.getvalue()).to_dict()


def _fit_in_process(name: str, args: list[str]) -> dict:
    from tlfsd_torch import cli

    return _in_process(name, f"tlfsd_torch {' '.join(args)} (in process: tlfsd_torch.cli.main)",
                       lambda: cli.main(args))


def _fit_args(dataset: Path, policy_dir: Path, policy_env: str | None, *extra: str) -> list[str]:
    env = ["--policy-env", policy_env] if policy_env else []
    return ["fit", "--dataset", str(dataset), "--n-points", "51", "--policy-out", str(policy_dir), *env, *extra,
            "--no-progress"]


def _eval_args(policy_dir: Path, out_dir: Path, env_type: str, n: int, seed: int, *extra: str) -> list[str]:
    return [f"--policy.path={policy_dir}", f"--env.type={env_type}", *extra, f"--eval.n_episodes={n}",
            f"--eval.batch_size={n}", "--eval.use_async_envs=false", "--eval.recording=true",
            f"--output_dir={out_dir}", "--policy.device=cpu", f"--seed={seed}"]


def _export_scripted(gym_id: str, root: Path) -> Path:
    """Scripted demos of the env (6 around, 3 through, seed 0) exported as a LeRobot dataset under ``root``."""
    import gymnasium as gym

    import tlfsd_torch.envs  # noqa: F401  (registers the ids)
    from tlfsd_torch.envs.demonstrators import export_demonstrations, scripted_demonstrations

    env = gym.make(gym_id)
    try:
        return Path(export_demonstrations(scripted_demonstrations(env, 6, 3, seed=0), root))
    finally:
        env.close()


def _demo_chain(d: Path, exe: str, parts: dict) -> None:
    """``make lerobot-demo``'s two commands, each its own process: fit on the dataset, lerobot-eval in its scene."""
    part = parts["demo"] = {"policy": str(d / "policy"), "eval": str(d / "eval"), "runs": []}
    try:
        part["runs"].append(_subprocess("make lerobot-demo: fit", [
            sys.executable, "-m", "tlfsd_torch", *_fit_args(DATASET, d / "policy", None)], 120))
        if part["runs"][-1]["returncode"] == 0:
            part["runs"].append(_subprocess("make lerobot-demo: lerobot-eval", [
                exe, *_eval_args(d / "policy", d / "eval", "tlfsd_point_reach_2d", 20, 0, f"--env.scene={DATASET}")],
                240))
    except BaseException:  # noqa: BLE001 - a thread's exception would vanish: the demo test reports it
        part["runs"].append(Result("make lerobot-demo", "(thread)", None, "", traceback.format_exc()).to_dict())


def _produce(d: Path) -> dict:
    """Every fit and evaluation of this module; ``{part: {"policy", "eval", "runs": [Result dicts]}}``."""
    exe = _lerobot_eval_exe()
    parts: dict = {}
    demo = threading.Thread(target=_demo_chain, args=(d / "demo", exe, parts))
    demo.start()
    try:
        batch: list[tuple[str, Run]] = []
        for key, (gym_id, env_type, n, seed) in {"2d": EVAL_2D, **EVALS_3D_UR5E}.items():
            part = parts[key] = {"policy": str(d / key / "policy"), "eval": str(d / key / "eval"), "runs": []}
            dataset = DATASET
            if key != "2d":
                exported: list[Path] = []

                def export(gym_id=gym_id, root=d / key / "demos", exported=exported) -> int:
                    exported.append(_export_scripted(gym_id, root))
                    return 0

                part["runs"].append(_in_process(f"{key}: export scripted demos", f"export of {gym_id}'s demos",
                                                export))
                if part["runs"][-1]["returncode"] != 0:
                    continue
                (dataset,) = exported
            # 2-D: a fixed smoothness, at which the dataset's layout and the env's differ enough that both
            # outcomes occur (the episode-by-episode match below then means something)
            extra = ("--smoothness", "0.01") if key == "2d" else ()
            part["runs"].append(_fit_in_process(f"{key}: fit", _fit_args(dataset, d / key / "policy", gym_id, *extra)))
            if part["runs"][-1]["returncode"] == 0:
                batch.append((key, Run(f"{key}: lerobot-eval", _eval_args(
                    d / key / "policy", d / key / "eval", env_type, n, seed), entry_point="lerobot-eval")))
        if batch:
            results = run_in_one_interpreter([r for _, r in batch], d / "batch", ROOT, timeout=660,
                                             env={**os.environ, **ENV})
            for (key, _), res in zip(batch, results, strict=True):
                parts[key]["runs"].append(res.to_dict())
    finally:
        demo.join()
    return parts


@pytest.fixture(scope="module")
def runs(once):
    """All fits and evaluations of this module, once per test session (also under pytest-xdist)."""
    return once("lerobot_cli", _produce)


def _part(runs: dict, key: str) -> tuple[Path, Path]:
    """The part's policy and eval folders, once every one of its runs exited 0 (else: which failed, and why)."""
    part = runs[key]
    for r in part["runs"]:
        Result.from_dict(r).check()
    return Path(part["policy"]), Path(part["eval"])


def _eval_info(out_dir: Path, n: int, seed: int) -> tuple[dict, np.ndarray]:
    """lerobot-eval's eval_info.json and its per-episode successes (seeds ``seed .. seed + n - 1``)."""
    info = json.loads((out_dir / "eval_info.json").read_text())
    per = _per_episode(info, seed)
    assert [e["seed"] for e in per] == list(range(seed, seed + n))
    return info, np.array([e["success"] for e in per], dtype=bool)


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


def test_fit_policy_out_then_lerobot_eval_matches_evaluate_policy(runs):
    """``fit --policy-out --policy-env`` then ``lerobot-eval`` (12 episodes, seed 3) on the plain 2-D env."""
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    policy_dir, out_dir = _part(runs, "2d")
    assert {"config.json", "model.safetensors", "policy_preprocessor.json",
            "policy_postprocessor.json"} <= set(os.listdir(policy_dir))

    gym_id, _, n, seed = EVAL_2D
    info = json.loads((out_dir / "eval_info.json").read_text())
    per = _per_episode(info, seed)
    lr = np.array([e["success"] for e in per], dtype=bool)

    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    assert policy.config.goal == [1.0, 0.0] and policy.config.horizon == 50  # from --policy-env
    gym_eval = evaluate_policy(policy.model, gym_id, n, seed=seed, goal=policy.config.goal)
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


def test_lerobot_demo_on_the_dataset_scene(runs):
    """What ``make lerobot-demo`` runs (``python -m tlfsd_torch fit`` and the ``lerobot-eval`` executable,
    each its own process): the policy fitted on the dataset, judged in the env of the dataset's scene
    (``--env.scene``), >= 90 % over 20 episodes, episode by episode the same as ``evaluate_policy`` on the
    same seeds."""
    from tlfsd_torch.envs import scene_kwargs
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    policy_dir, out_dir = _part(runs, "demo")
    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    scene = scene_kwargs(str(DATASET))
    np.testing.assert_allclose(policy.config.goal, scene["goal"])  # the dataset's tlfsd_task.json goal
    info, lr = _eval_info(out_dir, 20, 0)
    assert info["overall"]["pc_success"] >= 90
    ref = evaluate_policy(policy.model, "tlfsd_torch/PointReach2D-v0", 20, seed=0, env_kwargs=scene)
    np.testing.assert_array_equal(lr, ref.successes)


@pytest.mark.parametrize("env_type,gym_id", [(k, v[0]) for k, v in EVALS_3D_UR5E.items()])
def test_lerobot_eval_3d_and_ur5e(runs, env_type, gym_id):
    """Scripted demos of the env exported as a LeRobot dataset, ``fit --policy-out``,
    ``lerobot-eval`` (4 episodes, seed 7): the per-episode successes equal ``evaluate_policy``'s."""
    from tlfsd_torch.policies import evaluate_policy
    from tlfsd_torch.policies.lerobot_policy import TLFSDLeRobotPolicy

    _, _, n, seed = EVALS_3D_UR5E[env_type]
    policy_dir, out_dir = _part(runs, env_type)
    info, lr = _eval_info(out_dir, n, seed)
    policy = TLFSDLeRobotPolicy.from_pretrained(policy_dir)
    ref = evaluate_policy(policy.model, gym_id, n, seed=seed, goal=policy.config.goal)
    np.testing.assert_array_equal(lr, ref.successes)
    assert info["overall"]["pc_success"] == pytest.approx(100 * ref.success_rate)


def test_fit_needs_an_output(tmp_path):
    from tlfsd_torch import cli

    assert cli.main(["fit", "--dataset", str(DATASET), "--no-progress"]) == 2
