"""adaptive_ctrl: adaptive backstepping control of robot arms through actuator dynamics.

The public surface: load an arm, build its non-minimal model, pick an actuator, a controller and a
trajectory, and :func:`simulate` the closed loop into a :class:`Result`. The names come from the
package's layers, each a folder that imports only those below it: :mod:`adaptive_ctrl.model`
(the arm, its non-minimal model, actuators, physical parameters), :mod:`adaptive_ctrl.control`
(the controller protocol, (a), (b) and the baselines), :mod:`adaptive_ctrl.sim` (references,
plants, sensors, the simulator and its Result), :mod:`adaptive_ctrl.viz` (figures and the meshcat
viewer, optional extra ``viewer``, not imported here) and :mod:`adaptive_ctrl.studies` (study
files and sweeps). :class:`MujocoPlant` (optional extra ``mujoco``) imports MuJoCo only when one
is built.

The names below are imported when first used (PEP 562), so that ``import adaptive_ctrl`` and the
``adaptive-ctrl --help`` command do not load Pinocchio, SciPy and numba until they are needed.
The exceptions are imported at once: they are light, and ``except`` clauses need them.
"""

from __future__ import annotations

import importlib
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
    from .control import (
        BacksteppingGains,
        ComputedTorque,
        Controller,
        Measurement,
        ObserverBacksteppingController,
        ObserverInitialState,
        PDGravity,
        Reference,
        SlotineLi,
        TorqueSensingBacksteppingController,
        gain_condition,
        lyapunov_terms,
    )
    from .model import (
        Actuator,
        Arm,
        BlockDiagonal,
        JointFriction,
        NonMinimalModel,
        PhysicalSet,
        audit_inertia,
        bundled_robots,
        load_arm,
        modified_urdf,
        natural_rate,
        natural_step,
    )
    from .sim import (
        Channel,
        ControlLoop,
        FourierTrajectory,
        FunctionTrajectory,
        Hold,
        LoopTiming,
        MujocoPlant,
        PaperTrajectory,
        Payload,
        Plant,
        PlantProtocol,
        Result,
        Sensors,
        Sinusoids,
        SplineTrajectory,
        Trajectory,
        exciting_trajectory,
        fourier_candidates,
        identifiable,
        identification_regressor,
        parameter_scale,
        random_spline,
        regressor_condition,
        simulate,
    )
    from .studies import (
        Study,
        Sweep,
        noise_sensitivity,
        paper_study,
        run_studies,
        run_sweep,
    )

#: layer (a subpackage) -> the public names it provides.
_LAZY: dict[str, tuple[str, ...]] = {
    "model": (
        "Actuator",
        "Arm",
        "BlockDiagonal",
        "JointFriction",
        "NonMinimalModel",
        "PhysicalSet",
        "audit_inertia",
        "bundled_robots",
        "load_arm",
        "modified_urdf",
        "natural_rate",
        "natural_step",
    ),
    "control": (
        "BacksteppingGains",
        "ComputedTorque",
        "Controller",
        "Measurement",
        "ObserverBacksteppingController",
        "ObserverInitialState",
        "PDGravity",
        "Reference",
        "SlotineLi",
        "TorqueSensingBacksteppingController",
        "gain_condition",
        "lyapunov_terms",
    ),
    "sim": (
        "Channel",
        "ControlLoop",
        "FourierTrajectory",
        "FunctionTrajectory",
        "Hold",
        "LoopTiming",
        "MujocoPlant",
        "PaperTrajectory",
        "Payload",
        "Plant",
        "PlantProtocol",
        "Result",
        "Sensors",
        "Sinusoids",
        "SplineTrajectory",
        "Trajectory",
        "exciting_trajectory",
        "fourier_candidates",
        "identifiable",
        "identification_regressor",
        "parameter_scale",
        "random_spline",
        "regressor_condition",
        "simulate",
    ),
    "studies": (
        "Study",
        "Sweep",
        "noise_sensitivity",
        "paper_study",
        "run_studies",
        "run_sweep",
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
