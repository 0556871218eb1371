"""Studies: validation with key paths, round trips, building, the paper's preset, running."""

from __future__ import annotations

import math
import os
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest

from adaptive_ctrl.control.backstepping import (
    ObserverBacksteppingController,
    TorqueSensingBacksteppingController,
)
from adaptive_ctrl.control.baselines import ComputedTorque, PDGravity, SlotineLi
from adaptive_ctrl.control.gains import BacksteppingGains
from adaptive_ctrl.exceptions import GainWarning, StudyError
from adaptive_ctrl.sim.trajectories import Hold, PaperTrajectory, Sinusoids, SplineTrajectory
from adaptive_ctrl.studies import (
    PAPER_Q0,
    Study,
    compare_paper,
    identical_runs,
    paper_study,
    paper_table_markdown,
    summary_metrics,
    write_atomic,
)

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "studies"
PAPER_URDF = ROOT / "robots" / "paper_2dof" / "paper_2dof.urdf"


def _short(study: Study, duration: float = 0.2) -> Study:
    return study.with_values({"duration": duration})


# -- the paper's preset -------------------------------------------------------------------------
def test_paper_study_is_section_v_of_the_paper():
    """paper_study builds the arm, actuator, gains, initial states and sensor of section 8."""
    arm, actuator, controller, trajectory, sensors, kwargs = paper_study("a").build()
    assert arm.name == "paper_2dof" and arm.n == 2
    np.testing.assert_allclose(actuator.A, -20 * math.pi * np.eye(2))
    np.testing.assert_allclose(actuator.D, 100 * np.eye(2))
    assert isinstance(controller, ObserverBacksteppingController)
    assert isinstance(trajectory, PaperTrajectory)
    assert controller.adapted_names == ("link1.mass", "link2.mass")
    np.testing.assert_array_equal(controller.theta_nominal, controller.model.true_parameters())
    assert controller.gains.to_dict() == BacksteppingGains.paper().to_dict()
    init = controller.initial
    assert init.q_hat == [2.0, 2.0] and init.v_hat == 1.0
    assert init.tau_hat == [-10.0, 5.0] and init.theta_hat == [1.5, 1.3]
    assert kwargs["initial_state"] == {
        "q": [1.6 - math.pi / 4, 1.0 - math.pi / 6],
        "q_dot": [0.0, 0.0],
        "tau": [0.0, 0.0],
    }
    assert kwargs["duration"] == 10.0 and kwargs["control_period"] == 1e-3
    assert kwargs["sensors"] is sensors and kwargs["mode"] == "digital"
    assert sensors.tau is not None
    np.testing.assert_array_equal(sensors.tau.noise_std, math.sqrt(0.05))
    np.testing.assert_array_equal(sensors.tau.bias_step, 0.5)
    assert sensors.tau.bias_time == 3.0
    assert sensors.q.is_ideal and sensors.q_dot.is_ideal


def test_paper_study_b_and_the_exact_sensor():
    """(b) reads the same sensor; noisy=False fits an exact torque sensor to both."""
    _, _, controller, _, sensors, _ = paper_study("b").build()
    assert isinstance(controller, TorqueSensingBacksteppingController)
    assert sensors.tau is not None and not sensors.tau.is_ideal
    for letter in "ab":
        _, _, _, _, clean, _ = paper_study(letter, noisy=False).build()
        assert clean.tau is not None and clean.tau.is_ideal
    with pytest.raises(StudyError, match="allowed values: a, b"):
        paper_study("c")


@pytest.mark.parametrize("letter", ["a", "b"])
def test_shipped_paper_files_equal_the_preset(letter):
    """studies/paper_a.toml and paper_b.toml are exactly paper_study('a') and paper_study('b')."""
    assert Study.from_toml(STUDIES / f"paper_{letter}.toml") == paper_study(letter)


def test_shipped_any_arm_file_equals_the_preset():
    """studies/any_arm.toml is any_arm_study('kinova'): no gains, so the rule at its rate."""
    from adaptive_ctrl.studies import any_arm_study

    study = Study.from_toml(STUDIES / "any_arm.toml")
    assert study == any_arm_study("kinova")
    _, _, controller, _, _, _ = study.build()
    rule = BacksteppingGains.for_arm(
        controller.model,
        controller.actuator,
        theta_nominal=controller.theta_nominal,
        adapted="all",
    )
    np.testing.assert_allclose(controller.g.K_s, np.asarray(rule.K_s))
    assert controller.observer == "range" and controller.friction_mode == "nominal"


