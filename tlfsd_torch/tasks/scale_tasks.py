"""Generated multimodal obstacle tasks of any size, for scaling benchmarks and mode-discovery tests.

The task lives in a *local* frame and is mapped to the world frame by ``world = scale * local @ R.T``
(``R`` a random rotation when ``rotate=True``), so that a method's results can be checked for
independence of units and orientation.

Local geometry (units: half the start-goal distance):

- start near ``-e0``, goal near ``+e0``;
- an axis-aligned obstacle box centred on the origin, half extents ``0.25`` along ``e0`` and ``0.3``
  along every other axis;
- successful demonstrations of mode ``j`` bend around the box on side ``d_j``: ``+e1, +e2, +e3`` for
  ``n >= 4`` and ``+e1, -e1, +e2`` for ``n = 3`` (one plane has only two lateral axes), with a random
  amplitude that clears the box by at least about ``0.1``, a random lateral offset (norm below
  ``0.1``, the same for every ``n``, so that the spread within a mode does not grow with ``n``),
  smooth noise, a random monotone time warp and a random length around ``points``;
- failed demonstrations go nearly straight from start to goal, through the box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import special_ortho_group

__all__ = ["ScaleTask", "make_scale_task"]

_BOX_HALF_AXIAL = 0.25
_BOX_HALF_LATERAL = 0.3
_START_SPREAD = 0.05  # std of the demonstrated starts around -e0 (local units)
_GOAL_SPREAD = 0.02
_MAX_OFFSET = 0.1  # largest lateral offset of a demo (norm, local units)


@dataclass(frozen=True, eq=False)
class ScaleTask:
    """A generated task: demonstrations, their true modes and the obstacle.

    Attributes
    ----------
    successful, failed : list of ndarray ``(T_i, n)``
        Demonstrations in world units, ``T_i`` around the requested ``points``.
    labels : ndarray ``(M,)`` of int
        True mode of each successful demonstration, in ``0 .. n_modes - 1``.
    n_modes : int
        Number of ways to succeed.
    start, goal : ndarray ``(n,)``
        Nominal start and goal (world); demonstrated ones are scattered around them.
    box_center : ndarray ``(n,)``
        Obstacle centre (world).
    box_half : ndarray ``(n,)``
        Obstacle half extents along the box axes (world units).
    rotation : ndarray ``(n, n)``
        Box axes as columns (``world = scale * local @ rotation.T``).
    scale : float
        World units per local unit.
    start_spread : float
        Standard deviation of the demonstrated starts around ``start`` (world units, per axis).
    """

    successful: list[np.ndarray]
    failed: list[np.ndarray]
    labels: np.ndarray
    n_modes: int
    start: np.ndarray
    goal: np.ndarray
    box_center: np.ndarray
    box_half: np.ndarray
    rotation: np.ndarray
    scale: float
    start_spread: float

    @property
    def n_dims(self) -> int:
        """Spatial dimension ``n``."""
        return int(self.start.shape[0])

    def box_frame(self, X: np.ndarray) -> np.ndarray:
        """Points in the box frame (world units, origin at the box centre): ``(..., n) -> (..., n)``."""
        return (np.asarray(X, dtype=float) - self.box_center) @ self.rotation

    def inside(self, X: np.ndarray) -> np.ndarray:
        """Whether each point lies in the obstacle: ``(..., n) -> (...)`` bool."""
        return np.all(np.abs(self.box_frame(X)) <= self.box_half, axis=-1)

    def hits_box(self, X: np.ndarray) -> bool:
        """Whether a trajectory ``(T, n)`` enters the box (checked at its points and segment midpoints)."""
        X = np.asarray(X, dtype=float)
        mid = 0.5 * (X[1:] + X[:-1])  # a coarse trajectory could otherwise step over a corner
        return bool(self.inside(X).any() or self.inside(mid).any())

    def sample_starts(self, n_starts: int, seed: int | np.random.Generator | None = None) -> np.ndarray:
        """Random start points drawn like the demonstrated ones.

        Parameters
        ----------
        n_starts : int
            Number of starts ``k``.
        seed : int, Generator or None
            Randomness.

        Returns
        -------
        ndarray ``(k, n)``
            World coordinates, Gaussian around ``start`` with ``start_spread`` per axis.
        """
        rng = np.random.default_rng(seed)
        local = rng.normal(0.0, self.start_spread, size=(n_starts, self.n_dims))
        return self.start + local @ self.rotation.T


def _mode_directions(n: int, n_modes: int) -> np.ndarray:
    """Side of the box (unit vector, local frame) that each mode passes on: ``(n_modes, n)``."""
    eye = np.eye(n)
    sides = [eye[1], -eye[1], eye[2]] if n == 3 else [eye[1], eye[2], eye[3]]
    return np.stack(sides[:n_modes])


def _plateau(s: np.ndarray) -> np.ndarray:
    """0 at the ends, 1 on ``s in [0.3, 0.7]`` (the stretch that passes the box), smooth ramps."""

    def step(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return x * x * x * (x * (6.0 * x - 15.0) + 10.0)

    return step((s - 0.08) / 0.22) * step((0.92 - s) / 0.22)


def _time_warp(rng: np.random.Generator, T: int) -> np.ndarray:
    """A random monotone map of ``T`` uniform times onto ``[0, 1]`` (both ends fixed): ``(T,)``."""
    u = np.linspace(0.0, 1.0, T)
    f = float(rng.integers(1, 3))
    beta = rng.uniform(-0.6, 0.6)  # |beta| < 1 keeps the derivative positive
    s = u + beta * np.sin(2.0 * np.pi * f * u) / (2.0 * np.pi * f)
    return np.clip(s, 0.0, 1.0) ** rng.uniform(0.8, 1.25)


def _lateral_offset(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random vector perpendicular to ``e0`` with norm below ``_MAX_OFFSET``: ``(n,)``."""
    v = rng.standard_normal(n)
    v[0] = 0.0
    return v / max(np.linalg.norm(v), 1e-12) * rng.uniform(0.0, _MAX_OFFSET)


