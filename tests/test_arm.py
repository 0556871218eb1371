"""Loading arms: sources, joint coordinates, limits, gravity and the inertia audit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.exceptions import (
    InertiaError,
    RobotLoadError,
    ShapeError,
    UnsupportedJointError,
)
from adaptive_ctrl.model.arm import audit_inertia, bundled_robots, load_arm

PAPER_URDF = Path(__file__).resolve().parents[1] / "robots" / "paper_2dof" / "paper_2dof.urdf"

_LINK = """
  <link name="{name}">
    <inertial>
      <origin xyz="0 0 0.1"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
  </link>"""


def _write_urdf(
    tmp_path: Path,
    *,
    joint_type: str = "revolute",
    mass: float = 1.0,
    moments: tuple[float, float, float] = (0.1, 0.1, 0.05),
) -> Path:
    limit = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    text = f"""<?xml version="1.0"?>
<robot name="tiny">
  <link name="base"/>
  <joint name="j1" type="{joint_type}">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 1"/>{limit if joint_type != "continuous" else ""}
  </joint>
  {_LINK.format(name="l1", mass=mass, ixx=moments[0], iyy=moments[1], izz=moments[2])}
</robot>"""
    path = tmp_path / "tiny.urdf"
    path.write_text(text)
    return path


def test_bundled_paper_arm():
    """The bundled paper arm has two z joints, gravity along -y and the paper's inertias."""
    assert "paper_2dof" in bundled_robots()
    arm = load_arm("paper_2dof")
    assert arm.n == 2
    assert arm.joint_names == ("shoulder", "elbow")
    np.testing.assert_allclose(arm.gravity, [0.0, -9.81, 0.0])
    for j, lc in ((1, 0.091), (2, 0.048)):
        inertia = arm.model.inertias[j]
        assert inertia.mass == pytest.approx(1.0)
        np.testing.assert_allclose(inertia.lever, [0.0, -lc, 0.0])
        np.testing.assert_allclose(inertia.inertia, 0.5 * np.diag([1.0, 1.0, 0.1]))


def test_load_by_path_matches_bundled():
    """Loading the paper arm by its file path gives the same dynamics (gravity given)."""
    by_name = load_arm("paper_2dof")
    by_path = load_arm(PAPER_URDF, gravity=[0.0, -9.81, 0.0])
    q = np.array([0.3, -0.7])
    d1, d2 = by_name.model.createData(), by_path.model.createData()
    np.testing.assert_allclose(
        pin.computeGeneralizedGravity(by_name.model, d1, q),
        pin.computeGeneralizedGravity(by_path.model, d2, q),
    )


def test_panda_locks_fingers_into_link7():
    """Panda for an arm study has 7 joints; hand and fingers are merged into link 7."""
    import example_robot_data

    full = example_robot_data.load("panda").model
    arm = load_arm("panda")
    assert arm.n == 7
    assert set(arm.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    total_full = sum(full.inertias[j].mass for j in range(1, full.njoints))
    total_arm = sum(arm.model.inertias[j].mass for j in range(1, arm.model.njoints))
    assert total_arm == pytest.approx(total_full)
    assert arm.model.inertias[7].mass > full.inertias[7].mass


@pytest.mark.parametrize("name", ["ur5", "xarm7", "double_pendulum"])
def test_example_robot_data_arms(name):
    """example-robot-data arms load with n = nv and default gravity (0, 0, -9.81)."""
    arm = load_arm(name)
    assert arm.n == arm.model.nv
    np.testing.assert_allclose(arm.gravity, [0, 0, -9.81])
    assert all(r.ok for r in arm.audit())


def test_continuous_joint_coordinates_round_trip():
    """Kinova's continuous joints map to (cos, sin) and back; nq != nv."""
    arm = load_arm("kinova")
    assert arm.model.nq == 9 and arm.n == 6
    assert arm.continuous.sum() == 3
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, arm.n)
        q_pin = arm.to_pinocchio(q)
        assert q_pin.shape == (9,)
        np.testing.assert_allclose(arm.from_pinocchio(q_pin), q, atol=1e-14)
        # Pinocchio agrees that this configuration is normalized.
        assert pin.isNormalized(arm.model, q_pin)
    assert np.isinf(arm.lower[arm.continuous]).all()


def test_prismatic_and_unaligned_axis(tmp_path):
    """A prismatic joint on an unaligned axis loads; the coordinate is in metres."""
    arm = load_arm(_write_urdf(tmp_path, joint_type="prismatic"))
    assert arm.n == 1
    assert arm.model.joints[1].shortname() == "JointModelPrismaticUnaligned"
    np.testing.assert_allclose(arm.lower, [-1.0])


