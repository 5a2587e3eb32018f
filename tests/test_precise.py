"""Precision-grasp synthesis against analytic and geometric truth."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from p2popt import tol
from p2popt.collision import CollisionWorld
from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings
from p2popt.problems.settings import with_options


def _independent_check(hand, obj, grasp, table: bool):
    """Re-measure a grasp with a fresh FCL world and the real mesh (not the solver's own objects)."""
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=table)
    world.set_configuration(grasp.world_T_wrist, np.array(grasp.q))
    pen = world.penetration()
    pts = np.array([c.point for c in grasp.contacts])
    _, sd, _ = obj.closest(pts)
    return pen, sd


@pytest.mark.slow
def test_sphere_antipodal_pinch(hands):
    """A 15 mm-radius sphere: the best pinch is antipodal (> 175 deg) with E_precise < 1e-4."""
    hand = hands("xhand")
    obj = load_object("sphere-30mm")
    result = PreciseGraspProblem(hand, obj).solve(starts=6, seed=0)
    best = result.best
    assert best is not None, result.reason
    assert np.degrees(best.metrics.normals_angle) > 175.0
    assert best.metrics.e_precise < 1e-4
    # the contacts are on opposite sides of the centre: their line passes within 1 mm of it
    p = np.array([c.point for c in best.contacts])
    line = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    off = (obj.mesh.centroid - p[0]) - line * ((obj.mesh.centroid - p[0]) @ line)
    assert np.linalg.norm(off) < 1e-3
    # and the radial normals (the analytic sphere) are antipodal as well
    radial = (p - obj.mesh.centroid) / np.linalg.norm(p - obj.mesh.centroid, axis=1, keepdims=True)
    assert radial[0] @ radial[1] < np.cos(np.radians(175))


@pytest.mark.slow
@pytest.mark.parametrize("hand_name", ["xhand", "inspire", "allegro"])
def test_nut_valid_grasp_each_hand(hands, root, hand_name):
    hand = hands(hand_name)
    obj = load_object(root / "examples" / "objects" / "nut.obj")
    result = PreciseGraspProblem(hand, obj).solve(starts=8, seed=0)
    assert result.success, result.reason
    best = result.best
    pen, sd = _independent_check(hand, obj, best, table=False)
    assert pen["object"] <= tol.PENETRATION_MAX
    assert np.all(np.abs(sd) <= tol.CONTACT_DISTANCE_MAX)
    cone = np.arctan(0.5)
    assert best.metrics.antipodal_angle_thumb <= cone and best.metrics.antipodal_angle_index <= cone
    q = np.array(best.q)
    assert np.all(q >= hand.lower - 1e-9) and np.all(q <= hand.upper + 1e-9)
    # records are ordered: valid first, by E_precise
    es = [g.metrics.e_precise for g in result.valid]
    assert es == sorted(es)


@pytest.mark.slow
@pytest.mark.parametrize("hand_name", ["xhand", "inspire", "allegro"])
@pytest.mark.parametrize("obj_name", ["cube-20mm", "sphere-30mm"])
def test_table_grasps(hands, objects, hand_name, obj_name, first_valid_start):
    hand = hands(hand_name)
    obj = objects(obj_name, table=True)
    # up to 32 starts: the rate of valid starts on the table is low for some pairs (xhand on cube-20mm: 5/32
    # with seed 0 on trimesh 5.2 / NumPy 2.4, where 8 starts found none); the suite wants a grasp, not
    # a rate (benchmarks/precise.py reports rates), so the starts stop at the first valid one
    problem = PreciseGraspProblem(hand, obj)
    grasp, tried = first_valid_start(problem, 32, seed=0)
    assert grasp is not None, [g.reason for g in tried]
    pen, sd = _independent_check(hand, obj, grasp, table=True)
    assert pen["table"] <= tol.PENETRATION_MAX and pen["object"] <= tol.PENETRATION_MAX
    assert np.all(np.abs(sd) <= tol.CONTACT_DISTANCE_MAX)


@pytest.mark.slow
def test_flat_nut_on_table_names_the_blocker(hands):
    """The bare rounded XHand tips on a 3.2 mm nut lying flat: valid grasp, or a reason naming the table."""
    hand = hands("xhand")
    obj = load_object("m4-nut", table=True)
    assert obj.mesh.bounds[1, 2] == pytest.approx(3.2e-3, abs=1e-6)
    result = PreciseGraspProblem(hand, obj).solve(starts=4, seed=0)
    if not result.success:
        assert "table" in result.reason and "3.2 mm" in result.reason


