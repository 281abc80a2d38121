"""TLFSDConfig: frozen, hashable, validated, JSON round trip; the model takes it as its settings."""

from __future__ import annotations

import dataclasses
import json

import pytest

from tlfsd_torch import TLFSD
from tlfsd_torch.config import PAPER_ALPHA, TLFSDConfig, check_weights
from tlfsd_torch.errors import InputError, TooFewPointsError
from tlfsd_torch.quadratic.coordinates import COORDINATES, coordinate_bandwidth, coordinate_stencil


def test_frozen_hashable_and_round_trip():
    cfg = TLFSDConfig(coordinates=COORDINATES, alpha=PAPER_ALPHA, k_range=[1, 3], smoothness=1)
    assert cfg.k_range == (1, 3) and cfg.smoothness == 1.0 and isinstance(cfg.smoothness, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.smoothness = 0.5
    assert hash(cfg) == hash(TLFSDConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))))
    assert TLFSDConfig.from_dict(cfg.to_dict()) == cfg
    assert {cfg: 1}[cfg.replace()] == 1


@pytest.mark.parametrize("changes,error", [
    ({"n_points": 2}, TooFewPointsError), ({"n_components": 0}, InputError), ({"k_range": (3, 2)}, InputError),
    ({"covariance": "full"}, InputError), ({"smoothness": 0.0}, InputError), ({"failure_strength": 1.0}, InputError),
    ({"budget": "none"}, InputError), ({"coordinates": ("cartesian", "cartesian")}, InputError),
    ({"alpha": (1.0, 2.0)}, InputError), ({"coordinates": ("tangent",)}, InputError)
])
def test_validation(changes, error):
    with pytest.raises(error):
        TLFSDConfig().replace(**changes)
    with pytest.raises(error):
        TLFSD(**changes)


def test_unknown_settings():
    with pytest.raises(InputError, match="unknown"):
        TLFSDConfig().replace(bogus=1)
    with pytest.raises(InputError, match="unknown"):
        TLFSDConfig.from_dict({"bogus": 1})
    with pytest.raises(TypeError):
        TLFSD(bogus=1)  # a constructor keeps Python's own error for a wrong keyword


def test_derived_values():
    cfg = TLFSDConfig(coordinates=("tangent", "cartesian", "laplacian"), strict=True)
    assert cfg.encoded_coordinates == ("cartesian", "tangent", "laplacian")
    assert cfg.weights == (1.0, 1.0, 1.0) and cfg.eta_limit == 1.0 and cfg.mode_selection == "none"
    assert cfg.bandwidth == 2 == coordinate_bandwidth(cfg.coordinates)
    assert cfg.encoding_key == cfg.replace(smoothness=0.5, budget="tube").encoding_key
    assert cfg.encoding_key != cfg.replace(n_components=2).encoding_key
    assert TLFSDConfig(modes="auto").encoding_key != TLFSDConfig(modes="auto", strict=True).encoding_key
    assert cfg.changed_fields(cfg.replace(eta=0.1, penalty=2.0)) == {"eta", "penalty"}
    assert check_weights((1, 2), ("cartesian", "tangent")) == (1.0, 2.0)
    with pytest.raises(InputError, match="alpha"):
        check_weights((0.0, 0.0), ("cartesian", "tangent"))


def test_model_takes_the_config():
    cfg = TLFSDConfig(n_points=30, smoothness=0.02, coordinates=("cartesian", "tangent"))
    m = TLFSD.from_config(cfg)
    assert m.config == cfg and m.n_points == 30 and m.smoothness == 0.02
    assert TLFSD(**{k: v for k, v in m.hyperparameters().items() if k != "dtype"}).config == cfg
    assert [f.name for f in dataclasses.fields(TLFSDConfig)] == list(TLFSDConfig.field_names())
    with pytest.raises(InputError):
        coordinate_stencil("polar", 5)


# solve-time settings with bad values: the message must not depend on where the setting comes from
PER_CALL_BAD = [("smoothness", -1.0), ("smoothness", 0.0), ("failure_strength", 1.0), ("failure_strength", -0.1),
                ("eta", -1.0), ("divergence_budget", float("nan")), ("budget", "none"), ("clearance", -1.0),
                ("clearance_ramp", 0.9), ("bound", 0.0), ("constraint_mode", "soft"), ("alpha", (1.0, 2.0)),
                ("strict", "yes"), ("failure", "both")]


def _message(fn) -> tuple[type, str]:
    with pytest.raises(InputError) as e:
        fn()
    return type(e.value), str(e.value)


@pytest.mark.parametrize("name,value", PER_CALL_BAD)
def test_errors_are_identical_through_constructor_configure_and_call(tiny_fit, name, value):
    model, cons = tiny_fit
    import torch

    through_init = _message(lambda: TLFSD(n_points=model.n_points, **{name: value}))
    through_configure = _message(lambda: model.configure(**{name: value}))
    through_call = _message(lambda: model.reproduce(cons, **{name: value}))
    assert through_init == through_configure == through_call
    if isinstance(value, float):  # a tensor is validated by its value
        as_tensor = torch.tensor(value, dtype=torch.float64)
        assert _message(lambda: model.reproduce(cons, **{name: as_tensor})) == through_init


def test_encoding_settings_cannot_change_for_one_call(tiny_fit):
    model, cons = tiny_fit
    for name, value in (("n_components", 2), ("coordinates", ("cartesian", "tangent")), ("n_points", 20)):
        with pytest.raises(InputError, match=f"{name} cannot change for one call"):
            model.reproduce(cons, **{name: value})
    with pytest.raises(InputError, match="unknown TLFSD settings"):
        model.reproduce(cons, smoothnes=0.1)


def test_a_call_setting_reuses_its_plan_and_equals_configure(tiny_fit):
    model, cons = tiny_fit
    X0 = model.reproduce(cons)
    X1 = model.reproduce(cons, failure_strength=0.5, smoothness=0.02)
    n = model.plan_cache_size
    for _ in range(3):
        assert torch_equal(model.reproduce(cons, failure_strength=0.5, smoothness=0.02), X1)
    assert model.plan_cache_size == n  # nothing new built: the call's plan is kept like the model's own
    assert torch_equal(model.reproduce(cons), X0) and model.plan_cache_size == n
    other = TLFSD(n_points=model.n_points, failure_strength=0.5, smoothness=0.02)
    other.load_state_dict(model.state_dict())
    assert torch_equal(other.reproduce(cons), X1)  # the same as a model configured with them
    assert model.smoothness == TLFSDConfig().smoothness  # the call changed nothing


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


@pytest.fixture(scope="module")
def tiny_fit():
    from toydata import arcs

    S, F = arcs(seed=3, n=2, M=3, N=2, T=30)
    model = TLFSD(n_points=30).fit(S, F)
    return model, {0: S[0][0], -1: S[0][-1]}
