"""The quadratic: the TLFSD cost as block bands, point constraints, and the banded solver.

:mod:`.objective`
    Stencils (``I``, ``G``, ``L``) and the bands of ``(M X - m)^T P (M X - m)`` terms.
:mod:`.coordinates`
    The coordinate systems of the multi-coordinate cost (Cartesian, tangent, Laplacian).
:mod:`.constraints`
    Point constraints ``x_{t_i} = c_i``: parsing, exact elimination or the paper's penalty.
:mod:`.solver`
    The batched block-banded Cholesky (factor once, solve many right-hand sides).

Nothing here knows about demonstrations or mixtures: these are the linear-algebra pieces every
reproduction is built from.
"""

from . import constraints, coordinates, objective, solver
from .constraints import Constraints, ConstraintTreatment, parse_constraints
from .coordinates import COORDINATES, PAPER_ALPHA
from .solver import BandedCholesky, banded_cholesky, solve_banded

__all__ = ["Constraints", "ConstraintTreatment", "parse_constraints", "COORDINATES", "PAPER_ALPHA",
           "BandedCholesky", "banded_cholesky", "solve_banded", "constraints", "coordinates", "objective", "solver"]
