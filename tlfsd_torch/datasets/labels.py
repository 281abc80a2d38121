"""Label rules: how the loader tells a successful episode from a failed one (or skips it).

A rule is called once per episode with an :class:`EpisodeRecord` and returns ``True``, ``False`` or
``None``; :func:`as_rule` turns every accepted ``label=`` value into one.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from torch import Tensor

from ..errors import InputError
from .columns import BOOKKEEPING
from .errors import DatasetError, MissingFeatureError, NoLabelSourceError

__all__ = ["EpisodeRecord", "LabelRule", "FeatureLabel", "TaskLabel", "EpisodeLabel", "CallableLabel", "as_rule"]


@dataclass(frozen=True)
class EpisodeRecord:
    """What a label rule sees of one episode (the whole episode, before any ``time_range`` crop).

    Attributes
    ----------
    episode_index : int
    length : int
        Number of frames ``T``.
    tasks : tuple of str
        The episode's task strings (from ``meta.episodes["tasks"]``).
    fps : float
        Frames per second of the dataset.
    timestamps : Tensor, shape (T,)
        Seconds from the episode start (float64).
    positions : Tensor, shape (T, n)
        The selected position columns (float64).
    columns : dict of str to Tensor, shape (T, ...)
        Raw per-frame columns a rule asked for (:attr:`LabelRule.columns`), as stored.
    """

    episode_index: int
    length: int
    tasks: tuple[str, ...]
    fps: float
    timestamps: Tensor
    positions: Tensor
    columns: dict[str, Tensor] = field(default_factory=dict)


class LabelRule:
    """Base of the label rules: ``rule(record) -> True`` (successful), ``False`` (failed) or ``None`` (skip).

    :attr:`columns` lists the per-frame dataset columns the rule needs (read in the same bulk read).
    """

    columns: tuple[str, ...] = ()

    def check(self, features: Mapping[str, Any], tasks: Sequence[str]) -> None:
        """Raise a :class:`DatasetError` when the rule cannot work on this dataset (called once)."""

    def __call__(self, record: EpisodeRecord) -> bool | None:  # pragma: no cover - abstract
        raise NotImplementedError


class FeatureLabel(LabelRule):
    """Label from a per-frame boolean (or 0/1) feature, by default ``next.success``.

    Parameters
    ----------
    feature : str
        Per-frame feature, e.g. ``"next.success"``, shape ``(1,)`` or ``()``.
    reduce : {"any", "last", "all"}
        How frames make the episode label: successful if true on any frame (LeRobot's convention),
        on the last frame, or on every frame.
    """

    def __init__(self, feature: str = "next.success", reduce: str = "any"):
        if reduce not in ("any", "last", "all"):
            raise InputError(f"FeatureLabel.reduce must be 'any', 'last' or 'all', got {reduce!r}")
        self.feature = feature
        self.reduce = reduce
        self.columns = (feature,)

    def check(self, features: Mapping[str, Any], tasks: Sequence[str]) -> None:
        if self.feature not in features:
            shown = sorted(k for k in features if k not in BOOKKEEPING)
            raise NoLabelSourceError(
                f"the dataset has no {self.feature!r} feature to read labels from (features: {shown}); choose a "
                f"rule: label=TaskLabel(successful=...), EpisodeLabel(successful=[...]), a {{episode: bool}} dict, "
                f"or a callable (CLI: --label task-success:REGEX | episodes-success:0,2 | feature:NAME). "
                f"Task strings in this dataset: {list(tasks)[:8]}")
        shape = tuple(features[self.feature].get("shape") or ())
        if int(np.prod(shape)) != 1:
            raise NoLabelSourceError(f"label feature {self.feature!r} has shape {shape}; it must hold one value "
                                     "per frame (shape (1,))")

    def __call__(self, record: EpisodeRecord) -> bool:
        v = record.columns[self.feature].reshape(record.length, -1)[:, 0] != 0
        if self.reduce == "last":
            return bool(v[-1])
        return bool(v.all() if self.reduce == "all" else v.any())

    def __repr__(self) -> str:
        return f"FeatureLabel({self.feature!r}, reduce={self.reduce!r})"


def _matcher(spec: str | Collection[str] | None) -> Callable[[str], bool] | None:
    if spec is None:
        return None
    if isinstance(spec, str):
        rx = re.compile(spec)
        return lambda s: rx.search(s) is not None
    exact = set(spec)
    return lambda s: s in exact


def _two_set_label(in_successful: bool, in_failed: bool, has_successful: bool, has_failed: bool) -> bool | None:
    """The label by a rule with a successful and/or a failed set (:class:`TaskLabel`, :class:`EpisodeLabel`).

    In a set: that label (successful first). In neither: the other label when only one set is given,
    ``None`` (skipped) when both are.
    """
    if in_successful:
        return True
    if in_failed:
        return False
    if not has_successful:
        return True
    if not has_failed:
        return False
    return None


class TaskLabel(LabelRule):
    """Label from the episode's task strings.

    Parameters
    ----------
    successful, failed : str (regular expression, ``re.search``) or collection of exact strings, optional
        An episode whose task matches ``successful`` is successful, one matching ``failed`` is failed.
        With only one of them given, every other episode gets the other label; with both, episodes
        matching neither are skipped (with a :class:`DatasetWarning`).
    """

    def __init__(self, successful: str | Collection[str] | None = None, failed: str | Collection[str] | None = None):
        if successful is None and failed is None:
            raise InputError("TaskLabel needs a successful and/or a failed pattern")
        self.successful, self.failed = successful, failed
        self._s, self._f = _matcher(successful), _matcher(failed)

    def __call__(self, record: EpisodeRecord) -> bool | None:
        s = self._s is not None and any(self._s(t) for t in record.tasks)
        f = self._f is not None and any(self._f(t) for t in record.tasks)
        if s and f:
            raise DatasetError(f"episode {record.episode_index} has tasks {list(record.tasks)} matching both the "
                               f"successful ({self.successful!r}) and the failed ({self.failed!r}) pattern")
        return _two_set_label(s, f, self._s is not None, self._f is not None)

    def __repr__(self) -> str:
        return f"TaskLabel(successful={self.successful!r}, failed={self.failed!r})"


class EpisodeLabel(LabelRule):
    """Label by episode index.

    Parameters
    ----------
    successful, failed : collection of int, optional
        Episode indices of each set. With only one given, every other episode gets the other label;
        with both, other episodes are skipped.
    """

    def __init__(self, successful: Collection[int] | None = None, failed: Collection[int] | None = None):
        if successful is None and failed is None:
            raise InputError("EpisodeLabel needs successful and/or failed episode indices")
        self.successful = None if successful is None else {int(i) for i in successful}
        self.failed = None if failed is None else {int(i) for i in failed}
        if self.successful and self.failed and self.successful & self.failed:
            raise InputError(f"episodes {sorted(self.successful & self.failed)} are listed as both successful "
                             "and failed")

    def named(self) -> set[int]:
        return (self.successful or set()) | (self.failed or set())

    def __call__(self, record: EpisodeRecord) -> bool | None:
        e = record.episode_index
        return _two_set_label(self.successful is not None and e in self.successful,
                              self.failed is not None and e in self.failed,
                              self.successful is not None, self.failed is not None)

    def __repr__(self) -> str:
        s = None if self.successful is None else sorted(self.successful)
        f = None if self.failed is None else sorted(self.failed)
        return f"EpisodeLabel(successful={s}, failed={f})"


class CallableLabel(LabelRule):
    """Wrap ``fn(record: EpisodeRecord) -> bool | None``; ``columns`` names extra per-frame columns it reads."""

    def __init__(self, fn: Callable[[EpisodeRecord], bool | None], columns: Sequence[str] = ()):
        self.fn = fn
        self.columns = tuple(columns)

    def check(self, features: Mapping[str, Any], tasks: Sequence[str]) -> None:
        missing = [c for c in self.columns if c not in features]
        if missing:
            raise MissingFeatureError(f"the label callable asks for columns {missing} the dataset does not have")

    def __call__(self, record: EpisodeRecord) -> bool | None:
        out = self.fn(record)
        return None if out is None else bool(out)

    def __repr__(self) -> str:
        return f"CallableLabel({getattr(self.fn, '__name__', self.fn)!r})"


def as_rule(label: Any) -> LabelRule:
    if label is None or (isinstance(label, str) and label == "auto"):
        return FeatureLabel("next.success")
    if isinstance(label, LabelRule):
        return label
    if isinstance(label, str):
        return FeatureLabel(label)
    if isinstance(label, Mapping):
        s = [int(k) for k, v in label.items() if v]
        f = [int(k) for k, v in label.items() if not v]
        return EpisodeLabel(successful=s, failed=f)
    if callable(label):
        return CallableLabel(label)
    raise InputError(f"label must be 'auto', a feature name, a LabelRule, a {{episode: bool}} mapping or a callable; "
                     f"got {type(label).__name__}")
