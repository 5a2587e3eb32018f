"""Shared fixtures: hands and objects are loaded once per session (they are immutable); caches are per run."""

from __future__ import annotations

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
