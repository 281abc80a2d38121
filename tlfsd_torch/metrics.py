"""Trajectory dissimilarity and clearance metrics, batched in torch.

Every metric takes trajectories of shape ``(T, n)`` or ``(B, T, n)`` (array-likes or tensors),
computes in float64 on the device of the first tensor input, and returns a 0-d tensor for
``(T, n)`` inputs and a ``(B,)`` tensor for batched ones. A ``(T, n)`` input is broadcast against
a ``(B, T, n)`` one.

Metrics of the TLFSD paper (Hertel and Ahmadzadeh, IROS 2021, Table I, and its published code):

- :func:`sse`: sum of squared errors. The paper's Table I prints the **mean**,
  ``sum_i |x_i - y_i|^2 / (N n)`` (``reduction="mean"``, the default here); ``"sum"`` gives
  ``sum_i |x_i - y_i|^2``.
- :func:`swept_error_area`: the area swept between the two curves, divided by ``N``, computed as
  the paper's code does (two Heron triangles per quadrilateral).
- :func:`curvature_difference` (CRV): L1 difference of the un-halved Laplacian coordinates.

Further metrics: :func:`frechet_distance` (discrete Fréchet distance, Eiter and Mannila 1994),
:func:`dtw_distance` (dynamic time warping, Sakoe and Chiba 1978) and :func:`box_clearance`
(minimum signed distance of a polyline to an oriented box, computed by :mod:`tlfsd_torch.geometry`).
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from torch import Tensor

from .errors import DimensionMismatchError, InputError, NonFiniteInputError
from .geometry import box_tensors, polyline_clearance
from .quadratic.objective import laplacian_stencil, stencil_apply

__all__ = [
    "sse",
    "swept_error_area",
    "curvature_difference",
    "frechet_distance",
    "dtw_distance",
    "box_clearance",
]


def _as_traj(x: Any, name: str, *, device=None) -> Tensor:
    if isinstance(x, Tensor):
        t = x.detach().to(torch.float64) if not x.requires_grad else x.to(torch.float64)
        if device is not None:
            t = t.to(device)
    else:
        try:
            t = torch.as_tensor(x, dtype=torch.float64, device=device)
        except (TypeError, ValueError) as e:
            raise InputError(f"{name} could not be converted to a float tensor: {e}") from e
    if t.ndim not in (2, 3):
        raise InputError(f"{name} has shape {tuple(t.shape)}; expected (T, n) or (B, T, n)")
    if t.shape[-2] < 1 or t.shape[-1] < 1:
        raise InputError(f"{name} has shape {tuple(t.shape)}; it needs at least one point and one coordinate")
    if not torch.isfinite(t).all():
        raise NonFiniteInputError(f"{name} contains NaN or inf; metrics of non-finite trajectories are undefined")
    return t


def _device_of(*xs: Any):
    for x in xs:
        if isinstance(x, Tensor):
            return x.device
    return None


def _pair(X: Any, Y: Any, *, same_length: bool = True) -> tuple[Tensor, Tensor, bool]:
    """Validate and broadcast two trajectories to ``(B, T, n)``; report whether the input was batched."""
    dev = _device_of(X, Y)
    X = _as_traj(X, "X", device=dev)
    Y = _as_traj(Y, "Y", device=dev)
    if X.shape[-1] != Y.shape[-1]:
        raise DimensionMismatchError(
            f"X has n={X.shape[-1]} coordinates and Y has n={Y.shape[-1]}; compare trajectories of one space"
        )
    if same_length and X.shape[-2] != Y.shape[-2]:
        raise DimensionMismatchError(
            f"X has T={X.shape[-2]} points and Y has T={Y.shape[-2]}; this metric compares point by point, "
            "so resample both to the same number of points first"
        )
    batched = X.ndim == 3 or Y.ndim == 3
    Xb = X if X.ndim == 3 else X.unsqueeze(0)
    Yb = Y if Y.ndim == 3 else Y.unsqueeze(0)
    if Xb.shape[0] != Yb.shape[0] and 1 not in (Xb.shape[0], Yb.shape[0]):
        raise DimensionMismatchError(f"batch sizes differ: X has B={Xb.shape[0]}, Y has B={Yb.shape[0]}")
    B = max(Xb.shape[0], Yb.shape[0])
    Xb = Xb.expand(B, *Xb.shape[1:])
    Yb = Yb.expand(B, *Yb.shape[1:])
    return Xb, Yb, batched


def _out(v: Tensor, batched: bool) -> Tensor:
    return v if batched else v[0]


def sse(X: Any, Y: Any, reduction: Literal["mean", "sum"] = "mean") -> Tensor:
    """Sum of squared errors between two trajectories of equal length.

    ``"sum"``: ``sum_i |x_i - y_i|^2``. ``"mean"`` (default): ``sum_i |x_i - y_i|^2 / (N n)``,
    the mean squared coordinate error, which is the convention of the TLFSD paper's Table I
    (Hertel and Ahmadzadeh 2021): its LTE row, 154.0 on the writing demo, is this mean.
    """
    Xb, Yb, batched = _pair(X, Y)
    s = ((Xb - Yb) ** 2).sum(dim=(-2, -1))
    if reduction == "sum":
        pass
    elif reduction == "mean":
        s = s / (Xb.shape[-2] * Xb.shape[-1])
    else:
        raise InputError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    return _out(s, batched)


def _heron(p: Tensor, q: Tensor, r: Tensor) -> Tensor:
    a = torch.linalg.vector_norm(p - q, dim=-1)
    b = torch.linalg.vector_norm(q - r, dim=-1)
    c = torch.linalg.vector_norm(r - p, dim=-1)
    s = (a + b + c) / 2
    return torch.sqrt(torch.clamp(s * (s - a) * (s - b) * (s - c), min=0.0))


def swept_error_area(X: Any, Y: Any) -> Tensor:
    """Swept error area (SEA), as the TLFSD paper's published code computes it.

    For each ``i < N - 1`` the quadrilateral ``x_i, x_{i+1}, y_{i+1}, y_i`` is split along the
    diagonal ``x_i - y_{i+1}`` into the triangles ``(x_i, x_{i+1}, y_{i+1})`` and
    ``(x_i, y_{i+1}, y_i)``; each area is Heron's ``sqrt(s (s-a) (s-b) (s-c))`` with the radicand
    clamped at 0. The areas are summed and divided by the number of points ``N``::

        SEA = (1 / N) sum_{i=0}^{N-2} [A(x_i, x_{i+1}, y_{i+1}) + A(x_i, y_{i+1}, y_i)]

    Works in any dimension (triangle areas in ``R^n``). Table I of the paper prints this value.
    """
    Xb, Yb, batched = _pair(X, Y)
    N = Xb.shape[-2]
    x0, x1, y0, y1 = Xb[:, :-1], Xb[:, 1:], Yb[:, :-1], Yb[:, 1:]
    area = (_heron(x0, x1, y1) + _heron(x0, y1, y0)).sum(-1) / N
    return _out(area, batched)


def curvature_difference(X: Any, Y: Any) -> Tensor:
    """Curvature difference (CRV) of the TLFSD paper's Table I.

    ``CRV = sum_i sum_d |(L X)_id - (L Y)_id|`` with the un-halved Laplacian ``L`` (diagonal 2,
    off-diagonals -1, boundary rows ``[2 -2 0 ...]`` and ``[... 0 -2 2]``), i.e.
    :func:`tlfsd_torch.quadratic.objective.laplacian_stencil` with ``halved=False``.
    """
    Xb, Yb, batched = _pair(X, Y)
    T = Xb.shape[-2]
    if T < 2:
        raise InputError("curvature_difference needs at least 2 points")
    st = laplacian_stencil(T, halved=False, dtype=torch.float64, device=Xb.device)
    v = (stencil_apply(st, Xb) - stencil_apply(st, Yb)).abs().sum(dim=(-2, -1))
    return _out(v, batched)


def _warp_dp(X: Tensor, Y: Tensor, combine: str) -> Tensor:
    """Dynamic programme over the ``(T, M)`` grid of point distances, one anti-diagonal at a time.

    ``P[i+1, j+1] = combine(d_ij, min(P[i, j+1], P[i, j], P[i+1, j]))`` with ``P[0, 0] = 0`` and
    ``+inf`` on the rest of the border; vectorised over the batch and over each anti-diagonal.
    """
    B, T, _ = X.shape
    M = Y.shape[1]
    d = torch.cdist(X, Y)  # (B, T, M) Euclidean distances
    P = torch.full((B, T + 1, M + 1), float("inf"), dtype=d.dtype, device=d.device)
    P[:, 0, 0] = 0.0
    for k in range(T + M - 1):
        i = torch.arange(max(0, k - M + 1), min(k, T - 1) + 1, device=d.device)
        j = k - i
        prev = torch.minimum(torch.minimum(P[:, i, j + 1], P[:, i, j]), P[:, i + 1, j])
        dij = d[:, i, j]
        P[:, i + 1, j + 1] = torch.maximum(dij, prev) if combine == "max" else dij + prev
    return P[:, T, M]


def frechet_distance(X: Any, Y: Any) -> Tensor:
    """Discrete Fréchet distance (Eiter and Mannila 1994, "Computing discrete Fréchet distance").

    ``c(i, j) = max(|x_i - y_j|, min(c(i-1, j), c(i-1, j-1), c(i, j-1)))`` with ``c(0, 0) = |x_0 - y_0|``;
    the distance is ``c(T-1, M-1)``. ``X`` and ``Y`` may have different numbers of points.
    Symmetric in ``X`` and ``Y``.
    """
    Xb, Yb, batched = _pair(X, Y, same_length=False)
    return _out(_warp_dp(Xb, Yb, "max"), batched)


def dtw_distance(X: Any, Y: Any) -> Tensor:
    """Dynamic time warping distance (Sakoe and Chiba 1978).

    ``D(i, j) = |x_i - y_j| + min(D(i-1, j), D(i-1, j-1), D(i, j-1))`` with ``D(0, 0) = |x_0 - y_0|``:
    the sum of Euclidean point distances along the optimal monotone warping path, ``D(T-1, M-1)``.
    ``X`` and ``Y`` may have different numbers of points. Symmetric in ``X`` and ``Y``.
    """
    Xb, Yb, batched = _pair(X, Y, same_length=False)
    return _out(_warp_dp(Xb, Yb, "sum"), batched)


def box_clearance(X: Any, center: Any, half_extents: Any, rotation: Any = None, *, rounds: int = 14) -> Tensor:
    """Minimum signed distance of the polyline ``X`` to an oriented box (negative = collision).

    A point ``p`` has box-frame coordinates ``q = R^T (p - c)``; with ``d = |q| - h`` its exact
    signed distance is ``|max(d, 0)| + min(max_j d_j, 0)`` (negative inside, minus the depth).
    Segments count, not only the points: this is :func:`tlfsd_torch.geometry.polyline_clearance`
    (a grid-bracketed minimum along each segment, ~1e-13 of its length after 14 rounds, and an
    exact slab test, Kay and Kajiya 1986, so that a segment crossing the box reports a value
    ``<= 0`` even when both end points lie outside) with the inputs validated.

    Parameters
    ----------
    X : array_like, (T, n) or (B, T, n)
    center, half_extents : array_like, (n,)
        Box centre and half side lengths (all > 0), in the units of ``X``.
    rotation : array_like, (n, n), optional
        Orthonormal matrix whose columns are the box axes; identity by default.

    Returns
    -------
    Tensor, () or (B,)
        The clearance, in the units of ``X``.
    """
    Xt = _as_traj(X, "X", device=_device_of(X, center, half_extents, rotation))
    batched = Xt.ndim == 3
    Xb = Xt if batched else Xt.unsqueeze(0)
    box = box_tensors(center, half_extents, rotation, n=Xb.shape[-1], device=Xb.device)
    return _out(polyline_clearance(box, Xb, rounds), batched)
