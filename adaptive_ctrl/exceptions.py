"""One exception hierarchy for the package.

Every error the package raises on purpose derives from :class:`AdaptiveCtrlError`. Errors about
bad input also derive from the matching builtin (``ValueError``, ``TypeError``, ``ImportError``),
so that generic handlers keep working. Messages say what was wrong and what would be right.
:class:`SweepTerminated` is the one exception outside the hierarchy: an interrupt (SIGTERM during a
sweep), not an error, so it derives from ``KeyboardInterrupt``. :class:`GainWarning` (a
``UserWarning``) is the package's one warning class of its own.
"""

from __future__ import annotations

from typing import Any


class AdaptiveCtrlError(Exception):
    """Base class of every error raised by adaptive_ctrl."""


class RobotLoadError(AdaptiveCtrlError, ValueError):
    """A robot description could not be found, parsed or accepted."""


class UnsupportedJointError(RobotLoadError):
    """The robot has a joint that is not a 1-DOF revolute, continuous or prismatic joint."""


class InertiaError(RobotLoadError):
    """A moving body has a non-physical mass or rotational inertia."""


class ShapeError(AdaptiveCtrlError, ValueError):
    """An array has the wrong shape for the arm or signal it describes."""


class ParameterError(AdaptiveCtrlError, ValueError):
    """A dynamic-parameter name or selection is unknown or inconsistent."""


class ActuatorError(AdaptiveCtrlError, ValueError):
    """An actuator model is invalid (A not Hurwitz, D singular, bad sizes)."""


class GainError(AdaptiveCtrlError, ValueError):
    """A controller or observer gain violates the design's conditions."""


class GainWarning(UserWarning):
    """The gain rule lowered a default rate that the control period cannot carry.

    A warning, not an error: the gains it returns work (``gains.lowered`` says what changed).
    """


class TrajectoryError(AdaptiveCtrlError, ValueError):
    """A reference trajectory is invalid or lacks a derivative that a controller needs."""


class SensorError(AdaptiveCtrlError, ValueError):
    """A sensor model is invalid, or a signal is requested that no sensor provides."""


class SimulationError(AdaptiveCtrlError, ValueError):
    """The settings of a simulation are invalid (durations, periods, initial state)."""


class SimulationDiverged(AdaptiveCtrlError, RuntimeError):
    """A simulation produced a non-finite or exploding state.

    Attributes:
        time: simulation time at which divergence was detected [s].
        signal: name of the signal that diverged (e.g. ``"q_dot"``).
        last_state: the last finite plant state (``None`` if there was none).
        result: the partial :class:`~adaptive_ctrl.sim.Result` up to the last finite sample.
    """

    def __init__(
        self,
        message: str,
        *,
        time: float,
        signal: str,
        last_state: Any = None,
        result: Any = None,
    ) -> None:
        super().__init__(message)
        self.time = time
        self.signal = signal
        self.last_state = last_state
        self.result = result


class WatchdogTripped(AdaptiveCtrlError, RuntimeError):
    """A :class:`~adaptive_ctrl.sim.ControlLoop` whose watchdog has tripped was stepped.

    ``step()`` refuses to run the controller again until ``loop.reset()``; ``safe_step()``
    keeps returning the hold command.
    """


class StudyError(AdaptiveCtrlError, ValueError):
    """A study description (e.g. a TOML file) has a bad key or value."""


class MissingExtraError(AdaptiveCtrlError, ImportError):
    """An optional dependency is needed but not installed."""


class ResultFileError(SimulationError):
    """A saved Result cannot be written or read back.

    The file is missing, not an ``.npz`` archive, truncated or corrupted, or its entries or
    metadata disagree with what :meth:`~adaptive_ctrl.sim.Result.save` writes. A
    :class:`SimulationError` (and so a ``ValueError``), as every refused Result file was before.
    """


class OutputWriteError(AdaptiveCtrlError, OSError):
    """An output file cannot be written (a full disk, no permission, a read-only folder).

    The message says what could not be written, what was written before, and where the computed
    run was kept instead (or that it was lost).
    """


class SchedulerError(AdaptiveCtrlError, ConnectionError):
    """The Dask scheduler of a sweep cannot be reached."""


class SweepTerminated(KeyboardInterrupt):
    """A sweep received SIGTERM; it stops as on Ctrl-C (the finished runs stay stored).

    Not an error but an interrupt: a ``KeyboardInterrupt``, so that ``except Exception`` does not
    swallow it, and the one exception of the package outside :class:`AdaptiveCtrlError`.
    """


class CheckError(AdaptiveCtrlError, ValueError):
    """The settings of a model check are invalid (e.g. fewer than one sample)."""
