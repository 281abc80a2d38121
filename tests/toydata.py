"""Toy demonstrations shared by the tests: noisy arcs over a chord (import as ``from toydata import ...``).

``tests/conftest.py`` puts this folder on ``sys.path``, so a test file in any subfolder can import
it; the fixture ``toy_demos`` hands out :func:`arcs` too.

- :func:`arcs`: successful arcs above the chord ``(0, 0) -> (10, 0)`` (height 3, +-10 %), failed
  ones flatter (15-30 % of the height) through the middle, both with point noise 0.05.
- :func:`arc_sets`: several sets of noisy, scaled arcs as ``(M_i, T, n)`` tensors.
- :func:`clean_arcs`: noise-free arcs ``(s, a sin(pi s))`` of given heights, one ``(B, T, 2)`` tensor.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["arcs", "arc_sets", "clean_arcs"]


def _chord_and_bump(s: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The chord ``10 s e0`` and the bump ``3 sin(pi s) e1``, each ``(T, n)``."""
    base = np.stack([s * 10, np.zeros_like(s)] + [np.zeros_like(s)] * (n - 2), -1)
    bump = np.zeros_like(base)
    bump[:, 1] = 3 * np.sin(np.pi * s)
    return base, bump


def arcs(seed: int = 0, n: int = 2, M: int = 3, N: int = 2, T: int = 40) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``M`` successful and ``N`` failed demos, each ``(T, n)`` float64 (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed of ``numpy.random.default_rng``.
    n : int
        Spatial dimension (>= 2; the extra coordinates are noise around 0).
    M, N : int
        Numbers of successful and failed demos.
    T : int
        Points per demo.
    """
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, T)
    base, bump = _chord_and_bump(s, n)
    succ = [base + bump * (1 + 0.1 * rng.standard_normal()) + 0.05 * rng.standard_normal(base.shape) for _ in range(M)]
    fail = [base + 0.3 * bump * rng.uniform(0.5, 1) + 0.05 * rng.standard_normal(base.shape) for _ in range(N)]
    return succ, fail


def arc_sets(sizes: tuple[int, ...] = (3, 1, 5, 2), T: int = 40, n: int = 2,
             seed: int = 0) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Sets of noisy arcs ``(10 t, 3 sin(pi t), t^2, ...)`` scaled by ``1 +- 10 %``, at ``t = linspace(0, 1, T)``.

    Returns
    -------
    (list of Tensor (M_i, T, n), Tensor (T,))
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    base = np.stack([10 * t, 3 * np.sin(np.pi * t)] + [t**2] * (n - 2), -1)
    sets = []
    for M in sizes:
        demos = [base * (1 + 0.1 * rng.standard_normal()) + 0.05 * rng.standard_normal(base.shape) for _ in range(M)]
        sets.append(torch.tensor(np.stack(demos)))
    return sets, torch.tensor(t)


def clean_arcs(amps: list[float], T: int = 30) -> torch.Tensor:
    """Noise-free arcs ``(s, a sin(pi s))``, ``s = linspace(0, 1, T)``, one per height ``a``: ``(len(amps), T, 2)``."""
    s = torch.linspace(0, 1, T, dtype=torch.float64)
    return torch.stack([torch.stack([s, a * torch.sin(torch.pi * s)], -1) for a in amps])
