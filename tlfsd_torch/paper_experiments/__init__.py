"""The TLFSD paper's experiments (Hertel and Ahmadzadeh, IROS 2021) on its own data, ``../shared/data``.

Each module has ``run(out_dir="out", data_dir=None, *, figure=True) -> ExperimentResult``:

- :mod:`.reaching`: Fig. 1, successful-only vs both sets around an unseen obstacle;
- :mod:`.curves`: Fig. 2(a), successful-only, failed-only and both;
- :mod:`.pushing`: Fig. 2(b)-(c), TLFSD with 3 failed + 1 successful vs GMM/GMR-wEM;
- :mod:`.writing`: Fig. 2(d) and Table I, TLFSD vs DMP and LTE (SSE, SEA, CRV).

The scripts in ``examples/`` and :func:`tlfsd_torch.paper.run_all` are thin wrappers around them.
"""

from . import curves, pushing, reaching, writing
from .common import Claim, DataMissing, ExperimentResult

#: name -> run function, in the paper's order
EXPERIMENTS = {
    "reaching_obstacle_2d": reaching.run,
    "curves_2d": curves.run,
    "pushing_2d": pushing.run,
    "writing_2d": writing.run,
}

__all__ = ["EXPERIMENTS", "Claim", "DataMissing", "ExperimentResult", "reaching", "curves", "pushing", "writing"]
