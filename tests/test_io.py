"""Saving and loading fitted models (safetensors, no pickle): exact round trips and clear errors."""

import json
import struct

import pytest
import torch
from shared_fits import ROUND_TRIP, ROUND_TRIP_IDS, round_trip_case
from shared_fits import task as shared_task

from tlfsd_torch import TLFSD
from tlfsd_torch.errors import InputError
from tlfsd_torch.io import load_model, read_metadata, save_model


@pytest.fixture(scope="module")
def task():
    return shared_task("multimodal", 5, 2)  # make_task("multimodal", 5, n=2), shared: only read


@pytest.mark.parametrize("case", range(len(ROUND_TRIP)), ids=ROUND_TRIP_IDS)
def test_round_trip_reproduces_exactly(tmp_path, case):
    c = round_trip_case(case)  # the fit on task(), shared with tests/tlfsd/test_buffers.py: only read here
    m = c.model
    path = tmp_path / "model.safetensors"
    save_model(m, path, metadata={"dataset": "unit-test"})
    m2 = load_model(path)
    X1, i1 = c.X, c.info  # m.reproduce(c.cons, return_info=True)
    X2, i2 = m2.reproduce(c.cons, return_info=True)
    assert torch.equal(X1, X2)
    assert torch.equal(i1["eta"], i2["eta"]) and torch.equal(i1["mode"], i2["mode"])
    assert m2.hyperparameters() == m.hyperparameters()
    assert read_metadata(path)["dataset"] == "unit-test"
    for k, v in m.fitted_state().items():
        w = m2.fitted_state()[k]
        assert torch.equal(v, w) or (v.isnan().all() and w.isnan().all()), k


def test_file_is_safetensors_not_pickle(task, tmp_path):
    m = TLFSD(n_points=30).fit(task.successful, task.failed)
    path = tmp_path / "m.safetensors"
    save_model(m, path)
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])  # a plain JSON header, then raw tensor bytes
    assert "successful" in header and header["__metadata__"]["format"] == "tlfsd_torch.TLFSD"
    assert b"\x80\x04" not in raw[:2] and not raw.startswith(b"PK")  # no pickle protocol / zip archive


def test_errors(tmp_path, task):
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.safetensors")
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(2)}, str(other))
    with pytest.raises(InputError, match="not a tlfsd_torch model"):
        load_model(other)
    m = TLFSD(n_points=30).fit(task.successful, task.failed)
    st = m.fitted_state()
    del st["cartesian.successful.mean"]
    with pytest.raises(InputError):
        TLFSD.from_fitted_state(m.hyperparameters(), st)
    with pytest.raises(InputError, match="unknown hyperparameters"):
        TLFSD.from_fitted_state({**m.hyperparameters(), "bogus": 1}, m.fitted_state())


def test_mode_labels_round_trip_and_files_without_them(task, tmp_path):
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    m = TLFSD(n_points=40).fit(task.successful, task.failed)
    path = tmp_path / "m.safetensors"
    save_model(m, path)
    m2 = load_model(path)
    assert m2.mode_labels_.dtype == torch.long and torch.equal(m2.mode_labels_, m.mode_labels_)
    assert torch.equal(TLFSD.from_fitted_state(m.hyperparameters(), m.fitted_state()).mode_labels_, m.mode_labels_)
    # a file written before the labels were kept (no "mode_labels") loads and reproduces the same
    with safe_open(str(path), framework="pt") as fh:
        meta = fh.metadata()
    tensors = load_file(str(path))
    del tensors["mode_labels"]
    older = tmp_path / "older.safetensors"
    save_file(tensors, str(older), metadata=meta)
    m3 = load_model(older)
    assert m3.mode_labels_ is None and "mode_labels" not in m3.fitted_state()
    cons = {0: task.constraints[0], -1: task.constraints[max(task.constraints)]}
    assert torch.equal(m3.reproduce(cons), m.reproduce(cons))
    fresh = TLFSD(n_points=40)
    fresh.load_state_dict(m3.state_dict())
    assert fresh.mode_labels_ is None
    # labels of the wrong shape are refused
    bad = {**m.fitted_state(), "mode_labels": torch.zeros(len(task.successful) + 1, dtype=torch.long)}
    with pytest.raises(InputError, match="mode_labels"):
        TLFSD.from_fitted_state(m.hyperparameters(), bad)
