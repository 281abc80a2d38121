"""Exception classes of tlfsd_torch.

Every error a user can cause is a subclass of :class:`ValueError`, so ``except ValueError``
keeps working; the specific classes let callers react to one kind of problem.
"""

from __future__ import annotations


class TLFSDError(Exception):
    """Base class of every exception raised by tlfsd_torch."""


class InputError(TLFSDError, ValueError):
    """The input is at fault (shape, size, values); the message says what to fix."""


class NoDemonstrationsError(InputError):
    """Both the successful and the failed set are empty."""


class DimensionMismatchError(InputError):
    """Demonstrations, constraints or trajectories disagree on the spatial dimension ``n``."""


class NonFiniteInputError(InputError):
    """An input holds NaN or inf."""


class TooFewPointsError(InputError):
    """A demonstration or the requested resolution has fewer points than the method needs."""


class ConstraintError(InputError):
    """A constraint index is out of range, or a constraint point has the wrong size."""


class IndefiniteObjectiveError(InputError):
    """The objective has no minimum (its Hessian is indefinite) and strict mode forbids repairing it.

    Attributes
    ----------
    eta : float
        The failure weight that was asked for.
    eta_critical : float
        The largest failure weight for which the objective is bounded below (``eta*``).
    """

    def __init__(self, message: str, eta: float = float("nan"), eta_critical: float = float("nan")):
        super().__init__(message)
        self.eta = eta
        self.eta_critical = eta_critical


class RefitRequiredError(InputError):
    """A setting was changed after ``fit`` that only the raw demonstrations can honour (e.g.
    ``n_points``, ``resample``): build a new model with it and fit again."""


class NotPositiveDefiniteError(TLFSDError, ValueError):
    """A matrix handed to the banded Cholesky solver is not positive definite."""


class NotFittedError(TLFSDError, RuntimeError):
    """A model method that needs ``fit`` was called before it."""


__all__ = [
    "TLFSDError",
    "InputError",
    "NoDemonstrationsError",
    "DimensionMismatchError",
    "NonFiniteInputError",
    "TooFewPointsError",
    "ConstraintError",
    "IndefiniteObjectiveError",
    "RefitRequiredError",
    "NotPositiveDefiniteError",
    "NotFittedError",
]
