"""Fitted Gaussian mixtures as a batched dataclass: :class:`GMMParams`, and their parameter count.

A batch of ``B`` full-covariance mixtures over ``R^D``, padded to ``K`` components (``active``
marks the real ones). Weights are unitless, means in data units, covariances in squared data units,
log-likelihoods in nats (log of inverse data volume, summed over the weighted samples).
:meth:`GMMParams.bic` / :meth:`GMMParams.aic` score the fit, :meth:`GMMParams.log_prob` and
:meth:`GMMParams.predict_proba` evaluate it at new points. Produced by
:func:`tlfsd_torch.mixture.fit.fit_gmm`; conditioned by :func:`tlfsd_torch.mixture.gmr.gmr`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from ..errors import InputError, NonFiniteInputError
from .linalg import gauss_logpdf, masked_cov, safe_cholesky

__all__ = ["GMMParams", "n_free_parameters"]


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
        L, _ = safe_cholesky(masked_cov(self.covariances, self.active))
        diff = X[:, None, :, :] - self.means[:, :, None, :]  # (B, K, N, D)
        lp = gauss_logpdf(diff, L)  # (B, K, N)
        logw = torch.where(self.active, torch.log(self.weights.clamp_min(0)), -math.inf)
        return (lp + logw[..., None]).transpose(1, 2)

    def log_prob(self, X) -> Tensor:
        """Log-density of the mixture, ``log sum_k pi_k N(x; mu_k, S_k)``, shape (B, N).

        ``X`` as in :meth:`log_prob_components`; computed with log-sum-exp (maximum subtracted),
        in log of inverse data volume.
        """
        return torch.logsumexp(self.log_prob_components(X), dim=-1)

    def predict_proba(self, X) -> Tensor:
        """Posterior responsibilities ``p(k | x_n)``, shape (B, N, K) (0 for inactive components)."""
        return torch.softmax(self.log_prob_components(X), dim=-1)

    def _points(self, X) -> Tensor:
        """``X`` validated and broadcast to (B, N, D) in the dtype and device of the means."""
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
    """The device a ``Tensor.to(*args, **kwargs)`` call moves to (``default`` when it names none)."""
    if "device" in kwargs:
        return kwargs["device"]
    for a in args:
        if isinstance(a, (str, torch.device)):
            return a
        if isinstance(a, Tensor):
            return a.device
    return default
