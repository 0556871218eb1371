"""Bad robot descriptions are refused by load_arm and check-urdf with the package's own errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import (
    CheckError,
    InertiaError,
    RobotLoadError,
    UnsupportedJointError,
)
from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.model.checks import model_checks

_INERTIAL = (
    '<inertial><origin xyz="0 0 0.1"/><mass value="{mass}"/>'
    '<inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.05"/></inertial>'
)
_LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def link(name: str, mass: float | str | None = 1.0) -> str:
    """A link with a box-like inertia of the given mass, or without <inertial> if mass is None."""
    inertial = "" if mass is None else _INERTIAL.format(mass=mass)
    return f'<link name="{name}">{inertial}</link>'


def joint(
    name: str, parent: str, child: str, kind: str = "revolute", axis: str = "0 0 1", extra: str = ""
) -> str:
    """A joint between two links."""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<axis xyz="{axis}"/>{_LIMIT}{extra}</joint>'
    )


def write(tmp_path: Path, *elements: str, name: str = "bad.urdf") -> Path:
    """A URDF file of the given elements."""
    path = tmp_path / name
    body = "\n  ".join(elements)
    path.write_text(f'<?xml version="1.0"?>\n<robot name="bad">\n  {body}\n</robot>\n')
    return path


def check_urdf(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run check-urdf on a file; its exit status, stdout and stderr."""
    status = main(["check-urdf", str(path), "--samples", "1"])
    out, err = capsys.readouterr()
    return status, out, err


# -- 1. mimic joints ---------------------------------------------------------------------------
def test_mimic_joint_is_refused(tmp_path, capsys):
    """A mimic joint names itself and its leader, and says to lock its chain or drop the tag."""
    mimic = '<mimic joint="j1" multiplier="1"/>'
    path = write(
        tmp_path, link("base"), link("l1"), link("l2"),
        joint("j1", "base", "l1"), joint("j2", "l1", "l2", extra=mimic),
    )  # fmt: skip
    with pytest.raises(UnsupportedJointError, match="joint 'j2'.*mimics joint 'j1'") as err:
        load_arm(path)
    assert "its chain ['j1', 'j2']" in str(err.value)
    assert "locked_joints=['j1', 'j2']" in str(err.value)
    assert "lock_gripper=True" in str(err.value) and "--lock-gripper" in str(err.value)
    assert "remove the <mimic> tag" in str(err.value)
    assert load_arm(path, locked_joints=["j2"]).joint_names == ("j1",)
    status, _, stderr = check_urdf(path, capsys)
    assert status == 2 and "mimics joint 'j1'" in stderr


def test_pr2_by_path_is_refused_for_its_mimic_joints():
    """pr2's gripper joints mimic each other: loading its URDF by path is refused."""
    from example_robot_data.robots_loader import getModelPath

    urdf = Path(getModelPath("pr2_description/urdf/pr2.urdf")) / "pr2_description/urdf/pr2.urdf"
    with pytest.raises(UnsupportedJointError, match=r"mimics joint '\w+_gripper_l_finger_joint'"):
        load_arm(urdf)


def test_panda_without_locked_fingers_is_refused():
    """By name too: the panda's second finger follows the first unless the fingers are locked."""
    with pytest.raises(UnsupportedJointError, match="'panda_finger_joint2'.*'panda_finger_joint1'"):
        load_arm("panda", locked_joints=[])


# -- 2. floating and planar joints -------------------------------------------------------------
@pytest.mark.parametrize(("kind", "dof"), [("floating", "6 DOF"), ("planar", "3 DOF")])
def test_floating_or_planar_joint_by_path_is_refused(tmp_path, kind, dof):
    """A floating or planar joint in the URDF is refused by name and type, as by robot name."""
    path = write(tmp_path, link("base"), link("l1"), joint("root", "base", "l1", kind))
    with pytest.raises(UnsupportedJointError, match=f"joint 'root'.*{kind} joint.*{dof}") as err:
        load_arm(path)
    assert "fixed base" in str(err.value)


