"""The quickstart command imports only what it uses: the heavy optional stacks stay out of its process."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from p2popt.cli.deferred import SCIPY_DOC_VERSIONS

ROOT = Path(__file__).resolve().parents[1]

#: Imported by other commands only (viewer, simulator, learning, dataset workers); each costs a
#: noticeable share of the quickstart's ~2 CPU seconds of imports if it slips onto its path.
NOT_ON_THE_SOLVE_PATH = ("mujoco", "meshcat", "numba", "dask", "distributed", "torch", "p2popt.sim", "p2popt.learn",
                         "p2popt.viz", "p2popt.design", "p2popt.control", "p2popt.batch", "p2popt.cli.batch",
                         "p2popt.cli.design", "p2popt.cli.learn", "p2popt.cli.teleop", "p2popt.cli.view")

#: Imported by trimesh / SciPy at their import, used by no command: the command line defers them
#: (p2popt.cli.deferred), so they must stay unimported for real.
DEFERRED_ON_THE_SOLVE_PATH = ("numpy.f2py", "numpy.testing", "scipy.ndimage", "charset_normalizer",
                              "scipy.spatial.transform", "scipy.linalg._decomp_interpolative", "scipy.fft",
                              "PIL.Image", "PIL.ImageChops", "PIL.ImageDraw", "lxml.etree", "numpy.polynomial",
                              "networkx", "rtree", "scipy.optimize._optimize",
                              "scipy.optimize._linprog", "scipy.special")

# the command's BLAS threads are read when it runs (p2popt.cli.base._run, inside main's limit)
_RECORD = r"""
import json, sys
from threadpoolctl import threadpool_info
import p2popt.cli.base as base
seen = {}
_run = base._run
def _recorded(args, *rest):
    seen["blas_threads"] = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    return _run(args, *rest)
base._run = _recorded
def loaded():
    from p2popt.cli.deferred import DeferredModule
    return sorted(n for n, m in sys.modules.items() if m is not None and not isinstance(m, DeferredModule))
"""

HELP_CHILD = _RECORD + r"""
code = base.main(["solve", "precise", "--help"])
print(json.dumps({"exit": code, "modules": loaded(), **seen}))
"""

CHILD = _RECORD + r"""
code = base.main(["solve", "precise", "--object", sys.argv[1], "--starts", "2", "--out", sys.argv[2], "--quiet"])
print(json.dumps({"exit": code, "modules": loaded(), **seen}))
"""

DEFER_CHILD = r"""
import json, sys
import numpy as np
from p2popt.cli.deferred import DeferredModule, defer, is_loaded
out = {"deferred": defer(["numpy.f2py", "numpy.testing", "scipy.ndimage", "p2popt_no_such_module", "numpy"])}
import numpy.testing as nt
from scipy import ndimage
out["stand_ins"] = [isinstance(nt, DeferredModule), isinstance(ndimage, DeferredModule)]
out["loaded_before_use"] = [is_loaded("numpy.testing"), is_loaded("scipy.ndimage")]
import numpy.testing._private.utils as utils  # a submodule of a deferred package
out["package_after_submodule"] = is_loaded("numpy.testing")
nt.assert_allclose(1.0, 1.0)  # first use: the real module
out["loaded_after_use"] = is_loaded("numpy.testing")
out["same_objects"] = [nt.assert_allclose is utils.assert_allclose, sys.modules["numpy.testing"].assert_allclose
                       is utils.assert_allclose, np.testing is sys.modules["numpy.testing"],
                       not isinstance(sys.modules["numpy.testing"], DeferredModule)]
labels, n = ndimage.label(np.array([1, 0, 1, 1, 0, 1]))
out["label"] = [labels.tolist(), int(n)]
out["f2py_loaded"] = is_loaded("numpy.f2py")
print(json.dumps(out))
"""

# a submodule its parent package imports at its own import: deferred before the parent is imported
PARENT_DEFER_CHILD = r"""
import json, sys
from p2popt.cli.deferred import DeferredModule, defer, is_loaded
out = {"deferred": defer(["scipy.spatial.transform"]), "parent_imported": "scipy.spatial" in sys.modules}
import scipy.spatial
out["stand_in"] = isinstance(scipy.spatial.transform, DeferredModule)
out["loaded_before_use"] = is_loaded("scipy.spatial.transform")
out["hull_area"] = float(scipy.spatial.ConvexHull([[0, 0], [1, 0], [0, 1], [1, 1]]).volume)
out["still_deferred"] = not is_loaded("scipy.spatial.transform")
from scipy.spatial.transform import Rotation
import scipy.spatial.transform._rotation as rotation
out["real"] = [Rotation is rotation.Rotation, is_loaded("scipy.spatial.transform"),
               scipy.spatial.transform.Rotation is Rotation]
