"""Properties of the true plant: Pinocchio ABA plus actuator states, and its RK4 integrator."""

import functools
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm

from adaptive_ctrl.exceptions import ShapeError, SimulationError
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.sim.plant import Payload, Plant, rk4


@pytest.fixture(scope="module")
def paper_arm():
    return load_arm("paper_2dof")


@pytest.fixture(scope="module")
def panda():
    return load_arm("panda")


def _slope(steps, errors):
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


def _motor(n):
    return Actuator.dc_motor(
        gear_ratio=np.linspace(50.0, 100.0, n),
        torque_constant=0.05,
        back_emf_constant=0.05,
        resistance=1.2,
        inductance=np.linspace(1e-3, 2e-3, n),
        voltage_limit=24.0,
    )


def test_rk4_is_fourth_order_on_an_analytic_linear_ode():
    """The error of rk4 on x' = A x against expm(A t) x0 falls as h^4."""
    A = np.array([[0.0, 1.0], [-4.0, -0.3]])
    x0 = np.array([1.0, -0.5])
    exact = expm(A * 2.0) @ x0
    steps = np.array([0.1, 0.05, 0.025, 0.0125])
    errors = [
        np.abs(rk4(lambda t, x: A @ x, 0.0, x0, h, round(2.0 / h)) - exact).max() for h in steps
    ]
    assert 3.8 < _slope(steps, errors) < 4.2


def test_rk4_is_fourth_order_through_the_plant_with_actuator_states(paper_arm):
    """The plant's RK4 (arm + paper actuator, u held) converges as h^4 to a DOP853 reference."""
    plant = Plant(paper_arm, Actuator.paper(2))
    x0 = np.array([0.8, -0.4, 1.0, -2.0, 0.5, -0.3])
    u = np.array([0.05, -0.02])
    reference = plant.integrate(
        0.0, x0, u, 0.5, method="solve_ivp", ivp_options={"rtol": 1e-13, "atol": 1e-13}
    )
    steps = 0.5 / np.array([16, 32, 64, 128])
    errors = [np.abs(plant.integrate(0.0, x0, u, 0.5, steps=round(0.5 / h)) - reference).max()
              for h in steps]  # fmt: skip
    slope = _slope(steps, errors)
    assert 3.8 < slope < 4.2, (slope, errors)


@pytest.mark.parametrize("name", ["paper_2dof", "panda"])
def test_energy_of_the_free_frictionless_arm_is_conserved(name):
    """With no damping, no friction and zero actuator torque, E = T + U drifts < 1e-6 (1 s)."""
    arm = load_arm(name)
    n = arm.n
    plant = Plant(arm, Actuator.torque_source(n, 100.0), damping=0.0, friction=0.0)
    rng = np.random.default_rng(3)
    q = 0.5 * arm.random_configuration(rng)
    q_dot = rng.normal(size=n)
    x = np.concatenate((q, q_dot, np.zeros(n)))
    f = plant.held_input(np.zeros(n))
    energies = [plant.energy(q, q_dot)]
    kinetic = []
    for _ in range(100):
        x = rk4(f, 0.0, x, 1e-3, 10)
        energies.append(plant.energy(x[:n], x[n : 2 * n]))
        kinetic.append(
            0.5 * x[n : 2 * n] @ pin.crba(arm.model, arm.model.createData(), x[:n]) @ x[n : 2 * n]
        )
    assert np.all(x[2 * n :] == 0.0)
    drift = np.max(np.abs(np.array(energies) - energies[0]))
    scale = max(abs(energies[0]), max(kinetic))
    assert drift / scale < 1e-6, drift / scale


