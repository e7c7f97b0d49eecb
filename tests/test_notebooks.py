"""Every notebook runs, headless and in its short mode, as a test."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from drake_deepmpc import TEST_MODE_VARIABLE

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv(TEST_MODE_VARIABLE, "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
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
    client.execute()


def test_notebooks_exist():
    assert {p.name for p in NOTEBOOKS} >= {
        "01_paper_experiment.ipynb",
        "02_compose_your_own.ipynb",
    }
