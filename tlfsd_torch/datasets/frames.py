"""The loader's reads: the small per-episode table of ``meta.episodes``, and every needed per-frame
column of the whole dataset in one bulk read (never ``ds[i]`` frame by frame), which the loader
slices per episode."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from .errors import NoEpisodesError

__all__ = ["EpisodeTable", "episode_table", "Frames", "read_frames"]


def _as_list(x: Any) -> list:
    """A column of ``meta.episodes`` as a plain list (datasets.Column, list, ndarray or pandas)."""
    if hasattr(x, "tolist"):
        return x.tolist()
    return list(x)


@dataclass(frozen=True)
class EpisodeTable:
    """The per-episode metadata the loader uses, one entry per episode in dataset order."""

    ids: list[int]
    starts: list[int]  # first absolute frame index ("dataset_from_index")
    stops: list[int]  # one past the last ("dataset_to_index")
    tasks: list[tuple[str, ...]]

    def describe(self) -> str:
        return f"it has {len(self.ids)}: {self.ids[0]}..{self.ids[-1]}"


def episode_table(meta: Any, root: Path) -> EpisodeTable:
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
    return EpisodeTable(ep_ids, starts, stops, ep_tasks)


@dataclass
class Frames:
    """Every needed column of the whole dataset, from one bulk read."""

    data: Tensor  # (rows, n) selected position columns, in the requested dtype and device
    ts: Tensor  # (rows,) float64 timestamps
    columns: dict[str, Any]  # the extra columns a label rule asked for, whole (sliced per episode)
    row_of: Tensor | None  # absolute frame index -> row, None when rows are in absolute-index order

    def row(self, i: int) -> int:
        return i if self.row_of is None else int(self.row_of[i])


def read_frames(ds: Any, feature: str, width: int, idx: list[int], extra: Sequence[str],
                 dtype: torch.dtype, device: torch.device | str | None) -> Frames:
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
    return Frames(data, ts, {c: got[c] for c in extra}, row_of)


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
