"""Command-line interface: ``p2popt solve precise --object nut.obj`` and friends.

Exit codes: 0 success, 1 no solution (the reason is printed), 2 bad input. Errors are one line on
stderr, never a traceback (set ``P2POPT_DEBUG=1`` to see one for an internal error).
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from p2popt.errors import BadInputError, NoSolutionError, P2POptError

EXIT_OK, EXIT_NO_SOLUTION, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


def _console() -> Console:
    return Console(highlight=False)


def _err(msg: str) -> None:
    Console(stderr=True, highlight=False).print(f"[bold red]error:[/] {msg}", soft_wrap=True)


# ---------------------------------------------------------------------- shared options
def _hand_options(f):
    f = click.option(
        "--hand-config",
        default=None,
        type=click.Path(dir_okay=False),
        help="YAML hand configuration (required with a URDF path).",
    )(f)
    f = click.option(
        "--hand",
        default="xhand",
        show_default=True,
        help="Built-in hand (xhand, inspire, allegro) or a path to a URDF.",
    )(f)
    return f


def _object_options(f):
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


def _load(hand: str, hand_config: str | None, object_: str, scale: float | None, table: bool, design=None):
    from p2popt.hands import load_hand
    from p2popt.objects import load_object

    h = load_hand(hand, hand_config)
    if design is not None:
        from p2popt.design import hand_with_design  # issue 5

        h = hand_with_design(h, design)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = load_object(object_, scale=scale, table=table)
    for w in caught:
        Console(stderr=True, highlight=False).print(f"[yellow]warning:[/] {w.message}")
    return h, obj


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="p2popt")
def cli() -> None:
    """p2popt: precision and power grasps, pre-grasp motion, fingertip design and pinch control."""


@cli.group()
def solve() -> None:
    """Synthesise grasps."""


@solve.command("precise")
@_object_options
@_hand_options
@click.option(
    "--starts", default=16, show_default=True, type=click.IntRange(1, 100000), help="Optimisation starts."
)
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the start sampler.")
@click.option(
    "--out", default="result.json", show_default=True, type=click.Path(dir_okay=False), help="JSON result."
)
@click.option(
    "--mu", default=0.5, show_default=True, type=float, help="Friction coefficient of the antipodal check."
)
@click.option(
    "--contacts", default=1, show_default=True, type=click.IntRange(1, 64), help="Contacts per finger (n)."
)
@click.option(
    "--rounds", default=4, show_default=True, type=click.IntRange(1, 50), help="Collision-refresh rounds."
)
@click.option(
    "--hessian",
    default="exact",
    show_default=True,
    type=click.Choice(["exact", "limited-memory"]),
    help="IPOPT Hessian.",
)
@click.option("--quiet", is_flag=True, help="Only print the summary table.")
def solve_precise_cmd(
    object_, table, scale, hand, hand_config, starts, seed, out, mu, contacts, rounds, hessian, quiet
):
    """Thumb-index precision grasps minimising E_precise = ||G c||."""
    from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings

    h, obj = _load(hand, hand_config, object_, scale, table)
    settings = PreciseSettings(contacts_per_finger=contacts, mu=mu, rounds=rounds, hessian=hessian)
    problem = PreciseGraspProblem(h, obj, settings)
    result = problem.solve(starts=starts, seed=seed)
    _report(result, out, quiet)


def _report(result, out: str | None, quiet: bool) -> None:
    import numpy as np

    con = _console()
    times = np.array([g.solve_time for g in result.grasps])
    best = result.best
    table = Table(title=f"{result.problem} grasps: {result.hand} on {result.object['name']}")
    for col in (
        "starts",
        "valid",
        "best E_precise",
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
    con.print(table)
    if out:
        path = result.save(out)
        con.print(f"wrote {path}")
    if not result.success:
        raise NoSolutionError(result.reason or "no valid grasp")


@cli.command("hands")
def hands_cmd() -> None:
    """List the built-in hands."""
    from p2popt.hands import builtin_hand_names

    for n in builtin_hand_names():
        click.echo(n)


@cli.command("objects")
def objects_cmd() -> None:
    """List the built-in objects."""
    from p2popt.objects import builtin_names

    for n in builtin_names():
        click.echo(n)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``p2popt`` console script; returns the exit code."""
    try:
        cli.main(args=argv, prog_name="p2popt", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.Abort:
        _err("aborted")
        return EXIT_NO_SOLUTION
    except click.ClickException as exc:
        _err(exc.format_message())
        return EXIT_BAD_INPUT
    except NoSolutionError as exc:
        _err(f"no solution: {exc}")
        return EXIT_NO_SOLUTION
    except (BadInputError, P2POptError) as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _err("interrupted")
        return EXIT_NO_SOLUTION
    except Exception as exc:  # noqa: BLE001 - the CLI never shows a raw traceback
        if os.environ.get("P2POPT_DEBUG"):
            raise
        _err(f"internal error: {type(exc).__name__}: {exc} (set P2POPT_DEBUG=1 for a traceback)")
        return EXIT_INTERNAL
    return EXIT_OK


def run() -> None:  # pragma: no cover - console script shim
    """Console-script shim."""
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


__all__ = ["cli", "main", "Path"]
