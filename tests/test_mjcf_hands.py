"""MJCF hands and drafted hand configurations (``p2popt hand init``).

The MJCF inputs are written by MuJoCo itself at test time from p2popt's own URDFs (and the installed
example-robot-data Allegro URDF): ``MjModel.from_xml_string`` + ``mj_saveLastXML``, with
``fusestatic="false"`` so that the root link stays a body. ``tests/data/mjcf`` holds two hands
written for the project (a two-finger gripper and a five-finger hand) that exist only as MJCF.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from p2popt.cli import main
from p2popt.errors import HandError
from p2popt.hands import load_hand
from p2popt.hands.loader import resolve_mesh_uri
from p2popt.hands.mjcf import load_mjcf_spec, mjcf_to_urdf

DATA = Path(__file__).resolve().parent / "data" / "mjcf"
BUILTIN = ("xhand", "inspire", "allegro")


def write_mjcf(hand, out: Path, fusestatic: bool = False) -> Path:
    """The hand's URDF compiled by MuJoCo and saved back as MJCF (``mj_saveLastXML``)."""
    robot = ET.parse(hand.urdf_path).getroot()
    for block in robot.findall("mujoco"):
        robot.remove(block)
    block = ET.Element("mujoco")
    ET.SubElement(
        block, "compiler", balanceinertia="true", discardvisual="true", fusestatic=str(fusestatic).lower()
    )
    robot.insert(0, block)
    for mesh in robot.iter("mesh"):
        mesh.set("filename", str(resolve_mesh_uri(mesh.get("filename"), hand.urdf_path.parent, hand.package_dirs)))
    model = mujoco.MjModel.from_xml_string(ET.tostring(robot, encoding="unicode"))
    path = out / f"{hand.name}.xml"
    mujoco.mj_saveLastXML(str(path), model)
    return path


