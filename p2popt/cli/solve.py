"""``p2popt solve precise|power``: grasp synthesis."""

from __future__ import annotations

import click
from rich.table import Table

from p2popt.cli.base import cli
from p2popt.cli.options import (
    arm_options,
    hand_options,
    load_arm_hand,
    load_inputs,
    object_options,
    sim_options,
    solve_options,
    solved_view,
    view_options,
)
from p2popt.cli.output import report_options
from p2popt.cli.sim import simulate
from p2popt.cli.summary import best_grasp, failure_counts, failure_details, failure_rows
from p2popt.errors import NoSolutionError
from p2popt.problems import get_problem
from p2popt.problems.settings import with_options


@cli.group()
def solve() -> None:
    """Synthesise grasps."""


@solve.command("precise")
@object_options
@hand_options
@solve_options(mu_check="antipodal", rounds=6, starts=get_problem("precise").default_starts)
@click.option(
    "--design", default=None, type=click.Path(dir_okay=False), help="Wear the covers of a design.json."
)
@click.option("--phys", default=None, metavar="PATH|builtin",
              help="Add E_phys = -f(P, q, o) of a physics surrogate to the objective (needs --design: P is its plane).")
@click.option("--phys-weight", default=1e-3, show_default=True, type=click.FloatRange(0.0),
              help="Weight of E_phys in the precise objective.")
@arm_options
@view_options
@sim_options
@report_options(json=True)
def solve_precise_cmd(
    object_, table, scale, hand, hand_config, starts, seed, out, mu, contacts, rounds, hessian, solver, rep,
    show_viewer=False, html_path=None, validate=False, mass=0.1, design=None, phys=None, phys_weight=1e-3,
    arm=None, base="-0.45,0,0", mount=None, workers=None,
):
    """Thumb-index precision grasps minimising E_precise = ||G c|| (plus w E_phys with --phys)."""
    if phys and not design:
        raise click.BadParameter("--phys needs --design (E_phys is evaluated on the design's plane)",
                                 param_hint="--phys")
    if phys and arm:
        raise click.BadParameter("--phys works on the hand alone, not with --arm", param_hint="--phys")
    table = table or arm is not None
    h, obj = load_inputs(hand, hand_config, object_, scale, table, design=design, rep=rep)
    ah = arm_hand_or_none(arm, base, mount, h, obj)
    workers = resolved_workers(workers)
    with trajectory_service("precise", h, obj, ah, workers) as service:
        _solve_precise(rep, h, obj, ah, service, design, phys, phys_weight, starts, seed, out, table, validate, mass,
                       show_viewer, html_path, workers, contacts=contacts, mu=mu, rounds=rounds, hessian=hessian,
                       solver=solver)


def _solve_precise(rep, h, obj, ah, service, design, phys, phys_weight, starts, seed, out, table, validate, mass,
                   show_viewer, html_path, workers, **options):
    """The precise command after loading: build the problem (with ``E_phys`` when asked) and :func:`run_solve`."""
    with rep.task("build precise problem") as t:
        options = dict(contacts_per_finger=options.pop("contacts"), **options)
        if phys:
            import numpy as np

            from p2popt.design import load_design
            from p2popt.learn.phys import load_phys, precise_phys_term
            from p2popt.problems.precise import PreciseGraspProblem

            plane = load_design(design)["designs"][0]["plane_wrist"]
            sur = load_phys(phys, h.extra.get("bare_hand", h.name))
            term = precise_phys_term(sur, h, obj, plane["normal"], float(np.dot(plane["normal"], plane["point"])),
                                     weight=phys_weight)
            settings = with_options(get_problem("precise").settings_class()(), **options)
            problem = PreciseGraspProblem(h, obj, settings, terms=[term])
            rep.log(f"E_phys term: {sur.source}, weight {phys_weight:g}, plane of {design}")
        else:
            problem = build_grasp_problem("precise", h, obj, arm_hand=ah, **options)
    run_solve(rep, "precise", problem, h, obj, starts, seed, out, table, validate, mass, show_viewer, html_path,
              t.elapsed, arm_hand=ah, workers=workers, service=service)


