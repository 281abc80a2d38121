"""Paper Fig. 2(b)-(c): TLFSD with 3 failed + 1 successful vs GMM/GMR-wEM with 1 and 3 successful (drawer pushing).

Thin wrapper around :func:`tlfsd_torch.paper.pushing.run` (also run by ``python -m tlfsd_torch paper``).
Reads the paper data from ../shared/data (or $TLFSD_DATA), prints the table and the claims, writes
``out/pushing_wem.png``. Without the data it says so and exits 0.

    OMP_NUM_THREADS=1 .venv/bin/python examples/pushing_wem.py [--out OUT] [--data DIR]
"""

import sys

from tlfsd_torch.paper import pushing
from tlfsd_torch.paper.common import run_example

if __name__ == "__main__":
    sys.exit(run_example(pushing.run, doc=__doc__))
