r"""Exciting trajectories for identifying the rigid-body parameters of an arm.

An adaptive controller (or an offline least-squares fit) learns the parameters theta only as far
as the motion excites them: with tau = Y_j(q, q_dot, q_ddot) theta, the estimate along a
trajectory is as well conditioned as the stacked regressor W = [Y_j(t_1); ..; Y_j(t_N)]. This
module provides, after Swevers et al. (1997), "Optimal robot excitation and identification",
IEEE Transactions on Robotics and Automation 13(5), 730-740:

* :class:`FourierTrajectory`, the periodic finite Fourier series of the paper, eq. (3), with
  analytic derivatives up to the jerk;
* :func:`identification_regressor`, the joint-space regressor Y_j in the parameter layout of
  :class:`~adaptive_ctrl.model.NonMinimalModel` (7 per body, then one armature per joint);
* :func:`regressor_condition` and :func:`identifiable`, the (scaled) condition number of W and the
  parameters that W can separate;
* :func:`exciting_trajectory`, a seeded random search (optionally refined by Nelder-Mead) for the
  Fourier coefficients of smallest condition number inside the joint position, velocity and
  acceleration limits; :func:`fourier_candidates` gives the random candidates it searches.

Measured on a shared 2-core machine with the defaults of :func:`exciting_trajectory`
(``harmonics=5``, ``base_frequency=0.1`` Hz, ``candidates=200``, ``samples=200``, ``seed=0``,
``margin=0.1``, ``start_at_rest=True``), and with ``refine=300`` Nelder-Mead evaluations:

=============================  =======  =========  ========  ===========  ========
arm, ``indices``               columns  condition  time [s]  refined      time [s]
=============================  =======  =========  ========  ===========  ========
paper_2dof, ``"masses"``       2        11.2       1.5-2.4   9.3          3.6
paper_2dof, ``"identifiable"`` 4        28.1       1.5-2.4   25.2         3.6
panda, ``"masses"``            7        5.8e4      2.1-3.6   5.6e4        5.2
panda, ``"identifiable"``      37       1.4e3      3.0-4.8   1.4e3        7.2
=============================  =======  =========  ========  ===========  ========

(times vary with the load of the machine; about two thirds of a paper_2dof run and half of a
Panda run is the 2000-point grid on which each candidate is fitted into the limits, the rest
mostly Pinocchio's regressor at 200 times per candidate).

With the centres of mass known, the planar arm's identifiable set is the two masses and the two
Izz (no joint turns about x or y). The Panda's has 37 of its 49 parameters: body 1 turns about
the vertical only, so its mass and five of its inertia entries are lost in Izz, and six more
entries of bodies 2, 4 and 6 only act in fixed combinations. Its ``"masses"`` condition is large
because the CoM of body 1 lies close to the first axis: its mass hardly acts on the torques.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import qr
from scipy.optimize import minimize

from ..exceptions import ParameterError, ShapeError, TrajectoryError
from ..model.nonminimal import NonMinimalModel
from .trajectories import Trajectory

__all__ = [
    "DEFAULT_ACCELERATION_LIMIT",
    "DEFAULT_VELOCITY_LIMIT",
    "FourierTrajectory",
    "exciting_trajectory",
    "fourier_candidates",
    "identifiable",
    "identification_regressor",
    "parameter_scale",
    "regressor_condition",
]

FloatArray = NDArray[np.floating[Any]]
IndexSpec = str | Sequence[str] | Sequence[int] | NDArray[np.integer[Any]] | None

DEFAULT_VELOCITY_LIMIT = 2.0
"""Joint speed limit [rad/s] used where the URDF gives none (zero, infinite or absent)."""

DEFAULT_ACCELERATION_LIMIT = 10.0
"""Joint acceleration limit [rad/s^2] used unless one is given (URDFs carry none)."""

GRID_SAMPLES = 2000
"""Points per period of the grid on which ranges and peaks are computed."""

_RTOL = 1e-9  # a pivot below this fraction of the largest one counts as a dependent column


def _finite(value: ArrayLike, argument: str) -> FloatArray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(f"{argument} is not a rectangular array of numbers: {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise TrajectoryError(f"{argument} has non-finite entries: {array}")
    array.setflags(write=False)
    return array


class FourierTrajectory(Trajectory):
    r"""The finite Fourier series of Swevers et al. (1997), eq. (3), per joint j.

    .. math::

        q_j(t) = q_{0,j} + \sum_{l=1}^{L} \frac{a_{jl}}{\omega_f l} \sin(\omega_f l t)
                 - \frac{b_{jl}}{\omega_f l} \cos(\omega_f l t),
        \qquad \omega_f = 2 \pi f_f,

    periodic with period 1 / f_f; q0 is the mean position over a period, a and b are the
    velocity amplitudes (q_dot_j = sum_l a_jl cos(w_f l t) + b_jl sin(w_f l t)). All derivatives
    up to the jerk are analytic.

    Args:
        q0: mean positions (n,) [rad].
        a: sine coefficients (n, L) [rad/s].
        b: cosine coefficients (n, L) [rad/s].
        base_frequency: f_f [Hz], positive.

    Raises:
        ShapeError: a, b are not of one shape (n, L) with L >= 1, or q0 is not (n,).
        TrajectoryError: an entry is not finite, or base_frequency is not positive and finite.

    """

    def __init__(self, q0: ArrayLike, a: ArrayLike, b: ArrayLike, base_frequency: float) -> None:
        a_arr, b_arr, q0_arr = _finite(a, "a"), _finite(b, "b"), _finite(q0, "q0")
        if a_arr.ndim != 2 or a_arr.shape[0] < 1 or a_arr.shape[1] < 1:
            raise ShapeError(
                f"a has shape {a_arr.shape}, expected (n, L): one row per joint, one column per "
                "harmonic, n >= 1 and L >= 1"
            )
        if b_arr.shape != a_arr.shape:
            raise ShapeError(f"b has shape {b_arr.shape}, expected the shape of a {a_arr.shape}")
        n, L = a_arr.shape
        if q0_arr.shape != (n,):
            raise ShapeError(f"q0 has shape {q0_arr.shape}, expected ({n},) like the rows of a")
        try:
            frequency = float(base_frequency)
        except (TypeError, ValueError):
            raise TrajectoryError(
                f"base_frequency must be a positive number [Hz], got {base_frequency!r}"
            ) from None
        if not (math.isfinite(frequency) and frequency > 0.0):
            raise TrajectoryError(
                f"base_frequency must be positive and finite [Hz], got {base_frequency!r}"
            )
        super().__init__(n)
        self._a, self._b, self._q0 = a_arr, b_arr, q0_arr
        self._frequency = frequency
        omega = 2.0 * math.pi * frequency * np.arange(1, L + 1)  # (L,)
        self._omega = omega
        # Derivative k is sum_l S[k, j, l] sin(w_l t) + C[k, j, l] cos(w_l t); the derivative of
        # S sin + C cos is w (-C) sin + w S cos.
        S = np.empty((4, n, L))
        C = np.empty((4, n, L))
        S[0], C[0] = a_arr / omega, -b_arr / omega
        for k in range(3):
            S[k + 1], C[k + 1] = -omega * C[k], omega * S[k]
        S.setflags(write=False)
        C.setflags(write=False)
        self._S, self._C = S, C

    # -- coefficients -----------------------------------------------------------------------
    @property
    def a(self) -> FloatArray:
        """Sine coefficients (n, L) [rad/s]."""
        return self._a.copy()

    @property
    def b(self) -> FloatArray:
        """Cosine coefficients (n, L) [rad/s]."""
        return self._b.copy()

    @property
    def q0(self) -> FloatArray:
        """Mean positions over a period (n,) [rad]."""
        return self._q0.copy()

    @property
    def harmonics(self) -> int:
        """Number of harmonics L."""
        return int(self._a.shape[1])

    @property
    def base_frequency(self) -> float:
        """Base frequency f_f [Hz]."""
        return self._frequency

    @property
    def period(self) -> float:
        """Period 1 / f_f [s]."""
        return 1.0 / self._frequency

    @property
    def duration(self) -> float:
        """Always inf: the series repeats for ever."""
        return math.inf

    # -- evaluation -------------------------------------------------------------------------
    def _evaluate(self, t: float, order: int) -> tuple[FloatArray, ...]:
        angle = self._omega * t
        values = self._S[: order + 1] @ np.sin(angle) + self._C[: order + 1] @ np.cos(angle)
        values[0] += self._q0
        return tuple(values)

    def _sample(self, t: FloatArray, order: int) -> tuple[FloatArray, ...]:
        angle = t[:, None] * self._omega  # (N, L)
        sin, cos = np.sin(angle), np.cos(angle)
        out = []
        for k in range(order + 1):
            value = sin @ self._S[k].T + cos @ self._C[k].T  # (N, n)
            if k == 0:
                value += self._q0
            out.append(value)
        return tuple(out)

    # -- ranges and peaks -------------------------------------------------------------------
    def _grid(self, order: int, samples: int) -> FloatArray:
        if samples < 1:
            raise TrajectoryError(f"samples must be a positive integer, got {samples}")
        times = np.linspace(0.0, self.period, int(samples), endpoint=False)
        return self._sample(times, order)[order]

    def _inflation(self, samples: int) -> float:
        """1 / (1 - pi L / N): the grid's extreme times this bounds the true one (Bernstein)."""
        ratio = math.pi * self.harmonics / samples
        if ratio >= 0.5:
            raise TrajectoryError(
                f"a bound needs samples > {2 * math.pi * self.harmonics:.0f} "
                f"(2 pi per harmonic), got {samples}"
            )
        return 1.0 / (1.0 - ratio)

    def position_range(
        self, samples: int = GRID_SAMPLES, *, bound: bool = False
    ) -> tuple[FloatArray, FloatArray]:
        """Extremes of q_d over a period, on a uniform grid of ``samples`` times.

        Args:
            samples: grid points over one period.
            bound: widen the grid's range about its centre by 1 / (1 - pi L / samples) so that it
                certainly contains q_d for all t: by Bernstein's inequality a trigonometric
                polynomial of degree L moves at most pi L / samples of its peak between the grid
                point nearest to its extreme and the extreme.

        Returns:
            (minimum (n,), maximum (n,)) [rad]; exact up to the grid unless ``bound``.

        """
        q = self._grid(0, samples)
        low, high = q.min(axis=0), q.max(axis=0)
        if not bound:
            return low, high
        centre, half = 0.5 * (low + high), 0.5 * (high - low) * self._inflation(samples)
        return centre - half, centre + half

    def velocity_peak(self, samples: int = GRID_SAMPLES, *, bound: bool = False) -> FloatArray:
        """Largest |q_d_dot| over a period per joint (n,) [rad/s], on a grid (see position_range).

        With ``bound`` the grid's peak times 1 / (1 - pi L / samples), an upper bound.
        """
        peak = np.abs(self._grid(1, samples)).max(axis=0)
        return peak * self._inflation(samples) if bound else peak

    def acceleration_peak(self, samples: int = GRID_SAMPLES, *, bound: bool = False) -> FloatArray:
        """Largest |q_d_ddot| over a period per joint (n,) [rad/s^2], on a grid.

        With ``bound`` the grid's peak times 1 / (1 - pi L / samples), an upper bound.
        """
        peak = np.abs(self._grid(2, samples)).max(axis=0)
        return peak * self._inflation(samples) if bound else peak

    def __repr__(self) -> str:
        return (
            f"FourierTrajectory(n={self._n}, harmonics={self.harmonics}, "
            f"base_frequency={self._frequency:.6g} Hz)"
        )


