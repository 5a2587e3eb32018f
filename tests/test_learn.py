"""Learned parts: PointNet + MLP inference (NumPy, CasADi) against PyTorch, the pose- and order-invariant
encoding, training on a tiny set, physics labels, the switcher and its commands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from p2popt.cli import main
from p2popt.errors import BadInputError
from p2popt.learn.dataset import ObjectLabel, _label
from p2popt.learn.encoding import canonical_frame, canonicalise, object_cloud
from p2popt.learn.model import PointNetMLP, sigmoid
from p2popt.learn.objects import object_set
from p2popt.learn.switcher import evaluate, split_objects
from p2popt.objects import load_object

torch = pytest.importorskip("torch")
from p2popt.learn.train import TorchPointNetMLP, TrainSettings, from_numpy, to_numpy, train_binary  # noqa: E402


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def _pose(rng) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _random_rotation(rng)
    t[:3, 3] = rng.uniform(-0.2, 0.2, 3)
    return t


# ---------------------------------------------------------------------- inference == PyTorch
@pytest.mark.slow
@pytest.mark.parametrize("activation,n_extra", [("relu", 0), ("silu", 5), ("tanh", 2), ("softplus", 3)])
def test_numpy_inference_equals_torch(activation, n_extra):
    torch.manual_seed(1)
    net = TorchPointNetMLP((32, 64, 128), (256, 128), n_extra, 2, activation)
    rng = np.random.default_rng(0)
    clouds = rng.normal(size=(6, 200, 3))
    extra = rng.normal(size=(6, n_extra))
    mean, std = rng.normal(size=n_extra), rng.uniform(0.5, 2.0, n_extra)
    model = to_numpy(net, mean, std)
    with torch.no_grad():
        x = torch.from_numpy(clouds).float()
        u = torch.from_numpy((extra - mean) / std).float()
        ref32 = net(x, u).numpy()
        ref64 = net.double()(torch.from_numpy(clouds), torch.from_numpy((extra - mean) / std)).numpy()
    ours = model(clouds, extra)
    assert ours.shape == (6, 2)
    assert np.max(np.abs(ours - ref64)) < 1e-9
    assert np.max(np.abs(ours - ref32)) < 1e-5 * max(1.0, np.max(np.abs(ref32)))
    assert np.max(np.abs(sigmoid(ours) - sigmoid(ref32))) < 1e-6
    # single cloud == batch row; saved and loaded == in memory
    np.testing.assert_allclose(model(clouds[2], extra[2]), ours[2], atol=1e-12)


def test_from_numpy_rebuilds_the_torch_module():
    torch.manual_seed(5)
    net = TorchPointNetMLP((8, 16), (256, 128), 3, 1, "silu")
    model = to_numpy(net)
    back = from_numpy(model)
    x, u = torch.randn(2, 40, 3, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64)
    with torch.no_grad():
        np.testing.assert_allclose(back(x, u).numpy(), net.double()(x, u).numpy(), atol=1e-12)


@pytest.mark.slow
def test_casadi_head_equals_torch_and_its_gradient(tmp_path):
    import casadi as ca

    torch.manual_seed(2)
    net = TorchPointNetMLP((16, 32), (256, 128), 4, 1, "silu").double()
    model = to_numpy(net, np.zeros(4), np.full(4, 0.5))
    cloud = np.random.default_rng(3).normal(size=(100, 3))
    feat = model.encode(cloud)
    u = ca.SX.sym("u", 4)
    expr = model.casadi_head(feat, u)
    f = ca.Function("f", [u], [expr, ca.jacobian(expr, u)])
    for val in np.random.default_rng(4).normal(size=(5, 4)):
        ut = torch.tensor(val / 0.5, requires_grad=True)
        out = net(torch.from_numpy(cloud)[None], ut[None])[0, 0]
        out.backward()
        value, jac = f(val)
        assert abs(float(value) - float(out.detach())) < 1e-9
        np.testing.assert_allclose(np.asarray(jac).ravel(), ut.grad.numpy() / 0.5, atol=1e-9)


def test_save_load_roundtrip_and_bad_files(tmp_path):
    torch.manual_seed(0)
    model = to_numpy(TorchPointNetMLP((8, 16), (256, 128), 0, 1, "relu"), meta={"kind": "test", "n": 3})
    path = model.save(tmp_path / "m.npz")
    back = PointNetMLP.load(path)
    cloud = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_array_equal(back(cloud), model(cloud))
    assert back.meta == {"kind": "test", "n": 3} and back.activation == "relu"
    with pytest.raises(BadInputError, match="does not exist"):
        PointNetMLP.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(BadInputError, match="not a model"):
        PointNetMLP.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(BadInputError, match="not a p2popt PointNet"):
        PointNetMLP.load(tmp_path / "other.npz")


# ---------------------------------------------------------------------- encoding invariance
def test_encoding_is_invariant_to_point_order():
    torch.manual_seed(0)
    model = to_numpy(TorchPointNetMLP())
    cloud = object_cloud(load_object("box-20x35x60mm"), 512, 0)
    perm = np.random.default_rng(1).permutation(len(cloud))
    np.testing.assert_allclose(model.encode(cloud[perm]), model.encode(cloud), atol=0, rtol=0)
    np.testing.assert_allclose(model(cloud[perm]), model(cloud), atol=1e-12)
    # the canonicalisation does not depend on the order either
    np.testing.assert_allclose(canonicalise(cloud[perm]), canonicalise(cloud)[perm], atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(
    "spec", ["box-20x35x60mm", "cylinder-12x90mm", "nut-14x8x7.5mm", "nut.obj", "sphere-40mm", "cube-30mm"]
)
def test_canonical_cloud_is_invariant_to_object_pose(spec, root):
    """The same surface samples of the object in another pose give the same canonical cloud, so any
    model output is pose-independent (distinct principal axes; symmetric objects are covered by the
    sign-flip augmentation)."""
    if spec.endswith(".obj"):
        spec = str(root / "examples/objects" / spec)
    torch.manual_seed(0)
    model = to_numpy(TorchPointNetMLP())
    rng = np.random.default_rng(7)
    ref = object_cloud(load_object(spec), 512, 3)
    for _ in range(3):
        posed = load_object(spec, pose=_pose(rng))
        cloud = object_cloud(posed, 512, 3)
        np.testing.assert_allclose(cloud, ref, atol=1e-9)
        np.testing.assert_allclose(model(cloud), model(ref), atol=1e-9)


def test_canonical_frame_is_a_rotation_and_moves_with_the_points():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3)) * [3.0, 2.0, 1.0] + rng.exponential(size=(300, 3))
    c, e = canonical_frame(pts)
    np.testing.assert_allclose(e.T @ e, np.eye(3), atol=1e-12)
    assert np.linalg.det(e) == pytest.approx(1.0)
    t = _pose(rng)
    c2, e2 = canonical_frame(pts @ t[:3, :3].T + t[:3, 3])
    np.testing.assert_allclose(c2, t[:3, :3] @ c + t[:3, 3], atol=1e-12)
    np.testing.assert_allclose(e2, t[:3, :3] @ e, atol=1e-9)
    with pytest.raises(BadInputError, match=r"\(n, 3\)"):
        canonical_frame(np.zeros((2, 3)))


def test_encoding_keeps_absolute_size():
    small = object_cloud(load_object("sphere-20mm"), 256, 0)
    large = object_cloud(load_object("sphere-80mm"), 256, 0)
    assert np.linalg.norm(large, axis=1).mean() == pytest.approx(4 * np.linalg.norm(small, axis=1).mean(), rel=1e-2)


# ---------------------------------------------------------------------- training
@pytest.mark.slow
def test_training_on_a_tiny_set_runs_in_seconds_and_fits_it():
    """Eight objects, 30 epochs of the full-size network (seconds): thin plates (1) vs spheres (0)."""
    specs = ["box-60x50x4mm", "box-90x40x6mm", "box-70x70x3mm", "box-50x80x5mm",
             "sphere-40mm", "sphere-60mm", "sphere-50mm", "sphere-70mm"]
    y = np.array([1, 1, 1, 1, 0, 0, 0, 0], dtype=float)
    clouds = np.stack([[object_cloud(load_object(s), 64, k) for k in range(2)] for s in specs])
    model, losses = train_binary(clouds, y, settings=TrainSettings(epochs=30, batch=8, lr=3e-3))
    assert len(losses) == 30 and losses[-1] < 0.5 * losses[0]
    p = sigmoid(model(clouds[:, 0])[:, 0])
    assert np.all((p >= 0.5) == (y == 1))


@pytest.mark.slow
def test_training_is_deterministic_with_its_seed():
    clouds = np.random.default_rng(0).normal(size=(4, 2, 64, 3))
    y = np.array([0.0, 1.0, 0.0, 1.0])
    a, la = train_binary(clouds, y, settings=TrainSettings(epochs=3, batch=2, seed=4))
    b, lb = train_binary(clouds, y, settings=TrainSettings(epochs=3, batch=2, seed=4))
    assert la == lb
    np.testing.assert_array_equal(a(clouds[:, 0]), b(clouds[:, 0]))


def test_train_binary_rejects_bad_shapes():
    with pytest.raises(BadInputError, match=r"\(m, r, n, 3\)"):
        train_binary(np.zeros((3, 10, 3)), np.zeros(3))
    with pytest.raises(BadInputError, match="one object index per target"):
        train_binary(np.zeros((3, 1, 10, 3)), np.zeros(4))


def test_training_with_extra_inputs_shared_clouds():
    """Samples sharing object clouds with per-sample extra inputs (the surrogate's setting): the target
    depends on the extra input only, and the trained model separates it; the export standardises it."""
    rng = np.random.default_rng(0)
    clouds = rng.normal(size=(3, 1, 64, 3))
    u = rng.normal(size=(60, 2)) * [0.01, 5.0] + [0.3, -2.0]
    y = (u[:, 0] > 0.3).astype(float)
    settings = TrainSettings(epochs=60, batch=30, lr=3e-3, encoder_sizes=(16, 32), head_sizes=(64, 32))
    model, losses = train_binary(clouds, y, settings=settings, extra=u, cloud_index=np.arange(60) % 3)
    assert model.n_extra == 2
    np.testing.assert_allclose(model.extra_mean, u.mean(axis=0))
    logits = np.array([model(clouds[i % 3, 0], u[i])[0] for i in range(60)])
    assert np.mean((logits > 0) == (y == 1)) >= 0.9 and losses[-1] < losses[0]


# ---------------------------------------------------------------------- labels, split, evaluation
def test_labels_from_rates():
    assert _label(0.5, 0.25) == "precise" and _label(0.0, 1 / 6) == "power"
    assert _label(0.5, 0.5) == "tie" and _label(0.0, 0.0) == "all-fail"


def _lab(name, fam, p, w):
    return ObjectLabel(name, fam, p, w, 6, _label(p, w))


def test_evaluate_counts_confusion_and_success_rate():
    labs = [_lab("a", "box", 1.0, 0.0), _lab("b", "box", 0.0, 0.5), _lab("c", "box", 0.5, 0.5), _lab("d", "box", 0, 0)]
    e = evaluate(labs, ["precise", "precise", "power", "power"])
    assert e.decisive == 2 and e.accuracy == 0.5
    assert e.confusion == {"precise": {"precise": 1, "power": 0}, "power": {"precise": 1, "power": 0}}
    assert e.success_rate == pytest.approx((1.0 + 0.0 + 0.5 + 0.0) / 4)
    assert e.oracle_rate == pytest.approx((1.0 + 0.5 + 0.5) / 4)


def test_split_is_by_object_and_stratified():
    labs = [_lab(f"{f}{i}", f, 0.5, 0.0) for f in ("box", "rod", "nut") for i in range(8)]
    train, test = split_objects(labs, 0.25, seed=3)
    assert {x.object for x in train}.isdisjoint({x.object for x in test})
    assert len(train) + len(test) == len(labs)
    for f in ("box", "rod", "nut"):
        assert sum(x.family == f for x in test) == 2
    assert split_objects(labs, 0.25, seed=3) == (train, test)


@pytest.mark.slow
def test_object_set_is_deterministic_distinct_and_loadable():
    objs = object_set(3, seed=5)
    assert objs == object_set(3, seed=5) and objs != object_set(3, seed=6)
    assert [f for f, _ in objs] == [f for _ in range(3) for f in ("box", "cylinder", "sphere", "plate", "rod", "nut")]
    assert [n for f, n in objs if f == "box"] == [n for f, n in object_set(5, seed=5) if f == "box"][:3]
    assert len({n for _, n in objs}) == len(objs)
    for fam, name in objs:
        obj = load_object(name)
        if fam == "plate":
            assert obj.min_width <= 0.0101
        if fam == "rod":
            assert obj.min_width <= 0.0141 and obj.max_extent >= 0.0599
    with pytest.raises(BadInputError, match="valid families"):
        object_set(2, families=["blob"])


def test_nut_family_matches_the_m4_nut():
    a, b = load_object("nut-7x3.2x4.1mm"), load_object("m4-nut")
    np.testing.assert_allclose(a.mesh.vertices, b.mesh.vertices, atol=1e-15)
    from p2popt.errors import MeshError

    with pytest.raises(MeshError, match="narrower"):
        load_object("nut-7x3x8mm")


# ---------------------------------------------------------------------- the switcher and its commands
def _switcher_file(tmp_path, hand="xhand"):
    from p2popt.learn.switcher import Switcher

    torch.manual_seed(0)
    sw = Switcher(to_numpy(TorchPointNetMLP()), hand)
    return sw, sw.save(tmp_path / f"sw_{hand}.npz")


@pytest.mark.slow
def test_switcher_file_roundtrip_and_choice(tmp_path, hands):
    from p2popt.learn.switcher import choose, load_switcher

    sw, path = _switcher_file(tmp_path)
    back = load_switcher(path)
    obj = load_object("box-30x20x15mm")
    assert back.hand == "xhand" and back.n_points == sw.n_points
    p = back.probability(obj)
    assert p == pytest.approx(sw.probability(obj), abs=1e-12) and 0.0 <= p <= 1.0
    ch = choose(obj, hands("xhand"), back)
    assert ch.source == "learned" and ch.mode == ("precise" if p >= 0.5 else "power")
    assert ch.probability == pytest.approx(max(p, 1 - p)) and ch.rule["mode"] in ("precise", "power")
    other = choose(obj, hands("allegro"), back)  # trained for another hand: the rule decides
    assert other.source == "rule" and other.probability is None and "trained for xhand" in other.reason
    model_only = to_numpy(TorchPointNetMLP()).save(tmp_path / "plain.npz")
    with pytest.raises(BadInputError, match="not a power/precision switcher"):
        load_switcher(model_only)


@pytest.mark.slow
def test_classify_learned_cli(tmp_path, capsys):
    sw, path = _switcher_file(tmp_path)
    p = sw.probability(load_object("sphere-35mm"))
    assert main(["classify", "--object", "sphere-35mm", "--learned", str(path)]) == 0
    first = capsys.readouterr().out.splitlines()[0].split()
    mode = "precise" if p >= 0.5 else "power"
    assert first[0] == mode and float(first[1]) == pytest.approx(max(p, 1 - p), abs=1e-3)
    assert main(["classify", "--object", "sphere-35mm", "--learned", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["mode"] == mode and d["source"] == "learned" and d["p_precise"] == pytest.approx(p)
    assert d["rule"]["mode"] in ("precise", "power") and "min_width" in d["rule"]
    assert main(["classify", "--object", "sphere-35mm", "--learned", str(tmp_path / "none.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_batch_auto_needs_exactly_one_of_problem_and_auto(tmp_path, capsys):
    assert main(["batch", "--objects", "sphere-30mm", "--out", str(tmp_path / "b")]) == 2
    assert main(["batch", "precise", "--auto", "--objects", "sphere-30mm", "--out", str(tmp_path / "b")]) == 2
    assert "either PROBLEM" in capsys.readouterr().err


@pytest.fixture(scope="module")
def nut_dataset(tmp_path_factory, root):
    """A real one-object label dataset: the M4 nut mesh, precise and power with 2 starts, validated."""
    import shutil

    base = tmp_path_factory.mktemp("learn")
    meshes = base / "meshes"
    meshes.mkdir()
    shutil.copy(root / "examples/objects/nut.obj", meshes / "nut.obj")
    out = base / "data"
    args = ["learn", "dataset", "--per-family", "0", "--objects-dir", str(meshes), "--starts", "2", "--out", str(out)]
    assert main(args) == 0
    return out, args


@pytest.mark.slow
def test_learn_dataset_labels_and_resumes(nut_dataset, capsys):
    from p2popt.learn.dataset import read_labels

    out, args = nut_dataset
    labels, desc = read_labels(out, "xhand")
    assert [lab.object for lab in labels] == [desc["objects"][0]["object"]] and labels[0].family == "mesh"
    lab = labels[0]
    assert lab.starts == 2 and lab.label == _label(lab.precise, lab.power)
    assert desc["validator"]["protocol"] == "free" and desc["validator"]["mass"] == desc["jobs"]["mass"] > 0
    assert desc["validator"]["params"]["force_per_kg"] > 0 and desc["jobs"]["starts"] == 2
    for problem in ("precise", "power"):
        d = json.loads((out / problem / "xhand" / "nut" / "seed0.json").read_text())
        assert len(d["grasps"]) == 2 and d["extra"]["batch"]["job"]["validate"]
        held = sum(g["valid"] for g in d["grasps"])
        assert held == round(2 * (lab.precise if problem == "precise" else lab.power))
    capsys.readouterr()
    assert main(args) == 0  # a rerun resumes: every job is already complete
    assert "learn dataset: 0/0 jobs, 2 skipped, done in" in capsys.readouterr().err
    lines = (out / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == 2  # nothing was run again
    with pytest.raises(BadInputError, match="hand 'xhand', not 'allegro'"):
        read_labels(out, "allegro")


@pytest.mark.slow
def test_learn_switcher_trains_and_drives_classify_and_batch_auto(nut_dataset, tmp_path, capsys):
    from p2popt.learn.dataset import read_labels
    from p2popt.learn.switcher import load_switcher

    out, _ = nut_dataset
    labels, _ = read_labels(out, "xhand")
    npz = tmp_path / "sw.npz"
    args = ["learn", "switcher", str(out), "--out", str(npz), "--epochs", "5", "--test-fraction", "0"]
    if not labels[0].decisive:  # nothing to learn from: a clear error, exit 2
        assert main(args) == 2 and "no training object" in capsys.readouterr().err
        return
    assert main([*args, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["fit_on"] == 1 and rep["train_eval"]["learned"]["objects"] == 1
    sw = load_switcher(npz)
    assert sw.hand == "xhand" and sw.model.meta["summary"]["labels"] == 1
    assert main(["classify", "--object", str(out.parent / "meshes" / "nut.obj"), "--learned", str(npz), "--json"]) == 0
    choice = json.loads(capsys.readouterr().out)["mode"]
    batch_out = tmp_path / "b"
    assert main(["batch", "--auto", "--learned", str(npz), "--objects", "m4-nut", "--starts", "1",
                 "--no-trajectories", "--workers", "1", "--out", str(batch_out)]) in (0, 1)
    cap = capsys.readouterr()
    text = cap.out + cap.err
    mode = load_switcher(npz).probability(load_object("m4-nut")) >= 0.5
    chosen = "precise" if mode else "power"
    assert f"auto: xhand / m4-nut: {chosen} (learned" in text
    assert (batch_out / chosen / "xhand" / "m4-nut" / "seed0.json").is_file()
    assert choice in ("precise", "power")
    assert main(["learn", "evaluate", str(out), "--learned", str(npz), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)["eval"]
    assert ev["learned"]["objects"] == 1 and ev["learned"]["accuracy"] == rep["train_eval"]["learned"]["accuracy"]
    assert ev["rule"]["success_rate"] == rep["train_eval"]["rule"]["success_rate"]


@pytest.mark.slow
def test_solve_auto_solves_the_chosen_problem(tmp_path, capsys):
    sw, path = _switcher_file(tmp_path)
    mode = "precise" if sw.probability(load_object("m4-nut")) >= 0.5 else "power"
    out = tmp_path / "r.json"
    code = main(["solve", "auto", "--object", "m4-nut", "--learned", str(path), "--starts", "1", "--out", str(out)])
    assert code in (0, 1)
    cap = capsys.readouterr()
    assert f"auto: {mode}" in cap.out + cap.err
    assert json.loads(out.read_text())["problem"] == mode
    code = main(["solve", "auto", "--object", "m4-nut", "--learned", "rule", "--starts", "1", "--out", str(out)])
    assert json.loads(out.read_text())["problem"] == "precise"  # the rule: a small object that fits the pinch
    assert main(["solve", "auto", "--object", "m4-nut", "--learned", str(tmp_path / "no.npz")]) == 2


def test_builtin_without_a_shipped_switcher_falls_back_to_the_rule(capsys):
    assert main(["classify", "--object", "m4-nut", "--hand", "inspire", "--learned", "builtin", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["source"] == "rule" and d["probability"] is None
    assert "no built-in switcher for hand 'inspire'" in d["reason"]


def test_shipped_xhand_switcher_equals_torch_and_records_its_data(capsys):
    """The shipped switcher: NumPy inference equals its PyTorch twin to 1e-6; its manifest names the
    data and validator; on its held-out objects it beat the rule on simulated success rate."""
    from p2popt.learn.switcher import builtin_switcher_path, load_switcher

    sw = load_switcher("builtin", "xhand")
    meta = sw.model.meta
    assert sw.hand == "xhand" and meta["kind"] == "switcher"
    assert meta["validator"]["protocol"] == "free" and meta["validator"]["mass"] == 0.03
    assert meta["jobs"]["starts"] == 6 and meta["train"]["head_sizes"] == [256, 128]
    s = meta["summary"]
    assert s["labels"] >= 20 and s["test"]["learned"]["success_rate"] > s["test"]["rule"]["success_rate"]
    assert s["cv"]["learned"]["success_rate"] > s["cv"]["rule"]["success_rate"]
    labels = json.loads(builtin_switcher_path("xhand").with_suffix(".labels.json").read_text())
    assert labels["hand"] == "xhand" and len(labels["objects"]) >= s["labels"]
    net = from_numpy(sw.model)
    for spec in ("m4-nut", "sphere-35mm", "box-40x130x8.5mm"):
        cloud = object_cloud(load_object(spec), sw.n_points, 0)
        with torch.no_grad():
            ref = torch.sigmoid(net(torch.from_numpy(cloud)[None])).item()
        assert abs(sw.probability(load_object(spec)) - ref) < 1e-6
    assert main(["classify", "--object", "m4-nut", "--learned", "builtin", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["source"] == "learned" and d["switcher"].endswith("switcher_xhand.npz")
