"""Modes of the successful set: candidate groups, hazard points, and the choice among them.

The successful set may succeed in several ways (around an obstacle on either side); GMR
conditioned on time averages such modes into an infeasible middle. With failed demonstrations
and several successful ones, the candidate modes are the groups
:func:`~tlfsd_torch.tlfsd.discovery.discover_modes` offers: the whole set first, then the clusters
of the top cuts of an average-linkage dendrogram (at most ``2 max_modes - 1`` candidates whatever
the number of demos; for ``M <= max_modes`` every node of the dendrogram). Every candidate is
solved in one batch and :func:`select_mode` keeps, per problem, the
largest one whose success-only solution keeps about as far from the *hazard* (the failed-demo
points far from every successful demo) as the best.

Cost. Discovery is one ``(M, M)`` distance matrix and a linkage; the hazard is bounded by
:data:`HAZARD_PAIRS` point-to-point distances whatever ``M``, ``N`` and ``T`` (blocks of at most
:data:`DISTANCE_BLOCK` entries, never the whole matrix), and holds at most :data:`HAZARD_POINTS`
points, so a reproduction's mode choice does not depend on the number of demos.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .discovery import ModePartition, discover_modes, stratified

__all__ = ["discover", "mode_groups", "nearest_distances", "farthest_points", "hazard_points", "select_mode",
           "among_demos", "phase_distances", "failure_side", "set_aside", "largest_near", "phase_quantile",
           "demo_cover", "HAZARD_POINTS", "HAZARD_PAIRS", "DISTANCE_BLOCK", "AMONG_DEMOS", "AMONG_DEMOS_MAX",
           "FAILURE_SIDE", "FAILURE_SIDE_MAX", "SET_ASIDE_ALL"]

# a spatial subsample of the hazard is enough for the mode score
HAZARD_POINTS = 24
# point-to-point distances the hazard may compute (about 0.3 s on one core); below it, exact
HAZARD_PAIRS = 1 << 25
# entries of one block of a distance matrix (32 MiB in float64)
DISTANCE_BLOCK = 1 << 22
# the whole set is kept where its solution is this many times nearer a demo than the hazard (select_mode)
AMONG_DEMOS = 2.0
# a candidate runs on the failure side where, at more than FAILURE_SIDE_MAX of the phases, a failed demo
# is FAILURE_SIDE times nearer than every successful one (same phase; select_mode)
FAILURE_SIDE = 2.0
FAILURE_SIDE_MAX = 0.1
# up to this many (candidate, problem) pairs every candidate is tested at once (set_aside)
SET_ASIDE_ALL = 256
# demos that test compares with at most (a farthest-point cover of the set): reproduce stays independent of M
AMONG_DEMOS_MAX = 64
# a cover of more demos is drawn from a stratified pool of this many (its cost then does not grow with M)
COVER_POOL = 1000


def discover(S: Tensor, selection: str) -> ModePartition | None:
    """The modes of the successful demos ``S (M, T, n)`` (``selection="auto"``, ``M >= 1``), else ``None``."""
    if selection != "auto" or S.shape[0] == 0:
        return None
    return discover_modes(S)


def mode_groups(S: Tensor, F: Tensor, selection: str, partition: ModePartition | None = None
                ) -> list[tuple[int, ...]]:
    """The modes to encode: the whole successful set, then (``selection="auto"``, failed demos
    given, several successful ones) every other candidate of the discovered partition.

    ``S (M, T, n)``, ``F (N, T, n)``; ``partition``: :func:`discover`'s result for ``S`` (computed
    here when needed and not given). Returns member indices per mode (empty list when ``M = 0``).
    """
    if S.shape[0] == 0:
        return []
    if selection == "auto" and F.shape[0] and S.shape[0] > 1:
        part = partition if partition is not None else discover_modes(S)
        return list(part.candidates)
    return [tuple(range(S.shape[0]))]


def nearest_distances(points: Tensor, reference: Tensor, block: int = DISTANCE_BLOCK) -> Tensor:
    """Distance of every point to its nearest reference point, in bounded memory.

    ``points (P, n)``, ``reference (R, n)`` (``R >= 1``); returns ``(P,)``. The ``(P, R)`` matrix is
    visited in blocks of at most ``block`` entries (rows of points, a running minimum over blocks
    of reference columns); both sets are centred on the reference mean first, so that
    ``|x|^2 + |y|^2 - 2 x.y`` cancels at the scale of the spread, not of the offset from the origin.
    The result does not depend on ``block`` up to rounding (a GEMM of a few rows may sum in
    another order than a large one).
    """
    P, R = points.shape[0], reference.shape[0]
    centre = reference.mean(0)
    x_all, y = points - centre, reference - centre
    ysq = (y * y).sum(-1)
    cols = max(1, min(R, block))
    rows = max(1, block // cols)
    out = points.new_empty(P)
    for i in range(0, P, rows):
        x = x_all[i: i + rows]
        best = torch.full((x.shape[0],), math.inf, dtype=x.dtype, device=x.device)
        for j in range(0, R, cols):
            d2 = torch.addmm(ysq[None, j: j + cols], x, y[j: j + cols].T, alpha=-2.0)  # |y|^2 - 2 x.y
            best = torch.minimum(best, d2.amin(1))
        out[i: i + rows] = (best + (x * x).sum(-1)).clamp_min(0.0).sqrt()
    return out


def farthest_points(points: Tensor, k: int, first: int) -> Tensor:
    """Indices of ``k`` of ``points (P, n)`` chosen greedily, each the farthest from those before.

    Starts at index ``first``; returns ``(min(k, P),)`` long (all indices in order when
    ``P <= k``). The greedy k-centre cover (Gonzalez 1985): every point lies within twice the best
    possible covering radius of a chosen one, and the choice depends on the points, not on their
    order (up to exact ties of distances).
    """
    P = points.shape[0]
    if P <= k:
        return torch.arange(P, device=points.device)
    X = points - points[first]  # centred on the first choice: no cancellation in |x|^2 + |y|^2 - 2 x.y there
    sq = (X * X).sum(-1)
    idx = torch.empty(k, dtype=torch.long, device=points.device)
    idx[0] = first
    d2 = sq.clone()  # squared distance to the nearest choice so far
    new = torch.empty_like(sq)
    for i in range(1, k):
        j = d2.argmax()
        idx[i] = j
        torch.addmv(sq, X, X[j], alpha=-2.0, out=new)
        torch.minimum(d2, new.add_(sq[j]), out=d2)
    return idx


def hazard_points(S: Tensor, F: Tensor, max_pairs: int = HAZARD_PAIRS, block: int = DISTANCE_BLOCK) -> Tensor | None:
    """Failed-demo points far from every successful demo: where the failed ones went wrong.

    ``S (M, T, n)``, ``F (N, T, n)``. Returns ``(H, n)`` points (data units, ``H <=``
    :data:`HAZARD_POINTS`) or ``None`` without failed demos. A failed point is kept when its
    distance to the nearest successful point exceeds half the largest such distance; with no
    successful demos every failed point is a hazard (not subsampled). The kept points are
    subsampled by :func:`farthest_points` from the one farthest from success (a cover of the
    hazard, whatever the order of the demos).

    Bounded cost: at most ``max_pairs`` distances. Beyond it the failed points are first
    subsampled the same way (from the one farthest from their mean) to ``max_pairs // (M T)``
    points, and where that would leave fewer than ``16 HAZARD_POINTS``, every demo's successful
    points are also thinned to every ``s``-th phase and the last (a distance then overestimates
    by at most the length of ``s / 2`` resampling steps). Below the bound the result is exact.
    ``block``: of :func:`nearest_distances`.
    """
    if F.shape[0] == 0:
        return None
    n = F.shape[-1]
    fp = F.reshape(-1, n)
    if S.shape[0] == 0:
        return fp
    min_queries = 16 * HAZARD_POINTS
    T = S.shape[1]
    stride = max(1, math.ceil(S.shape[0] * T * min(fp.shape[0], min_queries) / max_pairs))
    phases = torch.arange(0, T, stride, device=S.device)
    if stride > 1 and int(phases[-1]) != T - 1:
        phases = torch.cat([phases, phases.new_tensor([T - 1])])  # every dropped point within stride / 2 steps
    sp = (S[:, phases] if stride > 1 else S).reshape(-1, n)
    queries = max(1, max_pairs // sp.shape[0])
    if fp.shape[0] > queries:
        far = int(((fp - fp.mean(0)) ** 2).sum(-1).argmax())
        fp = fp[farthest_points(fp, queries, far)]
    d = nearest_distances(fp, sp, block)
    keep = d > 0.5 * d.max()
    if not keep.any():
        keep = torch.ones_like(keep)
    hz, dk = fp[keep], d[keep]
    return hz[farthest_points(hz, HAZARD_POINTS, int(dk.argmax()))]


def select_mode(B0: Tensor, BK: Tensor, cv: Tensor, hazard: Tensor | None, mode_size: Tensor,
                successful: Tensor | None = None, failed: Tensor | None = None) -> Tensor:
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
    successful : Tensor, optional
        ``(M', T, n)`` the resampled successful demos (candidate 0 is all of them), or a cover of
        them (:func:`demo_cover`, what the model passes: the cost then does not depend on ``M``).
        Given, the whole set is kept wherever its solution runs where the demos went (below).
    failed : Tensor, optional
        ``(N', T, n)`` the resampled failed demos (or a cover of them); with ``successful``,
        candidates that run on the failure side (:func:`failure_side`) are set aside (below).

    Returns
    -------
    Tensor
        ``(R,)`` long: the chosen candidate.

        0. *Not beside a failure.* A candidate whose solution runs on the failure side
           (:func:`failure_side`: nearer a failed demo than every successful one at the same
           phase, by 2x at more than 10% of the phases) is set aside where some candidate does
           not; then the rules below choose among the others. Why: the hazard points hold only
           the failed points far from every successful demo, so a failed demo that took a
           successful route a little too close (a near miss: MetaWorld's crowd pushing the puck
           round a wall's end) is invisible to them, and the whole set's mean, running between
           two ways round, passed right beside it.
        1. *The whole set where it runs among the demos.* At (a subsample of) the phases, the
           whole set's solution is compared with the nearest successful demo *at the same phase*
           (``d_s``) and the nearest hazard point (``d_h``); where ``d_h >= 2 d_s`` at 90% of
           the phases (:data:`AMONG_DEMOS`), candidate 0 wins. Why: the relative score below
           cannot tell one bundle of demos with a stray one from two ways round an obstacle
           with the mean between them (both put a subset ahead of the whole set); the mean of
           two ways round runs where no demo went, and there the failures are about as near as
           the demos (measured on ``heldout.py``'s multimodal tasks whose whole-set
           reproduction hits the box: at most 1.4), while a bundle's mean keeps among its demos
           (PointMaze's round-the-U people: 2.7 and more, where the relative score took a
           corner-cutting pair in a third of the episodes).
        2. Otherwise the score: the 10% quantile over the phases of the distance to the nearest
           hazard point, so that the closest approaches count. The largest mode whose score is
           within 80% of the best wins (more demos, better statistics; a mode is split off only
           when the whole set's reproduction runs clearly closer to the hazard).
    """
    C = B0.shape[0]
    R = cv.shape[0]
    if C == 1 or hazard is None:
        return torch.zeros(R, dtype=torch.long, device=cv.device)
    T, n, kn = BK.shape[1], BK.shape[2], BK.shape[3]
    cv = cv.detach()  # a discrete choice: nothing to differentiate (and the distances write in place)
    step = max(1, T // 20)  # the score needs the shape, not every point
    B0s, BKs = B0[:, ::step].reshape(C, -1, 1), BK[:, ::step].reshape(C, -1, kn)
    Ts = B0s.shape[1] // n
    centre = hazard.mean(0)  # the cancellation in |x|^2 + |h|^2 - 2 x.h at the hazard's scale (float32)
    hz = hazard - centre
    X = (B0s + BKs @ cv.T).reshape(C, Ts, n, R).transpose(2, 3).reshape(-1, n) - centre  # (C Ts R, n)
    ones = X.new_ones(n)  # |x|^2 as a matrix-vector product: a row sum over n <= 3 is ten times slower
    d = (_nearest_sq(X, hz) + X.square() @ ones).clamp(min=0).sqrt().reshape(C, Ts, R)
    score = phase_quantile(d, 0.1, 1)  # (C, R)
    Xc = X.reshape(C, Ts, R, n) + centre  # (C, Ts, R, n)
    if successful is not None and failed is not None and failed.shape[0]:
        score = set_aside(Xc, score, mode_size, successful[:, ::step], failed[:, ::step])
    chosen = largest_near(score, mode_size)
    if successful is None or not bool(chosen.any()):  # nothing to overturn
        return chosen
    among = among_demos(Xc[0], successful[:, ::step], d[0]) & (score[0] > -math.inf)
    return torch.where(among, torch.zeros_like(chosen), chosen)


def _nearest_sq(X: Tensor, hz: Tensor) -> Tensor:
    """``min_h (|h|^2 - 2 x.h)`` for every row of ``X (P, n)`` against ``hz (H, n)``, ``(P,)``.

    Laid out ``(H, block)`` and reduced over the first axis, in blocks of about 2^18 entries: a
    minimum across rows is elementwise (vectorised) and the block stays in cache; a reduction over
    a last axis of ``H`` ~ 24 is not (twice the time of the plain ``addmm(...).amin(-1)``).
    """
    hh = (hz * hz).sum(-1)[:, None]  # (H, 1)
    P = X.shape[0]
    b = max(1024, (1 << 18) // max(1, hz.shape[0]))
    out = X.new_empty(P)
    for i in range(0, P, b):
        torch.amin(torch.addmm(hh, hz, X[i: i + b].T, alpha=-2.0), 0, out=out[i: i + b])
    return out


def set_aside(X: Tensor, score: Tensor, mode_size: Tensor, S: Tensor, F: Tensor) -> Tensor:
    """``score (C, R)`` with ``-inf`` for the candidates :func:`select_mode`'s rule 0 sets aside.

    ``X (C, Ts, R, n)`` the candidates' solutions, ``S``, ``F`` the successful and failed demos at the
    same ``Ts`` phases. With many problems and candidates only those that could win are tested (the
    one the rules would choose, the best-scoring one, again after each set-aside, and the whole set,
    which rule 1 may restore): the same choice as testing all of them (the winner, the best score and
    the whole set are then verified), at about ``2 R`` tests instead of ``C R``.
    """
    C, Ts, R, n = X.shape
    if C * R <= SET_ASIDE_ALL or C <= 3:  # one batched test of every candidate costs less than a loop
        aside = _beside_failure(X.transpose(0, 1).reshape(Ts, C * R, n), S, F).reshape(C, R)
    else:
        ar = torch.arange(R, device=score.device)
        tested = torch.zeros(C, R, dtype=torch.bool, device=score.device)
        aside = torch.zeros_like(tested)
        for _ in range(C):
            live = torch.where(aside, torch.full_like(score, -math.inf), score)
            want = torch.zeros_like(tested)
            want[0] = True
            want[largest_near(live, mode_size), ar] = True
            want[live.argmax(0), ar] = True
            c, r = (want & ~tested).nonzero(as_tuple=True)
            if c.numel() == 0:
                break
            tested[c, r] = True
            aside[c, r] = _beside_failure(X[c, :, r].transpose(0, 1), S, F)
    aside &= ~aside.all(0, keepdim=True)  # where every candidate is beside a failure, none is set aside
    return torch.where(aside, torch.full_like(score, -math.inf), score)


def _beside_failure(X: Tensor, S: Tensor, F: Tensor) -> Tensor:
    """:func:`failure_side` of the solutions ``X (Ts, P, n)`` against ``S (M, Ts, n)`` and ``F (N, Ts, n)``:
    ``(P,)`` bool, both sets' phase distances from one ``cdist`` per block."""
    Ts, P = X.shape[0], X.shape[1]
    D = torch.cat([S, F]).transpose(0, 1)  # (Ts, M + N, n)
    M = S.shape[0]
    rows = max(1, DISTANCE_BLOCK // (Ts * D.shape[1]))
    out = torch.empty(P, dtype=torch.bool, device=X.device)
    for i in range(0, P, rows):
        d = torch.cdist(X[:, i: i + rows], D, compute_mode="donot_use_mm_for_euclid_dist")  # (Ts, p, M + N)
        out[i: i + rows] = failure_side(d[..., :M].amin(-1), d[..., M:].amin(-1))
    return out


def phase_quantile(x: Tensor, q: float, dim: int) -> Tensor:
    """``x.quantile(q, dim)`` (linear interpolation) from the ``k`` smallest values: ``topk`` of a few
    is half the cost of ``quantile``'s sort for the short phase axes here, the same numbers."""
    n = x.shape[dim]
    pos = q * (n - 1)
    lo = min(math.floor(pos), n - 1)
    v = torch.topk(x, min(lo + 2, n), dim=dim, largest=False, sorted=True).values
    a = v.narrow(dim, lo, 1).squeeze(dim)
    if lo + 1 >= n:
        return a
    return torch.lerp(a, v.narrow(dim, lo + 1, 1).squeeze(dim), pos - lo)


def largest_near(score: Tensor, mode_size: Tensor) -> Tensor:
    """``(R,)`` the largest candidate whose ``score (C, R)`` is within 80% of the best, then the best
    score among those (compared in turn, not as ``size * 1e6 + score``: in float32 that sum drops the score)."""
    near = score >= 0.8 * score.amax(0, keepdim=True)
    size = torch.where(near, mode_size[:, None].to(score.dtype), torch.full_like(score, -math.inf))
    largest = near & (size == size.amax(0, keepdim=True))
    return torch.where(largest, score, torch.full_like(score, -math.inf)).argmax(0)


def demo_cover(S: Tensor, k: int = AMONG_DEMOS_MAX) -> Tensor:
    """At most ``k`` of the demos ``S (M, T, n)``: all of them when ``M <= k``, else a
    farthest-point cover (:func:`farthest_points` on the whole paths, from the demo farthest from
    the mean path; above :data:`COVER_POOL` demos, of a stratified pool of that many), so that
    :func:`among_demos` costs the same whatever ``M``. A nearest-demo
    distance to the cover overestimates the one to the demos it covers by at most its radius: with
    many demos the test can only fall back to the relative score more often, never keep the whole
    set where all demos would not."""
    M = S.shape[0]
    if M <= k:
        return S
    if M > COVER_POOL:  # the cover of a stratified pool (discovery.stratified): bounded cost
        S = S[stratified(S, COVER_POOL)]
        M = COVER_POOL
    flat = S.reshape(M, -1)
    first = int(((flat - flat.mean(0)) ** 2).sum(-1).argmax())
    return S[farthest_points(flat, k, first)]


def phase_distances(X: Tensor, S: Tensor) -> Tensor:
    """Distance of every solution point to the nearest demo *at the same phase*, ``(Ts, R)``.

    ``X (Ts, R, n)``: ``R`` solutions at ``Ts`` phases; ``S (M, Ts, n)``: demos at the same
    phases. Exact differences (no ``|x|^2 + |y|^2 - 2 x.y`` cancellation), in blocks of at most
    :data:`DISTANCE_BLOCK` entries.
    """
    Ts, R = X.shape[0], X.shape[1]
    St = S.transpose(0, 1)  # (Ts, M, n)
    rows = max(1, DISTANCE_BLOCK // (Ts * St.shape[1]))
    d = X.new_empty(Ts, R)
    for i in range(0, R, rows):
        d[:, i: i + rows] = torch.cdist(X[:, i: i + rows], St, compute_mode="donot_use_mm_for_euclid_dist").amin(-1)
    return d


def among_demos(X: Tensor, S: Tensor, d_hazard: Tensor, ratio: float | None = None) -> Tensor:
    """Whether a solution runs where the successful demos went rather than where the failures did.

    ``X (Ts, R, n)``: ``R`` solutions at ``Ts`` phases; ``S (M, Ts, n)``: the successful demos at
    the same phases; ``d_hazard (Ts, R)``: each point's distance to the nearest hazard point.
    Returns ``(R,)`` bool: at 90% of the phases the nearest demo at that phase is at most
    ``1 / ratio`` as far as the hazard (default :data:`AMONG_DEMOS`); the demo distances are
    :func:`phase_distances`.
    """
    ratio = AMONG_DEMOS if ratio is None else float(ratio)
    d_s = phase_distances(X, S)
    # finite where d_s = 0 (through a demo point), so that the quantile's interpolation stays a number
    big = torch.finfo(d_s.dtype).max
    rel = (d_hazard / d_s.clamp_min(torch.finfo(d_s.dtype).tiny)).clamp(max=big)
    return phase_quantile(rel, 0.1, 0) >= ratio


def failure_side(d_s: Tensor, d_f: Tensor) -> Tensor:
    """Whether solutions run where failed demos went, beside the successful ones: ``(...)`` bool.

    ``d_s, d_f (Ts, ...)``: each point's distance to the nearest successful and the nearest failed
    demo at the same phase (:func:`phase_distances`). True where at more than
    :data:`FAILURE_SIDE_MAX` of the phases the nearest failed demo is :data:`FAILURE_SIDE` times
    nearer than every successful one: a near miss the hazard points cannot see (a failed demo
    that took a successful route too close lies near successful demos, so it holds no hazard
    point), or a mean of several ways round where a failure went.
    """
    return ((FAILURE_SIDE * d_f < d_s).to(d_s.dtype).mean(0)) > FAILURE_SIDE_MAX
