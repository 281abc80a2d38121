"""The clearance problem's fast path: a primal-dual active-set Newton method on the contacts.

For problems with one repeller and no linear rows (the default Cartesian model with successful
demos: the failed mean, no floor, no bound; :mod:`~tlfsd_torch.clearance.hazard`) the solution of

    ``min_x J(x) = (x - x0)^T H (x - x0)  s.t.  |x_t - m_t| >= r_t  (t on rows.mask)``

touches the balls at a few times only, the *contacts* (1 to 3 of 100 on the rescue tasks): the
elastic term pulls the path taut between them. With the contact set ``A`` fixed, the KKT
conditions reduce to a small system in the contact points ``z (|A|, n)`` and their multipliers
``mu (|A|,)``, because ``x = x0 + H^{-1} F / 2`` with the force ``F_t = mu_t u_t(z_t)`` at the
contacts (``u`` the unit normal away from the repeller):

    ``z - x0_A - S (mu u(z)) / 2 = 0,   |z_t - m_t| - r_t = 0``,   ``S = (H^{-1})_{AA}``,

solved by Newton's method (a dense solve in ``|A| (n + 1)`` unknowns per step,
:func:`~tlfsd_torch.clearance.kkt.kkt_matrix`). The contact set starts at the deepest violation
of every run of violated times of ``x0`` and changes by primal-dual active-set rules: where a
multiplier is negative the most negative contact leaves; otherwise the deepest point of every run
of violated times joins. It stops where every row holds and every multiplier is non-negative.

The answer is certified exactly as the general solver's is
(:func:`~tlfsd_torch.clearance.kkt.certificate`: KKT residuals and the second-order sufficient
condition: a strict local minimiser). Problems it does not certify (a Newton solve that fails, a
contact set that keeps changing) are for the general solver,
:func:`~tlfsd_torch.clearance.active_set.solve_clearance_qp`, which keeps feasible iterates and
globalised steps; :func:`solve_contacts` leaves them flagged (``converged`` or ``second_order``
False) for the caller to hand over.

Why a second solver: the general one pays for a working set of every pushed-out row and a line
search per step; on the common case this one takes several times fewer tensor operations, which
is what one reproduction costs on a CPU.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InputError
from .inverse import Inverse
from .kkt import h_scale, second_order_test, stationarity
from .rows import ClearanceRows, ClearanceSolution, row_norm, take, working_set

__all__ = ["solve_contacts", "applies"]


def applies(rows: ClearanceRows) -> bool:
    """Whether :func:`solve_contacts` handles these rows: one repeller, no linear rows."""
    return rows.m.shape[1] == 1 and rows.lin_a.shape[1] == 0


def _deepest(c: Tensor, viol: Tensor) -> Tensor:
    """``(R, T)`` bool: the deepest point of every run of violated times (local minima of ``c`` on ``viol``;
    the last of a flat minimum)."""
    v = torch.where(viol, c, torch.full_like(c, torch.inf))
    pad = torch.nn.functional.pad(v, (1, 1), value=torch.inf)
    return viol & (v <= pad[:, :-2]) & (v < pad[:, 2:])


def _distance(x: Tensor, m: Tensor) -> tuple[Tensor, Tensor]:
    """``(x - m, |x - m|)``."""
    d = x - m
    return d, row_norm(d)


def _newton(z: Tensor, mu: Tensor, x0: Tensor, m: Tensor, r: Tensor, S: Tensor, valid: Tensor, L: Tensor,
            tol: float, steps: int) -> tuple[Tensor, Tensor, Tensor]:
    """Newton's method on the contact system (module docstring) at ``w`` contacts per problem.

    ``z, x0, m (R, w, n)``, ``mu, r (R, w)``, ``S (R, w, n, w, n)``, ``valid (R, w)``, ``L (R,)``.
    The Jacobian is :func:`~tlfsd_torch.clearance.kkt.kkt_matrix`'s, assembled here from flat
    block-diagonal factors (fewer tensor operations: this loop is what one reproduction costs).
    Steps are shortened so that no contact point moves more than half its distance to the repeller.
    Returns ``(z, mu, ok)``, ``ok (R,)``: the residual fell below ``tol`` (relative to ``L``).
    """
    R, w, n = z.shape
    wn = w * n
    vf = valid.to(z.dtype)
    Sf = (S * (vf[:, :, None, None, None] * vf[:, None, None, :, None])).reshape(R, wn, wn)
    blk = torch.eye(w, dtype=z.dtype, device=z.device)[None, :, None, :]  # places block i at (i, i)
    eye = torch.eye(n, dtype=z.dtype, device=z.device)
    eye_wn = torch.eye(wn, dtype=z.dtype, device=z.device)
    corner = torch.diag_embed(1.0 - vf)
    vn = vf.repeat_interleave(n, 1)[..., None]
    tolL = tol * L
    ok = torch.zeros(R, dtype=torch.bool, device=z.device)
    for _ in range(steps):
        d = z - m
        dist = torch.linalg.vector_norm(d, dim=-1).clamp_min(1e-300)
        u = d * (vf / dist)[..., None]
        Ub = (u[..., None] * blk).reshape(R, wn, w)  # block-diagonal normals
        SU = Sf @ Ub
        e1 = (z - x0).reshape(R, wn, 1) * vn - 0.5 * SU @ mu[..., None]
        e = torch.cat([e1[..., 0], (dist - r) * vf], -1)
        ok = e.abs().amax(-1) <= tolL
        if bool(ok.all()):
            break
        C = (mu / dist * vf)[..., None, None] * (eye - u[..., :, None] * u[..., None, :])
        Cb = (C[:, :, :, None, :] * blk[..., None]).reshape(R, wn, wn)
        K = torch.cat([torch.cat([eye_wn - 0.5 * Sf @ Cb, -0.5 * SU], -1), torch.cat([Ub.mT, corner], -1)], -2)
        # converged problems stay put (a batch gives each problem what it gets alone); a singular K gives
        # non-finite steps, caught below
        delta = torch.where(ok[:, None], 0.0, torch.linalg.solve_ex(K, -e)[0])
        dz, dmu = delta[:, :wn].reshape(R, w, n), delta[:, wn:]
        move = torch.linalg.vector_norm(dz, dim=-1)
        scale = (0.5 * dist / move).clamp(max=1.0).amin(-1, keepdim=True)  # keep clear of the repellers
        z = z + scale[..., None] * dz
        mu = mu + scale * dmu
    finite = torch.isfinite(z).flatten(1).all(-1) & torch.isfinite(mu).all(-1)
    return z, mu, ok & finite


def _check(x0: Tensor, inverse: Inverse, Hb: Tensor, rows: ClearanceRows) -> None:
    if not applies(rows):
        raise InputError(f"solve_contacts takes one repeller and no linear rows, got {rows.m.shape[1]} repellers "
                         f"and {rows.lin_a.shape[1]} linear rows: use solve_clearance_qp")
    R, T, n = x0.shape
    if tuple(rows.m.shape) != (R, 1, T, n) or (inverse.T, inverse.n) != (T, n) or inverse.batch not in (1, R):
        raise InputError(f"rows, inverse and x0 {tuple(x0.shape)} do not fit: rows.m {tuple(rows.m.shape)}, "
                         f"inverse T={inverse.T} n={inverse.n} batch {inverse.batch}")
    if Hb.ndim != 5 or Hb.shape[0] not in (1, R):
        raise InputError(f"Hb must have shape (B, {T}, p+1, {n}, {n}) with B in (1, {R}), got {tuple(Hb.shape)}")


class _Contacts:
    """The contact sets of ``R`` problems, padded: times ``idx (R, w)``, ``valid (R, w)``, points ``z (R, w, n)``
    and multipliers ``mu (R, w)``."""

    def __init__(self, idx: Tensor, valid: Tensor, z: Tensor, mu: Tensor) -> None:
        self.idx, self.valid, self.z, self.mu = idx, valid, z, mu

    def join(self, idx: Tensor, valid: Tensor, z: Tensor, mu: Tensor) -> None:
        """Append contacts; columns no problem uses are dropped."""
        keep = self.valid.any(0)
        self.idx = torch.cat([self.idx[:, keep], idx], 1)
        self.valid = torch.cat([self.valid[:, keep], valid], 1)
        self.z = torch.cat([self.z[:, keep], z], 1)
        self.mu = torch.cat([self.mu[:, keep], mu], 1)

    def leave(self, pos: Tensor, where: Tensor) -> None:
        """Contact ``pos (R,)`` leaves the problems ``where (R,)``."""
        out = torch.zeros_like(self.valid).scatter_(1, pos[:, None], True) & where[:, None]
        self.valid = self.valid & ~out
        self.mu = torch.where(out, 0.0, self.mu)

    def scatter(self, T: int) -> tuple[Tensor, Tensor]:
        """``(mu (R, T), active (R, T))``: the multipliers at their times, and where they are positive."""
        R = self.idx.shape[0]
        ar = torch.arange(R, device=self.idx.device)[:, None].expand_as(self.idx)
        mu = self.z.new_zeros(R, T).index_put((ar, self.idx), torch.where(self.valid, self.mu, 0.0), accumulate=True)
        act = torch.zeros(R, T, dtype=torch.bool, device=self.idx.device).index_put(
            (ar, self.idx), self.valid & (self.mu > 0), accumulate=True)
        return mu, act

    def mask(self, T: int) -> Tensor:
        """``(R, T)`` bool: the contact times."""
        out = torch.zeros(self.valid.shape[0], T, dtype=self.z.dtype, device=self.idx.device)
        return out.scatter_add_(1, self.idx, self.valid.to(out.dtype)) > 0


def _joining(inv: Inverse, m: Tensor, r: Tensor, d: Tensor, dist: Tensor, join: Tensor
             ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The joining times ``(R, k)``, their validity, their points moved radially onto the spheres and
    their multipliers' first guess ``2 (r - |x_t - m_t|) / (u^T S_tt u)``: what moves ``x_t`` onto the
    sphere along ``u`` if the contact were alone (``S_tt`` the inverse's diagonal block)."""
    idx, valid = working_set(join)
    dj, distj = take(d, idx), take(dist, idx).clamp_min(1e-300)
    rj = take(r, idx)
    u = dj / distj[..., None]
    R, k, n = u.shape
    Stt = torch.diagonal(inv.blocks(idx), dim1=1, dim2=3).permute(0, 3, 1, 2)  # (R, k, n, n)
    s = (u[..., None, :] @ Stt @ u[..., None])[..., 0, 0].clamp_min(1e-300)
    mu = torch.where(valid, 2.0 * (rj - distj).clamp_min(0) / s, 0.0)
    return idx, valid, take(m, idx) + u * rj[..., None], mu


