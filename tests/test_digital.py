"""The trapezoidal digital step (docs/theory.md, section 12).

Oracles: the numpy statement of the controller (the compiled kernel must agree), a fine RK4
solution of the controller's continuous-time ODE, to which the step's error must fall as T^2,
and the continuous-time loop, whose parameter estimates the digital loop must approach.
"""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_ctrl.control.backstepping import (
    ObserverBacksteppingController,
    TorqueSensingBacksteppingController,
)
from adaptive_ctrl.control.base import Measurement, Reference
from adaptive_ctrl.exceptions import GainError
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.nonminimal import NonMinimalModel

CLASSES = (ObserverBacksteppingController, TorqueSensingBacksteppingController)


def _controller(cls, name, kernel="numpy", **options):
    arm = load_arm(name)
    model = NonMinimalModel(arm)
    actuator = Actuator.torque_source(arm.n, 20 * np.pi)
    nominal = 1.2 * model.true_parameters()
    return arm, cls(model, actuator, theta_nominal=nominal, kernel=kernel, **options)


def _samples(arm, rng, count):
    """A smooth-ish sequence of measurements and references, one per period."""
    q0 = arm.random_configuration(rng)
    n = arm.n
    out = []
    for k in range(count):
        q = q0 + 0.01 * k * np.ones(n)
        out.append(
            (
                Measurement(q, 0.3 * np.ones(n) + 0.01 * rng.normal(size=n), np.zeros(n)),
                Reference(q + 0.01, 0.3 * np.ones(n), np.zeros(n), np.zeros(n)),
            )
        )
    return out


@pytest.mark.parametrize("cls", CLASSES)
@pytest.mark.parametrize(
    ("name", "options"),
    [
        ("paper_2dof", {"observer": "paper", "friction": "none"}),
        ("paper_2dof", {}),
        ("panda", {}),
        ("xarm7", {"friction": "adapt"}),
    ],
)
def test_trapezoidal_step_on_both_kernels(cls, name, options):
    """The compiled and the numpy kernels give the same trapezoidal run, step by step."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(7)
    arm, oracle = _controller(cls, name, "numpy", discretization="trapezoidal", **options)
    _, compiled = _controller(cls, name, "numba", discretization="trapezoidal", **options)
    assert compiled.kernel == "numba"
    samples = _samples(arm, rng, 6)
    for c in (oracle, compiled):
        c.reset(0.0, *samples[0])
    for k, (meas, ref) in enumerate(samples):
        u_o = oracle.step(k * 1e-3, meas, ref, 1e-3)
        u_c = compiled.step(k * 1e-3, meas, ref, 1e-3)
        scale = np.linalg.norm(oracle.state)
        assert np.linalg.norm(compiled.state - oracle.state) <= 1e-12 * scale, k
        assert np.linalg.norm(u_c - u_o) <= 1e-12 * np.linalg.norm(u_o), k


def _continuous_solution(controller, meas, ref, x0, duration, h=2.5e-5):
    """The controller's continuous-time ODE along fixed samples, by fine RK4 (the oracle)."""
    x = x0.copy()

    def f(y):
        return controller.evaluate(0.0, y, meas, ref)[1]

    for _ in range(round(duration / h)):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _digital_error(cls, discretization, period, horizon=0.016):
    arm, c = _controller(cls, "paper_2dof", "numpy", discretization=discretization, friction="none")
    rng = np.random.default_rng(3)
    ((meas, ref),) = _samples(arm, rng, 1)
    c.reset(0.0, meas, ref)
    x0 = c.state.copy()
    x0[c._layout["w"]] += 0.2  # an observer error to settle
    steps = round(horizon / period)
    c.state = x0.copy()
    for k in range(steps):
        c.step(k * period, meas, ref, period)
    if discretization == "trapezoidal":
        # The state held between samples is the predictor: finish the last period.
        c.step(steps * period, meas, ref, period)
        c.state = c._trapezoid["x"]
    exact = _continuous_solution(c, meas, ref, x0, steps * period)
    return np.linalg.norm(c.state - exact) / np.linalg.norm(exact - x0)


@pytest.mark.parametrize("cls", CLASSES)
def test_trapezoidal_step_is_second_order(cls):
    """Against the continuous-time solution, halving T divides the error by about 4.

    Along fixed samples the digital step must approach the controller's ODE: for (a) that needs
    the held input extrapolated to the middle of each period, since (18) integrates it. The
    semi-implicit step, for contrast, is first order (about 2).
    """
    trap = [_digital_error(cls, "trapezoidal", T) for T in (1e-3, 5e-4)]
    semi = [_digital_error(cls, "semi-implicit", T) for T in (1e-3, 5e-4)]
    assert trap[0] / trap[1] > 3.5  # measured 3.98 (a) and 4.00 (b)
    assert semi[0] / semi[1] < 2.3  # measured 2.15 (a) and 1.97 (b)
    assert trap[1] < 0.4 * semi[1]  # measured 0.25 (a) and 2.6e-4 (b)


def test_trapezoidal_step_refuses_what_it_does_not_step():
    """The natural law and the actuator adaptation have their own steps: a clear refusal."""
    with pytest.raises(GainError, match="trapezoidal.*adaptation=natural.*semi-implicit"):
        _controller(
            ObserverBacksteppingController,
            "paper_2dof",
            discretization="trapezoidal",
            adaptation="natural",
        )
    with pytest.raises(GainError, match="discretization must be one of"):
        _controller(ObserverBacksteppingController, "paper_2dof", discretization="rk4")


