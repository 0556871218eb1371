"""CPU time of the closed-loop simulator per control period, as a multiple of one ``pin.aba`` call.

Three figures, each beside one ``pin.aba`` call on the Panda (fingers locked) timed in the same
process right before and after it (the mean of the two is the unit):

* the paper's study, controller (a) (``paper_study("a")``: paper_2dof, 1 kHz, RK4 with one
  substep, the noisy and faulty torque sensor it does not read), CPU time per period;
* the Panda under computed torque (Kp = 400, Kd = 40, the paper's actuator on its 7 joints, a
  0.5 Hz sinusoid about a working pose, 1 kHz, RK4 with one substep), CPU time per period, with
  the plant's share (``Plant.rk4_applied`` timed alone on the run's states);
* ``adaptive-ctrl reproduce`` as a user runs it (a subprocess, with the kernel cache warm), wall
  time in units of the aba call.

Run: ``python benchmarks/bench_simulate.py [--repeats 3] [--duration 10] [--no-reproduce]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from adaptive_ctrl.control import ComputedTorque, compiled
from adaptive_ctrl.model import Actuator, NonMinimalModel, load_arm
from adaptive_ctrl.sim import Plant, Sinusoids, simulate
from adaptive_ctrl.studies import paper_study

sys.path.insert(0, str(Path(__file__).parent))
from bench_controller import aba_panda, machine  # noqa: E402

POSE = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])
TARGETS = {"paper study (a)": 15.0, "panda, computed torque": 12.0}
REPRODUCE_TARGET = 1e6


def aba_unit(aba, calls: int = 20000) -> float:
    """Mean time of one pin.aba(panda) call [s], CPU time."""
    start = time.process_time()
    for _ in range(calls):
        aba()
    return (time.process_time() - start) / calls


def timed(run, aba) -> tuple[float, float, object]:
    """CPU time of run() [s] and the aba unit around it [s], and run()'s value."""
    before = aba_unit(aba)
    start = time.process_time()
    value = run()
    cpu = time.process_time() - start
    return cpu, 0.5 * (before + aba_unit(aba)), value


def plant_period(plant: Plant, result, periods: int = 2000) -> float:
    """Median CPU time of one period of the plant (RK4, one substep) on the run's states [s]."""
    T = float(result.t[1] - result.t[0])
    x = np.concatenate((result.q, result.q_dot, result.tau), axis=1)
    rows = np.linspace(0, len(result) - 2, periods).astype(int)
    costs = []
    for k in rows:
        start = time.perf_counter()
        plant.rk4_applied(float(result.t[k]), x[k], result.u[k], T, 1)
        costs.append(time.perf_counter() - start)
    return statistics.median(costs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument("--no-reproduce", action="store_true", help="skip the reproduce figure")
    args = parser.parse_args()
    compiled.warmup(quiet=True)
    print(f"machine: {machine()}")
    aba = aba_panda()
    print(f"{'run':<26s} {'per period [us]':>15s} {'x aba':>7s} {'target':>7s}  notes")

    study = paper_study("a", duration=args.duration)
    ratios, periods_us = [], []
    for _ in range(args.repeats):
        arm_, actuator_, controller_, trajectory_, _, kwargs = study.build()

        def run(objects=(arm_, actuator_, controller_, trajectory_), kwargs=kwargs):
            return simulate(*objects, progress=False, **kwargs)

        cpu, unit, result = timed(run, aba)
        periods = len(result) - 1
        ratios.append(cpu / periods / unit)
        periods_us.append(cpu / periods * 1e6)
    label = "paper study (a)"
    print(
        f"{label:<26s} {statistics.median(periods_us):15.1f} {statistics.median(ratios):7.1f} "
        f"{TARGETS[label]:7g}  RK4 x {result.settings['substeps']}, kernel "
        f"{controller_.kernel}"
    )

    arm = load_arm("panda")
    model = NonMinimalModel(arm)
    actuator = Actuator.paper(arm.n)
    plant = Plant(arm, actuator)
    trajectory = Sinusoids(offset=POSE, amplitude=0.2, frequency=0.5)
    ratios, periods_us = [], []
    for _ in range(args.repeats):
        controller = ComputedTorque(model, actuator, Kp=400.0, Kd=40.0)
        cpu, unit, result = timed(
            lambda c=controller: simulate(
                arm, actuator, c, trajectory, duration=args.duration, plant=plant, progress=False
            ),
            aba,
        )
        periods = len(result) - 1
        ratios.append(cpu / periods / unit)
        periods_us.append(cpu / periods * 1e6)
    share = plant_period(plant, result) / (statistics.median(periods_us) * 1e-6)
    label = "panda, computed torque"
    print(
        f"{label:<26s} {statistics.median(periods_us):15.1f} {statistics.median(ratios):7.1f} "
        f"{TARGETS[label]:7g}  RK4 x {result.settings['substeps']}; the plant alone "
        f"{100 * share:.0f} %; max |e_q| {np.abs(result.e_q).max():.3g} rad"
    )

    if not args.no_reproduce:
        unit_before = aba_unit(aba)
        with tempfile.TemporaryDirectory() as out:
            command = [sys.executable, "-m", "adaptive_ctrl.cli", "reproduce", "--out", out]
            start = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True, env=dict(os.environ))
            wall = time.perf_counter() - start
        unit = 0.5 * (unit_before + aba_unit(aba))
        print(
            f"{'adaptive-ctrl reproduce':<26s} {'':>15s} {wall / unit:7.2g} "
            f"{REPRODUCE_TARGET:7.0e}  wall {wall:.1f} s for the whole command (aba units)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
