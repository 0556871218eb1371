"""Fuzz: random study descriptions, raw study files and simulate() arguments.

Whatever the input, the package either runs it or refuses it with its own error
(:class:`~adaptive_ctrl.exceptions.AdaptiveCtrlError`); any other exception fails the test. The
examples are derived from a fixed seed (``derandomize=True``), so a failure replays.
"""

from __future__ import annotations

import copy
import math
import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import adaptive_ctrl as ac
from adaptive_ctrl.exceptions import AdaptiveCtrlError

FUZZ = settings(
    max_examples=250,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

# The base: the paper's study (a), 20 ms, nothing written.
BASE = ac.paper_study().with_values({"duration": 0.02}).to_dict()
BASE["outputs"] = {"figures": False, "result": False, "metrics": False, "replay": False}

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.sampled_from([0, 1, 2, -1, 0.5, -0.0, 1e-300, 1e-12, 1e-6, 1e6, 1e12, 1e300, 2**63]),
)
scalars = st.one_of(numbers, st.text(max_size=8), st.booleans(), st.none())
vectors = st.lists(numbers, min_size=0, max_size=4)
matrices = st.lists(st.lists(numbers, min_size=1, max_size=3), min_size=1, max_size=3)
values = st.one_of(scalars, vectors, matrices, st.dictionaries(st.text(max_size=5), scalars))

# Key paths of a study and the type of value each takes. Most examples get a value of the right
# type (often of a wrong size or sign, sometimes extreme), so that they reach the checks behind
# the first level and the run itself; the others get anything at all.
NUM, VEC, MAT, INT = "number", "vector", "matrix", "integer"
PATHS: dict[str, Any] = {
    "duration": NUM, "rate": NUM, "seed": INT, "substeps": INT, "max_periods": INT,
    "mode": ["digital", "continuous"], "integrator": ["rk4", "solve_ivp"],
    "robot.source": ["paper_2dof", "no_such_robot", "", "x.urdf"], "robot.gravity": VEC,
    "robot.armature": VEC, "robot.locked_joints": [["joint1"], ["nope"], {"joint2": 0.1}],
    "robot.lock_gripper": [True, False, "yes"], "robot.tip": ["link2", "link1", "nope", ""],
    "robot.repair_inertia": NUM,
    "actuator.kind": ["paper", "dc_motor", "torque_source", "matrix"],
    "actuator.parameters.bandwidth": NUM, "actuator.parameters.u_max": VEC,
    "actuator.parameters.A": MAT, "actuator.parameters.D": MAT, "actuator.parameters.h": VEC,
    "actuator.parameters.gear_ratio": VEC, "actuator.parameters.torque_constant": VEC,
    "actuator.parameters.back_emf_constant": VEC, "actuator.parameters.resistance": VEC,
    "actuator.parameters.inductance": VEC,
    "controller.kind": [
        "observer_backstepping", "torque_sensing_backstepping", "computed_torque",
        "pd_gravity", "slotine_li",
    ],
    "controller.adapted": ["all", "masses", "inertias", "armature", ["link1.mass"], ["x"]],
    "controller.theta_nominal_scale": NUM, "controller.theta_nominal": VEC,
    "controller.gains.K_L": VEC, "controller.gains.K_s": NUM, "controller.gains.c1": VEC,
    "controller.gains.K_o2": NUM, "controller.gains.P": MAT, "controller.gains.Gamma1": VEC,
    "controller.gains.Kp": VEC, "controller.gains.Kd": NUM, "controller.gains.K_D": NUM,
    "controller.gains.Lambda": NUM, "controller.gains.Gamma": NUM,
    "controller.initial.q_hat": VEC, "controller.initial.v_hat": VEC,
    "controller.initial.tau_hat": VEC, "controller.initial.theta_hat": VEC,
    "controller.options.observer": ["range", "paper", "x"],
    "controller.options.friction": ["nominal", "adapt", "none"],
    "controller.options.gyroscopic": [True, False], "controller.gain_rule.tracking": NUM,
    "controller.gain_rule.observer": NUM,
    "trajectory.kind": ["paper", "sinusoids", "spline", "random_spline", "hold"],
    "trajectory.parameters.times": VEC, "trajectory.parameters.waypoints": MAT,
    "trajectory.parameters.offset": VEC, "trajectory.parameters.amplitude": VEC,
    "trajectory.parameters.frequency": VEC, "trajectory.parameters.phase": VEC,
    "trajectory.parameters.duration": NUM, "trajectory.parameters.n_waypoints": INT,
    "trajectory.parameters.margin": NUM, "trajectory.parameters.seed": INT,
    "trajectory.parameters.q": VEC, "trajectory.parameters.lower": VEC,
    "trajectory.parameters.upper": VEC, "trajectory.parameters.boundary": ["zero", "rest"],
    "sensors.q.noise_std": VEC, "sensors.q.delay": INT, "sensors.q.resolution": VEC,
    "sensors.q_dot.bias": VEC, "sensors.q_dot.noise_std": NUM, "sensors.tau.variance": VEC,
    "sensors.tau.bias_step": VEC, "sensors.tau.bias_time": NUM, "sensors.tau.delay": INT,
    "initial.q": VEC, "initial.q_dot": VEC, "initial.tau": VEC, "plant.damping": VEC,
    "plant.friction": VEC, "plant.payload.mass": NUM, "plant.payload.time": NUM,
    "plant.payload.com": VEC, "plant.coulomb_velocity": NUM, "outputs.windows": MAT,
    "plant.kind": ["pinocchio", "mujoco", "x"], "plant.timestep": NUM,
    "plant.integrator": ["RK4", "Euler", "implicitfast", "rk4"],
    "plant.actuation": ["auto", "filter", "ode", "x"], "plant.limits": [True, False],
    "plant.table.height": NUM, "plant.table.center": VEC, "plant.table.radius": NUM,
}  # fmt: skip
plausible = st.one_of(
    st.floats(min_value=-10.0, max_value=10.0),
    st.floats(min_value=1e-3, max_value=1e3),
    st.sampled_from([0.0, 1.0, 0.02, 1e-300, 1e-9, 1e9, 1e300, -1.0]),
)
TYPED = {
    NUM: plausible,
    INT: st.one_of(st.integers(-2, 50), st.sampled_from([10**6, 2**63, 10**300])),
    VEC: st.lists(plausible, min_size=1, max_size=3).map(
        lambda v: v if len(v) != 3 else v[:2]  # mostly 2 entries: the arm's joint count
    ),
    MAT: st.lists(st.lists(plausible, min_size=2, max_size=2), min_size=1, max_size=3),
}


