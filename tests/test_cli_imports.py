"""The quickstart command imports only what it uses: the heavy optional stacks stay out of its process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Imported by other commands only (viewer, simulator, learning, dataset workers); each costs a
#: noticeable share of the quickstart's ~2 CPU seconds of imports if it slips onto its path.
NOT_ON_THE_SOLVE_PATH = ("mujoco", "meshcat", "numba", "dask", "distributed", "torch", "p2popt.sim", "p2popt.learn",
                         "p2popt.viz", "p2popt.design", "p2popt.control", "p2popt.batch", "p2popt.cli.batch",
                         "p2popt.cli.design", "p2popt.cli.learn", "p2popt.cli.teleop", "p2popt.cli.view")

HELP_CHILD = r"""
import json, sys
from p2popt.cli import main
code = main(["solve", "precise", "--help"])
print(json.dumps({"exit": code, "modules": sorted(sys.modules)}))
"""

CHILD = r"""
import json, sys
from p2popt.cli import main
code = main(["solve", "precise", "--object", sys.argv[1], "--starts", "2", "--out", sys.argv[2], "--quiet"])
print(json.dumps({"exit": code, "modules": sorted(sys.modules)}))
"""


def _child(code: str, *args: str, cwd: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    proc = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, cwd=cwd,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_command_module_is_named_and_only_the_asked_one_is_imported(tmp_path):
    """COMMAND_MODULES names the module of every top-level command (each module imported), and asking
    for `solve` imports p2popt.cli.solve and what it uses, not the other command modules."""
    import importlib
    import pkgutil

    import p2popt.cli
    from p2popt.cli.base import COMMAND_MODULES, cli

    for info in pkgutil.iter_modules(p2popt.cli.__path__):
        if info.name != "__main__":
            importlib.import_module(f"p2popt.cli.{info.name}")
    registered = {name: cmd.callback.__module__.rsplit(".", 1)[1] for name, cmd in cli.commands.items()}
    assert registered == COMMAND_MODULES
    report = _child(HELP_CHILD, cwd=tmp_path)
    assert report["exit"] == 0
    loaded = set(report["modules"])
    assert "p2popt.cli.solve" in loaded
    assert not loaded & {f"p2popt.cli.{m}" for m in ("batch", "design", "export", "hand", "info", "learn", "teleop",
                                                       "view")}


@pytest.mark.slow
def test_solve_precise_does_not_import_the_optional_stacks(tmp_path):
    """`p2popt solve precise` (synthesis, squeeze, approach trajectories, the result written) in a fresh
    process leaves mujoco, meshcat, numba, dask, torch and p2popt's simulator/learning/viewer/design/control/
    batch modules unimported."""
    out = tmp_path / "result.json"
    report = _child(CHILD, str(ROOT / "examples" / "objects" / "nut.obj"), str(out), cwd=tmp_path)
    assert report["exit"] in (0, 1) and out.is_file()
    loaded = set(report["modules"])
    assert "p2popt.problems.trajectories" in loaded  # the command did run its trajectories step
    heavy = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in NOT_ON_THE_SOLVE_PATH))
    assert not heavy, f"the solve path imported {heavy}"
