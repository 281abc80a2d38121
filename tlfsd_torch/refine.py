"""Iterative refinement (paper Sec. IV-E): reproduce, label, add to the matching set, refit, repeat.

>>> history = model.refine({0: start, -1: goal}, label=env_success)        # doctest: +SKIP
>>> history.succeeded, len(history.steps)                                  # doctest: +SKIP

``label`` is any callable ``(T, n) tensor -> bool``: an environment's success test, a geometric
check, or a person's answer (:func:`console_labeller`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import torch
from torch import Tensor

from .clearance.hazard import default_floor
from .config import TLFSDConfig
from .errors import ConstraintError, InputError

__all__ = ["RefinementStep", "RefinementHistory", "Refinable", "refine", "crossing_balls", "console_labeller"]

Labeller = Callable[[Tensor], bool]


class Refinable(Protocol):
    """What :func:`refine` uses of a model (:class:`~tlfsd_torch.TLFSD` has it all)."""

    config: TLFSDConfig
    successful_: Tensor
    failed_: Tensor
    crossings_: Tensor | None

    def check_fitted(self) -> None: ...
    def fit(self, successful: Any = None, failed: Any = None) -> Any: ...
    def reproduce(self, constraints: dict | None = None, **kwargs: Any) -> Any: ...
    def sample(self, constraints: dict | None = None, n_samples: int = 1, **kwargs: Any) -> Tensor: ...
    def set_crossings(self, crossings: Any) -> Any: ...
    def configure(self, **changes: Any) -> Any: ...


class RefinementStep(NamedTuple):
    """One labelled candidate: ``(iteration, trajectory (T, n), label)``.

    ``iteration`` counts from 1; with ``n_candidates > 1`` several steps share an iteration
    (the first of them is the reproduction, the others samples).
    """

    iteration: int
    trajectory: Tensor
    label: bool


@dataclass
class RefinementHistory:
    """What :func:`refine` did.

    Attributes
    ----------
    steps : list of RefinementStep
        Every labelled candidate, in order.
    model : TLFSD
        The final model (the one whose candidate succeeded, or the last refit).
    succeeded : bool
        Whether some candidate was labelled successful.
    constraints : dict
        The constraints every candidate was reproduced under.
    initial_demos : list of (ndarray, bool)
        The demos the refinement started from, with their labels (drawn by :meth:`plot`).
    """

    steps: list[RefinementStep] = field(default_factory=list)
    model: Any = None
    succeeded: bool = False
    constraints: dict = field(default_factory=dict)
    initial_demos: list = field(default_factory=list, repr=False)  # [(ndarray (T, n), successful?)]

    @property
    def n_iterations(self) -> int:
        """Number of iterations run (reproduce-label rounds)."""
        return max((s.iteration for s in self.steps), default=0)

    @property
    def reproductions(self) -> list[RefinementStep]:
        """The first candidate (the model's reproduction) of every iteration."""
        seen: set[int] = set()
        out = []
        for s in self.steps:
            if s.iteration not in seen:
                seen.add(s.iteration)
                out.append(s)
        return out

    @property
    def solution(self) -> Tensor | None:
        """The first candidate labelled successful, or ``None``."""
        return next((s.trajectory for s in self.steps if s.label), None)

    def plot(self, ax: Any = None, *, demos: bool = True, samples: bool = True) -> Any:
        """Draw every iteration's candidates on a 2D axis, coloured by label.

        Successful candidates are green, failed ones red (the reproductions solid and darker
        with the iteration, extra samples thin); the model's initial demos are drawn dashed
        (``demos``) and the constraints as black dots. Returns the axis.
        """
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(6, 5))
        first = {s.iteration: s for s in self.reproductions}
        n_it = max(self.n_iterations, 1)
        for s in self.steps:
            X = s.trajectory.detach().cpu().numpy()
            if X.shape[-1] < 2:
                raise InputError("RefinementHistory.plot draws 2D trajectories (n >= 2)")
            shade = 0.35 + 0.65 * s.iteration / n_it
            color = (0.0, 0.55 * shade, 0.0) if s.label else (0.85 * shade, 0.1, 0.1)
            if first[s.iteration] is s:
                ax.plot(X[:, 0], X[:, 1], color=color, lw=2, zorder=3,
                        label=f"iteration {s.iteration}: {'success' if s.label else 'failure'}")
            elif samples:
                ax.plot(X[:, 0], X[:, 1], color=color, lw=0.7, alpha=0.6, zorder=2)
        if demos:
            for Xd, ok in self.initial_demos:
                ax.plot(Xd[:, 0], Xd[:, 1], "--", color="tab:green" if ok else "tab:red", lw=1.2, zorder=2)
        for v in self.constraints.values():
            p = torch.as_tensor(v).detach().cpu().reshape(-1).numpy()
            ax.plot(p[0], p[1], "ko", ms=6, zorder=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best", fontsize=8)
        return ax


def refine(model: Refinable, constraints: dict | None, label: Labeller, *, max_iterations: int = 5,
           n_candidates: int = 1, successful: Any = None, failed: Any = None,
           generator: torch.Generator | None = None) -> RefinementHistory:
    """Refine a model by labelling its own reproductions (paper Sec. IV-E).

    Each iteration reproduces under ``constraints``; with ``n_candidates > 1`` it also draws
    ``n_candidates - 1`` samples of the trajectory distribution (:meth:`TLFSD.sample`). All
    candidates are labelled together by ``label(X) -> bool``. If any is successful the loop stops
    (the model is not refitted). Otherwise every candidate joins the failed set, the model is
    refitted with its hyper-parameters, and the next iteration starts, up to ``max_iterations``.

    Where the model keeps a clearance from the failed set (``failure="clearance"``, and
    ``"auto"`` for Cartesian-only models) a failed iteration is used for what it proves instead:
    the deviation from the failed demos was too small. The model is not refitted (unless it has
    no failed demos yet: then the failed candidates become its failed set); its
    ``clearance_floor`` grows by :data:`FLOOR_GROWTH` (at least :data:`FIRST_FLOOR` of the
    chord), so the next reproduction keeps that clearance from the failed mean and from every
    failed demo (:mod:`tlfsd_torch.clearance.hazard`); where it does not fit inside the bound it is
    bisected towards the last one (and the last one kept if none is certified or feasible). And
    where a failed candidate came within that floor of a failed demo, at any phase, both could
    have met the hazard there: those places become crossing balls (:func:`crossing_balls`,
    :meth:`TLFSD.set_crossings`) that every later reproduction keeps clear of at every time. The
    final model keeps the floor and the balls it used last, so it reproduces the last candidate.
    (Appending failed reproductions to the failed set instead bends the path into loops.)

    Parameters
    ----------
    model : TLFSD
        Refitted in place (its hyper-parameters are kept); with the clearance, not refitted: each
        iteration reproduces at its floor (a per-call setting), and the model keeps the last one
        (``clearance_floor``) and the crossing balls it learned.
    constraints : dict
        Single (unbatched) constraints, as for :meth:`TLFSD.reproduce`.
    label : callable
        ``(T, n) tensor -> bool``, True for success.
    max_iterations, n_candidates : int
    successful, failed : demonstrations, optional
        The starting sets (anything :meth:`TLFSD.fit` accepts). ``None`` for both: the model's
        own fitted sets (``model.successful_`` / ``model.failed_``); giving one uses it and an
        empty other set.
    generator : torch.Generator, optional
        For the extra candidates' samples.

    Returns
    -------
    RefinementHistory
    """
    _check_arguments(max_iterations, n_candidates, label)
    if successful is None and failed is None:
        model.check_fitted()
    else:  # fit the raw demos once (resampling the resampled ones again would move them)
        model.fit(successful=successful, failed=failed)
    S, F = model.successful_, model.failed_
    cons = dict(constraints or {})
    hist = RefinementHistory(model=model, constraints=cons)
    hist.initial_demos = [(x.detach().cpu().numpy(), True) for x in S] + [(x.detach().cpu().numpy(), False) for x in F]
    floor: tuple[float, float] | None = None  # (the floor used, the next one to try)
    used: float | None = None  # the floor of the last reproduction, where refinement chose it
    given, proved = model.crossings_, []  # the model's own crossing balls; the failed candidates so far
    for it in range(1, max_iterations + 1):
        cands, used = _candidates(model, cons, floor, used, n_candidates, generator)
        labels = [bool(label(c)) for c in cands]
        hist.steps += [RefinementStep(it, c, lab) for c, lab in zip(cands, labels, strict=True)]
        if any(labels):
            hist.succeeded = True
            break
        if it == max_iterations:
            break
        if model.config.clearing and F.shape[0]:  # every candidate failed: learn from it, no refit
            proved.append(torch.stack(cands))
            current = used if used is not None else default_floor(model.config, S.shape[0] > 0)
            floor = _learn(model, F, proved, given, current)
            continue
        bad = [c for c, lab in zip(cands, labels, strict=True) if not lab]
        F = torch.cat([F, torch.stack(bad)])
        model.fit(successful=S if S.shape[0] else None, failed=F if F.shape[0] else None)
    if used is not None:  # the final model reproduces the last candidate
        model.configure(clearance_floor=used)
    return hist


def _candidates(model: Refinable, cons: dict, floor: tuple[float, float] | None, used: float | None,
                n_candidates: int, generator: torch.Generator | None) -> tuple[list[Tensor], float | None]:
    """One iteration's candidates (the reproduction, then samples) and the floor the reproduction used."""
    X, used = _reproduce(model, cons, floor, used)
    if X.ndim != 2:
        raise ConstraintError("refine() takes single (unbatched) constraint values")
    cands = [X]
    if n_candidates > 1:
        cands += list(model.sample(cons, n_candidates - 1, generator=generator))
    return cands, used


def _learn(model: Refinable, F: Tensor, proved: list[Tensor], given: Tensor | None, used: float
           ) -> tuple[float, float]:
    """What the failed candidates ``proved`` (every iteration's, ``(C, T, n)`` each) teach a clearing model
    reproducing at the floor ``used``: the crossing balls (:func:`crossing_balls`, clustered again with the
    earlier ones: no duplicates; after the model's own ``given``) and the floor to try next, ``(used, next)``."""
    X = proved[-1][0]
    new = crossing_balls(F, torch.cat(proved), max(used, FIRST_FLOOR) * float((X[-1] - X[0]).norm()))
    if new.shape[0]:
        model.set_crossings(new if given is None else torch.cat([given, new]))
    return used, max(FLOOR_GROWTH * used, FIRST_FLOOR)


def crossing_balls(failed: Tensor, trajectories: Tensor, reach: float) -> Tensor:
    """Balls round where failed trajectories met failed demonstrations: what a failed reproduction proves.

    A failed reproduction and a failed demo both met the hazard; where they come within ``reach``
    of each other (at any phases) is where both could have met it. Those points of both, clustered
    by single linkage at ``reach`` (:func:`scipy.sparse.csgraph.connected_components`), give one ball
    per cluster: centre its mean, radius its farthest point's distance from the mean.

    Parameters
    ----------
    failed : Tensor
        ``(N, T, n)`` failed demonstrations.
    trajectories : Tensor
        ``(C, T, n)`` failed reproductions (or ``(T, n)``).
    reach : float
        Data units, ``> 0``.

    Returns
    -------
    Tensor
        ``(P, n + 1)``: centres, then radii (data units); ``P = 0`` where they never meet.
    """
    import numpy as np
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    n = failed.shape[-1]
    Fp, Xp = failed.detach().reshape(-1, n), trajectories.detach().reshape(-1, n)
    if not reach > 0:
        raise InputError(f"reach must be > 0, got {reach}")
    D = torch.cdist(Fp, Xp)
    P = torch.cat([Fp[D.amin(1) <= reach], Xp[D.amin(0) <= reach]])
    if P.shape[0] == 0:
        return P.new_zeros(0, n + 1)
    near = (torch.cdist(P, P) <= reach).cpu().numpy()
    k, lab = connected_components(csr_matrix(near), directed=False)
    lab = torch.as_tensor(lab.astype(np.int64), device=P.device)
    out = []
    for j in range(k):
        pts = P[lab == j]
        c = pts.mean(0)
        out.append(torch.cat([c, (pts - c).norm(dim=-1).amax()[None]]))
    return torch.stack(out)


def _check_arguments(max_iterations: Any, n_candidates: Any, label: Any) -> None:
    if not isinstance(max_iterations, int) or max_iterations < 1:
        raise InputError(f"max_iterations must be a positive int, got {max_iterations!r}")
    if not isinstance(n_candidates, int) or n_candidates < 1:
        raise InputError(f"n_candidates must be a positive int, got {n_candidates!r}")
    if not callable(label):
        raise InputError("label must be a callable trajectory -> bool (e.g. an environment's success test)")


FLOOR_GROWTH = 2.0  # the clearance floor's growth per failed iteration
FIRST_FLOOR = 0.1  # the least floor refinement tries after a failure (a fraction of the chord)


def _reproduce(model: Refinable, cons: dict, floor: tuple[float, float] | None, used: float | None
               ) -> tuple[Tensor, float | None]:
    """The reproduction under the clearance floor ``floor = (previous, next)`` (fractions of the chord),
    and the floor it used (``used`` where ``floor`` is None: the model's own, or the last one chosen).

    ``next`` is a per-call setting (the model is not changed); where it does not fit (the
    clearance solution is neither certified nor feasible, e.g. the floor does not fit inside the
    bound) it is bisected towards ``previous``, three times at most.
    """
    if floor is None:
        return model.reproduce(cons, clearance_floor=used), used
    lo, hi = floor
    for _ in range(4):
        X, info = model.reproduce(cons, return_info=True, clearance_floor=hi)
        c = info["clearance"]
        if X.ndim != 2 or c is None or bool(c["certified"]) or float(c["min_margin"]) >= -1e-9:
            return X, hi  # certified, or at least clear of every row and inside the bound: worth a label
        hi = 0.5 * (lo + hi)
    return model.reproduce(cons, clearance_floor=lo), lo  # none fits: the last floor, which did


def console_labeller(show: bool = True, *, prompt: str = "Was this reproduction successful? [y/n] ",
                     draw: Callable[[Any, Tensor], None] | None = None) -> Labeller:
    """A person as the labeller: show the trajectory (``show``) and ask y/n on stdin.

    ``draw(ax, X)`` adds context to the figure (obstacles, demos); by default only the 2D
    trajectory is drawn. Answers other than y/yes/n/no are asked again.
    """

    def label(X: Tensor) -> bool:
        if show:
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(5, 4))
            P = X.detach().cpu().numpy()
            if draw is not None:
                draw(ax, X)
            ax.plot(P[:, 0], P[:, 1], "b-", lw=2, label="reproduction")
            ax.plot(P[[0, -1], 0], P[[0, -1], 1], "ko")
            ax.set_aspect("equal", adjustable="datalim")
            plt.show(block=False)
            plt.pause(0.1)
        try:
            while True:
                ans = input(prompt).strip().lower()
                if ans in ("y", "yes"):
                    return True
                if ans in ("n", "no"):
                    return False
        finally:
            if show:
                plt.close(fig)

    return label
