"""Batch dataset generation: many ``(hand, object, seed)`` grasp solves, resumable, on local processes
or a dask cluster.

A batch is a list of :class:`BatchJob` (:func:`plan` builds the product of hands x objects x seeds).
:func:`run_batch` solves each job with the same code as ``p2popt solve precise|power`` and writes one
result file per job, ``OUT/<problem>/<hand>/<object>/seed<k>.json``, atomically (a temporary file
renamed into place), and appends one line per finished job to ``OUT/manifest.jsonl``. Interrupting a
batch loses only the jobs that were running: finished files are complete by construction, and running
the same batch again skips every job whose result file already loads, so it resumes where it stopped.

A job that cannot run (bad input, a solver crash) is recorded with its error message and the batch goes
on; a job whose solve finds no valid grasp is a normal outcome (its result file says why).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import json
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from p2popt.errors import BadInputError, P2POptError
from p2popt.problems import get_problem, problem_names

__all__ = [
    "BatchJob", "BatchSummary", "ChunkOutcome", "JobOutcome", "check_inputs", "chunk_plan", "finish_job", "job_record",
    "plan", "run_batch", "run_job", "solve_chunk",
]
#: Name of the per-batch log of finished jobs (one JSON object per line).
MANIFEST = "manifest.jsonl"


def _slug(spec: str) -> str:
    """File-system name of a hand or object spec (``builtin:m4-nut`` -> ``m4-nut``, a path -> its stem)."""
    s = str(spec).removeprefix("builtin:")
    if "/" in s or os.sep in s or s.lower().endswith((".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".urdf")):
        s = Path(s).stem
    return re.sub(r"[^A-Za-z0-9._-]+", "_", s) or "unnamed"


@dataclass(frozen=True)
class BatchJob:
    """One solve of a batch.

    Attributes:
        problem: a registered grasp problem (``precise``, ``power``, see :mod:`p2popt.problems`).
        hand: built-in hand name or URDF path (its YAML is found next to it).
        object: mesh path or built-in object name.
        seed: seed of the starts.
        starts: number of starts (``None``: the problem's registered default, as in the CLI).
        table: put the object on a table in its most stable pose.
        scale: mesh unit scale (``None``: the object must already be in metres).
        trajectories: attach approach trajectories to the best valid grasps (as the CLI does).
        validate: simulate the valid grasps in MuJoCo and keep the ones that hold.
        mass: object mass for the simulation [kg].
        settings: non-default settings of the problem as ``((name, value), ...)`` (a mapping is
            accepted), names as :func:`~p2popt.problems.settings.with_options` takes them
            (``max_iter``, ``rounds``, ``hessian``...); checked when the job is made.
        solver: NLP solver of the rounds, ``ipopt`` (the reference) or ``sqp`` (the same as
            ``settings={'solver': ...}``); ``None``: the problem's default (``sqp`` for precise
            and power), recorded by name.
    """

    problem: str
    hand: str
    object: str
    seed: int = 0
    starts: int | None = None
    table: bool = False
    scale: float | None = None
    trajectories: bool = True
    validate: bool = False
    mass: float = 0.1
    settings: tuple[tuple[str, Any], ...] = ()
    solver: str | None = None

    def __post_init__(self) -> None:
        spec = get_problem(self.problem, kind="grasp")
        if self.solver is None:
            object.__setattr__(self, "solver", spec.settings_class()().solver.solver)
        items = self.settings.items() if isinstance(self.settings, dict) else self.settings
        norm = tuple(sorted((str(k), tuple(v) if isinstance(v, list) else v) for k, v in items))
        object.__setattr__(self, "settings", norm)
        if self.starts is None:
            object.__setattr__(self, "starts", spec.default_starts)
        from p2popt.problems.settings import with_options

        # made once (it raises BadInputError naming a bad option): a batch reads them for every job's build key and
        # iteration budget (~1 ms each time, in the parent before any worker runs)
        made = with_options(get_problem(self.problem).settings_class()(), solver=self.solver, **dict(self.settings))
        object.__setattr__(self, "_problem_settings", made)

    def problem_settings(self):
        """The problem's settings: its defaults with :attr:`settings` applied (a frozen dataclass, made when the
        job is made).
        """
        return self._problem_settings

    @property
    def key(self) -> str:
        """Relative result path without suffix, unique within a batch."""
        table = "-table" if self.table else ""
        return f"{self.problem}/{_slug(self.hand)}/{_slug(self.object)}{table}/seed{self.seed}"

    def path(self, out_dir: str | os.PathLike) -> Path:
        """The job's result file under ``out_dir``."""
        return Path(out_dir) / f"{self.key}.json"


@dataclass(frozen=True)
class JobOutcome:
    """What one job produced.

    Attributes:
        job: the job.
        status: ``solved`` (a valid grasp), ``no-solution`` (result written, no valid grasp),
            ``error`` (the job could not run; ``message`` says why) or ``skipped`` (a complete result
            file was already there).
        path: the result file (``None`` for errors).
        valid: valid grasps in the result.
        seconds: wall time of the job [s].
        message: the result's reason or the error.
    """

    job: BatchJob
    status: str
    path: str | None
    valid: int = 0
    seconds: float = 0.0
    message: str = ""
    warnings: tuple[str, ...] = ()

    def record(self) -> dict:
        """One manifest line (with the result file's size, which a resume checks)."""
        size = os.path.getsize(self.path) if self.path and os.path.isfile(self.path) else None
        return {"key": self.job.key, **asdict(self), "job": job_record(self.job), "bytes": size, "time": time.time()}


def job_record(job: BatchJob) -> dict:
    """The job as JSON data (what result files and the manifest store, and what a resume compares)."""
    return json.loads(json.dumps(asdict(job)))


@dataclass(frozen=True)
class BatchSummary:
    """Outcome of :func:`run_batch`.

    Attributes:
        outcomes: per job, in completion order (skipped jobs first).
        interrupted: the batch was stopped before every job ran (rerun it to resume).
        seconds: wall time [s].
        idle_worker_seconds: with worker processes, the worker-seconds during which a worker had no
            task to run (the batch's tail, once fewer tasks than workers are left) [s]; ``None`` for
            the other backends. ``idle_worker_seconds / (workers * seconds)`` is the share of the
            workers left idle by the scheduling (not by other load on the machine).
        setup_seconds: with worker processes, the wall time [s] before the first worker was forked
            (checking the result files, the imports the jobs need, the first job's hand and, unless the first
            worker builds it, :data:`FIRST_BUILD_IN_WORKER`, the first problem's build; with
            :data:`OVERLAP_BUILDS` off, every build), during which no worker runs; ``None`` otherwise.
        setup_cpu_seconds: this process's CPU time [s] over the same span.
    """

    outcomes: tuple[JobOutcome, ...]
    interrupted: bool = False
    seconds: float = 0.0
    idle_worker_seconds: float | None = None
    setup_seconds: float | None = None
    setup_cpu_seconds: float | None = None

    def count(self, status: str) -> int:
        """Number of outcomes with this status."""
        return sum(o.status == status for o in self.outcomes)


