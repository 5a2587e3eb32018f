"""``p2popt learn dataset|switcher``: physics-labelled data and the learned power/precision switcher."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import click

from p2popt.cli.base import cli
from p2popt.cli.batch import _seeds
from p2popt.cli.options import mass_option
from p2popt.cli.output import report_options
from p2popt.errors import BadInputError, NoSolutionError


@cli.group("learn")
def learn() -> None:
    """Learned models: physics-labelled datasets and their training (training needs p2popt[learn])."""


@learn.command("dataset")
@click.option("--hand", default="xhand", show_default=True, help="Built-in hand or URDF path.")
@click.option("--per-family", default=12, show_default=True, type=click.IntRange(0, 10000),
              help="Generated objects per built-in family (box, cylinder, sphere, plate, rod, nut).")
@click.option("--families", default=None, metavar="A,B,...", help="Only these families (default: all).")
@click.option("--object-seed", default=0, show_default=True, type=int, help="Seed of the generated sizes.")
@click.option("--objects-dir", default=None, type=click.Path(file_okay=False),
              help="Also every mesh file in this folder (family 'mesh').")
@click.option("--scale", default=None, type=click.FloatRange(0.0, min_open=True),
              help="Unit scale of the folder's meshes (0.001 for millimetres).")
@click.option("--starts", default=6, show_default=True, type=click.IntRange(1, 100000),
              help="Starts per object, problem and seed.")
@click.option("--seeds", default="0", show_default=True, metavar="0,1,5-9", help="Solver seeds.")
@click.option("--table", is_flag=True, help="Objects on a table (table protocol) instead of free-floating.")
@mass_option
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Dataset folder.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, 4096), help="Parallel jobs.")
@report_options()
def dataset_cmd(hand, per_family, families, object_seed, objects_dir, scale, starts, seeds, table, mass, out_dir,
                workers, rep):
    """Label objects by simulated outcome: precise and power synthesis + MuJoCo validation per object.

    Writes OUT/labels.json (object set, job and validator settings) and the batch results; rerun the
    same command to resume. An object's label is the problem with the higher simulated success rate
    (tie / all-fail recorded as such); 'p2popt learn switcher OUT' trains on it.
    """
    from p2popt.batch import check_inputs, run_batch
    from p2popt.learn.dataset import describe, label_jobs, read_labels, write_description
    from p2popt.learn.objects import object_set
    from p2popt.objects import SUPPORTED_EXTENSIONS

    fams = [f.strip() for f in families.split(",") if f.strip()] if families else None
    objs = [(f, o, None) for f, o in object_set(per_family, object_seed, fams)] if per_family else []
    if objects_dir is not None:
        folder = Path(objects_dir)
        if not folder.is_dir():
            raise BadInputError(f"--objects-dir '{folder}' is not a folder")
        meshes = sorted(str(p.resolve()) for p in folder.iterdir() if p.suffix.lower() in SUPPORTED_EXTENSIONS)
        if not meshes:
            raise BadInputError(f"--objects-dir '{folder}' holds no mesh files ({', '.join(SUPPORTED_EXTENSIONS)})")
        objs += [("mesh", m, scale) for m in meshes]
    if not objs:
        raise BadInputError("no objects: give --per-family >= 1 and/or --objects-dir")
    seed_list = _seeds(seeds)
    gen = {"per_family": per_family, "families": fams, "object_seed": object_seed, "objects_dir": objects_dir}
    desc = describe(objs, hand, starts, seed_list, mass, table, gen)
    jobs = label_jobs([o for _, o, _ in objs], hand, starts, seed_list, mass, table, [s for _, _, s in objs])
    check_inputs(jobs)
    write_description(out_dir, desc)
    rep.log(f"learn dataset: {len(objs)} objects x (precise + power) x {len(seed_list)} seeds = {len(jobs)} jobs, "
            f"{starts} starts each, validated ({'table' if table else 'free'}, {mass * 1e3:g} g), into {out_dir}")
    with rep.task("learn dataset", total=len(jobs), unit="jobs") as t:
        summary = run_batch(jobs, out_dir, workers=workers, progress=rep.job_progress(t))
    if summary.interrupted:
        raise NoSolutionError("interrupted; run the same command again to resume")
    errors = summary.count("error")
    labels, _ = read_labels(out_dir, hand)
    counts = {k: sum(lab.label == k for lab in labels) for k in ("precise", "power", "tie", "all-fail")}
    rep.echo(f"{len(labels)} objects labelled in {summary.seconds:.0f} s: "
             + ", ".join(f"{v} {k}" for k, v in counts.items()))
    rep.wrote(Path(out_dir) / "labels.json", f"{len(labels)} objects")
    rep.next(f"p2popt learn switcher {out_dir} --hand {hand} --out switcher.npz")
    if errors:
        raise NoSolutionError(f"{errors} jobs failed (see above); run the same command again to redo them")


def _fmt_eval(name: str, e: dict) -> str:
    c = e["confusion"]
    return (f"{name:<15} accuracy {e['accuracy']:.3f} ({e['decisive']} decisive)  success rate {e['success_rate']:.3f}"
            f"  confusion (true precise -> chosen precise/power: {c['precise']['precise']}/{c['precise']['power']};"
            f" true power -> {c['power']['precise']}/{c['power']['power']})")


@learn.command("switcher")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--hand", default="xhand", show_default=True, help="The hand (the dataset's).")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Switcher .npz to write.")
@click.option("--epochs", default=200, show_default=True, type=click.IntRange(1, 100000))
@click.option("--lr", default=1e-3, show_default=True, type=click.FloatRange(0.0, min_open=True))
@click.option("--test-fraction", default=0.25, show_default=True, type=click.FloatRange(0.0, 1.0, max_open=True),
              help="Share of each family's objects held out (split by object).")
@click.option("--split-seed", default=0, show_default=True, type=int, help="Seed of the object split.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of initialisation and augmentation.")
@click.option("--points", default=512, show_default=True, type=click.IntRange(16, 100000),
              help="Points per cloud (training and inference).")
@click.option("--folds", default=0, show_default=True, type=click.IntRange(0, 100),
              help="Also cross-validate by object with this many folds (every object held out once).")
@click.option("--report", "report_path", default=None, type=click.Path(dir_okay=False),
              help="Also write the full report (split, losses, per-object rows) as JSON.")
@click.option("--json", "json_out", is_flag=True, help="Print the held-out evaluation as JSON.")
@report_options()
def switcher_cmd(dataset, hand, out, epochs, lr, test_fraction, split_seed, seed, points, folds, report_path, json_out,
                 rep):
    """Train the PointNet + MLP (256, 128) switcher on a label dataset; compare it with the rule on
    held-out objects (accuracy, confusion, success rate when following each).
    """
    from p2popt.learn.switcher import cross_validate, fit_switcher

    if not Path(out).resolve().parent.is_dir():
        raise BadInputError(f"cannot write '{out}': its folder does not exist")
    from p2popt.learn.train import TrainSettings  # a one-line error when torch is missing
    from p2popt.progress import epoch_callback

    if folds == 1:
        raise BadInputError("--folds takes 0 (no cross-validation) or at least 2")
    settings = TrainSettings(epochs=epochs, lr=lr, seed=seed)
    with rep.task("train switcher", total=epochs, unit="epochs") as t:  # epochs and loss on stderr
        switcher, report = fit_switcher(dataset, hand, test_fraction, split_seed, settings, points, progress=rep.log,
                                        epoch_progress=epoch_callback(t))
    if folds:
        with rep.task("cross-validate", total=folds * epochs, unit="epochs") as t:
            cv = cross_validate(dataset, hand, folds, split_seed, settings, points, progress=rep.log,
                                epoch_progress=epoch_callback(t))
        report["cv_eval"], report["cv_objects"] = cv["eval"], cv["objects"]
        summary = {**switcher.model.meta["summary"], "cv": {"folds": folds, **{
            k: {m: v[m] for m in ("accuracy", "success_rate")} for k, v in cv["eval"].items()}}}
        switcher = replace(switcher, model=replace(switcher.model, meta={**switcher.model.meta, "summary": summary}))
    switcher.save(out)
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=1) + "\n")
    if json_out:
        click.echo(json.dumps({k: report.get(k) for k in ("labels", "train", "test", "fit_on", "train_seconds",
                                                          "test_eval", "train_eval", "cv_eval")}))
        return
    for part in ("test", "train", "cv"):
        ev = report.get(part + "_eval")
        if ev is None:
            continue
        what = f"{part} objects ({report[part]})" if part != "cv" else f"{folds}-fold cross-validation"
        rep.echo(f"{what}: oracle success rate {ev['learned']['oracle_rate']:.3f}")
        for name, e in ev.items():
            rep.echo("  " + _fmt_eval(name, e))
    rep.wrote(out, "the switcher")
    rep.next(f"p2popt classify --object OBJECT --hand {hand} --learned {out}",
             f"p2popt solve auto --object OBJECT --hand {hand} --learned {out}")


@learn.command("evaluate")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--hand", default="xhand", show_default=True, help="The hand (the dataset's).")
@click.option("--learned", default="builtin", show_default=True, metavar="PATH|builtin",
              help="The switcher to score: a .npz from 'p2popt learn switcher' or 'builtin'.")
@click.option("--json", "json_out", is_flag=True, help="Print the evaluations as JSON.")
@report_options()
def evaluate_cmd(dataset, hand, learned, json_out, rep):
    """Score a trained switcher beside the rule on every object of a label dataset (accuracy, confusion,
    success rate when following each), e.g. on newly labelled objects or after regenerating labels.
    """
    from p2popt.classify import classify
    from p2popt.hands import load_hand
    from p2popt.learn.dataset import read_labels
    from p2popt.learn.switcher import evaluate, load_labelled_object, load_switcher

    sw = load_switcher(learned, hand)
    labels, desc = read_labels(dataset, hand)
    h = load_hand(hand)
    table = bool(desc["jobs"].get("table", False))
    learned_modes, rule_modes = [], []
    for lab in labels:
        obj = load_labelled_object(lab.object, table, lab.scale)
        learned_modes.append("precise" if sw.probability(obj) >= 0.5 else "power")
        rule_modes.append(classify(obj, h).mode)
    ev = {
        "learned": evaluate(labels, learned_modes).to_dict(),
        "rule": evaluate(labels, rule_modes).to_dict(),
        "always-precise": evaluate(labels, ["precise"] * len(labels)).to_dict(),
        "always-power": evaluate(labels, ["power"] * len(labels)).to_dict(),
    }
    if json_out:
        click.echo(json.dumps({"objects": len(labels), "switcher": sw.source, "eval": ev}))
        return
    rep.echo(f"{len(labels)} objects of {dataset}, switcher {sw.source}: oracle success rate "
             f"{ev['learned']['oracle_rate']:.3f}")
    for name, e in ev.items():
        rep.echo("  " + _fmt_eval(name, e))


@learn.command("phys")
@click.argument("dataset", type=click.Path(file_okay=False))
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Surrogate .npz to write.")
@click.option("--epochs", default=150, show_default=True, type=click.IntRange(1, 100000))
@click.option("--lr", default=1e-3, show_default=True, type=click.FloatRange(0.0, min_open=True))
@click.option("--test-fraction", default=0.25, show_default=True, type=click.FloatRange(0.0, 1.0, max_open=True),
              help="Share of the objects held out (split by object).")
@click.option("--test-objects", default=None, metavar="A,B,...", help="Hold out exactly these objects instead.")
@click.option("--split-seed", default=0, show_default=True, type=int, help="Seed of the object split.")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of initialisation and augmentation.")
@click.option("--points", default=256, show_default=True, type=click.IntRange(16, 100000),
              help="Points per cloud (training and inference).")
@click.option("--report", "report_path", default=None, type=click.Path(dir_okay=False),
              help="Also write the full report (split, loss curves, scores, calibration) as JSON.")
@click.option("--manifest", "manifest_path", default=None, type=click.Path(dir_okay=False),
              help="Also write the data manifest (the dataset's phys.json and every record) as JSON.")
@click.option("--json", "json_out", is_flag=True, help="Print the report as JSON.")
@report_options()
def phys_cmd(dataset, out, epochs, lr, test_fraction, test_objects, split_seed, seed, points, report_path,
             manifest_path, json_out, rep):
    """Train the physics surrogate f(P, q, o) (PointNet + MLP (256, 128)) on a design dataset; print the loss
    curves, ROC-AUC and calibration on held-out objects (and a constant predictor's figures to beat).
    """
    from p2popt.learn.phys import fit_phys

    if not Path(out).resolve().parent.is_dir():
        raise BadInputError(f"cannot write '{out}': its folder does not exist")
    from p2popt.learn.train import TrainSettings  # a one-line error when torch is missing
    from p2popt.progress import epoch_callback

    settings = TrainSettings(epochs=epochs, lr=lr, seed=seed, activation="silu", batch=64)
    held = [o.strip() for o in test_objects.split(",") if o.strip()] if test_objects else None
    with rep.task("train phys", total=epochs, unit="epochs") as t:
        sur, report = fit_phys(dataset, test_fraction, split_seed, settings, points, progress=rep.log,
                               epoch_progress=epoch_callback(t), test_objects=held)
    sur.save(out)
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=1) + "\n")
    if manifest_path:
        from p2popt.learn.phys import write_manifest

        write_manifest(dataset, manifest_path)
    if json_out:
        click.echo(json.dumps(report))
        return
    curve, val = report["loss_curve"], report["val_loss_curve"]
    marks = sorted({0, len(curve) // 4, len(curve) // 2, 3 * len(curve) // 4, len(curve) - 1})
    rep.echo("loss curve (epoch: train / held-out cross-entropy): " + ", ".join(
        f"{e + 1}: {curve[e]:.3f}" + (f" / {val[e]:.3f}" if val else "") for e in marks))
    for part in ("test", "train"):
        sc = report.get(part)
        if sc is None:
            continue
        what = (f"held-out objects ({', '.join(report['test_objects'])})" if part == "test"
                else f"training objects ({len(report['train_objects'])})")
        c = sc["constant"]
        rep.echo(f"{what}: {sc['records']} records, {sc['positives']} held; ROC-AUC {sc['roc_auc']:.3f}, "
                 f"log loss {sc['log_loss']:.3f} (constant {c['p']:.2f}: {c['log_loss']:.3f}), "
                 f"Brier {sc['brier']:.3f} (constant {c['brier']:.3f}), accuracy {sc['accuracy']:.3f}")
        if part == "test":
            rep.echo("  calibration (predicted -> observed, records): " + ", ".join(
                f"[{b['bin'][0]:.1f}, {b['bin'][1]:.1f}): {b['predicted']:.2f} -> {b['observed']:.2f} ({b['count']})"
                for b in sc["calibration"] if b["count"]))
    rep.wrote(out, f"the physics surrogate ({report['records']} records)")
    rep.next(f"p2popt design plane --phys {out} --objects OBJECT,OBJECT")