def test_gain_rule_section_sets_the_bandwidths_and_excludes_gains():
    base = Study.from_toml(STUDIES / "any_arm.toml").with_values({"robot.source": "paper_2dof"})
    tuned = base.with_values({"controller.gain_rule": {"velocity": 20.0}, "rate": 500.0})
    _, _, controller, _, _, _ = tuned.build()
    M = controller.model.mass_matrix(controller.theta_nominal)
    np.testing.assert_allclose(controller.g.K_s, 20.0 * M, rtol=0, atol=1e-7 * np.abs(M).max())
    with pytest.raises(StudyError, match="gain_rule.*faster than the control rate"):
        base.with_values({"controller.gain_rule": {"observer": 400.0}, "rate": 500.0}).build()
    with pytest.raises(StudyError, match="give either gains"):
        base.with_values(
            {"controller.gain_rule": {"velocity": 20.0}, "controller.gains": {"K_s": 5.0}}
        )


def test_gain_rule_lowers_defaults_at_the_study_rate_and_refuses_explicit_rates():
    """At 100 Hz the rule lowers its defaults with a warning at controller.gain_rule.

    A rate given in [controller.gain_rule] is refused at its key path instead, and a study rate
    below kinova's lowest (59.42 Hz) at ``rate``.
    """
    base = Study.from_toml(STUDIES / "any_arm.toml").with_values({"rate": 100.0})  # kinova
    with pytest.warns(GainWarning, match=r"^controller\.gain_rule: for_arm: .*tracking 150"):
        _, _, controller, _, _, _ = base.build()
    assert [entry[0] for entry in controller.gains.lowered][:2] == ["tracking", "observer"]
    with pytest.raises(StudyError, match=r"^controller\.gain_rule\.tracking: .*faster than"):
        base.with_values({"controller.gain_rule": {"tracking": 150.0}}).build()
    with pytest.raises(StudyError, match=r"^controller\.gain_rule: .*torque_observer given"):
        base.with_values({"controller.gain_rule": {"torque_observer": 10.0}}).build()
    with pytest.raises(StudyError, match=r"^rate: for_arm: a control rate of 50 Hz .*>= 60 Hz"):
        base.with_values({"rate": 50.0}).build()
    short = base.with_values({"duration": 1.0, "outputs": {"figures": False}})
    with pytest.warns(GainWarning):
        result = short.run()
    assert [entry[0] for entry in result.settings["gains_lowered"]][:2] == ["tracking", "observer"]


def test_study_files_set_the_weight_of_z1():
    """controller.gain_rule.torque_coupling and controller.gains.Z reach the controller."""
    base = Study.from_toml(STUDIES / "any_arm.toml").with_values({"robot.source": "panda"})
    _, _, controller, _, _, _ = base.build()
    assert controller.g.Z is None  # the Panda's joints are heavy enough for the paper's Z = I
    slow = base.with_values({"controller.gain_rule": {"torque_coupling": 5.0}})
    _, _, controller, _, _, _ = slow.build()
    m_q = np.diag(
        controller.model.joint_mass_matrix(controller.model.arm.neutral(), controller.theta_nominal)
    )
    np.testing.assert_allclose(controller.g.Z, np.minimum(1.0, 25.0 * m_q))
    assert controller.g.Z.min() < 1.0
    paper = Study.from_toml(STUDIES / "paper_a.toml").with_values(
        {"controller.gains.Z": [2.0, 0.5]}
    )
    _, _, controller, _, _, _ = paper.build()
    np.testing.assert_array_equal(controller.g.Z, [2.0, 0.5])
    with pytest.raises(StudyError, match="controller.gains.*Z.*diagonal"):
        Study.from_toml(STUDIES / "paper_a.toml").with_values(
            {"controller.gains.Z": [[1.0, 0.2], [0.2, 1.0]]}
        ).build()


