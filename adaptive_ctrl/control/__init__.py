"""The controllers: the protocol, the paper's two designs, the baselines, gains and Lyapunov terms.

Imports :mod:`adaptive_ctrl.model` and nothing above it. :class:`Controller` is the protocol
(a continuous-time ``evaluate`` and a digital ``step``) over a :class:`Measurement` and a
:class:`Reference`; :class:`ObserverBacksteppingController` is the paper's controller (a), with
the adaptive torque observer, and :class:`TorqueSensingBacksteppingController` its torque-sensing
variant (b); :class:`ComputedTorque`, :class:`SlotineLi` and :class:`PDGravity` are the baselines;
:class:`BacksteppingGains` the validated gains and the rule that picks them for an arm;
:func:`lyapunov_terms` and :func:`gain_condition` the paper's Lyapunov analysis of a run.
"""

import lazy_loader

# The names listed in __init__.pyi, imported when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
