"""MetaWorld's wall tasks as a source of labelled demonstrations and a place to run TLFSD (needs ``metaworld``).

Install with ``pip install 'tlfsd_torch[metaworld]'`` (MetaWorld 3.x with ``mujoco>=3.3,<3.17``:
newer mujoco breaks MetaWorld's mocap reset).

Tasks: ``reach-wall-v3`` (bring the hand to a goal behind a wall), ``push-wall-v3`` (push the puck
round the wall to a goal on the table) and ``pick-place-wall-v3`` (lift the puck over the wall).
The wall is the box x in [-0.02, 0.22] m, y in [0.74, 0.76] m, z in [0, 0.12] m.

What the adapter adds to ``gymnasium.make("Meta-World/MT1", env_name=...)``:

- **Seeded episodes.** MetaWorld's MT1 wrapper picks one of its 50 layouts at random on each
  reset; :meth:`MetaWorldTask.reset` makes a seed one layout: ``seed % 50`` of MetaWorld's own
  ``MT1(name, seed=seed // 50)``, so any number of distinct, reproducible layouts exist.
- **Wall contacts**, read from ``data.contact``: any contact of the wall with something other
  than the table (the hand, the fingers, the puck).
- **Labels**: an episode is successful when the env reports success within its 500 steps *and*
  nothing touched the wall (:attr:`Episode.label`). The benchmark scores policies the same way.
- **Demonstrators** (:func:`demonstrations`): MetaWorld's scripted expert (successful), and
  realistic failures: the straight controller (a P-controller at the goal), and a careless expert
  that clears the wall by a random, too small margin; or a crowd of people going over the wall or
  round either end of it with random margins (``demonstrator="crowd"``, :func:`route_controller`).
  Every episode is labelled by the env, not by what the demonstrator meant.
- **A TLFSD policy** (:class:`PlanFollower`): plans the hand path from the observed hand start
  through the object (a via point at the demonstrated grasp phase, where the task has one) to the
  goal, and follows it with the P-controller ``a = clip(k (target - hand), -1, 1)``, ``k = 25``,
  with the demonstrated gripper profile.

>>> task = MetaWorldTask("reach-wall-v3")                                   # doctest: +SKIP
>>> demos = demonstrations(task, n_successful=5, n_failed=5, seed=1000)     # doctest: +SKIP
>>> model = TLFSD(resample="time").fit(demos.successful, demos.failed)      # doctest: +SKIP
>>> task.run(PlanFollower(model, demos), seed=0).label                      # doctest: +SKIP
True

Units: metres (MetaWorld's world frame) and env steps (``frame_skip = 5`` physics steps of 2.5 ms:
12.5 ms, so 80 steps a second; exported datasets say ``fps = 80``).
"""

from __future__ import annotations

import inspect
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import InputError
from .demonstrators import LabelledDemos
from .rollout import rollout

__all__ = ["TASKS", "MetaWorldTask", "Episode", "MetaWorldDemos", "demonstrations", "PlanFollower",
           "expert_controller", "straight_controller", "careless_expert", "export_metaworld_demos", "WALL_BOX",
           "bc_features", "behaviour_cloning_pairs", "ROUTES", "route_controller", "GAIN", "MOCAP_STEP", "APPROACH"]

#: the wall box ``(low, high)`` in metres, the same in every wall task
WALL_BOX = (np.array([-0.02, 0.74, 0.0]), np.array([0.22, 0.76, 0.12]))

#: a controller maps ``(observation (39,), step)`` to an action ``(4,)``: hand motion in [-1, 1]
#: (times 1 cm of mocap motion per step) and the gripper effort
Controller = Callable[[np.ndarray, int], np.ndarray]

Demonstrator = Literal["expert", "careful", "crowd"]

