"""Row chunks of the EM data: how :func:`~tlfsd_torch.mixture.fit.fit_gmm` bounds its memory.

EM and its initialisation only ever need sums over the samples (counts, first and second moments,
log-likelihoods) of quantities that are computed sample by sample (distances, responsibilities).
So the samples can be visited in chunks of rows and the sums accumulated: no intermediate tensor
then holds (sets x samples x components) numbers at once, and the cost stays linear in the number
of samples. :class:`RowChunks` is that plan:

* **one batched chunk** (``chunk_size=None``): every data set and every row at once, the fully
  batched path;
* **per-set chunks** (``chunk_size`` an int): chunk ``(b, lo, hi)`` holds rows ``lo:hi`` of data
  set ``b`` only, and the rows after a set's last nonzero-weight sample (the padding of sets of
  different sizes) are never visited (they would add exact zeros).

Sums over chunks equal the one-chunk sums up to rounding (a different summation order, about
``1e-16`` relative); with one chunk the sums are the very same operations as the batched path.

``chunk_size="auto"`` (the default) keeps one batched chunk for small data, so that small fits take
the fully batched path: while the sets have at most :data:`BATCHED_MAX_ROWS` rows and the largest
intermediate of the batched path, (sets x samples x components) float numbers, stays under
:data:`BATCHED_BUDGET_BYTES`. Otherwise it uses per-set chunks of about :data:`AUTO_CHUNK_BYTES`
of (components x rows) numbers: small enough that a chunk stays in the processor cache and its
tensors are cheap to allocate, large enough that the per-chunk torch calls cost little. (The
chunked path is also faster on small data, from a few hundred rows per set on, since it skips done
mixtures and padding components; the batched path is kept there so that small fits give exactly the
one-chunk results.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from ..errors import InputError

__all__ = ["RowChunks", "plan_chunks", "BATCHED_BUDGET_BYTES", "BATCHED_MAX_ROWS", "AUTO_CHUNK_BYTES"]

BATCHED_BUDGET_BYTES = 256 * 2**20  # largest (sets, samples, components) tensor of the batched path
BATCHED_MAX_ROWS = 4096  # "auto" chunks sets with more rows (about 40 demonstrations of 100 points)
AUTO_CHUNK_BYTES = 4 * 2**20  # a chunk's (components, rows) responsibilities, per set
MIN_AUTO_ROWS = 1024


@dataclass(frozen=True)
class RowChunks:
    """The data of EM, ``Xs`` (B, N, D) and ``w`` (B, N), and the chunks its sums visit.

    Attributes
    ----------
    Xs : Tensor, shape (B, N, D)
        Samples (the standardised working coordinates of EM).
    w : Tensor, shape (B, N)
        Sample weights, in units of samples (0: padding).
    spans : tuple of (slice, int, int)
        ``(sets, lo, hi)``: rows ``lo:hi`` of the data sets ``sets`` (``slice(None)``: all of them,
        only in the one-chunk plan; else ``slice(b, b + 1)``).
    adaptive : bool
        Whether the chunk size was chosen automatically: EM may then visit the rows in larger
        chunks when it evaluates fewer components (:meth:`rows_for`).
    """

    Xs: Tensor
    w: Tensor
    spans: tuple[tuple[slice, int, int], ...]
    adaptive: bool = False

    def rows_for(self, b: int, n_components: int) -> list[tuple[int, int]]:
        """Row ranges ``(lo, hi)`` of set ``b`` for an E-step over ``n_components`` components.

        The planned chunks; in an adaptive plan merged up to :data:`AUTO_CHUNK_BYTES` of
        (components, rows) numbers (fewer torch calls once most mixtures are done).
        """
        mine = [(lo, hi) for sets, lo, hi in self.spans if sets.start == b]
        if not self.adaptive or not mine:
            return mine
        rows = max(mine[0][1] - mine[0][0], AUTO_CHUNK_BYTES // (self.Xs.element_size() * max(n_components, 1)))
        end = self.end(b)
        return [(lo, min(lo + rows, end)) for lo in range(0, end, rows)]

    def end(self, b: int) -> int:
        """One past the last row of set ``b`` that a chunk covers (its last nonzero-weight row)."""
        return max((hi for sets, _, hi in self.spans if sets.start == b), default=0)

    @property
    def batched(self) -> bool:
        """Whether this is the one-chunk plan (all sets and rows at once)."""
        return len(self.spans) == 1 and self.spans[0][0] == slice(None)

    def set_chunks(self) -> Iterator[tuple[int, Tensor, Tensor]]:
        """``(b, Xs[b, lo:hi] (Nc, D), w[b, lo:hi] (Nc,))`` for every chunk of the per-set plan."""
        for sets, lo, hi in self.spans:
            yield sets.start, self.Xs[sets.start, lo:hi], self.w[sets.start, lo:hi]

    def total(self, batched: Callable[[Tensor, Tensor], tuple[Tensor, ...]],
              per_set: Callable[[int, Tensor, Tensor], tuple[Tensor, ...]]) -> tuple[Tensor, ...]:
        """Sums over the samples: one batched call, or chunk by chunk.

        Parameters
        ----------
        batched : callable ``(Xs (B, N, D), w (B, N)) -> tuple of Tensor (B, ...)``
            The sums over all rows of all sets (used by the one-chunk plan).
        per_set : callable ``(b, X (Nc, D), w (Nc,)) -> tuple of Tensor (...)``
            The sums over one chunk of set ``b`` (used by the per-set plan).

        Returns
        -------
        tuple of Tensor, shape (B, ...)
        """
        if self.batched:
            return tuple(batched(self.Xs, self.w))
        out: list[Tensor] | None = None
        for b, Xc, wc in self.set_chunks():
            part = per_set(b, Xc, wc)
            if out is None:
                B = self.Xs.shape[0]
                out = [torch.zeros(B, *p.shape, dtype=p.dtype, device=p.device) for p in part]
            for acc, p in zip(out, part, strict=True):
                acc[b] += p
        return tuple(out)


def _used_rows(w: Tensor) -> list[int]:
    """Per data set, one past its last nonzero-weight row (later rows are padding)."""
    N = w.shape[1]
    pos = torch.arange(1, N + 1, device=w.device)
    return torch.where(w > 0, pos, 0).amax(1).tolist()


def plan_chunks(Xs: Tensor, w: Tensor, chunk_size: int | str | None, n_components: int) -> RowChunks:
    """The chunks of EM for a chunk size setting (module docstring).

    Parameters
    ----------
    Xs : Tensor, shape (B, N, D)
    w : Tensor, shape (B, N)
    chunk_size : int, "auto" or None
        Rows per chunk (per-set chunks); ``None``: one batched chunk; ``"auto"``: chosen.
    n_components : int
        Components per data set that EM fits at once (all starts and candidates, padded), to size
        the automatic chunks.

    Returns
    -------
    RowChunks
    """
    B, N, _ = Xs.shape
    adaptive = isinstance(chunk_size, str)
    if adaptive:
        if chunk_size != "auto":
            raise InputError(f"chunk_size must be a positive int, 'auto' or None, got {chunk_size!r}")
        if N <= BATCHED_MAX_ROWS and B * N * n_components * Xs.element_size() <= BATCHED_BUDGET_BYTES:
            chunk_size = None
        else:
            chunk_size = max(MIN_AUTO_ROWS, AUTO_CHUNK_BYTES // (Xs.element_size() * max(n_components, 1)))
    if chunk_size is None:
        return RowChunks(Xs, w, ((slice(None), 0, N),))
    if isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1:
        raise InputError(f"chunk_size must be a positive int, 'auto' or None, got {chunk_size!r}")
    cs = int(chunk_size)
    spans = tuple((slice(b, b + 1), lo, min(lo + cs, n)) for b, n in enumerate(_used_rows(w))
                  for lo in range(0, n, cs))
    return RowChunks(Xs, w, spans, adaptive)