def solve_contacts(x0: Tensor, inverse: Inverse, Hb: Tensor, rows: ClearanceRows, *, tol: float = 1e-9,
                   max_changes: int = 24, newton_steps: int = 12) -> ClearanceSolution:
    """Solve ``R`` one-repeller clearance problems by contact Newton (module docstring), batched.

    Parameters
    ----------
    x0 : Tensor
        ``(R, T, n)`` the unconstrained minimiser, data units.
    inverse : DenseInverse or BandedInverse
        ``H^{-1}`` (batch 1, shared, or ``R``).
    Hb : Tensor
        ``(B, T, p+1, n, n)`` the band of ``H`` (for the certificate).
    rows : ClearanceRows
        One repeller (``K = 1``) and no linear rows (:func:`applies`).
    tol : float
        On the normalised residuals (as :func:`~tlfsd_torch.clearance.active_set.solve_clearance_qp`).
    max_changes : int
        Bound on the contact-set changes.
    newton_steps : int
        Bound on the Newton steps per contact set.

    Returns
    -------
    ClearanceSolution
        ``steps`` counts the contact sets solved, ``sqp_steps`` is 0. Problems with ``converged``
        or ``second_order`` False are not certified: hand them to the general solver.
    """
    _check(x0, inverse, Hb, rows)
    with torch.no_grad():
        R, T, n = x0.shape
        pb = _Problems(x0.detach().contiguous(), inverse.detach(), Hb.detach(), rows, tol)
        d, dist = _distance(pb.x0, pb.m)
        c = dist - pb.r
        viol = pb.mask & (c < -tol * pb.L[:, None])
        ct = _Contacts(*_joining(pb.inv, pb.m, pb.r, d, dist, _deepest(c, viol)))
        x, ct, c, ok, steps = _run(pb, ct, viol.any(-1), c, max_changes, newton_steps)
        conv, res, so = _certify(pb, x, ct, c)
        conv = conv & ok
        mu_t, active = ct.scatter(T)
        return ClearanceSolution(x, mu_t[:, None], active[:, None], steps, conv, *res, so, torch.zeros_like(steps))


