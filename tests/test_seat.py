"""Seating a pinch on the simulated fingertips (p2popt.sim.seat) and the motion the simulator runs from it.

Known answers on the two-pad test gripper (``tests/data/pinch_gripper``: flat pads on prismatic slides,
a slide at 0.018 m puts its pad face on the 20 mm cube's side), and on Allegro: DexGraspBench's capsule
fingertips reach further than the URDF's spheres, so at a URDF-touching grasp its pads are inside.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.results import Contact, Grasp, GraspMetrics
from p2popt.sim import GraspSimulator, SceneParams
from p2popt.sim.motion import SOURCE_SEATED, motion_from_grasp
from p2popt.sim.params import profile_params
from p2popt.sim.seat import pad_gaps, seat_pinch

GRIPPER = Path(__file__).resolve().parent / "data" / "pinch_gripper"
#: Slide position at which a pad face touches the 20 mm cube (28 mm - 10 mm) [m].
TOUCH = 0.018


def pinch(hand, gap: float) -> Grasp:
    """A thumb-index grasp record of the gripper with each pad ``gap`` metres off the cube's sides."""
    q = np.zeros(hand.nq_fingers)
    for name in ("thumb_slide", "index_slide"):
        q[hand.joint_names.index(name)] = TOUCH - gap
    contacts = (
        Contact("thumb", 0, (0.0, -0.01 - gap, 0.0), (0.0, 1.0, 0.0), gap),
        Contact("index", 0, (0.0, 0.01 + gap, 0.0), (0.0, -1.0, 0.0), gap),
    )
    return Grasp(
        start=0, valid=True, reason="", solver_success=True, status="synthetic",
        wrist_position=(0.0, 0.0, 0.0), wrist_quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), q=tuple(q),
        contacts=contacts, metrics=GraspMetrics(*([0.0] * 9)), solve_time=0.0, iterations=0, rounds=0,
    )  # fmt: skip


@pytest.fixture(scope="module")
def gripper():
    return load_hand(GRIPPER / "pinch_gripper.urdf", GRIPPER / "pinch_gripper.yaml")


@pytest.fixture(scope="module")
def sim(gripper):
    return GraspSimulator(gripper, load_object("cube-20mm"), "free", 0.03)


def _offset(hand, thumb: float, index: float) -> Grasp:
    """The touching pinch with the thumb slide ``thumb`` and the index slide ``index`` metres further in."""
    g = pinch(hand, 0.0)
    q = np.asarray(g.q, dtype=float).copy()
    q[hand.joint_names.index("thumb_slide")] += thumb
    q[hand.joint_names.index("index_slide")] += index
    return replace(g, q=tuple(q))


def test_pad_gaps_are_the_signed_pad_distances(gripper, sim):
    g = _offset(gripper, 0.001, -0.0005)
    gaps = pad_gaps(sim.scene, g.world_T_wrist, np.asarray(g.q))
    assert gaps == pytest.approx([-0.001, 0.0005], abs=1e-6)  # thumb 1 mm inside, index 0.5 mm short


def test_seating_moves_each_pad_to_the_gap(gripper, sim):
    g = _offset(gripper, 0.001, -0.0005)
    seat = seat_pinch(gripper, g, lambda q: pad_gaps(sim.scene, g.world_T_wrist, q))
    assert seat.offsets == pytest.approx([0.001, -0.0005], abs=2e-5)  # thumb out 1 mm, index in 0.5 mm
    assert seat.gaps == pytest.approx([0.0, 0.0], abs=2e-5) and seat.residual <= 2e-5
    i_t, i_i = gripper.joint_names.index("thumb_slide"), gripper.joint_names.index("index_slide")
    assert seat.q[[i_t, i_i]] == pytest.approx([TOUCH, TOUCH], abs=2e-5)
    pre = seat_pinch(gripper, g, lambda q: pad_gaps(sim.scene, g.world_T_wrist, q), gap=-0.0005)
    assert pre.q[[i_t, i_i]] == pytest.approx([TOUCH + 0.0005] * 2, abs=2e-5)  # a modelled pre-load


