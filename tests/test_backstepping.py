"""Controllers (a) and (b): identities that would catch a wrong equation.

The strongest checks are exact identities along the closed-loop vector field F(t, X) (plant plus
controller state): the derivative of a logged signal along F, taken by a central directional
difference, must equal what the design says it is. z1_dot = -c1 z1 - J+ s holds only if tau_d_dot
is exact and u is (23); the Lyapunov derivative equals the sum of its terms only if the observer,
the adaptation and the error equations are all right.
"""

from __future__ import annotations

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.control.backstepping import (
    ObserverBacksteppingController,
    ObserverInitialState,
    TorqueSensingBacksteppingController,
)
from adaptive_ctrl.control.base import Measurement, Reference
from adaptive_ctrl.control.gains import BacksteppingGains
from adaptive_ctrl.control.lyapunov import gain_condition, lyapunov_terms
from adaptive_ctrl.exceptions import GainError, TrajectoryError
from adaptive_ctrl.model.actuators import Actuator
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.friction import JointFriction
from adaptive_ctrl.model.nonminimal import NonMinimalModel
from adaptive_ctrl.sim.plant import Plant
from adaptive_ctrl.sim.trajectories import FunctionTrajectory, PaperTrajectory, Sinusoids


class ClosedLoop:
    """The closed-loop vector field of a plant and a controller (exact measurements)."""

    def __init__(self, arm, actuator, controller, trajectory, friction=None):
        self.arm, self.controller, self.trajectory = arm, controller, trajectory
        self.friction = JointFriction.none(arm.n) if friction is None else friction
        self.plant = Plant(
            arm,
            actuator,
            damping=self.friction.damping,
            friction=self.friction.coulomb,
            coulomb_velocity=self.friction.velocity_scale,
        )
        self.n = arm.n

    def measurement(self, X):
        n = self.n
        tau = X[2 * n : 3 * n].copy() if self.controller.needs_torque else None
        return Measurement(X[:n].copy(), X[n : 2 * n].copy(), tau)

    def field(self, t, X):
        n = self.n
        ref = Reference.from_trajectory(self.trajectory, t, 3)
        u, xc_dot = self.controller.evaluate(t, X[3 * n :], self.measurement(X), ref)
        return np.concatenate((self.plant.derivative(t, X[: 3 * n], u), xc_dot))

    def signal(self, t, X, name):
        self.field(t, X)
        return np.array(self.controller.signals[name], dtype=float)

    def directional(self, t, X, fun, eps=1e-6):
        """d/dt fun(t, X(t)) along the flow, by a central difference."""
        F = self.field(t, X)
        return (fun(t + eps, X + eps * F) - fun(t - eps, X - eps * F)) / (2 * eps)

    def initial(self, q0, q_dot0=None, tau0=None):
        n = self.n
        q_dot0 = np.zeros(n) if q_dot0 is None else q_dot0
        tau0 = np.zeros(n) if tau0 is None else tau0
        x0 = np.concatenate((q0, q_dot0, tau0))
        ref = Reference.from_trajectory(self.trajectory, 0.0, 3)
        self.controller.reset(0.0, self.measurement(np.concatenate((x0, [0.0]))), ref)
        return np.concatenate((x0, self.controller.state))


def paper_loop(kind="a", plant_friction=None, gains=None, **options):
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    actuator = Actuator.paper()
    cls = ObserverBacksteppingController if kind == "a" else TorqueSensingBacksteppingController
    options.setdefault("observer", "paper")
    controller = cls(
        model,
        actuator,
        BacksteppingGains.paper() if gains is None else gains,
        initial=ObserverInitialState.paper(),
        **options,
    )
    loop = ClosedLoop(arm, actuator, controller, PaperTrajectory(), plant_friction)
    X0 = loop.initial(np.array([1.6 - np.pi / 4, 1 - np.pi / 6]))
    return loop, X0


def _perturbed(loop, X0, rng, scale=0.1):
    X = X0.copy()
    X += rng.normal(scale=scale, size=X.size)
    return X


