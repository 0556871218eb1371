"""Every notebook runs top to bottom (quick mode), cleanly, and is stored without outputs."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_the_six_notebooks_are_there():
    """The paper reproduction, Panda, noise, any-arm, identification and external-loop ones."""
    assert [p.name for p in NOTEBOOKS] == [
        "01_paper_reproduction.ipynb",
        "02_panda_tracking.ipynb",
        "03_noise_sensitivity.ipynb",
        "04_any_arm.ipynb",
        "05_identification.ipynb",
        "06_external_loop.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_stored_without_outputs(path):
    """No outputs and no execution counts are committed; the kernel is python3."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, cell.source[:60]
    assert nb.metadata.kernelspec.name == "python3"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    """Executed with this interpreter's kernel in quick mode: no error, no stderr, figures drawn."""
    monkeypatch.setenv("ADAPTIVE_CTRL_QUICK", "1")
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.prefix)"))
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=300,
        resources={"metadata": {"path": str(path.parent)}},
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]
    stderr = [out.text for out in outputs if out.output_type == "stream" and out.name == "stderr"]
    assert stderr == []
    images = [out for out in outputs if "image/png" in out.get("data", {})]
    assert len(images) >= 2
    assert nb.cells[-1].outputs[0].text.strip() == sys.prefix  # the kernel runs in this venv


def _requirement_names(specs: list[str]) -> set[str]:
    return {
        re.split(r"[<>=!~;\[ ]", spec, maxsplit=1)[0].lower().replace("_", "-") for spec in specs
    }


def test_the_notebooks_extra_installs_what_nbconvert_and_the_notebooks_need():
    """`pip install -e ".[notebooks]"`: nbconvert, a kernel, and every library a notebook uses."""
    import ast
    import importlib.metadata
    import json
    import tomllib

    project = tomllib.loads((NOTEBOOKS[0].parents[1] / "pyproject.toml").read_text())["project"]
    extra = _requirement_names(project["optional-dependencies"]["notebooks"])
    installed = _requirement_names(project["dependencies"]) | extra
    assert {"nbconvert", "ipykernel"} <= extra
    assert extra <= _requirement_names(project["optional-dependencies"]["dev"])
    distributions = importlib.metadata.packages_distributions()
    needed: dict[str, str] = {}
    for path in NOTEBOOKS:
        cells = json.loads(path.read_text())["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        code = re.sub(r"^[%!].*$", "", code, flags=re.MULTILINE)  # IPython's magics
        for node in ast.walk(ast.parse(code)):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module]
            else:
                continue
            for module in modules:
                top = module.split(".")[0]
                if top not in sys.stdlib_module_names and top != "adaptive_ctrl":
                    needed[top] = path.name
        if "export_html" in code:  # the replay: the viewer extra's meshcat
            needed["meshcat"] = path.name
    assert {"mujoco", "numpy", "meshcat"} <= set(needed)
    for module, notebook in needed.items():
        # Pinocchio's wheel (pin) installs the module through a .pth file, unmapped.
        names = _requirement_names(
            distributions.get(module, [{"pinocchio": "pin"}.get(module, module)])
        )
        assert names & installed, f"{notebook} imports {module}, which no requirement installs"
