"""The Python examples of the README and the guide run as written (shortened), here and as scripts.

The guide (docs/guide/*.md) holds what the README held; a block that continues another ("continuing
the Python API example") follows it on the same page.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The pages whose code blocks are run: the README, then the guide's pages by name.
PAGES = [README, *sorted((ROOT / "docs" / "guide").glob("*.md"))]


def _page_blocks() -> list[tuple[Path, str]]:
    """Every Python block of the pages, with its page, in page order and in order on each page."""
    return [
        (page, code)
        for page in PAGES
        for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.DOTALL)
    ]


def _python_blocks() -> list[str]:
    return [code for _, code in _page_blocks()]


#: For each Python block (found by a line of it): what it needs first (another block, by such a
#: line), the extras it needs, and the replacements that shorten its runs (each must be there).
SCRIPTS: dict[str, tuple[str | None, tuple[str, ...], tuple[tuple[str, str], ...]]] = {
    "model = ac.NonMinimalModel(arm)": (
        None,
        (),
        (("duration=10.0", "duration=0.3"), ("window=(5.0, 10.0)", "window=(0.1, 0.3)")),
    ),
    "from adaptive_ctrl import Study, paper_study": (
        None,
        ("meshcat",),
        (
            ('paper_study("a")', 'paper_study("a", duration=0.2)'),
            ('paper_study("b")', 'paper_study("b", duration=0.2)'),
            (
                "noise_sensitivity(seeds=[0, 1])",
                "noise_sensitivity(seeds=[0, 1], levels=[0.1], fault_sizes=[0.5], "
                "duration=0.2, fault_time=0.1)",
            ),
        ),
    ),
    "plant = ac.MujocoPlant(arm, actuator)": (
        None,
        ("mujoco",),
        (
            ("duration=2.0, plant=plant", "duration=0.2, plant=plant"),
            ("window=(1.0, 2.0)", "window=(0.1, 0.2)"),
        ),
    ),
    "from adaptive_ctrl.model import modified_urdf": (
        "model = ac.NonMinimalModel(arm)",
        (),
        (("plant=plant, duration=10.0", "plant=plant, duration=0.2"),),
    ),
    "report = margins(study": (
        None,
        (),
        (
            (
                'Study.from_toml("studies/panda_tracking.toml")',
                'Study.from_toml("studies/paper_a.toml").with_values({"duration": 0.2})',
            ),
            ('margins(study, executor="process")', 'margins(study, executor="process", steps=1)'),
        ),
    ),
    "faster = ac.BacksteppingGains.for_arm": (None, (), ()),
    "mujoco.MjModel": (
        None,
        ("mujoco",),
        (("range(5001)", "range(301)"), ("window=(2.0, 5.0)", "window=(0.1, 0.3)")),
    ),
    "def run(robot, loop, duration)": (None, (), ()),
    'baxter = ac.load_arm("baxter", lock_gripper=True)': (None, (), ()),
}


def _script(marker: str) -> str:
    """The block holding ``marker``, after the block it continues, with its runs shortened."""
    first, _, replacements = SCRIPTS[marker]
    code = _block_with(marker)
    for old, new in replacements:
        assert old in code, (marker, old)
        code = code.replace(old, new)
    return code if first is None else _script(first) + "\n" + code


def test_every_python_block_has_a_script():
    """Each Python block of the pages is one of SCRIPTS, so that each runs as a script below."""
    blocks = _python_blocks()
    assert len(PAGES) > 10 and len(blocks) == len(SCRIPTS) == 9
    assert sorted(blocks) == sorted(_block_with(marker) for marker in SCRIPTS)


@pytest.mark.parametrize("marker", [m for m, (first, _, _) in SCRIPTS.items() if first])
def test_a_continued_block_comes_first_on_the_same_page(marker):
    """A block that continues another stands after it on one page, as a reader meets them."""
    first = SCRIPTS[marker][0]
    assert first is not None
    blocks = _page_blocks()
    (i,) = [k for k, (_, code) in enumerate(blocks) if marker in code]
    (j,) = [k for k, (_, code) in enumerate(blocks) if first in code]
    assert blocks[j][0] == blocks[i][0] and j < i, (blocks[i][0].name, blocks[j][0].name)


@pytest.mark.parametrize("marker", list(SCRIPTS))
def test_each_python_block_runs_as_a_script(marker, tmp_path):
    """Saved as a file and run by Python in a folder of its own (process pools included)."""
    for extra in SCRIPTS[marker][1]:
        pytest.importorskip(extra)
    script = tmp_path / "example.py"
    script.write_text(_script(marker))
    (tmp_path / "studies").symlink_to(ROOT / "studies")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if marker.startswith("from adaptive_ctrl import Study"):
        assert proc.stdout.count("Final theta_hat") == 1  # the table printed once
        assert (tmp_path / "fig2.png").is_file() and (tmp_path / "replay_a.html").is_file()
        assert len(list((tmp_path / "results" / "noise" / "runs").glob("*.json"))) == 4


def test_api_example_runs():
    """The Python API block (the API in ten lines) runs and prints metrics."""
    code = _block_with("model = ac.NonMinimalModel(arm)")
    assert "duration=10.0" in code
    code = code.replace("duration=10.0", "duration=0.3").replace(
        "window=(5.0, 10.0)", "window=(0.1, 0.3)"
    )
    namespace: dict = {}
    exec(compile(code, "python-api.md", "exec"), namespace)
    assert abs(namespace["result"].t[-1] - 0.3) < 1e-12


def test_the_quick_start_is_two_commands():
    """The quick start block holds exactly the two commands, and the Makefile has both targets."""
    text = README.read_text()
    block = text.split("## Quick start", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == ["make demo", "make test"]
    makefile = (README.parent / "Makefile").read_text()
    assert "\ndemo:" in makefile and "\ntest:" in makefile
    assert "adaptive-ctrl reproduce" in makefile


def _block_with(text: str) -> str:
    (block,) = [code for code in _python_blocks() if text in code]
    return block


def test_the_mujoco_loop_example_runs():
    """The MuJoCo block of 'Running on another simulator or a robot' (plants.md) runs and tracks."""
    pytest.importorskip("mujoco")
    code = _block_with("mujoco.MjModel")
    assert "range(5001)" in code and "window=(2.0, 5.0)" in code
    code = code.replace("range(5001)", "range(501)").replace(
        "window=(2.0, 5.0)", "window=(0.3, 0.5)"
    )
    namespace: dict = {}
    exec(compile(code, "plants.md", "exec"), namespace)
    result = namespace["result"]
    assert len(result) == 501 and result.settings["mode"] == "external"
    assert result.metrics(window=(0.3, 0.5))["max_e_q_norm"] < result.metrics()["max_e_q_norm"]


class _PlantRobot:
    """A robot stand-in: the package's plant, advanced one control period per write."""

    def __init__(self, arm, actuator, x0, period):
        import adaptive_ctrl as ac

        self.plant = ac.Plant(arm, actuator)
        self.x = np.array(x0, dtype=float)
        self.n = arm.n
        self.period = period
        self.writes: list[np.ndarray] = []

    def read(self):
        return self.x[: self.n].copy(), self.x[self.n : 2 * self.n].copy()

    def write(self, u):
        self.writes.append(np.array(u))
        self.x = self.plant.rk4_applied(0.0, self.x, np.asarray(u, dtype=float), self.period, 1)