def test_shipped_panda_study_builds():
    """The Panda study: 7 joints, all 49 parameters adapted from a 20 % overestimate, gyroscopic."""
    study = Study.from_toml(STUDIES / "panda_tracking.toml")
    arm, _, controller, trajectory, _, _ = study.build()
    assert arm.n == 7 and isinstance(trajectory, SplineTrajectory)
    assert isinstance(controller, ObserverBacksteppingController)
    assert len(controller.adapted_index) == controller.model.n_parameters == 49
    assert controller.gyroscopic
    np.testing.assert_allclose(controller.theta_nominal, 1.2 * controller.model.true_parameters())
    assert study.duration <= 2.0


def test_every_shipped_study_file_round_trips():
    """Each file in studies/ parses, and to_toml() reads back as the same study."""
    files = sorted(STUDIES.glob("*.toml"))
    assert {f.name for f in files} >= {"paper_a.toml", "paper_b.toml", "panda_tracking.toml"}
    for path in files:
        study = Study.from_toml(path)
        assert Study.from_dict(tomllib.loads(study.to_toml())) == study, path.name


# -- round trips ---------------------------------------------------------------------------------
def _rich() -> dict:
    return {
        "name": "rich",
        "description": "every section",
        "duration": 1.5,
        "rate": 500,
        "seed": 3,
        "mode": "digital",
        "substeps": 2,
        "integrator": "rk4",
        "robot": {
            "source": "paper_2dof",
            "locked_joints": [],
            "gravity": [0, -9.81, 0],
            "armature": [0.01, 0.02],
            "lock_gripper": True,
            "tip": "link2",
            "repair_inertia": 0.01,
        },
        "actuator": {
            "kind": "dc_motor",
            "parameters": {
                "gear_ratio": 50,
                "torque_constant": 0.05,
                "back_emf_constant": 0.05,
                "resistance": 1.0,
                "inductance": 0.005,
                "voltage_limit": [24.0, 24.0],
            },
        },
        "controller": {
            "kind": "observer_backstepping",
            "adapted": ["link1.mass", "link2.Izz"],
            "theta_nominal_scale": 1.1,
            "gains": {"K_L": [20, 30], "K_s": 5, "c1": [[2, 0], [0, 3]], "Gamma1": 1e-3},
            "initial": {"q_hat": [0.1, 0.2], "v_hat": 0.0},
            "options": {"gyroscopic": True, "rho_velocity": "measured"},
        },
        "trajectory": {
            "kind": "sinusoids",
            "parameters": {"offset": [0.5, 0.2], "amplitude": 0.1, "frequency": [0.5, 1.0]},
        },
        "sensors": {
            "q": {"resolution": 1e-4},
            "q_dot": {"noise_std": [0.01, 0.02], "delay": 1},
            "tau": {"variance": 0.01, "bias": 0.1, "bias_step": 0.2, "bias_time": math.inf},
        },
        "initial": {"q": [0.5, 0.2], "q_dot": [0.0, 0.0]},
        "plant": {
            "damping": 0.01,
            "friction": [0.0, 0.02],
            "coulomb_velocity": 0.05,
            "payload": {"mass": 0.5, "com": [0.0, -0.1, 0.0], "time": 0.5},
        },
        "outputs": {"dir": "results/rich", "replay": False, "windows": [[0, 1.5], [1, 1.5]]},
    }


def test_to_dict_and_toml_round_trip():
    """from_dict(to_dict(s)) == s and from_toml(to_toml(s)) == s, with every section used."""
    study = Study.from_dict(_rich())
    assert Study.from_dict(study.to_dict()) == study
    assert Study.from_dict(tomllib.loads(study.to_toml())) == study
    again = Study.from_dict(study.to_dict())
    assert again.key() == study.key() and again.to_toml() == study.to_toml()
    # Integers given for floats are normalised: the same study, the same key.
    assert Study.from_dict({**_rich(), "rate": 500.0}).key() == study.key()


