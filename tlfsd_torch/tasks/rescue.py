"""The clearance's task families: *rescue* tasks (the failed set must rescue a reproduction) and failed-only layouts.

Outside the core, like the rest of :mod:`tlfsd_torch.tasks`. Both families are built with NumPy
from a :class:`numpy.random.Generator` (float64, deterministic from a seed) in a canonical frame
(``A = 0``, ``B = e1``, ``|AB| = 1``), then mapped into a random world frame (unit log-uniform in
``[1e-2, 1e3]``, random rotation, translation up to 5 units). Demonstrations look like a
person's (:mod:`.demos`): own length 60-200, a random time warp, smooth and sensor noise.

Rescue tasks (:func:`make_rescue_task`, :class:`RescueTask`)
    ``d`` is a unit direction perpendicular to the chord (the *failed side*). The 2-4 successful
    demos run from near ``A`` (spread 0.4-2.5 %) to ``B`` with a mild bump away from ``d``
    (amplitude 0-20 %). The 1-3
    failed demos start deep on the failed side, at ``A + delta d`` (``delta`` 25-55 %), and run
    towards ``B``; the hidden box begins right after their start (a gap of 5-9 % along the
    chord), is 12-35 % long, reaches from above the failed demos down to a gap of 3-10 % above the
    successful ones (so a reproduction that goes back to the successful demos at once passes under
    it), and is tilted by up to 15 degrees. The novel start lies among the failed demos' starts
    (within about 1 %); the goal is near ``B``. The successful demos never come within 3 % of
    the box (3 % is checked). With probability ``follower_clip_prob`` the generator requires a *slow follower* to
    clip the box: the successful mean moved onto the new start and goal with an offset that decays
    as ``exp(-s / 0.07)`` along the phase ``s`` (about what ``smoothness=0.01`` does).
    A *witness* (the successful mean or one successful path moved onto the new start and goal with
    a fast decay, ``exp(-s / ell)`` with ``ell`` 0.012-0.02) passes :meth:`RescueTask.is_good`,
    so every task can be solved.

    The envelope (:meth:`RescueTask.demo_excursion`): the largest distance of any demonstrated point
    (successful and failed demos, their starts included) from the task's chord ``[start, goal]``,
    i.e. :func:`~tlfsd_torch.tasks.chord_excursion` of ``[start, every demo point, goal]``. A
    reproduction ``X`` is inside when its own chord excursion is at most ``1.3`` times that (the
    same measure as :meth:`Task.within_envelope`, with the failed demos and starts counted: the
    successful demos alone start far from the new start, so their own excursion says nothing here).

Failed-only layouts (:func:`make_failed_only_layout`, :class:`FailedOnlyLayout`)
    One failed demo from ``A`` to ``B`` (one bump of 10-35 %, with probability 1/2 a second,
    opposite one: an S) through a hidden box (sides 10-30 %, random orientation) centred between
    the demo and the chord at phase 0.25-0.75. The constraints are the demo's own start and end (as
    in the paper's Fig. 5). The label of a reproduction (:meth:`FailedOnlyLayout.label`) is
    "clear of the box grown by ``margin``" (0.5-3 % of ``|AB|``; segments checked exactly); a
    reproduction is bounded (:meth:`FailedOnlyLayout.is_bounded`) when no point is farther from the
    segment ``[start, goal]`` than half its length. A bounded witness that clears the grown box
    exists for every layout.

>>> task = make_rescue_task(np.random.default_rng(0), 2, seed=0)
>>> task.is_good(task.witness)
True
>>> lay = make_failed_only_layout(np.random.default_rng(0), 2, seed=0)
>>> lay.label(lay.witness), lay.is_bounded(lay.witness), lay.label(lay.failed[0])
(True, True, False)
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..errors import InputError
from ..geometry import Box, random_rotation
from .build import amplitude_to_clear, check_task, clearance_many, deep_penetration, draw_all, to_world_frame
from .demos import DemoPath, demo_from_path, noisy_ends, perpendicular, random_bump, rotate_about_e1
from .task import Task, as_points, chord_excursion

__all__ = [
    "RescueTask",
    "FailedOnlyLayout",
    "make_rescue_task",
    "make_rescue_suite",
    "make_failed_only_layout",
    "make_failed_only_suite",
    "decay_blend",
    "segment_deviation",
    "FOLLOWER_DECAY",
]

_S = np.linspace(0.0, 1.0, 400)  # phases of the noise-free paths
FOLLOWER_DECAY = 0.07  # phase decay length of the "slow follower" (about smoothness 0.01)
_WITNESS_DECAYS = (0.016, 0.012, 0.02)  # phase decay lengths tried for a witness (about smoothness 5e-4)


def decay_blend(X: np.ndarray, start: np.ndarray, goal: np.ndarray, ell: float) -> np.ndarray:
    """Move the ends of ``X`` (shape ``(T, n)``) onto ``start`` / ``goal`` with offsets decaying as ``exp(-s / ell)``.

    ``s`` is the phase ``linspace(0, 1, T)``; the start offset decays from the start, the goal
    offset from the goal (each shifted so that it vanishes at the other end). Returns ``(T, n)``.
    """
    s = np.linspace(0.0, 1.0, X.shape[0])
    e = math.exp(-1.0 / ell)
    w0 = (np.exp(-s / ell) - e) / (1.0 - e)
    w1 = (np.exp(-(1.0 - s) / ell) - e) / (1.0 - e)
    return X + w0[:, None] * (start - X[0]) + w1[:, None] * (goal - X[-1])


def segment_deviation(X: Any, a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of the points of ``X`` (shape ``(T, n)``) from the segment ``[a, b]`` (same units)."""
    X = np.asarray(X, dtype=np.float64)
    return chord_excursion(np.vstack([a[None], X, b[None]]))


