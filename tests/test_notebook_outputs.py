"""Notebooks are committed without outputs or execution counts (strip with tools/strip_notebooks.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted(p for p in (ROOT / "notebooks").rglob("*.ipynb") if ".ipynb_checkpoints" not in p.parts)


def dirty_cells(path: Path) -> list[str]:
    """Descriptions of the code cells of a notebook that carry outputs or an execution count."""
    nb = nbformat.read(path, as_version=4)
    out = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        if cell.get("outputs"):
            out.append(f"cell {i}: {len(cell.outputs)} output(s)")
        if cell.get("execution_count") is not None:
            out.append(f"cell {i}: execution_count {cell.execution_count}")
    return out


def test_there_are_notebooks_to_check():
    assert any(p.name == "precise_solver_study.ipynb" for p in NOTEBOOKS), NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    dirty = dirty_cells(path)
    assert not dirty, (
        f"{path.relative_to(ROOT)} is committed with outputs ({'; '.join(dirty)}): "
        f"run `python tools/strip_notebooks.py {path.relative_to(ROOT)}`"
    )


def test_the_check_sees_outputs_and_counts(tmp_path):
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("1 + 1")])
    clean = tmp_path / "clean.ipynb"
    nbformat.write(nb, clean)
    assert dirty_cells(clean) == []
    nb.cells[0].execution_count = 1
    nb.cells[0].outputs = [nbformat.v4.new_output("execute_result", {"text/plain": "2"}, execution_count=1)]
    dirty = tmp_path / "dirty.ipynb"
    nbformat.write(nb, dirty)
    assert dirty_cells(dirty) == ["cell 0: 1 output(s)", "cell 0: execution_count 1"]
