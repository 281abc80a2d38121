"""Which entries of a per-frame feature are the positions: the feature's entry names, a column
selection (``columns=``: ``None``, a slice, indices or names) and its command-line form."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from .errors import ColumnSelectionError, MissingFeatureError

__all__ = ["BOOKKEEPING", "feature_names", "parse_columns", "select_columns", "position_columns"]


# bookkeeping columns every LeRobot dataset has (not candidates for positions)
BOOKKEEPING = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def feature_names(spec: Mapping[str, Any]) -> list[str] | None:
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


def select_columns(columns: Any, n: int, names: list[str] | None, feature: str) -> list[int]:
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


def position_columns(
    features: Mapping[str, Any], feature: str, columns: Any, root: Path
) -> tuple[int, list[int], list[str] | None]:
    """Check that ``feature`` is a 1-D numeric feature; return its width, the selected indices and their names."""
    if feature not in features:
        shown = sorted(k for k in features if k not in BOOKKEEPING)
        raise MissingFeatureError(f"dataset {str(root)!r} has no feature {feature!r}; its features are {shown} "
                                  f"(pass feature=... / --feature)")
    spec = features[feature]
    shape = tuple(spec.get("shape") or ())
    if spec.get("dtype") in ("image", "video", "string") or len(shape) != 1:
        raise MissingFeatureError(f"feature {feature!r} is a {spec.get('dtype')} of shape {shape}; positions must be a "
                                  "1-D numeric vector per frame (shape (n,))")
    idx = select_columns(columns, shape[0], feature_names(spec), feature)
    all_names = feature_names(spec)
    names = [all_names[i] for i in idx] if all_names is not None else None
    return shape[0], idx, names
