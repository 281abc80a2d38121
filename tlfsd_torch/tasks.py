"""Synthetic labelled-demonstration tasks with a hidden obstacle, and their success test.

Two families of tasks, both generated with NumPy from a :class:`numpy.random.Generator` (float64,
fully deterministic from a seed), in 2-D or 3-D, in any unit (the start-goal chord ``|AB|`` is
the task's :attr:`Task.scale`, log-uniform from ``1e-2`` to ``1e3``), in a randomly rotated and
translated frame:

``"multimodal"`` (:func:`make_multimodal_task`)
    An oriented box straddles the chord ``A-B`` in its middle part. The 2-4 successful
    demonstrations go around it on at least two different sides (in 3-D, any two directions
    perpendicular to the chord at least 100 degrees apart); the 1-3 failed ones go through it
    (straight-ish, or a bump that is too small and clips it). Averaging the successful demos in
    time gives a curve through the box.
``"hazard"`` (:func:`make_hazard_task`)
    All successful demos pass on one side of a hidden box that every failed demo enters. Variant
    ``"a"``: the failed demos start elsewhere (as in the TLFSD paper's Fig. 2a) and the
    reproduction starts near them. Variant ``"b"``: both sets start together at ``A``, the failed
    ones then veer into the hazard, which lies beside the successful path; the reproduction starts
    at ``A`` displaced towards the hazard. A method that follows the successful demos only, from
    there, usually clips the hazard (the generator makes sure that the successful mean, blended
    linearly onto the new start and goal, does so in most tasks).

Every demonstration looks like a person's (mouse or kinesthetic): its own number of samples
(60-200), a non-uniform speed along the path (a random monotone time warp blended with a
minimum-jerk profile), smooth noise (about 0.5-1.5 % of the scale) plus a little sensor noise, and
its own start and end near ``A`` and ``B``.

The success test of a reproduction ``X`` (``(T, n)``, a polyline) is :meth:`Task.is_good`: it
misses the box (no point inside, no segment crossing it, checked exactly), stays within
``1.3 x`` the largest excursion of the successful demos from their chord, and meets the task's
start and goal constraints to ``1e-6 * scale``.

Every generated task has been checked (by resampling, with a bounded number of tries) to have: all
successful demos clear of the box, all failed demos penetrating it, start and goal outside it, and
at least one *witness* reproduction (a successful demo blended smoothly onto the new start and
goal) that passes :meth:`Task.is_good`, so that every task can be solved.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import ConstraintError, DimensionMismatchError, InputError, NonFiniteInputError

__all__ = [
    "Box",
    "Task",
    "KINDS",
    "make_multimodal_task",
    "make_hazard_task",
    "make_task",
    "make_suite",
    "plot_task",
    "random_rotation",
]

KINDS = ("multimodal", "hazard")


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------


def _as_points(X: Any, n: int, what: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[None, :]
    if X.shape[-1] != n:
        raise DimensionMismatchError(
            f"{what} has points of dimension {X.shape[-1]} but the task/box is {n}-dimensional; "
            f"pass an array of shape (T, {n})."
        )
    if not np.all(np.isfinite(X)):
        raise NonFiniteInputError(f"{what} holds NaN or inf; pass finite coordinates.")
    return X


@dataclass
class Box:
    """An oriented box (rectangle in 2-D, cuboid in 3-D).

    A point ``p`` has box-frame coordinates ``q = R^T (p - center)``; it is inside when
    ``|q_j| < half_extents[j]`` for every ``j``.

    Parameters
    ----------
    center : ndarray, shape (n,)
        Centre of the box, in the task's units.
    half_extents : ndarray, shape (n,)
        Half side lengths along the box's own axes, in the task's units (all > 0).
    rotation : ndarray, shape (n, n)
        Orthonormal matrix whose columns are the box axes in world coordinates.
    """

    center: np.ndarray
    half_extents: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(-1)
        n = self.center.shape[0]
        self.half_extents = np.asarray(self.half_extents, dtype=np.float64).reshape(-1)
        self.rotation = np.asarray(self.rotation, dtype=np.float64)
        if self.half_extents.shape != (n,) or self.rotation.shape != (n, n):
            raise DimensionMismatchError(
                f"Box: center has {n} coordinates, half_extents shape {self.half_extents.shape}, "
                f"rotation shape {self.rotation.shape}; they must be (n,), (n,) and (n, n)."
            )
        if np.any(self.half_extents <= 0):
            raise InputError("Box: every half extent must be positive.")

    @property
    def n(self) -> int:
        """Spatial dimension."""
        return self.center.shape[0]

    def to_local(self, points: Any) -> np.ndarray:
        """Box-frame coordinates of ``points``.

        Parameters
        ----------
        points : array_like, shape (..., n)

        Returns
        -------
        ndarray, shape (..., n)
            ``R^T (p - center)`` for every point.
        """
        P = np.asarray(points, dtype=np.float64)
        return (P - self.center) @ self.rotation

    def signed_distance(self, points: Any) -> np.ndarray:
        """Exact signed Euclidean distance of points to the box (negative inside).

        Parameters
        ----------
        points : array_like, shape (..., n)
            Points in the task's units.

        Returns
        -------
        ndarray, shape (...)
            Distance to the box surface, in the task's units; ``< 0`` inside (minus the depth).
        """
        P = np.asarray(points, dtype=np.float64)
        if P.shape[-1] != self.n:
            raise DimensionMismatchError(
                f"points have dimension {P.shape[-1]}, the box is {self.n}-dimensional."
            )
        d = np.abs(self.to_local(P)) - self.half_extents
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        inside = np.minimum(np.max(d, axis=-1), 0.0)
        return outside + inside

    def contains(self, points: Any) -> np.ndarray:
        """Whether points lie in the closed box, shape ``(...)`` of bool."""
        return self.signed_distance(points) <= 0.0

    def segment_intersects(self, p0: Any, p1: Any) -> np.ndarray:
        """Exact test whether segments touch the closed box (slab method in the box frame).

        Parameters
        ----------
        p0, p1 : array_like, shape (m, n) or (n,)
            Segment end points.

        Returns
        -------
        ndarray of bool, shape (m,)
            True where the segment ``[p0, p1]`` has a point in the closed box.
        """
        a = np.atleast_2d(self.to_local(p0))
        b = np.atleast_2d(self.to_local(p1))
        u = b - a
        h = self.half_extents
        tiny = 1e-300
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-h - a) / u
            t2 = (h - a) / u
        parallel = np.abs(u) <= tiny
        lo = np.where(parallel, -np.inf, np.minimum(t1, t2))
        hi = np.where(parallel, np.inf, np.maximum(t1, t2))
        # A segment parallel to a slab misses it entirely unless it lies between its planes.
        outside_parallel = np.any(parallel & (np.abs(a) > h), axis=-1)
        tmin = np.maximum(np.max(lo, axis=-1), 0.0)
        tmax = np.minimum(np.min(hi, axis=-1), 1.0)
        return (tmin <= tmax) & ~outside_parallel

    def segment_distance(self, p0: Any, p1: Any, rounds: int = 14) -> np.ndarray:
        """Minimum signed distance to the box over each segment.

        The signed distance to a convex set is a convex function, so along a segment it has a
        single minimum. It is bracketed by a vectorised grid search (17 points per round, the
        bracket shrinking 8-fold each round: 14 rounds locate it to ~2e-13 of the segment) and
        combined with the exact slab test, so that a segment crossing the box never reports a
        positive value.

        Parameters
        ----------
        p0, p1 : array_like, shape (m, n)
            Segment end points.
        rounds : int
            Refinement rounds.

        Returns
        -------
        ndarray, shape (m,)
            Minimum signed distance along each segment, in the task's units.
        """
        a = np.atleast_2d(self.to_local(p0))
        b = np.atleast_2d(self.to_local(p1))
        u = b - a
        h = self.half_extents
        m = a.shape[0]
        grid = np.linspace(0.0, 1.0, 17)
        lo = np.zeros(m)
        width = np.ones(m)
        best = np.full(m, np.inf)
        rows = np.arange(m)
        for _ in range(rounds):
            t = lo[:, None] + width[:, None] * grid[None, :]  # (m, 17)
            d = np.abs(a[:, None, :] + t[..., None] * u[:, None, :]) - h
            pos = np.maximum(d, 0.0)
            f = np.sqrt(np.einsum("mkj,mkj->mk", pos, pos)) + np.minimum(d.max(axis=-1), 0.0)
            k = np.argmin(f, axis=1)
            best = np.minimum(best, f[rows, k])
            lo = t[rows, np.maximum(k - 1, 0)]
            width = t[rows, np.minimum(k + 1, 16)] - lo
        hit = self.segment_intersects(p0, p1)
        return np.where(hit, np.minimum(best, 0.0), best)

    def polyline_clearance(self, X: Any, rounds: int = 14) -> float:
        """Minimum signed distance to the box over the polyline ``X`` (shape ``(T, n)``).

        Same value as ``min(segment_distance(X[:-1], X[1:]))``, faster: the signed distance is
        1-Lipschitz, so a segment of length ``L`` whose end values are ``f0, f1`` cannot go below
        ``(f0 + f1 - L) / 2``; only segments whose bound beats the best vertex are searched.

        Returns
        -------
        float
            In the task's units (``<= 0`` when the polyline touches or crosses the box).
        """
        X = np.asarray(X, dtype=np.float64)
        if X.shape[0] < 2:
            return float(np.min(self.signed_distance(X)))
        return self._segments_clearance(X[:-1], X[1:], rounds)

    def _segments_clearance(self, P0: np.ndarray, P1: np.ndarray, rounds: int = 14) -> float:
        f0, f1 = self.signed_distance(P0), self.signed_distance(P1)
        best = float(min(f0.min(), f1.min()))
        D = P1 - P0
        L = np.sqrt(np.einsum("ij,ij->i", D, D))
        cand = np.flatnonzero(0.5 * (f0 + f1 - L) < best)
        if cand.size:
            best = min(best, float(np.min(self.segment_distance(P0[cand], P1[cand], rounds))))
        return best

    def corners(self) -> np.ndarray:
        """The ``2**n`` corners, shape ``(2**n, n)``, in the task's units (binary order of signs)."""
        signs = np.array(np.meshgrid(*([[-1.0, 1.0]] * self.n), indexing="ij")).reshape(self.n, -1).T
        return self.center + (signs * self.half_extents) @ self.rotation.T

    def extent_along(self, direction: Any) -> float:
        """Half width of the box's projection onto a unit ``direction`` (shape ``(n,)``)."""
        v = np.asarray(direction, dtype=np.float64)
        return float(np.sum(np.abs(self.rotation.T @ v) * self.half_extents))

    def transformed(self, scale: float, rotation: np.ndarray, translation: np.ndarray) -> Box:
        """The box mapped by ``p -> translation + scale * rotation @ p``."""
        return Box(
            center=translation + scale * (rotation @ self.center),
            half_extents=scale * self.half_extents,
            rotation=rotation @ self.rotation,
        )


