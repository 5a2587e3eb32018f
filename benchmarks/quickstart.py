"""The quickstart command's cost: CPU seconds per stage, wall and CPU of the whole process.

Usage::

    python benchmarks/quickstart.py                          # this tree, 3 runs
    python benchmarks/quickstart.py --runs 5 --baseline ../p2popt-before   # interleaved with another tree

Each run is a fresh ``python`` process doing what ``p2popt solve precise --object
examples/objects/nut.obj`` does (the CLI's own ``main``, default settings: xhand, 16 starts, the force
squeeze, approach trajectories of the best 3 valid grasps), with ``time.process_time`` read around its
stages: ``import`` (interpreter start-up and the CLI's imports), ``load`` (hand and object, with the
imports they pull in: trimesh, pinocchio...), ``build`` (the precision problem), ``solve`` (16 starts),
``squeeze`` (both force squeezes) and ``trajectories`` (the approach problem and its solves), and
``total``; the parent also reads each child's user + system CPU and wall time. With ``--baseline`` the
command runs alternately from this tree and from another source tree (each process gets that tree first
on ``PYTHONPATH``), so both see the same machine load; printed: medians per tree, the baseline / this
ratio, and whether both trees wrote the same result (every field but ``solve_time``). Timings are CPU
seconds on a machine that may be shared: compare trees only within one run.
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

# the child: the CLI's main with process_time around its stages (one JSON line on stdout)
CHILD = r"""
import json, sys, time
T = {}
import p2popt.cli as C
import p2popt.cli.solve as S
T["import"] = time.process_time()

def timed(mod, name, key):
    f = getattr(mod, name)
    def g(*a, **k):
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            T[key] = T.get(key, 0.0) + time.process_time() - t
    setattr(mod, name, g)

timed(S, "load_inputs", "load")
timed(S, "build_grasp_problem", "build")
timed(S, "with_squeeze", "squeeze")
timed(S, "with_trajectories", "trajectories")
run_solve = S.run_solve

def run_solve_timed(rep, name, problem, *a, **k):
    solve = problem.solve
    def g(*aa, **kk):
        t = time.process_time()
        try:
            return solve(*aa, **kk)
        finally:
            T["solve"] = time.process_time() - t
    problem.solve = g
    return run_solve(rep, name, problem, *a, **k)

S.run_solve = run_solve_timed
code = C.main(["solve", "precise", "--object", sys.argv[1], "--out", sys.argv[2], "--quiet"])
T["total"] = time.process_time()
T["exit"] = code
T["module"] = C.__file__
print(json.dumps(T))
"""


def run_once(tree: Path, out: Path) -> dict:
    """One child process of the quickstart from source tree ``tree``; its stage CPU, CPU and wall."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # run from the output's folder: ``python -c`` puts the working directory first on sys.path
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(NUT), str(out)], env=env, capture_output=True, text=True, cwd=out.parent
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
    args = ap.parse_args()
    trees = {"this": ROOT}
    if args.baseline:
        trees = {"baseline": Path(args.baseline).resolve(), "this": ROOT}
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        outs = {name: Path(tmp) / f"{name}.json" for name in trees}
        for _ in range(args.runs):
            for name, tree in trees.items():
                runs[name].append(run_once(tree, outs[name]))
        same = None
        if args.baseline:
            a, b = (_strip(json.loads(outs[n].read_text())) for n in trees)
            same = a == b
        results = {name: _summary(outs[name]) for name in trees}
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    cols = (*STAGES, "cpu", "wall")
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
        print(f"same result (every field but solve_time): {'yes' if same else 'NO'}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "same_result": same, "results": results}, indent=1))


if __name__ == "__main__":
    main()
