"""Properties of ControlLoop: the loop of simulate() with the plant outside it."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.control.base import Controller
from adaptive_ctrl.exceptions import (
    SensorError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
    WatchdogTripped,
)
from adaptive_ctrl.sim import loop as loop_module
from adaptive_ctrl.sim.simulator import _stable_substeps

T = 1e-3
Q0_PAPER = [1.6 - math.pi / 4, 1 - math.pi / 6]


# -- helpers ------------------------------------------------------------------------------------
def paper_a(kernel: str = "auto") -> tuple[ac.Arm, ac.Actuator, Controller]:
    arm = ac.load_arm("paper_2dof")
    actuator = ac.Actuator.paper()
    controller = ac.ObserverBacksteppingController(
        ac.NonMinimalModel(arm), actuator, ac.BacksteppingGains.paper(),
        initial=ac.ObserverInitialState.paper(), observer="paper", kernel=kernel,
    )  # fmt: skip
    return arm, actuator, controller


def paper_b(kernel: str = "auto") -> tuple[ac.Arm, ac.Actuator, Controller]:
    arm = ac.load_arm("paper_2dof")
    actuator = ac.Actuator.paper()
    controller = ac.TorqueSensingBacksteppingController(
        ac.NonMinimalModel(arm), actuator, ac.BacksteppingGains.paper(),
        initial=ac.ObserverInitialState.paper(), observer="paper", kernel=kernel,
    )  # fmt: skip
    return arm, actuator, controller


def ur5_computed_torque() -> tuple[ac.Arm, ac.Actuator, Controller]:
    arm = ac.load_arm("ur5")
    actuator = ac.Actuator.paper(arm.n)
    return arm, actuator, ac.ComputedTorque(ac.NonMinimalModel(arm), actuator, 400.0, 40.0)


def drive_plant(
    arm: ac.Arm,
    actuator: ac.Actuator,
    loop: ac.ControlLoop,
    x0: np.ndarray,
    K: int,
    with_torque: bool = False,
) -> None:
    """Close the loop by hand on the package's Plant, as simulate() integrates it."""
    plant = ac.Plant(arm, actuator)
    substeps = _stable_substeps(actuator, T)
    n = arm.n
    x = np.array(x0, dtype=float)
    for k in range(K + 1):
        t = k * T
        u = loop.step(t, x[:n], x[n : 2 * n], x[2 * n :] if with_torque else None)
        if k == K:
            break
        x = plant.rk4_applied(t, x, u, T / substeps, substeps)


def reading(trajectory: ac.Trajectory, k: int) -> tuple:
    """The reference state at sample k, as a reading (t, q, q_dot)."""
    q, q_dot = trajectory.evaluate(k * T, 1)
    return k * T, q, q_dot


# -- the oracle: simulate() on the same arithmetic ----------------------------------------------
@pytest.mark.parametrize(
    "build, duration, with_torque",
    [(paper_a, 1.0, False), (paper_b, 0.5, True), (ur5_computed_torque, 0.3, False)],
    ids=["(a) paper_2dof", "(b) paper_2dof", "computed torque ur5"],
)
def test_the_loop_on_the_plant_is_simulate(build, duration, with_torque):
    """Driving Plant by hand through ControlLoop at 1 kHz logs simulate()'s q, u and signals."""
    arm, actuator, controller = build()
    trajectory = ac.PaperTrajectory() if arm.n == 2 else ac.Sinusoids(arm.neutral() + 0.2, 0.2, 0.5)
    initial = {"q": Q0_PAPER} if arm.n == 2 else None
    sensors = ac.Sensors.ideal(with_torque=with_torque, n=arm.n)
    expected = ac.simulate(
        arm, actuator, controller, trajectory, duration=duration, control_period=T,
        initial_state=initial, sensors=sensors, progress=False,
    )  # fmt: skip
    arm, actuator, controller = build()
    loop = ac.ControlLoop(controller, trajectory, rate=1.0 / T)
    x0 = np.concatenate((expected.q[0], expected.q_dot[0], expected.tau[0]))
    drive_plant(arm, actuator, loop, x0, len(expected) - 1, with_torque)
    got = loop.result()
    assert len(got) == len(expected)
    np.testing.assert_allclose(got.t, expected.t, rtol=0, atol=1e-15)
    scale = np.abs(expected.u).max()
    assert np.abs(got.q - expected.q).max() <= 1e-12
    assert np.abs(got.q_dot - expected.q_dot).max() <= 1e-10
    assert np.abs(got.u - expected.u).max() <= 1e-12 * scale
    np.testing.assert_allclose(got.q_d_ddot, expected.q_d_ddot, rtol=0, atol=1e-12)
    assert set(got.signals) == set(expected.signals)
    for key, value in expected.signals.items():
        np.testing.assert_allclose(got.signals[key], value, rtol=1e-12, atol=1e-12, err_msg=key)
    if with_torque:
        np.testing.assert_array_equal(got.meas_tau, got.tau)
        assert np.abs(got.tau - expected.tau).max() <= 1e-10
    else:
        assert got.meas_tau is None and np.all(np.isnan(got.tau))


