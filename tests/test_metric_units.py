"""Metrics that say what they measure: products of inertia, units per joint, divergence status."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import adaptive_ctrl as ac
from adaptive_ctrl import cli
from adaptive_ctrl.cli import main
from adaptive_ctrl.exceptions import SimulationDiverged
from adaptive_ctrl.model import error_scales
from adaptive_ctrl.studies import any_arm_study, parameter_metrics

_LIMIT = '<limit lower="-0.5" upper="0.5" effort="100" velocity="5"/>'


def test_products_of_inertia_are_relative_to_their_body():
    """A product with true value 0 is divided by its body's largest moment, not by 1e-12."""
    names = ["l1.mass", "l1.Ixx", "l1.Ixy", "l1.Iyy", "l1.Izz", "l2.Ixz"]
    true = np.array([2.0, 0.01, 0.0, 0.05, 0.03, 0.0])
    scales, bases = error_scales(names, true)
    np.testing.assert_array_equal(scales, [2.0, 0.01, 0.05, 0.05, 0.03, 1.0])
    assert bases == [
        "true value", "true value", "l1.Iyy", "true value", "true value", "absolute [kg m^2]",
    ]  # fmt: skip


def test_parameter_metrics_of_every_inertia_stay_meaningful():
    """studies/any_arm.toml adapts all of kinova's inertias: no error of 4.6e5 from a 0 product."""
    study = ac.Study.from_toml(Path(__file__).resolve().parents[1] / "studies" / "any_arm.toml")
    metrics = parameter_metrics(study.run())
    assert metrics is not None
    entries = metrics["parameters"]
    product = entries["j2s6s200_link_2.Ixy"]
    assert product["true"] == 0.0 and product["final"] != 0.0
    assert product["relative_to"] == "j2s6s200_link_2.Izz"
    assert product["scale"] == entries["j2s6s200_link_2.Izz"]["true"]
    assert entries["j2s6s200_link_2.mass"]["relative_to"] == "true value"
    # Every estimate starts 20 % too large: the largest error is one of those, not a product.
    assert 0.1 < metrics["max_relative_error"] < 1.0


def _slider(tmp_path: Path) -> Path:
    """A turning joint carrying a sliding one: rad and m in one arm."""
    inertial = (
        '<inertial><origin xyz="0 0 0.1"/><mass value="{m}"/><inertia ixx="{i}" ixy="0" '
        'ixz="0" iyy="{i}" iyz="0" izz="{h}"/></inertial>'
    )
    path = tmp_path / "slider.urdf"
    path.write_text(
        '<?xml version="1.0"?>\n<robot name="slider">\n  <link name="base"/>\n'
        f'  <link name="turn">{inertial.format(m=2.0, i=0.02, h=0.01)}</link>\n'
        f'  <link name="slide">{inertial.format(m=1.0, i=0.01, h=0.005)}</link>\n'
        '  <joint name="j1" type="revolute"><parent link="base"/><child link="turn"/>'
        f'<axis xyz="0 0 1"/>{_LIMIT}</joint>\n'
        '  <joint name="j2" type="prismatic"><parent link="turn"/><child link="slide"/>'
        f'<origin xyz="0.2 0 0"/><axis xyz="1 0 0"/>{_LIMIT}</joint>\n</robot>\n'
    )
    return path


def test_tracking_errors_are_given_per_unit_on_a_prismatic_arm(tmp_path, capsys):
    """`run` prints and writes ||e_q|| over the revolute joints [rad] and the prismatic ones [m]."""
    assert ac.load_arm(_slider(tmp_path)).joint_units == ("rad", "m")
    assert ac.load_arm("paper_2dof").joint_units == ("rad", "rad")
    spec = any_arm_study("x", duration=0.3).to_dict()
    spec["robot"] = {"source": str(_slider(tmp_path))}
    spec["outputs"] = {"windows": [[0.0, 0.3]], "figures": False, "replay": False}
    path = tmp_path / "slider.toml"
    path.write_text(ac.Study.from_dict(spec).to_toml())
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    document = json.loads((out / "metrics.json").read_text())
    window = document["[0, 0.3] s"]
    assert window["e_q_unit"] == "rad and m"
    by_unit = window["e_q_by_unit"]
    assert set(by_unit) == {"rad", "m"}
    rms = window["rms_e_q"]
    assert by_unit["rad"]["rms_e_q_norm"] == pytest.approx(rms[0])
    assert by_unit["m"]["rms_e_q_norm"] == pytest.approx(rms[1])
    line = next(row for row in printed.splitlines() if "RMS tracking error" in row)
    assert f"RMS tracking error {by_unit['rad']['rms_e_q_norm']:.3e} rad, " in line
    assert f"{by_unit['m']['rms_e_q_norm']:.3e} m, max" in line
    table = (out / "metrics.md").read_text()
    assert "RMS ‖e_q‖ [rad] | RMS ‖e_q‖ [m] | max ‖e_q‖ [rad] | max ‖e_q‖ [m]" in table


def test_a_divergence_exits_1_from_every_command(monkeypatch, capsys):
    """A run that diverges is not bad input: status 1 (docs/guide/errors.md), not 2."""

    def diverge(args):
        raise SimulationDiverged("q_dot is not finite at t = 0.1 s", time=0.1, signal="q_dot")

    monkeypatch.setattr(cli, "_reproduce", diverge)
    assert main(["reproduce", "--out", "unused"]) == 1
    assert "adaptive-ctrl: the run diverged: q_dot is not finite" in capsys.readouterr().err
