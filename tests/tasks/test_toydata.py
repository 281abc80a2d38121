"""The shared toy demonstrations (tests/toydata.py) import from a test subfolder, and the fixture hands them out."""

from __future__ import annotations

import numpy as np
import torch
from toydata import arc_sets, arcs, clean_arcs


def test_arcs_shapes_and_determinism(toy_demos):
    succ, fail = arcs(3, n=3, M=4, N=2, T=25)
    assert len(succ) == 4 and len(fail) == 2 and all(D.shape == (25, 3) for D in succ + fail)
    again = toy_demos(3, n=3, M=4, N=2, T=25)
    assert all(np.array_equal(a, b) for a, b in zip(succ + fail, again[0] + again[1], strict=True))
    # successful arcs rise about 3 above the chord, failed ones stay lower
    assert min(D[:, 1].max() for D in succ) > 2.0 > max(D[:, 1].max() for D in fail)


def test_arc_sets_and_clean_arcs():
    sets, t = arc_sets((2, 3), T=17, n=3)
    assert [tuple(S.shape) for S in sets] == [(2, 17, 3), (3, 17, 3)] and t.shape == (17,)
    X = clean_arcs([0.3, 0.0], T=11)
    assert X.shape == (2, 11, 2) and X.dtype == torch.float64
    assert float(X[0, 5, 1]) == 0.3 and float(X[1].abs()[:, 1].max()) == 0.0
