"""Execute notebooks/precise_solver_study.ipynb headless (nbclient) and check what it reports."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "precise_solver_study.ipynb"
BUDGET_S = 180.0  # time budget of a notebook run [s]
TEST_STARTS = 4  # starts per configuration in the test (the notebook's own default is 12)


@pytest.mark.slow
def test_precise_solver_study_runs_and_plots(run_notebook):
    run = run_notebook(NOTEBOOK, BUDGET_S, parameters={"STARTS": TEST_STARTS})  # every study runs, on fewer starts
    text = run.text
    assert run.images == 4, f"expected one figure per study, got {run.images}"
    for obj in ("m4-nut", "aa-battery"):
        for hessian in ("exact", "limited-memory"):
            assert f"{obj:<11} {hessian:<15}" in text  # the Hessian table and the timing summary
        assert f"{obj}: per-start yield" in text
    for rounds in (1, 2, 4):
        assert f"rounds={rounds}: penetration" in text
    assert "viewer off" in text
