"""A MetaWorld wall task: seeded layouts, wall contacts, labelled episodes (needs ``metaworld``).

:class:`MetaWorldTask` wraps ``gymnasium.make("Meta-World/MT1", env_name=...)`` as a
:class:`~tlfsd_torch.envs.simulator.Task`: a seed is one layout (``seed % 50`` of MetaWorld's own
``MT1(name, seed=seed // 50)``), :meth:`MetaWorldTask.wall_contact` reads ``data.contact``, and
:meth:`MetaWorldTask.run` records an :class:`Episode`, successful when the env reports success
and nothing touched the wall. See :mod:`tlfsd_torch.envs.metaworld`.

Units: metres (MetaWorld's world frame) and env steps (12.5 ms).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import InputError
from ..rollout import Rollout
from ..simulator import EpisodeBase, TaskBase

__all__ = ["TASKS", "WALL_BOX", "MOCAP_STEP", "Episode", "MetaWorldTask"]

#: the wall box ``(low, high)`` in metres, the same in every wall task
WALL_BOX = (np.array([-0.02, 0.74, 0.0]), np.array([0.22, 0.76, 0.12]))

MOCAP_STEP = 0.01  # metres of hand (mocap) motion per step for an action of 1


@dataclass(frozen=True)
class _Spec:
    expert: str          # class name in metaworld.policies
    via_object: bool     # the hand must visit the object on its way (a via point at the grasp phase)


TASKS: dict[str, _Spec] = {
    "reach-wall-v3": _Spec("SawyerReachWallV3Policy", False),
    "push-wall-v3": _Spec("SawyerPushWallV3Policy", True),
    "pick-place-wall-v3": _Spec("SawyerPickPlaceWallV3Policy", True),
}

_BLOCK = 50  # MetaWorld's MT1 benchmark draws 50 layouts per seed


def _import_metaworld():
    try:
        import gymnasium as gym
        import metaworld  # noqa: F401  (registers the Meta-World/* ids)
        import mujoco
    except ImportError as e:  # pragma: no cover - depends on the extra
        raise ImportError("the MetaWorld adapter needs metaworld and mujoco<3.17: "
                          "pip install 'tlfsd_torch[metaworld]'") from e
    return gym, mujoco


@dataclass
class Episode(EpisodeBase):
    """One rollout of a controller in a :class:`MetaWorldTask`.

    Its :attr:`label`: the env's success and no wall contact (:attr:`contact_fails`).

    Attributes
    ----------
    hand : ndarray ``(T + 1, 3)``
        Hand positions (MetaWorld's ``obs[0:3]``, the end effector), metres, from the reset to the
        last recorded step. MetaWorld judges reaching by the tool centre between the fingers, a
        few centimetres below.
    obj : ndarray ``(T + 1, 3)``
        Object positions.
    gripper : ndarray ``(T,)``
        Gripper effort sent at each step.
    goal : ndarray ``(3,)``
    success : bool
        The env reported success within the episode.
    wall_contact : bool
        Something other than the table touched the wall.
    steps : int
        Steps run (the recording may stop earlier, see :meth:`MetaWorldTask.run`).
    seed : int
    observations : ndarray ``(T + 1, 39)``
        MetaWorld's observations at the recorded steps.
    actions : ndarray ``(T, 4)``
        The actions sent (after clipping to [-1, 1]).
    """

    hand: np.ndarray
    obj: np.ndarray
    gripper: np.ndarray
    goal: np.ndarray
    success: bool
    wall_contact: bool
    steps: int
    seed: int
    observations: np.ndarray
    actions: np.ndarray

    @property
    def path(self) -> np.ndarray:
        """The hand path ``(T + 1, 3)``: what the demos keep."""
        return self.hand


class MetaWorldTask(TaskBase):
    """One MetaWorld wall task with seeded layouts, wall-contact detection and labelled rollouts.

    :meth:`run` records an :class:`Episode`; the stall test watches the hand.

    Parameters
    ----------
    name : str
        A key of :data:`TASKS`.
    max_steps : int
        Episode length (MetaWorld's own is 500).
    """

    position = slice(0, 3)

    def __init__(self, name: str = "reach-wall-v3", *, max_steps: int = 500):
        if name not in TASKS:
            raise InputError(f"unknown MetaWorld task {name!r}; choose one of {sorted(TASKS)}")
        if not isinstance(max_steps, int) or not 1 <= max_steps <= 500:
            raise InputError(f"max_steps must be an int in [1, 500], got {max_steps!r}")
        gym, mujoco = _import_metaworld()
        self.name, self.spec, self.max_steps = name, TASKS[name], max_steps
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.gym_env = gym.make("Meta-World/MT1", env_name=name, seed=0)
            self.gym_env.reset(seed=0)  # MetaWorld wants a task set once before it steps
        self.env = self.gym_env.unwrapped
        m = self.env.model
        body = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        self._wall, self._table = body("wall"), body("tablelink")
        self._geom_body = np.asarray(m.geom_bodyid)
        self.obs: np.ndarray | None = None
        self._blocks: dict[int, list] = {}

    # ------------------------------------------------------------------ env
    def layout(self, seed: int) -> Any:
        """The ``metaworld.Task`` of ``seed``: layout ``seed % 50`` of ``metaworld.MT1(name, seed=seed // 50)``.

        MetaWorld draws the object and goal from the task's reset space itself; blocks of 50 are
        built once (about 1 s) and kept.
        """
        import metaworld

        block = int(seed) // _BLOCK
        if block not in self._blocks:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._blocks[block] = metaworld.MT1(self.name, seed=block).train_tasks
        return self._blocks[block][int(seed) % _BLOCK]

    def reset(self, seed: int) -> np.ndarray:
        """Reset to the layout of ``seed`` (:meth:`layout`).

        Returns
        -------
        ndarray ``(39,)``
            MetaWorld's observation: ``[0:3]`` hand, ``[3]`` gripper opening, ``[4:7]`` object,
            ``[36:39]`` goal.
        """
        if not isinstance(seed, int | np.integer) or seed < 0:
            raise InputError(f"seed must be an int >= 0, got {seed!r}")
        self.env.set_task(self.layout(seed))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _ = self.env.reset()
        self.obs = np.asarray(obs, dtype=np.float64)
        return self.obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """One env step. Returns ``(observation (39,), success, wall_contact)``."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        if not np.all(np.isfinite(a)):
            raise InputError(f"action must be finite, got {action!r}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obs, _, _, _, info = self.env.step(a.astype(np.float32))
        self.obs = np.asarray(obs, dtype=np.float64)
        return self.obs, bool(info["success"]), self.wall_contact()

    def wall_contact(self) -> bool:
        """Whether anything but the table touches the wall now: an active contact in ``data.contact``.

        A contact is active (the wall pushes back) while its distance is under its margin
        (``includemargin``: the fingers' geoms have a 1 mm margin, the wall none), so a finger
        resting against the wall within that millimetre counts, not only a penetrating one.
        """
        d = self.env.data
        n = int(d.ncon)
        if n == 0:
            return False
        c = d.contact
        b1, b2 = self._geom_body[c.geom1[:n]], self._geom_body[c.geom2[:n]]
        wall = (b1 == self._wall) | (b2 == self._wall)
        table = (b1 == self._table) | (b2 == self._table)
        return bool(np.any(wall & ~table & (c.dist[:n] < c.includemargin[:n])))

    def episode(self, r: Rollout, seed: int) -> Episode:
        """The :class:`Episode` of the rollout ``r`` (:meth:`run`)."""
        O, A = r.observations, r.actions.reshape(-1, 4)
        return Episode(O[:, 0:3], O[:, 4:7], A[:, 3], O[0, 36:39].copy(), r.success, r.wall_contact, r.steps,
                       seed, O, A)
