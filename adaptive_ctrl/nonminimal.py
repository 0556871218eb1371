r"""The paper's non-minimal model of a serial arm: stacked body velocities and a constant inertia.

For an arm of n joints, "body i" is what joint i carries (links welded by fixed joints merged in).
With p_i the CoM of body i in the world and w_i^i its angular velocity in its own frame, the
stacked velocity is (paper, eqs. (5)-(6); design note, section 1)

.. math::

    v = \mathrm{col}[\dot p_1, \dots, \dot p_n, w_1^1, \dots, w_n^n, \dot q_1, \dots, \dot q_n]
      = J(q)\, \dot q,

all linear rows first, then all angular rows (the paper's order, so that the paper's arm gives
eq. (45) row for row), then -- only when the arm has rotor inertia (Pinocchio's ``armature``) --
one rotor row per joint, a body with the constant Jacobian row e_i^T and inertia armature_i. The
rotor rows keep the paper's structure: J^T M J equals ``pin.crba`` with the armature included.

The rigid-body dynamics in these coordinates is M v_dot + c(v) + g = f with tau = J^T f, where
(eqs. (3), (4))

* M = diag(m_1 I3, .., m_n I3, I_1, .., I_n, armature) is constant (I_i about the CoM, body axes),
* g = col[-m_1 g0, .., -m_n g0, 0, .., 0], g0 the gravity acceleration,
* c(v) = col[0, .., 0, w_1 x (I_1 w_1), .., w_n x (I_n w_n), 0, .., 0] is the gyroscopic term
  that the paper omits (zero for planar arms).

The parameters theta stack 7 per body, [m, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] (CoM positions known,
as the paper assumes), then one ``armature`` per joint when rotor rows are present. Everything is
linear in theta: M(theta) a + g(theta) = Y(a) theta and c(theta, v) = Y_c(v) theta.

M is kept as blocks (:class:`BlockDiagonal`: 2n blocks of 3 x 3 plus a diagonal for the rotors),
never as a dense 6n x 6n matrix inside the control loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from .arm import Arm
from .exceptions import ParameterError, ShapeError

__all__ = ["BlockDiagonal", "NonMinimalModel"]

_INERTIA_FIELDS = ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
# Entries of a symmetric 3x3 tensor (row-major) as indices into (Ixx, Ixy, Ixz, Iyy, Iyz, Izz).
_SYM = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL
_jac = pin.getFrameJacobian
_jac_dot = pin.getFrameJacobianTimeVariation


@dataclass(frozen=True)
class BlockDiagonal:
    """A block-diagonal matrix with 3 x 3 blocks followed by a diagonal tail.

    The layout of the non-minimal model's M: ``blocks`` (nb, 3, 3) act on consecutive triples of
    rows, ``tail`` (nt,) on the last nt rows one by one.
    """

    blocks: np.ndarray
    tail: np.ndarray

    @property
    def size(self) -> int:
        """The matrix's number of rows (and columns)."""
        return 3 * self.blocks.shape[0] + self.tail.shape[0]

    def dot(self, x: np.ndarray) -> np.ndarray:
        """The product M x, for x of shape (size,) or (size, k)."""
        nb3 = 3 * self.blocks.shape[0]
        if x.ndim == 1:
            head = np.matmul(self.blocks, x[:nb3].reshape(-1, 3, 1)).reshape(-1)
            return np.concatenate((head, self.tail * x[nb3:]))
        k = x.shape[1]
        head = np.matmul(self.blocks, x[:nb3].reshape(-1, 3, k)).reshape(nb3, k)
        return np.concatenate((head, self.tail[:, None] * x[nb3:]))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """The solution x of M x = b, for b of shape (size,)."""
        nb3 = 3 * self.blocks.shape[0]
        head = np.linalg.solve(self.blocks, b[:nb3].reshape(-1, 3, 1)).reshape(-1)
        return np.concatenate((head, b[nb3:] / self.tail))

    def inverse(self) -> BlockDiagonal:
        """The inverse, in the same layout."""
        return BlockDiagonal(np.linalg.inv(self.blocks), 1.0 / self.tail)

    def __add__(self, other: BlockDiagonal) -> BlockDiagonal:
        return BlockDiagonal(self.blocks + other.blocks, self.tail + other.tail)

    def scaled(self, factor: float) -> BlockDiagonal:
        """The matrix times a scalar."""
        return BlockDiagonal(self.blocks * factor, self.tail * factor)

    def dense(self) -> np.ndarray:
        """The full matrix (for inspection and tests; never in a loop)."""
        out = np.zeros((self.size, self.size))
        for i, block in enumerate(self.blocks):
            out[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = block
        nb3 = 3 * self.blocks.shape[0]
        out[nb3:, nb3:] = np.diag(self.tail)
        return out

    def min_eigenvalue(self) -> float:
        """The smallest eigenvalue (of the symmetric part)."""
        sym = 0.5 * (self.blocks + np.swapaxes(self.blocks, 1, 2))
        lows = [np.linalg.eigvalsh(sym).min()] if len(sym) else []
        if self.tail.size:
            lows.append(self.tail.min())
        return float(min(lows))

    @classmethod
    def from_dense(cls, matrix: np.ndarray, n_blocks: int) -> BlockDiagonal | None:
        """The block form of ``matrix`` if it has this layout (zero elsewhere), else ``None``."""
        matrix = np.asarray(matrix, dtype=float)
        nb3 = 3 * n_blocks
        blocks = np.stack([matrix[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(n_blocks)])
        tail = np.diag(matrix[nb3:, nb3:]).copy()
        if np.array_equal(cls(blocks, tail).dense(), matrix):
            return cls(blocks, tail)
        return None


class NonMinimalModel:
    """The stacked Jacobian, its derivatives and the constant-inertia dynamics of an arm.

    Args:
        arm: the arm (see :func:`~adaptive_ctrl.arm.load_arm`).
        rotors: add one rotor row per joint (rotor inertia as a body). ``None`` adds them exactly
            when the arm has non-zero armature.

    Attributes:
        arm: the arm.
        n: number of joints.
        dim: rows of J, i.e. size of v (6n, or 7n with rotor rows).
        has_rotors: whether rotor rows are present.
        parameter_names: names of the entries of theta, e.g. ``"link1.mass"``, ``"link1.Izz"``,
            ``"shoulder.armature"``.
    """

    def __init__(self, arm: Arm, *, rotors: bool | None = None) -> None:
        self.arm = arm
        n = arm.n
        self.n = n
        self.has_rotors = bool(np.any(arm.armature > 0)) if rotors is None else bool(rotors)
        self.n_rotors = n if self.has_rotors else 0
        self.dim = 6 * n + self.n_rotors
        # Our own copy of the model, with one frame at each body's CoM (axes of the body frame).
        model = pin.Model(arm.model)
        self._frames = []
        for j in range(1, model.njoints):
            placement = pin.SE3(np.eye(3), np.array(model.inertias[j].lever))
            frame = pin.Frame(f"_com_{model.names[j]}", j, 0, placement, pin.FrameType.OP_FRAME)
            self._frames.append(model.addFrame(frame))
        self._model = model
        self._data = model.createData()
        self._g0 = np.array(model.gravity.linear, dtype=float)
        names = []
        for body in arm.body_names:
            names.append(f"{body}.mass")
            names.extend(f"{body}.{field}" for field in _INERTIA_FIELDS)
        if self.has_rotors:
            names.extend(f"{joint}.armature" for joint in arm.joint_names)
        self.parameter_names: tuple[str, ...] = tuple(names)
        self.n_parameters = len(names)
        theta = []
        for j in range(1, model.njoints):
            inertia = model.inertias[j]
            tensor = np.asarray(inertia.inertia)
            theta.append(inertia.mass)
            theta.extend(tensor[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]])
        if self.has_rotors:
            theta.extend(arm.armature)
        self._theta = np.array(theta, dtype=float)
        self._theta.setflags(write=False)
        self._build_regressor_index()
        self._rotor_rows = np.eye(n)[: self.n_rotors]
        self._rotor_zeros = np.zeros((self.n_rotors, n))

    # -- parameters -----------------------------------------------------------------------------
    def true_parameters(self) -> np.ndarray:
        """The parameters theta read from the URDF (and the armature), shape (n_parameters,)."""
        return self._theta.copy()

    def select(self, spec: str | Sequence[str]) -> np.ndarray:
        """Indices into theta of a parameter subset.

        Args:
            spec: ``"all"``, ``"masses"`` (the paper's choice), ``"inertias"`` (the six inertia
                entries of every body), ``"armature"``, or a sequence of parameter names.

        Returns:
            Sorted integer indices into theta.

        Raises:
            ParameterError: an unknown keyword or parameter name (the message lists valid ones).
        """
        names = self.parameter_names
        if isinstance(spec, str):
            suffixes = {
                "all": None,
                "masses": (".mass",),
                "inertias": tuple(f".{f}" for f in _INERTIA_FIELDS),
                "armature": (".armature",),
            }
            if spec not in suffixes:
                raise ParameterError(
                    f"unknown parameter subset '{spec}': use one of {sorted(suffixes)} or a list "
                    f"of parameter names such as {list(names[:3])}."
                )
            ends = suffixes[spec]
            if ends is None:
                return np.arange(self.n_parameters)
            return np.array([i for i, name in enumerate(names) if name.endswith(ends)], dtype=int)
        index = {name: i for i, name in enumerate(names)}
        unknown = [name for name in spec if name not in index]
        if unknown:
            raise ParameterError(f"unknown parameter names {unknown}; valid names: {list(names)}.")
        return np.array(sorted({index[name] for name in spec}), dtype=int)

    def check_parameters(self, theta: np.ndarray, what: str = "theta") -> np.ndarray:
        """Return ``theta`` as an array of shape (n_parameters,) or raise ShapeError."""
        arr = np.asarray(theta, dtype=float)
        if arr.shape != (self.n_parameters,):
            raise ShapeError(
                f"{what} has shape {arr.shape}; this model has {self.n_parameters} parameters "
                f"(7 per body{', 1 per rotor' if self.has_rotors else ''})."
            )
        return arr

    # -- kinematics -----------------------------------------------------------------------------
    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The stacked Jacobian J(q), shape (dim, n) (eq. (6)).

        Args:
            q: joint coordinates (n,) [rad or m].
        """
        model, data = self._model, self._data
        pin.computeJointJacobians(model, data, self.arm.to_pinocchio(q))
        pin.updateFramePlacements(model, data)
        return self._stack(_jac)

    def jacobian_derivative(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """J_dot(q, x) = sum_k dJ/dq_k x_k, shape (dim, n); linear in x.

        Args:
            q: joint coordinates (n,).
            x: any velocity-like vector (n,); x = q_dot gives dJ/dt.
        """
        model, data = self._model, self._data
        pin.computeJointJacobiansTimeVariation(model, data, self.arm.to_pinocchio(q), x)
        pin.updateFramePlacements(model, data)
        return self._stack(_jac_dot)

    def kinematics(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J(q) and J_dot(q, x) from one pass of Pinocchio's kinematics.

        Returns:
            (J, J_dot), each (dim, n).
        """
        model, data = self._model, self._data
        pin.computeJointJacobiansTimeVariation(model, data, self.arm.to_pinocchio(q), x)
        pin.updateFramePlacements(model, data)
        return self._stack(_jac), self._stack(_jac_dot)

    def _stack(self, getter: Any) -> np.ndarray:
        """Stack the CoM-frame Jacobians (or their time variations) in the paper's row order.

        The linear rows of body i are those of its CoM frame in LOCAL_WORLD_ALIGNED axes (the CoM
        velocity in world axes, J_p^i); its angular rows are those of the LOCAL frame (the body's
        angular velocity in its own axes, J_o^i = R_i^T J_w^i). Pinocchio's time variations in
        these two conventions are exactly d/dt J_p^i and d/dt J_o^i.
        """
        model, data = self._model, self._data
        frames = self._frames
        lin = [getter(model, data, f, _LWA)[:3] for f in frames]
        ang = [getter(model, data, f, _LOCAL)[3:] for f in frames]
        if self.has_rotors:
            ang.append(self._rotor_rows if getter is _jac else self._rotor_zeros)
        return np.concatenate(lin + ang)

    def second_order(
        self, q: np.ndarray, q_dot: np.ndarray, x: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """The second-order piece [d/dq (J_dot(q, x) w)] q_dot, shape (dim,).

        It is the part of d/dt [J_dot(q, x) w] that comes from q moving (design note, section 5:
        d/dt[J_dot(q, x)] w = J_dot(q, x_dot) w + [d/dq (J_dot(q, x) w)] q_dot). Computed as one
        central directional difference of J_dot along q_dot (two extra kinematics passes); the
        step is scaled to ||q_dot|| so that truncation (h^2) and round-off (eps/h) balance near
        1e-10 relative.

        Args:
            q: joint coordinates (n,).
            q_dot: the direction of motion (n,).
            x: the velocity argument of J_dot (n,).
            w: the vector J_dot multiplies (n,).
        """
        speed = float(np.linalg.norm(q_dot))
        if speed == 0.0:
            return np.zeros(self.dim)
        h = 2e-5 / speed
        step = h * np.asarray(q_dot, dtype=float)
        plus = self.kinematics(q + step, x)[1]
        minus = self.kinematics(q - step, x)[1]
        return ((plus - minus) @ w) / (2.0 * h)

    @staticmethod
    def pseudo_inverse(J: np.ndarray) -> np.ndarray:
        """J+ = (J^T J)^-1 J^T (Property 1), by a normal-equation solve; shape (n, dim)."""
        return np.linalg.solve(J.T @ J, J.T)

    # -- dynamics in the stacked coordinates ----------------------------------------------------
    def inertia(self, theta: np.ndarray) -> BlockDiagonal:
        """M(theta) in block form (eq. (3)): m_i I3 blocks, I_i blocks, then the armature."""
        n = self.n
        body = theta[: 7 * n].reshape(n, 7)
        blocks = np.empty((2 * n, 3, 3))
        blocks[:n] = body[:, 0, None, None] * np.eye(3)
        blocks[n:] = body[:, 1:][:, _SYM].reshape(n, 3, 3)
        return BlockDiagonal(blocks, np.asarray(theta[7 * n :], dtype=float))

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        """M(theta) as a dense (dim, dim) matrix, for inspection (use :meth:`inertia` in loops)."""
        return self.inertia(self.check_parameters(theta)).dense()

    def gravity_vector(self, theta: np.ndarray) -> np.ndarray:
        """g(theta) = col[-m_i g0, 0] (eq. (4)), shape (dim,)."""
        masses = theta[: 7 * self.n : 7]
        out = np.zeros(self.dim)
        out[: 3 * self.n] = -np.outer(masses, self._g0).reshape(-1)
        return out

    def gyroscopic(
        self, theta: np.ndarray, v: np.ndarray, v_r: np.ndarray | None = None
    ) -> np.ndarray:
        """c(v) = col[0, w_i x (I_i w_i), 0] (design note, sections 1 and 7), shape (dim,).

        With ``v_r`` it is the bilinear form C(v) v_r := col[0, w_r,i x (I_i w_i), 0], which
        equals c(v) at v_r = v and is skew-symmetric in v_r (section 7's C(w) y := y x (I w)).
        """
        n = self.n
        tensors = self.inertia(theta).blocks[n:]
        w = v[3 * n : 6 * n].reshape(n, 3)
        y = w if v_r is None else v_r[3 * n : 6 * n].reshape(n, 3)
        out = np.zeros(self.dim)
        out[3 * n : 6 * n] = np.cross(y, np.matmul(tensors, w[:, :, None])[:, :, 0]).reshape(-1)
        return out

    def pinocchio_model(self, theta: np.ndarray) -> pin.Model:
        """A copy of the arm's ``pin.Model`` with the dynamic parameters ``theta``.

        CoM positions stay those of the URDF (the paper assumes them known). Useful for baselines
        that call Pinocchio's CRBA/RNEA with estimated parameters.
        """
        theta = self.check_parameters(theta)
        model = pin.Model(self.arm.model)
        n = self.n
        blocks = self.inertia(theta).blocks
        for j in range(1, model.njoints):
            lever = np.array(model.inertias[j].lever)
            model.inertias[j] = pin.Inertia(float(theta[7 * (j - 1)]), lever, blocks[n + j - 1])
        if self.has_rotors:
            model.armature = np.array(theta[7 * n :], dtype=float)
        return model

    def _build_regressor_index(self) -> None:
        n = self.n
        rows, cols, src = [], [], []
        # Linear rows of body i: m_i (a_i - g0); the value vector starts with a_lin - g0 (3n).
        for i in range(n):
            for k in range(3):
                rows.append(3 * i + k)
                cols.append(7 * i)
                src.append(3 * i + k)
        # Angular rows: I a = sum over the six entries; value vector continues with the six
        # columns E_k a per body, i.e. (a0,0,0),(a1,a0,0),(a2,0,a0),(0,a1,0),(0,a2,a1),(0,0,a2).
        pattern = [
            (0, 0, 0),  # row x, Ixx, a_x
            (0, 1, 1),  # row x, Ixy, a_y
            (1, 1, 0),  # row y, Ixy, a_x
            (0, 2, 2),  # row x, Ixz, a_z
            (2, 2, 0),  # row z, Ixz, a_x
            (1, 3, 1),  # row y, Iyy, a_y
            (1, 4, 2),  # row y, Iyz, a_z
            (2, 4, 1),  # row z, Iyz, a_y
            (2, 5, 2),  # row z, Izz, a_z
        ]
        base = 3 * n
        for i in range(n):
            for row, field, comp in pattern:
                rows.append(3 * n + 3 * i + row)
                cols.append(7 * i + 1 + field)
                src.append(base + 3 * i + comp)
        for j in range(self.n_rotors):
            rows.append(6 * n + j)
            cols.append(7 * n + j)
            src.append(base + 3 * n + j)
        self._y_rows = np.array(rows)
        self._y_cols = np.array(cols)
        self._y_src = np.array(src)
        self._g0_tiled = np.tile(self._g0, n)
        # Gyroscopic regressor: w x (E_k w) for body i, entry k.
        basis = np.zeros((6, 3, 3))
        for field, (r, c) in enumerate([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]):
            basis[field, r, c] = basis[field, c, r] = 1.0
        self._inertia_basis = basis

    def regressor(self, a: np.ndarray) -> np.ndarray:
        """Y(a), shape (dim, n_parameters), with M(theta) a + g(theta) = Y(a) theta (eq. (12)).

        Args:
            a: a stacked acceleration-like vector (dim,).
        """
        n = self.n
        values = np.concatenate((a[: 3 * n] - self._g0_tiled, a[3 * n :]))
        Y = np.zeros((self.dim, self.n_parameters))
        Y[self._y_rows, self._y_cols] = values[self._y_src]
        return Y

    def gyroscopic_regressor(self, v: np.ndarray, v_r: np.ndarray | None = None) -> np.ndarray:
        """Y_c(v, v_r), shape (dim, n_parameters), with C(v) v_r = Y_c(v, v_r) theta.

        ``v_r = None`` means v_r = v, so that c(theta, v) = Y_c(v) theta.
        """
        n = self.n
        w = v[3 * n : 6 * n].reshape(n, 3)
        y = w if v_r is None else v_r[3 * n : 6 * n].reshape(n, 3)
        ew = np.einsum("kab,ib->iak", self._inertia_basis, w)  # (n, 3, 6): E_k w
        cols = np.cross(y[:, :, None], ew, axis=1)  # (n, 3, 6): y x (E_k w)
        Y = np.zeros((self.dim, self.n_parameters))
        for i in range(n):
            Y[3 * n + 3 * i : 3 * n + 3 * i + 3, 7 * i + 1 : 7 * i + 7] = cols[i]
        return Y

    def joint_mass_matrix(self, q: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """J^T M(theta) J, the joint-space mass matrix the model implies, shape (n, n)."""
        theta = self._theta if theta is None else theta
        J = self.jacobian(q)
        return J.T @ self.inertia(theta).dot(J)

    def __repr__(self) -> str:
        rotors = ", rotor rows" if self.has_rotors else ""
        return f"NonMinimalModel({self.arm.name!r}, n={self.n}, dim={self.dim}{rotors})"
