"""Optimisation success rate (Opt. SR): the share of optimisation starts whose grasp holds in MuJoCo.

Usage::

    python benchmarks/opt_sr.py --quick                 # 4 starts per object, < 5 min on 2 cores
    python benchmarks/opt_sr.py                         # 32 starts per object
    python benchmarks/opt_sr.py --protocol table --masses 0.1 --json rows.json
    python benchmarks/opt_sr.py --hand allegro --profiles p2popt dexgraspbench --masses 0.1 0.03

Every start is solved once and validated at every object mass of ``--masses`` (default DexGraspBench's
standard 0.1 kg and its first version's 0.03 kg) under every validation profile of ``--profiles``
(``p2popt``: each hand's own drives; ``dexgraspbench``: the public evaluator's modelling choices, see
:func:`p2popt.sim.params.profile_params`); each (mass, profile) pair gets its own table.

For every available pipeline (the precision thumb-index grasp with the hand's original fingertips,
the all-finger force-closure baseline, designed fingertips, and the physics term once its settings
hook exists, see :data:`PIPELINES`) it runs N starts on each object of a fixed built-in set (the named built-ins plus
small primitives), validates **every** start in MuJoCo with the DexGraspBench protocol
(:mod:`p2popt.sim`), and prints a table in the paper's ablation shape:

* **Opt. SR**: starts whose grasp holds in simulation / starts (every start counts, also the ones the
  optimiser's own validity check rejects and the ones whose simulation raised).
* **valid (pre-sim)**: starts that pass the optimiser's validity check (FCL penetration, contact
  distance, antipodal cone) / starts.
* **sim | valid**: of the valid ones, the share that holds.
* **valid & held**: starts that pass both (what ``solve precise --validate`` keeps) / starts.
* **grasps/s**: grasps that hold per second of optimisation CPU time (solve only, one core).

Then the simulation throughput on Allegro: full six-direction validations per CPU second, p2popt's
way (model built once per hand/object pair, the approach simulated once and restored per direction)
and DexGraspBench's way (model rebuilt for every grasp, fresh reset and approach per direction),
measured in the same process on the same grasps. Rows go to ``--json`` to compare over time.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context

import mujoco

#: The named built-ins (p2popt.objects) plus small primitives.
OBJECTS = [
    "m4-nut",
    "aa-battery",
    "pen",
    "asparagus",
    "toast",
    "cube-20mm",
    "sphere-30mm",
    "cylinder-12x60mm",
    "box-10x20x40mm",
]
THROUGHPUT_OBJECTS = ["cube-20mm", "sphere-30mm", "m4-nut"]
QUICK_OBJECTS = ["m4-nut", "aa-battery", "pen", "toast", "cube-20mm", "sphere-30mm"]


# ---------------------------------------------------------------------------------------------- pipelines
@dataclass(frozen=True)
class Pipeline:
    """A row of the ablation: how to build the optimisation problem for a hand and an object."""

    label: str
    make: Callable  # (hand, obj) -> problem with .solve_start(start, seed) -> Grasp


def _precise(hand, obj):
    from p2popt.problems.precise import PreciseGraspProblem

    return PreciseGraspProblem(hand, obj)


def _power(hand, obj):
    from p2popt.problems.power import PowerGraspProblem

    return PowerGraspProblem(hand, obj)


def _designed(hand, obj):
    from p2popt.design import designed_hand
    from p2popt.problems.precise import PreciseGraspProblem

    return PreciseGraspProblem(designed_hand(hand, obj), obj)


def _physics(hand, obj):
    from p2popt.learn.phys import phys_designed_hand
    from p2popt.problems.precise import PreciseGraspProblem

    # covers of the plane co-designed with E_phys over the surrogate's training objects (never the benchmark's)
    return PreciseGraspProblem(phys_designed_hand(hand), obj)


def _physics_grasp(hand, obj):
    import numpy as np

    from p2popt.design import load_design
    from p2popt.learn.phys import load_phys, phys_designed_hand, precise_phys_term
    from p2popt.problems.precise import PreciseGraspProblem

    covered = phys_designed_hand(hand)
    plane = load_design(covered.extra["design"]["path"])["designs"][0]["plane_wrist"]
    n = np.asarray(plane["normal"])
    term = precise_phys_term(load_phys("builtin", hand.name), covered, obj, n, float(n @ np.asarray(plane["point"])))
    return PreciseGraspProblem(covered, obj, terms=[term])


def _has_phys(hand: str) -> bool:
    try:
        from p2popt.learn.phys import builtin_phys_path

        builtin_phys_path(hand)
        return True
    except Exception:  # noqa: BLE001 - no shipped surrogate: the row is not available
        return False


def _has(module: str, attr: str) -> bool:
    try:
        return hasattr(importlib.import_module(module), attr)
    except ImportError:
        return False


def _has_field(module: str, cls: str, field: str) -> bool:
    try:
        return field in getattr(importlib.import_module(module), cls).__dataclass_fields__
    except (ImportError, AttributeError):
        return False


#: Candidate rows, in the paper's order, with the hook that makes each available.
PIPELINES: list[tuple[Pipeline, Callable[[], bool]]] = [
    (
        Pipeline("all-finger force closure (power, original fingertips)", _power),
        lambda: _has("p2popt.problems.power", "PowerGraspProblem"),
    ),
    (Pipeline("control only (precise thumb-index, original fingertips)", _precise), lambda: True),
    (
        Pipeline("control + design (precise, designed fingertips)", _designed),
        lambda: _has("p2popt.design", "designed_hand"),
    ),
    (
        Pipeline("control + design + E_phys (co-designed plane)", _physics),
        lambda: _has("p2popt.design", "designed_hand") and _has_phys("xhand"),
    ),
    (
        Pipeline("control + design + E_phys (plane and grasp term)", _physics_grasp),
        lambda: _has("p2popt.design", "designed_hand") and _has_phys("xhand"),
    ),
]


def available_pipelines() -> list[Pipeline]:
    return [p for p, ok in PIPELINES if ok()]


# ---------------------------------------------------------------------------------------------- one task
def run_task(
    label: str,
    hand_name: str,
    obj_name: str,
    starts: int,
    seed: int,
    protocol: str,
    masses: tuple[float, ...],
    profiles: tuple[str, ...],
) -> list[dict]:
    """Solve ``starts`` starts of one pipeline on one object once and validate every one of them at each
    mass [kg] under each profile; one row per (mass, profile)."""
    from p2popt.hands import load_hand
    from p2popt.objects import load_object
    from p2popt.sim import GraspSimulator
    from p2popt.sim.params import profile_params

    pipeline = next(p for p in available_pipelines() if p.label == label)
    hand = load_hand(hand_name)
    obj = load_object(obj_name, table=protocol == "table")
    c0 = time.process_time()
    problem = pipeline.make(hand, obj)
    build_cpu = time.process_time() - c0
    grasps, solve_cpu = [], 0.0
    for k in range(starts):
        c0 = time.process_time()
        grasps.append(problem.solve_start(k, seed))
        solve_cpu += time.process_time() - c0
    rows = []
    for profile in profiles:
        for mass in masses:
            c0 = time.process_time()
            # the pipeline's hand (covers included)
            sim = GraspSimulator(problem.hand, obj, protocol, mass, profile_params(profile))
            sim_build_cpu = time.process_time() - c0
            outcomes, sim_cpu = [], 0.0
            for g in grasps:
                c0 = time.process_time()
                outcomes.append(sim.validate(g))
                sim_cpu += time.process_time() - c0
            reasons: dict[str, int] = {}
            for o in outcomes:
                if not o.success:
                    key = _failure_kind(o)
                    reasons[key] = reasons.get(key, 0) + 1
            rows.append(
                {
                    "pipeline": label,
                    "hand": hand_name,
                    "object": obj_name,
                    "protocol": protocol,
                    "mass": mass,
                    "profile": profile,
                    "starts": starts,
                    "seed": seed,
                    "valid": sum(g.valid for g in grasps),
                    "held": sum(o.success for o in outcomes),
                    "valid_and_held": sum(g.valid and o.success for g, o in zip(grasps, outcomes, strict=True)),
                    "build_cpu_s": build_cpu,
                    "solve_cpu_s": solve_cpu,
                    "sim_build_cpu_s": sim_build_cpu,
                    "sim_cpu_s": sim_cpu,
                    "sim_steps": sum(o.steps for o in outcomes),
                    "failures": reasons,
                    "decomposition": sim.scene.decomposition,
                }
            )
    return rows


def _failure_kind(out) -> str:
    """A short label for why a grasp failed in simulation."""
    if out.reason.startswith("pre-grasp"):
        return "pre-grasp penetration"
    bad = [d for d in out.directions if d.status in ("failed", "error")]
    if any(d.status == "error" for d in bad):
        return "simulation error"
    if all(d.displacement >= 0.05 for d in bad):
        return "dropped (moved >= 5 cm)"
    if all(d.displacement < 0.05 for d in bad):
        return "turned >= 15 deg"
    return "dropped / turned"


# ---------------------------------------------------------------------------------------------- throughput
def throughput(hand_name: str, objects: list[str], starts: int, seed: int, mass: float) -> dict:
    """Six-direction validations per CPU second on one core: p2popt's way (strict protocol and with
    ``settle_exit``) and DexGraspBench's way, on the same grasps."""
    from p2popt.hands import load_hand
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem
    from p2popt.sim import GraspSimulator, SceneParams

    hand = load_hand(hand_name)
    modes = {
        "p2popt (model once, shared approach)": SceneParams(),
        "p2popt + settle_exit": SceneParams(settle_exit=True),
        "DexGraspBench-style (rebuild, re-approach)": SceneParams(share_approach=False),
    }
    stats = {k: {"grasps": 0, "held": 0, "cpu_s": 0.0, "held_cpu_s": 0.0, "steps": 0} for k in modes}
    agree = {k: 0 for k in modes}
    build_cpu = 0.0
    for name in objects:
        obj = load_object(name)
        problem = PreciseGraspProblem(hand, obj)
        grasps = [problem.solve_start(k, seed) for k in range(starts)]
        sims = {}
        for k, params in modes.items():
            if params.share_approach:
                c0 = time.process_time()
                sims[k] = GraspSimulator(hand, obj, "free", mass, params)
                build_cpu += time.process_time() - c0
        for g in grasps:
            outs = {}
            for k, params in modes.items():
                c0 = time.process_time()
                sim = sims.get(k) or GraspSimulator(hand, obj, "free", mass, params)  # rebuilt for every grasp
                outs[k] = out = sim.validate(g)
                dt = time.process_time() - c0
                r = stats[k]
                r["grasps"] += 1
                r["cpu_s"] += dt
                r["steps"] += out.steps
                if out.success:
                    r["held"] += 1
                    r["held_cpu_s"] += dt
            strict = outs[next(iter(modes))]
            for k, out in outs.items():
                agree[k] += [d.status for d in out.directions] == [d.status for d in strict.directions]
    for k, r in stats.items():
        r["per_s"] = r["grasps"] / r["cpu_s"] if r["cpu_s"] else float("nan")
        r["held_per_s"] = r["held"] / r["held_cpu_s"] if r["held_cpu_s"] else float("nan")
        r["steps_per_s"] = r["steps"] / r["cpu_s"] if r["cpu_s"] else float("nan")
        r["same_outcome_as_strict"] = agree[k]
    return {"hand": hand_name, "objects": objects, "starts": starts, "build_cpu_s": build_cpu, "modes": stats}


