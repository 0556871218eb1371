"""Cost of ControlLoop.step around controller (a)'s step, as a multiple of one ``pin.aba`` call.

For paper_2dof (the paper's study) and the Panda (fingers locked, masses adapted), with the
compiled step:

* the loop's own step-time statistics (``loop.timing()``: median, p99, max, overruns of 1 ms)
  over a closed loop of ``--steps`` samples on the package's plant, driven by hand as an
  external simulator would be, in microseconds and in ``pin.aba(panda)`` calls (the unit timed
  in the same process, just before and after the run, median of the two);
* the loop's overhead per step: ``ControlLoop.step`` minus ``controller.step`` on the same
  samples (reading checks, the reference, the saturation, the log, the clock), timed in
  interleaved blocks of the two and of ``pin.aba`` calls, the ratio taken per block, median
  over blocks.

Run: ``python benchmarks/bench_loop.py [--blocks 15] [--calls 200] [--steps 2000]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import adaptive_ctrl as ac
from adaptive_ctrl.sim.simulator import _stable_substeps

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_controller import _case, ready  # noqa: E402

T = 1e-3


def unit_us(aba, calls: int = 5000) -> float:
    """One pin.aba(panda) call [us], the median of five timed blocks."""
    clock = time.perf_counter_ns
    blocks = []
    for _ in range(5):
        start = clock()
        for _ in range(calls):
            aba()
        blocks.append((clock() - start) / calls / 1e3)
    return float(np.median(blocks))


def _trajectory(name: str, arm: ac.Arm) -> ac.Trajectory:
    if name == "paper_2dof":
        return ac.PaperTrajectory()
    q0 = arm.neutral() + 0.3 * np.clip(arm.upper - arm.lower, 0, 2)
    q0 = np.clip(q0, arm.lower + 0.1, arm.upper - 0.1)
    return ac.Sinusoids(q0, 0.2, 0.25)


def closed_loop(name: str, steps: int) -> ac.LoopTiming:
    """The loop's statistics over a closed loop on the package's plant."""
    controller, samples = _case(name, "masses", False, "numba")
    arm = controller.model.arm
    actuator = controller.actuator
    trajectory = _trajectory(name, arm)
    plant = ac.Plant(arm, actuator)
    substeps = _stable_substeps(actuator, T)
    loop = ac.ControlLoop(controller, trajectory, rate=1.0 / T)
    n = arm.n
    q0 = [1.6 - np.pi / 4, 1 - np.pi / 6] if name == "paper_2dof" else trajectory.evaluate(0, 0)[0]
    x = np.concatenate((q0, trajectory.evaluate(0.0, 1)[1], np.zeros(n)))
    for k in range(steps):
        t = k * T
        u = loop.step(t, x[:n], x[n : 2 * n])
        x = plant.rk4_applied(t, x, u, T / substeps, substeps)
    return loop.timing()


def _recorded(name: str, calls: int):
    """A controller, its trajectory and a closed-loop run of calls + 1 samples (simulate)."""
    controller, _ = _case(name, "masses", False, "numba")
    arm = controller.model.arm
    trajectory = _trajectory(name, arm)
    initial = {"q": [1.6 - np.pi / 4, 1 - np.pi / 6]} if name == "paper_2dof" else None
    run = ac.simulate(
        arm, controller.actuator, controller, trajectory, duration=calls * T,
        initial_state=initial, progress=False,
    )  # fmt: skip
    return controller, trajectory, run


def overhead(name: str, blocks: int, calls: int, aba) -> dict[str, float]:
    """Median over blocks of (loop step - controller step) / aba, and the two medians [us].

    Both replay the same recorded closed loop from its first sample, so that the controller
    takes the same states in both (a fresh loop per block; its first call, the reset, is not
    timed).
    """
    controller, trajectory, run = _recorded(name, calls)
    order = controller.reference_order
    readings = [(float(run.t[k]), run.q[k].copy(), run.q_dot[k].copy()) for k in range(len(run))]
    inputs = [
        (t, ac.Measurement(q, q_dot), ac.Reference.from_trajectory(trajectory, t, order))
        for t, q, q_dot in readings
    ]
    clock = time.perf_counter_ns
    ratios, loops, steps = [], [], []
    for _ in range(blocks):
        loop = ac.ControlLoop(controller, trajectory, rate=1.0 / T)
        loop.step(*readings[0])
        a = []
        for t, q, q_dot in readings[1:]:
            start = clock()
            loop.step(t, q, q_dot)
            a.append(clock() - start)
        t, meas, ref = inputs[0]
        controller.reset(t, meas, ref)
        controller.step(t, meas, ref, T)
        b = []
        for t, meas, ref in inputs[1:]:
            start = clock()
            controller.step(t, meas, ref, T)
            b.append(clock() - start)
        start = clock()
        for _ in range(5 * calls):
            aba()
        unit = (clock() - start) / (5 * calls)
        loops.append(float(np.median(a)) / 1e3)
        steps.append(float(np.median(b)) / 1e3)
        ratios.append((float(np.median(a)) - float(np.median(b))) / unit)
    return {
        "loop_us": float(np.median(loops)),
        "step_us": float(np.median(steps)),
        "ratio": float(np.median(ratios)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--blocks", type=int, default=15)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    aba = ready()
    print(f"one pin.aba(panda): {unit_us(aba):.2f} us")
    print(f"closed loop on the package's plant, {args.steps} samples at 1 kHz, controller (a):")
    print(
        f"{'case':<12s} {'median':>14s} {'p99':>14s} {'max':>16s} {'overruns':>9s} "
        f"{'first [ms]':>10s}   (us and x aba)"
    )
    for name in ("paper_2dof", "panda"):
        before = unit_us(aba)
        timing = closed_loop(name, args.steps)
        unit = 0.5 * (before + unit_us(aba))

        def show(seconds: float, unit: float = unit) -> str:
            return f"{seconds * 1e6:6.1f} ({seconds * 1e6 / unit:5.1f})"

        print(
            f"{name:<12s} {show(timing.median):>14s} {show(timing.p99):>14s} "
            f"{show(timing.max):>16s} {timing.overruns:9d} {timing.first * 1e3:10.1f}"
        )
    print("overhead of ControlLoop.step over controller.step, interleaved blocks:")
    print(f"{'case':<12s} {'loop [us]':>9s} {'step [us]':>9s} {'overhead x aba':>15s}")
    for name in ("paper_2dof", "panda"):
        figures = overhead(name, args.blocks, args.calls, aba)
        print(
            f"{name:<12s} {figures['loop_us']:9.1f} {figures['step_us']:9.1f} "
            f"{figures['ratio']:15.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
