"""Oriented boxes and the clearance of polylines from them: the one implementation.

A box has a centre ``c`` (``(n,)``), half side lengths ``h > 0`` along its own axes (``(n,)``)
and an orthonormal ``R`` (``(n, n)``) whose columns are those axes in world coordinates. A point
``p`` has box-frame coordinates ``q = R^T (p - c)`` (computed as ``(p - c) @ R``); with
``d = |q| - h`` its exact signed Euclidean distance to the box is
``|max(d, 0)| + min(max_j d_j, 0)`` (negative inside: minus the depth).

The clearance of a polyline (or of a set of segments) is the minimum of the signed distance over
every point of its segments, not only its vertices:

- Along a segment the signed distance to a convex set is convex, so it has one minimum. It is
  bracketed by a vectorised grid search (17 points per round, the bracket shrinking 8-fold each
  round: 14 rounds locate it to ~2e-13 of the segment).
- An exact slab test (Kay and Kajiya 1986) in the box frame tells whether a closed segment meets
  the closed box, so a segment crossing the box reports a value ``<= 0`` even when its end points
  lie outside and the grid missed the inside.
- The signed distance is 1-Lipschitz, so a segment of length ``L`` whose end values are ``f0``
  and ``f1`` cannot go below ``(f0 + f1 - L) / 2``: only the segments whose bound beats the best
  vertex are searched.

The computation is in torch (:func:`polyline_clearance`, :func:`segments_clearance`,
:func:`segment_distance`, :func:`segment_intersects`, :func:`signed_distance`: float64 tensors
on any device, batched over leading dimensions, taking a :class:`BoxTensors`). :class:`Box` is
the NumPy-facing dataclass that the environments, the task generators (:mod:`tlfsd_torch.tasks`)
and the experiments use; its methods take and return NumPy arrays and call those functions.
:func:`tlfsd_torch.metrics.box_clearance` is :func:`polyline_clearance` with input validation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from .errors import DimensionMismatchError, InputError, NonFiniteInputError

__all__ = [
    "Box",
    "BoxTensors",
    "box_tensors",
    "signed_distance",
    "segment_intersects",
    "segment_distance",
    "segments_clearance",
    "polyline_clearance",
    "random_rotation",
]

_GRID_POINTS = 17  # points of the grid search per round (the bracket shrinks 8-fold per round)


class BoxTensors(NamedTuple):
    """A box as float64 tensors on one device (see the module docstring for the conventions).

    Attributes
    ----------
    center : Tensor, shape (n,)
    half_extents : Tensor, shape (n,)
        All > 0.
    rotation : Tensor, shape (n, n)
        Orthonormal; its columns are the box axes.
    """

    center: Tensor
    half_extents: Tensor
    rotation: Tensor

    def to_local(self, points: Tensor) -> Tensor:
        """Box-frame coordinates ``(p - c) @ R`` of ``points`` (shape ``(..., n)``)."""
        return (points - self.center) @ self.rotation


def box_tensors(center: Any, half_extents: Any, rotation: Any = None, *, n: int, device: Any = None) -> BoxTensors:
    """Validate a box given as array-likes and return it as float64 tensors.

    Parameters
    ----------
    center, half_extents : array_like, shape (n,)
        Box centre and half side lengths (all > 0).
    rotation : array_like, shape (n, n), optional
        Orthonormal matrix whose columns are the box axes; identity by default.
    n : int
        The spatial dimension the box must have (that of the trajectories it is used with).
    device : torch.device, optional

    Returns
    -------
    BoxTensors

    Raises
    ------
    DimensionMismatchError
        A shape is not ``(n,)``, ``(n,)``, ``(n, n)``.
    NonFiniteInputError
        A value is NaN or inf.
    InputError
        A half extent is not positive.
    """
    c = torch.as_tensor(center, dtype=torch.float64, device=device).reshape(-1)
    h = torch.as_tensor(half_extents, dtype=torch.float64, device=device).reshape(-1)
    R = (torch.eye(n, dtype=torch.float64, device=device) if rotation is None
         else torch.as_tensor(rotation, dtype=torch.float64, device=device))
    if c.shape != (n,) or h.shape != (n,) or R.shape != (n, n):
        raise DimensionMismatchError(
            f"box: center {tuple(c.shape)}, half_extents {tuple(h.shape)}, rotation {tuple(R.shape)}; "
            f"expected ({n},), ({n},), ({n}, {n}) for n={n}-dimensional trajectories"
        )
    if not (torch.isfinite(c).all() and torch.isfinite(h).all() and torch.isfinite(R).all()):
        raise NonFiniteInputError("box center, half_extents or rotation contains NaN or inf")
    if (h <= 0).any():
        raise InputError("box half_extents must all be positive")
    return BoxTensors(c, h, R)


# --------------------------------------------------------------------------------------------------
# Kernels in the box frame
# --------------------------------------------------------------------------------------------------


def _local_signed_distance(q: Tensor, h: Tensor) -> Tensor:
    d = q.abs() - h
    return torch.linalg.vector_norm(d.clamp(min=0.0), dim=-1) + d.amax(-1).clamp(max=0.0)


def _local_hits(a: Tensor, u: Tensor, h: Tensor) -> Tensor:
    """Slab test: does the closed segment ``a + t u``, ``t in [0, 1]``, meet the closed box?"""
    parallel = u.abs() <= 1e-300
    safe_u = torch.where(parallel, torch.ones_like(u), u)
    t1, t2 = (-h - a) / safe_u, (h - a) / safe_u
    lo = torch.where(parallel, torch.full_like(u, -float("inf")), torch.minimum(t1, t2))
    hi = torch.where(parallel, torch.full_like(u, float("inf")), torch.maximum(t1, t2))
    # a segment parallel to a slab misses it unless it lies between the slab's planes
    outside_parallel = (parallel & (a.abs() > h)).any(-1)
    tmin = lo.max(-1).values.clamp(min=0.0)
    tmax = hi.min(-1).values.clamp(max=1.0)
    return (tmin <= tmax) & ~outside_parallel


def _local_segment_distance(a: Tensor, u: Tensor, h: Tensor, rounds: int) -> Tensor:
    """Minimum signed distance along segments ``a + t u`` (shape ``(..., n)`` each): grid + slab test."""
    grid = torch.linspace(0.0, 1.0, _GRID_POINTS, dtype=a.dtype, device=a.device)
    k_prev = torch.arange(-1, _GRID_POINTS - 1, device=a.device).clamp(min=0)  # the bracket around k
    k_next = torch.arange(1, _GRID_POINTS + 1, device=a.device).clamp(max=_GRID_POINTS - 1)
    a3, u3 = a.unsqueeze(-2), u.unsqueeze(-2)  # (..., 1, n)
    lo = torch.zeros((*a.shape[:-1], 1), dtype=a.dtype, device=a.device)  # (..., 1)
    width = torch.ones_like(lo)
    best = torch.full_like(lo, float("inf"))
    for _ in range(rounds):
        t = lo + width * grid  # (..., 17)
        f = _local_signed_distance(a3 + t.unsqueeze(-1) * u3, h)
        k = f.argmin(-1, keepdim=True)
        best = torch.minimum(best, f.gather(-1, k))
        lo = t.gather(-1, k_prev[k])
        width = t.gather(-1, k_next[k]) - lo
    best = best.squeeze(-1)
    return torch.where(_local_hits(a, u, h), best.clamp(max=0.0), best)


def _local_segments_clearance(a: Tensor, b: Tensor, h: Tensor, rounds: int) -> Tensor:
    """Minimum over the segments ``[a_s, b_s]`` (shape ``(..., S, n)``), searching only those that may win."""
    f0, f1 = _local_signed_distance(a, h), _local_signed_distance(b, h)
    best = torch.minimum(f0.min(-1).values, f1.min(-1).values)  # (...)
    u = b - a
    bound = 0.5 * (f0 + f1 - torch.linalg.vector_norm(u, dim=-1))  # 1-Lipschitz lower bound per segment
    cand = bound < best[..., None]
    if not bool(cand.any()):
        return best
    seg = torch.full_like(f0, float("inf")).masked_scatter(cand, _local_segment_distance(a[cand], u[cand], h, rounds))
    return torch.minimum(best, seg.min(-1).values)


# --------------------------------------------------------------------------------------------------
# World-frame functions (tensors in, tensors out; the caller validates)
# --------------------------------------------------------------------------------------------------


def signed_distance(box: BoxTensors, points: Tensor) -> Tensor:
    """Exact signed distance of ``points`` (shape ``(..., n)``) to the box, shape ``(...)``; < 0 inside."""
    return _local_signed_distance(box.to_local(points), box.half_extents)


def segment_intersects(box: BoxTensors, p0: Tensor, p1: Tensor) -> Tensor:
    """Whether the closed segments ``[p0, p1]`` (shape ``(..., n)`` each) meet the closed box, shape ``(...)``."""
    a = box.to_local(p0)
    return _local_hits(a, box.to_local(p1) - a, box.half_extents)


def segment_distance(box: BoxTensors, p0: Tensor, p1: Tensor, rounds: int = 14) -> Tensor:
    """Minimum signed distance to the box over each segment ``[p0, p1]`` (shape ``(..., n)`` each).

    Returns
    -------
    Tensor, shape (...)
        ``<= 0`` for every segment that meets the box.
    """
    a = box.to_local(p0)
    return _local_segment_distance(a, box.to_local(p1) - a, box.half_extents, rounds)


def segments_clearance(box: BoxTensors, p0: Tensor, p1: Tensor, rounds: int = 14) -> Tensor:
    """Minimum signed distance to the box over a set of segments.

    Parameters
    ----------
    box : BoxTensors
    p0, p1 : Tensor, shape (..., S, n)
        End points of ``S >= 1`` segments per batch entry, in the box's units.
    rounds : int
        Grid-search rounds (14: ~2e-13 of a segment's length; 8 is enough to compare against
        margins of 1e-6).

    Returns
    -------
    Tensor, shape (...)
    """
    return _local_segments_clearance(box.to_local(p0), box.to_local(p1), box.half_extents, rounds)


def polyline_clearance(box: BoxTensors, X: Tensor, rounds: int = 14) -> Tensor:
    """Minimum signed distance to the box over the polylines ``X`` (shape ``(..., T, n)``), shape ``(...)``.

    A single point (``T = 1``) gives its signed distance. ``<= 0`` when a polyline touches or
    crosses the box, in the box's units.
    """
    Q = box.to_local(X)
    h = box.half_extents
    if Q.shape[-2] < 2:
        return _local_signed_distance(Q, h).min(-1).values
    return _local_segments_clearance(Q[..., :-1, :], Q[..., 1:, :], h, rounds)


# --------------------------------------------------------------------------------------------------
# The NumPy-facing box
# --------------------------------------------------------------------------------------------------


def _tensor(x: Any) -> Tensor:
    a = np.asarray(x, dtype=np.float64)
    return torch.from_numpy(a if a.flags.writeable else a.copy())


@dataclass
class Box:
    """An oriented box (rectangle in 2-D, cuboid in 3-D), NumPy in and out.

    A point ``p`` has box-frame coordinates ``q = R^T (p - center)``; it is inside when
    ``|q_j| < half_extents[j]`` for every ``j``. The distance methods run the torch functions of
    this module on CPU float64 tensors.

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

    def tensors(self) -> BoxTensors:
        """The box as CPU float64 tensors (sharing memory with the arrays)."""
        return BoxTensors(_tensor(self.center), _tensor(self.half_extents), _tensor(self.rotation))

    def to_local(self, points: Any) -> np.ndarray:
        """Box-frame coordinates ``R^T (p - center)`` of ``points`` (shape ``(..., n)``), same shape."""
        P = np.asarray(points, dtype=np.float64)
        return (P - self.center) @ self.rotation

    def signed_distance(self, points: Any) -> np.ndarray:
        """Exact signed Euclidean distance of points (shape ``(..., n)``) to the box, shape ``(...)``.

        In the task's units; ``< 0`` inside (minus the depth).
        """
        P = np.asarray(points, dtype=np.float64)
        if P.shape[-1] != self.n:
            raise DimensionMismatchError(
                f"points have dimension {P.shape[-1]}, the box is {self.n}-dimensional."
            )
        return signed_distance(self.tensors(), _tensor(P)).numpy()

    def contains(self, points: Any) -> np.ndarray:
        """Whether points lie in the closed box, shape ``(...)`` of bool."""
        return self.signed_distance(points) <= 0.0

    def segment_intersects(self, p0: Any, p1: Any) -> np.ndarray:
        """Exact test whether segments (end points ``(m, n)`` or ``(n,)``) touch the closed box.

        Returns
        -------
        ndarray of bool, shape (m,)
            True where the segment ``[p0, p1]`` has a point in the closed box (slab method).
        """
        P0, P1 = (_tensor(np.atleast_2d(np.asarray(p, dtype=np.float64))) for p in (p0, p1))
        return segment_intersects(self.tensors(), P0, P1).numpy()

    def segment_distance(self, p0: Any, p1: Any, rounds: int = 14) -> np.ndarray:
        """Minimum signed distance to the box over each segment (end points ``(m, n)``), shape ``(m,)``.

        Never positive for a segment that crosses the box (see the module docstring).
        """
        P0, P1 = (_tensor(np.atleast_2d(np.asarray(p, dtype=np.float64))) for p in (p0, p1))
        return segment_distance(self.tensors(), P0, P1, rounds).numpy()

    def polyline_clearance(self, X: Any, rounds: int = 14) -> float:
        """Minimum signed distance to the box over the polyline ``X`` (shape ``(T, n)``).

        Same value as ``min(segment_distance(X[:-1], X[1:]))``, faster (Lipschitz pruning).

        Returns
        -------
        float
            In the task's units (``<= 0`` when the polyline touches or crosses the box).
        """
        return float(polyline_clearance(self.tensors(), _tensor(X), rounds))

    def segments_clearance(self, P0: Any, P1: Any, rounds: int = 14) -> float:
        """Minimum signed distance to the box over the segments ``[P0[i], P1[i]]`` (shape ``(m, n)`` each)."""
        return float(segments_clearance(self.tensors(), _tensor(P0), _tensor(P1), rounds))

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
    """A uniformly random rotation matrix (det +1), shape ``(n, n)``, drawn from ``rng``."""
    if n == 2:
        a = rng.uniform(0.0, 2.0 * np.pi)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Q, R = np.linalg.qr(rng.standard_normal((n, n)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q
