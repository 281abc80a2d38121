"""The terms of the TLFSD cost as bands: successful + elastic ``A, a``, weighted failed ``F, f``.

For every candidate ``c`` (a successful mode, or with no successful set a problem's reference
line) the Hessian at failure weight ``eta`` is ``A_c - eta F_c`` and the right-hand side
``a_c - eta f_c`` (see :mod:`tlfsd_torch.quadratic.objective` for the band layout). With several
coordinates the terms are summed with weights ``alpha_k / sum(alpha)``; the elastic weight is

    ``lambda = smoothness (T - 1)^2 alpha_cartesian / (s2 sum(alpha))``

with ``s2`` the mean per-coordinate GMR variance of the mode (of the failed set without
successful demos), so that ``smoothness`` is scale-free. The failed term is weighted per point by
the paper's local dissimilarity ``w_t = |m_s - m_f| / max_t |m_s - m_f|``, measured in each
coordinate. Overrides of ``alpha`` and ``smoothness`` may be tensors that require grad; the bands
are then differentiable in them.

Default weights (``alpha=None``, several coordinates with the Cartesian one): each coordinate's
term ``r_k(X) = sum_t (M_k X - m_k)^T P_k (M_k X - m_k)`` is an expert on the whole trajectory,
and the weights are the maximum-likelihood temperatures of their product: ``alpha`` maximises the
likelihood of the demonstrations (of mode 0, or the failed set without successful demos) under

    ``p_alpha(X) = exp(-sum_k alpha_k r_k(X)) / Z(alpha)``,

i.e. the model's own expected residual in every coordinate equals the demonstrated one,
``E_alpha[r_k] = mean_i r_k(X_i)`` (:func:`default_alpha`). Equal weights ignore that the
per-point experts overlap: each one alone is calibrated point by point, but their product is far
too sure of whatever they share, and the Cartesian expert, blind to correlations in time, pins
low-frequency deviations (where demonstrations differ by a shift, not by shape) much harder than
the demonstrations warrant. The maximum-likelihood weights move the weight to the coordinates
that explain the demonstrated variation (on the paper's mouse data most of it goes to the
Laplacian, as with the paper's hand-set ``(0.001, 0.009, 0.99)``). ``-log p_alpha`` is convex in
``alpha`` (an exponential family with statistics ``-r_k``), its value is unchanged up to a
constant by a change of units, a rotation or a translation of the data, and it needs only banded
factorisations (``log Z`` is a Gaussian log-determinant). A given ``alpha`` is used as is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..config import TLFSDConfig
from ..quadratic.objective import elastic_band, quadratic_band, quadratic_value, stencil_apply
from ..quadratic.solver import banded_cholesky
from .problem import Problem
from .smoothing import FALLBACK, choose_smoothness

__all__ = ["Terms", "coordinate_weight", "weight_sum", "elastic_weight", "failed_weight", "failed_weights",
           "build_terms", "mode_smoothness", "penalty_reference", "default_alpha", "weights_in_force",
           "alpha_likelihood", "ml_temperatures"]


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


def _likelihood_pieces(problem: Problem) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Every coordinate's residual about the reference set's Cartesian mean ``mu``, as bands.

    ``r_k(mu + D) = D^T H_k D - 2 b_k^T D + c_k``; returns ``H (K, T, p+1, n, n)``, ``b (K, T, n)``,
    ``rbar - c (K,)`` (``rbar_k``: the mean residual of the reference set's demos) and ``rbar (K,)``.
    Centring on ``mu`` keeps ``c_k`` small (no cancellation in absolute coordinates).
    """
    enc, p = problem.state.encodings, problem.config.bandwidth
    if problem.modes:
        ref, demos = enc.modes[0], problem.state.successful

        def get(coord: str) -> Any:
            return enc.successful[coord][0]
    else:
        ref, demos = problem.failed, problem.state.failed

        def get(coord: str) -> Any:
            return enc.failed[coord]
    D = demos[list(ref.members)] - ref.mean
    Hs, bs, lin, rbar = [], [], [], []
    for coord in problem.config.coordinates:
        e, st = get(coord), problem.stencil(coord)
        nu = e.mean - stencil_apply(st, ref.mean)
        Hk, bk = quadratic_band(st, e.precision, nu, p=p)
        r = quadratic_value(st, e.precision, nu, D).mean()
        Hs.append(Hk)
        bs.append(bk)
        lin.append(r - torch.einsum("ti,tij,tj->", nu, e.precision, nu))
        rbar.append(r)
    return torch.stack(Hs), torch.stack(bs), torch.stack(lin), torch.stack(rbar)


def _nll(alpha: Tensor, H: Tensor, b: Tensor, lin: Tensor) -> Tensor:
    """``-log p_alpha`` of the demos (mean per demo, up to a constant) from :func:`_likelihood_pieces`."""
    Q = torch.einsum("k,k...->...", alpha, H)
    q = torch.einsum("k,k...->...", alpha, b)
    fac = banded_cholesky(Q)
    return alpha @ lin - 0.5 * fac.logdet() + (q * fac.solve(q)).sum()


def alpha_likelihood(problem: Problem, alpha: Any) -> Tensor:
    """``-log p_alpha`` of the demonstrations (module docstring), mean per demo, up to a constant.

    ``alpha``: positive temperatures, one per coordinate of the config (a tensor that may require
    grad). Defined for the coordinates with the Cartesian one (else ``Z`` is infinite); convex in
    ``alpha``; its minimiser is :func:`ml_temperatures`.
    """
    H, b, lin, _ = _likelihood_pieces(problem)
    return _nll(torch.as_tensor(alpha, dtype=H.dtype, device=H.device), H, b, lin)


