"""Family 3, ``"near_miss"``: every successful demo rounds a sharp bend close to a hidden box; the failed ones clip it.

Canonical construction (``|AB| = 1``): ``d`` is a unit direction perpendicular to the chord. The
route is the chord plus one narrow arc bump along ``d`` (amplitude 8-18 % of ``|AB|``, ``k``
25-50: a hop over a small obstacle, with one sharp bend at its apex). Variant ``"centred"``: the
apex at phase 0.38-0.62; variant ``"skewed"``: at 0.22-0.38 or 0.62-0.78 (one steep side, one
gentle). Every successful demo follows the route at its own pace (time warp, length, noise:
:mod:`.demos`), with its own amplitude (within 6 %), width (``k`` within 7 %), apex phase (about
1.5 % of the phase) and, in 3-D, direction (within 9 degrees of ``d``).

The bend is the point of the noise-free successful mean where the curvature is largest among
those that turn towards the chord (phases 0.12-0.88): the apex. The box (sides 8-20 %) has one
vertex pointing into the bend (its direction within 17 degrees of the mean's curvature, the twist
about it random in 3-D) and sits on the inside of the bend, moved along the curvature direction
to a gap of 1-3 % of ``|AB|`` (``gap``) from the nearest successful demo (bisection). The point of
the mean nearest the box must lie within 8 % of ``|AB|`` of the bend (the hop's sides rise at
about 45 degrees, so the box's faces run nearly parallel to them and the closest approach may lie
anywhere near the apex), and the straight line between the novel start and goal must cross the
box (the shortcut is blocked). Each failed demo
follows a successful demo's route moved towards the box just enough (bisection) that the
noise-free path enters it by 0.6-1.5 % of ``|AB|``: with probability 0.7 by cutting the bend (an
arc, ``k`` 20-60, along the bend's normal), otherwise by scaling the whole bump down. The novel
start and goal are ``A`` and ``B`` within about 1 %.

So a reproduction that stays as far from the box as the successful demos do clears it (the
witness), but one that cuts the bend by more than the gap, as a taut (strongly smoothed) path
does, clips it.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import Box
from .build import (
    bisect_lowest,
    clearance_many,
    coarse_clearance,
    deep_penetration,
    draw_all,
    finalize_task,
    random_box,
)
from .demos import DemoPath, demo_from_path, noisy_ends, perpendicular, rotate_about_e1
from .task import Task

__all__ = ["make_near_miss_task"]

_S_GRID = np.linspace(0.0, 1.0, 200)  # phases of the noise-free paths (mean path, witness bases)


@dataclass
class _Route:
    """The successful side of one attempt (canonical frame)."""

    d: np.ndarray  # unit bump direction, perpendicular to the chord
    sigma: float  # smooth-noise level of the demos
    amp: float  # nominal amplitude of the bump
    succ: list[np.ndarray]  # successful demos
    paths: list[DemoPath]  # their noise-free paths

    @property
    def mean_path(self) -> np.ndarray:
        """Mean of the noise-free successful paths at ``_S_GRID``, shape ``(200, n)``."""
        return np.mean([p(_S_GRID) for p in self.paths], axis=0)


@dataclass
class _Bend:
    """The sharpest bend of the successful mean that turns towards the chord."""

    k: int  # its index in _S_GRID
    point: np.ndarray  # the mean's point there, shape (n,)
    normal: np.ndarray  # unit curvature direction (towards the inside of the bend)
    radius: float  # radius of curvature there


_VARIANTS = ("centred", "skewed")


def make_near_miss_task(rng: np.random.Generator, n: int = 2, *, variant: str | None = None,
                        n_successful: int | None = None, n_failed: int | None = None,
                        scale: float | None = None, seed: int = -1, gap: tuple[float, float] = (0.01, 0.03),
                        max_tries: int = 300) -> Task:
    """Every successful demo rounds a sharp bend close to a hidden box; the failed demos clip it.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of all randomness.
    n : {2, 3}
        Spatial dimension.
    variant : {"centred", "skewed"}, optional
        Where the apex of the route's bump lies: near the middle of the chord, or nearer one end
        (one steep side). Default: either, with equal probability.
    n_successful, n_failed : int, optional
        Numbers of demos (defaults uniform in 2..4 and 1..3).
    scale : float, optional
        Force the unit (see :func:`~tlfsd_torch.tasks.make_multimodal_task`).
    seed : int
        Recorded in :attr:`Task.seed`.
    gap : (float, float)
        Range (uniform) of the clearance between the box and the nearest successful demo, as
        fractions of ``|AB|``.
    max_tries : int
        Bound on resampling.

    Returns
    -------
    Task
        ``kind="near_miss"``; ``info["variant"]`` is ``"centred"`` or ``"skewed"``, ``info["gap"]``
        the gap, ``info["rejected"]`` counts the rejected attempts by reason. The construction is
        in this module's docstring.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    if variant is not None and variant not in _VARIANTS:
        raise InputError(f"variant must be 'centred', 'skewed' or None, got {variant!r}.")
    lo, hi = (float(g) for g in gap)
    if not 0.0 < lo <= hi:
        raise InputError(f"gap must be a range (lo, hi) with 0 < lo <= hi, got {gap!r}.")
    rejected: Counter[str] = Counter()
    for attempt in range(max_tries):
        var = _VARIANTS[int(rng.random() < 0.5)] if variant is None else variant
        ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
        nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
        task = _attempt(rng, n, var, ns, nf, (lo, hi), scale, seed, attempt, rejected)
        if task is not None:
            return task
    raise RuntimeError(f"make_near_miss_task: no valid task after {max_tries} tries (seed {seed}).")


