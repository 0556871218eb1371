"""The paper's example (Section V) in closed loop: convergence, digital versus continuous, noise."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_ctrl.control.backstepping import (
    ObserverBacksteppingController,
    ObserverInitialState,
    TorqueSensingBacksteppingController,
)
from adaptive_ctrl.control.gains import BacksteppingGains
from adaptive_ctrl.control.lyapunov import lyapunov_terms
from adaptive_ctrl.exceptions import SimulationDiverged
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.plant import Plant
from adaptive_ctrl.sim.sensors import Channel, Sensors
from adaptive_ctrl.sim.simulator import simulate
from adaptive_ctrl.sim.trajectories import PaperTrajectory

Q0 = {"q": [1.6 - np.pi / 4, 1 - np.pi / 6]}


@pytest.fixture(scope="module")
def setup():
    arm = load_arm("paper_2dof")
    return arm, NonMinimalModel(arm), Actuator.paper(), PaperTrajectory()


def _controller(setup, kind="a", **options):
    _, model, actuator, _ = setup
    cls = ObserverBacksteppingController if kind == "a" else TorqueSensingBacksteppingController
    options.setdefault("observer", "paper")
    return cls(
        model, actuator, BacksteppingGains.paper(), initial=ObserverInitialState.paper(), **options
    )


def _run(setup, controller, **kwargs):
    arm, _, actuator, trajectory = setup
    kwargs.setdefault("initial_state", Q0)
    kwargs.setdefault("control_period", 1e-3)
    return simulate(arm, actuator, controller, trajectory, **kwargs)


@pytest.fixture(scope="module")
def continuous_run(setup):
    controller = _controller(setup)
    result = _run(setup, controller, duration=6.0, mode="continuous", substeps=2)
    return controller, result


def test_continuous_paper_example_converges(setup, continuous_run):
    """Noise-free, continuous: e_q and tau_tilde converge; the error after 5 s is ~1e-3 rad."""
    _, result = continuous_run
    e = np.abs(result.e_q)
    late = result.t >= 5.0
    early = result.t <= 0.5
    assert e[late].max() < 1e-2
    assert e[late].max() < 0.1 * e[early].max()
    tau_t = np.abs(result.tau - result.signals["tau_hat"])
    assert tau_t[late].max() < 0.05 * tau_t[0].max()
    # The RMS error keeps falling from window to window.
    rms = [result.metrics(window=(t0, t0 + 1.0))["rms_e_q_norm"] for t0 in (1.0, 3.0, 5.0)]
    assert rms[0] > rms[1] > rms[2]


def test_lyapunov_function_decreases_after_the_transient(setup, continuous_run):
    """V decreases after the initial transient, and its derivative is the sum of its terms."""
    controller, result = continuous_run
    terms = lyapunov_terms(result.slice(0.0, 6.0), controller)
    V, t = terms["V"], result.t
    after = t >= 0.05
    # V falls by orders of magnitude and never rises by more than 1% of its value on the way.
    assert V[-1] < 1e-2 * V[0]
    rises = np.diff(V[after]) / V[after][:-1]
    assert rises.max() < 1e-2
    # The sum of the terms matches the numerical derivative of V (away from the stiff start).
    window = (t > 0.5) & (t < 5.9)
    np.testing.assert_allclose(
        terms["V_dot"][window],
        terms["V_dot_numeric"][window],
        atol=2e-2 * np.abs(terms["V_dot"][window]).max(),
    )


def test_digital_1khz_matches_the_continuous_loop(setup, continuous_run):
    """At 1 kHz the semi-implicit digital controller tracks the continuous loop to about 1%.

    Over the whole run the deviation is under 2 % of each joint's largest error; over [5, 6] s,
    where the error is down to about 1e-3 rad, under 10 % (measured: 5.4 %).
    """
    _, cont = continuous_run
    digital = _run(setup, _controller(setup), duration=6.0)
    np.testing.assert_allclose(digital.t, cont.t)
    scale = np.abs(cont.e_q).max(axis=0)
    deviation = np.abs(digital.e_q - cont.e_q).max(axis=0) / scale
    assert deviation.max() < 0.02, deviation
    late = cont.t >= 5.0
    rel = np.abs(digital.e_q[late] - cont.e_q[late]).max() / np.abs(cont.e_q[late]).max()
    assert rel < 0.1, rel


def test_forward_euler_diverges_at_1khz(setup):
    """Forward Euler on the observer diverges at 1 kHz (its stiff mode needs T < 0.74 ms)."""
    with pytest.raises(SimulationDiverged) as err:
        _run(setup, _controller(setup, discretization="euler"), duration=0.5)
    assert err.value.time < 0.1
    assert err.value.result is not None and len(err.value.result) > 1


def test_semi_implicit_is_stable_at_2ms(setup):
    """The semi-implicit update still works at a 2 ms control period."""
    result = _run(setup, _controller(setup), duration=2.0, control_period=2e-3)
    assert np.abs(result.e_q[-1]).max() < 0.03


def test_controller_a_ignores_the_torque_sensor(setup):
    """(a) never reads the sensor: its run is identical with a clean and a noisy, faulty sensor."""
    clean = Sensors(tau=Channel())
    noisy = Sensors.paper_torque_fault()
    runs = [
        _run(setup, _controller(setup), duration=4.0, sensors=s, seed=5) for s in (clean, noisy)
    ]
    for name in ("q", "q_dot", "tau", "u"):
        np.testing.assert_array_equal(getattr(runs[0], name), getattr(runs[1], name))
    assert not np.array_equal(runs[0].meas_tau, runs[1].meas_tau)


def test_controller_b_degrades_with_noise_and_fault(setup):
    """(b) reads the sensor: noise raises the chatter of u and the 0.5 N m fault biases tracking."""
    clean = _run(setup, _controller(setup, "b"), duration=5.0, sensors=Sensors(tau=Channel()))
    noise_only = Sensors(tau=Channel.from_variance(0.05))
    noisy = _run(setup, _controller(setup, "b"), duration=5.0, sensors=noise_only, seed=1)
    faulty = _run(
        setup, _controller(setup, "b"), duration=5.0, sensors=Sensors.paper_torque_fault(), seed=1
    )
    window = (3.5, 5.0)
    m_clean, m_noisy, m_faulty = (r.metrics(window=window) for r in (clean, noisy, faulty))
    assert np.all(m_noisy["chatter"] > 5 * m_clean["chatter"])
    assert m_faulty["rms_e_q_norm"] > 2 * m_clean["rms_e_q_norm"]


def test_clean_torque_sensing_tracks_about_as_well(setup):
    """With a clean sensor, (b) reads the true torque and tracks about as well as (a).

    Not better: with the paper's adaptation law, (a) tracks slightly better (over [5, 10] s of
    the paper's study 1.217e-3 rad against 1.303e-3).
    """
    a = _run(setup, _controller(setup), duration=5.0)
    b = _run(setup, _controller(setup, "b"), duration=5.0, sensors=Sensors(tau=Channel()))
    window = (4.0, 5.0)
    ratio = b.metrics(window=window)["rms_e_q_norm"] / a.metrics(window=window)["rms_e_q_norm"]
    assert 0.8 <= ratio <= 1.25, ratio


def test_the_plant_is_frictionless_here(setup):
    """The paper's arm has no damping or friction in its URDF (the identities assume none)."""
    arm, _, actuator, _ = setup
    plant = Plant(arm, actuator)
    np.testing.assert_array_equal(plant.damping, 0.0)
    np.testing.assert_array_equal(plant.friction, 0.0)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_controller_a_tracks_on_3d_arms(name):
    """(a) tracks a spline on panda and ur5, all parameters adapted from a 20% overestimate.

    The gyroscopic extension is on; the run stays bounded and the error shrinks over it.
    """
    from adaptive_ctrl.sim.trajectories import random_spline

    arm = load_arm(name)
    model = NonMinimalModel(arm)
    actuator = Actuator.paper(arm.n)
    nominal = model.true_parameters() * 1.2
    M_nominal = model.mass_matrix(nominal)
    gains = BacksteppingGains(K_L=20.0, K_s=20.0 * M_nominal, K_o2=1000.0 * M_nominal, Gamma1=1e-5)
    controller = ObserverBacksteppingController(
        model, actuator, gains, adapted="all", theta_nominal=nominal, gyroscopic=True
    )
    rng = np.random.default_rng(0)
    trajectory = random_spline(
        arm.n, arm.lower, arm.upper, duration=3.0, n_waypoints=3, rng=rng, margin=0.3
    )
    result = simulate(arm, actuator, controller, trajectory, duration=3.0)
    early = result.metrics(window=(0.0, 1.5))["rms_e_q_norm"]
    late = result.metrics(window=(2.5, 3.0))["rms_e_q_norm"]
    assert late < 0.05
    assert late < 0.5 * early
    assert result.signals["theta_hat"].shape[1] == 7 * arm.n


@pytest.mark.slow
def test_the_paper_study_matches_an_independent_implementation():
    """The paper's study matches an independent implementation of the paper's example.

    At 1 kHz, (a) and (b) with an exact sensor, with the paper's law (20): RMS ||e_q||
    over [5, 10] s 1.217e-3 rad (a), 1.303e-3 (b), theta_hat(10) of (a) (1.403, 1.031); within
    10 %. The law driven by Y(rho) instead gave 5.9e-3 and (1.402, 1.954).
    """
    from adaptive_ctrl.studies import paper_study

    a = paper_study("a", noisy=False).run()
    b = paper_study("b", noisy=False).run()
    assert a.metrics(window=(5.0, 10.0))["rms_e_q_norm"] == pytest.approx(1.217e-3, rel=0.1)
    assert b.metrics(window=(5.0, 10.0))["rms_e_q_norm"] == pytest.approx(1.303e-3, rel=0.1)
    np.testing.assert_allclose(a.signals["theta_hat"][-1], [1.403, 1.031], rtol=0.1)
