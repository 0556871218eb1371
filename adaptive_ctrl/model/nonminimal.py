r"""The paper's non-minimal model of a serial arm: stacked body velocities and a constant inertia.

For an arm of n joints, "body i" is what joint i carries (links welded by fixed joints merged in).
With p_i the CoM of body i in the world and w_i^i its angular velocity in its own frame, the
stacked velocity is (paper, eqs. (5)-(6); docs/theory.md, section 1)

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

How J, J_dot and the second derivatives are computed
----------------------------------------------------

Everything starts from two Pinocchio passes: ``computeStaticRegressor``, whose 3 x 4 blocks are
[t_i, R_i] (the placement of joint frame i, scaled by the inverse total mass, which our private
kinematic copy of the model sets to exactly 1), and ``computeJointJacobians``, the world joint
Jacobian with columns S_j = [v_j; w_j] (linear part at the world origin). With p_i = t_i + R_i c_i,

    J_p^i = (V - [p_i]x W) mask_i,        J_o^i = R_i^T W mask_i,

mask_i selecting the joints that support body i (``model.supports``; any tree). The 6n x 6 matrix
[[I, -[p_i]x], [0, R_i^T]] is linear in the static regressor, so J is one matrix-vector product,
one matrix product and one mask. The derivatives follow from dS_j/dq_k = S_k x S_j (k supports
j): for joints j, k that both support body i, with a the one nearer the base and b the other,

    dJ_p^i[:, j]/dq_k = w_a x J_p^i[:, b],
    dJ_o^i[:, j]/dq_k = J_o^i[:, j] x J_o^i[:, k]   if j is a strict ancestor of k, else 0,

so the tensor T[:, j, k] = dJ[:, j]/dq_k is a gather of about n^3/4 distinct cross products of
columns already computed (one gather, one product, one difference, one gather per configuration),
and J_dot(q, x) = T x for any x costs one matrix-vector product. The second-order piece
[d/dq (J_dot(q, x) w)] y differentiates the same cross products along y (their factors'
derivatives are the columns of J_dot(q, y) and dW(y) = [sum_l y_l w_l x w_a]_a), so it is exact,
not a finite difference.

The model keeps the last configuration's J and T: calls at the same q (by value) reuse them, which
is what a control step does (J_dot for several x, the second-order piece). It is therefore not
safe to share one model between threads.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from ..exceptions import ParameterError, ShapeError
from .arm import Arm

__all__ = ["BlockDiagonal", "NonMinimalModel", "error_scales", "kinematic_model"]

_INERTIA_FIELDS = ("Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")
_dposv = lapack.dposv


_PRODUCTS = frozenset({"Ixy", "Ixz", "Iyz"})
_MOMENTS = ("Ixx", "Iyy", "Izz")


def error_scales(names: Sequence[str], true: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The scale each parameter's error is divided by, and what it is, for named parameters.

    A mass, a moment of inertia (Ixx, Iyy, Izz) or an armature is compared with its own true
    value. A product of inertia (Ixy, Ixz, Iyz) is often 0, so it is compared with its body's
    largest true moment among the named parameters (``"<body>.Izz"``, say); if none of its
    body's moments is named, its error is absolute (scale 1, in kg m^2).

    Args:
        names: parameter names ``"<body>.<field>"`` (as :attr:`NonMinimalModel.parameter_names`).
        true: their true values.

    Returns:
        (scales, bases): the scales (> 0) and, per parameter, ``"true value"``, the name of the
        moment used, or ``"absolute [kg m^2]"``.
    """
    true = np.asarray(true, dtype=float)
    index = {name: i for i, name in enumerate(names)}
    scales = np.maximum(np.abs(true), 1e-12)
    bases = ["true value"] * len(names)
    for i, name in enumerate(names):
        body, _, field = name.rpartition(".")
        if field not in _PRODUCTS:
            continue
        moments = [
            (abs(true[index[m]]), m) for m in (f"{body}.{f}" for f in _MOMENTS) if m in index
        ]
        largest = max(moments, default=(0.0, ""))
        if largest[0] > 0.0:
            scales[i], bases[i] = largest[0], largest[1]
        else:
            scales[i], bases[i] = 1.0, "absolute [kg m^2]"
    return scales, bases


