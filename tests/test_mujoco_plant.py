"""MuJoCo as the plant: its own compiler agrees with Pinocchio, and closed loops agree."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.exceptions import MissingExtraError, SimulationDiverged, SimulationError
from adaptive_ctrl.studies import Study

mujoco = pytest.importorskip("mujoco")

from adaptive_ctrl.sim.mujoco_plant import MujocoPlant, Table  # noqa: E402

TEST_ARMS = ["paper_2dof", "double_pendulum", "ur3", "ur5", "panda", "kinova", "xarm7", "talos_arm"]


def _actuator(arm: ac.Arm) -> ac.Actuator:
    if arm.name == "paper_2dof":
        return ac.Actuator.paper()
    return ac.Actuator.torque_source(arm.n, 20 * math.pi)


def _trajectory(arm: ac.Arm) -> ac.Trajectory:
    if arm.name == "paper_2dof":
        return ac.PaperTrajectory()
    return ac.random_spline(
        arm.n, arm.lower, arm.upper, duration=2.0, n_waypoints=5, rng=0, margin=0.45
    )


def _controller(kind: str, model: ac.NonMinimalModel, actuator: ac.Actuator) -> ac.Controller:
    if kind == "computed_torque":
        return ac.ComputedTorque(model, actuator, Kp=400.0, Kd=40.0)
    return ac.ObserverBacksteppingController(model, actuator)


# -- independence: MuJoCo's compiler against Pinocchio -------------------------------------------
def _pinocchio_terms(arm: ac.Arm, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = arm.model.createData()
    q_pin = arm.to_pinocchio(q)
    M = pin.crba(arm.model, data, q_pin)  # armature on the diagonal
    M = np.triu(M) + np.triu(M, 1).T
    return M, pin.rnea(arm.model, data, q_pin, v, np.zeros(arm.n))


@pytest.mark.parametrize(
    ("name", "options"),
    [(name, {}) for name in TEST_ARMS]
    + [
        ("ur5", {"armature": [0.3, 0.2, 0.1, 0.05, 0.02, 0.01]}),
        ("ur5", {"locked_joints": {"elbow_joint": 0.7}}),
        ("panda", {"locked_joints": {"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.01}}),
    ],
)
def test_mujoco_mass_matrix_and_bias_forces_equal_pinocchio(name, options):
    """MuJoCo's M (mj_fullM) and qfrc_bias equal Pinocchio's crba and rnea(q, v, 0) to 1e-10.

    Relative to the largest entry of Pinocchio's matrix (and of its bias vector), at seeded
    random states, with the armature of the arm (talos_arm's from its SRDF) on both diagonals
    and locked joints fixed at their values.
    """
    arm = ac.load_arm(name, **options)
    plant = MujocoPlant(arm, _actuator(arm))
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = arm.random_configuration(rng)
        v = rng.uniform(-2.0, 2.0, arm.n)
        M, bias = _pinocchio_terms(arm, q, v)
        M_mj = plant.mass_matrix(q)
        bias_mj = plant.bias_forces(q, v)
        assert np.max(np.abs(M_mj - M)) <= 1e-10 * np.max(np.abs(M))
        assert np.max(np.abs(bias_mj - bias)) <= 1e-10 * np.max(np.abs(bias))
    if np.any(arm.armature):
        assert np.allclose(np.diag(plant.model.dof_armature)[plant.dof_index, plant.dof_index],
                           arm.armature)  # fmt: skip


def test_mujoco_plant_takes_gravity_damping_and_friction_from_the_arm():
    """Gravity, damping and Coulomb friction (as frictionloss) reach MuJoCo's model by name."""
    arm = ac.load_arm("xarm7")
    plant = MujocoPlant(arm, _actuator(arm))
    assert np.array_equal(plant.model.opt.gravity, arm.gravity)
    assert np.array_equal(plant.model.dof_damping[plant.dof_index], arm.damping)
    assert np.array_equal(plant.model.dof_frictionloss[plant.dof_index], arm.friction)
    other = MujocoPlant(arm, _actuator(arm), damping=0.5, friction=0.0, limits=False)
    assert np.all(other.model.dof_damping == 0.5) and not np.any(other.model.dof_frictionloss)
    assert not np.any(other.model.jnt_limited)
    assert not np.any(plant.model.jnt_actfrclimited)  # the URDF's effort limits clamp nothing
    paper = ac.load_arm("paper_2dof")
    assert np.array_equal(MujocoPlant(paper, _actuator(paper)).model.opt.gravity, [0, -9.81, 0])


def test_collision_meshes_are_optional_and_carry_no_mass():
    """meshes=True keeps the URDF's collision meshes (package:// resolved), M is unchanged."""
    arm = ac.load_arm("panda")
    bare = MujocoPlant(arm, _actuator(arm))
    meshed = MujocoPlant(arm, _actuator(arm), meshes=True)
    assert bare.model.ngeom == 0 and bare.model.nmesh == 0
    assert meshed.model.nmesh > 0 and meshed.model.ngeom >= meshed.model.nmesh
    q = arm.random_configuration(np.random.default_rng(5))
    assert np.array_equal(meshed.mass_matrix(q), bare.mass_matrix(q))


# -- the same closed loop on both plants ---------------------------------------------------------
@pytest.mark.parametrize("actuation", ["filter", "ode"])
@pytest.mark.parametrize("controller", ["computed_torque", "observer_backstepping"])
@pytest.mark.parametrize("name", ["paper_2dof", "ur5", "panda"])
def test_the_same_run_agrees_on_mujoco_and_on_the_builtin_plant(name, controller, actuation):
    """2 s at 1 kHz: max |q_mujoco - q_pinocchio| <= 1e-5 rad, for (a) and computed torque.

    Why the tolerance holds: both plants integrate the same ODE with the input held over each
    period. With MuJoCo's filter actuator under its RK4 integrator at 1 ms, MuJoCo takes the
    very RK4 step the built-in plant takes (the activation is one more RK4 state), so the runs
    differ by round-off (measured 1e-16 to 2e-15 rad). With the actuator ODE integrated
    alongside, at 4 MuJoCo steps per period, the mean-torque coupling is second order in the
    step (measured 7e-8 to 4e-7 rad against the built-in plant at 4 RK4 steps).
    """
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    actuator = _actuator(arm)
    trajectory = _trajectory(arm)
    substeps = 1 if actuation == "filter" else 4
    timestep = 1e-3 / substeps
    runs = []
    for plant in (None, MujocoPlant(arm, actuator, timestep=timestep, actuation=actuation)):
        runs.append(
            ac.simulate(
                arm, actuator, _controller(controller, model, actuator), trajectory,
                duration=2.0, control_period=1e-3, plant=plant, substeps=substeps,
            )
        )  # fmt: skip
    builtin, mj = runs
    assert mj.settings["plant"]["kind"] == "mujoco"
    assert mj.settings["plant"]["actuation"] == actuation
    assert np.max(np.abs(mj.q - builtin.q)) <= 1e-5
    assert np.max(np.abs(mj.tau - builtin.tau)) <= 1e-4 * max(1.0, np.max(np.abs(builtin.tau)))
    # The loop did something that a plant mismatch would show: the arm moved and was driven.
    assert np.max(np.ptp(builtin.q, axis=0)) > 0.1
    assert np.max(np.abs(builtin.tau)) > 1.0


def test_a_payload_is_the_same_mass_on_both_plants():
    """After its time, MuJoCo's M and bias equal Pinocchio's with the payload, to 1e-10."""
    arm = ac.load_arm("panda")
    payload = ac.Payload(1.0, com=(0.02, -0.01, 0.2), inertia=(1e-3, 2e-3, 3e-3), time=1.0)
    builtin = ac.Plant(arm, _actuator(arm), payload=payload)
    plant = MujocoPlant(arm, _actuator(arm), payload=payload)
    after = builtin.model_with_payload
    assert after is not None
    data = after.createData()
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = arm.random_configuration(rng)
        v = rng.uniform(-2.0, 2.0, arm.n)
        M = pin.crba(after, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        bias = pin.rnea(after, data, q, v, np.zeros(arm.n))
        assert np.max(np.abs(plant.mass_matrix(q, t=1.0) - M)) <= 1e-10 * np.max(np.abs(M))
        assert np.max(np.abs(plant.bias_forces(q, v, t=1.5) - bias)) <= 1e-10 * np.max(np.abs(bias))
        M0, _ = _pinocchio_terms(arm, q, v)
        assert np.max(np.abs(plant.mass_matrix(q, t=0.5) - M0)) <= 1e-10 * np.max(np.abs(M0))
        assert np.max(np.abs(M - M0)) > 1e-3


def test_a_payload_run_agrees_on_both_plants_and_changes_the_run():
    """A 1 kg payload on the Panda's hand from t = 1 s, under computed torque.

    Before t = 1 s the runs agree to round-off. The built-in plant evaluates the last RK4 stage
    of the step that ends at the payload's time with the payload already on, MuJoCo switches
    at the step's start: that one stage (h / 6 of one acceleration difference) is the whole
    difference afterwards, measured 8e-5 rad at 1 ms steps; it shrinks with the step.
    """
    arm = ac.load_arm("panda")
    model = ac.NonMinimalModel(arm)
    actuator = _actuator(arm)
    trajectory = _trajectory(arm)
    payload = ac.Payload(1.0, com=(0.0, 0.0, 0.2), inertia=(1e-3, 2e-3, 3e-3), time=1.0)
    runs = []
    for plant in (
        ac.Plant(arm, actuator, payload=payload),
        MujocoPlant(arm, actuator, timestep=1e-3, payload=payload),
        MujocoPlant(arm, actuator, timestep=1e-3),
    ):
        runs.append(
            ac.simulate(
                arm, actuator, _controller("computed_torque", model, actuator), trajectory,
                duration=2.0, control_period=1e-3, plant=plant,
            )
        )  # fmt: skip
    builtin, mj, bare = runs
    before = mj.t <= 1.0
    assert np.max(np.abs(mj.q[before] - builtin.q[before])) <= 1e-12
    assert np.array_equal(bare.q[before], mj.q[before])
    assert np.max(np.abs(mj.q - builtin.q)) <= 2e-4
    assert np.max(np.abs(bare.q - mj.q)) > 1e-3  # the payload's own effect is larger


def test_a_dc_motor_runs_through_the_actuator_ode():
    """A DC motor (back-EMF: not a filter) is integrated alongside, and agrees to 1e-5 rad."""
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.dc_motor(50.0, 0.05, 0.05, 1.0, 1e-3, n=2)
    with pytest.raises(SimulationError, match=r"actuation='filter' needs a diagonal first-order"):
        MujocoPlant(arm, actuator, actuation="filter")
    plant = MujocoPlant(arm, actuator, timestep=1e-4)
    assert plant.actuation == "ode"
    runs = [
        ac.simulate(
            arm, actuator, _controller("computed_torque", model, actuator), ac.PaperTrajectory(),
            duration=1.0, control_period=1e-3, plant=p, substeps=10,
        )
        for p in (None, plant)
    ]  # fmt: skip
    assert np.max(np.abs(runs[1].q - runs[0].q)) <= 1e-5
    assert np.max(np.ptp(runs[0].q, axis=0)) > 0.1


def test_advance_carries_mujoco_state_and_restarts_from_any_state():
    """MujocoPlant.advance from its last state carries on; from another state it restarts."""
    arm = ac.load_arm("paper_2dof")
    actuator = _actuator(arm)
    plant = MujocoPlant(arm, actuator, timestep=1e-3)
    builtin = ac.Plant(arm, actuator)
    x0 = np.array([0.3, -0.2, 0.1, 0.0, 1.0, -1.0])
    u = np.array([2.0, -1.0])
    x1 = plant.advance(0.0, x0, u, 1e-3)
    x2 = plant.advance(1e-3, x1, u, 1e-3)
    again = plant.advance(0.0, x0, u, 1e-3)
    assert np.array_equal(again, x1)
    ref = builtin.advance(1e-3, builtin.advance(0.0, x0, u, 1e-3), u, 1e-3)
    assert np.allclose(x2, ref, rtol=0.0, atol=1e-12)
    assert not np.allclose(x2, x0)


# -- divergence ----------------------------------------------------------------------------------
def test_a_mujoco_warning_raises_simulation_diverged_with_the_partial_run(tmp_path, monkeypatch):
    """A blow-up that MuJoCo meets with a warning ends the run, with the run up to it."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = _actuator(arm)
    plant = MujocoPlant(arm, actuator, timestep=1e-3)
    controller = ac.ComputedTorque(model, actuator, Kp=1e14, Kd=1e7)
    with pytest.raises(SimulationDiverged) as info:
        ac.simulate(
            arm, actuator, controller, ac.PaperTrajectory(), duration=1.0,
            initial_state={"q": [0.5, 0.5]}, plant=plant, max_state=1e300,
        )  # fmt: skip
    err = info.value
    assert err.signal == "mujoco"
    assert "MuJoCo warned mjWARN_" in str(err)
    partial = err.result
    assert partial is not None and 1 <= partial.t.size < 1001
    assert partial.settings["diverged"]["signal"] == "mujoco"
    assert np.all(np.isfinite(partial.q))
    assert np.array_equal(err.last_state[:2], partial.q[-1])


def test_advance_refuses_a_state_mujoco_calls_unstable(tmp_path, monkeypatch):
    """A velocity MuJoCo refuses (|q_dot| > 1e10) raises SimulationDiverged, no silent reset."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to MUJOCO_LOG.TXT here
    arm = ac.load_arm("paper_2dof")
    plant = MujocoPlant(arm, _actuator(arm))
    with pytest.raises(SimulationDiverged, match=r"mjWARN_BADQVEL") as info:
        plant.advance(0.0, np.array([0.1, 0.2, 1e11, 0.0, 0.0, 0.0]), np.zeros(2), 1e-3)
    assert info.value.time == 0.0
    assert info.value.last_state[2] == 1e11
    # Afterwards the plant runs again from a good state.
    x = plant.advance(0.0, np.zeros(6), np.zeros(2), 1e-3)
    assert np.all(np.isfinite(x))


# -- the table ------------------------------------------------------------------------------------
def test_the_table_pushes_back():
    """With a table above the hanging tip, the tip rests on it; without, it falls through."""
    arm = ac.load_arm("double_pendulum")
    actuator = _actuator(arm)
    data = arm.model.createData()
    frame = arm.model.getFrameId(arm.end_frame)

    def tip_height(q: np.ndarray) -> float:
        pin.framesForwardKinematics(arm.model, data, arm.to_pinocchio(q))
        return float(data.oMf[frame].translation[2])

    q0 = np.array([0.6, 0.0])
    start = tip_height(q0)
    heights = {}
    for table in (None, Table(height=start - 0.05, center=(0.0, 0.0), half_size=(1.0, 1.0))):
        plant = MujocoPlant(arm, actuator, damping=0.0, table=table)
        x = np.concatenate((q0, np.zeros(4)))
        lowest = start
        for k in range(1000):
            x = plant.advance(k * 1e-3, x, np.zeros(2), 1e-3)
            lowest = min(lowest, tip_height(x[:2]))
        heights[table is None] = lowest
    assert heights[True] < start - 0.1  # swung down through where the table would be
    # Held by the top: the sphere (radius 0.02, centred on the tip) rests on the surface and
    # sinks into it by MuJoCo's soft contact only (a few mm on impact).
    surface = start - 0.05
    assert surface + 0.02 - 0.01 < heights[False] < surface + 0.02


# -- bad input -----------------------------------------------------------------------------------
def test_a_mujoco_plant_in_continuous_mode_is_refused():
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = _actuator(arm)
    plant = MujocoPlant(arm, actuator)
    controller = _controller("computed_torque", model, actuator)
    with pytest.raises(SimulationError, match=r"mode='continuous' .* MujocoPlant has none"):
        ac.simulate(
            arm, actuator, controller, ac.PaperTrajectory(), duration=0.1, plant=plant,
            mode="continuous",
        )  # fmt: skip
    with pytest.raises(SimulationError, match=r"integrator='solve_ivp' applies to the built-in"):
        ac.simulate(
            arm, actuator, controller, ac.PaperTrajectory(), duration=0.1, plant=plant,
            integrator="solve_ivp",
        )  # fmt: skip
    with pytest.raises(SimulationError, match=r"members of adaptive_ctrl.sim.PlantProtocol"):
        ac.simulate(arm, actuator, controller, ac.PaperTrajectory(), duration=0.1, plant=object())  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timestep": 0.0}, r"timestep must be a positive number \[s\]; got 0.0"),
        ({"timestep": "1e-3"}, r"timestep must be a positive number"),
        ({"integrator": "rk4"}, r"unknown MuJoCo integrator 'rk4': use one of \('RK4'"),
        ({"actuation": "exact"}, r"unknown actuation 'exact': use one of \('auto', 'filter'"),
        ({"payload": 1.0}, r"payload must be a Payload or None"),
        ({"table": 0.5}, r"table must be a Table or None"),
    ],
)
def test_bad_mujoco_plant_arguments_are_refused(kwargs, match):
    arm = ac.load_arm("paper_2dof")
    with pytest.raises(SimulationError, match=match):
        MujocoPlant(arm, _actuator(arm), **kwargs)


