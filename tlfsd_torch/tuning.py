"""Choosing ``alpha``, ``smoothness`` and the failure strength by gradient descent.

The paper says the coordinate weights ``alpha`` "can be auto-tuned using meta-optimization".
:meth:`TLFSD.reproduce` is differentiable in ``alpha``, ``smoothness``, ``failure_strength`` and
the constraint values (banded factorisation and solves under autograd; ``eta*`` through its
generalised-eigenvalue derivative), so :func:`tune` simply runs Adam on a user metric of the
reproduction. The discrete choices (mode, budget fraction) are re-made at every step on
detached values, so the metric is piecewise smooth; the best iterate is kept.

Default metric (:func:`similarity_loss`): distance of the reproduction to the successful demos
of its mode in every coordinate system (Cartesian, tangent, Laplacian), each normalised by that
set's own spread so that none dominates by units, plus a hinge that keeps the time-aligned
distance to the failed demos at least what the Cartesian-only reproduction has.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from torch import Tensor

from .errors import InputError
from .metrics import curvature_difference
from .model import TLFSD
from .quadratic.coordinates import COORDINATES, coordinate_stencil
from .quadratic.objective import stencil_apply
from .tlfsd.terms import mode_smoothness

__all__ = ["TuningResult", "tune", "similarity_loss", "coordinate_distances", "failed_distance", "crv_to_set"]

Tunable = Literal["alpha", "smoothness", "failure_strength"]


def _stencil_distance(X: Tensor, demos: Tensor, name: str) -> Tensor:
    """Normalised mean squared distance of ``X (T, n)`` to ``demos (M, T, n)`` in coordinate ``name``, ``()``."""
    st = coordinate_stencil(name, X.shape[-2], dtype=X.dtype, device=X.device)
    Y, D = stencil_apply(st, X), stencil_apply(st, demos)
    size = ((D - D.mean(-2, keepdim=True)) ** 2).sum(-1).mean().clamp_min(torch.finfo(X.dtype).tiny)
    return ((Y[None] - D) ** 2).sum(-1).mean() / size


def coordinate_distances(X: Tensor, demos: Tensor) -> dict[str, Tensor]:
    """Mean squared distance of ``X (T, n)`` to ``demos (M, T, n)`` in each coordinate system.

    Each is normalised by the demos' own size in that coordinate (the mean squared deviation of
    ``M_k D`` from its time average, per demo: translation-invariant and positive for any moving
    demo, even a single one), so the three are unit-free and comparable.
    Returns ``{"cartesian": (), "tangent": (), "laplacian": ()}``.
    """
    return {name: _stencil_distance(X, demos, name) for name in COORDINATES}


def failed_distance(X: Tensor, failed: Tensor) -> Tensor:
    """Mean time-aligned distance ``mean_i mean_t |x_t - f_{i,t}|`` to the failed demos, data units."""
    if failed.shape[0] == 0:
        return X.new_zeros(())
    return (X[None] - failed).norm(dim=-1).mean()


def similarity_loss(X: Tensor, successful: Tensor, failed: Tensor, *, failed_reference: float | None = None,
                    hinge_weight: float = 10.0) -> Tensor:
    """The default tuning metric (lower is better), ``()``.

    ``sum_k d_k(X, successful)`` over Cartesian, tangent and Laplacian coordinates
    (:func:`coordinate_distances`) plus ``hinge_weight * relu(1 - d_f / d_ref)^2`` with ``d_f`` the
    distance to the failed demos (:func:`failed_distance`) and ``d_ref = failed_reference``.
    """
    loss = sum(coordinate_distances(X, successful).values())
    if failed_reference is not None and failed.shape[0]:
        d = failed_distance(X, failed)
        loss = loss + hinge_weight * torch.relu(1.0 - d / failed_reference) ** 2
    return loss


@dataclass
class TuningResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    alpha : tuple of float
        Best coordinate weights (normalised to sum 1), in the model's ``coordinates`` order.
    smoothness : float
    failure_strength : float or None
        ``None`` where it was not tuned (the model's own rule applies).
    loss, initial_loss : float
        Metric at the best and at the initial parameters.
    history : list of dict
        Per step: ``loss``, ``alpha``, ``smoothness``, ``failure_strength``, ``feasible`` (the
        default metric: distance to the failed demos at least the Cartesian-only one's; only
        feasible iterates are kept as best, the initial one being the fallback).
    """

    alpha: tuple[float, ...]
    smoothness: float
    failure_strength: float | None
    loss: float
    initial_loss: float
    history: list[dict] = field(default_factory=list)

    def apply(self, model: TLFSD) -> TLFSD:
        """Set the tuned values on ``model`` (no refit needed: encodings do not depend on them)."""
        changes: dict[str, Any] = {"alpha": tuple(self.alpha), "smoothness": float(self.smoothness)}
        if self.failure_strength is not None:
            changes["failure_strength"] = float(self.failure_strength)
        return model.configure(**changes)

    def plot(self, ax=None):
        """Loss and weights against the step (matplotlib axes)."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3))
        steps = range(len(self.history))
        ax.plot(steps, [h["loss"] for h in self.history], "k-", label="loss")
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        ax.set_yscale("log")
        ax2 = ax.twinx()
        for j in range(len(self.alpha)):
            ax2.plot(steps, [h["alpha"][j] for h in self.history], "--", label=f"alpha[{j}]")
        ax2.set_ylabel("alpha")
        ax2.set_yscale("log")
        ax2.legend(loc="upper right", fontsize=7)
        return ax


_TUNABLE: tuple[str, ...] = ("alpha", "smoothness", "failure_strength")
_MetricFn = Callable[[Tensor, Any], tuple[Tensor, bool]]


def _initial_alpha(model: TLFSD, params: Sequence[str], init_alpha: Sequence[float] | None, steps: Any) -> Tensor:
    """Check the arguments of :func:`tune`; returns the starting weights ``(len(coordinates),)``."""
    model.check_fitted()
    bad = [p for p in params if p not in _TUNABLE]
    if bad or not params:
        raise InputError(f"params must be a non-empty subset of {_TUNABLE}, got {params}")
    if "alpha" in params and len(model.coordinates) < 2:
        raise InputError("tuning alpha needs several coordinates, e.g. TLFSD(coordinates=('cartesian', 'tangent', "
                         "'laplacian'))")
    if not isinstance(steps, int) or steps < 0:
        raise InputError(f"steps must be a non-negative int, got {steps!r}")
    start = init_alpha if init_alpha is not None else model.alpha
    a0 = torch.tensor(list(start), dtype=model.dtype, device=model.device)
    if a0.shape != (len(model.coordinates),) or bool((a0 <= 0).any()):
        raise InputError(f"init_alpha must give {len(model.coordinates)} positive weights, got {a0.tolist()}")
    return a0


class _Unconstrained:
    """The unconstrained leaves Adam moves: ``alpha = softmax(a)``, ``smoothness = exp(s)``,
    ``failure_strength = 0.99 sigmoid(f)``; only those in ``params`` require gradients."""

    def __init__(self, model: TLFSD, params: Sequence[str], a0: Tensor, *, with_alpha: bool):
        dt, dev = model.dtype, model.device
        self.params = tuple(params)
        self.with_alpha = with_alpha or "alpha" in params  # an explicit init_alpha is passed on even untuned
        self.alpha = torch.log(a0 / a0.sum()).clone().requires_grad_("alpha" in params)
        s0 = model.smoothness
        if isinstance(s0, str):  # "auto": start from the whole set's choice (one smoothness is tuned for all modes)
            s0 = mode_smoothness(model.problem())[0]
        self.smoothness = torch.tensor(math.log(s0), dtype=dt, device=dev)
        self.smoothness.requires_grad_("smoothness" in params)
        fs0 = model.failure_strength if model.failure_strength is not None else 0.5
        fs0 = min(max(fs0 / 0.99, 1e-4), 1 - 1e-4)
        self.failure_strength = torch.tensor(math.log(fs0 / (1 - fs0)), dtype=dt, device=dev)
        self.failure_strength.requires_grad_("failure_strength" in params)

    def leaves(self) -> list[Tensor]:
        return [getattr(self, p) for p in _TUNABLE if p in self.params]

    def values(self) -> dict[str, Tensor]:
        """The overrides for :meth:`TLFSD.reproduce` at the current leaves."""
        out: dict[str, Tensor] = {}
        if self.with_alpha:
            out["alpha"] = torch.softmax(self.alpha, 0)
        if "smoothness" in self.params:
            out["smoothness"] = self.smoothness.exp()
        if "failure_strength" in self.params:
            out["failure_strength"] = 0.99 * torch.sigmoid(self.failure_strength)
        return out


def _default_metric(model: TLFSD, constraints: dict) -> _MetricFn:
    """:func:`similarity_loss` to the mode's successful demos, floored by the Cartesian-only failed distance."""
    if model.successful_.shape[0] == 0:
        raise InputError("the default metric needs successful demonstrations; pass metric=")
    d_ref = None
    if "cartesian" in model.coordinates and model.failed_.shape[0]:
        with torch.no_grad():
            ref_alpha = torch.tensor([1.0 if c == "cartesian" else 0.0 for c in model.coordinates],
                                     dtype=model.dtype, device=model.device)
            kw = {"failure_strength": model.failure_strength} if model.failure_strength is not None else {}
            d_ref = float(failed_distance(model.reproduce(constraints, alpha=ref_alpha, **kw), model.failed_))

    def metric_fn(X: Tensor, members: Any) -> tuple[Tensor, bool]:
        S = model.successful_[list(members)]
        # an iterate that comes closer to the failed set than the Cartesian-only one is not kept
        ok = d_ref is None or float(failed_distance(X.detach(), model.failed_)) >= d_ref
        return similarity_loss(X, S, model.failed_, failed_reference=d_ref), ok

    return metric_fn


