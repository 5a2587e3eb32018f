"""Reference records of every registered NLP problem: seeded starts -> iterations, energy, validity.

A refactor of the solver core must reproduce these records (``tests/test_reference_records.py``
compares them). Regenerate them only when a change of behaviour is intended, and say why in
``CHANGELOG.md``::

    python tools/reference_records.py --out tests/data/reference_records.json
    python tools/reference_records.py --check tests/data/reference_records.json   # compare only
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

#: The cases: problem -> (hand, object or None, starts, seed).
CASES = {
    "precise": ("xhand", "m4-nut", (0, 1, 2, 3), 0),
    "power": ("xhand", "sphere-60mm", (0, 1), 0),
    "approach": ("xhand", "m4-nut", (0, 1), 0),
    "plane": ("xhand", None, (0, 1, 2), 0),
}


def _grasp_row(g) -> dict:
    return {
        "start": g.start,
        "iterations": g.iterations,
        "rounds": g.rounds,
        "valid": g.valid,
        "energy": float(g.metrics.e_precise),
    }


def records(problems: list[str] | None = None) -> dict:
    """The records of ``problems`` (default all cases)."""
    from p2popt.hands import load_hand
    from p2popt.objects import load_object

    out = {}
    for name in problems or list(CASES):
        hand_name, obj_name, starts, seed = CASES[name]
        hand = load_hand(hand_name)
        if name == "precise":
            from p2popt.problems.precise import PreciseGraspProblem

            pb = PreciseGraspProblem(hand, load_object(obj_name))
            out[name] = [_grasp_row(pb.solve_start(k, seed)) for k in starts]
        elif name == "power":
            from p2popt.problems.power import PowerGraspProblem

            pb = PowerGraspProblem(hand, load_object(obj_name))
            out[name] = [_grasp_row(pb.solve_start(k, seed)) for k in starts]
        elif name == "approach":
            from p2popt.problems.precise import PreciseGraspProblem
            from p2popt.problems.trajectories import approach_problem_for, tracks_for

            obj = load_object(obj_name)
            pb = PreciseGraspProblem(hand, obj)
            rows = []
            for k in starts:
                g = pb.solve_start(k, seed)
                ap = approach_problem_for("precise", hand, obj)
                res = ap.solve(g.world_T_wrist, np.asarray(g.q), tracks_for("precise", hand, g, ap.settings))
                rows.append(
                    {
                        "start": k,
                        "iterations": res.iterations,
                        "rounds": res.rounds,
                        "valid": res.success,
                        "energy": float(res.max_lateral),
                    }
                )
            out[name] = rows
        elif name == "plane":
            from p2popt.problems.plane import ContactPlaneProblem

            pb = ContactPlaneProblem(hand)
            rows = []
            for k in starts:
                d = pb.solve_start(k, seed)
                rows.append(
                    {"start": k, "iterations": d.iterations, "rounds": 1, "valid": d.success, "energy": d.total}
                )
            out[name] = rows
    return out


def main() -> int:
    """Regenerate the reference records (or write them to ``--out``); returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None)
    ap.add_argument("--check", default=None)
    ap.add_argument("--problems", nargs="*", default=None)
    args = ap.parse_args()
    rec = records(args.problems)
    print(json.dumps(rec, indent=1))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rec, fh, indent=1)
            fh.write("\n")
    if args.check:
        with open(args.check) as fh:
            ref = json.load(fh)
        bad = [(p, a, b) for p in rec for a, b in zip(rec[p], ref[p], strict=True) if a != b]
        for p, a, b in bad:
            print(f"{p}: now {a}, reference {b}")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
