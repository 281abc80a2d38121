"""The labelled task with a hidden box obstacle, and its success test (:class:`Task`).

The success test of a reproduction ``X`` (``(T, n)``, a polyline) is :meth:`Task.is_good`: it
misses the box (no point inside, no segment crossing it, checked exactly with
:mod:`tlfsd_torch.geometry`), stays within ``1.3 x`` the largest excursion of the successful
demos from their chord (:func:`chord_excursion`), and meets the task's start and goal constraints
to ``1e-6 * scale``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConstraintError, DimensionMismatchError, InputError, NonFiniteInputError
from ..geometry import Box

__all__ = ["Task", "chord_excursion", "as_points"]


def as_points(X: Any, n: int, what: str = "X") -> np.ndarray:
    """``X`` as a float64 array of points, shape ``(T, n)`` (a single point ``(n,)`` becomes ``(1, n)``).

    Raises
    ------
    DimensionMismatchError
        The points are not ``n``-dimensional.
    NonFiniteInputError
        ``X`` holds NaN or inf.
    """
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


def chord_excursion(X: np.ndarray) -> float:
    """Largest distance of the points of ``X`` (shape ``(T, n)``) from the chord segment ``[X[0], X[-1]]``.

    In the units of ``X``; 0 for a straight line. When ``X[0] == X[-1]``, the largest distance
    from ``X[0]``.
    """
    a, b = X[0], X[-1]
    ab = b - a
    L2 = float(ab @ ab)
    if L2 <= 0.0:
        return float(np.max(np.linalg.norm(X - a, axis=1)))
    t = np.clip((X - a) @ ab / L2, 0.0, 1.0)
    return float(np.max(np.linalg.norm(X - (a + t[:, None] * ab), axis=1)))


@dataclass
class Task:
    """A labelled demonstration task with a hidden box obstacle, and its success test.

    Parameters
    ----------
    kind : str
        ``"multimodal"``, ``"hazard"`` or ``"near_miss"`` (or another family's name).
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
        X = as_points(X, self.n, "trajectory")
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
        return chord_excursion(self._points(X))

    def demo_excursion(self) -> float:
        """Largest :meth:`excursion` over the successful demonstrations (task units)."""
        return max(chord_excursion(np.asarray(D, dtype=np.float64)) for D in self.successful)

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
