"""Iterative refinement (paper Sec. IV-E): convergence, history structure, console labeller, paper data."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from tlfsd_torch import TLFSD, InputError
from tlfsd_torch.paper_data import find_data_dir
from tlfsd_torch.refine import RefinementHistory, RefinementStep, console_labeller, refine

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


@pytest.mark.skipif(not HAS_DATA, reason="paper data ../shared/data/iterate_from_failure_2d is absent")
def test_paper_iterate_from_failure():
    path = Path(__file__).resolve().parents[1] / "examples" / "iterate_from_failure.py"
    spec = importlib.util.spec_from_file_location("iterate_from_failure", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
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
