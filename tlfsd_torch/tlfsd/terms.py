"""The terms of the TLFSD cost as bands: successful + elastic ``A, a``, weighted failed ``F, f``.

For every candidate ``c`` (a successful mode, or with no successful set a problem's reference
line) the Hessian at failure weight ``eta`` is ``A_c - eta F_c`` and the right-hand side
``a_c - eta f_c`` (see :mod:`tlfsd_torch.objective` for the band layout). With several
coordinates the terms are summed with weights ``alpha_k / sum(alpha)``; the elastic weight is

    ``lambda = smoothness (T - 1)^2 alpha_cartesian / (s2 sum(alpha))``

with ``s2`` the mean per-coordinate GMR variance of the mode (of the failed set without
successful demos), so that ``smoothness`` is scale-free. The failed term is weighted per point by
the paper's local dissimilarity ``w_t = |m_s - m_f| / max_t |m_s - m_f|``, measured in each
coordinate. Overrides of ``alpha`` and ``smoothness`` may be tensors that require grad; the bands
are then differentiable in them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..objective import elastic_band, quadratic_band, stencil_apply

if TYPE_CHECKING:
    from .problem import Problem

__all__ = ["Terms", "coordinate_weight", "weight_sum", "elastic_weight", "failed_weight", "failed_weights",
           "build_terms", "penalty_reference"]


@dataclass(frozen=True)
class Terms:
    """Bands of every candidate.

    Attributes
    ----------
    A : Tensor
        ``(C, T, p+1, n, n)`` successful + elastic band (precision units).
    a : Tensor
        ``(C, T, n)`` its right-hand side.
    F : Tensor
        ``(C, T, p+1, n, n)`` weighted failed band.
    f : Tensor
        ``(C, T, n)``.
    lams : tuple of float
        The elastic weight ``lambda`` of every candidate (detached).
    w : Tensor
        ``(C, T)`` the Cartesian failed weights ``w_t`` (zeros without failed demos).
    """

    A: Tensor
    a: Tensor
    F: Tensor
    f: Tensor
    lams: tuple[float, ...]
    w: Tensor


def coordinate_weight(config: TLFSDConfig, coordinate: str, alpha: Any = None) -> Any:
    """Weight of a coordinate's term (``alpha`` overrides the config's, e.g. a tensor that requires grad)."""
    a = config.weights if alpha is None else alpha
    return a[config.coordinates.index(coordinate)] if coordinate in config.coordinates else 0.0


def weight_sum(config: TLFSDConfig, alpha: Any = None) -> Any:
    """Normalisation of the weights (their sum; a tensor for a tensor ``alpha``)."""
    a = config.weights if alpha is None else alpha
    if isinstance(a, Tensor):
        return a.sum()
    return float(sum(a))


def elastic_weight(problem: Problem, c: int, alpha: Any = None, smoothness: Any = None) -> Any:
    """The elastic weight ``lambda`` of mode ``c`` (module docstring); a float, or a tensor where
    ``alpha``/``smoothness`` are tensors (for gradients). ``config.lam`` overrides it."""
    cfg = problem.config
    if cfg.lam is not None:
        return float(cfg.lam)
    ref = problem.modes[c] if problem.modes else problem.failed
    s2 = float(torch.diagonal(ref.cov, dim1=-2, dim2=-1).mean())
    sm = cfg.smoothness if smoothness is None else smoothness
    lam = sm * (problem.T - 1) ** 2 / s2
    # only ratios of the weights matter: the elastic term scales with the Cartesian one
    return lam * coordinate_weight(cfg, "cartesian", alpha) / weight_sum(cfg, alpha)


def failed_weight(problem: Problem, c: int | None, ref_line: Tensor | None = None,
                  coordinate: str = "cartesian") -> Tensor:
    """The local dissimilarity ``w_t`` of mode ``c`` (or of ``ref_line (R, T, n)`` when ``c`` is
    None) in ``coordinate``: ``(T,)`` or ``(R, T)``, in ``[0, 1]``."""
    enc = problem.state.encodings
    mf = enc.failed[coordinate].mean
    if c is not None:
        ms = enc.successful[coordinate][c].mean
    else:
        ms = stencil_apply(problem.stencil(coordinate), ref_line)
    d = torch.linalg.vector_norm(ms - mf, dim=-1)
    return d / d.amax(-1, keepdim=True).clamp_min(torch.finfo(d.dtype).tiny)


def failed_weights(problem: Problem, C: int, ref_line: Tensor | None, coordinate: str) -> Tensor:
    """``w_t`` of every candidate, ``(C, T)``: per mode, or per reference line (failed only)."""
    if problem.modes:
        return torch.stack([failed_weight(problem, c, coordinate=coordinate) for c in range(C)])
    return failed_weight(problem, None, ref_line, coordinate=coordinate)


def _data_bands(problem: Problem, C: int, ref_line: Tensor | None, alpha: Any) -> tuple[Tensor, ...]:
    """The weighted successful and failed bands summed over coordinates, and each coordinate's ``w_t``."""
    T, n, p = problem.T, problem.n, problem.config.bandwidth
    cfg, enc = problem.config, problem.state.encodings
    norm = weight_sum(cfg, alpha)
    A = torch.zeros(C, T, p + 1, n, n, dtype=problem.dtype, device=problem.device)
    a = torch.zeros(C, T, n, dtype=problem.dtype, device=problem.device)
    F = torch.zeros_like(A)
    f = torch.zeros_like(a)
    ws: dict[str, Tensor] = {}
    for coord in cfg.coordinates:
        wk = coordinate_weight(cfg, coord, alpha) / norm
        if not isinstance(wk, Tensor) and wk == 0:
            continue
        st = problem.stencil(coord)
        if problem.modes:
            encs = enc.successful[coord]
            Ak, ak = quadratic_band(st, torch.stack([e.precision for e in encs]),
                                    torch.stack([e.mean for e in encs]), p=p)
            A, a = A + wk * Ak, a + wk * ak
        fe = enc.failed[coord]
        if fe is not None:
            ws[coord] = wt = failed_weights(problem, C, ref_line, coord)
            Fk, fk = quadratic_band(st, fe.precision.expand(C, T, n, n), fe.mean.expand(C, T, n), wt, p=p)
            F, f = F + wk * Fk, f + wk * fk
    return A, a, F, f, ws


