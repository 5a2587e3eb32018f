"""Tests of p2popt.sim.export: DexGraspBench grasp files.

The hand mapping is checked against the 20 recorded configurations of the shared referee file: the
DexGraspBench qpos to 1e-9 and the fingertip points MuJoCo computed in DexGraspBench's own Allegro
scene to 0.01 mm (p2popt's Pinocchio kinematics of the exported qpos through the documented root
transform). The DexGraspBench checkout itself is not needed.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from p2popt.errors import BadInputError
from p2popt.objects import load_object
from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult, pose_matrix
from p2popt.sim.export import (
    DEXGRASPBENCH_HANDS,
    dexgraspbench_qpos,
    export_dexgraspbench,
    palm_pose_from_qpos,
    quat_multiply,
)

ROOT = Path(__file__).resolve().parents[1]
REFEREE = ROOT.parent / "shared" / "referee" / "allegro_dexgraspbench_mapping.json"
if not REFEREE.is_file():  # CI lays shared/ beside the clone; worktrees live one level deeper
    REFEREE = ROOT.parents[1] / "shared" / "referee" / "allegro_dexgraspbench_mapping.json"


def _configs():
    if not REFEREE.is_file():
        pytest.skip(f"referee file {REFEREE} not found")
    return json.loads(REFEREE.read_text())["configurations"]


def _p2popt_config(hand, c):
    p = c["p2popt"]
    T = pose_matrix(p["wrist_position"], p["wrist_quaternion_wxyz"])
    index = {n: i for i, n in enumerate(p["joint_names"])}
    return T, np.array([p["q"][index[n]] for n in hand.joint_names])


def test_referee_file_has_twenty_configurations():
    assert len(_configs()) == 20


def test_allegro_qpos_matches_the_recorded_configurations(hands):
    hand = hands("allegro")
    worst = 0.0
    for c in _configs():
        T, q = _p2popt_config(hand, c)
        qpos = dexgraspbench_qpos(hand, T, q)
        assert qpos.shape == (23,)
        worst = max(worst, float(np.abs(qpos - np.asarray(c["dexgraspbench_qpos"])).max()))
    assert worst < 1e-9


def test_allegro_fingertips_of_the_exported_qpos_match_dexgraspbench(hands):
    """Fingertip points of the exported qpos (root transform undone, p2popt kinematics) equal the ones
    MuJoCo computed in DexGraspBench's Allegro scene, to 0.01 mm."""
    hand = hands("allegro")
    tips = DEXGRASPBENCH_HANDS["allegro"].tip_links
    worst = 0.0
    for c in _configs():
        T, q = _p2popt_config(hand, c)
        T2, q2 = palm_pose_from_qpos(hand, dexgraspbench_qpos(hand, T, q))
        assert np.allclose(T2, T, atol=1e-12) and np.allclose(q2, q, atol=1e-12)
        poses = hand.frame_poses(T2, q2)
        for finger, link in tips.items():
            p = poses[hand.frame_id(link)][:3, 3]
            worst = max(worst, float(np.linalg.norm(p - np.asarray(c["mujoco_tip_positions"][finger]))))
    assert worst < 1e-5


def test_root_rotation_is_the_wrist_times_the_inverse_palm_quaternion(hands):
    hand = hands("allegro")
    qpos = dexgraspbench_qpos(hand, np.eye(4), hand.posture("open"))
    q0 = np.array(DEXGRASPBENCH_HANDS["allegro"].root_T_wrist_quat)
    # root * q0 = wrist = identity (up to sign)
    prod = quat_multiply(qpos[3:7], q0)
    assert abs(abs(prod[0]) - 1.0) < 1e-12
    assert np.allclose(qpos[:3], 0.0)


def test_hands_without_a_dexgraspbench_model_are_refused(hands):
    with pytest.raises(
        BadInputError, match="DexGraspBench has no model of hand 'xhand'; exportable hands are: allegro"
    ):
        dexgraspbench_qpos(hands("xhand"), np.eye(4), np.zeros(hands("xhand").nq_fingers))


def _power_like_grasp(hand, start: int, valid: bool = True) -> Grasp:
    """A static grasp record of the Allegro (contacts on three fingers: the joint-scaling motion)."""
    q = hand.clip(hand.posture("pinch") + 0.05 * start)
    contacts = tuple(Contact(f, 0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0) for f in ("thumb", "index", "middle"))
    return Grasp(
        start=start, valid=valid, reason="" if valid else "test", solver_success=True, status="synthetic",
        wrist_position=(0.01, -0.02, 0.1), wrist_quaternion_wxyz=(0.5, 0.5, -0.5, 0.5), q=tuple(q),
        contacts=contacts, metrics=GraspMetrics(*([0.0] * 9)), solve_time=0.0, iterations=0, rounds=0,
        validation={"success": start == 0, "mass": 0.1},
    )  # fmt: skip


