"""Power grasps (DFC force closure, all fingers and the palm) and their approach trajectories."""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from p2popt.collision import CollisionWorld, deepest_self_penetration, power_self_pairs, validity_self_pairs
from p2popt.grasp import _cone_edges, friction_cone_edges, hull_epsilon, primitive_wrenches, q1_epsilon
from p2popt.objects import load_object
from p2popt.problems.power import (
    POWER_PENETRATION_MAX,
    PowerGraspProblem,
    PowerSettings,
    closure_refuted,
    force_closure,
)
from p2popt.problems.settings import with_options
from p2popt.problems.trajectories import attach_trajectories
from p2popt.results import SolveResult

MU = 0.5
# a valid start of seed 0 is within these many starts (measured with the SQP default over starts 0-5: xhand
# sphere 6/6 valid, xhand box 3/6, allegro sphere 6/6, allegro box 1/6)
MAX_STARTS = 6


@pytest.fixture(scope="module")
def power_grasps(hands, first_valid_start):
    out = {}
    for hand_name in ("xhand", "allegro"):
        for obj_name in ("sphere-60mm", "box-50x50x120mm"):
            hand, obj = hands(hand_name), load_object(obj_name)
            problem = PowerGraspProblem(hand, obj)
            out[(hand_name, obj_name)] = (hand, obj, problem, *first_valid_start(problem, MAX_STARTS))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("hand_name", ["xhand", "allegro"])
@pytest.mark.parametrize("obj_name", ["sphere-60mm", "box-50x50x120mm"])
def test_power_grasp_is_force_closure(power_grasps, hand_name, obj_name):
    """Q1 of the friction-cone edges > 0 (recomputed from the recorded contacts), the edge wrench
    matrix has full rank, and a fresh FCL world measures <= 1 mm penetration."""
    hand, obj, problem, g, tried = power_grasps[(hand_name, obj_name)]
    assert g is not None, [t.reason for t in tried]
    pts = np.array([c.point for c in g.contacts])
    n_in = np.array([c.normal for c in g.contacts])
    fingers = {c.finger for c in g.contacts} - {"palm"}
    assert "thumb" in fingers and len(fingers) >= 3
    assert q1_epsilon(pts, n_in, MU, problem.origin) > 0.0
    fc = force_closure(pts, n_in, MU, problem.origin)
    assert fc["sigma_min"] > 1e-3 and fc["q1"] == pytest.approx(g.metrics.q1)
    assert np.all(np.abs([c.distance for c in g.contacts]) <= 1e-3)
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=False, self_pairs=validity_self_pairs(hand))
    world.set_configuration(g.world_T_wrist, np.array(g.q))
    pen = world.penetration()
    assert max(pen.values()) <= POWER_PENETRATION_MAX, pen
    q = np.array(g.q)
    assert np.all(q >= hand.lower) and np.all(q <= hand.upper)


def test_force_closure_known_answers():
    """Two antipodal point contacts cannot resist a torque about their line (Q1 = 0); four contacts at
    the vertices of a regular tetrahedron on a unit sphere, pushing to the centre, are force closure."""
    p2 = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert force_closure(p2, -p2, MU, np.zeros(3))["q1"] == 0.0
    tet = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / np.sqrt(3)
    fc = force_closure(tet, -tet, MU, np.zeros(3))
    assert fc["q1"] > 0.05 and fc["sigma_min"] > 0.1
    # frictionless, pure normal forces through the centre resist no torque at all
    assert force_closure(tet, -tet, 1e-9, np.zeros(3))["q1"] < 1e-6


