r"""The paper's controllers: adaptive backstepping through the actuator dynamics.

Controller (a), :class:`ObserverBacksteppingController`, estimates the joint torque with an
adaptive observer and never reads a torque sensor. Controller (b),
:class:`TorqueSensingBacksteppingController`, is the paper's comparison: the same structure with
the measured torque in place of the estimate. Both follow the design note
(``derivation.md``, sections 4 to 7), which restates the paper's equations with its typos fixed.

Notation (all computed from the measured q, q_dot and the desired q_d and its derivatives)::

    e_q = q - q_d,  q_dot_r = q_dot_d - K_L e_q,  v = J q_dot,  v_r = J q_dot_r,  s = v - v_r  (14)
    q_t = q - q_hat,  v_t = v - v_hat

Controller (a) has the state (q_hat, v_hat, tau_hat, theta_hat) and evaluates, in this order,

    q_hat_dot = J+ v_hat + K_o1 q_t                                                     (19)
    rho       = J_dot(q, q_hat_dot) q_dot_r + J (q_ddot_d - K_L (q_hat_dot - q_dot_d))
    f_d       = M_hat rho + g_hat - K_s (v_hat - v_r),   tau_d = J^T f_d                (16)
    M_hat v_hat_dot = -g_hat + J+^T tau_hat + J+^T K_q q_t + K_o2 v_t + K_s^T s         (17)
    theta_hat_dot   = -Gamma1 (Y(rho)^T s + Y(v_hat_dot)^T v_t)                         (20)
    z1 = tau_hat - tau_d                                                                (15)
    u  = D_hat^-1 (-A tau_hat - h_hat - P^-1 J+ (s + v_t) - J+ s + tau_d_dot - c1 z1)   (23)
    tau_hat_dot = A tau_hat + D_hat u + h_hat + P^-1 J+ (s + v_t)                       (18)

with the exact tau_d_dot of the design note (section 5), which needs the third derivative of q_d
and no acceleration measurement.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from scipy.linalg.lapack import dposv, dpotrs

from ..actuators import Actuator
from ..exceptions import GainError, SensorError, ShapeError
from ..gains import BacksteppingGains, ResolvedGains
from ..nonminimal import BlockDiagonal, NonMinimalModel
from ..sensors import Measurement
from .base import Controller, Reference

__all__ = [
    "ObserverBacksteppingController",
    "ObserverInitialState",
    "TorqueSensingBacksteppingController",
]


def _pseudo_inverse(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Cholesky factor of J^T J and J+ = (J^T J)^-1 J^T, from one LAPACK call.

    (LAPACK directly: numpy's solve costs several times more.)
    """
    JT = J.T
    factor, Jp, info = dposv(JT @ J, JT)
    if info != 0:
        raise ArithmeticError(
            "J^T J is not positive definite: the stacked Jacobian lost column rank (a joint "
            "whose axis carries no inertia?)."
        )
    return factor, Jp


_NEXT = np.array([1, 2, 0])
_NEXT2 = np.array([2, 0, 1])


