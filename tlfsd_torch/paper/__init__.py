"""The TLFSD paper's experiments (Hertel and Ahmadzadeh, IROS 2021) on its own data, ``../shared/data``.

Each experiment module has ``run(out_dir="out", data_dir=None, *, figure=True) -> ExperimentResult``:

- :mod:`.reaching`: Fig. 1, successful-only vs both sets around an unseen obstacle;
- :mod:`.curves`: Fig. 2(a), successful-only, failed-only and both;
- :mod:`.pushing`: Fig. 2(b)-(c), TLFSD with 3 failed + 1 successful vs GMM/GMR-wEM;
- :mod:`.writing`: Fig. 2(d) and Table I, TLFSD vs DMP and LTE (SSE, SEA, CRV).

:mod:`.data` loads the paper's demonstration sets; :mod:`.report` runs them all
(``python -m tlfsd_torch paper``, :func:`run_all`) and writes ``paper_results.md``. The scripts in
``examples/`` are thin wrappers around the experiment modules.
"""

from . import curves, data, pushing, reaching, writing
from .common import Claim, DataMissing, ExperimentResult
from .report import EXPERIMENTS, main, run_all, write_report

__all__ = ["EXPERIMENTS", "Claim", "DataMissing", "ExperimentResult", "run_all", "write_report", "main",
           "reaching", "curves", "pushing", "writing", "data"]