class _Problems:
    """The data of ``R`` one-repeller problems, detached (rows squeezed to ``(R, T, ...)``)."""

    def __init__(self, x0: Tensor, inv: Inverse, Hb: Tensor, rows: ClearanceRows, tol: float) -> None:
        self.x0, self.inv, self.Hb, self.tol = x0, inv, Hb, tol
        self.m, self.r, self.mask = rows.m[:, 0].detach(), rows.r[:, 0].detach(), rows.mask[:, 0]
        self.L = rows.length.detach()
        self.h = h_scale(Hb).expand(x0.shape[0])


def _run(pb: _Problems, ct: _Contacts, live: Tensor, c: Tensor, max_changes: int, newton_steps: int
         ) -> tuple[Tensor, _Contacts, Tensor, Tensor, Tensor]:
    """The active-set loop (module docstring) from contacts ``ct`` on the ``live`` problems (``c (R, T)``
    the rows' values at ``x0``).

    Returns ``(x, contacts, c, ok, steps)``: ``c (R, T)`` the rows' values at ``x``, ``ok (R,)`` every
    Newton solve converged and the contact set settled.
    """
    x0, inv, m, r, mask, L, tol = pb.x0, pb.inv, pb.m, pb.r, pb.mask, pb.L, pb.tol
    R, T, n = x0.shape
    x = x0
    failed = torch.zeros_like(live)
    steps = torch.zeros(R, dtype=torch.long, device=x0.device)
    for _ in range(max_changes):
        if not bool(live.any()):
            break
        idx, valid = ct.idx, ct.valid
        mA, rA = take(m, idx), take(r, idx)
        z, mu, ok = _newton(ct.z, ct.mu, take(x0, idx), mA, rA, inv.blocks(idx), valid, L, tol, newton_steps)
        ct.z, ct.mu = torch.where(live[:, None, None], z, ct.z), torch.where(live[:, None], mu, ct.mu)
        dA, distA = _distance(ct.z, mA)
        f = torch.where(valid, ct.mu / distA.clamp_min(1e-300), 0.0)[..., None] * dA
        x = torch.where(live[:, None, None], x0 + 0.5 * inv.apply_at(idx, f), x)
        failed = failed | (live & ~ok)
        live = live & ok
        steps = steps + live.long()
        d, dist = _distance(x, m)
        c = dist - r
        neg = valid & (ct.mu < -tol * (pb.h * L)[:, None])
        has_neg = neg.any(-1)
        # the most negative multiplier leaves; else the deepest point of every violated run joins
        ct.leave(torch.where(neg, ct.mu, torch.full_like(ct.mu, torch.inf)).argmin(-1), has_neg & live)
        viol = mask & ~ct.mask(T) & (c < -tol * L[:, None])
        join = _deepest(c, viol) & (~has_neg & live)[:, None]
        if bool(join.any()):
            ct.join(*_joining(inv, m, r, d, dist, join))
        live = live & (has_neg | viol.any(-1))
    return x, ct, c, ~failed & ~live, steps


