"""Family 2, ``"hazard"``: successful demos pass on one side of a hidden box that every failed demo enters.

Canonical construction (``|AB| = 1``): the hazard side is a unit direction ``d`` perpendicular to
the chord. Successful demos bulge away from it (amplitude 12-35 % of ``|AB|``; in 3-D within 35
degrees of ``-d``). The box (sides 10-30 %, random orientation) sits at chord phase 0.15-0.55
beside the successful demos, at a gap of 1-5 % of ``|AB|`` from the nearest of them (placed by
bisection).

Variant ``"a"`` (as in the TLFSD paper's Fig. 2a): the failed demos start at ``A + delta d``
(``delta`` 8-22 %) and pass through the box on their way to ``B``; the novel start is within 3 %
of their start. Variant ``"b"``: both sets start together at ``A``; the failed demos follow the
successful ones and veer into the box, and the novel start is ``A + delta d`` (``delta``
5-15 %), displaced towards the hazard. A method that follows the successful demos only, from
there, usually clips the hazard: with probability ``follower_clip_prob`` the generator requires
that the successful mean, blended linearly onto the new start and goal, does so.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import Box
from .build import bisect_lowest, clearance_many, deep_penetration, draw_all, finalize_task, random_box
from .demos import DemoPath, blend, demo_from_path, noisy_ends, perpendicular, random_bump, rotate_about_e1
from .task import Task

__all__ = ["make_hazard_task"]

_S_GRID = np.linspace(0.0, 1.0, 200)  # phases of the noise-free paths (mean path, witness bases)


@dataclass
class _Side:
    """The successful side of one attempt (canonical frame)."""

    d: np.ndarray  # unit hazard direction, perpendicular to the chord
    sigma: float  # smooth-noise level of the demos
    amp: float  # amplitude of the successful bulge
    succ: list[np.ndarray]  # successful demos
    paths: list[DemoPath]  # their noise-free paths

    @property
    def mean_path(self) -> np.ndarray:
        """Mean of the noise-free successful paths at ``_S_GRID``, shape ``(200, n)``."""
        return np.mean([p(_S_GRID) for p in self.paths], axis=0)


def make_hazard_task(rng: np.random.Generator, n: int = 2, *, variant: str | None = None,
                     n_successful: int | None = None, n_failed: int | None = None, scale: float | None = None,
                     seed: int = -1, follower_clip_prob: float = 0.85, max_tries: int = 300) -> Task:
    """Successful demos pass on one side of a hidden box that every failed demo enters.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of all randomness.
    n : {2, 3}
        Spatial dimension.
    variant : {"a", "b"}, optional
        ``"a"``: failed demos start away from the successful ones and the reproduction starts near
        the failed start (the paper's Fig. 2a). ``"b"``: both sets start at ``A``; the failed ones
        veer into the hazard beside the successful path, and the reproduction starts at ``A``
        displaced towards it. Default: either, with equal probability.
    n_successful, n_failed : int, optional
        Numbers of demos (defaults uniform in 2..4 and 1..3).
    scale : float, optional
        Force the unit (see :func:`~tlfsd_torch.tasks.make_multimodal_task`).
    seed : int
        Recorded in :attr:`Task.seed`.
    follower_clip_prob : float
        Probability that the task is required to defeat a *follower*: the mean of the successful
        demos, blended linearly onto the novel start and goal, must clip the hazard. Otherwise
        the task is accepted either way (it then tests that the failed set does no harm).
    max_tries : int
        Bound on resampling.

    Returns
    -------
    Task
        ``kind="hazard"``; ``info["variant"]`` is ``"a"`` or ``"b"``; ``info["rejected"]`` counts
        the rejected attempts by reason. The construction is in this module's docstring.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    if variant not in (None, "a", "b"):
        raise InputError(f"variant must be 'a', 'b' or None, got {variant!r}.")
    rejected: Counter[str] = Counter()
    for attempt in range(max_tries):
        var = ("a" if rng.random() < 0.5 else "b") if variant is None else variant
        ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
        nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
        need_clip = rng.random() < follower_clip_prob
        task = _attempt(rng, n, var, ns, nf, need_clip, scale, seed, attempt, rejected)
        if task is not None:
            return task
    raise RuntimeError(f"make_hazard_task: no valid task after {max_tries} tries (seed {seed}).")


def _attempt(rng: np.random.Generator, n: int, var: str, ns: int, nf: int, need_clip: bool,
             scale: float | None, seed: int, attempt: int, rejected: Counter[str]) -> Task | None:
    """One try at a task (None when a step fails, with the reason counted in ``rejected``)."""
    side = _successful_side(rng, n, ns)
    mean_path = side.mean_path
    placed = _hazard_box(rng, side, mean_path, rejected)
    if placed is None:
        return None
    box, u, g = placed
    fstart, start, delta = _starts(rng, side.d, var)
    goal = np.eye(n)[0] + rng.normal(0.0, 0.01, n)
    if box.signed_distance(start) < 0.04 or box.signed_distance(goal) < 0.04:
        rejected["ends_near_box"] += 1
        return None
    fail = draw_all(range(nf), 20, lambda _: _failed_demo(rng, box, side, var, fstart))
    if fail is None:
        rejected["failed_demos"] += 1
        return None
    canon = Task("hazard", side.succ, fail, {0: start, -1: goal}, box, 1.0, seed)
    follower_clips = not canon.is_clear(blend(mean_path, start, goal, 1.0))
    if need_clip and not follower_clips:
        rejected["follower_misses"] += 1
        return None
    info = {
        "variant": var,
        "box_sides": (2 * box.half_extents).tolist(),
        "box_phase": float(u),
        "gap": float(g),
        "start_displacement": float(delta),
        "successful_amplitude": float(side.amp),
        "noise": float(side.sigma),
        "follower_clips": bool(follower_clips),
    }
    bases = [mean_path] + [p(_S_GRID) for p in side.paths]
    return finalize_task(rng, canon, bases, info, attempt, scale, rejected)


def _successful_side(rng: np.random.Generator, n: int, ns: int) -> _Side:
    """The hazard direction and ``ns`` successful demos bulging away from it."""
    A, B = np.zeros(n), np.eye(n)[0]
    d = perpendicular(rng, n)  # hazard side
    sigma = rng.uniform(0.004, 0.012)
    amp_s = rng.uniform(0.12, 0.35)
    peak = rng.uniform(0.3, 0.7)
    succ, paths = [], []
    for _ in range(ns):
        ds = rotate_about_e1(-d, rng.uniform(-0.6, 0.6)) if n == 3 else -d
        prm = random_bump(rng, peak + rng.normal(0.0, 0.06), rng.uniform(0.05, 0.2))
        a0, b0 = noisy_ends(rng, A, B)
        path = DemoPath(a0, b0, [(prm, amp_s * rng.uniform(0.8, 1.25) * ds)])
        succ.append(demo_from_path(rng, path, n, sigma))
        paths.append(path)
    return _Side(d, sigma, amp_s, succ, paths)


def _hazard_box(rng: np.random.Generator, side: _Side, mean_path: np.ndarray,
                rejected: Counter[str]) -> tuple[Box, float, float] | None:
    """The box beside the successful demos at chord phase ``u``, a gap ``g`` away (bisection); ``(box, u, g)``."""
    n, d = side.d.shape[0], side.d
    half, R = random_box(rng, n)
    u = rng.uniform(0.15, 0.55)
    if u - Box(np.zeros(n), half, R).extent_along(np.eye(n)[0]) < 0.06:
        rejected["box_near_start"] += 1
        return None
    g = rng.uniform(0.01, 0.05)
    m_u = mean_path[int(round(u * (len(_S_GRID) - 1)))]

    def gap(t: float) -> float:
        return clearance_many(Box(m_u + t * d, half, R), side.succ)

    hi = Box(np.zeros(n), half, R).extent_along(d) + 0.4
    if gap(hi) < g:
        rejected["gap"] += 1
        return None
    t = bisect_lowest(lambda t: gap(t) >= g, 0.0, hi, 14)
    return Box(m_u + t * d, half, R), u, g


def _starts(rng: np.random.Generator, d: np.ndarray, var: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``(start of the failed demos, novel start, displacement delta)`` of the variant."""
    n = d.shape[0]
    A, e1 = np.zeros(n), np.eye(n)[0]
    if var == "a":
        delta = rng.uniform(0.08, 0.22)
        df = rotate_about_e1(d, rng.uniform(-0.3, 0.3)) if n == 3 else d
        fstart = A + delta * df + rng.uniform(-0.04, 0.08) * e1
        return fstart, fstart + rng.normal(0.0, 0.015, n), delta
    delta = rng.uniform(0.05, 0.15)
    jitter = rng.normal(0.0, 0.01, n)
    return A, A + delta * d + jitter - (jitter @ d) * d, delta


def _failed_demo(rng: np.random.Generator, box: Box, side: _Side, var: str, fstart: np.ndarray) -> np.ndarray | None:
    """A demo from ``fstart`` (variant b: along a successful path) bent through a point of the box, or None."""
    n, half, R = box.n, box.half_extents, box.rotation
    q = box.center + R @ (half * rng.uniform(-0.4, 0.4, n))
    a0, b0 = noisy_ends(rng, fstart, np.eye(n)[0], 0.006 if var == "b" else 0.015)
    if var == "a":
        base = DemoPath(a0, b0, [])
    else:
        base = DemoPath(a0, b0, side.paths[int(rng.integers(len(side.paths)))].bumps)
    uq = float(np.clip(q[0], 0.1, 0.9))
    prm = {"shape": "arc", "c": uq, "k": float(rng.uniform(2.5, 7.0))}
    vec = q - base(np.array([uq]))[0]
    vec[0] = 0.0
    D = demo_from_path(rng, DemoPath(a0, b0, base.bumps + [(prm, vec)]), n, side.sigma)
    return D if deep_penetration(box, D) else None
