"""Batched full-covariance Gaussian mixture models fitted by EM, in torch.

The mixtures live over ``(t, x)`` in ``R^D``; the first column is the one the deterministic
initialisation bins on (time or phase in TLFSD), nothing else is assumed about it.

Everything is batched: ``B`` data sets, each fitted for every candidate component count in one
EM loop (components padded to the largest candidate and masked by ``active``), so that a BIC sweep
over ``K = 1..8`` costs one vectorised EM run instead of eight.

Conventions
-----------
* float64 by default (``dtype`` argument); the input's device is kept.
* ``sample_weight`` counts in samples: a weight of 2 is the same as the sample appearing twice
  (exactly, for the fit, the log-likelihood and the BIC). Zero weight marks padding.
* ``reg_covar`` is *relative*: EM runs on data standardised per dimension (weighted mean and
  standard deviation), where ``reg_covar * I`` is added to each covariance. In the original units
  this is ``reg_covar * var_d`` on dimension ``d``; a constant dimension gets
  ``reg_covar * (mean variance of the non-constant dimensions)``. The fit is therefore
  equivariant to scaling and shifting each dimension. With ``reg_reference`` the regulariser is
  ``reg_covar * diag(reg_reference)`` in data units instead (e.g. isotropic in the spatial
  dimensions, which makes the fit equivariant to rotations of those).
* EM is accelerated by SQUAREM (Varadhan & Roland 2008) with a monotonicity safeguard, and the
  default initialisation ``"auto"`` runs several deterministic starts side by side.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from .errors import InputError, NonFiniteInputError, NotFittedError, TooFewPointsError

__all__ = ["GMMParams", "fit_gmm", "select_n_components", "GMM", "n_free_parameters"]

_LOG_2PI = math.log(2.0 * math.pi)
_KPP_LLOYD = 10  # Lloyd iterations after k-means++ seeding with init="kmeans++"
_KPP_LLOYD_EXTRA = 0  # ... for the extra initialisations of n_init > 1 (diversity beats polish)
_SQUAREM_MAX_STEP = 8.0
# deterministic starts of init="auto": (Lloyd steps, time weight of the Lloyd metric) from time bins
# deterministic starts of init="auto": (Lloyd steps, time weight of the Lloyd metric) from time bins;
# a negative time weight -s: K - 1 such bins with one split along the residual axis (time weight s);
# "farthest": farthest-point seeding from the sample nearest the mean, then Lloyd steps
_AUTO_STARTS = ((0, 1.0), (3, -1.0), (3, 0.5), (3, "farthest"))


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


def n_free_parameters(n_components: Tensor | int, dim: int) -> Tensor | int:
    """Number of free parameters of a full-covariance GMM.

    ``(K - 1)`` weights, ``K * D`` mean entries and ``K * D (D + 1) / 2`` covariance entries
    (the same count as scikit-learn's ``GaussianMixture._n_parameters``).
    """
    return (n_components - 1) + n_components * dim + n_components * dim * (dim + 1) // 2


@dataclass
class GMMParams:
    """One fitted Gaussian mixture per batch element.

    All tensors share device and dtype (bool / integer tensors share the device).

    Attributes
    ----------
    weights : Tensor, shape (B, K)
        Mixing weights; inactive (padded) components have weight 0. Active weights sum to 1.
    means : Tensor, shape (B, K, D)
        Component means, in the units of the data.
    covariances : Tensor, shape (B, K, D, D)
        Component covariances, in squared units of the data. Padded components hold a valid
        (positive definite) placeholder so that they can be factorised safely.
    active : Tensor, shape (B, K), bool
        Which components exist (a candidate ``K`` smaller than the largest is padded).
    log_likelihood : Tensor, shape (B,)
        Total weighted log-likelihood ``sum_n w_n log p(x_n)`` of the fitted data at the returned
        parameters.
    n_iter : Tensor, shape (B,), int64
        EM iterations run (M-steps after the initialisation).
    converged : Tensor, shape (B,), bool
        Whether the per-sample log-likelihood changed by less than ``tol``.
    n_samples : Tensor, shape (B,)
        Effective number of samples, the sum of the sample weights (used in BIC/AIC).
    n_candidates : int
        How many consecutive batch elements belong to one data set (the number of candidate ``K``
        of :func:`fit_gmm`); :func:`select_n_components` uses it. 1 after a selection.
    """

    weights: Tensor
    means: Tensor
    covariances: Tensor
    active: Tensor
    log_likelihood: Tensor
    n_iter: Tensor
    converged: Tensor
    n_samples: Tensor
    n_candidates: int = 1

    # -- shapes ---------------------------------------------------------------------------------

    @property
    def batch_size(self) -> int:
        """Number of mixtures ``B``."""
        return self.weights.shape[0]

    @property
    def dim(self) -> int:
        """Dimension ``D`` of the data space."""
        return self.means.shape[-1]

    @property
    def max_components(self) -> int:
        """Padded component count ``K``."""
        return self.weights.shape[-1]

    def n_components(self) -> Tensor:
        """Number of active components, shape (B,), int64."""
        return self.active.sum(-1)

    def n_parameters(self) -> Tensor:
        """Free parameters of each mixture, shape (B,), int64."""
        return n_free_parameters(self.n_components(), self.dim)

    # -- model selection ------------------------------------------------------------------------

    def mean_log_likelihood(self) -> Tensor:
        """Per-sample log-likelihood ``log_likelihood / n_samples``, shape (B,)."""
        return self.log_likelihood / self.n_samples

    def bic(self) -> Tensor:
        """Bayesian information criterion ``-2 LL + p log N``, shape (B,).

        ``N`` is :attr:`n_samples` (the sum of sample weights), ``p`` :meth:`n_parameters`.
        Equals scikit-learn's ``GaussianMixture.bic`` for unit weights.
        """
        p = self.n_parameters().to(self.log_likelihood.dtype)
        return -2.0 * self.log_likelihood + p * torch.log(self.n_samples)

    def aic(self) -> Tensor:
        """Akaike information criterion ``-2 LL + 2 p``, shape (B,)."""
        p = self.n_parameters().to(self.log_likelihood.dtype)
        return -2.0 * self.log_likelihood + 2.0 * p

    # -- indexing / conversion ------------------------------------------------------------------

    def select(self, idx) -> GMMParams:
        """Index the batch.

        Parameters
        ----------
        idx : int, slice, sequence of int, or Tensor (int64 or bool mask)
            An integer keeps a batch dimension of size 1, so the result is always batched.

        Returns
        -------
        GMMParams
            With ``n_candidates = 1``.
        """
        if isinstance(idx, (int, np.integer)):
            i = int(idx)
            if not -self.batch_size <= i < self.batch_size:
                raise InputError(f"batch index {i} out of range for a batch of {self.batch_size}")
            i %= self.batch_size
            idx = slice(i, i + 1)
        elif not isinstance(idx, (slice, Tensor)):
            idx = torch.as_tensor(idx, device=self.weights.device)
        if isinstance(idx, Tensor):
            idx = idx.to(self.weights.device)
        kw = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "n_candidates"}
        return GMMParams(**kw, n_candidates=1)

    def to(self, *args, **kwargs) -> GMMParams:
        """``Tensor.to`` on every tensor (floating dtypes change only on floating tensors)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Tensor):
                if v.is_floating_point():
                    v = v.to(*args, **kwargs)
                else:  # keep bool / int dtypes, move device only
                    dev = _device_of_to_args(args, kwargs, v.device)
                    v = v.to(dev)
            out[f.name] = v
        return GMMParams(**out)

    # -- densities ------------------------------------------------------------------------------

    def log_prob_components(self, X) -> Tensor:
        """Weighted component log-densities ``log pi_k + log N(x_n; mu_k, S_k)``.

        Parameters
        ----------
        X : array-like, shape (B, N, D) or (N, D)
            A 2-D input is evaluated under every mixture of the batch.

        Returns
        -------
        Tensor, shape (B, N, K)
            ``-inf`` for inactive components.
        """
        X = self._points(X)
        L, _ = _safe_cholesky(_masked_cov(self.covariances, self.active))
        diff = X[:, None, :, :] - self.means[:, :, None, :]  # (B, K, N, D)
        lp = _gauss_logpdf(diff, L)  # (B, K, N)
        logw = torch.where(self.active, torch.log(self.weights.clamp_min(0)), -math.inf)
        return (lp + logw[..., None]).transpose(1, 2)

    def log_prob(self, X) -> Tensor:
        """Log-density of the mixture, ``log sum_k pi_k N(x; mu_k, S_k)``.

        Parameters
        ----------
        X : array-like, shape (B, N, D) or (N, D)
            A 2-D input is evaluated under every mixture of the batch.

        Returns
        -------
        Tensor, shape (B, N)
            Computed with log-sum-exp (maximum subtracted), in log of inverse data volume.
        """
        return torch.logsumexp(self.log_prob_components(X), dim=-1)

    def predict_proba(self, X) -> Tensor:
        """Posterior responsibilities ``p(k | x_n)``, shape (B, N, K) (0 for inactive components)."""
        return torch.softmax(self.log_prob_components(X), dim=-1)

    def _points(self, X) -> Tensor:
        X = torch.as_tensor(X, dtype=self.means.dtype, device=self.means.device)
        if X.dim() == 2:
            X = X.unsqueeze(0).expand(self.batch_size, -1, -1)
        if X.dim() != 3 or X.shape[-1] != self.dim:
            raise InputError(f"expected points of shape (B, N, {self.dim}) or (N, {self.dim}), got {tuple(X.shape)}")
        if X.shape[0] not in (1, self.batch_size):
            raise InputError(f"points have batch size {X.shape[0]}, the mixtures {self.batch_size}")
        if not bool(torch.isfinite(X).all()):
            raise NonFiniteInputError("points hold NaN or inf; remove or impute them")
        return X.expand(self.batch_size, -1, -1)


