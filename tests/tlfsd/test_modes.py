"""The mode choice (tlfsd_torch.tlfsd.modes.select_mode, among_demos) against direct computations."""


import math

import numpy as np
import torch

from tlfsd_torch.tlfsd.modes import (
    AMONG_DEMOS,
    AMONG_DEMOS_MAX,
    FAILURE_SIDE,
    FAILURE_SIDE_MAX,
    among_demos,
    demo_cover,
    failure_side,
    phase_distances,
    select_mode,
)


def _direct_q10(X, S, d_h):
    """By loops in numpy, per solution: the 10% quantile over the phases of d_hazard / d_nearest_demo."""
    X, S, d_h = X.numpy(), S.numpy(), d_h.numpy()
    out = []
    for r in range(X.shape[1]):
        rel = []
        for k in range(X.shape[0]):
            d_s = min(np.linalg.norm(X[k, r] - S[m, k]) for m in range(S.shape[0]))
            rel.append(d_h[k, r] / d_s)
        out.append(np.quantile(rel, 0.1))
    return np.array(out)


def test_among_demos_equals_a_direct_loop():
    g = torch.Generator().manual_seed(3)
    X = torch.randn(20, 30, 3, generator=g, dtype=torch.float64)
    S = torch.randn(6, 20, 3, generator=g, dtype=torch.float64)
    d_h = torch.rand(20, 30, generator=g, dtype=torch.float64) * 4
    q10 = _direct_q10(X, S, d_h)
    for ratio in (np.median(q10), np.quantile(q10, 0.2), np.quantile(q10, 0.8), AMONG_DEMOS):
        np.testing.assert_array_equal(among_demos(X, S, d_h, ratio).numpy(), q10 >= ratio)
    assert 0 < (q10 >= np.median(q10)).sum() < 30
    # a solution on a demo is among the demos wherever the hazard is not
    X[:, 0] = S[0]
    assert bool(among_demos(X, S, d_h + 1e-3)[0])


def _lines(heights, T=50):
    """2-D paths from x = 0 to 1 at the given heights: ``(len(heights), T, 2)``."""
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    return torch.stack([torch.stack([t, torch.full_like(t, h)], -1) for h in heights])


def _choose(S, members, hazard):
    """select_mode on candidates whose solutions are their members' mean paths (no constraints)."""
    return _choose_with(S, members, hazard, S)


def test_whole_bundle_is_kept_where_the_relative_score_would_split_it():
    # four people close together above the hazard and one higher: the relative score takes the
    # pair of the two highest, but the whole set's mean runs among the people
    S = _lines([1.0, 1.05, 1.1, 1.15, 1.6])
    members = [(0, 1, 2, 3, 4), (3, 4), (0,), (1,), (2,), (3,), (4,)]
    hazard = torch.tensor([[0.2, 0.0], [0.5, 0.0], [0.8, 0.0]], dtype=torch.float64)
    sizes = torch.tensor([len(m) for m in members])
    B0 = torch.stack([S[list(m)].mean(0) for m in members])
    BK = torch.zeros(*B0.shape, 2, dtype=S.dtype)
    cv = torch.zeros(1, 2, dtype=S.dtype)
    assert int(select_mode(B0, BK, cv, hazard, sizes)[0]) != 0  # the relative rule alone splits it
    assert _choose(S, members, hazard) == 0


def test_two_ways_round_are_still_split():
    # two people above the hazard and two below: the whole set's mean runs through the hazard
    S = _lines([1.0, 1.1, -1.0, -1.1])
    members = [(0, 1, 2, 3), (0, 1), (2, 3), (0,), (1,), (2,), (3,)]
    hazard = torch.tensor([[0.2, 0.0], [0.5, 0.02], [0.8, -0.02]], dtype=torch.float64)
    assert _choose(S, members, hazard) in (1, 2)
    # the ratio is unitless: the same choice at another scale
    assert _choose(S * 1e3, members, hazard * 1e3) in (1, 2)
    assert AMONG_DEMOS > 1


