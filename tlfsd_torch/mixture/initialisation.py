"""Where EM starts (internals of :func:`tlfsd_torch.mixture.fit.fit_gmm`): hard assignment rules.

A start is a *rule* that assigns every sample to components: hard (0/1, ties shared)
responsibilities for ``G`` mixtures per data set with ``k_eff`` (B, G) active components each,
padded to ``K``. A rule is fitted from sums over the samples (bin counts, centroids, second
moments) and then evaluated sample by sample, so both run chunk by chunk
(:class:`~tlfsd_torch.mixture.chunks.RowChunks`) and never hold (sets x samples x components)
numbers at once. Every rule has two kernels with the same numbers: ``resp(Xs, w)`` (B, N, G, K)
on all sets at once (the one-chunk plan, the batched computations), and ``resp_cm(b, X, w)``
(G, K, Nc) on a chunk of rows of set ``b``, component major so that the minimum and the sums over
``K`` are elementwise operations on contiguous rows of samples (several times faster). The data ``Xs``
(B, N, D) are in the standardised working coordinates of EM (unitless), column 0 is time / phase;
``w`` (B, N) are sample weights in units of samples (0: padding, never chosen).

* :func:`time_bins`: ``K`` bins of equal weight along column 0 (weighted quantiles).
* :func:`refined_time_bins`: time bins refined by Lloyd steps (time optionally re-weighted).
* :func:`split_time_bins`: ``K - 1`` time bins, the one of largest residual variance of ``x``
  given ``t`` split along its principal residual axis (two components sharing a time span).
* :func:`farthest_point`: deterministic farthest-point seeding plus Lloyd steps.
* :func:`kmeanspp`: weighted k-means++ seeding (random, a private generator) plus Lloyd steps.
* :func:`initial_starts`: the starts of one ``init`` setting side by side (``"auto"``: the
  deterministic starts of :data:`AUTO_STARTS`), then ``n_init - 1`` k-means++ seeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .chunks import RowChunks

__all__ = ["AUTO_STARTS", "TimeBins", "Nearest", "Split", "Starts", "auto_starts", "time_bins",
           "refined_time_bins", "split_time_bins", "farthest_point", "kmeanspp", "lloyd", "initial_starts"]

KPP_LLOYD = 10  # Lloyd iterations after k-means++ seeding with init="kmeans++"
KPP_LLOYD_EXTRA = 0  # ... for the extra initialisations of n_init > 1 (diversity beats polish)
# deterministic starts of init="auto": (Lloyd steps, time weight of the Lloyd metric) from time bins;
# a negative time weight -s: K - 1 such bins with one split along the residual axis (time weight s);
# "farthest": farthest-point seeding from the sample nearest the mean, then Lloyd steps
AUTO_STARTS = ((0, 1.0), (3, -1.0), (3, 0.5), (3, "farthest"))
KPP_ROW_BYTES = 64 * 2**20  # memory of one block of k-means++ seeding distances


def metric(Xs: Tensor, time_scale: float) -> Tensor:
    """The Lloyd metric's coordinates: column 0 multiplied by ``time_scale``."""
    return torch.cat([Xs[..., :1] * time_scale, Xs[..., 1:]], dim=-1) if time_scale != 1.0 else Xs


def weighted_moments(R: Tensor, w: Tensor, Xm: Tensor) -> tuple[Tensor, Tensor]:
    """Weights (B, G, K) and weighted sums (B, G, K, D) of ``Xm`` (B, N, D) under ``R`` (B, N, G, K)."""
    Rw = R * w[:, :, None, None]
    return Rw.sum(1), torch.einsum("bngk,bnd->bgkd", Rw, Xm)


def weighted_moments_cm(R: Tensor, w: Tensor, Xm: Tensor) -> tuple[Tensor, Tensor]:
    """Component-major :func:`weighted_moments`: ``R`` (G, K, Nc) (overwritten), ``w`` (Nc,), ``Xm`` (Nc, D)."""
    G, K, Nc = R.shape
    Rw = R.mul_(w)
    return Rw.sum(-1), (Rw.reshape(G * K, Nc) @ Xm).reshape(G, K, -1)


def rule_moments(chunks: RowChunks, rule, time_scale: float = 1.0) -> tuple[Tensor, Tensor]:
    """Weights (B, G, K) and weighted sums (B, G, K, D) of the metric's coordinates under ``rule``."""
    return chunks.total(
        lambda Xs, w: weighted_moments(rule.resp(Xs, w), w, metric(Xs, time_scale)),
        lambda b, X, w: weighted_moments_cm(rule.resp_cm(b, X, w), w, metric(X, time_scale)))