# ---------------------------------------------------------------------------------------------- report
def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95 % interval of a rate ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / den
    return max(0.0, c - h), min(1.0, c + h)


def settings(rows: list[dict]) -> list[tuple[float, str]]:
    """The (mass, profile) pairs of the rows, in run order."""
    return list(dict.fromkeys((r["mass"], r.get("profile", "p2popt")) for r in rows))


def aggregate(rows: list[dict]) -> list[dict]:
    out = []
    keys = dict.fromkeys((r["pipeline"], r["mass"], r.get("profile", "p2popt")) for r in rows)
    for label, mass, profile in keys:
        rs = [r for r in rows if (r["pipeline"], r["mass"], r.get("profile", "p2popt")) == (label, mass, profile)]
        n = sum(r["starts"] for r in rs)
        valid = sum(r["valid"] for r in rs)
        held = sum(r["held"] for r in rs)
        solve = sum(r["solve_cpu_s"] for r in rs)
        failures: dict[str, int] = {}
        for r in rs:
            for k, v in r["failures"].items():
                failures[k] = failures.get(k, 0) + v
        out.append(
            {
                "pipeline": label,
                "hand": rs[0]["hand"],
                "protocol": rs[0]["protocol"],
                "mass": mass,
                "profile": profile,
                "objects": len(rs),
                "starts": n,
                "opt_sr": held / n,
                "held": held,
                "opt_sr_ci95": wilson(held, n),
                "valid_rate": valid / n,
                "sim_given_valid": sum(r["valid_and_held"] for r in rs) / valid if valid else float("nan"),
                "valid_and_held": sum(r["valid_and_held"] for r in rs) / n,
                "grasps_per_s": held / solve if solve else float("nan"),
                "starts_per_s": n / solve if solve else float("nan"),
                "sim_per_s": n / sum(r["sim_cpu_s"] for r in rs),
                "failures": failures,
            }
        )
    return out