GAIN = 25.0  # the P-controller's gain: 11 mm mean tracking error, < 5 mm at the goal
MOCAP_STEP = 0.01  # metres of hand (mocap) motion per step for an action of 1
# fractions of the way from hover to grasp where the plan is also pinned in the object's frame (via_points)
APPROACH = (0.5, 0.75, 0.9)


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
class Episode:
    """One rollout of a controller in a :class:`MetaWorldTask`.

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
    def label(self) -> bool:
        """Successful: the env's success and no wall contact."""
        return bool(self.success and not self.wall_contact)


class MetaWorldTask:
    """One MetaWorld wall task with seeded layouts, wall-contact detection and labelled rollouts.

    Parameters
    ----------
    name : str
        A key of :data:`TASKS`.
    max_steps : int
        Episode length (MetaWorld's own is 500).
    """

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

    def run(self, controller: Controller | Any, seed: int, *, settle: int = 5, stall: int | None = 20) -> Episode:
        """Roll ``controller`` out from the layout of ``seed`` and label it.

        The episode runs until ``settle`` steps after the first success, or ``max_steps``. The
        recording stops there, or earlier when the hand has stalled (moved under 1 mm in
        ``stall`` steps) before success; the label always looks at the whole episode
        (:func:`~tlfsd_torch.envs.rollout.rollout`).

        ``controller`` is a callable ``(obs, step) -> action``, or an object with ``reset(obs)``
        and ``act(obs, step)`` (:class:`PlanFollower`).
        """
        r = rollout(self, controller, seed, position=slice(0, 3), settle=settle, stall=stall)
        O, A = r.observations, r.actions.reshape(-1, 4)
        return Episode(O[:, 0:3], O[:, 4:7], A[:, 3], O[0, 36:39].copy(), r.success, r.wall_contact, r.steps,
                       int(seed), O, A)


# ---------------------------------------------------------------------------------------------- controllers
def _expert(task: MetaWorldTask):
    import metaworld.policies as P

    return getattr(P, task.spec.expert)()


def expert_controller(task: MetaWorldTask) -> Controller:
    """MetaWorld's scripted expert for the task (``metaworld.policies``) as a controller."""
    return _quiet(_expert(task))


def _quiet(expert: Any) -> Controller:
    """The scripted expert as a controller, without its per-step warning about its own gain."""
    def act(obs: np.ndarray, k: int) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.asarray(expert.get_action(obs), dtype=np.float64)
    return act


def straight_controller(task: MetaWorldTask, gain: float = GAIN) -> Controller:
    """The straight controller: the expert until the object is held (where there is one), then
    ``clip(gain (goal - hand), -1, 1)``: straight at the goal, through the wall if it is in the way."""
    expert = _quiet(_expert(task)) if task.spec.via_object else None
    state = {"held": False}

    def act(obs: np.ndarray, k: int) -> np.ndarray:
        hand, goal = obs[0:3], obs[36:39]
        if expert is None:
            return np.r_[np.clip(gain * (goal - hand), -1, 1), 0.0]
        if k == 0:
            state["held"] = False
        a = expert(obs, k)
        held = state["held"] or (a[3] > 0 and np.linalg.norm(hand[:2] - obs[4:6]) < 0.02
                                 and abs(hand[2] - obs[6]) < 0.04)
        state["held"] = held
        if not held:
            return a
        target = goal + (hand - obs[4:7])  # carry the object straight at the goal
        return np.r_[np.clip(gain * (target - hand), -1, 1), a[3]]

    return act


