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
