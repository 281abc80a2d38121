"""TLFSD as a MetaWorld policy: plan the hand path through the object to the goal, follow it.

:class:`PlanFollower` is a :class:`~tlfsd_torch.envs.simulator.FollowerBase`: the plan comes from
the observed hand start, the object (via points at the demonstrated phases) and the goal; it is
played in the demonstrations' time with the P-controller ``a = clip(k (target - hand), -1, 1)``
and the demonstrated gripper profile.

Units: metres, env steps; a plan is ``(n_points, 3)`` hand positions.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import numpy as np

from ...errors import InputError
from ..simulator import FollowerBase
from .controllers import GAIN
from .demos import MetaWorldDemos
from .task import MOCAP_STEP, TASKS

__all__ = ["PlanFollower", "GRASP_LEAD"]

#: steps of lead beyond the controller's lag (the default lead is ``1 / (gain MOCAP_STEP) + GRASP_LEAD``)
GRASP_LEAD = 1.0


class PlanFollower(FollowerBase):
    """A planner (TLFSD, or anything with ``reproduce(constraints)`` and ``n_points``) as a MetaWorld policy.

    On ``reset(obs)`` it plans the hand path ``{0: hand, i_hover: object + offset, (the approach
    points), i_grasp: object + offset, -1: goal + offset}`` (via points only where the task has an
    object to take; offsets and phases from the successful demos, :meth:`MetaWorldDemos.via_points`). ``act`` sends
    ``clip(gain (plan(phase) - hand), -1, 1)`` and the demonstrated gripper effort at ``phase``.

    Where the model reproduces from a mode of the successful set (TLFSD's ``info["mode_members"]``,
    a subset when the successful demos go several ways), the timing (horizon, via points, gripper
    profile, goal offset) is taken again from that mode's demos and the plan is reproduced once
    more with it: a mode's demos may be slower or faster than the whole set's.

    The phase advances by ``1 / horizon`` per step (:meth:`~tlfsd_torch.envs.simulator.FollowerBase.clock`):
    the plan plays in the demonstrations' time.
    (Phase stopping, slowing the phase while the hand lags, was tried: it stalls a hand that drags
    the puck; push-wall went from 12/20 to 3/20.) The hand is steered at the plan ``lead`` steps
    ahead: a P-controller moving ``gain * MOCAP_STEP`` of the error per step trails a target
    moving at constant speed by ``1 / (gain * MOCAP_STEP) - 1`` steps, and the hand trails its
    mocap by about one more: a lead of ``1 / (gain * MOCAP_STEP)`` (4 steps at the default gain)
    gave the smallest tracking error of leads 0-6 on all three wall tasks (reach 25.6 -> 8.1 mm,
    push 22.0 -> 6.0, pick-place 32.7 -> 8.9; 20 episodes each). The default is one step more
    (:data:`GRASP_LEAD`): with 4, the hand of a plan that descends onto a puck right under the start
    (pick-place-wall's front-edge layouts) was still 2 cm high when the fingers closed, on 7 of 100
    layouts; with 5 pick-place-wall went from 93% to 97%, reach and push stayed at 100%
    (expert demos, demo seed 1000, 100 episodes). Without it the
    hand was 3 cm above the puck when the demonstrated gripper profile closed the fingers
    (pick-place-wall 43% -> 87%, push-wall 87% -> 100% on 30 episodes).

    Parameters
    ----------
    model : TLFSD or planner
        Fitted on the hand paths with ``resample="time"`` (the plan is played back in time).
    demos : MetaWorldDemos
        Where the gripper profile, via points, goal offset and horizon come from.
    horizon : int, optional
        Steps to play the plan over at full speed; default the successful demos' mean length.
    gain : float
        The P-controller's gain (action per metre).
    lead : float, optional
        Steps the steered-at point runs ahead of the clock (the gripper follows the clock);
        default ``1 / (gain * MOCAP_STEP)``, the controller's lag; 0: none.
    """

    def __init__(self, model: Any, demos: MetaWorldDemos, *, horizon: int | None = None, gain: float = GAIN,
                 lead: float | None = None):
        super().__init__(model)
        self.demos, self.fixed_horizon = demos, horizon
        self.gain = float(gain)
        if (horizon is not None and int(horizon) < 1) or not self.gain > 0:
            raise InputError(f"horizon and gain must be positive, got {horizon!r}, {gain!r}")
        self.lead = 1.0 / (self.gain * MOCAP_STEP) + GRASP_LEAD if lead is None else float(lead)
        if not (math.isfinite(self.lead) and self.lead >= 0):
            raise InputError(f"lead must be a finite number of steps >= 0, got {lead!r}")
        self.with_info = "return_info" in inspect.signature(model.reproduce).parameters
        self.n_successful = len(demos.successful_episodes())
        # timings per mode (member tuple; None: the whole set), each computed from its demos once
        self.timings: dict[tuple[int, ...] | None, tuple] = {None: self.timing(demos)}
        self.horizon, self.profile, self.via, self.goal_offset = self.timings[None]
        self.phase = 0.0

    def timing(self, demos: MetaWorldDemos) -> tuple[int, np.ndarray, list, np.ndarray]:
        """The horizon (steps), gripper profile, via points and goal offset ``demos`` give."""
        h = self.fixed_horizon
        horizon = int(h) if h is not None else max(1, round(demos.mean_steps()))
        via = demos.via_points() if TASKS[demos.task].via_object else []
        return horizon, demos.gripper_profile(), via, demos.goal_offset()

    def use_timing(self, members: tuple[int, ...] | None) -> None:
        """Play plans with the timing of the mode ``members`` (``None``: the whole successful set)."""
        if members not in self.timings:
            self.timings[members] = self.timing(self.demos.mode(members))
        self.horizon, self.profile, self.via, self.goal_offset = self.timings[members]

    def reproduce(self, obs: np.ndarray) -> tuple[Any, tuple[int, ...] | None]:
        """The model's plan for ``obs`` and the successful demos it came from (``None``: unknown)."""
        c = self.constraints(obs)
        if not self.with_info:
            return self.model.reproduce(c), None
        X, info = self.model.reproduce(c, return_info=True)
        members = info.get("mode_members")
        return X, None if members is None else tuple(int(i) for i in members)

    def constraints(self, obs: np.ndarray) -> dict[int, np.ndarray]:
        """The plan's constraints ``{index: point (3,)}`` from a reset observation ``(39,)``."""
        c = {0: obs[0:3].copy(), -1: obs[36:39] + self.goal_offset}
        for phase, offset in self.via:  # in phase order: where two fall on one plan point, the later wins
            i = min(max(int(round(phase * (self.T - 1))), 1), self.T - 2)
            c[i] = obs[4:7] + offset
        return c

    def replan(self, obs: np.ndarray) -> Any:
        """The plan for the reset observation ``obs (39,)``, with the timing of the mode it comes from."""
        self.use_timing(None)
        X, members = self.reproduce(obs)
        if members is not None and len(members) < self.n_successful:
            self.use_timing(members)   # the chosen mode's own timing, then plan again
            X, _ = self.reproduce(obs)
        return X

    def reset(self, obs: np.ndarray) -> None:
        """Plan from the reset observation ``obs (39,)`` and restart the clock."""
        super().reset(obs)
        self.phase = 0.0

    def target(self, phase: float) -> np.ndarray:
        """The plan at ``phase`` in [0, 1], ``(3,)``: linear interpolation between plan points
        (:func:`~tlfsd_torch.envs.simulator.plan_at`)."""
        return self.at_phase(phase)

    def act(self, obs: np.ndarray, k: int) -> np.ndarray:
        """``clip(gain (plan(clock + lead) - hand), -1, 1)`` and the gripper profile at the clock, ``(4,)``."""
        if self.plan is None:
            raise RuntimeError("call reset(obs) before act")
        hand = obs[0:3]
        self.phase = min(self.clock(k), 1.0)
        grip = float(np.interp(self.phase, np.linspace(0, 1, len(self.profile)), self.profile))
        ahead = self.target(self.clock(k, self.lead))  # target() clamps to the plan's end
        return np.r_[np.clip(self.gain * (ahead - hand), -1, 1), grip]
