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

import base64
import contextlib
import functools
import html
import io
import json
import math
import os
import subprocess
import threading
import time
import warnings
import webbrowser
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from string import Template
from typing import Any, Self

import numpy as np
import pinocchio as pin

from ..exceptions import MissingExtraError, RobotLoadError, SensorError, ShapeError
from ..model.arm import Arm, load_arm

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

#: How to install the viewer's optional dependencies.
INSTALL_HINT = 'pip install "adaptive-ctrl[viewer]"'
#: meshcat path of the whole scene.
SCENE_PATH = "/meshcat/adaptive_ctrl"
#: meshcat path of the arm following ``q``.
ROBOT_PATH = f"{SCENE_PATH}/robot"
#: meshcat path of the translucent arm following ``q_d``.
GHOST_PATH = f"{SCENE_PATH}/ghost"
#: meshcat path of the traced paths of the end of the arm (``/actual`` and ``/desired``).
TRACE_PATH = f"{SCENE_PATH}/trace"

_GHOST_RGBA = (0.15, 0.75, 0.3, 0.3)
_TRACE_RGB = (0.85, 0.15, 0.1)
_DESIRED_TRACE_RGB = (0.1, 0.55, 0.2)
_SKELETON_LINK_RGBA = (0.3, 0.45, 0.75, 1.0)
_SKELETON_JOINT_RGBA = (0.25, 0.25, 0.28, 1.0)
_FOV_DEG = 75.0  # vertical field of view of meshcat's default camera
_MAX_TRACE_POINTS = 5000
_MAX_FRAMING_SAMPLES = 100


# -- optional dependency ---------------------------------------------------------------------
def _meshcat() -> Any:
    """Import meshcat, or raise MissingExtraError with the install hint."""
    try:
        with warnings.catch_warnings():
            # meshcat 0.3 imports zmq.eventloop.ioloop, deprecated since pyzmq 17.
            warnings.simplefilter("ignore", DeprecationWarning)
            import meshcat
            import meshcat.animation
            import meshcat.geometry
            import meshcat.path
            import meshcat.visualizer
            import umsgpack  # noqa: F401  (meshcat's message packer)
    except ImportError as err:
        raise MissingExtraError(
            f"the meshcat viewer needs the optional dependency 'meshcat', which cannot be "
            f"imported ({err}). Install it with: {INSTALL_HINT}"
        ) from err
    return meshcat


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


# -- geometry and kinematics -----------------------------------------------------------------
def _urdf_geometry(arm: Arm) -> tuple[Any, Any, Any]:
    """The arm's model rebuilt from its URDF with the visual and collision geometry.

    Locked joints are locked the way :func:`~adaptive_ctrl.model.load_arm` locked them, in the
    model and in the geometry together (``pin.buildReducedModel``), so that the geometry of
    merged bodies (the panda's hand and fingers) follows the link that carries it.
    """
    if arm.urdf_path is None:
        return arm.model, None, None
    urdf = str(arm.urdf_path)
    dirs = [str(p) for p in arm.package_dirs]
    try:
        full = pin.buildModelFromUrdf(urdf)
        visual = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.VISUAL, package_dirs=dirs)
    except (ValueError, RuntimeError) as err:
        raise RobotLoadError(
            f"cannot build the visual geometry of arm '{arm.name}' from '{urdf}': {err}"
        ) from err
    try:
        collision = pin.buildGeomFromUrdf(full, urdf, pin.GeometryType.COLLISION, package_dirs=dirs)
    except (ValueError, RuntimeError):
        collision = pin.GeometryModel()  # the ghost then uses the visual geometry
    model = full
    if arm.locked_joints:
        ids = []
        q_ref = pin.neutral(full)
        for name, value in arm.locked_joints.items():
            if not full.existJointName(name):
                raise RobotLoadError(
                    f"arm '{arm.name}' locks joint '{name}', which its URDF '{urdf}' lacks."
                )
            jid = full.getJointId(name)
            joint = full.joints[jid]
            if joint.nq == 2:
                q_ref[joint.idx_q : joint.idx_q + 2] = (math.cos(value), math.sin(value))
            else:
                q_ref[joint.idx_q] = value
            ids.append(jid)
        model, (visual, collision) = pin.buildReducedModel(full, [visual, collision], ids, q_ref)
    if tuple(model.names[1:]) != arm.joint_names or model.nq != arm.model.nq:
        raise RobotLoadError(
            f"the URDF '{urdf}' does not match arm '{arm.name}': after locking "
            f"{list(arm.locked_joints)} its joints are {list(model.names[1:])}, the arm's are "
            f"{list(arm.joint_names)}."
        )
    if not model.existFrame(arm.end_frame):
        raise RobotLoadError(f"the URDF '{urdf}' has no frame '{arm.end_frame}' (the end frame).")
    return model, visual, collision


