"""Recording a controller's episode in a task adapter (:mod:`.metaworld`, :mod:`.pointmaze`).

The run loop behind :meth:`~tlfsd_torch.envs.simulator.TaskBase.run`. A *task* has
``reset(seed) -> obs``, ``step(action) -> (obs, success, wall_contact)`` and ``max_steps``; a
*controller* is a callable ``(obs, step) -> action`` or an object with ``reset(obs)`` and
``act(obs, step)`` (:mod:`tlfsd_torch.envs.simulator`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["Rollout", "rollout"]


@dataclass
class Rollout:
    """What :func:`rollout` recorded.

    Attributes
    ----------
    observations : ndarray ``(T + 1, d)``
        Observations from the reset to the last recorded step.
    actions : ndarray ``(T, m)``
        Actions sent (clipped to [-1, 1]).
    success, wall_contact : bool
        Over the whole episode (also past the end of the recording).
    steps : int
        Steps run.
    """

    observations: np.ndarray
    actions: np.ndarray
    success: bool
    wall_contact: bool
    steps: int


def rollout(task: Any, controller: Any, seed: int, *, position: slice, settle: int = 5,
            stall: int | None = 20) -> Rollout:
    """Run ``controller`` in ``task`` from the layout of ``seed``.

    The episode runs until ``settle`` steps after the first success, or ``task.max_steps``. The
    recording stops there, or earlier when the position (``obs[position]``) has stalled, moving
    under 1 mm (1e-3 units) in ``stall`` steps before success; success and wall contact always
    look at the whole episode.
    """
    if not isinstance(settle, int) or settle < 0:
        raise InputError(f"settle must be an int >= 0 (steps), got {settle!r}")
    if stall is not None and (not isinstance(stall, int) or stall < 1):
        raise InputError(f"stall must be None or a positive int (steps), got {stall!r}")
    obs = task.reset(seed)
    act = controller
    if hasattr(controller, "act"):
        controller.reset(obs)
        act = controller.act
    observations, actions = [obs.copy()], []
    contact, first, recording, k = False, None, True, 0
    for k in range(task.max_steps):
        a = np.clip(np.asarray(act(obs, k), dtype=np.float64).reshape(-1), -1.0, 1.0)
        obs, ok, touch = task.step(a)
        contact |= touch
        if recording:
            observations.append(obs.copy())
            actions.append(a)
        if ok and first is None:
            first = k
        if first is not None and k >= first + settle:
            break
        if (recording and stall is not None and first is None and len(observations) > stall
                and np.linalg.norm(observations[-1][position] - observations[-1 - stall][position]) < 1e-3):
            recording = False
    A = np.array(actions).reshape(len(actions), -1)
    return Rollout(np.array(observations), A, first is not None, bool(contact), k + 1)