@solve.command("power")
@object_options
@hand_options
@solve_options(mu_check="force-closure", rounds=16, starts=get_problem("power").default_starts)
@arm_options
@view_options
@sim_options
@report_options(json=True)
def solve_power_cmd(
    object_, table, scale, hand, hand_config, starts, seed, out, mu, contacts, rounds, hessian, solver, rep,
    show_viewer=False, html_path=None, validate=False, mass=0.1, arm=None, base="-0.45,0,0", mount=None,
    workers=None,
):
    """All-finger power grasps: DFC force-closure energy ||G c|| (Liu et al. 2021), palm included."""
    table = table or arm is not None
    h, obj = load_inputs(hand, hand_config, object_, scale, table, rep=rep)
    ah = arm_hand_or_none(arm, base, mount, h, obj)
    with rep.task("build power problem") as t:
        problem = build_grasp_problem("power", h, obj, arm_hand=ah, contacts_per_finger=contacts, mu=mu,
                                      rounds=rounds, hessian=hessian, solver=solver)
    run_solve(rep, "power", problem, h, obj, starts, seed, out, table, validate, mass, show_viewer, html_path,
              t.elapsed, arm_hand=ah, workers=workers)


def arm_hand_or_none(arm, base, mount, hand, obj):
    """The hand mounted on ``--arm`` at ``--base`` (``None`` without ``--arm``); an object out of the arm's
    reach is exit 1 with the distances.
    """
    import numpy as np

    if arm is None:
        return None
    ah = load_arm_hand(arm, base, mount, hand)
    far = ah.unreachable(np.asarray(obj.mesh.vertices))
    if far:
        raise NoSolutionError(far)
    return ah


def resolved_workers(workers: int | None) -> int:
    """``--workers``, or without it the command's default (:func:`p2popt.cli.options.default_workers`, from the
    cores free since the command line's start where :func:`p2popt.cli.base.main` sampled them).
    """
    if workers is not None:
        return int(workers)
    from p2popt.cli.options import default_workers, idle_cores

    ctx = click.get_current_context(silent=True)
    state = ctx.find_root().obj if ctx is not None else None
    since = state.get("cpu_sample") if isinstance(state, dict) else None
    return default_workers(idle=idle_cores(since))


def trajectory_service(name: str, hand, obj, arm_hand, workers: int):
    """A :class:`~p2popt.problems.trajectories.TrajectoryService` building the approach problem of a free
    hand's pinch trajectories while this process builds and solves (``workers > 1`` on a platform that
    forks), else a context that gives ``None`` (the approach problem is then built during the solve or
    with the trajectories).
    """
    import contextlib

    from p2popt.parallel import can_fork

    if workers <= 1 or arm_hand is not None or get_problem(name, kind="grasp").tracks != "pinch" or not can_fork():
        return contextlib.nullcontext()
    from p2popt.problems.trajectories import TrajectoryService

    return TrajectoryService(name, hand, obj, table=obj.on_table, workers=workers)


def build_grasp_problem(name: str, hand, obj, arm_hand=None, **options):
    """The registered grasp problem ``name`` with its default settings changed by ``options``
    (:func:`~p2popt.problems.settings.with_options` names: ``rounds``, ``hessian``, ``solver``...); with
    ``arm_hand`` (:func:`p2popt.arms.mount_hand`) the problem of that hand on its arm
    (:class:`~p2popt.problems.arm.ArmGraspProblem`).
    """
    spec = get_problem(name, kind="grasp")
    if options.get("solver") is None:  # the problem's own default solver
        options.pop("solver", None)
    settings = with_options(spec.settings_class()(), **options)
    if arm_hand is not None:
        from p2popt.problems.arm import ArmGraspProblem

        return ArmGraspProblem(name, arm_hand, obj, settings=settings)
    return spec.build(hand, obj, settings=settings)


