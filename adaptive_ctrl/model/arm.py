"""Loading a serial robot arm from a URDF, with its joint-coordinate map and an inertia audit.

An :class:`Arm` wraps a ``pin.Model`` (never subclassed, never decorated with attributes) and
adds what a tracking study needs around it: the n joint names, the bodies they carry, the map
between the user's n joint coordinates and Pinocchio's configuration vector, limits and gravity.

The user's coordinates are n numbers, one per joint, in rad (revolute and continuous joints) or m
(prismatic joints). Pinocchio stores a continuous (unbounded revolute) joint as the pair
(cos q, sin q); :meth:`Arm.to_pinocchio` and :meth:`Arm.from_pinocchio` convert. Velocities have
the same n components in both conventions.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import tomllib
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..exceptions import InertiaError, RobotLoadError, ShapeError, UnsupportedJointError
from . import urdf as _urdf
from .inertia import InertiaRepair, describe_miss, inside, nearest_physical, tolerance_for

__all__ = [
    "Arm",
    "InertiaRepair",
    "InertiaReport",
    "audit_inertia",
    "bundled_robots",
    "load_arm",
    "modified_urdf",
]

#: Joints locked by default when an example-robot-data arm is loaded for an arm study. Locking a
#: joint welds the bodies it carries to its parent at the reference value, so Pinocchio merges
#: their inertia into the parent body (``pin.buildReducedModel``).
_DEFAULT_LOCKED: dict[str, tuple[str, ...]] = {
    "panda": ("panda_finger_joint1", "panda_finger_joint2"),
}

_JOINT_KINDS = {
    "JointModelFreeFlyer": "floating",
    "JointModelPlanar": "planar",
    "JointModelSpherical": "spherical",
    "JointModelSphericalZYX": "spherical (ZYX)",
    "JointModelTranslation": "translation (3-DOF)",
    "JointModelComposite": "composite",
    "JointModelUniversal": "universal",
    "JointModelMimic": "mimic",
    "JointModelEllipsoid": "ellipsoid",
    "JointModelHelicalUnaligned": "helical",
}

_GRAVITY_DEFAULT = (0.0, 0.0, -9.81)


def _robots_root() -> Path:
    """Folder holding the bundled robots: package data when installed, else the source tree."""
    try:
        installed = Path(str(resources.files("adaptive_ctrl") / "robots"))
        if installed.is_dir():
            return installed
    except (ModuleNotFoundError, TypeError):  # pragma: no cover - exotic importers
        pass
    return Path(__file__).resolve().parents[2] / "robots"


def bundled_robots() -> tuple[str, ...]:
    """Names of the robots shipped with the package (folders of ``robots/`` with a robot.toml)."""
    root = _robots_root()
    if not root.is_dir():
        return ()
    return tuple(sorted(p.parent.name for p in root.glob("*/robot.toml")))


_ERD_LOADER_FIXES = {"ur3": "UR3Loader"}
"""example-robot-data names whose registered loader loads another robot, and the right one."""


def _example_robot_data_names() -> tuple[str, ...]:
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError:  # pragma: no cover - it is a dependency
        return ()
    return tuple(sorted(ROBOTS))


@dataclass(frozen=True)
class InertiaReport:
    """The inertia audit of one moving body.

    Attributes:
        link: name of the body (the URDF link carried by the joint, merged links included).
        joint: name of the joint that moves it.
        mass: its mass [kg].
        principal_moments: eigenvalues of its rotational inertia about the CoM [kg m^2].
        problems: what is wrong with it; empty when the body is physical.
    """

    link: str
    joint: str
    mass: float
    principal_moments: tuple[float, float, float]
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """Whether the body passed the audit."""
        return not self.problems

    def describe(self) -> str:
        """One line: the link, its mass, its principal moments and its problems."""
        moments = ", ".join(f"{x:.6g}" for x in self.principal_moments)
        verdict = "ok" if self.ok else "; ".join(self.problems)
        return (
            f"link '{self.link}' (joint '{self.joint}'): mass {self.mass:.6g} kg, "
            f"principal moments ({moments}) kg m^2: {verdict}"
        )


def _audit_body(link: str, joint: str, inertia: pin.Inertia) -> InertiaReport:
    mass = float(inertia.mass)
    moments = np.linalg.eigvalsh(np.asarray(inertia.inertia))
    problems = []
    if not mass > 0.0:
        problems.append("mass must be > 0")
    scale = max(float(np.max(np.abs(moments))), 1e-300)
    if not np.all(np.isfinite(moments)):
        problems.append("rotational inertia must be positive definite (it is not finite)")
    elif np.any(moments <= 1e-12 * scale):
        problems.append(
            "rotational inertia must be positive definite: "
            + describe_miss(np.asarray(inertia.inertia))
        )
    else:
        total = float(np.sum(moments))
        # Triangle inequality of principal moments: each is at most the sum of the other two.
        if np.any(2.0 * moments > total * (1.0 + 1e-9)):
            problems.append(
                "principal moments violate the triangle inequality (I_a <= I_b + I_c): "
                + describe_miss(np.asarray(inertia.inertia))
            )
    m0, m1, m2 = (float(x) for x in moments)
    return InertiaReport(link, joint, mass, (m0, m1, m2), tuple(problems))


def audit_inertia(model: pin.Model) -> list[InertiaReport]:
    """Audit the inertia of every moving body of a Pinocchio model.

    Every body must have mass > 0 and a positive-definite rotational inertia whose principal
    moments satisfy the triangle inequality.

    Args:
        model: a Pinocchio model.

    Returns:
        One report per joint (i.e. per moving body), in joint order.
    """
    bodies = _body_names(model)
    return [
        _audit_body(bodies[j - 1], model.names[j], model.inertias[j])
        for j in range(1, model.njoints)
    ]


def _body_names(model: pin.Model) -> list[str]:
    """Name of the first body frame carried by each joint (the URDF child link)."""
    names = []
    for j in range(1, model.njoints):
        name = model.names[j]
        for frame in model.frames:
            if frame.type == pin.FrameType.BODY and frame.parentJoint == j:
                name = frame.name
                break
        names.append(name)
    return names


@contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Capture what C++ code writes to file descriptor 2 (urdfdom's parse errors).

    Yields a list that holds the captured text once the block is left. When descriptor 2
    cannot be redirected, nothing is captured and the output goes where it went.
    """
    out: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield out
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace"))


