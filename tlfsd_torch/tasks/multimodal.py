"""Family 1, ``"multimodal"``: a box straddles the chord A-B; successful demos go around it on two (or more) sides.

Canonical construction (``|AB| = 1``): box sides uniform in 10-30 % of ``|AB|``, random
orientation, centre at chord phase 0.3-0.7 with a perpendicular offset of up to half its
half-width (the chord always crosses it). Each successful demo is the chord plus an arc or a
plateau bump in a direction perpendicular to the chord, sized by bisection to clear the box by a
margin of 2-12 % of ``|AB|``; two of the directions are at least 100 degrees apart (opposite in
2-D), further demos go near one of them. Failed demos: a bump 0-85 % of the size needed, any
direction. The novel start is ``A`` displaced by 2-15 % of ``|AB|`` in a random direction (the
novel chord still crosses the box), the goal ``B`` by up to 4 %. Averaging the successful demos
in time gives a curve through the box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import Box
from .build import (
    amplitude_to_clear,
    coarse_clearance,
    deep_penetration,
    draw_all,
    draw_until,
    finalize_task,
    random_box,
)
from .demos import DemoPath, demo_from_path, noisy_ends, perpendicular, random_bump, rotate_about_e1
from .task import Task

__all__ = ["make_multimodal_task"]


@dataclass
class _Layout:
    """One attempt's obstacle and noise level (canonical frame)."""

    box: Box
    u: float  # chord phase of the box centre
    ext: float  # half width of the box along the chord
    sigma: float  # smooth-noise level of the demos


def make_multimodal_task(rng: np.random.Generator, n: int = 2, *, n_successful: int | None = None,
                         n_failed: int | None = None, scale: float | None = None, seed: int = -1,
                         max_tries: int = 200) -> Task:
    """A box straddling the chord A-B; successful demos go around it on two (or more) sides.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of all randomness (the task is a deterministic function of its state).
    n : {2, 3}
        Spatial dimension.
    n_successful : int, optional
        Number of successful demos (default: uniform in 2..4); at least 2.
    n_failed : int, optional
        Number of failed demos (default: uniform in 1..3).
    scale : float, optional
        Force the unit (chord length ``|AB|``); by default log-uniform in [1e-2, 1e3]. The random
        stream does not depend on it, so the same seed with another scale gives the same task
        scaled (about the world origin).
    seed : int
        Recorded in :attr:`Task.seed`.
    max_tries : int
        Bound on resampling until every sanity property holds.

    Returns
    -------
    Task
        ``kind="multimodal"``, in world coordinates; the construction is in this module's docstring.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    if n_successful is not None and n_successful < 2:
        raise InputError("a multimodal task needs at least 2 successful demos (one per side).")
    for attempt in range(max_tries):
        task = _attempt(rng, n, n_successful, n_failed, scale, seed, attempt)
        if task is not None:
            return task
    raise RuntimeError(f"make_multimodal_task: no valid task after {max_tries} tries (seed {seed}).")


def _attempt(rng: np.random.Generator, n: int, n_successful: int | None, n_failed: int | None,
             scale: float | None, seed: int, attempt: int) -> Task | None:
    """One try at a task (None when a step fails; the caller draws again)."""
    ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
    nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
    layout = _straddling_box(rng, n)
    if layout is None:
        return None
    sides = _sides(rng, n, ns)
    found = draw_all(sides, 10, lambda d: _successful_demo(rng, layout, d))
    if found is None:
        return None
    succ, bases = [D for D, _ in found], [b for _, b in found]
    fail = draw_all(range(nf), 20, lambda _: _failed_demo(rng, layout, sides))
    if fail is None:
        return None
    ends = draw_until(50, lambda: _novel_ends(rng, layout.box))
    if ends is None:
        return None
    start, goal, off, goff = ends
    canon = Task("multimodal", succ, fail, {0: start, -1: goal}, layout.box, 1.0, seed)
    info = {
        "box_sides": (2 * layout.box.half_extents).tolist(),
        "box_phase": float(layout.u),
        "noise": float(layout.sigma),
        "start_offset": float(np.linalg.norm(off)),
        "goal_offset": float(np.linalg.norm(goff)),
    }
    return finalize_task(rng, canon, bases, info, attempt, scale)


def _straddling_box(rng: np.random.Generator, n: int) -> _Layout | None:
    """A random box crossed by the chord A-B, both ends at least 0.1 from it; and the noise level."""
    e1 = np.eye(n)[0]
    half, R = random_box(rng, n)
    u = rng.uniform(0.3, 0.7)
    perp0 = perpendicular(rng, n)
    v = rng.uniform(-0.5, 0.5) * Box(np.zeros(n), half, R).extent_along(perp0)
    box = Box(u * e1 + v * perp0, half, R)
    A, B = np.zeros(n), e1.copy()
    if not box.segment_intersects(A, B)[0] or box.signed_distance(A) < 0.1 or box.signed_distance(B) < 0.1:
        return None
    return _Layout(box, u, box.extent_along(e1), rng.uniform(0.004, 0.012))


def _sides(rng: np.random.Generator, n: int, ns: int) -> list[np.ndarray]:
    """Directions of the ``ns`` successful demos: two at least 100 degrees apart, further ones near them."""
    d1 = perpendicular(rng, n)
    d2 = -d1 if n == 2 else rotate_about_e1(d1, rng.uniform(np.deg2rad(100), np.deg2rad(260)))
    sides = [d1, d2] + [
        rotate_about_e1(d1 if rng.random() < 0.5 else d2, rng.normal(0.0, 0.2)) for _ in range(ns - 2)
    ]
    rng.shuffle(sides)
    return sides


def _successful_demo(rng: np.random.Generator, layout: _Layout,
                     d: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A demo bumped along ``d`` that clears the box, and its noise-free path at 200 phases (or None)."""
    n, box = d.shape[0], layout.box
    a0, b0 = noisy_ends(rng, np.zeros(n), np.eye(n)[0])
    base = DemoPath(a0, b0, [])
    prm = random_bump(rng, layout.u + rng.normal(0.0, 0.05), layout.ext)
    margin = float(np.exp(rng.uniform(np.log(0.015), np.log(0.1))))
    amp = amplitude_to_clear(box, base, prm, d, margin)
    if amp is None:
        return None
    path = DemoPath(a0, b0, [(prm, amp * d)])
    D = demo_from_path(rng, path, n, layout.sigma)
    if coarse_clearance(box, D) > 0.25 * margin and not np.any(box.segment_intersects(D[:-1], D[1:])):
        return D, path(np.linspace(0.0, 1.0, 200))
    return None


