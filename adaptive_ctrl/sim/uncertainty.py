"""How the true system may differ from what the controller believes: an uncertainty set.

An :class:`Uncertainty` states ranges for the ways a real arm differs from its model, none of
which the controller is told:

* ``friction``: the true joint damping and Coulomb friction, as a scale range of the URDF's
  (both scaled together, the same scale on every joint);
* ``bandwidth``: the true actuator bandwidth as a scale range of the believed one: the true
  ``A`` is ``scale * A`` and the true ``D`` is ``scale * D`` too, so that the DC gain
  ``-A^-1 D`` is kept and only the lag changes (tau follows u faster or slower);
* ``gain``: the true actuator input gain, ``D = scale * D`` (on top of the bandwidth's);
* ``delay``: up to this many samples of measurement delay on q and q_dot;
* ``resolution``: the quantisation step of q [rad] (default a 16-bit encoder, 2 pi / 2^16);
* ``velocity_noise``: the standard deviation of Gaussian noise on q_dot [rad/s];
* ``torque_noise``: the standard deviation of noise on the torque sensor [N m] (controller (b));
* ``payload``: an unknown payload as a fraction of the arm's total mass, a point mass at the
  CoM of the last body, from t = 0.

A :class:`Perturbation` is one point of such a set (every axis at one value; its defaults are
the nominal system), and :meth:`Perturbation.apply` builds the true plant and the sensors it
describes. :meth:`Uncertainty.corners` lists the points worth simulating: each axis at each end
on its own, and every axis at its worst end together. :func:`~adaptive_ctrl.studies.margins`
explores the set and beyond it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import SimulationError, StudyError

if TYPE_CHECKING:  # pragma: no cover
    from ..model.actuators import Actuator
    from ..model.arm import Arm
    from .plant import Plant
    from .sensors import Sensors

__all__ = ["Perturbation", "Uncertainty", "arm_mass", "perturbed_actuator"]

#: The 16-bit encoder of a typical arm [rad].
ENCODER_16_BIT = 2.0 * math.pi / 2**16
_RANGES = ("friction", "bandwidth", "gain")
_LEVELS = ("resolution", "velocity_noise", "torque_noise", "payload")


def _finite(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise StudyError(f"{key}: expected a number, got {value!r}.")
    x = float(value)
    if not math.isfinite(x):
        raise StudyError(f"{key}: expected a finite number, got {x}.")
    return x


def _range(value: Any, key: str) -> tuple[float, float]:
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 2:
        raise StudyError(f"{key}: expected a range [low, high] of two numbers, got {value!r}.")
    low, high = (_finite(v, f"{key}[{i}]") for i, v in enumerate(value))
    if low < 0.0 or high < 0.0:
        raise StudyError(f"{key}: a scale must be non-negative, got [{low:g}, {high:g}].")
    if low > high:
        raise StudyError(f"{key}: low must not exceed high, got [{low:g}, {high:g}].")
    if not low <= 1.0 <= high:
        raise StudyError(
            f"{key}: the range must contain 1 (the believed value), got [{low:g}, {high:g}]; "
            f"a scale range of the model's value, such as [{min(low, 1.0):g}, "
            f"{max(high, 1.0):g}]."
        )
    return low, high


def _delay(value: Any, key: str = "delay") -> int:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise StudyError(f"{key}: expected a whole number of samples, got {value!r}.")
    if not math.isfinite(float(value)) or not float(value).is_integer():
        raise StudyError(
            f"{key}: expected a whole number of samples (control periods), got {value!r}."
        )
    if value < 0:
        raise StudyError(f"{key}: must be non-negative (samples), got {int(value)}.")
    return int(value)


def _level(value: Any, key: str) -> float:
    x = _finite(value, key)
    if x < 0.0:
        raise StudyError(f"{key}: must be non-negative, got {x:g}.")
    return x


@dataclass(frozen=True)
class Perturbation:
    """One true system: every axis of an :class:`Uncertainty` at one value.

    The defaults are the nominal system (the controller's own beliefs, exact sensors).

    Attributes:
        friction: scale of the URDF's joint damping and Coulomb friction.
        bandwidth: scale of the actuator's A and D (the DC gain is kept).
        gain: scale of the actuator's D.
        delay: measurement delay of q and q_dot [samples].
        resolution: quantisation step of q [rad]; 0 for none.
        velocity_noise: standard deviation of the noise on q_dot [rad/s].
        torque_noise: standard deviation of the noise on the torque sensor [N m].
        payload: a point mass at the last body's CoM, as a fraction of the arm's mass.

    Raises:
        StudyError: a negative or non-finite value, a zero bandwidth or gain, or a delay that
            is not a whole number of samples.
    """

    friction: float = 1.0
    bandwidth: float = 1.0
    gain: float = 1.0
    delay: int = 0
    resolution: float = 0.0
    velocity_noise: float = 0.0
    torque_noise: float = 0.0
    payload: float = 0.0

    def __post_init__(self) -> None:
        for key in ("friction", *_LEVELS):
            object.__setattr__(self, key, _level(getattr(self, key), key))
        for key in ("bandwidth", "gain"):
            x = _level(getattr(self, key), key)
            if x == 0.0:
                raise StudyError(f"{key}: must be positive (a scale of the actuator's), got 0.")
            object.__setattr__(self, key, x)
        object.__setattr__(self, "delay", _delay(self.delay))

    @property
    def is_nominal(self) -> bool:
        """Whether this is the nominal system."""
        return self == Perturbation()

    @property
    def deterministic(self) -> Perturbation:
        """The same true plant with exact, undelayed sensors (friction, actuator, payload)."""
        return Perturbation(self.friction, self.bandwidth, self.gain, payload=self.payload)

    def apply(
        self,
        arm: Arm,
        actuator: Actuator,
        *,
        seed: int | None = 0,
        torque_sensor: bool = False,
        sensors: Sensors | None = None,
        damping: Any = None,
        friction: Any = None,
        coulomb_velocity: float | None = None,
    ) -> tuple[Plant, Sensors]:
        """The true plant and the sensors this perturbation describes.

        Args:
            arm: the true arm (the controller's, or the plant's own URDF).
            actuator: the actuator the controller believes.
            seed: the sensor-noise seed.
            torque_sensor: fit a torque sensor (with ``torque_noise``).
            sensors: sensors to combine with (a study's own): the perturbation's noise is added
                in quadrature to theirs, its delay to theirs, and the coarser of the two
                resolutions is kept; ``None``: exact sensors otherwise.
            damping: the nominal viscous damping to scale (``None``: the URDF's, ``arm.damping``).
            friction: the nominal Coulomb friction to scale (``None``: ``arm.friction``).
            coulomb_velocity: the Plant's smooth-Coulomb velocity scale (``None``: its default).

        Returns:
            ``(plant, sensors)`` for :func:`~adaptive_ctrl.sim.simulate`.

        Raises:
            ActuatorError: the actuator's D or h is a callable (only constant ones are scaled).
        """
        from .plant import Payload, Plant
        from .sensors import Channel, Sensors

        b = np.asarray(arm.damping if damping is None else damping, dtype=float)
        f_c = np.asarray(arm.friction if friction is None else friction, dtype=float)
        payload = None
        if self.payload > 0.0:
            last = arm.model.njoints - 1
            com = np.array(arm.model.inertias[last].lever, dtype=float)
            payload = Payload(self.payload * arm_mass(arm), tuple(float(c) for c in com))
        extra = {} if coulomb_velocity is None else {"coulomb_velocity": coulomb_velocity}
        plant = Plant(
            arm,
            perturbed_actuator(actuator, self.bandwidth, self.gain),
            damping=self.friction * b,
            friction=self.friction * f_c,
            payload=payload,
            **extra,
        )
        base_q = sensors.q if sensors is not None else Channel()
        base_v = sensors.q_dot if sensors is not None else Channel()
        base_tau = sensors.tau if sensors is not None else None
        if torque_sensor and base_tau is None:
            base_tau = Channel()
        resolution: Any = base_q.resolution
        if self.resolution > 0.0:
            resolution = (
                self.resolution if resolution is None else np.maximum(resolution, self.resolution)
            )
        q = dataclasses.replace(base_q, resolution=resolution, delay=base_q.delay + self.delay)
        q_dot = dataclasses.replace(
            base_v,
            noise_std=np.hypot(base_v.noise_std, self.velocity_noise),
            delay=base_v.delay + self.delay,
        )
        tau = None
        if base_tau is not None:
            tau = dataclasses.replace(
                base_tau, noise_std=np.hypot(base_tau.noise_std, self.torque_noise)
            )
        return plant, Sensors(q, q_dot, tau, seed=seed, n=arm.n)

    def to_dict(self) -> dict[str, Any]:
        """The perturbation as plain values (``from_dict`` inverts it)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Perturbation:
        """Build from :meth:`to_dict`'s values.

        Raises:
            StudyError: an unknown key or a bad value.
        """
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            keys = ", ".join(f.name for f in dataclasses.fields(cls))
            raise StudyError(f"{sorted(unknown)[0]}: unknown key; a perturbation has: {keys}.")
        return cls(**dict(d))


@dataclass(frozen=True)
class Uncertainty:
    """The ranges in which the true system may differ from the model (see the module docstring).

    Attributes:
        friction: (low, high) scale of the URDF's damping and Coulomb friction; contains 1.
        bandwidth: (low, high) scale of the actuator's bandwidth; contains 1.
        gain: (low, high) scale of the actuator's input gain; contains 1.
        delay: the largest measurement delay of q and q_dot [samples].
        resolution: quantisation step of q [rad].
        velocity_noise: noise standard deviation on q_dot [rad/s].
        torque_noise: noise standard deviation on the torque sensor [N m].
        payload: unknown payload, as a fraction of the arm's total mass.

    Raises:
        StudyError: a range that is not two non-negative numbers with low <= 1 <= high, a
            negative or non-integer delay, a negative or non-finite level; the message starts
            with the key.
    """

    friction: tuple[float, float] = (0.0, 2.0)
    bandwidth: tuple[float, float] = (0.7, 1.3)
    gain: tuple[float, float] = (0.8, 1.2)
    delay: int = 1
    resolution: float = ENCODER_16_BIT
    velocity_noise: float = 0.01
    torque_noise: float = 0.0
    payload: float = 0.1

    def __post_init__(self) -> None:
        for key in _RANGES:
            object.__setattr__(self, key, _range(getattr(self, key), key))
        for key in ("bandwidth", "gain"):
            if getattr(self, key)[0] == 0.0:
                raise StudyError(
                    f"{key}: the low end must be positive (an actuator scaled by 0 does "
                    f"nothing), got {getattr(self, key)[0]:g}."
                )
        object.__setattr__(self, "delay", _delay(self.delay))
        for key in _LEVELS:
            object.__setattr__(self, key, _level(getattr(self, key), key))

    @classmethod
    def typical(cls) -> Uncertainty:
        """A typical real arm: the defaults."""
        return cls()

    @classmethod
    def none(cls) -> Uncertainty:
        """Every axis at its nominal value: the controller's model is the truth."""
        return cls((1.0, 1.0), (1.0, 1.0), (1.0, 1.0), 0, 0.0, 0.0, 0.0, 0.0)

    def corners(self) -> list[tuple[str, Perturbation]]:
        """The points of the set worth simulating, by label.

        Each axis at each end on its own (``friction low``, ``friction high``, ``bandwidth
        low``, ..., ``delay``, ``encoder`` (the resolution and the velocity noise together),
        ``torque noise``, ``payload``), then ``all``: friction, bandwidth and gain at their low
        ends with the largest delay, the encoder, the torque noise and the payload together.
        Corners equal to the nominal system are left out.
        """
        out = [
            ("friction low", Perturbation(friction=self.friction[0])),
            ("friction high", Perturbation(friction=self.friction[1])),
            ("bandwidth low", Perturbation(bandwidth=self.bandwidth[0])),
            ("bandwidth high", Perturbation(bandwidth=self.bandwidth[1])),
            ("gain low", Perturbation(gain=self.gain[0])),
            ("gain high", Perturbation(gain=self.gain[1])),
            ("delay", Perturbation(delay=self.delay)),
            (
                "encoder",
                Perturbation(resolution=self.resolution, velocity_noise=self.velocity_noise),
            ),
            ("torque noise", Perturbation(torque_noise=self.torque_noise)),
            ("payload", Perturbation(payload=self.payload)),
            (
                "all",
                Perturbation(
                    self.friction[0],
                    self.bandwidth[0],
                    self.gain[0],
                    self.delay,
                    self.resolution,
                    self.velocity_noise,
                    self.torque_noise,
                    self.payload,
                ),
            ),
        ]
        return [(label, p) for label, p in out if not p.is_nominal]

    def to_dict(self) -> dict[str, Any]:
        """The set as plain values (ranges as lists; ``from_dict`` inverts it)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Uncertainty:
        """Build from :meth:`to_dict`'s values; missing keys take the typical defaults.

        Raises:
            StudyError: an unknown key or a bad value (the message starts with the key).
        """
        names = [f.name for f in dataclasses.fields(cls)]
        for key in d:
            if key not in names:
                raise StudyError(f"{key}: unknown key; an uncertainty set has: {', '.join(names)}.")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**values)


def arm_mass(arm: Arm) -> float:
    """The total mass of the arm's moving bodies [kg]."""
    return float(sum(arm.model.inertias[i].mass for i in range(1, arm.model.njoints)))


def perturbed_actuator(actuator: Actuator, bandwidth: float = 1.0, gain: float = 1.0) -> Actuator:
    """The true actuator: ``A`` scaled by ``bandwidth``, ``D`` by ``bandwidth * gain``.

    The drift h (bias and velocity coupling) and the input limit are kept.

    Raises:
        ActuatorError: D or h is a callable (only constant ones are scaled).
        SimulationError: a scale is not positive and finite.
    """
    from ..exceptions import ActuatorError
    from ..model.actuators import Actuator

    for name, value in (("bandwidth", bandwidth), ("gain", gain)):
        if not (math.isfinite(value) and value > 0.0):
            raise SimulationError(f"the {name} scale must be positive and finite; got {value}.")
    if bandwidth == 1.0 and gain == 1.0:
        return actuator
    if actuator.D is None or actuator.has_callable_drift:
        raise ActuatorError(
            f"actuator '{actuator.name}' has a callable D or h; a bandwidth or gain perturbation "
            "scales constant ones only (give the actuator as matrices)."
        )
    return Actuator(
        bandwidth * actuator.A,
        bandwidth * gain * actuator.D,
        actuator.h0,
        h_velocity=actuator.h_velocity,
        u_max=actuator.u_max,
        name=f"{actuator.name} (x{bandwidth:g} bandwidth, x{gain:g} gain)",
    )
