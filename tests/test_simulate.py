"""Properties of the closed-loop simulator: tracking, Lyapunov decrease, reproducibility, errors."""

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.control.base import Controller
from adaptive_ctrl.control.baselines import ComputedTorque, PDGravity, SlotineLi
from adaptive_ctrl.exceptions import (
    SensorError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
    TrajectoryError,
)
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.friction import JointFriction
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.plant import Plant
from adaptive_ctrl.sim.sensors import Channel, Sensors
from adaptive_ctrl.sim.simulator import simulate
from adaptive_ctrl.sim.trajectories import FunctionTrajectory, Hold, PaperTrajectory, Sinusoids

PANDA_POSE = np.array([0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8])


@pytest.fixture(scope="module")
def paper():
    arm = load_arm("paper_2dof")
    return arm, NonMinimalModel(arm)


@pytest.fixture(scope="module")
def panda():
    arm = load_arm("panda")
    return arm, NonMinimalModel(arm)


def _pd(model, actuator=None):
    return PDGravity(model, actuator or Actuator.paper(model.n), Kp=50.0, Kd=10.0)


def _panda_trajectory():
    return Sinusoids(offset=PANDA_POSE, amplitude=0.2, frequency=0.5)


def _holding_torque(arm, trajectory):
    q, q_dot, q_ddot = trajectory.evaluate(0.0, 2)
    return pin.rnea(arm.model, arm.model.createData(), q, q_dot, q_ddot)


class _Growing(Controller):
    """An open-loop input that grows like exp(t / 0.02): the plant must run away."""

    name = "growing"

    def __init__(self, n):
        super().__init__()
        self.n = n

    def evaluate(self, t, x_c, meas, ref):
        self.signals = {"gain": np.array(np.exp(t / 0.02))}
        return np.full(self.n, 1e3 * np.exp(t / 0.02)), np.zeros(0)


class _NaNAfter(Controller):
    """A controller whose signal 'z' and output turn NaN from t = 0.05 s."""

    name = "nan-after"

    def __init__(self, n):
        super().__init__()
        self.n = n

    def evaluate(self, t, x_c, meas, ref):
        value = np.nan if t >= 0.05 else 0.0
        self.signals = {"z": np.full(2, value)}
        return np.full(self.n, value), np.zeros(0)


class _InPlace(Controller):
    """A controller that updates one signal array in place at every step."""

    name = "in-place"

    def __init__(self, n):
        super().__init__()
        self.n = n
        self._counter = np.zeros(1)

    def evaluate(self, t, x_c, meas, ref):
        self._counter += 1.0
        self.signals = {"count": self._counter}
        return np.zeros(self.n), np.zeros(0)


class _NeedsJerk(_InPlace):
    name = "jerk-reader"
    reference_order = 3


class _NeedsTorque(_InPlace):
    name = "torque-reader"
    needs_torque = True


def _held_pose(panda, bandwidth=1e4):
    """Computed torque with the exact model on a fast torque source, holding a pose at rest."""
    arm, model = panda
    actuator = Actuator.torque_source(arm.n, bandwidth)
    plant = Plant(arm, actuator, damping=0.0, friction=0.0)
    trajectory = Hold(PANDA_POSE)
    ct = ComputedTorque(model, actuator, Kp=400.0, Kd=40.0)
    tau0 = _holding_torque(arm, trajectory)
    return (arm, actuator, ct, trajectory), {"plant": plant, "initial_state": {"tau": tau0}}, tau0


def test_computed_torque_with_a_perfect_model_holds_a_pose_to_round_off(panda):
    """Perfect model, at rest on a held pose with its holding torque: it stays there (1e-12)."""
    objects, run, tau0 = _held_pose(panda)
    result = simulate(*objects, duration=0.2, **run)
    assert np.abs(result.e_q).max() < 1e-12
    assert np.abs(result.tau - tau0).max() < 1e-9


def test_computed_torque_with_a_perfect_model_tracks_up_to_the_actuator_lag(panda):
    """Perfect model, torque source, continuous loop: max |e_q| ~ 1 / bandwidth, < 2e-5 at 1e4.

    With the model exact, the actuator lag is all that is left to cause an error.
    """
    arm, model = panda
    trajectory = _panda_trajectory()
    tau0 = _holding_torque(arm, trajectory)
    errors = {}
    for bandwidth, substeps in ((2e3, 2), (1e4, 8)):
        actuator = Actuator.torque_source(arm.n, bandwidth)
        plant = Plant(arm, actuator, damping=0.0, friction=0.0)
        ct = ComputedTorque(model, actuator, Kp=400.0, Kd=40.0, friction=JointFriction.none(arm.n))
        result = simulate(
            arm, actuator, ct, trajectory, duration=0.3, plant=plant, mode="continuous",
            substeps=substeps, initial_state={"tau": tau0},
        )  # fmt: skip
        errors[bandwidth] = np.abs(result.e_q).max()
    assert errors[1e4] < 2e-5
    assert 4.5 < errors[2e3] / errors[1e4] < 5.5, errors


