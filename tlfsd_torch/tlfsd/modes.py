"""Modes of the successful set: candidate clusters, hazard points, and the choice among them.

The successful set may succeed in several ways (around an obstacle on either side); GMR
conditioned on time averages such modes into an infeasible middle. With failed demonstrations
and several successful ones, every node of an average-linkage dendrogram of the successful demos
is a candidate mode (mode 0 is always the whole set). Every candidate is solved in one batch and
:func:`select_mode` keeps, per problem, the largest one whose success-only solution keeps about
as far from the *hazard* (the failed-demo points far from every successful demo) as the best.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["mode_candidates", "mode_groups", "hazard_points", "select_mode", "HAZARD_POINTS"]

# a spatial subsample of the hazard is enough for the mode score
HAZARD_POINTS = 24


def mode_candidates(S: Tensor) -> list[tuple[int, ...]]:
    """Clusters of successful demos ``S (M, T, n)``: every node of an average-linkage dendrogram.

    Returns the member indices of every cluster, unique, in dendrogram order (leaves first).
    """
    from scipy.cluster.hierarchy import linkage

    M = S.shape[0]
    X = S.reshape(M, -1).cpu().numpy()
    Z = linkage(X / math.sqrt(S.shape[1]), method="average")
    clusters: list[tuple[int, ...]] = [(i,) for i in range(M)]
    for a, b, _, _ in Z:
        clusters.append(tuple(sorted(clusters[int(a)] + clusters[int(b)])))
    return list(dict.fromkeys(clusters))


def mode_groups(S: Tensor, F: Tensor, selection: str) -> list[tuple[int, ...]]:
    """The modes to encode: the whole successful set, then (``selection="auto"``, failed demos
    given, several successful ones) every other candidate of :func:`mode_candidates`.

    ``S (M, T, n)``, ``F (N, T, n)``; returns member indices per mode (empty list when ``M = 0``).
    """
    if S.shape[0] == 0:
        return []
    groups = [tuple(range(S.shape[0]))]
    if selection == "auto" and F.shape[0] and S.shape[0] > 1:
        groups += [g for g in mode_candidates(S) if g != groups[0]]
    return groups


def hazard_points(S: Tensor, F: Tensor) -> Tensor | None:
    """Failed-demo points far from every successful demo: where the failed ones went wrong.

    ``S (M, T, n)``, ``F (N, T, n)``. Returns ``(H, n)`` points (data units, ``H <=``
    :data:`HAZARD_POINTS` after subsampling) or ``None`` without failed demos. A failed point is
    kept when its distance to the nearest successful point exceeds half the largest such
    distance; with no successful demos every failed point is a hazard (not subsampled).
    """
    if F.shape[0] == 0:
        return None
    n = F.shape[-1]
    fp = F.reshape(-1, n)
    if S.shape[0] == 0:
        return fp
    d = torch.cdist(fp, S.reshape(-1, n)).min(1).values
    keep = d > 0.5 * d.max()
    hz = fp[keep] if keep.any() else fp
    if hz.shape[0] > HAZARD_POINTS:
        hz = hz[torch.linspace(0, hz.shape[0] - 1, HAZARD_POINTS).round().long()]
    return hz


def select_mode(B0: Tensor, BK: Tensor, cv: Tensor, hazard: Tensor | None, mode_size: Tensor) -> Tensor:
    """Among candidate modes, the one whose success-only solution keeps farthest from the hazard.

    Parameters
    ----------
    B0, BK : Tensor
        ``(C, T, n)`` and ``(C, T, n, k n)``: each candidate's affine solution at ``eta = 0``.
    cv : Tensor
        ``(R, k n)`` constraint values of ``R`` problems.
    hazard : Tensor or None
        ``(H, n)`` hazard points (:func:`hazard_points`).
    mode_size : Tensor
        ``(C,)`` number of demos of every candidate.

    Returns
    -------
    Tensor
        ``(R,)`` long: the chosen candidate. Score: the 10% quantile over (a subsample of) time of
        the distance to the nearest hazard point, so that the closest approaches count. The
        largest mode whose score is within 80% of the best wins (more demos, better statistics; a
        mode is split off only when the whole set's reproduction runs clearly closer to the
        hazard).
    """
    C = B0.shape[0]
    R = cv.shape[0]
    if C == 1 or hazard is None:
        return torch.zeros(R, dtype=torch.long, device=cv.device)
    T, n, kn = BK.shape[1], BK.shape[2], BK.shape[3]
    step = max(1, T // 20)  # the score needs the shape, not every point
    B0s, BKs = B0[:, ::step].reshape(C, -1, 1), BK[:, ::step].reshape(C, -1, kn)
    Ts = B0s.shape[1] // n
    X = (B0s + BKs @ cv.T).reshape(C, Ts, n, R).transpose(2, 3).reshape(-1, n)  # (C Ts R, n)
    d2 = torch.addmm((hazard * hazard).sum(-1)[None], X, hazard.T, alpha=-2.0)  # |h|^2 - 2 x.h
    d = (d2.amin(-1) + (X * X).sum(-1)).clamp(min=0).sqrt().reshape(C, Ts, R)
    score = d.quantile(0.1, dim=1)  # (C, R)
    best = score.amax(0, keepdim=True)
    near = score >= 0.8 * best
    pref = torch.where(near, mode_size[:, None] * 1e6 + score, torch.full_like(score, -math.inf))
    return pref.argmax(0)
