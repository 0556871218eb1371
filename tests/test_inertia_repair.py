"""Vendor inertias just outside the physical set: repaired within a tolerance, refused beyond it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import InertiaError, ParameterError, RobotLoadError
from adaptive_ctrl.model.inertia import nearest_physical

_LIMIT = '<limit lower="-3" upper="3" effort="100" velocity="10"/>'


def two_link(tmp_path: Path, izz: float, *, rpy: str = "0 0 0", name: str = "two.urdf") -> Path:
    """A planar two-link arm; link2's Izz is given (Ixx + Iyy = 0.06 kg m^2)."""

    def link(link_name: str, z: float, origin_rpy: str = "0 0 0") -> str:
        return (
            f'<link name="{link_name}"><inertial><origin xyz="0.25 0 0" rpy="{origin_rpy}"/>'
            f'<mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.05" iyz="0" '
            f'izz="{z!r}"/></inertial></link>'
        )

    def joint(joint_name: str, parent: str, child: str, x: float) -> str:
        return (
            f'<joint name="{joint_name}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{x} 0 0" rpy="0.3 0 0"/><axis xyz="0 0 1"/>'
            f"{_LIMIT}</joint>"
        )

    path = tmp_path / name
    path.write_text(
        '<?xml version="1.0"?>\n<robot name="two">\n  <link name="base"/>\n  '
        + "\n  ".join(
            [
                link("link1", 0.05),
                link("link2", izz, rpy),
                joint("j1", "base", "link1", 0.0),
                joint("j2", "link1", "link2", 0.5),
            ]
        )
        + "\n</robot>\n"
    )
    return path


# Ixx + Iyy = 0.06: Izz 0.5 % and 20 % above it breaks the triangle inequality by that much.
SLIGHT = 0.06 * 1.005
FAR = 0.06 * 1.2


def test_slightly_non_physical_link_is_refused_with_its_miss(tmp_path):
    """Without repair_inertia, a 0.5 % miss is refused: by how much, and the tolerance to pass."""
    path = two_link(tmp_path, SLIGHT)
    with pytest.raises(InertiaError) as err:
        ac.load_arm(path)
    message = str(err.value)
    assert "link 'link2' (joint 'j2')" in message
    assert "Ixx + Iyy < Izz by 0.0003 kg m^2 (0.498 % of Izz)" in message
    assert "'link2' 0.219 %" in message  # the Frobenius distance to the nearest physical one
    assert "repair_inertia=0.005" in message and "check-urdf --repair 0.005" in message


def test_repair_moves_the_body_to_the_nearest_physical_inertia(tmp_path):
    """repair_inertia=0.01 moves link2 inside the set, keeps mass, CoM and axes, and reports it."""
    path = two_link(tmp_path, SLIGHT)
    raw = ac.load_arm(path, check_inertia=False)
    arm = ac.load_arm(path, repair_inertia=0.01)
    assert all(r.ok for r in arm.audit())
    (repair,) = arm.inertia_repairs
    assert (repair.link, repair.joint) == ("link2", "j2")
    before = np.asarray(raw.model.inertias[2].inertia)
    after = np.asarray(arm.model.inertias[2].inertia)
    np.testing.assert_allclose(after - before, repair.delta, atol=1e-15)
    assert repair.distance == pytest.approx(
        np.linalg.norm(after - before) / np.linalg.norm(before), rel=1e-9
    )
    assert 0.002 < repair.distance < 0.0025
    assert arm.model.inertias[2].mass == raw.model.inertias[2].mass
    np.testing.assert_array_equal(arm.model.inertias[2].lever, raw.model.inertias[2].lever)
    np.testing.assert_array_equal(arm.model.inertias[1].inertia, raw.model.inertias[1].inertia)
    # Nearest: no physical inertia with the same axes among seeded random ones is closer.
    moments = np.linalg.eigvalsh(before)
    rng = np.random.default_rng(0)
    candidates = np.sort(moments + rng.normal(scale=2e-4, size=(20000, 3)), axis=1)
    physical = candidates[candidates[:, 2] <= candidates[:, 0] + candidates[:, 1]]
    assert len(physical) > 1000
    closest = np.min(np.linalg.norm(physical - moments, axis=1))
    assert np.linalg.norm(after - before) <= closest
    # The repaired arm runs the controllers' physical set.
    model = ac.NonMinimalModel(arm)
    ac.PhysicalSet(model, model.select("all"))


def test_far_non_physical_link_is_refused_beyond_the_tolerance(tmp_path):
    """A 20 % miss stays refused with repair_inertia=0.01, which the message says it exceeds."""
    path = two_link(tmp_path, FAR)
    with pytest.raises(InertiaError) as err:
        ac.load_arm(path, repair_inertia=0.01)
    message = str(err.value)
    assert "Ixx + Iyy < Izz by 0.012 kg m^2 (16.7 % of Izz)" in message
    assert "'link2' 7.85 %, beyond repair_inertia=0.01" in message
    assert "not rounding" in message