@dataclass
class TimeBins:
    """Hard assignment to bins of column 0: bin ``i`` of mixture ``g`` holds ``q[g, i-1] < t <= q[g, i]``.

    ``q`` (B, G, K - 1) inner edges (``inf`` beyond the mixture's ``k_eff``); ``K`` padded count.
    """

    q: Tensor
    K: int

    def resp(self, Xs: Tensor, w: Tensor) -> Tensor:
        """(B, N, G, K) one-hot bins of ``Xs`` (B, N, D)."""
        bins = (Xs[..., 0][:, :, None, None] > self.q[:, None]).sum(-1)  # (B, N, G) in [0, K_bg)
        return (bins[..., None] == torch.arange(self.K, device=Xs.device)).to(Xs.dtype)

    def resp_cm(self, b: int, X: Tensor, w: Tensor) -> Tensor:
        """(G, K, Nc) one-hot bins of a chunk ``X`` (Nc, D) of set ``b``."""
        bins = (X[:, 0] > self.q[b][:, :, None]).sum(1)  # (G, Nc)
        return (bins[:, None, :] == torch.arange(self.K, device=X.device)[:, None]).to(X.dtype)


@dataclass
class Nearest:
    """Hard assignment to the nearest of ``centers`` (B, G, K, D) among ``kact`` (B, G, K).

    Squared Euclidean distances ``|x|^2 - 2 x.c + |c|^2`` in the metric of :func:`metric`
    (``time_scale``); exact ties share the sample.
    """

    centers: Tensor
    kact: Tensor
    time_scale: float = 1.0

    def resp(self, Xs: Tensor, w: Tensor) -> Tensor:
        """(B, N, G, K) responsibilities of ``Xs`` (B, N, D)."""
        Xm = metric(Xs, self.time_scale)
        c = self.centers
        dist = Xm.square().sum(-1)[:, :, None, None] - 2 * torch.einsum("bnd,bgkd->bngk", Xm, c) \
            + c.square().sum(-1)[:, None]
        dist = torch.where(self.kact[:, None], dist, math.inf)
        R = (dist == dist.amin(-1, keepdim=True)).to(Xs.dtype)
        return R / R.sum(-1, keepdim=True)  # exact ties share the point

    def resp_cm(self, b: int, X: Tensor, w: Tensor) -> Tensor:
        """(G, K, Nc) responsibilities of a chunk ``X`` (Nc, D) of set ``b`` (the same numbers)."""
        Xm = metric(X, self.time_scale)
        _, G, K, D = self.centers.shape
        c = self.centers[b].reshape(G * K, D)
        # component-major: the minimum over K is then an elementwise op on rows of Nc samples
        dist = (c @ Xm.mT).mul_(-2).add_(Xm.square().sum(-1)).add_(c.square().sum(-1)[:, None])
        dist = dist.masked_fill_(~self.kact[b].reshape(G * K, 1), math.inf).reshape(G, K, -1)
        R = (dist == dist.amin(1, keepdim=True)).to(X.dtype)
        return R.div_(R.sum(1, keepdim=True))


