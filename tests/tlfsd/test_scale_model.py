"""The model at dataset sizes: bounded modes and hazard, order independence, mode labels, progress."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from sklearn.metrics import adjusted_rand_score

from tlfsd_torch import TLFSD
from tlfsd_torch.preprocess import as_demo_set
from tlfsd_torch.tasks import make_task
from tlfsd_torch.tasks.scale_tasks import make_scale_task
from tlfsd_torch.tlfsd.discovery import discover_modes
from tlfsd_torch.tlfsd.modes import HAZARD_POINTS, farthest_points, hazard_points, nearest_distances
from tlfsd_torch.tlfsd.progress import FIT_STEPS, FitProgress


def _starts(task, k=5):
    """``k`` demonstrated starts and the goal of a scale task, as batched constraints."""
    S = torch.as_tensor(np.stack([x[0] for x in task.successful[:k]]))
    return {0: S, -1: torch.as_tensor(task.goal)}


def _partition(labels):
    labels = np.asarray(labels)
    return {frozenset(np.flatnonzero(labels == j).tolist()) for j in np.unique(labels)}


# ---------------------------------------------------------------------- order of the demos
def _permuted_fit(successful, failed, seed, **kw):
    rng = np.random.default_rng(seed)
    ps, pf = rng.permutation(len(successful)), rng.permutation(len(failed))
    a = TLFSD(**kw).fit(successful, failed)
    b = TLFSD(**kw).fit([successful[i] for i in ps], [failed[i] for i in pf])
    return a, b, ps


@pytest.mark.parametrize("case", ["multimodal-2d", "hazard-3d", "scale-12", "scale-40-7d"])
def test_fit_does_not_depend_on_the_order_of_the_demos(case):
    if case.startswith("scale"):
        M, n = (12, 3) if case == "scale-12" else (40, 7)
        task = make_scale_task(M, n, 3 if n == 7 else 2, seed=M + n)
        cons, kw = _starts(task), {"n_points": 50}
    else:
        kind, n = case.split("-")
        task = make_task(kind, 3, n=int(n[0]))
        cons, kw = dict(task.constraints), {}
    a, b, ps = _permuted_fit(task.successful, task.failed, 0, **kw)
    Xa, ia = a.reproduce(cons, return_info=True)
    Xb, ib = b.reproduce(cons, return_info=True)
    # equal up to the EM's rounding: a permutation reorders the rows whose sums EM takes, which moves the GMR
    # means by ~1e-14 relative and a reproduction by up to ~1e-12 relative (9.6e-10 on a task of scale 1000)
    scale = max(1.0, float(a.successful_.abs().max()))
    torch.testing.assert_close(Xb, Xa, rtol=0, atol=1e-9 * scale)
    # the same modes (as sets of demos) and the same chosen one
    assert {frozenset(m) for m in a.modes_} == {frozenset(int(ps[i]) for i in m) for m in b.modes_}
    chosen_a = ia["mode_members"] if isinstance(ia["mode_members"], list) else [ia["mode_members"]]
    chosen_b = ib["mode_members"] if isinstance(ib["mode_members"], list) else [ib["mode_members"]]
    assert [set(m) for m in chosen_a] == [{int(ps[i]) for i in m} for m in chosen_b]
    original = np.empty(len(ps), dtype=np.int64)
    original[ps] = b.mode_labels_.numpy()
    assert _partition(original) == _partition(a.mode_labels_.numpy())


# ---------------------------------------------------------------------- mode discovery through the model
@pytest.mark.parametrize("M,n_dims,n_modes", [(10, 3, 2), (30, 3, 3), (30, 7, 2), (60, 7, 3)])
def test_model_discovers_the_true_modes(M, n_dims, n_modes):
    task = make_scale_task(M, n_dims, n_modes, seed=1000 + M + n_dims + n_modes)
    m = TLFSD(n_points=50).fit(task.successful, task.failed)
    labels = m.mode_labels_
    assert labels.dtype == torch.long and labels.shape == (M,)
    assert adjusted_rand_score(task.labels, labels.numpy()) >= 0.9
    # bounded candidates; every true mode is one of them
    assert len(m.modes_) <= 2 * 6 - 1
    truth = {frozenset(np.flatnonzero(task.labels == j).tolist()) for j in range(n_modes)}
    assert truth <= {frozenset(g) for g in m.modes_}
    # the reproductions from the demonstrated starts clear the obstacle
    X = m.reproduce(_starts(task, 10)).numpy()
    assert not any(task.hits_box(x) for x in X)


def test_mode_labels_follow_the_settings():
    task = make_scale_task(12, 3, 2, seed=3)
    m = TLFSD(n_points=40).fit(task.successful)  # no failed demos: one mode encoded, the labels still found
    assert len(m.modes_) == 1
    assert adjusted_rand_score(task.labels, m.mode_labels_.numpy()) >= 0.9
    m.modes = "none"  # re-encodes without discovery
    assert torch.equal(m.mode_labels_, torch.zeros(12, dtype=torch.long))
    assert TLFSD(n_points=40).fit(failed=task.failed).mode_labels_.shape == (0,)


def test_small_sets_keep_every_dendrogram_node():
    """For M <= max_modes the candidates are the old all-nodes search's: 2 M - 1 modes."""
    task = make_task("multimodal", 2, n=2)
    m = TLFSD(n_points=40).fit(task.successful, task.failed)
    M = len(task.successful)
    assert len(m.modes_) == 2 * M - 1 and m.modes_[0] == tuple(range(M))
    assert {(i,) for i in range(M)} <= set(m.modes_)
    S = as_demo_set(task.successful, name="successful", n_points=40)
    assert tuple(m.modes_) == discover_modes(S).candidates


