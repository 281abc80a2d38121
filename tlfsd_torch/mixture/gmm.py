"""Batched full-covariance Gaussian mixture models fitted by EM, in torch: :func:`fit_gmm`.

The mixtures live over ``(t, x)`` in ``R^D``; the first column is the one the deterministic
initialisation bins on (time or phase in TLFSD), nothing else is assumed about it.

Everything is batched: ``B`` data sets, each fitted for every candidate component count in one
EM loop (components padded to the largest candidate and masked by ``active``), so that a BIC sweep
over ``K = 1..8`` costs one vectorised EM run instead of eight; :func:`select_n_components` then
keeps the best candidate of every data set. :class:`GMM` is a stateful ``torch.nn.Module``
wrapper whose fitted parameters are buffers.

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

Initialisation (``init``)
-------------------------
* ``"auto"`` (default): deterministic; the starts of
  :data:`~tlfsd_torch.mixture.initialisation.AUTO_STARTS` side by side in the same batched EM:
  time bins; ``K - 1`` time bins refined by 3 Lloyd steps, with the bin of largest residual
  variance of ``x`` given ``t`` split along its principal residual axis (two components sharing a
  time span); time bins refined by 3 Lloyd steps with time weighted 0.5 (Euclidean distances in
  the working coordinates); deterministic farthest-point seeding (k-means++ with the draw
  replaced by the farthest sample, starting from the sample nearest the mean) refined by 3 Lloyd
  steps. After ``prune_after`` iterations only the best start per (data set, candidate) goes on.
* ``"time_bins"``: deterministic; split column 0 into ``K`` bins of equal weight (weighted
  quantiles, ties kept together), hard responsibilities by bin, one M-step.
* ``"kmeans++"``: weighted k-means++ seeding and Lloyd iterations (seeded by ``random_state``),
  hard responsibilities, one M-step.
* A :class:`~tlfsd_torch.mixture.params.GMMParams` of batch ``B`` (or 1) warm-starts EM from those
  parameters and their ``active`` mask (``n_components`` must then be ``None`` or equal its
  padded ``K``).

With ``n_init > 1`` the first start is ``init``, the others weighted k-means++ seeds (hard
assignment to the nearest seed, no Lloyd refinement: more diverse starts), all in the same batched
EM; the one with the highest final log-likelihood is kept (ties: the first). The seeds are drawn
for the whole batch at once, so with ``n_init > 1`` a batched fit is not bit-equal to separate
fits. With several starts and ``prune_after`` set, all run ``prune_after`` iterations, then only
the best deterministic one and the best of the random ones (by log-likelihood at that point) go
on: the result is never worse than ``n_init=1``.

EM
--
EM is accelerated by SQUAREM (Varadhan & Roland 2008; cycles of 3 M-steps: two EM steps, an
extrapolation, a stabilising EM step; back to the second EM step where the extrapolation lowers
the likelihood) with a monotonicity safeguard; convergence is judged on plain EM steps either way
(:class:`~tlfsd_torch.mixture.em.EM`). It runs in standardised coordinates with log-domain
responsibilities (log-sum-exp with the maximum subtracted) and Cholesky log-densities (jitter
added if a factorisation fails). A component whose effective count drops below ``1e-10 * N``
keeps its previous mean and covariance (its weight is floored there), so empty components never
produce NaN. Batch elements that converge are frozen, so a batched fit equals separate fits.

Memory
------
EM and its initialisation need only sums over the samples of quantities computed sample by
sample, so they can visit the samples in chunks (:mod:`~tlfsd_torch.mixture.chunks`). With
``chunk_size=None`` everything is one batched evaluation of (B, N, components) tensors, the
fastest for small data; with an int, every data set is visited in chunks of that many rows, padding
rows are skipped, and only the mixtures that are not yet done and their active components are
evaluated (:class:`~tlfsd_torch.mixture.chunked.ChunkedEM`): memory is linear in the chunk size and
time linear in ``N``. Both give the same fit up to rounding (a different summation order).
``"auto"`` (default) picks the batched path for small data (see
:data:`~tlfsd_torch.mixture.chunks.BATCHED_MAX_ROWS`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from ..errors import InputError, NonFiniteInputError, NotFittedError, TooFewPointsError
from .chunked import ChunkedEM
from .chunks import RowChunks, plan_chunks
from .em import EM, take_groups
from .gmr import gmr
from .initialisation import AUTO_STARTS, initial_starts
from .linalg import masked_cov
from .params import GMMParams, n_free_parameters

__all__ = ["GMMParams", "fit_gmm", "select_n_components", "GMM", "n_free_parameters"]


# --------------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------------


@dataclass
class WorkingData:
    """Data sets in the standardised working coordinates of EM, ``X = loc + scale * Xs``.

    Attributes
    ----------
    Xs : Tensor, shape (B, N, D)
        Standardised samples (unitless); constant dimensions are exactly 0.
    w : Tensor, shape (B, N)
        Sample weights, in units of samples.
    loc, scale : Tensor, shape (B, D)
        Offset and scale of every dimension, in data units.
    reg : Tensor, shape (B,)
        Covariance regulariser in working units (``reg * I`` is added to every covariance).
    n_rows, n_first : Tensor, shape (B,), int64
        Distinct nonzero-weight samples, and distinct column-0 values among them.
    """

    Xs: Tensor
    w: Tensor
    loc: Tensor
    scale: Tensor
    reg: Tensor
    n_rows: Tensor
    n_first: Tensor

    @property
    def outer(self) -> Tensor:
        """``scale_i scale_j``, shape (B, 1, D, D): covariances in data units = outer * working ones."""
        sc = self.scale[:, None, :]
        return sc[..., :, None] * sc[..., None, :]


@dataclass
class EMStart:
    """Where EM starts: the loop, the packed parameters and how the mixtures are laid out.

    ``theta`` (B, G * K, 1 + D + D^2) packs ``G = (n_det + n_rand) * n_cand`` mixtures per data set,
    start major, candidate minor.
    """

    em: EM
    theta: Tensor
    n_cand: int
    n_det: int = 1
    n_rand: int = 0


def _as_data(X, sample_weight, dtype, device) -> tuple[Tensor, Tensor, bool]:
    """``X`` as (B, N, D) and ``sample_weight`` as (B, N) tensors, validated; and whether X was 3-D."""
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


def _parse_ks(n_components) -> list[int]:
    """An int or a sequence of ints as a nonempty list of positive component counts."""
    if isinstance(n_components, (int, np.integer)) and not isinstance(n_components, bool):
        ks = [int(n_components)]
    elif isinstance(n_components, Sequence) or isinstance(n_components, (range, np.ndarray, Tensor)):
        ks = [int(k) for k in (n_components.tolist() if hasattr(n_components, "tolist") else n_components)]
    else:
        raise InputError(f"n_components must be an int or a sequence of ints, got {n_components!r}")
    if not ks or any(k < 1 for k in ks):
        raise InputError(f"n_components must be positive integers, got {ks}")
    return ks


def _prepare_data(X, sample_weight, reg_covar: float, reg_reference, dtype, device) -> WorkingData:
    """Validate the data and standardise it into the working coordinates of EM.

    Parameters are those of :func:`fit_gmm`. Raises
    :class:`~tlfsd_torch.errors.TooFewPointsError` for a data set with all weights zero or fewer
    than two distinct nonzero-weight samples.
    """
    X, w, _ = _as_data(X, sample_weight, dtype, device)
    if bool((w.sum(-1) <= 0).any()):
        raise TooFewPointsError("a data set has all sample weights zero")
    ref = _as_reference(reg_reference, X)
    n_rows, n_first = _count_distinct(X, w)
    if bool((n_rows < 2).any()):
        raise TooFewPointsError("each data set needs at least 2 distinct samples of nonzero weight; got "
                                f"{n_rows.tolist()}")
    Xs, loc, scale, _, reg_scale = _standardise(X, w, ref)
    return WorkingData(Xs=Xs, w=w, loc=loc, scale=scale, reg=reg_covar * reg_scale, n_rows=n_rows,
                       n_first=n_first)


def _check_settings(reg_covar: float, max_iter: int, tol: float) -> None:
    """Validate the scalar hyper-parameters of :func:`fit_gmm`."""
    if not (reg_covar >= 0 and math.isfinite(reg_covar)):
        raise InputError(f"reg_covar must be a finite nonnegative number, got {reg_covar}")
    if int(max_iter) != max_iter or max_iter < 0:
        raise InputError(f"max_iter must be a nonnegative integer, got {max_iter}")
    if not tol >= 0:
        raise InputError(f"tol must be nonnegative, got {tol}")


def _as_reference(reg_reference, X: Tensor) -> Tensor | None:
    """``reg_reference`` validated and expanded to (B, D) in the dtype and device of ``X``."""
    if reg_reference is None:
        return None
    B, _, D = X.shape
    ref = torch.as_tensor(reg_reference, dtype=X.dtype, device=X.device)
    if ref.dim() == 1:
        ref = ref.unsqueeze(0)
    if ref.dim() != 2 or ref.shape[-1] != D or ref.shape[0] not in (1, B):
        raise InputError(f"reg_reference must have shape ({D},) or ({B}, {D}), got {tuple(ref.shape)}")
    if not bool((torch.isfinite(ref) & (ref > 0)).all()):
        raise InputError("reg_reference must be finite and positive")
    return ref.expand(B, D)


# --------------------------------------------------------------------------------------------------
# Starts
# --------------------------------------------------------------------------------------------------


def _make_em(data: WorkingData, active: Tensor, chunks: RowChunks) -> EM:
    """The EM loop over ``chunks``: batched (one chunk) or chunked; ``active`` (B, G, K)."""
    if chunks.batched:
        return EM(data.Xs, data.w, active, data.reg)
    return ChunkedEM(data.Xs, data.w, active, data.reg, chunks)


def _warm_start(init: GMMParams, n_components, data: WorkingData, chunk_size) -> EMStart:
    """EM from given parameters (their ``active`` mask and padded ``K``), one candidate."""
    B, _, D = data.Xs.shape
    if init.batch_size not in (1, B) or init.dim != D:
        raise InputError(f"init has batch {init.batch_size} and dimension {init.dim}; the data "
                         f"{B} and {D}")
    K = init.max_components
    if n_components is not None and _parse_ks(n_components) != [K]:
        raise InputError("with init given as GMMParams, n_components must be None (its K is used)")
    ini = init.to(device=data.Xs.device, dtype=data.Xs.dtype)

    def expand(v: Tensor) -> Tensor:
        return v.expand(B, *v.shape[1:])

    active = expand(ini.active)[:, None, :].clone()  # (B, 1, K)
    em = _make_em(data, active, plan_chunks(data.Xs, data.w, chunk_size, K))
    means = (expand(ini.means) - data.loc[:, None, :]) / data.scale[:, None, :]
    cov = masked_cov(expand(ini.covariances) / data.outer, em.active)
    weights = torch.where(em.active, expand(ini.weights), 0.0)
    weights = weights / weights.sum(-1, keepdim=True)
    return EMStart(em=em, theta=em.pack(weights, means, cov), n_cand=1)


def _effective_components(ks: list[int], data: WorkingData, clamp_components: bool) -> Tensor:
    """Candidate counts (B, n_cand) clamped to what every data set supports (warns or raises)."""
    B, _, D = data.Xs.shape
    k_req = torch.tensor(ks, device=data.Xs.device)[None, :].expand(B, len(ks))
    k_sup = torch.minimum(data.n_first, data.n_rows // (D + 1)).clamp_min(1)
    if bool((k_req > k_sup[:, None]).any()):
        msg = (f"n_components {ks} exceeds what the data supports (at most {k_sup.tolist()} per data set: "
               f"min(distinct column-0 values, distinct samples // (D + 1)))")
        if not clamp_components:
            raise InputError(msg + "; ask for fewer components")
        warnings.warn(msg + "; clamped", UserWarning, stacklevel=4)  # the caller of fit_gmm
    return torch.minimum(k_req, k_sup[:, None])


def _fresh_start(init: str, n_components, n_init: int, random_state: int | None, clamp_components: bool,
                 data: WorkingData, chunk_size) -> EMStart:
    """EM from the responsibilities of every start of ``init`` (one M-step), for every candidate."""
    if n_components is None:
        raise InputError("n_components is required unless init is a GMMParams")
    if int(n_init) != n_init or n_init < 1:
        raise InputError(f"n_init must be a positive integer, got {n_init}")
    ks = _parse_ks(n_components)
    n_cand, K = len(ks), max(ks)
    k_eff = _effective_components(ks, data, clamp_components)  # (B, n_cand)
    Xs, w = data.Xs, data.w
    B, N, D = Xs.shape
    n_starts = (len(AUTO_STARTS) if init == "auto" else 1) + int(n_init) - 1
    chunks = plan_chunks(Xs, w, chunk_size, n_starts * n_cand * K)
    starts, n_det, n_rand = initial_starts(chunks, k_eff, K, init, int(n_init), random_state)
    k_all = k_eff.repeat(1, n_det + n_rand)  # groups g = init * n_cand + candidate
    active = torch.arange(K, device=Xs.device) < k_all[..., None]  # (B, G, K)
    em = _make_em(data, active, chunks)
    # fallback for empty bins (and placeholder for padding): the global standardised Gaussian
    gcov = (Xs * w[..., None]).mT @ Xs / em.W[:, None, None] + em.reg_eye
    gcov = gcov[:, None].expand(B, em.C, D, D)
    gmean = torch.zeros(B, em.C, D, dtype=Xs.dtype, device=Xs.device)
    S = em.initial_statistics(chunks, starts)
    theta = em.update(S, em.pack(gmean[..., 0], gmean, gcov))
    return EMStart(em=em, theta=theta, n_cand=n_cand, n_det=n_det, n_rand=n_rand)


# --------------------------------------------------------------------------------------------------
# EM runs and the result
# --------------------------------------------------------------------------------------------------


def _best_of(ll: Tensor, lo: int, n: int, n_cand: int) -> Tensor:
    """(B, n_cand) group index of the best of starts ``lo .. lo + n - 1`` (first on ties)."""
    B = ll.shape[0]
    cand = torch.arange(n_cand, device=ll.device).expand(B, n_cand)
    best = lo + ll.reshape(B, -1, n_cand)[:, lo:lo + n].argmax(1)
    return best * n_cand + cand


def _keep_groups(em: EM, theta: Tensor, state: tuple, idx: Tensor) -> tuple[EM, Tensor, tuple]:
    """Restrict the loop, the parameters and the run state to the mixtures ``idx`` (B, G')."""
    B, K, P = em.B, em.K, theta.shape[-1]
    theta = take_groups(theta.reshape(B, em.G, K, P), idx).reshape(B, idx.shape[1] * K, P)
    return em.subset(idx), theta, tuple(take_groups(v, idx) for v in state)


def _run_em(start: EMStart, max_iter: int, tol: float, prune_after: int | None,
            accelerate: bool) -> tuple[EM, Tensor, Tensor, tuple]:
    """Run EM from every start, prune after ``prune_after`` iterations, keep the best start.

    Returns ``(em, theta, ll, state)`` with one mixture per (data set, candidate).
    """
    em, theta, n_cand, n_det, n_rand = start.em, start.theta, start.n_cand, start.n_det, start.n_rand
    max_iter = int(max_iter)
    state = None
    if (n_det > 1 or n_rand > 1) and prune_after is not None and prune_after < max_iter:
        # all initialisations run prune_after iterations; then the best deterministic one and the
        # best of the random ones go on, so random initialisations never do worse than none
        theta, ll, state = em.run(theta, int(prune_after), tol, accelerate=accelerate)
        idx = [_best_of(ll, 0, n_det, n_cand)] + ([_best_of(ll, n_det, n_rand, n_cand)] if n_rand else [])
        em, theta, state = _keep_groups(em, theta, state, torch.cat(idx, dim=1))
        n_det, n_rand = 1, min(n_rand, 1)
        max_iter -= int(prune_after)
    theta, ll, state = em.run(theta, max_iter, tol, state, accelerate=accelerate)
    if n_det + n_rand > 1:  # keep the best initialisation of every (data set, candidate)
        best = _best_of(ll, 0, n_det + n_rand, n_cand)
        em, theta, state = _keep_groups(em, theta, state, best)
        ll = take_groups(ll, best)
    return em, theta, ll, state


def _to_params(data: WorkingData, em: EM, theta: Tensor, ll: Tensor, state: tuple, n_cand: int) -> GMMParams:
    """Back to data units, ``x = loc + scale * xs``; batch ``B * n_cand``, data set major."""
    B, _, D = data.Xs.shape
    K = em.K
    _, converged, n_iter, _ = state
    weights, means, cov = em.unpack(theta)
    Bo = B * n_cand
    means = (data.loc[:, None, :] + data.scale[:, None, :] * means).reshape(Bo, K, D)
    cov = (cov * data.outer).reshape(Bo, K, D, D)
    ll = (ll - em.W[:, None] * torch.log(data.scale).sum(-1)[:, None]).reshape(Bo)
    return GMMParams(weights=weights.reshape(Bo, K), means=means, covariances=cov,
                     active=em.active.reshape(Bo, K), log_likelihood=ll, n_iter=n_iter.reshape(Bo),
                     converged=converged.reshape(Bo), n_samples=em.W.repeat_interleave(n_cand),
                     n_candidates=n_cand)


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
    chunk_size: int | Literal["auto"] | None = "auto",
) -> GMMParams:
    """Fit full-covariance Gaussian mixtures by EM, batched over data sets and candidate ``K``.

    Parameters
    ----------
    X : array-like or Tensor, shape (N, D) or (B, N, D)
        Data; column 0 is the one the initialisation bins on (time / phase). Units are free.
    n_components : int or sequence of int
        Component count, or candidates ``Ks``, all fitted in one batched EM: output element
        ``b * len(Ks) + i`` is data set ``b`` with ``Ks[i]`` components. ``None`` only with
        ``init`` given as :class:`GMMParams`.
    sample_weight : array-like, shape (N,) or (B, N), optional
        Nonnegative weights in units of samples (2 = counted twice; 0 = padding). Default ones.
    reg_covar : float
        Relative regulariser: ``reg_covar * var_d`` is added to diagonal entry ``d`` of every
        covariance (a constant dimension uses the mean variance of the others).
    max_iter, tol
        Maximum EM iterations (0 only evaluates the initialisation); threshold on the change of the
        per-sample log-likelihood (nats / sample, free of units).
    init : "auto", "time_bins", "kmeans++" or GMMParams
        Where EM starts (module docstring, "Initialisation").
    n_init, random_state, prune_after
        Starts per (data set, candidate), the seed of the k-means++ ones (``None``: a fresh seed),
        iterations before all but the best are dropped (``None``: never); see the module docstring.
    reg_reference : array-like, shape (D,) or (B, D), optional
        Positive reference variances in data units: the regulariser becomes ``reg_covar *
        diag(reg_reference)``, EM works in coordinates scaled by ``sqrt(c * reg_reference)`` (``c``
        per data set): a reference isotropic in some dimensions gives rotation equivariance there.
    accelerate : bool
        SQUAREM acceleration; ``False``: plain EM.
    dtype, device
        Computation dtype (float64 by default; ``None``: a floating input's) and device (default:
        that of a tensor input, else the CPU).
    clamp_components : bool
        A data set supports ``min(#distinct column-0 values, #distinct rows // (D + 1))``
        components (at least 1); more are clamped with a warning, or ``False``: InputError.
    chunk_size : int, "auto" or None
        Rows per chunk of every data set in the E-step and all sums over samples (memory linear
        in it, not in ``N``); ``None``: all sets and rows at once (batched); ``"auto"``: batched
        for small data, else chunked (module docstring, "Memory"). Results agree to rounding.

    Returns
    -------
    GMMParams
        Batch ``B * len(Ks)`` (``B = 1`` for 2-D ``X``), ``K = max(Ks)``, ``n_candidates = len(Ks)``.

    Raises
    ------
    NonFiniteInputError, TooFewPointsError, InputError
        NaN or inf in ``X`` / ``sample_weight``; a data set with fewer than two distinct
        nonzero-weight samples; bad shapes, negative weights or hyper-parameters.
    """
    _check_settings(reg_covar, max_iter, tol)
    data = _prepare_data(X, sample_weight, reg_covar, reg_reference, dtype, device)
    if isinstance(init, GMMParams):
        start = _warm_start(init, n_components, data, chunk_size)
    elif init in ("auto", "time_bins", "kmeans++"):
        start = _fresh_start(init, n_components, n_init, random_state, clamp_components, data, chunk_size)
    else:
        raise InputError(f"init must be 'auto', 'time_bins', 'kmeans++' or a GMMParams, got {init!r}")
    em, theta, ll, state = _run_em(start, max_iter, tol, prune_after, accelerate)
    return _to_params(data, em, theta, ll, state, start.n_cand)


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