def test_rich_study_builds_every_object():
    """A study using every section builds the matching objects."""
    arm, actuator, controller, trajectory, sensors, kwargs = Study.from_dict(_rich()).build()
    np.testing.assert_allclose(arm.armature, [0.01, 0.02])
    assert actuator.u_max is not None and actuator.h_velocity is not None
    assert isinstance(trajectory, Sinusoids)
    assert controller.adapted_names == ("link1.mass", "link2.Izz")
    np.testing.assert_allclose(controller.g.c1, [[2, 0], [0, 3]])
    np.testing.assert_allclose(controller.g.K_L, np.diag([20, 30]))
    assert controller.gyroscopic and controller.rho_velocity == "measured"
    assert sensors.q_dot.delay == 1 and sensors.tau is not None
    np.testing.assert_allclose(sensors.tau.noise_std, 0.1)
    plant = kwargs["plant"]
    assert plant.payload is not None and plant.payload.mass == 0.5
    np.testing.assert_allclose(plant.friction, [0.0, 0.02])
    assert kwargs["control_period"] == pytest.approx(2e-3) and kwargs["substeps"] == 2
    assert kwargs["initial_state"] == {"q": [0.5, 0.2], "q_dot": [0.0, 0.0]}


@pytest.mark.parametrize(
    ("controller", "cls"),
    [
        ({"kind": "computed_torque", "gains": {"Kp": 100, "Kd": 20}}, ComputedTorque),
        ({"kind": "pd_gravity", "gains": {"Kp": 100, "Kd": [20, 10]}}, PDGravity),
        (
            {
                "kind": "slotine_li",
                "adapted": "masses",
                "gains": {"K_D": 5, "Lambda": 10, "Gamma": [1e-3, 2e-3]},
                "theta_nominal_scale": 0.9,
            },
            SlotineLi,
        ),
    ],
)
def test_baseline_controllers_build(controller, cls):
    """Every baseline kind builds its class, with theta_nominal as its believed parameters."""
    built = Study.from_dict({"controller": controller}).build().controller
    assert isinstance(built, cls)
    scale = controller.get("theta_nominal_scale", 1.0)
    np.testing.assert_allclose(built.theta_hat0, scale * built.model.true_parameters())


@pytest.mark.parametrize(
    ("trajectory", "cls"),
    [
        ({"kind": "hold", "parameters": {"q": [0.3, 0.1]}}, Hold),
        (
            {"kind": "spline", "parameters": {"times": [0, 1], "waypoints": [[0, 0], [1, 1]]}},
            SplineTrajectory,
        ),
        ({"kind": "random_spline", "parameters": {"n_waypoints": 3, "seed": 4}}, SplineTrajectory),
    ],
)
def test_trajectory_kinds_build(trajectory, cls):
    """hold, spline and random_spline build their trajectories."""
    study = Study.from_dict({"trajectory": trajectory, "controller": {"kind": "pd_gravity",
                             "gains": {"Kp": 1, "Kd": 1}}})  # fmt: skip
    assert isinstance(study.build().trajectory, cls)


def test_matrix_actuator_and_torque_source():
    """The 'matrix' kind takes A and D (scalars broadcast); 'torque_source' a bandwidth."""
    study = Study.from_dict({"actuator": {"kind": "matrix", "parameters": {"A": -30, "D": 50}}})
    actuator = study.build().actuator
    np.testing.assert_allclose(actuator.A, -30 * np.eye(2))
    np.testing.assert_allclose(actuator.D, 50 * np.eye(2))
    study = Study.from_dict(
        {"actuator": {"kind": "torque_source", "parameters": {"bandwidth": 200, "u_max": 5}}}
    )
    actuator = study.build().actuator
    np.testing.assert_allclose(actuator.A, -200 * np.eye(2))
    np.testing.assert_allclose(actuator.u_max, [5, 5])


