"""Consistency checks of the non-minimal model against Pinocchio, for any arm.

These are the checks of section 1 of docs/theory.md, run on seeded random configurations:
J^T M J against CRBA, J^T g against the generalized gravity, the stacked inverse dynamics
against RNEA, and J_dot against central differences of J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..exceptions import CheckError
from .arm import Arm
from .nonminimal import NonMinimalModel

__all__ = ["ModelCheck", "model_checks"]


@dataclass(frozen=True)
class ModelCheck:
    """One check: the largest error relative to the oracle's scale, and its tolerance."""

    name: str
    error: float
    tolerance: float

    @property
    def passed(self) -> bool:
        """Whether the error is within tolerance."""
        return bool(self.error <= self.tolerance)

    def describe(self) -> str:
        """One line for a report."""
        verdict = "ok" if self.passed else "FAILED"
        return (
            f"{self.name:<44s} max rel. error {self.error:9.2e} (tol {self.tolerance:.0e}) "
            f"{verdict}"
        )


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def model_checks(arm: Arm, *, samples: int = 5, seed: int = 0) -> list[ModelCheck]:
    """Compare the non-minimal model of ``arm`` with Pinocchio at random configurations.

    Args:
        arm: the arm.
        samples: number of random (q, q_dot, q_ddot) triples.
        seed: seed of the random configurations.

    Returns:
        The checks, each with its largest error over the samples.

    Raises:
        CheckError: ``samples`` is not an integer >= 1 (zero samples would check nothing).
    """
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or samples < 1:
        raise CheckError(
            f"samples must be an integer >= 1 (the number of random configurations to check); "
            f"got {samples!r}."
        )
    model = NonMinimalModel(arm)
    theta = model.true_parameters()
    M = model.inertia(theta)
    g = model.gravity_vector(theta)
    data = arm.model.createData()
    rng = np.random.default_rng(seed)
    errors = {"crba": 0.0, "gravity": 0.0, "rnea": 0.0, "jdot": 0.0, "pinv": 0.0}
    h = 1e-6
    for _ in range(samples):
        q = arm.random_configuration(rng)
        q_dot, q_ddot = rng.normal(size=arm.n), rng.normal(size=arm.n)
        q_pin = arm.to_pinocchio(q)
        J, J_dot = model.kinematics(q, q_dot)
        crba = pin.crba(arm.model, data, q_pin)
        crba = np.triu(crba) + np.triu(crba, 1).T
        errors["crba"] = max(errors["crba"], _rel(J.T @ M.dot(J), crba))
        grav = pin.computeGeneralizedGravity(arm.model, data, q_pin)
        errors["gravity"] = max(errors["gravity"], _rel(J.T @ g, grav))
        v = J @ q_dot
        f = M.dot(J @ q_ddot + J_dot @ q_dot) + model.gyroscopic(theta, v) + g
        rnea = pin.rnea(arm.model, data, q_pin, q_dot, q_ddot)
        errors["rnea"] = max(errors["rnea"], _rel(J.T @ f, rnea))
        fd = (model.jacobian(q + h * q_dot) - model.jacobian(q - h * q_dot)) / (2 * h)
        errors["jdot"] = max(errors["jdot"], _rel(J_dot, fd))
        errors["pinv"] = max(errors["pinv"], _rel(model.pseudo_inverse(J) @ J, np.eye(arm.n)))
    return [
        ModelCheck("J^T M J = pin.crba", errors["crba"], 1e-10),
        ModelCheck("J^T g = pin.computeGeneralizedGravity", errors["gravity"], 1e-10),
        ModelCheck("J^T (M v_dot + c + g) = pin.rnea", errors["rnea"], 1e-10),
        ModelCheck("J_dot = central difference of J", errors["jdot"], 1e-6),
        ModelCheck("J+ J = I", errors["pinv"], 1e-10),
    ]
