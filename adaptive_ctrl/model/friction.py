"""Joint friction: viscous damping plus smoothed Coulomb friction, linear in its parameters.

Per joint i, the friction torque at joint velocity x is

    F_i(x) = b_i x_i + f_c,i tanh(x_i / v_c),

the law the plant applies (:class:`~adaptive_ctrl.sim.Plant`) with the URDF's
``<dynamics damping friction>`` as b and f_c. It is linear in theta_f = [b_1..b_n, f_c,1..f_c,n]:
F(x) = Y_f(x) theta_f with Y_f(x) = [diag(x), diag(tanh(x / v_c))], and monotone in each x_i,
which is what makes the controllers' friction compensation dissipative
(docs/theory.md, section 10): (x - y)^T (F(x) - F(y)) >= 0 for b, f_c >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import GainError

__all__ = ["JointFriction"]


@dataclass(frozen=True)
class JointFriction:
    """Viscous plus smoothed Coulomb joint friction F(x) = b x + f_c tanh(x / v_c).

    Attributes:
        damping: b, (n,) [N m s/rad].
        coulomb: f_c, (n,) [N m].
        velocity_scale: v_c [rad/s] of the smooth Coulomb law.
    """

    damping: np.ndarray
    coulomb: np.ndarray
    velocity_scale: float = 1e-2

    def __post_init__(self) -> None:
        b = np.array(self.damping, dtype=float).reshape(-1)
        fc = np.array(self.coulomb, dtype=float).reshape(-1)
        if b.shape != fc.shape:
            raise GainError(
                f"friction: damping has {b.shape[0]} entries and coulomb {fc.shape[0]}; "
                "give one of each per joint."
            )
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(fc))):
            raise GainError("friction: damping and coulomb must be finite.")
        if not (self.velocity_scale > 0.0 and np.isfinite(self.velocity_scale)):
            raise GainError(
                f"friction: velocity_scale must be a positive number of rad/s; got "
                f"{self.velocity_scale!r}."
            )
        b.setflags(write=False)
        fc.setflags(write=False)
        object.__setattr__(self, "damping", b)
        object.__setattr__(self, "coulomb", fc)
        object.__setattr__(self, "velocity_scale", float(self.velocity_scale))

    @classmethod
    def of_arm(cls, arm: object, velocity_scale: float = 1e-2) -> JointFriction:
        """The friction of an arm's URDF (``arm.damping``, ``arm.friction``)."""
        return cls(arm.damping, arm.friction, velocity_scale)  # type: ignore[attr-defined]

    @classmethod
    def none(cls, n: int) -> JointFriction:
        """No friction on n joints."""
        return cls(np.zeros(n), np.zeros(n))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.damping.shape[0])

    @property
    def parameters(self) -> np.ndarray:
        """theta_f = [b_1..b_n, f_c,1..f_c,n], shape (2n,)."""
        return np.concatenate((self.damping, self.coulomb))

    @property
    def is_zero(self) -> bool:
        """Whether every coefficient is zero."""
        return not (np.any(self.damping) or np.any(self.coulomb))

    def with_parameters(self, theta_f: np.ndarray) -> JointFriction:
        """The same law with theta_f = [b, f_c] (e.g. an estimate)."""
        n = self.n
        theta_f = np.asarray(theta_f, dtype=float)
        return JointFriction(theta_f[:n], theta_f[n:], self.velocity_scale)

    def basis(self, x: np.ndarray) -> np.ndarray:
        """The diagonals of Y_f(x) = [diag(x), diag(tanh(x / v_c))], stacked: shape (2n,)."""
        x = np.asarray(x, dtype=float)
        return np.concatenate((x, np.tanh(x / self.velocity_scale)))

    def torque(self, x: np.ndarray) -> np.ndarray:
        """F(x) = b x + f_c tanh(x / v_c), shape (n,)."""
        x = np.asarray(x, dtype=float)
        return self.damping * x + self.coulomb * np.tanh(x / self.velocity_scale)

    def slope(self, x: np.ndarray) -> np.ndarray:
        """dF_i/dx_i (the Jacobian of F is diagonal), shape (n,)."""
        x = np.asarray(x, dtype=float)
        th = np.tanh(x / self.velocity_scale)
        return self.damping + self.coulomb * (1.0 - th * th) / self.velocity_scale

    def regressor_transpose(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Y_f(x)^T y, shape (2n,): the gradient of y^T F(x) with respect to theta_f."""
        return self.basis(x) * np.concatenate((y, y))

    def regressor_product(self, x: np.ndarray, d_theta: np.ndarray) -> np.ndarray:
        """Y_f(x) d_theta, shape (n,): the change of F(x) for a change d_theta of theta_f."""
        n = self.n
        basis = self.basis(x)
        return basis[:n] * d_theta[:n] + basis[n:] * d_theta[n:]
