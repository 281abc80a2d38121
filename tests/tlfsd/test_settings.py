"""Settings that cannot go stale: every TLFSDConfig field set after fit equals a fresh fit with it."""

from __future__ import annotations

import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.config import TLFSDConfig
from tlfsd_torch.demo import fig1_problem
from tlfsd_torch.errors import InputError, RefitRequiredError
from tlfsd_torch.tasks import make_task

ALL = ("cartesian", "tangent", "laplacian")
T = 20  # equal or not at any resolution; every case's change still matters at 20 points (checked below)

# (field, base settings, changes): the base makes the change matter (checked below)
CASES = [
    ("smoothness", {}, {"smoothness": 0.05}),
    ("lam", {}, {"lam": 30.0}),
    ("failure_strength", {}, {"failure_strength": 0.5}),
    ("eta", {}, {"eta": 0.01}),
    ("budget", {}, {"budget": "tube"}),
    ("divergence_budget", {}, {"divergence_budget": 0.05}),
    ("alpha", {"coordinates": ALL}, {"alpha": (0.2, 0.3, 0.5)}),
    ("covariance", {}, {"covariance": "paper"}),
    ("constraint_mode", {}, {"constraint_mode": "penalty"}),
    ("penalty", {"constraint_mode": "penalty"}, {"penalty": 10.0}),
    ("modes", {}, {"modes": "none"}),
    ("strict", {"eta": 0.01}, {"strict": True}),
    ("n_components", {}, {"n_components": 2}),
    ("k_range", {}, {"k_range": (1, 2)}),
    ("reg_covar", {}, {"reg_covar": 0.05}),
    ("coordinates", {}, {"coordinates": ("cartesian", "tangent")}),
    ("coordinates+alpha", {"coordinates": ALL, "alpha": (0.2, 0.3, 0.5)},
     {"coordinates": ("tangent", "cartesian"), "alpha": (0.5, 0.5)}),
    ("failure", {"clearance_floor": 0.3}, {"failure": "weight"}),
    ("clearance", {}, {"clearance": 3.0}),
    ("clearance_floor", {}, {"clearance_floor": 0.3}),
    ("clearance_ramp", {"clearance_floor": 0.3}, {"clearance_ramp": 0.3}),
    ("bound", {"clearance_floor": 0.3}, {"bound": 0.3}),
]


@pytest.fixture(scope="module")
def task():
    return make_task("multimodal", 5, n=2)  # failed demos and several modes


def _constraints(task):
    start = torch.as_tensor(task.constraints[0], dtype=torch.float64)
    starts = start + torch.linspace(-0.1, 0.1, 4, dtype=torch.float64)[:, None] * float(start.norm() + 1)
    return {0: starts, -1: task.constraints[max(task.constraints)]}


def _reproduction(model, cons):
    X, info = model.reproduce(cons, return_info=True)
    return X, info["eta"], info["mode"], info["smoothness"]


def _assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x, y), (x, y)


def test_every_field_is_covered():
    tested = {f for _, _, ch in CASES for f in ch}
    assert tested | TLFSDConfig.RESAMPLING_FIELDS == set(TLFSDConfig.field_names())


@pytest.mark.parametrize("field,base,changes", CASES, ids=[c[0] for c in CASES])
def test_setting_after_fit_equals_fresh_fit(task, field, base, changes):
    cons = _constraints(task)
    model = TLFSD(n_points=T, **base).fit(task.successful, task.failed)
    before = _reproduction(model, cons)  # fills the plan cache
    if len(changes) == 1:
        (name, value), = changes.items()
        setattr(model, name, value)  # the property calls configure
    else:
        model.configure(**changes)
    after = _reproduction(model, cons)
    fresh = TLFSD(n_points=T, **{**base, **changes}).fit(task.successful, task.failed)
    _assert_same(after, _reproduction(fresh, cons))
    assert not torch.equal(before[0], after[0]), f"{field}: the data should make this setting matter"
    assert model.config == fresh.config
    if set(changes) & TLFSDConfig.ENCODING_FIELDS:
        for k, v in fresh.fitted_state().items():
            assert torch.equal(v, model.fitted_state()[k]), k


@pytest.mark.parametrize("changes", [{"n_points": 30}, {"resample": "time"}])
def test_resampling_fields_need_a_refit(task, changes):
    model = TLFSD(n_points=T).fit(task.successful, task.failed)
    with pytest.raises(RefitRequiredError, match="new model"):
        model.configure(**changes)
    with pytest.raises(RefitRequiredError):
        setattr(model, *next(iter(changes.items())))
    assert model.n_points == T and model.resample == "arclength"
    model.configure(n_points=T)  # no change: allowed
    unfitted = TLFSD(n_points=T)
    unfitted.configure(**changes)  # before fit anything goes
    assert getattr(unfitted, next(iter(changes))) == next(iter(changes.values()))


def test_invalid_change_leaves_the_model_unchanged(task):
    kw = {"n_points": T, "coordinates": ("cartesian", "tangent"), "alpha": (1.0, 2.0)}
    model = TLFSD(**kw).fit(task.successful, task.failed)
    X0 = model.reproduce(task.constraints)
    with pytest.raises(InputError):
        model.smoothness = -1.0
    with pytest.raises(InputError, match="unknown"):
        model.configure(bogus=1)
    with pytest.raises(InputError, match="alpha"):
        model.alpha = (1.0, 2.0, 3.0)  # three weights for two coordinates
    with pytest.raises(InputError, match="alpha"):
        model.coordinates = ALL  # three coordinates need three weights: change both together
    assert model.config == TLFSDConfig(**kw)
    assert torch.equal(model.reproduce(task.constraints), X0)


def test_configure_returns_the_model_and_reads_give_values_in_force():
    m = TLFSD(strict=True)
    assert m.configure(smoothness=0.02) is m and m.smoothness == 0.02
    assert m.eta == 1.0 and m.modes == "none" and m.alpha == (1.0,)  # strict defaults, equal weights
    assert m.config.eta is None and m.config.modes == "auto" and m.config.alpha is None


def test_issue_reproductions():
    """The issue's cases on the Fig. 1 problem: each setting follows at once, as in a fresh model."""
    S, F, cons, _, n_points, _ = fig1_problem()
    model = TLFSD(n_points=n_points).fit(S, F)
    model.reproduce(cons)
    for name, value in (("failure_strength", 0.5), ("smoothness", 0.1), ("budget", "tube")):
        setattr(model, name, value)
        X, info = model.reproduce(cons, return_info=True)
        fresh = TLFSD.from_config(model.config).fit(S, F)
        Xf, info_f = fresh.reproduce(cons, return_info=True)
        assert torch.equal(X, Xf), name
        assert torch.equal(info["eta"], info_f["eta"]) and torch.equal(info["smoothness"], info_f["smoothness"])
    assert float(info["eta"]) == pytest.approx(0.5 * float(info["eta_critical"]))