def test_floating_base_by_name_is_refused():
    """A floating-base robot of example-robot-data is refused, naming its root joint."""
    with pytest.raises(UnsupportedJointError, match="joint 'root_joint'.*floating joint"):
        load_arm("solo8")


# -- 3. no moving joint ------------------------------------------------------------------------
def test_urdf_without_moving_joint_is_refused(tmp_path, capsys):
    """Only fixed joints (or none): RobotLoadError naming the file and what an arm needs."""
    path = write(tmp_path, link("base"), link("l1"), joint("weld", "base", "l1", "fixed"))
    with pytest.raises(RobotLoadError, match="bad.urdf' has no moving joint.*'weld'"):
        load_arm(path)
    with pytest.raises(RobotLoadError, match="no moving joint"):
        load_arm(write(tmp_path, link("base"), name="one_link.urdf"))
    assert check_urdf(path, capsys)[0] == 2


def test_locking_every_joint_is_refused():
    """Locking every joint leaves no arm: RobotLoadError naming the locked joints."""
    with pytest.raises(RobotLoadError, match="no moving joint left.*'elbow', 'shoulder'"):
        load_arm("paper_2dof", locked_joints=["shoulder", "elbow"])


# -- 4. zero axis ------------------------------------------------------------------------------
def test_zero_axis_is_refused(tmp_path, capsys):
    """Axis 0 0 0 is refused at load, naming the joint and asking for a non-zero vector."""
    path = write(tmp_path, link("base"), link("l1"), joint("j1", "base", "l1", axis="0 0 0"))
    with pytest.raises(RobotLoadError, match="joint 'j1'.*axis xyz=\"0 0 0\".*non-zero vector"):
        load_arm(path)
    assert check_urdf(path, capsys)[0] == 2


def test_malformed_axis_is_refused(tmp_path):
    """An axis of two numbers names the joint."""
    path = write(tmp_path, link("base"), link("l1"), joint("j1", "base", "l1", axis="1 0"))
    with pytest.raises(RobotLoadError, match="joint 'j1'.*three finite numbers"):
        load_arm(path)


# -- 5. check-urdf on non-physical inertia -----------------------------------------------------
def test_check_urdf_negative_mass_prints_the_audit_and_exits_1(tmp_path, capsys):
    """The audit is printed, the model checks are skipped, exit 1, no traceback."""
    path = write(tmp_path, link("base"), link("l1", mass=-1.0), joint("j1", "base", "l1"))
    status, out, err = check_urdf(path, capsys)
    assert status == 1
    assert "link 'l1' (joint 'j1'): mass -1 kg" in out
    assert "model checks need a physical arm and were skipped" in out
    assert "Some checks FAILED." in out and "Traceback" not in out + err
    with pytest.raises(InertiaError, match="mass -1 kg"):
        load_arm(path)


# -- 6. closed loops and duplicate names -------------------------------------------------------
def test_link_with_two_parent_joints_is_a_closed_loop(tmp_path, capsys):
    """A link that is the child of two joints names the link and both joints."""
    path = write(
        tmp_path, link("base"), link("l1"), link("l2"), link("tip"),
        joint("j1", "base", "l1"), joint("j2", "base", "l2"),
        joint("j3", "l1", "tip"), joint("j4", "l2", "tip"),
    )  # fmt: skip
    with pytest.raises(RobotLoadError, match="closed kinematic loop: link 'tip'.*'j3' and 'j4'"):
        load_arm(path)
    status, _, err = check_urdf(path, capsys)
    assert status == 2 and "closed kinematic loop" in err


def test_joint_whose_child_is_an_ancestor_is_a_closed_loop(tmp_path):
    """A joint back to the base names the link and the joints of the loop."""
    path = write(
        tmp_path, link("base"), link("l1"), joint("j1", "base", "l1"), joint("back", "l1", "base")
    )
    with pytest.raises(RobotLoadError, match=r"link 'base' is its own ancestor.*'back', 'j1'"):
        load_arm(path)


