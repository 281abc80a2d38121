"""LeRobot datasets (v3.0 format): load labelled episodes for :class:`~tlfsd_torch.TLFSD`, export new ones.

Everything goes through the real ``lerobot`` package (:class:`lerobot.datasets.lerobot_dataset.LeRobotDataset`),
imported lazily: ``import tlfsd_torch`` never needs it; the functions here raise an :class:`ImportError`
naming the ``lerobot`` extra when it is missing. Tested with lerobot 0.7.1 (Python 3.12) and 0.4.4
(Python 3.11); see ``data/README.md``.

Loading (:func:`load_labelled_episodes`) reads every needed column of the whole dataset in one bulk
read (``hf_dataset.select_columns([...]).with_format("torch")``) and slices it per episode with
``meta.episodes["dataset_from_index"/"dataset_to_index"]``; it never indexes ``ds[i]`` frame by frame
(that is ~40x slower and decodes every feature of every frame).

>>> eps = load_labelled_episodes("data/reaching_2d_obstacle")             # doctest: +SKIP
>>> model = TLFSD(n_points=100).fit(eps.successful, eps.failed)               # doctest: +SKIP
>>> model = fit_from_dataset("data/pushing_3d_drawer", columns=slice(0, 3))  # doctest: +SKIP
>>> export_dataset("out/repro", "me/repro", [X1, X2], [True, False], fps=30)  # doctest: +SKIP

Dtypes: positions are returned in the library's float64 (exactly the stored float32 values); the
exporter stores float32, so a float64 trajectory comes back rounded to float32 (relative error
<= 6e-8), and a float32 one comes back bit for bit.

Label rules (``label=`` of the loader): an episode is *successful* or *failed* (or skipped):

- ``"auto"`` (default) or a feature name such as ``"next.success"``: :class:`FeatureLabel`, the
  episode is successful when the per-frame feature is true on any frame (LeRobot's convention for
  ``next.success``);
- :class:`TaskLabel`: by the episode's task strings (regular expressions or exact strings);
- :class:`EpisodeLabel` or a ``{episode_index: bool}`` mapping: by episode index;
- a callable ``f(record: EpisodeRecord) -> bool | None`` (``None`` skips the episode).

Exported layout (:func:`export_dataset`), per frame ``t`` of an episode with positions ``X`` ``(T, n)``:

- ``observation.state`` ``(n,)`` float32: ``X[t]``;
- ``action`` ``(n,)`` float32: the next target ``X[t + 1]`` (the last frame repeats ``X[T - 1]``);
- ``next.success`` ``(1,)`` bool: the episode's label, on the last frame only
  (``success_frames="last"``, LeRobot's convention: success is reached at the end) or on every
  frame (``"all"``); false throughout for a failed episode. The loader's ``any()`` rule reads
  either back;
- ``next.done`` ``(1,)`` bool: true on the last frame;
- ``observation.joints`` ``(J,)`` float32 (``joints_feature``), when ``joints`` is given;
- ``timestamp = frame_index / fps`` (seconds), written by lerobot; the task string.
"""

from __future__ import annotations

import json
import re
import shutil
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NoDemonstrationsError, NonFiniteInputError, TooFewPointsError

__all__ = [
    "DatasetError",
    "DatasetNotFoundError",
    "MissingFeatureError",
    "ColumnSelectionError",
    "NoLabelSourceError",
    "EpisodeSelectionError",
    "NoEpisodesError",
    "MissingLabelError",
    "DatasetWarning",
    "OneLabelWarning",
    "EpisodeRecord",
    "LabelRule",
    "FeatureLabel",
    "TaskLabel",
    "EpisodeLabel",
    "CallableLabel",
    "LabelledEpisodes",
    "load_labelled_episodes",
    "fit_from_dataset",
    "EpisodeDataset",
    "collate_episodes",
    "export_dataset",
    "open_dataset",
    "parse_columns",
    "default_names",
]

LEROBOT_HINT = "install the lerobot extra: pip install 'tlfsd_torch[lerobot]' (lerobot>=0.4.4 with its dataset deps)"


# --------------------------------------------------------------------------------------------------
# Errors and warnings (all input errors are tlfsd_torch.errors.InputError, hence ValueError)
# --------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------
# lerobot access (lazy, version-tolerant)
# --------------------------------------------------------------------------------------------------