def plan(
    problem: str,
    hands: Sequence[str],
    objects: Sequence[str],
    seeds: Iterable[int] = (0,),
    **options,
) -> list[BatchJob]:
    """The jobs of every ``(hand, object, seed)`` combination (``options`` are :class:`BatchJob` fields).

    Raises:
        BadInputError: unknown problem, no hands/objects/seeds, or two specs with the same file name
            (their results would collide).
    """
    if problem not in problem_names("grasp"):
        raise BadInputError(f"batch problem must be one of {', '.join(problem_names('grasp'))}, not {problem!r}")
    seeds = [int(s) for s in seeds]
    if not hands or not objects or not seeds:
        raise BadInputError("a batch needs at least one hand, one object and one seed")
    for kind, specs in (("hand", hands), ("object", objects)):
        slugs: dict[str, str] = {}
        for spec in specs:
            other = slugs.setdefault(_slug(spec), spec)
            if other != spec:
                raise BadInputError(f"{kind}s '{other}' and '{spec}' would write to the same result folder; rename one")
    return [BatchJob(problem, h, o, s, **options) for h in hands for o in objects for s in seeds]


def check_inputs(jobs: Sequence[BatchJob]) -> list[str]:
    """Load every hand and object of a batch once, so bad input fails before any solve (raises
    :class:`~p2popt.errors.BadInputError` / :class:`~p2popt.errors.P2POptError` naming the spec). The
    loaded hands and objects are kept for the batch's problem builds in this process (:func:`_hand`,
    :func:`_object`), so checking costs no second load.

    Returns:
        The warnings loading raised (a non-watertight mesh, say), once per spec, as
        ``"<spec>: <message>"``.
    """
    out = []
    for spec in dict.fromkeys(j.hand for j in jobs):
        out += [f"{spec}: {w.message}" for w in _hand(spec)[1]]
    for spec, scale, table in dict.fromkeys((j.object, j.scale, j.table) for j in jobs):
        out += [f"{spec}: {w.message}" for w in _object(spec, scale, table)[1]]
    return list(dict.fromkeys(out))


def _job_fields(recorded: dict | None) -> dict | None:
    """A recorded job's fields, with the defaults of fields added since it was written (results made
    before a job named its NLP solver were made with IPOPT).
    """
    if not isinstance(recorded, dict):
        return recorded
    return {"solver": "ipopt", "settings": [], **recorded}


def _complete(job: BatchJob, path: Path) -> int | None:
    """Valid-grasp count of the job's result file if it loads, else ``None``.

    Raises:
        BadInputError: the file was made by a job with other settings (resuming would mix them).
    """
    from p2popt.results import SolveResult

    try:
        result = SolveResult.load(path)
    except (P2POptError, OSError, ValueError, KeyError, TypeError):
        return None
    made_by = _job_fields(result.extra.get("batch", {}).get("job"))
    mine = job_record(job)
    if made_by != mine:
        theirs = made_by or {}
        diff = ", ".join(f"{k} {theirs.get(k)!r} (now {v!r})" for k, v in mine.items() if theirs.get(k) != v)
        raise BadInputError(
            f"'{path}' was made with other settings ({diff or 'not by a batch'}); resuming would mix "
            "them: use another --out folder or delete the old results"
        )
    return len(result.valid)


@functools.lru_cache(maxsize=4)
def _hand(hand_spec: str) -> tuple[Any, tuple[warnings.WarningMessage, ...]]:
    """``(hand, warnings loading raised)``, loaded once per process (a hand is not changed by the
    problems built on it; loading parses its URDF, YAML and collision meshes, ~0.2-0.8 s).
    """
    from p2popt.hands import load_hand

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        hand = load_hand(hand_spec)
    return hand, tuple(caught)


#: Distinct problems a process batch builds in the parent before forking its workers (more: the
#: workers build their own, keeping the last few).
PREBUILD_MAX = 16
#: A process batch with fewer jobs than this per worker splits each job's starts into chunks solved as
#: separate tasks, so that every worker stays busy to the end (with more, the tail is one job) ...
SPLIT_BELOW_JOBS_PER_WORKER = 4
#: ... into about this many tasks per worker ...
TASKS_PER_WORKER = 8
#: ... and chunks of at least this many starts; whatever the batch's size, its last starts are split into chunks
#: of at most ``R / (TAIL_TASKS_PER_WORKER * workers)`` starts, ``R`` the starts left from the chunk on, down to one.
MIN_CHUNK_STARTS = 4
TAIL_TASKS_PER_WORKER = 2
#: SQP iteration budget of one problem in a batch (its starts x rounds x SQP iterations per round), per
#: problem kind, from which the batch compiles the problem's SQP derivative function when the disk cache
#: has no copy (in a background process, :data:`BACKGROUND_COMPILES`). Measured (one process, seeded starts,
#: CPU): a precise start saves 2.4 ms (m4-nut, 19,000 instructions: 22.3 -> 19.9 ms) to 18 ms (pen, 58,000:
#: 51.0 -> 33.0 ms; its copy also serves aa-battery and asparagus) for a compile of 3.9 or 6.3 CPU-s with
#: :data:`~p2popt.problems.sqp.DOMINATOR_FREE_FLAGS` (4.1 and 23.6 before); a power
#: start saves 79-132 ms (cube-40mm 236 -> 157 ms, cylinder-30x80mm 320 -> 189 ms) for ~10-31 CPU-s: break-even
#: ~320-830 precise starts (budget 36 each) and ~150-240 power starts (budget 96 each) of one problem.
COMPILE_MIN_ITERATIONS = {"precise": 20_000, "power": 20_000}
#: Starts of problems with a ``use_collision_kernels`` method (power grasps) from which a process batch loads
#: the compiled convex-distance kernels (:mod:`p2popt.convex_distance`) in the parent before forking, and
#: every problem built in the batch's processes then screens its collision queries with them (the results
#: are the same). Measured (one process, allegro, alternated, CPU): a power start 206 -> 186 ms before the
#: power round and SQP changes of the same release, 160 -> 156 ms after them; loading costs 0.6-0.9 CPU-s
#: with numba's disk cache warm, but a cold compile (the first batch on a machine or after the kernels'
#: source changed) ~33 CPU-s in the parent, before any worker starts, so it counts double against savings
#: spread over 2 workers: break-even ~3,300 (20 ms saved) to ~16,500 (4 ms) power starts, hence 10,000
#: (dataset-scale batches only). The precise problem's few queries per call cost more through the kernels
#: than through FCL, so it has no such method.
KERNEL_MIN_STARTS = 10_000
#: The error of a job whose task killed its worker process when run alone (the tasks in flight with it
#: when a worker died are run again one at a time to find it).
WORKER_DIED = (
    "a worker process died running this job, alone in its pool (a crash in native code or the system"
    " killing it); rerun the batch to solve it again"
)


