"""``p2popt batch``: dataset generation over hand x object x seed jobs."""

from __future__ import annotations

import os
import re
import statistics
import warnings
from pathlib import Path

import click

from p2popt.cli.base import cli
from p2popt.cli.options import sim_options, solver_option
from p2popt.cli.output import report_options
from p2popt.errors import BadInputError, NoSolutionError
from p2popt.parallel import BACKENDS as PARALLEL_BACKENDS
from p2popt.problems import problem_names
from p2popt.progress import count_reasons


def _seeds(text: str) -> list[int]:
    """``"0,1,5"`` or ``"0-9"`` (inclusive) or a mix, as a list of seeds."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        try:
            if re.fullmatch(r"\d+-\d+", part):
                a, b = (int(x) for x in part.split("-"))
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise BadInputError(f"--seeds takes integers and ranges like '0,3,5-9', not {part!r}") from None
    return list(dict.fromkeys(seeds))


def _batch_objects(objects: tuple[str, ...], objects_dir: str | None) -> list[str]:
    from p2popt.objects import SUPPORTED_EXTENSIONS

    specs = [o.strip() for group in objects for o in group.split(",") if o.strip()]
    if objects_dir is not None:
        folder = Path(objects_dir)
        if not folder.is_dir():
            raise BadInputError(f"--objects-dir '{folder}' is not a folder")
        found = sorted(str(p) for p in folder.iterdir() if p.suffix.lower() in SUPPORTED_EXTENSIONS)
        if not found:
            raise BadInputError(
                f"--objects-dir '{folder}' holds no mesh files ({', '.join(SUPPORTED_EXTENSIONS)})"
            )
        specs += found
    if not specs:
        raise BadInputError("give the batch's objects with --objects and/or --objects-dir")
    return list(dict.fromkeys(specs))


def _auto_jobs(hands: list[str], objects: list[str], seeds: list[int], learned: str, opts: dict, con) -> list:
    """The jobs of ``batch --auto``: per hand and object the problem the switcher picks."""
    from p2popt.batch import BatchJob, plan
    from p2popt.cli.solve import auto_switcher
    from p2popt.hands import load_hand
    from p2popt.learn.switcher import choose
    from p2popt.objects import load_object

    plan("precise", hands, objects, seeds, **opts)  # checks the specs
    jobs = []
    for hand in hands:
        h, (switcher, note) = load_hand(hand), auto_switcher(learned, hand)
        for spec in objects:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                obj = load_object(spec, scale=opts["scale"], table=opts["table"])
            ch = choose(obj, h, switcher, note)
            prob = "" if ch.probability is None else f", p = {ch.probability:.3f}"
            con.print(f"  auto: {h.name} / {spec}: {ch.mode} ({ch.source}{prob})", soft_wrap=True, highlight=False)
            jobs += [BatchJob(ch.mode, hand, spec, s, **opts) for s in seeds]
    return jobs


@cli.command("batch")
@click.argument("problem", type=click.Choice(list(problem_names("grasp"))), required=False)
@click.option("--auto", is_flag=True, help="Pick precise or power per hand and object with the switcher "
              "(--learned) instead of giving PROBLEM.")
@click.option("--learned", default="builtin", show_default=True, metavar="PATH|builtin|rule",
              help="With --auto: a switcher .npz, 'builtin' (the shipped one per hand; the rule when there is none) "
              "or 'rule'.")
@click.option("--objects", "objects", multiple=True, metavar="A,B,...",
              help="Mesh files or built-in objects (comma-separated, repeatable).")
@click.option("--objects-dir", default=None, type=click.Path(file_okay=False),
              help="Also every mesh file in this folder.")
@click.option("--hands", default="xhand", show_default=True, metavar="A,B,...",
              help="Built-in hands or URDF paths (their YAML next to them), comma-separated.")
@click.option("--seeds", default="0", show_default=True, metavar="0,1,5-9", help="Seeds (a job per seed).")
@click.option("--starts", default=None, type=click.IntRange(1, 100000),
              help="Starts per job (default: the problem's, 16 precise, 8 power).")
@click.option("--table", is_flag=True, help="Objects rest on a table in their most stable pose.")
@click.option("--scale", default=None, type=click.FloatRange(0.0, min_open=True),
              help="Mesh unit scale (0.001 for millimetre meshes).")
@click.option("--trajectories/--no-trajectories", default=True, show_default=True,
              help="Attach approach trajectories to the best valid grasps.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder: <problem>/<hand>/<object>/seed<k>.json and manifest.jsonl.")
@click.option("--workers", default=min(2, os.cpu_count() or 1), show_default=True, type=click.IntRange(1, 4096),
              help="Parallel jobs.")
@click.option("--chunk-starts", default=None, type=click.IntRange(1, 100000), metavar="N",
              help="With worker processes: solve each job's starts in chunks of at most N as separate tasks, merged "
              "into the job's file, the same content (default: chunks when the batch has few jobs per worker, "
              "and the batch's last starts in chunks down to one start).")
@click.option("--backend", default="processes", show_default=True, type=click.Choice(list(PARALLEL_BACKENDS)),
              help="Local worker processes, or dask.distributed (pip install 'p2popt[dist]').")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="With --backend dask: a running scheduler (tcp://host:8786) instead of a local cluster.")
@solver_option
@sim_options
@report_options(json=True)
def batch_cmd(problem, auto, learned, objects, objects_dir, hands, seeds, starts, table, scale, trajectories, out_dir,
              workers, chunk_starts, backend, scheduler, solver, validate, mass, rep):
    """Solve many hand x object x seed jobs into a dataset folder; rerun the same command to resume.

    Every finished job's result is written atomically, so an interrupted batch keeps everything it
    finished; jobs whose result file is already complete are skipped. Exit code 0 when every job has a
    result (with or without a valid grasp), 1 when interrupted or some jobs failed, 2 for bad input.
    """
    from p2popt.batch import check_inputs, plan, run_batch

    hand_specs = [h.strip() for h in hands.split(",") if h.strip()]
    if auto == (problem is not None):
        raise BadInputError("give either PROBLEM (precise or power) or --auto")
    opts = dict(starts=starts, table=table, scale=scale, trajectories=trajectories, validate=validate, mass=mass,
                solver=solver)
    specs = _batch_objects(objects, objects_dir)
    if auto:
        jobs = _auto_jobs(hand_specs, specs, _seeds(seeds), learned, opts, rep.log_console)
    else:
        jobs = plan(problem, hand_specs, specs, _seeds(seeds), **opts)
    for note in check_inputs(jobs):
        rep.warn(note)
    rep.log(f"batch: {len(jobs)} {'auto-chosen' if auto else problem} jobs ({len(hand_specs)} hands x "
            f"{len(jobs) // len(hand_specs)} object-seeds) into {out_dir}, {workers} {backend} workers")
    with rep.task("batch", total=len(jobs), unit="jobs") as t:
        report = rep.job_progress(t, word="valid", errors=False)  # the failures are listed below
        summary = run_batch(jobs, out_dir, workers=workers, backend=backend, scheduler=scheduler, progress=report,
                            chunk_starts=chunk_starts)
    counts = {k: summary.count(k) for k in ("solved", "no-solution", "skipped", "error")}
    ran = [o for o in summary.outcomes if o.status != "skipped"]
    manifest = Path(out_dir) / "manifest.jsonl"
    rep.echo(", ".join(f"{v} {k}" for k, v in counts.items()) + f" in {summary.seconds:.1f} s")
    failures = {
        "error": dict(count_reasons(o.message for o in summary.outcomes if o.status == "error").most_common()),
        "no-solution": dict(
            count_reasons(o.message or "no valid grasp" for o in summary.outcomes if o.status == "no-solution")
            .most_common()
        ),
    }
    failures = {k: v for k, v in failures.items() if v}
    rows = [(stage, k, n) for stage, c in failures.items() for k, n in c.items()]
    details = [f"{o.job.key}: {o.status}: {o.message}" for o in summary.outcomes
               if o.status in ("error", "no-solution")]
    rep.failures(rows, f"failures: {counts['error']} jobs failed, {counts['no-solution']} found no valid grasp",
                 "jobs", details)
    rep.wrote(manifest, f"{len(summary.outcomes)} of {len(jobs)} jobs, results under {out_dir}")
    example = next((o.path for o in summary.outcomes if o.status in ("solved", "skipped") and o.valid), None)
    if summary.interrupted or counts["error"]:
        nxt = ["the same command again (it resumes: finished jobs are skipped)"]
    elif example:
        nxt = [f"p2popt show {example}", f"p2popt validate {example}"]
    else:
        nxt = []
    rep.next(*nxt)
    seconds = [o.seconds for o in ran]
    exit_code = 1 if summary.interrupted or counts["error"] else 0
    rep.emit("batch", {
        "problem": "auto" if auto else problem,
        "jobs": len(jobs),
        "finished": len(summary.outcomes),
        "counts": counts,
        "valid_grasps": sum(o.valid for o in summary.outcomes),
        "interrupted": summary.interrupted,
        "failures": failures,
        "errors": [{"key": o.job.key, "message": o.message} for o in summary.outcomes if o.status == "error"],
        "timings": {
            "total_s": rep.elapsed,
            "batch_s": summary.seconds,
            "job_median_s": float(statistics.median(seconds)) if seconds else None,
            "jobs_per_s": len(ran) / summary.seconds if ran and summary.seconds > 0 else None,
            "idle_worker_s": summary.idle_worker_seconds,
            "workers": workers,
            "backend": backend,
        },
        "outputs": {"out_dir": str(out_dir), "manifest": str(manifest)},
        "next": nxt if example and not exit_code else [],
    }, exit_code=exit_code, error=None if not exit_code else "interrupted" if summary.interrupted else
        f"{counts['error']} of {len(jobs)} jobs failed")
    if summary.interrupted:
        missing = len(jobs) - len(summary.outcomes)
        raise NoSolutionError(f"interrupted with {missing} jobs left; run the same command again to resume")
    if counts["error"]:
        raise NoSolutionError(f"{counts['error']} of {len(jobs)} jobs failed (see the table above); "
                              "fix them and run the same command again to redo only those")