@pytest.mark.parametrize("kind", ["a", "b"])
def test_z1_dynamics_identity_paper(kind):
    """Along the closed loop, z1_dot = -c1 z1 - J+ s (tau_d_dot exact, u from (23))."""
    loop, X0 = paper_loop(kind)
    ctrl = loop.controller
    rng = np.random.default_rng(0)
    for t in (0.0, 0.7, 3.1):
        X = _perturbed(loop, X0, rng)
        loop.field(t, X)
        z1, s = ctrl.signals["z1"].copy(), ctrl.signals["s"].copy()
        J = ctrl.model.jacobian(X[:2])
        expected = -ctrl.g.c1 @ z1 - np.linalg.pinv(J) @ s
        got = loop.directional(t, X, lambda tt, XX: loop.signal(tt, XX, "z1"))
        assert np.abs(got - expected).max() <= 1e-6 * np.abs(expected).max()


_Z = np.array([0.3, 2.5])  # a weight of z1 in V that is not the paper's identity


@pytest.mark.parametrize("kind", ["a", "b"])
def test_z1_dynamics_identity_with_a_weight(kind):
    """With z1 weighted by Z^-1 in V, (23)'s -J+ s becomes -Z J+ s: z1_dot = -c1 z1 - Z J+ s."""
    gains = BacksteppingGains(**{**BacksteppingGains.paper().to_dict(), "Z": _Z})
    loop, X0 = paper_loop(kind, gains=gains)
    ctrl = loop.controller
    rng = np.random.default_rng(5)
    for t in (0.0, 1.9):
        X = _perturbed(loop, X0, rng)
        loop.field(t, X)
        z1, s = ctrl.signals["z1"].copy(), ctrl.signals["s"].copy()
        J = ctrl.model.jacobian(X[:2])
        expected = -ctrl.g.c1 @ z1 - _Z * (np.linalg.pinv(J) @ s)
        got = loop.directional(t, X, lambda tt, XX: loop.signal(tt, XX, "z1"))
        assert np.abs(got - expected).max() <= 1e-6 * np.abs(expected).max()
        # and it is not the unweighted identity
        unweighted = -ctrl.g.c1 @ z1 - np.linalg.pinv(J) @ s
        assert np.abs(got - unweighted).max() > 1e-3 * np.abs(expected).max()


@pytest.mark.parametrize(
    ("Z", "message"),
    [
        (-1.0, "gain Z must be positive definite"),
        ([1.0, 2.0, 3.0], "gain Z has 3 diagonal entries; it must be 2 x 2"),
        ([[1.0, 0.1], [0.1, 1.0]], "gain Z \\(the weight of z1 in V\\) must be diagonal"),
    ],
)
def test_bad_z_weights_are_refused(Z, message):
    arm = load_arm("paper_2dof")
    with pytest.raises(GainError, match=message):
        gains = BacksteppingGains(**{**BacksteppingGains.paper().to_dict(), "Z": Z})
        ObserverBacksteppingController(NonMinimalModel(arm), Actuator.paper(), gains)


def test_tau_d_dot_is_the_derivative_of_tau_d():
    """The logged tau_d_dot equals the derivative of tau_d along the closed loop."""
    loop, X0 = paper_loop("a")
    rng = np.random.default_rng(1)
    for t in (0.2, 1.3):
        X = _perturbed(loop, X0, rng)
        logged = loop.signal(t, X, "tau_d_dot")
        numeric = loop.directional(t, X, lambda tt, XX: loop.signal(tt, XX, "tau_d"))
        np.testing.assert_allclose(numeric, logged, rtol=1e-6, atol=1e-6 * np.abs(logged).max())