@dataclass
class RescueTask(Task):
    """A rescue task (module docstring): a :class:`~tlfsd_torch.tasks.Task` with ``kind="rescue"``.

    Everything of :class:`Task` applies (``successful``, ``failed``: lists of ``(T_i, n)`` arrays in
    the task's units; ``constraints`` ``{0: start, -1: goal}``; the hidden ``obstacle``;
    :meth:`evaluate` gives ``clear`` / ``within`` / ``constraints_met`` / ``good``), except that
    the envelope counts every demo and start (:meth:`demo_excursion`).
    """

    def demo_excursion(self) -> float:
        """The demonstrated envelope: largest distance of a demo point from the chord ``[start, goal]`` (task units)."""
        pts = [np.asarray(D, dtype=np.float64) for D in self.successful + self.failed]
        return chord_excursion(np.vstack([self.start[None], *pts, self.goal[None]]))

    def transformed(self, scale: float, rotation: np.ndarray, translation: np.ndarray) -> RescueTask:
        """The same task mapped by ``p -> translation + scale * rotation @ p`` (scale > 0)."""
        t = super().transformed(scale, rotation, translation)
        return RescueTask(**{f.name: getattr(t, f.name) for f in fields(t)})


@dataclass
class _Frame:
    """The canonical frame of a rescue attempt: chord ``e1``, failed side ``d``, third axis ``e3`` (3-D)."""

    d: np.ndarray
    axes: np.ndarray  # (n, n): columns e1, d (, e3)

    @classmethod
    def draw(cls, rng: np.random.Generator, n: int) -> _Frame:
        d = perpendicular(rng, n)
        cols = [np.eye(n)[0], d] + ([np.cross(np.eye(3)[0], d)] if n == 3 else [])
        return cls(d, np.stack(cols, 1))

    def coords(self, X: np.ndarray) -> np.ndarray:
        """Frame coordinates ``(u, v[, w])`` of points ``X (T, n)``."""
        return X @ self.axes


