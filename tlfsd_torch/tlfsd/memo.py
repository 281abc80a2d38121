"""The one memo of a model: values derived from its fitted state, built once and kept.

A reproduction needs things that depend on the fitted state and the settings but not on the
constraint values: the plans (factorisations and affine bases per constraint index set), the
penalty reference, the clearance's per-mode rows, the demo cover of the mode test, the default
coordinate weights. :class:`Memo` keeps them, keyed by

- the fitted state, by identity: a new fit, a load or a conversion is a new state, and the first
  lookup under it drops everything;
- a *scope*: a :class:`~tlfsd_torch.config.TLFSDConfig` (by value: it is frozen and hashable), or
  ``None`` for what depends on the state alone (it survives a change of settings);
- a key within the scope (the constraint indices, a name).

A per-call setting (``reproduce(..., failure_strength=0.5)``) is a config of its own, so its
plans are kept like the model's; the least recently used of more than :data:`MAX_CONFIGS`
configs is dropped, which bounds the memory whatever the calls.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

__all__ = ["Memo", "MAX_CONFIGS"]

#: configs (settings) whose derived values are kept at once, besides the state-only scope
MAX_CONFIGS = 8


class Memo:
    """Derived values of one fitted state, per scope (module docstring)."""

    def __init__(self) -> None:
        self._state: Any = None
        self._scopes: OrderedDict[Hashable, dict[Hashable, Any]] = OrderedDict()

    def get(self, state: Any, scope: Hashable, key: Hashable, build: Callable[[], Any]) -> Any:
        """The value of ``key`` in ``scope`` (a config, or ``None``) for ``state``, built by
        ``build()`` when absent."""
        if self._state is not state:
            self._state, self._scopes = state, OrderedDict()
        entries = self._scopes.get(scope)
        if entries is None:
            entries = self._scopes[scope] = {}
            configs = [s for s in self._scopes if s is not None]
            if len(configs) > MAX_CONFIGS:
                del self._scopes[configs[0]]
        else:
            self._scopes.move_to_end(scope)
        if key not in entries:
            entries[key] = build()
        return entries[key]

    def clear(self) -> None:
        """Forget everything (the fitted state changed)."""
        self._state, self._scopes = None, OrderedDict()

    def __len__(self) -> int:
        """Number of values kept, over every scope."""
        return sum(len(e) for e in self._scopes.values())
