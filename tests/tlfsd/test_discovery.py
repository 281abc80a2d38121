"""Bounded mode discovery (tlfsd_torch.tlfsd.discovery) on generated tasks with known modes."""

import math

import numpy as np
import pytest
import torch
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform
from scipy.stats import special_ortho_group
from sklearn.metrics import adjusted_rand_score, silhouette_score

from tlfsd_torch.errors import InputError, NonFiniteInputError
from tlfsd_torch.preprocess import as_demo_set
from tlfsd_torch.tasks.scale_tasks import make_scale_task
from tlfsd_torch.tlfsd.discovery import discover_modes, pairwise_rms_distances, silhouette


def resampled(task, n_points=100):
    """The task's successful demos resampled like the model does: ``(M, n_points, n)`` float64."""
    return as_demo_set(task.successful, name="successful", n_points=n_points)


def partition(labels):
    """A labelling as a set of groups, so that labellings can be compared up to permutation."""
    labels = np.asarray(labels)
    return {frozenset(np.flatnonzero(labels == j).tolist()) for j in np.unique(labels)}


@pytest.mark.parametrize("n_dims", [3, 7])
@pytest.mark.parametrize("n_modes", [2, 3])
@pytest.mark.parametrize("M", [10, 30, 100])
def test_recovers_true_modes(M, n_modes, n_dims):
    task = make_scale_task(M, n_dims, n_modes, seed=100 * M + 10 * n_modes + n_dims, scale=3.0)
    part = discover_modes(resampled(task))
    assert adjusted_rand_score(task.labels, part.labels.numpy()) >= 0.9
    assert part.n_modes == n_modes
    assert part.score >= part.min_silhouette
    # every true mode is offered as a candidate of its own
    truth = {tuple(np.flatnonzero(task.labels == j).tolist()) for j in range(n_modes)}
    assert truth <= set(part.candidates)


@pytest.mark.parametrize("n_dims", [3, 7])
def test_one_mode_is_one_mode(n_dims):
    task = make_scale_task(40, n_dims, 1, seed=7)
    part = discover_modes(resampled(task))
    assert part.n_modes == 1
    assert part.score < part.min_silhouette
    assert torch.equal(part.labels, torch.zeros(40, dtype=torch.long))
    assert part.candidates[0] == tuple(range(40))


def test_order_independent():
    task = make_scale_task(60, 7, 3, seed=3)
    S = resampled(task)
    base = discover_modes(S)
    perm = np.random.default_rng(0).permutation(60)
    other = discover_modes(S[torch.as_tensor(perm)])
    # compare in the original indexing: demo perm[i] of S is demo i of S[perm]
    original = np.empty(60, dtype=np.int64)
    original[perm] = other.labels.numpy()
    assert partition(original) == partition(base.labels.numpy())
    mapped = {tuple(sorted(int(perm[i]) for i in c)) for c in other.candidates}
    assert mapped == set(base.candidates)
    assert other.candidates[0] == tuple(range(60))
    assert [len(c) for c in other.candidates] == [len(c) for c in base.candidates]
    assert other.silhouettes == pytest.approx(base.silhouettes, abs=1e-12)


def test_scale_rotation_translation_invariant():
    task = make_scale_task(45, 3, 3, seed=11, rotate=False)
    S = resampled(task)
    R = torch.as_tensor(special_ortho_group.rvs(3, random_state=5))
    moved = 1e3 * S @ R.T + torch.tensor([4e3, -2e3, 7e2], dtype=S.dtype)
    a, b = discover_modes(S), discover_modes(moved)
    assert torch.equal(a.labels, b.labels)
    assert a.candidates == b.candidates
    assert a.silhouettes == pytest.approx(b.silhouettes, abs=1e-9)
    # and the generator's own random rotation and units give the same modes
    c = discover_modes(resampled(make_scale_task(45, 3, 3, seed=11, rotate=True, scale=250.0)))
    assert torch.equal(a.labels, c.labels)
    assert a.candidates == c.candidates


@pytest.mark.parametrize("max_modes", [2, 6])
def test_candidate_count_bounded_at_large_M(max_modes):
    task = make_scale_task(300, 3, 3, seed=1, points=60)
    part = discover_modes(resampled(task, 50), max_modes=max_modes)
    assert len(part.candidates) <= 2 * max_modes - 1
    assert part.candidates[0] == tuple(range(300))
    assert len(set(part.candidates)) == len(part.candidates)
    assert all(len(c) >= 15 for c in part.candidates)  # ceil(0.05 * 300)
    assert all(list(c) == sorted(c) for c in part.candidates)
    assert [len(c) for c in part.candidates] == sorted((len(c) for c in part.candidates), reverse=True)


def test_candidates_are_the_top_of_the_dendrogram():
    """With min_fraction=0, the candidates are exactly the clusters of scipy's cuts k = 1..K."""
    S = resampled(make_scale_task(25, 7, 2, seed=9))
    Z = linkage(squareform(pairwise_rms_distances(S).numpy(), checks=False), method="average")
    expected = set()
    for k in range(1, 5):
        lab = fcluster(Z, k, criterion="maxclust")
        expected |= {tuple(np.flatnonzero(lab == j).tolist()) for j in np.unique(lab)}
    part = discover_modes(S, max_modes=4, min_fraction=0.0)
    assert set(part.candidates) == expected
    assert len(part.candidates) == 7


def test_small_sets_keep_every_dendrogram_node():
    S = resampled(make_scale_task(5, 3, 2, seed=2))
    part = discover_modes(S)  # M <= max_modes: all 2M - 1 nodes, as the old all-nodes search
    assert len(part.candidates) == 9
    assert {(i,) for i in range(5)} <= set(part.candidates)


