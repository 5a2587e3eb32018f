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
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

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
    """

    def __init__(self, hand: Hand, world: CollisionWorld, shapes: Sequence[int], unit: float = 1.0) -> None:
        self.hand = hand
        self.unit = float(unit)
        self.world = world
        self.plain: dict[tuple[int, str], int] = {}
        for i in shapes:
            for j in range(world.n_pieces):
                self.plain[(i, f"object:{j}")] = len(self.plain)
            if world.table:
                self.plain[(i, TABLE)] = len(self.plain)
        self.pairs = {pair: k for k, pair in enumerate(world.self_pairs)}
        self.n_rows = len(self.plain) + len(self.pairs)

    def parameters(self, add: Callable[[str, int, int], ca.SX], tag: str = "") -> tuple[ca.SX, ca.SX]:
        """Declare the parameter blocks through ``add(name, rows, cols)``: ``(7, n_plain)`` link
        point, normal and ``n^T w`` per object/table slot and ``(9, n_self)`` two link points and a
        normal per self pair.
        """
        return add(f"slots{tag}", 7, max(len(self.plain), 1)), add(f"self{tag}", 9, max(len(self.pairs), 1))

    def rows(self, P_plain: ca.SX, P_self: ca.SX, world_point: Callable[[int, ca.SX], ca.SX]) -> list[ca.SX]:
        """The rows (``unit`` per metre), given ``world_point(frame_id, v_local)`` of the NLP's configuration."""
        shapes = self.hand.shapes
        out = []
        for (i, _), c in self.plain.items():
            v, nrm, off = P_plain[0:3, c], P_plain[3:6, c], P_plain[6, c]
            out.append((ca.dot(nrm, world_point(shapes[i].frame_id, v)) - off) * self.unit)
        for (a, b), c in self.pairs.items():
            va, vb, nrm = P_self[0:3, c], P_self[3:6, c], P_self[6:9, c]
            gap = world_point(shapes[a].frame_id, va) - world_point(shapes[b].frame_id, vb)
            out.append(ca.dot(nrm, gap) * self.unit)
        return out

    def fill(
        self,
        frames: Sequence[np.ndarray],
        activation: float,
        bound: Callable[[Witness], float],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Parameter values and lower bounds [m] from the world's witnesses (the world must be at
        ``frames``, the world poses ``(4, 4)`` of all model frames).

        Args:
            frames: world poses of every model frame at the current configuration.
            activation: pairs farther apart than this [m] get no witness (bound ``-inf``).
            bound: lower bound [m] of a witness's row.

        Returns:
            ``(plain (7, n_plain), self (9, n_self), lower bounds (n_rows,))``.
        """
        shapes = self.hand.shapes
        plain = np.zeros((7, max(len(self.plain), 1)))
        selfv = np.zeros((9, max(len(self.pairs), 1)))
        lb = np.full(self.n_rows, -np.inf)

        views: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def local(shape: int, p: np.ndarray) -> np.ndarray:
            v = views.get(shape)
            if v is None:  # the transposed rotation and the position of the shape's frame, once per fill
                T = frames[shapes[shape].frame_id]
                v = views[shape] = (T[:3, :3].T, T[:3, 3])
            return v[0] @ (p - v[1])

        for w in self.world.witnesses(activation=activation):
            if w.other.startswith("shape:"):
                b = int(w.other[6:])
                c = self.pairs[(w.shape, b)]
                selfv[0:3, c] = local(w.shape, w.p_hand)
                selfv[3:6, c] = local(b, w.p_other)
                selfv[6:9, c] = w.normal
                lb[len(self.plain) + c] = bound(w)
                continue
            c = self.plain.get((w.shape, w.other))
            if c is None:
                continue
            plain[0:3, c] = local(w.shape, w.p_hand)
            if w.other == TABLE:
                plain[5, c] = 1.0  # normal +z, offset 0
            else:
                plain[3:6, c] = w.normal
                plain[6, c] = w.normal @ w.p_other
            lb[c] = bound(w)
        return plain, selfv, lb


def margin_bound(object_margin: float, table_margin: float, self_margin: float) -> Callable[[Witness], float]:
    """The plain rule: a fixed margin [m] per kind of body."""

    def bound(w: Witness) -> float:
        if w.other == TABLE:
            return table_margin
        return self_margin if w.other.startswith("shape:") else object_margin

    return bound


__all__ = ["MM", "WitnessRows", "margin_bound"]
