"""Discrete dynamic movement primitive (DMP) with the transformation system of Pastor et al. (2009).

Source: P. Pastor, H. Hoffmann, T. Asfour, S. Schaal, "Learning and Generalization of Motor Skills
by Learning from Demonstration", ICRA 2009, Eqs. (1)-(3). Per spatial dimension::

    tau dv = K (g - x) - D v - K (g - x0) s + K f(s)        (transformation system)
    tau dx = v
    tau ds = -alpha_s s                                      (canonical system, s(0) = 1)
    f(s)   = sum_i psi_i(s) w_i s / sum_i psi_i(s),   psi_i(s) = exp(-h_i (s - c_i)^2)

The centres ``c_i = exp(-alpha_s * linspace(0, 1, n_basis))`` are spread evenly in time; the widths
``h_i = 1 / (c_{i+1} - c_i)^2`` (the last uses the previous gap) make neighbours overlap at
``exp(-1)``. ``D = 2 sqrt(K)`` (critically damped) unless given.

Discretisation
--------------
Time runs over ``[0, tau]`` (``tau = 1``: the demonstration's duration) in ``n_points - 1`` fixed
steps ``dt = tau / (n_points - 1)`` of semi-implicit (symplectic) Euler::

    v_{k+1} = v_k + (dt / tau) (K (g - x_k) - D v_k - K (g - x0) s_k + K f(s_k)),
    x_{k+1} = x_k + (dt / tau) v_{k+1},       s_k = exp(-alpha_s k dt / tau)   (exact),

starting at rest (``v_0 = 0``). The forcing target is computed from the demonstration with the
same scheme (``v_{k+1} = tau (x_{k+1} - x_k) / dt``), so a forcing term that matched the target at
every step would replay the demonstration exactly; the basis expansion is its least-squares fit
(``fit_method="lstsq"``, default) or the locally weighted regression of Schaal et al.
(``fit_method="lwr"``: ``w_i = sum_k psi_i(s_k) s_k f_k / sum_k psi_i(s_k) s_k^2``), per dimension.

Everything is float64 torch and batched over start and goal values. The dynamics depend on
positions only through ``g - x``, ``g - x0`` and ``v``, so the rollout is exactly equivariant to
translating start and goal together.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from ..errors import (
    DimensionMismatchError,
    InputError,
    NoDemonstrationsError,
    NotFittedError,
    TooFewPointsError,
)
from ..preprocess import Resampler, as_demo_set
from .base import parse_start_goal

__all__ = ["DMP"]


class DMP:
    """Discrete DMP (Pastor et al. 2009) learned from one demonstration, adapted to new start and goal.

    Parameters
    ----------
    n_points : int
        Number of points of the (resampled) demonstration and of every reproduction.
    n_basis : int
        Number of Gaussian basis functions of the forcing term.
    K : float
        Spring constant of the transformation system (per unit ``tau^2``).
    D : float, optional
        Damping; default ``2 sqrt(K)`` (critically damped).
    alpha_s : float
        Decay rate of the canonical system; ``s(tau) = exp(-alpha_s)``.
    fit_method : {"lstsq", "lwr"}
        Least squares over all basis functions jointly (default, reproduces the demo closest) or
        locally weighted regression (one weighted scalar regression per basis function).
    reg : float
        Relative ridge added to the least-squares normal equations (``reg * mean diag``).
    resample : {"time", "arclength"} or callable
        How a demonstration is resampled to ``n_points`` (default ``"time"``: a DMP imitates the
        demonstration's speed profile too).
    dtype, device
        Of the fitted weights and of the reproductions (float64 by default).

    Notes
    -----
    ``fit`` uses the first successful demonstration only; ``failed`` demonstrations are ignored
    (a DMP has no notion of failure). ``reproduce`` accepts constraints at index 0 (start) and
    -1 / ``n_points - 1`` (goal) only.
    """

    def __init__(
        self,
        n_points: int = 100,
        n_basis: int = 30,
        K: float = 156.25,
        D: float | None = None,
        alpha_s: float = 25.0 / 3.0,
        *,
        fit_method: str = "lstsq",
        reg: float = 1e-10,
        resample: Resampler = "time",
        dtype: torch.dtype = torch.float64,
        device=None,
    ):
        if int(n_points) < 3:
            raise TooFewPointsError(f"n_points must be at least 3, got {n_points}")
        if int(n_basis) < 1:
            raise InputError(f"n_basis must be at least 1, got {n_basis}")
        if not (K > 0 and math.isfinite(K)):
            raise InputError(f"K must be positive and finite, got {K}")
        if D is not None and not (D >= 0 and math.isfinite(D)):
            raise InputError(f"D must be nonnegative and finite, got {D}")
        if not (alpha_s > 0 and math.isfinite(alpha_s)):
            raise InputError(f"alpha_s must be positive and finite, got {alpha_s}")
        if fit_method not in ("lstsq", "lwr"):
            raise InputError(f"fit_method must be 'lstsq' or 'lwr', got {fit_method!r}")
        self.n_points = int(n_points)
        self.n_basis = int(n_basis)
        self.K = float(K)
        self.D = 2.0 * math.sqrt(self.K) if D is None else float(D)
        self.alpha_s = float(alpha_s)
        self.fit_method = fit_method
        self.reg = float(reg)
        self.resample = resample
        self.dtype = dtype
        self.device = device
        self.tau = 1.0
        self.weights_: Tensor | None = None  # (n_basis, n)
        self.demo_: Tensor | None = None  # (n_points, n)

    # ---------------------------------------------------------------------------------------------
    # basis
    # ---------------------------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Integration step ``tau / (n_points - 1)``."""
        return self.tau / (self.n_points - 1)

    def _centres_widths(self) -> tuple[Tensor, Tensor]:
        kw = dict(dtype=self.dtype, device=self.device)
        c = torch.exp(-self.alpha_s * torch.linspace(0.0, 1.0, self.n_basis, **kw))
        if self.n_basis == 1:
            return c, torch.ones_like(c)
        gap = torch.diff(c).abs()
        gap = torch.cat([gap, gap[-1:]])
        return c, 1.0 / gap.square()

    def phase(self, n_steps: int | None = None) -> Tensor:
        """Canonical-system values ``s_k = exp(-alpha_s k dt / tau)``, shape (n_steps,)."""
        n = self.n_points if n_steps is None else int(n_steps)
        k = torch.arange(n, dtype=self.dtype, device=self.device)
        return torch.exp(-self.alpha_s * k * self.dt / self.tau)

    def basis(self, s: Tensor) -> Tensor:
        """Regressors ``psi_i(s) s / sum_j psi_j(s)``, shape (len(s), n_basis)."""
        c, h = self._centres_widths()
        logpsi = -h * (s[:, None] - c).square()
        # normalised with the maximum subtracted: well defined even where every psi underflows
        psi_n = torch.softmax(logpsi, dim=-1)
        return psi_n * s[:, None]

    def forcing(self, s: Tensor) -> Tensor:
        """Learned forcing term ``f(s)``, shape (len(s), n)."""
        self._check_fitted()
        return self.basis(s) @ self.weights_

    # ---------------------------------------------------------------------------------------------
    # fit
    # ---------------------------------------------------------------------------------------------

    def fit(self, successful: Any = None, failed: Any = None) -> DMP:
        """Learn the forcing term from the first successful demonstration.

        Parameters
        ----------
        successful : sequence of (T_i, n) array-likes or (M, T, n) array
            Only the first one is used (a DMP imitates one demonstration).
        failed : ignored
            Accepted for the shared interface; a DMP cannot use failed demonstrations.

        Returns
        -------
        DMP
            ``self``.
        """
        demos = as_demo_set(successful, name="successful", n_points=self.n_points, resampler=self.resample,
                            dtype=self.dtype, device=self.device)
        if demos.shape[0] == 0:
            raise NoDemonstrationsError("a DMP needs one successful demonstration (failed ones are ignored)")
        y = demos[0]  # (T, n)
        T = self.n_points
        dt, tau, K, D = self.dt, self.tau, self.K, self.D
        x0, g = y[0], y[-1]
        v = torch.zeros_like(y)
        v[1:] = tau * torch.diff(y, dim=0) / dt  # v_{k+1} of the semi-implicit scheme
        acc = tau * (v[1:] - v[:-1]) / dt  # tau dv/dt at steps 0..T-2
        s = self.phase(T)[:-1]
        f_target = (acc - K * (g - y[:-1]) + D * v[:-1]) / K + (g - x0) * s[:, None]  # (T-1, n)
        Phi = self.basis(s)  # (T-1, n_basis)
        if self.fit_method == "lstsq":
            A = Phi.mT @ Phi
            lam = self.reg * torch.diagonal(A).mean().clamp_min(torch.finfo(self.dtype).tiny)
            A = A + lam * torch.eye(self.n_basis, dtype=self.dtype, device=A.device)
            w = torch.linalg.solve(A, Phi.mT @ f_target)
        else:  # LWR: one weighted regression of f on s per basis function
            c, h = self._centres_widths()
            psi = torch.exp(-h * (s[:, None] - c).square())  # (T-1, n_basis)
            num = (psi * s[:, None]).mT @ f_target  # (n_basis, n)
            den = (psi * s[:, None].square()).sum(0).clamp_min(torch.finfo(self.dtype).tiny)
            w = num / den[:, None]
        self.weights_ = w
        self.demo_ = y
        return self

    # ---------------------------------------------------------------------------------------------
    # reproduce
    # ---------------------------------------------------------------------------------------------

    def _check_fitted(self):
        if self.weights_ is None:
            raise NotFittedError("call fit() before reproducing")

    def rollout(self, start, goal, n_steps: int | None = None) -> Tensor:
        """Integrate the DMP from ``start`` towards ``goal``.

        Parameters
        ----------
        start, goal : Tensor, shape (n,) or (B, n)
            Broadcast against each other.
        n_steps : int, optional
            Number of points returned (``n_steps - 1`` steps of ``dt``); default ``n_points``. More
            points integrate past ``tau``, where the system settles on the goal.

        Returns
        -------
        Tensor, shape (B, n_steps, n)
        """
        self._check_fitted()
        n = self.weights_.shape[1]
        x0 = torch.as_tensor(start, dtype=self.dtype, device=self.weights_.device)
        g = torch.as_tensor(goal, dtype=self.dtype, device=self.weights_.device)
        x0, g = torch.atleast_2d(x0), torch.atleast_2d(g)
        x0, g = torch.broadcast_tensors(x0, g)
        if x0.shape[-1] != n:
            raise DimensionMismatchError(f"start/goal have {x0.shape[-1]} coordinates, the DMP {n}")
        N = self.n_points if n_steps is None else int(n_steps)
        if N < 1:
            raise InputError(f"n_steps must be positive, got {n_steps}")
        s = self.phase(N)
        f = self.forcing(s)  # (N, n)
        h = self.dt / self.tau
        K, D = self.K, self.D
        x, v = x0.clone(), torch.zeros_like(x0)
        out = [x]
        for k in range(N - 1):
            a = K * (g - x) - D * v - K * (g - x0) * s[k] + K * f[k]
            v = v + h * a
            x = x + h * v
            out.append(x)
        return torch.stack(out, dim=1)

    def reproduce(self, constraints: dict | None = None) -> Tensor:
        """Reproduce with a new start and/or goal.

        Parameters
        ----------
        constraints : dict, optional
            ``{0: start, -1: goal}`` (``n_points - 1`` also means the goal), each of shape (n,) or
            (B, n); a missing one is the demonstration's. Other indices raise
            :class:`~tlfsd_torch.errors.ConstraintError`: a DMP takes start and goal only.

        Returns
        -------
        Tensor
            ``(n_points, n)``, or ``(B, n_points, n)`` when any constraint is batched.
        """
        self._check_fitted()
        sg = parse_start_goal(constraints, self.n_points, self.demo_.shape[1], learner="a DMP", dtype=self.dtype,
                              device=self.weights_.device)
        start = self.demo_[0] if sg.start is None else sg.start
        goal = self.demo_[-1] if sg.goal is None else sg.goal
        X = self.rollout(start, goal)
        return X if sg.batched else X[0]
