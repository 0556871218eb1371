"""Meshcat replay of a study, its static HTML export, and a live view for the simulator.

Three ways to watch an arm move:

* :func:`replay` shows a finished run (a :class:`~adaptive_ctrl.sim.Result`, or the arrays
  ``t``, ``q``, ``q_d``) in a meshcat server on localhost, animated at real time with meshcat's
  play, pause, reset and time slider (the "Animations" folder of meshcat's controls);
* :func:`export_html` writes the same scene as one self-contained HTML file that opens with no
  server and no network: meshcat's JavaScript, every mesh, the animation and the overlay plots are
  inlined;
* :class:`LiveView` draws the arm while a simulation runs; :meth:`LiveView.as_callback` gives the
  simulator a throttled ``f(t, q, q_d)``.

The scene lives under the meshcat path :data:`SCENE_PATH` (``/meshcat/adaptive_ctrl``):

* :data:`ROBOT_PATH`: the arm with the visual geometry of its URDF (meshes or primitives). An arm
  without visual geometry gets a skeleton drawn from its kinematics: a cylinder from each joint
  origin to the next (and on to the end frame) and a sphere at each joint.
* :data:`GHOST_PATH`: a translucent copy of the arm following the desired motion ``q_d``. It is
  drawn from the URDF's collision geometry when there is some (much lighter than the visual
  meshes, and enough for an outline), else from the visual geometry.
* :data:`TRACE_PATH` ``/actual`` and ``/desired``: the paths of the end of the arm
  (``arm.end_frame``) under ``q`` and ``q_d``.

The scene is turned so that up is against gravity (the paper's arm has gravity along -y), centred
on the motion, and the camera looks at it; a planar motion is seen face-on.

meshcat is an optional extra: ``pip install "adaptive-ctrl[viewer]"``. This module imports it only
when a viewer is built, so ``import adaptive_ctrl`` never does; without it every entry point
raises :class:`~adaptive_ctrl.exceptions.MissingExtraError`.
"""

from __future__ import annotations

import math
import os
import time
import webbrowser
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import _files
from ..exceptions import RobotLoadError, SensorError, ShapeError
from ..model.arm import Arm, load_arm
from .page import legend_text, overlay_png, page_html
from .scene import (
    DESIRED_TRACE_RGB,
    GHOST_PATH,
    INSTALL_HINT,
    MAX_FRAMING_SAMPLES,
    MAX_TRACE_POINTS,
    ROBOT_PATH,
    SCENE_PATH,
    TRACE_PATH,
    TRACE_RGB,
    ArmGeometry,
    Recorder,
    Scene,
    decimate,
    load_meshcat,
)
from .server import OwnsServer, Server, connect

__all__ = [
    "GHOST_PATH",
    "INSTALL_HINT",
    "ROBOT_PATH",
    "SCENE_PATH",
    "TRACE_PATH",
    "LiveView",
    "Replay",
    "export_html",
    "replay",
]


# -- inputs ----------------------------------------------------------------------------------
def _as_arm(arm: Arm | str | os.PathLike[str] | None, result: Any) -> Arm:
    """The arm to show: as given, else the one the result was simulated with.

    A result knows its robot's name, URDF file and locked joints (``arm_name``,
    ``settings["urdf"]``, ``settings["locked_joints"]``): the arm is loaded by name when the name
    is a bundled or example-robot-data robot with that very URDF, else from the URDF file.
    """
    if isinstance(arm, Arm):
        return arm
    if arm is not None:
        return load_arm(arm if isinstance(arm, str) else Path(arm))
    name = getattr(result, "arm_name", None)
    settings = getattr(result, "settings", None) or {}
    urdf = settings.get("urdf") if isinstance(settings.get("urdf"), str) else None
    locked = settings.get("locked_joints")
    if not name and urdf is None:
        raise TypeError(
            "the viewer needs an arm: pass arm= (an Arm, a robot name or a URDF path), or a "
            "result with an arm_name."
        )
    by_name: Arm | None = None
    if name:
        try:
            by_name = load_arm(name, locked_joints=locked, check_inertia=False)
        except RobotLoadError:
            by_name = None
    if by_name is not None and (urdf is None or _same_file(by_name.urdf_path, urdf)):
        return by_name
    if urdf is not None and Path(urdf).is_file():
        return load_arm(Path(urdf), locked_joints=locked, check_inertia=False)
    where = f", and its URDF '{urdf}' is not a file here" if urdf else ""
    raise RobotLoadError(
        f"cannot reload the arm of this result: '{name}' is not a known robot{where}; pass "
        "arm= (an Arm or the URDF path)."
    )


