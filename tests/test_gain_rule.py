"""The gain rule BacksteppingGains.for_arm and the joint friction model."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import adaptive_ctrl as ac
from adaptive_ctrl.exceptions import GainError, GainWarning


@pytest.fixture(scope="module")
def kinova():
    arm = ac.load_arm("kinova")
    return arm, ac.NonMinimalModel(arm), ac.Actuator.torque_source(arm.n, 20 * math.pi)


def test_rule_weights_by_the_nominal_inertia(kinova):
    arm, model, actuator = kinova
    theta = 1.2 * model.true_parameters()
    gains = ac.BacksteppingGains.for_arm(
        model, actuator, theta_nominal=theta, adapted="all", velocity=7.0, observer=80.0
    )
    M = model.mass_matrix(theta)
    floor = 1e-8 * np.abs(M).max()  # the rule floors M_nom at 1e-9 of its largest entry
    np.testing.assert_allclose(gains.K_s, 7.0 * M, rtol=0, atol=7.0 * floor)
    np.testing.assert_allclose(gains.K_o2, 80.0 * M, rtol=0, atol=80.0 * floor)
    # J^T K_s J = velocity times the joint-space mass matrix: a rate on every joint.
    q = arm.neutral()
    J = model.jacobian(q)
    M_q = model.joint_mass_matrix(q, theta)
    np.testing.assert_allclose(J.T @ gains.K_s @ J, 7.0 * M_q, rtol=0, atol=1e-6 * M_q.max())
    m_q = np.diag(model.joint_mass_matrix(q, theta))
    np.testing.assert_allclose(gains.P, 1.0 / (10.0**2 * m_q))
    np.testing.assert_allclose(gains.K_q, m_q)
    assert np.shape(gains.Gamma1) == (model.n_parameters,)
    # Masses scale with their square, inertia entries with their body's mean moment squared.
    assert gains.Gamma1[0] == pytest.approx(0.1 * theta[0] ** 2)
    mean = (theta[1] + theta[4] + theta[6]) / 3.0
    assert gains.Gamma1[2] == pytest.approx(0.1 * mean**2)  # Ixy, zero in the URDF
    # No disturbance estimate unless asked for; asked for, it settles at that rate on every joint.
    assert gains.Gamma_d is None
    with_d = ac.BacksteppingGains.for_arm(model, actuator, theta_nominal=theta, disturbance=3.0)
    np.testing.assert_allclose(with_d.Gamma_d, 3.0**2 * m_q)


def test_rule_on_an_arm_with_a_rotor_row_of_zero_armature():
    """talos_arm's last joint has armature 0: M_nom is singular, the rule's gains are not.

    Its rotor row carries no inertia; the rule floors M_nom.
    """
    arm = ac.load_arm("talos_arm")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    assert np.linalg.eigvalsh(model.mass_matrix(model.true_parameters())).min() == 0.0
    ctrl = ac.ObserverBacksteppingController(model, actuator)
    assert np.linalg.eigvalsh(ctrl.g.K_s).min() > 0.0


def test_controller_without_gains_uses_the_rule(kinova):
    _, model, actuator = kinova
    ctrl = ac.ObserverBacksteppingController(model, actuator)
    rule = ac.BacksteppingGains.for_arm(model, actuator)
    np.testing.assert_allclose(ctrl.g.K_s, np.asarray(rule.K_s))
    assert ctrl.observer == "range" and ctrl.friction_mode == "nominal"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"observer": 700.0}, "observer = 700 1/s is faster than the control rate can carry"),
        ({"tracking": 200.0, "control_period": 1e-2}, "limit is 2 pi / \\(10 T\\) = 62.83"),
        ({"velocity": -1.0}, "velocity must be positive"),
        ({"torque": "fast"}, "torque must be a number"),
        ({"control_period": 0.0}, "control_period must be a positive number"),
    ],
)
def test_rule_refuses_what_the_rate_cannot_carry(kinova, kwargs, message):
    _, model, actuator = kinova
    with pytest.raises(GainError, match=message):
        ac.BacksteppingGains.for_arm(model, actuator, **kwargs)


def test_unknown_options_are_refused(kinova):
    _, model, actuator = kinova
    with pytest.raises(GainError, match="observer must be one of 'range', 'paper'"):
        ac.ObserverBacksteppingController(model, actuator, observer="full")
    with pytest.raises(GainError, match="friction must be one of"):
        ac.ObserverBacksteppingController(model, actuator, friction="coulomb")


# -- friction --------------------------------------------------------------------------------


def test_friction_slope_and_regressor_against_finite_differences():
    rng = np.random.default_rng(0)
    F = ac.JointFriction(rng.uniform(0, 2, 4), rng.uniform(0, 1, 4), 0.05)
    x = rng.normal(scale=0.1, size=4)
    h = 1e-6
    numeric = np.array(
        [
            (F.torque(x + h * e)[i] - F.torque(x - h * e)[i]) / (2 * h)
            for i, e in enumerate(np.eye(4))
        ]
    )
    np.testing.assert_allclose(F.slope(x), numeric, rtol=1e-7)
    d_theta = rng.normal(size=8)
    changed = F.with_parameters(F.parameters + d_theta)
    np.testing.assert_allclose(changed.torque(x) - F.torque(x), F.regressor_product(x, d_theta))
    y = rng.normal(size=4)
    # Y_f^T y is the gradient of y^T F(x) in theta_f.
    grad = np.array([y @ F.regressor_product(x, e) for e in np.eye(8)])
    np.testing.assert_allclose(F.regressor_transpose(x, y), grad)


def test_friction_is_monotone():
    """(x - y)^T (F(x) - F(y)) >= 0: what makes the compensation terms of V_dot dissipative."""
    rng = np.random.default_rng(1)
    F = ac.JointFriction(rng.uniform(0, 2, 5), rng.uniform(0, 1, 5), 0.01)
    for _ in range(200):
        x, y = rng.normal(size=5), rng.normal(size=5)
        assert (x - y) @ (F.torque(x) - F.torque(y)) >= 0.0


def test_bad_friction_is_refused():
    with pytest.raises(GainError, match="velocity_scale must be a positive"):
        ac.JointFriction([1.0], [1.0], 0.0)
    with pytest.raises(GainError, match="damping has 2 entries and coulomb 1"):
        ac.JointFriction([1.0, 2.0], [1.0])


# -- the plant with stiff friction -------------------------------------------------------------


def test_stiff_friction_plant_matches_an_implicit_reference():
    """xarm7's wrist (1.4e-4 kg m^2, damping 2, Coulomb 1 N m): friction rate about 7e5 1/s.

    From a state on the slow manifold (1 ms of SciPy's Radau from a random one), the plant's
    linearly implicit ROS2 steps agree with Radau at tight tolerances over the next 1 ms, with
    q and tau converging at second order in the step (q_dot, the stiff component, to 1e-2).
    """
    arm = ac.load_arm("xarm7")
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    plant = ac.Plant(arm, actuator)
    assert plant.friction_is_stiff(2.5e-4)
    rng = np.random.default_rng(2)
    x0 = plant.state(arm.neutral(), rng.normal(scale=0.3, size=7), rng.normal(size=7))
    u = rng.normal(size=7)
    field = plant.held_input(u)

    def radau(x, T):
        return scipy.integrate.solve_ivp(
            field, (0.0, T), x, method="Radau", rtol=1e-12, atol=1e-12
        ).y[:, -1]

    x1 = radau(x0, 1e-3)
    reference = radau(x1, 1e-3)
    errors = {k: plant.rk4_applied(0.0, x1, u, 1e-3 / k, k) - reference for k in (1, 4)}
    q_err = {k: np.abs(e[:7]).max() for k, e in errors.items()}
    tau_err = {k: np.abs(e[14:]).max() for k, e in errors.items()}
    assert q_err[4] < 1e-5 and tau_err[4] < 1e-4
    assert np.abs(errors[4][7:14]).max() < 1e-2
    assert q_err[1] / q_err[4] > 8.0 and tau_err[1] / tau_err[4] > 8.0


def test_baselines_compensate_the_urdf_friction():
    arm = ac.load_arm("xarm7")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    ct = ac.ComputedTorque(model, actuator, 400.0, 40.0)
    bare = ac.ComputedTorque(model, actuator, 400.0, 40.0, friction=ac.JointFriction.none(arm.n))
    q = arm.neutral()
    ref = ac.Reference(q, np.full(arm.n, 0.2), np.zeros(arm.n), np.zeros(arm.n))
    meas = ac.Measurement(q, np.full(arm.n, 0.2), None)
    ct.evaluate(0.0, np.zeros(0), meas, ref)
    bare.evaluate(0.0, np.zeros(0), meas, ref)
    friction = ac.JointFriction.of_arm(arm)
    np.testing.assert_allclose(
        ct.signals["tau_cmd"] - bare.signals["tau_cmd"], friction.torque(ref.q_dot)
    )


def test_adapted_friction_stays_physical():
    """friction="adapt" keeps every estimate at b, f_c >= 0 (the projection).

    From zero friction on a frictionless plant the estimates are pushed both ways.
    """
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    ctrl = ac.ObserverBacksteppingController(model, actuator, friction="adapt")
    trajectory = ac.Sinusoids(arm.neutral() + 0.3, 0.3, 0.7)
    result = ac.simulate(arm, actuator, ctrl, trajectory, duration=1.0, progress=False)
    estimates = result.signals["theta_f_hat"]
    assert estimates.min() >= 0.0
    assert estimates.max() > 0.0  # some estimates moved up ...
    held = (estimates[1:] == 0.0) & (estimates[:-1] == 0.0)
    assert held.any()  # ... and some were pushed below zero and held there


def test_disturbance_estimate_absorbs_a_constant_torque_the_model_misses():
    """An actuator drift h the controller does not know is a constant joint torque.

    The true actuator tau_dot = A tau + D u + h settles tau at -A^-1 h = [0.5, -0.3] N m above
    what controller (a)'s torque observer believes (A = -20 pi I, h = 20 pi [0.5, -0.3]). At an
    equilibrium of d_hat_dot = -Gamma_d (s_q + J+ v_t) only the sum s_q + J+ v_t vanishes, so
    d_hat carries most of the offset, not all of it (the observer's (K_s - K_o2) s_q term takes
    the rest): d_hat ends within 20 % of -[0.5, -0.3], and the tracking error is at least ten
    times smaller than without the estimate. Masses known (an adapted mass would absorb part of
    a constant torque through gravity).
    """
    arm = ac.load_arm("paper_2dof")
    model = ac.NonMinimalModel(arm)
    believed = ac.Actuator.paper()
    offset = np.array([0.5, -0.3])
    true = ac.Actuator(believed.A, believed.D, -believed.A @ offset)
    reference = ac.Sinusoids([1.0, 0.5], 0.1, 0.5)
    errors = {}
    for disturbance in (None, 3.0):
        gains = ac.BacksteppingGains.for_arm(
            model, believed, adapted=[], position_observer=2.0, disturbance=disturbance
        )
        controller = ac.ObserverBacksteppingController(model, believed, gains, adapted=[])
        result = ac.simulate(
            arm, true, controller, reference, duration=8.0, progress=False,
            initial_state={"q": [1.0, 0.5]},
        )  # fmt: skip
        errors[disturbance] = result.metrics(window=(6.0, 8.0))["rms_e_q_norm"]
        if disturbance is not None:
            np.testing.assert_allclose(result.signals["d_hat"][-1], -offset, rtol=0.2)
    assert errors[3.0] < 0.1 * errors[None], errors


BUNDLED = ("paper_2dof", "double_pendulum", "ur3", "ur5", "panda", "kinova", "xarm7", "z1")


@pytest.mark.parametrize("name", BUNDLED)
def test_z1_weight_is_the_papers_on_the_bundled_arms(name):
    """Their joints couple z1 and s at 4 to 85 rad/s with Z = I: the rule leaves Z = I there."""
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    gains = ac.BacksteppingGains.for_arm(model, ac.Actuator.torque_source(arm.n, 20 * math.pi))
    assert gains.Z is None
    m_q = np.diag(model.joint_mass_matrix(arm.neutral(), model.true_parameters()))
    assert (1.0 / np.sqrt(m_q)).max() < 100.0


def _arm_with_a_light_tip(tmp_path, moment):
    """Two 1 kg links and a third joint carrying 1 g with principal moments `moment` kg m^2."""
    links, joints, parent = ['<link name="base"/>'], [], "base"
    bodies = [
        (1.0, 0.02, 0.01, "0 0 1", 0.1),
        (1.0, 0.02, 0.01, "0 0 1", 0.1),
        (1e-3, moment, moment, "0 1 0", 0.01),
    ]
    for i, (mass, ixx, izz, axis, com) in enumerate(bodies):
        name = f"link{i + 1}"
        links.append(
            f'<link name="{name}"><inertial><origin xyz="{com} 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" iyy="{ixx}" izz="{izz}" ixy="0" ixz="0" iyz="0"/>'
            "</inertial></link>"
        )
        joints.append(
            f'<joint name="j{i + 1}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{name}"/><origin xyz="0.3 0 0"/><axis xyz="{axis}"/>'
            '<limit lower="-3.14" upper="3.14" effort="100" velocity="10"/></joint>'
        )
        parent = name
    path = tmp_path / "light_tip.urdf"
    path.write_text(f'<robot name="light_tip">{"".join(links)}{"".join(joints)}</robot>')
    return ac.load_arm(path)


@pytest.mark.parametrize("kind", ["a", "b"])
def test_a_nearly_massless_joint_tracks_with_the_rule(tmp_path, kind):
    """A joint of 1e-7 kg m^2 (a gripper's): Z = I couples z1 and s at 1800 rad/s and diverges.

    The rule's Z caps that coupling at torque_coupling = 100 rad/s on that joint alone.
    """
    import dataclasses

    arm = _arm_with_a_light_tip(tmp_path, 5e-8)
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    gains = ac.BacksteppingGains.for_arm(model, actuator)
    m_q = np.diag(model.joint_mass_matrix(arm.neutral(), model.true_parameters()))
    assert m_q[2] < 2e-7
    np.testing.assert_allclose(gains.Z, np.minimum(1.0, 100.0**2 * m_q))
    assert gains.Z[0] == gains.Z[1] == 1.0 and gains.Z[2] < 2e-3
    trajectory = ac.random_spline(
        arm.n, arm.lower, arm.upper, duration=2.0, n_waypoints=4, rng=0, margin=0.45,
        boundary="rest",
    )  # fmt: skip
    cls = (
        ac.ObserverBacksteppingController if kind == "a" else ac.TorqueSensingBacksteppingController
    )
    sensors = ac.Sensors(tau=ac.Channel()) if kind == "b" else None

    def run(g):
        controller = cls(model, actuator, g)
        return ac.simulate(
            arm, actuator, controller, trajectory, duration=2.0, sensors=sensors, progress=False
        )

    result = run(gains)
    assert result.metrics(window=(1.0, 2.0))["rms_e_q_norm"] < 1e-3
    with pytest.raises(ac.SimulationDiverged):
        run(dataclasses.replace(gains, Z=None))  # the paper's weight


# -- control rates from 100 Hz -----------------------------------------------------------------


def digital_run(name, kind, rate, duration, seed=0):
    """A new user's run at `rate` Hz: RMS ||e_q|| over the second half, and what the rule lowered.

    Gains from the rule at that period, every parameter adapted from +20 %, the URDF's friction in
    the plant and believed, a torque source of 20 pi, a random spline in the middle 10 % of each
    joint's range.
    """
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    theta = 1.2 * model.true_parameters()
    T = 1.0 / rate
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GainWarning)  # test_defaults_are_lowered... checks it
        gains = ac.BacksteppingGains.for_arm(
            model, actuator, theta_nominal=theta, adapted="all", control_period=T
        )
    cls = (
        ac.ObserverBacksteppingController if kind == "a" else ac.TorqueSensingBacksteppingController
    )
    controller = cls(model, actuator, gains, adapted="all", theta_nominal=theta, gyroscopic=True)
    trajectory = ac.random_spline(
        arm.n, arm.lower, arm.upper, duration=duration, n_waypoints=6, rng=seed, margin=0.45,
        boundary="rest",
    )  # fmt: skip
    result = ac.simulate(
        arm, actuator, controller, trajectory, duration=duration, control_period=T,
        sensors=ac.Sensors(tau=ac.Channel()) if kind == "b" else None, progress=False,
    )  # fmt: skip
    assert result.settings.get("gains_lowered", []) == [list(e) for e in gains.lowered]
    return result.metrics(window=(duration / 2, duration))["rms_e_q_norm"], gains.lowered


@pytest.mark.parametrize(
    ("name", "kind", "rate"),
    [(a, k, r) for a, k in (("paper_2dof", "a"), ("paper_2dof", "b")) for r in (100, 250, 500)]
    + [("panda", "a", 250)],
)
def test_default_gains_track_at_low_rates(name, kind, rate):
    """With no rate given, (a) and (b) track at 100 to 500 Hz: RMS e_q <= 5e-3 rad over [1, 2] s.

    Below 239 Hz (2 pi / (10 T) < 150 1/s) the default tracking rate is lowered.
    """
    error, lowered = digital_run(name, kind, rate, duration=2.0)
    assert error <= 5e-3, f"{name} ({kind}) at {rate} Hz: RMS e_q {error:.3g} rad"
    assert ("tracking" in [entry[0] for entry in lowered]) == (rate < 239)


def test_defaults_are_lowered_with_a_warning_naming_each(kinova):
    """On kinova at 100 Hz the rule lowers tracking, observer, torque_coupling and the coupling.

    The coupling: kinova's wrist (joint-space inertia 9e-5 kg m^2 mid-range) couples z1 and s
    at about 130 rad/s with the 1 kHz gains; the digital loop carries 1 / (2 T) = 50 rad/s at
    100 Hz.
    """
    arm, model, actuator = kinova
    with pytest.warns(GainWarning) as caught:
        gains = ac.BacksteppingGains.for_arm(model, actuator, control_period=0.01)
    message = str(caught[0].message)
    for text in ("tracking 150 -> 62.83", "observer 100 -> 62.83", "torque_coupling 100 -> 62.83"):
        assert text in message
    assert (
        re.search(r"coupling 1[23]\d\.\d+ -> 50", message) and "torque_observer 10 -> 3." in message
    )
    names = [entry[0] for entry in gains.lowered]
    assert names == ["tracking", "observer", "torque_coupling", "coupling", "torque_observer"]
    assert gains.K_L == pytest.approx(2 * math.pi * 10) and gains.to_dict()["lowered"][0] == [
        "tracking", 150.0, pytest.approx(62.83185307179586)
    ]  # fmt: skip
    # The coupling recomputed from the gains at mid-range, where the wrist is lightest.
    theta = model.true_parameters()
    mid = 0.5 * (np.where(np.isfinite(arm.lower), arm.lower, -np.pi) + np.where(
        np.isfinite(arm.upper), arm.upper, np.pi
    ))  # fmt: skip
    M_q = model.joint_mass_matrix(mid, theta)

    def coupling(g):
        weight = (np.ones(arm.n) if g.Z is None else np.asarray(g.Z)) + 1.0 / np.asarray(g.P)
        return math.sqrt(scipy.linalg.eigh(np.diag(weight), M_q, eigvals_only=True)[-1])

    assert coupling(gains) <= 50.0 + 1e-9
    fast = ac.BacksteppingGains.for_arm(model, actuator)  # 1 kHz: nothing lowered, no warning
    assert fast.lowered == () and "lowered" not in fast.to_dict()
    assert coupling(fast) > 120.0


def test_explicit_rates_are_still_refused(kinova):
    """A rate the user gives is never lowered: too fast for the period, it is refused."""
    _, model, actuator = kinova
    with pytest.raises(GainError, match="tracking = 150 1/s is faster than the control rate"):
        ac.BacksteppingGains.for_arm(model, actuator, control_period=0.01, tracking=150.0)
    with pytest.raises(GainError, match="with the torque_observer given.*at 1[23]\\d\\.\\d rad/s"):
        ac.BacksteppingGains.for_arm(model, actuator, control_period=0.01, torque_observer=10.0)
    with pytest.raises(GainError, match="Leave torque_observer and torque_coupling out"):
        ac.BacksteppingGains.for_arm(
            model, actuator, control_period=0.01, torque_observer=10.0, torque_coupling=50.0
        )


def test_one_kilohertz_gains_are_the_explicit_defaults(kinova):
    """At 1 kHz no default is lowered: the gains equal those of the documented defaults."""
    _, model, actuator = kinova
    theta = 1.2 * model.true_parameters()
    rule = ac.BacksteppingGains.for_arm(model, actuator, theta_nominal=theta, adapted="all")
    explicit = ac.BacksteppingGains.for_arm(
        model, actuator, theta_nominal=theta, adapted="all", tracking=150.0, velocity=10.0,
        torque=1.0, observer=100.0, position_observer=0.1, torque_observer=10.0,
        observer_coupling=1.0, torque_coupling=100.0,
    )  # fmt: skip
    assert rule.lowered == ()
    for name, value in explicit.to_dict().items():
        assert rule.to_dict()[name] == value, name


def _gravity_rate(arm, model, theta):
    """omega_g by central differences of the joint gravity torque J(q)^T g over the rule's poses.

    The neutral pose, mid-range and 64 draws in the joint ranges (seed 0), as the rule takes them.
    """
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(arm.lower), arm.lower, -np.pi)
    hi = np.where(np.isfinite(arm.upper), arm.upper, np.pi)
    poses = [arm.neutral(), 0.5 * (lo + hi)] + [arm.random_configuration(rng) for _ in range(64)]
    g = model.gravity_vector(theta)
    h = 1e-6
    top = 0.0
    for q in poses:
        K = np.column_stack(
            [
                (model.jacobian(q + h * e).T @ g - model.jacobian(q - h * e).T @ g) / (2 * h)
                for e in np.eye(arm.n)
            ]
        )
        values = scipy.linalg.eigh(0.5 * (K + K.T), model.joint_mass_matrix(q, theta))[0]
        top = max(top, float(np.abs(values).max()))
    return math.sqrt(top)


def _lowest_rate(name):
    """The lowest rate the rule supports on `name`, read from its refusal at 10 Hz."""
    arm = ac.load_arm(name)
    model = ac.NonMinimalModel(arm)
    actuator = ac.Actuator.torque_source(arm.n, 20 * math.pi)
    theta = 1.2 * model.true_parameters()
    with pytest.raises(GainError, match="is below the lowest") as caught:
        ac.BacksteppingGains.for_arm(
            model, actuator, theta_nominal=theta, adapted="all", control_period=0.1
        )
    return float(re.search(r"supports, ([\d.]+) Hz", str(caught.value)).group(1))


def test_rates_below_what_the_arm_carries_are_refused(kinova):
    """On kinova at 50 Hz: gravity pulls its wrist mode at 35.65 rad/s: carried to 59.42 Hz.

    Run anyway (the refusal bypassed), (a) diverged at 44 Hz and tracked to 3e-2 at 47 Hz. ur5
    at 40 Hz: below the rule's 50 Hz floor (it diverged at 36 Hz). docs/theory.md, section 11.
    """
    arm, model, actuator = kinova
    omega = _gravity_rate(arm, model, model.true_parameters())
    with pytest.raises(GainError) as caught:
        ac.BacksteppingGains.for_arm(model, actuator, control_period=0.02)
    message = str(caught.value)
    lowest = float(re.search(r"lowest this arm supports, ([\d.]+) Hz", message).group(1))
    assert omega / 0.6 <= lowest <= omega / 0.6 + 0.01 and 55.0 < lowest < 65.0
    assert f"omega_g = {omega:.4g} rad/s" in message
    assert "a control rate of 50 Hz (period 0.02 s)" in message
    assert f"Run the loop at >= {math.ceil(lowest):d} Hz" in message
    assert "or lock joint 'j2s6s200_joint_4'" in message
    with pytest.warns(GainWarning, match="lowered the default rates"):
        ac.BacksteppingGains.for_arm(model, actuator, control_period=1.0 / math.ceil(lowest))
    # Given explicitly or not, the rates do not matter: the period is refused first.
    with pytest.raises(GainError, match="lowest this arm supports"):
        ac.BacksteppingGains.for_arm(model, actuator, control_period=0.02, tracking=5.0)
    ur5 = ac.load_arm("ur5")
    with pytest.raises(
        GainError,
        match=r"a control rate of 40 Hz \(period 0.025 s\) is below the lowest the gain rule "
        r"supports, 50 Hz: .*actuator's lag.*; run the loop at >= 50 Hz\.",
    ):
        ac.BacksteppingGains.for_arm(
            ac.NonMinimalModel(ur5), ac.Actuator.torque_source(6, 20 * math.pi),
            control_period=0.025,
        )  # fmt: skip


@pytest.mark.parametrize(("name", "kind"), [("kinova", "a"), ("kinova", "b"), ("ur5", "a")])
def test_the_lowest_accepted_rate_tracks(name, kind):
    """At the lowest rate the rule names (kinova 59.42 Hz, ur5 50 Hz): no divergence in 5 s.

    RMS e_q over [2.5, 5] s <= 5e-2 rad; measured 1.8e-2 (a) and 2.2e-2 (b) on kinova, 5.7e-3 on
    ur5. 1 % below that rate the rule refuses.
    """
    rate = _lowest_rate(name)
    error, lowered = digital_run(name, kind, rate, duration=5.0)
    assert error <= 5e-2, f"{name} ({kind}) at {rate} Hz: RMS e_q {error:.3g} rad"
    assert "coupling" in [entry[0] for entry in lowered]
    with pytest.raises(GainError, match="is below the lowest"):
        digital_run(name, kind, 0.99 * rate, duration=5.0)


RATE_ARMS = ["paper_2dof", "ur5", "panda", "kinova", "xarm7"]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["a", "b"])
@pytest.mark.parametrize("name", RATE_ARMS)
def test_every_listed_arm_tracks_from_100_hz(name, kind):
    """5 s, no divergence; RMS e_q over [2.5, 5] s <= 5e-3 rad from 250 Hz to 4 kHz, 2.5e-2 at 100.

    At 100 Hz kinova reaches 8.7e-3 (a) and 5.4e-3 (b), xarm7 1.1e-2 and 2.1e-2
    (docs/guide/gains.md).
    """
    for rate, bar in ((100, 2.5e-2), (250, 5e-3), (500, 5e-3), (1000, 5e-3), (4000, 5e-3)):
        error, _ = digital_run(name, kind, rate, duration=5.0)
        assert error <= bar, f"{name} ({kind}) at {rate} Hz: RMS e_q {error:.3g} rad"
