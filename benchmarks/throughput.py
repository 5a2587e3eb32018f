"""Dataset-scale synthesis throughput: valid grasps per second through the batch runner, per NLP solver.

Usage::

    python benchmarks/throughput.py                 # the issue's jobs (both solvers) and the dataset set, 2 workers
    python benchmarks/throughput.py --quick         # fewer objects/starts (a smoke run)
    python benchmarks/throughput.py --scales dataset --compare-split   # chunks of starts against whole jobs
    python benchmarks/throughput.py --seed 3 --json out.json
    python benchmarks/throughput.py --problems precise --trajectories   # also what trajectories cost

Every solver path runs the same jobs in the same run, end to end through
:func:`p2popt.batch.run_batch` (what ``p2popt batch ... --no-trajectories --workers 2`` calls): worker
processes, hand/object loading, problem building, every start's rounds, the FCL + real-mesh validity
check and the result files. Two job sets (``--scales``):

* ``issue``, the issue's own jobs, every solver of ``--solvers``:
  precise: xhand; m4-nut, pen, aa-battery, toast, asparagus; seeds ``seed, seed + 1``; 16 starts (160);
  power: allegro; cube-40mm, sphere-60mm, cylinder-30x80mm; seed ``seed``; 16 starts (48);
* ``dataset``, the same hands, objects and 16 starts per job over more seeds (``--dataset-seeds``,
  default 40 precise seeds = 3,200 starts, 16 power seeds = 768 starts: long enough that the ~2 s of
  interpreter start and imports is a few per cent of the run, as in a dataset of tens of thousands of
  grasps), solvers ``--dataset-solvers`` (default the new path only).

Each (set, problem, solver) runs in a fresh Python process, so each pays its own interpreter start,
imports, hand loading, problem building and (SQP) compiled-function loading or compiling: the
figures are end to end. Printed per row: wall time of that process, valid grasps per second (valid
grasps of all jobs / that wall time), valid grasps per CPU second (CPU of the process and all its
children: the batch's worker processes and a C compiler if it ran; less sensitive to other load on a
shared machine), ms per start (median and p90 of the starts' own ``solve_time``: rounds + re-check,
without building; wall time, so other load on the machine inflates it; beside it, on the one-line summary,
the workers' CPU per start: the CPU of the batch's worker processes, squeeze and merging included, over the
starts), NLP iterations per start (median), the valid-start rate and the ratios of each path
to the first solver's in this run; then where the wall time went (interpreter start, imports, the
batch's setup in the parent: loading, building, compiled copies; the solve phase) and the **steady
state**: valid grasps per second of the solve phase alone (startup excluded; labelled so, never mixed
with the end-to-end figure the targets are judged by), valid grasps per CPU second of the solve phase,
and the share of worker time the scheduling left idle (``BatchSummary.idle_worker_seconds``). Compiled
SQP derivative functions: the copies in the disk cache at the start (``function_cache_dir``) and the
copies that appeared during the run ("made now"; on a shared cache other processes' count too); a batch
compiles a missing copy only for a problem whose SQP iteration budget reaches its kind's
``p2popt.batch.COMPILE_MIN_ITERATIONS`` (only the dataset set's power jobs do), in a background process
while the workers solve on the virtual machine; ``--cold-cache`` runs every row with an empty cache, and
``--compile-in-parent`` adds each row again right after it with the copies compiled in the batch's parent
before it feeds more workers (``p2popt.batch.BACKGROUND_COMPILES`` off: the earlier behaviour).
``--compare-split`` also runs the new path with every job in one task (no chunks of
starts). The machine may be shared: compare ratios within a run, not absolute figures across runs.
Every figure comes from the result files the batch wrote.

With ``--trajectories`` every solver's jobs run a second time with trajectories on (what ``p2popt batch``
does by default: the approach trajectory of every valid grasp, then the squeeze again), right after the
run without; printed: how many valid grasps got a trajectory, the extra CPU seconds per valid grasp
and per trajectory, and the valid grasps per second and per CPU second with trajectories.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

PRECISE = ["m4-nut", "pen", "aa-battery", "toast", "asparagus"]
POWER = ["cube-40mm", "sphere-60mm", "cylinder-30x80mm"]
TARGETS = {"precise": 50.0, "power": 10.0}


def _cpu() -> float:
    """CPU seconds of this process and its finished children (the batch's worker processes)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


@dataclass(frozen=True)
class JobSet:
    """The jobs of one benchmark row: ``problem`` on ``hand`` x ``objects`` x ``seeds``, ``starts`` each,
    solved by ``solver`` on ``workers`` processes, with or without approach trajectories."""

    problem: str
    hand: str
    objects: list[str]
    seeds: list[int]
    starts: int
    solver: str
    workers: int
    trajectories: bool = False
    scale: str = "issue"
    chunk_starts: int | None = None
    compile_in_parent: bool = False
    timeline: bool = False
    settings: tuple = ()  # non-default problem settings ((name, value), ...)


def _compiled_copies(cache: Path) -> set[Path]:
    """The compiled function libraries in the disk cache folder ``cache``."""
    return set(cache.glob("*.so")) if cache.is_dir() else set()


def _record_timeline(log: Path, t_start: float) -> None:
    """Log every build of the batch's parent, every worker fork and every worker task (what, when, CPU) as JSON
    lines in ``log``: the batch's task functions and its worker pool are wrapped (forked workers inherit the
    wrappers; a task is pickled by name, which now names the wrapper)."""
    from p2popt import batch, parallel

    def write(**rec) -> None:
        with log.open("a") as fh:
            fh.write(json.dumps({"pid": os.getpid(), **rec}) + "\n")

    def wrapped(name: str):
        fn = getattr(batch, name)

        def call(*args, **kw):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn(*args, **kw)
            what = f"{args[0][2]}" if name == "_prebuild_one" else f"{_slug(args[0].object)}/{args[0].seed}"
            if name == "solve_chunk":
                what += f" {args[1]}-{args[2]}"
            write(ev=name, what=what, t0=t0 - t_start, t1=time.perf_counter() - t_start, cpu=time.process_time() - c0,
                  starts=(args[2] - args[1]) if name == "solve_chunk" else (args[0].starts if name == "run_job" else 0))
            return out

        call.__name__, call.__qualname__, call.__module__ = fn.__name__, fn.__qualname__, fn.__module__
        setattr(batch, name, call)

    for name in ("_prebuild_one", "solve_chunk", "run_job", "finish_job"):
        wrapped(name)
    pool = parallel.worker_pool

    def forked(*args, **kw):
        write(ev="fork", t0=time.perf_counter() - t_start)
        return pool(*args, **kw)

    parallel.worker_pool = forked


def _timeline(log: Path, t_end: float, n_workers: int) -> dict:
    """:func:`_timeline_summary`, the log removed."""
    try:
        return _timeline_summary(log, t_end, n_workers)
    finally:
        log.unlink(missing_ok=True)


def _slug(spec: str) -> str:
    return Path(str(spec)).stem


def _timeline_summary(log: Path, t_end: float, n_workers: int) -> dict:
    """Per worker process: when it was forked, its tasks (start, end, CPU), its first and last task; the
    parent's builds; the batch's tail (from the last moment all ``n_workers`` ran a task to the end) and its
    idle cores (core-seconds from the first fork on with fewer than ``n_workers`` tasks and builds running)."""
    events = [json.loads(line) for line in log.read_text().splitlines()] if log.is_file() else []
    builds = [e for e in events if e["ev"] == "_prebuild_one"]
    forks = sorted(e["t0"] for e in events if e["ev"] == "fork")
    tasks = sorted((e for e in events if e["ev"] in ("solve_chunk", "run_job", "finish_job")), key=lambda e: e["t0"])
    workers: dict[int, list] = {}
    for e in tasks:
        workers.setdefault(e["pid"], []).append(e)
    # the tail: from the last moment every worker ran a task to the end of the batch call
    marks = sorted([(e["t0"], 1) for e in tasks] + [(e["t1"], -1) for e in tasks])
    running, full = 0, float("nan")
    for t, step in marks:
        if running >= n_workers and step < 0:
            full = t
        running += step
    # core-seconds without work from the first fork to the end: fewer than ``n_workers`` processes running a
    # task or (the parent) a build; unlike idle_worker_seconds, a worker not yet forked while the parent builds
    # is no idle core
    busy = sorted([(e["t0"], 1) for e in tasks + builds] + [(e["t1"], -1) for e in tasks + builds])
    idle_cores, level, last = 0.0, 0, forks[0] if forks else t_end
    for t, step in busy + [(t_end, 0)]:
        if t > last:
            idle_cores += max(0, n_workers - level) * (t - last)
            last = t
        level += step
    return {
        "idle_core_s": idle_cores,
        "builds": [(e["what"], e["t0"], e["t1"], e["cpu"]) for e in builds],
        "forks": forks,
        "tasks": [(list(workers).index(e["pid"]), e["ev"], e["what"], e["t0"], e["t1"], e["cpu"], e["starts"])
                  for e in tasks],
        "workers": len(workers),
        "task_cpu_s": sum(e["cpu"] for e in tasks),
        "solve_task_cpu_s": sum(e["cpu"] for e in tasks if e["ev"] != "finish_job"),
        "finish_cpu_s": sum(e["cpu"] for e in tasks if e["ev"] == "finish_job"),
        "build_cpu_s": sum(e["cpu"] for e in builds),
        "first_task_s": tasks[0]["t0"] if tasks else float("nan"),
        "tail_s": t_end - full,
        "end_s": t_end,
    }


def run(js: JobSet, t_start: float) -> dict:
    """One batch in this process; CPU counted from the process start (imports included).

    Phases (wall, from ``t_start``, this process's start): ``startup`` = interpreter, imports and the
    batch's setup in the parent before its first worker is forked (``BatchSummary.setup_seconds``: the
    hand, the objects and the first problem's build with its compiled copy; the other builds overlap the
    first worker's solves, :data:`p2popt.batch.OVERLAP_BUILDS`; in a tree without it, every build,
    :func:`p2popt.batch._prebuild`, timed apart), ``solve`` = the rest of the batch call (the workers
    solving, checking and writing every job).
    """
    t_imports = time.perf_counter()
    try:  # the process starts as ``p2popt batch``'s does (p2popt.cli.base.main): modules the libraries import
        # and no command uses deferred (which imports the command line's click and rich, as the command pays)
        from p2popt.cli.deferred import defer
    except ImportError:  # a tree without it
        pass
    else:
        defer()
    from p2popt import batch
    from p2popt.batch import plan, run_batch
    from p2popt.parallel import can_fork
    from p2popt.results import SolveResult

    try:
        from p2popt.problems.sqp import function_cache_dir

        cache = function_cache_dir()
    except ImportError:  # a tree without compiled functions
        cache = Path(tempfile.gettempdir()) / "p2popt-no-cache"
    cached = _compiled_copies(cache)
    jobs = plan(js.problem, [js.hand], js.objects, js.seeds, starts=js.starts, trajectories=js.trajectories,
                solver=js.solver, settings=tuple(tuple(kv) for kv in js.settings))  # imports the problem's modules
    if js.compile_in_parent:  # the compile rule's copies compiled in the parent, before it feeds more workers
        batch.BACKGROUND_COMPILES = False
    log = Path(tempfile.gettempdir()) / f"throughput-timeline-{os.getpid()}.jsonl"
    if js.timeline:
        log.unlink(missing_ok=True)
        _record_timeline(log, t_start)
    t_setup, cpu_setup0 = time.perf_counter(), _cpu()
    overlap = hasattr(batch, "OVERLAP_BUILDS")  # run_batch reports its setup (the part before any worker)
    if js.workers > 1 and can_fork() and not overlap:
        batch._prebuild(jobs)  # what run_batch does first; timed apart (run_batch finds it all cached)
    t_solve, cpu_solve0 = time.perf_counter(), _cpu()
    with tempfile.TemporaryDirectory() as out:
        summary = run_batch(jobs, out, workers=js.workers, chunk_starts=js.chunk_starts)
        t_end, cpu = time.perf_counter(), _cpu()
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # the batch's workers (and a compiler), joined by now
        worker_cpu = kids.ru_utime + kids.ru_stime
        errors = [o.message for o in summary.outcomes if o.status == "error"]
        results = [SolveResult.load(p) for p in sorted(Path(out).rglob("seed*.json"))]
    if overlap and summary.setup_seconds is not None:  # the batch's serial part: until its first worker
        t_solve += summary.setup_seconds
        cpu_solve0 += summary.setup_cpu_seconds
    phases = {
        "interpreter_s": t_imports - t_start,
        "imports_s": t_setup - t_imports,
        "setup_s": t_solve - t_setup,
        "setup_cpu_s": cpu_solve0 - cpu_setup0,
        "startup_s": t_solve - t_start,
        "startup_cpu_s": cpu_solve0,
        "solve_s": t_end - t_solve,
        "solve_cpu_s": cpu - cpu_solve0,
    }
    grasps = [g for r in results for g in r.grasps]
    n_valid = sum(g.valid for g in grasps)
    attempts = [t for r in results for t in (r.extra.get("trajectories") or {}).values()]
    import numpy as np  # here, not at the top: the child's "interpreter" phase is then the interpreter's alone

    ms = np.array([g.solve_time * 1e3 for g in grasps]) if grasps else np.array([np.nan])
    iters = np.array([g.iterations for g in grasps]) if grasps else np.array([np.nan])
    per_object = {}
    for r in results:
        name = r.object.get("name", "?") if isinstance(r.object, dict) else str(r.object)
        v, n = per_object.get(name, (0, 0))
        per_object[name] = (v + len(r.valid), n + len(r.grasps))
    return {
        "problem": js.problem,
        "solver": js.solver,
        "scale": js.scale,
        "split": js.chunk_starts is None,
        "compile_in_parent": js.compile_in_parent,
        "jobs": len(jobs),
        "starts": len(grasps),
        "valid": int(n_valid),
        "batch_wall_s": phases["setup_s"] + phases["solve_s"],
        "cpu_s": cpu,
        **phases,
        "steady_valid_per_s": n_valid / phases["solve_s"],
        "idle_worker_s": summary.idle_worker_seconds,
        "compiled_now": len(_compiled_copies(cache) - cached),
        "cached_copies": len(cached),
        "ms_per_start_median": float(np.median(ms)),
        "worker_cpu_ms_per_start": 1e3 * worker_cpu / max(len(grasps), 1),
        "worker_cpu_s": worker_cpu,
        "parent_cpu_s": cpu - worker_cpu,  # this process: interpreter, imports, setup, builds, the batch's dispatch
        "ms_per_start_p90": float(np.percentile(ms, 90)),
        "iterations_median": float(np.median(iters)),
        "valid_rate": n_valid / max(len(grasps), 1),
        "per_object": {k: {"valid": v, "starts": n} for k, (v, n) in per_object.items()},
        "trajectories": js.trajectories,
        "workers": js.workers,
        "trajectory_attempts": len(attempts),
        "trajectories_found": sum(bool(t["success"]) for t in attempts),
        "with_trajectory": sum(g.trajectory is not None for g in grasps if g.valid),
        "errors": errors,
        "timeline": _timeline(log, t_end - t_start, js.workers) if js.timeline else None,
    }


def run_fresh(js: JobSet, cache_dir: str | None = None) -> dict:
    """:func:`run` in a fresh Python process (with ``P2POPT_CACHE_DIR=cache_dir`` when given); adds the
    process's wall time and the rates."""
    spec = json.dumps(asdict(js))
    t0 = time.perf_counter()
    env = dict(os.environ, **({"P2POPT_CACHE_DIR": cache_dir} if cache_dir else {}))
    try:  # the command line's process loads OpenBLAS with one thread (p2popt.cli.base.main sets the variable)
        from p2popt.cli.base import BLAS_THREADS_VARIABLE

        env.setdefault(BLAS_THREADS_VARIABLE, "1")
    except ImportError:  # a tree whose command line does not
        pass
    proc = subprocess.run([sys.executable, __file__, "--one", spec, repr(time.time())], capture_output=True, text=True,
                          check=False, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{js.problem} {js.solver} failed:\n{proc.stderr[-2000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r["wall_s"] = wall
    r["valid_per_s"] = r["valid"] / wall
    r["valid_per_cpu_s"] = r["valid"] / r["cpu_s"] if r["cpu_s"] > 0 else float("nan")
    return r


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--one":  # the child process of run_fresh
        t_start = time.perf_counter() - max(time.time() - float(sys.argv[3]), 0.0)  # when it was launched
        print(json.dumps(run(JobSet(**json.loads(sys.argv[2])), t_start)))
        # the process ends as ``p2popt batch``'s does (p2popt.cli.base.end_process, not imported here: it
        # imports click and rich): the exit handlers, the streams flushed, no interpreter teardown
        import atexit

        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two precise objects x one seed, one power object, 8 starts")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the jobs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solvers", default="ipopt,sqp", help="comma-separated; the first is the baseline")
    ap.add_argument("--problems", default="precise,power")
    ap.add_argument("--scales", default="issue,dataset",
                    help="job sets: 'issue' (the issue's) and/or 'dataset' (the same jobs over more seeds)")
    ap.add_argument("--dataset-solvers", default="sqp",
                    help="solvers of the dataset-scale set (default: the new path; IPOPT's power set takes minutes)")
    ap.add_argument("--dataset-seeds", default="40,16", metavar="PRECISE,POWER",
                    help="seeds of the dataset-scale set per problem (from --seed)")
    ap.add_argument("--compare-split", action="store_true",
                    help="also run the new path with every job in one task (no chunks of starts)")
    ap.add_argument("--cold-cache", action="store_true",
                    help="every run with an empty compiled-function cache (P2POPT_CACHE_DIR: a new folder each)")
    ap.add_argument("--compile-in-parent", action="store_true",
                    help="also run every row with the compile rule's copies compiled in the batch's parent "
                         "(p2popt.batch.BACKGROUND_COMPILES off) right after it, alternated")
    ap.add_argument("--timeline", action="store_true",
                    help="also log and print each row's timeline: the parent's builds, the forks, every worker task "
                         "(start, end, CPU) and the tail")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--trajectories", action="store_true",
                    help="also run every solver's jobs with trajectories on and print what they cost")
    ap.add_argument("--power-derivatives", choices=("ad", "chain"), default=None,
                    help="the power problem's PowerSettings.derivatives (default: its default, 'ad')")
    args = ap.parse_args()
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    problems = [p.strip() for p in args.problems.split(",") if p.strip()]
    scales = [s.strip() for s in args.scales.split(",") if s.strip()]
    n_precise, n_power = (int(x) for x in args.dataset_seeds.split(","))
    s0 = args.seed
    if args.quick:
        cases = {
            ("issue", "precise"): ("xhand", PRECISE[:2], [s0], 8),
            ("issue", "power"): ("allegro", POWER[:1], [s0], 4),
            ("dataset", "precise"): ("xhand", PRECISE[:2], list(range(s0, s0 + 3)), 8),
            ("dataset", "power"): ("allegro", POWER[:1], list(range(s0, s0 + 2)), 4),
        }
    else:
        cases = {
            ("issue", "precise"): ("xhand", PRECISE, [s0, s0 + 1], 16),
            ("issue", "power"): ("allegro", POWER, [s0], 16),
            ("dataset", "precise"): ("xhand", PRECISE, list(range(s0, s0 + n_precise)), 16),
            ("dataset", "power"): ("allegro", POWER, list(range(s0, s0 + n_power)), 16),
        }
    dataset_solvers = [s.strip() for s in args.dataset_solvers.split(",") if s.strip()]
    rows, traj_rows = [], []
    with tempfile.TemporaryDirectory() as caches:
        runs = 0

        def fresh(js: JobSet) -> dict:
            nonlocal runs
            runs += 1
            r = run_fresh(js, str(Path(caches) / f"run{runs}") if args.cold_cache else None)
            _print_run(r)
            return r

        for scale in scales:
            for problem in problems:
                hand, objects, seeds, starts = cases[(scale, problem)]
                for solver in solvers if scale == "issue" else dataset_solvers:
                    chain = problem == "power" and args.power_derivatives
                    extra = (("derivatives", args.power_derivatives),) if chain else ()
                    js = JobSet(problem, hand, objects, seeds, starts, solver, args.workers, scale=scale,
                                timeline=args.timeline, settings=extra)
                    r = fresh(js)
                    rows.append(r)
                    if args.compile_in_parent:
                        rows.append(fresh(replace(js, compile_in_parent=True)))
                    if args.compare_split and solver == (solvers[-1] if scale == "issue" else dataset_solvers[-1]):
                        rows.append(fresh(replace(js, chunk_starts=starts)))
                    if args.trajectories:
                        traj_rows.append((r, fresh(replace(js, trajectories=True))))
    print()
    print("Whole process (interpreter start, imports, loading, building, solving, result files), 2 workers:")
    print()
    print(
        "| set | problem | solver | chunks | starts | valid | rate | wall s | CPU s | valid grasps/s | per CPU-s "
        "| ms/start median | p90 "
        f"| x {solvers[0]} (grasps/s) | x {solvers[0]} (per CPU-s) | x {solvers[0]} (ms/start) | target |"
    )
    print("|---" * 17 + "|")
    for r in rows:
        base = next((b for b in rows if b["problem"] == r["problem"] and b["solver"] == solvers[0]
                     and b["scale"] == r["scale"] and b["split"]), None)

        def ratio(a: float, b: float, known: bool = base is not None) -> str:
            return f"{a / b:.2f}" if known and b > 0 else "-"

        target = TARGETS[r["problem"]]
        print(
            f"| {r['scale']} | {r['problem']} | {r['solver']} | {_chunks(r)} | "
            f"{r['starts']} | {r['valid']} | {r['valid_rate']:.1%} | "
            f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['valid_per_s']:.2f} | {r['valid_per_cpu_s']:.2f} | "
            f"{r['ms_per_start_median']:.1f} | "
            f"{r['ms_per_start_p90']:.1f} | "
            f"{ratio(r['valid_per_s'], base['valid_per_s'] if base else 0)} | "
            f"{ratio(r['valid_per_cpu_s'], base['valid_per_cpu_s'] if base else 0)} | "
            f"{ratio(base['ms_per_start_median'] if base else 0, r['ms_per_start_median'])} | "
            f">= {target:g}: {'met' if r['valid_per_s'] >= target else 'not met'} |"
        )
    print()
    print("Where the wall time goes, and the steady state (valid grasps per second of the solve phase: the")
    print("batch call after its setup, i.e. without interpreter start, imports, loading, building, compiling):")
    print()
    print("| set | problem | solver | chunks | interpreter s | imports s | setup s (CPU s) | compiled now "
          "| startup s | solve s | solve CPU s | steady valid grasps/s | steady per CPU-s | workers idle |")
    print("|---" * 14 + "|")
    for r in rows:
        idle = r["idle_worker_s"]
        share = idle / (r["solve_s"] * r["workers"]) if idle is not None and r["solve_s"] > 0 else float("nan")
        print(
            f"| {r['scale']} | {r['problem']} | {r['solver']} | {_chunks(r)} | "
            f"{r['interpreter_s']:.2f} | {r['imports_s']:.2f} | {r['setup_s']:.2f} ({r['setup_cpu_s']:.2f}) | "
            f"{r['compiled_now']} | {r['startup_s']:.2f} | {r['solve_s']:.2f} | {r['solve_cpu_s']:.1f} | "
            f"{r['steady_valid_per_s']:.2f} | {r['valid'] / max(r['solve_cpu_s'], 1e-9):.2f} | {share:.0%} |"
        )
    print()
    for r in rows:
        objs = ", ".join(f"{k} {v['valid']}/{v['starts']}" for k, v in r["per_object"].items())
        print(f"{r['scale']} {r['problem']} {r['solver']}{'' if r['split'] else ' (no chunks)'}"
              f"{' (compile in parent)' if r.get('compile_in_parent') else ''}: {objs}")
    if traj_rows:
        print()
        print(
            "| problem | solver | valid (off / on) | trajectories found | CPU s off | CPU s on "
            "| extra CPU ms per valid grasp | per trajectory found | valid grasps/s on | per CPU-s on |"
        )
        print("|---" * 10 + "|")
        for off, on in traj_rows:
            extra = on["cpu_s"] - off["cpu_s"]
            print(
                f"| {on['problem']} | {on['solver']} | {off['valid']} / {on['valid']} | "
                f"{on['trajectories_found']} / {on['trajectory_attempts']} | {off['cpu_s']:.1f} | {on['cpu_s']:.1f} | "
                f"{1e3 * extra / max(on['valid'], 1):.0f} | {1e3 * extra / max(on['trajectories_found'], 1):.0f} | "
                f"{on['valid_per_s']:.2f} | {on['valid_per_cpu_s']:.2f} |"
            )
    for r in rows:
        if r.get("timeline"):
            _print_timeline(r)
    if args.json:
        out = {"args": vars(args), "rows": rows, "trajectory_rows": [t for _, t in traj_rows]}
        Path(args.json).write_text(json.dumps(out, indent=2))


def _chunks(r: dict) -> str:
    """The chunks column: ``auto`` or ``none``, and whether the compile rule's copies compiled in the parent."""
    return ("auto" if r["split"] else "none") + (", compile in parent" if r.get("compile_in_parent") else "")


def _print_timeline(r: dict) -> None:
    """A row's timeline (seconds from its process's start; CPU seconds of each build and task)."""
    tl = r["timeline"]
    n = max(r["starts"], 1)
    print()
    print(f"Timeline, {r['scale']} {r['problem']} {r['solver']} (s from the process start; CPU s): "
          f"builds {tl['build_cpu_s']:.2f} CPU-s, forks at {', '.join(f'{t:.2f}' for t in tl['forks'])}, first task "
          f"at {tl['first_task_s']:.2f}; worker tasks {tl['task_cpu_s']:.2f} CPU-s "
          f"({1e3 * tl['solve_task_cpu_s'] / n:.1f} ms per start solving, {tl['finish_cpu_s']:.2f} merging); "
          f"cores idle {tl['idle_core_s']:.2f} s from the first fork; tail {tl['tail_s']:.2f} s "
          f"(from the last moment every worker had a task to the batch's end at {tl['end_s']:.2f})")
    for what, t0, t1, cpu in tl["builds"]:
        print(f"  parent    {t0:6.2f} - {t1:6.2f}  cpu {cpu:5.2f}  build {what}")
    for w, ev, what, t0, t1, cpu, k in tl["tasks"]:
        per = f" ({1e3 * cpu / k:.0f} ms/start)" if k else ""
        print(f"  worker {w:<2d} {t0:6.2f} - {t1:6.2f}  cpu {cpu:5.2f}  {ev} {what}{per}")


def _print_run(r: dict) -> None:
    print(
        f"{r['scale']:7s} {r['problem']:8s} {r['solver']:6s} {'' if r['split'] else 'no chunks '}"
        f"{'compile in parent ' if r.get('compile_in_parent') else ''}"
        f"{'traj ' if r['trajectories'] else ''}"
        f"{r['valid']:4d}/{r['starts']:<4d} valid in {r['wall_s']:6.1f} s "
        f"(startup {r['startup_s']:.1f} s, solving {r['solve_s']:.1f} s: {r['steady_valid_per_s']:.2f} valid/s steady; "
        f"compiled copies: {r['cached_copies']} cached, "
        f"{r['compiled_now']} made now): "
        f"{r['valid_per_s']:6.2f} valid grasps/s ({r['valid_per_cpu_s']:.2f} per CPU-s), "
        f"{r['ms_per_start_median']:7.1f} ms/start median ({r.get('worker_cpu_ms_per_start', float('nan')):.1f} "
        f"ms of worker CPU per start), "
        f"{r['ms_per_start_p90']:7.1f} p90, {r['iterations_median']:5.0f} it/start, "
        f"valid rate {r['valid_rate']:.1%}"
        + (f", {r['trajectories_found']}/{r['trajectory_attempts']} trajectories" if r["trajectories"] else "")
        + (f"  ERRORS: {r['errors']}" if r["errors"] else ""),
        flush=True,
    )


if __name__ == "__main__":
    main()
