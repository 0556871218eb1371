"""Seeing a run: matplotlib figures and the meshcat replay.

Imports the layers below (a :class:`~adaptive_ctrl.sim.Result`, an
:class:`~adaptive_ctrl.model.Arm`), never :mod:`adaptive_ctrl.studies`. The figures are the
paper's Figs. 1-3 and more (:func:`plot_result`); :func:`replay`, :func:`export_html` and
:class:`LiveView` show the arm in a browser (optional extra ``viewer``: meshcat is imported only
when one of them is called).
"""

from .plotting import (
    fig_control_inputs,
    fig_lyapunov,
    fig_parameter_error,
    fig_torque_estimation_error,
    fig_tracking_errors,
    plot_comparison,
    plot_result,
    plot_sweep,
    save_figure,
)
from .viewer import LiveView, Replay, export_html, replay

__all__ = [
    "LiveView",
    "Replay",
    "export_html",
    "fig_control_inputs",
    "fig_lyapunov",
    "fig_parameter_error",
    "fig_torque_estimation_error",
    "fig_tracking_errors",
    "plot_comparison",
    "plot_result",
    "plot_sweep",
    "replay",
    "save_figure",
]
