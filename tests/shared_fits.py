"""Generated tasks, fits and reproductions shared by several test files (import as ``from shared_fits import ...``).

Each builder is cached (``functools.cache``): built once per test process, so once per worker under
pytest-xdist, whichever test asks first. What they return is shared: tests only read it. A test that
changes a model (``configure``, a setting's property, ``set_crossings``, ``refine``, ``fit``, ``.to``,
``load_state_dict``) builds its own, e.g. ``TLFSD(**kw)`` and ``load_state_dict`` of the shared one.
"""

from __future__ import annotations

from functools import cache
from types import SimpleNamespace

import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.tasks import Task, make_task

__all__ = ["ROUND_TRIP", "ROUND_TRIP_IDS", "round_trip_case", "task"]


@cache
def task(kind: str, seed: int, n: int = 2) -> Task:
    """``make_task(kind, seed, n=n)``, shared (do not modify)."""
    return make_task(kind, seed, n=n)


# The save/load and state_dict round trips (tests/test_io.py, tests/tlfsd/test_buffers.py): one fit per
# setting on make_task("multimodal", 5, n=2), reproduced from 5 starts around the task's start. The
# failed-only model is at 20 points: its batched clearance solve takes 4 s at 40 points (15 s on a loaded
# machine; one of the 5 starts, the task's own, does not certify and runs the solver's 60 steps), 2.5x
# the loop over the starts, and about a sixth of that at 20; a round trip is exact or not at any resolution.
ROUND_TRIP = [({"n_points": 40}, "both"),
              ({"n_points": 40, "coordinates": ("cartesian", "tangent", "laplacian"), "alpha": (0.1, 0.2, 0.7)},
               "both"),
              ({"n_points": 40}, "successful"),
              ({"n_points": 20}, "failed"),
              ({"n_points": 40, "constraint_mode": "penalty", "budget": "tube"}, "both")]
ROUND_TRIP_IDS = [f"{i}-{which}" for i, (_, which) in enumerate(ROUND_TRIP)]


@cache
def round_trip_case(i: int) -> SimpleNamespace:
    """Setting ``i`` of :data:`ROUND_TRIP`: ``kw``, ``which``, ``task``, the fitted ``model``, the batched
    constraints ``cons`` and the model's reproduction ``X, info`` of them (its plan cache filled)."""
    kw, which = ROUND_TRIP[i]
    t = task("multimodal", 5, 2)
    model = TLFSD(**kw).fit(t.successful if which != "failed" else None, t.failed if which != "successful" else None)
    start = torch.as_tensor(t.constraints[0], dtype=torch.float64)
    starts = start + torch.linspace(-0.1, 0.1, 5, dtype=torch.float64)[:, None] * float(start.norm() + 1)
    cons = {0: starts, -1: torch.as_tensor(t.constraints[max(t.constraints)], dtype=torch.float64)}
    X, info = model.reproduce(cons, return_info=True)
    return SimpleNamespace(kw=kw, which=which, task=t, model=model, cons=cons, X=X, info=info)
