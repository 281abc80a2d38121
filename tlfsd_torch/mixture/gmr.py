"""Gaussian mixture regression (GMR), vectorised over query points, components and batch.

Shapes: ``B`` mixtures over ``D = d_in + n`` dimensions with ``K`` (padded) components, ``T`` query
inputs; means come out in data units (B, T, n), covariances in squared data units (B, T, n, n).

Conditioning a mixture over ``(t, x)`` (``t`` the first ``d_in`` coordinates) on ``t``:

* ``beta_k(t) ∝ pi_k N(t; mu_t^k, S_tt^k)`` (log domain, maximum subtracted, inactive excluded),
* ``m_k(t) = mu_x^k + S_xt^k (S_tt^k)^-1 (t - mu_t^k)``,
* ``C_k = S_xx^k - S_xt^k (S_tt^k)^-1 S_tx^k``,
* ``m(t) = sum_k beta_k m_k(t)``,
* covariance ``"paper"``: ``sum_k beta_k^2 C_k`` (Hertel & Ahmadzadeh's formula) or
  ``"moment"``: ``sum_k beta_k (C_k + m_k m_k^T) - m m^T`` (law of total variance; computed as
  ``sum_k beta_k (C_k + (m_k - m)(m_k - m)^T)``, which is the same without the cancellation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NonFiniteInputError
from .linalg import LOG_2PI, masked_cov, safe_cholesky, tri_inverse
from .params import GMMParams

__all__ = ["gmr", "GMR", "GMRResult"]


@dataclass
class GMRResult:
    """Output of :class:`GMR`.

    Attributes
    ----------
    mean : Tensor, shape (B, T, n)
    covariance : Tensor, shape (B, T, n, n)
    responsibilities : Tensor, shape (B, T, K)
        ``beta_k(t)``; 0 for inactive components, sums to 1 over ``K``.
    """

    mean: Tensor
    covariance: Tensor
    responsibilities: Tensor


def _queries(params: GMMParams, t, in_dims: int) -> Tensor:
    """Query inputs ``t`` validated and broadcast to (B, T, d_in) in the mixtures' dtype and device."""
    B = params.batch_size
    t = torch.as_tensor(t, dtype=params.means.dtype, device=params.means.device)
    if t.dim() == 0:
        t = t.reshape(1)
    if t.dim() == 1:
        if in_dims != 1:
            raise InputError(f"t of shape {tuple(t.shape)} is 1-D; with in_dims={in_dims} give (T, {in_dims})")
        t = t[:, None]
    if t.dim() == 2:
        t = t.unsqueeze(0).expand(B, -1, -1)
    if t.dim() != 3:
        raise InputError(f"t must have shape (T,), (T, d_in) or (B, T, d_in), got {tuple(t.shape)}")
    if t.shape[-1] != in_dims:
        raise DimensionMismatchError(f"t has {t.shape[-1]} input coordinates, in_dims={in_dims}")
    if t.shape[0] not in (1, B):
        raise InputError(f"t has batch size {t.shape[0]}, the mixtures {B}")
    if not bool(torch.isfinite(t).all()):
        raise NonFiniteInputError("t holds NaN or inf")
    return t.expand(B, -1, -1)