def _skeleton(model: Any, end_frame: str) -> Any:
    """Simple link geometry from the kinematics: cylinders between joint origins, spheres at joints.

    Args:
        model: the arm's Pinocchio model.
        end_frame: the frame at the end of the arm; the last cylinder reaches it.

    Returns:
        A ``pin.GeometryModel`` of primitives attached to the model's joints.
    """
    import coal  # Pinocchio's collision library, a dependency of the pin package

    segments = [
        (int(model.parents[j]), np.array(model.jointPlacements[j].translation), model.names[j])
        for j in range(1, model.njoints)
    ]
    frame = model.frames[model.getFrameId(end_frame)]
    segments.append((int(frame.parentJoint), np.array(frame.placement.translation), end_frame))
    total = float(sum(np.linalg.norm(offset) for _, offset, _ in segments))
    radius = float(np.clip(0.025 * total, 0.004, 0.04)) if total > 0.0 else 0.02
    geometry = pin.GeometryModel()

    def add(name: str, joint: int, placement: Any, shape: Any, rgba: tuple[float, ...]) -> None:
        obj = pin.GeometryObject(name, joint, placement, shape)
        obj.meshColor = np.array(rgba)
        obj.overrideMaterial = True
        geometry.addGeometryObject(obj)

    ez = np.array([0.0, 0.0, 1.0])
    for parent, offset, child in segments:
        length = float(np.linalg.norm(offset))
        if length < 1e-9:
            continue
        rotation = pin.Quaternion.FromTwoVectors(ez, offset / length).toRotationMatrix()
        placement = pin.SE3(rotation, offset / 2.0)
        add(
            f"link_to_{child}",
            parent,
            placement,
            coal.Cylinder(radius, length),
            _SKELETON_LINK_RGBA,
        )
    add("base", 0, pin.SE3.Identity(), coal.Sphere(2.0 * radius), _SKELETON_JOINT_RGBA)
    for j in range(1, model.njoints):
        add(
            f"joint_{model.names[j]}",
            j,
            pin.SE3.Identity(),
            coal.Sphere(1.6 * radius),
            _SKELETON_JOINT_RGBA,
        )
    add(
        "end",
        int(frame.parentJoint),
        frame.placement,
        coal.Sphere(1.2 * radius),
        _SKELETON_JOINT_RGBA,
    )
    return geometry