def _lerobot_dataset_class() -> type:
    """``LeRobotDataset``, from its current module (0.4 - 0.7) or the pre-0.4 ``lerobot.common`` one."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as first:
        try:
            from lerobot.common.datasets.lerobot_dataset import LeRobotDataset  # lerobot < 0.4
        except ImportError:
            raise ImportError(f"tlfsd_torch.datasets needs lerobot: {LEROBOT_HINT} ({first})") from first
    return LeRobotDataset


def _as_list(x: Any) -> list:
    """A column of ``meta.episodes`` as a plain list (datasets.Column, list, ndarray or pandas)."""
    if hasattr(x, "tolist"):
        return x.tolist()
    return list(x)


def open_dataset(root: str | Path, repo_id: str | None = None) -> Any:
    """Open a local LeRobot v3.0 dataset read-only, without ever contacting the hub.

    Parameters
    ----------
    root : str or Path
        The folder that holds ``meta/info.json`` and ``data/``.
    repo_id : str, optional
        Its repository id (only a label for a local dataset; default ``"local/<folder name>"``).

    Returns
    -------
    LeRobotDataset

    Raises
    ------
    DatasetNotFoundError
        ``root`` is missing, is not a dataset root, has no data files, or is not format v3.0.
        Checked *before* lerobot is called, because lerobot falls back to downloading from the hub
        when local files are missing.
    """
    root = Path(root).expanduser()
    if not root.is_dir():
        raise DatasetNotFoundError(f"no dataset folder at {str(root)!r}; pass the folder that holds meta/ and data/")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetNotFoundError(
            f"{str(root)!r} is not a LeRobot dataset root: it has no meta/info.json "
            "(pass the folder that holds meta/ and data/, not a parent or a sub-folder)")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetNotFoundError(f"{str(info_path)!r} is not readable JSON: {e}") from e
    version = str(info.get("codebase_version", "?"))
    if not version.startswith("v3"):
        raise DatasetNotFoundError(
            f"{str(root)!r} is a LeRobot dataset of format {version}; tlfsd_torch reads v3.0 "
            "(convert it with lerobot's convert_dataset_v21_to_v30 script)")
    if not any((root / "data").glob("**/*.parquet")):
        raise DatasetNotFoundError(
            f"{str(root)!r} has no data/**/*.parquet files: the dataset is incomplete "
            "(was it written without finalize(), or only its meta/ copied?)")
    cls = _lerobot_dataset_class()
    try:
        return cls(repo_id or f"local/{root.name}", root=root)
    except Exception as e:  # lerobot's own errors vary by version; keep the cause attached
        raise DatasetNotFoundError(f"lerobot could not open the dataset at {str(root)!r}: {e}") from e


def _feature_names(spec: Mapping[str, Any]) -> list[str] | None:
    """The entry names of a 1-D feature: a list, or LeRobot's older ``{"motors": [...]}`` form."""
    names = spec.get("names")
    if names is None:
        return None
    if isinstance(names, Mapping):
        vals = [v for v in names.values() if isinstance(v, list | tuple)]
        names = vals[0] if len(vals) == 1 else None
    if isinstance(names, list | tuple) and all(isinstance(s, str) for s in names):
        return list(names)
    return None


def parse_columns(text: str | None) -> slice | list[int] | list[str] | None:
    """Parse a column selection as written on a command line.

    ``"0:3"`` -> ``slice(0, 3)``; ``"0,2"`` -> ``[0, 2]``; ``"x,y"`` -> ``["x", "y"]``; ``""`` or
    ``None`` -> ``None`` (all columns).
    """
    if text is None or not text.strip():
        return None
    text = text.strip()
    if ":" in text and all(p.strip().lstrip("-").isdigit() or not p.strip() for p in text.split(":")):
        parts = [int(p) if p.strip() else None for p in text.split(":")]
        if len(parts) > 3:
            raise ColumnSelectionError(f"bad column slice {text!r}; write start:stop[:step], e.g. 0:3")
        return slice(*parts)
    items = [p.strip() for p in text.split(",") if p.strip()]
    if all(p.lstrip("-").isdigit() for p in items):
        return [int(p) for p in items]
    return items


def _select_columns(columns: Any, n: int, names: list[str] | None, feature: str) -> list[int]:
    """Indices into a length-``n`` feature for a selection (None, slice, ints or names)."""
    if columns is None:
        return list(range(n))
    if isinstance(columns, str):
        columns = [columns]
    if isinstance(columns, slice):
        idx = list(range(n))[columns]
    elif isinstance(columns, Sequence | np.ndarray | Tensor):
        cols = list(columns.tolist() if hasattr(columns, "tolist") else columns)
        if all(isinstance(c, str) for c in cols):
            if names is None:
                raise ColumnSelectionError(
                    f"feature {feature!r} has no entry names in the dataset's info.json, so columns cannot be "
                    f"chosen by name ({cols}); choose them by index (0..{n - 1}) or a slice")
            unknown = [c for c in cols if c not in names]
            if unknown:
                raise ColumnSelectionError(
                    f"feature {feature!r} has no entries named {unknown}; its names are {names}")
            idx = [names.index(c) for c in cols]
        elif all(isinstance(c, int | np.integer) and not isinstance(c, bool) for c in cols):
            bad = [c for c in cols if not -n <= c < n]
            if bad:
                raise ColumnSelectionError(
                    f"column indices {bad} are out of range for feature {feature!r} of size {n}")
            idx = [int(c) % n for c in cols]
        else:
            raise ColumnSelectionError(f"columns must be all names or all integer indices, got {cols!r}")
    else:
        raise ColumnSelectionError(
            f"columns must be None, a slice, a sequence of indices or of names; got {type(columns).__name__}")
    if not idx:
        raise ColumnSelectionError(f"the column selection {columns!r} selects no entry of feature {feature!r} "
                                   f"(size {n})")
    return idx


# --------------------------------------------------------------------------------------------------
# Label rules
# --------------------------------------------------------------------------------------------------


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
            shown = sorted(k for k in features if k not in _BOOKKEEPING)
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


def _as_rule(label: Any) -> LabelRule:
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


# bookkeeping columns every LeRobot dataset has (not candidates for positions)
_BOOKKEEPING = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


# --------------------------------------------------------------------------------------------------
# Loader
# --------------------------------------------------------------------------------------------------