def test_computed_torque_digital_loop_tracks_panda(panda):
    """Perfect model, fast actuator, 1 kHz zero-order hold: max |e_q| < 2e-4 rad over 1 s."""
    arm, model = panda
    trajectory = _panda_trajectory()
    actuator = Actuator.torque_source(arm.n, 1e4)
    plant = Plant(arm, actuator, damping=0.0, friction=0.0)
    ct = ComputedTorque(model, actuator, Kp=400.0, Kd=40.0, friction=JointFriction.none(arm.n))
    result = simulate(
        arm, actuator, ct, trajectory, duration=1.0, plant=plant, substeps=8,
        initial_state={"tau": _holding_torque(arm, trajectory)},
    )  # fmt: skip
    assert np.abs(result.e_q).max() < 2e-4
    assert len(result) == 1001


def test_slotine_li_lyapunov_function_never_increases(paper):
    """Slotine-Li with a torque source: V falls overall and no increment exceeds 1e-6 V.

    The paper's arm, continuous loop (the theory's setting).
    """
    arm, model = paper
    actuator = Actuator.torque_source(arm.n, 2e3)
    theta0 = model.true_parameters()
    theta0[model.select("masses")] = [1.5, 1.3]
    sl = SlotineLi(
        model, actuator, K_D=5.0, Lambda=5.0, Gamma=np.diag([1.0, 0.5]), theta_hat=theta0
    )
    result = simulate(
        arm, actuator, sl, PaperTrajectory(), duration=1.0, mode="continuous", substeps=2,
        initial_state={"q": [0.8, 0.5]},
    )  # fmt: skip
    V = result.signals["V"]
    assert V[-1] < 0.3 * V[0]
    assert np.all(np.diff(V) <= 1e-6 * V[:-1])
    theta_hat = result.signals["theta_hat"]
    assert theta_hat.shape == (1001, 2)
    np.testing.assert_array_equal(theta_hat[0], [1.5, 1.3])


def test_sensor_noise_is_reproducible_with_the_seed(paper):
    """Same seed -> identical Result; another seed -> different measurements and motion."""
    arm, model = paper

    def run(seed):
        sensors = Sensors(Channel(noise_std=1e-3), Channel(noise_std=1e-2), seed=123)
        return simulate(
            arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.2,
            sensors=sensors, seed=seed,
        )  # fmt: skip

    a, b, c = run(1), run(1), run(2)
    for (name, x), (_, y) in zip(a.arrays(), b.arrays(), strict=True):
        assert np.array_equal(x, y), name
    assert a.settings == b.settings
    assert not np.array_equal(a.meas_q, c.meas_q)
    assert not np.array_equal(a.q, c.q)
    assert np.abs(a.meas_q - a.q).max() > 1e-4  # the noise reaches the controller
    assert a.meas_tau is None


def test_the_digital_loop_holds_u_over_each_period(paper):
    """Each logged state is the plant integrated one period from the last under the logged u.

    To round-off: the loop's RK4 does its stage arithmetic in compiled code, ``integrate`` in
    numpy, in another order.
    """
    arm, model = paper
    actuator = Actuator.paper(2)
    plant = Plant(arm, actuator)
    result = simulate(arm, actuator, _pd(model), PaperTrajectory(), duration=0.05, plant=plant)
    states = np.concatenate((result.q, result.q_dot, result.tau), axis=1)
    steps = result.settings["substeps"]
    for k in range(len(result) - 1):
        x = plant.integrate(result.t[k], states[k], result.u[k], 1e-3, steps=steps)
        np.testing.assert_allclose(x, states[k + 1], rtol=1e-13, atol=1e-13)


def test_solve_ivp_agrees_with_rk4(paper):
    """The adaptive SciPy integrator and fixed-step RK4 give the same run to 1e-8."""
    arm, model = paper
    runs = [
        simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.1,
                 integrator=integrator, substeps=8)
        for integrator in ("rk4", "solve_ivp")
    ]  # fmt: skip
    np.testing.assert_allclose(runs[0].q, runs[1].q, atol=1e-8)
    np.testing.assert_allclose(runs[0].tau, runs[1].tau, atol=1e-6)


