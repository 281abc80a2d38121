"""Lower-band storage of symmetric block-banded matrices: checks, conversions, products, super-blocks.

``Hb`` has shape ``(..., T, p+1, n, n)`` with ``Hb[..., t, j] = H[block t, block t-j]`` (the
storage of :mod:`tlfsd_torch.quadratic.solver`; entries with ``t - j < 0`` are ignored, diagonal
blocks symmetrised). :func:`super_blocks` groups ``p`` time steps into one super-block, which
makes ``H`` block tridiagonal: the form both factorisation paths reduce.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ...errors import InputError

__all__ = [
    "band_matvec",
    "band_to_dense",
    "check_band",
    "dense_to_band",
    "is_vector_rhs",
    "pad_once_target",
    "super_blocks",
    "sym_diag",
]


# ----------------------------------------------------------------------------------------------
# Shape helpers
# ----------------------------------------------------------------------------------------------


def check_band(Hb: Tensor) -> tuple[int, int, int]:
    """Validate a lower-band tensor.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage (any leading batch dims, floating dtype).

    Returns
    -------
    T, p, n : int
        Number of time blocks, block bandwidth and block size.

    Raises
    ------
    InputError
        If ``Hb`` is not a floating tensor of that shape (square blocks, ``T, p+1, n >= 1``).
    """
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


def sym_diag(Hb: Tensor) -> Tensor:
    """The band with its diagonal blocks replaced by their symmetric part.

    Parameters
    ----------
    Hb : Tensor, shape (..., T, p+1, n, n)
        Lower-band storage.

    Returns
    -------
    Tensor, shape (..., T, p+1, n, n)
        ``Hb`` with ``Hb[..., t, 0]`` replaced by ``(B + B^T) / 2`` (a new tensor; differentiable).
    """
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
    T, p, n = check_band(Hb)
    Hb = sym_diag(Hb)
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
    T, p, n = check_band(Hb)
    vec = is_vector_rhs(x, T, n, columns)
    X = x.unsqueeze(-1) if vec else x
    Hb = sym_diag(Hb) * _valid_mask(T, p, Hb).to(Hb.dtype)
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


def is_vector_rhs(b: Tensor, T: int, n: int, columns: bool | None) -> bool:
    """Decide whether a right-hand side is a vector or a stack of columns.

    Parameters
    ----------
    b : Tensor, shape (..., T, n) or (..., T, n, R)
        The right-hand side.
    T, n : int
        Number of time blocks and block size of the matrix.
    columns : bool, optional
        Force the ``(..., T, n, R)`` reading (True) or the ``(..., T, n)`` one (False); by
        default a shape ending in ``(T, n)`` is a vector.

    Returns
    -------
    bool
        True for ``(..., T, n)``, False for ``(..., T, n, R)``.

    Raises
    ------
    InputError
        If ``b`` is not a tensor, or its shape fits neither reading (the forced one, if given).
    """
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
# Super-blocks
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


def pad_once_target(N: int) -> int:
    """The chain length to pad to once, so that no level of the odd-even reduction pads again.

    Parameters
    ----------
    N : int
        Number of super-blocks in the chain.

    Returns
    -------
    int
        The smallest ``2**k - 1 >= N``: a chain of that length stays odd at every level.
    """
    target = 1
    while target < N:
        target = 2 * target + 1
    return target
