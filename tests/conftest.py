"""Shared fixtures: hands and objects are loaded once per session (they are immutable); caches are per run."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _session_cache(tmp_path_factory):
    """Caches (MJCF rewrites, drafted configurations) live in this run's temporary folder: shared by the
    tests of one run, never read from or written to the user's ``~/.cache``."""
    mp = pytest.MonkeyPatch()
    mp.setenv("P2POPT_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "p2popt-cache"))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def hands():
    from p2popt.hands import load_hand

    cache = {}

    def get(name: str):
        if name not in cache:
            cache[name] = load_hand(name)
        return cache[name]

    return get


@pytest.fixture(scope="session")
def objects():
    """``objects(spec, table=False)``: :func:`p2popt.objects.load_object`, once per session per ``(spec, table)``
    (a sphere resting on the table costs ~1.3 s of stable-pose search)."""
    from p2popt.objects import load_object

    cache = {}

    def get(spec: str, table: bool = False):
        if (spec, table) not in cache:
            cache[(spec, table)] = load_object(spec, table=table)
        return cache[(spec, table)]

    return get


def first_valid(problem, max_starts: int, seed: int = 0):
    """``(grasp, tried)``: the first valid start of ``problem`` (``solve_start(k, seed)`` for k = 0, 1, ...),
    or ``(None, tried)`` after ``max_starts``. For tests that need one valid grasp, not a rate: the same
    starts ``problem.solve(max_starts, seed)`` would run, stopping at the first valid one."""
    tried = []
    for k in range(max_starts):
        g = problem.solve_start(k, seed)
        tried.append(g)
        if g.valid:
            return g, tried
    return None, tried


@pytest.fixture(scope="session")
def first_valid_start():
    """:func:`first_valid` as a fixture (tests need not import conftest)."""
    return first_valid


def without_timings(result) -> dict:
    """The content of a result without its per-start timings (``solve_time``, which differ from run to run):
    ``result`` is a :class:`p2popt.results.SolveResult`, a result file's path or a ``to_dict()``; every
    ``solve_time`` key of its nested dicts and lists is dropped."""
    if isinstance(result, (str, Path)):
        from p2popt.results import SolveResult

        result = SolveResult.load(result)
    if hasattr(result, "to_dict"):
        result = result.to_dict()

    def strip(d):
        if isinstance(d, dict):
            return {k: strip(v) for k, v in d.items() if k != "solve_time"}
        if isinstance(d, list):
            return [strip(v) for v in d]
        return d

    return strip(result)


@pytest.fixture(scope="session", name="without_timings")
def _without_timings():
    """:func:`without_timings` as a fixture (tests need not import conftest)."""
    return without_timings


@dataclass(frozen=True)
class NotebookRun:
    """What a notebook executed in memory printed: ``text`` (its stream outputs, joined), ``images`` (its inline
    PNG figures), ``errors`` (its error outputs) and ``elapsed`` [s]."""

    text: str
    images: int
    errors: int
    elapsed: float


def _set_parameters(nb, values: dict) -> None:
    """Rewrite the parameter assignments ``NAME = ...`` of the notebook's first code cell (in memory)."""
    cell = next(c for c in nb.cells if c.cell_type == "code")
    for name, value in values.items():
        cell.source, n = re.subn(rf"^{name} = .*$", f"{name} = {value!r}", cell.source, count=1, flags=re.M)
        assert n == 1, f"the notebook has no parameter {name}"


@pytest.fixture
def run_notebook(monkeypatch):
    """``run_notebook(path, budget_s, parameters=None, cwd=None) -> NotebookRun``: execute a notebook headless
    (nbclient, kernel ``python3``, working folder ``cwd`` or the notebook's), in memory, with the assignments
    of its first code cell rewritten from ``parameters``. A failing cell raises ``CellExecutionError`` with its
    traceback; a run over ``budget_s`` fails; the notebook on disk must stay stripped of outputs (checked after
    the run). Skips when nbformat, nbclient, ipykernel or matplotlib is missing."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    pytest.importorskip("matplotlib")
    monkeypatch.delenv("P2POPT_VIEWER", raising=False)  # viewers off: headless
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel plots inline

    def run(path: Path, budget_s: float, parameters: dict | None = None, cwd: Path | None = None) -> NotebookRun:
        nb = nbformat.read(path, as_version=4)
        if parameters:
            _set_parameters(nb, parameters)
        client = nbclient.NotebookClient(
            nb, timeout=int(budget_s), kernel_name="python3",
            resources={"metadata": {"path": str(cwd or Path(path).parent)}},
        )
        t0 = time.perf_counter()
        client.execute()  # raises CellExecutionError with the cell's traceback on any error
        elapsed = time.perf_counter() - t0
        assert elapsed < budget_s, f"notebook took {elapsed:.0f} s (budget {budget_s:.0f} s)"
        outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
        # the notebook on disk is untouched (executed in memory): still stripped
        stored = nbformat.read(path, as_version=4)
        assert all(not c.get("outputs") for c in stored.cells if c.cell_type == "code"), f"{path} has outputs"
        return NotebookRun(
            text="".join(o.get("text", "") for o in outputs if o.output_type == "stream"),
            images=sum(1 for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})),
            errors=sum(1 for o in outputs if o.output_type == "error"),
            elapsed=elapsed,
        )

    return run
