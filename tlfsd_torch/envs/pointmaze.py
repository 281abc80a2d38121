"""Gymnasium-Robotics' ``PointMaze_UMaze-v3`` as a source of labelled demonstrations and a place to run TLFSD.

Needs ``gymnasium-robotics`` (and ``mujoco``): ``pip install 'tlfsd_torch[metaworld]'``.

The maze (``maze_size_scaling = 1``: one cell is 1 x 1 maze unit, "metres")::

    row 0  1 1 1 1 1
    row 1  1 G . . 1        G = goal cell (1, 1), centre (-1, 1)
    row 2  1 1 1 . 1        the wall block (2, 1)-(2, 2): x in [-1.5, 0.5], y in [-0.5, 0.5]
    row 3  1 S . . 1        S = start cell (3, 1), centre (-1, -1)
    row 4  1 1 1 1 1

A ball of radius 0.1 driven by a force ``a in [-1, 1]^2`` (100 N per unit on 4.19 kg: about
24 m/s^2; the env clips the speed to 5 m/s), 10 ms per step, at most 300 steps. The env adds
uniform noise in [-0.25, 0.25] to the start and the goal within their cells (seeded by
``reset(seed)``); ``info["success"]``: the ball is within 0.45 of the goal. The straight line
from start to goal is blocked by the wall; a successful path goes round the U through the
cells (3, 3), (2, 3) and (1, 3). The walls are frictionless (``condim = 1``): a ball pushed along
a wall slides; it only sticks when it is pushed straight into it.

What the adapter adds (implementing the simulator protocol, :mod:`tlfsd_torch.envs.simulator`):

- **Seeded episodes** (:meth:`PointMazeTask.reset`) with the start and goal cells fixed, and
  rollouts (:meth:`PointMazeTask.run`) recorded as a :class:`MazeEpisode` (xy path, velocities,
  actions) and labelled by the env's success (:attr:`MazeEpisode.label`); wall contacts are
  recorded too (:attr:`MazeEpisode.wall_contact`), for the stricter label ``clean``.
- **Demonstrators** (:func:`maze_demonstrations`): a person going round the U
  (:class:`RoundTheUDemonstrator`: the maze's corner cells as waypoints, each demo with its own
  corner cutting, duration, speed profile and hand tremor, followed with the PD controller), and
  the straight controller (:func:`straight_controller`: straight at the goal, it sticks on the
  wall). Every episode is labelled by the env, not by what the demonstrator meant.
- **A TLFSD policy** (:class:`MazePlanFollower`): plans the xy path from the observed start to the
  observed goal and plays it back over the demonstrated duration with the PD controller
  ``a = clip(kp (target - xy) - kd v, -1, 1)`` (:func:`pd_action`).

>>> task = PointMazeTask()                                                           # doctest: +SKIP
>>> demos = maze_demonstrations(task, n_successful=5, n_failed=5, seed=1000)         # doctest: +SKIP
>>> model = TLFSD(resample="time").fit(demos.successful, demos.failed)               # doctest: +SKIP
>>> task.run(MazePlanFollower(model, demos), seed=0).label                           # doctest: +SKIP
True

Units: maze units ("metres"), steps of the env (10 ms each). Observations here are flat arrays
``(6,)``: ``[x, y, vx, vy, goal_x, goal_y]`` (:meth:`PointMazeTask.reset`).
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import InputError
from .demonstrators import time_warp, tremor
from .rollout import Rollout
from .simulator import Controller, EpisodeBase, EpisodeDemos, FollowerBase, TaskBase, collect

__all__ = ["U_MAZE", "KP", "KD", "SUCCESS_RADIUS", "PointMazeTask", "MazeEpisode", "MazeDemos", "pd_action",
           "straight_controller", "RoundTheUDemonstrator", "maze_demonstrations", "MazePlanFollower"]

#: the U maze of ``PointMaze_UMaze-v3`` (1 = wall), rows top (y = +2) to bottom (y = -2)
U_MAZE = [[1, 1, 1, 1, 1], [1, 0, 0, 0, 1], [1, 1, 1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 1, 1, 1]]

#: the PD controller's gains ``a = clip(KP (target - xy) - KD v, -1, 1)`` (damping ratio about 0.56
#: before saturation): the round-the-U demonstrator tracks its reference within 4.6 cm on average,
#: and :class:`MazePlanFollower` a TLFSD plan within 4-7 cm (KP = 10 gave 20 cm, lagging)
KP, KD = 100.0, 2.3

SUCCESS_RADIUS = 0.45  # the env's success distance, maze units

# a controller here (:data:`~tlfsd_torch.envs.simulator.Controller`) maps ``(observation (6,), step)``
# to an action ``(2,)``, or is an object with ``reset(observation)`` and ``act(observation, step)``


def _import_gym():
    try:
        import gymnasium as gym
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import gymnasium_robotics
            gym.register_envs(gymnasium_robotics)
    except ImportError as e:  # pragma: no cover - depends on the extra
        raise ImportError("the PointMaze adapter needs gymnasium-robotics and mujoco: "
                          "pip install 'tlfsd_torch[metaworld]'") from e
    return gym


def pd_action(target: np.ndarray, xy: np.ndarray, vel: np.ndarray, kp: float = KP, kd: float = KD) -> np.ndarray:
    """The PD controller ``clip(kp (target - xy) - kd vel, -1, 1)``, ``(2,)``.

    ``target``, ``xy``: maze units ``(2,)``; ``vel``: maze units per second ``(2,)``.
    """
    return np.clip(kp * (np.asarray(target) - xy) - kd * np.asarray(vel), -1.0, 1.0)


@dataclass
class MazeEpisode(EpisodeBase):
    """One rollout of a controller in a :class:`PointMazeTask`.

    Its :attr:`label` is the env's success (a wall contact does not fail it, :attr:`contact_fails`);
    :attr:`clean` is the stricter label, the env's success without touching a wall.

    Attributes
    ----------
    xy : ndarray ``(T + 1, 2)``
        Ball positions, maze units, from the reset to the last recorded step.
    vel : ndarray ``(T + 1, 2)``
        Ball velocities, maze units per second.
    actions : ndarray ``(T, 2)``
        Forces sent (after clipping to [-1, 1]).
    goal : ndarray ``(2,)``
    success : bool
        The env reported success at some step.
    wall_contact : bool
        The ball touched a wall at some step.
    steps : int
        Steps run (the recording may stop earlier, see :meth:`PointMazeTask.run`).
    seed : int
    """

    xy: np.ndarray
    vel: np.ndarray
    actions: np.ndarray
    goal: np.ndarray
    success: bool
    wall_contact: bool
    steps: int
    seed: int

    contact_fails: ClassVar[bool] = False

    @property
    def path(self) -> np.ndarray:
        """The xy path ``(T + 1, 2)``: what the demos keep."""
        return self.xy


def _free_cell(maze_map: list[list[int]], cell: Any, name: str) -> np.ndarray:
    c = np.asarray(cell)
    if c.shape != (2,) or not np.issubdtype(c.dtype, np.integer):
        raise InputError(f"{name} must be a (row, col) pair of ints, got {cell!r}")
    r, k = int(c[0]), int(c[1])
    if not (0 <= r < len(maze_map) and 0 <= k < len(maze_map[0])) or maze_map[r][k] != 0:
        raise InputError(f"{name} {(r, k)} is not a free cell of the maze")
    return np.array([r, k])


class PointMazeTask(TaskBase):
    """``PointMaze_UMaze-v3`` with fixed start and goal cells, seeded layouts and labelled rollouts.

    :meth:`run` records a :class:`MazeEpisode`; the stall test watches the ball's xy.

    Parameters
    ----------
    start_cell, goal_cell : (int, int)
        ``(row, col)`` of the start and goal cells; both must be free cells of ``maze_map``.
    max_steps : int
        Episode length (the env's TimeLimit is 300).
    maze_map : list of list of int
        The maze (1 = wall); default :data:`U_MAZE`.
    """

    position = slice(0, 2)

    def __init__(self, start_cell: Sequence[int] = (3, 1), goal_cell: Sequence[int] = (1, 1), *,
                 max_steps: int = 300, maze_map: list[list[int]] | None = None):
        self.maze_map = [list(r) for r in (maze_map if maze_map is not None else U_MAZE)]
        self.start_cell = _free_cell(self.maze_map, start_cell, "start_cell")
        self.goal_cell = _free_cell(self.maze_map, goal_cell, "goal_cell")
        if not isinstance(max_steps, int) or isinstance(max_steps, bool) or not 1 <= max_steps <= 300:
            raise InputError(f"max_steps must be an int in [1, 300], got {max_steps!r}")
        self.max_steps = max_steps
        gym = _import_gym()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # continuing, and no new goal on success: the episode goes on after success (settling)
            self.gym_env = gym.make("PointMaze_UMaze-v3", maze_map=self.maze_map, continuing_task=True,
                                    reset_target=False)
        self.env = self.gym_env.unwrapped
        model = self.env.point_env.model
        self._ball = int(model.geom("particle_geom").id)
        self._ground = int(model.geom("ground").id)
        self.obs: np.ndarray | None = None

    def set_cells(self, start_cell: Sequence[int], goal_cell: Sequence[int]) -> None:
        """Start the next episodes in ``start_cell`` and aim them at ``goal_cell`` (free cells, ``(row, col)``)."""
        self.start_cell = _free_cell(self.maze_map, start_cell, "start_cell")
        self.goal_cell = _free_cell(self.maze_map, goal_cell, "goal_cell")

    # ------------------------------------------------------------------ geometry
    def cell_xy(self, cell: Sequence[int]) -> np.ndarray:
        """Centre of cell ``(row, col)`` in maze units ``(2,)``."""
        return np.asarray(self.env.maze.cell_rowcol_to_xy(np.asarray(cell)), dtype=np.float64)

    def route_cells(self) -> list[tuple[int, int]]:
        """The shortest route of free cells from the start cell to the goal cell (4-connected BFS)."""
        start, goal = tuple(int(v) for v in self.start_cell), tuple(int(v) for v in self.goal_cell)
        prev: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
        queue = deque([start])
        while queue:
            r, c = queue.popleft()
            for nb in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if nb not in prev and self.maze_map[nb[0]][nb[1]] == 0:
                    prev[nb] = (r, c)
                    queue.append(nb)
        if goal not in prev:
            raise InputError(f"goal cell {goal} cannot be reached from start cell {start}")
        route, cur = [], goal
        while cur is not None:
            route.append(cur)
            cur = prev[cur]
        return route[::-1]

    def corners(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The route's turns: for each, the cell centre ``(2,)`` and the unit direction ``(2,)`` to
        the inner corner of the turn (where a path that cuts the corner goes)."""
        cells = self.route_cells()
        out = []
        for a, b, c in zip(cells, cells[1:], cells[2:], strict=False):
            pa, pb, pc = self.cell_xy(a), self.cell_xy(b), self.cell_xy(c)
            d_in, d_out = pb - pa, pc - pb
            if abs(float(d_in @ d_out)) < 1e-9:  # a 90 degree turn
                inner = d_out - d_in
                out.append((pb, inner / np.linalg.norm(inner)))
        return out

    # ------------------------------------------------------------------ env
    def _flat(self, obs: dict) -> np.ndarray:
        return np.r_[obs["observation"], obs["desired_goal"]].astype(np.float64)

    def reset(self, seed: int) -> np.ndarray:
        """Reset to the layout of ``seed`` (the env's noise on the start and the goal, seeded).

        Returns
        -------
        ndarray ``(6,)``
            ``[x, y, vx, vy, goal_x, goal_y]``: maze units and maze units per second.
        """
        options = {"reset_cell": self.start_cell.copy(), "goal_cell": self.goal_cell.copy()}
        obs, _ = self.gym_env.reset(seed=int(seed), options=options)
        self.obs = self._flat(obs)
        return self.obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """One env step. Returns ``(observation (6,), success, wall_contact)``."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise InputError(f"action must be 2 finite forces, got {action!r}")
        obs, _, _, _, info = self.gym_env.step(np.clip(a, -1.0, 1.0))
        self.obs = self._flat(obs)
        return self.obs, bool(info["success"]), self.wall_contact()

    def wall_contact(self) -> bool:
        """Whether the ball touches a wall now: an active contact of the ball with anything but the ground.

        A contact is active (the wall pushes the ball) while its distance is under the contact's
        margin (``includemargin``: the geoms' ``margin`` of 2 mm here, no ``gap``); a ball pressed
        against a wall rests about 1.4 mm off it, inside the margin, so a test at zero distance
        (or at 1 mm) would miss it.
        """
        d = self.env.point_env.data
        for i in range(int(d.ncon)):
            c = d.contact[i]
            g = {int(c.geom1), int(c.geom2)}
            if self._ball in g and self._ground not in g and c.dist < c.includemargin:
                return True
        return False

    def episode(self, r: Rollout, seed: int) -> MazeEpisode:
        """The :class:`MazeEpisode` of the rollout ``r`` (:meth:`run`)."""
        O = r.observations
        return MazeEpisode(O[:, 0:2], O[:, 2:4], r.actions.reshape(-1, 2), O[0, 4:6].copy(), r.success,
                           r.wall_contact, r.steps, seed)


# ---------------------------------------------------------------------------------------------- controllers
def straight_controller(kp: float = KP, kd: float = KD) -> Controller:
    """The straight controller: the PD controller at the goal, ``pd_action(goal, xy, v)``.

    In the U maze it drives into the wall between start and goal and sticks there.
    """
    def act(obs: np.ndarray, k: int) -> np.ndarray:
        return pd_action(obs[4:6], obs[0:2], obs[2:4], kp, kd)

    return act


def _chaikin(P: np.ndarray, n: int = 4) -> np.ndarray:
    """Corner rounding of a polyline ``(m, 2)`` by ``n`` rounds of Chaikin's algorithm (ends kept)."""
    for _ in range(n):
        q = 0.75 * P[:-1] + 0.25 * P[1:]
        r = 0.25 * P[:-1] + 0.75 * P[1:]
        P = np.vstack([P[:1], np.stack([q, r], 1).reshape(-1, 2), P[-1:]])
    return P


def _by_arclength(P: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points of the polyline ``P (m, 2)`` at arclength fractions ``s (T,)`` in [0, 1], ``(T, 2)``."""
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    u = d / d[-1]
    return np.stack([np.interp(s, u, P[:, j]) for j in range(P.shape[1])], axis=1)


class RoundTheUDemonstrator:
    """A person steering the ball round the U with a joystick: a reference path through the route's
    corners, followed with the PD controller.

    For each episode (at ``reset``) it draws: how far each corner is cut (toward the turn's inner
    corner, maze units, from ``cut``), a little waypoint jitter, the duration (steps, from
    ``duration``), a random speed profile (a monotone time warp blended with minimum jerk) and
    smooth hand tremor (``tremor``, maze units). The reference goes from the observed start
    through the cut corners to the observed goal (corners rounded); step ``k`` aims at the
    reference at phase ``(k + 1) / duration``, the goal afterwards.

    Parameters
    ----------
    task : PointMazeTask
    rng : numpy.random.Generator
    cut : (float, float)
        Range of the corner cut, maze units along the diagonal to the inner corner (the cell centre
        is 0.71 from the wall's corner). With the default range about a fifth of the episodes
        graze a wall somewhere (13 of 60 from seed 1000; only the ``"clean"`` label of
        :func:`maze_demonstrations` counts that); they all reach the goal.
    duration : (int, int)
        Range of the reference's duration, steps.
    tremor : float
        Size of the smooth hand tremor, maze units.
    kp, kd : float
        The PD gains (:func:`pd_action`).
    """

    def __init__(self, task: PointMazeTask, rng: np.random.Generator, *, cut: tuple[float, float] = (0.0, 0.4),
                 duration: tuple[int, int] = (170, 240), tremor: float = 0.03, kp: float = KP, kd: float = KD):
        if not 0.0 <= cut[0] <= cut[1] or not 1 <= duration[0] <= duration[1]:
            raise InputError(f"need 0 <= cut[0] <= cut[1] and 1 <= duration[0] <= duration[1], got {cut}, {duration}")
        self.task, self.rng = task, rng
        self.cut, self.duration, self.tremor = cut, duration, float(tremor)
        self.kp, self.kd = kp, kd
        self.reference: np.ndarray | None = None

    def reset(self, obs: np.ndarray) -> None:
        rng = self.rng
        pts = [obs[0:2]]
        for centre, inner in self.task.corners():
            pts.append(centre + rng.uniform(*self.cut) * inner + rng.normal(0.0, 0.03, 2))
        pts.append(obs[4:6] + rng.normal(0.0, 0.05, 2))
        path = _chaikin(np.array(pts))
        D = int(rng.integers(self.duration[0], self.duration[1] + 1))
        s = time_warp(rng, D + 1)
        self.reference = _by_arclength(path, s) + tremor(rng, s, 2, self.tremor)

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        if self.reference is None:
            raise RuntimeError("call reset(obs) before act")
        target = self.reference[min(k + 1, len(self.reference) - 1)]
        return pd_action(target, obs[0:2], obs[2:4], self.kp, self.kd)


# ---------------------------------------------------------------------------------------------- demonstrations
@dataclass
class MazeDemos(EpisodeDemos):
    """Labelled maze episodes: ``trajectories`` are the xy paths ``(T_i + 1, 2)``, maze units.

    Extra attributes: ``episodes`` (the :class:`MazeEpisode` of each). A demo's label is the one
    :func:`maze_demonstrations` gave it (the env's success, or ``clean``).
    """


def maze_demonstrations(task: PointMazeTask, n_successful: int = 5, n_failed: int = 5, *, seed: int = 1000,
                        label: str = "success", straight_every: int = 2, settle: int = 5, max_tries: int = 300,
                        **demonstrator: Any) -> MazeDemos:
    """Labelled demonstrations, every one labelled by the env.

    Layout seeds count up from ``seed`` (keep them apart from the evaluation seeds 0, 1, ...).
    Attempts alternate between the straight controller (:func:`straight_controller`) and the
    round-the-U demonstrator (:class:`RoundTheUDemonstrator`, its generator seeded by ``seed``),
    and are kept while their label's quota (``n_successful`` / ``n_failed``) is open.

    Parameters
    ----------
    label : {"success", "clean"}
        ``"success"``: the env's success (:attr:`MazeEpisode.label`). ``"clean"``: success without
        touching a wall (:attr:`MazeEpisode.clean`): round-the-U demos that cut a corner so much
        that they clip the wall are failed ones.
    straight_every : int
        Every ``straight_every``-th attempt is the straight controller (2: every other one), and
        every attempt once the successful quota is full; 0: never (the failed set then holds only
        round-the-U demos that failed).
    settle : int
        Steps recorded after the first success (:meth:`PointMazeTask.run`).
    **demonstrator
        Keyword arguments of :class:`RoundTheUDemonstrator` (``cut``, ``duration``, ``tremor``).
    """
    if n_successful < 1 or n_failed < 0:
        raise InputError(f"need n_successful >= 1 and n_failed >= 0, got {n_successful}, {n_failed}")
    if label not in ("success", "clean"):
        raise InputError(f"label must be 'success' or 'clean', got {label!r}")
    if not isinstance(straight_every, int) or straight_every < 0:
        raise InputError(f"straight_every must be an int >= 0, got {straight_every!r}")
    person = RoundTheUDemonstrator(task, np.random.default_rng(seed), **demonstrator)

    def attempt(i: int, need: Any) -> tuple[str, MazeEpisode, bool]:
        straight = straight_every > 0 and need(False) and (i % straight_every == straight_every - 1
                                                            or not need(True))
        kind, ctrl = ("straight", straight_controller()) if straight else ("round", person)
        ep = task.run(ctrl, seed + i, settle=settle)
        return kind, ep, (ep.label if label == "success" else ep.clean)

    return collect(MazeDemos(), n_successful, n_failed, attempt, max_tries)


# ---------------------------------------------------------------------------------------------- policy
class MazePlanFollower(FollowerBase):
    """A planner (TLFSD, or anything with ``reproduce(constraints)`` and ``n_points``) as a maze policy.

    On ``reset(obs)`` it plans the xy path ``{0: start, -1: goal}`` (:meth:`constraints`), then
    ``act`` sends ``pd_action(plan(phase), xy, v)`` with ``phase = (step + 1) / horizon`` (linear
    interpolation between plan points, the last one held; :meth:`~FollowerBase.clock` with no lead).
    A planner that ignores the constraints (:class:`~tlfsd_torch.policies.GMRMeanPlanner`) is
    followed the same way.

    Parameters
    ----------
    model : TLFSD or planner
        Fitted on the xy paths; with ``resample="time"`` the plan's timing is the demos'.
    demos : MazeDemos
        Where the default horizon comes from.
    horizon : int, optional
        Steps to play the plan over; default the successful demos' mean number of steps.
    kp, kd : float
        The PD gains (:func:`pd_action`).
    """

    plan_dim = 2

    def __init__(self, model: Any, demos: MazeDemos | None = None, *, horizon: int | None = None,
                 kp: float = KP, kd: float = KD):
        if not hasattr(model, "reproduce") or not hasattr(model, "n_points"):
            raise InputError("model must be a fitted TLFSD (or any object with n_points and reproduce(constraints))")
        if horizon is None:
            if demos is None:
                raise InputError("give demos or a horizon (steps)")
            horizon = max(1, round(demos.mean_steps()))
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise InputError(f"horizon must be a positive int (steps), got {horizon!r}")
        super().__init__(model)
        self.horizon = int(horizon)
        self.kp, self.kd = float(kp), float(kd)

    @staticmethod
    def constraints(obs: np.ndarray) -> dict[int, np.ndarray]:
        """The plan's constraints from a reset observation ``(6,)``: the start and the goal."""
        return {0: obs[0:2].copy(), -1: obs[4:6].copy()}

    def replan(self, obs: np.ndarray) -> Any:
        """The planner's plan from the reset observation ``obs (6,)`` (:meth:`constraints`)."""
        return self.model.reproduce(self.constraints(obs))

    def target(self, k: int) -> np.ndarray:
        """The plan at phase ``(k + 1) / horizon``, ``(2,)``, maze units."""
        return self.at_phase(self.clock(k))

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        return pd_action(self.target(k), obs[0:2], obs[2:4], self.kp, self.kd)
