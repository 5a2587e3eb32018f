"""The ``p2popt`` command group, its entry point and the exit-code convention.

Exit codes: 0 success, 1 no solution (the reason is printed), 2 bad input. Errors are one line on
stderr, never a traceback (set ``P2POPT_DEBUG=1`` to see one for an internal error).
"""

from __future__ import annotations

import os

import click
from rich.console import Console

from p2popt.cli.exit_codes import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_NO_SOLUTION, EXIT_OK  # noqa: F401
from p2popt.errors import BadInputError, NoSolutionError, P2POptError


def console() -> Console:
    """A rich console on stdout."""
    return Console(highlight=False)


def error(msg: str) -> None:
    """Print a one-line error on stderr."""
    Console(stderr=True, highlight=False).print(f"[bold red]error:[/] {msg}", soft_wrap=True)


#: The module of ``p2popt.cli`` that registers each top-level command: a command's module is imported
#: when the command is asked for (``p2popt solve ...`` imports only ``p2popt.cli.solve`` and what it
#: uses), every module when the commands are listed (``p2popt --help``).
COMMAND_MODULES = {
    "batch": "batch", "classify": "info", "design": "design", "export": "export", "hand": "hand",
    "hands": "info", "learn": "learn", "objects": "info", "show": "view", "solve": "solve",
    "teleop": "teleop", "validate": "sim",
}  # fmt: skip


#: The environment variable giving OpenBLAS' thread count when its library loads (NumPy's and SciPy's
#: builds read it): :func:`main` sets it to 1 before the command line's process imports NumPy.
BLAS_THREADS_VARIABLE = "OPENBLAS_NUM_THREADS"


class _LazyGroup(click.Group):
    """The top-level group: imports a command's module (:data:`COMMAND_MODULES`) on first use."""

    def _load(self, name: str) -> None:
        module = COMMAND_MODULES.get(name)
        if module is not None and name not in self.commands:
            import importlib

            importlib.import_module(f"p2popt.cli.{module}")

    def list_commands(self, ctx: click.Context) -> list[str]:
        for name in COMMAND_MODULES:
            self._load(name)
        return super().list_commands(ctx)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        self._load(cmd_name)
        return super().get_command(ctx, cmd_name)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="p2popt")
def cli() -> None:
    """p2popt: precision and power grasps, pre-grasp motion, fingertip design and pinch control."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``p2popt`` console script; returns the exit code.

    With ``--json`` a command that stops on bad usage (before it runs) still prints one JSON
    document, a ``p2popt.cli.error/1`` one (see :mod:`p2popt.cli.output`).

    With ``argv=None`` (the process's own command line: the console script, ``python -m p2popt.cli``)
    the process then ends through :func:`end_process` instead of returning; with a list of arguments
    (a caller in the same process) the exit code is returned.
    """
    import sys
    import warnings

    # OpenBLAS starts its threads when its library is loaded (NumPy's and SciPy's each load one), and a
    # thread started spins a while: with the variable set before NumPy's import, neither starts any
    # (the imports' CPU 1.09 -> 0.95 s, the batch's parent). Set only for a process that has not
    # imported NumPy (its own command line) and where it is not set already; removed after the command.
    blas_variable = "numpy" not in sys.modules and BLAS_THREADS_VARIABLE not in os.environ
    if blas_variable:
        os.environ[BLAS_THREADS_VARIABLE] = "1"
    args = list(sys.argv[1:] if argv is None else argv)
    from p2popt.cli.options import cpu_sample

    sample = cpu_sample()  # the cores' idle time from here on decides the default workers
    precompiler = None
    try:
        if args and args[0] in COMMAND_MODULES:  # the command's p2popt modules compiled on the other core
            from p2popt.cli.precompile import start

            precompiler = start(f"p2popt.cli.{COMMAND_MODULES[args[0]]}")
        import numpy  # noqa: F401  (loads OpenBLAS, so that the limit below reaches it)
        from threadpoolctl import threadpool_limits

        from p2popt.cli.deferred import defer, skip_scipy_doc_notes

        defer()  # modules the libraries import and no command uses: imported only if something asks
        skip_scipy_doc_notes()  # SciPy's docstring notes, rendered at its import, which no command reads
        # one BLAS thread while the command runs (restored after it, for callers of main() in-process): the
        # commands work on small dense matrices (QPs of a few hundred rows), where OpenBLAS' threads only
        # spin on shared cores (measured: the quickstart 5.9, 5.2 -> 4.4, 4.4 CPU s at load ~12, the same
        # result file); batch and design workers already run one thread each. threadpoolctl limits the
        # libraries loaded when it is entered: NumPy is imported first (the commands import it lazily;
        # SciPy's OpenBLAS, loaded later, reads the variable above).
        # Warnings print as one line each.
        with threadpool_limits(limits=1, user_api="blas"), warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            code = _run(args, sample)
    finally:
        if precompiler is not None:
            precompiler.stop()
        if blas_variable:
            os.environ.pop(BLAS_THREADS_VARIABLE, None)
    if argv is None:
        end_process(code)
    return code