# -- the first call -----------------------------------------------------------------------------
def test_the_first_call_resets_the_controller_at_its_sample():
    """The first call resets at (t, q, q_dot), even a used controller: the same u as a fresh one."""
    rng = np.random.default_rng(3)
    trajectory = ac.PaperTrajectory()
    t0 = 0.37
    q = trajectory.evaluate(t0, 0)[0] + rng.normal(scale=0.1, size=2)
    q_dot = rng.normal(size=2)
    _, _, used = paper_a()
    warm = ac.ControlLoop(used, trajectory)
    for k in range(5):
        warm.step(*reading(trajectory, k))
    _, _, fresh = paper_a()
    meas = ac.Measurement(np.array(q), np.array(q_dot))
    ref = ac.Reference.from_trajectory(trajectory, t0, 3)
    fresh.reset(t0, meas, ref)
    state0 = fresh.state.copy()
    u_fresh = fresh.step(t0, meas, ref, T)
    loop = ac.ControlLoop(used, trajectory)
    u = loop.step(t0, q, q_dot)
    np.testing.assert_array_equal(u, u_fresh)
    np.testing.assert_array_equal(used.state, fresh.state)
    assert not np.array_equal(state0, fresh.state)  # the step advanced the reset state


def test_the_input_is_saturated_by_the_controllers_actuator():
    """The input is clipped to the believed actuator's u_max; an actuator= argument overrides it."""
    arm = ac.load_arm("paper_2dof")
    limited = ac.Actuator(-20 * np.pi * np.eye(2), 100 * np.eye(2), u_max=[5.0, 2.0])
    controller = ac.ObserverBacksteppingController(
        ac.NonMinimalModel(arm), limited, ac.BacksteppingGains.paper(),
        initial=ac.ObserverInitialState.paper(), observer="paper",
    )  # fmt: skip
    trajectory = ac.PaperTrajectory()
    loop = ac.ControlLoop(controller, trajectory)
    u = loop.step(0.0, Q0_PAPER, [0.0, 0.0])
    raw = controller.signals["u"]  # the unsaturated input of (23)
    assert np.any(np.abs(raw) > [5.0, 2.0])  # the first input is large (v_hat(0) = 1)
    np.testing.assert_array_equal(u, np.clip(raw, [-5.0, -2.0], [5.0, 2.0]))
    np.testing.assert_array_equal(loop.result().u[0], u)
    _, _, other = paper_a()
    loose = ac.ControlLoop(other, trajectory, actuator=ac.Actuator.paper())
    np.testing.assert_array_equal(loose.step(0.0, Q0_PAPER, [0.0, 0.0]), raw)


# -- bad input ----------------------------------------------------------------------------------
BAD_READINGS = [
    (dict(q=[1.0, 2.0, 3.0]), ShapeError, r"q has shape \(3,\); expected \(2,\)"),
    (dict(q_dot=[[0.0, 0.0]]), ShapeError, r"q_dot has shape \(1, 2\); expected \(2,\)"),
    (dict(q="up"), ShapeError, r"q must be an array of 2 numbers; got 'up'"),
    (dict(q=[0.1, math.nan]), SensorError, r"q has non-finite entries at joints \[1\]"),
    (dict(q_dot=[math.inf, 0.0]), SensorError, r"q_dot has non-finite entries at joints \[0\]"),
    (dict(t=math.nan), SimulationError, r"t must be finite \[s\]; got nan"),
    (dict(t="now"), SimulationError, r"t must be a number \[s\]; got 'now'"),
    (dict(t=True), SimulationError, r"t must be a number \[s\]; got True"),
]


@pytest.mark.parametrize("bad, error, message", BAD_READINGS, ids=lambda v: str(v)[:30])
def test_a_bad_reading_is_refused_by_name_and_leaves_the_loop_as_it_was(bad, error, message):
    """Each bad argument gets its own error naming it, its shape and what is expected."""
    _, _, controller = paper_a()
    trajectory = ac.PaperTrajectory()
    loop = ac.ControlLoop(controller, trajectory)
    good = dict(t=0.0, q=Q0_PAPER, q_dot=[0.0, 0.0])
    loop.step(**good)
    state = controller.state.copy()
    args = {**good, "t": T, **bad}
    with pytest.raises(error, match=message):
        loop.step(**args)
    assert loop.samples == 1
    np.testing.assert_array_equal(controller.state, state)
    loop.step(**{**good, "t": T})  # the next good sample goes on
    assert len(loop.result()) == 2


