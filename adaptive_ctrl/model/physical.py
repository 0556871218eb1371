r"""Physically consistent parameter estimates: projection and the natural (geometric) law.

The gradient law theta_hat_dot = -Gamma g, g = Y^T s, does not keep the estimates physical: a
mass may turn negative, an inertia may lose positive definiteness. This module keeps the adapted
subset theta_a of :class:`~adaptive_ctrl.model.NonMinimalModel`'s parameters (per body
[m, Ixx, Ixy, Ixz, Iyy, Iyz, Izz], the inertia about the body's fixed CoM, then one armature per
joint) inside the physically consistent set.

With the CoM fixed, a body is physically consistent iff m > 0 and

.. math::

    \Sigma = \tfrac12 \operatorname{tr}(I)\, 1 - I \succ 0,

the second moment of the mass distribution about the CoM (equivalently I > 0 with the strict
triangle inequality on its principal moments); the inverse map is I = tr(Sigma) 1 - Sigma. The
pseudo-inertia J = [[Sigma + m c c^T, m c], [m c^T, m]] has det J = m det Sigma, so the log-det
barrier is -log det J = -log m - log det Sigma (Wensing, Kim & Slotine, "Linear matrix inequalities
for physically consistent inertial parameter identification", IEEE RA-L 2017; Lee, Kwon & Park,
"Natural adaptive control for robot manipulators", 2018). Armature must be >= 0.

Three tools, all on a :class:`PhysicalSet` built for the adapted subset:

* :meth:`PhysicalSet.project`, the digital step's projection onto the set (with floors, optional
  box bounds and an optional known total mass);
* :meth:`PhysicalSet.project_rate`, the smooth continuous-time parameter projection (Pomet &
  Praly, "Adaptive nonlinear regulation: estimation from the Lyapunov equation", IEEE TAC 1992;
  Krstic, Kanellakopoulos & Kokotovic, "Nonlinear and Adaptive Control Design", Wiley 1995,
  Appendix E; Lavretsky & Wise, "Robust and Adaptive Control", Springer 2013, the "Proj" operator);
* :func:`natural_rate` and :func:`natural_step`, the natural adaptation law whose metric is the
  Hessian of the log-det barrier (Lee, Kwon & Park 2018; Lee, Wensing & Park, "Geometric robot
  dynamic identification: a convex programming approach", IEEE T-RO 2019), and its exact geodesic
  step, physical for any step length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..exceptions import GainError, ParameterError, ShapeError
from .inertia import describe_miss, nearest_physical, tolerance_for
from .nonminimal import NonMinimalModel

__all__ = ["PhysicalSet", "natural_rate", "natural_step"]

#: Relative slack of the tests of membership (``contains``, the fast path of ``project``).
_MOMENT_TOL = 1e-9
_BOUND_TOL = 1e-12
_BLOCK_ROWS = 4096  # rows of a history checked at once by first_outside
#: How far the natural step may grow a mass, an armature or Sigma's largest eigenvalue, as a
#: multiple of the nominal value (a numerical safeguard: it never acts for ordinary steps).
_GROWTH_CAP = 1e3
_EPS = float(np.finfo(float).eps)

# Row-major (3 x 3) entry -> index into [Ixx, Ixy, Ixz, Iyy, Iyz, Izz].
_SYM = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])
# Index into the row-major 3 x 3 matrix of each of the six entries.
_FLAT = np.array([0, 1, 2, 4, 5, 8])
_DIAG = np.array([0, 3, 5])


def _symmetric_of(entries: np.ndarray) -> np.ndarray:
    """The 3 x 3 matrix I of inertia entries [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]."""
    return np.asarray(entries, dtype=float)[_SYM].reshape(3, 3)


def _sigma_of(entries: np.ndarray) -> np.ndarray:
    """Sigma = 1/2 tr(I) 1 - I, shape (..., 3, 3), of inertia entries (..., 6)."""
    inertia = entries[..., _SYM].reshape(*entries.shape[:-1], 3, 3)
    half_trace = 0.5 * (entries[..., 0] + entries[..., 3] + entries[..., 5])
    return half_trace[..., None, None] * np.eye(3) - inertia


def _entries_of(sigma: np.ndarray) -> np.ndarray:
    """The inertia entries (..., 6) of I = tr(Sigma) 1 - Sigma, for Sigma (..., 3, 3)."""
    sym = 0.5 * (sigma + np.swapaxes(sigma, -1, -2))
    trace = np.trace(sym, axis1=-2, axis2=-1)
    inertia = trace[..., None, None] * np.eye(3) - sym
    return inertia.reshape(*sigma.shape[:-2], 9)[..., _FLAT]


def _symmetric_gradient(g: np.ndarray) -> np.ndarray:
    """G_I (..., 3, 3) with <G_I, dI>_F = g . d(entries): the off-diagonal entries halved."""
    G = g[..., _SYM].reshape(*g.shape[:-1], 3, 3).copy()
    off = ~np.eye(3, dtype=bool)
    G[..., off] *= 0.5
    return G


def _inside_kernel(
    x: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    where: np.ndarray,
    template: np.ndarray,
    mu: np.ndarray,
    mass_pos: np.ndarray,
    total: float,
    total_tol: float,
) -> bool:  # pragma: no cover - compiled; its numpy twin is contains()
    """The fast path's membership test: bounds, Sylvester on Sigma - mu 1, the total mass.

    ``where[r, j]`` is the position in x of body r's inertia entry j, or -1 for the nominal
    ``template[r, j]``; ``total`` is NaN when there is no total mass.
    """
    for i in range(x.shape[0]):
        if not (x[i] >= lo[i] and x[i] <= hi[i] and np.isfinite(x[i])):
            return False
    e = np.empty(6)
    for r in range(where.shape[0]):
        for j in range(6):
            p = where[r, j]
            e[j] = x[p] if p >= 0 else template[r, j]
        half = 0.5 * (e[0] + e[3] + e[5])
        a = half - e[0] - mu[r]
        b = half - e[3] - mu[r]
        c = half - e[5] - mu[r]
        d, f, h = -e[1], -e[2], -e[4]  # Sigma_xy, Sigma_xz, Sigma_yz
        if not a > 0:
            return False
        if not a * b - d * d > 0:
            return False
        if not a * (b * c - h * h) - d * (d * c - h * f) + f * (d * h - b * f) > 0:
            return False
    if total == total:
        acc = 0.0
        for i in range(mass_pos.shape[0]):
            acc += x[mass_pos[i]]
        if not abs(acc - total) <= total_tol:
            return False
    return True


try:  # the fast path compiled when numba is there; the same loops in Python otherwise
    from .._numba import jit
except ImportError:  # pragma: no cover - exercised by the no-numba test in a subprocess
    pass
else:
    _inside_kernel = jit(_inside_kernel)


def _as_gamma(gamma: Any, size: int) -> np.ndarray:
    """An adaptation gain as a (size, size) SPD matrix, or a (size,) positive diagonal."""
    G = np.asarray(gamma, dtype=float)
    if G.ndim == 0:
        G = np.full(size, float(G))
    if G.shape == (size,):
        if not np.all(np.isfinite(G)) or np.any(G <= 0):
            raise GainError(f"Gamma must be positive; got the diagonal {G}.")
        return G
    if G.shape != (size, size):
        raise ShapeError(
            f"Gamma has shape {G.shape}; use a scalar, ({size},) or ({size}, {size}) for the "
            f"{size} adapted parameters."
        )
    if not np.all(np.isfinite(G)) or not np.allclose(G, G.T, rtol=1e-10, atol=0.0):
        raise GainError("Gamma must be a finite symmetric positive-definite matrix.")
    return G


def _apply(gamma: np.ndarray, x: np.ndarray) -> np.ndarray:
    return gamma * x if gamma.ndim == 1 else gamma @ x


def _positive_scalar(value: Any, what: str, error: type[Exception]) -> float:
    number = float(value)
    if not math.isfinite(number) or number <= 0:
        raise error(f"{what} must be a finite positive number; got {value!r}.")
    return number


class PhysicalSet:
    r"""The physically consistent set of an adapted parameter subset, with optional bounds.

    The set C holds the adapted parameters theta_a (ordered as ``adapted_index``) such that

    * every adapted mass m_b >= max(min_mass_b, lower) and <= upper;
    * every body with an adapted inertia entry has Sigma_b = 1/2 tr(I_b) 1 - I_b with eigenvalues
      >= min_moment_b, Sigma_b built from the adapted entries and the nominal others (when only
      masses are adapted, a body's inertia is fixed and only its mass floor applies);
    * every adapted armature >= max(min_armature, lower) and <= upper;
    * every adapted inertia entry within its box bounds, if given;
    * the adapted masses sum to ``total_mass``, if given.

    Args:
        model: the non-minimal model that defines the parameter layout.
        adapted_index: indices into the model's theta of the adapted parameters (as
            :meth:`~adaptive_ctrl.model.NonMinimalModel.select` returns them).
        min_mass: the floor of every adapted mass [kg]: a scalar, an array with one value per body
            of the model, or ``None`` for 1e-3 of the body's nominal mass (at least 1e-6 of the
            largest nominal mass).
        min_moment: the floor of the eigenvalues of Sigma [kg m^2]: a scalar, one value per body,
            or ``None`` for 1e-3 of the body's nominal smallest Sigma eigenvalue (at least 1e-12 of
            the largest one).
        min_armature: the floor of every adapted armature [kg m^2]: a scalar, one value per
            joint, or ``None`` for 1e-3 of the nominal armature (at least 1e-12 of the largest).
        lower: lower bounds of the adapted parameters, shape (len(adapted_index),); -inf for none.
        upper: upper bounds, likewise; +inf for none. Bounds on an inertia entry must contain
            the entry's nominal value.
        total_mass: the known sum of the adapted masses [kg] (an equality constraint).
        layer: the width of :meth:`project_rate`'s boundary layer, as a fraction of the nominal
            value: of a body's mass for its mass bounds, of the nominal armature for armature
            bounds, of a body's nominal half trace of I for bounds on its inertia entries, of the
            nominal smallest eigenvalue of Sigma for the moment floor; never more than a quarter
            of a box's width.

    Raises:
        ParameterError: bad indices, a non-positive or non-finite floor, lower >= upper, an
            inertia box that excludes the nominal value, a moment floor at or above the nominal
            smallest eigenvalue of Sigma, or a total mass that is not positive or that the mass
            bounds cannot meet.
        GainError: ``layer`` is not in (0, 1).
        ShapeError: ``lower`` or ``upper`` do not have the adapted size.
    """

    def __init__(
        self,
        model: NonMinimalModel,
        adapted_index: Sequence[int] | np.ndarray,
        *,
        min_mass: float | np.ndarray | None = None,
        min_moment: float | np.ndarray | None = None,
        min_armature: float | np.ndarray | None = None,
        lower: Sequence[float] | np.ndarray | None = None,
        upper: Sequence[float] | np.ndarray | None = None,
        total_mass: float | None = None,
        layer: float = 1e-3,
    ) -> None:
        self.model = model
        index = np.asarray(adapted_index)
        if index.ndim != 1 or (index.size and not np.issubdtype(index.dtype, np.integer)):
            raise ParameterError(
                "adapted_index must be a 1-D array of integer indices into theta, as "
                "NonMinimalModel.select returns."
            )
        index = index.astype(int)
        n_par = model.n_parameters
        if np.any(index < 0) or np.any(index >= n_par) or np.unique(index).size != index.size:
            raise ParameterError(
                f"adapted_index must hold distinct indices in [0, {n_par}); got {index.tolist()}."
            )
        layer = float(layer)
        if not 0.0 < layer < 1.0:
            raise GainError(f"layer must be in (0, 1); got {layer}.")
        self.adapted_index = index
        self.size = k = index.size
        self.names = tuple(model.parameter_names[i] for i in index)
        nominal_full = model.true_parameters()
        self.nominal = nominal_full[index]
        n_bodies = model.n
        n_body_par = 7 * n_bodies

        self.lower = self._bounds(lower, -np.inf, "lower")
        self.upper = self._bounds(upper, np.inf, "upper")
        if np.any(np.isnan(self.lower)) or np.any(np.isnan(self.upper)):
            raise ParameterError("lower and upper must not hold NaN; use -inf / inf for no bound.")
        bad = np.flatnonzero(self.lower >= self.upper)
        if bad.size:
            raise ParameterError(
                "lower must be below upper for every adapted parameter; not so for "
                f"{[self.names[i] for i in bad]}."
            )

        body_of = np.where(index < n_body_par, index // 7, -1)
        field = np.where(index < n_body_par, index % 7, -1)
        # -- masses
        self._mass_pos = np.flatnonzero(field == 0)
        self._mass_body = body_of[self._mass_pos]
        nominal_mass = nominal_full[0:n_body_par:7]
        floors = self._floors(min_mass, nominal_mass, 1e-6, n_bodies, "min_mass")
        self.min_mass = floors[self._mass_body]
        self._mass_lo = np.maximum(self.min_mass, self.lower[self._mass_pos])
        self._mass_hi = self.upper[self._mass_pos].copy()
        bad = np.flatnonzero(self._mass_lo >= self._mass_hi)
        if bad.size:
            raise ParameterError(
                "the upper bound of a mass must exceed its floor max(min_mass, lower); not so "
                f"for {[self.names[self._mass_pos[i]] for i in bad]}."
            )
        # -- armature
        self._arm_pos = np.flatnonzero(index >= n_body_par)
        joint = index[self._arm_pos] - n_body_par
        nominal_arm = nominal_full[n_body_par:]
        floors = self._floors(min_armature, nominal_arm, 1e-12, model.n_rotors, "min_armature")
        self.min_armature = floors[joint] if joint.size else np.zeros(0)
        self._arm_lo = np.maximum(self.min_armature, self.lower[self._arm_pos])
        self._arm_hi = self.upper[self._arm_pos].copy()
        bad = np.flatnonzero(self._arm_lo >= self._arm_hi)
        if bad.size:
            raise ParameterError(
                "the upper bound of an armature must exceed its floor max(min_armature, lower); "
                f"not so for {[self.names[self._arm_pos[i]] for i in bad]}."
            )
        # -- inertia: bodies with at least one adapted entry
        inertia_pos = np.flatnonzero(field >= 1)
        bodies = np.unique(body_of[inertia_pos])
        self._in_body = bodies
        row_of = {int(b): r for r, b in enumerate(bodies)}
        self._in_pos = inertia_pos
        self._in_row = np.array([row_of[int(body_of[p])] for p in inertia_pos], dtype=int)
        self._in_col = field[inertia_pos] - 1
        template = np.array([nominal_full[7 * b + 1 : 7 * b + 7] for b in range(n_bodies)])
        self._template = template[bodies] if bodies.size else np.zeros((0, 6))
        adapted_mask = np.zeros((bodies.size, 6), dtype=bool)
        adapted_mask[self._in_row, self._in_col] = True
        self._adapted_mask = adapted_mask
        self._full = adapted_mask.all(axis=1)
        nominal_eigs = np.linalg.eigvalsh(_sigma_of(template)) if n_bodies else np.zeros((0, 3))
        floors = self._floors(min_moment, nominal_eigs[:, 0], 1e-12, n_bodies, "min_moment")
        self.min_moment = floors[bodies] if bodies.size else np.zeros(0)
        self._nominal_eig_max = nominal_eigs[bodies, 2] if bodies.size else np.zeros(0)
        too_high = np.flatnonzero(self.min_moment >= nominal_eigs[bodies, 0])
        if too_high.size:
            raise ParameterError(self._flat_bodies_message(model, bodies[too_high], nominal_eigs))
        in_lo, in_hi = self.lower[inertia_pos], self.upper[inertia_pos]
        in_nom = self.nominal[inertia_pos]
        outside = np.flatnonzero((in_nom < in_lo) | (in_nom > in_hi))
        if outside.size:
            raise ParameterError(
                "bounds on an inertia entry must contain its nominal value (the projection "
                f"retracts towards it); not so for {[self.names[inertia_pos[i]] for i in outside]}."
            )
        boxed = np.isfinite(in_lo) | np.isfinite(in_hi)
        self._boxed_rows = np.zeros(bodies.size, dtype=bool)
        self._boxed_rows[self._in_row[boxed]] = True
        # Bodies projected exactly by one eigen-clip; the others by alternation and retraction.
        self._simple = self._full & ~self._boxed_rows
        # -- total mass
        self.total_mass: float | None = None
        if total_mass is not None:
            total = float(total_mass)
            if not math.isfinite(total) or total <= 0:
                raise ParameterError(f"total_mass must be positive and finite; got {total_mass}.")
            if self._mass_pos.size == 0:
                raise ParameterError(
                    "total_mass constrains the adapted masses, but no mass is adapted; adapt "
                    "'masses' or 'all', or drop total_mass."
                )
            low, high = float(self._mass_lo.sum()), float(self._mass_hi.sum())
            if not low < total < high:
                raise ParameterError(
                    f"total_mass {total} kg is incompatible with the mass bounds: the adapted "
                    f"masses can sum only to values in ({low}, {high}) kg."
                )
            self.total_mass = total
        # -- boundary layer widths of project_rate
        half_trace = 0.5 * (template[:, 0] + template[:, 3] + template[:, 5])
        scale = np.empty(k)
        scale[self._mass_pos] = nominal_mass[self._mass_body]
        scale[self._arm_pos] = np.maximum(self.nominal[self._arm_pos], self.min_armature)
        scale[inertia_pos] = half_trace[body_of[inertia_pos]]
        width = self.upper - self.lower
        self._eps = np.minimum(layer * scale, 0.25 * width)
        self._eps_lo = self._eps.copy()
        self._eps_lo[self._mass_pos] = np.minimum(
            layer * scale[self._mass_pos], 0.25 * (self._mass_hi - self._mass_lo)
        )
        self._eps_lo[self._arm_pos] = np.minimum(
            layer * scale[self._arm_pos], 0.25 * (self._arm_hi - self._arm_lo)
        )
        self._eps_moment = layer * nominal_eigs[bodies, 0] if bodies.size else np.zeros(0)
        self._lo_all = self.lower.copy()
        self._lo_all[self._mass_pos] = self._mass_lo
        self._lo_all[self._arm_pos] = self._arm_lo
        self._lo_slack = self._lo_all - _BOUND_TOL * np.abs(self._lo_all)
        self._hi_slack = self.upper + _BOUND_TOL * np.abs(self.upper)
        self._has_box = bool(np.any(np.isfinite(self._lo_all)) or np.any(np.isfinite(self.upper)))
        self._anchor = self.nominal[inertia_pos]
        self._where = np.full((bodies.size, 6), -1, dtype=np.int64)
        self._where[self._in_row, self._in_col] = inertia_pos
        self._total_or_nan = math.nan if self.total_mass is None else self.total_mass
        # The inner edges of the boundary layers: inside them project_rate changes nothing.
        self._layer_lo = self._lo_all + self._eps_lo
        self._layer_hi = self.upper - self._eps
        self._layer_moment = self.min_moment + self._eps_moment
        self._mass_pos = self._mass_pos.astype(np.int64)

    # -- construction helpers -------------------------------------------------------------------
    def _flat_bodies_message(
        self, model: NonMinimalModel, bodies: np.ndarray, nominal_eigs: np.ndarray
    ) -> str:
        """Why the moment floor cannot be met: the URDF links, how flat they are, what to do."""
        rows = np.searchsorted(self._in_body, bodies)
        theta = model.true_parameters()
        lines, distances = [], []
        for body, row in zip(bodies, rows, strict=True):
            eigs = nominal_eigs[body]
            inertia = _symmetric_of(theta[7 * body + 1 : 7 * body + 7])
            shape = ""
            if eigs[0] <= 1e-9 * max(eigs[2], 1e-300):
                nearest = nearest_physical(inertia)
                distances.append(nearest[1] if nearest is not None else math.inf)
                shape = (
                    " is flat (I_a = I_b + I_c: on the edge of the triangle inequality)"
                    if eigs[0] >= -1e-9 * max(eigs[2], 1e-300)
                    else f" is outside the physical set ({describe_miss(inertia)})"
                )
            lines.append(
                f"link '{model.arm.body_names[body]}'{shape}: smallest second moment "
                f"{eigs[0]:.3g} kg m^2 ({eigs[0] / max(eigs[2], 1e-300):.2g} of its largest), "
                f"floor min_moment {self.min_moment[row]:.3g} kg m^2"
            )
        shown = "\n  ".join(lines)
        worst = max(distances, default=math.nan)
        if math.isfinite(worst):
            tol = tolerance_for(worst)
            advice = (
                f"load the arm with load_arm(..., repair_inertia={tol:g}) (or adaptive-ctrl "
                f"check-urdf --repair {tol:g} --out FIXED.urdf) to move these links just "
                f"inside (the nearest physical inertia is {100.0 * worst:.2g} % away), adapt only "
                "their masses (adapted='masses'), or give a smaller min_moment"
            )
        elif distances:
            advice = "give these links an inertia (the URDF's <inertial>), or adapt only masses"
        else:
            advice = "give a smaller min_moment (None: 1e-3 of each body's own)"
        return (
            "min_moment must be below the smallest second moment of mass about the CoM of each "
            "adapted body (the eigenvalues of Sigma = tr(I)/2 1 - I, (I_b + I_c - I_a) / 2 for "
            "principal moments I_a, I_b, I_c: how far the body is from breaking the triangle "
            f"inequality); not so for these links of robot '{model.arm.name}':\n  {shown}\n"
            f"To go on, {advice}."
        )

    @classmethod
    def relative(
        cls,
        model: NonMinimalModel,
        adapted_index: Sequence[int] | np.ndarray,
        fraction: float = 0.5,
        **options: Any,
    ) -> PhysicalSet:
        """The set with bounds (1 -+ fraction) x nominal on the adapted masses and armature.

        Only masses and armature get relative bounds: an inertia entry may be zero or of either
        sign, and Sigma's floor already keeps the inertia physical.

        Args:
            model: the non-minimal model.
            adapted_index: indices into theta of the adapted parameters.
            fraction: the relative half-width of the bounds, in (0, 1).
            **options: further keywords of :class:`PhysicalSet` (not ``lower`` nor ``upper``).

        Raises:
            ParameterError: ``fraction`` is not in (0, 1), or see :class:`PhysicalSet`.
        """
        fraction = float(fraction)
        if not 0.0 < fraction < 1.0:
            raise ParameterError(f"fraction must be in (0, 1); got {fraction}.")
        index = np.asarray(adapted_index, dtype=int)
        nominal = model.true_parameters()[index]
        names = [model.parameter_names[i] for i in index]
        relative = np.array([n.endswith((".mass", ".armature")) for n in names], dtype=bool)
        lower = np.where(relative, (1.0 - fraction) * nominal, -np.inf)
        upper = np.where(relative, (1.0 + fraction) * nominal, np.inf)
        return cls(model, index, lower=lower, upper=upper, **options)

    def _bounds(self, values: Any, default: float, what: str) -> np.ndarray:
        if values is None:
            return np.full(self.size, default)
        arr = np.asarray(values, dtype=float)
        if arr.shape != (self.size,):
            raise ShapeError(
                f"{what} has shape {arr.shape}; it needs one entry per adapted parameter, "
                f"({self.size},)."
            )
        return arr.copy()

    @staticmethod
    def _floors(value: Any, nominal: np.ndarray, floor: float, count: int, what: str) -> np.ndarray:
        if value is None:
            # 1e-3 of each nominal value, and at least ``floor`` relative to the largest nominal
            # value of its kind: a floor in units of the arm, so that an arm with every mass
            # scaled by a factor gets the same floors scaled by it.
            largest = float(np.abs(nominal).max()) if nominal.size else 0.0
            return np.maximum(1e-3 * np.abs(nominal), floor * max(largest, np.finfo(float).tiny))
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(count, float(arr))
        if arr.shape != (count,):
            raise ShapeError(f"{what} has shape {arr.shape}; use a scalar or ({count},).")
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ParameterError(f"{what} must be finite and positive; got {arr.tolist()}.")
        return arr

    # -- pieces of theta_a ----------------------------------------------------------------------
    def _check(self, theta_a: Any, what: str = "theta_a") -> np.ndarray:
        arr = np.asarray(theta_a, dtype=float)
        if arr.shape != (self.size,):
            raise ShapeError(
                f"{what} has shape {arr.shape}; this set has {self.size} adapted parameters."
            )
        return arr

    def _entries(self, theta_a: np.ndarray) -> np.ndarray:
        """The six inertia entries (adapted and nominal) of each body with adapted inertia."""
        entries = self._template.copy()
        entries[self._in_row, self._in_col] = theta_a[self._in_pos]
        return entries

    def sigma(self, theta_a: Any) -> np.ndarray:
        """Sigma of every body with an adapted inertia entry, shape (bodies, 3, 3)."""
        return _sigma_of(self._entries(self._check(theta_a)))

    # -- membership -----------------------------------------------------------------------------
    def violation(self, theta_a: Any) -> float:
        """The largest shortfall over the constraints, <= 0 inside the set.

        Each constraint's shortfall is in the parameter's own unit: bound - value for a lower
        bound (masses and armature with their floors), value - bound for an upper bound,
        min_moment - lambda_min(Sigma) per body, |sum of masses - total_mass|.
        """
        x = self._check(theta_a)
        parts = [np.array([-np.inf])]
        if self._has_box:
            parts.append(self._lo_all - x)
            parts.append(x - self.upper)
        if self._in_body.size:
            eigs = np.linalg.eigvalsh(_sigma_of(self._entries(x)))
            parts.append(self.min_moment - eigs[:, 0])
        if self.total_mass is not None:
            parts.append(np.array([abs(float(x[self._mass_pos].sum()) - self.total_mass)]))
        return float(np.max(np.concatenate(parts)))

    def contains(self, theta_a: Any) -> bool:
        """Whether theta_a is in the set, up to rounding.

        The slack: 1e-12 relative on bounds and on the total mass, 1e-9 relative on Sigma's floor.
        """
        x = self._check(theta_a)
        if not np.all(np.isfinite(x)):
            return False
        if not self._box_ok(x):
            return False
        if self._in_body.size:
            eigs = np.linalg.eigvalsh(_sigma_of(self._entries(x)))
            if np.any(eigs[:, 0] < self.min_moment * (1.0 - _MOMENT_TOL)):
                return False
        return self._total_ok(x)

    def first_outside(self, thetas: Any) -> int | None:
        """The index of the first row of ``thetas`` (N, size) outside the set, or ``None``.

        The batched :meth:`contains`, with the same slack, for a logged history of estimates.

        Raises:
            ShapeError: ``thetas`` is not (N, size).
        """
        X = np.asarray(thetas, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.size:
            raise ShapeError(
                f"thetas has shape {X.shape}; it needs one row of {self.size} adapted "
                f"parameters per sample, (N, {self.size})."
            )
        # In blocks, so that a long log does not need the (N, bodies, 3, 3) Sigma all at once.
        for start in range(0, len(X), _BLOCK_ROWS):
            hits = np.flatnonzero(self._outside_rows(X[start : start + _BLOCK_ROWS]))
            if hits.size:
                return start + int(hits[0])
        return None

    def _outside_rows(self, X: np.ndarray) -> np.ndarray:
        """Which rows of X (N, size) lie outside the set (a boolean (N,))."""
        with np.errstate(invalid="ignore"):
            outside = ~np.all(np.isfinite(X), axis=1)
            if self._has_box:
                outside |= ~np.all((X >= self._lo_slack) & (X <= self._hi_slack), axis=1)
            if self._in_body.size:
                entries = np.broadcast_to(self._template, (len(X), *self._template.shape)).copy()
                entries[:, self._in_row, self._in_col] = np.nan_to_num(X[:, self._in_pos])
                eigs = np.linalg.eigvalsh(_sigma_of(entries))
                floor = self.min_moment * (1.0 - _MOMENT_TOL)
                outside |= np.any(eigs[..., 0] < floor, axis=1)
            if self.total_mass is not None:
                total = X[:, self._mass_pos].sum(axis=1)
                outside |= np.abs(total - self.total_mass) > _BOUND_TOL * self.total_mass
        return outside

    def _box_ok(self, x: np.ndarray) -> bool:
        if not self._has_box:
            return True
        return bool(np.all(x >= self._lo_slack) and np.all(x <= self._hi_slack))

    def _total_ok(self, x: np.ndarray) -> bool:
        if self.total_mass is None:
            return True
        return abs(float(x[self._mass_pos].sum()) - self.total_mass) <= _BOUND_TOL * self.total_mass

    # -- the digital projection -----------------------------------------------------------------
    def project(self, theta_a: Any) -> tuple[np.ndarray, float]:
        """The projection of theta_a onto the set, and the Euclidean distance it moved.

        * Masses: clipped to [max(min_mass, lower), upper]; with a total mass, the exact
          Euclidean projection onto that box intersected with the hyperplane sum m = total_mass
          (m = clip(x - nu, lo, hi), nu solved exactly from the piecewise-linear sum).
        * Armature and other boxed entries: clipped.
        * Inertia of a body with all six entries adapted and no box on them: Sigma's eigenvalues
          clipped to >= min_moment (one batched ``eigh``), I = tr(Sigma) 1 - Sigma rebuilt: the
          nearest consistent inertia in the Frobenius norm of Sigma.
        * Inertia of a body with only some entries adapted, or with box bounds on them:
          alternating eigen-clips and box clips (the non-adapted entries reset to nominal), then
          a retraction along the segment towards the nominal inertia, which is feasible, to the
          last feasible point (exact, by a generalized eigenvalue): always feasible, close to but
          not exactly the Euclidean projection.

        The output always satisfies the floors (eigenvalues of Sigma >= min_moment, with a
        relative margin of about 1e-10 over rounding). Points of the set (:meth:`contains`) are
        returned unchanged with distance 0 -- the common case, after one cheap test -- so the
        projection is idempotent.

        Args:
            theta_a: the adapted parameters, shape (size,).

        Returns:
            The projected parameters (a new array, or ``theta_a`` itself when it was inside) and
            the Euclidean norm of the change in the plain parameter coordinates [mixed units].
        """
        x = self._check(theta_a)
        if self._fast_inside(x):
            return x, 0.0
        if not np.all(np.isfinite(x)):
            raise ParameterError("cannot project theta_a with non-finite entries.")
        y = x.copy()
        if self._has_box:
            np.clip(y, self._lo_all, self.upper, out=y)
        if self.total_mass is not None:
            y[self._mass_pos] = self._project_masses(x[self._mass_pos])
        if self._in_body.size:
            y[self._in_pos] = self._project_inertia(y)
        return y, float(np.linalg.norm(y - x))

    def _fast_inside(self, x: np.ndarray) -> bool:
        return bool(
            _inside_kernel(
                x,
                self._lo_slack,
                self._hi_slack,
                self._where,
                self._template,
                self.min_moment,
                self._mass_pos,
                self._total_or_nan,
                _BOUND_TOL * (self.total_mass or 0.0),
            )
        )

    def _project_masses(self, x: np.ndarray) -> np.ndarray:
        """The Euclidean projection onto {lo <= m <= hi, sum m = total}, exactly."""
        lo, hi, total = self._mass_lo, self._mass_hi, float(self.total_mass or 0.0)
        breaks = np.concatenate((x - hi, x - lo))
        breaks = np.unique(breaks[np.isfinite(breaks)])
        sums = np.clip(x[None, :] - breaks[:, None], lo, hi).sum(axis=1)  # non-increasing
        # The interval of nu holding the solution, and a point inside it.
        j = int(np.searchsorted(-sums, -total, side="left"))
        if j == 0:
            probe = breaks[0] - 1.0
        elif j == breaks.size:
            probe = breaks[-1] + 1.0
        else:
            probe = 0.5 * (breaks[j - 1] + breaks[j])
        shifted = x - probe
        at_lo, at_hi = shifted <= lo, shifted >= hi
        free = ~(at_lo | at_hi)
        if free.any():
            rest = total - lo[at_lo].sum() - hi[at_hi].sum()
            nu = (x[free].sum() - rest) / np.count_nonzero(free)
        else:
            nu = probe
        m = np.clip(x - nu, lo, hi)
        for _ in range(3):  # spread the rounding residual over the masses with room
            residual = total - float(m.sum())
            room = (m > lo) & (m < hi) if residual else np.zeros_like(free)
            if not room.any():
                break
            m[room] += residual / np.count_nonzero(room)
            np.clip(m, lo, hi, out=m)
        return m

    def _project_inertia(self, y: np.ndarray) -> np.ndarray:
        """The adapted inertia entries of the projection (y has its boxes already clipped)."""
        entries = self._entries(y)
        sigma = _sigma_of(entries)
        w, Q = np.linalg.eigh(sigma)
        mu = self.min_moment
        inside = w[:, 0] >= mu * (1.0 - _MOMENT_TOL)
        target = mu * (1.0 + 1e-10) + 64.0 * _EPS * np.abs(w).sum(axis=1)
        fix = ~inside
        if fix.any():
            clipped = np.maximum(w[fix], target[fix, None])
            new = _entries_of((Q[fix] * clipped[:, None, :]) @ np.swapaxes(Q[fix], 1, 2))
            rows = np.flatnonzero(fix)
            hard = ~self._simple[rows]
            if hard.any():
                new[hard] = self._alternate(rows[hard], new[hard], target[rows[hard]])
            entries = entries.copy()
            entries[rows] = new
        return entries[self._in_row, self._in_col]

    def _alternate(self, rows: np.ndarray, entries: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Feasible entries for bodies with partial adaptation or boxes on the inertia."""
        mask = self._adapted_mask[rows]
        template = self._template[rows]
        lo = np.full((rows.size, 6), -np.inf)
        hi = np.full((rows.size, 6), np.inf)
        sel = np.isin(self._in_row, rows)
        local = np.searchsorted(rows, self._in_row[sel])
        lo[local, self._in_col[sel]] = self.lower[self._in_pos[sel]]
        hi[local, self._in_col[sel]] = self.upper[self._in_pos[sel]]
        anchor = template.copy()
        anchor[local, self._in_col[sel]] = self._anchor[sel]

        def restrict(e: np.ndarray) -> np.ndarray:
            return np.where(mask, np.clip(e, lo, hi), template)

        e = restrict(entries)
        for _ in range(30):
            w, Q = np.linalg.eigh(_sigma_of(e))
            if np.all(w[:, 0] >= target):
                break
            w = np.maximum(w, target[:, None])
            e = restrict(_entries_of((Q * w[:, None, :]) @ np.swapaxes(Q, 1, 2)))
        # Retraction towards the anchor: the largest t in [0, 1] with
        # Sigma(anchor) + t (Sigma(e) - Sigma(anchor)) >= target (the target kept below the
        # anchor's smallest eigenvalue, which exceeds min_moment).
        anchor_low = np.linalg.eigvalsh(_sigma_of(anchor))[:, 0]
        mu = self.min_moment[rows]
        target = np.minimum(target, mu + 0.5 * (anchor_low - mu))
        P = _sigma_of(anchor) - target[:, None, None] * np.eye(3)
        D = _sigma_of(e) - _sigma_of(anchor)
        L = np.linalg.cholesky(P)
        X = np.linalg.solve(L, np.swapaxes(np.linalg.solve(L, D), 1, 2))
        lowest = np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2)))[:, 0]
        t = np.where(lowest < -1.0, -1.0 / np.minimum(lowest, -1.0), 1.0)
        return anchor + t[:, None] * (e - anchor)

    # -- the continuous-time projection ---------------------------------------------------------
    def project_rate(self, theta_a: Any, rate: Any, Gamma: Any) -> np.ndarray:
        r"""The smooth parameter projection Proj(theta, rate) of an adaptation rate.

        ``rate`` is the unprojected update -Gamma g. Each convex constraint f_i(theta) <= 0 has a
        boundary layer 0 < f_i <= eps_i, placed inside the set: the mass and armature floors and
        the box bounds (f linear), and per body f = min_moment + eps - lambda_min(Sigma), whose
        gradient in the adapted inertia entries is -d lambda_min = -(1/2 tr(dI) - v^T dI v), v
        the eigenvector of Sigma's smallest eigenvalue (a subgradient when it is repeated). Inside
        the layer, an outward rate (grad f_i^T rate > 0) loses the fraction
        c_i = min(1, f_i / eps_i) of its outward component in the metric Gamma^{-1}:

        .. math::

            \mathrm{rate} \leftarrow \mathrm{rate} - c_i \frac{\Gamma \nabla f_i \nabla f_i^T
            \mathrm{rate}}{\nabla f_i^T \Gamma \nabla f_i},

        constraint after constraint (further passes repeat the ones with c_i = 1 until none has
        an outward component), and with a total mass the rate is then projected onto
        sum(m_dot) = 0. So theta stays in the set (the set itself is the layers' outer edge).

        The property that keeps the Lyapunov argument: for theta* inside every layer's inner edge
        (f_i(theta*) <= 0; the true parameters, when they are physical with a margin) and with
        theta_tilde = theta - theta* and V = 1/2 theta_tilde^T Gamma^{-1} theta_tilde,

        .. math::

            \tilde\theta^T \Gamma^{-1} (\mathrm{Proj}(\theta, \mathrm{rate}) - \mathrm{rate})
            \le 0,

        i.e. V_dot with projection <= V_dot without. Proof: each term is
        -c_i (theta_tilde^T grad f_i)(grad f_i^T rate) / (grad f_i^T Gamma grad f_i), with
        grad f_i^T rate > 0 when it acts, and by convexity
        grad f_i^T theta_tilde >= f_i(theta) - f_i(theta*) > 0. The total-mass term is zero
        when theta and theta* have the same total mass.

        Args:
            theta_a: the adapted parameters, shape (size,).
            rate: the unprojected rate -Gamma g, shape (size,).
            Gamma: the adaptation gain: a positive scalar, a positive diagonal (size,) or an SPD
                matrix (size, size).

        Returns:
            The projected rate, shape (size,).
        """
        x = self._check(theta_a)
        r = self._check(rate, "rate").copy()
        gamma = _as_gamma(Gamma, self.size)
        if self.total_mass is None and self._beyond_layers(x):
            return r  # the common case: no constraint is active
        constraints = self._active(x)
        if constraints:
            for sweep in range(50):
                acted = False
                for grad, c in constraints:
                    if sweep and c < 1.0:
                        continue
                    outward = float(grad @ r)
                    if outward <= 1e-14 * float(np.abs(grad) @ np.abs(r)):
                        continue
                    gg = _apply(gamma, grad)
                    r -= (c * outward / float(grad @ gg)) * gg
                    acted = True
                if self.total_mass is not None:
                    r = self._tangent(r, gamma)
                if not acted:
                    break
        elif self.total_mass is not None:
            r = self._tangent(r, gamma)
        return r

    def _beyond_layers(self, x: np.ndarray) -> bool:
        """Whether x lies inside every boundary layer's inner edge (:meth:`_active` is empty)."""
        return bool(
            _inside_kernel(
                x,
                self._layer_lo,
                self._layer_hi,
                self._where,
                self._template,
                self._layer_moment,
                self._mass_pos,
                math.nan,
                0.0,
            )
        )

    def _tangent(self, r: np.ndarray, gamma: np.ndarray) -> np.ndarray:
        a = np.zeros(self.size)
        a[self._mass_pos] = 1.0
        ga = _apply(gamma, a)
        return r - (float(a @ r) / float(a @ ga)) * ga

    def _active(self, x: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """The constraints whose boundary layer holds x: (gradient, c = min(1, f / eps))."""
        out: list[tuple[np.ndarray, float]] = []
        k = self.size
        if self._has_box:
            f_lo = (self._lo_all + self._eps_lo) - x
            f_hi = x - (self.upper - self._eps)
            for j in np.flatnonzero(f_lo > 0):
                grad = np.zeros(k)
                grad[j] = -1.0
                out.append((grad, min(1.0, float(f_lo[j] / self._eps_lo[j]))))
            for j in np.flatnonzero(f_hi > 0):
                grad = np.zeros(k)
                grad[j] = 1.0
                out.append((grad, min(1.0, float(f_hi[j] / self._eps[j]))))
        if self._in_body.size:
            w, Q = np.linalg.eigh(_sigma_of(self._entries(x)))
            f = self.min_moment + self._eps_moment - w[:, 0]
            for row in np.flatnonzero(f > 0):
                v = Q[row, :, 0]
                # d lambda_min / d entries: 1/2 - v_r^2 on the diagonal, -2 v_r v_c off it.
                dlam = -2.0 * np.outer(v, v).reshape(9)[_FLAT]
                dlam[_DIAG] = 0.5 - v**2
                grad = np.zeros(k)
                sel = self._in_row == row
                grad[self._in_pos[sel]] = -dlam[self._in_col[sel]]
                if np.any(grad):
                    out.append((grad, min(1.0, float(f[row] / self._eps_moment[row]))))
        return out

    # -- the natural law ------------------------------------------------------------------------
    def _natural_check(self, gain: Any, g: Any) -> tuple[float, np.ndarray]:
        gain_value = _positive_scalar(gain, "gain", GainError)
        if not np.all(self._full):
            partial = [self.model.arm.body_names[b] for b in self._in_body[~self._full]]
            raise ParameterError(
                "the natural law needs all six inertia entries of a body adapted, or none; the "
                f"bodies {partial} have only some. Adapt 'all', 'masses' or 'inertias', or use "
                "project / project_rate."
            )
        return gain_value, self._check(g, "g")

    def natural_rate(self, theta_a: Any, g: Any, gain: Any) -> np.ndarray:
        """The natural adaptation rate -gain H(theta)^{-1} g; see :func:`natural_rate`."""
        gain_value, grad = self._natural_check(gain, g)
        x = self._check(theta_a)
        rate = np.empty(self.size)
        m = x[self._mass_pos]
        rate[self._mass_pos] = -gain_value * m * m * grad[self._mass_pos]
        a = x[self._arm_pos]
        rate[self._arm_pos] = -gain_value * a * a * grad[self._arm_pos]
        if self._in_body.size:
            S = _sigma_of(self._entries(x))
            G = self._gradient_sigma(grad)
            S_dot = -gain_value * (S @ G @ S)
            rate[self._in_pos] = _entries_of(S_dot)[self._in_row, self._in_col]
        return rate

    def _gradient_sigma(self, grad: np.ndarray) -> np.ndarray:
        """G_Sigma = tr(G_I) 1 - G_I per body, with <G_Sigma, dSigma> = g . d(entries)."""
        g6 = np.zeros((self._in_body.size, 6))
        g6[self._in_row, self._in_col] = grad[self._in_pos]
        G_I = _symmetric_gradient(g6)
        return np.trace(G_I, axis1=1, axis2=2)[:, None, None] * np.eye(3) - G_I

    def natural_step(self, theta_a: Any, g: Any, gain: Any, dt: Any) -> np.ndarray:
        """The geodesic step of the natural law over dt; see :func:`natural_step`."""
        gain_value, grad = self._natural_check(gain, g)
        step = float(dt)
        if not math.isfinite(step) or step < 0:
            raise GainError(f"dt must be finite and >= 0; got {dt!r}.")
        x = self._check(theta_a)
        out = x.copy()
        for pos, floor, nominal in (
            (self._mass_pos, self.min_mass, self.nominal[self._mass_pos]),
            (self._arm_pos, self.min_armature, self.nominal[self._arm_pos]),
        ):
            v = x[pos]
            if np.any(~(v > 0)):
                raise ParameterError(
                    "natural_step needs positive masses and armature in theta_a; project it first."
                )
            exponent = -gain_value * step * v * grad[pos]
            cap = _GROWTH_CAP * np.maximum(nominal, floor)
            low = np.minimum(0.0, np.log(floor / v))
            high = np.maximum(0.0, np.log(cap / v))
            # np.maximum: the rounding of the saturated exponential stays on the floor
            out[pos] = np.maximum(v * np.exp(np.clip(exponent, low, high)), np.minimum(v, floor))
        if self._in_body.size:
            S = _sigma_of(self._entries(x))
            w, Q = np.linalg.eigh(S)
            if np.any(~(w[:, 0] > 0)):
                raise ParameterError(
                    "natural_step needs Sigma = 1/2 tr(I) 1 - I positive definite for every "
                    "adapted body; project theta_a first."
                )
            root = (Q * np.sqrt(w)[:, None, :]) @ np.swapaxes(Q, 1, 2)
            X = -gain_value * step * (root @ self._gradient_sigma(grad) @ root)
            xw, U = np.linalg.eigh(0.5 * (X + np.swapaxes(X, 1, 2)))
            cap = _GROWTH_CAP * self._nominal_eig_max
            # The floor with a margin over the rounding of Sigma -> I -> Sigma at the cap.
            floor = self.min_moment * (1.0 + 1e-10) + 64.0 * _EPS * 3.0 * np.maximum(cap, w[:, 2])
            low = np.minimum(0.0, np.log(floor / w[:, 0]))
            high = np.maximum(0.0, np.log(cap / w[:, 2]))
            xw = np.clip(xw, low[:, None], high[:, None])
            E = (U * np.exp(xw)[:, None, :]) @ np.swapaxes(U, 1, 2)
            S_next = root @ E @ root
            # Extreme steps (huge g dt) lose accuracy in the eigenvectors of X: clip at the floor.
            w_next, Q_next = np.linalg.eigh(0.5 * (S_next + np.swapaxes(S_next, 1, 2)))
            low_rows = w_next[:, 0] < floor
            if low_rows.any():
                w_clip = np.maximum(w_next[low_rows], floor[low_rows, None])
                Q_low = Q_next[low_rows]
                S_next[low_rows] = (Q_low * w_clip[:, None, :]) @ np.swapaxes(Q_low, 1, 2)
            out[self._in_pos] = _entries_of(S_next)[self._in_row, self._in_col]
        return out


def natural_rate(phys: PhysicalSet, theta_a: Any, g: Any, gain: float) -> np.ndarray:
    r"""The natural adaptation rate theta_dot = -gain H(theta)^{-1} g.

    H is the Hessian of the log-det barrier psi(theta) = -log m - log det Sigma per body (and
    -log a per armature entry) -- the metric of Lee, Kwon & Park (2018). Box bounds and the total
    mass of ``phys`` are not part of this metric (use :meth:`PhysicalSet.project` for them). In
    closed form, per body:

    * m_dot = -gain m^2 g_m, a_dot = -gain a^2 g_a;
    * with G_I the symmetric matrix of g's inertia entries (off-diagonal entries halved, so that
      <G_I, dI> = g . dtheta) and G_Sigma = tr(G_I) 1 - G_I: Sigma_dot = -gain Sigma G_Sigma
      Sigma, and I_dot = tr(Sigma_dot) 1 - Sigma_dot.

    When only masses are adapted, only the masses move. A body must have all six inertia entries
    adapted or none.

    Args:
        phys: the set that defines the adapted layout.
        theta_a: the adapted parameters (physically consistent for the metric to mean anything).
        g: the gradient Y^T s in the adapted coordinates, shape (size,).
        gain: a positive scalar gain.

    Returns:
        theta_dot, shape (size,).

    Raises:
        GainError: the gain is not positive.
        ParameterError: a body has only some of its inertia entries adapted.
    """
    return phys.natural_rate(theta_a, g, gain)


def natural_step(phys: PhysicalSet, theta_a: Any, g: Any, gain: float, dt: float) -> np.ndarray:
    r"""The exact geodesic step of the natural law over dt, physical for any dt.

    With g held over the step (Lee, Wensing & Park 2019):

    * m_next = m exp(-gain dt m g_m), a_next = a exp(-gain dt a g_a);
    * Sigma_next = S^{1/2} expm(-gain dt S^{1/2} G_Sigma S^{1/2}) S^{1/2} (S = Sigma, the
      symmetric square root and exponential by ``eigh``, batched over bodies),
      I_next = tr(Sigma_next) 1 - Sigma_next.

    To first order in dt this is theta + dt :func:`natural_rate`. A numerical safeguard that never
    acts for ordinary steps saturates the exponents (and clips Sigma's eigenvalues at the floor
    after extreme steps, whose eigenvectors lose accuracy) so that a mass, an armature or Sigma's
    smallest eigenvalue does not fall below its floor in ``phys`` (a mass already below stays
    above its value, a Sigma already below is lifted onto the floor),
    and a mass, an armature or Sigma's largest eigenvalue does not grow beyond 1e3 times its
    nominal value (unless it already was beyond): the result stays in the set of ``phys`` when
    that set has no box bounds and no total mass, whatever g and dt.

    Args:
        phys: the set that defines the adapted layout and the floors.
        theta_a: physically consistent adapted parameters (m > 0, Sigma > 0, armature > 0).
        g: the gradient Y^T s, shape (size,).
        gain: a positive scalar gain.
        dt: the step length [s], >= 0.

    Returns:
        theta_next, shape (size,).

    Raises:
        GainError: gain <= 0 or dt < 0.
        ParameterError: theta_a is not physically consistent, or a body has only some of its
            inertia entries adapted.
    """
    return phys.natural_step(theta_a, g, gain, dt)
