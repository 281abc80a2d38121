"""The protocol the simulator adapters implement (:mod:`.metaworld`, :mod:`.pointmaze`).

A simulator adapter wraps a third-party env as four things:

- a **task** (:class:`Task`): ``reset(seed) -> obs``, ``step(action) -> (obs, success,
  wall_contact)``, ``wall_contact()`` and ``run(controller, seed) -> episode``; seeded layouts, so
  that a seed is one reproducible episode;
- an **episode** (:class:`Episode`): what :meth:`Task.run` recorded, with the path the planner
  learns from (``path``) and its label;
- **labelled demos** (:class:`EpisodeDemos`): episodes kept with the env's label, their paths
  the trajectories TLFSD fits on;
- a **plan follower** (:class:`Follower`): plans from the observed start with a planner
  (:class:`Planner`: TLFSD, or anything with ``n_points`` and ``reproduce(constraints)``) on
  ``reset(obs)``, then steers at the plan, interpolated at the step's phase (:func:`plan_at`).

:class:`TaskBase`, :class:`EpisodeBase` and :class:`FollowerBase` hold the code every adapter
shares: the run loop (:func:`~tlfsd_torch.envs.rollout.rollout`), the label, the plan and its
clock; :func:`collect` fills the successful and failed quotas of a demonstration set.

A controller is a callable ``(obs, step) -> action`` or an object with ``reset(obs)`` and
``act(obs, step)`` (a :class:`Follower`). Actions are clipped to ``[-1, 1]`` by the run loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np

from ..errors import InputError
from .demonstrators import LabelledDemos
from .rollout import Rollout, rollout

__all__ = ["Controller", "Planner", "Follower", "Task", "Episode", "TaskBase", "EpisodeBase", "EpisodeDemos",
           "FollowerBase", "plan_at", "collect"]

#: a controller maps ``(observation (d,), step)`` to an action ``(m,)``
Controller = Callable[[np.ndarray, int], np.ndarray]


class Planner(Protocol):
    """What a plan follower plans with: TLFSD, or a baseline planner."""

    n_points: int

    def reproduce(self, constraints: dict[int, Any], **kwargs: Any) -> Any:
        """A plan ``(n_points, n)`` through ``{index: point (n,)}`` (a tensor or an array)."""
        ...


class Follower(Protocol):
    """A controller with a state: planned (or drawn) on ``reset``, followed by ``act``."""

    def reset(self, obs: np.ndarray) -> None:
        """Plan from the reset observation ``obs``."""
        ...

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        """The action at step ``k`` (0 the first) from observation ``obs``."""
        ...


class Episode(Protocol):
    """One recorded rollout (:meth:`Task.run`)."""

    actions: np.ndarray
    success: bool
    wall_contact: bool
    steps: int
    seed: int

    @property
    def path(self) -> np.ndarray:
        """The planning-space path ``(T + 1, n)`` the demos learn from."""
        ...

    @property
    def label(self) -> bool:
        """Whether the episode counts as successful."""
        ...


class Task(Protocol):
    """A simulator task with seeded layouts and labelled rollouts."""

    max_steps: int

    def reset(self, seed: int) -> np.ndarray:
        """Reset to the layout of ``seed``; the first observation ``(d,)``."""
        ...

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """One env step: ``(observation (d,), success, wall_contact)``."""
        ...

    def wall_contact(self) -> bool:
        """Whether something touches a wall now."""
        ...

    def run(self, controller: Controller | Follower, seed: int, *, settle: int = 5,
            stall: int | None = 20) -> Episode:
        """Roll ``controller`` out from the layout of ``seed`` and label it."""
        ...


class TaskBase(ABC):
    """The run loop every task shares; a subclass gives the env and what an episode keeps.

    Subclasses set :attr:`position` (the slice of the observation that is the position the stall
    test watches) and ``max_steps``, and implement ``reset``, ``step``, ``wall_contact`` and
    :meth:`episode`.
    """

    #: the slice of an observation that holds the position (hand or ball), for the stall test
    position: ClassVar[slice]
    max_steps: int

    @abstractmethod
    def reset(self, seed: int) -> np.ndarray:
        """Reset to the layout of ``seed``; the first observation ``(d,)``."""

    @abstractmethod
    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """One env step: ``(observation (d,), success, wall_contact)``."""

    @abstractmethod
    def wall_contact(self) -> bool:
        """Whether something touches a wall now."""

    @abstractmethod
    def episode(self, r: Rollout, seed: int) -> EpisodeBase:
        """The episode record of the rollout ``r`` from the layout of ``seed``."""

    def run(self, controller: Controller | Follower, seed: int, *, settle: int = 5,
            stall: int | None = 20) -> EpisodeBase:
        """Roll ``controller`` out from the layout of ``seed`` and label it.

        The episode runs until ``settle`` steps after the first success, or ``max_steps``. The
        recording stops there, or earlier when the position (:attr:`position`) has stalled (moved
        under 1 mm in ``stall`` steps) before success; the label always looks at the whole
        episode (:func:`~tlfsd_torch.envs.rollout.rollout`).

        ``controller`` is a callable ``(obs, step) -> action``, or an object with ``reset(obs)``
        and ``act(obs, step)`` (a plan follower, a demonstrator).
        """
        r = rollout(self, controller, seed, position=self.position, settle=settle, stall=stall)
        return self.episode(r, int(seed))


class EpisodeBase(ABC):
    """The label every episode shares; a subclass (a dataclass) holds the recorded arrays.

    A subclass has the attributes ``actions`` ``(T, m)``, ``success`` (the env reported success
    at some step), ``wall_contact`` (something touched a wall at some step), ``steps`` and
    ``seed``, and gives its planning-space :attr:`path`. Whether a wall contact fails the episode
    is the task's rule (:attr:`contact_fails`).
    """

    #: whether a wall contact makes an episode failed (its :attr:`label`)
    contact_fails: ClassVar[bool] = True
    success: bool
    wall_contact: bool

    @property
    @abstractmethod
    def path(self) -> np.ndarray:
        """The planning-space path ``(T + 1, n)``: what the demos keep as a trajectory."""

    @property
    def label(self) -> bool:
        """Successful: the env's success, and no wall contact where :attr:`contact_fails`."""
        return bool(self.success and not (self.contact_fails and self.wall_contact))

    @property
    def clean(self) -> bool:
        """The env's success without touching a wall."""
        return bool(self.success and not self.wall_contact)


