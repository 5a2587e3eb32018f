"""FCL witness rows of an NLP: linearised signed distances [m], refreshed between rounds.

**Unit convention**: a row is ``unit`` times the linearised distance in metres; the problem declares
the unit of its rows (:attr:`~p2popt.problems.solver.NLP.row_unit`) and the solver builder converts
every tolerance given in metres with it, so one tolerance means the same length in every problem.

For a witness with hand point ``p`` (link-fixed, link-local ``v``), other point ``w`` and unit normal
``n`` from the other body toward the hand, the row is ``n^T (p(x) - w)`` for the object and the table
and ``n^T (p_a(x) - p_b(x))`` between two hand shapes (both link-local); it equals the FCL distance
at the iterate where the witness was taken (sequential convexification, as in
:mod:`p2popt.problems.precise`). Every (shape, body) pair has a fixed slot, so the NLP is built once
and a round only changes parameters and bounds; slots without a witness get a ``-inf`` bound.

**Face rows of a box.** A box shape given ``face_slots`` (``K``) also has, per object piece, ``K`` rows of
the piece's vertices nearest its faces against the face planes, which turn with the link: for a vertex
``u`` (world, fixed) and the box face ``{y : m^T y = d}`` (link frame, ``m`` outward) that ``u`` is farthest
outside of at the round's configuration, the row ``(R_l(x) m)^T (u - o_l(x)) - d`` with ``(R_l, o_l)`` the
link's world pose. Each row is a lower bound of the vertex's distance to the box (a face plane that a point
is outside of separates it from the box; for a vertex inside, minus its depth), and it sees what the
nearest point's single row does not: a rotation of the box about its witness point tilts a face into the
piece's other vertices.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence

import casadi as ca
import numpy as np

from p2popt.collision import TABLE, CollisionWorld, Witness
from p2popt.hands.model import Hand

#: Millimetres per metre (for messages and the millimetre-scaled cost weights).
MM = 1e3


class WitnessRows:
    """Slots for every (shape, object piece), (shape, table) and checked self pair.

    Args:
        hand: the hand.
        world: its collision world (object pieces, table, self pairs).
        shapes: hand shapes with object / table slots.
        unit: row units per metre (1 for metres, 1000 for millimetres).
        face_slots: per box shape index, how many face rows it has per object piece (module docstring),
            after the plain and the self rows.
    """

    def __init__(
        self,
        hand: Hand,
        world: CollisionWorld,
        shapes: Sequence[int],
        unit: float = 1.0,
        face_slots: Mapping[int, int] | None = None,
    ) -> None:
        self.hand = hand
        self.unit = float(unit)
        self.world = world
        # face rows: (shape, piece, its columns after the plain slots' in the plain block)
        self.faces: list[tuple[int, int, range]] = []
        n_face = 0
        for i, k in (face_slots or {}).items():
            if hand.shapes[i].kind != "box":
                raise ValueError(f"face rows need a box shape, not {hand.shapes[i].kind} ({hand.shapes[i].name})")
            for j in range(world.n_pieces):
                self.faces.append((i, j, range(n_face, n_face + int(k))))
                n_face += int(k)
        self.n_face = n_face
        self.plain: dict[tuple[int, str], int] = {}
        for i in shapes:
            for j in range(world.n_pieces):
                self.plain[(i, f"object:{j}")] = len(self.plain)
            if world.table:
                self.plain[(i, TABLE)] = len(self.plain)
        self.pairs = {pair: k for k, pair in enumerate(world.self_pairs)}
        self.n_rows = len(self.plain) + len(self.pairs) + self.n_face
        self._frame_of = [s.frame_id for s in hand.shapes]  # each shape's model frame

    def parameters(self, add: Callable[[str, int, int], ca.SX], tag: str = "") -> tuple[ca.SX, ca.SX]:
        """Declare the parameter blocks through ``add(name, rows, cols)``: ``(7, n_plain)`` link
        point, normal and ``n^T w`` per object/table slot and ``(9, n_self)`` two link points and a
        normal per self pair.
        """
        return (
            add(f"slots{tag}", 7, max(len(self.plain) + self.n_face, 1)),
            add(f"self{tag}", 9, max(len(self.pairs), 1)),
        )

    def rows(
        self,
        P_plain: ca.SX,
        P_self: ca.SX,
        world_point: Callable[[int, ca.SX], ca.SX],
        world_vector: Callable[[int, ca.SX], ca.SX] | None = None,
        face_vector: Callable[[int, ca.SX], ca.SX] | None = None,
    ) -> list[ca.SX]:
        """The rows (``unit`` per metre), given ``world_point(frame_id, v_local)`` of the NLP's configuration.

        With ``world_vector(frame_id, n_local)`` (the link's rotation applied to a link-local direction) the
        self pairs' normals are link-local to the second shape's link (:meth:`fill` with
        ``self_normals_local``) and turn with it: ``(R_b n_b)^T (p_a(x) - p_b(x))``, the same value at the
        configuration of the witness, whose first-order change then includes the plane's rotation with
        the link (two links closing on each other: a world-fixed normal misjudges it by the angle the
        links turn through). ``face_vector`` (the same map) turns the face rows' normals (required with face
        rows).
        """
        shapes = self.hand.shapes
        out = []
        for (i, _), c in self.plain.items():
            v, nrm, off = P_plain[0:3, c], P_plain[3:6, c], P_plain[6, c]
            out.append((ca.dot(nrm, world_point(shapes[i].frame_id, v)) - off) * self.unit)
        for (a, b), c in self.pairs.items():
            va, vb, nrm = P_self[0:3, c], P_self[3:6, c], P_self[6:9, c]
            gap = world_point(shapes[a].frame_id, va) - world_point(shapes[b].frame_id, vb)
            if world_vector is not None:
                nrm = world_vector(shapes[b].frame_id, nrm)
            out.append(ca.dot(nrm, gap) * self.unit)
        if self.faces:
            if face_vector is None:
                raise ValueError("face rows need face_vector")
            for _, origin, u, normal, d in self._face_terms(P_plain, world_point, face_vector):
                out.append((ca.dot(normal, u - origin) - d) * self.unit)
        return out

    def _face_terms(
        self,
        P_plain: ca.SX,
        world_point: Callable[[int, ca.SX], ca.SX],
        face_vector: Callable[[int, ca.SX], ca.SX],
    ) -> Iterator[tuple[int, ca.SX, ca.SX, ca.SX, ca.SX]]:
        """Per face row, in the rows' order: ``(frame id, the frame's origin o (3, 1) [m], the object
        vertex u (3, 1) [m], the face's normal N (3, 1) turned with the frame, the offset d [m])``; the row
        is ``N^T (u - o) - d``.
        """
        shapes, n_plain = self.hand.shapes, len(self.plain)
        for i, _, cols in self.faces:
            fid = shapes[i].frame_id
            origin = world_point(fid, ca.DM.zeros(3))
            for c in cols:
                u, m, d = P_plain[0:3, n_plain + c], P_plain[3:6, n_plain + c], P_plain[6, n_plain + c]
                yield fid, origin, u, face_vector(fid, m), d

    def rows_and_jacobian(
        self,
        P_plain: ca.SX,
        P_self: ca.SX,
        world_point: Callable[[int, ca.SX], ca.SX],
        point_jacobian: Callable[[int, ca.SX, ca.SX], ca.SX],
        face_vector: Callable[[int, ca.SX], ca.SX] | None = None,
        direction_jacobian: Callable[[int, ca.SX, ca.SX], ca.SX] | None = None,
    ) -> tuple[list[ca.SX], list[ca.SX]]:
        """:meth:`rows` (the same expressions) and their Jacobian rows ``(1, n_x)``, given
        ``point_jacobian(frame_id, a (1, 3), P (3, 1))`` = ``a dP/dx`` for a point ``P`` fixed on that frame
        (:meth:`~p2popt.problems.motion.FrameMotion.point`); with face rows also ``face_vector`` (as in
        :meth:`rows`) and ``direction_jacobian(frame_id, a (1, 3), n (3, 1))`` = ``a dn/dx`` for a direction
        ``n`` fixed on that frame (:meth:`~p2popt.problems.motion.FrameMotion.direction`): a face row
        ``N^T (u - o) - d`` changes by ``(u - o)^T dN/dx - N^T do/dx``.
        """
        shapes = self.hand.shapes
        rows, jac = [], []
        for (i, _), c in self.plain.items():
            v, nrm, off = P_plain[0:3, c], P_plain[3:6, c], P_plain[6, c]
            fid = shapes[i].frame_id
            p = world_point(fid, v)
            rows.append((ca.dot(nrm, p) - off) * self.unit)
            jac.append(point_jacobian(fid, self.unit * nrm.T, p))
        for (a, b), c in self.pairs.items():
            va, vb, nrm = P_self[0:3, c], P_self[3:6, c], P_self[6:9, c]
            fa, fb = shapes[a].frame_id, shapes[b].frame_id
            pa, pb = world_point(fa, va), world_point(fb, vb)
            rows.append(ca.dot(nrm, pa - pb) * self.unit)
            jac.append(point_jacobian(fa, self.unit * nrm.T, pa) - point_jacobian(fb, self.unit * nrm.T, pb))
        if self.faces:
            if face_vector is None or direction_jacobian is None:
                raise ValueError("face rows need face_vector and direction_jacobian")
            for fid, origin, u, N, d in self._face_terms(P_plain, world_point, face_vector):
                rows.append((ca.dot(N, u - origin) - d) * self.unit)
                jac.append(
                    direction_jacobian(fid, self.unit * (u - origin).T, N)
                    - point_jacobian(fid, self.unit * N.T, origin)
                )
        return rows, jac

    def fill(
        self,
        frames: Sequence[np.ndarray],
        activation: float,
        bound: Callable[[Witness], float],
        self_normals_local: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Parameter values and lower bounds [m] from the world's witnesses (the world must be at
        ``frames``, the world poses ``(4, 4)`` of all model frames).

        Args:
            frames: world poses of every model frame at the current configuration.
            activation: pairs farther apart than this [m] get no witness (bound ``-inf``).
            bound: lower bound [m] of a witness's row.
            self_normals_local: the self pairs' normals in the frame of the second shape's link
                (``R_b^T n``, for :meth:`rows` with ``world_vector``) instead of the world's.

        Returns:
            ``(plain (7, n_plain), self (9, n_self), lower bounds (n_rows,))``.
        """
        n_plain = len(self.plain)
        plain = np.zeros((7, max(n_plain + self.n_face, 1)))
        selfv = np.zeros((9, max(len(self.pairs), 1)))
        lb = np.full(self.n_rows, -np.inf)
        margins = getattr(bound, "margins", None)  # margin_bound's (object, table, self): no call per witness
        # one pass over the witnesses sorts them into columns; the arithmetic is then one numpy pass
        # over all of them (the same operations, in the same order, as one 3-vector at a time)
        plain_slot, pair_slot, frame_of = self.plain, self.pairs, self._frame_of
        p_col, p_frame, p_point = [], [], []  # plain slots: column, hand frame, world hand point
        o_col, o_normal, o_point = [], [], []  # object slots: column, normal, world object point
        t_col = []  # table slots
        s_col, s_frame_a, s_frame_b, s_a, s_b, s_normal = [], [], [], [], [], []  # self pairs
        rows, bounds = [], []
        for w in self.world.witnesses(activation=activation):
            other = w.other
            if other.startswith("shape:"):
                b = int(other[6:])
                c = pair_slot[(w.shape, b)]
                s_col.append(c)
                s_frame_a.append(frame_of[w.shape])
                s_frame_b.append(frame_of[b])
                s_a.append(w.p_hand)
                s_b.append(w.p_other)
                s_normal.append(w.normal)
                rows.append(n_plain + c)
                bounds.append(bound(w) if margins is None else margins[2])
                continue
            c = plain_slot.get((w.shape, other))
            if c is None:
                continue
            p_col.append(c)
            p_frame.append(frame_of[w.shape])
            p_point.append(w.p_hand)
            if other == TABLE:
                t_col.append(c)  # normal +z, offset 0
            else:
                o_col.append(c)
                o_normal.append(w.normal)
                o_point.append(w.p_other)
            rows.append(c)
            bounds.append(bound(w) if margins is None else margins[0 if other != TABLE else 1])
        if self.faces:
            self._fill_faces(frames, activation, bound, plain, lb)
        if not rows:
            return plain, selfv, lb
        # link-local points v = R^T (p - t) of the frames' world poses (R, t), every point at once:
        # v_i = (R_0i d_0 + R_1i d_1) + R_2i d_2 with d = p - t, the sum a 3x3 matrix-vector product forms
        n_p, n_s = len(p_point), len(s_a)
        T = np.array([frames[f] for f in p_frame + s_frame_a + s_frame_b])
        d = np.array(p_point + s_a + s_b) - T[:, :3, 3]
        R = T[:, :3, :3]
        v = (R[:, 0] * d[:, 0:1] + R[:, 1] * d[:, 1:2]) + R[:, 2] * d[:, 2:3]
        if n_p:
            plain[0:3, p_col] = v[:n_p].T
        if t_col:
            plain[5, t_col] = 1.0
        if o_col:
            nrm, w_other = np.array(o_normal), np.array(o_point)
            plain[3:6, o_col] = nrm.T
            plain[6, o_col] = (nrm[:, 0] * w_other[:, 0] + nrm[:, 1] * w_other[:, 1]) + nrm[:, 2] * w_other[:, 2]
        if n_s:
            selfv[0:3, s_col] = v[n_p : n_p + n_s].T
            selfv[3:6, s_col] = v[n_p + n_s :].T
            nrm = np.array(s_normal)
            if self_normals_local:  # R_b^T n, as the points above
                Rb = R[n_p + n_s :]
                nrm = (Rb[:, 0] * nrm[:, 0:1] + Rb[:, 1] * nrm[:, 1:2]) + Rb[:, 2] * nrm[:, 2:3]
            selfv[6:9, s_col] = nrm.T
        lb[rows] = bounds
        return plain, selfv, lb


    def _fill_faces(
        self, frames: Sequence[np.ndarray], activation: float, bound: Callable[[Witness], float], plain: np.ndarray,
        lb: np.ndarray,
    ) -> None:
        """The face rows' columns and lower bounds (module docstring): the ``K`` vertices of the piece with the
        smallest face gap, those within ``activation``, each with its farthest-outside face and the bound of the
        object's witnesses.
        """
        n_plain, n_self = len(self.plain), len(self.pairs)
        margins = getattr(bound, "margins", None)
        shapes = self.hand.shapes
        for i, j, cols in self.faces:
            sh = shapes[i]
            F = frames[sh.frame_id]
            S = F @ sh.link_T_shape
            half = 0.5 * np.asarray(sh.size, dtype=float)
            V = self.world._piece_vertices[j]
            loc = (V - S[:3, 3]) @ S[:3, :3]  # (n, 3) in the box frame
            gaps6 = np.concatenate([loc - half, -loc - half], axis=1)  # outside each of the 6 face planes
            face = np.argmax(gaps6, axis=1)
            gap = gaps6[np.arange(len(V)), face]
            order = np.argsort(gap, kind="stable")[: len(cols)]
            Rls, tls = sh.link_T_shape[:3, :3], sh.link_T_shape[:3, 3]
            for c, n in zip(cols, order, strict=False):
                if gap[n] > activation:
                    break
                axis, sign = int(face[n]) % 3, (1.0 if face[n] < 3 else -1.0)
                m = sign * Rls[:, axis]  # the face's outward normal in the link frame
                col = n_plain + c
                plain[0:3, col] = V[n]
                plain[3:6, col] = m
                plain[6, col] = float(m @ tls) + half[axis]
                other = f"object:{j}"
                if margins is not None:
                    lb[n_plain + n_self + c] = margins[0]
                else:
                    normal = -(F[:3, :3] @ m)
                    lb[n_plain + n_self + c] = bound(Witness(i, other, float(gap[n]), V[n], V[n], normal))


def margin_bound(object_margin: float, table_margin: float, self_margin: float) -> Callable[[Witness], float]:
    """The plain rule: a fixed margin [m] per kind of body."""

    def bound(w: Witness) -> float:
        if w.other == TABLE:
            return table_margin
        return self_margin if w.other.startswith("shape:") else object_margin

    bound.margins = (object_margin, table_margin, self_margin)  # WitnessRows.fill reads them directly
    return bound


__all__ = ["MM", "WitnessRows", "margin_bound"]
