"""The notebooks are produced from their jupytext scripts, stored without outputs, and run
from top to bottom on a fresh checkout.

Each ``notebooks/NN_name.ipynb`` is made from ``notebooks/NN_name.py`` (a percent script):
``jupytext --update --to notebook notebooks/0*.py`` (see notebooks/README.md).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import jupytext
import nbformat
import pytest
from nbclient import NotebookClient

FOLDER = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(FOLDER.glob("*.ipynb"))
SCRIPTS = sorted(FOLDER.glob("*.py"))


def test_there_are_notebooks():
    assert [p.name[:2] for p in NOTEBOOKS] == ["01", "02", "03"]


def test_each_notebook_has_its_script_and_each_script_its_notebook():
    assert [p.stem for p in SCRIPTS] == [p.stem for p in NOTEBOOKS]


def _cells(nb: nbformat.NotebookNode) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source) for c in nb.cells]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_matches_its_script(path):
    # Cell by cell, kind and source: a notebook edited by hand, or a script edited without
    # producing the notebook again, fails here (the ids jupytext gives are left out).
    script = jupytext.read(path.with_suffix(".py"))
    notebook = nbformat.read(path, as_version=4)
    assert _cells(notebook) == _cells(script), (
        f"{path.name} is not {path.with_suffix('.py').name}: "
        "jupytext --update --to notebook notebooks/0*.py")
    assert notebook.metadata.get("kernelspec") == script.metadata.get("kernelspec")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path):
    # From the notebooks folder, as a user opens them; what they write there is ignored by
    # git (.gitignore) and removed afterwards.
    before = set(path.parent.iterdir())
    try:
        nb = nbformat.read(path, as_version=4)
        NotebookClient(nb, timeout=600, kernel_name="python3",
                       resources={"metadata": {"path": str(path.parent)}}).execute()
    finally:
        for p in set(path.parent.iterdir()) - before:
            shutil.rmtree(p) if p.is_dir() else p.unlink()