out["quat"] = Rotation.from_rotvec([0.0, 0.0, 1.0]).as_quat().round(6).tolist()
print(json.dumps(out))
"""

# names trimesh's base binds from deferred modules (networkx.Graph, rtree.index.Index) lent to its import;
# the batch's modules and both problems' plans leave every deferred module unimported; each is real from
# its first use (argv[1] "other": a trimesh version not checked, whose import imports them as usual)
LENT_CHILD = r"""
import json, sys
import numpy as np
from p2popt.cli import deferred
from p2popt.cli.deferred import DEFERRED, DeferredName, defer, is_loaded
if sys.argv[1] == "other":
    deferred.LENT_VERSIONS = {"trimesh": ("0.0.0",), "scipy": ("0.0.0",)}
defer()
finder_in = any(type(f).__name__ == "_LendingFinder" for f in sys.meta_path)
import trimesh
import p2popt.cli.batch
from p2popt.batch import plan
plan("precise", ["xhand"], ["m4-nut"], [0], starts=2, trajectories=False, solver="sqp", settings=())
plan("power", ["allegro"], ["cube-40mm"], [0], starts=2, trajectories=False, solver="sqp", settings=())
out = {"finder": [finder_in, any(type(f).__name__ == "_LendingFinder" for f in sys.meta_path)],
       "loaded": sorted(n for n in DEFERRED if is_loaded(n)),
       "placeholders": [isinstance(trimesh.base.Graph, DeferredName), isinstance(trimesh.base.Index, DeferredName)],
       "loader_restored": type(trimesh.base.__loader__).__name__}
box = trimesh.creation.box()
graph = box.vertex_adjacency_graph  # networkx
import networkx
out["graph"] = [type(graph) is networkx.Graph, graph.number_of_nodes(), graph.number_of_edges(),
                trimesh.base.Graph is networkx.Graph]
flipped = box.copy()
flipped.faces[0] = flipped.faces[0][::-1]
before = bool(flipped.is_winding_consistent)
trimesh.repair.fix_winding(flipped)  # networkx's breadth-first search over the face adjacency
out["winding"] = [before, bool(flipped.is_winding_consistent)]
out["contains"] = box.contains([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]).tolist()  # rtree's triangle tree
import rtree.index
out["index"] = [trimesh.base.Index is rtree.index.Index, isinstance(box.triangles_tree, rtree.index.Index),
                is_loaded("rtree.index")]
import rtree
out["rtree"] = [bool(rtree.__version__), is_loaded("rtree"), sys.modules["rtree"].index is sys.modules["rtree.index"]]
from PIL import Image
out["image"] = list(Image.fromarray(np.zeros((2, 3), dtype=np.uint8)).size)
import importlib.util
out["lxml"] = importlib.util.find_spec("lxml") is not None  # trimesh's optional XML reader
if out["lxml"]:
    from lxml import etree
    out["xml"] = etree.fromstring("<a><b/></a>")[0].tag
out["polynomial"] = np.polynomial.Polynomial([1.0, 2.0])(3.0)
import p2popt.grasp
sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
center, radius, error = trimesh.nsphere.fit_nsphere(sphere.vertices + 1.0)  # scipy.optimize.leastsq
import scipy.optimize
out["optimize"] = [bool(np.allclose(center, 1.0) and abs(radius - 0.5) < 1e-9), is_loaded("scipy.optimize"),
                   trimesh.nsphere.leastsq is scipy.optimize.leastsq, p2popt.grasp.nnls is scipy.optimize.nnls,
                   scipy.optimize.nnls(np.eye(2), np.array([1.0, -1.0]))[0].tolist()]
import scipy.spatial.distance
js = scipy.spatial.distance.jensenshannon([0.25, 0.75], [0.75, 0.25])  # scipy.special.rel_entr
import scipy.special
out["special"] = [round(float(js), 12), scipy.spatial.distance.rel_entr is scipy.special.rel_entr,
                  is_loaded("scipy.special")]