# -- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "path", "hint"),
    [
        ({"controller": {"gains": {"K_z": 1}}}, "controller.gains.K_z", "K_L, K_o1, K_o2"),
        ({"controller": {"gains": {"K_s": -1}}}, "controller.gains.K_s", "must be positive"),
        ({"controller": {"gains": {"K_s": "big"}}}, "controller.gains.K_s", "expected a number"),
        ({"controller": {"kind": "lqr"}}, "controller.kind", "observer_backstepping, "),
        ({"controller": {"kind": "pd_gravity"}}, "controller.gains.Kp", "missing"),
        ({"controller": {"adapted": "mass"}}, "controller.adapted", "masses"),
        (
            {"controller": {"kind": "pd_gravity", "adapted": "all", "gains": {"Kp": 1, "Kd": 1}}},
            "controller.adapted",
            "adapts no parameter",
        ),
        ({"controller": {"options": {"gyro": True}}}, "controller.options.gyro", "gyroscopic"),
        (
            {"controller": {"initial": {"tau_hat": [1, "x"]}}},
            "controller.initial.tau_hat",
            "numbers",
        ),
        ({"robot": {"urdf": "x.urdf"}}, "robot.urdf", "source"),
        ({"robot": {"gravity": [0, 0]}}, "robot.gravity", "3 numbers"),
        ({"actuator": {"kind": "dc_motor"}}, "actuator.parameters.gear_ratio", "missing"),
        ({"actuator": {"parameters": {"A": -1}}}, "actuator.parameters.A", "none"),
        ({"trajectory": {"kind": "circle"}}, "trajectory.kind", "random_spline"),
        ({"trajectory": {"kind": "hold"}}, "trajectory.parameters.q", "missing"),
        ({"sensors": {"tau": {"noise": 1}}}, "sensors.tau.noise", "noise_std"),
        ({"sensors": {"tau": {"noise_std": -0.1}}}, "sensors.tau.noise_std", "non-negative"),
        ({"sensors": {"tau": {"noise_std": 1, "variance": 1}}}, "sensors.tau.variance", "not both"),
        ({"sensors": {"force": {}}}, "sensors.force", "q, q_dot, tau"),
        ({"duration": 0}, "duration", "positive"),
        ({"seed": -1}, "seed", "at least 0"),
        ({"seed": 1.5}, "seed", "integer"),
        ({"mode": "analog"}, "mode", "digital, continuous"),
        ({"speed": 1}, "speed", "controller, description, duration"),
        ({"outputs": {"windows": [[2, 1]]}}, "outputs.windows[0]", "t0 < t1"),
        ({"plant": {"payload": {"com": [0, 0, 0]}}}, "plant.payload.mass", "missing"),
        ({"controller": {"kind": "torque_sensing_backstepping"}}, "sensors.tau", "[sensors.tau]"),
        ({"rate": 1.0, "duration": 0.5}, "rate", "longer than the duration"),
        (
            {"mode": "continuous", "sensors": {"tau": {"noise_std": 0.1}}},
            "sensors.tau",
            "exact measurements",
        ),
    ],
)
def test_bad_studies_name_the_key_path(change, path, hint):
    """A bad key or value raises StudyError starting with its key path and what is allowed."""
    with pytest.raises(StudyError) as info:
        Study.from_dict(change)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    assert hint in message, message


@pytest.mark.parametrize(
    ("change", "path", "hint"),
    [
        ({"controller": {"gains": {"K_s": [1, 2, 3]}}}, "controller.gains.K_s", "12 x 12"),
        (
            {"controller": {"gains": {"c1": [[1, 2], [2, 1]]}}},
            "controller.gains.c1",
            "positive definite",
        ),
        ({"controller": {"initial": {"q_hat": [1, 2, 3]}}}, "controller.initial.q_hat", "needs 2"),
        (
            {"controller": {"initial": {"theta_hat": [1, 2, 3]}}},
            "controller.initial.theta_hat",
            "needs 2",
        ),
        ({"controller": {"theta_nominal": [1, 2]}}, "controller.theta_nominal", "14 parameters"),
        ({"controller": {"adapted": ["link9.mass"]}}, "controller", "link9.mass"),
        ({"robot": {"source": "no_such_robot"}}, "robot", "no_such_robot"),
        ({"robot": {"locked_joints": ["wrist"]}}, "robot", "wrist"),
        ({"initial": {"q": [0, 0, 0]}}, "initial.q", "2 joints"),
        ({"sensors": {"q": {"noise_std": [1, 2, 3]}}}, "sensors", "n = 2"),
        (
            {"trajectory": {"kind": "hold", "parameters": {"q": [1, 2, 3]}}},
            "trajectory.parameters.q",
            "2 joints",
        ),
        (
            {
                "trajectory": {
                    "kind": "sinusoids",
                    "parameters": {"offset": [0, 0, 0], "amplitude": 0.1, "frequency": 1},
                }
            },
            "trajectory.parameters",
            "has 3 joints",
        ),
    ],
)
def test_errors_found_when_building_name_the_key_path(change, path, hint):
    """Errors only the arm can find (sizes, definiteness, names) also name the key path."""
    study = Study.from_dict(change)
    with pytest.raises(StudyError) as info:
        study.build()
    message = str(info.value)
    assert message.startswith(f"{path}"), message
    assert hint in message, message


