"""tlfsd_torch: learning trajectories from successful and failed demonstrations (TLFSD) in PyTorch.

The core (GMM, GMR, objective, banded solver, model) imports nothing from the integrations.

>>> from tlfsd_torch import TLFSD
>>> model = TLFSD(n_points=50).fit(successful=demos_ok, failed=demos_bad)      # doctest: +SKIP
>>> X, info = model.reproduce({0: start, -1: goal}, return_info=True)          # doctest: +SKIP
"""

from .errors import (
    ConstraintError,
    DimensionMismatchError,
    IndefiniteObjectiveError,
    InputError,
    NoDemonstrationsError,
    NonFiniteInputError,
    NotFittedError,
    NotPositiveDefiniteError,
    TLFSDError,
    TooFewPointsError,
)
from .model import TLFSD, Encoding

__version__ = "0.1.0"

# Importing the package registers the Gymnasium environments (tlfsd_torch/PointReach2D-v0, ...) where
# gymnasium is installed; the core never needs it.
import importlib.util as _ilu  # noqa: E402

if _ilu.find_spec("gymnasium") is not None:
    from .envs import register_envs as _register_envs  # noqa: E402

    _register_envs()

__all__ = [
    "TLFSD",
    "Encoding",
    "TLFSDError",
    "InputError",
    "NoDemonstrationsError",
    "DimensionMismatchError",
    "NonFiniteInputError",
    "TooFewPointsError",
    "ConstraintError",
    "IndefiniteObjectiveError",
    "NotPositiveDefiniteError",
    "NotFittedError",
    "__version__",
]