def _object(object_spec: str, scale: float | None, table: bool) -> tuple[Any, tuple[warnings.WarningMessage, ...]]:
    """``(object, warnings loading raised)``, loaded once per process and shared by the problems built on
    it (an object is read-only; its query structures are caches derived from its mesh); a mesh file
    changed on disk since (size or modification time) is loaded again.
    """
    return _object_stamped(object_spec, scale, table, _file_stamp(object_spec))


def _file_stamp(spec: str) -> tuple[int, int] | None:
    """``(size [bytes], modification time [ns])`` of a mesh file; ``None`` for a built-in name or a
    missing file (its load raises).
    """
    try:
        st = os.stat(spec)
    except OSError:
        return None
    return st.st_size, st.st_mtime_ns


@functools.lru_cache(maxsize=PREBUILD_MAX)
def _object_stamped(object_spec: str, scale: float | None, table: bool, stamp: Any):
    from p2popt.objects import load_object

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = load_object(object_spec, scale=scale, table=table)
    return obj, tuple(caught)


@functools.lru_cache(maxsize=PREBUILD_MAX)
def _built(
    problem: str, hand_spec: str, object_spec: str, scale: float | None, table: bool, settings: Any,
    stamp: tuple[int, int] | None = None,
):
    """``(hand, object, problem, loading warnings)`` of a job, built once per worker process and reused by
    its later jobs with the same hand, object and settings (other seeds): a problem is "build once, solve
    with parameters many times", and a start's result depends only on its seed and index (the problem
    resets its collision world every round), so reuse gives the same result as a fresh build. ``stamp``:
    the object file's :func:`_file_stamp`, part of the cache key, so a mesh file changed on disk gets a
    problem built on it (as :func:`_object` loads it again).
    """
    hand, hand_caught = _hand(hand_spec)
    obj, obj_caught = _object(object_spec, scale, table)
    problem_ = get_problem(problem, kind="grasp").build(hand, obj, settings=settings)
    _compile_solver(problem_, build=False)  # a C-compiled copy of the SQP derivatives when the disk cache has one
    if "p2popt.convex_distance" in sys.modules and hasattr(problem_, "use_collision_kernels"):
        problem_.use_collision_kernels()  # loaded by _prebuild_plan for a batch long enough to pay for them
    return hand, obj, problem_, _notes(hand_caught + obj_caught)


@functools.lru_cache(maxsize=PREBUILD_MAX)
def _approach_problems(hand_spec: str, object_spec: str, scale: float | None, table: bool) -> list:
    """The approach problems built so far for trajectories on this hand and object (a list that
    :func:`~p2popt.problems.trajectories.attach_trajectories` extends), one per process: an approach
    problem is built once and solved for every grasp, and a trajectory depends only on its grasp and the
    problem, so jobs sharing it get the trajectories they would get alone.
    """
    return []


def _build_key(job: BatchJob) -> tuple:
    """What a job's problem is built from: ``(problem, hand, object, scale, table, settings)``."""
    return (job.problem, job.hand, job.object, job.scale, job.table, job.problem_settings())


def _job_problem(job: BatchJob):
    """:func:`_built` for a job: ``(hand, object, problem, loading warnings)``."""
    return _built(*_build_key(job), _file_stamp(job.object))


def _compile_solver(problem: Any, build: bool) -> None:
    """Give ``problem``'s solver its compiled derivatives when it has them (the SQP): a cached copy, or
    with ``build`` one compiled now when the cache has none; other solvers are left as they are.
    """
    compile_ = getattr(getattr(problem, "solver", None), "compile", None)
    if compile_ is not None:
        compile_(build=build)


def _squeeze_settings(job: BatchJob):
    """The force settings of the job's squeeze: its mass, on a table or free."""
    from p2popt.forces import ForceSettings

    return ForceSettings(mass=job.mass, protocol="table" if job.table else "free")


def run_job(job: BatchJob, out_dir: str | os.PathLike) -> JobOutcome:
    """Solve one job and write its result atomically. Never raises (except ``KeyboardInterrupt``): bad
    input, solver trouble and unexpected errors become an ``error`` outcome naming the exception, so one
    job cannot end a long batch. Runs in worker processes.
    """
    return _run_job(job, out_dir)


def _run_job(job: BatchJob, out_dir: str | os.PathLike, chunks: Sequence[ChunkOutcome] = ()) -> JobOutcome:
    """:func:`run_job`, taking the records of the starts ``chunks`` solved instead of solving them again
    (their warnings go to the result, their seconds to the outcome's).
    """
    t0 = time.perf_counter()
    path = job.path(out_dir)
    caught: list = []
    solved = {g.start: g for c in chunks for g in c.grasps}
    chunk_notes = tuple(n for c in chunks for n in c.warnings)
    chunk_seconds = sum(c.seconds for c in chunks)
    try:
        spec = get_problem(job.problem, kind="grasp")
        hand, obj, problem, load_notes = _job_problem(job)
        _compile_solver(problem, build=False)  # a copy compiled in the background since (same outputs)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # kept in the result and the manifest, not lost in a worker
            if solved:
                result = problem.solve(starts=job.starts, seed=job.seed, solved=solved)
            else:
                result = problem.solve(starts=job.starts, seed=job.seed)
            from p2popt.forces import attach_squeeze

            squeeze = _squeeze_settings(job)
            if spec.squeeze:
                result = attach_squeeze(result, hand, obj, squeeze)
            if job.trajectories and spec.tracks is not None:
                from p2popt.problems.trajectories import attach_trajectories

                # the approach problems of this hand and object, built once per process (or inherited)
                result = attach_trajectories(result, hand, obj, approach=_approach_problems(*_build_key(job)[1:5]))
                if spec.squeeze:
                    result = attach_squeeze(result, hand, obj, squeeze)
            if job.validate:
                from p2popt.sim.validate import validate_result

                result, _ = validate_result(result, hand, obj, "table" if job.table else "free", job.mass)
        notes = tuple(dict.fromkeys(load_notes + chunk_notes + _notes(caught)))
        extra = {**result.extra, "batch": {"key": job.key, "job": job_record(job)}}
        if notes:
            extra["warnings"] = list(notes)
        result = replace(result, extra=extra)
        path.parent.mkdir(parents=True, exist_ok=True)
        result.save(path)
    except Exception as exc:  # noqa: BLE001 - one job's failure (even a bug) must not end a long batch
        notes = tuple(dict.fromkeys(chunk_notes + _notes(caught)))
        seconds = chunk_seconds + time.perf_counter() - t0
        return JobOutcome(job, "error", None, 0, seconds, f"{type(exc).__name__}: {exc}", notes)
    status = "solved" if result.success else "no-solution"
    seconds = chunk_seconds + time.perf_counter() - t0
    return JobOutcome(job, status, str(path), len(result.valid), seconds, result.reason, notes)


