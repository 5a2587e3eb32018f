"""Execute notebooks/controller_study.ipynb headless (stored without outputs)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "controller_study.ipynb"
BUDGET_S = 170.0  # time budget of a notebook run [s]


def test_controller_notebook_is_stored_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)


@pytest.mark.slow
def test_controller_notebook_executes(run_notebook):
    run = run_notebook(NOTEBOOK, BUDGET_S, cwd=ROOT)
    text = run.text
    assert "pinch tick: median" in text
    assert "phases seen in pinch mode: ['pinch', 'release']" in text
    assert "held: True" in text and "BAD_STATE" in text
    assert run.errors == 0
