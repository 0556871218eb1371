"""A study: the whole description of one run, validated, serialisable and buildable.

A :class:`Study` holds everything :func:`~adaptive_ctrl.sim.simulate` needs, as plain values:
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

    [uncertainty]            # optional: what adaptive-ctrl margins explores (not simulated
    bandwidth = [0.7, 1.3]   # by a run); an empty table is a typical real arm

Every key is checked (the sections are the pydantic models of :mod:`adaptive_ctrl.studies.schema`):
an unknown key or a bad value raises :class:`~adaptive_ctrl.exceptions.StudyError` naming its
dotted path (``controller.gains.K_s``) and what is allowed. :func:`study_json_schema` is the JSON
Schema of a study file (``adaptive-ctrl schema``). The bundled studies are in
:mod:`~adaptive_ctrl.studies.presets`, the metrics of a run in :mod:`~adaptive_ctrl.studies.tables`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import tomllib
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
import tomli_w

from .. import _files
from ..exceptions import AdaptiveCtrlError, StudyError
from .schema import (
    FORMAT,
    ActuatorSpec,
    ControllerSpec,
    InitialSpec,
    MujocoPlantSpec,
    OutputsSpec,
    PinocchioPlantSpec,
    PlantSpec,
    RobotSpec,
    SensorsSpec,
    StudyModel,
    Table,
    TrajectorySpec,
    UncertaintySpec,
    plain,
    study_json_schema,
)

if TYPE_CHECKING:  # pragma: no cover
    from ..control.base import Controller
    from ..model.actuators import Actuator
    from ..model.arm import Arm
    from ..sim.results import Result
    from ..sim.sensors import Sensors
    from ..sim.trajectories import Trajectory
    from ..sim.uncertainty import Perturbation

__all__ = [
    "ActuatorSpec",
    "BuiltStudy",
    "MujocoPlantSpec",
    "PinocchioPlantSpec",
    "ControllerSpec",
    "InitialSpec",
    "OutputsSpec",
    "PlantSpec",
    "RobotSpec",
    "SensorsSpec",
    "Study",
    "TrajectorySpec",
    "UncertaintySpec",
    "study_json_schema",
    "write_atomic",
]


class BuiltStudy(NamedTuple):
    """The objects of a study: unpack as ``arm, actuator, controller, trajectory, sensors, kwargs``.

    ``kwargs`` holds the keyword arguments of :func:`~adaptive_ctrl.sim.simulate` (timing,
    seed, mode, initial state, plant, and the same ``sensors``), so that
    ``simulate(arm, actuator, controller, trajectory, **kwargs)`` runs the study.
    """

    arm: Arm
    actuator: Actuator
    controller: Controller
    trajectory: Trajectory
    sensors: Sensors
    kwargs: dict[str, Any]


_SECTIONS = (
    "robot",
    "actuator",
    "controller",
    "trajectory",
    "sensors",
    "initial",
    "plant",
    "outputs",
)
_SCALARS = (
    "name", "description", "duration", "rate", "seed", "mode", "substeps", "integrator",
    "max_periods", "max_state",
)  # fmt: skip
_BACKSTEPPING = ("observer_backstepping", "torque_sensing_backstepping")

#: The two spellings of a channel's noise level.
_SPELLINGS = {"noise_std": "variance", "variance": "noise_std"}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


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


def _keep_time_scale(d: dict[str, Any], old: Study) -> None:
    """Pin a random spline that spans the run to ``old``'s duration when ``d`` has another.

    A random spline's waypoints are spread over its ``duration``, by default the run's: without
    this, a shorter run would be a faster motion, not the start of the same one.
    """
    spec = old.trajectory
    if spec.kind != "random_spline" or "duration" in spec.parameters:
        return
    if d.get("duration", old.duration) == old.duration:
        return
    trajectory = d.get("trajectory")
    if isinstance(trajectory, dict) and trajectory.get("kind") == "random_spline":
        parameters = trajectory.setdefault("parameters", {})
        if isinstance(parameters, dict):
            parameters.setdefault("duration", old.duration)


def _urdf_path(value: str, study_file: Path, key: str) -> str:
    """A URDF path of a study file, absolute: relative to the file's folder, else to the cwd."""
    if not value.lower().endswith(".urdf") or Path(value).is_absolute():
        return value
    places = [study_file.parent / value, Path.cwd() / value]
    for place in places:
        if place.is_file():
            return str(place.resolve())
    beside, here = os.path.abspath(places[0]), places[1]
    looked = (
        f"'{beside}' (next to the study file, in the current folder)"
        if os.path.normpath(beside) == os.path.normpath(here)
        else f"'{beside}' (next to the study file) and '{here}' (the current folder)"
    )
    raise StudyError(
        f"{study_file}: {key}: the URDF file {value!r} is not found; looked for {looked}. "
        "Give a path relative to the study file, or an absolute one."
    )


