"""Batch dataset generation: files per job, resume after an interruption, errors recorded, exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

import p2popt.batch as batch
from p2popt.batch import BatchJob, plan, run_batch
from p2popt.cli import main
from p2popt.errors import BadInputError
from p2popt.results import SolveResult

OBJECTS = ["builtin:sphere-30mm", "cube-20mm"]


def _ctrl_c_at_first_outcome():
    """A progress callback that raises ``KeyboardInterrupt`` (as Ctrl-C would) when the first outcome arrives."""
    seen = []

    def callback(outcome):
        seen.append(outcome)
        if len(seen) == 1:
            raise KeyboardInterrupt

    return callback


def _jobs(**kw):
    return plan("precise", ["xhand"], OBJECTS, [0], starts=2, trajectories=False, **kw)


def test_plan_is_the_product_with_unique_keys():
    jobs = plan("power", ["xhand", "allegro"], OBJECTS, [0, 1, 2], starts=3)
    assert len(jobs) == 12 and len({j.key for j in jobs}) == 12
    assert jobs[0].key == "power/xhand/sphere-30mm/seed0" and all(j.starts == 3 for j in jobs)
    assert plan("precise", ["xhand"], ["m4-nut"], [0], table=True)[0].key == "precise/xhand/m4-nut-table/seed0"
    with pytest.raises(BadInputError, match="same result folder"):
        plan("precise", ["xhand"], ["a/nut.obj", "b/nut.obj"], [0])
    with pytest.raises(BadInputError, match="precise, power"):
        plan("grasp", ["xhand"], OBJECTS, [0])
    with pytest.raises(BadInputError, match="at least one"):
        plan("precise", ["xhand"], [], [0])


@pytest.mark.slow
def test_batch_writes_a_result_per_job_and_resumes_after_an_interruption(tmp_path, monkeypatch):
    jobs = _jobs()
    real = batch.run_job
    calls = []

    def interrupted_second(job, out):
        calls.append(job.key)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job, out)

    monkeypatch.setattr(batch, "run_job", interrupted_second)
    first = run_batch(jobs, tmp_path, workers=1)
    assert first.interrupted and [o.status for o in first.outcomes] == ["solved"]
    done = SolveResult.load(jobs[0].path(tmp_path))  # the finished job is complete
    assert done.success and done.extra["batch"]["key"] == jobs[0].key
    assert not jobs[1].path(tmp_path).exists()
    assert not list(tmp_path.rglob("*.tmp"))

    monkeypatch.setattr(batch, "run_job", lambda job, out: (calls.append(job.key), real(job, out))[1])
    calls.clear()
    second = run_batch(jobs, tmp_path, workers=1)
    assert not second.interrupted and calls == [jobs[1].key]  # only the missing job ran
    assert sorted(o.status for o in second.outcomes) == ["skipped", "solved"]
    lines = [json.loads(x) for x in (tmp_path / "manifest.jsonl").read_text().splitlines()]
    assert [x["key"] for x in lines] == [jobs[0].key, jobs[1].key]
    assert all(x["status"] == "solved" and x["valid"] >= 1 for x in lines)


@pytest.mark.slow
def test_truncated_result_is_redone_and_a_failing_job_is_recorded(tmp_path):
    jobs = _jobs() + [BatchJob("precise", "xhand", str(tmp_path / "missing.obj"), 0, 2, trajectories=False)]
    path = jobs[0].path(tmp_path)
    path.parent.mkdir(parents=True)
    path.write_text('{"format": "p2popt.result/1", "grasps": [')  # as if cut off mid-write
    summary = run_batch(jobs, tmp_path, workers=1)
    status = {o.job.key: o.status for o in summary.outcomes}
    assert status[jobs[0].key] == "solved" and SolveResult.load(path).success
    err = [o for o in summary.outcomes if o.status == "error"]
    assert len(err) == 1 and "missing.obj" in err[0].message and err[0].path is None


@pytest.mark.slow
def test_worker_processes_give_the_same_results_as_one_process(tmp_path):
    jobs = _jobs()
    one = run_batch(jobs, tmp_path / "one", workers=1)
    two = run_batch(jobs, tmp_path / "two", workers=2)
    assert one.count("solved") == two.count("solved") == 2
    for job in jobs:
        a, b = SolveResult.load(job.path(tmp_path / "one")), SolveResult.load(job.path(tmp_path / "two"))
        assert [g.start for g in a.grasps] == [g.start for g in b.grasps]
        assert np.allclose(a.best.q, b.best.q, atol=1e-12) and a.best.metrics.e_precise == b.best.metrics.e_precise


@pytest.mark.slow
def test_batch_cli_exit_codes(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["batch", "precise", "--objects", ",".join(OBJECTS), "--starts", "2", "--no-trajectories",
            "--workers", "1", "--out", str(out)]
    assert main(args) == 0
    assert "2 solved" in capsys.readouterr().out
    assert main(args) == 0 and "2 skipped" in capsys.readouterr().out
    assert main(["batch", "precise", "--objects", "cube-20mm", "--hands", "nohand", "--out", str(out)]) == 2
    assert "nohand" in capsys.readouterr().err
    assert main(["batch", "precise", "--out", str(out)]) == 2
    assert "--objects" in capsys.readouterr().err
    assert main(["batch", "precise", "--objects", "cube-20mm", "--seeds", "3-1", "--out", str(out)]) == 2
    assert main(["batch", "precise", "--objects", "cube-20mm", "--chunk-starts", "0", "--out", str(out)]) == 2
    assert "--chunk-starts" in capsys.readouterr().err
    (tmp_path / "meshes").mkdir()
    assert main(["batch", "precise", "--objects-dir", str(tmp_path / "meshes"), "--out", str(out)]) == 2
    assert "no mesh files" in capsys.readouterr().err


@pytest.mark.slow
def test_save_is_atomic(tmp_path):
    result = run_batch(_jobs()[:1], tmp_path, workers=1).outcomes[0]
    loaded = SolveResult.load(result.path)
    loaded.save(tmp_path / "again.json")
    assert SolveResult.load(tmp_path / "again.json").to_dict() == loaded.to_dict()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_dask_backend_on_a_running_scheduler(tmp_path, without_timings):
    """The jobs go to a running dask scheduler (as on a cluster) and give the same files, also with each
    job split into chunks of starts (dask runs a job's last task once its chunks are done)."""
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is in the test extra")
    jobs = _jobs()
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        summary = run_batch(jobs, tmp_path / "dask", backend="dask", scheduler=c.scheduler_address)
        split = run_batch(jobs, tmp_path / "split", backend="dask", scheduler=c.scheduler_address, chunk_starts=1)
    assert summary.count("solved") == split.count("solved") == 2 and not summary.interrupted
    assert summary.idle_worker_seconds is None
    local = run_batch(jobs, tmp_path / "local", workers=1)
    a = SolveResult.load(jobs[0].path(tmp_path / "dask"))
    b = SolveResult.load(local.outcomes[0].path)
    assert np.allclose(a.best.q, b.best.q, atol=1e-12)
    for job in jobs:
        assert without_timings(job.path(tmp_path / "split")) == without_timings(job.path(tmp_path / "local")), job.key


@pytest.mark.slow
def test_ctrl_c_with_worker_processes_records_every_finished_job(tmp_path):
    """Ctrl-C (here: raised as the first outcome arrives) stops a process batch: queued jobs are
    dropped, running ones finish, and every result file on disk is in the manifest; a rerun does the rest."""
    jobs = plan("precise", ["xhand"], OBJECTS + ["sphere-20mm"], [0, 1], starts=2, trajectories=False)
    first = run_batch(jobs, tmp_path, workers=2, progress=_ctrl_c_at_first_outcome())
    assert first.interrupted and 1 <= len(first.outcomes) < len(jobs)
    files = sorted(str(p) for p in tmp_path.rglob("seed*.json"))
    manifest = [json.loads(x) for x in (tmp_path / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["path"] for x in manifest) == files
    second = run_batch(jobs, tmp_path, workers=2)
    assert not second.interrupted and second.count("skipped") == len(files)
    assert second.count("solved") + second.count("no-solution") == len(jobs) - len(files)


@pytest.mark.slow
def test_resuming_with_other_settings_is_refused(tmp_path):
    run_batch(_jobs()[:1], tmp_path, workers=1)
    other = plan("precise", ["xhand"], OBJECTS[:1], [0], starts=3, trajectories=False)
    with pytest.raises(BadInputError, match=r"other settings \(starts 2 \(now 3\)\)"):
        run_batch(other, tmp_path, workers=1)
    assert len((tmp_path / "manifest.jsonl").read_text().splitlines()) == 1  # nothing ran


@pytest.mark.slow
def test_results_from_before_jobs_named_their_solver_resume_as_ipopt(tmp_path):
    """A result (and manifest line) written before jobs had a ``solver`` field was made by IPOPT: an
    IPOPT job skips it, an SQP job is refused naming the field.
    """
    from dataclasses import replace

    job = replace(_jobs()[0], solver="ipopt")
    run_batch([job], tmp_path, workers=1)
    path = job.path(tmp_path)
    result = SolveResult.load(path)
    old = {k: v for k, v in result.extra["batch"]["job"].items() if k != "solver"}
    replace(result, extra={**result.extra, "batch": {"key": job.key, "job": old}}).save(path)
    (tmp_path / "manifest.jsonl").unlink()  # the file itself is read
    again = run_batch([job], tmp_path, workers=1)
    assert again.count("skipped") == 1
    with pytest.raises(BadInputError, match=r"other settings \(solver 'ipopt' \(now 'sqp'\)\)"):
        run_batch([replace(job, solver="sqp")], tmp_path, workers=1)


@pytest.mark.slow
def test_example_runs_and_resumes(tmp_path, monkeypatch, capsys):
    """The example as a script from another folder, then its rerun (in this process: the script's ``main``
    with the same arguments) skips both jobs."""
    import runpy
    import subprocess
    import sys
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "batch_dataset.py"
    args = [str(example), "--out", str(tmp_path), "--starts", "2", "--seeds", "1", "--workers", "1"]
    first = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300, cwd="/")
    assert first.returncode == 0, first.stderr
    assert "0 already done, 0 failed" in first.stdout and len(list(tmp_path.rglob("seed0.json"))) == 2
    monkeypatch.chdir("/")
    monkeypatch.setattr(sys, "argv", args)
    with pytest.raises(SystemExit) as code:
        runpy.run_path(str(example), run_name="__main__")
    assert code.value.code == 0 and "2 already done" in capsys.readouterr().out


@pytest.mark.slow
def test_resume_trusts_the_manifest_only_for_untouched_files(tmp_path, monkeypatch):
    """A resume reads the manifest, not every result file (datasets grow large); a file whose size no
    longer matches its manifest line is loaded and checked, and redone when it does not load."""
    jobs = _jobs()
    run_batch(jobs, tmp_path, workers=1)

    def no_loading(path):
        raise AssertionError(f"loaded {path}")

    monkeypatch.setattr(SolveResult, "load", staticmethod(no_loading))
    assert run_batch(jobs, tmp_path, workers=1).count("skipped") == 2
    monkeypatch.undo()
    damaged = jobs[1].path(tmp_path)
    damaged.write_text(damaged.read_text()[:-40])  # cut off after the batch wrote it
    summary = run_batch(jobs, tmp_path, workers=1)
    assert {o.job.key: o.status for o in summary.outcomes} == {jobs[0].key: "skipped", jobs[1].key: "solved"}
    assert SolveResult.load(damaged).success


def test_a_job_without_a_solver_records_its_problems_default():
    """``solver=None`` is the problem's default backend, recorded by name (so a resume compares names)."""
    precise = plan("precise", ["xhand"], OBJECTS[:1], [0], starts=2, trajectories=False)[0]
    power = plan("power", ["allegro"], ["cube-40mm"], [0], starts=2, trajectories=False)[0]
    assert precise.solver == "sqp" and power.solver == "sqp"
    assert precise.problem_settings().solver.solver == "sqp"
    assert plan("power", ["allegro"], ["cube-40mm"], [0], solver="ipopt")[0].problem_settings().solver.solver == "ipopt"
    assert plan("precise", ["xhand"], OBJECTS[:1], [0], solver="ipopt")[0].problem_settings().solver.solver == "ipopt"


def test_prebuild_builds_each_problem_once_and_compiles_only_large_ones(monkeypatch):
    """Before forking, the batch builds each distinct (problem, hand, object, settings) once in the parent
    (the workers inherit it); every build looks for a cached compiled copy, and only a problem with at
    least ``COMPILE_MIN_ITERATIONS`` SQP iterations budgeted in the batch compiles a missing one."""
    from p2popt.problems.sqp import SqpSolver

    calls = []
    monkeypatch.setattr(SqpSolver, "compile", lambda self, build=True: calls.append((self.nlp.name, build)) or False)
    monkeypatch.setattr(batch, "COMPILE_MIN_ITERATIONS", {"precise": 4 * 6 * 6})  # 4 starts x 6 rounds x 6
    batch._built.cache_clear()
    try:
        jobs = plan("precise", ["xhand"], ["cube-20mm"], [0, 1], starts=2, trajectories=False)  # 4 starts
        jobs += plan("precise", ["xhand"], ["builtin:sphere-30mm"], [0], starts=2, trajectories=False)  # 2
        batch._prebuild(jobs)
        assert batch._built.cache_info().currsize == 2  # two problems, built once each
        assert [build for _, build in calls] == [False, True, False]  # cube: cached copy, then compiled
        batch._prebuild(jobs)  # a second pass builds nothing again
        assert batch._built.cache_info().hits >= 2 and batch._built.cache_info().currsize == 2
        # more distinct problems than PREBUILD_MAX: the workers build their own
        monkeypatch.setattr(batch, "PREBUILD_MAX", 1)
        batch._built.cache_clear()
        batch._prebuild(jobs)
        assert batch._built.cache_info().currsize == 0
    finally:
        batch._built.cache_clear()


def test_a_long_power_batch_loads_the_collision_kernels(monkeypatch):
    """A batch with at least ``KERNEL_MIN_STARTS`` starts of problems that can use the compiled collision
    kernels (power grasps; precise ones cannot) loads them in the parent, and a problem built in a process
    that has them screens its collision queries with them."""
    from p2popt import convex_distance

    loads = []
    monkeypatch.setattr(convex_distance, "warm_up", lambda: loads.append(1))
    monkeypatch.setattr(batch, "KERNEL_MIN_STARTS", 4)
    monkeypatch.setattr(batch, "PREBUILD_MAX", 0)  # nothing built by _prebuild here
    power = plan("power", ["allegro"], ["cube-40mm"], [0, 1], starts=2, trajectories=False)
    precise = plan("precise", ["xhand"], ["cube-20mm"], [0, 1, 2], starts=2, trajectories=False)
    assert batch._kernel_starts(power) == 4 and batch._kernel_starts(precise) == 0
    batch._prebuild(precise + power[:1])
    assert not loads
    batch._prebuild(power)
    assert loads == [1]
    batch._built.cache_clear()
    try:
        problem = batch._job_problem(power[0])[2]
        assert problem.world.kernels and problem.check_world.kernels
    finally:
        batch._built.cache_clear()


def test_chunk_plan_splits_only_batches_with_few_jobs_per_worker():
    """Fewer than SPLIT_BELOW_JOBS_PER_WORKER jobs per worker: chunks of about total / (TASKS_PER_WORKER *
    workers) starts, at least MIN_CHUNK_STARTS; more jobs: whole jobs; either way the batch's tail is cut into
    chunks of at most ceil(R / (TAIL_TASKS_PER_WORKER * workers)) starts (R: the starts left), down to one;
    an explicit chunk size splits into the fewest near-equal chunks."""
    power = plan("power", ["allegro"], ["cube-40mm", "sphere-60mm", "cylinder-30x80mm"], [0], starts=16)
    assert (batch.SPLIT_BELOW_JOBS_PER_WORKER, batch.TASKS_PER_WORKER, batch.MIN_CHUNK_STARTS) == (4, 8, 4)
    assert batch.TAIL_TASKS_PER_WORKER == 2
    ranges = batch.chunk_plan(power, 2)  # 48 starts, 3 jobs on 2 workers: chunks of max(4, 48 / 16)
    assert ranges[power[0]] == ranges[power[1]] == [(0, 4), (4, 8), (8, 12), (12, 16)]
    # the last 16 starts: at most ceil(R / 4) each, R = 16, 12, 9, 8, 6, 4, 3, 2, 1
    assert ranges[power[2]] == [(0, 4), (4, 7), (7, 8), (8, 10), (10, 12), (12, 13), (13, 14), (14, 15), (15, 16)]
    ten = plan("precise", ["xhand"], OBJECTS, range(5), starts=16)  # 10 jobs = 5 per worker: whole jobs ...
    two = batch.chunk_plan(ten, 2)
    assert all(two[j] == [(0, 16)] for j in ten[:7])  # ... until R / 4 < 16
    assert two[ten[7]] == [(0, 12), (12, 16)] and two[ten[8]] == [(0, 8), (8, 14), (14, 16)]
    assert two[ten[9]] == [(0, 4), (4, 7), (7, 10), (10, 12), (12, 13), (13, 14), (14, 15), (15, 16)]
    four = batch.chunk_plan(ten, 4)  # 160 / 32 = 5: four chunks of 4, the tail finer
    assert all(four[j] == [(0, 4), (4, 8), (8, 12), (12, 16)] for j in ten[:8])
    assert four[ten[8]] == [(0, 4), (4, 8), (8, 11), (11, 12), (12, 15), (15, 16)]
    assert four[ten[9]] == [(0, 2), (2, 4), (4, 6), (6, 8)] + [(k, k + 1) for k in range(8, 16)]
    for workers, plan_ in ((2, ranges), (2, two), (4, four)):
        left = sum(hi - lo for r in plan_.values() for lo, hi in r)
        assert left == sum(j.starts for j in plan_)
        for job in plan_:  # every job's starts once, in order; no chunk above the tail's bound
            assert [lo for lo, _ in plan_[job]] == [0] + [hi for _, hi in plan_[job][:-1]]
            assert plan_[job][-1][1] == job.starts
            for lo, hi in plan_[job]:
                assert hi - lo <= max(1, -(-left // (2 * workers)))
                left -= hi - lo
    odd = plan("precise", ["xhand"], OBJECTS[:1], [0], starts=7)
    assert batch.chunk_plan(odd, 2, chunk_starts=3)[odd[0]] == [(0, 2), (2, 4), (4, 7)]
    assert batch.chunk_plan(odd, 2, chunk_starts=7)[odd[0]] == [(0, 7)]
    with pytest.raises(BadInputError, match="chunk_starts"):
        run_batch(odd, "unused", workers=2, chunk_starts=0)


@pytest.mark.slow
def test_split_jobs_write_the_same_files_as_unsplit_ones(tmp_path, without_timings):
    """Chunks of starts solved as separate tasks on two workers and merged give the job's file the same
    content (records, order, squeeze, reasons, settings) as one task solving every start; precise and power."""
    jobs = plan("precise", ["xhand"], OBJECTS, [0], starts=3, trajectories=False)
    jobs += plan("power", ["allegro"], ["cube-40mm"], [0], starts=2, trajectories=False)
    whole = run_batch(jobs, tmp_path / "whole", workers=1)
    split = run_batch(jobs, tmp_path / "split", workers=2, chunk_starts=1)
    assert whole.count("error") == split.count("error") == 0
    assert whole.idle_worker_seconds == 0.0 and 0.0 <= split.idle_worker_seconds < 2 * split.seconds
    assert sorted(o.valid for o in whole.outcomes) == sorted(o.valid for o in split.outcomes)
    for job in jobs:
        assert without_timings(job.path(tmp_path / "split")) == without_timings(job.path(tmp_path / "whole")), job.key
    lines = [json.loads(x) for x in (tmp_path / "split" / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["key"] for x in lines) == sorted(j.key for j in jobs)  # one line per job, not per chunk
    again = run_batch(jobs, tmp_path / "split", workers=2, chunk_starts=1)
    assert again.count("skipped") == len(jobs)


@pytest.mark.slow
def test_ctrl_c_in_a_split_batch_finishes_the_started_jobs_and_a_rerun_does_the_rest(tmp_path, without_timings):
    """Ctrl-C while chunks run: no new job starts, every started job's chunks finish and its file is
    written and recorded, nothing half-done is left; the rerun gives the same files as an uninterrupted run."""
    jobs = plan("precise", ["xhand"], OBJECTS + ["sphere-20mm"], [0, 1], starts=2, trajectories=False)
    first = run_batch(jobs, tmp_path / "a", workers=2, progress=_ctrl_c_at_first_outcome(), chunk_starts=1)
    assert first.interrupted and 1 <= len(first.outcomes) < len(jobs)
    files = sorted(str(p) for p in (tmp_path / "a").rglob("seed*.json"))
    manifest = [json.loads(x) for x in (tmp_path / "a" / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["path"] for x in manifest) == files and len(files) == len(first.outcomes)
    assert not list((tmp_path / "a").rglob("*.tmp"))
    second = run_batch(jobs, tmp_path / "a", workers=2, chunk_starts=1)
    assert not second.interrupted and second.count("skipped") == len(files)
    assert second.count("solved") + second.count("no-solution") == len(jobs) - len(files)
    whole = run_batch(jobs, tmp_path / "b", workers=1)
    assert whole.count("error") == 0
    for job in jobs:
        assert without_timings(job.path(tmp_path / "a")) == without_timings(job.path(tmp_path / "b")), job.key


@pytest.mark.slow
def test_a_failing_chunk_makes_its_job_an_error_and_the_batch_goes_on(tmp_path):
    jobs = _jobs() + [BatchJob("precise", "xhand", str(tmp_path / "missing.obj"), 0, 2, trajectories=False)]
    summary = run_batch(jobs, tmp_path, workers=2, chunk_starts=1)
    status = {o.job.key: o for o in summary.outcomes}
    bad = status[jobs[-1].key]
    assert bad.status == "error" and bad.message.startswith("starts 0-0: ") and "missing.obj" in bad.message
    assert [status[j.key].status for j in jobs[:-1]] == ["solved", "solved"] and not summary.interrupted
    lines = [json.loads(x) for x in (tmp_path / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["status"] for x in lines) == ["error", "solved", "solved"]


def test_compiling_is_left_to_problems_with_a_dataset_of_work():
    """The compile rule counts a problem's SQP iteration budget (starts x rounds x iterations per round)
    against its kind's measured break-even: the issue's job sets (32 precise or 16 power starts per
    problem) and 160 precise or 64 power starts compile nothing, the dataset set's 640 precise or 256
    power starts per problem (~560 precise or ~220 power starts of one problem in the batch) do."""
    precise = plan("precise", ["xhand"], ["m4-nut"], [0], starts=16)[0]
    power = plan("power", ["allegro"], ["cube-40mm"], [0], starts=16)[0]
    limit = batch.COMPILE_MIN_ITERATIONS
    for job in (precise, power):  # starts x rounds x SQP iterations per round of its settings
        s = job.problem_settings()
        assert batch.iteration_budget(job) == 16 * s.rounds * s.solver.sqp_max_iter
    assert batch.iteration_budget(precise) == 16 * 6 * 6
    assert 10 * batch.iteration_budget(precise) < limit["precise"]  # seeds 0-9 of one object
    assert 4 * batch.iteration_budget(power) < limit["power"]  # seeds 0-3
    assert 35 * batch.iteration_budget(precise) >= limit["precise"]  # 560 starts
    assert 14 * batch.iteration_budget(power) >= limit["power"]  # 224 starts


def test_the_iteration_budget_reads_sqp_max_iter_none_as_max_iter():
    """``sqp_max_iter=None`` (the solver options' default: the SQP takes ``max_iter`` per call) counts
    ``max_iter`` per round, instead of a TypeError that ended the whole process batch before any job."""
    job = plan("precise", ["xhand"], ["m4-nut"], [0], starts=3, settings={"sqp_max_iter": None, "max_iter": 11})[0]
    s = job.problem_settings()
    assert s.solver.sqp_max_iter is None
    assert batch.iteration_budget(job) == 3 * s.rounds * 11


def test_checking_the_inputs_loads_what_the_builds_then_use(monkeypatch):
    """``check_inputs`` (the CLI's early bad-input check) and the batch's problem builds share one load of
    each hand and object in the process, warnings included."""
    import p2popt.hands
    import p2popt.objects

    loads = []
    real_object, real_hand = p2popt.objects.load_object, p2popt.hands.load_hand
    monkeypatch.setattr(p2popt.objects, "load_object", lambda *a, **k: loads.append(a[0]) or real_object(*a, **k))
    monkeypatch.setattr(p2popt.hands, "load_hand", lambda *a, **k: loads.append(a[0]) or real_hand(*a, **k))
    for cache in (batch._hand, batch._object_stamped, batch._built):
        cache.cache_clear()
    try:
        jobs = plan("precise", ["xhand"], ["cube-20mm"], [0, 1], starts=2, trajectories=False)
        assert batch.check_inputs(jobs) == []
        batch._prebuild(jobs)
        assert loads == ["xhand", "cube-20mm"] and batch._built.cache_info().currsize == 1
    finally:
        for cache in (batch._hand, batch._object_stamped, batch._built):
            cache.cache_clear()


@pytest.mark.slow
def test_batch_cli_splits_with_chunk_starts_and_reports_idle_workers(tmp_path, without_timings, capsys):
    """``p2popt batch --workers 2 --chunk-starts 1``: the job's two starts run as two chunks; the file is
    the same as an unsplit run's, and the JSON timings name the worker-seconds left idle."""
    base = ["batch", "precise", "--objects", "cube-20mm", "--starts", "2", "--no-trajectories", "--json"]
    assert main([*base, "--workers", "2", "--chunk-starts", "1", "--out", str(tmp_path / "split")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["counts"]["solved"] == 1 and doc["timings"]["idle_worker_s"] >= 0.0
    assert main([*base, "--workers", "1", "--out", str(tmp_path / "whole")]) == 0
    assert json.loads(capsys.readouterr().out)["timings"]["idle_worker_s"] == 0.0
    job = plan("precise", ["xhand"], ["cube-20mm"], [0], starts=2, trajectories=False)[0]
    assert without_timings(job.path(tmp_path / "split")) == without_timings(job.path(tmp_path / "whole"))


@pytest.mark.slow
def test_a_ctrl_c_as_a_finished_task_is_taken_loses_no_outcome(tmp_path):
    """A real SIGINT arriving just as the process batch takes a finished task (the future off the running
    set, its outcome not yet recorded: where a Ctrl-C between two bytecodes can land) stops the batch
    without losing that job: the result files on disk, the manifest and the summary list the same jobs."""
    import signal
    import sys

    jobs = plan("precise", ["xhand"], OBJECTS + ["sphere-20mm"], [0, 1, 2], starts=1, trajectories=False)
    sent = []

    def ctrl_c_at_arrive(frame, event, arg):
        if event == "call" and frame.f_code.co_name == "arrive" and frame.f_code.co_filename == batch.__file__:
            if not sent:
                sent.append(1)
                signal.raise_signal(signal.SIGINT)
        return None

    before, handler = sys.gettrace(), signal.signal(signal.SIGINT, signal.default_int_handler)  # as a terminal's
    sys.settrace(ctrl_c_at_arrive)
    try:
        summary = run_batch(jobs, tmp_path, workers=2)
    finally:
        sys.settrace(before)
        signal.signal(signal.SIGINT, handler)
    assert sent and summary.interrupted
    files = sorted(str(p) for p in tmp_path.rglob("seed*.json"))
    manifest = sorted(json.loads(x)["path"] for x in (tmp_path / "manifest.jsonl").read_text().splitlines())
    assert manifest == files == sorted(o.path for o in summary.outcomes) and 1 <= len(files) < len(jobs)


def test_deferred_interrupt_records_a_ctrl_c_and_restores_the_handler():
    """Inside ``deferred_interrupt`` a SIGINT is recorded, not raised; outside it raises again."""
    import signal

    from p2popt.parallel import deferred_interrupt

    handler = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (a CI runner may ignore it)
    try:
        with deferred_interrupt() as asked:
            assert not asked
            signal.raise_signal(signal.SIGINT)
            assert asked == [signal.SIGINT]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, handler)


def test_a_mesh_file_changed_on_disk_is_solved_as_it_is_now(tmp_path):
    """In one process (a notebook running two batches), a job whose mesh file was rewritten in between is
    solved on the new mesh, not on the problem built on the old one (the builds are keyed on the file's
    size and modification time, like the loaded objects)."""
    import os

    import trimesh

    mesh = tmp_path / "part.obj"
    trimesh.creation.box((0.02, 0.02, 0.02)).export(mesh)
    job = plan("precise", ["xhand"], [str(mesh)], [0], starts=1, trajectories=False)[0]
    batch._built.cache_clear()
    try:
        first = batch.run_job(job, tmp_path / "a")
        trimesh.creation.box((0.04, 0.04, 0.04)).export(mesh)
        st = os.stat(mesh)
        os.utime(mesh, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a coarse clock: make the change visible
        second = batch.run_job(job, tmp_path / "b")
        extents = [SolveResult.load(o.path).object["extent"] for o in (first, second)]
        assert np.allclose(extents[0], 0.02) and np.allclose(extents[1], 0.04), extents
    finally:
        batch._built.cache_clear()


def _dies_on_the_doomed_job(job, out):
    """``run_job``, except that the job named by ``$P2POPT_TEST_DOOMED_JOB`` kills its worker process."""
    import os
    import signal

    if job.key == os.environ.get("P2POPT_TEST_DOOMED_JOB"):
        os.kill(os.getpid(), signal.SIGKILL)
    return batch._real_run_job(job, out)


@pytest.mark.slow
def test_a_worker_that_dies_costs_only_the_tasks_in_flight_and_a_rerun_solves_them(tmp_path, monkeypatch):
    """A worker process killed by the system (a real SIGKILL, as the OOM killer sends; a segfault in native
    code ends a worker the same way) breaks the pool: the jobs then in flight become errors naming it, a
    new pool solves the rest, every file on disk is in the manifest, and a rerun solves the lost ones."""
    jobs = plan("precise", ["xhand"], OBJECTS, [0, 1, 2], starts=2, trajectories=False)
    doomed = jobs[2].key
    real = batch.run_job
    monkeypatch.setenv("P2POPT_TEST_DOOMED_JOB", doomed)
    monkeypatch.setattr(batch, "_real_run_job", real, raising=False)
    monkeypatch.setattr(batch, "run_job", _dies_on_the_doomed_job)  # the forked workers inherit it
    first = run_batch(jobs, tmp_path, workers=2, chunk_starts=2)
    status = {o.job.key: o for o in first.outcomes}
    assert not first.interrupted and set(status) == {j.key for j in jobs}
    assert status[doomed].status == "error" and status[doomed].message == batch.WORKER_DIED
    errors = {k for k, o in status.items() if o.status == "error"}
    assert errors == {doomed}  # the tasks in flight with it were run again, one at a time
    files = sorted(str(p) for p in tmp_path.rglob("seed*.json"))
    assert len(files) == len(jobs) - len(errors)
    monkeypatch.setattr(batch, "run_job", real)
    second = run_batch(jobs, tmp_path, workers=2, chunk_starts=2)
    assert second.count("skipped") == len(files)
    assert {o.job.key for o in second.outcomes if o.status in ("solved", "no-solution")} == errors


def _chunk_dies_on_the_doomed_job(job, lo, hi):
    """``solve_chunk``, except that the second chunk of the job named by ``$P2POPT_TEST_DOOMED_JOB`` kills
    its worker process."""
    import os
    import signal

    if job.key == os.environ.get("P2POPT_TEST_DOOMED_JOB") and lo == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return batch._real_solve_chunk(job, lo, hi)


@pytest.mark.slow
def test_a_chunk_that_kills_its_worker_makes_only_its_job_an_error(tmp_path, monkeypatch):
    jobs = _jobs()
    doomed = jobs[0].key
    monkeypatch.setenv("P2POPT_TEST_DOOMED_JOB", doomed)
    monkeypatch.setattr(batch, "_real_solve_chunk", batch.solve_chunk, raising=False)
    monkeypatch.setattr(batch, "solve_chunk", _chunk_dies_on_the_doomed_job)
    summary = run_batch(jobs, tmp_path, workers=2, chunk_starts=1)
    status = {o.job.key: o for o in summary.outcomes}
    assert status[doomed].status == "error" and status[doomed].message == batch.WORKER_DIED
    assert status[jobs[1].key].status == "solved" and not summary.interrupted
    assert [p.name for p in tmp_path.rglob("seed*.json")] == ["seed0.json"]
    lines = [json.loads(x) for x in (tmp_path / "manifest.jsonl").read_text().splitlines()]
    assert sorted(x["status"] for x in lines) == ["error", "solved"]


@pytest.mark.slow
def test_the_first_worker_solves_while_the_other_problems_are_built(tmp_path, without_timings, monkeypatch):
    """With OVERLAP_BUILDS and FIRST_BUILD_IN_WORKER the first worker is forked before any build, builds the first
    job's problem itself and solves its jobs while this process builds the others (each once, in the order the
    jobs need them); the last worker (and a replacement of the first, once it ran out of tasks it has the problem
    of) is forked after every build. Without FIRST_BUILD_IN_WORKER this process builds the first problem before
    the first fork; without OVERLAP_BUILDS it builds everything first. The files are the same in all three, and
    those of one process."""
    import p2popt.parallel as parallel

    jobs = plan("precise", ["xhand"], OBJECTS, [0, 1], starts=2, trajectories=False)
    events: list = []
    real_build, real_pool = batch._prebuild_one, parallel.worker_pool

    def build(key, compile_, later=None):
        events.append(("build", key[2]))
        real_build(key, compile_, later)

    def pool(n, **kw):
        events.append(("fork", n))
        return real_pool(n, **kw)

    monkeypatch.setattr(batch, "_prebuild_one", build)
    monkeypatch.setattr(parallel, "worker_pool", pool)
    runs = {}
    for name, overlap, in_worker in (("worker", True, True), ("overlap", True, False), ("first", False, True)):
        monkeypatch.setattr(batch, "OVERLAP_BUILDS", overlap)
        monkeypatch.setattr(batch, "FIRST_BUILD_IN_WORKER", in_worker)
        events.clear()
        batch._built.cache_clear()
        runs[name] = run_batch(jobs, tmp_path / name, workers=2)
        builds = [e[1] for e in events if e[0] == "build"]
        forks = [i for i, e in enumerate(events) if e[0] == "fork"]
        if name == "worker":  # forked before any build; this process builds only the other problem
            assert events[:2] == [("fork", 1), ("build", OBJECTS[1])] and builds == OBJECTS[1:]
        elif name == "overlap":
            assert events[:3] == [("build", OBJECTS[0]), ("fork", 1), ("build", OBJECTS[1])] and builds == OBJECTS
        else:
            assert [e[0] for e in events[:4]] == ["build", "build", "fork", "fork"] and builds == OBJECTS
        # the last worker, and the first one's replacement if it was out of work while tasks it lacked were left
        assert 2 <= len(forks) <= 3 and forks[1] > events.index(("build", OBJECTS[-1]))
        assert 0 < runs[name].setup_seconds < runs[name].seconds and runs[name].setup_cpu_seconds > 0
    one = run_batch(jobs, tmp_path / "one", workers=1)
    assert all(r.count("solved") == len(jobs) for r in runs.values()) and one.count("solved") == len(jobs)
    for job in jobs:
        want = without_timings(job.path(tmp_path / "one"))
        for name in runs:
            assert without_timings(job.path(tmp_path / name)) == want, (name, job.key)


def _slow_finish(job, out_dir, chunks):
    """``finish_job``, 1.5 s longer for the first object's seed 1; appends ``(pid, object, end time)`` to
    ``$MARKS``."""
    import os
    import time

    if job.object == OBJECTS[0] and job.seed == 1:
        time.sleep(1.5)
    out = batch._real_finish_job(job, out_dir, chunks)
    with open(os.environ["MARKS"], "a") as fh:
        fh.write(json.dumps([os.getpid(), job.object, time.perf_counter()]) + "\n")
    return out


def _slow_chunk(job, lo, hi):
    """``solve_chunk``, 0.3 s longer for the second object's chunks."""
    import time

    if job.object == OBJECTS[1]:
        time.sleep(0.3)
    return batch._real_solve_chunk(job, lo, hi)


@pytest.mark.slow
def test_a_retiring_worker_is_replaced_while_it_finishes_its_last_task(tmp_path, without_timings, monkeypatch):
    """The first worker has only the first problem; once it has no task of it left to take while others remain,
    it retires, and its successor is forked while its last task (a slow merge here) still runs, not after; the
    files are those of one process."""
    import os
    import time

    import p2popt.parallel as parallel

    jobs = plan("precise", ["xhand"], OBJECTS[:1], [0, 1], starts=2, trajectories=False)
    jobs += plan("precise", ["xhand"], OBJECTS[1:], [0, 1, 2, 3], starts=2, trajectories=False)
    marks = tmp_path / "marks.jsonl"
    monkeypatch.setenv("MARKS", str(marks))
    monkeypatch.setattr(batch, "_real_finish_job", batch.finish_job, raising=False)
    monkeypatch.setattr(batch, "finish_job", _slow_finish)
    monkeypatch.setattr(batch, "_real_solve_chunk", batch.solve_chunk, raising=False)
    monkeypatch.setattr(batch, "solve_chunk", _slow_chunk)
    forks: list = []
    real_pool = parallel.worker_pool

    def pool(n, **kw):
        forks.append(time.perf_counter())
        return real_pool(n, **kw)

    monkeypatch.setattr(parallel, "worker_pool", pool)
    # the first worker builds the first problem (its jobs are split here, which the rule itself leaves alone)
    monkeypatch.setattr(batch, "_built_by_worker", lambda todo, pending, *args: pending[0])
    batch._built.cache_clear()
    summary = run_batch(jobs, tmp_path / "split", workers=2, chunk_starts=1)
    ends = [json.loads(x) for x in marks.read_text().splitlines()]
    first_pid = next(pid for pid, obj, _ in ends if obj == OBJECTS[0])
    assert {pid for pid, obj, _ in ends if obj == OBJECTS[0]} == {first_pid} != {os.getpid()}
    last_end = max(t for pid, _, t in ends if pid == first_pid)
    assert len(forks) == 3 and forks[2] < last_end - 0.5  # the successor, forked during the slow merge
    one = run_batch(jobs, tmp_path / "one", workers=1)
    assert summary.count("solved") == one.count("solved") == len(jobs)
    for job in jobs:
        assert without_timings(job.path(tmp_path / "split")) == without_timings(job.path(tmp_path / "one")), job.key


def test_the_first_worker_builds_the_first_problem_only_when_the_others_keep_this_process_busy():
    """:func:`batch._built_by_worker`: the first worker builds the first job's problem when this process has other
    problems to build meanwhile, no compile is asked for it, its jobs come first, are whole tasks and hold at most
    1 / workers of the starts; else ``None`` (this process builds it)."""
    a = plan("precise", ["xhand"], OBJECTS[:1], [0, 1], starts=2, trajectories=False)
    b = plan("precise", ["xhand"], OBJECTS[1:], [0, 1, 2], starts=2, trajectories=False)

    def first(todo, workers=2, compile_=False, split=False):
        key_of = {j: batch._build_key(j) for j in todo}
        pending = list(dict.fromkeys(key_of[j] for j in todo))
        builds = {k: compile_ and k == pending[0] for k in pending}
        ranges = {j: [(0, 1), (1, 2)] if split else [(0, 2)] for j in todo}
        return batch._built_by_worker(todo, pending, builds, workers, key_of, ranges)

    assert first(a + b) == batch._build_key(a[0])  # 4 of 10 starts, first
    assert first(a + b, workers=3) is None  # more than a third of the starts
    assert first(b + a) is None  # 6 of 10 starts
    assert first([a[0], *b, a[1]]) is None  # its jobs are not all first
    assert first(a + b, compile_=True) is None  # its copy is compiled from the problem built here
    assert first(a) is None  # nothing else for this process to build
    assert first(a + b, split=True) is None  # its jobs' chunks stay open to every worker
    assert first(b[:1] + a) == batch._build_key(b[0])  # 2 of 6 starts


@pytest.mark.slow
def test_jobs_of_one_object_share_its_approach_problem_with_the_same_trajectories(
    tmp_path, without_timings, monkeypatch
):
    """Trajectories: a process's jobs on one hand and object share one approach problem (built with the
    grasp problem in a process batch's parent, inherited by the workers), and the files are those of jobs
    that each build their own."""
    jobs = plan("precise", ["xhand"], OBJECTS[:1], [0, 1], starts=2)
    batch._approach_problems.cache_clear()
    forked = run_batch(jobs, tmp_path / "forked", workers=2)
    kept = batch._approach_problems(*batch._build_key(jobs[0])[1:5])
    assert len(kept) == 1 and kept[0].obj is batch._object(OBJECTS[0], None, False)[0]
    monkeypatch.setattr(batch, "_approach_problems", lambda *key: [])  # every job builds its own
    alone = run_batch(jobs, tmp_path / "alone", workers=1)
    assert forked.count("solved") == alone.count("solved") == len(jobs)
    n = 0
    for job in jobs:
        want = without_timings(job.path(tmp_path / "alone"))
        n += len(want["extra"].get("trajectories", {}))
        assert without_timings(job.path(tmp_path / "forked")) == want, job.key
    assert n >= 2


def _gated_compile(problem):
    """A background compile that starts once the first job is back (``$GATE/first``), so that job was
    solved on the virtual machine."""
    import os
    import time
    from pathlib import Path

    gate = Path(os.environ["GATE"])
    while not (gate / "first").exists():
        time.sleep(0.02)
    return _REAL_COMPILE_NOW(problem)


def _recorded_run_job(job, out):
    """``run_job`` that records which copy solved the job (``$GATE/copy<seed>``); with ``$GATE/wait``, jobs
    of seeds >= 2 wait for the background compile's copy first (they take it up at their start)."""
    import os
    import time
    from pathlib import Path

    gate = Path(os.environ["GATE"])
    problem = batch._job_problem(job)[2]
    if job.seed >= 2 and (gate / "wait").exists():
        t0 = time.perf_counter()
        while not any(p.is_file() for p in problem.solver.library_paths()) and time.perf_counter() - t0 < 300:
            time.sleep(0.05)
    outcome = _REAL_RUN_JOB(job, out)
    (gate / f"copy{job.seed}").write_text("compiled" if problem.solver.compiled else "vm")  # switched at its start
    (gate / "first").touch()
    return outcome


_REAL_COMPILE_NOW, _REAL_RUN_JOB = batch._compile_now, batch.run_job


def _clear_builds() -> None:
    """Forget this process's built problems and the solvers they share (each batch builds its own)."""
    from p2popt.problems import precise

    batch._built.cache_clear()
    precise._shared_nlp.cache_clear()


@pytest.mark.slow
def test_a_copy_compiled_in_the_background_is_taken_up_mid_batch_with_the_same_files(
    tmp_path, monkeypatch, without_timings
):
    """The compile rule's copy is compiled in a background process while the workers solve on CasADi's
    virtual machine; a worker takes it up at its next task. Jobs solved before it appeared (seed 0) and
    after (seeds >= 2) give the files of a batch on the virtual machine alone, and of one with the copy
    cached from the start: which copy solved a start does not change its record."""
    import shutil

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    # whole jobs (chunk_starts = starts: no tail chunks), so the recording run_job solves every job
    jobs = plan("precise", ["xhand"], OBJECTS[1:], [0, 1, 2, 3], starts=2, trajectories=False)
    monkeypatch.setattr(batch, "COMPILE_MIN_ITERATIONS", {"precise": 1})
    monkeypatch.setattr(batch, "_compile_now", _gated_compile)
    monkeypatch.setattr(batch, "run_job", _recorded_run_job)
    gate = tmp_path / "gate"
    gate.mkdir()
    (gate / "wait").touch()
    monkeypatch.setenv("GATE", str(gate))
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "cold"))
    _clear_builds()
    try:
        cold = run_batch(jobs, tmp_path / "mixed", workers=2, chunk_starts=2)
        copies = {j.seed: (gate / f"copy{j.seed}").read_text() for j in jobs}
        assert copies[0] == "vm" and copies[2] == copies[3] == "compiled", copies
        assert len(list((tmp_path / "cold" / "casadi").glob("*.so"))) == 1
        # the copy cached from the start: every job compiled
        _clear_builds()
        warm = run_batch(jobs, tmp_path / "warm", workers=2, chunk_starts=2)
        assert {(gate / f"copy{j.seed}").read_text() for j in jobs} == {"compiled"}
        # the virtual machine alone (an empty cache, nothing compiled: below the rule)
        (gate / "wait").unlink()
        monkeypatch.setattr(batch, "COMPILE_MIN_ITERATIONS", {"precise": 10**9})
        monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "empty"))
        _clear_builds()
        vm = run_batch(jobs, tmp_path / "vm", workers=2, chunk_starts=2)
        assert {(gate / f"copy{j.seed}").read_text() for j in jobs} == {"vm"}
    finally:
        _clear_builds()
    assert cold.count("solved") + cold.count("no-solution") == len(jobs) == warm.count("solved") + warm.count(
        "no-solution") == vm.count("solved") + vm.count("no-solution")
    for job in jobs:
        want = without_timings(job.path(tmp_path / "vm"))
        assert without_timings(job.path(tmp_path / "mixed")) == want, job.key
        assert without_timings(job.path(tmp_path / "warm")) == want, job.key


def _thread_counts() -> list[int]:
    from threadpoolctl import threadpool_info

    return [int(d["num_threads"]) for d in threadpool_info()]


def test_batch_workers_and_their_parent_run_one_native_thread():
    """A process batch runs one BLAS/OpenMP thread in this process while it runs (restored after), and its
    forked workers inherit that instead of setting it again; workers of a caller that did not limit its
    threads still set one thread."""
    from p2popt.parallel import limit_threads, worker_pool

    before = _thread_counts()
    with limit_threads(1):  # as run_batch limits itself
        assert set(_thread_counts()) == {1}
        with worker_pool(1, inherit_threads=True) as pool:
            assert set(pool.submit(_thread_counts).result()) == {1}
    assert _thread_counts() == before
    with worker_pool(1) as pool:
        assert set(pool.submit(_thread_counts).result()) == {1}
