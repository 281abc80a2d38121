"""Demonstration input handling: validation, conversion to tensors and resampling to T points.

A demonstration is a ``(T_i, n)`` array of positions; a set is a sequence of them (different
lengths allowed) or one ``(M, T, n)`` array. Every set is resampled to a common number of points
``T`` and indexed by the phase ``t = linspace(0, 1, T)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import torch
from torch import Tensor

from .errors import DimensionMismatchError, InputError, NonFiniteInputError, TooFewPointsError

Resampler = Literal["arclength", "time"] | Callable[[Tensor, int], Tensor]

__all__ = ["Resampler", "as_demo_set", "resample", "resample_arclength", "resample_time", "phase"]


def phase(n_points: int, *, dtype=torch.float64, device=None) -> Tensor:
    """Phases ``t = linspace(0, 1, n_points)``, shape ``(n_points,)``."""
    return torch.linspace(0.0, 1.0, n_points, dtype=dtype, device=device)


def _interp(x: Tensor, xp: Tensor, fp: Tensor) -> Tensor:
    """Piecewise-linear interpolation of ``fp (N, n)`` given at increasing ``xp (N,)`` at ``x (T,)``."""
    idx = torch.searchsorted(xp, x, right=True).clamp(1, xp.shape[0] - 1)
    x0, x1 = xp[idx - 1], xp[idx]
    # zero-length intervals (repeated knots) take the left value rather than dividing by zero
    span = x1 - x0
    w = torch.where(span > 0, (x - x0) / torch.where(span > 0, span, torch.ones_like(span)), torch.zeros_like(x))
    w = w.clamp(0.0, 1.0).unsqueeze(-1)
    return fp[idx - 1] * (1 - w) + fp[idx] * w


def resample_time(demo: Tensor, n_points: int) -> Tensor:
    """Resample uniformly in sample index (time), ``(T_i, n) -> (n_points, n)``."""
    T_i = demo.shape[0]
    if T_i == n_points:
        return demo.clone()
    src = torch.linspace(0.0, 1.0, T_i, dtype=demo.dtype, device=demo.device)
    return _interp(phase(n_points, dtype=demo.dtype, device=demo.device), src, demo)


def resample_arclength(demo: Tensor, n_points: int) -> Tensor:
    """Resample uniformly in arc length, ``(T_i, n) -> (n_points, n)``.

    Removes the speed profile (time warps) of a demonstration, so that demos drawn at different
    speeds align in phase. A demonstration that does not move at all falls back to time resampling.
    """
    seg = torch.linalg.vector_norm(torch.diff(demo, dim=0), dim=-1)
    s = torch.cat([seg.new_zeros(1), torch.cumsum(seg, 0)])
    if not bool(s[-1] > 0):
        return resample_time(demo, n_points)
    s = s / s[-1]
    return _interp(phase(n_points, dtype=demo.dtype, device=demo.device), s, demo)


_RESAMPLERS: dict[str, Callable[[Tensor, int], Tensor]] = {
    "arclength": resample_arclength,
    "time": resample_time,
}


def resample(demo: Tensor, n_points: int, method: Resampler = "arclength") -> Tensor:
    """Resample one demonstration ``(T_i, n)`` to ``(n_points, n)`` with a named or custom resampler."""
    fn = _RESAMPLERS.get(method) if isinstance(method, str) else method
    if fn is None:
        raise InputError(f"unknown resampler {method!r}; use 'arclength', 'time' or a callable (demo, T) -> (T, n)")
    out = fn(demo, n_points)
    if out.shape != (n_points, demo.shape[1]):
        raise InputError(f"resampler returned shape {tuple(out.shape)}, expected {(n_points, demo.shape[1])}")
    return out


def _to_tensor(x: Any, *, dtype, device, what: str) -> Tensor:
    if isinstance(x, Tensor):
        t = x.detach().to(dtype=dtype, device=device)
    else:
        try:
            t = torch.as_tensor(x, dtype=dtype, device=device)
        except (TypeError, ValueError) as e:
            raise InputError(f"{what} could not be converted to a float tensor: {e}") from e
    if not torch.isfinite(t).all():
        raise NonFiniteInputError(f"{what} contains NaN or inf; clean or drop those samples first")
    return t


def as_demo_set(
    demos: Any,
    *,
    name: str,
    n_points: int,
    resampler: Resampler = "arclength",
    dtype=torch.float64,
    device=None,
    n_dims: int | None = None,
) -> Tensor:
    """Validate a set of demonstrations and resample it.

    Parameters
    ----------
    demos : None, sequence of array-likes ``(T_i, n)``, or array-like ``(M, T, n)``
        The demonstrations. ``None`` or an empty sequence gives an empty set.
    name : str
        ``"successful"`` or ``"failed"``, used in error messages.
    n_points : int
        Common number of points ``T`` after resampling.
    n_dims : int, optional
        Expected spatial dimension ``n`` (from the other set).

    Returns
    -------
    Tensor
        ``(M, n_points, n)``; ``(0, n_points, n_dims or 0)`` for an empty set.
    """
    if demos is None:
        return torch.zeros(0, n_points, n_dims or 0, dtype=dtype, device=device)
    if isinstance(demos, Tensor) or (hasattr(demos, "ndim") and hasattr(demos, "shape")):
        arr = _to_tensor(demos, dtype=dtype, device=device, what=f"the {name} demonstrations")
        if arr.ndim == 2:
            arr = arr.unsqueeze(0)
        if arr.ndim != 3:
            raise InputError(
                f"{name} demonstrations: expected an (M, T, n) array or a sequence of (T_i, n) arrays, "
                f"got shape {tuple(arr.shape)}"
            )
        items = list(arr.unbind(0))
    elif isinstance(demos, Sequence) and not isinstance(demos, str | bytes):
        items = [_to_tensor(d, dtype=dtype, device=device, what=f"{name} demonstration {i}")
                 for i, d in enumerate(demos)]
    else:
        raise InputError(f"{name} demonstrations must be None, a sequence of (T_i, n) arrays or an (M, T, n) array")
    out = []
    for i, d in enumerate(items):
        if d.ndim == 1:
            d = d.unsqueeze(-1)
        if d.ndim != 2:
            raise InputError(f"{name} demonstration {i} has shape {tuple(d.shape)}; expected (T_i, n)")
        if d.shape[0] < 2:
            raise TooFewPointsError(
                f"{name} demonstration {i} has {d.shape[0]} point(s); a demonstration needs at least 2")
        if n_dims is not None and d.shape[1] != n_dims:
            raise DimensionMismatchError(
                f"{name} demonstration {i} has n={d.shape[1]} coordinates but the others have n={n_dims}; "
                "all demonstrations must live in the same space"
            )
        n_dims = d.shape[1]
        out.append(resample(d, n_points, resampler))
    if not out:
        return torch.zeros(0, n_points, n_dims or 0, dtype=dtype, device=device)
    return torch.stack(out)
