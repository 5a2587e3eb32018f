"""Execute notebooks/phys_surrogate_study.ipynb headless (nbclient) and check what it reports."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "phys_surrogate_study.ipynb"
BUDGET_S = 240.0  # time budget of a notebook run [s]


@pytest.mark.slow
def test_phys_surrogate_study_runs_and_plots(monkeypatch):
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel plots inline
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=int(BUDGET_S), kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}}
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError with the cell's traceback on any error
    elapsed = time.perf_counter() - t0
    assert elapsed < BUDGET_S, f"notebook took {elapsed:.0f} s (budget {BUDGET_S:.0f} s)"
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert len(images) == 3, f"expected one figure per study, got {len(images)}"
    assert "records:" in text and "plane  0:" in text
    auc = [line for line in text.splitlines() if "ROC-AUC" in line][0]
    here, shipped = auc.split("ROC-AUC ")[1].split(" (report: ")
    assert abs(float(here) - float(shipped.rstrip(")"))) < 1e-6  # NumPy inference reproduces the training report
    for w in ("0", "0.01", "0.2"):
        assert f"w_phys={w:<5s} normal moved" in text
    assert all(not c.get("outputs") for c in nbformat.read(NOTEBOOK, as_version=4).cells if c.cell_type == "code")