def test_a_refuted_closure_has_q1_below_the_bound():
    """``closure_refuted(W, b)`` only says yes where the 6-D hull's Q1 is below ``b`` (random contacts on a
    sphere and on a plane, 3-6 of them, mu 0.2-0.8), and it refutes most of the grasps whose origin is
    outside the hull (what the rounds meet most: Q1 = 0), so the hull is built far less often."""
    rng = np.random.default_rng(0)
    refuted = zero = 0
    for _ in range(300):
        k = int(rng.integers(3, 7))
        pts = rng.normal(size=(k, 3))
        if rng.uniform() < 0.3:
            pts[:, 2] = 0.0  # all on one plane, normals alike: no closure
            n_in = np.tile([0.0, 0.0, -1.0], (k, 1))
        else:
            pts /= np.linalg.norm(pts, axis=1, keepdims=True)
            n_in = -pts + rng.normal(size=(k, 3)) * 0.3
            n_in /= np.linalg.norm(n_in, axis=1, keepdims=True)
        mu = float(rng.uniform(0.2, 0.8))
        scale = float(np.max(np.linalg.norm(pts, axis=1)))
        W = primitive_wrenches(pts, n_in, mu, np.zeros(3), 8, torque_scale=scale)
        q1 = hull_epsilon(W.T)
        for bound in (1e-3, 0.05):
            if closure_refuted(W, bound):
                assert q1 < bound, (q1, bound)
                refuted += bound == 1e-3
        zero += q1 == 0.0
    assert zero > 50 and refuted >= 0.9 * zero, (refuted, zero)
    tet = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / np.sqrt(3)
    W = primitive_wrenches(tet, -tet, MU, np.zeros(3), 8, torque_scale=1.0)
    assert not closure_refuted(W, 1e-3)  # force closure: never refuted
    fc = force_closure(tet, -tet, MU, np.zeros(3), refute_below=1e-3)
    assert fc == force_closure(tet, -tet, MU, np.zeros(3))
    p2 = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert np.isnan(force_closure(p2, -p2, MU, np.zeros(3), refute_below=1e-3)["q1"])


def test_cone_edges_of_all_contacts_are_each_contacts_bit_for_bit():
    """The friction-cone edges of every contact made at once are each contact's :func:`friction_cone_edges`
    bit for bit (signs of zeros too), on random, axis-aligned and threshold normals of any length."""
    rng = np.random.default_rng(3)
    for trial in range(2000):
        normals = rng.normal(size=(int(rng.integers(1, 7)), 3)) * rng.uniform(0.5, 2.0)
        if trial % 5 == 0:
            normals[:, rng.integers(0, 3)] = 0.0
        if trial % 7 == 0:
            normals[0] = [rng.choice([-1.0, 1.0]) * 0.9, 0.1, 0.3]
        if trial % 11 == 0:
            normals[0] = [0.0, 0.0, -1.0]
        mu = float(rng.uniform(0.2, 0.8))
        each = np.concatenate([friction_cone_edges(c, mu, 8) for c in normals])
        at_once = _cone_edges(normals, mu, 8).reshape(-1, 3)
        assert np.array_equal(each, at_once) and np.array_equal(np.signbit(each), np.signbit(at_once)), trial


def test_hull_epsilon_is_the_triangulated_hulls_bit_for_bit():
    """Q1 from Qhull's merged facets (no triangulation) is Q1 from :class:`scipy.spatial.ConvexHull`'s
    triangulated facets bit for bit: closures, no closures, flat and degenerate wrench sets, bad input."""
    from scipy.spatial import ConvexHull

    def triangulated(W):
        try:
            return float(max((-ConvexHull(W).equations[:, -1]).min(), 0.0))
        except Exception:
            return 0.0

    rng = np.random.default_rng(5)
    closures = 0
    for trial in range(200):
        k = int(rng.integers(2, 7))
        pts = rng.normal(size=(k, 3))
        if trial % 4 == 0:
            pts[:, 2] = 0.0
            n_in = np.tile([0.0, 0.0, -1.0], (k, 1))
        else:
            pts /= np.linalg.norm(pts, axis=1, keepdims=True)
            n_in = -pts + rng.normal(size=(k, 3)) * 0.3
        W = primitive_wrenches(pts, n_in, float(rng.uniform(0.2, 0.8)), np.zeros(3), 8, torque_scale=1.0).T
        q1 = hull_epsilon(W)
        assert q1 == triangulated(W), trial
        closures += q1 > 0
    assert closures > 20
    for W in (np.zeros((10, 6)), np.ones((3, 6)), np.vstack([np.eye(6), -np.eye(6)]), np.full((8, 6), np.nan)):
        assert hull_epsilon(W) == triangulated(W)


def test_quick_round_checks_give_the_full_checks_verdicts(allegro_sphere_paths, allegro_sphere_grasp):
    """The rounds' quick check (closure refuted by a direction before any hull, Q1 left out where the
    touching fingers or penetration already reject) gives the full check's verdict at every start and
    solved state of 3 starts."""
    _, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    for k in range(3):
        gs = pb.initial_guess(k, 0)
        g = allegro_sphere_grasp("sqp", k)
        for T, q in ((gs.world_T_wrist, gs.q), (g.world_T_wrist, np.array(g.q))):
            full, quick = pb.evaluate(T, q), pb.evaluate(T, q, quick=True)
            assert quick.valid == full.valid, (k, full.reasons, quick.reasons)
            assert {r.split(" (")[0] for r in quick.reasons} <= {r.split(" (")[0] for r in full.reasons}


