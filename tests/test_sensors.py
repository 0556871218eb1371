"""Properties of the measurement model."""

import math

import numpy as np
import pytest

from adaptive_ctrl.control.base import Measurement
from adaptive_ctrl.exceptions import SensorError
from adaptive_ctrl.sim.sensors import Channel, Sensors


def _run(sensors, steps, n=2, dt=1e-3, signal=None):
    """Measure a fixed true signal ``steps`` times; returns the readings of q, q_dot, tau."""
    signal = np.linspace(0.1, 0.2, n) if signal is None else signal
    readings = [sensors.measure(k * dt, signal, 2.0 * signal, 3.0 * signal) for k in range(steps)]
    q = np.array([m.q for m in readings])
    q_dot = np.array([m.q_dot for m in readings])
    tau = None if readings[0].tau is None else np.array([m.tau for m in readings])
    return q, q_dot, tau


def test_ideal_sensors_pass_the_truth_and_copy_it():
    """Ideal sensors return the true values in new arrays; no torque sensor gives tau None."""
    sensors = Sensors.ideal()
    q, q_dot = np.array([0.1, 0.2]), np.array([0.3, 0.4])
    measurement = sensors.measure(0.0, q, q_dot, np.ones(2))
    np.testing.assert_array_equal(measurement.q, q)
    np.testing.assert_array_equal(measurement.q_dot, q_dot)
    assert measurement.tau is None and not sensors.has_torque_sensor
    assert measurement.q is not q
    with_torque = Sensors.ideal(with_torque=True).measure(0.0, q, q_dot, np.ones(2))
    np.testing.assert_array_equal(with_torque.tau, np.ones(2))


def test_measurement_is_a_frozen_slotted_record():
    """Measurement has fields q, q_dot, tau (default None) and cannot be modified."""
    measurement = Measurement(np.zeros(2), np.ones(2))
    assert measurement.tau is None
    with pytest.raises(AttributeError):
        measurement.q = np.ones(2)  # type: ignore[misc]
    assert not hasattr(measurement, "__dict__")


def test_noise_has_the_set_mean_and_standard_deviation():
    """20000 seeded samples: mean within 4 standard errors, std within 3% of the setting."""
    std = np.array([0.5, 2.0])
    sensors = Sensors(q_dot=Channel(noise_std=std), seed=11)
    _, q_dot, _ = _run(sensors, 20000)
    error = q_dot - 2.0 * np.linspace(0.1, 0.2, 2)
    assert np.all(np.abs(error.mean(axis=0)) < 4.0 * std / math.sqrt(20000))
    np.testing.assert_allclose(error.std(axis=0), std, rtol=0.03)


def test_paper_torque_sensor_has_variance_0_05_and_a_bias_step_at_3_s():
    """paper_torque_fault: exact q, q_dot; tau noise variance 0.05 (N m)^2, +0.5 N m from 3 s."""
    sensors = Sensors.paper_torque_fault(n=2, seed=3)
    assert sensors.tau is not None
    np.testing.assert_allclose(sensors.tau.noise_std, math.sqrt(0.05))
    tau = np.array([1.0, -1.0])
    before = np.array(
        [sensors.measure(1.0, np.zeros(2), np.zeros(2), tau).tau for _ in range(20000)]
    )
    after = np.array(
        [sensors.measure(3.0, np.zeros(2), np.zeros(2), tau).tau for _ in range(20000)]
    )
    bound = 4.0 * math.sqrt(0.05 / 20000)
    assert np.all(np.abs(before.mean(axis=0) - tau) < bound)
    assert np.all(np.abs(after.mean(axis=0) - tau - 0.5) < bound)
    np.testing.assert_allclose(before.var(axis=0), 0.05, rtol=0.06)
    clean = sensors.measure(5.0, np.ones(2), 2.0 * np.ones(2), tau)
    np.testing.assert_array_equal(clean.q, np.ones(2))
    np.testing.assert_array_equal(clean.q_dot, 2.0 * np.ones(2))


def test_bias_and_bias_step_switch_at_the_set_time():
    """The reading is x + b before bias_time and x + b + b_s from bias_time on (no noise)."""
    sensors = Sensors(q=Channel(bias=[0.1, -0.1], bias_step=0.5, bias_time=2.0))
    x = np.array([1.0, 2.0])
    np.testing.assert_allclose(sensors.measure(1.999, x, x).q, x + [0.1, -0.1])
    np.testing.assert_allclose(sensors.measure(2.0, x, x).q, x + [0.6, 0.4])
    np.testing.assert_allclose(sensors.measure(7.0, x, x).q, x + [0.6, 0.4])


def test_quantisation_rounds_to_multiples_within_half_a_resolution():
    """Readings are multiples of the resolution, within half a step of the true value."""
    resolution = np.array([2 * np.pi / 4096, 0.01])
    sensors = Sensors(q=Channel(resolution=resolution))
    rng = np.random.default_rng(5)
    for _ in range(200):
        x = rng.uniform(-4.0, 4.0, size=2)
        reading = sensors.measure(0.0, x, x).q
        ratio = reading / resolution
        np.testing.assert_allclose(ratio, np.round(ratio), atol=1e-9)
        assert np.all(np.abs(reading - x) <= resolution / 2 + 1e-12)


