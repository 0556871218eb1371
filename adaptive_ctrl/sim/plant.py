r"""The true system: the rigid-body arm driven through its actuators.

The plant state is x = [q, q_dot, tau] (3n,): the joint coordinates q [rad or m] (the user's n
coordinates, see :mod:`adaptive_ctrl.model.arm`), the joint velocities q_dot and the actuator
torques tau [N m]. Its vector field is

.. math::

    \dot q = \dot q, \qquad
    \ddot q = \mathrm{ABA}(q, \dot q, \tau_{net}), \qquad
    \dot\tau = A \tau + D(q, \dot q, t) u + h(q, \dot q, t),

    \tau_{net} = \tau - b \odot \dot q - f_c \odot \tanh(\dot q / v_c),

with ABA Pinocchio's articulated-body algorithm (rotor inertia, ``model.armature``, included), b
the viscous damping, f_c the Coulomb friction smoothed over the velocity scale v_c, and the
actuator of :mod:`adaptive_ctrl.model.actuators`. Pinocchio's ABA ignores the URDF's ``<dynamics>``
damping and friction; the plant applies them here.

Integrating q with q_dot directly is manifold-correct for every supported joint: a continuous
joint's coordinate is its angle, and Pinocchio sees (cos q, sin q) through
:meth:`~adaptive_ctrl.model.Arm.to_pinocchio`.

A :class:`Payload` adds a mass to the last body from a given time on: the plant keeps two
Pinocchio models, before and after, and picks one by t.

:class:`PlantProtocol` is what :func:`~adaptive_ctrl.sim.simulate` asks of any plant in its
digital loop (the built-in :class:`Plant`, :class:`~adaptive_ctrl.sim.MujocoPlant`, or
a user's own simulator): its n, its actuator, ``advance`` over one control period, ``describe``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.blas import daxpy as _daxpy, dcopy as _dcopy

from ..exceptions import ShapeError, SimulationError
from ..model.actuators import Actuator
from ..model.arm import Arm
from ..model.friction import JointFriction

__all__ = ["Payload", "Plant", "PlantProtocol", "rk4"]

FloatArray = NDArray[np.floating[Any]]
VectorField = Callable[[float, FloatArray], FloatArray]
"""A right-hand side f(t, x) -> x_dot."""

# Pinocchio's ABA gives the same joint accelerations in both conventions (to round-off); the
# WORLD one is about 10 % faster on serial arms.
_ABA_CONVENTION = pin.Convention.WORLD


@functools.cache
def _rk4_stages() -> tuple[Any, Any] | None:
    """The compiled RK4 stage arithmetic (``_rk4_kernel.py``), imported on first use.

    ``None`` where numba cannot be imported.
    """
    try:
        from . import _rk4_kernel
    except ImportError:
        return None
    return _rk4_kernel.rk4_stage, _rk4_kernel.rk4_finish


_DEFAULT_IVP_OPTIONS: dict[str, Any] = {"method": "DOP853", "rtol": 1e-10, "atol": 1e-12}


def rk4(f: VectorField, t0: float, x0: ArrayLike, dt: float, steps: int) -> FloatArray:
    """Integrate x_dot = f(t, x) by ``steps`` fixed steps of the classical Runge-Kutta method.

    The stage sums use BLAS ``daxpy`` (about three times cheaper than numpy expressions on the
    small vectors of an arm), so f must return a float64 vector of the state's size; it may be
    a new array each call or the same buffer only if it is not reused across stages.

    Args:
        f: the right-hand side f(t, x) -> x_dot, a new float64 array of shape x.shape.
        t0: initial time [s].
        x0: initial state (1-D).
        dt: step [s].
        steps: number of steps.

    Returns:
        The state at t0 + steps * dt (a new array).
    """
    x = np.array(x0, dtype=np.float64)
    half = 0.5 * dt
    third = dt / 3.0
    sixth = dt / 6.0
    axpy = _daxpy  # y <- a x + y, in place on y (positional: f2py's keywords cost more)
    m = x.shape[0]
    for i in range(steps):
        t = t0 + i * dt
        t_half = t + half
        k1 = f(t, x)
        k2 = f(t_half, axpy(k1, x.copy(), m, half))
        k3 = f(t_half, axpy(k2, x.copy(), m, half))
        k4 = f(t + dt, axpy(k3, x.copy(), m, dt))
        axpy(k1, x, m, sixth)
        axpy(k2, x, m, third)
        axpy(k3, x, m, third)
        axpy(k4, x, m, sixth)
    return x


@dataclass(frozen=True)
class Payload:
    """A rigid mass fixed to the arm's last body from a time on (a grasped object).

    Attributes:
        mass: its mass [kg], > 0.
        com: its centre of mass in the frame of the last joint (the last body's frame) [m].
        inertia: its rotational inertia about its CoM, in that frame [kg m^2]: ``None`` for a
            point mass, a (3,) diagonal or a symmetric positive semi-definite (3, 3) matrix.
        time: when it is attached [s]; 0 means from the start.

    Raises:
        SimulationError: a non-positive or non-finite mass, a non-finite time, or an inertia
            that is not symmetric positive semi-definite.
        ShapeError: com is not 3 numbers, or inertia is not (3,) or (3, 3).
    """

    mass: float
    com: Sequence[float] = (0.0, 0.0, 0.0)
    inertia: ArrayLike | None = None
    time: float = 0.0

    def __post_init__(self) -> None:
        mass = float(self.mass)
        if not (np.isfinite(mass) and mass > 0.0):
            raise SimulationError(f"Payload.mass must be positive and finite [kg]; got {mass}.")
        com = np.array(self.com, dtype=float)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ShapeError(f"Payload.com must be 3 finite numbers [m]; got {self.com!r}.")
        time = float(self.time)
        if not np.isfinite(time):
            raise SimulationError(f"Payload.time must be finite [s]; got {time}.")
        inertia = np.zeros((3, 3)) if self.inertia is None else np.array(self.inertia, float)
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        if inertia.shape != (3, 3):
            raise ShapeError(
                f"Payload.inertia must be None, (3,) or (3, 3) [kg m^2]; got shape {inertia.shape}."
            )
        if not np.all(np.isfinite(inertia)) or not np.allclose(inertia, inertia.T, atol=1e-12):
            raise SimulationError(f"Payload.inertia must be finite and symmetric; got {inertia}.")
        if np.linalg.eigvalsh(inertia).min() < -1e-12 * max(1.0, np.abs(inertia).max()):
            raise SimulationError(
                f"Payload.inertia must be positive semi-definite; eigenvalues "
                f"{np.linalg.eigvalsh(inertia)}."
            )
        com.setflags(write=False)
        inertia.setflags(write=False)
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)
        object.__setattr__(self, "time", time)

    def spatial_inertia(self) -> pin.Inertia:
        """The payload as a Pinocchio spatial inertia in the last body's frame."""
        return pin.Inertia(self.mass, np.array(self.com), np.array(self.inertia))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description."""
        return {
            "mass": self.mass,
            "com": [float(c) for c in np.asarray(self.com)],
            "inertia": np.asarray(self.inertia).tolist(),
            "time": self.time,
        }


@runtime_checkable
class PlantProtocol(Protocol):
    """What the digital loop of :func:`~adaptive_ctrl.sim.simulate` needs of a plant.

    The plant state is x = [q, q_dot, tau] (3n,): the arm's n joint coordinates in its joint
    order, their velocities and the actuator torques. Each control period the loop calls
    ``advance(t_k, x_k, u_k, T, substeps)`` with the state it last got back and logs, measures
    and checks what it returns; it never writes a plant's internals. :class:`Plant` and
    :class:`~adaptive_ctrl.sim.MujocoPlant` meet it; so can any external simulator
    wrapped in a class with these members.

    Attributes:
        n: number of joints.
        actuator: the true actuator (``simulate`` checks that it is the one it was given, and
            saturates u with it).
    """

    n: int
    actuator: Actuator

    def advance(
        self, t0: float, x0: FloatArray, u: FloatArray, dt: float, substeps: int | None = None
    ) -> FloatArray:
        """The state at t0 + dt from x0 at t0 with the input u (n,) held.

        Args:
            t0: initial time [s].
            x0: state at t0 [q, q_dot, tau] (3n,).
            u: the held input (n,) (``simulate`` passes it saturated).
            dt: interval [s].
            substeps: integration steps over dt as ``simulate(substeps=...)`` asks, or
                ``None`` for the plant's own choice.

        Returns:
            The state at t0 + dt (3n,), a new array. A non-finite entry, or one past
            ``simulate``'s ``max_state``, ends the run with ``SimulationDiverged``; the plant
            may also raise ``SimulationDiverged`` itself (``simulate`` adds the partial run).
        """
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description, stored in the Result's ``settings["plant"]``."""
        ...


def _urdf_of(arm: Arm) -> str | None:
    """The resolved path of the arm's URDF (the true arm's, in a plant's description)."""
    return None if arm.urdf_path is None else str(Path(arm.urdf_path).resolve())


def _per_joint(value: ArrayLike | None, default: np.ndarray, n: int, what: str) -> FloatArray:
    arr = np.array(default if value is None else value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ShapeError(f"{what} has shape {arr.shape}; expected a scalar or shape ({n},).")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise SimulationError(f"{what} must be finite and >= 0; got {arr}.")
    arr.setflags(write=False)
    return arr


def joint_terms(
    arm: Arm, actuator: Actuator, damping: ArrayLike | None, friction: ArrayLike | None
) -> tuple[int, FloatArray, FloatArray]:
    """A plant's n and its per-joint damping and Coulomb friction (default the URDF's).

    Raises:
        ShapeError: the actuator drives another number of joints than the arm has, or a
            damping or friction is not a scalar or (n,).
    """
    n = arm.n
    if actuator.n != n:
        raise ShapeError(
            f"the actuator has n = {actuator.n} joints but arm '{arm.name}' has n = {n}."
        )
    return (
        n,
        _per_joint(damping, arm.damping, n, "damping"),
        _per_joint(friction, arm.friction, n, "friction"),
    )


class Plant:
    """The true arm (Pinocchio ABA) with its actuator states; see the module docstring.

    Args:
        arm: the arm.
        actuator: the true actuator (n joints).
        damping: viscous joint damping b [N m s/rad], a scalar or (n,); ``None`` uses the
            URDF's ``<dynamics damping>`` (``arm.damping``).
        friction: Coulomb joint friction f_c [N m], a scalar or (n,); ``None`` uses the URDF's
            ``<dynamics friction>`` (``arm.friction``).
        coulomb_velocity: velocity scale v_c of the smooth Coulomb law f_c tanh(q_dot / v_c)
            [rad/s], > 0.
        payload: a mass added to the last body from ``payload.time`` on, or ``None``.

    Attributes:
        arm: the arm.
        actuator: the actuator.
        n: number of joints.
        damping: (n,) viscous damping [N m s/rad].
        friction: (n,) Coulomb friction [N m].
        coulomb_velocity: v_c [rad/s].
        joint_friction: the same law as a :class:`~adaptive_ctrl.model.JointFriction`.
        payload: the payload or ``None``.
        model: the Pinocchio model before the payload (the arm's own model).
        model_with_payload: the model after the payload is attached (``None`` without payload).

    Raises:
        ShapeError: the actuator's n differs from the arm's, or damping/friction has a bad shape.
        SimulationError: negative damping or friction, or a non-positive coulomb_velocity.
    """

    def __init__(
        self,
        arm: Arm,
        actuator: Actuator,
        *,
        damping: ArrayLike | None = None,
        friction: ArrayLike | None = None,
        coulomb_velocity: float = 1e-2,
        payload: Payload | None = None,
    ) -> None:
        n, self.damping, self.friction = joint_terms(arm, actuator, damping, friction)
        self.arm = arm
        self.actuator = actuator
        self.n = n
        v_c = float(coulomb_velocity)
        if not (np.isfinite(v_c) and v_c > 0.0):
            raise SimulationError(f"coulomb_velocity must be positive [rad/s]; got {v_c}.")
        self.coulomb_velocity = v_c
        self.joint_friction = JointFriction(self.damping, self.friction, v_c)
        if payload is not None and not isinstance(payload, Payload):
            raise SimulationError(f"payload must be a Payload or None; got {payload!r}.")
        self.payload = payload
        self.model: pin.Model = pin.Model(arm.model)
        self._data = self.model.createData()
        self.model_with_payload: pin.Model | None = None
        self._data_after: Any = None
        self._t_payload = np.inf
        if payload is not None:
            after = pin.Model(arm.model)
            last = after.njoints - 1
            after.inertias[last] = after.inertias[last] + payload.spatial_inertia()
            self.model_with_payload = after
            self._data_after = after.createData()
            self._t_payload = payload.time
        self._has_damping = bool(np.any(self.damping))
        self._has_friction = bool(np.any(self.friction))
        self._identity_map = not bool(np.any(arm.continuous))
        damping_arr = self.damping
        uniform = bool(np.all(damping_arr == damping_arr[0]))
        # Everything the hot path needs, unpacked once per held input (see held_input).
        self._hot = (
            n,
            2 * n,
            self.model,
            self._data,
            self.model_with_payload,
            self._data_after,
            self._t_payload,
            self._has_damping,
            -float(damping_arr[0]) if uniform else None,
            damping_arr,
            self._has_friction,
            self.friction,
            self.coulomb_velocity,
            None if self._identity_map else arm.to_pinocchio,
            _fast_actuator_terms(actuator),
        )
        self._linear = _linear_terms(n, damping_arr, _fast_actuator_terms(actuator))
        # Stiff joint friction (a light wrist with URDF damping): the fastest friction rate at
        # the neutral pose decides whether rk4_applied steps implicitly.
        self.friction_rate = 0.0
        if self._has_damping or self._has_friction:
            q0 = arm.to_pinocchio(arm.neutral())
            M_inv = pin.computeMinverse(self.model, self._data, q0)
            slope = self.joint_friction.slope(np.zeros(n))  # the steepest: at rest
            self.friction_rate = float(np.max(slope * np.diag(M_inv)))
        # RK4 with the held-input field written out (see rk4_applied): the linear case without
        # friction, angle map or payload.
        self._rk4_inline: tuple[Any, ...] | None = None
        if (
            self._linear is not None
            and not self._has_friction
            and self._identity_map
            and payload is None
        ):
            W, D_rows, h0_rows, _ = self._linear
            # Work buffers of rk4_applied, with their views made once: the state, the stage
            # state (q and q_dot views for ABA), and the four stage products z (net torque
            # views). A plant is not re-entrant anyway (it owns one Pinocchio data).
            X, S = np.zeros(3 * n), np.zeros(3 * n)
            Z = np.zeros((4, 4 * n))
            self._rk4_inline = (
                n, np.ascontiguousarray(W), D_rows.dot, h0_rows, self.model, self._data,
                X, S, S[:n], S[n : 2 * n], Z, tuple(Z[k, 3 * n :] for k in range(4)),
            )  # fmt: skip

    # -- layout ---------------------------------------------------------------------------------
    @property
    def state_size(self) -> int:
        """Size of the plant state x = [q, q_dot, tau]: 3n."""
        return 3 * self.n

    def split(self, x: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Views (q, q_dot, tau) of a plant state x (3n,)."""
        x = np.asarray(x, dtype=float)
        n = self.n
        return x[:n], x[n : 2 * n], x[2 * n :]

    def state(self, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike) -> FloatArray:
        """The plant state x = [q, q_dot, tau] (3n,), checking shapes.

        Raises:
            ShapeError: a part is not (n,).
        """
        parts = []
        for name, value in (("q", q), ("q_dot", q_dot), ("tau", tau)):
            arr = np.asarray(value, dtype=float)
            if arr.shape != (self.n,):
                raise ShapeError(f"{name} has shape {arr.shape}; expected ({self.n},).")
            parts.append(arr)
        return np.concatenate(parts)

    def model_at(self, t: float) -> pin.Model:
        """The Pinocchio model in force at time t [s] (with the payload from its time on)."""
        if t >= self._t_payload and self.model_with_payload is not None:
            return self.model_with_payload
        return self.model

    # -- dynamics -------------------------------------------------------------------------------
    def joint_torque(self, q_dot: FloatArray, tau: FloatArray) -> FloatArray:
        """The net joint torque tau - b q_dot - f_c tanh(q_dot / v_c) [N m]."""
        if not (self._has_damping or self._has_friction):
            return np.array(tau, dtype=float)
        return tau - self.joint_friction.torque(q_dot)

    def acceleration(
        self, t: float, q: FloatArray, q_dot: FloatArray, tau: FloatArray
    ) -> FloatArray:
        """The joint accelerations q_ddot [rad/s^2] under actuator torques tau at time t."""
        if t >= self._t_payload:
            model, data = self.model_with_payload, self._data_after
        else:
            model, data = self.model, self._data
        q_pin = q if self._identity_map else self.arm.to_pinocchio(q)
        return pin.aba(model, data, q_pin, q_dot, self.joint_torque(q_dot, tau), _ABA_CONVENTION)

    def derivative(self, t: float, x: FloatArray, u: FloatArray) -> FloatArray:
        """The plant vector field x_dot = [q_dot, q_ddot, tau_dot] (3n,).

        Args:
            t: time [s].
            x: state [q, q_dot, tau] (3n,).
            u: actuator input (n,) [unit of u] (saturated by the actuator).

        Returns:
            x_dot (3n,), a new array.
        """
        n = self.n
        q, q_dot, tau = x[:n], x[n : 2 * n], x[2 * n :]
        q_ddot = self.acceleration(t, q, q_dot, tau)
        tau_dot = self.actuator.tau_dot(tau, u, q, q_dot, t)
        return np.concatenate((q_dot, q_ddot, tau_dot))

    def held_input(self, u: ArrayLike) -> VectorField:
        """The vector field f(t, x) with the input u held constant (zero-order hold).

        This is the simulator's hot path: one ABA and a few numpy operations per call. For an
        actuator whose D is constant and whose drift is h_0 + H_v q_dot, every linear term of
        the vector field is one matrix-vector product, z = W x + c with

            z = [q_dot,  0,  A tau + H_v q_dot + D sat(u) + h_0,  tau - b q_dot]

        (x_dot with its q_ddot block still to fill, then the net torque before friction), and
        c, which holds D sat(u) + h_0, is computed once here instead of at every call.

        Args:
            u: the held input (n,) [unit of u].

        Returns:
            f(t, x) -> x_dot (3n,), equal to :meth:`derivative` (t, x, u).
        """
        fast = self._linear
        if fast is None:
            return self._held_input_general(u)
        W, D_rows, h0_rows, saturate = fast
        c = D_rows.dot(saturate(u))  # [0, 0, D sat(u), 0] (4n,), constant while u is held
        if h0_rows is not None:
            c += h0_rows
        (n, n2, model, data, after, data_after, t_payload, _, _, _, has_friction, friction,
         v_c, to_pin, _) = self._hot  # fmt: skip
        n3 = n + n2
        aba = pin.aba
        conv = _ABA_CONVENTION
        m = 4 * n
        dot = W.dot
        axpy = _daxpy  # positional arguments: the f2py keyword path costs more than the call
        copy = _dcopy
        tanh = np.tanh

        if not has_friction and to_pin is None and t_payload == np.inf:

            def f(t: float, x: FloatArray) -> FloatArray:
                z = dot(x)
                axpy(c, z, m, 1.0)  # z += c
                copy(aba(model, data, x[:n], x[n:n2], z[n3:], conv), z, n, 0, 1, n, 1)
                return z[:n3]

            return f

        def f_general(t: float, x: FloatArray) -> FloatArray:
            z = dot(x)
            z += c
            q_dot = x[n:n2]
            net = z[n3:]
            if has_friction:
                net = net - friction * tanh(q_dot / v_c)
            q = x[:n]
            q_pin = q if to_pin is None else to_pin(q)
            if t >= t_payload:
                z[n:n2] = aba(after, data_after, q_pin, q_dot, net, conv)
            else:
                z[n:n2] = aba(model, data, q_pin, q_dot, net, conv)
            return z[:n3]

        return f_general

    def _held_input_general(self, u: ArrayLike) -> VectorField:
        """:meth:`held_input` for an actuator whose D or drift depends on the state."""
        (n, n2, model, data, after, data_after, t_payload, has_damping, d_scalar, damping,
         has_friction, friction, v_c, to_pin, _) = self._hot  # fmt: skip
        aba = pin.aba
        conv = _ABA_CONVENTION
        axpy = _daxpy  # y <- a x + y in place: cheaper than numpy on short vectors
        concatenate = np.concatenate
        tanh = np.tanh
        u = np.array(u, dtype=float)
        tau_dot_fn = self.actuator.tau_dot

        def f(t: float, x: FloatArray) -> FloatArray:
            q = x[:n]
            q_dot = x[n:n2]
            tau = x[n2:]
            net = tau
            if has_damping:
                if d_scalar is not None:
                    net = axpy(q_dot, tau.copy(), a=d_scalar)
                else:
                    net = tau - damping * q_dot
            if has_friction:
                net = net - friction * tanh(q_dot / v_c)
            q_pin = q if to_pin is None else to_pin(q)
            if t >= t_payload:
                q_ddot = aba(after, data_after, q_pin, q_dot, net, conv)
            else:
                q_ddot = aba(model, data, q_pin, q_dot, net, conv)
            tau_dot = tau_dot_fn(tau, u, q, q_dot, t)
            return concatenate((q_dot, q_ddot, tau_dot))

        return f

    def rk4_applied(
        self, t0: float, x0: FloatArray, u: FloatArray, dt: float, steps: int
    ) -> FloatArray:
        """``rk4(self.held_input(u), t0, x0, dt, steps)`` for an input u already saturated.

        The same operations (saturation is idempotent), with the vector field written out when
        the plant allows it (a linear actuator of constant D, no friction, no angle map, no
        payload): the arithmetic between the four ``pin.aba`` calls of a step is compiled
        (``_rk4_kernel.py``), so the result equals ``rk4``'s to round-off, not bit for bit.

        Args:
            t0: initial time [s].
            x0: initial state (3n,), float64.
            u: the applied input (n,), ``actuator.saturate`` already applied.
            dt: step [s].
            steps: number of RK4 steps.

        Returns:
            The state at t0 + steps * dt (a new array).
        """
        if self.friction_is_stiff(dt):
            return self._rosenbrock(t0, x0, u, dt, steps)
        inline = self._rk4_inline
        if inline is None:
            return rk4(self.held_input(u), t0, x0, dt, steps)
        kernel = _rk4_stages()
        if kernel is None:  # no numba: the same RK4 through the generic vector field
            return rk4(self.held_input(u), t0, x0, dt, steps)
        stage, finish = kernel
        n, W, input_dot, h0_rows, model, data, X, S, Sq, Sv, Z, nets = inline
        c = input_dot(u)  # [0, 0, D u, 0] (4n,): see held_input
        if h0_rows is not None:
            c += h0_rows
        aba = pin.aba
        conv = _ABA_CONVENTION
        X[:] = x0
        q_ddot = X  # unused at stage 0
        for _ in range(steps):
            for k in range(4):
                stage(k, W, c, X, S, Z, q_ddot, dt, n)
                q_ddot = aba(model, data, Sq, Sv, nets[k], conv)
            finish(X, Z, q_ddot, dt, n)
        return X.copy()

    def advance(
        self, t0: float, x0: FloatArray, u: FloatArray, dt: float, substeps: int | None = None
    ) -> FloatArray:
        """The state at t0 + dt with u held, by :meth:`rk4_applied` (the :class:`PlantProtocol`).

        Args:
            t0: initial time [s].
            x0: initial state (3n,).
            u: the held input (n,), saturated here by the actuator.
            dt: interval [s].
            substeps: RK4 steps over dt; ``None`` takes the fewest that keep RK4 stable on the
                actuator, dt |lambda_max(A)| / substeps <= 2 (``simulate``'s default).

        Returns:
            The state at t0 + dt (3n,), a new array.
        """
        if substeps is None:
            fastest = float(np.max(np.abs(self.actuator.eigenvalues)))
            substeps = max(1, math.ceil(dt * fastest / 2.0))
        x0 = np.asarray(x0, dtype=np.float64)
        return self.rk4_applied(t0, x0, self.actuator.saturate(u), dt / substeps, substeps)

    def friction_is_stiff(self, dt: float) -> bool:
        """Whether the joint friction is too stiff for an explicit RK4 step of dt [s].

        The friction's fastest rate is about max_i (b_i + f_c,i / v_c) (M^-1)_ii at the neutral
        pose (:attr:`friction_rate`, 1/s); above 1 / dt, :meth:`rk4_applied` takes linearly
        implicit steps instead (see :meth:`_rosenbrock`).
        """
        return self.friction_rate * dt > 1.0

    def _rosenbrock(
        self, t0: float, x0: FloatArray, u: FloatArray, dt: float, steps: int
    ) -> FloatArray:
        """The plant over ``steps`` steps of dt by ROS2, a linearly implicit Rosenbrock-W method.

        ROS2 (Verwer, Spee, Blom and Hundsdorfer, SIAM J. Sci. Comput. 20, 1999) is of order 2
        and L-stable for any approximation W of the Jacobian; here W is the linear part
        [[0, I, 0], [0, -M^-1 diag(F'(q_dot)), M^-1], [0, 0, A]] at the start of each step, with
        F' the slope of the joint friction. A light wrist with URDF damping has friction rates
        up to 1e6 1/s, which an explicit step would have to resolve in microseconds.
        """
        n = self.n
        f = self.held_input(u)
        gamma = 1.0 + 1.0 / np.sqrt(2.0)
        A = np.asarray(self.actuator.A, dtype=float)
        W = np.zeros((3 * n, 3 * n))
        W[:n, n : 2 * n] = np.eye(n)
        W[2 * n :, 2 * n :] = A
        eye = np.eye(3 * n)
        x = np.array(x0, dtype=float)
        for k in range(steps):
            t = t0 + k * dt
            model = self.model_at(t)
            data = self._data_after if model is self.model_with_payload else self._data
            M_inv = pin.computeMinverse(model, data, self.arm.to_pinocchio(x[:n]))
            M_inv = np.triu(M_inv) + np.triu(M_inv, 1).T
            W[n : 2 * n, n : 2 * n] = -M_inv * self.joint_friction.slope(x[n : 2 * n])
            W[n : 2 * n, 2 * n :] = M_inv
            lu = scipy.linalg.lu_factor(eye - (gamma * dt) * W, check_finite=False)
            k1 = scipy.linalg.lu_solve(lu, f(t, x), check_finite=False)
            k2 = scipy.linalg.lu_solve(lu, f(t + dt, x + dt * k1) - 2.0 * k1, check_finite=False)
            x = x + (1.5 * dt) * k1 + (0.5 * dt) * k2
        return x

    def integrate(
        self,
        t0: float,
        x0: ArrayLike,
        u: ArrayLike,
        dt: float,
        *,
        steps: int = 1,
        method: str = "rk4",
        ivp_options: Mapping[str, Any] | None = None,
    ) -> FloatArray:
        """Advance the state over [t0, t0 + dt] with the input u held constant.

        Args:
            t0: initial time [s].
            x0: initial state [q, q_dot, tau] (3n,).
            u: the held input (n,).
            dt: interval [s].
            steps: number of fixed RK4 steps (``method="rk4"``).
            method: ``"rk4"`` (fixed steps) or ``"solve_ivp"`` (SciPy, adaptive).
            ivp_options: keyword arguments of ``scipy.integrate.solve_ivp`` (default
                ``method="DOP853", rtol=1e-10, atol=1e-12``).

        Returns:
            The state at t0 + dt (3n,).

        Raises:
            SimulationError: an unknown method, or solve_ivp failed.
        """
        f = self.held_input(u)
        if method == "rk4":
            return rk4(f, t0, x0, dt / steps, steps)
        if method == "solve_ivp":
            return solve_ivp_step(f, t0, x0, dt, ivp_options)
        raise SimulationError(f"unknown integrator '{method}': use 'rk4' or 'solve_ivp'.")

    # -- energy ---------------------------------------------------------------------------------
    def energy(self, q: ArrayLike, q_dot: ArrayLike, *, t: float = 0.0) -> float:
        """Kinetic plus potential energy of the rigid body [J] (rotor inertia included).

        Args:
            q: joint coordinates (n,).
            q_dot: joint velocities (n,).
            t: time [s], which selects the model with or without the payload.
        """
        model = self.model_at(t)
        data = self._data_after if model is self.model_with_payload else self._data
        q_pin = self.arm.to_pinocchio(np.asarray(q, dtype=float))
        v = np.asarray(q_dot, dtype=float)
        kinetic = pin.computeKineticEnergy(model, data, q_pin, v)  # includes model.armature
        potential = pin.computePotentialEnergy(model, data, q_pin)
        return float(kinetic + potential)

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description (for a Result's settings)."""
        return {
            "urdf": _urdf_of(self.arm),
            "damping": self.damping.tolist(),
            "friction": self.friction.tolist(),
            "coulomb_velocity": self.coulomb_velocity,
            "payload": None if self.payload is None else self.payload.to_dict(),
        }

    def __repr__(self) -> str:
        payload = "" if self.payload is None else f", payload={self.payload.mass} kg"
        return f"Plant({self.arm.name!r}, n={self.n}, actuator={self.actuator.name!r}{payload})"


def solve_ivp_step(
    f: VectorField, t0: float, x0: ArrayLike, dt: float, options: Mapping[str, Any] | None
) -> FloatArray:
    """Integrate x_dot = f(t, x) over [t0, t0 + dt] with ``scipy.integrate.solve_ivp``.

    Raises:
        SimulationError: the solver reported a failure.
    """
    from scipy.integrate import solve_ivp

    kwargs = dict(_DEFAULT_IVP_OPTIONS)
    if options:
        kwargs.update(options)
    sol = solve_ivp(f, (t0, t0 + dt), np.asarray(x0, dtype=float), **kwargs)
    if not sol.success:
        raise SimulationError(f"solve_ivp failed on [{t0}, {t0 + dt}] s: {sol.message}")
    return np.array(sol.y[:, -1])


def _fast_actuator_terms(actuator: Actuator) -> tuple[Any, ...] | None:
    """Constants of the actuator when D is constant and h = h_0 + H_v q_dot, else ``None``.

    Then D sat(u) + h_0 is constant while u is held. Returns (A, diag(A) or None, the common
    diagonal entry or None, D, h_0 or None, H_v or None, saturate).
    """
    names = actuator.parameter_names
    if actuator.D is None or "D_scale" in names or "h_scale" in names:
        return None
    A = np.array(actuator.A, dtype=float)
    a_diag = np.diag(A).copy() if np.count_nonzero(A - np.diag(np.diag(A))) == 0 else None
    a_scalar = None
    if a_diag is not None and np.all(a_diag == a_diag[0]):
        a_scalar = float(a_diag[0])
    H_v = actuator.h_velocity
    h0 = actuator.h0
    return (
        A,
        a_diag,
        a_scalar,
        np.array(actuator.D, dtype=float),
        None if h0 is None else np.array(h0, dtype=float),
        None if H_v is None else np.array(H_v, dtype=float),
        actuator.saturate,
    )


def _linear_terms(
    n: int, damping: FloatArray, fast: tuple[Any, ...] | None
) -> tuple[Any, ...] | None:
    """The linear part of the held-input vector field (see :meth:`Plant.held_input`).

    Returns (W (4n, 3n), D placed in the tau_dot rows (4n, n), h_0 likewise or ``None``,
    saturate), or ``None`` when the actuator is not of the constant-D, affine-drift kind.
    """
    if fast is None:
        return None
    A, _, _, D, h0, H_v, saturate = fast
    eye = np.eye(n)
    W = np.zeros((4 * n, 3 * n))
    W[:n, n : 2 * n] = eye  # q_dot
    W[2 * n : 3 * n, 2 * n :] = A  # A tau + H_v q_dot
    if H_v is not None:
        W[2 * n : 3 * n, n : 2 * n] = H_v
    W[3 * n :, n : 2 * n] = -np.diag(damping)  # tau - b q_dot
    W[3 * n :, 2 * n :] = eye
    D_rows = np.zeros((4 * n, n))
    D_rows[2 * n : 3 * n] = D
    h0_rows = None
    if h0 is not None:
        h0_rows = np.zeros(4 * n)
        h0_rows[2 * n : 3 * n] = h0
    return W, D_rows, h0_rows, saturate