def test_sections_built_on_their_own_report_like_a_file():
    """A section built by its constructor raises the same StudyError, at the file's key path.

    ``PlantSpec`` has the kinds ``"pinocchio"`` (the default) and ``"mujoco"``; the default kind
    is left out of ``to_dict`` (so the keys of existing runs stay).
    """
    from adaptive_ctrl.studies.schema import ControllerSpec, PinocchioPlantSpec, PlantSpec

    with pytest.raises(
        StudyError, match=r"^controller\.kind: unknown value 'lqr'; allowed values: ob"
    ):
        ControllerSpec(kind="lqr")
    with pytest.raises(StudyError, match=r"^controller\.gains\.Kd: missing; .*needs: Kd\.$"):
        ControllerSpec(kind="pd_gravity", gains={"Kp": 1.0})
    with pytest.raises(StudyError, match=r"^plant\.damping: must be non-negative, got -1\.0"):
        PlantSpec(damping=-1.0)
    with pytest.raises(
        StudyError, match=r"^plant\.kind: unknown value 'gazebo'; allowed values: p"
    ):
        Study.from_dict({"plant": {"kind": "gazebo"}})
    plant = PlantSpec(damping=0.5)
    assert isinstance(plant, PinocchioPlantSpec) and plant.kind == "pinocchio"
    assert Study.from_dict({"plant": {"kind": "pinocchio", "damping": 0.5}}).plant == plant
    assert Study().to_dict()["plant"] == {}
    assert Study.from_dict({"plant": {"damping": 0.5}}).to_dict()["plant"] == {"damping": 0.5}


def test_from_toml_errors_name_the_file(tmp_path):
    """A missing file, bad TOML and a bad key all raise StudyError naming the file."""
    with pytest.raises(StudyError, match="cannot read the study file"):
        Study.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("duration = = 1\n")
    with pytest.raises(StudyError, match="bad.toml' is not valid TOML"):
        Study.from_toml(bad)
    bad.write_text("[controller.gains]\nK_z = 1\n")
    with pytest.raises(StudyError, match=r"bad\.toml: controller\.gains\.K_z: unknown key"):
        Study.from_toml(bad)


def test_relative_urdf_source_is_relative_to_the_study_file(tmp_path):
    """robot.source = 'arm.urdf' is found beside the study file, wherever the command runs."""
    (tmp_path / "arm.urdf").write_text(PAPER_URDF.read_text())
    (tmp_path / "study.toml").write_text('[robot]\nsource = "arm.urdf"\n')
    study = Study.from_toml(tmp_path / "study.toml")
    assert study.robot.source == str(tmp_path / "arm.urdf")
    assert study.build().arm.n == 2


# -- the Study value ------------------------------------------------------------------------------
def test_study_is_frozen_and_picklable():
    """A study cannot be changed in place (fields nor tables) and pickles to an equal study."""
    study = paper_study("a")
    with pytest.raises(AttributeError):
        study.seed = 1  # type: ignore[misc]
    with pytest.raises(TypeError, match="read-only"):
        study.controller.gains["K_s"] = 1.0  # type: ignore[index]
    with pytest.raises(TypeError, match="read-only"):
        study.controller.gains.update(K_s=1.0)  # type: ignore[attr-defined]
    again = pickle.loads(pickle.dumps(study))
    assert again == study and again.key() == study.key()
    assert hash(study.controller.gains) == hash(again.controller.gains)