print(json.dumps(out))
"""


def _check_lent_report(report: dict) -> None:
    """What every run of LENT_CHILD shows: the real modules and objects from their first use."""
    assert report["finder"] == [True, False]  # the finder leaves sys.meta_path once it has lent
    assert report["loader_restored"] == "SourceFileLoader"
    assert report["graph"] == [True, 8, 18, True]
    assert report["winding"] == [False, True]
    assert report["contains"] == [True, False]
    assert report["index"] == [True, True, True] and report["rtree"] == [True, True, True]
    assert report["image"] == [3, 2] and report["polynomial"] == 7.0
    assert report.get("xml") == ("b" if report["lxml"] else None)  # lxml is optional (not a p2popt dependency)
    assert report["optimize"] == [True, True, True, True, [1.0, 0.0]]
    js = math.sqrt(0.25 * math.log(0.5) + 0.75 * math.log(1.5))  # both halves' Kullback-Leibler to the mean
    assert report["special"] == [round(js, 12), True, True]


def test_trimeshs_annotation_names_are_lent_and_the_deferred_modules_load_on_use(tmp_path):
    """trimesh 5.2.5's base binds networkx.Graph and rtree.index.Index as annotations only (its nsphere
    scipy.optimize.leastsq, SciPy's spatial distances scipy.special.rel_entr, both called in functions):
    with the command line's deferred modules their imports get placeholders
    (p2popt.cli.deferred.DeferredName), and the batch's modules and both problems' plans import none of
    networkx, rtree, Pillow's Image modules, lxml.etree, numpy.polynomial, scipy.optimize, scipy.special;
    the first use of each (a vertex graph, a winding repair, point containment, rtree's version, an image,
    an XML parse, a polynomial, a sphere fit, a Jensen-Shannon distance) imports the real module and gives
    the real objects, the lent names included; p2popt's nnls is scipy.optimize's, from its own module."""
    import scipy
    import trimesh

    from p2popt.cli.deferred import LENT_VERSIONS

    if trimesh.__version__ not in LENT_VERSIONS["trimesh"] or scipy.__version__ not in LENT_VERSIONS["scipy"]:
        pytest.skip(f"trimesh {trimesh.__version__}, SciPy {scipy.__version__}: their imports import what they bind")
    report = _child(LENT_CHILD, "checked", cwd=tmp_path)
    _check_lent_report(report)
    assert report["loaded"] == [] and report["placeholders"] == [True, True]


@pytest.mark.slow
def test_a_trimesh_version_not_checked_imports_what_it_binds(tmp_path):
    """With trimesh and SciPy versions not in LENT_VERSIONS nothing is lent: trimesh's base and nsphere and
    SciPy's spatial distances import networkx, rtree.index, scipy.optimize and scipy.special at their
    import (rtree's package stays deferred) and bind the real names."""
    report = _child(LENT_CHILD, "other", cwd=tmp_path)
    _check_lent_report(report)
    assert report["placeholders"] == [False, False]
    assert report["loaded"] == ["networkx", "rtree.index", "scipy.optimize", "scipy.special"]


# the command line's process end (p2popt.cli.base.end_process): atexit handlers run, output flushed; a
# non-daemon thread still running is waited for (the ordinary exit)
END_CHILD = r"""
import atexit, sys, threading, time
from pathlib import Path
from p2popt.cli.base import end_process
folder = Path(sys.argv[1])
atexit.register(lambda: (folder / "atexit").write_text("ran"))
if sys.argv[2] == "thread":
    threading.Thread(target=lambda: (time.sleep(0.3), (folder / "thread").write_text("done"))).start()
sys.stdout.write("unflushed output")  # no newline: still in the buffer when the process ends
end_process(3)
sys.stdout.write(" after")
sys.exit(4)
"""


def test_the_command_lines_process_ends_with_its_code_its_output_and_atexit_handlers(tmp_path):
    """end_process(code): the atexit handlers run and buffered output is written before the process ends
    with the code (the interpreter's teardown skipped); with a non-daemon thread still alive it returns
    and the process ends the ordinary way once the thread is done. `python -m p2popt.cli` ends so: its
    output complete on stdout, the exit code the command's (a --json document on bad input too)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    quick = subprocess.run([sys.executable, "-c", END_CHILD, str(tmp_path), "-"], env=env, capture_output=True,
                           text=True, timeout=60)
    assert (quick.returncode, quick.stdout) == (3, "unflushed output")
    assert (tmp_path / "atexit").read_text() == "ran"
    (tmp_path / "atexit").unlink()
    waited = subprocess.run([sys.executable, "-c", END_CHILD, str(tmp_path), "thread"], env=env,
                            capture_output=True, text=True, timeout=60)
    assert (waited.returncode, waited.stdout) == (4, "unflushed output after")
    assert (tmp_path / "thread").read_text() == "done" and (tmp_path / "atexit").read_text() == "ran"
    listed = subprocess.run([sys.executable, "-m", "p2popt.cli", "objects"], env=env, capture_output=True, text=True,
                            timeout=120, cwd=tmp_path)
    assert listed.returncode == 0 and "m4-nut" in listed.stdout, listed.stderr[-2000:]
    bad = subprocess.run([sys.executable, "-m", "p2popt.cli", "solve", "precise", "--object", "nope.obj", "--json"],
                         env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and json.loads(bad.stdout)["exit_code"] == 2

# SciPy's import-time docstring notes skipped (p2popt.cli.deferred.skip_scipy_doc_notes) or rendered
DOC_CHILD = r"""
import json, sys
from p2popt.cli.deferred import skip_scipy_doc_notes
skipped = skip_scipy_doc_notes() if sys.argv[1] == "skip" else False
import numpy as np
import scipy.optimize
x, rnorm = scipy.optimize.nnls(np.array([[1.0, 0.0], [0.0, 2.0]]), np.array([1.0, -1.0]))
doc = scipy.optimize.rosen.__doc__  # a function with SciPy's array-API note
print(json.dumps({"skipped": skipped, "note": "Array API Standard Support" in doc, "x": x.tolist(),
                  "rnorm": float(rnorm), "rosen": float(scipy.optimize.rosen(np.array([1.0, 2.0]))),
                  "summary": doc.strip().splitlines()[0], "again": skip_scipy_doc_notes()}))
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
    assert report["blas_threads"] and set(report["blas_threads"]) == {1}  # main's one-thread limit reached BLAS


def test_deferred_modules_are_the_real_ones_from_their_first_use(tmp_path):
    """p2popt.cli.deferred: a deferred module is a stand-in until an attribute of it is asked for, then
    the real module (in sys.modules and on its parent package, the same objects as a direct import); a
    submodule imports without the package; a module imported already or not installed is left alone."""
    report = _child(DEFER_CHILD, cwd=tmp_path)
    assert report["deferred"] == ["numpy.f2py", "numpy.testing", "scipy.ndimage"]
    assert report["stand_ins"] == [True, True]
    assert report["loaded_before_use"] == [False, False]
    assert report["package_after_submodule"] is False
    assert report["loaded_after_use"] is True
    assert report["same_objects"] == [True, True, True, True]
    assert report["label"] == [[1, 0, 2, 2, 0, 3], 3]
    assert report["f2py_loaded"] is False


def test_a_submodule_its_parent_imports_is_deferred_without_importing_the_parent(tmp_path):
    """scipy.spatial.transform (which scipy.spatial imports at its own import) is deferred before
    scipy.spatial is imported: the package then binds the stand-in, its other parts work without
    loading it, and the first use gives the real module (the same objects as a direct import)."""
    report = _child(PARENT_DEFER_CHILD, cwd=tmp_path)
    assert report["deferred"] == ["scipy.spatial.transform"] and report["parent_imported"] is False
    assert report["stand_in"] is True and report["loaded_before_use"] is False
    assert report["hull_area"] == 1.0 and report["still_deferred"] is True
    assert report["real"] == [True, True, True]
    assert report["quat"] == [0.0, 0.0, 0.479426, 0.877583]


def test_scipys_docstring_notes_are_skipped_in_the_command_line_with_the_same_functions(tmp_path):
    """skip_scipy_doc_notes (SciPy 1.17): the functions SciPy's decorators wrap at its import keep their
    docstring as written (no array-API note) and compute the same; once SciPy's array-API layer is
    imported it does nothing (the notes are rendered by then)."""
    import scipy

    if scipy.__version__ not in SCIPY_DOC_VERSIONS:
        pytest.skip(f"SciPy {scipy.__version__}: the command line renders its notes")
    skipped = _child(DOC_CHILD, "skip", cwd=tmp_path)
    rendered = _child(DOC_CHILD, "render", cwd=tmp_path)
    assert (skipped["skipped"], skipped["note"], skipped["again"]) == (True, False, False)
    assert (rendered["skipped"], rendered["note"]) == (False, True)
    assert skipped["x"] == rendered["x"] == [1.0, 0.0] and skipped["rnorm"] == rendered["rnorm"] == 1.0
    assert skipped["rosen"] == rendered["rosen"] == 100.0
    assert skipped["summary"] == rendered["summary"]


@pytest.mark.slow
def test_solve_precise_does_not_import_the_optional_stacks(tmp_path):
    """`p2popt solve precise` (synthesis, squeeze, approach trajectories, the result written) in a fresh
    process leaves mujoco, meshcat, numba, dask, torch and p2popt's simulator/learning/viewer/design/control/
    batch modules unimported, and the deferred numpy.f2py, numpy.testing and scipy.ndimage too; BLAS runs
    one thread."""
    out = tmp_path / "result.json"
    report = _child(CHILD, str(ROOT / "examples" / "objects" / "nut.obj"), str(out), cwd=tmp_path)
    assert report["exit"] in (0, 1) and out.is_file()
    loaded = set(report["modules"])
    assert "p2popt.problems.trajectories" in loaded  # the command did run its trajectories step
    heavy = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in NOT_ON_THE_SOLVE_PATH))
    assert not heavy, f"the solve path imported {heavy}"
    deferred = sorted(m for m in loaded if any(m == h or m.startswith(h + ".") for h in DEFERRED_ON_THE_SOLVE_PATH))
    assert not deferred, f"the solve path imported {deferred}"
    assert report["blas_threads"] and set(report["blas_threads"]) == {1}