def _record(model: TLFSD, vals: dict[str, Tensor], loss: Tensor, feasible: bool) -> dict:
    """One entry of :attr:`TuningResult.history` (floats)."""
    if "alpha" in vals:
        alpha = vals["alpha"].detach()
    else:
        w = model.alpha
        alpha = torch.tensor(w) / sum(w)
    return {"loss": float(loss.detach()), "alpha": tuple(float(v) for v in alpha),
            "smoothness": float(vals["smoothness"].detach()) if "smoothness" in vals else model.smoothness,
            "failure_strength": float(vals["failure_strength"].detach()) if "failure_strength" in vals else None,
            "feasible": feasible}


def _step_range(steps: int, progress: bool):
    it = range(steps + 1)
    if progress:
        from tqdm.auto import tqdm

        return tqdm(it, desc="tuning", leave=False)
    return it


def tune(model: TLFSD, constraints: dict, *, params: Sequence[Tunable] = ("alpha", "smoothness"),
         metric: Callable[[Tensor], Tensor] | None = None, init_alpha: Sequence[float] | None = None,
         steps: int = 60, lr: float = 0.1, progress: bool = False) -> TuningResult:
    """Tune the model's ``alpha`` / ``smoothness`` / ``failure_strength`` for one constraint set.

    Parameters
    ----------
    model : TLFSD
        Fitted; its ``coordinates`` say which weights exist. It is not changed.
    constraints : dict
        As for :meth:`TLFSD.reproduce` (single points).
    params : subset of {"alpha", "smoothness", "failure_strength"}
        What to tune; the rest stays at the model's values. ``alpha`` is parametrised by a
        softmax (positive, sum 1), ``smoothness`` by its log, ``failure_strength`` by
        ``0.99 * sigmoid``.
    metric : callable ``X (T, n) -> ()``, optional
        Lower is better. Default: :func:`similarity_loss` against the successful demos of the
        reproduction's mode, with the failed distance of the Cartesian-only reproduction
        (``alpha = (1, 0, 0)``) as the floor.
    init_alpha : sequence of float, optional
        Starting weights (default: the model's).
    steps, lr : int, float
        Adam iterations and step size (in the unconstrained parameters).
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    TuningResult
        Best values found (the initial ones if no step improved the metric). Use
        ``result.apply(model)`` to keep them.
    """
    theta = _Unconstrained(model, params, _initial_alpha(model, params, init_alpha, steps),
                           with_alpha=init_alpha is not None)
    metric_fn = _default_metric(model, constraints) if metric is None else (lambda X, members: (metric(X), True))
    opt = torch.optim.Adam(theta.leaves(), lr=lr)
    history: list[dict] = []
    best: dict | None = None
    for step in _step_range(steps, progress):
        vals = theta.values()
        X, info = model.reproduce(constraints, return_info=True, **vals)
        loss, feasible = metric_fn(X, info["mode_members"])
        if not torch.isfinite(loss):
            raise FloatingPointError(f"the tuning metric is not finite at step {step}: {float(loss)}")
        rec = _record(model, vals, loss, feasible)
        history.append(rec)
        # best feasible iterate (the initial one counts even if infeasible, as a fallback)
        if best is None or (feasible and (rec["loss"] < best["loss"] or not best["feasible"])):
            best = rec
        if step == steps:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    return TuningResult(alpha=best["alpha"], smoothness=best["smoothness"], failure_strength=best["failure_strength"],
                        loss=best["loss"], initial_loss=history[0]["loss"], history=history)


def crv_to_set(X: Tensor, demos: Tensor) -> float:
    """Mean curvature difference (:func:`tlfsd_torch.metrics.curvature_difference`) to each demo."""
    return float(curvature_difference(X, demos).mean())