def test_bad_advance_arguments_are_refused():
    arm = ac.load_arm("paper_2dof")
    plant = MujocoPlant(arm, _actuator(arm))
    with pytest.raises(SimulationError, match=r"dt must be positive and finite \[s\]; got 0.0"):
        plant.advance(0.0, np.zeros(6), np.zeros(2), 0.0)
    with pytest.raises(SimulationError, match=r"substeps must be an integer >= 1 or None; got 0"):
        plant.advance(0.0, np.zeros(6), np.zeros(2), 1e-3, 0)
    with pytest.raises(SimulationError, match=r"is 1e\+06 steps, more than 1000: choose a larger"):
        MujocoPlant(arm, _actuator(arm), timestep=1e-9).advance(0, np.zeros(6), np.zeros(2), 1e-3)
    with pytest.raises(ac.ShapeError, match=r"the plant state has shape \(4,\); expected \(6,\)"):
        plant.advance(0.0, np.zeros(4), np.zeros(2), 1e-3)


def test_a_bad_table_is_refused():
    with pytest.raises(SimulationError, match=r"half_size and radius must be positive"):
        Table(height=0.1, radius=0.0)
    with pytest.raises(SimulationError, match=r"must be finite numbers"):
        Table(height=float("nan"))


def test_without_mujoco_the_plant_names_the_extra(monkeypatch):
    """A missing MuJoCo is a MissingExtraError (an ImportError) with the pip line."""
    monkeypatch.setitem(sys.modules, "mujoco", None)
    arm = ac.load_arm("paper_2dof")
    with pytest.raises(MissingExtraError, match=r'pip install -e "\.\[mujoco\]"'):
        MujocoPlant(arm, _actuator(arm))
    with pytest.raises(ImportError, match=r"mujoco"):
        Study.from_dict({"robot": {"source": "paper_2dof"}, "plant": {"kind": "mujoco"}}).build()


