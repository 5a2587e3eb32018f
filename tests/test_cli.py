"""The CLI: exit codes 0/1/2, one-line errors and no tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from p2popt.cli import main


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.slow
def test_solve_precise_nut_writes_json(tmp_path, root, capsys):
    out = tmp_path / "r.json"
    code, stdout, err = run(
        [
            "solve",
            "precise",
            "--object",
            str(root / "examples/objects/nut.obj"),
            "--starts",
            "4",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    assert "valid" in stdout and "E_precise" in stdout
    d = json.loads(out.read_text())
    assert d["format"] == "p2popt.result/1" and d["hand"] == "xhand"
    g = d["grasps"][0]
    assert g["valid"] and len(g["q"]) == len(d["joint_names"]) == 12
    assert len(g["wrist_quaternion_wxyz"]) == 4 and abs(np.linalg.norm(g["wrist_quaternion_wxyz"]) - 1) < 1e-9
    assert {c["finger"] for c in g["contacts"]} == {"thumb", "index"}
    assert all(s["status"] for s in d["grasps"]) and d["version"]


BAD_MESHES = {
    "missing.obj": (None, "does not exist"),
    "empty.obj": (b"", "empty"),
    "junk.stl": (b"\x00\x01garbage" * 10, "junk.stl"),
    "pts.obj": (b"v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\n", "face"),
    "nan.obj": (b"v 0 0 0\nv nan 0 0\nv 0 0.01 0\nv 0 0 0.01\nf 1 2 3\nf 1 3 4\n", "not finite"),
}


@pytest.mark.parametrize("name", sorted(BAD_MESHES))
def test_bad_meshes_exit_2(tmp_path, capsys, name):
    content, message = BAD_MESHES[name]
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    code, _, err = run(["solve", "precise", "--object", str(path)], capsys)
    assert code == 2
    assert message in err
    assert "Traceback" not in err


@pytest.mark.slow
def test_millimetre_mesh_needs_scale(root, capsys, tmp_path):
    code, _, err = run(["solve", "precise", "--object", str(root / "examples/objects/nut_mm.obj")], capsys)
    assert code == 2 and "--scale 0.001" in err
    code, _, err = run(
        [
            "solve",
            "precise",
            "--object",
            str(root / "examples/objects/nut_mm.obj"),
            "--scale",
            "0.001",
            "--starts",
            "2",
            "--out",
            str(tmp_path / "r.json"),
        ],
        capsys,
    )
    assert code in (0, 1), err


def test_unknown_hand_lists_valid(capsys):
    code, _, err = run(["solve", "precise", "--object", "m4-nut", "--hand", "shadow"], capsys)
    assert code == 2 and "xhand" in err and "allegro" in err


def test_urdf_without_named_tip_lists_links(tmp_path, capsys, root):
    import yaml

    cfg = yaml.safe_load((root / "p2popt/hands/data/xhand/xhand.yaml").read_text())
    cfg["fingers"]["index"]["tip_link"] = "no_such_link"
    cfg_path = tmp_path / "bad.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    urdf = root / "p2popt/hands/data/xhand/xhand_right.urdf"
    code, _, err = run(
        ["solve", "precise", "--object", "m4-nut", "--hand", str(urdf), "--hand-config", str(cfg_path)],
        capsys,
    )
    assert code == 2
    assert "no_such_link" in err and "right_hand_index_rota_link2" in err


@pytest.mark.slow
def test_infeasible_exits_1_with_reason(tmp_path, capsys):
    code, _, err = run(
        [
            "solve",
            "precise",
            "--object",
            "box-190x190x190mm",
            "--hand",
            "inspire",
            "--starts",
            "1",
            "--rounds",
            "1",
            "--out",
            str(tmp_path / "r.json"),
        ],
        capsys,
    )
    assert code == 1
    assert "aperture" in err
    assert (tmp_path / "r.json").exists()  # the failed starts are still written, with their status


@pytest.mark.slow
def test_bad_option_values_exit_2(capsys):
    code, _, err = run(["solve", "precise", "--object", "m4-nut", "--starts", "0"], capsys)
    assert code == 2
    code, _, err = run(["solve", "precise", "--object", "m4-nut", "--scale", "-1"], capsys)
    assert code == 2 and "scale" in err


@pytest.mark.slow
def test_console_script_exit_code(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "p2popt.cli", "solve", "precise", "--object", str(tmp_path / "nope.obj")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "does not exist" in proc.stderr


def test_warnings_print_as_one_line_and_the_blas_limit_ends_with_the_command(tmp_path, capsys):
    """A command's warnings reach stderr as one ``warning: ...`` line each (no source line), and the
    one-thread BLAS limit it runs under is lifted when ``main`` returns (callers in-process keep theirs)."""
    import trimesh
    from threadpoolctl import threadpool_info

    from p2popt.objects import make_builtin

    box = make_builtin("cube-20mm")
    path = tmp_path / "open_box.obj"
    trimesh.Trimesh(box.vertices, box.faces[:-1], process=False).export(path)
    before = {p["filepath"]: p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}
    assert before and max(before.values()) > 1, "the test needs a multi-threaded BLAS before the command"
    code = main(["solve", "precise", "--object", str(path), "--starts", "1", "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code in (0, 1)
    lines = [ln for ln in err.splitlines() if "not watertight" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: "), err
    assert "warnings.warn" not in err and "MeshWarning" not in err
    after = {p["filepath"]: p["num_threads"] for p in threadpool_info() if p["filepath"] in before}
    assert after == before


@pytest.mark.slow
def test_forked_starts_and_trajectories_give_the_in_process_result(hands, without_timings):
    """`p2popt solve --workers 2`: the starts solved in forked workers (while this process builds the
    approach problem) and the trajectories solved there and here (one of three) on that problem give the
    result of one process (timings aside); every start reports its progress once; the squeezes the workers
    record give the squeeze step's result."""
    import os

    from p2popt.cli.solve import solve_forked
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem
    from p2popt.problems.trajectories import _fits, approach_problem_for, attach_trajectories

    hand, obj = hands("xhand"), load_object("m4-nut")
    problem = PreciseGraspProblem(hand, obj)
    here = problem.solve(starts=8, seed=1)
    arrived, built = [], []

    def build():
        built.append((os.getpid(), approach_problem_for("precise", hand, obj, table=problem.table)))

    forked = solve_forked(problem, 8, 1, workers=2, progress=lambda k, g: arrived.append(k), meanwhile=build)
    assert without_timings(forked) == without_timings(here)
    assert sorted(arrived) == list(range(8)) and [pid for pid, _ in built] == [os.getpid()]
    assert len(here.valid) >= 3 and _fits(built[0][1], hand, obj, problem.table, ("thumb", "index"), None, "precise")
    one = attach_trajectories(here, hand, obj, max_grasps=3)
    two = attach_trajectories(forked, hand, obj, max_grasps=3, workers=2, approach=[built[0][1]])  # one here
    assert without_timings(two) == without_timings(one)
    assert len(two.extra["trajectories"]) == 3
    # the workers squeeze the grasps they solved (squeeze_record): the command's squeeze step takes them up,
    # with the result of squeezing here
    from p2popt.cli.solve import squeeze_record, with_squeeze

    squeezed = solve_forked(problem, 8, 1, workers=2, finish=lambda g: squeeze_record(g, hand, obj, 0.1))
    assert all(g.squeeze is not None for g in squeezed.valid) and all(g.squeeze is None for g in forked.grasps)
    expected = with_squeeze(here, hand, obj, 0.1)
    assert without_timings(with_squeeze(squeezed, hand, obj, 0.1)) == without_timings(expected)