# -- the joint-space regressor ----------------------------------------------------------------
class _Regressor:
    """Pinocchio's joint torque regressor mapped to the model's parameter layout."""

    def __init__(self, model: NonMinimalModel) -> None:
        arm = model.arm
        self.arm, self.n, self.p = arm, model.n, model.n_parameters
        self.has_rotors = model.has_rotors
        self.data = arm.model.createData()
        n = model.n
        # pi_i = A(c_i) theta_i: Pinocchio's [m, m c, Ixx, Ixy, Iyy, Ixz, Iyz, Izz] about the joint
        # frame origin from [m, Ixx, Ixy, Ixz, Iyy, Iyz, Izz] about the CoM c_i (fixed):
        # m c is linear in m, and I_origin = I_c + m (c^T c 1 - c c^T).
        block = np.zeros((10 * n, 7 * n))
        for i in range(n):
            c = np.asarray(arm.model.inertias[i + 1].lever, dtype=float)
            shift = c @ c * np.eye(3) - np.outer(c, c)
            A = np.zeros((10, 7))
            A[0, 0] = 1.0
            A[1:4, 0] = c
            # (row in Pinocchio's vector, column in ours, entry of the shift)
            for row, col, (r, s) in (
                (4, 1, (0, 0)),
                (5, 2, (0, 1)),
                (6, 4, (1, 1)),
                (7, 3, (0, 2)),
                (8, 5, (1, 2)),
                (9, 6, (2, 2)),
            ):
                A[row, col] = 1.0
                A[row, 0] = shift[r, s]
            block[10 * i : 10 * i + 10, 7 * i : 7 * i + 7] = A
        self.block = block

    def __call__(self, q: FloatArray, q_dot: FloatArray, q_ddot: FloatArray) -> FloatArray:
        """Y_j for (N, n) states: shape (N, n, n_parameters)."""
        arm, n = self.arm, self.n
        N = q.shape[0]
        Y10 = np.empty((N, n, 10 * n))
        regressor = pin.computeJointTorqueRegressor
        for k in range(N):
            Y10[k] = regressor(arm.model, self.data, arm.to_pinocchio(q[k]), q_dot[k], q_ddot[k])
        Y = np.zeros((N, n, self.p))
        Y[:, :, : 7 * n] = Y10 @ self.block
        if self.has_rotors:
            joints = np.arange(n)
            Y[:, joints, 7 * n + joints] = q_ddot
        return Y