def _device_of_to_args(args, kwargs, default):
    if "device" in kwargs:
        return kwargs["device"]
    for a in args:
        if isinstance(a, (str, torch.device)):
            return a
        if isinstance(a, Tensor):
            return a.device
    return default


# --------------------------------------------------------------------------------------------------
# Numerical kernels
# --------------------------------------------------------------------------------------------------


def _masked_cov(cov: Tensor, active: Tensor) -> Tensor:
    """Replace the covariances of inactive components by the identity (always factorisable)."""
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    return torch.where(active[..., None, None], cov, eye)


def _safe_cholesky(cov: Tensor, jitter_scale: float = 1e-12, max_tries: int = 20) -> tuple[Tensor, Tensor]:
    """Cholesky factor of a batch of SPD matrices; adds growing jitter to the failures.

    Returns ``(L, jittered)`` with ``jittered`` a bool mask of the matrices that needed it. Never
    returns NaN for finite input: the last resort is a diagonal matrix.
    """
    L, info = torch.linalg.cholesky_ex(cov)
    bad = info > 0
    if not bool(bad.any()):
        return L, bad
    jittered = bad.clone()
    D = cov.shape[-1]
    eye = torch.eye(D, dtype=cov.dtype, device=cov.device)
    diag = torch.diagonal(cov, dim1=-2, dim2=-1)
    # jitter relative to the matrix' own scale, so units do not matter
    scale = diag.abs().mean(-1).clamp_min(torch.finfo(cov.dtype).tiny)[..., None, None]
    jitter = jitter_scale
    for _ in range(max_tries):
        Lj, infoj = torch.linalg.cholesky_ex(cov + (jitter * scale) * eye)
        L = torch.where(bad[..., None, None], Lj, L)
        bad = bad & (infoj > 0)
        if not bool(bad.any()):
            return L, jittered
        jitter *= 10.0
    # last resort: the positive part of the diagonal
    dd = diag.abs().clamp_min(torch.finfo(cov.dtype).tiny) + scale[..., 0]
    Ld = torch.diag_embed(dd.sqrt())
    return torch.where(bad[..., None, None], Ld, L), jittered


def _gauss_logpdf(diff: Tensor, L: Tensor) -> Tensor:
    """``log N(diff; 0, L L^T)`` for diff (..., N, D) and L (..., D, D) -> (..., N)."""
    D = diff.shape[-1]
    Linv = _tri_inverse(L)
    # z_n = L^-1 diff_n as one GEMM (a triangular solve with N right-hand sides is far slower)
    maha = (diff @ Linv.mT).square().sum(-1)
    half_logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
    return -0.5 * maha - half_logdet[..., None] - 0.5 * D * _LOG_2PI


# --------------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------------


def _as_data(X, sample_weight, dtype, device) -> tuple[Tensor, Tensor, bool]:
    if isinstance(X, Tensor):
        dev = X.device if device is None else torch.device(device)
        dt = dtype if dtype is not None else (X.dtype if X.is_floating_point() else torch.float64)
        X = X.detach().to(device=dev, dtype=dt)
    else:
        try:
            arr = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise InputError(f"X must be a numeric (N, D) or (B, N, D) array: {e}") from e
        X = torch.as_tensor(arr, device=device).to(dtype if dtype is not None else torch.float64)
    if not X.is_floating_point():
        raise InputError(f"dtype must be a floating dtype, got {X.dtype}")
    batched = X.dim() == 3
    if X.dim() == 2:
        X = X.unsqueeze(0)
    if X.dim() != 3:
        raise InputError(f"X must have shape (N, D) or (B, N, D), got {tuple(X.shape)}")
    B, N, D = X.shape
    if B == 0 or N == 0 or D == 0:
        raise TooFewPointsError(f"X is empty (shape {tuple(X.shape)})")
    if not bool(torch.isfinite(X).all()):
        raise NonFiniteInputError("X holds NaN or inf; remove or impute those samples (or give them weight 0 "
                                  "after replacing them by any finite value)")
    if sample_weight is None:
        w = torch.ones(B, N, dtype=X.dtype, device=X.device)
    else:
        w = torch.as_tensor(sample_weight, dtype=X.dtype, device=X.device)
        if w.dim() == 1:
            w = w.unsqueeze(0)
        if w.dim() != 2 or w.shape[-1] != N or w.shape[0] not in (1, B):
            raise InputError(f"sample_weight must have shape ({N},) or ({B}, {N}), got {tuple(w.shape)}")
        if not bool(torch.isfinite(w).all()):
            raise NonFiniteInputError("sample_weight holds NaN or inf")
        if bool((w < 0).any()):
            raise InputError("sample_weight must be nonnegative")
        w = w.expand(B, N).contiguous()
    return X, w, batched


