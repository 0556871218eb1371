"""Cost of one digital step of controller (a), beside the cost of the Pinocchio calls it makes.

For paper_2dof (the paper's study) and panda (all 49 parameters adapted, gyroscopic extension on,
and masses only), the median over repeats of one ``ObserverBacksteppingController.step`` at a
state taken from a short closed-loop run, beside the time of replaying exactly the Pinocchio calls
that one step makes (recorded by wrapping the ``pinocchio`` functions for one step), and their
ratio, measured in the same run, and the step as a multiple of one ``pin.aba`` call on the Panda
(fingers locked), timed interleaved with the steps. The target is 100 us for panda (a 1 kHz loop
with ten times headroom).

Run: ``python benchmarks/bench_controller.py [--repeats 7] [--calls 300]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import pinocchio as pin

import adaptive_ctrl as ac


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"numpy {np.__version__}, pinocchio {pin.__version__}"
    )


def _case(name: str, adapted: str, gyroscopic: bool):
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.paper(arm.n)
    if name == "paper_2dof":
        controller = ac.ObserverBacksteppingController(
            model,
            actuator,
            ac.BacksteppingGains.paper(),
            initial=ac.ObserverInitialState.paper(),
            observer="paper",
        )
        trajectory = ac.PaperTrajectory()
        initial = {"q": [1.6 - np.pi / 4, 1 - np.pi / 6]}
    else:
        nominal = model.true_parameters() * 1.2
        controller = ac.ObserverBacksteppingController(  # the gains of BacksteppingGains.for_arm
            model, actuator, adapted=adapted, theta_nominal=nominal, gyroscopic=gyroscopic
        )
        q0 = arm.neutral() + 0.3 * np.clip(arm.upper - arm.lower, 0, 2)
        q0 = np.clip(q0, arm.lower + 0.1, arm.upper - 0.1)
        trajectory = ac.Sinusoids(q0, 0.2, 0.25)
        initial = None
    result = ac.simulate(
        arm, actuator, controller, trajectory, duration=0.05, initial_state=initial, progress=False
    )
    # Two consecutive samples, alternated, so that no step can reuse the previous one's
    # kinematics (every step of a real loop sees a new q).
    samples = []
    for k in (len(result) - 2, len(result) - 1):
        meas = ac.Measurement(result.q[k], result.q_dot[k])
        ref = ac.Reference.from_trajectory(trajectory, float(result.t[k]), 3)
        samples.append((float(result.t[k]), meas, ref))
    return controller, samples


def _aba_panda():
    """One pin.aba call on the Panda (fingers locked) at a fixed random state: the unit."""
    arm = ac.load_arm("panda")
    model, data = arm.model, arm.model.createData()
    rng = np.random.default_rng(0)
    q = arm.to_pinocchio(arm.random_configuration(rng))
    v, tau = rng.normal(size=arm.n), rng.normal(size=arm.n)
    return lambda: pin.aba(model, data, q, v, tau)


def _time_steps(controller, inputs, calls: int, repeats: int, aba) -> tuple[float, float]:
    """Median step time [us] and median ratio to one pin.aba(panda), timed interleaved."""
    state = controller.state.copy()
    samples, ratios = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(calls):
            t, meas, ref = inputs[i % 2]
            controller.state = state
            controller.step(t, meas, ref, 1e-3)
        step = (time.perf_counter() - start) / calls
        start = time.perf_counter()
        for _ in range(10 * calls):
            aba()
        unit = (time.perf_counter() - start) / (10 * calls)
        samples.append(step * 1e6)
        ratios.append(step / unit)
    controller.state = state
    return float(np.median(samples)), float(np.median(ratios))


def _pinocchio_calls(controller, inputs, repeats: int) -> tuple[float, int]:
    """Record the Pinocchio calls of one step, then time replaying exactly those calls [us]."""
    import adaptive_ctrl.nonminimal as nonminimal

    recorded: list[tuple[object, tuple]] = []
    originals: dict[tuple[object, str], object] = {}

    def wrap(fn):
        def recorder(*args, **kwargs):
            recorded.append((fn, args))
            return fn(*args, **kwargs)

        return recorder

    for namespace in (pin, nonminimal):
        for attr, value in list(vars(namespace).items()):
            if (
                callable(value)
                and type(value).__name__ == "function"
                and (getattr(value, "__module__", "") or "").startswith("pinocchio")
            ):
                originals[(namespace, attr)] = value
                setattr(namespace, attr, wrap(value))
    state = controller.state.copy()
    try:
        t, meas, ref = inputs[0]
        controller.state = state
        controller.step(*inputs[1][:3], 1e-3)  # the same state at the other sample first
        recorded.clear()
        controller.state = state
        controller.step(t, meas, ref, 1e-3)
    finally:
        for (namespace, attr), value in originals.items():
            setattr(namespace, attr, value)
        controller.state = state
    calls = [
        (fn, tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args))
        for fn, args in recorded
    ]
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(200):
            for fn, args in calls:
                fn(*args)  # type: ignore[operator]
        samples.append((time.perf_counter() - start) / 200 * 1e6)
    return float(np.median(samples)), len(calls)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    print("controller (a): one digital step")
    print(f"machine: {_machine()}")
    cases = [
        ("paper_2dof", "masses", False, "paper's study, masses adapted"),
        ("panda", "masses", False, "masses adapted"),
        ("panda", "all", True, "all 49 parameters, gyroscopic on"),
    ]
    print(
        f"{'robot':<12s} {'case':<36s} {'step [us]':>10s} {'x aba(panda)':>12s} "
        f"{'pinocchio [us]':>14s} {'calls':>6s} {'step/pin':>9s}"
    )
    aba = _aba_panda()
    for name, adapted, gyro, label in cases:
        controller, inputs = _case(name, adapted, gyro)
        step_us, step_aba = _time_steps(controller, inputs, args.calls, args.repeats, aba)
        pin_us, pin_calls = _pinocchio_calls(controller, inputs, args.repeats)
        print(
            f"{name:<12s} {label:<36s} {step_us:10.1f} {step_aba:12.1f} {pin_us:14.1f} "
            f"{pin_calls:6d} {step_us / pin_us:9.1f}"
        )
    print("target: <= 100 us for panda (1 kHz with ten times headroom)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
