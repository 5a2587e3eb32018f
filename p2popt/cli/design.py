"""``p2popt design plane``: the thumb-index contact plane and printable covers."""

from __future__ import annotations

import os
from pathlib import Path

import click
from rich.table import Table

from p2popt.cli.base import cli
from p2popt.cli.options import hand_options, mass_option
from p2popt.cli.output import report_options


@cli.group("design")
def design_group() -> None:
    """Design fingertip covers: a contact plane shared by thumb and index."""


@design_group.command("plane")
@hand_options
@click.option("--inits", default=1000, show_default=True, type=click.IntRange(1, 1000000), help="Starts.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the starts.")
@click.option("--out", default="design.json", show_default=True, type=click.Path(dir_okay=False),
              help="Design file (plane, q, energies, STL paths).")
@click.option("--stl-dir", default="covers", show_default=True, type=click.Path(file_okay=False),
              help="Folder of the cover STLs and the covered hand's URDF/YAML.")
@click.option("--top-k", default=10, show_default=True, type=click.IntRange(1, 1000), help="Designs kept.")
@click.option("--wall", default=1.5, show_default=True, type=click.FloatRange(0.0, 10.0),
              help="Cover wall thickness [mm].")
@click.option("--workers", default=min(2, os.cpu_count() or 1), show_default=True,
              type=click.IntRange(1, 256), help="Worker processes.")
@click.option("--backend", default="processes", show_default=True, type=click.Choice(["processes", "dask"]),
              help="Fan-out of the starts.")
@click.option("--phys", default=None, metavar="PATH|builtin",
              help="Add E_phys = -f(P, q, o) of a physics surrogate ('p2popt learn phys') over --objects.")
@click.option("--objects", "phys_objects", default=None, metavar="A,B,...",
              help="With --phys: the objects of the batch (shared plane, one thumb/index posture each).")
@click.option("--phys-weight", default=0.01, show_default=True, type=click.FloatRange(0.0),
              help="Weight of E_phys (dimensionless; E_att is in metres with weight 1).")
