"""The scaling benchmarks' bookkeeping (benchmarks/bench_scale.py, bench_lerobot_scale.py), without running a fit."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))  # bench_lerobot_scale imports bench_scale
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(M, n=7, k=2, fit=1.0, rss=900.0, cold=10.0, ari=1.0, clear=1.0):
    return {"M": M, "N": M // 3, "n": n, "modes": k, "status": "ok", "fit_s": fit, "peak_rss_mb": rss,
            "repro_cold_ms": cold, "repro_warm_ms": 1.0, "starts_1000_ms": 20.0, "ari": ari, "clear": clear,
            "n_modes_found": 3}


def test_goal_verdicts_and_table_rows():
    b = _load("bench_scale")
    rows = [_row(10), _row(100, fit=2.0), _row(1000, fit=19.0, cold=25.0, rss=5000.0, clear=0.9),
            _row(1000, n=3, ari=None), {"M": 300, "n": 7, "modes": 2, "status": "timeout after 150 s"}]
    b.goals(rows)
    g10, g100, g1000, g3, gt = (r["goals"] for r in rows)
    assert set(g10.values()) == {None, True}  # no size goal applies at M = 10; ARI and clearance pass
    assert g100["rep<=2x"] is True and g100["x/100<=12"] is None
    assert g1000["fit<20s"] is True and g1000["RSS<4GB"] is False and g1000["rep<=2x"] is False
    assert g1000["x/100<=12"] is True and rows[2]["fit_ratio_1000_100"] == 9.5 and g1000["clear>=95%"] is False
    assert g3["fit<20s"] is None and g3["ARI>=.9"] is None  # n = 3; no mode labels
    assert gt["clear>=95%"] is False
    lines = [b.fmt(r) for r in rows]
    assert "FAIL" in lines[2] and "n/a" in lines[3] and "timeout after 150 s" in lines[4]
    assert all(len(ln.split("|")) >= 2 for ln in lines) and len(b.HEAD.split("|")) == len(lines[0].split("|"))


def test_lerobot_benchmark_episodes_have_exact_lengths():
    b = _load("bench_lerobot_scale")
    task, eps, labels = b.episodes(8, 50, 7, 2, seed=0)
    assert len(eps) == 8 and sum(labels) == 6 and all(X.shape == (50, 7) for X in eps)
    # resampling keeps the ends of each demo
    np.testing.assert_allclose(eps[0][[0, -1]], task.successful[0][[0, -1]])