@pytest.mark.slow
def test_same_seed_same_result(hands):
    hand = hands("xhand")
    obj = load_object("m4-nut")
    pb = PreciseGraspProblem(hand, obj)
    a = pb.solve(starts=2, seed=7)
    b = pb.solve(starts=2, seed=7)
    c = pb.solve(starts=2, seed=8)
    assert [g.q for g in a.grasps] == [g.q for g in b.grasps]
    assert [g.q for g in a.grasps] != [g.q for g in c.grasps]


@pytest.mark.slow
def test_failed_solve_is_a_record(hands):
    """An object wider than the aperture: every start is a record with valid=False and a reason."""
    hand = hands("inspire")
    obj = load_object("box-150x150x150mm")
    pb = PreciseGraspProblem(hand, obj, with_options(PreciseSettings(), rounds=1, max_iter=5))
    result = pb.solve(starts=2, seed=0)
    assert not result.success
    assert all(not g.valid and g.reason for g in result.grasps)
    assert "aperture" in result.reason


def test_settings_are_checked(hands):
    from p2popt.errors import BadInputError

    with pytest.raises(BadInputError, match="hessian"):
        PreciseGraspProblem(hands("xhand"), load_object("m4-nut"), with_options(PreciseSettings(), hessian="newton"))
    with pytest.raises(BadInputError, match="pad candidates"):
        PreciseGraspProblem(hands("xhand"), load_object("m4-nut"), PreciseSettings(contacts_per_finger=50))


def test_gripper_with_pads_across_the_wrist_origin():
    """The two-pad test gripper: its pinch midpoint sits on the pinch axis through the wrist origin,
    so the approach direction comes from the hand's bulk (the palm above the pads), not the wrist."""
    root = Path(__file__).resolve().parent / "data" / "pinch_gripper"
    hand = load_hand(root / "pinch_gripper.urdf", root / "pinch_gripper.yaml")
    problem = PreciseGraspProblem(hand, load_object("cube-20mm"))
    assert np.allclose(problem._approach(0), [0.0, 0.0, -1.0], atol=1e-9)  # palm at z = +40 mm
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = problem.solve(starts=2, seed=0)
    assert result.success, result.reason
    assert result.best.metrics.e_precise < 1e-6  # flat pads on opposite faces


def test_lazy_round_check_gives_the_same_verdicts(hands):
    """The rounds' check skips FCL only where the contact checks already fail: the verdict, the
    reasons besides penetration and E_precise equal the full check's; the record it leaves out (wrench
    residual, normals' angle, contacts) is made for the round kept and is the full check's, and every
    returned grasp carries the full record (:func:`evaluate_grasp` on its configuration).
    """
    from p2popt.problems.precise import _completed, _evaluate, evaluate_grasp

    hand = hands("xhand")
    problem = PreciseGraspProblem(hand, load_object("m4-nut"))
    grasps = [problem.solve_start(k, 0) for k in range(3)]
    assert any(g.valid for g in grasps)
    rng = np.random.default_rng(0)
    skipped = 0
    for g in grasps:
        guess = problem.initial_guess(g.start, 0)
        full = evaluate_grasp(problem, g.world_T_wrist, np.array(g.q), guess)
        assert full.valid == g.valid and full.reason == g.reason  # (the record's pose is rounded to a quaternion)
        for k in ("e_precise", "penetration_object", "penetration_self", "max_contact_distance"):
            assert getattr(g.metrics, k) == pytest.approx(getattr(full.metrics, k), rel=1e-6, abs=1e-9)
        for scale in (0.0, 2e-4, 1e-3, 4e-3):  # the grasp and configurations around it
            T = g.world_T_wrist.copy()
            T[:3, 3] += rng.normal(scale=scale, size=3)
            q = np.array(g.q) + rng.normal(scale=30 * scale, size=len(g.q))
            a, b = _evaluate(problem, T, q, guess, lazy=True), evaluate_grasp(problem, T, q, guess)
            assert a.valid == b.valid and a.metrics.e_precise == b.metrics.e_precise
            assert a.contacts == () and np.isnan(a.metrics.wrench_residual) and np.isnan(a.metrics.normals_angle)
            c = _completed(problem, a)
            assert c.contacts == b.contacts and len(b.contacts) == 2
            assert c.metrics.wrench_residual == b.metrics.wrench_residual
            assert c.metrics.normals_angle == b.metrics.normals_angle
            if a.figures.get("penetration") == "skipped":
                skipped += 1
                assert not b.valid and np.isnan(a.metrics.penetration_object)
                assert a.reasons == tuple(r for r in b.reasons if "penetration" not in r)
                assert c.figures == {"penetration": "skipped"}
            else:
                assert c.metrics == b.metrics and c.reasons == b.reasons and c.figures == b.figures == {}
    assert skipped > 0


