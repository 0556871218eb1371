"""The public names of :mod:`adaptive_ctrl.control`, imported lazily (see ``__init__.py``)."""

from .backstepping import (
    ObserverBacksteppingController as ObserverBacksteppingController,
    ObserverInitialState as ObserverInitialState,
    TorqueSensingBacksteppingController as TorqueSensingBacksteppingController,
)
from .base import Controller as Controller, Measurement as Measurement, Reference as Reference
from .baselines import (
    ComputedTorque as ComputedTorque,
    PDGravity as PDGravity,
    SlotineLi as SlotineLi,
)
from .gains import (
    BacksteppingGains as BacksteppingGains,
)
from .lyapunov import (
    GainConditionReport as GainConditionReport,
    gain_condition as gain_condition,
    lyapunov_terms as lyapunov_terms,
)
