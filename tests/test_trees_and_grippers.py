"""Grippers locked by their mimic chains, and fixed-base trees run whole or one chain at a time."""

from __future__ import annotations

from pathlib import Path

import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import RobotLoadError, UnsupportedJointError
from adaptive_ctrl.studies import any_arm_study, summary_metrics

_LIMIT = '<limit lower="-1" upper="1" effort="50" velocity="5"/>'


def link(name: str, mass: float = 1.0, moment: float = 0.01) -> str:
    """A link with a box-like inertia (the triangle inequality holds)."""
    return (
        f'<link name="{name}"><inertial><origin xyz="0 0 0.1"/><mass value="{mass}"/>'
        f'<inertia ixx="{moment}" ixy="0" ixz="0" iyy="{moment}" iyz="0" '
        f'izz="{moment / 2}"/></inertial></link>'
    )


def joint(
    name: str, parent: str, child: str, *, kind: str = "revolute", xyz: str = "0 0 0.2",
    axis: str = "0 1 0", extra: str = "",
) -> str:  # fmt: skip
    """A joint between two links."""
    limit = _LIMIT if kind != "fixed" else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/><axis xyz="{axis}"/>{limit}{extra}</joint>'
    )


def write(path: Path, robot: str, *elements: str) -> Path:
    path.write_text(
        f'<?xml version="1.0"?>\n<robot name="{robot}">\n  '
        + "\n  ".join(elements)
        + "\n</robot>\n"
    )
    return path


def gripper_arm(tmp_path: Path, robot: str = "gripper_arm") -> Path:
    """Two arm joints, then a gripper: two fingers (one mimics the other), a tip joint on one."""
    mimic = '<mimic joint="finger_joint1" multiplier="1"/>'
    return write(
        tmp_path / f"{robot}.urdf", robot,
        '<link name="base"/>', link("l1"), link("l2"), link("hand", 0.3, 1e-3),
        link("finger_l", 0.02, 1e-5), link("finger_r", 0.02, 1e-5), link("tip_l", 1e-3, 1e-7),
        joint("j1", "base", "l1", axis="0 0 1"), joint("j2", "l1", "l2"),
        joint("hand_joint", "l2", "hand", kind="fixed"),
        joint("finger_joint1", "hand", "finger_l", kind="prismatic", axis="1 0 0"),
        joint("finger_joint2", "hand", "finger_r", kind="prismatic", axis="-1 0 0", extra=mimic),
        joint("tip_joint", "finger_l", "tip_l", xyz="0 0 0.02"),
    )  # fmt: skip


def two_arm_tree(tmp_path: Path) -> Path:
    """A torso on a turning waist with two 2-link arms: a tree of 5 joints."""
    return write(
        tmp_path / "torso.urdf", "torso",
        '<link name="base"/>', link("torso", 5.0, 0.1),
        link("left_upper"), link("left_hand", 0.5, 5e-3),
        link("right_upper"), link("right_hand", 0.5, 5e-3),
        joint("waist", "base", "torso", axis="0 0 1"),
        joint("left_shoulder", "torso", "left_upper", xyz="0 0.3 0.5"),
        joint("left_elbow", "left_upper", "left_hand"),
        joint("right_shoulder", "torso", "right_upper", xyz="0 -0.3 0.5"),
        joint("right_elbow", "right_upper", "right_hand"),
    )  # fmt: skip


# -- grippers ----------------------------------------------------------------------------------
def test_mimic_hint_names_every_joint_of_the_gripper(tmp_path):
    """The refusal names the mimicked joint, its followers, the joints they carry, and the fix."""
    with pytest.raises(UnsupportedJointError) as err:
        ac.load_arm(gripper_arm(tmp_path))
    message = str(err.value)
    assert "joint 'finger_joint2'" in message and "mimics joint 'finger_joint1'" in message
    assert "its chain ['finger_joint1', 'finger_joint2']" in message
    assert "the joints of the bodies it carries ['tip_joint']" in message
    assert "lock_gripper=True" in message and "check-urdf --lock-gripper" in message
    assert "locked_joints=['finger_joint1', 'finger_joint2', 'tip_joint']" in message


def test_lock_gripper_locks_the_chain_and_what_it_carries(tmp_path):
    """lock_gripper=True leaves the arm's joints; the gripper's mass is merged into link l2."""
    path = gripper_arm(tmp_path)
    arm = ac.load_arm(path, lock_gripper=True)
    assert arm.joint_names == ("j1", "j2")
    assert set(arm.locked_joints) == {"finger_joint1", "finger_joint2", "tip_joint"}
    assert arm.model.inertias[2].mass == pytest.approx(1.0 + 0.3 + 0.02 + 0.02 + 1e-3)
    # Locking only the mimic joint, as the old hint said, leaves the light finger joints free.
    assert ac.load_arm(path, locked_joints=["finger_joint2"]).n == 4