def build_terms(problem: Problem, ref_line: Tensor | None = None, *, alpha: Any = None,
                smoothness: Any = None) -> Terms:
    """Bands of every candidate (:class:`Terms`).

    Parameters
    ----------
    problem : Problem
    ref_line : Tensor, optional
        ``(R, T, n)`` reference lines; required without successful demos (then ``C = R``).
    alpha, smoothness : float, sequence or Tensor, optional
        Override the config's (tensors allowed: the bands are then differentiable in them).
    """
    T, n, p = problem.T, problem.n, problem.config.bandwidth
    dt, dev = problem.dtype, problem.device
    C = len(problem.modes) if problem.modes else ref_line.shape[0]
    A, a, F, f, ws = _data_bands(problem, C, ref_line, alpha)
    if problem.modes:
        lams = [elastic_weight(problem, c, alpha, smoothness) for c in range(C)]
    else:
        lams = [elastic_weight(problem, 0, alpha, smoothness)] * C
    lam_t = torch.stack([torch.as_tensor(x, dtype=dt, device=dev) for x in lams])
    A = A + elastic_band(T, n, lam_t, p=p, dtype=dt, device=dev)
    if problem.failed is not None:
        w = ws["cartesian"] if "cartesian" in ws else failed_weights(problem, C, ref_line, "cartesian")
    else:
        w = torch.zeros(C, T, dtype=dt, device=dev)
    lam_f = tuple(float(x.detach()) if isinstance(x, Tensor) else float(x) for x in lams)
    return Terms(A, a, F, f, lam_f, w)


def penalty_reference(problem: Problem, terms: Terms | None = None) -> float:
    """The largest eigenvalue of a diagonal block of the model's own successful + elastic Hessian.

    The penalty weight is ``penalty`` times this (relative to the stiffest block, so that it does
    not depend on units). ``terms``: bands built with the config's own ``alpha`` and
    ``smoothness`` (reused instead of building them again).
    """
    if terms is None:
        ref = None if problem.modes else torch.zeros(1, problem.T, problem.n, dtype=problem.dtype,
                                                     device=problem.device)
        terms = build_terms(problem, ref)
    return float(torch.linalg.eigvalsh(terms.A[0, :, 0].detach()).amax())