def test_continuous_mode_approaches_the_digital_loop_at_fast_sampling(paper):
    """At a short period, the digital and continuous loops of PD + gravity nearly agree."""
    arm, model = paper
    kwargs = {"duration": 0.2, "control_period": 1e-4, "substeps": 1}
    digital = simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), **kwargs)
    continuous = simulate(
        arm, Actuator.paper(2), _pd(model), PaperTrajectory(), mode="continuous", **kwargs
    )
    assert np.abs(digital.q - continuous.q).max() < 1e-5
    assert continuous.settings["mode"] == "continuous"


def test_default_initial_state_is_on_the_reference(paper):
    """With initial_state=None, q(0) = q_d(0), q_dot(0) = q_d_dot(0), tau(0) = 0."""
    arm, model = paper
    trajectory = PaperTrajectory()
    result = simulate(arm, Actuator.paper(2), _pd(model), trajectory, duration=0.01)
    q_d, q_d_dot = trajectory.evaluate(0.0, 1)
    np.testing.assert_array_equal(result.q[0], q_d)
    np.testing.assert_array_equal(result.q_dot[0], q_d_dot)
    np.testing.assert_array_equal(result.tau[0], 0.0)
    np.testing.assert_allclose(result.t, np.arange(11) * 1e-3)


def test_signals_are_copied_at_every_sample(paper):
    """A signal updated in place by the controller is logged sample by sample."""
    arm, _ = paper
    result = simulate(arm, Actuator.paper(2), _InPlace(2), PaperTrajectory(), duration=0.005)
    np.testing.assert_array_equal(result.signals["count"][:, 0], np.arange(1, 7))


def test_saturation_is_applied_and_logged(paper):
    """The logged u is the saturated input."""
    arm, model = paper
    actuator = Actuator.torque_source(2, 50.0, u_max=0.5)
    pd = PDGravity(model, actuator, Kp=1e3, Kd=10.0)
    result = simulate(
        arm, actuator, pd, PaperTrajectory(), duration=0.05, initial_state={"q": [0.0, 0.0]}
    )
    assert np.abs(result.u).max() == 0.5
    assert np.abs(result.signals["tau_cmd"]).max() > 0.5


def test_divergence_raises_with_a_partial_result(paper):
    """A runaway input raises SimulationDiverged: when, which signal, last state, partial run."""
    arm, _ = paper
    with pytest.raises(SimulationDiverged) as info:
        simulate(arm, Actuator.paper(2), _Growing(2), Hold([0.0, 0.0]), duration=2.0)
    error = info.value
    assert error.signal in ("q", "q_dot", "tau")
    assert 0.0 < error.time < 2.0
    assert np.all(np.isfinite(error.last_state)) and np.abs(error.last_state).max() < 1e6
    partial = error.result
    assert len(partial) >= 2 and partial.t[-1] < error.time
    assert np.isclose(partial.t[-1] + 1e-3, error.time)
    np.testing.assert_array_equal(error.last_state[:2], partial.q[-1])
    assert np.all(np.isfinite(partial.signals["gain"]))
    assert f"t = {error.time:.6g} s" in str(error)


def test_non_finite_input_raises_naming_the_signal(paper):
    """A NaN input raises SimulationDiverged naming the controller signal that went NaN."""
    arm, _ = paper
    with pytest.raises(SimulationDiverged, match="non-finite input") as info:
        simulate(arm, Actuator.paper(2), _NaNAfter(2), Hold([0.0, 0.0]), duration=0.2)
    assert info.value.signal == "z"
    assert np.isclose(info.value.time, 0.05)
    assert len(info.value.result) == 50


def test_progress_bar_can_be_forced(paper, capsys):
    """progress=True draws a tqdm bar on stderr; progress=False draws nothing."""
    arm, model = paper
    simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.05, progress=True)
    assert "simulate" in capsys.readouterr().err
    simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.05, progress=False)
    assert capsys.readouterr().err == ""


def test_settings_describe_the_run(paper):
    """The settings name the robot, controller (with gains), actuator and timing."""
    arm, model = paper
    result = simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.01, seed=4)
    s = result.settings
    assert s["robot"] == "paper_2dof" and result.arm_name == "paper_2dof"
    assert s["controller"] == "PD+gravity" and "Kp=50*I" in s["controller_repr"]
    assert s["rate"] == 1000.0 and s["seed"] == 4 and s["mode"] == "digital"
    assert s["substeps"] == 1 and s["integrator"] == "rk4"