@dataclass(frozen=True)
class ChunkOutcome:
    """The records of starts ``lo .. hi - 1`` of a job, solved by :func:`solve_chunk` in a worker.

    Attributes:
        job: the job.
        lo, hi: the starts solved, ``range(lo, hi)``.
        grasps: their records (empty when ``error``).
        seconds: wall time of the chunk [s].
        error: why the chunk could not run (the job is then an ``error`` outcome), else ``""``.
        warnings: user-facing warnings raised while solving.
    """

    job: BatchJob
    lo: int
    hi: int
    grasps: tuple = ()
    seconds: float = 0.0
    error: str = ""
    warnings: tuple[str, ...] = ()


def solve_chunk(job: BatchJob, lo: int, hi: int) -> ChunkOutcome:
    """Solve starts ``lo .. hi - 1`` of ``job`` (on the problem :func:`run_job` would build) without
    writing anything; never raises (except ``KeyboardInterrupt``). Runs in worker processes.
    """
    t0 = time.perf_counter()
    caught: list = []
    try:
        hand, obj, problem, _ = _job_problem(job)
        _compile_solver(problem, build=False)  # a copy compiled in the background since (same outputs)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            grasps = tuple(problem.solve_start(k, job.seed) for k in range(lo, hi))
            if get_problem(job.problem, kind="grasp").squeeze:
                # the squeeze of each valid grasp here, in parallel with the other chunks, rather than all of
                # the job's in its last task (whose attach_squeeze takes them up: the same file)
                from p2popt.forces import squeeze_records

                grasps = squeeze_records(grasps, hand, obj, _squeeze_settings(job))
    except Exception as exc:  # noqa: BLE001 - recorded as the job's error, the batch goes on
        return ChunkOutcome(job, lo, hi, (), time.perf_counter() - t0, f"{type(exc).__name__}: {exc}", _notes(caught))
    return ChunkOutcome(job, lo, hi, grasps, time.perf_counter() - t0, "", _notes(caught))


def finish_job(job: BatchJob, out_dir: str | os.PathLike, chunks: Sequence[ChunkOutcome]) -> JobOutcome:
    """Write ``job``'s result from the chunks that solved its starts (:func:`solve_chunk`): the records
    are merged, ranked and post-processed (squeeze, trajectories, validation) exactly as :func:`run_job`
    does, so the file has the same content as an unsplit job's (timings aside). A chunk that failed
    makes the job an ``error`` outcome naming its starts (nothing is written). Runs in worker processes.
    """
    failed = next((c for c in chunks if c.error), None)
    if failed is not None:
        msg = f"starts {failed.lo}-{failed.hi - 1}: {failed.error}"
        notes = tuple(dict.fromkeys(n for c in chunks for n in c.warnings))
        return JobOutcome(job, "error", None, 0, sum(c.seconds for c in chunks), msg, notes)
    return _run_job(job, out_dir, chunks)


def _notes(caught: Sequence[warnings.WarningMessage]) -> tuple[str, ...]:
    """The user-facing warnings of a job (``UserWarning`` and subclasses such as a mesh warning; library
    deprecation notices are left out), once each.
    """
    return tuple(
        dict.fromkeys(
            f"{w.category.__name__}: {w.message}"
            for w in caught
            if issubclass(w.category, UserWarning)
        )
    )


def _manifest_entries(manifest: Path) -> dict[str, dict]:
    """Last manifest line per job key with a written result (a torn last line is ignored)."""
    entries: dict[str, dict] = {}
    if not manifest.is_file():
        return entries
    for line in manifest.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and rec.get("status") in ("solved", "no-solution") and "key" in rec:
            entries[rec["key"]] = rec
    return entries


def _already_done(job: BatchJob, path: Path, entries: dict[str, dict]) -> int | None:
    """Valid-grasp count of the job's finished result, else ``None`` (the job must run).

    The manifest answers without opening the file when it recorded this job with these settings and
    the file still has the recorded size; otherwise the file itself is loaded (:func:`_complete`).
    """
    if not path.is_file():
        return None
    rec = entries.get(job.key)
    if rec is not None and _job_fields(rec.get("job")) == job_record(job) and rec.get("bytes") == path.stat().st_size:
        return int(rec.get("valid", 0))
    return _complete(job, path)