def make_rescue_task(rng: np.random.Generator, n: int = 2, *, n_successful: int | None = None,
                     n_failed: int | None = None, scale: float | None = None, seed: int = -1,
                     follower_clip_prob: float = 0.9, max_tries: int = 300) -> RescueTask:
    """A rescue task (module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of all randomness.
    n : {2, 3}
        Spatial dimension.
    n_successful, n_failed : int, optional
        Numbers of demos (defaults uniform in 2..4 and 1..3).
    scale : float, optional
        Force the unit (``|AB|``); by default log-uniform in ``[1e-2, 1e3]``.
    seed : int
        Recorded in ``task.seed``.
    follower_clip_prob : float
        Probability that the slow follower (:data:`FOLLOWER_DECAY`) is required to clip the box.
    max_tries : int
        Bound on resampling.

    Returns
    -------
    RescueTask
        ``info`` holds ``delta`` (start depth), ``gap_start`` (start-to-box gap along the chord),
        ``gap_successful``, ``box_length``, ``follower_clips``, ``witness_fade``, ``attempts`` and
        ``rejected`` (counts by reason); all lengths relative to ``|AB|``.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    rejected: Counter[str] = Counter()
    for attempt in range(max_tries):
        ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
        nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
        need_clip = rng.random() < follower_clip_prob
        task = _rescue_attempt(rng, n, ns, nf, need_clip, rejected)
        if task is None:
            continue
        task.seed = seed
        task.info.update({"attempts": attempt + 1, "rejected": dict(rejected)})
        world = to_world_frame(rng, task, scale, translation_spread=5.0)
        if check_task(world):
            return world
        rejected["world_check"] += 1
    raise RuntimeError(f"make_rescue_task: no valid task after {max_tries} tries (seed {seed}).")


def _rescue_demos(rng: np.random.Generator, fr: _Frame, ns: int, sigma: float
                  ) -> tuple[list[np.ndarray], list[DemoPath]]:
    """``ns`` successful demos ``A -> B`` with a mild bump away from the failed side, and their paths."""
    n = fr.d.shape[0]
    A, B = np.zeros(n), np.eye(n)[0]
    amp = rng.uniform(0.0, 0.2)
    peak = rng.uniform(0.3, 0.7)
    spread = rng.uniform(0.004, 0.025)  # of the successful starts around A
    succ, paths = [], []
    for _ in range(ns):
        ds = rotate_about_e1(-fr.d, rng.uniform(-0.8, 0.8)) if n == 3 else -fr.d
        prm = random_bump(rng, peak + rng.normal(0.0, 0.06), rng.uniform(0.05, 0.2))
        a0, b0 = noisy_ends(rng, A, B, spread)
        path = DemoPath(a0, b0, [(prm, amp * rng.uniform(0.85, 1.15) * ds)])
        succ.append(demo_from_path(rng, path, n, sigma))
        paths.append(path)
    return succ, paths


def _rescue_box(rng: np.random.Generator, fr: _Frame, fpath: DemoPath, spaths: list[DemoPath], start: np.ndarray,
                delta: float, sigma: float) -> tuple[Box, dict[str, float]] | None:
    """The hidden box right after the start, from above the failed path down to just above the successful demos.

    In frame coordinates ``(u, v[, w])``: the box's lowest ``u`` is ``start_u + g0`` (``g0`` 5-9 %),
    its length 12-35 %, its lowest ``v`` the larger of ``ratio * delta`` (``ratio`` 10-25 %) and the
    successful demos' highest ``v`` there plus a gap of 2-5 %; its top 3-15 % above the failed
    path; tilted by up to 12 degrees in the ``(u, v)`` plane (the near face leaning back, away from
    a reproduction that returns to the successful demos), then shifted back onto those bounds.
    """
    n = fr.d.shape[0]
    g0, length, ratio, g_s = rng.uniform(0.05, 0.09), rng.uniform(0.12, 0.35), rng.uniform(0.1, 0.25), rng.uniform(
        0.02, 0.05)
    u0 = float(fr.coords(start[None])[0, 0]) + g0
    u1 = u0 + length
    fc = fr.coords(fpath(_S))
    in_f = (fc[:, 0] >= u0) & (fc[:, 0] <= u1)
    sc = np.concatenate([fr.coords(p(_S)) for p in spaths])
    in_s = (sc[:, 0] >= u0 - 0.05) & (sc[:, 0] <= u1 + 0.05)
    if u1 > 0.8 or not in_f.any() or not in_s.any():
        return None
    v_bottom = max(ratio * delta, float(sc[in_s, 1].max()) + 3.0 * sigma + g_s)
    v_top = float(fc[in_f, 1].max()) + rng.uniform(0.03, 0.15)
    if v_top - v_bottom < 0.08:
        return None
    w = [float(fc[in_f, 2].mean()), rng.uniform(0.05, 0.15)] if n == 3 else []
    lo = np.array([u0, v_bottom] + ([w[0] - w[1]] if w else []))
    hi = np.array([u1, v_top] + ([w[0] + w[1]] if w else []))
    th = rng.uniform(0.0, 0.2)  # the near face leans back: its top corner is the nearest
    tilt = np.eye(n)
    tilt[:2, :2] = [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]
    half = 0.5 * (hi - lo)
    corners = (np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T * half) @ tilt.T
    c = 0.5 * (lo + hi)
    c[:2] += lo[:2] - (c[:2] + corners[:, :2].min(0))
    box = Box(fr.axes @ c, half, fr.axes @ tilt)
    return box, {"gap_start": g0, "box_length": length, "bottom_ratio": float(v_bottom / delta),
                 "gap_successful": g_s, "tilt_rad": th}


def _rescue_failed(rng: np.random.Generator, fr: _Frame, nf: int, sigma: float
                   ) -> tuple[np.ndarray, float, DemoPath, list[DemoPath]]:
    """The failed start deep on the failed side, and ``nf`` straight-ish failed paths from near it to ``B``."""
    n = fr.d.shape[0]
    delta = rng.uniform(0.25, 0.55)
    df = rotate_about_e1(fr.d, rng.uniform(-0.3, 0.3)) if n == 3 else fr.d
    fstart = delta * df + rng.uniform(-0.02, 0.02) * np.eye(n)[0]
    paths = []
    for _ in range(nf):
        a0, b0 = noisy_ends(rng, fstart, np.eye(n)[0], 0.012)
        prm = random_bump(rng, rng.uniform(0.3, 0.6), rng.uniform(0.05, 0.2))
        paths.append(DemoPath(a0, b0, [(prm, rng.uniform(-0.04, 0.06) * fr.d)]))
    mean = DemoPath(fstart, np.eye(n)[0], [])
    return fstart, delta, mean, paths


def _rescue_attempt(rng: np.random.Generator, n: int, ns: int, nf: int, need_clip: bool,
                    rejected: Counter[str]) -> RescueTask | None:
    """One try at a rescue task in the canonical frame (None when a step fails, the reason counted)."""
    fr = _Frame.draw(rng, n)
    sigma = rng.uniform(0.004, 0.012)
    succ, spaths = _rescue_demos(rng, fr, ns, sigma)
    fstart, delta, fmean, fpaths = _rescue_failed(rng, fr, nf, sigma)
    start = fstart + rng.normal(0.0, 0.01, n)
    goal = np.eye(n)[0] + rng.normal(0.0, 0.01, n)
    placed = _rescue_box(rng, fr, fmean, spaths, start, delta, sigma)
    if placed is None:
        rejected["box"] += 1
        return None
    box, info = placed

    def failed_demo(p: DemoPath) -> np.ndarray | None:
        D = demo_from_path(rng, p, n, sigma)
        return D if deep_penetration(box, D) else None

    fail = draw_all(fpaths, 10, failed_demo)
    if fail is None or clearance_many(box, succ) < 0.03:
        rejected["demos"] += 1
        return None
    if box.signed_distance(start) < 0.015 or box.signed_distance(goal) < 0.05:
        rejected["ends_near_box"] += 1
        return None
    task = RescueTask("rescue", succ, fail, {0: start, -1: goal}, box, 1.0)
    smean = np.mean([p(_S) for p in spaths], axis=0)
    clips = not task.is_clear(decay_blend(smean, start, goal, FOLLOWER_DECAY))
    if need_clip and not clips:
        rejected["follower_misses"] += 1
        return None
    W, fade = _rescue_witness(task, [smean] + [p(_S) for p in spaths])
    if W is None or not check_task(task):
        rejected["witness"] += 1
        return None
    task.witness = W
    task.info = {**info, "delta": float(delta), "noise": float(sigma), "follower_clips": bool(clips),
                 "witness_fade": fade}
    return task


def _rescue_witness(task: RescueTask, bases: list[np.ndarray]) -> tuple[np.ndarray | None, float]:
    """A base path moved onto the constraints with a fast decay that passes ``is_good`` (``(None, nan)`` if none)."""
    env = task.demo_excursion()
    for r in _WITNESS_DECAYS:
        for B in bases:
            W = decay_blend(B, task.start, task.goal, r)
            if task.clearance(W) > 1e-3 and task.is_clear(W) and task.excursion(W) <= 1.3 * env * (1 - 1e-6):
                W[0], W[-1] = task.start, task.goal
                return W, r
    return None, float("nan")


def make_rescue_suite(n_tasks: int, seed: int = 0, dims: tuple[int, ...] = (2, 3), **kwargs: Any) -> list[RescueTask]:
    """``n_tasks`` rescue tasks, dimensions cycling through ``dims``; task ``i`` has its own seed.

    ``make_rescue_task(np.random.default_rng(t.seed), t.n, seed=t.seed)`` rebuilds task ``t``.
    ``kwargs`` go to :func:`make_rescue_task`.
    """
    seeds = np.random.default_rng([int(seed), 13]).integers(0, 2**31 - 1, size=n_tasks)
    return [make_rescue_task(np.random.default_rng(int(s)), dims[i % len(dims)], seed=int(s), **kwargs)
            for i, s in enumerate(seeds)]


# --------------------------------------------------------------------------------------------------
# Failed-only layouts
# --------------------------------------------------------------------------------------------------


@dataclass
class FailedOnlyLayout:
    """One failed demo through a hidden box, for failed-only learning (module docstring).

    Parameters
    ----------
    failed : list of ndarray, each shape (T_i, n)
        The one failed demonstration (a list, as :meth:`TLFSD.fit` takes it), task units.
    constraints : dict of int to ndarray, shape (n,)
        ``{0: start, -1: goal}``: the failed demo's own start and end.
    obstacle : Box
        The hidden box (never shown to a method).
    margin : float
        The label's margin (task units): a reproduction succeeds when it clears ``obstacle`` grown
        by ``margin`` on every side.
    scale : float
        ``|AB|`` of the canonical construction (task units).
    seed : int
    info : dict
    witness : ndarray, shape (T, n), optional
        A bounded reproduction that the label accepts.
    """

    failed: list[np.ndarray]
    constraints: dict[int, np.ndarray]
    obstacle: Box
    margin: float
    scale: float
    seed: int = -1
    info: dict[str, Any] = field(default_factory=dict)
    witness: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Spatial dimension."""
        return self.obstacle.n

    @property
    def label_box(self) -> Box:
        """The obstacle grown by :attr:`margin` on every side (what the label tests against)."""
        o = self.obstacle
        return Box(o.center, o.half_extents + self.margin, o.rotation)

    @property
    def chord_length(self) -> float:
        """``|goal - start|`` (task units)."""
        return float(np.linalg.norm(self.constraints[-1] - self.constraints[0]))

    def clearance(self, X: Any) -> float:
        """Clearance of the polyline ``X`` (shape ``(T, n)``) from :attr:`label_box` (task units; > 0: clear)."""
        return self.label_box.polyline_clearance(as_points(X, self.n, "trajectory"))

    def label(self, X: Any) -> bool:
        """The labeller: True when no point of ``X`` is in :attr:`label_box` and no segment crosses it."""
        return self._label_and_clearance(X)[0]

    def _label_and_clearance(self, X: Any) -> tuple[bool, float]:
        # the exact slab test guards grazing crossings that the clearance's grid search could miss
        P = as_points(X.detach().cpu().numpy() if hasattr(X, "detach") else X, self.n, "trajectory")
        box = self.label_box
        clearance = box.polyline_clearance(P)
        return bool(not np.any(box.segment_intersects(P[:-1], P[1:])) and clearance > 0.0), float(clearance)

    def deviation_ratio(self, X: Any) -> float:
        """Largest distance of ``X`` from the segment ``[start, goal]``, relative to its length."""
        P = as_points(X, self.n, "trajectory")
        return segment_deviation(P, self.constraints[0], self.constraints[-1]) / self.chord_length

    def is_bounded(self, X: Any) -> bool:
        """True when no point of ``X`` is farther from ``[start, goal]`` than half its length."""
        return self.deviation_ratio(X) <= 0.5

    def constraint_error(self, X: Any) -> float:
        """Largest distance between ``X[i]`` and ``constraints[i]`` (task units)."""
        P = as_points(X, self.n, "trajectory")
        return max(float(np.linalg.norm(P[i] - c)) for i, c in self.constraints.items())

    def evaluate(self, X: Any, tol: float = 1e-6) -> dict[str, Any]:
        """``clear`` (the label), ``bounded``, ``constraints_met`` (to ``tol * scale``), ``good`` (all three),
        ``clearance`` and ``deviation_ratio`` (relative to the scale / chord), ``constraint_error`` (relative)."""
        P = as_points(X.detach().cpu().numpy() if hasattr(X, "detach") else X, self.n, "trajectory")
        (clear, clearance), dev = self._label_and_clearance(P), self.deviation_ratio(P)
        cerr = self.constraint_error(P) / self.scale
        return {"clear": bool(clear), "bounded": bool(dev <= 0.5), "constraints_met": bool(cerr <= tol),
                "good": bool(clear and dev <= 0.5 and cerr <= tol), "clearance": clearance / self.scale,
                "deviation_ratio": float(dev), "constraint_error": float(cerr)}

    def transformed(self, scale: float, rotation: np.ndarray, translation: np.ndarray) -> FailedOnlyLayout:
        """The same layout mapped by ``p -> translation + scale * rotation @ p`` (scale > 0)."""

        def tf(X: np.ndarray) -> np.ndarray:
            return translation + scale * (np.asarray(X) @ rotation.T)

        return FailedOnlyLayout([tf(D) for D in self.failed], {k: tf(v) for k, v in self.constraints.items()},
                                self.obstacle.transformed(scale, rotation, translation), self.margin * scale,
                                self.scale * scale, self.seed, dict(self.info),
                                None if self.witness is None else tf(self.witness))


