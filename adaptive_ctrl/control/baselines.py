r"""Baseline controllers that ignore the actuator dynamics, as practitioners do.

Each computes a joint-torque command tau_cmd from a rigid-body law and turns it into an input by
the actuator's DC-gain inverse, u = -D^-1 A tau_cmd (the input that would hold tau = tau_cmd in
steady state), so that the actuator lag is left to the feedback. With e = q - q_d and
e_dot = q_dot - q_d_dot:

* :class:`PDGravity`: tau_cmd = g_hat(q) - K_p e - K_d e_dot.
* :class:`ComputedTorque`: tau_cmd = M_hat(q) (q_d_ddot - K_d e_dot - K_p e) + n_hat(q, q_dot),
  i.e. one inverse-dynamics (RNEA) call with the believed parameters.
* :class:`SlotineLi`: the classical adaptive law, written on the non-minimal model,

  .. math::

      \dot q_r = \dot q_d - \Lambda e, \quad s = \dot e + \Lambda e, \quad
      \tau_{cmd} = Y_{SL} \hat\theta - K_D s, \quad \dot{\hat\theta} = -\Gamma Y_{SL}^T s,

      Y_{SL}\theta = J^T [ Y(J \ddot q_r + \dot J(q, \dot q) \dot q_r)\theta
                           + Y_c(J \dot q, J \dot q_r)\theta ],

  which is M(q) q_ddot_r + C(q, q_dot) q_dot_r + g(q) with C = J^T M J_dot + J^T C_gyro(J q_dot) J,
  for which M_dot - 2 C is skew-symmetric. Only the adapted columns of Y_SL are estimated; the
  other parameters are held at the believed values. With a perfect torque source,
  V = 1/2 s^T M(q) s + 1/2 theta_tilde^T Gamma^-1 theta_tilde has V_dot = -s^T K_D s <= 0.

Every baseline takes ``theta_hat`` (default ``model.true_parameters()``): the parameters it
believes (for Slotine-Li, the initial estimate and the values of the parameters it does not
adapt). Every baseline also adds the joint friction it believes, ``friction`` (default the arm's
URDF damping and Coulomb friction, :meth:`~adaptive_ctrl.model.JointFriction.of_arm`; pass
``JointFriction.none(n)`` for none): as a feedforward F_hat(q_dot_d) for PD + gravity and computed
torque (at the measured q_dot it would close a loop of gain f_c / v_c through the actuator lag,
unstable on a light wrist), and F_hat(q_dot_r) for Slotine-Li (where it keeps V_dot <= 0 for a
monotone friction law).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike
from scipy.linalg.blas import daxpy as _daxpy

from ..exceptions import GainError, ShapeError
from ..model.actuators import Actuator
from ..model.friction import JointFriction
from ..model.nonminimal import NonMinimalModel
from .base import Controller, Measurement, Reference, check_state

__all__ = ["ComputedTorque", "PDGravity", "SlotineLi"]


def _gain(value: ArrayLike, size: int, name: str) -> np.ndarray:
    """A symmetric positive-definite (size, size) gain; a scalar is scalar * I, a vector diag.

    Raises:
        GainError: wrong shape, non-finite, not symmetric or not positive definite.
    """
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1 and arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise GainError(
            f"gain {name} has shape {arr.shape}; expected a scalar, ({size},) or ({size}, {size})."
        )
    if not np.all(np.isfinite(arr)):
        raise GainError(f"gain {name} has non-finite entries: {arr}.")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise GainError(f"gain {name} must be symmetric; got {arr}.")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    if not eig.min() > 0.0:
        raise GainError(
            f"gain {name} must be positive definite; its eigenvalues are {eig} (smallest "
            f"{eig.min():.6g})."
        )
    arr.setflags(write=False)
    return arr


def _diagonal(gain: np.ndarray) -> np.ndarray | None:
    """The diagonal of a gain when it is diagonal (cheaper products), else ``None``."""
    if np.count_nonzero(gain - np.diag(np.diag(gain))) == 0:
        return np.diag(gain).copy()
    return None


class _RigidBodyBaseline(Controller):
    """What the baselines share: the believed model, the actuator inverse, the gains' repr."""

    reference_order = 2
    needs_torque = False

    def __init__(
        self,
        model: NonMinimalModel,
        actuator: Actuator,
        theta_hat: ArrayLike | None,
        friction: JointFriction | None = None,
    ) -> None:
        super().__init__()
        if actuator.n != model.n:
            raise ShapeError(
                f"the actuator has n = {actuator.n} joints but the model has n = {model.n}."
            )
        self.model = model
        self.actuator = actuator
        self.n = model.n
        theta = model.true_parameters() if theta_hat is None else np.asarray(theta_hat, float)
        self.theta_hat0 = np.array(model.check_parameters(theta, "theta_hat"), dtype=float)
        self.theta_hat0.setflags(write=False)
        self._arm = model.arm
        self.friction = JointFriction.of_arm(model.arm) if friction is None else friction
        if self.friction.n != model.n:
            raise ShapeError(f"friction has {self.friction.n} joints; the arm has {model.n}.")
        self._friction_torque = None if self.friction.is_zero else self.friction.torque
        self._identity_map = not bool(np.any(model.arm.continuous))
        # u = -D^-1 A tau_cmd: one matrix when D is constant (as dc_gain_inverse computes it).
        self._tau_to_u = None if actuator.D is None else np.linalg.solve(actuator.D, -actuator.A)
        # A multiple of the identity: a scalar product gives the same values, cheaper.
        self._tau_to_u_scalar: float | None = None
        if self._tau_to_u is not None:
            d = _diagonal(self._tau_to_u)
            if d is not None and np.all(d == d[0]):
                self._tau_to_u_scalar = float(d[0])

    def _input(self, tau_cmd: np.ndarray, meas: Measurement, t: float) -> np.ndarray:
        if self._tau_to_u_scalar is not None:
            return self._tau_to_u_scalar * tau_cmd
        if self._tau_to_u is not None:
            return self._tau_to_u @ tau_cmd
        return self.actuator.dc_gain_inverse(tau_cmd, meas.q, meas.q_dot, t)

    def _q_pin(self, q: np.ndarray) -> np.ndarray:
        return q if self._identity_map else self._arm.to_pinocchio(q)

    def _gains(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def __repr__(self) -> str:
        def show(g: np.ndarray) -> str:
            d = _diagonal(g)
            if d is not None and np.all(d == d[0]):
                return f"{d[0]:.6g}*I"
            if d is not None:
                return "diag(" + ", ".join(f"{x:.6g}" for x in d) + ")"
            return np.array2string(g, precision=6, separator=", ").replace("\n", "")

        gains = ", ".join(f"{k}={show(v)}" for k, v in self._gains().items())
        return f"{type(self).__name__}({self.model.arm.name!r}, {gains})"


class _PDBaseline(_RigidBodyBaseline):
    """A stateless baseline with gains K_p, K_d and a Pinocchio model of the believed parameters.

    A subclass gives the rigid-body law in :meth:`_torque`; the friction feedforward, the signals
    and the input u = -D^-1 A tau_cmd are added here, the same for every such law.

    Args:
        model: the arm's non-minimal model.
        actuator: the actuator the controller believes (for u = -D^-1 A tau_cmd).
        Kp: position gain K_p, symmetric positive definite n x n (a scalar is Kp * I, a vector
            its diagonal); its unit is the subclass's.
        Kd: velocity gain K_d, same rules.
        theta_hat: the believed parameters (n_parameters,); default the true ones.
        friction: the joint friction believed; default the arm's URDF friction.

    Raises:
        GainError: a gain is not symmetric positive definite n x n (the message names it).
        ShapeError: theta_hat has the wrong size, or the actuator another n.

    Signals: ``"tau_cmd"``, ``"e_q"``.
    """

    def __init__(
        self,
        model: NonMinimalModel,
        actuator: Actuator,
        Kp: ArrayLike,
        Kd: ArrayLike,
        theta_hat: ArrayLike | None = None,
        *,
        friction: JointFriction | None = None,
    ) -> None:
        super().__init__(model, actuator, theta_hat, friction)
        self.Kp = _gain(Kp, self.n, "Kp")
        self.Kd = _gain(Kd, self.n, "Kd")
        self._pin_model = model.pinocchio_model(self.theta_hat0)
        self._pin_data = self._pin_model.createData()
        # Diagonal gains, and scalar ones as (n, -K_d, -K_p): the fast paths of a law.
        self._kp = _diagonal(self.Kp)
        self._kd = _diagonal(self.Kd)
        self._kp_kd: tuple[int, float, float] | None = None
        kp, kd = self._kp, self._kd
        if kp is not None and kd is not None and np.all(kp == kp[0]) and np.all(kd == kd[0]):
            self._kp_kd = (self.n, -float(kd[0]), -float(kp[0]))

    def _gains(self) -> dict[str, np.ndarray]:
        return {"Kp": self.Kp, "Kd": self.Kd}

    def _torque(self, meas: Measurement, ref: Reference, e: np.ndarray) -> np.ndarray:
        """The rigid-body law's tau_cmd at the sample, before friction (e = q - q_d)."""
        raise NotImplementedError

    def evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return u = -D^-1 A (tau_cmd + F_hat(q_d_dot)) and an empty state derivative."""
        e = meas.q - ref.q
        tau_cmd = self._torque(meas, ref, e)
        if self._friction_torque is not None:
            tau_cmd = tau_cmd + self._friction_torque(ref.q_dot)
        self.signals = {"tau_cmd": tau_cmd, "e_q": e}
        scalar = self._tau_to_u_scalar
        if scalar is not None:
            return scalar * tau_cmd, _EMPTY
        return self._input(tau_cmd, meas, t), _EMPTY

    def step(self, t: float, meas: Measurement, ref: Reference, dt: float) -> np.ndarray:
        """Return u at the sample (the controller has no state)."""
        return self.evaluate(t, _EMPTY, meas, ref)[0]


class PDGravity(_PDBaseline):
    """PD control with gravity compensation: tau_cmd = g_hat(q) - K_p e - K_d e_dot.

    Takes the arguments of every PD baseline (``model``, ``actuator``, ``Kp``, ``Kd``,
    ``theta_hat``, ``friction``), raises the same errors and gives the same signals
    (``"tau_cmd"``, ``"e_q"``); only the arm and the parameter layout of ``model`` are used.
    Here K_p is in [N m / rad] and K_d in [N m s / rad].
    """

    name = "PD+gravity"

    def _torque(self, meas: Measurement, ref: Reference, e: np.ndarray) -> np.ndarray:
        """tau_cmd = g_hat(q) - K_p e - K_d e_dot."""
        g_hat = pin.computeGeneralizedGravity(self._pin_model, self._pin_data, self._q_pin(meas.q))
        return g_hat - self.Kp @ e - self.Kd @ (meas.q_dot - ref.q_dot)


class ComputedTorque(_PDBaseline):
    """Computed torque: tau_cmd = M_hat(q) (q_d_ddot - K_d e_dot - K_p e) + n_hat(q, q_dot).

    Evaluated as one RNEA call on ``model.pinocchio_model(theta_hat)`` with the commanded
    acceleration (RNEA(q, q_dot, a) = M(q) a + n(q, q_dot), rotor inertia included). With a
    perfect model and torque source the error obeys e_ddot + K_d e_dot + K_p e = 0.

    Takes the arguments of every PD baseline (``model``, ``actuator``, ``Kp``, ``Kd``,
    ``theta_hat``, ``friction``), raises the same errors and gives the same signals
    (``"tau_cmd"``, ``"e_q"``). Here K_p is in [1/s^2] and K_d in [1/s].
    """

    name = "computed torque"

    def _torque(self, meas: Measurement, ref: Reference, e: np.ndarray) -> np.ndarray:
        """tau_cmd = RNEA_hat(q, q_dot, q_d_ddot - K_d e_dot - K_p e)."""
        q, q_dot = meas.q, meas.q_dot
        e_dot = q_dot - ref.q_dot
        if self._kp_kd is not None:
            # Scalar gains: a = q_d_ddot - K_d e_dot - K_p e by two BLAS axpy (in place).
            n, minus_kd, minus_kp = self._kp_kd
            a = _daxpy(
                e, _daxpy(e_dot, np.array(ref.q_ddot, dtype=float), n, minus_kd), n, minus_kp
            )
        elif self._kp is not None and self._kd is not None:
            a = ref.q_ddot - self._kd * e_dot - self._kp * e
        else:
            a = ref.q_ddot - self.Kd @ e_dot - self.Kp @ e
        q_pin = q if self._identity_map else self._arm.to_pinocchio(q)
        return pin.rnea(self._pin_model, self._pin_data, q_pin, q_dot, a)


class SlotineLi(_RigidBodyBaseline):
    """The Slotine-Li adaptive controller on the non-minimal model (see the module docstring).

    The state is the estimate of the adapted parameters, theta_hat[adapted], advanced by
    forward Euler in :meth:`step` (the adaptation is slow next to a control period).

    Args:
        model: the arm's non-minimal model (J, J_dot, Y, Y_c).
        actuator: the actuator the controller believes (for u = -D^-1 A tau_cmd).
        K_D: the gain on s [N m s / rad], symmetric positive definite n x n (scalar: K_D * I).
        Lambda: the sliding-surface gain [1/s], symmetric positive definite n x n.
        Gamma: the adaptation gain, symmetric positive definite p x p with p the number of
            adapted parameters (a scalar is Gamma * I, a vector its diagonal).
        adapted: the parameters to adapt: ``"masses"``, ``"all"``, another keyword of
            :meth:`~adaptive_ctrl.model.NonMinimalModel.select`, or a list of names.
        theta_hat: the initial estimate and the values of the non-adapted parameters
            (n_parameters,); default the true ones.

    Attributes:
        adapted_index: indices of the adapted parameters in theta.
        adapted_names: their names.

    Raises:
        GainError: a gain is not symmetric positive definite of its size (the message names it).
        ShapeError: theta_hat has the wrong size, or the actuator another n.
        ParameterError: an unknown ``adapted`` keyword or name.

    Signals: ``"tau_cmd"``, ``"e_q"``, ``"s"``, ``"theta_hat"`` (the adapted entries) and
    ``"V"`` = 1/2 s^T M(q) s + 1/2 theta_tilde^T Gamma^-1 theta_tilde, evaluated with the model's
    true parameters (M(q) = J^T M(theta) J, theta_tilde = theta_hat - theta on the adapted set).
    """

    name = "Slotine-Li"

    def __init__(
        self,
        model: NonMinimalModel,
        actuator: Actuator,
        K_D: ArrayLike,
        Lambda: ArrayLike,
        Gamma: ArrayLike,
        adapted: str | Sequence[str] = "masses",
        theta_hat: ArrayLike | None = None,
        *,
        friction: JointFriction | None = None,
    ) -> None:
        super().__init__(model, actuator, theta_hat, friction)
        self.adapted_index = model.select(adapted)
        self.adapted_names = tuple(model.parameter_names[i] for i in self.adapted_index)
        p = int(self.adapted_index.size)
        if p == 0:
            raise GainError(f"adapted={adapted!r} selects no parameter: nothing to adapt.")
        self.adapted = adapted if isinstance(adapted, str) else tuple(adapted)
        self.K_D = _gain(K_D, self.n, "K_D")
        self.Lambda = _gain(Lambda, self.n, "Lambda")
        self.Gamma = _gain(Gamma, p, "Gamma")
        self._Gamma_inv = np.linalg.inv(self.Gamma)
        self._state_parts = {"theta_hat": slice(0, p)}
        names = model.parameter_names
        self._adapts_inertia = any(
            not names[i].endswith((".mass", ".armature")) for i in self.adapted_index
        )
        # Rotational inertias I_i (body axes), fixed when no inertia entry is adapted.
        self._tensors = model.inertia(self.theta_hat0).blocks[self.n :].copy()
        self._theta_true = model.true_parameters()
        self._M_true = model.inertia(self._theta_true)

    def _gyroscopic(self, v: np.ndarray, v_r: np.ndarray) -> np.ndarray:
        """C(v) v_r = col[0, w_r,i x (I_i w_i), 0] with the believed I_i (dim,).

        The same as ``model.gyroscopic(theta_hat, v, v_r)``, written out (numpy's cross is slow
        on short vectors).
        """
        n = self.n
        w = v[3 * n : 6 * n].reshape(n, 3)
        y = v_r[3 * n : 6 * n].reshape(n, 3)
        Iw = np.matmul(self._tensors, w[:, :, None])[:, :, 0]
        out = np.zeros(v.shape[0])
        out[3 * n : 6 * n] = (y[:, _C1] * Iw[:, _C2] - y[:, _C2] * Iw[:, _C1]).reshape(-1)
        return out

    def _gains(self) -> dict[str, np.ndarray]:
        return {"K_D": self.K_D, "Lambda": self.Lambda, "Gamma": self.Gamma}

    def step(self, t: float, meas: Measurement, ref: Reference, dt: float) -> np.ndarray:
        """Return u at the sample, then step theta_hat by forward Euler (after a reset only)."""
        check_state(self.state, self._state_parts)
        return super().step(t, meas, ref, dt)

    def initial_state(self, t0: float, meas: Measurement, ref: Reference) -> np.ndarray:
        """The initial estimate theta_hat[adapted]."""
        return self.theta_hat0[self.adapted_index].copy()

    def regressor(
        self, q: np.ndarray, q_dot: np.ndarray, q_dot_r: np.ndarray, q_ddot_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Y_SL (n, n_parameters) with Y_SL theta = M q_ddot_r + C q_dot_r + g, and J.

        Args:
            q: joint positions (n,).
            q_dot: joint velocities (n,).
            q_dot_r: reference velocity (n,).
            q_ddot_r: reference acceleration (n,).

        Returns:
            (Y_SL, J).
        """
        model = self.model
        J, J_dot = model.kinematics(q, q_dot)
        a = J @ q_ddot_r + J_dot @ q_dot_r
        Y = model.regressor(a) + model.gyroscopic_regressor(J @ q_dot, J @ q_dot_r)
        return J.T @ Y, J

    def evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return u = -D^-1 A (Y_SL theta_hat - K_D s) and theta_hat_dot = -Gamma Y_SL^T s."""
        check_state(x_c, self._state_parts, "x_c")
        q, q_dot = meas.q, meas.q_dot
        e = q - ref.q
        e_dot = q_dot - ref.q_dot
        q_dot_r = ref.q_dot - self.Lambda @ e
        q_ddot_r = ref.q_ddot - self.Lambda @ e_dot
        s = e_dot + self.Lambda @ e
        model = self.model
        idx = self.adapted_index
        theta = np.array(self.theta_hat0)
        theta[idx] = x_c
        J, J_dot = model.kinematics(q, q_dot)
        v = J @ q_dot
        v_r = J @ q_dot_r
        Y = model.regressor(J @ q_ddot_r + J_dot @ q_dot_r)
        if self._adapts_inertia:
            Y = Y + model.gyroscopic_regressor(v, v_r)
            f = Y @ theta
        else:
            # The gyroscopic columns of the adapted parameters (masses, armature) are zero, and
            # the rotational inertias are the fixed believed ones: C(v) v_r directly.
            f = Y @ theta + self._gyroscopic(v, v_r)
        tau_cmd = J.T @ f - self.K_D @ s
        if self._friction_torque is not None:
            tau_cmd = tau_cmd + self._friction_torque(q_dot_r)
        theta_hat_dot = -self.Gamma @ ((J.T @ Y[:, idx]).T @ s)
        theta_t = x_c - self._theta_true[self.adapted_index]
        M_s = J.T @ self._M_true.dot(J @ s)
        V = 0.5 * s @ M_s + 0.5 * theta_t @ self._Gamma_inv @ theta_t
        self.signals = {
            "tau_cmd": tau_cmd,
            "e_q": e,
            "s": s,
            "theta_hat": np.array(x_c, dtype=float),
            "V": np.array(V),
        }
        return self._input(tau_cmd, meas, t), theta_hat_dot


_C1 = np.array([1, 2, 0])
_C2 = np.array([2, 0, 1])
_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)