def print_tables(summary: list[dict], rows: list[dict]) -> None:
    """One table per (mass, profile)."""
    for mass, profile in settings(rows):
        print_table(
            [s for s in summary if (s["mass"], s["profile"]) == (mass, profile)],
            [r for r in rows if (r["mass"], r.get("profile", "p2popt")) == (mass, profile)],
        )


def print_table(summary: list[dict], rows: list[dict]) -> None:
    s0 = summary[0]
    setting = f"{s0['hand']}, {s0['protocol']} protocol, {s0['mass'] * 1e3:g} g, profile {s0['profile']}"
    print(f"\nOpt. SR, {setting}, {rows[0]['starts']} starts x {s0['objects']} objects")
    cols = " | ".join(
        f"{c:>{w}s}" for c, w in (("Opt. SR", 7), ("valid (pre-sim)", 15), ("sim | valid", 11), ("valid & held", 12))
    )
    cols += f" | {'grasps/s':>8s} | {'Opt. SR 95 % CI':>15s} | {'held / grasps':>13s}"
    print(f"| {'pipeline':56s} | {cols} |")
    print("|" + "-" * 58 + "|" + "-" * 9 + "|" + "-" * 17 + "|" + "-" * 13 + "|" + "-" * 14 + "|" + "-" * 10 + "|"
          + "-" * 17 + "|" + "-" * 15 + "|")
    for s in summary:
        lo, hi = s["opt_sr_ci95"]
        ci = f"{lo:.1%}-{hi:.1%}"
        print(
            f"| {s['pipeline']:56s} | {s['opt_sr']:7.1%} | {s['valid_rate']:15.1%} | {s['sim_given_valid']:11.1%} "
            f"| {s['valid_and_held']:12.1%} | {s['grasps_per_s']:8.2f} | {ci:>15s} "
            f"| {s['held']:>5d} / {s['starts']:<5d} |"
        )
    print("\nper object (Opt. SR / valid):")
    for label in dict.fromkeys(r["pipeline"] for r in rows):
        cells = [
            f"{r['object']} {r['held']}/{r['starts']} ({r['valid']} valid)" for r in rows if r["pipeline"] == label
        ]
        print(f"  {label}: " + ", ".join(cells))
    for s in summary:
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1]))
        print(f"  failures, {s['pipeline']}: {fails or 'none'}")


