"""Starts of the power grasp (:mod:`p2popt.problems.power`): the palm geometry, a fist, and a hand
placed palm-first at a standoff with each finger closed until it touches.

The palm faces the object (palm normal along a sampled approach direction, fingers across the object's
long axis when it is elongated) a few millimetres off its surface, and each finger closes from the
``open`` posture toward a fist (flexion joints near their limits, the thumb in its ``pinch``
opposition) until it first touches the object (FCL).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from p2popt.collision import _support_points

__all__ = [
    "ACROSS_COS", "ACROSS_JITTER", "AIM_DEPTH", "AIM_FRACTIONS", "BOUND_MARGIN", "CLOSING_GRID", "ELONGATION",
    "SNAP_DEPTH", "PowerGuess", "PowerStarts",
]

#: Fractions of the way to the flexion limits of the aimed closing targets.
AIM_FRACTIONS = (0.15, 0.4, 0.65, 0.9)
#: Fractions of its range of the thumb's first joint (opposition) in the aimed targets.
THUMB_OPPOSITION = (0.2, 0.45, 0.7, 0.95)
#: Fractions of their range of the thumb's further joints in the aimed targets.
THUMB_FLEXION = (0.15, 0.5, 0.85)
#: A fingertip deeper than this [m] in the object is backed out by the snap.
SNAP_DEPTH = 0.25e-3
#: Depth [m] inside the object's smooth signed distance that an aimed target puts the first pad at.
AIM_DEPTH = 2e-3
#: An object whose convex hull is this many times longer along one principal axis than along the others
#: is elongated: a start approaching it from the side puts the fingers across that axis.
ELONGATION = 1.5
#: An approach is from the side of an elongated object when ``|cos|`` of its angle to the long axis is below this.
ACROSS_COS = 0.7
#: Standard deviation [rad] of the across-axis finger direction's turn toward the long axis (cut at 1.5 of it).
ACROSS_JITTER = 0.15


#: Closing steps of a finger: its posture at ``CLOSING_GRID`` evenly spaced fractions of the way from
#: ``open`` to the target is tested in turn for the first touch, which is then bisected.
CLOSING_GRID = 17
_GRID = np.linspace(0.0, 1.0, CLOSING_GRID)
_GRID.setflags(write=False)
#: A lower bound of the distances this far [m] above the closing's ``touch`` decides "no touch" without
#: FCL (FCL's signed distances agree with the exact ones far closer than this).
BOUND_MARGIN = 1e-6
#: Planes of a piece with more faces used for its separation bound (those facing the finger most).
BOUND_PLANES = 32


#: Per hand: what the starts make of the hand alone (the closing paths, the fingers' support points), shared
#: by every problem of that hand in a process (and by the workers forked after it was made).
_PER_HAND: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _hand_cache(hand, name: str) -> dict:
    """The dict ``name`` of :data:`_PER_HAND` for ``hand`` (made empty when first asked for)."""
    return _PER_HAND.setdefault(hand, {}).setdefault(name, {})


def _shape_pose(hand, frames, i: int) -> np.ndarray:
    """World pose ``(4, 4)`` of hand shape ``i`` from the world poses of the model frames."""
    sh = hand.shapes[i]
    return frames[sh.frame_id] @ sh.link_T_shape


@dataclass(frozen=True, eq=False)
class _Support:
    """The support points of a finger's shapes (:func:`~p2popt.collision._support_points`), one after the other.

    Attributes:
        local: ``(m, 3)`` the points in their shape's frame [m].
        slot: ``(m,)`` the shape (its position in the finger's shapes) of each point.
        radius: ``(m,)`` the points' radii [m].
        starts: ``(n_shapes,)`` first point of each shape.
        reach: ``(n_shapes,)`` radius of each shape's bounding sphere about its origin [m].
        shape_radius: ``(n_shapes,)`` each shape's support radius [m].
    """

    local: np.ndarray
    slot: np.ndarray
    radius: np.ndarray
    starts: np.ndarray
    reach: np.ndarray
    shape_radius: np.ndarray


@dataclass(frozen=True, eq=False)
class _ClosingPath:
    """A finger's shapes along its closing path with the root at the origin (:meth:`PowerStarts._path`).

    Attributes:
        points: ``(CLOSING_GRID, m, 3)`` support points of the finger's shapes at each grid posture [m]
            (``support``'s layout).
        centres: ``(CLOSING_GRID, n_shapes, 3)`` shape-frame origins [m].
        support: the finger's support points (:meth:`PowerStarts._support`).
    """

    points: np.ndarray
    centres: np.ndarray
    support: _Support


@dataclass(frozen=True)
class PowerGuess:
    """Initial guess of one start: wrist pose ``(4, 4)``, finger joints ``(nq_fingers,)`` and the pads
    used, ``((finger, pad), ...)``.
    """

    world_T_wrist: np.ndarray
    q: np.ndarray
    pads: tuple[tuple[str, int], ...]


class PowerStarts:
    """The start-generating half of :class:`~p2popt.problems.power.PowerGraspProblem` (it provides
    ``hand``, ``obj``, ``settings``, ``table``, ``world``, ``sdf``, ``pads`` and ``contact_points``).
    """

    def _palm_geometry(self) -> None:
        """Palm normal, finger axis, palm contact and aim points in the wrist frame (open posture).

        The palm normal is the face normal of the (first) palm shape closest to the mean pad normal
        of the non-thumb fingers; the palm contact candidate is the centre of that face and the aim
        point (where a start puts the object's centre line) its point at the finger bases' height.
        """
        hand = self.hand
        q = hand.posture("open")
        frames = hand.frame_poses(self._root_at_wrist(), q)
        others = [f for f in hand.fingers.values() if f.name != "thumb"]
        normals = np.array([frames[f.tip_frame_id][:3, :3] @ f.pad_normals[0] for f in others])
        n_est = normals.mean(axis=0)
        bases = np.array([frames[hand.frame_id(f.joints[0])][:3, 3] for f in others])  # joint frames
        centre = bases.mean(axis=0)
        palm_shapes = hand.shapes_of(["palm"])
        if palm_shapes:
            sh = hand.shapes[palm_shapes[0]]
            Ts = frames[sh.frame_id] @ sh.link_T_shape
            axes = np.hstack([Ts[:3, :3], -Ts[:3, :3]])
            k = int(np.argmax(n_est @ axes))
            n_palm = axes[:, k]
            local = sh.vertices
            lo, hi = local.min(axis=0), local.max(axis=0)
            face_c = 0.5 * (lo + hi)
            face_c[k % 3] = hi[k % 3] if k < 3 else lo[k % 3]
            palm_point = Ts[:3, :3] @ face_c + Ts[:3, 3]
            aim = Ts[:3, :3].T @ (centre - Ts[:3, 3])
            aim = np.clip(aim, lo, hi)
            aim[k % 3] = face_c[k % 3]
            aim_point = Ts[:3, :3] @ aim + Ts[:3, 3]
        else:
            n_palm = n_est / np.linalg.norm(n_est)
            palm_point = aim_point = centre + n_palm * (float(np.max(bases @ n_palm)) - centre @ n_palm)
        tips = np.array([frames[f.tip_frame_id][:3, :3] @ f.pads[0] + frames[f.tip_frame_id][:3, 3] for f in others])
        axis = tips.mean(axis=0) - aim_point
        axis -= n_palm * (axis @ n_palm)
        axis /= np.linalg.norm(axis)
        self.palm_normal = n_palm
        self.finger_axis = axis
        self.palm_point = palm_point
        self.aim_point = aim_point
        self.palm_lateral = np.cross(n_palm, axis)
        lat = bases @ self.palm_lateral
        self.finger_span = float(lat.max() - lat.min())
        self.q_closed = self._closed_posture(q, n_palm)
        self._aims = self._aim_postures(q, n_palm)
        self._aim_pads = self._aim_pad_points()

    def _object_tables(self) -> None:
        """What the starts read of the object, taken when the problem is built (read-only arrays): the
        centre of its bounding box, its convex hull's vertices, face normals and areas, the pieces'
        separation bounds (:meth:`_piece_bounds`), the long axis (:meth:`_long_axis`) and the shapes'
        reach (:meth:`_shape_reach`). A batch's workers, forked after the build, inherit them instead of
        each making them at its first start of the object (trimesh's hull alone: 5-10 ms per object).
        """
        hull = self.obj.mesh.convex_hull
        for name, value in (
            ("_centre", self.obj.mesh.bounds.mean(axis=0)), ("_hull_vertices", hull.vertices),
            ("_hull_normals", hull.face_normals), ("_hull_areas", hull.area_faces),
        ):
            a = np.array(value, dtype=float)
            a.setflags(write=False)
            setattr(self, name, a)
        self._piece_bounds()
        self._long_axis()
        self._shape_reach()

    def _root_at_wrist(self) -> np.ndarray:
        """Root pose ``(4, 4)`` putting the wrist frame at the origin in the ``open`` posture: the identity
        for a free hand (its wrist is its root), the inverse base-to-wrist transform for a hand on an arm.
        """
        hand = self.hand
        frames = hand.frame_poses(np.eye(4), hand.posture("open"))
        return np.linalg.inv(frames[hand.frame_id(hand.wrist_frame)])

    def _closed_posture(self, q_open: np.ndarray, n_palm: np.ndarray, reach: float = 0.85) -> np.ndarray:
        """A fist: every non-thumb joint that moves its pad toward the palm side (flexion) goes
        ``reach`` of the way to that limit, the others (abduction) stay open; the thumb takes the
        ``pinch`` posture (opposition).
        """
        hand = self.hand
        q = q_open.copy()
        pinch = hand.posture("pinch")
        q[hand.thumb.q_indices] = pinch[hand.thumb.q_indices]
        h = 1e-4
        root = self._root_at_wrist()
        for f in hand.fingers.values():
            if f.name == "thumb":
                continue
            p0 = hand.pad_points_world(root, q_open, f.name, [0])[0][0]
            for j in f.q_indices:
                dq = q_open.copy()
                dq[j] += h
                rate = (hand.pad_points_world(root, dq, f.name, [0])[0][0] - p0) @ n_palm / h
                if abs(rate) > 0.02:  # > 2 cm/rad toward or away from the palm side: flexion
                    limit = hand.upper[j] if rate > 0 else hand.lower[j]
                    q[j] = q_open[j] + reach * (limit - q_open[j])
        return q

    def _aim_postures(self, q_open: np.ndarray, n_palm: np.ndarray) -> dict[str, np.ndarray]:
        """Candidate closing targets per finger, ``(k, n_joints_of_finger)``: for a finger, its first
        flexion joint (as in :meth:`_closed_posture`) and its further flexion joints (together) at
        ``AIM_FRACTIONS`` of the way from ``open`` to their limit, the other joints open; for the
        thumb, its first joint at ``THUMB_OPPOSITION`` and its second and remaining joints at
        ``THUMB_FLEXION`` fractions of their range (opposition and flexion, 36 targets).
        """
        hand = self.hand
        fr = AIM_FRACTIONS
        out = {}
        closed = self.q_closed
        for f in hand.fingers.values():
            idx = np.asarray(f.q_indices)
            if f.name == "thumb":
                lo, hi = hand.lower[idx], hand.upper[idx]
                rows = []
                for a in THUMB_OPPOSITION:
                    for b in THUMB_FLEXION if len(idx) > 1 else [0.0]:
                        for c in THUMB_FLEXION if len(idx) > 2 else [0.0]:
                            frac = np.array([a, b] + [c] * (len(idx) - 2))[: len(idx)]
                            rows.append(lo + frac * (hi - lo))
                out[f.name] = np.array(rows)
                continue
            flex = [k for k, j in enumerate(idx) if closed[j] != q_open[j]]
            limit = q_open[idx] + (closed[idx] - q_open[idx]) / 0.85  # the flexion limits
            rows = []
            for a in fr:
                for b in (fr if len(flex) > 1 else [0.0]):
                    q = q_open[idx].copy()
                    for n, k in enumerate(flex):
                        t = a if n == 0 else b
                        q[k] = q_open[idx][k] + t * (limit[k] - q_open[idx][k])
                    rows.append(q)
            out[f.name] = np.array(rows)
        return out

    def _aimed_targets(self, T: np.ndarray) -> np.ndarray:
        """Closing target ``(nq_fingers,)`` for wrist pose ``T``: per finger the candidate of
        :meth:`_aim_postures` whose first pad lands nearest ``AIM_DEPTH`` inside the object's smooth
        signed distance (the finger then closes toward it until its first touch).
        """
        q = self.q_closed.copy()
        fingers = list(self.hand.fingers.values())
        local = [self._aim_pads[f.name] for f in fingers]
        sd = self.sdf.value(np.concatenate(local) @ T[:3, :3].T + T[:3, 3])  # every finger's at once
        at = 0
        for f, pts in zip(fingers, local, strict=True):
            cands = self._aims[f.name]
            q[np.asarray(f.q_indices)] = cands[int(np.argmin(np.abs(sd[at : at + len(pts)] + AIM_DEPTH)))]
            at += len(pts)
        return q

    def _aim_pad_points(self) -> dict[str, np.ndarray]:
        """First-pad positions ``(k, 3)`` [m] of every finger's aimed candidates (:meth:`_aim_postures`, the
        other joints open) with the root at the origin: a start's pads are these moved by its root pose
        (the candidates do not depend on the start, so their kinematics run once per problem).
        """
        hand = self.hand
        q_open = hand.posture("open")
        out = {}
        for f in hand.fingers.values():
            idx = np.asarray(f.q_indices)
            cands = self._aims[f.name]
            pts = np.empty((len(cands), 3))
            for k, qc in enumerate(cands):
                qq = q_open.copy()
                qq[idx] = qc
                R, p = hand.frame_pose(np.eye(4), qq, f.tip_frame_id)
                pts[k] = R @ f.pads[0] + p
            out[f.name] = pts
        return out

    def initial_guess(self, start: int, seed: int) -> PowerGuess:
        """Deterministic initial guess of start ``start`` for ``seed`` (module docstring)."""
        rng = np.random.default_rng([int(seed), int(start), 7])
        hand = self.hand
        v = self._sample_approach(rng)
        f_dir = self._sample_finger_direction(v, rng)
        src = np.stack([self.palm_normal, self.finger_axis, np.cross(self.palm_normal, self.finger_axis)], axis=1)
        dst = np.stack([v, f_dir, np.cross(v, f_dir)], axis=1)
        R = dst @ src.T
        centre, verts = self._centre, self._hull_vertices
        h = float(np.max((verts - centre) @ (-v)))
        # the object's centre line meets the palm at the aim point, shifted toward the wrist by a
        # fraction of the object's half size along the fingers, so that they can wrap it
        along = float(np.max((verts - centre) @ f_dir))
        offset = -f_dir * along * rng.uniform(*self.settings.wrap_shift)
        best = None
        for standoff in self.settings.standoffs:  # the palm distance whose closing lands the pads best
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = centre - v * (h + standoff) - R @ self.aim_point - offset
            if self.table:  # keep the hand above the table
                T[2, 3] += self._table_lift(T, hand.posture("open"))
            q = self._close_fingers(T, self._aimed_targets(T) if self.settings.closing == "aimed" else self.q_closed)
            pts = self.contact_points(T, q)
            score = float(np.sum(np.abs(self.sdf.value(pts))))
            if best is None or score < best[0]:
                best = (score, T, q)
        return PowerGuess(best[1], best[2], self.pads)

    def _sample_approach(self, rng: np.random.Generator) -> np.ndarray:
        """Palm-normal direction (toward the object): minus a hull face normal drawn by area (from
        above or the side with a table), jittered by ~8 degrees.
        """
        normals, areas = self._hull_normals, self._hull_areas.copy()
        if self.table:
            areas = areas * (normals[:, 2] > -0.3)
        u = -normals[rng.choice(len(normals), p=areas / areas.sum())] if areas.sum() > 0 else rng.normal(size=3)
        u = u + rng.normal(size=3) * 0.14
        if self.table:
            u[2] = min(u[2], 0.3)
        return u / np.linalg.norm(u)

    def _sample_finger_direction(self, v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A finger axis perpendicular to the approach ``v`` (the roll about it): random, except for an
        elongated object (:meth:`_long_axis`) approached from its side (``|v . a| < ACROSS_COS``), where
        the fingers run across the long axis ``a`` (along ``+-v x a``, the sign drawn, turned toward ``a``
        by a normal draw times ``ACROSS_JITTER`` rad, at most 1.5 times that) so that they wrap it. With a
        random roll, starts with the fingers along a 30 x 80 mm cylinder were valid after the squeeze 5
        times in 58, across it 27 in 34.
        """
        base = rng.normal(size=3)
        base -= v * (base @ v)
        axis = self._long_axis()
        if axis is not None and abs(float(v @ axis)) < ACROSS_COS:
            across = np.cross(v, axis)
            across /= np.linalg.norm(across)
            w = np.cross(v, across)
            a = ACROSS_JITTER * float(np.clip(base @ w, -1.5, 1.5))  # the draw's normal component along w
            base = (1.0 if base @ across >= 0 else -1.0) * np.cos(a) * across + np.sin(a) * w
        return base / np.linalg.norm(base)

    def _long_axis(self) -> np.ndarray | None:
        """Unit long axis ``(3,)`` of an elongated object, or None: the principal inertia axis of its convex
        hull along which the hull's extent is at least ``ELONGATION`` times its extent along either other
        axis (made once, kept by the problem).
        """
        if "_long_axis_v" not in self.__dict__:
            hull = self.obj.mesh.convex_hull
            vecs = np.asarray(hull.principal_inertia_vectors, dtype=float)  # rows, unit
            verts = np.asarray(hull.vertices, dtype=float)
            ext = np.ptp(verts @ vecs.T, axis=0)
            k = int(np.argmax(ext))
            others = np.delete(ext, k)
            self._long_axis_v = vecs[k] / np.linalg.norm(vecs[k]) if ext[k] >= ELONGATION * others.max() else None
        return self._long_axis_v

    def _table_lift(self, T: np.ndarray, q: np.ndarray) -> float:
        self._world_at = None
        self.world.set_configuration(T, q)
        low = min(w.p_hand[2] for w in self.world.witnesses(object_=False, self_collision=False)) if self.table else 0.0
        return max(0.0, self.settings.standoffs[0] - low)

    def _close_fingers(self, T: np.ndarray, q_closed: np.ndarray) -> np.ndarray:
        """Close each finger from ``open`` toward ``q_closed`` until it is ``touch`` from the object;
        with ``aimed`` closing the thumb closes last and also stops ``touch`` from the closed fingers.
        """
        hand, s = self.hand, self.settings
        self._world_at = None
        q_open = hand.posture("open")
        q = q_open.copy()
        aimed = s.closing == "aimed"
        order = list(hand.fingers.values())
        if aimed:
            order = [f for f in order if f.name != "thumb"] + [f for f in order if f.name == "thumb"]
        for f in order:
            idx = f.q_indices
            shapes = hand.shapes_of([f.name])
            pairs, others, centres_b, reach = (), [], None, None
            if aimed and f.name == "thumb":
                frames_q = hand.frame_poses(T, q)
                self.world.set_frame_poses(frames_q)  # the other fingers where they closed
                others = [i for i, sh in enumerate(hand.shapes) if sh.finger not in ("thumb", "palm")]
                pairs = tuple((a, b) for a in shapes for b in others)
                # the pairs' bounding-sphere gaps, so that FCL's pair loop sees only the pairs within touch
                radius = self.world.shape_radii
                centres_b = np.array([_shape_pose(hand, frames_q, b)[:3, 3] for b in others])
                reach = radius[shapes][:, None] + radius[others][None, :]

            path = self._path(f, q_closed)
            R, t = T[:3, :3], T[:3, 3]
            planes = self._closing_planes(path.centres.mean(axis=(0, 1)) @ R.T + t)
            sup = path.support
            lb_grid = self._shape_bounds(path.points @ R.T + t, path.centres @ R.T + t, sup, planes)
            link_T_shape = np.array([hand.shapes[i].link_T_shape for i in shapes])
            frame_ids = [hand.shapes[i].frame_id for i in shapes]

            idx = np.asarray(idx)
            q_from, q_step = q_open[idx], q_closed[idx] - q_open[idx]  # the closing's joints: q_from + lam q_step

            def touches(lam: float, lb: np.ndarray | None = None, idx=idx, shapes=shapes, pairs=pairs,
                        others=others, centres_b=centres_b, reach=reach, sup=sup, planes=planes,
                        link_T_shape=link_T_shape, frame_ids=frame_ids, q_from=q_from, q_step=q_step) -> bool:
                """Whether the finger at ``lam`` of its closing is within ``touch`` of the object, the table
                (or, the thumb, the closed fingers): FCL asked shape by shape, nearest bound first, only
                for the shapes whose lower bound ``lb`` (``(n_shapes,)``, made here when None) is under
                ``touch``, and no further once one touches (the decision of FCL's smallest distance).
                """
                qq = q.copy()
                qq[idx] = q_from + lam * q_step
                frames = hand.frame_poses_view(T, qq)
                poses = np.array([frames[k] for k in frame_ids]) @ link_T_shape
                if lb is None:
                    W = np.einsum("pij,pj->pi", poses[sup.slot, :3, :3], sup.local) + poses[sup.slot, :3, 3]
                    lb = self._shape_bounds(W[None], poses[None, :, :3, 3], sup, planes)[0]
                cut = s.touch + BOUND_MARGIN
                lbl = lb.tolist()
                order = sorted((n for n, v in enumerate(lbl) if v < cut), key=lbl.__getitem__)  # stable
                near_pairs = []
                if pairs:
                    near = np.linalg.norm(poses[:, None, :3, 3] - centres_b[None], axis=2) - reach <= s.touch + 1e-9
                    near_pairs = [(shapes[i], others[j]) for i, j in zip(*np.nonzero(near), strict=True)]
                if not order and not near_pairs:
                    return False
                self.world.place_shape_poses(shapes, poses, frames)
                for n in order:
                    if self.world.min_distance([shapes[n]], activation=0.05) < s.touch:
                        return True
                return bool(near_pairs) and self.world.min_pair_distance(near_pairs, activation=s.touch) < s.touch

            lams = _GRID
            # the first touch; a grid posture whose distance bound clears ``touch`` is no touch without FCL
            clear = self._path_bounds(T, path, pairs, q, lb_grid) >= s.touch + BOUND_MARGIN
            hit = next((k for k, lv in enumerate(lams) if not clear[k] and touches(lv, lb_grid[k])), None)
            if hit is None:
                lam = 1.0
            elif hit == 0:
                lam = 0.0
            else:
                lo, hi = lams[hit - 1], lams[hit]
                for _ in range(6):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (lo, mid) if touches(mid) else (mid, hi)
                lam = lo
            q[idx] = q_from + lam * q_step
        return q

    def _point_jacobian(self, T: np.ndarray, q: np.ndarray, frame_id: int, point: np.ndarray) -> np.ndarray:
        """Jacobian ``(3, nq_fingers)`` [m/rad] of the world position of the point fixed to frame
        ``frame_id`` that is at ``point`` [m] (world) for root pose ``T`` and finger joints ``q``:
        ``J_v - [point - o]_x J_w`` of the frame's Jacobian in world-aligned axes (Pinocchio).
        """
        hand = self.hand
        data = self.__dict__.get("_jacobian_data")
        if data is None:
            data = self._jacobian_data = hand.model.createData()
        J = pin.computeFrameJacobian(
            hand.model, data, hand.q_model(T, q), int(frame_id), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )[:, 6:]
        r0, r1, r2 = np.asarray(point, dtype=float) - data.oMf[int(frame_id)].translation
        w0, w1, w2 = J[3], J[4], J[5]
        # r x w column by column: np.cross's products and differences without its axis handling (~0.1 ms)
        return J[:3] - np.array([r1 * w2 - r2 * w1, r2 * w0 - r0 * w2, r0 * w1 - r1 * w0])

    def _path(self, f, q_closed: np.ndarray) -> _ClosingPath:
        """The shapes of finger ``f`` at the closing grid toward ``q_closed`` (its joints; the rest open)
        with the root at the origin, made once per finger and target (the aimed targets are a fixed set)
        and kept per hand (:data:`_PER_HAND`: they depend on the hand alone, so every object's problem in a
        process, and the workers forked after, share them).
        """
        hand = self.hand
        idx = np.asarray(f.q_indices)
        cache = _hand_cache(hand, "paths")
        key = (f.name, np.asarray(q_closed, dtype=float)[idx].tobytes())
        path = cache.get(key)
        if path is not None:
            return path
        q_open = hand.posture("open")
        shapes = hand.shapes_of([f.name])
        sup = self._support(f)
        points = np.empty((CLOSING_GRID, len(sup.local), 3))
        centres = np.empty((CLOSING_GRID, len(shapes), 3))
        for k, lam in enumerate(np.linspace(0.0, 1.0, CLOSING_GRID)):
            qq = q_open.copy()
            qq[idx] = q_open[idx] + lam * (q_closed[idx] - q_open[idx])
            frames = hand.frame_poses_view(np.eye(4), qq)
            for n, i in enumerate(shapes):
                S = frames[hand.shapes[i].frame_id] @ hand.shapes[i].link_T_shape
                rows = slice(sup.starts[n], sup.starts[n] + np.count_nonzero(sup.slot == n))
                points[k, rows] = sup.local[rows] @ S[:3, :3].T + S[:3, 3]
                centres[k, n] = S[:3, 3]
        path = cache[key] = _ClosingPath(points, centres, sup)
        return path

    def _support(self, f) -> _Support:
        """The support points of finger ``f``'s shapes (made once per finger, kept per hand)."""
        cache = _hand_cache(self.hand, "supports")
        sup = cache.get(f.name)
        if sup is None:
            support = [_support_points(self.hand.shapes[i]) for i in self.hand.shapes_of([f.name])]
            sizes = [len(p) for p, _ in support]
            sup = cache[f.name] = _Support(
                local=np.concatenate([p for p, _ in support]),
                slot=np.repeat(np.arange(len(support)), sizes),
                radius=np.concatenate([np.full(len(p), r) for p, r in support]),
                starts=np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int),
                reach=np.array([float(np.max(np.linalg.norm(p, axis=1))) + r for p, r in support]),
                shape_radius=np.array([r for _, r in support]),
            )
        return sup

    def _path_bounds(
        self, T: np.ndarray, path: _ClosingPath, pairs, q: np.ndarray, shape_bounds: np.ndarray | None = None
    ) -> np.ndarray:
        """Lower bounds ``(CLOSING_GRID,)`` [m] of the closing finger's distance to the object pieces and
        the table (:meth:`_shape_bounds`, or their ``shape_bounds`` ``(CLOSING_GRID, n_shapes)`` when
        made already), and of its ``pairs`` with the other fingers' shapes (at joints ``q``: at least
        their bounding spheres' gap), at the grid postures of ``path`` for root pose ``T``.
        """
        R, t = T[:3, :3], T[:3, 3]
        if shape_bounds is None:
            shape_bounds = self._shape_bounds(path.points @ R.T + t, path.centres @ R.T + t, path.support)
        best = shape_bounds.min(axis=1)
        if pairs:
            C = path.centres @ R.T + t
            hand = self.hand
            frames = hand.frame_poses_view(T, q)
            others = sorted({b for _, b in pairs})
            Co = np.array([(frames[hand.shapes[i].frame_id] @ hand.shapes[i].link_T_shape)[:3, 3] for i in others])
            ro = self._shape_reach()[others]
            gaps = np.linalg.norm(C[:, :, None, :] - Co[None, None], axis=3) - path.support.reach[None, :, None] - ro
            best = np.minimum(best, gaps.min(axis=(1, 2)))
        return best

    def _shape_reach(self) -> np.ndarray:
        """Radius [m] ``(n_shapes,)`` of each hand shape's bounding sphere about its origin from its support
        points (:func:`~p2popt.collision._support_points`: the farthest point plus the radius; made once, kept
        by the problem).
        """
        reach = self.__dict__.get("_reach_of")
        if reach is None:
            reach = self._reach_of = np.array([
                float(np.max(np.linalg.norm(p, axis=1))) + r for p, r in map(_support_points, self.hand.shapes)
            ])
        return reach

    def _closing_planes(self, centre: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """Per object piece (:meth:`_piece_bounds`): its half-spaces ``A (k, 3)``, ``b (k,)`` -- of a piece with
        more than ``BOUND_PLANES`` faces those facing the point ``centre`` (3,) [m] most -- and the centre
        and radius [m] of its bounding ball: the separation bounds of a finger closing around ``centre``.
        """
        out = []
        for A, b, pc, pr in self._piece_bounds():
            if len(b) > BOUND_PLANES:
                k = np.argpartition(A @ (centre - pc), -BOUND_PLANES)[-BOUND_PLANES:]
                A, b = A[k], b[k]
            out.append((A, b, pc, pr))
        return out

    def _shape_bounds(self, W: np.ndarray, C: np.ndarray, sup: _Support, planes=None) -> np.ndarray:
        """Lower bounds ``(g, n_shapes)`` [m] of each of a finger's shapes' distance to the object pieces
        and the table at ``g`` postures: ``W (g, m, 3)`` the world support points ``sup`` (:meth:`_support`),
        ``C (g, n_shapes, 3)`` the shapes' world origins; ``planes`` the pieces' half-spaces used
        (:meth:`_closing_planes`, by default those facing the mean of ``C``).

        A piece ``{x : A x <= b}`` (``b`` the largest ``A v`` over its vertices) is at least
        ``max_k (min_{p in P} a_k^T p - b_k) - r`` from a shape ``hull(P) + ball(r)`` and at least the gap
        of the two bounding spheres; the table ``z <= 0`` at least ``min_p p_z - r``.
        """
        if planes is None:
            planes = self._closing_planes(C.mean(axis=(0, 1)))
        best = np.full(C.shape[:2], np.inf)
        r = sup.shape_radius
        for A, b, pc, pr in planes:
            sphere = np.linalg.norm(C - pc, axis=2) - sup.reach - pr
            S = np.minimum.reduceat(W @ A.T - b, sup.starts, axis=1)
            best = np.minimum(best, np.maximum(sphere, S.max(axis=2) - r))
        if self.table:
            best = np.minimum(best, np.minimum.reduceat(W[:, :, 2], sup.starts, axis=1) - r)
        return best

    def _piece_bounds(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """Per object piece: its half-spaces ``A (k, 3)``, ``b (k,)`` with every vertex inside, the centre
        and radius [m] of a ball containing it (made once, kept by the problem).
        """
        out = self.__dict__.get("_pieces_b")
        if out is None:
            out = []
            for piece, (A, _) in zip(self.obj.pieces, self.obj.planes(), strict=True):
                v = np.asarray(piece.vertices, dtype=float)
                c = v.mean(axis=0)
                out.append((A, np.max(v @ A.T, axis=0), c, float(np.max(np.linalg.norm(v - c, axis=1)))))
            self._pieces_b = out
        return out

    def _tip_witnesses(self, names, activation: float) -> dict[str, list]:
        """Per finger (or ``"palm"``) of ``names``, in that order: the object witnesses of its tip shapes
        within ``activation`` [m] at the world's placement, in :meth:`~p2popt.collision.CollisionWorld.witnesses`'
        order (one query for them all: the same witnesses as one per finger).
        """
        tips = {name: self._tip_of[name] for name in names}
        owner = {i: name for name, shapes in tips.items() for i in shapes}
        out: dict[str, list] = {name: [] for name in tips}
        for w in self.world.witnesses(shapes=list(owner), activation=activation, table=False, self_collision=False):
            if w.other.startswith("object"):
                out[owner[w.shape]].append(w)
        return out

    def snap_fingers(self, T: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Finger joints ``(nq_fingers,)`` with every fingertip that is between ``touch`` and
        ``settings.snap`` [m] from the object (FCL), or more than ``SNAP_DEPTH`` inside it (no room left
        to squeeze), moved to ``touch / 2`` from its surface: a Gauss-Newton step of the finger's
        joints along the tip's witness normal (the analytic point Jacobian, least squares), kept
        when the tip then lies within ``touch`` of the surface, no shape of the finger penetrates the
        object by more than ``touch`` and the joints stay within the problem's bounds (their limits less
        ``settings.joint_margin``; up to 3 steps).
        """
        return self._snap(T, q)[0]

    def _snap(self, T: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, list[np.ndarray] | None]:
        """:meth:`snap_fingers`, and the world poses ``(4, 4)`` of every model frame at the joints returned,
        at which the problem's world is then placed (every shape; ``None`` and not placed when the snap is
        off): the check of the snapped configuration reuses that placement and its FCL queries.
        """
        hand, s = self.hand, self.settings
        q = np.asarray(q, dtype=float).copy()
        if s.snap <= 0:
            return q, None
        world = self.world
        self._world_at = None

        def nearest(tips):
            """The tips' nearest object witness within ``snap``, or None."""
            ws = [w for w in world.witnesses(shapes=tips, activation=s.snap, table=False, self_collision=False)
                  if w.other.startswith("object")]
            return min(ws, key=lambda w: w.distance) if ws else None

        # every shape at q; a finger that moves places its shapes again (where it ends or back at q), so the
        # world ends placed at the joints returned
        world.set_frame_poses(hand.frame_poses_view(T, q))
        # every tip's witnesses at q in one query (a finger's own tips are not moved by the fingers before it)
        first = self._tip_witnesses(hand.fingers, s.snap)
        for f in hand.fingers.values():
            tips, shapes, idx = self._tip_of[f.name], hand.shapes_of([f.name]), np.asarray(f.q_indices)
            ws = first[f.name]
            w = min(ws, key=lambda w: w.distance) if ws else None
            if w is None:
                continue
            if not (s.touch < w.distance <= s.snap or w.distance < -SNAP_DEPTH):
                continue
            qf = q.copy()
            for _ in range(3):
                J = self._point_jacobian(T, qf, f.tip_frame_id, w.p_hand)[:, idx]
                target = -w.normal * (w.distance - 0.5 * s.touch)
                dq = np.linalg.lstsq(J, target, rcond=1e-6)[0]
                qf[idx] = np.clip(qf[idx] + dq, self.q_lower[idx], self.q_upper[idx])
                world.place_shapes(hand.frame_poses_view(T, qf), shapes)
                w = nearest(tips)
                if w is None or -s.touch <= w.distance <= s.touch:
                    break
            ok = w is not None and -s.touch <= w.distance <= s.touch
            ok = ok and world.min_distance(shapes, activation=s.touch, table=self.table) >= -s.touch
            if ok:
                q = qf
            else:  # put the finger back
                world.place_shapes(hand.frame_poses_view(T, q), shapes)
        frames = hand.frame_poses(T, q)
        self._world_at = frames
        return q, frames