class _ArmGeometry:
    """The arm's kinematic model with the geometry the viewer draws, placed by that model."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        model, visual, collision = _urdf_geometry(arm)
        self.skeleton = visual is None or visual.ngeoms == 0
        if self.skeleton:
            model = arm.model
            visual = _skeleton(model, arm.end_frame)
            collision = None
        self.model = model
        self.visual = visual
        self.ghost = collision if collision is not None and collision.ngeoms > 0 else visual
        self.data = model.createData()
        self.visual_data = visual.createData()
        self.ghost_data = self.ghost.createData()
        self.end_id = model.getFrameId(arm.end_frame)
        self._corners = [
            (i, c)
            for i, obj in enumerate(visual.geometryObjects)
            if (c := _box_corners(obj.geometry)) is not None
        ]

    def place(self, q: np.ndarray, ghost: bool = False) -> list[np.ndarray]:
        """World placements (4, 4) of the visual (or ghost) geometry at joint coordinates q."""
        geometry, data = (self.ghost, self.ghost_data) if ghost else (self.visual, self.visual_data)
        pin.forwardKinematics(self.model, self.data, self.arm.to_pinocchio(q))
        pin.updateGeometryPlacements(self.model, self.data, geometry, data)
        return [np.array(data.oMg[i].homogeneous) for i in range(geometry.ngeoms)]

    def end_positions(self, q: np.ndarray) -> np.ndarray:
        """Positions (M, 3) of the end frame at the rows of q (M, n) [m]."""
        out = np.empty((q.shape[0], 3))
        for k, row in enumerate(q):
            pin.forwardKinematics(self.model, self.data, self.arm.to_pinocchio(row))
            out[k] = pin.updateFramePlacement(self.model, self.data, self.end_id).translation
        return out

    def framing_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points [m] the camera should see at the rows of q (K, n).

        Returns:
            The kinematic points (joint origins and end frame) and those plus the corners of the
            bounding box of every visual geometry, each (M, 3).
        """
        skeleton: list[np.ndarray] = []
        boxes: list[np.ndarray] = []
        for row in q:
            pin.forwardKinematics(self.model, self.data, self.arm.to_pinocchio(row))
            skeleton.extend(
                np.array(self.data.oMi[j].translation) for j in range(self.model.njoints)
            )
            skeleton.append(
                np.array(pin.updateFramePlacement(self.model, self.data, self.end_id).translation)
            )
            if self._corners:
                pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
                for i, corners in self._corners:
                    M = self.visual_data.oMg[i]
                    boxes.append(corners @ np.asarray(M.rotation).T + np.asarray(M.translation))
        kinematic = np.array(skeleton)
        return kinematic, np.vstack([kinematic, *boxes])


def _box_corners(geometry: Any) -> np.ndarray | None:
    """The 8 corners (8, 3) of a geometry's local bounding box, if it has a finite one."""
    try:
        geometry.computeLocalAABB()
        lo = np.asarray(geometry.aabb_local.min_, dtype=float)
        hi = np.asarray(geometry.aabb_local.max_, dtype=float)
    except (AttributeError, RuntimeError, TypeError):
        return None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(hi - lo > 100.0):
        return None  # planes, half-spaces and other unbounded shapes
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )


def _scaled(placement: np.ndarray, scale: np.ndarray) -> np.ndarray:
    out = placement.copy()
    out[:3, :3] = out[:3, :3] * scale[None, :]
    return out


def _rgb_int(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in rgb[:3])
    return r * 256**2 + g * 256 + b


def _up_rotation(gravity: np.ndarray) -> np.ndarray:
    """Rotation from the world to the displayed scene taking -gravity to +z (meshcat's up)."""
    norm = float(np.linalg.norm(gravity))
    if norm < 1e-9:
        return np.eye(3)
    up = -np.asarray(gravity, dtype=float) / norm
    return np.array(pin.Quaternion.FromTwoVectors(up, np.array([0.0, 0.0, 1.0])).toRotationMatrix())