def _parser_errors(text: str) -> list[str]:
    """The 'Error:' messages of urdfdom's log, without their source locations."""
    return [
        line.split(":", 1)[1].strip()
        for line in text.splitlines()
        if line.startswith("Error:") and line.split(":", 1)[1].strip()
    ]


def _read_urdf(path: Path) -> tuple[pin.Model, _urdf.UrdfInfo]:
    """Check a URDF's structure (:func:`~adaptive_ctrl.model.urdf.validate`), then load it.

    urdfdom reports the values it cannot read (a mass that is not a number, ...) on the C++
    standard error and drops the element; its messages are captured and become the error.
    """
    _, info = _urdf.validate(path)
    with _captured_stderr() as log:
        try:
            model: pin.Model | None = pin.buildModelFromUrdf(str(path))
            failure: Exception | None = None
        except Exception as err:  # any parser failure means a bad file
            model, failure = None, err
    text = "".join(log)
    errors = _parser_errors(text)
    if failure is not None or errors or model is None:
        detail = "; ".join(errors) if errors else str(failure)
        raise RobotLoadError(
            f"URDF file '{path}' is not a valid URDF: {detail}. Fix the element that this names."
        ) from failure
    if text:
        sys.stderr.write(text)  # the parser's warnings, as they would have been shown
    return model, info


def _check_joints(model: pin.Model, origin: str) -> None:
    if model.njoints <= 1:
        raise RobotLoadError(
            f"{origin} has no moving joint: an arm needs at least one revolute, continuous or "
            "prismatic joint."
        )
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nv != 1:
            short = joint.shortname()
            kind = _JOINT_KINDS.get(short, short)
            raise UnsupportedJointError(
                f"joint '{model.names[j]}' of {origin} is a {kind} joint ({short}, {joint.nv} "
                "DOF): only 1-DOF joints (revolute, continuous, prismatic) are supported. Lock "
                "it with locked_joints=[...] or remove it from the URDF."
            )


