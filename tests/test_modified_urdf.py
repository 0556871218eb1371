"""modified_urdf and modify-urdf: copies of a URDF for a plant that differs from the model."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import RobotLoadError, ShapeError, UnsupportedJointError
from adaptive_ctrl.model.arm import load_arm, modified_urdf

_FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def _bodies(arm):
    """(mass, lever, rotational inertia about the CoM) of every moving body."""
    return [
        (float(i.mass), np.array(i.lever), np.array(i.inertia))
        for i in list(arm.model.inertias)[1:]
    ]


@pytest.mark.parametrize("source", ["paper_2dof", "ur5"])
def test_mass_scale_scales_every_mass_and_inertia_and_keeps_the_kinematics(source, tmp_path):
    """With mass_scale s every body has s times the mass and inertia, the same CoM and joints."""
    nominal = load_arm(source)
    s = float(np.random.default_rng(7).uniform(0.5, 2.0))
    copy = load_arm(modified_urdf(source, mass_scale=s, out=tmp_path / "s.urdf"))
    assert copy.joint_names == nominal.joint_names
    for j in range(1, nominal.model.njoints):
        assert copy.model.jointPlacements[j].isApprox(nominal.model.jointPlacements[j])
    np.testing.assert_array_equal(copy.lower, nominal.lower)
    np.testing.assert_array_equal(copy.effort_limit, nominal.effort_limit)
    for (m, c, inertia), (m0, c0, inertia0) in zip(_bodies(copy), _bodies(nominal), strict=True):
        assert m == pytest.approx(s * m0, rel=1e-12)
        np.testing.assert_allclose(c, c0, atol=1e-12)
        np.testing.assert_allclose(inertia, s * inertia0, rtol=1e-9, atol=1e-12)


def test_keep_inertia_changes_only_the_masses(tmp_path):
    """scale_inertia=False scales the masses and leaves the inertia about each CoM as it was."""
    nominal = load_arm("paper_2dof")
    path = modified_urdf("paper_2dof", mass_scale=1.2, scale_inertia=False, out=tmp_path / "m.urdf")
    copy = load_arm(path, gravity=nominal.gravity)
    for (m, c, inertia), (m0, c0, inertia0) in zip(_bodies(copy), _bodies(nominal), strict=True):
        assert m == pytest.approx(1.2 * m0, rel=1e-12)
        np.testing.assert_allclose(c, c0, atol=1e-12)
        np.testing.assert_allclose(inertia, inertia0, atol=1e-12)


def test_link_mass_scale_changes_that_link_only(tmp_path):
    """A factor for one link multiplies its body's mass; the other bodies keep theirs."""
    nominal = load_arm("paper_2dof")
    path = modified_urdf(
        "paper_2dof", mass_scale=1.1, link_mass_scale={"link2": 2.0}, out=tmp_path / "l.urdf"
    )
    masses = [b[0] for b in _bodies(load_arm(path))]
    expected = [1.1 * b[0] * (2.0 if name == "link2" else 1.0) for b, name in
                zip(_bodies(nominal), nominal.body_names, strict=True)]  # fmt: skip
    np.testing.assert_allclose(masses, expected, rtol=1e-12)


def test_payload_adds_its_spatial_inertia_to_the_link(tmp_path):
    """The payload link's inertia is merged into the named link's body (Pinocchio's sum)."""
    rng = np.random.default_rng(3)
    mass = float(rng.uniform(0.1, 2.0))
    com = rng.uniform(-0.2, 0.2, 3)
    moments = rng.uniform(0.001, 0.01, 3)
    nominal = load_arm("paper_2dof")
    path = modified_urdf(
        "paper_2dof", payload=("link2", mass, com, moments), out=tmp_path / "p.urdf"
    )
    copy = load_arm(path, gravity=nominal.gravity)
    j = copy.model.getJointId("elbow")
    expected = nominal.model.inertias[j] + pin.Inertia(mass, com, np.diag(moments))
    assert copy.model.inertias[j].isApprox(expected, 1e-12)
    assert copy.model.inertias[1].isApprox(nominal.model.inertias[1], 1e-12)
    assert copy.joint_names == nominal.joint_names


def test_copy_keeps_what_it_does_not_change(tmp_path):
    """Mimic tags, transmissions, comments and unknown elements survive the copy."""
    source = tmp_path / "arm.urdf"
    source.write_text(
        '<?xml version="1.0"?>\n<!-- a comment to keep -->\n<robot name="arm">\n'
        '<link name="base"/>\n'
        '<link name="l1"><inertial><mass value="1"/>'
        '<inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.05"/></inertial></link>\n'
        '<link name="l2"><inertial><mass value="2"/>'
        '<inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.05"/></inertial></link>\n'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>\n'
        '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>'
        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
        '<mimic joint="j1" multiplier="2"/></joint>\n'
        '<transmission name="t1"><type>SimpleTransmission</type></transmission>\n'
        '<gazebo reference="l1"><material>Gazebo/Blue</material></gazebo>\n</robot>\n'
    )
    out = modified_urdf(source, mass_scale=3.0, out=tmp_path / "copy.urdf")
    text = out.read_text()
    for kept in ("a comment to keep", 'multiplier="2"', "SimpleTransmission", "Gazebo/Blue"):
        assert kept in text
    with pytest.raises(UnsupportedJointError, match="joint 'j2'.*mimics joint 'j1'"):
        load_arm(out)
    copy = load_arm(out, locked_joints=["j2"])
    assert copy.model.inertias[1].mass == pytest.approx(3.0 * (1.0 + 2.0))  # l2 welded to l1