def test_demo_cover_is_bounded_order_free_and_keeps_the_bundle():
    few = _lines([1.0, 1.1, 1.2])
    assert demo_cover(few) is few
    g = torch.Generator().manual_seed(5)
    heights = torch.cat([1.0 + 0.2 * torch.rand(199, generator=g, dtype=torch.float64),
                         torch.tensor([1.6], dtype=torch.float64)])
    S = _lines(heights.tolist())
    cover = demo_cover(S)
    assert cover.shape == (AMONG_DEMOS_MAX, *S.shape[1:])
    assert torch.isclose(cover[:, 0, 1], torch.tensor(1.6, dtype=S.dtype)).any()  # the stray is in it
    perm = torch.randperm(S.shape[0], generator=g)
    key = lambda C: sorted(C[:, 0, 1].tolist())  # noqa: E731
    assert key(demo_cover(S[perm])) == key(cover)
    # the whole bundle is still kept when the test sees only the cover
    hazard = torch.tensor([[0.2, 0.0], [0.5, 0.0], [0.8, 0.0]], dtype=torch.float64)
    members = [tuple(range(200)), (199,), (0, 1)]
    assert _choose_with(S, members, hazard, cover) == 0


def _choose_with(S, members, hazard, demos):
    B0 = torch.stack([S[list(m)].mean(0) for m in members])
    BK = torch.zeros(*B0.shape, 2, dtype=S.dtype)
    sizes = torch.tensor([len(m) for m in members])
    return int(select_mode(B0, BK, torch.zeros(1, 2, dtype=S.dtype), hazard, sizes, demos)[0])


def _direct_failure_side(X, S, F):
    """By loops in numpy: at more than 10% of the phases a failed demo 2x nearer than every successful one."""
    X, S, F = X.numpy(), S.numpy(), F.numpy()
    out = []
    for r in range(X.shape[1]):
        hits = 0
        for k in range(X.shape[0]):
            d_s = min(np.linalg.norm(X[k, r] - S[m, k]) for m in range(S.shape[0]))
            d_f = min(np.linalg.norm(X[k, r] - F[m, k]) for m in range(F.shape[0]))
            hits += 2 * d_f < d_s
        out.append(hits / X.shape[0] > 0.1)
    return np.array(out)


def test_failure_side_equals_a_direct_loop():
    g = torch.Generator().manual_seed(4)
    X = torch.randn(20, 40, 3, generator=g, dtype=torch.float64)
    S = torch.randn(5, 20, 3, generator=g, dtype=torch.float64)
    F = torch.randn(3, 20, 3, generator=g, dtype=torch.float64) * 1.5
    got = failure_side(phase_distances(X, S), phase_distances(X, F)).numpy()
    want = _direct_failure_side(X, S, F)
    np.testing.assert_array_equal(got, want)
    assert 0 < want.sum() < 40  # both outcomes occur
    assert FAILURE_SIDE > 1 and 0 < FAILURE_SIDE_MAX < 1


def test_whole_set_beside_a_near_miss_is_set_aside():
    # three people round one side of a wall's end (height 1.0-1.1), two round the other (-1.0):
    # the whole set's mean runs at about 0.2, right where a failed demo took the first route too
    # close (0.25); the hazard (a failed demo straight through, far from everyone) cannot see it
    S = _lines([1.0, 1.05, 1.1, -1.0, -1.05])
    members = [(0, 1, 2, 3, 4), (0, 1, 2), (3, 4), (0,), (1,), (2,), (3,), (4,)]
    hazard = torch.tensor([[0.2, -3.0], [0.5, -3.0], [0.8, -3.0]], dtype=torch.float64)
    B0 = torch.stack([S[list(m)].mean(0) for m in members])
    BK = torch.zeros(*B0.shape, 2, dtype=S.dtype)
    sizes = torch.tensor([len(m) for m in members])
    cv = torch.zeros(1, 2, dtype=S.dtype)
    assert int(select_mode(B0, BK, cv, hazard, sizes, S)[0]) == 0  # without the failed demos: the whole set
    F = _lines([0.25, -3.0])
    chosen = int(select_mode(B0, BK, cv, hazard, sizes, S, F)[0])
    assert chosen == 1  # the larger way round, clear of the near miss
    # unitless and free of the origin
    assert int(select_mode(B0 * 1e3 + 7, BK, cv, hazard * 1e3 + 7, sizes, S * 1e3 + 7, F * 1e3 + 7)[0]) == 1
    # failed demos far from every candidate change nothing
    assert int(select_mode(B0, BK, cv, hazard, sizes, S, _lines([-3.0, 3.0]))[0]) == 0


