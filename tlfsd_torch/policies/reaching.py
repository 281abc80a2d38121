"""A fitted TLFSD model as a policy for the reaching environments (:mod:`tlfsd_torch.envs`).

The model solves for a whole trajectory of ``T = n_points`` points under constraints; a policy
follows it point by point. An environment of nominal horizon ``H`` steps reports its phase
``k / H``; at step ``k`` the policy sends the plan at phase ``(k + 1) / H`` (linear interpolation
between plan points; with ``H = T - 1`` simply ``X[k + 1]``). The action is the next target state.

``reset(observation)`` plans from the observed start to the goal, ``{0: start, -1: goal}``.
With ``replan_every=r`` the policy re-plans every ``r`` steps from the current state pinned at the
current phase index, ``{i: state, -1: goal}``; the model caches its factorisations per set of
constraint indices, so after the first episode a re-plan costs a matrix product.

:class:`VectorTLFSDPolicy` does the same for all sub-environments of a ``gymnasium.vector`` env
at once: one batched ``reproduce`` call plans every start (and sub-environments that autoreset
are re-planned together on the step they reset).

>>> policy = TLFSDPolicy(model, goal=env.unwrapped.goal, horizon=env.unwrapped.horizon)   # doctest: +SKIP
>>> obs, _ = env.reset(seed=0); policy.reset(obs)                                        # doctest: +SKIP
>>> obs, r, terminated, truncated, info = env.step(policy.act(obs))                      # doctest: +SKIP

The ``model`` may be any object with ``n_points`` and ``reproduce(constraints)`` (the TLFSD
signature); :class:`GMRMeanPlanner` is such a baseline.

Nothing here imports gymnasium: the environments are only stepped through their methods.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError

__all__ = ["TLFSDPolicy", "VectorTLFSDPolicy", "GMRMeanPlanner", "refine_in_env", "evaluate_policy",
           "EvaluationResult", "plan_action", "follow_plan"]


# ---------------------------------------------------------------------------------------------- helpers
def _as_state(observation: Any, key: str, n: int | None, batched: bool) -> np.ndarray:
    """The planning state from an observation dict (``observation[key]``) or an array, float64."""
    x = observation[key] if isinstance(observation, dict) else observation
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64)
    want = 2 if batched else 1
    if x.ndim != want or (n is not None and x.shape[-1] != n):
        shape = "(B, n)" if batched else "(n,)"
        raise DimensionMismatchError(f"observation {key!r} has shape {x.shape}; expected {shape} with n={n}")
    return x


def _as_phase(observation: Any, key: str | None, batched: bool) -> np.ndarray | None:
    """The phase ``(B,)`` / ``()`` from an observation dict, or None when it has none."""
    if key is None or not isinstance(observation, dict) or key not in observation:
        return None
    p = observation[key]
    if isinstance(p, Tensor):
        p = p.detach().cpu().numpy()
    p = np.asarray(p, dtype=np.float64)
    return p.reshape(-1) if batched else p.reshape(())


def plan_action(plan: Tensor, k: Tensor, horizon: int) -> Tensor:
    """The target after step ``k``: the plan at phase ``(k + 1) / horizon``, linearly interpolated.

    Parameters
    ----------
    plan : Tensor ``(B, T, n)``
    k : LongTensor ``(B,)``
        Step index of each plan's follower (0 at the start).
    horizon : int
        Steps of the nominal motion ``H``.

    Returns
    -------
    Tensor ``(B, n)``
        ``plan[k + 1]`` when ``H = T - 1``; the last point once ``k + 1 >= H``.
    """
    T = plan.shape[-2]
    s = ((k + 1).to(plan.dtype) / horizon).clamp(0.0, 1.0) * (T - 1)
    i0 = s.floor().long().clamp(max=T - 1)
    i1 = (i0 + 1).clamp(max=T - 1)
    w = (s - i0.to(plan.dtype))[:, None]
    ar = torch.arange(plan.shape[0], device=plan.device)
    return plan[ar, i0] * (1 - w) + plan[ar, i1] * w


def _phase_index(k: int, horizon: int, T: int) -> int:
    """The plan index of step ``k`` (nearest point)."""
    return int(round(min(k / horizon, 1.0) * (T - 1)))


# ---------------------------------------------------------------------------------------------- baselines
class GMRMeanPlanner:
    """A planner that ignores the constraints and returns the successful set's plain GMR mean.

    The baseline "follow the demonstrated mean": ``reproduce`` returns ``model.gmr("successful",
    mode)[0]`` (``(T, n)``, or ``(B, T, n)`` for batched constraint values).
    """

    def __init__(self, model: Any, mode: int = 0):
        self.mean = model.gmr("successful", mode=mode)[0]
        self.n_points = int(model.n_points)

    def reproduce(self, constraints: dict | None = None, *, return_info: bool = False):
        B = None
        for v in (constraints or {}).values():
            t = torch.as_tensor(v)
            if t.ndim == 2:
                B = t.shape[0]
        X = self.mean if B is None else self.mean.expand(B, *self.mean.shape).clone()
        return (X, {}) if return_info else X


# ---------------------------------------------------------------------------------------------- policies
class _Follower:
    def __init__(self, model: Any, goal: Any, horizon: int | None, replan_every: int | None, state_key: str,
                 phase_key: str | None):
        if not hasattr(model, "reproduce") or not hasattr(model, "n_points"):
            raise InputError("model must be a fitted TLFSD (or any object with n_points and reproduce(constraints))")
        self.model = model
        self.T = int(model.n_points)
        self.horizon = int(horizon) if horizon is not None else self.T - 1
        if self.horizon < 1:
            raise InputError(f"horizon must be a positive number of steps, got {horizon!r}")
        if replan_every is not None and (not isinstance(replan_every, int) or replan_every < 1):
            raise InputError(f"replan_every must be None or a positive int (steps), got {replan_every!r}")
        self.replan_every = replan_every
        self.state_key = state_key
        self.phase_key = phase_key
        g = goal.detach().cpu().numpy() if isinstance(goal, Tensor) else goal
        self.goal = np.asarray(g, dtype=np.float64).reshape(-1)
        self.n = self.goal.shape[0]
        self.n_reproduce_calls = 0

    def _reproduce(self, index: int, states: np.ndarray) -> Tensor:
        """``reproduce({index: states, -1: goal})``; ``states`` ``(n,)`` or ``(B, n)``."""
        self.n_reproduce_calls += 1
        dev = getattr(self.model, "device", None)
        dt = getattr(self.model, "dtype", torch.float64)
        cons = {index: torch.as_tensor(states, dtype=dt, device=dev),
                -1: torch.as_tensor(self.goal, dtype=dt, device=dev)}
        if index == self.T - 1 or index == -1:  # at the goal index: the goal constraint alone
            cons = {-1: cons[index]}
        with torch.no_grad():
            return self.model.reproduce(cons)

    def _due(self, k: int) -> bool:
        r = self.replan_every
        return r is not None and 0 < k < self.horizon and k % r == 0


class TLFSDPolicy(_Follower):
    """Follow a TLFSD reproduction in one environment.

    Parameters
    ----------
    model : TLFSD
        Fitted; its ``n_points`` ``T`` is the plan's resolution (``T = horizon + 1`` lines phases up).
    goal : array-like ``(n,)``
        The goal state (e.g. ``env.unwrapped.goal``), pinned at the plan's last point.
    horizon : int, optional
        The env's nominal steps ``H`` (default ``T - 1``).
    replan_every : int, optional
        Re-plan from the current state every this many steps (None: follow the first plan).
    state_key, phase_key : str
        Observation keys of the planning state and of the phase (``k / H``). Without a phase in
        the observation the policy counts steps itself.

    Attributes
    ----------
    plan : Tensor ``(T, n)``
        The trajectory being followed.
    n_reproduce_calls : int
        How many times the model was asked to plan.
    """

    def __init__(self, model: Any, goal: Any, *, horizon: int | None = None, replan_every: int | None = None,
                 state_key: str = "agent_pos", phase_key: str | None = "phase"):
        super().__init__(model, goal, horizon, replan_every, state_key, phase_key)
        self.plan: Tensor | None = None
        self._k = 0

    def reset(self, observation: Any) -> Tensor:
        """Plan from the observed start to the goal; returns the plan ``(T, n)``."""
        x = _as_state(observation, self.state_key, self.n, batched=False)
        self.plan = self._reproduce(0, x)
        self._k = 0
        return self.plan

    def step_index(self, observation: Any) -> int:
        """The plan step ``k`` of this observation: ``round(phase * horizon)``, or the steps counted."""
        p = _as_phase(observation, self.phase_key, batched=False)
        return int(round(float(p) * self.horizon)) if p is not None else self._k

    def act(self, observation: Any) -> np.ndarray:
        """The next target state ``(n,)`` (float64) for this observation."""
        if self.plan is None:
            self.reset(observation)
        x = _as_state(observation, self.state_key, self.n, batched=False)
        k = self.step_index(observation)
        if self._due(k):
            self.plan = self._reproduce(_phase_index(k, self.horizon, self.T), x)
        a = plan_action(self.plan[None], torch.tensor([k], device=self.plan.device), self.horizon)[0]
        self._k = k + 1
        return a.cpu().numpy()


class VectorTLFSDPolicy(_Follower):
    """Follow TLFSD reproductions in all sub-environments of a vector env, planned in one batch.

    ``reset(observations)`` plans every sub-environment's start in **one** batched
    ``reproduce({0: starts (B, n), -1: goal})`` call. ``act(observations)`` returns ``(B, n)``
    actions; sub-environments that autoreset (their phase is back to 0 after they had moved on)
    are re-planned together in one call on that step; with ``replan_every`` all sub-environments
    due at the same phase index are re-planned in one call. Parameters as for :class:`TLFSDPolicy`.

    Attributes
    ----------
    plans : Tensor ``(B, T, n)``
    n_reproduce_calls : int
    """

    def __init__(self, model: Any, goal: Any, *, horizon: int | None = None, replan_every: int | None = None,
                 state_key: str = "agent_pos", phase_key: str | None = "phase"):
        super().__init__(model, goal, horizon, replan_every, state_key, phase_key)
        self.plans: Tensor | None = None
        self._k: np.ndarray | None = None
        self._fresh: np.ndarray | None = None

    def reset(self, observations: Any) -> Tensor:
        """Plan all sub-environments from their observed starts; returns ``(B, T, n)``."""
        X = _as_state(observations, self.state_key, self.n, batched=True)
        self.plans = self._reproduce(0, X)
        self._k = np.zeros(X.shape[0], dtype=np.int64)
        self._fresh = np.ones(X.shape[0], dtype=bool)
        return self.plans

    def step_indices(self, observations: Any) -> np.ndarray:
        """``(B,)`` plan steps of the observations (as :meth:`TLFSDPolicy.step_index`), without advancing."""
        p = _as_phase(observations, self.phase_key, batched=True)
        return np.rint(p * self.horizon).astype(np.int64) if p is not None else self._k.copy()

    def act(self, observations: Any) -> np.ndarray:
        """Next target states ``(B, n)`` (float64)."""
        if self.plans is None:
            self.reset(observations)
        X = _as_state(observations, self.state_key, self.n, batched=True)
        if X.shape[0] != self.plans.shape[0]:
            raise DimensionMismatchError(f"{X.shape[0]} observations for {self.plans.shape[0]} planned sub-envs; "
                                         "call reset() with the new batch")
        k = self.step_indices(observations)
        # sub-environments that started a new episode (autoreset) need a plan from their new start
        new = (k == 0) & ~self._fresh
        if new.any():
            rows = np.flatnonzero(new)
            self.plans[torch.as_tensor(rows, device=self.plans.device)] = self._reproduce(0, X[rows])
        if self.replan_every is not None:
            due = np.array([self._due(int(ki)) for ki in k], dtype=bool)
            idx = np.array([_phase_index(int(ki), self.horizon, self.T) for ki in k])
            for i in np.unique(idx[due]):
                rows = np.flatnonzero(due & (idx == i))
                self.plans[torch.as_tensor(rows, device=self.plans.device)] = self._reproduce(int(i), X[rows])
        a = plan_action(self.plans, torch.as_tensor(k, device=self.plans.device), self.horizon)
        self._fresh[:] = False
        self._k = k + 1
        return a.cpu().numpy()


# ---------------------------------------------------------------------------------------------- rollouts
def follow_plan(env: Any, plan: Any, *, seed: int | None = None, start: Any = None) -> dict[str, Any]:
    """Roll a fixed plan ``(T, n)`` out open-loop in ``env`` from a reset.

    Parameters
    ----------
    env : gymnasium.Env
        A reaching env (``env.unwrapped.horizon`` steps nominally).
    plan : array-like ``(T, n)``
    seed, start
        Passed to ``env.reset`` (``start`` as ``options={"start": start}``).

    Returns
    -------
    dict
        ``is_success`` (bool), ``path`` (``(k + 1, n)`` visited states), ``steps`` (int).
    """
    P = torch.as_tensor(plan, dtype=torch.float64)
    if P.ndim != 2:
        raise DimensionMismatchError(f"plan has shape {tuple(P.shape)}; expected (T, n)")
    H = int(env.unwrapped.horizon)
    obs, info = env.reset(seed=seed, options={"start": np.asarray(start)} if start is not None else None)
    path = [np.asarray(obs["agent_pos"], dtype=np.float64)]
    k, success = 0, False
    while True:
        a = plan_action(P[None], torch.tensor([k]), H)[0].numpy()
        obs, _, terminated, truncated, info = env.step(a)
        path.append(np.asarray(obs["agent_pos"], dtype=np.float64))
        k += 1
        success = bool(info.get("is_success", False))
        if terminated or truncated:
            break
    return {"is_success": success, "path": np.stack(path), "steps": k}


def refine_in_env(model: Any, env: Any, *, seed: int | None = None, start: Any = None, goal: Any = None,
                  max_iterations: int = 5, n_candidates: int = 1, generator: torch.Generator | None = None,
                  successful: Any = None, failed: Any = None):
    """Iterative refinement (paper Sec. IV-E) labelled by the environment's ``info["is_success"]``.

    Resets ``env`` (``seed``, or a given ``start``), conditions on ``{0: start, -1: goal}`` and calls
    :meth:`TLFSD.refine` with a label that rolls each candidate trajectory out in ``env`` from that
    same start (:func:`follow_plan`) and returns the episode's ``is_success``. Failed candidates
    join the failed set and the model is refitted, until one succeeds or ``max_iterations``.

    Parameters
    ----------
    model : TLFSD
        Refitted in place.
    env : gymnasium.Env
        A reaching env from :mod:`tlfsd_torch.envs`.
    seed, start
        Which start to refine for.
    goal : array-like ``(n,)``, optional
        Default ``env.unwrapped.goal``.
    max_iterations, n_candidates, generator, successful, failed
        As for :func:`tlfsd_torch.refine.refine`.

    Returns
    -------
    RefinementHistory
        With ``history.rollouts``: the :func:`follow_plan` result of every candidate, in order.
    """
    u = env.unwrapped
    obs, _ = env.reset(seed=seed, options={"start": np.asarray(start)} if start is not None else None)
    x0 = np.asarray(obs["agent_pos"], dtype=np.float64)
    g = np.asarray(u.goal if goal is None else goal, dtype=np.float64)
    rollouts: list[dict[str, Any]] = []

    def label(X: Tensor) -> bool:
        r = follow_plan(env, X.detach().cpu(), start=x0)
        rollouts.append(r)
        return r["is_success"]

    dt = getattr(model, "dtype", torch.float64)
    cons = {0: torch.as_tensor(x0, dtype=dt), -1: torch.as_tensor(g, dtype=dt)}
    hist = model.refine(cons, label, max_iterations=max_iterations, n_candidates=n_candidates,
                        successful=successful, failed=failed, generator=generator)
    hist.rollouts = rollouts
    return hist


@dataclass
class EvaluationResult:
    """Outcome of :func:`evaluate_policy`.

    Attributes
    ----------
    successes : ndarray of bool ``(N,)``
        ``info["is_success"]`` of each episode (seed ``seed + i``).
    paths : list of ndarray ``(k_i + 1, n)``
        Visited states of each episode.
    seeds : list of int
    n_reproduce_calls : int
        Planning calls the policy made.
    """

    successes: np.ndarray
    paths: list[np.ndarray] = field(repr=False)
    seeds: list[int] = field(repr=False)
    n_reproduce_calls: int = 0

    @property
    def success_rate(self) -> float:
        """Fraction of successful episodes."""
        return float(np.mean(self.successes))


def evaluate_policy(model: Any, env_fn: Callable[[], Any] | str, n_episodes: int = 100, *, seed: int = 0,
                    goal: Any = None, replan_every: int | None = None, env_kwargs: dict | None = None
                    ) -> EvaluationResult:
    """Evaluate a model as a policy over ``n_episodes`` random starts in one vector env.

    Sub-environment ``i`` is reset with seed ``seed + i`` (the seeds LeRobot's ``eval_policy`` uses
    with ``start_seed=seed``), all starts are planned in one batched call, and every sub-env is
    stepped until its episode ends (its first ``terminated or truncated``).

    Parameters
    ----------
    model : TLFSD or planner
    env_fn : str or callable
        A registered env id (made with ``gymnasium.make(env_fn, **env_kwargs)``) or a factory.
    n_episodes, seed : int
    goal : array-like, optional
        Default the env's goal.
    replan_every : int, optional
        Passed to :class:`VectorTLFSDPolicy`.

    Returns
    -------
    EvaluationResult
    """
    import gymnasium as gym

    if not isinstance(n_episodes, int) or n_episodes < 1:
        raise InputError(f"n_episodes must be a positive int, got {n_episodes!r}")
    make = (lambda: gym.make(env_fn, **(env_kwargs or {}))) if isinstance(env_fn, str) else env_fn
    venv = gym.vector.SyncVectorEnv([make for _ in range(n_episodes)],
                                    autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    try:
        u = venv.envs[0].unwrapped
        policy = VectorTLFSDPolicy(model, u.goal if goal is None else goal, horizon=u.horizon,
                                   replan_every=replan_every)
        seeds = [seed + i for i in range(n_episodes)]
        obs, _ = venv.reset(seed=seeds)
        policy.reset(obs)
        paths: list[list[np.ndarray]] = [[o] for o in obs["agent_pos"]]
        done = np.zeros(n_episodes, dtype=bool)
        success = np.zeros(n_episodes, dtype=bool)
        while not done.all():
            a = policy.act(obs)
            obs, _, term, trunc, info = venv.step(a)
            end = (term | trunc) & ~done
            for i in np.flatnonzero(~done):
                # SAME_STEP autoreset: an ending sub-env's last state is in final_obs
                last = info["final_obs"][i]["agent_pos"] if end[i] else obs["agent_pos"][i]
                paths[i].append(np.asarray(last, dtype=np.float64))
            if end.any():
                fin = info["final_info"]
                success[end] = np.asarray(fin["is_success"], dtype=bool)[end]
            done |= end
        return EvaluationResult(success, [np.stack(p) for p in paths], seeds, policy.n_reproduce_calls)
    finally:
        venv.close()