def test_delay_returns_the_value_from_k_calls_ago():
    """With delay k, call i reads the true value of call i - k (the first one before that)."""
    k = 3
    sensors = Sensors(q=Channel(delay=k), q_dot=Channel(delay=1), tau=Channel())
    truth = [np.full(2, float(i)) for i in range(10)]
    for i, x in enumerate(truth):
        measurement = sensors.measure(0.001 * i, x, -x, 2.0 * x)
        np.testing.assert_array_equal(measurement.q, truth[max(i - k, 0)])
        np.testing.assert_array_equal(measurement.q_dot, -truth[max(i - 1, 0)])
        np.testing.assert_array_equal(measurement.tau, 2.0 * x)


def test_same_seed_gives_identical_runs_and_reset_replays():
    """Two sensors with one seed give identical readings; reset() replays; a new seed differs."""
    settings = {"q": Channel(noise_std=0.1, delay=2), "tau": Channel(noise_std=0.2), "seed": 42}
    first, second = Sensors(**settings), Sensors(**settings)
    run_1, run_2 = _run(first, 50), _run(second, 50)
    for a, b in zip(run_1, run_2, strict=True):
        np.testing.assert_array_equal(a, b)
    first.reset()
    for a, b in zip(_run(first, 50), run_1, strict=True):
        np.testing.assert_array_equal(a, b)
    first.reset(seed=43)
    assert not np.array_equal(_run(first, 50)[0], run_1[0])
    unseeded = Sensors(q=Channel(noise_std=0.1), seed=None)
    once = _run(unseeded, 10)[0]
    unseeded.reset()
    np.testing.assert_array_equal(_run(unseeded, 10)[0], once)


def test_from_variance_takes_the_square_root():
    """Channel.from_variance(v) has noise_std sqrt(v) and keeps the other settings."""
    channel = Channel.from_variance([0.05, 0.04], bias=1.0, delay=2)
    np.testing.assert_allclose(channel.noise_std, [math.sqrt(0.05), 0.2])
    assert channel.delay == 2 and float(channel.bias) == 1.0
    with pytest.raises(SensorError, match="variance"):
        Channel.from_variance(-1.0)


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"noise_std": -0.1}, "noise_std"),
        ({"noise_std": [0.1, -0.1]}, "noise_std"),
        ({"resolution": 0.0}, "resolution"),
        ({"resolution": -1e-3}, "resolution"),
        ({"delay": -1}, "delay"),
        ({"delay": 1.5}, "delay"),
        ({"bias": np.nan}, "bias"),
        ({"bias_step": np.zeros((2, 2))}, "bias_step"),
        ({"bias_time": "soon"}, "bias_time"),
    ],
)
def test_bad_channel_settings_raise_naming_the_field(settings, field):
    """Negative std or resolution, bad delay, NaN or 2-D settings raise SensorError."""
    with pytest.raises(SensorError, match=f"Channel.{field}"):
        Channel(**settings)


def test_settings_of_the_wrong_length_raise_against_n():
    """A per-joint setting whose length differs from n raises, naming the signal and field."""
    with pytest.raises(SensorError, match=r"Sensors.tau.bias has shape \(3,\).*n = 2"):
        Sensors(tau=Channel(bias=[0.0, 0.0, 0.0]), n=2)
    lazy = Sensors(q=Channel(noise_std=[0.1, 0.1, 0.1]))
    with pytest.raises(SensorError, match=r"Sensors.q.noise_std"):
        lazy.measure(0.0, np.zeros(2), np.zeros(2))


def test_signals_of_the_wrong_shape_or_missing_torque_raise():
    """Readings of the wrong shape raise; a fitted torque sensor needs the true tau."""
    sensors = Sensors(tau=Channel(), n=2)
    with pytest.raises(SensorError, match=r"q has shape \(3,\), expected \(2,\)"):
        sensors.measure(0.0, np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(SensorError, match="q_dot has shape"):
        sensors.measure(0.0, np.zeros(2), np.zeros(1), np.zeros(2))
    with pytest.raises(SensorError, match="pass the true tau"):
        sensors.measure(0.0, np.zeros(2), np.zeros(2))
    with pytest.raises(SensorError, match="must be a Channel"):
        Sensors(q=0.1)  # type: ignore[arg-type]
    with pytest.raises(SensorError, match=r"q has shape \(\)"):
        Sensors().measure(0.0, 1.0, 1.0)


def test_is_ideal_and_repr():
    """is_ideal is true only for a pass-through channel; repr says which channels are fitted."""
    assert Channel().is_ideal and Channel(bias_step=1.0).is_ideal  # a step that never comes
    assert not Channel(delay=1).is_ideal and not Channel(resolution=0.1).is_ideal
    assert "tau=none" in repr(Sensors.ideal()) and "tau=modelled" in repr(
        Sensors.paper_torque_fault()
    )
