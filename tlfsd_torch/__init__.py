"""tlfsd_torch: learning trajectories from successful and failed demonstrations (TLFSD) in PyTorch.

The core (GMM, GMR, objective, banded solver, model) imports nothing from the integrations.
Importing the package has no side effects: it registers no Gymnasium environments and does not
import gymnasium (import :mod:`tlfsd_torch.envs` for those).

>>> from tlfsd_torch import TLFSD
>>> model = TLFSD(n_points=50).fit(successful=demos_ok, failed=demos_bad)      # doctest: +SKIP
>>> X, info = model.reproduce({0: start, -1: goal}, return_info=True)          # doctest: +SKIP
"""

from . import compat, errors
from .config import TLFSDConfig
from .errors import *  # noqa: F403  (the exception classes, errors.__all__)
from .model import TLFSD, Encoding

__version__ = "0.1.0"

compat.install()  # old module names (tlfsd_torch.solver, ...) stay importable

__all__ = ["TLFSD", "TLFSDConfig", "Encoding", *errors.__all__, "__version__"]