def random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    """A uniformly random rotation matrix (det +1), shape ``(n, n)``."""
    if n == 2:
        a = rng.uniform(0.0, 2.0 * np.pi)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Q, R = np.linalg.qr(rng.standard_normal((n, n)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def _chord_excursion(X: np.ndarray) -> float:
    a, b = X[0], X[-1]
    ab = b - a
    L2 = float(ab @ ab)
    if L2 <= 0.0:
        return float(np.max(np.linalg.norm(X - a, axis=1)))
    t = np.clip((X - a) @ ab / L2, 0.0, 1.0)
    return float(np.max(np.linalg.norm(X - (a + t[:, None] * ab), axis=1)))


# --------------------------------------------------------------------------------------------------
# Task
# --------------------------------------------------------------------------------------------------


@dataclass
class Task:
    """A labelled demonstration task with a hidden box obstacle, and its success test.

    Parameters
    ----------
    kind : str
        ``"multimodal"`` or ``"hazard"``.
    successful : list of ndarray, each shape (T_i, n)
        Successful demonstrations (2-4), each with its own length ``T_i`` (60-200), in the
        task's units.
    failed : list of ndarray, each shape (T_i, n)
        Failed demonstrations (1-3).
    constraints : dict of int to ndarray, shape (n,)
        ``{0: start, -1: goal}``: the novel start and goal a reproduction must meet.
    obstacle : Box
        The hidden box. A method under test must not look at it.
    scale : float
        The task's unit: the length of the chord between the nominal start ``A`` and goal ``B``.
    seed : int
        The seed it was generated from (``make_task(kind, seed, n)`` rebuilds it), or -1.
    info : dict
        Generation parameters (variant, margins, box size, ...), for reports; not for methods.
    witness : ndarray, shape (T, n), optional
        A reproduction known to pass :meth:`is_good` (proof the task can be solved).
    """

    kind: str
    successful: list[np.ndarray]
    failed: list[np.ndarray]
    constraints: dict[int, np.ndarray]
    obstacle: Box
    scale: float
    seed: int = -1
    info: dict[str, Any] = field(default_factory=dict)
    witness: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Spatial dimension of the task."""
        return self.obstacle.n

    @property
    def start(self) -> np.ndarray:
        """The novel start ``constraints[0]``, shape ``(n,)``."""
        return self.constraints[0]

    @property
    def goal(self) -> np.ndarray:
        """The novel goal ``constraints[-1]``, shape ``(n,)``."""
        return self.constraints[-1]

    def _points(self, X: Any) -> np.ndarray:
        X = _as_points(X, self.n, "trajectory")
        if X.shape[0] < 2:
            raise InputError("a trajectory needs at least 2 points to be evaluated.")
        return X

    def clearance(self, X: Any) -> float:
        """Minimum signed distance of the polyline ``X`` to the box.

        Segments are checked exactly (see :meth:`Box.segment_distance`), not only the points.

        Parameters
        ----------
        X : array_like, shape (T, n)
            A trajectory (array, tensor on CPU, or list), in the task's units.

        Returns
        -------
        float
            In the task's units; ``> 0``: clear by that much; ``<= 0``: touches or penetrates.
        """
        return self.obstacle.polyline_clearance(self._points(X))

    def is_clear(self, X: Any) -> bool:
        """True when no point of ``X`` (shape ``(T, n)``) is in the box and no segment crosses it."""
        X = self._points(X)
        if np.any(self.obstacle.segment_intersects(X[:-1], X[1:])):
            return False
        return self.clearance(X) > 0.0

    def excursion(self, X: Any) -> float:
        """Largest distance of the points of ``X`` from its own chord ``[X[0], X[-1]]``.

        Parameters
        ----------
        X : array_like, shape (T, n)

        Returns
        -------
        float
            In the task's units (distance to the chord segment; 0 for a straight line).
        """
        return _chord_excursion(self._points(X))

    def demo_excursion(self) -> float:
        """Largest :meth:`excursion` over the successful demonstrations (task units)."""
        return max(_chord_excursion(np.asarray(D, dtype=np.float64)) for D in self.successful)

    def within_envelope(self, X: Any, factor: float = 1.3) -> bool:
        """True when ``excursion(X) <= factor * demo_excursion()``."""
        return self.excursion(X) <= factor * self.demo_excursion()

    def constraint_error(self, X: Any) -> float:
        """Largest distance between ``X[i]`` and ``constraints[i]`` over the constraints (task units)."""
        X = self._points(X)
        T = X.shape[0]
        err = 0.0
        for i, c in self.constraints.items():
            if not -T <= i < T:
                raise ConstraintError(f"constraint index {i} is out of range for a trajectory of {T} points.")
            err = max(err, float(np.linalg.norm(X[i] - c)))
        return err

    def meets_constraints(self, X: Any, tol: float = 1e-6) -> bool:
        """True when every constraint is met to ``tol * scale``."""
        return self.constraint_error(X) <= tol * self.scale

    def is_good(self, X: Any, factor: float = 1.3, tol: float = 1e-6) -> bool:
        """The success test: :meth:`is_clear`, :meth:`within_envelope` and :meth:`meets_constraints`."""
        return self.is_clear(X) and self.within_envelope(X, factor) and self.meets_constraints(X, tol)

    def evaluate(self, X: Any, factor: float = 1.3, tol: float = 1e-6) -> dict[str, Any]:
        """All the measures of a reproduction at once.

        Returns
        -------
        dict
            ``clear``, ``within``, ``constraints_met``, ``good`` (bool); ``clearance``,
            ``excursion_ratio`` (excursion / demo excursion), ``constraint_error`` (relative to
            the scale) (float).
        """
        X = self._points(X)
        clear = self.is_clear(X)
        ratio = self.excursion(X) / self.demo_excursion()
        cerr = self.constraint_error(X) / self.scale
        within = ratio <= factor
        met = cerr <= tol
        return {
            "clear": bool(clear),
            "within": bool(within),
            "constraints_met": bool(met),
            "good": bool(clear and within and met),
            "clearance": self.clearance(X) / self.scale,
            "excursion_ratio": float(ratio),
            "constraint_error": float(cerr),
        }

    def transformed(self, scale: float, rotation: np.ndarray, translation: np.ndarray) -> Task:
        """The same task mapped by ``p -> translation + scale * rotation @ p`` (scale > 0)."""

        def tf(X: np.ndarray) -> np.ndarray:
            return translation + scale * (np.asarray(X) @ rotation.T)

        return Task(
            kind=self.kind,
            successful=[tf(D) for D in self.successful],
            failed=[tf(D) for D in self.failed],
            constraints={k: tf(v) for k, v in self.constraints.items()},
            obstacle=self.obstacle.transformed(scale, rotation, translation),
            scale=self.scale * scale,
            seed=self.seed,
            info=dict(self.info),
            witness=None if self.witness is None else tf(self.witness),
        )


# --------------------------------------------------------------------------------------------------
# Building blocks of human-like demonstrations (canonical frame: A = 0, B = e1, |AB| = 1)
# --------------------------------------------------------------------------------------------------


def _smootherstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _random_bump(rng: np.random.Generator, center: float, halfwidth: float) -> dict[str, Any]:
    """Parameters of a bump profile b(s) with b(center) = 1 and b(0) = b(1) = 0."""
    center = float(np.clip(center, 0.12, 0.88))
    if rng.random() < 0.55:
        return {"shape": "arc", "c": center, "k": float(rng.uniform(2.2, 6.0))}
    ramp = float(rng.uniform(0.18, 0.35))
    plateau = float(halfwidth + rng.uniform(0.0, 0.12))
    s1 = max(center - plateau - ramp, 0.0)
    s4 = min(center + plateau + ramp, 1.0)
    return {
        "shape": "plateau",
        "s1": s1,
        "r1": max(min(ramp, center - s1), 0.05),
        "s4": s4,
        "r2": max(min(ramp, s4 - center), 0.05),
    }


def _bump(p: dict[str, Any], s: np.ndarray) -> np.ndarray:
    if p["shape"] == "arc":
        c, k = p["c"], p["k"]
        s = np.clip(s, 0.0, 1.0)
        with np.errstate(divide="ignore"):
            logb = k * c * np.log(s / c) + k * (1.0 - c) * np.log((1.0 - s) / (1.0 - c))
        return np.exp(logb)
    return _smootherstep((s - p["s1"]) / p["r1"]) * _smootherstep((p["s4"] - s) / p["r2"])


def _perpendicular(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random unit vector perpendicular to e1."""
    if n == 2:
        return np.array([0.0, 1.0 if rng.random() < 0.5 else -1.0])
    v = rng.standard_normal(n)
    v[0] = 0.0
    return v / np.linalg.norm(v)


def _rotate_about_e1(v: np.ndarray, angle: float) -> np.ndarray:
    """Rotate a 3-D vector about e1 by ``angle`` (2-D: unchanged unless angle ~ pi: reflect)."""
    if v.shape[0] == 2:
        return v if math.cos(angle) >= 0 else -v
    c, s = math.cos(angle), math.sin(angle)
    return np.array([v[0], c * v[1] - s * v[2], s * v[1] + c * v[2]])


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """Smooth random perturbation over phase ``s`` (shape (T,)), zero at both ends, std ~ sigma."""
    J = 4
    f = rng.uniform(0.5, 3.5, size=(J, n))
    ph = rng.uniform(0.0, 2.0 * np.pi, size=(J, n))
    a = rng.standard_normal((J, n)) / np.sqrt(J)
    sg = np.linspace(0.0, 1.0, 257)
    ref = np.einsum("jn,jtn->tn", a, np.sin(2 * np.pi * f[:, None, :] * sg[None, :, None] + ph[:, None, :]))
    norm = max(float(np.std(ref)), 1e-12)
    w = np.einsum("jn,jtn->tn", a, np.sin(2 * np.pi * f[:, None, :] * s[None, :, None] + ph[:, None, :]))
    taper = np.sin(np.pi * np.clip(s, 0.0, 1.0))[:, None] ** 0.5
    return sigma / norm * w * taper


def _time_warp(rng: np.random.Generator, T: int) -> np.ndarray:
    """Random monotone map from T uniform time samples to path phase in [0, 1] (both ends fixed)."""
    tau = np.linspace(0.0, 1.0, T)
    mj = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)  # minimum-jerk position profile
    # Random positive speed profile: exp of a smooth random function.
    J = 3
    f = rng.uniform(0.3, 2.5, size=J)
    ph = rng.uniform(0.0, 2.0 * np.pi, size=J)
    a = rng.normal(0.0, 0.35, size=J)
    speed = np.exp(np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * tau[None, :] + ph[:, None]), axis=0))
    r = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
    r /= r[-1]
    beta = rng.uniform(0.2, 0.85)
    w = beta * mj + (1.0 - beta) * r
    w[0], w[-1] = 0.0, 1.0
    return w