def _attempt(rng: np.random.Generator, n: int, var: str, ns: int, nf: int, gap: tuple[float, float],
             scale: float | None, seed: int, attempt: int, rejected: Counter[str]) -> Task | None:
    """One try at a task (None when a step fails, with the reason counted in ``rejected``)."""
    route = _route(rng, n, var, ns)
    mean_path = route.mean_path
    bend = _bend(mean_path, route.d)
    if bend is None:
        rejected["no_bend"] += 1
        return None
    placed = _hazard_box(rng, route, mean_path, bend, gap, rejected)
    if placed is None:
        return None
    box, g = placed
    start = rng.normal(0.0, 0.01, n)
    goal = np.eye(n)[0] + rng.normal(0.0, 0.01, n)
    if box.signed_distance(start) < 0.04 or box.signed_distance(goal) < 0.04:
        rejected["ends_near_box"] += 1
        return None
    if not box.segment_intersects(start, goal)[0]:
        rejected["line_misses"] += 1
        return None
    fail = draw_all(range(nf), 20, lambda _: _failed_demo(rng, box, route, bend))
    if fail is None:
        rejected["failed_demos"] += 1
        return None
    canon = Task("near_miss", route.succ, fail, {0: start, -1: goal}, box, 1.0, seed)
    info = {
        "variant": var,
        "box_sides": (2 * box.half_extents).tolist(),
        "bend_phase": float(_S_GRID[bend.k]),
        "bend_radius": float(bend.radius),
        "gap": float(g),
        "successful_amplitude": float(route.amp),
        "noise": float(route.sigma),
    }
    bases = [mean_path] + [p(_S_GRID) for p in route.paths]
    return finalize_task(rng, canon, bases, info, attempt, scale, rejected)


def _route(rng: np.random.Generator, n: int, var: str, ns: int) -> _Route:
    """The bump direction and ``ns`` successful demos along the route, each with its own amplitude and pace."""
    A, B = np.zeros(n), np.eye(n)[0]
    d = perpendicular(rng, n)
    sigma = rng.uniform(0.004, 0.012)
    amp = rng.uniform(0.08, 0.18)
    c = rng.uniform(0.38, 0.62) if var == "centred" else rng.uniform(0.22, 0.38)
    if var == "skewed" and rng.random() < 0.5:
        c = 1.0 - c
    k = rng.uniform(25.0, 50.0)
    succ, paths = [], []
    for _ in range(ns):
        prm = {"shape": "arc", "c": float(c + rng.normal(0.0, 0.015)), "k": float(k * rng.uniform(0.93, 1.07))}
        ds = rotate_about_e1(d, rng.uniform(-0.15, 0.15)) if n == 3 else d
        a0, b0 = noisy_ends(rng, A, B)
        path = DemoPath(a0, b0, [(prm, amp * rng.uniform(0.94, 1.06) * ds)])
        succ.append(demo_from_path(rng, path, n, sigma))
        paths.append(path)
    return _Route(d, sigma, amp, succ, paths)


