r"""The paper's controllers: adaptive backstepping through the actuator dynamics.

Controller (a), :class:`ObserverBacksteppingController`, estimates the joint torque with an
adaptive observer and never reads a torque sensor. Controller (b),
:class:`TorqueSensingBacksteppingController`, is the paper's comparison: the same structure with
the measured torque in place of the estimate. Both follow
``docs/theory.md`` (sections 4 to 7), which restates the paper's equations with its typos
fixed and cites them by number.

Notation (all computed from the measured q, q_dot and the desired q_d and its derivatives)::

    e_q = q - q_d,  q_dot_r = q_dot_d - K_L e_q,  v = J q_dot,  v_r = J q_dot_r,  s = v - v_r  (14)
    s_q = J+ s = q_dot - q_dot_r,  v_r_dot = J_dot(q, q_dot) q_dot_r + J q_ddot_r
    q_t = q - q_hat,  v_t = v - v_hat

Controller (a) has the state (q_hat, v_hat, tau_hat, theta_hat) and evaluates, in this order,

    q_hat_dot = J+ v_hat + K_o1 q_t                                                     (19)
    rho       = J_dot(q, q_hat_dot) q_dot_r + J (q_ddot_d - K_L (q_hat_dot - q_dot_d))
    M_hat v_hat_dot = -g_hat + J+^T (tau_hat - F_hat(J+ v_hat)) + J+^T K_q q_t
                      + K_o2 v_t + K_s^T s                                              (17)
    theta_hat_dot   = -Gamma1 (Y(v_r_dot)^T s + Y(v_hat_dot)^T v_t)                     (20)
    f_d   = M_hat rho + g_hat - K_s (v_hat - v_r),   tau_d = J^T f_d + F_hat(q_dot_r)   (16)
    z1 = tau_hat - tau_d                                                                (15)
    u  = D_hat^-1 (-A tau_hat - h_hat - P^-1 J+ (s + v_t) - Z J+ s + tau_d_dot - c1 z1) (23)
    tau_hat_dot = A tau_hat + D_hat u + h_hat + P^-1 J+ (s + v_t)                       (18)

with the exact tau_d_dot of docs/theory.md (section 5), which needs the third derivative of q_d
and no acceleration measurement. F_hat is the joint friction the controller believes (the URDF's
damping and Coulomb friction by default; :class:`~adaptive_ctrl.model.JointFriction`); the
paper has none.

Two observer forms are offered (``observer=``):

* ``"range"`` (the default): v_hat = J w stays in the range of J, with w in R^n. This is (17)
  premultiplied by J^T,

      M_q w_dot = -J^T (M_hat J_dot(q, q_dot) w + g_hat) + tau_hat - F_hat(w) + K_q q_t
                  + J^T K_o2 J (q_dot - w) + J^T K_s^T s,        M_q = J^T M_hat J,

  and J+ v_hat = w, J+ v_t = q_dot - w for any left inverse. The term v_t^T J_perp f_0 that the
  paper's proof drops (eq. (35) claims v_t^T J^- = 0) is then exactly zero, and the observer's
  modes are those of the joint-space mass matrix, not of the lightest body's inertia.
* ``"paper"``: v_hat in R^{6n} as printed, (17).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ..exceptions import GainError, SensorError, ShapeError
from ..model.actuators import Actuator
from ..model.friction import JointFriction
from ..model.nonminimal import NonMinimalModel
from ..model.physical import PhysicalSet, natural_rate, natural_step
from . import compiled
from .base import Controller, Measurement, Reference, check_state
from .compiled import CompiledStep
from .gains import BacksteppingGains, ResolvedGains

__all__ = [
    "ObserverBacksteppingController",
    "ObserverInitialState",
    "TorqueSensingBacksteppingController",
]

_OBSERVERS = ("range", "paper")
_FRICTION = ("nominal", "adapt", "none")
_DISCRETIZATIONS = ("semi-implicit", "trapezoidal", "euler")


def _cholesky(gram: np.ndarray) -> tuple[np.ndarray, bool]:  # (factor, lower), for cho_solve
    """The Cholesky factor of J^T J, with a clear error when J lost column rank."""
    try:
        return scipy.linalg.cho_factor(gram, check_finite=False)
    except np.linalg.LinAlgError:
        raise ArithmeticError(
            "J^T J is not positive definite: the stacked Jacobian lost column rank (a joint "
            "whose axis carries no inertia?)."
        ) from None


def gyroscopic_acts(
    model: NonMinimalModel, theta_nominal: np.ndarray, adapted_index: np.ndarray
) -> bool:
    """Whether the gyroscopic term can be non-zero on this arm (docs/theory.md, section 7).

    It is C(v) v_r = col[0, w_r,i x (I_i w_i), 0] with I_i the nominal inertia plus any adapted
    entries: checked at a few seeded random configurations and velocities, the nominal term and
    the regressor columns of the adapted parameters, against 1e-12 of their scale.
    """
    rng = np.random.default_rng(0)
    n = model.n
    adapted = np.asarray(adapted_index, dtype=int)
    for _ in range(4):
        J = model.jacobian(rng.uniform(-np.pi, np.pi, n))
        v, v_r = J @ rng.standard_normal(n), J @ rng.standard_normal(n)
        term = model.gyroscopic(theta_nominal, v, v_r)
        Y = model.gyroscopic_regressor(v, v_r)
        scale = float(np.linalg.norm(v) * np.linalg.norm(v_r)) * max(
            float(np.abs(theta_nominal).max()), 1e-300
        )
        if np.abs(term).max() > 1e-12 * scale:
            return True
        if adapted.size and np.abs(Y[:, adapted]).max() > 1e-12 * float(
            np.linalg.norm(v) * np.linalg.norm(v_r)
        ):
            return True
    return False


@dataclass(frozen=True)
class ObserverInitialState:
    """Initial values of the controller states; ``None`` picks a default from the measurements.

    Attributes:
        q_hat: (n,), default the measured q(0).
        v_hat: (dim,) or a scalar for all rows, default J(q(0)) q_dot(0). The range observer
            starts from its projection w(0) = J+ v_hat(0).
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
    _has_torque_observer = True

    _signals_in_row = False
    _compiled: CompiledStep | None = None

    def __init__(
        self,
        model: NonMinimalModel,
        actuator: Actuator,
        gains: BacksteppingGains | None = None,
        *,
        adapted: str | Sequence[str] = "masses",
        theta_nominal: np.ndarray | None = None,
        initial: ObserverInitialState | None = None,
        observer: str = "range",
        friction: str = "nominal",
        friction_nominal: JointFriction | None = None,
        rho_velocity: str = "observer",
        gyroscopic: bool | None = None,
        discretization: str = "semi-implicit",
        adapt_actuator: bool = False,
        kernel: str = "auto",
        adaptation: str = "projected",
        physical: PhysicalSet | None = None,
        natural_gain: float | None = None,
    ) -> None:
        super().__init__()
        if actuator.n != model.n:
            raise ShapeError(f"the actuator drives {actuator.n} joints but the arm has {model.n}.")
        _check_choice("observer", observer, _OBSERVERS)
        _check_choice("friction", friction, _FRICTION)
        _check_choice("rho_velocity", rho_velocity, ("observer", "measured"))
        _check_choice("discretization", discretization, _DISCRETIZATIONS)
        _check_choice("kernel", kernel, ("auto", "numba", "numpy"))
        _check_choice("adaptation", adaptation, _ADAPTATIONS)
        self.model = model
        self.actuator = actuator
        self.n = n = model.n
        self.dim = dim = model.dim
        self.adapted_index = model.select(adapted)
        self.adapted_names = tuple(model.parameter_names[i] for i in self.adapted_index)
        nominal = model.true_parameters() if theta_nominal is None else theta_nominal
        self.theta_nominal = model.check_parameters(nominal, "theta_nominal").copy()
        if gains is None:
            gains = BacksteppingGains.for_arm(
                model, actuator, theta_nominal=self.theta_nominal, adapted=self.adapted_names
            )
        self.gains = gains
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
        self.friction_mode = friction
        n_f = 2 * n if friction == "adapt" else 0
        if friction == "adapt" and self.gains.Gamma_f is None:
            raise GainError(
                "friction='adapt' needs the gain Gamma_f (2n x 2n, for [b_1..b_n, f_c,1..f_c,n]); "
                "BacksteppingGains.for_arm provides one."
            )
        self.g: ResolvedGains = self.gains.resolve(n, dim, p, actuator.A, n_a, n_f)
        if friction_nominal is None:
            friction_nominal = (
                JointFriction.none(n) if friction == "none" else JointFriction.of_arm(model.arm)
            )
        if friction_nominal.n != n:
            raise ShapeError(f"friction_nominal has {friction_nominal.n} joints; the arm has {n}.")
        self.friction_nominal = friction_nominal
        self.initial = initial if initial is not None else ObserverInitialState()
        self.observer = observer
        self.rho_velocity = rho_velocity
        if gyroscopic is None:
            gyroscopic = gyroscopic_acts(model, self.theta_nominal, self.adapted_index)
        elif not isinstance(gyroscopic, bool | np.bool_):
            raise GainError(f"gyroscopic must be True, False or None (auto); got {gyroscopic!r}.")
        self.gyroscopic = bool(gyroscopic)
        self.discretization = discretization
        self._trapezoid: dict[str, Any] | None = None  # the last stage of the trapezoidal step
        self._A = np.asarray(actuator.A, dtype=float)
        self._layout = self._state_layout()
        self._setup_adaptation(adaptation, physical, natural_gain)
        if discretization == "trapezoidal" and (adaptation == "natural" or self.adapt_actuator):
            raise GainError(
                "discretization='trapezoidal' steps the gradient law (20) and a known actuator; "
                f"with {'adaptation=natural' if adaptation == 'natural' else 'adapt_actuator'} "
                "use discretization='semi-implicit'."
            )
        self.kernel = self._resolve_kernel(kernel)
        self._compiled: CompiledStep | None = None
        self.signal_row: np.ndarray | None = None
        self.signal_layout: dict[str, slice] | None = None

    def _setup_adaptation(
        self, adaptation: str, physical: PhysicalSet | None, natural_gain: float | None
    ) -> None:
        """The adaptation law of theta_hat and the set that keeps it physical."""
        self.adaptation = adaptation
        idx = self.adapted_index
        if physical is None:
            physical = PhysicalSet(self.model, idx) if adaptation != "gradient" else None
        elif not isinstance(physical, PhysicalSet):
            raise GainError(f"physical must be a PhysicalSet or None; got {physical!r}.")
        elif not np.array_equal(physical.adapted_index, idx):
            raise GainError(
                "physical was built for other adapted parameters; build it with "
                "PhysicalSet(model, controller.adapted_index)."
            )
        self.physical = physical
        self.natural_gain: float | None = None
        if adaptation == "natural":
            assert physical is not None
            if natural_gain is None:
                # The gain that matches Gamma1 at the nominal parameters (median over them):
                # the natural law's metric inverse H^-1(theta) replaces diag(Gamma1) / gain.
                nominal = self.theta_nominal[idx]
                h_inv = np.array(
                    [
                        -natural_rate(physical, nominal, e, 1.0)[j]
                        for j, e in enumerate(np.eye(len(idx)))
                    ]
                )
                natural_gain = float(np.median(np.diag(self.g.Gamma1) / h_inv))
            if not (np.isfinite(natural_gain) and natural_gain > 0.0):
                raise GainError(f"natural_gain must be positive; got {natural_gain!r}.")
            self.natural_gain = float(natural_gain)
        self._theta_slice = self._layout["theta_hat"]
        self._gradient: np.ndarray | None = None
        self.projection_stats = _ProjectionStats()

    def __repr__(self) -> str:
        """The options that define the controller (recorded in a run's settings)."""
        adapted = self.adapted_names
        shown = ", ".join(adapted) if len(adapted) <= 4 else f"{len(adapted)} parameters"
        return (
            f"{type(self).__name__}(arm={self.model.arm.name!r}, adapted=[{shown}], "
            f"observer={self.observer!r}, friction={self.friction_mode!r}, "
            f"rho_velocity={self.rho_velocity!r}, gyroscopic={self.gyroscopic}, "
            f"adaptation={self.adaptation!r}, discretization={self.discretization!r}, "
            f"kernel={self.kernel!r})"
        )

    def adaptation_summary(self) -> dict[str, Any]:
        """The adaptation law, and how often and how far the projection acted (JSON values).

        ``projections`` counts the control periods whose estimate the projection moved,
        ``max_distance`` and ``total_distance`` are the largest and the summed Euclidean moves
        of theta_hat, ``first_time`` the first period it acted [s] (``None`` if never).
        """
        out: dict[str, Any] = {"law": self.adaptation, **self.projection_stats.as_dict()}
        if self.natural_gain is not None:
            out["natural_gain"] = self.natural_gain
        return out

    def _resolve_kernel(self, kernel: str) -> str:
        """``"numba"`` or ``"numpy"``: the one asked for; for ``"auto"``, numba where it applies."""
        if kernel == "numpy":
            return kernel
        reason = compiled.unsupported(self)
        if kernel == "numba":
            if reason is not None:
                raise GainError(f"kernel='numba' does not cover {reason}; use kernel='numpy'.")
            if not compiled.available():
                raise GainError(
                    "kernel='numba' needs numba (pip install numba); kernel='numpy' runs the "
                    "same equations without it."
                )
            return kernel
        return "numba" if reason is None and compiled.available() else "numpy"

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """The internal signals of the last evaluation, by name.

        Copies: the compiled step keeps them in :attr:`signal_row`, which
        :func:`~adaptive_ctrl.sim.simulate` logs as it is.
        """
        if self._signals_in_row and self._compiled is not None:
            row = self._compiled.row
            return {name: row[sl].copy() for name, sl in self._compiled.layout.items()}
        return self._signals

    @signals.setter
    def signals(self, value: dict[str, np.ndarray]) -> None:
        self._signals = value
        self._signals_in_row = False

    def compiled_step(self, *, quiet: bool = False) -> CompiledStep:
        """The compiled step (built on first use; ``kernel="numba"`` only)."""
        if self._compiled is None:
            if self.kernel != "numba":
                raise GainError(f"{self.name} runs kernel={self.kernel!r}, not the compiled step.")
            self._compiled = compiled.CompiledStep(self, quiet=quiet)
            self.signal_row = self._compiled.row
            self.signal_layout = self._compiled.layout
        return self._compiled

    # -- state ----------------------------------------------------------------------------------
    def _state_layout(self) -> dict[str, slice]:
        sizes = [("q_hat", self.n)]
        sizes.append(("w", self.n) if self.observer == "range" else ("v_hat", self.dim))
        if self._has_torque_observer:
            sizes.append(("tau_hat", self.n))
        sizes.append(("theta_hat", len(self.adapted_index)))
        if self.friction_mode == "adapt":
            sizes.append(("theta_f_hat", 2 * self.n))
        if self.g.Gamma_d is not None:
            sizes.append(("d_hat", self.n))
        if self.adapt_actuator:
            sizes.append(("theta_a_hat", self.actuator.n_parameters))
        layout, start = {}, 0
        for name, size in sizes:
            layout[name] = slice(start, start + size)
            start += size
        return layout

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
        q_dot = np.asarray(meas.q_dot, dtype=float)
        parts: dict[str, np.ndarray] = {}
        parts["q_hat"] = self._vector(init.q_hat, q, self.n, "q_hat")
        J = self.model.jacobian(q)
        if init.v_hat is not None and np.ndim(init.v_hat) == 0:
            v_hat = np.full(self.dim, float(init.v_hat))
        else:
            v_hat = self._vector(init.v_hat, J @ q_dot, self.dim, "v_hat")
        if self.observer == "range":
            parts["w"] = (
                q_dot.copy() if init.v_hat is None else self.model.pseudo_inverse(J) @ v_hat
            )
        else:
            parts["v_hat"] = v_hat
        if self._has_torque_observer:
            parts["tau_hat"] = self._vector(init.tau_hat, np.zeros(self.n), self.n, "tau_hat")
        nominal = self.theta_nominal[self.adapted_index]
        parts["theta_hat"] = self._vector(
            init.theta_hat, nominal, len(self.adapted_index), "theta_hat"
        )
        self.projection_stats = _ProjectionStats()
        if self.adaptation != "gradient":
            assert self.physical is not None
            projected, distance = self.physical.project(parts["theta_hat"])
            if distance > 0.0:  # a non-physical initial estimate starts on the set
                parts["theta_hat"] = projected
                self.projection_stats.add(t0, distance)
        if self.friction_mode == "adapt":
            parts["theta_f_hat"] = self.friction_nominal.parameters
        if self.g.Gamma_d is not None:
            parts["d_hat"] = np.zeros(self.n)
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
        if self.kernel == "numba":
            self._check_inputs(meas, ref)
            kernel = self.compiled_step()
            u, x_dot = kernel.evaluate(x_c, t, meas, ref)
            self._signals_in_row = True
            if self.adaptation == "projected":
                assert self.physical is not None
                sl = self._theta_slice
                rate = self.physical.project_rate(x_c[sl], x_dot[sl], self.g.Gamma1)
                if not np.array_equal(rate, x_dot[sl]):
                    # The projection acts: tau_d_dot must carry the projected rate, which the
                    # numpy form computes in place (the kernel has only the paper's (20)).
                    return self._evaluate(t, x_c, meas, ref, None)
            return u, x_dot
        check_state(x_c, self._layout, "x_c")
        return self._evaluate(t, x_c, meas, ref, None)

    def _check_inputs(self, meas: Measurement, ref: Reference) -> None:
        """What the numpy path checks on the way in: the reference order, a torque for (b)."""
        self.check_reference(ref)
        if self.needs_torque and meas.tau is None:
            raise SensorError(
                f"{self.name} reads the joint torque, but the measurement has no torque: fit a "
                "torque sensor (Sensors(tau=Channel(...)))."
            )

    def step(self, t: float, meas: Measurement, ref: Reference, dt: float) -> np.ndarray:
        """Digital form at period dt [s]: semi-implicit in the stiff observer term (section 5).

        The state advances by dt times the derivative of :meth:`evaluate`, except that the
        observer velocity takes the semi-implicit update (M_hat + dt K_o2) v_hat_next =
        M_hat v_hat + dt (...) (range form: (M_q + dt J^T K_o2 J) w_next = M_q w + dt (...)),
        whose increment is also the v_hat_dot used in (20) and in tau_d_dot.
        """
        if self.discretization == "trapezoidal":
            return self._trapezoidal_step(t, meas, ref, dt)
        # The natural law steps from the estimate before the update; the others need no copy.
        theta_before = (
            self.state[self._theta_slice].copy() if self.adaptation == "natural" else None
        )
        if self.kernel == "numba":
            self._check_inputs(meas, ref)
            kernel = self.compiled_step()
            u, self.state = kernel.step(self.state, t, meas, ref, dt)
            self._signals_in_row = True
            self._keep_physical(t, theta_before, dt)
            return u
        check_state(self.state, self._layout)
        u, x_dot = self._evaluate(t, self.state, meas, ref, dt)
        self.state = self.state + dt * x_dot
        self._keep_physical(t, theta_before, dt)
        self._clip_friction()
        return u

    def _evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference, dt: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    # -- the trapezoidal step (docs/theory.md, section 12) --------------------------------------
    def _trapezoidal_step(
        self, t: float, meas: Measurement, ref: Reference, dt: float
    ) -> np.ndarray:
        """Finish the step over [t - dt, t] with the sample at t, then start the next one.

        The state held between samples is a predictor. At the sample t the trapezoidal
        corrector over the last period uses the derivative at both ends: at t - dt (stored) and
        at the predictor with the measurement taken at t and the input that was held. The
        observer's stiff part (K_o2 and the friction's slope) is stepped exactly, its forcing
        linear over the period (:class:`_StiffPart`); the predictor is the exponential Euler
        step. The law (23) is then evaluated at the corrected state; the input returned, held
        over the next period, is the law's extrapolated to the middle of that period.
        """
        prev = self._trapezoid
        x = self.state
        corrected = (
            prev is not None
            and prev["dt"] == dt
            and abs(t - prev["t"] - dt) <= 0.5 * dt  # the next sample, on a clock that jitters
            and np.array_equal(x, prev["x_pred"])
        )
        if corrected:
            assert prev is not None
            u_eval, f_pred = self.evaluate(t, x, meas, ref)
            f_pred = f_pred.copy()
            # (18) over the last period integrated the input that was held, not this one.
            self._held_input(f_pred, x, prev["u"], u_eval, meas, t)
            stiff = _StiffPart(*self._observer_operator(x, meas), dt)
            ob = self._observer_slice
            x_new = prev["x"] + 0.5 * dt * (prev["f"] + f_pred)
            # The observer's M x_dot = b - L x, b linear over the period (exponential trapezoid).
            b_old = prev["f"][ob] + stiff.A @ prev["x"][ob]
            b_new = f_pred[ob] + stiff.A @ x[ob]
            x_new[ob] = stiff.step(prev["x"][ob], b_old, b_new)
            self.state = x_new
            self._keep_physical(t, None, dt)
            self._clip_friction()
        else:
            stiff = _StiffPart(*self._observer_operator(x, meas), dt)
        x = self.state
        u, f = self.evaluate(t, x, meas, ref)
        u_law = u
        if corrected:
            assert prev is not None
            # The input held over the next period is the law's, extrapolated to the middle of
            # that period: the hold then delays it by O(T^2), not T/2.
            u = u_law + 0.5 * (u_law - prev["u_law"])
            self._held_input(f, x, u, u_law, meas, t)
        ob = self._observer_slice
        x_pred = x + dt * f
        # The predictor: exponential Euler in the observer's stiff part.
        b = f[ob] + stiff.A @ x[ob]
        x_pred[ob] = stiff.step(x[ob], b, b)
        self._trapezoid = {
            "t": t,
            "dt": dt,
            "x": x.copy(),
            "f": f.copy(),
            "u": self.actuator.saturate(u),
            "u_law": u_law,
        }
        self.state = x_pred
        self._keep_physical(t, None, dt)
        self._clip_friction()
        self._trapezoid["x_pred"] = self.state.copy()
        return u

    def _held_input(
        self, f: np.ndarray, x: np.ndarray, held: np.ndarray, u: np.ndarray,
        meas: Measurement, t: float,
    ) -> None:  # fmt: skip
        """Make f's tau_hat_dot (18) that of the input ``held`` in place of ``u`` (in place)."""
        if not self._has_torque_observer:
            return
        sl = self._layout["tau_hat"]
        act = self.actuator
        f[sl] += act.tau_dot(x[sl], act.saturate(held), meas.q, meas.q_dot, t) - act.tau_dot(
            x[sl], act.saturate(u), meas.q, meas.q_dot, t
        )

    @property
    def _observer_slice(self) -> slice:
        return self._layout["w" if self.observer == "range" else "v_hat"]

    def _observer_operator(
        self, x_c: np.ndarray, meas: Measurement
    ) -> tuple[np.ndarray, np.ndarray]:
        """(M, L) of the observer's form M x_dot = r + K v - L x at this state.

        Range form: M = J^T M_hat J, K = J^T K_o2 J, L = K + diag(F_hat'(w)), v = q_dot. Paper
        form: M = M_hat, K = K_o2, L = K + J+^T diag(F_hat'(J+ v_hat)) J+, v = J q_dot.
        """
        model, lay = self.model, self._layout
        theta = self.theta_nominal.copy()
        theta[self.adapted_index] = x_c[lay["theta_hat"]]
        friction = self.friction_nominal
        if self.friction_mode == "adapt":
            friction = friction.with_parameters(x_c[lay["theta_f_hat"]])
        J = model.jacobian(meas.q)
        M_hat = model.inertia(theta)
        K_o2 = self.g.K_o2
        if self.observer == "range":
            w = x_c[lay["w"]]
            K = J.T @ K_o2 @ J
            return M_hat.congruence(J), K + np.diag(friction.slope(w))
        J_plus = np.linalg.solve(J.T @ J, J.T)
        slope = friction.slope(J_plus @ x_c[lay["v_hat"]])
        K = np.asarray(K_o2, dtype=float)
        return M_hat.dense(), K + J_plus.T @ (slope[:, None] * J_plus)

    def _clip_friction(self) -> None:
        if self.friction_mode == "adapt":
            friction = self.state[self._layout["theta_f_hat"]]
            np.maximum(friction, 0.0, out=friction)  # the projection of the friction estimates

    # -- the adaptation law ---------------------------------------------------------------------
    def _theta_rate(
        self, theta_hat: np.ndarray, gradient: np.ndarray, dt: float | None
    ) -> np.ndarray:
        """theta_hat_dot from the gradient Y^T s (+ Y^T v_t) of (20), by the chosen law.

        ``"gradient"`` and ``"projected"``: -Gamma1 gradient, the paper's (20); in continuous
        time the projected law passes it through the smooth projection (its digital step
        projects the estimate after the update instead). ``"natural"``: -gain H(theta_hat)^-1
        gradient, H the Hessian of the log-det barrier of the pseudo-inertia.
        """
        self._gradient = gradient
        if self.adaptation == "natural":
            assert self.physical is not None and self.natural_gain is not None
            return natural_rate(self.physical, theta_hat, gradient, self.natural_gain)
        rate = -self.g.Gamma1 @ gradient
        if self.adaptation == "projected" and dt is None:
            assert self.physical is not None
            return self.physical.project_rate(theta_hat, rate, self.g.Gamma1)
        return rate

    def _keep_physical(self, t: float, theta_before: np.ndarray | None, dt: float) -> None:
        """After a digital step: the natural law's exact step, or the projection."""
        if self.adaptation == "gradient":
            return
        assert self.physical is not None
        theta = self.state[self._theta_slice]
        if self.adaptation == "natural":
            assert theta_before is not None and self._gradient is not None
            assert self.natural_gain is not None
            theta[:] = natural_step(
                self.physical, theta_before, self._gradient, self.natural_gain, dt
            )
            return
        projected, distance = self.physical.project(theta)
        if distance > 0.0:
            theta[:] = projected
            self.projection_stats.add(t, distance)

    # -- the shared computation -----------------------------------------------------------------
    def _core(
        self,
        x_c: np.ndarray,
        tau_obs: np.ndarray,
        meas: Measurement,
        ref: Reference,
        dt: float | None,
    ) -> dict[str, Any]:
        """Everything up to tau_d and tau_d_dot; ``tau_obs`` is tau_hat (a) or tau_m (b).

        With ``dt`` given (and ``discretization="semi-implicit"``), v_hat_dot is the increment of
        the semi-implicit update of section 5 of docs/theory.md.
        """
        model, g, L = self.model, self.g, self._layout
        q, q_dot = meas.q, meas.q_dot
        q_d, q_dot_d, q_ddot_d, q_dddot_d = ref.q, ref.q_dot, ref.q_ddot, ref.q_dddot
        q_hat, theta_hat = x_c[L["q_hat"]], x_c[L["theta_hat"]]
        theta = self.theta_nominal.copy()
        theta[self.adapted_index] = theta_hat
        friction = self.friction_nominal
        if self.friction_mode == "adapt":
            friction = friction.with_parameters(x_c[L["theta_f_hat"]])

        # Reference signals (section 4), eq. (14).
        J, Jd = model.kinematics(q, q_dot)  # J(q), J_dot(q, q_dot)
        JT = J.T
        chol = _cholesky(JT @ J)
        e_q = q - q_d
        e_q_dot = q_dot - q_dot_d
        q_dot_r = q_dot_d - g.K_L @ e_q
        q_ddot_r = q_ddot_d - g.K_L @ e_q_dot
        v = J @ q_dot
        v_r = J @ q_dot_r
        s = v - v_r  # (14)
        s_q = q_dot - q_dot_r  # J+ s
        v_r_dot = Jd @ q_dot_r + J @ q_ddot_r
        q_t = q - q_hat

        M_hat = model.inertia(theta)
        g_hat = model.gravity_vector(theta)
        # Observer force (17) without the M_hat v_hat_dot and K_o2 terms; the gyroscopic
        # extension (section 7) adds -C_hat(v) v_hat = -Y_c(v, v_hat) theta below.
        if self.observer == "range":
            w = x_c[L["w"]]
            v_hat = J @ w
        else:
            v_hat = x_c[L["v_hat"]]
            Jp_T = scipy.linalg.cho_solve(chol, JT, check_finite=False).T  # J+^T
            w = Jp_T.T @ v_hat  # J+ v_hat
        v_t = v - v_hat
        force = g.K_s @ s - g_hat  # K_s is symmetric (checked), so K_s^T s = K_s s
        if self.gyroscopic:
            Yc_obs = model.gyroscopic_regressor(v, v_hat)
            Yc_fd = model.gyroscopic_regressor(v_hat, v_r)
            force -= Yc_obs @ theta
        # The observer's joint torque: tau_obs + K_q q_t (17) less the friction it believes,
        # acting at the observer's own velocity J+ v_hat: then (q_dot - J+ v_hat)^T
        # (F(J+ v_hat) - F(q_dot)) <= 0 is dissipative, where the friction at the measured
        # q_dot would feed every torque error through 1/(M_q) of a light wrist. The friction's
        # slope is implicit in the digital update (it can be 1e5 1/s over a light wrist).
        tau_net = tau_obs + g.K_q @ q_t - friction.torque(w)
        if g.Gamma_d is not None:
            # The joint-torque disturbance estimate d_hat: the torque the model misses (friction,
            # actuator gain and lag, payload, ...), resisting like friction
            # (docs/guide/robustness.md).
            d_hat = x_c[L["d_hat"]]
            tau_net = tau_net - d_hat
        slope = friction.slope(w)
        semi_implicit = dt is not None and self.discretization == "semi-implicit"
        if self.observer == "range":
            # (17) premultiplied by J^T, with v_hat = J w (module docstring).
            M_q = M_hat.congruence(J)
            K_q2 = JT @ g.K_o2 @ J
            rhs = JT @ (force - M_hat.dot(Jd @ w)) + tau_net
            if semi_implicit:
                assert dt is not None
                lhs = M_q + dt * (K_q2 + np.diag(slope))
                w_next = np.linalg.solve(lhs, M_q @ w + dt * (rhs + K_q2 @ q_dot + slope * w))
                w_dot = (w_next - w) / dt
            else:
                w_dot = np.linalg.solve(M_q, rhs + K_q2 @ (q_dot - w))
            v_hat_dot = Jd @ w + J @ w_dot
            Jp_v_hat, Jp_v_hat_dot = w, w_dot  # J+ v_hat and d/dt (J+ v_hat)
        else:
            rhs = force + Jp_T @ tau_net
            if semi_implicit:
                assert dt is not None
                M_dense = M_hat.dense()
                D_v = Jp_T @ (slope[:, None] * Jp_T.T)  # J+^T diag(F') J+
                v_next = np.linalg.solve(
                    M_dense + dt * (g.K_o2 + D_v),
                    M_dense @ v_hat + dt * (rhs + g.K_o2 @ v + D_v @ v_hat),
                )
                v_hat_dot = (v_next - v_hat) / dt
            else:
                v_hat_dot = M_hat.solve(rhs + g.K_o2 @ v_t)
            Jp_v_hat = w
            # d/dt (J+ v_hat) = J+_dot v_hat + J+ v_hat_dot, with
            # J+_dot = (J^T J)^-1 (J_dot^T - (J_dot^T J + J^T J_dot) J+) (section 5).
            Jp_dot_v_hat = scipy.linalg.cho_solve(
                chol, Jd.T @ (v_hat - J @ Jp_v_hat) - JT @ (Jd @ Jp_v_hat), check_finite=False
            )
            Jp_v_hat_dot = Jp_dot_v_hat + Jp_T.T @ v_hat_dot
        q_hat_dot = Jp_v_hat + g.K_o1 @ q_t  # (19)
        q_hat_ddot = Jp_v_hat_dot + g.K_o1 @ (q_dot - q_hat_dot)

        # rho: v_r_dot with q_dot replaced by q_hat_dot where it multiplies d/dq (docs/theory.md,
        # section 5; the paper's (16) prints q_dot there, but its (30), (31), (36) need
        # q_hat_dot).
        x_rho = q_hat_dot if self.rho_velocity == "observer" else q_dot
        Jd_rho = model.jacobian_derivative(q, x_rho)
        rho_tail = q_ddot_d - g.K_L @ (x_rho - q_dot_d)
        rho = Jd_rho @ q_dot_r + J @ rho_tail

        # Adaptation (20): Y(v_r_dot)^T s, the paper's rho defined under (22) with the measured
        # q_dot (docs/theory.md, section 5), and Y(v_hat_dot)^T v_t (the paper prints Y(v_hat)).
        idx = self.adapted_index
        Y_s = model.regressor(v_r_dot)
        Y_v = model.regressor(v_hat_dot)
        Y_rho = model.regressor(rho)
        if self.gyroscopic:
            # Y_c(v_hat, v_r) pairs with s, Y_c(v, v_hat) with v_t (section 7).
            Y_s += Yc_fd
            Y_v += Yc_obs
            Y_rho += Yc_fd
        gradient = (s @ Y_s + v_t @ Y_v)[idx]
        theta_hat_dot = self._theta_rate(theta_hat, gradient, dt)

        # Desired force and torque (16); tau_d adds the friction believed at q_dot_r.
        f_d = M_hat.dot(rho) + g_hat - g.K_s @ (v_hat - v_r)
        if self.gyroscopic:
            f_d += Yc_fd @ theta
        tau_d = JT @ f_d + friction.torque(q_dot_r)
        if g.Gamma_d is not None:
            tau_d = tau_d + d_hat

        # tau_d_dot, exactly (docs/theory.md, section 5).
        if self.rho_velocity == "observer":
            x_rho_dot = q_hat_ddot
        else:
            # q_ddot is not measured: estimate it as J+ (v_hat_dot - J_dot q_dot). The resulting
            # tau_d_dot is approximate (docs/theory.md, section 5).
            x_rho_dot = scipy.linalg.cho_solve(chol, JT @ (v_hat_dot - Jd @ q_dot))
        rho_dot = (
            model.jacobian_derivative(q, x_rho_dot) @ q_dot_r
            + model.second_order(q, q_dot, x_rho, q_dot_r)
            + Jd_rho @ q_ddot_r
            + Jd @ rho_tail
            + J @ (q_dddot_d - g.K_L @ (x_rho_dot - q_ddot_d))
        )
        d_theta = np.zeros(theta.shape[0])
        d_theta[idx] = theta_hat_dot
        f_d_dot = Y_rho @ d_theta + M_hat.dot(rho_dot) - g.K_s @ (v_hat_dot - v_r_dot)
        if self.gyroscopic:
            # d/dt [Y_c(v_hat, v_r) theta] at fixed theta: bilinear in (v_hat, v_r).
            f_d_dot += model.gyroscopic(theta, v_hat_dot, v_r) + model.gyroscopic(
                theta, v_hat, v_r_dot
            )
        tau_d_dot = Jd.T @ f_d + JT @ f_d_dot + friction.slope(q_dot_r) * q_ddot_r

        extra_dot: dict[str, np.ndarray] = {}
        if self.friction_mode == "adapt":
            # Friction adaptation: s_q^T Y_f(q_dot_r) and (J+ v_t)^T Y_f(J+ v_hat) cancel the
            # friction-estimate terms of V_dot (docs/guide/any-arm.md, friction).
            assert g.Gamma_f is not None  # checked in __init__
            theta_f_hat_dot = -g.Gamma_f @ (
                friction.regressor_transpose(q_dot_r, s_q)
                + friction.regressor_transpose(Jp_v_hat, q_dot - Jp_v_hat)
            )
            # Friction is physical only with b, f_c >= 0 (a negative coefficient injects energy
            # and breaks the monotonicity the V_dot terms rely on): the standard projection onto
            # the positive orthant stops an estimate at zero. It only removes a term
            # -theta_f_tilde^T Gamma_f^-1 (...) <= 0 from V_dot (diagonal Gamma_f, true values
            # >= 0); step() clips the digital update too.
            theta_f_hat = friction.parameters
            theta_f_hat_dot = np.where(
                (theta_f_hat <= 0.0) & (theta_f_hat_dot < 0.0), 0.0, theta_f_hat_dot
            )
            tau_d_dot = tau_d_dot + friction.regressor_product(q_dot_r, theta_f_hat_dot)
            extra_dot["theta_f_hat"] = theta_f_hat_dot
        if g.Gamma_d is not None:
            # d_hat adapts as a constant joint torque would (the friction law above with the
            # basis 1): its terms of V_dot, s_q^T d_t + (J+ v_t)^T d_t, cancel against
            # d_t^T Gamma_d^-1 d_t_dot.
            d_hat_dot = -g.Gamma_d @ (s_q + q_dot - Jp_v_hat)
            tau_d_dot = tau_d_dot + d_hat_dot
            extra_dot["d_hat"] = d_hat_dot
        observer_dot = w_dot if self.observer == "range" else v_hat_dot
        out = {} if self.friction_mode != "adapt" else {"theta_f_hat": friction.parameters}
        if g.Gamma_d is not None:
            out["d_hat"] = d_hat
        return {
            **out,
            "s": s,
            "s_q": s_q,
            "e_q": e_q,
            "q_t": q_t,
            "q_hat": q_hat,
            "v_hat": v_hat,
            "v_t": v_t,
            "Jp_v_t": q_dot - Jp_v_hat,
            "v_r_dot": v_r_dot,
            "rho": rho,
            "theta_hat": theta_hat,
            "q_hat_dot": q_hat_dot,
            "observer_dot": observer_dot,
            "v_hat_dot": v_hat_dot,
            "theta_hat_dot": theta_hat_dot,
            "f_d": f_d,
            "tau_d": tau_d,
            "tau_d_dot": tau_d_dot,
            "extra_dot": extra_dot,
        }

    def _derivative(self, c: dict[str, Any], tau_hat_dot: np.ndarray | None) -> np.ndarray:
        """The state derivative in the order of the layout."""
        parts = {
            "q_hat": c["q_hat_dot"],
            "w": c["observer_dot"],
            "v_hat": c["observer_dot"],
            "tau_hat": tau_hat_dot,
            "theta_hat": c["theta_hat_dot"],
            **c["extra_dot"],
        }
        return np.concatenate([parts[name] for name in self._layout])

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
            # as the cross term -s^T M_hat (v_r_dot - rho) (docs/theory.md, section 7).
            "d_rho": c["v_r_dot"] - c["rho"],
            "cross_eq_s": np.array([c["e_q"] @ c["s_q"]]),
            **({"theta_f_hat": c["theta_f_hat"]} if "theta_f_hat" in c else {}),
            **({"d_hat": c["d_hat"]} if "d_hat" in c else {}),
            **extra,
        }


