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

:meth:`ControlLoop.safe_step` is the same call behind a watchdog: on a reading or an input that
``step()`` refuses (non-finite, or beyond the loop's limits on |q|, |q_dot|, |tau| and |u|), on
anything else raised inside the step but a programming error, or on a step slower than its
budget (``max_overrun`` periods), it returns the hold command (zero, or a brake command) from
then on and says why in :attr:`ControlLoop.fault`. ``step()`` then refuses
(:class:`~adaptive_ctrl.exceptions.WatchdogTripped`) until :meth:`ControlLoop.reset`.

The default limits come from the arm's URDF, widened by a margin so that they catch a reading
no working robot gives (a sensor fault, a wrong unit) rather than a transient:

* q within the joint's position limits widened by :data:`POSITION_MARGIN` (10 %) of its range
  at each end (none for a continuous joint or a joint without limits; a joint with one limit
  keeps it unwidened);
* |q_dot| at most :data:`RATE_MARGIN` (2) times the URDF's velocity limit, |tau| at most 2
  times its effort limit (none where the URDF gives none, zero or an infinite one);
* |u| unbounded: u is in the actuator's unit, which the URDF does not know; the actuator's
  saturation (``u_max``) clips it before the check.
"""

from __future__ import annotations

import math
import numbers
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..control.base import Controller, Measurement, Reference
from ..exceptions import (
    SensorError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
    WatchdogTripped,
)
from ..model.actuators import Actuator
from ..model.arm import Arm
from .results import Result
from .simulator import _add_adaptation, _check_input, _Log, _reference_order
from .trajectories import Trajectory

__all__ = ["POSITION_MARGIN", "RATE_MARGIN", "ControlLoop", "LoopTiming"]

_concatenate = np.concatenate
MAX_SAMPLES = 600_000  # samples the log keeps by default: 10 minutes at 1 kHz
_FIRST_CAPACITY = 4096  # rows allocated at the first call; doubled as the run grows
#: The default position window: the URDF's limits widened by this fraction of the range at
#: each end.
POSITION_MARGIN = 0.1
#: The default |q_dot| and |tau| limits: this many times the URDF's velocity and effort limits.
RATE_MARGIN = 2.0
#: Raised inside a step, these are bugs of the caller or of the code, not faults of the
#: system: ``safe_step`` lets them through instead of holding.
_PROGRAMMING_ERRORS: tuple[type[BaseException], ...] = (
    ShapeError,
    WatchdogTripped,
    TypeError,
    AttributeError,
    NameError,
    AssertionError,
    NotImplementedError,
    ImportError,
)
#: The largest float: the bound of a joint without a limit in :func:`_bounds`.
_LARGEST = sys.float_info.max
_UNITS = {"q": "rad", "q_dot": "rad/s", "tau": "N m", "u": "(unit of u)"}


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
        arm: the arm, for the Result's robot name and URDF (so that the replay finds it) and
            for the default limits; default ``controller.model.arm`` when the controller has
            one.
        q_limit: the largest |q| [rad] ``step()`` accepts, a positive number or (n,) array
            (inf: no limit). ``None`` (the default) takes the arm's URDF limits with the
            margins of the module docstring, as for ``q_dot_limit`` and ``tau_limit``. A
            reading beyond its limit is a :class:`~adaptive_ctrl.exceptions.SensorError`, an
            input beyond it a :class:`~adaptive_ctrl.exceptions.SimulationDiverged`; the
            watchdog of :meth:`safe_step` trips on either. :attr:`limits` holds the windows in
            use.
        q_dot_limit: the largest |q_dot| [rad/s], as ``q_limit``.
        tau_limit: the largest |tau| [N m], as ``q_limit``.
        u_limit: the largest |u|, as ``q_limit``; ``None`` (the default): no limit.

    Raises:
        SimulationError: a bad rate, max_overrun, max_samples or limit, or a preallocated log
            larger than this machine's memory.
        ShapeError: the trajectory, actuator, hold command or a limit has another n than the
            controller.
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
        q_limit: ArrayLike | None = None,
        q_dot_limit: ArrayLike | None = None,
        tau_limit: ArrayLike | None = None,
        u_limit: ArrayLike | None = None,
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
        if self.arm is not None and self.arm.n != n:
            raise ShapeError(
                f"the arm ({self.arm.name}) has n = {self.arm.n} joints but the controller "
                f"({controller.name}) has n = {n}."
            )
        given = {"q": q_limit, "q_dot": q_dot_limit, "tau": tau_limit, "u": u_limit}
        #: The windows step() accepts: signal -> (low (n,), high (n,), where they come from);
        #: a signal without any finite bound is left out.
        self.limits: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
        for signal, value in given.items():
            window = _window(signal, value, n, self.arm)
            if window is not None:
                self.limits[signal] = window
        self._q_window = self.limits.get("q")
        self._q_dot_window = self.limits.get("q_dot")
        self._tau_window = self.limits.get("tau")
        self._u_window = self.limits.get("u")
        self._q_bounds = _bounds(self._q_window, n)
        self._q_dot_bounds = _bounds(self._q_dot_window, n)
        self._tau_bounds = _bounds(self._tau_window, n)
        if self.preallocate:
            _check_memory(self.max_samples, n, controller)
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
            SensorError: q, q_dot or tau has a non-finite entry or one beyond its limit
                (``q_limit``, ``q_dot_limit``, ``tau_limit``: see :attr:`limits`), tau is
                missing for a controller that reads it, or tau is given at some calls and not
                at others.
            SimulationDiverged: the controller returned a non-finite input, or one beyond
                ``u_limit`` (``.result`` holds the run up to the previous sample).
            WatchdogTripped: the watchdog of :meth:`safe_step` has tripped (:attr:`fault`); call
                :meth:`reset` to start again.

        A call that raises leaves the loop as it was (nothing logged, the controller not
        stepped), except for a non-finite input, after which the controller's state has
        advanced.
        """
        start = perf_counter()
        if self.fault is not None:
            raise WatchdogTripped(
                f"the watchdog has tripped ({self.fault}); step() does not run the controller "
                "again until loop.reset() (safe_step() returns the hold command meanwhile)."
            )
        n = self.n
        t = self._check_time(t)
        q = _reading(q, "q", n, self._q_window, self._q_bounds)
        q_dot = _reading(q_dot, "q_dot", n, self._q_dot_window, self._q_dot_bounds)
        k = self._k
        if k == 0:
            self._first_call(tau)
        if tau is not None:
            if not self._with_torque:
                raise SensorError(
                    "tau was not given at the first call, so the loop logs no torque channel: "
                    "pass tau at every call or at none."
                )
            tau = _reading(tau, "tau", n, self._tau_window, self._tau_bounds)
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
        if not np.isfinite(u).all():
            self._check_output(row, t, u, q, q_dot, tau)
        if self._u_window is not None:
            self._check_limit(row, t, u, self._u_window)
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

        The watchdog trips on a reading ``step()`` refuses (a non-finite value, one beyond its
        limit, t not increasing, tau missing: :class:`~adaptive_ctrl.exceptions.SensorError`,
        :class:`~adaptive_ctrl.exceptions.SimulationError`), an input it refuses (non-finite or
        beyond ``u_limit``: :class:`~adaptive_ctrl.exceptions.SimulationDiverged`), anything
        else raised inside the step (a floating-point error, a warning turned into an error by
        ``-W error``, a singular matrix, no memory) or an overrun (a step longer than
        ``max_overrun`` periods, the first call excepted: it resets the controller and may load
        its compiled kernel). From then on every call returns the hold command without running
        the controller, ``step()`` refuses, and :attr:`fault` says what happened and at which
        sample; the logged u of the sample that overran is the hold command, which is what was
        applied. A programming error still raises: a
        :class:`~adaptive_ctrl.exceptions.ShapeError` (a wrong array size, a bug of the caller
        rather than a fault of the system), a ``TypeError``, ``AttributeError``, ``NameError``,
        ``AssertionError``, ``NotImplementedError`` or ``ImportError``.

        Returns:
            u (n,), or a copy of :attr:`hold` once the watchdog has tripped.
        """
        if self.fault is not None:
            return self.hold.copy()
        try:
            u = self.step(t, q, q_dot, tau)
        except _PROGRAMMING_ERRORS:
            raise
        except Exception as err:  # every fault of the system holds; see the docstring
            self._trip(f"t = {_time_text(t)} (sample {self._k}): {type(err).__name__}: {err}")
            return self.hold.copy()
        if self._k > 1 and self.last_step_time > self.budget:
            self._trip(
                f"t = {_time_text(t)} (sample {self._k - 1}): the step took "
                f"{self.last_step_time * 1e6:.0f} us, more than its budget of "
                f"{self.budget * 1e6:.0f} us ({self.max_overrun:g} periods)"
            )
            assert self._log is not None
            self._log.u[self._row(self._k - 1)] = self.hold
            return self.hold.copy()
        return u

    def _trip(self, reason: str) -> None:
        self.fault = reason
        self._fault_sample = self._k

    def reset(self) -> None:
        """Start a new run: forget the log, the step times and the watchdog's fault.

        The next call is a first call again (it resets the controller at its sample, and its
        t may be any time). Take ``loop.result()`` first to keep the run so far.
        """
        self.fault = None
        self._fault_sample = None
        self.last_step_time = math.nan
        self._log = None
        self._k = 0
        self._t_last = -math.inf
        self._times = np.zeros(0)
        self._max_step = 0.0
        self._first_step = math.nan
        self._overruns = 0
        self._max_interval = math.nan
        self._with_torque = False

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
            self._with_run(err)
            raise

    def _with_run(self, err: SimulationDiverged) -> None:
        """Attach the run so far (up to the previous sample) to err, as simulate() does."""
        err.result = self.result() if self._k else None
        if err.result is not None:
            err.result.settings["diverged"] = {"time": float(err.time), "signal": err.signal}

    def _check_limit(
        self, row: int, t: float, u: np.ndarray, window: tuple[np.ndarray, np.ndarray, str]
    ) -> None:
        """Raise SimulationDiverged on an input beyond u_limit, with the run so far."""
        message = _beyond(u, "u", window)
        if message is None:
            return
        err = SimulationDiverged(
            f"{self.controller.name} returned an input {message} at t = {t:.6g} s.",
            time=t,
            signal="u",
        )
        self._with_run(err)
        raise err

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


def _bounds(
    window: tuple[np.ndarray, np.ndarray, str] | None, n: int
) -> tuple[list[float], list[float]]:
    """A window's bounds as Python lists, +-inf replaced by the largest float.

    One comparison per entry, ``low <= v <= high``, then refuses a reading beyond the window and
    a non-finite one alike (NaN compares false, +-inf lies beyond the largest float), which for a
    handful of joints costs less than numpy's calls.
    """
    if window is None:
        return [-_LARGEST] * n, [_LARGEST] * n
    low, high, _ = window
    return (
        np.clip(low, -_LARGEST, _LARGEST).tolist(),
        np.clip(high, -_LARGEST, _LARGEST).tolist(),
    )


def _reading(
    value: Any,
    name: str,
    n: int,
    window: tuple[np.ndarray, np.ndarray, str] | None,
    bounds: tuple[list[float], list[float]],
) -> np.ndarray:
    """A measured vector as a new float array (n,), refused unless finite and within window.

    ``bounds`` is :func:`_bounds` of ``window``: the one check of the common case.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be an array of {n} numbers; got {value!r}.") from None
    if arr.shape != (n,):
        raise ShapeError(f"{name} has shape {arr.shape}; expected ({n},), one entry per joint.")
    low, high = bounds
    for v, lo, hi in zip(arr.tolist(), low, high, strict=True):
        if not lo <= v <= hi:
            break
    else:
        return arr
    if not np.isfinite(arr).all():
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(arr))]
        raise SensorError(
            f"{name} has non-finite entries at joints {bad}: {arr}; every reading must be "
            "finite (a sensor fault? hold the robot, or skip the sample)."
        )
    # Finite and outside the bounds: beyond the window (which then exists).
    message = None if window is None else _beyond(arr, name, window)
    raise SensorError(
        f"{message or f'{name} = {arr} is beyond its limit'}: a sensor fault? hold the robot."
    )