def test_a_state_set_from_outside_restarts_the_trapezoidal_step():
    """After the caller sets the state (a reset, a restored run), the step starts afresh.

    It must then equal the step of a controller that never ran: the corrector of a period that
    ended elsewhere is not applied.
    """
    rng = np.random.default_rng(5)
    arm, used = _controller(
        ObserverBacksteppingController, "paper_2dof", discretization="trapezoidal"
    )
    _, fresh = _controller(
        ObserverBacksteppingController, "paper_2dof", discretization="trapezoidal"
    )
    samples = _samples(arm, rng, 4)
    used.reset(0.0, *samples[0])
    for k, (meas, ref) in enumerate(samples[:3]):
        used.step(k * 1e-3, meas, ref, 1e-3)
    fresh.reset(0.0, *samples[0])
    x = used.state.copy()
    x[used._layout["theta_hat"]] *= 1.01  # the caller's own state
    used.state, fresh.state = x.copy(), x.copy()
    meas, ref = samples[3]
    np.testing.assert_array_equal(
        used.step(3e-3, meas, ref, 1e-3), fresh.step(3e-3, meas, ref, 1e-3)
    )
    np.testing.assert_array_equal(used.state, fresh.state)


def _identify_paper(values):
    """identify_paper for 10 s with ``values``: the two mass estimates over the URDF's."""
    from pathlib import Path

    import adaptive_ctrl as ac

    path = Path(__file__).resolve().parents[1] / "studies" / "identify_paper.toml"
    study = ac.Study.from_toml(path).with_values({"duration": 10.0, **values})
    result = study.run()
    truth = np.array(list(result.settings["theta_true"].values()))
    return result.signals["theta_hat"][-1] / truth


@pytest.mark.slow
def test_digital_identification_bias_falls_with_the_period():
    """identify_paper: the trapezoidal step's estimates approach continuous time's as T^2.

    The bias is the largest distance of the two mass ratios after 10 s to those of the
    continuous-time loop (both carry the same transient). Measured: semi-implicit 0.41 at
    1 kHz; trapezoidal 1.20e-2 at 1 kHz and 2.8e-3 at 2 kHz (a ratio of 4.2).
    """
    continuous = _identify_paper({"mode": "continuous"})

    def bias(step, rate):
        ratio = _identify_paper({"rate": rate, "controller.options.discretization": step})
        return float(np.max(np.abs(ratio - continuous)))

    semi = bias("semi-implicit", 1000.0)
    trap = {rate: bias("trapezoidal", rate) for rate in (1000.0, 2000.0)}
    assert trap[1000.0] < 0.02, trap
    assert trap[2000.0] < 0.4 * trap[1000.0], trap
    assert semi > 20 * trap[1000.0], (semi, trap)


@pytest.mark.slow
def test_controller_b_identifies_the_masses_digitally_at_1_khz():
    """identify_paper with (b) and an exact torque sensor, 1 kHz, 20 s: both masses within 1 %.

    Measured (1.0076, 1.0064), against (0.995, 1.009) in continuous time and (1.401, 0.950)
    with the semi-implicit step.
    """
    from pathlib import Path

    import adaptive_ctrl as ac

    path = Path(__file__).resolve().parents[1] / "studies" / "identify_paper.toml"
    spec = ac.Study.from_toml(path).to_dict()
    spec["controller"]["kind"] = "torque_sensing_backstepping"
    spec["sensors"] = {"tau": {}}
    result = ac.Study.from_dict(spec).run()
    truth = np.array(list(result.settings["theta_true"].values()))
    assert result.settings["controller"] == "torque_sensing_backstepping"
    assert np.max(np.abs(result.signals["theta_hat"][-1] / truth - 1.0)) < 0.01


def test_the_trapezoidal_step_goes_on_through_a_jittering_clock():
    """Samples 3 % early or late are still the next sample: the corrector runs at each one.

    Counted by the evaluations: two per step when it does, one after a restart. A sample two
    periods after the last one (a lost sample) restarts it.
    """
    rng = np.random.default_rng(11)
    arm, c = _controller(ObserverBacksteppingController, "paper_2dof", discretization="trapezoidal")
    samples = _samples(arm, rng, 8)
    calls = []
    evaluate = c.evaluate

    def counted(*args):
        calls.append(args[0])
        return evaluate(*args)

    c.evaluate = counted
    c.reset(0.0, *samples[0])
    times = [k * 1e-3 + 3e-5 * (-1) ** k for k in range(7)] + [9e-3]
    per_step = []
    for t, (meas, ref) in zip(times, samples, strict=True):
        before = len(calls)
        c.step(t, meas, ref, 1e-3)
        per_step.append(len(calls) - before)
    assert per_step == [1, 2, 2, 2, 2, 2, 2, 1]


def test_a_run_records_the_digital_step_it_used():
    """The run's settings name the controller's options, the digital step among them."""
    from adaptive_ctrl.sim.simulator import simulate
    from adaptive_ctrl.sim.trajectories import PaperTrajectory

    arm, c = _controller(ObserverBacksteppingController, "paper_2dof", discretization="trapezoidal")
    result = simulate(arm, c.actuator, c, PaperTrajectory(), duration=0.01, progress=False)
    text = result.settings["controller_repr"]
    assert "discretization='trapezoidal'" in text and "observer='range'" in text, text
    assert text.startswith("ObserverBacksteppingController(arm='paper_2dof', adapted=[")
