"""Which factorisation path runs, and the entry points that run it.

:func:`banded_cholesky` picks the path (:func:`choose_path`, or the one set by :func:`force_path`:
see "Paths" in :mod:`tlfsd_torch.quadratic.solver`), runs it and wraps the result in a
:class:`~tlfsd_torch.quadratic.solver.factor.BandedCholesky`; :func:`solve_banded` and
:func:`is_positive_definite` are one-call uses of it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import torch
from torch import Tensor

from ...errors import InputError, NotPositiveDefiniteError
from .band import check_band, pad_once_target, super_blocks, sym_diag
from .batch_last import bl_cr_factor, bl_seq_factor, bl_super_blocks
from .factor import BandedCholesky
from .lapack import chol_pivots, lapack_reduce

__all__ = ["PATHS", "banded_cholesky", "choose_path", "force_path", "is_positive_definite", "solve_banded"]

# Below this many super-blocks (times batch size) the chain is padded once up to 2**k - 1 blocks, so that no level of
# the reduction needs its own padding (fewer torch calls: that is what costs for small problems).
_PAD_ONCE_MAX = 1024
_BL_MAX_M = 8  # super-blocks up to this size take the batch-last path (LAPACK/bmm above it)
_BL_MIN_BLOCKS = 2048  # below this many super-blocks in all (e.g. one T=100 chain) LAPACK/bmm is faster
_BL_SEQ_MIN_BATCH = 256  # the sequential sweep needs at least this many problems ...
_BL_SEQ_BATCH_PER_BLOCK = 2  # ... and at least this many per super-block
PATHS = ("lapack", "cr", "seq")  # the factorisation paths, see choose_path and force_path
_FORCED_PATH: ContextVar[str | None] = ContextVar("tlfsd_solver_forced_path", default=None)  # set by force_path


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
    T, p, n = check_band(Hb)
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


def _batch_last_factor(
    Hb: Tensor, T: int, p: int, n: int, N: int, batch_shape: torch.Size, path: str
) -> BandedCholesky:
    """The "cr" or "seq" factorisation of a flattened band ``Hb`` (B, T, p+1, n, n)."""
    Bsz = Hb.shape[0]
    m = max(p, 1) * n
    Dl, Lraw = bl_super_blocks(Hb, T, p, n, N)
    if path == "seq":
        with torch.no_grad():
            bl, ok, logdet = bl_seq_factor(Dl, Lraw, m)
        N0 = N
    else:
        z = Lraw.new_zeros(m, m, 1, Bsz)
        Pl = torch.cat([z, Lraw, z], dim=2).neg_()  # negated couplings, zero at both ends
        bl, ok, logdet, N0 = bl_cr_factor(Dl, Pl, m, Bsz * N < _PAD_ONCE_MAX)
    return BandedCholesky(
        ok=ok.reshape(batch_shape), batch_shape=batch_shape, T=T, n=n, p=p, _m=m, _N=N0,
        _logdet=logdet, _bl=bl, _all_ok=bool(ok.all()),
    )


def _lapack_factor(Hb: Tensor, T: int, p: int, n: int, N: int, batch_shape: torch.Size) -> BandedCholesky:
    """The "lapack" factorisation (batch-first LAPACK/bmm cyclic reduction) of a flattened band."""
    Bsz = Hb.shape[0]
    m = max(p, 1) * n
    D, L = super_blocks(sym_diag(Hb), T, p, n, N)
    if Bsz * N < _PAD_ONCE_MAX:
        target = pad_once_target(N)
        if target > N:
            eye = torch.eye(m, dtype=D.dtype, device=D.device).expand(Bsz, target - N, m, m)
            D = torch.cat([D, eye], dim=1)
            L = torch.cat([L, L.new_zeros(Bsz, target - N, m, m)], dim=1)
        N = target
    levels, D, fails, logdet = lapack_reduce(D, L, m)
    C, Dinv, fail = chol_pivots(D)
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
