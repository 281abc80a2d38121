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
problem
    :class:`Problem`: a fitted state under one :class:`~tlfsd_torch.config.TLFSDConfig`.
terms
    :class:`Terms`: the bands ``A, a, F, f``, ``lambda`` and the failed weights ``w_t``.
certificate
    ``eta*`` by bisection (certified from below) and its differentiable Rayleigh-quotient twin.
budget
    The eta grid and the divergence budget's choice on it (trust region or tube).
plan
    :class:`Plan` (factors and affine basis per constraint index set) and :class:`PlanCache`.
solve
    :class:`Solution`: one batched reproduction, and its ``info`` dict.
direct
    The reproduction differentiable in ``alpha`` / ``smoothness`` / ``failure_strength``.
hazard
    The clearance from the failed set (``failure="clearance"``): the rows (repellers, radii, the
    bound) and where the quadratic's solution violates them, the certified local minimiser.
active_set
    The batched solver of the clearance problem (sequential convex / SQP steps, dual QPs on blocks
    of ``H^{-1}``), its certificate and the implicit step that keeps it differentiable.
contact
    The fast path for one repeller without a bound: a primal-dual active-set Newton method on the
    contacts, certified by the same certificate (the general solver takes what it does not certify).
clearance
    The interior-point reference the active-set solver is tested against (the issue-13 prototype).
distribution
    Samples and the dense mean / covariance of the Gaussian the objective defines.
cost
    ``J(X)`` evaluated directly.
"""

from .encoding import Encoding, Encodings
from .plan import Plan, PlanCache
from .problem import Problem
from .solve import Solution
from .state import FittedState
from .terms import Terms

__all__ = ["Encoding", "Encodings", "FittedState", "Problem", "Terms", "Plan", "PlanCache", "Solution"]