# -- the scene -------------------------------------------------------------------------------
class _Scene:
    """The arm, its ghost and the traced paths in one meshcat visualizer."""

    def __init__(self, vis: Any, geometry: _ArmGeometry, *, ghost: bool) -> None:
        from pinocchio.visualize import MeshcatVisualizer

        self.vis = vis
        self.geometry = geometry
        self.rotation = _up_rotation(geometry.arm.gravity)
        vis[SCENE_PATH].delete()
        robot = MeshcatVisualizer(geometry.model, None, geometry.visual)
        robot.initViewer(viewer=vis)
        robot.loadViewerModel(rootNodeName=ROBOT_PATH.removeprefix("/meshcat/"))
        self.robot_nodes = [
            f"{ROBOT_PATH}/visuals/{o.name}" for o in geometry.visual.geometryObjects
        ]
        self.robot_scales = [
            np.array(o.meshScale, dtype=float) for o in geometry.visual.geometryObjects
        ]
        self.ghost_nodes: list[str] = []
        self.ghost_scales: list[np.ndarray] = []
        if ghost:
            self.ghost_nodes = self._load_ghost(robot)

    def _load_ghost(self, robot: Any) -> list[str]:
        """Load the ghost's geometry, translucent, one node per geometry object.

        Meshes are sent as the triangles Pinocchio loaded (already scaled), so that the browser
        computes their normals: some collision meshes carry none.
        """
        import coal
        from pinocchio.visualize.meshcat_visualizer import loadMesh

        mg = _meshcat().geometry
        nodes = []
        self.ghost_scales = []
        for obj in self.geometry.ghost.geometryObjects:
            node = f"{GHOST_PATH}/{obj.name}"
            nodes.append(node)
            shape = None
            scale = np.array(obj.meshScale, dtype=float)
            if isinstance(obj.geometry, coal.ShapeBase):
                shape = robot.loadPrimitive(obj)
            elif isinstance(obj.geometry, coal.BVHModelBase | coal.Convex):
                shape = loadMesh(obj.geometry)
                scale = np.ones(3)
            self.ghost_scales.append(scale)
            if not isinstance(shape, mg.Geometry):
                continue  # an unsupported or empty shape: the ghost lacks that piece
            material = mg.MeshPhongMaterial(
                color=_rgb_int(_GHOST_RGBA), transparent=True, opacity=_GHOST_RGBA[3]
            )
            self.vis[node].set_object(shape, material)
        return nodes

    def frame(self, points: tuple[np.ndarray, np.ndarray]) -> None:
        """Turn and centre the scene on the points and aim the camera at them.

        Args:
            points: the kinematic points (M, 3) [m], whose best-fit plane (if they lie in one)
                the camera faces, and all the points (M', 3) [m] it must see.
        """
        R = self.rotation
        K = points[0] @ R.T  # displayed coordinates, base at the origin
        P = points[1] @ R.T
        center = 0.5 * (P.min(axis=0) + P.max(axis=0))
        reach = float(np.max(np.linalg.norm(P - center, axis=1)))
        radius = 1.1 * max(reach, 0.05) + 0.05
        direction = np.array([1.0, -0.9, 0.75])
        spread = K - K.mean(axis=0)
        s, vt = np.linalg.svd(spread, full_matrices=False)[1:]
        if s.size == 3 and s[0] > 1e-9 and s[2] <= 1e-6 * s[0]:  # a planar motion: face it
            normal = vt[2]
            if normal @ np.array([0.35, -1.0, 0.5]) < 0.0:
                normal = -normal
            direction = normal if abs(normal[2]) > 0.95 else normal + np.array([0.0, 0.0, 0.3])
        direction = direction / np.linalg.norm(direction)
        camera = direction * radius / math.tan(math.radians(_FOV_DEG) / 2.0)
        scene = np.eye(4)
        scene[:3, :3] = R
        scene[:3, 3] = -center
        self.vis[SCENE_PATH].set_transform(scene)
        self.vis["/Axes"].set_transform(scene)
        lowest = float(P[:, 2].min())
        floor = lowest - 0.05 if lowest < -0.02 else 0.0
        grid = np.eye(4)
        grid[:3, 3] = [-center[0], -center[1], floor - center[2]]
        self.vis["/Grid"].set_transform(grid)
        # The camera sits in meshcat's y-up frame "rotated": (x, y, z) -> (x, z, -y).
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(camera[0]), float(camera[2]), float(-camera[1])]
        )

    def pose(self, q: np.ndarray, ghost: bool = False) -> None:
        """Place the arm (or the ghost) at joint coordinates q (n,) now."""
        nodes = self.ghost_nodes if ghost else self.robot_nodes
        scales = self.ghost_scales if ghost else self.robot_scales
        placements = self.geometry.place(q, ghost)
        for node, M, scale in zip(nodes, placements, scales, strict=True):
            self.vis[node].set_transform(_scaled(M, scale))

    def line(self, name: str, points: np.ndarray, rgb: Sequence[float]) -> None:
        """Draw the polyline ``points`` (M, 3) [m] at ``TRACE_PATH/name``."""
        mg = _meshcat().geometry
        self.vis[f"{TRACE_PATH}/{name}"].set_object(
            mg.Line(
                mg.PointsGeometry(np.ascontiguousarray(points.T, dtype=np.float32)),
                mg.LineBasicMaterial(color=_rgb_int(rgb), linewidth=2.0),
            )
        )

    def animation(self, t: np.ndarray, q: np.ndarray, q_d: np.ndarray | None, fps: float) -> Any:
        """A meshcat Animation of the arm (and ghost) over t, resampled at fps, in real time."""
        animation = _meshcat().animation
        duration = float(t[-1] - t[0])
        frames = [float(k) for k in range(int(math.floor(duration * fps + 1e-9)) + 1)]
        if frames[-1] / fps < duration - 1e-9:
            frames.append(duration * fps)
        times = t[0] + np.array(frames) / fps
        anim = animation.Animation(default_framerate=fps)
        jobs = [(self.robot_nodes, q, False)]
        if q_d is not None and self.ghost_nodes:
            jobs.append((self.ghost_nodes, q_d, True))
        for nodes, series, ghost in jobs:
            resampled = np.column_stack(
                [np.interp(times, t, series[:, j]) for j in range(series.shape[1])]
            )
            positions: list[list[list[float]]] = [[] for _ in nodes]
            quaternions: list[list[list[float]]] = [[] for _ in nodes]
            for row in resampled:
                for i, M in enumerate(self.geometry.place(row, ghost)):
                    positions[i].append(M[:3, 3].tolist())
                    quaternions[i].append(pin.Quaternion(M[:3, :3]).coeffs().tolist())  # x y z w
            for i, node in enumerate(nodes):
                tracks = {
                    "position": animation.AnimationTrack(
                        "position", "vector3", list(frames), positions[i]
                    ),
                    "quaternion": animation.AnimationTrack(
                        "quaternion", "quaternion", list(frames), quaternions[i]
                    ),
                }
                anim.clips[self.vis[node].path] = animation.AnimationClip(tracks=tracks, fps=fps)
        return anim


