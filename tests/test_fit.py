"""Tests of the power-grasp motion fit (:mod:`p2popt.sim.fit`): contacts touch at the grasp in the simulated
hand's geometry, the pre-grasp opens them along their normals, the squeeze keeps its command, pinches are
left alone, light objects get the floor squeeze, and the DexGraspBench export writes the fitted motion (against
the evaluator's hand) under a name that tells its object folders apart.
"""

from __future__ import annotations

import numpy as np
import pytest

from p2popt.objects import load_object, object_record
from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult
from p2popt.sim import GraspSimulator
from p2popt.sim.export import dexgraspbench_qpos, grasp_record
from p2popt.sim.fit import FIT_SUFFIX, PALM, ContactFitter
from p2popt.sim.motion import GraspMotion, Waypoint
from p2popt.sim.params import profile_params


def _grasp(hand, q, contacts) -> Grasp:
    return Grasp(
        start=0, valid=True, reason="", solver_success=True, status="synthetic", wrist_position=(0.0, 0.0, 0.0),
        wrist_quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), q=tuple(float(v) for v in q), contacts=tuple(contacts),
        metrics=GraspMetrics(*([0.0] * 9)), solve_time=0.0, iterations=0, rounds=0,
    )  # fmt: skip


@pytest.fixture(scope="module")
def setup(hands):
    """Allegro, open posture, wrist at the origin; a 40 mm cube pressed 0.6 mm into the palm face and 2 mm into
    the index pad (the cube is placed from the pad's own frame, so both hold by construction).
    """
    hand = hands("allegro")
    q = hand.posture("open").astype(float)
    f = hand.fingers["index"]
    q[f.q_indices[1]] += 0.9  # bend the index so its pad faces the palm side
    frames = hand.frame_poses(np.eye(4), q)
    T_tip = frames[f.tip_frame_id]
    pad = T_tip[:3, :3] @ f.pads[0] + T_tip[:3, 3]
    n_pad = T_tip[:3, :3] @ f.pad_normals[0]  # outward from the pad
    R = _frame_with_z(n_pad)
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = pad + n_pad * (0.020 - 0.002)  # cube face 2 mm behind the pad surface
    obj = load_object("cube-40mm", pose=pose)
    contacts = [Contact("index", 0, tuple(pad), tuple(n_pad), -0.002)]
    return hand, q, obj, _grasp(hand, q, contacts)


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    z = z / np.linalg.norm(z)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _motion(hand, grasp) -> GraspMotion:
    T = grasp.world_T_wrist
    q = np.asarray(grasp.q, dtype=float)
    dq = np.zeros_like(q)
    dq[hand.fingers["index"].q_indices] = 0.05
    # the motion's pre-grasp opens every finger (as an approach trajectory does); its squeeze only the index
    return GraspMotion(Waypoint(T, hand.clip(q - 0.3)), Waypoint(T, q), Waypoint(T, hand.clip(q + dq)), "test")


