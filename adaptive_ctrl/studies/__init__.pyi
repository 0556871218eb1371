"""The public names of :mod:`adaptive_ctrl.studies`, imported lazily (see ``__init__.py``)."""

from .presets import (
    ANY_ARM_CONTROLLERS as ANY_ARM_CONTROLLERS,
    FIXED_BASE_ARMS as FIXED_BASE_ARMS,
    PAPER_Q0 as PAPER_Q0,
    any_arm_study as any_arm_study,
    paper_study as paper_study,
)
from .robustness import (
    MarginsReport as MarginsReport,
    bisect_margin as bisect_margin,
    linear_estimate as linear_estimate,
    margins as margins,
)
from .schema import (
    study_json_schema as study_json_schema,
)
from .study import BuiltStudy as BuiltStudy, Study as Study, write_atomic as write_atomic
from .sweeps import (
    Sweep as Sweep,
    SweepRun as SweepRun,
    any_arm_figure as any_arm_figure,
    any_arm_sweep as any_arm_sweep,
    any_arm_table as any_arm_table,
    count_stored as count_stored,
    load_security as load_security,
    noise_figures as noise_figures,
    noise_sensitivity as noise_sensitivity,
    noise_summary as noise_summary,
    run_studies as run_studies,
    run_sweep as run_sweep,
)
from .tables import (
    compare_paper as compare_paper,
    identical_runs as identical_runs,
    iter_flat_metrics as iter_flat_metrics,
    paper_table_markdown as paper_table_markdown,
    parameter_metrics as parameter_metrics,
    summary_metrics as summary_metrics,
)