# ---------------------------------------------------------------------- hazard: bounded and exact below the bound
def test_nearest_distances_in_blocks_equal_the_whole_matrix():
    g = torch.Generator().manual_seed(0)
    P = torch.randn(700, 3, generator=g, dtype=torch.float64) + 100.0
    R = torch.randn(900, 3, generator=g, dtype=torch.float64) * 2 + 100.0
    whole = nearest_distances(P, R, block=10**9)
    ref = torch.cdist(P, R, compute_mode="donot_use_mm_for_euclid_dist").amin(1)
    torch.testing.assert_close(whole, ref, rtol=1e-12, atol=1e-12)
    for block in (7, 900, 5000, 123457):
        # the running minimum over blocks is exact; a GEMM of one row may round otherwise than of many
        torch.testing.assert_close(nearest_distances(P, R, block=block), whole, rtol=1e-13, atol=0)


@pytest.mark.parametrize("M", [9, 40])
def test_hazard_in_blocks_equals_the_unblocked_hazard(M):
    task = make_scale_task(M, 3, 2, seed=M)
    S = as_demo_set(task.successful, name="s", n_points=60)
    F = as_demo_set(task.failed, name="f", n_points=60)
    whole = hazard_points(S, F, block=10**12)
    for block in (61, 1000, 4096, 100_000):
        assert torch.equal(hazard_points(S, F, block=block), whole), block


def _reference_hazard(S, F):
    """The rule of hazard_points written out with the full distance matrix (no bound, no blocks)."""
    n = F.shape[-1]
    fp = F.reshape(-1, n)
    d = torch.cdist(fp, S.reshape(-1, n), compute_mode="donot_use_mm_for_euclid_dist").amin(1)
    keep = d > 0.5 * d.max()
    return fp[keep], d[keep]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hazard_below_the_bound_is_exact(seed):
    task = make_scale_task(9, 3, 2, seed=seed)
    S = as_demo_set(task.successful, name="s", n_points=60)
    F = as_demo_set(task.failed, name="f", n_points=60)
    kept, d = _reference_hazard(S, F)
    hz = hazard_points(S, F)
    assert torch.equal(hz, kept[farthest_points(kept, HAZARD_POINTS, int(d.argmax()))])
    assert torch.equal(hazard_points(S, F, max_pairs=10**12), hz)


def test_hazard_is_bounded_and_still_far_from_success():
    task = make_scale_task(60, 3, 2, seed=5)
    S = as_demo_set(task.successful, name="s", n_points=80)
    F = as_demo_set(task.failed, name="f", n_points=80)
    exact = hazard_points(S, F)
    kept, d = _reference_hazard(S, F)
    for max_pairs in (2_000_000, 600_000):  # subsampled failed points; and thinned successful ones
        hz = hazard_points(S, F, max_pairs=max_pairs)
        assert hz.shape == (HAZARD_POINTS, 3)
        # failed points, far from every successful one (the bounded rule overestimates a little)
        assert all(bool((F.reshape(-1, 3) == h).all(-1).any()) for h in hz)
        dh = nearest_distances(hz, S.reshape(-1, 3))
        assert float(dh.min()) > 0.45 * float(d.max())  # the exact rule: 0.5
    assert torch.equal(exact, hazard_points(S, F, max_pairs=10**12))


def test_hazard_does_not_depend_on_the_order_of_the_demos():
    task = make_scale_task(30, 7, 3, seed=8)
    S = as_demo_set(task.successful, name="s", n_points=50)
    F = as_demo_set(task.failed, name="f", n_points=50)
    g = torch.Generator().manual_seed(1)
    ps, pf = torch.randperm(30, generator=g), torch.randperm(10, generator=g)
    for max_pairs in (10**12, 50_000):
        a = hazard_points(S, F, max_pairs=max_pairs)
        b = hazard_points(S[ps], F[pf], max_pairs=max_pairs)
        key = lambda h: sorted(map(tuple, h.tolist()))  # noqa: E731
        assert key(a) == key(b)


# ---------------------------------------------------------------------- reproduction does not grow with M
def test_reproduction_terms_do_not_grow_with_the_demos():
    small = TLFSD(n_points=30).fit(*_demos(make_scale_task(6, 3, 2, seed=1)))
    large = TLFSD(n_points=30).fit(*_demos(make_scale_task(60, 3, 2, seed=1)))
    for m in (small, large):
        assert len(m.modes_) <= 11 and m.hazard_.shape[0] <= HAZARD_POINTS
    assert large.fitted_state()["cartesian.successful.mean"].shape[0] <= 11


def _demos(task):
    return task.successful, task.failed


# ---------------------------------------------------------------------- progress
def test_progress_bar_names_the_steps_and_changes_nothing():
    task = make_task("multimodal", 1, n=2)
    cons = dict(task.constraints)
    buf = io.StringIO()
    m = TLFSD(n_points=30)
    with FitProgress(True, file=buf) as bar:
        for step in FIT_STEPS:
            with bar.step(step, "x"):
                pass
    text = buf.getvalue()
    assert "TLFSD fit" in text and "4/4" in text and all(s in text for s in FIT_STEPS)
    X0 = m.fit(task.successful, task.failed).reproduce(cons)
    X1 = TLFSD(n_points=30).fit(task.successful, task.failed, progress=True).reproduce(cons)
    assert torch.equal(X0, X1)


def test_progress_bar_of_fit_is_written(capsys):
    task = make_task("hazard", 1, n=2)
    TLFSD(n_points=30).fit(task.successful, task.failed, progress=True)
    err = capsys.readouterr().err
    assert "TLFSD fit" in err and "4/4" in err
    TLFSD(n_points=30).fit(task.successful, task.failed)
    assert capsys.readouterr().err == ""