def test_set_aside_tests_few_candidates_and_chooses_as_testing_all():
    for R in (20, 200):  # every candidate at once (C R <= SET_ASIDE_ALL), and the candidates that could win
        _check_set_aside(6, 20, R)


def _check_set_aside(C, Ts, R):
    from tlfsd_torch.tlfsd.modes import largest_near, set_aside

    g = torch.Generator().manual_seed(8 + R)
    X = torch.randn(C, Ts, R, 2, generator=g, dtype=torch.float64)
    S = torch.randn(4, Ts, 2, generator=g, dtype=torch.float64)
    F = torch.randn(3, Ts, 2, generator=g, dtype=torch.float64) * 1.3
    score = torch.rand(C, R, generator=g, dtype=torch.float64)
    sizes = torch.tensor([6, 3, 3, 1, 1, 1])
    every = failure_side(phase_distances(X.transpose(0, 1).reshape(Ts, C * R, 2), S),
                         phase_distances(X.transpose(0, 1).reshape(Ts, C * R, 2), F)).reshape(C, R)
    assert 0 < int(every.sum()) < C * R
    every &= ~every.all(0, keepdim=True)
    full = torch.where(every, torch.full_like(score, -math.inf), score)
    few = set_aside(X, score, sizes, S, F)
    torch.testing.assert_close(largest_near(few, sizes), largest_near(full, sizes), rtol=0, atol=0)
    torch.testing.assert_close(few[0] > -math.inf, full[0] > -math.inf, rtol=0, atol=0)  # the whole set, for rule 1


def test_quantile_equals_torch_quantile():
    from tlfsd_torch.tlfsd.modes import phase_quantile

    g = torch.Generator().manual_seed(9)
    for shape, dim in (((7, 20, 30), 1), ((20, 5), 0), ((1, 3), 1), ((4, 1), 0)):
        x = torch.rand(*shape, generator=g, dtype=torch.float64)
        for q in (0.0, 0.1, 0.5, 0.93, 1.0):
            torch.testing.assert_close(phase_quantile(x, q, dim), x.quantile(q, dim=dim), rtol=0, atol=1e-15)


def test_demo_cover_of_many_demos_comes_from_a_stratified_pool_free_of_order(monkeypatch):
    import tlfsd_torch.tlfsd.modes as modes_mod

    gen = torch.Generator().manual_seed(3)
    S = torch.randn(300, 20, 2, generator=gen, dtype=torch.float64).cumsum(1)
    full = modes_mod.demo_cover(S, 8)
    monkeypatch.setattr(modes_mod, "COVER_POOL", 100)
    pooled = modes_mod.demo_cover(S, 8)
    assert pooled.shape == (8, 20, 2)
    assert all(bool((S == c).all((1, 2)).any()) for c in pooled)  # demos of the set
    perm = torch.randperm(300, generator=gen)
    again = modes_mod.demo_cover(S[perm], 8)
    assert torch.equal(again, pooled)  # free of the order
    monkeypatch.setattr(modes_mod, "COVER_POOL", 300)
    assert torch.equal(modes_mod.demo_cover(S, 8), full)  # at most the pool: the plain cover
