"""Paper Fig. 1: TLFSD from successful demos only vs successful + failed, around an obstacle it never sees.

Thin wrapper around :func:`tlfsd_torch.paper.reaching.run` (also run by ``python -m tlfsd_torch paper``).
Reads the paper data from ../shared/data (or $TLFSD_DATA), prints the table and the claims, writes
``out/reaching_obstacle.png``. Without the data it says so and exits 0.

    OMP_NUM_THREADS=1 .venv/bin/python examples/reaching_obstacle.py [--out OUT] [--data DIR]
"""

import sys

from tlfsd_torch.paper import reaching
from tlfsd_torch.paper.common import run_example

if __name__ == "__main__":
    sys.exit(run_example(reaching.run, doc=__doc__))
