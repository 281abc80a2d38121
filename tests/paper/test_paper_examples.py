"""The paper's comparisons on the paper's own data, ../shared/data.

Each test runs one experiment of :mod:`tlfsd_torch.paper` without its figure and
asserts the measured claims; they skip where the data are absent.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tlfsd_torch.paper import curves, pushing, reaching, writing
from tlfsd_torch.paper.data import find_data_dir

pytestmark = pytest.mark.skipif(find_data_dir() is None,
                                reason="paper data ../shared/data is absent (set TLFSD_DATA to run these)")


@pytest.fixture(autouse=True)
def one_thread():
    # the machine is shared: one thread keeps these tests' time predictable (they are tiny problems)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_writing_table_I():
    r = writing.run(figure=False)
    m = r.values["metrics"]
    t, dmp, lte = m["TLFSD"], m["DMP"], m["LTE"]
    print("\n" + r.text())
    # SSE (mean form) and SEA: TLFSD below both baselines (paper: 29.2 / 2.1 vs 140.4 / 4.9 and 154.0 / 5.6)
    assert t[0] < dmp[0] and t[0] < lte[0]
    assert t[1] < dmp[1] and t[1] < lte[1]
    # CRV: LTE lowest (paper 1.0); our LTE row reproduces the paper's exactly
    assert lte[2] < dmp[2] and lte[2] < t[2]
    assert lte == pytest.approx((154.0, 5.58, 0.96), abs=0.01)
    assert r.values["constraint_error"]["TLFSD"] <= 1e-6 and r.values["constraint_error"]["LTE"] <= 1e-6
    if writing.multi_coordinate_available():
        # multi-coordinate TLFSD keeps the curvature: CRV below the Cartesian TLFSD's for both weightings
        assert r.values["multi_coordinate"]
        for k in r.values["multi_coordinate"]:
            assert m[k][2] < t[2]
    assert r.all_hold or not writing.multi_coordinate_available() and all(c.holds for c in r.claims[:2])


def test_pushing_ends_level():
    r = pushing.run(figure=False)
    lv, tails = r.values["level"], r.values["tail"]
    lo, hi = r.values["band"]
    print("\n" + r.text())
    # TLFSD, 3 failed + 1 successful, one reproduction: ends level. The trust region gives the failed set
    # no weight here (eta = 0); the failed demos do not corrupt the reproduction, which is the paper's point
    assert lv["TLFSD, 3 failed + 1 successful"]
    assert r.values["eta"] < r.values["eta_critical"]
    # wEM with 1 successful: with the failed demos as older demos (weights n**4/10 over the recording order)
    # the end rises clearly above the band, towards the failed demos
    assert not lv["wEM, 1 successful, failed as older demos"]
    assert tails["wEM, 1 successful, failed as older demos"][0] > hi
    # with 3 successful it ends level under every reading of the paper's weights
    for reading in pushing.WEM_READINGS:
        assert lv[f"wEM, 3 successful, {reading}"]
    # what the data says for the other readings of wEM-1: out of the band by less than 10% of its width,
    # below it (the GMR undershoots the lowest successful demo), not rising: level to the eye
    for reading in pushing.WEM_READINGS[1:]:
        a, b = tails[f"wEM, 1 successful, {reading}"]
        assert b <= hi and lo - a < 0.1 * (hi - lo)
    assert r.all_hold


def test_curves_constraints_and_failed_mean():
    r = curves.run(figure=False)
    print("\n" + r.text())
    assert set(r.values["X"]) == {"successful only", "failed only", "both"}
    for name, e in r.values["constraint_error"].items():
        assert e <= 1e-6, name
    near = r.values["near_failed"]
    assert near["successful only"] < near["both"]
    for X in r.values["X"].values():
        assert np.isfinite(X).all()
    assert r.all_hold


def test_reaching_obstacle():
    r = reaching.run(figure=False)
    print("\n" + r.text())
    assert r.values["successful only"]["crosses"]
    both = r.values["successful + failed"]
    assert not both["crosses"] and both["inside"] == 0 and both["clearance"] > 0
    assert r.all_hold


def test_run_all_writes_report(tmp_path):
    from tlfsd_torch.paper import main, run_all

    out = run_all(tmp_path, only=["writing_2d"], verbose=False)
    text = out["report"].read_text()
    assert out["report"] == tmp_path / "paper_results.md"
    assert "29.2" in text and "154.0" in text and "holds" in text
    assert (tmp_path / "writing_dmp_lte.png").stat().st_size > 10_000
    # the command line skips cleanly without data
    assert main(["--out", str(tmp_path / "x"), "--data", str(tmp_path / "nowhere")]) == 0


# PaperData.constraints_at: the data's constraint indices re-indexed by phase for a model's n_points


def test_constraints_at_own_sampling_equals_constraints():
    from tlfsd_torch.paper.data import PAPER_SETS, load_paper_data

    for name in PAPER_SETS:
        d = load_paper_data(name)
        c = d.constraints_at(d.n_points)
        assert sorted(c) == sorted(d.constraints), name
        for i, v in d.constraints.items():
            np.testing.assert_array_equal(c[i], v)
            assert c[i] is not v  # a copy: editing it leaves the data alone


def test_constraints_at_maps_endpoints_to_ends():
    from tlfsd_torch.paper.data import load_paper_data

    d = load_paper_data("iterate_from_failure_2d")
    assert d.n_points == 75 and sorted(d.constraints) == [0, 74]
    for n in (2, 3, 50, 75, 100, 333):
        c = d.constraints_at(n)
        assert sorted(c) == [0, n - 1], n
        np.testing.assert_array_equal(c[0], d.constraints[0])
        np.testing.assert_array_equal(c[n - 1], d.constraints[74])


def test_constraints_at_maps_interior_via_point_by_phase():
    from tlfsd_torch.paper.data import load_paper_data

    for name, via, cases in (("curves_2d", 25, {100: 51, 99: 50, 26: 13}),
                             ("multicoordinate_2d", 65, {50: 32, 200: 131, 100: 65})):
        d = load_paper_data(name)
        T = d.n_points
        assert via in d.constraints and 0 < via < T - 1
        for n, j in cases.items():
            c = d.constraints_at(n)
            assert sorted(c) == [0, j, n - 1], (name, n)
            assert j == round(via * (n - 1) / (T - 1))
            assert abs(j / (n - 1) - via / (T - 1)) <= 0.5 / (n - 1)  # same phase, to half a sample
            np.testing.assert_array_equal(c[j], d.constraints[via])


def test_constraints_at_rejects_bad_n_points():
    from tlfsd_torch.errors import ConstraintError, InputError, TooFewPointsError
    from tlfsd_torch.paper.data import load_paper_data

    d = load_paper_data("curves_2d")
    for bad in (1, 0, -5):
        with pytest.raises(TooFewPointsError, match="n_points"):
            d.constraints_at(bad)
    for bad in (2.5, 100.0, "100", None, True):
        with pytest.raises(InputError, match="n_points"):
            d.constraints_at(bad)
    with pytest.raises(ValueError):  # InputError is a ValueError
        d.constraints_at(1)
    assert sorted(d.constraints_at(np.int64(100))) == [0, 51, 99]
    # two points are too few for three constraints: the via-point and the goal would share index 1
    with pytest.raises(ConstraintError, match="same index|both fall"):
        d.constraints_at(2)


def test_default_model_with_constraints_at_ends_at_the_goal():
    from tlfsd_torch import TLFSD
    from tlfsd_torch.paper.data import load_paper_data

    d = load_paper_data("iterate_from_failure_2d")
    model = TLFSD().fit(failed=d.failed)  # n_points=100, the data have 75
    X = model.reproduce(d.constraints_at(model.n_points)).detach().cpu().numpy()
    assert X.shape[0] == 100
    np.testing.assert_allclose(X[0], d.constraints[0], atol=1e-6)
    np.testing.assert_allclose(X[-1], d.constraints[74], atol=1e-6)