def _standardise(X: Tensor, w: Tensor, reference: Tensor | None = None
                 ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Weighted standardisation into the working coordinates of EM.

    Returns ``(Xs, loc, scale, constant, reg_scale)`` with ``X = loc + scale * Xs``; in the working
    coordinates the regulariser is ``reg_covar * reg_scale * I`` (``reg_scale`` shape (B,)).

    * ``reference`` None: per-dimension weighted standard deviation; a constant dimension gets the
      mean variance of the non-constant ones as its scale; ``reg_scale = 1``.
    * ``reference`` (B, D) given: ``scale_d = sqrt(c * reference_d)`` with the one number
      ``c = mean_d(var_d / reference_d)`` per data set (so the working data has mean variance 1),
      and ``reg_scale = 1 / c``: the regulariser is ``reg_covar * diag(reference)`` in data units.
      The working coordinates are then an isotropic rescaling of the data wherever the reference
      is, so distances in them (Lloyd init, the acceleration's step length) respect rotations.

    Constant dimensions have standardised values exactly 0.
    """
    W = w.sum(-1)
    loc = (w[..., None] * X).sum(1) / W[:, None]  # (B, D)
    var = (w[..., None] * (X - loc[:, None]).square()).sum(1) / W[:, None]
    # "constant" = spread at rounding level of the dimension's own magnitude
    amax = torch.where(w[..., None] > 0, X.abs(), 0).amax(1)
    constant = var <= (64.0 * torch.finfo(X.dtype).eps * amax).square()
    if reference is None:
        nonconst = (~constant).to(X.dtype)
        fill = (var * nonconst).sum(-1) / nonconst.sum(-1).clamp_min(1.0)
        var = torch.where(constant, fill[:, None], var)
        reg_scale = torch.ones_like(W)
    else:
        c = (torch.where(constant, 0.0, var) / reference).mean(-1)
        c = torch.where(c > 0, c, 1.0)
        var = c[:, None] * reference
        reg_scale = 1.0 / c
    scale = var.sqrt()
    Xs = (X - loc[:, None]) / scale[:, None]
    Xs = torch.where(constant[:, None, :], 0.0, Xs)  # exactly 0, not rounding noise
    return Xs, loc, scale, constant, reg_scale


def _count_distinct(X: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
    """Distinct nonzero-weight rows and distinct first-coordinate values per batch element."""
    B, N, D = X.shape
    bidx = torch.arange(B, device=X.device, dtype=X.dtype)[:, None].expand(B, N)
    keep = w > 0
    rows = torch.cat([bidx[..., None], X], dim=-1)[keep]  # (M, 1 + D)
    u_rows = torch.unique(rows, dim=0)
    u_first = torch.unique(rows[:, :2], dim=0)
    n_rows = torch.bincount(u_rows[:, 0].long(), minlength=B)
    n_first = torch.bincount(u_first[:, 0].long(), minlength=B)
    return n_rows, n_first


# --------------------------------------------------------------------------------------------------
# EM
# --------------------------------------------------------------------------------------------------


class _EM:
    """EM in standardised coordinates, components laid out (B, G, K) and flattened to C = G * K.

    ``B`` data sets, ``G`` independent mixtures per data set (candidate K and inits), ``K`` padded
    components. The loop is dispatch-bound (tiny tensors), so it is written as few large ops:

    * features ``F = [1, x, x_i x_j (i <= j)]`` (B, N, P): the E-step is ONE GEMM ``F @ coef``
      giving ``log pi_k + log N(x_n; mu_k, S_k)`` for all components (the Gaussian exponent is a
      quadratic form, linear in F), and the M-step is ONE GEMM ``resp^T @ (w F)`` giving the
      counts, first and second moments of all components;
    * the parameters of all components are packed in one tensor ``theta`` (B, C, 1 + D + D^2) =
      ``[weight, mean, vec(cov)]``, so freezing converged mixtures is one ``where``.
    """

    def __init__(self, Xs: Tensor, w: Tensor, active: Tensor, reg: Tensor):
        B, N, D = Xs.shape
        self.B, self.N, self.D = B, N, D
        self.G, self.K = active.shape[1:]
        self.C = self.G * self.K
        self.w = w
        self.W = w.sum(-1)
        self.active = active.reshape(B, self.C)
        dev, dt = Xs.device, Xs.dtype
        iu, ju = torch.triu_indices(D, D, device=dev)
        self.F = torch.cat([torch.ones(B, N, 1, dtype=dt, device=dev), Xs, Xs[..., iu] * Xs[..., ju]], dim=-1)
        self.Fw = self.F * w[..., None]
        # position of entry (i, j) of a symmetric matrix in the packed upper triangle
        tri = torch.empty(D, D, dtype=torch.long, device=dev)
        tri[iu, ju] = torch.arange(iu.numel(), device=dev)
        tri[ju, iu] = tri[iu, ju]
        self.tri_to_full = tri.reshape(-1)
        self.full_to_tri = iu * D + ju
        # x^T P x = sum_{i <= j} c_ij P_ij x_i x_j with c = 1 on the diagonal, 2 off it; times -1/2
        self.quad_coef = torch.where(iu == ju, -0.5, -1.0).to(dt)
        self.eye = torch.eye(D, dtype=dt, device=dev)
        self.reg_eye = reg[:, None, None] * self.eye  # (B, D, D); reg (B,) in working units
        self.reg_flat = self.reg_eye.reshape(B, 1, D * D)
        self.const = -0.5 * D * _LOG_2PI
        # log-weight of inactive components: finite (no inf in the GEMM) and far below any density
        self.neg = torch.finfo(dt).min / 8
        self.floor = math.log(torch.finfo(dt).tiny) / 3  # -236 in float64, -29 in float32
        # below this effective count a component keeps its previous mean and covariance
        self.nk_min = (1e-10 * self.W)[:, None]

    def pack(self, weights: Tensor, means: Tensor, cov: Tensor) -> Tensor:
        B, C, D = self.B, self.C, self.D
        return torch.cat([weights[..., None], means, cov.reshape(B, C, D * D)], dim=-1)

    def unpack(self, theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        B, C, D = self.B, self.C, self.D
        return theta[..., 0], theta[..., 1:1 + D], theta[..., 1 + D:].reshape(B, C, D, D)

    def m_step(self, resp: Tensor, theta_prev: Tensor) -> Tensor:
        """resp (B, N, C) responsibilities (unweighted, 0 for inactive) -> theta (B, C, 1 + D + D^2)."""
        B, C, D = self.B, self.C, self.D
        S = resp.mT @ self.Fw  # (B, C, P): [N_k, sum r x, sum r x_i x_j]
        Nk = S[..., 0]
        dead = (Nk <= self.nk_min) | ~self.active
        mom = S[..., 1:] / torch.where(dead, 1.0, Nk)[..., None]
        means = mom[..., :D]
        second = mom[..., D:][..., self.tri_to_full]  # (B, C, D * D), exactly symmetric
        cov = second - (means[..., :, None] * means[..., None, :]).reshape(B, C, D * D) + self.reg_flat
        mc = torch.where(dead[..., None], theta_prev[..., 1:], torch.cat([means, cov], dim=-1))
        weights = torch.where(self.active, torch.maximum(Nk, self.nk_min), 0.0).reshape(B, self.G, self.K)
        weights = (weights / weights.sum(-1, keepdim=True)).reshape(B, C, 1)
        return torch.cat([weights, mc], dim=-1)

    def coefficients(self, theta: Tensor) -> Tensor:
        """theta -> coef (B, C, P) with ``F @ coef^T = log pi_k + log N(x; mu_k, S_k)``."""
        B, C, D = self.B, self.C, self.D
        weights, means, cov = self.unpack(theta)
        L, _ = _safe_cholesky(cov)
        Linv = _tri_inverse(L)
        P = Linv.mT @ Linv  # precision
        Pm = (P @ means[..., None]).squeeze(-1)  # (B, C, D)
        logw = torch.where(self.active, torch.log(weights), self.neg)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # 1/2 log|S|
        c0 = logw - logdet + self.const - 0.5 * (means * Pm).sum(-1)
        c2 = P.reshape(B, C, D * D)[..., self.full_to_tri] * self.quad_coef
        return torch.cat([c0[..., None], Pm, c2], dim=-1)

    def e_step(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """-> responsibilities (B, N, C) and weighted log-likelihood (B, G)."""
        B, N, C = self.B, self.N, self.C
        a = (self.F @ self.coefficients(theta).mT).reshape(B, N, self.G, self.K)
        m = a.amax(-1, keepdim=True)  # log-sum-exp with the maximum subtracted
        # floored far above underflow: exp and the GEMMs on (sub)normal-range values are ~100x
        # slower, and a responsibility of 1e-103 instead of 0 changes nothing (s >= 1)
        e = (a - m).clamp_min_(self.floor).exp_()
        s = e.sum(-1, keepdim=True)
        resp = e.div_(s).reshape(B, N, C)
        lse = (m + torch.log(s)).reshape(B, N, self.G)
        ll = (self.w[:, None, :] @ lse).squeeze(1)  # (B, G); weight 0 rows count 0 (lse is finite)
        return resp, ll

    def subset(self, idx: Tensor) -> _EM:
        """The same EM restricted to the mixtures ``idx`` (B, G') of every data set."""
        new = copy.copy(self)
        new.G = idx.shape[1]
        new.C = new.G * self.K
        new.active = _take_groups(self.active.reshape(self.B, self.G, self.K), idx).reshape(self.B, new.C)
        return new

    def _group_sum(self, v: Tensor) -> Tensor:
        """(B, C, P) -> (B, G): sum over the components and parameters of every mixture."""
        return v.reshape(self.B, self.G, -1).sum(-1)

    def _per_component(self, m: Tensor) -> Tensor:
        """(B, G) -> (B, C, 1), for ``where`` on theta."""
        return m[..., None].expand(self.B, self.G, self.K).reshape(self.B, self.C, 1)

    def extrapolate(self, th0: Tensor, th1: Tensor, th2: Tensor) -> tuple[Tensor, Tensor]:
        """SQUAREM (scheme S3) point from three successive EM iterates, per mixture.

        ``theta' = th0 - 2 a r + a^2 v`` with ``r = th1 - th0``, ``v = th2 - 2 th1 + th0`` and
        ``a = -|r| / |v|`` clamped to ``[-_SQUAREM_MAX_STEP, -1]`` (``a = -1`` gives ``th2``).
        Returns ``(theta', valid)``: ``valid`` (B, G) is False where theta' is not a mixture
        (nonpositive weight, covariance not positive definite, not finite); there theta' is th2.
        """
        r = th1 - th0
        v = th2 - th1 - r
        nr, nv = self._group_sum(r.square()), self._group_sum(v.square())
        alpha = -(nr / nv.clamp_min(torch.finfo(r.dtype).tiny)).sqrt()
        alpha = alpha.nan_to_num(-1.0).clamp(-_SQUAREM_MAX_STEP, -1.0)
        a = self._per_component(alpha)
        thx = th0 - (2.0 * a) * r + (a * a) * v
        weights, _, cov = self.unpack(thx)
        _, info = torch.linalg.cholesky_ex(_masked_cov(cov, self.active))
        bad = (info > 0) | (self.active & ~(weights > 0)) | ~torch.isfinite(thx).all(-1)
        valid = ~bad.reshape(self.B, self.G, self.K).any(-1)
        return torch.where(self._per_component(valid), thx, th2), valid

    def run(self, theta: Tensor, max_iter: int, tol: float, state=None, accelerate: bool = True):
        """Up to ``max_iter`` EM iterations; ``state`` (done, converged, n_iter, prev) continues a run.

        With ``accelerate``, iterations go in SQUAREM cycles of three M-steps (two EM steps, an
        extrapolation along them, one stabilising EM step from the extrapolated point), with a
        monotonicity safeguard per mixture: if the extrapolated point has a lower log-likelihood
        than the first EM step (or is no valid mixture), the cycle ends at the second EM step
        instead. Convergence is always judged between an iterate and its EM image: a mixture is
        done once one EM step changes its per-sample log-likelihood by less than ``tol``; it then
        keeps that EM image, as plain EM does. Fewer than three iterations left: plain EM steps.

        Returns ``(theta, ll, state)`` with ``ll`` (B, G) the log-likelihood at the final theta.
        """
        B, G = self.B, self.G
        dev = theta.device
        if state is None:
            done = torch.zeros(B, G, dtype=torch.bool, device=dev)
            state = (done, torch.zeros_like(done), torch.zeros(B, G, dtype=torch.long, device=dev),
                     torch.full((B, G), -math.inf, dtype=theta.dtype, device=dev))
        done, converged, n_iter, prev = (v.clone() for v in state)
        Winv = 1.0 / self.W[:, None]
        it = 0
        while it < max_iter:
            live = ~done
            if accelerate and max_iter - it >= 3:
                resp, ll = self.e_step(theta)
                m0 = ll * Winv
                c0 = (m0 - prev).abs() < tol
                th1 = self.m_step(resp, theta)
                resp, ll = self.e_step(th1)
                m1 = ll * Winv
                c1 = ~c0 & ((m1 - m0).abs() < tol)
                th2 = self.m_step(resp, th1)
                thx, _ = self.extrapolate(theta, th1, th2)
                resp, ll = self.e_step(thx)
                mx = ll * Winv
                th3 = self.m_step(resp, thx)
                ok = mx >= m1  # also where thx is th2 (invalid extrapolation): then a plain step
                go = ~c0 & ~c1
                nxt = torch.where(self._per_component(ok), th3, th2)
                nxt = torch.where(self._per_component(c1), th2, nxt)
                nxt = torch.where(self._per_component(c0), th1, nxt)
                theta = torch.where(self._per_component(live), nxt, theta)
                new_prev = torch.where(c0, m0, torch.where(c1 | ~ok, m1, mx))
                prev = torch.where(live, new_prev, prev)
                step = torch.where(c0, 1, torch.where(go, 3, 2))
                n_iter += live * step
                conv_now = c0 | c1
                it += 3
            else:
                resp, ll = self.e_step(theta)
                mean_ll = ll * Winv
                conv_now = (mean_ll - prev).abs() < tol
                prev = torch.where(live, mean_ll, prev)
                theta_new = self.m_step(resp, theta)
                # mixtures that converged earlier keep their parameters: batching does not change results
                theta = torch.where(self._per_component(live), theta_new, theta)
                n_iter += live
                it += 1
            converged |= live & conv_now
            done |= conv_now
            if bool(done.all()):  # the one host sync per step / cycle
                break
        _, ll = self.e_step(theta)
        return theta, ll, (done, converged, n_iter, prev)


def _take_groups(v: Tensor, idx: Tensor) -> Tensor:
    """``v[b, idx[b, j]]`` for v (B, G, ...) and idx (B, G') -> (B, G', ...)."""
    ix = idx.reshape(*idx.shape, *([1] * (v.dim() - 2)))
    return torch.take_along_dim(v, ix, dim=1)


def _tri_inverse(L: Tensor) -> Tensor:
    """Inverse of a batch of lower-triangular matrices (small D: one triangular solve with I)."""
    eye = torch.eye(L.shape[-1], dtype=L.dtype, device=L.device).expand_as(L)
    return torch.linalg.solve_triangular(L, eye, upper=False)


def _time_bin_resp(Xs: Tensor, w: Tensor, k_eff: Tensor, K: int) -> Tensor:
    """Hard responsibilities (B, N, G, K) from K_bg equal-weight bins of the first coordinate.

    ``k_eff`` (B, G) component counts. Bin edges are weighted quantiles; ties in the first
    coordinate always share a bin, so a weight of 2 and a duplicated sample give the same bins.
    """
    B, N, _ = Xs.shape
    t = Xs[..., 0]
    order = torch.argsort(t, dim=-1, stable=True)
    ts = torch.gather(t, 1, order)
    c = torch.cumsum(torch.gather(w, 1, order), dim=-1).contiguous()
    W = c[:, -1:, None]  # (B, 1, 1)
    j = torch.arange(1, max(K, 2), device=Xs.device, dtype=Xs.dtype)  # (K-1,)
    kf = k_eff.to(Xs.dtype)[..., None]  # (B, G, 1)
    target = j * W / kf * (1.0 - 1e-12)  # (B, G, K-1); shrunk so cumsum rounding skips no sample
    G = k_eff.shape[1]
    idx = torch.searchsorted(c, target.reshape(B, -1).contiguous()).clamp_max(N - 1)
    q = torch.gather(ts, 1, idx).reshape(B, G, -1)
    q = torch.where(j < kf, q, math.inf)
    bins = (t[:, :, None, None] > q[:, None]).sum(-1)  # (B, N, G) in [0, K_bg)
    return (bins[..., None] == torch.arange(K, device=Xs.device)).to(Xs.dtype)


def _kmeanspp_resp(Xs: Tensor, w: Tensor, k_eff: Tensor, K: int, generator: torch.Generator,
                   n_lloyd: int = 10) -> Tensor:
    """Hard responsibilities (B, N, G, K) from weighted k-means++ seeding plus Lloyd iterations."""
    B, N, D = Xs.shape
    G = k_eff.shape[1]
    dev, dt = Xs.device, Xs.dtype
    kact = torch.arange(K, device=dev) < k_eff[..., None]  # (B, G, K)
    wg = w[:, None, :].expand(B, G, N).reshape(B * G, N)
    centers = torch.zeros(B, G, K, D, dtype=dt, device=dev)
    d2 = torch.full((B * G, N), math.inf, dtype=dt, device=dev)
    rows = torch.arange(B, device=dev)[:, None].expand(B, G).reshape(-1)
    for k in range(K):  # seeding is sequential by nature; K is small
        p = wg if k == 0 else wg * d2
        p = torch.where(p.sum(-1, keepdim=True) > 0, p, wg)  # all points already chosen: any will do
        idx = torch.multinomial(p, 1, generator=generator).squeeze(-1)  # (B * G,)
        c = Xs[rows, idx]  # (B * G, D)
        centers[:, :, k] = c.reshape(B, G, D)
        d2 = torch.minimum(d2, (Xs[rows] - c[:, None, :]).square().sum(-1))
    return _lloyd(Xs, w, centers, kact, n_lloyd)


def _lloyd(Xs: Tensor, w: Tensor, centers: Tensor, kact: Tensor, n_lloyd: int) -> Tensor:
    """Hard responsibilities (B, N, G, K) after ``n_lloyd`` weighted Lloyd steps from ``centers``.

    ``centers`` (B, G, K, D), ``kact`` (B, G, K) the centres that take part. Euclidean distances
    in ``Xs``; exact ties share the point; a centre left without weight keeps its place.
    """
    dt = Xs.dtype
    sq = Xs.square().sum(-1)  # (B, N)
    for _ in range(n_lloyd + 1):
        dist = sq[:, :, None, None] - 2 * torch.einsum("bnd,bgkd->bngk", Xs, centers) \
            + centers.square().sum(-1)[:, None]
        dist = torch.where(kact[:, None], dist, math.inf)
        R = (dist == dist.amin(-1, keepdim=True)).to(dt)
        R = R / R.sum(-1, keepdim=True)  # exact ties share the point
        Rw = R * w[:, :, None, None]
        nk = Rw.sum(1)  # (B, G, K)
        newc = torch.einsum("bngk,bnd->bgkd", Rw, Xs) / nk.clamp_min(1e-300)[..., None]
        centers = torch.where((nk > 0)[..., None], newc, centers)
    return R


def _refined_time_bin_resp(Xs: Tensor, w: Tensor, k_eff: Tensor, K: int, n_lloyd: int,
                           time_scale: float = 1.0) -> Tensor:
    """Time bins refined by ``n_lloyd`` Lloyd steps in the working coordinates (B, N, G, K).

    Column 0 is multiplied by ``time_scale`` for the distances. Deterministic; with a reference
    that is isotropic in the spatial dimensions the metric is rotation-invariant there.
    """
    R0 = _time_bin_resp(Xs, w, k_eff, K)
    Xm = torch.cat([Xs[..., :1] * time_scale, Xs[..., 1:]], dim=-1) if time_scale != 1.0 else Xs
    Rw = R0 * w[:, :, None, None]
    nk = Rw.sum(1)  # (B, G, K)
    centers = torch.einsum("bngk,bnd->bgkd", Rw, Xm) / nk.clamp_min(1e-300)[..., None]
    kact = (torch.arange(K, device=Xs.device) < k_eff[..., None]) & (nk > 0)
    return _lloyd(Xm, w, centers, kact, n_lloyd)


def _farthest_point_resp(Xs: Tensor, w: Tensor, k_eff: Tensor, K: int, n_lloyd: int = 0) -> Tensor:
    """Deterministic farthest-point seeding plus ``n_lloyd`` Lloyd steps (B, N, G, K).

    The first centre is the sample nearest the weighted mean, every next one the sample
    with the largest squared distance to its nearest centre (k-means++ with the draw replaced by
    the maximum); Euclidean distances in the working coordinates, samples of weight 0 never
    chosen (ties: the first, so duplicating a sample changes nothing). The centre sequence is
    nested, so it is computed once for the largest ``K``. Rotation-invariant wherever the working
    metric is (see ``reg_reference``).
    """
    B, N, D = Xs.shape
    dev = Xs.device
    G = k_eff.shape[1]
    rows = torch.arange(B, device=dev)
    W = w.sum(-1, keepdim=True)
    mean = (w[..., None] * Xs).sum(1) / W
    d2 = -(Xs - mean[:, None]).square().sum(-1)  # the first pick: nearest the mean
    centers = []
    for _ in range(K):
        idx = torch.where(w > 0, d2, -math.inf).argmax(-1)  # first of equal maxima
        c = Xs[rows, idx]  # (B, D)
        centers.append(c)
        dc = (Xs - c[:, None]).square().sum(-1)
        d2 = dc if len(centers) == 1 else torch.minimum(d2, dc)
    centers = torch.stack(centers, 1)[:, None].expand(B, G, K, D)
    kact = torch.arange(K, device=dev) < k_eff[..., None]
    return _lloyd(Xs, w, centers, kact, n_lloyd)


def _split_time_bin_resp(Xs: Tensor, w: Tensor, k_eff: Tensor, K: int, n_lloyd: int = 0,
                         time_scale: float = 1.0) -> Tensor:
    """``K - 1`` time bins (optionally Lloyd-refined), then the bin with the largest weighted
    residual variance of ``x`` given ``t`` split in two along its principal residual axis.

    Finds mixtures where two components share a time span (demonstrations that part ways), which
    time bins alone never start from. Deterministic; (B, N, G, K) hard responsibilities; a
    candidate ``K = 1`` keeps its single bin.
    """
    B, N, D = Xs.shape
    G = k_eff.shape[1]
    km1 = (k_eff - 1).clamp_min(1)
    R = _refined_time_bin_resp(Xs, w, km1, K, n_lloyd, time_scale) if n_lloyd else _time_bin_resp(Xs, w, km1, K)
    if D < 2:
        return R
    Rw = R * w[:, :, None, None]
    nk = Rw.sum(1)  # (B, G, K)
    mu = torch.einsum("bngk,bnd->bgkd", Rw, Xs) / nk.clamp_min(1e-300)[..., None]
    S = torch.einsum("bngk,bnd,bne->bgkde", Rw, Xs, Xs) / nk.clamp_min(1e-300)[..., None, None] \
        - mu[..., :, None] * mu[..., None, :]
    # residual covariance of x given t (column 0), its leading eigenpair
    stt = S[..., 0, 0].clamp_min(1e-300)
    Sr = S[..., 1:, 1:] - S[..., 1:, :1] * S[..., :1, 1:] / stt[..., None, None]
    eye = torch.eye(D - 1, dtype=Sr.dtype, device=Sr.device)
    Sr = torch.where((nk > 0)[..., None, None] & torch.isfinite(Sr).all(-1).all(-1)[..., None, None], Sr, eye)
    ev, V = torch.linalg.eigh(Sr.double())  # float64 even for float32 data: small, and robust
    ev, V = ev.to(Sr.dtype), V.to(Sr.dtype)
    score = torch.where(nk > 0, nk * ev[..., -1], -math.inf)
    score = torch.where(torch.arange(K, device=Xs.device) < km1[..., None], score, -math.inf)
    j = score.argmax(-1)  # (B, G) the bin to split
    take = lambda v: torch.take_along_dim(v, j.reshape(B, G, *([1] * (v.dim() - 2))), dim=2).squeeze(2)
    v = take(V[..., -1])  # (B, G, D-1)
    m, sxt, st = take(mu), take(S[..., 1:, 0]), take(stt)
    # residual of x given t within the bin, projected on v; sign picks the side
    dt = Xs[:, :, None, :1] - m[:, None, :, :1]  # (B, N, G, 1)
    res = Xs[:, :, None, 1:] - m[:, None, :, 1:] - dt * (sxt / st[..., None])[:, None]
    proj = (res * v[:, None]).sum(-1)  # (B, N, G)
    in_j = (R.argmax(-1) == j[:, None]) & (R.amax(-1) > 0)
    # the lighter side becomes the new component: independent of the eigenvector's sign
    wj = torch.where(in_j, w[:, :, None], 0.0)
    w_pos, w_neg = (wj * (proj > 0)).sum(1), (wj * (proj < 0)).sum(1)  # (B, G)
    side = torch.where((w_pos <= w_neg)[:, None], proj > 0, proj < 0)
    new = in_j & side & (k_eff > 1)[:, None]
    last = (km1[..., None] == torch.arange(K, device=Xs.device)).to(Xs.dtype)  # (B, G, K)
    return torch.where(new[..., None], last[:, None], R)


def _parse_ks(n_components) -> list[int]:
    if isinstance(n_components, (int, np.integer)) and not isinstance(n_components, bool):
        ks = [int(n_components)]
    elif isinstance(n_components, Sequence) or isinstance(n_components, (range, np.ndarray, Tensor)):
        ks = [int(k) for k in (n_components.tolist() if hasattr(n_components, "tolist") else n_components)]
    else:
        raise InputError(f"n_components must be an int or a sequence of ints, got {n_components!r}")
    if not ks or any(k < 1 for k in ks):
        raise InputError(f"n_components must be positive integers, got {ks}")
    return ks


def fit_gmm(
    X,
    n_components: int | Sequence[int] | None,
    sample_weight=None,
    *,
    reg_covar: float = 1e-6,
    max_iter: int = 300,
    tol: float = 1e-4,
    init: Literal["auto", "time_bins", "kmeans++"] | GMMParams = "auto",
    n_init: int = 1,
    random_state: int | None = 0,
    prune_after: int | None = 10,
    reg_reference=None,
    accelerate: bool = True,
    dtype: torch.dtype | None = torch.float64,
    device=None,
    clamp_components: bool = True,
) -> GMMParams:
    """Fit full-covariance Gaussian mixtures by EM, batched over data sets and candidate ``K``.

    Parameters
    ----------
    X : array-like or Tensor, shape (N, D) or (B, N, D)
        Data; column 0 is the one the initialisation bins on (time / phase). Units are free.
    n_components : int or sequence of int
        Component count, or candidates ``Ks``: every data set is then fitted for every candidate
        in one batched EM; the output batch is ``B * len(Ks)``, ordered data set major, candidate
        minor (element ``b * len(Ks) + i`` is data set ``b`` with ``Ks[i]`` components). ``None``
        only with ``init`` given as :class:`GMMParams`.
    sample_weight : array-like, shape (N,) or (B, N), optional
        Nonnegative weights in units of samples (2 = the sample counted twice; 0 = ignored, for
        padding). Default all ones.
    reg_covar : float
        Relative covariance regularisation: ``reg_covar * var_d`` is added to the ``d``-th diagonal
        entry of every covariance (``var_d`` the weighted variance of dimension ``d``; a constant
        dimension uses the mean variance of the others). Scale-equivariant by construction.
    reg_reference : array-like, shape (D,) or (B, D), optional
        Positive per-dimension reference variances in data units: the regulariser becomes
        ``reg_covar * diag(reg_reference)``. EM then works in coordinates scaled by
        ``sqrt(c * reg_reference)`` (``c`` one number per data set), so a reference that is
        isotropic in some dimensions makes the whole fit (initialisation, acceleration, result)
        equivariant to rotations of those dimensions, e.g. ``[var_t, s2, s2, s2]``.
    max_iter : int
        Maximum EM iterations; 0 only evaluates the initialisation.
    tol : float
        Convergence threshold on the change of the per-sample log-likelihood (nats / sample, a
        quantity independent of the data units). The default 1e-4 is 10x stricter than
        scikit-learn's 1e-3.
    init : "auto", "time_bins", "kmeans++" or GMMParams
        ``"auto"`` (default): deterministic; the starts of ``_AUTO_STARTS`` side by side in the
        same batched EM: time bins; ``K - 1`` time bins refined by 3 Lloyd steps, with the bin of
        largest residual variance of ``x`` given ``t`` split along its principal residual axis
        (two components sharing a time span); time bins refined by 3 Lloyd steps with time
        weighted 0.5 (Euclidean distances in the working coordinates); deterministic
        farthest-point seeding (k-means++ with the draw replaced by the farthest sample, starting
        from the sample nearest the mean) refined by 3 Lloyd steps. After ``prune_after``
        iterations only the best start per (data set, candidate) goes on.
        ``"time_bins"``: deterministic; split column 0 into ``K`` bins of equal weight (weighted
        quantiles, ties kept together), hard responsibilities by bin, one M-step.
        ``"kmeans++"``: weighted k-means++ seeding and Lloyd iterations (seeded by
        ``random_state``), hard responsibilities, one M-step.
        A :class:`GMMParams` of batch ``B`` (or 1) warm-starts EM from those parameters and their
        ``active`` mask (``n_components`` must then be ``None`` or equal its padded ``K``).
    n_init : int
        Initialisations per (data set, candidate), all run in the same batched EM; the one with the
        highest final log-likelihood is kept (ties: the first). The first is ``init``, the others
        weighted k-means++ seeds (hard assignment to the nearest seed, no Lloyd refinement: more
        diverse starts). Note that the seeds are drawn for the whole batch at once, so with
        ``n_init > 1`` a batched fit is not bit-equal to separate fits.
    prune_after : int or None
        With several initialisations: all run this many EM iterations, then only the best
        deterministic one and the best of the random ones (by log-likelihood at that point) go
        on. The result is never worse than ``n_init=1``. ``None``: no pruning.
    accelerate : bool
        SQUAREM acceleration (cycles of 3 M-steps: two EM steps, an extrapolation, a stabilising
        EM step; back to the second EM step where the extrapolation lowers the likelihood).
        ``False``: plain EM. Convergence is judged on plain EM steps either way.
    random_state : int or None
        Seed of the k-means++ initialisations (a private ``torch.Generator``; results are
        reproducible for a fixed seed). ``None`` draws a fresh seed.
    dtype : torch.dtype or None
        Computation dtype, float64 by default; ``None`` keeps a floating input's dtype.
    device : torch.device, optional
        Default: the device of a tensor input, else the CPU.
    clamp_components : bool
        A data set supports at most ``min(#distinct column-0 values, #distinct rows // (D + 1))``
        components (at least 1). If a candidate asks for more, it is clamped with a warning
        (``True``, default) or :class:`~tlfsd_torch.errors.InputError` is raised (``False``).

    Returns
    -------
    GMMParams
        Batch ``B * len(Ks)`` (``B = 1`` for a 2-D ``X``), ``K = max(Ks)`` padded components,
        ``n_candidates = len(Ks)``.

    Raises
    ------
    NonFiniteInputError
        NaN or inf in ``X`` or ``sample_weight``.
    TooFewPointsError
        A data set with fewer than two distinct nonzero-weight samples.
    InputError
        Bad shapes, negative weights, bad hyper-parameters.

    Notes
    -----
    EM runs in standardised coordinates with log-domain responsibilities (log-sum-exp with the
    maximum subtracted) and Cholesky log-densities (jitter added if a factorisation fails). A
    component whose effective count drops below ``1e-10 * N`` keeps its previous mean and
    covariance (its weight is floored there), so empty components never produce NaN. Batch
    elements that converge are frozen, so a batched fit equals separate fits.
    """
    if not (reg_covar >= 0 and math.isfinite(reg_covar)):
        raise InputError(f"reg_covar must be a finite nonnegative number, got {reg_covar}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise InputError(f"max_iter must be a nonnegative integer, got {max_iter}")
    if not tol >= 0:
        raise InputError(f"tol must be nonnegative, got {tol}")
    X, w, _ = _as_data(X, sample_weight, dtype, device)
    B, N, D = X.shape
    if bool((w.sum(-1) <= 0).any()):
        raise TooFewPointsError("a data set has all sample weights zero")
    ref = None
    if reg_reference is not None:
        ref = torch.as_tensor(reg_reference, dtype=X.dtype, device=X.device)
        if ref.dim() == 1:
            ref = ref.unsqueeze(0)
        if ref.dim() != 2 or ref.shape[-1] != D or ref.shape[0] not in (1, B):
            raise InputError(f"reg_reference must have shape ({D},) or ({B}, {D}), got {tuple(ref.shape)}")
        if not bool((torch.isfinite(ref) & (ref > 0)).all()):
            raise InputError("reg_reference must be finite and positive")
        ref = ref.expand(B, D)
    n_rows, n_first = _count_distinct(X, w)
    if bool((n_rows < 2).any()):
        raise TooFewPointsError("each data set needs at least 2 distinct samples of nonzero weight; got "
                                f"{n_rows.tolist()}")
    Xs, loc, scale, _, reg_scale = _standardise(X, w, ref)
    reg = reg_covar * reg_scale  # (B,), in working units
    sc = scale[:, None, :]
    outer = sc[..., :, None] * sc[..., None, :]  # (B, 1, D, D)

    n_det, n_rand = 1, 0  # deterministic initialisations first, then random ones
    if isinstance(init, GMMParams):
        if init.batch_size not in (1, B) or init.dim != D:
            raise InputError(f"init has batch {init.batch_size} and dimension {init.dim}; the data "
                             f"{B} and {D}")
        K = init.max_components
        if n_components is not None and _parse_ks(n_components) != [K]:
            raise InputError("with init given as GMMParams, n_components must be None (its K is used)")
        ini = init.to(device=X.device, dtype=X.dtype)
        expand = lambda v: v.expand(B, *v.shape[1:])
        n_cand = 1
        active = expand(ini.active)[:, None, :].clone()  # (B, 1, K)
        em = _EM(Xs, w, active, reg)
        means = (expand(ini.means) - loc[:, None, :]) / sc
        cov = _masked_cov(expand(ini.covariances) / outer, em.active)
        weights = torch.where(em.active, expand(ini.weights), 0.0)
        weights = weights / weights.sum(-1, keepdim=True)
        theta = em.pack(weights, means, cov)
    elif init in ("auto", "time_bins", "kmeans++"):
        if n_components is None:
            raise InputError("n_components is required unless init is a GMMParams")
        if int(n_init) != n_init or n_init < 1:
            raise InputError(f"n_init must be a positive integer, got {n_init}")
        n_init = int(n_init)
        ks = _parse_ks(n_components)
        n_cand, K = len(ks), max(ks)
        k_req = torch.tensor(ks, device=X.device)[None, :].expand(B, n_cand)
        k_sup = torch.minimum(n_first, n_rows // (D + 1)).clamp_min(1)
        if bool((k_req > k_sup[:, None]).any()):
            msg = (f"n_components {ks} exceeds what the data supports (at most {k_sup.tolist()} per data set: "
                   f"min(distinct column-0 values, distinct samples // (D + 1)))")
            if not clamp_components:
                raise InputError(msg + "; ask for fewer components")
            warnings.warn(msg + "; clamped", UserWarning, stacklevel=2)
        k_eff = torch.minimum(k_req, k_sup[:, None])  # (B, n_cand)
        parts = []
        if init == "auto":
            for n_lloyd, t_scale in _AUTO_STARTS:
                if t_scale == "farthest":
                    parts.append(_farthest_point_resp(Xs, w, k_eff, K, n_lloyd))
                elif t_scale < 0:
                    parts.append(_split_time_bin_resp(Xs, w, k_eff, K, n_lloyd, -t_scale))
                else:
                    parts.append(_time_bin_resp(Xs, w, k_eff, K) if n_lloyd == 0 else
                                 _refined_time_bin_resp(Xs, w, k_eff, K, n_lloyd, t_scale))
        elif init == "time_bins":
            parts.append(_time_bin_resp(Xs, w, k_eff, K))
        n_det = max(len(parts), 1)
        n_kpp = n_init - 1 if parts else n_init
        n_rand = n_kpp - (0 if parts else 1)
        if n_kpp:
            gen = torch.Generator(device=X.device)
            gen.manual_seed(int(random_state) if random_state is not None else int(torch.seed()))
            n_lloyd = _KPP_LLOYD if init == "kmeans++" else _KPP_LLOYD_EXTRA
            parts.append(_kmeanspp_resp(Xs, w, k_eff.repeat(1, n_kpp), K, gen, n_lloyd=n_lloyd))
        n_all = n_det + n_rand
        k_all = k_eff.repeat(1, n_all)  # groups g = init * n_cand + candidate
        active = torch.arange(K, device=X.device) < k_all[..., None]  # (B, G, K)
        em = _EM(Xs, w, active, reg)
        # fallback for empty bins (and placeholder for padding): the global standardised Gaussian
        gcov = (Xs * w[..., None]).mT @ Xs / em.W[:, None, None] + em.reg_eye
        gcov = gcov[:, None].expand(B, em.C, D, D)
        gmean = torch.zeros(B, em.C, D, dtype=X.dtype, device=X.device)
        R = torch.cat(parts, dim=2).reshape(B, N, em.C)
        R = torch.where(em.active[:, None, :], R, 0.0)
        theta = em.m_step(R, em.pack(gmean[..., 0], gmean, gcov))
    else:
        raise InputError(f"init must be 'auto', 'time_bins', 'kmeans++' or a GMMParams, got {init!r}")

    max_iter = int(max_iter)
    P = theta.shape[-1]
    cand = torch.arange(n_cand, device=X.device).expand(B, n_cand)

    def keep_groups(em, theta, state, idx):  # idx (B, G'): the mixtures that go on
        theta = _take_groups(theta.reshape(B, em.G, K, P), idx).reshape(B, idx.shape[1] * K, P)
        return em.subset(idx), theta, tuple(_take_groups(v, idx) for v in state)

    def best_of(ll, lo, n):  # (B, n_cand) group index of the best of initialisations lo..lo+n-1
        best = lo + ll.reshape(B, -1, n_cand)[:, lo:lo + n].argmax(1)  # first on ties
        return best * n_cand + cand

    state = None
    if (n_det > 1 or n_rand > 1) and prune_after is not None and prune_after < max_iter:
        # all initialisations run prune_after iterations; then the best deterministic one and the
        # best of the random ones go on, so random initialisations never do worse than none
        theta, ll, state = em.run(theta, int(prune_after), tol, accelerate=accelerate)
        idx = [best_of(ll, 0, n_det)] + ([best_of(ll, n_det, n_rand)] if n_rand else [])
        em, theta, state = keep_groups(em, theta, state, torch.cat(idx, dim=1))
        n_det, n_rand = 1, min(n_rand, 1)
        max_iter -= int(prune_after)
    theta, ll, state = em.run(theta, max_iter, tol, state, accelerate=accelerate)
    if n_det + n_rand > 1:  # keep the best initialisation of every (data set, candidate)
        best = best_of(ll, 0, n_det + n_rand)
        em, theta, state = keep_groups(em, theta, state, best)
        ll = _take_groups(ll, best)
    _, converged, n_iter, _ = state
    weights, means, cov = em.unpack(theta)
    active = em.active

    # back to data units, x = loc + scale * xs; batch (B * n_cand) data set major
    Bo = B * n_cand
    means = (loc[:, None, :] + sc * means).reshape(Bo, K, D)
    cov = (cov * outer).reshape(Bo, K, D, D)
    ll = (ll - em.W[:, None] * torch.log(scale).sum(-1)[:, None]).reshape(Bo)
    return GMMParams(weights=weights.reshape(Bo, K), means=means, covariances=cov,
                     active=active.reshape(Bo, K), log_likelihood=ll, n_iter=n_iter.reshape(Bo),
                     converged=converged.reshape(Bo), n_samples=em.W.repeat_interleave(n_cand),
                     n_candidates=n_cand)


def select_n_components(
    params: GMMParams,
    criterion: Literal["bic", "aic"] = "bic",
    n_candidates: int | None = None,
) -> GMMParams:
    """Pick the best candidate ``K`` of every original data set.

    Parameters
    ----------
    params : GMMParams
        Output of :func:`fit_gmm` with a sequence of candidates (batch ``B * n_candidates``,
        data set major).
    criterion : "bic" or "aic"
        Lower is better; ties go to the earlier candidate.
    n_candidates : int, optional
        Default ``params.n_candidates``.

    Returns
    -------
    GMMParams
        Batch ``B``, still padded to the largest candidate (see ``active``).
    """
    nc = params.n_candidates if n_candidates is None else int(n_candidates)
    if nc < 1 or params.batch_size % nc:
        raise InputError(f"batch {params.batch_size} is not a multiple of n_candidates={nc}")
    if criterion == "bic":
        score = params.bic()
    elif criterion == "aic":
        score = params.aic()
    else:
        raise InputError(f"criterion must be 'bic' or 'aic', got {criterion!r}")
    score = torch.nan_to_num(score, nan=math.inf).reshape(-1, nc)
    best = torch.argmin(score, dim=-1)
    idx = torch.arange(score.shape[0], device=best.device) * nc + best
    return params.select(idx)


# --------------------------------------------------------------------------------------------------
# Module wrapper
# --------------------------------------------------------------------------------------------------

_BUFFERS = ("weights", "means", "covariances", "active", "log_likelihood", "n_iter", "converged", "n_samples")


class GMM(torch.nn.Module):
    """Stateful wrapper around :func:`fit_gmm` with the fitted parameters as buffers.

    Parameters
    ----------
    n_components : int, sequence of int, or "bic" / "aic"
        A fixed ``K``; candidates to choose from by BIC; or "bic"/"aic" over ``k_range``.
    reg_covar, max_iter, tol
        See :func:`fit_gmm`.
    k_range : (int, int)
        Inclusive range of candidate ``K`` for ``"bic"`` / ``"aic"``.
    dtype : torch.dtype
        Dtype of the buffers, float64 by default.
    device : torch.device, optional

    Notes
    -----
    After fitting a 2-D ``X`` (N, D) the buffers are unbatched and trimmed to the selected
    components: ``weights`` (K,), ``means`` (K, D), ``covariances`` (K, D, D). After a 3-D ``X``
    they are batched (B, K_max, ...) with padding marked by ``active``. ``state_dict`` round-trips.
    """

    def __init__(
        self,
        n_components: int | Sequence[int] | Literal["bic", "aic"] = "bic",
        reg_covar: float = 1e-6,
        max_iter: int = 300,
        tol: float = 1e-4,
        k_range: tuple[int, int] = (1, 8),
        dtype: torch.dtype = torch.float64,
        device=None,
    ):
        super().__init__()
        if isinstance(n_components, str):
            if n_components not in ("bic", "aic"):
                raise InputError(f"n_components must be an int, a sequence or 'bic'/'aic', got {n_components!r}")
            lo, hi = int(k_range[0]), int(k_range[1])
            if not 1 <= lo <= hi:
                raise InputError(f"k_range must satisfy 1 <= lo <= hi, got {k_range}")
            self.candidates = list(range(lo, hi + 1))
            self.criterion = n_components
        else:
            self.candidates = _parse_ks(n_components)
            self.criterion = "bic"
        self.reg_covar, self.max_iter, self.tol = reg_covar, max_iter, tol
        self.dtype = dtype
        for name in _BUFFERS:
            self.register_buffer(name, torch.empty(0, dtype=dtype, device=device))

    @property
    def is_fitted(self) -> bool:
        return self.weights.numel() > 0

    @property
    def batched(self) -> bool:
        return self.weights.dim() == 2

    def fit(self, X, sample_weight=None) -> GMM:
        """Fit to ``X`` (N, D) or (B, N, D), choosing ``K`` by the criterion if there are candidates."""
        dev = self.weights.device
        if isinstance(X, Tensor) and X.device != dev:
            X = X.to(dev)
        p = fit_gmm(X, self.candidates, sample_weight, reg_covar=self.reg_covar, max_iter=self.max_iter,
                    tol=self.tol, dtype=self.dtype, device=dev)
        if len(self.candidates) > 1:
            p = select_n_components(p, self.criterion)
        batched = torch.as_tensor(X).dim() == 3 if not isinstance(X, Tensor) else X.dim() == 3
        if not batched:
            keep = p.active[0]
            for name in _BUFFERS:
                v = getattr(p, name)[0]
                if name in ("weights", "means", "covariances", "active"):
                    v = v[keep]
                setattr(self, name, v.clone())
        else:
            for name in _BUFFERS:
                setattr(self, name, getattr(p, name).clone())
        return self

    @property
    def params(self) -> GMMParams:
        """The fitted mixture(s) as a batched :class:`GMMParams`."""
        if not self.is_fitted:
            raise NotFittedError("GMM.fit must be called first")
        vals = {name: getattr(self, name) for name in _BUFFERS}
        if not self.batched:
            vals = {k: v.unsqueeze(0) for k, v in vals.items()}
        return GMMParams(**vals)

    def n_components_(self) -> Tensor:
        return self.params.n_components().squeeze(0) if not self.batched else self.params.n_components()

    def _unbatch(self, v: Tensor) -> Tensor:
        return v if self.batched else v.squeeze(0)

    def log_prob(self, X) -> Tensor:
        """Log-density, (N,) for unbatched fits and (N, D) input, else (B, N)."""
        return self._unbatch(self.params.log_prob(X))

    forward = log_prob

    def score(self, X) -> Tensor:
        """Mean log-density per sample."""
        return self.log_prob(X).mean(-1)

    def bic(self) -> Tensor:
        """BIC of the fitted data."""
        return self._unbatch(self.params.bic())

    def aic(self) -> Tensor:
        """AIC of the fitted data."""
        return self._unbatch(self.params.aic())

    def gmr(self, t, in_dims: int = 1, covariance: Literal["moment", "paper"] = "moment"):
        """Gaussian mixture regression, see :func:`tlfsd_torch.gmr.gmr`."""
        from .gmr import gmr

        mean, cov = gmr(self.params, t, in_dims=in_dims, covariance=covariance)
        return self._unbatch(mean), self._unbatch(cov)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # buffers change shape with the fit: adopt the stored shapes before loading
        for name in _BUFFERS:
            key = prefix + name
            if key in state_dict:
                self._buffers[name] = torch.empty_like(state_dict[key], device=self.weights.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return f"candidates={self.candidates}, criterion={self.criterion!r}, reg_covar={self.reg_covar}"

