"""Batched, differentiable Cholesky factorisation of symmetric block-banded matrices.

The TLFSD objective is quadratic in the trajectory, so its optimum solves ``H X = b`` with ``H`` a
symmetric block-banded matrix: ``T x T`` blocks of size ``n x n`` and block bandwidth ``p``
(1 for the Cartesian and tangent terms, 2 with the Laplacian). This module factors such matrices
in time linear in ``T``, batched over arbitrary leading dimensions, with torch autograd working
through every step.

Storage ("lower band")
----------------------
``Hb`` has shape ``(..., T, p+1, n, n)`` with ``Hb[..., t, j] = H[block t, block t-j]``;
``H[block t-j, block t]`` is its transpose. Entries with ``t - j < 0`` are ignored. The diagonal
blocks ``Hb[..., t, 0]`` are symmetrised, ``(B + B^T) / 2``, so that ``H`` is symmetric whatever
is stored there (and gradients with respect to them are symmetric).

Algorithm
---------
``p`` consecutive time steps are grouped into super-blocks of size ``m = p n`` (``T`` is padded
up to a multiple of ``p`` with identity blocks), which makes ``H`` block *tridiagonal*. That is
factored by block cyclic (odd-even) reduction: at every level the even-numbered super-blocks are
eliminated at once, leaving a block-tridiagonal Schur complement on the odd ones, half the size.
There are ``ceil(log2(T / p))`` levels and each is a handful of batched torch operations, so the
Python overhead is logarithmic in ``T`` and the arithmetic linear.

Odd-even reduction is block Gaussian elimination of a symmetrically permuted ``H``, so every
pivot block is a diagonal block of a Schur complement of ``H``: ``H`` is positive definite if and
only if the Cholesky factorisation of every pivot block succeeds. :attr:`BandedCholesky.ok` is
therefore an exact positive-definiteness test (up to rounding at the boundary).

Paths
-----
Super-blocks of size ``m <= 8`` in large enough numbers take a "batch-last" path (blocks stored as
``(m, m, blocks, problems)``, the ``m x m`` algebra unrolled into elementwise ops on long vectors):
cyclic reduction ("cr") or, for many more problems than super-blocks, a sequential block Cholesky
sweep vectorised over the problems ("seq", no autograd through ``Hb``: falls back to "cr" when
``Hb`` needs a gradient). Otherwise the LAPACK/bmm cyclic reduction ("lapack") runs. All three
give the same ``ok``, solutions and log-determinants (tested); see :func:`choose_path` (and
:func:`force_path` to pick one, e.g. in tests and benchmarks).

Status of the optimisation (2 loaded cores, same-process ratios, threads=1 / default=2):
batch 1000 x T=100 n=3 factor+solve 52 / 33 ms ("seq"; old path 171 / 97 ms, scipy loop 31 / 32 ms);
T=10000 7.2 / 6.3 ms ("cr"; old 13.7 / 9.2); cached solve, batch 112 T=100 n=3 p=1 R=1 1.22 / 1.25 ms
(old 1.83 / 1.42). Not yet reached: single T=100 factor+solve (~1.3 ms, "lapack" still fastest there)
and a sub-millisecond cached solve for batches of ~100 (both are bound by per-op overhead: about
16 torch calls per level; fusing the neighbour/interleave steps and the "seq" solve's allocations are
the next steps).

Not positive definite elements
-------------------------------
Where a batch element is not positive definite its failing pivot blocks are replaced by the
identity so that the computation stays finite (and gradients stay finite, zero, for that
element), and :meth:`BandedCholesky.solve`, :meth:`~BandedCholesky.solve_sqrt_t` and
:meth:`~BandedCholesky.logdet` return **NaN** for it. Callers must look at ``ok`` (or use
``check=True``); NaN is never mixed into the positive definite elements.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ...errors import InputError, NotPositiveDefiniteError

__all__ = [
    "BandedCholesky",
    "band_matvec",
    "band_to_dense",
    "banded_cholesky",
    "choose_path",
    "dense_to_band",
    "force_path",
    "is_positive_definite",
    "solve_banded",
    "super_blocks",
]

# Below this many super-blocks (times batch size) the chain is padded once up to 2**k - 1 blocks, so that no level of
# the reduction needs its own padding (fewer torch calls: that is what costs for small problems).
_PAD_ONCE_MAX = 1024


# ----------------------------------------------------------------------------------------------
# Shape helpers
# ----------------------------------------------------------------------------------------------


def _check_band(Hb: Tensor) -> tuple[int, int, int]:
    """Validate a lower-band tensor and return ``(T, p, n)``."""
    if not isinstance(Hb, Tensor):
        raise InputError(f"Hb must be a torch.Tensor, got {type(Hb).__name__}")
    if Hb.dim() < 4:
        raise InputError(
            f"Hb must have shape (..., T, p+1, n, n), got {tuple(Hb.shape)} ({Hb.dim()} dims, need >= 4)"
        )
    T, p1, n, n2 = Hb.shape[-4:]
    if n != n2:
        raise InputError(f"Hb blocks must be square, got blocks of shape ({n}, {n2})")
    if T < 1 or p1 < 1 or n < 1:
        raise InputError(f"Hb must have T >= 1, p+1 >= 1 and n >= 1, got shape {tuple(Hb.shape)}")
    if not Hb.is_floating_point():
        raise InputError(f"Hb must be a floating point tensor, got dtype {Hb.dtype}")
    return T, p1 - 1, n


def _sym_diag(Hb: Tensor) -> Tensor:
    """Return ``Hb`` with its diagonal blocks ``Hb[..., t, 0]`` replaced by their symmetric part."""
    d = Hb[..., 0:1, :, :]
    d = 0.5 * (d + d.mT)
    if Hb.shape[-3] == 1:
        return d
    return torch.cat([d, Hb[..., 1:, :, :]], dim=-3)


def _valid_mask(T: int, p: int, Hb: Tensor) -> Tensor:
    """(T, p+1, 1, 1) mask, False where ``t - j < 0`` (entries the storage ignores)."""
    t = torch.arange(T, device=Hb.device)[:, None]
    j = torch.arange(p + 1, device=Hb.device)[None, :]
    return (t >= j)[..., None, None]


# ----------------------------------------------------------------------------------------------
# Conversions and products
# ----------------------------------------------------------------------------------------------


def band_to_dense(Hb: Tensor) -> Tensor:
    """Expand lower-band storage into the dense symmetric matrix.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage, ``Hb[..., t, j] = H[block t, block t-j]``. Entries with ``t < j`` are
        ignored; diagonal blocks are symmetrised.

    Returns
    -------
    Tensor, shape (..., T n, T n)
        The dense matrix ``H`` (differentiable with respect to ``Hb``).
    """
    T, p, n = _check_band(Hb)
    Hb = _sym_diag(Hb)
    batch = Hb.shape[:-4]
    out = Hb.new_zeros(*batch, T, T, n, n)
    for j in range(min(p, T - 1) + 1):
        t = torch.arange(j, T, device=Hb.device)
        blk = Hb[..., j:, j, :, :]
        out[..., t, t - j, :, :] = blk
        if j > 0:
            out[..., t - j, t, :, :] = blk.mT
    return out.transpose(-3, -2).reshape(*batch, T * n, T * n)


def dense_to_band(H: Tensor, n: int, p: int) -> Tensor:
    """Extract lower-band storage from a dense matrix (entries outside the band are dropped).

    Parameters
    ----------
    H : Tensor, shape (..., T n, T n)
        Dense symmetric matrix.
    n : int
        Block size.
    p : int
        Block bandwidth (>= 0).

    Returns
    -------
    Tensor, shape (..., T, p+1, n, n)
        ``Hb[..., t, j] = H[block t, block t-j]``, zero where ``t < j``.
    """
    if not isinstance(H, Tensor) or H.dim() < 2 or H.shape[-1] != H.shape[-2]:
        raise InputError(f"H must be a square (..., N, N) tensor, got {getattr(H, 'shape', type(H))}")
    if n < 1 or p < 0:
        raise InputError(f"need n >= 1 and p >= 0, got n={n}, p={p}")
    if H.shape[-1] % n:
        raise InputError(f"H has size {H.shape[-1]}, which is not a multiple of the block size n={n}")
    T = H.shape[-1] // n
    batch = H.shape[:-2]
    Hr = H.reshape(*batch, T, n, T, n).transpose(-3, -2)  # (..., T, T, n, n)
    cols = []
    for j in range(p + 1):
        if j < T:
            d = torch.diagonal(Hr, offset=-j, dim1=-4, dim2=-3)  # (..., n, n, T-j)
            d = d.movedim(-1, -3)
            d = torch.cat([d.new_zeros(*batch, j, n, n), d], dim=-3)
        else:
            d = H.new_zeros(*batch, T, n, n)
        cols.append(d)
    return torch.stack(cols, dim=-3)


def band_matvec(Hb: Tensor, x: Tensor, *, columns: bool | None = None) -> Tensor:
    """Multiply a block-banded matrix by vectors, ``H @ x``, without forming ``H``.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage.
    x : Tensor, shape (..., T, n) or (..., T, n, R)
        Vectors (or ``R`` columns); batch dims broadcast against those of ``Hb``.
    columns : bool, optional
        Disambiguates the shape of ``x`` as in :meth:`BandedCholesky.solve`.

    Returns
    -------
    Tensor, same shape as ``x`` (broadcast batch)
        ``H @ x``.
    """
    T, p, n = _check_band(Hb)
    vec = _is_vector_rhs(x, T, n, columns)
    X = x.unsqueeze(-1) if vec else x
    Hb = _sym_diag(Hb) * _valid_mask(T, p, Hb).to(Hb.dtype)
    Hb = Hb.unsqueeze(-5)  # (..., 1, T, p+1, n, n): lets the column axis broadcast below
    Xc = X.movedim(-1, -3)  # (..., R, T, n)
    y = (Hb[..., 0, :, :] @ Xc.unsqueeze(-1)).squeeze(-1)
    for j in range(1, min(p, T - 1) + 1):
        blk = Hb[..., j:, j, :, :]  # couples t (>= j) with t - j
        lower = (blk @ Xc[..., :-j, :, None]).squeeze(-1)  # H[t, t-j] x[t-j]
        upper = (blk.mT @ Xc[..., j:, :, None]).squeeze(-1)  # H[t-j, t] x[t]
        zeros = lower.new_zeros(*lower.shape[:-2], j, n)
        y = y + torch.cat([zeros, lower], dim=-2) + torch.cat([upper, zeros], dim=-2)
    y = y.movedim(-3, -1)
    return y.squeeze(-1) if vec else y


def _is_vector_rhs(b: Tensor, T: int, n: int, columns: bool | None) -> bool:
    """Decide whether ``b`` is ``(..., T, n)`` (True) or ``(..., T, n, R)`` (False)."""
    if not isinstance(b, Tensor):
        raise InputError(f"the right-hand side must be a torch.Tensor, got {type(b).__name__}")
    is_vec = b.dim() >= 2 and tuple(b.shape[-2:]) == (T, n)
    is_mat = b.dim() >= 3 and tuple(b.shape[-3:-1]) == (T, n)
    if columns is None:
        if is_vec:
            return True
        if is_mat:
            return False
    elif columns and is_mat:
        return False
    elif not columns and is_vec:
        return True
    raise InputError(
        f"the right-hand side must have shape (..., T, n) or (..., T, n, R) with T={T}, n={n}; "
        f"got {tuple(b.shape)}"
    )


# ----------------------------------------------------------------------------------------------
# Factorisation
# ----------------------------------------------------------------------------------------------


def super_blocks(Hb: Tensor, T: int, p: int, n: int, N: int) -> tuple[Tensor, Tensor]:
    """Block-tridiagonal form of a flattened band: ``p`` time steps grouped into one super-block.

    Parameters
    ----------
    Hb : Tensor, shape (B, T, p+1, n, n)
        Lower-band storage with one flat batch dim (diagonal blocks used as stored: symmetrise
        them first if needed).
    T, p, n : int
        Time blocks, block bandwidth and block size of ``Hb``.
    N : int
        Number of super-blocks, ``ceil(T / p)`` (``T`` when ``p == 0``); the chain is padded
        with identity blocks (zero coupling) up to ``N p`` time steps.

    Returns
    -------
    D : Tensor, shape (B, N, m, m)
        The diagonal super-blocks, ``m = max(p, 1) n``.
    L : Tensor, shape (B, N+1, m, m)
        ``L[:, i] = H[super i, super i-1]`` for ``1 <= i < N``, zero at ``i = 0`` and ``i = N``
        (the zero ends let every level of the reduction slice its neighbours without special cases).
    """
    B = Hb.shape[0]
    if p == 0:
        D = Hb[:, :, 0]
        return D, D.new_zeros(B, N + 1, n, n)
    pad = N * p - T
    if pad:
        # Identity blocks with zero coupling: H becomes diag(H, I), same solution, same logdet.
        extra = Hb.new_zeros(B, pad, p + 1, n, n)
        extra[:, :, 0] = torch.eye(n, dtype=Hb.dtype, device=Hb.device)
        Hb = torch.cat([Hb, extra], dim=1)
    if p == 1:
        D = Hb[:, :, 0]
        Lraw = Hb[:, 1:, 1]
    else:
        m = p * n
        Hr = Hb.reshape(B, N, p, p + 1, n, n)
        a = torch.arange(p, device=Hb.device)[:, None]
        c = torch.arange(p, device=Hb.device)[None, :]
        # D[a, c] = H[ip+a, ip+c]: stored at row max(a, c), offset |a-c|; transposed above diagonal.
        X = Hr[:, :, torch.maximum(a, c), (a - c).abs()]  # (B, N, p, p, n, n)
        X = torch.where((a < c)[..., None, None], X.mT, X)
        D = X.permute(0, 1, 2, 4, 3, 5).reshape(B, N, m, m)
        # L[a, c] = H[ip+a, (i-1)p+c]: offset p+a-c, inside the band only for c >= a.
        Y = Hr[:, 1:, a.expand(p, p), (p + a - c).clamp(max=p)]  # (B, N-1, p, p, n, n)
        Y = Y * (c >= a)[..., None, None].to(Y.dtype)
        Lraw = Y.permute(0, 1, 2, 4, 3, 5).reshape(B, N - 1, m, m)
    z = D.new_zeros(B, 1, *D.shape[-2:])
    return D, torch.cat([z, Lraw, z], dim=1)


# ----------------------------------------------------------------------------------------------
# Batch-last engine for small blocks
# ----------------------------------------------------------------------------------------------
#
# For super-blocks of size m <= _BL_MAX_M the factorisation is not a batch of tiny LAPACK/bmm calls
# (whose per-matrix overhead dominated: ~50k 3x3 blocks for 1000 problems at T=100) but
# elementwise torch arithmetic on long vectors: a block is stored "batch last", as (m, m, *S) with
# S = (blocks, problems), and the m x m Cholesky elimination, the triangular products and the Schur
# updates are unrolled over the m rows. Two schedules share it:
#
# - "cr": the odd-even (cyclic) reduction described above, O(m log N) torch calls;
# - "seq": the ordinary sequential block Cholesky sweep over the N super-blocks, vectorised over
#   the batch only. O(m N) torch calls but about half the arithmetic and no fill-in: the faster
#   one when there are many more problems than super-blocks (e.g. 1000 problems at T=100).
#
# Everything is out of place, so autograd works through both as well.

_BL_MAX_M = 8  # super-blocks up to this size take the batch-last path (LAPACK/bmm above it)
_BL_MIN_BLOCKS = 2048  # below this many super-blocks in all (e.g. one T=100 chain) LAPACK/bmm is faster
_BL_SEQ_MIN_BATCH = 256  # the sequential sweep needs at least this many problems ...
_BL_SEQ_BATCH_PER_BLOCK = 2  # ... and at least this many per super-block
_BL_LOOP_MIN = 1 << 16  # products whose broadcast intermediate would exceed this accumulate term by term
PATHS = ("lapack", "cr", "seq")  # the factorisation paths, see choose_path and force_path
_FORCED_PATH: ContextVar[str | None] = ContextVar("tlfsd_solver_forced_path", default=None)  # set by force_path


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
class _BLFactor:
    """Batch-last factor (problems last). ``Ci`` = ``C^{-1}`` of the pivots, ``Wn`` = ``-C^{-1} B``.

    ``kind == "cr"``: per level ``Ci`` (m, m, Ne, B), ``Wn`` (m, 2m, Ne, B) (``B`` = couplings to
    the left and right kept neighbours), ``padded``; ``top_Ci``/``top_Dinv`` (m, m, 1, B).
    ``kind == "seq"``: ``Ci[i]`` (m, m, B) for every super-block, ``Wn[i]`` (m, m, B) its coupling
    to the next one (``H = L L^T``, ``L`` block bidiagonal with diagonal ``C_i``, sub-diagonal
    ``-Wn_i^T``).
    """

    kind: str
    Ci: list[Tensor]
    Wn: list[Tensor]
    padded: list[bool]
    top_Ci: Tensor | None = None
    top_Dinv: Tensor | None = None

    def map(self, fn) -> _BLFactor:
        return _BLFactor(
            self.kind,
            [fn(t) for t in self.Ci],
            [fn(t) for t in self.Wn],
            self.padded,
            None if self.top_Ci is None else fn(self.top_Ci),
            None if self.top_Dinv is None else fn(self.top_Dinv),
        )


def _bl_cr_factor(D: Tensor, P: Tensor, m: int, pad_once: bool) -> tuple[_BLFactor, Tensor, Tensor, int]:
    """Odd-even reduction on batch-last ``D`` (m, m, N, B) and ``P = -L`` (m, m, N+1, B).

    Returns the factor, ``ok`` (B,), ``logdet`` (B,) and the padded chain length.
    """
    N, B = D.shape[2], D.shape[3]
    if pad_once:
        target = _pad_once_target(N)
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
    fac = _BLFactor("cr", Cis, Wns, pads, E, _bl_mat(E.transpose(0, 1), E))
    ok = torch.cat(goods, dim=1).flatten(0, 1).all(0)
    logdet = -2.0 * torch.cat(rss, dim=1).log().sum((0, 1))
    return fac, ok, logdet, N0


def _bl_seq_factor(D: Tensor, Lraw: Tensor, m: int) -> tuple[_BLFactor, Tensor, Tensor]:
    """Sequential block Cholesky (no autograd: in place) of batch-last ``D`` (m, m, N, B).

    ``Lraw`` (m, m, N-1, B) holds ``H[i+1, i]``. One work array ``[S_i | I | H[i, i+1]]`` per
    super-block is eliminated in place into ``[C_i^T | C_i^{-1} | W_i = C_i^{-1} H[i, i+1]]``, and
    ``S_{i+1} = D_{i+1} - W_i^T W_i``.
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
    return _BLFactor("seq", [Z[:, m : 2 * m]], [Z[:, 2 * m :]], []), ok, logdet


