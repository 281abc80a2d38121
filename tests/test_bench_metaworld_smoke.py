"""benchmarks/bench_metaworld.py end to end on two episodes (its own process: it caps its address space).

The runs are done by one fresh interpreter (:mod:`batch_runs`: the script as ``__main__``, one run after the
other, each with its own ``sys.argv``, output and exit status), once per session; each test reads its run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

pytest.importorskip("metaworld")
pytest.importorskip("gymnasium_robotics")

from batch_runs import Result, Run, run_in_one_interpreter  # noqa: E402

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_metaworld.py"


def _produce(d: Path) -> dict:
    files = {"rates": d / "rates.json", "details": d / "details.json", "smooth_details": d / "smooth" / "details.json",
             "seeds": d / "seeds" / "rates.json", "seeds_details": d / "seeds" / "details.json"}
    runs = [Run("rates", ["--episodes", "2", "--tasks", "pointmaze-umaze,reach-wall-v3", "--methods", "tlfsd,straight",
                          "--successful", "3", "--failed", "3", "--json", str(files["rates"]),
                          "--details", str(files["details"])], script=str(BENCH)),
            Run("smoothness", ["--episodes", "1", "--tasks", "pointmaze-umaze", "--methods", "tlfsd",
                               "--smoothness", "0.002", "--details", str(files["smooth_details"])], script=str(BENCH)),
            Run("seeds", ["--episodes", "2", "--tasks", "pointmaze-random", "--methods", "tlfsd,nearest_demo",
                          "--successful", "3", "--failed", "3", "--demo-seeds", "2000,2100",
                          "--json", str(files["seeds"]), "--details", str(files["seeds_details"])], script=str(BENCH))]
    results = run_in_one_interpreter(runs, d / "batch", BENCH.parents[1], timeout=600,
                                     env=dict(os.environ, OMP_NUM_THREADS="1"))
    return {"files": {k: str(v) for k, v in files.items()}, "runs": {r.name: r.to_dict() for r in results}}


@pytest.fixture(scope="module")
def bench(once):
    return once("bench_metaworld_smoke", _produce)


def test_bench_writes_task_method_rates(bench):
    r = Result.from_dict(bench["runs"]["rates"]).check()
    rates = json.loads(Path(bench["files"]["rates"]).read_text())
    assert set(rates) == {"pointmaze-umaze", "reach-wall-v3"}
    for task, by_method in rates.items():
        assert set(by_method) == {"tlfsd", "straight"}, task
        assert all(0.0 <= v <= 1.0 for v in by_method.values())
    assert rates["pointmaze-umaze"]["straight"] == 0.0   # straight at the goal sticks on the U's wall
    d = json.loads(Path(bench["files"]["details"]).read_text())
    dm = d["reach-wall-v3"]["demos"]
    assert dm == {"successful": 3, "failed": 3, "kinds": dm["kinds"], "labels": dm["labels"]}
    assert sum(dm["labels"]) == 3 and len(dm["kinds"]) == 6
    assert "| reach-wall-v3 | 3 + 3 |" in r.stdout


def test_bench_fits_with_a_given_smoothness(bench):
    Result.from_dict(bench["runs"]["smoothness"]).check()
    assert json.loads(Path(bench["files"]["smooth_details"]).read_text())["pointmaze-umaze"]["settings"] == {
        "smoothness": 0.002}


def test_bench_runs_several_demo_seeds(bench):
    r = Result.from_dict(bench["runs"]["seeds"]).check()
    rates = json.loads(Path(bench["files"]["seeds"]).read_text())
    assert set(rates) == {"pointmaze-random"} and set(rates["pointmaze-random"]) == {"tlfsd", "nearest_demo"}
    for by_seed in rates["pointmaze-random"].values():
        v = list(by_seed["per_seed"].values())
        assert set(by_seed["per_seed"]) == {"2000", "2100"}
        assert by_seed["mean"] == sum(v) / 2 and by_seed["min"] == min(v)
    d = json.loads(Path(bench["files"]["seeds_details"]).read_text())["pointmaze-random"]
    assert set(d) == {"2000", "2100"} and d["2000"]["demos"]["successful"] == 3
    assert "| pointmaze-random | 2000 | 3 + 3 |" in r.stdout and "| pointmaze-random | 2 |" in r.stdout
