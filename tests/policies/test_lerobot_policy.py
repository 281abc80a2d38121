"""TLFSD as a LeRobot policy, run inside lerobot's own evaluation loop."""

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
gym = pytest.importorskip("gymnasium")
pytest.importorskip("lerobot")

import tlfsd_torch.envs as te  # noqa: E402
from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs.demonstrators import export_demonstrations, scripted_demonstrations  # noqa: E402
from tlfsd_torch.policies import evaluate_policy  # noqa: E402
from tlfsd_torch.policies.lerobot_policy import NotTrainableError, TLFSDLeRobotConfig, TLFSDLeRobotPolicy  # noqa: E402

te.register_envs()
P2 = "tlfsd_torch/PointReach2D-v0"
# a speed limit below the plan's step length: the follower lags, and the starts farthest from the
# goal run out of time, so the episodes have both outcomes and the comparison is per episode
MIXED = {"max_step": 0.02, "start_radius": 0.3}


@pytest.fixture(scope="module")
def fitted():
    env = gym.make(P2)
    d = scripted_demonstrations(env, n_around=6, n_through=3, seed=0)
    return TLFSD(n_points=51).fit(d.successful, d.failed), env, d


def _lerobot_eval(policy, path, env_kwargs, n_episodes, batch_size, start_seed):
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import eval_policy

    pre, post = make_pre_post_processors(policy.config, pretrained_path=path)
    ident = PolicyProcessorPipeline(steps=[])
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(P2, **env_kwargs) for _ in range(batch_size)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    try:
        return eval_policy(venv, policy, ident, ident, pre, post, n_episodes=n_episodes, start_seed=start_seed)
    finally:
        venv.close()


def test_roundtrip_and_same_pc_success_as_gym_eval(fitted, tmp_path):
    from lerobot.policies.factory import get_policy_class

    model, env, _ = fitted
    policy = TLFSDLeRobotPolicy.from_model(model, env.unwrapped.goal, device="cpu")
    assert policy.config.type == "tlfsd" and get_policy_class("tlfsd") is TLFSDLeRobotPolicy
    policy.save_pretrained(tmp_path)
    assert {"config.json", "model.safetensors"} <= set(os.listdir(tmp_path))
    loaded = TLFSDLeRobotPolicy.from_pretrained(tmp_path)
    assert isinstance(loaded.config, TLFSDLeRobotConfig)
    sd, sd2 = policy.state_dict(), loaded.state_dict()
    assert sd.keys() == sd2.keys() and all(torch.equal(sd[k], sd2[k]) for k in sd)
    starts = torch.stack([torch.as_tensor(env.unwrapped.sample_start(np.random.default_rng(i))) for i in range(5)])
    cons = {0: starts, -1: torch.as_tensor(env.unwrapped.goal)}
    torch.testing.assert_close(loaded.model.reproduce(cons), model.reproduce(cons), rtol=0, atol=1e-12)

    for kw, n in (({}, 40), (MIXED, 40)):
        info = _lerobot_eval(loaded, tmp_path, kw, n_episodes=n, batch_size=10, start_seed=0)
        gym_eval = evaluate_policy(model, P2, n, seed=0, env_kwargs=kw)
        lr = np.array([e["success"] for e in info["per_episode"]])
        assert [e["seed"] for e in info["per_episode"]] == gym_eval.seeds
        np.testing.assert_array_equal(lr, gym_eval.successes)  # episode by episode
        assert info["aggregated"]["pc_success"] == pytest.approx(100 * gym_eval.success_rate)
        if kw:
            assert 0.2 < gym_eval.success_rate < 0.95  # both outcomes occur
        else:
            assert gym_eval.success_rate >= 0.9


def test_select_action_batches_and_errors(fitted):
    model, env, _ = fitted
    policy = TLFSDLeRobotPolicy.from_model(model, env.unwrapped.goal, device="cpu")
    x = torch.tensor([[0.0, 0.05], [0.02, -0.03]], dtype=torch.float32)
    batch = {"observation.state": x, "observation.phase": torch.zeros(2, 1)}
    a = policy.select_action(batch)
    X = model.reproduce({0: x.double(), -1: torch.as_tensor(env.unwrapped.goal)})
    torch.testing.assert_close(a, X[:, 1])
    chunk = policy.predict_action_chunk({**batch, "observation.phase": torch.full((2, 1), 1 / 50)})
    assert chunk.shape == (2, 50, 2)
    torch.testing.assert_close(chunk[:, 0], X[:, 2])
    with pytest.raises(NotTrainableError):
        policy.forward(batch)
    with pytest.raises(ValueError):
        policy.select_action({"observation.state": torch.zeros(2, 3)})


def test_fit_from_exported_lerobot_dataset(fitted, tmp_path):
    _, env, demos = fitted
    root = export_demonstrations(demos, tmp_path / "scripted", fps=25)
    policy = TLFSDLeRobotPolicy.from_dataset(root, env.unwrapped.goal, horizon=50, device="cpu")
    assert policy.model.successful_.shape[0] == len(demos.successful)
    assert policy.model.failed_.shape[0] == len(demos.failed)
    r = evaluate_policy(policy.model, P2, 30, seed=0)
    assert r.success_rate >= 0.9


def test_model_is_a_submodule_with_its_buffers(fitted):
    model, env, _ = fitted
    policy = TLFSDLeRobotPolicy.from_model(model, env.unwrapped.goal, device="cpu")
    assert dict(policy.named_modules())["model"] is policy.model
    sd = policy.state_dict()
    assert set(sd) == {f"model.{k}" for k in model.state_dict()}
    cons = {0: torch.tensor([[0.0, 0.05], [0.02, -0.03]], dtype=torch.float64),
            -1: torch.as_tensor(env.unwrapped.goal)}
    X = model.reproduce(cons)
    # a file written when the policy kept its own copies (keys fitted__...) still loads
    legacy = {"fitted__" + k: v for k, v in model.state_dict().items()}
    old = TLFSDLeRobotPolicy(policy.config)
    assert not old.model.is_fitted
    old.load_state_dict(legacy)
    assert torch.equal(old.model.reproduce(cons), X)
    # conversions reach the model; planning follows (no copies to go stale)
    batch = {"observation.state": cons[0].float(), "observation.phase": torch.zeros(2, 1)}
    a64 = policy.select_action(batch)
    policy.to(torch.float32)
    assert policy.model.dtype == torch.float32 and policy.model.successful_.dtype == torch.float32
    a32 = policy.select_action(batch)
    torch.testing.assert_close(a32, a64, rtol=1e-4, atol=1e-4)