@dataclass
class Split:
    """A base rule with the samples of one bin per mixture on one side of an axis moved to a new component.

    Attributes (per data set and mixture): ``base`` the rule, ``j`` (B, G) the bin split, ``m``
    (B, G, D) its mean, ``slope`` (B, G, D - 1) the regression of ``x`` on ``t`` in it, ``v``
    (B, G, D - 1) the residual axis, ``pos`` (B, G) whether the side ``proj > 0`` moves (else
    ``proj < 0``), ``move`` (B, G) whether the mixture splits at all, ``last`` (B, G, K) one-hot
    of the new component.
    """

    base: TimeBins | Nearest
    j: Tensor
    m: Tensor
    slope: Tensor
    v: Tensor
    pos: Tensor | None
    move: Tensor
    last: Tensor

    def projection(self, Xs: Tensor, R: Tensor) -> tuple[Tensor, Tensor]:
        """Samples in the split bin (B, N, G) and their residual projected on the axis (B, N, G)."""
        dt = Xs[:, :, None, :1] - self.m[:, None, :, :1]  # (B, N, G, 1)
        res = Xs[:, :, None, 1:] - self.m[:, None, :, 1:] - dt * self.slope[:, None]
        proj = (res * self.v[:, None]).sum(-1)
        in_j = (R.argmax(-1) == self.j[:, None]) & (R.amax(-1) > 0)
        return in_j, proj

    def projection_cm(self, b: int, X: Tensor, R: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`projection` of a chunk ``X`` (Nc, D) of set ``b``, ``R`` (G, K, Nc): (G, Nc) each."""
        m = self.m[b]
        dt = X[None, :, :1] - m[:, None, :1]  # (G, Nc, 1)
        res = X[None, :, 1:] - m[:, None, 1:] - dt * self.slope[b][:, None]
        proj = (res * self.v[b][:, None]).sum(-1)
        # first maximum over K, as argmax (which is several times slower over a non-inner dim)
        amax = R.amax(1)
        first = torch.full_like(self.j[b][:, None], R.shape[1]).expand(amax.shape)
        for k in range(R.shape[1] - 1, -1, -1):
            first = torch.where(R[:, k] == amax, k, first)
        return (first == self.j[b][:, None]) & (amax > 0), proj

    def side_weights(self, chunks: RowChunks) -> tuple[Tensor, Tensor]:
        """Weights (B, G) of the split bin's samples with positive and with negative projection."""
        def batched(Xs: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
            in_j, proj = self.projection(Xs, self.base.resp(Xs, w))
            wj = torch.where(in_j, w[:, :, None], 0.0)
            return (wj * (proj > 0)).sum(1), (wj * (proj < 0)).sum(1)

        def per_set(b: int, X: Tensor, w: Tensor) -> tuple[Tensor, Tensor]:
            in_j, proj = self.projection_cm(b, X, self.base.resp_cm(b, X, w))
            wj = torch.where(in_j, w, 0.0)
            return (wj * (proj > 0)).sum(-1), (wj * (proj < 0)).sum(-1)

        return chunks.total(batched, per_set)

    def resp(self, Xs: Tensor, w: Tensor) -> Tensor:
        """(B, N, G, K): the base responsibilities, moved samples one-hot on the new component."""
        R = self.base.resp(Xs, w)
        in_j, proj = self.projection(Xs, R)
        side = torch.where(self.pos[:, None], proj > 0, proj < 0)
        new = in_j & side & self.move[:, None]
        return torch.where(new[..., None], self.last[:, None], R)

    def resp_cm(self, b: int, X: Tensor, w: Tensor) -> Tensor:
        """(G, K, Nc): :meth:`resp` of a chunk ``X`` (Nc, D) of set ``b``."""
        R = self.base.resp_cm(b, X, w)
        in_j, proj = self.projection_cm(b, X, R)
        side = torch.where(self.pos[b][:, None], proj > 0, proj < 0)
        new = in_j & side & self.move[b][:, None]
        return torch.where(new[:, None, :], self.last[b][:, :, None], R)


@dataclass
class Starts:
    """Several rules side by side, their mixtures concatenated (start major)."""

    rules: list

    def resp(self, Xs: Tensor, w: Tensor) -> Tensor:
        """(B, N, G, K) with ``G`` the sum of the rules' mixture counts."""
        return torch.cat([r.resp(Xs, w) for r in self.rules], dim=2)

    def resp_cm(self, b: int, X: Tensor, w: Tensor) -> Tensor:
        """(G, K, Nc) of a chunk ``X`` (Nc, D) of set ``b``."""
        return torch.cat([r.resp_cm(b, X, w) for r in self.rules], dim=0)


def time_bins(chunks: RowChunks, k_eff: Tensor, K: int) -> TimeBins:
    """``K_bg`` = ``k_eff`` (B, G) equal-weight bins of the first coordinate.

    Bin edges are weighted quantiles; ties in the first coordinate always share a bin, so a weight
    of 2 and a duplicated sample give the same bins.
    """
    Xs, w = chunks.Xs, chunks.w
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
    return TimeBins(torch.where(j < kf, q, math.inf), K)


def lloyd(chunks: RowChunks, centers: Tensor, kact: Tensor, n_lloyd: int, time_scale: float = 1.0) -> Nearest:
    """``n_lloyd`` weighted Lloyd steps from ``centers`` (B, G, K, D) among ``kact`` (B, G, K).

    Euclidean distances in the metric of :func:`metric`; a centre left without weight keeps its
    place. Returns the assignment to the final centres.
    """
    rule = Nearest(centers, kact, time_scale)
    for _ in range(n_lloyd):
        nk, sx = rule_moments(chunks, rule, time_scale)
        newc = sx / nk.clamp_min(1e-300)[..., None]
        rule = Nearest(torch.where((nk > 0)[..., None], newc, rule.centers), kact, time_scale)
    return rule


def refined_time_bins(chunks: RowChunks, k_eff: Tensor, K: int, n_lloyd: int, time_scale: float = 1.0) -> Nearest:
    """Time bins refined by ``n_lloyd`` Lloyd steps in the working coordinates.

    Column 0 is multiplied by ``time_scale`` for the distances. Deterministic; with a reference
    that is isotropic in the spatial dimensions the metric is rotation-invariant there.
    """
    bins = time_bins(chunks, k_eff, K)
    nk, sx = rule_moments(chunks, bins, time_scale)
    centers = sx / nk.clamp_min(1e-300)[..., None]
    kact = (torch.arange(K, device=nk.device) < k_eff[..., None]) & (nk > 0)
    return lloyd(chunks, centers, kact, n_lloyd, time_scale)


def farthest_point(chunks: RowChunks, k_eff: Tensor, K: int, n_lloyd: int = 0) -> Nearest:
    """Deterministic farthest-point seeding plus ``n_lloyd`` Lloyd steps.

    The first centre is the sample nearest the weighted mean, every next one the sample
    with the largest squared distance to its nearest centre (k-means++ with the draw replaced by
    the maximum); Euclidean distances in the working coordinates, samples of weight 0 never
    chosen (ties: the first, so duplicating a sample changes nothing). The centre sequence is
    nested, so it is computed once for the largest ``K``. Rotation-invariant wherever the working
    metric is (see ``reg_reference``).
    """
    Xs, w = chunks.Xs, chunks.w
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
    return lloyd(chunks, centers, kact, n_lloyd)


def bin_statistics(chunks: RowChunks, base: TimeBins | Nearest) -> tuple[Tensor, Tensor, Tensor]:
    """Weight (B, G, K), mean (B, G, K, D) and covariance (B, G, K, D, D) of every bin of ``base``."""
    def batched(Xs: Tensor, w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        Rw = base.resp(Xs, w) * w[:, :, None, None]
        return Rw.sum(1), torch.einsum("bngk,bnd->bgkd", Rw, Xs), torch.einsum("bngk,bnd,bne->bgkde", Rw, Xs, Xs)

    def per_set(b: int, X: Tensor, w: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        Rw = base.resp_cm(b, X, w).mul_(w)
        G, K, Nc = Rw.shape
        flat, D = Rw.reshape(G * K, Nc), X.shape[1]
        sxx = flat @ (X[:, :, None] * X[:, None, :]).reshape(Nc, D * D)
        return Rw.sum(-1), (flat @ X).reshape(G, K, D), sxx.reshape(G, K, D, D)

    nk, sx, sxx = chunks.total(batched, per_set)
    mu = sx / nk.clamp_min(1e-300)[..., None]
    S = sxx / nk.clamp_min(1e-300)[..., None, None] - mu[..., :, None] * mu[..., None, :]
    return nk, mu, S


def split_time_bins(chunks: RowChunks, k_eff: Tensor, K: int, n_lloyd: int = 0,
                    time_scale: float = 1.0) -> TimeBins | Nearest | Split:
    """``K - 1`` time bins (optionally Lloyd-refined), then the bin with the largest weighted
    residual variance of ``x`` given ``t`` split in two along its principal residual axis.

    Finds mixtures where two components share a time span (demonstrations that part ways), which
    time bins alone never start from. Deterministic; a candidate ``K = 1`` keeps its single bin.
    """
    Xs = chunks.Xs
    B, N, D = Xs.shape
    G = k_eff.shape[1]
    km1 = (k_eff - 1).clamp_min(1)
    base = refined_time_bins(chunks, km1, K, n_lloyd, time_scale) if n_lloyd else time_bins(chunks, km1, K)
    if D < 2:
        return base
    nk, mu, S = bin_statistics(chunks, base)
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
    sxt, st = take(S[..., 1:, 0]), take(stt)
    last = (km1[..., None] == torch.arange(K, device=Xs.device)).to(Xs.dtype)  # (B, G, K)
    rule = Split(base, j, take(mu), sxt / st[..., None], take(V[..., -1]), None, k_eff > 1, last)
    # the lighter side becomes the new component: independent of the eigenvector's sign
    w_pos, w_neg = rule.side_weights(chunks)
    rule.pos = w_pos <= w_neg
    return rule


def kmeanspp(chunks: RowChunks, k_eff: Tensor, K: int, generator: torch.Generator, n_lloyd: int = 10) -> Nearest:
    """Weighted k-means++ seeding plus ``n_lloyd`` Lloyd iterations.

    The seeding's distances are computed in blocks of mixtures (:data:`KPP_ROW_BYTES`), so memory
    stays bounded for many mixtures and samples; blocks change no number.
    """
    Xs, w = chunks.Xs, chunks.w
    B, N, D = Xs.shape
    G = k_eff.shape[1]
    dev, dt = Xs.device, Xs.dtype
    kact = torch.arange(K, device=dev) < k_eff[..., None]  # (B, G, K)
    wg = w[:, None, :].expand(B, G, N).reshape(B * G, N)
    centers = torch.zeros(B, G, K, D, dtype=dt, device=dev)
    d2 = torch.full((B * G, N), math.inf, dtype=dt, device=dev)
    rows = torch.arange(B, device=dev)[:, None].expand(B, G).reshape(-1)
    step = max(1, KPP_ROW_BYTES // (N * D * Xs.element_size()))
    for k in range(K):  # seeding is sequential by nature; K is small
        p = wg if k == 0 else wg * d2
        p = torch.where(p.sum(-1, keepdim=True) > 0, p, wg)  # all points already chosen: any will do
        idx = torch.multinomial(p, 1, generator=generator).squeeze(-1)  # (B * G,)
        c = Xs[rows, idx]  # (B * G, D)
        centers[:, :, k] = c.reshape(B, G, D)
        for lo in range(0, B * G, step):
            hi = lo + step
            d2[lo:hi] = torch.minimum(d2[lo:hi], (Xs[rows[lo:hi]] - c[lo:hi, None, :]).square().sum(-1))
    return lloyd(chunks, centers, kact, n_lloyd)


def auto_starts(chunks: RowChunks, k_eff: Tensor, K: int) -> list:
    """The deterministic starts of :data:`AUTO_STARTS`, in that order."""
    parts = []
    for n_lloyd, t_scale in AUTO_STARTS:
        if t_scale == "farthest":
            parts.append(farthest_point(chunks, k_eff, K, n_lloyd))
        elif t_scale < 0:
            parts.append(split_time_bins(chunks, k_eff, K, n_lloyd, -t_scale))
        else:
            parts.append(time_bins(chunks, k_eff, K) if n_lloyd == 0 else
                         refined_time_bins(chunks, k_eff, K, n_lloyd, t_scale))
    return parts


def initial_starts(chunks: RowChunks, k_eff: Tensor, K: int, init: str, n_init: int,
                   random_state: int | None) -> tuple[Starts, int, int]:
    """Every start of ``init``, the deterministic ones first.

    Parameters
    ----------
    chunks : RowChunks
        Working coordinates ``Xs`` (B, N, D), sample weights ``w`` (B, N) and their chunks.
    k_eff : Tensor, shape (B, n_cand), int64
        Component count of every candidate (already clamped to what the data supports).
    K : int
        Padded component count (the largest candidate).
    init : "auto", "time_bins" or "kmeans++"
    n_init : int
        Starts per (data set, candidate): the deterministic ones of ``init`` count as one, the
        others are k-means++ seeds drawn from ``random_state`` (``None``: a fresh seed).

    Returns
    -------
    starts : Starts
        Its ``resp`` gives (Bc, Nc, G, K) with ``G = (n_det + n_rand) * n_cand``, start major,
        candidate minor.
    n_det, n_rand : int
        Numbers of deterministic and of random starts.
    """
    if init == "auto":
        parts = auto_starts(chunks, k_eff, K)
    elif init == "time_bins":
        parts = [time_bins(chunks, k_eff, K)]
    else:
        parts = []
    n_det = max(len(parts), 1)
    n_kpp = n_init - 1 if parts else n_init
    n_rand = n_kpp - (0 if parts else 1)
    if n_kpp:
        gen = torch.Generator(device=chunks.Xs.device)
        gen.manual_seed(int(random_state) if random_state is not None else int(torch.seed()))
        n_lloyd = KPP_LLOYD if init == "kmeans++" else KPP_LLOYD_EXTRA
        parts.append(kmeanspp(chunks, k_eff.repeat(1, n_kpp), K, gen, n_lloyd=n_lloyd))
    return Starts(parts), n_det, n_rand
