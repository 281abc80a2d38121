"""tlfsd_torch.tuning on a toy problem: argument checks, the default metric's pieces, apply.

The tuning run on the paper's Fig. 6 data is in tests/test_multicoordinate.py.
"""

from __future__ import annotations

import pytest
import torch

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.tuning import coordinate_distances, failed_distance, similarity_loss, tune

ALL = ("cartesian", "tangent", "laplacian")


def _arcs(amps, T=30):
    s = torch.linspace(0, 1, T, dtype=torch.float64)
    return torch.stack([torch.stack([s, a * torch.sin(torch.pi * s)], -1) for a in amps])


@pytest.fixture(scope="module")
def toy():
    S, F = _arcs([0.3, 0.35, 0.32]), _arcs([0.0, 0.02])
    model = TLFSD(n_points=30, n_components=2, coordinates=ALL, alpha=(0.2, 0.3, 0.5)).fit(S, F)
    cons = {0: torch.tensor([0.0, 0.05], dtype=torch.float64), -1: torch.tensor([1.0, 0.0], dtype=torch.float64)}
    return model, cons, S, F


def test_distances_vanish_on_the_demos_and_are_translation_invariant_in_shape():
    S = _arcs([0.3, 0.3])
    d = coordinate_distances(S[0], S)
    assert set(d) == set(ALL) and all(float(v) < 1e-20 for v in d.values())
    shifted = coordinate_distances(S[0] + 0.5, S)
    assert float(shifted["cartesian"]) > 1.0
    assert float(shifted["tangent"]) < 1e-20 and float(shifted["laplacian"]) < 1e-20
    assert float(failed_distance(S[0], S[:0])) == 0.0
    assert float(similarity_loss(S[0], S, S[1:], failed_reference=1.0)) == pytest.approx(10.0)  # full hinge


def test_bad_arguments(toy):
    model, cons, _, _ = toy
    with pytest.raises(InputError, match="params"):
        tune(model, cons, params=("lam",))
    with pytest.raises(InputError, match="params"):
        tune(model, cons, params=())
    with pytest.raises(InputError, match="steps"):
        tune(model, cons, steps=-1)
    with pytest.raises(InputError, match="init_alpha"):
        tune(model, cons, init_alpha=(1.0, 0.0, 1.0))
    cart = TLFSD(n_points=30, n_components=2).fit(_arcs([0.3, 0.35]))
    with pytest.raises(InputError, match="several coordinates"):
        tune(cart, cons)


def test_tune_leaves_the_model_alone_and_apply_sets_the_best(toy):
    model, cons, _, _ = toy
    before = model.reproduce(cons)
    res = tune(model, cons, params=("alpha", "smoothness", "failure_strength"), steps=3, lr=0.2)
    assert len(res.history) == 4 and res.loss <= res.initial_loss
    assert sum(res.alpha) == pytest.approx(1.0) and 0 <= res.failure_strength < 1
    assert torch.equal(model.reproduce(cons), before)
    expected = model.reproduce(cons, alpha=torch.tensor(res.alpha, dtype=torch.float64),
                               smoothness=res.smoothness, failure_strength=res.failure_strength)
    res.apply(model)
    try:
        assert model.alpha == pytest.approx(res.alpha) and model.smoothness == res.smoothness
        torch.testing.assert_close(model.reproduce(cons), expected, rtol=0, atol=1e-9)
    finally:
        model.configure(alpha=(0.2, 0.3, 0.5), smoothness=0.01, failure_strength=None)
    assert torch.equal(model.reproduce(cons), before)
