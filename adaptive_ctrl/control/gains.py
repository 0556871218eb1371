"""Validated gain sets of the observer-based backstepping controllers.

A gain may be given as a scalar (meaning scalar times the identity), a vector (a diagonal) or a
full matrix. :meth:`BacksteppingGains.resolve` turns them into matrices of the right sizes for an
arm and checks every condition the design needs; a violation raises :class:`GainError` naming the
gain, what was wrong and what would be right.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import scipy.linalg

from ..exceptions import GainError, GainWarning

__all__ = ["BacksteppingGains", "ResolvedGains", "as_gain_matrix"]

GainLike = float | int | np.ndarray | list[float] | list[list[float]] | tuple[float, ...]

#: The default rates of :meth:`BacksteppingGains.for_arm` [1/s or rad/s].
RATE_DEFAULTS = {
    "tracking": 150.0,
    "velocity": 10.0,
    "torque": 1.0,
    "observer": 100.0,
    "position_observer": 0.1,
    "torque_observer": 10.0,
    "observer_coupling": 1.0,
    "torque_coupling": 100.0,
}
#: The largest coupling frequency times the period that the digital loop carries [rad].
COUPLING_LIMIT = 0.5
#: The largest rate at which gravity pulls a mode of the arm, times the period, that the
#: digital loop carries [rad]: the loop diverged from 0.8 rad on (docs/theory.md, section 11).
GRAVITY_LIMIT = 0.6
#: The lowest control rate the rule supports on any arm [Hz]: with its rates lowered to
#: 2 pi / (10 T), arms diverged from 34 to 38 Hz behind a 20 pi torque source.
LOWEST_RATE = 50.0
#: A rate lowered by :meth:`BacksteppingGains.for_arm`: (name, default, value used).
Lowered = tuple[str, float, float]


def as_gain_matrix(
    value: Any, size: int, name: str, *, symmetric: bool = True, definite: bool = True
) -> np.ndarray:
    """A gain as a (size, size) matrix, checked.

    Args:
        value: a scalar (times identity), a vector of length ``size`` (a diagonal) or a
            (size, size) matrix.
        size: the required size.
        name: the gain's name, used in error messages.
        symmetric: require a symmetric matrix.
        definite: require a positive-definite matrix (of its symmetric part if not symmetric).

    Raises:
        GainError: wrong size, non-finite entries, asymmetry or not positive definite.
    """
    arr = _numeric(value, name)
    if arr.ndim == 0:
        mat = float(arr) * np.eye(size)
    elif arr.ndim == 1:
        if arr.shape != (size,):
            raise GainError(
                f"gain {name} has {arr.shape[0]} diagonal entries; it must be {size} x {size} "
                f"(a scalar, {size} diagonal entries or a {size} x {size} matrix)."
            )
        mat = np.diag(arr)
    elif arr.shape == (size, size):
        mat = arr.copy()
    else:
        raise GainError(
            f"gain {name} has shape {arr.shape}; it must be {size} x {size} "
            f"(a scalar, {size} diagonal entries or a {size} x {size} matrix)."
        )
    if not np.all(np.isfinite(mat)):
        raise GainError(f"gain {name} has non-finite entries.")
    if mat.size == 0:
        mat.setflags(write=False)
        return mat
    if symmetric and not np.allclose(mat, mat.T, rtol=1e-12, atol=1e-12 * np.abs(mat).max()):
        raise GainError(
            f"gain {name} must be symmetric; its largest asymmetry is "
            f"{np.abs(mat - mat.T).max():.3g}."
        )
    if definite:
        low = float(np.linalg.eigvalsh(0.5 * (mat + mat.T)).min()) if size else 1.0
        if not low > 0.0:
            raise GainError(
                f"gain {name} must be positive definite; its smallest eigenvalue is {low:.6g}."
            )
    mat.setflags(write=False)
    return mat


def _numeric(value: Any, name: str) -> np.ndarray:
    """``value`` as a float array, or a GainError that names the gain and the value."""
    if isinstance(value, str | bytes | bool | np.bool_) or value is None:
        raise GainError(
            f"gain {name} must be a number, a list of diagonal entries or a matrix; got {value!r}."
        )
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GainError(
            f"gain {name} must be a number, a list of diagonal entries or a matrix; got {value!r}."
        ) from None
    if arr.ndim > 2:
        raise GainError(f"gain {name} has {arr.ndim} dimensions; a gain has at most 2.")
    if not np.all(np.isfinite(arr)):
        raise GainError(f"gain {name} has non-finite entries: {value!r}.")
    if arr.ndim <= 1 and arr.size and not np.all(arr > 0.0):
        raise GainError(
            f"gain {name} must be positive definite (a scalar or diagonal entries > 0); got "
            f"{value!r}."
        )
    return arr


@dataclass(frozen=True)
class ResolvedGains:
    """Gain matrices of the right sizes for one arm (n joints, dim = rows of J).

    Attributes:
        K_L: (n, n), K_Lambda of eq. (14).
        K_s: (dim, dim), eq. (16).
        c1: (n, n), eq. (23).
        K_o1: (n, n), eq. (19).
        K_o2: (dim, dim), eq. (17).
        K_q: (n, n), eq. (17).
        P: (n, n), eq. (18), with P A + A^T P = -Q negative definite.
        Q: (n, n), -(P A + A^T P).
        Gamma1: (p, p), eq. (20), p = number of adapted parameters.
        Gamma2: (pa, pa) or None, eq. (21).
        P_inv: inverse of P.
        Gamma_f: (2n, 2n) or None, the friction adaptation gain.
        Gamma_d: (n, n) or None, the adaptation gain of the joint-torque disturbance estimate.
        Z: (n,) or None, the diagonal weight of z1 in V (z1^T Z^-1 z1); ``None`` is the
            paper's unit weight.
    """

    K_L: np.ndarray
    K_s: np.ndarray
    c1: np.ndarray
    K_o1: np.ndarray
    K_o2: np.ndarray
    K_q: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    Gamma1: np.ndarray
    Gamma2: np.ndarray | None
    P_inv: np.ndarray
    Gamma_f: np.ndarray | None = None
    Gamma_d: np.ndarray | None = None
    Z: np.ndarray | None = None


@dataclass(frozen=True)
class BacksteppingGains:
    """The gains of controllers (a) and (b) (eqs. (14)-(23)).

    Each gain is a scalar (times identity), a diagonal or a full matrix. Sizes: K_L, c1, K_o1,
    K_q, P are n x n; K_s and K_o2 are dim x dim (dim = 6n, plus n rotor rows); Gamma1 is p x p
    for the p adapted parameters; Gamma2 (actuator adaptation, eq. (21)) is only used where a
    torque signal exists.

    Attributes:
        K_L: position-error gain of the composite error s = J (e_q_dot + K_L e_q) (14).
        K_s: damping on v_hat - v_r in f_d (16).
        c1: backstepping gain on z1 = tau_hat - tau_d (23).
        K_o1: observer gain on q_tilde (19).
        K_o2: observer gain on v_tilde (17).
        K_q: observer coupling of q_tilde into (17).
        P: torque observer weight (18); P A + A^T P must be negative definite.
        Gamma1: adaptation gain of the rigid-body parameters (20).
        Gamma2: adaptation gain of the actuator parameters (21).
        Gamma_f: adaptation gain of the joint friction [b_1..b_n, f_c,1..f_c,n] (2n x 2n), used
            with ``friction="adapt"`` only.
        Gamma_d: adaptation gain of the joint-torque disturbance estimate d_hat (n x n), or
            ``None`` for no such estimate (the paper's design).
        Z: the weight of the torque error in the Lyapunov function, V ∋ 1/2 z1^T Z^-1 z1, a
            positive scalar or diagonal (n entries); the term -J+ s of (23) becomes -Z J+ s.
            ``None`` is the paper's Z = I (docs/theory.md, section 11).
        lowered: the default rates :meth:`for_arm` lowered for the control period, as
            (name, default, value used) triples; empty when none was.
    """

    K_L: Any = 150.0
    K_s: Any = 5.0
    c1: Any = 1.0
    K_o1: Any = 0.1
    K_o2: Any = 100.0
    K_q: Any = 0.1
    P: Any = 0.1
    Gamma1: Any = 1e-3
    Gamma2: Any = None
    Gamma_f: Any = None
    Gamma_d: Any = None
    Z: Any = None
    lowered: tuple[Lowered, ...] = field(default=(), compare=False)
    _tags: tuple[str, ...] = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            record = tuple((str(a), float(b), float(c)) for a, b, c in self.lowered)
        except (TypeError, ValueError):
            raise GainError(
                "lowered must be a list of (rate name, default, value used) triples; got "
                f"{self.lowered!r}."
            ) from None
        object.__setattr__(self, "lowered", record)
        for name in (
            "K_L", "K_s", "c1", "K_o1", "K_o2", "K_q", "P",
            "Gamma1", "Gamma2", "Gamma_f", "Gamma_d", "Z",
        ):  # fmt: skip
            value = getattr(self, name)
            if value is not None or name in ("K_L", "K_s", "c1", "K_o1", "K_o2", "K_q", "P"):
                _numeric(value, name)

    @classmethod
    def paper(cls) -> BacksteppingGains:
        """The gains of the paper's Section V, with the sizes fixed (docs/theory.md, section 8).

        K_L = 150 I2, K_s = 5 I12, c1 = I2 (the paper prints I12), K_o1 = 0.1 I2,
        K_o2 = 100 I12 (the paper prints I2), K_q = 0.1 I2, P = 0.1 I2, Gamma1 = 1e-3 diag(10, 5).
        """
        return cls(
            K_L=150.0,
            K_s=5.0,
            c1=1.0,
            K_o1=0.1,
            K_o2=100.0,
            K_q=0.1,
            P=0.1,
            Gamma1=1e-3 * np.array([10.0, 5.0]),
            _tags=("paper",),
        )

    @classmethod
    def for_arm(
        cls,
        model: Any,
        actuator: Any = None,
        *,
        theta_nominal: np.ndarray | None = None,
        adapted: Any = "masses",
        control_period: float = 1e-3,
        tracking: float | None = None,
        velocity: float | None = None,
        torque: float | None = None,
        observer: float | None = None,
        position_observer: float | None = None,
        torque_observer: float | None = None,
        observer_coupling: float | None = None,
        adaptation: float = 0.1,
        friction_adaptation: float = 10.0,
        disturbance: float | None = None,
        torque_coupling: float | None = None,
    ) -> BacksteppingGains:
        """Gains for any arm, from bandwidths and the arm's nominal inertia.

        Every argument after ``control_period`` is a rate in 1/s (or rad/s) that a control
        engineer would choose; the matrices follow from the arm's nominal parameters, so the
        same numbers suit a 1 kg planar arm and a 7-joint arm with 1e-4 kg m^2 wrists:

        - K_L = tracking I: e_q decays at this rate once s = 0 (14).
        - K_s = velocity M_nom (M_nom floored at 1e-9 of its largest entry): s decays at this
          rate (16); inertia-weighted, so that J^T K_s J = velocity J^T M_nom J, a rate on
          every joint whatever its inertia.
        - c1 = torque I: the torque error z1 decays at this rate (23).
        - K_o2 = observer M_nom: the observer's velocity error decays at this rate (17).
        - K_o1 = position_observer I (19).
        - P = diag(1 / (torque_observer^2 m_ii)), m_ii the diagonal of the joint-space mass
          matrix J^T M_nom J at the arm's neutral configuration: the torque observer (18) and the
          velocity observer then couple at about ``torque_observer`` rad/s on every joint.
        - K_q = diag(observer_coupling^2 m_ii) (17): q_tilde couples into the observer at
          about ``observer_coupling`` rad/s.
        - Gamma1 = adaptation diag(scale_j^2) (20), scale_j the nominal size of parameter j
          (its mass, the mean principal moment of its body, its armature): every estimate then
          moves at a comparable relative rate.
        - Gamma_f = friction_adaptation diag(m_11..m_nn, m_11..m_nn), for ``friction="adapt"``
          (the damping and the Coulomb coefficient of a joint adapt in proportion to its
          inertia).
        - Gamma_d = disturbance^2 diag(m_ii): the joint-torque disturbance estimate d_hat
          (friction, actuator and payload errors the model misses) settles at about
          ``disturbance`` rad/s on every joint; ``None`` (the default) leaves it out, as the
          paper's design does (docs/guide/robustness.md).
        - Z = diag(min(1, torque_coupling^2 m_ii)): the weight of z1 in V. The paper's Z = I
          couples z1 and s on joint i at about 1 / sqrt(m_ii) rad/s (4 to 85 rad/s on the
          bundled arms, where Z stays I); on a lighter joint (a gripper's, m_ii < 1e-4 kg m^2)
          that coupling would be faster than ``torque_coupling`` and the loop diverges, so Z
          caps it there (docs/theory.md, section 11).

        What the control rate carries. Every rate must be at most 2 pi / (10 T), a tenth of the
        sampling frequency in rad/s. The torque error z1 and the velocity error s also exchange
        energy through the term -(Z + P^-1) J+ s of (23): on a mode of joint-space inertia m
        they oscillate at about omega_c = sqrt((Z_ii + torque_observer^2 m_ii) / m) rad/s (the
        largest over the neutral pose, mid-range and 64 configurations drawn in the joint
        ranges, seed 0, with the nominal inertia), and the digital loop carries at most
        omega_c T = 1/2. Where a default rate (an argument left as ``None``) is faster than the
        period carries, the rule lowers it: a rate to the limit 2 pi / (10 T), the coupling by
        scaling Z and P^-1 together down to omega_c = 1 / (2 T) (torque_observer then drops by
        the square root of that factor). It warns, naming each, and records them in
        :attr:`lowered` (``"coupling"`` is omega_c). A value given explicitly is refused
        instead.

        The lowest rate. A period is refused outright when 1 / T is below the larger of
        LOWEST_RATE = 50 Hz (with the rates lowered to 2 pi / (10 T), the actuator's lag over a
        period destabilises the loop: the listed arms diverged from 34 to 38 Hz behind a 20 pi
        torque source) and omega_g / (0.6 rad), omega_g the fastest rate at which gravity pulls
        a mode of the arm (the square root of the largest |generalized eigenvalue| of
        (d(J^T g)/dq, M_q) over the same poses; kinova's wrist: 35.65 rad/s, so 59.42 Hz; the
        loop diverged from omega_g T = 0.8). The message names the rate and the joint that moves
        most in that mode (docs/theory.md, section 11).

        Args:
            model: the arm's :class:`~adaptive_ctrl.model.NonMinimalModel`.
            actuator: the actuator (unused by the rule today; P's condition P A + A^T P < 0 is
                checked when a controller resolves the gains).
            theta_nominal: the parameters the controller believes; default the model's.
            adapted: the adapted subset (as for the controllers), which sizes Gamma1.
            control_period: the controller's period T [s]: every rate must be at most
                2 pi / (10 T) (a tenth of the sampling frequency in rad/s), and 1 / T at least
                the arm's lowest rate (above).
            tracking: rate of e_q once s = 0 [1/s]; ``None``: 150 (lowered where T needs).
            velocity: rate of s [1/s]; ``None``: 10.
            torque: rate of z1 [1/s]; ``None``: 1.
            observer: rate of the observer's velocity error [1/s]; ``None``: 100.
            position_observer: K_o1 [1/s]; ``None``: 0.1.
            torque_observer: natural frequency of the torque observer's coupling [rad/s];
                ``None``: 10.
            observer_coupling: natural frequency of the q_tilde coupling [rad/s]; ``None``: 1.
            adaptation: relative adaptation rate (Gamma1 in units of scale_j^2).
            friction_adaptation: friction adaptation gain.
            disturbance: rate of the joint-torque disturbance estimate [rad/s], or ``None``.
            torque_coupling: the fastest coupling of z1 and s [rad/s] (Z above); ``None``: 100.

        Raises:
            GainError: a rate is not a positive number, a rate given explicitly is faster than
                the control rate can carry (the coupling included), or the control rate is
                below the lowest the arm supports.
        """
        if not (np.isfinite(control_period) and control_period > 0.0):
            raise GainError(
                f"control_period must be a positive number of seconds; got {control_period!r}."
            )
        T = float(control_period)
        limit = 2.0 * np.pi / (10.0 * T)
        given = {
            "tracking": tracking,
            "velocity": velocity,
            "torque": torque,
            "observer": observer,
            "position_observer": position_observer,
            "torque_observer": torque_observer,
            "observer_coupling": observer_coupling,
            "torque_coupling": torque_coupling,
        }
        if disturbance is not None:
            given["disturbance"] = disturbance
        others = {"adaptation": adaptation, "friction_adaptation": friction_adaptation}
        for name, value in {**given, **others}.items():
            if value is None and name in RATE_DEFAULTS:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise GainError(f"for_arm: {name} must be a number; got {value!r}.")
            if not (np.isfinite(value) and value > 0.0):
                raise GainError(f"for_arm: {name} must be positive and finite; got {value!r}.")
        theta = model.true_parameters() if theta_nominal is None else np.asarray(theta_nominal)
        theta = model.check_parameters(theta, "theta_nominal")
        coupling = _Coupling(model, theta)
        coupling.check_rate(T)
        rates: dict[str, float] = {}
        lowered: list[Lowered] = []
        for name, value in given.items():
            if value is None:
                default = RATE_DEFAULTS[name]
                rates[name] = min(default, limit)
                if default > limit:
                    lowered.append((name, default, limit))
            elif value > limit:
                raise GainError(
                    f"for_arm: {name} = {value:g} 1/s is faster than the control rate can carry: "
                    f"at a period of {T:g} s the limit is 2 pi / (10 T) = "
                    f"{limit:.4g} 1/s. Lower {name} or shorten the control period."
                )
            else:
                rates[name] = float(value)
        M_nom = model.mass_matrix(theta)
        # A rotor row of zero armature (talos_arm's last joint) leaves M_nom singular: a floor of
        # 1e-9 of its largest entry keeps K_s and K_o2 positive definite, and changes nothing
        # the range observer or J^T K_s J sees.
        M_nom = M_nom + 1e-9 * float(np.max(np.diag(M_nom))) * np.eye(M_nom.shape[0])
        q0 = model.arm.neutral()
        m_q = np.diag(model.joint_mass_matrix(q0, theta)).copy()
        z_weight = np.minimum(1.0, rates["torque_coupling"] ** 2 * m_q)
        explicit = [
            name
            for name, value in (
                ("torque_observer", torque_observer),
                ("torque_coupling", torque_coupling),
            )
            if value is not None
        ]
        factor = coupling.factor(
            z_weight + rates["torque_observer"] ** 2 * m_q, T, explicit, lowered
        )
        if factor < 1.0:
            z_weight = factor * z_weight
            used = rates["torque_observer"] * math.sqrt(factor)
            lowered.append(("torque_observer", rates["torque_observer"], used))
            rates["torque_observer"] = used
        if lowered:
            shown = ", ".join(
                f"{name} {default:g} -> {used:.4g}" for name, default, used in lowered
            )
            warnings.warn(
                f"for_arm: at a control period of {T:g} s the rule lowered the default rates "
                f"the period cannot carry: {shown} (gains.lowered records them; give a rate "
                "explicitly to choose it).",
                GainWarning,
                stacklevel=2,
            )
        tracking, velocity, torque = rates["tracking"], rates["velocity"], rates["torque"]
        observer, position_observer = rates["observer"], rates["position_observer"]
        torque_observer, observer_coupling = rates["torque_observer"], rates["observer_coupling"]
        index = model.select(adapted)
        scale = _parameter_scales(model, theta)
        return cls(
            K_L=float(tracking),
            K_s=velocity * M_nom,
            c1=float(torque),
            K_o1=float(position_observer),
            K_o2=observer * M_nom,
            K_q=observer_coupling**2 * m_q,
            P=1.0 / (torque_observer**2 * m_q),
            Gamma1=adaptation * scale[index] ** 2,
            Gamma_f=friction_adaptation * np.concatenate((m_q, m_q)),
            Gamma_d=None if disturbance is None else disturbance**2 * m_q,
            Z=None if np.all(z_weight == 1.0) else z_weight,
            lowered=tuple(lowered),
            _tags=("for_arm",),
        )

    def to_dict(self) -> dict[str, Any]:
        """The gains as plain Python values (for saving a study's settings).

        ``lowered`` appears only when :meth:`for_arm` lowered a default rate.
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            value = getattr(self, f.name)
            if f.name == "lowered":
                if value:
                    out["lowered"] = [list(entry) for entry in value]
                continue
            out[f.name] = None if value is None else np.asarray(value, dtype=float).tolist()
        return out

    def resolve(
        self,
        n: int,
        dim: int,
        n_adapted: int,
        A: np.ndarray,
        n_actuator_params: int = 0,
        n_friction_params: int = 0,
    ) -> ResolvedGains:
        """Matrices of the right sizes, with every design condition checked.

        Args:
            n: number of joints.
            dim: rows of the stacked Jacobian.
            n_adapted: number of adapted rigid-body parameters (size of Gamma1).
            A: the actuator's (Hurwitz) A matrix, for the condition on P.
            n_actuator_params: size of Gamma2 when actuator parameters are adapted.
            n_friction_params: size of Gamma_f when friction is adapted (2n).

        Raises:
            GainError: a gain has the wrong size, is not symmetric positive definite where the
                design needs it, or P A + A^T P is not negative definite.
        """
        K_L = as_gain_matrix(self.K_L, n, "K_L", symmetric=False)
        K_s = as_gain_matrix(self.K_s, dim, "K_s")
        c1 = as_gain_matrix(self.c1, n, "c1", symmetric=False)
        K_o1 = as_gain_matrix(self.K_o1, n, "K_o1", symmetric=False)
        K_o2 = as_gain_matrix(self.K_o2, dim, "K_o2", symmetric=False)
        K_q = as_gain_matrix(self.K_q, n, "K_q")
        P = as_gain_matrix(self.P, n, "P")
        Gamma1 = as_gain_matrix(self.Gamma1, n_adapted, "Gamma1")
        Gamma2 = None
        if self.Gamma2 is not None and n_actuator_params:
            Gamma2 = as_gain_matrix(self.Gamma2, n_actuator_params, "Gamma2")
        Gamma_f = None
        if self.Gamma_f is not None and n_friction_params:
            Gamma_f = as_gain_matrix(self.Gamma_f, n_friction_params, "Gamma_f")
        Gamma_d = None if self.Gamma_d is None else as_gain_matrix(self.Gamma_d, n, "Gamma_d")
        Z = None if self.Z is None else _z_weight(self.Z, n, c1)
        A = np.asarray(A, dtype=float)
        Q = -(P @ A + A.T @ P)
        q_low = float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).min())
        if not q_low > 0.0:
            raise GainError(
                "gain P must make P A + A^T P negative definite "
                "(eq. (36): Q = -(P A + A^T P) > 0); "
                f"the largest eigenvalue of P A + A^T P is {-q_low:.6g}. For a Hurwitz A, "
                "P solving the Lyapunov equation P A + A^T P = -I works."
            )
        Q.setflags(write=False)
        P_inv = scipy.linalg.inv(P)
        P_inv.setflags(write=False)
        return ResolvedGains(
            K_L, K_s, c1, K_o1, K_o2, K_q, P, Q, Gamma1, Gamma2, P_inv, Gamma_f, Gamma_d, Z
        )


def _z_weight(value: Any, n: int, c1: np.ndarray) -> np.ndarray:
    """The diagonal of Z, checked: positive, diagonal, and Z^-1 c1 + c1^T Z^-1 > 0 (V_dot)."""
    Z = as_gain_matrix(value, n, "Z")
    if np.any(Z != np.diag(np.diag(Z))):
        raise GainError(
            "gain Z (the weight of z1 in V) must be diagonal: a positive scalar or n positive "
            f"entries; got off-diagonal entries in {np.asarray(value).tolist()!r}."
        )
    z = np.diag(Z).copy()
    weighted = c1 / z[:, None]
    low = float(np.linalg.eigvalsh(0.5 * (weighted + weighted.T)).min())
    if not low > 0.0:
        raise GainError(
            "gains c1 and Z: Z^-1 c1 must have a positive definite symmetric part (the term "
            f"-z1^T Z^-1 c1 z1 of V_dot); its smallest eigenvalue is {low:.6g}. A c1 that is a "
            "positive multiple of the identity works with any Z."
        )
    z.setflags(write=False)
    return z


class _Coupling:
    """The coupling frequency of z1 and s through -(Z + P^-1) J+ s in (23), over configurations.

    On a mode of joint-space inertia m the two errors exchange energy at about
    sqrt((Z_ii + torque_observer^2 m_ii) / m) rad/s: the square root of the largest generalized
    eigenvalue of (Z + P^-1, M_q), over the neutral pose, mid-range and 64 seeded draws in the
    joint ranges.
    """

    def __init__(self, model: Any, theta: np.ndarray) -> None:
        arm = model.arm
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(arm.lower), arm.lower, -np.pi)
        hi = np.where(np.isfinite(arm.upper), arm.upper, np.pi)
        poses = [arm.neutral(), 0.5 * (lo + hi)]
        poses += [arm.random_configuration(rng) for _ in range(64)]
        self.arm, self.model, self.theta, self.poses = arm, model, theta, poses
        self.masses = [model.joint_mass_matrix(q, theta) for q in poses]
        low = min(float(np.linalg.eigvalsh(M)[0]) for M in self.masses)
        if not low > 0.0:
            raise GainError(
                "for_arm: the arm's joint-space mass matrix is singular at some configuration "
                f"(smallest eigenvalue {low:.3g}): a joint moves no inertia; give it an "
                "armature or a link with inertia."
            )

    def gravity(self) -> tuple[float, int]:
        """omega_g [rad/s], the fastest rate at which gravity pulls a mode, and its main joint.

        The square root of the largest |generalized eigenvalue| of (d(J^T g)/dq, M_q) over the
        configurations (the mode pulled back or over fastest relative to its inertia), 0 without
        gravity. The joint is the one with the largest share of the mode's kinetic energy.
        """
        g = self.model.gravity_vector(self.theta)
        top, joint = 0.0, 0
        for q, M in zip(self.poses, self.masses, strict=True):
            stiffness = np.einsum("rjk,r->jk", self.model.jacobian_gradient(q), g)
            values, vectors = scipy.linalg.eigh(0.5 * (stiffness + stiffness.T), M)
            k = int(np.argmax(np.abs(values)))
            if abs(values[k]) > top:
                top = float(abs(values[k]))
                joint = int(np.argmax(vectors[:, k] * (M @ vectors[:, k])))
        return math.sqrt(top), joint

    def check_rate(self, T: float) -> None:
        """Refuse a period longer than the arm carries: 1 / T >= max(LOWEST_RATE, omega_g / limit).

        Raises:
            GainError: naming the arm's lowest supported rate and what sets it.
        """
        omega, joint = self.gravity()
        lowest = max(LOWEST_RATE, omega / GRAVITY_LIMIT)
        if 1.0 / T >= lowest * (1.0 - 1e-12):
            return
        # Shown rounded up (4 digits), so that the rate the message names is one the rule takes.
        step = 10.0 ** (math.floor(math.log10(lowest)) - 3)
        shown = f"{math.ceil(lowest / step * (1.0 - 1e-12)) * step:.4g}"
        asked = f"for_arm: a control rate of {1.0 / T:.4g} Hz (period {T:g} s)"
        at_least = f"run the loop at >= {math.ceil(lowest - 1e-9):g} Hz"
        if lowest > LOWEST_RATE:
            name = self.arm.joint_names[joint]
            raise GainError(
                f"{asked} is below the lowest this arm supports, {shown} Hz: gravity pulls "
                f"one of its modes at omega_g = {omega:.4g} rad/s (joint '{name}' moves most "
                f"in it), and the digital loop carries at most omega_g T = {GRAVITY_LIMIT:g} rad "
                f"per period. {at_least[0].upper()}{at_least[1:]}, or lock joint '{name}' "
                f"(load_arm(..., locked_joints=['{name}']))."
            )
        raise GainError(
            f"{asked} is below the lowest the gain rule supports, {shown} Hz: with its "
            "rates lowered to 2 pi / (10 T), the actuator's lag over a period grows into the "
            f"loop (the listed arms diverge from 34 to 38 Hz behind a 20 pi torque source); "
            f"{at_least}."
        )

    def frequency(self, weight: np.ndarray) -> float:
        """omega_c [rad/s] for Z + P^-1 = diag(weight), the largest over the configurations."""
        K = np.diag(weight)
        top = max(scipy.linalg.eigh(K, M, eigvals_only=True)[-1] for M in self.masses)
        return math.sqrt(float(top))

    def factor(
        self, weight: np.ndarray, T: float, explicit: list[str], lowered: list[Lowered]
    ) -> float:
        """1, or the factor on Z and P^-1 that brings omega_c down to COUPLING_LIMIT / T.

        Raises:
            GainError: omega_c is too fast for T with a torque_observer or torque_coupling
                given explicitly.
        """
        bound = COUPLING_LIMIT / T
        omega = self.frequency(weight)
        if omega <= bound:
            return 1.0
        factor = (bound / omega) ** 2 * (1.0 - 1e-12)
        if explicit:
            names = " and ".join(explicit)
            raise GainError(
                f"for_arm: with the {names} given, the torque error z1 and the velocity error s "
                f"couple through -(Z + P^-1) J+ s of (23) at {omega:.4g} rad/s on the arm's "
                f"lightest mode, more than a period of {T:g} s carries ({COUPLING_LIMIT:g} / T = "
                f"{bound:.4g} rad/s). Leave {names} out (the rule then scales Z and P^-1 by "
                f"{factor:.3g}), lower {'it' if len(explicit) == 1 else 'them'}, or shorten the "
                "control period."
            )
        lowered.append(("coupling", omega, bound))
        return factor


def _parameter_scales(model: Any, theta: np.ndarray) -> np.ndarray:
    """The nominal size of each parameter, the scale of its adaptation gain.

    Its body's mass, its body's mean principal moment (for the six inertia entries, off-diagonal
    ones included), or its armature.
    """
    n = model.n
    scale = np.empty(model.n_parameters)
    for i in range(n):
        block = theta[7 * i : 7 * i + 7]
        Ixx, Iyy, Izz = block[1], block[4], block[6]
        scale[7 * i] = abs(block[0])
        scale[7 * i + 1 : 7 * i + 7] = abs(Ixx + Iyy + Izz) / 3.0
    scale[7 * n :] = np.abs(theta[7 * n :])
    tiny = np.finfo(float).tiny
    return np.where(scale > tiny, scale, 1.0)
