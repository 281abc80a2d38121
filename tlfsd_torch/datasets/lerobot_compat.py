"""What :mod:`tlfsd_torch.datasets` does about lerobot itself: find ``LeRobotDataset`` lazily in any
supported version, and make an export quiet and lean.

The three context managers change nothing that is written (the files come out as plain lerobot
writes them, see the comment above :func:`lean_episode_saves`); they only silence the ``datasets``
library's progress bars and skip per-episode work whose result is known.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["LEROBOT_HINT", "lerobot_dataset_class", "quiet_datasets", "lean_episode_saves", "cached_task_index"]


LEROBOT_HINT = "install the lerobot extra: pip install 'tlfsd_torch[lerobot]' (lerobot>=0.4.4 with its dataset deps)"


def lerobot_dataset_class() -> type:
    """``LeRobotDataset``, from its current module (0.4 - 0.7) or the pre-0.4 ``lerobot.common`` one."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as first:
        try:
            from lerobot.common.datasets.lerobot_dataset import LeRobotDataset  # lerobot < 0.4
        except ImportError:
            raise ImportError(f"tlfsd_torch.datasets needs lerobot: {LEROBOT_HINT} ({first})") from first
    return LeRobotDataset


class quiet_datasets:
    """Silence the ``datasets`` library's per-episode "Map" progress bars while lerobot writes, then restore."""

    def __enter__(self) -> quiet_datasets:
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
#   (tests/datasets/test_datasets.py regenerates the shipped datasets and compares their hashes); the data files lerobot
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


class lean_episode_saves:
    """Wrap ``embed_images`` in every loaded lerobot module that holds it (0.4: lerobot_dataset, 0.7:
    dataset_writer), with :func:`_lean_embed`; restore the originals on exit."""

    def __enter__(self) -> lean_episode_saves:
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


class cached_task_index:
    """Cache ``ds.meta.get_task_index`` (an instance attribute over the method) while episodes are written."""

    def __init__(self, ds: Any):
        self._meta = getattr(ds, "meta", None)

    def __enter__(self) -> cached_task_index:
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
