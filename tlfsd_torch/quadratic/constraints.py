"""Point constraints ``x_{t_i} = c_i`` (start, via and end points) and their two treatments.

``"exact"`` eliminates the pinned points: their rows and columns of ``Q`` become identity blocks
and their coupling to the free points moves to the right-hand side, so the band layout is kept
and the free sub-problem is solved exactly. ``"penalty"`` adds the paper's
``1 / (2 rho) |x_{t_i} - c_i|^2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

from ..errors import ConstraintError, NonFiniteInputError

ConstraintMode = Literal["exact", "penalty"]

__all__ = ["ConstraintMode", "Constraints", "ConstraintTreatment", "parse_constraints", "apply_exact", "apply_penalty",
           "zero_pinned", "eliminate_matrix", "eliminate_rhs"]


@dataclass
class Constraints:
    """Parsed constraints.

    Attributes
    ----------
    index : Tensor
        ``(k,)`` sorted, non-negative time indices.
    value : Tensor
        ``(R, k, n)`` constraint points for ``R`` problems sharing the indices.
    batched : bool
        Whether any value was given with a batch dimension (the output keeps it).
    """

    index: Tensor
    value: Tensor
    batched: bool

    @property
    def key(self) -> tuple[int, ...]:
        return tuple(int(i) for i in self.index.tolist())


def parse_constraints(constraints: Any, T: int, n: int, *, dtype=torch.float64, device=None) -> Constraints:
    """Validate ``{index: point}`` with points ``(n,)`` or batched ``(B, n)``; indices may be negative."""
    if constraints is None:
        constraints = {}
    if not isinstance(constraints, dict):
        raise ConstraintError(
            "constraints must be a dict {time index: point}, e.g. {0: start, -1: goal}; "
            f"got {type(constraints).__name__}"
        )
    items: dict[int, Tensor] = {}
    B = 1
    batched = False
    for k, v in constraints.items():
        try:
            i = int(k)
        except (TypeError, ValueError) as e:
            raise ConstraintError(f"constraint index {k!r} is not an integer") from e
        if not -T <= i < T:
            raise ConstraintError(
                f"constraint index {i} is out of range for n_points={T}; use 0..{T - 1} or -{T}..-1"
            )
        i = i % T
        if i in items:
            raise ConstraintError(f"time index {i} is constrained twice (indices {sorted(constraints)} overlap)")
        if isinstance(v, Tensor):
            val = (v if v.requires_grad else v.detach()).to(dtype=dtype, device=device)
        else:
            # parsed straight into ``dtype``: without it a Python list goes through torch's default
            # float32 first and 0.1 comes back as 0.10000000149
            try:
                val = torch.as_tensor(v, dtype=dtype, device=device)
            except (TypeError, ValueError, RuntimeError) as e:
                raise ConstraintError(f"constraint at index {k} is not an array of numbers: {e}") from e
        if val.ndim == 0 or val.shape[-1] != n or val.ndim > 2:
            raise ConstraintError(
                f"constraint at index {k} has shape {tuple(val.shape)}; expected ({n},) or (B, {n}) "
                f"for n={n}-dimensional demonstrations"
            )
        if not torch.isfinite(val).all():
            raise NonFiniteInputError(f"constraint at index {k} contains NaN or inf")
        if val.ndim == 2:
            batched = True
            if B not in (1, val.shape[0]) and val.shape[0] != 1:
                raise ConstraintError(
                    f"batched constraints disagree on the batch size ({B} vs {val.shape[0]}); "
                    "give every batched point the same B or a single (n,) point"
                )
            B = max(B, val.shape[0])
        items[i] = val
    idx = sorted(items)
    index = torch.tensor(idx, dtype=torch.long, device=device)
    if idx:
        value = torch.stack([items[i].expand(B, n) for i in idx], 1)
    else:
        value = torch.zeros(B, 0, n, dtype=dtype, device=device)
    return Constraints(index=index, value=value, batched=batched)


def apply_exact(Qb: Tensor, q: Tensor, index: Tensor, value: Tensor) -> tuple[Tensor, Tensor]:
    """Eliminate pinned points from ``Q X = q``, keeping the band layout.

    Parameters
    ----------
    Qb : Tensor
        ``(..., T, p + 1, n, n)`` lower band.
    q : Tensor
        ``(..., T, n)`` right-hand side (shared by all ``R`` problems).
    index : Tensor
        ``(k,)`` pinned time indices.
    value : Tensor
        ``(R, k, n)`` pinned values.

    Returns
    -------
    Qb : Tensor
        ``(..., T, p + 1, n, n)`` with identity blocks at pinned points, no coupling to them.
    rhs : Tensor
        ``(..., T, n, R)``; at pinned points it holds the pinned values, so the solve returns them.
    """
    return eliminate_matrix(Qb, index), eliminate_rhs(Qb, q, index, value)


def eliminate_matrix(Qb: Tensor, index: Tensor) -> Tensor:
    """The matrix part of :func:`apply_exact`: identity blocks at pinned points, no coupling."""
    if index.numel() == 0:
        return Qb
    Qb = zero_pinned(Qb, index)
    Qb[..., index, 0, :, :] = torch.eye(Qb.shape[-1], dtype=Qb.dtype, device=Qb.device)
    return Qb


def eliminate_rhs(Qb: Tensor, q: Tensor, index: Tensor, value: Tensor) -> Tensor:
    """The right-hand side part of :func:`apply_exact` (``Qb`` is the band *before* elimination)."""
    T, p1 = Qb.shape[-4], Qb.shape[-3]
    R = value.shape[0]
    rhs = q.unsqueeze(-1).expand(*q.shape, R).clone()
    if index.numel() == 0:
        return rhs
    c = value.permute(1, 2, 0)  # (k, n, R)
    for j in range(1, p1):
        # Q[t - j, t] = Qb[t, j]^T moves to row t - j of the right-hand side
        lo = index - j
        ok = lo >= 0
        if ok.any():
            blk = Qb[..., index[ok], j, :, :]
            rhs[..., lo[ok], :, :] = rhs[..., lo[ok], :, :] - blk.transpose(-1, -2) @ c[ok]
        # Q[t + j, t] = Qb[t + j, j] moves to row t + j
        hi = index + j
        ok = hi < T
        if ok.any():
            blk = Qb[..., hi[ok], j, :, :]
            rhs[..., hi[ok], :, :] = rhs[..., hi[ok], :, :] - blk @ c[ok]
    rhs[..., index, :, :] = c
    return rhs


def zero_pinned(Qb: Tensor, index: Tensor) -> Tensor:
    """Zero every block of the band that touches a pinned point (its row or its column)."""
    T, p = Qb.shape[-4], Qb.shape[-3] - 1
    if index.numel() == 0:
        return Qb
    Qb = Qb.clone()
    pinned = torch.zeros(T, dtype=torch.bool, device=Qb.device)
    pinned[index] = True
    Qb[..., pinned, 0, :, :] = 0.0
    for j in range(1, min(p, T - 1) + 1):
        mask = pinned.clone()
        mask[j:] |= pinned[:-j]  # Qb[t, j] couples t and t - j
        Qb[..., mask, j, :, :] = 0.0
    return Qb


def apply_penalty(Qb: Tensor, q: Tensor, index: Tensor, value: Tensor, weight: Tensor | float) -> tuple[Tensor, Tensor]:
    """Add ``weight * |x_{t_i} - c_i|^2`` (``weight = 1 / (2 rho)``); returns ``Qb`` and ``rhs (..., T, n, R)``."""
    n = Qb.shape[-1]
    R = value.shape[0]
    rhs = q.unsqueeze(-1).expand(*q.shape, R).clone()
    if index.numel() == 0:
        return Qb, rhs
    weight = torch.as_tensor(weight, dtype=Qb.dtype, device=Qb.device)
    Qb = Qb.clone()
    eye = torch.eye(n, dtype=Qb.dtype, device=Qb.device)
    Qb[..., index, 0, :, :] = Qb[..., index, 0, :, :] + weight[..., None, None, None] * eye
    rhs[..., index, :, :] = rhs[..., index, :, :] + weight[..., None, None, None] * value.permute(1, 2, 0)
    return Qb, rhs


@dataclass(frozen=True)
class ConstraintTreatment:
    """One of the two treatments, applied to bands of any batch shape.

    Attributes
    ----------
    mode : {"exact", "penalty"}
    weight : float
        The penalty weight ``1 / (2 rho)`` (``"penalty"`` only; units of the Hessian's blocks).
    """

    mode: ConstraintMode
    weight: float = 0.0

    @property
    def exact(self) -> bool:
        return self.mode == "exact"

    def matrix(self, Qb: Tensor, cons: Constraints) -> Tensor:
        """The treated matrix ``(..., T, p + 1, n, n)``: eliminated, or with the penalty added."""
        if self.exact:
            return eliminate_matrix(Qb, cons.index)
        zero = Qb.new_zeros(Qb.shape[:-3] + Qb.shape[-1:])
        return apply_penalty(Qb, zero, cons.index, cons.value[:1], self.weight)[0]

    def rhs(self, Qb: Tensor, q: Tensor, cons: Constraints) -> Tensor:
        """Right-hand sides ``(..., T, n, R)`` for the ``R`` constraint values (``Qb`` untreated)."""
        if self.exact:
            return eliminate_rhs(Qb, q, cons.index, cons.value)
        return apply_penalty(Qb, q, cons.index, cons.value, self.weight)[1]

    def curvature(self, Qb: Tensor, cons: Constraints) -> Tensor:
        """A term's band restricted to the free points (exact: pinned blocks zeroed), for ``eta*``."""
        return zero_pinned(Qb, cons.index) if self.exact else Qb
