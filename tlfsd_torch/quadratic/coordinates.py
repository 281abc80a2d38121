"""The coordinate systems of the TLFSD cost and their stencil conventions, fixed in one place.

A *coordinate* is a linear map ``M`` of the trajectory ``X (T, n)`` whose image the model encodes
and compares (paper Sec. V): the trajectory itself, its tangent ``G X`` or its Laplacian ``L X``.
Two conventions differ from the paper's formulas and are set here only, for the model and the
tuning metrics alike:

- the tangent's last row is the backward difference ``x_{T-1} - x_{T-2}`` (not the paper's
  ``-x_{T-1}``), so that the tangent term is translation-invariant like the others;
- the Laplacian is the paper's halved one, ``(1/2)[2 -2 0 ...; -1 2 -1 ...; ...]``.

>>> coordinate_stencil("tangent", 5).offsets
(-1, 0, 1)
"""

from __future__ import annotations

import torch

from ..errors import InputError
from .objective import Stencil, identity_stencil, laplacian_stencil, tangent_stencil

__all__ = ["COORDINATES", "PAPER_ALPHA", "coordinate_stencil", "coordinate_bandwidth"]

COORDINATES: tuple[str, ...] = ("cartesian", "tangent", "laplacian")
# the paper's hand-set weights for Cartesian + tangent + Laplacian (Sec. V, Fig. 6)
PAPER_ALPHA: tuple[float, float, float] = (0.001, 0.009, 0.99)


def coordinate_stencil(name: str, T: int, *, dtype: torch.dtype = torch.float64,
                       device: torch.device | str | None = None) -> Stencil:
    """The stencil of coordinate ``name`` on ``T`` points (see the module docstring).

    Parameters
    ----------
    name : {"cartesian", "tangent", "laplacian"}
    T : int
        Points of the trajectory.
    dtype, device
        Of the stencil's coefficients.

    Returns
    -------
    Stencil
        ``M`` with ``(M X)`` in the data's units (per step for the tangent and the Laplacian).
    """
    if name == "cartesian":
        return identity_stencil(T, dtype=dtype, device=device)
    if name == "tangent":
        return tangent_stencil(T, last="backward", dtype=dtype, device=device)
    if name == "laplacian":
        return laplacian_stencil(T, halved=True, dtype=dtype, device=device)
    raise InputError(f"unknown coordinate {name!r}; known: {COORDINATES}")


def coordinate_bandwidth(coordinates: tuple[str, ...]) -> int:
    """Block bandwidth of the Hessian of a cost over ``coordinates``: 2 with the Laplacian, else 1."""
    return 2 if "laplacian" in coordinates else 1