def run_solve(rep, name, problem, hand, obj, starts, seed, out, table, validate, mass, show_viewer, html_path,
              build_s: float = 0.0, arm_hand=None, workers: int | None = 1, service=None):
    """Solve (progress: starts done, valid so far), attach trajectories, validate when asked, report.

    With ``workers > 1`` the starts are solved in forked processes (:func:`solve_forked`) while this one
    builds the approach problem of a precision grasp's trajectories, which then run on the workers too;
    with a ``service`` (:func:`trajectory_service`, started before the build) that process builds it and
    computes the trajectories instead.
    """
    workers = resolved_workers(workers)
    if service is not None and not (service.hand is hand and service.obj is obj and service.table == problem.table):
        service.close()  # built for another world: the trajectories are made here
        service = None
    timings = {"build_s": build_s}
    approach: list = []  # built while the workers solve the starts
    # on an arm every valid grasp gets its motion (the arm executes it); a free hand: the best three
    n_traj = None if arm_hand is not None else TRAJECTORY_GRASPS

    def build_approach() -> None:
        from p2popt.problems.trajectories import approach_problem_for

        approach.append(approach_problem_for(name, hand, obj, table=problem.table))

    pinch = arm_hand is None and get_problem(name, kind="grasp").tracks == "pinch" and service is None
    with rep.task(f"solve {name}", total=starts, unit="starts") as t:
        result = solve_forked(problem, starts, seed, workers, progress=lambda k, g: t.advance(valid=int(g.valid)),
                              meanwhile=build_approach if pinch else None,
                              finish=lambda g: squeeze_record(g, hand, obj, mass))
    timings["solve_s"] = t.elapsed
    t0 = rep.elapsed
    result = with_squeeze(result, hand, obj, mass)
    timings["squeeze_s"] = rep.elapsed - t0
    t0 = rep.elapsed
    if n_traj is None:
        n_traj = len(result.valid)
    result = with_squeeze(with_trajectories(result, hand, obj, rep, max_grasps=n_traj, workers=workers,
                                            approach=approach, service=service), hand, obj, mass)
    timings["trajectories_s"] = rep.elapsed - t0
    if arm_hand is not None:
        t0 = rep.elapsed
        result = with_arm_motions(result, arm_hand, obj, rep)
        timings["arm_motion_s"] = rep.elapsed - t0
    if validate:
        t0 = rep.elapsed
        result, _ = simulate(result, hand, obj, "table" if table else "free", mass, only_valid=True, rep=rep,
                             arm_hand=arm_hand)
        timings["validation_s"] = rep.elapsed - t0
    with solved_view(result, hand, obj, show_viewer, html_path):
        report_result(result, out, rep, timings, html_path)


#: Valid grasps of a solve that get an approach trajectory (best first).
TRAJECTORY_GRASPS = 3



def squeeze_settings(obj, mass: float):
    """The command's force settings: ``mass`` [kg], on the table or free as the object is."""
    from p2popt.forces import ForceSettings

    return ForceSettings(mass=mass, protocol="table" if obj.on_table else "free")


def with_squeeze(result, hand, obj, mass: float):
    """Force-aware squeeze of the valid grasps at ``mass`` [kg] (:func:`p2popt.forces.attach_squeeze`):
    grasps the actuators cannot make resist the test wrenches become invalid; trajectories get the
    squeeze command as their squeeze knots. Squeezes already recorded with these settings
    (:func:`squeeze_record`, by the forked workers) are taken up, not computed again.
    """
    from p2popt.forces import attach_squeeze

    return attach_squeeze(result, hand, obj, squeeze_settings(obj, mass))


def squeeze_record(grasp, hand, obj, mass: float):
    """``grasp`` with the squeeze :func:`with_squeeze` computes recorded (valid grasps with contacts; nothing
    else changed): a forked worker squeezes the grasps it solved (:func:`p2popt.forces.squeeze_records`).
    """
    from p2popt.forces import squeeze_records

    return squeeze_records([grasp], hand, obj, squeeze_settings(obj, mass))[0]


def with_trajectories(result, hand, obj, rep, max_grasps: int = TRAJECTORY_GRASPS, workers: int = 1,
                      approach=(), service=None):
    """Attach the approach trajectories (open -> pre-grasp -> grasp -> squeeze) of the best valid grasps,
    with a progress line (grasps done, trajectories found); on ``workers`` forked processes, with the
    approach problems already built in ``approach`` (:func:`p2popt.problems.trajectories.attach_trajectories`),
    or by a ``service`` (:class:`~p2popt.problems.trajectories.TrajectoryService`: the same result).
    """
    from p2popt.problems.trajectories import attach_trajectories

    n = min(len(result.valid), max_grasps)
    if n == 0:
        return result
    with rep.task("approach trajectories", total=n, unit="grasps") as t:
        if service is not None:
            return service.attach(result, max_grasps, progress=lambda start, ok: t.advance(ok=int(ok)))
        result = attach_trajectories(
            result, hand, obj, max_grasps=max_grasps, progress=lambda g, res: t.advance(ok=int(res.success)),
            workers=workers, approach=approach,
        )
    return result


#: Fewest starts per worker process of a forked solve (fewer: fewer workers; one: no fork).
MIN_STARTS_PER_WORKER = 4


