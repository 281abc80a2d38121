"""Construction steps shared by the task generators (canonical frame: ``A = 0``, ``B = e1``, ``|AB| = 1``).

Clearance tests against the hidden box (:func:`coarse_clearance`: 8 grid rounds, enough to
compare against margins of ``1e-3 |AB|``), the bisection that sizes a bump to clear the box
(:func:`amplitude_to_clear`), the search for a *witness* reproduction (:func:`find_witness`), the
sanity check every task passes (:func:`check_task`), the map into a random world frame
(:func:`to_world_frame`) and the last step of every generator (:func:`finalize_task`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import numpy as np

from ..geometry import Box, random_rotation
from .demos import DemoPath, blend
from .task import Task

__all__ = [
    "coarse_clearance",
    "clearance_many",
    "penetrates",
    "deep_penetration",
    "amplitude_to_clear",
    "bisect_lowest",
    "random_box",
    "find_witness",
    "to_world_frame",
    "check_task",
    "finalize_task",
    "draw_until",
    "draw_all",
    "WITNESS_FADES",
]

T_ = TypeVar("T_")
I_ = TypeVar("I_")

S_FINE = np.linspace(0.0, 1.0, 161)  # phases at which a candidate path is checked against the box
WITNESS_FADES = (1.0, 0.6, 0.4, 0.25, 0.15)  # blend fractions tried for a witness, widest first


def coarse_clearance(box: Box, X: np.ndarray) -> float:
    """Clearance of the polyline ``X`` (shape ``(T, n)``) from ``box``, 8 grid rounds."""
    return box.polyline_clearance(X, rounds=8)


def clearance_many(box: Box, polylines: list[np.ndarray]) -> float:
    """The smallest :func:`coarse_clearance` over several polylines (their segments searched together)."""
    P0 = np.concatenate([X[:-1] for X in polylines])
    P1 = np.concatenate([X[1:] for X in polylines])
    return box.segments_clearance(P0, P1, rounds=8)


def penetrates(box: Box, X: np.ndarray) -> bool:
    """True when a segment of ``X`` crosses the box and its clearance is negative."""
    return bool(np.any(box.segment_intersects(X[:-1], X[1:]))) and coarse_clearance(box, X) < 0.0


def deep_penetration(box: Box, X: np.ndarray) -> bool:
    """What a failed demo must do: :func:`penetrates` by more than ``0.005 |AB|``."""
    return penetrates(box, X) and coarse_clearance(box, X) < -0.005


def draw_until(tries: int, draw: Callable[[], T_ | None]) -> T_ | None:
    """The first result of ``draw()`` that is not None, in at most ``tries`` calls (None if none)."""
    for _ in range(tries):
        out = draw()
        if out is not None:
            return out
    return None


def draw_all(items: Iterable[I_], tries: int, draw: Callable[[I_], T_ | None]) -> list[T_] | None:
    """``draw(item)`` until it is not None (at most ``tries`` calls) for every item, in order.

    Stops at the first item that gets no result in ``tries`` calls and returns None (no further
    draws are made, so the random stream is left where the failure happened).
    """
    out = []
    for item in items:
        got = draw_until(tries, lambda item=item: draw(item))
        if got is None:
            return None
        out.append(got)
    return out


def amplitude_to_clear(box: Box, base: DemoPath, prm: dict[str, Any], direction: np.ndarray, margin: float,
                       a_max: float = 0.9) -> float | None:
    """Smallest bump amplitude (bisection) for which ``base + a * b(s) * direction`` clears by margin.

    Returns None when even ``a_max`` does not clear the box.
    """

    def clr(a: float) -> float:
        p = DemoPath(base.p0, base.p1, base.bumps + [(prm, a * direction)])
        return coarse_clearance(box, p(S_FINE))

    hi = max(box.extent_along(direction) + float(box.center @ direction), 0.02) + margin
    while clr(hi) < margin:
        hi *= 1.5
        if hi > a_max:
            return None
    if clr(0.0) >= margin:
        return 0.0
    return bisect_lowest(lambda a: clr(a) >= margin, 0.0, hi, 12)


def bisect_lowest(ok: Callable[[float], bool], lo: float, hi: float, steps: int) -> float:
    """Bisection for the smallest ``x`` in ``[lo, hi]`` with ``ok(x)`` (``ok(hi)`` holds): the final ``hi``."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def random_box(rng: np.random.Generator, n: int, lo: float = 0.1, hi: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Half extents (full sides uniform in [lo, hi] of |AB|) and a random rotation."""
    half = 0.5 * rng.uniform(lo, hi, size=n)
    return half, random_rotation(rng, n)


