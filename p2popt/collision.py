"""Collision queries with python-fcl: hand links vs object pieces, the table and each other.

Every hand collision shape is convex (box, sphere, cylinder, capsule, convex mesh) and the object
is a set of convex pieces, so FCL returns *signed* distances with witness points (negative when
penetrating). The table is the half-space ``z <= 0``, modelled as a large box.

The witness data feed the non-penetration constraints of the NLPs (sequential convexification, as
in TrajOpt): for a witness with hand point ``p`` (link-fixed), other point ``w`` and separating
normal ``n`` (unit, from the other body toward the hand), the linearised signed distance is
``n^T (p(q) - w)``, which equals the FCL distance at the iterate where the witness was taken.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import fcl
import numpy as np

from p2popt.hands.model import CollisionShape, Hand

TABLE = "table"
_TABLE_HALF = np.array([1.0, 1.0, 0.1])


@dataclass(frozen=True)
class Witness:
    """The closest (or deepest) pair of points between a hand shape and another body.

    Attributes:
        shape: index into ``hand.shapes``.
        other: ``"object:<i>"`` (convex piece i), ``"table"`` or ``"shape:<j>"`` (another hand shape).
        distance: signed distance [m], negative when penetrating.
        p_hand: ``(3,)`` witness point on the hand shape, world frame [m].
        p_other: ``(3,)`` witness point on the other body, world frame [m].
        normal: ``(3,)`` unit separating direction from the other body toward the hand.
    """

    shape: int
    other: str
    distance: float
    p_hand: np.ndarray
    p_other: np.ndarray
    normal: np.ndarray


def fcl_geometry(shape: CollisionShape) -> fcl.CollisionGeometry:
    """The python-fcl geometry of a hand collision shape (in its shape frame)."""
    if shape.kind == "box":
        return fcl.Box(*shape.size)
    if shape.kind == "sphere":
        return fcl.Sphere(float(shape.size[0]))
    if shape.kind == "cylinder":
        return fcl.Cylinder(float(shape.size[0]), float(shape.size[1]))
    if shape.kind == "capsule":
        return fcl.Capsule(float(shape.size[0]), float(shape.size[1]))
    return convex_geometry(shape.vertices, shape.faces)


@functools.lru_cache(maxsize=16)
def hand_geometries(hand: Hand) -> tuple[fcl.CollisionGeometry, ...]:
    """The python-fcl geometries of ``hand.shapes`` (:func:`fcl_geometry`), made once per hand and
    shared by every :class:`CollisionWorld` of it: a python-fcl collision object keeps a reference to
    its geometry and FCL only reads it, so worlds sharing one answer every query as with their own
    copies (making an ``fcl.Convex`` loops over its vertices in Python: ~4 ms per 648-vertex shape).
    """
    return tuple(fcl_geometry(s) for s in hand.shapes)


def convex_geometry(vertices: np.ndarray, faces: np.ndarray) -> fcl.Convex:
    """An ``fcl.Convex`` from hull vertices ``(m, 3)`` and triangles ``(f, 3)``."""
    faces = np.asarray(faces, dtype=np.int64)
    flat = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    return fcl.Convex(np.asarray(vertices, dtype=float), len(faces), flat)


_F64 = np.dtype(np.float64)


def _points(p) -> np.ndarray:
    """A nearest point of an ``fcl.DistanceResult`` as a float64 ``(3,)`` array: python-fcl's own array when it
    is one (made for that result), else a copy.
    """
    if type(p) is np.ndarray and p.dtype is _F64 and p.shape == (3,):
        return p
    return np.array(p, dtype=float)


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def _spheres_overlap(
    ca: np.ndarray, ra: float, cb: np.ndarray, rb: float
) -> tuple[float, np.ndarray, np.ndarray] | None:
    """``(d, p_a, p_b)`` of two overlapping spheres (centres ``(3,)`` [m], radii [m]): the signed distance
    ``|cb - ca| - ra - rb < 0`` and each sphere's deepest point in the other, ``ca + ra u`` and
    ``cb - rb u`` (``u`` the unit vector from ``ca`` to ``cb``); ``None`` when they do not overlap or share
    their centre (FCL answers those).

    FCL answers an overlap by its EPA, whose polytope expansion iterates hash sets keyed by the addresses
    of its faces and edges: for two spheres the same query then gives one of several answers (witness
    points a few micrometres apart) depending on where the allocator put them, i.e. on what ran before.
    Separated spheres take FCL's GJK path, which does not depend on addresses.
    """
    v = cb - ca
    n = math.sqrt(v.dot(v))
    if not 0.0 < n < ra + rb:
        return None
    u = v / n
    return n - ra - rb, ca + ra * u, cb - rb * u


class _Placement:
    """What one placement of the hand shapes determines, shared by the worlds made with
    :meth:`CollisionWorld.sharing`: the shapes' world poses ``(4, 4)`` and centres, their enclosing boxes
    and the two kinds of enclosing boxes (made when first needed), the key the placement was made with, and the FCL
    distance queries answered at it (``(shape, body kind, body index) -> (d, p_other, p_hand)``).
    Placing shapes clears what depends on their poses (the queries of the pairs they are in).
    """

    __slots__ = ("poses", "centre", "box", "loose", "key", "distances", "bodies", "stale", "piece_gaps", "pair_gaps")

    def __init__(self, n_shapes: int) -> None:
        self.poses: list[np.ndarray] | None = None
        #: with the kernels: the world poses ``(n_shapes + n_pieces, 4, 4)`` of the kernel bodies (the
        #: pieces' identity)
        self.bodies: np.ndarray | None = None
        #: the shapes whose FCL objects are not yet at their pose (moved when FCL is asked about them)
        self.stale: set[int] = set()
        self.centre = np.zeros((n_shapes, 3))
        self.box: tuple[np.ndarray, np.ndarray] | None = None
        self.loose: tuple[np.ndarray, np.ndarray] | None = None
        self.key: object = None
        self.distances: dict[tuple[int, int, int], tuple[float, np.ndarray, np.ndarray]] = {}
        #: the shapes' bounding-sphere gaps to the pieces and, per pair list (its index arrays), to each other
        self.piece_gaps: np.ndarray | None = None
        self.pair_gaps: dict[int, tuple[object, np.ndarray]] = {}


_OBJECT, _TABLE_BODY, _SHAPE = 0, 1, 2
#: :attr:`Witness.other` of the first object pieces and hand shapes (made once)
_OBJECT_NAMES = tuple(f"object:{j}" for j in range(256))
_SHAPE_NAMES = tuple(f"shape:{j}" for j in range(256))

#: :mod:`p2popt.convex_distance`'s status of a pair whose cores are apart (its distance is exact)
_KERNEL_OK = 0
#: With the kernels, FCL is asked about every pair of a smallest-distance query whose kernel distance is
#: within this [m] of the smallest (FCL's own GJK answers may be off by micrometres; the kernels' by
#: round-off) ...
KERNEL_MIN_MARGIN = 1e-5
#: ... and a pair of a penetration query is measured by FCL unless the kernels put it farther apart than
#: this [m] (it is then not penetrating, which is all those queries keep).
KERNEL_CLEAR = 1e-6


def _kernel_bodies(
    shapes: Sequence[CollisionShape], pieces: Sequence[tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, ...]:
    """The kernel body tables (:func:`p2popt.convex_distance.pair_distances`'s ``kind, radius, half,
    vstart, vend, V, nstart, nbr``) of the hand shapes (bodies ``0..n_shapes - 1``, in their shape frames)
    and the object pieces (the next ones, in the world frame): boxes, spheres, capsules and cylinders
    exact, convex meshes and pieces by their hull vertices, walked on their edge graphs when larger than
    32 vertices.
    """
    from p2popt import convex_distance as cd

    n = len(shapes) + len(pieces)
    kind = np.zeros(n, dtype=np.int64)
    radius, half = np.zeros(n), np.zeros((n, 3))
    vstart, vend = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    count = 0

    def polytope(b: int, v: np.ndarray, f: np.ndarray) -> None:
        nonlocal count
        kind[b], vstart[b] = cd.POLYTOPE, count
        verts.append(np.asarray(v, dtype=float))
        if len(v) > 32:
            faces.append(np.asarray(f, dtype=np.int64) + count)
        count += len(v)
        vend[b] = count

    for b, s in enumerate(shapes):
        size = np.asarray(s.size, dtype=float)
        if s.kind == "box":
            kind[b], half[b] = cd.BOX, 0.5 * size
        elif s.kind == "sphere":
            kind[b], radius[b] = cd.SPHERE, size[0]
        elif s.kind == "capsule":
            kind[b], radius[b], half[b, 2] = cd.CAPSULE, size[0], 0.5 * size[1]
        elif s.kind == "cylinder":
            kind[b], half[b] = cd.CYLINDER, (size[0], size[0], 0.5 * size[1])
        else:
            polytope(b, s.vertices, s.faces)
    for j, (v, f) in enumerate(pieces):
        polytope(len(shapes) + j, v, f)
    V = np.vstack(verts) if verts else np.zeros((0, 3))
    nstart, nbr = cd.edge_graph(np.vstack(faces) if faces else np.zeros((0, 3), dtype=np.int64), len(V))
    return kind, radius, half, vstart, vend, np.ascontiguousarray(V), nstart, nbr

class CollisionWorld:
    """FCL scene of a hand, an optional object (convex pieces) and an optional table.

    Args:
        hand: the hand whose ``shapes`` are checked.
        pieces: convex object pieces as ``(vertices (m, 3), faces (f, 3))`` in the world frame.
        table: add the support half-space ``z <= 0``.
        self_pairs: pairs of shape indices checked against each other.
        kernels: screen the pairs of the smallest-distance and penetration queries with the compiled
            convex-distance kernels (:mod:`p2popt.convex_distance`, numba: imported only then) and ask FCL
            only about the pairs whose answer matters; the answers stay FCL's (:meth:`_fcl_min`,
            :meth:`_penetrating`). Off by default: numba's import and the kernels' load (~1.3 CPU-s, a
            cold compile ~30 CPU-s) cost more than they save in a single solve.
    """

    def __init__(
        self,
        hand: Hand,
        pieces: Sequence[tuple[np.ndarray, np.ndarray]] = (),
        table: bool = False,
        self_pairs: Sequence[tuple[int, int]] = (),
        kernels: bool = False,
    ) -> None:
        self.hand = hand
        self._shape_objs = [fcl.CollisionObject(g, fcl.Transform()) for g in hand_geometries(hand)]
        self._shape_radius = np.array([np.max(np.linalg.norm(s.vertices, axis=1)) for s in hand.shapes])
        self._shape_radius.setflags(write=False)
        self._shape_radius_list = self._shape_radius.tolist()
        self._frame_of = [s.frame_id for s in hand.shapes]
        self._link_T_shape = np.array([s.link_T_shape for s in hand.shapes]).reshape(-1, 4, 4)
        self._pieces = [fcl.CollisionObject(convex_geometry(v, f), fcl.Transform()) for v, f in pieces]
        self._piece_ids = {id(o) for o in self._pieces}
        #: radius [m] of each sphere shape's FCL object, by the object's ``id`` (its keys: the sphere shapes)
        self._sphere_radius = {
            id(o): float(s.size[0]) for o, s in zip(self._shape_objs, hand.shapes, strict=True) if s.kind == "sphere"
        }
        self._piece_center = np.array([np.mean(v, axis=0) for v, _ in pieces]).reshape(-1, 3)
        self._piece_radius = np.array(
            [np.max(np.linalg.norm(v - np.mean(v, axis=0), axis=1)) for v, _ in pieces]
        )
        #: the pieces' bounding spheres as ``(x, y, z, radius)`` floats (the scalar screens)
        self._piece_balls = [
            (*c, r) for c, r in zip(self._piece_center.tolist(), self._piece_radius.tolist(), strict=True)
        ]
        self._piece_planes = [_face_planes(np.asarray(v, float), np.asarray(f, int)) for v, f in pieces]
        self._piece_vertices = [np.asarray(v, dtype=float) for v, _ in pieces]
        self._piece_lo = np.array([np.min(v, axis=0) for v, _ in pieces]).reshape(-1, 3)
        self._piece_hi = np.array([np.max(v, axis=0) for v, _ in pieces]).reshape(-1, 3)
        self._shape_support = [_support_points(s) for s in hand.shapes]
        rounded = [rounded_box(s) for s in hand.shapes]
        self._rounded_centre = np.array([c for c, _, _ in rounded]).reshape(-1, 3)
        self._rounded_half = np.array([h for _, h, _ in rounded]).reshape(-1, 3)
        self._rounded_radius = np.array([r for _, _, r in rounded], dtype=float)
        self.table = table
        self._table_obj = None
        if table:
            T = np.eye(4)
            T[2, 3] = -_TABLE_HALF[2]
            self._table_obj = fcl.CollisionObject(fcl.Box(*(2 * _TABLE_HALF)), _transform(T))
        self._set_pairs(self_pairs)
        self._request = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._piece_faces = [np.asarray(f, dtype=np.int64) for _, f in pieces]
        self.kernels = False
        self._bodies = None
        self._at = _Placement(len(hand.shapes))
        if kernels:
            self.use_kernels()

    def use_kernels(self) -> None:
        """Switch on the compiled kernels' screening (the ``kernels`` argument) for this world; worlds
        sharing its placement (:meth:`sharing`) keep asking FCL about every pair. Imports numba and loads
        (or compiles) the kernels.
        """
        if self.kernels:
            return
        self._bodies = _kernel_bodies(self.hand.shapes, list(zip(self._piece_vertices, self._piece_faces, strict=True)))
        at = self._at
        if at.bodies is None:
            at.bodies = np.tile(np.eye(4), (len(self.hand.shapes) + len(self._pieces), 1, 1))
            for i, T in enumerate(at.poses or ()):
                if T is not None:
                    at.bodies[i] = T
        self.kernels = True

    def _set_pairs(self, self_pairs: Sequence[tuple[int, int]]) -> None:
        self.self_pairs = tuple((int(a), int(b)) for a, b in self_pairs)
        self._pair_index = (
            np.array([a for a, _ in self.self_pairs], dtype=int),
            np.array([b for _, b in self.self_pairs], dtype=int),
        )

    def sharing(self, self_pairs: Sequence[tuple[int, int]]) -> CollisionWorld:
        """A world with the same hand shapes, object pieces, table and placement but other self pairs.

        Both worlds use the same FCL objects, so placing one places the other, and an FCL query answered
        in one at a placement is answered in the other from the same result (the same objects and
        transforms give the same distance and points): e.g. a problem's NLP world and its validity check's
        world, which checks more self pairs.
        """
        other = copy.copy(self)
        other._set_pairs(self_pairs)
        return other

    @property
    def _poses(self) -> list[np.ndarray] | None:
        return self._at.poses

    @property
    def _shape_center(self) -> np.ndarray:
        return self._at.centre

    @property
    def shape_radii(self) -> np.ndarray:
        """Radius [m] ``(n_shapes,)`` of each hand shape's bounding sphere: its vertices' largest distance
        from the shape frame's origin (read-only: the world's own screening reads it).
        """
        return self._shape_radius

    @property
    def n_pieces(self) -> int:
        """Number of convex object pieces."""
        return len(self._pieces)

    def set_configuration(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> None:
        """Place every hand shape for a wrist pose ``(4, 4)`` and finger joints ``(nq_fingers,)``."""
        frames = self.hand.frame_poses(world_T_wrist, q_fingers)
        self.set_frame_poses(frames)

    def set_frame_poses(self, frame_poses: Sequence[np.ndarray], key: object = None) -> None:
        """Place every hand shape from world poses ``(4, 4)`` of all model frames.

        With a ``key`` (any object, compared by identity), placing again with the key of the current
        placement keeps it and the FCL queries already answered at it (the caller promises the poses
        are the same: e.g. the pose list of one configuration, placed by its check and by the next
        round's linearisation). Without a key the shapes are always placed again.
        """
        at = self._at
        if key is not None and at.key is key and at.poses is not None:
            return
        at.poses = [None] * len(self.hand.shapes)
        self._place(frame_poses, range(len(self.hand.shapes)))
        at.key = key

    def place_shapes(self, frame_poses: Sequence[np.ndarray], shapes: Sequence[int]) -> None:
        """Move only the hand shapes ``shapes`` to world poses ``(4, 4)`` of all model frames; the other
        shapes keep their last placement (a finger closing alone queries its own shapes). Places every
        shape when none was placed yet.
        """
        if self._poses is None:
            self.set_frame_poses(frame_poses)
            return
        self._place(frame_poses, shapes)

    def place_shape_poses(
        self, shapes: Sequence[int], shape_poses: Sequence[np.ndarray], frame_poses: Sequence[np.ndarray]
    ) -> None:
        """:meth:`place_shapes` with the shapes' world poses ``shape_poses`` ``(len(shapes), 4, 4)`` made
        already (each ``frame_pose @ link_T_shape`` of the model frames' poses ``frame_poses``, from which
        every shape is placed when none was placed yet).
        """
        if self._poses is None:
            self.set_frame_poses(frame_poses)
            return
        self._place(None, shapes, shape_poses)

    def _place(
        self, frame_poses: Sequence[np.ndarray] | None, shapes: Iterable[int], shape_poses=None
    ) -> None:
        """Place the hand shapes ``shapes`` (FCL objects, centres, poses) from the model frames' poses (or
        their own world poses ``shape_poses``); the FCL queries answered at the last placement stay known
        for the pairs of shapes that did not move.
        """
        at = self._at
        poses, bodies = at.poses, at.bodies
        shapes = list(shapes)
        if not shapes:
            return
        if shape_poses is None:  # one stacked product: each pose is frame_pose @ link_T_shape bit for bit
            frame_of = self._frame_of
            shape_poses = np.array([frame_poses[frame_of[i]] for i in shapes]) @ self._link_T_shape[shapes]
        for k, i in enumerate(shapes):
            poses[i] = shape_poses[k]
        if bodies is not None:
            bodies[shapes] = shape_poses
        at.stale.update(shapes)  # an FCL object is placed when FCL is asked about it (_sync)
        at.centre[shapes] = np.asarray(shape_poses)[:, :3, 3]
        at.box = at.loose = at.key = at.piece_gaps = None
        if at.pair_gaps:
            at.pair_gaps = {}
        if at.distances:
            moved = set(shapes)
            if len(moved) >= len(poses):
                at.distances = {}
            else:  # (shape, kind, index): a hand pair moves with either shape, a piece or the table never
                at.distances = {k: v for k, v in at.distances.items()
                                if k[0] not in moved and not (k[1] == _SHAPE and k[2] in moved)}

    def min_distance(self, shapes: Sequence[int], activation: float = np.inf, table: bool = True) -> float:
        """Smallest signed distance [m] of the hand shapes ``shapes`` to the object pieces (and the table),
        over the pairs :meth:`witnesses` would measure with this ``activation`` (``inf`` when none): the
        same FCL queries without building witnesses.
        """
        if self._poses is None:
            raise RuntimeError("set_configuration() must be called before queries")
        if self.kernels:
            return self._kernel_min_distance(shapes, activation, table)
        best = np.inf
        balls, radius, centre = self._piece_balls, self._shape_radius_list, self._at.centre
        for i in shapes:
            cx, cy, cz = centre[i].tolist()
            r = radius[i]
            for j, (px, py, pz, pr) in enumerate(balls):  # bounding-sphere gaps, np.linalg.norm's arithmetic
                dx, dy, dz = cx - px, cy - py, cz - pz
                if math.sqrt((dx * dx + dy * dy) + dz * dz) - r - pr <= activation:
                    d = self._query(i, _OBJECT, j)[0]
                    if d < best:
                        best = d
            if table and self._table_obj is not None:
                if self._lowest(i) <= activation:
                    d = self._query(i, _TABLE_BODY, 0)[0]
                    if d < best:
                        best = d
        return float(best)

    def min_pair_distance(self, pairs: Sequence[tuple[int, int]], activation: float = np.inf) -> float:
        """Smallest signed distance [m] between the hand shapes of ``pairs`` (any pairs, not only the
        world's ``self_pairs``), skipping pairs whose bounding spheres are farther apart than
        ``activation`` (``inf`` when every pair is skipped).
        """
        if self._poses is None:
            raise RuntimeError("set_configuration() must be called before queries")
        if self.kernels:
            return self._kernel_min_pair_distance(pairs, activation)
        best = np.inf
        radius, centre = self._shape_radius_list, self._at.centre.tolist()
        for a, b in pairs:
            (ax, ay, az), (bx, by, bz) = centre[a], centre[b]
            dx, dy, dz = ax - bx, ay - by, az - bz
            if math.sqrt((dx * dx + dy * dy) + dz * dz) - radius[a] - radius[b] <= activation:
                d = self._query(a, _SHAPE, b)[0]
                if d < best:
                    best = d
        return float(best)

    def shape_pose(self, i: int) -> np.ndarray:
        """World pose ``(4, 4)`` of shape ``i`` at the last configuration."""
        if self._poses is None:
            raise RuntimeError("set_configuration() must be called before queries")
        return self._poses[i]

    def _boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned boxes ``(low (n_shapes, 3), high (n_shapes, 3))`` enclosing every shape
        at the last configuration (from :func:`_support_points`, so they contain the exact round
        shapes).
        """
        at = self._at
        if at.box is None:
            lo, hi = np.empty((len(at.poses), 3)), np.empty((len(at.poses), 3))
            for i, ((pts, r), T) in enumerate(zip(self._shape_support, at.poses, strict=True)):
                w = pts @ T[:3, :3].T + T[:3, 3]
                lo[i], hi[i] = w.min(axis=0) - r, w.max(axis=0) + r
            at.box = (lo, hi)
        return at.box

    def _loose_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned boxes ``(low (n_shapes, 3), high (n_shapes, 3))`` enclosing every shape at
        the last configuration, from its rounded box (:func:`rounded_box`): looser than
        :meth:`_boxes` for rotated shapes, all shapes at once.
        """
        at = self._at
        if at.loose is None:
            P = np.array(at.poses)
            R = P[:, :3, :3]
            c = np.einsum("nij,nj->ni", R, self._rounded_centre) + P[:, :3, 3]
            h = np.einsum("nij,nj->ni", np.abs(R), self._rounded_half) + self._rounded_radius[:, None]
            at.loose = (c - h, c + h)
        return at.loose

    def _kernel_min_distance(self, shapes: Sequence[int], activation: float, table: bool) -> float:
        """:meth:`min_distance` through the kernels: the same candidate pairs, FCL asked only about those
        the kernels cannot rule out as the nearest (:meth:`_fcl_min`).
        """
        idx = np.asarray(list(shapes), dtype=np.int64)
        sh, other, kinds = [], [], []
        if len(idx) and self._pieces:
            gaps = np.linalg.norm(self._at.centre[idx, None, :] - self._piece_center[None], axis=2)
            gaps -= self._shape_radius[idx, None] + self._piece_radius[None]
            ii, jj = np.nonzero(gaps <= activation)
            sh, other, kinds = idx[ii].tolist(), jj.tolist(), [_OBJECT] * len(ii)
        if table and self._table_obj is not None:
            low = [i for i in idx.tolist() if self._lowest(i) <= activation]
            sh, other, kinds = sh + low, other + [0] * len(low), kinds + [_TABLE_BODY] * len(low)
        return self._fcl_min(sh, kinds, other)

    def _kernel_min_pair_distance(self, pairs: Sequence[tuple[int, int]], activation: float) -> float:
        """:meth:`min_pair_distance` through the kernels (:meth:`_fcl_min`)."""
        if not len(pairs):
            return float(np.inf)
        pa = np.array([a for a, _ in pairs], dtype=np.int64)
        pb = np.array([b for _, b in pairs], dtype=np.int64)
        c = self._at.centre
        gap = np.linalg.norm(c[pa] - c[pb], axis=1) - self._shape_radius[pa] - self._shape_radius[pb]
        take = np.flatnonzero(gap <= activation)
        return self._fcl_min(pa[take].tolist(), [_SHAPE] * len(take), pb[take].tolist())

    def _fcl_min(self, shapes: list[int], kinds: list[int], others: list[int]) -> float:
        """FCL's smallest signed distance over the pairs ``(shapes[k], kinds[k], others[k])`` (``inf`` for
        none), asking FCL only about the pairs whose kernel distance (:meth:`_kernel_distances`) is within
        :data:`KERNEL_MIN_MARGIN` of the smallest kernel distance, or that may touch or penetrate (FCL's
        penetration depth is the definition there): the others are apart and farther than the nearest
        pair by more than FCL's and the kernels' errors.
        """
        if not shapes:
            return float(np.inf)
        d, _, _, status = self._kernel_distances(shapes, kinds, others)
        lower = np.where((status == _KERNEL_OK) & (d > KERNEL_CLEAR), d, -np.inf)
        ask = np.flatnonzero(lower <= d.min() + KERNEL_MIN_MARGIN).tolist()
        return float(min(self._query(shapes[k], kinds[k], others[k])[0] for k in ask))

    def _kernel_distances(
        self, shapes: list[int], kinds: list[int], others: list[int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' ``(signed distance (n,), hand point (n, 3), other point (n, 3), status (n,))`` of the
        pairs ``(shapes[k], kinds[k], others[k])`` at the current placement, in one call
        (:func:`p2popt.convex_distance.pair_distances`).
        """
        from p2popt import convex_distance as cd

        n_shapes = len(self.hand.shapes)
        k = np.asarray(kinds, dtype=np.int64)
        pb = np.asarray(others, dtype=np.int64)
        pb = np.where(k == _OBJECT, pb + n_shapes, np.where(k == _TABLE_BODY, cd.TABLE, pb))
        pa = np.asarray(shapes, dtype=np.int64)
        n = len(pa)
        d, wa, wb, status = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=np.int64)
        cd.pair_distances(*self._bodies, self._at.bodies, pa, pb, d, wa, wb, status)
        return d, wa, wb, status

    def _sync(self, i: int) -> None:
        """Place shape ``i``'s FCL object at its pose when it is not there yet (a placement only records the
        poses: an FCL object is moved when FCL is first asked about it, so shapes placed and never asked
        about, or placed again before, cost no FCL transform).
        """
        at = self._at
        if i in at.stale:
            T = at.poses[i]
            obj = self._shape_objs[i]
            obj.setRotation(T[:3, :3])  # half the cost of building an fcl.Transform
            obj.setTranslation(T[:3, 3])
            at.stale.discard(i)

    def _distance(
        self, a: fcl.CollisionObject, b: fcl.CollisionObject
    ) -> tuple[float, np.ndarray, np.ndarray]:
        res = fcl.DistanceResult()
        # the result's nearest points are float64 arrays it made for this call (not copied again)
        if id(b) in self._sphere_radius:
            if id(a) in self._piece_ids:
                # python-fcl 0.7's signed distance of a convex piece to a sphere, in that order, can crash
                # the process (a segfault: an Allegro tip sphere 0.2 mm into the rim of a 30 mm cylinder's
                # hull); the same query with the sphere first does not
                d = fcl.distance(b, a, self._request, res)
                p_b, p_a = res.nearest_points
                return float(d), _points(p_a), _points(p_b)
            ra = self._sphere_radius.get(id(a))
            if ra is not None:
                out = _spheres_overlap(a.getTranslation(), ra, b.getTranslation(), self._sphere_radius[id(b)])
                if out is not None:
                    return out
        d = fcl.distance(a, b, self._request, res)
        p_a, p_b = res.nearest_points
        return float(d), _points(p_a), _points(p_b)

    def _query(
        self, i: int, kind: int, j: int, other_obj: fcl.CollisionObject | None = None
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """FCL's ``(d, p_other, p_hand)`` of hand shape ``i`` against a body (``kind`` object piece,
        table or hand shape, index ``j``) at the current placement, measured once per placement.
        """
        done = self._at.distances
        key = (i, kind, j)
        out = done.get(key)
        if out is None:
            if other_obj is None:
                other_obj = (self._pieces[j] if kind == _OBJECT else self._shape_objs[j] if kind == _SHAPE
                             else self._table_obj)
            if self._at.stale:
                self._sync(i)
                if kind == _SHAPE:
                    self._sync(j)
            out = done[key] = self._distance(other_obj, self._shape_objs[i])
        return out

    def _witness(self, i: int, kind: int, j: int) -> Witness:
        """The witness of shape ``i`` against a body (``kind`` object piece, table or hand shape, index
        ``j``). When the two touch (``|d| <= 1e-6`` m) FCL's points coincide and give no direction: the
        normal is then the outward normal of the object piece's face at the witness point (the face, of
        those through the point, most facing the shape), for the table ``+z`` and for a hand pair the
        direction between the shape origins (normalised).
        """
        if kind == _OBJECT:
            other_obj, other = self._pieces[j], _OBJECT_NAMES[j] if j < len(_OBJECT_NAMES) else f"object:{j}"
        elif kind == _SHAPE:
            other_obj, other = self._shape_objs[j], _SHAPE_NAMES[j] if j < len(_SHAPE_NAMES) else f"shape:{j}"
        else:
            other_obj, other = self._table_obj, TABLE
        d, p_other, p_hand = self._query(i, kind, j, other_obj)
        diff = p_hand - p_other
        # sqrt(v . v) is what np.linalg.norm computes for a vector, without its per-call overhead
        if abs(d) > 1e-6 and math.sqrt(diff.dot(diff)) > 1e-7:
            normal = diff / d
            normal /= math.sqrt(normal.dot(normal))
        elif kind == _OBJECT and len(self._piece_planes[j][0]):
            normal = _touching_normal(*self._piece_planes[j], p_other, self._at.centre[i])
        else:
            if kind == _OBJECT:
                fallback = self._at.centre[i] - self._piece_center[j]
            elif kind == _SHAPE:
                fallback = self._at.centre[i] - self._at.centre[j]
            else:
                fallback = np.array([0.0, 0.0, 1.0])
            normal = fallback / max(math.sqrt(fallback.dot(fallback)), 1e-12)
        # Witness(i, other, d, p_hand, p_other, normal) without the frozen dataclass's __setattr__ per field
        w = object.__new__(Witness)
        w.__dict__.update(shape=i, other=other, distance=d, p_hand=p_hand, p_other=p_other, normal=normal)
        return w

    def witnesses(
        self,
        shapes: Sequence[int] | None = None,
        activation: float = np.inf,
        object_: bool = True,
        table: bool = True,
        self_collision: bool = True,
        boxes: bool = False,
    ) -> list[Witness]:
        """Witnesses of every (shape, body) pair whose distance may be below ``activation`` [m].

        Pairs whose bounding spheres are farther apart than ``activation`` are skipped without
        an FCL call; with ``boxes`` also object and hand pairs whose axis-aligned boxes (grown by
        ``activation`` and 1 um) do not overlap, which are apart by more than ``activation``.
        ``shapes`` restricts the hand shapes (default: all). The witnesses are FCL's (the kernels, when on,
        only screen the smallest-distance and penetration queries).
        """
        if self._poses is None:
            raise RuntimeError("set_configuration() must be called before queries")
        idx = range(len(self._shape_objs)) if shapes is None else shapes
        todo: list[tuple[int, int, int]] = []
        near_piece = near_pair = None
        if boxes:  # (n_shapes, n_pieces) and (n_pairs,) masks of boxes that overlap (grown)
            grow = max(activation, 0.0) + 1e-6
            lo, hi = self._boxes()
            near_piece = self._boxes_meet_pieces(lo, hi, grow)
            if self.self_pairs:
                near_pair = self._boxes_meet_pairs(lo, hi, grow)
        piece_gaps = None
        if object_ and self._pieces:
            piece_gaps = self._piece_gaps()
            near = piece_gaps <= activation
            if near_piece is not None:
                near &= near_piece
            near_rows = near.tolist()
        for i in idx:
            if piece_gaps is not None:
                for j, ok in enumerate(near_rows[i]):
                    if ok:
                        todo.append((i, _OBJECT, j))
            if table and self._table_obj is not None and self._lowest(i) <= activation:
                todo.append((i, _TABLE_BODY, 0))
        if self_collision and self.self_pairs:
            pa, pb = self._pair_index
            take = self._pair_gaps() <= activation
            if near_pair is not None:
                take &= near_pair
            if shapes is not None:
                chosen = np.zeros(len(self._shape_objs), dtype=bool)
                chosen[np.asarray(list(idx), dtype=int)] = True
                take &= chosen[pa] | chosen[pb]
            for k in np.flatnonzero(take).tolist():
                a, b = self.self_pairs[k]
                todo.append((a, _SHAPE, b))
        return [self._witness(i, kind, j) for i, kind, j in todo]

    def penetration(self) -> dict[str, float]:
        """Deepest penetration [m, >= 0] of the hand into the object, the table and itself.

        Only penetrating pairs count, so pairs proven apart are not measured: those whose bounding
        spheres are apart (the candidates of :meth:`witnesses` at ``activation=0``) or whose enclosing
        axis-aligned boxes (:meth:`_loose_boxes`, grown by 1 um) are; every other pair gets FCL's signed
        distance (once per placement, :meth:`_query`).

        Returns:
            ``{"object": d_obj, "table": d_table, "self": d_self}`` (0 when not in contact).
        """
        out = {"object": 0.0, "table": 0.0, "self": 0.0}
        for key, _, _, d in self._penetrating(self_only=False):
            out[key] = max(out[key], -d)
        return out

    def object_penetration(self) -> float:
        """Deepest penetration [m, >= 0] of the hand's shapes into the object pieces (the ``"object"`` figure
        of :meth:`penetration`, without the table and self queries): ``max(0, -min_distance(all shapes,
        activation=0, table=False))``.
        """
        out = 0.0
        for _, _, _, d in self._penetrating(self_only=False, object_only=True):
            out = max(out, -d)
        return out

    def _piece_gaps(self) -> np.ndarray:
        """Bounding-sphere gaps [m] ``(n_shapes, n_pieces)`` of every hand shape to every object piece at the
        current placement: the distance of the centres minus the two radii (the same arithmetic as one
        shape at a time).
        """
        at = self._at
        if at.piece_gaps is None:  # once per placement (read-only: the callers compare it)
            at.piece_gaps = (
                np.linalg.norm(at.centre[:, None, :] - self._piece_center[None], axis=2)
                - self._shape_radius[:, None]
                - self._piece_radius[None]
            )
        return at.piece_gaps

    def _pair_gaps(self) -> np.ndarray:
        """Bounding-sphere gaps [m] ``(n_pairs,)`` of the self pairs at the current placement."""
        at, index = self._at, self._pair_index
        known = at.pair_gaps.get(id(index))
        if known is not None and known[0] is index:  # once per placement and pair list
            return known[1]
        centre, (pa, pb) = at.centre, index
        gaps = np.linalg.norm(centre[pa] - centre[pb], axis=1) - self._shape_radius[pa] - self._shape_radius[pb]
        at.pair_gaps[id(index)] = (index, gaps)
        return gaps

    def _boxes_meet_pieces(self, lo: np.ndarray, hi: np.ndarray, grow: float) -> np.ndarray:
        """``(n_shapes, n_pieces)``: the shapes' world boxes ``lo, hi (n_shapes, 3)`` and the pieces' boxes
        overlap once grown by ``grow`` [m].
        """
        return np.all(
            (lo[:, None, :] <= self._piece_hi[None] + grow) & (self._piece_lo[None] <= hi[:, None, :] + grow), axis=2
        )

    def _boxes_meet_pairs(self, lo: np.ndarray, hi: np.ndarray, grow: float) -> np.ndarray:
        """``(n_pairs,)``: the two shapes' world boxes of each self pair overlap once grown by ``grow`` [m]."""
        pa, pb = self._pair_index
        return np.all((lo[pa] <= hi[pb] + grow) & (lo[pb] <= hi[pa] + grow), axis=1)

    def _lowest(self, i: int) -> float:
        """Height [m] of hand shape ``i``'s lowest vertex at the current placement (the table test)."""
        return np.min(self._poses[i][:3, :3] @ self.hand.shapes[i].vertices.T, axis=1)[2] + self._at.centre[i][2]

    def _penetrating(self, self_only: bool, object_only: bool = False) -> list[tuple[str, int, int, float]]:
        """``(kind, shape, other index, signed distance)`` of the pairs that may penetrate at the
        current placement (see :meth:`penetration`), in the order of :meth:`witnesses`: object pieces
        (``"object"``) and the table (``"table"``) per shape unless ``self_only``, then the self pairs
        (``"self"``, other index = the second shape). The distance is FCL's, except, with the kernels, of
        a pair they put more than :data:`KERNEL_CLEAR` apart (theirs: positive, not penetrating).
        """
        if self._poses is None:
            raise RuntimeError("set_configuration() must be called before queries")
        out: list[tuple[str, int, int, float]] = []
        grow = 1e-6
        lo, hi = self._loose_boxes()
        if not self_only:
            if self._pieces:
                near = (self._piece_gaps() <= 0.0) & self._boxes_meet_pieces(lo, hi, grow)
                for i, j in zip(*np.nonzero(near), strict=True):
                    out.append(("object", int(i), int(j), _OBJECT))
            if self._table_obj is not None and not object_only:
                for i in np.flatnonzero(lo[:, 2] <= grow).tolist():
                    if self._lowest(i) <= 0.0:
                        out.append(("table", i, 0, _TABLE_BODY))
            if self._pieces and self._table_obj is not None and not object_only:  # witnesses()' order: per shape
                out.sort(key=lambda e: e[1])
        if self.self_pairs and not object_only:
            take = (self._pair_gaps() <= 0.0) & self._boxes_meet_pairs(lo, hi, grow)
            for k in np.flatnonzero(take).tolist():
                a, b = self.self_pairs[k]
                out.append(("self", a, b, _SHAPE))
        if not out:
            return []
        clear = None
        if self.kernels:  # pairs the kernels put apart are not penetrating: no FCL for them
            done = self._at.distances
            ask = [k for k, (_, i, j, kind) in enumerate(out) if (i, kind, j) not in done]
            if ask:
                d = self._kernel_distances([out[k][1] for k in ask], [out[k][3] for k in ask],
                                           [out[k][2] for k in ask])
                clear = dict(zip(ask, np.where((d[3] == _KERNEL_OK) & (d[0] > KERNEL_CLEAR), d[0], np.nan).tolist(),
                                 strict=True))
        res = []
        for k, (name, i, j, kind) in enumerate(out):
            d = clear.get(k, math.nan) if clear is not None else math.nan
            res.append((name, i, j, d if d == d else self._query(i, kind, j)[0]))
        return res


def default_self_pairs(
    hand: Hand, clearance: float = 1e-3, distal: int | None = 2, other_fingers: int | None = 1
) -> list[tuple[int, int]]:
    """Self-collision pairs worth checking in a thumb-index grasp (:func:`_default_self_pairs`;
    computed once per hand and arguments: a hand is not changed after loading).
    """
    return list(_default_self_pairs(hand, float(clearance), distal, other_fingers))


@functools.lru_cache(maxsize=32)
def _default_self_pairs(
    hand: Hand, clearance: float, distal: int | None, other_fingers: int | None
) -> tuple[tuple[int, int], ...]:
    """Self-collision pairs worth checking in a thumb-index grasp.

    The ``distal`` most distal shapes of the thumb against those of the index and of the finger
    next to the index (middle), and the index's against the middle's, leaving out pairs already
    closer than ``clearance`` [m] in the open posture (shapes that overlap by construction).
    Proximal links and the outer fingers rarely meet a thumb-index pinch, and a short list keeps
    the NLP small; ``distal=None, other_fingers=None`` gives every shape of every finger (the list
    the validity check uses).
    """

    def tail(fingers: list[str]) -> list[int]:
        out = []
        for f in fingers:
            idx = hand.shapes_of([f])
            out += idx if distal is None else idx[-distal:]
        return out

    thumb = tail(["thumb"])
    index = tail(["index"])
    others = tail([f.name for f in hand.others()[:other_fingers]])
    candidates = [(a, b) for a in thumb for b in index + others] + [(a, b) for a in index for b in others]
    candidates += arm_pairs(hand)
    world = CollisionWorld(hand, self_pairs=candidates)
    keep = set(candidates)
    world.set_configuration(np.eye(4), hand.posture("open"))
    for w in world.witnesses(activation=clearance, object_=False, table=False):
        if w.distance < clearance:
            keep.discard((w.shape, int(w.other.split(":")[1])))
    return tuple(sorted(keep))


def power_self_pairs(hand: Hand, clearance: float = 1e-3, distal: int = 2) -> list[tuple[int, int]]:
    """Hand shape pairs checked in a power grasp: the ``distal`` most distal shapes of every finger
    against those of every other finger and against the palm, leaving out pairs closer than
    ``clearance`` [m] in the open posture (shapes that overlap by construction).
    """
    tails = {f: hand.shapes_of([f])[-distal:] for f in hand.fingers}
    palm = hand.shapes_of(["palm"])
    names = list(hand.fingers)
    candidates = set()
    for a_i, a in enumerate(names):
        for b in names[a_i + 1 :]:
            candidates |= {(min(x, y), max(x, y)) for x in tails[a] for y in tails[b]}
        candidates |= {(min(x, y), max(x, y)) for x in tails[a] for y in palm}
    candidates |= set(arm_pairs(hand))
    world = CollisionWorld(hand, self_pairs=sorted(candidates))
    world.set_configuration(np.eye(4), hand.posture("open"))
    keep = set(candidates)
    for w in world.witnesses(activation=clearance, object_=False, table=False):
        if w.distance < clearance:
            keep.discard((w.shape, int(w.other.split(":")[1])))
    return sorted(keep)


def validity_self_pairs(
    hand: Hand, moving: Sequence[str] | None = None, clearance: float = 1e-3
) -> list[tuple[int, int]]:
    """Every hand shape pair that can collide, for the validity check of a grasp.

    All pairs of shapes on different fingers (the palm counts as one) where at least one shape is on
    a finger in ``moving`` (default: every finger), leaving out pairs on kinematically adjacent links
    (the same joint, or one joint the parent of the other: a finger's base link and the palm) and
    pairs already closer than ``clearance`` [m] in the ``open`` posture (shapes that overlap by
    construction), plus the arm pairs of a mounted hand (:func:`arm_pairs`).
    """
    model = hand.model
    moving = set(hand.fingers if moving is None else moving)
    joint = [model.frames[s.frame_id].parentJoint for s in hand.shapes]
    parent = list(model.parents)

    def adjacent(a: int, b: int) -> bool:
        ja, jb = joint[a], joint[b]
        return ja == jb or parent[ja] == jb or parent[jb] == ja

    shapes = [(i, s.finger) for i, s in enumerate(hand.shapes) if s.finger != "arm"]
    candidates = {
        (a, b)
        for a, fa in shapes
        for b, fb in shapes
        if a < b and fa != fb and (fa in moving or fb in moving) and not adjacent(a, b)
    }
    candidates |= set(arm_pairs(hand))
    world = CollisionWorld(hand, self_pairs=sorted(candidates))
    world.set_configuration(np.eye(4), hand.posture("open"))
    for w in world.witnesses(activation=clearance, object_=False, table=False):
        if w.distance < clearance:
            candidates.discard((w.shape, int(w.other.split(":")[1])))
    return sorted(candidates)


def deepest_self_penetration(world: CollisionWorld) -> tuple[float, tuple[int, int] | None]:
    """Deepest penetration [m, >= 0] among ``world.self_pairs`` at its last configuration and the
    pair ``(a, b)`` of shape indices that has it (``None`` when no pair penetrates); the pairs proven
    apart are not measured (:meth:`CollisionWorld.penetration`).
    """
    depth, pair = 0.0, None
    for _, a, b, d in world._penetrating(self_only=True):
        if -d > depth:
            depth, pair = -d, (a, b)
    return depth, pair


def arm_pairs(hand: Hand) -> list[tuple[int, int]]:
    """Arm-hand shape pairs of a hand mounted on an arm (``hand.arm_q_indices`` non-empty): every arm
    shape (``finger == "arm"``) against every hand shape; the callers leave out, as for finger pairs, those
    already in contact in the ``open`` posture (the flange and the wrist link overlap by construction).
    Empty for a free hand.
    """
    if not hand.arm_q_indices:
        return []
    arm = hand.shapes_of(["arm"])
    rest = [i for i, s in enumerate(hand.shapes) if s.finger != "arm"]
    return [(min(a, b), max(a, b)) for a in arm for b in rest]


def _support_points(shape: CollisionShape) -> tuple[np.ndarray, float]:
    """Points ``(m, 3)`` in the shape frame and a radius [m] whose Minkowski sum contains the exact
    shape: its vertices for boxes and convex meshes, the centre for a sphere and the two axis end
    points (``z = +-length / 2``) for a cylinder or capsule, with their radius.
    """
    if shape.kind == "sphere":
        return np.zeros((1, 3)), float(shape.size[0])
    if shape.kind in ("cylinder", "capsule"):
        half = 0.5 * float(shape.size[1])
        return np.array([[0.0, 0.0, -half], [0.0, 0.0, half]]), float(shape.size[0])
    return np.asarray(shape.vertices, dtype=float), 0.0


def rounded_box(shape: CollisionShape) -> tuple[np.ndarray, np.ndarray, float]:
    """A box aligned with the shape frame, grown by a radius (Minkowski sum with a ball), that contains
    the shape: ``(centre (3,), half extents (3,), radius)`` in the shape frame [m]. Exact for boxes,
    spheres, cylinders and capsules (their axis segment grown by the radius); for a convex mesh the
    axis-aligned box of its vertices in the shape frame.
    """
    if shape.kind == "box":
        return np.zeros(3), 0.5 * np.asarray(shape.size, dtype=float), 0.0
    if shape.kind == "sphere":
        return np.zeros(3), np.zeros(3), float(shape.size[0])
    if shape.kind in ("cylinder", "capsule"):
        return np.zeros(3), np.array([0.0, 0.0, 0.5 * float(shape.size[1])]), float(shape.size[0])
    v = np.asarray(shape.vertices, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo), 0.0


def _face_planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(m, 3)`` and offsets ``(m,)`` of a convex piece's faces
    (``n^T x <= b`` inside); degenerate faces are dropped.
    """
    if len(faces) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1)
    keep = length > 1e-14
    n, a = n[keep] / length[keep, None], a[keep]
    off = np.einsum("ij,ij->i", n, a)
    inside = np.mean(vertices, axis=0)
    flip = n @ inside > off  # the centroid must be on the inner side
    n[flip], off[flip] = -n[flip], -off[flip]
    return n, off


def _touching_normal(normals: np.ndarray, offsets: np.ndarray, point: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Outward normal at a surface point of a convex piece: of the faces through ``point`` (within
    1 um of the outermost), the one most facing ``toward`` (the hand shape's centre).
    """
    gap = normals @ point - offsets
    on = np.nonzero(gap >= gap.max() - 1e-6)[0]
    k = on[int(np.argmax(normals[on] @ (toward - point)))]
    return normals[k]
