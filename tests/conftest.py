"""Shared test set-up: ``tests/`` on ``sys.path`` (for ``from toydata import ...`` in every subfolder) and fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)

import toydata  # noqa: E402


@pytest.fixture
def toy_demos():
    """:func:`toydata.arcs`: ``toy_demos(seed=0, n=2, M=3, N=2, T=40) -> (successful, failed)``."""
    return toydata.arcs


def once_per_session(tmp_path_factory: pytest.TempPathFactory, name: str, produce) -> dict:
    """``produce(folder) -> dict`` (JSON), run once per test session, also under pytest-xdist: the first
    worker to get here produces (in a folder all workers share), the others wait for it and read its result.
    A producer that raises leaves no result: the next worker to get here tries again."""
    import json
    import os

    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the session's folder, above each worker's own
    folder, done = root / f"once-{name}", root / f"once-{name}.json"
    with FileLock(str(root / f"once-{name}.lock")):
        if not done.exists():
            folder.mkdir(exist_ok=True)
            result = produce(folder)
            tmp = done.with_suffix(".tmp")
            tmp.write_text(json.dumps(result))
            tmp.replace(done)
    return json.loads(done.read_text())


@pytest.fixture(scope="session")
def once(tmp_path_factory):
    """``once(name, produce) -> dict``: :func:`once_per_session` with this session's temporary folders."""
    return lambda name, produce: once_per_session(tmp_path_factory, name, produce)


# a fresh interpreter imports the package step by step and prints, after each step, every module then loaded
# (one JSON line per step: the steps before a failing one still count)
IMPORT_STEPS = ("import tlfsd_torch", "from tlfsd_torch import TLFSD", "import tlfsd_torch.datasets, tlfsd_torch.cli")
_IMPORT_STEPS_CODE = """
import json, sys
for step in {steps!r}:
    exec(step)
    print("@step", json.dumps([step, sorted(sys.modules)]), flush=True)
"""


class FreshImports:
    """What a fresh interpreter had imported after each of :data:`IMPORT_STEPS` (done in that order)."""

    def __init__(self, result: dict):
        self.result = result

    def modules_after(self, step: str) -> set[str]:
        """``sys.modules`` after ``step`` (and the steps before it); fails, with the interpreter's stderr,
        where the interpreter did not get that far."""
        assert step in IMPORT_STEPS, step
        steps = dict(self.result["steps"])
        assert step in steps, (f"the fresh interpreter did not get past {step!r} (exit status "
                               f"{self.result['returncode']}):\n{self.result['stderr'][-3000:]}")
        return set(steps[step])


@pytest.fixture(scope="session")
def fresh_imports(once) -> FreshImports:
    """:class:`FreshImports` of ONE fresh interpreter (environment inherited, run from the repository root),
    for every test that checks what importing the package pulls in."""
    import json
    import os
    import subprocess

    def produce(_folder: Path) -> dict:
        code = _IMPORT_STEPS_CODE.format(steps=IMPORT_STEPS)
        r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                           env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=300)
        steps = [json.loads(line.split(" ", 1)[1]) for line in r.stdout.splitlines() if line.startswith("@step ")]
        return {"returncode": r.returncode, "stderr": r.stderr, "steps": steps}

    return FreshImports(once("fresh_imports", produce))
