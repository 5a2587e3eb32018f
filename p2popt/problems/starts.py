"""The multi-start driver shared by the grasp problems (precise, power).

A problem is built once; :func:`solve_starts` runs its ``solve_start(k, seed)`` for ``k = 0 ..
starts - 1``, orders the records (valid first) and wraps them in a :class:`~p2popt.results.SolveResult`
that names the hand, the object and every setting, so a result file says how it was made.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict
from typing import Any, Protocol

from p2popt import __version__
from p2popt.errors import BadInputError
from p2popt.objects import object_record
from p2popt.results import Grasp, SolveResult

__all__ = ["failure_summary", "solve_starts"]


class _Problem(Protocol):
    name: str
    hand: Any
    obj: Any
    settings: Any
    table: bool

    def solve_start(self, start: int, seed: int = 0) -> Grasp: ...


def solve_starts(
    problem: _Problem,
    starts: int,
    seed: int,
    rank: Callable[[Grasp], Any],
    progress: Callable[[int, Grasp], None] | None = None,
    solved: Mapping[int, Grasp] | None = None,
) -> SolveResult:
    """Solve ``starts`` starts of ``problem`` and return every start's record sorted by ``rank``.

    ``solved`` holds records of starts already solved elsewhere (a batch solves the starts of one job
    in chunks on several processes, :mod:`p2popt.batch`): those starts are taken as they are instead of
    being solved again. A start's record depends only on its index and the seed, so the result is the
    same as solving every start here.

    Raises:
        BadInputError: ``starts < 1``, or a record of ``solved`` that is not start ``k`` of this seed.
    """
    if starts < 1:
        raise BadInputError(f"starts must be >= 1, got {starts}")
    solved = solved or {}
    grasps = []
    for k in range(starts):
        g = solved.get(k)
        if g is None:
            g = problem.solve_start(k, seed)
        elif g.start != k:
            raise BadInputError(f"the record given for start {k} is start {g.start}'s")
        grasps.append(g)
        if progress is not None:
            progress(k, g)
    grasps.sort(key=rank)
    hand = problem.hand
    return SolveResult(
        problem=problem.name,
        hand=hand.name,
        hand_source=hand.source or str(hand.urdf_path),
        joint_names=hand.joint_names,
        object=object_record(problem.obj),
        seed=int(seed),
        settings={**asdict(problem.settings), "table": problem.table, "starts": starts},
        grasps=tuple(grasps),
        version=__version__,
    )


def failure_summary(grasps: Iterable[Grasp], n: int) -> str:
    """The three most common rejection reasons, ``"<reason> in <count>/<n> starts, ..."``."""
    counts: Counter[str] = Counter()
    for g in grasps:
        for r in g.reason.split("; "):
            if r:
                counts[r.split(" (")[0]] += 1
    return ", ".join(f"{k} in {v}/{n} starts" for k, v in counts.most_common(3))
