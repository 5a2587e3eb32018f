"""``p2popt validate``: physics validation of a result's grasps in MuJoCo."""

from __future__ import annotations

from collections import Counter

import click
from rich.table import Table

from p2popt.cli.base import cli
from p2popt.cli.options import mass_option
from p2popt.cli.output import report_options
from p2popt.cli.summary import validation_key
from p2popt.errors import BadInputError


def simulate(result, hand, obj, protocol: str, mass: float, only_valid: bool, rep, profile: str = "p2popt",
             arm_hand=None):
    """Validate a result's grasps in MuJoCo with a progress line (grasps x directions), print the
    per-direction table, return ``(updated result, outcomes)``. With ``arm_hand`` (a result of
    ``solve --arm``) the arm executes each grasp's arm motion (:mod:`p2popt.sim.arm`, table protocol).
    """
    from p2popt.sim.params import directions, profile_params
    from p2popt.sim.validate import validate_result

    params = profile_params(profile)
    if arm_hand is not None:
        from p2popt.sim.arm import validate_arm_result

        if protocol != "table":
            raise BadInputError("a result of 'solve --arm' is validated with the table protocol (--protocol table)")
        n = sum(1 for g in result.grasps if (g.valid or not only_valid) and g.arm and "trajectory" in g.arm)
        if n == 0:
            return result, {}
        n_dir = len(directions(protocol))
        with rep.task(f"validate with the {arm_hand.arm.name} ({mass * 1e3:g} g)", total=n * n_dir,
                      unit="grasp-directions") as t:

            def arm_step(i, out) -> None:
                t.note(grasps=f"{t.completed // n_dir + 1}/{n}")
                t.advance(n_dir, held=int(out.success))

            simulated, outcomes = validate_arm_result(result, arm_hand, obj, mass, params, only_valid, arm_step)
        if outcomes:
            print_outcomes(result, outcomes, protocol, mass, params, rep)
        return simulated, outcomes
    n = sum(1 for g in result.grasps if g.valid or not only_valid)
    n_dir = len(directions(protocol))
    if n == 0:
        return result, {}
    with rep.task(f"validate ({protocol}, {mass * 1e3:g} g)", total=n * n_dir, unit="grasp-directions") as t:

        def step(i, out) -> None:
            t.note(grasps=f"{t.completed // n_dir + 1}/{n}")
            t.advance(n_dir, held=int(out.success))

        simulated, outcomes = validate_result(result, hand, obj, protocol, mass, params, only_valid, progress=step)
    if outcomes:
        print_outcomes(result, outcomes, protocol, mass, params, rep)
    return simulated, outcomes


_MOTION_LABELS = {
    "trajectory": "traj",
    "trajectory, squeeze derived": "traj+sq",
    "derived: parallel opening along d": "parallel",
    "derived: joint scaling": "scaled",
}


def _motion_label(source: str) -> str:
    """Short table label of a motion source (``+F``: the force-aware squeeze)."""
    from p2popt.sim.motion import FORCE_SQUEEZE

    force = source.endswith(FORCE_SQUEEZE)
    base = source[: -len(FORCE_SQUEEZE)] if force else source
    return _MOTION_LABELS.get(base, base) + ("+F" if force else "")


