"""The :class:`GMM` module: a stateful ``torch.nn.Module`` around :func:`~tlfsd_torch.mixture.fit.fit_gmm`
and :func:`~tlfsd_torch.mixture.selection.select_n_components`, whose fitted parameters are buffers.

:func:`fit_gmm`, :func:`select_n_components`, :class:`GMMParams` and :func:`n_free_parameters`
(and :class:`~tlfsd_torch.mixture.inputs.WorkingData`, :class:`~tlfsd_torch.mixture.fit.EMStart`)
stay importable from here.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor

from ..errors import InputError, NotFittedError
from .fit import EMStart as EMStart  # importable from here as before
from .fit import fit_gmm
from .gmr import gmr
from .inputs import WorkingData as WorkingData  # importable from here as before
from .inputs import parse_ks
from .params import GMMParams, n_free_parameters
from .selection import select_n_components

__all__ = ["GMMParams", "fit_gmm", "select_n_components", "GMM", "n_free_parameters"]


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
            self.candidates = parse_ks(n_components)
            self.criterion = "bic"
        self.reg_covar, self.max_iter, self.tol = reg_covar, max_iter, tol
        self.dtype = dtype
        for name in _BUFFERS:
            self.register_buffer(name, torch.empty(0, dtype=dtype, device=device))

    @property
    def is_fitted(self) -> bool:
        """Whether :meth:`fit` has run (or a fitted state was loaded)."""
        return self.weights.numel() > 0

    @property
    def batched(self) -> bool:
        """Whether the buffers hold a batch of mixtures (the fit was given a 3-D ``X``)."""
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
        """Active components, shape () unbatched or (B,), int64."""
        return self.params.n_components().squeeze(0) if not self.batched else self.params.n_components()

    def _unbatch(self, v: Tensor) -> Tensor:
        """Drop the batch dimension of size 1 after an unbatched fit."""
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
        """Gaussian mixture regression, see :func:`tlfsd_torch.mixture.gmr.gmr`."""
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
