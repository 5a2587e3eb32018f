"""Options and helpers shared by the command groups (hand, object, viewer, simulation, solve)."""

from __future__ import annotations

import contextlib
import os
import warnings
from pathlib import Path

import click
from rich.console import Console

from p2popt.errors import BadInputError


# ---------------------------------------------------------------------- shared options
def hand_options(f):
    """Add ``--hand`` and ``--hand-config``."""
    f = click.option(
        "--hand-config",
        default=None,
        type=click.Path(dir_okay=False),
        help="YAML hand configuration for a URDF/MJCF path (default: a .yaml beside it, else a drafted one).",
    )(f)
    f = click.option(
        "--hand",
        default="xhand",
        show_default=True,
        help="Built-in hand (xhand, inspire, allegro), a URDF or MJCF (.xml) file, or a hand configuration "
        ".yaml (see 'p2popt hand init').",
    )(f)
    return f


def arm_options(f):
    """Add ``--arm``, ``--base`` and ``--mount`` (a hand on an arm; the table is implied)."""
    f = click.option(
        "--mount",
        default=None,
        metavar="X,Y,Z,ROLL,PITCH,YAW",
        help="flange_T_wrist of the hand [m, rad] (default: the arm YAML's mount; xarm7: the wrist on the flange).",
    )(f)
    f = click.option(
        "--base",
        default="-0.45,0,0",
        show_default=True,
        metavar="X,Y,Z[,YAW]",
        help="World position [m] (and yaw [rad]) of the arm base; the object stands at the origin.",
    )(f)
    f = click.option(
        "--arm",
        default=None,
        help="Mount the hand on an arm: xarm7 or an arm YAML; the arm joints become decision variables.",
    )(f)
    return f


def parse_numbers(text: str, counts: tuple[int, ...], option: str) -> list[float]:
    """Comma-separated finite numbers, as many as one of ``counts`` (raises :class:`BadInputError`)."""
    import math

    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        values = []
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        raise BadInputError(f"{option} needs {' or '.join(map(str, counts))} comma-separated numbers, got {text!r}")
    return values


def load_arm_hand(arm: str, base: str, mount: str | None, hand):
    """The :class:`~p2popt.arms.ArmHand` of ``--arm/--base/--mount`` for a loaded hand."""
    from p2popt.arms import base_pose, load_arm, mount_hand, pose_from_xyz_rpy

    b = parse_numbers(base, (3, 4), "--base")
    flange_T_wrist = None
    if mount is not None:
        m = parse_numbers(mount, (6,), "--mount")
        flange_T_wrist = pose_from_xyz_rpy(m[:3], m[3:])
    return mount_hand(load_arm(arm), hand, base_pose(*b), flange_T_wrist)


def object_options(f):
    """Add ``--object``, ``--table`` and ``--scale``."""
    f = click.option(
        "--scale", type=float, default=None, help="Scale factor for the mesh (0.001 for millimetres)."
    )(f)
    f = click.option(
        "--table", is_flag=True, help="Rest the object on a table (z = 0) in its most stable pose."
    )(f)
    f = click.option(
        "--object",
        "object_",
        required=True,
        help="Mesh file (OBJ/STL/PLY/OFF/GLB) or a built-in object (see 'p2popt objects').",
    )(f)
    return f


def load_inputs(
    hand: str, hand_config: str | None, object_: str, scale: float | None, table: bool, design=None, rep=None
):
    """Load the hand (wearing a design's covers if given) and the object; mesh warnings go to stderr
    (through ``rep``, a :class:`~p2popt.progress.Reporter`, when given: none when it is quiet).
    """
    from p2popt.hands import load_hand
    from p2popt.objects import load_object

    step = rep.task(f"load {hand} and {object_}") if rep is not None else contextlib.nullcontext()
    with step, warnings.catch_warnings(record=True) as caught:  # hand (a drafted configuration) and mesh warnings
        warnings.simplefilter("always")
        h = load_hand(hand, hand_config)
        obj = load_object(object_, scale=scale, table=table)
        if design is not None:
            from p2popt.design import hand_with_design

            h = hand_with_design(h, design)
    for w in caught:
        if rep is not None:
            rep.warn(str(w.message))
        else:
            Console(stderr=True, highlight=False).print(f"[yellow]warning:[/] {w.message}")
    return h, obj