def test_one_demo():
    S = resampled(make_scale_task(1, 3, 2, seed=0))
    part = discover_modes(S)
    assert part.n_modes == 1 and part.candidates == ((0,),)
    assert torch.equal(part.labels, torch.zeros(1, dtype=torch.long))
    assert math.isnan(part.score) and part.silhouettes == ()


def test_two_demos_on_different_sides_are_candidates_of_their_own():
    task = make_scale_task(2, 3, 2, seed=4)
    assert sorted(task.labels.tolist()) == [0, 1]
    part = discover_modes(resampled(task))
    assert part.candidates == ((0, 1), (0,), (1,))
    assert part.n_modes == 1  # two demos cannot tell modes from spread; the candidates still can
    assert math.isnan(part.score)


def test_three_demos():
    task = make_scale_task(3, 7, 2, seed=6)
    part = discover_modes(resampled(task))
    assert len(part.candidates) == 5 and part.candidates[0] == (0, 1, 2)
    pair = tuple(np.flatnonzero(task.labels == np.bincount(task.labels).argmax()).tolist())
    assert pair in part.candidates
    assert len(part.silhouettes) == 1  # k = 2 only; k = 3 is all singletons


def test_distances_and_silhouette_match_references():
    S = resampled(make_scale_task(20, 3, 2, seed=8)).to(torch.float32)
    D = pairwise_rms_distances(S)
    assert D.dtype == torch.float64 and torch.equal(D, D.T)
    X = S.double().reshape(20, -1)
    ref = torch.cdist(X, X, compute_mode="donot_use_mm_for_euclid_dist") / math.sqrt(S.shape[1])
    torch.testing.assert_close(D, ref, rtol=1e-9, atol=1e-12)
    labels = torch.tensor([0] * 8 + [1] * 7 + [2] * 5)
    expected = silhouette_score(D.numpy(), labels.numpy(), metric="precomputed")
    assert silhouette(D, labels, 3) == pytest.approx(expected, abs=1e-12)


def test_rejects_bad_input():
    S = torch.zeros(4, 10, 3, dtype=torch.float64)
    with pytest.raises(InputError):
        discover_modes(S[0])
    with pytest.raises(InputError):
        discover_modes(S[:0])
    with pytest.raises(InputError):
        discover_modes(S, max_modes=0)
    with pytest.raises(InputError):
        discover_modes(S, min_fraction=1.5)
    bad = S.clone()
    bad[1, 2, 0] = math.nan
    with pytest.raises(NonFiniteInputError):
        discover_modes(bad)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_on_cuda():
    task = make_scale_task(30, 7, 3, seed=12)
    S = resampled(task)
    part = discover_modes(S.cuda())
    assert part.labels.device.type == "cuda"
    assert torch.equal(part.labels.cpu(), discover_modes(S).labels)


# ---------------------------------------------------------------------- the generator itself
@pytest.mark.parametrize("n_dims", [3, 7])
def test_scale_task_geometry(n_dims):
    task = make_scale_task(30, n_dims, 3, seed=21, scale=5.0)
    assert len(task.successful) == 30 and len(task.failed) == 10
    assert np.bincount(task.labels).tolist() == [10, 10, 10]
    assert all(160 <= len(x) <= 240 and x.shape[1] == n_dims for x in task.successful + task.failed)
    assert not any(task.hits_box(x) for x in task.successful)
    assert all(task.hits_box(x) for x in task.failed)
    assert task.inside(task.box_center)
    np.testing.assert_allclose(np.linalg.norm(task.goal - task.start), 10.0)
    starts = task.sample_starts(500, seed=0)
    assert starts.shape == (500, n_dims)
    np.testing.assert_allclose(starts.mean(0), task.start, atol=4 * task.start_spread / math.sqrt(500) * 3)
    demo_starts = np.stack([x[0] for x in task.successful])
    assert np.abs(demo_starts - task.start).max() < 0.5 * task.scale


def test_scale_task_is_reproducible():
    a, b = make_scale_task(6, 3, 2, seed=5), make_scale_task(6, 3, 2, seed=5)
    assert all(np.array_equal(x, y) for x, y in zip(a.successful + a.failed, b.successful + b.failed, strict=True))
    assert np.array_equal(a.labels, b.labels)
    c = make_scale_task(6, 3, 2, seed=6)
    assert not np.array_equal(a.successful[0][:5], c.successful[0][:5])


def test_identical_demos_are_one_mode():
    S = resampled(make_scale_task(1, 3, 1, seed=0)).expand(6, -1, -1)
    part = discover_modes(S)
    assert part.n_modes == 1 and part.candidates[0] == tuple(range(6))
    assert all(s == 0.0 for s in part.silhouettes)


def test_subsampled_linkage_matches_the_full_one_and_ignores_order(monkeypatch):
    import tlfsd_torch.tlfsd.discovery as disc

    task = make_scale_task(240, 3, 3, seed=5)
    S = resampled(task)
    full = discover_modes(S)
    monkeypatch.setattr(disc, "LINKAGE_MAX", 60)
    sub = discover_modes(S)
    assert adjusted_rand_score(task.labels, sub.labels.numpy()) == 1.0
    assert partition(sub.labels) == partition(full.labels) and sub.n_modes == full.n_modes
    assert sub.candidates[0] == tuple(range(240)) and len(sub.candidates) <= 2 * 6 - 1
    perm = torch.randperm(240, generator=torch.Generator().manual_seed(1))
    other = discover_modes(S[perm])
    back = {frozenset(int(perm[i]) for i in c) for c in other.candidates}
    assert back == {frozenset(c) for c in sub.candidates}