def _decimate(rows: np.ndarray, limit: int) -> np.ndarray:
    if rows.shape[0] <= limit:
        return rows
    idx = np.unique(np.linspace(0, rows.shape[0] - 1, limit).round().astype(int))
    return rows[idx]


# -- recording the command stream ------------------------------------------------------------
class _Recorder:
    """A meshcat window that keeps the scene as meshcat's server does, and forwards commands.

    Passed as the ``window`` of a ``meshcat.Visualizer``, it sees every command: it keeps, per
    path, the last object, transform and value of each property, and the last animation (the
    tree meshcat's server keeps for a browser that connects later), and forwards the command to
    a real window (a meshcat server) when there is one.
    """

    def __init__(self, forward: Any = None) -> None:
        self.forward = forward
        self._nodes: dict[tuple[str, ...], dict[str, Any]] = {}
        self._animation: bytes | None = None

    @property
    def web_url(self) -> str | None:
        """The URL of the meshcat server the commands go to, if any."""
        return getattr(self.forward, "web_url", None)

    def send(self, command: Any) -> None:
        """Record a meshcat command (anything with ``lower()``) and forward it."""
        import umsgpack

        data = command.lower()
        kind = data["type"]
        path = tuple(p for p in str(data.get("path", "")).split("/") if p)
        packed = umsgpack.packb(data)
        if kind == "set_animation":
            self._animation = packed
        elif kind == "delete":
            if path:
                for key in [k for k in self._nodes if k[: len(path)] == path]:
                    del self._nodes[key]
            else:
                self._nodes.clear()
                self._animation = None
        else:
            node = self._nodes.setdefault(
                path, {"object": None, "properties": {}, "transform": None}
            )
            if kind == "set_object":
                node["object"] = packed
            elif kind == "set_transform":
                node["transform"] = packed
            elif kind == "set_property":
                node["properties"][data["property"]] = packed
        if self.forward is not None:
            self.forward.send(command)

    def commands(self) -> list[bytes]:
        """The msgpack-packed commands that rebuild the scene, the animation last."""
        out = []
        for node in self._nodes.values():
            if node["object"] is not None:
                out.append(node["object"])
            out.extend(node["properties"].values())
            if node["transform"] is not None:
                out.append(node["transform"])
        if self._animation is not None:
            out.append(self._animation)
        return out