def _same_file(path: Path | None, other: str) -> bool:
    return path is not None and Path(path).resolve() == Path(other).resolve()


def _time_axis(t: Any) -> np.ndarray:
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1 or arr.shape[0] < 2:
        raise ShapeError(f"t has shape {arr.shape}; it needs shape (N,) with N >= 2 samples [s].")
    if not np.all(np.isfinite(arr)):
        raise ShapeError("t has non-finite entries; it needs N finite, increasing times [s].")
    steps = np.diff(arr)
    if np.any(steps <= 0.0):
        i = int(np.flatnonzero(steps <= 0.0)[0])
        raise ShapeError(
            f"t must increase strictly; t[{i + 1}] = {arr[i + 1]!r} follows t[{i}] = {arr[i]!r}."
        )
    return arr


def _joint_series(name: str, value: Any, t: np.ndarray, arm: Arm, *, finite: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    N = t.shape[0]
    if arr.shape != (N, arm.n):
        raise ShapeError(
            f"{name} has shape {arr.shape}; arm '{arm.name}' has {arm.n} joints "
            f"{list(arm.joint_names)} and t has {N} samples, so {name} needs shape "
            f"({N}, {arm.n}) (time-major: one row per sample)."
        )
    if finite and not np.all(np.isfinite(arr)):
        row = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise ShapeError(
            f"{name} has non-finite entries from row {row} (t = {t[row]!r} s); the viewer "
            "needs finite joint coordinates."
        )
    return arr


_RESULT_ARRAYS = ("q", "q_d", "q_dot", "tau", "u", "e_q")


def _signal(result: Any, name: str) -> Any:
    """A signal of the result by name: from ``result.signals``, else a result attribute."""
    if result is None:
        raise SensorError(
            f"overlay '{name}' is given by name but there is no result to take it from; pass "
            "overlays as a mapping name -> (N, n) array instead."
        )
    signals = getattr(result, "signals", None) or {}
    if name in signals:
        return signals[name]
    if not name.startswith("_"):
        value = getattr(result, name, None)
        if value is not None and not callable(value):
            return value
    arrays = [a for a in _RESULT_ARRAYS if getattr(result, a, None) is not None]
    raise SensorError(
        f"no signal '{name}' to overlay: the result has signals {sorted(signals)} and arrays "
        f"such as {arrays}."
    )


def _overlay_series(
    overlays: Mapping[str, Any] | Sequence[str] | str | None,
    result: Any,
    t: np.ndarray,
    arm: Arm,
) -> dict[str, np.ndarray]:
    if overlays is None:
        return {}
    items: list[tuple[str, Any]]
    if isinstance(overlays, Mapping):
        items = [(str(k), v) for k, v in overlays.items()]
    elif isinstance(overlays, str):
        items = [(overlays, None)]
    else:
        items = [(str(k), None) for k in overlays]
    out = {}
    for name, value in items:
        data = _signal(result, name) if value is None else value
        out[name] = _joint_series(f"overlay '{name}'", data, t, arm, finite=False)
    return out


class _Motion:
    """The validated arrays of one replay (time-major)."""

    def __init__(
        self,
        arm: Arm,
        result: Any,
        t: Any,
        q: Any,
        q_d: Any,
        overlays: Any,
        ghost: bool,
    ) -> None:
        t_in = t if t is not None else getattr(result, "t", None)
        q_in = q if q is not None else getattr(result, "q", None)
        if t_in is None or q_in is None:
            raise TypeError("the replay needs t and q: pass a result, or t= and q= arrays.")
        self.t = _time_axis(t_in)
        self.q = _joint_series("q", q_in, self.t, arm, finite=True)
        q_d_in = q_d if q_d is not None else getattr(result, "q_d", None)
        self.q_d = (
            _joint_series("q_d", q_d_in, self.t, arm, finite=True)
            if ghost and q_d_in is not None
            else None
        )
        self.overlays = _overlay_series(overlays, result, self.t, arm)

    @property
    def duration(self) -> float:
        """Length of the run [s]."""
        return float(self.t[-1] - self.t[0])


class Replay(OwnsServer):
    """A run replayed in meshcat: the page of a meshcat server, and the same scene as HTML.

    Build one with :func:`replay`. The animation runs at real time (the slider shows the time
    since the first sample); :meth:`html` gives the scene as a self-contained page that also
    shows the overlay plots.

    Attributes:
        arm: the arm that is shown.
        t0: time of the first sample [s].
        duration: length of the run [s].
    """

    def __init__(
        self,
        *,
        arm: Arm,
        visualizer: Any,
        recorder: Recorder,
        server: Server | None,
        t0: float,
        duration: float,
        overlay: tuple[bytes, float, float] | None,
        legend: str,
    ) -> None:
        self.arm = arm
        self.t0 = t0
        self.duration = duration
        self._visualizer = visualizer
        self._recorder = recorder
        self._server = server
        self._overlay = overlay
        self._legend = legend

    @property
    def url(self) -> str | None:
        """Address of the meshcat page on localhost (``None`` for an offline replay)."""
        return self._recorder.web_url

    @property
    def visualizer(self) -> Any:
        """The ``meshcat.Visualizer`` that draws the scene (to add objects to it)."""
        return self._visualizer

    def html(self, title: str | None = None) -> str:
        """The scene as one static HTML page that needs no server and no network.

        Args:
            title: the page title; default ``"<arm> replay"``.

        Returns:
            The page: meshcat's JavaScript, the scene commands (meshes included) and the
            animation inlined, the overlay plot (if any) beside the 3-D view.
        """
        return page_html(
            self._recorder.commands(),
            title=title or f"{self.arm.name} replay",
            caption=self.arm.name,
            legend=self._legend,
            t0=self.t0,
            duration=self.duration,
            overlay=self._overlay,
        )

    def save_html(self, path: str | os.PathLike[str], title: str | None = None) -> Path:
        """Write :meth:`html` to ``path`` (folders created), atomically, and return the path."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        page = self.html(title).encode("utf-8")
        return _files.write_atomically(out, lambda fh: fh.write(page))

    def open(self) -> None:
        """Open the meshcat page in the default browser."""
        if self.url is None:
            raise RuntimeError("an offline replay has no server page; use save_html() instead.")
        webbrowser.open(self.url, new=2)

    def __repr__(self) -> str:
        where = self.url or "offline"
        return f"Replay({self.arm.name!r}, duration={self.duration:g} s, {where})"


def _build(
    result: Any,
    *,
    arm: Arm | str | os.PathLike[str] | None,
    t: Any,
    q: Any,
    q_d: Any,
    overlays: Any,
    ghost: bool,
    trace: bool,
    fps: float,
    autoplay: bool,
    viewer: Any,
    offline: bool,
) -> Replay:
    meshcat = load_meshcat()
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number of frames per second; got {fps!r}.")
    the_arm = _as_arm(arm, result)
    motion = _Motion(the_arm, result, t, q, q_d, overlays, ghost)
    geometry = ArmGeometry(the_arm)
    server, forward = (None, None) if offline else connect(viewer)
    try:
        recorder = Recorder(forward)
        vis = meshcat.Visualizer(window=recorder)
        scene = Scene(vis, geometry, ghost=motion.q_d is not None)
        framing = [decimate(motion.q, MAX_FRAMING_SAMPLES)]
        if motion.q_d is not None:
            framing.append(decimate(motion.q_d, MAX_FRAMING_SAMPLES))
        scene.frame(geometry.framing_points(np.vstack(framing)))
        scene.pose(motion.q[0])
        if motion.q_d is not None:
            scene.pose(motion.q_d[0], ghost=True)
        if trace:
            scene.line(
                "actual", geometry.end_positions(decimate(motion.q, MAX_TRACE_POINTS)), TRACE_RGB
            )
            if motion.q_d is not None:
                desired = geometry.end_positions(decimate(motion.q_d, MAX_TRACE_POINTS))
                scene.line("desired", desired, DESIRED_TRACE_RGB)
        vis.set_animation(
            scene.animation(motion.t, motion.q, motion.q_d, float(fps)), play=autoplay
        )
        overlay = (
            overlay_png(motion.t, motion.overlays, the_arm.joint_names) if motion.overlays else None
        )
        legend = legend_text(
            the_arm, ghost=motion.q_d is not None, trace=trace, overlays=motion.overlays
        )
    except BaseException:
        if server is not None:
            server.close()
        raise
    return Replay(
        arm=the_arm,
        visualizer=vis,
        recorder=recorder,
        server=server,
        t0=float(motion.t[0]),
        duration=motion.duration,
        overlay=overlay,
        legend=legend,
    )


def replay(
    result: Any = None,
    *,
    arm: Arm | str | os.PathLike[str] | None = None,
    t: Any = None,
    q: Any = None,
    q_d: Any = None,
    overlays: Mapping[str, Any] | Sequence[str] | None = None,
    ghost: bool = True,
    trace: bool = True,
    viewer: Any = None,
    open_browser: bool = False,
    fps: float = 30.0,
    autoplay: bool = True,
) -> Replay:
    """Replay a run in meshcat: the arm, the ghost of the desired motion, the end's path.

    The arm moves at real time; meshcat's controls (top right, folder "Animations") play, pause,
    reset and scrub it. Explicit arrays take precedence over the result's.

    Args:
        result: a Result-like object with ``t`` (N,), ``q`` (N, n), ``q_d`` (N, n) and
            ``signals`` (name -> (N, ...) array) and ``arm_name``; or ``None`` with arrays.
        arm: the arm (an :class:`~adaptive_ctrl.model.Arm`, a robot name or a URDF path);
            default ``load_arm(result.arm_name)``.
        t: sample times (N,) [s], strictly increasing.
        q: joint coordinates (N, n) [rad or m].
        q_d: desired joint coordinates (N, n), shown by the ghost; ``None`` draws no ghost.
        overlays: per-joint signals plotted against t beside the 3-D view of :meth:`Replay.html`:
            names of the result's signals or arrays (``["tau", "tau_hat"]``), or a mapping
            name -> (N, n) array.
        ghost: draw the translucent arm at q_d.
        trace: draw the paths of the end of the arm (``arm.end_frame``) under q and q_d.
        viewer: a ``meshcat.Visualizer`` to draw in; ``None`` starts a meshcat server on
            localhost, stopped by :meth:`Replay.close`.
        open_browser: open the meshcat page in the default browser.
        fps: animation frames per second; q is interpolated linearly between samples.
        autoplay: start the animation as soon as a page shows it.

    Returns:
        The :class:`Replay`, with its page address ``url``.

    Raises:
        MissingExtraError: meshcat is not installed.
        ShapeError: an array's shape does not match t and the arm's n joints, or q, q_d or t is
            not finite, or t does not increase.
        SensorError: an overlay is named that the result does not have.
        RobotLoadError: the arm's geometry cannot be built from its URDF.
    """
    rep = _build(
        result,
        arm=arm,
        t=t,
        q=q,
        q_d=q_d,
        overlays=overlays,
        ghost=ghost,
        trace=trace,
        fps=fps,
        autoplay=autoplay,
        viewer=viewer,
        offline=False,
    )
    if open_browser:
        rep.open()
    return rep


def export_html(
    path: str | os.PathLike[str],
    result: Any = None,
    *,
    arm: Arm | str | os.PathLike[str] | None = None,
    t: Any = None,
    q: Any = None,
    q_d: Any = None,
    overlays: Mapping[str, Any] | Sequence[str] | None = None,
    ghost: bool = True,
    trace: bool = True,
    fps: float = 30.0,
    autoplay: bool = True,
    title: str | None = None,
) -> Path:
    """Write the replay of a run as one self-contained HTML file (no server, no network).

    The page inlines meshcat's JavaScript, the scene commands with every mesh, the animation
    (play, pause, reset, time slider in the controls, top right) and the overlay plot, whose red
    cursor follows the animation. It exposes ``window.adaptiveCtrl.seek(tau)`` to move the
    animation to ``tau`` seconds after the first sample, for scripts and tests.

    Args:
        path: the HTML file to write (its folders are created).
        result: a Result-like object, or ``None`` with arrays (see :func:`replay`).
        arm: the arm; default ``load_arm(result.arm_name)``.
        t: sample times (N,) [s].
        q: joint coordinates (N, n).
        q_d: desired joint coordinates (N, n), shown by the ghost.
        overlays: per-joint signals to plot (see :func:`replay`).
        ghost: draw the translucent arm at q_d.
        trace: draw the paths of the end of the arm.
        fps: animation frames per second.
        autoplay: start the animation when the page opens.
        title: the page title; default ``"<arm> replay"``.

    Returns:
        The path written.

    Raises:
        MissingExtraError: meshcat is not installed.
        ShapeError: an array's shape does not match t and the arm.
        SensorError: an overlay is named that the result does not have.
    """
    rep = _build(
        result,
        arm=arm,
        t=t,
        q=q,
        q_d=q_d,
        overlays=overlays,
        ghost=ghost,
        trace=trace,
        fps=fps,
        autoplay=autoplay,
        viewer=None,
        offline=True,
    )
    return rep.save_html(path, title)


# -- live view -------------------------------------------------------------------------------
class LiveView(OwnsServer):
    """The arm drawn live in meshcat while a simulation runs.

    ``LiveView(arm)`` starts a meshcat server on localhost (see :attr:`url`); each
    :meth:`update` places the arm at q, the ghost at q_d and extends the traced path of the end
    of the arm. :meth:`as_callback` returns a throttled ``f(t, q, q_d=None)`` to hand to the
    simulator, so that drawing never slows the simulation down to the browser's pace.

    Args:
        arm: the arm (an :class:`~adaptive_ctrl.model.Arm`, a robot name or a URDF path).
        ghost: draw the translucent arm at q_d (hidden until an update brings a q_d).
        trace: draw the path of the end of the arm.
        viewer: a ``meshcat.Visualizer`` to draw in; ``None`` starts a server, stopped by
            :meth:`close`.
        open_browser: open the page in the default browser.
        trace_points: how many of the latest end positions the path keeps.

    Raises:
        MissingExtraError: meshcat is not installed.
    """

    def __init__(
        self,
        arm: Arm | str | os.PathLike[str],
        *,
        ghost: bool = True,
        trace: bool = True,
        viewer: Any = None,
        open_browser: bool = False,
        trace_points: int = 2000,
    ) -> None:
        meshcat = load_meshcat()
        if trace_points < 2:
            raise ValueError(f"trace_points must be >= 2; got {trace_points!r}.")
        self.arm = _as_arm(arm, None)
        self._geometry = ArmGeometry(self.arm)
        self._server, window = connect(viewer)
        try:
            self._vis = meshcat.Visualizer(window=window)
            self._scene = Scene(self._vis, self._geometry, ghost=ghost)
            rng = np.random.default_rng(0)
            samples = [self.arm.neutral()] + [self.arm.random_configuration(rng) for _ in range(32)]
            self._scene.frame(self._geometry.framing_points(np.array(samples)))
            self._scene.pose(self.arm.neutral())
            if self._scene.ghost_nodes:
                self._vis[GHOST_PATH].set_property("visible", False)
        except BaseException:
            if self._server is not None:
                self._server.close()
            raise
        self._ghost_shown = False
        self._trace_points = int(trace_points)
        self._trace: list[np.ndarray] = []
        self._trace_on = trace
        #: Number of updates drawn so far.
        self.updates = 0
        #: Time of the last update drawn [s] (``None`` before the first).
        self.time: float | None = None
        if open_browser:
            webbrowser.open(self.url, new=2)

    @property
    def url(self) -> str:
        """Address of the meshcat page on localhost."""
        return str(self._vis.window.web_url)

    @property
    def visualizer(self) -> Any:
        """The ``meshcat.Visualizer`` that draws the scene."""
        return self._vis

    def update(self, t: float, q: Any, q_d: Any = None) -> None:
        """Draw the arm at q (and the ghost at q_d) now.

        Args:
            t: simulation time [s].
            q: joint coordinates (n,) [rad or m].
            q_d: desired joint coordinates (n,), or ``None`` to leave the ghost where it is.

        Raises:
            ShapeError: q or q_d does not have shape (n,) or is not finite.
        """
        q_arr = self.arm.check_configuration(q, "q")
        q_d_arr = None if q_d is None else self.arm.check_configuration(q_d, "q_d")
        self._scene.pose(q_arr)
        if q_d_arr is not None and self._scene.ghost_nodes:
            self._scene.pose(q_d_arr, ghost=True)
            if not self._ghost_shown:
                self._vis[GHOST_PATH].set_property("visible", True)
                self._ghost_shown = True
        if self._trace_on:
            self._trace.append(self._geometry.end_positions(q_arr[None, :])[0])
            del self._trace[: -self._trace_points]
            if len(self._trace) >= 2:
                self._scene.line("actual", np.array(self._trace), TRACE_RGB)
        self.time = float(t)
        self.updates += 1

    def as_callback(self, rate_hz: float = 30.0) -> Callable[..., None]:
        """A callback ``f(t, q, q_d=None)`` that draws at most ``rate_hz`` times a second.

        Calls that come sooner than ``1 / rate_hz`` seconds of wall-clock time after the last
        drawn one return at once; the first call always draws. Call :meth:`update` after the
        run to show its last state.

        Args:
            rate_hz: the most updates per second of wall-clock time.

        Returns:
            The callback.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number; got {rate_hz!r}.")
        period = 1.0 / rate_hz
        last = -math.inf

        def callback(t: float, q: Any, q_d: Any = None) -> None:
            nonlocal last
            now = time.monotonic()
            if now - last < period:
                return
            last = now
            self.update(t, q, q_d)

        return callback

    def __repr__(self) -> str:
        return f"LiveView({self.arm.name!r}, {self.url}, updates={self.updates})"
