"""Properties of the baseline controllers: PD + gravity, computed torque, Slotine-Li."""

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.control.base import Measurement, Reference
from adaptive_ctrl.control.baselines import ComputedTorque, PDGravity, SlotineLi
from adaptive_ctrl.exceptions import GainError, ParameterError, ShapeError
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.friction import JointFriction
from adaptive_ctrl.model.nonminimal import NonMinimalModel


@pytest.fixture(scope="module")
def panda_model():
    return NonMinimalModel(load_arm("panda"))


@pytest.fixture(scope="module")
def paper_model():
    return NonMinimalModel(load_arm("paper_2dof"))


def _perturbed(model, rng, scale=0.2):
    theta = model.true_parameters()
    masses = model.select("masses")
    theta[masses] *= 1.0 + scale * rng.uniform(-1, 1, masses.size)
    return theta


def _state(model, rng):
    arm = model.arm
    n = model.n
    meas = Measurement(arm.random_configuration(rng), rng.normal(size=n))
    ref = Reference(arm.random_configuration(rng), *rng.normal(size=(2, n)))
    return meas, ref


def _nonminimal_torque(model, theta, q, q_dot, a):
    """J^T (M(theta) (J a + J_dot q_dot) + c(theta, v) + g(theta)): the inverse dynamics."""
    J, J_dot = model.kinematics(q, q_dot)
    v = J @ q_dot
    f = model.inertia(theta).dot(J @ a + J_dot @ q_dot) + model.gyroscopic(theta, v)
    return J.T @ (f + model.gravity_vector(theta))


