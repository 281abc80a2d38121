"""Saving and loading fitted models with safetensors (never pickle).

A file holds the tensors of :meth:`TLFSD.fitted_state` and, in the safetensors metadata, the
constructor arguments (:meth:`TLFSD.hyperparameters`) as JSON plus a format tag and version, so a
loaded model reproduces exactly what the saved one did without refitting.

>>> save_model(model, "model.safetensors")          # doctest: +SKIP
>>> model = load_model("model.safetensors")          # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
from typing import Any

import torch

from .errors import InputError
from .model import TLFSD

__all__ = ["save_model", "load_model", "FORMAT", "FORMAT_VERSION"]

FORMAT = "tlfsd_torch.TLFSD"
FORMAT_VERSION = "1"


def save_model(model: TLFSD, path: str | os.PathLike, *, metadata: dict[str, str] | None = None) -> None:
    """Write a fitted model to ``path`` (a ``.safetensors`` file).

    ``metadata``: extra string key/values stored alongside (e.g. the dataset it came from).
    """
    from safetensors.torch import save_file

    # clone: safetensors refuses tensors that share storage (e.g. a view of the failed demos)
    tensors = {k: v.detach().cpu().clone().contiguous() for k, v in model.fitted_state().items()}
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "hyperparameters": json.dumps(model.hyperparameters())}
    for k, v in (metadata or {}).items():
        if k in meta:
            raise InputError(f"metadata key {k!r} is reserved")
        meta[str(k)] = str(v)
    save_file(tensors, os.fspath(path), metadata=meta)


def load_model(path: str | os.PathLike, device: torch.device | str | None = None) -> TLFSD:
    """Read a model written by :func:`save_model`; tensors go to ``device`` (default CPU)."""
    from safetensors import safe_open

    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no model file at {path!r}")
    with safe_open(path, framework="pt", device="cpu") as fh:
        meta: dict[str, Any] = fh.metadata() or {}
        if meta.get("format") != FORMAT:
            raise InputError(f"{path!r} is not a tlfsd_torch model file (format tag {meta.get('format')!r})")
        if meta.get("format_version") != FORMAT_VERSION:
            raise InputError(f"{path!r} has model format version {meta.get('format_version')!r}; this tlfsd_torch "
                             f"reads version {FORMAT_VERSION}")
        tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    return TLFSD.from_fitted_state(json.loads(meta["hyperparameters"]), tensors, device=device)


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The string metadata of a saved model (hyperparameters as JSON, format tag, user keys)."""
    from safetensors import safe_open

    with safe_open(os.fspath(path), framework="pt", device="cpu") as fh:
        return dict(fh.metadata() or {})