@pytest.mark.parametrize("profile", ["p2popt", "dexgraspbench"])
def test_fit_brings_a_pressing_finger_to_touch_and_opens_it_along_its_normal(setup, profile):
    hand, q, obj, grasp = setup
    sim = GraspSimulator(hand, obj, "free", params=profile_params(profile))
    fitter = ContactFitter(sim.scene, palm_gap=0.005, finger_gap=0.008)
    motion = _motion(hand, grasp)
    before = fitter.distances(grasp.world_T_wrist, q)
    assert before["index"][0] < -1.5e-3  # pressing in (URDF sphere: 2 mm; the evaluator's capsule: deeper)
    fitted, report = fitter.fit(grasp, motion)
    assert "index" in report.parts and abs(report.after["index"]) < 1e-4
    after = fitter.distances(fitted.grasp.world_T_wrist, fitted.grasp.q)
    assert abs(after["index"][0]) < 1e-4
    pre = fitter.distances(fitted.pregrasp.world_T_wrist, fitted.pregrasp.q)
    assert pre["index"][0] == pytest.approx(0.008, abs=2e-4)
    idx = hand.fingers["index"].q_indices
    others = np.setdiff1d(np.arange(hand.nq_fingers), idx)
    np.testing.assert_allclose(np.asarray(fitted.grasp.q)[others], q[others])  # untouched fingers keep theirs
    # ... and hold them through the closing instead of sweeping from the motion's open pre-grasp
    np.testing.assert_allclose(np.asarray(fitted.pregrasp.q)[others], q[others])
    # the squeeze command keeps its offset from the grasp
    np.testing.assert_allclose(
        np.asarray(fitted.squeeze.q) - np.asarray(fitted.grasp.q), np.asarray(motion.squeeze.q) - q, atol=1e-12
    )
    np.testing.assert_allclose(fitted.grasp.world_T_wrist, grasp.world_T_wrist)  # no palm contact: wrist stays
    assert fitted.source == "test" + FIT_SUFFIX


def test_fit_moves_the_wrist_out_of_a_pressed_palm(hands):
    hand = hands("allegro")
    q = hand.posture("open").astype(float)
    frames = hand.frame_poses(np.eye(4), q)
    sh = hand.shapes[hand.shapes_of(["palm"])[0]]
    Ts = frames[sh.frame_id] @ sh.link_T_shape
    lo, hi = sh.vertices.min(axis=0), sh.vertices.max(axis=0)
    # the palm face the fingers close toward: the box face whose normal best matches the bent pads
    f = hand.fingers["index"]
    n_est = frames[f.tip_frame_id][:3, :3] @ f.pad_normals[0]
    axes = np.hstack([Ts[:3, :3], -Ts[:3, :3]])
    k = int(np.argmax(n_est @ axes))
    n = axes[:, k]
    c = 0.5 * (lo + hi)
    c[k % 3] = hi[k % 3] if k < 3 else lo[k % 3]
    face = Ts[:3, :3] @ c + Ts[:3, 3]
    pose = np.eye(4)
    pose[:3, :3] = Ts[:3, :3]
    pose[:3, 3] = face + n * (0.020 - 0.0006)
    obj = load_object("cube-40mm", pose=pose)
    grasp = _grasp(hand, q, [Contact("palm", 0, tuple(face), tuple(n), -0.0006)])
    sim = GraspSimulator(hand, obj, "free", params=profile_params("p2popt"))
    fitter = ContactFitter(sim.scene, palm_gap=0.005)
    before = fitter.distances(grasp.world_T_wrist, q)[PALM][0]
    assert before == pytest.approx(-0.0006, abs=1e-4)
    T = grasp.world_T_wrist
    fitted, report = fitter.fit(grasp, GraspMotion(Waypoint(T, q), Waypoint(T, q), Waypoint(T, q), "test"))
    assert PALM in report.parts
    np.testing.assert_allclose(report.wrist_shift, -n * 0.0006, atol=5e-5)  # straight back along the normal
    assert abs(fitter.distances(fitted.grasp.world_T_wrist, fitted.grasp.q)[PALM][0]) < 1e-4
    # the pre-grasp palm stands off by the gap
    assert fitter.distances(fitted.pregrasp.world_T_wrist, fitted.pregrasp.q)[PALM][0] == pytest.approx(0.005, abs=2e-4)


def test_simulator_fits_power_grasps_only_and_can_be_switched_off(setup, hands):
    hand, q, obj, grasp = setup
    sim = GraspSimulator(hand, obj, "free", params=profile_params("p2popt"))
    assert sim.motion(grasp).source.endswith(FIT_SUFFIX)
    off = GraspSimulator(hand, obj, "free", params=profile_params("p2popt", fit_contacts=False))
    assert not off.motion(grasp).source.endswith(FIT_SUFFIX)
    thumb = hand.fingers["thumb"]
    T = hand.frame_poses(np.eye(4), q)[thumb.tip_frame_id]
    pinch = _grasp(hand, q, [*grasp.contacts, Contact("thumb", 0, tuple(T[:3, 3]), (0.0, 0.0, 1.0), 0.0)])
    assert not sim.motion(pinch).source.endswith(FIT_SUFFIX)  # thumb-index pinches keep their motion


