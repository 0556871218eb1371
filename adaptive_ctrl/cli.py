"""The ``adaptive-ctrl`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from .exceptions import AdaptiveCtrlError

__all__ = ["main"]


def _check_urdf(args: argparse.Namespace) -> int:
    from .arm import audit_inertia, load_arm
    from .checks import model_checks
    from .nonminimal import NonMinimalModel

    arm = load_arm(args.source, check_inertia=False)
    print(f"{arm!r}")
    print(f"  gravity {arm.gravity} m/s^2, armature {arm.armature}")
    if arm.locked_joints:
        print(f"  locked joints (merged into their parent bodies): {arm.locked_joints}")
    print("Inertia audit:")
    reports = audit_inertia(arm.model)
    for report in reports:
        print(f"  {report.describe()}")
    if not all(r.ok for r in reports):
        print("The inertia audit failed; the model checks below may fail too.")
    model = NonMinimalModel(arm)
    print(f"Non-minimal model: {model!r}, {model.n_parameters} parameters")
    if args.show_jacobian:
        q = arm.neutral()
        with np.printoptions(precision=4, suppress=True, linewidth=120):
            print(f"J(q) at q = {q}:\n{model.jacobian(q)}")
    print(f"Model checks against Pinocchio ({args.samples} random configurations):")
    checks = model_checks(arm, samples=args.samples, seed=args.seed)
    for check in checks:
        print(f"  {check.describe()}")
    ok = all(c.passed for c in checks) and all(r.ok for r in reports)
    print("All checks passed." if ok else "Some checks FAILED.")
    return 0 if ok else 1


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="adaptive-ctrl",
        description="Adaptive backstepping control of robot arms with actuator dynamics.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    check = sub.add_parser(
        "check-urdf", help="audit a robot's inertia and check its model against Pinocchio"
    )
    check.add_argument("source", help="URDF path, bundled robot or example-robot-data name")
    check.add_argument("--samples", type=int, default=5, help="random configurations")
    check.add_argument("--seed", type=int, default=0)
    check.add_argument("--show-jacobian", action="store_true", help="print J at q = 0")
    check.set_defaults(func=_check_urdf)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args))
    except AdaptiveCtrlError as err:
        print(f"adaptive-ctrl: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