def print_outcomes(result, outcomes, protocol: str, mass: float, params, rep) -> None:
    """Print the per-direction table of a validation and the table of why grasps failed."""
    import math

    from p2popt.sim.params import directions

    names = list(directions(protocol))
    title = f"MuJoCo {protocol} protocol, {mass * 1e3:g} g: {result.hand} on {result.object['name']}"
    if params.profile != "p2popt":
        title += f" ({params.profile} profile)"
    from rich import box

    motions = sorted({o.motion for o in outcomes.values()})
    caption = "ok: held; red: moved (>= 5 cm) or turned (>= 15°); -: not run"
    if len(motions) == 1:
        caption += f"\npre-grasp/squeeze: {motions[0]}"
    table = Table(title=title, caption=caption, box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    columns = ["#", "start", "valid", "held", *names] + (["motion"] if len(motions) > 1 else [])
    for col in columns:
        table.add_column(col, justify="left" if col == "motion" else "right", no_wrap=True)
    for i, out in outcomes.items():
        cells = []
        for d in out.directions:
            if d.status == "held":
                cells.append("[green]ok[/]")
            elif d.status == "failed" and d.displacement >= params.max_displacement:
                cells.append(f"[red]{d.displacement * 1e3:.0f}mm[/]")
            elif d.status == "failed":
                cells.append(f"[red]{math.degrees(d.rotation):.0f}°[/]")
            else:
                cells.append("-" if d.status == "not run" else "[red]error[/]")
        held = "[green]yes[/]" if out.success else "[red]no[/]"
        valid = "yes" if result.grasps[i].valid else "no"
        motion = [_motion_label(out.motion)] if len(motions) > 1 else []
        table.add_row(str(i), str(result.grasps[i].start), valid, held, *cells, *motion)
    rep.out(table)
    n_ok = sum(o.success for o in outcomes.values())
    rep.echo(f"{n_ok}/{len(outcomes)} simulated grasps held")
    counts = Counter(
        validation_key(o.to_dict(), params.max_displacement, params.max_rotation) for o in outcomes.values()
        if not o.success
    )
    details = [f"grasp {i} (start {result.grasps[i].start}): {o.reason}" for i, o in outcomes.items() if not o.success]
    rep.failures([("physics", k, v) for k, v in counts.most_common()],
                 f"why {len(outcomes) - n_ok} of {len(outcomes)} simulated grasps failed", "grasps", details)


@cli.command("validate")
@click.argument("result_path", metavar="RESULT.json", type=click.Path(dir_okay=False))
@click.option(
    "--protocol",
    default=None,
    type=click.Choice(["free", "table"]),
    help="free: gravity off, forces along +-x, +-y, +-z; table: gravity on, lift 10 cm, lateral forces "
    "(default: free; table for a result of 'solve --arm', whose lift the arm does).",
)
@mass_option
@click.option(
    "--profile",
    default="p2popt",
    show_default=True,
    type=click.Choice(["p2popt", "dexgraspbench"]),
    help="p2popt: each hand's own drives (its YAML) and URDF model; dexgraspbench: the public evaluator's "
    "modelling choices (kp 5, no armature, no torque limits; for Allegro its Menagerie model).",
)
@click.option("--hand", default=None, help="Hand to use instead of the result's (built-in name or URDF path).")
@click.option(
    "--hand-config", default=None, type=click.Path(dir_okay=False), help="YAML configuration of a URDF hand."
)
@click.option(
    "--out", default=None, type=click.Path(dir_okay=False), help="Write the result here instead of in place."
)
@report_options(json=True)
def validate_cmd(result_path, protocol, mass, profile, hand, hand_config, out, rep):
    """Simulate every grasp of a result in MuJoCo and write the outcomes back into it."""
    import numpy as np

    from p2popt.results import SolveResult
    from p2popt.sim.params import profile_params
    from p2popt.sim.validate import hand_and_object

    result = SolveResult.load(result_path)
    if not result.grasps:
        raise BadInputError(f"result '{result_path}' has no grasps to validate")
    h, obj = hand_and_object(result, hand, hand_config)
    arm_hand = None
    if result.extra.get("arm"):
        from p2popt.sim.arm import arm_hand_for

        arm_hand = arm_hand_for(result, h)
    protocol = protocol or ("table" if arm_hand is not None else "free")
    t0 = rep.elapsed
    result, outcomes = simulate(result, h, obj, protocol, mass, only_valid=False, rep=rep, profile=profile,
                                arm_hand=arm_hand)
    sim_s = rep.elapsed - t0
    path = result.save(out or result_path)
    n_ok = sum(o.success for o in outcomes.values())
    rep.wrote(path, f"{n_ok}/{len(outcomes)} grasps held")
    held = [i for i, o in outcomes.items() if o.success]
    rep.next(f"p2popt show {path}" + (f" --grasp {held[0]}" if held and held[0] else ""))
    params = profile_params(profile)
    counts = Counter(
        validation_key(o.to_dict(), params.max_displacement, params.max_rotation) for o in outcomes.values()
        if not o.success
    )
    best = None
    if held:
        i = held[0]
        g = result.grasps[i]
        best = {"index": i, "start": g.start, "valid": g.valid, "e_precise": g.metrics.e_precise,
                "motion": outcomes[i].motion}
    rep.emit("validate", {
        "result": str(path),
        "hand": result.hand,
        "object": result.object.get("name"),
        "protocol": protocol,
        "profile": profile,
        "mass_kg": mass,
        "grasps": len(result.grasps),
        "simulated": len(outcomes),
        "held": n_ok,
        "failures": {"physics": dict(counts.most_common())} if counts else {},
        "best": best,
        "grasps_held": held,
        "timings": {"total_s": rep.elapsed, "simulation_s": sim_s,
                    "per_grasp_median_s": float(np.median([o.wall_time for o in outcomes.values()]))},
        "outputs": {"result": str(path)},
        "next": [f"p2popt show {path}"],
    })