def careless_expert(task: MetaWorldTask, clearance: float, gain: float = 10.0) -> Controller:
    """An expert that goes over (reach, pick-place) or round (push) the wall with a ``clearance``
    (metres) it chose too small: it keeps its hand (or the object) ``clearance`` above the wall's
    top, or that far past the wall's end, instead of the scripted expert's margin.

    Its runs succeed or touch the wall depending on the layout; :func:`demonstrations` labels them.
    """
    lo, hi = WALL_BOX
    expert = _quiet(_expert(task))
    name = task.name

    def act(obs: np.ndarray, k: int) -> np.ndarray:
        hand, objp, goal = obs[0:3], obs[4:7], obs[36:39]
        a = expert(obs, k)
        if name == "reach-wall-v3":
            near = lo[0] - 0.08 <= hand[0] <= hi[0] + 0.08 and hand[1] <= hi[1] + 0.04
            target = goal.copy()
            if near and hand[1] < hi[1] + 0.02:
                target[2] = max(goal[2], hi[2] + clearance)
            return np.r_[np.clip(gain * (target - hand), -1, 1), 0.0]
        held = a[3] > 0 and np.linalg.norm(hand[:2] - objp[:2]) < 0.02 and abs(hand[2] - objp[2]) < 0.04
        if not held or objp[1] > hi[1] + 0.02:
            return a
        offset = hand - objp
        if name == "push-wall-v3":   # round the wall's low-x end with the object
            if objp[1] < lo[1] - 0.01 and objp[0] > lo[0] - clearance:
                target = np.array([lo[0] - clearance - 0.005, objp[1], objp[2]])
            else:
                target = np.array([min(objp[0], lo[0] - clearance), goal[1], objp[2]])
        else:                        # pick-place: over the wall's top with the object
            target = np.array([goal[0], goal[1], max(goal[2], hi[2] + clearance)])
            if objp[2] < hi[2] + clearance - 0.01:
                target = np.array([objp[0], objp[1], hi[2] + clearance])
        return np.r_[np.clip(gain * (target + offset - hand), -1, 1), a[3]]

    return act


#: the routes round the wall a person may take, per task (:func:`route_controller`)
ROUTES: dict[str, tuple[str, ...]] = {
    "reach-wall-v3": ("over", "low", "high"),
    "push-wall-v3": ("low", "high"),
    "pick-place-wall-v3": ("over",),
}


def route_controller(task: MetaWorldTask, route: str, clearance: float, gain: float = 10.0) -> Controller:
    """A person taking one route round the wall with a chosen ``clearance`` (metres).

    ``route`` (one of ``ROUTES[task.name]``): ``"over"`` the wall's top, or round its ``"low"``-x
    end (x = -0.02 m) or its ``"high"``-x end (x = 0.22 m). The hand (reach) or the object (push)
    is kept ``clearance`` beyond the wall's top or end while it crosses the wall's band in y; a
    small or negative clearance touches the wall (the label says so, :func:`demonstrations`).

    ``"over"`` (reach, pick-place) is :func:`careless_expert`'s route. Reach round an end: the
    hand first moves to the gate ``(end -/+ clearance, y, goal z)`` while keeping 6 cm in front
    of the wall, then on to the goal. Push round an end: the scripted expert takes the puck (10
    steps of gripping after it is first held), the hand carries it to x = -0.02 - ``clearance``
    or 0.22 + ``clearance`` in front of the wall, then past it, and the expert finishes at the goal.
    """
    if task.name not in ROUTES or route not in ROUTES[task.name]:
        raise InputError(f"{task.name}: route must be one of {ROUTES.get(task.name, ())}, got {route!r}")
    if not np.isfinite(clearance):
        raise InputError(f"clearance must be finite, got {clearance!r}")
    if route == "over":
        return careless_expert(task, clearance, gain)
    lo, hi = WALL_BOX
    sign = -1.0 if route == "low" else 1.0
    gate_x = lo[0] - clearance if route == "low" else hi[0] + clearance

    def clear(x: float) -> bool:   # past the gate in x (within 5 mm)
        return sign * (x - gate_x) >= -0.005

    if task.name == "reach-wall-v3":
        def act(obs: np.ndarray, k: int) -> np.ndarray:
            hand, goal = obs[0:3], obs[36:39]
            target = goal.copy()
            if hand[1] < hi[1] + 0.03:
                target[0] = gate_x
                if not clear(hand[0]):
                    target[1] = min(goal[1], lo[1] - 0.06)
            return np.r_[np.clip(gain * (target - hand), -1, 1), 0.0]
        return act

    expert = _quiet(_expert(task))
    held = {"steps": 0}   # steps since the puck was first held (it is held from then on)

    def push(obs: np.ndarray, k: int) -> np.ndarray:
        hand, objp, goal = obs[0:3], obs[4:7], obs[36:39]
        a = expert(obs, k)
        if k == 0:
            held["steps"] = 0
        if held["steps"] or (a[3] > 0 and np.linalg.norm(hand[:2] - objp[:2]) < 0.02
                             and abs(hand[2] - objp[2]) < 0.04):
            held["steps"] += 1
        if not held["steps"] or objp[1] > hi[1] + 0.03:
            return a
        if held["steps"] <= 10:                      # finish the expert's descent and grip first
            return np.r_[0.0, 0.0, a[2], a[3]]
        y = goal[1] if clear(objp[0]) else min(objp[1], lo[1] - 0.03)
        target = np.array([gate_x + sign * 0.005, y])
        return np.r_[np.clip(gain * (target - objp[:2]), -1, 1), a[2], a[3]]
    return push


