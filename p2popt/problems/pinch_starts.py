"""Initial guesses of the thumb-index pinch (the starts of :mod:`p2popt.problems.precise`).

The thumb and index interpolate between the hand's ``pinch`` and ``open`` postures; along that
interpolation the pads' positions, normals and aperture are tabulated once in the wrist frame.
A start draws a pinch axis ``u`` (a hull face normal, by area; drawn again, up to :data:`AXIS_DRAWS`
draws, while the object is wider along it than the hand's largest aperture less the clearance: such a
pinch cannot close, e.g. along a 180 mm asparagus with the XHand's 169 mm), opens the aperture to the object's
width along ``u`` plus a clearance, and places the wrist so that the pad midpoint sits on the
object's centre along ``u``, rolled about ``u`` (randomly when free; with a table among the rolls
that keep the hand highest).

A free start whose hand penetrates the object by more than :data:`START_PENETRATION` (FCL, every
hand shape against the object's pieces) is placed again: the other rolls about ``u`` (of
:data:`START_ROLLS`, the ones nearest the drawn roll first: re-placed starts on long objects hold
more often so), then with the pinch midpoint moved toward the hand, along the approach direction,
to :data:`START_SHIFTS` points between the centre and :data:`START_DEPTH` inside the object's
hand-side edge (:data:`START_SHIFT_ROLLS` rolls each; a large flat object is pinched near its edge,
the palm and the tucked fingers outside). The first candidate within the bound is taken (the drawn roll at the centre
when it is, as without the search), else the least penetrating. Rounds seldom recover a start
whose palm or tucked fingers sit millimetres inside the object (on the throughput benchmark's
objects, starts entering it by more than 5 mm end valid in a fifth of cases; those entering it by
1-5 mm mostly end valid, and hold: ``docs/precise.md``).

Pads: the first ``n`` candidates of each finger, random ones on odd starts with ``pad_sampling``
``random`` (``auto`` with a table); with ``auto``, a start whose pinch axis comes from a flat hull
facet longer than the fingertip is wide (:func:`tip_width`) in some direction in its plane takes each
finger's :func:`flush_pad`: a pad the tip's hull overhangs leaves the tip inside a face that extends
beyond the tip, wide faces (a toast's) and the long strips of a tessellated cylinder's side alike (a
pen's, a battery's: the surface is straight along the axis, and the rounds seldom turn the overhang
across it).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from p2popt import tol
from p2popt.collision import CollisionWorld, rounded_box
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject

__all__ = [
    "AXIS_DRAWS",
    "FLUSH_NORMAL_ANGLE",
    "START_DEPTH",
    "START_PENETRATION",
    "START_ROLLS",
    "START_SHIFT_ROLLS",
    "START_SHIFTS",
    "PinchStarts",
    "StartGuess",
    "flush_pad",
    "pad_clearance",
    "pad_overhang",
    "tip_width",
]

#: ``np.eye(4)`` (read-only; copied where a pose is filled in).
_EYE4 = np.eye(4)
_EYE4.setflags(write=False)

#: Pinch axes a start draws at most while the object is wider along the drawn one than the hand opens
#: (the last one is kept when every draw is: the object is then too wide to pinch).
AXIS_DRAWS = 8
#: Deepest hand-object penetration [m] (FCL) of a start taken as it is drawn.
START_PENETRATION = 5e-3
#: Rolls about the pinch axis tried for a start that penetrates, the pinch at the centre (evenly
#: spaced from the drawn one, nearest first).
START_ROLLS = 16
#: Rolls tried at each moved pinch midpoint.
START_SHIFT_ROLLS = 8
#: Pinch midpoints tried per roll between the centre and the hand-side edge (the centre excluded).
START_SHIFTS = 3
#: Least depth [m] of the moved pinch midpoint inside the object's hand-side extent.
START_DEPTH = 5e-3
#: How much deeper [m] than :data:`START_PENETRATION` a shape's inscribed-ball bound must put it inside the
#: object for the placement search to take it as entering without asking FCL.
DEEP_MARGIN = 1e-3
#: Pieces with more faces than this are not given that bound (it costs more than the FCL query it saves).
DEEP_PLANES = 300
#: Largest angle [rad] between a flush pad candidate's normal and the primary pad's.
FLUSH_NORMAL_ANGLE = np.radians(15.0)


@dataclass(frozen=True)
class StartGuess:
    """Initial guess of one start: wrist pose ``(4, 4)``, finger joints, and the pads used."""

    world_T_wrist: np.ndarray
    q: np.ndarray
    pads_thumb: tuple[int, ...]
    pads_index: tuple[int, ...]
    approach: np.ndarray


class PinchStarts:
    """Pinch geometry of a hand and the deterministic starts on one object.

    Args:
        hand: the hand.
        obj: the object.
        q_base: ``(nq_fingers,)`` posture of the fixed fingers.
        var_idx: indices of the thumb and index joints.
        table: the support plane ``z = 0`` is present.
        contacts_per_finger: pads per finger.
        clearance: extra aperture over the object's width [m].
        pad_sampling: ``primary``, ``random`` or ``auto`` (see :class:`~p2popt.problems.precise.PreciseSettings`).
        world: the problem's collision world (its hand and ``obj``'s pieces); with it, a free start that
            penetrates the object is placed again (module docstring); its placement is left changed
            (shapes of several candidates; a round places every shape again).
        tries: at most this many placements of such a start, the drawn one included (1: the drawn one only).
    """

    def __init__(
        self,
        hand: Hand,
        obj: GraspObject,
        q_base: np.ndarray,
        var_idx: np.ndarray,
        table: bool,
        contacts_per_finger: int,
        clearance: float,
        pad_sampling: str,
        world: CollisionWorld | None = None,
        tries: int = START_ROLLS + START_SHIFT_ROLLS * START_SHIFTS,
    ) -> None:
        self.hand, self.obj, self.table = hand, obj, table
        self.world, self.tries = world, int(tries)
        self.q_base, self.var_idx = q_base, var_idx
        self.n, self.clearance, self.pad_sampling = contacts_per_finger, clearance, pad_sampling
        # what depends on the hand alone (the pinch table, the pads, the shapes' boxes and inner balls), made
        # once per hand and fixed-finger posture and shared by the problems of every object (read-only)
        self._table = _pinch_table(hand, tuple(np.asarray(q_base, dtype=float).tolist()),
                                   tuple(int(i) for i in var_idx))
        tab = self._table
        self._lam, self._lam_q, self._lam_pt, self._lam_pi = tab.lam, tab.lam_q, tab.lam_pt, tab.lam_pi
        self._lam_nt, self._lam_ni = tab.lam_nt, tab.lam_ni
        self.apertures, self.max_aperture = tab.apertures, tab.max_aperture
        self.flush_pads, self.tip_width = tab.flush_pads, tab.tip_width
        self._boxes, self._inner = tab.boxes, tab.inner
        hull = self._hull = obj.mesh.convex_hull
        # hull face -> its coplanar facet (-1: a lone triangle), made with the problem (a batch's
        # workers inherit it); the facets' widths are measured when a start first draws them
        self._facet_of = np.full(len(hull.faces), -1, dtype=int)
        for i, faces in enumerate(hull.facets):
            self._facet_of[faces] = i
        self._widths: dict[tuple[str, int], tuple[float, float]] = {}
        # what every start reads of the object, made once (trimesh's cached properties check their
        # data on every access, and a forked worker would compute the hull's triangles again)
        self._verts = np.array(hull.vertices, dtype=float)
        self._centre = self.obj.mesh.bounds.mean(axis=0)
        self._top = float(self.obj.mesh.bounds[1, 2])
        self._triangles = np.array(hull.triangles, dtype=float)
        self._facets = [np.asarray(f) for f in hull.facets]
        self._facets_normal = np.array(hull.facets_normal, dtype=float).reshape(-1, 3)
        self._face_normals = np.array(hull.face_normals, dtype=float)
        self._axis_draw = self._axis_weights()
        # the draw's cumulative distribution, as numpy's Generator.choice(len(p), p=p) forms it on every call
        # (cumsum, normalised by its last entry; a draw is then one uniform sample and a search)
        p_draw = self._axis_draw[1]
        self._axis_cdf = None if p_draw is None else p_draw.cumsum()
        if self._axis_cdf is not None:
            self._axis_cdf /= self._axis_cdf[-1]
        self._pieces = [_piece_support(p.vertices, p.faces) for p in obj.pieces] if world is not None else []

    def guess(self, start: int, seed: int) -> StartGuess:
        """Deterministic initial guess of start ``start`` for ``seed`` (module docstring)."""
        rng = np.random.default_rng([int(seed), int(start)])
        n = self.n
        verts = self._verts
        u, face = self._sample_axis(rng)
        proj = verts @ u
        width = float(proj.max() - proj.min())
        for _ in range(AXIS_DRAWS - 1):  # an axis the hand cannot open across is drawn again
            if self.max_aperture >= width + self.clearance:
                break
            u, face = self._sample_axis(rng)
            proj = verts @ u
            width = float(proj.max() - proj.min())
        ok = np.nonzero(self.apertures >= width + self.clearance)[0]
        li = int(ok[0]) if len(ok) else int(np.argmax(self.apertures))
        q = self._lam_q[li].copy()
        centre = self._centre + u * (0.5 * (proj.max() + proj.min()) - self._centre @ u)
        centre = centre + (rng.normal(size=3) * 1e-3) * (1 - np.abs(u))
        # roll about the pinch axis: random when free; with a table, one of the three rolls (of 24)
        # that keep the hand highest above the table, since a wide fingertip or a tucked finger
        # easily reaches below a low object's mid-height
        w0 = rng.normal(size=3)
        w0 -= u * (w0 @ u)
        w0 /= np.linalg.norm(w0)
        if self.table:
            rolls = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
            poses = [self.pinch_pose(u, np.cos(t) * w0 + np.sin(t) * np.cross(u, w0), li, centre) for t in rolls]
            lows = np.array([self.lowest_point(T, q) for T in poses])
            T = poses[int(rng.choice(np.argsort(-lows)[:3]))]
            top = self._top  # lift out of the table, pads at most to 1 mm below the top
            m_world = T[:3, :3] @ (0.5 * (self._lam_pt[li] + self._lam_pi[li])) + T[:3, 3]
            T[2, 3] += min(max(0.0, top - 1e-3 - m_world[2]), max(0.0, 1e-3 - self.lowest_point(T, q)))
        else:
            T = self._clear_pose(u, w0, li, centre, q, verts)
        v = T[:3, :3] @ self.approach(li)
        sampling = self.pad_sampling
        if sampling == "auto":
            sampling = "random" if self.table else "primary"
        if sampling == "random" and n == 1 and start % 2 == 1:
            pads_t = (int(rng.integers(len(self.hand.thumb.pads))),)
            pads_i = (int(rng.integers(len(self.hand.index.pads))),)
        elif (
            self.pad_sampling == "auto" and n == 1 and self.flush_pads != (0, 0)
            and self.face_length(face) > self.tip_width
        ):
            # faces longer than the fingertip is wide: along them the tip cannot overhang an edge, so a
            # pad its hull sticks out beyond would enter the face when flush (flush_pad)
            pads_t, pads_i = (self.flush_pads[0],), (self.flush_pads[1],)
        else:
            pads_t = tuple(range(n))
            pads_i = tuple(range(n))
        return StartGuess(T, q, pads_t, pads_i, v)

    def penetration(self, world_T_wrist: np.ndarray, q: np.ndarray) -> float:
        """Deepest penetration [m, >= 0] of the hand's shapes into the object's pieces (FCL, ``world``)."""
        assert self.world is not None
        self.world.set_frame_poses(self.hand.frame_poses(world_T_wrist, q))
        return self.world.object_penetration()  # only the pairs that can overlap are measured

    def _enters(self, world_T_wrist: np.ndarray, li: int, first: int) -> int | None:
        """A hand shape that enters the object by more than :data:`START_PENETRATION` (FCL, ``world``)
        with the thumb and index at interpolation ``li``, shape ``first`` asked first, or ``None``
        (then :meth:`penetration` is at most the bound).

        FCL measures only the shapes :meth:`_may_enter` does not prove shallower, in the same order
        (so the answer is the one of measuring every shape); each is placed alone, from the
        wrist-frame poses of the posture (:meth:`_wrist_frames`: a matrix product, no kinematics).
        """
        assert self.world is not None
        may, deep = self._may_enter(world_T_wrist, li)
        if not may.any():
            return None
        if deep.any():
            return first if deep[first] else int(np.argmax(deep))
        frames = world_T_wrist @ self._wrist_frames(li)
        for i in (first, *(k for k in range(len(may)) if k != first)):
            if not may[i]:
                continue
            self.world.place_shapes(frames, (i,))
            if self.world.min_distance((i,), activation=0.0, table=False) < -START_PENETRATION:
                return i
        return None

    def _wrist_frames(self, li: int) -> np.ndarray:
        """World poses ``(n_frames, 4, 4)`` of every model frame with the wrist at the origin, the thumb
        and index at interpolation ``li`` (forward kinematics once per ``li`` and hand); a wrist pose ``T``
        places frame ``k`` at ``T @ F[k]``.
        """
        return self._table.wrist_poses[li]

    def _may_enter(self, world_T_wrist: np.ndarray, li: int) -> np.ndarray:
        """``(n_shapes,)`` bool: hand shapes not proven to enter every object piece by at most
        :data:`START_PENETRATION` at the wrist pose, the thumb and index at interpolation ``li``.

        The penetration depth of two bodies is at most the overlap of their projections on any
        direction (moving one body by that overlap along it separates them) and grows with the
        bodies; so each shape's box (:func:`~p2popt.collision.rounded_box`, which contains it) and each piece are
        projected on the world axes and the piece's face normals, and the smallest overlap bounds
        the depth FCL measures (its EPA polytope lies inside the Minkowski difference, so its depth
        does not exceed the true one).
        """
        Rw, Cw, h, r = self._wrist_boxes(li)
        R0 = world_T_wrist[:3, :3]
        R = R0 @ Rw  # (n, 3, 3) world rotations of the boxes
        Rt = R.transpose(0, 2, 1)
        C = Cw @ R0.T + world_T_wrist[:3, 3]  # (n, 3) world box centres
        hr = h[:, None, :]
        may = np.zeros(len(C), dtype=bool)
        deep = np.zeros(len(C), dtype=bool)
        for D, lo, hi, N, top in self._pieces:
            mid = C @ D  # (n, k) centres on the fixed directions
            ext = (hr @ np.abs(Rt @ D))[:, 0] + r[:, None]
            depth = np.minimum(mid + ext - lo, hi - mid + ext).min(axis=1)
            may |= depth > START_PENETRATION - 1e-6
            # a ball of radius rho about the box centre inside the shape, the centre delta inside the piece:
            # no move shorter than rho + delta separates them
            if len(N) <= DEEP_PLANES:
                delta = (top - C @ N.T).min(axis=1)
                deep |= (delta > 0.0) & (delta + self._inner > START_PENETRATION + DEEP_MARGIN)
        return may, deep & may

    def _wrist_boxes(self, li: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The hand shapes' boxes (:func:`~p2popt.collision.rounded_box`) in the wrist frame at interpolation ``li``:
        rotations ``(n, 3, 3)``, centres ``(n, 3)``, half extents ``(n, 3)`` and radii ``(n,)`` (once per hand).
        """
        return self._table.wrist_boxes[li]

    def _clear_pose(
        self, u: np.ndarray, w0: np.ndarray, li: int, centre: np.ndarray, q: np.ndarray, verts: np.ndarray
    ) -> np.ndarray:
        """Wrist pose ``(4, 4)`` of a free start: the drawn roll ``w0`` at ``centre`` when the hand is
        clear of the object there, else the first clear (or least penetrating) of the other rolls and
        pinch midpoints moved toward the hand (module docstring). A candidate is refuted by the first
        shape found deeper than the bound (the one that refuted the last candidate asked first); the
        penetrations are measured in full only when no candidate is clear.
        """
        T = self.pinch_pose(u, w0, li, centre)
        if self.world is None or self.tries <= 1:
            return T
        suspect = self._enters(T, li, 0)
        if suspect is None:
            return T
        refuted = [T]
        w1 = np.cross(u, w0)
        for m in range(START_SHIFTS + 1):
            n_rolls = START_ROLLS if m == 0 else START_SHIFT_ROLLS
            # the drawn roll, then the others nearest it first (+1 step, -1 step, +2 steps, ...)
            steps = sorted(range(n_rolls), key=lambda j, n=n_rolls: (min(j, n - j), j > n // 2))
            for j in steps:
                if (m == 0 and j == 0) or len(refuted) >= self.tries:
                    continue
                a = 2 * np.pi * j / n_rolls
                v = np.cos(a) * w0 + np.sin(a) * w1
                # the object's extent on the hand side (-v) of the centre, less the least depth
                reach = max(0.0, float(np.max((centre - verts) @ v)) - START_DEPTH)
                if m > 0 and reach <= 0.0:
                    continue
                c = centre - v * (reach * m / START_SHIFTS)
                T = self.pinch_pose(u, v, li, c)
                shape = self._enters(T, li, suspect)
                if shape is None:
                    return T
                suspect = shape
                refuted.append(T)
        pens = [self.penetration(T, q) for T in refuted]
        return refuted[int(np.argmin(pens))]

    def approach(self, li: int) -> np.ndarray:
        """Wrist-frame approach direction (wrist -> pinch midpoint, normal to the pinch axis) at
        interpolation ``li`` (:func:`_approach`; once per hand).
        """
        return self._table.approaches[li]

    def pinch_pose(self, u: np.ndarray, v: np.ndarray, li: int, centre: np.ndarray) -> np.ndarray:
        """Wrist pose ``(4, 4)`` putting the pinch axis (at interpolation ``li``) along ``u``, the
        approach along ``v`` (unit, normal to ``u``) and the pinch midpoint at ``centre``.
        """
        src, mid = self._pinch_frame(li)
        dst = np.empty((3, 3))
        dst[:, 0], dst[:, 1] = u, v
        dst[:, 2] = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
        T = _EYE4.copy()
        T[:3, :3] = dst @ src.T
        T[:3, 3] = centre - T[:3, :3] @ mid
        return T

    def _pinch_frame(self, li: int) -> tuple[np.ndarray, np.ndarray]:
        """Wrist-frame pinch frame ``(3, 3)`` (columns: pinch axis, approach, their cross product) and
        pad midpoint ``(3,)`` at interpolation ``li`` (once per hand).
        """
        return self._table.pinch_frames[li]

    def lowest_point(self, world_T_wrist: np.ndarray, q: np.ndarray) -> float:
        """Lowest z [m] of the hand's collision shapes at a configuration."""
        frames = self.hand.frame_poses(world_T_wrist, q)
        low = np.inf
        for sh in self.hand.shapes:
            T = frames[sh.frame_id] @ sh.link_T_shape
            low = min(low, float(np.min(sh.vertices @ T[2, :3] + T[2, 3])))
        return low

    def _axis_weights(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The hull's face normals ``(f, 3)`` and :meth:`_sample_axis`'s draw probabilities ``(f,)``
        (``None`` when no face qualifies), made once with the starts.
        """
        hull = self._hull
        normals, areas = self._face_normals, np.array(hull.area_faces, dtype=float)
        if self.table:
            areas = areas * (np.abs(normals[:, 2]) < 0.5)
            if areas.sum() <= 0:
                areas = np.ones(len(normals)) * (np.abs(normals[:, 2]) < 0.9)
        return normals, (areas / areas.sum() if areas.sum() > 0 else None)

    def _sample_axis(self, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """A pinch axis: the normal of a hull face drawn with probability proportional to its area
        (restricted to near-horizontal faces with a table), jittered by about 5 degrees.

        Aligning the pinch with a face normal starts IPOPT close to an antipodal pair; on a smooth
        tessellated object (a sphere) this is as good as a uniform direction.
        """
        normals, p = self._axis_draw
        if p is None:
            u, face = rng.normal(size=3), -1
        else:
            # what rng.choice(len(normals), p=p) draws, from the same uniform sample, without its per-call
            # checks of p and cumulative sum
            face = int(self._axis_cdf.searchsorted(rng.random(), side="right"))
            u = -normals[face]
            u = u + rng.normal(size=3) * 0.08
        if self.table:
            u[2] = np.clip(u[2], -0.3, 0.3)
        return u / np.linalg.norm(u), face

    def face_width(self, face: int) -> float:
        """Smallest width [m] of the flat face (the hull's coplanar facet) that hull face ``face``
        belongs to, across directions in its plane (0 for ``face < 0``; computed once per facet).
        """
        return self._face_extents(face)[0]

    def face_length(self, face: int) -> float:
        """Largest width [m] of the flat face (the hull's coplanar facet) that hull face ``face`` belongs
        to, across the directions in its plane :meth:`face_width` samples (0 for ``face < 0``): a strip
        of a tessellated cylinder's side is as long as the cylinder.
        """
        return self._face_extents(face)[1]

    def _face_extents(self, face: int) -> tuple[float, float]:
        """``(smallest, largest)`` width [m] of hull face ``face``'s flat face (:func:`_cross_extents`),
        computed once per facet; ``(0, 0)`` for ``face < 0``.
        """
        if face < 0:
            return 0.0, 0.0
        i = int(self._facet_of[face])
        key = ("facet", i) if i >= 0 else ("face", face)
        if key not in self._widths:
            if i >= 0:
                pts, normal = self._triangles[self._facets[i]].reshape(-1, 3), self._facets_normal[i]
            else:
                pts, normal = self._triangles[face], self._face_normals[face]
            self._widths[key] = _cross_extents(pts, normal)
        return self._widths[key]


@dataclass(frozen=True, eq=False)
class _PinchTable:
    """What the starts read of a hand alone, for a fixed-finger posture: the thumb/index interpolation
    ``lam`` ``(k,)`` from ``pinch`` to ``open`` with its joints ``(k, nq_fingers)``, the primary pads'
    wrist-frame points and normals ``(k, 3)`` and apertures ``(k,)`` [m]; per interpolation index the
    wrist-frame poses of every model frame, the shapes' boxes and the pinch frame; the flush pads, the
    tip width [m], the shapes' boxes in their links and the radii [m] of balls inside them. Arrays are
    read-only: the problems of every object on the hand share them.
    """

    lam: np.ndarray
    lam_q: np.ndarray
    lam_pt: np.ndarray
    lam_pi: np.ndarray
    lam_nt: np.ndarray
    lam_ni: np.ndarray
    apertures: np.ndarray
    max_aperture: float
    flush_pads: tuple[int, int]
    tip_width: float
    boxes: tuple[np.ndarray, ...]
    inner: np.ndarray
    wrist_poses: tuple[np.ndarray, ...]
    wrist_boxes: tuple[tuple[np.ndarray, ...], ...]
    pinch_frames: tuple[tuple[np.ndarray, np.ndarray], ...]
    approaches: tuple[np.ndarray, ...]


@functools.lru_cache(maxsize=16)
def _pinch_table(hand: Hand, q_base: tuple[float, ...], var_idx: tuple[int, ...]) -> _PinchTable:
    """The :class:`_PinchTable` of ``hand`` with the fixed fingers at ``q_base`` and the thumb and index
    joints ``var_idx`` interpolated, made once per process (a hand is not changed after loading; a batch
    makes it in the parent, whose workers inherit it).
    """
    q_base_ = np.array(q_base, dtype=float)
    idx = np.array(var_idx, dtype=int)
    q_pinch = hand.posture("pinch")
    q_open = hand.posture("open")
    lam = np.linspace(0.0, 1.0, 41)
    rows = []
    for lval in lam:
        q = q_base_.copy()
        q[idx] = (q_pinch + lval * (q_open - q_pinch))[idx]
        pt, nt = hand.pad_points_world(np.eye(4), q, "thumb", [0])
        pi, ni = hand.pad_points_world(np.eye(4), q, "index", [0])
        rows.append((q, pt[0], pi[0], nt[0], ni[0]))
    lam_q = np.array([r[0] for r in rows])
    lam_pt = np.array([r[1] for r in rows])
    lam_pi = np.array([r[2] for r in rows])
    apertures = np.linalg.norm(lam_pi - lam_pt, axis=1)
    boxes_ = [rounded_box(sh) for sh in hand.shapes]
    boxes = (
        np.array([sh.frame_id for sh in hand.shapes], dtype=int),
        np.array([sh.link_T_shape for sh in hand.shapes], dtype=float).reshape(-1, 4, 4),
        np.array([c for c, _, _ in boxes_], dtype=float).reshape(-1, 3),
        np.array([h for _, h, _ in boxes_], dtype=float).reshape(-1, 3),
        np.array([r for _, _, r in boxes_], dtype=float),
    )
    inner = np.array([_inner_radius(sh, c) for sh, (c, _, _) in zip(hand.shapes, boxes_, strict=True)])
    wrist_poses, wrist_boxes, pinch_frames, approaches = [], [], [], []
    fid, S, c, h, r = boxes
    for li in range(len(lam)):
        F = np.array(hand.frame_poses(np.eye(4), lam_q[li]))
        Sw = F[fid] @ S
        wrist_poses.append(F)
        wrist_boxes.append((Sw[:, :3, :3], np.einsum("nij,nj->ni", Sw[:, :3, :3], c) + Sw[:, :3, 3], h, r))
        pt, pi = lam_pt[li], lam_pi[li]
        a = (pi - pt) / np.linalg.norm(pi - pt)
        b = _approach(hand, lam_q[li], pt, pi)
        approaches.append(b)
        pinch_frames.append((np.stack([a, b, np.cross(a, b)], axis=1), 0.5 * (pt + pi)))
    table = _PinchTable(
        lam, lam_q, lam_pt, lam_pi, np.array([r[3] for r in rows]), np.array([r[4] for r in rows]), apertures,
        float(apertures.max()), (flush_pad(hand, "thumb"), flush_pad(hand, "index")),
        min(tip_width(hand, "thumb"), tip_width(hand, "index")), boxes, inner, tuple(wrist_poses),
        tuple(wrist_boxes), tuple(pinch_frames), tuple(approaches),
    )
    _read_only(table)
    return table


def _read_only(value: object) -> None:
    """Mark every numpy array in ``value`` (a :class:`_PinchTable`, tuples of arrays) read-only."""
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    elif isinstance(value, tuple):
        for v in value:
            _read_only(v)
    elif isinstance(value, _PinchTable):
        for name in value.__dataclass_fields__:
            _read_only(getattr(value, name))


def _approach(hand: Hand, q: np.ndarray, pt: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Wrist-frame approach direction (wrist -> pinch midpoint, normal to the pinch axis) with the fingers
    at ``q`` and the primary pads at ``pt`` (thumb), ``pi`` (index) in the wrist frame.

    When the midpoint lies on the pinch axis through the wrist origin (a gripper whose pads face
    each other across the wrist frame's origin) the wrist gives no direction; then it is the
    hand's bulk (centroid of its collision-shape vertices) -> midpoint, and failing that any
    unit vector normal to the axis.
    """
    a = (pi - pt) / np.linalg.norm(pi - pt)
    m = 0.5 * (pt + pi)
    for origin in (np.zeros(3), None):
        if origin is None:
            frames = hand.frame_poses(np.eye(4), q)
            pts = [
                sh.vertices_in_link() @ frames[sh.frame_id][:3, :3].T + frames[sh.frame_id][:3, 3]
                for sh in hand.shapes
            ]
            origin = np.mean(np.concatenate(pts), axis=0) if pts else np.zeros(3)
        b = (m - origin) - a * ((m - origin) @ a)
        nb = float(np.linalg.norm(b))
        if nb > 1e-6:
            return b / nb
    b = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
    return b / np.linalg.norm(b)


def _inner_radius(shape, centre: np.ndarray) -> float:
    """Radius [m] of a ball about ``centre`` (shape frame) inside the shape: the smallest distance of
    the centre to the planes of its vertices' hull (inside the exact shape; 0 when outside).
    """
    nrm, top = _outward_planes(shape.vertices, shape.faces)
    return max(0.0, float((top - nrm @ centre).min())) if len(nrm) else 0.0


def _outward_planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals ``(f, 3)`` of a convex polytope turned away from its vertices' mean, and the
    vertices' largest projections on them ``(f,)`` (``n . x <= top`` inside; degenerate faces dropped).
    """
    v = np.asarray(vertices, dtype=float)
    tri = v[np.asarray(faces, dtype=int)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1)
    keep = length > 1e-14
    nrm = nrm[keep] / length[keep, None]
    nrm = nrm * np.where(np.einsum("ij,ij->i", nrm, tri[keep, 0] - v.mean(axis=0)) < 0, -1.0, 1.0)[:, None]
    return nrm, (v @ nrm.T).max(axis=0)


def _piece_support(vertices: np.ndarray, faces: np.ndarray, k: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directions ``(3, 3 + k)`` on which :meth:`PinchStarts._may_enter` projects a convex piece (the
    world axes and the normals of its ``k`` largest flat faces, by area) and the piece's smallest and
    largest projections on them ``(3 + k,)``.
    """
    v = np.asarray(vertices, dtype=float)
    tri = v[np.asarray(faces, dtype=int)]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(nrm, axis=1)
    nrm, area = nrm[length > 1e-14] / length[length > 1e-14, None], length[length > 1e-14]
    # a direction and its opposite give the same overlap: one sign, then the distinct directions by area
    sgn = np.where(nrm[np.arange(len(nrm)), np.argmax(np.abs(nrm), axis=1)] < 0, -1.0, 1.0)[:, None]
    _, first, inv = np.unique(np.round(nrm * sgn, 6), axis=0, return_index=True, return_inverse=True)
    total = np.bincount(inv.reshape(-1), weights=area, minlength=len(first))
    D = np.concatenate([np.eye(3), (nrm * sgn)[first[np.argsort(-total, kind="stable")[:k]]]]).T
    proj = v @ D
    return (D, proj.min(axis=0), proj.max(axis=0), *_outward_planes(vertices, faces))


def _cross_width(points: np.ndarray, u: np.ndarray, samples: int = 12) -> float:
    """Smallest width [m] of ``points`` ``(n, 3)`` across directions normal to the unit ``u``."""
    return _cross_extents(points, u, samples)[0]


def _cross_extents(points: np.ndarray, u: np.ndarray, samples: int = 12) -> tuple[float, float]:
    """``(smallest, largest)`` width [m] of ``points`` ``(n, 3)`` over ``samples`` directions
    ``d_j = cos(a_j) t1 + sin(a_j) t2`` normal to the unit ``u`` (``a_j = j pi / samples``, ``t1, t2``
    :func:`_tangents` of ``u``): the widths ``max_i p_i . d_j - min_i p_i . d_j``. The largest is at
    least ``cos(pi / (2 samples))`` times the points' diameter in the plane (99.1 % at 12 samples).
    """
    t1, t2 = _tangents(u)
    a = np.linspace(0.0, np.pi, samples, endpoint=False)
    proj = points @ (np.outer(np.cos(a), t1) + np.outer(np.sin(a), t2)).T
    widths = proj.max(axis=0) - proj.min(axis=0)
    return float(np.min(widths)), float(np.max(widths))


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``(3,)`` that make a right-handed orthonormal frame with the unit ``n``."""
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def _tip_vertices(hand: Hand, finger: str) -> np.ndarray:
    f = hand.fingers[finger]
    verts = [s.vertices_in_link() for s in hand.shapes if s.frame_id == f.tip_frame_id]
    return np.vstack(verts) if verts else np.zeros((0, 3))


def pad_overhang(hand: Hand, finger: str, pad: int) -> float:
    """How far [m] the finger's tip link reaches beyond its pad along the pad's outward normal,
    ``max over the tip link's collision vertices v of (v - p) . n`` (0 for a pad on the tip's hull
    with the hull's normal): the penetration of a flat face that the pad touches flush.
    """
    f = hand.fingers[finger]
    verts = _tip_vertices(hand, finger)
    if len(verts) == 0:
        return 0.0
    return max(0.0, float(np.max((verts - f.pads[pad]) @ f.pad_normals[pad])))


def flush_pad(hand: Hand, finger: str) -> int:
    """The pad candidate a start uses on a face wider than the fingertip.

    The primary pad (0) when the tip link does not reach beyond it by more than the validity
    check's penetration allowance (:func:`pad_overhang`, ``tol.PENETRATION_MAX``); else the
    candidate nearest to it, its normal within :data:`FLUSH_NORMAL_ANGLE` of the primary's, that
    the tip does not overhang (XHand: the primary pads' rounded normals leave 0.95 mm (thumb) and
    0.65 mm (index) of the tip beyond them; the candidates 6 and 5 mm further toward the tips
    are flush). The primary pad when there is no such candidate.
    """
    f = hand.fingers[finger]
    if pad_overhang(hand, finger, 0) <= tol.PENETRATION_MAX:
        return 0
    best, best_d = 0, np.inf
    for k in range(1, len(f.pads)):
        if f.pad_normals[k] @ f.pad_normals[0] < np.cos(FLUSH_NORMAL_ANGLE):
            continue
        if pad_overhang(hand, finger, k) > 1e-5:
            continue
        d = float(np.linalg.norm(f.pads[k] - f.pads[0]))
        if d < best_d:
            best, best_d = k, d
    return best


def tip_width(hand: Hand, finger: str) -> float:
    """Smallest width [m] of the finger's tip link across directions normal to its primary pad's normal."""
    verts = _tip_vertices(hand, finger)
    if len(verts) == 0:
        return 0.0
    return _cross_width(verts, hand.fingers[finger].pad_normals[0])


def pad_clearance(hand: Hand, finger: str, pad: int = 0, samples: int = 72) -> float:
    """How far [m] a finger's tip link reaches below its pad when the pad normal is horizontal.

    With the pad touching a vertical face at height ``h`` above a table, the tip link's lowest
    point sits ``h - c`` above the table, where ``c = min over rotations about the pad normal of
    max over the tip link's collision vertices of (p - v) . down``. A contact on a face lower than
    ``c`` is impossible without penetrating the table; this is the geometric blocker a flat
    fingertip cover removes.
    """
    f = hand.fingers[finger]
    p, n = f.pads[pad], f.pad_normals[pad]
    verts = _tip_vertices(hand, finger)
    if len(verts) == 0:
        return 0.0
    t1, t2 = _tangents(n)
    best = np.inf
    for a in np.linspace(0.0, 2 * np.pi, samples, endpoint=False):
        down = np.cos(a) * t1 + np.sin(a) * t2
        best = min(best, float(np.max((p - verts) @ down)))
    return max(best, 0.0)