@dataclass
class EpisodeDemos(LabelledDemos):
    """Labelled episodes: ``trajectories`` (and ``cartesian``) are their paths (:attr:`EpisodeBase.path`).

    Extra attribute: ``episodes``, the episode of each demonstration.
    """

    episodes: list[Any] = field(default_factory=list)

    def add(self, ep: Any, kind: str, label: bool | None = None) -> None:
        """Keep ``ep`` as a demonstration of ``kind``, labelled ``label`` (default: ``ep.label``)."""
        self.trajectories.append(ep.path)
        self.cartesian.append(ep.path)
        self.labels.append(ep.label if label is None else bool(label))
        self.kinds.append(kind)
        self.episodes.append(ep)

    def successful_episodes(self) -> list[Any]:
        """The episodes labelled successful (at least one, else :class:`InputError`)."""
        eps = [e for e, ok in zip(self.episodes, self.labels, strict=True) if ok]
        if not eps:
            raise InputError("no successful demonstration: the plan follower needs at least one")
        return eps

    def mean_steps(self) -> float:
        """Mean number of recorded steps of the successful demonstrations."""
        return float(np.mean([len(e.actions) for e in self.successful_episodes()]))


def collect(demos: EpisodeDemos, n_successful: int, n_failed: int,
            attempt: Callable[[int, Callable[[bool], bool]], tuple[str, Any, bool]], max_tries: int,
            name: str = "") -> EpisodeDemos:
    """Fill ``demos`` with ``n_successful`` successful and ``n_failed`` failed demonstrations.

    ``attempt(i, need)`` runs attempt ``i`` (0, 1, ...) and returns ``(kind, episode, label)``;
    ``need(label)`` says whether that label's quota is still open, so that an attempt may pick
    its demonstrator by what is missing. An episode is kept while its label's quota is open.

    Raises
    ------
    RuntimeError
        When the quotas are not full after ``max_tries`` attempts (``name`` prefixes the message).
    """
    n_ok = lambda: sum(demos.labels)
    need = lambda ok: n_ok() < n_successful if ok else len(demos) - n_ok() < n_failed
    for i in range(max_tries):
        if not need(True) and not need(False):
            break
        kind, ep, ok = attempt(i, need)
        if need(ok):
            demos.add(ep, kind, ok)
    if need(True) or need(False):
        prefix = f"{name}: " if name else ""
        raise RuntimeError(f"{prefix}got {n_ok()} successful and {len(demos) - n_ok()} failed demonstrations "
                           f"in {max_tries} tries")
    return demos