def _failed_only_path(rng: np.random.Generator, n: int) -> tuple[DemoPath, np.ndarray]:
    """The failed demo's noise-free path ``A -> B`` (one bump, or an S), and its main bump direction."""
    A, B = np.zeros(n), np.eye(n)[0]
    p = perpendicular(rng, n)
    a0, b0 = noisy_ends(rng, A, B, 0.004)
    c1 = rng.uniform(0.3, 0.7)
    bumps = [({"shape": "arc", "c": c1, "k": float(rng.uniform(2.5, 6.0))}, rng.uniform(0.1, 0.35) * p)]
    if rng.random() < 0.5:
        c2 = float(np.clip(c1 + rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.4), 0.15, 0.85))
        q = rotate_about_e1(p, rng.uniform(2.6, 3.7)) if n == 3 else -p
        bumps.append(({"shape": "arc", "c": c2, "k": float(rng.uniform(3.0, 7.0))}, rng.uniform(0.05, 0.25) * q))
    return DemoPath(a0, b0, bumps), p


def _failed_only_witness(box: Box, start: np.ndarray, goal: np.ndarray, u: float, p: np.ndarray) -> np.ndarray | None:
    """A bounded bump path ``start -> goal`` that clears ``box`` by 1 %, or None (canonical frame)."""
    n = start.shape[0]
    dirs = [p, -p] + ([np.cross(np.eye(3)[0], p), -np.cross(np.eye(3)[0], p)] if n == 3 else [])
    base = DemoPath(start, goal, [])
    best = None
    for k in (3.0, 5.0):
        prm = {"shape": "arc", "c": float(np.clip(u, 0.15, 0.85)), "k": k}
        for v in dirs:
            a = amplitude_to_clear(box, base, prm, v, 0.01, a_max=0.45)
            if a is None:
                continue
            W = DemoPath(start, goal, [(prm, a * v)])(_S)
            dev = segment_deviation(W, start, goal) / float(np.linalg.norm(goal - start))
            if dev < 0.5 * (1 - 1e-3) and (best is None or dev < best[0]):
                best = (dev, W)
    return None if best is None else best[1]


