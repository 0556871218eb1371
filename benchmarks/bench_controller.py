"""Cost of one digital step of controllers (a) and (b), as a multiple of one ``pin.aba`` call.

For paper_2dof (the paper's study) and the Panda (fingers locked; masses adapted, and all 49
parameters with the gyroscopic term), with the compiled step (``kernel="numba"``) and the numpy
oracle (``kernel="numpy"``): the median step time, its ratio to one ``pin.aba`` call on the Panda
timed in the same process (blocks of steps and blocks of aba calls interleaved, the ratio taken
per block, median over blocks), the 99th percentile of single-step times over their median, and
the Python memory blocks a step leaves behind (the returned u is dropped; 0 means the step keeps
nothing).

Run: ``python benchmarks/bench_controller.py [--blocks 15] [--calls 200]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from typing import Any

import numpy as np
import pinocchio as pin

import adaptive_ctrl as ac
from adaptive_ctrl.control import compiled

TARGETS = {  # case -> the compiled step's target, in pin.aba(panda) calls
    "paper_2dof": 5.0,
    "panda, masses": 10.0,
    "panda, all + gyro": 12.0,
}


def machine() -> str:
    """The processor, core count and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numba

    return (
        f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy "
        f"{np.__version__}, pinocchio {pin.__version__}, numba {numba.__version__}"
    )


def aba_panda():
    """One pin.aba call on the Panda (fingers locked) at a fixed random state: the unit."""
    arm = ac.load_arm("panda")
    model, data = arm.model, arm.model.createData()
    rng = np.random.default_rng(0)
    q = arm.to_pinocchio(arm.random_configuration(rng))
    v, tau = rng.normal(size=arm.n), rng.normal(size=arm.n)
    return lambda: pin.aba(model, data, q, v, tau)


def _case(name: str, adapted: str, gyroscopic: bool, kernel: str, sensing: bool = False):
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.paper(arm.n)
    cls = ac.TorqueSensingBacksteppingController if sensing else ac.ObserverBacksteppingController
    if name == "paper_2dof":
        controller = cls(
            model, actuator, ac.BacksteppingGains.paper(), initial=ac.ObserverInitialState.paper(),
            observer="paper", friction="none", kernel=kernel,
        )  # fmt: skip
        trajectory = ac.PaperTrajectory()
        initial = {"q": [1.6 - np.pi / 4, 1 - np.pi / 6]}
    else:
        nominal = model.true_parameters() * 1.2
        controller = cls(  # the gains of BacksteppingGains.for_arm
            model, actuator, adapted=adapted, theta_nominal=nominal, gyroscopic=gyroscopic,
            kernel=kernel,
        )  # fmt: skip
        q0 = arm.neutral() + 0.3 * np.clip(arm.upper - arm.lower, 0, 2)
        q0 = np.clip(q0, arm.lower + 0.1, arm.upper - 0.1)
        trajectory = ac.Sinusoids(q0, 0.2, 0.25)
        initial = None
    sensors = ac.Sensors(tau=ac.Channel()) if sensing else None
    result = ac.simulate(
        arm, actuator, controller, trajectory, duration=0.05, initial_state=initial,
        sensors=sensors, progress=False,
    )  # fmt: skip
    # Two consecutive samples, alternated, so that no step sees the previous one's q.
    samples = []
    for k in (len(result) - 2, len(result) - 1):
        tau = result.tau[k] if sensing else None
        meas = ac.Measurement(result.q[k], result.q_dot[k], tau)
        ref = ac.Reference.from_trajectory(trajectory, float(result.t[k]), 3)
        samples.append((float(result.t[k]), meas, ref))
    return controller, samples