def _beyond(arr: np.ndarray, name: str, window: tuple[np.ndarray, np.ndarray, str]) -> str | None:
    """None when every entry of arr is within the window, else what is beyond it."""
    low, high, source = window
    if (low <= arr).all() and (arr <= high).all():
        return None
    j = int(np.flatnonzero((arr < low) | (arr > high))[0])
    unit = _UNITS[name]
    bound = (
        f"|{name}[{j}]| <= {high[j]:.6g} {unit}"
        if low[j] == -high[j]
        else f"{low[j]:.6g} <= {name}[{j}] <= {high[j]:.6g} {unit}"
    )
    return f"{name}[{j}] = {arr[j]:.6g} {unit} is beyond its limit {bound} ({source})"


def _window(
    signal: str, value: Any, n: int, arm: Arm | None
) -> tuple[np.ndarray, np.ndarray, str] | None:
    """The (low, high, source) window of a signal's limit, or None when it has no bound."""
    option = f"{signal}_limit"
    if value is not None:
        wrong = (
            f"{option} must be a positive number or ({n},) array (inf: no limit); got {value!r}."
        )
        if isinstance(value, str | bytes | bool | np.bool_):
            raise SimulationError(wrong)
        try:
            high = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise SimulationError(wrong) from None
        if high.ndim == 0:
            high = np.full(n, float(high))
        if high.shape != (n,):
            raise ShapeError(f"{option} has shape {high.shape}; expected () or ({n},).")
        if not np.all(high > 0.0):  # NaN fails too
            raise SimulationError(
                f"{option} must be positive (inf for no limit) [{_UNITS[signal]}]; got {high}."
            )
        low, source = -high, option
    elif arm is None or signal == "u":
        return None
    elif signal == "q":
        # No widening where the range is infinite (a continuous joint, a missing bound): a
        # joint with one bound keeps it as it is.
        span = arm.upper - arm.lower
        margin = POSITION_MARGIN * np.where(np.isfinite(span), span, 0.0)
        low, high = arm.lower - margin, arm.upper + margin
        source = (
            f"the URDF's position limits widened by {POSITION_MARGIN:.0%} of the range; set "
            f"{option} to change it"
        )
    else:
        urdf = np.array(arm.velocity_limit if signal == "q_dot" else arm.effort_limit, float)
        given = np.isfinite(urdf) & (urdf > 0.0) & (urdf < 1e10)
        high = np.where(given, RATE_MARGIN * urdf, np.inf)
        low = -high
        what = "velocity" if signal == "q_dot" else "effort"
        source = f"{RATE_MARGIN:g} x the URDF's {what} limit; set {option} to change it"
    if not (np.isfinite(low).any() or np.isfinite(high).any()):
        return None
    for arr in (low, high):
        arr.setflags(write=False)
    return low, high, source


def _check_memory(rows: int, n: int, controller: Controller) -> None:
    """Refuse a preallocated log that this machine's memory cannot hold."""
    row = getattr(controller, "signal_row", None)
    signals = 0 if row is None else int(np.size(row))
    numbers_per_row = 2 + 11 * n + signals  # t, step time, x, u, reference, measurement
    need = 8 * numbers_per_row * rows
    available = _memory()
    if available is not None and need > available:
        raise SimulationError(
            f"preallocate=True with max_samples={rows} needs at least {_bytes(need)} for the log "
            f"({numbers_per_row} numbers of 8 bytes per sample), more than this machine's "
            f"{_bytes(available)} of memory: lower max_samples ({MAX_SAMPLES} is 10 minutes at "
            "1 kHz), or drop preallocate so that the log grows as the run does."
        )


def _memory() -> int | None:
    """The memory available to this process [bytes] (physical memory where unknown), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def _bytes(count: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if count < 1000 or unit == "TB":
            return f"{count:.3g} {unit}"
        count /= 1000
    return f"{count:.3g} TB"  # pragma: no cover


def _time_text(t: Any) -> str:
    try:
        return f"{float(t):.6g} s"
    except (TypeError, ValueError):
        return repr(t)