_ADAPTATIONS = ("gradient", "projected", "natural")


class _ProjectionStats:
    """How often and how far the projection moved theta_hat during a run."""

    def __init__(self) -> None:
        self.count = 0
        self.max_distance = 0.0
        self.total_distance = 0.0
        self.first_time: float | None = None

    def add(self, t: float, distance: float) -> None:
        self.count += 1
        self.max_distance = max(self.max_distance, distance)
        self.total_distance += distance
        if self.first_time is None:
            self.first_time = float(t)

    def as_dict(self) -> dict[str, Any]:
        return {
            "projections": self.count,
            "max_distance": self.max_distance,
            "total_distance": self.total_distance,
            "first_time": self.first_time,
        }


class _StiffPart:
    """The flow of M x_dot = b(t) - L x over one period dt, b linear in t (exact).

    M is symmetric positive definite and L symmetric positive semi-definite, so L V = M V Lambda
    with V^T M V = I, and A = M^-1 L = V Lambda V^T M. Then, with z = -Lambda dt,

        x(dt) = e^{-A dt} x(0) + dt phi1(-A dt) M^-1 b(0) + dt phi2(-A dt) M^-1 (b(dt) - b(0)),

    phi1(z) = (e^z - 1) / z and phi2(z) = (e^z - 1 - z) / z^2: every mode, however stiff, decays
    as it does in continuous time (L-stable), and the step is exact for b linear in t. Here b is
    written as f + A x, f the state derivative, so that ``b`` is in units of x_dot.
    """

    def __init__(self, M: np.ndarray, L: np.ndarray, dt: float) -> None:
        lam, V = scipy.linalg.eigh(L, M)
        z = -np.maximum(lam, 0.0) * dt
        small = np.abs(z) < 1e-3
        safe = np.where(small, 1.0, z)
        em1 = np.expm1(safe)
        self._exp = np.exp(z)
        self._phi1 = np.where(small, 1.0 + z / 2.0 + z * z / 6.0, em1 / safe)
        self._phi2 = np.where(small, 0.5 + z / 6.0 + z * z / 24.0, (em1 - safe) / (safe * safe))
        self._V, self._VtM = V, V.T @ M
        self.A = V @ (lam[:, None] * self._VtM)  # M^-1 L
        self.dt = dt

    def step(self, x0: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
        """x(dt) from x0, with b0 and b1 the values of M^-1 b at the two ends."""
        V, VtM, dt = self._V, self._VtM, self.dt
        return V @ (
            self._exp * (VtM @ x0)
            + dt * self._phi1 * (VtM @ b0)
            + dt * self._phi2 * (VtM @ (b1 - b0))
        )


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise GainError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}.")


