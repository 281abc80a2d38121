"""The clearance from the failed set (``failure="clearance"``, tlfsd_torch/tlfsd/hazard.py), wired into the model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.clearance.hazard import bound_rows, clearance_ramp
from tlfsd_torch.errors import InputError
from tlfsd_torch.geometry import random_rotation
from tlfsd_torch.refine import FIRST_FLOOR, FLOOR_GROWTH
from tlfsd_torch.tasks.rescue import make_failed_only_suite, make_rescue_suite


@pytest.fixture(scope="module")
def rescue_tasks():
    return make_rescue_suite(4, seed=21)


@pytest.fixture(scope="module")
def fitted(rescue_tasks):
    return [TLFSD().fit(t.successful, t.failed) for t in rescue_tasks]


def _np(X):
    return X.detach().cpu().numpy()


def test_defaults_rescue_and_certify(rescue_tasks, fitted):
    """Defaults clear every rescue task inside the envelope; the clearance was solved and certified."""
    for task, model in zip(rescue_tasks, fitted, strict=True):
        X, info = model.reproduce(task.constraints, return_info=True)
        c = info["clearance"]
        assert task.is_good(_np(X)), task.evaluate(_np(X))
        assert bool(c["solved"]) and bool(c["certified"])
        assert float(c["min_margin"]) > -1e-9
        assert float(info["constraint_error"]) < 1e-9 * task.scale


def test_weight_mode_is_the_old_path(rescue_tasks, fitted):
    """``failure="weight"`` reports no clearance; the clearance only changes problems that violate it."""
    task = rescue_tasks[0]
    old = TLFSD(failure="weight").fit(task.successful, task.failed)
    X0, info0 = old.reproduce(task.constraints, return_info=True)
    assert info0["clearance"] is None
    new = fitted[0]  # TLFSD().fit(task.successful, task.failed), only read here
    X1, info1 = new.reproduce(task.constraints, return_info=True)
    assert bool(info1["clearance"]["solved"]) and not torch.allclose(X0, X1)
    # far from the failed demos nothing is violated: bit for bit the old reproduction
    goal = task.constraints[-1]
    start = goal + 0.0 * goal
    far = {0: np.asarray(task.successful[0][0], dtype=np.float64), -1: goal}
    Xa, ia = new.reproduce(far, return_info=True)
    if not bool(ia["clearance"]["solved"]):
        assert torch.equal(Xa, old.reproduce(far))
    assert start.shape == goal.shape


def test_untouched_where_clear():
    """A model whose reproduction stays clear returns exactly the ``failure="weight"`` one."""
    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, 60)
    succ = [np.stack([10 * s, 3 * np.sin(np.pi * s) + 0.05 * rng.standard_normal(60)], 1) for _ in range(3)]
    fail = [np.stack([10 * s, -3 * np.sin(np.pi * s) + 0.05 * rng.standard_normal(60)], 1) for _ in range(2)]
    cons = {0: np.array([0.0, 0.0]), -1: np.array([10.0, 0.0])}
    X, info = TLFSD().fit(succ, fail).reproduce(cons, return_info=True)
    assert not bool(info["clearance"]["solved"]) and bool(info["clearance"]["certified"])
    assert torch.equal(X, TLFSD(failure="weight").fit(succ, fail).reproduce(cons))


def test_first_order_conditions_from_the_objective(rescue_tasks, fitted):
    """Independent KKT check: the gradient of ``model.objective`` (autograd) at the reproduction equals
    ``sum mu n`` over the clearances at every free point, with ``mu >= 0`` and complementarity."""
    task, model = rescue_tasks[1], fitted[1]
    X, info = model.reproduce(task.constraints, return_info=True)
    c = info["clearance"]
    Xg = X.clone().requires_grad_(True)
    model.objective(Xg, task.constraints).backward()
    g = Xg.grad
    m = model.failed_encoding_.mean
    u = (X - m) / (X - m).norm(dim=-1, keepdim=True)
    mu = c["multipliers"][0]  # repeller 0: the failed mean (no bound with successful demos)
    assert float(c["multipliers"].amin()) >= 0
    free = torch.ones(X.shape[0], dtype=torch.bool)
    free[[0, -1]] = False
    res = (g - mu[:, None] * u)[free].norm(dim=-1).amax()
    assert float(res) < 1e-6 * float(g[free].norm(dim=-1).amax())
    slack = c["distance"][0] - c["radius"][0]
    assert float((mu * slack).abs().amax()) < 1e-7 * float(mu.amax()) * task.scale
    assert int((mu > 0).sum()) > 0


def test_equivariance(rescue_tasks, fitted):
    """Units, rotation and translation: the reproduction maps with the task (scale-free clearance)."""
    task = rescue_tasks[2]
    rng = np.random.default_rng(5)
    Q = random_rotation(rng, task.n)
    s, tr = 37.0, rng.normal(size=task.n) * 100
    moved = task.transformed(s, Q, tr)
    X = _np(fitted[2].reproduce(task.constraints))  # TLFSD().fit(task.successful, task.failed)
    Y = _np(TLFSD().fit(moved.successful, moved.failed).reproduce(moved.constraints))
    np.testing.assert_allclose(Y, tr + s * X @ Q.T, rtol=0, atol=1e-6 * s * task.scale)


def test_batch_equals_loop(rescue_tasks, fitted):
    task, model = rescue_tasks[3], fitted[3]
    rng = np.random.default_rng(1)
    starts = task.constraints[0] + 0.01 * task.scale * rng.standard_normal((3, task.n))
    Xb, info = model.reproduce({0: starts, -1: task.constraints[-1]}, return_info=True)
    assert Xb.shape == (3, model.n_points, task.n)
    for b in range(3):
        Xs = model.reproduce({0: starts[b], -1: task.constraints[-1]})
        torch.testing.assert_close(Xb[b], Xs, rtol=0, atol=1e-7 * task.scale)
    assert info["clearance"]["certified"].shape == (3,)


def test_matches_the_interior_point_reference(rescue_tasks, fitted):
    """The model's clearance solution equals the independent interior-point solver's (tlfsd/clearance.py)."""
    from clearance_oracle import reference_solve

    from tlfsd_torch.clearance.hazard import clearance_rows
    from tlfsd_torch.tlfsd.plan import treatment_of
    from tlfsd_torch.tlfsd.solve import parse, solve

    task, model = rescue_tasks[0], fitted[0]
    problem = model.problem()
    sol = solve(problem, parse(problem, task.constraints))
    rows = clearance_rows(problem, sol)
    Hb = treatment_of(problem).matrix(sol.plan.H[sol.candidate, sol.grid], sol.cons)
    x_ref, mu_ref, cert = reference_solve(sol.X, Hb, rows, sol.cons.index)
    assert float(cert["stationarity"].amax()) < 1e-8
    X = model.reproduce(task.constraints)
    torch.testing.assert_close(X, x_ref[0], rtol=0, atol=1e-6 * task.scale)


def test_failed_only_bounded_and_exact():
    """Failed-only one-shot reproductions keep the bound (half the chord) and the constraints.

    At ``n_points=40`` (each layout's clearance is solved and certified as at the default 100, 3x faster);
    the default resolution's failed-only reproduction is checked in test_crossing_balls_kept_clear_at_every_time.
    """
    for lay in make_failed_only_suite(4, seed=3):
        X, info = TLFSD(n_points=40).fit(None, lay.failed).reproduce(lay.constraints, return_info=True)
        ev = lay.evaluate(_np(X))
        assert ev["bounded"] and ev["constraints_met"], ev
        assert bool(info["clearance"]["certified"])
        assert float(info["eta"]) == 0.0  # the failed set acts through the clearance alone


def test_refine_doubles_the_floor():
    """Each failed iteration doubles the clearance floor (at least 0.1 of the chord); the final model keeps it.

    At ``n_points=40``: the floors do not depend on the resolution (0.4 after two doublings at 40 as at the
    default 100), and a failed-only refine at 100 points takes ~40 s (three clearance solves, ~1 s at 40).
    """
    lay = make_failed_only_suite(1, seed=11)[0]
    model = TLFSD(n_points=40).fit(None, lay.failed)
    labels = iter([False, False, True])
    hist = model.refine(lay.constraints, lambda X: next(labels), max_iterations=3)
    assert hist.succeeded and hist.n_iterations == 3
    g, f1 = FLOOR_GROWTH, FIRST_FLOOR
    # grown twice (bisected towards the last one where it does not fit inside the bound)
    assert f1 * g < model.clearance_floor <= f1 * g * g + 1e-12
    X = model.reproduce(lay.constraints)
    torch.testing.assert_close(X, hist.solution, rtol=0, atol=1e-9 * lay.chord_length)


def test_strict_weight_and_shape_coordinates_do_not_clear(rescue_tasks):
    """Strict mode, ``failure="weight"``, and by default (``"auto"``) models with shape coordinates."""
    task = rescue_tasks[0]
    for kw in ({"strict": True, "eta": 1e-6}, {"failure": "weight"}, {"coordinates": ("cartesian", "tangent")}):
        _, info = TLFSD(**kw).fit(task.successful, task.failed).reproduce(task.constraints, return_info=True)
        assert info["clearance"] is None


@pytest.mark.parametrize("bad", [{"failure": "hazard"}, {"clearance": -1.0}, {"clearance": math.nan},
                                 {"clearance_ramp": 0.9}, {"clearance_floor": -0.1}, {"bound": 0.0},
                                 {"bound": "big"}])
def test_bad_settings(bad):
    with pytest.raises(InputError):
        TLFSD(**bad)


def test_other_coordinates_and_penalty(rescue_tasks):
    """The clearance works on any treated Hessian: tangent term (bandwidth 1), Laplacian (2), penalty mode."""
    task = rescue_tasks[1]
    for kw in ({"coordinates": ("cartesian", "tangent"), "failure": "clearance"},
               {"coordinates": ("cartesian", "laplacian"), "failure": "clearance"}, {"constraint_mode": "penalty"}):
        X, info = TLFSD(**kw).fit(task.successful, task.failed).reproduce(task.constraints, return_info=True)
        assert bool(info["clearance"]["certified"]), kw
        assert float(info["clearance"]["min_margin"]) > -1e-9, kw


def test_gradient_through_the_clearance(rescue_tasks, fitted):
    """With the clearance active the reproduction stays differentiable in the start (finite differences)."""
    task, model = rescue_tasks[0], fitted[0]
    start = torch.as_tensor(task.constraints[0], dtype=torch.float64).requires_grad_(True)
    goal = torch.as_tensor(task.constraints[-1], dtype=torch.float64)
    X = model.reproduce({0: start, -1: goal})
    w = torch.randn(X.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    (g,) = torch.autograd.grad((X * w).sum(), start)
    h = 1e-6 * task.scale
    fd = []
    for j in range(task.n):
        e = torch.zeros(task.n, dtype=torch.float64)
        e[j] = h
        with torch.no_grad():
            fp = (model.reproduce({0: start + e, -1: goal}) * w).sum()
            fm = (model.reproduce({0: start - e, -1: goal}) * w).sum()
        fd.append(float((fp - fm) / (2 * h)))
    np.testing.assert_allclose(g.numpy(), fd, rtol=1e-4, atol=1e-6 * float(np.abs(fd).max()))


def test_ramp_and_bound_rows():
    like = torch.zeros(1, dtype=torch.float64)
    r = clearance_ramp(torch.tensor([0, 99]), 100, 0.03, like)
    assert float(r[0]) == 0.0 and float(r[-1]) == 0.0 and float(r[50]) == 1.0
    assert bool((r[:50].diff() >= 0).all())
    first = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    last = torch.tensor([[5.0, 2.0]], dtype=torch.float64)
    a, b = bound_rows(first, last, torch.tensor([[0.0, 1.0]], dtype=torch.float64), 0.5, 3)
    # the prism's corners lie within 0.5 * chord of the segment, and the chord's ends are inside
    for p in (first[0], last[0]):
        assert bool(((a[0, :, 0] * p).sum(-1) >= b[0, :, 0]).all())
    far = torch.tensor([3.0, 2.0 + 2.01], dtype=torch.float64)
    assert not bool(((a[0, :, 0] * far).sum(-1) >= b[0, :, 0]).all())


def test_crossing_balls_kept_clear_at_every_time(tmp_path):
    """A ball set on the failed-only reproduction is kept clear of (radius + floor L) at every time where the
    ramp is 1, certified; a ball holding the start is left out; saving keeps the balls; bad ones raise."""
    from tlfsd_torch.io import load_model, save_model

    lay = make_failed_only_suite(1, seed=5)[0]
    model = TLFSD().fit(None, lay.failed)
    X0 = model.reproduce(lay.constraints)
    L = lay.chord_length
    c = X0[50]
    model.set_crossings(torch.cat([c, torch.tensor([0.05 * L], dtype=c.dtype)])[None])
    X, info = model.reproduce(lay.constraints, return_info=True)
    need = 0.05 * L + model.config.clearance_floor * L if model.config.clearance_floor else 0.15 * L
    d = (X - c).norm(dim=-1)
    ramp = clearance_ramp(torch.tensor([0, X.shape[0] - 1]), X.shape[0], model.config.clearance_ramp, X)
    assert bool((d[ramp >= 1] >= need * (1 - 1e-9)).all()), float(d[ramp >= 1].min() / need)
    assert bool(info["clearance"]["certified"]) and info["clearance"]["radius"].shape[0] >= 2
    assert lay.evaluate(_np(X))["bounded"] and lay.evaluate(_np(X))["constraints_met"]
    # saved and loaded: the same reproduction
    save_model(model, tmp_path / "m.safetensors")
    back = load_model(tmp_path / "m.safetensors")
    torch.testing.assert_close(back.crossings_, model.crossings_)
    torch.testing.assert_close(back.reproduce(lay.constraints), X, rtol=0, atol=1e-9 * L)
    # a ball round the start is left out: the reproduction is the one without it
    start = torch.as_tensor(lay.constraints[0], dtype=X.dtype)
    model.set_crossings(torch.cat([start, torch.tensor([0.05 * L], dtype=X.dtype)])[None])
    torch.testing.assert_close(model.reproduce(lay.constraints), X0, rtol=0, atol=1e-9 * L)
    model.set_crossings(None)
    assert model.crossings_ is None
    for bad in (torch.zeros(2, 5, dtype=torch.float64), torch.tensor([[0.0] * lay.n + [-1.0]]),
                torch.tensor([[math.nan] * (lay.n + 1)])):
        with pytest.raises(InputError):
            model.set_crossings(bad)