def test_computed_torque_is_the_believed_inverse_dynamics(panda_model):
    """tau_cmd = M_hat (q_d_ddot - K_d e_dot - K_p e) + n_hat, checked on the non-minimal model."""
    rng = np.random.default_rng(0)
    n = panda_model.n
    theta = _perturbed(panda_model, rng)
    Kp, Kd = np.diag(rng.uniform(50, 100, n)), 20.0
    ct = ComputedTorque(panda_model, Actuator.paper(n), Kp, Kd, theta_hat=theta)
    meas, ref = _state(panda_model, rng)
    ct.step(0.0, meas, ref, 1e-3)
    e, e_dot = meas.q - ref.q, meas.q_dot - ref.q_dot
    a = ref.q_ddot - 20.0 * e_dot - Kp @ e
    expected = _nonminimal_torque(panda_model, theta, meas.q, meas.q_dot, a)
    # plus the URDF's friction as a feedforward at the desired velocity
    expected += JointFriction.of_arm(panda_model.arm).torque(ref.q_dot)
    np.testing.assert_allclose(ct.signals["tau_cmd"], expected, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(ct.signals["e_q"], e)


def test_pd_gravity_is_the_believed_gravity_minus_pd(panda_model):
    """tau_cmd = J^T g(theta_hat) - K_p e - K_d e_dot."""
    rng = np.random.default_rng(1)
    n = panda_model.n
    theta = _perturbed(panda_model, rng)
    pd = PDGravity(panda_model, Actuator.paper(n), 30.0, np.full(n, 3.0), theta_hat=theta)
    meas, ref = _state(panda_model, rng)
    pd.step(0.0, meas, ref, 1e-3)
    J = panda_model.jacobian(meas.q)
    expected = J.T @ panda_model.gravity_vector(theta)
    expected -= 30.0 * (meas.q - ref.q) + 3.0 * (meas.q_dot - ref.q_dot)
    expected += JointFriction.of_arm(panda_model.arm).torque(ref.q_dot)
    np.testing.assert_allclose(pd.signals["tau_cmd"], expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("actuator", ["paper", "dc_motor"])
def test_input_holds_the_torque_command_in_steady_state(panda_model, actuator):
    """U = -D^-1 A tau_cmd: A tau_cmd + D u = 0 (the actuator dynamics are ignored)."""
    n = panda_model.n
    act = (
        Actuator.paper(n)
        if actuator == "paper"
        else Actuator.dc_motor(
            gear_ratio=np.linspace(50, 100, n),
            torque_constant=0.05,
            back_emf_constant=0.05,
            resistance=1.2,
            inductance=np.linspace(1e-3, 2e-3, n),
        )
    )
    rng = np.random.default_rng(2)
    for controller in (
        ComputedTorque(panda_model, act, 100.0, 20.0),
        PDGravity(panda_model, act, 100.0, 20.0),
        SlotineLi(panda_model, act, 5.0, 2.0, 0.1),
    ):
        meas, ref = _state(panda_model, rng)
        controller.reset(0.0, meas, ref)
        u = controller.step(0.0, meas, ref, 1e-3)
        tau_cmd = controller.signals["tau_cmd"]
        np.testing.assert_allclose(
            act.A @ tau_cmd + act.D @ u, 0.0, atol=1e-9 * np.abs(act.A @ tau_cmd).max()
        )
        np.testing.assert_allclose(
            u, act.dc_gain_inverse(tau_cmd, meas.q, meas.q_dot, 0.0), rtol=1e-12
        )


def test_slotine_li_regressor_is_the_inverse_dynamics(panda_model):
    """Y_SL(q, q_dot, q_dot, a) theta = RNEA(q, q_dot, a) (Pinocchio, gyroscopic terms included)."""
    rng = np.random.default_rng(3)
    arm = panda_model.arm
    sl = SlotineLi(panda_model, Actuator.paper(arm.n), 5.0, 2.0, 0.1, adapted="all")
    data = arm.model.createData()
    theta = panda_model.true_parameters()
    for _ in range(3):
        q, q_dot, a = arm.random_configuration(rng), *rng.normal(size=(2, arm.n))
        Y_SL, _ = sl.regressor(q, q_dot, q_dot, a)
        np.testing.assert_allclose(
            Y_SL @ theta, pin.rnea(arm.model, data, q, q_dot, a), rtol=1e-10, atol=1e-10
        )


def test_slotine_li_coriolis_matrix_makes_M_dot_minus_2C_skew(panda_model):
    """With C q_dot_r := Y_SL(q, q_dot, q_dot_r, 0) theta - g, x^T (M_dot - 2 C) x = 0."""
    rng = np.random.default_rng(4)
    arm = panda_model.arm
    n = arm.n
    sl = SlotineLi(panda_model, Actuator.paper(n), 5.0, 2.0, 0.1)
    data = arm.model.createData()
    theta = panda_model.true_parameters()
    q, q_dot = arm.random_configuration(rng), rng.normal(size=n)
    g = pin.computeGeneralizedGravity(arm.model, data, q)
    C = np.column_stack([sl.regressor(q, q_dot, e, np.zeros(n))[0] @ theta - g for e in np.eye(n)])
    h = 1e-6
    M_dot = (
        pin.crba(arm.model, data, q + h * q_dot) - pin.crba(arm.model, data, q - h * q_dot)
    ) / (2 * h)
    S = M_dot - 2.0 * C
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-7 * np.abs(S).max())
    np.testing.assert_allclose(
        C @ q_dot, pin.nonLinearEffects(arm.model, data, q, q_dot) - g, atol=1e-10
    )


def test_slotine_li_adaptation_and_V(paper_model):
    """theta_hat_dot = -Gamma Y_a^T s; V = 1/2 s^T M(q) s + 1/2 theta_t^T Gamma^-1 theta_t."""
    rng = np.random.default_rng(5)
    arm = paper_model.arm
    n = arm.n
    theta0 = _perturbed(paper_model, rng, 0.5)
    Gamma = np.diag([0.7, 0.3])
    Lambda = np.diag([3.0, 4.0])
    sl = SlotineLi(paper_model, Actuator.paper(n), 5.0, Lambda, Gamma, theta_hat=theta0)
    meas, ref = _state(paper_model, rng)
    sl.reset(0.0, meas, ref)
    idx = paper_model.select("masses")
    np.testing.assert_array_equal(sl.state, theta0[idx])
    _, x_dot = sl.evaluate(0.0, sl.state, meas, ref)
    e, e_dot = meas.q - ref.q, meas.q_dot - ref.q_dot
    s = e_dot + Lambda @ e
    Y_SL, _ = sl.regressor(meas.q, meas.q_dot, ref.q_dot - Lambda @ e, ref.q_ddot - Lambda @ e_dot)
    np.testing.assert_allclose(x_dot, -Gamma @ Y_SL[:, idx].T @ s, rtol=1e-12)
    np.testing.assert_allclose(sl.signals["s"], s, rtol=1e-12)
    M = pin.crba(arm.model, arm.model.createData(), meas.q)
    theta_t = theta0[idx] - paper_model.true_parameters()[idx]
    V = 0.5 * s @ M @ s + 0.5 * theta_t @ np.linalg.inv(Gamma) @ theta_t
    np.testing.assert_allclose(sl.signals["V"], V, rtol=1e-12)
    np.testing.assert_array_equal(sl.signals["theta_hat"], theta0[idx])
    assert sl.adapted_names == ("link1.mass", "link2.mass")


def test_slotine_li_torque_does_not_depend_on_which_parameters_are_adapted(panda_model):
    """With the same estimate, adapting the masses or all parameters gives the same tau_cmd."""
    rng = np.random.default_rng(6)
    n = panda_model.n
    theta = _perturbed(panda_model, rng)
    meas, ref = _state(panda_model, rng)
    torques = []
    for adapted in ("masses", "all", ["panda_link3.Izz"]):
        sl = SlotineLi(
            panda_model, Actuator.paper(n), 5.0, 2.0, 0.1, adapted=adapted, theta_hat=theta
        )
        sl.reset(0.0, meas, ref)
        sl.step(0.0, meas, ref, 1e-3)
        torques.append(sl.signals["tau_cmd"])
    np.testing.assert_allclose(torques[0], torques[1], rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(torques[0], torques[2], rtol=1e-11, atol=1e-11)


def test_slotine_li_digital_step_is_forward_euler_on_theta_hat(paper_model):
    """step() returns evaluate's u and advances theta_hat by dt * theta_hat_dot."""
    rng = np.random.default_rng(7)
    sl = SlotineLi(
        paper_model, Actuator.paper(2), 5.0, 2.0, [0.5, 0.2], theta_hat=_perturbed(paper_model, rng)
    )
    meas, ref = _state(paper_model, rng)
    sl.reset(0.0, meas, ref)
    x0 = sl.state.copy()
    u_c, x_dot = sl.evaluate(0.0, x0, meas, ref)
    u = sl.step(0.0, meas, ref, 2e-3)
    np.testing.assert_array_equal(u, u_c)
    np.testing.assert_allclose(sl.state, x0 + 2e-3 * x_dot, rtol=1e-15)


@pytest.mark.parametrize(
    ("gains", "name"),
    [
        ({"Kp": [[1.0, 2.0], [0.0, 1.0]], "Kd": 1.0}, "Kp"),
        ({"Kp": 1.0, "Kd": -1.0}, "Kd"),
        ({"Kp": np.eye(3), "Kd": 1.0}, "Kp"),
        ({"Kp": 1.0, "Kd": [[1.0, 2.0], [2.0, 1.0]]}, "Kd"),
        ({"Kp": np.nan, "Kd": 1.0}, "Kp"),
    ],
)
def test_bad_pd_gains_raise_gain_error_naming_the_gain(paper_model, gains, name):
    """Non-symmetric, indefinite, wrongly sized or non-finite gains raise GainError(name)."""
    for cls in (PDGravity, ComputedTorque):
        with pytest.raises(GainError, match=rf"gain {name}\b"):
            cls(paper_model, Actuator.paper(2), **gains)


def test_bad_slotine_li_settings_raise_named_errors(paper_model):
    """Bad K_D, Lambda, Gamma (sized to the adapted set), adapted names and theta_hat raise."""
    act = Actuator.paper(2)
    with pytest.raises(GainError, match="gain K_D"):
        SlotineLi(paper_model, act, 0.0, 1.0, 1.0)
    with pytest.raises(GainError, match="gain Lambda"):
        SlotineLi(paper_model, act, 1.0, np.eye(3), 1.0)
    with pytest.raises(GainError, match=r"gain Gamma has shape \(3, 3\); expected .*\(2, 2\)"):
        SlotineLi(paper_model, act, 1.0, 1.0, np.eye(3))
    with pytest.raises(ParameterError, match="unknown parameter"):
        SlotineLi(paper_model, act, 1.0, 1.0, 1.0, adapted=["link9.mass"])
    with pytest.raises(ShapeError, match="theta_hat"):
        SlotineLi(paper_model, act, 1.0, 1.0, 1.0, theta_hat=np.ones(3))
    with pytest.raises(ShapeError, match="actuator"):
        ComputedTorque(paper_model, Actuator.paper(3), 1.0, 1.0)


def test_scalar_gains_broadcast_and_show_in_repr(paper_model):
    """A scalar gain is scalar * I; the repr names the gains."""
    ct = ComputedTorque(paper_model, Actuator.paper(2), 100.0, [20.0, 30.0])
    np.testing.assert_array_equal(ct.Kp, 100.0 * np.eye(2))
    np.testing.assert_array_equal(ct.Kd, np.diag([20.0, 30.0]))
    assert repr(ct) == "ComputedTorque('paper_2dof', Kp=100*I, Kd=diag(20, 30))"
    assert ct.reference_order == 2 and not ct.needs_torque
