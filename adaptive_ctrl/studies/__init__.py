"""Studies: one run described in a TOML file, the bundled ones, their metrics, and sweeps of them.

The top layer below the command line. :class:`Study` is the whole description of one run,
validated by the pydantic models of :mod:`~adaptive_ctrl.studies.schema` and built into the
objects of the layers below; :func:`paper_study` and :func:`any_arm_study` are the bundled ones;
:func:`summary_metrics` and :func:`compare_paper` the metrics and the paper's table;
:func:`run_sweep` runs a grid of studies on a process pool or a Dask cluster, each finished run
stored as it completes.
"""

from .presets import ANY_ARM_CONTROLLERS, FIXED_BASE_ARMS, PAPER_Q0, any_arm_study, paper_study
from .schema import study_json_schema
from .study import BuiltStudy, Study, write_atomic
from .sweeps import (
    Sweep,
    SweepRun,
    any_arm_figure,
    any_arm_sweep,
    any_arm_table,
    count_stored,
    noise_figures,
    noise_sensitivity,
    noise_summary,
    run_studies,
    run_sweep,
)
from .tables import (
    compare_paper,
    identical_runs,
    iter_flat_metrics,
    paper_table_markdown,
    parameter_metrics,
    summary_metrics,
)

__all__ = [
    "ANY_ARM_CONTROLLERS",
    "FIXED_BASE_ARMS",
    "PAPER_Q0",
    "BuiltStudy",
    "Study",
    "Sweep",
    "SweepRun",
    "any_arm_figure",
    "any_arm_study",
    "any_arm_sweep",
    "any_arm_table",
    "compare_paper",
    "count_stored",
    "identical_runs",
    "iter_flat_metrics",
    "noise_figures",
    "noise_sensitivity",
    "noise_summary",
    "paper_study",
    "paper_table_markdown",
    "parameter_metrics",
    "run_studies",
    "run_sweep",
    "study_json_schema",
    "summary_metrics",
    "write_atomic",
]