def _failed_only_attempt(rng: np.random.Generator, n: int) -> tuple[FailedOnlyLayout | None, str]:
    """One try at a layout in the canonical frame: ``(layout, "")`` or ``(None, reason)``."""
    path, p = _failed_only_path(rng, n)
    sigma = rng.uniform(0.003, 0.008)
    D = demo_from_path(rng, path, n, sigma)
    u = rng.uniform(0.25, 0.75)
    on = path(np.array([u]))[0]
    chord = np.array([on[0]] + [0.0] * (n - 1))
    half = 0.5 * rng.uniform(0.1, 0.3, size=n)
    center = on + rng.uniform(0.0, 0.8) * (chord - on) + rng.normal(0.0, 0.01, n)
    box = Box(center, half, random_rotation(rng, n))
    margin = rng.uniform(0.005, 0.03)
    lay = FailedOnlyLayout([D], {0: D[0].copy(), -1: D[-1].copy()}, box, float(margin), 1.0)
    if not deep_penetration(lay.label_box, D) or not deep_penetration(box, D):
        return None, "no_penetration"
    if np.any(lay.label_box.signed_distance(np.stack([D[0], D[-1]])) < 0.05):
        return None, "ends_near_box"
    W = _failed_only_witness(lay.label_box, D[0], D[-1], u, p)
    if W is None:
        return None, "no_witness"
    W[0], W[-1] = D[0], D[-1]
    lay.witness = W
    line = np.linspace(D[0], D[-1], 100)
    lay.info = {"box_phase": float(u), "margin": float(margin), "noise": float(sigma),
                "line_hits": not lay.label(line), "s_shape": len(path.bumps) == 2,
                "failed_deviation": lay.deviation_ratio(D)}
    return lay, ""


