"""The labelled episodes as a map-style torch ``Dataset`` (one item per episode), and the
``collate_fn`` that pads a batch of them to one length."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..errors import InputError
from .load import LabelledEpisodes, load_labelled_episodes

__all__ = ["EpisodeDataset", "collate_episodes"]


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