class _Path:
    """A noise-free path in the canonical frame: a straight line (p0 -> p1) plus bump offsets."""

    def __init__(self, p0: np.ndarray, p1: np.ndarray, bumps: list[tuple[dict[str, Any], np.ndarray]]):
        self.p0, self.p1, self.bumps = p0, p1, bumps

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        X = (1.0 - s)[:, None] * self.p0 + s[:, None] * self.p1
        for prm, vec in self.bumps:
            X = X + _bump(prm, s)[:, None] * vec
        return X


def _demo_from_path(rng: np.random.Generator, path: _Path, n: int, sigma: float) -> np.ndarray:
    """Sample a path like a person would: own length, time warp, smooth + sensor noise."""
    T = int(rng.integers(60, 201))
    s = _time_warp(rng, T)
    X = path(s) + _smooth_noise(rng, s, n, sigma)
    X = X + rng.normal(0.0, 0.03 * sigma, size=X.shape)  # small sensor noise
    return X


def _clearance(box: Box, X: np.ndarray) -> float:
    return box.polyline_clearance(X, rounds=8)


def _clearance_many(box: Box, polylines: list[np.ndarray]) -> float:
    P0 = np.concatenate([X[:-1] for X in polylines])
    P1 = np.concatenate([X[1:] for X in polylines])
    return box._segments_clearance(P0, P1, rounds=8)


