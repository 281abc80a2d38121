"""The data of :func:`~tlfsd_torch.mixture.fit.fit_gmm`, validated and standardised: :class:`WorkingData`.

:func:`prepare_data` checks ``X`` and ``sample_weight`` and moves them into the working
coordinates EM runs in (weighted standardisation per dimension, or along ``reg_reference``; see
"Conventions" in :mod:`tlfsd_torch.mixture.fit`); :func:`check_settings` and :func:`parse_ks` check
the hyper-parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..errors import InputError, NonFiniteInputError, TooFewPointsError

__all__ = ["WorkingData", "check_settings", "parse_ks", "prepare_data"]


@dataclass
class WorkingData:
    """Data sets in the standardised working coordinates of EM, ``X = loc + scale * Xs``.

    Attributes
    ----------
    Xs : Tensor, shape (B, N, D)
        Standardised samples (unitless); constant dimensions are exactly 0.
    w : Tensor, shape (B, N)
        Sample weights, in units of samples.
    loc, scale : Tensor, shape (B, D)
        Offset and scale of every dimension, in data units.
    reg : Tensor, shape (B,)
        Covariance regulariser in working units (``reg * I`` is added to every covariance).
    n_rows, n_first : Tensor, shape (B,), int64
        Distinct nonzero-weight samples, and distinct column-0 values among them.
    """

    Xs: Tensor
    w: Tensor
    loc: Tensor
    scale: Tensor
    reg: Tensor
    n_rows: Tensor
    n_first: Tensor

    @property
    def outer(self) -> Tensor:
        """``scale_i scale_j``, shape (B, 1, D, D): covariances in data units = outer * working ones."""
        sc = self.scale[:, None, :]
        return sc[..., :, None] * sc[..., None, :]


def _as_data(X, sample_weight, dtype, device) -> tuple[Tensor, Tensor, bool]:
    """``X`` as (B, N, D) and ``sample_weight`` as (B, N) tensors, validated; and whether X was 3-D."""
    if isinstance(X, Tensor):
        dev = X.device if device is None else torch.device(device)
        dt = dtype if dtype is not None else (X.dtype if X.is_floating_point() else torch.float64)
        X = X.detach().to(device=dev, dtype=dt)
    else:
        try:
            arr = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise InputError(f"X must be a numeric (N, D) or (B, N, D) array: {e}") from e
        X = torch.as_tensor(arr, device=device).to(dtype if dtype is not None else torch.float64)
    if not X.is_floating_point():
        raise InputError(f"dtype must be a floating dtype, got {X.dtype}")
    batched = X.dim() == 3
    if X.dim() == 2:
        X = X.unsqueeze(0)
    if X.dim() != 3:
        raise InputError(f"X must have shape (N, D) or (B, N, D), got {tuple(X.shape)}")
    B, N, D = X.shape
    if B == 0 or N == 0 or D == 0:
        raise TooFewPointsError(f"X is empty (shape {tuple(X.shape)})")
    if not bool(torch.isfinite(X).all()):
        raise NonFiniteInputError("X holds NaN or inf; remove or impute those samples (or give them weight 0 "
                                  "after replacing them by any finite value)")
    if sample_weight is None:
        w = torch.ones(B, N, dtype=X.dtype, device=X.device)
    else:
        w = torch.as_tensor(sample_weight, dtype=X.dtype, device=X.device)
        if w.dim() == 1:
            w = w.unsqueeze(0)
        if w.dim() != 2 or w.shape[-1] != N or w.shape[0] not in (1, B):
            raise InputError(f"sample_weight must have shape ({N},) or ({B}, {N}), got {tuple(w.shape)}")
        if not bool(torch.isfinite(w).all()):
            raise NonFiniteInputError("sample_weight holds NaN or inf")
        if bool((w < 0).any()):
            raise InputError("sample_weight must be nonnegative")
        w = w.expand(B, N).contiguous()
    return X, w, batched


def _standardise(X: Tensor, w: Tensor, reference: Tensor | None = None
                 ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Weighted standardisation into the working coordinates of EM.

    Returns ``(Xs, loc, scale, constant, reg_scale)`` with ``X = loc + scale * Xs``; in the working
    coordinates the regulariser is ``reg_covar * reg_scale * I`` (``reg_scale`` shape (B,)).

    * ``reference`` None: per-dimension weighted standard deviation; a constant dimension gets the
      mean variance of the non-constant ones as its scale; ``reg_scale = 1``.
    * ``reference`` (B, D) given: ``scale_d = sqrt(c * reference_d)`` with the one number
      ``c = mean_d(var_d / reference_d)`` per data set (so the working data has mean variance 1),
      and ``reg_scale = 1 / c``: the regulariser is ``reg_covar * diag(reference)`` in data units.
      The working coordinates are then an isotropic rescaling of the data wherever the reference
      is, so distances in them (Lloyd init, the acceleration's step length) respect rotations.

    Constant dimensions have standardised values exactly 0.
    """
    W = w.sum(-1)
    loc = (w[..., None] * X).sum(1) / W[:, None]  # (B, D)
    var = (w[..., None] * (X - loc[:, None]).square()).sum(1) / W[:, None]
    # "constant" = spread at rounding level of the dimension's own magnitude
    amax = torch.where(w[..., None] > 0, X.abs(), 0).amax(1)
    constant = var <= (64.0 * torch.finfo(X.dtype).eps * amax).square()
    if reference is None:
        nonconst = (~constant).to(X.dtype)
        fill = (var * nonconst).sum(-1) / nonconst.sum(-1).clamp_min(1.0)
        var = torch.where(constant, fill[:, None], var)
        reg_scale = torch.ones_like(W)
    else:
        c = (torch.where(constant, 0.0, var) / reference).mean(-1)
        c = torch.where(c > 0, c, 1.0)
        var = c[:, None] * reference
        reg_scale = 1.0 / c
    scale = var.sqrt()
    Xs = (X - loc[:, None]) / scale[:, None]
    Xs = torch.where(constant[:, None, :], 0.0, Xs)  # exactly 0, not rounding noise
    return Xs, loc, scale, constant, reg_scale


