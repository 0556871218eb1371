"""Cost of one evaluation of the non-minimal model, against the bare Pinocchio calls it needs.

Run with ``python benchmarks/bench_model.py`` (``--quick`` for a short run). For each robot it
prints the median over repeats of the mean time per call, in microseconds, of

(a) one model evaluation: J(q), J_dot(q, q_dot) and J^T M J at a new configuration,
(b) the second-order piece [d/dq (J_dot(q, x) w)] q_dot at a new configuration,
(c) the Pinocchio calls that (a) makes (static regressor, joint Jacobians), nothing else,

and the ratio (a)/(c) measured in the same run; then, for the Panda, J_dot for three more
velocity arguments at the same q, the pseudo-inverse, the block solve and the regressor.

Every timed call of (a) and (b) uses a configuration different from the previous call's, so that
the model's per-configuration cache never hits. No timing is asserted anywhere.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from adaptive_ctrl.model import NonMinimalModel, kinematic_model, load_arm

ROBOTS = ("paper_2dof", "double_pendulum", "ur5", "panda", "kinova", "xarm7")
POOL = 64  # distinct configurations cycled through


def median_us(fn: Callable[[int], object], calls: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean time of ``calls`` calls fn(k), in microseconds."""
    fn(0)  # warm up
    means = []
    for _ in range(repeats):
        start = time.perf_counter()
        for k in range(calls):
            fn(k)
        means.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(means)


def machine() -> str:
    """One line per fact about the machine and the software."""
    lines = [
        f"platform   {platform.platform()}",
        f"processor  {platform.processor() or platform.machine()}",
        f"cpus       {os.cpu_count()}",
        f"python     {sys.version.split()[0]}",
        f"numpy      {np.__version__}",
        f"pinocchio  {pin.__version__}",
    ]
    try:
        with open("/proc/cpuinfo") as fh:
            names = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        if names:
            lines.insert(2, f"cpu model  {names[0]}")
    except OSError:
        pass
    return "\n".join(lines)


def bench_robot(name: str, calls: int, repeats: int) -> dict[str, float]:
    """The three timings and their ratio for one robot."""
    arm = load_arm(name)
    model = NonMinimalModel(arm)
    n = arm.n
    rng = np.random.default_rng(0)
    qs = [arm.random_configuration(rng) for _ in range(POOL)]
    q_pins = [arm.to_pinocchio(q) for q in qs]
    vs = [rng.normal(size=n) for _ in range(POOL)]
    M = model.inertia(model.true_parameters())

    def evaluation(k: int) -> object:
        i = k % POOL
        J, J_dot = model.kinematics(qs[i], vs[i])
        return J, J_dot, M.congruence(J)

    def second(k: int) -> object:
        i = k % POOL
        return model.second_order(qs[i], vs[i], vs[i - 1], vs[i - 2])

    kin = kinematic_model(arm.model)
    data = kin.createData()

    def bare(k: int) -> object:
        pin.computeStaticRegressor(kin, data, q_pins[k % POOL])
        return pin.computeJointJacobians(kin, data)

    a = median_us(evaluation, calls, repeats)
    b = median_us(second, calls, repeats)
    c = median_us(bare, calls, repeats)
    return {"evaluation": a, "second_order": b, "pinocchio": c, "ratio": a / c}


def bench_panda_extras(calls: int, repeats: int) -> dict[str, float]:
    """J_dot for more x at one q, pseudo-inverse, block solve and regressor, for the Panda."""
    arm = load_arm("panda")
    model = NonMinimalModel(arm)
    rng = np.random.default_rng(1)
    qs = [arm.random_configuration(rng) for _ in range(POOL)]
    xs = [rng.normal(size=arm.n) for _ in range(POOL)]
    Js = [model.jacobian(q) for q in qs]
    Ms = [
        model.inertia(model.true_parameters() * rng.uniform(0.8, 1.2, model.n_parameters))
        for _ in range(POOL)
    ]
    bs = [rng.normal(size=model.dim) for _ in range(POOL)]
    theta = model.true_parameters()
    model.kinematics(qs[0], xs[0])

    def more_jdot(k: int) -> object:  # same q as the cached evaluation
        return model.jacobian_derivative(qs[0], xs[k % POOL])

    def three_jdots(k: int) -> object:
        i = k % POOL
        return model.jacobian_derivatives(qs[0], (xs[i], xs[i - 1], xs[i - 2]))

    return {
        "J_dot(q, x), q cached": median_us(more_jdot, calls, repeats),
        "3 x J_dot(q, x), one call": median_us(three_jdots, calls, repeats),
        "pseudo_inverse(J)": median_us(
            lambda k: model.pseudo_inverse(Js[k % POOL]), calls, repeats
        ),
        "BlockDiagonal.solve": median_us(
            lambda k: Ms[k % POOL].solve(bs[k % POOL]), calls, repeats
        ),
        "BlockDiagonal.dot": median_us(lambda k: Ms[k % POOL].dot(bs[k % POOL]), calls, repeats),
        "inertia(theta)": median_us(lambda k: model.inertia(theta), calls, repeats),
        "regressor(a)": median_us(lambda k: model.regressor(bs[k % POOL]), calls, repeats),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the machine, then the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="calls per repeat (>= 1000)")
    parser.add_argument("--repeats", type=int, default=9, help="repeats (>= 7)")
    parser.add_argument("--quick", action="store_true", help="200 calls x 3 repeats")
    args = parser.parse_args(argv)
    if not args.quick and (args.calls < 1000 or args.repeats < 7):
        parser.error("use at least 1000 calls and 7 repeats (or --quick for a smoke run)")
    calls, repeats = (200, 3) if args.quick else (args.calls, args.repeats)
    print(machine())
    print(f"\nmedian of {repeats} repeats of the mean over {calls} calls, microseconds per call")
    print(
        f"{'robot':<16s} {'n':>3s} {'(a) J,Jdot,JtMJ':>16s} {'(b) 2nd order':>14s} "
        f"{'(c) pinocchio':>14s} {'(a)/(c)':>8s}"
    )
    for name in ROBOTS:
        r = bench_robot(name, calls, repeats)
        n = load_arm(name).n
        print(
            f"{name:<16s} {n:>3d} {r['evaluation']:>16.1f} {r['second_order']:>14.1f} "
            f"{r['pinocchio']:>14.1f} {r['ratio']:>8.1f}"
        )
    print("\npanda")
    for label, value in bench_panda_extras(calls, repeats).items():
        print(f"  {label:<28s} {value:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
