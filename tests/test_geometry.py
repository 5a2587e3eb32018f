"""Collision witnesses, grasp metrics and the smooth SDF against analytic truth."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import trimesh

from p2popt.collision import CollisionWorld, default_self_pairs
from p2popt.grasp import antipodal_angles, e_precise, grasp_map, q1_epsilon, wrench_residual
from p2popt.objects import load_object
from p2popt.surface import SmoothPolytopeSDF, local_sdf_expr, select_planes


# ---------------------------------------------------------------------------------- grasp metrics
def test_grasp_map_shape_and_torque():
    pts = np.array([[0.01, 0, 0], [-0.01, 0, 0]])
    G = grasp_map(pts)
    assert G.shape == (6, 6)
    f = np.array([0, 1.0, 0])
    assert np.allclose(G[:, :3] @ f, np.concatenate([f, np.cross(pts[0], f)]))


def test_antipodal_pinch_has_zero_energy_and_offset_pinch_does_not():
    r = 0.015
    pts = np.array([[r, 0, 0], [-r, 0, 0]])
    inward = -pts / r
    assert e_precise(pts, inward) < 1e-15
    assert wrench_residual(pts, inward) < 1e-9
    a_t, a_i = antipodal_angles(pts[0], inward[0], pts[1], inward[1])
    assert a_t < 1e-9 and a_i < 1e-9
    # rotate one contact 20 degrees around the sphere: forces no longer balance
    th = np.radians(20)
    p2 = np.array([-r * np.cos(th), r * np.sin(th), 0])
    pts2 = np.array([pts[0], p2])
    inward2 = -pts2 / r
    e = e_precise(pts2, inward2)
    assert e == pytest.approx(np.linalg.norm(inward2.sum(axis=0)), rel=1e-9)  # torques vanish on a sphere
    assert e == pytest.approx(2 * np.sin(th / 2), rel=1e-9)
    a_t, a_i = antipodal_angles(pts2[0], inward2[0], pts2[1], inward2[1])
    assert a_t == pytest.approx(th / 2, abs=1e-9) and a_i == pytest.approx(th / 2, abs=1e-9)


def test_grasp_metrics_equal_their_definitions_bit_for_bit():
    """``grasp_map``, ``E_precise`` and the wrench residual, built without per-contact blocks and
    ``np.cross``, give exactly the numbers of their definitions (blocks ``[I; [x - o]x]``, ``np.cross``,
    NNLS), also for contacts on the axes (signed zeros)."""
    from scipy.optimize import nnls

    from p2popt.grasp import skew

    rng = np.random.default_rng(2)
    for trial in range(2000):
        k = int(rng.integers(1, 6))
        pts = rng.normal(size=(k, 3)) * 10.0 ** rng.uniform(-3, 0)
        if trial % 5 == 0:
            pts[:, rng.integers(3)] = 0.0
        n = rng.normal(size=(k, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        o = rng.normal(size=3) * 0.01
        G = np.hstack([np.vstack([np.eye(3), skew(p - o)]) for p in pts])
        assert np.array_equal(grasp_map(pts, o), G) and np.array_equal(np.signbit(grasp_map(pts, o)), np.signbit(G))
        assert e_precise(pts, n, o) == float(np.linalg.norm(G @ n.reshape(-1)))
        W = np.vstack([n.T, np.cross(pts - o, n).T])
        f, _ = nnls(np.vstack([W, 1e3 * np.ones((1, k))]), np.concatenate([np.zeros(6), [1e3 * k]]))
        assert wrench_residual(pts, n, o) == float(np.linalg.norm(W @ f))


def test_q1_force_closure():
    r = 0.02
    # three contacts 120 degrees apart in a plane with friction: not closure out of plane torques...
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    pts = r * dirs
    assert q1_epsilon(pts, -dirs, mu=0.5) > 0.0  # six-face box grasp with friction: force closure
    two = q1_epsilon(pts[:2], -dirs[:2], mu=0.0)
    assert two == 0.0  # frictionless two-finger pinch cannot resist tangential forces


# ---------------------------------------------------------------------------------- FCL witnesses
def test_witnesses_match_analytic_distances(hands):
    """A cube object and the xhand: FCL signed distances agree with the linearisation and with trimesh."""
    hand = hands("xhand")
    obj = load_object("cube-20mm")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=False)
    q = hand.posture("open")
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(60):
        T = np.eye(4)
        T[:3, 3] = rng.uniform(-0.12, 0.02, size=3)
        world.set_configuration(T, q)
        for w in world.witnesses(activation=0.05, table=False, self_collision=False):
            # the linearised distance at the iterate equals the FCL distance
            assert w.normal @ (w.p_hand - w.p_other) == pytest.approx(w.distance, abs=2e-6)
            if 1e-4 < w.distance < 0.01:
                # a separated witness point on the hand is outside the cube by the same distance (GJK is
                # accurate near contact, which is where the NLP uses it)
                _, sd, _ = obj.closest(w.p_hand[None, :])
                assert sd[0] == pytest.approx(w.distance, abs=1e-5)
                checked += 1
    assert checked > 5


def test_table_penetration_is_measured(hands):
    hand = hands("xhand")
    world = CollisionWorld(hand, table=True)
    T = np.eye(4)
    T[:3, 3] = [0, 0, -0.004]  # wrist flange 4 mm below the table top
    world.set_configuration(T, hand.posture("open"))
    pen = world.penetration()
    lowest = min(
        (world.shape_pose(i)[:3, :3] @ s.vertices.T).T[:, 2].min() + world.shape_pose(i)[2, 3]
        for i, s in enumerate(hand.shapes)
    )
    assert pen["table"] == pytest.approx(-lowest, abs=2e-5)


def test_default_self_pairs_exclude_overlapping_neighbours(hands):
    hand = hands("xhand")
    pairs = default_self_pairs(hand)
    assert pairs
    world = CollisionWorld(hand, self_pairs=pairs)
    world.set_configuration(np.eye(4), hand.posture("open"))
    assert world.penetration()["self"] == 0.0


def test_penetration_box_pruning_changes_no_figure(hands):
    """The penetration check skips pairs whose enclosing boxes are apart: on random configurations near
    an object (allegro: sphere tips; xhand: boxes and convex links) it reports exactly what every
    bounding-sphere candidate measured by FCL gives, and it does skip pairs."""
    rng = np.random.default_rng(3)
    obj = load_object("cube-40mm")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    for name in ("xhand", "allegro"):
        hand = hands(name)
        pairs = default_self_pairs(hand, distal=None, other_fingers=None)
        world = CollisionWorld(hand, pieces, table=True, self_pairs=pairs)
        pruned = 0
        for _ in range(40):
            T = np.eye(4)
            T[:3, 3] = obj.mesh.centroid + rng.normal(0.0, 0.05, 3)
            world.set_configuration(T, rng.uniform(hand.lower, hand.upper))
            every = world.witnesses(activation=0.0)
            want = {"object": 0.0, "table": 0.0, "self": 0.0}
            for w in every:
                key = "object" if w.other.startswith("object") else ("table" if w.other == "table" else "self")
                want[key] = max(want[key], -w.distance)
            assert world.penetration() == want
            pruned += len(every) - len(world.witnesses(activation=0.0, boxes=True))
        assert pruned > 0


def test_shared_worlds_answer_like_fresh_ones(hands):
    """A world made with ``sharing`` (the validity check's, more self pairs) and the NLP world it shares FCL
    objects, placement and answered queries with: in either order of queries, at a kept placement (same
    key) and after moving, the penetration figures, the deepest self pair and every witness equal those of
    fresh independent worlds at the same configuration, and the penetration check measures fewer pairs
    than every candidate."""
    from p2popt.collision import deepest_self_penetration

    rng = np.random.default_rng(7)
    obj = load_object("cube-40mm")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    for name in ("xhand", "allegro"):
        hand = hands(name)
        few, every_pair = default_self_pairs(hand), default_self_pairs(hand, distal=None, other_fingers=None)
        nlp = CollisionWorld(hand, pieces, table=True, self_pairs=few)
        check = nlp.sharing(every_pair)
        assert check.self_pairs == tuple(every_pair) and nlp.self_pairs == tuple(few)
        skipped = 0
        for trial in range(30):
            T = np.eye(4)
            T[:3, 3] = obj.mesh.centroid + rng.normal(0.0, 0.04, 3)
            T[2, 3] = max(T[2, 3], 0.0)
            frames = hand.frame_poses(T, rng.uniform(hand.lower, hand.upper))
            fresh_nlp = CollisionWorld(hand, pieces, table=True, self_pairs=few)
            fresh_check = CollisionWorld(hand, pieces, table=True, self_pairs=every_pair)
            fresh_nlp.set_frame_poses(frames)
            fresh_check.set_frame_poses(frames)
            if trial % 2:  # the NLP world's witnesses first, then the check at the same placement
                nlp.set_frame_poses(frames, key=frames)
                ws = nlp.witnesses(activation=0.03)
                check.set_frame_poses(frames, key=frames)
            else:  # the check first (as a round's check before the next round's witnesses)
                check.set_frame_poses(frames, key=frames)
            pen, deep = check.penetration(), deepest_self_penetration(check)
            nlp.set_frame_poses(frames, key=frames)
            ws = nlp.witnesses(activation=0.03)
            want = {"object": 0.0, "table": 0.0, "self": 0.0}
            every = fresh_check.witnesses(activation=0.0)
            for w in every:
                key = "object" if w.other.startswith("object") else ("table" if w.other == "table" else "self")
                want[key] = max(want[key], -w.distance)
            assert pen == want == fresh_check.penetration()
            assert deep == deepest_self_penetration(fresh_check)
            skipped += len(every) - len(check._penetrating(self_only=False))
            ref = fresh_nlp.witnesses(activation=0.03)
            assert [(w.shape, w.other, w.distance) for w in ws] == [(w.shape, w.other, w.distance) for w in ref]
            for a, b in zip(ws, ref, strict=True):
                assert all(np.array_equal(x, y) for x, y in ((a.p_hand, b.p_hand), (a.p_other, b.p_other),
                                                             (a.normal, b.normal)))  # fmt: skip
        assert skipped > 0
        # a kept key keeps the placement; another key (or none) places again
        def pose0(fr, shape=hand.shapes[0]):
            return fr[shape.frame_id] @ shape.link_T_shape

        frames2 = hand.frame_poses(np.eye(4), hand.posture("open"))
        check.set_frame_poses(frames2, key=frames)
        assert np.array_equal(check.shape_pose(0), pose0(frames)) and check._at.distances
        nlp.set_frame_poses(frames2)
        assert not check._at.distances
        assert np.array_equal(check.shape_pose(0), pose0(frames2)) and not np.array_equal(pose0(frames2), pose0(frames))


def test_worlds_of_a_hand_share_its_fcl_geometries_with_the_same_answers(hands):
    """Every world of a hand uses the hand's FCL geometries made once (``hand_geometries``), and a world
    whose shapes have geometries of their own gives the same witnesses bit for bit; a world outliving the
    others that shared its geometries still answers (python-fcl objects hold their geometry)."""
    import fcl

    from p2popt.collision import fcl_geometry, hand_geometries

    hand = hands("xhand")
    obj = load_object("m4-nut")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    a = CollisionWorld(hand, pieces, table=True, self_pairs=default_self_pairs(hand))
    b = CollisionWorld(hand, pieces, table=True, self_pairs=default_self_pairs(hand))
    own = CollisionWorld(hand, pieces, table=True, self_pairs=default_self_pairs(hand))
    own._shape_objs = [fcl.CollisionObject(fcl_geometry(s), fcl.Transform()) for s in hand.shapes]
    assert hand_geometries(hand) is hand_geometries(hand) and len(hand_geometries(hand)) == len(hand.shapes)
    del b
    rng = np.random.default_rng(3)
    for _ in range(10):
        T = np.eye(4)
        T[:3, 3] = obj.mesh.centroid + rng.normal(0.0, 0.03, 3)
        frames = hand.frame_poses(T, rng.uniform(hand.lower, hand.upper))
        got, want = [], []
        for world, out in ((a, got), (own, want)):
            world.set_frame_poses(frames)
            out += [(w.shape, w.other, w.distance, *w.p_hand, *w.p_other) for w in world.witnesses(activation=0.05)]
            out.append(tuple(world.penetration().values()))
        assert got == want and len(got) > 1


def test_object_penetration_is_the_deepest_object_pair(hands):
    """``object_penetration`` (only pairs whose spheres and loose boxes meet are measured) equals
    ``max(0, -min_distance(every shape, activation=0))`` and the ``"object"`` figure of ``penetration``,
    on random xhand and allegro configurations around a cube, many of them inside it."""
    rng = np.random.default_rng(4)
    obj = load_object("cube-40mm")
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    inside = 0
    for name in ("xhand", "allegro"):
        hand = hands(name)
        world = CollisionWorld(hand, pieces, table=True, self_pairs=default_self_pairs(hand))
        for _ in range(60):
            T = np.eye(4)
            T[:3, 3] = obj.mesh.centroid + rng.normal(0.0, 0.05, 3)
            world.set_configuration(T, rng.uniform(hand.lower, hand.upper))
            d = world.min_distance(range(len(hand.shapes)), activation=0.0, table=False)
            want = max(0.0, -d) if np.isfinite(d) else 0.0
            assert world.object_penetration() == want == world.penetration()["object"]
            inside += want > 0
    assert inside > 10


def _pairs_one_at_a_time(world: CollisionWorld, hand, pieces, shapes, activation: float) -> list[tuple]:
    """The (shape, body) pairs ``witnesses`` must measure, found one shape and one pair at a time: object
    pieces whose bounding sphere (vertex mean, farthest vertex) is within ``activation`` of the shape's
    (shape origin, farthest vertex), then the self pairs with a chosen shape and a gap within ``activation``."""
    radius = [float(np.max(np.linalg.norm(s.vertices, axis=1))) for s in hand.shapes]
    centre = [world.shape_pose(i)[:3, 3] for i in range(len(hand.shapes))]
    out = []
    for i in shapes:
        for j, (v, _) in enumerate(pieces):
            reach = np.max(np.linalg.norm(v - v.mean(axis=0), axis=1))
            if np.linalg.norm(centre[i] - v.mean(axis=0)) - radius[i] - reach <= activation:
                out.append((i, f"object:{j}"))
    for a, b in world.self_pairs:
        if (a in shapes or b in shapes) and np.linalg.norm(centre[a] - centre[b]) - radius[a] - radius[b] <= activation:
            out.append((a, f"shape:{b}"))
    return out


def test_witnesses_measure_exactly_the_candidate_pairs(hands):
    """Two object pieces, the self pairs, all shapes or a few: the witnesses are the bounding-sphere
    candidates found one pair at a time, in that order, each with FCL's own signed distance."""
    import fcl

    from p2popt.collision import convex_geometry, fcl_geometry

    hand = hands("xhand")
    cube = load_object("cube-40mm").pieces[0]
    v0 = np.asarray(cube.vertices, dtype=float)
    pieces = [(v0, np.asarray(cube.faces)), (v0 + [0.05, 0.0, 0.0], np.asarray(cube.faces))]
    world = CollisionWorld(hand, pieces, self_pairs=default_self_pairs(hand, distal=None, other_fingers=None))
    rng = np.random.default_rng(5)
    request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
    geoms = [fcl.CollisionObject(convex_geometry(v, f), fcl.Transform()) for v, f in pieces]
    seen = 0
    for trial in range(30):
        T = np.eye(4)
        T[:3, 3] = [0.025, 0.0, 0.0] + rng.normal(0.0, 0.04, 3)
        world.set_configuration(T, rng.uniform(hand.lower, hand.upper))
        shapes = range(len(hand.shapes)) if trial % 2 else sorted(rng.choice(len(hand.shapes), 4, replace=False))
        for activation in (0.0, 0.01, 0.05):
            ws = world.witnesses(shapes=None if trial % 2 else shapes, activation=activation, table=False)
            want = _pairs_one_at_a_time(world, hand, pieces, list(shapes), activation)
            assert [(w.shape, w.other) for w in ws] == want
            for w in ws:
                if w.other.startswith("object"):
                    P = world.shape_pose(w.shape)
                    obj = fcl.CollisionObject(fcl_geometry(hand.shapes[w.shape]), fcl.Transform(P[:3, :3], P[:3, 3]))
                    d = fcl.distance(geoms[int(w.other[7:])], obj, request, fcl.DistanceResult())
                    assert w.distance == pytest.approx(d, abs=1e-12), (w, d)
                    seen += 1
    assert seen > 20


# ---------------------------------------------------------------------------------- smooth SDF
@pytest.mark.slow
@pytest.mark.parametrize(("name", "tol_mm"), [("sphere-30mm", 0.15), ("cube-20mm", 0.02), ("cylinder-10x50mm", 0.08)])
def test_smooth_sdf_near_surface_matches_mesh(name, tol_mm):
    obj = load_object(name)
    sdf = SmoothPolytopeSDF(obj.planes())
    pts, nrm = obj.surface_points(300, seed=0)
    # stay away from sharp edges, where the smooth maximum rounds the corner by design
    A, b = obj.planes()[0]
    d = pts @ A.T - b
    second = np.sort(d, axis=1)[:, -2]
    keep = second < -0.5e-3 if name == "cube-20mm" else np.ones(len(pts), bool)
    for off in (0.0, 0.5e-3, 2e-3):
        x = pts[keep] + off * nrm[keep]
        _, true, _ = obj.closest(x)
        assert np.max(np.abs(sdf.value(x) - true)) < tol_mm * 1e-3


def test_local_sdf_expression_matches_numeric_and_its_gradient():
    obj = load_object("sphere-30mm")
    planes = obj.planes()
    sdf = SmoothPolytopeSDF(planes)
    xs = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 32, 3)
    b = ca.SX.sym("b", 32)
    phi, c = local_sdf_expr(xs, A, b, sdf.k)
    f = ca.Function("f", [xs, A, b], [phi, c, ca.gradient(phi, xs)])
    rng = np.random.default_rng(0)
    for _ in range(10):
        d = rng.normal(size=3)
        x = 0.0152 * d / np.linalg.norm(d)
        As, bs = select_planes(planes, x, 32)
        val, cv, g = (np.asarray(v).ravel() for v in f(x, As, bs))
        # the 32 nearest planes carry all but ~1 um of the full 1280-plane smooth maximum
        assert val == pytest.approx(sdf.value(x[None])[0], abs=2e-6)
        assert np.allclose(cv, -g / np.linalg.norm(g), atol=1e-9)  # c is the exact inward gradient direction
        assert cv @ (-x / np.linalg.norm(x)) > np.cos(np.radians(4))  # close to the sphere's inward radial