def test_with_values_sets_dotted_paths_and_checks_them():
    """with_values sets nested values (creating tables) and validates the result."""
    study = Study().with_values({"sensors.tau.noise_std": 0.3, "controller.gains.K_s": 7.0})
    assert study.sensors.tau == {"noise_std": 0.3}
    assert study.controller.gains["K_s"] == 7.0
    assert Study().with_values({"seed": 5}).seed == 5
    # noise_std and variance are two spellings of one setting: setting one drops the other.
    noisy = paper_study("a").with_values({"sensors.tau.noise_std": 0.1})
    assert noisy.sensors.tau == {"noise_std": 0.1, "bias_step": 0.5, "bias_time": 3.0}
    with pytest.raises(StudyError, match=r"^sensors\.tau\.noise_std: must be non-negative"):
        Study().with_values({"sensors.tau.noise_std": -1})
    with pytest.raises(StudyError, match="'duration' is a value, not a table"):
        Study().with_values({"duration.x": 1})
    with pytest.raises(StudyError, match=r"^controller\.gains\.K_z: unknown key"):
        Study().with_values({"controller.gains.K_z": 1})


def test_replace_swaps_whole_sections_and_checks_them():
    """replace() sets top-level fields or whole sections, and validates the result."""
    from adaptive_ctrl.studies.schema import ControllerSpec

    pd = ControllerSpec(kind="pd_gravity", gains={"Kp": 10.0, "Kd": 1.0})
    study = paper_study("a").replace(seed=4, controller=pd)
    assert study.seed == 4 and study.controller == pd
    assert study.trajectory == paper_study("a").trajectory
    with pytest.raises(StudyError, match=r"^duration: must be positive"):
        paper_study("a").replace(duration=-1.0)


def test_key_is_stable_and_depends_on_every_setting():
    """Equal studies have equal keys whatever the dict order; any change changes the key."""
    d = paper_study("a").to_dict()
    reordered = dict(reversed(list(d.items())))
    assert Study.from_dict(reordered).key() == paper_study("a").key()
    keys = {
        paper_study("a").key(),
        paper_study("a", seed=1).key(),
        paper_study("b").key(),
        paper_study("a", noisy=False).key(),
        paper_study("a").with_values({"controller.gains.K_s": 5.5}).key(),
    }
    assert len(keys) == 5
    assert all(len(k) == 16 and int(k, 16) >= 0 for k in keys)


# -- running --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_runs():
    """0.25 s of the paper's (a) and (b), noisy, and (a) with an exact sensor."""
    studies = {
        "a": paper_study("a", duration=0.25),
        "b": paper_study("b", duration=0.25),
        "a_clean": paper_study("a", noisy=False, duration=0.25),
    }
    return {k: s.run() for k, s in studies.items()}


def test_run_records_the_study_in_the_settings(short_runs):
    """Result.settings['study'] is the study's to_dict(); from_dict of it is the same study."""
    result = short_runs["a"]
    assert result.settings["study"] == paper_study("a", duration=0.25).to_dict()
    assert Study.from_dict(result.settings["study"]) == paper_study("a", duration=0.25)
    assert len(result) == 251 and result.t[-1] == pytest.approx(0.25)
    np.testing.assert_allclose(result.q[0], PAPER_Q0)


def test_controller_a_ignores_the_torque_sensor(short_runs):
    """(a)'s run is the same bit for bit with and without sensor noise; only meas_tau differs."""
    assert identical_runs(short_runs["a"], short_runs["a_clean"]) == ["meas_tau"]
    assert identical_runs(short_runs["a"], short_runs["a_clean"], ignore=["meas_tau"]) == []


def test_runs_are_deterministic_for_a_seed():
    """The same study twice gives the same arrays; another seed changes (b)'s run."""
    study = paper_study("b", duration=0.05)
    first, second = study.run(), study.run()
    assert identical_runs(first, second) == []
    other = study.with_values({"seed": 1}).run()
    assert "u" in identical_runs(first, other)