def test_energy_rate_equals_the_power_of_the_net_joint_torque(panda):
    """dE/dt along the vector field equals q_dot^T (tau - b q_dot - f_c tanh(q_dot / v_c))."""
    n = panda.n
    rng = np.random.default_rng(11)
    plant = Plant(panda, Actuator.paper(n), damping=rng.uniform(0.1, 1.0, n), friction=0.7)
    for _ in range(3):
        q, q_dot, tau = panda.random_configuration(rng), rng.normal(size=n), rng.normal(size=n)
        x = np.concatenate((q, q_dot, tau))
        x_dot = plant.derivative(0.0, x, np.zeros(n))
        eps = 1e-6
        plus, minus = x + eps * x_dot, x - eps * x_dot
        rate = plant.energy(plus[:n], plus[n : 2 * n]) - plant.energy(minus[:n], minus[n : 2 * n])
        rate /= 2 * eps
        power = q_dot @ plant.joint_torque(q_dot, tau)
        np.testing.assert_allclose(rate, power, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("kind", ["paper", "dc_motor", "coupled_callable", "saturated"])
def test_held_input_field_equals_the_plant_derivative(panda, kind):
    """The fast held-input vector field equals derivative(t, x, u) for every actuator kind."""
    n = panda.n
    rng = np.random.default_rng(5)
    actuator = {
        "paper": lambda: Actuator.paper(n),
        "dc_motor": lambda: _motor(n),
        "coupled_callable": lambda: Actuator(
            -30.0 * np.eye(n) + rng.normal(size=(n, n)),
            lambda q, q_dot, t: np.diag(2.0 + np.cos(q)),
            lambda q, q_dot, t: np.sin(q) * t,
        ),
        "saturated": lambda: Actuator.torque_source(n, 50.0, u_max=0.3),
    }[kind]()
    plant = Plant(panda, actuator, damping=rng.uniform(0, 1, n), friction=0.2)
    u = rng.normal(size=n)
    f = plant.held_input(u)
    for t in (0.0, 0.37):
        x = np.concatenate((panda.random_configuration(rng), rng.normal(size=(2, n)).ravel()))
        np.testing.assert_allclose(f(t, x), plant.derivative(t, x, u), rtol=1e-13, atol=1e-12)


def test_acceleration_is_pinocchio_aba_of_the_net_torque(panda):
    """q_ddot = ABA(q, q_dot, tau - b q_dot - f_c tanh(q_dot / v_c)) and tau_dot = actuator's."""
    n = panda.n
    rng = np.random.default_rng(2)
    actuator = _motor(n)
    plant = Plant(panda, actuator, damping=0.3, friction=0.5, coulomb_velocity=0.05)
    q, q_dot, tau, u = panda.random_configuration(rng), *rng.normal(size=(3, n))
    net = tau - 0.3 * q_dot - 0.5 * np.tanh(q_dot / 0.05)
    data = panda.model.createData()
    x_dot = plant.derivative(0.1, np.concatenate((q, q_dot, tau)), u)
    np.testing.assert_array_equal(x_dot[:n], q_dot)
    np.testing.assert_allclose(
        x_dot[n : 2 * n], pin.aba(panda.model, data, q, q_dot, net), rtol=1e-12
    )
    np.testing.assert_allclose(x_dot[2 * n :], actuator.tau_dot(tau, u, q, q_dot, 0.1), rtol=1e-13)


def test_damping_and_friction_default_to_the_urdf(panda):
    """Without overrides the plant applies the URDF's <dynamics> damping and friction."""
    plant = Plant(panda, Actuator.paper(panda.n))
    np.testing.assert_array_equal(plant.damping, panda.damping)
    np.testing.assert_array_equal(plant.friction, panda.friction)
    assert np.any(plant.damping > 0)


def test_payload_adds_its_weight_from_its_time_on(panda):
    """After t_p, holding still needs J_c^T (-m g0) more torque; before t_p nothing changes."""
    n = panda.n
    mass, com = 2.0, np.array([0.01, -0.02, 0.15])
    plant = Plant(panda, Actuator.paper(n), damping=0.0, payload=Payload(mass, com, time=0.5))
    rng = np.random.default_rng(8)
    q = panda.random_configuration(rng)
    zero = np.zeros(n)
    model = pin.Model(panda.model)
    last = model.njoints - 1
    frame = model.addFrame(
        pin.Frame("payload", last, 0, pin.SE3(np.eye(3), com), pin.FrameType.OP_FRAME)
    )
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J_c = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    g_arm = pin.computeGeneralizedGravity(model, data, q)
    extra = J_c.T @ (-mass * panda.gravity)
    np.testing.assert_allclose(plant.acceleration(0.6, q, zero, g_arm + extra), zero, atol=1e-9)
    np.testing.assert_allclose(plant.acceleration(0.4, q, zero, g_arm), zero, atol=1e-9)
    assert np.abs(plant.acceleration(0.6, q, zero, g_arm)).max() > 1e-2
    assert plant.energy(q, zero, t=0.6) != plant.energy(q, zero, t=0.4)


def test_continuous_joints_integrate_their_angle(paper_arm, tmp_path: Path):
    """An arm with continuous joints has the same dynamics in its angle as the revolute one."""
    source = Path(paper_arm.urdf_path).read_text()
    urdf = tmp_path / "continuous_2dof.urdf"
    urdf.write_text(source.replace('type="revolute"', 'type="continuous"'))
    arm_c = load_arm(urdf, gravity=paper_arm.gravity)
    assert np.all(arm_c.continuous)
    rng = np.random.default_rng(4)
    plant_r = Plant(paper_arm, Actuator.paper(2))
    plant_c = Plant(arm_c, Actuator.paper(2))
    for _ in range(3):
        x = np.concatenate((rng.uniform(-3, 3, 2), rng.normal(size=4)))
        u = rng.normal(size=2)
        np.testing.assert_allclose(
            plant_c.derivative(0.0, x, u), plant_r.derivative(0.0, x, u), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            plant_c.held_input(u)(0.0, x), plant_r.derivative(0.0, x, u), rtol=1e-12, atol=1e-12
        )


def test_bad_plant_settings_raise_named_errors(paper_arm):
    """Mismatched actuator size, bad damping/friction and bad payloads are refused."""
    with pytest.raises(ShapeError, match="actuator has n = 3"):
        Plant(paper_arm, Actuator.paper(3))
    with pytest.raises(SimulationError, match="damping"):
        Plant(paper_arm, Actuator.paper(2), damping=-1.0)
    with pytest.raises(ShapeError, match="friction"):
        Plant(paper_arm, Actuator.paper(2), friction=[1.0, 2.0, 3.0])
    with pytest.raises(SimulationError, match="coulomb_velocity"):
        Plant(paper_arm, Actuator.paper(2), coulomb_velocity=0.0)
    with pytest.raises(SimulationError, match="mass"):
        Payload(0.0)
    with pytest.raises(ShapeError, match="com"):
        Payload(1.0, com=(0.0, 1.0))
    with pytest.raises(SimulationError, match="semi-definite"):
        Payload(1.0, inertia=[1.0, -1.0, 1.0])
    with pytest.raises(SimulationError, match="integrator"):
        Plant(paper_arm, Actuator.paper(2)).integrate(
            0.0, np.zeros(6), np.zeros(2), 0.1, method="euler"
        )
    with pytest.raises(ShapeError, match="q_dot"):
        Plant(paper_arm, Actuator.paper(2)).state([0, 0], [0, 0, 0], [0, 0])


def test_rk4_applied_equals_the_generic_rk4_with_and_without_its_compiled_stages(
    panda, monkeypatch
):
    """rk4_applied (compiled stage arithmetic) and rk4 on held_input agree to round-off.

    Without numba, rk4_applied falls back to the generic RK4 and gives its state exactly.
    """
    arm = panda
    actuator = Actuator.paper(arm.n)
    rng = np.random.default_rng(3)
    x = np.concatenate(
        (arm.random_configuration(rng), rng.normal(size=arm.n), rng.normal(size=arm.n))
    )
    u = rng.normal(size=arm.n)
    plant = Plant(arm, actuator, damping=0.0, friction=0.0)
    reference = rk4(plant.held_input(u), 0.0, x, 1e-3, 2)
    compiled = plant.rk4_applied(0.0, x, u, 1e-3, 2)
    np.testing.assert_allclose(compiled, reference, rtol=1e-13, atol=1e-13)
    import adaptive_ctrl.sim
    import adaptive_ctrl.sim.plant as plant_module

    monkeypatch.setitem(sys.modules, "adaptive_ctrl.sim._rk4_kernel", None)  # the import fails
    monkeypatch.delattr(adaptive_ctrl.sim, "_rk4_kernel", raising=False)
    fresh = functools.cache(plant_module._rk4_stages.__wrapped__)  # not the cached import
    monkeypatch.setattr(plant_module, "_rk4_stages", fresh)
    plain = Plant(arm, actuator, damping=0.0, friction=0.0)
    np.testing.assert_array_equal(plain.rk4_applied(0.0, x, u, 1e-3, 2), reference)
