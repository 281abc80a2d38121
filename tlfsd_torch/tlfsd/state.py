"""The fitted state of a model: resampled demos, phases, encodings, hazard and tube, typed.

:class:`FittedState` is what ``fit`` computes and every later step reads. It converts to and from
the flat ``{name: tensor}`` form that ``TLFSD.fitted_state`` returns, ``io`` saves and the model
keeps in registered buffers (keys with dots; the buffers use ``__`` instead):

``successful (M, T, n)``, ``failed (N, T, n)``, ``t (T,)``, ``mode_members (C, M)`` (bool),
``hazard (H, n)`` (with failed demos), ``tube2 ()``, ``mode_labels (M,)`` (long; optional: states
saved before it load without it), ``crossings (P, n + 1)`` (optional: the crossing balls refinement
learned, :meth:`FittedState.with_crossings`), and per encoded coordinate
``{coord}.successful.{mean (C, T, n), cov (C, T, n, n), precision, n_components (C,)}`` and
``{coord}.failed.{mean (T, n), cov, precision, n_components ()}`` (with failed demos).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..errors import DimensionMismatchError, InputError, NoDemonstrationsError
from ..preprocess import as_demo_set, phase
from .encoding import Encodings, encode_demos
from .modes import discover, hazard_points, mode_groups
from .progress import FitProgress

__all__ = ["FittedState", "prepare_demos", "fit_state", "REQUIRED_KEYS"]

REQUIRED_KEYS = frozenset({"successful", "failed", "t", "mode_members", "tube2"})


@dataclass(frozen=True, eq=False)
class FittedState:
    """Everything ``fit`` computed (compared by identity: a new fit is a new state).

    Attributes
    ----------
    successful : Tensor
        ``(M, T, n)`` resampled successful demos, data units (``M`` may be 0).
    failed : Tensor
        ``(N, T, n)`` resampled failed demos (``N`` may be 0).
    t : Tensor
        ``(T,)`` phases in ``[0, 1]``.
    encodings : Encodings
    hazard : Tensor or None
        ``(H, n)`` failed points far from every successful demo.
    tube2 : float
        Largest squared Mahalanobis distance of a successful demo point under mode 0's GMR
        (the demonstrated tube; NaN without successful demos).
    mode_labels : LongTensor or None
        ``(M,)`` discovered mode of every successful demo
        (:func:`~tlfsd_torch.tlfsd.discovery.discover_modes`; all 0 when the modes are off);
        ``None`` for states saved before it was kept.
    crossings : Tensor or None
        ``(P, n + 1)`` balls where a failed reproduction met a failed demonstration (centre, then the
        radius beyond the clearance floor; data units), learned by refinement
        (:func:`tlfsd_torch.refine.crossing_balls`) and kept clear of at every time
        (:mod:`~tlfsd_torch.clearance.hazard`); ``None`` after a fit.
    """

    successful: Tensor
    failed: Tensor
    t: Tensor
    encodings: Encodings
    hazard: Tensor | None
    tube2: float
    mode_labels: Tensor | None = None
    crossings: Tensor | None = None

    def with_crossings(self, crossings: Tensor | None) -> FittedState:
        """The same state with the crossing balls ``crossings (P, n + 1)`` (or none)."""
        return replace(self, crossings=_checked_crossings(crossings, int(self.failed.shape[-1])))

    def to_tensors(self) -> dict[str, Tensor]:
        """The flat form (module docstring), detached and contiguous."""
        M = self.successful.shape[0]
        st: dict[str, Tensor] = {"successful": self.successful, "failed": self.failed, "t": self.t,
                                 "tube2": torch.tensor(self.tube2, dtype=self.t.dtype, device=self.t.device)}
        mm = torch.zeros(len(self.encodings.modes), M, dtype=torch.bool, device=self.t.device)
        for c, e in enumerate(self.encodings.modes):
            mm[c, list(e.members)] = True
        st["mode_members"] = mm
        if self.hazard is not None:
            st["hazard"] = self.hazard
        if self.mode_labels is not None:
            st["mode_labels"] = self.mode_labels
        if self.crossings is not None:
            st["crossings"] = self.crossings
        st.update(self.encodings.to_tensors())
        return {k: v.detach().contiguous() for k, v in st.items()}

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, Tensor], config: TLFSDConfig) -> FittedState:
        """Inverse of :meth:`to_tensors` (tensors used as given: cast them first).

        Raises :class:`~tlfsd_torch.errors.InputError` naming what is missing or inconsistent.
        """
        missing = REQUIRED_KEYS - set(tensors)
        if missing:
            raise InputError(f"fitted state lacks {sorted(missing)}: not a TLFSD state")
        S, F = tensors["successful"], tensors["failed"]
        if S.shape[-2:] != F.shape[-2:] or S.shape[-2] != config.n_points:
            raise InputError(f"fitted state has demos of shape {tuple(S.shape)} / {tuple(F.shape)}, "
                             f"inconsistent with n_points={config.n_points}")
        labels = tensors.get("mode_labels")
        if labels is not None and (tuple(labels.shape) != (S.shape[0],) or labels.is_floating_point()):
            raise InputError(f"fitted state has mode_labels of shape {tuple(labels.shape)} and dtype {labels.dtype}; "
                             f"expected integer labels of shape ({S.shape[0]},)")
        members = [tuple(torch.nonzero(row)[:, 0].tolist()) for row in tensors["mode_members"].bool()]
        if not S.shape[0]:
            members = []
        encodings = Encodings.from_tensors(tensors.__getitem__, config.encoded_coordinates, members,
                                           int(F.shape[0]))
        crossings = _checked_crossings(tensors.get("crossings"), int(F.shape[-1]))
        return cls(S, F, tensors["t"], encodings, tensors.get("hazard"), float(tensors["tube2"]), labels, crossings)


def _checked_crossings(c: Tensor | None, n: int) -> Tensor | None:
    """``c (P, n + 1)`` with finite entries and radii ``>= 0`` (else :class:`InputError`); ``None`` if empty."""
    if c is None or c.numel() == 0:
        return None
    if c.ndim != 2 or c.shape[1] != n + 1 or not c.is_floating_point():
        raise InputError(f"crossings must be a float tensor of shape (P, {n + 1}) (centre, radius), "
                         f"got {tuple(c.shape)} {c.dtype}")
    if not bool(torch.isfinite(c).all()) or bool((c[:, n] < 0).any()):
        raise InputError("crossings must be finite with radii >= 0")
    return c


def prepare_demos(successful: Any, failed: Any, config: TLFSDConfig, *, dtype: torch.dtype,
                  device: torch.device) -> tuple[Tensor, Tensor]:
    """Validate and resample the demonstration sets to ``config.n_points``.

    Returns ``S (M, T, n)`` and ``F (N, T, n)`` (``S`` is an empty ``(0, T, n)`` without successful
    demos). Raises :class:`NoDemonstrationsError` when both are empty and
    :class:`DimensionMismatchError` when they disagree on ``n``.
    """
    kw = dict(n_points=config.n_points, resampler=config.resample, dtype=dtype, device=device)
    S = as_demo_set(successful, name="successful", **kw)
    F = as_demo_set(failed, name="failed", n_dims=S.shape[-1] if S.shape[0] else None, **kw)
    if S.shape[0] == 0 and F.shape[0] == 0:
        raise NoDemonstrationsError(
            "no demonstrations: give at least one successful or one failed demonstration to fit()")
    if S.shape[0] and F.shape[0] and S.shape[-1] != F.shape[-1]:
        raise DimensionMismatchError(f"successful demos have n={S.shape[-1]} coordinates, failed ones n={F.shape[-1]}")
    if S.shape[0] == 0:
        S = S.new_zeros(0, config.n_points, F.shape[-1])
    return S, F


def fit_state(S: Tensor, F: Tensor, config: TLFSDConfig, progress: FitProgress | None = None) -> FittedState:
    """Encode resampled demos ``S (M, T, n)``, ``F (N, T, n)`` under ``config`` (what ``fit`` does
    after resampling; re-encoding a model with new encoding settings calls it on the stored demos).

    Steps (named on ``progress``): discover the modes, encode every mode and the failed set (one
    batched EM), the tube and the hazard. Every step is linear in the number of demos but the
    mode discovery's ``(M, M)`` distances (:mod:`~tlfsd_torch.tlfsd.discovery`).
    """
    progress = progress if progress is not None else FitProgress(False)
    t = phase(config.n_points, dtype=S.dtype, device=S.device)
    with progress.step("modes", f"{S.shape[0]} demos"):
        part = discover(S, config.mode_selection)
        groups = mode_groups(S, F, config.mode_selection, part)
        labels = part.labels if part is not None else torch.zeros(S.shape[0], dtype=torch.long, device=S.device)
    n_sets = (len(groups) + bool(F.shape[0])) * len(config.encoded_coordinates)
    with progress.step("encode", f"{n_sets} sets (EM)"):
        enc = encode_demos(S, F, t, config, groups)
        tube2 = math.nan
        if enc.modes:
            e = enc.modes[0]
            r = S - e.mean
            # the demonstrated tube: every successful demo lies within Mahalanobis radius kappa
            tube2 = float(torch.einsum("mti,tij,mtj->mt", r, e.precision, r).amax())
    with progress.step("hazard", f"{F.shape[0]} failed"):
        hazard = hazard_points(S, F)
    return FittedState(S, F, t, enc, hazard, tube2, labels)