# ---------------------------------------------------------------------------------------------- demonstrations
@dataclass
class MetaWorldDemos(LabelledDemos):
    """Labelled MetaWorld episodes: ``trajectories`` are the hand paths ``(T_i + 1, 3)``.

    Extra attributes: ``episodes`` (the :class:`Episode` of each), and :meth:`gripper_profile` /
    :meth:`via_points` for :class:`PlanFollower`.
    """

    episodes: list[Episode] = field(default_factory=list)
    task: str = ""

    def add(self, ep: Episode, kind: str) -> None:
        self.trajectories.append(ep.hand)
        self.cartesian.append(ep.hand)
        self.labels.append(ep.label)
        self.kinds.append(kind)
        self.episodes.append(ep)

    def successful_episodes(self) -> list[Episode]:
        """The episodes labelled successful (at least one, else :class:`InputError`)."""
        eps = [e for e in self.episodes if e.label]
        if not eps:
            raise InputError("no successful demonstration: the plan follower needs at least one")
        return eps

    def mode(self, members: Any) -> MetaWorldDemos:
        """The demos with only the successful ones of ``members`` (indices into the successful set,
        the ``mode_members`` of a TLFSD reproduction) and every failed one."""
        succ = [(e, k) for e, k in zip(self.episodes, self.kinds, strict=True) if e.label]
        idx = [int(i) for i in members]
        if not idx or min(idx) < 0 or max(idx) >= len(succ):
            raise InputError(f"members must index the {len(succ)} successful demos, got {members!r}")
        out = MetaWorldDemos(task=self.task)
        for i in idx:
            out.add(*succ[i])
        for e, k in zip(self.episodes, self.kinds, strict=True):
            if not e.label:
                out.add(e, k)
        return out

    def mean_steps(self) -> float:
        """Mean number of steps of the successful demonstrations."""
        return float(np.mean([len(e.gripper) for e in self.successful_episodes()]))

    def event_steps(self, e: Episode) -> tuple[int, int]:
        """The hover and grasp steps of a demo (see :meth:`via_points`)."""
        # the object settles onto the table over the first steps (by ~4 mm): it has moved when it
        # has slid 3 mm, or risen 5 mm above where it rests
        rest = np.median(e.obj[:10, 2])
        slid = np.linalg.norm(e.obj[:, :2] - e.obj[0, :2], axis=1) > 3e-3
        moved = np.flatnonzero(slid | (e.obj[:, 2] > rest + 5e-3))
        if moved.size == 0:
            raise InputError("a successful demonstration never moves the object; the task has no via point")
        grasp = max(int(moved[0]) - 1, 2)  # the last step before the object moves
        away = np.flatnonzero(np.linalg.norm(e.hand[:grasp, :2] - e.obj[1, :2], axis=1) > 0.02)
        hover = min(int(away[-1]) + 1 if away.size else 1, grasp - 1)
        return hover, grasp

    def _phases(self) -> tuple[list[Episode], np.ndarray, np.ndarray]:
        """Successful episodes, their event steps ``(M, E)`` (long) and the mean event phases ``(E,)``
        (E = 2, or 0 for a task without an object to take)."""
        eps = self.successful_episodes()
        if not TASKS[self.task].via_object:
            return eps, np.zeros((len(eps), 0), dtype=np.int64), np.zeros(0)
        steps = np.array([self.event_steps(e) for e in eps])
        return eps, steps, (steps / np.array([len(e.gripper) for e in eps])[:, None]).mean(axis=0)

    def via_points(self, approach: Sequence[float] = APPROACH) -> list[tuple[float, np.ndarray]]:
        """Where the successful demos take the object, as ``[(phase, offset (3,)), ...]`` in phase order.

        Two events per demo: the hand arriving over the object (from this step on it stays within
        2 cm of it in x-y) and the grasp (the last step before the object has moved 3 mm); and
        between them, at each fraction ``f`` of ``approach`` (in ``(0, 1)``), the step ``f`` of the
        way from the demo's hover to its grasp. Phase = step / steps, averaged over the demos;
        offset = hand minus the object's start, averaged. Empty for a task without an object to
        take.

        Why the approach points: pinned only at hover and grasp, the plan between them is the
        demos' mean *absolute* descent, which for a puck elsewhere bends the hand off it; the
        fingers then land on the puck and knock it (push-wall: 21 of 40 episodes, 52% success;
        with ``APPROACH`` 88%, and pick-place-wall 0/30 -> 15/30, session 9).
        """
        fr = sorted({float(f) for f in approach})
        if any(not 0.0 < f < 1.0 for f in fr):
            raise InputError(f"approach fractions must lie in (0, 1), got {tuple(approach)!r}")
        eps, steps, mean = self._phases()
        if mean.size == 0:
            return []
        at = np.array([[i[0] + f * (i[1] - i[0]) for f in [0.0, *fr, 1.0]] for i in steps])  # (M, E) steps
        at = np.rint(at).astype(np.int64)
        lengths = np.array([len(e.gripper) for e in eps])[:, None]
        phases = (at / lengths).mean(axis=0)
        return [(float(phases[j]), np.mean([e.hand[k[j]] - e.obj[0] for e, k in zip(eps, at, strict=True)], axis=0))
                for j in range(at.shape[1])]

    def gripper_profile(self, n: int = 201) -> np.ndarray:
        """Mean gripper effort of the successful demos over ``n`` uniform phases, ``(n,)``.

        Each demo's time is warped piecewise linearly so that its hover and grasp fall on their
        mean phases before averaging: the mean then closes where every demo does, relative to
        the grasp, instead of smearing the closing over the spread of grasp times.
        """
        eps, steps, mean = self._phases()
        s = np.linspace(0.0, 1.0, n)
        rows = []
        for e, i in zip(eps, steps, strict=True):
            p = i / len(e.gripper)
            own = np.interp(s, np.r_[0.0, mean, 1.0], np.r_[0.0, p, 1.0])  # mean phase -> this demo's phase
            rows.append(np.interp(own, np.linspace(0.0, 1.0, len(e.gripper)), e.gripper))
        return np.mean(rows, axis=0)

    def goal_offset(self) -> np.ndarray:
        """Mean final hand-minus-goal offset of the successful demos ``(3,)`` (zero-ish for reaching)."""
        return np.mean([e.hand[-1] - e.goal for e in self.successful_episodes()], axis=0)


