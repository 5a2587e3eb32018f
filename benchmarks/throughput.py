"""Dataset-scale synthesis throughput: valid grasps per second through the batch runner, per NLP solver.

Usage::

    python benchmarks/throughput.py                 # the full job set below, both solvers, 2 workers
    python benchmarks/throughput.py --quick         # fewer objects/starts (a smoke run)
    python benchmarks/throughput.py --seed 3 --json out.json
    python benchmarks/throughput.py --problems precise --trajectories   # also what trajectories cost

Both solver paths run the same jobs in the same run, end to end through
:func:`p2popt.batch.run_batch` (what ``p2popt batch ... --no-trajectories --workers 2`` calls): worker
processes, hand/object loading, problem building, every start's rounds, the FCL + real-mesh validity
check and the result files. Jobs:

* precise: xhand; m4-nut, pen, aa-battery, toast, asparagus; seeds ``seed, seed + 1``; 16 starts;
* power: allegro; cube-40mm, sphere-60mm, cylinder-30x80mm; seed ``seed``; 16 starts.

Each (problem, solver) runs in a fresh Python process, so each path pays its own interpreter start,
imports, hand loading, problem building and (SQP) compiled-function loading or compiling: the
figures are end to end. Printed per problem and solver: wall time of that process, valid grasps per
second (valid grasps of all jobs / that wall time), valid grasps per CPU second (CPU of the process
and all its children: the batch's worker processes and a C compiler if it ran; less sensitive to
other load on a shared machine), the wall time of the batch call alone, the compiled SQP derivative
functions in the disk cache at the start (``p2popt.problems.sqp.function_cache_dir``; a batch uses a
cached copy of its problems' expression, and compiles one only for a problem with at least
``p2popt.batch.COMPILE_MIN_STARTS`` starts, which these job sets do not reach; set
``P2POPT_CACHE_DIR`` to an empty folder to measure without), ms per start (median and p90 of the starts' own
``solve_time``: rounds + re-check, without building), NLP iterations per start (median), the
valid-start rate, and the ratios of the new path to IPOPT's (grasps/s, grasps per CPU-s and median ms
per start, measured in this run). The machine may be
shared: compare ratios, not absolute figures, across runs. Every figure comes from the result files
the batch wrote.

With ``--trajectories`` every solver's jobs run a second time with trajectories on (what ``p2popt batch``
does by default: the approach trajectory of every valid grasp, then the squeeze again), right after the
run without; printed: how many valid grasps got a trajectory, the extra CPU seconds per valid grasp
and per trajectory, and the valid grasps per second and per CPU second with trajectories.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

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


def _compiled_copies(cache: Path) -> set[Path]:
    """The compiled function libraries in the disk cache folder ``cache``."""
    return set(cache.glob("*.so")) if cache.is_dir() else set()


def run(js: JobSet) -> dict:
    """One batch in this process; CPU counted from the process start (imports included)."""
    from p2popt.batch import plan, run_batch
    from p2popt.results import SolveResult

    try:
        from p2popt.problems.sqp import function_cache_dir

        cache = function_cache_dir()
    except ImportError:  # a tree without compiled functions
        cache = Path(tempfile.gettempdir()) / "p2popt-no-cache"
    cached = _compiled_copies(cache)
    jobs = plan(js.problem, [js.hand], js.objects, js.seeds, starts=js.starts, trajectories=js.trajectories,
                solver=js.solver)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = run_batch(jobs, out, workers=js.workers)
        batch_wall, cpu = time.perf_counter() - t0, _cpu()
        errors = [o.message for o in summary.outcomes if o.status == "error"]
        results = [SolveResult.load(p) for p in sorted(Path(out).rglob("seed*.json"))]
    grasps = [g for r in results for g in r.grasps]
    n_valid = sum(g.valid for g in grasps)
    attempts = [t for r in results for t in (r.extra.get("trajectories") or {}).values()]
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
        "jobs": len(jobs),
        "starts": len(grasps),
        "valid": int(n_valid),
        "batch_wall_s": batch_wall,
        "cpu_s": cpu,
        "compiled_now": len(_compiled_copies(cache) - cached),
        "cached_copies": len(cached),
        "ms_per_start_median": float(np.median(ms)),
        "ms_per_start_p90": float(np.percentile(ms, 90)),
        "iterations_median": float(np.median(iters)),
        "valid_rate": n_valid / max(len(grasps), 1),
        "per_object": {k: {"valid": v, "starts": n} for k, (v, n) in per_object.items()},
        "trajectories": js.trajectories,
        "trajectory_attempts": len(attempts),
        "trajectories_found": sum(bool(t["success"]) for t in attempts),
        "with_trajectory": sum(g.trajectory is not None for g in grasps if g.valid),
        "errors": errors,
    }


def run_fresh(js: JobSet) -> dict:
    """:func:`run` in a fresh Python process; adds the process's wall time and the rates."""
    spec = json.dumps(asdict(js))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--one", spec], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{js.problem} {js.solver} failed:\n{proc.stderr[-2000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r["wall_s"] = wall
    r["valid_per_s"] = r["valid"] / wall
    r["valid_per_cpu_s"] = r["valid"] / r["cpu_s"] if r["cpu_s"] > 0 else float("nan")
    return r


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--one":  # the child process of run_fresh
        print(json.dumps(run(JobSet(**json.loads(sys.argv[2])))))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two precise objects x one seed, one power object, 8 starts")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the jobs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solvers", default="ipopt,sqp", help="comma-separated; the first is the baseline")
    ap.add_argument("--problems", default="precise,power")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--trajectories", action="store_true",
                    help="also run every solver's jobs with trajectories on and print what they cost")
    args = ap.parse_args()
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    problems = [p.strip() for p in args.problems.split(",") if p.strip()]
    if args.quick:
        cases = {
            "precise": ("xhand", PRECISE[:2], [args.seed], 8),
            "power": ("allegro", POWER[:1], [args.seed], 4),
        }
    else:
        cases = {
            "precise": ("xhand", PRECISE, [args.seed, args.seed + 1], 16),
            "power": ("allegro", POWER, [args.seed], 16),
        }
    rows, traj_rows = [], []
    for problem in problems:
        hand, objects, seeds, starts = cases[problem]
        for solver in solvers:
            js = JobSet(problem, hand, objects, seeds, starts, solver, args.workers)
            r = run_fresh(js)
            rows.append(r)
            _print_run(r)
            if args.trajectories:
                t = run_fresh(replace(js, trajectories=True))
                _print_run(t)
                traj_rows.append((r, t))
    print()
    print(
        "| problem | solver | starts | valid | rate | wall s | CPU s | valid grasps/s | per CPU-s "
        "| ms/start median | p90 "
        f"| x {solvers[0]} (grasps/s) | x {solvers[0]} (per CPU-s) | x {solvers[0]} (ms/start) | target |"
    )
    print("|---" * 15 + "|")
    for r in rows:
        base = next(b for b in rows if b["problem"] == r["problem"] and b["solver"] == solvers[0])
        ratio_rate = r["valid_per_s"] / base["valid_per_s"] if base["valid_per_s"] > 0 else float("nan")
        ratio_cpu = r["valid_per_cpu_s"] / base["valid_per_cpu_s"] if base["valid_per_cpu_s"] > 0 else float("nan")
        ratio_ms = base["ms_per_start_median"] / r["ms_per_start_median"]
        target = TARGETS[r["problem"]]
        print(
            f"| {r['problem']} | {r['solver']} | {r['starts']} | {r['valid']} | {r['valid_rate']:.1%} | "
            f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['valid_per_s']:.2f} | {r['valid_per_cpu_s']:.2f} | "
            f"{r['ms_per_start_median']:.1f} | "
            f"{r['ms_per_start_p90']:.1f} | "
            f"{ratio_rate:.2f} | {ratio_cpu:.2f} | {ratio_ms:.2f} | "
            f">= {target:g}: {'met' if r['valid_per_s'] >= target else 'not met'} |"
        )
    print()
    for r in rows:
        objs = ", ".join(f"{k} {v['valid']}/{v['starts']}" for k, v in r["per_object"].items())
        print(f"{r['problem']} {r['solver']}: {objs}")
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
    if args.json:
        out = {"args": vars(args), "rows": rows, "trajectory_rows": [t for _, t in traj_rows]}
        Path(args.json).write_text(json.dumps(out, indent=2))


def _print_run(r: dict) -> None:
    print(
        f"{r['problem']:8s} {r['solver']:6s} {'traj ' if r['trajectories'] else ''}"
        f"{r['valid']:4d}/{r['starts']:<4d} valid in {r['wall_s']:6.1f} s "
        f"(batch {r['batch_wall_s']:.1f} s; compiled copies: {r['cached_copies']} cached, "
        f"{r['compiled_now']} made now): "
        f"{r['valid_per_s']:6.2f} valid grasps/s ({r['valid_per_cpu_s']:.2f} per CPU-s), "
        f"{r['ms_per_start_median']:7.1f} ms/start median, "
        f"{r['ms_per_start_p90']:7.1f} p90, {r['iterations_median']:5.0f} it/start, "
        f"valid rate {r['valid_rate']:.1%}"
        + (f", {r['trajectories_found']}/{r['trajectory_attempts']} trajectories" if r["trajectories"] else "")
        + (f"  ERRORS: {r['errors']}" if r["errors"] else ""),
        flush=True,
    )


if __name__ == "__main__":
    main()
