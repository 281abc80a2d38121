"""The small interface every trajectory learner in tlfsd_torch shares (TLFSD and the baselines).

A learner is fitted on demonstrations and reproduces a trajectory under point constraints::

    learner.fit(successful=[...], failed=[...])        # sequences of (T_i, n) array-likes
    X = learner.reproduce({0: start, -1: goal})        # Tensor (n_points, n)
    X = learner.reproduce({0: starts_Bxn, -1: goal})   # Tensor (B, n_points, n)

``failed`` may be ignored by methods that cannot use it (DMP, LTE); they say so in their docstring.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from torch import Tensor

__all__ = ["TrajectoryLearner"]


@runtime_checkable
class TrajectoryLearner(Protocol):
    """Fit on demonstrations, reproduce under ``{time index: point}`` constraints."""

    n_points: int

    def fit(self, successful: Any = None, failed: Any = None) -> TrajectoryLearner: ...

    def reproduce(self, constraints: dict | None = None) -> Tensor: ...