def test_snap_point_jacobian_is_the_kinematics_derivative(allegro_sphere_paths):
    """The snap's analytic point Jacobian equals central differences of the forward kinematics (a point
    fixed to each fingertip frame), and only the finger's own joints move it."""
    hand, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    gs = pb.initial_guess(0, 0)
    T, q = gs.world_T_wrist, gs.q
    for f in hand.fingers.values():
        R, t = hand.frame_pose(T, q, f.tip_frame_id)
        local = np.array([0.004, -0.003, 0.01])
        J = pb._point_jacobian(T, q, f.tip_frame_id, R @ local + t)
        fd = np.zeros_like(J)
        for j in range(len(q)):
            dq = np.zeros(len(q))
            dq[j] = 1e-6
            (Rp, tp), (Rm, tm) = hand.frame_pose(T, q + dq, f.tip_frame_id), hand.frame_pose(T, q - dq, f.tip_frame_id)
            fd[:, j] = (Rp @ local + tp - Rm @ local - tm) / 2e-6
        np.testing.assert_allclose(J, fd, atol=1e-8)
        others = np.setdiff1d(np.arange(len(q)), f.q_indices)
        assert np.all(J[:, others] == 0.0)


def test_aimed_candidates_are_the_kinematics_at_the_start(allegro_sphere_paths):
    """The aimed candidates' pad points, made once per problem with the root at the origin and moved by a
    start's root pose, are the forward kinematics at that pose (to round-off)."""
    hand, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    T = pb.initial_guess(2, 1).world_T_wrist
    q_open = hand.posture("open")
    for f in hand.fingers.values():
        for k, qc in enumerate(pb._aims[f.name]):
            qq = q_open.copy()
            qq[np.asarray(f.q_indices)] = qc
            R, p = hand.frame_pose(T, qq, f.tip_frame_id)
            np.testing.assert_allclose(pb._aim_pads[f.name][k] @ T[:3, :3].T + T[:3, 3], R @ f.pads[0] + p,
                                       atol=1e-12)


def test_closing_paths_are_the_hands_and_shared_by_its_problems(allegro_sphere_paths):
    """A closing path depends on the hand alone: the two problems of the sphere (and any object's) get the same
    path object for a finger and target, and a path made again from nothing is the same bit for bit."""
    from p2popt.problems import power_starts

    hand, _, paths = allegro_sphere_paths
    a, b = paths["sqp"], paths["ipopt"]
    for f in hand.fingers.values():
        target = a._aims[f.name][1]
        q = a.q_closed.copy()
        q[np.asarray(f.q_indices)] = target
        got = a._path(f, q)
        assert b._path(f, q) is got
        saved = dict(power_starts._PER_HAND[hand])
        try:
            power_starts._PER_HAND[hand].clear()
            fresh = b._path(f, q)
        finally:
            power_starts._PER_HAND[hand].clear()
            power_starts._PER_HAND[hand].update(saved)
        assert fresh is not got
        assert np.array_equal(fresh.points, got.points) and np.array_equal(fresh.centres, got.centres)
        assert np.array_equal(fresh.support.local, got.support.local)