@pytest.mark.parametrize("observer", ["range", "paper"])
@pytest.mark.parametrize("name", ["panda", "ur5", "xarm7"])
def test_z1_identity_3d_arm_full_adaptation_gyroscopic(name, observer):
    """On 3-D arms with all parameters adapted and the gyroscopic extension, tau_d_dot is exact.

    For both observers, with the URDF's friction compensated (xarm7: damping 10, Coulomb 1).
    """
    arm = load_arm(name)
    model = NonMinimalModel(arm)
    actuator = Actuator.torque_source(arm.n, 50.0)
    rng = np.random.default_rng(2)
    nominal = model.true_parameters() * 1.2
    ctrl = ObserverBacksteppingController(
        model,
        actuator,
        BacksteppingGains(K_L=20.0, Gamma1=1e-3),
        adapted="all",
        theta_nominal=nominal,
        gyroscopic=True,
        observer=observer,
    )
    q0 = arm.random_configuration(rng)
    trajectory = Sinusoids(q0, 0.2, 0.3)
    loop = ClosedLoop(arm, actuator, ctrl, trajectory)
    X0 = loop.initial(q0 + 0.05)
    for t in (0.1, 0.9):
        X = X0 + rng.normal(scale=0.05, size=X0.size)
        loop.field(t, X)
        z1, s = ctrl.signals["z1"].copy(), ctrl.signals["s"].copy()
        expected = -ctrl.g.c1 @ z1 - np.linalg.pinv(model.jacobian(X[: arm.n])) @ s
        got = loop.directional(t, X, lambda tt, XX: loop.signal(tt, XX, "z1"))
        assert np.abs(got - expected).max() <= 1e-6 * np.abs(expected).max()


_PLANT_FRICTION = JointFriction([0.3, 0.2], [0.4, 0.25], 0.05)
_BELIEVED_FRICTION = JointFriction([0.2, 0.3], [0.3, 0.3], 0.05)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("observer", ["paper", "range"])
@pytest.mark.parametrize("friction", ["none", "nominal", "adapt"])
def test_lyapunov_derivative_equals_its_terms(observer, friction, weighted):
    """dV/dt along the loop equals the sum of the section-7 terms (planar arm, exact structure).

    For both observer forms, with joint friction in the plant compensated by a wrong nominal
    friction or by the adapted one, and with z1 weighted by Z^-1 in V.
    """
    import types

    plant_friction = None if friction == "none" else _PLANT_FRICTION
    extra = {"Z": _Z} if weighted else {}
    gains = BacksteppingGains(**{**BacksteppingGains.paper().to_dict(), "Gamma_f": 0.5, **extra})
    loop, X0 = paper_loop(
        "a",
        plant_friction,
        gains,
        observer=observer,
        friction=friction,
        friction_nominal=None if friction == "none" else _BELIEVED_FRICTION,
    )
    ctrl = loop.controller
    n = 2

    def run_at(t, X):
        loop.field(t, X)
        signals = {k: np.atleast_1d(v)[None].copy() for k, v in ctrl.signals.items()}
        return types.SimpleNamespace(
            t=np.array([t]),
            q=X[None, :n],
            q_dot=X[None, n : 2 * n],
            tau=X[None, 2 * n : 3 * n],
            signals=signals,
        )

    def terms_at(t, X):
        return lyapunov_terms(run_at(t, X), ctrl, plant_friction=plant_friction)

    rng = np.random.default_rng(3)
    for t in (0.4, 2.2):
        X = _perturbed(loop, X0, rng)
        terms = terms_at(t, X)
        numeric = loop.directional(t, X, lambda tt, XX: terms_at(tt, XX)["V"])
        assert numeric[0] == pytest.approx(terms["V_dot"][0], rel=1e-6)
        # The cross terms are not negligible: the identity is tested, not a trivial sum.
        assert abs(terms["cross_rho"][0]) > 1.0
        if friction != "none":
            assert abs(terms["friction_s"][0]) + abs(terms["friction_vt"][0]) > 1e-3
        if observer == "range":
            # v_hat = J w: the term the paper drops is exactly zero.
            assert abs(terms["vt_Jperp_f"][0]) <= 1e-9 * abs(terms["V_dot"][0])


def test_paper_gains_fail_the_sufficient_condition():
    """The paper's example gains do not satisfy H1 > 0 (the loop converges anyway)."""
    loop, _ = paper_loop("a")
    report = gain_condition(loop.controller, PaperTrajectory(), samples=100)
    assert not report.satisfied
    assert report.attraction_bound == 0.0
    assert report.H1.shape == (6, 6)
    assert 0 < report.k_Jm < report.k_JM
    assert "NOT satisfied" in report.describe()


