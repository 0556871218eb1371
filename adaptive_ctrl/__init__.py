"""adaptive_ctrl: adaptive backstepping control of robot arms through actuator dynamics.

The public surface: load an arm, build its non-minimal model, pick an actuator, a controller and a
trajectory, and :func:`simulate` the closed loop into a :class:`Result`. The meshcat viewer lives
in :mod:`adaptive_ctrl.viewer` (optional extra ``viewer``) and is not imported here.
"""

from .actuators import Actuator
from .arm import Arm, audit_inertia, bundled_robots, load_arm
from .controllers.backstepping import (
    ObserverBacksteppingController,
    ObserverInitialState,
    TorqueSensingBacksteppingController,
)
from .controllers.base import Controller, Reference
from .controllers.baselines import ComputedTorque, PDGravity, SlotineLi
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
from .friction import JointFriction
from .gains import BacksteppingGains
from .lyapunov import gain_condition, lyapunov_terms
from .nonminimal import BlockDiagonal, NonMinimalModel
from .plant import Payload, Plant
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
    "Controller",
    "FunctionTrajectory",
    "GainError",
    "Hold",
    "InertiaError",
    "JointFriction",
    "Measurement",
    "MissingExtraError",
    "NonMinimalModel",
    "ObserverBacksteppingController",
    "ObserverInitialState",
    "PDGravity",
    "PaperTrajectory",
    "ParameterError",
    "Payload",
    "Plant",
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
    "gain_condition",
    "load_arm",
    "lyapunov_terms",
    "noise_sensitivity",
    "paper_study",
    "random_spline",
    "run_studies",
    "run_sweep",
    "simulate",
]
