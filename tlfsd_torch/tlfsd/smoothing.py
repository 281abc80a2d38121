"""The default smoothness, chosen from the data for every mode: as smooth as the demos allow.

``smoothness="auto"`` (the default) gives every successful mode the largest smoothness of the
grid :data:`GRID` (``0.01 * 2^-k``, ``k = 0..6``) at which the mode's *success-only*
reproductions, pinned at each member demo's own start and goal, stay inside the mode's
demonstrated tube: the Mahalanobis radius, in the mode's Cartesian GMR, within which every member
demo lies (at every phase). A fixed smoothness pulls a plan tauter than any demo wherever the
demos agree closely (a small GMR variance) round a bend, and a taut plan cuts the bend, which is
where near misses happen; a smoothness chosen this way never does that to the demos' own ends,
and where the demos allow it, it is the fixed default ``0.01``.

The test is free of units and of ``T`` (a Mahalanobis test on a scale-free grid), reads no
failed demo (a successful-only model gets the same choice), and costs one batched factorisation
of ``len(GRID)`` bands per mode (all modes in one batch), once per fitted state and settings (kept in the memo). A model
fitted on failed demos only has no such tube: it uses :data:`FALLBACK` (a raw ``lam`` replaces the
smoothness altogether).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from ..quadratic.constraints import Constraints, ConstraintTreatment
from ..quadratic.objective import elastic_band
from ..quadratic.solver import banded_cholesky
from .modes import demo_cover
from .problem import Problem

__all__ = ["GRID", "FALLBACK", "MAX_MEMBERS", "choose_smoothness", "tube_excess"]

#: Candidate smoothness values, largest first (the first that keeps the tube is used).
GRID: tuple[float, ...] = tuple(0.01 * 2.0 ** -k for k in range(7))
#: The smoothness where no tube can be measured (no successful demos).
FALLBACK = 0.01
#: At most this many member demos (a farthest-point cover) are reproduced per mode.
MAX_MEMBERS = 16


def tube_excess(X: Tensor, mean: Tensor, precision: Tensor, radius2: float) -> Tensor:
    """How far trajectories leave a tube: ``max_t d2(x_t) / radius2`` per trajectory.

    ``X (..., T, n)``, ``mean (T, n)``, ``precision (T, n, n)``; ``d2`` is the squared
    Mahalanobis distance to the mean at each phase. Returns ``(...)``; ``<= 1``: inside.
    """
    r = X - mean
    return torch.einsum("...ti,tij,...tj->...t", r, precision, r).amax(-1) / radius2


def choose_smoothness(problem: Problem, A: Tensor, a: Tensor, lam_of: Callable[[int, float], float]
                      ) -> tuple[float, ...]:
    """The smoothness of every mode (module docstring), all modes in one batched factorisation.

    ``A (C, T, p+1, n, n)``, ``a (C, T, n)``: the modes' successful bands without the elastic term;
    ``lam_of(c, s)``: the elastic weight ``lambda`` that smoothness ``s`` gives mode ``c``.
    """
    C, T, n, p = A.shape[0], problem.T, problem.n, problem.config.bandwidth
    dt, dev = problem.dtype, problem.device
    G = len(GRID)
    exact = ConstraintTreatment("exact")
    ends = torch.tensor([0, T - 1], device=dev)
    lams = torch.tensor([[lam_of(c, s) for s in GRID] for c in range(C)], dtype=dt, device=dev)  # (C, G)
    H = A[:, None] + elastic_band(T, n, lams.reshape(-1), p=p, dtype=dt, device=dev).reshape(C, G, *A.shape[1:])
    covers, radii, rhs = [], [], []
    for c, enc in enumerate(problem.modes):
        S = demo_cover(problem.state.successful[list(enc.members)], MAX_MEMBERS)  # (R_c, T, n)
        r = S - enc.mean
        covers.append(S.shape[0])
        radii.append(float(torch.einsum("mti,tij,mtj->mt", r, enc.precision, r).amax()))
        rhs.append(exact.rhs(H[c], a[c].expand(G, T, n), Constraints(ends, S[:, [0, -1]], True)))  # (G, T, n, R_c)
    Rmax = max(covers)
    # the modes' right-hand sides padded to the largest cover (zero columns, ignored below)
    B = torch.stack([torch.nn.functional.pad(b, (0, Rmax - b.shape[-1])) for b in rhs])  # (C, G, T, n, Rmax)
    X = banded_cholesky(exact.matrix(H, Constraints(ends, a.new_zeros(1, 2, n), True))).solve(B).movedim(-1, 2)
    out = []
    for c, enc in enumerate(problem.modes):
        if not radii[c] > 0:
            out.append(GRID[0])
            continue
        excess = tube_excess(X[c, :, : covers[c]], enc.mean, enc.precision, radii[c]).amax(-1)  # (G,)
        inside = torch.nonzero(excess <= 1.0 + 1e-9)
        out.append(GRID[int(inside[0])] if inside.numel() else GRID[-1])
    return tuple(out)