def _bl_super_blocks(Hb: Tensor, T: int, p: int, n: int, N: int) -> tuple[Tensor, Tensor]:
    """Batch-last block-tridiagonal form of ``Hb`` (B, T, p+1, n, n), diagonal symmetrised.

    Returns ``D`` (m, m, N, B) contiguous and ``Lraw`` (m, m, N-1, B), ``Lraw[:, :, i] = H[i+1, i]``.
    """
    B = Hb.shape[0]
    if p <= 1:
        Hl = Hb.permute(3, 4, 2, 1, 0).contiguous()  # (n, n, p+1, T, B): one transposing copy
        d = Hl[:, :, 0]
        D = (d + d.transpose(0, 1)).mul_(0.5)
        Lraw = Hl[:, :, 1, 1:] if p == 1 else D.new_zeros(n, n, N - 1, B)
        return D, Lraw
    D, L = super_blocks(_sym_diag(Hb), T, p, n, N)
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


def _bl_solve(f: _BLFactor, X: Tensor) -> Tensor:
    """``H^{-1} X`` for batch-last ``X`` (m, N, B, R)."""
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


def _bl_solve_sqrt_t(f: _BLFactor, X: Tensor) -> Tensor:
    """``U^{-1} X`` with ``H = U^T U`` (see :meth:`BandedCholesky.solve_sqrt_t`), batch-last."""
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


