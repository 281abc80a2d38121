"""Baselines the paper compares TLFSD with, behind :class:`~tlfsd_torch.baselines.base.TrajectoryLearner`.

- :class:`~tlfsd_torch.baselines.dmp.DMP`: discrete DMP, Pastor et al. 2009 (start/goal adaptation).
- :class:`~tlfsd_torch.baselines.lte.LTE`: Laplacian Trajectory Editing, Nierhoff et al. 2016.
- :class:`~tlfsd_torch.baselines.gmr_wem.GMRwEM`: GMM/GMR with weighted EM, Argall et al. 2010.
- :class:`~tlfsd_torch.baselines.nearest.NearestDemo`: the nearest successful demo, warped through
  the constraints (a single-demo baseline).
"""

from .base import TrajectoryLearner
from .dmp import DMP
from .gmr_wem import GMRwEM, paper_wem_weights
from .lte import LTE
from .nearest import NearestDemo

__all__ = ["TrajectoryLearner", "DMP", "LTE", "GMRwEM", "paper_wem_weights", "NearestDemo"]