def test_closing_distance_bounds_are_below_fcl_and_change_no_start(allegro_sphere_paths):
    """The closing's distance bounds, per shape at its grid postures and at postures between them (where
    the bisection asks), are never above FCL's distance of the shape to the sphere (every finger, its
    aimed target, 3 starts), and starts made with them are the starts made by asking FCL about every
    shape at every posture, bit for bit (sphere and cube)."""
    from p2popt.problems import power_starts

    hand, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    for k in range(3):
        T = pb.initial_guess(k, 0).world_T_wrist
        target = pb._aimed_targets(T)
        q_open = hand.posture("open")
        for f in hand.fingers.values():
            path = pb._path(f, target)
            low = pb._path_bounds(T, path, (), q_open)
            shapes = hand.shapes_of([f.name])
            idx = np.asarray(f.q_indices)
            grid = np.linspace(0.0, 1.0, power_starts.CLOSING_GRID)
            for j, lam in enumerate(np.concatenate([grid, grid[:-1] + 0.37 / (len(grid) - 1)])):
                qq = q_open.copy()
                qq[idx] = q_open[idx] + lam * (target[idx] - q_open[idx])
                pb.world.set_configuration(T, qq)
                fcl = [pb.world.min_distance([i]) for i in shapes]
                if j < len(grid):
                    assert low[j] <= min(fcl) + 1e-9, (f.name, j)
                poses = np.array([pb.world.shape_pose(i) for i in shapes])
                sup = path.support
                W = np.einsum("pij,pj->pi", poses[sup.slot, :3, :3], sup.local) + poses[sup.slot, :3, 3]
                per_shape = pb._shape_bounds(W[None], poses[None, :, :3, 3], sup)[0]
                assert np.all(per_shape <= np.array(fcl) + 1e-9), (f.name, j)
    for problem in (pb, PowerGraspProblem(hand, load_object("cube-40mm"))):
        with_bounds = [problem.initial_guess(k, 1) for k in range(4)]
        plain = copy.copy(problem)
        plain._shape_bounds = lambda W, C, sup, planes=None: np.full(C.shape[:2], -np.inf)
        for k, g in enumerate(with_bounds):
            h = plain.initial_guess(k, 1)
            assert np.array_equal(g.q, h.q) and np.array_equal(g.world_T_wrist, h.world_T_wrist), k


def test_closed_fingers_stop_at_least_touch_from_the_object(allegro_sphere_paths):
    """Each finger of a start closes to a posture at least ``touch`` from the sphere (FCL) unless it
    touched in the ``open`` posture already, and its next grid step would be closer than ``touch`` or
    further than its path (3 starts)."""
    hand, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    q_open = hand.posture("open")
    touch = pb.settings.touch
    for k in range(3):
        T = pb.initial_guess(k, 0).world_T_wrist
        target = pb._aimed_targets(T)
        q = pb._close_fingers(T, target)
        pb.world.set_configuration(T, q)
        for f in hand.fingers.values():
            idx = np.asarray(f.q_indices)
            span = target[idx] - q_open[idx]
            lam = float(np.max((q[idx] - q_open[idx]) / np.where(span != 0, span, np.inf)))
            if lam > 0:
                d = pb.world.min_distance(hand.shapes_of([f.name]), table=pb.table)
                if f.name == "thumb":
                    others = [i for i, sh in enumerate(hand.shapes) if sh.finger not in ("thumb", "palm")]
                    d = min(d, pb.world.min_pair_distance([(a, b) for a in hand.shapes_of(["thumb"]) for b in others]))
                assert d >= touch, (k, f.name, lam, d)


def test_power_self_pairs_skip_overlaps_in_open_posture(hands):
    hand = hands("allegro")
    pairs = power_self_pairs(hand)
    world = CollisionWorld(hand, self_pairs=pairs)
    world.set_configuration(np.eye(4), hand.posture("open"))
    assert pairs and all(w.distance >= 1e-3 for w in world.witnesses(object_=False, table=False))
    assert all(hand.shapes[a].finger != hand.shapes[b].finger for a, b in pairs)


def _crossed_allegro(hand):
    """Allegro joints ``(16,)`` with the index and middle fingers abducted toward each other (0.47 rad
    each) and flexed (MCP 1.0 rad, PIP/DIP 0.4 rad): their proximal links cross."""
    q = hand.posture("open").copy()
    qi, qm = hand.fingers["index"].q_indices, hand.fingers["middle"].q_indices
    q[qi[0]], q[qm[0]] = -0.47, 0.47
    q[qi[1]] = q[qm[1]] = 1.0
    q[qi[2:]] = q[qm[2:]] = 0.4
    return q


def test_validity_self_pairs_cover_every_finger_link_but_adjacent_ones(hands):
    """Every shape pair of different fingers (palm included) that is not parent-child and not touching
    in the open posture is checked: a superset of the NLP's distal pairs; none penetrates when open."""
    hand = hands("allegro")
    pairs = validity_self_pairs(hand)
    assert set(power_self_pairs(hand)) < set(pairs)
    links = {(hand.shapes[a].link, hand.shapes[b].link) for a, b in pairs}
    assert ("link_1.0", "link_5.0") in links and ("link_2.0", "link_6.0") in links  # index/middle proximal
    assert ("palm_link", "link_0.0") not in links and ("palm_link", "link_4.0") not in links  # parent-child
    world = CollisionWorld(hand, self_pairs=pairs)
    world.set_configuration(np.eye(4), hand.posture("open"))
    assert deepest_self_penetration(world) == (0.0, None)


