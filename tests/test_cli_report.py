"""Reporting: progress on stderr (live on a TTY, plain lines otherwise, silent with --quiet, a display in
notebooks), failure tables whose counts are the result file's reasons, and --json documents that are the
only thing on stdout and validate against the shipped JSON Schemas."""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from p2popt.cli import main
from p2popt.cli.output import JSON_KINDS, load_schema
from p2popt.cli.summary import failure_counts
from p2popt.progress import Reporter, count_reasons, epoch_callback, reason_key
from p2popt.results import SolveResult

jsonschema = pytest.importorskip("jsonschema")

ROOT = Path(__file__).resolve().parents[1]
NUT = ROOT / "examples" / "objects" / "nut.obj"
CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")  # everything but \t and \n (ESC, CR, BS, ...)


def check(doc: dict, kind: str) -> None:
    jsonschema.validate(doc, load_schema(kind), cls=jsonschema.Draft202012Validator)


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m p2popt.cli ARGS`` with pipes (not a TTY) and return what it printed."""
    environ = {k: v for k, v in os.environ.items() if k not in ("P2POPT_PROGRESS", "FORCE_COLOR", "TTY_COMPATIBLE")}
    environ["PYTHONPATH"] = str(ROOT) + os.pathsep + environ.get("PYTHONPATH", "")
    environ.update(env or {})
    return subprocess.run([sys.executable, "-m", "p2popt.cli", *args], capture_output=True, text=True, env=environ,
                          cwd=ROOT, timeout=600)


@pytest.fixture
def cli_here(capfd, monkeypatch):
    """``cli_here(*args)``: :func:`cli`'s run of ``p2popt ARGS`` as :func:`p2popt.cli.main` in this process
    (no interpreter start and imports), with its environment and working folder, its output captured at
    the file descriptors as the pipes would take it (not a TTY, C-level writes included)."""
    for name in ("P2POPT_PROGRESS", "FORCE_COLOR", "TTY_COMPATIBLE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(ROOT)

    def run(*args: str) -> subprocess.CompletedProcess:
        capfd.readouterr()
        code = main(list(args))
        out = capfd.readouterr()
        return subprocess.CompletedProcess(["p2popt", *args], code, out.out, out.err)

    return run


def one_document(stdout: str) -> dict:
    """stdout holds exactly one JSON document and nothing else (one line, then the newline)."""
    assert stdout.endswith("\n") and stdout.count("\n") == 1, stdout
    return json.loads(stdout)


def no_controls(text: str) -> None:
    bad = sorted({repr(c) for c in CONTROL.findall(text)})
    assert not bad, f"control characters in stderr: {bad}"


# ---------------------------------------------------------------------------------------------- reasons
def test_reason_keys_of_the_existing_reason_strings():
    cases = {
        "off the line (4.38 mm > 0.50 mm)": "off the line",
        "along-line schedule missed by 0.30 mm": "along-line schedule missed",
        "self penetration (1.17 mm)": "self penetration",
        "approach/squeeze not monotone": "approach/squeeze not monotone",
        "not antipodal (46.8 deg > 26.6 deg)": "not antipodal",
        "contact off surface (6.05 mm)": "contact off surface",
        "pre-grasp hand-object penetration 1.2 mm > 1.0 mm": "pre-grasp hand-object penetration",
        "too few fingers touch (index, thumb)": "too few fingers touch",
        "not force closure (Q1 1.0e-03 <= 1e-02)": "not force closure",
        "no valid grasp in 16 starts (not antipodal in 10/16 starts)": "no valid grasp",
    }
    assert {r: reason_key(r) for r in cases} == cases
    counts = count_reasons(["not antipodal (46.8 deg > 26.6 deg)",
                            "contact off surface (6.05 mm); not antipodal (49.7 deg > 26.6 deg)",
                            "self penetration (1 mm); self penetration (2 mm)", ""])
    assert counts == {"not antipodal": 2, "contact off surface": 1, "self penetration": 1}  # once per record


# ---------------------------------------------------------------------------------------------- reporter
def test_plain_mode_lines_advance_and_hold_no_control_characters():
    buf = io.StringIO()
    rep = Reporter(mode="plain", stream=buf, interval=0.0)
    with rep.task("solve precise", total=4, unit="starts") as t:
        for k in range(4):
            t.advance(valid=int(k % 2 == 0))
    lines = buf.getvalue().splitlines()
    assert [re.match(r"solve precise: (\d)/4 starts", x).group(1) for x in lines] == ["1", "2", "3", "4"]
    assert lines[-1].startswith("solve precise: 4/4 starts, 2 valid, done in") and "eta" not in lines[-1]
    assert "eta" in lines[1]
    rep.failures([("start", "not antipodal", 2)], "failures: 2/4 starts rejected", "starts", ["start 1: x (1 mm)"])
    rep.log("[bold]markup[/] is stripped")
    text = buf.getvalue()
    assert "not antipodal" in text and "markup is stripped" in text and "(--verbose lists each one)" in text
    assert "start 1: x (1 mm)" not in text  # details only with verbose
    no_controls(text)


@pytest.mark.parametrize(("word", "errors"), [("held", True), ("valid", False)])
@pytest.mark.parametrize("verbose", [False, True])
def test_job_progress_counts_and_logs_jobs(word, errors, verbose, capsys):
    """The dataset commands' one progress callback: ``design``/``learn`` count ``held`` grasps and log a
    failed job always; ``batch`` counts ``valid`` ones and logs failures only with ``--verbose`` (it lists
    them at the end). A skipped job leaves the total; ``--verbose`` logs every job in the tally's word."""
    from p2popt.batch import BatchJob, JobOutcome
    from p2popt.cli.output import CommandReport

    job = BatchJob("precise", "xhand", "m4-nut", 3)
    outcomes = [
        JobOutcome(job, "skipped", "a.json", valid=2),
        JobOutcome(job, "solved", "b.json", valid=3, seconds=1.25),
        JobOutcome(job, "error", None, seconds=0.5, message="mesh not found"),
    ]
    rep = CommandReport("p2popt test", verbose=verbose)
    with rep.task("batch", total=3, unit="jobs") as t:
        report = rep.job_progress(t, word=word, errors=errors)
        for o in outcomes:
            report(o)
    assert t.total == 2 and t.completed == 2
    assert t.counts == {"skipped": 1, "solved": 1, word: 3, "error": 1}
    err = capsys.readouterr().err
    logged = [ln.strip() for ln in err.splitlines() if ln.startswith(f"  {job.key}: ")]
    lines = [f"{job.key}: skipped, 2 {word} (0.0 s)", f"{job.key}: solved, 3 {word} (1.2 s)",
             f"{job.key}: error, 0 {word} (0.5 s): mesh not found"]
    assert logged == (lines if verbose else lines[2:] if errors else [])
    assert f"batch: 2/2 jobs, 1 skipped, 1 solved, 3 {word}, 1 error" in err


