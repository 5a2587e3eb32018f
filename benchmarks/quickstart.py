"""The quickstart command's cost: CPU seconds per stage, wall and CPU of the whole process.

Usage::

    python benchmarks/quickstart.py                          # this tree, 3 runs
    python benchmarks/quickstart.py --runs 5 --baseline ../p2popt-before   # interleaved with another tree
    python benchmarks/quickstart.py --runs 5 --baseline ../p2popt-before --workers 2   # both on two workers

Each run is a fresh ``python`` process doing what ``p2popt solve precise --object
examples/objects/nut.obj`` does (the CLI's own ``main``, default settings: xhand, 16 starts on
``--workers`` processes (default 2), the force squeeze, approach trajectories of the best 3 valid grasps),
with the CPU time (this process and its finished children, i.e. the forked workers) and the wall time
read around its stages: ``import`` (interpreter start-up and the CLI's imports), ``load`` (hand and
object, with the imports they pull in: trimesh, pinocchio...), ``build`` (the precision problem),
``solve`` (16 starts), ``squeeze`` (both force squeezes) and ``trajectories`` (the approach solves, and
the approach problem's build where it was not made before: with workers a forked trajectory service builds
it from the load on, while this process builds and solves, and computes the trajectories; a child's CPU is
counted once it has ended, so the service's falls in ``trajectories``), and ``total``; the parent also reads each
child's user + system CPU and wall time. With ``--baseline`` the command runs alternately from this tree
and from another source tree (each process gets that tree first on ``PYTHONPATH``), so both see the same
machine load; printed: medians per tree (CPU seconds per stage, then wall seconds per stage), the
baseline / this ratio, and whether both trees wrote the same result (every field but ``solve_time``).
The machine may be shared: compare trees only within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NUT = ROOT / "examples" / "objects" / "nut.obj"
STAGES = ("import", "load", "build", "solve", "squeeze", "trajectories", "total")

# the child: the CLI's main with CPU (this process and its finished children) and wall time around its
# stages (one JSON line on stdout)
CHILD = r"""
import json, resource, sys, time
def cpu():  # this process and its finished children (the forked workers of --workers)
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
T, W = {}, {}
T0 = time.perf_counter() - time.process_time()  # about the process start
import os
import p2popt.cli as C
BLAS = getattr(C.base, "BLAS_THREADS_VARIABLE", None)
if BLAS and BLAS not in os.environ:  # as the tree's main sets it before NumPy's import (p2popt.cli.solve's)
    os.environ[BLAS] = "1"
import p2popt.cli.solve as S
T["import"], W["import"] = cpu(), time.perf_counter() - T0

def timed(mod, name, key):
    f = getattr(mod, name)
    def g(*a, **k):
        t, w = cpu(), time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            T[key] = T.get(key, 0.0) + cpu() - t
            W[key] = W.get(key, 0.0) + time.perf_counter() - w
    setattr(mod, name, g)

timed(S, "load_inputs", "load")
timed(S, "build_grasp_problem", "build")
timed(S, "with_squeeze", "squeeze")
timed(S, "with_trajectories", "trajectories")
if hasattr(S, "solve_forked"):  # the starts (on the workers when there are several)
    timed(S, "solve_forked", "solve")
else:  # a tree that solves them in this process: problem.solve inside run_solve
    run_solve = S.run_solve

    def run_solve_timed(rep, name, problem, *a, **k):
        solve = problem.solve
        def g(*aa, **kk):
            t, w = cpu(), time.perf_counter()
            try:
                return solve(*aa, **kk)
            finally:
                T["solve"], W["solve"] = cpu() - t, time.perf_counter() - w
        problem.solve = g
        return run_solve(rep, name, problem, *a, **k)

    S.run_solve = run_solve_timed
code = C.main(["solve", "precise", "--object", sys.argv[1], "--out", sys.argv[2], "--quiet", *sys.argv[3:]])
T["total"], W["total"] = cpu(), time.perf_counter() - T0
T["exit"] = code
T["module"] = C.__file__
T["wall_stages"] = W
print(json.dumps(T))
import p2popt.cli.base as B
if hasattr(B, "end_process"):  # as the console script's main() ends the process (a tree that has it)
    B.end_process(code)
