"""Virtual clinical trials: a population × devices → a manifest → sharded cases on an Executor → Parquet → report.

Public API
----------
:func:`load_spec`
    Read and validate a trial spec (``models/trials/*.toml``; built-ins ``demo`` and ``vct-derma-sweep``).
:func:`plan_trial`
    Write the run folder's manifest (one row per case, seeds, resolved parameters) before anything runs.
:func:`run_trial`
    Run or resume the cases on the process pool (default), a Dask cluster or serially.
:func:`trial_status`, :func:`read_results`
    Progress and the result rows (a :class:`pyarrow.Table`).
:func:`write_report`
    Markdown summary, plots, contact sheet, best device per subgroup with bootstrap intervals.
"""

from .engine import make_executor, run_trial
from .manifest import plan_trial
from .report import write_report
from .results import read_results, trial_status
from .spec import TrialSpec, load_spec, spec_from_dict

__all__ = [
    "TrialSpec",
    "load_spec",
    "spec_from_dict",
    "plan_trial",
    "run_trial",
    "trial_status",
    "read_results",
    "write_report",
    "make_executor",
]
