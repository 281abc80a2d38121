"""Batched, differentiable Cholesky factorisation of symmetric block-banded matrices."""

from .batch_last import (
    PATHS,
    BandedCholesky,
    band_matvec,
    band_to_dense,
    banded_cholesky,
    choose_path,
    dense_to_band,
    force_path,
    is_positive_definite,
    solve_banded,
    super_blocks,
)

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
