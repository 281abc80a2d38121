"""Iterative refinement (paper Sec. IV-E): convergence, history structure, console labeller, paper data."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tlfsd_torch import TLFSD, InputError
from tlfsd_torch.paper.data import find_data_dir
from tlfsd_torch.refine import RefinementHistory, RefinementStep, console_labeller, crossing_balls, refine

DATA = find_data_dir()
HAS_DATA = DATA is not None and (DATA / "iterate_from_failure_2d.npz").is_file()
T = 40


def synthetic():
    """One failed demo straight through an obstacle at the chord's middle; success = stay 1 away from it."""
    s = np.linspace(0, 1, T)
    fail = np.stack([10 * s, 0.3 * np.sin(np.pi * s)], -1)
    centre = np.array([5.0, 0.0])

    def label(X) -> bool:
        return bool((np.linalg.norm(X.detach().numpy() - centre, axis=-1) > 1.0).all())

    return fail, label, {0: fail[0], -1: fail[-1]}


def test_synthetic_converges_and_history():
    fail, label, cons = synthetic()
    model = TLFSD(n_points=T, failure_strength=0.99)
    hist = refine(model, cons, label, max_iterations=5, failed=[fail])
    assert isinstance(hist, RefinementHistory)
    assert hist.succeeded
    assert hist.model is model
    assert all(isinstance(s, RefinementStep) for s in hist.steps)
    its = [s.iteration for s in hist.steps]
    assert its == list(range(1, len(its) + 1))  # one candidate per iteration
    assert [s.label for s in hist.steps] == [False] * (len(its) - 1) + [True]
    for s in hist.steps:
        assert s.trajectory.shape == (T, 2)
        for i, v in cons.items():
            assert torch.allclose(s.trajectory[i], torch.as_tensor(v, dtype=torch.float64), atol=1e-9)
    # every failed candidate joined the failed set
    assert model.failed_.shape[0] == 1 + len(its) - 1
    assert torch.equal(hist.solution, hist.steps[-1].trajectory)
    # the method delegates to the function and gives the same result
    h2 = TLFSD(n_points=T, failure_strength=0.99).refine(cons, label, max_iterations=5, failed=[fail])
    assert len(h2.steps) == len(hist.steps)
    assert torch.allclose(h2.steps[-1].trajectory, hist.steps[-1].trajectory)


def test_uses_model_sets_and_stops_at_max_iterations():
    fail, _, cons = synthetic()
    model = TLFSD(n_points=T, failure="weight").fit(failed=[fail])  # the paper's refinement: append, refit
    hist = model.refine(cons, lambda X: False, max_iterations=3)
    assert not hist.succeeded and hist.n_iterations == 3 and len(hist.steps) == 3
    assert hist.solution is None
    assert model.failed_.shape[0] == 1 + 2  # no refit after the last iteration
    # with the clearance (the default) the model is not refitted: the floor grows instead
    model = TLFSD(n_points=T).fit(failed=[fail])
    hist = model.refine(cons, lambda X: False, max_iterations=3)
    assert not hist.succeeded and hist.n_iterations == 3 and model.failed_.shape[0] == 1
    assert model.clearance_floor > 0.1


def test_candidates_labelled_together():
    fail, label, cons = synthetic()
    calls = []

    def lab(X):
        calls.append(X)
        return False

    hist = TLFSD(n_points=T, failure="weight").refine(cons, lab, max_iterations=2, n_candidates=4, failed=[fail],
                                                      generator=torch.Generator().manual_seed(0))
    assert len(calls) == 8 and [s.iteration for s in hist.steps] == [1] * 4 + [2] * 4
    assert len(hist.reproductions) == 2
    assert hist.model.failed_.shape[0] == 1 + 4
    # stop as soon as any candidate of an iteration succeeds
    seen = []

    def second_ok(X):
        seen.append(X)
        return len(seen) == 2

    h = TLFSD(n_points=T).refine(cons, second_ok, max_iterations=4, n_candidates=3, failed=[fail],
                                 generator=torch.Generator().manual_seed(0))
    assert h.succeeded and h.n_iterations == 1 and [s.label for s in h.steps] == [False, True, False]


