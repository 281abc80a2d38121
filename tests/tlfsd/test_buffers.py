"""The fitted state in registered buffers: .to(dtype / device), state_dict round trips, submodules."""

from __future__ import annotations

import pytest
import torch
from shared_fits import ROUND_TRIP, ROUND_TRIP_IDS, round_trip_case
from shared_fits import task as shared_task
from torch import nn

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import NotFittedError

ALL = ("cartesian", "tangent", "laplacian")
T = 40


@pytest.fixture(scope="module")
def task():
    return shared_task("multimodal", 5, 2)  # make_task("multimodal", 5, n=2), shared: only read


def _fit(task, kw, which="both"):
    return TLFSD(n_points=T, **kw).fit(task.successful if which != "failed" else None,
                                       task.failed if which != "successful" else None)


def _cons(task):
    start = torch.as_tensor(task.constraints[0], dtype=torch.float64)
    starts = start + torch.linspace(-0.1, 0.1, 5, dtype=torch.float64)[:, None] * float(start.norm() + 1)
    return {0: starts, -1: torch.as_tensor(task.constraints[max(task.constraints)], dtype=torch.float64)}


def _same(a, b, cons):
    Xa, ia = a.reproduce(cons, return_info=True)
    Xb, ib = b.reproduce(cons, return_info=True)
    assert torch.equal(Xa, Xb)
    assert torch.equal(ia["eta"], ib["eta"]) and torch.equal(ia["mode"], ib["mode"])


def test_state_is_in_buffers(task):
    m = _fit(task, {})
    names = dict(m.named_buffers())
    assert names and all("." not in k for k in names)
    assert set(m.state_dict()) == set(names)
    assert torch.equal(names["successful"], m.successful_)
    assert set(m.fitted_state()) == {k.replace("__", ".") for k in names}
    assert not dict(TLFSD().named_buffers())  # nothing before fit


@pytest.mark.parametrize("case", range(len(ROUND_TRIP)), ids=ROUND_TRIP_IDS)
def test_state_dict_into_a_fresh_unfitted_model(case):
    c = round_trip_case(case)  # the fit on task(), shared with tests/test_io.py, reproduced (plan cache filled)
    m = c.model
    fresh = TLFSD(**c.kw)
    assert not fresh.is_fitted
    fresh.load_state_dict(m.state_dict())
    assert fresh.is_fitted and fresh.modes_ == m.modes_
    assert "mode_labels" in m.state_dict() and torch.equal(fresh.mode_labels_, m.mode_labels_)
    Xb, ib = fresh.reproduce(c.cons, return_info=True)  # _same(m, fresh, c.cons), m's side already computed
    assert torch.equal(c.X, Xb)
    assert torch.equal(c.info["eta"], ib["eta"]) and torch.equal(c.info["mode"], ib["mode"])
    for k, v in m.fitted_state().items():
        w = fresh.fitted_state()[k]
        assert torch.equal(v, w) or (v.isnan().all() and w.isnan().all()), k


def test_load_replaces_a_fitted_state_of_other_shapes(task):
    small = TLFSD(n_points=T).fit(task.successful[:2], task.failed[:1])
    big = _fit(task, {})
    small.load_state_dict(big.state_dict())
    _same(small, big, _cons(task))


def test_load_of_a_mismatched_state_fails_clearly(task):
    m = _fit(task, {})
    with pytest.raises(RuntimeError, match="lacks"):
        TLFSD(n_points=T, coordinates=ALL).load_state_dict(m.state_dict())  # no tangent encodings
    with pytest.raises(RuntimeError, match="n_points"):
        TLFSD(n_points=T + 1).load_state_dict(m.state_dict())
    with pytest.raises(RuntimeError, match="Unexpected"):
        TLFSD(n_points=T).load_state_dict({**m.state_dict(), "bogus": torch.zeros(1)})


class _Holder(nn.Module):
    def __init__(self, **kw):
        super().__init__()
        self.inner = TLFSD(n_points=T, **kw)
        self.scale = nn.Parameter(torch.ones(()))


def test_as_a_submodule(task):
    h = _Holder()
    h.inner.fit(task.successful, task.failed)
    sd = h.state_dict()
    assert "inner.successful" in sd and "scale" in sd
    h2 = _Holder()
    h2.load_state_dict(sd)
    _same(h.inner, h2.inner, _cons(task))


def test_to_float32_follows_the_buffers(task):
    m = _fit(task, {"failure_strength": 0.5})
    cons = _cons(task)
    X64 = m.reproduce(cons)
    size = m.plan_cache_size
    m.reproduce(cons)
    assert m.plan_cache_size == size >= 1  # a second reproduction builds nothing new
    m32 = _fit(task, {"failure_strength": 0.5}).to(torch.float32)
    assert m32.dtype == torch.float32 and m32.successful_.dtype == torch.float32
    assert m32.fitted_state()["mode_members"].dtype == torch.bool
    X32 = m32.reproduce({k: torch.as_tensor(v, dtype=torch.float32) for k, v in cons.items()})
    assert X32.dtype == torch.float32
    torch.testing.assert_close(X32.double(), X64, rtol=1e-4, atol=1e-4 * float(X64.abs().max()))
    m.to(torch.float32)
    assert m.plan_cache_size == 0  # a conversion drops every cache


def test_to_cpu_and_an_unfitted_conversion(task):
    m = _fit(task, {})
    cons = _cons(task)
    X = m.reproduce(cons)
    assert m.to("cpu") is m and m.device == torch.device("cpu")
    assert torch.equal(m.reproduce(cons), X)
    u = TLFSD(n_points=T).to(torch.float32)
    assert u.dtype == torch.float32
    with pytest.raises(NotFittedError):
        u.reproduce(cons)
    assert u.fit(task.successful, task.failed).successful_.dtype == torch.float32


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_to_cuda_matches_cpu(task):
    m = _fit(task, {})
    cons = _cons(task)
    X = m.reproduce(cons)
    g = _fit(task, {}).to("cuda")
    assert g.device.type == "cuda" and g.successful_.is_cuda
    Xg = g.reproduce({k: v.cuda() for k, v in cons.items()})
    torch.testing.assert_close(Xg.cpu(), X, rtol=1e-9, atol=1e-9 * float(X.abs().max()))
    h = TLFSD(n_points=T, device="cuda")
    h.load_state_dict(m.state_dict())
    torch.testing.assert_close(h.reproduce({k: v.cuda() for k, v in cons.items()}).cpu(), X, rtol=1e-9,
                               atol=1e-9 * float(X.abs().max()))