def _result(hand, obj, grasps) -> SolveResult:
    from p2popt.objects import object_record

    return SolveResult(
        problem="power", hand=hand.name, hand_source=hand.name, joint_names=hand.joint_names,
        object=object_record(obj), seed=0, settings={}, grasps=tuple(grasps), version="test",
    )  # fmt: skip


def test_export_writes_dexgraspbench_files_and_an_object_of_the_benchmark_mass(hands, tmp_path):
    from p2popt.sim import GraspSimulator
    from p2popt.sim.fit import FIT_SUFFIX
    from p2popt.sim.params import SceneParams

    hand = hands("allegro")
    obj = load_object("cylinder-30x80mm")
    grasps = [_power_like_grasp(hand, 0), _power_like_grasp(hand, 1), _power_like_grasp(hand, 2, valid=False)]
    result = _result(hand, obj, grasps)
    summary = export_dexgraspbench(result, hand, obj, tmp_path / "out")
    assert summary.starts == (0, 1)  # only the valid ones
    rec = np.load(summary.files[1], allow_pickle=True).item()
    assert set(rec) == {"obj_path", "obj_scale", "obj_pose", "pregrasp_qpos", "grasp_qpos", "squeeze_qpos"}
    # the motion p2popt validate simulates at 100 g, fitted to the evaluator's hand geometry
    sim = GraspSimulator(hand, obj, "free", 0.1, SceneParams(hand_model="dexgraspbench"))
    motion = sim.motion(grasps[1])
    assert motion.source.endswith(FIT_SUFFIX)
    for key, wp in (("pregrasp_qpos", motion.pregrasp), ("grasp_qpos", motion.grasp), ("squeeze_qpos", motion.squeeze)):
        assert rec[key].shape == (23,)
        assert np.allclose(rec[key], dexgraspbench_qpos(hand, wp.world_T_wrist, wp.q), atol=1e-12)
    assert np.allclose(rec["obj_pose"], [*obj.centroid, 1.0, 0.0, 0.0, 0.0])
    folder = Path(rec["obj_path"])
    assert folder.is_absolute() and (folder / "urdf" / "meshes" / "convex_piece_000.obj").is_file()
    manifest = json.loads((summary.grasp_dir / "manifest.json").read_text())
    assert [g["start"] for g in manifest["grasps"]] == [0, 1]
    assert [g["p2popt_success"] for g in manifest["grasps"]] == [True, False]

    # DexGraspBench's mass rule: density = obj_mass / (mass / (density scale^3) * obj_scale^3), per piece mesh.
    info = json.loads((folder / "info" / "simplified.json").read_text())
    coef = info["mass"] / (info["density"] * info["scale"] ** 3)
    density = 0.1 / (coef * rec["obj_scale"] ** 3)
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="object")
    body.add_freejoint()
    for k, f in enumerate(sorted((folder / "urdf" / "meshes").glob("*.obj"))):
        spec.add_mesh(name=f"m{k}", file=str(f), scale=[rec["obj_scale"]] * 3)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"m{k}", density=density)
    model = spec.compile()
    assert model.body_mass[model.body("object").id] == pytest.approx(0.1, rel=1e-6)
    # the body's centre of mass is the object's centroid (the frame of p2popt's scene)
    assert np.allclose(model.body_ipos[model.body("object").id], 0.0, atol=1e-6)


def test_export_of_a_result_without_valid_grasps_is_refused(hands, tmp_path):
    hand = hands("allegro")
    obj = load_object("cube-40mm")
    result = _result(hand, obj, [_power_like_grasp(hand, 0, valid=False)])
    with pytest.raises(BadInputError, match="no valid grasps to export"):
        export_dexgraspbench(result, hand, obj, tmp_path)
    assert export_dexgraspbench(result, hand, obj, tmp_path, only_valid=False).starts == (0,)


def test_export_command_prints_the_evaluator_command_and_is_silent_with_quiet(hands, tmp_path, capsys):
    from p2popt.cli import main

    hand = hands("allegro")
    obj = load_object("cylinder-30x80mm")
    path = _result(hand, obj, [_power_like_grasp(hand, 0), _power_like_grasp(hand, 1)]).save(tmp_path / "r.json")
    assert main(["export", "dexgraspbench", str(path), "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "wrote 2 grasp files" in out and "task=eval hand=allegro" in out and "task.obj_mass=0.1" in out
    assert main(["export", "dexgraspbench", str(path), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    assert len(list((tmp_path / "b").glob("*/*.npy"))) == 2
