"""LeRobot env plugin: tlfsd_torch's reaching environments for ``lerobot-eval``.

LeRobot's command lines import every installed distribution whose name starts with
``lerobot_env_`` (``lerobot.utils.import_utils.register_third_party_plugins``); importing this
module registers three ``EnvConfig`` types:

=========================  ==================================  =============================
``--env.type=``            gymnasium env (tlfsd_torch id)      ``observation.state``
=========================  ==================================  =============================
``tlfsd_point_reach_2d``   ``tlfsd_torch/PointReach2D-v0``     point position ``(2,)``
``tlfsd_point_reach_3d``   ``tlfsd_torch/PointReach3D-v0``     point position ``(3,)``
``tlfsd_ur5e_reach``       ``tlfsd_torch/UR5eReach-v0``        UR5e joints ``(6,)`` (rad)
=========================  ==================================  =============================

Observations: the env's ``agent_pos`` -> ``observation.state``, ``phase`` (step / horizon) ->
``observation.phase`` (what the ``tlfsd`` policy reads), ``environment_state`` (goal, phase; added by
:class:`EnvironmentState`, for LeRobot's ACT and diffusion policies) ->
``observation.environment_state``, and for the UR5e ``tool_pos`` -> ``observation.tool_pos``. The
action is the next target state (``control_mode="position"``), cast to float32 by the env
postprocessor (LeRobot steps sims in float32); ``info["is_success"]`` is the env's.

LeRobot builds each env with ``gym.make(package_name/task)`` after importing ``package_name``,
also in its worker processes (``--eval.use_async_envs=true``, the default), where only that package is
imported. ``import tlfsd_torch`` registers nothing, so the ids used here live in this plugin's own
namespace, ``lerobot_env_tlfsd/PointReach2D-v0`` ..., registered on import with the very spec
(entry point, kwargs, episode limit) of the ``tlfsd_torch/...`` id.

The envs are state-only (no camera): run ``lerobot-eval`` with ``--eval.recording=true`` (otherwise
lerobot renders videos from the observation and fails) and ``--eval.n_episodes`` equal to
``--eval.batch_size`` (lerobot 0.7.1 records every batch into the same folder)::

    lerobot-eval --policy.path=out/tlfsd_policy --env.type=tlfsd_point_reach_2d --eval.n_episodes=20 \\
        --eval.batch_size=20 --eval.recording=true --policy.device=cpu --output_dir=out/eval_2d
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

try:  # lerobot 0.7: env configs describe their sims through sim_settings(); 0.6 builds them in create_envs
    from lerobot.envs.configs import _gym_settings
except ImportError:
    _gym_settings = None
from lerobot.processor import DeviceProcessorStep, PolicyProcessorPipeline
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

import tlfsd_torch.envs as _tlfsd_envs
from tlfsd_torch.envs import scene_kwargs

__all__ = ["TLFSDPointReach2DEnv", "TLFSDPointReach3DEnv", "TLFSDUR5eReachEnv", "register_gym_ids", "NAMESPACE"]

NAMESPACE = "lerobot_env_tlfsd"
OBS_PHASE = "observation.phase"


class EnvironmentState(gym.ObservationWrapper):
    """Adds ``environment_state = (goal, phase)``, shape ``(n + 1,)``, to a tlfsd env's observation.

    LeRobot's ACT and diffusion policies refuse state-only inputs without an environment state
    (``validate_features``); the goal and the phase are what a policy of these envs needs besides
    the state. The ``tlfsd`` policy ignores it.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._goal = np.asarray(env.unwrapped.goal, dtype=np.float64).reshape(-1)
        box = gym.spaces.Box(-np.inf, np.inf, shape=(self._goal.size + 1,), dtype=np.float64)
        self.observation_space = gym.spaces.Dict({**env.observation_space.spaces, "environment_state": box})

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {**observation, "environment_state": np.concatenate([self._goal, observation["phase"]])}


def _make_with_environment_state(inner: str, **kwargs: Any) -> gym.Env:
    """The tlfsd env at entry point ``inner``, with :class:`EnvironmentState`."""
    from gymnasium.envs.registration import load_env_creator

    return EnvironmentState(load_env_creator(inner)(**kwargs))


def register_gym_ids() -> tuple[str, ...]:
    """Register ``lerobot_env_tlfsd/<name>`` for every ``tlfsd_torch/<name>`` (idempotent): the same env, kwargs
    and episode limit, with :class:`EnvironmentState`; returns the ids."""
    ids = []
    for src in _tlfsd_envs.register_envs():
        dst = f"{NAMESPACE}/{src.split('/', 1)[1]}"
        if dst not in gym.registry:
            spec = gym.spec(src)
            gym.register(id=dst, entry_point=_make_with_environment_state,
                         kwargs={"inner": spec.entry_point, **spec.kwargs}, max_episode_steps=spec.max_episode_steps)
        ids.append(dst)
    return tuple(ids)


