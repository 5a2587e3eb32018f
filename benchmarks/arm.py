"""xArm7 + XHand on the table: valid arm grasps, their arm motions, and how many the arm lifts and holds in MuJoCo.

Usage::

    p2popt design plane --hand xhand --inits 200 --out design.json      # covers for the nut
    python benchmarks/arm.py --design design.json     # the acceptance set (precise rows wear the covers)
    python benchmarks/arm.py --objects cube-20mm --problems precise --starts 4 --design design.json

For every row (problem, object) it runs what ``p2popt solve precise|power --arm xarm7 --base -0.45,0,0
--validate`` runs: the arm problem (:class:`p2popt.problems.arm.ArmGraspProblem`, the base 0.45 m from the
object), the force-aware squeeze at ``--mass``, the hand approach trajectory of every valid grasp, its
19-joint arm motion (:mod:`p2popt.problems.arm_motion`), then the arm executes each motion in MuJoCo
(:mod:`p2popt.sim.arm`: servos, gravity, the 10 cm lift by the arm, four lateral forces of 10 m N). It
prints per row: valid grasps, those with an executable arm motion, lifted and held, the deepest
arm-table penetration over the valid grasps (FCL re-check of the capsules, metres), and the time.
``--json PATH`` writes the rows, ``--save DIR`` each row's result file.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

ROWS = [
    ("precise", "m4-nut"),
    ("precise", "pen"),
    ("precise", "aa-battery"),
    ("precise", "cube-20mm"),
    ("power", "cube-40mm"),
    ("power", "cylinder-30x80mm"),
]


def _row(problem: str, obj_name: str, starts: int, seed: int, mass: float, design: str | None, base, save):
    import numpy as np

    from p2popt.arms import base_pose, load_arm, mount_hand
    from p2popt.collision import CollisionWorld
    from p2popt.forces import ForceSettings, attach_squeeze
    from p2popt.hands import load_hand
    from p2popt.objects import load_object
    from p2popt.problems.arm import ArmGraspProblem
    from p2popt.problems.arm_motion import attach_arm_motions
    from p2popt.problems.trajectories import attach_trajectories
    from p2popt.sim.arm import validate_arm_result

    hand = load_hand("xhand")
    if design is not None and problem == "precise":  # the designed covers on thumb and index
        from p2popt.design import hand_with_design

        hand = hand_with_design(hand, design)
    obj = load_object(obj_name, table=True)
    ah = mount_hand(load_arm("xarm7"), hand, base_pose(*base))
    t0 = time.perf_counter()
    result = ArmGraspProblem(problem, ah, obj).solve(starts=starts, seed=seed)
    t_solve = time.perf_counter() - t0
    fs = ForceSettings(mass=mass, protocol="table")
    result = attach_squeeze(result, hand, obj, fs)
    n_valid = len(result.valid)
    result = attach_squeeze(attach_trajectories(result, hand, obj, max_grasps=n_valid), hand, obj, fs)
    result = attach_arm_motions(result, ah, obj)
    valid = result.valid
    motions = [g for g in valid if g.arm and g.arm.get("trajectory", {}).get("success")]
    # FCL re-check of the arm's capsules against the table at every valid grasp
    world = CollisionWorld(ah.robot, table=True)
    arm_shapes = ah.robot.shapes_of(["arm"])
    table_pen = 0.0
    for g in valid:
        world.set_frame_poses(ah.frame_poses(np.concatenate([g.arm["q"], g.q])))
        ws = world.witnesses(shapes=arm_shapes, activation=0.0, object_=False, self_collision=False)
        table_pen = max([table_pen] + [-w.distance for w in ws])
    t1 = time.perf_counter()
    simulated, outcomes = validate_arm_result(result, ah, obj, mass, only_valid=False)
    held = sum(o.success for i, o in outcomes.items() if result.grasps[i].valid)
    t_sim = time.perf_counter() - t1
    if save:
        os.makedirs(save, exist_ok=True)
        simulated.save(os.path.join(save, f"{problem}-{obj_name}.json"))
    return {
        "problem": problem,
        "object": obj_name,
        "starts": starts,
        "valid": len(valid),
        "motions_ok": len(motions),
        "held": held,
        "held_of_valid": held / len(valid) if valid else None,
        "arm_table_penetration_max": table_pen,
        "solve_s": t_solve,
        "total_s": time.perf_counter() - t0,
        "sim_s": t_sim,
        "reason": result.reason,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="precise,power")
    ap.add_argument("--objects", default=None, help="comma-separated; default: the acceptance rows")
    ap.add_argument("--starts", type=int, default=None, help="default: 16 precise, 8 power")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mass", type=float, default=0.1)
    ap.add_argument("--base", default="-0.45,0,0")
    ap.add_argument("--design", default=None, help="design.json (covers) for the nut")
    ap.add_argument("--json", default=None)
    ap.add_argument("--save", default=None)
    a = ap.parse_args()
    problems = a.problems.split(",")
    rows = [(p, o) for p, o in ROWS if p in problems]
    if a.objects:
        wanted = a.objects.split(",")
        rows = [(p, o) for p in problems for o in wanted if (p, o) in ROWS or a.objects]
    base = [float(v) for v in a.base.split(",")]
    print(f"machine: {platform.node()}, {os.cpu_count()} cores (shared); mass {a.mass * 1e3:g} g; base {base}")
    out = []
    header = f"{'problem':8s} {'object':18s} {'starts':>6s} {'valid':>5s} {'motion':>6s} {'held':>4s} " \
             f"{'held/valid':>10s} {'arm-table pen':>13s} {'time':>7s}"
    print(header)
    tot_valid = tot_held = 0
    for problem, obj in rows:
        starts = a.starts or (16 if problem == "precise" else 8)
        r = _row(problem, obj, starts, a.seed, a.mass, a.design, base, a.save)
        out.append(r)
        tot_valid += r["valid"]
        tot_held += r["held"]
        frac = "-" if r["held_of_valid"] is None else f"{100 * r['held_of_valid']:.0f} %"
        print(f"{problem:8s} {obj:18s} {starts:6d} {r['valid']:5d} {r['motions_ok']:6d} {r['held']:4d} {frac:>10s} "
              f"{r['arm_table_penetration_max'] * 1e3:10.3f} mm {r['total_s']:6.0f}s", flush=True)
    if tot_valid:
        print(f"all rows: {tot_held}/{tot_valid} valid grasps lifted and held ({100 * tot_held / tot_valid:.0f} %)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
