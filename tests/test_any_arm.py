"""Controllers (a) and (b) on any arm, with the gains they pick themselves.

The setting of a new user: no gains given (``BacksteppingGains.for_arm``), every inertial
parameter adapted from a 20 % overestimate, the gyroscopic term on, the URDF's damping and
friction in the plant (and, as nominal terms, in every controller), 1 kHz, a random spline
inside the joint limits. These are tests of behaviour: divergence and tracking error, never time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import adaptive_ctrl as ac

DURATION = 5.0


def spline_within_limits(arm: ac.Arm, duration: float, seed: int = 0) -> ac.SplineTrajectory:
    """Waypoints every duration / 5 s, within +-0.5 rad (or a quarter of the range) of mid-range."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(arm.lower), arm.lower, -math.pi)
    hi = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    amplitude = np.minimum(0.25 * half, 0.5)
    times = np.linspace(0.0, duration, 6)
    waypoints = [mid + amplitude * rng.uniform(-1.0, 1.0, arm.n) for _ in times]
    return ac.SplineTrajectory(times, np.array(waypoints), boundary="rest")


def new_user_run(arm, kind, actuator, duration=DURATION, seed=0):
    """One run in the setting of the module docstring; RMS ||e_q|| over the second half."""
    model = ac.NonMinimalModel(arm)
    theta0 = 1.2 * model.true_parameters()
    sensors = None
    if kind == "a":
        ctrl = ac.ObserverBacksteppingController(
            model, actuator, adapted="all", theta_nominal=theta0, gyroscopic=True
        )
    elif kind == "b":
        ctrl = ac.TorqueSensingBacksteppingController(
            model, actuator, adapted="all", theta_nominal=theta0, gyroscopic=True
        )
        sensors = ac.Sensors(tau=ac.Channel())
    else:
        ctrl = ac.ComputedTorque(model, actuator, 400.0, 40.0, theta_hat=theta0)
    trajectory = spline_within_limits(arm, duration, seed)
    result = ac.simulate(
        arm, actuator, ctrl, trajectory, duration=duration, control_period=1e-3,
        sensors=sensors, progress=False,
    )  # fmt: skip
    return result.metrics(window=(duration / 2, duration))["rms_e_q_norm"]


ARMS = ["paper_2dof", "double_pendulum", "ur3", "ur5", "panda", "kinova", "xarm7"]
ACTUATORS = {
    "torque_source": lambda n: ac.Actuator.torque_source(n, 20 * math.pi),
    "paper": lambda n: ac.Actuator.paper(n),
}


@pytest.fixture(scope="module")
def computed_torque_error():
    cache: dict[tuple[str, str], float] = {}

    def get(name, actuator_name):
        key = (name, actuator_name)
        if key not in cache:
            arm = ac.load_arm(name)
            cache[key] = new_user_run(arm, "ct", ACTUATORS[actuator_name](arm.n))
        return cache[key]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("actuator_name", list(ACTUATORS))
@pytest.mark.parametrize("kind", ["a", "b"])
@pytest.mark.parametrize("name", ARMS)
def test_tracks_every_listed_arm_with_its_own_gains(
    name, kind, actuator_name, computed_torque_error
):
    """No divergence in 5 s, and RMS ||e_q|| over [2.5, 5] s <= 5e-3 rad.

    And at most half of computed torque's with the same wrong model (Kp 400, Kd 40).
    """
    arm = ac.load_arm(name)
    error = new_user_run(arm, kind, ACTUATORS[actuator_name](arm.n))
    reference = computed_torque_error(name, actuator_name)
    assert error <= 5e-3, f"{name} ({kind}): RMS e_q {error:.3g} rad"
    assert error <= 0.5 * reference, f"{name} ({kind}): {error:.3g} against CT {reference:.3g}"


# -- random arms -----------------------------------------------------------------------------


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def random_arm_urdf(draw_joint, n: int) -> str:
    """A serial chain of n joints from per-joint draws (type, axis, offset, mass, moments)."""
    links = ['<link name="base"/>']
    joints = []
    parent = "base"
    for i in range(n):
        kind, axis, offset, mass, moments, rpy, com = draw_joint(i)
        name = f"link{i + 1}"
        ixx, iyy, izz = moments
        links.append(
            f'<link name="{name}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}" '
            f'rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/>'
            "</inertial></link>"
        )
        limit = (
            '<limit lower="-0.5" upper="0.5" effort="100" velocity="10"/>'
            if kind == "prismatic"
            else '<limit lower="-3.14" upper="3.14" effort="100" velocity="10"/>'
        )
        joints.append(
            f'<joint name="j{i + 1}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{name}"/><origin xyz="{offset[0]} {offset[1]} {offset[2]}"/>'
            f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>{limit}</joint>'
        )
        parent = name
    return f'<robot name="random_arm">{"".join(links)}{"".join(joints)}</robot>'


@st.composite
def random_arms(draw):
    n = draw(st.integers(2, 7))
    seed = draw(st.integers(0, 2**32 - 1))
    kinds = draw(st.lists(st.sampled_from(["revolute", "prismatic"]), min_size=n, max_size=n))
    rng = np.random.default_rng(seed)

    def draw_joint(i):
        axis = _unit(rng.normal(size=3))
        offset = rng.uniform(-0.3, 0.3, 3)
        mass = float(np.exp(rng.uniform(np.log(0.05), np.log(20.0))))
        # Principal moments of a box (the triangle inequality holds), down to 1e-5 kg m^2.
        smallest = float(np.exp(rng.uniform(np.log(1e-5), np.log(1e-1))))
        spread = rng.uniform(1.0, 4.0, 3)
        a, b, c = smallest * spread
        moments = (b + c, a + c, a + b)
        rpy = rng.uniform(-math.pi, math.pi, 3)
        com = rng.uniform(-0.1, 0.1, 3)
        return kinds[i], axis, offset, mass, moments, rpy, com

    return random_arm_urdf(draw_joint, n)


@settings(
    max_examples=8,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(urdf=random_arms())
def test_random_arms_do_not_diverge_with_the_rule(urdf, tmp_path_factory):
    """Controller (a) with its own gains does not diverge in 2 s at 1 kHz on random arms.

    2 to 7 joints, revolute and prismatic, random axes, 0.05-20 kg, inertias to 1e-5 kg m^2.
    """
    path = Path(tmp_path_factory.mktemp("arm")) / "random_arm.urdf"
    path.write_text(urdf)
    arm = ac.load_arm(path)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    error = new_user_run(arm, "a", actuator, duration=2.0)  # raises SimulationDiverged
    assert np.isfinite(error)
