"""Shared fixtures: hands and objects are loaded once per session (they are immutable)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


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