_REGRESSORS: weakref.WeakKeyDictionary[NonMinimalModel, _Regressor] = weakref.WeakKeyDictionary()


def _regressor_of(model: NonMinimalModel) -> _Regressor:
    if not isinstance(model, NonMinimalModel):
        raise ParameterError(
            f"expected a NonMinimalModel (NonMinimalModel(load_arm(...))), got {model!r}"
        )
    found = _REGRESSORS.get(model)
    if found is None:
        found = _REGRESSORS[model] = _Regressor(model)
    return found


def identification_regressor(
    model: NonMinimalModel, q: ArrayLike, q_dot: ArrayLike, q_ddot: ArrayLike
) -> FloatArray:
    """The joint-space regressor Y_j with tau = Y_j(q, q_dot, q_ddot) theta.

    theta is in the layout of ``model`` (:attr:`~NonMinimalModel.parameter_names`: per body the
    mass and the inertia about its CoM, then one armature per joint when the model has rotor
    rows), so that ``Y @ model.true_parameters()`` is the inverse dynamics ``pin.rnea`` (gravity,
    Coriolis and, with rotor rows, the armature term; no friction or damping). It is Pinocchio's
    ``computeJointTorqueRegressor`` (10 standard parameters per body about the joint frame)
    times a constant map per body built from the body's fixed CoM c: m c from m, and
    I_origin = I_c + m (c^T c 1 - c c^T); the armature columns hold armature_j q_ddot_j. A model
    built with ``rotors=False`` for an arm with armature leaves the armature term out of Y.

    Args:
        model: the non-minimal model of the arm.
        q: joint positions (n,) [rad] or a batch (N, n) (the arm's coordinates, continuous joints
            as angles).
        q_dot: joint velocities, same shape [rad/s].
        q_ddot: joint accelerations, same shape [rad/s^2].

    Returns:
        Y_j of shape (n, n_parameters), or (N, n, n_parameters) for a batch.

    Raises:
        ShapeError: the arrays do not share a shape (n,) or (N, n), or are not finite.
        ParameterError: ``model`` is not a NonMinimalModel.

    """
    regressor = _regressor_of(model)
    n = model.n
    arrays = []
    for name, value in (("q", q), ("q_dot", q_dot), ("q_ddot", q_ddot)):
        array = np.asarray(value, dtype=float)
        if array.ndim not in (1, 2) or array.shape[-1] != n:
            raise ShapeError(f"{name} has shape {array.shape}, expected ({n},) or (N, {n})")
        if not np.all(np.isfinite(array)):
            raise ShapeError(f"{name} has non-finite entries: {array}")
        arrays.append(array)
    if not arrays[0].shape == arrays[1].shape == arrays[2].shape:
        raise ShapeError(
            f"q, q_dot and q_ddot must share one shape, got {[a.shape for a in arrays]}"
        )
    single = arrays[0].ndim == 1
    Y = regressor(*(np.atleast_2d(a) for a in arrays))
    return Y[0] if single else Y