# -- a meshcat server ------------------------------------------------------------------------
def _drain(stream: Any) -> None:
    for _ in iter(stream.readline, b""):
        pass


class _Server:
    """A meshcat server on localhost (a subprocess), stopped by :meth:`close`."""

    def __init__(self) -> None:
        meshcat = _meshcat()
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL
            self.window = meshcat.visualizer.ViewerWindow(
                zmq_url=None, start_server=True, server_args=[]
            )
        self.url: str = self.window.web_url
        self.process: subprocess.Popen[bytes] | None = self.window.server_proc
        # The server logs to its pipes; read them so that it never blocks on a full pipe.
        self._drains = [
            threading.Thread(target=_drain, args=(stream,), daemon=True)
            for stream in (self.window.server_proc.stdout, self.window.server_proc.stderr)
        ]
        for thread in self._drains:
            thread.start()

    def close(self) -> None:
        """Stop the server (idempotent)."""
        process, self.process = self.process, None
        if process is None:
            return
        self.window.zmq_socket.close(linger=0)
        process.terminate()
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        for thread in self._drains:
            thread.join(timeout=2.0)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def _connect(viewer: Any) -> tuple[_Server | None, Any]:
    """A window to draw in: the given visualizer's, or that of a new server."""
    if viewer is None:
        server = _Server()
        return server, server.window
    window = getattr(viewer, "window", None)
    if window is None or not hasattr(window, "send"):
        raise TypeError(f"viewer must be a meshcat.Visualizer; got {type(viewer).__name__}.")
    return None, window


# -- overlays and the page -------------------------------------------------------------------
def _overlay_png(
    t: np.ndarray, overlays: Mapping[str, np.ndarray], joint_names: Sequence[str]
) -> tuple[bytes, float, float]:
    """Per-joint plot of the overlays against t, as PNG bytes and the axes' x extent (0..1)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(joint_names)
    fig = Figure(figsize=(5.2, 0.9 + 1.35 * n), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for j, ax in enumerate(axes):
        for name, series in overlays.items():
            ax.plot(t, series[:, j], lw=1.2, label=name)
        ax.set_ylabel(joint_names[j], fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.set_xlim(float(t[0]), float(t[-1]))
    axes[0].legend(fontsize=7, loc="upper right", ncols=min(len(overlays), 4))
    axes[-1].set_xlabel("t [s]", fontsize=8)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.17, right=0.97, top=1.0 - 0.25 / height, bottom=0.55 / height)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", metadata={"Software": None})
    box = axes[0].get_position()
    return buffer.getvalue(), float(box.x0), float(box.x1)


_PAGE = Template(
    """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>$title</title>
<style>
html, body { margin: 0; height: 100%; overflow: hidden; font-family: sans-serif; }
#layout { display: flex; height: 100vh; }
#view { position: relative; flex: 1 1 auto; min-width: 0; }
#meshcat-pane { width: 100%; height: 100vh; overflow: hidden; }
#caption { position: absolute; left: 8px; bottom: 8px; padding: 4px 8px; font-size: 13px;
  background: rgba(255, 255, 255, 0.85); border-radius: 4px; pointer-events: none; }
