"""The public names of :mod:`adaptive_ctrl.sim`, imported lazily (see ``__init__.py``)."""

from .excitation import (
    FourierTrajectory as FourierTrajectory,
    exciting_trajectory as exciting_trajectory,
    fourier_candidates as fourier_candidates,
    identifiable as identifiable,
    identification_regressor as identification_regressor,
    parameter_scale as parameter_scale,
    regressor_condition as regressor_condition,
)
from .loop import ControlLoop as ControlLoop, LoopTiming as LoopTiming
from .mujoco_plant import MujocoPlant as MujocoPlant, Table as Table
from .plant import Payload as Payload, Plant as Plant, PlantProtocol as PlantProtocol
from .results import (
    Result as Result,
)
from .sensors import Channel as Channel, Sensors as Sensors
from .simulator import (
    simulate as simulate,
)
from .trajectories import (
    FunctionTrajectory as FunctionTrajectory,
    Hold as Hold,
    PaperTrajectory as PaperTrajectory,
    Sinusoids as Sinusoids,
    SplineTrajectory as SplineTrajectory,
    Trajectory as Trajectory,
    random_spline as random_spline,
)
from .uncertainty import Perturbation as Perturbation, Uncertainty as Uncertainty
