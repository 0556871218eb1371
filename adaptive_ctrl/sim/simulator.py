"""The closed loop: a controller driving the plant along a reference, sampled or continuous.

:func:`simulate` runs one of two loops.

Digital (``mode="digital"``), the sampled-data loop of a real robot. At each sample
t_k = k T (k = 0, .., K with K = floor(duration / T)):

1. the reference r_k = (q_d, q_d_dot, q_d_ddot[, q_d_dddot])(t_k) is evaluated,
2. the sensors read y_k from the true (q, q_dot, tau)(t_k),
3. the controller computes u_k = ``controller.step(t_k, y_k, r_k, T)`` (and advances its state),
4. the actuator's saturation is applied and u_k is held (zero-order hold) while the plant is
   integrated over [t_k, t_k+1] -- by ``substeps`` fixed RK4 steps, or by SciPy's
   ``solve_ivp`` (DOP853 at rtol 1e-10, atol 1e-12 by default) restarted each period.

Continuous (``mode="continuous"``), for checking theory: the controller's state x_c is integrated
together with the plant, u = ``controller.evaluate(t, x_c, y, r)`` at every stage of fixed-step
RK4 (step T / substeps) with exact measurements y = (q, q_dot[, tau]); the run is logged every
control period T.

Both log, at each sample, t, the true (q, q_dot, tau), the applied u, the reference (q_d,
q_d_dot, q_d_ddot), the measurement, and a copy of every entry of ``controller.signals`` into a
:class:`~adaptive_ctrl.sim.Result`. The last sample, at t_K, is logged with the controller's
output there (not applied).

After each period the state must be finite and every |x_i| below ``max_state``; otherwise
:class:`~adaptive_ctrl.exceptions.SimulationDiverged` says when, which signal, the last finite
state, and carries the partial Result. Floating-point warnings (overflow, invalid) are silenced
inside the loop because this check reports them, with more context.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._progress import progress_bar
from ..control.base import Controller, Measurement, Reference
from ..exceptions import (
    ParameterError,
    SensorError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
    TrajectoryError,
)
from ..model.actuators import Actuator
from ..model.arm import Arm
from .plant import Plant, PlantProtocol, rk4, solve_ivp_step
from .results import Result
from .sensors import Sensors
from .trajectories import Trajectory

__all__ = ["simulate"]

_INTEGRATORS = ("rk4", "solve_ivp")
MAX_PERIODS = 500_000  # control periods a run may have unless max_periods says more
MAX_SUBSTEPS = 1000  # plant steps per control period
_REFERENCE_BLOCK = 500  # samples of the reference evaluated per vectorised call
_MODES = ("digital", "continuous")


def simulate(
    arm: Arm,
    actuator: Actuator,
    controller: Controller,
    trajectory: Trajectory,
    *,
    duration: float,
    control_period: float = 1e-3,
    sensors: Sensors | None = None,
    initial_state: Mapping[str, Any] | np.ndarray | None = None,
    seed: int | None = 0,
    substeps: int | None = None,
    integrator: str = "rk4",
    mode: str = "digital",
    plant: PlantProtocol | None = None,
    progress: bool | None = None,
    max_state: float = 1e6,
    ivp_options: Mapping[str, Any] | None = None,
    callback: Callable[[float, np.ndarray, np.ndarray], Any] | None = None,
    max_periods: int = MAX_PERIODS,
) -> Result:
    """Simulate the closed loop (see the module docstring for the two loops).

    Args:
        arm: the arm.
        actuator: the true actuator (the controller holds its own belief).
        controller: the controller; it is reset at t = 0 and its state advances with the run.
        trajectory: the reference; it must provide q_d_ddot, and q_d_dddot when
            ``controller.reference_order`` is 3.
        duration: length of the run [s], > 0.
        control_period: the sampling period T [s], 0 < T <= duration.
        sensors: the measurement model (digital mode); default exact sensors, with a torque
            channel when ``controller.needs_torque``. Continuous mode takes exact measurements
            and accepts only ideal sensors here.
        initial_state: ``None`` (q = q_d(0), q_dot = q_d_dot(0), tau = 0), a mapping with any of
            the keys ``"q"``, ``"q_dot"``, ``"tau"`` (the others take those defaults), or the
            whole plant state [q, q_dot, tau] (3n,).
        seed: the sensors' noise seed (``sensors.reset(seed)``); ``None`` keeps the sensors'
            own seed.
        substeps: RK4 steps per control period, 1 to 1000. ``None`` (the default) takes the fewest
            that keep RK4 stable on the actuator, T |lambda_max(A)| / substeps <= 2: one at
            1 kHz for actuators up to 300 Hz (at 1 kHz more substeps change the bundled
            studies' tracking error by under 1e-3 of itself).
        integrator: ``"rk4"`` (fixed steps) or ``"solve_ivp"`` (SciPy, adaptive).
        mode: ``"digital"`` or ``"continuous"``.
        plant: the true plant; default ``Plant(arm, actuator)`` (URDF damping and friction, no
            payload). Any object that meets :class:`~adaptive_ctrl.sim.PlantProtocol`
            (:class:`~adaptive_ctrl.sim.MujocoPlant`, a user's simulator) runs in
            digital mode; it is stepped by its ``advance`` with ``substeps`` as given (``None``:
            its own choice), and ``integrator`` must stay ``"rk4"``. Its actuator must be
            ``actuator``.
        progress: a tqdm progress bar: ``None`` shows one when stderr is a terminal and the
            environment variable ``CI`` is unset, ``True`` always, ``False`` never.
        max_state: divergence threshold on every entry of the plant state, > 0.
        ivp_options: keyword arguments for ``scipy.integrate.solve_ivp``.
        callback: called as ``callback(t, q, q_d)`` at every logged sample, with the true q and
            the desired q_d (both (n,), copies); for example
            ``adaptive_ctrl.viz.LiveView(arm).as_callback()`` streams the run to a meshcat
            server as it is computed.
        max_periods: the largest number of control periods ``duration / control_period`` that
            a run may have (default 500 000: 500 s at 1 kHz, a few minutes of computing and
            about 30 MB of log per joint). Raise it to run longer; a typo such as
            ``control_period=1e-9`` is refused instead of running for hours.

    Returns:
        The :class:`~adaptive_ctrl.sim.Result`, K + 1 samples at t_k = k T.

    Raises:
        SimulationError: bad duration, period, substeps, integrator, mode, seed or max_state,
            more than ``max_periods`` periods, an unknown initial_state key, a plant built
            for another actuator, or a plant other than :class:`~adaptive_ctrl.sim.Plant` in
            continuous mode.
        ShapeError: the trajectory, controller or actuator has another n than the arm, an
            initial state part is not (n,), or the controller returns u of another shape.
        TrajectoryError: the trajectory lacks a derivative the controller (or the log) needs.
        SensorError: the controller needs a torque measurement the sensors do not provide.
        SimulationDiverged: the state or the input went non-finite or past ``max_state``.
    """
    T, K, substeps = _check_timing(duration, control_period, substeps, max_state, max_periods)
    seed = _check_seed(seed)
    if integrator not in _INTEGRATORS:
        raise SimulationError(f"unknown integrator '{integrator}': use one of {_INTEGRATORS}.")
    if mode not in _MODES:
        raise SimulationError(f"unknown mode '{mode}': use one of {_MODES}.")
    n = arm.n
    _check_sizes(arm, actuator, controller, trajectory)
    order = _reference_order(controller, trajectory)
    if plant is None:
        plant = Plant(arm, actuator)
    elif not isinstance(plant, PlantProtocol):
        raise SimulationError(
            f"plant must be a Plant, a MujocoPlant or another object with the members of "
            f"adaptive_ctrl.sim.PlantProtocol (n, actuator, advance, describe); got "
            f"{type(plant).__name__}."
        )
    if plant.actuator is not actuator or plant.n != n:
        raise SimulationError(
            "the plant was built for another actuator or arm: pass plant=Plant(arm, actuator, "
            "...) with the same actuator as simulate()'s."
        )
    external = not isinstance(plant, Plant)
    if external and mode == "continuous":
        raise SimulationError(
            f"mode='continuous' integrates the plant's vector field together with the "
            f"controller, and {type(plant).__name__} has none: use mode='digital' with this "
            "plant, or the built-in Plant for continuous time."
        )
    if external and integrator != "rk4":
        raise SimulationError(
            f"integrator={integrator!r} applies to the built-in Plant; "
            f"{type(plant).__name__} integrates itself: leave integrator at 'rk4'."
        )
    if substeps is None and not external:
        substeps = _stable_substeps(actuator, T) if integrator == "rk4" else 1
    if mode == "digital":
        sensors = _digital_sensors(sensors, controller, n)
        _check_delays(sensors, K)
        if seed is not None:
            sensors.reset(seed)
        with_torque = sensors.has_torque_sensor
    else:
        with_torque = _continuous_sensors(sensors, controller)
    x0 = _initial_state(initial_state, trajectory, n)
    settings = _settings(
        arm, actuator, controller, trajectory, plant, sensors if mode == "digital" else None,
        duration=duration, T=T, substeps=substeps, integrator=integrator, mode=mode, seed=seed,
        max_state=max_state, ivp_options=ivp_options,
    )  # fmt: skip
    log = _Log(K + 1, n, with_torque, arm.name, settings)
    run = _Run(T, K, order, substeps, integrator, ivp_options, max_state, callback)
    bar = progress_bar(K, f"simulate {controller.name}", "period", progress, leave=False)
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if mode == "digital":
                assert sensors is not None
                _run_digital(plant, controller, trajectory, sensors, x0, log, bar, run)
            else:
                assert isinstance(plant, Plant) and substeps is not None
                _run_continuous(
                    plant, controller, trajectory, x0, log, bar, run, with_torque=with_torque
                )
    except SimulationDiverged as err:
        if err.result is not None:
            _add_adaptation(err.result, controller)
        raise
    finally:
        if bar is not None:
            bar.close()
    result = log.result(K + 1)
    _add_adaptation(result, controller)
    return result


def _add_adaptation(result: Result, controller: Controller) -> None:
    """How the controller kept its estimates physical, if it says (``settings["adaptation"]``).

    Adds ``first_nonphysical_time``: the first logged time [s] at which theta_hat left the
    physically consistent set (positive masses, Sigma positive definite; no user bounds), or
    ``None``. Only the paper's law as printed (``adaptation="gradient"``) can leave it.
    """
    summary = getattr(controller, "adaptation_summary", None)
    if not callable(summary):
        return
    out = summary()
    theta = result.signals.get("theta_hat")
    model = getattr(controller, "model", None)
    index = getattr(controller, "adapted_index", None)
    if theta is not None and len(theta) and model is not None and index is not None:
        from ..model.physical import PhysicalSet

        try:
            physical = PhysicalSet(model, index)
        except ParameterError as err:
            # The nominal parameters are not inside the set (an arm loaded with
            # check_inertia=False): the run stands, this one metric is left out.
            warnings.warn(
                f"the run is complete, but first_nonphysical_time is left out of its "
                f"settings['adaptation']: {err}",
                UserWarning,
                stacklevel=3,
            )
        else:
            k = physical.first_outside(theta)
            out["first_nonphysical_time"] = None if k is None else float(result.t[k])
    result.settings["adaptation"] = out


# -- the two loops ------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Run:
    """What both loops take from ``simulate``'s arguments: timing, integration, the callback."""

    T: float
    K: int
    order: int
    substeps: int | None
    integrator: str
    ivp_options: Mapping[str, Any] | None
    max_state: float
    callback: Callable[[float, np.ndarray, np.ndarray], Any] | None


def _run_digital(
    plant: PlantProtocol,
    controller: Controller,
    trajectory: Trajectory,
    sensors: Sensors,
    x0: np.ndarray,
    log: _Log,
    bar: Any,
    run: _Run,
) -> None:
    T, K, order, substeps, integrator = run.T, run.K, run.order, run.substeps, run.integrator
    ivp_options, max_state, callback = run.ivp_options, run.max_state, run.callback
    n = plant.n
    n2 = 2 * n
    limit_sq = max_state * max_state
    # Locals for the hot loop.
    sample = trajectory.sample
    measure = sensors.measure
    step = controller.step
    saturate = plant.actuator.saturate
    # Any plant but the built-in one is stepped through the protocol's advance.
    advance = None if isinstance(plant, Plant) else plant.advance
    use_rk4 = integrator == "rk4"
    inline_rk4 = False
    steps = 1
    if isinstance(plant, Plant):
        assert substeps is not None
        steps = substeps
        h = T / steps
        held_input = plant.held_input
        rk4_applied = plant.rk4_applied
        # The written-out RK4 when the plant's vector field is the stock one.
        inline_rk4 = use_rk4 and type(plant).held_input is Plant.held_input
    shape_n = (n,)
    has_jerk = order >= 3
    L_t, L_x, L_u, L_ref, L_meas = log.t, log.x, log.u, log.ref, log.meas
    meas_width = L_meas.shape[1]
    with_torque = sensors.has_torque_sensor
    # Exact sensors return a copy of the true signals: read them as one copy of the state.
    exact = _exact_sensors(sensors)
    log.meas_is_state = exact
    log_signals = log.record
    chunk = max(1, K // 200)
    # The reference on the sample grid, a block of samples at a time (one vectorised call).
    block = _REFERENCE_BLOCK
    R0: Any = None
    R1: Any = None
    R2: Any = None
    R3: Any = None
    k_block = 0
    x = x0
    for k in range(K + 1):
        t = k * T
        j = k - k_block
        if R0 is None or j == block:
            k_block, j = k, 0
            k_end = min(K + 1, k + block)
            values = sample(np.arange(k, k_end) * T, order)
            R0, R1, R2 = values[0], values[1], values[2]
            R3 = values[3] if has_jerk else None
            L_ref[k:k_end, :n] = R0
            L_ref[k:k_end, n:n2] = R1
            L_ref[k:k_end, n2:] = R2
        ref = Reference(R0[j], R1[j], R2[j], R3[j] if R3 is not None else None)
        if exact and k:
            xm = x.copy()
            meas = Measurement(xm[:n], xm[n:n2], xm[n2:] if with_torque else None)
        else:
            meas = measure(t, x[:n], x[n:n2], x[n2:])
        if k == 0:
            controller.reset(t, meas, ref)
        try:
            u = saturate(step(t, meas, ref, T))
        except np.linalg.LinAlgError as err:
            log.fail(k, t, "u", x, f"the controller failed at t = {t:.6g} s: {err}", err)
        if u.shape != shape_n:
            raise ShapeError(
                f"{controller.name} returned u of shape {u.shape} at t = {t:.6g} s; expected "
                f"{shape_n}."
            )
        uu = u.dot(u)
        if not uu < math.inf:  # non-finite (or overflowing) input
            _check_input(log, controller, k, t, u, x)
        L_t[k] = t
        L_x[k] = x
        L_u[k] = u
        if not exact:
            row = L_meas[k]
            row[:n] = meas.q
            row[n:n2] = meas.q_dot
            if meas_width > n2:
                row[n2:] = meas.tau
        log_signals(k, controller)
        if callback is not None:
            callback(t, x[:n].copy(), np.array(R0[j]))
        if k == K:
            break
        if advance is not None:
            try:
                x_next = advance(t, x, u, T, substeps)
            except SimulationDiverged as err:
                if err.result is not None:
                    raise
                log.fail(k + 1, err.time, err.signal, x, str(err), err)
        elif inline_rk4:
            x_next = rk4_applied(t, x, u, h, steps)  # u is saturated already
        elif use_rk4:
            x_next = rk4(held_input(u), t, x, h, steps)
        else:
            x_next = solve_ivp_step(held_input(u), t, x, T, ivp_options)
        if not x_next.dot(x_next) < limit_sq:
            _check_state(log, plant, k, (k + 1) * T, x_next, x, max_state)
        x = x_next
        if bar is not None and (k + 1) % chunk == 0:
            bar.update(chunk)
    if bar is not None:
        bar.update(K - bar.n)


def _exact_sensors(sensors: Sensors) -> bool:
    """Whether ``sensors.measure`` returns exact copies of the true signals (ideal channels)."""
    if type(sensors).measure is not Sensors.measure:
        return False
    channels = [sensors.q, sensors.q_dot] + ([sensors.tau] if sensors.tau is not None else [])
    return all(channel.is_ideal for channel in channels)


def _run_continuous(
    plant: Plant,
    controller: Controller,
    trajectory: Trajectory,
    x0: np.ndarray,
    log: _Log,
    bar: Any,
    run: _Run,
    *,
    with_torque: bool,
) -> None:
    T, K, order, integrator = run.T, run.K, run.order, run.integrator
    ivp_options, max_state, callback = run.ivp_options, run.max_state, run.callback
    assert run.substeps is not None
    substeps = run.substeps
    n = plant.n
    n2, n3 = 2 * n, 3 * n
    h = T / substeps
    limit_sq = max_state * max_state
    evaluate = trajectory.evaluate
    has_jerk = order >= 3
    derivative = plant.derivative
    saturate = plant.actuator.saturate
    control = controller.evaluate
    concatenate = np.concatenate

    def reference(t: float) -> tuple[tuple[np.ndarray, ...], Reference]:
        values = evaluate(t, order)
        return values, Reference(values[0], values[1], values[2], values[3] if has_jerk else None)

    def measurement(x: np.ndarray) -> Measurement:
        return Measurement(x[:n].copy(), x[n:n2].copy(), x[n2:n3].copy() if with_torque else None)

    def closed_loop(t: float, z: np.ndarray) -> np.ndarray:
        x = z[:n3]
        u, x_c_dot = control(t, z[n3:], measurement(x), reference(t)[1])
        return concatenate((derivative(t, x, saturate(u)), np.asarray(x_c_dot, dtype=float)))

    values, ref = reference(0.0)
    controller.reset(0.0, measurement(x0), ref)
    z = concatenate((x0, np.asarray(controller.state, dtype=float)))
    (L_t, L_q, L_qd, L_tau, L_u, L_qd_, L_qdd_, L_qddd_, L_mq, L_mqd, L_mtau) = log.columns()
    chunk = max(1, K // 200)
    for k in range(K + 1):
        t = k * T
        x = z[:n3]
        values, ref = reference(t)
        meas = measurement(x)
        try:
            u_raw, _ = control(t, z[n3:], meas, ref)
        except np.linalg.LinAlgError as err:
            log.fail(k, t, "u", x, f"the controller failed at t = {t:.6g} s: {err}", err)
        u = saturate(u_raw)
        if u.shape != (n,):
            raise ShapeError(
                f"{controller.name} returned u of shape {u.shape} at t = {t:.6g} s; expected "
                f"({n},)."
            )
        if not u.dot(u) < math.inf:
            _check_input(log, controller, k, t, u, x)
        L_t[k] = t
        L_q[k] = x[:n]
        L_qd[k] = x[n:n2]
        L_tau[k] = x[n2:n3]
        L_u[k] = u
        L_qd_[k] = values[0]
        L_qdd_[k] = values[1]
        L_qddd_[k] = values[2]
        L_mq[k] = meas.q
        L_mqd[k] = meas.q_dot
        if L_mtau is not None:
            L_mtau[k] = meas.tau
        log.record(k, controller)
        if callback is not None:
            callback(t, x[:n].copy(), np.array(values[0]))
        if k == K:
            break
        if integrator == "rk4":
            z_next = rk4(closed_loop, t, z, h, substeps)
        else:
            z_next = solve_ivp_step(closed_loop, t, z, T, ivp_options)
        x_next = z_next[:n3]
        if not x_next.dot(x_next) < limit_sq:
            _check_state(log, plant, k, (k + 1) * T, x_next, x, max_state)
        x_c = z_next[n3:]
        if x_c.size and not np.all(np.isfinite(x_c)):
            log.fail(
                k + 1,
                (k + 1) * T,
                "controller state",
                x,
                f"the state of {controller.name} became non-finite at t = {(k + 1) * T:.6g} s.",
            )
        z = z_next
        controller.state = np.array(x_c)
        if bar is not None and (k + 1) % chunk == 0:
            bar.update(chunk)
    controller.state = np.array(z[n3:])
    if bar is not None:
        bar.update(K - bar.n)


# -- divergence ---------------------------------------------------------------------------------
def _check_input(
    log: _Log, controller: Controller, k: int, t: float, u: np.ndarray, x: np.ndarray
) -> None:
    """Raise SimulationDiverged if u is not finite, naming the first non-finite signal."""
    if np.all(np.isfinite(u)):
        return  # finite, only large: the plant check decides
    culprit = "u"
    for key, value in controller.signals.items():
        arr = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            culprit = key
            break
    else:
        state = np.asarray(controller.state, dtype=float)
        if state.size and not np.all(np.isfinite(state)):
            culprit = "controller state"
    detail = "" if culprit == "u" else f" (its signal/state '{culprit}' is non-finite)"
    log.fail(
        k,
        t,
        culprit,
        x,
        f"{controller.name} returned a non-finite input u = {u} at t = {t:.6g} s{detail}.",
    )


def _check_state(
    log: _Log,
    plant: PlantProtocol,
    k: int,
    t_bad: float,
    x_bad: np.ndarray,
    x_last: np.ndarray,
    max_state: float,
) -> None:
    """Raise SimulationDiverged if x_bad has a non-finite entry or one past max_state."""
    n = plant.n
    parts = {"tau": x_bad[2 * n :], "q_dot": x_bad[n : 2 * n], "q": x_bad[:n]}
    bad = []
    for name, part in parts.items():  # causal order: u drives tau drives q_dot drives q
        if not np.all(np.isfinite(part)):
            bad.append((name, "non-finite"))
        elif np.max(np.abs(part)) >= max_state:
            bad.append((name, f"max |{name}| = {np.max(np.abs(part)):.3g} >= {max_state:.3g}"))
    if not bad:
        return
    what = "; ".join(f"{name}: {reason}" for name, reason in bad)
    log.fail(
        k + 1,
        t_bad,
        bad[0][0],
        x_last,
        f"the simulation diverged at t = {t_bad:.6g} s ({what}); the last finite state, at "
        f"t = {log.t[k]:.6g} s, is in .last_state and the run up to it in .result.",
    )


# -- the log ------------------------------------------------------------------------------------
class _Log:
    """Preallocated time-major arrays of one run, and the controller signals found on the way."""

    def __init__(
        self, N: int, n: int, with_torque: bool, arm_name: str, settings: dict[str, Any]
    ) -> None:
        self.N = N
        self.t = np.zeros(N)
        # Row-major blocks, so that a whole plant state or reference is one row write; the
        # named columns are views of them.
        self.x = np.zeros((N, 3 * n))
        self.q, self.q_dot, self.tau = self.x[:, :n], self.x[:, n : 2 * n], self.x[:, 2 * n :]
        self.u = np.zeros((N, n))
        self.ref = np.zeros((N, 3 * n))
        self.q_d = self.ref[:, :n]
        self.q_d_dot = self.ref[:, n : 2 * n]
        self.q_d_ddot = self.ref[:, 2 * n :]
        self.meas = np.zeros((N, (3 if with_torque else 2) * n))
        self.meas_q, self.meas_q_dot = self.meas[:, :n], self.meas[:, n : 2 * n]
        self.meas_tau = self.meas[:, 2 * n :] if with_torque else None
        # Exact sensors: the measurement is the state, copied over when the Result is built.
        self.meas_is_state = False
        self._signals: dict[str, np.ndarray] = {}
        # Controllers that publish one flat signal row (the compiled backstepping step): one
        # row write per sample, split into named signals when the Result is built.
        self._rows: np.ndarray | None = None
        self._row_layout: Mapping[str, slice] = {}
        self.arm_name = arm_name
        self.settings = settings

    def grow(self, N: int) -> None:
        """Enlarge the log to N rows, keeping the rows written so far (a run of unknown length).

        The new rows are zeros (NaN for the controller signals, as in a fresh log).
        """
        if N <= self.N:
            return
        n = self.u.shape[1]

        def bigger(old: np.ndarray, fill: float = 0.0) -> np.ndarray:
            new = np.full((N, *old.shape[1:]), fill) if fill else np.zeros((N, *old.shape[1:]))
            new[: self.N] = old
            return new

        self.t = bigger(self.t)
        self.x = bigger(self.x)
        self.q, self.q_dot, self.tau = self.x[:, :n], self.x[:, n : 2 * n], self.x[:, 2 * n :]
        self.u = bigger(self.u)
        self.ref = bigger(self.ref)
        self.q_d = self.ref[:, :n]
        self.q_d_dot = self.ref[:, n : 2 * n]
        self.q_d_ddot = self.ref[:, 2 * n :]
        with_torque = self.meas_tau is not None
        self.meas = bigger(self.meas)
        self.meas_q, self.meas_q_dot = self.meas[:, :n], self.meas[:, n : 2 * n]
        self.meas_tau = self.meas[:, 2 * n :] if with_torque else None
        self._signals = {key: bigger(value, np.nan) for key, value in self._signals.items()}
        if self._rows is not None:
            self._rows = bigger(self._rows, np.nan)
        self.N = N

    def columns(self) -> tuple[Any, ...]:
        return (
            self.t,
            self.q,
            self.q_dot,
            self.tau,
            self.u,
            self.q_d,
            self.q_d_dot,
            self.q_d_ddot,
            self.meas_q,
            self.meas_q_dot,
            self.meas_tau,
        )

    def record(self, k: int, controller: Controller) -> None:
        """Log the controller's signals at row k: its flat row if it has one, else its dict."""
        row = getattr(controller, "signal_row", None)
        if row is None:
            self.signals(k, controller.signals)
            return
        if self._rows is None:
            self._rows = np.full((self.N, row.shape[0]), np.nan)
            self._row_layout = dict(controller.signal_layout or {})
        self._rows[k] = row

    def signals(self, k: int, signals: Mapping[str, Any]) -> None:
        """Copy every controller signal into row k (a new name gets NaN in earlier rows)."""
        store = self._signals
        for key, value in signals.items():
            try:
                store[key][k] = value
            except KeyError:
                arr = np.asarray(value, dtype=float)
                buf = np.full((self.N, *arr.shape), np.nan)
                buf[k] = arr
                store[key] = buf
            except ValueError as err:
                raise ShapeError(
                    f"controller signal '{key}' has shape {np.shape(value)} at sample {k}; it "
                    f"had shape {store[key].shape[1:]} before."
                ) from err

    def result(self, rows: int) -> Result:
        cut = slice(0, rows)
        if self.meas_is_state:
            self.meas[cut] = self.x[cut, : self.meas.shape[1]]
        return Result(
            t=self.t[cut].copy(),
            q=self.q[cut].copy(),
            q_dot=self.q_dot[cut].copy(),
            tau=self.tau[cut].copy(),
            u=self.u[cut].copy(),
            q_d=self.q_d[cut].copy(),
            q_d_dot=self.q_d_dot[cut].copy(),
            q_d_ddot=self.q_d_ddot[cut].copy(),
            meas_q=self.meas_q[cut].copy(),
            meas_q_dot=self.meas_q_dot[cut].copy(),
            meas_tau=None if self.meas_tau is None else self.meas_tau[cut].copy(),
            signals=self._split_signals(cut),
            settings=self.settings,
            arm_name=self.arm_name,
        )

    def _split_signals(self, cut: slice) -> dict[str, np.ndarray]:
        signals = {key: value[cut].copy() for key, value in self._signals.items()}
        if self._rows is not None:
            rows = self._rows[cut]
            for key, columns in self._row_layout.items():
                signals[key] = rows[:, columns].copy()
        return signals

    def fail(
        self,
        rows: int,
        t: float,
        signal: str,
        last_state: np.ndarray,
        message: str,
        cause: BaseException | None = None,
    ) -> None:
        """Raise SimulationDiverged with the first ``rows`` samples as the partial Result."""
        partial = self.result(rows)
        partial.settings["diverged"] = {"time": float(t), "signal": signal}
        error = SimulationDiverged(
            message, time=float(t), signal=signal, last_state=np.array(last_state), result=partial
        )
        if cause is not None:
            raise error from cause
        raise error


# -- validation ---------------------------------------------------------------------------------
def _stable_substeps(actuator: Any, T: float) -> int:
    """The fewest RK4 steps per period with h |lambda| <= 2 for every eigenvalue of A.

    RK4 is stable on the negative real axis up to h |lambda| = 2.785; 2 leaves a margin and
    keeps the actuator's fastest mode resolved to better than 1 %.
    """
    fastest = float(np.max(np.abs(actuator.eigenvalues)))
    needed = T * fastest / 2.0
    if not needed <= MAX_SUBSTEPS:
        raise SimulationError(
            f"the actuator's fastest mode, |lambda| = {fastest:.3g} 1/s, needs "
            f"{needed:.3g} RK4 steps per control period of {T:g} s to stay stable, more than "
            f"{MAX_SUBSTEPS}: raise the control rate, model a slower actuator, or use "
            "integrator='solve_ivp'."
        )
    return max(1, math.ceil(needed))


def _real(value: Any, name: str, unit: str) -> float:
    """A real number given as an int or float (not a bool or a string), as a float."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise SimulationError(f"{name} must be a number [{unit}]; got {value!r}.")
    return float(value)


def _check_timing(
    duration: float,
    control_period: float,
    substeps: int | None,
    max_state: float,
    max_periods: int = MAX_PERIODS,
) -> tuple[float, int, int | None]:
    duration = _real(duration, "duration", "s")
    T = _real(control_period, "control_period", "s")
    if not (math.isfinite(duration) and duration > 0.0):
        raise SimulationError(f"duration must be positive and finite [s]; got {duration}.")
    if not (math.isfinite(T) and T > 0.0):
        raise SimulationError(f"control_period must be positive and finite [s]; got {T}.")
    if T > duration:
        raise SimulationError(
            f"control_period ({T} s) is longer than duration ({duration} s): the run would have "
            "no control period; shorten the period or lengthen the run."
        )
    if substeps is not None and (
        isinstance(substeps, bool)
        or not isinstance(substeps, numbers.Real)
        or not math.isfinite(substeps)
        or int(substeps) != substeps
        or substeps < 1
    ):
        raise SimulationError(f"substeps must be an integer >= 1 (or None); got {substeps!r}.")
    if substeps is not None and substeps > MAX_SUBSTEPS:
        raise SimulationError(
            f"substeps = {substeps:g} plant steps per control period is more than "
            f"{MAX_SUBSTEPS}; raise the control rate instead (a period is {T:g} s)."
        )
    max_state = _real(max_state, "max_state", "state units")
    if not (max_state > 0.0):
        raise SimulationError(f"max_state must be positive; got {max_state}.")
    if isinstance(max_periods, bool) or not isinstance(max_periods, numbers.Integral):
        raise SimulationError(f"max_periods must be an integer; got {max_periods!r}.")
    periods = duration / T
    if periods > max_periods + 1e-9 * periods:
        raise SimulationError(
            f"duration {duration:g} s at control_period {T:g} s ({1.0 / T:g} Hz) is "
            f"{periods:.3g} control periods, more than max_periods = {max_periods}: check the "
            "rate and the duration, or pass a larger max_periods (the study key "
            "'max_periods') to run it anyway."
        )
    K = int(math.floor(periods + 1e-9))
    return T, K, None if substeps is None else int(substeps)


def _check_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise SimulationError(
            f"seed must be a non-negative integer (or None to keep the sensors' own); got {seed!r}."
        )
    return int(seed)


def _check_sizes(
    arm: Arm, actuator: Actuator, controller: Controller, trajectory: Trajectory
) -> None:
    n = arm.n
    for what, other in (
        (f"the trajectory ({type(trajectory).__name__})", trajectory.n),
        (f"the controller ({getattr(controller, 'name', type(controller).__name__)})",
         getattr(controller, "n", n)),
        (f"the actuator ({actuator.name})", actuator.n),
    ):  # fmt: skip
        if other != n:
            raise ShapeError(
                f"{what} has n = {other} joints but arm '{arm.name}' has n = {n} "
                f"({list(arm.joint_names)})."
            )


def _reference_order(controller: Controller, trajectory: Trajectory) -> int:
    """The derivative order to evaluate: the controller's, and at least 2 (q_d_ddot is logged)."""
    order = max(2, int(controller.reference_order))
    if trajectory.order < order:
        try:
            trajectory.evaluate(0.0, order)
        except TrajectoryError as err:
            why = (
                f"{controller.name} needs derivatives of q_d up to order {order}"
                if order == controller.reference_order
                else f"the simulation logs q_d_ddot (order {order})"
            )
            raise TrajectoryError(f"{why}: {err}") from err
    return order


def _digital_sensors(sensors: Sensors | None, controller: Controller, n: int) -> Sensors:
    if sensors is None:
        return Sensors.ideal(with_torque=controller.needs_torque, n=n)
    if not isinstance(sensors, Sensors):
        raise SensorError(f"sensors must be a Sensors or None; got {sensors!r}.")
    if controller.needs_torque and not sensors.has_torque_sensor:
        raise SensorError(
            f"{controller.name} reads the joint torque (needs_torque), but the sensors have no "
            "torque channel: pass Sensors(..., tau=Channel(...)) or Sensors.ideal(with_torque="
            "True)."
        )
    if sensors.n is not None and sensors.n != n:
        raise SensorError(f"the sensors are set up for n = {sensors.n} joints; the arm has {n}.")
    return sensors


def _check_delays(sensors: Sensors, K: int) -> None:
    for name in ("q", "q_dot", "tau"):
        channel = getattr(sensors, name)
        if channel is not None and channel.delay > K:
            raise SensorError(
                f"sensors.{name}: a delay of {channel.delay} samples is longer than the run "
                f"({K} control periods), so the controller would only ever see the first "
                f"measurement; use a delay below {K} samples (delays count control periods)."
            )


def _continuous_sensors(sensors: Sensors | None, controller: Controller) -> bool:
    """Whether continuous mode measures tau; refuse sensors that are not ideal."""
    if sensors is None:
        return bool(controller.needs_torque)
    channels = [sensors.q, sensors.q_dot] + ([sensors.tau] if sensors.tau is not None else [])
    if not all(channel.is_ideal for channel in channels):
        raise SimulationError(
            "continuous mode uses exact measurements: pass sensors=None (or ideal sensors); "
            "use mode='digital' to simulate noise, bias, quantisation or delay."
        )
    if controller.needs_torque and not sensors.has_torque_sensor:
        raise SensorError(
            f"{controller.name} reads the joint torque (needs_torque), but the sensors have no "
            "torque channel."
        )
    return sensors.has_torque_sensor


def _initial_state(
    initial_state: Mapping[str, Any] | np.ndarray | None, trajectory: Trajectory, n: int
) -> np.ndarray:
    q_d, q_d_dot = trajectory.evaluate(0.0, 1)
    parts = {"q": np.array(q_d, dtype=float), "q_dot": np.array(q_d_dot), "tau": np.zeros(n)}
    if initial_state is None:
        pass
    elif isinstance(initial_state, Mapping):
        unknown = sorted(set(initial_state) - set(parts))
        if unknown:
            raise SimulationError(
                f"initial_state has unknown keys {unknown}; valid keys are 'q', 'q_dot', 'tau'."
            )
        for key, value in initial_state.items():
            arr = np.asarray(value, dtype=float)
            if arr.shape != (n,):
                raise ShapeError(f"initial_state['{key}'] has shape {arr.shape}; expected ({n},).")
            parts[key] = arr.copy()
    else:
        arr = np.asarray(initial_state, dtype=float)
        if arr.shape != (3 * n,):
            raise ShapeError(
                f"initial_state has shape {arr.shape}; expected a mapping with keys 'q', "
                f"'q_dot', 'tau' or the plant state [q, q_dot, tau] of shape ({3 * n},)."
            )
        parts = {"q": arr[:n], "q_dot": arr[n : 2 * n], "tau": arr[2 * n :]}
    x0 = np.concatenate((parts["q"], parts["q_dot"], parts["tau"]))
    if not np.all(np.isfinite(x0)):
        raise ShapeError(f"initial_state has non-finite entries: {x0}.")
    return x0


def _settings(
    arm: Arm,
    actuator: Actuator,
    controller: Controller,
    trajectory: Trajectory,
    plant: PlantProtocol,
    sensors: Sensors | None,
    **timing: Any,
) -> dict[str, Any]:
    T = timing["T"]
    ivp = timing["ivp_options"]
    # The default rates the gain rule lowered for the period (BacksteppingGains.lowered).
    lowered = getattr(getattr(controller, "gains", None), "lowered", ())
    extra = {} if not lowered else {"gains_lowered": [list(entry) for entry in lowered]}
    return {
        "robot": arm.name,
        "urdf": None if arm.urdf_path is None else str(Path(arm.urdf_path).resolve()),
        "locked_joints": dict(arm.locked_joints),
        "n": arm.n,
        "joint_units": list(arm.joint_units),
        "controller": controller.name,
        "controller_repr": repr(controller),
        "actuator": repr(actuator),
        "trajectory": repr(trajectory),
        "sensors": None if sensors is None else repr(sensors),
        "plant": plant.describe(),
        "duration": float(timing["duration"]),
        "control_period": T,
        "rate": 1.0 / T,
        "substeps": timing["substeps"],
        "integrator": timing["integrator"],
        "ivp_options": None if ivp is None else {str(k): repr(v) for k, v in ivp.items()},
        "seed": timing["seed"],
        "mode": timing["mode"],
        "max_state": float(timing["max_state"]),
        **extra,
    }
