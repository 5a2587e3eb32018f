"""Execute notebooks/phys_surrogate_study.ipynb headless (nbclient) and check what it reports."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "phys_surrogate_study.ipynb"
BUDGET_S = 240.0  # time budget of a notebook run [s]


@pytest.mark.slow
def test_phys_surrogate_study_runs_and_plots(run_notebook):
    run = run_notebook(NOTEBOOK, BUDGET_S)
    text = run.text
    assert run.images == 3, f"expected one figure per study, got {run.images}"
    assert "records:" in text and "plane  0:" in text
    auc = [line for line in text.splitlines() if "ROC-AUC" in line][0]
    here, shipped = auc.split("ROC-AUC ")[1].split(" (report: ")
    assert abs(float(here) - float(shipped.rstrip(")"))) < 1e-6  # NumPy inference reproduces the training report
    for w in ("0", "0.01", "0.2"):
        assert f"w_phys={w:<5s} normal moved" in text