def test_the_hardware_loop_sketch_runs_on_a_stand_in_robot():
    """The clock-and-watchdog sketch runs 0.2 s on a plant stand-in and ends on the hold."""
    import adaptive_ctrl as ac

    namespace: dict = {}
    exec(compile(_block_with("def run(robot, loop, duration)"), "plants.md", "exec"), namespace)
    arm = ac.load_arm("paper_2dof")
    actuator = ac.Actuator.paper()
    controller = ac.PDGravity(ac.NonMinimalModel(arm), actuator, 100.0, 20.0)
    trajectory = ac.PaperTrajectory()
    # A budget of 1000 periods: the watchdog must not trip on this machine's load.
    loop = ac.ControlLoop(controller, trajectory, rate=1000.0, max_overrun=1000.0)
    q0, q0_dot = trajectory.evaluate(0.0, 1)
    robot = _PlantRobot(arm, actuator, np.concatenate((q0, q0_dot, np.zeros(2))), loop.period)
    result = namespace["run"](robot, loop, 0.2)
    assert loop.fault is None and len(result) >= 2
    assert np.all(np.diff(result.t) > 0) and result.t[-1] <= 0.2
    assert len(robot.writes) == len(result) + 1
    np.testing.assert_array_equal(robot.writes[-1], loop.hold)
    np.testing.assert_array_equal(np.array(robot.writes[:-1]), result.u)


def test_the_mujoco_example_runs():
    """The MuJoCo block builds a MujocoPlant, runs (shortened) and names its actuator path."""
    import pytest

    pytest.importorskip("mujoco")
    (code,) = [block for block in _python_blocks() if "MujocoPlant" in block]
    assert "duration=2.0, plant=plant" in code
    code = code.replace("duration=2.0, plant=plant", "duration=0.2, plant=plant").replace(
        "window=(1.0, 2.0)", "window=(0.1, 0.2)"
    )
    namespace: dict = {}
    exec(compile(code, "plants.md", "exec"), namespace)
    assert namespace["result"].settings["plant"]["kind"] == "mujoco"
    assert namespace["result"].settings["plant"]["actuation"] == "filter"
    assert namespace["table"].model.geom("table").id >= 0