#panel { flex: 0 0 auto; width: $panel_width; overflow-y: auto; background: #fff;
  border-left: 1px solid #ccc; }
#controls { position: relative; padding-bottom: 22px; }
#controls .dg.main { position: static !important; width: 100% !important; }
#legend { margin: 6px 8px; font-size: 12px; color: #333; }
.overlay { position: relative; }
.overlay img { display: block; width: 100%; }
.cursor { position: absolute; top: 0; bottom: 0; width: 1px; background: #d62728;
  pointer-events: none; }
</style>
</head>
<body>
<div id="layout">
<div id="view"><div id="meshcat-pane"></div>
<div id="caption">$caption, t = <span id="caption-time">0.00</span> s
(<span id="caption-range"></span>)</div></div>
<aside id="panel"><div id="controls"></div>
<p id="legend">$legend</p>
$overlay
</aside>
</div>
<script>
$meshcat_js
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {
  var commands = $commands;
  for (var i = 0; i < commands.length; i++) {
    var text = atob(commands[i]);
    var bytes = new Uint8Array(text.length);
    for (var k = 0; k < text.length; k++) { bytes[k] = text.charCodeAt(k); }
    viewer.handle_command_bytearray(bytes);
  }
})();
(function () {
  var info = $info;
  var animator = viewer.animator;
  document.getElementById("controls").appendChild(viewer.gui.domElement);
  viewer.gui.open();
  if (viewer.gui.__folders["Scene"]) { viewer.gui.__folders["Scene"].close(); }
  var end = info.t0 + info.duration;
  document.getElementById("caption-range").textContent =
    info.t0.toFixed(2) + " to " + end.toFixed(2) + " s";
  var label = document.getElementById("caption-time");
  var cursors = document.querySelectorAll(".cursor");
  function tick() {
    var tau = Math.min(Math.max(animator.time || 0, 0), info.duration);
    label.textContent = (info.t0 + tau).toFixed(2);
    var f = info.duration > 0 ? tau / info.duration : 0;
    for (var i = 0; i < cursors.length; i++) {
      var x0 = parseFloat(cursors[i].dataset.x0), x1 = parseFloat(cursors[i].dataset.x1);
      cursors[i].style.left = (100 * (x0 + (x1 - x0) * f)) + "%";
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  window.adaptiveCtrl = {
    viewer: viewer,
    info: info,
    seek: function (tau) {
      animator.play();
      animator.pause();
      animator.seek(tau);
      animator.display_progress(Math.min(Math.max(tau, 0), info.duration));
    },
    play: function () { animator.play(); },
    pause: function () { animator.pause(); }
  };
})();
</script>
</body>
</html>
"""
)


@functools.cache
def _meshcat_js() -> str:
    path = Path(_meshcat().__file__).parent / "viewer" / "dist" / "main.min.js"
    text = path.read_text(encoding="utf-8")
    return text.replace("</script", "<\\/script")


def _page(
    commands: Sequence[bytes],
    *,
    title: str,
    caption: str,
    legend: str,
    t0: float,
    duration: float,
    overlay: tuple[bytes, float, float] | None,
) -> str:
    block = ""
    if overlay is not None:
        png, x0, x1 = overlay
        src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        block = (
            '<div class="overlay">'
            f'<img alt="per-joint signals against time" src="{src}">'
            f'<div class="cursor" data-x0="{x0:.5f}" data-x1="{x1:.5f}"></div>'
            "</div>"
        )
    encoded = [base64.b64encode(c).decode("ascii") for c in commands]
    return _PAGE.substitute(
        title=html.escape(title),
        caption=html.escape(caption),
        legend=html.escape(legend),
        overlay=block,
        panel_width="min(40vw, 560px)" if overlay is not None else "270px",
        meshcat_js=_meshcat_js(),
        commands=json.dumps(encoded),
        info=json.dumps({"t0": t0, "duration": duration}),
    )


# -- replay ----------------------------------------------------------------------------------
class _OwnsServer:
    """A context manager that stops the meshcat server it started (a given viewer keeps running)."""

    _server: Any = None

    def close(self) -> None:
        """Stop the meshcat server this object started (a given viewer is left running)."""
        if self._server is not None:
            self._server.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Replay(_OwnsServer):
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
        recorder: _Recorder,
        server: _Server | None,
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
        return _page(
            self._recorder.commands(),
            title=title or f"{self.arm.name} replay",
            caption=self.arm.name,
            legend=self._legend,
            t0=self.t0,
            duration=self.duration,
            overlay=self._overlay,
        )

    def save_html(self, path: str | os.PathLike[str], title: str | None = None) -> Path:
        """Write :meth:`html` to ``path`` (folders created) and return the path."""
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(self.html(title), encoding="utf-8")
        return out

    def open(self) -> None:
        """Open the meshcat page in the default browser."""
        if self.url is None:
            raise RuntimeError("an offline replay has no server page; use save_html() instead.")
        webbrowser.open(self.url, new=2)

    def __repr__(self) -> str:
        where = self.url or "offline"
        return f"Replay({self.arm.name!r}, duration={self.duration:g} s, {where})"


def _legend(arm: Arm, *, ghost: bool, trace: bool, overlays: Mapping[str, Any]) -> str:
    parts = ["Solid: the arm at q."]
    if ghost:
        parts.append("Translucent green: the desired motion q_d.")
    if trace:
        parts.append(f"Red line: the path of {arm.end_frame}.")
        if ghost:
            parts.append("Green line: its desired path.")
    if overlays:
        parts.append(
            f"Plots: {', '.join(overlays)} per joint; the red cursor follows the animation."
        )
    return " ".join(parts)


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
    meshcat = _meshcat()
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number of frames per second; got {fps!r}.")
    the_arm = _as_arm(arm, result)
    motion = _Motion(the_arm, result, t, q, q_d, overlays, ghost)
    geometry = _ArmGeometry(the_arm)
    server, forward = (None, None) if offline else _connect(viewer)
    try:
        recorder = _Recorder(forward)
        vis = meshcat.Visualizer(window=recorder)
        scene = _Scene(vis, geometry, ghost=motion.q_d is not None)
        framing = [_decimate(motion.q, _MAX_FRAMING_SAMPLES)]
        if motion.q_d is not None:
            framing.append(_decimate(motion.q_d, _MAX_FRAMING_SAMPLES))
        scene.frame(geometry.framing_points(np.vstack(framing)))
        scene.pose(motion.q[0])
        if motion.q_d is not None:
            scene.pose(motion.q_d[0], ghost=True)
        if trace:
            scene.line(
                "actual", geometry.end_positions(_decimate(motion.q, _MAX_TRACE_POINTS)), _TRACE_RGB
            )
            if motion.q_d is not None:
                desired = geometry.end_positions(_decimate(motion.q_d, _MAX_TRACE_POINTS))
                scene.line("desired", desired, _DESIRED_TRACE_RGB)
        vis.set_animation(
            scene.animation(motion.t, motion.q, motion.q_d, float(fps)), play=autoplay
        )
        overlay = (
            _overlay_png(motion.t, motion.overlays, the_arm.joint_names)
            if motion.overlays
            else None
        )
        legend = _legend(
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
class LiveView(_OwnsServer):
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
        meshcat = _meshcat()
        if trace_points < 2:
            raise ValueError(f"trace_points must be >= 2; got {trace_points!r}.")
        self.arm = _as_arm(arm, None)
        self._geometry = _ArmGeometry(self.arm)
        self._server, window = _connect(viewer)
        try:
            self._vis = meshcat.Visualizer(window=window)
            self._scene = _Scene(self._vis, self._geometry, ghost=ghost)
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
                self._scene.line("actual", np.array(self._trace), _TRACE_RGB)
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
