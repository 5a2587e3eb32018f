"""Command-line interface: ``p2popt solve precise --object nut.obj`` and friends.

One module per command group; each registers its commands on :data:`p2popt.cli.base.cli` when it is
imported, which the group does when a command is asked for (:data:`p2popt.cli.base.COMMAND_MODULES`).
Exit codes: 0 success, 1 no solution (the reason is printed), 2 bad input.
"""

from p2popt.cli.base import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_NO_SOLUTION, EXIT_OK, cli, main, run

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERNAL", "EXIT_NO_SOLUTION", "EXIT_OK", "cli", "main", "run"]