def _set(d: dict[str, Any], dotted: str, value: Any) -> None:
    node = d
    parts = dotted.split(".")
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = node[part] = {}
        node = child
    node[parts[-1]] = value


# Valid sections of every kind: an example starts from one of each, then changes a few keys.
VARIANTS: dict[str, list[dict[str, Any]]] = {
    "actuator": [
        {"kind": "paper"},
        {"kind": "torque_source", "parameters": {"bandwidth": 100.0, "u_max": [50.0, 50.0]}},
        {
            "kind": "dc_motor",
            "parameters": {
                "gear_ratio": 50, "torque_constant": 0.05, "back_emf_constant": 0.05,
                "resistance": 1.0, "inductance": 0.005, "voltage_limit": [24.0, 24.0],
            },
        },
        {"kind": "matrix", "parameters": {"A": [[-50.0, 0], [0, -60.0]], "D": 10.0}},
    ],
    "controller": [
        BASE["controller"],
        {"kind": "torque_sensing_backstepping", "adapted": "masses"},
        {"kind": "observer_backstepping", "adapted": "all", "options": {"gyroscopic": True}},
        {"kind": "computed_torque", "gains": {"Kp": 100.0, "Kd": 20.0}},
        {"kind": "pd_gravity", "gains": {"Kp": 100.0, "Kd": 20.0}},
        {"kind": "slotine_li", "gains": {"K_D": 10.0, "Lambda": 5.0, "Gamma": 0.01}},
    ],
    "trajectory": [
        {"kind": "paper"},
        {
            "kind": "sinusoids",
            "parameters": {"offset": [0.1, 0.2], "amplitude": [0.3, 0.2], "frequency": [1, 2]},
        },
        {
            "kind": "spline",
            "parameters": {"times": [0.0, 0.01, 0.02], "waypoints": [[0, 0], [0.1, 0.1], [0, 0]]},
        },
        {"kind": "random_spline", "parameters": {"duration": 0.02, "n_waypoints": 3}},
        {"kind": "hold", "parameters": {"q": [0.1, 0.2]}},
    ],
    "sensors": [
        BASE["sensors"],
        {"q": {"noise_std": 1e-4, "delay": 2}, "q_dot": {"resolution": 1e-3}, "tau": {}},
    ],
    "plant": [
        {},
        {"kind": "mujoco", "timestep": 5e-4},
        {"kind": "mujoco", "table": {"height": -0.5, "center": [0.0, -0.5]}, "actuation": "ode"},
    ],
}  # fmt: skip


