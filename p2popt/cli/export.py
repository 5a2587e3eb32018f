"""``p2popt export dexgraspbench``: grasp files for the public DexGraspBench evaluator."""

from __future__ import annotations

import click

from p2popt.cli.base import cli
from p2popt.cli.output import report_options
from p2popt.errors import BadInputError


@cli.group("export")
def export_group() -> None:
    """Write a result's grasps in other tools' formats."""


@export_group.command("dexgraspbench")
@click.argument("result_path", metavar="RESULT.json", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Export folder (created).")
@click.option("--all", "all_grasps", is_flag=True, help="Export every start, not only the valid grasps.")
@click.option(
    "--profile",
    default="p2popt",
    show_default=True,
    type=click.Choice(["p2popt", "dexgraspbench"]),
    help="Scene parameters deciding the derived pre-grasp/squeeze (as for 'p2popt validate').",
)
@click.option(
    "--mass",
    default=0.1,
    show_default=True,
    type=click.FloatRange(0.0, min_open=True),
    help="Object mass [kg] the squeeze is made for; pass the same to the evaluator (task.obj_mass).",
)
@click.option("--name", default=None, help="Sub-folder for this result's grasps (default <hand>-<problem>-<object>).")
@report_options(verbose=False)
def dexgraspbench_cmd(result_path, out_dir, all_grasps, profile, mass, name, rep):
    """One DexGraspBench .npy grasp file per grasp (obj_path, obj_scale, obj_pose, pregrasp/grasp/squeeze qpos).

    Run the evaluator from its checkout on the folder: python src/main.py task=eval hand=allegro
    grasp_dir=OUT save_dir=OUT.eval n_worker=1 skip=False.
    """
    from p2popt.results import SolveResult
    from p2popt.sim.export import DEXGRASPBENCH_HANDS, export_dexgraspbench
    from p2popt.sim.params import profile_params
    from p2popt.sim.validate import hand_and_object

    result = SolveResult.load(result_path)
    if result.hand not in DEXGRASPBENCH_HANDS:
        raise BadInputError(
            f"the result is from hand '{result.hand}'; DexGraspBench models: {', '.join(DEXGRASPBENCH_HANDS)}"
        )
    hand, obj = hand_and_object(result)
    summary = export_dexgraspbench(
        result, hand, obj, out_dir, profile_params(profile), only_valid=not all_grasps, name=name, mass=mass
    )
    rep.echo(f"wrote {len(summary.files)} grasp files to {summary.grasp_dir} (object: {summary.obj_path})")
    for start, why in summary.skipped:
        rep.echo(f"skipped start {start}: {why}")
    hand_cfg = DEXGRASPBENCH_HANDS[hand.name].name
    rep.echo(
        f"evaluate: cd DexGraspBench && python src/main.py task=eval hand={hand_cfg} "
        f"grasp_dir={summary.out_dir} save_dir={summary.out_dir}.eval n_worker=1 skip=False task.obj_mass={mass:g}"
    )
