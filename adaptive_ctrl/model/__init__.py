"""The model: what the arm and its actuators are, from the URDF to the paper's non-minimal form.

The lowest layer: it imports only :mod:`adaptive_ctrl.exceptions`. :func:`load_arm` reads a URDF
(checked with :mod:`~adaptive_ctrl.model.urdf`) into an :class:`Arm`; :class:`NonMinimalModel`
stacks its per-link Jacobians into the paper's 6n x n form with M(theta), g, c and the
regressors; :class:`Actuator` is tau_dot = A tau + D u + h; :class:`JointFriction` the joints'
friction; :class:`PhysicalSet` the physically consistent parameters; :func:`model_checks` the
model against Pinocchio's own algorithms.
"""

from . import urdf
from .actuators import Actuator
from .arm import Arm, InertiaReport, audit_inertia, bundled_robots, load_arm, modified_urdf
from .checks import ModelCheck, model_checks
from .friction import JointFriction
from .nonminimal import BlockDiagonal, NonMinimalModel, kinematic_model
from .physical import PhysicalSet, natural_rate, natural_step

__all__ = [
    "Actuator",
    "Arm",
    "BlockDiagonal",
    "InertiaReport",
    "JointFriction",
    "ModelCheck",
    "NonMinimalModel",
    "PhysicalSet",
    "audit_inertia",
    "bundled_robots",
    "kinematic_model",
    "load_arm",
    "model_checks",
    "modified_urdf",
    "natural_rate",
    "natural_step",
    "urdf",
]
