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
                         "p2popt.viz", "p2popt.design", "p2popt.control", "p2popt.batch")

CHILD = r"""
import json, sys
from p2popt.cli import main
code = main(["solve", "precise", "--object", sys.argv[1], "--starts", "2", "--out", sys.argv[2], "--quiet"])
print(json.dumps({"exit": code, "modules": sorted(sys.modules)}))
"""


@pytest.mark.slow
def test_solve_precise_does_not_import_the_optional_stacks(tmp_path):
    """`p2popt solve precise` (synthesis, squeeze, approach trajectories, the result written) in a fresh
    process leaves mujoco, meshcat, numba, dask, torch and p2popt's simulator/learning/viewer/design/control/
    batch modules unimported."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    out = tmp_path / "result.json"
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(ROOT / "examples" / "objects" / "nut.obj"), str(out)],
        env=env, capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["exit"] in (0, 1) and out.is_file()
    loaded = set(report["modules"])
    assert "p2popt.problems.trajectories" in loaded  # the command did run its trajectories step
    heavy = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in NOT_ON_THE_SOLVE_PATH))
    assert not heavy, f"the solve path imported {heavy}"