def test_plot_and_console_labeller(monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fail, _, cons = synthetic()
    answers = iter(["maybe", "n", "yes"])
    monkeypatch.setattr("builtins.input", lambda prompt="": next(answers))
    hist = TLFSD(n_points=T).refine(cons, console_labeller(show=True), max_iterations=5, failed=[fail])
    assert [s.label for s in hist.steps] == [False, True]
    fig, ax = plt.subplots()
    assert hist.plot(ax) is ax
    assert len(ax.lines) >= 2 + 1
    plt.close("all")


def test_bad_arguments():
    fail, label, cons = synthetic()
    m = TLFSD(n_points=T).fit(failed=[fail])
    with pytest.raises(InputError):
        m.refine(cons, label, max_iterations=0)
    with pytest.raises(InputError):
        m.refine(cons, label, n_candidates=0)
    with pytest.raises(InputError):
        m.refine(cons, "not callable")


def _example():
    """``examples/iterate_from_failure.py`` as a module."""
    path = Path(__file__).resolve().parents[1] / "examples" / "iterate_from_failure.py"
    spec = importlib.util.spec_from_file_location("iterate_from_failure", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not HAS_DATA, reason="paper data ../shared/data/iterate_from_failure_2d is absent")
def test_paper_iterate_from_failure():
    mod = _example()
    hist, d, box = mod.run(verbose=False)  # the paper's settings (8 components, time-indexed), 0.8 eta*
    assert hist.succeeded and hist.n_iterations <= 3  # the paper needs 3
    # every reproduction stays in the scene: no excursion beyond twice the failed demo's extent
    extent = np.ptp(d.failed[0], axis=0).max()
    for s in hist.steps:
        assert np.abs(s.trajectory.numpy() - d.failed[0].mean(0)).max() < 2 * extent
    for s in hist.steps:  # every intermediate reproduction meets the start and end constraints
        for i, v in d.constraints.items():
            assert np.linalg.norm(s.trajectory[i].numpy() - v) < 1e-9
    assert not box.contains(hist.solution.numpy()).any()


def crossing_layout(T: int = 60):
    """A failed demo that rises, comes back down across the chord (through a hidden box) and loops
    below it to the goal: the phase-matched clearance alone does not keep the reproduction off the box."""
    s = np.linspace(0.0, 1.0, T)
    x = 10 * s - 3.0 * np.sin(2 * np.pi * s)
    y = 4.0 * np.sin(2 * np.pi * s) * (1 - 0.3 * s)
    fail = np.stack([x, y], -1)
    k = int(np.argmin(np.abs(y[5:-5]))) + 5  # where it crosses the chord
    centre = fail[k].copy()

    def label(X) -> bool:
        return bool((np.abs(X.detach().numpy() - centre) > 0.8).any(-1).all())

    return fail, label, {0: fail[0], -1: fail[-1]}, centre


def test_crossing_balls_against_a_direct_construction():
    """Two segments crossing at one point: one ball there holding every point within reach of the other;
    two far apart: none; two crossings: two balls."""
    t = torch.linspace(-1, 1, 41, dtype=torch.float64)
    a = torch.stack([t, 0 * t], -1)[None]
    b = torch.stack([0 * t, t], -1)
    balls = crossing_balls(a, b, 0.2)
    assert balls.shape == (1, 3)
    torch.testing.assert_close(balls[0, :2], torch.zeros(2, dtype=torch.float64), atol=1e-12, rtol=0)
    near = torch.cat([a[0][a[0].norm(dim=-1) <= 0.2], b[b.norm(dim=-1) <= 0.2]])  # within 0.2 of the other: |p| <= 0.2
    assert math.isclose(float(balls[0, 2]), float(near.norm(dim=-1).max()), rel_tol=1e-12)
    assert crossing_balls(a, b + torch.tensor([5.0, 0.0], dtype=torch.float64), 0.2).shape == (0, 3)
    two = crossing_balls(torch.cat([a, a + torch.tensor([0.0, 0.5], dtype=torch.float64)], 1), b, 0.1)
    assert two.shape[0] == 2
    torch.testing.assert_close(two[:, 1].sort().values, torch.tensor([0.0, 0.5], dtype=torch.float64),
                               atol=1e-12, rtol=0)
    with pytest.raises(InputError):
        crossing_balls(a, b, 0.0)


def test_refine_learns_where_the_failed_trajectories_crossed():
    """Defaults: the failed reproduction crosses the failed demo at the hidden box; refinement keeps clear of
    that crossing at every phase and succeeds at the second iteration; the final model keeps the balls."""
    fail, label, cons, centre = crossing_layout()
    model = TLFSD().fit(None, [fail])
    hist = model.refine(cons, label, max_iterations=3)
    assert not hist.steps[0].label  # the one-shot reproduction crosses the box
    assert hist.succeeded and hist.n_iterations == 2  # (the floor's growth alone needs 3)
    balls = model.crossings_
    assert balls is not None and balls.shape[1] == 3
    assert float((balls[:, :2] - torch.as_tensor(centre)).norm(dim=-1).min()) < 1.0  # one ball at the box
    X, info = model.reproduce(cons, return_info=True)
    torch.testing.assert_close(X, hist.solution, rtol=0, atol=1e-9)
    assert bool(info["clearance"]["certified"])
    assert float(info["clearance"]["min_margin"]) >= -1e-9
    assert model.fit(None, [fail]).crossings_ is None  # a fit forgets them


def test_fitting_inside_refine_resamples_once():
    """``refine(..., failed=demos)`` starts from the same model as ``fit(None, demos)`` then ``refine``."""
    fail, label, cons, _ = crossing_layout(T=83)  # not the model's n_points: resampled
    h1 = TLFSD().refine(cons, label, max_iterations=1, failed=[fail])
    m2 = TLFSD().fit(None, [fail])
    h2 = m2.refine(cons, label, max_iterations=1)
    torch.testing.assert_close(h1.model.failed_, m2.failed_, rtol=0, atol=0)
    torch.testing.assert_close(h1.steps[0].trajectory, h2.steps[0].trajectory, rtol=0, atol=0)


@pytest.mark.skipif(not HAS_DATA, reason="paper data ../shared/data/iterate_from_failure_2d is absent")
def test_paper_iterate_from_failure_with_defaults():
    """On iterate_from_failure_2d the library defaults clear within 3 iterations, fitted first."""
    mod = _example()
    from tlfsd_torch.paper.data import load_paper_data

    d = load_paper_data("iterate_from_failure_2d")
    box = mod.obstacle_box(d.meta)
    model = TLFSD().fit(None, list(d.failed))
    cons = d.constraints_at(model.n_points)
    hist = model.refine(cons, lambda X: not bool(box.contains(X.detach().numpy()).any()), max_iterations=3)
    assert hist.succeeded and hist.n_iterations <= 3
    start, goal = cons[min(cons)], cons[max(cons)]
    X = hist.solution.numpy()
    seg = goal - start
    u = np.clip((X - start) @ seg / (seg @ seg), 0, 1)
    assert np.linalg.norm(X - (start + u[:, None] * seg), axis=-1).max() <= 0.5 * np.linalg.norm(seg)  # bounded