def test_duplicate_joint_and_link_names_are_refused(tmp_path):
    """Two joints or two links of the same name are named."""
    path = write(
        tmp_path, link("base"), link("l1"), link("l2"),
        joint("j1", "base", "l1"), joint("j1", "l1", "l2"),
    )  # fmt: skip
    with pytest.raises(RobotLoadError, match="two <joint> elements named 'j1'"):
        load_arm(path)
    path = write(tmp_path, link("base"), link("l1"), link("l1", 2.0), joint("j1", "base", "l1"))
    with pytest.raises(RobotLoadError, match="two <link> elements named 'l1'"):
        load_arm(path)


def test_two_root_links_are_refused(tmp_path):
    """A link joined to nothing is a second root, named."""
    path = write(tmp_path, link("base"), link("l1"), link("stray"), joint("j1", "base", "l1"))
    with pytest.raises(RobotLoadError, match=r"2 root links \['base', 'stray'\]"):
        load_arm(path)


# -- 7. --samples ------------------------------------------------------------------------------
@pytest.mark.parametrize("samples", ["0", "-2", "many"])
def test_check_urdf_refuses_samples_below_one(samples, capsys):
    """--samples 0, -2 or a word is an argparse error naming the value and the bound."""
    with pytest.raises(SystemExit) as exit_info:
        main(["check-urdf", "paper_2dof", "--samples", samples])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument --samples: {samples if samples != 'many' else repr(samples)}" in err
    assert ">= 1" in err
    assert "All checks passed." not in capsys.readouterr().out


def test_model_checks_refuse_samples_below_one():
    """model_checks itself refuses zero samples with the package's error."""
    with pytest.raises(CheckError, match="samples must be an integer >= 1.*got 0"):
        model_checks(load_arm("paper_2dof"), samples=0)


# -- 8. --help ---------------------------------------------------------------------------------
def test_check_urdf_help_has_a_description_and_defaults(capsys):
    """check-urdf --help describes the command and shows each option's default."""
    with pytest.raises(SystemExit):
        main(["check-urdf", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "audit the inertia of every moving body" in out
    assert "(default: 5)" in out and "(default: 0)" in out


# -- 9. malformed files ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "is empty"),
        (b"   \n", "is empty"),
        (b"just some text", "is not well-formed XML"),
        (b'<robot name="x"><link name="a"></robot>', "is not well-formed XML: .*line 1"),
        (b'<model name="x"/>', "has root element <model>; a URDF needs <robot>"),
        (b'<robot name="\xe9"><link name="a"/></robot>', "is not UTF-8 text: byte 0xe9 at line 1"),
        (b'<robot name="x"><link/></robot>', "<link> number 1 has no name attribute"),
    ],
)
def test_malformed_file_is_refused_naming_the_file(tmp_path, content, message, capsys):
    """Every malformed file gives a RobotLoadError naming the file and the problem."""
    path = tmp_path / "broken.urdf"
    path.write_bytes(content)
    with pytest.raises(RobotLoadError, match=f"broken.urdf.*{message}"):
        load_arm(path)
    status, _, err = check_urdf(path, capsys)
    assert status == 2 and "broken.urdf" in err


def test_missing_file_is_refused(tmp_path, capsys):
    """A missing file is named, by load_arm and check-urdf."""
    path = tmp_path / "nope.urdf"
    with pytest.raises(RobotLoadError, match="nope.urdf' does not exist"):
        load_arm(path)
    assert check_urdf(path, capsys)[0] == 2


def test_joint_naming_a_missing_link_is_refused(tmp_path):
    """A joint whose child link does not exist names the joint, the link and the links."""
    path = write(tmp_path, link("base"), joint("j1", "base", "ghost"))
    with pytest.raises(RobotLoadError, match=r"joint 'j1'.*child link 'ghost'.*\['base'\]"):
        load_arm(path)


