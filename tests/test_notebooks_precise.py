"""Execute notebooks/precise_solver_study.ipynb headless (nbclient) and check what it reports."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "precise_solver_study.ipynb"
BUDGET_S = 180.0  # time budget of a notebook run [s]
TEST_STARTS = 4  # starts per configuration in the test (the notebook's own default is 12)


def _set_parameters(nb, **values) -> None:
    """Rewrite the parameter assignments ``NAME = ...`` of the notebook's first code cell (in memory)."""
    import re

    cell = next(c for c in nb.cells if c.cell_type == "code")
    for name, value in values.items():
        cell.source, n = re.subn(rf"^{name} = .*$", f"{name} = {value!r}", cell.source, count=1, flags=re.M)
        assert n == 1, f"the notebook has no parameter {name}"


@pytest.mark.slow
def test_precise_solver_study_runs_and_plots(monkeypatch):
    monkeypatch.delenv("P2POPT_VIEWER", raising=False)  # viewers off: headless
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel plots inline
    nb = nbformat.read(NOTEBOOK, as_version=4)
    _set_parameters(nb, STARTS=TEST_STARTS)  # every study runs, on fewer starts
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
    assert len(images) == 4, f"expected one figure per study, got {len(images)}"
    for obj in ("m4-nut", "aa-battery"):
        for hessian in ("exact", "limited-memory"):
            assert f"{obj:<11} {hessian:<15}" in text  # the Hessian table and the timing summary
        assert f"{obj}: per-start yield" in text
    for rounds in (1, 2, 4):
        assert f"rounds={rounds}: penetration" in text
    assert "viewer off" in text
    # the notebook on disk is untouched (executed in memory): still stripped
    assert all(not c.get("outputs") for c in nbformat.read(NOTEBOOK, as_version=4).cells if c.cell_type == "code")
