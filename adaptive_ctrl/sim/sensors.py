"""Measurement models: what the controller reads of the true q, q_dot and tau.

Each measured signal passes through one :class:`Channel`. For a true signal x_k (the k-th call
of :meth:`Sensors.measure`, at time t_k), the reading is

    y_k = Q( x_(k - d) + b + b_s [t_k >= t_s] + sigma w_k ),    w_k ~ N(0, I) i.i.d.,

with d the delay in samples (x_(k - d) is the oldest stored value while fewer than d earlier
calls exist), b a constant bias, b_s a bias step from time t_s (the paper's torque-sensor fault),
sigma the noise standard deviation and Q the rounding to a multiple of the resolution. The
noise comes from one seeded ``numpy.random.default_rng``, so runs with the same seed are
identical.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..control.base import Measurement
from ..exceptions import SensorError

__all__ = ["Channel", "Sensors"]

FloatArray = NDArray[np.floating[Any]]


MAX_DELAY = 2**31 - 1  # samples; a run is refused anyway if the delay outlasts it


def _setting(value: Any, field: str, *, allow_none: bool = False) -> FloatArray | None:
    """Convert one Channel field to a frozen float array (scalar or (n,)), checking it."""
    if value is None and allow_none:
        return None
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise SensorError(f"Channel.{field} must be a number or an array, got {value!r}") from None
    if array.ndim > 1:
        raise SensorError(f"Channel.{field} has shape {array.shape}, expected a scalar or (n,)")
    if np.any(np.isnan(array)):
        raise SensorError(f"Channel.{field} has NaN entries: {array}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Channel:
    """The settings of one measured signal (see the module docstring for the model).

    Array settings are scalars (the same for every joint) or (n,) arrays, checked against n when
    the sensors learn it.

    Attributes:
        noise_std: standard deviation sigma of the zero-mean Gaussian noise [signal unit].
        bias: constant bias b [signal unit].
        bias_step: bias b_s added from ``bias_time`` on [signal unit].
        bias_time: time t_s of the bias step [s]; inf for none.
        resolution: quantisation step [signal unit] (e.g. 2 pi / counts), ``None`` for none.
        delay: delay d [samples], a non-negative integer.

    Raises:
        SensorError: a negative or non-finite std, a non-positive resolution, a negative or
            non-integer delay, a NaN, or an array of more than one dimension.

    """

    noise_std: float | ArrayLike = 0.0
    bias: float | ArrayLike = 0.0
    bias_step: float | ArrayLike = 0.0
    bias_time: float = math.inf
    resolution: float | ArrayLike | None = None
    delay: int = 0

    def __post_init__(self) -> None:
        std = _setting(self.noise_std, "noise_std")
        bias = _setting(self.bias, "bias")
        step = _setting(self.bias_step, "bias_step")
        resolution = _setting(self.resolution, "resolution", allow_none=True)
        assert std is not None and bias is not None and step is not None
        if not (np.all(np.isfinite(std)) and np.all(std >= 0.0)):
            raise SensorError(f"Channel.noise_std must be non-negative and finite, got {std}")
        for field, array in (("bias", bias), ("bias_step", step)):
            if not np.all(np.isfinite(array)):
                raise SensorError(f"Channel.{field} must be finite, got {array}")
        if resolution is not None and not (
            np.all(np.isfinite(resolution)) and np.all(resolution > 0.0)
        ):
            raise SensorError(f"Channel.resolution must be positive and finite, got {resolution}")
        try:
            bias_time = float(self.bias_time)
        except (TypeError, ValueError):
            raise SensorError(
                f"Channel.bias_time must be a time [s], got {self.bias_time!r}"
            ) from None
        if math.isnan(bias_time):
            raise SensorError("Channel.bias_time is NaN; use inf for no bias step")
        if isinstance(self.delay, bool) or not isinstance(self.delay, int | np.integer):
            raise SensorError(
                f"Channel.delay must be an integer number of samples, got {self.delay!r}"
            )
        if self.delay < 0:
            raise SensorError(f"Channel.delay must be non-negative, got {self.delay}")
        if self.delay > MAX_DELAY:
            raise SensorError(
                f"Channel.delay is {self.delay} samples, more than {MAX_DELAY}: give the delay "
                "in samples of the control period (e.g. 2 for 2 ms at 1 kHz)"
            )
        object.__setattr__(self, "noise_std", std)
        object.__setattr__(self, "bias", bias)
        object.__setattr__(self, "bias_step", step)
        object.__setattr__(self, "bias_time", bias_time)
        object.__setattr__(self, "resolution", resolution)
        object.__setattr__(self, "delay", int(self.delay))

    @classmethod
    def from_variance(cls, variance: float | ArrayLike, **settings: Any) -> Channel:
        """Build a channel from the noise variance sigma^2 [signal unit^2] instead of sigma.

        Args:
            variance: noise variance, non-negative.
            **settings: the other :class:`Channel` fields.

        Raises:
            SensorError: the variance is negative.

        """
        array = _setting(variance, "variance")
        assert array is not None
        if not (np.all(np.isfinite(array)) and np.all(array >= 0.0)):
            raise SensorError(f"variance must be non-negative and finite, got {array}")
        return cls(noise_std=np.sqrt(array), **settings)

    @property
    def is_ideal(self) -> bool:
        """Whether the channel passes the true signal through unchanged."""
        return bool(
            not np.any(self.noise_std)
            and not np.any(self.bias)
            and (not np.any(self.bias_step) or self.bias_time == math.inf)
            and self.resolution is None
            and self.delay == 0
        )


class _ChannelState:
    """A channel's settings broadcast to n joints, and its buffer of past true values."""

    __slots__ = (
        "signal",
        "shape",
        "ideal",
        "std",
        "noisy",
        "bias",
        "biased",
        "step",
        "step_time",
        "resolution",
        "delay",
        "buffer",
    )

    def __init__(self, channel: Channel, n: int, signal: str) -> None:
        def per_joint(value: Any, field: str) -> FloatArray:
            array = np.asarray(value, dtype=float)
            if array.ndim == 1 and array.shape != (n,):
                raise SensorError(
                    f"Sensors.{signal}.{field} has shape {array.shape}, but the arm has n = {n} "
                    f"joints: expected a scalar or shape ({n},)"
                )
            return np.broadcast_to(array, (n,))

        self.signal = signal
        self.shape = (n,)
        self.ideal = channel.is_ideal
        self.std = per_joint(channel.noise_std, "noise_std")
        self.noisy = bool(np.any(self.std))
        self.bias = per_joint(channel.bias, "bias")
        self.biased = bool(np.any(self.bias))
        self.step = per_joint(channel.bias_step, "bias_step")
        self.step_time = float(channel.bias_time) if np.any(self.step) else math.inf
        self.resolution = (
            None if channel.resolution is None else per_joint(channel.resolution, "resolution")
        )
        self.delay = int(channel.delay)
        self.buffer: deque[FloatArray] = deque(maxlen=self.delay + 1)

    def read(self, t: float, x: ArrayLike, rng: np.random.Generator) -> FloatArray:
        value = np.array(x, dtype=float)
        if value.shape != self.shape:
            raise SensorError(f"{self.signal} has shape {value.shape}, expected {self.shape}")
        if self.ideal:
            return value
        if self.delay:
            self.buffer.append(value)
            value = self.buffer[0].copy()  # the value d calls ago, or the oldest one
        if self.biased:
            value += self.bias
        if t >= self.step_time:
            value += self.step
        if self.noisy:
            value += self.std * rng.standard_normal(value.shape[0])
        if self.resolution is not None:
            value = np.round(value / self.resolution) * self.resolution
        return value


