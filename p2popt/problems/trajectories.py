"""Approach trajectories for solved grasps: which approach NLP and tracked lines a grasp problem's
grasps get (from its registry entry), and :func:`attach_trajectories`, the step every solve runs.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace

import numpy as np

from p2popt import tol
from p2popt.collision import power_self_pairs
from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject
from p2popt.problems import get_problem
from p2popt.problems.approach import ApproachProblem
from p2popt.problems.approach_settings import ApproachResult, ApproachSettings, TrackedPoint
from p2popt.problems.lines import normal_tracks, pinch_tracks
from p2popt.results import Grasp, SolveResult

__all__ = ["TrajectoryService", "approach_problem_for", "attach_trajectories", "tracks_for"]

#: Validity bound of a power grasp's (and its trajectory's) penetration [m].
POWER_PENETRATION_MAX = tol.POWER_PENETRATION_MAX


def approach_problem_for(
    problem: str,
    hand: Hand,
    obj: GraspObject,
    settings: ApproachSettings | None = None,
    table: bool | None = None,
    tracked_fingers: Sequence[str] | None = None,
) -> ApproachProblem:
    """The approach NLP for grasps of the registered grasp problem ``problem``, by its ``tracks``.

    ``pinch`` (precise): thumb and index move, on lines along ``-d`` / ``+d``. ``normal`` (power):
    every finger moves; ``tracked_fingers`` (default all; those with a contact) follow their
    contact normals, with the lateral deviation as a cost and the 1 mm power penetration bound
    (unless ``settings`` is given).

    Raises:
        BadInputError: an unknown problem, or one whose grasps have no approach lines.
    """
    tracks = get_problem(problem, kind="grasp").tracks
    if tracks == "pinch":
        approach = ApproachProblem(hand, obj, ("thumb", "index"), settings=settings, table=table)
        approach.kin.prepare(approach.tracked_fingers)  # what its first solve builds (workers inherit it)
        return approach
    if tracks == "normal":
        if settings is None:
            settings = ApproachSettings(lateral_hard=False, penetration_max=POWER_PENETRATION_MAX)
        tracked = tuple(tracked_fingers) if tracked_fingers is not None else tuple(hand.fingers)
        return ApproachProblem(
            hand, obj, tracked, tuple(hand.fingers), settings=settings, table=table, self_pairs=power_self_pairs(hand)
        )
    raise BadInputError(f"grasps of problem {problem!r} have no approach trajectory")


def tracks_for(problem: str, hand: Hand, grasp: Grasp, settings: ApproachSettings) -> tuple[TrackedPoint, ...]:
    """Tracked points of a grasp of the registered grasp problem ``problem`` (by its ``tracks``)."""
    tracks = get_problem(problem, kind="grasp").tracks
    if tracks is None:
        raise BadInputError(f"grasps of problem {problem!r} have no approach trajectory")
    return pinch_tracks(hand, grasp, settings) if tracks == "pinch" else normal_tracks(hand, grasp, settings)


def attach_trajectories(
    result: SolveResult,
    hand: Hand,
    obj: GraspObject,
    settings: ApproachSettings | None = None,
    max_grasps: int | None = None,
    progress: Callable[[Grasp, ApproachResult], None] | None = None,
    workers: int = 1,
    approach: Sequence[ApproachProblem] = (),
) -> SolveResult:
    """Compute the approach trajectory of the valid grasps of a solve and return the new result.

    A grasp gets ``trajectory`` only when its approach passed every check; the figures of every
    attempt (also failed ones, with the reason) go to ``result.extra["trajectories"]`` keyed by the
    start index, with the settings in ``result.extra["trajectory_settings"]``.

    Args:
        result: a ``precise`` or ``power`` solve.
        hand: the hand of the solve.
        obj: the object of the solve.
        settings: approach settings (default: :class:`ApproachSettings`, and for power grasps
            lateral deviation as a cost and a 1 mm penetration bound).
        max_grasps: only the best ``max_grasps`` valid grasps (default all).
        progress: called after each grasp (in the order they finish).
        workers: solve the trajectories in this many forked processes (:func:`p2popt.parallel.fork_each`)
            and this one, which takes ``1 / (workers + 1)`` of them (where processes cannot be forked,
            or with one grasp, all here). A trajectory depends only on its grasp and the approach
            problem, so the result is the same.
        approach: approach problems already built (:func:`approach_problem_for`) for this hand, object
            and table: one whose tracked fingers and settings are the ones a grasp needs is used instead
            of building it again; when it is a ``list``, the problems built here are appended to it (a
            caller solving more results of this hand and object keeps them).
    """
    valid = [g for g in result.grasps if g.valid]
    if max_grasps is not None:
        valid = valid[: max(int(max_grasps), 0)]
    if not valid:
        return result
    table = bool(result.settings.get("table", obj.on_table))
    tracks_kind = get_problem(result.problem, kind="grasp").tracks
    problems: dict[tuple[str, ...], ApproachProblem] = {}  # one NLP per set of tracked fingers
    tasks = []  # (grasp, its problem's fingers, its tracked points)
    for g in valid:
        fingers = tuple(f for f in hand.fingers if any(c.finger == f for c in g.contacts))
        if tracks_kind == "pinch":
            fingers = ("thumb", "index")
        if fingers not in problems:
            known = next((a for a in approach if _fits(a, hand, obj, table, fingers, settings, result.problem)), None)
            if known is None:
                known = approach_problem_for(result.problem, hand, obj, settings, table, fingers)
                if isinstance(approach, list):
                    approach.append(known)
            problems[fingers] = known
        problem = problems[fingers]
        tasks.append((g, fingers, tracks_for(result.problem, hand, g, problem.settings)))
    done: dict[int, ApproachResult] = {}
    by_start = {g.start: g for g, _, _ in tasks}
    from p2popt.parallel import can_fork, fork_each

    def here(some) -> None:
        for g, fingers, tracked in some:
            res = problems[fingers].solve(g.world_T_wrist, np.asarray(g.q), tracked)
            done[g.start] = res
            if progress is not None:
                progress(g, res)

    if workers > 1 and len(tasks) > 1 and can_fork():
        # this process solves a share of them too, while the workers solve the rest (3 grasps on 2
        # workers: one each and one here, instead of two on one worker)
        mine = len(tasks) // (workers + 1)
        items = [(g.start, np.asarray(g.world_T_wrist), np.asarray(g.q), fingers, tracked)
                 for g, fingers, tracked in tasks[: len(tasks) - mine]]
        for _, (start, res) in fork_each(_solve_approach, problems, items, workers,
                                         meanwhile=lambda: here(tasks[len(tasks) - mine:])):
            done[start] = res
            if progress is not None:
                progress(by_start[start], res)
    else:
        here(tasks)
    problem = problems[tasks[-1][1]]  # the settings of the last grasp's problem, as before
    grasps = tuple(
        replace(g, trajectory=done[g.start].trajectory) if g.start in done and done[g.start].success else g
        for g in result.grasps
    )
    extra = {
        **result.extra,
        "trajectories": {str(g.start): done[g.start].summary() for g, _, _ in tasks},
        "trajectory_settings": asdict(problem.settings),
    }
    return replace(result, grasps=grasps, extra=extra)


def _solve_approach(problems: dict, item: tuple) -> tuple[int, ApproachResult]:
    """One grasp's approach in a forked process: ``(start, result)``."""
    start, world_T_wrist, q, fingers, tracked = item
    return start, problems[fingers].solve(world_T_wrist, q, tracked)


