"""Exceptions and warnings of :mod:`tlfsd_torch.datasets`.

Every error is a :class:`tlfsd_torch.errors.InputError` (hence a ``ValueError``): the dataset or the
arguments are what the caller has to change, and the message says how.
"""

from __future__ import annotations

from ..errors import InputError, NoDemonstrationsError

__all__ = ["DatasetError", "DatasetNotFoundError", "MissingFeatureError", "ColumnSelectionError", "NoLabelSourceError",
           "EpisodeSelectionError", "NoEpisodesError", "MissingLabelError", "DatasetWarning", "OneLabelWarning"]


class DatasetError(InputError):
    """A LeRobot dataset cannot be used as asked; the message says what to change."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """The root is not a (complete, v3.0) LeRobot dataset on disk."""


class MissingFeatureError(DatasetError, KeyError):
    """The requested feature (positions or label) is not in the dataset, or is not a 1-D numeric vector."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ColumnSelectionError(DatasetError):
    """The column selection names entries the feature does not have (bad names or indices)."""


class NoLabelSourceError(DatasetError):
    """No way to tell successful from failed episodes: the label feature is missing and no rule was given."""


class EpisodeSelectionError(DatasetError):
    """An episode filter or label list names episodes the dataset does not have."""


class NoEpisodesError(DatasetError, NoDemonstrationsError):
    """No episode is left after filtering, labelling and cropping: nothing to fit."""


class MissingLabelError(DatasetError, NoDemonstrationsError):
    """``require_both=True`` and one of the two sets (successful / failed) is empty."""


class DatasetWarning(UserWarning):
    """Something in the dataset was skipped or is unusual; the data were still loaded."""


class OneLabelWarning(DatasetWarning):
    """Every selected episode has the same label (allowed: a successful-only or failed-only fit)."""
