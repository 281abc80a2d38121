"""Small dense linear-algebra kernels shared by the mixture code (GMM fitting, densities, GMR).

Every function works on batches of small ``D x D`` matrices (``D`` the data dimension, a handful),
in any floating dtype and on any device; leading batch dimensions ``...`` are free.

* :func:`masked_cov`: covariances of inactive (padded) components replaced by the identity.
* :func:`safe_cholesky`: Cholesky factors ``L`` with ``L L^T = S``, adding relative jitter to the
  matrices that are not numerically positive definite (never NaN for finite input).
* :func:`tri_inverse`: ``L^-1`` of lower-triangular factors.
* :func:`gauss_logpdf`: ``log N(d; 0, L L^T)`` of difference vectors, in log of inverse data volume.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["LOG_2PI", "masked_cov", "safe_cholesky", "tri_inverse", "gauss_logpdf"]

LOG_2PI = math.log(2.0 * math.pi)


def masked_cov(cov: Tensor, active: Tensor) -> Tensor:
    """Replace the covariances of inactive components by the identity (always factorisable).

    Parameters
    ----------
    cov : Tensor, shape (..., K, D, D)
    active : Tensor, shape (..., K), bool

    Returns
    -------
    Tensor, shape (..., K, D, D)
    """
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    return torch.where(active[..., None, None], cov, eye)


def safe_cholesky(cov: Tensor, jitter_scale: float = 1e-12, max_tries: int = 20) -> tuple[Tensor, Tensor]:
    """Cholesky factor of a batch of SPD matrices; adds growing jitter to the failures.

    Parameters
    ----------
    cov : Tensor, shape (..., D, D)
        Symmetric matrices, in any units.
    jitter_scale : float
        First jitter, relative to the mean absolute diagonal of each matrix; multiplied by 10 per
        failed try.
    max_tries : int

    Returns
    -------
    L : Tensor, shape (..., D, D)
        Lower-triangular factors. Never NaN for finite input: the last resort is a diagonal matrix.
    jittered : Tensor, shape (...), bool
        The matrices that needed jitter.
    """
    L, info = torch.linalg.cholesky_ex(cov)
    bad = info > 0
    if not bool(bad.any()):
        return L, bad
    jittered = bad.clone()
    D = cov.shape[-1]
    eye = torch.eye(D, dtype=cov.dtype, device=cov.device)
    diag = torch.diagonal(cov, dim1=-2, dim2=-1)
    # jitter relative to the matrix' own scale, so units do not matter
    scale = diag.abs().mean(-1).clamp_min(torch.finfo(cov.dtype).tiny)[..., None, None]
    jitter = jitter_scale
    for _ in range(max_tries):
        Lj, infoj = torch.linalg.cholesky_ex(cov + (jitter * scale) * eye)
        L = torch.where(bad[..., None, None], Lj, L)
        bad = bad & (infoj > 0)
        if not bool(bad.any()):
            return L, jittered
        jitter *= 10.0
    # last resort: the positive part of the diagonal
    dd = diag.abs().clamp_min(torch.finfo(cov.dtype).tiny) + scale[..., 0]
    Ld = torch.diag_embed(dd.sqrt())
    return torch.where(bad[..., None, None], Ld, L), jittered


def tri_inverse(L: Tensor) -> Tensor:
    """Inverse of a batch of lower-triangular matrices (small D: one triangular solve with I).

    Parameters
    ----------
    L : Tensor, shape (..., D, D), lower triangular with nonzero diagonal

    Returns
    -------
    Tensor, shape (..., D, D), lower triangular
    """
    eye = torch.eye(L.shape[-1], dtype=L.dtype, device=L.device).expand_as(L)
    return torch.linalg.solve_triangular(L, eye, upper=False)


def gauss_logpdf(diff: Tensor, L: Tensor) -> Tensor:
    """``log N(diff; 0, L L^T)``.

    Parameters
    ----------
    diff : Tensor, shape (..., N, D)
        Differences ``x_n - mu``, in data units.
    L : Tensor, shape (..., D, D)
        Cholesky factor of the covariance, in data units.

    Returns
    -------
    Tensor, shape (..., N)
        Log-densities, in log of inverse data volume.
    """
    D = diff.shape[-1]
    Linv = tri_inverse(L)
    # z_n = L^-1 diff_n as one GEMM (a triangular solve with N right-hand sides is far slower)
    maha = (diff @ Linv.mT).square().sum(-1)
    half_logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * maha - half_logdet[..., None] - 0.5 * D * LOG_2PI
