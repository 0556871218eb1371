"""Fuzz: random study descriptions, raw study files and simulate() arguments.

Whatever the input, the package either runs it or refuses it with its own error
(:class:`~adaptive_ctrl.exceptions.AdaptiveCtrlError`); any other exception fails the test. The
examples are derived from a fixed seed (``derandomize=True``), so a failure replays.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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

# Key paths a study has, with the sections' kinds, so that most examples reach the checks
# behind the first level.
PATHS = [
    "name", "description", "duration", "rate", "seed", "mode", "substeps", "integrator",
    "max_periods", "robot.source", "robot.locked_joints", "robot.gravity", "robot.armature",
    "actuator.kind", "actuator.parameters.bandwidth", "actuator.parameters.u_max",
    "actuator.parameters.A", "actuator.parameters.D", "actuator.parameters.h",
    "actuator.parameters.gear_ratio", "controller.kind", "controller.adapted",
    "controller.theta_nominal_scale", "controller.theta_nominal", "controller.gains.K_L",
    "controller.gains.K_s", "controller.gains.c1", "controller.gains.K_o2", "controller.gains.P",
    "controller.gains.Gamma1", "controller.gains.Kp", "controller.gains.Kd",
    "controller.initial.q_hat", "controller.initial.v_hat", "controller.initial.tau_hat",
    "controller.initial.theta_hat", "controller.options.observer", "controller.options.friction",
    "controller.options.gyroscopic", "controller.gain_rule.tracking", "trajectory.kind",
    "trajectory.parameters.times", "trajectory.parameters.waypoints",
    "trajectory.parameters.offset", "trajectory.parameters.amplitude",
    "trajectory.parameters.frequency", "trajectory.parameters.duration",
    "trajectory.parameters.n_waypoints", "trajectory.parameters.margin",
    "trajectory.parameters.seed", "trajectory.parameters.q", "trajectory.parameters.lower",
    "sensors.q.noise_std", "sensors.q.delay", "sensors.q.resolution", "sensors.q_dot.bias",
    "sensors.tau.variance", "sensors.tau.bias_step", "sensors.tau.bias_time", "sensors.tau.delay",
    "initial.q", "initial.q_dot", "initial.tau", "plant.damping", "plant.friction",
    "plant.payload.mass", "plant.payload.time", "plant.coulomb_velocity", "outputs.windows",
    "outputs.dir",
]  # fmt: skip
KINDS = {
    "actuator.kind": ["paper", "dc_motor", "torque_source", "matrix"],
    "controller.kind": [
        "observer_backstepping", "torque_sensing_backstepping", "computed_torque",
        "pd_gravity", "slotine_li",
    ],  # fmt: skip
    "trajectory.kind": ["paper", "sinusoids", "spline", "random_spline", "hold"],
    "robot.source": ["paper_2dof", "no_such_robot", "", "x.urdf"],
    "mode": ["digital", "continuous"],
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


@st.composite
def studies(draw: st.DrawFn) -> dict[str, Any]:
    d = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(PATHS))
        if path in KINDS and draw(st.booleans()):
            value = draw(st.sampled_from(KINDS[path]))
        else:
            value = draw(values)
        _set(d, path, value)
    return d


def _run_or_refuse(d: dict[str, Any]) -> None:
    try:
        study = ac.Study.from_dict(d)
        if study.duration * study.rate > 200:  # keep each example short
            study = study.with_values({"duration": 200 / study.rate})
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
            lambda cut, flips: bytes(
                b ^ flips.get(i, 0) for i, b in enumerate(BASE_TOML[:cut])
            ),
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