def test_crossed_fingers_are_an_invalid_power_grasp(hands):
    """Index and middle crossed (real Allegro model, FCL): the distal-only NLP pairs see nothing, the
    validity check finds the proximal links interpenetrating by ~23 mm and says which ones."""
    hand = hands("allegro")
    q = _crossed_allegro(hand)
    nlp_world = CollisionWorld(hand, self_pairs=power_self_pairs(hand))
    nlp_world.set_configuration(np.eye(4), q)
    assert nlp_world.penetration()["self"] <= POWER_PENETRATION_MAX
    problem = PowerGraspProblem(hand, load_object("sphere-60mm"))
    ev = problem.evaluate(np.eye(4), q)
    assert not ev.valid
    assert ev.metrics.penetration_self > 0.015
    assert "self penetration (22." in ev.reason and "(index) / link_6.0 (middle)" in ev.reason, ev.reason
    assert problem.evaluate(np.eye(4), hand.posture("open")).metrics.penetration_self == 0.0


@pytest.mark.slow
def test_no_valid_power_grasp_has_fingers_interpenetrating(hands):
    """`solve power --hand allegro --object cylinder-30x80mm --starts 16 --seed 0 --rounds 24`: start 8
    used to end valid at round 23 with the middle and ring links overlapping by 7.2 mm (FCL; the
    distal-only pairs saw 0 mm). Now a valid end has no link pair of different fingers deeper than
    ``penetration_max``, and the recorded self penetration is that depth."""
    hand = hands("allegro")
    problem = PowerGraspProblem(hand, load_object("cylinder-30x80mm"), PowerSettings(rounds=24))
    g = problem.solve_start(8, seed=0)
    world = CollisionWorld(hand, self_pairs=validity_self_pairs(hand))
    world.set_configuration(g.world_T_wrist, np.array(g.q))
    depth, _ = deepest_self_penetration(world)
    assert g.metrics.penetration_self == pytest.approx(depth, abs=1e-9)
    assert not g.valid or depth <= POWER_PENETRATION_MAX, (g.reason, depth)
    if depth > POWER_PENETRATION_MAX:
        assert "self penetration" in g.reason


@pytest.mark.slow
def test_power_result_has_trajectory_and_round_trips(power_grasps, tmp_path):
    """A solve's best valid power grasp gets its approach trajectory (open -> pre-grasp -> grasp ->
    squeeze, every finger with a contact backing off along its normal) and survives JSON."""
    hand, obj, problem, g, _ = power_grasps[("xhand", "sphere-60mm")]
    result = problem.solve(starts=1, seed=0)
    assert result.success, result.reason
    result = attach_trajectories(result, hand, obj, max_grasps=1)
    traj = result.best.trajectory
    assert traj is not None, result.extra["trajectories"]
    assert list(dict.fromkeys(traj.phase)) == ["open", "pregrasp", "grasp", "squeeze"]
    Q = np.array(traj.q)
    assert Q.shape == (len(traj.t), hand.nq_fingers)
    assert np.all(Q >= hand.lower) and np.all(Q <= hand.upper)
    k_grasp = max(k for k, p in enumerate(traj.phase) if p == "grasp")
    np.testing.assert_allclose(Q[k_grasp], result.best.q, atol=1e-9)
    back = SolveResult.load(result.save(tmp_path / "power.json"))
    assert back.problem == "power"
    assert back.best.metrics.q1 == pytest.approx(result.best.metrics.q1)
    np.testing.assert_allclose(np.array(back.best.trajectory.q), Q)


@pytest.fixture(scope="module")
def allegro_sphere_paths(hands):
    """Allegro on the 60 mm sphere, one problem per NLP solver path (same starts, same check)."""
    hand, obj = hands("allegro"), load_object("sphere-60mm")
    return hand, obj, {name: PowerGraspProblem(hand, obj, with_options(PowerSettings(), solver=name))
                       for name in ("ipopt", "sqp")}


@pytest.fixture(scope="module")
def allegro_sphere_grasp(allegro_sphere_paths):
    """``allegro_sphere_grasp(solver, k)``: start ``k`` of seed 0 solved by that path's sphere problem, once per
    module (a start's solve is deterministic, ``test_sqp_power_same_seed_same_grasp``; the tests only read it)."""
    _, _, paths = allegro_sphere_paths
    cache = {}

    def get(solver: str, k: int):
        if (solver, k) not in cache:
            cache[(solver, k)] = paths[solver].solve_start(k, 0)
        return cache[(solver, k)]

    return get


