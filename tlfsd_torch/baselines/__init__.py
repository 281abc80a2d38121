"""Baselines the paper compares TLFSD with, behind :class:`~tlfsd_torch.baselines.base.TrajectoryLearner`."""

from .base import TrajectoryLearner

__all__ = ["TrajectoryLearner"]
