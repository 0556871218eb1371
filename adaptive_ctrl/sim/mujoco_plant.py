r"""MuJoCo as the true plant: the arm's URDF compiled by MuJoCo, driven through its actuators.

:class:`MujocoPlant` meets the :class:`~adaptive_ctrl.sim.PlantProtocol`, so that
``simulate(..., plant=MujocoPlant(arm, actuator))`` runs any controller against MuJoCo's rigid
body instead of Pinocchio's. The state is the one of :class:`~adaptive_ctrl.sim.Plant`,
x = [q, q_dot, tau] (3n,).

The model. MuJoCo's own URDF compiler reads the arm's URDF (``arm.urdf_path``), so that its
masses, inertias and kinematics do not go through Pinocchio; the plant then gives it what the
URDF cannot hold or what the :class:`~adaptive_ctrl.model.Arm` changed:

- the locked joints become fixed joints at their locked values (MuJoCo merges their bodies into
  the parent, as Pinocchio does), and a ``<mimic>`` tag on a locked joint is dropped;
- the arm's gravity, the armature of every joint (talos_arm's comes from its SRDF), the joint
  damping b, the joint limits of the URDF (MuJoCo's soft limit constraints; ``limits=False``
  removes them);
- the inertias exactly as written: ``inertiafromgeom="false"``, ``balanceinertia="false"``
  (MuJoCo stores each inertia in its principal axes, which changes only round-off);
- no geometry by default (``meshes=False`` strips every ``<visual>`` and ``<collision>``);
  ``meshes=True`` keeps the collision meshes, ``package://`` paths resolved through
  ``arm.package_dirs``. ``edit`` is a callable that may change the MjSpec before it is
  compiled (add a table, a site, a contact pair).

Joints are matched by name, so the order of MuJoCo's degrees of freedom does not matter.

Where it differs from :class:`~adaptive_ctrl.sim.Plant`:

- Coulomb friction f_c is MuJoCo's ``frictionloss``, a dry-friction constraint (the joint
  sticks below f_c), where the built-in plant has the smooth law f_c tanh(q_dot / v_c). The two
  agree only where |q_dot| >> v_c; runs that must agree use arms without Coulomb friction.
- Joint limits act (the built-in plant has none), and ``edit`` may add contacts. The URDF's
  effort limits, which MuJoCo's compiler turns into a clamp of the joint's actuator force, are
  removed: as in the built-in plant, the only input limit is the actuator's ``u_max``.
- The payload (:class:`~adaptive_ctrl.sim.Payload`) is added to the last body's mass and
  inertia from its time on, as in the built-in plant (a rigid, welded mass).

The actuator tau_dot = A tau + D u + h. Where it is diagonal and first order, A = -diag(a),
D = diag(d), h = 0 (the paper's actuator, a torque source), each joint gets a MuJoCo actuator
of its own, a first-order filter: its activation obeys act_dot = (u - act) / (1 / a) and its
force is (d / a) act, which is tau. Under MuJoCo's RK4 integrator it is ``dyntype="filter"``, so
that RK4 advances the activation with the rest of the state, stage by stage, exactly as the
built-in plant advances tau (``"filterexact"`` would replace the activation's RK4 update by
the exponential of a one-step average: 2.8e-4 rad off on the paper's study at 1 ms steps);
under the Euler and implicit integrators it is ``dyntype="filterexact"``, which MuJoCo then
integrates exactly. Otherwise (a DC motor's back-EMF, a coupled A, a state-dependent
D or h) the plant integrates the actuator ODE alongside: over each MuJoCo step of length h it
takes one RK4 step of tau_dot with (q, q_dot) held at the step's start, from tau_k to
tau_k+1, and drives an integrator actuator (act = tau) at the secant rate
(tau_k+1 - tau_k) / h, so that MuJoCo applies a torque that moves linearly from tau_k to
tau_k+1 through its own RK4 stages. The coupling through q_dot (a DC motor's back-EMF) is first
order in h; choose a small ``timestep``. :attr:`MujocoPlant.actuation` says which path runs.

MuJoCo meets a blow-up with a warning (``mjWARN_BADQACC``, ...) and, by default, a reset of its
state; the plant disables the reset, checks MuJoCo's warning counters after every step, and
raises :class:`~adaptive_ctrl.exceptions.SimulationDiverged` (in :func:`simulate`, with the
partial run) on a warning or a non-finite state. (MuJoCo itself also prints the warning and
appends it to ``MUJOCO_LOG.TXT`` in the working folder.)

MuJoCo is an optional extra: ``pip install -e ".[mujoco]"`` (``adaptive-ctrl[mujoco]``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from ..exceptions import (
    MissingExtraError,
    RobotLoadError,
    ShapeError,
    SimulationDiverged,
    SimulationError,
)
from ..model.actuators import Actuator
from ..model.arm import Arm
from ..model.urdf import resolve_filename
from .plant import Payload, _urdf_of, joint_terms

__all__ = ["INSTALL_HINT", "MujocoPlant", "Table"]

FloatArray = NDArray[np.floating[Any]]

INSTALL_HINT = 'pip install -e ".[mujoco]"'
"""How to install the optional MuJoCo extra (from a checkout of the package)."""

_MIN_VERSION = (3, 2)  # MjSpec, the model editing API
_MAX_STEPS = 1000  # MuJoCo steps per call of advance (as simulate's substeps)


def _mujoco() -> Any:
    """Import MuJoCo, or raise MissingExtraError with the install hint."""
    try:
        import mujoco
    except ImportError as err:
        raise MissingExtraError(
            f"MujocoPlant needs MuJoCo, an optional extra: {INSTALL_HINT} (or pip install "
            f'"adaptive-ctrl[mujoco]"); import failed: {err}.'
        ) from err
    version = tuple(int(p) for p in mujoco.__version__.split(".")[:2] if p.isdigit())
    if version < _MIN_VERSION or not hasattr(mujoco, "MjSpec"):
        raise MissingExtraError(
            f"MujocoPlant needs MuJoCo >= {'.'.join(map(str, _MIN_VERSION))} (its MjSpec); "
            f"version {mujoco.__version__} is installed: {INSTALL_HINT} upgrades it."
        )
    return mujoco


@dataclass(frozen=True)
class Table:
    """A horizontal table top, and a sphere at the arm's end frame that can press on it.

    The top is a box whose upper face lies at z = ``height`` in the world frame; the sphere is
    centred on ``arm.end_frame`` and carries no mass. They are the only geometry of a model
    built with ``meshes=False``, so the only contact is the sphere's with the top (MuJoCo's
    soft contact, default solver parameters).

    Attributes:
        height: z of the table's surface in the world frame [m].
        center: (x, y) of the top's centre [m].
        half_size: (x, y) half extents of the top [m], > 0.
        radius: radius of the sphere at the end frame [m], > 0.
        friction: sliding friction coefficient of the contact, >= 0.

    Raises:
        SimulationError: a value that is not finite, or a size that is not positive.
    """

    height: float
    center: Sequence[float] = (0.5, 0.0)
    half_size: Sequence[float] = (0.3, 0.3)
    radius: float = 0.02
    friction: float = 0.5

    def __post_init__(self) -> None:
        center = tuple(float(v) for v in self.center)
        half = tuple(float(v) for v in self.half_size)
        values = (float(self.height), *center, *half, float(self.radius), float(self.friction))
        if len(center) != 2 or len(half) != 2 or not all(math.isfinite(v) for v in values):
            raise SimulationError(
                f"Table: height, center (x, y), half_size (x, y), radius and friction must be "
                f"finite numbers; got {self!r}."
            )
        if min(half) <= 0.0 or self.radius <= 0.0 or self.friction < 0.0:
            raise SimulationError(
                f"Table: half_size and radius must be positive [m] and friction >= 0; got "
                f"half_size={half}, radius={self.radius}, friction={self.friction}."
            )
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "half_size", half)

    def add_to(self, spec: Any, arm: Arm) -> None:
        """Add the top to the world and the sphere to the body that carries the end frame."""
        mujoco = _mujoco()
        thickness = 0.02
        top = spec.worldbody.add_geom()
        top.name = "table"
        top.type = mujoco.mjtGeom.mjGEOM_BOX
        top.size = [self.half_size[0], self.half_size[1], thickness]
        top.pos = [self.center[0], self.center[1], self.height - thickness]
        top.friction = [self.friction, 0.005, 0.0001]
        frame = arm.model.frames[arm.model.getFrameId(arm.end_frame)]
        body = spec.body(arm.body_names[frame.parentJoint - 1])
        tip = body.add_geom()
        tip.name = "end_sphere"
        tip.type = mujoco.mjtGeom.mjGEOM_SPHERE
        tip.size = [self.radius, 0.0, 0.0]
        tip.pos = np.array(frame.placement.translation)
        tip.friction = [self.friction, 0.005, 0.0001]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description."""
        return {
            "height": float(self.height),
            "center": list(self.center),
            "half_size": list(self.half_size),
            "radius": float(self.radius),
            "friction": float(self.friction),
        }