def test_sqp_power_grasp_passes_the_same_check(allegro_sphere_paths, allegro_sphere_grasp):
    """A valid grasp of the SQP path re-checked by the IPOPT path's problem (FCL + the real mesh) gets the
    same verdict and figures, and a fresh FCL world with every finger-link pair measures <= 1 mm."""
    hand, obj, paths = allegro_sphere_paths
    g = allegro_sphere_grasp("sqp", 0)
    assert g.valid, g.reason
    assert g.status != "not run" and g.iterations > 0  # the DFC NLP ran
    ev = paths["ipopt"].evaluate(g.world_T_wrist, np.array(g.q))
    assert ev.valid and ev.metrics.q1 == pytest.approx(g.metrics.q1, rel=1e-12)
    assert ev.metrics.q1 > paths["ipopt"].settings.q1_min
    assert [c.finger for c in ev.contacts] == [c.finger for c in g.contacts]
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=False, self_pairs=validity_self_pairs(hand))
    world.set_configuration(g.world_T_wrist, np.array(g.q))
    assert max(world.penetration().values()) <= POWER_PENETRATION_MAX
    assert np.all(np.abs([c.distance for c in g.contacts]) <= 1e-3)


def test_sqp_power_same_seed_same_grasp(allegro_sphere_paths):
    _, _, paths = allegro_sphere_paths
    a, b = (paths["sqp"].solve_start(1, seed=3) for _ in range(2))
    assert (a.valid, a.iterations, a.rounds, a.reason) == (b.valid, b.iterations, b.rounds, b.reason)
    assert a.q == b.q and a.wrist_position == b.wrist_position and a.wrist_quaternion_wxyz == b.wrist_quaternion_wxyz


def test_power_records_do_not_depend_on_what_ran_before(hands, objects, without_timings):
    """Seeded starts give bit-identical records in any order, on a problem built after another one solved, and
    solved twice. Start 13 of seed 6 on the cube overlaps two tip spheres (FCL's EPA answered that with one of
    two witness pairs depending on the allocator's state: its record changed in about 1 of 12 repetitions)."""
    hand, obj = hands("allegro"), objects("cube-40mm")
    keys = [(6, 13), (0, 5), (0, 2)]
    a = PowerGraspProblem(hand, obj)
    first = {key: without_timings(asdict(a.solve_start(key[1], seed=key[0]))) for key in keys}
    b = PowerGraspProblem(hand, obj)
    again = {key: without_timings(asdict(b.solve_start(key[1], seed=key[0]))) for key in reversed(keys)}
    twice = without_timings(asdict(a.solve_start(13, seed=6)))
    assert repr(again) == repr({key: first[key] for key in reversed(keys)}) and repr(twice) == repr(first[(6, 13)])


def test_palm_refutation_rejects_only_rounds_the_check_rejects_and_moves_no_record(allegro_sphere_paths, monkeypatch):
    """A round refuted by the palm's penetration (before the snap and the check) is one that the check
    would reject: with the refutation only observed (every round snapped and checked) each refuted round's
    candidate fails accept, and the start's records are the same bit for bit."""
    import p2popt.problems.power as power_module

    _, _, paths = allegro_sphere_paths
    problem = paths["sqp"]
    run = power_module.run_rounds
    starts = (1,)  # seed 0: start 1 has 4 refuted rounds of its 8
    plain = [asdict(problem.solve_start(k, seed=0)) for k in starts]
    said, verdicts = [], []

    def observed(solver, hooks, state, rounds, accept=None, refute=None, **kw):
        def watch(current, st, x):
            said.append(refute(current, st, x))
            return False

        def judge(current, candidate, call):
            ok = accept(current, candidate, call)
            verdicts.append((said[-1], ok))
            return ok

        return run(solver, hooks, state, rounds, accept=judge, refute=watch, **kw)

    monkeypatch.setattr(power_module, "run_rounds", observed)
    checked = [asdict(problem.solve_start(k, seed=0)) for k in starts]
    for a, b in zip(plain, checked, strict=True):
        a.pop("solve_time"), b.pop("solve_time")
        assert json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)  # NaN too
    assert sum(r for r, _ in verdicts) >= 3  # the refutation fires on these starts
    assert all(not ok for r, ok in verdicts if r)  # and only where the check rejects


