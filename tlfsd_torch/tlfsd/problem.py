"""A fitted state under one configuration: what every step of a reproduction reads.

:class:`Problem` is rebuilt by the model for every call (it is cheap: three references), under
the model's settings or a per-call change of them, so a step can never read a stale setting.
What it derives and keeps (plans, rows, weights) goes to the model's one
:class:`~tlfsd_torch.tlfsd.memo.Memo` through :meth:`Problem.cached`.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import torch

from ..config import TLFSDConfig
from ..quadratic.coordinates import coordinate_stencil
from ..quadratic.objective import Stencil
from .encoding import Encoding
from .memo import Memo
from .state import FittedState

__all__ = ["Problem"]


@dataclass(frozen=True, eq=False)
class Problem:
    """The fitted state, the settings and the memo of one model.

    Attributes
    ----------
    state : FittedState
    config : TLFSDConfig
    memo : Memo
    """

    state: FittedState
    config: TLFSDConfig
    memo: Memo

    def cached(self, key: Hashable, build: Callable[[], Any], *, per_config: bool = True) -> Any:
        """``build()``, kept in the memo under this state and (``per_config``) these settings.

        ``per_config=False``: a value that depends on the fitted state alone (it is kept across
        changes of the settings).
        """
        return self.memo.get(self.state, self.config if per_config else None, key, build)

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
