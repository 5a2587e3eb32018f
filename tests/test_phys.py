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
    args = ["design", "dataset", "--planes", "2", "--objects", "cube-20mm", "--starts", "1", "--inits", "2",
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


def _random_surrogate(seed: int = 0, k: int = 6):
    torch = pytest.importorskip("torch")
    from p2popt.learn.phys import PhysSurrogate
    from p2popt.learn.train import TorchPointNetMLP, to_numpy

    torch.manual_seed(seed)
    net = TorchPointNetMLP((16, 32), (256, 128), n_extra=4 + k, activation="silu").double().eval()
    rng = np.random.default_rng(seed)
    mean, std = rng.normal(size=4 + k), rng.uniform(0.5, 2.0, 4 + k)
    return net, PhysSurrogate(to_numpy(net, mean, std, {"kind": "phys"}), "xhand", 64), mean, std


def test_numpy_and_casadi_inference_equal_pytorch():
    import casadi as ca
    import torch

    net, sur, mean, std = _random_surrogate(1)
    rng = np.random.default_rng(2)
    clouds = rng.normal(size=(5, 64, 3))
    u = rng.normal(size=(5, 10))
    with torch.no_grad():
        ref = net(torch.from_numpy(clouds), torch.from_numpy((u - mean) / std))[:, 0].numpy()
    z = sur.model.encode(clouds)
    got = np.array([sur.logit(z[i], u[i, :3], u[i, 3], u[i, 4:])[0] for i in range(5)])
    assert np.max(np.abs(got - ref)) < 1e-6
    n, d, q = ca.SX.sym("n", 3), ca.SX.sym("d"), ca.SX.sym("q", 6)
    for i in range(5):
        f = ca.Function("f", [n, d, q], [sur.casadi_probability(z[i], n, d, q)])
        p_ca = float(f(u[i, :3], u[i, 3], u[i, 4:]))
        assert abs(p_ca - 1.0 / (1.0 + np.exp(-ref[i]))) < 1e-6


def test_ephys_gradient_matches_finite_differences():
    import casadi as ca

    _, sur, _, _ = _random_surrogate(3)
    z = sur.model.encode(np.random.default_rng(4).normal(size=(64, 3)))
    x = ca.SX.sym("x", 10)
    e = sur.casadi_energy(z, x[0:3], x[3], x[4:])
    grad = ca.Function("g", [x], [ca.gradient(e, x)])
    rng = np.random.default_rng(5)
    for _ in range(3):
        x0 = rng.normal(size=10)
        g = np.asarray(grad(x0)).ravel()
        h = 1e-6
        fd = np.array([
            (-sur.probability(z, (x0 + h * ei)[:3], (x0 + h * ei)[3], (x0 + h * ei)[4:])[0]
             + sur.probability(z, (x0 - h * ei)[:3], (x0 - h * ei)[3], (x0 - h * ei)[4:])[0]) / (2 * h)
            for ei in np.eye(10)
        ])
        assert np.max(np.abs(g - fd)) < 1e-6 * max(1.0, np.max(np.abs(fd)))


def _small_surrogate(seed: int = 0):
    torch = pytest.importorskip("torch")
    from p2popt.learn.phys import PhysSurrogate
    from p2popt.learn.train import TorchPointNetMLP, to_numpy

    torch.manual_seed(seed)
    net = TorchPointNetMLP((8, 16), (16, 8), n_extra=10, activation="silu").double().eval()
    mean = np.array([-0.39, -0.42, 0.82, 0.032, 1.06, 0.65, 0.16, -0.06, 1.27, 0.13])
    std = np.array([0.1, 0.1, 0.1, 0.003, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2])
    return PhysSurrogate(to_numpy(net, mean, std, {"kind": "phys"}), "xhand", 64)


@pytest.mark.slow
def test_plane_nlp_with_ephys_over_a_batch_of_objects(hands):
    import casadi as ca

    from p2popt.learn.phys import plane_phys_term
    from p2popt.objects import load_object
    from p2popt.problems.plane import ContactPlaneProblem
    from p2popt.problems.plane_records import F_SCALE

    hand = hands("xhand")
    sur = _small_surrogate(7)
    objs = [load_object("cube-20mm", table=True), load_object("m4-nut", table=True)]
    term = plane_phys_term(sur, hand, objs, weight=0.05)
    assert term.n_vars == 12
    prob = ContactPlaneProblem(hand, terms=[term])
    zs = [sur.encode(o) for o in objs]

    def e_phys(n, d, v):
        return -np.mean([sur.probability(z, n, d, v[6 * m : 6 * m + 6])[0] for m, z in enumerate(zs)])

    # the NLP's E_phys and its gradient in the term variables against NumPy and central differences
    core = prob.initial_guess(3)
    v = np.asarray(term.start) + 0.05
    p = prob.params()
    n, s, _ = prob.split(core)
    d = float(np.dot(n, prob.evaluate(core, p, v).figures["point"]))
    assert np.isclose(prob.evaluate(core, p, v).figures["energies"]["phys"], e_phys(n, d, v), atol=1e-9)
    x = prob.full_x(core, p, v=v)
    grad = ca.Function("g", [prob.nlp.x, prob.nlp.p], [ca.gradient(prob.nlp.f, prob.nlp.x)])
    g = np.asarray(grad(x, p)).ravel()[prob.nx - 12 :]
    h = 1e-6
    fd = np.array([(e_phys(n, d, v + h * e) - e_phys(n, d, v - h * e)) / (2 * h) for e in np.eye(12)])
    assert np.allclose(g, F_SCALE * 0.05 * fd, atol=1e-6)

    res = prob.solve(2, top_k=2)
    best = res.best
    q = np.asarray(best.term_vars["phys"])
    assert q.shape == (12,)
    assert np.all(q >= np.asarray(term.lower) - 1e-6) and np.all(q <= np.asarray(term.upper) + 1e-6)
    d = float(np.dot(best.normal, best.point))
    assert np.isclose(best.energies["phys"], e_phys(np.asarray(best.normal), d, q), atol=1e-6)
    v_start = np.asarray(term.start)
    assert best.energies["phys"] <= e_phys(np.asarray(best.normal), d, v_start) + 1e-9  # postures improved f


@pytest.mark.slow
def test_precise_objective_gains_the_ephys_term(hands):
    import casadi as ca

    from p2popt.learn.phys import precise_phys_term
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem

    hand = hands("xhand")
    obj = load_object("cube-20mm")
    sur = _small_surrogate(8)
    n = np.array([-0.39, -0.42, 0.82])
    n /= np.linalg.norm(n)
    term = precise_phys_term(sur, hand, obj, n, 0.032, weight=0.5)
    plain = PreciseGraspProblem(hand, obj)
    with_term = PreciseGraspProblem(hand, obj, terms=[term])
    f0 = ca.Function("f", [plain.nlp.x, plain.nlp.p], [plain.nlp.f])
    f1 = ca.Function("f", [with_term.nlp.x, with_term.nlp.p], [with_term.nlp.f])
    rng = np.random.default_rng(0)
    z = sur.encode(obj)
    for _ in range(3):
        lo, hi = hand.lower[plain.var_idx], hand.upper[plain.var_idx]
        x = np.concatenate([rng.normal(size=6) * 0.01, rng.uniform(lo, hi)])
        p = rng.normal(size=plain.np)
        diff = float(f1(x, p)) - float(f0(x, p))
        assert np.isclose(diff, -0.5 * sur.probability(z, n, 0.032, x[6:])[0], atol=1e-9)
    g = with_term.solve_start(0)
    assert g.solve_time > 0 and len(g.q) == hand.nq_fingers


@pytest.mark.slow
def test_training_on_a_tiny_dataset_beats_a_constant_predictor_on_held_out_objects(root):
    """120 records of ``p2popt design dataset`` (3 planes x 10 objects x 4 starts); two objects are held
    out (a sphere that always held and a thin rod that mostly failed): the surrogate never saw them.
    """
    from p2popt.learn.phys import fit_phys
    from p2popt.learn.train import TrainSettings

    pytest.importorskip("torch")
    s = TrainSettings(epochs=40, activation="silu", batch=64, encoder_sizes=(32, 64))
    sur, rep = fit_phys(root / "tests/data/phys_tiny", settings=s, n_points=64, train_clouds=2,
                        test_objects=["sphere-25mm", "cylinder-8x70mm"])
    t = rep["test"]
    assert rep["test_records"] == 24 and rep["train_records"] == 96
    assert t["log_loss"] < t["constant"]["log_loss"] and t["brier"] < t["constant"]["brier"]
    assert t["roc_auc"] > 0.6
    assert len(rep["loss_curve"]) == len(rep["val_loss_curve"]) == 40 and rep["loss_curve"][-1] < rep["loss_curve"][0]
    assert sur.model.meta["dataset"]["test_objects"] == ["sphere-25mm", "cylinder-8x70mm"]
    assert sum(b["count"] for b in t["calibration"]) == 24


def test_roc_auc_and_calibration_on_known_cases():
    from p2popt.learn.phys import calibration, roc_auc

    assert roc_auc([0, 0, 1, 1], [0.1, 0.2, 0.8, 0.9]) == 1.0
    assert roc_auc([0, 0, 1, 1], [0.9, 0.8, 0.2, 0.1]) == 0.0
    assert roc_auc([0, 1, 0, 1], [0.5, 0.5, 0.5, 0.5]) == 0.5
    assert roc_auc([0, 1, 1], [0.2, 0.1, 0.3]) == 0.5
    assert np.isnan(roc_auc([1, 1], [0.2, 0.3]))
    cal = calibration([0, 1, 1, 0], [0.05, 0.95, 1.0, 0.5], bins=2)
    assert [b["count"] for b in cal] == [1, 3] and cal[1]["observed"] == pytest.approx(2 / 3)


@pytest.mark.slow
def test_phys_commands_refuse_bad_input_with_one_line(tmp_path, capsys):
    cases = [
        (["solve", "precise", "--object", "cube-20mm", "--phys", "builtin"], "--phys needs --design"),
        (["design", "plane", "--phys", str(tmp_path / "none.npz"), "--objects", "cube-20mm"], "does not exist"),
        (["design", "plane", "--objects", "cube-20mm"], "--objects needs --phys"),
        (["learn", "phys", str(tmp_path), "--out", str(tmp_path / "p.npz")], "not a design dataset"),
        (["design", "dataset", "--objects", "no-such-object", "--out", str(tmp_path / "d")], "no-such-object"),
    ]
    for args, msg in cases:
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, err


def test_the_shipped_surrogate_reproduces_its_held_out_roc_auc():
    """The builtin XHand surrogate, scored with NumPy inference on the held-out records of its shipped data
    manifest, gives the ROC-AUC its training report printed (>= 0.8), on objects it never trained on.
    """
    from importlib import resources

    from p2popt.learn.phys import load_phys, roc_auc
    from p2popt.objects import load_object

    sur = load_phys("builtin", "xhand")
    data = resources.files("p2popt.learn") / "data"
    manifest = json.loads((data / "phys_xhand.data.json").read_text())
    report = json.loads((data / "phys_xhand.report.json").read_text())
    meta = sur.model.meta["dataset"]
    assert meta["records"] == len(manifest["records"]) == report["records"] == 360
    test = set(meta["test_objects"])
    assert test and not test & set(meta["train_objects"])
    held_out = [r for r in manifest["records"] if r["object"] in test]
    z = {o: sur.encode(load_object(o, table=True)) for o in test}
    p = np.concatenate([sur.probability(z[r["object"]], r["normal"], r["offset"], r["q_ti"]) for r in held_out])
    auc = roc_auc([r["held"] for r in held_out], p)
    assert auc == pytest.approx(report["test"]["roc_auc"], abs=1e-9) and auc >= 0.8
    assert sur.model.n_extra == 10 and [w.shape[1] for w, _ in sur.model.head] == [256, 128, 1]
