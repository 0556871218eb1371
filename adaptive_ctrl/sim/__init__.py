"""The closed loop: references, the true plant, sensors, the simulator and its logged result.

Imports :mod:`adaptive_ctrl.model` and :mod:`adaptive_ctrl.control`, nothing above them.
Trajectories give q_d with three derivatives (the paper's (51), sinusoids, splines, Fourier
excitation for identification); :class:`Plant` is the true rigid body (Pinocchio) with the
actuator ODE, and :class:`MujocoPlant` the same arm compiled by MuJoCo (optional extra);
:class:`Sensors` turn the true state into measurements; :func:`simulate` runs the sampled-data
or continuous-time loop into a :class:`Result`; :class:`ControlLoop` is that loop without its
plant, for another simulator or a robot.
"""

import lazy_loader

# The names listed in __init__.pyi, imported when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
