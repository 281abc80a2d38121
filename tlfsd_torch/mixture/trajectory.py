"""Mixtures over ``(t, x)`` of sets of resampled demonstrations: :func:`fit_trajectory_gmm`.

Every set ``i`` holds ``M_i`` demonstrations of ``T`` points in ``R^n`` (a tensor (M_i, T, n), data
units), all sampled at the same phases ``t`` (T,). The set becomes one data set of ``M_i * T``
samples ``(t_k, x_k)`` in ``R^{1 + n}``; the sets are padded to the largest with zero-weight rows
and fitted in one batched EM (:func:`~tlfsd_torch.mixture.fit.fit_gmm`), so the result for a set
does not depend on the other sets or on their order. Large sets (more than a few thousand points)
are visited in chunks, padding skipped: time linear and memory bounded in the number of points
(``chunk_size``, :mod:`~tlfsd_torch.mixture.chunks`).

Sample weights
--------------
Resampled points are not independent samples. With ``points_per_demo = P`` every point weighs
``P / T``: each demonstration counts as ``P`` samples whatever ``T`` is, which makes the BIC's
choice of ``K`` independent of the resolution (uniform weights do not change the EM solution
itself). ``points_per_demo=None``: every point weighs 1. Per-demonstration weights
(``sample_weight``, e.g. GMR-wEM's) multiply the weight of all points of their demonstration.

Thinning
--------
With ``max_demos``, a set of more demonstrations keeps all of them but only every ``s``-th phase
of each (``s = ceil(M_i / max_demos)``, staggered across the demonstrations so that every phase
keeps ``M_i / s`` of them), each kept point weighing ``T / kept`` times more: the weighted sums
EM and the BIC read are unbiased estimates of the full ones at the cost of ``max_demos`` demos.

Regulariser
-----------
``isotropic=True``: ``reg_covar * diag(ref)`` with ``ref = [var_t, s2, ..., s2]``, ``var_t`` the
weighted variance of the phase and ``s2`` the mean weighted variance of the spatial coordinates of
the set: one variance for all spatial coordinates, so rotating the demonstrations rotates the
mixture exactly. ``isotropic=False``: :func:`~tlfsd_torch.mixture.fit.fit_gmm`'s relative
regulariser (``reg_covar * var_d`` per dimension).
"""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor

from ..errors import DimensionMismatchError, InputError, NoDemonstrationsError
from .fit import fit_gmm
from .params import GMMParams
from .selection import select_n_components

__all__ = ["fit_trajectory_gmm", "trajectory_design", "isotropic_reference"]


def _check_sets(sets: Sequence[Tensor], t: Tensor, sample_weight: Sequence[Tensor] | None) -> None:
    """Shapes of the sets (M_i, T, n), the phases (T,) and the per-demo weights (M_i,)."""
    if len(sets) == 0:
        raise NoDemonstrationsError("fit_trajectory_gmm needs at least one set of demonstrations")
    if t.dim() != 1:
        raise InputError(f"t must have shape (T,), got {tuple(t.shape)}")
    n = sets[0].shape[-1]
    for i, s in enumerate(sets):
        if s.dim() != 3 or s.shape[1] != t.shape[0] or s.shape[2] != n:
            raise DimensionMismatchError(f"set {i} has shape {tuple(s.shape)}; expected (M_i, {t.shape[0]}, {n})")
    if sample_weight is not None:
        if len(sample_weight) != len(sets):
            raise InputError(f"{len(sample_weight)} weight vectors given for {len(sets)} sets")
        for i, (s, w) in enumerate(zip(sets, sample_weight, strict=True)):
            shape = tuple(torch.as_tensor(w).shape)
            if shape != (s.shape[0],):
                raise InputError(f"sample_weight[{i}] has shape {shape}; expected ({s.shape[0]},)")