def _multiplier(matrix: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The map x -> matrix @ x, as an elementwise product when the matrix is diagonal.

    A diagonal gain times a vector adds only exact zeros to the diagonal products, so the
    elementwise form gives the same numbers at a fraction of the cost.
    """
    matrix = np.asarray(matrix, dtype=float)
    diag = np.diag(matrix).copy()
    if np.array_equal(matrix, np.diag(diag)):
        return partial(np.multiply, diag)
    return matrix.dot


@dataclass(frozen=True)
class ObserverInitialState:
    """Initial values of the controller states; ``None`` picks a default from the measurements.

    Attributes:
        q_hat: (n,), default the measured q(0).
        v_hat: (dim,) or a scalar for all rows, default J(q(0)) q_dot(0).
        tau_hat: (n,), default zero (controller (a) only).
        theta_hat: (p,) for the adapted parameters, default their nominal values.
    """

    q_hat: Any = None
    v_hat: Any = None
    tau_hat: Any = None
    theta_hat: Any = None

    @classmethod
    def paper(cls) -> ObserverInitialState:
        """The paper's Section V: q_hat = [2, 2], v_hat = 1 (all rows), tau_hat = [-10, 5], theta_hat = [1.5, 1.3]."""  # noqa: E501
        return cls(q_hat=[2.0, 2.0], v_hat=1.0, tau_hat=[-10.0, 5.0], theta_hat=[1.5, 1.3])


class _BacksteppingBase(Controller):
    """What controllers (a) and (b) share.

    The references, the observer (17), (19), the adaptation (20), the desired torque (16) and its
    exact derivative.
    """

    reference_order = 3

    def __init__(
        self,
        model: NonMinimalModel,
        actuator: Actuator,
        gains: BacksteppingGains | None = None,
        *,
        adapted: str | Sequence[str] = "masses",
        theta_nominal: np.ndarray | None = None,
        initial: ObserverInitialState | None = None,
        rho_velocity: str = "observer",
        gyroscopic: bool = False,
        discretization: str = "semi-implicit",
        adapt_actuator: bool = False,
    ) -> None:
        super().__init__()
        if actuator.n != model.n:
            raise ShapeError(f"the actuator drives {actuator.n} joints but the arm has {model.n}.")
        if rho_velocity not in ("observer", "measured"):
            raise GainError(
                f"rho_velocity must be 'observer' (the design's choice, exact tau_d_dot) or "
                f"'measured' (approximate tau_d_dot); got {rho_velocity!r}."
            )
        if discretization not in ("semi-implicit", "euler"):
            raise GainError(
                f"discretization must be 'semi-implicit' or 'euler'; got {discretization!r}."
            )
        self.model = model
        self.actuator = actuator
        self.n = n = model.n
        self.dim = dim = model.dim
        self.gains = gains if gains is not None else BacksteppingGains()
        self.adapted_index = model.select(adapted)
        self.adapted_names = tuple(model.parameter_names[i] for i in self.adapted_index)
        p = len(self.adapted_index)
        self.adapt_actuator = bool(adapt_actuator)
        n_a = actuator.n_parameters if self.adapt_actuator else 0
        if self.adapt_actuator:
            if not self._has_torque_observer:
                raise GainError(
                    "adapt_actuator applies to controller (a) only: (21) drives theta_a_hat with "
                    "the torque-estimation error tau_m - tau_hat."
                )
            if self.gains.Gamma2 is None:
                raise GainError(
                    "adapt_actuator=True needs the gain Gamma2 of (21) "
                    f"({n_a} x {n_a}, for theta_a = {list(actuator.parameter_names)})."
                )
            # (21) needs tau_tilde = tau - tau_hat: with a torque sensor, tau_m - tau_hat.
            self.needs_torque = True
        self.g: ResolvedGains = self.gains.resolve(n, dim, p, actuator.A, n_a)
        nominal = model.true_parameters() if theta_nominal is None else theta_nominal
        self.theta_nominal = model.check_parameters(nominal, "theta_nominal").copy()
        self.initial = initial if initial is not None else ObserverInitialState()
        self.rho_velocity = rho_velocity
        self.gyroscopic = gyroscopic
        self.discretization = discretization
        self._A = np.asarray(actuator.A, dtype=float)
        self._K_o2_blocks = BlockDiagonal.from_dense(self.g.K_o2, 2 * n)
        self._shift_dt: float | None = None
        self._shift: tuple[np.ndarray, np.ndarray] | None = None
        self._prepare_fast_path()
        # Slices of the controller state.
        self._layout = self._state_layout()

    def _prepare_fast_path(self) -> None:
        """Per-controller constants of one evaluation: gain products and the regressor gather."""
        g = self.g
        self._mul_K_L = _multiplier(g.K_L)
        self._mul_K_s = _multiplier(g.K_s)
        self._mul_K_sT = _multiplier(g.K_s.T)
        self._mul_K_o1 = _multiplier(g.K_o1)
        self._mul_K_o2 = _multiplier(g.K_o2)
        self._mul_K_q = _multiplier(g.K_q)
        self._mul_c1 = _multiplier(g.c1)
        self._mul_P_inv = _multiplier(g.P_inv)
        self._mul_minus_Gamma1 = _multiplier(-g.Gamma1)
        self._mul_minus_A = _multiplier(-self._A)
        # Y(a) = [a - offset, 0].take(index) (NonMinimalModel.regressor), read off the public
        # regressor: Y(0) gives -offset where Y has an entry, Y(1..dim) - Y(0) the source row.
        # Only the adapted columns are gathered.
        model, dim = self.model, self.dim
        Y0 = model.regressor(np.zeros(dim))
        Y1 = model.regressor(np.arange(1.0, dim + 1.0))
        source = np.rint(Y1 - Y0).astype(np.intp) - 1
        offset = np.zeros(dim)
        present = source >= 0
        offset[source[present]] = -Y0[present]
        index = np.where(present, source, dim)
        self._y_index = np.ascontiguousarray(index[:, self.adapted_index])
        self._adapts_all = np.array_equal(self.adapted_index, np.arange(model.n_parameters))
        self._y_offset = offset
        self._y_values = np.zeros(dim + 1)
        self._y_head = self._y_values[:dim]
        self._prepare_inertia()
        values = np.concatenate((np.arange(1.0, dim + 1.0) - offset, [0.0]))
        if not np.array_equal(values.take(index), Y1):
            raise AssertionError("the regressor is not the gather NonMinimalModel documents")

    def _prepare_inertia(self) -> None:
        """Where M_hat's entries sit in a dense (dim, dim) array, and the masses-only shortcut.

        M_hat multiplies three vectors per evaluation: scattered once into a dense array, each
        product is one matrix-vector product. When only masses are adapted and K_o2 is block
        diagonal with diagonal linear blocks, everything but the linear rows of M_hat (and of
        M_hat + dt K_o2) is constant: its inverse is kept per dt, the linear rows are m_i I3.
        """
        model, n, dim = self.model, self.n, self.dim
        nb = 2 * n
        rows = np.arange(3 * nb).reshape(nb, 3)
        self._block_flat = (rows[:, :, None] * dim + rows[:, None, :]).reshape(-1)
        tail = np.arange(3 * nb, dim)
        self._tail_flat = tail * (dim + 1)
        self._inverse_dt: float | None = None
        self._inverse_rest: np.ndarray | None = None
        self._mass_rows: np.ndarray | None = None
        masses = model.select("masses")
        kb = self._K_o2_blocks
        if kb is None or not set(self.adapted_index.tolist()) <= set(masses.tolist()):
            return
        lin = kb.blocks[:n]
        if not np.array_equal(lin, lin * np.eye(3)):
            return
        mass_rows = np.repeat(masses, 3)
        # Check the layout against the model: linear rows m_i I3 in body order, g = -m g0.
        probe = self.theta_nominal + np.arange(1.0, model.n_parameters + 1.0)
        M = model.inertia(probe)
        if not (
            np.array_equal(
                M.blocks[:n], probe.take(mass_rows).reshape(n, 3)[:, :, None] * np.eye(3)
            )
            and np.array_equal(model.gravity_vector(probe)[3 * n :], np.zeros(dim - 3 * n))
        ):
            return
        unit = np.zeros(model.n_parameters)
        unit[masses] = 1.0
        self._minus_g0 = model.gravity_vector(unit)[: 3 * n].copy()
        if not np.array_equal(
            model.gravity_vector(probe)[: 3 * n], probe.take(mass_rows) * self._minus_g0
        ):
            return
        self._K_o2_lin = np.einsum("bii->bi", lin).reshape(-1).copy()
        rest = model.inertia(self.theta_nominal)
        self._M_rest_blocks = rest.blocks[n:].copy()
        self._M_rest_tail = rest.tail.copy()
        base = np.zeros((dim, dim))
        base[3 * n :, 3 * n :] = BlockDiagonal(self._M_rest_blocks, self._M_rest_tail).dense()
        self._M_base = base
        self._lin_flat = np.arange(3 * n) * (dim + 1)
        self._mass_rows = mass_rows

    def _rest_inverse(self, dt: float) -> np.ndarray:
        """(M_hat + dt K_o2)^-1 outside the linear rows, dense (masses-only shortcut)."""
        if dt != self._inverse_dt or self._inverse_rest is None:
            kb = self._K_o2_blocks
            assert kb is not None
            n = self.n
            rest = BlockDiagonal(
                self._M_rest_blocks + dt * kb.blocks[n:], self._M_rest_tail + dt * kb.tail
            )
            self._inverse_rest = rest.inverse().dense()
            self._inverse_dt = dt
        return self._inverse_rest

    def _solve_masses(self, m_lin: np.ndarray, dt: float, b: np.ndarray) -> np.ndarray:
        """The x of (M_hat + dt K_o2) x = b in the masses-only shortcut."""
        nl = m_lin.shape[0]
        out = np.empty(self.dim)
        np.divide(b[:nl], m_lin + dt * self._K_o2_lin, out=out[:nl])
        np.dot(self._rest_inverse(dt), b[nl:], out=out[nl:])
        return out

    def _gyroscopic_pair(
        self, inertia: np.ndarray, w1: np.ndarray, y1: np.ndarray, w2: np.ndarray, y2: np.ndarray
    ) -> np.ndarray:
        """C(w1) y1 + C(w2) y2, i.e. col[0, y1_i x (I_i w1_i) + y2_i x (I_i w2_i), 0].

        The same as two calls of ``NonMinimalModel.gyroscopic`` (section 7's C(w) y := y x (I w)),
        with the body inertias ``inertia`` (n, 3, 3) of M_hat, in one pass.
        """
        n = self.n
        rows = slice(3 * n, 6 * n)
        w = np.empty((2, n, 3))
        w[0] = w1[rows].reshape(n, 3)
        w[1] = w2[rows].reshape(n, 3)
        y = np.empty((2, n, 3))
        y[0] = y1[rows].reshape(n, 3)
        y[1] = y2[rows].reshape(n, 3)
        Iw = np.matmul(inertia, w[..., None]).reshape(2, n, 3)
        # (y x x)_r = y_{r+1} x_{r+2} - y_{r+2} x_{r+1}
        cross = y.take(_NEXT, axis=2) * Iw.take(_NEXT2, axis=2)
        cross -= y.take(_NEXT2, axis=2) * Iw.take(_NEXT, axis=2)
        out = np.zeros(self.dim)
        np.add(cross[0], cross[1], out=out[rows].reshape(n, 3))
        return out

    def _regressor(self, a: np.ndarray) -> np.ndarray:
        """The adapted columns of Y(a), shape (dim, p)."""
        np.subtract(a, self._y_offset, out=self._y_head)
        return self._y_values.take(self._y_index)

    # -- state ----------------------------------------------------------------------------------
    def _state_layout(self) -> dict[str, slice]:
        sizes = [("q_hat", self.n), ("v_hat", self.dim)]
        if self._has_torque_observer:
            sizes.append(("tau_hat", self.n))
        sizes.append(("theta_hat", len(self.adapted_index)))
        if self.adapt_actuator:
            sizes.append(("theta_a_hat", self.actuator.n_parameters))
        layout, start = {}, 0
        for name, size in sizes:
            layout[name] = slice(start, start + size)
            start += size
        return layout

    _has_torque_observer = True

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the parts of the state, in order."""
        return tuple(self._layout)

    def split_state(self, x_c: np.ndarray) -> dict[str, np.ndarray]:
        """The parts of a state vector, by name."""
        return {name: x_c[sl] for name, sl in self._layout.items()}

    def initial_state(self, t0: float, meas: Measurement, ref: Reference) -> np.ndarray:
        """x_c(0) from :attr:`initial`, defaults taken from the measurements."""
        init = self.initial
        q = np.asarray(meas.q, dtype=float)
        parts: dict[str, np.ndarray] = {}
        parts["q_hat"] = self._vector(init.q_hat, q, self.n, "q_hat")
        J = self.model.jacobian(q)
        v0 = J @ np.asarray(meas.q_dot, dtype=float)
        if init.v_hat is not None and np.ndim(init.v_hat) == 0:
            parts["v_hat"] = np.full(self.dim, float(init.v_hat))
        else:
            parts["v_hat"] = self._vector(init.v_hat, v0, self.dim, "v_hat")
        if self._has_torque_observer:
            parts["tau_hat"] = self._vector(init.tau_hat, np.zeros(self.n), self.n, "tau_hat")
        nominal = self.theta_nominal[self.adapted_index]
        parts["theta_hat"] = self._vector(
            init.theta_hat, nominal, len(self.adapted_index), "theta_hat"
        )
        if self.adapt_actuator:
            parts["theta_a_hat"] = np.array(self.actuator.theta_a, dtype=float)
        return np.concatenate([parts[name] for name in self._layout])

    @staticmethod
    def _vector(value: Any, default: np.ndarray, size: int, name: str) -> np.ndarray:
        if value is None:
            return np.array(default, dtype=float)
        arr = np.asarray(value, dtype=float)
        if arr.shape != (size,):
            raise ShapeError(f"initial {name} has shape {arr.shape}; it must have shape ({size},).")
        return arr.copy()

    # -- the two forms --------------------------------------------------------------------------
    def evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time form: u and the state derivative (eqs. (17)-(20), (23))."""
        return self._evaluate(t, x_c, meas, ref, None)

    def step(self, t: float, meas: Measurement, ref: Reference, dt: float) -> np.ndarray:
        """Digital form at period dt [s]: semi-implicit in the stiff observer term (section 5).

        The state advances by dt times the derivative of :meth:`evaluate`, except that v_hat
        takes the semi-implicit update (M_hat + dt K_o2) v_hat_next = M_hat v_hat + dt (...),
        whose increment is also the v_hat_dot used in (20) and in tau_d_dot.
        """
        u, x_dot = self._evaluate(t, self.state, meas, ref, dt)
        self.state = self.state + dt * x_dot
        return u

    def _evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference, dt: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    # -- the shared computation -----------------------------------------------------------------
    def _core(
        self,
        t: float,
        q_hat: np.ndarray,
        v_hat: np.ndarray,
        tau_obs: np.ndarray,
        theta_hat: np.ndarray,
        meas: Measurement,
        ref: Reference,
        dt: float | None,
    ) -> dict[str, Any]:
        """Everything up to tau_d and tau_d_dot; ``tau_obs`` is tau_hat (a) or tau_m (b).

        With ``dt`` given, v_hat_dot is the semi-implicit increment of the digital update
        (design note, section 5): (M_hat + dt K_o2) v_hat_next = M_hat v_hat + dt (...).
        """
        model = self.model
        mul_K_L, mul_K_s, mul_K_o1 = self._mul_K_L, self._mul_K_s, self._mul_K_o1
        q = meas.q
        q_dot = meas.q_dot
        q_d, q_dot_d, q_ddot_d, q_dddot_d = ref.q, ref.q_dot, ref.q_ddot, ref.q_dddot

        J, Jd_q = model.kinematics(q, q_dot)  # J(q), J_dot(q, q_dot)
        JT = J.T
        chol, Jp = _pseudo_inverse(J)  # J+ = (J^T J)^-1 J^T, Property 1
        v = J @ q_dot
        e_q = q - q_d
        e_q_dot = q_dot - q_dot_d
        q_dot_r = q_dot_d - mul_K_L(e_q)
        q_ddot_r = q_ddot_d - mul_K_L(e_q_dot)
        v_r = J @ q_dot_r
        s = v - v_r  # (14)
        v_r_dot = Jd_q @ q_dot_r + J @ q_ddot_r
        q_t = q - q_hat
        v_t = v - v_hat

        theta = self.theta_nominal.copy()
        theta[self.adapted_index] = theta_hat
        mass_rows = self._mass_rows
        M_dense: np.ndarray
        if mass_rows is not None:
            # Only masses adapted: M_hat is a constant plus m_i I3 on the linear rows.
            m_lin = theta.take(mass_rows)
            nl = m_lin.shape[0]
            g_hat = np.zeros(self.dim)
            np.multiply(m_lin, self._minus_g0, out=g_hat[:nl])
            M_dense = self._M_base.copy()
            M_dense.flat[self._lin_flat] = m_lin
            M_hat = None
        else:
            M_hat = model.inertia(theta)
            g_hat = model.gravity_vector(theta)
            M_dense = np.zeros((self.dim, self.dim))
            M_dense.flat[self._block_flat] = M_hat.blocks.reshape(-1)
            M_dense.flat[self._tail_flat] = M_hat.tail

        Jp_v_hat = Jp @ v_hat
        q_hat_dot = Jp_v_hat + mul_K_o1(q_t)  # (19)
        # rho: v_r_dot with q_dot replaced by q_hat_dot where it multiplies d/dq (design note,
        # section 5; the paper's (16) prints q_dot there, but its (30), (31), (36) need q_hat_dot).
        x_rho = q_hat_dot if self.rho_velocity == "observer" else q_dot
        Jd_h = model.jacobian_derivative(q, x_rho)
        rho_tail = q_ddot_d - mul_K_L(x_rho - q_dot_d)
        rho = Jd_h @ q_dot_r + J @ rho_tail

        # Observer (17): M_hat v_hat_dot = -g_hat + J+^T tau + J+^T K_q q_t + K_o2 v_t + K_s^T s.
        rhs = Jp.T @ (tau_obs + self._mul_K_q(q_t)) - g_hat
        rhs += self._mul_K_sT(s)
        if self.gyroscopic:
            # Section 7: M_hat v_hat_dot + C_hat(w) w_hat + g_hat = ..., with
            # C_hat(w) w_hat = Yc_obs theta; f_d gains C_hat(w_hat) w_r = Yc_fd theta (w_hat,
            # not the measured w, so that tau_d stays free of q_ddot and tau_d_dot exact).
            Yc_obs = model.gyroscopic_regressor(v, v_hat)
            Yc_fd = model.gyroscopic_regressor(v_hat, v_r)
            rhs -= Yc_obs @ theta
        if dt is None or self.discretization == "euler":
            rhs += self._mul_K_o2(v_t)
            if M_hat is None:
                v_hat_dot = self._solve_masses(m_lin, 0.0, rhs)
            else:
                v_hat_dot = M_hat.solve(rhs)
        else:
            # Semi-implicit in the stiff K_o2 v_t term.
            rhs += self._mul_K_o2(v)
            rhs *= dt
            rhs += M_dense.dot(v_hat)
            if M_hat is None:
                v_next = self._solve_masses(m_lin, dt, rhs)
            elif self._K_o2_blocks is not None:
                if dt != self._shift_dt or self._shift is None:
                    self._shift = (self._K_o2_blocks.blocks * dt, self._K_o2_blocks.tail * dt)
                    self._shift_dt = dt
                shift_blocks, shift_tail = self._shift
                shifted = BlockDiagonal(M_hat.blocks + shift_blocks, M_hat.tail + shift_tail)
                v_next = shifted.solve(rhs)
            else:
                v_next = np.linalg.solve(M_dense + dt * self.g.K_o2, rhs)
            v_next -= v_hat
            v_next /= dt
            v_hat_dot = v_next

        # Adaptation (20), with Y(v_hat_dot) (the paper prints Y(v_hat); design note, section 5).
        Y_rho = self._regressor(rho)
        Y_vd = self._regressor(v_hat_dot)
        if self.gyroscopic:
            # Y_c enters the gradient beside Y(rho) and Y(v_hat_dot), and Y_c(v_hat, v_r)
            # theta_hat_dot beside Y(rho) theta_hat_dot in f_d_dot.
            if self._adapts_all:
                Y_rho += Yc_fd
                Y_vd += Yc_obs
            else:
                Y_rho += Yc_fd[:, self.adapted_index]
                Y_vd += Yc_obs[:, self.adapted_index]
        grad = s @ Y_rho
        grad += v_t @ Y_vd
        theta_hat_dot = self._mul_minus_Gamma1(grad)

        f_d = M_dense.dot(rho) + g_hat - mul_K_s(v_hat - v_r)  # (16)
        if self.gyroscopic:
            f_d += Yc_fd @ theta
        tau_d = JT @ f_d

        # tau_d_dot, exactly (design note, section 5). J+_dot v_hat, with
        # J+_dot = (J^T J)^-1 (J_dot^T - (J_dot^T J + J^T J_dot) J+), as one vector solve.
        Jp_dot_v_hat = dpotrs(chol, Jd_q.T @ (v_hat - J @ Jp_v_hat) - JT @ (Jd_q @ Jp_v_hat))[0]
        q_hat_ddot = Jp_dot_v_hat + Jp @ v_hat_dot + mul_K_o1(q_dot - q_hat_dot)
        if self.rho_velocity == "observer":
            x_rho_dot = q_hat_ddot
        else:
            # q_ddot is not measured: estimate it as J+ (v_hat_dot - J_dot q_dot). The resulting
            # tau_d_dot is approximate (design note, section 5).
            x_rho_dot = Jp @ (v_hat_dot - Jd_q @ q_dot)
        rho_dot = model.jacobian_derivative(q, x_rho_dot) @ q_dot_r
        rho_dot += model.second_order(q, q_dot, x_rho, q_dot_r)
        rho_dot += Jd_h @ q_ddot_r
        rho_dot += Jd_q @ rho_tail
        rho_dot += J @ (q_dddot_d - mul_K_L(x_rho_dot - q_ddot_d))
        f_d_dot = Y_rho @ theta_hat_dot
        f_d_dot += M_dense.dot(rho_dot)
        f_d_dot -= mul_K_s(v_hat_dot - v_r_dot)
        if self.gyroscopic:
            # d/dt [Y_c(v_hat, v_r) theta]: bilinear in (v_hat, v_r), linear in theta.
            inertia = M_hat.blocks[self.n :] if M_hat is not None else self._M_rest_blocks
            f_d_dot += self._gyroscopic_pair(inertia, v_hat_dot, v_r, v_hat, v_r_dot)
        tau_d_dot = Jd_q.T @ f_d
        tau_d_dot += JT @ f_d_dot

        return {
            "J": J,
            "Jp": Jp,
            "v": v,
            "s": s,
            "e_q": e_q,
            "q_t": q_t,
            "v_t": v_t,
            "v_r": v_r,
            "v_r_dot": v_r_dot,
            "rho": rho,
            "M_hat": M_dense,
            "theta": theta,
            "q_hat_dot": q_hat_dot,
            "q_hat_ddot": q_hat_ddot,
            "v_hat_dot": v_hat_dot,
            "theta_hat_dot": theta_hat_dot,
            "f_d": f_d,
            "tau_d": tau_d,
            "tau_d_dot": tau_d_dot,
        }

    def _publish(self, c: dict[str, Any], extra: dict[str, np.ndarray]) -> None:
        """Expose the internal signals of this evaluation (for logging)."""
        self.signals = {
            "e_q": c["e_q"],
            "s": c["s"],
            "q_hat": c["q_hat"],
            "v_hat": c["v_hat"],
            "q_t": c["q_t"],
            "v_t": c["v_t"],
            "theta_hat": c["theta_hat"],
            "tau_d": c["tau_d"],
            "tau_d_dot": c["tau_d_dot"],
            "v_hat_dot": c["v_hat_dot"],
            # d/dq(v_d - Lambda e_q) q_t_dot = v_r_dot - rho: it enters the Lyapunov derivative
            # as the cross term -s^T M (v_r_dot - rho) (design note, section 7).
            "d_rho": c["v_r_dot"] - c["rho"],
            "cross_eq_s": np.array([c["e_q"] @ c["Jp_s"]]),
            **extra,
        }


class ObserverBacksteppingController(_BacksteppingBase):
    """Controller (a): adaptive backstepping with a torque observer, no torque sensor.

    Args:
        model: the non-minimal model of the arm.
        actuator: the actuator model the controller believes (A, D_hat, h_hat); A must be the true
            one (the design assumes A known), D_hat and h_hat are nominal values.
        gains: the gains (see :class:`~adaptive_ctrl.gains.BacksteppingGains`); default values
            as the paper's, sized to the arm.
        adapted: the adapted subset of theta (``"masses"`` as in the paper, ``"all"``, or
            parameter names); the rest is held at ``theta_nominal``.
        theta_nominal: the parameters the controller believes for the non-adapted part (and the
            default initial estimate), shape (n_parameters,); default the true ones.
        initial: initial states (see :class:`ObserverInitialState`).
        rho_velocity: ``"observer"`` (the design: q_hat_dot in rho, exact tau_d_dot) or
            ``"measured"`` (q_dot in rho; tau_d_dot then uses an estimated q_ddot).
        gyroscopic: include the gyroscopic term (design note, section 7) for 3-D arms.
        discretization: ``"semi-implicit"`` (stable at 1 kHz with the paper's gains) or
            ``"euler"`` (forward Euler, for comparison: it diverges at 1 kHz on the paper's
            example).
        adapt_actuator: adapt the actuator parameters theta_a (D_hat, h_hat) by (21). The
            adaptation needs the torque error tau - tau_hat, so this option reads a torque
            sensor (``needs_torque`` becomes true) and needs ``gains.Gamma2``. Off by default:
            without a torque signal the actuator is known nominally (design note, section 5).

    Raises:
        GainError: a gain violates the design's conditions.
        ShapeError: sizes do not match the arm.
    """

    name = "observer_backstepping"
    needs_torque = False

    def _evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference, dt: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        self.check_reference(ref)
        L = self._layout
        q_hat, v_hat = x_c[L["q_hat"]], x_c[L["v_hat"]]
        tau_hat, theta_hat = x_c[L["tau_hat"]], x_c[L["theta_hat"]]
        c = self._core(t, q_hat, v_hat, tau_hat, theta_hat, meas, ref, dt)
        g, act = self.g, self.actuator
        extra: dict[str, np.ndarray] = {}
        if self.adapt_actuator:
            theta_a_hat = x_c[L["theta_a_hat"]]
            act = act.with_parameters(theta_a_hat)  # D_hat, h_hat from theta_a_hat
            extra["theta_a_hat"] = theta_a_hat
        Jp, s, v_t = c["Jp"], c["s"], c["v_t"]
        Jp_s = Jp @ s
        c["Jp_s"] = Jp_s
        injection = self._mul_P_inv(Jp @ (s + v_t))  # P^-1 J+ (s + v_t), (18)
        z1 = tau_hat - c["tau_d"]  # (15)
        h_hat = act.h_at(meas.q, meas.q_dot, t)
        rate = self._mul_minus_A(tau_hat) - h_hat
        rate -= injection
        rate -= Jp_s
        rate += c["tau_d_dot"]
        rate -= self._mul_c1(z1)
        u = act.solve_input(rate, meas.q, meas.q_dot, t)  # (23)
        u_applied = act.saturate(u)
        tau_hat_dot = act.tau_dot(tau_hat, u_applied, meas.q, meas.q_dot, t) + injection  # (18)
        parts = [c["q_hat_dot"], c["v_hat_dot"], tau_hat_dot, c["theta_hat_dot"]]
        if self.adapt_actuator:
            # (21): theta_a_hat_dot = Gamma2 Y_a^T P tau_tilde, tau_tilde = tau_m - tau_hat (the
            # paper's tau_tilde is not measurable without a torque signal; design note, section 5).
            if meas.tau is None:
                raise SensorError(
                    f"{self.name} with adapt_actuator=True needs a torque measurement for (21): "
                    "fit a torque sensor (Sensors(tau=Channel(...)))."
                )
            Y_a = act.regressor(meas.q, meas.q_dot, t, u_applied)
            assert g.Gamma2 is not None
            tau_tilde = np.asarray(meas.tau, dtype=float) - tau_hat
            parts.append(g.Gamma2 @ (Y_a.T @ (g.P @ tau_tilde)))
        x_dot = np.concatenate(parts)
        c.update(q_hat=q_hat, v_hat=v_hat, theta_hat=theta_hat)
        self._publish(c, {"tau_hat": tau_hat, "z1": z1, "u": u, **extra})
        return u, x_dot


class TorqueSensingBacksteppingController(_BacksteppingBase):
    """Controller (b): the same structure with the measured torque tau_m (design note, section 6).

    The observer (17) uses tau_m in place of tau_hat, there is no torque observer (18), and

        z1 = tau_m - tau_d,    u = D_hat^-1 (-A tau_m - h_hat - J+ s + tau_d_dot - c1 z1).

    Arguments are those of :class:`ObserverBacksteppingController` (``initial.tau_hat`` is
    unused). It reads ``Measurement.tau``, so a study must fit a torque sensor.
    """

    name = "torque_sensing_backstepping"
    needs_torque = True
    _has_torque_observer = False

    def _evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference, dt: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        self.check_reference(ref)
        if meas.tau is None:
            raise SensorError(
                f"{self.name} reads the joint torque, but the measurement has no torque: fit a "
                "torque sensor (Sensors(tau=Channel(...)))."
            )
        L = self._layout
        q_hat, v_hat, theta_hat = x_c[L["q_hat"]], x_c[L["v_hat"]], x_c[L["theta_hat"]]
        tau_m = np.asarray(meas.tau, dtype=float)
        c = self._core(t, q_hat, v_hat, tau_m, theta_hat, meas, ref, dt)
        act = self.actuator
        z1 = tau_m - c["tau_d"]
        h_hat = act.h_at(meas.q, meas.q_dot, t)
        Jp_s = c["Jp"] @ c["s"]
        c["Jp_s"] = Jp_s
        rate = self._mul_minus_A(tau_m) - h_hat
        rate -= Jp_s
        rate += c["tau_d_dot"]
        rate -= self._mul_c1(z1)
        u = act.solve_input(rate, meas.q, meas.q_dot, t)
        x_dot = np.concatenate((c["q_hat_dot"], c["v_hat_dot"], c["theta_hat_dot"]))
        c.update(q_hat=q_hat, v_hat=v_hat, theta_hat=theta_hat)
        self._publish(c, {"tau_m": tau_m, "z1": z1, "u": u})
        return u, x_dot
