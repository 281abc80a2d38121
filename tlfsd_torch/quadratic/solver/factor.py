"""The factor of a batch of symmetric block-banded matrices, :class:`BandedCholesky`.

It holds either path's factor (the LAPACK levels, :mod:`.lapack`, or a batch-last factor,
:mod:`.batch_last`) and answers solves, square-root solves and log-determinants from it, any
number of right-hand sides broadcast against its batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from ...errors import InputError
from .band import is_vector_rhs
from .batch_last import BLFactor, bl_solve, bl_solve_sqrt_t
from .lapack import Level

__all__ = ["BandedCholesky"]


@dataclass
class BandedCholesky:
    """Factorisation of a batch of symmetric block-banded matrices (from
    :func:`~tlfsd_torch.quadratic.solver.banded_cholesky`).

    Attributes
    ----------
    ok : Tensor, shape (...,), bool
        True where ``H`` is positive definite (every pivot's Cholesky factorisation succeeded).
        Where False, :meth:`solve`, :meth:`solve_sqrt_t` and :meth:`logdet` return NaN.
    batch_shape : torch.Size
        Leading batch dims of the factored ``Hb``.
    T, n, p : int
        Number of time blocks, block size and block bandwidth.

    Notes
    -----
    The factor is ``P H P^T = G G^T`` with ``P`` the odd-even permutation of the super-blocks and
    ``G`` block lower triangular; every right-hand side reuses it.
    """

    ok: Tensor
    batch_shape: torch.Size
    T: int
    n: int
    p: int
    _m: int = field(repr=False)
    _N: int = field(repr=False)  # super-blocks at level 0 (after padding)
    _logdet: Tensor = field(repr=False)  # (B,)
    _levels: list[Level] = field(default_factory=list, repr=False)
    _top_inv: Tensor | None = field(default=None, repr=False)  # (B, 1, m, m) inverse of the last pivot
    _top_C: Tensor | None = field(default=None, repr=False)  # (B, 1, m, m) its Cholesky factor
    _bl: BLFactor | None = field(default=None, repr=False)  # batch-last factor (small blocks)
    _all_ok: bool = field(default=False, repr=False)  # every element positive definite (skip NaN masking)

    # -- helpers ---------------------------------------------------------------------------------

    def select(self, flat: Tensor) -> BandedCholesky:
        """The factor of the batch elements ``flat`` (indices into the flattened batch), batch ``(len(flat),)``."""
        idx = flat.to(device=self._logdet.device, dtype=torch.long)
        ok = self.ok.reshape(-1)[idx]
        return BandedCholesky(
            ok=ok,
            batch_shape=torch.Size([idx.numel()]),
            T=self.T,
            n=self.n,
            p=self.p,
            _m=self._m,
            _N=self._N,
            _logdet=self._logdet.reshape(-1)[idx],
            _levels=[Level(lv.Q[idx], lv.M[idx], lv.C[idx], lv.padded) for lv in self._levels],
            _top_inv=None if self._top_inv is None else self._top_inv[idx],
            _top_C=None if self._top_C is None else self._top_C[idx],
            _bl=None if self._bl is None else self._bl.map(lambda t: t[..., idx]),
            _all_ok=bool(ok.all()),
        )

    def _prepare(self, b: Tensor, columns: bool | None) -> tuple[Tensor, bool, torch.Size, int, bool]:
        """Bring ``b`` to (B, N, m, R') form; returns it with what is needed to undo that."""
        if b.dtype != self._logdet.dtype or b.device != self._logdet.device:
            b = b.to(dtype=self._logdet.dtype, device=self._logdet.device)
        vec = is_vector_rhs(b, self.T, self.n, columns)
        X = b.unsqueeze(-1) if vec else b
        R = X.shape[-1]
        bshape = X.shape[:-3]
        try:
            shape = torch.broadcast_shapes(self.batch_shape, bshape)
        except RuntimeError as exc:
            raise InputError(
                f"right-hand side batch shape {tuple(bshape)} does not broadcast against the factor's "
                f"batch shape {tuple(self.batch_shape)}"
            ) from exc
        folded = False
        if self.batch_shape.numel() == 1 and shape.numel() > 1:
            # One factor, many right-hand sides: move b's batch into the column axis (one big solve).
            X = X.reshape(-1, self.T, self.n, R).permute(1, 2, 0, 3).reshape(1, self.T, self.n, -1)
            folded = True
        else:
            X = X.expand(*shape, self.T, self.n, R).reshape(-1, self.T, self.n, R)
        pad = self._N * max(self.p, 1) - self.T
        if pad:
            X = torch.cat([X, X.new_zeros(X.shape[0], pad, self.n, X.shape[-1])], dim=1)
        X = X.reshape(X.shape[0], self._N, self._m, X.shape[-1])
        return X, vec, shape, R, folded

    def _finish(self, X: Tensor, vec: bool, shape: torch.Size, R: int, folded: bool) -> Tensor:
        """Undo :meth:`_prepare` and put NaN in the elements that are not positive definite."""
        Bx = X.shape[0]
        X = X.reshape(Bx, -1, self.n, X.shape[-1])[:, : self.T]
        if folded:
            X = X.reshape(self.T, self.n, -1, R).permute(2, 0, 1, 3)
        X = X.reshape(*shape, self.T, self.n, R)
        if not self._all_ok:
            okb = self.ok.reshape(*self.batch_shape, 1, 1, 1)
            X = torch.where(okb, X, torch.full((), float("nan"), dtype=X.dtype, device=X.device))
        return X.squeeze(-1) if vec else X

    def _parts(self, shape: torch.Size | None) -> tuple[BLFactor | None, list[Level], Tensor | None, Tensor | None]:
        """The factor's pieces ``(bl, levels, top_inv, top_C)``, their batch broadcast to ``shape``
        (materialised; ``None`` or the factor's own batch shape: as they are)."""
        if shape is None or shape == self.batch_shape:
            return self._bl, self._levels, self._top_inv, self._top_C
        Bf = self.batch_shape

        def ex(t: Tensor) -> Tensor:
            rest = tuple(t.shape[1:])
            return t.reshape(tuple(Bf) + rest).expand(tuple(shape) + rest).reshape((-1,) + rest)

        Bf1 = (1,) * (len(shape) - len(Bf)) + tuple(Bf)

        def ex_last(t: Tensor) -> Tensor:  # batch-last tensors: (..., B)
            rest = tuple(t.shape[:-1])
            return t.reshape(rest + Bf1).expand(rest + tuple(shape)).reshape(rest + (-1,))

        bl = None if self._bl is None else self._bl.map(ex_last)
        levels = [Level(ex(lv.Q), ex(lv.M), ex(lv.C), lv.padded) for lv in self._levels]
        top_inv = None if self._top_inv is None else ex(self._top_inv)
        top_C = None if self._top_C is None else ex(self._top_C)
        return bl, levels, top_inv, top_C

    @staticmethod
    def _interleave(xe: Tensor, xo: Tensor) -> Tensor:
        """Merge eliminated (even) and kept (odd) block solutions back into chain order."""
        B, No = xo.shape[:2]
        pairs = torch.stack([xe[:, :No], xo], dim=2).reshape(B, 2 * No, *xo.shape[2:])
        return torch.cat([pairs, xe[:, No:]], dim=1)

    @staticmethod
    def _neighbours(xo: Tensor) -> Tensor:
        """For each eliminated block e, stack [x_{e-1}; x_{e+1}] (zero beyond the chain ends)."""
        z = xo.new_zeros(xo.shape[0], 1, *xo.shape[2:])
        xpad = torch.cat([z, xo, z], dim=1)
        return torch.cat([xpad[:, :-1], xpad[:, 1:]], dim=-2)

    # -- public ----------------------------------------------------------------------------------

    @property
    def all_ok(self) -> bool:
        """True when every batch element is positive definite (``bool(ok.all())``, computed once)."""
        return self._all_ok

    def solve(self, b: Tensor, *, columns: bool | None = None) -> Tensor:
        """Solve ``H x = b``.

        Parameters
        ----------
        b : Tensor, shape (..., T, n) or (..., T, n, R)
            Right-hand side(s); ``R`` columns share the factor. The leading dims broadcast against
            the factor's batch shape.
        columns : bool, optional
            Force the ``(..., T, n, R)`` reading (True) or the ``(..., T, n)`` one (False) when
            the shape is ambiguous (``n == T``). By default a shape ending in ``(T, n)`` is a
            vector.

        Returns
        -------
        Tensor, shape (broadcast batch..., T, n[, R])
            ``H^{-1} b``; NaN in the batch elements where :attr:`ok` is False.
        """
        X, vec, shape, R, folded = self._prepare(b, columns)
        bl, levels, top_inv, _ = self._parts(None if folded else shape)
        if bl is not None:
            x = bl_solve(bl, X.permute(2, 1, 0, 3)).permute(2, 1, 0, 3)
            return self._finish(x, vec, shape, R, folded)
        m = self._m
        saved = []
        for lv in levels:
            if lv.padded:
                X = torch.cat([X, X.new_zeros(X.shape[0], 1, *X.shape[2:])], dim=1)
            q = lv.Q @ X[:, 0::2]  # [D_e^{-1} b_e ; B_e^T D_e^{-1} b_e]
            saved.append(q[:, :, :m])
            # Eliminate: each kept block loses the contributions of its two eliminated neighbours.
            X = X[:, 1::2] - q[:, :-1, 2 * m :] - q[:, 1:, m : 2 * m]
        x = top_inv @ X
        for lv, s in zip(reversed(levels), reversed(saved), strict=True):
            xe = s - lv.M @ self._neighbours(x)
            x = self._interleave(xe, x)
            if lv.padded:
                x = x[:, :-1]
        return self._finish(x, vec, shape, R, folded)

    def solve_sqrt_t(self, z: Tensor, *, columns: bool | None = None) -> Tensor:
        """Apply the inverse transposed Cholesky factor: ``y = U^{-1} z`` with ``H = U^T U``.

        With ``z ~ N(0, I)``, ``y`` has covariance ``H^{-1}`` (used for sampling). Here
        ``U = G^T P`` for the odd-even factor ``P H P^T = G G^T``.

        Parameters
        ----------
        z : Tensor, shape (..., T, n) or (..., T, n, R)
            Standard normal draws (or any vectors); batch dims broadcast against the factor's.
        columns : bool, optional
            See :meth:`solve`.

        Returns
        -------
        Tensor, same shape as ``z`` (broadcast batch)
            ``U^{-1} z``; NaN where :attr:`ok` is False.
        """
        X, vec, shape, R, folded = self._prepare(z, columns)
        bl, levels, _, top_C = self._parts(None if folded else shape)
        if bl is not None:
            x = bl_solve_sqrt_t(bl, X.permute(2, 1, 0, 3)).permute(2, 1, 0, 3)
            return self._finish(x, vec, shape, R, folded)
        parts = []
        for lv in levels:
            if lv.padded:
                X = torch.cat([X, X.new_zeros(X.shape[0], 1, *X.shape[2:])], dim=1)
            parts.append(X[:, 0::2])
            X = X[:, 1::2]
        x = torch.linalg.solve_triangular(top_C.mT, X, upper=True)
        for lv, ze in zip(reversed(levels), reversed(parts), strict=True):
            # v_e = C_e^{-T} (z_e - C_e^{-1} B_e v_nb) = C_e^{-T} z_e - D_e^{-1} B_e v_nb
            xe = torch.linalg.solve_triangular(lv.C.mT, ze, upper=True) - lv.M @ self._neighbours(x)
            x = self._interleave(xe, x)
            if lv.padded:
                x = x[:, :-1]
        return self._finish(x, vec, shape, R, folded)

    def logdet(self) -> Tensor:
        """Log-determinant of ``H``.

        Returns
        -------
        Tensor, shape (...,)
            ``log det H``; NaN where :attr:`ok` is False.
        """
        ld = self._logdet.reshape(self.batch_shape)
        return torch.where(self.ok, ld, torch.full((), float("nan"), dtype=ld.dtype, device=ld.device))