# -- scaling, stacking and conditioning ---------------------------------------------------------
def parameter_scale(model: NonMinimalModel) -> FloatArray:
    """The nominal size of each parameter (n_parameters,), the default column scale.

    A mass scales by its URDF value, the six inertia entries of a body by the body's mean
    principal moment (trace / 3 of its CoM inertia: the off-diagonal entries are often zero), an
    armature by its value. Each is floored at 1e-3 of the largest of its kind, so that a tiny or
    zero nominal value does not blow its column up; armatures that are all zero take the mean
    inertia scale.
    """
    theta = model.true_parameters()
    n = model.n
    per_body = theta[: 7 * n].reshape(n, 7)
    masses = np.abs(per_body[:, 0])
    moments = np.abs(per_body[:, [1, 4, 6]].sum(axis=1)) / 3.0
    masses = np.maximum(masses, 1e-3 * masses.max()) if masses.max() > 0 else np.ones(n)
    if moments.max() > 0:
        moments = np.maximum(moments, 1e-3 * moments.max())
    else:
        moments = np.ones(n)
    scale = np.column_stack([masses, np.repeat(moments[:, None], 6, axis=1)]).ravel()
    armature = np.abs(theta[7 * n :])
    if armature.size:
        if armature.max() > 0:
            armature = np.maximum(armature, 1e-3 * armature.max())
        else:
            armature = np.full(armature.size, moments.mean())
    return np.concatenate([scale, armature])


def _indices(model: NonMinimalModel, indices: IndexSpec) -> NDArray[np.intp]:
    if indices is None:
        return np.arange(model.n_parameters)
    if isinstance(indices, str):
        return np.asarray(model.select(indices), dtype=np.intp)
    items = list(indices)
    if items and all(isinstance(item, str) for item in items):
        return np.asarray(model.select([str(item) for item in items]), dtype=np.intp)
    try:
        array = np.asarray(items, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"indices must be a subset keyword, parameter names or integers, got {indices!r}"
        ) from None
    p = model.n_parameters
    if (
        array.ndim != 1
        or array.size == 0
        or not np.all(array == np.round(array))
        or not np.all((array >= 0) & (array < p))
        or np.unique(array).size != array.size
    ):
        raise ParameterError(
            f"indices must be distinct integers in [0, {p}) (or names, see "
            f"model.parameter_names), got {indices!r}"
        )
    return array.astype(np.intp)