def test_mesh_normals_are_radial_on_sphere_and_flat_on_box():
    s = load_object("sphere-30mm")
    pts, nrm = s.surface_points(100, seed=1)
    c, _, n = s.closest(pts + 1e-4 * nrm)
    radial = c / np.linalg.norm(c, axis=1, keepdims=True)
    assert np.min(np.sum(n * radial, axis=1)) > np.cos(np.radians(0.5))
    box = load_object("cube-20mm")
    pts, nrm = box.surface_points(100, seed=1)
    _, _, n = box.closest(pts + 1e-4 * nrm)
    assert np.allclose(n, nrm, atol=1e-9)


def test_trimesh_box_sanity():
    # guards the convention used everywhere: planes are unit outward normals with inside A x <= b
    obj = load_object("cube-20mm")
    A, b = obj.planes()[0]
    assert np.allclose(np.linalg.norm(A, axis=1), 1.0)
    assert np.all(obj.mesh.vertices @ A.T <= b + 1e-12)
    assert isinstance(obj.mesh, trimesh.Trimesh)


_SPHERE_RIM_CASE = """
import numpy as np
from p2popt.collision import CollisionWorld
from p2popt.hands import load_hand
from p2popt.objects import load_object

hand, obj = load_hand("allegro"), load_object("cylinder-30x80mm")
pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
world = CollisionWorld(hand, pieces)
i = next(k for k, s in enumerate(hand.shapes) if s.kind == "sphere")
pose = np.eye(4)
pose[:3, :3] = [[-0.271195248725319, 0.85985245185157, 0.43255854876959243],
                [-0.9397773200782846, -0.33366491836432555, 0.07406963561004792],
                [0.2080185706500493, -0.38642138048737884, 0.8985581733905376]]
pose[:3, 3] = [0.01944043428821062, 0.010759811252726941, -0.04934564232890967]
frames = [np.eye(4) for _ in range(hand.model.nframes)]
frames[hand.shapes[i].frame_id] = pose @ np.linalg.inv(hand.shapes[i].link_T_shape)
world.set_frame_poses(frames)
(w,) = world.witnesses(shapes=[i], table=False, self_collision=False)
print(w.distance, world.min_distance([i], table=False), world.penetration()["object"] >= -w.distance)
"""


