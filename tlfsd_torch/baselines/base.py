"""The small interface every trajectory learner in tlfsd_torch shares (TLFSD and the baselines).

A learner is fitted on demonstrations and reproduces a trajectory under point constraints::

    learner.fit(successful=[...], failed=[...])        # sequences of (T_i, n) array-likes
    X = learner.reproduce({0: start, -1: goal})        # Tensor (n_points, n)
    X = learner.reproduce({0: starts_Bxn, -1: goal})   # Tensor (B, n_points, n)

``failed`` may be ignored by methods that cannot use it (DMP, LTE); they say so in their docstring.

Learners that adapt only the ends (DMP, GMR-wEM's ``"shift"`` mode) read their constraint dict with
:func:`parse_start_goal`: a start at index 0 and a goal at index -1 (or ``n_points - 1``), each a
point ``(n,)`` or a batch ``(B, n)`` in data units.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from ..errors import ConstraintError, NonFiniteInputError

__all__ = ["TrajectoryLearner", "StartGoal", "parse_start_goal", "constraint_point"]


@runtime_checkable
class TrajectoryLearner(Protocol):
    """Fit on demonstrations, reproduce under ``{time index: point}`` constraints."""

    n_points: int

    def fit(self, successful: Any = None, failed: Any = None) -> TrajectoryLearner: ...

    def reproduce(self, constraints: dict | None = None) -> Tensor: ...


@dataclass
class StartGoal:
    """Start and goal read from a constraint dict.

    Attributes
    ----------
    start, goal : Tensor or None
        Shape (n,) or (B, n), data units; ``None`` where the dict gives none.
    batched : bool
        Whether either was given with a batch dimension (the reproduction keeps it).
    """

    start: Tensor | None
    goal: Tensor | None
    batched: bool


def constraint_point(value: Any, n: int, key: Any, *, dtype: torch.dtype, device=None) -> Tensor:
    """One constraint value as a tensor of shape (n,) or (B, n), finite.

    Raises :class:`~tlfsd_torch.errors.ConstraintError` for another shape and
    :class:`~tlfsd_torch.errors.NonFiniteInputError` for NaN or inf; ``key`` names it in the messages.
    """
    v = torch.as_tensor(value, dtype=dtype, device=device)
    if v.dim() == 0 or v.dim() > 2 or v.shape[-1] != n:
        raise ConstraintError(f"constraint at index {key} must have shape ({n},) or (B, {n}), got {tuple(v.shape)}")
    if not bool(torch.isfinite(v).all()):
        raise NonFiniteInputError(f"constraint at index {key} holds NaN or inf")
    return v


def parse_start_goal(constraints: dict | None, n_points: int, n: int, *, learner: str, dtype: torch.dtype,
                     device=None) -> StartGoal:
    """Read ``{0: start, -1: goal}`` (``n_points - 1`` also means the goal).

    Parameters
    ----------
    constraints : dict or None
        ``{time index: point}``; points (n,) or (B, n).
    n_points : int
        Length of the reproduction.
    n : int
        Spatial dimension.
    learner : str
        How the messages name the learner (e.g. ``"a DMP"``).
    dtype, device
        Of the returned points.

    Raises
    ------
    ConstraintError
        Another index, a bad shape, or batched start and goal of different sizes (neither 1).
    """
    start = goal = None
    batched = False
    for key, value in (constraints or {}).items():
        try:
            i = int(key)
        except (TypeError, ValueError) as e:
            raise ConstraintError(f"constraint index {key!r} is not an integer") from e
        if i not in (0, -1, n_points - 1):
            raise ConstraintError(f"constraint index {key!r}: {learner} takes a start (index 0) and a goal (index -1 "
                                  f"or {n_points - 1}) only, no via-points")
        v = constraint_point(value, n, key, dtype=dtype, device=device)
        batched |= v.dim() == 2
        if i == 0:
            start = v
        else:
            goal = v
    if start is not None and goal is not None and start.dim() == 2 and goal.dim() == 2 \
            and start.shape[0] != goal.shape[0] and 1 not in (start.shape[0], goal.shape[0]):
        raise ConstraintError(f"start batch {start.shape[0]} and goal batch {goal.shape[0]} differ")
    return StartGoal(start=start, goal=goal, batched=batched)