def _failed_demo(rng: np.random.Generator, layout: _Layout, sides: list[np.ndarray]) -> np.ndarray | None:
    """A demo whose bump is too small to clear the box (0-85 % of the amplitude needed), or None."""
    n, box = sides[0].shape[0], layout.box
    a0, b0 = noisy_ends(rng, np.zeros(n), np.eye(n)[0])
    base = DemoPath(a0, b0, [])
    d = sides[int(rng.integers(len(sides)))] if rng.random() < 0.5 else perpendicular(rng, n)
    prm = random_bump(rng, layout.u + rng.normal(0.0, 0.05), layout.ext)
    need = amplitude_to_clear(box, base, prm, d, 0.0)
    need = 0.2 if need is None else need
    amp = rng.uniform(0.0, 0.85) * need
    D = demo_from_path(rng, DemoPath(a0, b0, [(prm, amp * d)]), n, layout.sigma)
    return D if deep_penetration(box, D) else None


def _novel_ends(rng: np.random.Generator, box: Box) -> tuple[np.ndarray, ...] | None:
    """``(start, goal, start offset, goal offset)``: the new chord still crosses the box, both ends clear of it."""
    n = box.n
    off = rng.standard_normal(n)
    off *= rng.uniform(0.02, 0.15) / np.linalg.norm(off)
    goff = rng.standard_normal(n)
    goff *= rng.uniform(0.0, 0.04) / np.linalg.norm(goff)
    start, goal = np.zeros(n) + off, np.eye(n)[0] + goff
    if box.segment_intersects(start, goal)[0] and box.signed_distance(start) > 0.08 \
            and box.signed_distance(goal) > 0.08:
        return start, goal, off, goff
    return None
