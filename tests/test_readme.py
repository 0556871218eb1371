"""The README's Python examples run as written (shortened runs)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


def test_api_example_runs():
    """The first Python block (the API in ten lines) runs and prints metrics."""
    code = _python_blocks()[0]
    assert "duration=10.0" in code
    code = code.replace("duration=10.0", "duration=0.3").replace(
        "window=(5.0, 10.0)", "window=(0.1, 0.3)"
    )
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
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
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["result"].settings["plant"]["kind"] == "mujoco"
    assert namespace["result"].settings["plant"]["actuation"] == "filter"
    assert namespace["table"].model.geom("table").id >= 0
