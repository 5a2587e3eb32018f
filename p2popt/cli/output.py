"""How a command reports: progress and logs on stderr, its result on stdout, ``--json`` documents.

A command takes ``--quiet``/``--verbose`` (and ``--json`` where it has a summary) through
:func:`report_options`, which passes it a :class:`CommandReport` as ``rep``::

    @cli.command("thing")
    @report_options(json=True)
    def thing_cmd(..., rep):
        with rep.task("thing", total=n, unit="items") as t:   # progress on stderr
            out = library_call(..., progress=lambda i, r: t.advance(ok=int(r.ok)))
        rep.out(table)                                        # the human result (stdout)
        rep.wrote(path, "3 items")                            # "wrote PATH (3 items)"
        rep.next(f"p2popt show {path}")                       # "next: p2popt show PATH"
        rep.emit("thing", {...})                              # the --json document

Human output goes to stdout, or to stderr with ``--json`` (stdout then carries exactly one JSON
document, written when the command ends; anything else printed meanwhile, even by C libraries, is
sent to stderr). ``--quiet`` silences everything but errors (and the JSON document). A command
that fails before emitting its document emits a ``p2popt.cli.error/1`` document instead. Every
document's format is ``p2popt.cli.<kind>/<version>``, described by the JSON Schema
``p2popt/cli/schemas/<kind>.schema.json`` (see ``docs/cli.md``).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import sys
import time
from collections.abc import Callable
from importlib import resources
from typing import Any

import click

from p2popt.progress import Reporter, plain_console

__all__ = ["JSON_KINDS", "SCHEMA_VERSION", "CommandReport", "exit_code_of", "load_schema", "report_options"]

#: Version of every ``p2popt.cli.<kind>`` document format (bump on an incompatible change).
SCHEMA_VERSION = 1
#: Document kinds, each with its schema file.
JSON_KINDS = ("solve", "validate", "classify", "batch", "design", "error")


def load_schema(kind: str) -> dict:
    """The JSON Schema of the ``p2popt.cli.<kind>`` documents (shipped in ``p2popt/cli/schemas``)."""
    if kind not in JSON_KINDS:
        raise ValueError(f"no schema '{kind}'; the schemas are {', '.join(JSON_KINDS)}")
    text = resources.files("p2popt.cli").joinpath("schemas", f"{kind}.schema.json").read_text()
    return json.loads(text)


def exit_code_of(exc: BaseException) -> int:
    """The exit code :func:`p2popt.cli.base.main` returns for an exception."""
    from p2popt.cli.exit_codes import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_NO_SOLUTION
    from p2popt.errors import NoSolutionError, P2POptError

    if isinstance(exc, (NoSolutionError, KeyboardInterrupt, click.Abort)):
        return EXIT_NO_SOLUTION
    if isinstance(exc, (P2POptError, click.ClickException)):
        return EXIT_BAD_INPUT
    return EXIT_INTERNAL


def _clean(value: Any) -> Any:
    """JSON-ready: numpy scalars/arrays to Python, non-finite floats to ``None``."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):
        return _clean(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def error_document(command: str, exit_code: int, message: str) -> dict:
    """The ``p2popt.cli.error/1`` document of a command that failed before its summary."""
    from p2popt import __version__

    return {
        "format": f"p2popt.cli.error/{SCHEMA_VERSION}",
        "command": command,
        "ok": False,
        "exit_code": exit_code,
        "error": message,
        "p2popt_version": __version__,
    }


class CommandReport(Reporter):
    """The :class:`~p2popt.progress.Reporter` of one command run, plus its stdout side.

    Args:
        command: the command path (``p2popt solve precise``).
        quiet: nothing but errors (and the JSON document).
        verbose: failure details.
        as_json: the command prints one JSON document on stdout.
    """

    def __init__(self, command: str, quiet: bool = False, verbose: bool = False, as_json: bool = False) -> None:
        super().__init__(quiet=quiet, verbose=verbose)
        self.command = command
        self.as_json = as_json
        self.t0 = time.perf_counter()
        self.document: dict | None = None
        self._stdout_console = None
        self._stdout = sys.stdout

    # ------------------------------------------------------------------ human output
    @property
    def stdout(self):
        """Console of the command's human result: stdout, or stderr with ``--json``."""
        if self.as_json:
            return self.console if not self.quiet else plain_console(sys.stderr)
        if self._stdout_console is None:
            from rich.console import Console

            out = self._stdout
            try:
                tty = out.isatty()
            except (AttributeError, ValueError):
                tty = False
            self._stdout_console = Console(file=out, highlight=False) if tty else plain_console(out)
        return self._stdout_console

    @property
    def log_console(self):
        """An object with ``print(message, **kwargs)`` that logs through :meth:`log` (for helpers that
        take a console).
        """
        rep = self

        class _Log:
            def print(self, message="", *args, **kwargs) -> None:  # noqa: D102
                rep.log(str(message))

        return _Log()

    @property
    def summary_console(self):
        """The failure table belongs to the command's result: :attr:`stdout`."""
        return self.stdout

    def out(self, renderable: Any) -> None:
        """Print the command's result (a table or a line); nothing when quiet."""
        if not self.quiet:
            self.stdout.print(renderable, soft_wrap=isinstance(renderable, str), highlight=False)

    def echo(self, text: str) -> None:
        """Print a result line as is (no markup); nothing when quiet."""
        if not self.quiet:
            from rich.markup import escape

            self.stdout.print(escape(text), soft_wrap=True, highlight=False)

    def wrote(self, path: Any, what: str = "") -> None:
        """Say that the command wrote ``path`` (``what`` it holds, e.g. ``16 grasps, 14 valid``)."""
        self.echo(f"wrote {path}" + (f" ({what})" if what else ""))

    def next(self, *commands: str) -> None:
        """Say the natural next command(s)."""
        if commands:
            self.echo("next: " + "  |  ".join(commands))

    @property
    def elapsed(self) -> float:
        """Seconds since the command started."""
        return time.perf_counter() - self.t0

    def job_progress(self, task, word: str = "held", errors: bool = True) -> Callable[[Any], None]:
        """A :func:`p2popt.batch.run_batch` progress callback for a dataset command: advances ``task`` by
        each finished job (counting its status and its good grasps as the tally ``word``, e.g. ``held`` or
        ``valid``; a job an earlier run finished leaves the total, so rate and ETA are this run's) and logs
        every job with ``--verbose``, a failed one always when ``errors`` (else only with ``--verbose``:
        for a command that lists its failures at the end).
        """

        def report(o) -> None:
            if o.status == "skipped":
                task.update(total=task.total - 1)
                task.advance(0, skipped=1)
            else:
                task.advance(1, **{o.status: 1, word: o.valid})
            if self.verbose or (errors and o.status == "error"):
                msg = f": {o.message}" if o.status == "error" else ""
                self.log(f"  {o.job.key}: {o.status}, {o.valid} {word} ({o.seconds:.1f} s){msg}")

        return report

    # ------------------------------------------------------------------ JSON
    def emit(self, kind: str, payload: dict, exit_code: int = 0, error: str | None = None) -> None:
        """Set the command's ``--json`` document (written on stdout when the command ends).

        ``payload`` gets the common fields: ``format`` (``p2popt.cli.<kind>/1``), ``command``,
        ``ok`` (exit code 0), ``exit_code``, ``error`` and ``p2popt_version``.
        """
        from p2popt import __version__

        if kind not in JSON_KINDS:
            raise ValueError(f"unknown document kind {kind!r}")
        doc = {
            "format": f"p2popt.cli.{kind}/{SCHEMA_VERSION}",
            "command": self.command,
            "ok": exit_code == 0,
            "exit_code": int(exit_code),
            "error": error,
            "p2popt_version": __version__,
        }
        doc.update(_clean(payload))
        self.document = doc

    @contextlib.contextmanager
    def session(self):
        """Around a command: with ``--json``, stdout (Python's and file descriptor 1) goes to stderr
        until the end, then the one document is written on the real stdout.
        """
        if not self.as_json:
            yield self
            return
        saved_fd = None
        py_stdout = sys.stdout
        try:
            py_stdout.flush()
            if py_stdout.fileno() == 1:
                saved_fd = os.dup(1)
                os.dup2(2, 1)
        except (AttributeError, OSError, ValueError):
            saved_fd = None
        sys.stdout = sys.stderr
        try:
            yield self
        except BaseException as exc:
            if self.document is None:
                msg = exc.format_message() if isinstance(exc, click.ClickException) else str(exc) or type(exc).__name__
                self.document = error_document(self.command, exit_code_of(exc), msg)
            raise
        finally:
            sys.stdout.flush()
            sys.stdout = py_stdout
            if saved_fd is not None:
                os.dup2(saved_fd, 1)
                os.close(saved_fd)
            if self.document is not None:
                py_stdout.write(json.dumps(self.document, allow_nan=False) + "\n")
                py_stdout.flush()
                state = _root_state()
                if state is not None:
                    state["json_written"] = True


def _root_state() -> dict | None:
    ctx = click.get_current_context(silent=True)
    obj = ctx.find_root().obj if ctx is not None else None
    return obj if isinstance(obj, dict) else None


def report_options(json: bool = False, verbose: bool = True, pass_rep: bool = True):
    """Add ``--quiet`` (and ``--verbose``, and ``--json`` when ``json``) to a command and pass it a
    :class:`CommandReport` as the keyword argument ``rep``.

    With ``pass_rep=False`` the command gets the flags themselves (``quiet``, ``verbose``, ``as_json``)
    instead, e.g. to hand them on to another command with ``ctx.invoke``.
    """

    def wrap(f):
        @functools.wraps(f)
        def command(*args, quiet: bool = False, verbose: bool = False, as_json: bool = False, **kwargs):
            if not pass_rep:
                return f(*args, quiet=quiet, verbose=verbose, as_json=as_json, **kwargs)
            ctx = click.get_current_context()
            rep = CommandReport(ctx.command_path, quiet=quiet, verbose=verbose, as_json=as_json)
            state = _root_state()
            if state is not None:
                state["json"] = as_json
            with rep.session():
                return f(*args, rep=rep, **kwargs)

        if json:
            command = click.option(
                "--json", "as_json", is_flag=True,
                help="Print one JSON summary on stdout (schema: docs/cli.md); human output goes to stderr.",
            )(command)
        if verbose:
            command = click.option(
                "--verbose", "-v", is_flag=True, help="Also list every failure's full reason."
            )(command)
        command = click.option(
            "--quiet", "-q", is_flag=True, help="Print nothing but errors (no progress, no summary)."
        )(command)
        return command

    return wrap
