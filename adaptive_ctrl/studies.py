"""A study: the whole description of one run, validated, serialisable and buildable.

A :class:`Study` holds everything :func:`~adaptive_ctrl.simulate.simulate` needs, as plain values:
the robot, the actuator, the controller with its gains and initial estimates, the reference, the
sensors, the plant's initial state and extras, and the timing. It is read from a TOML file (or a
dict), checked once, written back unchanged (:meth:`Study.to_dict`, :meth:`Study.to_toml`) and
turned into objects by :meth:`Study.build`. A study file looks like::

    name = "paper_a"
    duration = 10.0          # [s]
    rate = 1000.0            # control rate [Hz]
    seed = 0                 # sensor-noise seed
    mode = "digital"         # or "continuous"

    [robot]
    source = "paper_2dof"    # bundled name, example-robot-data name or URDF path

    [actuator]
    kind = "paper"           # paper | dc_motor | torque_source | matrix

    [controller]
    kind = "observer_backstepping"
    adapted = "masses"

    [controller.gains]
    K_L = 150.0
    Gamma1 = [0.01, 0.005]

    [controller.initial]
    q_hat = [2.0, 2.0]

    [trajectory]
    kind = "paper"

    [sensors.tau]            # a torque sensor (absent: none is fitted)
    variance = 0.05
    bias_step = 0.5
    bias_time = 3.0

    [initial]                # the plant's initial state (default q_d(0), q_d_dot(0), 0)
    q = [0.8146, 0.4764]

    [plant]                  # optional: the true plant
    kind = "pinocchio"       # or "mujoco" (the optional extra; digital mode only)

Every key is checked: an unknown key or a bad value raises
:class:`~adaptive_ctrl.exceptions.StudyError` naming its dotted path (``controller.gains.K_s``)
and what is allowed. :func:`paper_study` is the paper's Section V as a study.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import os
import re
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple, NoReturn

import numpy as np

from .exceptions import AdaptiveCtrlError, StudyError
from .results import write_atomically

if TYPE_CHECKING:  # pragma: no cover
    from .actuators import Actuator
    from .arm import Arm
    from .controllers.base import Controller
    from .results import Result
    from .sensors import Sensors
    from .trajectories import Trajectory

__all__ = [
    "BuiltStudy",
    "Study",
    "compare_paper",
    "paper_study",
    "identical_runs",
    "iter_flat_metrics",
    "paper_table_markdown",
    "parameter_metrics",
    "summary_metrics",
    "write_atomic",
]

_FORMAT = "adaptive_ctrl.Study/1"

# ---------------------------------------------------------------------------------------------
# Frozen containers
# ---------------------------------------------------------------------------------------------


class FrozenDict(dict[str, Any]):
    """A read-only dict (picklable, comparable, hashable), for the free-form tables of a study."""

    def _refuse(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("a study's tables are read-only: use Study.with_values(...) instead.")

    def __setitem__(self, key: str, value: Any) -> None:
        self._refuse()

    def __delitem__(self, key: str) -> None:
        self._refuse()

    def __ior__(self, other: Any) -> Any:  # type: ignore[misc]
        self._refuse()

    def clear(self) -> None:
        self._refuse()

    def pop(self, *args: Any) -> Any:
        self._refuse()

    def popitem(self) -> tuple[str, Any]:
        self._refuse()

    def setdefault(self, *args: Any) -> Any:
        self._refuse()

    def update(self, *args: Any, **kwargs: Any) -> None:
        self._refuse()

    def __reduce__(self) -> tuple[Any, ...]:
        return (FrozenDict, (dict(self),))

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(_canonical(self))


def _freeze(value: Any) -> Any:
    """Tuples for lists, FrozenDict for dicts, recursively."""
    if isinstance(value, Mapping):
        return FrozenDict({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    """Lists for tuples, dicts for mappings, recursively (for TOML and JSON)."""
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_thaw(v) for v in value]
    return value


def _canonical(value: Any) -> str:
    return json.dumps(_thaw(value), sort_keys=True, separators=(",", ":"))


# ---------------------------------------------------------------------------------------------
# Value checks: each takes (value, path) and returns the normalised value
# ---------------------------------------------------------------------------------------------

Check = Callable[[Any, str], Any]


def _error(path: str, message: str) -> StudyError:
    return StudyError(f"{path}: {message}")


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _number(
    *,
    positive: bool = False,
    nonnegative: bool = False,
    allow_inf: bool = False,
    below: float | None = None,
) -> Check:
    def check(value: Any, path: str) -> float:
        if not _is_number(value):
            raise _error(path, f"expected a number, got {value!r}.")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            raise _error(path, f"expected a finite number, got {x}.")
        if positive and not x > 0.0:
            raise _error(path, f"must be positive, got {x}.")
        if nonnegative and not x >= 0.0:
            raise _error(path, f"must be non-negative, got {x}.")
        if below is not None and not x < below:
            raise _error(path, f"must be below {below}, got {x}.")
        return x

    return check


def _integer(*, minimum: int | None = None) -> Check:
    def check(value: Any, path: str) -> int:
        if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Integral):
            if _is_number(value) and float(value).is_integer():
                value = int(value)
            else:
                raise _error(path, f"expected an integer, got {value!r}.")
        x = int(value)
        if minimum is not None and x < minimum:
            raise _error(path, f"must be at least {minimum}, got {x}.")
        return x

    return check


def _raw(value: Any, path: str) -> Any:
    """A sub-table checked later by its own schema."""
    return value


def _boolean(value: Any, path: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise _error(path, f"expected true or false, got {value!r}.")
    return bool(value)


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise _error(path, f"expected a string, got {value!r}.")
    return value


def _choice(options: Sequence[str]) -> Check:
    def check(value: Any, path: str) -> str:
        if value not in options:
            raise _error(path, f"unknown value {value!r}; allowed values: {', '.join(options)}.")
        return str(value)

    return check


def _array(*, max_ndim: int = 2, positive: bool = False, nonnegative: bool = False) -> Check:
    """A scalar, a vector or (max_ndim 2) a matrix of finite numbers.

    ``positive`` / ``nonnegative`` apply to scalars and vectors (a gain's diagonal); a matrix is
    checked when the study is built (positive definiteness needs the arm's sizes).
    """

    def check(value: Any, path: str) -> Any:
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if _is_number(value):
            return _number(positive=positive, nonnegative=nonnegative)(value, path)
        if not isinstance(value, list | tuple) or not value:
            raise _error(
                path,
                f"expected a number or a non-empty list{' (or a matrix)' if max_ndim > 1 else ''}"
                f", got {value!r}.",
            )
        if all(_is_number(v) for v in value):
            return tuple(
                _number(positive=positive, nonnegative=nonnegative)(v, f"{path}[{i}]")
                for i, v in enumerate(value)
            )
        if max_ndim < 2:
            raise _error(path, f"expected a number or a list of numbers, got {value!r}.")
        rows = []
        for i, row in enumerate(value):
            if isinstance(row, np.ndarray):
                row = row.tolist()
            if not isinstance(row, list | tuple) or not all(_is_number(v) for v in row):
                raise _error(
                    path, f"a matrix must be a list of rows of numbers; row {i} is {row!r}."
                )
            rows.append(tuple(_number()(v, f"{path}[{i}][{j}]") for j, v in enumerate(row)))
        if len({len(r) for r in rows}) != 1:
            raise _error(path, "the rows of a matrix must all have the same length.")
        return tuple(rows)

    return check


def _vector(value: Any, path: str) -> tuple[float, ...]:
    out = _array(max_ndim=1)(value, path)
    if not isinstance(out, tuple):
        raise _error(path, f"expected a list of numbers, got {value!r}.")
    return out


def _rescale_windows(d: dict[str, Any], old_duration: float) -> None:
    """Scale ``d``'s explicit metric windows to its duration, from ``old_duration``."""
    windows = (d.get("outputs") or {}).get("windows")
    duration = d.get("duration", old_duration)
    if not windows or not _is_number(duration) or duration == old_duration:
        return
    pairs = all(
        isinstance(w, list | tuple) and len(w) == 2 and all(_is_number(t) for t in w)
        for w in windows
    )
    if pairs:  # anything else is left for from_dict to refuse, with its key path
        scale = float(duration) / old_duration
        d["outputs"]["windows"] = [[float(t0) * scale, float(t1) * scale] for t0, t1 in windows]


def _strings_or_keyword(keywords: Sequence[str]) -> Check:
    def check(value: Any, path: str) -> Any:
        if isinstance(value, str):
            if value not in keywords:
                raise _error(
                    path,
                    f"unknown value {value!r}; allowed values: {', '.join(keywords)}, or a list "
                    "of parameter names such as ['link1.mass'].",
                )
            return value
        if isinstance(value, list | tuple) and value and all(isinstance(v, str) for v in value):
            return tuple(value)
        raise _error(
            path, f"expected one of {', '.join(keywords)} or a list of names, got {value!r}."
        )

    return check


def _windows(value: Any, path: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list | tuple):
        raise _error(path, f"expected a list of [t0, t1] pairs, got {value!r}.")
    out = []
    for i, pair in enumerate(value):
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise _error(f"{path}[{i}]", f"expected a pair [t0, t1], got {pair!r}.")
        t0 = _number(nonnegative=True)(pair[0], f"{path}[{i}][0]")
        t1 = _number(nonnegative=True)(pair[1], f"{path}[{i}][1]")
        if not t0 < t1:
            raise _error(f"{path}[{i}]", f"needs t0 < t1, got [{t0}, {t1}].")
        out.append((t0, t1))
    return tuple(out)


class _Key(NamedTuple):
    check: Check
    required: bool = False


def _table(value: Any, path: str, schema: Mapping[str, _Key], *, what: str = "") -> dict[str, Any]:
    """Check a table against its schema: unknown keys, missing keys, each value."""
    if isinstance(value, Mapping):
        table = dict(value)
    else:
        raise _error(path, f"expected a table, got {value!r}.")
    unknown = sorted(set(table) - set(schema))
    label = f"{path} ({what})" if what else path
    if unknown:
        allowed = ", ".join(sorted(schema)) or "none"
        raise _error(
            f"{path}.{unknown[0]}", f"unknown key; the keys allowed in {label} are: {allowed}."
        )
    missing = [k for k, spec in schema.items() if spec.required and k not in table]
    if missing:
        raise _error(f"{path}.{missing[0]}", f"missing; {label} needs: {', '.join(missing)}.")
    return {k: schema[k].check(v, f"{path}.{k}") for k, v in table.items()}


# ---------------------------------------------------------------------------------------------
# Schemas
# ---------------------------------------------------------------------------------------------

_ACTUATOR_PARAMETERS: dict[str, dict[str, _Key]] = {
    "paper": {},
    "dc_motor": {
        "gear_ratio": _Key(_array(max_ndim=1, positive=True), True),
        "torque_constant": _Key(_array(max_ndim=1, positive=True), True),
        "back_emf_constant": _Key(_array(max_ndim=1, positive=True), True),
        "resistance": _Key(_array(max_ndim=1, positive=True), True),
        "inductance": _Key(_array(max_ndim=1, positive=True), True),
        "voltage_limit": _Key(_array(max_ndim=1, positive=True)),
    },
    "torque_source": {
        "bandwidth": _Key(_number(positive=True), True),
        "u_max": _Key(_array(max_ndim=1, positive=True)),
    },
    "matrix": {
        "A": _Key(_array(), True),
        "D": _Key(_array(), True),
        "h": _Key(_array(max_ndim=1)),
        "h_velocity": _Key(_array()),
        "u_max": _Key(_array(max_ndim=1, positive=True)),
    },
}

_GAIN = _Key(_array(positive=True))
_BACKSTEPPING = ("observer_backstepping", "torque_sensing_backstepping")
_CONTROLLER_GAINS: dict[str, dict[str, _Key]] = {
    **{
        kind: {
            name: _GAIN
            for name in (
                "K_L",
                "K_s",
                "c1",
                "K_o1",
                "K_o2",
                "K_q",
                "P",
                "Gamma1",
                "Gamma2",
                "Gamma_f",
            )  # fmt: skip
        }
        for kind in _BACKSTEPPING
    },
    "computed_torque": {"Kp": _Key(_GAIN.check, True), "Kd": _Key(_GAIN.check, True)},
    "pd_gravity": {"Kp": _Key(_GAIN.check, True), "Kd": _Key(_GAIN.check, True)},
    "slotine_li": {
        "K_D": _Key(_GAIN.check, True),
        "Lambda": _Key(_GAIN.check, True),
        "Gamma": _Key(_GAIN.check, True),
    },
}
_OBSERVER_INITIAL = {
    "q_hat": _Key(_vector),
    "v_hat": _Key(_array(max_ndim=1)),
    "tau_hat": _Key(_vector),
    "theta_hat": _Key(_vector),
}
_CONTROLLER_INITIAL: dict[str, dict[str, _Key]] = {
    "observer_backstepping": _OBSERVER_INITIAL,
    "torque_sensing_backstepping": _OBSERVER_INITIAL,
    "computed_torque": {},
    "pd_gravity": {},
    "slotine_li": {},
}
_GAIN_RULE = {
    name: _Key(_number(positive=True))
    for name in (
        "tracking",
        "velocity",
        "torque",
        "observer",
        "position_observer",
        "torque_observer",
        "observer_coupling",
        "adaptation",
        "friction_adaptation",
    )  # fmt: skip
}
"""The bandwidths of BacksteppingGains.for_arm, the rule used when a study gives no gains."""
_BACKSTEPPING_OPTIONS = {
    "observer": _Key(_choice(("range", "paper"))),
    "friction": _Key(_choice(("nominal", "adapt", "none"))),
    "rho_velocity": _Key(_choice(("observer", "measured"))),
    "gyroscopic": _Key(_boolean),
    "discretization": _Key(_choice(("semi-implicit", "euler"))),
    "adaptation": _Key(_choice(("projected", "gradient", "natural"))),
    "natural_gain": _Key(_number(positive=True)),
    "bounds": _Key(_number(positive=True, below=1.0)),
    "total_mass": _Key(_number(positive=True)),
}
_CONTROLLER_OPTIONS: dict[str, dict[str, _Key]] = {
    "observer_backstepping": _BACKSTEPPING_OPTIONS,
    "torque_sensing_backstepping": _BACKSTEPPING_OPTIONS,
    "computed_torque": {},
    "pd_gravity": {},
    "slotine_li": {},
}
_ADAPTS = ("observer_backstepping", "torque_sensing_backstepping", "slotine_li")
_PARAMETER_SUBSETS = ("all", "masses", "inertias", "armature")

_TRAJECTORY_PARAMETERS: dict[str, dict[str, _Key]] = {
    "paper": {},
    "sinusoids": {
        "offset": _Key(_array(max_ndim=1), True),
        "amplitude": _Key(_array(), True),
        "frequency": _Key(_array(), True),
        "phase": _Key(_array()),
    },
    "spline": {
        "times": _Key(_vector, True),
        "waypoints": _Key(_array(), True),
        "boundary": _Key(_choice(("zero", "rest"))),
    },
    "random_spline": {
        "duration": _Key(_number(positive=True)),
        "n_waypoints": _Key(_integer(minimum=2)),
        "margin": _Key(_number(nonnegative=True, below=0.5)),
        "boundary": _Key(_choice(("zero", "rest"))),
        "seed": _Key(_integer(minimum=0)),
        "lower": _Key(_array(max_ndim=1)),
        "upper": _Key(_array(max_ndim=1)),
    },
    "hold": {"q": _Key(_array(max_ndim=1), True)},
    "fourier": {
        "harmonics": _Key(_integer(minimum=2)),
        "base_frequency": _Key(_number(positive=True)),
        "indices": _Key(_strings_or_keyword(("masses", "all", "identifiable"))),
        "candidates": _Key(_integer(minimum=1)),
        "seed": _Key(_integer(minimum=0)),
        "margin": _Key(_number(nonnegative=True, below=0.5)),
        "start_at_rest": _Key(_boolean),
        "velocity_limit": _Key(_array(max_ndim=1, positive=True)),
        "acceleration_limit": _Key(_array(max_ndim=1, positive=True)),
        "refine": _Key(_integer(minimum=0)),
    },
}

_CHANNEL = {
    "noise_std": _Key(_array(max_ndim=1, nonnegative=True)),
    "variance": _Key(_array(max_ndim=1, nonnegative=True)),
    "bias": _Key(_array(max_ndim=1)),
    "bias_step": _Key(_array(max_ndim=1)),
    "bias_time": _Key(_number(allow_inf=True)),
    "resolution": _Key(_array(max_ndim=1, positive=True)),
    "delay": _Key(_integer(minimum=0)),
}

#: The two spellings of a channel's noise level.
_SPELLINGS = {"noise_std": "variance", "variance": "noise_std"}

_PAYLOAD = {
    "mass": _Key(_number(positive=True), True),
    "com": _Key(_vector),
    "inertia": _Key(_array()),
    "time": _Key(_number(nonnegative=True)),
}


# ---------------------------------------------------------------------------------------------
# The sections of a study
# ---------------------------------------------------------------------------------------------


def _section_dict(obj: Any) -> dict[str, Any]:
    """The non-None fields of a section, thawed (for TOML and JSON)."""
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            continue
        out[f.name] = _thaw(value)
    return out


@dataclass(frozen=True)
class RobotSpec:
    """Which arm: the arguments of :func:`~adaptive_ctrl.arm.load_arm`.

    Attributes:
        source: a bundled name (``"paper_2dof"``), an example-robot-data name (``"panda"``) or
            a URDF path.
        locked_joints: joint names to lock (at 0 or the nearest limit), or a table name ->
            value [rad or m]; ``None`` for the robot's default.
        gravity: gravity in the world frame (3,) [m/s^2]; ``None`` for the robot's own.
        armature: rotor inertia per joint [kg m^2], a scalar or (n,); ``None`` keeps the
            model's.
    """

    source: str = "paper_2dof"
    locked_joints: Any = None
    gravity: tuple[float, ...] | None = None
    armature: Any = None

    @classmethod
    def from_dict(cls, d: Any, path: str = "robot") -> RobotSpec:
        """Check and build the section (see :meth:`Study.from_dict`)."""

        def locked(value: Any, p: str) -> Any:
            if isinstance(value, Mapping):
                return FrozenDict({str(k): _number()(v, f"{p}.{k}") for k, v in value.items()})
            if isinstance(value, list | tuple) and all(isinstance(v, str) for v in value):
                return tuple(value)
            raise _error(
                p, f"expected a list of joint names or a table name = value, got {value!r}."
            )

        def gravity(value: Any, p: str) -> tuple[float, ...]:
            g = _vector(value, p)
            if len(g) != 3:
                raise _error(p, f"expected 3 numbers [m/s^2], got {len(g)}.")
            return g

        schema = {
            "source": _Key(_string),
            "locked_joints": _Key(locked),
            "gravity": _Key(gravity),
            "armature": _Key(_array(max_ndim=1, nonnegative=True)),
        }
        return cls(**_table(d, path, schema))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _section_dict(self)


def _kind_section(
    d: Any, path: str, parameters: Mapping[str, Mapping[str, Any]], label: str
) -> tuple[str, FrozenDict]:
    """Check a section of the form {kind = ..., parameters = {...}}: the kind, then its keys."""
    table = _table(d, path, {"kind": _Key(_choice(tuple(parameters))), "parameters": _Key(_raw)})
    kind = table.get("kind", "paper")
    params = _table(
        table.get("parameters", {}),
        f"{path}.parameters",
        parameters[kind],
        what=f"{label} kind {kind!r}",
    )
    return kind, _freeze(params)


def _kind_dict(kind: str, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """A {kind, parameters} section as plain values."""
    out: dict[str, Any] = {"kind": kind}
    if parameters:
        out["parameters"] = _thaw(parameters)
    return out


@dataclass(frozen=True)
class ActuatorSpec:
    """The true actuator (the controller believes the same one).

    Attributes:
        kind: ``"paper"`` (A = -20 pi I, D = 100 I), ``"dc_motor"`` (parameters gear_ratio,
            torque_constant, back_emf_constant, resistance, inductance, voltage_limit),
            ``"torque_source"`` (bandwidth, u_max) or ``"matrix"`` (A, D, h, h_velocity, u_max).
        parameters: the parameters of that kind.
    """

    kind: str = "paper"
    parameters: Mapping[str, Any] = field(default_factory=FrozenDict)

    @classmethod
    def from_dict(cls, d: Any, path: str = "actuator") -> ActuatorSpec:
        """Check and build the section."""
        return cls(*_kind_section(d, path, _ACTUATOR_PARAMETERS, "actuator"))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _kind_dict(self.kind, self.parameters)


@dataclass(frozen=True)
class ControllerSpec:
    """The controller, its gains, believed parameters and initial estimates.

    Attributes:
        kind: ``"observer_backstepping"`` (controller (a)), ``"torque_sensing_backstepping"``
            (controller (b)), ``"computed_torque"``, ``"pd_gravity"`` or ``"slotine_li"``.
        gains: the gains of that kind (backstepping: K_L, K_s, c1, K_o1, K_o2, K_q, P, Gamma1,
            Gamma2, Gamma_f, each a scalar, a diagonal or a matrix, defaults as
            :class:`~adaptive_ctrl.gains.BacksteppingGains`; computed torque and PD + gravity:
            Kp, Kd; Slotine-Li: K_D, Lambda, Gamma). A backstepping controller without gains
            takes them from the arm: :meth:`~adaptive_ctrl.gains.BacksteppingGains.for_arm` at
            the study's rate, with the bandwidths of ``gain_rule``.
        gain_rule: the bandwidths of ``for_arm`` (tracking, velocity, torque, observer,
            position_observer, torque_observer, observer_coupling, adaptation,
            friction_adaptation); only without ``gains``.
        adapted: the adapted parameters (backstepping, Slotine-Li): ``"masses"``, ``"all"``,
            ``"inertias"``, ``"armature"`` or a list of names.
        theta_nominal: the believed parameters (n_parameters,); default the true ones.
        theta_nominal_scale: a factor on the believed parameters (1.2 for a 20 % mismatch).
        initial: initial estimates (backstepping: q_hat, v_hat, tau_hat, theta_hat; see
            :class:`~adaptive_ctrl.controllers.backstepping.ObserverInitialState`).
        options: backstepping options observer, friction, rho_velocity, gyroscopic,
            discretization.
    """

    kind: str = "observer_backstepping"
    gains: Mapping[str, Any] = field(default_factory=FrozenDict)
    gain_rule: Mapping[str, Any] = field(default_factory=FrozenDict)
    adapted: Any = None
    theta_nominal: tuple[float, ...] | None = None
    theta_nominal_scale: float = 1.0
    initial: Mapping[str, Any] = field(default_factory=FrozenDict)
    options: Mapping[str, Any] = field(default_factory=FrozenDict)

    @classmethod
    def from_dict(cls, d: Any, path: str = "controller") -> ControllerSpec:
        """Check and build the section."""
        schema = {
            "kind": _Key(_choice(tuple(_CONTROLLER_GAINS))),
            "gains": _Key(_raw),
            "gain_rule": _Key(_raw),
            "adapted": _Key(_strings_or_keyword(_PARAMETER_SUBSETS)),
            "theta_nominal": _Key(_vector),
            "theta_nominal_scale": _Key(_number(positive=True)),
            "initial": _Key(_raw),
            "options": _Key(_raw),
        }
        table = _table(d, path, schema)
        kind = table.get("kind", "observer_backstepping")
        what = f"controller kind {kind!r}"
        if "adapted" in table and kind not in _ADAPTS:
            raise _error(
                f"{path}.adapted", f"{what} adapts no parameter; only {', '.join(_ADAPTS)} do."
            )
        gains = _table(table.get("gains", {}), f"{path}.gains", _CONTROLLER_GAINS[kind], what=what)
        rule: dict[str, Any] = {}
        if "gain_rule" in table:
            if kind not in _BACKSTEPPING:
                raise _error(
                    f"{path}.gain_rule",
                    f"{what} has no gain rule; only {', '.join(_BACKSTEPPING)} do.",
                )
            if gains:
                raise _error(
                    f"{path}.gain_rule",
                    "give either gains (the matrices) or gain_rule (the bandwidths of "
                    "BacksteppingGains.for_arm), not both.",
                )
            rule = _table(table["gain_rule"], f"{path}.gain_rule", _GAIN_RULE, what=what)
        initial = _table(
            table.get("initial", {}), f"{path}.initial", _CONTROLLER_INITIAL[kind], what=what
        )
        options = _table(
            table.get("options", {}), f"{path}.options", _CONTROLLER_OPTIONS[kind], what=what
        )
        return cls(
            kind=kind,
            gains=_freeze(gains),
            gain_rule=_freeze(rule),
            adapted=_freeze(table.get("adapted")),
            theta_nominal=table.get("theta_nominal"),
            theta_nominal_scale=table.get("theta_nominal_scale", 1.0),
            initial=_freeze(initial),
            options=_freeze(options),
        )

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        out = _section_dict(self)
        for key in ("gains", "gain_rule", "initial", "options"):
            if not out[key]:
                del out[key]
        if self.theta_nominal_scale == 1.0:
            del out["theta_nominal_scale"]
        return out


@dataclass(frozen=True)
class TrajectorySpec:
    """The reference q_d(t).

    Attributes:
        kind: ``"paper"`` (eq. (51)), ``"sinusoids"`` (offset, amplitude, frequency, phase),
            ``"spline"`` (times, waypoints, boundary), ``"random_spline"`` (duration,
            n_waypoints, margin, boundary, seed, lower, upper; the limits default to the arm's,
            the duration to the study's and the seed to the study's), ``"hold"`` (q) or
            ``"fourier"``, an exciting trajectory for identification
            (:func:`~adaptive_ctrl.excitation.exciting_trajectory`: harmonics, base_frequency,
            indices, candidates, seed, margin, start_at_rest, velocity_limit,
            acceleration_limit, refine; the seed defaults to the study's).
        parameters: the parameters of that kind.
    """

    kind: str = "paper"
    parameters: Mapping[str, Any] = field(default_factory=FrozenDict)

    @classmethod
    def from_dict(cls, d: Any, path: str = "trajectory") -> TrajectorySpec:
        """Check and build the section."""
        return cls(*_kind_section(d, path, _TRAJECTORY_PARAMETERS, "trajectory"))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _kind_dict(self.kind, self.parameters)


@dataclass(frozen=True)
class SensorsSpec:
    """The measurement channels (see :class:`~adaptive_ctrl.sensors.Channel`).

    Each is a table of noise_std (or variance), bias, bias_step, bias_time, resolution, delay;
    an empty table is an exact channel. ``q`` and ``q_dot`` default to exact; ``tau`` absent
    means no torque sensor (controller (b) needs one).
    """

    q: Mapping[str, Any] = field(default_factory=FrozenDict)
    q_dot: Mapping[str, Any] = field(default_factory=FrozenDict)
    tau: Mapping[str, Any] | None = None

    @classmethod
    def from_dict(cls, d: Any, path: str = "sensors") -> SensorsSpec:
        """Check and build the section."""

        def channel(value: Any, p: str) -> FrozenDict:
            table = _table(value, p, _CHANNEL, what="a sensor channel")
            if "noise_std" in table and "variance" in table:
                raise _error(f"{p}.variance", "give noise_std or variance, not both.")
            return _freeze(table)

        table = _table(d, path, {k: _Key(channel) for k in ("q", "q_dot", "tau")})
        return cls(
            q=table.get("q", FrozenDict()),
            q_dot=table.get("q_dot", FrozenDict()),
            tau=table.get("tau"),
        )

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _section_dict(self)


@dataclass(frozen=True)
class InitialSpec:
    """The plant's initial state; a missing part defaults to q_d(0), q_d_dot(0) or tau = 0."""

    q: tuple[float, ...] | None = None
    q_dot: tuple[float, ...] | None = None
    tau: tuple[float, ...] | None = None

    @classmethod
    def from_dict(cls, d: Any, path: str = "initial") -> InitialSpec:
        """Check and build the section."""
        return cls(**_table(d, path, {k: _Key(_vector) for k in ("q", "q_dot", "tau")}))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _section_dict(self)


_PLANT_KINDS = ("pinocchio", "mujoco")
_TABLE = {
    "height": _Key(_number(), True),
    "center": _Key(_vector),
    "half_size": _Key(_vector),
    "radius": _Key(_number(positive=True)),
    "friction": _Key(_number(nonnegative=True)),
}


def _plant_schema(kind: str) -> dict[str, _Key]:
    """The keys of a [plant] section of the given kind."""
    schema = {
        "kind": _Key(_choice(_PLANT_KINDS)),
        "damping": _Key(_array(max_ndim=1, nonnegative=True)),
        "friction": _Key(_array(max_ndim=1, nonnegative=True)),
        "payload": _Key(lambda v, p: _freeze(_table(v, p, _PAYLOAD, what="a payload"))),
    }
    if kind == "pinocchio":
        schema["coulomb_velocity"] = _Key(_number(positive=True))
    else:
        schema.update(
            {
                "timestep": _Key(_number(positive=True)),
                "integrator": _Key(_choice(("RK4", "implicitfast", "implicit", "Euler"))),
                "actuation": _Key(_choice(("auto", "filter", "ode"))),
                "limits": _Key(_boolean),
                "meshes": _Key(_boolean),
                "table": _Key(lambda v, p: _freeze(_table(v, p, _TABLE, what="a table"))),
            }
        )
    return schema


@dataclass(frozen=True)
class PlantSpec:
    """The true plant: which simulator, and what it adds to the arm.

    Attributes:
        kind: ``"pinocchio"`` (the default: :class:`~adaptive_ctrl.plant.Plant`, Pinocchio's
            ABA) or ``"mujoco"`` (:class:`~adaptive_ctrl.mujoco_plant.MujocoPlant`, the
            optional extra).
        damping: viscous joint damping [N m s/rad], scalar or (n,); ``None``: the URDF's.
        friction: Coulomb joint friction [N m], scalar or (n,); ``None``: the URDF's.
        coulomb_velocity: velocity scale of the smooth Coulomb law [rad/s] (pinocchio).
        payload: a table mass, com, inertia, time: a mass added to the last body.
        timestep, integrator, actuation, limits, meshes: MuJoCo's step [s], integrator,
            actuator path, joint limits and collision meshes (mujoco; see ``MujocoPlant``).
        table: a table height, center, half_size, radius, friction (mujoco; see
            :class:`~adaptive_ctrl.mujoco_plant.Table`).
    """

    kind: str = "pinocchio"
    damping: Any = None
    friction: Any = None
    coulomb_velocity: float | None = None
    payload: Mapping[str, Any] | None = None
    timestep: float | None = None
    integrator: str | None = None
    actuation: str | None = None
    limits: bool | None = None
    meshes: bool | None = None
    table: Mapping[str, Any] | None = None

    @classmethod
    def from_dict(cls, d: Any, path: str = "plant") -> PlantSpec:
        """Check and build the section: the kind, then the keys of that kind."""
        kind = "pinocchio"
        if isinstance(d, Mapping) and "kind" in d:
            kind = _choice(_PLANT_KINDS)(d["kind"], f"{path}.kind")
        return cls(**_table(d, path, _plant_schema(kind), what=f"plant kind {kind!r}"))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values (the default kind left out, as older files have it)."""
        out = _section_dict(self)
        if out.get("kind") == "pinocchio":
            del out["kind"]
        return out


@dataclass(frozen=True)
class OutputsSpec:
    """What ``adaptive-ctrl run`` writes, and the metric windows.

    Attributes:
        dir: the output folder (``None``: ``results/<study name>``).
        figures: write the result's figure (PNG and SVG).
        result: write the Result (``result.npz``).
        metrics: write the metrics (``metrics.json``, ``metrics.md``).
        replay: write the meshcat HTML replay (needs the viewer extra).
        windows: metric windows [[t0, t1], ...] [s]; default the whole run and its second half.
    """

    dir: str | None = None
    figures: bool = True
    result: bool = True
    metrics: bool = True
    replay: bool = True
    windows: tuple[tuple[float, float], ...] | None = None

    @classmethod
    def from_dict(cls, d: Any, path: str = "outputs") -> OutputsSpec:
        """Check and build the section."""
        schema = {
            "dir": _Key(_string),
            "figures": _Key(_boolean),
            "result": _Key(_boolean),
            "metrics": _Key(_boolean),
            "replay": _Key(_boolean),
            "windows": _Key(_windows),
        }
        return cls(**_table(d, path, schema))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain values."""
        return _section_dict(self)


class BuiltStudy(NamedTuple):
    """The objects of a study: unpack as ``arm, actuator, controller, trajectory, sensors, kwargs``.

    ``kwargs`` holds the keyword arguments of :func:`~adaptive_ctrl.simulate.simulate` (timing,
    seed, mode, initial state, plant, and the same ``sensors``), so that
    ``simulate(arm, actuator, controller, trajectory, **kwargs)`` runs the study.
    """

    arm: Arm
    actuator: Actuator
    controller: Controller
    trajectory: Trajectory
    sensors: Sensors
    kwargs: dict[str, Any]


_SECTIONS: dict[str, Any] = {
    "robot": RobotSpec,
    "actuator": ActuatorSpec,
    "controller": ControllerSpec,
    "trajectory": TrajectorySpec,
    "sensors": SensorsSpec,
    "initial": InitialSpec,
    "plant": PlantSpec,
    "outputs": OutputsSpec,
}
_SCALARS: dict[str, _Key] = {
    "name": _Key(_string),
    "description": _Key(_string),
    "duration": _Key(_number(positive=True)),
    "rate": _Key(_number(positive=True)),
    "seed": _Key(_integer(minimum=0)),
    "mode": _Key(_choice(("digital", "continuous"))),
    "substeps": _Key(_integer(minimum=1)),
    "integrator": _Key(_choice(("rk4", "solve_ivp"))),
    "max_periods": _Key(_integer(minimum=1)),
}


@dataclass(frozen=True)
class Study:
    """One run, described by values: robot, actuator, controller, trajectory, sensors, timing.

    Build one with :meth:`from_toml`, :meth:`from_dict`, :func:`paper_study` or the constructor
    (whose defaults are the paper's arm, actuator and reference under controller (a) with
    default gains). :meth:`build` makes the objects, :meth:`run` simulates.

    Attributes:
        name: a label (file names, plots).
        description: free text.
        robot, actuator, controller, trajectory, sensors, initial, plant, outputs: the sections.
        duration: length of the run [s].
        rate: control rate 1 / T [Hz].
        seed: the sensor-noise seed (and the random-spline seed unless it has its own).
        mode: ``"digital"`` (sampled-data loop) or ``"continuous"``.
        substeps: plant RK4 steps per control period; ``None`` (the default) lets
            :func:`~adaptive_ctrl.simulate.simulate` choose (1 unless the actuator is faster).
        integrator: ``"rk4"`` or ``"solve_ivp"``.
        max_periods: the largest number of control periods (duration x rate) the study may
            have; ``None`` (the default) is :data:`adaptive_ctrl.simulate.MAX_PERIODS`
            (500 000). A larger study is refused unless it raises this.
    """

    name: str = "study"
    description: str = ""
    robot: RobotSpec = field(default_factory=RobotSpec)
    actuator: ActuatorSpec = field(default_factory=ActuatorSpec)
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    sensors: SensorsSpec = field(default_factory=SensorsSpec)
    initial: InitialSpec = field(default_factory=InitialSpec)
    plant: PlantSpec = field(default_factory=PlantSpec)
    duration: float = 10.0
    rate: float = 1000.0
    seed: int = 0
    mode: str = "digital"
    substeps: int | None = None
    integrator: str = "rk4"
    outputs: OutputsSpec = field(default_factory=OutputsSpec)
    max_periods: int | None = None

    # -- reading and writing --------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Study:
        """Check a study description and build the Study.

        Args:
            d: the description, as :meth:`to_dict` gives it or a TOML file holds it.

        Raises:
            StudyError: an unknown key, a missing key or a bad value; the message names the
                dotted key path and what is allowed.
        """
        if not isinstance(d, Mapping):
            raise StudyError(f"a study must be a table (a dict), got {type(d).__name__}.")
        schema = {**_SCALARS, **{k: _Key(_raw) for k in _SECTIONS}}
        unknown = sorted(set(d) - set(schema) - {"format"})
        if unknown:
            raise StudyError(
                f"{unknown[0]}: unknown key; the keys of a study are: {', '.join(sorted(schema))}."
            )
        if "format" in d and d["format"] != _FORMAT:
            raise StudyError(f"format: expected {_FORMAT!r}, got {d['format']!r}.")
        values: dict[str, Any] = {}
        for key, spec in _SCALARS.items():
            if key in d:
                values[key] = spec.check(d[key], key)
        for key, section in _SECTIONS.items():
            if key in d:
                values[key] = section.from_dict(d[key], key)
        study = cls(**values)
        study._check_consistency()
        return study

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> Study:
        """Read a study file.

        A relative URDF path in ``robot.source`` is taken relative to the file's folder.

        Raises:
            StudyError: the file cannot be read or parsed, or its content is invalid (the
                message names the file and the key path).
        """
        path = Path(path)
        try:
            with path.open("rb") as fh:
                data = tomllib.load(fh)
        except IsADirectoryError:
            raise StudyError(f"'{path}' is a folder; give the study file (.toml).") from None
        except OSError as err:
            raise StudyError(f"cannot read the study file '{path}': {err.strerror}.") from err
        except UnicodeDecodeError as err:
            raise StudyError(
                f"'{path}' is not UTF-8 text (byte {err.start}): a study file is TOML, which is "
                "UTF-8; save it as UTF-8."
            ) from None
        except tomllib.TOMLDecodeError as err:
            raise StudyError(f"'{path}' is not valid TOML: {err}.") from err
        if not data:
            raise StudyError(
                f"'{path}' holds no settings: a study file sets at least its robot "
                "([robot] source = ...); see the files in studies/ for examples."
            )
        robot = data.get("robot")
        if isinstance(robot, dict) and isinstance(robot.get("source"), str):
            source = robot["source"]
            if source.endswith(".urdf") and not Path(source).is_absolute():
                candidate = path.parent / source
                if candidate.exists():
                    robot["source"] = str(candidate)
        try:
            return cls.from_dict(data)
        except StudyError as err:
            raise StudyError(f"{path}: {err}") from None

    def to_dict(self) -> dict[str, Any]:
        """The study as plain values (lists, dicts, numbers, strings); ``from_dict`` inverts it."""
        out: dict[str, Any] = {"format": _FORMAT}
        for key in _SCALARS:
            if getattr(self, key) is not None:  # None: the simulator's choice
                out[key] = getattr(self, key)
        for key in _SECTIONS:
            out[key] = getattr(self, key).to_dict()
        return out

    def to_toml(self) -> str:
        """The study as the text of a TOML file; ``from_toml`` reads it back unchanged."""
        return _toml(self.to_dict())

    def key(self) -> str:
        """A stable hash of the study's settings (16 hex digits), for file names and caches."""
        return hashlib.sha256(_canonical(self.to_dict()).encode()).hexdigest()[:16]

    def with_values(self, values: Mapping[str, Any]) -> Study:
        """A copy with values set at dotted key paths, e.g. ``{"sensors.tau.noise_std": 0.1}``.

        Missing tables on the way are created. A new ``duration`` rescales the metric windows
        ``outputs.windows`` by new / old duration (a window [1, 2] of a 2 s run becomes [0.5, 1]
        of a 1 s run: the same part of the run), unless the values set the windows too. Setting
        a sensor's ``noise_std`` drops its ``variance`` and the other way round (two spellings of
        one setting). The result is
        checked as :meth:`from_dict` does.

        Raises:
            StudyError: a path leads through a value that is not a table, or a value is invalid.
        """
        d = self.to_dict()
        explicit_windows = any(k in ("outputs", "outputs.windows") for k in values)
        for dotted, value in values.items():
            parts = dotted.split(".")
            node = d
            for i, part in enumerate(parts[:-1]):
                child = node.setdefault(part, {})
                if not isinstance(child, dict):
                    where = ".".join(parts[: i + 1])
                    raise StudyError(f"{dotted}: '{where}' is a value, not a table.")
                node = child
            node[parts[-1]] = _thaw(value.tolist() if isinstance(value, np.ndarray) else value)
            if parts[0] == "sensors" and parts[-1] in _SPELLINGS:
                node.pop(_SPELLINGS[parts[-1]], None)  # one setting, two spellings
        if not explicit_windows:
            _rescale_windows(d, self.duration)
        return Study.from_dict(d)

    def replace(self, **changes: Any) -> Study:
        """A copy with top-level fields replaced (``dataclasses.replace``), checked.

        A new duration rescales the metric windows, as in :meth:`with_values`.
        """
        d = {**self.to_dict(), **_thaw_sections(changes)}
        if "outputs" not in changes:
            _rescale_windows(d, self.duration)
        return Study.from_dict(d)

    # -- checks across sections -----------------------------------------------------------------
    def _check_consistency(self) -> None:
        c = self.controller
        if c.theta_nominal is not None and c.theta_nominal_scale != 1.0:
            raise StudyError(
                "controller.theta_nominal_scale: give theta_nominal or theta_nominal_scale, not "
                "both (scale theta_nominal yourself)."
            )
        if c.kind == "torque_sensing_backstepping" and self.sensors.tau is None:
            raise StudyError(
                "sensors.tau: controller kind 'torque_sensing_backstepping' reads the joint "
                "torque; add a [sensors.tau] table (an empty one is an exact sensor)."
            )
        if self.plant.kind == "mujoco" and self.mode == "continuous":
            raise StudyError(
                "plant.kind: a 'mujoco' plant runs in mode 'digital' only (continuous time "
                "integrates the plant's vector field with the controller's); set mode = "
                "\"digital\" or use plant kind 'pinocchio'."
            )
        if self.plant.kind == "mujoco" and self.integrator != "rk4":
            raise StudyError(
                f"integrator: {self.integrator!r} applies to plant kind 'pinocchio'; a 'mujoco' "
                "plant integrates itself (choose its method with plant.integrator)."
            )
        if self.mode == "continuous":
            channels = {"q": self.sensors.q, "q_dot": self.sensors.q_dot, "tau": self.sensors.tau}
            for name, channel in channels.items():
                if channel and _channel_is_modelled(channel):
                    raise StudyError(
                        f"sensors.{name}: mode 'continuous' uses exact measurements; use mode "
                        "'digital' to simulate noise, bias, quantisation or delay."
                    )
        if 1.0 / self.rate > self.duration:
            raise StudyError(
                f"rate: one control period (1 / {self.rate} s) is longer than the duration "
                f"({self.duration} s)."
            )
        self._check_size()
        for i, (t0, t1) in enumerate(self.outputs.windows or ()):
            if t1 > self.duration * (1.0 + 1e-12):
                raise StudyError(
                    f"outputs.windows[{i}]: [{t0:g}, {t1:g}] s ends after the run (duration "
                    f"{self.duration:g} s); a metric window lies within [0, duration]."
                )
        periods = self.duration * self.rate
        for name in ("q", "q_dot", "tau"):
            channel = getattr(self.sensors, name)
            delay = channel.get("delay", 0) if channel else 0
            if delay > periods:
                raise StudyError(
                    f"sensors.{name}.delay: {float(delay):.6g} samples is longer than the run "
                    f"({periods:.0f} control periods), so the controller would only ever see "
                    f"the first measurement; delays count control periods (2 = 2 ms at 1 kHz)."
                )

    def _check_size(self) -> None:
        from .simulate import MAX_PERIODS

        limit = MAX_PERIODS if self.max_periods is None else self.max_periods
        periods = self.duration * self.rate
        if periods > limit * (1.0 + 1e-12):
            raise StudyError(
                f"rate: {self.duration:g} s at {self.rate:g} Hz is {periods:.3g} control "
                f"periods, more than max_periods = {limit}; check the rate and the duration, "
                f"or set max_periods = {math.ceil(periods)} at the top of the study to run it."
            )

    @property
    def control_period(self) -> float:
        """T = 1 / rate [s]."""
        return 1.0 / self.rate

    def metric_windows(self) -> tuple[tuple[float, float], ...]:
        """The metric windows: ``outputs.windows`` or the whole run and its second half."""
        if self.outputs.windows is not None:
            return self.outputs.windows
        return ((0.0, self.duration), (0.5 * self.duration, self.duration))

    # -- objects --------------------------------------------------------------------------------
    def build(self) -> BuiltStudy:
        """Make the objects: ``arm, actuator, controller, trajectory, sensors, kwargs``.

        Raises:
            StudyError: a value that only the arm can check is wrong (a size, a gain that is not
                positive definite, an unknown joint or parameter name); the message names the
                key path and keeps the original reason.
        """
        from .arm import load_arm
        from .nonminimal import NonMinimalModel
        from .plant import Payload, Plant

        r = self.robot
        with _at("robot"):
            arm = load_arm(
                r.source,
                locked_joints=_thaw(r.locked_joints),
                gravity=r.gravity,
                armature=_thaw(r.armature),
            )
        with _at("actuator"):
            actuator = self._build_actuator(arm.n)
        with _at("robot"):
            model = NonMinimalModel(arm)
        controller = self._build_controller(model, actuator)
        with _at("trajectory"):
            trajectory = self._build_trajectory(arm, model)
        if trajectory.n != arm.n:
            raise StudyError(
                f"trajectory.parameters: the {self.trajectory.kind} reference has {trajectory.n} "
                f"joints; the arm '{arm.name}' has {arm.n}."
            )
        with _at("sensors"):
            sensors = self._build_sensors(arm.n)
        p = self.plant
        if p.kind == "mujoco":
            plant: Any = self._build_mujoco_plant(arm, actuator)
        else:
            with _at("plant"):
                payload = None if p.payload is None else Payload(**_thaw(p.payload))
                extra = {}
                if p.coulomb_velocity is not None:
                    extra["coulomb_velocity"] = p.coulomb_velocity
                plant = Plant(
                    arm,
                    actuator,
                    damping=_thaw(p.damping),
                    friction=_thaw(p.friction),
                    payload=payload,
                    **extra,
                )
        initial = {k: list(v) for k, v in self.initial.to_dict().items()}
        for key, value in initial.items():
            if len(value) != arm.n:
                raise StudyError(
                    f"initial.{key}: has {len(value)} entries; the arm '{arm.name}' has "
                    f"{arm.n} joints."
                )
        kwargs: dict[str, Any] = {
            "duration": self.duration,
            "control_period": self.control_period,
            "sensors": sensors if self.mode == "digital" else None,
            "initial_state": initial or None,
            "seed": self.seed,
            "substeps": self.substeps,
            "integrator": self.integrator,
            "mode": self.mode,
            "plant": plant,
        }
        if self.max_periods is not None:
            kwargs["max_periods"] = self.max_periods
        return BuiltStudy(arm, actuator, controller, trajectory, sensors, kwargs)

    def _build_mujoco_plant(self, arm: Arm, actuator: Actuator) -> Any:
        """The MuJoCo plant of ``[plant] kind = "mujoco"`` (MissingExtraError without MuJoCo)."""
        from .mujoco_plant import MujocoPlant, Table, _mujoco
        from .plant import Payload

        _mujoco()  # a missing extra is an ImportError with the install line, not a StudyError
        p = self.plant
        options = {
            key: getattr(p, key)
            for key in ("timestep", "integrator", "actuation", "limits", "meshes")
            if getattr(p, key) is not None
        }
        with _at("plant.payload"):
            payload = None if p.payload is None else Payload(**_thaw(p.payload))
        with _at("plant.table"):
            table = None if p.table is None else Table(**_thaw(p.table))
        with _at("plant"):
            return MujocoPlant(
                arm,
                actuator,
                damping=_thaw(p.damping),
                friction=_thaw(p.friction),
                payload=payload,
                table=table,
                **options,
            )

    def run(self, *, progress: bool | None = False) -> Result:
        """Build and simulate the study; the Result's settings get ``study`` = :meth:`to_dict`.

        Args:
            progress: a progress bar (see :func:`~adaptive_ctrl.simulate.simulate`).

        Raises:
            SimulationDiverged: the run diverged; its ``.result`` (the partial run) carries the
                study in its settings too.
        """
        from .exceptions import SimulationDiverged
        from .simulate import simulate

        arm, actuator, controller, trajectory, _, kwargs = self.build()
        truth = self._true_adapted(controller, kwargs["plant"])
        try:
            result = simulate(arm, actuator, controller, trajectory, progress=progress, **kwargs)
        except SimulationDiverged as err:
            if err.result is not None:
                err.result.settings["study"] = self.to_dict()
                if truth is not None:
                    err.result.settings["theta_true"] = truth
            raise
        if truth is not None:
            result.settings["theta_true"] = truth
        result.settings["study"] = json.loads(json.dumps(self.to_dict()))
        return result

    @staticmethod
    def _true_adapted(controller: Controller, plant: Any) -> dict[str, float] | None:
        """The true values of the adapted parameters (the plant's URDF), by name."""
        index = getattr(controller, "adapted_index", None)
        model = getattr(controller, "model", None)
        if index is None or model is None or getattr(plant, "payload", None) is not None:
            return None
        truth = model.true_parameters()
        return {model.parameter_names[i]: float(truth[i]) for i in index}

    def _build_actuator(self, n: int) -> Actuator:
        from .actuators import Actuator

        spec = self.actuator
        p = _thaw(spec.parameters)
        if spec.kind == "paper":
            return Actuator.paper(n)
        if spec.kind == "dc_motor":
            limit = p.pop("voltage_limit", None)
            return Actuator.dc_motor(**p, voltage_limit=limit, n=n)
        if spec.kind == "torque_source":
            return Actuator.torque_source(n, p["bandwidth"], u_max=p.get("u_max"))
        A, D = (np.atleast_2d(np.asarray(p[k], dtype=float)) for k in ("A", "D"))
        if A.shape == (1, 1) and n > 1:
            A = A[0, 0] * np.eye(n)
        if D.shape == (1, 1) and n > 1:
            D = D[0, 0] * np.eye(n)
        if A.shape == (1, n) and n > 1:
            A = np.diag(A[0])
        if D.shape == (1, n) and n > 1:
            D = np.diag(D[0])
        h = p.get("h")
        if h is not None and np.ndim(h) == 0:
            h = np.full(n, float(h))
        h_v = p.get("h_velocity")
        if h_v is not None and np.ndim(h_v) == 0:
            h_v = np.full(n, float(h_v))
        return Actuator(A, D, h, h_velocity=h_v, u_max=p.get("u_max"), name="matrix")

    def _build_controller(self, model: Any, actuator: Actuator) -> Controller:
        from .controllers.backstepping import (
            ObserverBacksteppingController,
            ObserverInitialState,
            TorqueSensingBacksteppingController,
        )
        from .gains import BacksteppingGains

        c = self.controller
        with _at("controller.theta_nominal"):
            theta = model.true_parameters() * c.theta_nominal_scale
            if c.theta_nominal is not None:
                theta = model.check_parameters(np.array(c.theta_nominal), "theta_nominal")
        gains = _thaw(c.gains)
        adapted = "masses" if c.adapted is None else _thaw(c.adapted)
        if c.kind in _BACKSTEPPING:
            cls = (
                ObserverBacksteppingController
                if c.kind == "observer_backstepping"
                else TorqueSensingBacksteppingController
            )
            initial = ObserverInitialState(**_thaw(c.initial))
            p = len(model.select(adapted)) if isinstance(adapted, str) else len(set(adapted))
            arm_name = model.arm.name
            sizes = {
                "q_hat": (model.n, f"one per joint of '{arm_name}'"),
                "v_hat": (model.dim, f"6 per body of '{arm_name}', 1 per rotor"),
                "tau_hat": (model.n, f"one per joint of '{arm_name}'"),
                "theta_hat": (p, "one per adapted parameter"),
            }
            for name, (size, what) in sizes.items():
                value = c.initial.get(name)
                if isinstance(value, tuple) and len(value) != size:
                    raise StudyError(
                        f"controller.initial.{name}: has {len(value)} entries; it needs {size} "
                        f"({what})."
                    )
            if gains:
                chosen = BacksteppingGains(**gains)
            else:
                with _at("controller.gain_rule"):
                    chosen = BacksteppingGains.for_arm(
                        model,
                        actuator,
                        theta_nominal=theta,
                        adapted=adapted,
                        control_period=1.0 / self.rate,
                        **_thaw(c.gain_rule),
                    )
            options = _thaw(c.options)
            bounds, total_mass = options.pop("bounds", None), options.pop("total_mass", None)
            if bounds is not None or total_mass is not None:
                from .physical import PhysicalSet

                with _at("controller.options"):
                    index = model.select(adapted)
                    extra = {} if total_mass is None else {"total_mass": total_mass}
                    if bounds is None:
                        options["physical"] = PhysicalSet(model, index, **extra)
                    else:
                        options["physical"] = PhysicalSet.relative(model, index, bounds, **extra)
            with _at("controller"), _at("controller.gains", gains=True):
                return cls(
                    model,
                    actuator,
                    chosen,
                    adapted=adapted,
                    theta_nominal=theta,
                    initial=initial,
                    **options,
                )
        from .controllers.baselines import ComputedTorque, PDGravity, SlotineLi

        with _at("controller"), _at("controller.gains", gains=True):
            if c.kind == "computed_torque":
                return ComputedTorque(model, actuator, gains["Kp"], gains["Kd"], theta_hat=theta)
            if c.kind == "pd_gravity":
                return PDGravity(model, actuator, gains["Kp"], gains["Kd"], theta_hat=theta)
            return SlotineLi(
                model,
                actuator,
                gains["K_D"],
                gains["Lambda"],
                gains["Gamma"],
                adapted=adapted,
                theta_hat=theta,
            )

    def _build_trajectory(self, arm: Arm, model: Any) -> Trajectory:
        from .trajectories import Hold, PaperTrajectory, Sinusoids, SplineTrajectory, random_spline

        spec = self.trajectory
        p = _thaw(spec.parameters)
        if spec.kind == "fourier":
            from .excitation import exciting_trajectory

            p.setdefault("seed", self.seed)
            trajectory, _ = exciting_trajectory(model, **p)
            return trajectory
        if spec.kind == "paper":
            if arm.n != 2:
                raise StudyError(
                    f"trajectory.kind: 'paper' is eq. (51) for 2 joints; the arm '{arm.name}' has "
                    f"{arm.n}. Use sinusoids, spline, random_spline or hold."
                )
            return PaperTrajectory()
        if spec.kind == "sinusoids":
            return Sinusoids(p["offset"], p["amplitude"], p["frequency"], p.get("phase", 0.0))
        if spec.kind == "spline":
            return SplineTrajectory(p["times"], p["waypoints"], boundary=p.get("boundary", "zero"))
        if spec.kind == "hold":
            q = np.asarray(p["q"], dtype=float)
            if q.ndim == 1 and q.shape != (arm.n,):
                raise StudyError(
                    f"trajectory.parameters.q: has {q.shape[0]} entries; the arm '{arm.name}' has "
                    f"{arm.n} joints."
                )
            return Hold(np.broadcast_to(q, (arm.n,)))
        return random_spline(
            arm.n,
            p.get("lower", arm.lower),
            p.get("upper", arm.upper),
            duration=p.get("duration", self.duration),
            n_waypoints=p.get("n_waypoints", 5),
            rng=p.get("seed", self.seed),
            margin=p.get("margin", 0.1),
            boundary=p.get("boundary", "zero"),
        )

    def _build_sensors(self, n: int) -> Sensors:
        from .sensors import Channel, Sensors

        def channel(spec: Mapping[str, Any] | None) -> Channel | None:
            if spec is None:
                return None
            kw = _thaw(spec)
            if "variance" in kw:
                return Channel.from_variance(kw.pop("variance"), **kw)
            return Channel(**kw)

        s = self.sensors
        return Sensors(channel(s.q), channel(s.q_dot), channel(s.tau), seed=self.seed, n=n)

    def __repr__(self) -> str:
        return (
            f"Study({self.name!r}: {self.robot.source}, {self.controller.kind}, "
            f"{self.trajectory.kind} trajectory, {self.duration:g} s at {self.rate:g} Hz, "
            f"seed {self.seed})"
        )


def _thaw_sections(changes: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in changes.items():
        out[key] = value.to_dict() if hasattr(value, "to_dict") else value
    return out


def _channel_is_modelled(channel: Mapping[str, Any]) -> bool:
    """Whether a channel table changes the signal (noise, bias, quantisation or delay)."""
    for key, value in channel.items():
        if key == "bias_time":
            continue
        if key == "resolution" or np.any(np.asarray(value, dtype=float) != 0.0):
            return True
    return False


class _at:  # noqa: N801  (a context manager used like a function)
    """Re-raise a package error inside a ``with`` block as a StudyError at a key path.

    With ``gains=True``, a GainError that names a gain ("gain K_s ...") is placed at
    ``<path>.<name>``.
    """

    def __init__(self, path: str, *, gains: bool = False) -> None:
        self.path = path
        self.gains = gains

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> Literal[False]:
        if exc is None or isinstance(exc, StudyError):
            return False
        if not isinstance(exc, AdaptiveCtrlError):
            return False
        if self.gains:
            from .exceptions import GainError

            match = re.match(r"gain (\w+)", str(exc))
            if not isinstance(exc, GainError) or match is None:
                return False
            path = f"{self.path}.{match.group(1)}"
        else:
            path = self.path
        raise StudyError(f"{path}: {exc}") from exc


# ---------------------------------------------------------------------------------------------
# TOML writing (the subset a study uses)
# ---------------------------------------------------------------------------------------------


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise StudyError(f"cannot write {value!r} to TOML.")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml(d: Mapping[str, Any], prefix: str = "") -> str:
    lines = []
    tables = []
    for key, value in d.items():
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{_toml_key(key)} = {_toml_value(value)}")
    out = ""
    if prefix and (lines or not tables):
        out += f"[{prefix}]\n"
    if lines:
        out += "\n".join(lines) + "\n"
    for key, value in tables:
        name = f"{prefix}.{_toml_key(key)}" if prefix else _toml_key(key)
        out += ("\n" if out else "") + _toml(value, name)
    return out


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write a file atomically: to a temporary file beside it, then ``os.replace``.

    A crash leaves the old file or the new one, never half of one.

    Args:
        path: the file.
        data: text (written as UTF-8) or bytes.

    Returns:
        The path written.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode() if isinstance(data, str) else data
    return write_atomically(target, lambda fh: fh.write(payload))


# ---------------------------------------------------------------------------------------------
# The paper's study
# ---------------------------------------------------------------------------------------------

#: The paper's initial joint angles q(0) [rad] (Section V).
PAPER_Q0 = (1.6 - math.pi / 4, 1.0 - math.pi / 6)


def paper_study(
    controller: str = "a",
    *,
    noisy: bool = True,
    seed: int = 0,
    duration: float = 10.0,
    rate: float = 1000.0,
) -> Study:
    """The paper's Section V as a study (design note, section 8).

    The 2-DOF arm ``paper_2dof``, the actuator A = -20 pi I, D = 100 I, the reference (51), the
    gains :meth:`~adaptive_ctrl.gains.BacksteppingGains.paper`, the initial estimates
    :meth:`~adaptive_ctrl.controllers.backstepping.ObserverInitialState.paper`, the plant
    starting at q(0) = [1.6 - pi/4, 1 - pi/6], q_dot(0) = 0, tau(0) = 0, and the masses adapted
    (theta_nominal = the true values, so only the masses are uncertain).

    Both controllers run with the same torque sensor fitted: noise of variance 0.05 (N m)^2 and a
    0.5 N m step from t = 3 s if ``noisy``, else an exact one. Controller (a) never reads it.

    Args:
        controller: ``"a"`` (torque observer, :class:`ObserverBacksteppingController`) or
            ``"b"`` (torque sensor, :class:`TorqueSensingBacksteppingController`).
        noisy: the paper's noisy, faulty torque sensor; ``False`` for an exact one.
        seed: the noise seed.
        duration: length [s].
        rate: control rate [Hz].

    Raises:
        StudyError: an unknown controller letter.
    """
    kinds = {"a": "observer_backstepping", "b": "torque_sensing_backstepping"}
    if controller not in kinds:
        raise StudyError(f"controller: unknown value {controller!r}; allowed values: a, b.")
    from .controllers.backstepping import ObserverInitialState
    from .gains import BacksteppingGains

    gains = {k: v for k, v in BacksteppingGains.paper().to_dict().items() if v is not None}
    init = dataclasses.asdict(ObserverInitialState.paper())
    tau = {"variance": 0.05, "bias_step": 0.5, "bias_time": 3.0} if noisy else {}
    label = "torque observer" if controller == "a" else "torque sensor"
    sensor = "noisy, faulty torque sensor" if noisy else "exact torque sensor"
    return Study.from_dict(
        {
            "name": f"paper_{controller}" + ("" if noisy else "_clean"),
            "description": f"The paper's Section V, controller ({controller}) ({label}), {sensor}.",
            "duration": duration,
            "rate": rate,
            "seed": seed,
            "substeps": 1,
            "robot": {"source": "paper_2dof"},
            "actuator": {"kind": "paper"},
            "controller": {
                "kind": kinds[controller],
                "adapted": "masses",
                "gains": gains,
                "initial": {k: v for k, v in init.items() if v is not None},
                "options": {"observer": "paper", "friction": "none"},
            },
            "trajectory": {"kind": "paper"},
            "sensors": {"tau": tau},
            "initial": {"q": list(PAPER_Q0), "q_dot": [0.0, 0.0], "tau": [0.0, 0.0]},
        }
    )


# ---------------------------------------------------------------------------------------------
# The paper's comparison table
# ---------------------------------------------------------------------------------------------


def _used_torque_error(result: Result) -> np.ndarray | None:
    """The torque the controller used minus the true one: tau_hat - tau (a), tau_m - tau (b)."""
    for name in ("tau_hat", "tau_m"):
        value = result.signals.get(name)
        if value is not None and value.shape == result.tau.shape:
            return value - result.tau
    return None


def summary_metrics(result: Result, window: tuple[float | None, float | None]) -> dict[str, Any]:
    """The figures the paper's comparison and the sweeps report, over a window, as JSON values.

    ``rms_e_q_norm``, ``rms_e_q`` (per joint), ``max_e_q_norm``, ``max_e_q`` [rad]; the RMS
    error of the torque the controller uses, ``rms_torque_error_norm`` and per joint (tau_hat -
    tau for (a), the sensor's tau_m - tau for (b), ``None`` for controllers that use neither)
    [N m]; ``rms_u_norm``, ``rms_u``; ``chatter_total`` and ``chatter`` (total variation of u
    per second) [unit of u / s]; ``max_abs_u``, the peak input max_t max_i |u_i| [unit of u];
    the ``window`` actually covered [s].
    """
    m = result.metrics(window=window)
    lo, hi = m["window"]
    mask = (result.t >= lo) & (result.t <= hi)
    err = _used_torque_error(result)
    torque = None if err is None else err[mask]
    return {
        "rms_e_q_norm": m["rms_e_q_norm"],
        "rms_e_q": np.asarray(m["rms_e_q"]).tolist(),
        "max_e_q_norm": m["max_e_q_norm"],
        "max_e_q": np.asarray(m["max_e_q"]).tolist(),
        "rms_torque_error_norm": (
            None if torque is None else float(np.sqrt(np.mean(np.sum(torque**2, axis=1))))
        ),
        "rms_torque_error": (
            None if torque is None else np.sqrt(np.mean(torque**2, axis=0)).tolist()
        ),
        "rms_u_norm": float(np.sqrt(np.sum(np.asarray(m["rms_u"]) ** 2))),
        "rms_u": np.asarray(m["rms_u"]).tolist(),
        "chatter_total": float(np.sum(m["chatter"])),
        "chatter": np.asarray(m["chatter"]).tolist(),
        "max_abs_u": float(np.max(np.abs(result.u[mask]))) if np.any(mask) else float("nan"),
        "window": list(m["window"]),
    }


def parameter_metrics(result: Result) -> dict[str, Any] | None:
    """How far the adapted parameters ended from the truth, as JSON values (``None`` if unknown).

    Needs a run of :meth:`Study.run` with an adaptive controller (its settings hold
    ``theta_true``, the plant's URDF values of the adapted parameters) and the logged
    ``theta_hat``. Per parameter: ``true``, ``final`` and ``relative_error`` = |final - true| /
    |true|; ``max_relative_error`` and ``rms_relative_error`` over them; ``adaptation``: the law
    and how often and how far the projection acted.
    """
    truth = result.settings.get("theta_true")
    theta = result.signals.get("theta_hat")
    if not truth or theta is None or len(result) == 0:
        return None
    true = np.array(list(truth.values()), dtype=float)
    final = np.asarray(theta[-1], dtype=float)
    if final.shape != true.shape:
        return None
    rel = np.abs(final - true) / np.maximum(np.abs(true), 1e-12)
    return {
        "parameters": {
            name: {"true": float(t), "final": float(f), "relative_error": float(r)}
            for name, t, f, r in zip(truth, true, final, rel, strict=True)
        },
        "max_relative_error": float(rel.max()),
        "rms_relative_error": float(np.sqrt(np.mean(rel**2))),
        "adaptation": result.settings.get("adaptation"),
    }


#: Rows of the table: key, label, unit, compare (b)/(a).
_TABLE_ROWS = (
    ("rms_e_q_norm", "RMS tracking error ‖e_q‖", "rad"),
    ("max_e_q_norm", "max tracking error ‖e_q‖", "rad"),
    (
        "rms_torque_error_norm",
        "RMS error of the torque used (τ̂ − τ for (a), τ_m − τ for (b))",
        "N m",
    ),
    ("rms_u_norm", "RMS control input ‖u‖", "unit of u"),
    ("chatter_total", "chatter: total variation of u per second, summed over joints", "u/s"),
)


def identical_runs(first: Result, second: Result, *, ignore: Sequence[str] = ()) -> list[str]:
    """The names of the arrays that differ (bit for bit) between two runs; [] if none.

    The measured torque ``meas_tau`` and the signal ``tau_m`` (the sensor's reading) are
    compared too unless listed in ``ignore``.
    """
    differ = []
    a = dict(first.arrays())
    b = dict(second.arrays())
    for name in sorted(set(a) | set(b)):
        if name in ignore:
            continue
        if name not in a or name not in b or not np.array_equal(a[name], b[name], equal_nan=True):
            differ.append(name)
    return differ


def compare_paper(
    result_a: Result,
    result_b: Result,
    *,
    result_a_clean: Result | None = None,
    windows: Sequence[tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """The paper's comparison of controllers (a) and (b), as a JSON-ready dict.

    For each window: the RMS and max tracking error, the RMS error of the torque each controller
    uses (tau_hat - tau for (a), the sensor's tau_m - tau for (b)), the RMS input, the chatter
    (total variation of u per second), and the ratios (b)/(a). Also the final theta_hat of each,
    and, given a run of (a) with an exact torque sensor, whether (a)'s run is bit-for-bit the
    same without the sensor's noise and fault.

    Args:
        result_a: controller (a) with the noisy, faulty sensor.
        result_b: controller (b) with the same sensor.
        result_a_clean: controller (a) with an exact sensor, or ``None``.
        windows: time windows [s]; default the whole run and its second half.
    """
    t_end = float(min(result_a.t[-1], result_b.t[-1]))
    if windows is None:
        windows = ((0.0, t_end), (0.5 * t_end, t_end))
    out: dict[str, Any] = {"windows": {}}
    for window in windows:
        label = f"[{window[0]:g}, {window[1]:g}] s"
        a, b = summary_metrics(result_a, window), summary_metrics(result_b, window)
        ratio = {}
        for key, _, _ in _TABLE_ROWS:
            va, vb = a[key], b[key]
            ratio[key] = None if va is None or vb is None or va == 0 else vb / va
        out["windows"][label] = {"window": list(window), "a": a, "b": b, "b_over_a": ratio}
    theta = {}
    for name, result in (("a", result_a), ("b", result_b)):
        value = result.signals.get("theta_hat")
        theta[name] = None if value is None else np.asarray(value[-1]).tolist()
    out["theta_hat_final"] = theta
    out["theta_true"] = _theta_true(result_a)
    if result_a_clean is not None:
        differ = identical_runs(result_a, result_a_clean, ignore=("meas_tau",))
        out["a_identical_without_noise"] = not differ
        out["a_arrays_that_differ"] = differ
    return out


def _theta_true(result: Result) -> list[float] | None:
    study = result.settings.get("study")
    if not study:
        return None
    try:
        from .arm import load_arm
        from .nonminimal import NonMinimalModel

        s = Study.from_dict(study)
        arm = load_arm(s.robot.source, locked_joints=_thaw(s.robot.locked_joints))
        model = NonMinimalModel(arm)
        adapted = "masses" if s.controller.adapted is None else _thaw(s.controller.adapted)
        return model.true_parameters()[model.select(adapted)].tolist()
    except AdaptiveCtrlError:
        return None


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    return f"{value:.4g}"


def paper_table_markdown(comparison: Mapping[str, Any]) -> str:
    """The comparison of :func:`compare_paper` as a Markdown table (one block per window)."""
    lines = []
    for label, block in comparison["windows"].items():
        lines.append(f"**Window {label}**")
        lines.append("")
        lines.append("| metric | unit | (a) observer | (b) sensor | (b)/(a) |")
        lines.append("| --- | --- | ---: | ---: | ---: |")
        for key, name, unit in _TABLE_ROWS:
            a, b, r = block["a"][key], block["b"][key], block["b_over_a"][key]
            lines.append(f"| {name} | {unit} | {_fmt(a)} | {_fmt(b)} | {_fmt(r)} |")
        per_joint = ", ".join(
            f"e_q{j + 1}: {_fmt(x)} / {_fmt(y)}"
            for j, (x, y) in enumerate(
                zip(block["a"]["rms_e_q"], block["b"]["rms_e_q"], strict=True)
            )
        )
        lines.append("")
        lines.append(f"Per joint RMS tracking error (a) / (b) [rad]: {per_joint}.")
        lines.append("")
    theta = comparison["theta_hat_final"]
    true = comparison.get("theta_true")
    lines.append(
        "Final theta_hat (masses [kg]): (a) "
        + _vec(theta["a"])
        + ", (b) "
        + _vec(theta["b"])
        + ("" if true is None else f", true {_vec(true)}")
        + "."
    )
    if "a_identical_without_noise" in comparison:
        same = comparison["a_identical_without_noise"]
        lines.append("")
        lines.append(
            "Controller (a) with and without the sensor noise and fault: "
            + (
                "identical, bit for bit (q, q_dot, tau, u and every logged signal)."
                if same
                else f"DIFFERENT ({', '.join(comparison['a_arrays_that_differ'])})."
            )
        )
    return "\n".join(lines) + "\n"


def _vec(values: Sequence[float] | None) -> str:
    if values is None:
        return "n/a"
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def iter_flat_metrics(metrics: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(name, scalar) pairs of a metrics dict: a vector gives ``name[0]``, ``name[1]``, ...

    ``None`` gives NaN; strings are skipped.
    """
    for key, value in metrics.items():
        if isinstance(value, str):
            continue
        if value is None:
            yield f"{prefix}{key}", math.nan
            continue
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            yield f"{prefix}{key}", float(arr)
        else:
            for i, v in enumerate(arr.ravel()):
                yield f"{prefix}{key}[{i}]", float(v)
