"""Reference trajectories q_d(t) with their time derivatives.

The controllers need q_d, q_d_dot, q_d_ddot and, to compute tau_d_dot exactly
(docs/theory.md, section 5), the third derivative q_d_dddot. Every shipped trajectory provides
all four analytically; :class:`FunctionTrajectory` wraps user callables and provides as many as
it is given, so a controller that needs a missing derivative refuses it with a clear error.

All trajectories share :meth:`Trajectory.evaluate` (one time, cheap enough for every control
step) and :meth:`Trajectory.sample` (a time grid, time-major (N, n) arrays).
"""

from __future__ import annotations

import abc
import bisect
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import make_interp_spline

from ..exceptions import ShapeError, TrajectoryError

__all__ = [
    "FunctionTrajectory",
    "Hold",
    "PaperTrajectory",
    "Sinusoids",
    "SplineTrajectory",
    "Trajectory",
    "random_spline",
    "within_limits",
]

FloatArray = NDArray[np.floating[Any]]

MAX_ORDER = 3
"""Highest derivative any trajectory provides: the jerk q_d_dddot."""

_DERIVATIVE_NAMES = (
    "position q_d",
    "velocity q_d_dot",
    "acceleration q_d_ddot",
    "third derivative q_d_dddot (jerk)",
)
_FULL_ORDER_CLASSES = (
    "PaperTrajectory, Sinusoids, Hold, SplineTrajectory, or FunctionTrajectory given jerk=..."
)


class Trajectory(abc.ABC):
    """A reference q_d(t) for n joints with its first ``order`` time derivatives.

    Subclasses implement :meth:`_evaluate` (and may override :meth:`_sample` with a vectorised
    version).

    Args:
        n: number of joints.
        order: highest time derivative provided (0 to 3).

    """

    def __init__(self, n: int, order: int = MAX_ORDER) -> None:
        if n < 1:
            raise ShapeError(f"a trajectory needs at least one joint, got n = {n}")
        self._n = int(n)
        self._order = int(order)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self._n

    @property
    def order(self) -> int:
        """Highest time derivative provided (3: up to the jerk q_d_dddot)."""
        return self._order

    @property
    def duration(self) -> float:
        """End of the motion [s]: q_d is constant for t >= duration; inf if it never rests."""
        return math.inf

    def evaluate(self, t: float, order: int = MAX_ORDER) -> tuple[FloatArray, ...]:
        """Evaluate the reference and its derivatives at one time.

        Args:
            t: time [s].
            order: highest derivative wanted (0 to :attr:`order`).

        Returns:
            (q_d, q_d_dot, q_d_ddot, q_d_dddot)[: order + 1], each (n,) [rad, rad/s, rad/s^2,
            rad/s^3].

        Raises:
            TrajectoryError: order is above :attr:`order` (the derivative is missing).

        """
        if order > self._order or order < 0:
            self._refuse(order)
        return self._evaluate(float(t), order)

    def sample(self, t: ArrayLike, order: int = MAX_ORDER) -> tuple[FloatArray, ...]:
        """Evaluate the reference and its derivatives on a time grid.

        Args:
            t: times (N,) [s].
            order: highest derivative wanted (0 to :attr:`order`).

        Returns:
            (q_d, q_d_dot, q_d_ddot, q_d_dddot)[: order + 1], each (N, n).

        Raises:
            TrajectoryError: order is above :attr:`order`.
            ShapeError: t is not one-dimensional.

        """
        if order > self._order or order < 0:
            self._refuse(order)
        times = np.asarray(t, dtype=float)
        if times.ndim != 1:
            raise ShapeError(f"t has shape {times.shape}, expected (N,)")
        return self._sample(times, order)

    def check_limits(
        self,
        lower: ArrayLike,
        upper: ArrayLike,
        *,
        t_end: float | None = None,
        t_start: float = 0.0,
        samples: int = 2000,
    ) -> None:
        """Check that q_d stays in [lower, upper] on a uniform grid of ``samples`` times.

        Args:
            lower: lower joint limits, scalar or (n,) [rad]; -inf for none.
            upper: upper joint limits, scalar or (n,) [rad]; inf for none.
            t_end: end of the check [s]; default :attr:`duration` when finite.
            t_start: start of the check [s].
            samples: number of grid points.

        Raises:
            TrajectoryError: q_d leaves the limits (naming the joint, time and value), or no
                finite t_end is known.

        """
        violation = self._limit_violation(lower, upper, t_end, t_start, samples)
        if violation is not None:
            raise TrajectoryError(violation)

    def _limit_violation(
        self, lower: ArrayLike, upper: ArrayLike, t_end: float | None, t_start: float, samples: int
    ) -> str | None:
        """Describe the first sample outside [lower, upper], or return None."""
        low = _per_joint(lower, self._n, "lower")
        high = _per_joint(upper, self._n, "upper")
        if t_end is None:
            t_end = self.duration
        if not math.isfinite(t_end):
            raise TrajectoryError(
                f"{type(self).__name__} never comes to rest: pass a finite t_end to check limits"
            )
        times = np.linspace(t_start, t_end, samples)
        (q_d,) = self.sample(times, order=0)
        outside = (q_d < low) | (q_d > high)
        if not np.any(outside):
            return None
        k, joint = np.argwhere(outside)[0]
        value = q_d[k, joint]
        bound = f"lower {low[joint]:.6g}" if value < low[joint] else f"upper {high[joint]:.6g}"
        return (
            f"joint index {joint} leaves [{low[joint]:.6g}, {high[joint]:.6g}] at "
            f"t = {times[k]:.6g} s: q_d = {value:.6g} is beyond the {bound}"
        )

    @abc.abstractmethod
    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        """Return the first order + 1 derivatives at t; order is already checked."""

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        rows = [self._evaluate(float(time), order) for time in t]
        if not rows:
            return tuple(np.empty((0, self._n)) for _ in range(order + 1))
        return tuple(np.array(column) for column in zip(*rows, strict=True))

    def _refuse(self, order: int) -> None:
        if not 0 <= order <= MAX_ORDER:
            raise TrajectoryError(f"order must be between 0 and {MAX_ORDER}, got {order}")
        raise TrajectoryError(
            f"{type(self).__name__} provides derivatives up to order {self._order} "
            f"({_DERIVATIVE_NAMES[self._order]}); the {_DERIVATIVE_NAMES[order]} (order {order}) "
            f"is missing. Trajectories that provide it: {_FULL_ORDER_CLASSES}."
        )


