"""Properties of the actuator model tau_dot = A tau + D u + h (docs/theory.md, section 3)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adaptive_ctrl.exceptions import ActuatorError, ShapeError
from adaptive_ctrl.model.actuators import Actuator


def _random_state(rng, n):
    return rng.normal(size=n), rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)


def _motor(n=3, **kwargs):
    return Actuator.dc_motor(
        gear_ratio=np.linspace(50.0, 100.0, n),
        torque_constant=0.05,
        back_emf_constant=np.linspace(0.04, 0.06, n),
        resistance=1.2,
        inductance=np.linspace(1e-3, 3e-3, n),
        **kwargs,
    )


def _coupled(n=3, rng=None):
    """Build a full-matrix actuator with callables, so that every term is present."""
    rng = rng or np.random.default_rng(7)
    A = -np.eye(n) * 30.0 + 2.0 * rng.normal(size=(n, n))
    D = 10.0 * np.eye(n) + rng.normal(size=(n, n))
    H_v = rng.normal(size=(n, n))
    return Actuator(A, D, lambda q, q_dot, t: np.sin(q) + t, h_velocity=H_v, name="coupled")


def _callable_D(n=2):
    return Actuator(
        -5.0 * np.eye(n),
        lambda q, q_dot, t: np.diag(2.0 + np.cos(q)),
        np.arange(1.0, n + 1.0),
    )


ACTUATORS = {
    "paper": lambda: Actuator.paper(),
    "dc_motor": _motor,
    "torque_source": lambda: Actuator.torque_source(4, 200.0),
    "coupled": _coupled,
    "callable_D": _callable_D,
}


def test_non_hurwitz_A_is_refused_with_its_eigenvalues():
    """An A with an eigenvalue of non-negative real part raises, showing the eigenvalues."""
    with pytest.raises(ActuatorError, match="Hurwitz") as info:
        Actuator(np.diag([-1.0, 0.5]), np.eye(2))
    message = str(info.value)
    assert "0.5" in message and "-1." in message
    assert "real parts" in message and "negative" in message
    with pytest.raises(ActuatorError, match="Hurwitz"):
        Actuator(np.array([[0.0, 1.0], [-1.0, 0.0]]), np.eye(2))  # marginally stable


def test_singular_D_is_refused_with_its_singular_values():
    """A constant D that is singular (or nearly so) raises, naming singular values and cond."""
    with pytest.raises(ActuatorError, match="singular values") as info:
        Actuator(-np.eye(2), np.array([[1.0, 2.0], [2.0, 4.0]]))
    assert "condition number" in str(info.value)
    with pytest.raises(ActuatorError, match="condition number"):
        Actuator(-np.eye(2), np.diag([1.0, 1e-14]))


@pytest.mark.parametrize(
    ("kwargs", "argument", "received"),
    [
        ({"D": np.eye(3)}, "D", "(3, 3)"),
        ({"D": np.eye(2), "h": np.zeros(3)}, "h", "(3,)"),
        ({"D": np.eye(2), "h_velocity": np.zeros((2, 3))}, "h_velocity", "(2, 3)"),
        ({"D": np.eye(2), "h_velocity": np.zeros(3)}, "h_velocity", "(3,)"),
        ({"D": np.eye(2), "u_max": [1.0, 2.0, 3.0]}, "u_max", "(3,)"),
    ],
)
def test_wrong_shapes_raise_shape_error_naming_the_argument(kwargs, argument, received):
    """A shape that does not match n raises ShapeError with argument, shape and expected shape."""
    with pytest.raises(ShapeError) as info:
        Actuator(-np.eye(2), **kwargs)
    message = str(info.value)
    assert message.startswith(argument) and received in message and "expected" in message


def test_non_square_A_raises_shape_error():
    """A that is not square raises ShapeError."""
    with pytest.raises(ShapeError, match=r"A has shape \(2, 3\)"):
        Actuator(-np.ones((2, 3)), np.eye(2))


def test_callable_with_wrong_output_shape_is_caught_where_called():
    """A callable D or h returning the wrong shape raises ShapeError when evaluated."""
    bad_D = Actuator(-np.eye(2), lambda q, q_dot, t: np.eye(3))
    with pytest.raises(ShapeError, match=r"D\(q, q_dot, t\) returned shape \(3, 3\)"):
        bad_D.D_at(np.zeros(2), np.zeros(2), 0.0)
    bad_h = Actuator(-np.eye(2), np.eye(2), lambda q, q_dot, t: np.zeros(1))
    with pytest.raises(ShapeError, match=r"h\(q, q_dot, t\) returned shape \(1,\)"):
        bad_h.tau_dot(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), 0.0)


def test_non_positive_limits_and_motor_constants_raise():
    """u_max, DC-motor constants and bandwidth must be positive; errors name the argument."""
    with pytest.raises(ActuatorError, match="u_max must be positive"):
        Actuator(-np.eye(2), np.eye(2), u_max=[1.0, 0.0])
    with pytest.raises(ActuatorError, match="resistance must be positive"):
        Actuator.dc_motor(100.0, 0.05, 0.05, [1.0, -1.0], 1e-3)
    with pytest.raises(ActuatorError, match="pass n="):
        Actuator.dc_motor(100.0, 0.05, 0.05, 1.0, 1e-3)
    with pytest.raises(ShapeError, match="inductance"):
        Actuator.dc_motor([1.0, 2.0], 0.05, 0.05, 1.0, [1e-3, 1e-3, 1e-3])
    with pytest.raises(ActuatorError, match="bandwidth"):
        Actuator.torque_source(2, -1.0)


def test_constant_arrays_are_frozen():
    """A, D, h_0, H_v and u_max are stored read-only."""
    actuator = Actuator(-np.eye(2), np.eye(2), np.ones(2), h_velocity=[1.0, 2.0], u_max=3.0)
    for array in (actuator.A, actuator.D, actuator.h0, actuator.h_velocity, actuator.u_max):
        assert array is not None
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0


def test_paper_actuator_matches_section_8():
    """Actuator.paper() is A = -20 pi I, D = 100 I, h = 0, theta_a = diag(D)."""
    actuator = Actuator.paper()
    np.testing.assert_array_equal(actuator.A, -20.0 * np.pi * np.eye(2))
    np.testing.assert_array_equal(actuator.D, 100.0 * np.eye(2))
    np.testing.assert_array_equal(actuator.theta_a, [100.0, 100.0])
    assert actuator.parameter_names == ("D[0]", "D[1]")
    assert actuator.is_constant
    np.testing.assert_allclose(actuator.time_constants, 1.0 / (20.0 * np.pi))


def test_dc_motor_matches_section_3():
    """dc_motor gives A = -R/L, D = G K_t/L, H_v = -G^2 K_t K_e/L and that theta_a."""
    G, K_t, K_e, R, L = np.array([50.0, 80.0]), 0.05, np.array([0.04, 0.06]), 1.2, 2e-3
    motor = Actuator.dc_motor(G, K_t, K_e, R, L)
    np.testing.assert_allclose(motor.A, np.diag([-R / L] * 2))
    np.testing.assert_allclose(motor.D, np.diag(G * K_t / L))
    np.testing.assert_allclose(
        motor.theta_a, np.concatenate([G * K_t / L, -(G**2) * K_t * K_e / L])
    )
    assert motor.parameter_names == ("D[0]", "D[1]", "H_v[0]", "H_v[1]")
    assert not motor.is_constant and motor.D_is_constant
    rng = np.random.default_rng(0)
    u, q_dot = rng.normal(size=2), rng.normal(size=2)
    np.testing.assert_allclose(
        motor.regressor(np.zeros(2), q_dot, 0.0, u), np.hstack([np.diag(u), np.diag(q_dot)])
    )


@pytest.mark.parametrize("name", sorted(ACTUATORS))
def test_regressor_times_theta_a_equals_D_u_plus_h(name):
    """Y_a(q, q_dot, t, u) theta_a == D u + h on random inputs, for every term structure."""
    actuator = ACTUATORS[name]()
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, u, q, q_dot = _random_state(rng, actuator.n)
        t = rng.uniform(0.0, 10.0)
        Y_a = actuator.regressor(q, q_dot, t, u)
        assert Y_a.shape == (actuator.n, actuator.n_parameters)
        assert len(actuator.parameter_names) == actuator.n_parameters
        expected = actuator.D_at(q, q_dot, t) @ u + actuator.h_at(q, q_dot, t)
        np.testing.assert_allclose(Y_a @ actuator.theta_a, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", sorted(ACTUATORS))
def test_tau_dot_is_A_tau_plus_D_u_plus_h(name):
    """tau_dot equals A tau + D u + h evaluated term by term (no saturation configured)."""
    actuator = ACTUATORS[name]()
    rng = np.random.default_rng(2)
    tau, u, q, q_dot = _random_state(rng, actuator.n)
    expected = actuator.A @ tau + actuator.D_at(q, q_dot, 0.3) @ u + actuator.h_at(q, q_dot, 0.3)
    np.testing.assert_allclose(actuator.tau_dot(tau, u, q, q_dot, 0.3), expected, rtol=1e-12)


@pytest.mark.parametrize("name", sorted(ACTUATORS))
def test_with_true_parameters_reproduces_the_actuator(name):
    """with_parameters(theta_a) gives the same tau_dot; scaled parameters scale D u + h."""
    actuator = ACTUATORS[name]()
    rng = np.random.default_rng(3)
    tau, u, q, q_dot = _random_state(rng, actuator.n)
    copy = actuator.with_parameters(actuator.theta_a)
    assert copy.parameter_names == actuator.parameter_names
    np.testing.assert_allclose(
        copy.tau_dot(tau, u, q, q_dot, 1.0), actuator.tau_dot(tau, u, q, q_dot, 1.0), rtol=1e-12
    )
    scaled = actuator.with_parameters(1.5 * actuator.theta_a)
    forcing = actuator.tau_dot(tau, u, q, q_dot, 1.0) - actuator.A @ tau
    np.testing.assert_allclose(
        scaled.tau_dot(tau, u, q, q_dot, 1.0) - scaled.A @ tau, 1.5 * forcing, rtol=1e-12
    )


def test_with_parameters_refuses_wrong_length_and_singular_estimates():
    """theta_a of the wrong length raises ShapeError; an estimate with D singular raises."""
    actuator = Actuator.paper()
    with pytest.raises(ShapeError, match="theta_a"):
        actuator.with_parameters([1.0, 2.0, 3.0])
    with pytest.raises(ActuatorError, match="invertible"):
        actuator.with_parameters([1.0, 0.0])


def test_dc_motor_steady_state_under_constant_input():
    """With constant u and q_dot = 0, tau converges to -A^-1 D u (integrated, not assumed)."""
    motor = _motor(n=2)
    u = np.array([3.0, -2.0])
    zero = np.zeros(2)
    solution = solve_ivp(
        lambda t, tau: motor.tau_dot(tau, u, zero, zero, t),
        (0.0, 20.0 * motor.time_constants[0]),
        zero,
        method="LSODA",
        rtol=1e-10,
        atol=1e-10,
    )
    expected = -np.linalg.solve(motor.A, motor.D @ u)
    np.testing.assert_allclose(solution.y[:, -1], expected, rtol=1e-6)
    np.testing.assert_allclose(motor.steady_state_torque(u, zero, zero, 0.0), expected)


@pytest.mark.parametrize("name", sorted(ACTUATORS))
def test_dc_gain_inverse_holds_the_torque_command(name):
    """The input dc_gain_inverse(tau_cmd) makes tau_cmd an equilibrium: A tau + D u = 0."""
    actuator = ACTUATORS[name]()
    rng = np.random.default_rng(4)
    tau_cmd, _, q, q_dot = _random_state(rng, actuator.n)
    u = actuator.dc_gain_inverse(tau_cmd, q, q_dot, 0.5)
    residual = actuator.A @ tau_cmd + actuator.D_at(q, q_dot, 0.5) @ u
    np.testing.assert_allclose(residual, 0.0, atol=1e-9 * np.abs(actuator.A @ tau_cmd).max())


def test_solve_input_inverts_D():
    """solve_input(r) returns u with D(q, q_dot, t) u = r, for constant and callable D."""
    rng = np.random.default_rng(5)
    for actuator in (_coupled(), _callable_D()):
        r, _, q, q_dot = _random_state(rng, actuator.n)
        u = actuator.solve_input(r, q, q_dot, 0.2)
        np.testing.assert_allclose(actuator.D_at(q, q_dot, 0.2) @ u, r, rtol=1e-10)


def test_singular_callable_D_raises_at_solve():
    """A callable D that is singular where it is called raises ActuatorError with its values."""
    actuator = Actuator(-np.eye(2), lambda q, q_dot, t: np.diag([1.0, q[0]]))
    with pytest.raises(ActuatorError, match="singular values"):
        actuator.solve_input(np.ones(2), np.zeros(2), np.zeros(2), 0.0)


def test_saturation_clips_the_input_in_tau_dot():
    """tau_dot uses u clipped to [-u_max, u_max]; saturate() gives the same clipped input."""
    actuator = Actuator(-np.eye(3), 2.0 * np.eye(3), u_max=[1.0, 2.0, 3.0])
    u = np.array([5.0, -5.0, 0.5])
    np.testing.assert_array_equal(actuator.saturate(u), [1.0, -2.0, 0.5])
    zero = np.zeros(3)
    np.testing.assert_array_equal(actuator.tau_dot(zero, u, zero, zero, 0.0), [2.0, -4.0, 1.0])
    unlimited = Actuator(-np.eye(3), np.eye(3))
    np.testing.assert_array_equal(unlimited.saturate(u), u)
    assert Actuator(-np.eye(2), np.eye(2), u_max=4.0).u_max.tolist() == [4.0, 4.0]
    one_free = Actuator(-np.eye(2), np.eye(2), u_max=[1.0, np.inf])
    np.testing.assert_array_equal(one_free.saturate([1e9, -1e9]), [1.0, -1e9])


def test_torque_source_tracks_u_with_the_bandwidth():
    """torque_source: tau_dot = w (u - tau), time constant 1 / w, unit DC gain."""
    source = Actuator.torque_source(2, 50.0)
    np.testing.assert_allclose(source.time_constants, [0.02, 0.02])
    u = np.array([1.0, -3.0])
    zero = np.zeros(2)
    np.testing.assert_allclose(source.steady_state_torque(u, zero, zero, 0.0), u)
    np.testing.assert_allclose(source.dc_gain_inverse(u, zero, zero, 0.0), u)


def test_time_constants_are_sorted_and_repr_is_informative():
    """time_constants are -1/Re(eig A), largest first; repr names the actuator and its terms."""
    actuator = Actuator(np.diag([-10.0, -1.0, -100.0]), np.eye(3), np.ones(3), name="x")
    np.testing.assert_allclose(actuator.time_constants, [1.0, 0.1, 0.01])
    text = repr(actuator)
    assert "name='x'" in text and "n=3" in text and "h0" in text