def _smooth_noise(rng: np.random.Generator, s: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """Low-frequency noise (three sinusoids per axis) plus a little white noise: ``(T, n)``."""
    f = rng.uniform(0.5, 3.0, size=(3, n))
    ph = rng.uniform(0.0, 2.0 * np.pi, size=(3, n))
    a = rng.normal(0.0, sigma / np.sqrt(3.0), size=(3, n))
    X = (a[None] * np.sin(2.0 * np.pi * f[None] * s[:, None, None] + ph[None])).sum(1)
    return X + rng.normal(0.0, 0.1 * sigma, size=X.shape)


def _demo(rng: np.random.Generator, n: int, points: int, side: np.ndarray | None, cfg: dict) -> np.ndarray:
    """One local-frame demo ``(T_i, n)``: around the box on ``side``, or straight through it (``None``)."""
    T = max(10, int(round(points * rng.uniform(0.8, 1.2))))
    s = _time_warp(rng, T) if cfg["time_warp"] else np.linspace(0.0, 1.0, T)
    a = np.zeros(n)
    a[0] = -1.0
    a += rng.normal(0.0, _START_SPREAD, size=n)
    b = np.zeros(n)
    b[0] = 1.0
    b += rng.normal(0.0, _GOAL_SPREAD, size=n)
    lateral = _lateral_offset(rng, n)
    if side is not None:
        # at least 0.6 - 0.1 (offset) - noise away from the centre line, beyond the 0.3 half extent
        lateral = lateral + rng.uniform(0.6, 0.75) * side
    X = a + s[:, None] * (b - a) + _plateau(s)[:, None] * lateral
    return X + _smooth_noise(rng, s, n, cfg["noise"])


def make_scale_task(
    n_successful: int,
    n_dims: int,
    n_modes: int,
    *,
    n_failed: int | None = None,
    points: int = 200,
    seed: int | np.random.Generator | None = 0,
    scale: float = 1.0,
    rotate: bool = True,
    noise: float = 0.02,
    time_warp: bool = True,
) -> ScaleTask:
    """Generate a task with ``n_modes`` ways around an obstacle (see the module docstring).

    Parameters
    ----------
    n_successful : int
        Number ``M`` of successful demos; their modes are balanced (sizes differ by at most one)
        and shuffled.
    n_dims : int
        Spatial dimension ``n >= 3``.
    n_modes : int
        Number of modes, 1 to 3.
    n_failed : int, optional
        Number of failed demos (straight through the box); default ``n_successful // 3``.
    points : int
        Typical demo length; each ``T_i`` is drawn uniformly within 20% of it.
    seed : int, Generator or None
        Randomness (the same seed gives the same task).
    scale : float
        World units per local unit (the start-goal distance is ``2 * scale``).
    rotate : bool
        Map the task through a random rotation (else the identity).
    noise : float
        Per-axis amplitude of the smooth noise (local units).
    time_warp : bool
        Sample every demo with its own random monotone time warp (else uniformly in time).

    Returns
    -------
    ScaleTask
    """
    if n_dims < 3:
        raise ValueError(f"n_dims must be at least 3, got {n_dims}")
    if not 1 <= n_modes <= 3:
        raise ValueError(f"n_modes must be 1, 2 or 3, got {n_modes}")
    if n_successful < 0 or (n_failed is not None and n_failed < 0) or scale <= 0:
        raise ValueError("n_successful and n_failed must be >= 0 and scale > 0")
    rng = np.random.default_rng(seed)
    n_failed = n_successful // 3 if n_failed is None else n_failed
    sides = _mode_directions(n_dims, n_modes)
    labels = rng.permutation(np.arange(n_successful) % n_modes)
    cfg = {"noise": noise, "time_warp": time_warp}
    succ = [_demo(rng, n_dims, points, sides[j], cfg) for j in labels]
    fail = [_demo(rng, n_dims, points, None, cfg) for _ in range(n_failed)]
    # drawn last, so that the same seed gives the same local demos with and without rotation
    R = special_ortho_group.rvs(n_dims, random_state=rng) if rotate else np.eye(n_dims)

    def world(X: np.ndarray) -> np.ndarray:
        return scale * X @ R.T

    succ, fail = [world(x) for x in succ], [world(x) for x in fail]
    e0 = np.eye(n_dims)[0]
    half = np.full(n_dims, _BOX_HALF_LATERAL)
    half[0] = _BOX_HALF_AXIAL
    return ScaleTask(
        successful=succ, failed=fail, labels=labels.astype(np.int64), n_modes=n_modes,
        start=world(-e0), goal=world(e0), box_center=np.zeros(n_dims), box_half=scale * half,
        rotation=R, scale=float(scale), start_spread=scale * _START_SPREAD,
    )
