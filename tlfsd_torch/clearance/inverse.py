"""``H^{-1}`` for the clearance solvers: held densely (:class:`DenseInverse`) or through a banded
factor (:class:`BandedInverse`); :data:`Inverse` is either.

Both answer the same questions, for a batch of problems that share one inverse (batch 1) or each
have their own: products with ``H^{-1}``, its columns and its blocks at a few times.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InputError
from ..quadratic.solver import BandedCholesky, band_to_dense

__all__ = ["BandedInverse", "DenseInverse", "Inverse"]


class DenseInverse:
    """``H^{-1}`` held densely, ``(B, T n, T n)`` with ``B == 1`` (shared) or ``B == R``.

    Parameters
    ----------
    inv : Tensor
        ``(B, T n, T n)`` symmetric positive definite.
    T, n : int
    """

    def __init__(self, inv: Tensor, T: int, n: int) -> None:
        if inv.ndim != 3 or inv.shape[-1] != T * n or inv.shape[-2] != T * n:
            raise InputError(f"the inverse must have shape (B, {T * n}, {T * n}), got {tuple(inv.shape)}")
        self.inv, self.T, self.n = inv, T, n

    @classmethod
    def from_band(cls, Hb: Tensor) -> DenseInverse:
        """From the band ``Hb (B, T, p+1, n, n)`` (:mod:`tlfsd_torch.quadratic.solver` layout); differentiable."""
        if Hb.ndim != 5:
            raise InputError(f"Hb must have shape (B, T, p+1, n, n), got {tuple(Hb.shape)}")
        L, info = torch.linalg.cholesky_ex(band_to_dense(Hb))
        if bool((info != 0).any()):
            raise InputError("H is not positive definite: make the band's matrix symmetric positive definite")
        return cls(torch.cholesky_inverse(L), Hb.shape[1], Hb.shape[-1])

    @property
    def batch(self) -> int:
        """``B``."""
        return self.inv.shape[0]

    def _five(self) -> Tensor:
        return self.inv.reshape(-1, self.T, self.n, self.T, self.n)

    def apply(self, v: Tensor) -> Tensor:
        """``H^{-1} v`` for ``v (R, T, n)``."""
        R = v.shape[0]
        flat = v.reshape(R, -1)
        out = flat @ self.inv[0] if self.batch == 1 else (self.inv @ flat[..., None])[..., 0]
        return out.reshape(v.shape)

    def apply_at(self, t: Tensor, f: Tensor) -> Tensor:
        """``H^{-1} sum_j e_{t_j} f_j`` for ``t (R, k)`` long and ``f (R, k, n)``: ``(R, T, n)``.

        Shared inverse: one product of the coefficients at the distinct times with the inverse's rows
        there (a batch of starts touches few distinct times); else the rows of each problem's own.
        """
        R, k = t.shape
        n = self.n
        ar = torch.arange(n, device=t.device)
        if self.batch == 1 and R * k > 16:  # (a few rows: gathered directly)
            uniq, pos = torch.unique(t, return_inverse=True)
            coef = f.new_zeros(R, uniq.numel(), n).index_put_(
                (torch.arange(R, device=t.device)[:, None].expand_as(t), pos), f, accumulate=True)
            return (coef.reshape(R, -1) @ self.inv[0][(uniq[:, None] * n + ar).reshape(-1)]).reshape(R, self.T, n)
        flat = (t[:, :, None] * n + ar).reshape(R, k * n)
        rows = self.inv[0][flat] if self.batch == 1 else self.inv[torch.arange(R, device=t.device)[:, None], flat]
        return (f.reshape(R, 1, k * n) @ rows)[:, 0].reshape(R, self.T, n)

    def columns(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, T, n, k, n)``: the columns ``H^{-1}[:, :, t_j, :]``."""
        X5 = self._five()
        if self.batch == 1:
            return X5[0][:, :, t, :].permute(2, 0, 1, 3, 4)
        b = torch.arange(t.shape[0], device=t.device)
        return X5[b[:, None], :, :, t, :].permute(0, 2, 3, 1, 4)

    def blocks(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, k, n, k, n)``: ``H^{-1}[t_i, :, t_j, :]``."""
        R, k = t.shape
        n = self.n
        flat = (t[:, :, None] * n + torch.arange(n, device=t.device)).reshape(R, k * n)
        if self.batch == 1:
            return self.inv[0][flat[:, :, None], flat[:, None, :]].reshape(R, k, n, k, n)
        b = torch.arange(R, device=t.device)[:, None, None]
        return self.inv[b, flat[:, :, None], flat[:, None, :]].reshape(R, k, n, k, n)

    def select(self, idx: Tensor) -> DenseInverse:
        """The inverses of problems ``idx`` (itself for ``B == 1``)."""
        return self if self.batch == 1 else DenseInverse(self.inv[idx], self.T, self.n)

    def detach(self) -> DenseInverse:
        """The same inverse without its autograd graph."""
        return DenseInverse(self.inv.detach(), self.T, self.n)


class BandedInverse:
    """``H^{-1}`` through a banded factor (:class:`tlfsd_torch.quadratic.solver.BandedCholesky`, batch ``(B,)``).

    For large ``T n``: columns and blocks are solves with unit right-hand sides.
    """

    def __init__(self, factor: BandedCholesky) -> None:
        if len(factor.batch_shape) != 1:
            raise InputError(f"the factor must have batch shape (B,), got {tuple(factor.batch_shape)}")
        if not factor.all_ok:
            raise InputError("H is not positive definite: make the band's matrix symmetric positive definite")
        self.factor, self.T, self.n = factor, factor.T, factor.n

    @classmethod
    def from_band(cls, Hb: Tensor) -> BandedInverse:
        """From the band ``Hb (B, T, p+1, n, n)``."""
        from ..quadratic.solver import banded_cholesky

        return cls(banded_cholesky(Hb))

    @property
    def batch(self) -> int:
        """``B``."""
        return self.factor.batch_shape[0]

    def apply(self, v: Tensor) -> Tensor:
        """``H^{-1} v`` for ``v (R, T, n)``."""
        return self.factor.solve(v, columns=False)

    def apply_at(self, t: Tensor, f: Tensor) -> Tensor:
        """``H^{-1} sum_j e_{t_j} f_j`` for ``t (R, k)`` long and ``f (R, k, n)``: ``(R, T, n)``."""
        R = t.shape[0]
        ar = torch.arange(R, device=t.device)[:, None].expand_as(t)
        return self.apply(f.new_zeros(R, self.T, self.n).index_put((ar, t), f, accumulate=True))

    def columns(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, T, n, k, n)``."""
        R, k = t.shape
        T, n = self.T, self.n
        E = torch.zeros(R, T, n, k, n, dtype=self.factor.logdet().dtype, device=t.device)
        eye = torch.eye(n, dtype=E.dtype, device=E.device)
        E[torch.arange(R, device=t.device)[:, None], t, :, torch.arange(k, device=t.device)[None, :], :] = eye
        return self.factor.solve(E.reshape(R, T, n, k * n), columns=True).reshape(R, T, n, k, n)

    def blocks(self, t: Tensor) -> Tensor:
        """``t (R, k)`` long -> ``(R, k, n, k, n)``."""
        cols = self.columns(t)  # (R, T, n, k, n)
        b = torch.arange(t.shape[0], device=t.device)
        return cols[b[:, None], t]  # (R, k, n, k, n)

    def select(self, idx: Tensor) -> BandedInverse:
        """The factors of problems ``idx`` (itself for ``B == 1``)."""
        return self if self.batch == 1 else BandedInverse(self.factor.select(idx))

    def detach(self) -> BandedInverse:
        """Itself (the factor's graph, if any, is kept: use a detached band to drop it)."""
        return self


Inverse = DenseInverse | BandedInverse