def _scale(model: NonMinimalModel, scale: ArrayLike | None) -> FloatArray:
    if scale is None:
        return parameter_scale(model)
    array = np.asarray(scale, dtype=float)
    if array.shape != (model.n_parameters,):
        raise ShapeError(
            f"scale has shape {array.shape}, expected ({model.n_parameters},): one entry per "
            "parameter of the model (only the selected ones are used)"
        )
    if not np.all(np.isfinite(array) & (array > 0)):
        raise ParameterError(f"scale entries must be positive and finite, got {array}")
    return array


def _times(trajectory: Trajectory, samples: int, duration: float | None) -> FloatArray:
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise ParameterError(f"samples must be a positive integer, got {samples!r}")
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise TrajectoryError(f"duration must be positive and finite [s], got {duration!r}")
        return np.linspace(0.0, float(duration), int(samples))
    if isinstance(trajectory, FourierTrajectory):
        return np.linspace(0.0, trajectory.period, int(samples), endpoint=False)
    if math.isfinite(trajectory.duration) and trajectory.duration > 0:
        return np.linspace(0.0, trajectory.duration, int(samples))
    raise TrajectoryError(
        f"{trajectory!r} is not periodic and never comes to rest: pass duration=... [s], the "
        "span over which to stack the regressor"
    )


def _stacked(
    model: NonMinimalModel, trajectory: Trajectory, samples: int, duration: float | None
) -> FloatArray:
    """W = [Y_j(t_1); ..; Y_j(t_N)], shape (N n, n_parameters)."""
    regressor = _regressor_of(model)
    if not isinstance(trajectory, Trajectory):
        raise TrajectoryError(f"expected a Trajectory, got {trajectory!r}")
    if trajectory.n != model.n:
        raise ShapeError(f"the trajectory has {trajectory.n} joints, the arm {model.n}")
    if trajectory.order < 2:
        raise TrajectoryError(
            f"the regressor needs accelerations: {trajectory!r} provides derivatives up to "
            f"order {trajectory.order}, not 2"
        )
    q, q_dot, q_ddot = trajectory.sample(_times(trajectory, samples, duration), order=2)
    return regressor(q, q_dot, q_ddot).reshape(-1, model.n_parameters)


def _independent(W: FloatArray, rtol: float) -> NDArray[np.intp]:
    """Sorted columns of W that QR with column pivoting keeps (pivot above rtol of the first)."""
    if W.shape[1] == 0:
        return np.empty(0, dtype=np.intp)
    R, pivots = qr(W, mode="r", pivoting=True)
    diagonal = np.abs(np.diag(R))
    if diagonal.size == 0 or diagonal[0] == 0.0:
        return np.empty(0, dtype=np.intp)
    rank = int(np.count_nonzero(diagonal > rtol * diagonal[0]))
    return np.sort(pivots[:rank]).astype(np.intp)


def identifiable(
    model: NonMinimalModel,
    trajectory: Trajectory,
    *,
    samples: int = 200,
    duration: float | None = None,
    indices: IndexSpec = None,
    scale: ArrayLike | None = None,
    rtol: float = _RTOL,
) -> NDArray[np.intp]:
    """The parameters the stacked regressor of ``trajectory`` separates.

    A QR decomposition with column pivoting of the scaled regressor (see
    :func:`regressor_condition`) keeps, greedily, the column farthest from the span of those
    already kept; a column whose distance falls below ``rtol`` of the first pivot is linearly
    dependent on the kept ones (or zero: a parameter no motion of the arm excites, such as the
    inertia about axes no joint turns about on a planar arm). The kept set is one choice of
    base parameters: a dependent parameter could be swapped with one it combines with.

    Args:
        model: the non-minimal model of the arm.
        trajectory: the motion (order >= 2).
        samples: number of evenly spaced times: over one period for a FourierTrajectory, else
            over [0, duration].
        duration: span [s] for a trajectory that is not a FourierTrajectory (default its own
            finite duration).
        indices: the candidate parameters (a keyword of :meth:`NonMinimalModel.select`, names or
            integer indices); default all.
        scale: column scale (n_parameters,); default :func:`parameter_scale`.
        rtol: relative pivot tolerance.

    Returns:
        Sorted indices into theta of the identifiable parameters among ``indices``.

    """
    columns = _indices(model, indices)
    W = _stacked(model, trajectory, samples, duration)[:, columns] * _scale(model, scale)[columns]
    return columns[_independent(W, rtol)]


