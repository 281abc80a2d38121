"""Every hyperparameter of :class:`~tlfsd_torch.TLFSD` in one frozen, validated, hashable object.

:class:`TLFSDConfig` is the single source of truth for the model's settings: the model reads them
from it, the model's memo keys on it (so a changed setting can never meet a stale plan), ``io`` saves
it as JSON (:meth:`TLFSDConfig.to_dict` / :meth:`TLFSDConfig.from_dict`) and the command line
derives its options and defaults from :func:`dataclasses.fields`.

The fields fall in three groups by what a change after ``fit`` needs:

- :attr:`TLFSDConfig.RESAMPLING_FIELDS` (``n_points``, ``resample``): the raw demonstrations, which
  the model does not keep; changing them after ``fit`` raises
  :class:`~tlfsd_torch.errors.RefitRequiredError`.
- :attr:`TLFSDConfig.ENCODING_FIELDS` (``n_components``, ``k_range``, ``covariance``,
  ``reg_covar``, ``modes``, ``coordinates``): a new encoding of the stored (resampled)
  demonstrations, which the model redoes itself, bit-identical to a fresh fit.
- everything else (smoothness, failure weight, budget, constraints, alpha, ...): only the solve.
  These may also change for one call (``model.reproduce(cons, failure_strength=0.5)``):
  :meth:`TLFSDConfig.for_call` validates them exactly as the constructor does and gives the
  config of that call, whose plans the model keeps like its own.

>>> cfg = TLFSDConfig(smoothness=0.02)
>>> cfg.replace(failure_strength=0.5).failure_strength
0.5
>>> TLFSDConfig.from_dict(cfg.to_dict()) == cfg
True
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from .errors import InputError, TooFewPointsError
from .quadratic.coordinates import COORDINATES, PAPER_ALPHA, coordinate_bandwidth

__all__ = [
    "TLFSDConfig",
    "check_weights",
    "COORDINATE_NAMES",
    "PAPER_ALPHA",
    "CovarianceKind",
    "Coordinate",
    "ModeSelection",
    "BudgetKind",
    "ConstraintMode",
    "ResampleKind",
]

CovarianceKind = Literal["moment", "paper"]
Coordinate = Literal["cartesian", "tangent", "laplacian"]
ModeSelection = Literal["auto", "none"]
BudgetKind = Literal["trust", "tube"]
ConstraintMode = Literal["exact", "penalty"]
ResampleKind = Literal["arclength", "time"]
FailureKind = Literal["auto", "clearance", "weight"]

COORDINATE_NAMES: tuple[str, ...] = COORDINATES  # defined (with the stencils) in tlfsd_torch.quadratic.coordinates


def _choice(name: str, value: Any, options: tuple[str, ...]) -> None:
    if value not in options:
        raise InputError(f"{name} must be one of {options}, got {value!r}")


def _positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{name} must be a positive int, got {value!r}")


def _finite(name: str, value: Any, *, positive: bool = False, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (not positive and v < 0):
        raise InputError(f"{name} must be a finite {'positive' if positive else 'non-negative'} number, got {value!r}")


def _is_tensor(v: Any) -> bool:
    return hasattr(v, "detach") and hasattr(v, "requires_grad")


def _number(v: Any) -> Any:
    """A one-element tensor as a Python float (detached); anything else as given."""
    if _is_tensor(v) and v.numel() == 1:
        return float(v.detach())
    return v


def check_weights(alpha: Any, coordinates: tuple[str, ...], *, hint: str = "") -> tuple[float, ...]:
    """``alpha`` (a sequence or a 1-D tensor) as floats: one finite non-negative weight per
    coordinate, not all zero, else :class:`InputError` (``hint`` is appended to its message)."""
    vals = alpha.detach().reshape(-1).tolist() if hasattr(alpha, "detach") else list(alpha)
    w = tuple(float(a) for a in vals)
    if len(w) != len(coordinates) or not all(math.isfinite(a) and a >= 0 for a in w) or not any(w):
        raise InputError(f"alpha must give one finite non-negative weight per coordinate {coordinates}, not all "
                         f"zero; got {w!r}{hint}")
    return w


@dataclass(frozen=True)
class TLFSDConfig:
    """The hyperparameters of a TLFSD model (see :class:`~tlfsd_torch.TLFSD` for their meaning).

    Attributes
    ----------
    n_components : int or "bic"
        GMM components per set; ``"bic"`` picks K in ``k_range``.
    n_points : int
        Points ``T`` of the resampled demonstrations and of every reproduction (>= 3).
    k_range : (int, int)
        Candidate K, inclusive, for ``n_components="bic"``.
    covariance : {"moment", "paper"}
        GMR covariance: law of total variance, or the paper's ``sum beta_k^2 C_k``.
    resample : {"arclength", "time"} or callable ``(Tensor (T_i, n), int) -> Tensor (T, n)``
    smoothness : float or "auto"
        Scale-free elastic weight (> 0): ``lambda = smoothness (T - 1)^2 / s2``. ``"auto"``: per
        successful mode, the largest of ``0.01 * 2^-k`` (``k = 0..6``) whose success-only
        reproductions stay in the demonstrated tube (:mod:`tlfsd_torch.tlfsd.smoothing`).
    lam : float, optional
        A raw paper ``lambda`` (overrides ``smoothness``).
    eta : float, optional
        Upper bound on the failure weight (``strict=True``: the weight itself, default 1).
    failure_strength : float in [0, 1), optional
        ``eta = failure_strength * eta*`` instead of the divergence budget.
    divergence_budget : float
        Size of the ``budget`` (non-negative, ``T``-independent).
    budget : {"trust", "tube"}
    strict : bool
        The paper's objective as given: no modes, ``eta`` used as is, an error when unbounded.
    constraint_mode : {"exact", "penalty"}
    penalty : float
        Penalty weight relative to the stiffest successful block (``"penalty"`` mode).
    modes : {"auto", "none"}
    reg_covar : float
        GMM covariance regularisation relative to the data variance.
    coordinates : tuple of {"cartesian", "tangent", "laplacian"}
    alpha : tuple of float, optional
        One weight per coordinate (``None``: equal weights); only ratios matter.
    failure : {"auto", "clearance", "weight"}
        How the failed set shapes a reproduction. ``"clearance"``: the model's own reproduction
        (mode, budgeted weight) is kept wherever it stays as far from the failed mean as the
        successful demos are; elsewhere the reproduction is the certified local minimiser of the
        same cost under that clearance (:mod:`tlfsd_torch.clearance.hazard`). ``"weight"``: the failed
        term's weight alone (the paper's term below ``eta*``).
        ``"auto"`` (default): the clearance for Cartesian-only models, the weight for models with
        shape coordinates (tangent, Laplacian), which reproduce the demonstrated shape wherever the
        constraints put it and which a position rule at the same phase would bend. Strict mode
        ignores it.
    clearance : float
        ``rho``: the clearance from the failed mean as a fraction of the successful-failed mean
        distance ``|m_s(t) - m_f(t)|`` (non-negative; 0 switches it off).
    clearance_floor : float, optional
        A least clearance as a fraction of the chord ``|c_last - c_first|`` (``None``: 0 with
        successful demos, 0.1 without).
    clearance_ramp : float
        Fraction of the motion over which the clearance grows from 0 next to a constrained point
        (a start among the failed demos can leave them).
    bound : float, optional
        Keep every point within ``bound`` times the chord of the chord segment (a prism inside
        that capsule; ``None``: 0.5 for failed-only models, none with successful demos; ``inf``:
        none).
    """

    n_components: int | Literal["bic"] = "bic"
    n_points: int = 100
    k_range: tuple[int, int] = (1, 8)
    covariance: CovarianceKind = "moment"
    resample: ResampleKind | Callable = "arclength"
    smoothness: float | Literal["auto"] = "auto"
    lam: float | None = None
    eta: float | None = None
    failure_strength: float | None = None
    divergence_budget: float = 0.5
    budget: BudgetKind = "trust"
    strict: bool = False
    constraint_mode: ConstraintMode = "exact"
    penalty: float = 1e6
    modes: ModeSelection = "auto"
    reg_covar: float = 1e-4
    coordinates: tuple[Coordinate, ...] = ("cartesian",)
    alpha: tuple[float, ...] | None = None
    failure: FailureKind = "auto"
    clearance: float = 1.0
    clearance_floor: float | None = None
    clearance_ramp: float = 0.03
    bound: float | None = None

    RESAMPLING_FIELDS: ClassVar[frozenset[str]] = frozenset({"n_points", "resample"})
    ENCODING_FIELDS: ClassVar[frozenset[str]] = frozenset(
        {"n_components", "k_range", "covariance", "reg_covar", "modes", "coordinates"})
    #: per-call settings a reproduction is differentiable in when they are given as tensors
    DIFFERENTIABLE_FIELDS: ClassVar[frozenset[str]] = frozenset({"alpha", "smoothness", "failure_strength"})

    def __post_init__(self) -> None:
        self._normalise()
        self._check_encoding()
        self._check_solve()

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)  # frozen: normalisation happens once, here

    def _normalise(self) -> None:
        """Canonical types (tuples, floats) so that equal settings compare and hash equal."""
        coords = (self.coordinates,) if isinstance(self.coordinates, str) else tuple(self.coordinates)
        self._set("coordinates", coords)
        self._set("k_range", tuple(self.k_range))
        if self.alpha is not None:
            a = self.alpha
            vals = a.detach().reshape(-1).tolist() if hasattr(a, "detach") else list(a)
            self._set("alpha", tuple(float(v) for v in vals))
        for name in ("smoothness", "divergence_budget", "penalty", "reg_covar"):
            if isinstance(getattr(self, name), int | float) and not isinstance(getattr(self, name), bool):
                self._set(name, float(getattr(self, name)))
        for name in ("clearance", "clearance_ramp"):
            if isinstance(getattr(self, name), int) and not isinstance(getattr(self, name), bool):
                self._set(name, float(getattr(self, name)))
        for name in ("lam", "eta", "failure_strength", "clearance_floor", "bound"):
            v = getattr(self, name)
            if isinstance(v, int | float) and not isinstance(v, bool):
                self._set(name, float(v))

    def _check_encoding(self) -> None:
        if isinstance(self.n_points, bool) or not isinstance(self.n_points, int) or self.n_points < 3:
            raise TooFewPointsError(f"n_points={self.n_points!r}: a reproduction needs at least 3 points")
        if self.n_components != "bic":
            _positive_int("n_components (or 'bic')", self.n_components)
        k = self.k_range
        if len(k) != 2 or not all(isinstance(v, int) and v >= 1 for v in k) or k[0] > k[1]:
            raise InputError(f"k_range must be (k_min, k_max) with 1 <= k_min <= k_max, got {k!r}")
        _choice("covariance", self.covariance, ("moment", "paper"))
        if not callable(self.resample):
            _choice("resample", self.resample, ("arclength", "time"))
        _choice("modes", self.modes, ("auto", "none"))
        _finite("reg_covar", self.reg_covar)
        c = self.coordinates
        if not c or len(set(c)) != len(c) or any(x not in COORDINATE_NAMES for x in c):
            raise InputError(f"coordinates must be distinct names among {COORDINATE_NAMES}, got {c!r}")

    def _check_solve(self) -> None:
        if self.lam is None:
            if isinstance(self.smoothness, str):
                _choice("smoothness (a positive number or)", self.smoothness, ("auto",))
            else:
                _finite("smoothness", self.smoothness, positive=True)
        else:
            _finite("lam", self.lam)
        _finite("eta", self.eta, allow_none=True)
        fs = self.failure_strength
        if fs is not None and not (isinstance(fs, float) and 0.0 <= fs < 1.0):
            raise InputError(f"failure_strength must be in [0, 1) (a fraction of eta*), got {fs!r}")
        _finite("divergence_budget", self.divergence_budget)
        _choice("budget", self.budget, ("trust", "tube"))
        _choice("constraint_mode", self.constraint_mode, ("exact", "penalty"))
        _finite("penalty", self.penalty, positive=True)
        if not isinstance(self.strict, bool):
            raise InputError(f"strict must be True or False, got {self.strict!r}")
        self._check_alpha()
        self._check_failure()

    def _check_failure(self) -> None:
        _choice("failure", self.failure, ("auto", "clearance", "weight"))
        _finite("clearance", self.clearance)
        _finite("clearance_ramp", self.clearance_ramp)
        _finite("clearance_floor", self.clearance_floor, allow_none=True)
        if self.clearance_ramp > 0.5:
            raise InputError(f"clearance_ramp must be at most 0.5 (a fraction of the motion), "
                             f"got {self.clearance_ramp}")
        if self.bound is not None and not (isinstance(self.bound, float) and self.bound > 0):
            raise InputError(f"bound must be a positive number (a fraction of the chord) or inf, got {self.bound!r}")

    @property
    def clearing(self) -> bool:
        """Whether reproductions keep the clearance (``failure``, see above; never in strict mode)."""
        if self.strict or self.failure == "weight":
            return False
        return self.failure == "clearance" or self.coordinates == ("cartesian",)

    def _check_alpha(self) -> None:
        w, c = self.weights, self.coordinates
        check_weights(w, c, hint=" (change coordinates and alpha together: "
                                 "model.configure(coordinates=..., alpha=...))")
        if self.lam is None and "cartesian" not in c:
            raise InputError("without the Cartesian term the scale-free smoothness is undefined; add 'cartesian' "
                             "(e.g. with a small alpha) or give an explicit lam=")
        if self.lam is None and w[c.index("cartesian")] == 0:
            raise InputError("alpha_cartesian = 0 leaves the scale-free smoothness undefined (it is relative to the "
                             "Cartesian term); give a small positive weight or an explicit lam=")

    # ------------------------------------------------------------------ derived values
    @property
    def weights(self) -> tuple[float, ...]:
        """``alpha`` as floats, one per coordinate (equal weights when ``alpha`` is None)."""
        return (1.0,) * len(self.coordinates) if self.alpha is None else self.alpha

    @property
    def eta_limit(self) -> float | None:
        """The failure-weight bound in force: ``eta``, or 1 (the paper's) in strict mode when unset."""
        return (1.0 if self.eta is None else self.eta) if self.strict else self.eta

    @property
    def mode_selection(self) -> str:
        """The ``modes`` in force: strict mode encodes the whole successful set only."""
        return "none" if self.strict else self.modes

    @property
    def encoded_coordinates(self) -> tuple[str, ...]:
        """Coordinate systems the model encodes: Cartesian always (modes, hazards, ``lambda``), then the others."""
        return ("cartesian",) + tuple(c for c in self.coordinates if c != "cartesian")

    @property
    def encoding_key(self) -> tuple:
        """What the fitted encodings depend on besides the demonstrations: equal keys, equal encodings.

        ``(n_components, k_range, covariance, reg_covar, mode_selection, encoded_coordinates)``; a
        change of ``strict`` counts where it changes :attr:`mode_selection`.
        """
        return (self.n_components, self.k_range, self.covariance, self.reg_covar, self.mode_selection,
                self.encoded_coordinates)

    @property
    def bandwidth(self) -> int:
        """Block bandwidth of the Hessian: 2 with the Laplacian term (``L^T P L``), else 1."""
        return coordinate_bandwidth(self.coordinates)

    # ------------------------------------------------------------------ changes and serialisation
    def replace(self, **changes: Any) -> TLFSDConfig:
        """A new, validated config with ``changes`` applied (unknown names raise :class:`InputError`)."""
        unknown = set(changes) - set(self.field_names())
        if unknown:
            raise InputError(f"unknown TLFSD settings {sorted(unknown)}; known: {list(self.field_names())}")
        return dataclasses.replace(self, **changes)

    def for_call(self, **settings: Any) -> tuple[TLFSDConfig, dict[str, Any]]:
        """The config of one reproduction with ``settings`` changed, and the settings given as tensors.

        Every setting but the encoding and resampling ones may change per call (``None``: as
        configured). Values are validated by :meth:`replace`, so a bad value raises the same
        :class:`InputError` as in the constructor or ``configure``. Tensors are validated by their
        values; those of :attr:`DIFFERENTIABLE_FIELDS` are also returned (the reproduction is then
        differentiable in them), the others are used as numbers.

        Raises
        ------
        InputError
            For an encoding or resampling setting (they decide the fitted encodings: use
            ``model.configure``), an unknown name, or a bad value.
        """
        given = {k: v for k, v in settings.items() if v is not None}
        fixed = sorted(set(given) & (self.ENCODING_FIELDS | self.RESAMPLING_FIELDS))
        if fixed:
            raise InputError(f"{', '.join(fixed)} cannot change for one call: the fitted encodings depend on it; "
                             f"use model.configure({fixed[0]}=...) instead")
        tensors = {k: v for k, v in given.items() if _is_tensor(v)}
        plain = {k: _number(v) if k != "alpha" else v for k, v in given.items()}
        config = self.replace(**plain) if plain else self
        return config, {k: v for k, v in tensors.items() if k in self.DIFFERENTIABLE_FIELDS}

    def changed_fields(self, other: TLFSDConfig) -> frozenset[str]:
        """Names of the fields whose values differ from ``other``'s."""
        return frozenset(f for f in self.field_names() if getattr(self, f) != getattr(other, f))

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Every setting, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable settings (tuples as lists). A custom resampler callable cannot be
        serialised: it is recorded as ``"arclength"`` with a warning (reproductions of a fitted
        model do not depend on it)."""
        out: dict[str, Any] = {}
        for name in self.field_names():
            v = getattr(self, name)
            if name == "resample" and callable(v):
                warnings.warn("a custom resampler cannot be saved; it is recorded as 'arclength'", stacklevel=2)
                v = "arclength"
            out[name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TLFSDConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`InputError` (a newer file format?)."""
        unknown = set(d) - set(cls.field_names())
        if unknown:
            raise InputError(f"unknown hyperparameters {sorted(unknown)}; was this saved by a newer tlfsd_torch?")
        return cls(**d)
