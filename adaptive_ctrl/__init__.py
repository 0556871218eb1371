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

The names (listed in ``__init__.pyi``, as in each layer) are imported when first used, so that
``import adaptive_ctrl`` and the ``adaptive-ctrl --help`` command do not load Pinocchio, SciPy and
numba until they are needed.
"""

import lazy_loader

from ._version import __version__ as __version__

__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