def _features(n: int, extra: dict[str, int] | None = None) -> dict[str, PolicyFeature]:
    f = {ACTION: PolicyFeature(FeatureType.ACTION, (n,)), "agent_pos": PolicyFeature(FeatureType.STATE, (n,)),
         "phase": PolicyFeature(FeatureType.STATE, (1,)),
         "environment_state": PolicyFeature(FeatureType.ENV, (n + 1,))}
    for k, m in (extra or {}).items():
        f[k] = PolicyFeature(FeatureType.STATE, (m,))
    return f


def _features_map(extra: tuple[str, ...] = ()) -> dict[str, str]:
    m = {ACTION: ACTION, "agent_pos": OBS_STATE, "phase": OBS_PHASE, "environment_state": OBS_ENV_STATE}
    m.update({k: f"observation.{k}" for k in extra})
    return m


@dataclass
class _TLFSDReachEnv(EnvConfig):
    """Options shared by the tlfsd reaching envs; ``None`` keeps the env's own default.

    Attributes
    ----------
    max_step : float, optional
        Speed limit per step (env units: m, or rad for the UR5e).
    start_radius : float, optional
        Radius of the ball the start is sampled from.
    goal_tolerance : float, optional
        Distance to the goal that counts as reached.
    episode_length : int, optional
        Episode limit in steps (default ``horizon + horizon // 5`` = 60).
    scene : str, optional
        A dataset folder (or its ``tlfsd_task.json``) written by the project's generators
        (``data/reaching_2d_obstacle``): the env takes that scene's hidden box and goal, starts
        in the ball round its novel starts, and scales the speed limit and the goal tolerance by
        its start-goal distance (``scale_m``), so that a policy fitted on the dataset is judged where
        its demonstrations were recorded (point envs only).
    """

    fps: int = 25
    max_step: float | None = None
    start_radius: float | None = None
    goal_tolerance: float | None = None
    episode_length: int | None = None
    scene: str | None = None

    @property
    def package_name(self) -> str:
        return NAMESPACE

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {k: getattr(self, k) for k in ("max_step", "start_radius", "goal_tolerance")
                              if getattr(self, k) is not None}
        if self.episode_length is not None:
            kw["max_episode_steps"] = int(self.episode_length)
        if self.scene is not None:
            kw = {**scene_kwargs(self.scene), **kw}  # explicit options win
        return kw

    def sim_settings(self) -> dict[str, Any]:
        # the action is the next target state: an absolute position command
        if _gym_settings is None:
            raise NotImplementedError("sim_settings() is lerobot 0.7's; this lerobot builds envs in create_envs()")
        return _gym_settings(self, "position")

    def get_env_processors(self) -> tuple[PolicyProcessorPipeline, PolicyProcessorPipeline]:
        """Identity on observations; actions cast to float32 on the CPU.

        The env steps in float32 anyway (LeRobot's vector env casts every action); the cast also makes
        ``--eval.recording=true`` work for policies that plan in float64 (``tlfsd``), since the
        recording dataset's ``action`` feature is float32.
        """
        post = PolicyProcessorPipeline(steps=[DeviceProcessorStep(device="cpu", float_dtype="float32")])
        return PolicyProcessorPipeline(steps=[]), post


@EnvConfig.register_subclass("tlfsd_point_reach_2d")
@dataclass
class TLFSDPointReach2DEnv(_TLFSDReachEnv):
    """``tlfsd_torch/PointReach2D-v0``: a 2-D point reaching ``(1, 0)`` past a hidden box."""

    task: str | None = "PointReach2D-v0"
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(2))
    features_map: dict[str, str] = field(default_factory=_features_map)


@EnvConfig.register_subclass("tlfsd_point_reach_3d")
@dataclass
class TLFSDPointReach3DEnv(_TLFSDReachEnv):
    """``tlfsd_torch/PointReach3D-v0``: a 3-D point reaching ``(1, 0, 0)`` past a hidden box."""

    task: str | None = "PointReach3D-v0"
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(3))
    features_map: dict[str, str] = field(default_factory=_features_map)


@EnvConfig.register_subclass("tlfsd_ur5e_reach")
@dataclass
class TLFSDUR5eReachEnv(_TLFSDReachEnv):
    """``tlfsd_torch/UR5eReach-v0``: a kinematic UR5e in joint space (state = 6 joints, rad)."""

    task: str | None = "UR5eReach-v0"
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(6, {"tool_pos": 3}))
    features_map: dict[str, str] = field(default_factory=lambda: _features_map(("tool_pos",)))


register_gym_ids()
