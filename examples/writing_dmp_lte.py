"""Paper Fig. 2(d) and Table I: SSE (mean form), SEA and CRV of TLFSD, DMP and LTE against the successful writing demo.

Thin wrapper around :func:`tlfsd_torch.paper.writing.run` (also run by ``python -m tlfsd_torch paper``).
Reads the paper data from ../shared/data (or $TLFSD_DATA), prints the table and the claims, writes
``out/writing_dmp_lte.png``. Without the data it says so and exits 0.

    OMP_NUM_THREADS=1 .venv/bin/python examples/writing_dmp_lte.py [--out OUT] [--data DIR]
"""

import sys

from tlfsd_torch.paper import writing
from tlfsd_torch.paper.common import run_example

if __name__ == "__main__":
    sys.exit(run_example(writing.run, doc=__doc__))
