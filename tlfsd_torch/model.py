"""TLFSD: trajectory learning from successful and failed demonstrations, certified and batched.

The model encodes each demonstration set by a GMM over ``(t, x)`` and GMR at ``T`` phases, and
reproduces a trajectory under point constraints by minimising the quadratic TLFSD cost (see
:mod:`tlfsd_torch.quadratic.objective`) with a batched block-banded Cholesky (:mod:`tlfsd_torch.quadratic.solver`).

The failure weight stays below ``eta*`` (the paper's objective has no minimum above it; a
*divergence budget*, :mod:`~tlfsd_torch.tlfsd.budget`, picks how far below), candidate *modes*
(clusters of successful demos, :mod:`~tlfsd_torch.tlfsd.modes`) are solved in one batch, and the
failed set keeps a certified *clearance* (:mod:`~tlfsd_torch.clearance.hazard`): where the quadratic
minimiser comes closer to the failed mean than the successful mean is, the reproduction is the
certified local minimiser of the same cost under that clearance.

:class:`TLFSD` is a facade: the steps live in :mod:`tlfsd_torch.tlfsd`, the settings in one frozen
:class:`~tlfsd_torch.config.TLFSDConfig` (every field is also a property of the model; setting one
calls :meth:`TLFSD.configure`), and the fitted state in registered buffers, so ``.to(...)``,
``state_dict()`` and ``load_state_dict()`` work as for any module.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import torch
from torch import Tensor

from .clearance.hazard import clear, clearance_info
from .config import TLFSDConfig
from .errors import DimensionMismatchError, RefitRequiredError
from .quadratic.coordinates import COORDINATES, PAPER_ALPHA
from .refine import refine as refine_fn
from .tlfsd.buffers import FittedModule, buffer_name
from .tlfsd.cost import objective_value
from .tlfsd.direct import reproduce_direct
from .tlfsd.distribution import sample as sample_fn
from .tlfsd.distribution import trajectory_distribution as distribution_fn
from .tlfsd.encoding import Encoding
from .tlfsd.progress import FitProgress
from .tlfsd.solve import parse, reproduction_info, solve
from .tlfsd.state import FittedState, fit_state, prepare_demos
from .tlfsd.terms import weights_in_force

__all__ = ["TLFSD", "Encoding", "COORDINATES", "PAPER_ALPHA"]


# reads give the value in force: alpha's weights, strict mode's eta and modes
_IN_FORCE = {"alpha": "weights", "eta": "eta_limit", "modes": "mode_selection"}


def _setting(name: str) -> property:
    def get(self: TLFSD) -> Any:
        if name == "alpha" and self.config.alpha is None and self.is_fitted:
            return weights_in_force(self.problem())  # the default weights the fit implies
        return getattr(self.config, _IN_FORCE.get(name, name))

    def set_(self: TLFSD, value: Any) -> None:
        self.configure(**{name: value})

    return property(get, set_, doc=f"The ``{name}`` setting (:class:`~tlfsd_torch.config.TLFSDConfig`); "
                                   "assigning it calls :meth:`TLFSD.configure`.")


class TLFSD(FittedModule):
    """Learn a trajectory from successful and failed demonstrations.

    Every setting is a field of :class:`~tlfsd_torch.config.TLFSDConfig` (validated there) and a
    property of the model; assigning one (``model.smoothness = 0.1``) or calling
    :meth:`configure` takes effect at once: solve-time settings in the next reproduction,
    encoding settings (``n_components``, ``k_range``, ``covariance``, ``reg_covar``, ``modes``,
    ``coordinates``) by re-encoding the stored demos, exactly as a fresh fit would. ``n_points``
    and ``resample`` need the raw demos: after ``fit`` they raise
    :class:`~tlfsd_torch.errors.RefitRequiredError`.

    Parameters
    ----------
    n_components : int or "bic"
        GMM components per set; ``"bic"`` picks K in ``k_range`` by BIC (all K in one batched EM).
    n_points : int
        Number of points ``T`` of the resampled demonstrations and of every reproduction.
    k_range : (int, int)
        Candidate K (inclusive) for ``n_components="bic"``.
    covariance : {"moment", "paper"}
        GMR covariance: law of total variance, or the paper's ``sum beta_k^2 C_k``.
    resample : {"arclength", "time"} or callable
        How demonstrations of different lengths are brought to ``n_points``.
    smoothness : float or "auto"
        Scale-free elastic weight: ``lambda = smoothness (T - 1)^2 / s2`` with ``s2`` the mean
        per-coordinate GMR variance of the mode, so results do not depend on units or ``T``.
        0.01 lets a displaced start return to the demonstrated path over about 10% of the motion.
        ``"auto"`` (default): per mode, the largest of ``0.01 * 2^-k`` (``k = 0..6``) at which the
        mode's success-only reproductions from its demos' own ends stay inside the tube that
        holds every demo, so a plan is never pulled tauter than the demos
        (:mod:`tlfsd_torch.tlfsd.smoothing`); ``info["smoothness"]`` gives the ``lambda`` used.
    lam : float, optional
        A raw paper ``lambda`` (overrides ``smoothness``; then results depend on units and ``T``).
    eta : float, optional
        Upper bound on the failure weight (the paper uses 1). ``None``: no bound but ``eta*``.
    failure_strength : float in [0, 1), optional
        Use ``eta = failure_strength * eta*`` (capped at ``eta``) instead of the divergence budget.
    budget : {"trust", "tube"}
        How the default ``eta`` is chosen (:mod:`tlfsd_torch.tlfsd.budget`): a trust region of size
        ``divergence_budget * T`` around the successful-only reproduction in the successful +
        elastic metric, or the Mahalanobis tube that contains every successful demo.
    divergence_budget : float
        Size of that budget (``T``-independent).
    strict : bool
        Paper mode: ``eta`` (default 1) as given, no modes, and
        :class:`~tlfsd_torch.errors.IndefiniteObjectiveError` naming ``eta*`` when unbounded.
    constraint_mode : {"exact", "penalty"}
        Eliminate constrained points exactly, or the paper's penalty ``1/(2 rho)|x - c|^2``.
    penalty : float
        Penalty weight ``1/(2 rho)`` relative to the largest successful precision (``"penalty"``).
    modes : {"auto", "none"}
        ``"auto"``: with failed demos and several successful ones, also try clusters of successful
        demos as separate modes and keep the one that best avoids the failed set.
    reg_covar : float
        GMM covariance regularisation, relative to the data variance per coordinate.
    coordinates : tuple of {"cartesian", "tangent", "laplacian"}
        Coordinate systems whose encodings enter the cost (paper Sec. V): ``X``, its tangent
        ``G X`` and its Laplacian ``L X`` (:mod:`tlfsd_torch.quadratic.coordinates`). The Cartesian
        encoding is always fitted. With the Laplacian the Hessian has block bandwidth 2.
    alpha : sequence of float, optional
        Weight of each coordinate's term, in the order of ``coordinates`` (default: equal). Only
        ratios matter. The paper's values for all three are ``PAPER_ALPHA = (0.001, 0.009, 0.99)``;
        :func:`tlfsd_torch.tuning.tune` chooses them by gradient descent.
    failure, clearance, clearance_floor, clearance_ramp, bound
        How the failed set shapes a reproduction (:class:`~tlfsd_torch.config.TLFSDConfig`,
        :mod:`tlfsd_torch.clearance.hazard`): Cartesian-only models keep a certified clearance from the
        failed mean by default (``failure="auto"``); ``failure="weight"``: the paper's term alone.
    dtype, device
        Of every tensor the model holds and returns (float64 by default); ``.to(...)`` moves both.
    """

    def __init__(self, n_components: int | Literal["bic"] = "bic", n_points: int = 100, *,
                 k_range: tuple[int, int] = (1, 8), covariance: str = "moment", resample: Any = "arclength",
                 smoothness: float | Literal["auto"] = "auto", lam: float | None = None, eta: float | None = None,
                 failure_strength: float | None = None, divergence_budget: float = 0.5, budget: str = "trust",
                 strict: bool = False, constraint_mode: str = "exact", penalty: float = 1e6, modes: str = "auto",
                 reg_covar: float = 1e-4, coordinates: Any = ("cartesian",), alpha: Any = None,
                 failure: str = "auto", clearance: float = 1.0, clearance_floor: float | None = None,
                 clearance_ramp: float = 0.03, bound: float | None = None,
                 dtype: torch.dtype = torch.float64, device: torch.device | str | None = None):
        super().__init__(TLFSDConfig(
            n_components=n_components, n_points=n_points, k_range=k_range, covariance=covariance, resample=resample,
            smoothness=smoothness, lam=lam, eta=eta, failure_strength=failure_strength,
            divergence_budget=divergence_budget, budget=budget, strict=strict, constraint_mode=constraint_mode,
            penalty=penalty, modes=modes, reg_covar=reg_covar, coordinates=coordinates, alpha=alpha, failure=failure,
            clearance=clearance, clearance_floor=clearance_floor, clearance_ramp=clearance_ramp, bound=bound),
            dtype, device)

    @classmethod
    def from_config(cls, config: TLFSDConfig, *, dtype: torch.dtype = torch.float64,
                    device: torch.device | str | None = None) -> TLFSD:
        """An unfitted model with the settings of ``config``."""
        return cls(**{f: getattr(config, f) for f in TLFSDConfig.field_names()}, dtype=dtype, device=device)

    # ------------------------------------------------------------------ settings
    def configure(self, **changes: Any) -> TLFSD:
        """Change settings (validated together, see :meth:`TLFSDConfig.replace`); returns ``self``.

        Raises :class:`~tlfsd_torch.errors.RefitRequiredError` for ``n_points`` / ``resample``
        after ``fit``. Encoding settings re-encode the stored (resampled) demos.
        """
        new = self._config.replace(**changes)
        if not self.is_fitted:
            self._config = new
            return self
        bad = sorted(new.changed_fields(self._config) & TLFSDConfig.RESAMPLING_FIELDS)
        if bad:
            raise RefitRequiredError(f"{', '.join(bad)} cannot change after fit(): the model keeps only the "
                                     "resampled demos. Build a new model with it and fit it, e.g. "
                                     f"TLFSD(**{{**model.hyperparameters(), {bad[0]!r}: ...}}).fit(successful, failed)")
        if new.encoding_key != self._config.encoding_key:
            st = self.fitted()
            tensors = fit_state(st.successful, st.failed, new).to_tensors()
            self._config = new
            self._store(tensors)
        self._config = new
        return self

    # ------------------------------------------------------------------ fitting and state
    def fit(self, successful: Any = None, failed: Any = None, *, progress: bool = False) -> TLFSD:
        """Encode the demonstration sets; returns ``self``.

        Parameters
        ----------
        successful, failed : None, sequence of array-likes ``(T_i, n)`` or array-like ``(M, T, n)``
            Either may be empty, not both. Demonstrations of any length are resampled to
            ``n_points`` with the model's resampler.
        progress : bool
            Show a ``tqdm`` bar over the steps (resample, modes, encode, hazard).
        """
        with FitProgress(progress) as bar:
            with bar.step("resample"):
                S, F = prepare_demos(successful, failed, self._config, dtype=self.dtype, device=self.device)
            self._store(fit_state(S, F, self._config, bar).to_tensors())
        return self

    def hyperparameters(self) -> dict:
        """The constructor arguments, JSON-serialisable (``TLFSD(**model.hyperparameters())``).

        A custom resampler callable cannot be serialised: it is recorded as ``"arclength"`` (the
        default) with a warning; reproductions of a saved model do not depend on it.
        """
        return {**self._config.to_dict(), "dtype": str(self.dtype).removeprefix("torch.")}

    @classmethod
    def from_fitted_state(cls, hparams: dict, tensors: dict[str, Tensor], device: torch.device | str | None = None
                          ) -> TLFSD:
        """Rebuild a fitted model from :meth:`hyperparameters` and :meth:`fitted_state` (no refit).

        Raises :class:`~tlfsd_torch.errors.InputError` naming what is missing or inconsistent.
        """
        h = dict(hparams)
        dtype = getattr(torch, str(h.pop("dtype", "float64")))
        model = cls.from_config(TLFSDConfig.from_dict(h), dtype=dtype, device=device)
        cast = {k: v.to(model.device, dtype) if v.is_floating_point() else v.to(model.device)
                for k, v in tensors.items()}
        state = FittedState.from_tensors(cast, model.config).to_tensors()
        model.load_state_dict({buffer_name(k): v for k, v in state.items()})
        return model

    def gmr(self, which: Literal["successful", "failed"] = "successful", mode: int = 0,
            coordinate: str = "cartesian") -> tuple[Tensor, Tensor]:
        """GMR mean ``(T, n)`` and covariance ``(T, n, n)`` of a set at the model's phases.

        ``mode`` selects a mode of the successful set (``info["mode"]`` of a reproduction); mode 0
        is the whole set. ``coordinate`` selects the encoding of ``M X`` (one of
        :attr:`encoded_coordinates`): means are in that coordinate's units.
        """
        e = self.fitted().encodings.get(which, mode, coordinate)
        return e.mean.clone(), e.cov.clone()

    # ------------------------------------------------------------------ reproduction
    def reproduce(self, constraints: dict | None = None, *, return_info: bool = False, alpha: Any = None,
                  smoothness: Any = None, failure_strength: Any = None, **settings: Any):
        """Reproduce a trajectory under point constraints.

        Parameters
        ----------
        constraints : dict {int: array-like}
            Time index (negative allowed) -> point ``(n,)`` or batch of points ``(B, n)``. All
            batched points must share ``B``; single points are broadcast.
        return_info : bool
            Also return a dict: ``eta`` (failure weight used), ``eta_critical`` (``eta*``),
            ``failure_strength`` (``eta / eta*``), ``smoothness`` (the ``lambda`` used), ``mode``
            and ``mode_members`` (successful mode used, see :meth:`gmr`), ``failed_weight`` (the
            ``w_t``), ``successful_mean``/``successful_cov``/``failed_mean``/``failed_cov`` (the GMR
            terms of the solved objective), ``constraint_error`` (max distance to a constraint,
            data units), ``positive_definite``, ``constraint_mode``, ``time_s``, and ``clearance``
            (``failure="clearance"``: what the clearance from the failed set did, see
            :func:`tlfsd_torch.clearance.clearance_info`; ``None`` otherwise). Batched calls
            give tensors of length ``B``.
        alpha, smoothness, failure_strength, **settings
            Settings for this call only (any but the encoding ones, e.g. ``clearance_floor=0.2``),
            validated as in the constructor; the model keeps the plans of a call's settings like
            its own. ``alpha``, ``smoothness`` and ``failure_strength`` may be tensors: the
            reproduction is then differentiable in them (:mod:`tlfsd_torch.tlfsd.direct`). The
            result is differentiable in the constraint values in every case.

        Returns
        -------
        Tensor
            ``(n_points, n)``, or ``(B, n_points, n)`` for batched constraints.
        """
        t0 = time.perf_counter()
        config, tensors = self._config.for_call(alpha=alpha, smoothness=smoothness,
                                                failure_strength=failure_strength, **settings)
        problem = self.problem(config)
        cons = parse(problem, constraints)
        sol = reproduce_direct(problem, cons, tensors) if tensors else solve(problem, cons)
        sol, cleared = clear(problem, sol)  # the failed set's clearance (tlfsd_torch.clearance)
        # a finite sum means every entry is finite (NaN and inf propagate); only an overflowing sum of
        # finite entries needs the full test
        if not bool(torch.isfinite(sol.X.detach().sum())) and not bool(torch.isfinite(sol.X).all()):
            raise FloatingPointError("non-finite reproduction; please report this with your data")
        X = sol.X if cons.batched else sol.X[0]
        if not return_info:
            return X
        info = reproduction_info(problem, sol, time.perf_counter() - t0)
        return X, {**info, "clearance": clearance_info(cleared, sol.X, cons.batched)}

    def sample(self, constraints: dict | None = None, n_samples: int = 1, *,
               generator: torch.Generator | None = None, return_info: bool = False):
        """Draw trajectories from the Gaussian the TLFSD objective defines (:mod:`tlfsd_torch.tlfsd.distribution`).

        The pinned points (``"exact"`` constraints) equal their values; the free points follow
        ``N(X*_f, Q_ff^{-1})`` with ``X* = reproduce(constraints)`` and ``Q`` the Hessian it factors.

        Parameters
        ----------
        constraints : dict
            As for :meth:`reproduce`; batched values give one distribution per batch element.
        n_samples : int
            Samples per distribution.
        generator : torch.Generator, optional
            Source of the normal draws (on the model's device), for reproducible samples.
        return_info : bool
            Also return a dict with ``mean`` (``X*``), ``eta`` and ``mode`` of each distribution.

        Returns
        -------
        Tensor
            ``(n_samples, T, n)``, or ``(B, n_samples, T, n)`` for batched constraints.
        """
        problem = self.problem()
        X, sol = sample_fn(problem, parse(problem, constraints), n_samples, generator)
        one = not sol.cons.batched
        if not return_info:
            return X[0] if one else X
        info = {"mean": sol.X[0] if one else sol.X, "eta": sol.eta[0] if one else sol.eta,
                "mode": sol.mode[0] if one else sol.mode}
        return (X[0] if one else X), info

    def trajectory_distribution(self, constraints: dict | None = None) -> tuple[Tensor, Tensor]:
        """Mean and covariance of the distribution :meth:`sample` draws from (dense; small ``T`` only).

        Returns
        -------
        mean : Tensor
            ``(T, n)`` (``(B, T, n)`` batched): ``X* = reproduce(constraints)``.
        cov : Tensor
            ``(T n, T n)`` (``(B, T n, T n)``) over the flattened trajectory ``X.reshape(-1)``
            (point-major): ``Q_ff^{-1}`` on the free points, zero rows and columns at pinned points
            (``"exact"`` constraints).
        """
        problem = self.problem()
        X, cov, sol = distribution_fn(problem, parse(problem, constraints))
        return (X, cov) if sol.cons.batched else (X[0], cov[0])

    def refine(self, constraints: dict | None, label: Any, *, max_iterations: int = 5, n_candidates: int = 1,
               successful: Any = None, failed: Any = None, generator: torch.Generator | None = None):
        """Iterative refinement (paper Sec. IV-E); see :func:`tlfsd_torch.refine.refine`."""
        return refine_fn(self, constraints, label, max_iterations=max_iterations, n_candidates=n_candidates,
                         successful=successful, failed=failed, generator=generator)

    def objective(self, X: Any, constraints: dict | None = None, *, eta: float | None = None,
                  mode: int | None = None) -> Tensor:
        """The TLFSD cost ``J(X)`` as a differentiable tensor (:mod:`tlfsd_torch.tlfsd.cost`).

        ``eta`` and ``mode`` default to what :meth:`reproduce` uses for these constraints.

        Parameters
        ----------
        X : array-like ``(T, n)`` or ``(B, T, n)``
        constraints : dict, optional
            As for :meth:`reproduce` (single points).

        Returns
        -------
        Tensor
            ``()`` or ``(B,)``.
        """
        problem = self.problem()
        Xt = X if isinstance(X, Tensor) else torch.as_tensor(X, dtype=self.dtype, device=self.device)
        if Xt.shape[-2:] != (problem.T, problem.n):
            raise DimensionMismatchError(f"X has shape {tuple(Xt.shape)}; expected (..., {problem.T}, {problem.n})")
        cons = parse(problem, constraints)
        if eta is None or mode is None:
            with torch.no_grad():
                sol = solve(problem, cons)  # the quadratic's choice; the clearance changes neither
            eta = float(sol.eta[0]) if eta is None else eta
            mode = int(sol.mode[0]) if mode is None else mode
        return objective_value(problem, Xt, cons, eta, mode)

    def extra_repr(self) -> str:
        c = self._config
        return (f"n_components={c.n_components!r}, n_points={c.n_points}, smoothness={c.smoothness}, "
                f"strict={c.strict}, constraint_mode={c.constraint_mode!r}, modes={c.modes!r}")


for _name in TLFSDConfig.field_names():
    setattr(TLFSD, _name, _setting(_name))
del _name
