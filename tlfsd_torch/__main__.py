"""``python -m tlfsd_torch``: the command line (:mod:`tlfsd_torch.cli`): demo, paper, fit, reproduce, export."""

from __future__ import annotations

import sys

from .cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
