"""The single-demo baseline: the nearest successful demonstration, warped onto the new constraints.

:class:`NearestDemo` keeps every successful demonstration (resampled to ``n_points``). For a
constraint dict ``{index: point}`` it picks the demo whose own points at the constrained indices
lie nearest to the constraint points (the sum of squared distances: for a plan follower, the
start, the via points and the goal it conditions on), and returns it warped so that it meets
every constraint exactly:

- the offsets ``e_i = c_i - d_i`` at the constrained indices ``i_1 < ... < i_k``;
- between two consecutive constrained indices, the linear blend of the offsets at its two ends,
  ``e(t) = (1 - w) e_{i_j} + w e_{i_{j+1}}``, ``w = (t - i_j) / (i_{j+1} - i_j)``;
- before the first and after the last constrained index, that end's offset (a shift);
- the result ``X = D + e``: the demo's shape kept, the constraints met to round-off.

With the demo's own points as constraints the demo itself comes back. The failed set is ignored:
this is what one successful demonstration gives without any learning across demos. It is the
same :class:`~tlfsd_torch.baselines.base.TrajectoryLearner` interface as TLFSD's, so a plan
follower (:class:`~tlfsd_torch.envs.metaworld.PlanFollower`, :class:`~tlfsd_torch.envs.pointmaze.
MazePlanFollower`) drives it as it drives TLFSD; ``reproduce(..., return_info=True)`` also gives
``info["mode_members"] = (j,)``, the chosen demo as a one-demo mode, so that MetaWorld's follower
plays the plan with that demo's own timing (horizon, via phases, gripper profile) and plans
again with it. The second plan's constraints (that demo's via phases and offsets) may make
another demo the nearest where two are about equally near (1 of 20 push-wall episodes from the
crowd at demo seed 4000): that demo is then warped and played with the first one's timing.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from ..errors import NoDemonstrationsError, NotFittedError, TooFewPointsError
from ..preprocess import Resampler, as_demo_set
from ..quadratic.constraints import parse_constraints

__all__ = ["NearestDemo", "warp_through"]


def warp_through(D: Tensor, index: Tensor, value: Tensor) -> Tensor:
    """The demos ``D (R, T, n)`` warped through the points ``value (R, k, n)`` at ``index (k,)`` (sorted).

    Adds to each demo the piecewise linear blend of its offsets ``value - D[:, index]`` (held
    constant before the first index and after the last); ``k = 0`` returns ``D``.
    """
    R, T, n = D.shape
    if index.numel() == 0:
        return D.clone()
    E_pin = value - D[:, index]                                     # (R, k, n)
    if index.numel() == 1:
        return D + E_pin[:, :1].expand(R, T, n)
    t = torch.arange(T, dtype=D.dtype, device=D.device)
    knots = index.to(D.dtype)
    # per point, the segment [knots[j], knots[j + 1]] it lies in (the first or last one outside
    # them), and the weight of its right end (clamped: a constant offset outside the knots)
    j = torch.clamp(torch.searchsorted(knots, t, right=True) - 1, 0, index.numel() - 2)
    left, right = knots[j], knots[j + 1]
    w = torch.clamp((t - left) / (right - left), 0.0, 1.0)[None, :, None]
    E = (1 - w) * E_pin[:, j] + w * E_pin[:, j + 1]
    X = D + E
    X[:, index] = value                                             # exactly, not to round-off
    return X


class NearestDemo:
    """The nearest successful demonstration, adapted to the constraints by a piecewise linear warp.

    Parameters
    ----------
    n_points : int
        Points ``T`` the demonstrations are resampled to (and a reproduction has).
    resample : "arclength", "time" or callable
        Resampler of the demonstrations (:mod:`tlfsd_torch.preprocess`); use the one the model it
        is compared with uses (MetaWorld's followers play plans in time: ``"time"``).
    match : sequence of int, optional
        The constraint indices the nearest demo is chosen by (those of them the dict gives);
        default every constrained index.
    dtype, device : torch dtype and device of the computation and the output.

    Notes
    -----
    ``fit`` keeps all successful demos; the failed set is ignored.
    """

    def __init__(self, n_points: int = 100, *, resample: Resampler = "arclength",
                 match: Sequence[int] | None = None, dtype: torch.dtype = torch.float64, device: Any = None) -> None:
        if int(n_points) < 3:
            raise TooFewPointsError(f"NearestDemo needs n_points >= 3, got {n_points}")
        self.n_points = int(n_points)
        self.resample = resample
        self.match = None if match is None else tuple(int(i) % self.n_points for i in match)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.demos: Tensor | None = None

    def fit(self, successful: Any = None, failed: Any = None) -> NearestDemo:
        """Keep the successful demonstrations, resampled to ``n_points``; ``failed`` is ignored."""
        S = as_demo_set(successful, name="successful", n_points=self.n_points, resampler=self.resample,
                        dtype=self.dtype, device=self.device)
        if S.shape[0] == 0:
            raise NoDemonstrationsError("NearestDemo needs at least one successful demonstration")
        self.demos = S
        return self

    def nearest(self, index: Tensor, value: Tensor) -> tuple[Tensor, Tensor]:
        """For each of the ``R`` constraint sets ``value (R, k, n)`` at ``index (k,)``: the nearest
        demo's index ``(R,)`` and its squared distance ``(R,)`` (over :attr:`match`)."""
        if self.demos is None:
            raise NotFittedError("call NearestDemo.fit(successful=[...]) before reproduce")
        use = torch.ones(index.numel(), dtype=torch.bool, device=index.device)
        if self.match is not None:
            use = torch.tensor([int(i) in self.match for i in index], dtype=torch.bool, device=index.device)
        P = self.demos[:, index[use]]                                # (M, k', n)
        d2 = ((value[:, None, use] - P[None]) ** 2).sum(dim=(-1, -2))  # (R, M)
        best = torch.argmin(d2, dim=1)
        return best, d2.gather(1, best[:, None])[:, 0]

    def reproduce(self, constraints: dict | None = None, *, return_info: bool = False) -> Any:
        """The nearest demo warped through ``{time index: point}``: ``(T, n)``, or ``(B, T, n)`` when a
        point is batched ``(B, n)``.

        With ``return_info``: ``(X, info)``, ``info["demo"]`` the chosen demos' indices into the
        successful set ``(R,)``, ``info["distance"]`` their root summed squared distances ``(R,)``,
        and (unbatched) ``info["mode_members"] = (j,)``.
        """
        if self.demos is None:
            raise NotFittedError("call NearestDemo.fit(successful=[...]) before reproduce")
        T, n = self.demos.shape[1:]
        con = parse_constraints(constraints, T, n, dtype=self.dtype, device=self.device)
        best, d2 = self.nearest(con.index, con.value)
        X = warp_through(self.demos[best], con.index, con.value)
        X = X if con.batched else X[0]
        if not return_info:
            return X
        info: dict[str, Any] = {"demo": best, "distance": d2.sqrt()}
        if not con.batched:
            info["mode_members"] = (int(best[0]),)
        return X, info

    def __repr__(self) -> str:
        m = len(self.demos) if self.demos is not None else 0
        return f"NearestDemo(n_points={self.n_points}, resample={self.resample!r}, demos={m})"