class Arm:
    """A fixed-base serial arm with n one-degree-of-freedom joints.

    Build one with :func:`load_arm`. The wrapped ``model`` is owned by the Arm: treat it as
    read-only (copy it with ``pin.Model(arm.model)`` to modify it).

    Attributes:
        name: the robot's name.
        model: the ``pin.Model`` (gravity set, locked joints removed).
        n: number of joints (= ``model.nv``).
        joint_names: names of the n joints, base to tip.
        body_names: name of the body each joint carries (merged links included).
        end_frame: name of the frame at the end of the arm (for traced paths).
        urdf_path: the URDF the arm came from, if any.
        package_dirs: folders where mesh paths of the URDF are resolved.
        locked_joints: the joints that were locked, with their values.
        joint_units: the unit of each joint coordinate: ``"rad"`` (revolute, continuous) or
            ``"m"`` (prismatic).
        inertia_repairs: the bodies whose rotational inertia ``repair_inertia`` moved into the
            physical set, and by how much (empty when none was moved).
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        urdf_path: Path | None = None,
        package_dirs: Sequence[Path] = (),
        end_frame: str | None = None,
        locked_joints: Mapping[str, float] | None = None,
        inertia_repairs: Sequence[InertiaRepair] = (),
    ) -> None:
        _check_joints(model, f"robot '{name}'")
        self.model = model
        self.name = name
        self.n = int(model.nv)
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.body_names: tuple[str, ...] = tuple(_body_names(model))
        self.urdf_path = urdf_path
        self.package_dirs: tuple[Path, ...] = tuple(package_dirs)
        self.locked_joints: dict[str, float] = dict(locked_joints or {})
        self.inertia_repairs: tuple[InertiaRepair, ...] = tuple(inertia_repairs)
        self.end_frame = end_frame or self._default_end_frame()
        if not model.existFrame(self.end_frame):
            names = sorted({f.name for f in model.frames})
            raise RobotLoadError(
                f"end frame '{self.end_frame}' is not a frame of '{name}': {names}"
            )
        idx_q = np.array([model.joints[j].idx_q for j in range(1, model.njoints)])
        nqs = np.array([model.joints[j].nq for j in range(1, model.njoints)])
        continuous = nqs == 2
        self._continuous = np.flatnonzero(continuous)
        self._regular = np.flatnonzero(~continuous)
        self._pin_cos = idx_q[continuous]
        self._pin_sin = idx_q[continuous] + 1
        self._pin_regular = idx_q[~continuous]
        self._identity_map = not continuous.any()
        lower = np.full(self.n, -np.inf)
        upper = np.full(self.n, np.inf)
        lower[self._regular] = model.lowerPositionLimit[self._pin_regular]
        upper[self._regular] = model.upperPositionLimit[self._pin_regular]
        for arr in (lower, upper):
            arr[~np.isfinite(arr) | (np.abs(arr) > 1e10)] = np.nan
        # URDF joints without limits parse as +-max float: report them as unbounded.
        # A joint whose limits are empty (lower >= upper, e.g. <limit lower="0" upper="0">) is
        # unbounded too.
        empty = lower >= upper
        lower = np.where(np.isnan(lower) | empty, -np.inf, lower)
        upper = np.where(np.isnan(upper) | empty, np.inf, upper)
        self.lower = _frozen(lower)
        self.upper = _frozen(upper)
        self.velocity_limit = _frozen(np.asarray(model.velocityLimit, dtype=float))
        self.effort_limit = _frozen(np.asarray(model.effortLimit, dtype=float))
        self.continuous = _frozen(continuous)
        self.joint_units: tuple[str, ...] = tuple(
            "m" if _prismatic(model.joints[j].shortname()) else "rad"
            for j in range(1, model.njoints)
        )

    # -- properties -------------------------------------------------------------------------
    @property
    def gravity(self) -> np.ndarray:
        """Gravity acceleration in the world frame [m/s^2], shape (3,)."""
        return np.array(self.model.gravity.linear, dtype=float)

    @property
    def armature(self) -> np.ndarray:
        """Rotor inertia reflected to each joint [kg m^2 or kg], shape (n,)."""
        return np.array(self.model.armature, dtype=float)

    @property
    def damping(self) -> np.ndarray:
        """Viscous joint damping from the URDF ``<dynamics>`` tags [N m s/rad], shape (n,)."""
        return np.array(self.model.damping, dtype=float)

    @property
    def friction(self) -> np.ndarray:
        """Coulomb joint friction from the URDF ``<dynamics>`` tags [N m], shape (n,)."""
        return np.array(self.model.friction, dtype=float)

    def neutral(self) -> np.ndarray:
        """The zero of the joint coordinates, moved inside the limits where 0 is outside."""
        q = np.zeros(self.n)
        return np.clip(q, self.lower, self.upper)

    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """A configuration drawn uniformly within the limits (+-pi for unbounded joints)."""
        lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
        return rng.uniform(lo, hi)

    # -- coordinates ------------------------------------------------------------------------
    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Map the user's joint coordinates (n,) to Pinocchio's configuration vector (nq,)."""
        if self._identity_map:
            return np.asarray(q, dtype=float)
        q = np.asarray(q, dtype=float)
        out = np.empty(self.model.nq)
        out[self._pin_regular] = q[self._regular]
        angles = q[self._continuous]
        out[self._pin_cos] = np.cos(angles)
        out[self._pin_sin] = np.sin(angles)
        return out

    def from_pinocchio(self, q_pin: np.ndarray) -> np.ndarray:
        """Map a Pinocchio configuration (nq,) to the user's joint coordinates (n,).

        A continuous joint's angle is returned in (-pi, pi].
        """
        q_pin = np.asarray(q_pin, dtype=float)
        if self._identity_map:
            return q_pin.copy()
        out = np.empty(self.n)
        out[self._regular] = q_pin[self._pin_regular]
        out[self._continuous] = np.arctan2(q_pin[self._pin_sin], q_pin[self._pin_cos])
        return out

    def check_configuration(self, q: Any, what: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of shape (n,), or raise ShapeError naming ``what``."""
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.n,):
            raise ShapeError(
                f"{what} has shape {arr.shape}; arm '{self.name}' needs shape ({self.n},) "
                f"(joints {list(self.joint_names)})."
            )
        if not np.all(np.isfinite(arr)):
            raise ShapeError(f"{what} has non-finite entries: {arr}.")
        return arr

    def _default_end_frame(self) -> str:
        last_joint = self.model.njoints - 1
        best = None
        for frame in self.model.frames:
            if frame.parentJoint == last_joint and frame.type == pin.FrameType.BODY:
                best = frame.name  # the last body frame on the last joint: the tip-most link
        return best or self.model.names[last_joint]

    def audit(self) -> list[InertiaReport]:
        """The inertia audit of every moving body (see :func:`audit_inertia`)."""
        return audit_inertia(self.model)

    def __repr__(self) -> str:
        return f"Arm({self.name!r}, n={self.n}, joints={list(self.joint_names)})"


def _prismatic(shortname: str) -> bool:
    """Whether a Pinocchio joint model slides (PX, PY, PZ, PrismaticUnaligned)."""
    return shortname.startswith("JointModelP") and shortname != "JointModelPlanar"


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr)
    arr.setflags(write=False)
    return arr


def _resolve(source: str | Path) -> tuple[pin.Model, dict[str, Any]]:
    """Find and parse a robot; return its model and what we know about it."""
    text = str(source)
    looks_like_path = isinstance(source, Path) or text.endswith(".urdf") or "/" in text
    if not looks_like_path and text in bundled_robots():
        folder = _robots_root() / text
        with open(folder / "robot.toml", "rb") as fh:
            meta = tomllib.load(fh)
        path = folder / meta.get("urdf", f"{text}.urdf")
        model, info = _read_urdf(path)
        return model, {
            "name": text,
            "info": info,
            "urdf_path": path,
            "files": [folder / "robot.toml", path],
            "package_dirs": [folder],
            "gravity": meta.get("gravity"),
            "end_frame": meta.get("end_frame"),
        }
    if not looks_like_path:
        erd_names = _example_robot_data_names()
        if text in erd_names:
            from example_robot_data import robots_loader as erd

            # example-robot-data-loaders 5.0 maps "ur3" to its UR5 loader; load the UR3 files.
            fixed = _ERD_LOADER_FIXES.get(text)
            robot_loader = getattr(erd, fixed)() if fixed else erd.loader(text)
            model = robot_loader.robot.model.copy()
            urdf = Path(robot_loader.df_path)
            return model, {
                "name": text,
                "info": _urdf.lenient_info(urdf),
                "urdf_path": urdf,
                "package_dirs": [Path(robot_loader.model_path).parent.parent, urdf.parent],
                "gravity": None,
                "end_frame": None,
            }
        raise RobotLoadError(
            f"unknown robot '{text}': give a path to a URDF file, a bundled robot "
            f"{list(bundled_robots())}, or an example-robot-data name {list(erd_names)}."
        )
    path = Path(source).expanduser().resolve()
    model, info = _read_urdf(path)
    return model, {
        "name": model.name or path.stem,
        "info": info,
        "urdf_path": path,
        "package_dirs": [path.parent, *path.parents[:2]],
        "gravity": None,
        "end_frame": None,
    }


def robot_files(source: str | Path) -> list[Path]:
    """The files that ``load_arm(source)`` reads: the URDF, and a bundled robot's robot.toml.

    Meshes are not listed (they do not enter the dynamics).

    Raises:
        RobotLoadError: as :func:`load_arm` for a source it cannot find or read.
    """
    meta = _resolve(source)[1]
    return [Path(p) for p in meta.get("files", [meta["urdf_path"]])]


def load_arm(
    source: str | Path,
    *,
    locked_joints: Sequence[str] | Mapping[str, float | None] | None = None,
    gravity: Sequence[float] | None = None,
    armature: float | Sequence[float] | None = None,
    check_inertia: bool = True,
    repair_inertia: float | None = None,
    lock_gripper: bool = False,
    tip: str | None = None,
) -> Arm:
    """Load a fixed-base arm: a serial chain, or a tree (whole, or one chain of it by ``tip``).

    Args:
        source: a bundled robot name (``"paper_2dof"``), an example-robot-data name
            (``"panda"``, ``"ur5"``, ``"kinova"``, ``"xarm7"``, ``"double_pendulum"``, ...), or the
            path of a URDF file (mesh paths are resolved relative to it).
        locked_joints: joints to weld at a value (a list of names, locked at 0 or the nearest
            limit, or a mapping name -> value [rad or m], ``None`` for that default). Their
            bodies are merged into the parent body. ``None`` uses the robot's default: for
            ``"panda"`` the two finger joints (where the file has them), so the hand and fingers
            become part of link 7; no joint otherwise. Pass ``[]`` to lock none.
        gravity: gravity acceleration in the world frame [m/s^2]. ``None`` uses the bundled
            robot's own vector (``robot.toml``) or (0, 0, -9.81).
        armature: rotor inertia reflected to each joint [kg m^2], a scalar or (n,). ``None`` keeps
            what the model has (zero, or the rotor parameters of an SRDF).
        check_inertia: audit the inertia of every moving body (mass > 0, positive-definite
            inertia obeying the triangle inequality). ``False`` skips the audit: the model checks
            may then fail and controllers may divide by zero.
        lock_gripper: also lock every gripper: each chain of ``<mimic>`` joints (the joint they
            follow and all that follow it) and every joint of the bodies the chain carries.
        tip: take one chain of a tree: the link at its end (e.g. ``"left_hand"``); every joint
            not on the path from the root to that link is locked, and the link is the arm's
            end frame. ``None`` keeps the whole tree (every joint that is not locked moves).
        repair_inertia: a relative tolerance, e.g. ``0.01``: every moving body whose rotational
            inertia lies outside the physical set, or on its edge (a flat body, I_a = I_b + I_c),
            by at most this much is moved to the nearest inertia inside it (in the Frobenius norm,
            ||I_new - I||_F <= repair_inertia ||I||_F; the principal axes, the mass and the CoM
            stay); ``arm.inertia_repairs`` says how far each moved. ``None`` (default) moves
            nothing. A body beyond the tolerance is refused by the audit, which says by how much
            it misses.

    Returns:
        The :class:`Arm`.

    Raises:
        RobotLoadError: the source is unknown; the file is missing, empty, not UTF-8, not XML or
            not a ``<robot>``; its links and joints are not one tree (a closed loop, two roots, a
            duplicate name, a joint naming a missing link); a moving joint's axis is zero or
            malformed; no moving joint is left; or a locked joint name is not in the model. The
            message names the file and the element.
        UnsupportedJointError: a joint that stays is not a 1-DOF joint (floating, planar,
            spherical, ...) or is a mimic joint; the message names the joint and its type (and
            the joint a mimic joint follows).
        InertiaError: a moving body fails the audit; the message names the link, its mass, its
            principal moments, by how much they miss the physical set and the ``repair_inertia``
            that would move it.
    """
    model, meta = _resolve(source)
    name = meta["name"]
    if locked_joints is None:
        # The robot's default locks, where its file has those joints.
        locked_joints = [j for j in _DEFAULT_LOCKED.get(name, ()) if model.existJointName(j)]
    requested: dict[str, float | None] = dict(
        locked_joints.items()
        if isinstance(locked_joints, Mapping)
        else ((j, None) for j in locked_joints)
    )
    if lock_gripper:
        for joint_name in _gripper_joints(model, meta["info"].mimics):
            requested.setdefault(joint_name, None)
    if tip is not None:
        for joint_name in _off_path(model, tip, name):
            requested.setdefault(joint_name, None)
        meta["end_frame"] = tip
    locked = _lock_values(model, requested, name)
    if locked:
        ids = [model.getJointId(j) for j in locked]
        q_ref = pin.neutral(model)
        for joint_name, value in locked.items():
            joint = model.joints[model.getJointId(joint_name)]
            if joint.nq == 2:
                q_ref[joint.idx_q : joint.idx_q + 2] = (np.cos(value), np.sin(value))
            else:
                q_ref[joint.idx_q] = value
        model = pin.buildReducedModel(model, ids, q_ref)
        if model.nv == 0:
            raise RobotLoadError(
                f"robot '{name}' has no moving joint left once {sorted(locked)} are locked: an "
                "arm needs at least one joint; lock fewer joints."
            )
    _check_joints(model, f"robot '{name}'")
    _check_mimics(model, meta["info"], name, meta["urdf_path"])
    g = gravity if gravity is not None else meta["gravity"]
    g = _GRAVITY_DEFAULT if g is None else g
    g_arr = np.asarray(g, dtype=float)
    if g_arr.shape != (3,) or not np.all(np.isfinite(g_arr)):
        raise ShapeError(f"gravity must be 3 finite numbers [m/s^2]; got {g!r}.")
    model.gravity = pin.Motion(g_arr, np.zeros(3))
    if armature is not None:
        arm_in = np.asarray(armature, dtype=float)
        if arm_in.ndim > 1 or arm_in.size not in (1, model.nv):
            raise ShapeError(
                f"armature has shape {arm_in.shape}; robot '{name}' has {model.nv} joints: give "
                f"one rotor inertia [kg m^2] or {model.nv}."
            )
        arm_arr = np.broadcast_to(arm_in, (model.nv,)).copy()
        if np.any(arm_arr < 0) or not np.all(np.isfinite(arm_arr)):
            raise ShapeError(f"armature must be finite and >= 0; got {armature!r}.")
        model.armature = arm_arr
    repairs = [] if repair_inertia is None else _repair(model, _tolerance(repair_inertia))
    if check_inertia:
        bad = [r for r in audit_inertia(model) if not r.ok]
        if bad:
            raise InertiaError(_inertia_message(model, bad, name, meta, repair_inertia))
    return Arm(
        model,
        name=name,
        urdf_path=meta["urdf_path"],
        package_dirs=meta["package_dirs"],
        end_frame=meta["end_frame"],
        locked_joints=locked,
        inertia_repairs=repairs,
    )


def _tolerance(value: Any) -> float:
    try:
        tol = float(value)
    except (TypeError, ValueError):
        tol = math.nan
    if isinstance(value, bool) or not (math.isfinite(tol) and tol >= 0.0):
        raise RobotLoadError(
            f"repair_inertia must be a relative tolerance >= 0 (e.g. 0.01 for 1 %), or None to "
            f"repair nothing; got {value!r}."
        )
    return tol


def _repair(model: pin.Model, tolerance: float) -> list[InertiaRepair]:
    """Move every body within ``tolerance`` of the physical set inside it, in place."""
    names = _body_names(model)
    out = []
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        tensor = np.asarray(inertia.inertia, dtype=float)
        if not (inertia.mass > 0.0 and np.all(np.isfinite(tensor))) or inside(tensor):
            continue
        nearest = nearest_physical(tensor)
        if nearest is None or nearest[1] > tolerance:
            continue  # the audit refuses it, with its miss
        repaired, distance = nearest
        model.inertias[j] = pin.Inertia(float(inertia.mass), np.array(inertia.lever), repaired)
        before = np.linalg.eigvalsh(tensor)
        after = np.linalg.eigvalsh(repaired)
        out.append(
            InertiaRepair(
                names[j - 1],
                model.names[j],
                (float(before[0]), float(before[1]), float(before[2])),
                (float(after[0]), float(after[1]), float(after[2])),
                distance,
                repaired - tensor,
            )
        )
    return out


def modified_urdf(
    source: str | Path,
    *,
    out: str | Path,
    mass_scale: float = 1.0,
    link_mass_scale: Mapping[str, float] | None = None,
    scale_inertia: bool = True,
    payload: Sequence[Any] | None = None,
) -> Path:
    """Write a copy of a robot's URDF with other link masses or a payload: a plant that differs.

    The plant of a study can load the copy while the controller keeps the nominal robot::

        nominal = load_arm("paper_2dof")
        path = modified_urdf("paper_2dof", mass_scale=1.2, out="heavy.urdf")
        plant = Plant(load_arm(path, gravity=nominal.gravity), actuator)

    A link's mass and its rotational inertia about its CoM are scaled by the same factor, so its
    CoM and the shape of its mass distribution stay (the link is as large, but denser); with
    ``scale_inertia=False`` only the mass changes, as if the added mass sat at the CoM. The
    non-minimal model's parameters of a link are its mass and its inertia about the CoM, so a
    controller that adapts the masses alone can reach the truth of the second kind of copy, and
    not of the first. The payload is a new
    link ``<link>_payload`` welded by a fixed joint ``<link>_payload_joint`` to the named link,
    so that Pinocchio merges its inertia into that link's body. Mesh and texture paths are made
    absolute, so the copy shows in the viewer from any folder. Everything else in the file
    (joints, limits, ``<dynamics>``, ``<mimic>``, ``<transmission>``, comments) is kept as is.

    What lives outside the URDF does not travel with it: a bundled robot's gravity and end frame
    (``robot.toml``) and the joints locked by default for an example-robot-data name (the
    panda's fingers). Pass ``gravity=`` and ``locked_joints=`` to :func:`load_arm` for the copy.

    Args:
        source: a bundled robot name, an example-robot-data name or a URDF path (as
            :func:`load_arm` takes it; the file is checked the same way).
        out: the file to write (its folder must exist; not the source itself). It is written
            atomically.
        mass_scale: factor on the mass and inertia of every link with an ``<inertial>``, > 0.
        link_mass_scale: further factors for some links, by link name, > 0 (multiplied with
            ``mass_scale``).
        scale_inertia: scale each link's rotational inertia with its mass (default), or keep it.
        payload: ``(link, mass)``, ``(link, mass, com)`` or ``(link, mass, com, inertia)``: a
            mass [kg] with its CoM [m] in the named link's frame (default its origin) and its
            rotational inertia about the CoM [kg m^2] (``None``: a point mass; 3 principal
            moments; or a symmetric positive semi-definite 3 x 3 matrix).

    Returns:
        The path written.

    Raises:
        RobotLoadError: the source cannot be loaded (as in :func:`load_arm`); a factor or a mass
            that is not a positive finite number; a link name that is not a link of the URDF or
            has no ``<inertial>``; ``out`` is the source, a folder, or in a missing folder.
        ShapeError: the payload's com or inertia has the wrong shape or is not symmetric PSD.
    """
    _, meta = _resolve(source)
    path: Path = meta["urdf_path"]
    target = Path(out).expanduser().resolve()
    if target == path.resolve():
        raise RobotLoadError(
            f"out '{target}' is the source URDF itself; write the modified copy to another file."
        )
    root = _urdf.parse(path)  # checked by _resolve: by load_arm's checks or by Pinocchio
    missing = _urdf.modify(
        root,
        source=path,
        package_dirs=meta["package_dirs"],
        mass_scale=mass_scale,
        link_mass_scale=link_mass_scale,
        scale_inertia=scale_inertia,
        payload=payload,
    )
    if missing:
        shown = ", ".join(missing[:3]) + (
            f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        )
        warnings.warn(
            f"mesh files of '{path}' not found, left as they are in the copy: {shown}",
            UserWarning,
            stacklevel=2,
        )
    _urdf.write_atomic(root, target)
    return target


def write_repaired_urdf(arm: Arm, out: str | Path) -> Path:
    """Write a copy of the arm's URDF with the inertia repairs of ``load_arm(repair_inertia=...)``.

    Each repair (the change of a body's rotational inertia about its CoM, which keeps its mass and
    CoM) is added to the ``<inertia>`` of the link that the moving joint carries, turned into
    that link's inertial frame; so the copy, loaded with the same locked joints, gives the
    repaired bodies. Mesh paths are made absolute; everything else is kept.

    Raises:
        RobotLoadError: the arm has no URDF file, ``out`` is that file, a folder or in a missing
            folder, or a repaired link has no ``<inertial>`` to change.
    """
    if arm.urdf_path is None:
        raise RobotLoadError(f"robot '{arm.name}' has no URDF file to copy.")
    source = Path(arm.urdf_path)
    target = Path(out).expanduser().resolve()
    if target == source.resolve():
        raise RobotLoadError(
            f"out '{target}' is the source URDF itself; write the repaired copy to another file."
        )
    root = _urdf.parse(source)
    links = {str(e.get("name")): e for e in root.findall("link")}
    model = arm.model
    for repair in arm.inertia_repairs:
        element = links.get(repair.link)
        inertial = element.find("inertial") if element is not None else None
        tag = inertial.find("inertia") if inertial is not None else None
        if inertial is None or tag is None:
            raise RobotLoadError(
                f"link '{repair.link}' of '{source}' has no <inertial><inertia> to repair; the "
                "body's inertia comes from the links welded to it: give it an <inertial>."
            )
        origin = inertial.find("origin")
        rpy = [
            float(x)
            for x in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()
        ]
        frame = model.frames[model.getFrameId(repair.link, pin.FrameType.BODY)]
        rotation = np.asarray(frame.placement.rotation) @ pin.rpy.rpyToMatrix(*rpy)
        delta = rotation.T @ repair.delta @ rotation
        _urdf.add_inertia(tag, delta)
    _urdf.modify(root, source=source, package_dirs=arm.package_dirs)
    _urdf.write_atomic(root, target)
    return target


def _check_mimics(model: pin.Model, info: _urdf.UrdfInfo, name: str, urdf: Path | None) -> None:
    """Refuse the mimic joints that are still joints of the model (i.e. were not locked)."""
    mimics = info.mimics
    left = [j for j in mimics if model.existJointName(j)]
    if left:
        joint_name, leader = left[0], mimics[left[0]]
        where = info.where("joint", joint_name, urdf)
        others = f" (mimic joints left: {left})" if len(left) > 1 else ""
        chain = [j for j in _mimic_chain(mimics, joint_name) if model.existJointName(j)]
        own = {j: mimics[j] for j in chain if j in mimics}
        carried = [j for j in _gripper_joints(model, own) if j not in chain]
        below = f" and the joints of the bodies it carries {carried}" if carried else ""
        every = chain + carried
        every += [j for j in _gripper_joints(model, mimics) if j not in every]
        grippers = " (every gripper's)" if len(every) > len(chain) + len(carried) else ""
        raise UnsupportedJointError(
            f"joint '{joint_name}' of robot '{name}'{where} mimics joint '{leader}' (a <mimic> "
            f"tag){others}: a mimic joint is not an independent degree of freedom and is not "
            f"supported. Lock the whole gripper, its chain {chain}{below}: with "
            f"lock_gripper=True (adaptive-ctrl check-urdf --lock-gripper), or "
            f"locked_joints={every}{grippers} (check-urdf --lock JOINT ...). Locking only the "
            f"mimic joints leaves the gripper's own joint free. Or remove the <mimic> tag to "
            f"make it an independent joint."
        )


def inertia_misses(model: pin.Model, bad: Sequence[InertiaReport]) -> dict[str, float]:
    """The relative Frobenius distance of each bad body to the physical set, by link."""
    out = {}
    for report in bad:
        nearest = nearest_physical(
            np.asarray(model.inertias[model.getJointId(report.joint)].inertia)
        )
        if report.mass > 0.0 and nearest is not None:
            out[report.link] = nearest[1]
    return out


def repair_hint(misses: Mapping[str, float], tolerance: float | None) -> str:
    """What to do about bodies that miss the physical set by ``misses``."""
    if not misses:
        return ""
    worst = max(misses.values())
    shown = ", ".join(f"'{link}' {100.0 * d:.3g} %" for link, d in misses.items())
    beyond = "" if tolerance is None else f", beyond repair_inertia={tolerance:g}"
    suggest = tolerance_for(worst)
    fix = (
        f"repair_inertia={suggest:g} (adaptive-ctrl check-urdf --repair {suggest:g} --out "
        "FIXED.urdf)"
    )
    advice = (
        f"If these are rounding errors of the vendor's file, {fix} moves them there."
        if worst <= 0.05
        else f"A miss this large is not rounding: fix the <inertial> tags ({fix} would force it)."
    )
    return (
        f"\nThe nearest physical inertia is, relative to each body's (Frobenius norm): {shown}"
        f"{beyond}. {advice}"
    )


def _inertia_message(
    model: pin.Model,
    bad: Sequence[InertiaReport],
    name: str,
    meta: Mapping[str, Any],
    tolerance: float | None = None,
) -> str:
    """The InertiaError message: the bad bodies, the file, links without <inertial>, the fix."""
    info: _urdf.UrdfInfo = meta["info"]
    lines = "\n  ".join(
        (f"line {info.link_lines[r.link]}: " if r.link in info.link_lines else "") + r.describe()
        for r in bad
    )
    where = f" ('{meta['urdf_path']}')" if meta.get("urdf_path") else ""
    no_inertial = info.no_inertial
    missing = sorted(
        {
            frame.name
            for report in bad
            for frame in model.frames
            if frame.type == pin.FrameType.BODY
            and frame.parentJoint == model.getJointId(report.joint)
            and frame.name in no_inertial
        }
    )
    hint = (
        f"\nThe URDF gives no <inertial> element (hence no mass) to links {missing}; give each one."
        if missing
        else ""
    )
    hint += repair_hint(inertia_misses(model, bad), tolerance)
    return (
        f"robot '{name}'{where} has non-physical inertia:\n  {lines}{hint}\nEvery moving body "
        "needs mass > 0 and a positive-definite rotational inertia whose principal moments "
        "satisfy the triangle inequality. Fix the URDF's <inertial> tags, or pass "
        "check_inertia=False to load it anyway."
    )


def _gripper_joints(model: pin.Model, mimics: Mapping[str, str]) -> list[str]:
    """Every joint of the model's mimic chains and every joint of the bodies they carry."""
    ids: set[int] = set()
    for follower, leader in mimics.items():
        for joint_name in (follower, leader):
            if model.existJointName(joint_name):
                ids.update(model.subtrees[model.getJointId(joint_name)])
    return [model.names[j] for j in sorted(ids)]


def _mimic_chain(mimics: Mapping[str, str], joint_name: str) -> list[str]:
    """The joint that ``joint_name`` follows (through any chain of mimics) and all its followers."""
    leader, seen = joint_name, {joint_name}
    while leader in mimics and mimics[leader] not in seen:
        leader = mimics[leader]
        seen.add(leader)
    chain = {leader}
    grown = True
    while grown:
        extra = {f for f, lead in mimics.items() if lead in chain} - chain
        chain |= extra
        grown = bool(extra)
    return [leader, *sorted(chain - {leader})]


def _off_path(model: pin.Model, tip: str, name: str) -> list[str]:
    """The joints that are not on the path from the root to the link ``tip``."""
    if not isinstance(tip, str) or not model.existFrame(tip, pin.FrameType.BODY):
        links = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
        raise RobotLoadError(
            f"tip {tip!r} is not a link of robot '{name}'; give the link at the end of the chain "
            f"to keep, one of {links}."
        )
    joint = model.frames[model.getFrameId(tip, pin.FrameType.BODY)].parentJoint
    path = set()
    while joint > 0:
        path.add(joint)
        joint = model.parents[joint]
    if not path:
        raise RobotLoadError(
            f"tip '{tip}' of robot '{name}' is welded to the root (no moving joint between "
            "them): give a link at the end of a chain of moving joints."
        )
    return [model.names[j] for j in range(1, model.njoints) if j not in path]


def _lock_values(
    model: pin.Model, locked: Sequence[str] | Mapping[str, float | None], name: str
) -> dict[str, float]:
    items = locked.items() if isinstance(locked, Mapping) else ((j, None) for j in locked)
    out: dict[str, float] = {}
    for joint_name, value in items:
        if not model.existJointName(joint_name):
            raise RobotLoadError(
                f"cannot lock joint '{joint_name}': robot '{name}' has joints "
                f"{list(model.names[1:])}."
            )
        if value is None:
            joint = model.joints[model.getJointId(joint_name)]
            lo = model.lowerPositionLimit[joint.idx_q]
            hi = model.upperPositionLimit[joint.idx_q]
            value = float(np.clip(0.0, lo, hi)) if joint.nq == 1 else 0.0
        out[joint_name] = float(value)
    return out