def _gmr(params: GMMParams, t, in_dims: int, covariance: str) -> GMRResult:
    """The GMR of :func:`gmr`, with the input responsibilities (the formulas of the module docstring)."""
    if covariance not in ("moment", "paper"):
        raise InputError(f"covariance must be 'moment' or 'paper', got {covariance!r}")
    D = params.dim
    d = int(in_dims)
    if not 1 <= d < D:
        raise InputError(f"in_dims must be in [1, {D - 1}] for mixtures over {D} dimensions, got {in_dims}")
    t = _queries(params, t, d)  # (B, T, d)
    active = params.active
    cov = masked_cov(params.covariances, active)  # inactive -> identity, safe to factorise
    mu_t, mu_x = params.means[..., :d], params.means[..., d:]  # (B, K, d), (B, K, n)
    S_tt, S_xt, S_xx = cov[..., :d, :d], cov[..., d:, :d], cov[..., d:, d:]

    # responsibilities of the inputs
    L, _ = safe_cholesky(S_tt)
    Linv = tri_inverse(L)  # (B, K, d, d)
    diff = t[:, :, None, :] - mu_t[:, None, :, :]  # (B, T, K, d)
    z = (Linv[:, None] @ diff[..., None]).squeeze(-1)
    # clamp: a query absurdly far away must not turn every log-density into -inf
    maha = z.square().sum(-1).clamp_max(torch.finfo(z.dtype).max / 4)
    logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # 1/2 log|S_tt|
    logw = torch.where(active, torch.log(params.weights.clamp_min(0)), -math.inf)
    a = -0.5 * maha + (logw - logdet - 0.5 * d * LOG_2PI)[:, None, :]
    a = torch.where(active[:, None, :], a, -math.inf)  # (B, T, K)
    beta = torch.softmax(a, dim=-1)  # max subtracted inside

    # per-component conditionals: gain A_k = S_xt S_tt^-1 = (S_tt^-1 S_tx)^T via the Cholesky factor
    A = torch.cholesky_solve(S_xt.mT, L).mT  # (B, K, n, d)
    m_k = mu_x[:, None] + (A[:, None] @ diff[..., None]).squeeze(-1)  # (B, T, K, n)
    C_k = S_xx - A @ S_xt.mT  # (B, K, n, n)
    C_k = 0.5 * (C_k + C_k.mT)

    mean = (beta[..., None] * m_k).sum(-2)  # (B, T, n)
    if covariance == "paper":
        out = torch.einsum("btk,bkij->btij", beta.square(), C_k)
    else:
        dm = m_k - mean[:, :, None, :]
        out = torch.einsum("btk,bkij->btij", beta, C_k) + torch.einsum("btk,btki,btkj->btij", beta, dm, dm)
    out = 0.5 * (out + out.mT)
    return GMRResult(mean=mean, covariance=out, responsibilities=beta)


def gmr(
    params: GMMParams,
    t,
    *,
    in_dims: int = 1,
    covariance: Literal["moment", "paper"] = "moment",
) -> tuple[Tensor, Tensor]:
    """Gaussian mixture regression of the last ``n = D - in_dims`` coordinates on the first ones.

    Parameters
    ----------
    params : GMMParams
        Batch of ``B`` mixtures over ``D`` dimensions (inactive components are ignored).
    t : array-like, shape (T,), (T, d_in) or (B, T, d_in)
        Query inputs (phases), in the units of the first ``d_in`` data coordinates; 1-D or 2-D
        queries are shared by the whole batch.
    in_dims : int
        Number ``d_in`` of leading input coordinates.
    covariance : "moment" or "paper"
        ``"moment"``: the exact covariance of the conditional mixture (law of total variance).
        ``"paper"``: ``sum_k beta_k^2 C_k`` as in Hertel & Ahmadzadeh (2021).

    Returns
    -------
    mean : Tensor, shape (B, T, n)
        Conditional mean, in data units.
    cov : Tensor, shape (B, T, n, n)
        Conditional covariance (symmetric), in squared data units.
    """
    r = _gmr(params, t, in_dims, covariance)
    return r.mean, r.covariance


class GMR:
    """GMR bound to a mixture: ``GMR(params)(t)`` returns a :class:`GMRResult`.

    Parameters
    ----------
    params : GMMParams
    in_dims : int
    covariance : "moment" or "paper"
    """

    def __init__(self, params: GMMParams, in_dims: int = 1, covariance: Literal["moment", "paper"] = "moment"):
        self.params, self.in_dims, self.covariance = params, in_dims, covariance

    def __call__(self, t) -> GMRResult:
        return _gmr(self.params, t, self.in_dims, self.covariance)