def test_link_without_inertial_is_named(tmp_path):
    """A moving link without <inertial> is an InertiaError naming the file and the link."""
    path = write(tmp_path, link("base", None), link("l1", None), joint("j1", "base", "l1"))
    with pytest.raises(
        InertiaError, match=r"(?s)bad.urdf.*no <inertial> element .* to links \['l1'\]"
    ):
        load_arm(path)


def test_unknown_joint_type_is_refused(tmp_path):
    """A joint type that URDF does not have is named with the valid ones."""
    path = write(tmp_path, link("base"), link("l1"), joint("j1", "base", "l1", "ball"))
    with pytest.raises(UnsupportedJointError, match="joint 'j1'.*type 'ball'.*'revolute'"):
        load_arm(path)


def test_urdfdom_errors_become_the_message(tmp_path):
    """A value urdfdom cannot read (here a mass) is refused with urdfdom's own words.

    urdfdom logs the bad <inertial> and drops it, so Pinocchio alone would load a massless link.
    """
    path = write(tmp_path, link("base"), link("l1", "heavy"), joint("j1", "base", "l1"))
    with pytest.raises(RobotLoadError, match=r"mass \[heavy\] is not a float") as err:
        load_arm(path, check_inertia=False)
    assert "at line" not in str(err.value)


# -- 10. the line of the element ---------------------------------------------------------------
def _line_of(path: Path, fragment: str, occurrence: int = 1) -> int:
    """The line of the file holding the occurrence-th appearance of fragment (0 if none)."""
    hits = [i for i, text in enumerate(path.read_text().splitlines(), 1) if fragment in text]
    return hits[occurrence - 1] if len(hits) >= occurrence else 0


@pytest.mark.parametrize(
    ("elements", "error", "pattern"),
    [
        (
            (link("base"), link("l1"), joint("j1", "base", "l1", axis="0 0 0")),
            RobotLoadError,
            r"joint 'j1' \(line {j1} of '.*bad.urdf'\) has axis",
        ),
        (
            (link("base"), link("l1"), joint("j1", "base", "l1", "ball")),
            UnsupportedJointError,
            r"joint 'j1' \(line {j1} of '.*bad.urdf'\) has type 'ball'",
        ),
        (
            (link("base"), joint("j1", "base", "ghost")),
            RobotLoadError,
            r"joint 'j1' \(line {j1} of '.*bad.urdf'\) names child link 'ghost'",
        ),
        (
            (link("base"), link("l1"), link("l2"), joint("j1", "base", "l1"),
             joint("j1", "l1", "l2")),
            RobotLoadError,
            r"two <joint> elements named 'j1' \(lines {j1} and {j1_2}\)",
        ),
        (
            (link("base"), link("l1"), link("stray"), joint("j1", "base", "l1")),
            RobotLoadError,
            r"root links \['base', 'stray'\] \(lines {base} and {stray};",
        ),
        (
            (link("base"), link("l1"), link("l2"), joint("j1", "base", "l1"),
             joint("j2", "l1", "l2", extra='<mimic joint="j1"/>')),
            UnsupportedJointError,
            r"joint 'j2' of robot 'bad' \(line {j2} of '.*bad.urdf'\) mimics joint 'j1'",
        ),
        (
            (link("base"), link("l1", mass=-1.0), joint("j1", "base", "l1")),
            InertiaError,
            r"line {l1}: link 'l1' \(joint 'j1'\): mass -1 kg",
        ),
    ],
)  # fmt: skip
def test_errors_name_the_line_of_the_element(tmp_path, elements, error, pattern):
    """Each structural error gives the line of the element it names, as the file has it."""
    path = write(tmp_path, *elements)
    lines = {
        name: _line_of(path, f'<{kind} name="{name}"')
        for kind, names in (("joint", ("j1", "j2")), ("link", ("base", "l1", "stray")))
        for name in names
    }
    lines["j1_2"] = _line_of(path, '<joint name="j1"', 2)
    with pytest.raises(error, match=pattern.format(**lines)):
        load_arm(path)
