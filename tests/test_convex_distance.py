"""The compiled convex-distance kernels against certificates, FCL and the FCL-only collision world.

A kernel distance ``d`` between separated bodies is certified by its witness points (both inside their
bodies, ``||p_a - p_b|| = d``: an upper bound) and the separating plane they define (the support
functions along ``n = (p_a - p_b) / d`` bound the distance from below): when both bounds meet, ``d`` is the
distance, whatever FCL says.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from p2popt import collision as C
from p2popt import convex_distance as K
from p2popt.hands import load_hand
from p2popt.objects import load_object

OBJECTS = ("m4-nut", "sphere-60mm", "cylinder-30x80mm")


def _support_value(shape: C.CollisionShape | None, vertices: np.ndarray | None, T: np.ndarray, d: np.ndarray) -> float:
    """``max_{x in body} d^T x`` of a hand shape placed at ``T`` (or a world-frame piece's ``vertices``)."""
    if shape is None:
        return float(np.max(vertices @ d))
    dl = T[:3, :3].T @ d
    size = np.asarray(shape.size, dtype=float)
    if shape.kind == "box":
        core = float(np.abs(dl) @ (0.5 * size))
    elif shape.kind == "sphere":
        core = size[0] * np.linalg.norm(dl)
    elif shape.kind == "capsule":
        core = 0.5 * size[1] * abs(dl[2]) + size[0] * np.linalg.norm(dl)
    elif shape.kind == "cylinder":
        core = size[0] * np.linalg.norm(dl[:2]) + 0.5 * size[1] * abs(dl[2])
    else:
        core = float(np.max(np.asarray(shape.vertices) @ dl))
    return float(d @ T[:3, 3] + core)


def _inside(shape: C.CollisionShape | None, planes, T: np.ndarray, x: np.ndarray, tol: float = 1e-9) -> bool:
    """``x`` lies in the placed hand shape (or the piece with face ``planes``) within ``tol`` [m]."""
    if shape is None:
        n, b = planes
        return bool(np.all(n @ x - b <= tol))
    xl = T[:3, :3].T @ (x - T[:3, 3])
    size = np.asarray(shape.size, dtype=float)
    if shape.kind == "box":
        return bool(np.all(np.abs(xl) <= 0.5 * size + tol))
    if shape.kind == "sphere":
        return bool(np.linalg.norm(xl) <= size[0] + tol)
    if shape.kind == "capsule":
        z = np.clip(xl[2], -0.5 * size[1], 0.5 * size[1])
        return bool(np.linalg.norm(xl - [0.0, 0.0, z]) <= size[0] + tol)
    if shape.kind == "cylinder":
        return bool(np.linalg.norm(xl[:2]) <= size[0] + tol and abs(xl[2]) <= 0.5 * size[1] + tol)
    n, b = _planes(shape)
    return bool(np.all(n @ xl - b <= tol))


_PLANES: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _planes(shape: C.CollisionShape) -> tuple[np.ndarray, np.ndarray]:
    out = _PLANES.get(id(shape))
    if out is None:
        out = _PLANES[id(shape)] = C._face_planes(np.asarray(shape.vertices, float), np.asarray(shape.faces, int))
    return out


def _random_world(hand_name: str, object_name: str, rng: np.random.Generator):
    """A kernel world with every hand shape at a random pose near the object, and all its pairs."""
    hand = load_hand(hand_name)
    obj = load_object(object_name)
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = C.CollisionWorld(hand, pieces, table=True, kernels=True)
    centre = np.asarray(obj.pieces[0].vertices).mean(axis=0)
    poses = []
    for _ in hand.shapes:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(rng.normal(size=4)).as_matrix()
        T[:3, 3] = centre + rng.normal(size=3) * 0.04
        poses.append(T)
    world.set_frame_poses(_frames_for(hand, poses))
    n = len(hand.shapes)
    pairs = [(i, C._OBJECT, j) for i in range(n) for j in range(len(pieces))]
    pairs += [(i, C._TABLE_BODY, 0) for i in range(n)]
    pairs += [(a, C._SHAPE, b) for a in range(n) for b in range(a + 1, n)]
    return hand, pieces, world, pairs


def _frames_for(hand, shape_poses):
    """Model frame poses that put each shape at its pose (one shape per frame here: the frame of shape
    ``i`` is set from shape ``i``; shapes sharing a frame get the pose of the last one)."""
    frames = [np.eye(4) for _ in range(hand.model.nframes)]
    for s, P in zip(hand.shapes, shape_poses, strict=True):
        frames[s.frame_id] = P @ np.linalg.inv(s.link_T_shape)
    return frames


@pytest.mark.parametrize("hand_name", [pytest.param("xhand", marks=pytest.mark.slow), "allegro",
                                       pytest.param("inspire", marks=pytest.mark.slow)])
def test_kernel_distances_are_certified_and_agree_with_fcl(hand_name):
    """On random placements of a hand's real shapes against built-in objects' pieces, the table and each
    other: every separated pair's kernel distance is certified exact to 1e-9 m (witness points in their
    bodies at that distance, and the separating plane through them bounding it from below), it is never
    above FCL's (whose points lie on the bodies) and equal to FCL's within 1e-8 m for most pairs (FCL's GJK
    stops early on rounded shapes and, now and then, on boxes); the overlapping ones FCL also finds at most
    touching."""
    rng = np.random.default_rng(7)
    stats = {"pairs": 0, "close": 0, "overlap": 0}
    for object_name in OBJECTS:
        hand, pieces, world, pairs = _random_world(hand_name, object_name, rng)
        shapes, kinds, others = (list(x) for x in zip(*pairs, strict=True))
        d, wa, wb, status = world._kernel_distances(shapes, kinds, others)
        planes = [C._face_planes(v, f) for v, f in pieces]
        poses = world._at.poses
        for k, (i, kind, j) in enumerate(pairs):
            f_d, f_other, f_hand = world._query(i, kind, j)
            if status[k] != K.OK:
                stats["overlap"] += 1
                assert f_d <= 1e-9
                continue
            sa, Ta = hand.shapes[i], poses[i]
            assert _inside(sa, None, Ta, wa[k])
            if kind == C._TABLE_BODY:
                assert wb[k][2] == 0.0 and np.allclose(wb[k][:2], wa[k][:2])
                lower = -_support_value(sa, None, Ta, np.array([0.0, 0.0, -1.0]))
            else:
                sb, Tb, vb = (None, None, pieces[j][0]) if kind == C._OBJECT else (hand.shapes[j], poses[j], None)
                assert _inside(sb, planes[j] if kind == C._OBJECT else None, Tb, wb[k])
                if d[k] <= 1e-7:
                    continue
                n = (wa[k] - wb[k]) / np.linalg.norm(wa[k] - wb[k])
                lower = -_support_value(sa, None, Ta, -n) - _support_value(sb, vb, Tb, n)
                assert np.linalg.norm(wa[k] - wb[k]) == pytest.approx(d[k], abs=1e-12)
            assert lower <= d[k] + 1e-10 and d[k] - lower <= 1e-9, (object_name, sa.kind, kind)
            assert d[k] <= f_d + 1e-9, (object_name, sa.kind, kind, d[k], f_d)
            stats["pairs"] += 1
            stats["close"] += abs(d[k] - f_d) <= 1e-8
    assert stats["pairs"] > 200
    assert stats["close"] >= (0.5 if hand_name == "allegro" else 0.85) * stats["pairs"], stats


def test_degenerate_cases_parallel_faces_touching_and_the_table():
    """Parallel faces (two boxes face to face, a box flat on the table), exact touching and a point on a
    face: the distance is exact, the witness points lie on the facing faces; cores that touch count as
    overlapping (their distance is then left to FCL)."""
    kind = np.array([K.BOX, K.BOX, K.SPHERE, K.POLYTOPE], dtype=np.int64)
    radius = np.array([0.0, 0.0, 0.005, 0.0])
    half = np.array([[0.01, 0.02, 0.03], [0.01, 0.02, 0.03], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    V = np.array([[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.04]])
    nstart, nbr = K.edge_graph(np.zeros((0, 3), dtype=np.int64), 4)
    vstart = np.array([0, 0, 0, 0], dtype=np.int64)
    vend = np.array([0, 0, 0, 4], dtype=np.int64)
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[0, :3, 3] = [0.0, 0.0, 0.1]
    poses[1, :3, 3] = [0.0, 0.001, 0.1 + 0.06 + 0.002]  # 2 mm above box 0, faces parallel, offset in y
    poses[2, :3, 3] = [0.01, 0.01, -0.007]  # sphere centre 7 mm below the tetrahedron's face z = 0
    bodies = (kind, radius, half, vstart, vend, V, nstart, nbr, poses)

    def run(pa, pb):
        pa, pb = np.asarray(pa, dtype=np.int64), np.asarray(pb, dtype=np.int64)
        out = np.empty(len(pa)), np.empty((len(pa), 3)), np.empty((len(pa), 3)), np.empty(len(pa), dtype=np.int64)
        K.pair_distances(*bodies, pa, pb, *out)
        return out

    d, wa, wb, st = run([1, 0, 2, 2], [0, K.TABLE, 3, K.TABLE])
    assert st.tolist() == [K.OK] * 4
    assert d[0] == pytest.approx(0.002, abs=1e-15)
    assert wa[0][2] == pytest.approx(0.132, abs=1e-15) and wb[0][2] == pytest.approx(0.13, abs=1e-15)
    assert np.allclose(wa[0][:2], wb[0][:2], atol=1e-15)
    assert d[1] == pytest.approx(0.07, abs=1e-15) and wb[1][2] == 0.0
    assert d[2] == pytest.approx(0.002, abs=1e-15)
    assert np.allclose(wb[2], [0.01, 0.01, 0.0], atol=1e-15) and np.allclose(wa[2], [0.01, 0.01, -0.002])
    assert d[3] == pytest.approx(-0.012, abs=1e-15)  # below the table: penetrating by its lowest point
    poses[1, 2, 3] = 0.1 + 0.06  # now exactly touching
    poses[2, :3, 3] = [0.01, 0.01, 0.0]  # the sphere's centre on the face
    d, _, _, st = run([1, 2], [0, 3])
    assert st.tolist() == [K.OVERLAP, K.OVERLAP]


def test_edge_walk_finds_the_scanned_support():
    """The support walk on a mesh's edge graph ends at the vertex a full scan finds, for every hand's
    convex meshes and the built-in pieces, from any start."""
    rng = np.random.default_rng(3)
    meshes = [(s.vertices, s.faces) for h in ("xhand", "inspire") for s in load_hand(h).shapes if s.kind == "convex"]
    meshes += [(p.vertices, p.faces) for o in ("sphere-60mm", "asparagus", "pen") for p in load_object(o).pieces]
    for v, f in meshes:
        v = np.asarray(v, dtype=float)
        bodies = C._kernel_bodies([], [(v, f)])
        pose = np.eye(4)[None]
        for _ in range(20):
            pa = np.array([0], dtype=np.int64)
            d = rng.normal(size=3)
            # the walk: a pair with a point far along -d, whose GJK asks this body's support along d
            walk = np.empty(3)
            K._support.py_func(0, *d, bodies[0], bodies[2], bodies[3], bodies[4], bodies[5], bodies[6], bodies[7],
                               pose, walk, int(rng.integers(len(v))))
            assert np.max(v @ d) == pytest.approx(walk @ d, abs=1e-15), pa


@pytest.mark.slow
def test_kernel_world_answers_as_the_fcl_world():
    """A world with the kernels and one without, at the same random configurations of real hands near
    objects: the same smallest distances (object, table, pairs), penetrations and witnesses."""
    rng = np.random.default_rng(11)
    for hand_name, object_name in (("allegro", "cylinder-30x80mm"), ("xhand", "pen"), ("inspire", "toast")):
        hand = load_hand(hand_name)
        obj = load_object(object_name)
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        pairs = C.validity_self_pairs(hand)
        plain = C.CollisionWorld(hand, pieces, table=True, self_pairs=pairs, kernels=False)
        fast = C.CollisionWorld(hand, pieces, table=True, self_pairs=pairs, kernels=True)
        q0, q1 = hand.posture("open"), hand.upper
        centre = np.asarray(obj.pieces[0].vertices).mean(axis=0)
        for _ in range(12):
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat(rng.normal(size=4)).as_matrix()
            T[:3, 3] = centre + rng.normal(size=3) * 0.03
            q = q0 + rng.uniform(0.0, 1.0) * (q1 - q0)
            frames = hand.frame_poses(T, q)
            for w in (plain, fast):
                w.set_frame_poses(frames)
            shapes = list(range(len(hand.shapes)))
            for act in (0.0, 0.01, np.inf):
                assert fast.min_distance(shapes, activation=act) == plain.min_distance(shapes, activation=act)
                assert fast.min_pair_distance(pairs, activation=act) == plain.min_pair_distance(pairs, activation=act)
            assert fast.penetration() == plain.penetration()
            assert fast.object_penetration() == plain.object_penetration()
            assert C.deepest_self_penetration(fast) == C.deepest_self_penetration(plain)
            for a, b in zip(fast.witnesses(activation=0.01), plain.witnesses(activation=0.01), strict=True):
                assert (a.shape, a.other, a.distance) == (b.shape, b.other, b.distance)
                assert np.array_equal(a.p_hand, b.p_hand) and np.array_equal(a.normal, b.normal)
