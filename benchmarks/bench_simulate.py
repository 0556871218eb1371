"""Real-time factor of the closed-loop simulator, beside the cost of its ABA calls.

The run: Franka Panda (7 joints, fingers locked), computed torque (Kp = 400, Kd = 40), the
paper's actuator on every joint (tau_dot = -20 pi tau + 100 u, so 7 actuator states), a 0.5 Hz
sinusoid about a working pose, 10 s at 1 kHz, RK4 with 4 substeps (16 ABA calls per period).
The real-time factor is simulated time over wall time, median of 3 repeats; the target is 20x.

The floor: the same run's ABA calls timed bare (Pinocchio on the states the run visited), times
the number of calls, bounds what any Python loop around this integrator could reach.

Run: ``python benchmarks/bench_simulate.py [--repeats 3] [--duration 10]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np
import pinocchio as pin

from adaptive_ctrl.actuators import Actuator
from adaptive_ctrl.arm import load_arm
from adaptive_ctrl.controllers.baselines import ComputedTorque
from adaptive_ctrl.nonminimal import NonMinimalModel
from adaptive_ctrl.plant import Plant
from adaptive_ctrl.simulate import simulate
from adaptive_ctrl.trajectories import Sinusoids

TARGET = 20.0
POSE = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])


def _cpu_name() -> str:
    name = platform.processor()
    if name and name not in {"x86_64", "aarch64", "arm64"}:
        return name
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return name or platform.machine()


def _machine() -> None:
    print("machine")
    print(f"  processor      {_cpu_name()} ({platform.machine()})")
    print(f"  cpus           {os.cpu_count()}")
    print(f"  python         {platform.python_version()} ({platform.python_implementation()})")
    print(f"  numpy          {np.__version__}")
    print(f"  pinocchio      {pin.__version__}")
    print(f"  platform       {platform.platform()}")


def _aba_cost(plant: Plant, result, samples: int = 200, batch: int = 50) -> float:
    """Median wall time of one bare ABA call [s] on states of the run (batches of calls)."""
    model = plant.model
    data = model.createData()
    n = plant.n
    rows = np.linspace(0, len(result) - 1, samples).astype(int)
    q = np.ascontiguousarray(result.q[rows])
    q_dot = np.ascontiguousarray(result.q_dot[rows])
    net = np.ascontiguousarray(result.tau[rows] - plant.damping * result.q_dot[rows])
    aba = pin.aba
    conv = pin.Convention.WORLD  # the convention the plant uses
    per_call = []
    for i in range(samples):
        qi, vi, ti = q[i], q_dot[i], net[i]
        start = time.perf_counter()
        for _ in range(batch):
            aba(model, data, qi, vi, ti, conv)
        per_call.append((time.perf_counter() - start) / batch)
    assert n == q.shape[1]
    return statistics.median(per_call)


def _plant_cost(plant: Plant, result, substeps: int, periods: int = 2000) -> float:
    """Median wall time of integrating one period of the run's plant [s] (its own x, u).

    Timed as the digital loop calls it: ``plant.rk4_applied`` on the (saturated) logged input.
    """
    n = plant.n
    T = float(result.t[1] - result.t[0])
    h = T / substeps
    rows = np.linspace(0, len(result) - 2, periods).astype(int)
    x = np.concatenate((result.q, result.q_dot, result.tau), axis=1)
    u = np.array(result.u)
    advance = plant.rk4_applied
    costs = []
    for k in rows:
        t_k, x_k, u_k = float(result.t[k]), x[k], u[k]
        start = time.perf_counter()
        advance(t_k, x_k, u_k, h, substeps)
        costs.append(time.perf_counter() - start)
    assert x.shape[1] == 3 * n
    return statistics.median(costs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    parser.add_argument(
        "--substeps", type=int, default=4, help="RK4 steps per control period (1 is enough here)"
    )
    args = parser.parse_args()

    _machine()
    arm = load_arm("panda")
    model = NonMinimalModel(arm)
    actuator = Actuator.paper(arm.n)
    plant = Plant(arm, actuator)
    trajectory = Sinusoids(offset=POSE, amplitude=0.2, frequency=0.5)
    period, substeps = 1e-3, args.substeps

    walls = []
    result = None
    for _ in range(args.repeats):
        controller = ComputedTorque(model, actuator, Kp=400.0, Kd=40.0)
        start = time.perf_counter()
        result = simulate(
            arm, actuator, controller, trajectory, duration=args.duration,
            control_period=period, substeps=substeps, plant=plant, progress=False,
        )  # fmt: skip
        walls.append(time.perf_counter() - start)
    assert result is not None
    wall = statistics.median(walls)
    rtf = args.duration / wall
    periods = len(result) - 1
    calls = periods * substeps * 4
    aba = _aba_cost(plant, result)
    floor = calls * aba
    plant_period = _plant_cost(plant, result, substeps)

    print()
    print(
        f"run            panda, computed torque, paper actuator (7 states), "
        f"{args.duration:g} s at {1 / period:g} Hz, RK4 x {substeps} substeps"
    )
    print(f"  wall time      {wall:.3f} s (median of {args.repeats}: "
          + ", ".join(f"{w:.3f}" for w in walls) + ")")  # fmt: skip
    verdict = "met" if rtf >= TARGET else "NOT met"
    print(f"  real time      {rtf:.2f}x (target {TARGET:g}x: {verdict}, "
          f"ratio to target {rtf / TARGET:.2f})")  # fmt: skip
    print(f"  per period     {wall / periods * 1e6:.1f} us "
          f"(plant integration alone {plant_period * 1e6:.1f} us, "
          f"{100 * plant_period * periods / wall:.0f} %)")  # fmt: skip
    print(f"  tracking       max |e_q| = {np.abs(result.e_q).max():.3g} rad")
    print()
    print("ABA floor")
    print(f"  one ABA call   {aba * 1e6:.2f} us (median, bare pin.aba on the run's states)")
    print(f"  calls per run  {calls} ({substeps} substeps x 4 stages x {periods} periods)")
    print(f"  ABA time       {floor:.3f} s = {100 * floor / wall:.0f} % of the wall time")
    print(f"  bound          {args.duration / floor:.1f}x real time with every other cost at zero")
    print(f"  achieved/bound {rtf / (args.duration / floor):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