def solve_forked(problem, starts: int, seed: int, workers: int, progress=None, meanwhile=None, finish=None):
    """``problem.solve(starts=starts, seed=seed)`` with its starts solved in up to ``workers`` forked
    processes (at least :data:`MIN_STARTS_PER_WORKER` starts each), which inherit the built problem; the
    records are then ranked here as one solve ranks them (``solve(..., solved=records)``). A start's record
    depends only on its index and the seed, so the result is the same as solving in this process (timings
    aside). ``progress(k, grasp)`` is called as starts finish; ``meanwhile()`` runs in this process while
    the workers solve (without workers it is not called); without ``meanwhile`` this process is one of the
    ``workers``: it solves the last ``starts // workers`` starts itself while ``workers - 1`` forked ones
    solve the others (one fork fewer, and its warm memory: the quickstart's 16 starts took 0.42 CPU-s on two
    forked workers, ~0.29 in one process); ``finish(grasp) -> grasp`` runs on each record where it was solved
    (work of this process's next step done by the workers, e.g. :func:`squeeze_record`; not called without
    workers). A problem whose ``solve`` takes no ``solved`` records, fewer starts or a platform that cannot
    fork: solved here.
    """
    import inspect

    from p2popt.parallel import can_fork, fork_each

    n = min(int(workers), starts // MIN_STARTS_PER_WORKER)
    if n <= 1 or not can_fork() or "solved" not in inspect.signature(problem.solve).parameters:
        return problem.solve(starts=starts, seed=seed, progress=progress)
    solved = {}
    state = (problem, seed, finish)
    mine = 0 if meanwhile is not None else starts // n  # this process's share, solved while the others run

    def here() -> None:
        for k in range(starts - mine, starts):
            solved[k] = _solve_start(state, k)
            if progress is not None:
                progress(k, solved[k])

    forked = n if meanwhile is not None else n - 1
    for k, g in fork_each(_solve_start, state, range(starts - mine), forked,
                          meanwhile=meanwhile if meanwhile is not None else here):
        solved[k] = g
        if progress is not None:
            progress(k, g)
    return problem.solve(starts=starts, seed=seed, solved=solved)


def _solve_start(state, k: int):
    """Start ``k`` of a forked solve (:func:`solve_forked`), in a worker or in its parent."""
    problem, seed, finish = state
    g = problem.solve_start(k, seed)
    return g if finish is None else finish(g)


def with_arm_motions(result, arm_hand, obj, rep):
    """The 19-joint motions (home -> pre-grasp -> closing -> squeeze -> lift) of the valid grasps with a
    hand trajectory (:func:`p2popt.problems.arm_motion.attach_arm_motions`), with a progress line.
    """
    from p2popt.problems.arm_motion import attach_arm_motions

    n = sum(1 for g in result.valid if g.trajectory is not None)
    if n == 0:
        return result
    with rep.task("arm motions", total=n, unit="grasps") as t:
        result = attach_arm_motions(result, arm_hand, obj)
        for g in result.valid:
            if g.arm and "trajectory" in g.arm:
                t.advance(ok=int(g.arm["trajectory"]["success"]))
    return result


def auto_learned_option(f):
    """Add ``--learned PATH|builtin|rule`` for the ``auto`` commands."""
    return click.option(
        "--learned", default="builtin", show_default=True, metavar="PATH|builtin|rule",
        help="The switcher choosing precise or power per object: a .npz from 'p2popt learn switcher', "
        "'builtin' (the shipped one for the hand; the rule when there is none) or 'rule' (the geometric rule).",
    )(f)


def auto_switcher(learned: str, hand: str):
    """``(switcher or None, note)`` of an ``auto`` command (:func:`p2popt.learn.switcher.resolve_switcher`)."""
    from p2popt.learn.switcher import resolve_switcher

    return resolve_switcher(learned, hand)


@solve.command("auto")
@object_options
@hand_options
@auto_learned_option
@click.option("--starts", default=None, type=click.IntRange(1, 100000),
              help="Optimisation starts (default: the chosen problem's, 16 precise, 8 power).")
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the start sampler.")
@click.option("--out", default="result.json", show_default=True, type=click.Path(dir_okay=False), help="JSON result.")
@view_options
@sim_options
@report_options(json=True, pass_rep=False)
@click.pass_context
def solve_auto_cmd(ctx, object_, table, scale, hand, hand_config, learned, starts, seed, out, quiet, verbose, as_json,
                   show_viewer=False, html_path=None, validate=False, mass=0.1):
    """Pick precise or power for the object with the switcher (--auto), then solve it (default settings)."""
    from rich.markup import escape

    from p2popt.learn.switcher import choose
    from p2popt.progress import Reporter

    rep = Reporter(quiet=quiet)  # the choice is a log line (stderr); the solve reports the rest
    switcher, note = auto_switcher(learned, hand)
    h, obj = load_inputs(hand, hand_config, object_, scale, table, rep=rep)
    ch = choose(obj, h, switcher, note)
    prob = "" if ch.probability is None else f" (p = {ch.probability:.3f})"
    rep.log(f"auto: {ch.mode}{prob} by the {ch.source} switch: {escape(ch.reason)}")
    cmd = solve_precise_cmd if ch.mode == "precise" else solve_power_cmd
    starts = starts if starts is not None else get_problem(ch.mode).default_starts
    ctx.invoke(cmd, object_=object_, table=table, scale=scale, hand=hand, hand_config=hand_config, starts=starts,
               seed=seed, out=out, quiet=quiet, verbose=verbose, as_json=as_json, show_viewer=show_viewer,
               html_path=html_path, validate=validate, mass=mass)


def report_result(result, out: str | None, rep, timings: dict | None = None, html_path: str | None = None) -> None:
    """Print a solve's summary table and failure table, write the JSON result, say what to run next,
    set the ``--json`` document; raise :class:`NoSolutionError` when no grasp is valid.
    """
    import numpy as np

    times = np.array([g.solve_time for g in result.grasps])
    best = result.best
    table = Table(title=f"{result.problem} grasps: {result.hand} on {result.object['name']}")
    for col in (
        "starts",
        "valid",
        f"best {get_problem(result.problem).energy_label}",
        "max contact dist",
        "max penetration",
        "solve time median",
    ):
        table.add_column(col, justify="right")
    if best is not None:
        m = best.metrics
        pen = max(m.penetration_object, m.penetration_table, m.penetration_self)
        table.add_row(
            str(len(result.grasps)),
            str(len(result.valid)),
            f"{m.e_precise:.2e}",
            f"{m.max_contact_distance * 1e3:.3f} mm",
            f"{pen * 1e3:.3f} mm",
            f"{np.median(times) * 1e3:.1f} ms",
        )
    else:
        table.add_row(str(len(result.grasps)), "0", "-", "-", "-", f"{np.median(times) * 1e3:.1f} ms")
    rep.out(table)
    counts = failure_counts(result)
    trajectories = result.extra.get("trajectories") or {}
    n_bad = len(result.grasps) - len(result.valid)
    n_traj_bad = sum(not t["success"] for t in trajectories.values())
    title = f"failures: {n_bad}/{len(result.grasps)} starts rejected"
    if trajectories:
        title += f", {n_traj_bad}/{len(trajectories)} approaches failed"
    rep.failures(failure_rows(counts), title, "records", failure_details(result))
    path = result.save(out) if out else None
    nxt = [f"p2popt show {path}", f"p2popt validate {path}"] if path and result.success else []
    if path:
        rep.wrote(path, f"{len(result.grasps)} starts, {len(result.valid)} valid")
    rep.next(*nxt)
    validation = result.extra.get("validation")
    exit_code = 0 if result.success else 1
    outputs = {"result": str(path) if path else None}
    if html_path:
        outputs["html"] = str(html_path)
    rep.emit("solve", {
        "problem": result.problem,
        "hand": result.hand,
        "object": result.object.get("name"),
        "seed": result.seed,
        "starts": len(result.grasps),
        "valid": len(result.valid),
        "reason": result.reason or None,
        "failures": counts,
        "trajectories": {
            "attempted": len(trajectories),
            "ok": len(trajectories) - n_traj_bad,
        },
        "validation": None if not validation else {
            "protocol": validation["protocol"], "mass_kg": validation["mass"],
            "simulated": validation["simulated"], "held": validation["held"],
        },
        "best": best_grasp(result),
        "timings": {
            **(timings or {}),
            "start_median_s": float(np.median(times)),
            "total_s": rep.elapsed,
        },
        "outputs": outputs,
        "next": nxt,
    }, exit_code=exit_code, error=None if result.success else (result.reason or "no valid grasp"))
    if not result.success:
        raise NoSolutionError(result.reason or "no valid grasp")
