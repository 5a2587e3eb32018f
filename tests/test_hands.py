"""Hand loading: built-ins, user URDF + YAML, clear errors; result records round-trip."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import yaml

from p2popt.errors import BadInputError, FrameNotFoundError, HandError
from p2popt.hands import load_hand
from p2popt.results import SolveResult, pose_matrix, quat_wxyz_from_matrix


@pytest.mark.slow
@pytest.mark.parametrize(("name", "nq"), [("xhand", 12), ("inspire", 6), ("allegro", 16)])
def test_builtin_hands(hands, name, nq):
    h = hands(name)
    assert h.nq_fingers == nq and len(h.joint_names) == nq
    assert h.model.joints[1].shortname() == "JointModelFreeFlyer"
    assert {"thumb", "index"} <= set(h.fingers)
    for f in h.fingers.values():
        assert np.all(f.q_indices < nq)
    assert set(h.thumb.q_indices).isdisjoint(h.index.q_indices)
    assert np.all(h.lower < h.upper)
    for p in ("open", "pinch", "tucked"):
        q = h.posture(p)
        assert np.all(q >= h.lower) and np.all(q <= h.upper)
    assert {s.finger for s in h.shapes} >= {"palm", "thumb", "index"}


def test_allegro_comes_from_example_robot_data(hands):
    h = hands("allegro")
    assert "example-robot-data" in str(h.urdf_path)
    assert any(s.kind == "sphere" for s in h.shapes) and any(s.kind == "box" for s in h.shapes)


def test_q_model_and_pose_conventions(hands):
    h = hands("xhand")
    rng = np.random.default_rng(0)
    R = pin.Quaternion(*rng.normal(size=4)).normalized().toRotationMatrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.1, -0.2, 0.3]
    q = h.q_model(T, h.posture("open"))
    data = h.model.createData()
    pin.framesForwardKinematics(h.model, data, q)
    wrist = data.oMf[h.frame_id(h.wrist_frame)]
    assert np.allclose(wrist.homogeneous, T, atol=1e-12)
    wxyz = quat_wxyz_from_matrix(R)
    assert np.allclose(pose_matrix(T[:3, 3], wxyz), T, atol=1e-12)
    assert np.allclose(q[3:7], np.r_[wxyz[1:], wxyz[0]] * np.sign(q[6] * wxyz[0]), atol=1e-12)  # xyzw inside


@pytest.mark.slow
def test_user_urdf_and_config_errors(tmp_path, root):
    urdf = root / "p2popt/hands/data/xhand/xhand_right.urdf"
    cfg = yaml.safe_load((root / "p2popt/hands/data/xhand/xhand.yaml").read_text())
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(cfg))
    h = load_hand(str(urdf), good)
    assert h.nq_fingers == 12 and h.name == "xhand"

    def write(mod):
        c = yaml.safe_load(good.read_text())
        mod(c)
        p = tmp_path / "bad.yaml"
        p.write_text(yaml.safe_dump(c))
        return p

    with pytest.raises(FrameNotFoundError, match="right_hand_thumb_rota_link2"):
        load_hand(str(urdf), write(lambda c: c["fingers"]["thumb"].update(tip_link="thumb_tip_typo")))
    with pytest.raises(FrameNotFoundError, match="right_hand_index_joint1"):
        load_hand(str(urdf), write(lambda c: c["fingers"]["index"]["joints"].append("index_joint9")))
    with pytest.raises(HandError, match="wrist_frame"):
        load_hand(str(urdf), write(lambda c: c.pop("wrist_frame")))
    with pytest.raises(HandError, match="thumb"):
        load_hand(str(urdf), write(lambda c: c["fingers"].pop("thumb")))
    with pytest.raises(HandError, match="pad"):
        load_hand(str(urdf), write(lambda c: c["fingers"]["index"].update(pads=[])))
    with pytest.raises(HandError, match="does not exist"):
        load_hand(str(tmp_path / "nope.urdf"), good)
    (tmp_path / "broken.yaml").write_text("fingers: [unclosed")
    with pytest.raises(HandError, match="YAML"):
        load_hand(str(urdf), tmp_path / "broken.yaml")
    (tmp_path / "junk.urdf").write_text("<robot><link name='a'/><joint")
    with pytest.raises(HandError):
        load_hand(str(tmp_path / "junk.urdf"), good)


@pytest.mark.slow
def test_result_roundtrip_and_malformed(tmp_path, hands):
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings

    res = PreciseGraspProblem(hands("xhand"), load_object("m4-nut"), PreciseSettings(rounds=1)).solve(1, seed=0)
    path = res.save(tmp_path / "r.json")
    back = SolveResult.load(path)
    assert back.grasps[0].q == pytest.approx(res.grasps[0].q)
    assert back.grasps[0].metrics == res.grasps[0].metrics
    assert back.joint_names == res.joint_names
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(BadInputError, match="not valid JSON"):
        SolveResult.load(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"a": 1}')
    with pytest.raises(BadInputError, match="not a p2popt result"):
        SolveResult.load(tmp_path / "other.json")
    d = res.to_dict()
    d["grasps"][0]["q"][0] = None
    with pytest.raises(BadInputError, match="malformed"):
        SolveResult.from_dict(d)
    with pytest.raises(BadInputError, match="does not exist"):
        SolveResult.load(tmp_path / "missing.json")


@pytest.mark.slow
def test_urdf_finds_its_sibling_yaml(tmp_path, root):
    """A URDF with a same-named YAML beside it (as `design plane` writes for covers) needs no --hand-config;
    without one a configuration is drafted."""
    src = root / "p2popt/hands/data/xhand"
    (tmp_path / "myhand.urdf").symlink_to(src / "xhand_right.urdf")
    (tmp_path / "meshes").symlink_to(src / "meshes")
    with pytest.warns(UserWarning, match="drafted"):  # no configuration at all: a drafted one
        drafted = load_hand(str(tmp_path / "myhand.urdf"))
    assert drafted.thumb.tip_link == "right_hand_thumb_rota_link2" and drafted.nq_fingers == 12
    (tmp_path / "myhand.yaml").write_text((src / "xhand.yaml").read_text())
    assert load_hand(str(tmp_path / "myhand.urdf")).nq_fingers == 12


def test_resolve_mesh_uri_forms(tmp_path):
    from p2popt.hands import resolve_mesh_uri

    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    mesh = tmp_path / "pkg" / "meshes" / "a.stl"
    mesh.write_text("solid a\nendsolid a\n")
    urdf_dir = tmp_path / "pkg" / "urdf"
    urdf_dir.mkdir()
    assert resolve_mesh_uri("package://pkg/meshes/a.stl", urdf_dir, (tmp_path,)) == mesh.resolve()
    # package folder given as the package itself: the package name is dropped
    assert resolve_mesh_uri("package://pkg/meshes/a.stl", urdf_dir, (tmp_path / "pkg",)) == mesh.resolve()
    assert resolve_mesh_uri(f"file://{mesh}", urdf_dir) == mesh.resolve()
    assert resolve_mesh_uri(str(mesh), urdf_dir) == mesh.resolve()
    assert resolve_mesh_uri("../meshes/a.stl", urdf_dir) == mesh.resolve()
    assert resolve_mesh_uri("package://pkg/meshes/missing.stl", urdf_dir, (tmp_path,)) is None
    assert resolve_mesh_uri("missing.stl", urdf_dir) is None


def test_hulls_come_from_the_disk_cache_bit_for_bit_and_a_changed_input_is_computed(tmp_path, monkeypatch):
    """`hands.hulls.convex_hull`: the first call computes trimesh's hull and stores it, the next reads it
    (trimesh not called) with the same arrays; another input, another library version or a torn file
    computes it again; hands loaded with a cold and a warm cache have the same shapes bit for bit."""
    import trimesh

    import p2popt.hands.hulls as hulls

    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))
    v = np.random.default_rng(0).normal(size=(60, 3))
    want = trimesh.Trimesh(v).convex_hull
    hv, hf = hulls.convex_hull(v)
    assert np.array_equal(hv, want.vertices) and np.array_equal(hf, want.faces)
    files = sorted((tmp_path / "hulls").glob("*.npz"))
    assert len(files) == 1

    def no_trimesh(*a, **k):
        raise AssertionError("computed instead of read from the cache")

    with monkeypatch.context() as m:
        m.setattr(trimesh, "Trimesh", no_trimesh)
        cv, cf = hulls.convex_hull(v)
    assert np.array_equal(cv, hv) and np.array_equal(cf, hf) and cv.dtype == hv.dtype and cf.dtype == hf.dtype
    w = v.copy()
    w[0] *= 3.0  # a changed input: its own hull
    wv, _ = hulls.convex_hull(w)
    assert np.array_equal(wv, trimesh.Trimesh(w).convex_hull.vertices)
    assert len(list((tmp_path / "hulls").glob("*"))) == 2
    monkeypatch.setattr(trimesh, "__version__", "0.0-other")  # another library version: another key
    hulls.convex_hull(v)
    assert len(list((tmp_path / "hulls").glob("*.npz"))) == 3
    monkeypatch.undo()
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path))
    files[0].write_bytes(b"torn")
    tv, tf = hulls.convex_hull(v)
    assert np.array_equal(tv, hv) and np.array_equal(tf, hf) and files[0].stat().st_size > 4  # written again
    cold = load_hand("allegro")
    warm = load_hand("allegro")
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "other"))
    fresh = load_hand("allegro")
    for a, b, c in zip(cold.shapes, warm.shapes, fresh.shapes, strict=True):
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        assert np.array_equal(a.vertices, c.vertices) and np.array_equal(a.faces, c.faces)


def _shape_fields(hand):
    return [(s.name, s.link, s.frame_id, s.kind, s.finger, s.link_T_shape, s.size, s.vertices, s.faces)
            for s in hand.shapes]


def _same_shapes(a, b) -> bool:
    return all(
        x[:5] == y[:5] and all(np.array_equal(u, v) and u.dtype == v.dtype for u, v in zip(x[5:], y[5:], strict=True))
        for x, y in zip(_shape_fields(a), _shape_fields(b), strict=True)
    ) and len(a.shapes) == len(b.shapes)


def test_collision_shapes_come_from_the_disk_cache_bit_for_bit_and_a_changed_mesh_is_built(tmp_path, monkeypatch):
    """`hands.shape_cache`: a hand loaded with a warm cache skips Pinocchio's collision geometry and has
    the cold load's shapes bit for bit; a changed collision mesh or URDF builds them again."""
    import shutil

    import p2popt.hands.loader as loader

    src = loader.BUILTIN_HANDS["xhand"].parent
    hand_dir = tmp_path / "xhand"
    shutil.copytree(src, hand_dir)
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path / "cache"))
    cold = load_hand(hand_dir / "xhand.yaml")
    assert len(list((tmp_path / "cache" / "shapes").glob("*.npz"))) == 1
    with monkeypatch.context() as m:
        def no_geometry(*a, **k):
            raise AssertionError("built instead of read from the cache")

        m.setattr(loader.pin, "buildGeomFromUrdf", no_geometry)
        warm = load_hand(hand_dir / "xhand.yaml")
    assert _same_shapes(cold, warm)
    # a collision mesh moved by 1 mm: built again, and the shape moves with it
    mesh = sorted((hand_dir / "meshes").glob("finger_link2*.obj"))[0]
    lines = mesh.read_text().splitlines()
    moved = [f"v {float(p[1]) + 1e-3} {p[2]} {p[3]}" if (p := ln.split()) and p[0] == "v" else ln for ln in lines]
    mesh.write_text("\n".join(moved) + "\n")
    changed = load_hand(hand_dir / "xhand.yaml")
    assert len(list((tmp_path / "cache" / "shapes").glob("*.npz"))) == 2
    assert not _same_shapes(cold, changed)
    fresh_dir = tmp_path / "fresh"
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(fresh_dir))  # an empty cache builds the same shapes
    assert _same_shapes(changed, load_hand(hand_dir / "xhand.yaml"))
    (next((fresh_dir / "shapes").glob("*.npz"))).write_bytes(b"torn")  # a torn entry: built and written again
    assert _same_shapes(changed, load_hand(hand_dir / "xhand.yaml"))
    shutil.copytree(hand_dir, tmp_path / "elsewhere")  # the same files in another folder: the same entry
    with monkeypatch.context() as m:
        m.setattr(loader.pin, "buildGeomFromUrdf", no_geometry)
        assert _same_shapes(changed, load_hand(tmp_path / "elsewhere" / "xhand.yaml"))
    assert len(list((fresh_dir / "shapes").glob("*.npz"))) == 1
