"""The controller protocol shared by the paper's controllers and the baselines.

A controller is a dynamic system with its own state x_c. It offers

* a continuous-time form, :meth:`Controller.evaluate`, giving the output u and the state
  derivative x_c_dot from (t, x_c, measurements, reference) -- used by the continuous-time
  simulation and by the tests of the theory;
* a digital form, :meth:`Controller.step`, that computes u at a sampling instant and advances the
  state over one control period with a stable discretisation -- used by the sampled-data
  simulation and by a real robot's control loop.

After each call, :attr:`Controller.signals` holds the internal signals of that evaluation (s, z1,
tau_d, tau_hat, theta_hat, ...), so that a Result can log them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import ShapeError, TrajectoryError

__all__ = ["Controller", "Measurement", "Reference", "check_state"]


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the controller reads at one sample.

    Attributes:
        q: measured joint positions (n,) [rad].
        q_dot: measured joint velocities (n,) [rad/s].
        tau: measured joint torques (n,) [N m]; ``None`` when no torque sensor is fitted.

    """

    q: np.ndarray
    q_dot: np.ndarray
    tau: np.ndarray | None = None


def check_state(
    x_c: np.ndarray, parts: dict[str, slice], what: str = "the controller state"
) -> None:
    """Refuse a controller state whose size is not the sum of its parts.

    Args:
        x_c: the state vector.
        parts: name -> slice of each part of the state, in order.
        what: how the message names the vector.

    Raises:
        ShapeError: x_c is not (size,); with a hint to call ``reset()`` when it is empty (a
            controller that was never reset).
    """
    size = max((sl.stop for sl in parts.values()), default=0)
    shape = np.shape(x_c)
    if shape != (size,):
        hint = " (call reset() before the first step)" if np.size(x_c) == 0 else ""
        raise ShapeError(
            f"{what} has shape {shape}; this controller's state ({', '.join(parts)}) has shape "
            f"({size},){hint}."
        )


@dataclass(frozen=True, slots=True)
class Reference:
    """The desired motion at one instant: q_d and its derivatives, each (n,).

    ``q_dddot`` is ``None`` when the trajectory provides no third derivative.
    """

    q: np.ndarray
    q_dot: np.ndarray
    q_ddot: np.ndarray
    q_dddot: np.ndarray | None = None

    @classmethod
    def from_trajectory(cls, trajectory: Any, t: float, order: int = 3) -> Reference:
        """Evaluate a trajectory at time t [s] up to the given derivative order (2 or 3)."""
        values = trajectory.evaluate(t, order)
        return cls(values[0], values[1], values[2], values[3] if order >= 3 else None)


class Controller(ABC):
    """Base class of every controller.

    Subclasses set ``n``, ``name`` and, where they apply, ``reference_order`` (how many
    derivatives of q_d they need: 3 for the backstepping designs) and ``needs_torque`` (whether
    they read ``Measurement.tau``).
    """

    name: str = "controller"
    n: int
    reference_order: int = 2
    needs_torque: bool = False
    #: Optionally, the signals as one flat row that every evaluation overwrites in place, and
    #: the name -> columns of each signal in it; the simulator then logs one row per sample.
    signal_row: np.ndarray | None = None
    signal_layout: dict[str, slice] | None = None

    def __init__(self) -> None:
        self.state: np.ndarray = np.zeros(0)
        self.signals: dict[str, np.ndarray] = {}

    # -- state ----------------------------------------------------------------------------------
    def initial_state(self, t0: float, meas: Measurement, ref: Reference) -> np.ndarray:
        """The controller state at the start of a run (default: no state)."""
        return np.zeros(0)

    def reset(self, t0: float, meas: Measurement, ref: Reference) -> None:
        """Set the state to :meth:`initial_state` and clear the signals."""
        self.check_reference(ref)
        self.state = np.array(self.initial_state(t0, meas, ref), dtype=float)
        self.signals = {}

    def check_reference(self, ref: Reference) -> None:
        """Refuse a reference without the derivatives this controller needs."""
        if self.reference_order >= 3 and ref.q_dddot is None:
            raise TrajectoryError(
                f"{self.name} needs the third derivative of q_d (tau_d_dot depends on it), but "
                "the trajectory provides derivatives up to order 2 only. Use a trajectory with a "
                "third derivative (PaperTrajectory, Sinusoids, SplineTrajectory, Hold)."
            )

    # -- the two forms --------------------------------------------------------------------------
    @abstractmethod
    def evaluate(
        self, t: float, x_c: np.ndarray, meas: Measurement, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time form: the input u (n,) and the state derivative x_c_dot.

        Also sets :attr:`signals`.
        """

    def step(self, t: float, meas: Measurement, ref: Reference, dt: float) -> np.ndarray:
        """Digital form: u at the sampling instant t, then advance the state to t + dt.

        The default is a forward-Euler update of the state; controllers with stiff internal
        dynamics override it.

        Args:
            t: sampling instant [s].
            meas: the measurements at t.
            ref: the reference at t.
            dt: control period [s].

        Returns:
            The input u (n,), held over [t, t + dt).
        """
        u, x_dot = self.evaluate(t, self.state, meas, ref)
        if x_dot.size:
            self.state = self.state + dt * x_dot
        return u
