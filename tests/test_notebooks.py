"""Every notebook runs as committed, as a reader runs it (the same grids,
values and steps, figures drawn by the inline backend): no cell raises, and
neither a cell's stderr nor the kernel's own, its shutdown included, holds a
traceback."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


def _stderr_outputs(notebook):
    return [
        output.text
        for cell in notebook.cells
        if cell.cell_type == "code"
        for output in cell.outputs
        if output.output_type == "stream" and output.name == "stderr"
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_as_committed(path, tmp_path, monkeypatch, capfd):
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the reader's inline figures
    notebook = nbformat.read(path, as_version=4)
    assert not any(
        cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"
    ), f"{path.name} is committed with outputs; clear them"
    client = NotebookClient(
        notebook,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": str(tmp_path)}},
    )
    client.execute()  # raises CellExecutionError for a cell that raises
    for text in _stderr_outputs(notebook):
        assert "Traceback" not in text, text
    # The kernel's process and its children (a worker process) write to this
    # process's stderr, which capfd holds: a traceback at shutdown lands here.
    kernel_stderr = capfd.readouterr().err
    assert "Traceback" not in kernel_stderr, kernel_stderr


def test_notebooks_exist():
    assert {p.name for p in NOTEBOOKS} >= {
        "01_paper_experiment.ipynb",
        "02_compose_your_own.ipynb",
    }
