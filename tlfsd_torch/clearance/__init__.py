"""The clearance from the failed set: where the quadratic's reproduction comes too close to where
the failed demonstrations were, the certified local minimiser of the same cost that keeps clear.

:mod:`.hazard`
    The rows (repellers and radii, the bound of failed-only models) and :func:`clear`, which
    applies them to a batch of reproductions and reports what it did (:func:`clearance_info`).
:mod:`.active_set`
    The general batched solver (sequential convex steps, dual QPs on blocks of ``H^{-1}``).
:mod:`.rows`, :mod:`.inverse`, :mod:`.qp`
    Its pieces: the rows and their values at a point, ``H^{-1}`` (dense or through a banded
    factor), one QP step in its dual on a working set of rows.
:mod:`.kkt`
    The certificate (KKT and second-order conditions) and the implicit step that keeps the
    solution differentiable.
:mod:`.contact`
    The fast path for one repeller without a bound: primal-dual active-set Newton on the contacts.

The independent interior-point reference these solvers are tested against lives with the tests.
"""

from .hazard import Cleared, clear, clearance_info, clearance_rows, crossing_radii, default_floor, violation

__all__ = ["Cleared", "clear", "clearance_info", "clearance_rows", "crossing_radii", "default_floor", "violation"]