def make_failed_only_layout(rng: np.random.Generator, n: int = 2, *, scale: float | None = None, seed: int = -1,
                            max_tries: int = 300) -> FailedOnlyLayout:
    """A failed-only layout (module docstring): one failed demo through a hidden box.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : {2, 3}
    scale : float, optional
        Force the unit; by default log-uniform in ``[1e-2, 1e3]``.
    seed : int
        Recorded in ``layout.seed``.
    max_tries : int

    Returns
    -------
    FailedOnlyLayout
        ``info``: ``box_phase``, ``margin`` (relative), ``line_hits`` (the straight line fails the
        label), ``s_shape``, ``failed_deviation``, ``attempts``, ``rejected``.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    rejected: Counter[str] = Counter()
    for attempt in range(max_tries):
        lay, why = _failed_only_attempt(rng, n)
        if lay is None:
            rejected[why] += 1
            continue
        lay.seed = seed
        lay.info.update({"attempts": attempt + 1, "rejected": dict(rejected)})
        s = math.exp(rng.uniform(math.log(1e-2), math.log(1e3))) if scale is None else float(scale)
        if scale is not None:
            rng.uniform()  # same stream with and without a forced scale
        world = lay.transformed(s, random_rotation(rng, n), s * rng.uniform(-5.0, 5.0, size=n))
        if world.label(world.witness) and not world.label(world.failed[0]) and world.is_bounded(world.witness):
            return world
        rejected["world_check"] += 1
    raise RuntimeError(f"make_failed_only_layout: no valid layout after {max_tries} tries (seed {seed}).")


def make_failed_only_suite(n_layouts: int, seed: int = 0, dims: tuple[int, ...] = (2, 3),
                           **kwargs: Any) -> list[FailedOnlyLayout]:
    """``n_layouts`` failed-only layouts, dimensions cycling through ``dims``; each has its own seed."""
    seeds = np.random.default_rng([int(seed), 14]).integers(0, 2**31 - 1, size=n_layouts)
    return [make_failed_only_layout(np.random.default_rng(int(s)), dims[i % len(dims)], seed=int(s), **kwargs)
            for i, s in enumerate(seeds)]
