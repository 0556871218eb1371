r"""The Lyapunov function of the paper's design along a simulated run, and its gain condition.

In simulation the truth is known, so the Lyapunov function (33) (docs/theory.md, section 7)

.. math::

    V = \tfrac12 \big( s^T M s + z_1^T Z^{-1} z_1 + \tilde q^T K_q \tilde q
        + \tilde\tau^T P \tilde\tau
        + \tilde v^T M \tilde v + e_q^T e_q + \tilde\theta^T \Gamma_1^{-1} \tilde\theta \big)

and every term of its derivative along the loop can be computed from a run:

.. math::

    \dot V = -s^T K_s s - z_1^T Z^{-1} c_1 z_1 - \tilde q^T K_q K_{o1} \tilde q
             - \tilde v^T K_{o2} \tilde v - \tfrac12 \tilde\tau^T Q \tilde\tau
             - e_q^T K_\Lambda e_q + e_q^T J^+ s
             - s^T \hat M \tfrac{\partial}{\partial q}(v_d - \Lambda e_q) \dot{\tilde q}
             + \tilde v^T J_\perp f + (\text{friction terms}) .

Three details differ from the paper's (36). The cross term carries M_hat, as in the paper's
(31), (36): with the adaptation (20) driven by Y(v_r_dot), M s_dot = -M_tilde v_r_dot - g_tilde
- M_hat (v_r_dot - rho) + ... exactly. The term v_tilde^T J_perp f that the paper drops is kept
(it vanishes exactly with the range observer, whose v_hat lies in the range of J). And joint
friction F in the plant adds two terms, each <= 0 when the controller's friction is the true
one (a monotone law): s_q^T (F_hat(q_dot_r) - F(q_dot)) from the desired torque and
(q_dot - w)^T (F_hat(w) - F(q_dot)) from the observer, w = J+ v_hat. With friction adapted,
V gains 1/2 theta_f_tilde^T Gamma_f^-1 theta_f_tilde, whose derivative turns both terms into
their true-friction form. The identity holds for a planar arm (no gyroscopic term), a known
actuator, and the non-adapted parameters at their true values; it is checked in the tests
against the numerical derivative of V.

:func:`gain_condition` evaluates the sufficient condition H1 > 0 of eq. (32) and the inner
estimate (49) of the region of attraction, with k_Jm and k_JM estimated over the joint range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from ..model.friction import JointFriction

__all__ = ["GainConditionReport", "gain_condition", "lyapunov_terms"]

_TERMS = (
    "s_Ks_s",
    "z1_c1_z1",
    "qt_KqKo1_qt",
    "vt_Ko2_vt",
    "taut_Q_taut",
    "eq_KL_eq",
    "eq_Jp_s",
    "cross_rho",
    "vt_Jperp_f",
    "friction_s",
    "friction_vt",
)


def lyapunov_terms(
    result: Any,
    controller: Any,
    *,
    q_ddot: np.ndarray | None = None,
    plant_friction: JointFriction | None = None,
) -> dict:
    """V(t) and every term of V_dot(t) of section 7 of docs/theory.md, from a run.

    Args:
        result: a Result of a run of controller (a) (signals s, z1, q_t, v_t, e_q, tau_hat,
            theta_hat, d_rho, v_hat logged).
        controller: the controller that ran (its model, gains, adapted subset and friction).
        q_ddot: true joint accelerations (N, n); default from Pinocchio's ABA at the logged
            (q, q_dot, tau) less ``plant_friction``.
        plant_friction: the plant's joint friction (a :class:`~adaptive_ctrl.sim.Plant`'s
            ``damping``, ``friction``, ``coulomb_velocity``); default none.

    Returns:
        A dict of (N,) arrays: ``"V"``, each term of V_dot (``"s_Ks_s"``, ``"z1_c1_z1"``,
        ``"qt_KqKo1_qt"``, ``"vt_Ko2_vt"``, ``"taut_Q_taut"``, ``"eq_KL_eq"``, ``"eq_Jp_s"``,
        ``"cross_rho"``, ``"vt_Jperp_f"``, ``"friction_s"``, ``"friction_vt"``), their sum
        ``"V_dot"``, and ``"V_dot_numeric"`` (np.gradient of V over t) for comparison; each term
        of V itself under ``"V_<part>"``.
    """
    model = controller.model
    g = controller.g
    arm = model.arm
    sig = result.signals
    t = np.asarray(result.t)
    N = t.shape[0]
    theta = model.true_parameters()
    M = model.mass_matrix(theta)  # constant: the true M of the stacked coordinates
    idx = controller.adapted_index
    gamma_inv = np.linalg.inv(g.Gamma1)
    truth = JointFriction.none(arm.n) if plant_friction is None else plant_friction
    adapts_friction = controller.friction_mode == "adapt"
    q, q_dot, tau = (np.asarray(a, dtype=float) for a in (result.q, result.q_dot, result.tau))
    s, z1, q_t, v_t, e_q = (np.asarray(sig[name]) for name in ("s", "z1", "q_t", "v_t", "e_q"))
    tau_t = tau - sig["tau_hat"]
    theta_t = theta[idx] - sig["theta_hat"]

    def quadratic(x: np.ndarray, W: np.ndarray, y: np.ndarray | None = None) -> np.ndarray:
        """x_k^T W y_k for every sample k."""
        return np.einsum("ki,ij,kj->k", x, W, x if y is None else y)

    # Per sample, what Pinocchio and the model's kinematics give: the true acceleration, J, J_dot.
    net = tau - truth.torque(q_dot)
    dim = model.dim
    J = np.empty((N, dim, arm.n))
    J_dot = np.empty((N, dim, arm.n))
    acc = np.empty_like(q) if q_ddot is None else np.asarray(q_ddot, dtype=float)
    data = arm.model.createData()
    for k in range(N):
        J[k], J_dot[k] = model.kinematics(q[k], q_dot[k])
        if q_ddot is None:
            acc[k] = pin.aba(arm.model, data, arm.to_pinocchio(q[k]), q_dot[k], net[k])

    # z1 enters V as 1/2 z1^T Z^-1 z1 (the paper's Z = I; docs/theory.md, section 11).
    Z_inv = np.eye(arm.n) if g.Z is None else np.diag(1.0 / g.Z)
    parts = {
        "s": 0.5 * quadratic(s, M),
        "z1": 0.5 * quadratic(z1, Z_inv),
        "qt": 0.5 * quadratic(q_t, g.K_q),
        "taut": 0.5 * quadratic(tau_t, g.P),
        "vt": 0.5 * quadratic(v_t, M),
        "eq": 0.5 * np.einsum("ki,ki->k", e_q, e_q),
        "theta": 0.5 * quadratic(theta_t, gamma_inv),
        "theta_f": np.zeros(N),
    }
    out = {
        "s_Ks_s": -quadratic(s, g.K_s),
        "z1_c1_z1": -quadratic(z1, Z_inv @ g.c1),
        "qt_KqKo1_qt": -quadratic(q_t, g.K_q @ g.K_o1),
        "vt_Ko2_vt": -quadratic(v_t, g.K_o2),
        "taut_Q_taut": -0.5 * quadratic(tau_t, g.Q),
        "eq_KL_eq": -quadratic(e_q, g.K_L),
        "eq_Jp_s": np.asarray(sig["cross_eq_s"])[:, 0],
    }
    # -s^T M_hat d_rho with M_hat = M(theta_hat(t)): M is linear in theta, so M(theta_hat) x =
    # Y(x) theta_hat - g(theta_hat) = sum_j theta_hat_j (M(e_j) x).
    theta_hat = np.tile(controller.theta_nominal, (N, 1))
    theta_hat[:, idx] = sig["theta_hat"]
    basis = np.eye(model.n_parameters)
    M_of = np.stack([model.mass_matrix(e) for e in basis])  # (p, dim, dim): M(e_j)
    M_hat_d_rho = np.einsum(
        "kj,jab,kb->ka", theta_hat, M_of, np.asarray(sig["d_rho"]), optimize=True
    )
    out["cross_rho"] = -np.einsum("ka,ka->k", s, M_hat_d_rho)
    # v_t^T J_perp f with f = M v_dot + c + g the true generalized force.
    v = np.einsum("kai,ki->ka", J, q_dot)
    v_dot = np.einsum("kai,ki->ka", J, acc) + np.einsum("kai,ki->ka", J_dot, q_dot)
    f = v_dot @ M.T + np.stack([model.gyroscopic(theta, v_k) for v_k in v])
    f += model.gravity_vector(theta)
    JT = J.transpose(0, 2, 1)
    Jp = np.linalg.solve(JT @ J, JT)  # J+ = (J^T J)^-1 J^T, per sample
    JT_f = np.einsum("kia,ka->ki", JT, f)
    f_perp = f - np.einsum("kia,ki->ka", Jp, JT_f)
    out["vt_Jperp_f"] = np.einsum("ka,ka->k", v_t, f_perp)
    # Friction: the desired torque's F_hat(q_dot_r) and the observer's F_hat(w) against the
    # plant's F(q_dot); with adaptation the estimate's share cancels against V_theta_f.
    believed = controller.friction_nominal
    if adapts_friction:
        theta_f_t = truth.parameters - np.asarray(sig["theta_f_hat"])
        parts["theta_f"] = 0.5 * np.einsum(
            "ki,ki->k", theta_f_t, np.linalg.solve(g.Gamma_f, theta_f_t.T).T
        )
        believed = truth
    s_q = np.einsum("kia,ka->ki", Jp, s)
    e_w = np.einsum("kia,ka->ki", Jp, v_t)
    w = q_dot - e_w
    q_dot_r = q_dot - s_q
    F_true = truth.torque(q_dot)
    out["friction_s"] = np.einsum("ki,ki->k", s_q, believed.torque(q_dot_r) - F_true)
    out["friction_vt"] = np.einsum("ki,ki->k", e_w, believed.torque(w) - F_true)
    V = np.sum(list(parts.values()), axis=0)
    result_terms: dict[str, np.ndarray] = {"V": V}
    result_terms.update({f"V_{name}": value for name, value in parts.items()})
    result_terms.update(out)
    result_terms["V_dot"] = np.sum([out[name] for name in _TERMS], axis=0)
    result_terms["V_dot_numeric"] = np.gradient(V, t) if N > 1 else np.zeros(N)
    return result_terms


@dataclass(frozen=True)
class GainConditionReport:
    """The gain condition of eq. (32) and the region-of-attraction estimate (49).

    Attributes:
        k_Jm: estimated lower bound of the smallest singular value of J over the joint range
            (the proof needs ||J+|| <= 1/k_Jm; the paper's Property 1 bounds ||J|| instead).
        k_JM: estimated upper bound of ||J|| and ||J_dot(q, x)|| / ||x|| over the joint range.
        F1: eq. (41).
        H1: the 6 x 6 matrix of eq. (32).
        min_eigenvalue: its smallest eigenvalue; H1 > 0 iff it is positive.
        beta: the constant of ||H2|| <= beta ||e_q|| (eq. (44)).
        gamma1, gamma2, gamma3: the constants of eq. (47).
        attraction_bound: gamma1 lambda(H1)^2 / beta^2, the right side of (49) (0 if H1 is not
            positive definite: the estimate is then empty).
        samples: number of configurations used for the estimates.
    """

    k_Jm: float
    k_JM: float
    F1: float
    H1: np.ndarray
    min_eigenvalue: float
    beta: float
    gamma1: float
    gamma2: float
    gamma3: float
    attraction_bound: float
    samples: int

    @property
    def satisfied(self) -> bool:
        """Whether H1 > 0 (the sufficient condition of Theorem 1's proof)."""
        return self.min_eigenvalue > 0.0

    def initial_level(self, chi0: np.ndarray, theta_tilde0: np.ndarray) -> float:
        """The left side of (49): gamma2 ||chi(0)||^2 + gamma3 ||theta_tilde(0)||^2."""
        return float(self.gamma2 * chi0 @ chi0 + self.gamma3 * theta_tilde0 @ theta_tilde0)

    def describe(self) -> str:
        """A short human-readable report."""
        verdict = "satisfied" if self.satisfied else "NOT satisfied"
        lines = [
            f"Gain condition H1 > 0 (eq. (32)): {verdict}; smallest eigenvalue "
            f"{self.min_eigenvalue:.4g}",
            f"  k_Jm = {self.k_Jm:.4g}, k_JM = {self.k_JM:.4g} (sampled over {self.samples} "
            "configurations), F1 = {:.4g}".format(self.F1),
            f"  beta = {self.beta:.4g}, gamma1 = {self.gamma1:.4g}, gamma2 = {self.gamma2:.4g}, "
            f"gamma3 = {self.gamma3:.4g}",
            f"  region of attraction (49): gamma2 |chi0|^2 + gamma3 |theta_tilde0|^2 <= "
            f"{self.attraction_bound:.4g}",
        ]
        return "\n".join(lines)


def gain_condition(
    controller: Any,
    trajectory: Any,
    *,
    samples: int = 200,
    seed: int = 0,
    t_end: float = 10.0,
) -> GainConditionReport:
    """Evaluate H1 of eq. (32), beta of (44) and the bound (49) for a controller's gains.

    k_Jm and k_JM are sampled over the joint range (uniform configurations within the limits,
    +-pi where unbounded), so they estimate the true extremes from inside: H1 > 0 at these
    estimates is necessary for the condition, not a proof of it.

    Args:
        controller: controller (a) (its model, gains, nominal parameters and initial estimates).
        trajectory: the reference, for max ||q_dot_d|| over [0, t_end].
        samples: number of random configurations.
        seed: their seed.
        t_end: horizon for the bound on ||q_dot_d|| [s].
    """
    model, g = controller.model, controller.g
    arm = model.arm
    rng = np.random.default_rng(seed)
    sigma_min, k_JM = np.inf, 0.0
    for _ in range(samples):
        q = arm.random_configuration(rng)
        J = model.jacobian(q)
        sv = np.linalg.svd(J, compute_uv=False)
        sigma_min = min(sigma_min, float(sv[-1]))
        x = rng.normal(size=arm.n)
        x /= np.linalg.norm(x)
        k_JM = max(k_JM, float(sv[0]), float(np.linalg.norm(model.jacobian_derivative(q, x), 2)))
    k_Jm = sigma_min
    theta = controller.theta_nominal.copy()
    init = controller.initial
    if init.theta_hat is not None:
        theta[controller.adapted_index] = np.asarray(init.theta_hat, dtype=float)
    m_hat_max = float(np.max(np.abs(np.linalg.eigvalsh(model.mass_matrix(theta)))))
    ts = np.linspace(0.0, t_end, 2001)
    qd_max = float(np.max(np.linalg.norm(trajectory.sample(ts, 1)[1], axis=1)))

    def low(a: np.ndarray) -> float:
        return float(np.linalg.eigvals(a).real.min())

    def high(a: np.ndarray) -> float:
        return float(np.linalg.eigvals(a).real.max())

    kl_max, ko1_max = high(g.K_L), high(g.K_o1)
    F1 = k_JM * m_hat_max * (kl_max + qd_max)  # (41)
    inv_kjm = 1.0 / k_Jm
    H1 = np.diag(
        [low(g.K_s), low(g.K_L), low(g.c1), low(g.K_q @ g.K_o1), low(g.K_o2), 0.5 * low(g.Q)]
    )
    H1[0, 1] = H1[1, 0] = -0.5 * inv_kjm
    H1[0, 3] = H1[3, 0] = -0.5 * F1 * ko1_max
    H1[0, 4] = H1[4, 0] = -0.5 * F1 * inv_kjm
    min_eig = float(np.linalg.eigvalsh(H1).min())
    beta = 0.5 * k_JM * m_hat_max * kl_max * float(np.hypot(ko1_max, inv_kjm))  # (44)
    M_true = model.mass_matrix(model.true_parameters())
    m_low = float(np.linalg.eigvalsh(M_true).min())
    m_high = float(np.linalg.eigvalsh(M_true).max())
    kq = np.linalg.eigvalsh(g.K_q)
    pp = np.linalg.eigvalsh(g.P)
    gamma1 = 0.5 * min(m_low, 1.0, float(kq.min()), float(pp.min()))
    gamma2 = 0.5 * max(m_high, 1.0, float(kq.max()), float(pp.max()))
    gamma3 = 0.5 * float(np.linalg.eigvalsh(np.linalg.inv(g.Gamma1)).max())
    bound = gamma1 * min_eig**2 / beta**2 if min_eig > 0 else 0.0
    return GainConditionReport(
        k_Jm=k_Jm,
        k_JM=k_JM,
        F1=F1,
        H1=H1,
        min_eigenvalue=min_eig,
        beta=beta,
        gamma1=gamma1,
        gamma2=gamma2,
        gamma3=gamma3,
        attraction_bound=bound,
        samples=samples,
    )
