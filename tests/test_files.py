"""The package's one file writer: atomic, never through a planted link, and cleaning up after -9."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

import adaptive_ctrl
from adaptive_ctrl.model.arm import modified_urdf
from adaptive_ctrl.sim.results import Result

ROOT = Path(adaptive_ctrl.__file__).resolve().parents[1]  # the package under test


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    victim.chmod(0o600)
    return victim


def _untouched(victim: Path) -> None:
    assert victim.read_text() == "precious"
    assert victim.stat().st_mode & 0o777 == 0o600


def _tiny_result() -> Result:
    t = np.linspace(0.0, 1.0, 21)
    q = np.column_stack([np.sin(t), np.cos(t)])
    zeros = np.zeros_like(q)
    return Result(
        t=t,
        q=q,
        q_dot=zeros,
        tau=zeros,
        u=zeros,
        q_d=q,
        q_d_dot=zeros,
        q_d_ddot=zeros,
        meas_q=q,
        meas_q_dot=zeros,
        signals={},
        arm_name="paper_2dof",
    )


def test_the_replay_does_not_follow_a_link_planted_at_its_old_temporary_name(tmp_path):
    """``.replay.html.<pid>.tmp`` linked to another file: the file keeps its text and mode."""
    from adaptive_ctrl.cli import _save_replay

    victim = _victim(tmp_path)
    (tmp_path / f".replay.html.{os.getpid()}.tmp").symlink_to(victim)
    path = _save_replay(_tiny_result(), tmp_path / "replay.html", "run")
    assert path == tmp_path / "replay.html"
    _untouched(victim)
    assert not path.is_symlink() and path.read_text().startswith("<!DOCTYPE html>")


def test_a_modified_urdf_does_not_follow_a_link_planted_at_its_old_temporary_name(tmp_path):
    victim = _victim(tmp_path)
    (tmp_path / f".arm.urdf.{os.getpid()}.tmp").symlink_to(victim)
    out = modified_urdf("paper_2dof", out=tmp_path / "arm.urdf", mass_scale=2.0)
    _untouched(victim)
    assert not out.is_symlink() and "<robot" in out.read_text()


_SLOW_SAVE = """
import sys, time
try:
    from adaptive_ctrl._files import write_atomically
except ImportError:  # where the writer lived before the package had one module for it
    from adaptive_ctrl.sim.results import write_atomically

def write(fh):
    fh.write(b"half of a file")
    fh.flush()
    print("writing", flush=True)
    time.sleep(120)

write_atomically(sys.argv[1], write)
"""

_SAVE = """
import sys
try:
    from adaptive_ctrl._files import write_atomically
except ImportError:  # where the writer lived before the package had one module for it
    from adaptive_ctrl.sim.results import write_atomically

write_atomically(sys.argv[1], lambda fh: fh.write(b"whole"))
"""


def _python(code: str, *args: str, **kwargs: object) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args], env=env, text=True, stdout=subprocess.PIPE, **kwargs
    )


def test_the_temporary_file_of_a_save_killed_with_minus_9_is_removed_by_the_next_save(tmp_path):
    """A dead writer's temporary file goes; a live writer's, and a link of that name, stay."""
    slow = _python(_SLOW_SAVE, str(tmp_path / "run.npz"))
    assert slow.stdout is not None and slow.stdout.readline() == "writing\n"
    os.kill(slow.pid, signal.SIGKILL)
    slow.wait(timeout=10)
    slow.stdout.close()
    (stale,) = [p for p in tmp_path.iterdir() if p.name.startswith(".run.npz.")]
    assert stale.read_bytes() == b"half of a file" and not (tmp_path / "run.npz").exists()
    # Of the same pattern: one of a running process (this one), one a link to another file.
    alive = tmp_path / f".log.txt.{os.getpid()}.abcd1234.tmp"
    alive.write_bytes(b"in progress")
    os.utime(alive, (0, 0))
    victim = _victim(tmp_path)
    link = tmp_path / f".other.txt.{slow.pid}.abcd1234.tmp"
    link.symlink_to(victim)

    save = _python(_SAVE, str(tmp_path / "next.txt"))
    assert save.wait(timeout=60) == 0
    save.stdout.close()  # type: ignore[union-attr]
    assert (tmp_path / "next.txt").read_bytes() == b"whole"
    assert not stale.exists()
    assert alive.read_bytes() == b"in progress"
    assert link.is_symlink()
    _untouched(victim)
