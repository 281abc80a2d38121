"""GMM/GMR with weighted EM (wEM): newer demonstrations count more.

Source: B. Argall, E. Sauser, A. Billard, "Tactile Guidance for Policy Adaptation", Foundations and
Trends in Robotics 1(2), 2010, where EM is run with a weight per demonstration so that later
(corrective) demonstrations dominate the model. Every sample ``(t_k, x_k)`` of demonstration ``j``
enters the E- and M-steps with the weight ``w_j`` of its demonstration::

    r_nk  ∝ pi_k N(z_n; mu_k, S_k)                     (E-step, unchanged)
    W_k   = sum_n w_n r_nk
    pi_k  = W_k / sum_n w_n,   mu_k = sum_n w_n r_nk z_n / W_k,
    S_k   = sum_n w_n r_nk (z_n - mu_k)(z_n - mu_k)^T / W_k + regulariser

which is :func:`tlfsd_torch.mixture.fit_trajectory_gmm` with per-demonstration ``sample_weight``
(one data set, every point of demonstration ``j`` weighing ``w_j``; a weight of 2 counts exactly
like the demonstration recorded twice) and the relative regulariser of
:func:`tlfsd_torch.mixture.fit_gmm`. The reproduction is the GMR mean ``E[x | t]`` over the phase
``t = linspace(0, 1, n_points)`` (:func:`tlfsd_torch.mixture.gmr`), shape (n_points, n), data units.

Default weights follow the TLFSD paper's code for the pushing experiment: demonstration ``n``
(1-based, in the order given, which should be the recording order) gets ``n**4 / 10``. Only the
ratios matter for the fit (EM is invariant to scaling all weights); the total enters the BIC as the
effective sample count.

GMR-wEM has no constraints: by default a constraint dict is ignored with a warning
(``constraint_mode="warn"``); ``constraint_mode="shift"`` instead adds the linear ramp
``(1 - t) (start - m(0)) + t (goal - m(1))`` that moves the ends onto the given start (index 0) and
goal (index -1) and keeps the shape in between (other indices then raise
:class:`~tlfsd_torch.errors.ConstraintError`).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor

from ..errors import InputError, NoDemonstrationsError, NonFiniteInputError, NotFittedError
from ..mixture import GMMParams, fit_trajectory_gmm, gmr
from ..preprocess import Resampler, as_demo_set, phase
from .base import parse_start_goal

__all__ = ["GMRwEM", "paper_wem_weights"]


def paper_wem_weights(n_demos: int) -> list[float]:
    """The TLFSD paper's wEM weights: demonstration ``n`` (1-based, recording order) gets ``n**4 / 10``."""
    return [n**4 / 10.0 for n in range(1, int(n_demos) + 1)]


