"""Actuator dynamics between the control input u and the joint torque tau.

The model (docs/theory.md, section 3) is

    tau_dot = A tau + D(q, q_dot, t) u + h(q, q_dot, t),

with A (n x n) constant and Hurwitz and D invertible. The drift is split as

    h(q, q_dot, t) = h_0 + H_v q_dot + h_f(q, q_dot, t),

a constant bias h_0, a velocity coupling H_v (the back-EMF of a DC motor) and a free callable
h_f, each optional. The input part is linearly parameterised,

    D u + h = Y_a(q, q_dot, t, u) theta_a,

and theta_a stacks one block per term that is present, in this order:

============================  ======================  ==========================  =========
term                          parameters              regressor columns           count
============================  ======================  ==========================  =========
D constant, diagonal          ``D[i]`` = D_ii         diag(u)                     n
D constant, not diagonal      ``D[i,j]`` (row-major)  kron(I_n, u^T)              n^2
D callable                    ``D_scale`` = 1         D(q, q_dot, t) u            1
h_0 (constant bias)           ``h0[i]``               I_n                         n
H_v diagonal                  ``H_v[i]`` = H_v,ii     diag(q_dot)                 n
H_v not diagonal              ``H_v[i,j]``            kron(I_n, q_dot^T)          n^2
h_f callable                  ``h_scale`` = 1         h_f(q, q_dot, t)            1
============================  ======================  ==========================  =========

A callable term is known up to one scale factor, whose true value is 1. The paper's actuator
(D = 100 I, h = 0) has theta_a = [100, 100]; an armature-controlled DC motor has
theta_a = [G K_t / L per joint, -G^2 K_t K_e / L per joint] with Y_a = [diag(u), diag(q_dot)].
:meth:`Actuator.with_parameters` builds the actuator that an estimate theta_a_hat describes
(the D_hat, h_hat of the controllers, (18) and (23)).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..exceptions import ActuatorError, ShapeError

__all__ = ["Actuator"]

FloatArray = NDArray[np.floating[Any]]
MatrixFunction = Callable[[FloatArray, FloatArray, float], ArrayLike]
"""A callable (q, q_dot, t) -> array, for D (n, n) or h (n,)."""

_MAX_CONDITION = 1e12
"""Largest condition number accepted for a constant D."""


def _frozen(value: ArrayLike) -> FloatArray:
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array


def _as_shape(value: ArrayLike, shape: tuple[int, ...], argument: str) -> FloatArray:
    """Return ``value`` as a frozen float array of ``shape``, or raise ShapeError naming it."""
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ShapeError(f"{argument} has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise ActuatorError(f"{argument} has non-finite entries: {array}")
    array.setflags(write=False)
    return array


def _is_diagonal(matrix: FloatArray) -> bool:
    return bool(np.count_nonzero(matrix - np.diag(np.diag(matrix))) == 0)


def _check_invertible(D: FloatArray, argument: str) -> None:
    singular_values = np.linalg.svd(D, compute_uv=False)
    smallest = singular_values[-1]
    condition = np.inf if smallest == 0.0 else singular_values[0] / smallest
    if not condition < _MAX_CONDITION:
        raise ActuatorError(
            f"{argument} must be invertible: its singular values are {singular_values} "
            f"(condition number {condition:.3g}, at most {_MAX_CONDITION:.0e} accepted)"
        )


class Actuator:
    """Linear-in-parameters actuator model tau_dot = A tau + D(q, q_dot, t) u + h(q, q_dot, t).

    See the module docstring for the terms and the layout of theta_a.

    Args:
        A: (n, n) constant state matrix [1/s]; must be Hurwitz.
        D: input matrix [N m / (s unit of u)]: a constant invertible (n, n) array or a callable
            ``D(q, q_dot, t) -> (n, n)``.
        h: drift h_f [N m / s]: ``None`` (zero), a constant (n,) array (the bias h_0) or a
            callable ``h(q, q_dot, t) -> (n,)``.
        h_velocity: constant velocity coupling H_v [N m / rad]: ``None``, an (n,) array (the
            diagonal) or an (n, n) array; adds H_v q_dot to h.
        u_max: input limits [unit of u]: ``None`` (no limit), a positive scalar or an (n,)
            array (inf for an unlimited joint). :meth:`tau_dot` clips u to [-u_max, u_max].
        name: a label for reports.

    Raises:
        ActuatorError: A is not Hurwitz, a constant D is singular, u_max is not positive, or an
            entry is not finite.
        ShapeError: an array does not match n = A.shape[0].

    """

    def __init__(
        self,
        A: ArrayLike,
        D: ArrayLike | MatrixFunction,
        h: ArrayLike | MatrixFunction | None = None,
        *,
        h_velocity: ArrayLike | None = None,
        u_max: ArrayLike | None = None,
        name: str = "actuator",
    ) -> None:
        A_array = np.array(A, dtype=float)
        if A_array.ndim != 2 or A_array.shape[0] != A_array.shape[1] or A_array.shape[0] == 0:
            raise ShapeError(f"A has shape {A_array.shape}, expected a square (n, n) array")
        n = A_array.shape[0]
        self._n = n
        self._A = _as_shape(A_array, (n, n), "A")
        eigenvalues: NDArray[np.complexfloating[Any, Any]] = np.linalg.eigvals(self._A).astype(
            complex
        )
        if not np.all(eigenvalues.real < 0.0):
            raise ActuatorError(
                f"A must be Hurwitz (all real parts of its eigenvalues negative), "
                f"but its eigenvalues are {eigenvalues}"
            )
        self._eigenvalues = eigenvalues
        self.name = str(name)

        self._D_fun: MatrixFunction | None = None
        self._D: FloatArray | None = None
        self._D_inv: FloatArray | None = None
        self._D_diag: FloatArray | None = None
        if callable(D):
            self._D_fun = D
        else:
            self._D = _as_shape(D, (n, n), "D")
            _check_invertible(self._D, "D")
            self._D_inv = _frozen(np.linalg.inv(self._D))
            if _is_diagonal(self._D):
                self._D_diag = _frozen(np.diag(self._D))

        self._h_fun: MatrixFunction | None = None
        self._h0: FloatArray | None = None
        if callable(h):
            self._h_fun = h
        elif h is not None:
            self._h0 = _as_shape(h, (n,), "h")

        self._H_v: FloatArray | None = None
        self._H_v_diag: FloatArray | None = None
        if h_velocity is not None:
            H_v = np.array(h_velocity, dtype=float)
            if H_v.shape not in ((n,), (n, n)):
                raise ShapeError(
                    f"h_velocity has shape {H_v.shape}, expected ({n},) (diagonal) or ({n}, {n})"
                )
            if H_v.ndim == 1:
                H_v = np.diag(H_v)
            self._H_v = _as_shape(H_v, (n, n), "h_velocity")
            if _is_diagonal(self._H_v):
                self._H_v_diag = _frozen(np.diag(self._H_v))

        self._u_max: FloatArray | None = None
        self._u_min: FloatArray | None = None
        if u_max is not None:
            limit = np.array(u_max, dtype=float)
            if limit.ndim == 0:
                limit = np.full(n, float(limit))
            if limit.shape != (n,):
                raise ShapeError(f"u_max has shape {limit.shape}, expected () or ({n},)")
            if not np.all(limit > 0.0):  # inf is allowed: that joint is unlimited
                raise ActuatorError(f"u_max must be positive (inf for no limit), got {limit}")
            self._u_max, self._u_min = _frozen(limit), _frozen(-limit)

        self._h_is_constant = self._h_fun is None and self._H_v is None
        self._h_is_zero = self._h_is_constant and self._h0 is None
        only_H_v = self._h_fun is None and self._h0 is None
        self._H_v_only = self._H_v_diag if only_H_v else None
        self._names, self._theta_a = self._layout()

    # ------------------------------------------------------------------ constructors

    @classmethod
    def paper(cls, n: int = 2) -> Actuator:
        """Build the paper's actuator (docs/theory.md, section 8): A = -20 pi I, D = 100 I, h = 0.

        Args:
            n: number of joints.

        """
        eye = np.eye(n)
        return cls(-20.0 * np.pi * eye, 100.0 * eye, name="paper")

    @classmethod
    def dc_motor(
        cls,
        gear_ratio: ArrayLike,
        torque_constant: ArrayLike,
        back_emf_constant: ArrayLike,
        resistance: ArrayLike,
        inductance: ArrayLike,
        *,
        voltage_limit: ArrayLike | None = None,
        n: int | None = None,
        name: str = "dc_motor",
    ) -> Actuator:
        """Armature-controlled DC motors with gears, one per joint (docs/theory.md, section 3).

        The state is the joint torque tau = G K_t i and the input the armature voltage u:

            A = -R / L,    D = G K_t / L,    h = H_v q_dot with H_v = -G^2 K_t K_e / L,

        all diagonal, so theta_a = [G K_t / L per joint, -G^2 K_t K_e / L per joint] and
        Y_a = [diag(u), diag(q_dot)].

        Args:
            gear_ratio: G, motor turns per joint turn [-].
            torque_constant: K_t [N m / A].
            back_emf_constant: K_e [V s / rad].
            resistance: armature resistance R [Ohm].
            inductance: armature inductance L [H].
            voltage_limit: supply limit [V], ``None`` for none.
            n: number of joints, needed only when every argument is a scalar.
            name: a label for reports.

        Each argument is a scalar or an (n,) array.

        Raises:
            ActuatorError: an argument is not positive, or n cannot be inferred.
            ShapeError: the arrays disagree on n.

        """
        arguments = {
            "gear_ratio": gear_ratio,
            "torque_constant": torque_constant,
            "back_emf_constant": back_emf_constant,
            "resistance": resistance,
            "inductance": inductance,
        }
        arrays = {key: np.array(value, dtype=float) for key, value in arguments.items()}
        if n is None:
            sizes = [a.shape[0] for a in arrays.values() if a.ndim == 1]
            if not sizes:
                raise ActuatorError(
                    "every DC-motor argument is a scalar: pass n=... to say how many joints"
                )
            n = sizes[0]  # the first array argument sets n; the others must agree
        values = {}
        for key, array in arrays.items():
            if array.ndim == 0:
                array = np.full(n, float(array))
            if array.shape != (n,):
                raise ShapeError(f"{key} has shape {array.shape}, expected () or ({n},)")
            if not (np.all(np.isfinite(array)) and np.all(array > 0.0)):
                raise ActuatorError(f"{key} must be positive and finite, got {array}")
            values[key] = array
        G, K_t, K_e = values["gear_ratio"], values["torque_constant"], values["back_emf_constant"]
        R, L = values["resistance"], values["inductance"]
        return cls(
            np.diag(-R / L),
            np.diag(G * K_t / L),
            h_velocity=-(G**2) * K_t * K_e / L,
            u_max=voltage_limit,
            name=name,
        )

    @classmethod
    def torque_source(cls, n: int, bandwidth: float, *, u_max: ArrayLike | None = None) -> Actuator:
        """Build an ideal fast actuator: tau follows u through a lag, tau_dot = w (u - tau).

        Args:
            n: number of joints.
            bandwidth: w [rad/s], positive.
            u_max: torque limit [N m], ``None`` for none.

        Raises:
            ActuatorError: bandwidth is not positive.

        """
        if not (np.isfinite(bandwidth) and bandwidth > 0.0):
            raise ActuatorError(f"bandwidth must be positive and finite, got {bandwidth}")
        eye = np.eye(n)
        return cls(-bandwidth * eye, bandwidth * eye, u_max=u_max, name="torque_source")

    # ------------------------------------------------------------------ properties

    @property
    def n(self) -> int:
        """Number of joints."""
        return self._n

    @property
    def A(self) -> FloatArray:
        """State matrix A (n, n) [1/s], read-only."""
        return self._A

    @property
    def D(self) -> FloatArray | None:
        """Constant input matrix (n, n), read-only; ``None`` when D is a callable."""
        return self._D

    @property
    def h0(self) -> FloatArray | None:
        """Constant bias h_0 (n,) [N m / s], read-only; ``None`` when absent."""
        return self._h0

    @property
    def h_velocity(self) -> FloatArray | None:
        """Velocity coupling H_v (n, n) [N m / rad], read-only; ``None`` when absent."""
        return self._H_v

    @property
    def u_max(self) -> FloatArray | None:
        """Input limits (n,) [unit of u], read-only; ``None`` when unlimited."""
        return self._u_max

    @property
    def D_is_constant(self) -> bool:
        """Whether D is a constant matrix."""
        return self._D_fun is None

    @property
    def has_callable_drift(self) -> bool:
        """Whether h has a callable part h_f(q, q_dot, t) (else h = h_0 + H_v q_dot)."""
        return self._h_fun is not None

    @property
    def is_constant(self) -> bool:
        """Whether D and h are both constant (independent of q, q_dot and t)."""
        return self._D_fun is None and self._h_fun is None and self._H_v is None

    @property
    def eigenvalues(self) -> NDArray[np.complexfloating[Any, Any]]:
        """Eigenvalues of A [1/s]."""
        return self._eigenvalues.copy()

    @property
    def time_constants(self) -> FloatArray:
        """Time constants -1 / Re(eig A) [s], largest first."""
        return np.sort(-1.0 / self._eigenvalues.real)[::-1]

    @property
    def theta_a(self) -> FloatArray:
        """True actuator parameters (p,), laid out as in the module docstring."""
        return self._theta_a.copy()

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the entries of theta_a."""
        return self._names

    @property
    def n_parameters(self) -> int:
        """Length p of theta_a."""
        return self._theta_a.shape[0]

    # ------------------------------------------------------------------ evaluation

    def saturate(self, u: ArrayLike) -> FloatArray:
        """Clip u to [-u_max, u_max] (unchanged when there is no limit).

        Args:
            u: input (n,) [unit of u].

        Returns:
            The applied input (n,), a new array.

        """
        if self._u_max is None:
            return np.array(u, dtype=float)
        return np.clip(u, -self._u_max, self._u_max)

    def tau_dot(
        self,
        tau: FloatArray,
        u: FloatArray,
        q: FloatArray,
        q_dot: FloatArray,
        t: float,
    ) -> FloatArray:
        """Torque rate tau_dot = A tau + D sat(u) + h (section 3) [N m / s].

        Args:
            tau: joint torque (n,) [N m].
            u: commanded input (n,) [unit of u], saturated to u_max first.
            q: joint positions (n,) [rad].
            q_dot: joint velocities (n,) [rad/s].
            t: time [s].

        Returns:
            tau_dot (n,) [N m / s].

        """
        if self._u_min is not None and self._u_max is not None:
            u = np.minimum(np.maximum(u, self._u_min), self._u_max)  # np.clip is slower
        if self._D_diag is not None:
            rate = self._A @ tau + self._D_diag * u
        elif self._D is not None:
            rate = self._A @ tau + self._D @ u
        else:
            rate = self._A @ tau + self.D_at(q, q_dot, t) @ u
        if self._h_is_zero:
            return rate
        if self._h0 is not None and self._h_is_constant:
            return rate + self._h0
        if self._H_v_only is not None:  # the DC motor's back-EMF
            return rate + self._H_v_only * q_dot
        return rate + self.h_at(q, q_dot, t)

    def D_at(self, q: FloatArray, q_dot: FloatArray, t: float) -> FloatArray:
        """Input matrix D(q, q_dot, t) (n, n).

        Raises:
            ShapeError: a callable D returned the wrong shape.

        """
        if self._D is not None:
            return self._D
        assert self._D_fun is not None
        D = np.asarray(self._D_fun(q, q_dot, t), dtype=float)
        if D.shape != (self._n, self._n):
            raise ShapeError(
                f"D(q, q_dot, t) returned shape {D.shape}, expected {(self._n, self._n)}"
            )
        return D

    def h_at(self, q: FloatArray, q_dot: FloatArray, t: float) -> FloatArray:
        """Drift h(q, q_dot, t) = h_0 + H_v q_dot + h_f(q, q_dot, t) (n,) [N m / s].

        Raises:
            ShapeError: a callable h returned the wrong shape.

        """
        h = np.zeros(self._n) if self._h0 is None else self._h0.copy()
        if self._h_is_constant:
            return h
        if self._H_v_diag is not None:
            h += self._H_v_diag * q_dot
        elif self._H_v is not None:
            h += self._H_v @ q_dot
        if self._h_fun is not None:
            h += self._call_h(q, q_dot, t)
        return h

    def _call_h(self, q: FloatArray, q_dot: FloatArray, t: float) -> FloatArray:
        assert self._h_fun is not None
        h_f = np.asarray(self._h_fun(q, q_dot, t), dtype=float)
        if h_f.shape != (self._n,):
            raise ShapeError(f"h(q, q_dot, t) returned shape {h_f.shape}, expected {(self._n,)}")
        return h_f

    def solve_input(
        self, rate: FloatArray, q: FloatArray, q_dot: FloatArray, t: float
    ) -> FloatArray:
        """Solve D(q, q_dot, t) u = rate for the input u, as in (23).

        Args:
            rate: the wanted value of D u (n,) [N m / s].
            q: joint positions (n,) [rad].
            q_dot: joint velocities (n,) [rad/s].
            t: time [s].

        Returns:
            u (n,) [unit of u], not saturated.

        Raises:
            ActuatorError: a callable D is singular at (q, q_dot, t).

        """
        if self._D_inv is not None:
            return self._D_inv @ rate
        D = self.D_at(q, q_dot, t)
        try:
            return np.linalg.solve(D, rate)
        except np.linalg.LinAlgError:
            _check_invertible(D, f"D(q, q_dot, t) at t = {t}")
            raise

    def dc_gain_inverse(
        self, tau_cmd: FloatArray, q: FloatArray, q_dot: FloatArray, t: float
    ) -> FloatArray:
        """Return u = -D^-1 A tau_cmd, the input that holds tau_cmd in steady state, h ignored.

        This is how a torque command becomes an input when the actuator dynamics are ignored
        (A tau + D u = 0 at tau = tau_cmd).

        Args:
            tau_cmd: commanded joint torque (n,) [N m].
            q: joint positions (n,) [rad].
            q_dot: joint velocities (n,) [rad/s].
            t: time [s].

        Returns:
            u (n,) [unit of u], not saturated.

        """
        return self.solve_input(-(self._A @ tau_cmd), q, q_dot, t)

    def steady_state_torque(
        self, u: FloatArray, q: FloatArray, q_dot: FloatArray, t: float
    ) -> FloatArray:
        """Equilibrium torque -A^-1 (D sat(u) + h) for frozen (u, q, q_dot, t) [N m]."""
        forcing = self.tau_dot(np.zeros(self._n), u, q, q_dot, t)
        return -np.linalg.solve(self._A, forcing)

    def regressor(self, q: FloatArray, q_dot: FloatArray, t: float, u: FloatArray) -> FloatArray:
        """Regressor Y_a (n, p) with Y_a theta_a = D u + h, u taken as given (not saturated).

        Args:
            q: joint positions (n,) [rad].
            q_dot: joint velocities (n,) [rad/s].
            t: time [s].
            u: input (n,) [unit of u].

        Returns:
            Y_a (n, p), columns laid out as in the module docstring.

        """
        u = np.asarray(u, dtype=float)
        q_dot = np.asarray(q_dot, dtype=float)
        blocks = []
        if self._D_diag is not None:
            blocks.append(np.diag(u))
        elif self._D is not None:
            blocks.append(np.kron(np.eye(self._n), u))
        else:
            blocks.append((self.D_at(q, q_dot, t) @ u)[:, None])
        if self._h0 is not None:
            blocks.append(np.eye(self._n))
        if self._H_v_diag is not None:
            blocks.append(np.diag(q_dot))
        elif self._H_v is not None:
            blocks.append(np.kron(np.eye(self._n), q_dot))
        if self._h_fun is not None:
            blocks.append(self._call_h(q, q_dot, t)[:, None])
        return np.hstack(blocks)

    def with_parameters(self, theta_a: ArrayLike, *, name: str | None = None) -> Actuator:
        """Build the actuator with the same A, u_max and structure, and parameters theta_a.

        Used to build the estimate D_hat, h_hat of (18) and (23) from theta_a_hat.

        Args:
            theta_a: parameters (p,), laid out as :attr:`theta_a`.
            name: label of the new actuator (default: this name + "_hat").

        Raises:
            ShapeError: theta_a has the wrong length.
            ActuatorError: the D it describes is singular.

        """
        theta = _as_shape(theta_a, (self.n_parameters,), "theta_a")
        n = self._n
        cursor = 0

        def take(count: int) -> FloatArray:
            nonlocal cursor
            block = theta[cursor : cursor + count]
            cursor += count
            return block

        D: Any
        if self._D_diag is not None:
            D = np.diag(take(n))
        elif self._D is not None:
            D = take(n * n).reshape(n, n)
        else:
            D = _scaled(self._D_fun, float(take(1)[0]))
        h: Any = None
        if self._h0 is not None:
            h = take(n)
        H_v: Any = None
        if self._H_v_diag is not None:
            H_v = take(n)
        elif self._H_v is not None:
            H_v = take(n * n).reshape(n, n)
        if self._h_fun is not None:  # exclusive with h_0: h is one argument
            h = _scaled(self._h_fun, float(take(1)[0]))
        return Actuator(
            self._A,
            D,
            h,
            h_velocity=H_v,
            u_max=self._u_max,
            name=self.name + "_hat" if name is None else name,
        )

    def _layout(self) -> tuple[tuple[str, ...], FloatArray]:
        n = self._n
        names: list[str] = []
        values: list[FloatArray] = []
        if self._D_diag is not None:
            names += [f"D[{i}]" for i in range(n)]
            values.append(self._D_diag)
        elif self._D is not None:
            names += [f"D[{i},{j}]" for i in range(n) for j in range(n)]
            values.append(self._D.ravel())
        else:
            names.append("D_scale")
            values.append(np.ones(1))
        if self._h0 is not None:
            names += [f"h0[{i}]" for i in range(n)]
            values.append(self._h0)
        if self._H_v_diag is not None:
            names += [f"H_v[{i}]" for i in range(n)]
            values.append(self._H_v_diag)
        elif self._H_v is not None:
            names += [f"H_v[{i},{j}]" for i in range(n) for j in range(n)]
            values.append(self._H_v.ravel())
        if self._h_fun is not None:
            names.append("h_scale")
            values.append(np.ones(1))
        return tuple(names), _frozen(np.concatenate(values))

    def __repr__(self) -> str:
        if self._D_diag is not None:
            D = f"diag({np.array2string(self._D_diag, precision=4)})"
        elif self._D is not None:
            D = "constant"
        else:
            D = "callable"
        h_terms = [
            label
            for label, present in (
                ("h0", self._h0 is not None),
                ("H_v q_dot", self._H_v is not None),
                ("h_f(q, q_dot, t)", self._h_fun is not None),
            )
            if present
        ]
        return (
            f"Actuator(name={self.name!r}, n={self._n}, "
            f"time_constants={np.array2string(self.time_constants, precision=4)} s, "
            f"D={D}, h={' + '.join(h_terms) or '0'}, "
            f"u_max={None if self._u_max is None else self._u_max.tolist()})"
        )


def _scaled(fun: MatrixFunction | None, scale: float) -> MatrixFunction:
    assert fun is not None

    def scaled(q: FloatArray, q_dot: FloatArray, t: float) -> FloatArray:
        return scale * np.asarray(fun(q, q_dot, t), dtype=float)

    return scaled
