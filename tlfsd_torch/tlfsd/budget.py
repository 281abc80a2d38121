"""How much of ``eta*`` a reproduction uses: the grid of failure weights and the budget's choice.

Unless ``failure_strength`` fixes the fraction (or ``strict`` the weight), every candidate is
solved on a grid of fractions of its ``eta*`` (:data:`FRACTIONS`, dense near the knife edge) and
each problem takes the largest one within its *divergence budget*:

- ``budget="trust"``: the reproduction stays within ``divergence_budget * T`` of the
  successful-only one (``eta = 0``) in the successful + elastic metric ``A``:
  ``(X - X0)^T A (X - X0) <= divergence_budget * T`` (a trust region);
- ``budget="tube"``: every point stays inside the demonstrated tube, its squared Mahalanobis
  distance under mode 0's GMR at most ``divergence_budget`` times the largest one of any
  successful demo, or at most what the success-only solution already has where a displaced start
  puts it outside.

Both grow with ``eta`` along the solution path, so the choice is a 1-D root find: bisection on the
grid, batched over the problems.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from ..config import TLFSDConfig

if TYPE_CHECKING:
    from .plan import Plan

__all__ = ["FRACTIONS", "FAILED_ONLY_FRACTION", "eta_grid", "affine", "budget_choice"]

FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)
# without successful demos there is no budget metric: a fixed fraction of eta*
FAILED_ONLY_FRACTION = 0.9


def eta_grid(eta_critical: Tensor, config: TLFSDConfig, *, has_successful: bool,
             failure_strength: float | None) -> Tensor:
    """The failure weights every candidate is solved at, ``(C, G)``.

    ``eta_critical (C,)`` (``inf`` where the failed term vanishes: weight 0); ``strict``: the
    configured ``eta`` itself (``G = 1``); ``failure_strength``: that fraction (``G = 1``); else
    :data:`FRACTIONS` (without successful demos :data:`FAILED_ONLY_FRACTION`, or 0 with
    ``failure="clearance"``). Capped at the configured ``eta``.
    """
    dt, dev = eta_critical.dtype, eta_critical.device
    C = eta_critical.shape[0]
    if config.strict:
        return torch.full((C, 1), float(config.eta_limit), dtype=dt, device=dev)
    if failure_strength is not None:
        fr = torch.as_tensor(failure_strength, dtype=dt, device=dev).reshape(1)
    elif not has_successful:
        # with the clearance the failed set acts through it; the concave term is what overshoots
        fr = torch.tensor([0.0 if config.clearing else FAILED_ONLY_FRACTION], dtype=dt, device=dev)
    else:
        fr = torch.tensor(FRACTIONS, dtype=dt, device=dev)
    finite = torch.isfinite(eta_critical)
    base = torch.where(finite, eta_critical, torch.zeros_like(eta_critical))
    etas = base[:, None] * fr
    if config.eta_limit is not None:
        etas = etas.clamp(max=float(config.eta_limit))
    return etas


def affine(B0: Tensor, BK: Tensor, cidx: Tensor, g: Tensor, cv: Tensor) -> Tensor:
    """``B0[c, g] + BK[c, g] @ cv`` per problem, ``(R, T, n)``, one matrix product per distinct (c, g).

    ``B0 (C, G, T, n)``, ``BK (C, G, T, n, k n)``, ``cidx``, ``g`` ``(R,)`` long, ``cv (R, k n)``.
    """
    C, G, T, n, kn = BK.shape
    R = cv.shape[0]
    key = cidx * G + g
    uniq = torch.unique(key)
    if uniq.numel() == 1:
        k = int(uniq)
        return B0[k // G, k % G] + (BK[k // G, k % G].reshape(T * n, kn) @ cv.T).T.reshape(R, T, n)
    out = B0.new_empty(R, T, n)
    for k in uniq.tolist():
        rows = (key == k).nonzero()[:, 0]
        out[rows] = B0[k // G, k % G] + (BK[k // G, k % G].reshape(T * n, kn) @ cv[rows].T).T.reshape(-1, T, n)
    return out


def budget_choice(plan: Plan, cidx: Tensor, cv: Tensor, config: TLFSDConfig, tube2: float) -> Tensor:
    """Index into each problem's eta grid, ``(R,)``, for modes ``cidx (R,)`` and values ``cv (R, k n)``.

    The largest grid point within the budget (module docstring); ``tube2`` is the demonstrated
    tube's squared radius (:attr:`~tlfsd_torch.tlfsd.state.FittedState.tube2`).
    """
    G = plan.etas.shape[1]
    R = cv.shape[0]
    if G == 1:
        return torch.zeros(R, dtype=torch.long, device=cv.device)
    g0 = torch.zeros(R, dtype=torch.long, device=cv.device)
    if config.budget == "tube":
        W0, WK = plan.white0, plan.whiteK
        maha0 = (affine(W0, WK, cidx, g0, cv) ** 2).sum(-1)  # (R, T)
        allowed = maha0.clamp(min=tube2 * config.divergence_budget) * (1 + 1e-9)

        def ok(g: Tensor) -> Tensor:
            return ((affine(W0, WK, cidx, g, cv) ** 2).sum(-1) <= allowed).all(-1)
    else:
        c1 = torch.cat([cv.new_ones(cv.shape[0], 1), cv], -1)  # (R, 1 + k n); also with no constraints
        limit = config.divergence_budget * plan.basis0.shape[2]

        def ok(g: Tensor) -> Tensor:
            D = torch.einsum("ra,rab,rb->r", c1, plan.trust[cidx, g], c1)
            return D <= limit

    lo = torch.zeros(R, dtype=torch.long, device=cv.device)  # always within budget (eta = 0)
    hi = torch.full((R,), G - 1, dtype=torch.long, device=cv.device)
    while bool((hi > lo).any()):
        mid = (lo + hi + 1) // 2
        good = ok(mid)
        lo = torch.where(good, mid, lo)
        hi = torch.where(good, hi, mid - 1)
    return lo