@dataclass
class _Level:
    """One level of the odd-even reduction (eliminated blocks ``e = 0, 2, 4, ...``)."""

    Q: Tensor  # (B, Ne, 3m, m): [D_e^{-1}; M_e^T], applied to the eliminated right-hand sides
    M: Tensor  # (B, Ne, m, 2m): D_e^{-1} [H[e, e-1], H[e, e+1]]
    C: Tensor  # (B, Ne, m, m): lower Cholesky factor of the pivot block D_e
    padded: bool  # an identity block was appended at this level to make the count odd


@dataclass
class BandedCholesky:
    """Factorisation of a batch of symmetric block-banded matrices (from :func:`banded_cholesky`).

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
    _levels: list[_Level] = field(default_factory=list, repr=False)
    _top_inv: Tensor | None = field(default=None, repr=False)  # (B, 1, m, m) inverse of the last pivot
    _top_C: Tensor | None = field(default=None, repr=False)  # (B, 1, m, m) its Cholesky factor
    _bl: _BLFactor | None = field(default=None, repr=False)  # batch-last factor (small blocks)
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
            _levels=[_Level(lv.Q[idx], lv.M[idx], lv.C[idx], lv.padded) for lv in self._levels],
            _top_inv=None if self._top_inv is None else self._top_inv[idx],
            _top_C=None if self._top_C is None else self._top_C[idx],
            _bl=None if self._bl is None else self._bl.map(lambda t: t[..., idx]),
            _all_ok=bool(ok.all()),
        )

    def _prepare(self, b: Tensor, columns: bool | None) -> tuple[Tensor, bool, torch.Size, int, bool]:
        """Bring ``b`` to (B, N, m, R') form; returns it with what is needed to undo that."""
        if b.dtype != self._logdet.dtype or b.device != self._logdet.device:
            b = b.to(dtype=self._logdet.dtype, device=self._logdet.device)
        vec = _is_vector_rhs(b, self.T, self.n, columns)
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

    def _parts(self, shape: torch.Size | None) -> tuple[_BLFactor | None, list[_Level], Tensor | None, Tensor | None]:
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
        levels = [_Level(ex(lv.Q), ex(lv.M), ex(lv.C), lv.padded) for lv in self._levels]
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
            x = _bl_solve(bl, X.permute(2, 1, 0, 3)).permute(2, 1, 0, 3)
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
            x = _bl_solve_sqrt_t(bl, X.permute(2, 1, 0, 3)).permute(2, 1, 0, 3)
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


# Above this many pivot blocks per level the triangular solve is unrolled over the block's rows
# (vectorised over blocks): LAPACK's trsm is one call per tiny block on CPU, ~5x slower (measured).
_UNROLL_MIN_BLOCKS = 2000


def _forward_subst(C: Tensor, R: Tensor) -> Tensor:
    """``C^{-1} R`` for lower triangular ``C`` (K, m, m) and ``R`` (K, m, r)."""
    m = C.shape[-1]
    if C.shape[0] < _UNROLL_MIN_BLOCKS or m > 8:
        return torch.linalg.solve_triangular(C, R, upper=False)
    rows: list[Tensor] = []
    for i in range(m):
        acc = R[:, i, :]
        for k in range(i):
            acc = acc - C[:, i, k, None] * rows[k]
        rows.append(acc / C[:, i, i, None])
    return torch.stack(rows, dim=1)


def _chol_pivots(De: Tensor, Bc: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Factor a batch of pivot blocks (B, Ne, m, m), replacing failures by identity.

    Returns ``(C, F, fail)``: the lower Cholesky factor ``C``, ``F = Y^T Y`` with
    ``Y = C^{-1} [I, Bc]`` (so ``F = [[D^{-1}, D^{-1} Bc], [Bc^T D^{-1}, Bc^T D^{-1} Bc]]``: every
    product the reduction needs in one batched matmul) and ``fail`` (B, Ne), True where the block
    was not positive definite.
    """
    C, info = torch.linalg.cholesky_ex(De)
    fail = info != 0
    m = De.shape[-1]
    eye = torch.eye(m, dtype=De.dtype, device=De.device)
    if bool(fail.any()):
        # Redo with identity in place of the failing blocks, so that all values (and gradients)
        # stay finite; the affected batch elements are reported through `ok` and masked later.
        C, _ = torch.linalg.cholesky_ex(torch.where(fail[..., None, None], eye, De))
    lead = C.shape[:-2]
    rhs = eye.expand(*lead, m, m) if Bc is None else torch.cat([eye.expand(*lead, m, m), Bc], dim=-1)
    Y = _forward_subst(C.reshape(-1, m, m), rhs.reshape(-1, m, rhs.shape[-1]))
    Y = Y.reshape(*lead, m, rhs.shape[-1])
    return C, Y.mT @ Y, fail


def choose_path(m: int, N: int, B: int) -> str:
    """Which factorisation :func:`banded_cholesky` runs for ``B`` chains of ``N`` super-blocks of size ``m``.

    Parameters
    ----------
    m : int
        Super-block size, ``max(p, 1) * n``.
    N : int
        Number of super-blocks per chain, ``ceil(T / p)`` (``T`` when ``p == 0``).
    B : int
        Number of chains (the flattened batch size).

    Returns
    -------
    str
        ``"lapack"``, ``"cr"`` or ``"seq"`` (see "Paths" in the module docstring). A path set with
        :func:`force_path` takes precedence over this choice.
    """
    if m > _BL_MAX_M or B * N < _BL_MIN_BLOCKS:
        return "lapack"
    if B >= _BL_SEQ_MIN_BATCH and B >= _BL_SEQ_BATCH_PER_BLOCK * N:
        return "seq"
    return "cr"


@contextmanager
def force_path(path: str | None) -> Iterator[None]:
    """Make :func:`banded_cholesky` use one factorisation path inside a ``with`` block.

    Meant for tests and benchmarks: the three paths give the same ``ok``, solutions and
    log-determinants, so this changes speed (and rounding), not results. The setting is a context
    variable: it holds in the current thread (or asyncio task) until the block ends, and nests.

    Parameters
    ----------
    path : {"lapack", "cr", "seq"} or None
        The path to run (see "Paths" in the module docstring); None restores the automatic
        choice of :func:`choose_path`. ``"seq"`` still falls back to ``"cr"`` when ``Hb`` needs
        a gradient.

    Raises
    ------
    InputError
        If ``path`` is not one of the names above.

    Examples
    --------
    >>> with force_path("lapack"):
    ...     fac = banded_cholesky(Hb)  # doctest: +SKIP
    """
    if path is not None and path not in PATHS:
        raise InputError(f"path must be one of {PATHS} or None, got {path!r}")
    token = _FORCED_PATH.set(path)
    try:
        yield
    finally:
        _FORCED_PATH.reset(token)


def banded_cholesky(Hb: Tensor, *, check: bool = False) -> BandedCholesky:
    """Factor a batch of symmetric block-banded matrices.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage, ``Hb[..., t, j] = H[block t, block t-j]`` (``t < j`` ignored;
        diagonal blocks symmetrised). Any floating dtype and device; kept in the outputs.
    check : bool, default False
        If True, raise :class:`~tlfsd_torch.errors.NotPositiveDefiniteError` naming the first
        batch element that is not positive definite. If False, report it in ``ok``.

    Returns
    -------
    BandedCholesky
        The factor; ``ok`` (shape ``(...,)``) says where ``H`` is positive definite.

    Raises
    ------
    NotPositiveDefiniteError
        With ``check=True``, if some batch element is not positive definite.
    InputError
        If ``Hb`` does not have the documented shape.
    """
    T, p, n = _check_band(Hb)
    batch_shape = Hb.shape[:-4]
    Hb = Hb.reshape(-1, T, p + 1, n, n)
    Bsz = Hb.shape[0]
    m = max(p, 1) * n
    N = -(-T // p) if p else T
    needs_grad = torch.is_grad_enabled() and Hb.requires_grad
    path = _FORCED_PATH.get() or choose_path(m, N, Bsz)
    if path == "seq" and needs_grad:
        path = "cr"  # the sequential sweep works in place
    if path == "lapack":
        fac = _lapack_factor(Hb, T, p, n, N, batch_shape)
    else:
        fac = _batch_last_factor(Hb, T, p, n, N, batch_shape, path)
    if check and not fac.all_ok:
        first = int(torch.nonzero(~fac.ok.reshape(-1))[0, 0])
        raise NotPositiveDefiniteError(_describe_failure(first, batch_shape))
    return fac


def _pad_once_target(N: int) -> int:
    """Smallest ``2**k - 1 >= N``: a chain of that length never needs padding at any level."""
    target = 1
    while target < N:
        target = 2 * target + 1
    return target


def _batch_last_factor(
    Hb: Tensor, T: int, p: int, n: int, N: int, batch_shape: torch.Size, path: str
) -> BandedCholesky:
    """The "cr" or "seq" factorisation of a flattened band ``Hb`` (B, T, p+1, n, n)."""
    Bsz = Hb.shape[0]
    m = max(p, 1) * n
    Dl, Lraw = _bl_super_blocks(Hb, T, p, n, N)
    if path == "seq":
        with torch.no_grad():
            bl, ok, logdet = _bl_seq_factor(Dl, Lraw, m)
        N0 = N
    else:
        z = Lraw.new_zeros(m, m, 1, Bsz)
        Pl = torch.cat([z, Lraw, z], dim=2).neg_()  # negated couplings, zero at both ends
        bl, ok, logdet, N0 = _bl_cr_factor(Dl, Pl, m, Bsz * N < _PAD_ONCE_MAX)
    return BandedCholesky(
        ok=ok.reshape(batch_shape), batch_shape=batch_shape, T=T, n=n, p=p, _m=m, _N=N0,
        _logdet=logdet, _bl=bl, _all_ok=bool(ok.all()),
    )


def _lapack_factor(Hb: Tensor, T: int, p: int, n: int, N: int, batch_shape: torch.Size) -> BandedCholesky:
    """The "lapack" factorisation (batch-first LAPACK/bmm cyclic reduction) of a flattened band."""
    Bsz = Hb.shape[0]
    m = max(p, 1) * n
    D, L = super_blocks(_sym_diag(Hb), T, p, n, N)
    if Bsz * N < _PAD_ONCE_MAX:
        target = _pad_once_target(N)
        if target > N:
            eye = torch.eye(m, dtype=D.dtype, device=D.device).expand(Bsz, target - N, m, m)
            D = torch.cat([D, eye], dim=1)
            L = torch.cat([L, L.new_zeros(Bsz, target - N, m, m)], dim=1)
        N = target
    levels, D, fails, logdet = _lapack_reduce(D, L, m)
    C, Dinv, fail = _chol_pivots(D)
    fails.append(fail)
    logdet = 2.0 * (logdet + torch.log(torch.diagonal(C, dim1=-2, dim2=-1)).sum((-1, -2)))
    ok = ~torch.cat(fails, dim=1).any(dim=1)
    return BandedCholesky(
        ok=ok.reshape(batch_shape),
        batch_shape=batch_shape,
        T=T,
        n=n,
        p=p,
        _m=m,
        _N=N,
        _levels=levels,
        _top_inv=Dinv,
        _top_C=C,
        _logdet=logdet,
        _all_ok=bool(ok.all()),
    )


def _lapack_reduce(D: Tensor, L: Tensor, m: int) -> tuple[list[_Level], Tensor, list[Tensor], Tensor]:
    """Odd-even reduction of ``D`` (B, N, m, m), ``L`` (B, N+1, m, m) down to one super-block.

    Returns the levels, the last pivot block ``D`` (B, 1, m, m), the per-level failure masks and
    half the log-determinant accumulated so far (B,).
    """
    Bsz, N = D.shape[0], D.shape[1]
    levels: list[_Level] = []
    fails = []
    logdet = D.new_zeros(Bsz)
    while N > 1:
        padded = N % 2 == 0
        if padded:
            eye = torch.eye(m, dtype=D.dtype, device=D.device).expand(Bsz, 1, m, m)
            D = torch.cat([D, eye], dim=1)
            L = torch.cat([L, L.new_zeros(Bsz, 1, m, m)], dim=1)
            N += 1
        # Eliminated blocks e = 0, 2, ..., N-1; couplings H[e, e-1] = L[e], H[e, e+1] = L[e+1]^T.
        Bc = torch.cat([L[:, 0::2], L[:, 1::2].mT], dim=-1)  # (B, Ne, m, 2m)
        C, F, fail = _chol_pivots(D[:, 0::2], Bc)
        fails.append(fail)
        M = F[..., :m, m:]  # D_e^{-1} [H[e,e-1], H[e,e+1]]
        G = F[..., m:, m:]  # [H[e-1,e]; H[e+1,e]] D_e^{-1} [H[e,e-1], H[e,e+1]]
        # Schur complement on the kept blocks o = 1, 3, ...: left neighbour e = o-1 contributes its
        # "right" part, right neighbour e = o+1 its "left" part; the new coupling goes o -> o-2.
        D = D[:, 1::2] - G[:, :-1, m:, m:] - G[:, 1:, :m, :m]
        L = -G[:, :, m:, :m]
        logdet = logdet + torch.log(torch.diagonal(C, dim1=-2, dim2=-1)).sum((-1, -2))
        levels.append(_Level(F[..., :, :m], M, C, padded))
        N = D.shape[1]
    return levels, D, fails, logdet


def _describe_failure(flat_index: int, batch_shape: torch.Size) -> str:
    if len(batch_shape) == 0:
        where = "the matrix"
    else:
        idx = []
        rest = flat_index
        for s in reversed(batch_shape):
            idx.append(rest % s)
            rest //= s
        where = f"batch element {tuple(reversed(idx))} (of batch shape {tuple(batch_shape)})"
    return (
        f"{where} is not positive definite: a pivot of its block Cholesky factorisation is not "
        "positive. The quadratic it defines has no minimum; make it positive definite (e.g. "
        "lower the weight of concave terms or add regularisation)."
    )


def solve_banded(Hb: Tensor, b: Tensor) -> Tensor:
    """Factor and solve ``H x = b`` in one call.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage of ``H``.
    b : Tensor, shape (..., T, n) or (..., T, n, R)
        Right-hand side(s), batch dims broadcasting against those of ``Hb``.

    Returns
    -------
    Tensor
        ``H^{-1} b``, shaped like ``b`` (broadcast batch).

    Raises
    ------
    NotPositiveDefiniteError
        If some batch element of ``H`` is not positive definite.
    """
    return banded_cholesky(Hb, check=True).solve(b)


def is_positive_definite(Hb: Tensor) -> Tensor:
    """Exact positive-definiteness test through the factorisation.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage of ``H``.

    Returns
    -------
    Tensor, shape (...,), bool
        True where ``H`` is positive definite.
    """
    with torch.no_grad():
        return banded_cholesky(Hb).ok
