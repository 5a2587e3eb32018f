"""First derivatives of a hand NLP by the chain rule through its frames' motion (small expressions).

The grasp NLPs place the hand by ``x = [t (3), w (3), q (n_q), ...]``: the wrist at ``t`` [m] with
rotation ``R = R0 cay(w)`` and the finger joints ``q`` [rad, m]; a point ``v`` fixed on frame ``f``
is at ``P = R (R_f(q) v + p_f(q)) + t`` in the world. Every such point moves with ``x`` as

    ``dP / dx_i = L_f,i + W_f,i x (P - t)``,

where the ``(3, n_x)`` columns ``L_f`` and ``W_f`` belong to the frame, not the point: ``t`` gives
``L = I, W = 0``; ``w`` gives ``L = 0`` and ``W = R0 nu`` with ``nu = 2 (I + [w]x) / (1 + |w|^2)`` the
Cayley map's angular-velocity matrix; a revolute joint with world axis ``a`` and origin ``o`` gives
``W = a``, ``L = (o - t) x a``; a prismatic one ``L = a``, ``W = 0``. A direction ``n`` fixed on the
frame (a pad normal) moves as ``dn / dx_i = W_f,i x n``.

So the Jacobian row of any ``h(P)`` with gradient ``a = dh/dP`` is ``a^T L_f + ((P - t) x a)^T W_f``:
one cross product per point and a few multiplications per column, where CasADi's automatic
differentiation over ``x`` repeats the whole chain ``R R_f v`` per column and per point (the power
grasp's 87 witness rows: ~28 operations per Jacobian entry against ~10 here). The values are the
same expressions; the derivatives are exact, equal to automatic differentiation's to round-off
(``tests/test_motion.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from p2popt.kinematics import CasadiKinematics

__all__ = ["FrameMotion"]


class FrameMotion:
    """The motion columns ``L_f``, ``W_f`` of a hand's frames (module docstring), built once.

    Args:
        kin: the hand's kinematics.
        q_model: the model configuration (``(nq, 1)`` SX) whose entries ``q_offset + k`` are ``x[6 + k]``
            (the rest constant: the fixed root).
        n_q: number of joint variables in ``x`` (from ``x[6]`` on).
        frames: the model frames the NLP places points on.
        t: the wrist position ``x[0:3]``; ``w``: the rotation variables ``x[3:6]``.
        R0: the rotation ``(3, 3)`` that ``cay(w)`` is applied after (``R = R0 cay(w)``).
        R: the wrist rotation ``R0 cay(w)`` the NLP uses.
        n_x: size of ``x``.
        q_offset: index of the first joint variable in ``q_model``.

    Raises:
        HandError: a frame is moved by a joint that is not revolute or prismatic (see
            :meth:`~p2popt.kinematics.CasadiKinematics.point_motion`).
    """

    def __init__(
        self,
        kin: CasadiKinematics,
        q_model: ca.SX,
        n_q: int,
        frames: Sequence[int],
        t: ca.SX,
        w: ca.SX,
        R0: ca.SX,
        R: ca.SX,
        n_x: int,
        q_offset: int = 7,
    ) -> None:
        self.t = t
        nu = 2.0 * (ca.SX.eye(3) + ca.skew(w)) / (1.0 + ca.dot(w, w))
        W_w = ca.mtimes(R0, nu)
        wanted = range(q_offset, q_offset + n_q)
        world: dict[int, tuple[ca.SX, ca.SX | None]] = {}  # per lin column's node: (R lin, R ang)
        self.L: dict[int, ca.SX] = {}
        self.W: dict[int, ca.SX] = {}
        for fid in frames:
            L, W = ca.SX(3, n_x), ca.SX(3, n_x)
            L[:, 0:3] = ca.SX.eye(3)
            W[:, 3:6] = W_w
            for iq, lin, ang in kin.point_motion(fid, q_model, wanted):
                key = (iq, id(lin))
                if key not in world:
                    world[key] = (ca.mtimes(R, lin), None if ang is None else ca.mtimes(R, ang))
                wl, wa = world[key]
                col = 6 + iq - q_offset
                L[:, col] = L[:, col] + wl
                if wa is not None:
                    W[:, col] = W[:, col] + wa
            self.L[fid], self.W[fid] = L, W

    def point(self, fid: int, A: ca.SX, P: ca.SX) -> ca.SX:
        """``(m, n_x)``: ``A dP/dx`` for the point ``P`` ``(3, 1)`` fixed on frame ``fid`` and ``A = dh/dP``
        ``(m, 3)``: ``A L_f + (-A [P - t]x) W_f``.
        """
        return ca.mtimes(A, self.L[fid]) - ca.mtimes(ca.mtimes(A, ca.skew(P - self.t)), self.W[fid])

    def direction(self, fid: int, A: ca.SX, n: ca.SX) -> ca.SX:
        """``(m, n_x)``: ``A dn/dx`` for the direction ``n`` ``(3, 1)`` fixed on frame ``fid``: ``-A [n]x W_f``."""
        return -ca.mtimes(ca.mtimes(A, ca.skew(n)), self.W[fid])