@dataclass
class LabelledEpisodes:
    """Successful and failed demonstrations read from a LeRobot dataset, ready for ``TLFSD.fit``.

    Attributes
    ----------
    successful, failed : list of Tensor, each shape (T_i, n)
        Positions of each episode (selected columns, after the time crop), float64 by default, in
        the dataset's units; lengths differ.
    successful_episodes, failed_episodes : list of int
        Their ``episode_index`` values, in the same order.
    fps : float
        The dataset's frames per second.
    feature : str
        The feature the positions came from.
    columns : list of int
        The selected entries of that feature.
    names : list of str or None
        Names of the selected entries (from the feature's ``names``).
    tasks : dict of int to tuple of str
        Task strings of every loaded episode.
    skipped : list of int
        Episodes the label rule left out (``None``), or dropped for non-finite values or length.
    root : Path
    repo_id : str
    """

    successful: list[Tensor]
    failed: list[Tensor]
    successful_episodes: list[int]
    failed_episodes: list[int]
    fps: float
    feature: str
    columns: list[int]
    names: list[str] | None
    tasks: dict[int, tuple[str, ...]]
    skipped: list[int]
    root: Path
    repo_id: str

    @property
    def n_dims(self) -> int:
        """Spatial dimension ``n`` of the positions."""
        return len(self.columns)

    def __len__(self) -> int:
        return len(self.successful) + len(self.failed)

    def episodes(self) -> list[tuple[int, Tensor, bool]]:
        """``(episode_index, positions (T_i, n), successful)`` of every episode, by episode index."""
        items = [(e, X, True) for e, X in zip(self.successful_episodes, self.successful, strict=True)]
        items += [(e, X, False) for e, X in zip(self.failed_episodes, self.failed, strict=True)]
        return sorted(items, key=lambda t: t[0])

    def fit_kwargs(self) -> dict[str, list[Tensor]]:
        """``{"successful": ..., "failed": ...}`` for ``model.fit(**eps.fit_kwargs())``."""
        return {"successful": self.successful, "failed": self.failed}

    def __repr__(self) -> str:
        return (f"LabelledEpisodes({self.repo_id!r}: {len(self.successful)} successful, {len(self.failed)} failed, "
                f"feature={self.feature!r} columns={self.names or self.columns}, fps={self.fps:g})")


def load_labelled_episodes(
    root: str | Path,
    repo_id: str | None = None,
    *,
    feature: str = "observation.state",
    columns: slice | Sequence[int] | Sequence[str] | str | None = None,
    label: Any = "auto",
    episodes: Sequence[int] | Callable[[dict], bool] | None = None,
    time_range: tuple[float | None, float | None] | None = None,
    nonfinite: str = "raise",
    require_both: bool = False,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    progress: bool = False,
) -> LabelledEpisodes:
    """Read the successful and failed demonstrations of a local LeRobot v3.0 dataset.

    Parameters
    ----------
    root : str or Path
        Dataset folder (holds ``meta/`` and ``data/``). Never downloads: a wrong root is an error.
    repo_id : str, optional
        Repository id, a label only (default ``"local/<folder name>"``).
    feature : str
        Per-frame 1-D feature holding positions (default ``"observation.state"``).
    columns : None, slice, sequence of int, sequence of str, or str
        Entries of ``feature`` to use: all (``None``), a slice (``slice(0, 3)``: the first 3), indices,
        or names from the feature's ``names`` in ``meta/info.json``.
    label : "auto", str, LabelRule, mapping or callable
        How episodes are labelled (see the module docstring); ``"auto"`` reads ``next.success``.
    episodes : sequence of int or callable, optional
        Only these episode indices, or those whose metadata row ``{"episode_index", "length",
        "tasks"}`` the callable accepts.
    time_range : (t0, t1), optional
        Keep frames with ``t0 <= timestamp <= t1`` (seconds from each episode's start; ``None``
        leaves a side open). The label is read from the whole episode.
    nonfinite : {"raise", "drop"}
        An episode with NaN/inf positions raises :class:`~tlfsd_torch.errors.NonFiniteInputError`,
        or is dropped with a :class:`DatasetWarning`.
    require_both : bool
        Raise :class:`MissingLabelError` instead of warning (:class:`OneLabelWarning`) when one set is empty.
    dtype, device
        Of the returned tensors (float64 on CPU by default).
    progress : bool
        Show a tqdm bar on stderr: its note says the step (opening the dataset, which imports lerobot,
        reading the columns), then it counts the episodes as they are labelled.

    Returns
    -------
    LabelledEpisodes

    Raises
    ------
    DatasetNotFoundError, MissingFeatureError, ColumnSelectionError, NoLabelSourceError,
    EpisodeSelectionError, NoEpisodesError, MissingLabelError, NonFiniteInputError
        All subclasses of :class:`~tlfsd_torch.errors.InputError` (``ValueError``).
    """
    from tqdm.auto import tqdm

    if nonfinite not in ("raise", "drop"):
        raise InputError(f"nonfinite must be 'raise' or 'drop', got {nonfinite!r}")
    with tqdm(desc="load", unit="episode", disable=not progress, leave=False) as bar:
        bar.set_postfix_str("open (imports lerobot)")
        ds = open_dataset(root, repo_id)
        meta = ds.meta
        features = dict(meta.features)
        fps = float(meta.fps)
        root = Path(root).expanduser()
        repo_id = repo_id or f"local/{root.name}"
        width, idx, names = _position_columns(features, feature, columns, root)
        table = _episode_table(meta, root)
        rule = _as_rule(label)
        _check_rule(rule, features, table)
        keep = _filter_episodes(episodes, table, root)
        bar.set_postfix_str("read columns")
        frames = _read_frames(ds, feature, width, idx, rule.columns, dtype, device)
        split = _label_episodes(frames, table, keep, rule, fps, time_range, nonfinite, root, feature, bar)
    skipped = _check_split(split, rule, root, episodes, time_range, require_both)
    return LabelledEpisodes(split.successful, split.failed, split.successful_ids, split.failed_ids, fps, feature, idx,
                            names, split.tasks, skipped, root, repo_id)


# The loader's steps. Warnings name the caller of load_labelled_episodes (``stacklevel`` counts the steps' frames).


def _position_columns(
    features: Mapping[str, Any], feature: str, columns: Any, root: Path
) -> tuple[int, list[int], list[str] | None]:
    """Check that ``feature`` is a 1-D numeric feature; return its width, the selected indices and their names."""
    if feature not in features:
        shown = sorted(k for k in features if k not in _BOOKKEEPING)
        raise MissingFeatureError(f"dataset {str(root)!r} has no feature {feature!r}; its features are {shown} "
                                  f"(pass feature=... / --feature)")
    spec = features[feature]
    shape = tuple(spec.get("shape") or ())
    if spec.get("dtype") in ("image", "video", "string") or len(shape) != 1:
        raise MissingFeatureError(f"feature {feature!r} is a {spec.get('dtype')} of shape {shape}; positions must be a "
                                  "1-D numeric vector per frame (shape (n,))")
    idx = _select_columns(columns, shape[0], _feature_names(spec), feature)
    all_names = _feature_names(spec)
    names = [all_names[i] for i in idx] if all_names is not None else None
    return shape[0], idx, names


