"""Entry points: one task from an integer seed (:func:`make_task`), a reproducible suite (:func:`make_suite`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError
from .hazard import make_hazard_task
from .multimodal import make_multimodal_task
from .near_miss import make_near_miss_task
from .task import Task

__all__ = ["KINDS", "ALL_KINDS", "make_task", "make_suite"]

#: The families of the default suite (and of the parametrised tests).
KINDS = ("multimodal", "hazard")
#: Every family :func:`make_task` and :func:`make_suite` know; ``KINDS`` first, so that adding one
#: leaves the seeds (and tasks) of the others unchanged.
ALL_KINDS = KINDS + ("near_miss",)


def make_task(kind: str, seed: int, n: int = 2, **kwargs: Any) -> Task:
    """Build one task of a family from an integer seed.

    Parameters
    ----------
    kind : {"multimodal", "hazard", "near_miss"}
    seed : int
        Seed of ``numpy.random.default_rng``; the same ``(kind, seed, n, kwargs)`` gives the same task.
    n : {2, 3}
        Spatial dimension.
    **kwargs
        Passed to :func:`make_multimodal_task`, :func:`make_hazard_task` or
        :func:`make_near_miss_task` (e.g. ``scale``, ``variant``, ``n_successful``).

    Returns
    -------
    Task
    """
    rng = np.random.default_rng(seed)
    if kind == "multimodal":
        return make_multimodal_task(rng, n, seed=seed, **kwargs)
    if kind == "hazard":
        return make_hazard_task(rng, n, seed=seed, **kwargs)
    if kind == "near_miss":
        return make_near_miss_task(rng, n, seed=seed, **kwargs)
    raise InputError(f"unknown task kind {kind!r}; choose one of {ALL_KINDS}.")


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
        Families to include (default :data:`KINDS`; any of :data:`ALL_KINDS`).
    dims : tuple of int
        Spatial dimensions, used in turn (``2, 3, 2, 3, ...``).

    Returns
    -------
    list of Task
        Grouped by kind, in the order of ``kinds``; length ``n_tasks * len(kinds)``.
    """
    out = []
    for kind in kinds:
        if kind not in ALL_KINDS:
            raise InputError(f"unknown task kind {kind!r}; choose from {ALL_KINDS}.")
        kind_id = ALL_KINDS.index(kind)
        seeds = np.random.default_rng([int(seed), kind_id]).integers(0, 2**31 - 1, size=n_tasks)
        for i, s in enumerate(seeds):
            out.append(make_task(kind, int(s), dims[i % len(dims)]))
    return out