def test_simulator_runs_the_seated_motion(gripper, sim):
    g = _offset(gripper, 0.001, -0.0005)
    m = sim.motion(g)
    assert m.source.startswith(SOURCE_SEATED) and m.seating is not None
    i_t, i_i = gripper.joint_names.index("thumb_slide"), gripper.joint_names.index("index_slide")
    assert m.grasp.q[[i_t, i_i]] == pytest.approx([TOUCH, TOUCH], abs=2e-5)
    # both pads start seat_opening / 2 = 1 mm out, so they arrive together
    assert m.pregrasp.q[[i_t, i_i]] == pytest.approx([TOUCH - 0.001] * 2, abs=2e-5)
    # the force-aware squeeze is designed at the seated joints and presses both pads equally
    assert m.forces is not None and m.forces.valid
    dq = m.squeeze.q[[i_t, i_i]] - TOUCH
    assert dq[0] > 0 and dq[0] == pytest.approx(dq[1], rel=1e-6)
    out = sim.validate(g)
    assert out.success, out.reason
    assert out.motion.startswith(SOURCE_SEATED)


def test_pads_that_miss_the_object_are_not_seated(gripper, sim):
    g = pinch(gripper, 0.005)  # 5 mm off each side: a bad grasp, not a model difference
    m = sim.motion(g)
    assert not m.source.startswith(SOURCE_SEATED) and m.seating is None
    off = GraspSimulator(gripper, load_object("cube-20mm"), "free", 0.03, SceneParams(seat=False))
    g2 = _offset(gripper, 0.001, -0.0005)
    m2 = off.motion(g2)
    ref = motion_from_grasp(gripper, g2, off.params, mass=0.03, protocol="free", com=off.object_com)
    assert m2.source == ref.source and np.allclose(m2.grasp.q, g2.q)


def test_allegro_pinch_is_seated_on_dexgraspbench_fingertips(hands):
    """A thumb-index pinch of the Allegro touching a 20 mm cube with its URDF tip spheres: DexGraspBench's
    capsules are inside the cube there; seated, both stand on its faces.
    """
    hand = hands("allegro")
    obj = load_object("cube-20mm")
    sim = GraspSimulator(hand, obj, "free", 0.1, profile_params("dexgraspbench"))
    urdf = GraspSimulator(hand, obj, "free", 0.1, profile_params("p2popt"))
    g = _allegro_cube_pinch(hand, obj)
    before = pad_gaps(sim.scene, g.world_T_wrist, np.asarray(g.q))
    assert np.all(np.abs(pad_gaps(urdf.scene, g.world_T_wrist, np.asarray(g.q))) < 2e-4)  # URDF spheres touch
    assert before.min() < -3e-4  # the capsule model is inside
    m = sim.motion(g)
    assert m.source.startswith(SOURCE_SEATED)
    assert np.max(np.abs(m.seating.gaps)) < 5e-5
    after = pad_gaps(sim.scene, m.grasp.world_T_wrist, m.grasp.q)
    assert np.max(np.abs(after)) < 5e-5


def test_seated_squeeze_uses_the_contacts_the_simulated_pads_make(gripper, sim, hands):
    """Curved capsule tips on a cube's faces: the squeeze is designed at the nearest points of the simulated
    pads, on the faces, with the faces' normals; flat pads on flat faces have no such points (any pair of
    the parallel faces' points is nearest) and keep the solver's contacts.
    """
    from p2popt.sim.seat import pad_contacts

    g = _offset(gripper, 0.001, -0.0005)
    seat = seat_pinch(gripper, g, lambda q: pad_gaps(sim.scene, g.world_T_wrist, q))
    assert sim._seated_contacts(g, seat) is None
    hand = hands("allegro")
    obj = load_object("cube-20mm")
    dgb = GraspSimulator(hand, obj, "free", 0.1, SceneParams(hand_model="dexgraspbench"))
    ga = _allegro_cube_pinch(hand, obj)
    seat = seat_pinch(hand, ga, lambda q: pad_gaps(dgb.scene, ga.world_T_wrist, q))
    contacts = dgb._seated_contacts(ga, seat)
    assert contacts is not None
    for c, ref in zip(contacts, ga.contacts, strict=True):
        assert c.finger == ref.finger
        assert np.dot(c.normal, ref.normal) > 0.999  # the face normal
        # on the face: 10 mm from the cube's centre along the normal
        assert np.dot(np.asarray(c.point) - obj.centroid, -np.asarray(c.normal)) == pytest.approx(0.01, abs=1e-4)
    near = pad_contacts(dgb.scene, ga.world_T_wrist, np.asarray(ga.q))
    assert all(gap < 0 for _, _, gap in near)  # the capsules are inside at the URDF-touching grasp


