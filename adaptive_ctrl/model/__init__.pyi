"""The public names of :mod:`adaptive_ctrl.model`, imported lazily (see ``__init__.py``)."""

from . import urdf as urdf
from .actuators import (
    Actuator as Actuator,
)
from .arm import (
    Arm as Arm,
    InertiaReport as InertiaReport,
    audit_inertia as audit_inertia,
    bundled_robots as bundled_robots,
    load_arm as load_arm,
    modified_urdf as modified_urdf,
)
from .checks import ModelCheck as ModelCheck, model_checks as model_checks
from .friction import (
    JointFriction as JointFriction,
)
from .nonminimal import (
    BlockDiagonal as BlockDiagonal,
    NonMinimalModel as NonMinimalModel,
    error_scales as error_scales,
    kinematic_model as kinematic_model,
)
from .physical import (
    PhysicalSet as PhysicalSet,
    natural_rate as natural_rate,
    natural_step as natural_step,
)
