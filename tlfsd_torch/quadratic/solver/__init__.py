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

Not positive definite elements
-------------------------------
Where a batch element is not positive definite its failing pivot blocks are replaced by the
identity so that the computation stays finite (and gradients stay finite, zero, for that
element), and :meth:`BandedCholesky.solve`, :meth:`~BandedCholesky.solve_sqrt_t` and
:meth:`~BandedCholesky.logdet` return **NaN** for it. Callers must look at ``ok`` (or use
``check=True``); NaN is never mixed into the positive definite elements.

Modules
-------
band
    The lower-band storage: checks, dense conversions, products, super-blocks.
batch_last
    The batch-last engine for small blocks (the "cr" and "seq" paths) and its solves.
lapack
    The "lapack" path: the batch-first odd-even reduction on LAPACK Cholesky and bmm.
factor
    :class:`BandedCholesky`, the factor either path makes, and its solves.
paths
    :func:`choose_path`, :func:`force_path` and the entry points :func:`banded_cholesky`,
    :func:`solve_banded`, :func:`is_positive_definite`.

The import graph is acyclic: ``band <- batch_last, lapack <- factor <- paths``.
"""

from .band import band_matvec, band_to_dense, dense_to_band, super_blocks
from .factor import BandedCholesky
from .paths import PATHS as PATHS  # importable from here as before (never in __all__)
from .paths import banded_cholesky, choose_path, force_path, is_positive_definite, solve_banded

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
