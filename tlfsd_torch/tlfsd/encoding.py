"""Encodings: the GMR of every demonstration set, mode and coordinate at the model's phases.

Every set (each candidate mode of the successful demos, and the failed demos) is mapped into every
encoded coordinate (``M X``, :func:`~tlfsd_torch.quadratic.coordinates.coordinate_stencil`), fitted by one
GMM over ``(t, M x)`` (:func:`~tlfsd_torch.mixture.fit_trajectory_gmm`: all sets and coordinates in
one batched EM) and regressed on the phases ``t`` (GMR). The Cartesian encoding is always fitted:
modes, hazards, ``lambda`` and ``TLFSD.gmr`` use it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..errors import InputError
from ..mixture import fit_trajectory_gmm, gmr
from ..quadratic.coordinates import coordinate_stencil
from ..quadratic.objective import stencil_apply
from .modes import mode_groups

__all__ = ["Encoding", "Encodings", "POINTS_PER_DEMO", "MAX_DEMOS", "encode_sets", "encode_demos", "ENCODING_FIELDS"]

# every demonstration counts as this many samples in the GMM, whatever T is (BIC's K is T-independent)
POINTS_PER_DEMO = 50.0
# a set of more demos is fitted on thinned phases (every demo kept, each with its weight), so that
# a fit costs what this many demos cost: the GMM's statistics are sums over ~10^5 points by then
MAX_DEMOS = 1000
ENCODING_FIELDS = ("mean", "cov", "precision")


@dataclass(frozen=True)
class Encoding:
    """GMR of one demonstration set (or one mode of it) at the model's ``T`` phases.

    Attributes
    ----------
    mean : Tensor
        ``(T, n)`` GMR mean, in the coordinate's units.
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


@dataclass(frozen=True)
class Encodings:
    """Every encoding of a fitted model.

    Attributes
    ----------
    successful : Mapping[str, tuple[Encoding, ...]]
        Per encoded coordinate, one encoding per mode (mode 0: the whole successful set); empty
        tuples without successful demos.
    failed : Mapping[str, Encoding | None]
        Per encoded coordinate, the failed set's encoding (``None`` without failed demos).
    """

    successful: Mapping[str, tuple[Encoding, ...]]
    failed: Mapping[str, Encoding | None]

    @property
    def coordinates(self) -> tuple[str, ...]:
        """The encoded coordinates, Cartesian first."""
        return tuple(self.successful)

    @property
    def modes(self) -> tuple[Encoding, ...]:
        """The Cartesian encodings of the successful modes."""
        return self.successful["cartesian"]

    @property
    def failed_cartesian(self) -> Encoding | None:
        """The Cartesian encoding of the failed set."""
        return self.failed["cartesian"]

    @cached_property
    def mode_size(self) -> Tensor:
        """``(C,)`` number of demos of every mode (float, on the encodings' device; computed once)."""
        ref = self.modes[0].mean
        return torch.tensor([len(e.members) for e in self.modes], dtype=ref.dtype, device=ref.device)

    def get(self, which: str, mode: int = 0, coordinate: str = "cartesian") -> Encoding:
        """The encoding of ``which`` ("successful": of ``mode``, or "failed") in ``coordinate``."""
        if coordinate not in self.successful:
            raise InputError(f"coordinate {coordinate!r} is not encoded; this model encodes {self.coordinates}")
        if which == "successful":
            if not self.modes:
                raise InputError("the model was fitted without successful demonstrations")
            return self.successful[coordinate][mode]
        if which == "failed":
            if self.failed_cartesian is None:
                raise InputError("the model was fitted without failed demonstrations")
            return self.failed[coordinate]
        raise InputError(f"which must be 'successful' or 'failed', got {which!r}")

    def to_tensors(self) -> dict[str, Tensor]:
        """``{coord}.successful.{mean (C, T, n), cov, precision, n_components (C,)}`` and
        ``{coord}.failed.{mean (T, n), cov, precision, n_components ()}`` (where present)."""
        out: dict[str, Tensor] = {}
        for coord, encs in self.successful.items():
            if encs:
                for f in ENCODING_FIELDS:
                    out[f"{coord}.successful.{f}"] = torch.stack([getattr(e, f) for e in encs])
                out[f"{coord}.successful.n_components"] = torch.tensor([e.n_components for e in encs],
                                                                       device=encs[0].mean.device)
            fe = self.failed[coord]
            if fe is not None:
                for f in ENCODING_FIELDS:
                    out[f"{coord}.failed.{f}"] = getattr(fe, f)
                out[f"{coord}.failed.n_components"] = torch.tensor(fe.n_components, device=fe.mean.device)
        return out

    @classmethod
    def from_tensors(cls, get: Callable[[str], Tensor], coordinates: tuple[str, ...], members: list[tuple[int, ...]],
                     n_failed: int) -> Encodings:
        """Inverse of :meth:`to_tensors`: ``get(key)`` reads a tensor (``KeyError`` when absent).

        ``members``: the demos of every successful mode (empty without successful demos);
        ``n_failed``: the number of failed demos. Raises :class:`InputError` naming a missing key.
        """
        succ: dict[str, tuple[Encoding, ...]] = {}
        fail: dict[str, Encoding | None] = {}
        for coord in coordinates:
            try:
                succ[coord] = ()
                if members:
                    mean, cov, prec, ks = (get(f"{coord}.successful.{f}") for f in (*ENCODING_FIELDS, "n_components"))
                    succ[coord] = tuple(Encoding(mean[c], cov[c], prec[c], members[c], int(ks[c]))
                                        for c in range(mean.shape[0]))
                fail[coord] = None
                if n_failed:
                    mean, cov, prec, ks = (get(f"{coord}.failed.{f}") for f in (*ENCODING_FIELDS, "n_components"))
                    fail[coord] = Encoding(mean, cov, prec, tuple(range(n_failed)), int(ks))
            except KeyError as e:
                raise InputError(f"fitted state lacks {e.args[0]!r} (coordinates={coordinates})") from None
        return cls(succ, fail)


