"""The public names of :mod:`adaptive_ctrl.viz`, imported lazily (see ``__init__.py``)."""

from .plotting import (
    fig_control_inputs as fig_control_inputs,
    fig_lyapunov as fig_lyapunov,
    fig_parameter_error as fig_parameter_error,
    fig_torque_estimation_error as fig_torque_estimation_error,
    fig_tracking_errors as fig_tracking_errors,
    plot_comparison as plot_comparison,
    plot_result as plot_result,
    plot_sweep as plot_sweep,
    save_figure as save_figure,
)
from .viewer import (
    LiveView as LiveView,
    Replay as Replay,
    export_html as export_html,
    replay as replay,
)