@report_options(json=True)
def design_plane_cmd(hand, hand_config, inits, seed, out, stl_dir, top_k, wall, workers, backend, phys, phys_objects,
                     phys_weight, rep):
    """Optimise the thumb-index contact plane with a pinch posture and export printable covers.

    With --phys, E_phys (the surrogate's simulated hold probability, negated, averaged over --objects with one
    posture variable per object) joins the energy; IPOPT then uses a limited-memory Hessian.
    """
    from dataclasses import replace

    import numpy as np

    from p2popt.design.run import run_plane_design
    from p2popt.hands import load_hand
    from p2popt.problems.plane import PLANE_SOLVER, PlaneSettings

    h = load_hand(hand, hand_config)
    settings = PlaneSettings(wall_thickness=wall * 1e-3)
    terms, objs, sur = (), [], None
    if phys_objects and not phys:
        raise click.BadParameter("--objects needs --phys", param_hint="--objects")
    if phys:
        from p2popt.learn.phys import load_phys, plane_phys_term
        from p2popt.objects import load_object

        names = [o.strip() for o in (phys_objects or "").split(",") if o.strip()]
        if not names:
            raise click.BadParameter("--phys needs --objects A,B,... (the batch E_phys is averaged over)",
                                     param_hint="--objects")
        sur = load_phys(phys, h.name)
        objs = [load_object(o, table=True) for o in names]
        with rep.task("build E_phys"):
            terms = (plane_phys_term(sur, h, objs, weight=phys_weight),)
        settings = replace(settings, solver=replace(PLANE_SOLVER, hessian="limited-memory", max_iter=300))
    with rep.task("design plane", total=inits, unit="inits") as t:
        result, content, path = run_plane_design(
            h, inits=inits, seed=seed, out=out, stl_dir=stl_dir, top_k=top_k, workers=workers, backend=backend,
            settings=settings, terms=terms, progress=lambda done, total: t.update(done, total),
        )
    table = Table(title=f"contact-plane designs: {result.hand} ({result.n_success}/{result.inits} converged, "
                  f"{result.wall_time:.1f} s, {result.workers} worker(s))")
    for col in ("rank", "start", "total", "E_att mm", "E_rep mm", "E_mani m/rad", "E_pinch mm", "pads mm",
                "cross mm"):
        table.add_column(col, justify="right")
    for k, d in enumerate(result.designs[:5]):
        e = d.energies
        table.add_row(
            str(k), str(d.start), f"{d.total:.5f}", f"{e['att'] * 1e3:.2f}", f"{e['rep'] * 1e3:.3f}",
            f"{e['mani']:.4f}", f"{e['pinch'] * 1e3:.2f}", "/".join(f"{v * 1e3:.2f}" for v in d.pad_distance),
            f"{d.max_crossing * 1e3:.3f}",
        )
    rep.out(table)
    best = result.designs[0]
    rep.echo("best plane (wrist frame): n = [" + ", ".join(f"{v:+.4f}" for v in best.normal) + "], p = ["
             + ", ".join(f"{v * 1e3:+.2f}" for v in best.point) + "] mm")
    spread = float(np.degrees(result.normals_spread(10)))
    rep.echo(f"spread of the top-10 normals: {spread:.2f} deg")
    if sur is not None:
        k = sur.n_joints
        d = float(np.dot(best.normal, best.point))
        qs = np.asarray(best.term_vars["phys"]).reshape(len(objs), k)
        fs = [float(sur.probability(sur.encode(o), best.normal, d, q)[0]) for o, q in zip(objs, qs, strict=True)]
        rep.echo(f"E_phys = {best.energies['phys']:+.4f} (weight {phys_weight:g}, {sur.source}); f per object: "
                 + ", ".join(f"{o.name}: {f:.3f}" for o, f in zip(objs, fs, strict=True)))
    n_failed = result.inits - result.n_success
    if n_failed:
        rep.failures([("", "IPOPT did not converge", n_failed)], f"failures: {n_failed}/{result.inits} starts",
                     "starts")
    covers = {}
    for f, c in content["covers"].items():
        rep.wrote(c["stl_mm"], cover_line(f, c))
        covers[f] = {"stl_mm": c["stl_mm"], "stl_m": c["stl_m"], "stl_print_mm": c["stl_print_mm"],
                     "print_error": c.get("print_error", "")}
    hand_files = content["covered_hand"]
    rep.wrote(hand_files["urdf"], f"covered hand, with {hand_files['yaml']}")
    rep.wrote(path, f"{len(result.designs)} designs")
    nxt = f"p2popt solve precise --object examples/objects/nut.obj --hand {hand} --design {path}"
    if hand_config:
        nxt = nxt.replace(f"--hand {hand}", f"--hand {hand} --hand-config {hand_config}")
    rep.next(nxt)
    rep.emit("design", {
        "hand": result.hand,
        "inits": result.inits,
        "converged": result.n_success,
        "kept": len(result.designs),
        "best": {
            "start": best.start, "total": best.total, "energies": dict(best.energies),
            "normal": list(best.normal), "point_m": list(best.point), "q_rad": list(best.q),
            "pad_distance_m": list(best.pad_distance), "max_crossing_m": best.max_crossing,
        },
        "normals_spread_deg": spread,
        "failures": {"start": {"IPOPT did not converge": n_failed}} if n_failed else {},
        "timings": {"total_s": rep.elapsed, "design_s": result.wall_time, "workers": result.workers},
        "outputs": {"design": str(path), "covers": covers, "covered_hand": dict(hand_files)},
        "next": [nxt],
    })


def cover_line(finger: str, entry: dict) -> str:
    """One line per cover of ``design.json``'s ``covers``: its STLs, and its printable part or why it has none."""
    printed = (
        f"print {entry['stl_print_mm']}"
        if entry.get("stl_print_mm")
        else f"no printable part ({entry.get('print_error') or 'the mesh boolean failed'})"
    )
    return f"{finger} cover, mm; also {entry['stl_m']} (m), {printed}"


@design_group.command("dataset")
@click.option("--hand", default="xhand", show_default=True, help="Built-in hand or URDF path (the bare hand).")
@click.option("--planes", "n_planes", default=12, show_default=True, type=click.IntRange(1, 100000),
              help="Planes: the optimised one plus N-1 sampled around it.")
@click.option("--objects", "objects", required=True, metavar="A,B,...",
              help="Training objects (built-in names or mesh paths in metres), comma-separated.")
@click.option("--starts", default=8, show_default=True, type=click.IntRange(1, 100000),
              help="Precise starts per (plane, object): one record each.")
@click.option("--tilt-deg", default=25.0, show_default=True, type=click.FloatRange(0.0, 90.0),
              help="Largest tilt of a sampled plane's normal from the optimised one [deg].")
