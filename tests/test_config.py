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