class GMRwEM:
    """GMM over ``(t, x)`` of the successful demonstrations fitted by weighted EM, reproduced by GMR.

    Parameters
    ----------
    n_points : int
        Points of the resampled demonstrations and of the reproduction.
    n_components : int or "bic"
        Mixture size; ``"bic"`` picks the best of ``1..max_components`` by the (weighted) BIC.
        Default 6, the paper's setting.
    weights : sequence of float, optional
        One nonnegative weight per successful demonstration, in the order given; default
        :func:`paper_wem_weights` (``n**4 / 10``, newer demos heavier).
    max_components : int
        Largest candidate of ``"bic"``.
    reg_covar : float
        Relative covariance regulariser of :func:`~tlfsd_torch.mixture.fit_gmm`.
    covariance : {"moment", "paper"}
        GMR covariance formula (kept in :attr:`covariance_` after :meth:`reproduce`).
    constraint_mode : {"warn", "shift"}
        What :meth:`reproduce` does with constraints (see the module docstring).
    resample : {"time", "arclength"} or callable
        Resampler of the demonstrations (default ``"time"``: GMR is indexed by time).
    gmm_kwargs : dict, optional
        Further keyword arguments of :func:`~tlfsd_torch.mixture.fit_gmm` (``max_iter``, ``tol``, ...).
    include_failed : bool
        Default False: ``failed`` demonstrations are ignored (wEM knows no failures). True: they
        are treated as older demonstrations recorded before the successful ones (the order of the
        pushing data: failed first), i.e. the data is ``failed + successful`` in that order and
        ``weights`` / the default ``n**4 / 10`` run over that combined order.
    """

    def __init__(
        self,
        n_points: int = 100,
        n_components: int | Literal["bic"] = 6,
        weights: Sequence[float] | None = None,
        *,
        max_components: int = 8,
        reg_covar: float = 1e-6,
        covariance: Literal["moment", "paper"] = "moment",
        constraint_mode: Literal["warn", "shift"] = "warn",
        resample: Resampler = "time",
        dtype: torch.dtype = torch.float64,
        device=None,
        gmm_kwargs: dict | None = None,
        include_failed: bool = False,
    ):
        if n_components != "bic" and (isinstance(n_components, bool) or int(n_components) < 1):
            raise InputError(f"n_components must be a positive int or 'bic', got {n_components!r}")
        if constraint_mode not in ("warn", "shift"):
            raise InputError(f"constraint_mode must be 'warn' or 'shift', got {constraint_mode!r}")
        self.n_points = int(n_points)
        self.n_components = n_components if n_components == "bic" else int(n_components)
        self.weights = None if weights is None else [float(w) for w in weights]
        self.max_components = int(max_components)
        self.reg_covar = float(reg_covar)
        self.covariance = covariance
        self.constraint_mode = constraint_mode
        self.resample = resample
        self.dtype = dtype
        self.device = device
        self.gmm_kwargs = dict(gmm_kwargs or {})
        self.include_failed = bool(include_failed)
        self.params_: GMMParams | None = None
        self.demo_weights_: Tensor | None = None
        self.covariance_: Tensor | None = None

    def fit(self, successful: Any = None, failed: Any = None) -> GMRwEM:
        """Fit one GMM over ``(t, x)`` of all successful demonstrations, weighted per demonstration.

        Parameters
        ----------
        successful : sequence of (T_i, n) array-likes or (M, T, n) array
            In recording order (the default weights grow with the position).
        failed : sequence of (T_i, n) array-likes or (N, T, n) array, optional
            Ignored unless ``include_failed`` (then prepended as older demonstrations).
        """
        demos = as_demo_set(successful, name="successful", n_points=self.n_points, resampler=self.resample,
                            dtype=self.dtype, device=self.device)
        if self.include_failed and failed is not None:
            fd = as_demo_set(failed, name="failed", n_points=self.n_points, resampler=self.resample,
                             dtype=self.dtype, device=self.device, n_dims=demos.shape[-1] or None)
            demos = torch.cat([fd, demos]) if demos.shape[0] else fd
        M, T, n = demos.shape
        if M == 0:
            raise NoDemonstrationsError("GMR-wEM needs at least one successful demonstration")
        w = paper_wem_weights(M) if self.weights is None else self.weights
        if len(w) != M:
            raise InputError(f"{len(w)} weights given for {M} demonstrations; give one per demo used")
        w = torch.as_tensor(w, dtype=self.dtype, device=demos.device)
        if not bool(torch.isfinite(w).all()):
            raise NonFiniteInputError("the demonstration weights hold NaN or inf")
        if bool((w < 0).any()) or not bool((w > 0).any()):
            raise InputError("demonstration weights must be nonnegative with at least one positive")
        t = phase(T, dtype=self.dtype, device=demos.device)
        p = fit_trajectory_gmm([demos], t, n_components=self.n_components, k_range=(1, self.max_components),
                               reg_covar=self.reg_covar, points_per_demo=None, isotropic=False, sample_weight=[w],
                               dtype=self.dtype, **self.gmm_kwargs)
        self.params_ = p
        self.demo_weights_ = w
        self.n_dims_ = n
        return self

    def reproduce(self, constraints: dict | None = None) -> Tensor:
        """GMR mean over the phase, shape ``(n_points, n)`` (``(B, n_points, n)`` for batched shifts).

        Parameters
        ----------
        constraints : dict, optional
            GMR-wEM has none. With ``constraint_mode="warn"`` (default) a non-empty dict is ignored
            with a :class:`UserWarning`; with ``"shift"`` the ends are moved linearly onto
            ``{0: start, -1: goal}``.
        """
        if self.params_ is None:
            raise NotFittedError("call fit() before reproducing")
        t = phase(self.n_points, dtype=self.dtype, device=self.params_.means.device)
        mean, cov = gmr(self.params_, t, covariance=self.covariance)
        mean, self.covariance_ = mean[0], cov[0]
        if not constraints:
            return mean
        if self.constraint_mode == "warn":
            warnings.warn("GMR-wEM takes no constraints; the constraints are ignored "
                          "(use constraint_mode='shift' to move the ends)", UserWarning, stacklevel=2)
            return mean
        return self._shift(mean, t, constraints)

    def _shift(self, mean: Tensor, t: Tensor, constraints: dict) -> Tensor:
        """Add the linear ramp that moves the ends of ``mean`` (T, n) onto the constrained start and goal."""
        sg = parse_start_goal(constraints, self.n_points, mean.shape[-1], learner="the 'shift' mode of GMR-wEM",
                              dtype=self.dtype, device=mean.device)
        start = mean[0] if sg.start is None else sg.start
        goal = mean[-1] if sg.goal is None else sg.goal
        ds = torch.atleast_2d(start - mean[0])[:, None, :]
        dg = torch.atleast_2d(goal - mean[-1])[:, None, :]
        out = mean + (1 - t)[:, None] * ds + t[:, None] * dg
        return out if sg.batched else out[0]