def regressor_condition(
    model: NonMinimalModel,
    trajectory: Trajectory,
    *,
    samples: int = 200,
    duration: float | None = None,
    indices: IndexSpec = None,
    scale: ArrayLike | None = None,
) -> float:
    """The 2-norm condition number of the scaled stacked regressor along ``trajectory``.

    W stacks Y_j (:func:`identification_regressor`) at ``samples`` evenly spaced times: one
    period of a FourierTrajectory, else [0, duration]. Its columns are restricted to ``indices``
    and multiplied by ``scale``: the condition number of W then measures the identification of
    the dimensionless parameters theta_k / scale_k. Without a scale it would depend on the units
    (a mass in kg beside an inertia in kg m^2 of 1e-3 would give a large number for a well
    excited motion); with the default, the nominal size of each parameter
    (:func:`parameter_scale`), it does not: changing a parameter's unit multiplies its column and
    divides its nominal value by the same factor.

    Args:
        model: the non-minimal model of the arm.
        trajectory: the motion (order >= 2).
        samples: number of times stacked.
        duration: span [s] for a trajectory that is not a FourierTrajectory (default its own
            finite duration).
        indices: the parameters (a keyword of :meth:`NonMinimalModel.select`, names or integer
            indices); default all, and then a rank-deficient W is refused.
        scale: column scale (n_parameters,), positive; default :func:`parameter_scale`.

    Returns:
        cond(W) = largest / smallest singular value (inf or huge when W is rank deficient and
        ``indices`` was given).

    Raises:
        ParameterError: ``indices`` is None and some parameters cannot be identified (named in
            the message); or bad indices or scale.
        TrajectoryError: the trajectory lacks accelerations or a span to sample.

    """
    columns = _indices(model, indices)
    W = _stacked(model, trajectory, samples, duration)[:, columns] * _scale(model, scale)[columns]
    if indices is None:
        _refuse_dependent(model, columns, columns[_independent(W, _RTOL)], trajectory)
    return float(np.linalg.cond(W))


def _refuse_dependent(
    model: NonMinimalModel,
    columns: NDArray[np.intp],
    kept: NDArray[np.intp],
    trajectory: Trajectory,
    hint: str = "pass indices=identifiable(model, trajectory) or a subset of parameter names",
) -> None:
    lost = [model.parameter_names[k] for k in columns if k not in set(kept.tolist())]
    if lost:
        raise ParameterError(
            f"the regressor along {trajectory!r} has rank {kept.size} for {columns.size} "
            f"parameters: {lost} cannot be identified (no motion excites them, or only in fixed "
            f"combinations with the others); {hint}"
        )


# -- the search ------------------------------------------------------------------------------
def _per_joint(value: ArrayLike, n: int, argument: str) -> FloatArray:
    array = np.array(value, dtype=float)
    if array.ndim == 0:
        array = np.full(n, float(array))
    if array.shape != (n,):
        raise ShapeError(f"{argument} has shape {array.shape}, expected () or ({n},)")
    if not np.all(np.isfinite(array) & (array > 0)):
        raise TrajectoryError(f"{argument} must be positive and finite, got {array}")
    return array


class _Limits:
    """Joint position window, velocity and acceleration limits of the search."""

    def __init__(
        self,
        model: NonMinimalModel,
        margin: float,
        velocity_limit: ArrayLike | None,
        acceleration_limit: ArrayLike | None,
    ) -> None:
        arm, n = model.arm, model.n
        if not 0.0 <= margin < 0.5:
            raise TrajectoryError(f"margin must be in [0, 0.5), got {margin}")
        low, high = np.array(arm.lower, dtype=float), np.array(arm.upper, dtype=float)
        both = np.isinf(low) & np.isinf(high)
        low, high = (
            np.where(both, -math.pi, np.where(np.isinf(low), high - 2 * math.pi, low)),
            np.where(both, math.pi, np.where(np.isinf(high), low + 2 * math.pi, high)),
        )
        span = high - low
        self.centre = 0.5 * (low + high)
        self.half = 0.5 * span * (1.0 - 2.0 * margin)
        if velocity_limit is None:
            urdf = np.array(arm.velocity_limit, dtype=float)
            given = np.isfinite(urdf) & (urdf > 0) & (urdf < 1e10)
            self.velocity = np.where(given, urdf, DEFAULT_VELOCITY_LIMIT)
        else:
            self.velocity = _per_joint(velocity_limit, n, "velocity_limit")
        self.acceleration = _per_joint(
            DEFAULT_ACCELERATION_LIMIT if acceleration_limit is None else acceleration_limit,
            n,
            "acceleration_limit",
        )


def _fitted(
    a: FloatArray, b: FloatArray, frequency: float, limits: _Limits, start_at_rest: bool
) -> FourierTrajectory:
    """Coefficients projected (at rest at t = 0) and scaled per joint into the limits."""
    L = a.shape[1]
    if start_at_rest:
        a = a - a.mean(axis=1, keepdims=True)  # q_dot(0) = sum_l a_jl = 0
        harmonic = np.arange(1, L + 1, dtype=float)
        b = b - np.outer(b @ harmonic / (harmonic @ harmonic), harmonic)  # sum_l l b_jl = 0
    shape = FourierTrajectory(np.zeros(a.shape[0]), a, b, frequency)
    low, high = shape.position_range(bound=True)
    half = 0.5 * (high - low)
    velocity = shape.velocity_peak(bound=True)
    acceleration = shape.acceleration_peak(bound=True)
    with np.errstate(divide="ignore"):
        factor = np.minimum.reduce(
            [limits.half / half, limits.velocity / velocity, limits.acceleration / acceleration]
        )
    factor = np.where(np.isfinite(factor), factor, 0.0)  # a joint that does not move stays
    q0 = limits.centre - factor * 0.5 * (low + high)
    return FourierTrajectory(q0, factor[:, None] * a, factor[:, None] * b, frequency)


