"""Every notebook runs top to bottom (quick mode), cleanly, and is stored without outputs."""

from __future__ import annotations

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
