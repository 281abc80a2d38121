"""The TLFSD cost as a block-banded quadratic form.

With ``X`` the ``(T, n)`` trajectory, every term of the cost is a quadratic in ``X``::

    J(X) = sum_C alpha_C sum_t (M_C X - m_s^C)_t^T P_s^C(t) (M_C X - m_s^C)_t          successful
         - eta sum_C alpha_C sum_t w_t (M_C X - m_f^C)_t^T P_f^C(t) (M_C X - m_f^C)_t  failed
         + (lambda / 2) sum_t |x_t - x_{t-1}|^2                                         elastic
         + sum_i (1 / (2 rho)) |x_{t_i} - c_i|^2                                        penalty constraints

``M_C`` is the identity (Cartesian), the tangent operator ``G`` or the Laplacian ``L``. We write
``J(X) = X^T Q X - 2 q^T X + const``; the minimiser (where ``Q`` is positive definite) solves
``Q X = q``. ``Q`` is block-banded with ``n x n`` blocks, stored in the lower-band layout of
:mod:`tlfsd_torch.quadratic.solver`: ``Qb[t, j] = Q[block t, block t - j]``.

Operators are *stencils*: row ``r`` of ``M X`` is ``sum_o c[r, o] x_{r + offsets[o]}``. Assembling
from stencils keeps every coordinate system in one code path and the band structure explicit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "Stencil",
    "identity_stencil",
    "tangent_stencil",
    "laplacian_stencil",
    "stencil_apply",
    "quadratic_band",
    "elastic_band",
    "quadratic_value",
]


@dataclass(frozen=True)
class Stencil:
    """A banded linear operator on trajectories.

    Attributes
    ----------
    offsets : tuple[int, ...]
        Column offsets relative to the row, e.g. ``(0, 1)`` for a forward difference.
    coeffs : Tensor
        ``(T, len(offsets))``; ``coeffs[r, o]`` multiplies ``x_{r + offsets[o]}``. Entries whose
        column falls outside ``[0, T)`` must be zero.
    """

    offsets: tuple[int, ...]
    coeffs: Tensor

    @property
    def bandwidth(self) -> int:
        return max(self.offsets) - min(self.offsets)

    def dense(self) -> Tensor:
        """The ``(T, T)`` matrix (for tests and small problems)."""
        T = self.coeffs.shape[0]
        M = self.coeffs.new_zeros(T, T)
        r = torch.arange(T, device=self.coeffs.device)
        for o, off in enumerate(self.offsets):
            c = r + off
            ok = (c >= 0) & (c < T)
            M[r[ok], c[ok]] += self.coeffs[ok, o]
        return M


def identity_stencil(T: int, *, dtype=torch.float64, device=None) -> Stencil:
    """``I``: Cartesian coordinates."""
    return Stencil((0,), torch.ones(T, 1, dtype=dtype, device=device))


def tangent_stencil(T: int, *, last: str = "paper", dtype=torch.float64, device=None) -> Stencil:
    """The tangent operator ``G``: forward differences ``x_{t+1} - x_t``.

    ``last="paper"``: the paper's last row ``-x_{T-1}`` (invertible ``G``, but that row is a
    position, so a cost on it is not translation-invariant). ``last="backward"``: the last row
    repeats the backward difference ``x_{T-1} - x_{T-2}`` (translation-invariant; what the model's
    tangent coordinate uses).
    """
    if last == "paper":
        c = torch.zeros(T, 2, dtype=dtype, device=device)
        c[:, 0] = -1.0
        c[: T - 1, 1] = 1.0
        return Stencil((0, 1), c)
    if last == "backward":
        c = torch.zeros(T, 3, dtype=dtype, device=device)
        c[: T - 1, 1] = -1.0
        c[: T - 1, 2] = 1.0
        c[T - 1, 0], c[T - 1, 1] = -1.0, 1.0
        return Stencil((-1, 0, 1), c)
    raise ValueError(f"last must be 'paper' or 'backward', got {last!r}")


def laplacian_stencil(T: int, *, halved: bool = True, dtype=torch.float64, device=None) -> Stencil:
    """The paper's Laplacian ``L``: ``(1/2)[2 -2 0 ...; -1 2 -1 ...; ...; 0 ... -2 2]``.

    ``halved=False`` gives the un-halved version used by the CRV metric.
    """
    c = torch.zeros(T, 3, dtype=dtype, device=device)
    c[1:-1] = torch.tensor([-1.0, 2.0, -1.0], dtype=dtype, device=device)
    c[0] = torch.tensor([0.0, 2.0, -2.0], dtype=dtype, device=device)
    c[-1] = torch.tensor([-2.0, 2.0, 0.0], dtype=dtype, device=device)
    if halved:
        c = c / 2
    return Stencil((-1, 0, 1), c)


def stencil_apply(st: Stencil, X: Tensor) -> Tensor:
    """``M X`` for ``X (..., T, n)``; returns ``(..., T, n)``."""
    T = X.shape[-2]
    out = torch.zeros_like(X)
    r = torch.arange(T, device=X.device)
    for o, off in enumerate(st.offsets):
        c = r + off
        ok = (c >= 0) & (c < T)
        out[..., r[ok], :] = out[..., r[ok], :] + st.coeffs[ok, o, None].to(X.dtype) * X[..., c[ok], :]
    return out


def quadratic_band(st: Stencil, P: Tensor, m: Tensor, weight: Tensor | None = None, *, p: int) -> tuple[Tensor, Tensor]:
    """Band and right-hand side of ``sum_r w_r (M X - m)_r^T P_r (M X - m)_r``.

    Parameters
    ----------
    st : Stencil
        The operator ``M`` (``T`` rows).
    P : Tensor
        ``(..., T, n, n)`` symmetric weights (precisions).
    m : Tensor
        ``(..., T, n)`` targets in the operator's coordinates.
    weight : Tensor, optional
        ``(..., T)`` per-row weights ``w_r``.
    p : int
        Block bandwidth of the output layout (at least ``st.bandwidth``).

    Returns
    -------
    Qb : Tensor
        ``(..., T, p + 1, n, n)`` lower band of ``Q`` (``J = X^T Q X - 2 q^T X + const``).
    q : Tensor
        ``(..., T, n)``.
    """
    T, n = P.shape[-3], P.shape[-1]
    if weight is not None:
        P = P * weight[..., None, None]
    Pm = (P @ m.unsqueeze(-1)).squeeze(-1)
    batch = P.shape[:-3]
    Qb = P.new_zeros(*batch, T, p + 1, n, n)
    q = P.new_zeros(*batch, T, n)
    r = torch.arange(T, device=P.device)
    offs = st.offsets
    for a, oa in enumerate(offs):
        ca = st.coeffs[:, a].to(P.dtype)
        cols_a = r + oa
        ok_a = (cols_a >= 0) & (cols_a < T)
        q[..., cols_a[ok_a], :] += ca[ok_a, None] * Pm[..., r[ok_a], :]
        for b, ob in enumerate(offs):
            if ob > oa:  # lower band only: row block (r+oa) >= column block (r+ob)
                continue
            cb = st.coeffs[:, b].to(P.dtype)
            cols_b = r + ob
            ok = ok_a & (cols_b >= 0) & (cols_b < T)
            j = oa - ob
            prod = ca[ok] * cb[ok]
            if j > p:
                # a stencil with wider offsets than its non-zero pattern (e.g. the backward last row)
                if bool((prod != 0).any()):
                    raise ValueError(f"stencil couples blocks {j} apart; the layout has bandwidth p={p}")
                continue
            Qb[..., cols_a[ok], j, :, :] += prod[:, None, None] * P[..., r[ok], :, :]
    return Qb, q


def elastic_band(T: int, n: int, lam: Tensor | float, *, p: int, dtype=torch.float64, device=None) -> Tensor:
    """Lower band of ``(lambda / 2) sum_t |x_t - x_{t-1}|^2`` as ``X^T Q X``.

    ``lam`` may be a tensor with batch shape ``(...)``; the output is ``(..., T, p + 1, n, n)``.
    """
    lam = torch.as_tensor(lam, dtype=dtype, device=device)
    deg = torch.full((T,), 2.0, dtype=dtype, device=device)
    deg[0] = deg[-1] = 1.0
    if T == 1:
        deg[0] = 0.0
    eye = torch.eye(n, dtype=dtype, device=device)
    Qb = torch.zeros(*lam.shape, T, p + 1, n, n, dtype=dtype, device=device)
    half = (lam / 2)[..., None, None, None]
    Qb[..., :, 0, :, :] = half * deg[:, None, None] * eye
    if p >= 1 and T > 1:
        Qb[..., 1:, 1, :, :] = -half * eye
    return Qb


def quadratic_value(st: Stencil, P: Tensor, m: Tensor, X: Tensor, weight: Tensor | None = None) -> Tensor:
    """``sum_r w_r (M X - m)_r^T P_r (M X - m)_r`` evaluated directly; ``X (..., T, n)`` -> ``(...)``."""
    e = stencil_apply(st, X) - m
    v = torch.einsum("...ti,...tij,...tj->...t", e, P, e)
    if weight is not None:
        v = v * weight
    return v.sum(-1)
