"""Wall time of the margins of ``studies/panda_tracking.toml``, in seconds and in ``pin.aba`` calls.

:func:`~adaptive_ctrl.studies.robustness.margins` on the Panda study (controller (a), 49
parameters adapted, 2 s at 1 kHz): the nominal run, every axis bisected (``--steps`` after its
cap), the corners of the typical uncertainty set and the linear estimate, on a process pool of
``--workers``. Prints the wall time, the number of simulations, and the wall time per simulation,
each also as a multiple of one ``pin.aba`` call on the Panda (fingers locked) timed in the same
process before and after the run (the mean of the two is the unit); and the linear estimate's
own time.

Run: ``python benchmarks/bench_margins.py [--steps 5] [--workers N] [--executor process]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from adaptive_ctrl.studies import Study
from adaptive_ctrl.studies.robustness import linear_estimate, margins

sys.path.insert(0, str(Path(__file__).parent))
from bench_controller import ready  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def unit_us(aba, calls: int = 5000) -> float:
    """One pin.aba(panda) call [us], the median of five timed blocks."""
    blocks = []
    for _ in range(5):
        start = time.perf_counter_ns()
        for _ in range(calls):
            aba()
        blocks.append((time.perf_counter_ns() - start) / calls / 1e3)
    return float(np.median(blocks))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5, help="bisection steps per axis")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    parser.add_argument("--executor", default="process", choices=("process", "serial", "dask"))
    args = parser.parse_args()
    aba = ready()
    study = Study.from_toml(ROOT / "studies" / "panda_tracking.toml")
    before = unit_us(aba)
    start = time.perf_counter()
    report = margins(
        study,
        steps=args.steps,
        workers=args.workers,
        executor=args.executor,
        progress=False,
        linear=False,
    )
    wall = time.perf_counter() - start
    start = time.perf_counter()
    radii = linear_estimate(study, [p for _, p in report.uncertainty.corners()])
    linear = time.perf_counter() - start
    after = unit_us(aba)
    unit = 0.5 * (before + after)
    print(f"one pin.aba(panda): {unit:.2f} us (before {before:.2f}, after {after:.2f})")
    per_run = wall / report.simulations
    print(
        f"margins of {study.name}, {args.steps} steps, executor {args.executor}: "
        f"{report.simulations} simulations in {wall:.1f} s ({wall / unit * 1e6:.3g} aba calls); "
        f"{per_run:.2f} s per simulation ({per_run / unit * 1e6:.3g} aba calls)"
    )
    print(
        f"linear estimate at the {len(radii)} corners: {linear:.1f} s "
        f"({linear / unit * 1e6:.3g} aba calls); largest radius {max(radii):.6f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