def test_meshes_of_the_copy_resolve_from_any_folder(tmp_path):
    """The panda's copy in another folder finds every mesh without package folders."""
    panda = load_arm("panda")
    full = pin.buildModelFromUrdf(str(panda.urdf_path))
    dirs = [str(p) for p in panda.package_dirs]
    meshes = [
        o.meshPath
        for o in pin.buildGeomFromUrdf(
            full, str(panda.urdf_path), pin.GeometryType.VISUAL, package_dirs=dirs
        ).geometryObjects
    ]
    out = modified_urdf("panda", link_mass_scale={"panda_link7": 2.0}, out=tmp_path / "p.urdf")
    copy_full = pin.buildModelFromUrdf(str(out))
    copied = pin.buildGeomFromUrdf(copy_full, str(out), pin.GeometryType.VISUAL)
    assert [Path(o.meshPath).resolve() for o in copied.geometryObjects] == [
        Path(m).resolve() for m in meshes
    ]
    copy = load_arm(out, locked_joints=_FINGERS)
    assert copy.n == panda.n == 7
    from adaptive_ctrl.viz.scene import _urdf_geometry

    assert _urdf_geometry(copy)[1].ngeoms == len(meshes)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"mass_scale": 0.0}, RobotLoadError, "mass_scale must be a positive finite number"),
        ({"mass_scale": float("nan")}, RobotLoadError, "mass_scale must be a positive finite"),
        ({"link_mass_scale": {"arm": 2.0}}, RobotLoadError, r"'arm' is not a link.*'link1'"),
        ({"link_mass_scale": {"tip": 2.0}}, RobotLoadError, r"link 'tip' \(line \d+ of .*no <"),
        ({"link_mass_scale": {"link1": -1}}, RobotLoadError, r"link_mass_scale\['link1'\] must"),
        ({"payload": ("ghost", 1.0)}, RobotLoadError, r"'ghost' is not a link.*'link2'"),
        ({"payload": ("link2", -1.0)}, RobotLoadError, "payload mass .* positive finite"),
        ({"payload": ("link2",)}, RobotLoadError, r"payload must be \(link, mass\)"),
        ({"payload": "link2"}, RobotLoadError, r"payload must be \(link, mass\)"),
        ({"payload": ("link2", 1.0, (0, 0))}, ShapeError, "payload com must be 3 finite"),
        ({"payload": ("link2", 1.0, None, [[1, 2], [3, 4]])}, ShapeError, "payload inertia"),
        ({"payload": ("link2", 1.0, None, (1.0, -1.0, 1.0))}, ShapeError, "semi-definite"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs, error, message, tmp_path):
    """A bad factor, link or payload names the argument and what is allowed; nothing is written."""
    out = tmp_path / "bad.urdf"
    with pytest.raises(error, match=message):
        modified_urdf("paper_2dof", out=out, **kwargs)
    assert not out.exists()


def test_bad_outputs_are_refused(tmp_path):
    """The source itself, a folder or a file in a missing folder is refused; the source stays."""
    source = modified_urdf("paper_2dof", out=tmp_path / "a.urdf")
    before = source.read_bytes()
    with pytest.raises(RobotLoadError, match="is the source URDF itself"):
        modified_urdf(source, mass_scale=2.0, out=source)
    assert source.read_bytes() == before
    with pytest.raises(RobotLoadError, match="it is a folder"):
        modified_urdf(source, out=tmp_path)
    with pytest.raises(RobotLoadError, match="does not exist; create it first"):
        modified_urdf(source, out=tmp_path / "missing" / "b.urdf")
    with pytest.raises(RobotLoadError, match="does not exist"):
        modified_urdf(tmp_path / "nope.urdf", out=tmp_path / "c.urdf")