def _penetrates(box: Box, X: np.ndarray) -> bool:
    return bool(np.any(box.segment_intersects(X[:-1], X[1:]))) and _clearance(box, X) < 0.0


_S_FINE = np.linspace(0.0, 1.0, 161)


def _amplitude_to_clear(box: Box, base: _Path, prm: dict[str, Any], direction: np.ndarray, margin: float,
                        a_max: float = 0.9) -> float | None:
    """Smallest bump amplitude (bisection) for which ``base + a * b(s) * direction`` clears by margin."""

    def clr(a: float) -> float:
        p = _Path(base.p0, base.p1, base.bumps + [(prm, a * direction)])
        return _clearance(box, p(_S_FINE))

    hi = max(box.extent_along(direction) + float(box.center @ direction), 0.02) + margin
    while clr(hi) < margin:
        hi *= 1.5
        if hi > a_max:
            return None
    lo = 0.0
    if clr(lo) >= margin:
        return 0.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if clr(mid) >= margin:
            hi = mid
        else:
            lo = mid
    return hi


def _random_box(rng: np.random.Generator, n: int, lo: float = 0.1, hi: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Half extents (full sides uniform in [lo, hi] of |AB|) and a random rotation."""
    half = 0.5 * rng.uniform(lo, hi, size=n)
    return half, random_rotation(rng, n)


def _blend(X: np.ndarray, start: np.ndarray, goal: np.ndarray, r: float) -> np.ndarray:
    """Move the ends of X (shape (T, n)) onto start/goal; the offsets fade out over a fraction r."""
    T = X.shape[0]
    s = np.linspace(0.0, 1.0, T)
    if r >= 1.0:
        w0, w1 = 1.0 - s, s
    else:
        w0 = 1.0 - _smootherstep(s / r)
        w1 = _smootherstep((s - (1.0 - r)) / r)
    return X + w0[:, None] * (start - X[0]) + w1[:, None] * (goal - X[-1])


_WITNESS_FADES = (1.0, 0.6, 0.4, 0.25, 0.15)


def _find_witness(task: Task, bases: list[np.ndarray], strict: float = 1e-6) -> tuple[np.ndarray | None, float]:
    """A blend of one of ``bases`` onto the task's constraints that passes is_good (canonical frame)."""
    start, goal = task.constraints[0], task.constraints[-1]
    env = task.demo_excursion()
    for r in _WITNESS_FADES:
        for B in bases:
            W = _blend(B, start, goal, r)
            if (task.clearance(W) > 1e-4 and task.is_clear(W)
                    and task.excursion(W) <= 1.3 * env * (1.0 - strict)):
                W[0], W[-1] = start, goal
                return W, r
    return None, float("nan")


def _finish(rng: np.random.Generator, canon: Task, scale: float | None, translation_spread: float) -> Task:
    """Map a canonical task (|AB| = 1, A at the origin, AB along e1) into a random world frame."""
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


def _check(task: Task) -> bool:
    if not all(task.is_clear(D) for D in task.successful):
        return False
    if not all(_penetrates(task.obstacle, np.asarray(D)) for D in task.failed):
        return False
    sd = task.obstacle.signed_distance(np.stack([task.start, task.goal]))
    if np.any(sd <= 0.0):
        return False
    return task.witness is None or task.is_good(task.witness)


# --------------------------------------------------------------------------------------------------
# Family 1: multimodal obstacle
# --------------------------------------------------------------------------------------------------


def make_multimodal_task(
    rng: np.random.Generator,
    n: int = 2,
    *,
    n_successful: int | None = None,
    n_failed: int | None = None,
    scale: float | None = None,
    seed: int = -1,
    max_tries: int = 200,
) -> Task:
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
        ``kind="multimodal"``, in world coordinates.

    Notes
    -----
    Canonical construction (``|AB| = 1``): box sides uniform in 10-30 % of ``|AB|``, random
    orientation, centre at chord phase 0.3-0.7 with a perpendicular offset of up to half its
    half-width (the chord always crosses it). Each successful demo is the chord plus an arc or a
    plateau bump in a direction perpendicular to the chord, sized by bisection to clear the box by
    a margin of 2-12 % of ``|AB|``. Failed demos: a bump 0-85 % of the size needed, any direction.
    The novel start is ``A`` displaced by 2-15 % of ``|AB|`` in a random direction (the novel
    chord still crosses the box), the goal ``B`` by up to 4 %.
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    if n_successful is not None and n_successful < 2:
        raise InputError("a multimodal task needs at least 2 successful demos (one per side).")
    e1 = np.eye(n)[0]
    A, B = np.zeros(n), e1.copy()
    for _attempt in range(max_tries):
        ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
        nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
        half, R = _random_box(rng, n)
        u = rng.uniform(0.3, 0.7)
        perp0 = _perpendicular(rng, n)
        box0 = Box(np.zeros(n), half, R)
        v = rng.uniform(-0.5, 0.5) * box0.extent_along(perp0)
        box = Box(u * e1 + v * perp0, half, R)
        if not box.segment_intersects(A, B)[0] or box.signed_distance(A) < 0.1 or box.signed_distance(B) < 0.1:
            continue
        ext = box.extent_along(e1)
        sigma = rng.uniform(0.004, 0.012)
        # Two sides at least 100 degrees apart; further demos near one of them.
        d1 = _perpendicular(rng, n)
        d2 = -d1 if n == 2 else _rotate_about_e1(d1, rng.uniform(np.deg2rad(100), np.deg2rad(260)))
        sides = [d1, d2] + [
            _rotate_about_e1(d1 if rng.random() < 0.5 else d2, rng.normal(0.0, 0.2)) for _ in range(ns - 2)
        ]
        rng.shuffle(sides)
        succ, bases, ok = [], [], True
        for d in sides:
            for _ in range(10):
                a0 = A + rng.normal(0.0, 0.006, n)
                b0 = B + rng.normal(0.0, 0.006, n)
                base = _Path(a0, b0, [])
                prm = _random_bump(rng, u + rng.normal(0.0, 0.05), ext)
                margin = float(np.exp(rng.uniform(np.log(0.015), np.log(0.1))))
                amp = _amplitude_to_clear(box, base, prm, d, margin)
                if amp is None:
                    continue
                path = _Path(a0, b0, [(prm, amp * d)])
                D = _demo_from_path(rng, path, n, sigma)
                if _clearance(box, D) > 0.25 * margin and not np.any(box.segment_intersects(D[:-1], D[1:])):
                    succ.append(D)
                    bases.append(path(np.linspace(0.0, 1.0, 200)))
                    break
            else:
                ok = False
                break
        if not ok:
            continue
        fail = []
        for _ in range(nf):
            for _ in range(20):
                a0 = A + rng.normal(0.0, 0.006, n)
                b0 = B + rng.normal(0.0, 0.006, n)
                base = _Path(a0, b0, [])
                d = sides[int(rng.integers(len(sides)))] if rng.random() < 0.5 else _perpendicular(rng, n)
                prm = _random_bump(rng, u + rng.normal(0.0, 0.05), ext)
                need = _amplitude_to_clear(box, base, prm, d, 0.0)
                need = 0.2 if need is None else need
                amp = rng.uniform(0.0, 0.85) * need
                D = _demo_from_path(rng, _Path(a0, b0, [(prm, amp * d)]), n, sigma)
                if _penetrates(box, D) and _clearance(box, D) < -0.005:
                    fail.append(D)
                    break
            else:
                ok = False
                break
        if not ok:
            continue
        # Novel start/goal: the new chord must still cross the box, both ends well clear of it.
        for _ in range(50):
            off = rng.standard_normal(n)
            off *= rng.uniform(0.02, 0.15) / np.linalg.norm(off)
            goff = rng.standard_normal(n)
            goff *= rng.uniform(0.0, 0.04) / np.linalg.norm(goff)
            start, goal = A + off, B + goff
            if (box.segment_intersects(start, goal)[0] and box.signed_distance(start) > 0.08
                    and box.signed_distance(goal) > 0.08):
                break
        else:
            continue
        canon = Task("multimodal", succ, fail, {0: start, -1: goal}, box, 1.0, seed)
        W, fade = _find_witness(canon, bases)
        if W is None:
            continue
        canon.witness = W
        if not _check(canon):
            continue
        canon.info.update({
            "box_sides": (2 * half).tolist(),
            "box_phase": float(u),
            "noise": float(sigma),
            "start_offset": float(np.linalg.norm(off)),
            "goal_offset": float(np.linalg.norm(goff)),
            "witness_fade": fade,
            "attempts": _attempt + 1,
        })
        world = _finish(rng, canon, scale, translation_spread=5.0)
        if _check(world):
            return world
    raise RuntimeError(f"make_multimodal_task: no valid task after {max_tries} tries (seed {seed}).")


# --------------------------------------------------------------------------------------------------
# Family 2: one-sided hazard
# --------------------------------------------------------------------------------------------------


def make_hazard_task(
    rng: np.random.Generator,
    n: int = 2,
    *,
    variant: str | None = None,
    n_successful: int | None = None,
    n_failed: int | None = None,
    scale: float | None = None,
    seed: int = -1,
    follower_clip_prob: float = 0.85,
    max_tries: int = 300,
) -> Task:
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
        Force the unit (see :func:`make_multimodal_task`).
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
        ``kind="hazard"``; ``info["variant"]`` is ``"a"`` or ``"b"``.

    Notes
    -----
    Canonical construction (``|AB| = 1``): the hazard side is a unit direction ``d`` perpendicular
    to the chord. Successful demos bulge away from it (amplitude 5-25 % of ``|AB|``). The box
    (sides 10-30 %, random orientation) sits at chord phase 0.15-0.55 beside the successful demos,
    at a gap of 1.5-6 % of ``|AB|`` from the nearest of them (placed by bisection). Variant a:
    the failed demos start at ``A + delta d`` (``delta`` 8-22 %) and pass through the box on their
    way to ``B``; the novel start is within 3 % of their start. Variant b: the failed demos follow
    the successful mean and veer into the box; the novel start is ``A + delta d`` (``delta`` 5-15 %).
    """
    if n not in (2, 3):
        raise InputError(f"n must be 2 or 3, got {n}.")
    if variant not in (None, "a", "b"):
        raise InputError(f"variant must be 'a', 'b' or None, got {variant!r}.")
    e1 = np.eye(n)[0]
    A, B = np.zeros(n), e1.copy()
    s_grid = np.linspace(0.0, 1.0, 200)
    rejected: Counter[str] = Counter()
    for _attempt in range(max_tries):
        var = ("a" if rng.random() < 0.5 else "b") if variant is None else variant
        ns = int(rng.integers(2, 5)) if n_successful is None else int(n_successful)
        nf = int(rng.integers(1, 4)) if n_failed is None else int(n_failed)
        need_clip = rng.random() < follower_clip_prob
        d = _perpendicular(rng, n)  # hazard side
        sigma = rng.uniform(0.004, 0.012)
        # Successful demos: bulge away from d (in 3-D, within 35 degrees of -d).
        amp_s = rng.uniform(0.12, 0.35)
        peak = rng.uniform(0.3, 0.7)
        succ, paths = [], []
        for _ in range(ns):
            ds = _rotate_about_e1(-d, rng.uniform(-0.6, 0.6)) if n == 3 else -d
            prm = _random_bump(rng, peak + rng.normal(0.0, 0.06), rng.uniform(0.05, 0.2))
            path = _Path(A + rng.normal(0.0, 0.006, n), B + rng.normal(0.0, 0.006, n),
                         [(prm, amp_s * rng.uniform(0.8, 1.25) * ds)])
            succ.append(_demo_from_path(rng, path, n, sigma))
            paths.append(path)
        mean_path = np.mean([p(s_grid) for p in paths], axis=0)
        # The box: random size/orientation, at phase u beside the successful demos, gap g.
        half, R = _random_box(rng, n)
        u = rng.uniform(0.15, 0.55)
        ext = Box(np.zeros(n), half, R).extent_along(e1)
        if u - ext < 0.06:
            rejected["box_near_start"] += 1
            continue
        g = rng.uniform(0.01, 0.05)
        m_u = mean_path[int(round(u * (len(s_grid) - 1)))]

        def gap(t: float, where: tuple = (m_u, d, half, R, succ)) -> float:
            m, dd, hh, RR, demos = where
            return _clearance_many(Box(m + t * dd, hh, RR), demos)

        lo, hi = 0.0, Box(np.zeros(n), half, R).extent_along(d) + 0.4
        if gap(hi) < g:
            rejected["gap"] += 1
            continue
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            if gap(mid) >= g:
                hi = mid
            else:
                lo = mid
        box = Box(m_u + hi * d, half, R)
        # Failed demos and the novel start.
        if var == "a":
            delta = rng.uniform(0.08, 0.22)
            df = _rotate_about_e1(d, rng.uniform(-0.3, 0.3)) if n == 3 else d
            fstart = A + delta * df + rng.uniform(-0.04, 0.08) * e1
            start = fstart + rng.normal(0.0, 0.015, n)
        else:
            delta = rng.uniform(0.05, 0.15)
            fstart = A
            jitter = rng.normal(0.0, 0.01, n)
            start = A + delta * d + jitter - (jitter @ d) * d
        goal = B + rng.normal(0.0, 0.01, n)
        if box.signed_distance(start) < 0.04 or box.signed_distance(goal) < 0.04:
            rejected["ends_near_box"] += 1
            continue
        fail, ok = [], True
        for _ in range(nf):
            for _ in range(20):
                q = box.center + R @ (half * rng.uniform(-0.4, 0.4, n))
                a0 = fstart + rng.normal(0.0, 0.006 if var == "b" else 0.015, n)
                b0 = B + rng.normal(0.0, 0.006, n)
                if var == "a":
                    base = _Path(a0, b0, [])
                else:
                    base = paths[int(rng.integers(ns))]
                    base = _Path(a0, b0, base.bumps)
                uq = float(np.clip(q[0], 0.1, 0.9))
                prm = {"shape": "arc", "c": uq, "k": float(rng.uniform(2.5, 7.0))}
                vec = q - base(np.array([uq]))[0]
                vec[0] = 0.0
                D = _demo_from_path(rng, _Path(a0, b0, base.bumps + [(prm, vec)]), n, sigma)
                if _penetrates(box, D) and _clearance(box, D) < -0.005:
                    fail.append(D)
                    break
            else:
                ok = False
                break
        if not ok:
            rejected["failed_demos"] += 1
            continue
        canon = Task("hazard", succ, fail, {0: start, -1: goal}, box, 1.0, seed)
        follower = _blend(mean_path, start, goal, 1.0)
        follower_clips = not canon.is_clear(follower)
        if need_clip and not follower_clips:
            rejected["follower_misses"] += 1
            continue
        W, fade = _find_witness(canon, [mean_path] + [p(s_grid) for p in paths])
        if W is None:
            rejected["no_witness"] += 1
            continue
        canon.witness = W
        if not _check(canon):
            rejected["check"] += 1
            continue
        canon.info.update({
            "variant": var,
            "box_sides": (2 * half).tolist(),
            "box_phase": float(u),
            "gap": float(g),
            "start_displacement": float(delta),
            "successful_amplitude": float(amp_s),
            "noise": float(sigma),
            "follower_clips": bool(follower_clips),
            "witness_fade": fade,
            "attempts": _attempt + 1,
            "rejected": dict(rejected),
        })
        world = _finish(rng, canon, scale, translation_spread=5.0)
        if _check(world):
            return world
    raise RuntimeError(f"make_hazard_task: no valid task after {max_tries} tries (seed {seed}).")


# --------------------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------------------


def make_task(kind: str, seed: int, n: int = 2, **kwargs: Any) -> Task:
    """Build one task of a family from an integer seed.

    Parameters
    ----------
    kind : {"multimodal", "hazard"}
    seed : int
        Seed of ``numpy.random.default_rng``; the same ``(kind, seed, n, kwargs)`` gives the same task.
    n : {2, 3}
        Spatial dimension.
    **kwargs
        Passed to :func:`make_multimodal_task` or :func:`make_hazard_task` (e.g. ``scale``,
        ``variant``, ``n_successful``).

    Returns
    -------
    Task
    """
    rng = np.random.default_rng(seed)
    if kind == "multimodal":
        return make_multimodal_task(rng, n, seed=seed, **kwargs)
    if kind == "hazard":
        return make_hazard_task(rng, n, seed=seed, **kwargs)
    raise InputError(f"unknown task kind {kind!r}; choose one of {KINDS}.")


def make_suite(n_tasks: int, seed: int = 0, kinds: tuple[str, ...] = KINDS,
               dims: tuple[int, ...] = (2, 3)) -> list[Task]:
    """A reproducible suite: ``n_tasks`` tasks of *each* kind, dimensions cycling through ``dims``.

    Parameters
    ----------
    n_tasks : int
        Tasks per kind.
    seed : int
        Master seed; task ``i`` of a kind gets its own seed (``Task.seed``), drawn from it, so
        a single task can be rebuilt with :func:`make_task`.
    kinds : tuple of str
        Families to include.
    dims : tuple of int
        Spatial dimensions, used in turn (``2, 3, 2, 3, ...``).

    Returns
    -------
    list of Task
        Grouped by kind, in the order of ``kinds``; length ``n_tasks * len(kinds)``.
    """
    out = []
    for kind in kinds:
        if kind not in KINDS:
            raise InputError(f"unknown task kind {kind!r}; choose from {KINDS}.")
        kind_id = KINDS.index(kind)
        seeds = np.random.default_rng([int(seed), kind_id]).integers(0, 2**31 - 1, size=n_tasks)
        for i, s in enumerate(seeds):
            out.append(make_task(kind, int(s), dims[i % len(dims)]))
    return out


# --------------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------------


def plot_task(task: Task, reproductions: dict[str, Any] | None = None, ax: Any = None,
              show_witness: bool = False, legend: bool = True) -> Any:
    """Draw a task: successful demos green, failed red, the box grey, reproductions in colour.

    Parameters
    ----------
    task : Task
    reproductions : dict of str to array_like, shape (T, n), optional
        Named reproductions (NumPy arrays or CPU tensors), drawn with the start/goal markers.
    ax : matplotlib Axes, optional
        Where to draw (3-D axes for a 3-D task); a new figure is made when omitted.
    show_witness : bool
        Also draw the task's witness reproduction (dashed).
    legend : bool
        Add a legend.

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt

    n = task.n
    if ax is None:
        fig = plt.figure(figsize=(6.4, 5.2))
        ax = fig.add_subplot(111, projection="3d" if n == 3 else None)

    def line(X: Any, **kw: Any) -> None:
        X = np.asarray(X.detach().cpu() if hasattr(X, "detach") else X, dtype=np.float64)
        ax.plot(*[X[:, j] for j in range(n)], **kw)

    box = task.obstacle
    C = box.corners()
    if n == 2:
        from matplotlib.patches import Polygon

        ax.add_patch(Polygon(C[[0, 1, 3, 2]], closed=True, facecolor="0.6", edgecolor="0.35", alpha=0.6,
                             label="hidden obstacle"))
    else:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        faces = []
        for j in range(3):
            for sgn in (0, 1):
                idx = [k for k in range(8) if ((k >> (2 - j)) & 1) == sgn]
                quad = C[idx]
                # order the 4 corners of a face around its centre
                c = quad.mean(axis=0)
                ax_u = quad[1] - quad[0]
                ax_u /= np.linalg.norm(ax_u)
                nrm = box.rotation[:, j]
                ax_v = np.cross(nrm, ax_u)
                ang = np.arctan2((quad - c) @ ax_v, (quad - c) @ ax_u)
                faces.append(quad[np.argsort(ang)])
        ax.add_collection3d(Poly3DCollection(faces, facecolor="0.6", edgecolor="0.35", alpha=0.35))
    for i, D in enumerate(task.successful):
        line(D, color="tab:green", lw=1.4, alpha=0.85, label="successful" if i == 0 else None)
    for i, D in enumerate(task.failed):
        line(D, color="tab:red", lw=1.4, alpha=0.85, label="failed" if i == 0 else None)
    if show_witness and task.witness is not None:
        line(task.witness, color="k", lw=1.2, ls="--", label="witness")
    colours = ["tab:blue", "tab:purple", "tab:orange", "tab:cyan", "tab:brown", "tab:pink", "tab:olive"]
    for i, (name, X) in enumerate((reproductions or {}).items()):
        line(X, color=colours[i % len(colours)], lw=2.0, label=name)
    st, gl = task.start, task.goal
    ax.plot(*[[st[j]] for j in range(n)], "o", color="k", ms=7, label="start")
    ax.plot(*[[gl[j]] for j in range(n)], "*", color="k", ms=11, label="goal")
    if n == 2:
        ax.set_aspect("equal", adjustable="datalim")
    else:
        pts = np.concatenate([*task.successful, *task.failed, C])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, r = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
        ax.set_xlim(mid[0] - r, mid[0] + r)
        ax.set_ylim(mid[1] - r, mid[1] + r)
        ax.set_zlim(mid[2] - r, mid[2] + r)
    variant = task.info.get("variant")
    ax.set_title(f"{task.kind}{' (' + variant + ')' if variant else ''}, n={n}, seed={task.seed}, "
                 f"scale={task.scale:.3g}", fontsize=9)
    if legend:
        ax.legend(fontsize=7, loc="best")
    return ax
