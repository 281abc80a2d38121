"""Building blocks of human-like demonstrations, in the canonical frame (``A = 0``, ``B = e1``, ``|AB| = 1``).

A demonstration is a noise-free :class:`DemoPath` (the straight line between two end points plus
bump offsets of :func:`bump` profiles) sampled like a person would (:func:`demo_from_path`): its
own number of samples (60-200), a random monotone time warp blended with a minimum-jerk profile
(:func:`time_warp`), smooth noise that vanishes at both ends (:func:`smooth_noise`) and a little
sensor noise. Every function draws from the :class:`numpy.random.Generator` it is given, in a
fixed order, so a task is a deterministic function of its seed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "smootherstep",
    "random_bump",
    "bump",
    "perpendicular",
    "rotate_about_e1",
    "smooth_noise",
    "time_warp",
    "DemoPath",
    "demo_from_path",
    "noisy_ends",
    "blend",
]


def smootherstep(x: np.ndarray) -> np.ndarray:
    """Perlin's ``6x^5 - 15x^4 + 10x^3`` on ``x`` clipped to ``[0, 1]`` (same shape)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def random_bump(rng: np.random.Generator, center: float, halfwidth: float) -> dict[str, Any]:
    """Parameters of a bump profile b(s) with b(center) = 1 and b(0) = b(1) = 0 (an arc or a plateau)."""
    center = float(np.clip(center, 0.12, 0.88))
    if rng.random() < 0.55:
        return {"shape": "arc", "c": center, "k": float(rng.uniform(2.2, 6.0))}
    ramp = float(rng.uniform(0.18, 0.35))
    plateau = float(halfwidth + rng.uniform(0.0, 0.12))
    s1 = max(center - plateau - ramp, 0.0)
    s4 = min(center + plateau + ramp, 1.0)
    return {
        "shape": "plateau",
        "s1": s1,
        "r1": max(min(ramp, center - s1), 0.05),
        "s4": s4,
        "r2": max(min(ramp, s4 - center), 0.05),
    }


def bump(p: dict[str, Any], s: np.ndarray) -> np.ndarray:
    """The bump profile ``p`` (from :func:`random_bump`) at phases ``s`` (shape ``(T,)``)."""
    if p["shape"] == "arc":
        c, k = p["c"], p["k"]
        s = np.clip(s, 0.0, 1.0)
        with np.errstate(divide="ignore"):
            logb = k * c * np.log(s / c) + k * (1.0 - c) * np.log((1.0 - s) / (1.0 - c))
        return np.exp(logb)
    return smootherstep((s - p["s1"]) / p["r1"]) * smootherstep((p["s4"] - s) / p["r2"])


def perpendicular(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random unit vector perpendicular to e1, shape ``(n,)``."""
    if n == 2:
        return np.array([0.0, 1.0 if rng.random() < 0.5 else -1.0])
    v = rng.standard_normal(n)
    v[0] = 0.0
    return v / np.linalg.norm(v)


def rotate_about_e1(v: np.ndarray, angle: float) -> np.ndarray:
    """Rotate a 3-D vector about e1 by ``angle`` (2-D: unchanged unless angle ~ pi: reflect)."""
    if v.shape[0] == 2:
        return v if math.cos(angle) >= 0 else -v
    c, s = math.cos(angle), math.sin(angle)
    return np.array([v[0], c * v[1] - s * v[2], s * v[1] + c * v[2]])


def smooth_noise(rng: np.random.Generator, s: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """Smooth random perturbation over phase ``s`` (shape (T,)), zero at both ends, std ~ sigma; ``(T, n)``."""
    J = 4
    f = rng.uniform(0.5, 3.5, size=(J, n))
    ph = rng.uniform(0.0, 2.0 * np.pi, size=(J, n))
    a = rng.standard_normal((J, n)) / np.sqrt(J)
    sg = np.linspace(0.0, 1.0, 257)
    ref = np.einsum("jn,jtn->tn", a, np.sin(2 * np.pi * f[:, None, :] * sg[None, :, None] + ph[:, None, :]))
    norm = max(float(np.std(ref)), 1e-12)
    w = np.einsum("jn,jtn->tn", a, np.sin(2 * np.pi * f[:, None, :] * s[None, :, None] + ph[:, None, :]))
    taper = np.sin(np.pi * np.clip(s, 0.0, 1.0))[:, None] ** 0.5
    return sigma / norm * w * taper


def time_warp(rng: np.random.Generator, T: int) -> np.ndarray:
    """Random monotone map from T uniform time samples to path phase in [0, 1] (both ends fixed)."""
    tau = np.linspace(0.0, 1.0, T)
    mj = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)  # minimum-jerk position profile
    # Random positive speed profile: exp of a smooth random function.
    J = 3
    f = rng.uniform(0.3, 2.5, size=J)
    ph = rng.uniform(0.0, 2.0 * np.pi, size=J)
    a = rng.normal(0.0, 0.35, size=J)
    speed = np.exp(np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * tau[None, :] + ph[:, None]), axis=0))
    r = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
    r /= r[-1]
    beta = rng.uniform(0.2, 0.85)
    w = beta * mj + (1.0 - beta) * r
    w[0], w[-1] = 0.0, 1.0
    return w


class DemoPath:
    """A noise-free path in the canonical frame: a straight line (p0 -> p1) plus bump offsets.

    Parameters
    ----------
    p0, p1 : ndarray, shape (n,)
        End points.
    bumps : list of (dict, ndarray (n,))
        Bump profiles (:func:`random_bump`) and the offset vector each scales.
    """

    def __init__(self, p0: np.ndarray, p1: np.ndarray, bumps: list[tuple[dict[str, Any], np.ndarray]]):
        self.p0, self.p1, self.bumps = p0, p1, bumps

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """Points at phases ``s`` (shape ``(T,)``), shape ``(T, n)``."""
        s = np.asarray(s, dtype=np.float64)
        X = (1.0 - s)[:, None] * self.p0 + s[:, None] * self.p1
        for prm, vec in self.bumps:
            X = X + bump(prm, s)[:, None] * vec
        return X


def demo_from_path(rng: np.random.Generator, path: DemoPath, n: int, sigma: float) -> np.ndarray:
    """Sample a path like a person would: own length, time warp, smooth + sensor noise; ``(T, n)``."""
    T = int(rng.integers(60, 201))
    s = time_warp(rng, T)
    X = path(s) + smooth_noise(rng, s, n, sigma)
    X = X + rng.normal(0.0, 0.03 * sigma, size=X.shape)  # small sensor noise
    return X


def noisy_ends(rng: np.random.Generator, A: np.ndarray, B: np.ndarray,
               start_std: float = 0.006) -> tuple[np.ndarray, np.ndarray]:
    """A demo's own start and end: ``A`` plus noise of std ``start_std``, then ``B`` plus noise of std 0.006."""
    n = A.shape[0]
    return A + rng.normal(0.0, start_std, n), B + rng.normal(0.0, 0.006, n)


def blend(X: np.ndarray, start: np.ndarray, goal: np.ndarray, r: float) -> np.ndarray:
    """Move the ends of X (shape (T, n)) onto start/goal; the offsets fade out over a fraction r."""
    T = X.shape[0]
    s = np.linspace(0.0, 1.0, T)
    if r >= 1.0:
        w0, w1 = 1.0 - s, s
    else:
        w0 = 1.0 - smootherstep(s / r)
        w1 = smootherstep((s - (1.0 - r)) / r)
    return X + w0[:, None] * (start - X[0]) + w1[:, None] * (goal - X[-1])