def encode_sets(sets: list[Tensor], members: list[tuple[int, ...]], t: Tensor, config: TLFSDConfig) -> list[Encoding]:
    """Fit one GMM per set (all sets and all candidate K in one batched EM) and run GMR.

    Parameters
    ----------
    sets : list of Tensor
        ``(M_i, T, n)`` demonstrations (in one coordinate each).
    members : list of tuple of int
        The demo indices every set encodes (recorded in the result).
    t : Tensor
        ``(T,)`` phases.
    config : TLFSDConfig
        ``n_components``, ``k_range``, ``reg_covar`` and ``covariance`` are used.

    Returns
    -------
    list of Encoding
        One per set, symmetrised covariance and precision.
    """
    params = fit_trajectory_gmm(sets, t, n_components=config.n_components, k_range=config.k_range,
                                reg_covar=config.reg_covar, points_per_demo=POINTS_PER_DEMO,
                                max_demos=MAX_DEMOS)
    mean, cov = gmr(params, t, in_dims=1, covariance=config.covariance)
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    prec = torch.linalg.inv(cov)
    prec = 0.5 * (prec + prec.transpose(-1, -2))
    ks = params.n_components()
    return [Encoding(mean[i], cov[i], prec[i], members[i], int(ks[i])) for i in range(len(sets))]


def encode_demos(S: Tensor, F: Tensor, t: Tensor, config: TLFSDConfig,
                 groups: list[tuple[int, ...]] | None = None) -> Encodings:
    """Encode the successful modes and the failed set in every encoded coordinate (one batched EM).

    ``S (M, T, n)`` and ``F (N, T, n)`` resampled demos (either may be empty, not both), ``t (T,)``.
    ``groups``: the demos of every mode (mode 0 the whole set); by default
    :func:`~tlfsd_torch.tlfsd.modes.mode_groups` under ``config.mode_selection``.
    """
    if groups is None:
        groups = mode_groups(S, F, config.mode_selection)
    sets = [S[list(g)] for g in groups] + ([F] if F.shape[0] else [])
    members = groups + ([tuple(range(F.shape[0]))] if F.shape[0] else [])
    coords = config.encoded_coordinates
    T = t.shape[0]
    stencils = [coordinate_stencil(c, T, dtype=t.dtype, device=t.device) for c in coords]
    encs = encode_sets([stencil_apply(st, x) for st in stencils for x in sets], members * len(coords), t, config)
    succ: dict[str, tuple[Encoding, ...]] = {}
    fail: dict[str, Encoding | None] = {}
    for i, c in enumerate(coords):
        block = encs[i * len(sets): (i + 1) * len(sets)]
        succ[c] = tuple(block[: len(groups)])
        fail[c] = block[len(groups)] if F.shape[0] else None
    return Encodings(succ, fail)