# ---------------------------------------------------------------------- viewer (p2popt/viz.py)
def view_options(f):
    """Add ``--show`` and ``--html``."""
    f = click.option(
        "--html", "html_path", default=None, type=click.Path(dir_okay=False),
        help="Also write a self-contained meshcat page of the best grasp (opens offline).",
    )(f)
    f = click.option(
        "--show", "show_viewer", is_flag=True, help="Serve a meshcat viewer of the best grasp (Ctrl-C to stop)."
    )(f)
    return f



# ---------------------------------------------------------------------- physics validation (p2popt/sim/)
def mass_option(f):
    """Add ``--mass`` [kg]."""
    return click.option(
        "--mass",
        default=0.1,
        show_default=True,
        type=click.FloatRange(0.0, min_open=True),
        help="Object mass in kg for the simulation (DexGraspBench's standard 0.1; its first version 0.03).",
    )(f)


def sim_options(f):
    """Add ``--validate`` and ``--mass``."""
    f = mass_option(f)
    f = click.option(
        "--validate",
        is_flag=True,
        help="Simulate every valid grasp in MuJoCo (table protocol with --table, else free) and keep only "
        "the ones that hold as valid.",
    )(f)
    return f



@contextlib.contextmanager
def solved_view(result, hand, obj, show_viewer: bool, html_path: str | None):
    """Around the report of a solve: draw the best grasp, then write ``--html`` / serve ``--show``."""
    viewer = None
    if (show_viewer or html_path) and result.grasps:
        from p2popt.viz import show_result

        check_html_path(html_path)
        viewer = show_result(result, 0, hand=hand, obj=obj)
    elif show_viewer or html_path:
        Console(stderr=True, highlight=False).print("[yellow]warning:[/] no grasp to show")
    try:
        yield
    finally:
        if viewer is not None:
            with viewer:
                publish(viewer, html_path, show_viewer, False, None)


def check_html_path(html_path: str | None) -> None:
    """Refuse an ``--html`` path whose folder does not exist."""
    if html_path and not Path(html_path).resolve().parent.is_dir():
        raise BadInputError(f"cannot write '{html_path}': folder '{Path(html_path).parent}' does not exist")


def publish(viewer, html_path: str | None, serve: bool, open_browser: bool, seconds: float | None) -> None:
    """Write the viewer's page and/or serve it until Ctrl-C (or ``seconds``)."""
    if html_path:
        click.echo(f"wrote {viewer.save_html(html_path)}")
    if not serve:
        return
    try:  # Ctrl-C is how a user stops the viewer: exit 0
        click.echo(f"meshcat viewer: {viewer.url}")
        click.echo("press Ctrl-C to stop" if seconds is None else f"serving for {seconds:g} s", err=True)
        if open_browser:
            import webbrowser

            webbrowser.open(viewer.url, new=2)
        viewer.serve(seconds)
    except KeyboardInterrupt:
        pass


#: ``--solver``: the NLP solver of the rounds (the same NLP and validity check either way).
solver_option = click.option(
    "--solver", default=None, type=click.Choice(["ipopt", "sqp"]),
    help="NLP solver: IPOPT (reference) or the dense SQP (DAQP subproblems); default: the problem's "
    "(sqp).",
)


#: ``--workers``: processes a solve's starts and trajectories run on (the same result with any number).
workers_option = click.option(
    "--workers", default=None, type=click.IntRange(1, 4096),
    help="Processes solving the starts and the approach trajectories (forked; 1: this process only). "
    "Default: 2 when half a core was free besides this process's while it started (else, without that "
    "figure, when the 1-minute load average is at most CPUs - 1.5), else 1. "
    "The result is the same with any number.",
)


#: ``/proc/stat``: the cores' time, in clock ticks since boot (Linux).
PROC_STAT = "/proc/stat"