def _fits(
    problem: ApproachProblem, hand: Hand, obj: GraspObject, table: bool, fingers: tuple[str, ...],
    settings: ApproachSettings | None, kind: str,
) -> bool:
    """Whether an already built approach problem is the one :func:`approach_problem_for` would build for
    grasps of problem ``kind`` tracking ``fingers`` (same hand, object, table, fingers and settings).
    """
    normal = get_problem(kind, kind="grasp").tracks == "normal"
    if settings is None:
        settings = (ApproachSettings(lateral_hard=False, penetration_max=POWER_PENETRATION_MAX) if normal
                    else ApproachSettings())
    moving = tuple(hand.fingers) if normal else fingers
    return (problem.hand is hand and problem.obj is obj and problem.table == table
            and problem.tracked_fingers == fingers and problem.moving_fingers == moving
            and problem.settings == settings)


class TrajectoryService:
    """Approach trajectories from a forked process that builds their approach problem while this one
    goes on: a solve command starts it right after loading the hand and object, so the approach problem
    (~0.3 CPU-s) is built on the other core while this process builds and solves the grasp problem.

    The process builds :func:`approach_problem_for` of ``problem`` (``table``), then waits for one
    result: :meth:`attach` sends it and returns :func:`attach_trajectories` of it, computed there with
    ``workers`` (that process forks the workers, which inherit the built approach problem, and solves
    its own share), the same result as attaching them here (a trajectory depends only on its grasp and
    the approach problem). :meth:`close` ends the process (used or not); a service is a context manager.
    The process ignores Ctrl-C and runs one native thread; a failure there is raised here by
    :meth:`attach` as ``RuntimeError`` with its message.

    Args:
        problem: the registered grasp problem whose grasps get the trajectories (``precise``).
        hand: the hand of the solve.
        obj: the object of the solve.
        table: whether the approach's collision world has the table (the grasp problem's ``table``).
        workers: processes of the trajectories (see :func:`attach_trajectories`).

    Raises:
        BadInputError: this platform cannot fork.
    """

    def __init__(self, problem: str, hand: Hand, obj: GraspObject, table: bool, workers: int = 2) -> None:
        from p2popt.parallel import can_fork

        if not can_fork():
            raise BadInputError("a trajectory service needs forked processes (Linux)")
        self.problem, self.hand, self.obj, self.table = problem, hand, obj, bool(table)
        req_r, self._req_w = os.pipe()
        self._res_r, res_w = os.pipe()
        self._pid = os.fork()
        if self._pid == 0:  # the service: never returns into the caller's code
            code = 0
            try:
                os.close(self._req_w)
                os.close(self._res_r)
                self._serve(req_r, res_w, workers)
            except BaseException:  # noqa: BLE001 - reported through the pipe where possible
                code = 1
            finally:
                os._exit(code)
        os.close(req_r)
        os.close(res_w)
        self._buffer = bytearray()

    # ------------------------------------------------------------------ the forked process
    def _serve(self, req_r: int, res_w: int, workers: int) -> None:
        """Build the approach problem, wait for a request, answer it (in the forked process)."""
        import traceback

        from p2popt.parallel import limit_threads, send_message

        signal.signal(signal.SIGINT, signal.SIG_IGN)
        limit_threads(1)

        def send(message: tuple) -> None:
            send_message(res_w, message)

        try:
            approach = approach_problem_for(self.problem, self.hand, self.obj, table=self.table)
            request = _read_message(req_r, bytearray())
            if request is None:  # closed unused
                return
            result, max_grasps = request
            out = attach_trajectories(
                result, self.hand, self.obj, max_grasps=max_grasps, workers=workers, approach=[approach],
                progress=lambda g, res: send(("progress", g.start, bool(res.success))),
            )
            send(("done", out))
        except Exception:  # noqa: BLE001 - reported to the caller, which raises
            send(("error", traceback.format_exc().strip().splitlines()[-1]))

    # ------------------------------------------------------------------ the caller's side
    def attach(
        self, result: SolveResult, max_grasps: int | None = None, progress: Callable[[int, bool], None] | None = None
    ) -> SolveResult:
        """:func:`attach_trajectories` of ``result`` (a solve of this service's hand and object) computed by
        the service; ``progress(start, found)`` as each grasp's trajectory is done. One call per service.

        Raises:
            RuntimeError: the service failed (its message) or ended without an answer.
        """
        if self._pid is None:
            raise RuntimeError("the trajectory service was closed")
        from p2popt.parallel import send_message

        try:
            send_message(self._req_w, (result, max_grasps))
            sent = True
        except OSError:  # it has ended: its end of the pipe is closed
            sent = False
        while sent:
            message = _read_message(self._res_r, self._buffer)
            if message is None:
                break
            kind, *rest = message
            if kind == "progress":
                if progress is not None:
                    progress(*rest)
                continue
            self.close(answered=True)
            if kind == "done":
                return rest[0]
            raise RuntimeError(f"the trajectory service failed: {rest[0]}")
        self.close()
        raise RuntimeError("the trajectory service ended without an answer")

    def close(self, answered: bool = False) -> None:
        """End the service and reap it: an unused one is told to stop and, still building, killed (nobody
        waits for it any more); one that ``answered`` is ending by itself.
        """
        if self._pid is None:
            return
        pid, self._pid = self._pid, None
        if not answered:
            try:
                os.write(self._req_w, struct.pack("<Q", 0))  # an empty request: stop
            except OSError:  # it has already ended
                pass
        os.close(self._req_w)
        os.close(self._res_r)
        try:
            if not answered and os.waitpid(pid, os.WNOHANG)[0] == 0:
                os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except ChildProcessError:  # reaped already
            pass

    def __enter__(self) -> TrajectoryService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_message(fd: int, buffer: bytearray):
    """The next length-prefixed pickled message from ``fd`` (``buffer`` keeps bytes read past it);
    ``None`` at the end of the stream or for an empty message.
    """
    while len(buffer) < 8 or len(buffer) < 8 + struct.unpack("<Q", buffer[:8])[0]:
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return None
        buffer += chunk
    size = struct.unpack("<Q", buffer[:8])[0]
    data = bytes(buffer[8:8 + size])
    del buffer[:8 + size]
    return pickle.loads(data) if size else None

