"""Scripted demonstrators: labelled demonstrations like a person would give them.

A person asked to show the robot how to reach the goal past an obstacle they can see goes around
it, on one side or another, not always the same; some demonstrations are careless and go straight
through it (or swerve too little and clip it). Every demonstration has its own start (drawn from
the env's start distribution), its own number of samples (60-200), a non-uniform speed (a random
monotone time warp blended with a minimum-jerk profile), smooth hand tremor that vanishes at both
ends, a little sensor noise, and ends near (not exactly at) the goal.

The demonstrator draws in the env's *Cartesian* space (the point's position, or the UR5e's tool
position) and maps each demonstration to the env's planning space with ``env.to_planning`` (the
identity for a point, trajectory IK for the UR5e). It labels each one with the env's own success
test (:meth:`~tlfsd_torch.envs.base.ReachEnv.path_success`), not with what it meant to do: an
"around" demonstration that clips a corner is labelled failed.

>>> demos = scripted_demonstrations(env, n_around=6, n_through=3, seed=0)     # doctest: +SKIP
>>> model = TLFSD(n_points=51).fit(demos.successful, demos.failed)            # doctest: +SKIP
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["LabelledDemos", "ScriptedDemonstrator", "scripted_demonstrations", "export_demonstrations"]


@dataclass
class LabelledDemos:
    """Demonstrations with their labels.

    Attributes
    ----------
    trajectories : list of ndarray ``(T_i, n)``
        Planning-space states (``n`` = the env's ``agent_pos`` size), each of its own length.
    labels : list of bool
        The env's success test on each.
    kinds : list of str
        What the demonstrator meant: ``"around"`` or ``"through"``.
    cartesian : list of ndarray ``(T_i, d)``
        The same demonstrations in the Cartesian space they were drawn in.
    """

    trajectories: list[np.ndarray] = field(default_factory=list)
    labels: list[bool] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    cartesian: list[np.ndarray] = field(default_factory=list)

    @property
    def successful(self) -> list[np.ndarray]:
        """Trajectories labelled successful."""
        return [x for x, ok in zip(self.trajectories, self.labels, strict=True) if ok]

    @property
    def failed(self) -> list[np.ndarray]:
        """Trajectories labelled failed."""
        return [x for x, ok in zip(self.trajectories, self.labels, strict=True) if not ok]

    def __len__(self) -> int:
        return len(self.trajectories)


def _window(s: np.ndarray, c: float, w: float) -> np.ndarray:
    """A smooth bump over phase: 1 at ``c``, 0 outside ``[c - w, c + w]`` (sin^2 window)."""
    x = np.clip((s - (c - w)) / (2.0 * w), 0.0, 1.0)
    return np.sin(np.pi * x) ** 2


def time_warp(rng: np.random.Generator, T: int) -> np.ndarray:
    """Path phase at ``T`` uniform times: a monotone map [0, 1] -> [0, 1] with both ends fixed."""
    tau = np.linspace(0.0, 1.0, T)
    minjerk = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    # a random positive speed profile, integrated (people speed up and slow down)
    f = rng.uniform(0.3, 2.0, size=3)
    ph = rng.uniform(0.0, 2.0 * np.pi, size=3)
    a = rng.normal(0.0, 0.3, size=3)
    speed = np.exp((a[:, None] * np.sin(2.0 * np.pi * f[:, None] * tau + ph[:, None])).sum(0))
    r = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
    r /= r[-1]
    beta = rng.uniform(0.3, 0.8)
    return beta * minjerk + (1.0 - beta) * r


def tremor(rng: np.random.Generator, s: np.ndarray, d: int, sigma: float) -> np.ndarray:
    """Smooth noise over phase ``s (T,)``, zero at both ends, about ``sigma`` in size, ``(T, d)``."""
    f = rng.uniform(0.5, 3.0, size=(3, d))
    ph = rng.uniform(0.0, 2.0 * np.pi, size=(3, d))
    a = rng.normal(0.0, sigma / math.sqrt(1.5), size=(3, d))  # 3 sines of mean square 1/2 each
    w = (a[:, None, :] * np.sin(2.0 * np.pi * f[:, None, :] * s[None, :, None] + ph[:, None, :])).sum(0)
    return w * np.sin(np.pi * s)[:, None]


class ScriptedDemonstrator:
    """Draws demonstrations for a reaching env (any :class:`~tlfsd_torch.envs.base.ReachEnv`).

    Parameters
    ----------
    env : gymnasium.Env
        The environment (wrappers allowed). Its unwrapped env provides ``demo_geometry()``
        (Cartesian start sampler, goal, obstacle) and ``to_planning``.
    seed : int
        Seed of the demonstrator's own generator.
    around_clearance : (float, float)
        Range of the sideways excursion of an "around" demonstration beyond the obstacle's
        half width on that side (Cartesian units).
    through_excursion : (float, float)
        Range of the sideways excursion of a "through" demonstration, as a fraction of the
        obstacle's half width (below 1: it enters the obstacle).
    tremor : float
        Size of the smooth hand noise (Cartesian units).
    """

    def __init__(self, env: Any, seed: int = 0, *, around_clearance: tuple[float, float] = (0.08, 0.2),
                 through_excursion: tuple[float, float] = (0.0, 0.6), tremor: float = 0.008):
        self.env = env.unwrapped
        self.rng = np.random.default_rng(seed)
        self.around_clearance = around_clearance
        self.through_excursion = through_excursion
        self.tremor = float(tremor)
        g = self.env.demo_geometry()
        self.start_center, self.start_radius = g["start_center"], g["start_radius"]
        self.goal, self.obstacle = g["goal"], g["obstacle"]
        self.d = self.goal.shape[0]
        # the directions across the chord a person would swerve in (2-D: two sides, 3-D: a circle)
        chord = self.goal - self.start_center
        self._chord = chord / np.linalg.norm(chord)
        basis = np.linalg.svd(np.eye(self.d) - np.outer(self._chord, self._chord))[0][:, : self.d - 1]
        self._perp = basis  # (d, d - 1), orthonormal, perpendicular to the chord

    def side(self, i: int) -> np.ndarray:
        """Unit direction of side ``i``: in 2-D alternately one side and the other; in 3-D four sides
        around the chord (90 degrees apart), cycled, each jittered by up to 20 degrees."""
        if self.d == 2:
            return self._perp[:, 0] * (1.0 if i % 2 == 0 else -1.0)
        ang = (i % 4) * 0.5 * np.pi + self.rng.uniform(-1.0, 1.0) * math.radians(20.0)
        return self._perp @ np.array([math.cos(ang), math.sin(ang)])

    def demonstrate(self, kind: str = "around", direction: np.ndarray | None = None) -> np.ndarray:
        """One Cartesian demonstration ``(T, d)`` of ``kind`` "around" or "through"."""
        if kind not in ("around", "through"):
            raise InputError(f"kind must be 'around' or 'through', got {kind!r}")
        rng = self.rng
        if direction is None:
            direction = self.side(int(rng.integers(0, 4)))
        direction = np.asarray(direction, dtype=np.float64)
        direction = direction / np.linalg.norm(direction)
        half = self.obstacle.extent_along(direction)
        # the obstacle's offset from the chord along this side, so that "around" means around it
        off = float((self.obstacle.center - self.start_center) @ direction)
        if kind == "around":
            amp = off + half + rng.uniform(*self.around_clearance)
        else:
            amp = off + half * rng.uniform(*self.through_excursion)
        T = int(rng.integers(60, 201))
        s = time_warp(rng, T)
        start = self.env.cartesian_start(rng)
        goal = self.goal + rng.normal(0.0, 0.15 * self.env.goal_tolerance_cartesian, self.d)
        # where the obstacle is along the chord (phase), and a window wide enough to clear it
        c = float((self.obstacle.center - start) @ self._chord / np.linalg.norm(goal - start))
        c += rng.uniform(-0.04, 0.04)
        w = rng.uniform(0.36, 0.46)
        X = (1.0 - s)[:, None] * start + s[:, None] * goal
        X = X + (amp * _window(s, c, w))[:, None] * direction
        X = X + tremor(rng, s, self.d, self.tremor)
        X = X + rng.normal(0.0, 0.05 * self.tremor, X.shape)  # sensor noise
        return X

    def collect(self, n_around: int = 6, n_through: int = 3) -> LabelledDemos:
        """``n_around`` demonstrations around the obstacle (sides cycled) and ``n_through`` through it,
        shuffled, each labelled by the env's success test."""
        if n_around < 0 or n_through < 0 or n_around + n_through == 0:
            raise InputError(f"need a positive number of demonstrations, got n_around={n_around}, "
                             f"n_through={n_through}")
        kinds = ["around"] * n_around + ["through"] * n_through
        sides = list(range(n_around)) + list(range(n_through))
        order = self.rng.permutation(len(kinds))
        out = LabelledDemos()
        for j in order:
            Xc = self.demonstrate(kinds[j], self.side(sides[j]))
            Xq = self.env.to_planning(Xc)
            out.trajectories.append(Xq)
            out.cartesian.append(Xc)
            out.kinds.append(kinds[j])
            out.labels.append(bool(self.env.path_success(Xq)))
        return out


def scripted_demonstrations(env: Any, n_around: int = 6, n_through: int = 3, *, seed: int = 0,
                            **kwargs: Any) -> LabelledDemos:
    """Labelled scripted demonstrations for ``env``; see :class:`ScriptedDemonstrator`."""
    return ScriptedDemonstrator(env, seed, **kwargs).collect(n_around, n_through)


def export_demonstrations(demos: LabelledDemos, root: str | Path, repo_id: str = "tlfsd_torch/scripted", *,
                          fps: int = 25, **kwargs: Any) -> Path:
    """Write the demonstrations as a LeRobot v3.0 dataset with :func:`tlfsd_torch.datasets.export_dataset`.

    The planning-space states (``agent_pos``: positions, or UR5e joints) go to
    ``observation.state``, the next state to ``action``, the labels to ``next.success``; the task
    string says what the demonstrator meant ("around" / "through"). Extra keyword arguments go to
    ``export_dataset`` (``names``, ``overwrite``, ``robot_type``, ...). Needs ``lerobot``.

    Returns
    -------
    Path
        The dataset root (read it back with :func:`tlfsd_torch.datasets.load_labelled_episodes`).
    """
    try:
        from ..datasets import export_dataset
    except ImportError as e:  # pragma: no cover - the datasets module is part of the package
        raise ImportError("export_demonstrations needs tlfsd_torch.datasets and lerobot "
                          "(pip install 'tlfsd_torch[lerobot]')") from e
    tasks = kwargs.pop("tasks", [f"scripted demonstration ({k} the obstacle)" for k in demos.kinds])
    return export_dataset(root, repo_id, demos.trajectories, demos.labels, fps=fps, tasks=tasks, **kwargs)