def _per_joint(value: ArrayLike, n: int, argument: str) -> FloatArray:
    array = np.array(value, dtype=float)
    if array.ndim == 0:
        return np.full(n, float(array))
    if array.shape != (n,):
        raise ShapeError(f"{argument} has shape {array.shape}, expected () or ({n},)")
    return array


def _frozen(value: ArrayLike) -> FloatArray:
    array = np.array(value, dtype=float)
    array.setflags(write=False)
    return array


def _finite(value: ArrayLike, argument: str) -> FloatArray:
    try:
        array = _frozen(value)
    except (TypeError, ValueError):
        raise ShapeError(f"{argument} is not a rectangular array of numbers: {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise TrajectoryError(f"{argument} has non-finite entries: {array}")
    return array


class PaperTrajectory(Trajectory):
    """The paper's reference, eq. (51), for its 2-joint arm.

        q_d(t) = [1 + 0.1 sin(t) sin(2 pi t), 0.5 + 0.1 cos(t) cos(2 pi t)]  [rad]

    Derivatives are exact (product rule on the two sinusoids).
    """

    def __init__(self) -> None:
        super().__init__(2)

    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        rows = _paper_terms(t, math.sin, math.cos, order)
        return tuple(np.array(row) for row in rows)

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        rows = _paper_terms(t, np.sin, np.cos, order)
        return tuple(np.stack(row, axis=-1) for row in rows)

    def __repr__(self) -> str:
        return "PaperTrajectory()"


_W = 2.0 * math.pi
_W_SQ = _W * _W


def _paper_terms(t: Any, sin: Callable[[Any], Any], cos: Callable[[Any], Any], order: int) -> list:
    """Compute derivatives 0..order of (51), for a float t (math) or an array t (numpy).

    Each entry is 0.1 a(t) b(t) plus a constant; the k-th derivative of a b follows the Leibniz
    rule with a = sin t, b = sin(2 pi t) for joint 1 and a = cos t, b = cos(2 pi t) for joint 2.
    """
    st, ct, sw, cw = sin(t), cos(t), sin(_W * t), cos(_W * t)
    rows = [(1.0 + 0.1 * st * sw, 0.5 + 0.1 * ct * cw)]
    if order >= 1:
        rows.append((0.1 * (ct * sw + _W * st * cw), -0.1 * (st * cw + _W * ct * sw)))
    if order >= 2:
        rows.append(
            (
                0.1 * (2.0 * _W * ct * cw - (1.0 + _W_SQ) * st * sw),
                0.1 * (2.0 * _W * st * sw - (1.0 + _W_SQ) * ct * cw),
            )
        )
    if order >= 3:
        p, r = 1.0 + 3.0 * _W_SQ, _W * (3.0 + _W_SQ)
        rows.append((-0.1 * (p * ct * sw + r * st * cw), 0.1 * (p * st * cw + r * ct * sw)))
    return rows


class Sinusoids(Trajectory):
    """Sums of sinusoids per joint.

        q_d,i(t) = offset_i + sum_k amplitude_ik sin(2 pi frequency_ik t + phase_ik)

    Args:
        offset: mean position, scalar or (n,) [rad].
        amplitude: amplitudes, scalar, (n,) or (n, K) [rad].
        frequency: frequencies, scalar, (n,) or (n, K) [Hz].
        phase: phases, scalar, (n,) or (n, K) [rad].

    n is the common first dimension of the arguments that are arrays, K the common second one;
    size-one dimensions broadcast.

    Raises:
        ShapeError: the arguments do not broadcast to a common (n, K).
        TrajectoryError: an entry is not finite.

    """

    def __init__(
        self,
        offset: ArrayLike,
        amplitude: ArrayLike,
        frequency: ArrayLike,
        phase: ArrayLike = 0.0,
    ) -> None:
        arguments = {"amplitude": amplitude, "frequency": frequency, "phase": phase}
        arrays = {}
        for key, value in arguments.items():
            array = _finite(value, key)
            if array.ndim > 2:
                raise ShapeError(f"{key} has shape {array.shape}, expected (), (n,) or (n, K)")
            arrays[key] = array.reshape(array.shape + (1,) * (2 - array.ndim))
        offset_array = _finite(offset, "offset")
        if offset_array.ndim > 1:
            raise ShapeError(f"offset has shape {offset_array.shape}, expected () or (n,)")
        shapes = [offset_array.reshape(-1, 1).shape] + [a.shape for a in arrays.values()]
        try:
            n, K = np.broadcast_shapes(*shapes)
        except ValueError:
            raise ShapeError(
                "offset (n,), amplitude, frequency and phase ((n,) or (n, K)) do not broadcast: "
                f"offset {offset_array.shape}, "
                + ", ".join(f"{key} {np.shape(arguments[key])}" for key in arguments)
            ) from None
        super().__init__(n)
        self._offset = _frozen(np.broadcast_to(offset_array.reshape(-1), (n,)))
        amp = np.broadcast_to(arrays["amplitude"], (n, K))
        self._omega = _frozen(np.broadcast_to(2.0 * math.pi * arrays["frequency"], (n, K)))
        self._phase = _frozen(np.broadcast_to(arrays["phase"], (n, K)))
        # All four derivatives at once: values = M @ [sin(angle); cos(angle)] with the
        # derivative j of A sin(w t + phi) being A w^j times sin, cos, -sin, -cos for j = 0..3.
        NK = n * K
        rows = np.arange(n).repeat(K)
        columns = np.arange(NK)
        M = np.zeros((MAX_ORDER + 1, n, 2 * NK))
        for j, (sign, shift) in enumerate(((1.0, 0), (1.0, NK), (-1.0, 0), (-1.0, NK))):
            M[j, rows, columns + shift] = sign * (amp * self._omega**j).ravel()
        self._M = _frozen(M.reshape((MAX_ORDER + 1) * n, 2 * NK))
        self._omega_flat = _frozen(self._omega.ravel())
        self._phase_flat = _frozen(self._phase.ravel())

    @property
    def duration(self) -> float:
        """Always inf: sinusoids never rest."""
        return math.inf

    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        angle = self._omega_flat * t + self._phase_flat
        values = (self._M @ np.concatenate((np.sin(angle), np.cos(angle)))).reshape(-1, self._n)
        values[0] += self._offset
        return tuple(values[: order + 1])

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        angle = t[:, None] * self._omega_flat + self._phase_flat  # (N, n K)
        waves = np.concatenate((np.sin(angle), np.cos(angle)), axis=1)
        values = (waves @ self._M.T).reshape(t.shape[0], -1, self._n)  # (N, 4, n)
        values[:, 0] += self._offset
        return tuple(values[:, j] for j in range(order + 1))

    def __repr__(self) -> str:
        return f"Sinusoids(n={self._n}, components={self._omega.shape[1]})"


class Hold(Trajectory):
    """A constant pose: q_d(t) = q, all derivatives zero.

    Args:
        q: the pose (n,) [rad].

    """

    def __init__(self, q: ArrayLike) -> None:
        pose = _finite(q, "q")
        if pose.ndim != 1:
            raise ShapeError(f"q has shape {pose.shape}, expected (n,)")
        super().__init__(pose.shape[0])
        self._q = pose

    @property
    def duration(self) -> float:
        """Always 0: the pose is at rest from the start."""
        return 0.0

    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        return (self._q.copy(),) + tuple(np.zeros(self._n) for _ in range(order))

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        shape = (t.shape[0], self._n)
        return (np.broadcast_to(self._q, shape).copy(),) + tuple(
            np.zeros(shape) for _ in range(order)
        )

    def __repr__(self) -> str:
        return f"Hold(q={self._q.tolist()})"


_BOUNDARIES = {"zero": 5, "rest": 7}
"""Spline degree per boundary type: conditions on derivatives 1..(degree - 1) / 2 at each end."""


class SplineTrajectory(Trajectory):
    """A smooth spline through waypoints, held at its end points outside [times[0], times[-1]].

    Boundary types:

    - ``"zero"``: quintic B-spline (C4 inside) with zero velocity and acceleration at both ends.
      Joining the holds, the jerk jumps at times[0] and times[-1].
    - ``"rest"``: degree-7 B-spline (C6 inside) with zero velocity, acceleration and jerk at both
      ends, so that q_d_dddot is continuous for all t, holds included (which the exact tau_d_dot
      of the controllers uses); it overshoots a little more between waypoints.

    The spline is stored as piecewise polynomials, so :meth:`evaluate` is one bisection and one
    small matrix product.

    Args:
        times: waypoint times (K,) [s], strictly increasing, K >= 2.
        waypoints: positions (K, n) [rad].
        boundary: ``"zero"`` or ``"rest"``.

    Raises:
        TrajectoryError: times not strictly increasing, fewer than two waypoints, non-finite
            entries, or an unknown boundary.
        ShapeError: times and waypoints disagree.

    """

    def __init__(self, times: ArrayLike, waypoints: ArrayLike, *, boundary: str = "zero") -> None:
        t = _finite(times, "times")
        y = _finite(waypoints, "waypoints")
        if t.ndim != 1:
            raise ShapeError(f"times has shape {t.shape}, expected (K,)")
        if y.ndim != 2 or y.shape[0] != t.shape[0]:
            raise ShapeError(f"waypoints has shape {y.shape}, expected (K, n) = ({t.shape[0]}, n)")
        if t.shape[0] < 2:
            raise TrajectoryError(f"a spline needs at least 2 waypoints, got {t.shape[0]}")
        steps = np.diff(t)
        if not np.all(steps > 0.0):
            k = int(np.argmax(steps <= 0.0))
            raise TrajectoryError(
                f"times must be strictly increasing, but times[{k}] = {t[k]} and "
                f"times[{k + 1}] = {t[k + 1]}"
            )
        if boundary not in _BOUNDARIES:
            raise TrajectoryError(
                f"unknown boundary {boundary!r}: choose one of {sorted(_BOUNDARIES)}"
            )
        super().__init__(y.shape[1])
        degree = _BOUNDARIES[boundary]
        zeros = np.zeros(self._n)
        ends = [(j, zeros) for j in range(1, (degree - 1) // 2 + 1)]
        unusable = TrajectoryError(
            f"no spline of degree {degree} through these waypoints has finite derivatives up "
            f"to order {MAX_ORDER}: the times span {t[0]:g} to {t[-1]:g} s with steps from "
            f"{steps.min():g} to {steps.max():g} s and the waypoints reach "
            f"{np.abs(y).max():g}; space the times more evenly (steps within a factor of about "
            "1e6) and keep the waypoints and the times of a sensible size"
        )
        try:
            with np.errstate(all="ignore"):
                spline = make_interp_spline(t, y, k=degree, bc_type=(ends, ends))
        except (ValueError, np.linalg.LinAlgError):
            raise unusable from None
        self._times = t
        self._waypoints = y
        self._boundary = boundary
        self._degree = degree
        self._breaks = np.unique(spline.t[(spline.t >= t[0]) & (spline.t <= t[-1])])
        self._break_list = self._breaks.tolist()
        # Taylor coefficients of each piece at its left break: c[i, j] = y^(j)(x_i) / j!.
        with np.errstate(all="ignore"):
            taylor = np.stack(
                [spline(self._breaks[:-1], nu=j) / math.factorial(j) for j in range(degree + 1)],
                axis=1,
            )  # (pieces, degree + 1, n)
        # Coefficients of derivative m in powers of (t - x_i): sum_p c[p + m] (p + m)!/p! dt^p.
        coefficients = np.zeros((taylor.shape[0], MAX_ORDER + 1, degree + 1, self._n))
        for m in range(MAX_ORDER + 1):
            for p in range(degree + 1 - m):
                factor = math.factorial(p + m) / math.factorial(p)
                with np.errstate(all="ignore"):
                    coefficients[:, m, p] = factor * taylor[:, p + m]
        if not np.all(np.isfinite(coefficients)):
            raise unusable
        coefficients.setflags(write=False)
        self._coefficients = coefficients
        self._powers = np.arange(degree + 1)
        self._start = (y[0].copy(),) + (zeros,) * MAX_ORDER
        self._end = (y[-1].copy(),) + (zeros,) * MAX_ORDER

    @property
    def times(self) -> FloatArray:
        """Waypoint times (K,) [s]."""
        return self._times.copy()

    @property
    def waypoints(self) -> FloatArray:
        """Waypoints (K, n) [rad]."""
        return self._waypoints.copy()

    @property
    def boundary(self) -> str:
        """Boundary type, ``"zero"`` or ``"rest"``."""
        return self._boundary

    @property
    def duration(self) -> float:
        """End time ``times[-1]`` [s], after which q_d holds the last waypoint."""
        return float(self._times[-1])

    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        if t <= self._break_list[0]:
            return tuple(v.copy() for v in self._start[: order + 1])
        if t >= self._break_list[-1]:
            return tuple(v.copy() for v in self._end[: order + 1])
        piece = bisect.bisect_right(self._break_list, t) - 1
        dt = t - self._break_list[piece]
        values = (dt**self._powers) @ self._coefficients[piece, : order + 1]  # (order + 1, n)
        return tuple(values)

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        clamped = np.clip(t, self._breaks[0], self._breaks[-1])
        piece = np.clip(np.searchsorted(self._breaks, clamped, side="right") - 1, 0, None)
        piece = np.minimum(piece, self._coefficients.shape[0] - 1)
        dt = clamped - self._breaks[piece]
        powers = dt[:, None] ** self._powers  # (N, degree + 1)
        values = np.einsum("np,nmpj->mnj", powers, self._coefficients[piece, : order + 1])
        before, after = t <= self._breaks[0], t >= self._breaks[-1]
        values[0, before] = self._waypoints[0]  # held outside: exact end points, zero derivatives
        values[0, after] = self._waypoints[-1]
        values[1:, before | after] = 0.0
        return tuple(values)

    def position_range(self) -> tuple[FloatArray, FloatArray]:
        """Exact extremes of q_d over all t, from the roots of q_d_dot on each piece.

        Returns:
            (minimum (n,), maximum (n,)) [rad].

        """
        low = np.minimum(self._waypoints[0], self._waypoints[-1]).copy()
        high = np.maximum(self._waypoints[0], self._waypoints[-1]).copy()
        lengths = np.diff(self._breaks)
        for piece, length in enumerate(lengths):
            for joint in range(self._n):
                position = self._coefficients[piece, 0, :, joint]
                velocity = self._coefficients[piece, 1, :, joint]
                roots = np.roots(velocity[::-1]) if np.any(velocity) else np.empty(0)
                real = roots[np.abs(roots.imag) <= 1e-9 * max(1.0, length)].real
                candidates = np.concatenate([[0.0, length], real[(real > 0) & (real < length)]])
                values = np.polynomial.polynomial.polyval(candidates, position)
                low[joint] = min(low[joint], values.min())
                high[joint] = max(high[joint], values.max())
        return low, high

    def __repr__(self) -> str:
        return (
            f"SplineTrajectory(n={self._n}, waypoints={self._times.shape[0]}, "
            f"t=[{self._times[0]:.6g}, {self._times[-1]:.6g}] s, boundary={self._boundary!r})"
        )


class FunctionTrajectory(Trajectory):
    """A trajectory from user callables, each ``f(t) -> (n,)``.

    :attr:`order` is the number of derivatives given: a trajectory built without ``jerk`` has
    order 2, and a controller needing q_d_dddot refuses it with a :class:`TrajectoryError`.

    Args:
        n: number of joints.
        position: q_d(t) [rad].
        velocity: q_d_dot(t) [rad/s], or ``None``.
        acceleration: q_d_ddot(t) [rad/s^2], or ``None`` (requires velocity).
        jerk: q_d_dddot(t) [rad/s^3], or ``None`` (requires acceleration).
        duration: end of the motion [s], inf if it never rests.

    Raises:
        TrajectoryError: a derivative is given without the lower ones.
        ShapeError: a callable returns the wrong shape (checked at t = 0 and at every call).

    """

    def __init__(
        self,
        n: int,
        position: Callable[[float], ArrayLike],
        velocity: Callable[[float], ArrayLike] | None = None,
        acceleration: Callable[[float], ArrayLike] | None = None,
        jerk: Callable[[float], ArrayLike] | None = None,
        *,
        duration: float = math.inf,
    ) -> None:
        given: Sequence[Callable[[float], ArrayLike] | None] = (
            position,
            velocity,
            acceleration,
            jerk,
        )
        for k, function in enumerate(given):
            if function is not None and not callable(function):
                raise TrajectoryError(
                    f"the {_DERIVATIVE_NAMES[k]} must be a callable f(t) -> (n,), got {function!r}"
                )
        if position is None:
            raise TrajectoryError("a FunctionTrajectory needs at least the position q_d(t)")
        functions = []
        for k, function in enumerate(given):
            if function is None:
                missing = [i for i in range(k + 1, len(given)) if given[i] is not None]
                if missing:
                    raise TrajectoryError(
                        f"the {_DERIVATIVE_NAMES[missing[0]]} is given but the "
                        f"{_DERIVATIVE_NAMES[k]} is not: give every lower derivative"
                    )
                break
            functions.append(function)
        super().__init__(n, order=len(functions) - 1)
        self._functions = tuple(functions)
        self._duration = float(duration)
        self._evaluate(0.0, self._order)

    @property
    def duration(self) -> float:
        """End of the motion [s], as given."""
        return self._duration

    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        out = []
        for k in range(order + 1):
            value = np.asarray(self._functions[k](t), dtype=float)
            if value.shape != (self._n,):
                raise ShapeError(
                    f"the {_DERIVATIVE_NAMES[k]} callable returned shape {value.shape} at "
                    f"t = {t}, expected ({self._n},)"
                )
            out.append(value)
        return tuple(out)

    def __repr__(self) -> str:
        return f"FunctionTrajectory(n={self._n}, order={self._order})"


def within_limits(
    trajectory: Trajectory,
    lower: ArrayLike,
    upper: ArrayLike,
    *,
    t_end: float | None = None,
    samples: int = 2000,
) -> bool:
    """Whether q_d stays in [lower, upper] on a grid (see :meth:`Trajectory.check_limits`).

    Args:
        trajectory: the reference.
        lower: lower joint limits, scalar or (n,) [rad].
        upper: upper joint limits, scalar or (n,) [rad].
        t_end: end of the check [s]; default the trajectory's finite duration.
        samples: number of grid points on [0, t_end].

    Returns:
        True if every sample is inside the limits.

    """
    return trajectory._limit_violation(lower, upper, t_end, 0.0, samples) is None


MAX_WAYPOINTS = 10_000  # of a random spline


def random_spline(
    n: int,
    lower: ArrayLike,
    upper: ArrayLike,
    *,
    duration: float,
    n_waypoints: int,
    rng: np.random.Generator | int | None,
    margin: float = 0.1,
    boundary: str = "zero",
    max_tries: int = 100,
) -> SplineTrajectory:
    """Draw a random smooth trajectory that stays inside the joint limits.

    Waypoints at evenly spaced times on [0, duration] are drawn uniformly inside the limits
    shrunk by ``margin`` of their range at each side; a draw whose spline (checked exactly with
    :meth:`SplineTrajectory.position_range`) overshoots the limits is drawn again. An infinite
    limit is replaced by -pi or pi, or by a 2 pi span from the other limit when that is finite.

    Args:
        n: number of joints.
        lower: lower joint limits, scalar or (n,) [rad].
        upper: upper joint limits, scalar or (n,) [rad].
        duration: time of the last waypoint [s].
        n_waypoints: number of waypoints, 2 to 10 000.
        rng: a numpy Generator or a seed for ``numpy.random.default_rng``.
        margin: fraction of each joint's range kept free at each side, in [0, 0.5).
        boundary: spline boundary type (see :class:`SplineTrajectory`).
        max_tries: draws before giving up.

    Returns:
        A :class:`SplineTrajectory` inside [lower, upper] for all t.

    Raises:
        TrajectoryError: bad limits, margin, duration or count, or no draw fits the limits.

    """
    low = _per_joint(lower, n, "lower")
    high = _per_joint(upper, n, "upper")
    both_infinite = np.isinf(low) & np.isinf(high)
    low, high = (
        np.where(both_infinite, -math.pi, np.where(np.isinf(low), high - 2 * math.pi, low)),
        np.where(both_infinite, math.pi, np.where(np.isinf(high), low + 2 * math.pi, high)),
    )
    if np.any(np.isnan(low) | np.isnan(high)) or not np.all(low < high):
        raise TrajectoryError(f"limits must satisfy lower < upper, got {low} and {high}")
    if not 0.0 <= margin < 0.5:
        raise TrajectoryError(f"margin must be in [0, 0.5), got {margin}")
    if not (math.isfinite(duration) and duration > 0.0):
        raise TrajectoryError(f"duration must be positive and finite, got {duration}")
    if not 2 <= n_waypoints <= MAX_WAYPOINTS:
        raise TrajectoryError(
            f"n_waypoints must be an integer from 2 to {MAX_WAYPOINTS}, got {n_waypoints}"
        )
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    span = high - low
    inner_low, inner_high = low + margin * span, high - margin * span
    times = np.linspace(0.0, duration, n_waypoints)
    for _ in range(max_tries):
        waypoints = generator.uniform(inner_low, inner_high, size=(n_waypoints, n))
        spline = SplineTrajectory(times, waypoints, boundary=boundary)
        q_min, q_max = spline.position_range()
        if np.all(q_min >= low) and np.all(q_max <= high):
            return spline
    raise TrajectoryError(
        f"no random spline within the limits in {max_tries} draws: increase margin "
        f"(now {margin}), duration or reduce n_waypoints"
    )