def fourier_candidates(
    model: NonMinimalModel,
    *,
    harmonics: int = 5,
    base_frequency: float = 0.1,
    candidates: int = 200,
    seed: int | np.random.Generator | None = 0,
    margin: float = 0.1,
    velocity_limit: ArrayLike | None = None,
    acceleration_limit: ArrayLike | None = None,
    start_at_rest: bool = True,
) -> list[FourierTrajectory]:
    """The random Fourier trajectories that :func:`exciting_trajectory` searches, in order.

    Each draws a and b with independent standard normal entries; with ``start_at_rest`` it
    projects them (orthogonally, per joint) onto sum_l a_jl = 0 and sum_l l b_jl = 0, which make
    q_dot(0) = 0 and q_ddot(0) = 0; then it multiplies joint j's coefficients by the largest
    factor that keeps the bounded range (:meth:`FourierTrajectory.position_range` with
    ``bound=True``) inside the position window and the bounded peaks inside the velocity and
    acceleration limits, and places q0 so that the range is centred in the window. Arguments as
    in :func:`exciting_trajectory`.

    Returns:
        ``candidates`` trajectories within the limits for all t.

    Raises:
        TrajectoryError: bad harmonics, frequency, margin or limits, or ``start_at_rest`` with a
            single harmonic (the constraints would leave no motion).

    """
    _, limits, rng = _search_setup(
        model,
        harmonics,
        base_frequency,
        candidates,
        seed,
        margin,
        velocity_limit,
        acceleration_limit,
        start_at_rest,
    )
    n, base_frequency = model.n, float(base_frequency)
    return [
        _fitted(
            rng.standard_normal((n, harmonics)),
            rng.standard_normal((n, harmonics)),
            base_frequency,
            limits,
            start_at_rest,
        )
        for _ in range(candidates)
    ]


def _search_setup(
    model: NonMinimalModel,
    harmonics: int,
    base_frequency: float,
    candidates: int,
    seed: int | np.random.Generator | None,
    margin: float,
    velocity_limit: ArrayLike | None,
    acceleration_limit: ArrayLike | None,
    start_at_rest: bool,
) -> tuple[_Regressor, _Limits, np.random.Generator]:
    regressor = _regressor_of(model)
    if isinstance(harmonics, bool) or not isinstance(harmonics, int | np.integer) or harmonics < 1:
        raise TrajectoryError(f"harmonics must be a positive integer, got {harmonics!r}")
    if start_at_rest and harmonics < 2:
        raise TrajectoryError(
            "start_at_rest needs harmonics >= 2: with one harmonic q_dot(0) = q_ddot(0) = 0 "
            "leaves no motion"
        )
    try:
        frequency = float(base_frequency)
    except (TypeError, ValueError):
        frequency = math.nan
    if not 0 < frequency < math.inf:
        raise TrajectoryError(
            f"base_frequency must be positive and finite [Hz], got {base_frequency!r}"
        )
    if isinstance(candidates, bool) or not isinstance(candidates, int | np.integer):
        raise TrajectoryError(f"candidates must be a positive integer, got {candidates!r}")
    if candidates < 1:
        raise TrajectoryError(f"candidates must be a positive integer, got {candidates!r}")
    limits = _Limits(model, margin, velocity_limit, acceleration_limit)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    return regressor, limits, rng