#: Shortest span of :func:`idle_cores` [s] that decides the default workers (shorter: the load average).
IDLE_SPAN_MIN = 0.1


def cpu_sample(path: str = PROC_STAT) -> tuple[float, float, float] | None:
    """``(available, total, wall)`` now: the seconds every core spent idle, waiting for I/O or running niced
    processes (time a process at normal priority could have had: a niced process yields to it), the
    seconds of every core in all, from the first line of ``/proc/stat`` (clock ticks), and
    ``time.monotonic()``; ``None`` where it cannot be read (not Linux).
    """
    import time

    try:
        with open(path, "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 6 or fields[0] != b"cpu":
        return None
    ticks = [int(x) for x in fields[1:]]
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    # user nice system idle iowait irq softirq steal (guest time is counted in user already)
    available = ticks[1] + ticks[3] + ticks[4]
    return available / hz, sum(ticks[:8]) / hz, time.monotonic()


def idle_cores(since: tuple[float, float, float] | None, path: str = PROC_STAT) -> float | None:
    """Cores available on average since the :func:`cpu_sample` ``since``: ``cores x`` the share of the
    cores' time idle, waiting or niced over the span (this process's own use counts busy); ``None`` without
    a sample, or over less than :data:`IDLE_SPAN_MIN` seconds (too few clock ticks to tell).
    """
    now = cpu_sample(path)
    if since is None or now is None or now[2] - since[2] < IDLE_SPAN_MIN or now[1] <= since[1]:
        return None
    cores = os.cpu_count() or 1
    return cores * (now[0] - since[0]) / (now[1] - since[1])


def default_workers(cpus: int | None = None, load: float | None = None, idle: float | None = None) -> int:
    """``--workers`` when not given: ``min(2, CPUs)`` when at least half a core is free besides the one this
    process runs on, else 1. ``idle`` (:func:`idle_cores` over the command's start-up, as the command line
    measures it) decides when given: cores free while this process imported and loaded; else the 1-minute
    load average leaves that room (``load <= CPUs - 1.5``), which counts recent runs of the command itself
    (back to back, they alone keep it near 1 on an otherwise idle machine). Forked workers only pay off on
    free cores: measured on this 2-core machine at load 2.8-12, they added their start-up and copy-on-write
    CPU (~0.4-0.5 s for the quickstart) and gained no wall time (docs/throughput.md, "Startup").
    """
    cpus = (os.cpu_count() or 1) if cpus is None else cpus
    if cpus <= 1:
        return 1
    if idle is not None:
        return min(2, cpus) if idle >= 0.5 else 1
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (OSError, AttributeError):  # no load average on this platform: use the cores
            load = 0.0
    return min(2, cpus) if load <= cpus - 1.5 else 1


def solve_options(mu_check: str, rounds: int, starts: int = 16):
    """Options shared by the ``solve`` commands (starts, seed, output, friction, contacts, rounds, Hessian);
    ``rounds`` and ``starts`` are the problem's defaults (its settings and its registry entry).
    """

    def wrap(f):
        for opt in reversed(
            [
                click.option(
                    "--starts", default=starts, show_default=True, type=click.IntRange(1, 100000),
                    help="Optimisation starts.",
                ),
                click.option("--seed", default=0, show_default=True, type=int, help="Seed of the start sampler."),
                click.option(
                    "--out", default="result.json", show_default=True, type=click.Path(dir_okay=False),
                    help="JSON result.",
                ),
                click.option(
                    "--mu", default=0.5, show_default=True, type=float,
                    help=f"Friction coefficient of the {mu_check} check.",
                ),
                click.option(
                    "--contacts", default=1, show_default=True, type=click.IntRange(1, 64),
                    help="Contacts per finger (n).",
                ),
                click.option(
                    "--rounds", default=rounds, show_default=True, type=click.IntRange(1, 50),
                    help="Collision-refresh rounds.",
                ),
                click.option(
                    "--hessian", default="exact", show_default=True, type=click.Choice(["exact", "limited-memory"]),
                    help="IPOPT Hessian.",
                ),
                solver_option,
                workers_option,
            ]
        ):
            f = opt(f)
        return f

    return wrap