def test_dexgraspbench_export_writes_the_motion_fitted_to_the_evaluators_hand(setup, tmp_path):
    from p2popt.sim.export import export_dexgraspbench

    hand, q, obj, grasp = setup
    result = SolveResult(
        problem="power", hand=hand.name, hand_source="allegro", joint_names=hand.joint_names,
        object=object_record(obj), seed=0, settings={}, grasps=(grasp,), version="test",
    )  # fmt: skip
    summary = export_dexgraspbench(result, hand, obj, tmp_path, profile_params("p2popt"))
    rec = np.load(summary.files[0], allow_pickle=True).item()
    sim = GraspSimulator(hand, obj, "free", params=profile_params("p2popt", hand_model="dexgraspbench"))
    m = sim.motion(grasp)
    np.testing.assert_allclose(rec["grasp_qpos"], dexgraspbench_qpos(hand, m.grasp.world_T_wrist, m.grasp.q))
    np.testing.assert_allclose(rec["pregrasp_qpos"], dexgraspbench_qpos(hand, m.pregrasp.world_T_wrist, m.pregrasp.q))
    unfitted = grasp_record(hand, grasp, "x", 1.0, np.zeros(7), profile_params("p2popt"))
    assert not np.allclose(rec["grasp_qpos"], unfitted["grasp_qpos"])  # the index was lifted off the cube


def test_a_light_objects_squeeze_is_made_for_the_floor_force(setup):
    """At 30 g the test force is 0.3 N; the squeeze of a power grasp is designed for at least 1 N."""
    hand, q, obj, grasp = setup
    for mass, floor, safety in ((0.1, 1.0, 2.0), (0.03, 1.0, 2.0 / 0.3), (0.03, 0.1, 2.0)):
        params = profile_params("p2popt", squeeze_min_force=floor)
        forces = GraspSimulator(hand, obj, "free", mass, params).motion(grasp).forces
        assert forces.settings["safety"] == pytest.approx(safety) and forces.settings["mass"] == mass


def test_grasps_on_dexgraspbench_folders_are_named_by_the_folder(setup, tmp_path):
    """Every DexGraspBench object folder holds ``mesh/simplified.obj``: two of them must not share an export."""
    import json

    import trimesh

    from p2popt.sim.export import export_dexgraspbench

    hand, q, _, grasp = setup
    names = []
    for folder in ("core_a", "core_b"):
        root = tmp_path / folder
        (root / "mesh").mkdir(parents=True)
        (root / "urdf" / "meshes").mkdir(parents=True)
        (root / "info").mkdir()
        box = trimesh.creation.box((0.04, 0.04, 0.04))
        box.export(root / "mesh" / "simplified.obj")
        box.export(root / "urdf" / "meshes" / "convex_piece_000.obj")
        (root / "info" / "simplified.json").write_text(json.dumps({"mass": 6.4e-5, "density": 1.0, "scale": 1.0}))
        obj = load_object(root / "mesh" / "simplified.obj")
        result = SolveResult(
            problem="power", hand=hand.name, hand_source="allegro", joint_names=hand.joint_names,
            object=object_record(obj), seed=0, settings={}, grasps=(grasp,), version="test",
        )  # fmt: skip
        summary = export_dexgraspbench(result, hand, obj, tmp_path / "out", profile_params("p2popt"))
        assert summary.obj_path == root.resolve()  # referenced in place
        names.append(summary.grasp_dir.name)
    assert names == ["allegro-power-core_a", "allegro-power-core_b"]
