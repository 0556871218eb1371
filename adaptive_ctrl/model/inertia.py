"""The physical set of one body's rotational inertia, what a body misses it by, and its repair.

A rotational inertia I about the CoM is physical when its principal moments d are positive and
obey the triangle inequality d_a <= d_b + d_c (equivalently Sigma = tr(I)/2 1 - I is positive
semi-definite: Sigma's eigenvalues are (d_b + d_c - d_a) / 2). The repair moves I to the nearest
inertia, in the Frobenius norm, whose Sigma has every eigenvalue >= ``MARGIN`` x tr(I)/2: strictly
inside, so that the controllers' physical set (which needs a floor below Sigma's smallest
eigenvalue) can be built around it. The set is convex and invariant under rotations, so the
nearest point keeps the principal axes and projects the principal moments alone (a
non-negative least-squares problem in Sigma's eigenvalues, solved by ``scipy.optimize.nnls``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

__all__ = ["MARGIN", "InertiaRepair", "describe_miss", "nearest_physical", "tolerance_for"]

#: The smallest eigenvalue of Sigma a repaired body keeps, as a fraction of tr(I)/2.
MARGIN = 1e-6

# Sigma's eigenvalues s, less MARGIN of their sum, as a linear map of the principal moments d:
# s_i - MARGIN sum(s) = (1 - MARGIN) / 2 sum(d) - d_i. Its inverse maps them back.
_B = (1.0 - MARGIN) / 2.0 * np.ones((3, 3)) - np.eye(3)
_B_INV = np.linalg.inv(_B)


@dataclass(frozen=True)
class InertiaRepair:
    """How far one body's rotational inertia was (or would be) moved into the physical set.

    Attributes:
        link: the body (the URDF link carried by the joint, merged links included).
        joint: the joint that moves it.
        before: its principal moments as given [kg m^2].
        after: the principal moments of the nearest physical inertia [kg m^2].
        distance: ||I_after - I_before||_F / ||I_before||_F (the rotation is kept).
        delta: I_after - I_before in the joint's frame [kg m^2], (3, 3).
    """

    link: str
    joint: str
    before: tuple[float, float, float]
    after: tuple[float, float, float]
    distance: float
    delta: np.ndarray

    def describe(self) -> str:
        """One line: the link, its moments before and after, and the relative move."""
        before = ", ".join(f"{x:.6g}" for x in self.before)
        after = ", ".join(f"{x:.6g}" for x in self.after)
        return (
            f"link '{self.link}' (joint '{self.joint}'): principal moments ({before}) -> "
            f"({after}) kg m^2, moved by {100.0 * self.distance:.3g} %"
        )


def nearest_physical(inertia: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The nearest inertia strictly inside the physical set, and the relative Frobenius distance.

    Returns ``None`` when there is no such inertia at a finite relative distance (every principal
    moment <= 0, or a non-finite entry).
    """
    sym = 0.5 * (np.asarray(inertia, dtype=float) + np.asarray(inertia, dtype=float).T)
    if not np.all(np.isfinite(sym)):
        return None
    moments, axes = np.linalg.eigh(sym)
    size = float(np.linalg.norm(moments))
    if size == 0.0:
        return None
    y, _ = nnls(_B_INV, moments)
    projected = _B_INV @ y
    if not np.sum(projected) > 0.0:
        return None
    projected = np.maximum(projected, 0.0)
    repaired = (axes * projected) @ axes.T
    return 0.5 * (repaired + repaired.T), float(np.linalg.norm(projected - moments) / size)


def inside(inertia: np.ndarray) -> bool:
    """Whether Sigma's smallest eigenvalue is >= (1 - 1e-6) MARGIN tr(I)/2 (no repair needed)."""
    moments = np.linalg.eigvalsh(np.asarray(inertia, dtype=float))
    half = 0.5 * float(np.sum(moments))
    return bool(half > 0.0 and half - moments[-1] >= (1.0 - 1e-6) * MARGIN * half)


def describe_miss(inertia: np.ndarray) -> str:
    """By how much a rotational inertia misses the physical set, in its own terms.

    ``"Ixx + Iyy < Izz by 3e-06 kg m^2 (0.6 % of Izz)"`` for a diagonal tensor (the principal
    moments named by their axes), ``"I_1 + I_2 < I_3 ..."`` for principal moments in increasing
    order otherwise; or the smallest moment when it is not positive.
    """
    sym = 0.5 * (np.asarray(inertia, dtype=float) + np.asarray(inertia, dtype=float).T)
    moments = np.linalg.eigvalsh(sym)
    scale = max(float(np.max(np.abs(sym))), 1e-300)
    diagonal = float(np.max(np.abs(sym - np.diag(np.diag(sym))))) <= 1e-12 * scale
    if diagonal:
        order = np.argsort(np.diag(sym), kind="stable")
        names = [("Ixx", "Iyy", "Izz")[i] for i in order]
    else:
        names = ["I_1", "I_2", "I_3"]
    if moments[-1] <= 0.0:
        return "no principal moment is positive"
    if moments[0] <= 0.0:
        return (
            f"{names[0]} = {moments[0]:.3g} kg m^2 is not positive "
            f"({100.0 * -moments[0] / moments[-1]:.3g} % of {names[2]})"
        )
    gap = float(moments[2] - moments[0] - moments[1])
    return (
        f"{names[0]} + {names[1]} < {names[2]} by {gap:.3g} kg m^2 "
        f"({100.0 * gap / moments[2]:.3g} % of {names[2]})"
    )


def tolerance_for(distance: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at or above a relative distance: a ``repair_inertia``."""
    exponent = math.floor(math.log10(max(distance, 1e-12)))
    return min(
        c * 10.0**e for e in (exponent, exponent + 1) for c in (1, 2, 5) if c * 10.0**e >= distance
    )