def time_steps(controller, samples, blocks: int, calls: int, aba) -> dict[str, float]:
    """Median step [us], median ratio to aba over interleaved blocks, p99 / median."""
    state = controller.state.copy()
    clock = time.perf_counter_ns
    singles: list[int] = []
    ratios, medians = [], []
    for _ in range(blocks):
        block = []
        for i in range(calls):
            t, meas, ref = samples[i % 2]
            controller.state = state
            start = clock()
            controller.step(t, meas, ref, 1e-3)
            block.append(clock() - start)
        start = clock()
        for _ in range(5 * calls):
            aba()
        unit = (clock() - start) / (5 * calls)
        median = float(np.median(block))
        medians.append(median / 1e3)
        ratios.append(median / unit)
        singles.extend(block)
    controller.state = state
    all_steps = np.array(singles, dtype=float)
    return {
        "us": float(np.median(medians)),
        "ratio": float(np.median(ratios)),
        "p99": float(np.percentile(all_steps, 99) / np.median(all_steps)),
    }


def aba_jitter(aba, samples: int = 20000) -> float:
    """p99 over median of the time of 10 consecutive pin.aba calls (a step's order of size)."""
    clock = time.perf_counter_ns
    times = []
    for _ in range(samples):
        start = clock()
        for _ in range(10):
            aba()
        times.append(clock() - start)
    return float(np.percentile(times, 99) / np.median(times))


def retained_blocks(controller, samples, steps: int = 2000) -> float:
    """Python memory blocks a step leaves allocated (its u dropped), per step."""
    state = controller.state.copy()
    t, meas, ref = samples[0]
    for _ in range(50):
        controller.state = state
        controller.step(t, meas, ref, 1e-3)
    before = sys.getallocatedblocks()
    for _ in range(steps):
        controller.state = state
        controller.step(t, meas, ref, 1e-3)
    after = sys.getallocatedblocks()
    controller.state = state
    return (after - before) / steps


def ready() -> Any:
    """Load (or compile) the kernel, print it and the machine; return the aba(panda) timer."""
    start = time.perf_counter()
    compiled.warmup(quiet=True)
    print(f"kernel ready in {time.perf_counter() - start:.1f} s ({compiled.cache_folder()})")
    print(f"machine: {machine()}")
    return aba_panda()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--blocks", type=int, default=15)
    parser.add_argument("--calls", type=int, default=200)
    args = parser.parse_args()
    aba = ready()
    start = time.perf_counter()
    for _ in range(20000):
        aba()
    print(f"one pin.aba(panda): {(time.perf_counter() - start) / 20000 * 1e6:.2f} us (quiet run)")
    print(
        f"the machine's own jitter: p99 / median of {aba_jitter(aba):.2f} for 10 aba calls in a row"
    )
    cases = [
        ("paper_2dof", "paper_2dof", "masses", False, False),
        ("panda, masses", "panda", "masses", False, False),
        ("panda, all + gyro", "panda", "all", True, False),
        ("panda, masses, (b)", "panda", "masses", False, True),
    ]
    print(
        f"{'case':<20s} {'kernel':<6s} {'step [us]':>9s} {'x aba':>7s} {'target':>7s} "
        f"{'p99/med':>8s} {'kept/step':>9s}"
    )
    for label, name, adapted, gyro, sensing in cases:
        for kernel in ("numba", "numpy"):
            controller, samples = _case(name, adapted, gyro, kernel, sensing)
            calls = args.calls if kernel == "numba" else max(20, args.calls // 10)
            figures = time_steps(controller, samples, args.blocks, calls, aba)
            kept = retained_blocks(controller, samples, 2000 if kernel == "numba" else 200)
            target = TARGETS.get(label) if kernel == "numba" else None
            print(
                f"{label:<20s} {kernel:<6s} {figures['us']:9.1f} {figures['ratio']:7.1f} "
                f"{'' if target is None else f'{target:g}':>7s} {figures['p99']:8.2f} "
                f"{kept:9.2f}"
            )
    print("targets (compiled step): the ratios above; p99 within 2x of the median")
    return 0


if __name__ == "__main__":
    sys.exit(main())