@pytest.fixture(scope="module")
def mjcf_dir(tmp_path_factory, hands):
    out = tmp_path_factory.mktemp("mjcf")
    for name in BUILTIN:
        write_mjcf(hands(name), out)
    return out


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("P2POPT_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "p2popt-cache"))


def _mujoco_poses(model: mujoco.MjModel, data: mujoco.MjData, root: int) -> dict[str, np.ndarray]:
    Tr = np.eye(4)
    Tr[:3, :3], Tr[:3, 3] = data.xmat[root].reshape(3, 3), data.xpos[root]
    out = {}
    for b in range(1, model.nbody):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = data.xmat[b].reshape(3, 3), data.xpos[b]
        out[model.body(b).name] = np.linalg.solve(Tr, T)
    return out


def assert_views_agree(hand, n: int = 25, seed: int = 0) -> float:
    """MuJoCo's kinematics of ``hand.mjcf_path`` vs Pinocchio's of the hand, every body, random q."""
    _, model = load_mjcf_spec(hand.mjcf_path)
    data = mujoco.MjData(model)
    root = model.body(hand.wrist_frame).id
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        q = rng.uniform(hand.lower, hand.upper)
        poses = hand.frame_poses(np.eye(4), q)
        pdata = hand.model.createData()
        pin.framesForwardKinematics(hand.model, pdata, hand.q_model(np.eye(4), q))
        data.qpos[:] = model.qpos0
        for j in range(2, hand.model.njoints):  # every joint value (mimic followers included)
            jid = model.joint(hand.model.names[j]).id
            qa = model.jnt_qposadr[jid]
            M = pdata.liMi[j]
            parent = hand.model.jointPlacements[j]
            rel = parent.inverse() * M
            if model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE:
                angle = pin.log3(rel.rotation)
                data.qpos[qa] = float(angle @ model.jnt_axis[jid])
            else:
                data.qpos[qa] = float(rel.translation @ model.jnt_axis[jid])
        mujoco.mj_kinematics(model, data)
        for name, T in _mujoco_poses(model, data, root).items():
            worst = max(worst, float(np.abs(T - poses[hand.frame_id(name)]).max()))
    assert worst < 1e-9, worst
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_hand_as_mjcf_equals_urdf(name, mjcf_dir, hands):
    """MuJoCo's MJCF of a built-in hand loads as the same hand (its hand-written YAML, same frames)."""
    import yaml

    from p2popt.hands.loader import BUILTIN_HANDS

    urdf_hand = hands(name)
    c = yaml.safe_load(BUILTIN_HANDS[name].read_text())
    c.pop("urdf")
    c["mjcf"] = str(mjcf_dir / f"{name}.xml")
    ypath = mjcf_dir / f"{name}_mjcf.yaml"
    ypath.write_text(yaml.safe_dump(c))
    h = load_hand(ypath)
    assert h.mjcf_path == (mjcf_dir / f"{name}.xml").resolve()
    assert h.joint_names == urdf_hand.joint_names
    np.testing.assert_allclose(h.lower, urdf_hand.lower, atol=1e-6)
    np.testing.assert_allclose(h.upper, urdf_hand.upper, atol=1e-6)
    assert sorted(s.kind for s in h.shapes) == sorted(s.kind for s in urdf_hand.shapes)
    rng = np.random.default_rng(1)
    common = [f.name for f in urdf_hand.model.frames if h.model.existFrame(f.name) and f.type == pin.FrameType.BODY]
    assert {f.tip_link for f in urdf_hand.fingers.values()} <= set(common)
    worst = 0.0
    for _ in range(20):
        q = rng.uniform(h.lower, h.upper)
        a, b = h.frame_poses(np.eye(4), q), urdf_hand.frame_poses(np.eye(4), q)
        for n in common:
            worst = max(worst, float(np.abs(a[h.frame_id(n)] - b[urdf_hand.frame_id(n)]).max()))
    # mj_saveLastXML prints 6 significant digits (body quaternions), hence micrometres, not 1e-12
    assert worst < 2e-6, worst
    for fn, f in urdf_hand.fingers.items():
        np.testing.assert_allclose(h.fingers[fn].pads, f.pads)
    assert_views_agree(h)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gripper2", "hand5"])
def test_project_mjcf_views_agree(name):
    """Anchored joints, two hinges in one body, a joint ref, ellipsoid/capsule geoms, joint equalities:
    MuJoCo and Pinocchio place every body identically (1e-9 m) on random configurations."""
    with pytest.warns(UserWarning, match="drafted"):
        h = load_hand(DATA / f"{name}.xml")
    assert h.mjcf_path == (DATA / f"{name}.xml").resolve()
    assert_views_agree(h, n=40)
    if name == "hand5":
        assert h.nq_fingers == 15  # 19 hinges, 4 distal joints coupled (mimic)
        assert {s.kind for s in h.shapes} == {"box", "convex"}


def test_pinocchio_mjcf_parser_falls_short_on_a_default_conversion(tmp_path, hands):
    """The motivating case: MuJoCo's default conversion of the XHand fuses the palm into the world;
    Pinocchio's MJCF parser then sees 3 of 12 joints, and p2popt says what to change."""
    path = write_mjcf(hands("xhand"), tmp_path, fusestatic=True)
    assert pin.buildModelFromMJCF(str(path)).njoints - 1 == 3
    with pytest.raises(HandError, match="fusestatic"):
        mjcf_to_urdf(path, tmp_path)


@pytest.mark.slow
def test_mjcf_actuator_gains_reach_the_simulator(hands):
    from p2popt.objects import load_object
    from p2popt.sim.scene import build_scene

    with pytest.warns(UserWarning):
        h = load_hand(DATA / "hand5.xml")
    scene = build_scene(h, load_object("m4-nut"))
    m = scene.model
    assert m.nu == h.nq_fingers
    for k, jn in enumerate(h.joint_names):
        assert m.actuator(k).name == f"act:{jn}"
        assert m.actuator_gainprm[k, 0] == pytest.approx(3.0)  # the MJCF's <position kp="3">
        assert m.actuator_forcerange[k].tolist() == [-3.0, 3.0]
        assert m.joint(jn).id == m.actuator_trnid[k, 0]
    g = m.geom("thumb_pad").id
    assert m.geom_friction[g, 0] == pytest.approx(1.0)  # the MJCF's friction, not the protocol's
    assert m.dof_armature[m.jnt_dofadr[m.joint("index_j1").id]] == pytest.approx(0.001)
    assert m.neq >= 4  # the couplings (plus the wrist weld)


# ------------------------------------------------------------------------------------ bad hand files
BAD = {
    "no_fingers": (
        "<mujoco><worldbody><body name='palm'><geom type='box' size='.02 .02 .02'/></body></worldbody></mujoco>",
        "no fingers",
    ),
    "one_finger": (
        "<mujoco><worldbody><body name='palm'><geom type='box' size='.02 .02 .02'/>"
        "<body name='f' pos='0 0 .03'><joint name='j' axis='0 1 0' range='0 1'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 .04' size='.008'/></body></body></worldbody></mujoco>",
        "only one finger",
    ),
    "tip_without_geometry": (
        "<mujoco><worldbody><body name='palm'><geom type='box' size='.02 .02 .02'/>"
        "<body name='a' pos='0 .02 .03'><joint name='ja' axis='1 0 0' range='0 1'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 .04' size='.008'/></body>"
        "<body name='b' pos='0 -.02 .03'><joint name='jb' axis='-1 0 0' range='0 1'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 .04' size='.008' contype='0' conaffinity='0'/></body>"
        "</body></worldbody></mujoco>",
        "no collision geometry on its tip",
    ),
    "free_joint_inside": (
        "<mujoco><worldbody><body name='palm'><geom type='box' size='.02 .02 .02'/>"
        "<body name='a' pos='0 .02 .03'><joint name='ja' axis='1 0 0' range='0 1'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 .04' size='.008'/></body>"
        "<body name='b' pos='0 -.02 .03'><freejoint name='loose'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 .04' size='.008'/></body>"
        "</body></worldbody></mujoco>",
        "free joint 'loose' inside the hand",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_hand_files_exit_2(case, tmp_path, capsys):
    text, message = BAD[case]
    path = tmp_path / f"{case}.xml"
    path.write_text(text)
    for argv in (
        ["hand", "init", str(path), "--out", str(tmp_path / "h.yaml")],
        ["solve", "precise", "--object", "m4-nut", "--hand", str(path), "--starts", "1"],
    ):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, err
        assert message in err and "Traceback" not in err
        assert len(err.strip().splitlines()) <= 3


@pytest.mark.slow
def test_drafted_configuration_is_drafted_once_per_model_content(tmp_path, monkeypatch):
    """A bare model is drafted once; the next load reads the cached draft; an edited model is drafted again."""
    from p2popt.hands import draft
    from p2popt.hands.loader import drafted_config

    calls = []
    real = draft.draft_config
    monkeypatch.setattr(draft, "draft_config", lambda path, **kw: calls.append(path) or real(path, **kw))
    model, cache = tmp_path / "g.xml", tmp_path / "cache"
    text = (DATA / "gripper2.xml").read_text()
    model.write_text(text)
    first = drafted_config(model, cache)  # drafted: the draft's own mapping
    assert drafted_config(model, cache) == first and len(calls) == 1  # read back from the cache, equal
    model.write_text(text.replace('range="-0.4 1.0"', 'range="-0.3 1.0"'))
    edited = drafted_config(model, cache)
    assert len(calls) == 2 and edited["postures"]["open"] != first["postures"]["open"]
    assert len(list((cache / "drafts").iterdir())) == 2


# ------------------------------------------------------------------------------- p2popt hand init
PAD_MM, PAD_DEG = 2.0, 15.0


@pytest.fixture(scope="module")
def drafts(mjcf_dir, hands, tmp_path_factory):
    """``hand init`` run once per built-in hand and format: {(name, fmt): (exit code, stdout, yaml path)}."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("drafts")
    cache = {}

    def get(name: str, fmt: str):
        if (name, fmt) not in cache:
            model = hands(name).urdf_path if fmt == "urdf" else mjcf_dir / f"{name}.xml"
            y = out / f"{name}_{fmt}.yaml"
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                code = main(["hand", "init", str(model), "--out", str(y)])
            cache[(name, fmt)] = (code, buf.getvalue(), y)
        return cache[(name, fmt)]

    return get


def _pad_errors(drafted, written) -> dict[str, tuple[float, float]]:
    out = {}
    for f in ("thumb", "index"):
        d, w = drafted.fingers[f], written.fingers[f]
        assert d.tip_link == w.tip_link
        err = 1e3 * float(np.linalg.norm(d.pads[0] - w.pads[0]))
        ang = float(np.degrees(np.arccos(np.clip(d.pad_normals[0] @ w.pad_normals[0], -1.0, 1.0))))
        out[f] = (err, ang)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["urdf", "mjcf"])
@pytest.mark.parametrize("name", BUILTIN)
def test_hand_init_drafts_builtin_hands(name, fmt, drafts, hands):
    """Drafted thumb and index are the hand-written chains (tip links and joints); the draft loads at once
    and says what it decided and what to check."""
    code, text, y = drafts(name, fmt)
    assert code == 0, text
    assert "decided" in text and "check" in text and "thumb =" in text
    d, w = load_hand(y), hands(name)
    for f in ("thumb", "index"):
        assert d.fingers[f].tip_link == w.fingers[f].tip_link
        assert set(d.fingers[f].joints) == set(w.fingers[f].joints)
    assert set(d.fingers) == set(w.fingers)
    assert d.joint_names == w.joint_names and (d.mjcf_path is not None) == (fmt == "mjcf")
    for posture in ("open", "pinch", "tucked"):
        assert np.all(d.posture(posture) >= d.lower) and np.all(d.posture(posture) <= d.upper)


def test_pulp_of_a_sphere_tip_is_its_most_palmar_point(hands):
    """Analytic case: the pulp of Allegro's 12 mm tip spheres (centred on the tip frame) is ``r p`` with
    normal ``p``, ``p`` the closing direction (the tip centre's motion as the last joint flexes)."""
    from p2popt.hands import draft as D
    from p2popt.hands.sources import model_files

    path = hands("allegro").urdf_path
    urdf, packages, _ = model_files(path)
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer(), True)
    geom = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in packages])
    chains = D._chains(model, path)
    D._tips(model, geom, chains, path)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    qidx = {model.names[j]: model.idx_qs[j] - 7 for j in range(2, model.njoints) if model.nqs[j] > 0}
    q = D._open_posture(lo, hi)
    for c in chains:
        x, n = D._pulp(model, c, q, lo, hi, qidx)
        p = D._palmar(model, c, q, lo, hi, qidx)
        np.testing.assert_allclose(x, 0.012 * p, atol=1e-6)
        np.testing.assert_allclose(n, p, atol=1e-3)


def test_pulp_on_a_hull_vertex_lying_on_the_flexion_plane(tmp_path):
    """Analytic case: a bipyramid tip (a regular hexagon of circumradius 8 mm in the flexion plane, one
    corner in the closing direction ``+y``, apexes 6 mm above and below) on a two-joint finger flexing
    about ``z``. The section by the flexion plane is the hexagon itself, so the pulp is that corner -- a
    hull vertex exactly on the plane, its edges ending on it -- with normal ``+y`` (the mean of its four
    faces' normals), whatever the hull's vertex order."""
    import trimesh

    from p2popt.hands import draft as D

    limit = '<limit lower="0" upper="1.5" effort="1" velocity="1"/>'
    urdf = tmp_path / "finger.urdf"
    urdf.write_text(
        f'<robot name="finger"><link name="palm"/><link name="l1"/><link name="tip"/>'
        f'<joint name="j1" type="revolute"><parent link="palm"/><child link="l1"/><axis xyz="0 0 1"/>{limit}</joint>'
        f'<joint name="j2" type="revolute"><parent link="l1"/><child link="tip"/><origin xyz="0.04 0 0"/>'
        f'<axis xyz="0 0 1"/>{limit}</joint></robot>'
    )
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer(), True)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    qidx = {model.names[j]: model.idx_qs[j] - 7 for j in range(2, model.njoints) if model.nqs[j] > 0}
    q = D._open_posture(lo, hi)
    centre, r, h = np.array([0.02, 0.0, 0.0]), 0.008, 0.006
    corners = np.pi / 2 + np.arange(6) * np.pi / 3
    hexagon = centre + r * np.c_[np.cos(corners), np.sin(corners), np.zeros(6)]
    points = np.vstack([hexagon, centre + [0, 0, h], centre - [0, 0, h]])
    chain = D._Chain(
        leaf=model.getJointId("j2"), joints=[model.getJointId("j1"), model.getJointId("j2")], actuated=["j1", "j2"],
        tip_link="tip", tip_frame=model.getFrameId("tip"), tip_shapes=[trimesh.Trimesh(points).convex_hull],
    )  # fmt: skip
    p = D._palmar(model, chain, q, lo, hi, qidx)
    assert p[1] > 0.999 and p[2] == 0.0  # closing along +y, in the flexion plane z = 0
    rng = np.random.default_rng(0)
    for _ in range(24):  # the hull's vertex (and so edge) order follows the input's
        chain.tip_shapes = [trimesh.Trimesh(points[rng.permutation(len(points))]).convex_hull]
        hull = chain.tip_shapes[0].convex_hull
        assert np.any(hull.vertices[:, 2] - hull.centroid[2] == 0.0)  # vertices exactly on the plane
        x, n = D._pulp(model, chain, q, lo, hi, qidx)
        np.testing.assert_allclose(x, centre + [0, r, 0], atol=1e-12)
        np.testing.assert_allclose(n, [0, 1, 0], atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["urdf", "mjcf"])