def test_trajectory_service_gives_the_in_process_trajectories_and_reports_failures(hands, without_timings):
    """`TrajectoryService`: a forked process builds the approach problem while this one solves, then
    attaches the trajectories (on its own workers) with the in-process result (timings aside), reporting
    each grasp once; a service closed unused ends; a failure there is raised here with its message."""
    import os
    from dataclasses import replace

    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem
    from p2popt.problems.trajectories import TrajectoryService, attach_trajectories

    hand, obj = hands("xhand"), load_object("m4-nut")
    problem = PreciseGraspProblem(hand, obj)
    with TrajectoryService("precise", hand, obj, table=problem.table, workers=2) as service:
        result = problem.solve(starts=4, seed=1)  # while the service builds
        done = []
        served = service.attach(result, 2, progress=lambda start, ok: done.append((start, ok)))
    here = attach_trajectories(result, hand, obj, max_grasps=2)
    assert len(here.extra["trajectories"]) == 2
    assert without_timings(served) == without_timings(here)
    assert sorted(done) == sorted((int(k), t["success"]) for k, t in here.extra["trajectories"].items())
    unused = TrajectoryService("precise", hand, obj, table=problem.table)
    pid = unused._pid
    unused.close()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # ended and reaped
    best = result.valid[0]
    broken = replace(result, grasps=(replace(best, contacts=()), *result.grasps[1:]))  # nothing to track
    with TrajectoryService("precise", hand, obj, table=problem.table) as service, pytest.raises(
        RuntimeError, match="trajectory service failed: .*no thumb contact"
    ):
        service.attach(broken, 1)


def test_solve_forks_workers_by_default_only_with_a_core_to_spare():
    """Without --workers: two workers when the load average leaves the cores nearly free, else one (forked
    workers only cost CPU on a busy machine); one CPU: one."""
    from p2popt.cli.options import default_workers

    assert default_workers(cpus=2, load=0.3) == 2 and default_workers(cpus=8, load=6.5) == 2
    assert default_workers(cpus=2, load=1.0) == 1 and default_workers(cpus=1, load=0.0) == 1
    assert default_workers(cpus=2, load=0.5) == 2 and default_workers() in (1, 2)
    # the cores free during the command's start-up decide when measured (the load average then does not)
    assert default_workers(cpus=2, load=1.0, idle=0.9) == 2 and default_workers(cpus=2, load=0.0, idle=0.3) == 1
    assert default_workers(cpus=1, idle=1.0) == 1


def test_idle_cores_are_the_idle_waiting_and_niced_share_of_the_cores_time(tmp_path, monkeypatch):
    """cpu_sample / idle_cores read /proc/stat's first line (clock ticks): over a span the cores' idle, I/O
    wait and niced time over all their time, times the cores; too short a span or no file: None."""
    import os
    import time

    from p2popt.cli import options

    hz = os.sysconf("SC_CLK_TCK")
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 50 30 800 20 0 0 0 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    since = options.cpu_sample(str(stat))
    assert since[:2] == (pytest.approx(870 / hz), pytest.approx(1000 / hz))
    # 200 more ticks: user 120 (this process), nice 30, idle 50 -> 80 of 200 available
    stat.write_text("cpu  220 80 30 850 20 0 0 0 0 0\n")
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert options.idle_cores((since[0], since[1], since[2] - 1.0), str(stat)) == pytest.approx(2 * 80 / 200)
    assert options.idle_cores(since, str(stat)) is None or time.monotonic() - since[2] >= options.IDLE_SPAN_MIN
    assert options.idle_cores(None, str(stat)) is None and options.cpu_sample(str(tmp_path / "none")) is None