"""


def run_once(tree: Path, out: Path, extra: tuple[str, ...] = ()) -> dict:
    """One child process of the quickstart from source tree ``tree`` (``extra``: more command options);
    its stage CPU, CPU and wall."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # run from the output's folder: ``python -c`` puts the working directory first on sys.path
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(NUT), str(out), *extra], env=env, capture_output=True, text=True,
        cwd=out.parent,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"the quickstart from {tree} failed (rc {proc.returncode}):\n{proc.stderr[-2000:]}")
    stages = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(stages.pop("module")).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"the child imported p2popt from outside {tree}")
    stages["cpu"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    stages["wall"] = wall
    return stages


def _strip(x):
    """A result without its wall-clock fields (``solve_time``)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k != "solve_time"}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _summary(out: Path) -> str:
    d = json.loads(out.read_text())
    traj = d.get("extra", {}).get("trajectories", {})
    valid = sum(1 for g in d["grasps"] if g.get("valid"))
    ok = sum(1 for t in traj.values() if t.get("success"))
    return f"{valid} / {len(d['grasps'])} valid, {ok} / {len(traj)} trajectories"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="processes per tree (medians are printed)")
    ap.add_argument("--baseline", default=None, help="another source tree (a checkout of p2popt) run alternately")
    ap.add_argument("--json", default=None, help="write every run's figures here")
    ap.add_argument("--workers", type=int, default=None,
                    help="run every tree with --workers N (without it the command picks 2 only while the load "
                    "average leaves a core idle, which back-to-back runs themselves soon do not)")
    ap.add_argument("--one-worker", action="store_true",
                    help="also run this tree with --workers 1 (its starts and trajectories in one process)")
    ap.add_argument("--two-workers", action="store_true",
                    help="also run this tree with --workers 2 (without --workers the command picks 2 only when "
                    "the load average leaves a core idle)")
    args = ap.parse_args()
    trees = {"this": ROOT}
    if args.baseline:
        trees = {"baseline": Path(args.baseline).resolve(), "this": ROOT}
    extra = {name: () if args.workers is None else ("--workers", str(args.workers)) for name in trees}
    if args.one_worker:
        trees["this --workers 1"], extra["this --workers 1"] = ROOT, ("--workers", "1")
    if args.two_workers:
        trees["this --workers 2"], extra["this --workers 2"] = ROOT, ("--workers", "2")
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {name: Path(tmp) / f"{name}.json" for name in trees}
        for _ in range(args.runs):
            for name, tree in trees.items():
                runs[name].append(run_once(tree, outs[name], extra[name]))
        same = None
        if len(trees) > 1:
            first, *others = (_strip(json.loads(outs[n].read_text())) for n in trees)
            same = all(o == first for o in others)
        results = {name: _summary(outs[name]) for name in trees}
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    for r in (r for rs in runs.values() for r in rs):
        r.update({f"{k} wall": v for k, v in r.pop("wall_stages").items()})
    cols = (*STAGES, "cpu", "wall", *(f"{s} wall" for s in STAGES))
    print(f"quickstart: p2popt solve precise --object examples/objects/nut.obj ({args.runs} runs per tree, "
          f"load average {load:.1f} at the end)")
    print("| tree | " + " | ".join(f"{c} s" for c in cols) + " | result |")
    print("|" + "---|" * (len(cols) + 2))
    med = {name: {c: statistics.median(r[c] for r in rs) for c in cols} for name, rs in runs.items()}
    for name in trees:
        print(f"| {name} | " + " | ".join(f"{med[name][c]:.2f}" for c in cols) + f" | {results[name]} |")
    if args.baseline:
        print("| baseline / this | " + " | ".join(
            f"{med['baseline'][c] / med['this'][c]:.2f}x" if med["this"][c] > 0 else "-" for c in cols) + " | |")
    if same is not None:
        print(f"same result in every variant (every field but solve_time): {'yes' if same else 'NO'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "same_result": same, "results": results}, indent=1))


if __name__ == "__main__":
    main()