@click.option("--offset-mm", default=3.0, show_default=True, type=click.FloatRange(0.0, 50.0),
              help="Largest shift of a sampled plane along its normal [mm].")
@click.option("--plane-seed", default=0, show_default=True, type=int, help="Seed of the plane sampling.")
@click.option("--inits", default=50, show_default=True, type=click.IntRange(1, 1000000),
              help="Starts of the plane NLP for the optimised plane.")
@mass_option
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Dataset folder.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 4096), help="Parallel jobs.")
@click.option("--backend", default="processes", show_default=True, type=click.Choice(["processes", "dask"]),
              help="Batch engine backend.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="With --backend dask: a running scheduler (tcp://host:8786) instead of a local cluster.")
@report_options()
def design_dataset_cmd(hand, n_planes, objects, starts, tilt_deg, offset_mm, plane_seed, inits, mass, out_dir,
                       workers, backend, scheduler, rep):
    """Simulate precision grasps on many contact-plane designs: the data of the physics surrogate.

    Plane 0 is the optimised design, the others are sampled around it (normal tilted up to --tilt-deg,
    shifted up to --offset-mm along it); each gets covers and a covered hand, and every (plane, object)
    pair is a batch job of --starts precise table-protocol starts validated in MuJoCo at --mass. Rerun
    the same command to resume. Writes OUT/phys.json and OUT/records.jsonl (one record per plane,
    object and start); 'p2popt learn phys OUT' trains the surrogate on it.
    """
    import numpy as np

    from p2popt.batch import BatchJob, check_inputs, run_batch
    from p2popt.errors import NoSolutionError
    from p2popt.learn.phys_data import (
        describe_phys,
        phys_jobs,
        prepare_planes,
        read_records,
        write_phys_description,
    )

    objs = [o.strip() for o in objects.split(",") if o.strip()]
    if not objs:
        raise click.BadParameter("give at least one object", param_hint="--objects")
    if len(set(objs)) != len(objs):
        raise click.BadParameter("an object is listed twice", param_hint="--objects")
    settings = {"planes": n_planes, "starts": starts, "tilt_deg": tilt_deg, "offset_mm": offset_mm,
                "plane_seed": plane_seed, "inits": inits, "mass": mass, "protocol": "table"}
    base = describe_phys(hand, [], objs, settings)
    write_phys_description(out_dir, base)  # refuses a folder holding another dataset before any work
    check_inputs([BatchJob("precise", hand, o, 0, starts=starts, table=True, mass=mass) for o in objs])
    with rep.task("planes", total=n_planes, unit="planes") as t:
        planes = prepare_planes(hand, out_dir, n_planes, np.radians(tilt_deg), offset_mm * 1e-3, plane_seed, inits,
                                progress=lambda m: (rep.log("  " + m), t.advance(1 if m.startswith("plane ") else 0)))
    write_phys_description(out_dir, describe_phys(hand, planes, objs, settings))
    jobs = phys_jobs(planes, objs, starts, mass)
    n_cov = sum(bool(p.get("hand")) for p in planes)
    rep.log(f"design dataset: {n_cov}/{len(planes)} planes with covers x {len(objs)} objects = {len(jobs)} jobs of "
            f"{starts} starts (table, {mass * 1e3:g} g), into {out_dir}")
    with rep.task("design dataset", total=len(jobs), unit="jobs") as t:
        summary = run_batch(jobs, out_dir, workers=workers, backend=backend, scheduler=scheduler,
                            progress=rep.job_progress(t))
    records = read_records(out_dir, write=True)
    held = sum(r["held"] for r in records)
    rep.echo(f"{len(records)} records ({len(planes)} planes, {n_cov} with covers; {len(objs)} objects; "
             f"{starts} starts): "
             f"{held} held ({held / max(len(records), 1):.1%}) in {summary.seconds:.0f} s")
    per_plane = {}
    for r in records:
        per_plane.setdefault(r["plane"], []).append(r["held"])
    rep.echo("held rate per plane: " + ", ".join(f"p{k}: {np.mean(v):.2f}" for k, v in sorted(per_plane.items())))
    rep.wrote(Path(out_dir) / "records.jsonl", f"{len(records)} records")
    rep.next(f"p2popt learn phys {out_dir} --out phys.npz")
    if summary.interrupted:
        raise NoSolutionError("interrupted; run the same command again to resume")
    if summary.count("error"):
        raise NoSolutionError(f"{summary.count('error')} jobs failed (see above); run the same command again")