def test_export_of_a_pinch_is_the_seated_motion(hands, tmp_path):
    """``p2popt export dexgraspbench`` writes the motion p2popt's simulator runs on the evaluator's hand:
    the pinch seated on its capsule fingertips."""
    from p2popt.objects import object_record
    from p2popt.results import SolveResult
    from p2popt.sim.export import dexgraspbench_qpos, export_dexgraspbench

    hand = hands("allegro")
    obj = load_object("cube-20mm")
    g = _allegro_cube_pinch(hand, obj)
    result = SolveResult(
        problem="precise", hand=hand.name, hand_source=hand.name, joint_names=hand.joint_names,
        object=object_record(obj), seed=0, settings={}, grasps=(g,), version="test",
    )  # fmt: skip
    summary = export_dexgraspbench(result, hand, obj, tmp_path)
    rec = np.load(summary.files[0], allow_pickle=True).item()
    # the export runs p2popt's simulator on the evaluator's Allegro model
    m = GraspSimulator(hand, obj, "free", 0.1, SceneParams(hand_model="dexgraspbench")).motion(g)
    assert m.source.startswith(SOURCE_SEATED)
    for key, wp in (("pregrasp_qpos", m.pregrasp), ("grasp_qpos", m.grasp), ("squeeze_qpos", m.squeeze)):
        assert np.allclose(rec[key], dexgraspbench_qpos(hand, wp.world_T_wrist, wp.q), atol=1e-12)
    assert not np.allclose(rec["grasp_qpos"], dexgraspbench_qpos(hand, g.world_T_wrist, np.asarray(g.q)), atol=1e-5)


def _allegro_cube_pinch(hand, obj) -> Grasp:
    """The Allegro's pinch posture closed along its thumb-index line until the URDF tip spheres are 20 mm
    apart, with the wrist placed so that they touch two opposite faces of the cube (turned to that line).
    """
    from p2popt.problems.lines import tip_pose
    from p2popt.results import quat_wxyz_from_matrix
    from p2popt.sim.motion import parallel_offsets

    r = 0.012  # URDF tip sphere radius; the tip link origin is its centre
    T0 = np.eye(4)

    def centres(q):
        c = {f: tip_pose(hand, T0, q, f)[1] for f in ("thumb", "index")}
        d = c["index"] - c["thumb"]
        return c, d / np.linalg.norm(d), np.linalg.norm(d)

    def record(q, c, d, W):
        contacts = tuple(
            Contact(f, 0, tuple(W[:3, :3] @ (c[f] + s * r * d) + W[:3, 3]), tuple(W[:3, :3] @ (s * d)), 0.0)
            for f, s in (("thumb", 1.0), ("index", -1.0))
        )
        return Grasp(
            start=0, valid=True, reason="", solver_success=True, status="synthetic",
            wrist_position=tuple(W[:3, 3]), wrist_quaternion_wxyz=tuple(quat_wxyz_from_matrix(W[:3, :3])),
            q=tuple(q), contacts=contacts, metrics=GraspMetrics(*([0.0] * 9)), solve_time=0.0, iterations=0,
            rounds=0,
        )  # fmt: skip

    q = hand.posture("pinch")
    for _ in range(3):  # close symmetrically along the line until the spheres stand 20 mm apart
        c, d, sep = centres(q)
        (q,) = parallel_offsets(hand, record(q, c, d, T0), [-(sep - 2 * r - 0.02) / 2])
    c, d, sep = centres(q)
    assert abs(sep - 2 * r - 0.02) < 1e-4
    x = np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, d, np.cross(x, d)])  # cube axes (y along the pinch line) in the wrist frame
    W = np.eye(4)
    W[:3, :3] = R.T
    W[:3, 3] = np.asarray(obj.centroid) - R.T @ (0.5 * (c["index"] + c["thumb"]))
    return record(q, c, d, W)