def trajectory_design(sets: Sequence[Tensor], t: Tensor, *, points_per_demo: float | None = 50.0,
                      sample_weight: Sequence[Tensor] | None = None,
                      max_demos: int | None = None) -> tuple[Tensor, Tensor]:
    """Design matrix and sample weights of the sets, padded to the largest.

    Parameters
    ----------
    sets : sequence of Tensor, shape (M_i, T, n)
        Demonstrations, data units; the dtype and device of ``sets[0]`` are used.
    t : Tensor, shape (T,)
        Phases of the points.
    points_per_demo : float or None
        Weight ``points_per_demo / T`` per point (``None``: 1).
    sample_weight : sequence of Tensor, shape (M_i,), optional
        Weight of every demonstration, multiplying that of its points.
    max_demos : int, optional
        A set of more demonstrations keeps every demonstration but thins its phases: with
        ``s = ceil(M_i / max_demos)``, demo ``j`` keeps the phases ``k`` with ``(k + j) mod s == 0``
        (staggered, so that every phase keeps ``M_i / s`` demos) and its points' weights grow by
        ``T / kept`` (every demo still weighs what it did). At most ``max_demos * T`` rows
        (rounded up by one phase per demo); sets of at most ``max_demos`` are untouched.

    Returns
    -------
    X : Tensor, shape (S, N, 1 + n)
        Rows ``(t_k, x_k)``, demonstration major; padding rows are 0.
    W : Tensor, shape (S, N)
        Sample weights, 0 on padding.
    """
    T, n = t.shape[0], sets[0].shape[-1]
    dtype, device = sets[0].dtype, sets[0].device
    parts = []
    for i, s in enumerate(sets):
        M = s.shape[0]
        per_point = 1.0 if points_per_demo is None else points_per_demo / T
        w = torch.full((M,), per_point, dtype=dtype, device=device)
        if sample_weight is not None:
            w = w * torch.as_tensor(sample_weight[i], dtype=dtype, device=device)
        stride = 1 if max_demos is None or M <= max_demos else -(-M // max_demos)
        keep = ((torch.arange(T, device=device)[None, :] + torch.arange(M, device=device)[:, None]) % stride) == 0
        wj = w * (T / keep.sum(1).to(dtype))  # (M,) per kept point: every demo keeps its weight
        parts.append((t.expand(M, T)[keep], s[keep], wj[:, None].expand(M, T)[keep]))
    Nmax = max(p[0].shape[0] for p in parts)
    X = torch.zeros(len(sets), Nmax, 1 + n, dtype=dtype, device=device)
    W = torch.zeros(len(sets), Nmax, dtype=dtype, device=device)
    for i, (ti, xi, wi) in enumerate(parts):
        N = ti.shape[0]
        X[i, :N, 0], X[i, :N, 1:], W[i, :N] = ti, xi, wi
    return X, W


def isotropic_reference(X: Tensor, W: Tensor) -> Tensor:
    """Reference variances ``[var_t, s2, ..., s2]`` (S, 1 + n) of weighted data sets.

    ``X`` (S, N, 1 + n) and ``W`` (S, N) as from :func:`trajectory_design`; ``var_t`` is the weighted
    variance of column 0, ``s2`` the mean weighted variance of the others (squared data units),
    floored at the dtype's smallest normal number.
    """
    n = X.shape[-1] - 1
    Wn = W / W.sum(-1, keepdim=True)
    mu = (Wn[..., None] * X).sum(1, keepdim=True)
    var = (Wn[..., None] * (X - mu) ** 2).sum(1)  # (S, 1 + n)
    ref = torch.cat([var[:, :1], var[:, 1:].mean(-1, keepdim=True).expand(-1, n)], -1)
    return ref.clamp_min(torch.finfo(X.dtype).tiny)


def fit_trajectory_gmm(
    sets: Sequence[Tensor],
    t: Tensor,
    *,
    n_components: int | Literal["bic"],
    k_range: tuple[int, int] = (1, 8),
    reg_covar: float = 1e-4,
    points_per_demo: float | None = 50.0,
    max_demos: int | None = None,
    isotropic: bool = True,
    sample_weight: Sequence[Tensor] | None = None,
    dtype: torch.dtype | None = torch.float64,
    **fit_kwargs,
) -> GMMParams:
    """One GMM over ``(t, x)`` per set of demonstrations, all sets in one batched EM.

    Parameters
    ----------
    sets : sequence of Tensor, shape (M_i, T, n)
        ``S`` sets of demonstrations sampled at the phases ``t``, data units.
    t : Tensor, shape (T,)
        Phases (unitless, typically ``linspace(0, 1, T)``).
    n_components : int or "bic"
        A fixed ``K``, or the best of ``k_range`` by BIC (candidates a set cannot support are
        clamped silently: small sets support fewer components than the sweep's top).
    k_range : (int, int)
        Inclusive candidate range of ``"bic"``.
    reg_covar : float
        Covariance regulariser (module docstring, "Regulariser").
    points_per_demo : float or None
        Samples one demonstration counts as (module docstring, "Sample weights").
    max_demos : int, optional
        Sets of more demonstrations are fitted on phases thinned so that they cost what
        ``max_demos`` demos cost (:func:`trajectory_design`).
    isotropic : bool
        Isotropic spatial regulariser reference (``True``) or the relative one of
        :func:`~tlfsd_torch.mixture.fit.fit_gmm`.
    sample_weight : sequence of Tensor, shape (M_i,), optional
        Per-demonstration weights of every set (default all 1).
    dtype : torch.dtype or None
        Computation dtype of :func:`~tlfsd_torch.mixture.fit.fit_gmm` (float64 by default;
        ``None``: the dtype of the sets).
    **fit_kwargs
        Further keyword arguments of :func:`~tlfsd_torch.mixture.fit.fit_gmm` (``max_iter``,
        ``tol``, ``chunk_size``: ``"auto"`` by default, chunked for large sets, ...).

    Returns
    -------
    GMMParams
        Batch ``S`` in the order of ``sets``, padded to the largest ``K`` (``n_candidates = 1``).
    """
    t = torch.as_tensor(t)
    _check_sets(sets, t, sample_weight)
    X, W = trajectory_design(sets, t, points_per_demo=points_per_demo, sample_weight=sample_weight,
                             max_demos=max_demos)
    kw = dict(sample_weight=W, reg_covar=reg_covar, dtype=dtype, **fit_kwargs)
    if isotropic:
        if "reg_reference" in fit_kwargs:
            raise InputError("reg_reference is set by isotropic=True; pass isotropic=False to give your own")
        kw["reg_reference"] = isotropic_reference(X, W)
    if n_components == "bic":
        lo, hi = (int(k) for k in k_range)
        if not 1 <= lo <= hi:
            raise InputError(f"k_range must satisfy 1 <= lo <= hi, got {k_range}")
        Ks = list(range(lo, hi + 1))
        with warnings.catch_warnings():
            # small sets support fewer components than the sweep's top; clamping them is intended
            warnings.filterwarnings("ignore", message="n_components .* exceeds")
            params = fit_gmm(X, Ks, **kw)
        return select_n_components(params, "bic", n_candidates=len(Ks))
    if isinstance(n_components, bool) or not isinstance(n_components, numbers.Integral) or n_components < 1:
        raise InputError(f"n_components must be a positive int or 'bic', got {n_components!r}")
    return fit_gmm(X, int(n_components), **kw)
