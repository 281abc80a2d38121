"""The steps of a TLFSD reproduction, with typed values between them (``TLFSD`` is their facade).

Modules, in the order a fit and a reproduction run them:

encoding
    :class:`Encoding` / :class:`Encodings`: GMR of every successful mode and of the failed set in
    every encoded coordinate (one batched EM via :mod:`tlfsd_torch.mixture`).
discovery
    Bounded mode discovery: the partition of the successful demos and at most ``2 max_modes - 1``
    candidate modes, whatever their number.
modes
    The modes to encode (discovery's candidates), hazard points (bounded work), and the choice of
    a mode per problem.
progress
    :class:`FitProgress`: the ``tqdm`` bar of ``fit(..., progress=True)``.
state
    :class:`FittedState`: demos, phases, encodings, hazard, tube; the flat ``{name: tensor}`` form
    the model's buffers and ``io`` hold.
memo
    :class:`Memo`: the one store of derived values (plans, rows, weights), per state and settings.
problem
    :class:`Problem`: a fitted state under one :class:`~tlfsd_torch.config.TLFSDConfig` (the
    model's, or one call's), and the memo.
terms
    :class:`Terms`: the bands ``A, a, F, f``, ``lambda`` and the failed weights ``w_t``.
certificate
    ``eta*`` by bisection (certified from below) and its differentiable Rayleigh-quotient twin.
budget
    The eta grid and the divergence budget's choice on it (trust region or tube).
plan
    :class:`Plan`: factors, affine basis and budget metric per constraint index set.
solve
    :class:`Solution`: one batched reproduction, and its ``info`` dict.
direct
    The reproduction differentiable in ``alpha`` / ``smoothness`` / ``failure_strength``.
distribution
    Samples and the dense mean / covariance of the Gaussian the objective defines.
cost
    ``J(X)`` evaluated directly.
"""

from .encoding import Encoding, Encodings
from .memo import Memo
from .plan import Plan
from .problem import Problem
from .solve import Solution
from .state import FittedState
from .terms import Terms

__all__ = ["Encoding", "Encodings", "FittedState", "Problem", "Terms", "Plan", "Memo", "Solution"]
