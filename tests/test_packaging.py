"""The package installs as a wheel, with the bundled robots inside it."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
            str(ROOT),
        ],
        check=True,
    )
    (path,) = out.glob("adaptive_ctrl-*.whl")
    return path


def test_wheel_contains_the_bundled_robots(wheel):
    """The wheel ships robots/paper_2dof (URDF, robot.toml, README) inside the package."""
    names = set(zipfile.ZipFile(wheel).namelist())
    for file in ("paper_2dof.urdf", "robot.toml", "README.md"):
        assert f"adaptive_ctrl/robots/paper_2dof/{file}" in names


def test_installed_wheel_loads_the_paper_arm(wheel, tmp_path):
    """From a non-editable install (outside the source tree) load_arm('paper_2dof') works."""
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--no-deps",
            "-q",
            "--target",
            str(target),
            str(wheel),
        ],
        check=True,
    )
    code = (
        "import adaptive_ctrl, adaptive_ctrl.model.arm as a; "
        "arm = a.load_arm('paper_2dof'); "
        "print(adaptive_ctrl.__file__); print(arm.urdf_path); print(arm.n, arm.gravity[1])"
    )
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        check=True,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
    ).stdout.split("\n")
    assert out[0].startswith(str(target))
    assert out[1].startswith(str(target))
    assert out[2] == "2 -9.81"
