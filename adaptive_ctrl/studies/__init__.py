"""Studies: one run described in a TOML file, the bundled ones, their metrics, and sweeps of them.

The top layer below the command line. :class:`Study` is the whole description of one run,
validated by the pydantic models of :mod:`~adaptive_ctrl.studies.schema` and built into the
objects of the layers below; :func:`paper_study` and :func:`any_arm_study` are the bundled ones;
:func:`summary_metrics` and :func:`compare_paper` the metrics and the paper's table;
:func:`run_sweep` runs a grid of studies on a process pool or a Dask cluster, each finished run
stored as it completes.
"""

import lazy_loader

# The names listed in __init__.pyi, imported when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
