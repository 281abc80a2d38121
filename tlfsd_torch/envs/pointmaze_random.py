"""PointMaze with a new start and goal cell in every episode, and a crowd's demonstrations of it.

A rate, not one plan per demo seed: :class:`RandomCellsMazeTask` is the U maze of
:mod:`tlfsd_torch.envs.pointmaze` where seed ``s`` draws its own start cell on the U's lower arm
and goal cell on its upper arm (:data:`START_CELLS`, :data:`GOAL_CELLS`), then the env's own
noise within them::

    row 1  1 G G . 1        goal cells (1, 1), (1, 2): the upper arm
    row 2  1 1 1 . 1        the wall block between the arms
    row 3  1 S S . 1        start cells (3, 1), (3, 2): the lower arm

Every pair has the wall block between start and goal, so every route goes round the U through
(3, 3), (2, 3), (1, 3) with the same two turns; the bend's cells are left out (from them the route
turns once, or not at all, and the straight line is free). Starts and goals then spread over 1.5
maze units in x (cell centres -1 and 0, plus the env's +-0.25), and the path length from 4 to 6
cells: a planner has to condition on where the episode starts and ends.

Labels are strict (:class:`CleanMazeEpisode`): the env's success *and* no wall contact, as on
MetaWorld, so that a demo that cuts the U's inner corner and grazes the wall is a failed one.

:func:`crowd_maze_demonstrations` is a crowd of people, one per attempt, going round the U their
own way (:class:`~tlfsd_torch.envs.pointmaze.RoundTheUDemonstrator` with a corner cut, duration
and tremor of their own), plus every third attempt the straight controller; each attempt on its
own seed, hence its own cells. The demos are one set per demo seed; the evaluation seeds
(0, 1, ...) draw cells the demos never had.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from .pointmaze import MazeDemos, MazeEpisode, PointMazeTask, RoundTheUDemonstrator, straight_controller
from .rollout import Rollout
from .simulator import collect

__all__ = ["START_CELLS", "GOAL_CELLS", "CELL_STREAM", "CleanMazeEpisode", "RandomCellsMazeTask", "MazeCrowd",
           "crowd_maze_demonstrations"]

#: the U's lower arm (start cells) and upper arm (goal cells), ``(row, col)``
START_CELLS = ((3, 1), (3, 2))
GOAL_CELLS = ((1, 1), (1, 2))
#: a tag mixed into the cell draw's seed, so that it is not the env's own stream for the same seed
CELL_STREAM = 0x5EED_CE11


@dataclass
class CleanMazeEpisode(MazeEpisode):
    """A :class:`~tlfsd_torch.envs.pointmaze.MazeEpisode` whose label is strict: success and no wall contact."""

    contact_fails: ClassVar[bool] = True


class RandomCellsMazeTask(PointMazeTask):
    """``PointMaze_UMaze-v3`` where each seed draws its start cell and goal cell (:meth:`cells`).

    Parameters
    ----------
    start_cells, goal_cells : sequences of (int, int)
        The cells a seed draws its start and its goal from, uniformly; default the U's two arms.
    max_steps : int
        Episode length (at most 300, the env's TimeLimit).
    """

    def __init__(self, start_cells: Sequence[Sequence[int]] = START_CELLS,
                 goal_cells: Sequence[Sequence[int]] = GOAL_CELLS, *, max_steps: int = 300):
        if not start_cells or not goal_cells:
            raise InputError("give at least one start cell and one goal cell")
        super().__init__(start_cells[0], goal_cells[0], max_steps=max_steps)
        # every cell checked now (a free cell, and the goals reachable) rather than at some seed
        self.start_cells = [tuple(int(v) for v in c) for c in start_cells]
        self.goal_cells = [tuple(int(v) for v in c) for c in goal_cells]
        for s in self.start_cells:
            for g in self.goal_cells:
                self.set_cells(s, g)
                self.route_cells()

    def cells(self, seed: int) -> tuple[tuple[int, int], tuple[int, int]]:
        """The start cell and goal cell of ``seed``: uniform draws from a generator seeded by
        ``(CELL_STREAM, seed)``."""
        rng = np.random.default_rng((CELL_STREAM, int(seed)))
        return (self.start_cells[int(rng.integers(len(self.start_cells)))],
                self.goal_cells[int(rng.integers(len(self.goal_cells)))])

    def reset(self, seed: int) -> np.ndarray:
        """Set the cells of ``seed`` (:meth:`cells`), then reset the env with its noise within them."""
        if not isinstance(seed, int | np.integer) or seed < 0:
            raise InputError(f"seed must be an int >= 0, got {seed!r}")
        self.set_cells(*self.cells(int(seed)))
        return super().reset(seed)

    def episode(self, r: Rollout, seed: int) -> CleanMazeEpisode:
        """The rollout as a :class:`CleanMazeEpisode` (success and no wall contact)."""
        e = super().episode(r, seed)
        return CleanMazeEpisode(e.xy, e.vel, e.actions, e.goal, e.success, e.wall_contact, e.steps, e.seed)


class MazeCrowd:
    """A crowd steering the ball round the U: at each ``reset`` a new person
    (:class:`~tlfsd_torch.envs.pointmaze.RoundTheUDemonstrator`) with a way of their own.

    Each person draws a corner cut ``c`` from ``cut`` (and cuts each corner by ``c`` to
    ``c + 0.1`` maze units toward its inner corner; the cell centre is 0.71 from the wall's
    corner, the ball's radius 0.1), a duration range of 30 steps starting in ``duration``, and
    a tremor size from ``tremor``. The deep cutters graze the U's inner corner: their demos are
    the failed ones a wall-aware planner can learn from.
    """

    def __init__(self, task: PointMazeTask, rng: np.random.Generator, *, cut: tuple[float, float] = (0.0, 0.6),
                 duration: tuple[int, int] = (150, 230), tremor: tuple[float, float] = (0.01, 0.05)):
        if not 0.0 <= cut[0] <= cut[1] or not 1 <= duration[0] <= duration[1] or not 0 <= tremor[0] <= tremor[1]:
            raise InputError(f"bad crowd ranges: cut {cut}, duration {duration}, tremor {tremor}")
        self.task, self.rng = task, rng
        self.cut, self.duration, self.tremor = cut, duration, tremor
        self.person: RoundTheUDemonstrator | None = None
        self.style: dict[str, Any] = {}

    def reset(self, obs: np.ndarray) -> None:
        rng = self.rng
        c = float(rng.uniform(*self.cut))
        d = int(rng.integers(self.duration[0], self.duration[1] + 1))
        self.style = {"cut": (c, c + 0.1), "duration": (d, d + 30), "tremor": float(rng.uniform(*self.tremor))}
        self.person = RoundTheUDemonstrator(self.task, rng, **self.style)
        self.person.reset(obs)

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        if self.person is None:
            raise RuntimeError("call reset(obs) before act")
        return self.person.act(obs, k)


def crowd_maze_demonstrations(task: RandomCellsMazeTask, n_successful: int = 5, n_failed: int = 5, *,
                              seed: int = 1000, straight_every: int = 3, settle: int = 5, max_tries: int = 300,
                              **crowd: Any) -> MazeDemos:
    """A crowd's labelled demonstrations on random cells, every one labelled by the env (strictly).

    Attempt ``i`` runs on seed ``seed + i`` (its own cells, :meth:`RandomCellsMazeTask.cells`):
    every ``straight_every``-th attempt is the straight controller (while failed demos are
    wanted), the others a person of the crowd (:class:`MazeCrowd`, its generator seeded by
    ``seed``); an episode is kept while its label's quota is open. ``kind`` is ``"straight"`` or
    ``"crowd"``. ``**crowd``: :class:`MazeCrowd`'s ranges (``cut``, ``duration``, ``tremor``).
    """
    if n_successful < 1 or n_failed < 0:
        raise InputError(f"need n_successful >= 1 and n_failed >= 0, got {n_successful}, {n_failed}")
    if not isinstance(straight_every, int) or straight_every < 0:
        raise InputError(f"straight_every must be an int >= 0, got {straight_every!r}")
    people = MazeCrowd(task, np.random.default_rng(seed), **crowd)

    def attempt(i: int, need: Any) -> tuple[str, MazeEpisode, bool]:
        straight = straight_every > 0 and need(False) and i % straight_every == straight_every - 1
        kind, ctrl = ("straight", straight_controller()) if straight else ("crowd", people)
        ep = task.run(ctrl, seed + i, settle=settle)
        return kind, ep, ep.label

    return collect(MazeDemos(), n_successful, n_failed, attempt, max_tries, name="pointmaze-random")
