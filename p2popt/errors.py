"""Exceptions raised by p2popt.

Every error a user can cause derives from :class:`P2POptError`. The CLI turns
:class:`BadInputError` into a one-line message on stderr and exit code 2, and
:class:`NoSolutionError` into exit code 1.
"""

from __future__ import annotations

from collections.abc import Iterable


class P2POptError(Exception):
    """Base class of every p2popt error."""


class BadInputError(P2POptError, ValueError):
    """The user gave something p2popt cannot use (file, name, option value)."""


class MeshError(BadInputError):
    """An object mesh is missing, unreadable, empty, non-finite or badly scaled."""


class HandError(BadInputError):
    """A hand name, URDF or hand configuration is invalid."""


class FrameNotFoundError(HandError):
    """A link or frame name is not in the model; the message lists the valid names."""

    def __init__(self, name: str, valid: Iterable[str], what: str = "link") -> None:
        valid = sorted(set(valid))
        self.name = name
        self.valid = valid
        super().__init__(f"{what} '{name}' is not in the model; valid {what}s are: {', '.join(valid)}")


class NoSolutionError(P2POptError):
    """A well-posed problem has no solution; the message says what blocks it."""
