"""Gymnasium environments in which a TLFSD reproduction is a policy (needs ``gymnasium``).

Registered ids (importing :mod:`tlfsd_torch.envs` registers them; :func:`register_envs` does it
again, idempotently; importing :mod:`tlfsd_torch` alone registers nothing and does not import
gymnasium):

``tlfsd_torch/PointReach2D-v0``, ``tlfsd_torch/PointReach3D-v0``
    :class:`PointReachEnv`: a point reaching a goal past a hidden box.
``tlfsd_torch/UR5eReach-v0``
    :class:`UR5eReachEnv`: a kinematic UR5e driven in joint space whose tool must reach a goal
    past a hidden box (needs :mod:`tlfsd_torch.kinematics`).

Gymnasium 1.x loads no plugins at import, so a fresh process names the module in the id
(Gymnasium's ``"module:id"`` form, which imports the module first), or imports it:

>>> import gymnasium as gym                                                      # doctest: +SKIP
>>> env = gym.make("tlfsd_torch.envs:tlfsd_torch/PointReach2D-v0")              # doctest: +SKIP
>>> import tlfsd_torch.envs; env = gym.make("tlfsd_torch/PointReach2D-v0")      # doctest: +SKIP

Every env: ``Dict`` observation with ``"agent_pos"`` (planning state, float64) and ``"phase"``
(step / horizon), action = the next target state, ``info["is_success"]``, a TimeLimit of
``horizon + horizon // 5`` steps, ``rgb_array`` rendering. See :mod:`tlfsd_torch.envs.base`.
"""

from __future__ import annotations

import gymnasium as gym

from .base import ReachEnv
from .point_reach import PointReachEnv, default_obstacle, scene_kwargs

__all__ = ["ReachEnv", "PointReachEnv", "UR5eReachEnv", "default_obstacle", "scene_kwargs", "register_envs",
           "ENV_IDS", "HORIZON"]

HORIZON = 50  # steps of the registered envs' nominal motion (a plan of HORIZON + 1 points)

ENV_IDS = ("tlfsd_torch/PointReach2D-v0", "tlfsd_torch/PointReach3D-v0", "tlfsd_torch/UR5eReach-v0")

_SPECS = {
    "tlfsd_torch/PointReach2D-v0": ("tlfsd_torch.envs.point_reach:PointReachEnv", {"dim": 2, "horizon": HORIZON}),
    "tlfsd_torch/PointReach3D-v0": ("tlfsd_torch.envs.point_reach:PointReachEnv", {"dim": 3, "horizon": HORIZON}),
    "tlfsd_torch/UR5eReach-v0": ("tlfsd_torch.envs.ur5e_reach:UR5eReachEnv", {"horizon": HORIZON}),
}


def register_envs() -> tuple[str, ...]:
    """Register the environments with gymnasium (idempotent: ids already registered are kept).

    Returns
    -------
    tuple of str
        The registered ids.
    """
    for env_id, (entry, kwargs) in _SPECS.items():
        if env_id in gym.registry:
            continue
        h = kwargs["horizon"]
        gym.register(id=env_id, entry_point=entry, kwargs=dict(kwargs), max_episode_steps=h + h // 5)
    return tuple(_SPECS)


def __getattr__(name: str):
    # the UR5e env needs the kinematics module (pytorch-kinematics); import it only when asked
    if name == "UR5eReachEnv":
        from .ur5e_reach import UR5eReachEnv

        return UR5eReachEnv
    raise AttributeError(name)


register_envs()