def _count_distinct(X: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Distinct nonzero-weight rows and distinct first-coordinate values per batch element."""
    B, N, D = X.shape
    bidx = torch.arange(B, device=X.device, dtype=X.dtype)[:, None].expand(B, N)
    keep = w > 0
    rows = torch.cat([bidx[..., None], X], dim=-1)[keep]  # (M, 1 + D)
    u_rows = torch.unique(rows, dim=0)
    u_first = torch.unique(rows[:, :2], dim=0)
    n_rows = torch.bincount(u_rows[:, 0].long(), minlength=B)
    n_first = torch.bincount(u_first[:, 0].long(), minlength=B)
    return n_rows, n_first


def parse_ks(n_components) -> list[int]:
    """Component counts as a list.

    Parameters
    ----------
    n_components : int or sequence of int
        One count, or candidates (a sequence, range, array or tensor of ints).

    Returns
    -------
    list of int
        Nonempty, every count positive.

    Raises
    ------
    InputError
        If ``n_components`` is not an int or a sequence of ints, is empty or holds a count below 1.
    """
    if isinstance(n_components, (int, np.integer)) and not isinstance(n_components, bool):
        ks = [int(n_components)]
    elif isinstance(n_components, Sequence) or isinstance(n_components, (range, np.ndarray, Tensor)):
        ks = [int(k) for k in (n_components.tolist() if hasattr(n_components, "tolist") else n_components)]
    else:
        raise InputError(f"n_components must be an int or a sequence of ints, got {n_components!r}")
    if not ks or any(k < 1 for k in ks):
        raise InputError(f"n_components must be positive integers, got {ks}")
    return ks


def prepare_data(X, sample_weight, reg_covar: float, reg_reference, dtype, device) -> WorkingData:
    """Validate the data and standardise it into the working coordinates of EM.

    Parameters
    ----------
    X : array-like or Tensor, shape (N, D) or (B, N, D)
        Data (see :func:`~tlfsd_torch.mixture.fit.fit_gmm`).
    sample_weight : array-like, shape (N,) or (B, N), optional
        Nonnegative weights in units of samples; default ones.
    reg_covar : float
        Relative covariance regulariser.
    reg_reference : array-like, shape (D,) or (B, D), optional
        Positive reference variances in data units.
    dtype, device
        Computation dtype (``None``: a floating input's, else float64) and device.

    Returns
    -------
    WorkingData
        Batch ``B`` (1 for 2-D ``X``).

    Raises
    ------
    NonFiniteInputError, InputError
        NaN or inf in ``X`` / ``sample_weight``; bad shapes, negative weights, a reference that
        is not finite and positive.
    TooFewPointsError
        For an empty ``X``, or a data set with all weights zero or fewer than two distinct
        nonzero-weight samples.
    """
    X, w, _ = _as_data(X, sample_weight, dtype, device)
    if bool((w.sum(-1) <= 0).any()):
        raise TooFewPointsError("a data set has all sample weights zero")
    ref = _as_reference(reg_reference, X)
    n_rows, n_first = _count_distinct(X, w)
    if bool((n_rows < 2).any()):
        raise TooFewPointsError("each data set needs at least 2 distinct samples of nonzero weight; got "
                                f"{n_rows.tolist()}")
    Xs, loc, scale, _, reg_scale = _standardise(X, w, ref)
    return WorkingData(Xs=Xs, w=w, loc=loc, scale=scale, reg=reg_covar * reg_scale, n_rows=n_rows,
                       n_first=n_first)


def check_settings(reg_covar: float, max_iter: int, tol: float) -> None:
    """Validate the scalar hyper-parameters of :func:`~tlfsd_torch.mixture.fit.fit_gmm`.

    Parameters
    ----------
    reg_covar : float
        Must be finite and nonnegative.
    max_iter : int
        Must be a nonnegative integer.
    tol : float
        Must be nonnegative.

    Raises
    ------
    InputError
        If one of them is not.
    """
    if not (reg_covar >= 0 and math.isfinite(reg_covar)):
        raise InputError(f"reg_covar must be a finite nonnegative number, got {reg_covar}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise InputError(f"max_iter must be a nonnegative integer, got {max_iter}")
    if not tol >= 0:
        raise InputError(f"tol must be nonnegative, got {tol}")


def _as_reference(reg_reference, X: Tensor) -> Tensor | None:
    """``reg_reference`` validated and expanded to (B, D) in the dtype and device of ``X``."""
    if reg_reference is None:
        return None
    B, _, D = X.shape
    ref = torch.as_tensor(reg_reference, dtype=X.dtype, device=X.device)
    if ref.dim() == 1:
        ref = ref.unsqueeze(0)
    if ref.dim() != 2 or ref.shape[-1] != D or ref.shape[0] not in (1, B):
        raise InputError(f"reg_reference must have shape ({D},) or ({B}, {D}), got {tuple(ref.shape)}")
    if not bool((torch.isfinite(ref) & (ref > 0)).all()):
        raise InputError("reg_reference must be finite and positive")
    return ref.expand(B, D)
