"""Loading: open a local LeRobot v3.0 dataset, label, filter and crop its episodes
(:func:`load_labelled_episodes`), and fit a :class:`~tlfsd_torch.TLFSD` on them (:func:`fit_from_dataset`)."""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..errors import InputError, NonFiniteInputError
from .columns import position_columns
from .errors import (
    DatasetNotFoundError,
    DatasetWarning,
    EpisodeSelectionError,
    MissingLabelError,
    NoEpisodesError,
    OneLabelWarning,
)
from .frames import EpisodeTable, Frames, episode_table, read_frames
from .labels import EpisodeLabel, EpisodeRecord, LabelRule, as_rule
from .lerobot_compat import lerobot_dataset_class

__all__ = ["open_dataset", "LabelledEpisodes", "load_labelled_episodes", "fit_from_dataset"]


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
    cls = lerobot_dataset_class()
    try:
        return cls(repo_id or f"local/{root.name}", root=root)
    except Exception as e:  # lerobot's own errors vary by version; keep the cause attached
        raise DatasetNotFoundError(f"lerobot could not open the dataset at {str(root)!r}: {e}") from e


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
        How episodes are labelled (see :mod:`tlfsd_torch.datasets`); ``"auto"`` reads ``next.success``.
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
        width, idx, names = position_columns(features, feature, columns, root)
        table = episode_table(meta, root)
        rule = as_rule(label)
        _check_rule(rule, features, table)
        keep = _filter_episodes(episodes, table, root)
        bar.set_postfix_str("read columns")
        frames = read_frames(ds, feature, width, idx, rule.columns, dtype, device)
        split = _label_episodes(frames, table, keep, rule, fps, time_range, nonfinite, root, feature, bar)
    skipped = _check_split(split, rule, root, episodes, time_range, require_both)
    return LabelledEpisodes(split.successful, split.failed, split.successful_ids, split.failed_ids, fps, feature, idx,
                            names, split.tasks, skipped, root, repo_id)


# The loader's steps. Warnings name the caller of load_labelled_episodes (``stacklevel`` counts the steps' frames).


def _check_rule(rule: LabelRule, features: Mapping[str, Any], table: EpisodeTable) -> None:
    """Let the rule check the dataset; an :class:`EpisodeLabel` must name existing episodes only."""
    rule.check(features, sorted({t for ts in table.tasks for t in ts}))
    if isinstance(rule, EpisodeLabel):
        unknown = sorted(rule.named() - set(table.ids))
        if unknown:
            raise EpisodeSelectionError(f"label lists episodes {unknown} the dataset does not have "
                                        f"({table.describe()})")


def _filter_episodes(episodes: Any, table: EpisodeTable, root: Path) -> list[int]:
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


def _label_episodes(frames: Frames, table: EpisodeTable, keep: list[int], rule: LabelRule, fps: float,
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