def _vector(value: Any, size: int, what: str, model: NonMinimalModel, kind: str) -> np.ndarray:
    """``value`` as a float array of shape (size,), or a ShapeError saying what it should hold.

    Cheap when the value is right (one conversion, one shape test): the model's methods call it
    on every evaluation.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.shape == (size,):
        return arr
    shape = "entries that are not numbers" if arr is None else f"shape {arr.shape}"
    raise ShapeError(
        f"{what} has {shape}; {model!r} needs shape ({size},): {size} {model._meaning(kind)}."
    )


def _inertia_action(a: np.ndarray) -> np.ndarray:
    """E(a), shape (..., 3, 6), with I a = E(a) [Ixx, Ixy, Ixz, Iyy, Iyz, Izz] for symmetric I.

    Row r of I a is sum_c I[r, c] a_c, so E(a) = [[a0, a1, a2, 0, 0, 0], [0, a0, 0, a1, a2, 0],
    [0, 0, a0, 0, a1, a2]].
    """
    a = np.asarray(a, dtype=float)
    E = np.zeros((*a.shape[:-1], 3, 6))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    E[..., 0, 0], E[..., 0, 1], E[..., 0, 2] = a0, a1, a2
    E[..., 1, 1], E[..., 1, 3], E[..., 1, 4] = a0, a1, a2
    E[..., 2, 2], E[..., 2, 4], E[..., 2, 5] = a0, a1, a2
    return E


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The cross product a x b over the last axis, broadcasting (cheaper than np.cross here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def _skew(y: np.ndarray) -> np.ndarray:
    """[y]x, shape (..., 3, 3): [y]x z = y x z."""
    y = np.asarray(y, dtype=float)
    S = np.zeros((*y.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -y[..., 2], y[..., 1]
    S[..., 1, 0], S[..., 1, 2] = y[..., 2], -y[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -y[..., 1], y[..., 0]
    return S


def _symmetric(entries: np.ndarray) -> np.ndarray:
    """The symmetric 3 x 3 tensors of (..., 6) entries [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]."""
    entries = np.asarray(entries, dtype=float)
    return entries[..., _SYMMETRIC].reshape(*entries.shape[:-1], 3, 3)


# Entry (r, c) of a symmetric 3 x 3 tensor, row-major, as an index into [Ixx, .., Izz].
_SYMMETRIC = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def kinematic_model(model: pin.Model) -> pin.Model:
    """A copy of ``model`` for kinematics only: same joints, unit total mass.

    ``pin.computeStaticRegressor`` returns the blocks [t_j, R_j] / (total mass); with the total
    mass exactly 1 (the first body has unit mass, the others none) they are the joint
    placements themselves, in one array. The inertias of the copy are not those of the robot:
    never use it for dynamics.
    """
    kin = pin.Model(model)
    for j in range(kin.njoints):
        kin.inertias[j] = pin.Inertia.Zero()
    if kin.njoints > 1:
        kin.inertias[1] = pin.Inertia(1.0, np.zeros(3), np.eye(3))
    return kin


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
        x = np.asarray(x, dtype=float)
        nb3 = 3 * self.blocks.shape[0]
        head = x[:nb3].reshape(self.blocks.shape[0], 3, -1)
        out = np.empty(x.shape)
        out[:nb3] = (self.blocks @ head).reshape(x[:nb3].shape)
        out[nb3:] = self.tail.reshape(-1, *([1] * (x.ndim - 1))) * x[nb3:]
        return out

    def congruence(self, J: np.ndarray) -> np.ndarray:
        """The product J^T M J, for J of shape (size, k); shape (k, k).

        For the non-minimal model's J and M(theta) this is the joint-space mass matrix.
        """
        J = np.asarray(J, dtype=float)
        return J.T @ self.dot(J)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """The solution x of M x = b, for b of shape (size,) or (size, k), block by block.

        Raises:
            np.linalg.LinAlgError: a block is singular or a tail entry is zero.
        """
        b = np.asarray(b, dtype=float)
        nb = self.blocks.shape[0]
        nb3 = 3 * nb
        if np.count_nonzero(self.tail) < self.tail.shape[0]:
            raise np.linalg.LinAlgError("singular diagonal tail")
        out = np.empty(b.shape)
        head = b[:nb3].reshape(nb, 3, -1)
        out[:nb3] = np.linalg.solve(self.blocks, head).reshape(b[:nb3].shape)
        out[nb3:] = b[nb3:] / self.tail.reshape(-1, *([1] * (b.ndim - 1)))
        return out

    def inverse(self) -> BlockDiagonal:
        """The inverse, in the same layout."""
        if np.count_nonzero(self.tail) < self.tail.shape[0]:
            raise np.linalg.LinAlgError("singular diagonal tail")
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
        arm: the arm (see :func:`~adaptive_ctrl.model.load_arm`).
        rotors: add one rotor row per joint (rotor inertia as a body). ``None`` adds them exactly
            when the arm has non-zero armature.

    Attributes:
        arm: the arm.
        n: number of joints.
        dim: rows of J, i.e. size of v (6n, or 7n with rotor rows).
        has_rotors: whether rotor rows are present.
        parameter_names: names of the entries of theta, e.g. ``"link1.mass"``, ``"link1.Izz"``,
            ``"shoulder.armature"``.

    The kinematic methods keep the last configuration's J and dJ/dq (compared by value), so that
    several calls at the same q -- J_dot for several velocity arguments, the second-order piece --
    cost one Pinocchio pass. A model is not safe to share between threads.
    """

    def __init__(self, arm: Arm, *, rotors: bool | None = None) -> None:
        self.arm = arm
        n = arm.n
        self.n = n
        self.has_rotors = bool(np.any(arm.armature > 0)) if rotors is None else bool(rotors)
        self.n_rotors = n if self.has_rotors else 0
        self.dim = 6 * n + self.n_rotors
        model = arm.model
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
        self._rotor_rows = np.eye(n)[: self.n_rotors]
        self._rotor_zeros = np.zeros((self.n_rotors, n))
        # Where body i's 3 x 6 block (angular rows, inertia columns) sits in a regressor: the
        # index pair that Y[rows, cols] = blocks (n, 3, 6) needs.
        bodies = np.arange(n)[:, None, None]
        rows = 3 * n + 3 * bodies + np.arange(3)[None, :, None]
        cols = 7 * bodies + 1 + np.arange(6)[None, None, :]
        self._angular_block = (np.broadcast_to(rows, (n, 3, 6)), np.broadcast_to(cols, (n, 3, 6)))
        self._build_kinematics_index()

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
        return _vector(theta, self.n_parameters, what, self, "parameters")

    def _joint_vector(self, value: Any, what: str) -> np.ndarray:
        return _vector(value, self.n, what, self, "joints")

    def _stacked_vector(self, value: Any, what: str) -> np.ndarray:
        return _vector(value, self.dim, what, self, "stacked")

    def _meaning(self, kind: str) -> str:
        """What the entries of a vector of this kind are (for a ShapeError)."""
        rotors = ", 1 per rotor" if self.has_rotors else ""
        if kind == "parameters":
            return f"parameters (7 per body{rotors})"
        if kind == "stacked":
            return f"stacked entries (6 per body{rotors})"
        return f"entries, one per joint {list(self.arm.joint_names)} [rad or m]"

    # -- kinematics: index tables -----------------------------------------------------------------
    def _build_kinematics_index(self) -> None:
        """Precompute the maps from Pinocchio's outputs to J, dJ/dq and the second-order piece.

        Internal layout: one flat buffer ``_buf`` holding, in order,

        * S0 (6n + 3, n): J6, the 6n body rows of J before masking (entries of joints that do not
          support the body are not zeroed), then the world joint axes W,
        * a zero,
        * Y: the entries of [J_dot6(q, y); dW(y)] that are not zero by structure, for some y,
        * a zero.

        A column of S0 is a 3-vector with components at h, h + n, h + 2n (h its "handle"). The
        distinct cross products of pairs of columns ("pairs") are computed once per configuration
        into ``_pair_values``; G (Y rows x n), gathered from them, holds d(entry)/dq_k, so that
        Y = G y.
        """
        arm, n = self.arm, self.n
        model = arm.model
        self._kin = kinematic_model(model)
        self._kin_data = self._kin.createData()
        levers = np.array([np.asarray(model.inertias[j].lever) for j in range(1, n + 1)])
        # anc[i, j]: joint j supports body i (j = i included); strict excludes j = i.
        anc = np.zeros((n, n), dtype=bool)
        for i in range(n):
            for joint in model.supports[i + 1]:
                if joint > 0:
                    anc[i, joint - 1] = True
        strict = anc & ~np.eye(n, dtype=bool)
        self._support_mask, self._levers = anc, levers  # also read by the compiled step
        supports = [[int(j) for j in np.flatnonzero(anc[i])] for i in range(n)]
        strict_supports = [[int(j) for j in np.flatnonzero(strict[i])] for i in range(n)]
        has_strict = [int(a) for a in np.flatnonzero(strict.any(axis=1))]

        rows6 = 6 * n
        s_size = (rows6 + 3) * n
        off_w = rows6 * n
        zero0 = s_size
        self._mask = np.repeat(np.concatenate((anc, anc)), 3, axis=0).astype(float)

        # J6 = (A Jw) * mask with A = [[I, -[p_i]x], [0, R_i^T]] (6n x 6). The varying half of
        # A^T (A^T is stored in C order) is linear in the static regressor [t_i, R_i] (3 x 4n),
        # with p_i = t_i + R_i c_i: one matrix-vector product fills it.
        a_t = np.zeros((6, rows6))
        for i in range(n):
            for r in range(3):
                a_t[r, 3 * i + r] = 1.0
        self._A = a_t.T
        self._A_var = a_t[3:].reshape(-1)
        eps = np.zeros((3, 3, 3))
        for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            eps[a, b, c], eps[a, c, b] = 1.0, -1.0
        cols4 = 4 * n
        sr_map = np.zeros((3 * cols4, 3, rows6))
        for i in range(n):
            for r in range(3):
                for c in range(3):
                    for m in range(3):  # -[p]x[r, c] = eps[r, c, m] p[m]
                        e = eps[r, c, m]
                        if e:
                            sr_map[m * cols4 + 4 * i, c, 3 * i + r] += e
                            sr_map[m * cols4 + 4 * i + 1 : m * cols4 + 4 * i + 4, c, 3 * i + r] += (
                                e * levers[i]
                            )
                    # R_i^T[r, c] = R_i[c, r]
                    sr_map[c * cols4 + 4 * i + 1 + r, c, 3 * n + 3 * i + r] = 1.0
        self._sr_map = sr_map.reshape(3 * cols4, 3 * rows6)

        # Handles of columns of S0.
        def jp(i: int, b: int) -> int:  # J_p^i[:, b]
            return 3 * i * n + b

        def jo(i: int, j: int) -> int:  # J_o^i[:, j]
            return (3 * n + 3 * i) * n + j

        def wa(j: int) -> int:  # w_j
            return off_w + j

        # dJ/dq from dS_j/dq_k = S_k x S_j (k supports j): for joints j, k both supporting body
        # i, with a the one nearer the base and b the other,
        #   dJ_p^i[:, j]/dq_k = w_a x J_p^i[:, b]                    (symmetric in j, k),
        #   dJ_o^i[:, j]/dq_k = J_o^i[:, j] x J_o^i[:, k] if j strictly supports k, else 0,
        #   dw_a/dq_l = w_l x w_a if l strictly supports a, else 0.
        # Each distinct cross product is a "pair" (L, R) of handles, computed once per q.
        pairs: list[tuple[int, int]] = []
        block: list[int] = []  # the body block of a pair of J6 (2n for W)
        coef: list[list[int]] = []  # the entries of outer(w, x) that multiply it
        lin: dict[tuple[int, int, int], int] = {}
        ang: dict[tuple[int, int, int], int] = {}
        world: dict[tuple[int, int], int] = {}
        for i in range(n):
            for a in supports[i]:
                for b in supports[i]:
                    if anc[b, a]:
                        lin[i, a, b] = len(pairs)
                        pairs.append((wa(a), jp(i, b)))
                        block.append(i)
                        coef.append([a * n + b] + ([b * n + a] if a != b else []))
        for i in range(n):
            for k in supports[i]:
                for j in supports[i]:
                    if strict[k, j]:
                        ang[i, j, k] = len(pairs)
                        pairs.append((jo(i, j), jo(i, k)))
                        block.append(n + i)
                        coef.append([j * n + k])
        n_t = len(pairs)  # pairs of dJ/dq; the world ones follow
        for a in range(n):
            for ell in range(n):
                if strict[a, ell]:
                    world[ell, a] = len(pairs)
                    pairs.append((wa(ell), wa(a)))
        n_p = len(pairs)
        lh = np.array([p[0] for p in pairs], dtype=np.intp)[:, None]
        rh = np.array([p[1] for p in pairs], dtype=np.intp)[:, None]
        rot1 = ((np.arange(3) + 1) % 3) * n
        rot2 = ((np.arange(3) + 2) % 3) * n
        # (L x R)[r] = L[r+1] R[r+2] - L[r+2] R[r+1]: (2 factors, 2 terms, pairs, 3).
        self._pair_index = np.array([[lh + rot1, lh + rot2], [rh + rot2, rh + rot1]])
        self._pair_values = np.zeros(3 * n_p + 1)  # the last one stays zero
        self._pair_head = self._pair_values[:-1]
        self._pair_signs = np.array([1.0, -1.0])
        none = 3 * n_p

        # Rows of G: the entries of [J6; W] that are not zero by structure; G[row, k] is the
        # derivative of the entry along q_k (a pair value, or zero).
        g_rows: list[int] = []  # flat index in S0
        g_take: list[list[int]] = []
        for i in range(n):
            for r in range(3):
                for j in supports[i]:
                    row = []
                    for k in range(n):
                        if anc[i, k]:
                            a, b = (j, k) if anc[k, j] else (k, j)
                            row.append(3 * lin[i, a, b] + r)
                        else:
                            row.append(none)
                    g_rows.append((3 * i + r) * n + j)
                    g_take.append(row)
        for i in range(n):
            for r in range(3):
                for j in strict_supports[i]:
                    g_rows.append((3 * n + 3 * i + r) * n + j)
                    g_take.append(
                        [
                            3 * ang[i, j, k] + r if strict[k, j] and anc[i, k] else none
                            for k in range(n)
                        ]
                    )
        for r in range(3):
            for a in has_strict:
                g_rows.append(off_w + r * n + a)
                g_take.append(
                    [3 * world[ell, a] + r if strict[a, ell] else none for ell in range(n)]
                )
        self._g_take = np.array(g_take, dtype=np.intp).reshape(-1, n)
        n_g = len(g_rows)
        off_y = zero0 + 1
        zero1 = off_y + n_g
        self._buf = np.zeros(zero1 + 1)
        buf = self._buf
        self._S0 = buf[:s_size].reshape(rows6 + 3, n)
        self._J6 = self._S0[:rows6]
        self._W = self._S0[rows6:]
        self._Y = buf[off_y:zero1]
        self._Y_ext = buf[off_y : zero1 + 1]
        self._G = np.zeros((n_g, n))
        # Where each S0 entry's derivative sits in the buffer (Y, or the zero after it).
        in_y = np.full(s_size, zero1, dtype=np.intp)
        in_y[g_rows] = off_y + np.arange(n_g)
        # J_dot (dim, n) = Y_ext.take(_jdot_take): rows of Y, or the trailing zero.
        jdot_take = np.full(self.dim * n, n_g, dtype=np.intp)
        for e, s0 in enumerate(g_rows):
            if s0 < off_w:
                jdot_take[s0] = e
        self._jdot_take = jdot_take
        # dJ/dq (dim n, n) = pair values gathered.
        tensor_take = np.full((self.dim * n, n), none, dtype=np.intp)
        tensor_take[[s0 for s0 in g_rows if s0 < off_w]] = self._g_take[
            [e for e, s0 in enumerate(g_rows) if s0 < off_w]
        ]
        self._tensor_take = tensor_take

        # Second order: d/dy [J_dot(q, x) w] = sum_{j,k} w_j x_k d/dy dJ[:, j]/dq_k, and each
        # pair L x R of dJ/dq has the derivative L' x R + L x R', where L' and R' are read from
        # Y = [J_dot(q, y); dW(y)]. Index (2 factors, 4 terms, pairs, 3):
        # + L'[r+1] R[r+2] - L'[r+2] R[r+1] + L[r+1] R'[r+2] - L[r+2] R'[r+1].
        lt, rt = lh[:n_t], rh[:n_t]
        self._dpair_index = np.array(
            [
                [in_y[lt + rot1], in_y[lt + rot2], lt + rot1, lt + rot2],
                [rt + rot2, rt + rot1, in_y[rt + rot2], in_y[rt + rot1]],
            ],
            dtype=np.intp,
        )
        self._signs = np.array([1.0, -1.0, 1.0, -1.0])
        # Contraction with w_j x_k: pair p carries the entries coef[p] of outer(w, x), and adds
        # to the 3 rows of its body block.
        # (one row per pair and component, so that no broadcasting is needed)
        cmat = np.zeros((n_t, 3, n * n))
        for p, entries in enumerate(coef):
            cmat[p, :, entries] = 1.0
        self._coef_map = cmat.reshape(3 * n_t, n * n)
        sel = np.zeros((2 * n, n_t))
        sel[block, np.arange(n_t)] = 1.0
        self._block_sum = sel
        self._key: bytes | None = None
        self._g_ready = False

    # -- kinematics -----------------------------------------------------------------------------
    def _update(self, q: np.ndarray) -> None:
        """Bring J6 and W to configuration q (nothing to do if q is the last one, by value)."""
        q = self._joint_vector(q, "q")
        key = q.tobytes()
        if key == self._key:
            return
        self._key = None
        self._g_ready = False
        kin, data = self._kin, self._kin_data
        placements = pin.computeStaticRegressor(kin, data, self.arm.to_pinocchio(q))
        jw = pin.computeJointJacobians(kin, data)
        np.dot(placements.ravel(), self._sr_map, out=self._A_var)
        # Unmasked: dJ/dq only reads entries of joints that support the body; J is masked on
        # the way out.
        np.dot(self._A, jw, out=self._J6)
        self._W[...] = jw[3:]
        self._key = key

    def _tensor(self) -> np.ndarray:
        """G at the current configuration: d/dq of the non-structural-zero entries of J6, W."""
        if not self._g_ready:
            # mode="wrap" only because it is the fastest mode here; every index is in range.
            factors = self._buf.take(self._pair_index, mode="wrap")
            terms = (factors[0] * factors[1]).reshape(2, -1)
            np.dot(self._pair_signs, terms, out=self._pair_head)
            self._G = self._pair_values.take(self._g_take, mode="wrap")
            self._g_ready = True
        return self._G

    def _jdot(self, x: np.ndarray) -> np.ndarray:
        x = self._joint_vector(x, "x (the velocity argument of J_dot)")
        np.dot(self._tensor(), x, out=self._Y)
        return self._Y_ext.take(self._jdot_take).reshape(self.dim, self.n)

    def _jacobian_copy(self) -> np.ndarray:
        J6 = self._J6 * self._mask
        if self.n_rotors:
            return np.concatenate((J6, self._rotor_rows))
        return J6

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """The stacked Jacobian J(q), shape (dim, n) (eq. (6)).

        Args:
            q: joint coordinates (n,) [rad or m].
        """
        self._update(q)
        return self._jacobian_copy()

    def jacobian_derivative(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """J_dot(q, x) = sum_k dJ/dq_k x_k, shape (dim, n); linear in x.

        Args:
            q: joint coordinates (n,).
            x: any velocity-like vector (n,); x = q_dot gives dJ/dt.
        """
        self._update(q)
        return self._jdot(x)

    def jacobian_derivatives(self, q: np.ndarray, xs: Iterable[np.ndarray]) -> list[np.ndarray]:
        """J_dot(q, x) for several x at the same q (one kinematics pass), in order.

        Each entry equals ``jacobian_derivative(q, x)``; after the first, each costs one
        matrix-vector product.

        Args:
            q: joint coordinates (n,).
            xs: velocity-like vectors, each (n,).

        Returns:
            One (dim, n) array per x.
        """
        self._update(q)
        return [self._jdot(x) for x in xs]

    def jacobian_gradient(self, q: np.ndarray) -> np.ndarray:
        """The tensor T = dJ/dq, shape (dim, n, n): T[:, j, k] = d J[:, j] / d q_k.

        J_dot(q, x) = T @ x for any x. Exact (from dS_j/dq_k = S_k x S_j for the world joint
        Jacobian columns), not a finite difference.

        Args:
            q: joint coordinates (n,).
        """
        n = self.n
        self._update(q)
        self._tensor()
        return self._pair_values.take(self._tensor_take).reshape(self.dim, n, n)

    def kinematics(self, q: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J(q) and J_dot(q, x) from one pass of Pinocchio's kinematics.

        Returns:
            (J, J_dot), each (dim, n).
        """
        self._update(q)
        return self._jacobian_copy(), self._jdot(x)

    def second_order(
        self, q: np.ndarray, q_dot: np.ndarray, x: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """The second-order piece [d/dq (J_dot(q, x) w)] q_dot, shape (dim,).

        It is the part of d/dt [J_dot(q, x) w] that comes from q moving (docs/theory.md, section 5:
        d/dt[J_dot(q, x)] w = J_dot(q, x_dot) w + [d/dq (J_dot(q, x) w)] q_dot). Computed exactly:
        the entries of dJ/dq are cross products of columns of J and of the world joint axes W,
        and their derivatives along q_dot are the columns of J_dot(q, q_dot) and of dW(q_dot).

        Args:
            q: joint coordinates (n,).
            q_dot: the direction of motion (n,).
            x: the velocity argument of J_dot (n,).
            w: the vector J_dot multiplies (n,).
        """
        self._update(q)
        np.dot(self._tensor(), self._joint_vector(q_dot, "q_dot"), out=self._Y)
        factors = self._buf.take(self._dpair_index, mode="wrap")
        derivs = self._signs.dot((factors[0] * factors[1]).reshape(4, -1))
        w = self._joint_vector(w, "w")
        coef = self._coef_map.dot((w[:, None] * self._joint_vector(x, "x")).reshape(-1))
        rows6 = self._block_sum.dot((derivs * coef).reshape(-1, 3)).reshape(-1)
        if not self.n_rotors:
            return rows6
        return np.concatenate((rows6, np.zeros(self.n_rotors)))

    @staticmethod
    def pseudo_inverse(J: np.ndarray) -> np.ndarray:
        """J+ = (J^T J)^-1 J^T (Property 1), by a normal-equation solve; shape (n, dim).

        A Cholesky solve (LAPACK ``dposv``) of the normal equations; if J^T J is not numerically
        positive definite it falls back to a general solve (which raises on a singular J^T J).
        """
        J = np.asarray(J, dtype=float)
        JT = J.T
        gram = JT.dot(J)
        # gram is symmetric: its transpose is the Fortran-ordered array LAPACK wants, no copy.
        _, out, info = _dposv(gram.T, JT, overwrite_a=True)
        if info != 0:
            return np.linalg.solve(JT.dot(J), JT)
        return out

    # -- dynamics in the stacked coordinates ----------------------------------------------------
    def _split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Theta as (masses (n,), CoM inertia entries (n, 6), armature (n_rotors,))."""
        theta = np.asarray(theta, dtype=float)
        n = self.n
        per_body = theta[: 7 * n].reshape(n, 7)
        return per_body[:, 0], per_body[:, 1:], theta[7 * n :]

    def inertia(self, theta: np.ndarray) -> BlockDiagonal:
        """M(theta) in block form (eq. (3)): m_i I3 blocks, I_i blocks, then the armature."""
        masses, inertias, armature = self._split(theta)
        linear = masses[:, None, None] * np.eye(3)
        return BlockDiagonal(np.concatenate((linear, _symmetric(inertias))), armature.copy())

    def mass_matrix(self, theta: np.ndarray) -> np.ndarray:
        """M(theta) as a dense (dim, dim) matrix, for inspection (use :meth:`inertia` in loops)."""
        return self.inertia(self.check_parameters(theta)).dense()

    def gravity_vector(self, theta: np.ndarray) -> np.ndarray:
        """g(theta) = col[-m_i g0, 0] (eq. (4)), shape (dim,)."""
        masses, _, _ = self._split(self.check_parameters(theta))
        out = np.zeros(self.dim)
        out[: 3 * self.n] = (-masses[:, None] * self._g0).reshape(-1)
        return out

    def _angular(self, v: np.ndarray) -> np.ndarray:
        """The body angular velocities w_i^i of a stacked vector v, shape (n, 3)."""
        n = self.n
        return np.asarray(v, dtype=float)[3 * n : 6 * n].reshape(n, 3)

    def gyroscopic(
        self, theta: np.ndarray, v: np.ndarray, v_r: np.ndarray | None = None
    ) -> np.ndarray:
        """c(v) = col[0, w_i x (I_i w_i), 0] (docs/theory.md, sections 1 and 7), shape (dim,).

        With ``v_r`` it is the bilinear form C(v) v_r := col[0, w_r,i x (I_i w_i), 0], which
        equals c(v) at v_r = v and is skew-symmetric in v_r (section 7's C(w) y := y x (I w)).
        """
        n = self.n
        w = self._angular(v)
        w_r = w if v_r is None else self._angular(v_r)
        _, inertias, _ = self._split(theta)
        I_w = (_symmetric(inertias) @ w[:, :, None])[:, :, 0]
        out = np.zeros(self.dim)
        out[3 * n : 6 * n] = _cross(w_r, I_w).reshape(-1)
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

    def regressor(self, a: np.ndarray) -> np.ndarray:
        """Y(a), shape (dim, n_parameters), with M(theta) a + g(theta) = Y(a) theta (eq. (12)).

        Per body i, the linear rows carry a_i - g0 in the column of m_i, the angular rows
        E(alpha_i) (I alpha = E(alpha) [Ixx..Izz], :func:`_inertia_action`) in the columns of
        I_i; rotor row j carries its acceleration in the column of armature_j.

        Args:
            a: a stacked acceleration-like vector (dim,).
        """
        n = self.n
        a = self._stacked_vector(a, "a")
        Y = np.zeros((self.dim, self.n_parameters))
        bodies = np.arange(n)
        linear = (a[: 3 * n].reshape(n, 3) - self._g0).reshape(-1)
        Y[np.arange(3 * n), np.repeat(7 * bodies, 3)] = linear
        Y[self._angular_block] = _inertia_action(self._angular(a))  # (n, 3, 6) blocks
        rotors = np.arange(self.n_rotors)
        Y[6 * n + rotors, 7 * n + rotors] = a[6 * n :]
        return Y

    def gyroscopic_regressor(self, v: np.ndarray, v_r: np.ndarray | None = None) -> np.ndarray:
        """Y_c(v, v_r), shape (dim, n_parameters), with C(v) v_r = Y_c(v, v_r) theta.

        ``v_r = None`` means v_r = v, so that c(theta, v) = Y_c(v) theta. Per body,
        w_r x (I w) = [w_r]x E(w) [Ixx..Izz].
        """
        w = self._angular(v)
        w_r = w if v_r is None else self._angular(v_r)
        Y = np.zeros((self.dim, self.n_parameters))
        Y[self._angular_block] = _skew(w_r) @ _inertia_action(w)  # (n, 3, 6) blocks
        return Y

    def joint_mass_matrix(self, q: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        """J^T M(theta) J, the joint-space mass matrix the model implies, shape (n, n)."""
        theta = self._theta if theta is None else theta
        return self.inertia(theta).congruence(self.jacobian(q))

    def __reduce__(self) -> tuple[object, tuple[Arm]]:
        # The internal arrays are views of one buffer, which pickling would not keep: rebuild.
        return functools.partial(NonMinimalModel, rotors=self.has_rotors), (self.arm,)

    def __repr__(self) -> str:
        rotors = ", rotor rows" if self.has_rotors else ""
        return f"NonMinimalModel({self.arm.name!r}, n={self.n}, dim={self.dim}{rotors})"
