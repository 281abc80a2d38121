"""Labelled MetaWorld demonstrations: the demo set, how it is drawn, and what it gives a follower.

:func:`demonstrations` runs the scripted controllers (:mod:`~tlfsd_torch.envs.metaworld.controllers`)
from layout seeds counting up and keeps each episode under the env's label
(:class:`MetaWorldDemos`); the set then gives :class:`~tlfsd_torch.envs.metaworld.follower.PlanFollower`
its timing (:meth:`MetaWorldDemos.via_points`, :meth:`MetaWorldDemos.gripper_profile`,
:meth:`MetaWorldDemos.goal_offset`), a LeRobot dataset (:func:`export_metaworld_demos`) or
behaviour-cloning pairs (:func:`behaviour_cloning_pairs`).

Units: metres and env steps; phases are step / steps of a demo, in [0, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...errors import InputError
from ..simulator import EpisodeDemos, collect
from .controllers import ROUTES, careless_expert, quiet, route_controller, scripted_policy, straight_controller
from .task import TASKS, Episode, MetaWorldTask

__all__ = ["APPROACH", "Demonstrator", "MetaWorldDemos", "demonstrations", "export_metaworld_demos", "bc_features",
           "behaviour_cloning_pairs"]

Demonstrator = Literal["expert", "careful", "crowd"]

# fractions of the way from hover to grasp where the plan is also pinned in the object's frame (via_points)
APPROACH = (0.5, 0.75, 0.9)


@dataclass
class MetaWorldDemos(EpisodeDemos):
    """Labelled MetaWorld episodes: ``trajectories`` are the hand paths ``(T_i + 1, 3)``.

    Extra attributes: ``episodes`` (the :class:`Episode` of each), ``task`` (its name), and
    :meth:`gripper_profile` / :meth:`via_points` for :class:`~tlfsd_torch.envs.metaworld.follower.PlanFollower`.
    """

    task: str = ""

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
        with ``APPROACH`` 88%, and pick-place-wall 0/30 -> 15/30).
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
    expert = scripted_policy(task)

    def attempt(i: int, need: Any) -> tuple[str, Episode, bool]:
        if demonstrator == "expert" and need(True):
            kind, ctrl = "expert", quiet(expert)
        elif i % 3 == 2:
            kind, ctrl = "straight", straight_controller(task)
        elif demonstrator == "crowd":
            route = routes[int(rng.integers(len(routes)))]
            kind, ctrl = f"crowd-{route}", route_controller(task, route, float(rng.uniform(*margin)))
        else:
            kind, ctrl = "careless", careless_expert(task, float(rng.uniform(*margin)))
        ep = task.run(ctrl, seed + i)
        return kind, ep, ep.label

    return collect(MetaWorldDemos(task=task.name), n_successful, n_failed, attempt, max_tries, name=task.name)


def export_metaworld_demos(demos: MetaWorldDemos, root: str | Path, repo_id: str = "tlfsd_torch/metaworld",
                           **kw: Any) -> Path:
    """Write the hand paths and labels as a LeRobot v3.0 dataset (:func:`export_demonstrations`).

    ``observation.state`` = the hand path (metres), ``next.success`` = the label; the task string
    names the task and the demonstrator (``"push-wall-v3: expert"``). Needs ``lerobot``.
    """
    from ..demonstrators import export_demonstrations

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
