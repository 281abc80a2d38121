"""Laplacian Trajectory Editing (LTE) with positional constraints.

Nierhoff, Hirche and Nakamura, "Spatial adaption of robot trajectories based on Laplacian
trajectory editing", Autonomous Robots 40(1), 2016. The demonstration ``D`` (``T`` points) is
encoded by its Laplacian coordinates ``Delta = L D``; a new trajectory ``X`` keeps them as well as
possible while meeting positional constraints ``x_{t_i} = c_i``::

    X* = argmin_X |L X - L D|_F^2   subject to   x_{t_i} = c_i

``L`` is the un-halved Laplacian of the TLFSD paper (diagonal 2, off-diagonals -1, boundary rows
``[2 -2 0 ...]`` and ``[... 0 -2 2]``; its rows sum to 0, so ``L`` annihilates translations). Each
spatial coordinate is independent, so one least-squares problem serves all ``n`` columns.

Two treatments of the constraints:

- ``weight=None`` (default): exact, by elimination. With ``E = X - D`` the pinned rows of ``E``
  are ``c_i - d_{t_i}`` and the free rows minimise ``|L_F E_F + L_P E_P|``; solved by a QR
  factorisation of ``L_F`` (shared by every batch element).
- ``weight=w``: the soft form of the paper, ``|L (X - D)|^2 + w sum_i |x_{t_i} - c_i|^2``, solved
  as a stacked least-squares problem by QR (heavy weights, e.g. ``1e9``, approach the exact one).

With the demonstration's own values at the constrained indices LTE returns the demonstration;
shifting every constraint by ``v`` shifts the result by ``v``. With no constraints it returns the
demonstration (the minimiser is only defined up to a translation; the demo is the one chosen).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ..errors import InputError, NoDemonstrationsError, NotFittedError, TooFewPointsError
from ..preprocess import Resampler, as_demo_set
from ..quadratic.constraints import parse_constraints
from ..quadratic.objective import laplacian_stencil

__all__ = ["LTE"]


class LTE:
    """Laplacian Trajectory Editing of one demonstration (Nierhoff et al. 2016).

    Parameters
    ----------
    n_points : int
        Number of points ``T`` the demonstration is resampled to (and the output has).
    resample : "arclength", "time" or callable
        Resampler applied to the demonstration (see :mod:`tlfsd_torch.preprocess`); ``"time"``
        keeps a demo that already has ``n_points`` points unchanged.
    weight : float or None
        ``None``: constraints met exactly (elimination). A positive float: soft constraints with
        that weight on the squared constraint error.
    dtype, device : torch dtype and device of the computation and the output.

    Notes
    -----
    ``fit`` keeps **one** demonstration, the first successful one: LTE edits a single trajectory.
    Other successful demos and the failed set are ignored (LTE cannot use failures).
    """

    def __init__(
        self,
        n_points: int = 100,
        *,
        resample: Resampler = "arclength",
        weight: float | None = None,
        dtype: torch.dtype = torch.float64,
        device: Any = None,
    ) -> None:
        if int(n_points) < 3:
            raise TooFewPointsError(f"LTE needs n_points >= 3, got {n_points}")
        if weight is not None and not float(weight) > 0:
            raise InputError(f"weight must be None (exact constraints) or a positive float, got {weight!r}")
        self.n_points = int(n_points)
        self.resample = resample
        self.weight = None if weight is None else float(weight)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.demo: Tensor | None = None

    def laplacian(self) -> Tensor:
        """The dense ``(T, T)`` un-halved Laplacian ``L`` used by LTE."""
        return laplacian_stencil(self.n_points, halved=False, dtype=self.dtype, device=self.device).dense()

    def fit(self, successful: Any = None, failed: Any = None) -> LTE:
        """Keep the first successful demonstration (resampled to ``n_points``); ``failed`` is ignored."""
        S = as_demo_set(successful, name="successful", n_points=self.n_points, resampler=self.resample,
                        dtype=self.dtype, device=self.device)
        if S.shape[0] == 0:
            raise NoDemonstrationsError(
                "LTE needs one successful demonstration to edit; pass successful=[demo] (failed demos are ignored)"
            )
        self.demo = S[0]
        return self

    @property
    def n_dims(self) -> int:
        if self.demo is None:
            raise NotFittedError("call LTE.fit(successful=[demo]) before using the model")
        return int(self.demo.shape[-1])

    def reproduce(self, constraints: dict | None = None) -> Tensor:
        """Edit the demonstration to meet ``{time index: point}`` constraints.

        Points are ``(n,)`` or batched ``(B, n)``; indices may be negative. Returns ``(T, n)``, or
        ``(B, T, n)`` when any point is batched.
        """
        if self.demo is None:
            raise NotFittedError("call LTE.fit(successful=[demo]) before reproduce")
        D = self.demo
        T, n = D.shape
        con = parse_constraints(constraints, T, n, dtype=self.dtype, device=self.device)
        idx = con.index
        R = con.value.shape[0]
        E_pin = con.value - D[idx]  # (R, k, n): required displacement at the pinned points
        L = self.laplacian()
        if idx.numel() == 0:
            X = D.expand(R, T, n).clone()
        elif self.weight is None:
            free = torch.ones(T, dtype=torch.bool, device=self.device)
            free[idx] = False
            LF, LP = L[:, free], L[:, idx]  # (T, T-k), (T, k)
            Q, U = torch.linalg.qr(LF)  # LF has full column rank once a point is pinned
            rhs = -(LP @ E_pin)  # (R, T, n)
            EF = torch.linalg.solve_triangular(U, Q.transpose(-1, -2) @ rhs, upper=True)
            E = D.new_zeros(R, T, n)
            E[:, free] = EF
            E[:, idx] = E_pin
            X = D + E
        else:
            k = idx.numel()
            sw = self.weight ** 0.5
            S = torch.zeros(k, T, dtype=self.dtype, device=self.device)
            S[torch.arange(k, device=self.device), idx] = sw
            A = torch.cat([L, S], 0)  # (T + k, T)
            Q, U = torch.linalg.qr(A)
            rhs = torch.cat([D.new_zeros(R, T, n), sw * E_pin], 1)
            E = torch.linalg.solve_triangular(U, Q.transpose(-1, -2) @ rhs, upper=True)
            X = D + E
        return X if con.batched else X[0]

    def __repr__(self) -> str:
        w = "exact" if self.weight is None else f"weight={self.weight:g}"
        return f"LTE(n_points={self.n_points}, resample={self.resample!r}, {w})"