class Study(StudyModel):
    """One run, described by values: robot, actuator, controller, trajectory, sensors, timing.

    Build one with :meth:`from_toml`, :meth:`from_dict`, :func:`paper_study` or the constructor
    (whose defaults are the paper's arm, actuator and reference under controller (a) with
    default gains). :meth:`build` makes the objects, :meth:`run` simulates. A study is a frozen
    pydantic model (its fields and sections are in :mod:`adaptive_ctrl.studies.schema`): equal
    studies compare and hash equal, and every constructor checks its values.

    Attributes:
        name: a label (file names, plots).
        description: free text.
        robot, actuator, controller, trajectory, sensors, initial, plant, outputs: the sections.
        uncertainty: the uncertainty set ``adaptive-ctrl margins`` explores, or ``None``.
        duration: length of the run [s].
        rate: control rate 1 / T [Hz].
        seed: the sensor-noise seed (and the random-spline seed unless it has its own).
        mode: ``"digital"`` (sampled-data loop) or ``"continuous"``.
        substeps: plant RK4 steps per control period; ``None`` (the default) lets
            :func:`~adaptive_ctrl.sim.simulate` choose (1 unless the actuator is faster).
        integrator: ``"rk4"`` or ``"solve_ivp"``.
        max_periods: the largest number of control periods (duration x rate) the study may
            have; ``None`` (the default) is :data:`adaptive_ctrl.sim.simulator.MAX_PERIODS`
            (500 000). A larger study is refused unless it raises this.
        max_state: the divergence bound of :func:`~adaptive_ctrl.sim.simulate` on every entry
            of the plant state; ``None`` (the default) is simulate's (1e6).
    """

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
        if "format" in d and d["format"] != FORMAT:
            raise StudyError(f"format: expected {FORMAT!r}, got {d['format']!r}.")
        return cls(**{str(k): v for k, v in d.items() if k != "format"})

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> Study:
        """Read a study file.

        A relative URDF path (``robot.source``, ``plant.urdf``) is looked up next to the file,
        then in the current folder, and kept as the absolute path of the file found: the study
        (and the ``study.toml`` that ``adaptive-ctrl run`` saves) then runs from any folder.

        Raises:
            StudyError: the file cannot be read or parsed, its content is invalid (the message
                names the file and the key path), or a relative URDF path is in neither place.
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
        for section, key in (("robot", "source"), ("plant", "urdf")):
            table = data.get(section)
            if isinstance(table, dict) and isinstance(table.get(key), str):
                table[key] = _urdf_path(table[key], path, f"{section}.{key}")
        try:
            return cls.from_dict(data)
        except StudyError as err:
            raise StudyError(f"{path}: {err}") from None

    def to_dict(self) -> dict[str, Any]:
        """The study as plain values (lists, dicts, numbers, strings); ``from_dict`` inverts it."""
        out: dict[str, Any] = {"format": FORMAT}
        for key in _SCALARS:
            if getattr(self, key) is not None:  # None: the simulator's choice
                out[key] = getattr(self, key)
        for key in _SECTIONS:
            out[key] = getattr(self, key).to_dict()
        if self.uncertainty is not None:  # absent: no uncertainty set (an empty one: typical)
            out["uncertainty"] = self.uncertainty.to_dict()
        return out

    def to_toml(self) -> str:
        """The study as the text of a TOML file; ``from_toml`` reads it back unchanged."""
        return tomli_w.dumps(self.to_dict())

    def key(self) -> str:
        """A stable hash of the study's settings (16 hex digits), for file names and caches."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def with_values(self, values: Mapping[str, Any]) -> Study:
        """A copy with values set at dotted key paths, e.g. ``{"sensors.tau.noise_std": 0.1}``.

        Missing tables on the way are created. A new ``duration`` rescales the metric windows
        ``outputs.windows`` by new / old duration (a window [1, 2] of a 2 s run becomes [0.5, 1]
        of a 1 s run: the same part of the run), unless the values set the windows too. It keeps
        the reference's time scale: a random spline that spans the run (no
        ``trajectory.parameters.duration``) keeps the old duration, so that a shorter run is the
        start of the same motion and a longer one holds its last waypoint. Setting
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
            node[parts[-1]] = plain(value.tolist() if isinstance(value, np.ndarray) else value)
            if parts[0] == "sensors" and parts[-1] in _SPELLINGS:
                node.pop(_SPELLINGS[parts[-1]], None)  # one setting, two spellings
        if not explicit_windows:
            _rescale_windows(d, self.duration)
        _keep_time_scale(d, self)
        return Study.from_dict(d)

    def replace(self, **changes: Any) -> Study:
        """A copy with top-level fields replaced (``dataclasses.replace``), checked.

        A new duration rescales the metric windows and keeps a random spline's time scale, as
        in :meth:`with_values`.
        """
        d = {**self.to_dict(), **_thaw_sections(changes)}
        if "outputs" not in changes:
            _rescale_windows(d, self.duration)
        _keep_time_scale(d, self)
        return Study.from_dict(d)

    @property
    def control_period(self) -> float:
        """T = 1 / rate [s]."""
        return 1.0 / self.rate

    def missed_events(self) -> tuple[str, ...]:
        """The events the study sets at or after the end of its run, which never happen.

        One sentence per event, starting with its key path: a sensor's bias step
        (``sensors.tau.bias_time``) or the plant's payload (``plant.payload.time``).
        """
        late = []
        for name in ("q", "q_dot", "tau"):
            channel = getattr(self.sensors, name)
            if not channel or "bias_time" not in channel:
                continue
            step = np.asarray(channel.get("bias_step", 0.0), dtype=float)
            if np.any(step != 0.0) and channel["bias_time"] >= self.duration:
                late.append((f"sensors.{name}.bias_time", channel["bias_time"], "bias step"))
        payload = getattr(self.plant, "payload", None)
        if payload and payload.get("time", 0.0) >= self.duration:
            late.append(("plant.payload.time", payload["time"], "payload"))
        return tuple(
            f"{key}: the {what} at {t:g} s is at or after the end of the run ({self.duration:g} "
            "s), so it never happens; run longer or move it earlier."
            for key, t, what in late
        )

    def metric_windows(self) -> tuple[tuple[float, float], ...]:
        """The metric windows: ``outputs.windows`` or the whole run and its second half."""
        if self.outputs.windows is not None:
            return self.outputs.windows
        return ((0.0, self.duration), (0.5 * self.duration, self.duration))

    # -- objects --------------------------------------------------------------------------------
    def build(self, *, perturbation: Perturbation | None = None) -> BuiltStudy:
        """Make the objects: ``arm, actuator, controller, trajectory, sensors, kwargs``.

        Args:
            perturbation: a true system that differs from the study's (see
                :class:`~adaptive_ctrl.sim.Perturbation`): the plant and the sensors become
                ``perturbation.apply(...)`` of the study's own (its plant's damping, friction
                and URDF scaled, its sensors' noise and delay added to), and the returned
                ``actuator`` is the plant's (the true one: ``controller.actuator`` keeps the
                believed one); the controller and the reference stay the study's. ``None``:
                the study as given.

        Raises:
            StudyError: a value that only the arm can check is wrong (a size, a gain that is not
                positive definite, an unknown joint or parameter name); the message names the
                key path and keeps the original reason.
        """
        from ..model.arm import load_arm
        from ..model.nonminimal import NonMinimalModel
        from ..sim.plant import Payload, Plant

        r = self.robot
        with _at("robot"):
            arm = load_arm(
                r.source, gravity=r.gravity, armature=plain(r.armature), **r.load_options()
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
        true_arm = self._plant_arm(arm)
        if p.kind == "mujoco":
            plant: Any = self._build_mujoco_plant(true_arm, actuator)
        else:
            with _at("plant"):
                payload = None if p.payload is None else Payload(**plain(p.payload))
                extra = {}
                if p.coulomb_velocity is not None:
                    extra["coulomb_velocity"] = p.coulomb_velocity
                plant = Plant(
                    true_arm,
                    actuator,
                    damping=plain(p.damping),
                    friction=plain(p.friction),
                    payload=payload,
                    **extra,
                )
        if perturbation is not None:
            plant, sensors = self._perturbed(perturbation, true_arm, actuator, sensors)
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
        if self.max_state is not None:
            kwargs["max_state"] = self.max_state
        if perturbation is not None:  # simulate's actuator is the plant's: the true one
            actuator = plant.actuator
        return BuiltStudy(arm, actuator, controller, trajectory, sensors, kwargs)

    def _perturbed(
        self, perturbation: Perturbation, arm: Arm, actuator: Actuator, sensors: Sensors
    ) -> tuple[Any, Sensors]:
        """The plant and sensors of :meth:`build` under a perturbation."""
        p = self.plant
        if not isinstance(p, PinocchioPlantSpec):
            raise StudyError(
                f"plant.kind: a perturbation is applied to the built-in plant ('pinocchio'); "
                f"this study's plant is {p.kind!r}."
            )
        if self.mode != "digital":
            raise StudyError(
                "mode: a perturbation (sensor noise, quantisation, delay) needs mode 'digital'."
            )
        if p.payload is not None and perturbation.payload > 0.0:
            raise StudyError(
                "plant.payload: the study has a payload of its own and the perturbation adds "
                "another; the plant takes one (set the perturbation's payload to 0)."
            )
        with _at("plant"):
            plant, perturbed = perturbation.apply(
                arm,
                actuator,
                seed=self.seed,
                sensors=sensors,
                damping=plain(p.damping),
                friction=plain(p.friction),
                coulomb_velocity=p.coulomb_velocity,
            )
            if p.payload is not None:  # the study's own payload stays
                from ..sim.plant import Payload, Plant

                plant = Plant(
                    arm,
                    plant.actuator,
                    damping=plant.damping,
                    friction=plant.friction,
                    coulomb_velocity=plant.coulomb_velocity,
                    payload=Payload(**plain(p.payload)),
                )
        return plant, perturbed

    def _plant_arm(self, arm: Arm) -> Arm:
        """The true arm: ``arm`` itself, or the one of ``plant.urdf`` with the same joints."""
        if self.plant.urdf is None:
            return arm
        from ..model.arm import load_arm

        with _at("plant.urdf"):  # a URDF holds no gravity, armature or locks: the robot's
            true_arm = load_arm(
                self.plant.urdf,
                locked_joints=dict(arm.locked_joints),
                gravity=arm.gravity.tolist(),
                repair_inertia=self.robot.repair_inertia,
            )
        if list(true_arm.joint_names) != list(arm.joint_names):
            raise StudyError(
                f"plant.urdf: {self.plant.urdf!r} has the joints {list(true_arm.joint_names)}; "
                f"the robot '{arm.name}' has {list(arm.joint_names)}. The plant's URDF must "
                "have the robot's joints (a copy with other masses or a payload link, as "
                "adaptive-ctrl modify-urdf writes)."
            )
        if np.any(arm.armature != true_arm.armature):
            with _at("plant.urdf"):
                true_arm = load_arm(
                    self.plant.urdf,
                    locked_joints=dict(arm.locked_joints),
                    gravity=arm.gravity.tolist(),
                    armature=arm.armature.tolist(),
                    repair_inertia=self.robot.repair_inertia,
                )
        return true_arm

    def _build_mujoco_plant(self, arm: Arm, actuator: Actuator) -> Any:
        """The MuJoCo plant of ``[plant] kind = "mujoco"`` (MissingExtraError without MuJoCo)."""
        from ..sim.mujoco_plant import MujocoPlant, Table, _mujoco
        from ..sim.plant import Payload

        _mujoco()  # a missing extra is an ImportError with the install line, not a StudyError
        p = self.plant
        assert isinstance(p, MujocoPlantSpec)
        options = {
            key: getattr(p, key)
            for key in ("timestep", "integrator", "actuation", "limits", "meshes")
            if getattr(p, key) is not None
        }
        with _at("plant.payload"):
            payload = None if p.payload is None else Payload(**plain(p.payload))
        with _at("plant.table"):
            table = None if p.table is None else Table(**plain(p.table))
        with _at("plant"):
            return MujocoPlant(
                arm,
                actuator,
                damping=plain(p.damping),
                friction=plain(p.friction),
                payload=payload,
                table=table,
                **options,
            )

    def run(
        self, *, progress: bool | None = None, perturbation: Perturbation | None = None
    ) -> Result:
        """Build and simulate the study; the Result's settings get ``study`` = :meth:`to_dict`.

        Args:
            progress: a progress bar (see :func:`~adaptive_ctrl.sim.simulate`).
            perturbation: simulate a true system that differs from the study's (see
                :meth:`build`); the Result's settings get ``perturbation`` too.

        Raises:
            SimulationDiverged: the run diverged; its ``.result`` (the partial run) carries the
                study in its settings too.
        """
        from ..exceptions import SimulationDiverged
        from ..sim.simulator import simulate

        arm, actuator, controller, trajectory, _, kwargs = self.build(perturbation=perturbation)
        truth = self._true_adapted(controller, kwargs["plant"])
        extra = {} if perturbation is None else {"perturbation": perturbation.to_dict()}
        try:
            result = simulate(arm, actuator, controller, trajectory, progress=progress, **kwargs)
        except SimulationDiverged as err:
            if err.result is not None:
                err.result.settings["study"] = self.to_dict()
                err.result.settings.update(extra)
                if truth is not None:
                    err.result.settings["theta_true"] = truth
            raise
        if truth is not None:
            result.settings["theta_true"] = truth
        result.settings["study"] = json.loads(json.dumps(self.to_dict()))
        result.settings.update(extra)
        return result

    @staticmethod
    def _true_adapted(controller: Controller, plant: Any) -> dict[str, float] | None:
        """The true values of the adapted parameters (the plant's URDF), by name."""
        index = getattr(controller, "adapted_index", None)
        model = getattr(controller, "model", None)
        if index is None or model is None or getattr(plant, "payload", None) is not None:
            return None
        true_arm = getattr(plant, "arm", None)
        if true_arm is not None and true_arm is not model.arm:
            from ..model.nonminimal import NonMinimalModel

            truth = NonMinimalModel(true_arm).true_parameters()
        else:
            truth = model.true_parameters()
        return {model.parameter_names[i]: float(truth[i]) for i in index}

    def _build_actuator(self, n: int) -> Actuator:
        from ..model.actuators import Actuator

        spec = self.actuator
        p = plain(spec.parameters)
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
        from ..control.backstepping import (
            ObserverBacksteppingController,
            ObserverInitialState,
            TorqueSensingBacksteppingController,
        )
        from ..control.gains import BacksteppingGains

        c = self.controller
        with _at("controller.theta_nominal"):
            theta = model.true_parameters() * c.theta_nominal_scale
            if c.theta_nominal is not None:
                theta = model.check_parameters(np.array(c.theta_nominal), "theta_nominal")
        gains = plain(c.gains)
        adapted = "masses" if c.adapted is None else plain(c.adapted)
        if c.kind in _BACKSTEPPING:
            cls = (
                ObserverBacksteppingController
                if c.kind == "observer_backstepping"
                else TorqueSensingBacksteppingController
            )
            initial = ObserverInitialState(**plain(c.initial))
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
                with _at("controller.gain_rule", rule=True), _warnings_at("controller.gain_rule"):
                    chosen = BacksteppingGains.for_arm(
                        model,
                        actuator,
                        theta_nominal=theta,
                        adapted=adapted,
                        control_period=1.0 / self.rate,
                        **plain(c.gain_rule),
                    )
            options = plain(c.options)
            bounds, total_mass = options.pop("bounds", None), options.pop("total_mass", None)
            if bounds is not None or total_mass is not None:
                from ..model.physical import PhysicalSet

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
        from ..control.baselines import ComputedTorque, PDGravity, SlotineLi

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
        from ..sim.trajectories import (
            Hold,
            PaperTrajectory,
            Sinusoids,
            SplineTrajectory,
            random_spline,
        )

        spec = self.trajectory
        p = plain(spec.parameters)
        if spec.kind == "fourier":
            from ..sim.excitation import exciting_trajectory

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
        from ..sim.sensors import Channel, Sensors

        def channel(spec: Table | None) -> Channel | None:
            if spec is None:
                return None
            kw = plain(spec)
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


class _at:  # noqa: N801  (a context manager used like a function)
    """Re-raise a package error inside a ``with`` block as a StudyError at a key path.

    With ``gains=True``, a GainError that names a gain ("gain K_s ...") is placed at
    ``<path>.<name>``; with ``rule=True``, one that names a rate of the gain rule
    ("for_arm: tracking = ...") is placed at ``<path>.<rate>``, and one that refuses the control
    rate ("for_arm: a control rate of ...") at the study's ``rate``.
    """

    def __init__(self, path: str, *, gains: bool = False, rule: bool = False) -> None:
        self.path = path
        self.gains = gains
        self.rule = rule

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> Literal[False]:
        if exc is None or isinstance(exc, StudyError):
            return False
        if not isinstance(exc, AdaptiveCtrlError):
            return False
        if self.gains:
            from ..exceptions import GainError

            match = re.match(r"gain (\w+)", str(exc))
            if not isinstance(exc, GainError) or match is None:
                return False
            path = f"{self.path}.{match.group(1)}"
        elif self.rule and (match := re.match(r"for_arm: (\w+) (?:=|must)", str(exc))):
            path = f"{self.path}.{match.group(1)}"
        elif self.rule and str(exc).startswith("for_arm: a control rate of"):
            path = "rate"
        else:
            path = self.path
        raise StudyError(f"{path}: {exc}") from exc


@contextlib.contextmanager
def _warnings_at(path: str) -> Iterator[None]:
    """Re-issue the GainWarnings of a ``with`` block with the key path in front."""
    from ..exceptions import GainWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GainWarning)
        yield
    for warning in caught:
        if issubclass(warning.category, GainWarning):
            warnings.warn(f"{path}: {warning.message}", GainWarning, stacklevel=4)
        else:
            warnings.warn_explicit(
                warning.message, warning.category, warning.filename, warning.lineno
            )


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
    return _files.write_atomically(target, lambda fh: fh.write(payload))