def find_witness(task: Task, bases: list[np.ndarray], strict: float = 1e-6) -> tuple[np.ndarray | None, float]:
    """A blend of one of ``bases`` onto the task's constraints that passes is_good (canonical frame).

    Returns
    -------
    (ndarray (T, n) or None, float)
        The witness and the blend fraction that gave it (``(None, nan)`` when none passes).
    """
    start, goal = task.constraints[0], task.constraints[-1]
    env = task.demo_excursion()
    for r in WITNESS_FADES:
        for B in bases:
            W = blend(B, start, goal, r)
            if (task.clearance(W) > 1e-4 and task.is_clear(W)
                    and task.excursion(W) <= 1.3 * env * (1.0 - strict)):
                W[0], W[-1] = start, goal
                return W, r
    return None, float("nan")


def to_world_frame(rng: np.random.Generator, canon: Task, scale: float | None, translation_spread: float) -> Task:
    """Map a canonical task (|AB| = 1, A at the origin, AB along e1) into a random world frame.

    The unit is log-uniform in ``[1e-2, 1e3]`` unless ``scale`` is given (the draw is made either
    way, so the random stream does not depend on ``scale``).
    """
    n = canon.n
    log_scale = rng.uniform(math.log(1e-2), math.log(1e3))
    s = math.exp(log_scale) if scale is None else float(scale)
    Q = random_rotation(rng, n)
    t = s * rng.uniform(-translation_spread, translation_spread, size=n)
    world = canon.transformed(s, Q, t)
    world.scale = s
    world.info["rotation"] = Q
    world.info["translation"] = t
    return world


def check_task(task: Task) -> bool:
    """Successful demos clear, failed ones penetrating, start and goal outside, witness good."""
    if not all(task.is_clear(D) for D in task.successful):
        return False
    if not all(penetrates(task.obstacle, np.asarray(D)) for D in task.failed):
        return False
    sd = task.obstacle.signed_distance(np.stack([task.start, task.goal]))
    if np.any(sd <= 0.0):
        return False
    return task.witness is None or task.is_good(task.witness)


def finalize_task(rng: np.random.Generator, canon: Task, bases: list[np.ndarray], info: dict[str, Any],
                  attempt: int, scale: float | None, rejected: Counter[str] | None = None) -> Task | None:
    """The last step of a generator: witness, checks, ``info``, world frame.

    Parameters
    ----------
    rng : numpy.random.Generator
    canon : Task
        The candidate task in the canonical frame (modified: witness and info are set).
    bases : list of ndarray, each (T, n)
        Noise-free paths a witness may be blended from (see :func:`find_witness`).
    info : dict
        Generation parameters; ``witness_fade``, ``attempts`` (``attempt + 1``) and, where
        ``rejected`` is given, ``rejected`` (a snapshot of the counts) are added after them.
    attempt : int
        Index of the current attempt.
    scale : float, optional
        See :func:`to_world_frame`.
    rejected : Counter, optional
        Rejection counts, incremented here for ``"no_witness"`` and ``"check"``.

    Returns
    -------
    Task or None
        The task in its world frame, or None when the candidate is rejected.
    """
    reasons: Counter[str] = Counter() if rejected is None else rejected
    W, fade = find_witness(canon, bases)
    if W is None:
        reasons["no_witness"] += 1
        return None
    canon.witness = W
    if not check_task(canon):
        reasons["check"] += 1
        return None
    canon.info.update(info)
    canon.info.update({"witness_fade": fade, "attempts": attempt + 1})
    if rejected is not None:
        canon.info["rejected"] = dict(rejected)
    world = to_world_frame(rng, canon, scale, translation_spread=5.0)
    return world if check_task(world) else None
