"""TLFSD: trajectory learning from successful and failed demonstrations, certified and batched.

The model encodes each demonstration set by a GMM over ``(t, x)`` and GMR at ``T`` phases, and
reproduces a trajectory under point constraints by minimising the quadratic TLFSD cost (see
:mod:`tlfsd_torch.objective`) with a batched block-banded Cholesky (:mod:`tlfsd_torch.solver`).

Where the paper's objective has no minimum (the failed term is concave), the failure weight is
kept below the critical value ``eta*`` (the largest weight for which the Hessian is positive
definite, found by bisection on batched factorisations), so every returned trajectory is the
unique minimiser of a convex quadratic. How far below is chosen by a *divergence budget*: the
largest ``eta`` whose solution stays within ``budget`` of the successful-only solution in the
successful metric (``(X - X0)^T A (X - X0) <= budget * T``).

The successful set may succeed in several ways (around an obstacle on either side): GMR
conditioned on time averages such modes into an infeasible middle. When failed demonstrations
are given, the model therefore also encodes candidate *modes* (clusters of successful demos),
solves every candidate in one batch and keeps the one farthest from where the failed demos
went and the successful ones did not.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
from torch import Tensor, nn

from .constraints import (
    ConstraintMode,
    Constraints,
    apply_penalty,
    eliminate_matrix,
    eliminate_rhs,
    parse_constraints,
    zero_pinned,
)
from .errors import (
    ConstraintError,
    DimensionMismatchError,
    IndefiniteObjectiveError,
    InputError,
    NoDemonstrationsError,
    NotFittedError,
    TooFewPointsError,
)
from .gmm import fit_gmm, select_n_components
from .gmr import gmr as gmr_fn
from .objective import (
    Stencil,
    elastic_band,
    identity_stencil,
    laplacian_stencil,
    quadratic_band,
    quadratic_value,
    stencil_apply,
    tangent_stencil,
)
from .preprocess import Resampler, as_demo_set, phase
from .solver import band_matvec, banded_cholesky

__all__ = ["TLFSD", "Encoding"]

CovarianceKind = Literal["moment", "paper"]
Coordinate = Literal["cartesian", "tangent", "laplacian"]
COORDINATES: tuple[str, ...] = ("cartesian", "tangent", "laplacian")
# the paper's hand-set weights for Cartesian + tangent + Laplacian (Sec. V, Fig. 6)
PAPER_ALPHA = (0.001, 0.009, 0.99)
ModeSelection = Literal["auto", "none"]

# failure-weight fractions of eta* tried by the divergence-budget search (dense near the knife edge)
_FAILED_ONLY_FRACTION = 0.9
_POINTS_PER_DEMO = 50
_FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99)


@dataclass
class Encoding:
    """GMR of one demonstration set (or one mode of it) at the model's ``T`` phases.

    Attributes
    ----------
    mean : Tensor
        ``(T, n)`` GMR mean, in the data's units.
    cov : Tensor
        ``(T, n, n)`` GMR covariance, units squared.
    precision : Tensor
        ``(T, n, n)`` its inverse.
    members : tuple[int, ...]
        Indices of the demonstrations it encodes.
    n_components : int
        Number of GMM components.
    """

    mean: Tensor
    cov: Tensor
    precision: Tensor
    members: tuple[int, ...]
    n_components: int


@dataclass
class _Plan:
    """What depends on the constraint *indices* only (cached per index set)."""

    A: Tensor  # (C, T, p+1, n, n) successful + elastic band
    a: Tensor  # (C, T, n)
    F: Tensor  # (C, T, p+1, n, n) weighted failed band
    f: Tensor  # (C, T, n)
    eta_critical: Tensor  # (C,)
    etas: Tensor  # (C, G) failure weights tried
    factor: Any  # BandedCholesky over (C, G)
    extra: dict = field(default_factory=dict)


def _check_alpha(alpha: Any, coordinates: tuple[str, ...]) -> tuple[float, ...]:
    """One finite non-negative weight per coordinate, not all zero, as floats (else :class:`InputError`)."""
    vals = tuple(float(a) for a in (alpha.detach().reshape(-1).tolist() if isinstance(alpha, Tensor) else alpha))
    if len(vals) != len(coordinates) or not all(math.isfinite(a) and a >= 0 for a in vals) or not any(vals):
        raise InputError(f"alpha must give one finite non-negative weight per coordinate {coordinates}, not all "
                         f"zero; got {vals!r}")
    return vals


class TLFSD(nn.Module):
    """Learn a trajectory from successful and failed demonstrations.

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
    smoothness : float
        Scale-free elastic weight. The paper's ``lambda`` is ``smoothness * (T - 1)^2 / s2`` with
        ``s2`` the mean per-coordinate GMR variance of the (mode of the) successful set, so the
        result does not depend on units or on ``T``. ``smoothness`` is the squared correlation length
        in phase units where the GMR variance is average: 0.01 lets a displaced start return to the
        demonstrated path over about 10% of the motion.
    lam : float, optional
        A raw paper ``lambda`` (overrides ``smoothness``; then results depend on units and ``T``).
    eta : float, optional
        Upper bound on the failure weight (the paper uses 1). ``None``: no bound but ``eta*``.
    failure_strength : float in [0, 1), optional
        Use ``eta = failure_strength * eta*`` (capped at ``eta``) instead of the divergence budget.
    budget : {"trust", "tube"}
        How the default ``eta`` is chosen (see :meth:`_budget_choice`): ``"trust"``, the
        reproduction may move at most ``divergence_budget * T`` away from the successful-only one
        in the successful + elastic metric (a trust region); ``"tube"``, no point may leave the
        Mahalanobis tube that contains every successful demo.
    divergence_budget : float
        Size of that budget (``T``-independent: both sides grow with ``T``).
    strict : bool
        Paper mode: use ``eta`` (default 1) as given, no modes, and raise
        :class:`~tlfsd_torch.errors.IndefiniteObjectiveError` naming ``eta*`` when the objective
        has no minimum.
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
        Coordinate systems whose successful/failed encodings enter the cost (paper Sec. V): the
        trajectory itself, its tangent ``G X`` (forward differences) and its Laplacian ``L X``.
        Each is encoded by its own GMM/GMR per set; the Cartesian encoding is always fitted
        (modes, hazards, ``lambda`` and :meth:`gmr` use it). With the Laplacian the Hessian has
        block bandwidth 2; the solver, bounds and batching are the same.
    alpha : sequence of float, optional
        Weight of each coordinate's term, in the order of ``coordinates`` (default: equal).
        Only ratios matter: ``lambda`` is scaled by ``alpha_cartesian`` (so ``smoothness`` keeps
        its meaning relative to the Cartesian term) and ``eta`` is a fraction of ``eta*``, so
        multiplying every weight by ``c`` leaves every reproduction unchanged. The paper's
        hand-set values for all three are ``PAPER_ALPHA = (0.001, 0.009, 0.99)``; see
        :func:`tlfsd_torch.tuning.tune` to choose them by gradient descent.
    dtype, device
        Of every tensor the model holds and returns (float64 by default).
    """

    def __init__(
        self,
        n_components: int | Literal["bic"] = "bic",
        n_points: int = 100,
        *,
        k_range: tuple[int, int] = (1, 8),
        covariance: CovarianceKind = "moment",
        resample: Resampler = "arclength",
        smoothness: float = 0.01,
        lam: float | None = None,
        eta: float | None = None,
        failure_strength: float | None = None,
        divergence_budget: float = 0.5,
        budget: Literal["trust", "tube"] = "trust",
        strict: bool = False,
        constraint_mode: ConstraintMode = "exact",
        penalty: float = 1e6,
        modes: ModeSelection = "auto",
        reg_covar: float = 1e-4,
        coordinates: tuple[Coordinate, ...] | list[Coordinate] | str = ("cartesian",),
        alpha: Any = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        if isinstance(coordinates, str):
            coordinates = (coordinates,)
        coordinates = tuple(coordinates)
        bad = [c for c in coordinates if c not in COORDINATES]
        if bad or not coordinates or len(set(coordinates)) != len(coordinates):
            raise InputError(f"coordinates must be distinct names among {COORDINATES}, got {coordinates!r}")
        alpha = _check_alpha((1.0,) * len(coordinates) if alpha is None else alpha, coordinates)
        if lam is None and "cartesian" in coordinates and alpha[coordinates.index("cartesian")] == 0:
            raise InputError("alpha_cartesian = 0 leaves the scale-free smoothness undefined (it is relative to the "
                             "Cartesian term); give a small positive weight or an explicit lam=")
        if lam is None and "cartesian" not in coordinates:
            raise InputError("without the Cartesian term the scale-free smoothness is undefined; add 'cartesian' "
                             "(e.g. with a small alpha) or give an explicit lam=")
        self.coordinates = coordinates
        self.alpha = alpha
        if not isinstance(n_points, int) or n_points < 3:
            raise TooFewPointsError(f"n_points={n_points!r}: a reproduction needs at least 3 points")
        if n_components != "bic" and (not isinstance(n_components, int) or n_components < 1):
            raise InputError(f"n_components must be a positive int or 'bic', got {n_components!r}")
        if failure_strength is not None and not 0.0 <= failure_strength < 1.0:
            raise InputError(f"failure_strength must be in [0, 1) (a fraction of eta*), got {failure_strength}")
        if covariance not in ("moment", "paper"):
            raise InputError(f"covariance must be 'moment' or 'paper', got {covariance!r}")
        if constraint_mode not in ("exact", "penalty"):
            raise InputError(f"constraint_mode must be 'exact' or 'penalty', got {constraint_mode!r}")
        if modes not in ("auto", "none"):
            raise InputError(f"modes must be 'auto' or 'none', got {modes!r}")
        if smoothness <= 0 and lam is None:
            raise InputError(f"smoothness must be positive, got {smoothness}")
        self.n_components = n_components
        self.n_points = n_points
        self.k_range = k_range
        self.covariance = covariance
        self.resample = resample
        self.smoothness = float(smoothness)
        self.lam = lam
        self.eta = (1.0 if eta is None else float(eta)) if strict else eta
        self.failure_strength = failure_strength
        self.divergence_budget = float(divergence_budget)
        if budget not in ("tube", "trust"):
            raise InputError(f"budget must be 'tube' or 'trust', got {budget!r}")
        self.budget = budget
        self.strict = strict
        self.constraint_mode = constraint_mode
        self.penalty = penalty
        self.modes = "none" if strict else modes
        self.reg_covar = reg_covar
        self.dtype = dtype
        self._device = torch.device(device) if device is not None else torch.device("cpu")
        self._fitted = False
        self._plans: dict[tuple, _Plan] = {}

    # ------------------------------------------------------------------ fitting
    @property
    def device(self) -> torch.device:
        return self._device

    def fit(self, successful: Any = None, failed: Any = None) -> TLFSD:
        """Encode the demonstration sets.

        Parameters
        ----------
        successful, failed : None, sequence of array-likes ``(T_i, n)`` or array-like ``(M, T, n)``
            Either may be empty, not both. Demonstrations of any length are resampled to
            ``n_points`` with the model's resampler.

        Returns
        -------
        TLFSD
            ``self``.
        """
        kw = dict(n_points=self.n_points, resampler=self.resample, dtype=self.dtype, device=self.device)
        S = as_demo_set(successful, name="successful", **kw)
        F = as_demo_set(failed, name="failed", n_dims=S.shape[-1] if S.shape[0] else None, **kw)
        if S.shape[0] == 0 and F.shape[0] == 0:
            raise NoDemonstrationsError(
                "no demonstrations: give at least one successful or one failed demonstration to fit()"
            )
        if S.shape[0] and F.shape[0] and S.shape[-1] != F.shape[-1]:
            raise DimensionMismatchError(
                f"successful demos have n={S.shape[-1]} coordinates, failed ones n={F.shape[-1]}"
            )
        if S.shape[0] == 0:
            S = S.new_zeros(0, self.n_points, F.shape[-1])
        self.successful_ = S
        self.failed_ = F
        self.n_dims_ = int((S if S.shape[0] else F).shape[-1])
        self.t_ = phase(self.n_points, dtype=self.dtype, device=self.device)

        groups: list[tuple[int, ...]] = []
        if S.shape[0]:
            groups.append(tuple(range(S.shape[0])))
            if self.modes == "auto" and F.shape[0] and S.shape[0] > 1:
                groups += [g for g in self._mode_candidates(S) if g != groups[0]]
        sets = [S[list(g)] for g in groups] + ([F] if F.shape[0] else [])
        members = groups + ([tuple(range(F.shape[0]))] if F.shape[0] else [])
        # every coordinate system of every set in one batched EM
        coords = self.encoded_coordinates
        encs = self._encode([stencil_apply(self._stencil(c), x) for c in coords for x in sets], members * len(coords))
        self.coord_encodings_: dict[str, list[Encoding]] = {}
        self.coord_failed_: dict[str, Encoding | None] = {}
        for i, c in enumerate(coords):
            block = encs[i * len(sets): (i + 1) * len(sets)]
            self.coord_encodings_[c] = block[: len(groups)]
            self.coord_failed_[c] = block[len(groups)] if F.shape[0] else None
        self._set_cartesian_views()
        self._hazard_points()
        if self.encodings_:
            e = self.encodings_[0]
            r = S - e.mean
            # the demonstrated tube: every successful demo lies within Mahalanobis radius kappa
            self._tube2 = float(torch.einsum("mti,tij,mtj->mt", r, e.precision, r).amax())
        else:
            self._tube2 = math.nan
        self._clear_caches()
        self._fitted = True
        return self

    @property
    def encoded_coordinates(self) -> tuple[str, ...]:
        """Coordinate systems the model encodes: Cartesian always, then the other cost terms."""
        return ("cartesian",) + tuple(c for c in self.coordinates if c != "cartesian")

    def _stencil(self, coordinate: str) -> Stencil:
        T = self.n_points
        if coordinate == "cartesian":
            return identity_stencil(T, dtype=self.dtype, device=self.device)
        if coordinate == "tangent":
            # forward differences; the last row is the backward difference (not the paper's -x_{T-1}),
            # so that the tangent term is translation-invariant like the others
            return tangent_stencil(T, last="backward", dtype=self.dtype, device=self.device)
        return laplacian_stencil(T, halved=True, dtype=self.dtype, device=self.device)

    @property
    def _bandwidth(self) -> int:
        """Block bandwidth of the Hessian: 2 with the Laplacian term (``L^T P L``), else 1."""
        return 2 if "laplacian" in self.coordinates else 1

    def _clear_caches(self) -> None:
        """Forget what depends on the settings (plans, penalty scale); call after changing them."""
        self._plans = {}
        self._penalty_ref = None

    def _set_cartesian_views(self) -> None:
        self.encodings_ = self.coord_encodings_["cartesian"]
        self.failed_encoding_ = self.coord_failed_["cartesian"]
        self._mode_size = torch.tensor([len(e.members) for e in self.encodings_], dtype=self.dtype, device=self.device)

    # ------------------------------------------------------------------ state (io.py saves it)
    _HPARAMS = ("n_components", "n_points", "k_range", "covariance", "resample", "smoothness", "lam", "eta",
                "failure_strength", "divergence_budget", "budget", "strict", "constraint_mode", "penalty", "modes",
                "reg_covar", "coordinates", "alpha")

    def hyperparameters(self) -> dict:
        """The constructor arguments, JSON-serialisable (``TLFSD(**model.hyperparameters())``).

        A custom resampler callable cannot be serialised: it is recorded as ``"arclength"`` (the
        default) with a warning; reproductions of a saved model do not depend on it.
        """
        out = {}
        for k in self._HPARAMS:
            v = getattr(self, k)
            if k == "resample" and callable(v):
                warnings.warn("a custom resampler cannot be saved; the loaded model refits with 'arclength'",
                              stacklevel=2)
                v = "arclength"
            out[k] = list(v) if isinstance(v, tuple) else v
        out["dtype"] = str(self.dtype).removeprefix("torch.")
        return out

    def fitted_state(self) -> dict[str, Tensor]:
        """Everything :meth:`fit` computed, as named tensors (for safetensors; see :mod:`tlfsd_torch.io`).

        Keys: ``successful (M, T, n)``, ``failed (N, T, n)``, ``t (T,)``, ``mode_members (C, M)``
        (bool), ``hazard (H, n)`` (if failed demos), ``tube2 ()``, and per encoded coordinate
        ``{coord}.successful.{mean (C, T, n), cov (C, T, n, n), precision, n_components (C,)}`` and
        ``{coord}.failed.{mean (T, n), cov, precision, n_components ()}`` (if failed demos).
        Shapes are fixed by ``(M, N, C, T, n)``; :meth:`from_fitted_state` inverts it exactly.
        """
        self._check_fitted()
        M = self.successful_.shape[0]
        st: dict[str, Tensor] = {"successful": self.successful_, "failed": self.failed_, "t": self.t_,
                                 "tube2": torch.tensor(self._tube2, dtype=self.dtype, device=self.device)}
        mm = torch.zeros(len(self.encodings_), M, dtype=torch.bool, device=self.device)
        for c, e in enumerate(self.encodings_):
            mm[c, list(e.members)] = True
        st["mode_members"] = mm
        if self.hazard_ is not None:
            st["hazard"] = self.hazard_
        for coord in self.encoded_coordinates:
            encs = self.coord_encodings_[coord]
            if encs:
                for f in ("mean", "cov", "precision"):
                    st[f"{coord}.successful.{f}"] = torch.stack([getattr(e, f) for e in encs])
                st[f"{coord}.successful.n_components"] = torch.tensor([e.n_components for e in encs],
                                                                      device=self.device)
            fe = self.coord_failed_[coord]
            if fe is not None:
                for f in ("mean", "cov", "precision"):
                    st[f"{coord}.failed.{f}"] = getattr(fe, f)
                st[f"{coord}.failed.n_components"] = torch.tensor(fe.n_components, device=self.device)
        return {k: v.detach().contiguous() for k, v in st.items()}

    @classmethod
    def from_fitted_state(cls, hparams: dict, tensors: dict[str, Tensor], device: torch.device | str | None = None
                          ) -> TLFSD:
        """Rebuild a fitted model from :meth:`hyperparameters` and :meth:`fitted_state` (no refit).

        Raises :class:`~tlfsd_torch.errors.InputError` naming what is missing or inconsistent.
        """
        h = dict(hparams)
        dtype = getattr(torch, str(h.pop("dtype", "float64")))
        for k in ("k_range", "coordinates", "alpha"):
            if isinstance(h.get(k), list):
                h[k] = tuple(h[k])
        unknown = set(h) - set(cls._HPARAMS)
        if unknown:
            raise InputError(f"unknown hyperparameters {sorted(unknown)}; was this saved by a newer tlfsd_torch?")
        model = cls(**h, dtype=dtype, device=device)
        need = {"successful", "failed", "t", "mode_members", "tube2"}
        missing = need - set(tensors)
        if missing:
            raise InputError(f"fitted state lacks {sorted(missing)}: not a TLFSD state")
        dev = model.device

        def get(k: str) -> Tensor:
            v = tensors[k].to(dev)
            return v.to(dtype) if v.is_floating_point() else v

        S, F = get("successful"), get("failed")
        if S.shape[-2:] != F.shape[-2:] or S.shape[-2] != model.n_points:
            raise InputError(f"fitted state has demos of shape {tuple(S.shape)} / {tuple(F.shape)}, "
                             f"inconsistent with n_points={model.n_points}")
        model.successful_, model.failed_, model.t_ = S, F, get("t")
        model.n_dims_ = int(S.shape[-1])
        mm = get("mode_members").bool()
        members = [tuple(torch.nonzero(row)[:, 0].tolist()) for row in mm]
        model.coord_encodings_, model.coord_failed_ = {}, {}
        for coord in model.encoded_coordinates:
            encs = []
            if S.shape[0]:
                try:
                    mean, cov, prec, ks = (get(f"{coord}.successful.{f}") for f in
                                           ("mean", "cov", "precision", "n_components"))
                except KeyError as e:
                    raise InputError(f"fitted state lacks {e.args[0]!r} (coordinates={model.coordinates})") from None
                encs = [Encoding(mean[c], cov[c], prec[c], members[c], int(ks[c])) for c in range(mean.shape[0])]
            model.coord_encodings_[coord] = encs
            if F.shape[0]:
                mean, cov, prec, ks = (get(f"{coord}.failed.{f}") for f in ("mean", "cov", "precision",
                                                                              "n_components"))
                model.coord_failed_[coord] = Encoding(mean, cov, prec, tuple(range(F.shape[0])), int(ks))
            else:
                model.coord_failed_[coord] = None
        model._set_cartesian_views()
        model.hazard_ = get("hazard") if "hazard" in tensors else None
        model._tube2 = float(get("tube2"))
        model._clear_caches()
        model._fitted = True
        return model

    def _mode_candidates(self, S: Tensor) -> list[tuple[int, ...]]:
        """Clusters of successful demos (every node of an average-linkage dendrogram)."""
        from scipy.cluster.hierarchy import linkage

        M = S.shape[0]
        X = S.reshape(M, -1).cpu().numpy()
        Z = linkage(X / math.sqrt(S.shape[1]), method="average")
        clusters: list[tuple[int, ...]] = [(i,) for i in range(M)]
        for a, b, _, _ in Z:
            clusters.append(tuple(sorted(clusters[int(a)] + clusters[int(b)])))
        return list(dict.fromkeys(clusters))  # unique, dendrogram order

    def _encode(self, sets: list[Tensor], members: list[tuple[int, ...]]) -> list[Encoding]:
        """Fit one GMM per set (all sets and all candidate K in one batched EM) and run GMR."""
        T, n = self.n_points, self.n_dims_
        Nmax = max(s.shape[0] for s in sets) * T
        X = torch.zeros(len(sets), Nmax, 1 + n, dtype=self.dtype, device=self.device)
        W = torch.zeros(len(sets), Nmax, dtype=self.dtype, device=self.device)
        for i, s in enumerate(sets):
            N = s.shape[0] * T
            X[i, :N, 0] = self.t_.repeat(s.shape[0])
            X[i, :N, 1:] = s.reshape(-1, n)
            # Resampled points are not independent samples: weigh them so that every demo counts
            # as _POINTS_PER_DEMO samples whatever T is, which makes BIC's choice of K independent
            # of the resolution (uniform weights do not change the EM solution itself).
            W[i, :N] = _POINTS_PER_DEMO / T
        # Regularise isotropically in space (one variance for all spatial coordinates, per set), so
        # that rotating the demonstrations rotates the encoding exactly.
        Wn = W / W.sum(-1, keepdim=True)
        mu = (Wn[..., None] * X).sum(1, keepdim=True)
        var = (Wn[..., None] * (X - mu) ** 2).sum(1)  # (S, 1 + n)
        ref = torch.cat([var[:, :1], var[:, 1:].mean(-1, keepdim=True).expand(-1, n)], -1)
        ref = ref.clamp_min(torch.finfo(self.dtype).tiny)
        if self.n_components == "bic":
            Ks = list(range(self.k_range[0], self.k_range[1] + 1))
            with warnings.catch_warnings():
                # small sets support fewer components than the sweep's top; clamping them is intended
                warnings.filterwarnings("ignore", message="n_components .* exceeds")
                params = fit_gmm(X, Ks, sample_weight=W, reg_covar=self.reg_covar, reg_reference=ref)
            params = select_n_components(params, "bic", n_candidates=len(Ks))
        else:
            params = fit_gmm(X, int(self.n_components), sample_weight=W, reg_covar=self.reg_covar,
                             reg_reference=ref)
        mean, cov = gmr_fn(params, self.t_, in_dims=1, covariance=self.covariance)
        cov = 0.5 * (cov + cov.transpose(-1, -2))
        prec = torch.linalg.inv(cov)
        prec = 0.5 * (prec + prec.transpose(-1, -2))
        ks = params.n_components()
        out = []
        for i in range(len(sets)):
            out.append(Encoding(mean[i], cov[i], prec[i], members[i], int(ks[i])))
        return out

    def _hazard_points(self) -> None:
        """Failed-demo points far from every successful demo: where the failed ones went wrong."""
        F = self.failed_
        if F.shape[0] == 0:
            self.hazard_ = None
            return
        fp = F.reshape(-1, self.n_dims_)
        if self.successful_.shape[0] == 0:
            self.hazard_ = fp
            return
        sp = self.successful_.reshape(-1, self.n_dims_)
        d = torch.cdist(fp, sp).min(1).values
        keep = d > 0.5 * d.max()
        self.hazard_ = fp[keep] if keep.any() else fp
        if self.hazard_.shape[0] > 24:  # a spatial subsample is enough for the mode score
            self.hazard_ = self.hazard_[torch.linspace(0, self.hazard_.shape[0] - 1, 24).round().long()]

    def _check_fitted(self) -> None:
        if not self._fitted:
            raise NotFittedError("call fit(successful=..., failed=...) before using the model")

    # ------------------------------------------------------------------ public queries
    def gmr(self, which: Literal["successful", "failed"] = "successful", mode: int = 0,
            coordinate: Coordinate = "cartesian") -> tuple[Tensor, Tensor]:
        """GMR mean ``(T, n)`` and covariance ``(T, n, n)`` of a set at the model's phases.

        ``mode`` selects a mode of the successful set (``info["mode"]`` of a reproduction); mode 0
        is the whole set. ``coordinate`` selects the encoding of ``M X`` (one of
        :attr:`encoded_coordinates`): means are in that coordinate's units (``G X``: data units per
        step; ``L X``: the same, halved Laplacian).
        """
        self._check_fitted()
        if coordinate not in self.coord_encodings_:
            raise InputError(f"coordinate {coordinate!r} is not encoded; this model encodes {self.encoded_coordinates}")
        if which == "successful":
            if not self.encodings_:
                raise InputError("the model was fitted without successful demonstrations")
            e = self.coord_encodings_[coordinate][mode]
        elif which == "failed":
            if self.failed_encoding_ is None:
                raise InputError("the model was fitted without failed demonstrations")
            e = self.coord_failed_[coordinate]
        else:
            raise InputError(f"which must be 'successful' or 'failed', got {which!r}")
        return e.mean.clone(), e.cov.clone()

    @property
    def modes_(self) -> list[tuple[int, ...]]:
        """Successful-demo indices of every mode (mode 0 is the whole set)."""
        self._check_fitted()
        return [e.members for e in self.encodings_]

    # ------------------------------------------------------------------ the objective
    def _alpha_of(self, coordinate: str, alpha: Any = None) -> Any:
        """Weight of a coordinate's term (``alpha`` overrides, e.g. a tensor that requires grad)."""
        a = self.alpha if alpha is None else alpha
        return a[self.coordinates.index(coordinate)] if coordinate in self.coordinates else 0.0

    def _lambda(self, c: int, alpha: Any = None, smoothness: Any = None) -> Any:
        """The elastic weight of mode ``c``: ``smoothness (T - 1)^2 alpha_C / s2``.

        A float, or a tensor where ``alpha``/``smoothness`` are tensors (for gradients).
        """
        if self.lam is not None:
            return float(self.lam)
        ref = self.encodings_[c] if self.encodings_ else self.failed_encoding_
        s2 = float(torch.diagonal(ref.cov, dim1=-2, dim2=-1).mean())
        sm = self.smoothness if smoothness is None else smoothness
        aC = self._alpha_of("cartesian", alpha)
        lam = sm * (self.n_points - 1) ** 2 / s2
        # only ratios of the weights matter: the elastic term scales with the Cartesian one
        return lam * aC / self._alpha_scale(alpha)

    def _alpha_scale(self, alpha: Any = None) -> Any:
        """Normalisation of the weights (their sum)."""
        a = self.alpha if alpha is None else alpha
        if isinstance(a, Tensor):
            return a.sum()
        return float(sum(a))

    def _failed_weight(self, c: int | None, ref_line: Tensor | None = None, coordinate: str = "cartesian") -> Tensor:
        """The paper's local dissimilarity ``w_t = |m_s - m_f| / max_t |m_s - m_f|``, ``(T,)`` or ``(R, T)``.

        Measured in ``coordinate`` (each coordinate's failed term uses its own dissimilarity).
        """
        mf = self.coord_failed_[coordinate].mean
        if c is not None:
            ms = self.coord_encodings_[coordinate][c].mean
        else:
            ms = stencil_apply(self._stencil(coordinate), ref_line)
        d = torch.linalg.vector_norm(ms - mf, dim=-1)
        return d / d.amax(-1, keepdim=True).clamp_min(torch.finfo(d.dtype).tiny)

    def _failed_weights(self, C: int, ref_line: Tensor | None, coordinate: str) -> Tensor:
        """``w_t`` of every candidate, ``(C, T)``: per mode, or per reference line (failed only)."""
        if self.encodings_:
            return torch.stack([self._failed_weight(c, coordinate=coordinate) for c in range(C)])
        return self._failed_weight(None, ref_line, coordinate=coordinate)

    def _terms(self, ref_line: Tensor | None = None, *, alpha: Any = None,
               smoothness: Any = None) -> tuple[Tensor, Tensor, Tensor, Tensor, list, Tensor]:
        """Bands of every candidate: successful + elastic ``A, a`` and weighted failed ``F, f``.

        Returns ``A (C, T, p+1, n, n)``, ``a (C, T, n)``, ``F``, ``f``, the lambdas and ``w (C, T)``
        (the Cartesian dissimilarity). With no successful set, ``C`` is the batch ``R`` of the
        reference lines. ``alpha`` and ``smoothness`` override the model's (tensors allowed: the
        bands are then differentiable in them).
        """
        T, n, p = self.n_points, self.n_dims_, self._bandwidth
        dt, dev = self.dtype, self.device
        norm = self._alpha_scale(alpha)
        C = len(self.encodings_) if self.encodings_ else ref_line.shape[0]
        A = torch.zeros(C, T, p + 1, n, n, dtype=dt, device=dev)
        a = torch.zeros(C, T, n, dtype=dt, device=dev)
        F = torch.zeros_like(A)
        f = torch.zeros_like(a)
        ws: dict[str, Tensor] = {}  # each coordinate's failed-term weights w_t
        for coord in self.coordinates:
            wk = self._alpha_of(coord, alpha) / norm
            if not isinstance(wk, Tensor) and wk == 0:
                continue
            st = self._stencil(coord)
            if self.encodings_:
                encs = self.coord_encodings_[coord]
                Ak, ak = quadratic_band(st, torch.stack([e.precision for e in encs]),
                                        torch.stack([e.mean for e in encs]), p=p)
                A, a = A + wk * Ak, a + wk * ak
            fe = self.coord_failed_[coord]
            if fe is not None:
                ws[coord] = wt = self._failed_weights(C, ref_line, coord)
                Fk, fk = quadratic_band(st, fe.precision.expand(C, T, n, n), fe.mean.expand(C, T, n), wt, p=p)
                F, f = F + wk * Fk, f + wk * fk
        if self.encodings_:
            lams = [self._lambda(c, alpha, smoothness) for c in range(C)]
        else:
            lams = [self._lambda(0, alpha, smoothness)] * C
        lam_t = torch.stack([torch.as_tensor(x, dtype=dt, device=dev) for x in lams])
        A = A + elastic_band(T, n, lam_t, p=p, dtype=dt, device=dev)
        if self.failed_encoding_ is not None:
            w = ws["cartesian"] if "cartesian" in ws else self._failed_weights(C, ref_line, "cartesian")
        else:
            w = torch.zeros(C, T, dtype=dt, device=dev)
        if self._penalty_ref is None and alpha is None and smoothness is None:
            # the penalty is relative to the stiffest block of the model's own data + elastic Hessian
            # (not of an override's, so that it does not depend on which call came first)
            self._penalty_ref = float(torch.linalg.eigvalsh(A[0, :, 0].detach()).amax())
        return A, a, F, f, [float(x.detach()) if isinstance(x, Tensor) else float(x) for x in lams], w

    def _matrix(self, H: Tensor, cons: Constraints) -> Tensor:
        """Apply the constraint treatment to the matrix part."""
        if self.constraint_mode == "exact":
            return eliminate_matrix(H, cons.index)
        return apply_penalty(H, H.new_zeros(H.shape[:-3] + H.shape[-1:]), cons.index, cons.value[:1],
                             self._penalty_weight())[0]

    def _rhs(self, H: Tensor, h: Tensor, cons: Constraints) -> Tensor:
        """Right-hand sides ``(..., T, n, R)`` for the ``R`` constraint values (``H`` before elimination)."""
        if self.constraint_mode == "exact":
            return eliminate_rhs(H, h, cons.index, cons.value)
        return apply_penalty(H, h, cons.index, cons.value, self._penalty_weight())[1]

    def _penalty_weight(self) -> float:
        """``1 / (2 rho)``: ``penalty`` times the largest eigenvalue of a diagonal Hessian block."""
        if self._penalty_ref is None:
            ref = None if self.encodings_ else torch.zeros(1, self.n_points, self.n_dims_, dtype=self.dtype,
                                                           device=self.device)
            self._terms(ref)
        return self.penalty * self._penalty_ref

    def _critical_eta(self, A: Tensor, F: Tensor, cons: Constraints) -> Tensor:
        """Largest ``eta`` with ``A - eta F`` positive definite under the constraints, ``(C,)``.

        Bisection on batched factorisations (16 candidates per round): a log-spaced bracket under
        a block-local Rayleigh bound, then linear refinement to 1e-9 relative. At the returned
        value the factorisation succeeds, so ``eta*`` is certified from below. ``inf`` where the
        failed term vanishes.
        """
        n = self.n_dims_
        Ae = self._matrix(A, cons)
        Fe = zero_pinned(F, cons.index) if self.constraint_mode == "exact" else F
        # eta* <= 1 / lambda_max(A_tt^{-1} F_tt) for every t (a Rayleigh quotient on one block)
        L, _ = torch.linalg.cholesky_ex(Ae[:, :, 0])
        eye = torch.eye(n, dtype=A.dtype, device=A.device).expand_as(L)
        Li = torch.linalg.solve_triangular(L, eye, upper=False)
        Mloc = Li @ Fe[:, :, 0] @ Li.transpose(-1, -2)
        lmax = torch.linalg.eigvalsh(0.5 * (Mloc + Mloc.transpose(-1, -2)))[..., -1].amax(-1)
        has_f = lmax > 1e-300
        hi = torch.where(has_f, 1.0 / lmax.clamp_min(1e-300), torch.ones_like(lmax))
        lo = torch.zeros_like(hi)
        G = 16
        ar = torch.arange(G, device=A.device)
        for rnd in range(12):
            if rnd == 0:
                etas = hi[:, None] * torch.logspace(-12, 0, G, dtype=A.dtype, device=A.device)
            else:
                frac = torch.linspace(0, 1, G + 2, dtype=A.dtype, device=A.device)[1:-1]
                etas = lo[:, None] + (hi - lo)[:, None] * frac
            ok = banded_cholesky(Ae[:, None] - etas[..., None, None, None, None] * Fe[:, None]).ok
            first_bad = torch.where(~ok, ar, G).amin(-1)
            below = (first_bad - 1).clamp(min=0)
            lo = torch.where(first_bad > 0, etas.gather(1, below[:, None])[:, 0], lo)
            hi = torch.where(first_bad < G, etas.gather(1, first_bad.clamp(max=G - 1)[:, None])[:, 0], hi)
            if bool(((hi - lo) <= 1e-9 * hi).all()):
                break
        return torch.where(has_f, lo, torch.full_like(lo, math.inf))

    def _plan(self, cons: Constraints, ref_line: Tensor | None = None, overrides: dict | None = None) -> _Plan:
        """Factorisations that depend on the constraint indices only; cached per index set.

        ``overrides`` (``alpha``, ``smoothness``, ``failure_strength``; detached values) replace
        the model's settings for this plan, which is then not cached.
        """
        key = (cons.key, self.constraint_mode)
        ov = overrides or {}
        # the plan depends on fitted buffers and constraint indices only; values enter the rhs
        cacheable = ref_line is None and not ov
        if cacheable and key in self._plans:
            return self._plans[key]
        A, a, F, f, lams, w = self._terms(ref_line, alpha=ov.get("alpha"), smoothness=ov.get("smoothness"))
        fs_setting = ov.get("failure_strength", self.failure_strength)
        C = A.shape[0]
        if self.failed_encoding_ is None:
            eta_c = torch.full((C,), math.inf, dtype=self.dtype, device=self.device)
            etas = torch.zeros(C, 1, dtype=self.dtype, device=self.device)
        else:
            eta_c = self._critical_eta(A, F, cons)
            if self.strict:
                etas = torch.full((C, 1), float(self.eta), dtype=self.dtype, device=self.device)
            else:
                if fs_setting is not None:
                    fr = torch.as_tensor(fs_setting, dtype=self.dtype, device=self.device).reshape(1)
                elif not self.encodings_:
                    fr = torch.tensor([_FAILED_ONLY_FRACTION], dtype=self.dtype, device=self.device)
                else:
                    fr = torch.tensor(_FRACTIONS, dtype=self.dtype, device=self.device)
                finite = torch.isfinite(eta_c)
                base = torch.where(finite, eta_c, torch.zeros_like(eta_c))
                etas = base[:, None] * fr
                if self.eta is not None:
                    etas = etas.clamp(max=float(self.eta))
        H = A[:, None] - etas[..., None, None, None, None] * F[:, None]
        factor = banded_cholesky(self._matrix(H, cons))
        if self.strict and not bool(factor.ok.all()):
            ec = float(eta_c.min())
            raise IndefiniteObjectiveError(
                f"the TLFSD objective has no minimum at eta={self.eta:g}: its Hessian is indefinite for "
                f"any eta above eta*={ec:.6g}. Use eta < {ec:.6g} (e.g. TLFSD(strict=True, eta={0.9 * ec:.4g})), "
                "or strict=False to let the model choose a bounded failure weight.",
                eta=float(self.eta), eta_critical=ec,
            )
        if not bool(factor.ok.all()):  # cannot happen below eta*, but never hand out an unbounded solve
            raise IndefiniteObjectiveError("internal: a failure weight below eta* did not factor",
                                           eta_critical=float(eta_c.min()))
        extra = {"lams": lams, "w": w, "H": H}
        if ref_line is None:
            # The solution is affine in the constraint values: X(c) = X(0) + sum_j (X(e_j) - X(0)) c_j.
            # Solving once for the 1 + k n unit value sets makes every later reproduction (any
            # number of start points) a small matrix product instead of banded solves.
            k, nn = cons.index.numel(), self.n_dims_
            unit = torch.zeros(1 + k * nn, k * nn, dtype=self.dtype, device=self.device)
            unit[1:] = torch.eye(k * nn, dtype=self.dtype, device=self.device)
            vals = Constraints(cons.index, unit.reshape(1 + k * nn, k, nn), True)
            h = a[:, None] - etas[..., None, None] * f[:, None]  # (C, G, T, n)
            Z = factor.solve(self._rhs(H, h, vals))  # (C, G, T, n, 1 + k n)
            extra["basis0"] = Z[..., 0]
            extra["basisK"] = Z[..., 1:] - Z[..., :1]
            if self.budget == "trust" and self.encodings_:
                # D(c) = (X - X0)^T A (X - X0) with X - X0 = U + V c is a quadratic in the values:
                # a + 2 b^T c + c^T M c, so the trust region costs nothing per reproduction.
                U = extra["basis0"] - extra["basis0"][:, :1]
                V = extra["basisK"] - extra["basisK"][:, :1]
                W = torch.cat([U[..., None], V], -1)  # (C, G, T, n, 1 + k n)
                AW = band_matvec(A[:, None], W)
                Q = torch.einsum("cgtia,cgtib->cgab", W, AW)  # (C, G, 1 + k n, 1 + k n)
                extra["trust"] = 0.5 * (Q + Q.transpose(-1, -2))
            if self.budget == "tube" and self.encodings_:
                # whitened by the tube metric (P = L L^T): maha_t = |L_t^T (x_t - m_t)|^2 = |w0 + W c|^2
                e = self.encodings_[0]
                Lt = torch.linalg.cholesky(e.precision).transpose(-1, -2)  # (T, n, n)
                extra["white0"] = (Lt @ (extra["basis0"] - e.mean)[..., None])[..., 0]
                extra["whiteK"] = Lt @ extra["basisK"]
        plan = _Plan(A=A, a=a, F=F, f=f, eta_critical=eta_c, etas=etas, factor=factor, extra=extra)
        if cacheable:
            self._plans[key] = plan
        return plan

    def _solve_constraints(self, constraints: dict | None, overrides: dict | None = None):
        """Parse, plan and solve: ``(cons, plan, X (R, T, n), cidx (R,), gsel (R,))``.

        ``cidx`` is the mode and ``gsel`` the index into that mode's eta grid of each of the ``R``
        problems; with no successful set the plan's candidate axis is the problem itself (``cidx``
        is 0 and the factor of problem ``r`` is ``plan.factor[r, 0]``).
        """
        self._check_fitted()
        T, n = self.n_points, self.n_dims_
        cons = parse_constraints(constraints, T, n, dtype=self.dtype, device=self.device)
        R = cons.value.shape[0]
        ref_line = None
        if not self.encodings_:
            if cons.index.numel() == 0:
                raise ConstraintError("a model fitted on failed demos only needs at least one constraint, "
                                      "e.g. {0: start, -1: goal}")
            ref_line = self._reference_line(cons)
        plan = self._plan(cons, ref_line, overrides)
        C, G = plan.etas.shape
        ar = torch.arange(R, device=self.device)
        if ref_line is not None:
            # failed-only: candidate r is the problem of constraint set r (its own reference line)
            H = plan.extra["H"]
            h = plan.a[:, None] - plan.etas[..., None, None] * plan.f[:, None]  # (C, G, T, n)
            rhs = self._rhs(H, h, cons)  # (C, G, T, n, R)
            Xout = plan.factor.solve(rhs[ar, :, :, :, ar])[:, 0]  # (R, T, n)
            cidx = torch.zeros(R, dtype=torch.long, device=self.device)
            gsel = torch.zeros(R, dtype=torch.long, device=self.device)
        else:
            B0, BK = plan.extra["basis0"], plan.extra["basisK"]  # (C, G, T, n), (C, G, T, n, k n)
            cv = cons.value.reshape(R, -1)  # (R, k n)
            # 1. the mode: each candidate's success-only solution (eta = 0), farthest from the hazard
            cidx = self._select_mode(B0[:, 0], BK[:, 0], cv)
            # 2. the failure weight within that mode: the divergence budget over the eta grid
            gsel = self._budget_choice(plan, cidx, cv)
            Xout = self._affine(B0, BK, cidx, gsel, cv)
        return cons, plan, Xout, cidx, gsel

    def reproduce(self, constraints: dict | None = None, *, return_info: bool = False, alpha: Any = None,
                  smoothness: Any = None, failure_strength: Any = None):
        """Reproduce a trajectory under point constraints.

        Parameters
        ----------
        constraints : dict {int: array-like}
            Time index (negative allowed) -> point ``(n,)`` or batch of points ``(B, n)``. All
            batched points must share ``B``; single points are broadcast.
        return_info : bool
            Also return a dict: ``eta`` (failure weight used), ``eta_critical`` (``eta*``),
            ``failure_strength`` (``eta / eta*``), ``smoothness`` (the ``lambda`` used), ``mode``
            (successful mode used, see :meth:`gmr`), ``failed_weight`` (the ``w_t``),
            ``successful_mean``/``successful_cov``/``failed_mean``/``failed_cov`` (the GMR terms of
            the solved objective: ``gmr("successful", mode=info["mode"])`` and ``gmr("failed")``),
            ``constraint_error`` (max distance to a constraint, data units), ``positive_definite``,
            ``time_s``. Batched calls give tensors of length ``B``.
        alpha, smoothness, failure_strength : float or Tensor, optional
            Override the model's settings for this call; tensors that require grad make the
            reproduction differentiable in them (see :meth:`_reproduce_direct`). The result is
            differentiable in the constraint values in every case.

        Returns
        -------
        Tensor
            ``(n_points, n)``, or ``(B, n_points, n)`` for batched constraints.
        """
        t0 = time.perf_counter()
        given = {k: v for k, v in (("alpha", alpha), ("smoothness", smoothness),
                                   ("failure_strength", failure_strength)) if v is not None}
        if given:
            cons, plan, Xout, cidx, gsel, eta_used, eta_crit = self._reproduce_direct(constraints, given)
            R = cons.value.shape[0]
            pidx = cidx if self.encodings_ else torch.arange(R, device=self.device)
        else:
            cons, plan, Xout, cidx, gsel = self._solve_constraints(constraints)
            R = cons.value.shape[0]
            # the plan's candidate of each problem: its mode, or (failed-only) the problem itself
            pidx = cidx if self.encodings_ else torch.arange(R, device=self.device)
            eta_used = plan.etas[pidx, gsel]
            eta_crit = plan.eta_critical[pidx]
        if not torch.isfinite(Xout).all():
            raise FloatingPointError("non-finite reproduction; please report this with your data")
        if not cons.batched:
            Xout = Xout[0]
        if not return_info:
            return Xout
        Xb = Xout if cons.batched else Xout[None]
        err = (Xb[:, cons.index] - cons.value).norm(dim=-1).amax(-1) if cons.index.numel() else Xb.new_zeros(R)
        lams = torch.tensor(plan.extra["lams"], dtype=self.dtype, device=self.device)[pidx]
        w = plan.extra["w"][pidx]

        def out(v):
            return v if cons.batched else v[0]

        info = {
            "eta": out(eta_used),
            "eta_critical": out(eta_crit),
            "failure_strength": out(torch.where(torch.isfinite(eta_crit) & (eta_crit > 0), eta_used / eta_crit,
                                                torch.zeros_like(eta_used))),
            "smoothness": out(lams),
            "mode": out(cidx),
            "mode_members": [self.encodings_[int(c)].members if self.encodings_ else () for c in cidx.tolist()]
            if cons.batched else (self.encodings_[int(cidx[0])].members if self.encodings_ else ()),
            "failed_weight": out(w),
            # the exact terms of the solved objective (see :meth:`objective`), for cross-checks
            "successful_mean": out(torch.stack([self.encodings_[int(c)].mean for c in cidx.tolist()]))
            if self.encodings_ else None,
            "successful_cov": out(torch.stack([self.encodings_[int(c)].cov for c in cidx.tolist()]))
            if self.encodings_ else None,
            "failed_mean": self.failed_encoding_.mean if self.failed_encoding_ is not None else None,
            "failed_cov": self.failed_encoding_.cov if self.failed_encoding_ is not None else None,
            "constraint_error": out(err),
            "positive_definite": True,
            "constraint_mode": self.constraint_mode,
            "time_s": time.perf_counter() - t0,
        }
        return Xout, info

    def _reproduce_direct(self, constraints: dict | None, given: dict):
        """The reproduction as a differentiable function of ``alpha``, ``smoothness``, ``failure_strength``.

        The discrete choices (mode, and the divergence-budget fraction of ``eta*`` when no
        ``failure_strength`` is given) are made exactly as :meth:`reproduce` makes them, on
        detached values; the solution is then recomputed with autograd: bands, ``eta*`` (its
        derivative is the generalised-eigenvalue one, ``d eta* = v^T (dA - eta* dF) v / v^T F v``
        with ``v`` the critical mode, obtained here as the Rayleigh quotient ``v^T A v / v^T F v``
        with ``v`` from inverse iteration on the factor at the certified ``eta*``; at an
        eigenvector the quotient is stationary in ``v``, so detaching ``v`` is exact), the
        factorisation and the banded solves. ``alpha``: ``(len(coordinates),)``; the others scalars.

        Returns ``(cons, plan, X (R, T, n), cidx, gsel, eta (R,), eta* (R,))``.
        """
        def det(v):
            return v.detach() if isinstance(v, Tensor) else v

        dt, dev = self.dtype, self.device
        alpha = given.get("alpha")
        if alpha is not None:
            alpha = torch.as_tensor(alpha, dtype=dt, device=dev) if not isinstance(alpha, Tensor) else alpha
            if alpha.ndim != 1:
                raise InputError(f"alpha must be a 1-D tensor of {len(self.coordinates)} weights, got shape "
                                 f"{tuple(alpha.shape)}")
            _check_alpha(alpha, self.coordinates)
        sm = given.get("smoothness")
        if sm is not None and not float(det(sm)) > 0:
            raise InputError(f"smoothness must be positive, got {float(det(sm))}")
        fs = given.get("failure_strength")
        if fs is not None and not 0.0 <= float(det(fs)) < 1.0:
            raise InputError(f"failure_strength must be in [0, 1), got {float(det(fs))}")
        ov = {k: det(v) for k, v in (("alpha", alpha), ("smoothness", sm), ("failure_strength", fs)) if v is not None}
        with torch.no_grad():
            _, plan, _, cidx, gsel = self._solve_constraints(constraints, ov)
        # parsed again outside no_grad: the values keep their graph
        cons = parse_constraints(constraints, self.n_points, self.n_dims_, dtype=dt, device=dev)
        R = cons.value.shape[0]
        ref_line = self._reference_line(cons) if not self.encodings_ else None
        pidx = cidx if self.encodings_ else torch.arange(R, device=dev)
        A, a, F, f, _, _ = self._terms(ref_line, alpha=alpha, smoothness=sm)
        A, a, F, f = A[pidx], a[pidx], F[pidx], f[pidx]
        eta_c0 = plan.eta_critical[pidx]
        finite = torch.isfinite(eta_c0)
        if self.strict:
            eta = torch.full((R,), float(self.eta), dtype=dt, device=dev)
            eta_c = eta_c0
        else:
            eta_c = torch.where(finite, self._critical_eta_smooth(A, F, cons, eta_c0), eta_c0)
            if fs is not None:
                frac = torch.as_tensor(fs, dtype=dt, device=dev).expand(R)
            else:
                frac = torch.where(finite & (eta_c0 > 0), plan.etas[pidx, gsel] / eta_c0, torch.zeros_like(eta_c0))
            eta = torch.where(finite, frac * torch.where(finite, eta_c, torch.zeros_like(eta_c)),
                              torch.zeros_like(eta_c))
            if self.eta is not None:
                eta = eta.clamp(max=float(self.eta))
        H = A - eta[:, None, None, None, None] * F
        h = a - eta[:, None, None] * f
        factor = banded_cholesky(self._matrix(H, cons))
        if not bool(factor.ok.all()):
            raise IndefiniteObjectiveError("internal: the differentiable solve did not factor below eta*",
                                           eta_critical=float(eta_c0.min()))
        ar = torch.arange(R, device=dev)
        X = factor.solve(self._rhs(H, h, cons)[ar, :, :, ar])  # problem r with its own values
        return cons, plan, X, cidx, gsel, eta, eta_c

    def _critical_eta_smooth(self, A: Tensor, F: Tensor, cons: Constraints, eta0: Tensor) -> Tensor:
        """``eta*`` of each ``(A_r, F_r)`` as a differentiable Rayleigh quotient, ``(R,)``.

        ``eta0`` is the certified lower bound from :meth:`_critical_eta`; ``A - eta0 F`` is positive
        definite and nearly singular along the critical generalised eigenvector ``v``, so a few
        steps of inverse iteration with its factor converge to ``v`` at a rate ``~(eta* - eta0) /
        eta*``. The quotient ``v^T A v / v^T F v`` is an upper bound of ``eta*`` accurate to second
        order in the error of ``v`` and has the exact first-order derivative.
        """
        Ae = self._matrix(A, cons)
        Fe = zero_pinned(F, cons.index) if self.constraint_mode == "exact" else F
        with torch.no_grad():
            fac = banded_cholesky(Ae.detach() - eta0[:, None, None, None, None] * Fe.detach())
            v = torch.ones(A.shape[0], A.shape[1], A.shape[-1], dtype=A.dtype, device=A.device)
            if self.constraint_mode == "exact" and cons.index.numel():
                v[:, cons.index] = 0.0
            for _ in range(4):
                v = fac.solve(band_matvec(Fe.detach(), v))
                v = v / v.flatten(1).norm(dim=-1)[:, None, None]
        num = (v * band_matvec(Ae, v)).sum((-1, -2))
        den = (v * band_matvec(Fe, v)).sum((-1, -2))
        return num / den

    def _reference_line(self, cons: Constraints) -> Tensor:
        """Straight line between the first and last constraint, ``(R, T, n)`` (failed-only models)."""
        first, last = cons.value[:, 0], cons.value[:, -1]
        s = self.t_[None, :, None]
        return first[:, None] * (1 - s) + last[:, None] * s

    def _budget_choice(self, plan: _Plan, cidx: Tensor, cv: Tensor) -> Tensor:
        """Index into each problem's eta grid, ``(R,)``, for modes ``cidx (R,)`` and values ``cv (R, k n)``.

        ``budget="tube"`` (default): the largest ``eta`` whose solution keeps every point inside
        the demonstrated tube: its squared Mahalanobis distance under the whole successful set's
        GMR at most ``divergence_budget`` times the largest one of any successful demo, or at
        most what the success-only solution (``eta = 0``) already has where a displaced start
        puts it outside. ``budget="trust"``: the trust region ``(X - X0)^T A (X - X0) <=
        divergence_budget * T`` in the successful + elastic metric ``A``. Both grow with ``eta``
        along the solution path, so this is a 1-D root find: bisection on the grid.
        """
        G = plan.etas.shape[1]
        R = cv.shape[0]
        if G == 1:
            return torch.zeros(R, dtype=torch.long, device=cv.device)
        x = plan.extra
        T = self.n_points

        def affine(B0: Tensor, BK: Tensor, g: Tensor) -> Tensor:
            return self._affine(B0, BK, cidx, g, cv)

        g0 = torch.zeros(R, dtype=torch.long, device=cv.device)
        if self.budget == "tube":
            maha0 = (affine(x["white0"], x["whiteK"], g0) ** 2).sum(-1)  # (R, T)
            allowed = maha0.clamp(min=self._tube2 * self.divergence_budget) * (1 + 1e-9)

            def ok(g: Tensor) -> Tensor:
                return ((affine(x["white0"], x["whiteK"], g) ** 2).sum(-1) <= allowed).all(-1)
        else:
            c1 = torch.cat([cv.new_ones(cv.shape[0], 1), cv], -1)  # (R, 1 + k n); also with no constraints

            def ok(g: Tensor) -> Tensor:
                D = torch.einsum("ra,rab,rb->r", c1, x["trust"][cidx, g], c1)
                return D <= self.divergence_budget * T

        lo = torch.zeros(R, dtype=torch.long, device=cv.device)  # always within budget (eta = 0)
        hi = torch.full((R,), G - 1, dtype=torch.long, device=cv.device)
        while bool((hi > lo).any()):
            mid = (lo + hi + 1) // 2
            good = ok(mid)
            lo = torch.where(good, mid, lo)
            hi = torch.where(good, hi, mid - 1)
        return lo

    @staticmethod
    def _affine(B0: Tensor, BK: Tensor, cidx: Tensor, g: Tensor, cv: Tensor) -> Tensor:
        """``B0[c, g] + BK[c, g] @ cv`` per problem, ``(R, T, n)``, one matrix product per distinct (c, g)."""
        C, G, T, n, kn = BK.shape
        R = cv.shape[0]
        key = cidx * G + g
        uniq = torch.unique(key)
        if uniq.numel() == 1:
            k = int(uniq)
            return B0[k // G, k % G] + (BK[k // G, k % G].reshape(T * n, kn) @ cv.T).T.reshape(R, T, n)
        out = B0.new_empty(R, T, n)
        for k in uniq.tolist():
            rows = (key == k).nonzero()[:, 0]
            out[rows] = B0[k // G, k % G] + (BK[k // G, k % G].reshape(T * n, kn) @ cv[rows].T).T.reshape(-1, T, n)
        return out

    def _select_mode(self, B0: Tensor, BK: Tensor, cv: Tensor) -> Tensor:
        """Among candidate modes, the one whose success-only solution keeps farthest from the hazard.

        ``B0 (C, T, n)``, ``BK (C, T, n, k n)``: each candidate's affine solution at ``eta = 0``;
        ``cv (R, k n)`` constraint values. The hazard is the part of the failed demos far from
        every successful demo. Score: the 10% quantile over (a subsample of) time of the distance
        to the nearest hazard point, so that the closest approaches count. The largest mode
        whose score is within 80% of the best wins (more demos, better statistics; a mode is
        split off only when the whole set's reproduction runs clearly closer to the hazard).
        Returns ``(R,)``.
        """
        C = B0.shape[0]
        R = cv.shape[0]
        if C == 1 or self.hazard_ is None:
            return torch.zeros(R, dtype=torch.long, device=cv.device)
        T, n, kn = BK.shape[1], BK.shape[2], BK.shape[3]
        step = max(1, T // 20)  # the score needs the shape, not every point
        B0s, BKs = B0[:, ::step].reshape(C, -1, 1), BK[:, ::step].reshape(C, -1, kn)
        Ts = B0s.shape[1] // n
        X = (B0s + BKs @ cv.T).reshape(C, Ts, n, R).transpose(2, 3).reshape(-1, n)  # (C Ts R, n)
        hz = self.hazard_  # (H, n)
        d2 = torch.addmm((hz * hz).sum(-1)[None], X, hz.T, alpha=-2.0)  # |x|^2 - 2 x.h + |h|^2, less |x|^2
        d = (d2.amin(-1) + (X * X).sum(-1)).clamp(min=0).sqrt().reshape(C, Ts, R)
        # the closest approaches matter, not the average: the 10% quantile of the distances
        score = d.quantile(0.1, dim=1)  # (C, R)
        best = score.amax(0, keepdim=True)
        # a larger mode is kept while it is nearly as far from the hazard as the best one
        near = score >= 0.8 * best
        pref = torch.where(near, self._mode_size[:, None] * 1e6 + score, torch.full_like(score, -math.inf))
        return pref.argmax(0)

    # ------------------------------------------------------------------ the trajectory distribution
    def _distribution_parts(self, constraints: dict | None):
        """``(cons, X* (R, T, n), flat factor indices (R,), plan)`` of the solved objectives."""
        cons, plan, Xout, cidx, gsel = self._solve_constraints(constraints)
        C, G = plan.etas.shape
        R = cons.value.shape[0]
        if not self.encodings_:  # failed-only: the plan's candidate axis is the problem itself
            flat = torch.arange(R, device=self.device) * G
        else:
            flat = cidx * G + gsel
        if not torch.isfinite(Xout).all():
            raise FloatingPointError("non-finite reproduction; please report this with your data")
        return cons, Xout, flat, plan

    def sample(self, constraints: dict | None = None, n_samples: int = 1, *,
               generator: torch.Generator | None = None, return_info: bool = False):
        """Draw trajectories from the Gaussian the TLFSD objective defines.

        Where the objective is positive definite (always, unless ``strict=True`` raised),
        ``J(X) = X^T Q X - 2 q^T X + c`` with ``Q`` the Hessian :meth:`reproduce` factors (at the
        failure weight ``eta`` and mode it chose for these constraints). With ``"exact"``
        constraints the pinned points are eliminated: they equal their constraint values in every
        sample, and the free points ``X_f`` follow

            ``X_f ~ N(X*_f, Q_ff^{-1})``,  density ``∝ exp(-J(X) / 2)``,

        where ``X* = reproduce(constraints)`` (the mean and mode) and ``Q_ff`` is ``Q`` restricted
        to the free points. With ``"penalty"`` constraints no point is pinned and the whole
        trajectory follows ``N(X*, Q^{-1})`` (``Q`` including the penalty). A draw is
        ``X = X* + U^{-1} z`` with ``z ~ N(0, I)`` and ``Q_elim = U^T U`` the cached banded factor
        (one banded triangular solve for all samples); the pinned rows of ``U^{-1} z`` are set to
        zero, which is exact because they are decoupled identity blocks of ``Q_elim``.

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
        if not isinstance(n_samples, int) or n_samples < 1:
            raise InputError(f"n_samples must be a positive int, got {n_samples!r}")
        cons, Xs, flat, plan = self._distribution_parts(constraints)
        R, T, n = Xs.shape
        fac = plan.factor.select(flat)
        z = torch.randn(R, T, n, n_samples, generator=generator, dtype=self.dtype, device=self.device)
        Y = fac.solve_sqrt_t(z, columns=True).permute(0, 3, 1, 2)  # (R, S, T, n)
        X = Xs[:, None] + Y
        if self.constraint_mode == "exact" and cons.index.numel():
            X[:, :, cons.index] = cons.value[:, None]
        if not torch.isfinite(X).all():
            raise FloatingPointError("non-finite sample; please report this with your data")
        if not cons.batched:
            X, Xs = X[0], Xs[0]
        if not return_info:
            return X
        C, G = plan.etas.shape
        cidx, gsel = flat // G, flat % G
        eta = plan.etas[cidx, gsel]
        mode = torch.zeros_like(cidx) if not self.encodings_ else cidx
        info = {"mean": Xs, "eta": eta if cons.batched else eta[0], "mode": mode if cons.batched else mode[0]}
        return X, info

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
        from .solver import band_to_dense

        cons, Xs, flat, plan = self._distribution_parts(constraints)
        R, T, n = Xs.shape
        C, G = plan.etas.shape
        H = plan.extra["H"].reshape(C * G, *plan.extra["H"].shape[2:])[flat]
        Q = band_to_dense(self._matrix(H, cons))
        cov = torch.linalg.inv(Q)
        cov = 0.5 * (cov + cov.transpose(-1, -2))
        if self.constraint_mode == "exact" and cons.index.numel():
            pinned = torch.zeros(T, n, dtype=torch.bool, device=self.device)
            pinned[cons.index] = True
            pinned = pinned.reshape(-1)
            cov[:, pinned] = 0.0
            cov[:, :, pinned] = 0.0
        if not cons.batched:
            return Xs[0], cov[0]
        return Xs, cov

    def refine(self, constraints: dict | None, label: Any, *, max_iterations: int = 5, n_candidates: int = 1,
               successful: Any = None, failed: Any = None, generator: torch.Generator | None = None):
        """Iterative refinement (paper Sec. IV-E); see :func:`tlfsd_torch.refine.refine`."""
        from .refine import refine

        return refine(self, constraints, label, max_iterations=max_iterations, n_candidates=n_candidates,
                      successful=successful, failed=failed, generator=generator)

    def objective(self, X: Any, constraints: dict | None = None, *, eta: float | None = None,
                  mode: int | None = None) -> Tensor:
        """The TLFSD cost ``J(X)`` as a differentiable tensor.

        ``J = sum_t (x_t - m_s)^T P_s (x_t - m_s) - eta sum_t w_t (x_t - m_f)^T P_f (x_t - m_f)
        + (lambda / 2) sum_t |x_t - x_{t-1}|^2`` (+ the penalty terms in ``"penalty"`` mode); with
        several coordinates, the first two terms are summed over them with weights
        ``alpha_k / sum(alpha)``, ``x`` replaced by ``M_k X`` and ``w_t`` by its value in that coordinate.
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
        self._check_fitted()
        Xt = X if isinstance(X, Tensor) else torch.as_tensor(X, dtype=self.dtype, device=self.device)
        T, n = self.n_points, self.n_dims_
        if Xt.shape[-2:] != (T, n):
            raise DimensionMismatchError(f"X has shape {tuple(Xt.shape)}; expected (..., {T}, {n})")
        cons = parse_constraints(constraints, T, n, dtype=self.dtype, device=self.device)
        if eta is None or mode is None:
            with torch.no_grad():
                _, info = self.reproduce(constraints, return_info=True)
            eta = float(info["eta"]) if eta is None else eta
            mode = int(info["mode"]) if mode is None else mode
        lam = self._lambda(mode)
        J = 0.5 * lam * (torch.diff(Xt, dim=-2) ** 2).sum(dim=(-1, -2))
        norm = self._alpha_scale()
        for coord in self.coordinates:
            wk = self._alpha_of(coord) / norm
            st = self._stencil(coord)
            if self.encodings_:
                e = self.coord_encodings_[coord][mode]
                J = J + wk * quadratic_value(st, e.precision, e.mean, Xt)
                w = self._failed_weight(mode, coordinate=coord) if self.failed_encoding_ is not None else None
            else:
                w = self._failed_weight(None, self._reference_line(cons), coordinate=coord)[0]
            if self.failed_encoding_ is not None and eta:
                fe = self.coord_failed_[coord]
                J = J - eta * wk * quadratic_value(st, fe.precision, fe.mean, Xt, w)
        if self.constraint_mode == "penalty" and cons.index.numel():
            J = J + self._penalty_weight() * ((Xt[..., cons.index, :] - cons.value[0]) ** 2).sum(dim=(-1, -2))
        return J

    def extra_repr(self) -> str:
        return (f"n_components={self.n_components!r}, n_points={self.n_points}, smoothness={self.smoothness}, "
                f"strict={self.strict}, constraint_mode={self.constraint_mode!r}, modes={self.modes!r}")

