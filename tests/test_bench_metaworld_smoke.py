"""benchmarks/bench_metaworld.py end to end on two episodes (its own process: it caps its address space)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("metaworld")
pytest.importorskip("gymnasium_robotics")

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_metaworld.py"


def test_bench_writes_task_method_rates(tmp_path):
    out, details = tmp_path / "rates.json", tmp_path / "details.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, str(BENCH), "--episodes", "2", "--tasks", "pointmaze-umaze,reach-wall-v3",
                        "--methods", "tlfsd,straight", "--successful", "3", "--failed", "3",
                        "--json", str(out), "--details", str(details)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rates = json.loads(out.read_text())
    assert set(rates) == {"pointmaze-umaze", "reach-wall-v3"}
    for task, by_method in rates.items():
        assert set(by_method) == {"tlfsd", "straight"}, task
        assert all(0.0 <= v <= 1.0 for v in by_method.values())
    assert rates["pointmaze-umaze"]["straight"] == 0.0   # straight at the goal sticks on the U's wall
    d = json.loads(details.read_text())
    assert d["reach-wall-v3"]["demos"] == {"successful": 3, "failed": 3, "kinds": d["reach-wall-v3"]["demos"]["kinds"]}
    assert "| reach-wall-v3 | 3 + 3 |" in r.stdout


def test_bench_fits_with_a_given_smoothness(tmp_path):
    details = tmp_path / "details.json"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run([sys.executable, str(BENCH), "--episodes", "1", "--tasks", "pointmaze-umaze",
                        "--methods", "tlfsd", "--smoothness", "0.002", "--details", str(details)],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(details.read_text())["pointmaze-umaze"]["settings"] == {"smoothness": 0.002}