@pytest.mark.parametrize("bad", [-0.1, math.nan, "a lot", True])
def test_bad_repair_tolerance_is_refused(tmp_path, bad):
    """repair_inertia must be a number >= 0."""
    with pytest.raises(RobotLoadError, match="repair_inertia must be a relative tolerance"):
        ac.load_arm(two_link(tmp_path, SLIGHT), repair_inertia=bad)


def test_check_urdf_repairs_and_writes_a_file_that_loads(tmp_path, capsys):
    """check-urdf --repair --out writes a URDF with the repaired bodies (in rotated frames)."""
    path = two_link(tmp_path, SLIGHT, rpy="0.4 -0.2 0.7")
    assert main(["check-urdf", str(path), "--samples", "1"]) == 1
    out = capsys.readouterr().out
    assert "triangle inequality" in out and "'link2' 0.219 %" in out
    fixed = tmp_path / "fixed.urdf"
    assert main(["check-urdf", str(path), "--samples", "1", "--repair", "--out", str(fixed)]) == 0
    out = capsys.readouterr().out
    assert "Inertia repairs (repair_inertia=0.01): 1" in out
    assert "link 'link2' (joint 'j2'): principal moments" in out and "moved by 0.219 %" in out
    assert "All checks passed." in out
    repaired = ac.load_arm(path, repair_inertia=0.01)
    reloaded = ac.load_arm(fixed)  # physical without any repair
    assert reloaded.inertia_repairs == ()
    np.testing.assert_allclose(
        reloaded.model.inertias[2].inertia, repaired.model.inertias[2].inertia, atol=1e-15
    )
    assert main(["check-urdf", str(fixed), "--samples", "1"]) == 0
    capsys.readouterr()


def test_check_urdf_out_needs_repair(tmp_path, capsys):
    """--out without --repair is refused (exit 2) before anything is written."""
    fixed = tmp_path / "fixed.urdf"
    assert main(["check-urdf", str(two_link(tmp_path, SLIGHT)), "--out", str(fixed)]) == 2
    assert "--out writes the repaired URDF: it needs --repair" in capsys.readouterr().err
    assert not fixed.exists()


def test_flat_link_refusal_speaks_of_the_link_and_the_fix(tmp_path):
    """A flat link (Izz = Ixx + Iyy) passes the audit; controller (a) names it and the fix."""
    path = two_link(tmp_path, 0.06)
    arm = ac.load_arm(path)
    model = ac.NonMinimalModel(arm)
    with pytest.raises(ParameterError) as err:
        ac.ObserverBacksteppingController(model, ac.Actuator.paper(2), adapted="all")
    message = str(err.value)
    assert "link 'link2' is flat (I_a = I_b + I_c" in message
    assert "smallest second moment" in message and "floor min_moment" in message
    assert "robot 'two'" in message and "repair_inertia=" in message
    assert "Sigma; not so for the bodies" not in message
    repaired = ac.load_arm(path, repair_inertia=1e-4)
    assert [r.link for r in repaired.inertia_repairs] == ["link2"]
    assert repaired.inertia_repairs[0].distance < 1e-5
    ac.ObserverBacksteppingController(
        ac.NonMinimalModel(repaired), ac.Actuator.paper(2), adapted="all"
    )


def test_a_finished_run_survives_its_reporting_step(tmp_path):
    """check_inertia=False and the gradient law: the run is returned, the one metric left out."""
    arm = ac.load_arm(two_link(tmp_path, FAR), check_inertia=False)
    actuator = ac.Actuator.paper(2)
    controller = ac.ObserverBacksteppingController(
        ac.NonMinimalModel(arm), actuator, adapted="all", adaptation="gradient"
    )
    with pytest.warns(UserWarning, match="first_nonphysical_time is left out"):
        result = ac.simulate(
            arm, actuator, controller, ac.PaperTrajectory(), duration=0.05, control_period=1e-3
        )
    assert len(result) == 51
    assert result.settings["adaptation"]["law"] == "gradient"
    assert "first_nonphysical_time" not in result.settings["adaptation"]


def test_nearest_physical_keeps_axes_and_refuses_nothing_to_scale():
    """A rotated tensor keeps its principal axes; an all-zero one has no nearest positive one."""
    rotation = pin.rpy.rpyToMatrix(0.3, -0.5, 1.1)
    inertia = rotation @ np.diag([1.0, 1.0, 2.012]) @ rotation.T
    repaired, distance = nearest_physical(inertia)
    np.testing.assert_allclose(
        rotation.T @ repaired @ rotation, np.diag(np.diag(rotation.T @ repaired @ rotation)),
        atol=1e-12,
    )  # fmt: skip
    moments = np.linalg.eigvalsh(repaired)
    assert moments[2] < moments[0] + moments[1]
    assert distance == pytest.approx(np.linalg.norm(repaired - inertia) / np.linalg.norm(inertia))
    assert nearest_physical(np.zeros((3, 3))) is None
