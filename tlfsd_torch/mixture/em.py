"""The batched EM loop of :func:`tlfsd_torch.mixture.fit.fit_gmm`: :class:`EM`.

EM runs in standardised (working) coordinates, so everything here is unitless: data ``Xs``
(B, N, D), sample weights ``w`` (B, N) in units of samples, a regulariser ``reg`` (B,) added to the
diagonal of every covariance. ``B`` data sets each carry ``G`` independent mixtures (candidate
component counts times initialisations) of ``K`` padded components, ``C = G * K`` components in
all; the parameters of all of them are packed in one tensor ``theta`` (B, C, 1 + D + D^2) =
``[weight, mean, vec(cov)]``.

Acceleration: SQUAREM (Varadhan & Roland 2008, scheme S3) in cycles of three M-steps, with a
monotonicity safeguard per mixture (:meth:`EM.run`). Mixtures that converge are frozen, so a
batched run equals separate runs.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor

from .chunks import RowChunks
from .linalg import LOG_2PI, masked_cov, safe_cholesky, tri_inverse

__all__ = ["EM", "take_groups", "SQUAREM_MAX_STEP"]

SQUAREM_MAX_STEP = 8.0  # largest SQUAREM step length |a|


def take_groups(v: Tensor, idx: Tensor) -> Tensor:
    """``v[b, idx[b, j]]`` for v (B, G, ...) and idx (B, G') -> (B, G', ...)."""
    ix = idx.reshape(*idx.shape, *([1] * (v.dim() - 2)))
    return torch.take_along_dim(v, ix, dim=1)


class EM:
    """EM in standardised coordinates, components laid out (B, G, K) and flattened to C = G * K.

    ``B`` data sets, ``G`` independent mixtures per data set (candidate K and inits), ``K`` padded
    components. The loop is dispatch-bound (tiny tensors), so it is written as few large ops:

    * features ``F = [1, x, x_i x_j (i <= j)]`` (B, N, P): the E-step is ONE GEMM ``F @ coef``
      giving ``log pi_k + log N(x_n; mu_k, S_k)`` for all components (the Gaussian exponent is a
      quadratic form, linear in F), and the M-step is ONE GEMM ``resp^T @ (w F)`` giving the
      counts, first and second moments of all components;
    * the parameters of all components are packed in one tensor ``theta`` (B, C, 1 + D + D^2) =
      ``[weight, mean, vec(cov)]``, so freezing converged mixtures is one ``where``.
    """

    def __init__(self, Xs: Tensor, w: Tensor, active: Tensor, reg: Tensor):
        B, N, D = Xs.shape
        self.B, self.N, self.D = B, N, D
        self.G, self.K = active.shape[1:]
        self.C = self.G * self.K
        self.w = w
        self.W = w.sum(-1)
        self.active = active.reshape(B, self.C)
        dev, dt = Xs.device, Xs.dtype
        iu, ju = torch.triu_indices(D, D, device=dev)
        self.features(Xs, w, iu, ju)
        # position of entry (i, j) of a symmetric matrix in the packed upper triangle
        tri = torch.empty(D, D, dtype=torch.long, device=dev)
        tri[iu, ju] = torch.arange(iu.numel(), device=dev)
        tri[ju, iu] = tri[iu, ju]
        self.tri_to_full = tri.reshape(-1)
        self.full_to_tri = iu * D + ju
        # x^T P x = sum_{i <= j} c_ij P_ij x_i x_j with c = 1 on the diagonal, 2 off it; times -1/2
        self.quad_coef = torch.where(iu == ju, -0.5, -1.0).to(dt)
        self.eye = torch.eye(D, dtype=dt, device=dev)
        self.reg_eye = reg[:, None, None] * self.eye  # (B, D, D); reg (B,) in working units
        self.reg_flat = self.reg_eye.reshape(B, 1, D * D)
        self.const = -0.5 * D * LOG_2PI
        # log-weight of inactive components: finite (no inf in the GEMM) and far below any density
        self.neg = torch.finfo(dt).min / 8
        self.floor = math.log(torch.finfo(dt).tiny) / 3  # -236 in float64, -29 in float32
        # below this effective count a component keeps its previous mean and covariance
        self.nk_min = (1e-10 * self.W)[:, None]

    def features(self, Xs: Tensor, w: Tensor, iu: Tensor, ju: Tensor) -> None:
        """Set ``F`` (B, N, P) and ``Fw = w F``; ``(iu, ju)`` index the packed upper triangle."""
        B, N, _ = Xs.shape
        ones = torch.ones(B, N, 1, dtype=Xs.dtype, device=Xs.device)
        self.F = torch.cat([ones, Xs, Xs[..., iu] * Xs[..., ju]], dim=-1)
        self.Fw = self.F * w[..., None]

    def pack(self, weights: Tensor, means: Tensor, cov: Tensor) -> Tensor:
        B, C, D = self.B, self.C, self.D
        return torch.cat([weights[..., None], means, cov.reshape(B, C, D * D)], dim=-1)

    def unpack(self, theta: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        B, C, D = self.B, self.C, self.D
        return theta[..., 0], theta[..., 1:1 + D], theta[..., 1 + D:].reshape(B, C, D, D)

    def m_step(self, resp: Tensor, theta_prev: Tensor) -> Tensor:
        """resp (B, N, C) responsibilities (unweighted, 0 for inactive) -> theta (B, C, 1 + D + D^2)."""
        return self.update(resp.mT @ self.Fw, theta_prev)

    def update(self, S: Tensor, theta_prev: Tensor) -> Tensor:
        """The M-step from weighted sufficient statistics.

        Parameters
        ----------
        S : Tensor, shape (B, C, P)
            ``sum_n w_n r_nk F_n``: ``[N_k, sum w r x, sum w r x_i x_j (i <= j)]`` of every component
            (anything finite for inactive components and for mixtures that are done).
        theta_prev : Tensor, shape (B, C, 1 + D + D^2)
            The current parameters (kept by components without weight).

        Returns
        -------
        Tensor, shape (B, C, 1 + D + D^2)
        """
        B, C, D = self.B, self.C, self.D
        Nk = S[..., 0]
        dead = (Nk <= self.nk_min) | ~self.active
        mom = S[..., 1:] / torch.where(dead, 1.0, Nk)[..., None]
        means = mom[..., :D]
        second = mom[..., D:][..., self.tri_to_full]  # (B, C, D * D), exactly symmetric
        cov = second - (means[..., :, None] * means[..., None, :]).reshape(B, C, D * D) + self.reg_flat
        mc = torch.where(dead[..., None], theta_prev[..., 1:], torch.cat([means, cov], dim=-1))
        weights = torch.where(self.active, torch.maximum(Nk, self.nk_min), 0.0).reshape(B, self.G, self.K)
        weights = (weights / weights.sum(-1, keepdim=True)).reshape(B, C, 1)
        return torch.cat([weights, mc], dim=-1)

    def coefficients(self, theta: Tensor) -> Tensor:
        """theta -> coef (B, C, P) with ``F @ coef^T = log pi_k + log N(x; mu_k, S_k)``."""
        B, C, D = self.B, self.C, self.D
        weights, means, cov = self.unpack(theta)
        L, _ = safe_cholesky(cov)
        Linv = tri_inverse(L)
        P = Linv.mT @ Linv  # precision
        Pm = (P @ means[..., None]).squeeze(-1)  # (B, C, D)
        logw = torch.where(self.active, torch.log(weights), self.neg)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # 1/2 log|S|
        c0 = logw - logdet + self.const - 0.5 * (means * Pm).sum(-1)
        c2 = P.reshape(B, C, D * D)[..., self.full_to_tri] * self.quad_coef
        return torch.cat([c0[..., None], Pm, c2], dim=-1)

    def e_step(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """-> responsibilities (B, N, C) and weighted log-likelihood (B, G)."""
        B, N, C = self.B, self.N, self.C
        a = (self.F @ self.coefficients(theta).mT).reshape(B, N, self.G, self.K)
        m = a.amax(-1, keepdim=True)  # log-sum-exp with the maximum subtracted
        # floored far above underflow: exp and the GEMMs on (sub)normal-range values are ~100x
        # slower, and a responsibility of 1e-103 instead of 0 changes nothing (s >= 1)
        e = (a - m).clamp_min_(self.floor).exp_()
        s = e.sum(-1, keepdim=True)
        resp = e.div_(s).reshape(B, N, C)
        lse = (m + torch.log(s)).reshape(B, N, self.G)
        ll = (self.w[:, None, :] @ lse).squeeze(1)  # (B, G); weight 0 rows count 0 (lse is finite)
        return resp, ll

    def statistics(self, theta: Tensor, live: Tensor | None = None, need_stats: bool = True
                   ) -> tuple[Tensor | None, Tensor]:
        """E-step: sufficient statistics (B, C, P) of :meth:`update` and log-likelihoods (B, G).

        ``live`` (B, G), optional: the mixtures whose results are used (the others may hold anything
        finite); ``need_stats=False`` computes only the log-likelihoods (the statistics are None).
        """
        resp, ll = self.e_step(theta)
        return (resp.mT @ self.Fw if need_stats else None), ll

    def initial_statistics(self, chunks: RowChunks, starts) -> Tensor:
        """Statistics (B, C, P) of hard initial responsibilities, inactive components zeroed.

        ``starts`` (:class:`~tlfsd_torch.mixture.initialisation.Starts`) gives them on all rows
        (``resp``, (B, N, G, K)) or on a chunk of one set (``resp_cm``, (G, K, Nc)).
        """
        B, N, C = self.B, self.N, self.C
        R = starts.resp(chunks.Xs, chunks.w).reshape(B, N, C)
        return torch.where(self.active[:, None, :], R, 0.0).mT @ self.Fw

    def subset(self, idx: Tensor) -> EM:
        """The same EM restricted to the mixtures ``idx`` (B, G') of every data set."""
        new = copy.copy(self)
        new.G = idx.shape[1]
        new.C = new.G * self.K
        new.active = take_groups(self.active.reshape(self.B, self.G, self.K), idx).reshape(self.B, new.C)
        return new

    def _group_sum(self, v: Tensor) -> Tensor:
        """(B, C, P) -> (B, G): sum over the components and parameters of every mixture."""
        return v.reshape(self.B, self.G, -1).sum(-1)

    def _per_component(self, m: Tensor) -> Tensor:
        """(B, G) -> (B, C, 1), for ``where`` on theta."""
        return m[..., None].expand(self.B, self.G, self.K).reshape(self.B, self.C, 1)

    def extrapolate(self, th0: Tensor, th1: Tensor, th2: Tensor) -> tuple[Tensor, Tensor]:
        """SQUAREM (scheme S3) point from three successive EM iterates, per mixture.

        ``theta' = th0 - 2 a r + a^2 v`` with ``r = th1 - th0``, ``v = th2 - 2 th1 + th0`` and
        ``a = -|r| / |v|`` clamped to ``[-SQUAREM_MAX_STEP, -1]`` (``a = -1`` gives ``th2``).
        Returns ``(theta', valid)``: ``valid`` (B, G) is False where theta' is not a mixture
        (nonpositive weight, covariance not positive definite, not finite); there theta' is th2.
        """
        r = th1 - th0
        v = th2 - th1 - r
        nr, nv = self._group_sum(r.square()), self._group_sum(v.square())
        alpha = -(nr / nv.clamp_min(torch.finfo(r.dtype).tiny)).sqrt()
        alpha = alpha.nan_to_num(-1.0).clamp(-SQUAREM_MAX_STEP, -1.0)
        a = self._per_component(alpha)
        thx = th0 - (2.0 * a) * r + (a * a) * v
        weights, _, cov = self.unpack(thx)
        _, info = torch.linalg.cholesky_ex(masked_cov(cov, self.active))
        bad = (info > 0) | (self.active & ~(weights > 0)) | ~torch.isfinite(thx).all(-1)
        valid = ~bad.reshape(self.B, self.G, self.K).any(-1)
        return torch.where(self._per_component(valid), thx, th2), valid

    def run(self, theta: Tensor, max_iter: int, tol: float, state=None, accelerate: bool = True):
        """Up to ``max_iter`` EM iterations; ``state`` (done, converged, n_iter, prev) continues a run.

        With ``accelerate``, iterations go in SQUAREM cycles of three M-steps (two EM steps, an
        extrapolation along them, one stabilising EM step from the extrapolated point), with a
        monotonicity safeguard per mixture: if the extrapolated point has a lower log-likelihood
        than the first EM step (or is no valid mixture), the cycle ends at the second EM step
        instead. Convergence is always judged between an iterate and its EM image: a mixture is
        done once one EM step changes its per-sample log-likelihood by less than ``tol``; it then
        keeps that EM image, as plain EM does. Fewer than three iterations left: plain EM steps.

        Returns ``(theta, ll, state)`` with ``ll`` (B, G) the log-likelihood at the final theta.
        """
        B, G = self.B, self.G
        dev = theta.device
        if state is None:
            done = torch.zeros(B, G, dtype=torch.bool, device=dev)
            state = (done, torch.zeros_like(done), torch.zeros(B, G, dtype=torch.long, device=dev),
                     torch.full((B, G), -math.inf, dtype=theta.dtype, device=dev))
        done, converged, n_iter, prev = (v.clone() for v in state)
        Winv = 1.0 / self.W[:, None]
        it = 0
        while it < max_iter:
            live = ~done
            if accelerate and max_iter - it >= 3:
                S, ll = self.statistics(theta, live)
                m0 = ll * Winv
                c0 = (m0 - prev).abs() < tol
                th1 = self.update(S, theta)
                # a mixture converged at an E-step uses no later one of the cycle (where() below)
                S, ll = self.statistics(th1, live & ~c0)
                m1 = ll * Winv
                c1 = ~c0 & ((m1 - m0).abs() < tol)
                th2 = self.update(S, th1)
                thx, _ = self.extrapolate(theta, th1, th2)
                S, ll = self.statistics(thx, live & ~c0 & ~c1)
                mx = ll * Winv
                th3 = self.update(S, thx)
                ok = mx >= m1  # also where thx is th2 (invalid extrapolation): then a plain step
                go = ~c0 & ~c1
                nxt = torch.where(self._per_component(ok), th3, th2)
                nxt = torch.where(self._per_component(c1), th2, nxt)
                nxt = torch.where(self._per_component(c0), th1, nxt)
                theta = torch.where(self._per_component(live), nxt, theta)
                new_prev = torch.where(c0, m0, torch.where(c1 | ~ok, m1, mx))
                prev = torch.where(live, new_prev, prev)
                step = torch.where(c0, 1, torch.where(go, 3, 2))
                n_iter += live * step
                conv_now = c0 | c1
                it += 3
            else:
                S, ll = self.statistics(theta, live)
                mean_ll = ll * Winv
                conv_now = (mean_ll - prev).abs() < tol
                prev = torch.where(live, mean_ll, prev)
                theta_new = self.update(S, theta)
                # mixtures that converged earlier keep their parameters: batching does not change results
                theta = torch.where(self._per_component(live), theta_new, theta)
                n_iter += live
                it += 1
            converged |= live & conv_now
            done |= conv_now
            if bool(done.all()):  # the one host sync per step / cycle
                break
        _, ll = self.statistics(theta, need_stats=False)
        return theta, ll, (done, converged, n_iter, prev)