def test_modify_urdf_command_writes_the_copy_and_lists_the_masses(tmp_path, capsys):
    """modify-urdf writes what modified_urdf writes and prints each link's new mass."""
    out = tmp_path / "cli.urdf"
    args = ["--mass-scale", "1.5", "--link-mass-scale", "link2=2", "--payload", "link2", "0.25"]
    status = main(["modify-urdf", "paper_2dof", *args, "--out", str(out)])
    printed = capsys.readouterr().out
    assert status == 0
    same = modified_urdf(
        "paper_2dof",
        mass_scale=1.5,
        link_mass_scale={"link2": 2.0},
        payload=("link2", 0.25),
        out=tmp_path / "py.urdf",
    )
    assert out.read_text() == same.read_text()
    assert "link2: 3 kg" in printed and "link2_payload: 0.25 kg" in printed


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--mass-scale", "-2"], "mass_scale must be a positive finite number"),
        (["--link-mass-scale", "link2"], "expected LINK=FACTOR"),
        (["--payload-com", "0", "0", "1"], "need --payload LINK MASS"),
        (["--payload", "link2", "heavy"], "payload mass .* got 'heavy'"),
    ],
)
def test_modify_urdf_command_refuses_bad_values_in_one_line(args, message, tmp_path, capsys):
    """A bad value exits 2 with one 'adaptive-ctrl: error:' line and writes nothing."""
    out = tmp_path / "x.urdf"
    assert main(["modify-urdf", "paper_2dof", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("adaptive-ctrl: error:") and err.count("\n") == 1
    assert re.search(message, err)
    assert not out.exists()


def test_controller_a_adapts_toward_the_plant_that_differs_from_its_model(tmp_path):
    """The plant's masses are 20 % above the model's: (a) tracks, and its estimates reach them.

    The study identify_paper (controller (a), exciting Fourier reference, masses adapted) runs
    with ``plant.urdf`` set to a copy of the paper's URDF with both link masses x 1.2 (the
    inertia about each CoM kept, so that the truth is within the adapted parameters), while the
    controller keeps the nominal model (1 kg each). The estimates start at (1.5, 1.3) kg. The
    run's ``theta_true`` is the plant's, not the model's.
    """
    from adaptive_ctrl.studies import Study

    study = Study.from_toml(Path(__file__).resolve().parents[1] / "studies/identify_paper.toml")
    heavy = modified_urdf(
        "paper_2dof", mass_scale=1.2, scale_inertia=False, out=tmp_path / "h.urdf"
    )
    result = study.with_values({"plant.urdf": str(heavy), "duration": 5.0}).run()
    assert result.settings["plant"]["urdf"] == str(Path(heavy).resolve())
    plant_arm = load_arm(heavy, gravity=load_arm("paper_2dof").gravity)
    truth = np.array([b[0] for b in _bodies(plant_arm)])
    nominal = np.array([b[0] for b in _bodies(load_arm("paper_2dof"))])
    np.testing.assert_allclose(truth, 1.2 * nominal, rtol=1e-12)
    np.testing.assert_allclose(list(result.settings["theta_true"].values()), truth, rtol=1e-12)
    theta = result.signals["theta_hat"]
    start, end = np.abs(theta[0] - truth), np.abs(theta[-1] - truth)
    assert np.linalg.norm(end) < 0.25 * np.linalg.norm(start)
    assert np.all(end < 0.05 * truth)
    assert np.all(end < np.abs(theta[-1] - nominal))  # nearer the plant than the model
    late = result.t >= 2.5
    assert np.max(np.linalg.norm(result.e_q[late], axis=1)) < 1e-3


def test_a_plant_urdf_with_other_joints_is_refused(tmp_path):
    """plant.urdf must have the robot's joints; the error names the key and both joint lists."""
    from adaptive_ctrl.exceptions import StudyError
    from adaptive_ctrl.studies import Study

    study = Study.from_toml(Path(__file__).resolve().parents[1] / "studies/identify_paper.toml")
    other = modified_urdf("ur5", mass_scale=1.1, out=tmp_path / "ur5.urdf")
    with pytest.raises(StudyError, match=r"^plant\.urdf: .* has the joints \[.*must have"):
        study.with_values({"plant.urdf": str(other)}).build()


def test_the_guides_example_runs(tmp_path, monkeypatch):
    """The block 'A plant that differs from the model' runs after the API example (0.2 s).

    Both are on the guide's Python API page, the API example first.
    """
    blocks = re.findall(
        r"```python\n(.*?)```",
        (Path(__file__).resolve().parents[1] / "docs" / "guide" / "python-api.md").read_text(),
        flags=re.DOTALL,
    )
    (block,) = [code for code in blocks if "modified_urdf(" in code]
    assert "duration=10.0" in blocks[0] and "duration=10.0" in block
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    api = blocks[0].replace("duration=10.0", "duration=0.2").replace("(5.0, 10.0)", "(0.1, 0.2)")
    exec(compile(api, "python-api.md", "exec"), namespace)
    exec(
        compile(block.replace("duration=10.0", "duration=0.2"), "python-api.md", "exec"), namespace
    )
    assert namespace["plant"].arm.model.inertias[1].mass == pytest.approx(1.2)
    assert namespace["arm"].model.inertias[1].mass == pytest.approx(1.0)
    assert abs(namespace["result"].t[-1] - 0.2) < 1e-12