def test_power_residuals_are_the_objective(allegro_sphere_paths):
    """The Gauss-Newton model's residuals r give f = ||r||^2 + w_slack sum(slack) at any point."""
    _, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    nlp = pb.nlp
    import casadi as ca

    fn = ca.Function("check", [nlp.x, nlp.p], [nlp.f, ca.sumsqr(nlp.residual)])
    rng = np.random.default_rng(0)
    guess = pb.initial_guess(0, 0)
    frames = pb.hand.frame_poses(guess.world_T_wrist, guess.q)
    pb.world.set_frame_poses(frames)
    values, _ = pb._values(guess.world_T_wrist[:3, :3], guess.q, frames)
    p = pb._params.pack(values)
    slack_w = pb.settings.w_slack
    for _ in range(3):
        x = np.concatenate([guess.world_T_wrist[:3, 3] + rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1,
                            guess.q + rng.normal(size=len(guess.q)) * 0.1, rng.uniform(0, 2, pb.n_contacts)])
        f, rr = (float(v) for v in fn(x, p))
        assert f == pytest.approx(rr + slack_w * x[-pb.n_contacts:].sum(), rel=1e-9)


def test_round_start_distances_are_the_nlp_contact_rows(allegro_sphere_paths):
    """``_phi`` (the contact rows alone, through their function's buffer) gives the NLP's own contact rows
    (millimetres) divided by 1000, bit for bit, at the round's point with zero slacks."""
    _, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    import casadi as ca

    g = ca.Function("g", [pb.nlp.x, pb.nlp.p], [pb.nlp.g])
    guess = pb.initial_guess(0, 0)
    frames = pb.hand.frame_poses(guess.world_T_wrist, guess.q)
    pb.world.set_frame_poses(frames)
    p = pb._params.pack(pb._values(guess.world_T_wrist[:3, :3], guess.q, frames)[0])
    rng = np.random.default_rng(2)
    for _ in range(3):
        x = np.concatenate([guess.world_T_wrist[:3, 3] + rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1,
                            guess.q + rng.normal(size=len(guess.q)) * 0.1])
        rows = np.asarray(g(np.concatenate([x, np.zeros(pb.n_contacts)]), p)).ravel()[: pb.n_contacts]
        assert np.array_equal(pb._phi(p, x), rows / 1000.0)


def test_aimed_starts_put_the_fingertips_nearer_the_object(allegro_sphere_paths):
    """Aimed closing (each finger toward the candidate posture whose pad lands nearest the surface, the
    thumb last and stopped by the closed fingers) leaves the fingertips nearer the sphere than closing
    toward a fist (sum over fingers, every one of 4 starts), and no start penetrates the object or
    itself by more than 1 mm."""
    hand, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    fist = copy.copy(pb)  # the same built problem, starts closed toward a fist
    fist.settings = replace(pb.settings, closing="fist")
    for k in range(4):
        d = {}
        for name, problem in (("aimed", pb), ("fist", fist)):
            gs = problem.initial_guess(k, 0)
            pb.world.set_configuration(gs.world_T_wrist, gs.q)
            d[name] = sum(pb.world.min_distance(pb._tip_of[f], table=False) for f in hand.fingers)
            if name == "aimed":
                ev = pb.evaluate(gs.world_T_wrist, gs.q)
                assert max(ev.metrics.penetration_object, ev.metrics.penetration_self) <= POWER_PENETRATION_MAX
        assert d["aimed"] < d["fist"], (k, d)


@pytest.mark.slow
def test_both_paths_find_power_grasps_on_the_same_objects(allegro_sphere_paths, allegro_sphere_grasp):
    """Allegro, seed 0, starts 0-3: the SQP path finds a valid power grasp on each object where IPOPT does
    (and IPOPT where the SQP does), the valid counts within 2 of 4 starts."""
    hand, _, paths = allegro_sphere_paths
    for name in ("sphere-60mm", "cube-40mm"):
        n = {}
        for solver in ("ipopt", "sqp"):
            if name == "sphere-60mm":
                n[solver] = sum(allegro_sphere_grasp(solver, k).valid for k in range(4))
                continue
            pb = PowerGraspProblem(hand, load_object(name), with_options(PowerSettings(), solver=solver))
            n[solver] = sum(pb.solve_start(k, 0).valid for k in range(4))
        assert (n["ipopt"] > 0) == (n["sqp"] > 0), (name, n)
        assert abs(n["ipopt"] - n["sqp"]) <= 2, (name, n)