class Sensors:
    """The measurement model of q, q_dot and (optionally) tau, with seeded noise.

    Args:
        q: channel of the joint positions [rad].
        q_dot: channel of the joint velocities [rad/s].
        tau: channel of the joint torques [N m]; ``None`` when no torque sensor is fitted
            (then :attr:`Measurement.tau` is ``None``).
        seed: seed of ``numpy.random.default_rng``; ``None`` for fresh entropy (kept, so that
            :meth:`reset` still replays the same noise).
        n: number of joints, to check array settings now; otherwise learnt at the first
            :meth:`measure`.

    Raises:
        SensorError: a channel is not a :class:`Channel`, or its arrays do not match n.

    """

    def __init__(
        self,
        q: Channel | None = None,
        q_dot: Channel | None = None,
        tau: Channel | None = None,
        *,
        seed: int | None = 0,
        n: int | None = None,
    ) -> None:
        for signal, channel in (("q", q), ("q_dot", q_dot), ("tau", tau)):
            if channel is not None and not isinstance(channel, Channel):
                raise SensorError(f"Sensors.{signal} must be a Channel or None, got {channel!r}")
        self._q = Channel() if q is None else q
        self._q_dot = Channel() if q_dot is None else q_dot
        self._tau = tau
        self._seed_sequence = np.random.SeedSequence(seed)
        self._n: int | None = None
        self._states: tuple[_ChannelState, _ChannelState, _ChannelState | None] | None = None
        self._rng = np.random.default_rng(self._seed_sequence)
        if n is not None:
            self._bind(int(n))

    @classmethod
    def ideal(cls, with_torque: bool = False, *, n: int | None = None) -> Sensors:
        """Build exact sensors of q and q_dot, and of tau if ``with_torque``.

        Args:
            with_torque: whether a (perfect) torque sensor is fitted.
            n: number of joints, optional.

        """
        return cls(Channel(), Channel(), Channel() if with_torque else None, n=n)

    @classmethod
    def paper_torque_fault(cls, n: int = 2, seed: int | None = 0) -> Sensors:
        """Build the paper's sensors (Section V): exact q and q_dot, a noisy, faulty torque sensor.

        The torque noise has variance 0.05 (N m)^2 (the paper's "0.05 Nm",
        docs/theory.md, section 6), i.e. std sqrt(0.05) N m, and a 0.5 N m bias step from t = 3 s.

        Args:
            n: number of joints.
            seed: noise seed.

        """
        torque = Channel.from_variance(0.05, bias_step=0.5, bias_time=3.0)
        return cls(Channel(), Channel(), torque, seed=seed, n=n)

    @property
    def q(self) -> Channel:
        """Channel of the joint positions."""
        return self._q

    @property
    def q_dot(self) -> Channel:
        """Channel of the joint velocities."""
        return self._q_dot

    @property
    def tau(self) -> Channel | None:
        """Channel of the joint torques, ``None`` without a torque sensor."""
        return self._tau

    @property
    def has_torque_sensor(self) -> bool:
        """Whether a torque sensor is fitted."""
        return self._tau is not None

    @property
    def n(self) -> int | None:
        """Number of joints, ``None`` until known."""
        return self._n

    def reset(self, seed: int | None = None) -> None:
        """Restart the noise generator and empty the delay buffers.

        Args:
            seed: a new seed; ``None`` keeps the current one, so that the next run replays the
                previous one exactly.

        """
        if seed is not None:
            self._seed_sequence = np.random.SeedSequence(seed)
        self._rng = np.random.default_rng(self._seed_sequence)
        if self._states is not None:
            for state in self._states:
                if state is not None:
                    state.buffer.clear()

    def measure(
        self,
        t: float,
        q: ArrayLike,
        q_dot: ArrayLike,
        tau: ArrayLike | None = None,
    ) -> Measurement:
        """Read the sensors once (one control sample).

        Noise is drawn for q, then q_dot, then tau. Each call advances the delay buffers by one
        sample.

        Args:
            t: time [s].
            q: true joint positions (n,) [rad].
            q_dot: true joint velocities (n,) [rad/s].
            tau: true joint torques (n,) [N m]; needed only when a torque sensor is fitted.

        Returns:
            The :class:`Measurement` (new arrays; tau is ``None`` without a torque sensor).

        Raises:
            SensorError: a signal has a shape other than (n,), or tau is missing while a torque
                sensor is fitted.

        """
        states = self._states
        if states is None:
            shape = np.shape(q)
            if len(shape) != 1 or shape[0] < 1:
                raise SensorError(f"q has shape {shape}, expected (n,)")
            states = self._bind(shape[0])
        q_state, q_dot_state, tau_state = states
        rng = self._rng
        q_m = q_state.read(t, q, rng)
        q_dot_m = q_dot_state.read(t, q_dot, rng)
        if tau_state is None:
            return Measurement(q_m, q_dot_m)
        if tau is None:
            raise SensorError("a torque sensor is fitted: pass the true tau to measure()")
        return Measurement(q_m, q_dot_m, tau_state.read(t, tau, rng))

    def _bind(self, n: int) -> tuple[_ChannelState, _ChannelState, _ChannelState | None]:
        states = (
            _ChannelState(self._q, n, "q"),
            _ChannelState(self._q_dot, n, "q_dot"),
            None if self._tau is None else _ChannelState(self._tau, n, "tau"),
        )
        self._n, self._states = n, states
        return states

    def __repr__(self) -> str:
        def describe(channel: Channel | None) -> str:
            if channel is None:
                return "none"
            return "ideal" if channel.is_ideal else "modelled"

        return (
            f"Sensors(q={describe(self._q)}, q_dot={describe(self._q_dot)}, "
            f"tau={describe(self._tau)}, n={self._n})"
        )