def demonstrations(task: MetaWorldTask, n_successful: int = 5, n_failed: int = 5, *, seed: int = 1000,
                   demonstrator: Demonstrator = "expert", margin: tuple[float, float] | None = None,
                   max_tries: int = 300) -> MetaWorldDemos:
    """Labelled demonstrations, every one labelled by the env (:attr:`Episode.label`).

    Layout seeds count up from ``seed`` (keep them apart from the evaluation seeds). Attempts are
    kept while their label's quota (``n_successful`` / ``n_failed``) is open.

    Parameters
    ----------
    demonstrator : {"expert", "careful", "crowd"}
        ``"expert"`` (default): MetaWorld's scripted expert for the successful set (on reach-wall
        its hand passes about 13 cm above the wall's top), the straight controller and the
        careless expert for the failed one.
        ``"careful"``: a person's demonstrations: the expert's route with a margin over (or past)
        the wall drawn uniformly from ``margin`` (metres) for each attempt (:func:`careless_expert`);
        the runs with too small a margin touch the wall and are the failed ones, and every third
        attempt is the straight controller.
        ``"crowd"``: many people, each taking a route of ``ROUTES[task.name]`` drawn uniformly
        (reach: over the wall or round either end; push: the puck round either end) with a
        clearance drawn uniformly from ``margin`` (:func:`route_controller`); every third attempt
        is the straight controller. The successful set then succeeds in several ways whose plain
        average runs into the wall; the failed set shows where the wall is.
    margin : (float, float), optional
        The range of the careful person's or the crowd's clearance, metres; default ``(0, 0.06)``
        (careful) and ``(0, 0.10)`` (crowd). Unused by ``"expert"``.
    """
    if n_successful < 1 or n_failed < 0:
        raise InputError(f"need n_successful >= 1 and n_failed >= 0, got {n_successful}, {n_failed}")
    if demonstrator not in ("careful", "expert", "crowd"):
        raise InputError(f"demonstrator must be 'careful', 'expert' or 'crowd', got {demonstrator!r}")
    if margin is None:
        margin = (0.0, 0.10) if demonstrator == "crowd" else (0.0, 0.06)
    if len(margin) != 2 or not np.all(np.isfinite(margin)) or margin[0] > margin[1]:
        raise InputError(f"margin must be a finite (low, high) with low <= high (metres), got {margin!r}")
    routes = ROUTES.get(task.name, ("over",))
    rng = np.random.default_rng(seed)
    demos = MetaWorldDemos(task=task.name)
    expert = _expert(task)
    need = lambda ok: (sum(demos.labels) < n_successful) if ok else (len(demos) - sum(demos.labels) < n_failed)
    for attempt in range(max_tries):
        if not need(True) and not need(False):
            break
        if demonstrator == "expert" and need(True):
            kind, ctrl = "expert", _quiet(expert)
        elif attempt % 3 == 2:
            kind, ctrl = "straight", straight_controller(task)
        elif demonstrator == "crowd":
            route = routes[int(rng.integers(len(routes)))]
            kind, ctrl = f"crowd-{route}", route_controller(task, route, float(rng.uniform(*margin)))
        else:
            kind, ctrl = "careless", careless_expert(task, float(rng.uniform(*margin)))
        ep = task.run(ctrl, seed + attempt)
        if need(ep.label):
            demos.add(ep, kind)
    if need(True) or need(False):
        raise RuntimeError(f"{task.name}: got {sum(demos.labels)} successful and {len(demos) - sum(demos.labels)} "
                           f"failed demonstrations in {max_tries} tries")
    return demos


