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
grid, batched over the problems. The budget's metric is precomputed once per plan in the affine
basis of the solution (:func:`budget_metric`), so a choice costs no solve.

:func:`failure_weights` is the one rule that turns fractions of ``eta*`` into failure weights
(strict mode, the cap at ``eta``, no failed term); the grid and the differentiable reproduction
both use it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..quadratic.solver import band_matvec

__all__ = ["FRACTIONS", "FAILED_ONLY_FRACTION", "BudgetMetric", "failure_weights", "eta_grid", "affine",
           "budget_metric", "budget_choice"]

FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)
# without successful demos there is no budget metric: a fixed fraction of eta*
FAILED_ONLY_FRACTION = 0.9


@dataclass(frozen=True)
class BudgetMetric:
    """The divergence budget's metric in a plan's affine basis (``C`` candidates, ``G`` weights).

    Attributes
    ----------
    trust : Tensor or None
        ``(C, G, 1 + k n, 1 + k n)``: ``D(c) = [1 c]^T trust [1 c]`` (``budget="trust"``).
    white0, whiteK : Tensor or None
        ``(C, G, T, n)``, ``(C, G, T, n, k n)``: ``L_t^T (x_t - m_t)`` affine in the values
        (``budget="tube"``).
    """

    trust: Tensor | None = None
    white0: Tensor | None = None
    whiteK: Tensor | None = None


def failure_weights(eta_critical: Tensor, fractions: Tensor, config: TLFSDConfig) -> Tensor:
    """The failure weights ``eta`` of fractions of ``eta*``: the one rule (module docstring).

    ``eta = fraction * eta*``, 0 where ``eta*`` is infinite (no failed term), capped at the
    configured ``eta``; in strict mode the configured ``eta`` itself. ``eta_critical`` and
    ``fractions`` broadcast together (tensors that may carry a graph); so does the result.
    """
    shape = torch.broadcast_shapes(eta_critical.shape, fractions.shape)
    if config.strict:
        return torch.full(shape, float(config.eta_limit), dtype=eta_critical.dtype, device=eta_critical.device)
    finite = torch.isfinite(eta_critical)
    eta = torch.where(finite, eta_critical, torch.zeros_like(eta_critical)) * fractions
    if config.eta_limit is not None:
        eta = eta.clamp(max=float(config.eta_limit))
    return eta.expand(shape)


def eta_grid(eta_critical: Tensor, config: TLFSDConfig, *, has_successful: bool) -> Tensor:
    """The failure weights every candidate is solved at, ``(C, G)``.

    ``eta_critical (C,)`` (``inf`` where the failed term vanishes: weight 0); ``strict``: the
    configured ``eta`` itself (``G = 1``); ``failure_strength``: that fraction (``G = 1``); else
    :data:`FRACTIONS` (without successful demos :data:`FAILED_ONLY_FRACTION`, or 0 with
    ``failure="clearance"``). Capped at the configured ``eta`` (:func:`failure_weights`).
    """
    dt, dev = eta_critical.dtype, eta_critical.device
    if config.strict or config.failure_strength is not None:
        fr = torch.tensor([0.0 if config.strict else config.failure_strength], dtype=dt, device=dev)
    elif not has_successful:
        # with the clearance the failed set acts through it; the concave term is what overshoots
        fr = torch.tensor([0.0 if config.clearing else FAILED_ONLY_FRACTION], dtype=dt, device=dev)
    else:
        fr = torch.tensor(FRACTIONS, dtype=dt, device=dev)
    return failure_weights(eta_critical[:, None], fr, config)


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


def budget_metric(config: TLFSDConfig, A: Tensor, basis0: Tensor, basisK: Tensor, mode0: Any) -> BudgetMetric:
    """The budget's metric of a plan (:class:`BudgetMetric`), computed once per plan.

    Parameters
    ----------
    config : TLFSDConfig
        ``budget`` picks the metric.
    A : Tensor
        ``(C, T, p+1, n, n)`` the successful + elastic bands (the trust region's metric).
    basis0, basisK : Tensor
        ``(C, G, T, n)``, ``(C, G, T, n, k n)``: the solution at zero values and its change per value.
    mode0 : Encoding
        The whole successful set's encoding (the tube's metric).
    """
    if config.budget == "trust":
        # D(c) = (X - X0)^T A (X - X0) with X - X0 = U + V c is a quadratic in the values:
        # a + 2 b^T c + c^T M c, so the trust region costs nothing per reproduction.
        U = basis0 - basis0[:, :1]
        V = basisK - basisK[:, :1]
        W = torch.cat([U[..., None], V], -1)  # (C, G, T, n, 1 + k n)
        AW = band_matvec(A[:, None], W)
        Q = torch.einsum("cgtia,cgtib->cgab", W, AW)  # (C, G, 1 + k n, 1 + k n)
        return BudgetMetric(trust=0.5 * (Q + Q.transpose(-1, -2)))
    # whitened by the tube metric (P = L L^T): maha_t = |L_t^T (x_t - m_t)|^2 = |w0 + W c|^2
    Lt = torch.linalg.cholesky(mode0.precision).transpose(-1, -2)  # (T, n, n)
    return BudgetMetric(white0=(Lt @ (basis0 - mode0.mean)[..., None])[..., 0], whiteK=Lt @ basisK)


def budget_choice(metric: BudgetMetric, G: int, cidx: Tensor, cv: Tensor, config: TLFSDConfig, tube2: float,
                  T: int) -> Tensor:
    """Index into each problem's eta grid of ``G`` weights, ``(R,)``, for modes ``cidx (R,)`` and
    values ``cv (R, k n)``.

    The largest grid point within the budget (module docstring); ``tube2`` is the demonstrated
    tube's squared radius (:attr:`~tlfsd_torch.tlfsd.state.FittedState.tube2`), ``T`` the points
    of a trajectory (the trust region's size is ``divergence_budget * T``).
    """
    R = cv.shape[0]
    if G == 1:
        return torch.zeros(R, dtype=torch.long, device=cv.device)
    g0 = torch.zeros(R, dtype=torch.long, device=cv.device)
    if config.budget == "tube":
        W0, WK = metric.white0, metric.whiteK
        maha0 = (affine(W0, WK, cidx, g0, cv) ** 2).sum(-1)  # (R, T)
        allowed = maha0.clamp(min=tube2 * config.divergence_budget) * (1 + 1e-9)

        def ok(g: Tensor) -> Tensor:
            return ((affine(W0, WK, cidx, g, cv) ** 2).sum(-1) <= allowed).all(-1)
    else:
        c1 = torch.cat([cv.new_ones(cv.shape[0], 1), cv], -1)  # (R, 1 + k n); also with no constraints
        limit = config.divergence_budget * T

        def ok(g: Tensor) -> Tensor:
            D = torch.einsum("ra,rab,rb->r", c1, metric.trust[cidx, g], c1)
            return D <= limit

    lo = torch.zeros(R, dtype=torch.long, device=cv.device)  # always within budget (eta = 0)
    hi = torch.full((R,), G - 1, dtype=torch.long, device=cv.device)
    while bool((hi > lo).any()):
        mid = (lo + hi + 1) // 2
        good = ok(mid)
        lo = torch.where(good, mid, lo)
        hi = torch.where(good, hi, mid - 1)
    return lo