def _pinch_starts(hand, obj, world: bool):
    from p2popt.collision import default_self_pairs
    from p2popt.problems.pinch_starts import PinchStarts

    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    w = CollisionWorld(hand, pieces, table=False, self_pairs=default_self_pairs(hand)) if world else None
    var_idx = np.concatenate([hand.thumb.q_indices, hand.index.q_indices]).astype(int)
    return PinchStarts(hand, obj, hand.posture("tucked"), var_idx, False, 1, 6e-3, "auto", w)


def test_penetrating_start_is_placed_clear_of_the_object(hands):
    """A drawn pinch across the 12 mm of a 100 mm toast, at its centre, has the palm and the tucked
    fingers deep inside; the start is placed again (other rolls, the pinch moved toward the hand) with
    the same pinch axis and aperture, and a fresh FCL world measures it clear."""
    from p2popt.problems.pinch_starts import START_PENETRATION

    hand = hands("xhand")
    obj = load_object("toast")
    drawn, placed = _pinch_starts(hand, obj, False), _pinch_starts(hand, obj, True)
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    check = CollisionWorld(hand, pieces, table=False)
    moved = 0
    for k in range(6):
        a, b = drawn.guess(k, 0), placed.guess(k, 0)
        check.set_configuration(a.world_T_wrist, a.q)
        pen_a = check.penetration()["object"]
        check.set_configuration(b.world_T_wrist, b.q)
        pen_b = check.penetration()["object"]
        assert pen_b <= START_PENETRATION + 1e-9
        np.testing.assert_array_equal(a.q, b.q)
        # the pad line is along the same pinch axis
        pads = [hand.pad_points_world(g.world_T_wrist, g.q, f, [0])[0][0] for g in (a, b) for f in ("thumb", "index")]
        ua, ub = pads[1] - pads[0], pads[3] - pads[2]
        assert ua @ ub / np.linalg.norm(ua) / np.linalg.norm(ub) > 1 - 1e-9
        if pen_a > START_PENETRATION:
            moved += 1
            assert not np.allclose(a.world_T_wrist, b.world_T_wrist)
        else:
            np.testing.assert_array_equal(a.world_T_wrist, b.world_T_wrist)
    assert moved >= 3  # most toast starts pinch its thickness at the centre


def test_start_depth_bound_clears_only_shallow_shapes(hands):
    """The placement search measures with FCL only the hand shapes its depth bounds do not decide: on
    wrist poses around the object (drawn pinch axes, rolls and midpoints) every shape the box-projection
    bound clears is at most START_PENETRATION inside it by FCL and every shape the inscribed-ball bound
    finds entering is deeper; the bounds clear most of the shapes whose bounding spheres overlap the
    object and decide some deep ones."""
    from p2popt.problems.pinch_starts import START_PENETRATION

    hand = hands("xhand")
    kept_deep = cleared = overlapping = proven = 0
    for name in ("toast", "pen", "m4-nut"):
        obj = load_object(name)
        starts = _pinch_starts(hand, obj, True)
        world = CollisionWorld(hand, [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces])
        rng = np.random.default_rng(3)
        centre = obj.mesh.bounds.mean(axis=0)
        for _ in range(40):
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            v = np.cross(u, rng.normal(size=3))
            v /= np.linalg.norm(v)
            li = int(rng.integers(len(starts.apertures)))
            T = starts.pinch_pose(u, v, li, centre + rng.normal(size=3) * 0.3 * obj.max_extent)
            may, deep = starts._may_enter(T, li)
            world.set_frame_poses(hand.frame_poses(T, starts._lam_q[li]))
            for i in range(len(hand.shapes)):
                d = world.min_distance((i,), activation=0.0, table=False)
                overlapping += bool(np.isfinite(d))
                if not may[i]:
                    assert d >= -START_PENETRATION, (name, i, d)
                    cleared += bool(np.isfinite(d))
                kept_deep += bool(may[i] and d < -START_PENETRATION)
                if deep[i]:
                    assert d < -START_PENETRATION, (name, i, d)
                    proven += 1
    assert kept_deep > 20 and proven > 10
    assert cleared > 0.5 * overlapping