def _leaves(d: Any, prefix: str = "") -> list[str]:
    """The dotted key paths of a nested dict's values."""
    if not isinstance(d, dict) or not d:
        return [prefix] if prefix else []
    return [leaf for k, v in d.items() for leaf in _leaves(v, f"{prefix}.{k}" if prefix else k)]


@st.composite
def studies(draw: st.DrawFn) -> dict[str, Any]:
    d = copy.deepcopy(BASE)
    for section, variants in VARIANTS.items():
        d[section] = copy.deepcopy(draw(st.sampled_from(variants)))
    if d["controller"]["kind"] == "torque_sensing_backstepping" and not d["sensors"].get("tau"):
        d["sensors"]["tau"] = {}
    existing = sorted(set(_leaves(d)) - {"format", "name", "description"})
    for _ in range(draw(st.integers(0, 3))):
        path = draw(st.sampled_from(existing if draw(st.booleans()) else sorted(PATHS)))
        kind = PATHS.get(path, VEC)
        if draw(st.integers(0, 9)) == 0:
            value = draw(values)
        elif isinstance(kind, list):
            value = draw(st.sampled_from(kind))
        else:
            value = draw(TYPED[kind])
        _set(d, path, value)
    return d


def _run_or_refuse(d: dict[str, Any]) -> None:
    try:
        study = ac.Study.from_dict(d)
        if study.duration * study.rate > 200:  # keep each example short
            study = study.with_values({"duration": 200 / study.rate})
        with warnings.catch_warnings():
            # A rate the gain rule lowers for a fuzzed control rate is reported, not refused.
            warnings.simplefilter("ignore", ac.GainWarning)
            study.run()
    except AdaptiveCtrlError:
        pass


@FUZZ
@given(studies())
def test_random_study_runs_or_is_refused(d: dict[str, Any]) -> None:
    with np.errstate(all="ignore"):
        _run_or_refuse(d)


BASE_TOML = ac.Study.from_dict(BASE).to_toml().encode()


@FUZZ
@given(
    st.one_of(
        st.binary(max_size=200),
        st.builds(
            lambda cut, flips: bytes(b ^ flips.get(i, 0) for i, b in enumerate(BASE_TOML[:cut])),
            st.integers(0, len(BASE_TOML)),
            st.dictionaries(st.integers(0, len(BASE_TOML) - 1), st.integers(1, 255), max_size=4),
        ),
    )
)
def test_random_study_file_reads_or_is_refused(tmp_path_factory: Any, raw: bytes) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "study.toml"
    path.write_bytes(raw)
    try:
        study = ac.Study.from_toml(path)
    except AdaptiveCtrlError:
        return
    assert isinstance(study, ac.Study)


@pytest.fixture(scope="module")
def loop() -> tuple[Any, ...]:
    arm = ac.load_arm("paper_2dof")
    actuator = ac.Actuator.paper(2)
    controller = ac.ComputedTorque(ac.NonMinimalModel(arm), actuator, Kp=100.0, Kd=20.0)
    return arm, actuator, controller, ac.PaperTrajectory()


simulate_arguments = st.fixed_dictionaries(
    {},
    optional={
        "duration": st.one_of(numbers, st.text(max_size=3), st.none()),
        "control_period": st.one_of(numbers, st.text(max_size=3)),
        "seed": st.one_of(st.integers(-5, 2**70), st.none(), st.text(max_size=2), numbers),
        "substeps": st.one_of(st.integers(-2, 5), numbers, st.none()),
        "integrator": st.sampled_from(["rk4", "solve_ivp", "euler", ""]),
        "mode": st.sampled_from(["digital", "continuous", "analog"]),
        "max_state": st.one_of(numbers, st.text(max_size=2)),
        "max_periods": st.one_of(st.integers(-3, 300), numbers),
        "initial_state": st.one_of(
            st.none(),
            st.dictionaries(st.sampled_from(["q", "q_dot", "tau", "x"]), vectors, max_size=2),
            vectors,
        ),
    },
)


@FUZZ
@given(simulate_arguments)
def test_random_simulate_arguments_run_or_are_refused(
    loop: tuple[Any, ...], kwargs: dict[str, Any]
) -> None:
    arm, actuator, controller, trajectory = loop
    kwargs.setdefault("duration", 0.02)
    kwargs.setdefault("max_periods", 300)
    period = kwargs.get("control_period", 1e-3)
    duration = kwargs["duration"]
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in (duration, period)):
        if math.isfinite(duration) and period and duration / period > 300:
            kwargs["max_periods"] = 300  # refused rather than run for long
    try:
        with np.errstate(all="ignore"):
            ac.simulate(arm, actuator, controller, trajectory, progress=False, **kwargs)
    except AdaptiveCtrlError:
        pass
