"""Old module names, kept importable for a while after the package was arranged in wings.

``import tlfsd_torch.solver`` (and ``from tlfsd_torch.solver import ...``) gives the module that
now lives at ``tlfsd_torch.quadratic.solver``, the same object, with a :class:`DeprecationWarning`
naming the new place. :data:`RENAMED` is the whole list; a submodule of a renamed package follows
its package (``tlfsd_torch.testing.hazard`` -> ``tlfsd_torch.tasks.hazard``).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__all__ = ["RENAMED", "install"]

#: old module name -> new module name
RENAMED = {
    "tlfsd_torch.objective": "tlfsd_torch.quadratic.objective",
    "tlfsd_torch.constraints": "tlfsd_torch.quadratic.constraints",
    "tlfsd_torch.coordinates": "tlfsd_torch.quadratic.coordinates",
    "tlfsd_torch.solver": "tlfsd_torch.quadratic.solver",
    "tlfsd_torch.paper_experiments": "tlfsd_torch.paper",
    "tlfsd_torch.paper_data": "tlfsd_torch.paper.data",
    "tlfsd_torch.testing": "tlfsd_torch.tasks",
    "tlfsd_torch.lerobot_policy": "tlfsd_torch.policies.lerobot_policy",
    "tlfsd_torch.tlfsd.hazard": "tlfsd_torch.clearance.hazard",
    "tlfsd_torch.tlfsd.active_set": "tlfsd_torch.clearance.active_set",
    "tlfsd_torch.tlfsd.contact": "tlfsd_torch.clearance.contact",
}


def new_name(old: str) -> str | None:
    """The module ``old`` now is (``None`` where it was not renamed)."""
    if old in RENAMED:
        return RENAMED[old]
    for k, v in RENAMED.items():
        if old.startswith(k + "."):
            return v + old[len(k):]
    return None


class _Renamed(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old name first (before the path finder, which would load a second copy of a
    renamed package's submodule) and loads it as the new module itself."""

    def find_spec(self, fullname, path=None, target=None):
        if new_name(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        new = new_name(spec.name)
        warnings.warn(f"{spec.name} is now {new}; the old name will go in a later release",
                      DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass  # the new module ran when it was imported


def install() -> None:
    """Put the old names' finder first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Renamed) for f in sys.meta_path):
        sys.meta_path.insert(0, _Renamed())
