"""adaptive_ctrl: adaptive backstepping control of robot arms through actuator dynamics.

The public surface: load an arm, build its non-minimal model, pick an actuator, a controller and a
trajectory, and :func:`simulate` the closed loop into a :class:`Result`. The meshcat viewer lives
in :mod:`adaptive_ctrl.viewer` (optional extra ``viewer``) and is not imported here;
:class:`MujocoPlant` (optional extra ``mujoco``) imports MuJoCo only when one is built.

The names below are imported when first used (PEP 562), so that ``import adaptive_ctrl`` and the
``adaptive-ctrl --help`` command do not load Pinocchio, SciPy and numba until they are needed.
The exceptions are imported at once: they are light, and ``except`` clauses need them.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from .exceptions import (
    ActuatorError,
    AdaptiveCtrlError,
    CheckError,
    GainError,
    InertiaError,
    MissingExtraError,
    ParameterError,
    ResultFileError,
    RobotLoadError,
    SchedulerError,
    SensorError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
    StudyError,
    SweepTerminated,
    TrajectoryError,
    UnsupportedJointError,
)

if TYPE_CHECKING:  # what the lazy imports below provide, for type checkers and readers
    from .actuators import Actuator
    from .arm import Arm, audit_inertia, bundled_robots, load_arm, modified_urdf
    from .controllers.backstepping import (
        ObserverBacksteppingController,
        ObserverInitialState,
        TorqueSensingBacksteppingController,
    )
    from .controllers.base import Controller, Reference
    from .controllers.baselines import ComputedTorque, PDGravity, SlotineLi
    from .excitation import (
        FourierTrajectory,
        exciting_trajectory,
        fourier_candidates,
        identifiable,
        identification_regressor,
        parameter_scale,
        regressor_condition,
    )
    from .friction import JointFriction
    from .gains import BacksteppingGains
    from .loop import ControlLoop, LoopTiming
    from .lyapunov import gain_condition, lyapunov_terms
    from .mujoco_plant import MujocoPlant
    from .nonminimal import BlockDiagonal, NonMinimalModel
    from .physical import PhysicalSet, natural_rate, natural_step
    from .plant import Payload, Plant, PlantProtocol
    from .results import Result
    from .sensors import Channel, Measurement, Sensors
    from .simulate import simulate
    from .studies import Study, paper_study
    from .sweeps import Sweep, noise_sensitivity, run_studies, run_sweep
    from .trajectories import (
        FunctionTrajectory,
        Hold,
        PaperTrajectory,
        Sinusoids,
        SplineTrajectory,
        Trajectory,
        random_spline,
    )

#: module (relative to the package) -> the public names it provides.
_LAZY: dict[str, tuple[str, ...]] = {
    "actuators": ("Actuator",),
    "arm": (
        "Arm",
        "audit_inertia",
        "bundled_robots",
        "load_arm",
        "modified_urdf",
    ),
    "controllers.backstepping": (
        "ObserverBacksteppingController",
        "ObserverInitialState",
        "TorqueSensingBacksteppingController",
    ),
    "controllers.base": (
        "Controller",
        "Reference",
    ),
    "controllers.baselines": (
        "ComputedTorque",
        "PDGravity",
        "SlotineLi",
    ),
    "excitation": (
        "FourierTrajectory",
        "exciting_trajectory",
        "fourier_candidates",
        "identifiable",
        "identification_regressor",
        "parameter_scale",
        "regressor_condition",
    ),
    "friction": ("JointFriction",),
    "gains": ("BacksteppingGains",),
    "loop": (
        "ControlLoop",
        "LoopTiming",
    ),
    "lyapunov": (
        "gain_condition",
        "lyapunov_terms",
    ),
    "mujoco_plant": ("MujocoPlant",),
    "nonminimal": (
        "BlockDiagonal",
        "NonMinimalModel",
    ),
    "physical": (
        "PhysicalSet",
        "natural_rate",
        "natural_step",
    ),
    "plant": (
        "Payload",
        "Plant",
        "PlantProtocol",
    ),
    "results": ("Result",),
    "sensors": (
        "Channel",
        "Measurement",
        "Sensors",
    ),
    "simulate": ("simulate",),
    "studies": (
        "Study",
        "paper_study",
    ),
    "sweeps": (
        "Sweep",
        "noise_sensitivity",
        "run_studies",
        "run_sweep",
    ),
    "trajectories": (
        "FunctionTrajectory",
        "Hold",
        "PaperTrajectory",
        "Sinusoids",
        "SplineTrajectory",
        "Trajectory",
        "random_spline",
    ),
}
_WHERE = {name: module for module, names in _LAZY.items() for name in names}

__version__ = "0.1.0"

__all__ = [
    "Actuator",
    "ActuatorError",
    "AdaptiveCtrlError",
    "Arm",
    "BacksteppingGains",
    "BlockDiagonal",
    "Channel",
    "CheckError",
    "ComputedTorque",
    "ControlLoop",
    "Controller",
    "FourierTrajectory",
    "FunctionTrajectory",
    "GainError",
    "Hold",
    "InertiaError",
    "JointFriction",
    "LoopTiming",
    "Measurement",
    "MissingExtraError",
    "MujocoPlant",
    "NonMinimalModel",
    "ObserverBacksteppingController",
    "ObserverInitialState",
    "PDGravity",
    "PaperTrajectory",
    "ParameterError",
    "Payload",
    "PhysicalSet",
    "Plant",
    "PlantProtocol",
    "Reference",
    "Result",
    "ResultFileError",
    "RobotLoadError",
    "SchedulerError",
    "SensorError",
    "Sensors",
    "ShapeError",
    "SimulationDiverged",
    "SimulationError",
    "Sinusoids",
    "SlotineLi",
    "SplineTrajectory",
    "Study",
    "StudyError",
    "Sweep",
    "SweepTerminated",
    "TorqueSensingBacksteppingController",
    "Trajectory",
    "TrajectoryError",
    "UnsupportedJointError",
    "audit_inertia",
    "bundled_robots",
    "exciting_trajectory",
    "fourier_candidates",
    "gain_condition",
    "identifiable",
    "identification_regressor",
    "load_arm",
    "lyapunov_terms",
    "modified_urdf",
    "natural_rate",
    "natural_step",
    "noise_sensitivity",
    "paper_study",
    "parameter_scale",
    "random_spline",
    "regressor_condition",
    "run_studies",
    "run_sweep",
    "simulate",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'adaptive_ctrl' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


class _Package(types.ModuleType):
    """The package module: a submodule never hides the public name it shares (``simulate``).

    Importing ``adaptive_ctrl.simulate`` binds the module to the package's attribute; with lazy
    imports that would replace the function :func:`simulate` by its module.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _WHERE and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