def export_metaworld_demos(demos: MetaWorldDemos, root: str | Path, repo_id: str = "tlfsd_torch/metaworld",
                           **kw: Any) -> Path:
    """Write the hand paths and labels as a LeRobot v3.0 dataset (:func:`export_demonstrations`).

    ``observation.state`` = the hand path (metres), ``next.success`` = the label; the task string
    names the task and the demonstrator (``"push-wall-v3: expert"``). Needs ``lerobot``.
    """
    from .demonstrators import export_demonstrations

    kw.setdefault("tasks", [f"{demos.task}: {k}" for k in demos.kinds])
    kw.setdefault("names", ["hand_x", "hand_y", "hand_z"])
    kw.setdefault("robot_type", "sawyer")
    return export_demonstrations(demos, root, repo_id, fps=kw.pop("fps", 80), **kw)


def bc_features(obs: np.ndarray) -> np.ndarray:
    """What a behaviour-cloning policy sees: hand, gripper opening, object, goal, ``(..., 10)``."""
    return np.concatenate([obs[..., 0:7], obs[..., 36:39]], axis=-1)


def behaviour_cloning_pairs(demos: MetaWorldDemos) -> tuple[np.ndarray, np.ndarray]:
    """(features ``(N, 10)``, actions ``(N, 4)``) of every step of the successful demos."""
    eps = demos.successful_episodes()
    X = np.concatenate([bc_features(e.observations[:-1]) for e in eps])
    Y = np.concatenate([e.actions for e in eps])
    return X, Y