def end_process(code: int) -> None:
    """End this process now with exit code ``code``, as the interpreter's own exit would, without its
    teardown: waits for nothing else to run (returns, doing nothing, while a non-daemon thread is still
    alive, or under a profiler or tracer, whose report is written after the program's end), runs the
    ``atexit`` handlers (multiprocessing's, logging's...), flushes standard output and error, then
    ``os._exit(code)``. The teardown skipped destroys every module's objects one by one: ~0.2 CPU s at
    the end of the quickstart (Pinocchio models, CasADi functions, FCL worlds), for files already
    written and closed.
    """
    import atexit
    import sys
    import threading

    main_thread = threading.main_thread()
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not main_thread):
        return
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)
    if run_exitfuncs is None:  # not CPython: the ordinary exit
        return
    run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can be written to it
            pass
    os._exit(code)


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """Print a warning as ``warning: <message>`` on one line of standard error."""
    from rich.markup import escape

    text = escape(" ".join(str(message).split()))
    Console(stderr=True, highlight=False, soft_wrap=True).print(f"[yellow]warning:[/yellow] {text}")


def _run(args: list[str], sample: tuple[float, float, float] | None = None) -> int:
    """Run the command line ``args``; every failure becomes a one-line error and an exit code. ``sample``:
    the cores' time when the process started (:func:`p2popt.cli.options.cpu_sample`; default: now).
    """
    from p2popt.cli.options import cpu_sample

    # per run: did the command take --json, was its document written; the cores' time at the start (the
    # default workers: p2popt.cli.solve.resolved_workers)
    state: dict = {"cpu_sample": cpu_sample() if sample is None else sample}
    try:
        cli.main(args=args, prog_name="p2popt", standalone_mode=False, obj=state)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.Abort:
        error("aborted")
        return EXIT_NO_SOLUTION
    except click.ClickException as exc:
        error(exc.format_message())
        if "--json" in args and not state.get("json_written"):
            import json

            from p2popt.cli.output import error_document

            click.echo(json.dumps(error_document("p2popt " + " ".join(a for a in args[:2] if not a.startswith("-")),
                                                 EXIT_BAD_INPUT, exc.format_message())))
        return EXIT_BAD_INPUT
    except NoSolutionError as exc:
        error(f"no solution: {exc}")
        return EXIT_NO_SOLUTION
    except (BadInputError, P2POptError) as exc:
        error(str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        error("interrupted")
        return EXIT_NO_SOLUTION
    except Exception as exc:  # noqa: BLE001 - the CLI never shows a raw traceback
        if os.environ.get("P2POPT_DEBUG"):
            raise
        error(f"internal error: {type(exc).__name__}: {exc} (set P2POPT_DEBUG=1 for a traceback)")
        return EXIT_INTERNAL
    return EXIT_OK


def run() -> None:  # pragma: no cover - console script shim
    """Console-script shim."""
    import sys

    sys.exit(main())
