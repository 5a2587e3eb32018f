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