# -- the URDF that MuJoCo compiles --------------------------------------------------------------
def _floats(text: str | None, default: tuple[float, float, float]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    return np.array([float(v) for v in text.split()], dtype=float)


def _lock(joint: ET.Element, value: float) -> None:
    """Turn a URDF joint into a fixed joint at ``value`` [rad or m] (its origin moves with it)."""
    origin = joint.find("origin")
    if origin is None:
        origin = ET.SubElement(joint, "origin")
    xyz = _floats(origin.get("xyz"), (0.0, 0.0, 0.0))
    rpy = _floats(origin.get("rpy"), (0.0, 0.0, 0.0))
    axis_el = joint.find("axis")
    axis = _floats(None if axis_el is None else axis_el.get("xyz"), (1.0, 0.0, 0.0))
    axis = axis / np.linalg.norm(axis)
    placement = pin.SE3(pin.rpy.rpyToMatrix(rpy), xyz)
    if joint.get("type") == "prismatic":
        motion = pin.SE3(np.eye(3), axis * value)
    else:
        motion = pin.SE3(pin.exp3(axis * value), np.zeros(3))
    fixed = placement * motion
    origin.set("xyz", " ".join(repr(float(v)) for v in fixed.translation))
    origin.set("rpy", " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(fixed.rotation)))
    joint.set("type", "fixed")
    for tag in ("mimic", "limit", "dynamics", "axis", "calibration", "safety_controller"):
        for element in joint.findall(tag):
            joint.remove(element)


def _resolve_mesh(filename: str, arm: Arm) -> str:
    """An absolute path for a URDF mesh file name (``package://``, ``file://`` or relative)."""
    assert arm.urdf_path is not None
    urdf = Path(arm.urdf_path)
    found = resolve_filename(filename, urdf, arm.package_dirs)
    if found is not None:
        return found
    if filename.startswith("package://"):
        raise RobotLoadError(
            f"mesh '{filename}' of arm '{arm.name}' is not found under any of its package "
            f"folders {[str(p) for p in arm.package_dirs]}; pass meshes=False to build the "
            "MuJoCo model without geometry."
        )
    return str((urdf.parent / filename.removeprefix("file://")).resolve())  # MuJoCo names it


def _urdf_text(arm: Arm, meshes: bool) -> str:
    """The arm's URDF as MuJoCo should compile it (see the module docstring)."""
    if arm.urdf_path is None:
        raise SimulationError(
            f"MujocoPlant builds MuJoCo's model from the arm's URDF, and arm '{arm.name}' has "
            "none (arm.urdf_path is None): load the arm with load_arm(path or name)."
        )
    root = ET.parse(arm.urdf_path).getroot()
    for tag in ("transmission", "gazebo", "mujoco"):
        for element in root.findall(tag):
            root.remove(element)
    for link in root.findall("link"):
        for tag in ("visual",) if meshes else ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
        if meshes:
            for mesh in link.iter("mesh"):
                if mesh.get("filename"):
                    mesh.set("filename", _resolve_mesh(str(mesh.get("filename")), arm))
    for joint in root.findall("joint"):
        name = joint.get("name")
        if name in arm.locked_joints:
            _lock(joint, arm.locked_joints[name])
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(
        extension,
        "compiler",
        {
            "discardvisual": "true",
            "balanceinertia": "false",
            "inertiafromgeom": "false",
            "boundmass": "0",
            "boundinertia": "0",
            "fusestatic": "true",
            "strippath": "false",
        },
    )
    return ET.tostring(root, encoding="unicode")


def _first_order_diagonal(actuator: Actuator) -> tuple[FloatArray, FloatArray] | None:
    """(a, d) when tau_dot = -diag(a) tau + diag(d) u exactly (no drift), else ``None``."""
    A, D = np.asarray(actuator.A), actuator.D
    if D is None or actuator.h0 is not None or actuator.h_velocity is not None:
        return None
    if actuator.has_callable_drift:
        return None
    off = A - np.diag(np.diag(A))
    off_D = D - np.diag(np.diag(D))
    if np.any(off) or np.any(off_D):
        return None
    return -np.diag(A).copy(), np.diag(D).copy()


class MujocoPlant:
    """The true arm simulated by MuJoCo, with its actuator states; see the module docstring.

    Args:
        arm: the arm (loaded from a URDF).
        actuator: the true actuator (n joints).
        damping: viscous joint damping b [N m s/rad], a scalar or (n,); ``None`` uses the
            URDF's (``arm.damping``).
        friction: Coulomb friction f_c [N m], a scalar or (n,), MuJoCo's dry ``frictionloss``
            (not the smooth law of :class:`~adaptive_ctrl.sim.Plant`); ``None`` uses the
            URDF's (``arm.friction``).
        payload: a mass added to the last body from ``payload.time`` on, or ``None``.
        meshes: keep the URDF's collision meshes (``False``: no geometry at all).
        timestep: the largest MuJoCo step [s]; each control period of length T is split into
            ceil(T / timestep) equal steps. Default 2.5e-4 (4 steps per 1 ms period).
        integrator: MuJoCo's integrator, ``"RK4"`` (the default, the built-in plant's method),
            ``"implicitfast"``, ``"implicit"`` or ``"Euler"``.
        limits: keep the URDF's joint limits as MuJoCo limit constraints.
        actuation: ``"auto"`` (MuJoCo's own filter actuator where it is exact, else the ODE
            alongside), ``"filter"`` (refused where it would not be exact) or ``"ode"``.
        table: a :class:`Table` for the end frame to press on, or ``None``.
        edit: a callable ``edit(spec)`` that changes the ``mujoco.MjSpec`` before it is
            compiled (world geometry, sites, contact options), or ``None``.

    Attributes:
        arm, actuator, n, damping, friction, payload, table: as given (damping and friction
            (n,)).
        actuation: ``"filter"`` or ``"ode"``, the actuator path that runs.
        timestep: the largest MuJoCo step [s].
        model: the compiled ``mujoco.MjModel``.
        data: its ``mujoco.MjData`` (the scratch space; the plant state lives there between
            calls of :meth:`advance`).
        qpos_index, dof_index: MuJoCo's qpos and dof addresses of the arm's n joints, in the
            arm's joint order.

    Raises:
        MissingExtraError: MuJoCo is not installed (the message gives the pip command).
        ShapeError: the actuator's n differs from the arm's, or damping/friction has a bad shape.
        SimulationError: a bad timestep, integrator or actuation; the arm has no URDF; MuJoCo
            refuses the model, or its joints do not match the arm's by name.
    """

    _INTEGRATORS = ("RK4", "implicitfast", "implicit", "Euler")
    _ACTUATIONS = ("auto", "filter", "ode")

    def __init__(
        self,
        arm: Arm,
        actuator: Actuator,
        *,
        damping: ArrayLike | None = None,
        friction: ArrayLike | None = None,
        payload: Payload | None = None,
        meshes: bool = False,
        timestep: float | None = None,
        integrator: str = "RK4",
        limits: bool = True,
        actuation: str = "auto",
        table: Table | None = None,
        edit: Callable[[Any], Any] | None = None,
    ) -> None:
        mujoco = _mujoco()
        n, self.damping, self.friction = joint_terms(arm, actuator, damping, friction)
        self.arm = arm
        self.actuator = actuator
        self.n = n
        if payload is not None and not isinstance(payload, Payload):
            raise SimulationError(f"payload must be a Payload or None; got {payload!r}.")
        self.payload = payload
        step = 2.5e-4 if timestep is None else timestep
        if (
            isinstance(step, bool)
            or not isinstance(step, int | float)
            or not (math.isfinite(step) and step > 0.0)
        ):
            raise SimulationError(f"timestep must be a positive number [s]; got {timestep!r}.")
        self.timestep = float(step)
        if integrator not in self._INTEGRATORS:
            raise SimulationError(
                f"unknown MuJoCo integrator {integrator!r}: use one of {self._INTEGRATORS}."
            )
        self.integrator = integrator
        if actuation not in self._ACTUATIONS:
            raise SimulationError(
                f"unknown actuation {actuation!r}: use one of {self._ACTUATIONS}."
            )
        filter_terms = _first_order_diagonal(actuator)
        if actuation == "filter" and filter_terms is None:
            raise SimulationError(
                f"actuation='filter' needs a diagonal first-order actuator (A = -diag(a), "
                f"D = diag(d), h = 0); actuator '{actuator.name}' is not one: use "
                "actuation='ode' or 'auto'."
            )
        if actuation == "ode":
            filter_terms = None
        self.actuation = "ode" if filter_terms is None else "filter"
        self.meshes = bool(meshes)
        self.limits = bool(limits)

        if table is not None and not isinstance(table, Table):
            raise SimulationError(f"table must be a Table or None; got {table!r}.")
        self.table = table
        spec = self._spec(mujoco, filter_terms)
        if table is not None:
            table.add_to(spec, arm)
        if edit is not None:
            edit(spec)
        try:
            self.model = spec.compile()
        except ValueError as err:
            raise SimulationError(
                f"MuJoCo refused the model of arm '{arm.name}': {err}".rstrip(".") + "."
            ) from err
        self.data = mujoco.MjData(self.model)
        self._mj_step = mujoco.mj_step
        self._warning_names = [mujoco.mjtWarning(i).name for i in range(len(self.data.warning))]
        self.qpos_index, self.dof_index = self._joint_map(mujoco)
        self._tau_to_act, self._act_to_tau = np.ones(n), np.ones(n)
        if filter_terms is not None:
            a, d = filter_terms
            self._tau_to_act, self._act_to_tau = a / d, d / a
        actuators = [self.model.actuator(f"tau_{j}") for j in arm.joint_names]
        self._act_index = np.array([act.actadr[0] for act in actuators], dtype=np.intp)
        self._ctrl_index = np.array([act.id for act in actuators], dtype=np.intp)
        self._last: FloatArray | None = None
        self._payload_state = self._payload_inertias(mujoco)
        self._attached = False

    # -- building -------------------------------------------------------------------------------
    def _spec(self, mujoco: Any, filter_terms: tuple[FloatArray, FloatArray] | None) -> Any:
        arm = self.arm
        try:
            spec = mujoco.MjSpec.from_string(_urdf_text(arm, self.meshes))
        except ValueError as err:
            raise SimulationError(
                f"MuJoCo cannot read the URDF of arm '{arm.name}' ({arm.urdf_path}): {err}"
            ) from err
        spec.option.gravity = arm.gravity
        spec.option.timestep = self.timestep
        spec.option.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + self.integrator.upper())
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        for i, name in enumerate(arm.joint_names):
            joint = spec.joint(name)
            if joint is None:
                raise SimulationError(f"MuJoCo's model of arm '{arm.name}' has no joint '{name}'.")
            joint.armature = float(arm.armature[i])
            if np.ndim(joint.damping):  # MuJoCo 4: [linear, polynomial terms]
                damping = np.zeros(np.size(joint.damping))
                damping[0] = self.damping[i]
                joint.damping = damping
            else:
                joint.damping = float(self.damping[i])
            joint.frictionloss = float(self.friction[i])
            if not self.limits:
                joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            # MuJoCo reads a URDF <limit effort> as a clamp of the actuator force at the joint;
            # the built-in plant has none (an input limit is the actuator's u_max).
            joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        # Under RK4 the activation is one more state of the RK4 step (as tau is in the built-in
        # plant); MuJoCo's exact filter update would break that step's order.
        exact = self.integrator != "RK4"
        for i, name in enumerate(arm.joint_names):
            act = spec.add_actuator()
            act.name = f"tau_{name}"
            act.target = name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.biastype = mujoco.mjtBias.mjBIAS_NONE
            dynprm = np.zeros(len(act.dynprm))
            gainprm = np.zeros(len(act.gainprm))
            if filter_terms is not None:
                a, d = filter_terms
                act.dyntype = (
                    mujoco.mjtDyn.mjDYN_FILTEREXACT if exact else mujoco.mjtDyn.mjDYN_FILTER
                )
                dynprm[0] = 1.0 / a[i]  # time constant [s]
                gainprm[0] = d[i] / a[i]  # force = (d / a) act = tau
            else:  # act = tau, its rate set by the plant each step
                act.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
                gainprm[0] = 1.0
            act.dynprm = dynprm
            act.gainprm = gainprm
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        return spec

    def _joint_map(self, mujoco: Any) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        model, arm = self.model, self.arm
        names = {model.joint(j).name for j in range(model.njnt)}
        extra = sorted(names - set(arm.joint_names))
        if extra or model.nv != arm.n:
            raise SimulationError(
                f"MuJoCo's model of arm '{arm.name}' has joints {sorted(names)} ({model.nv} "
                f"degrees of freedom); the arm has {list(arm.joint_names)}: the joints "
                f"{extra} are neither the arm's nor locked."
            )
        for j in range(model.njnt):
            kind = int(model.jnt_type[j])
            if kind not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise SimulationError(
                    f"joint '{model.joint(j).name}' of MuJoCo's model is not a hinge or slide."
                )
        qpos = np.array([model.joint(j).qposadr[0] for j in arm.joint_names], dtype=np.intp)
        dof = np.array([model.joint(j).dofadr[0] for j in arm.joint_names], dtype=np.intp)
        return qpos, dof

    def _payload_inertias(self, mujoco: Any) -> tuple[Any, ...] | None:
        """The last body's (mass, ipos, iquat, inertia) before and after the payload."""
        if self.payload is None:
            return None
        model = self.model
        body = int(model.jnt_bodyid[model.joint(self.arm.joint_names[-1]).id])
        mass = float(model.body_mass[body])
        ipos = np.array(model.body_ipos[body])
        iquat = np.array(model.body_iquat[body])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, iquat)
        R = rot.reshape(3, 3)
        own = pin.Inertia(mass, ipos, R @ np.diag(model.body_inertia[body]) @ R.T)
        total = own + self.payload.spatial_inertia()
        moments, axes = np.linalg.eigh(np.asarray(total.inertia))
        if np.linalg.det(axes) < 0.0:
            axes[:, 0] = -axes[:, 0]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(axes).reshape(-1))
        chain = [body]
        while chain[-1] != 0:
            chain.append(int(model.body_parentid[chain[-1]]))
        before = (mass, ipos, iquat, np.array(model.body_inertia[body]))
        after = (float(total.mass), np.array(total.lever), quat, moments)
        return body, np.array(chain), before, after

    def _attach(self, attached: bool) -> None:
        """Put the last body's inertia before or after the payload into the model."""
        if self._payload_state is None or attached == self._attached:
            return
        body, chain, before, after = self._payload_state
        mass, ipos, iquat, inertia = after if attached else before
        model = self.model
        delta = mass - model.body_mass[body]
        model.body_mass[body] = mass
        model.body_ipos[body] = ipos
        model.body_iquat[body] = iquat
        model.body_inertia[body] = inertia
        model.body_subtreemass[chain] += delta
        self._attached = attached

    # -- the protocol ---------------------------------------------------------------------------
    @property
    def state_size(self) -> int:
        """Size of the plant state x = [q, q_dot, tau]: 3n."""
        return 3 * self.n

    def set_state(self, t: float, x: ArrayLike) -> None:
        """Write the plant state x = [q, q_dot, tau] (3n,) at time t [s] into MuJoCo's data.

        Raises:
            ShapeError: x is not (3n,).
        """
        x = np.asarray(x, dtype=float)
        n = self.n
        if x.shape != (3 * n,):
            raise ShapeError(f"the plant state has shape {x.shape}; expected ({3 * n},).")
        d = self.data
        d.qpos[self.qpos_index] = x[:n]
        d.qvel[self.dof_index] = x[n : 2 * n]
        d.act[self._act_index] = x[2 * n :] * self._tau_to_act
        d.time = float(t)
        self._last = x.copy()

    def get_state(self) -> FloatArray:
        """The plant state x = [q, q_dot, tau] (3n,) held in MuJoCo's data (a new array)."""
        d = self.data
        tau = d.act[self._act_index] * self._act_to_tau
        return np.concatenate((d.qpos[self.qpos_index], d.qvel[self.dof_index], tau))

    def advance(
        self, t0: float, x0: ArrayLike, u: ArrayLike, dt: float, substeps: int | None = None
    ) -> FloatArray:
        """The state at t0 + dt from x0 at t0, the input u held (zero-order hold).

        Takes ``substeps`` MuJoCo steps of dt / substeps, or, when it is ``None``,
        ceil(dt / timestep) of them. When x0 is the state the previous call returned, MuJoCo's
        own state carries on untouched (nothing is lost converting tau to its activation).

        Args:
            t0: initial time [s].
            x0: initial state [q, q_dot, tau] (3n,).
            u: the input (n,), saturated here by the actuator.
            dt: interval [s], > 0.
            substeps: MuJoCo steps over dt, or ``None``.

        Returns:
            The state at t0 + dt (3n,), a new array.

        Raises:
            SimulationError: dt is not positive, substeps is not an integer >= 1, or the
                period needs more than 1000 MuJoCo steps.
            SimulationDiverged: MuJoCo raised a warning in one of the steps (an unstable
                simulation: a non-finite or huge acceleration, velocity or position; a full
                contact buffer) or the state went non-finite; ``.time`` is t0, ``.signal``
                ``"mujoco"`` (or ``"q"``), ``.last_state`` the state at t0.
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise SimulationError(f"dt must be positive and finite [s]; got {dt!r}.")
        if substeps is not None and (
            isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1
        ):
            raise SimulationError(f"substeps must be an integer >= 1 or None; got {substeps!r}.")
        x0 = np.asarray(x0, dtype=float)
        if self._last is None or not np.array_equal(x0, self._last):
            self.set_state(t0, x0)
        steps = substeps if substeps is not None else max(1, math.ceil(dt / self.timestep - 1e-9))
        if steps > _MAX_STEPS:
            raise SimulationError(
                f"a period of {dt:g} s at MuJoCo steps of at most {self.timestep:g} s is {steps:g} "
                f"steps, more than {_MAX_STEPS}: choose a larger timestep."
            )
        h = dt / steps
        model, d = self.model, self.data
        model.opt.timestep = h
        u = self.actuator.saturate(u)
        ode = self.actuation == "ode"
        if not ode:
            d.ctrl[self._ctrl_index] = u
        payload_time = math.inf if self.payload is None else self.payload.time
        if not ode and not t0 < payload_time < t0 + dt:
            # MuJoCo's filter actuators and no payload switch inside: one call for the period.
            d.time = t0
            self._attach(t0 >= payload_time)
            self._mj_step(model, d, steps)
        else:
            for i in range(steps):
                t = t0 + i * h
                d.time = t
                self._attach(t >= payload_time)
                if ode:  # the activation (= tau) moves along the secant of this step
                    tau = d.act[self._act_index]
                    d.ctrl[self._ctrl_index] = (self._actuator_step(t, tau, u, h) - tau) / h
                self._mj_step(model, d)
        if np.any(d.warning.number):
            self._fail(t0, x0)
        x = self.get_state()
        if not np.all(np.isfinite(x)):
            self._fail(t0, x0, "the state went non-finite")
        self._last = x.copy()
        return x

    def _actuator_step(self, t: float, tau: FloatArray, u: FloatArray, h: float) -> FloatArray:
        """One RK4 step of tau_dot = A tau + D u + h(q, q_dot, t) from tau, (q, q_dot) held."""
        d = self.data
        q = np.array(d.qpos[self.qpos_index])
        q_dot = np.array(d.qvel[self.dof_index])
        f = self.actuator.tau_dot
        k1 = f(tau, u, q, q_dot, t)
        k2 = f(tau + 0.5 * h * k1, u, q, q_dot, t + 0.5 * h)
        k3 = f(tau + 0.5 * h * k2, u, q, q_dot, t + 0.5 * h)
        k4 = f(tau + h * k3, u, q, q_dot, t + h)
        return np.asarray(tau + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), dtype=float)

    def _fail(self, t: float, x0: FloatArray, reason: str | None = None) -> None:
        warned = [
            f"{name} ({w.number}x, last at index {w.lastinfo})"
            for name, w in zip(self._warning_names, self.data.warning, strict=True)
            if w.number
        ]
        for w in self.data.warning:
            w.number = 0
        self._last = None
        signal = "mujoco" if warned else "q"
        what = "MuJoCo warned " + ", ".join(warned) if warned else (reason or "")
        raise SimulationDiverged(
            f"the MuJoCo plant diverged in the period from t = {t:.6g} s: {what}; the state at "
            "its start is in .last_state.",
            time=float(t),
            signal=signal,
            last_state=np.array(x0),
        )

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description (for a Result's settings)."""
        import mujoco

        return {
            "kind": "mujoco",
            "mujoco": mujoco.__version__,
            "urdf": _urdf_of(self.arm),
            "actuation": self.actuation,
            "timestep": self.timestep,
            "integrator": self.integrator,
            "limits": self.limits,
            "meshes": self.meshes,
            "damping": self.damping.tolist(),
            "friction": self.friction.tolist(),
            "friction_model": "frictionloss",
            "payload": None if self.payload is None else self.payload.to_dict(),
            "table": None if self.table is None else self.table.to_dict(),
        }

    # -- checks ---------------------------------------------------------------------------------
    def mass_matrix(self, q: ArrayLike, *, t: float = 0.0) -> FloatArray:
        """MuJoCo's joint-space mass matrix at q (n, n), armature included, the arm's order.

        Args:
            q: joint coordinates (n,).
            t: time [s], which selects the model with or without the payload.
        """
        mujoco = _mujoco()
        self._forward(mujoco, q, np.zeros(self.n), t)
        full = np.zeros((self.model.nv, self.model.nv))
        if hasattr(self.data, "qM"):  # MuJoCo 3: mj_fullM(m, dst, qM)
            mujoco.mj_fullM(self.model, full, self.data.qM)
        else:  # MuJoCo 4: mj_fullM(m, d, dst)
            mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self.dof_index, self.dof_index)]

    def bias_forces(self, q: ArrayLike, q_dot: ArrayLike, *, t: float = 0.0) -> FloatArray:
        """MuJoCo's bias forces c(q, q_dot) + g(q) (``qfrc_bias``) [N m], the arm's order.

        Args:
            q: joint coordinates (n,).
            q_dot: joint velocities (n,).
            t: time [s], which selects the model with or without the payload.
        """
        mujoco = _mujoco()
        self._forward(mujoco, q, q_dot, t)
        return np.array(self.data.qfrc_bias[self.dof_index])

    def _forward(self, mujoco: Any, q: ArrayLike, q_dot: ArrayLike, t: float) -> None:
        if self.payload is not None:
            self._attach(t >= self.payload.time)
        d = self.data
        d.qpos[self.qpos_index] = self.arm.check_configuration(q)
        d.qvel[self.dof_index] = self.arm.check_configuration(q_dot, "q_dot")
        self._last = None  # the next advance writes its own state
        mujoco.mj_forward(self.model, d)

    def __repr__(self) -> str:
        payload = "" if self.payload is None else f", payload={self.payload.mass} kg"
        return (
            f"MujocoPlant({self.arm.name!r}, n={self.n}, actuator={self.actuator.name!r}, "
            f"{self.actuation}{payload})"
        )
