"""A control loop for an external system: another simulator, or a robot.

:class:`ControlLoop` is the inner loop of :func:`~adaptive_ctrl.sim.simulate` without the
plant: the caller reads the system, calls ``u = loop.step(t, q, q_dot, tau)`` and applies u. At
each call, with T = 1 / rate the control period,

1. t, q, q_dot (and tau) are checked: shapes (n,), finite values, t later than the last call;
2. the reference r = (q_d, q_d_dot, q_d_ddot[, q_d_dddot])(t) is evaluated;
3. on the first call the controller is reset at (t, q, q_dot, r);
4. u = sat(``controller.step(t, y, r, T)``) with y = (q, q_dot[, tau]) and sat the actuator's
   saturation (by default the actuator the controller believes);
5. the sample is logged into preallocated arrays (t, q, q_dot, tau, u, the reference, the
   controller's signals), and the time the call took (``time.perf_counter``) is kept.

:meth:`ControlLoop.result` returns the run as a :class:`~adaptive_ctrl.sim.Result`, so its
metrics, figures and replay work as on a simulated run. In that Result the measurement is the
state: q and q_dot are what the caller passed (an external loop knows nothing truer), and tau is
the torque passed (NaN at calls without one).

:meth:`ControlLoop.safe_step` is the same call behind a watchdog: on a non-finite reading, a
non-finite input or a step slower than its budget (``max_overrun`` periods), it returns the hold
command (zero, or a brake command) from then on and says why in :attr:`ControlLoop.fault`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..control.base import Controller, Measurement, Reference
from ..exceptions import SensorError, ShapeError, SimulationDiverged, SimulationError
from ..model.actuators import Actuator
from ..model.arm import Arm
from .results import Result
from .simulator import _add_adaptation, _check_input, _Log, _reference_order
from .trajectories import Trajectory

__all__ = ["ControlLoop", "LoopTiming"]

_concatenate = np.concatenate
MAX_SAMPLES = 600_000  # samples the log keeps by default: 10 minutes at 1 kHz
_FIRST_CAPACITY = 4096  # rows allocated at the first call; doubled as the run grows


@dataclass(frozen=True)
class LoopTiming:
    """Step-time statistics of a :class:`ControlLoop`: the time its ``step()`` calls took.

    The first call resets the controller, allocates the log and, for a compiled controller,
    loads its kernel (up to a second): it is reported alone, as ``first``, and the other
    figures are those of the later calls.

    Attributes:
        steps: calls of ``step()`` that returned an input (the first included).
        period: the control period T = 1 / rate [s].
        budget: the step time above which a step is an overrun, ``max_overrun`` x T [s].
        first: the time the first call took [s].
        median: median step time [s] (over the kept samples, the last ``max_samples``).
        p99: 99th percentile of the step time [s] (same samples).
        max: longest step time [s] (over every step after the first).
        overruns: steps that took longer than ``budget`` (every step after the first).
        worst_overrun: the longest step time in periods, max / T, when there was an overrun;
            0.0 otherwise.
        max_interval: the longest interval between the t of two consecutive samples [s] (a late
            sample of the caller's clock); NaN before the second sample.
    """

    steps: int
    period: float
    budget: float
    first: float
    median: float
    p99: float
    max: float
    overruns: int
    worst_overrun: float
    max_interval: float

    def as_dict(self) -> dict[str, Any]:
        """The fields as a dict of numbers (JSON values)."""
        return asdict(self)

    def __str__(self) -> str:
        us = 1e6
        return (
            f"{self.steps} steps at {1.0 / self.period:g} Hz (the first {self.first * 1e3:.1f} "
            f"ms): median {self.median * us:.1f} us, "
            f"p99 {self.p99 * us:.1f} us, max {self.max * us:.1f} us; {self.overruns} overrun(s) "
            f"of {self.budget * us:.0f} us"
            + (f" (worst {self.worst_overrun:.2f} periods)" if self.overruns else "")
        )


class ControlLoop:
    """Run a controller on an external system, one sample at a time (see the module docstring).

    Args:
        controller: the controller; reset at the first call, then stepped at every call.
        trajectory: the reference q_d(t), with the derivatives the controller needs (and at
            least q_d_ddot, which the log keeps).
        rate: the control rate 1 / T [Hz], > 0; T is the ``dt`` of ``controller.step`` and the
            period the step times are compared with.
        actuator: the actuator whose saturation is applied to u; default the one the
            controller believes (``controller.actuator``), else none.
        max_overrun: the step-time budget as a multiple of the period, > 0 (default 1.0: a
            step that takes longer than T is an overrun). Overruns are counted; the watchdog of
            :meth:`safe_step` trips on the first.
        max_samples: the number of samples the log keeps, >= 1. The log starts small and
            doubles as the run grows (a doubling copies the log: pass ``preallocate=True`` to
            allocate every row at the first call instead); past ``max_samples`` samples it keeps
            the last ``max_samples`` (a ring), and the Result's settings count the dropped ones.
        preallocate: allocate the ``max_samples`` rows at the first call, so that no later
            step allocates log memory (for a hardware loop; about 8 bytes per logged number).
        hold: the command :meth:`safe_step` returns once its watchdog has tripped, (n,);
            default zeros (u = 0), or a brake command.
        arm: the arm, for the Result's robot name and URDF (so that the replay finds it);
            default ``controller.model.arm`` when the controller has one.

    Raises:
        SimulationError: a bad rate, max_overrun or max_samples.
        ShapeError: the trajectory, actuator or hold command has another n than the controller.
        TrajectoryError: the trajectory lacks a derivative the controller or the log needs.

    Example::

        loop = ControlLoop(controller, trajectory, rate=1000.0)
        for k in range(steps):
            q, q_dot = read_joints()
            apply(loop.step(k * 1e-3, q, q_dot))
        result = loop.result()          # metrics, figures, replay; loop.timing() for step times
    """

    def __init__(
        self,
        controller: Controller,
        trajectory: Trajectory,
        rate: float = 1000.0,
        *,
        actuator: Actuator | None = None,
        max_overrun: float = 1.0,
        max_samples: int = MAX_SAMPLES,
        preallocate: bool = False,
        hold: ArrayLike | None = None,
        arm: Arm | None = None,
    ) -> None:
        rate = _positive(rate, "rate", "Hz")
        max_overrun = _positive(max_overrun, "max_overrun", "control periods")
        samples: Any = max_samples  # checked as any value: numbers.Integral is not int to mypy
        if isinstance(samples, bool) or not isinstance(samples, numbers.Integral) or samples < 1:
            raise SimulationError(f"max_samples must be an integer >= 1; got {samples!r}.")
        self.controller = controller
        self.trajectory = trajectory
        self.n = n = int(controller.n)
        if trajectory.n != n:
            raise ShapeError(
                f"the trajectory ({type(trajectory).__name__}) has n = {trajectory.n} joints but "
                f"the controller ({controller.name}) has n = {n}."
            )
        if actuator is None:
            actuator = getattr(controller, "actuator", None)
        if actuator is not None and actuator.n != n:
            raise ShapeError(
                f"the actuator ({actuator.name}) has n = {actuator.n} joints but the controller "
                f"({controller.name}) has n = {n}."
            )
        self.actuator = actuator
        self._order = _reference_order(controller, trajectory)
        self.rate = rate
        self.period = 1.0 / rate
        self.max_overrun = max_overrun
        self.budget = max_overrun * self.period
        self.max_samples = int(max_samples)
        self.preallocate = bool(preallocate)
        hold_u = np.zeros(n) if hold is None else np.array(hold, dtype=float)
        if hold_u.shape != (n,) or not np.all(np.isfinite(hold_u)):
            raise ShapeError(
                f"hold has shape {hold_u.shape} (values {hold_u}); expected ({n},), finite."
            )
        hold_u.setflags(write=False)
        self.hold = hold_u
        model = getattr(controller, "model", None)
        self.arm: Arm | None = arm if arm is not None else getattr(model, "arm", None)
        #: Why the watchdog of :meth:`safe_step` tripped (``None`` while it has not).
        self.fault: str | None = None
        #: The time the last ``step()`` took [s] (NaN before the first).
        self.last_step_time = math.nan
        self._log: _Log | None = None
        self._k = 0  # samples logged so far (also past max_samples: the ring's write count)
        self._t_last = -math.inf
        self._times = np.zeros(0)  # step times [s], a ring like the log
        self._max_step = 0.0
        self._first_step = math.nan
        self._overruns = 0
        self._max_interval = math.nan
        self._with_torque = False
        self._fault_sample: int | None = None

    # -- the step -------------------------------------------------------------------------------
    def step(
        self, t: float, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike | None = None
    ) -> np.ndarray:
        """The saturated input u (n,) at sample time t, to be held until the next sample.

        Args:
            t: the sample time [s], later than the previous call's: the time of the reference
                (seconds since the start of the run, from one monotonic clock).
            q: measured joint positions (n,) [rad or m].
            q_dot: measured joint velocities (n,) [rad/s or m/s].
            tau: measured joint torques (n,) [N m]; needed when ``controller.needs_torque``.
                Given (or not) at the first call, it must be given (or not) at every call.

        Returns:
            u (n,), saturated by the actuator (a new array).

        Raises:
            SimulationError: t is not a finite number, or not later than the last call's.
            ShapeError: q, q_dot or tau is not (n,), or the controller returned u of another
                shape.
            SensorError: q, q_dot or tau has a non-finite entry, tau is missing for a
                controller that reads it, or tau is given at some calls and not at others.
            SimulationDiverged: the controller returned a non-finite input (``.result`` holds
                the run up to the previous sample).

        A call that raises leaves the loop as it was (nothing logged, the controller not
        stepped), except for a non-finite input, after which the controller's state has
        advanced.
        """
        start = perf_counter()
        n = self.n
        t = self._check_time(t)
        q = _reading(q, "q", n)
        q_dot = _reading(q_dot, "q_dot", n)
        k = self._k
        if k == 0:
            self._first_call(tau)
        if tau is not None:
            if not self._with_torque:
                raise SensorError(
                    "tau was not given at the first call, so the loop logs no torque channel: "
                    "pass tau at every call or at none."
                )
            tau = _reading(tau, "tau", n)
        elif self._with_torque:
            raise SensorError(
                f"tau is missing at t = {t:.6g} s, but it was given at the first call"
                + (
                    f" and {self.controller.name} reads it (needs_torque)"
                    if self.controller.needs_torque
                    else ""
                )  # fmt: skip
                + ": pass tau at every call."
            )
        meas = Measurement(q, q_dot, tau)
        values = self.trajectory.evaluate(t, self._order)
        ref = Reference(values[0], values[1], values[2], values[3] if self._order >= 3 else None)
        controller = self.controller
        if k == 0:
            controller.reset(t, meas, ref)
        u = controller.step(t, meas, ref, self.period)
        if self.actuator is not None:
            u = self.actuator.saturate(u)
        else:
            u = np.array(u, dtype=float)
        if u.shape != (n,):
            raise ShapeError(
                f"{controller.name} returned u of shape {u.shape} at t = {t:.6g} s; expected "
                f"({n},)."
            )
        log = self._log
        assert log is not None
        row = self._row(k)
        if not u.dot(u) < math.inf:
            self._check_output(row, t, u, q, q_dot, tau)
        # The sample is logged once it is known good, so that a raise leaves the log as it was.
        x = log.x[row]
        if tau is None:
            _concatenate((q, q_dot), out=x[: 2 * n])
            x[2 * n :] = math.nan
        else:
            _concatenate((q, q_dot, tau), out=x)
        log.t[row] = t
        log.u[row] = u
        _concatenate(values[:3], out=log.ref[row])
        log.record(row, controller)
        if k:
            interval = t - self._t_last
            if not interval <= self._max_interval:  # also the first interval (NaN)
                self._max_interval = interval
        self._t_last = t
        self._k = k + 1
        elapsed = perf_counter() - start
        self._times[row] = elapsed
        if not k:
            self._first_step = elapsed
        elif elapsed > self._max_step:
            self._max_step = elapsed
        if k and elapsed > self.budget:
            self._overruns += 1
        self.last_step_time = elapsed
        return u

    def safe_step(
        self, t: float, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike | None = None
    ) -> np.ndarray:
        """:meth:`step` behind a watchdog that holds :attr:`hold` once something went wrong.

        The watchdog trips on a reading it refuses (a non-finite value, t not increasing, tau
        missing: :class:`~adaptive_ctrl.exceptions.SensorError`,
        :class:`~adaptive_ctrl.exceptions.SimulationError`), a non-finite input
        (:class:`~adaptive_ctrl.exceptions.SimulationDiverged`) or an overrun (a step longer
        than ``max_overrun`` periods, the first call excepted: it resets the controller and
        may load its compiled kernel). From then on every call returns the hold command
        without running the controller, and :attr:`fault` says what happened; the logged u of
        the sample that overran is the hold command, which is what was applied. A
        :class:`~adaptive_ctrl.exceptions.ShapeError` (a wrong array size: a bug of the caller,
        not a fault of the system) still raises.

        Returns:
            u (n,), or a copy of :attr:`hold` once the watchdog has tripped.
        """
        if self.fault is not None:
            return self.hold.copy()
        try:
            u = self.step(t, q, q_dot, tau)
        except ShapeError:
            raise
        except (SensorError, SimulationError, SimulationDiverged) as err:
            self._trip(f"t = {_time_text(t)}: {type(err).__name__}: {err}")
            return self.hold.copy()
        if self._k > 1 and self.last_step_time > self.budget:
            self._trip(
                f"t = {_time_text(t)}: the step took {self.last_step_time * 1e6:.0f} us, more "
                f"than its budget of {self.budget * 1e6:.0f} us ({self.max_overrun:g} periods)"
            )
            assert self._log is not None
            self._log.u[self._row(self._k - 1)] = self.hold
            return self.hold.copy()
        return u

    def _trip(self, reason: str) -> None:
        self.fault = reason
        self._fault_sample = self._k

    # -- what the loop kept ---------------------------------------------------------------------
    @property
    def samples(self) -> int:
        """The number of samples logged so far (including those the ring dropped)."""
        return self._k

    def timing(self) -> LoopTiming:
        """The step-time statistics so far (see :class:`LoopTiming`)."""
        N = self._times.shape[0]
        # The kept step times, without the first call's while the ring still holds it.
        kept = self._times[1 : self._k] if self._k <= N else self._times
        median = float(np.median(kept)) if kept.size else math.nan
        p99 = float(np.percentile(kept, 99)) if kept.size else math.nan
        return LoopTiming(
            steps=self._k,
            period=self.period,
            budget=self.budget,
            first=self._first_step,
            median=median,
            p99=p99,
            max=self._max_step if self._k > 1 else math.nan,
            overruns=self._overruns,
            worst_overrun=self._max_step / self.period if self._overruns else 0.0,
            max_interval=self._max_interval,
        )

    def result(self) -> Result:
        """The logged run as a :class:`~adaptive_ctrl.sim.Result` (the last ``max_samples``).

        Its settings describe the loop (``"mode": "external"``, the rate, the controller, the
        actuator, the trajectory) and hold :meth:`timing` under ``"loop"``, with the samples
        the ring dropped and the watchdog's fault.

        Raises:
            SimulationError: no sample was logged yet.
        """
        log = self._log
        if log is None or self._k == 0:
            raise SimulationError("the loop has logged no sample yet: call step() first.")
        kept = min(self._k, log.N)
        log.settings = self._settings()
        result = log.result(kept)
        if self._k > log.N:  # the ring wrapped: oldest row first
            head = self._k % log.N
            result = result._take(np.roll(np.arange(log.N), -head))
        _add_adaptation(result, self.controller)
        return result

    # -- internals ------------------------------------------------------------------------------
    def _check_time(self, t: Any) -> float:
        if type(t) is not float:  # the common case skips the (slow) abstract-class checks
            if isinstance(t, bool | np.bool_) or not isinstance(t, numbers.Real):
                raise SimulationError(f"t must be a number [s]; got {t!r}.")
            t = float(t)
        if not math.isfinite(t):
            raise SimulationError(f"t must be finite [s]; got {t}.")
        if not t > self._t_last:
            raise SimulationError(
                f"t = {t:.9g} s is not later than the previous sample's t = {self._t_last:.9g} s: "
                "the loop's time must increase from call to call (the time since the start of "
                "the run, from one monotonic clock such as time.perf_counter)."
            )
        return t

    def _first_call(self, tau: Any) -> None:
        controller = self.controller
        if controller.needs_torque and tau is None:
            raise SensorError(
                f"{controller.name} reads the joint torque (needs_torque): pass the measured tau "
                "to step(t, q, q_dot, tau) at every call."
            )
        self._with_torque = tau is not None
        rows = self.max_samples if self.preallocate else min(self.max_samples, _FIRST_CAPACITY)
        name = self.arm.name if self.arm is not None else ""
        self._log = _Log(rows, self.n, self._with_torque, name, {})
        self._log.meas_is_state = True  # the loop's measurement is its state
        self._times = np.zeros(rows)

    def _row(self, k: int) -> int:
        """The log row of sample k: the log doubles up to max_samples, then wraps."""
        log = self._log
        assert log is not None
        if k < log.N:
            return k
        if log.N < self.max_samples:
            size = min(2 * log.N, self.max_samples)
            log.grow(size)
            times = np.zeros(size)
            times[: self._times.shape[0]] = self._times
            self._times = times
            if k < log.N:
                return k
        return k % log.N

    def _check_output(
        self,
        row: int,
        t: float,
        u: np.ndarray,
        q: np.ndarray,
        q_dot: np.ndarray,
        tau: np.ndarray | None,
    ) -> None:
        """Raise SimulationDiverged on a non-finite u, with the run so far as its result."""
        assert self._log is not None
        x = np.concatenate((q, q_dot, np.full(self.n, math.nan) if tau is None else tau))
        try:
            _check_input(self._log, self.controller, row, t, u, x)
        except SimulationDiverged as err:
            err.result = self.result() if self._k else None
            if err.result is not None:
                err.result.settings["diverged"] = {"time": float(t), "signal": err.signal}
            raise

    def _settings(self) -> dict[str, Any]:
        arm, controller, log = self.arm, self.controller, self._log
        assert log is not None
        kept = min(self._k, log.N)
        start = self._k % log.N if self._k > log.N else 0  # the oldest kept row
        settings: dict[str, Any] = {
            "robot": arm.name if arm is not None else None,
            "urdf": None
            if arm is None or arm.urdf_path is None
            else str(Path(arm.urdf_path).resolve()),
            "locked_joints": {} if arm is None else dict(arm.locked_joints),
            "n": self.n,
            "controller": controller.name,
            "controller_repr": repr(controller),
            "actuator": repr(self.actuator),
            "trajectory": repr(self.trajectory),
            "sensors": None,
            "plant": "external",
            "duration": float(self._t_last - log.t[start]),
            "control_period": self.period,
            "rate": self.rate,
            "mode": "external",
            "loop": {
                **self.timing().as_dict(),
                "samples": self._k,
                "dropped": self._k - kept,
                "max_samples": self.max_samples,
                "fault": self.fault,
                "fault_sample": self._fault_sample,
            },
        }
        return settings

    def __repr__(self) -> str:
        return (
            f"ControlLoop({self.controller.name}, {type(self.trajectory).__name__}, "
            f"rate={self.rate:g}, samples={self._k})"
        )


def _positive(value: Any, name: str, unit: str) -> float:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise SimulationError(f"{name} must be a number [{unit}]; got {value!r}.")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise SimulationError(f"{name} must be positive and finite [{unit}]; got {value}.")
    return value


def _reading(value: Any, name: str, n: int) -> np.ndarray:
    """A measured vector as a new float array (n,), refused unless finite."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be an array of {n} numbers; got {value!r}.") from None
    if arr.shape != (n,):
        raise ShapeError(f"{name} has shape {arr.shape}; expected ({n},), one entry per joint.")
    if not arr.dot(arr) < math.inf and not np.all(np.isfinite(arr)):
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(arr))]
        raise SensorError(
            f"{name} has non-finite entries at joints {bad}: {arr}; every reading must be "
            "finite (a sensor fault? hold the robot, or skip the sample)."
        )
    return arr


def _time_text(t: Any) -> str:
    try:
        return f"{float(t):.6g} s"
    except (TypeError, ValueError):
        return repr(t)