@pytest.mark.parametrize("name", BUILTIN)
def test_drafted_primary_pads_match_hand_written(name, fmt, drafts, hands):
    """Primary thumb and index pads within 2 mm / 15 deg of the hand-written ones. XHand and Allegro take
    the central ray hits (they face each other at the drafted pinch); on Inspire the tips meet end to end,
    so the index's pad is its pulp and the thumb's the candidate meeting it (the draft says which)."""
    code, text, y = drafts(name, fmt)
    assert code == 0, text
    assert ("pulp" in text) == (name == "inspire"), text
    errors = _pad_errors(load_hand(y), hands(name))
    for f, (mm, deg) in errors.items():
        assert mm <= PAD_MM and deg <= PAD_DEG, (f, errors)


@pytest.mark.slow
@pytest.mark.parametrize("name", BUILTIN)
def test_drafted_configuration_solves_the_nut(name, drafts, first_valid_start):
    """A valid grasp within 16 starts (the starts stop at the first valid one)."""
    from p2popt.objects import load_object
    from p2popt.problems.precise import PreciseGraspProblem

    code, text, y = drafts(name, "mjcf")
    assert code == 0, text
    grasp, tried = first_valid_start(PreciseGraspProblem(load_hand(y), load_object("m4-nut")), 16, seed=0)
    assert grasp is not None and grasp.valid, [g.reason for g in tried]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["gripper2", "hand5"])