def print_throughput(t: dict) -> None:
    print(f"\nsimulation throughput, {t['hand']}, free protocol, {', '.join(t['objects'])}: one core, CPU time")
    cols = f"{'grasps/s (all)':>14s} | {'grasps/s (held: 6 directions)':>29s} | {'steps/s':>8s} | {'same':>7s}"
    print(f"| {'':44s} | {cols} |")
    print("|" + "-" * 46 + "|" + "-" * 16 + "|" + "-" * 31 + "|" + "-" * 10 + "|" + "-" * 9 + "|")
    for label, r in t["modes"].items():
        same = f"{r['same_outcome_as_strict']}/{r['grasps']}"
        print(f"| {label:44s} | {r['per_s']:14.1f} | {r['held_per_s']:29.1f} | {r['steps_per_s']:8.0f} | {same:>7s} |")
    strict, base = (
        t["modes"][k] for k in ("p2popt (model once, shared approach)", "DexGraspBench-style (rebuild, re-approach)")
    )
    print(
        f"  {strict['grasps']} grasps ({strict['held']} held); strict protocol {strict['per_s'] / base['per_s']:.2f}x "
        f"DexGraspBench-style on all grasps, {strict['held_per_s'] / base['held_per_s']:.2f}x on held ones; "
        f"'same': per-direction outcomes equal to the strict protocol's; scene builds {t['build_cpu_s']:.2f} s CPU "
        "(target >= 10 full six-direction validations/s/core)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 starts on 6 objects, 3 throughput starts per object")
    ap.add_argument("--starts", type=int, default=None, help="starts per object (default 32, quick 4)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hand", default="xhand")
    ap.add_argument("--objects", nargs="*", default=None, help="default: 9 objects, quick: 6")
    ap.add_argument("--protocol", default="free", choices=["free", "table"])
    ap.add_argument("--masses", type=float, nargs="+", default=[0.1, 0.03], help="object masses [kg]")
    ap.add_argument("--profiles", nargs="+", default=["p2popt"], help="validation profiles (p2popt, dexgraspbench)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--throughput-hand", default="allegro")
    ap.add_argument("--throughput-starts", type=int, default=None, help="starts per object (default 12, quick 4)")
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--pipelines", nargs="*", default=None, help="only rows whose label contains one of these")
    ap.add_argument("--json", default=None, help="write the rows and the summary here")
    args = ap.parse_args()
    starts = args.starts or (4 if args.quick else 32)
    t_starts = args.throughput_starts or (3 if args.quick else 12)
    objects = args.objects or (QUICK_OBJECTS if args.quick else OBJECTS)
    t0 = time.perf_counter()
    pipelines = [p for p in available_pipelines() if not args.pipelines or any(k in p.label for k in args.pipelines)]
    from p2popt.sim.params import PROFILES

    bad = [p for p in args.profiles if p not in PROFILES]
    if bad:
        ap.error(f"unknown profile(s) {', '.join(bad)}; valid: {', '.join(PROFILES)}")
    masses, profiles = tuple(args.masses), tuple(args.profiles)
    tasks = [
        (p.label, args.hand, o, starts, args.seed, args.protocol, masses, profiles) for p in pipelines for o in objects
    ]
    print(f"pipelines: {', '.join(p.label for p in pipelines)}; {len(tasks)} tasks on {args.workers} workers")
    if any("E_phys" in p.label for p in pipelines):
        from p2popt.learn.phys import load_phys

        seen = set(load_phys("builtin", args.hand).model.meta["dataset"]["objects"]) & set(objects)
        print("objects the surrogate was trained or tested on: " + (", ".join(sorted(seen)) if seen else "none"))
    rows = []
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as ex:
            futures = [ex.submit(run_task, *t) for t in tasks]
            for f in futures:
                new = f.result()
                rows += new
                for r in new:
                    print(
                        f"  {r['pipeline'][:30]:30s} {r['object']:18s} {r['mass'] * 1e3:g} g {r['profile']:13s} "
                        f"held {r['held']}/{r['starts']} valid {r['valid']}",
                        flush=True,
                    )
    else:
        for t in tasks:
            rows += run_task(*t)
    summary = aggregate(rows)
    print_tables(summary, rows)
    tp = None
    if not args.no_throughput:
        tp = throughput(args.throughput_hand, THROUGHPUT_OBJECTS, t_starts, args.seed, masses[0])
        print_throughput(tp)
    wall = time.perf_counter() - t0
    load = os.getloadavg()[0]
    print(f"\nwall time {wall:.0f} s on {os.cpu_count()} cores (load average {load:.1f}), mujoco {mujoco.__version__}")
    if args.json:
        doc = {
            "benchmark": "opt_sr",
            "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "machine": platform.machine(),
            "cores": os.cpu_count(),
            "mujoco": mujoco.__version__,
            "wall_s": wall,
            "summary": summary,
            "rows": rows,
            "throughput": tp,
        }
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1, default=float)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