def test_clear_start_is_the_drawn_start(hands):
    """The search leaves a start alone when the drawn pose is clear (the nut's starts)."""
    hand = hands("xhand")
    obj = load_object("m4-nut")
    drawn, placed = _pinch_starts(hand, obj, False), _pinch_starts(hand, obj, True)
    for k in range(4):
        a, b = drawn.guess(k, 1), placed.guess(k, 1)
        np.testing.assert_array_equal(a.world_T_wrist, b.world_T_wrist)
        assert a.pads_thumb == b.pads_thumb and a.pads_index == b.pads_index


def test_flush_pad_is_the_one_fcl_finds_flush(hands):
    """The XHand primary pads' rounded normals leave part of the tip beyond them: a tip put with its
    primary pad flush on a flat face (pad on the face, normal into it) enters it by the pad overhang,
    more than the validity allowance, as FCL measures; the flush candidate enters it by nothing.
    Allegro and Inspire keep their primary pads."""
    from trimesh.geometry import align_vectors

    from p2popt.problems.pinch_starts import flush_pad, pad_overhang

    hand = hands("xhand")
    obj = load_object("box-100x100x12mm")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=False)
    q = hand.posture("open")
    wrist_T = hand.frame_poses(np.eye(4), q)
    for finger in ("thumb", "index"):
        f = hand.fingers[finger]
        k = flush_pad(hand, finger)
        assert k != 0
        tip_shapes = [i for i, s in enumerate(hand.shapes) if s.frame_id == f.tip_frame_id]
        for pad, expect in ((0, pad_overhang(hand, finger, 0)), (k, 0.0)):
            p, n = f.pads[pad], f.pad_normals[pad]
            # world_T_tip: the pad at the top face's centre (z = 6 mm), its outward normal along -z
            T_tip = align_vectors(n, [0.0, 0.0, -1.0])
            T_tip[:3, 3] = np.array([0.0, 0.0, 6e-3]) - T_tip[:3, :3] @ p
            world.set_configuration(T_tip @ np.linalg.inv(wrist_T[f.tip_frame_id]), q)
            pen = max(0.0, -world.min_distance(tip_shapes, activation=0.0, table=False))
            assert pen == pytest.approx(expect, abs=0.05e-3), (finger, pad)
        assert pad_overhang(hand, finger, 0) > tol.PENETRATION_MAX
    for name in ("allegro", "inspire"):
        assert (flush_pad(hands(name), "thumb"), flush_pad(hands(name), "index")) == (0, 0)


def test_starts_on_faces_longer_than_the_tip_use_the_flush_pads(hands):
    """Starts pinching a flat face longer than the fingertip is wide use the flush pads: every toast start
    (its 100 mm faces and its 12 x 100 mm sides) and the pen's starts across its axis (the strips of its
    tessellated side are 140 mm long); the pen's starts along the axis (its 10 mm end caps) and every nut
    start (faces of at most 8 mm) keep the primary pads."""
    hand = hands("xhand")
    flush = ((2,), (2,))
    toast = _pinch_starts(hand, load_object("toast"), True)
    seen = set()
    for k in range(12):
        g = toast.guess(k, 0)
        pts = [hand.pad_points_world(g.world_T_wrist, g.q, f, [0])[0][0] for f in ("thumb", "index")]
        seen.add(abs((pts[1] - pts[0])[2]) > 0.9 * np.linalg.norm(pts[1] - pts[0]))  # across the 12 mm
        assert (g.pads_thumb, g.pads_index) == flush
    assert seen == {True, False}
    pen = _pinch_starts(hand, load_object("pen"), True)
    axis = np.argmax(load_object("pen").mesh.extents)
    seen = set()
    for k in range(40):
        g = pen.guess(k, 0)
        pts = [hand.pad_points_world(g.world_T_wrist, g.q, f, [0])[0][0] for f in ("thumb", "index")]
        along = abs((pts[1] - pts[0])[axis]) > 0.9 * np.linalg.norm(pts[1] - pts[0])
        assert (g.pads_thumb, g.pads_index) == (((0,), (0,)) if along else flush), k
        seen.add(along)
    assert seen == {True, False}
    nut = _pinch_starts(hand, load_object("m4-nut"), True)
    assert all(nut.guess(k, 0).pads_thumb == (0,) for k in range(8))


