"""The batch-last engine for small blocks: the "cr" and "seq" factorisation paths, and their solves.

For super-blocks of size ``m <= 8`` (the threshold of
:func:`~tlfsd_torch.quadratic.solver.paths.choose_path`) the factorisation is not a batch of tiny
LAPACK/bmm calls (whose per-matrix overhead dominated: ~50k 3x3 blocks for 1000 problems at
T=100) but elementwise torch arithmetic on long vectors: a block is stored "batch last", as
``(m, m, *S)`` with ``S = (blocks, problems)``, and the ``m x m`` Cholesky elimination, the
triangular products and the Schur updates are unrolled over the ``m`` rows. Two schedules share it:

- "cr": the odd-even (cyclic) reduction of :mod:`tlfsd_torch.quadratic.solver`, O(m log N) torch
  calls;
- "seq": the ordinary sequential block Cholesky sweep over the N super-blocks, vectorised over
  the batch only. O(m N) torch calls but about half the arithmetic and no fill-in: the faster
  one when there are many more problems than super-blocks (e.g. 1000 problems at T=100).

Everything is out of place, so autograd works through both as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .band import pad_once_target, super_blocks, sym_diag

__all__ = ["BLFactor", "bl_cr_factor", "bl_seq_factor", "bl_solve", "bl_solve_sqrt_t", "bl_super_blocks"]

_BL_LOOP_MIN = 1 << 16  # products whose broadcast intermediate would exceed this accumulate term by term


def _bl_mat(A: Tensor, X: Tensor) -> Tensor:
    """Batch-last matrix product ``A @ X``: ``A`` (a, k, *S), ``X`` (k, b, *S) -> (a, b, *S)."""
    a, k = A.shape[0], A.shape[1]
    if a * X.numel() <= _BL_LOOP_MIN:
        return (A.unsqueeze(2) * X.unsqueeze(0)).sum(1)
    out = A[:, 0].unsqueeze(1) * X[0].unsqueeze(0)
    for i in range(1, k):
        out = torch.addcmul(out, A[:, i].unsqueeze(1), X[i].unsqueeze(0))
    return out


def _bl_vec(A: Tensor, X: Tensor) -> Tensor:
    """Batch-last ``A @ X`` on right-hand sides: ``A`` (a, k, *S), ``X`` (k, *S, R) -> (a, *S, R)."""
    a, k = A.shape[0], A.shape[1]
    if a * X.numel() <= _BL_LOOP_MIN:
        return (A.unsqueeze(-1) * X.unsqueeze(0)).sum(1)
    out = A[:, 0].unsqueeze(-1) * X[0]
    for i in range(1, k):
        out = torch.addcmul(out, A[:, i].unsqueeze(-1), X[i])
    return out


def _bl_eliminate(Z: Tensor, m: int) -> tuple[Tensor, Tensor, Tensor]:
    """Cholesky elimination of the leading ``m x m`` block of ``Z`` (m, w, *S), unrolled over rows.

    With ``C C^T = Z[:, :m]`` returns ``E = C^{-1} Z[:, m:]`` (m, w-m, *S), ``rs = 1 / diag(C)``
    (m, *S) and ``good`` (m, *S), False where a pivot was not positive. A failed pivot is replaced
    by one (the block's other entries are kept), so the values stay finite and gradients stay
    finite: the element is reported through ``good`` and masked by the caller.
    """
    rows, rss, goods = [], [], []
    rest = Z
    for j in range(m):
        piv = rest[0, 0]
        good = piv > 0
        rs = torch.where(good, piv, 1.0).rsqrt()
        row = rest[0, 1:] * rs  # row j of C^{-1} Z, columns j+1 ...
        rows.append(row[m - 1 - j :])
        rss.append(rs)
        goods.append(good)
        if j + 1 < m:
            rest = torch.addcmul(rest[1:, 1:], (rest[1:, 0] * rs).unsqueeze(1), row.unsqueeze(0), value=-1.0)
    return torch.stack(rows), torch.stack(rss), torch.stack(goods)


def _bl_eye(m: int, like: Tensor, *shape: int) -> Tensor:
    return torch.eye(m, dtype=like.dtype, device=like.device).reshape(m, m, *([1] * len(shape))).expand(m, m, *shape)


@dataclass
class BLFactor:
    """Batch-last factor (problems last). ``Ci`` = ``C^{-1}`` of the pivots, ``Wn`` = ``-C^{-1} B``.

    Attributes
    ----------
    kind : {"cr", "seq"}
        The schedule that made it.
    Ci : list of Tensor
        ``"cr"``: per level, shape (m, m, Ne, B). ``"seq"``: one tensor, ``Ci[0][:, :, i]``
        (m, m, B) for every super-block ``i``.
    Wn : list of Tensor
        ``"cr"``: per level, shape (m, 2m, Ne, B) (``B`` = couplings to the left and right kept
        neighbours). ``"seq"``: one tensor, ``Wn[0][:, :, i]`` (m, m, B) the coupling of
        super-block ``i`` to the next one (``H = L L^T``, ``L`` block bidiagonal with diagonal
        ``C_i``, sub-diagonal ``-Wn_i^T``).
    padded : list of bool
        ``"cr"``: per level, whether an identity block was appended there; empty for ``"seq"``.
    top_Ci, top_Dinv : Tensor or None, shape (m, m, 1, B)
        ``"cr"``: ``C^{-1}`` and the inverse of the last pivot block; None for ``"seq"``.
    """

    kind: str
    Ci: list[Tensor]
    Wn: list[Tensor]
    padded: list[bool]
    top_Ci: Tensor | None = None
    top_Dinv: Tensor | None = None

    def map(self, fn) -> BLFactor:
        """The factor with ``fn`` applied to every tensor (e.g. to select or broadcast the batch)."""
        return BLFactor(
            self.kind,
            [fn(t) for t in self.Ci],
            [fn(t) for t in self.Wn],
            self.padded,
            None if self.top_Ci is None else fn(self.top_Ci),
            None if self.top_Dinv is None else fn(self.top_Dinv),
        )


def bl_cr_factor(D: Tensor, P: Tensor, m: int, pad_once: bool) -> tuple[BLFactor, Tensor, Tensor, int]:
    """The "cr" factorisation: odd-even reduction of a batch-last block-tridiagonal chain.

    Parameters
    ----------
    D : Tensor, shape (m, m, N, B)
        Diagonal super-blocks.
    P : Tensor, shape (m, m, N+1, B)
        Negated couplings ``-L`` (``P[:, :, i] = -H[i, i-1]``, zero at both ends).
    m : int
        Super-block size.
    pad_once : bool
        Pad the chain once to :func:`~tlfsd_torch.quadratic.solver.band.pad_once_target` blocks
        (no padding at any level).

    Returns
    -------
    factor : BLFactor
        Of kind ``"cr"``.
    ok : Tensor, shape (B,), bool
        True where every pivot was positive.
    logdet : Tensor, shape (B,)
        ``log det H``.
    N0 : int
        The chain length after padding once.
    """
    N, B = D.shape[2], D.shape[3]
    if pad_once:
        target = pad_once_target(N)
        if target > N:
            D = torch.cat([D, _bl_eye(m, D, target - N, B)], dim=2)
            P = torch.cat([P, P.new_zeros(m, m, target - N, B)], dim=2)
            N = target
    N0 = N
    Cis, Wns, pads, rss, goods = [], [], [], [], []
    while N > 1:
        padded = N % 2 == 0
        if padded:
            D = torch.cat([D, _bl_eye(m, D, 1, B)], dim=2)
            P = torch.cat([P, P.new_zeros(m, m, 1, B)], dim=2)
            N += 1
        Ne = (N + 1) // 2
        # eliminated blocks e = 0, 2, ...: [D_e | I | -H[e, e-1] | -H[e, e+1]]
        Z = torch.cat([D[:, :, 0::2], _bl_eye(m, D, Ne, B), P[:, :, 0::2], P[:, :, 1::2].transpose(0, 1)], dim=1)
        E, rs, good = _bl_eliminate(Z, m)
        Wn = E[:, m:]
        G = _bl_mat(Wn.transpose(0, 1), Wn)  # (2m, 2m, Ne, B)
        D = D[:, :, 1::2] - G[m:, m:, :-1] - G[:m, :m, 1:]
        P = G[m:, :m]
        Cis.append(E[:, :m])
        Wns.append(Wn)
        pads.append(padded)
        rss.append(rs)
        goods.append(good)
        N = D.shape[2]
    E, rs, good = _bl_eliminate(torch.cat([D, _bl_eye(m, D, 1, B)], dim=1), m)
    rss.append(rs)
    goods.append(good)
    fac = BLFactor("cr", Cis, Wns, pads, E, _bl_mat(E.transpose(0, 1), E))
    ok = torch.cat(goods, dim=1).flatten(0, 1).all(0)
    logdet = -2.0 * torch.cat(rss, dim=1).log().sum((0, 1))
    return fac, ok, logdet, N0


def bl_seq_factor(D: Tensor, Lraw: Tensor, m: int) -> tuple[BLFactor, Tensor, Tensor]:
    """The "seq" factorisation: sequential block Cholesky (no autograd: in place) of a batch-last chain.

    One work array ``[S_i | I | H[i, i+1]]`` per super-block is eliminated in place into
    ``[C_i^T | C_i^{-1} | W_i = C_i^{-1} H[i, i+1]]``, and ``S_{i+1} = D_{i+1} - W_i^T W_i``.

    Parameters
    ----------
    D : Tensor, shape (m, m, N, B)
        Diagonal super-blocks.
    Lraw : Tensor, shape (m, m, N-1, B)
        ``Lraw[:, :, i] = H[i+1, i]``.
    m : int
        Super-block size.

    Returns
    -------
    factor : BLFactor
        Of kind ``"seq"``.
    ok : Tensor, shape (B,), bool
        True where every pivot was positive.
    logdet : Tensor, shape (B,)
        ``log det H``.
    """
    N, B = D.shape[2], D.shape[3]
    Z = D.new_empty(m, 3 * m, N, B)
    Z[:, :m] = D
    Z[:, m : 2 * m] = torch.eye(m, dtype=D.dtype, device=D.device)[:, :, None, None]
    Z[:, 2 * m :, : N - 1] = Lraw.transpose(0, 1)
    Z[:, 2 * m :, N - 1] = 0.0
    good = torch.empty(N, m, B, dtype=torch.bool, device=D.device)
    one = D.new_ones(())
    for i in range(N):
        Zi = Z[:, :, i]
        for j in range(m):
            piv = Zi[j, j]
            gj = torch.gt(piv, 0, out=good[i, j])
            rs = torch.where(gj, piv, one).rsqrt_()  # a failed pivot is replaced by one (values stay finite)
            row = Zi[j, j:]
            row.mul_(rs)
            if j + 1 < m:
                Zi[j + 1 :, j + 1 :].addcmul_(Zi[j + 1 :, j : j + 1] * rs, row[1:].unsqueeze(0), value=-1.0)
        if i + 1 < N:
            W = Zi[:, 2 * m :]
            Z[:, :m, i + 1] -= _bl_mat(W.transpose(0, 1), W)  # S_{i+1} = D_{i+1} - W_i^T W_i
    ok = good.flatten(0, 1).all(0)
    logdet = 2.0 * torch.diagonal(Z[:, :m], dim1=0, dim2=1).log().sum((0, -1))
    return BLFactor("seq", [Z[:, m : 2 * m]], [Z[:, 2 * m :]], []), ok, logdet


def bl_super_blocks(Hb: Tensor, T: int, p: int, n: int, N: int) -> tuple[Tensor, Tensor]:
    """Batch-last block-tridiagonal form of a flattened band, diagonal symmetrised.

    Parameters
    ----------
    Hb : Tensor, shape (B, T, p+1, n, n)
        Lower-band storage with one flat batch dim.
    T, p, n : int
        Time blocks, block bandwidth and block size of ``Hb``.
    N : int
        Number of super-blocks (see :func:`~tlfsd_torch.quadratic.solver.band.super_blocks`).

    Returns
    -------
    D : Tensor, shape (m, m, N, B)
        The diagonal super-blocks (contiguous), ``m = max(p, 1) n``.
    Lraw : Tensor, shape (m, m, N-1, B)
        ``Lraw[:, :, i] = H[i+1, i]``.
    """
    B = Hb.shape[0]
    if p <= 1:
        Hl = Hb.permute(3, 4, 2, 1, 0).contiguous()  # (n, n, p+1, T, B): one transposing copy
        d = Hl[:, :, 0]
        D = (d + d.transpose(0, 1)).mul_(0.5)
        Lraw = Hl[:, :, 1, 1:] if p == 1 else D.new_zeros(n, n, N - 1, B)
        return D, Lraw
    D, L = super_blocks(sym_diag(Hb), T, p, n, N)
    return D.permute(2, 3, 1, 0).contiguous(), L[:, 1:N].permute(2, 3, 1, 0)


def _bl_interleave(xe: Tensor, xo: Tensor, padded: bool) -> Tensor:
    """Merge eliminated (even) and kept (odd) solutions (m, Ne|No, B, R) back into chain order."""
    Ne, No = xe.shape[1], xo.shape[1]
    out = xe.new_empty(xe.shape[0], Ne + No, *xe.shape[2:])
    out[:, 0::2] = xe
    out[:, 1::2] = xo
    return out[:, :-1] if padded else out


def _bl_neighbours(x: Tensor) -> Tensor:
    """For eliminated blocks, ``[x_{e-1}; x_{e+1}]`` (2m, No+1, B, R) from kept ``x`` (m, No, B, R)."""
    z = x.new_zeros(x.shape[0], 1, *x.shape[2:])
    xp = torch.cat([z, x, z], dim=1)
    return torch.cat([xp[:, :-1], xp[:, 1:]], dim=0)


def bl_solve(f: BLFactor, X: Tensor) -> Tensor:
    """Solve ``H x = X`` with a batch-last factor.

    Parameters
    ----------
    f : BLFactor
        The factor of ``H``.
    X : Tensor, shape (m, N, B, R)
        Batch-last right-hand sides (super-block rows, super-blocks, problems, columns).

    Returns
    -------
    Tensor, shape (m, N, B, R)
        ``H^{-1} X``.
    """
    m = X.shape[0]
    if f.kind == "seq":
        Ci, W = f.Ci[0], f.Wn[0]
        Cit, Wt = Ci.transpose(0, 1), W.transpose(0, 1)
        N = X.shape[1]
        ys = []
        y = None
        for i in range(N):
            r = X[:, i] if y is None else X[:, i] - _bl_vec(Wt[:, :, i - 1], y)
            y = _bl_vec(Ci[:, :, i], r)
            ys.append(y)
        xs = [None] * N
        x = None
        for i in reversed(range(N)):
            r = ys[i] if x is None else ys[i] - _bl_vec(W[:, :, i], x)
            x = _bl_vec(Cit[:, :, i], r)
            xs[i] = x
        return torch.stack(xs, dim=1)
    saved = []
    for Ci, Wn, padded in zip(f.Ci, f.Wn, f.padded, strict=True):
        if padded:
            X = torch.cat([X, X.new_zeros(m, 1, *X.shape[2:])], dim=1)
        y = _bl_vec(Ci, X[:, 0::2])  # C_e^{-1} b_e
        saved.append(y)
        t = _bl_vec(Wn.transpose(0, 1), y)  # -B_e^T D_e^{-1} b_e, to the left and right neighbours
        X = X[:, 1::2] + t[m:, :-1] + t[:m, 1:]
    x = _bl_vec(f.top_Dinv, X)
    for Ci, Wn, padded, y in zip(reversed(f.Ci), reversed(f.Wn), reversed(f.padded), reversed(saved), strict=True):
        xe = _bl_vec(Ci.transpose(0, 1), y + _bl_vec(Wn, _bl_neighbours(x)))
        x = _bl_interleave(xe, x, padded)
    return x


def bl_solve_sqrt_t(f: BLFactor, X: Tensor) -> Tensor:
    """Apply the inverse transposed Cholesky factor with a batch-last factor.

    Parameters
    ----------
    f : BLFactor
        The factor of ``H``.
    X : Tensor, shape (m, N, B, R)
        Batch-last vectors.

    Returns
    -------
    Tensor, shape (m, N, B, R)
        ``U^{-1} X`` with ``H = U^T U`` (see
        :meth:`~tlfsd_torch.quadratic.solver.factor.BandedCholesky.solve_sqrt_t`).
    """
    m = X.shape[0]
    if f.kind == "seq":
        W, Cit = f.Wn[0], f.Ci[0].transpose(0, 1)
        N = X.shape[1]
        xs = [None] * N
        x = None
        for i in reversed(range(N)):
            r = X[:, i] if x is None else X[:, i] - _bl_vec(W[:, :, i], x)
            x = _bl_vec(Cit[:, :, i], r)
            xs[i] = x
        return torch.stack(xs, dim=1)
    parts = []
    for padded in f.padded:
        if padded:
            X = torch.cat([X, X.new_zeros(m, 1, *X.shape[2:])], dim=1)
        parts.append(X[:, 0::2])
        X = X[:, 1::2]
    x = _bl_vec(f.top_Ci.transpose(0, 1), X)
    for Ci, Wn, padded, z in zip(reversed(f.Ci), reversed(f.Wn), reversed(f.padded), reversed(parts), strict=True):
        xe = _bl_vec(Ci.transpose(0, 1), z + _bl_vec(Wn, _bl_neighbours(x)))
        x = _bl_interleave(xe, x, padded)
    return x