@dataclass(frozen=True)
class _EpisodeTable:
    """The per-episode metadata the loader uses, one entry per episode in dataset order."""

    ids: list[int]
    starts: list[int]  # first absolute frame index ("dataset_from_index")
    stops: list[int]  # one past the last ("dataset_to_index")
    tasks: list[tuple[str, ...]]

    def describe(self) -> str:
        return f"it has {len(self.ids)}: {self.ids[0]}..{self.ids[-1]}"


def _episode_table(meta: Any, root: Path) -> _EpisodeTable:
    """Read the small ``meta.episodes`` table (raises :class:`NoEpisodesError` when there are none)."""
    ep_meta = meta.episodes
    if ep_meta is None or meta.total_episodes == 0:
        raise NoEpisodesError(f"dataset {str(root)!r} has no episodes")
    wanted = [c for c in ("episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks")
              if c in ep_meta.column_names]
    rows = ep_meta.select_columns(wanted)[:]
    ep_ids = [int(e) for e in _as_list(rows["episode_index"])]
    starts = [int(v) for v in _as_list(rows["dataset_from_index"])]
    stops = [int(v) for v in _as_list(rows["dataset_to_index"])]
    ep_tasks = [tuple(t) if isinstance(t, list | tuple) else (str(t),) for t in _as_list(rows.get("tasks", [()] *
                                                                                                     len(ep_ids)))]
    return _EpisodeTable(ep_ids, starts, stops, ep_tasks)


def _check_rule(rule: LabelRule, features: Mapping[str, Any], table: _EpisodeTable) -> None:
    """Let the rule check the dataset; an :class:`EpisodeLabel` must name existing episodes only."""
    rule.check(features, sorted({t for ts in table.tasks for t in ts}))
    if isinstance(rule, EpisodeLabel):
        unknown = sorted(rule.named() - set(table.ids))
        if unknown:
            raise EpisodeSelectionError(f"label lists episodes {unknown} the dataset does not have "
                                        f"({table.describe()})")


def _filter_episodes(episodes: Any, table: _EpisodeTable, root: Path) -> list[int]:
    """Positions (into ``table``) of the episodes the filter keeps, in the order to load them."""
    keep = list(range(len(table.ids)))
    if episodes is None:
        return keep
    if callable(episodes):
        keep = [k for k in keep if episodes({"episode_index": table.ids[k], "length": table.stops[k] - table.starts[k],
                                             "tasks": list(table.tasks[k])})]
    else:
        want = [int(e) for e in episodes]
        unknown = sorted(set(want) - set(table.ids))
        if unknown:
            raise EpisodeSelectionError(f"episodes {unknown} are not in dataset {str(root)!r} ({table.describe()})")
        pos = {e: k for k, e in enumerate(table.ids)}
        keep = [pos[e] for e in dict.fromkeys(want)]
    if not keep:
        raise NoEpisodesError(f"the episode filter selected no episode of dataset {str(root)!r}")
    return keep


@dataclass
class _Frames:
    """Every needed column of the whole dataset, from one bulk read."""

    data: Tensor  # (rows, n) selected position columns, in the requested dtype and device
    ts: Tensor  # (rows,) float64 timestamps
    columns: dict[str, Any]  # the extra columns a label rule asked for, whole (sliced per episode)
    row_of: Tensor | None  # absolute frame index -> row, None when rows are in absolute-index order

    def row(self, i: int) -> int:
        return i if self.row_of is None else int(self.row_of[i])


def _read_frames(ds: Any, feature: str, width: int, idx: list[int], extra: Sequence[str],
                 dtype: torch.dtype, device: torch.device | str | None) -> _Frames:
    """One bulk read of ``feature``, the timestamps, the absolute index and ``extra`` columns, as torch tensors.

    The columns come out of one arrow table (``with_format("arrow")``) as whole numpy arrays
    (:func:`_arrow_column`), in their stored dtype: 10x faster than ``with_format("torch")``, whose
    formatter walks every row of a list column, and exact for a float64 feature (which the torch
    formatter would round to float32). A column of another kind (strings, nulls, ragged lists) is read
    through ``with_format("torch")`` as before.
    """
    cols = list(dict.fromkeys([feature, "timestamp", "index", *extra]))
    table = ds.hf_dataset.select_columns(cols).with_format("arrow")[:]
    got = {c: _arrow_column(table, c) for c in cols}
    odd = [c for c, v in got.items() if v is None]
    if odd:
        got.update(ds.hf_dataset.select_columns(odd).with_format("torch")[:])
    data = got[feature].reshape(-1, width)[:, idx].to(dtype=dtype, device=device)
    ts = got["timestamp"].reshape(-1).to(torch.float64)
    abs_index = got["index"].reshape(-1)
    # rows are in absolute-index order for a full dataset (the usual case); map through 'index' otherwise
    n_rows = abs_index.numel()
    row_of = None
    if n_rows and not torch.equal(abs_index, torch.arange(n_rows, dtype=abs_index.dtype)):
        row_of = torch.full((int(abs_index.max()) + 1,), -1, dtype=torch.int64)
        row_of[abs_index] = torch.arange(n_rows)
    return _Frames(data, ts, {c: got[c] for c in extra}, row_of)


