"""EM over per-set row chunks: :class:`ChunkedEM`, the large-data path of :func:`~tlfsd_torch.mixture.fit.fit_gmm`.

Same mathematics as :class:`~tlfsd_torch.mixture.em.EM` (it overrides only where the sums over the
samples are taken), with three savings that leave the results unchanged up to rounding:

* **chunks**: the E-step and the M-step's sufficient statistics are accumulated over chunks of rows
  of one data set (:class:`~tlfsd_torch.mixture.chunks.RowChunks`), so memory is bounded by the
  chunk size instead of (sets x samples x components), and a chunk stays in the processor cache;
  the rows after a set's last nonzero-weight sample (padding) are never visited;
* **only live mixtures**: mixtures that are done (converged; their parameters are frozen) are not
  evaluated at all, where the batched path evaluates them and discards the result;
* **only active components**: the padding components of a candidate with fewer than the largest
  ``K`` are skipped instead of being evaluated with a log-weight far below any density (the
  batched path gives them responsibilities of about ``e^-236``, far below rounding).

Layout of a chunk: the live mixtures of the set are sorted by their number of components (most
first) and their active components laid out in *slabs*: slab ``j`` holds component ``j`` of every
mixture that has more than ``j`` components, so it covers a prefix of the sorted mixtures. The
log-densities of a chunk are then one matrix (components, rows) from one GEMM, and the
log-sum-exp over the components of each mixture is a few elementwise operations between a slab
and a prefix of the (mixtures, rows) maximum / sum, all on contiguous rows of memory. Weighting
by the sample weights is folded into the normalisation (``w_n / s_n`` instead of ``1 / s_n``), so
the statistics are one more GEMM with the unweighted features.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .chunks import RowChunks
from .em import EM

__all__ = ["ChunkedEM"]


class ChunkedEM(EM):
    """:class:`~tlfsd_torch.mixture.em.EM` whose sums over samples run over per-set row chunks.

    Parameters
    ----------
    Xs : Tensor, shape (B, N, D)
        Standardised samples.
    w : Tensor, shape (B, N)
        Sample weights (0: padding).
    active : Tensor, shape (B, G, K), bool
        Active components of every mixture.
    reg : Tensor, shape (B,)
        Covariance regulariser in working units.
    chunks : RowChunks
        Per-set chunks (not the batched plan) of ``Xs`` and ``w``.
    """

    def __init__(self, Xs: Tensor, w: Tensor, active: Tensor, reg: Tensor, chunks: RowChunks):
        self.chunks = chunks  # features() needs it
        super().__init__(Xs, w, active, reg)
        self.reset_layout()

    def features(self, Xs: Tensor, w: Tensor, iu: Tensor, ju: Tensor) -> None:
        """``FT[b]`` (P, N_b): the features of set ``b`` transposed, over its used rows only.

        Transposed so that a chunk is a (P, Nc) slice of unit stride; ``N_b`` is one past the set's
        last nonzero-weight row (:meth:`RowChunks.rows_for` never goes further).
        """
        D = Xs.shape[-1]
        self.FT = []
        for b in range(Xs.shape[0]):
            n = self.chunks.end(b)
            XT = Xs[b, :n].mT
            F = torch.empty(1 + D + iu.numel(), n, dtype=Xs.dtype, device=Xs.device)
            F[0] = 1.0
            F[1:1 + D] = XT
            torch.mul(XT[iu], XT[ju], out=F[1 + D:])
            self.FT.append(F)
        self.F = self.Fw = None

    def reset_layout(self) -> None:
        """Recompute the host-side component lists after ``active`` changed."""
        act = self.active.reshape(self.B, self.G, self.K).cpu().numpy()
        self.members = [[np.flatnonzero(act[b, g]).tolist() for g in range(self.G)] for b in range(self.B)]
        self.layouts: dict[tuple[int, tuple[int, ...]], tuple[Tensor, Tensor, list[tuple[int, int]]]] = {}

    def subset(self, idx: Tensor) -> ChunkedEM:
        new = super().subset(idx)
        new.reset_layout()
        return new

    def layout(self, b: int, groups: tuple[int, ...]) -> tuple[Tensor, Tensor, list[tuple[int, int]]]:
        """Slab layout of the mixtures ``groups`` of set ``b`` (module docstring).

        Returns
        -------
        rows : Tensor, shape (C_live,), int64
            Component index ``g * K + k`` of every row of a chunk's log-density matrix.
        order : Tensor, shape (G_live,), int64
            The mixtures, most components first.
        slabs : list of (int, int)
            ``(first row, number of mixtures)`` of every slab.
        """
        key = (b, groups)
        if key not in self.layouts:
            mem = self.members[b]
            order = sorted(groups, key=lambda g: -len(mem[g]))  # stable: ties keep their order
            rows: list[int] = []
            slabs: list[tuple[int, int]] = []
            for j in range(len(mem[order[0]])):
                sel = [g for g in order if len(mem[g]) > j]
                slabs.append((len(rows), len(sel)))
                rows += [g * self.K + mem[g][j] for g in sel]
            dev = self.active.device
            self.layouts[key] = (torch.tensor(rows, device=dev), torch.tensor(order, device=dev), slabs)
        return self.layouts[key]

    def chunk_estep(self, coef: Tensor, slabs: list[tuple[int, int]], FT: Tensor, w: Tensor,
                    S: Tensor | None, ll: Tensor) -> None:
        """Add one chunk's statistics to ``S`` (C_live, P) and log-likelihoods to ``ll`` (G_live,).

        ``coef`` (C_live, P) in slab order, ``FT`` (P, Nc) the chunk's features, ``w`` (Nc,).
        """
        a = coef @ FT  # (C_live, Nc): log pi_k + log N(x_n; mu_k, S_k)
        n0 = slabs[0][1]
        m = a[:n0].clone()  # per-mixture maximum over its components, (G_live, Nc)
        for lo, n in slabs[1:]:
            torch.maximum(m[:n], a[lo:lo + n], out=m[:n])
        for lo, n in slabs:
            a[lo:lo + n].sub_(m[:n])
        # floored as in the batched path: exp of (sub)normal-range values is slow and changes nothing
        e = a.clamp_min_(self.floor).exp_()
        s = e[:n0].clone()
        for lo, n in slabs[1:]:
            s[:n] += e[lo:lo + n]
        if S is not None:
            r = w / s  # weighted normalisation: the statistics then need the unweighted features only
            for lo, n in slabs:
                e[lo:lo + n].mul_(r[:n])
            S.addmm_(e, FT.mT)
        ll.addmv_(m.add_(s.log_()), w)  # sum_n w_n log-sum-exp

    def statistics(self, theta: Tensor, live: Tensor | None = None, need_stats: bool = True
                   ) -> tuple[Tensor | None, Tensor]:
        """E-step over the chunks of the live mixtures (done ones get zeros); see :meth:`EM.statistics`."""
        B, C, G = self.B, self.C, self.G
        coef = self.coefficients(theta)
        P = coef.shape[-1]
        S = torch.zeros(B, C, P, dtype=coef.dtype, device=coef.device) if need_stats else None
        ll = torch.zeros(B, G, dtype=coef.dtype, device=coef.device)
        live_h = np.ones((B, G), dtype=bool) if live is None else live.cpu().numpy()
        for b in range(B):
            groups = tuple(np.flatnonzero(live_h[b]).tolist())
            if not groups:
                continue
            rows, order, slabs = self.layout(b, groups)
            cb = coef[b].index_select(0, rows)
            Sb = torch.zeros(rows.shape[0], P, dtype=coef.dtype, device=coef.device) if need_stats else None
            llb = torch.zeros(order.shape[0], dtype=coef.dtype, device=coef.device)
            for lo, hi in self.chunks.rows_for(b, rows.shape[0]):
                self.chunk_estep(cb, slabs, self.FT[b][:, lo:hi], self.w[b, lo:hi], Sb, llb)
            ll[b].index_copy_(0, order, llb)
            if S is not None:
                S[b].index_copy_(0, rows, Sb)
        return S, ll

    def initial_statistics(self, chunks: RowChunks, starts) -> Tensor:
        """Statistics (B, C, P) of initial responsibilities, accumulated chunk by chunk."""
        B, C = self.B, self.C
        P = self.FT[0].shape[0]
        S = torch.zeros(B, C, P, dtype=self.reg_eye.dtype, device=self.active.device)
        for sets, lo, hi in chunks.spans:
            b = sets.start
            wc = chunks.w[b, lo:hi]
            R = starts.resp_cm(b, chunks.Xs[b, lo:hi], wc).reshape(C, hi - lo)
            R = R.masked_fill_(~self.active[b][:, None], 0.0)
            S[b] += R @ (self.FT[b][:, lo:hi] * wc).mT
        return S