def test_a_tip_sphere_at_a_cylinder_rim_is_measured_not_crashed():
    """python-fcl's signed distance of a convex piece to a sphere (that order) segfaults for an Allegro tip
    sphere (r 12 mm) 0.2 mm into the rim of the 30 mm cylinder's hull; the world asks it sphere first. The
    distance is the analytic one to the rim circle (radial 22.2 mm, 9.3 mm past the cap: 11.81 - 12 mm)
    up to the hull's polygon."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SPHERE_RIM_CASE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    d, d_min, deeper = out.stdout.split()
    rim = np.hypot(np.hypot(0.01944043428821062, 0.010759811252726941) - 0.015, 0.04934564232890967 - 0.04)
    assert float(d) == pytest.approx(rim - 0.012, abs=5e-5) and float(d_min) == float(d) and deeper == "True"


def test_overlapping_tip_spheres_are_measured_the_same_every_time(hands):
    """Two Allegro tip spheres (r 12 mm) 0.63 mm into each other, a pair a power start meets: FCL's EPA
    answers this query with one of two sets of witness points (1.6 um apart; about 7 % of calls give the
    other one, depending on where the allocator put its polytope), so records moved between runs and
    between start orders. The world answers every repetition with the closed form, bit for bit the same."""
    hand = hands("allegro")
    i, j = 5, 10  # link_3.0_tip, link_15.0_tip
    assert hand.shapes[i].kind == hand.shapes[j].kind == "sphere"
    ci = np.array([0.015905052813438614, 0.032497515548751764, 0.002969962860277786])
    cj = np.array([0.037803063564699105, 0.02581408751886771, 0.007645493234634482])
    frames = [np.eye(4) for _ in range(hand.model.nframes)]
    for k, c in ((i, ci), (j, cj)):
        pose = np.eye(4)
        pose[:3, 3] = c
        frames[hand.shapes[k].frame_id] = pose @ np.linalg.inv(hand.shapes[k].link_T_shape)
    world = CollisionWorld(hand, self_pairs=[(i, j)])
    # between repetitions FCL measures other overlaps (seeded), as a solve does: the allocator's state varies
    import fcl

    rng = np.random.default_rng(0)
    request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
    a, b = (fcl.CollisionObject(fcl.Sphere(0.01), fcl.Transform()) for _ in range(2))
    answers = set()
    for _ in range(300):
        b.setTranslation(np.array([0.015, 0.001, 0.0]) * rng.random(3))
        fcl.distance(a, b, request, fcl.DistanceResult())
        world.set_frame_poses(frames)  # placed again: the query is asked again
        (w,) = world.witnesses(shapes=[i], object_=False, table=False)
        answers.add((w.distance, *w.p_hand, *w.p_other, *w.normal))
    assert len(answers) == 1
    r = hand.shapes[i].size[0] + hand.shapes[j].size[0]
    u = (cj - ci) / np.linalg.norm(cj - ci)
    assert w.distance == pytest.approx(np.linalg.norm(cj - ci) - r, abs=1e-15) and w.distance < -6e-4
    np.testing.assert_allclose(w.p_hand, ci + hand.shapes[i].size[0] * u, atol=1e-15)
    np.testing.assert_allclose(w.p_other, cj - hand.shapes[j].size[0] * u, atol=1e-15)
    np.testing.assert_allclose(w.normal, -u, atol=1e-12)
