"""TLFSD as a policy in the reaching environments (tlfsd_torch.policies)."""

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")

import tlfsd_torch.envs as te  # noqa: E402
from tlfsd_torch import TLFSD  # noqa: E402
from tlfsd_torch.envs.demonstrators import scripted_demonstrations  # noqa: E402
from tlfsd_torch.errors import DimensionMismatchError, InputError  # noqa: E402
from tlfsd_torch.policies import (  # noqa: E402
    GMRMeanPlanner,
    TLFSDPolicy,
    VectorTLFSDPolicy,
    evaluate_policy,
    plan_action,
    refine_in_env,
)

te.register_envs()
P2, P3, UR = te.ENV_IDS


def _has_kinematics():
    try:
        import tlfsd_torch.kinematics  # noqa: F401

        return True
    except ImportError:  # pragma: no cover
        return False


OBSTACLE_IDS = [P2, P3] + ([UR] if _has_kinematics() else [])
_FITS: dict = {}


def fitted(env_id):
    """TLFSD on the scripted labelled demos, and the same model on the successful ones only."""
    if env_id not in _FITS:
        env = gym.make(env_id)
        d = scripted_demonstrations(env, n_around=6, n_through=3, seed=0)
        T = env.unwrapped.horizon + 1
        _FITS[env_id] = (TLFSD(n_points=T).fit(d.successful, d.failed), TLFSD(n_points=T).fit(d.successful), env)
    return _FITS[env_id]


@pytest.mark.parametrize("env_id", OBSTACLE_IDS)
def test_tlfsd_succeeds_and_beats_successful_only(env_id):
    model, model_ok, _ = fitted(env_id)
    tl = evaluate_policy(model, env_id, 100, seed=0)
    so = evaluate_policy(model_ok, env_id, 100, seed=0)
    assert tl.n_reproduce_calls == 1  # 100 random starts, one batched plan
    assert tl.success_rate >= 0.9, tl.success_rate
    assert tl.success_rate - so.success_rate >= 0.5, (tl.success_rate, so.success_rate)
    starts = np.stack([p[0] for p in tl.paths])
    assert np.unique(starts.round(6), axis=0).shape[0] == 100  # random starts


def test_gmr_mean_baseline_fails():
    _, model_ok, _ = fitted(P2)
    r = evaluate_policy(GMRMeanPlanner(model_ok), P2, 20, seed=0)
    assert r.success_rate <= 0.1


class _Counting:
    """A model proxy counting reproduce calls (what the policy asks the model for)."""

    def __init__(self, model):
        self.model, self.calls, self.batches = model, 0, []
        self.n_points, self.dtype, self.device = model.n_points, model.dtype, model.device

    def reproduce(self, constraints, **kw):
        self.calls += 1
        self.batches.append(max(torch.as_tensor(v).reshape(-1, torch.as_tensor(v).shape[-1]).shape[0]
                                for v in constraints.values()))
        return self.model.reproduce(constraints, **kw)


def test_vector_policy_one_batched_call_same_actions_as_single():
    model, _, env = fitted(P2)
    u = env.unwrapped
    B = 64
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(P2) for _ in range(B)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    counted = _Counting(model)
    vp = VectorTLFSDPolicy(counted, u.goal, horizon=u.horizon)
    obs, _ = venv.reset(seed=list(range(B)))
    vp.reset(obs)
    singles, envs, sobs = [], [], []
    for i in range(B):
        e = gym.make(P2)
        o, _ = e.reset(seed=i)
        p = TLFSDPolicy(model, u.goal, horizon=u.horizon)
        p.reset(o)
        singles.append(p)
        envs.append(e)
        sobs.append(o)
    done = np.zeros(B, bool)
    for _ in range(u.horizon):
        a = vp.act(obs)
        a_single = np.stack([p.act(o) for p, o in zip(singles, sobs, strict=True)])
        np.testing.assert_allclose(a[~done], a_single[~done], rtol=0, atol=1e-12)
        obs, _, term, trunc, _ = venv.step(a)
        for i in range(B):
            if not done[i]:
                sobs[i] = envs[i].step(a_single[i])[0]
        done |= term | trunc
        if done.all():
            break
    assert done.all()
    assert counted.calls == 1 and counted.batches == [B]  # all 64 planned in one batched call
    venv.close()


def test_autoreset_replans_reset_subenvs_together():
    model, _, env = fitted(P2)
    u = env.unwrapped
    venv = gym.vector.SyncVectorEnv([lambda: gym.make(P2) for _ in range(8)])  # NEXT_STEP autoreset
    counted = _Counting(model)
    vp = VectorTLFSDPolicy(counted, u.goal, horizon=u.horizon)
    obs, _ = venv.reset(seed=list(range(8)))
    successes = []
    for _ in range(2 * (u.horizon + 2)):
        obs, _, term, trunc, info = venv.step(vp.act(obs))
        if (term | trunc).any():
            successes += list(np.asarray(info["is_success"])[term | trunc])
        if len(successes) >= 16:
            break
    assert len(successes) == 16 and all(successes)  # two episodes each, the second re-planned
    assert counted.calls == 2 and counted.batches == [8, 8]
    venv.close()


def test_replanning_is_cheap_and_still_succeeds():
    model, _, _ = fitted(P2)
    r = evaluate_policy(model, P2, 50, seed=100, replan_every=10)
    assert r.success_rate >= 0.9
    assert r.n_reproduce_calls == 1 + 4  # at steps 10, 20, 30, 40, each a batched call
    # every re-plan index set is cached after the first episode: a second run adds no plans
    n_plans = model.plan_cache_size
    evaluate_policy(model, P2, 10, seed=7, replan_every=10)
    assert model.plan_cache_size == n_plans


def test_single_policy_counts_steps_without_phase_and_plan_action():
    model, _, env = fitted(P2)
    u = env.unwrapped
    p = TLFSDPolicy(model, u.goal, phase_key=None)
    obs, _ = env.reset(seed=2)
    X = p.reset(obs)
    np.testing.assert_allclose(X[0].numpy(), obs["agent_pos"], atol=1e-12)
    np.testing.assert_allclose(X[-1].numpy(), u.goal, atol=1e-12)
    for k in range(3):
        np.testing.assert_allclose(p.act(obs), X[k + 1].numpy())
    # a horizon twice the plan's resolution interpolates half-way between plan points
    a = plan_action(X[None], torch.tensor([0]), 2 * (X.shape[0] - 1))[0]
    torch.testing.assert_close(a, 0.5 * (X[0] + X[1]))
    with pytest.raises(DimensionMismatchError):
        p.act({"agent_pos": np.zeros(3)})
    with pytest.raises(InputError):
        TLFSDPolicy(model, u.goal, replan_every=0)
    with pytest.raises(InputError):
        TLFSDPolicy(object(), u.goal)


def test_refine_in_env_labels_by_is_success():
    env = gym.make(P2)
    d = scripted_demonstrations(env, n_around=6, n_through=3, seed=0)
    model = TLFSD(n_points=51).fit(d.successful)  # successful only: its reproduction crosses the box
    hist = refine_in_env(model, env, seed=4, max_iterations=4)
    assert not hist.steps[0].label and hist.succeeded
    assert [s.label for s in hist.steps] == [r["is_success"] for r in hist.rollouts]
    assert model.failed_.shape[0] >= 1  # the failed reproduction joined the failed set