def _certify(pb: _Problems, x: Tensor, ct: _Contacts, c: Tensor) -> tuple[Tensor, tuple[Tensor, ...], Tensor]:
    """The general solver's certificate (:func:`~tlfsd_torch.clearance.kkt.certificate`) on the contact
    arrays: ``(converged, (stationarity, feasibility, complementarity, dual), second_order)``; ``c (R, T)``
    the rows' values at ``x``."""
    idx, valid = ct.idx, ct.valid
    L, h = pb.L, pb.h
    dA, distA = _distance(take(x, idx), take(pb.m, idx))
    distA = distA.clamp_min(1e-300)
    a = dA / distA[..., None] * valid[..., None]
    mu = torch.where(valid, ct.mu, 0.0)
    R, T, n = x.shape
    ar = torch.arange(R, device=x.device)[:, None].expand_as(idx)
    force = x.new_zeros(R, T, n).index_put((ar, idx), mu[..., None] * a, accumulate=True)
    stat = stationarity(pb.Hb, x, pb.x0, force, L)
    feas = (-torch.where(pb.mask, c, torch.inf).amin(-1)).clamp_min(0) / L
    comp = (mu * torch.where(valid, take(c, idx), 0.0)).abs().amax(-1) / (h * L * L)
    dual = (-mu.amin(-1)).clamp_min(0) / (h * L)
    r = (stat, feas, comp, dual)
    conv = (torch.stack(r) <= pb.tol).all(0)  # False where not finite
    act = valid & (mu > 0)
    so = second_order_test(pb.inv, idx, a * act[..., None], torch.where(act, mu / distA, 0.0), act, distinct=True)
    return conv, r, so
