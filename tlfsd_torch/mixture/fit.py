"""Batched full-covariance Gaussian mixture models fitted by EM, in torch: :func:`fit_gmm`.

The mixtures live over ``(t, x)`` in ``R^D``; the first column is the one the deterministic
initialisation bins on (time or phase in TLFSD), nothing else is assumed about it.

Everything is batched: ``B`` data sets, each fitted for every candidate component count in one
EM loop (components padded to the largest candidate and masked by ``active``), so that a BIC sweep
over ``K = 1..8`` costs one vectorised EM run instead of eight;
:func:`~tlfsd_torch.mixture.selection.select_n_components` then keeps the best candidate of every
data set. :class:`~tlfsd_torch.mixture.gmm.GMM` is a stateful ``torch.nn.Module`` wrapper whose
fitted parameters are buffers.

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

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from ..errors import InputError
from .chunked import ChunkedEM
from .chunks import RowChunks, plan_chunks
from .em import EM, take_groups
from .initialisation import AUTO_STARTS, initial_starts
from .inputs import WorkingData, check_settings, parse_ks, prepare_data
from .linalg import masked_cov
from .params import GMMParams

__all__ = ["EMStart", "fit_gmm"]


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
    if n_components is not None and parse_ks(n_components) != [K]:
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
    ks = parse_ks(n_components)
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
    check_settings(reg_covar, max_iter, tol)
    data = prepare_data(X, sample_weight, reg_covar, reg_reference, dtype, device)
    if isinstance(init, GMMParams):
        start = _warm_start(init, n_components, data, chunk_size)
    elif init in ("auto", "time_bins", "kmeans++"):
        start = _fresh_start(init, n_components, n_init, random_state, clamp_components, data, chunk_size)
    else:
        raise InputError(f"init must be 'auto', 'time_bins', 'kmeans++' or a GMMParams, got {init!r}")
    em, theta, ll, state = _run_em(start, max_iter, tol, prune_after, accelerate)
    return _to_params(data, em, theta, ll, state, start.n_cand)