class ObserverBacksteppingController(_BacksteppingBase):
    """Controller (a): adaptive backstepping with a torque observer, no torque sensor.

    Args:
        model: the non-minimal model of the arm.
        actuator: the actuator model the controller believes (A, D_hat, h_hat); A must be the true
            one (the design assumes A known), D_hat and h_hat are nominal values.
        gains: the gains (see :class:`~adaptive_ctrl.control.BacksteppingGains`); default
            :meth:`BacksteppingGains.for_arm` for a 1 ms period (bandwidths in 1/s, weighted by
            the arm's nominal inertia ``theta_nominal``; call it with your ``control_period``
            for another rate). The paper's own values are :meth:`BacksteppingGains.paper`.
        adapted: the adapted subset of theta (``"masses"`` as in the paper, ``"all"``, or
            parameter names); the rest is held at ``theta_nominal``.
        theta_nominal: the parameters the controller believes for the non-adapted part (and the
            default initial estimate), shape (n_parameters,); default the true ones.
        initial: initial states (see :class:`ObserverInitialState`).
        observer: ``"range"`` (default: v_hat = J w in the range of J, module docstring) or
            ``"paper"`` (v_hat in R^{6n} as in (17); the paper study uses it).
        friction: ``"nominal"`` (default: the joint friction ``friction_nominal`` is known and
            compensated), ``"adapt"`` (its 2n coefficients are adapted with ``gains.Gamma_f``,
            starting from ``friction_nominal``) or ``"none"`` (no friction model, the paper's).
        friction_nominal: the friction the controller believes; default the arm's URDF damping
            and Coulomb friction (:meth:`JointFriction.of_arm`).
        rho_velocity: ``"observer"`` (the design: q_hat_dot in rho, exact tau_d_dot) or
            ``"measured"`` (q_dot in rho; tau_d_dot then uses an estimated q_ddot).
        gyroscopic: include the gyroscopic term w x (I w) (docs/theory.md, section 7). ``None``
            (the default) includes it wherever it can act: on every arm except one on which it
            vanishes identically for the nominal and every adapted inertia (a planar arm whose
            bodies have the joint axis as a principal axis, such as the paper's), where
            leaving it out changes nothing. The paper's model omits it; without it the model of
            a 3-D arm is wrong, and adapted parameters absorb the missing torque.
        discretization: the digital step (docs/theory.md, section 12). ``"semi-implicit"``
            (the default: one evaluation per period, stable at 1 kHz, its estimates biased by
            O(T)), ``"trapezoidal"`` (two evaluations per period: the trapezoidal rule over
            each period with the samples at both ends, the observer's stiff part stepped
            exactly, the input held extrapolated to the middle of the period; its estimates
            converge near the continuous-time ones, for identification) or ``"euler"``
            (forward Euler, for comparison: it diverges at 1 kHz on the paper's example).
        adapt_actuator: adapt the actuator parameters theta_a (D_hat, h_hat) by (21). The
            adaptation needs the torque error tau - tau_hat, so this option reads a torque
            sensor (``needs_torque`` becomes true) and needs ``gains.Gamma2``. Off by default:
            without a torque signal the actuator is known nominally (docs/theory.md, section 5).
        kernel: ``"auto"`` (default: the compiled step where it covers the options, else
            numpy), ``"numba"`` (the compiled step, :mod:`~adaptive_ctrl.control.compiled`;
            compiled on first use, then cached) or ``"numpy"`` (this module's statement of the
            equations, the oracle of the compiled step). :attr:`kernel` holds the one in use.
        adaptation: the law of theta_hat. ``"projected"`` (default): the paper's (20), kept
            physically consistent (every mass >= a floor, every body's inertia positive
            definite and obeying the triangle inequality, optional bounds): the digital step
            projects the estimate after each update, continuous time uses the smooth projection
            that keeps the Lyapunov inequality (:class:`~adaptive_ctrl.model.PhysicalSet`).
            It changes nothing while the estimates are physical. ``"gradient"``: (20) as the
            paper states it, unconstrained. ``"natural"``: the natural law of Lee, Kwon and
            Park (2018), -gain H(theta_hat)^-1 Y^T s with H the Hessian of the log-det barrier
            of the pseudo-inertia, physical by construction (numpy step).
            :meth:`adaptation_summary` says how often and how far the projection acted.
        physical: the physical set (bounds, total mass); default ``PhysicalSet(model,
            adapted_index)`` with its default floors.
        natural_gain: the gain of the natural law; default the median of Gamma1_jj /
            H^-1_jj at the nominal parameters, so that both laws start at the same rates.

    Raises:
        GainError: a gain violates the design's conditions, or an option is unknown.
        ShapeError: sizes do not match the arm.
    """

    name = "observer_backstepping"
    needs_torque = False

    def _evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference, dt: float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        self.check_reference(ref)
        L = self._layout
        tau_hat = x_c[L["tau_hat"]]
        c = self._core(x_c, tau_hat, meas, ref, dt)
        g, act = self.g, self.actuator
        extra: dict[str, np.ndarray] = {}
        if self.adapt_actuator:
            theta_a_hat = x_c[L["theta_a_hat"]]
            act = act.with_parameters(theta_a_hat)  # D_hat, h_hat from theta_a_hat
            extra["theta_a_hat"] = theta_a_hat
        s_q = c["s_q"]
        injection = g.P_inv @ (s_q + c["Jp_v_t"])  # P^-1 J+ (s + v_t), (18)
        z1 = tau_hat - c["tau_d"]  # (15)
        h_hat = act.h_at(meas.q, meas.q_dot, t)
        # -Z J+ s: the term that cancels s^T J+^T z1 in V_dot, with z1 weighted by Z^-1 in V
        # (the paper's Z = I; docs/theory.md, section 11).
        Zs_q = s_q if g.Z is None else g.Z * s_q
        rate = -self._A @ tau_hat - h_hat - injection - Zs_q + c["tau_d_dot"] - g.c1 @ z1
        u = act.solve_input(rate, meas.q, meas.q_dot, t)  # (23)
        u_applied = act.saturate(u)
        tau_hat_dot = act.tau_dot(tau_hat, u_applied, meas.q, meas.q_dot, t) + injection  # (18)
        if self.adapt_actuator:
            # (21): theta_a_hat_dot = Gamma2 Y_a^T P tau_tilde, tau_tilde = tau_m - tau_hat (the
            # paper's tau_tilde is not measurable without a torque signal; docs/theory.md,
            # section 5).
            if meas.tau is None:
                raise SensorError(
                    f"{self.name} with adapt_actuator=True needs a torque measurement for (21): "
                    "fit a torque sensor (Sensors(tau=Channel(...)))."
                )
            Y_a = act.regressor(meas.q, meas.q_dot, t, u_applied)
            assert g.Gamma2 is not None
            tau_tilde = np.asarray(meas.tau, dtype=float) - tau_hat
            c["extra_dot"]["theta_a_hat"] = g.Gamma2 @ (Y_a.T @ (g.P @ tau_tilde))
        x_dot = self._derivative(c, tau_hat_dot)
        self._publish(c, {"tau_hat": tau_hat, "z1": z1, "u": u, **extra})
        return u, x_dot


class TorqueSensingBacksteppingController(_BacksteppingBase):
    """Controller (b): the same structure on the measured torque (docs/theory.md, section 6).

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
        self._check_inputs(meas, ref)
        tau_m = np.asarray(meas.tau, dtype=float)
        c = self._core(x_c, tau_m, meas, ref, dt)
        act = self.actuator
        z1 = tau_m - c["tau_d"]
        h_hat = act.h_at(meas.q, meas.q_dot, t)
        Zs_q = c["s_q"] if self.g.Z is None else self.g.Z * c["s_q"]  # -Z J+ s, as in (a)
        rate = -self._A @ tau_m - h_hat - Zs_q + c["tau_d_dot"] - self.g.c1 @ z1
        u = act.solve_input(rate, meas.q, meas.q_dot, t)
        x_dot = self._derivative(c, None)
        self._publish(c, {"tau_m": tau_m, "z1": z1, "u": u})
        return u, x_dot