def test_a_pinch_axis_the_hand_cannot_open_across_is_drawn_again(hands):
    """The 180 mm asparagus is longer than the XHand opens (169 mm): starts whose first drawn pinch axis runs
    along it (their first draw, remade here, is that wide) pinch it across instead, the aperture short of
    the largest; the pen (140 mm) is pinched along its axis when drawn so."""
    hand = hands("xhand")
    asparagus = _pinch_starts(hand, load_object("asparagus"), True)
    for seed, start in ((2, 3), (29, 4)):
        u, _ = asparagus._sample_axis(np.random.default_rng([seed, start]))
        proj = np.asarray(load_object("asparagus").mesh.vertices) @ u
        assert np.ptp(proj) + asparagus.clearance > asparagus.max_aperture
        g = asparagus.guess(start, seed)
        pts = [hand.pad_points_world(g.world_T_wrist, g.q, f, [0])[0][0] for f in ("thumb", "index")]
        assert np.linalg.norm(pts[1] - pts[0]) < 0.5 * asparagus.max_aperture
    pen = _pinch_starts(hand, load_object("pen"), True)
    g = pen.guess(1, 0)  # drawn along the axis (the end caps)
    pts = [hand.pad_points_world(g.world_T_wrist, g.q, f, [0])[0][0] for f in ("thumb", "index")]
    assert np.linalg.norm(pts[1] - pts[0]) > 0.14


def test_a_start_invalid_by_penetration_alone_is_backed_out(hands, monkeypatch):
    """Toast seed 5 start 12 ends its rounds with the thumb's tip link 0.99 mm inside a face (the rounds swap
    the tilted link's corners) and its contacts on the surface, antipodal: the back-out moves the thumb
    (and the index, if inside) to 0.4 mm and the same full check passes; a fresh FCL world and the real mesh
    agree. Without it the record is the rounds' invalid one; the wrist is the same in both."""
    from p2popt.problems import precise

    hand, obj = hands("xhand"), load_object("toast")
    pb = PreciseGraspProblem(hand, obj)
    g = pb.solve_start(12, 5)
    assert g.valid, g.reason
    pen, sd = _independent_check(hand, obj, g, table=False)
    assert pen["object"] <= tol.PENETRATION_MAX and np.all(np.abs(sd) <= tol.CONTACT_DISTANCE_MAX)
    assert pen["object"] == pytest.approx(precise.BACK_OUT_DEPTH, abs=0.05e-3)
    monkeypatch.setattr(precise, "_penetration_only", lambda ev: False)
    raw = pb.solve_start(12, 5)
    assert not raw.valid and raw.reason.startswith("object penetration")
    assert raw.wrist_position == g.wrist_position and raw.q != g.q
    assert raw.metrics.penetration_object > tol.PENETRATION_MAX


@pytest.mark.slow
def test_toast_starts_end_valid(hands):
    """The toast's first six starts (seed 0) all failed before the start placement and the flush pads
    (the tucked fingers inside, then the tips 1-2 mm inside its faces); now each ends valid, and a fresh
    FCL world and the real mesh agree."""
    hand = hands("xhand")
    obj = load_object("toast")
    pb = PreciseGraspProblem(hand, obj)
    for k in range(6):
        g = pb.solve_start(k, 0)
        assert g.valid, (k, g.reason)
        pen, sd = _independent_check(hand, obj, g, table=False)
        assert pen["object"] <= tol.PENETRATION_MAX
        assert np.all(np.abs(sd) <= tol.CONTACT_DISTANCE_MAX)


def test_problems_alike_share_their_nlp_and_give_their_own_records(hands):
    """Problems of one hand on objects with the same contact plane count and collision layout share one
    NLP and solver, and all share the starts' hand tables (read-only); a start solved on a problem that
    shares them gives the record of a problem that built its own."""
    import json
    from dataclasses import asdict

    from p2popt.problems import pinch_starts, precise

    hand = hands("xhand")
    pen, battery = PreciseGraspProblem(hand, load_object("pen")), PreciseGraspProblem(hand, load_object("aa-battery"))
    assert pen.n_planes == battery.n_planes and pen.solver is battery.solver and pen.nlp is battery.nlp
    nut = PreciseGraspProblem(hand, load_object("m4-nut"))
    assert nut.n_planes != pen.n_planes and nut.solver is not pen.solver
    assert nut.starts._table is pen.starts._table is battery.starts._table
    assert not pen.starts.apertures.flags.writeable and not pen.starts._wrist_frames(3).flags.writeable

    def record(g) -> str:
        d = asdict(g)
        d.pop("solve_time")
        return json.dumps(d, sort_keys=True, default=lambda v: np.asarray(v).tolist())

    shared = [record(battery.solve_start(k, 1)) for k in range(3)]
    precise._shared_nlp.cache_clear()
    pinch_starts._pinch_table.cache_clear()
    own = PreciseGraspProblem(hand, load_object("aa-battery"))
    assert own.solver is not battery.solver and own.starts._table is not battery.starts._table
    assert [record(own.solve_start(k, 1)) for k in range(3)] == shared
