"""The closed loop: references, the true plant, sensors, the simulator and its logged result.

Imports :mod:`adaptive_ctrl.model` and :mod:`adaptive_ctrl.control`, nothing above them.
Trajectories give q_d with three derivatives (the paper's (51), sinusoids, splines, Fourier
excitation for identification); :class:`Plant` is the true rigid body (Pinocchio) with the
actuator ODE, and :class:`MujocoPlant` the same arm compiled by MuJoCo (optional extra);
:class:`Sensors` turn the true state into measurements; :func:`simulate` runs the sampled-data
or continuous-time loop into a :class:`Result`; :class:`ControlLoop` is that loop without its
plant, for another simulator or a robot.
"""

from .excitation import (
    FourierTrajectory,
    exciting_trajectory,
    fourier_candidates,
    identifiable,
    identification_regressor,
    parameter_scale,
    regressor_condition,
)
from .loop import ControlLoop, LoopTiming
from .mujoco_plant import MujocoPlant, Table
from .plant import Payload, Plant, PlantProtocol
from .results import Result
from .sensors import Channel, Sensors
from .simulator import simulate
from .trajectories import (
    FunctionTrajectory,
    Hold,
    PaperTrajectory,
    Sinusoids,
    SplineTrajectory,
    Trajectory,
    random_spline,
)

__all__ = [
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
    "Table",
    "Trajectory",
    "exciting_trajectory",
    "fourier_candidates",
    "identifiable",
    "identification_regressor",
    "parameter_scale",
    "random_spline",
    "regressor_condition",
    "simulate",
]