def test_plain_mode_throttles_to_one_line_per_interval():
    buf = io.StringIO()
    rep = Reporter(mode="plain", stream=buf, interval=3600.0)
    with rep.task("batch", total=1000, unit="jobs") as t:
        for _ in range(1000):
            t.advance()
    assert len(buf.getvalue().splitlines()) == 2  # the first update and the final line


def test_quiet_reporter_prints_nothing():
    buf = io.StringIO()
    rep = Reporter(quiet=True, stream=buf)
    assert rep.mode == "off"
    with rep.task("x", total=3) as t:
        t.advance(3)
    rep.log("hello")
    rep.warn("careful")
    rep.failures([("", "r", 1)], "t")
    assert buf.getvalue() == "" and t.completed == 3


def test_verbose_failures_list_details():
    buf = io.StringIO()
    rep = Reporter(mode="plain", stream=buf, verbose=True)
    rep.failures([("approach", "off the line", 1)], "failures", "records", ["start 11 approach: off the line (4 mm)"])
    assert "start 11 approach: off the line (4 mm)" in buf.getvalue()


def test_epoch_callback_follows_a_real_training_loop():
    """The piece training commands use: a least-squares fit by gradient descent reports epoch and loss."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(64, 3))
    y = X @ np.array([0.5, -1.0, 2.0])

    def train(epochs, progress=None):
        w = np.zeros(3)
        for epoch in range(epochs):
            grad = X.T @ (X @ w - y) / len(y)
            w -= 0.1 * grad
            if progress is not None:
                progress(epoch, {"loss": float(np.mean((X @ w - y) ** 2))})
        return w

    buf = io.StringIO()
    rep = Reporter(mode="plain", stream=buf, interval=0.0)
    with rep.task("train", total=50, unit="epochs") as t:
        train(50, progress=epoch_callback(t))
    losses = [float(m) for m in re.findall(r"loss ([0-9.e+-]+)", buf.getvalue())]
    assert t.completed == 50 and len(losses) == 50
    assert losses[-1] < 1e-3 * losses[0] and all(b <= a for a, b in zip(losses, losses[1:], strict=False))
    assert buf.getvalue().splitlines()[-1].startswith("train: 50/50 epochs")


@pytest.mark.slow
def test_live_mode_on_a_tty_draws_a_progress_line():
    """On a terminal the bar is redrawn in place (control codes); the same code on a pipe writes none."""
    import pty

    script = (
        "import time\nfrom p2popt.progress import Reporter\nrep = Reporter()\nprint(rep.mode, flush=True)\n"
        "with rep.task('solve precise', total=5, unit='starts') as t:\n"
        "    for _ in range(5):\n        time.sleep(0.15); t.advance(valid=1)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color", "COLUMNS": "120"}
    env.pop("P2POPT_PROGRESS", None)
    main_fd, child_fd = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-c", script], stdin=child_fd, stdout=child_fd, stderr=child_fd, env=env)
    os.close(child_fd)
    chunks = []
    while True:
        try:
            data = os.read(main_fd, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=60)
    os.close(main_fd)
    out = b"".join(chunks).decode(errors="replace")
    assert out.startswith("live") and "solve precise" in out and "5/5" in out and "\x1b[" in out
    piped = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert piped.stdout.strip() == "plain" and "solve precise: 5/5 starts, 5 valid, done in" in piped.stderr
    no_controls(piped.stderr)


@pytest.mark.slow
def test_notebook_gets_an_updating_display():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    code = (
        f"import sys; sys.path.insert(0, {str(ROOT)!r})\n"
        "from p2popt.progress import Reporter\nrep = Reporter()\nprint(rep.mode)\n"
        "with rep.task('design plane', total=7, unit='inits') as t:\n    for _ in range(7):\n        t.advance()\n"
    )
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)])
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3").execute()
    outs = nb.cells[0].outputs
    assert outs[0]["text"].strip() == "notebook"
    shown = [o for o in outs if o["output_type"] == "display_data"]
    assert len(shown) == 1, outs  # one display, updated in place
    html = shown[0]["data"]["text/html"]
    assert '<progress value="7" max="7"' in html and "design plane: 7/7 inits" in html and "done in" in html


def test_schemas_are_valid_json_schemas():
    for kind in JSON_KINDS:
        schema = load_schema(kind)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["properties"]["format"]["const"] == f"p2popt.cli.{kind}/1"


# ---------------------------------------------------------------------------------------------- commands
@pytest.mark.slow
def test_classify_json_is_the_only_stdout(cli_here):
    p = cli_here("classify", "--object", "m4-nut", "--json")
    assert p.returncode == 0, p.stderr
    doc = one_document(p.stdout)
    check(doc, "classify")
    assert doc["mode"] == "precise" and doc["next"] == ["p2popt solve precise --object m4-nut"]
    assert "next: p2popt solve precise --object m4-nut" in p.stderr
    no_controls(p.stderr)


@pytest.mark.slow
def test_bad_input_with_json_prints_an_error_document_and_keeps_exit_2(tmp_path, cli_here):
    p = cli_here("solve", "precise", "--object", str(tmp_path / "missing.obj"), "--json")
    assert p.returncode == 2
    doc = one_document(p.stdout)
    check(doc, "error")
    assert doc["exit_code"] == 2 and "does not exist" in doc["error"] and "does not exist" in p.stderr
    p = cli_here("solve", "precise", "--object", "m4-nut", "--starts", "0", "--json")  # refused by the option parser
    assert p.returncode == 2
    check(one_document(p.stdout), "error")
    no_controls(p.stderr)


def test_quiet_prints_nothing_but_errors(tmp_path, capfd):
    assert main(["classify", "--object", "m4-nut", "--quiet"]) == 0
    out = capfd.readouterr()
    assert out.out == "" and out.err == ""
    assert main(["solve", "precise", "--object", str(tmp_path / "missing.obj"), "--quiet"]) == 2
    out = capfd.readouterr()
    assert out.out == "" and out.err.count("\n") == 1 and out.err.startswith("error:")


#: The reported solve: the nut, 6 starts, IPOPT.
NUT_IPOPT = ("solve", "precise", "--object", str(NUT), "--starts", "6", "--solver", "ipopt")


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """``solve precise --json`` on the nut with starts 0..5 and IPOPT (starts 2 and 5 are rejected; the
    default SQP finds more valid ones, and the report's failure counts need rejected starts)."""
    path = tmp_path_factory.mktemp("solve") / "result.json"
    p = cli(*NUT_IPOPT, "--out", str(path), "--json")
    return path, p


@pytest.mark.slow
def test_solve_json_matches_the_schema_and_the_result_file(solved):
    path, p = solved
    assert p.returncode == 0, p.stderr
    doc = one_document(p.stdout)
    check(doc, "solve")
    result = SolveResult.load(path)
    assert doc["starts"] == len(result.grasps) == 6 and doc["valid"] == len(result.valid)
    assert doc["best"]["start"] == result.best.start and doc["best"]["e_precise"] == result.best.metrics.e_precise
    assert doc["outputs"]["result"] == str(path) and doc["next"] == [f"p2popt show {path}", f"p2popt validate {path}"]
    # the failure counts are the result file's reasons, recounted here from the file
    rejected = [g for g in result.grasps if not g.valid]
    assert rejected, "the test needs rejected starts"
    start = {}
    for g in rejected:
        for key in {reason_key(r) for r in g.reason.split("; ")}:
            start[key] = start.get(key, 0) + 1
    approach = {}
    for t in result.extra["trajectories"].values():
        for key in {reason_key(r) for r in t["reason"].split("; ") if r}:
            approach[key] = approach.get(key, 0) + 1
    assert doc["failures"].get("start", {}) == start and doc["failures"].get("approach", {}) == approach
    assert doc["failures"] == failure_counts(result)
    # ... and so are the rows of the table on stderr
    for stage, counts in doc["failures"].items():
        for key, n in counts.items():
            assert re.search(rf"^\s*{stage}\s+{re.escape(key)}\s+{n}\s*$", p.stderr, re.M), (stage, key, p.stderr)
    assert f"failures: {len(rejected)}/6 starts rejected" in p.stderr
    # the progress callbacks advanced with the real counts
    n_valid_before_traj = len(result.valid)
    assert re.search(rf"solve precise: 6/6 starts, {n_valid_before_traj} valid, done in", p.stderr)
    ok = sum(t["success"] for t in result.extra["trajectories"].values())
    assert re.search(rf"approach trajectories: 3/3 grasps, {ok} ok, done in", p.stderr)
    assert "wrote " + str(path) in p.stderr and f"next: p2popt show {path}" in p.stderr
    no_controls(p.stderr)


@pytest.mark.slow
def test_solve_verbose_lists_every_failure(solved, tmp_path, cli_here):
    path, _ = solved
    result = SolveResult.load(path)
    # the fixture's solve (starts 0..5 of the same seed), with --verbose
    p = cli_here(*NUT_IPOPT, "--out", str(tmp_path / "r.json"), "--verbose")
    assert p.returncode == 0
    for g in [g for g in result.grasps if not g.valid and g.start < 6]:
        assert f"start {g.start}: {g.reason}" in p.stdout
    assert "precise grasps: xhand on nut" in p.stdout and "wrote" in p.stdout  # human output on stdout
    assert "solve precise: 6/6 starts" in p.stderr  # progress on stderr
    no_controls(p.stderr)


@pytest.mark.slow
def test_validate_json_matches_the_schema_and_the_outcomes(solved, tmp_path, cli_here):
    path, _ = solved
    out = tmp_path / "validated.json"
    p = cli_here("validate", str(path), "--out", str(out), "--json")
    assert p.returncode == 0, p.stderr
    doc = one_document(p.stdout)
    check(doc, "validate")
    result = SolveResult.load(out)
    held = [i for i, g in enumerate(result.grasps) if g.validation["success"]]
    assert doc["simulated"] == len(result.grasps) == 6 and doc["held"] == len(held) and doc["grasps_held"] == held
    n_failed = sum(doc["failures"].get("physics", {}).values())
    assert n_failed == len(result.grasps) - len(held)
    assert re.search(r"validate \(free, 100 g\): 36/36 grasp-directions, \d+ held, grasps 6/6, done in", p.stderr)
    assert f"wrote {out}" in p.stderr
    no_controls(p.stderr)


@pytest.mark.slow
def test_batch_json_and_resume_counts(tmp_path, cli_here):
    args = ["batch", "precise", "--objects", "m4-nut,cube-20mm", "--starts", "2", "--no-trajectories",
            "--workers", "1", "--out", str(tmp_path), "--json"]
    p = cli_here(*args)
    assert p.returncode == 0, p.stderr
    doc = one_document(p.stdout)
    check(doc, "batch")
    assert doc["jobs"] == doc["finished"] == 2 and doc["counts"]["solved"] + doc["counts"]["no-solution"] == 2
    lines = [json.loads(x) for x in (tmp_path / "manifest.jsonl").read_text().splitlines()]
    assert doc["valid_grasps"] == sum(x["valid"] for x in lines)
    assert "batch: 2/2 jobs" in p.stderr and doc["outputs"]["manifest"] == str(tmp_path / "manifest.jsonl")
    no_controls(p.stderr)
    again = one_document(cli_here(*args).stdout)
    check(again, "batch")
    assert again["counts"]["skipped"] == 2 and again["valid_grasps"] == doc["valid_grasps"]


@pytest.mark.slow
def test_batch_progress_with_dask(tmp_path, capsys):
    pytest.importorskip("distributed")
    code = main(["batch", "precise", "--objects", "m4-nut,cube-20mm", "--starts", "1", "--no-trajectories",
                 "--workers", "1", "--backend", "dask", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert re.search(r"batch: 2/2 jobs, .*done in", err), err


@pytest.mark.slow
def test_design_json_matches_the_schema(tmp_path, cli_here):
    p = cli_here("design", "plane", "--inits", "3", "--workers", "1", "--top-k", "2", "--out", str(tmp_path / "d.json"),
            "--stl-dir", str(tmp_path / "covers"), "--json")
    assert p.returncode == 0, p.stderr
    doc = one_document(p.stdout)
    check(doc, "design")
    d = json.loads((tmp_path / "d.json").read_text())
    assert doc["inits"] == 3 and doc["kept"] == len(d["designs"]) == 2
    assert np.allclose(doc["best"]["normal"], d["designs"][0]["plane_wrist"]["normal"])
    assert np.allclose(doc["best"]["point_m"], d["designs"][0]["plane_wrist"]["point"])
    assert all(Path(c["stl_mm"]).is_file() for c in doc["outputs"]["covers"].values())
    assert re.search(r"design plane: 3/3 inits, done in", p.stderr) and "next: p2popt solve precise" in p.stderr
    no_controls(p.stderr)


@pytest.mark.slow
def test_training_reports_epochs_and_loss():
    """The switcher's training loop drives an epoch task with its real losses."""
    pytest.importorskip("torch")
    from p2popt.learn.train import TrainSettings, train_binary

    rng = np.random.default_rng(0)
    clouds = rng.normal(size=(6, 1, 32, 3))
    y = np.array([0, 1, 0, 1, 0, 1], dtype=float)
    buf = io.StringIO()
    rep = Reporter(mode="plain", stream=buf, interval=0.0)
    with rep.task("train switcher", total=4, unit="epochs") as t:
        _, losses = train_binary(clouds, y, settings=TrainSettings(epochs=4, batch=3), epoch_progress=epoch_callback(t))
    assert t.completed == 4 and t.values["loss"] == pytest.approx(losses[-1])
    lines = buf.getvalue().splitlines()
    assert [int(re.match(r"train switcher: (\d)/4", x).group(1)) for x in lines] == [1, 2, 3, 4]
    assert [float(re.search(r"loss ([0-9.e+-]+)", x).group(1)) for x in lines] == pytest.approx(losses, rel=1e-3)


def test_docs_show_the_quickstart_recording_and_every_schema():
    """docs/cli.md carries the terminal recording (live progress lines, the summary) and documents each kind."""
    text = (ROOT / "docs" / "cli.md").read_text()
    recording = text.split("## Quickstart, as seen in a terminal", 1)[1].split("## `--json`", 1)[0]
    assert re.search(r"solve precise ━+ 16/16 starts \d+ valid", recording)
    assert re.search(r"approach trajectories ━+.* [0-2]/3 grasps", recording)  # a running line
    assert "failures: " in recording and "next: p2popt show result.json" in recording
    assert re.search(r"solve precise: 16/16 starts, \d+ valid, done in", recording)  # the plain lines
    for kind in JSON_KINDS:
        assert "p2popt/cli/schemas/<kind>.schema.json" in text and f"| `{kind}` |" in text


@pytest.mark.slow
def test_quiet_solve_prints_nothing_at_all(tmp_path, cli_here):
    p = cli_here("solve", "precise", "--object", "m4-nut", "--starts", "1", "--out", str(tmp_path / "r.json"),
                 "--quiet")
    assert p.returncode == 0 and p.stdout == "" and p.stderr == ""
    assert SolveResult.load(tmp_path / "r.json").grasps


def test_json_session_moves_any_other_stdout_output_to_stderr():
    """Under --json even C-level writes to file descriptor 1 end up on stderr; the document alone is on stdout."""
    script = (
        "import os, sys\nfrom p2popt.cli.output import CommandReport\n"
        "rep = CommandReport('p2popt classify', as_json=True)\n"
        "with rep.session():\n"
        "    print('python noise')\n    sys.stdout.flush()\n    os.write(1, b'fd noise\\n')\n"
        "    rep.emit('error', {}, exit_code=2, error='x')\n"
        "print('after', flush=True)\n"
    )
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    first, rest = p.stdout.split("\n", 1)
    check(json.loads(first), "error")
    assert rest == "after\n"  # stdout is restored afterwards
    assert "python noise" in p.stderr and "fd noise" in p.stderr


@pytest.mark.slow
def test_library_code_reaches_the_display_only_through_callbacks():
    """Layers point down: only the CLI package (and p2popt.progress itself) imports rich, p2popt.progress or
    p2popt.cli; library functions take plain ``progress=`` callables."""
    import ast

    offenders = []
    for path in sorted((ROOT / "p2popt").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("p2popt/cli/") or rel == "p2popt/progress.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                if name.split(".")[0] == "rich" or name.startswith(("p2popt.progress", "p2popt.cli")):
                    offenders.append(f"{rel}: {name}")
    assert not offenders, offenders