def test_compare_paper_reports_ratios_and_the_identity(short_runs):
    """compare_paper: both windows, the (b)/(a) ratios, theta_hat, and (a)'s identity."""
    comparison = compare_paper(
        short_runs["a"], short_runs["b"], result_a_clean=short_runs["a_clean"]
    )
    assert list(comparison["windows"]) == ["[0, 0.25] s", "[0.125, 0.25] s"]
    block = comparison["windows"]["[0.125, 0.25] s"]
    a, b = block["a"], block["b"]
    assert block["b_over_a"]["chatter_total"] == pytest.approx(
        b["chatter_total"] / a["chatter_total"]
    )
    assert a == summary_metrics(short_runs["a"], (0.125, 0.25))
    assert comparison["a_identical_without_noise"] is True
    assert comparison["theta_true"] == [1.0, 1.0]
    assert len(comparison["theta_hat_final"]["a"]) == 2
    text = paper_table_markdown(comparison)
    assert "| RMS tracking error ‖e_q‖ | rad |" in text
    assert "identical, bit for bit" in text


def test_summary_metrics_uses_the_torque_each_controller_uses(short_runs):
    """The torque error is tau_hat - tau for (a) and the sensor's tau_m - tau for (b)."""
    window = (0.0, 0.25)
    for name, signal in (("a", "tau_hat"), ("b", "tau_m")):
        result = short_runs[name]
        err = result.signals[signal] - result.tau
        expected = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
        assert summary_metrics(result, window)["rms_torque_error_norm"] == pytest.approx(expected)


# -- files ---------------------------------------------------------------------------------------
def test_write_atomic_replaces_and_leaves_no_temporary_file(tmp_path):
    """write_atomic writes text or bytes, replaces an old file, leaves nothing else, mode 0644."""
    target = tmp_path / "sub" / "out.txt"
    write_atomic(target, "first")
    write_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert [p.name for p in target.parent.iterdir()] == ["out.txt"]
    mask = os.umask(0o022)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask


@pytest.mark.parametrize("name", ["../x", "/abs/path", "a/b", ".", "..", "", " pad", "tab\there"])
def test_a_name_that_is_not_one_folder_name_is_refused(name):
    """The name names the folder results/<name>: a path, '..' or control characters are not."""
    with pytest.raises(StudyError, match=r"^name: names the output folder results/<name>"):
        paper_study("a").with_values({"name": name})


@pytest.mark.parametrize("name", ["paper_a", "my study 2", "réglage-1.b"])
def test_plain_folder_names_are_kept(name):
    assert paper_study("a").with_values({"name": name}).name == name


# -- a new duration -------------------------------------------------------------------------------
def test_a_new_duration_keeps_a_random_splines_time_scale():
    """A shorter run of a random spline is the start of the same motion, not a faster one."""
    from adaptive_ctrl.studies import any_arm_study

    study = any_arm_study("paper_2dof")
    assert study.duration == 5.0 and "duration" not in study.trajectory.parameters
    full = study.build().trajectory
    t = np.linspace(0.0, 1.0, 21)
    for short in (study.with_values({"duration": 1.0}), study.replace(duration=1.0)):
        assert short.duration == 1.0 and short.outputs.windows == ((0.0, 1.0), (0.5, 1.0))
        np.testing.assert_array_equal(short.build().trajectory.sample(t, 3), full.sample(t, 3))
    longer = study.with_values({"duration": 8.0}).build().trajectory
    np.testing.assert_array_equal(longer.evaluate(7.0, 1)[0], full.evaluate(5.0, 1)[0])
    np.testing.assert_array_equal(longer.evaluate(7.0, 1)[1], np.zeros(2))  # held at its end
    # A spline of its own duration, and the study at its own duration, are left as they are.
    own = study.with_values({"trajectory.parameters.duration": 2.0, "duration": 1.0})
    assert own.trajectory.parameters["duration"] == 2.0
    assert study.with_values({"duration": 5.0}) == study


def test_events_past_the_end_of_the_run_are_named():
    """A fault or payload at or after the end of the run is reported by its key path."""
    assert paper_study("a").missed_events() == ()
    assert paper_study("a", noisy=False, duration=2.0).missed_events() == ()
    (fault,) = paper_study("a", duration=2.0).missed_events()
    assert fault.startswith("sensors.tau.bias_time: the bias step at 3 s is at or after the end")
    payload = Study.from_toml(STUDIES / "panda_payload_mujoco_a.toml")
    assert payload.missed_events() == ()
    (late,) = payload.replace(duration=2.0).missed_events()
    assert late.startswith("plant.payload.time: the payload at 2 s is at or after the end")
