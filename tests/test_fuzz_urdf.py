"""Random, often broken, URDFs: load_arm raises only the package's errors, check-urdf never raises.

The generated files are chains of 1 to 5 links with random joint types (the moving ones and
fixed, floating, planar), random axes (zero included), masses (zero and negative included),
inertias (non-positive-definite included), occasional mimic tags, missing or duplicated
elements, and sometimes raw bytes mutated after the text is written.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import AdaptiveCtrlError
from adaptive_ctrl.model.arm import load_arm

FUZZ_SETTINGS = settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# Repeated entries weight the draw: most files are plausible arms, so that many of them load
# and reach the model checks, and each kind of defect still comes up often.
_JOINT_TYPES = ["revolute"] * 4 + ["continuous", "prismatic"] * 2 + ["fixed", "floating", "planar"]
_AXES = ["0 0 1"] * 4 + ["1 0 0", "0 1 1", "0 0 -2.5", "0 0 0", "1 0", "nan 0 0", "a b c", ""]
_MASSES = st.one_of(
    st.floats(min_value=0.05, max_value=10.0),
    st.sampled_from([0.0, -1.0, 1e-9, -0.0, 1.0]),
)
_BOX_MOMENTS = st.tuples(*[st.floats(min_value=0.01, max_value=1.0)] * 3).map(
    lambda abc: (abc[1] + abc[2], abc[0] + abc[2], abc[0] + abc[1])  # a box: always physical
)
_MOMENTS = st.one_of(
    _BOX_MOMENTS,
    st.tuples(*[st.floats(min_value=-1.0, max_value=1.0)] * 3),
    st.sampled_from([(0.0, 0.0, 0.0), (1.0, 0.1, 0.1), (0.1, -0.1, 0.05)]),
)
_PRODUCTS = st.one_of(
    st.just((0.0, 0.0, 0.0)), st.tuples(*[st.sampled_from([0.0, 0.01, -0.3, 2.0])] * 3)
)
_DEFECTS = ["none"] * 12 + [
    "drop_inertial",
    "drop_link",
    "duplicate_link",
    "duplicate_joint",
    "drop_parent",
    "drop_limit",
    "unknown_parent",
    "self_loop",
    "loop_back",
    "no_robot_name",
    "root_tag",
]


@st.composite
def urdf_texts(draw: st.DrawFn) -> bytes:
    """A random URDF, valid or not, as bytes.

    About a third are clean arms (moving joints, good axes, physical inertias, no defect), so
    that check-urdf's model checks run often; the rest draw every value from the wide ranges.
    """
    clean = draw(st.integers(0, 2)) == 0
    n_links = draw(st.integers(2 if clean else 1, 5))
    defect = "none" if clean else draw(st.sampled_from(_DEFECTS))
    links = []
    for i in range(n_links):
        mass = draw(_MASSES.filter(lambda m: m > 0.01) if clean else _MASSES)
        moments = draw(_BOX_MOMENTS if clean else _MOMENTS)
        products = (0.0, 0.0, 0.0) if clean else draw(_PRODUCTS)
        inertial = (
            f'<inertial><origin xyz="0 0 0.1"/><mass value="{mass}"/>'
            f'<inertia ixx="{moments[0]}" ixy="{products[0]}" ixz="{products[1]}" '
            f'iyy="{moments[1]}" iyz="{products[2]}" izz="{moments[2]}"/></inertial>'
        )
        if defect == "drop_inertial" and draw(st.booleans()):
            inertial = ""
        links.append(f'<link name="l{i}">{inertial}</link>')
    joints = []
    for i in range(1, n_links):
        kind = draw(st.sampled_from(_JOINT_TYPES[:8] if clean else _JOINT_TYPES))
        axis = draw(st.sampled_from(_AXES[:7] if clean else _AXES))
        parent, child = f"l{i - 1}", f"l{i}"
        if defect == "unknown_parent" and i == 1:
            parent = "nowhere"
        if defect == "self_loop" and i == 1:
            parent = child
        parent_tag = "" if defect == "drop_parent" else f'<parent link="{parent}"/>'
        limit = "" if defect == "drop_limit" else (
            '<limit lower="-1" upper="1" effort="10" velocity="2"/>'
        )  # fmt: skip
        mimic = ""
        if i > 1 and not clean and draw(st.integers(0, 3)) == 0:
            leader = draw(st.sampled_from([f"j{i - 1}", "ghost", f"j{i}"]))
            mimic = f'<mimic joint="{leader}" multiplier="1" offset="0"/>'
        axis_tag = f'<axis xyz="{axis}"/>' if axis else ""
        joints.append(
            f'<joint name="j{i}" type="{kind}">{parent_tag}<child link="{child}"/>'
            f'<origin xyz="0 0 0.2" rpy="0 0 0"/>{axis_tag}{limit}{mimic}</joint>'
        )
    if defect == "drop_link" and links:
        links.pop(draw(st.integers(0, len(links) - 1)))
    if defect == "duplicate_link" and links:
        links.append(links[-1])
    if defect == "duplicate_joint" and joints:
        joints.append(joints[0])
    if defect == "loop_back" and n_links > 1:
        joints.append(
            '<joint name="back" type="revolute"><parent link="l1"/><child link="l0"/>'
            '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        )
    name = "" if defect == "no_robot_name" else ' name="fuzz"'
    tag = "model" if defect == "root_tag" else "robot"
    body = "\n  ".join(draw(st.permutations(links + joints)))
    data = f'<?xml version="1.0"?>\n<{tag}{name}>\n  {body}\n</{tag}>\n'.encode()
    if not clean and draw(st.integers(0, 4)) == 0:
        data = draw(mutated(data))
    return data


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """The bytes with a few random replacements, insertions, deletions or a truncation."""
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        if not buf:
            break
        where = draw(st.integers(0, len(buf) - 1))
        action = draw(st.sampled_from(["replace", "insert", "delete", "truncate"]))
        byte = draw(st.sampled_from([0x00, 0x22, 0x3C, 0x3E, 0x80, 0xE9, 0xFF, 0x20, 0x30]))
        if action == "replace":
            buf[where] = byte
        elif action == "insert":
            buf.insert(where, byte)
        elif action == "delete":
            del buf[where]
        else:
            del buf[where:]
    return bytes(buf)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz_urdf")


@FUZZ_SETTINGS
@given(data=urdf_texts())
def test_load_arm_raises_only_package_errors(data, fuzz_dir):
    """load_arm on any file returns an Arm or raises an AdaptiveCtrlError."""
    path = fuzz_dir / "fuzz.urdf"
    path.write_bytes(data)
    try:
        arm = load_arm(path)
    except AdaptiveCtrlError:
        return
    assert arm.n >= 1


@FUZZ_SETTINGS
@given(data=urdf_texts())
def test_check_urdf_always_returns_an_exit_code(data, fuzz_dir):
    """check-urdf on any file prints its report or an error and returns 0, 1 or 2."""
    path = fuzz_dir / "fuzz_cli.urdf"
    path.write_bytes(data)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["check-urdf", str(path), "--samples", "1"])
    assert status in (0, 1, 2)
    if status == 2:
        assert err.getvalue().startswith("adaptive-ctrl: error:")
    assert "Traceback" not in out.getvalue() + err.getvalue()
