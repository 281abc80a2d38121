"""A fitted state under one configuration: what every step of a reproduction reads.

:class:`Problem` is rebuilt by the model whenever its settings or its fitted state change (it is
cheap: three references), so a step can never read a stale setting; the plans it builds are
cached in the model's :class:`~tlfsd_torch.tlfsd.plan.PlanCache`, keyed by state, config and
constraint indices.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from ..config import TLFSDConfig
from ..quadratic.coordinates import coordinate_stencil
from ..quadratic.objective import Stencil
from .encoding import Encoding
from .state import FittedState

if TYPE_CHECKING:
    from .plan import PlanCache

__all__ = ["Problem"]


@dataclass(frozen=True, eq=False)
class Problem:
    """The fitted state, the settings and the plan cache of one model.

    Attributes
    ----------
    state : FittedState
    config : TLFSDConfig
    cache : PlanCache
    """

    state: FittedState
    config: TLFSDConfig
    cache: PlanCache

    @property
    def T(self) -> int:
        """Points of a trajectory."""
        return int(self.state.t.shape[0])

    @property
    def n(self) -> int:
        """Spatial dimension."""
        return int(self.state.successful.shape[-1])

    @property
    def dtype(self) -> torch.dtype:
        return self.state.t.dtype

    @property
    def device(self) -> torch.device:
        return self.state.t.device

    @property
    def modes(self) -> tuple[Encoding, ...]:
        """Cartesian encodings of the successful modes (empty: a failed-only model)."""
        return self.state.encodings.modes

    @property
    def failed(self) -> Encoding | None:
        """Cartesian encoding of the failed set."""
        return self.state.encodings.failed_cartesian

    def stencil(self, coordinate: str) -> Stencil:
        """The stencil of ``coordinate`` at the model's resolution, dtype and device."""
        return coordinate_stencil(coordinate, self.T, dtype=self.dtype, device=self.device)