def test_check_urdf_locks_from_the_command_line(tmp_path, capsys):
    """check-urdf refuses the gripper (2), checks it with --lock-gripper or --lock (0)."""
    path = str(gripper_arm(tmp_path))
    assert main(["check-urdf", path, "--samples", "1"]) == 2
    assert "--lock-gripper" in capsys.readouterr().err
    assert main(["check-urdf", path, "--samples", "1", "--lock-gripper"]) == 0
    out = capsys.readouterr().out
    assert "Arm('gripper_arm', n=2, joints=['j1', 'j2'])" in out and "All checks passed." in out
    lock = ["--lock", "finger_joint1=0.01", "finger_joint2", "tip_joint"]
    assert main(["check-urdf", path, "--samples", "1", *lock]) == 0
    out = capsys.readouterr().out
    assert "'finger_joint1': 0.01" in out and "All checks passed." in out
    assert main(["check-urdf", path, "--lock", "=1"]) == 2
    assert "expected JOINT or JOINT=VALUE" in capsys.readouterr().err


def test_default_locks_by_robot_name_apply_only_where_the_joints_exist(tmp_path):
    """A URDF whose robot is called panda, without the Panda's fingers, loads; the Panda's do."""
    path = write(
        tmp_path / "panda.urdf", "panda",
        '<link name="base"/>', link("l1"), joint("j1", "base", "l1"),
    )  # fmt: skip
    assert ac.load_arm(path).joint_names == ("j1",)
    panda = ac.load_arm("panda")
    assert set(panda.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}


# -- trees -------------------------------------------------------------------------------------
def test_tip_takes_one_chain_of_a_tree(tmp_path):
    """tip='left_hand' keeps the waist and the left arm; the right arm is locked."""
    path = two_arm_tree(tmp_path)
    whole = ac.load_arm(path)
    assert whole.n == 5
    left = ac.load_arm(path, tip="left_hand")
    assert left.joint_names == ("waist", "left_shoulder", "left_elbow")
    assert set(left.locked_joints) == {"right_shoulder", "right_elbow"}
    assert left.end_frame == "left_hand"
    with pytest.raises(RobotLoadError, match="tip 'left_hnd' is not a link of robot 'torso'"):
        ac.load_arm(path, tip="left_hnd")
    with pytest.raises(RobotLoadError, match="tip 'base' of robot 'torso' is welded to the root"):
        ac.load_arm(path, tip="base")


def _tracking(robot: dict) -> tuple[int, float]:
    """Joints and RMS ||e_q|| [rad] over [0.5, 1] s of controller (a), gains from the arm.

    Every inertial parameter 20 % off, along a small random spline.
    """
    spec = any_arm_study("x", duration=1.0).to_dict()
    spec["robot"] = robot
    spec["trajectory"]["parameters"]["margin"] = 0.49  # the middle 2 % of each joint's range
    study = ac.Study.from_dict(spec)
    result = study.run()
    return result.n, summary_metrics(result, (0.5, 1.0))["rms_e_q_norm"]


@pytest.mark.parametrize(
    ("robot", "joints"),
    [
        ({"source": "torso.urdf"}, 5),
        ({"source": "torso.urdf", "tip": "right_hand"}, 3),
        ({"source": "tiago_no_hand"}, 12),
        ({"source": "tiago_no_hand", "tip": "arm_7_link"}, 8),
        ({"source": "baxter", "lock_gripper": True}, 15),
        ({"source": "baxter", "lock_gripper": True, "tip": "left_gripper"}, 7),
    ],
    ids=["tree", "tree-tip", "tiago", "tiago-tip", "baxter", "baxter-tip"],
)
def test_a_fixed_base_tree_tracks_whole_or_by_its_tip(tmp_path, robot, joints):
    """Controller (a) with the gains from the arm tracks every tree, whole or one chain of it.

    Measured: tiago whole 4.3e-3 rad, tiago by tip 1.1e-2 (its last joint, 4.8e-6 kg m^2, takes
    the rule's capped weight of z1: 9.3e-3 with the paper's), baxter 5.3e-3 and 3.9e-3.
    """
    if robot["source"] == "torso.urdf":
        robot = {**robot, "source": str(two_arm_tree(tmp_path))}
    n, rms = _tracking(robot)
    assert n == joints
    assert rms < 1.5e-2


def test_the_guides_block_on_grippers_and_trees_runs():
    """The guide's block of 'Grippers, trees and vendor inertias' runs and says what it shows."""
    import re

    page = (Path(__file__).resolve().parents[1] / "docs" / "guide" / "model.md").read_text()
    (code,) = [
        block
        for block in re.findall(r"```python\n(.*?)```", page, flags=re.DOTALL)
        if "lock_gripper=True" in block
    ]
    namespace: dict = {}
    exec(compile(code, "model.md", "exec"), namespace)
    assert namespace["baxter"].n == 15 and namespace["left"].n == 7
    assert namespace["tiago"].n == 8
    assert len(namespace["hand"].inertia_repairs) == 9
    assert all(r.distance <= 1e-6 for r in namespace["hand"].inertia_repairs)