def plan_at(plan: np.ndarray, phase: float) -> np.ndarray:
    """The plan ``(T, n)`` at ``phase``, ``(n,)``: linear interpolation between plan points.

    ``phase`` is clamped to ``[0, 1]`` (0 the first point, 1 the last, held past the end); plan
    point ``i`` is at phase ``i / (T - 1)``. Needs ``T >= 2``.
    """
    T = len(plan)
    s = min(max(phase, 0.0), 1.0) * (T - 1)
    i = min(int(s), T - 2)
    w = s - i
    return (1 - w) * plan[i] + w * plan[i + 1]


class FollowerBase(ABC):
    """What every plan follower shares: the planner, its plan and the plan's clock.

    On ``reset(obs)`` a follower plans (:meth:`replan`, from the observed start) and keeps the
    plan ``(T, n)``; at step ``k`` it steers at the plan at phase :meth:`clock` ``(k, lead) =
    (k + 1 + lead) / horizon``: the plan plays over ``horizon`` steps, the point steered at runs
    ``lead`` steps ahead of the clock (0: none). A subclass sets ``horizon`` (steps) and
    implements :meth:`replan` and ``act``.

    Parameters
    ----------
    model : Planner
        Anything with ``n_points`` and ``reproduce(constraints)``.
    """

    horizon: int
    #: the plan's width ``n``, checked on reset where set (``None``: any width)
    plan_dim: ClassVar[int | None] = None

    def __init__(self, model: Planner):
        self.model, self.T = model, int(model.n_points)
        self.plan: np.ndarray | None = None

    @abstractmethod
    def replan(self, obs: np.ndarray) -> Any:
        """The planner's plan for the reset observation ``obs`` (float64): a tensor or an array."""

    @abstractmethod
    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        """The action at step ``k`` from observation ``obs``."""

    def reset(self, obs: np.ndarray) -> None:
        """Plan from the reset observation ``obs`` and keep the plan (:attr:`plan`).

        Raises
        ------
        RuntimeError
            When the planner's plan is non-finite, or (with :attr:`plan_dim`) not ``(T, plan_dim)``.
        """
        X = self.replan(np.asarray(obs, dtype=np.float64))
        plan = X.detach().cpu().numpy() if hasattr(X, "detach") else np.asarray(X)
        dim = self.plan_dim
        if (dim is not None and plan.shape != (self.T, dim)) or not np.all(np.isfinite(plan)):
            raise RuntimeError(f"the planner returned a bad plan (shape {plan.shape}, or non-finite)")
        self.plan = plan

    def clock(self, k: int, lead: float = 0) -> float:
        """The plan's phase at step ``k``, ``lead`` steps ahead: ``(k + 1 + lead) / horizon`` (not clamped)."""
        return (k + 1 + lead) / self.horizon

    def at_phase(self, phase: float) -> np.ndarray:
        """The plan at ``phase`` (clamped to ``[0, 1]``), ``(n,)`` (:func:`plan_at`)."""
        if self.plan is None:
            raise RuntimeError("call reset(obs) before act")
        return plan_at(self.plan, phase)