def _newton_step(f: Any, u: Tensor) -> tuple[Tensor, Tensor, float]:
    """Value, saddle-free Newton step and Newton decrement of ``f`` at ``u`` (exact Hessian, by autograd)."""
    u = u.detach().requires_grad_(True)
    v = f(u)
    (g,) = torch.autograd.grad(v, u, create_graph=True)
    Hs = torch.stack([torch.autograd.grad(g[k], u, retain_graph=True)[0] for k in range(u.numel())])
    g, Hs = g.detach(), Hs.detach()
    w, V = torch.linalg.eigh((Hs + Hs.mT) / 2)
    w = w.abs().clamp_min(1e-12 * float(w.abs().max()) + torch.finfo(w.dtype).tiny)
    step = -(V @ ((V.mT @ g) / w))
    return v.detach(), step, float(-(g @ step))


def ml_temperatures(problem: Problem, *, max_iter: int = 60, tol: float = 1e-10) -> Tensor:
    """The maximum-likelihood temperatures ``alpha (K,)`` of the coordinate experts (module docstring).

    Damped saddle-free Newton on ``u = log alpha`` (exact gradient and Hessian through the banded
    factorisation, Armijo backtracking), stopped after the first full step whose Newton decrement
    is below ``tol`` (nats per demo). A temperature whose optimum is 0 tends to 0 (``~ tol``).
    """
    with torch.inference_mode(False), torch.enable_grad():
        H, b, lin, rbar = (x.detach().clone() for x in _likelihood_pieces(problem))
        K, d = H.shape[0], H.shape[1] * H.shape[-1]

        def f(u: Tensor) -> Tensor:
            return _nll(u.exp(), H, b, lin)
        # start: every expert alone calibrated to its residual, shared by K
        u = torch.log(d / (2 * K * rbar.clamp_min(torch.finfo(H.dtype).tiny)))
        for _ in range(max_iter):
            v, step, dec = _newton_step(f, u)
            if not math.isfinite(dec):
                break
            t = 1.0
            if dec >= tol:
                while t > 1e-10 and not bool(f(u + t * step).detach() <= v - 0.25 * t * dec):
                    t /= 2
            u = u + t * step
            if dec < tol:
                break
        return u.detach().exp()


def default_alpha(problem: Problem) -> tuple[float, ...]:
    """The weights used when ``config.alpha`` is None, normalised to sum 1.

    :func:`ml_temperatures` with several coordinates including the Cartesian one (computed once
    per fitted state); equal weights otherwise (one coordinate, or no Cartesian term, where the
    likelihood is not normalisable), or where that fit fails (non-finite).
    """
    coords = problem.config.coordinates
    equal = (1.0 / len(coords),) * len(coords)
    if len(coords) == 1 or "cartesian" not in coords:
        return equal

    def fit() -> tuple[float, ...]:
        a = ml_temperatures(problem)
        ok = bool(torch.isfinite(a).all()) and float(a.sum()) > 0
        return tuple(float(x) for x in a / a.sum()) if ok else equal

    # they depend on the encodings only: kept across changes of the solve-time settings
    return problem.cached(("default_alpha", coords), fit, per_config=False)


def weights_in_force(problem: Problem, alpha: Any = None) -> Any:
    """The coordinate weights a reproduction uses: ``alpha`` (an override), else the config's
    ``alpha``, else :func:`default_alpha`."""
    if alpha is not None:
        return alpha
    if problem.config.alpha is not None:
        return problem.config.alpha
    return default_alpha(problem)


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
    if isinstance(sm, str):  # "auto": chosen from the data, per mode (tlfsd_torch.tlfsd.smoothing)
        sm = mode_smoothness(problem)[c] if problem.modes else FALLBACK
    lam = sm * (problem.T - 1) ** 2 / s2
    alpha = weights_in_force(problem, alpha)
    # only ratios of the weights matter: the elastic term scales with the Cartesian one
    return lam * coordinate_weight(cfg, "cartesian", alpha) / weight_sum(cfg, alpha)


def mode_smoothness(problem: Problem) -> tuple[float, ...]:
    """The smoothness every successful mode uses: the configured number, or with ``"auto"`` the
    data's choice (:mod:`~tlfsd_torch.tlfsd.smoothing`, kept in the memo; under the configured
    ``alpha``, also where a call passes ``alpha`` as a tensor)."""
    C, sm = len(problem.modes), problem.config.smoothness
    if not isinstance(sm, str):
        return (float(sm),) * C

    def build() -> tuple[float, ...]:
        A, a = _data_bands(problem, C, None, None)[:2]
        return choose_smoothness(problem, A, a, lambda c, s: float(elastic_weight(problem, c, smoothness=s)))

    return problem.cached(("mode_smoothness",), build)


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
    alpha = weights_in_force(problem, alpha)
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


def penalty_reference(problem: Problem, terms: Terms | None = None) -> Tensor:
    """The largest eigenvalue of a diagonal block of the model's own successful + elastic Hessian, ``()``.

    The penalty weight is ``penalty`` times this (relative to the stiffest block, so that it does
    not depend on units). ``terms``: bands built under the problem's settings (reused instead of
    building them again; bands that carry a graph give a reference that carries it too).
    """
    if terms is None:
        ref = None if problem.modes else torch.zeros(1, problem.T, problem.n, dtype=problem.dtype,
                                                     device=problem.device)
        terms = build_terms(problem, ref)
    return torch.linalg.eigvalsh(terms.A[0, :, 0]).amax()
