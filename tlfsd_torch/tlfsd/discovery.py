"""Bounded mode discovery: a few candidate groups of successful demos, whatever their number.

Why not every dendrogram node as a candidate: encoding ``2M - 1`` candidates (one GMM BIC sweep
each) would make fitting quadratic-plus in the number ``M`` of demos. Here the demos are
clustered once and only the clusters of the top of the dendrogram are kept:

1. **Distances.** ``D_ij = ||S_i - S_j||_F / sqrt(T)``: the RMS distance per point between two
   resampled demos, in the demos' units. One batched Gram product in torch, float64, on the demos'
   device, after subtracting the mean demo (that keeps the cancellation in
   ``|x|^2 + |y|^2 - 2 x.y`` at the scale of the spread of the demos, not of their offset from
   the origin). Rigid motions and uniform scaling of the demos leave the partition unchanged:
   distances are invariant under rotations and translations and scale with the units, and both
   average linkage and the silhouette are invariant to a common scale of all distances.
2. **Average linkage** (UPGMA, scipy, on the condensed matrix). It is monotone, so the cut into
   ``k`` clusters is obtained by undoing the ``k - 1`` highest merges; the clusters of the cuts
   ``k = 1 .. K`` (``K = max_modes``) are the ``2K - 1`` top nodes of the dendrogram.
3. **Number of modes: the best mean silhouette** (Rousseeuw 1987) over the cuts ``k = 2 .. K``,
   computed in torch from the same distance matrix, accepted only when it reaches
   ``min_silhouette`` (default 0.7, "strong structure" in Kaufman and Rousseeuw's reading);
   otherwise one mode. Why 0.7: demos that vary continuously along one direction, the typical
   unimodal case (a lateral offset, an amplitude), split in two with a silhouette of about 0.56
   (Gaussian spread) to 0.63 (uniform spread); variation along several directions scores lower
   still (about 0.31 for an isotropic 2-D spread). Distinct ways around an obstacle score 0.8 and
   more on the generated tasks. Silhouettes need clusters of at least two demos to be informative
   (a singleton scores 0 by convention), so fewer than three demos always give one mode.
4. **Candidates**: the whole set first, then every cluster of the cuts ``k = 2 .. K`` that holds
   at least ``max(1, ceil(min_fraction M))`` demos, deduplicated. For small ``M`` these are the
   top nodes of the tree (with two demos, each is a candidate of its own); for large ``M`` it
   drops stray small groups and never exceeds ``2K - 1`` candidates.
   The candidates do not depend on the chosen number of modes: the model's hazard-based selection
   decides among them, the partition only reports the structure.

Above :data:`LINKAGE_MAX` demos, steps 1-3 run on a stratified subsample of that many (the demos
ranked by their RMS distance to the mean demo, every ``M / LINKAGE_MAX``-th: spread over the set,
free of its order and of rigid motions and units); every other demo then joins, in every cut,
the cluster it is nearest to on average (the linkage's own rule, on ``(M, LINKAGE_MAX)`` distances).
Time and memory are then linear in ``M``.

Outputs do not depend on the order of the demos (apart from ties between merge heights, which
real data do not have): labels are canonical (largest cluster first, ties by smallest member) and
candidates are sorted index tuples in the order (larger first, then lexicographic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from scipy.cluster.hierarchy import leaves_list, linkage
from scipy.spatial.distance import squareform
from torch import Tensor

from ..errors import InputError, NonFiniteInputError

__all__ = ["ModePartition", "discover_modes", "pairwise_rms_distances", "silhouette", "stratified", "LINKAGE_MAX"]

# above this many demos the dendrogram is built on a stratified subsample (module docstring):
# average linkage needs the (M, M) distances, 800 MB at M = 10^4
LINKAGE_MAX = 2000


@dataclass(frozen=True, eq=False)
class ModePartition:
    """Modes found among the successful demos.

    Attributes
    ----------
    labels : LongTensor ``(M,)``
        Mode of each demo, ``0 .. n_modes - 1`` (0 the largest mode), on the demos' device.
    n_modes : int
        Number of modes chosen by the silhouette criterion.
    candidates : tuple of tuple of int
        Groups of demo indices to encode as candidate modes: the whole set first, at most
        ``2 * max_modes - 1`` of them; each tuple sorted, larger groups first.
    score : float
        Best mean silhouette over the cuts ``k = 2 .. max_modes`` (``nan`` when no cut has a
        cluster of two or more demos and at least two clusters, i.e. ``M < 3``).
    silhouettes : tuple of float
        Mean silhouette of the cut into ``k`` clusters for ``k = 2, 3, ...`` (as many as ``M``
        allows, up to ``max_modes``).
    min_silhouette : float
        The threshold ``score`` had to reach for ``n_modes > 1``.
    """

    labels: Tensor
    n_modes: int
    candidates: tuple[tuple[int, ...], ...]
    score: float
    silhouettes: tuple[float, ...]
    min_silhouette: float


def _flat_centred(S: Tensor) -> Tensor:
    """``(M, T n)`` float64 demos less the mean demo."""
    X = S.reshape(S.shape[0], -1).to(torch.float64)
    return X - X.mean(0, keepdim=True)


def _rms(X: Tensor, Y: Tensor, T: int) -> Tensor:
    """``(|X|, |Y|)`` RMS distances per point between rows of ``X`` and ``Y`` (both centred alike)."""
    D2 = torch.addmm((X * X).sum(-1)[:, None] + (Y * Y).sum(-1)[None, :], X, Y.T, alpha=-2.0).clamp_min_(0.0)
    return D2.sqrt_().div_(math.sqrt(T))


def pairwise_rms_distances(S: Tensor) -> Tensor:
    """Per-point RMS distances between resampled demos.

    Parameters
    ----------
    S : Tensor ``(M, T, n)``
        Demos resampled to a common ``T`` (any float dtype, any device).

    Returns
    -------
    Tensor ``(M, M)``
        ``||S_i - S_j||_F / sqrt(T)`` in the demos' units, float64, symmetric, zero diagonal, on
        ``S``'s device.
    """
    X = _flat_centred(S)
    D = _rms(X, X, S.shape[1])
    D = D.add(D.T).mul_(0.5)  # exact symmetry whatever the GEMM's rounding; peak 2 (M, M) buffers
    D.fill_diagonal_(0.0)
    return D


def silhouette(D: Tensor, labels: Tensor, n_clusters: int) -> float:
    """Mean silhouette of a partition, from a distance matrix.

    Parameters
    ----------
    D : Tensor ``(M, M)``
        Pairwise distances (any units).
    labels : LongTensor ``(M,)``
        Cluster of each item, ``0 .. n_clusters - 1``, every cluster non-empty, ``n_clusters >= 2``.
    n_clusters : int
        Number of clusters ``k``.

    Returns
    -------
    float
        ``mean_i (b_i - a_i) / max(a_i, b_i)`` with ``a_i`` the mean distance to the other members
        of ``i``'s cluster and ``b_i`` the smallest mean distance to another cluster; 0 for
        members of singleton clusters (Rousseeuw's convention).
    """
    A = torch.nn.functional.one_hot(labels, n_clusters).to(D.dtype)  # (M, k)
    sums = D @ A  # (M, k): total distance from each item to each cluster
    size = A.sum(0)  # (k,)
    own = size[labels]
    a = sums.gather(1, labels[:, None])[:, 0] / (own - 1.0).clamp_min(1.0)
    mean_to = (sums / size).masked_fill(A.bool(), math.inf)
    b = mean_to.amin(1)
    s = (b - a) / torch.maximum(a, b).clamp_min(torch.finfo(D.dtype).tiny)
    s = torch.where(own > 1, s, torch.zeros_like(s))
    return float(s.mean())


def _top_cuts(D: Tensor, k_max: int) -> list[list[tuple[int, ...]]]:
    """Average-linkage cuts into ``k = 1 .. min(k_max, M)`` clusters (sorted index tuples each).

    Monotone linkage: the cut into ``k + 1`` clusters splits the cluster of the ``k``-cut that was
    merged last. Every dendrogram node covers a contiguous run of ``leaves_list`` (left child
    first), so members are slices of that order and the whole step is ``O(M)`` after the linkage.
    """
    M = D.shape[0]
    if M == 1:
        return [[(0,)]]
    Z = linkage(squareform(D.cpu().numpy(), checks=False), method="average")
    order = leaves_list(Z)

    def size(v: int) -> int:
        return 1 if v < M else int(Z[v - M, 3])

    root = 2 * M - 2
    start = {root: 0}
    active = [root]
    cuts = []
    for _ in range(min(k_max, M)):
        cuts.append(sorted(tuple(sorted(order[start[v]: start[v] + size(v)].tolist())) for v in active))
        v = max(active)  # the highest remaining merge (ids grow with merge height)
        if v < M:
            break
        left, right = int(Z[v - M, 0]), int(Z[v - M, 1])
        start[left], start[right] = start[v], start[v] + size(left)
        active = [u for u in active if u != v] + [left, right]
    return cuts


def stratified(S: Tensor, m: int) -> Tensor:
    """``(m,)`` increasing indices of ``m`` of the demos ``S (M, T, n)`` spread over the set: ranked by
    their RMS distance to the mean demo, every ``M / m``-th (free of the order, of rigid motions and
    of units; ``m <= M``)."""
    X = _flat_centred(S)
    order = torch.argsort((X * X).sum(-1), stable=True)
    pick = order[torch.linspace(0, S.shape[0] - 1, m, dtype=torch.float64, device=S.device).round().long()]
    return torch.sort(pick).values


def _assigned(cuts: list[list[tuple[int, ...]]], S: Tensor, sub: Tensor) -> list[list[tuple[int, ...]]]:
    """The cuts of the subsample ``sub`` extended to every demo of ``S``: each joins the cluster it is
    nearest to on average; the subsample's demos keep theirs. Distances in blocks of
    :data:`LINKAGE_MAX` rows (memory bounded)."""
    M, m = S.shape[0], sub.numel()
    X = _flat_centred(S)
    Xs = X[sub]
    means = []  # per cut: (m, k) one-hot of the subsample's clusters over their sizes
    owns = []
    for cut in cuts:
        own = torch.empty(m, dtype=torch.long, device=S.device)
        for j, members in enumerate(cut):
            own[list(members)] = j
        A = torch.nn.functional.one_hot(own, len(cut)).to(X.dtype)
        means.append(A / A.sum(0))
        owns.append(own)
    labels = [torch.empty(M, dtype=torch.long, device=S.device) for _ in cuts]
    for lo in range(0, M, LINKAGE_MAX):
        Dx = _rms(X[lo: lo + LINKAGE_MAX], Xs, S.shape[1])  # (block, m)
        for lab, A in zip(labels, means, strict=True):
            lab[lo: lo + LINKAGE_MAX] = (Dx @ A).argmin(-1)
    out = []
    for cut, lab, own in zip(cuts, labels, owns, strict=True):
        lab[sub] = own
        out.append(sorted(tuple((lab == j).nonzero()[:, 0].tolist()) for j in range(len(cut))))
    return out


def _labels_of(cut: list[tuple[int, ...]], M: int, device: torch.device) -> Tensor:
    """Canonical labels ``(M,)`` of a cut: largest cluster 0, ties broken by the smallest member."""
    labels = torch.empty(M, dtype=torch.long)
    for j, members in enumerate(sorted(cut, key=lambda c: (-len(c), c[0]))):
        labels[list(members)] = j
    return labels.to(device)


def _check(S: Tensor, max_modes: int, min_fraction: float, min_silhouette: float) -> None:
    if not isinstance(S, Tensor) or S.ndim != 3 or S.shape[0] == 0 or S.shape[1] == 0:
        raise InputError(f"S must be a (M, T, n) tensor with M, T >= 1, got {getattr(S, 'shape', type(S))}")
    if not bool(torch.isfinite(S).all()):
        raise NonFiniteInputError("S holds NaN or infinite values")
    if isinstance(max_modes, bool) or not isinstance(max_modes, int) or max_modes < 1:
        raise InputError(f"max_modes must be a positive int, got {max_modes!r}")
    if not 0.0 <= min_fraction <= 1.0:
        raise InputError(f"min_fraction must lie in [0, 1], got {min_fraction!r}")
    if not -1.0 <= min_silhouette <= 1.0:
        raise InputError(f"min_silhouette must lie in [-1, 1], got {min_silhouette!r}")


def discover_modes(
    S: Tensor,
    *,
    max_modes: int = 6,
    min_fraction: float = 0.05,
    min_silhouette: float = 0.7,
) -> ModePartition:
    """Cluster resampled successful demos into modes and list a bounded set of candidate modes.

    See the module docstring for the criterion and why.

    Parameters
    ----------
    S : Tensor ``(M, T, n)``
        Successful demos resampled to a common ``T`` (positions, any units), ``M >= 1``.
    max_modes : int
        Largest number of modes ``K`` considered; at most ``2K - 1`` candidates.
    min_fraction : float
        A cluster becomes a candidate when it holds at least ``max(1, ceil(min_fraction M))``
        demos (the whole set always does).
    min_silhouette : float
        Smallest best mean silhouette that makes the partition have more than one mode.

    Returns
    -------
    ModePartition

    Raises
    ------
    InputError
        ``S`` not ``(M, T, n)`` with ``M, T >= 1``, or an option out of range.
    NonFiniteInputError
        ``S`` holds NaN or infinity.
    """
    _check(S, max_modes, min_fraction, min_silhouette)
    M = S.shape[0]
    sub = stratified(S, LINKAGE_MAX) if M > LINKAGE_MAX else None
    D = pairwise_rms_distances(S if sub is None else S[sub])
    m = D.shape[0]
    cuts = _top_cuts(D, max_modes)
    # silhouettes of the cuts that have a non-singleton cluster and at least two clusters
    sils = tuple(silhouette(D, _labels_of(cut, m, D.device), len(cut)) for cut in cuts[1:] if len(cut) < m)
    if sub is not None:
        cuts = _assigned(cuts, S, sub)
    best = max(range(len(sils)), key=lambda i: sils[i], default=None)
    score = sils[best] if best is not None else math.nan
    chosen = cuts[best + 1] if best is not None and score >= min_silhouette else cuts[0]
    min_size = max(1, math.ceil(min_fraction * M))
    groups = {c for cut in cuts[1:] for c in cut if len(c) >= min_size} - {cuts[0][0]}
    candidates = (cuts[0][0], *sorted(groups, key=lambda c: (-len(c), c)))
    return ModePartition(
        labels=_labels_of(chosen, M, S.device), n_modes=len(chosen), candidates=candidates,
        score=score, silhouettes=sils, min_silhouette=float(min_silhouette),
    )
