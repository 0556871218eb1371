"""The model: what the arm and its actuators are, from the URDF to the paper's non-minimal form.

The lowest layer: it imports only :mod:`adaptive_ctrl.exceptions`. :func:`load_arm` reads a URDF
(checked with :mod:`~adaptive_ctrl.model.urdf`) into an :class:`Arm`; :class:`NonMinimalModel`
stacks its per-link Jacobians into the paper's 6n x n form with M(theta), g, c and the
regressors; :class:`Actuator` is tau_dot = A tau + D u + h; :class:`JointFriction` the joints'
friction; :class:`PhysicalSet` the physically consistent parameters; :func:`model_checks` the
model against Pinocchio's own algorithms.
"""

import lazy_loader

# The names listed in __init__.pyi, imported when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