def _arrow_column(table: Any, name: str) -> Tensor | None:
    """A numeric or boolean column of a pyarrow table as one tensor ``(rows,)`` or ``(rows, width)``, or None.

    Scalars and fixed-size (or equal-length) lists of numbers/booleans without nulls keep their stored
    dtype; None for anything else (the caller reads it another way).
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(name).combine_chunks()
    rows = len(col)
    if col.null_count:
        return None
    is_list = pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type)
    if is_list:
        if not pa.types.is_fixed_size_list(col.type) and rows:
            lengths = pc.list_value_length(col)
            if pc.min(lengths).as_py() != pc.max(lengths).as_py():
                return None
        col = col.flatten()
        if col.null_count:
            return None
    if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_boolean(col.type)):
        return None
    if pa.types.is_unsigned_integer(col.type) and col.type.bit_width > 8:
        return None  # torch has no uint16/32/64 tensors of every op; let the torch formatter widen them
    arr = np.array(col.to_numpy(zero_copy_only=False))  # a writable copy (arrow's buffers are read-only)
    return torch.from_numpy(arr.reshape(rows, -1) if is_list else arr)


@dataclass
class _Split:
    """The loaded episodes by label, and those left out."""

    successful: list[Tensor] = field(default_factory=list)
    failed: list[Tensor] = field(default_factory=list)
    successful_ids: list[int] = field(default_factory=list)
    failed_ids: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)  # too short after the crop, or non-finite and dropped
    unlabelled: list[int] = field(default_factory=list)  # the rule returned None
    tasks: dict[int, tuple[str, ...]] = field(default_factory=dict)

    def add(self, e: int, X: Tensor, successful: bool, tasks: tuple[str, ...]) -> None:
        self.tasks[e] = tasks
        (self.successful if successful else self.failed).append(X)
        (self.successful_ids if successful else self.failed_ids).append(e)


def _label_episodes(frames: _Frames, table: _EpisodeTable, keep: list[int], rule: LabelRule, fps: float,
                    time_range: tuple[float | None, float | None] | None, nonfinite: str, root: Path, feature: str,
                    bar: Any) -> _Split:
    """Slice, label, crop and check every kept episode (``bar``: the loader's tqdm, one step per episode)."""
    split = _Split()
    bar.reset(total=len(keep))
    bar.set_postfix_str("label")
    for k in keep:
        bar.update()
        e, r0 = table.ids[k], frames.row(table.starts[k])
        r1 = r0 + (table.stops[k] - table.starts[k])
        X = frames.data[r0:r1]
        t = frames.ts[r0:r1] - frames.ts[r0]
        record = EpisodeRecord(e, r1 - r0, table.tasks[k], fps, t, X,
                               {c: frames.columns[c][r0:r1] for c in rule.columns})
        lab = rule(record)
        if lab is None:
            split.unlabelled.append(e)
            continue
        if time_range is not None:
            X = _crop(X, t, time_range, e)
        if X is None or not _finite_or_dropped(X, e, root, feature, nonfinite):
            split.skipped.append(e)
            continue
        split.add(e, X, lab, table.tasks[k])
    return split


def _crop(X: Tensor, t: Tensor, time_range: tuple[float | None, float | None], e: int) -> Tensor | None:
    """The frames of ``X`` with ``t`` in ``time_range`` (1e-6 s slack), or None (warned) when fewer than 2."""
    t0, t1 = time_range
    sel = torch.ones_like(t, dtype=torch.bool)
    if t0 is not None:
        sel &= t >= float(t0) - 1e-6
    if t1 is not None:
        sel &= t <= float(t1) + 1e-6
    X = X[sel]
    if X.shape[0] < 2:
        warnings.warn(f"episode {e} has {X.shape[0]} frame(s) in time_range={time_range}; skipped",
                      DatasetWarning, stacklevel=4)
        return None
    return X


def _finite_or_dropped(X: Tensor, e: int, root: Path, feature: str, nonfinite: str) -> bool:
    """True when ``X`` is finite; otherwise raise (``nonfinite="raise"``) or warn and return False."""
    if torch.isfinite(X).all():
        return True
    bad = torch.nonzero(~torch.isfinite(X).all(dim=1)).reshape(-1)
    msg = (f"episode {e} of {str(root)!r} has non-finite {feature!r} values at {bad.numel()} frame(s) "
           f"(first: frame {int(bad[0])})")
    if nonfinite == "raise":
        raise NonFiniteInputError(msg + "; clean the dataset, crop it with time_range, or pass "
                                  "nonfinite='drop' to skip such episodes")
    warnings.warn(msg + "; episode dropped", DatasetWarning, stacklevel=4)
    return False


def _check_split(split: _Split, rule: LabelRule, root: Path, episodes: Any,
                 time_range: tuple[float | None, float | None] | None, require_both: bool) -> list[int]:
    """Warn about unlabelled episodes, refuse an empty result or (``require_both``) a one-label one.

    Returns the sorted skipped and unlabelled episodes.
    """
    if split.unlabelled:
        warnings.warn(f"{len(split.unlabelled)} episode(s) matched neither label of {rule!r} and were skipped: "
                      f"{split.unlabelled[:10]}", DatasetWarning, stacklevel=3)
    skipped = sorted(split.skipped + split.unlabelled)
    succ, fail = split.successful, split.failed
    if not succ and not fail:
        raise NoEpisodesError(f"no episode of {str(root)!r} is left to fit (filter {episodes!r}, label {rule!r}, "
                              f"time_range {time_range!r}; skipped {skipped[:10]})")
    if not succ or not fail:
        have, miss = ("failed", "successful") if not succ else ("successful", "failed")
        msg = (f"all {len(succ) + len(fail)} selected episodes of {str(root)!r} are {have} by {rule!r}: "
               f"no {miss} demonstrations")
        if require_both:
            raise MissingLabelError(msg)
        warnings.warn(msg + f"; a fit will use the {have} set only", OneLabelWarning, stacklevel=3)
    return skipped


def fit_from_dataset(
    root: str | Path,
    repo_id: str | None = None,
    *,
    feature: str = "observation.state",
    columns: Any = None,
    label: Any = "auto",
    episodes: Any = None,
    time_range: tuple[float | None, float | None] | None = None,
    nonfinite: str = "raise",
    require_both: bool = False,
    return_episodes: bool = False,
    progress: bool = False,
    **tlfsd_kwargs: Any,
) -> Any:
    """Load labelled episodes (:func:`load_labelled_episodes`) and fit a :class:`~tlfsd_torch.TLFSD` on them.

    Parameters
    ----------
    root, repo_id, feature, columns, label, episodes, time_range, nonfinite, require_both
        As in :func:`load_labelled_episodes`.
    return_episodes : bool
        Also return the :class:`LabelledEpisodes`.
    progress : bool
        Show tqdm bars on stderr while loading and fitting (``TLFSD.fit(..., progress=True)``).
    **tlfsd_kwargs
        Passed to ``TLFSD(...)`` (``n_points``, ``smoothness``, ``dtype``, ``device``, ...).

    Returns
    -------
    TLFSD or (TLFSD, LabelledEpisodes)
        The fitted model (its reproductions are in the dataset's units and selected columns).
    """
    from ..model import TLFSD

    model = TLFSD(**tlfsd_kwargs)
    eps = load_labelled_episodes(root, repo_id, feature=feature, columns=columns, label=label, episodes=episodes,
                                 time_range=time_range, nonfinite=nonfinite, require_both=require_both,
                                 dtype=model.dtype, device=model.device, progress=progress)
    model.fit(successful=eps.successful, failed=eps.failed, progress=progress)
    return (model, eps) if return_episodes else model


# --------------------------------------------------------------------------------------------------
# torch Dataset view
# --------------------------------------------------------------------------------------------------


class EpisodeDataset(torch.utils.data.Dataset):
    """The labelled episodes of a LeRobot dataset as a map-style torch ``Dataset`` (one item per episode).

    Parameters
    ----------
    source : LabelledEpisodes, or str / Path (a dataset root)
        Already loaded episodes, or a root to load with ``**load_kwargs``.
    **load_kwargs
        Passed to :func:`load_labelled_episodes` when ``source`` is a root.

    Items are dicts: ``positions`` ``(T_i, n)`` tensor, ``label`` bool tensor (True = successful),
    ``episode_index`` int64 tensor, ``length`` int. Use :func:`collate_episodes` as the
    ``DataLoader``'s ``collate_fn`` to pad a batch.
    """

    def __init__(self, source: LabelledEpisodes | str | Path, **load_kwargs: Any):
        self.episodes = source if isinstance(source, LabelledEpisodes) else load_labelled_episodes(source,
                                                                                                   **load_kwargs)
        self._items = self.episodes.episodes()

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        e, X, ok = self._items[i]
        return {"positions": X, "label": torch.tensor(ok), "episode_index": torch.tensor(e, dtype=torch.int64),
                "length": int(X.shape[0])}


def collate_episodes(batch: Sequence[Mapping[str, Any]], pad: str = "edge") -> dict[str, Tensor]:
    """Stack episodes of different lengths into padded batch tensors.

    Parameters
    ----------
    batch : sequence of EpisodeDataset items
    pad : {"edge", "zero"}
        Pad with each episode's last position (a robot at rest) or with zeros.

    Returns
    -------
    dict
        ``positions`` ``(B, T_max, n)``, ``mask`` ``(B, T_max)`` bool (True on real frames),
        ``lengths`` ``(B,)`` int64, ``label`` ``(B,)`` bool, ``episode_index`` ``(B,)`` int64.
    """
    if pad not in ("edge", "zero"):
        raise InputError(f"pad must be 'edge' or 'zero', got {pad!r}")
    if not batch:
        raise InputError("collate_episodes got an empty batch")
    lengths = torch.tensor([int(b["positions"].shape[0]) for b in batch], dtype=torch.int64)
    T = int(lengths.max())
    out = []
    for b in batch:
        X = b["positions"]
        fill = X[-1:].expand(T - X.shape[0], -1) if pad == "edge" else X.new_zeros(T - X.shape[0], X.shape[1])
        out.append(torch.cat([X, fill]))
    mask = torch.arange(T)[None, :] < lengths[:, None]
    return {"positions": torch.stack(out), "mask": mask, "lengths": lengths,
            "label": torch.stack([torch.as_tensor(b["label"]) for b in batch]),
            "episode_index": torch.stack([torch.as_tensor(b["episode_index"]) for b in batch])}


# --------------------------------------------------------------------------------------------------
# Exporter
# --------------------------------------------------------------------------------------------------


def default_names(n: int) -> list[str]:
    """Entry names of an ``n``-D position: ``x, y[, z]``, or ``x0 .. x{n-1}`` beyond 3."""
    return ["x", "y", "z"][:n] if n <= 3 else [f"x{i}" for i in range(n)]


def _as_arrays(items: Any, what: str) -> list[np.ndarray]:
    if isinstance(items, Tensor | np.ndarray) and getattr(items, "ndim", 0) == 3:
        items = list(items)
    if isinstance(items, Tensor | np.ndarray) and getattr(items, "ndim", 0) == 2:
        items = [items]
    out = []
    for i, X in enumerate(items):
        A = X.detach().cpu().numpy() if isinstance(X, Tensor) else np.asarray(X)
        A = A.astype(np.float64, copy=False)
        if A.ndim != 2:
            raise InputError(f"{what} {i} has shape {A.shape}; expected (T_i, n)")
        if A.shape[0] < 2:
            raise TooFewPointsError(f"{what} {i} has {A.shape[0]} frame(s); an episode needs at least 2")
        if not np.isfinite(A).all():
            raise NonFiniteInputError(f"{what} {i} holds NaN or inf; a dataset must not store them")
        out.append(A)
    return out


def export_dataset(
    root: str | Path,
    repo_id: str,
    episodes: Any,
    labels: bool | Sequence[bool],
    *,
    fps: int = 30,
    tasks: str | Sequence[str] | None = None,
    joints: Any = None,
    names: Sequence[str] | None = None,
    joint_names: Sequence[str] | None = None,
    joints_feature: str = "observation.joints",
    robot_type: str | None = None,
    success_frames: str = "last",
    overwrite: bool = False,
    progress: bool = False,
) -> Path:
    """Write trajectories (demonstrations or reproductions) and their labels as a LeRobot v3.0 dataset.

    One episode per trajectory, through ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
    ``finalize`` (no videos); the features written per frame are listed under "Exported layout" in the
    module docstring.

    Parameters
    ----------
    root : str or Path
        New dataset folder (must not exist, or be empty; ``overwrite=True`` replaces an existing
        LeRobot dataset there, and nothing else).
    repo_id : str
        Repository id stored in the dataset (e.g. ``"me/tlfsd_reproductions"``).
    episodes : sequence of array-likes (T_i, n), or array-like (M, T, n)
        Positions, in any unit (float64 values are rounded to float32).
    labels : bool or sequence of bool
        True = successful, one per episode (a single bool applies to all).
    fps : int
        Frames per second (lerobot stores an int).
    tasks : str or sequence of str, optional
        Task string per episode; default ``"successful demonstration"`` / ``"failed demonstration"``.
    joints : sequence of array-likes (T_i, J), optional
        Joint angles (rad) of each episode, same lengths as ``episodes`` (e.g. from the UR5e IK).
    names, joint_names : sequence of str, optional
        Entry names of the state (default ``x, y, z``) and of the joints (default ``joint_0 ..``).
    joints_feature : str
        Feature name of the joints.
    robot_type : str, optional
        Stored in ``meta/info.json`` (e.g. ``"ur5e"``).
    success_frames : {"last", "all"}
        Where ``next.success`` is true in a successful episode.
    overwrite : bool
        Replace an existing LeRobot dataset at ``root``.
    progress : bool
        Show a tqdm bar over episodes.

    Returns
    -------
    Path
        ``root``. Open it with ``LeRobotDataset(repo_id, root=root)`` or :func:`load_labelled_episodes`.
    """
    if success_frames not in ("last", "all"):
        raise InputError(f"success_frames must be 'last' or 'all', got {success_frames!r}")
    plan = _export_plan(episodes, labels, tasks, names, joints, joint_names, joints_feature, fps)
    root = _fresh_root(root, overwrite)
    cls = _lerobot_dataset_class()
    with _quiet_datasets(), _lean_episode_saves():
        ds = cls.create(repo_id, fps=int(fps), features=plan.features(), root=root, robot_type=robot_type,
                        use_videos=False)
        try:
            with _cached_task_index(ds):
                _write_episodes(ds, plan, success_frames, progress)
        finally:
            ds.finalize()
    return root


@dataclass
class _ExportPlan:
    """The validated inputs of :func:`export_dataset`: one entry per episode in each list."""

    positions: list[np.ndarray]  # (T_i, n) float64
    labels: list[bool]
    tasks: list[str]
    names: list[str]
    joints: list[np.ndarray] | None  # (T_i, J) float64
    joint_names: list[str] | None
    joints_feature: str

    def features(self) -> dict[str, dict[str, Any]]:
        """The LeRobot feature specs (shapes are tuples: lerobot 0.4.4 compares them with tuples, rejects lists)."""
        n = len(self.names)
        features: dict[str, dict[str, Any]] = {
            "observation.state": {"dtype": "float32", "shape": (n,), "names": self.names},
            "action": {"dtype": "float32", "shape": (n,), "names": self.names},
            "next.success": {"dtype": "bool", "shape": (1,), "names": None},
            "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        }
        if self.joints is not None:
            features[self.joints_feature] = {"dtype": "float32", "shape": (len(self.joint_names),),
                                             "names": self.joint_names}
        return features


def _export_plan(episodes: Any, labels: Any, tasks: Any, names: Any, joints: Any, joint_names: Any,
                 joints_feature: str, fps: Any) -> _ExportPlan:
    """Check and normalise :func:`export_dataset`'s arguments (raises the errors it documents)."""
    X_list = _as_arrays(episodes, "episode")
    if not X_list:
        raise NoDemonstrationsError("export_dataset got no episodes to write")
    M = len(X_list)
    n = X_list[0].shape[1]
    bad = [i for i, X in enumerate(X_list) if X.shape[1] != n]
    if bad:
        raise DimensionMismatchError(f"episodes {bad} do not have n={n} coordinates like episode 0")
    labs = [bool(labels)] * M if isinstance(labels, bool | np.bool_) else [bool(v) for v in labels]
    if len(labs) != M:
        raise InputError(f"{len(labs)} labels for {M} episodes; give one label per episode")
    if tasks is None:
        task_list = ["successful demonstration" if ok else "failed demonstration" for ok in labs]
    elif isinstance(tasks, str):
        task_list = [tasks] * M
    else:
        task_list = [str(t) for t in tasks]
        if len(task_list) != M:
            raise InputError(f"{len(task_list)} task strings for {M} episodes")
    names = list(names) if names is not None else default_names(n)
    if len(names) != n:
        raise InputError(f"{len(names)} names for a state of size {n}")
    J_list = None
    if joints is not None:
        J_list = _as_arrays(joints, "joints of episode")
        if len(J_list) != M or any(J.shape[0] != X.shape[0] for J, X in zip(J_list, X_list, strict=True)):
            raise InputError("joints must hold one (T_i, J) array per episode, with the same T_i as the positions")
        nj = J_list[0].shape[1]
        joint_names = list(joint_names) if joint_names is not None else [f"joint_{i}" for i in range(nj)]
        if len(joint_names) != nj:
            raise InputError(f"{len(joint_names)} joint names for {nj} joints")
    if int(fps) != fps or fps <= 0:
        raise InputError(f"fps must be a positive integer (lerobot stores an int), got {fps!r}")
    return _ExportPlan(X_list, labs, task_list, names, J_list, joint_names, joints_feature)


def _fresh_root(root: str | Path, overwrite: bool) -> Path:
    """``root`` as a Path that does not exist (lerobot creates the folder itself and refuses an existing one)."""
    root = Path(root).expanduser()
    if root.exists():
        if overwrite and (root / "meta" / "info.json").is_file():
            shutil.rmtree(root)
        elif root.is_dir() and not any(root.iterdir()):
            root.rmdir()
        else:
            raise InputError(f"{str(root)!r} already exists; choose a new folder"
                             + (" (overwrite=True only replaces a LeRobot dataset)" if overwrite else
                                " or pass overwrite=True to replace a LeRobot dataset there"))
    return root


def _write_episodes(ds: Any, plan: _ExportPlan, success_frames: str, progress: bool) -> None:
    """Add every frame of every episode to the open dataset ``ds`` and save each episode."""
    from tqdm.auto import tqdm

    for i in tqdm(range(len(plan.positions)), desc="export", disable=not progress, leave=False):
        X = plan.positions[i].astype(np.float32)
        T = X.shape[0]
        A = np.concatenate([X[1:], X[-1:]])
        J = None if plan.joints is None else plan.joints[i].astype(np.float32)
        for t in range(T):
            last = t == T - 1
            frame = {
                "observation.state": X[t],
                "action": A[t],
                "next.success": np.array([plan.labels[i] and (last or success_frames == "all")]),
                "next.done": np.array([last]),
                "task": plan.tasks[i],
            }
            if J is not None:
                frame[plan.joints_feature] = J[t]
            ds.add_frame(frame)
        ds.save_episode()


class _quiet_datasets:
    """Silence the ``datasets`` library's per-episode "Map" progress bars while lerobot writes, then restore."""

    def __enter__(self) -> _quiet_datasets:
        self._was = None
        try:
            from datasets.utils import logging as dlog

            self._dlog = dlog
            self._was = dlog.is_progress_bar_enabled()
            dlog.disable_progress_bar()
        except Exception:  # an older/newer datasets without these helpers: keep its bars
            self._dlog = None
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._dlog is not None and self._was:
            self._dlog.enable_progress_bar()


# lerobot's save_episode does two things per episode that cost ~90% of an export of a state-only dataset (0.6 s of
# 0.65 s per 300-frame episode); while export_dataset writes, both are replaced by versions that return the same
# values:
# - ``embed_images(ep_dataset)``: a per-row ``datasets.map`` of ``embed_table_storage``, which returns the same rows
#   when no feature needs storage embedding (``datasets``' ``require_storage_embed``: images, audio). The original
#   still runs when one does, and on the first episode: the map's only other effect is a ``fingerprint`` entry in
#   the table's schema metadata, and a parquet file keeps the schema of its first episode, so a dataset that fits
#   in one data file (lerobot's default: up to 100 MB) is written bit for bit as plain lerobot writes it
#   (tests/test_datasets.py regenerates the shipped datasets and compares their hashes); the data files lerobot
#   starts after the first lack that metadata entry, their rows are the same;
# - ``meta.get_task_index(task)``, a pandas lookup per frame: task indices never change once assigned
#   (``save_episode_tasks`` only appends), so the indices found are cached.


def _lean_embed(original: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """``embed_images`` that skips the per-row map after its first call when no feature needs storage embedding."""
    from datasets.features.features import require_storage_embed

    calls = [0]

    def embed_images(dataset: Any) -> Any:
        calls[0] += 1
        if calls[0] == 1 or any(require_storage_embed(f) for f in dataset.features.values()):
            return original(dataset)
        return dataset

    embed_images.tlfsd_lean = True
    return embed_images


class _lean_episode_saves:
    """Wrap ``embed_images`` in every loaded lerobot module that holds it (0.4: lerobot_dataset, 0.7:
    dataset_writer), with :func:`_lean_embed`; restore the originals on exit."""

    def __enter__(self) -> _lean_episode_saves:
        import sys

        self._saved: list[tuple[Any, Any]] = []
        try:
            for name, mod in list(sys.modules.items()):
                fn = getattr(mod, "embed_images", None) if name.startswith("lerobot") else None
                if callable(fn) and not getattr(fn, "tlfsd_lean", False):
                    self._saved.append((mod, fn))
                    mod.embed_images = _lean_embed(fn)
        except ImportError:  # a datasets without require_storage_embed: keep lerobot's own path
            self.__exit__()
        return self

    def __exit__(self, *exc: Any) -> None:
        for mod, fn in reversed(self._saved):
            mod.embed_images = fn
        self._saved = []


class _cached_task_index:
    """Cache ``ds.meta.get_task_index`` (an instance attribute over the method) while episodes are written."""

    def __init__(self, ds: Any):
        self._meta = getattr(ds, "meta", None)

    def __enter__(self) -> _cached_task_index:
        original = getattr(self._meta, "get_task_index", None)
        if original is None or "get_task_index" in vars(self._meta):
            self._meta = None
            return self
        found: dict[str, int] = {}

        def get_task_index(task: str) -> int | None:
            if task not in found:
                idx = original(task)
                if idx is None:
                    return None
                found[task] = idx
            return found[task]

        self._meta.get_task_index = get_task_index
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._meta is not None:
            del self._meta.get_task_index