def test_gravity_override_and_bad_gravity():
    """gravity= overrides the bundled vector; a bad vector is refused by name."""
    arm = load_arm("paper_2dof", gravity=[0, 0, -1.62])
    np.testing.assert_allclose(arm.gravity, [0, 0, -1.62])
    with pytest.raises(ShapeError, match="gravity must be 3 finite numbers"):
        load_arm("paper_2dof", gravity=[0, 1])


def test_zero_mass_link_is_refused(tmp_path):
    """A moving link with zero mass raises InertiaError naming the link, mass and moments."""
    path = _write_urdf(tmp_path, mass=0.0)
    with pytest.raises(InertiaError, match=r"link 'l1' \(joint 'j1'\): mass 0 kg") as err:
        load_arm(path)
    assert "principal moments" in str(err.value)
    assert "check_inertia=False" in str(err.value)
    assert load_arm(path, check_inertia=False).n == 1


def test_non_positive_definite_inertia_is_refused(tmp_path):
    """A rotational inertia with a zero or negative moment raises InertiaError."""
    with pytest.raises(InertiaError, match="positive definite"):
        load_arm(_write_urdf(tmp_path, moments=(0.1, -0.1, 0.05)))


def test_triangle_inequality_violation_is_refused(tmp_path):
    """Principal moments (1, 0.1, 0.1) violate I_a <= I_b + I_c and are refused."""
    with pytest.raises(InertiaError, match="triangle inequality"):
        load_arm(_write_urdf(tmp_path, moments=(1.0, 0.1, 0.1)))


def test_audit_reports_every_body():
    """The audit returns one report per moving body with its principal moments."""
    arm = load_arm("paper_2dof")
    reports = audit_inertia(arm.model)
    assert [r.link for r in reports] == ["link1", "link2"]
    np.testing.assert_allclose(reports[0].principal_moments, [0.05, 0.5, 0.5])


def test_floating_joint_is_refused(tmp_path):
    """A floating joint is an UnsupportedJointError naming the joint and its type."""
    path = _write_urdf(tmp_path, joint_type="floating")
    with pytest.raises(UnsupportedJointError, match="joint 'j1'.*'floating'"):
        load_arm(path)


def test_planar_joint_is_refused(tmp_path):
    """A planar joint is an UnsupportedJointError naming the joint and its type."""
    with pytest.raises(UnsupportedJointError, match="joint 'j1'.*'planar'"):
        load_arm(_write_urdf(tmp_path, joint_type="planar"))


def test_spherical_joint_in_model_is_refused():
    """A Pinocchio model with a spherical joint is refused by the Arm, naming the joint."""
    from adaptive_ctrl.model.arm import Arm

    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(UnsupportedJointError, match="joint 'ball'.*spherical"):
        Arm(model, name="ball_arm")


def test_missing_file(tmp_path):
    """A missing URDF names the file."""
    path = tmp_path / "nope.urdf"
    with pytest.raises(RobotLoadError, match="nope.urdf' does not exist"):
        load_arm(path)


def test_malformed_xml(tmp_path):
    """Malformed XML names the file and the parser's message (line and column)."""
    path = tmp_path / "broken.urdf"
    path.write_text('<robot name="x"><link name="a"></robot>')
    with pytest.raises(RobotLoadError, match=r"broken.urdf' is not well-formed XML: .*line 1"):
        load_arm(path)


def test_unknown_name_lists_choices():
    """An unknown robot name lists bundled and example-robot-data names."""
    with pytest.raises(RobotLoadError, match="paper_2dof.*panda"):
        load_arm("no_such_robot")


def test_unknown_locked_joint():
    """Locking a joint that does not exist names it and lists the joints."""
    with pytest.raises(RobotLoadError, match="cannot lock joint 'wrist'"):
        load_arm("ur5", locked_joints=["wrist"])


def test_lock_joint_by_value():
    """Locking UR5's last joint at a value leaves 5 joints."""
    arm = load_arm("ur5", locked_joints={"wrist_3_joint": 0.5})
    assert arm.n == 5
    assert arm.locked_joints == {"wrist_3_joint": 0.5}


def test_check_configuration_shape():
    """A configuration of the wrong size is a ShapeError that names the expected shape."""
    arm = load_arm("paper_2dof")
    with pytest.raises(ShapeError, match=r"needs shape \(2,\)"):
        arm.check_configuration([1.0, 2.0, 3.0])


def test_armature_setting():
    """armature= sets the rotor inertia on every joint."""
    arm = load_arm("ur5", armature=0.2)
    np.testing.assert_allclose(arm.armature, 0.2)
    with pytest.raises(ShapeError, match="armature"):
        load_arm("ur5", armature=-1.0)