def test_default_substeps_keep_rk4_stable_on_a_fast_actuator(panda):
    """substeps=None: 1 for the paper's actuator at 1 kHz, T |lambda| / 2 for a faster one.

    RK4 is unstable for h |lambda| > 2.785: a 1e4 1/s torque source at 1 kHz in one RK4 step
    diverges, the default's 5 steps hold the pose to round-off.
    """
    objects, run, _ = _held_pose(panda)
    result = simulate(*objects, duration=0.05, **run)
    assert result.settings["substeps"] == 5
    assert np.abs(result.e_q).max() < 1e-12
    with pytest.raises(SimulationDiverged):
        simulate(*objects, duration=0.05, substeps=1, **run)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"duration": 0.0}, SimulationError, "duration must be positive"),
        ({"duration": -1.0}, SimulationError, "duration must be positive"),
        ({"duration": 0.1, "control_period": 0.0}, SimulationError, "control_period must be"),
        ({"duration": 0.1, "control_period": -1e-3}, SimulationError, "control_period must be"),
        ({"duration": 0.1, "control_period": 0.2}, SimulationError, "longer than duration"),
        ({"duration": 0.1, "substeps": 0}, SimulationError, "substeps"),
        ({"duration": 0.1, "integrator": "euler"}, SimulationError, "unknown integrator"),
        ({"duration": 0.1, "mode": "hybrid"}, SimulationError, "unknown mode"),
        ({"duration": 0.1, "initial_state": {"q": [0.0]}}, ShapeError, r"initial_state\['q'\]"),
        ({"duration": 0.1, "initial_state": {"tau": np.zeros((2, 2))}}, ShapeError, "tau"),
        ({"duration": 0.1, "initial_state": {"qd": [0.0, 0.0]}}, SimulationError, "unknown keys"),
        ({"duration": 0.1, "initial_state": np.zeros(5)}, ShapeError, r"\(6,\)"),
    ],
)
def test_bad_settings_raise_named_errors(paper, kwargs, error, match):
    """Every bad timing, integrator, mode or initial state raises its named error."""
    arm, model = paper
    with pytest.raises(error, match=match):
        simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), **kwargs)


def test_mismatched_sizes_raise_shape_error(paper, panda):
    """A trajectory, controller or actuator for another n than the arm's raises ShapeError."""
    arm, model = paper
    _, panda_model = panda
    with pytest.raises(ShapeError, match="trajectory"):
        simulate(arm, Actuator.paper(2), _pd(model), Hold(np.zeros(3)), duration=0.1)
    with pytest.raises(ShapeError, match="controller"):
        simulate(arm, Actuator.paper(2), _pd(panda_model), PaperTrajectory(), duration=0.1)
    with pytest.raises(ShapeError, match="actuator"):
        simulate(arm, Actuator.paper(3), _pd(model), PaperTrajectory(), duration=0.1)


def test_missing_third_derivative_raises_trajectory_error(paper):
    """A controller needing q_d_dddot refuses a trajectory without it, saying which is missing."""
    arm, _ = paper
    no_jerk = FunctionTrajectory(
        2, lambda t: np.zeros(2), lambda t: np.zeros(2), lambda t: np.zeros(2)
    )
    with pytest.raises(TrajectoryError, match="jerk-reader needs .*third derivative"):
        simulate(arm, Actuator.paper(2), _NeedsJerk(2), no_jerk, duration=0.1)


def test_missing_torque_sensor_raises_sensor_error(paper):
    """A controller that reads tau refuses sensors without a torque channel, naming itself."""
    arm, _ = paper
    with pytest.raises(SensorError, match="torque-reader"):
        simulate(arm, Actuator.paper(2), _NeedsTorque(2), PaperTrajectory(), duration=0.1,
                 sensors=Sensors.ideal())  # fmt: skip
    result = simulate(arm, Actuator.paper(2), _NeedsTorque(2), PaperTrajectory(), duration=0.01)
    np.testing.assert_array_equal(result.meas_tau, result.tau)


def test_continuous_mode_refuses_noisy_sensors(paper):
    """Continuous mode measures exactly; noisy sensors are refused."""
    arm, model = paper
    with pytest.raises(SimulationError, match="exact measurements"):
        simulate(arm, Actuator.paper(2), _pd(model), PaperTrajectory(), duration=0.1,
                 mode="continuous", sensors=Sensors(Channel(noise_std=0.1)))  # fmt: skip


@pytest.mark.parametrize("mode", ["digital", "continuous"])
def test_callback_sees_every_logged_sample(paper, mode):
    """callback(t, q, q_d) is called at every logged sample with the logged q and q_d."""
    arm, model = paper
    seen = []
    result = simulate(
        arm, Actuator.paper(), _pd(model), PaperTrajectory(), duration=0.05, mode=mode,
        callback=lambda t, q, q_d: seen.append((t, q, q_d)),
    )  # fmt: skip
    assert len(seen) == len(result)
    np.testing.assert_array_equal([s[0] for s in seen], result.t)
    np.testing.assert_array_equal(np.array([s[1] for s in seen]), result.q)
    np.testing.assert_allclose(np.array([s[2] for s in seen]), result.q_d, rtol=0, atol=1e-15)