def test_importing_the_package_does_not_import_mujoco():
    code = (
        "import sys, adaptive_ctrl as ac; ac.simulate; ac.Plant; ac.MujocoPlant; "
        "print('mujoco' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- study files ---------------------------------------------------------------------------------
def _study(plant: dict, **top) -> dict:
    return {
        "name": "mj",
        "duration": 0.2,
        "robot": {"source": "paper_2dof"},
        "controller": {"kind": "computed_torque", "gains": {"Kp": 400.0, "Kd": 40.0}},
        "plant": plant,
        **top,
    }


def test_a_study_runs_on_mujoco_and_agrees_with_the_builtin_plant(tmp_path):
    """``[plant] kind = "mujoco"`` builds a MujocoPlant; the default stays the built-in Plant."""
    mj_study = Study.from_dict(_study({"kind": "mujoco", "timestep": 1e-3}))
    assert isinstance(mj_study.build().kwargs["plant"], MujocoPlant)
    default = Study.from_dict(_study({}))
    assert isinstance(default.build().kwargs["plant"], ac.Plant)
    assert "kind" not in default.to_dict()["plant"]
    assert Study.from_dict(mj_study.to_dict()) == mj_study
    (tmp_path / "mj.toml").write_text(mj_study.to_toml())
    assert Study.from_toml(tmp_path / "mj.toml") == mj_study
    a, b = mj_study.run(), default.run()
    assert a.settings["plant"]["kind"] == "mujoco"
    assert np.max(np.abs(a.q - b.q)) <= 1e-12


@pytest.mark.parametrize(
    ("study", "match"),
    [
        (
            _study({"kind": "bullet"}),
            r"^plant\.kind: unknown value 'bullet'; allowed values: pinocchio, mujoco\.",
        ),
        (
            _study({"kind": "mujoco", "coulomb_velocity": 0.01}),
            r"^plant\.coulomb_velocity: unknown key; the keys allowed in plant \(plant kind "
            r"'mujoco'\) are: .*timestep",
        ),
        (
            _study({"timestep": 1e-4}),
            r"^plant\.timestep: unknown key; the keys allowed in plant \(plant kind 'pinocchio'\)",
        ),
        (
            _study({"kind": "mujoco", "integrator": "rk4"}),
            r"^plant\.integrator: unknown value 'rk4'; allowed values: RK4, implicitfast",
        ),
        (
            _study({"kind": "mujoco", "table": {"radius": 0.1}}),
            r"^plant\.table\.height: missing; plant\.table \(a table\) needs: height",
        ),
        (
            _study({"kind": "mujoco"}, mode="continuous"),
            r"^plant\.kind: a 'mujoco' plant runs in mode 'digital' only",
        ),
        (
            _study({"kind": "mujoco"}, integrator="solve_ivp"),
            r"^integrator: 'solve_ivp' applies to plant kind 'pinocchio'",
        ),
    ],
)
def test_bad_plant_sections_are_refused_by_key_path(study, match):
    with pytest.raises(ac.StudyError, match=match):
        Study.from_dict(study)


def test_a_bad_table_value_in_a_study_names_its_key():
    with pytest.raises(ac.StudyError, match=r"^plant\.table\.radius: "):
        Study.from_dict(_study({"kind": "mujoco", "table": {"height": 0.1, "radius": 0.0}}))
    study = Study.from_dict(_study({"kind": "mujoco", "table": {"height": 0.1, "center": [1]}}))
    with pytest.raises(ac.StudyError, match=r"^plant\.table: Table: height, center \(x, y\)"):
        study.build()


# -- the MuJoCo studies --------------------------------------------------------------------------
STUDIES = Path(__file__).resolve().parents[1] / "studies"


@pytest.mark.parametrize("controller", ["a", "b", "ct"])
@pytest.mark.parametrize("scene", ["payload", "table"])
def test_the_mujoco_studies_build_their_scene(scene, controller):
    """Each of the six files builds a MujocoPlant with its payload or its table."""
    study = Study.from_toml(STUDIES / f"panda_{scene}_mujoco_{controller}.toml")
    plant = study.build().kwargs["plant"]
    assert isinstance(plant, MujocoPlant)
    if scene == "payload":
        expected = ac.Payload(1.0, (0.0, 0.0, 0.21), (6e-4, 6e-4, 6e-4), 2.0)
        assert plant.payload is not None and plant.payload.to_dict() == expected.to_dict()
        assert plant.table is None
    else:
        assert plant.payload is None and plant.table is not None
        assert plant.model.geom("table").id >= 0 and plant.model.geom("end_sphere").id >= 0


def test_the_table_study_holds_the_hand_on_the_surface():
    """Computed torque on the table: the reference goes 2 cm into the top, the hand stays on it."""
    study = Study.from_toml(STUDIES / "panda_table_mujoco_ct.toml")
    result = study.run()
    table = study.plant.table
    arm = ac.load_arm("panda")
    data = arm.model.createData()
    frame = arm.model.getFrameId(arm.end_frame)

    def tcp_height(q: np.ndarray) -> float:
        pin.framesForwardKinematics(arm.model, data, q)
        return float(data.oMf[frame].translation[2])

    touching = table["height"] + table["radius"]
    reference = min(tcp_height(q) for q in result.q_d[::20])
    reached = min(tcp_height(q) for q in result.q[::20])
    assert reference < touching - 0.015
    assert touching - 5e-3 < reached < touching
    # Pressing shows as a tracking error the free run does not have.
    free = Study.from_dict({**study.to_dict(), "plant": {}}).run()
    assert np.max(np.abs(result.q - result.q_d)) > 5 * np.max(np.abs(free.q - free.q_d))


def test_a_mujoco_study_runs_through_the_command(tmp_path):
    """adaptive-ctrl run on a MuJoCo study writes the result, metrics, figures and the replay."""
    from adaptive_ctrl.cli import main

    pytest.importorskip("meshcat")
    out = tmp_path / "out"
    argv = ["run", str(STUDIES / "panda_payload_mujoco_ct.toml"), "--out", str(out),
            "--duration", "0.2"]  # fmt: skip
    assert main(argv) == 0
    for name in ("study.toml", "result.npz", "metrics.json", "overview.png", "replay.html"):
        assert (out / name).is_file(), name
    result = ac.Result.load(out / "result.npz")
    assert result.settings["plant"]["kind"] == "mujoco"
    assert result.settings["plant"]["payload"]["time"] == 2.0