def test_large_gains_satisfy_the_condition():
    """Gains chosen with K_q K_o1 and K_s large enough relative to F1 make H1 > 0."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    gains = BacksteppingGains(K_L=2.0, K_s=400.0, c1=1.0, K_o1=1.0, K_o2=4000.0, K_q=800.0, P=0.1)
    ctrl = ObserverBacksteppingController(model, Actuator.paper(), gains)
    report = gain_condition(ctrl, PaperTrajectory(), samples=100)
    assert report.satisfied, report.describe()
    assert report.attraction_bound > 0.0


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"K_s": -1.0}, "gain K_s must be positive definite"),
        ({"K_L": np.ones(3)}, "gain K_L has 3 diagonal entries; it must be 2 x 2"),
        ({"K_o2": np.eye(2)}, "gain K_o2 has shape \\(2, 2\\); it must be 12 x 12"),
        ({"K_q": np.array([[1.0, 0.5], [0.0, 1.0]])}, "gain K_q must be symmetric"),
        ({"P": -0.1}, "gain P must be positive definite"),
        ({"Gamma1": [1.0, 2.0, 3.0]}, "gain Gamma1 has 3 diagonal entries; it must be 2 x 2"),
        ({"c1": 0.0}, "gain c1 must be positive definite"),
        ({"K_o1": np.nan}, "gain K_o1 has non-finite entries"),
    ],
)
def test_gain_violations_raise(changes, message):
    """Each gain violation raises GainError naming the gain and what would be right."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    values = BacksteppingGains.paper().to_dict()
    values.update(changes)
    with pytest.raises(GainError, match=message):
        ObserverBacksteppingController(model, Actuator.paper(), BacksteppingGains(**values))


def test_p_must_solve_a_lyapunov_inequality():
    """P with P A + A^T P not negative definite is refused, naming P."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    A = np.array([[-1.0, 10.0], [0.0, -1.0]])
    actuator = Actuator(A, 100.0 * np.eye(2))
    with pytest.raises(GainError, match="gain P must make P A \\+ A\\^T P negative definite"):
        ObserverBacksteppingController(model, actuator, BacksteppingGains(P=1.0))


def test_missing_third_derivative_is_refused():
    """A trajectory without a third derivative is refused with a message that says so."""
    loop, X0 = paper_loop("a")
    traj = FunctionTrajectory(2, lambda t: np.ones(2), lambda t: np.zeros(2), lambda t: np.zeros(2))
    ref = Reference.from_trajectory(traj, 0.0, 2)
    meas = Measurement(X0[:2], X0[2:4])
    with pytest.raises(TrajectoryError, match="needs the third derivative of q_d"):
        loop.controller.reset(0.0, meas, ref)


def test_torque_sensing_needs_a_torque_signal():
    """Controller (b) without a torque measurement raises a SensorError that says what to fit."""
    from adaptive_ctrl.exceptions import SensorError

    loop, X0 = paper_loop("b")
    ref = Reference.from_trajectory(PaperTrajectory(), 0.0, 3)
    with pytest.raises(SensorError, match="fit a torque sensor"):
        loop.controller.evaluate(0.0, X0[6:], Measurement(X0[:2], X0[2:4]), ref)


def test_initial_state_of_the_paper():
    """The paper's initial estimates land in the state: q_hat, v_hat = 1, tau_hat, theta_hat."""
    loop, X0 = paper_loop("a")
    parts = loop.controller.split_state(X0[6:])
    np.testing.assert_allclose(parts["q_hat"], [2.0, 2.0])
    np.testing.assert_allclose(parts["v_hat"], np.ones(12))
    np.testing.assert_allclose(parts["tau_hat"], [-10.0, 5.0])
    np.testing.assert_allclose(parts["theta_hat"], [1.5, 1.3])


def test_actuator_adaptation_needs_gamma2_and_a_torque_signal():
    """adapt_actuator needs Gamma2, applies to (a) only, and makes (a) read a torque sensor."""
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    with pytest.raises(GainError, match="needs the gain Gamma2 of \\(21\\)"):
        ObserverBacksteppingController(model, Actuator.paper(), adapt_actuator=True)
    with pytest.raises(GainError, match="applies to controller \\(a\\) only"):
        TorqueSensingBacksteppingController(
            model, Actuator.paper(), BacksteppingGains(Gamma2=1.0), adapt_actuator=True
        )
    ctrl = ObserverBacksteppingController(
        model, Actuator.paper(), BacksteppingGains(Gamma2=1.0), adapt_actuator=True
    )
    assert ctrl.needs_torque and "theta_a_hat" in ctrl.state_names