def _append(manifest: Path, outcome: JobOutcome) -> None:
    with manifest.open("a") as fh:
        fh.write(json.dumps(outcome.record()) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def run_batch(
    jobs: Sequence[BatchJob],
    out_dir: str | os.PathLike,
    workers: int = 1,
    backend: str = "processes",
    scheduler: str | None = None,
    progress: Callable[[JobOutcome], None] | None = None,
    chunk_starts: int | None = None,
) -> BatchSummary:
    """Run a batch, skipping jobs whose result file is already complete.

    Args:
        jobs: the jobs (:func:`plan`).
        out_dir: output folder (created).
        workers: parallel jobs: worker processes, or the workers of a local dask cluster.
        backend: ``processes`` (``concurrent.futures``; ``workers=1`` runs in this process) or
            ``dask`` (``dask.distributed``; a local cluster, or ``scheduler``).
        scheduler: address of a running dask scheduler (``tcp://host:8786``) to grow to a cluster.
        progress: called with every outcome as it arrives.
        chunk_starts: with worker processes, solve a job's starts in chunks of at most this many, each
            chunk a task of its own, merged into the job's file by a last task (the same content as
            solving the job in one task); ``None``: chunks when the batch has fewer than
            :data:`SPLIT_BELOW_JOBS_PER_WORKER` jobs per worker, and the batch's last starts in chunks down
            to one (:func:`chunk_plan`; with ``dask``, per worker of ``workers``). Ignored by worker
            processes with ``workers=1``.

    Returns:
        The summary; ``interrupted`` when a ``KeyboardInterrupt`` stopped it. Finished jobs are kept;
        with worker processes the jobs already running finish and are recorded, the queued ones are
        dropped (a rerun does them).

    Raises:
        BadInputError: bad ``workers``/``backend``/``chunk_starts``, dask missing for ``backend="dask"``, or a result
            file in ``out_dir`` made by a job with other settings (nothing is run then).
    """
    from p2popt.parallel import check_backend

    check_backend(backend, workers)
    if chunk_starts is not None and (isinstance(chunk_starts, bool) or not isinstance(chunk_starts, int)
                                     or chunk_starts < 1):
        raise BadInputError(f"chunk_starts must be an integer >= 1, got {chunk_starts!r}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST
    outcomes: list[JobOutcome] = []

    def done(o: JobOutcome) -> None:
        outcomes.append(o)
        if o.status != "skipped":
            _append(manifest, o)
        if progress is not None:
            progress(o)

    todo, skipped = [], []
    entries = _manifest_entries(manifest)
    for job in dict.fromkeys(jobs):  # checks every existing file before anything runs
        valid = _already_done(job, job.path(out), entries)
        if valid is None:
            todo.append(job)
        else:
            skipped.append(JobOutcome(job, "skipped", str(job.path(out)), valid, 0.0, "result already complete"))
    for o in skipped:
        done(o)
    interrupted = False
    idle: list[float] = []
    setup: list[float] = []  # the first fork's (wall, this process's CPU) since the start
    cpu0 = time.process_time()

    def forking() -> None:
        if not setup:
            setup.extend((time.perf_counter() - t0, time.process_time() - cpu0))

    from p2popt.parallel import limit_threads

    # one native thread (BLAS, OpenMP) in this process while it solves or builds, restored after, as in its
    # workers (which, forked inside the limit, inherit it) and the CLI: the builds and solves multiply small
    # matrices, where more threads only spin on shared cores (the parent's builds of the benchmark's five
    # precise problems took 0.35 s more CPU with OpenBLAS' two threads)
    try:
        if backend == "dask":
            _run_dask(todo, out, workers, scheduler, done, chunk_starts)
        elif workers == 1 or not todo:
            idle.append(0.0)
            with limit_threads(1):
                for job in todo:
                    done(run_job(job, out))
        else:
            with limit_threads(1):
                interrupted = _run_processes(todo, out, workers, done, chunk_starts, idle, forking)
    except KeyboardInterrupt:
        interrupted = True
    return BatchSummary(tuple(outcomes), interrupted, time.perf_counter() - t0, sum(idle) if idle else None,
                        *(setup or (None, None)))


def _prebuild(todo: Sequence[BatchJob]) -> None:
    """Load, import and build in this process what the jobs need, before the workers are forked.

    Forked workers inherit the modules, the hands and the built problems (the :func:`_built` cache),
    so each is paid once per batch instead of once per worker, and a problem used by jobs on both
    workers is not built twice. Only up to :data:`PREBUILD_MAX` distinct problems; a job whose
    building fails is left to its worker, which records the error. A problem whose SQP iteration
    budget in the batch (:func:`iteration_budget`) is at least its kind's :data:`COMPILE_MIN_ITERATIONS` gets its
    SQP derivatives compiled when the disk cache has no copy (every built problem uses a cached copy;
    the outputs are the same). A process batch does the same one problem at a time
    (:func:`_prebuild_plan`, :func:`_prebuild_one`), its first workers solving meanwhile.
    """
    for key, compile_ in _prebuild_plan(todo).items():
        _prebuild_one(key, compile_)


def _prebuild_plan(todo: Sequence[BatchJob]) -> dict[tuple, bool]:
    """Import what the jobs' post-processing needs (the squeeze, trajectories, validation; the compiled
    collision kernels for at least :data:`KERNEL_MIN_STARTS` starts of problems that use them) and return the
    problems to build here, ``{build key: compile its SQP derivatives when the cache has none}``, in the
    order the jobs first need them (none when there are more than :data:`PREBUILD_MAX`).
    """
    budget: dict[tuple, int] = {}
    for j in todo:
        key = _build_key(j)
        budget[key] = budget.get(key, 0) + iteration_budget(j)
    for job in todo[:1]:
        spec = get_problem(job.problem, kind="grasp")
        if spec.squeeze:
            from scipy.optimize._highspy import _core  # noqa: F401  (the squeeze's HiGHS: p2popt.forces)

            import p2popt.forces  # noqa: F401
        if job.trajectories and spec.tracks is not None:
            import p2popt.problems.trajectories  # noqa: F401
        if job.validate:
            import p2popt.sim.validate  # noqa: F401
    if _kernel_starts(todo) >= KERNEL_MIN_STARTS:
        importlib.import_module("p2popt.convex_distance").warm_up()
    if len(budget) > PREBUILD_MAX:
        return {}
    floor = min(COMPILE_MIN_ITERATIONS.values())
    return {key: n >= COMPILE_MIN_ITERATIONS.get(key[0], floor) for key, n in budget.items()}


def _kernel_starts(todo: Sequence[BatchJob]) -> int:
    """Starts of the jobs whose problem class can screen its collision queries with the compiled kernels."""
    out = 0
    for j in todo:
        try:
            uses = hasattr(get_problem(j.problem, kind="grasp").problem_class(), "use_collision_kernels")
        except Exception:  # noqa: BLE001 - the worker running the job records the error
            uses = False
        out += int(j.starts) if uses else 0
    return out


def _approach_plan(todo: Sequence[BatchJob]) -> list[tuple]:
    """The ``(problem, hand, object, scale, table)`` of the jobs whose trajectories track a pinch (one
    approach problem per hand and object, built in a process batch's parent with the grasp problem;
    power grasps' depend on the fingers in contact and are built by the workers as needed): none when
    there are more than :data:`PREBUILD_MAX`.
    """
    out = list(dict.fromkeys(
        _build_key(j)[:5] for j in todo if j.trajectories and get_problem(j.problem, kind="grasp").tracks == "pinch"
    ))
    return out if len(out) <= PREBUILD_MAX else []


def _prebuild_approach(entry: tuple) -> None:
    """Build the approach problem of ``(problem, hand, object, scale, table)`` into
    :func:`_approach_problems` (a failure is left to the job, which records it).
    """
    problem, hand_spec, object_spec, scale, table = entry
    try:
        from p2popt.problems.trajectories import approach_problem_for

        hand, obj = _hand(hand_spec)[0], _object(object_spec, scale, table)[0]
        kept = _approach_problems(hand_spec, object_spec, scale, table)
        if not kept:  # the grasp problem's table: the object's (a batch builds with table=None)
            kept.append(approach_problem_for(problem, hand, obj, table=obj.on_table))
    except Exception:  # noqa: BLE001, S110 - the job builds it again and records the error
        pass


def _prebuild_one(key: tuple, compile_: bool, later: list | None = None) -> None:
    """Build the problem of build key ``key`` into the :func:`_built` cache (compiling its SQP derivatives
    with ``compile_`` when the disk cache has no copy; with ``later``, the problem is appended to it
    instead, for a compile in the background); a build that fails is left to the worker running the
    job, which records the error.
    """
    try:
        problem = _built(*key, _file_stamp(key[2]))[2]
    except Exception:  # noqa: BLE001 - the worker running the job records the error
        return
    if compile_ and later is not None:
        solver = getattr(problem, "solver", None)
        if hasattr(solver, "library_paths") and not solver.compiled:  # an SQP without a cached copy
            later.append(problem)
    elif compile_:
        _compile_solver(problem, build=True)


def _built_by_worker(todo: Sequence[BatchJob], pending: Sequence[tuple], builds: dict[tuple, bool], workers: int,
                     key_of: dict[BatchJob, tuple], ranges: dict[BatchJob, list]) -> tuple | None:
    """The build key of the problem a process batch's first worker builds itself (:data:`FIRST_BUILD_IN_WORKER`),
    or ``None`` (this process builds every problem): the first of ``pending`` (the problems this process would
    build, in order) when other problems are left for this process to build meanwhile, no compile is asked for it
    (a background compile needs the problem built here), its jobs come first in ``todo``, each is one task
    (``ranges``, :func:`chunk_plan`: a split job's chunks stay open to every worker; measured on the issue's power
    set, three split jobs, keeping the first one's chunks on one worker cost ~0.9 CPU-s more in the workers in six
    alternated runs, more than the build it moves) and they hold at most ``1 / workers`` of the batch's starts (one
    worker solves them in about its share of the time, so the others, forked once the other problems are built,
    are not left without tasks they can run).
    """
    if not (OVERLAP_BUILDS and FIRST_BUILD_IN_WORKER) or workers < 2 or len(pending) < 2 or builds[pending[0]]:
        return None
    first = pending[0]
    mine = [j for j in todo if key_of[j] == first]
    if list(todo[:len(mine)]) != mine or any(len(ranges[j]) > 1 for j in mine):
        return None
    if workers * sum(int(j.starts) for j in mine) > sum(int(j.starts) for j in todo):
        return None
    return first


def _compile_now(problem: Any) -> tuple[bool, tuple[str, ...]]:
    """Compile ``problem``'s SQP derivatives into the disk cache (the body of a background compile):
    ``(whether a copy is there, the warnings compiling raised)``.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ok = bool(problem.solver.compile(build=True))
    return ok, tuple(dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, UserWarning)))


def iteration_budget(job: BatchJob) -> int:
    """The most SQP iterations the job's starts may take: ``starts x rounds x sqp_max_iter`` of its
    settings (a problem without rounds counts one; ``sqp_max_iter=None`` means ``max_iter``, as the SQP
    reads it; a solver with neither, one per round).
    """
    s = job.problem_settings()
    solver = getattr(s, "solver", None)
    per_round = getattr(solver, "sqp_max_iter", None) or getattr(solver, "max_iter", None) or 1
    return int(job.starts) * int(getattr(s, "rounds", 1)) * int(per_round)


def _splits(job: BatchJob) -> bool:
    """Whether the job's problem takes start records solved elsewhere (``solve(..., solved=...)``)."""
    import inspect

    solve = getattr(get_problem(job.problem, kind="grasp").problem_class(), "solve", None)
    return solve is not None and "solved" in inspect.signature(solve).parameters


def chunk_plan(
    jobs: Sequence[BatchJob], workers: int, chunk_starts: int | None = None
) -> dict[BatchJob, list[tuple[int, int]]]:
    """The start ranges ``(lo, hi)`` each job of a process batch is solved in (one range: unsplit).

    With ``chunk_starts`` a job is split into the fewest chunks of at most that many starts, whose sizes
    differ by at most one. Without, a batch of fewer than :data:`SPLIT_BELOW_JOBS_PER_WORKER` jobs per
    worker is split into chunks of at most ``ceil(total starts / (TASKS_PER_WORKER * workers))`` starts and
    no fewer than :data:`MIN_CHUNK_STARTS` (a larger batch keeps whole jobs), and the batch's tail is cut
    finer: taking the jobs in order, a chunk has at most ``ceil(R / (TAIL_TASKS_PER_WORKER * workers))``
    starts, ``R`` the batch's starts from the chunk's first on (guided self-scheduling), so the batch ends
    on chunks of one start instead of a whole chunk or job on one worker while the others wait. Jobs of
    problems whose ``solve`` takes no ``solved`` records are not split.
    """
    size = chunk_starts
    whole = False
    remaining = sum(int(j.starts) for j in jobs)  # the batch's starts from the current chunk on
    if size is None:
        whole = len(jobs) >= SPLIT_BELOW_JOBS_PER_WORKER * workers
        size = max(MIN_CHUNK_STARTS, -(-remaining // (TASKS_PER_WORKER * workers)))
    out: dict[BatchJob, list[tuple[int, int]]] = {}
    splits: dict[str, bool] = {}
    for job in jobs:
        n = int(job.starts)
        k = 1 if whole else -(-n // size)
        edges = [n * i // k for i in range(k + 1)]
        body = list(zip(edges[:-1], edges[1:], strict=True))
        if chunk_starts is None and workers > 1:  # the tail: no chunk above R / (TAIL_TASKS_PER_WORKER * workers)
            tail: list[tuple[int, int]] = []
            for lo, hi in body:
                while lo < hi:
                    step = min(hi - lo, max(1, -(-remaining // (TAIL_TASKS_PER_WORKER * workers))))
                    tail.append((lo, lo + step))
                    lo += step
                    remaining -= step
            body = tail
        if len(body) > 1 and job.problem not in splits:
            splits[job.problem] = _splits(job)
        out[job] = body if len(body) > 1 and splits[job.problem] else [(0, n)]
    return out


@dataclass
class _Open:
    """A started job of a split batch: its chunks not yet submitted, running and arrived."""

    left: list[tuple[int, int]]
    running: int = 0
    arrived: list[ChunkOutcome] = field(default_factory=list)
    failed: bool = False
    errors: list[ChunkOutcome] = field(default_factory=list)


#: A process batch forks its first ``workers - 1`` workers as soon as the first job's problem is built and
#: builds the others while they solve (``False``: every problem is built before any worker is forked).
OVERLAP_BUILDS = True
#: With :data:`OVERLAP_BUILDS`, the first worker builds the first job's problem itself (:func:`_built_by_worker`)
#: instead of this process building it before the first fork: this process loads the hand, forks that worker at
#: once and builds the other problems while the worker builds and solves the first one (that build, 0.25-0.3
#: CPU-s, no longer leaves a core idle before any worker runs); the first problem's tasks go to that worker while
#: it runs. ``False``: this process builds every problem.
FIRST_BUILD_IN_WORKER = True
#: A process batch compiles the SQP derivatives the compile rule asks for in a background process (one
#: copy at a time, in the order the problems are built, at the workers' priority) while the workers
#: solve on CasADi's virtual machine; a worker takes the compiled copy up at its next task once it is in
#: the disk cache (the outputs are the same). ``False``: this process compiles each copy right after the
#: problem's build, before it forks or feeds any more workers.
BACKGROUND_COMPILES = True


@dataclass
class _Slot:
    """One worker process of a process batch: a pool of one process, forked at its first task, that
    inherits the problems built in this process by then (``have``; ``None`` before it is forked), the
    tasks submitted to it and not yet handled (``live``), and whether it takes no more tasks (``retiring``:
    no task left that it has the problem of; once its tasks are back it is replaced by a fresh fork).
    """

    pool: Any = None
    have: frozenset | None = None
    live: set = field(default_factory=set)
    retiring: bool = False


def _run_processes(
    todo: Sequence[BatchJob], out: Path, workers: int, done, chunk_starts: int | None, idle: list[float],
    forking: Callable[[], None] = lambda: None,
) -> bool:
    """Run the jobs on worker processes forked from this one; ``True`` when interrupted.

    Each worker is a pool of one process (:class:`_Slot`), so a task goes to a worker that inherited its
    problem. This process builds the jobs' problems (:func:`_prebuild_plan`) one at a time in the order the
    jobs need them; with :data:`OVERLAP_BUILDS` it forks ``workers - 1`` workers once the first is built,
    which solve its jobs while it builds the rest (one core each), and the last worker once every problem is
    built. A worker that has no task left whose problem it has takes no more and is replaced by a fresh
    fork (which has every problem built by then) once its tasks are back. A problem is built once in this
    process whichever worker solves it, and a result depends only on its job, seed and start, so the
    files are the same whichever worker ran what.

    Two tasks are kept per worker (one running, one queued): the last task (:func:`finish_job`) of a job
    whose chunks have all arrived first, else the next chunk (:func:`solve_chunk`) of the earliest started
    job, else a new job (its first chunk, or the whole job by :func:`run_job` when :func:`chunk_plan`
    leaves it unsplit), among the tasks whose problem the worker has. A chunk that fails makes its job an
    ``error`` outcome naming the first of its chunks that failed, once its running chunks are back (its
    other chunks are dropped). On Ctrl-C no new job starts, but the started jobs' chunks and last tasks
    still run, so every started job is written and recorded. A worker process that dies (a crash in
    native code, the system killing it) breaks its pool: a new one runs the tasks then in flight on it
    again one at a time (with no other task running), and the one that kills its worker alone becomes
    its job's ``error`` outcome (:data:`WORKER_DIED`; no file, so a rerun solves it again).
    The worker-seconds without a task (a worker not yet forked counts) are appended to ``idle``;
    ``forking()`` is called before each worker is forked.
    """
    from concurrent.futures import FIRST_COMPLETED, Future, wait
    from concurrent.futures.process import BrokenProcessPool

    from p2popt.parallel import Background, can_fork, deferred_interrupt, worker_pool

    ranges = chunk_plan(todo, workers, chunk_starts)
    if len(todo) == 1 and len(ranges[todo[0]]) == 1:  # one task: no worker processes
        idle.append((workers - 1) * _timed(lambda: done(run_job(todo[0], out))))
        return False
    builds = _prebuild_plan(todo) if can_fork() else {}  # build key -> compile
    later: list | None = [] if BACKGROUND_COMPILES else None  # built problems whose copy is to be compiled
    compiling: list = []  # the background compile running: [(its library path, Background)]
    compiled_here: set = set()  # library paths compiled (or tried) in the background in this batch
    key_of = {job: _build_key(job) for job in todo}
    # what this process builds, in order: each job's problem, with the approach problem of its
    # trajectories when they track a pinch (so a worker that has the one has the other)
    approach = set(_approach_plan(todo)) if builds else set()
    pending = [k for k in dict.fromkeys(key_of[j] for j in todo) if k in builds]
    built: set = set()
    queue = list(reversed(todo))  # jobs not started, the next one last
    opened: dict[BatchJob, _Open] = {}
    finishing: list[BatchJob] = []
    interrupted = False

    task_of: dict = {}  # submitted future -> (its job, the task's function and arguments)
    suspects: list = []  # tasks in flight when a worker died, run again one at a time
    dead: set = set()  # jobs whose task killed a worker: an error; their other tasks are dropped

    def has(slot: _Slot, job: BatchJob) -> bool:
        """Whether the slot's worker inherited the job's problem (or will build it itself: not prebuilt, or the
        problem the first worker builds, :func:`_built_by_worker`, when this is that worker or it no longer runs).
        """
        key = key_of[job]
        if key not in builds:
            return True
        if key == own:
            return owner[0] is None or owner[0] is slot.pool or all(sl.pool is not owner[0] for sl in slots + draining)
        return key in (slot.have if slot.have is not None else built)

    def submit(slot: _Slot, job, fn, *args):
        if slot.pool is None:
            forking()
            if clock[0] is None:  # idle worker time is counted from the first fork
                clock[0] = time.perf_counter()
            slot.pool, slot.have = worker_pool(1, inherit_threads=True), frozenset(built)  # inherit the limit
        if key_of[job] == own and owner[0] is not slot.pool:  # the first (or, once it is gone, the next) builder
            owner[0] = slot.pool
        try:
            f = slot.pool.submit(fn, *args)
        except BrokenProcessPool as exc:  # the pool broke since the last look: the task joins those in flight
            f = Future()
            f.set_exception(exc)
        task_of[f] = (job, fn, args)
        slot.live.add(f)
        return f

    def any_live() -> bool:
        return any(sl.live for sl in slots + draining)

    def next_task(slot: _Slot):
        """Submit the next task this slot's worker can run; ``None`` when there is none (then a worker that
        lacks the problem of a task left is retired).
        """
        while suspects and suspects[0][0] in dead:
            suspects.pop(0)
        if suspects:
            if any_live():
                return None
            pick = next((t for t in suspects if has(slot, t[0])), None)
            if pick is None:
                slot.retiring = True
                return None
            suspects.remove(pick)
            return submit(slot, *pick)
        job = next((j for j in finishing if has(slot, j)), None)
        if job is not None:
            finishing.remove(job)
            arrived = sorted(opened.pop(job).arrived, key=lambda c: c.lo)
            return submit(slot, job, finish_job, job, out, arrived)
        left = False
        for job, st in opened.items():
            if st.left and not st.failed:
                if not has(slot, job):
                    left = True
                    continue
                st.running += 1
                lo, hi = st.left.pop(0)
                return submit(slot, job, solve_chunk, job, lo, hi)
        if queue and not (interrupted or asked):
            i = next((i for i in range(len(queue) - 1, -1, -1) if has(slot, queue[i])), None)
            if i is not None:
                job = queue.pop(i)
                if len(ranges[job]) == 1:
                    return submit(slot, job, run_job, job, out)
                opened[job] = _Open(list(ranges[job]))
                return next_task(slot)
            left = True
        if own is not None and slot.pool is not None and slot.pool is owner[0] and any(
            key_of[j] == own for j in opened
        ):
            return None  # the builder of `own` waits for its open jobs' chunks: their last task needs the problem
        if (left or finishing) and slot.have is not None and not slot.have >= built:
            slot.retiring = True  # a fresh fork would have the problems it lacks
        return None

    def broken(slot: _Slot, futures, alone: bool) -> None:
        """The slot's pool broke (its worker died): of the tasks in ``futures``, those that finished arrive;
        the others ran with the one that killed it or waited behind it. Run together with others they are
        run again one at a time; the one that breaks a pool alone is its job's error.
        """
        for f in futures:
            job, fn, args = task_of.pop(f)
            if f.done() and not f.cancelled() and f.exception() is None:
                arrive(f.result())
            elif not alone:
                suspects.append((job, fn, *args))
            elif job not in dead:
                dead.add(job)
                opened.pop(job, None)
                if job in finishing:
                    finishing.remove(job)
                done(JobOutcome(job, "error", None, 0, 0.0, WORKER_DIED, ()))

    def arrive(result) -> None:
        if result.job in dead:  # a chunk of a job that already ended as an error
            return
        if isinstance(result, JobOutcome):
            done(result)
            return
        st = opened[result.job]
        st.running -= 1
        if st.failed or result.error:
            # no further chunk starts; once the running ones are back, the job's error names the first
            # of its failed chunks (the same whichever arrived first)
            st.failed = True
            if result.error:
                st.errors.append(result)
            if st.running == 0:
                del opened[result.job]
                first = min(st.errors, key=lambda c: c.lo)
                msg = f"starts {first.lo}-{first.hi - 1}: {first.error}"
                done(JobOutcome(result.job, "error", None, 0, first.seconds, msg, first.warnings))
            return
        st.arrived.append(result)
        if not st.left and st.running == 0:
            finishing.append(result.job)

    def compile_next() -> None:
        """Reap a finished background compile (its failure becomes a warning here) and start the next."""
        if compiling and compiling[0][1].done():
            path, bg = compiling.pop()
            try:
                notes = bg.result()[1]
            except RuntimeError as exc:
                notes = (f"no compiled copy of {path.name} (compiling failed: {exc}); CasADi's virtual machine "
                         "evaluates it (same outputs, slower)",)
            for note in notes:
                warnings.warn(note, _compile_warning(), stacklevel=2)
        while later and not compiling and not (interrupted or asked):
            problem = later.pop(0)
            path = problem.solver.library_paths()[0]
            if path in compiled_here or path.is_file():
                continue
            compiled_here.add(path)
            compiling.append((path, Background(_compile_now, problem)))

    def close(slot: _Slot, wait: bool = True) -> None:
        """Shut the slot's pool down (``wait=False``: a worker with no task left exits by itself; its pool is
        joined at the batch's end, so this process does not wait for it here).
        """
        if slot.pool is not None:
            slot.pool.shutdown(wait=wait, cancel_futures=True)
            if not wait:
                retired.append(slot.pool)
        slot.pool, slot.have, slot.live, slot.retiring = None, None, set(), False

    n = min(workers, sum(len(r) for r in ranges.values()))
    early = n - 1 if OVERLAP_BUILDS else 0  # workers forked before every problem is built
    slots = [_Slot() for _ in range(n)]
    # retired workers still running their last tasks, whose successors are forked already (so a worker's
    # replacement starts while it finishes instead of after), and the pools of retired workers, joined at the end
    draining: list[_Slot] = []
    retired: list = []
    own = _built_by_worker(todo, pending, builds, n, key_of, ranges) if early else None  # built by the first worker
    owner: list = [None]  # the pool of the worker that builds `own` (while it runs, `own`'s tasks go to it alone)
    if own is not None:
        pending.remove(own)
        with contextlib.suppress(Exception):  # a hand that does not load is the job's error, recorded by its worker
            _hand(own[1])  # loaded here, so the first worker and the problems built here share it
    # a Ctrl-C only sets `asked` while the loop runs, so it never lands between taking a finished task
    # off `live` and recording it (its file written, its outcome lost to the summary and the manifest)
    clock: list[float | None] = [None]  # the end of the last interval counted in `idle`
    with deferred_interrupt() as asked:
        try:
            while True:
                try:
                    interrupted = interrupted or bool(asked)
                    for slot in slots + draining:
                        try:
                            for f in [f for f in slot.live if f.done()]:  # also those an interrupt skipped over
                                result = f.result()
                                slot.live.discard(f)
                                task_of.pop(f, None)
                                arrive(result)
                        except BrokenProcessPool:  # its worker died: the pool and every task in it are gone
                            flight = list(slot.live)
                            slot.live.clear()
                            broken(slot, flight, alone=len(flight) == 1)
                            close(slot)
                    for slot in [sl for sl in draining if not sl.live]:
                        draining.remove(slot)
                        close(slot, wait=False)
                    for i, slot in enumerate(slots):
                        if slot.retiring and not slot.live:
                            close(slot, wait=False)
                        if slot.pool is None and pending and (i >= early or not (built or own)):
                            continue  # forked once every problem is built (early: the first one, or at once)
                        # one task queued beyond the running one: the worker takes the next at once
                        # instead of waiting for this process to be scheduled and submit it
                        while not slot.retiring and len(slot.live) < 2 and next_task(slot) is not None:
                            pass
                        if slot.retiring and slot.live and not pending:
                            draining.append(slot)  # it finishes its tasks while its successor is forked now
                            slots[i] = slot = _Slot()
                            while not slot.retiring and len(slot.live) < 2 and next_task(slot) is not None:
                                pass
                    busy = min(workers, sum(1 for sl in slots + draining if sl.live))
                    if pending and not (interrupted or asked):
                        key = pending.pop(0)
                        _prebuild_one(key, builds[key], later)
                        if key[:5] in approach:
                            _prebuild_approach(key[:5])
                        built.add(key)
                        compile_next()
                    else:
                        pending.clear()
                        if not any_live():
                            if any(sl.retiring for sl in slots):
                                continue
                            break
                        # with a compile running or queued, look again every second to start the next
                        timeout = 1.0 if compiling or later else None
                        wait([f for sl in slots + draining for f in sl.live], timeout=timeout,
                             return_when=FIRST_COMPLETED)
                        compile_next()
                    if clock[0] is not None:
                        now = time.perf_counter()
                        idle.append((workers - busy) * (now - clock[0]))
                        clock[0] = now
                except KeyboardInterrupt:  # raised by the progress callback (a Ctrl-C itself only sets `asked`)
                    interrupted = True
        finally:
            for slot in slots + draining:
                close(slot)
            for pool in retired:  # their workers have exited (or exit now): reaped here
                pool.shutdown(wait=True)
            for _, bg in compiling:  # the batch is done: a copy still compiling would serve none of it
                bg.stop()
    return interrupted or bool(asked)


def _compile_warning() -> type[Warning]:
    from p2popt.problems.sqp import CompileWarning

    return CompileWarning


def _timed(call: Callable[[], Any]) -> float:
    """Wall seconds of ``call()``."""
    t0 = time.perf_counter()
    call()
    return time.perf_counter() - t0


def _run_dask(todo, out: Path, workers: int, scheduler: str | None, done, chunk_starts: int | None) -> None:
    """Run the jobs on a dask cluster: a whole job is one task (:func:`run_job`); a split one
    (:func:`chunk_plan`) is its chunks (:func:`solve_chunk`) and a last task (:func:`finish_job`) that
    dask starts once they are all done.
    """
    from p2popt.parallel import dask_client

    if not todo:
        return
    ranges = chunk_plan(todo, workers, chunk_starts)
    with dask_client(workers, scheduler) as client:
        from distributed import as_completed

        futures = []
        for job in todo:
            if len(ranges[job]) == 1:
                futures.append(client.submit(run_job, job, out, pure=False))
            else:
                chunks = [client.submit(solve_chunk, job, lo, hi, pure=False) for lo, hi in ranges[job]]
                futures.append(client.submit(finish_job, job, out, chunks, pure=False))
        for f in as_completed(futures):
            done(f.result())
