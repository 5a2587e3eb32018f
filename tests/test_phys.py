"""The physics surrogate: the design dataset (resumable), training, NumPy/CasADi inference, E_phys terms."""

from __future__ import annotations

import json

import numpy as np
import pytest

import p2popt.batch as batch
from p2popt.cli import main
from p2popt.learn.phys_data import read_records, sample_planes


def test_sampled_planes_tilt_and_shift_within_their_ranges():
    n0 = np.array([0.0, 0.6, 0.8])
    p0 = np.array([0.09, 0.03, 0.1])
    planes = sample_planes(n0, p0, 50, np.radians(20.0), 3e-3, seed=1)
    assert planes[0]["tilt_deg"] == 0.0 and np.allclose(planes[0]["normal"], n0)
    tilts = [np.degrees(np.arccos(np.clip(np.dot(p["normal"], n0), -1, 1))) for p in planes]
    assert max(tilts) <= 20.0 + 1e-9 and max(tilts) > 10.0
    for p, t in zip(planes, tilts, strict=True):
        assert np.isclose(np.linalg.norm(p["normal"]), 1.0) and np.isclose(t, p["tilt_deg"])
        assert abs(p["shift_mm"]) <= 3.0 and np.isclose(p["offset"], np.dot(p["normal"], p["point"]))
    assert sample_planes(n0, p0, 5, seed=3) == sample_planes(n0, p0, 5, seed=3)


@pytest.mark.slow
def test_design_dataset_resumes_without_losing_or_repeating_a_record(tmp_path, monkeypatch, capsys):
    out = tmp_path / "ds"
    args = ["design", "dataset", "--planes", "3", "--objects", "cube-20mm", "--starts", "1", "--inits", "2",
            "--tilt-deg", "10", "--offset-mm", "1", "--out", str(out)]
    real = batch.run_job
    calls = []

    def interrupted_second(job, folder):
        calls.append(job.key)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job, folder)

    monkeypatch.setattr(batch, "run_job", interrupted_second)
    assert main(args) == 1  # interrupted: exit 1 with "run the same command again"
    assert "resume" in capsys.readouterr().err
    first = read_records(out)
    assert len(first) == 1 and first[0]["plane"] == 0

    calls.clear()
    monkeypatch.setattr(batch, "run_job", lambda job, folder: (calls.append(job.key), real(job, folder))[1])
    assert main(args) == 0, capsys.readouterr().err
    desc = json.loads((out / "phys.json").read_text())
    covered = [p for p in desc["planes"] if p["hand"]]
    assert len(calls) == len(covered) - 1  # the finished job was not redone
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    keys = [(r["plane"], r["object"], r["start"]) for r in records]
    assert len(keys) == len(set(keys)) == len(covered)  # one record per (plane, object, start), none twice
    assert records[0] == first[0]  # the record made before the interruption is kept as it was
    for r in records:
        assert len(r["q_ti"]) == 6 and len(r["normal"]) == 3 and isinstance(r["held"], bool)
    assert main(args) == 0 and read_records(out) == records  # a third run changes nothing
