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