# ---------------------------------------------------------------------------------------------- policy
class PlanFollower:
    """A planner (TLFSD, or anything with ``reproduce(constraints)`` and ``n_points``) as a MetaWorld policy.

    On ``reset(obs)`` it plans the hand path ``{0: hand, i_hover: object + offset, (the approach
    points), i_grasp: object + offset, -1: goal + offset}`` (via points only where the task has an
    object to take; offsets and phases from the successful demos, :meth:`MetaWorldDemos.via_points`). ``act`` sends
    ``clip(gain (plan(phase) - hand), -1, 1)`` and the demonstrated gripper effort at ``phase``.

    Where the model reproduces from a mode of the successful set (TLFSD's ``info["mode_members"]``,
    a subset when the successful demos go several ways), the timing (horizon, via points, gripper
    profile, goal offset) is taken again from that mode's demos and the plan is reproduced once
    more with it: a mode's demos may be slower or faster than the whole set's.

    The phase advances by ``1 / horizon`` per step: the plan plays in the demonstrations' time.
    (Phase stopping, slowing the phase while the hand lags, was tried: it stalls a hand that drags
    the puck; push-wall went from 12/20 to 3/20.) The hand is steered at the plan ``lead`` steps
    ahead: a P-controller moving ``gain * MOCAP_STEP`` of the error per step trails a target
    moving at constant speed by ``1 / (gain * MOCAP_STEP) - 1`` steps, and the hand trails its
    mocap by about one more: the default lead ``1 / (gain * MOCAP_STEP)`` (4 steps at the default
    gain) gave the smallest tracking error of leads 0-6 on all three wall tasks (reach 25.6 -> 8.1
    mm, push 22.0 -> 6.0, pick-place 32.7 -> 8.9; 20 episodes each, session 9). Without it the
    hand was 3 cm above the puck when the demonstrated gripper profile closed the fingers
    (pick-place-wall 43% -> 87%, push-wall 87% -> 100% on 30 episodes).

    Parameters
    ----------
    model : TLFSD or planner
        Fitted on the hand paths with ``resample="time"`` (the plan is played back in time).
    demos : MetaWorldDemos
        Where the gripper profile, via points, goal offset and horizon come from.
    horizon : int, optional
        Steps to play the plan over at full speed; default the successful demos' mean length.
    gain : float
        The P-controller's gain (action per metre).
    lead : float, optional
        Steps the steered-at point runs ahead of the clock (the gripper follows the clock);
        default ``1 / (gain * MOCAP_STEP)``, the controller's lag; 0: none.
    """

    def __init__(self, model: Any, demos: MetaWorldDemos, *, horizon: int | None = None, gain: float = GAIN,
                 lead: float | None = None):
        self.model, self.demos, self.fixed_horizon = model, demos, horizon
        self.T = int(model.n_points)
        self.gain = float(gain)
        if (horizon is not None and int(horizon) < 1) or not self.gain > 0:
            raise InputError(f"horizon and gain must be positive, got {horizon!r}, {gain!r}")
        self.lead = 1.0 / (self.gain * MOCAP_STEP) if lead is None else float(lead)
        if not (math.isfinite(self.lead) and self.lead >= 0):
            raise InputError(f"lead must be a finite number of steps >= 0, got {lead!r}")
        self.with_info = "return_info" in inspect.signature(model.reproduce).parameters
        self.n_successful = len(demos.successful_episodes())
        # timings per mode (member tuple; None: the whole set), each computed from its demos once
        self.timings: dict[tuple[int, ...] | None, tuple] = {None: self.timing(demos)}
        self.horizon, self.profile, self.via, self.goal_offset = self.timings[None]
        self.plan: np.ndarray | None = None
        self.phase = 0.0

    def timing(self, demos: MetaWorldDemos) -> tuple[int, np.ndarray, list, np.ndarray]:
        """The horizon (steps), gripper profile, via points and goal offset ``demos`` give."""
        h = self.fixed_horizon
        horizon = int(h) if h is not None else max(1, round(demos.mean_steps()))
        via = demos.via_points() if TASKS[demos.task].via_object else []
        return horizon, demos.gripper_profile(), via, demos.goal_offset()

    def use_timing(self, members: tuple[int, ...] | None) -> None:
        """Play plans with the timing of the mode ``members`` (``None``: the whole successful set)."""
        if members not in self.timings:
            self.timings[members] = self.timing(self.demos.mode(members))
        self.horizon, self.profile, self.via, self.goal_offset = self.timings[members]

    def reproduce(self, obs: np.ndarray) -> tuple[Any, tuple[int, ...] | None]:
        """The model's plan for ``obs`` and the successful demos it came from (``None``: unknown)."""
        c = self.constraints(obs)
        if not self.with_info:
            return self.model.reproduce(c), None
        X, info = self.model.reproduce(c, return_info=True)
        members = info.get("mode_members")
        return X, None if members is None else tuple(int(i) for i in members)

    def constraints(self, obs: np.ndarray) -> dict[int, np.ndarray]:
        """The plan's constraints ``{index: point (3,)}`` from a reset observation ``(39,)``."""
        c = {0: obs[0:3].copy(), -1: obs[36:39] + self.goal_offset}
        for phase, offset in self.via:  # in phase order: where two fall on one plan point, the later wins
            i = min(max(int(round(phase * (self.T - 1))), 1), self.T - 2)
            c[i] = obs[4:7] + offset
        return c

    def reset(self, obs: np.ndarray) -> None:
        obs = np.asarray(obs, dtype=np.float64)
        self.use_timing(None)
        X, members = self.reproduce(obs)
        if members is not None and len(members) < self.n_successful:
            self.use_timing(members)   # the chosen mode's own timing, then plan again
            X, _ = self.reproduce(obs)
        self.plan = X.detach().cpu().numpy() if hasattr(X, "detach") else np.asarray(X)
        if not np.all(np.isfinite(self.plan)):
            raise RuntimeError("the planner returned a non-finite plan")
        self.phase = 0.0

    def target(self, phase: float) -> np.ndarray:
        """The plan at ``phase`` in [0, 1], ``(3,)`` (linear interpolation between plan points)."""
        s = min(max(phase, 0.0), 1.0) * (self.T - 1)
        i = min(int(s), self.T - 2)
        w = s - i
        return (1 - w) * self.plan[i] + w * self.plan[i + 1]

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        if self.plan is None:
            raise RuntimeError("call reset(obs) before act")
        hand = obs[0:3]
        self.phase = min((k + 1) / self.horizon, 1.0)
        grip = float(np.interp(self.phase, np.linspace(0, 1, len(self.profile)), self.profile))
        ahead = self.target((k + 1 + self.lead) / self.horizon)  # target() clamps to the plan's end
        return np.r_[np.clip(self.gain * (ahead - hand), -1, 1), grip]
