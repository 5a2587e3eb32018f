"""Contact-plane design benchmark: multi-start time on 2 cores, spread of the best planes, and the nut.

Usage::

    python benchmarks/plane.py                       # XHand, 1,000 starts on 2 worker processes
    python benchmarks/plane.py --inits 200 --nut     # fewer starts, then the flat M4 nut on the table
    python benchmarks/plane.py --hand allegro --json plane.json

Reports, for the hand:

* **time**: wall time of ``ContactPlaneProblem.solve(inits, workers=2)`` (the NLP is built once, before
  the clock starts; the time includes the polish rounds of the kept designs), target <= 60 s for 1,000
  starts on 2 cores; the build time separately;
* **converged**: starts IPOPT converged on;
* **spread**: the largest angle between the normals of the 10 best designs, and how many distinct
  designs (total energy differing by > 1e-5) they are;
* with ``--nut``: ``solve precise`` on the M4 nut lying flat on the table with 3 contacts per finger,
  covered (the best design's covers) vs bare fingertips, as valid starts / starts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time

import numpy as np


def _cpu() -> float:
    """CPU seconds of this process and its (finished) children."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def run(hand_name: str, inits: int, workers: int, seed: int, nut: bool, nut_starts: int) -> dict:
    from p2popt.design import design_dict, hand_with_design
    from p2popt.hands import load_hand
    from p2popt.problems.plane import ContactPlaneProblem

    hand = load_hand(hand_name)
    t0 = time.perf_counter()
    problem = ContactPlaneProblem(hand)
    build = time.perf_counter() - t0
    cpu0 = _cpu()
    result = problem.solve(inits, seed, top_k=10, workers=workers)
    cpu = _cpu() - cpu0
    best = result.best
    top = [d for d in result.designs if d.success][:10]
    distinct = []
    for d in top:
        if all(abs(d.total - e) > 1e-5 for e in distinct):
            distinct.append(d.total)
    row = {
        "hand": hand_name,
        "inits": inits,
        "workers": result.workers,
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "machine": platform.processor() or platform.machine(),
        "build_s": build,
        "wall_s": result.wall_time,
        "cpu_s": cpu,
        "cpu_ms_per_start": 1e3 * cpu / inits,
        "converged": result.n_success,
        "spread_top10_deg": float(np.degrees(result.normals_spread(10))),
        "distinct_top10": len(distinct),
        "best": {
            "total": best.total,
            "energies": best.energies,
            "normal": list(best.normal),
            "point": list(best.point),
            "pad_distance_mm": [v * 1e3 for v in best.pad_distance],
            "max_crossing_mm": best.max_crossing * 1e3,
        },
    }
    if nut:
        from p2popt.objects import load_object
        from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings

        obj = load_object("m4-nut", table=True)
        settings = PreciseSettings(contacts_per_finger=3, rounds=6)
        with tempfile.TemporaryDirectory() as tmp:
            covered = hand_with_design(hand, design_dict(result, hand), out_dir=tmp)
            for label, h in (("covered", covered), ("bare", hand)):
                t = time.perf_counter()
                res = PreciseGraspProblem(h, obj, settings).solve(starts=nut_starts, seed=seed)
                row[f"nut_{label}"] = {
                    "valid": len(res.valid),
                    "starts": len(res.grasps),
                    "seconds": time.perf_counter() - t,
                    "reason": res.reason,
                }
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hand", default="xhand")
    ap.add_argument("--inits", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nut", action="store_true", help="also pinch the flat M4 nut on the table (n = 3)")
    ap.add_argument("--nut-starts", type=int, default=16)
    ap.add_argument("--json", default=None, help="write the row here")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    row = run(args.hand, args.inits, args.workers, args.seed, args.nut, args.nut_starts)
    b = row["best"]
    print(f"hand {row['hand']}: {row['inits']} starts on {row['workers']} workers "
          f"({row['cpus']} CPUs, load {row['load_average_1min']:.1f})")
    print(f"  build {row['build_s']:.2f} s, multi-start {row['wall_s']:.1f} s (target <= 60 s for 1,000 on 2 cores), "
          f"{row['converged']}/{row['inits']} converged; {row['cpu_s']:.0f} CPU s ({row['cpu_ms_per_start']:.0f} ms "
          "per start)")
    print(f"  top-10 normals spread {row['spread_top10_deg']:.2f} deg over {row['distinct_top10']} distinct design(s)")
    e, pads = b["energies"], b["pad_distance_mm"]
    print(f"  best: total {b['total']:.5f}, E_att {e['att'] * 1e3:.2f} mm, E_rep {e['rep'] * 1e3:.3f} mm, "
          f"E_mani {e['mani']:.4f} m/rad, E_pinch {e['pinch'] * 1e3:.3f} mm, pads {pads[0]:.2f}/{pads[1]:.2f} mm "
          f"off P, crossing {b['max_crossing_mm']:.3f} mm")
    for label in ("covered", "bare"):
        r = row.get(f"nut_{label}")
        if r:
            print(f"  M4 nut flat on the table, 3 contacts/finger, {label:7s}: {r['valid']}/{r['starts']} valid "
                  f"({r['seconds']:.0f} s){'' if r['valid'] else ' - ' + r['reason']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(row, fh, indent=1)


if __name__ == "__main__":
    main()
