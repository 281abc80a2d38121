"""The "lapack" factorisation path: odd-even (cyclic) reduction, batch first, on LAPACK Cholesky and bmm.

Every level eliminates the even-numbered super-blocks at once (:func:`lapack_reduce`), their pivot
blocks factored by :func:`chol_pivots`; each level is kept as a :class:`Level` for the solves of
:class:`~tlfsd_torch.quadratic.solver.factor.BandedCholesky`. The blocks are stored batch first,
``(B, N, m, m)``: the path for super-blocks larger than the batch-last engine takes, and for few
of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Level", "chol_pivots", "lapack_reduce"]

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


def chol_pivots(De: Tensor, Bc: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Factor a batch of pivot blocks, replacing failures by identity.

    Parameters
    ----------
    De : Tensor, shape (B, Ne, m, m)
        Symmetric pivot blocks ``D``.
    Bc : Tensor, shape (B, Ne, m, k), optional
        Their couplings (``k = 2m`` in the reduction: to the left and right neighbours).

    Returns
    -------
    C : Tensor, shape (B, Ne, m, m)
        Lower Cholesky factors (of the identity where a block failed).
    F : Tensor, shape (B, Ne, m + k, m + k)
        ``F = Y^T Y`` with ``Y = C^{-1} [I, Bc]``, so
        ``F = [[D^{-1}, D^{-1} Bc], [Bc^T D^{-1}, Bc^T D^{-1} Bc]]``: every product the reduction
        needs in one batched matmul (``(B, Ne, m, m)``, ``D^{-1}``, without ``Bc``).
    fail : Tensor, shape (B, Ne), bool
        True where the block was not positive definite.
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


@dataclass
class Level:
    """One level of the odd-even reduction (eliminated blocks ``e = 0, 2, 4, ...``).

    Attributes
    ----------
    Q : Tensor, shape (B, Ne, 3m, m)
        ``[D_e^{-1}; M_e^T]``, applied to the eliminated right-hand sides.
    M : Tensor, shape (B, Ne, m, 2m)
        ``D_e^{-1} [H[e, e-1], H[e, e+1]]``.
    C : Tensor, shape (B, Ne, m, m)
        Lower Cholesky factor of the pivot block ``D_e``.
    padded : bool
        An identity block was appended at this level to make the count odd.
    """

    Q: Tensor
    M: Tensor
    C: Tensor
    padded: bool


def lapack_reduce(D: Tensor, L: Tensor, m: int) -> tuple[list[Level], Tensor, list[Tensor], Tensor]:
    """Odd-even reduction of a batch-first block-tridiagonal chain down to one super-block.

    Parameters
    ----------
    D : Tensor, shape (B, N, m, m)
        Diagonal super-blocks.
    L : Tensor, shape (B, N+1, m, m)
        Couplings ``L[:, i] = H[i, i-1]``, zero at both ends (as from
        :func:`~tlfsd_torch.quadratic.solver.band.super_blocks`).
    m : int
        Super-block size.

    Returns
    -------
    levels : list of Level
        One per level of the reduction, first level first.
    D : Tensor, shape (B, 1, m, m)
        The last pivot block.
    fails : list of Tensor
        Per level, ``(B, Ne)`` bool, True where a pivot block was not positive definite.
    logdet : Tensor, shape (B,)
        Half the log-determinant of the eliminated pivots (the last one not included).
    """
    Bsz, N = D.shape[0], D.shape[1]
    levels: list[Level] = []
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
        C, F, fail = chol_pivots(D[:, 0::2], Bc)
        fails.append(fail)
        M = F[..., :m, m:]  # D_e^{-1} [H[e,e-1], H[e,e+1]]
        G = F[..., m:, m:]  # [H[e-1,e]; H[e+1,e]] D_e^{-1} [H[e,e-1], H[e,e+1]]
        # Schur complement on the kept blocks o = 1, 3, ...: left neighbour e = o-1 contributes its
        # "right" part, right neighbour e = o+1 its "left" part; the new coupling goes o -> o-2.
        D = D[:, 1::2] - G[:, :-1, m:, m:] - G[:, 1:, :m, :m]
        L = -G[:, :, m:, :m]
        logdet = logdet + torch.log(torch.diagonal(C, dim1=-2, dim2=-1)).sum((-1, -2))
        levels.append(Level(F[..., :, :m], M, C, padded))
        N = D.shape[1]
    return levels, D, fails, logdet
