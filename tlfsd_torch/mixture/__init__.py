"""Gaussian mixtures over ``(t, x)``: batched EM fitting, model selection, regression (GMR).

Modules
-------
linalg
    Cholesky / triangular / covariance kernels shared by everything below.
params
    :class:`GMMParams`, a batch of fitted mixtures (weights, means, covariances, ``active`` mask).
initialisation, em
    Where EM starts, and the batched, SQUAREM-accelerated EM loop (internals of :func:`fit_gmm`).
chunks, chunked
    How EM visits the samples (all at once, or per data set in chunks of rows: memory bounded and
    time linear in the number of samples), and the chunked EM loop (internals of :func:`fit_gmm`).
inputs
    The data validated and standardised into EM's working coordinates (internals of :func:`fit_gmm`).
fit
    :func:`fit_gmm`, batched over data sets and candidate ``K``.
selection
    :func:`select_n_components`: the best candidate ``K`` of every data set by BIC / AIC.
gmm
    The :class:`GMM` module (fitted parameters as buffers; :func:`fit_gmm` and
    :func:`select_n_components` stay importable from it).
gmr
    :func:`gmr`: conditional mean (B, T, n) and covariance (B, T, n, n) given the phase.
trajectory
    :func:`fit_trajectory_gmm`: one mixture per set of resampled demonstrations (M_i, T, n), the
    encoding TLFSD and GMR-wEM use.

The import graph is acyclic: ``linalg <- params <- gmr``, ``params <- selection``,
``inputs, params <- fit`` (``chunks``, ``em``, ``chunked`` and ``initialisation`` feed ``fit``
only), ``fit, selection <- trajectory`` and ``fit, gmr, inputs, selection <- gmm``.
"""

from .fit import fit_gmm
from .gmm import GMM
from .gmr import GMR, GMRResult, gmr
from .linalg import gauss_logpdf, masked_cov, safe_cholesky, tri_inverse
from .params import GMMParams, n_free_parameters
from .selection import select_n_components
from .trajectory import fit_trajectory_gmm, isotropic_reference, trajectory_design

__all__ = [
    "GMMParams",
    "n_free_parameters",
    "fit_gmm",
    "select_n_components",
    "GMM",
    "gmr",
    "GMR",
    "GMRResult",
    "fit_trajectory_gmm",
    "trajectory_design",
    "isotropic_reference",
    "safe_cholesky",
    "tri_inverse",
    "masked_cov",
    "gauss_logpdf",
]