def test_a_nan_force_closure_figure_is_not_a_valid_grasp(allegro_sphere_paths, allegro_sphere_grasp, monkeypatch):
    """The full check rejects a grasp whose Q1 comes out NaN (only the quick round check may leave Q1 out,
    and only where the grasp is already rejected)."""
    import p2popt.problems.power as power_module

    _, _, paths = allegro_sphere_paths
    pb = paths["sqp"]
    g = allegro_sphere_grasp("sqp", 0)
    assert g.valid, g.reason
    T, q = g.world_T_wrist, np.array(g.q)
    assert pb.evaluate(T, q).valid and pb.evaluate(T, q, quick=True).valid
    monkeypatch.setattr(power_module, "force_closure", lambda *a, **k: {"q1": float("nan"), "sigma_min": 0.0})
    for quick in (False, True):
        ev = pb.evaluate(T, q, quick=quick)
        assert not ev.valid and any(r.startswith("not force closure") for r in ev.reasons), ev.reasons


def test_starts_put_the_fingers_across_an_elongated_object():
    """The long axis of the 30 x 80 mm cylinder is its z axis (none for the cube and the sphere); a side
    approach puts the fingers across it (within ~15 degrees of ``v x z``, both signs drawn), an approach
    along it keeps a random roll; every finger direction is a unit vector perpendicular to the approach."""
    from p2popt.problems.power_starts import PowerStarts

    def starts_of(name):
        s = PowerStarts.__new__(PowerStarts)  # the start sampling needs only the object
        s.obj = load_object(name)
        return s

    cyl = starts_of("cylinder-30x80mm")
    assert abs(abs(cyl._long_axis() @ [0, 0, 1]) - 1) < 1e-9
    assert starts_of("cube-40mm")._long_axis() is None and starts_of("sphere-60mm")._long_axis() is None
    rng = np.random.default_rng(0)
    signs = []
    for _ in range(200):
        t = rng.uniform(0, 2 * np.pi)
        v = np.array([np.cos(t), np.sin(t), 0.3 * rng.uniform(-1, 1)])  # at most 17 degrees off the side
        v /= np.linalg.norm(v)
        f = cyl._sample_finger_direction(v, rng)
        across = np.cross(v, [0, 0, 1])
        across /= np.linalg.norm(across)
        assert abs(np.linalg.norm(f) - 1) < 1e-12 and abs(f @ v) < 1e-12
        assert abs(f[2]) < np.sin(np.radians(15)), f
        signs.append(np.sign(f @ across))
    assert set(signs) == {-1.0, 1.0}
    along = [cyl._sample_finger_direction(np.array([0.0, 0.0, 1.0]), rng) for _ in range(20)]
    assert max(abs(f @ [1, 0, 0]) for f in along) > 0.9 and max(abs(f @ [0, 1, 0]) for f in along) > 0.9


def test_power_problems_alike_share_their_nlp_and_give_their_own_records(hands, objects, without_timings):
    """Power problems of one hand on objects with the same contact plane count and collision layout (the sphere
    and the cylinder: 48 planes, one piece) share one NLP and solver, each with its own witness rows on its own
    world; a start solved on a problem that shares them gives the record of a problem that built its own."""
    from p2popt.problems import power

    hand = hands("allegro")
    sphere = PowerGraspProblem(hand, objects("sphere-60mm"))
    cylinder = PowerGraspProblem(hand, objects("cylinder-30x80mm"))
    assert sphere.n_planes == cylinder.n_planes and sphere.solver is cylinder.solver and sphere.nlp is cylinder.nlp
    assert cylinder.witness_rows.world is cylinder.world and sphere.witness_rows.world is sphere.world
    cube = PowerGraspProblem(hand, objects("cube-40mm"))
    assert cube.n_planes != sphere.n_planes and cube.solver is not sphere.solver
    shared = repr(without_timings(asdict(cylinder.solve_start(0, seed=1))))
    power._shared_nlp.cache_clear()
    own = PowerGraspProblem(hand, objects("cylinder-30x80mm"))
    assert own.solver is not cylinder.solver
    assert repr(without_timings(asdict(own.solve_start(0, seed=1)))) == shared