def test_a_torque_reading_is_checked_like_the_others():
    """tau: wrong shape is a ShapeError, a non-finite entry a SensorError."""
    _, _, controller = paper_b()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    with pytest.raises(ShapeError, match=r"tau has shape \(3,\); expected \(2,\)"):
        loop.step(0.0, Q0_PAPER, [0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(SensorError, match=r"tau has non-finite entries at joints \[0\]"):
        loop.step(0.0, Q0_PAPER, [0.0, 0.0], [math.nan, 0.0])


def test_a_controller_that_reads_torque_needs_tau():
    """Controller (b) without tau is refused at the first call, naming needs_torque."""
    _, _, controller = paper_b()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    with pytest.raises(SensorError, match=r"torque_sensing_backstepping reads the joint torque"):
        loop.step(0.0, Q0_PAPER, [0.0, 0.0])
    loop.step(0.0, Q0_PAPER, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(SensorError, match=r"tau is missing at t = 0.001 s.*needs_torque"):
        loop.step(T, Q0_PAPER, [0.0, 0.0])


def test_tau_is_given_at_every_call_or_at_none():
    """A loop started without tau refuses one later (the log has no torque channel)."""
    _, _, controller = paper_a()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    loop.step(0.0, Q0_PAPER, [0.0, 0.0])
    with pytest.raises(SensorError, match=r"tau was not given at the first call"):
        loop.step(T, Q0_PAPER, [0.0, 0.0], [0.0, 0.0])


@pytest.mark.parametrize("t", [0.0, -T], ids=["same", "earlier"])
def test_time_must_increase(t):
    """A t equal to or before the previous sample's is refused with both times."""
    _, _, controller = paper_a()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    loop.step(0.0, Q0_PAPER, [0.0, 0.0])
    with pytest.raises(SimulationError, match=r"is not later than the previous sample's t = 0 s"):
        loop.step(t, Q0_PAPER, [0.0, 0.0])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(rate=0.0), r"rate must be positive and finite \[Hz\]; got 0.0"),
        (dict(rate="fast"), r"rate must be a number \[Hz\]; got 'fast'"),
        (dict(max_overrun=-1.0), r"max_overrun must be positive"),
        (dict(max_samples=0), r"max_samples must be an integer >= 1; got 0"),
        (dict(max_samples=2.5), r"max_samples must be an integer >= 1; got 2.5"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    _, _, controller = paper_a()
    with pytest.raises(SimulationError, match=message):
        ac.ControlLoop(controller, ac.PaperTrajectory(), **kwargs)


def test_sizes_that_disagree_are_refused():
    """A trajectory, actuator or hold command of another n is a ShapeError naming both sizes."""
    _, _, controller = paper_a()
    with pytest.raises(ShapeError, match=r"the trajectory \(Hold\) has n = 3 joints but the"):
        ac.ControlLoop(controller, ac.Hold([0.0, 0.0, 0.0]))
    with pytest.raises(ShapeError, match=r"the actuator \(paper\) has n = 3 joints"):
        ac.ControlLoop(controller, ac.PaperTrajectory(), actuator=ac.Actuator.paper(3))
    with pytest.raises(ShapeError, match=r"hold has shape \(3,\).*expected \(2,\), finite"):
        ac.ControlLoop(controller, ac.PaperTrajectory(), hold=[0.0, 0.0, 0.0])


def test_a_trajectory_without_the_jerk_is_refused_for_backstepping():
    """The reference order is checked when the loop is built, not at the first sample."""
    _, _, controller = paper_a()
    trajectory = ac.FunctionTrajectory(
        2,
        lambda t: np.array([math.sin(t), 0.0]),
        lambda t: np.array([math.cos(t), 0.0]),
        lambda t: np.array([-math.sin(t), 0.0]),
    )
    with pytest.raises(ac.TrajectoryError, match=r"needs derivatives of q_d up to order 3"):
        ac.ControlLoop(controller, trajectory)


class _Blows(Controller):
    """A stateless controller whose input goes non-finite from t = 3 ms."""

    name = "blows"

    def __init__(self) -> None:
        super().__init__()
        self.n = 2

    def evaluate(self, t, x_c, meas, ref):
        u = np.full(2, math.nan if t > 2.5e-3 else 1.0)
        self.signals = {"u": u}
        return u, np.zeros(0)


@pytest.mark.parametrize("max_samples", [100, 2], ids=["log", "ring"])
def test_a_non_finite_input_raises_with_the_run_so_far(max_samples):
    """SimulationDiverged says when; its result holds the samples before, untouched by it."""
    loop = ac.ControlLoop(_Blows(), ac.Hold([0.0, 0.0]), max_samples=max_samples)
    for k in range(3):
        loop.step(k * T, [float(k), 0.0], [0.0, 0.0])
    with pytest.raises(SimulationDiverged, match=r"blows returned a non-finite input") as err:
        loop.step(3 * T, [3.0, 0.0], [0.0, 0.0])
    assert err.value.signal == "u" and err.value.time == pytest.approx(3 * T)
    np.testing.assert_array_equal(err.value.last_state[:2], [3.0, 0.0])
    partial = err.value.result
    kept = range(3)[-max_samples:]
    np.testing.assert_allclose(partial.t, [k * T for k in kept])
    np.testing.assert_array_equal(partial.q[:, 0], list(kept))  # each row is its own sample
    assert partial.settings["diverged"]["signal"] == "u"
    np.testing.assert_array_equal(loop.result().q, partial.q)  # the log is as it was


# -- step() before reset() ----------------------------------------------------------------------
def _controllers():
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.paper()
    gains = ac.BacksteppingGains.paper()
    out = {}
    for cls in (ac.ObserverBacksteppingController, ac.TorqueSensingBacksteppingController):
        for kernel in ("numpy", "numba"):
            for observer in ("paper", "range"):
                out[f"{cls.__name__} {kernel} {observer}"] = cls(
                    model, actuator, gains, observer=observer, kernel=kernel
                )
    out["SlotineLi"] = ac.SlotineLi(model, actuator, 5.0, 5.0, 0.1)
    return out


STATEFUL = sorted(_controllers())


@pytest.mark.parametrize("name", STATEFUL)
def test_step_before_reset_says_to_call_reset(name):
    """A bare stateful controller's step() is a ShapeError naming the state, not numpy's error."""
    controller = _controllers()[name]
    meas = ac.Measurement(np.array(Q0_PAPER), np.zeros(2), np.zeros(2))
    ref = ac.Reference.from_trajectory(ac.PaperTrajectory(), 0.0, 3)
    with pytest.raises(
        ShapeError, match=r"has shape \(0,\);.*call reset\(\) before the first step"
    ):
        controller.step(0.0, meas, ref, T)
    controller.reset(0.0, meas, ref)
    assert np.all(np.isfinite(controller.step(0.0, meas, ref, T)))


@pytest.mark.parametrize("name", ["numpy", "SlotineLi"])
def test_evaluate_with_a_state_of_another_size_names_it(name):
    """The continuous form refuses an x_c of the wrong size, with the parts of the state."""
    controllers = _controllers()
    controller = controllers[
        "ObserverBacksteppingController numpy paper" if name == "numpy" else "SlotineLi"
    ]
    meas = ac.Measurement(np.array(Q0_PAPER), np.zeros(2))
    ref = ac.Reference.from_trajectory(ac.PaperTrajectory(), 0.0, 3)
    with pytest.raises(ShapeError, match=r"x_c has shape \(3,\); this controller's state \("):
        controller.evaluate(0.0, np.zeros(3), meas, ref)


@pytest.mark.parametrize("cls", [ac.PDGravity, ac.ComputedTorque], ids=lambda c: c.__name__)
def test_a_stateless_baseline_needs_no_reset(cls):
    """PD + gravity and computed torque have no state: step() before reset() gives the same u."""
    arm = ac.load_arm("paper_2dof")
    controller = cls(ac.NonMinimalModel(arm), ac.Actuator.paper(), 100.0, 20.0)
    meas = ac.Measurement(np.array(Q0_PAPER), np.array([0.3, -0.2]))
    ref = ac.Reference.from_trajectory(ac.PaperTrajectory(), 0.2, 2)
    before = controller.step(0.2, meas, ref, T)
    controller.reset(0.2, meas, ref)
    np.testing.assert_array_equal(controller.step(0.2, meas, ref, T), before)


# -- the log ------------------------------------------------------------------------------------
def _hold_loop(**kwargs) -> ac.ControlLoop:
    arm = ac.load_arm("paper_2dof")
    controller = ac.PDGravity(ac.NonMinimalModel(arm), ac.Actuator.paper(), 100.0, 20.0)
    return ac.ControlLoop(controller, ac.PaperTrajectory(), **kwargs)


def _run(loop: ac.ControlLoop, K: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for k in range(K):
        loop.step(k * T, rng.normal(size=2), rng.normal(size=2))


def test_the_log_grows_in_chunks_and_keeps_every_sample(monkeypatch):
    """A log that doubles from 8 rows holds what a preallocated one holds."""
    monkeypatch.setattr(loop_module, "_FIRST_CAPACITY", 8)
    grown, whole = _hold_loop(max_samples=1000), _hold_loop(max_samples=1000, preallocate=True)
    _run(grown, 100)
    _run(whole, 100)
    assert grown._log.N == 128 and whole._log.N == 1000
    a, b = grown.result(), whole.result()
    for (name, x), (_, y) in zip(a.arrays(), b.arrays(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_past_max_samples_the_log_keeps_the_last_ones_in_order():
    """A ring of 50 rows after 120 samples holds samples 70..119, oldest first."""
    ring, whole = _hold_loop(max_samples=50), _hold_loop()
    _run(ring, 120)
    _run(whole, 120)
    got, expected = ring.result(), whole.result().slice(70 * T - 1e-9, None)
    assert len(got) == 50 and ring.samples == 120
    for (name, x), (_, y) in zip(got.arrays(), expected.arrays(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)
    loop = got.settings["loop"]
    assert loop["dropped"] == 70 and loop["samples"] == 120 and loop["max_samples"] == 50
    assert got.settings["duration"] == pytest.approx(49 * T)


def test_result_before_any_sample_is_refused():
    with pytest.raises(SimulationError, match=r"no sample yet: call step\(\) first"):
        _hold_loop().result()


def test_the_result_works_with_metrics_plots_files_and_replay(tmp_path):
    """Metrics, the overview figure, save/load and the HTML replay accept the loop's Result."""
    arm, actuator, controller = paper_a()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    drive_plant(arm, actuator, loop, np.array([*Q0_PAPER, 0.0, 0.0, 0.0, 0.0]), 300)
    result = loop.result()
    metrics = result.metrics(window=(0.1, 0.3))
    assert metrics["samples"] == 201 and np.isfinite(metrics["rms_e_q_norm"])
    assert result.arm_name == "paper_2dof" and result.settings["mode"] == "external"
    assert result.settings["urdf"] == str(arm.urdf_path.resolve())
    from adaptive_ctrl.viz.plotting import plot_result, save_figure

    paths = save_figure(plot_result(result), tmp_path / "overview")
    assert all(p.stat().st_size > 0 for p in paths)
    back = ac.Result.load(result.save(tmp_path / "loop.npz"))
    np.testing.assert_array_equal(back.u, result.u)
    assert back.settings["loop"] == result.settings["loop"]
    pytest.importorskip("meshcat")
    from adaptive_ctrl.viz.viewer import export_html

    page = export_html(tmp_path / "replay.html", result, overlays=["e_q", "tau_hat"])
    assert "Plots: e_q, tau_hat per joint" in page.read_text()


# -- timing -------------------------------------------------------------------------------------
def test_the_timing_statistics_are_consistent():
    """The median <= p99 <= max, the first call apart; the Result's settings carry them."""
    loop = _hold_loop(rate=1e-3)  # a period of 1000 s: no step overruns it
    _run(loop, 200)
    timing = loop.timing()
    assert timing.steps == 200 and timing.period == 1000.0 and timing.budget == 1000.0
    assert 0.0 < timing.median <= timing.p99 <= timing.max
    assert timing.first > 0.0 and timing.overruns == 0 and timing.worst_overrun == 0.0
    assert timing.max_interval == pytest.approx(T)
    assert loop.last_step_time <= timing.max
    assert loop.result().settings["loop"] == {
        **timing.as_dict(),
        "samples": 200,
        "dropped": 0,
        "max_samples": loop.max_samples,
        "fault": None,
        "fault_sample": None,
    }
    assert re.match(r"200 steps at 0.001 Hz \(the first [0-9.]+ ms\): median", str(timing))


def test_every_step_overruns_a_nanosecond_period():
    """At 1 GHz each step after the first is an overrun; the worst is max / T."""
    loop = _hold_loop(rate=1e9)
    _run(loop, 50)
    timing = loop.timing()
    assert timing.overruns == 49
    assert timing.worst_overrun == pytest.approx(timing.max / timing.period)
    assert "49 overrun(s)" in str(timing)


# -- the watchdog -------------------------------------------------------------------------------
def test_the_watchdog_holds_after_a_bad_reading():
    """safe_step returns the hold command from a non-finite reading on, and says why."""
    brake = np.array([0.5, -0.5])
    loop = _hold_loop(hold=brake)
    q_d, q_d_dot = ac.PaperTrajectory().evaluate(0.0, 1)
    u0 = loop.safe_step(0.0, q_d, q_d_dot)
    assert loop.fault is None and not np.array_equal(u0, brake)
    assert np.array_equal(loop.safe_step(T, [math.nan, 0.0], q_d_dot), brake)
    assert re.match(r"t = 0.001 s \(sample 1\): SensorError: q has non-finite entries", loop.fault)
    assert np.array_equal(loop.safe_step(2 * T, q_d, q_d_dot), brake)  # latched
    assert loop.samples == 1
    assert loop.result().settings["loop"]["fault_sample"] == 1


def test_the_watchdog_holds_after_an_overrun_and_logs_the_hold():
    """An overrun (after the first call) trips it; the logged u of that sample is the hold."""
    loop = _hold_loop(rate=1e9)
    q_d, q_d_dot = ac.PaperTrajectory().evaluate(0.0, 1)
    first = loop.safe_step(0.0, q_d, q_d_dot)  # the first call is exempt
    assert loop.fault is None
    assert np.array_equal(loop.safe_step(T, q_d, q_d_dot), np.zeros(2))
    assert "the step took" in loop.fault and "budget of 0 us (1 periods)" in loop.fault
    u = loop.result().u
    np.testing.assert_array_equal(u[0], first)
    np.testing.assert_array_equal(u[1], np.zeros(2))


def test_the_watchdog_lets_a_wrong_size_raise():
    """A wrong array size is the caller's bug, not a fault to hold on."""
    loop = _hold_loop()
    with pytest.raises(ShapeError):
        loop.safe_step(0.0, [0.0], [0.0, 0.0])
    assert loop.fault is None


@pytest.mark.parametrize(
    "signal, value, message",
    [
        ("q_dot", 1e6, r"q_dot\[0\] = 1e\+06 rad/s is beyond its limit \|q_dot\[0\]\| <= 20 rad/s "
         r"\(2 x the URDF's velocity limit; set q_dot_limit to change it\)"),
        ("q", 1e8, r"q\[0\] = 1e\+08 rad is beyond its limit \|q\[0\]\| <= 3.76991 rad \(the "
         r"URDF's position limits widened by 10% of the range; set q_limit to change it\)"),
    ],
)  # fmt: skip
def test_an_absurd_reading_trips_the_watchdog_at_the_urdf_limits(signal, value, message):
    """q_dot = 1e6 rad/s or q = 1e8 rad on paper_2dof: held, not u = 1e10 or 1e21."""
    _, _, controller = paper_a()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    t, q, q_dot = reading(loop.trajectory, 0)
    loop.safe_step(t, q, q_dot)
    bad = {"q": q.copy(), "q_dot": q_dot.copy()}
    bad[signal][0] = value
    u = loop.safe_step(T, bad["q"], bad["q_dot"])
    np.testing.assert_array_equal(u, np.zeros(2))
    assert re.match(r"t = 0.001 s \(sample 1\): SensorError: " + message, loop.fault)
    with pytest.raises(SensorError, match=message):  # step() refuses it too
        ac.ControlLoop(paper_a()[2], ac.PaperTrajectory()).step(0.0, bad["q"], bad["q_dot"])


def test_a_torque_reading_beyond_twice_the_effort_limit_trips():
    """Controller (b) reads tau: 250 N m on a 100 N m joint is past 2 x 100 N m."""
    _, _, controller = paper_b()
    loop = ac.ControlLoop(controller, ac.PaperTrajectory())
    t, q, q_dot = reading(loop.trajectory, 0)
    loop.safe_step(t, q, q_dot, [0.0, 0.0])
    assert loop.fault is None
    loop.safe_step(T, q, q_dot, [0.0, -250.0])
    assert "tau[1] = -250 N m is beyond its limit |tau[1]| <= 200 N m (2 x the URDF's effort" in (
        loop.fault
    )


def test_the_default_limits_follow_the_urdf_and_can_be_set_or_lifted():
    """Panda: its position window widened by 10 % of each range, 2 x its rates.

    None where the URDF has none (double_pendulum: zero limits; its continuous variant: no
    position limit).
    """
    arm = ac.load_arm("panda")
    controller = ac.PDGravity(ac.NonMinimalModel(arm), ac.Actuator.paper(arm.n), 100.0, 20.0)
    loop = ac.ControlLoop(controller, ac.Hold(arm.neutral()))
    low, high, _ = loop.limits["q"]
    span = arm.upper - arm.lower
    np.testing.assert_allclose(low, arm.lower - 0.1 * span)
    np.testing.assert_allclose(high, arm.upper + 0.1 * span)
    np.testing.assert_allclose(loop.limits["q_dot"][1], 2 * arm.velocity_limit)
    np.testing.assert_allclose(loop.limits["tau"][1], 2 * arm.effort_limit)
    assert "u" not in loop.limits  # u is in the actuator's unit: no URDF limit
    for name in ("double_pendulum", "double_pendulum_continuous"):
        pendulum = ac.load_arm(name)
        pd = ac.PDGravity(ac.NonMinimalModel(pendulum), ac.Actuator.paper(), 100.0, 20.0)
        assert ac.ControlLoop(pd, ac.Hold([0.0, 0.0])).limits == {}, name
    given = ac.ControlLoop(controller, ac.Hold(arm.neutral()), q_dot_limit=1.0, q_limit=np.inf)
    assert "q" not in given.limits
    np.testing.assert_array_equal(given.limits["q_dot"][1], np.ones(arm.n))
    assert given.limits["q_dot"][2] == "q_dot_limit"


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(q_limit=-1.0), SimulationError, r"q_limit must be positive \(inf for no limit\)"),
        (dict(u_limit="big"), SimulationError, r"u_limit must be a positive number or \(2,\)"),
        (dict(tau_limit=[1.0, 2.0, 3.0]), ShapeError, r"tau_limit has shape \(3,\); expected"),
        (dict(q_dot_limit=math.nan), SimulationError, r"q_dot_limit must be positive"),
    ],
)
def test_bad_limits_are_refused(kwargs, error, message):
    _, _, controller = paper_a()
    with pytest.raises(error, match=message):
        ac.ControlLoop(controller, ac.PaperTrajectory(), **kwargs)


def test_an_input_beyond_u_limit_raises_from_step_and_trips_safe_step():
    """PD + gravity far from the reference asks more than u_limit = 1: a SimulationDiverged."""
    loop = _hold_loop(u_limit=1.0)
    with pytest.raises(SimulationDiverged, match=r"returned an input u\[0\] = .* is beyond its "
                       r"limit \|u\[0\]\| <= 1 \(unit of u\) \(u_limit\)") as info:  # fmt: skip
        loop.step(0.0, [2.0, 0.0], [0.0, 0.0])
    assert info.value.signal == "u" and loop.samples == 0
    held = _hold_loop(u_limit=1.0)
    np.testing.assert_array_equal(held.safe_step(0.0, [2.0, 0.0], [0.0, 0.0]), np.zeros(2))
    assert held.fault.startswith("t = 0 s (sample 0): SimulationDiverged: PD+gravity returned")


def test_under_warnings_as_errors_an_overflow_trips_instead_of_escaping():
    """With -W error, an overflow inside the step (here the numpy controller's) holds."""
    import warnings

    _, _, controller = paper_a(kernel="numpy")
    loop = ac.ControlLoop(controller, ac.PaperTrajectory(), q_limit=math.inf, q_dot_limit=math.inf)
    t, q, q_dot = reading(loop.trajectory, 0)
    loop.safe_step(t, q, q_dot)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u = loop.safe_step(T, q, [1e200, 0.0])
    np.testing.assert_array_equal(u, np.zeros(2))
    assert re.match(r"t = 0.001 s \(sample 1\): RuntimeWarning: overflow", loop.fault)


@pytest.mark.parametrize(
    "raised, holds",
    [
        (np.linalg.LinAlgError("Singular matrix"), True),
        (FloatingPointError("overflow encountered in multiply"), True),
        (MemoryError(), True),
        (TypeError("unsupported operand"), False),
        (AttributeError("no attribute 'x'"), False),
    ],
    ids=["LinAlgError", "FloatingPointError", "MemoryError", "TypeError", "AttributeError"],
)
def test_a_fault_inside_the_step_holds_and_a_programming_error_raises(monkeypatch, raised, holds):
    loop = _hold_loop()
    q_d, q_d_dot = ac.PaperTrajectory().evaluate(0.0, 1)
    loop.safe_step(0.0, q_d, q_d_dot)

    def failing(*args, **kwargs):
        raise raised

    monkeypatch.setattr(loop.controller, "step", failing)
    if holds:
        np.testing.assert_array_equal(loop.safe_step(T, q_d, q_d_dot), np.zeros(2))
        assert loop.fault.startswith(f"t = 0.001 s (sample 1): {type(raised).__name__}")
    else:
        with pytest.raises(type(raised)):
            loop.safe_step(T, q_d, q_d_dot)
        assert loop.fault is None


def test_step_after_a_trip_refuses_until_reset():
    """A tripped loop does not run the controller from step(); reset() starts a new run."""
    loop = _hold_loop()
    q_d, q_d_dot = ac.PaperTrajectory().evaluate(0.0, 1)
    loop.safe_step(0.0, q_d, q_d_dot)
    loop.safe_step(T, [math.nan, 0.0], q_d_dot)
    refused = (
        r"the watchdog has tripped \(t = 0.001 s \(sample 1\): SensorError: q has "
        r"non-finite .*until loop.reset\(\)"
    )
    with pytest.raises(WatchdogTripped, match=refused):
        loop.step(2 * T, q_d, q_d_dot)
    assert loop.samples == 1
    kept = loop.result()
    loop.reset()
    assert loop.fault is None and loop.samples == 0
    u = loop.step(0.0, q_d, q_d_dot)  # a first call again, at any t
    np.testing.assert_array_equal(u, kept.u[0])
    assert loop.result().settings["loop"]["fault"] is None


def test_a_preallocated_log_larger_than_memory_is_refused_when_built():
    """max_samples = 1e10 with preallocate: refused at once, 1e10 x (2 + 11 n) x 8 bytes."""
    _, _, controller = paper_a()
    with pytest.raises(SimulationError, match=r"preallocate=True with max_samples=10000000000 "
                       r"needs at least 1.92 TB for the log \(24 numbers of 8 bytes per sample\), "
                       r"more than this machine's .* of memory"):  # fmt: skip
        ac.ControlLoop(controller, ac.PaperTrajectory(), max_samples=10**10, preallocate=True)
    ac.ControlLoop(controller, ac.PaperTrajectory(), max_samples=10**10)  # grows: accepted


# -- an external simulator ----------------------------------------------------------------------
def test_mujoco_closed_loop_tracks_like_the_packages_plant():
    """Controller (a) on MuJoCo's model of paper_2dof tracks as on Plant, through ControlLoop.

    MuJoCo (RK4 at 0.1 ms, the actuator ODE integrated exactly alongside, its torque applied as
    the mean over each MuJoCo step) and the package's plant (RK4 at 1 ms) integrate the same
    equations, each to well under 1e-6 rad over 3 s (2.6e-7 rad apart here); the loop's run must
    then stay within 1e-5 rad of simulate()'s (the agreement asked of a MuJoCo plant), and its
    tracking error within 1e-5 rad of simulate()'s over [2.5, 3] s, where
    it has fallen to under a fifth of its size over the first 0.2 s.
    """
    mujoco = pytest.importorskip("mujoco")
    import scipy.linalg

    arm, actuator, controller = paper_a()
    trajectory = ac.PaperTrajectory()
    urdf = arm.urdf_path.read_text()
    urdf = re.sub(
        r"(<robot[^>]*>)", r'\1<mujoco><compiler discardvisual="true"/></mujoco>', urdf, count=1
    )
    model = mujoco.MjModel.from_xml_string(urdf)
    model.opt.gravity[:] = arm.gravity
    model.opt.timestep = 1e-4
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    dof = [int(model.joint(name).dofadr[0]) for name in arm.joint_names]
    qpos = [int(model.joint(name).qposadr[0]) for name in arm.joint_names]
    model.dof_armature[dof] = arm.armature
    data = mujoco.MjData(model)
    data.qpos[qpos] = Q0_PAPER
    data.qvel[dof] = trajectory.evaluate(0.0, 1)[1]
    h = model.opt.timestep
    Phi = scipy.linalg.expm(actuator.A * h)  # the exact step of tau_dot = A tau + D u
    Gamma = np.linalg.solve(actuator.A, (Phi - np.eye(2)) @ actuator.D)
    loop = ac.ControlLoop(controller, trajectory, rate=1.0 / T)
    tau = np.zeros(2)
    K = 3000
    for k in range(K + 1):
        u = loop.step(k * T, data.qpos[qpos], data.qvel[dof])
        if k == K:
            break
        for _ in range(round(T / h)):
            tau_next = Phi @ tau + Gamma @ u
            data.qfrc_applied[dof] = 0.5 * (tau + tau_next)
            mujoco.mj_step(model, data)
            tau = tau_next
    got = loop.result()
    arm, actuator, controller = paper_a()
    expected = ac.simulate(
        arm, actuator, controller, trajectory, duration=K * T, initial_state={"q": Q0_PAPER},
        progress=False,
    )  # fmt: skip
    assert np.abs(got.q - expected.q).max() < 1e-5
    window = (2.5, 3.0)
    e_mj = got.metrics(window=window)["max_e_q_norm"]
    e_sim = expected.metrics(window=window)["max_e_q_norm"]
    assert abs(e_mj - e_sim) < 1e-5
    assert e_mj < 0.2 * got.metrics(window=(0.0, 0.2))["max_e_q_norm"]  # it converges
