"""Approach trajectories: the SQP default against the IPOPT reference on the same solved grasps.

Usage::

    python benchmarks/approach.py            # the quickstart nut's best 3 + m4-nut/pen/aa-battery best 6
    python benchmarks/approach.py --quick    # the quickstart nut only
    python benchmarks/approach.py --json out.json

Grasps: xhand precision grasps (16 starts, ``--seed``, the force squeeze applied, as the CLI does) of
``examples/objects/nut.obj`` (the best 3 valid: what ``p2popt solve precise`` gives trajectories) and of
the built-ins m4-nut, pen and aa-battery (the best 6 valid each). For every object one approach problem
per solver is built (timed), then every grasp's approach is solved by each solver in turn (interleaved,
so both see the same machine load). With ``--fallback`` the SQP's trajectories that fail a check are
solved again by IPOPT (``ApproachSettings(fallback=APPROACH_IPOPT)``; that build and solve count in the
SQP's solve time). Printed per solver: trajectories found, CPU seconds of the builds
and of the solves, CPU per trajectory, NLP iterations and rounds (medians), the failure reasons, and
the IPOPT / SQP CPU ratio. The checks are :meth:`p2popt.problems.approach.ApproachProblem.evaluate`'s
(FCL at every knot, the lines, the limits), the same for both. One BLAS thread, as the CLI runs.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import Counter
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from p2popt.forces import ForceSettings, attach_squeeze
from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.problems.approach_settings import APPROACH_IPOPT, APPROACH_SOLVER, ApproachSettings
from p2popt.problems.precise import PreciseGraspProblem
from p2popt.problems.trajectories import approach_problem_for, tracks_for

ROOT = Path(__file__).resolve().parents[1]
CASES = [(str(ROOT / "examples" / "objects" / "nut.obj"), 3), ("m4-nut", 6), ("pen", 6), ("aa-battery", 6)]
SOLVERS = {"ipopt": APPROACH_IPOPT, "sqp": APPROACH_SOLVER}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quickstart nut's 3 grasps only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--fallback", action="store_true", help="the SQP's failed trajectories solved again by IPOPT")
    args = ap.parse_args()
    threadpool_limits(limits=1, user_api="blas")
    hand = load_hand("xhand")
    cases = CASES[:1] if args.quick else CASES
    stats = {name: {"ok": 0, "n": 0, "build": 0.0, "solve": 0.0, "it": [], "rounds": [], "fail": Counter(),
                    "fallback": 0}
             for name in SOLVERS}
    for spec, n_best in cases:
        obj = load_object(spec)
        result = PreciseGraspProblem(hand, obj).solve(starts=16, seed=args.seed)
        result = attach_squeeze(result, hand, obj, ForceSettings(mass=0.1, protocol="free"))
        grasps = list(result.valid)[:n_best]
        problems = {}
        for name, options in SOLVERS.items():
            c0 = time.process_time()
            settings = ApproachSettings(solver=options, fallback=APPROACH_IPOPT if args.fallback else None)
            problems[name] = approach_problem_for("precise", hand, obj, settings, obj.on_table)
            stats[name]["build"] += time.process_time() - c0
        line = []
        for g in grasps:
            for name, problem in problems.items():
                tracked = tracks_for("precise", hand, g, problem.settings)
                c0 = time.process_time()
                res = problem.solve(g.world_T_wrist, np.asarray(g.q), tracked)
                st = stats[name]
                st["solve"] += time.process_time() - c0
                st["ok"] += int(res.success)
                st["n"] += 1
                st["it"].append(res.iterations)
                st["rounds"].append(res.rounds)
                st["fallback"] += int(res.solver != name and res.solver != "")
                for why in res.reason.split("; ") if not res.success else ():
                    st["fail"][re.sub(r" \(.*|:.*| by .*", "", why)] += 1
                line.append(f"{name} {'ok' if res.success else 'FAIL'} {res.iterations} it"
                            + (f" (by {res.solver})" if res.solver not in (name, "") else ""))
        label = Path(spec).name if spec.endswith(".obj") else spec
        print(f"{label}: {len(grasps)} grasps; " + ", ".join(line), flush=True)
    print()
    print("| solver | trajectories found | build CPU s | solve CPU s | CPU s per trajectory (build + solve) "
          "| iterations median | rounds median | solved again by IPOPT | failed checks |")
    print("|---" * 9 + "|")
    for name, st in stats.items():
        per = (st["build"] + st["solve"]) / max(st["n"], 1)
        fails = ", ".join(f"{k} {v}" for k, v in st["fail"].most_common()) or "-"
        print(f"| {name} | {st['ok']} / {st['n']} | {st['build']:.2f} | {st['solve']:.2f} | {per:.2f} | "
              f"{np.median(st['it']):.0f} | {np.median(st['rounds']):.0f} | {st['fallback']} | {fails} |")
    ref, new = stats["ipopt"], stats["sqp"]
    print(f"\nIPOPT / SQP CPU: solves {ref['solve'] / max(new['solve'], 1e-9):.2f}x, "
          f"builds + solves {(ref['build'] + ref['solve']) / max(new['build'] + new['solve'], 1e-9):.2f}x")
    if args.json:
        out = {k: {**v, "fail": dict(v["fail"])} for k, v in stats.items()}
        Path(args.json).write_text(json.dumps({"args": vars(args), "solvers": out}, indent=2))


if __name__ == "__main__":
    main()
