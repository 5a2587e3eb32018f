"""The command line's helper compiling p2popt's modules on the other core: the same code objects, taken only
for the same source, nothing else changed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from p2popt.cli import precompile

ROOT = Path(__file__).resolve().parents[1]

# a fresh process writing no bytecode: the helper compiles p2popt.problems.lines and what it imports, this
# process imports it, then reads everything the helper sent and compiles each source itself to compare
CHILD = r"""
import json, marshal, os, sys
from importlib.util import cache_from_source
import p2popt.cli.precompile as P
hooks = list(sys.path_hooks)
pre = P.Precompiler("p2popt.problems.lines")
pre.install()
import p2popt.problems.lines as L
used = pre.used
while pre._read(block=True):
    pass
same = [marshal.loads(c) == compile(open(p, "rb").read(), p, "exec", dont_inherit=True)
        for p, (h, c) in pre.codes.items()]
report = {
    "used": used, "compiled": sorted(pre.codes), "same": same, "loader": type(L.__loader__).__name__,
    "cached": os.path.exists(cache_from_source(L.__file__)), "guess": L.damped_pinv.__name__,
    "other_source": pre.code(b"x = 1\n", L.__file__) is None,
}
pre.stop()
report["hooks_restored"] = sys.path_hooks == hooks
print(json.dumps(report))
"""


def test_the_helpers_code_is_the_compiled_code_and_the_import_takes_it_for_the_same_source(tmp_path):
    """Precompiler: every code object the helper sent equals compile() of the same source here; the import
    of a module the helper compiled takes its code (unless the module has a bytecode cache, which the import
    reads instead); another source at the same path is compiled, not taken; stop() removes the path hook."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, cwd=tmp_path,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["same"] and all(report["same"])
    assert report["guess"] == "damped_pinv" and report["other_source"] and report["hooks_restored"]
    if report["cached"]:  # a tree with bytecode caches: the helper leaves those modules to them
        assert report["used"] == 0
    else:
        assert str(ROOT / "p2popt" / "problems" / "lines.py") in report["compiled"]
        assert report["used"] >= 1 and report["loader"].startswith("PrecompiledLoader")


def test_module_order_puts_what_the_command_imports_first_before_what_its_functions_import():
    """module_order: each module after its packages, once; the solve command's module-level imports (its
    options, the problem registry) before the modules its functions import (the precise problem), and
    registry entries followed (the precise problem is named only as "p2popt.problems.precise:...")."""
    order = [str(p.relative_to(ROOT / "p2popt")) for p in precompile.module_order("p2popt.cli.solve")]
    assert len(order) == len(set(order))
    assert order[:3] == ["__init__.py", "cli/__init__.py", "cli/base.py"]
    assert order.index("cli/solve.py") < order.index("cli/options.py") < order.index("hands/__init__.py")
    assert order.index("problems/__init__.py") < order.index("problems/precise.py")
    assert order.index("problems/settings.py") < order.index("problems/precise.py")
    assert "problems/trajectories.py" in order and "forces.py" in order


def test_no_helper_where_bytecode_is_written(monkeypatch):
    """start(): bytecode written (the imports read their caches) means no helper."""
    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    assert precompile.start("p2popt.cli.solve") is None