def test_mjcf_only_hands_solve_end_to_end(name, tmp_path, capsys):
    """No hand-written YAML: ``--hand X.xml`` drafts one, solves, then validate and show reload it.

    2 starts (seed 0: gripper2 valid at starts 1-3, hand5 at 1 and 3); ``validate`` simulates each of them."""
    import json

    out = tmp_path / "r.json"
    code = main(["solve", "precise", "--object", "m4-nut", "--hand", str(DATA / f"{name}.xml"), "--starts", "2",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "drafted" in err
    res = json.loads(out.read_text())
    assert sum(g["valid"] for g in res["grasps"]) >= 1
    assert main(["validate", str(out)]) in (0, 1)  # the MuJoCo scene is the MJCF itself
    assert json.loads(out.read_text())["grasps"][0]["validation"]
    assert main(["show", str(out), "--html", str(tmp_path / "v.html")]) == 0
    assert (tmp_path / "v.html").stat().st_size > 10_000


@pytest.mark.slow
def test_mjcf_hand_in_batch_and_design(tmp_path, capsys):
    """``batch`` and ``design plane`` take an MJCF hand too (drafted configuration)."""
    hand = str(DATA / "gripper2.xml")
    code = main(["batch", "precise", "--objects", "m4-nut", "--hands", hand, "--seeds", "0", "--starts", "2",
                 "--workers", "1", "--out", str(tmp_path / "data")])
    assert code in (0, 1), capsys.readouterr().err
    assert (tmp_path / "data" / "precise" / "gripper2" / "m4-nut" / "seed0.json").is_file()
    code = main(["design", "plane", "--hand", str(DATA / "hand5.xml"), "--inits", "4", "--workers", "1",
                 "--out", str(tmp_path / "d.json"), "--stl-dir", str(tmp_path / "covers")])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / "covers" / "hand5_covers.urdf").is_file()
