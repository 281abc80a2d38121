"""Entry points: one task from an integer seed (:func:`make_task`), a reproducible suite (:func:`make_suite`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError
from .hazard import make_hazard_task
from .multimodal import make_multimodal_task
from .task import Task

__all__ = ["KINDS", "make_task", "make_suite"]

KINDS = ("multimodal", "hazard")


def make_task(kind: str, seed: int, n: int = 2, **kwargs: Any) -> Task:
    """Build one task of a family from an integer seed.

    Parameters
    ----------
    kind : {"multimodal", "hazard"}
    seed : int
        Seed of ``numpy.random.default_rng``; the same ``(kind, seed, n, kwargs)`` gives the same task.
    n : {2, 3}
        Spatial dimension.
    **kwargs
        Passed to :func:`make_multimodal_task` or :func:`make_hazard_task` (e.g. ``scale``,
        ``variant``, ``n_successful``).

    Returns
    -------
    Task
    """
    rng = np.random.default_rng(seed)
    if kind == "multimodal":
        return make_multimodal_task(rng, n, seed=seed, **kwargs)
    if kind == "hazard":
        return make_hazard_task(rng, n, seed=seed, **kwargs)
    raise InputError(f"unknown task kind {kind!r}; choose one of {KINDS}.")


def make_suite(n_tasks: int, seed: int = 0, kinds: tuple[str, ...] = KINDS,
               dims: tuple[int, ...] = (2, 3)) -> list[Task]:
    """A reproducible suite: ``n_tasks`` tasks of *each* kind, dimensions cycling through ``dims``.

    Parameters
    ----------
    n_tasks : int
        Tasks per kind.
    seed : int
        Master seed; task ``i`` of a kind gets its own seed (``Task.seed``), drawn from it, so
        a single task can be rebuilt with :func:`make_task`.
    kinds : tuple of str
        Families to include.
    dims : tuple of int
        Spatial dimensions, used in turn (``2, 3, 2, 3, ...``).

    Returns
    -------
    list of Task
        Grouped by kind, in the order of ``kinds``; length ``n_tasks * len(kinds)``.
    """
    out = []
    for kind in kinds:
        if kind not in KINDS:
            raise InputError(f"unknown task kind {kind!r}; choose from {KINDS}.")
        kind_id = KINDS.index(kind)
        seeds = np.random.default_rng([int(seed), kind_id]).integers(0, 2**31 - 1, size=n_tasks)
        for i, s in enumerate(seeds):
            out.append(make_task(kind, int(s), dims[i % len(dims)]))
    return out