def _bend(mean_path: np.ndarray, d: np.ndarray) -> _Bend | None:
    """The sharpest bend of ``mean_path`` (shape ``(T, n)``) that turns towards the chord, or None.

    The curvature vector is taken with respect to arc length (central differences); bends whose
    curvature points along ``+d`` (the feet of the bump) are skipped, and so are the first and
    last 12 % of the phase.
    """
    X = mean_path
    h = np.gradient(X, axis=0)
    speed = np.linalg.norm(h, axis=1)
    kap = np.gradient(h / speed[:, None], axis=0) / speed[:, None]  # d tangent / d arc length
    mag = np.linalg.norm(kap, axis=1)
    T = len(X)
    ok = np.zeros(T, dtype=bool)
    ok[int(0.12 * (T - 1)):int(0.88 * (T - 1)) + 1] = True
    ok &= (kap @ d < 0.0) & (mag > 0.0)
    if not np.any(ok):
        return None
    k = int(np.argmax(np.where(ok, mag, -np.inf)))
    return _Bend(k, X[k], kap[k] / mag[k], float(1.0 / mag[k]))


def _hazard_box(rng: np.random.Generator, route: _Route, mean_path: np.ndarray, bend: _Bend,
                gap: tuple[float, float], rejected: Counter[str]) -> tuple[Box, float] | None:
    """The box on the inside of the bend, a gap ``g`` from the nearest successful demo (bisection); ``(box, g)``."""
    n = route.d.shape[0]
    half, R = _vertex_into_bend(rng, bend.normal, *random_box(rng, n, 0.08, 0.2))
    g = rng.uniform(*gap)

    def clearance(t: float) -> float:
        return clearance_many(Box(bend.point + t * bend.normal, half, R), route.succ)

    hi = Box(np.zeros(n), half, R).extent_along(bend.normal) + 0.3
    if clearance(hi) < g:
        rejected["gap"] += 1
        return None
    t = bisect_lowest(lambda t: clearance(t) >= g, 0.0, hi, 16)
    box = Box(bend.point + t * bend.normal, half, R)
    # the route passes the box at the bend, not elsewhere
    near = mean_path[int(np.argmin(box.signed_distance(mean_path)))]
    if np.linalg.norm(near - bend.point) > 0.08:
        rejected["not_at_bend"] += 1
        return None
    return box, g


def _vertex_into_bend(rng: np.random.Generator, normal: np.ndarray, half: np.ndarray,
                      R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(half, rotation)``: the box ``(half, R)`` turned (least rotation) so that a vertex points into the bend.

    The vertex direction most aligned with ``-normal`` is turned onto ``-normal`` tilted by a
    random angle of up to 0.3 rad (17 degrees).
    """
    n = normal.shape[0]
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    V = (signs * half) @ R.T
    j = int(np.argmax(V @ -normal / np.linalg.norm(V, axis=1)))
    a = V[j] / np.linalg.norm(V[j])
    e = rng.standard_normal(n)
    e -= (e @ normal) * normal
    tilt = rng.uniform(-0.3, 0.3)
    b = -np.cos(tilt) * normal + np.sin(tilt) * e / np.linalg.norm(e)
    W = np.outer(b, a) - np.outer(a, b)  # the rotation taking a to b in their plane (a @ b > 0 here)
    Q = np.eye(n) + W + (W @ W) / (1.0 + float(a @ b))
    return half, Q @ R


def _failed_demo(rng: np.random.Generator, box: Box, route: _Route, bend: _Bend) -> np.ndarray | None:
    """A successful demo's route moved towards the box until it enters it by 0.6-1.5 %, or None.

    With probability 0.7 the bend is cut by a narrow arc along its normal (too close at the hazard
    only), otherwise the whole bump is scaled down (a little too close throughout).
    """
    n = box.n
    base = route.paths[int(rng.integers(len(route.paths)))]
    depth = rng.uniform(0.006, 0.015)
    a0, b0 = noisy_ends(rng, np.zeros(n), np.eye(n)[0])
    local = rng.random() < 0.7
    cut = {"shape": "arc", "c": float(_S_GRID[bend.k] + rng.normal(0.0, 0.01)), "k": float(rng.uniform(20.0, 60.0))}

    def path(x: float) -> DemoPath:  # x: how far the route is moved towards the box
        if local:
            return DemoPath(a0, b0, base.bumps + [(cut, x * bend.normal)])
        return DemoPath(a0, b0, [(prm, (1.0 - x) * vec) for prm, vec in base.bumps])

    def deep_enough(x: float) -> bool:
        return coarse_clearance(box, path(x)(_S_GRID)) <= -depth

    # the first x of a coarse scan that is deep enough (further on, the route may pass beyond the box)
    xs = np.linspace(0.0, 0.6, 25)
    hit = next((i for i, x in enumerate(xs) if deep_enough(x)), None)
    if hit is None or hit == 0:
        return None
    x = bisect_lowest(deep_enough, xs[hit - 1], xs[hit], 10)
    D = demo_from_path(rng, path(x), n, route.sigma)
    return D if deep_penetration(box, D) else None
