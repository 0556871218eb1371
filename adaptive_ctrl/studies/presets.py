"""The bundled studies: the paper's Section V and a new user's first run on any arm."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..exceptions import StudyError
from .study import Study

__all__ = ["ANY_ARM_CONTROLLERS", "FIXED_BASE_ARMS", "PAPER_Q0", "any_arm_study", "paper_study"]


# ---------------------------------------------------------------------------------------------
# The paper's study
# ---------------------------------------------------------------------------------------------

#: The paper's initial joint angles q(0) [rad] (Section V).
PAPER_Q0 = (1.6 - math.pi / 4, 1.0 - math.pi / 6)


def paper_study(
    controller: str = "a",
    *,
    noisy: bool = True,
    seed: int = 0,
    duration: float = 10.0,
    rate: float = 1000.0,
) -> Study:
    """The paper's Section V as a study (docs/theory.md, section 8).

    The 2-DOF arm ``paper_2dof``, the actuator A = -20 pi I, D = 100 I, the reference (51), the
    gains :meth:`~adaptive_ctrl.control.BacksteppingGains.paper`, the initial estimates
    :meth:`~adaptive_ctrl.control.ObserverInitialState.paper`, the plant
    starting at q(0) = [1.6 - pi/4, 1 - pi/6], q_dot(0) = 0, tau(0) = 0, and the masses adapted
    (theta_nominal = the true values, so only the masses are uncertain).

    Both controllers run with the same torque sensor fitted: noise of variance 0.05 (N m)^2 and a
    0.5 N m step from t = 3 s if ``noisy``, else an exact one. Controller (a) never reads it.

    Args:
        controller: ``"a"`` (torque observer, :class:`ObserverBacksteppingController`) or
            ``"b"`` (torque sensor, :class:`TorqueSensingBacksteppingController`).
        noisy: the paper's noisy, faulty torque sensor; ``False`` for an exact one.
        seed: the noise seed.
        duration: length [s].
        rate: control rate [Hz].

    Raises:
        StudyError: an unknown controller letter.
    """
    kinds = {"a": "observer_backstepping", "b": "torque_sensing_backstepping"}
    if controller not in kinds:
        raise StudyError(f"controller: unknown value {controller!r}; allowed values: a, b.")
    from ..control.backstepping import ObserverInitialState
    from ..control.gains import BacksteppingGains

    gains = {k: v for k, v in BacksteppingGains.paper().to_dict().items() if v is not None}
    init = dataclasses.asdict(ObserverInitialState.paper())
    tau = {"variance": 0.05, "bias_step": 0.5, "bias_time": 3.0} if noisy else {}
    label = "torque observer" if controller == "a" else "torque sensor"
    sensor = "noisy, faulty torque sensor" if noisy else "exact torque sensor"
    return Study.from_dict(
        {
            "name": f"paper_{controller}" + ("" if noisy else "_clean"),
            "description": f"The paper's Section V, controller ({controller}) ({label}), {sensor}.",
            "duration": duration,
            "rate": rate,
            "seed": seed,
            "substeps": 1,
            "robot": {"source": "paper_2dof"},
            "actuator": {"kind": "paper"},
            "controller": {
                "kind": kinds[controller],
                "adapted": "masses",
                "gains": gains,
                "initial": {k: v for k, v in init.items() if v is not None},
                "options": {"observer": "paper", "friction": "none"},
            },
            "trajectory": {"kind": "paper"},
            "sensors": {"tau": tau},
            "initial": {"q": list(PAPER_Q0), "q_dot": [0.0, 0.0], "tau": [0.0, 0.0]},
        }
    )


# ---------------------------------------------------------------------------------------------
# Every fixed-base arm of example-robot-data
# ---------------------------------------------------------------------------------------------

FIXED_BASE_ARMS = (
    "paper_2dof",
    "asr_twodof",
    "double_pendulum",
    "double_pendulum_continuous",
    "double_pendulum_simple",
    "finger_edu",
    "bravo7_no_ee",
    "kinova",
    "panda",
    "talos_arm",
    "ur3",
    "ur5",
    "ur10",
    "xarm7",
    "z1",
)
"""The bundled arm and every fixed-base serial arm of example-robot-data (the tree-shaped robots,
hands and mobile bases, and the floating-base ones, are left out)."""

#: The controllers of the any-arm comparison: the paper's two with the gains they pick for the
#: arm, and the baselines with the fixed gains a new user would try first.
ANY_ARM_CONTROLLERS: dict[str, dict[str, Any]] = {
    "(a) observer": {
        "kind": "observer_backstepping",
        "adapted": "all",
        "theta_nominal_scale": 1.2,
        "options": {"gyroscopic": True},
    },
    "(b) sensor": {
        "kind": "torque_sensing_backstepping",
        "adapted": "all",
        "theta_nominal_scale": 1.2,
        "options": {"gyroscopic": True},
    },
    "computed torque": {
        "kind": "computed_torque",
        "theta_nominal_scale": 1.2,
        "gains": {"Kp": 400.0, "Kd": 40.0},
    },
    "Slotine-Li": {
        "kind": "slotine_li",
        "adapted": "all",
        "theta_nominal_scale": 1.2,
        "gains": {"K_D": 10.0, "Lambda": 20.0, "Gamma": 1e-3},
    },
    "PD + gravity": {
        "kind": "pd_gravity",
        "theta_nominal_scale": 1.2,
        "gains": {"Kp": 100.0, "Kd": 10.0},
    },
}


def any_arm_study(robot: str = "kinova", *, duration: float = 5.0, rate: float = 1000.0) -> Study:
    """Controller (a) on one arm as a new user would run it (the base of :func:`any_arm_sweep`).

    The gains of :meth:`~adaptive_ctrl.control.BacksteppingGains.for_arm`, every inertial parameter
    adapted from a 20 % overestimate, the gyroscopic term, a torque source of bandwidth 20 pi,
    the URDF's damping and friction in the plant and in the controller, an exact torque sensor
    (read by (b) only), and a random spline through 6 waypoints in the middle 10 % of each
    joint's range (seeded by the study's seed), at rest at both ends.
    """
    return Study.from_dict(
        {
            "name": f"any_arm_{robot}",
            "description": "A new user's first run: gains from the arm, 20 % parameter error.",
            "duration": duration,
            "rate": rate,
            "robot": {"source": robot},
            "actuator": {"kind": "torque_source", "parameters": {"bandwidth": 20 * math.pi}},
            "controller": ANY_ARM_CONTROLLERS["(a) observer"],
            "trajectory": {
                "kind": "random_spline",
                "parameters": {"n_waypoints": 6, "margin": 0.45, "boundary": "rest"},
            },
            "sensors": {"tau": {}},
            "outputs": {"windows": [[0.0, duration], [0.5 * duration, duration]]},
        }
    )