def test_actuator_adaptation_is_eq_21():
    """With adapt_actuator, theta_a_hat_dot = Gamma2 Y_a^T P (tau_m - tau_hat) (21).

    D_hat and h_hat come from theta_a_hat, and z1_dot = -c1 z1 - J+ s still holds with D_hat
    moving.
    """
    arm = load_arm("paper_2dof")
    model = NonMinimalModel(arm)
    true_actuator = Actuator.paper()
    believed = Actuator(true_actuator.A, 70.0 * np.eye(2))
    values = BacksteppingGains.paper().to_dict()
    values["Gamma2"] = np.array([3.0, 7.0])
    ctrl = ObserverBacksteppingController(
        model,
        believed,
        BacksteppingGains(**values),
        initial=ObserverInitialState.paper(),
        adapt_actuator=True,
    )
    loop = ClosedLoop(arm, true_actuator, ctrl, PaperTrajectory())
    X0 = loop.initial(np.array([1.6 - np.pi / 4, 1 - np.pi / 6]))
    rng = np.random.default_rng(4)
    X = X0 + rng.normal(scale=0.1, size=X0.size)
    X[-2:] = [85.0, 60.0]  # theta_a_hat, away from the nominal 70
    F = loop.field(0.5, X)
    sig = ctrl.signals
    parts = ctrl.split_state(F[6:])
    tau, tau_hat, u = X[4:6], sig["tau_hat"], sig["u"]
    expected = np.array([3.0, 7.0]) * (u * (0.1 * (tau - tau_hat)))  # Y_a = diag(u), P = 0.1 I
    np.testing.assert_allclose(parts["theta_a_hat"], expected, rtol=1e-12)
    # u solves D_hat u = rate with D_hat = diag(theta_a_hat): tau_hat_dot uses it.
    inj = parts["tau_hat"] - (true_actuator.A @ tau_hat + np.array([85.0, 60.0]) * u)
    np.testing.assert_allclose(
        inj,
        ctrl.g.P_inv @ (np.linalg.pinv(model.jacobian(X[:2])) @ (sig["s"] + sig["v_t"])),
        rtol=1e-9,
        atol=1e-9,
    )
    z1, s = sig["z1"].copy(), sig["s"].copy()
    expected_z1 = -z1 - np.linalg.pinv(model.jacobian(X[:2])) @ s
    got = loop.directional(0.5, X, lambda tt, XX: loop.signal(tt, XX, "z1"))
    assert np.abs(got - expected_z1).max() <= 1e-6 * np.abs(expected_z1).max()


def test_the_gyroscopic_term_is_on_by_default_wherever_it_can_act() -> None:
    """gyroscopic=None: off only where w x (I w) vanishes for the nominal and adapted inertias."""
    from adaptive_ctrl.control.backstepping import gyroscopic_acts

    paper = ac.NonMinimalModel(ac.load_arm("paper_2dof"))
    actuator = ac.Actuator.paper(2)
    masses = ac.ObserverBacksteppingController(paper, actuator, ac.BacksteppingGains.paper())
    assert masses.gyroscopic is False  # planar, principal axes along z: the paper study as it was
    rng = np.random.default_rng(3)
    for _ in range(3):  # the oracle: the term itself is zero there, at any state
        J = paper.jacobian(rng.uniform(-3, 3, 2))
        c = paper.gyroscopic(paper.true_parameters(), J @ rng.standard_normal(2))
        assert np.abs(c).max() == 0.0
    # Adapting the products of inertia lets the estimate tilt the principal axes: then it acts.
    assert gyroscopic_acts(paper, paper.true_parameters(), paper.select("all"))
    panda = ac.NonMinimalModel(ac.load_arm("panda"))
    controller = ac.ObserverBacksteppingController(panda, ac.Actuator.paper(7))
    assert controller.gyroscopic is True
    assert (
        ac.ObserverBacksteppingController(panda, ac.Actuator.paper(7), gyroscopic=False).gyroscopic
        is False
    )
    with pytest.raises(ac.GainError, match="gyroscopic must be True, False or None"):
        ac.ObserverBacksteppingController(panda, ac.Actuator.paper(7), gyroscopic="yes")
