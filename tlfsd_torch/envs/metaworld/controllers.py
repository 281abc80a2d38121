"""MetaWorld's scripted controllers: the expert, the straight controller, a careless expert, a crowd's routes.

Each is a :data:`~tlfsd_torch.envs.simulator.Controller` for a
:class:`~tlfsd_torch.envs.metaworld.task.MetaWorldTask`: it maps ``(observation (39,), step)`` to
an action ``(4,)``, hand motion in [-1, 1] (times 1 cm of mocap motion per step) and the gripper
effort. :func:`~tlfsd_torch.envs.metaworld.demos.demonstrations` draws its demos with them; the
env labels every episode, not what the controller meant.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ...errors import InputError
from ..simulator import Controller
from .task import WALL_BOX, MetaWorldTask

__all__ = ["GAIN", "ROUTES", "scripted_policy", "quiet", "expert_controller", "straight_controller",
           "careless_expert", "route_controller"]

GAIN = 25.0  # the P-controller's gain: 11 mm mean tracking error, < 5 mm at the goal


def scripted_policy(task: MetaWorldTask) -> Any:
    """MetaWorld's scripted expert policy for the task (an instance from ``metaworld.policies``)."""
    import metaworld.policies as P

    return getattr(P, task.spec.expert)()


def expert_controller(task: MetaWorldTask) -> Controller:
    """MetaWorld's scripted expert for the task (``metaworld.policies``) as a controller."""
    return quiet(scripted_policy(task))


def quiet(expert: Any) -> Controller:
    """The scripted expert policy ``expert`` as a controller, without its per-step warning about its gain."""
    def act(obs: np.ndarray, k: int) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.asarray(expert.get_action(obs), dtype=np.float64)
    return act


def straight_controller(task: MetaWorldTask, gain: float = GAIN) -> Controller:
    """The straight controller: the expert until the object is held (where there is one), then
    ``clip(gain (goal - hand), -1, 1)``: straight at the goal, through the wall if it is in the way."""
    expert = quiet(scripted_policy(task)) if task.spec.via_object else None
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
    expert = quiet(scripted_policy(task))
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

    expert = quiet(scripted_policy(task))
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