def exciting_trajectory(
    model: NonMinimalModel,
    *,
    harmonics: int = 5,
    base_frequency: float = 0.1,
    indices: IndexSpec = "masses",
    candidates: int = 200,
    seed: int | np.random.Generator | None = 0,
    margin: float = 0.1,
    velocity_limit: ArrayLike | None = None,
    acceleration_limit: ArrayLike | None = None,
    start_at_rest: bool = True,
    samples: int = 200,
    refine: int = 0,
) -> tuple[FourierTrajectory, float]:
    """A Fourier trajectory of small regressor condition number within the arm's limits.

    A seeded random search after Swevers et al. (1997): of the :func:`fourier_candidates`
    (each inside the limits for all t), keep the one whose scaled stacked regressor for the
    selected parameters (:func:`regressor_condition`, ``samples`` times over one period) has the
    smallest condition number; then, if ``refine`` > 0, run Nelder-Mead from it over the 2 n L
    coefficients (each evaluation projected and rescaled into the limits as the candidates are)
    for at most ``refine`` evaluations, keeping the better result.

    Limits: positions within the URDF range shrunk by ``margin`` of it at each side (an
    unbounded joint gets +-pi); speeds within the URDF velocity limits, or
    :data:`DEFAULT_VELOCITY_LIMIT` (2 rad/s) where there are none; accelerations within
    :data:`DEFAULT_ACCELERATION_LIMIT` (10 rad/s^2). Each joint's coefficients are scaled until
    its tightest limit is reached.

    A Fourier series has in general q_dot(0) != 0, while the controllers start at rest;
    ``start_at_rest`` (default) constrains the coefficients linearly (sum_l a_jl = 0 and
    sum_l l b_jl = 0), so that q_dot(0) = q_ddot(0) = 0 and the arm can start at rest at q_d(0).

    Measured conditions and runtimes: see the module docstring.

    Args:
        model: the non-minimal model of the arm.
        harmonics: number of harmonics L (>= 2 with ``start_at_rest``).
        base_frequency: f_f [Hz]; the period is 1 / f_f.
        indices: the parameters to identify: a keyword of :meth:`NonMinimalModel.select`
            (``"masses"``, ``"all"``, ...), ``"identifiable"`` (those that the first candidate
            separates, see :func:`identifiable`: the generic identifiable set), names or indices.
        candidates: number of random draws.
        seed: seed or Generator of the draws.
        margin: fraction of each joint's range kept free at each side, in [0, 0.5).
        velocity_limit: scalar or (n,) [rad/s]; default the URDF's (see above).
        acceleration_limit: scalar or (n,) [rad/s^2]; default 10.
        start_at_rest: constrain q_dot(0) = q_ddot(0) = 0.
        samples: times per period stacked in the regressor.
        refine: maximum Nelder-Mead evaluations after the search (0: none).

    Returns:
        (trajectory, condition number of its scaled regressor for the selected parameters).

    Raises:
        ParameterError: unknown parameters, or selected parameters that no trajectory can
            separate (named; use ``indices="identifiable"``).
        TrajectoryError: bad harmonics, frequency, margin or limits.

    """
    regressor, limits, rng = _search_setup(
        model,
        harmonics,
        base_frequency,
        candidates,
        seed,
        margin,
        velocity_limit,
        acceleration_limit,
        start_at_rest,
    )
    n, L, base_frequency = model.n, harmonics, float(base_frequency)
    if isinstance(refine, bool) or not isinstance(refine, int | np.integer) or refine < 0:
        raise TrajectoryError(f"refine must be a non-negative integer, got {refine!r}")
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise ParameterError(f"samples must be a positive integer, got {samples!r}")
    find = indices == "identifiable" if isinstance(indices, str) else False
    columns = np.arange(model.n_parameters) if find else _indices(model, indices)
    scale = parameter_scale(model)
    times = np.linspace(0.0, 1.0 / base_frequency, int(samples), endpoint=False)

    def scaled(trajectory: FourierTrajectory) -> FloatArray:
        q, q_dot, q_ddot = trajectory.sample(times, order=2)
        W = regressor(q, q_dot, q_ddot).reshape(-1, model.n_parameters)
        return W[:, columns] * scale[columns]

    def fast_condition(W: FloatArray) -> float:
        # From the Gram matrix, summed without BLAS: LAPACK's SVD of the tall W is slow when its
        # threads compete for the cores. Accurate to about eps cond^2 relative, ample to rank
        # candidates; the returned condition is recomputed from W's singular values.
        eigenvalues = np.linalg.eigvalsh(np.einsum("kp,kq->pq", W, W))
        if eigenvalues[0] <= 0.0:
            return math.inf
        return math.sqrt(eigenvalues[-1] / eigenvalues[0])

    best: FourierTrajectory | None = None
    best_condition = math.inf
    for k in range(candidates):
        a, b = rng.standard_normal((n, L)), rng.standard_normal((n, L))
        trajectory = _fitted(a, b, base_frequency, limits, start_at_rest)
        W = scaled(trajectory)
        if k == 0:
            kept = np.arange(columns.size)[_independent(W, _RTOL)]
            if find:
                columns = columns[kept]
                W = W[:, kept]
            else:
                _refuse_dependent(
                    model, columns, columns[kept], trajectory, 'use indices="identifiable"'
                )
        condition = fast_condition(W)
        if condition < best_condition:
            best, best_condition = trajectory, condition
    assert best is not None
    if refine > 0:
        start = best

        def objective(x: FloatArray) -> float:
            a, b = x[: n * L].reshape(n, L), x[n * L :].reshape(n, L)
            try:
                return fast_condition(scaled(_fitted(a, b, base_frequency, limits, start_at_rest)))
            except (TrajectoryError, np.linalg.LinAlgError):
                return math.inf

        x0 = np.concatenate([start.a.ravel(), start.b.ravel()])
        found = minimize(
            objective, x0, method="Nelder-Mead", options={"maxfev": refine, "xatol": 1e-6}
        )
        a, b = found.x[: n * L].reshape(n, L), found.x[n * L :].reshape(n, L)
        refined = _fitted(a, b, base_frequency, limits, start_at_rest)
        if found.fun < best_condition:
            best = refined
    return best, float(np.linalg.cond(scaled(best)))
