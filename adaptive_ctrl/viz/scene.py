"""The meshcat scene of an arm, and the animation recorded from a motion.

The arm's geometry (URDF meshes, primitives or a skeleton from its kinematics), the ghost that
follows q_d, the traced paths of the end frame, the framing and the camera.
"""

from __future__ import annotations

import base64
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..exceptions import MissingExtraError, RobotLoadError
from ..model.arm import Arm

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
TRACE_RGB = (0.85, 0.15, 0.1)
DESIRED_TRACE_RGB = (0.1, 0.55, 0.2)
_SKELETON_LINK_RGBA = (0.3, 0.45, 0.75, 1.0)
_SKELETON_JOINT_RGBA = (0.25, 0.25, 0.28, 1.0)
_FOV_DEG = 75.0  # vertical field of view of meshcat's default camera
MAX_TRACE_POINTS = 5000
MAX_FRAMING_SAMPLES = 100


# -- optional dependency ---------------------------------------------------------------------
def load_meshcat() -> Any:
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


class ArmGeometry:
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


# -- meshes and their textures ---------------------------------------------------------------
_COLLADA = "{http://www.collada.org/2005/11/COLLADASchema}"


def package_roots(arm: Arm) -> dict[str, Path]:
    """The package folder of each mesh that the arm's URDF names by a ``package://`` URI.

    Returns:
        ``{real path of the mesh file: real path of the folder of the package it names}``.
    """
    from lxml import etree

    if arm.urdf_path is None:
        return {}
    roots: dict[str, Path] = {}
    tree = etree.parse(str(arm.urdf_path), etree.XMLParser(resolve_entities=False))
    for element in tree.iter("mesh"):
        filename = element.get("filename") or ""
        if not filename.startswith("package://"):
            continue
        rest = filename.removeprefix("package://")
        package = rest.split("/", 1)[0]
        for folder in arm.package_dirs:
            candidate = Path(folder) / rest
            if candidate.is_file():
                roots[os.path.realpath(candidate)] = Path(os.path.realpath(Path(folder) / package))
                break
    return roots


def collada_textures(
    mesh: str | os.PathLike[str], package: Path | None = None, package_dirs: Sequence[Path] = ()
) -> tuple[dict[str, str], list[str]]:
    """The texture images of a Collada mesh that a replay may carry, as data URLs.

    A texture (``<library_images><image><init_from>``) is read only if its real path (links
    followed) lies inside the mesh's own folder or inside ``package``, the folder of the package
    that the mesh's ``package://`` URI names; a ``package://`` texture is looked up in
    ``package_dirs`` and must lie inside its own package. Any other texture is left out: its
    name maps to ``""`` (no image) and it is listed in the warnings.

    Returns:
        ``({name in the file: data URL or ""}, [warning for each texture left out])``.
    """
    from lxml import etree

    mesh = Path(os.path.abspath(mesh))
    folder = Path(os.path.realpath(mesh.parent))
    tree = etree.parse(str(mesh), etree.XMLParser(resolve_entities=False, no_network=True))
    resources: dict[str, str] = {}
    dropped: list[str] = []
    for element in tree.iter(f"{_COLLADA}init_from", "init_from"):
        if element.getparent() is None or etree.QName(element.getparent()).localname != "image":
            continue
        name = (element.text or "").strip()
        if not name or name in resources:
            continue
        allowed = [folder] if package is None else [folder, package]
        if name.startswith("package://"):
            rest = name.removeprefix("package://")
            top = rest.split("/", 1)[0]
            candidates = [Path(d) / rest for d in package_dirs]
            allowed = [Path(os.path.realpath(Path(d) / top)) for d in package_dirs]
        else:
            plain = Path(name.removeprefix("file://"))
            candidates = [plain if plain.is_absolute() else mesh.parent / plain]
        found = next((Path(os.path.realpath(c)) for c in candidates if c.is_file()), None)
        if found is None or not any(found.is_relative_to(root) for root in allowed):
            where = "is not found" if found is None else "lies outside the mesh's folder"
            if found is not None and package is not None:
                where += f" and its package '{package}'"
            dropped.append(
                f"mesh '{mesh}': texture '{name}' {where}; the replay shows the mesh without it."
            )
            resources[name] = ""
            continue
        data = base64.b64encode(found.read_bytes()).decode("ascii")
        resources[name] = f"data:image/png;base64,{data}"
    return resources, dropped


def _visualizer_class() -> type:
    """Pinocchio's MeshcatVisualizer, loading Collada textures only by :func:`collada_textures`."""
    from pinocchio.visualize import MeshcatVisualizer
    from pinocchio.visualize.meshcat_visualizer import DaeMeshGeometry

    mg = load_meshcat().geometry

    class SafeDae(DaeMeshGeometry):
        def __init__(self, raw: str, resources: Mapping[str, str]) -> None:
            mg.ReferenceSceneElement.__init__(self)
            self.path = None
            self.material = None
            self.intrinsic_transform = mg.tf.identity_matrix()
            self.dae_raw = raw
            self.img_resources = dict(resources)

    class Visualizer(MeshcatVisualizer):
        package_roots: Mapping[str, Path] = {}
        package_dirs: Sequence[Path] = ()

        def loadMeshFromFile(self, geometry_object: Any) -> Any:  # noqa: N802 (Pinocchio's)
            path = geometry_object.meshPath
            if not path or Path(path).suffix.lower() != ".dae":
                return super().loadMeshFromFile(geometry_object)
            resources, dropped = collada_textures(
                path, self.package_roots.get(os.path.realpath(path)), self.package_dirs
            )
            for message in dropped:
                warnings.warn(message, UserWarning, stacklevel=2)
            return SafeDae(Path(path).read_text(encoding="utf-8"), resources)

    return Visualizer


# -- the scene -------------------------------------------------------------------------------
class Scene:
    """The arm, its ghost and the traced paths in one meshcat visualizer."""

    def __init__(self, vis: Any, geometry: ArmGeometry, *, ghost: bool) -> None:
        self.vis = vis
        self.geometry = geometry
        self.rotation = _up_rotation(geometry.arm.gravity)
        vis[SCENE_PATH].delete()
        robot = _visualizer_class()(geometry.model, None, geometry.visual)
        robot.package_roots = package_roots(geometry.arm)
        robot.package_dirs = geometry.arm.package_dirs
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

        mg = load_meshcat().geometry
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
        mg = load_meshcat().geometry
        self.vis[f"{TRACE_PATH}/{name}"].set_object(
            mg.Line(
                mg.PointsGeometry(np.ascontiguousarray(points.T, dtype=np.float32)),
                mg.LineBasicMaterial(color=_rgb_int(rgb), linewidth=2.0),
            )
        )

    def animation(self, t: np.ndarray, q: np.ndarray, q_d: np.ndarray | None, fps: float) -> Any:
        """A meshcat Animation of the arm (and ghost) over t, resampled at fps, in real time."""
        animation = load_meshcat().animation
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


def decimate(rows: np.ndarray, limit: int) -> np.ndarray:
    """At most ``limit`` rows, evenly spaced, the first and the last kept."""
    if rows.shape[0] <= limit:
        return rows
    idx = np.unique(np.linspace(0, rows.shape[0] - 1, limit).round().astype(int))
    return rows[idx]


# -- recording the command stream ------------------------------------------------------------
class Recorder:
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
