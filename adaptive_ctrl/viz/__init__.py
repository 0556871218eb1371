"""Seeing a run: matplotlib figures and the meshcat replay.

Imports the layers below (a :class:`~adaptive_ctrl.sim.Result`, an
:class:`~adaptive_ctrl.model.Arm`), never :mod:`adaptive_ctrl.studies`. The figures are the
paper's Figs. 1-3 and more (:func:`plot_result`); :func:`replay`, :func:`export_html` and
:class:`LiveView` show the arm in a browser (optional extra ``viewer``: meshcat is imported only
when one of them is called).
"""

import lazy_loader

# The names listed in __init__.pyi, imported when first used.
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
