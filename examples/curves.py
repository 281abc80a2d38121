"""Paper Fig. 2(a): TLFSD from successful-only, failed-only and both demonstration sets, three constraints.

Thin wrapper around :func:`tlfsd_torch.paper.curves.run` (also run by ``python -m tlfsd_torch paper``).
Reads the paper data from ../shared/data (or $TLFSD_DATA), prints the table and the claims, writes
``out/curves.png``. Without the data it says so and exits 0.

    OMP_NUM_THREADS=1 .venv/bin/python examples/curves.py [--out OUT] [--data DIR]
"""

import sys

from tlfsd_torch.paper import curves
from tlfsd_torch.paper.common import run_example

if __name__ == "__main__":
    sys.exit(run_example(curves.run, doc=__doc__))
