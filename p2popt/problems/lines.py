r"""Straight-line finger motion without an NLP (NumPy): the tracked points of a grasp and the damped
pseudo-inverse motion along their lines.

Every tracked finger point (the centroid of a finger's pads that touch the object) moves on a line
through its grasp position ``a_j`` with unit retreat direction ``u_j``: along ``-d`` / ``+d`` for the
thumb / index of a pinch (``d = unit(c_index - c_thumb)``), along the outward surface normal for a
power grasp. :func:`parallel_motion` integrates ``dq_j = J_j^+ (delta_s u_j + e_j)`` (damped
pseudo-inverse, ``J^+ = J^T (J J^T + lambda^2 I)^-1``, with the drift ``e_j`` back to the line), the
paper's ``dq = -+a J^+ d``. The approach NLP (:mod:`p2popt.problems.approach`) starts from it, and
the simulator (:mod:`p2popt.sim.motion`) replays it.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from p2popt.errors import BadInputError, HandError
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.problems.approach_settings import ApproachSettings, TrackedPoint
from p2popt.results import Grasp

__all__ = [
    "SQUEEZE_FLOOR",
    "PointKinematics",
    "TrackedPoint",
    "damped_pinv",
    "normal_tracks",
    "parallel_motion",
    "pinch_tracks",
    "squeeze_target",
    "tip_pose",
]

try:  # NumPy's inverse kernel (LAPACK gesv with B = I): np.linalg.inv and solve(A, I) call it
    from numpy.linalg import _umath_linalg

    def _inverse(a: np.ndarray) -> np.ndarray:
        """``a^-1`` for a float ``(m, m)`` matrix that is not singular (no checks)."""
        return _umath_linalg.inv(a, signature="d->d")
except ImportError:  # a NumPy without that module: the public function (the same kernel)
    _inverse = np.linalg.inv

#: Shortest squeeze, as a fraction of ``squeeze``: keeps the squeeze strictly monotone when the grasp
#: is already deep.
SQUEEZE_FLOOR = 0.125


class PointKinematics:
    """Numeric world positions and joint Jacobians of finger points, wrist fixed.

    Uses :class:`~p2popt.kinematics.CasadiKinematics` (``LOCAL_WORLD_ALIGNED`` frame Jacobians, equal
    to Pinocchio's ``computeFrameJacobian``); the Jacobian of a point ``p = p_f + R_f v`` of frame
    ``f`` is ``J_p = J_lin - [p - p_f]x J_ang``, shape ``(3, nv)``. One CasADi function per set of
    tip frames asked (with or without the Jacobians), built on first use and evaluated through its
    zero-copy buffer: one flat output read as arrays instead of a ``DM`` conversion per frame and
    matrix (~0.35 of a ~0.5 ms call for the five XHand tips).

    Args:
        hand: the hand (all finger joints one-degree-of-freedom).
    """

    def __init__(self, hand: Hand) -> None:
        if hand.model.nv - 6 != hand.nq_fingers:
            raise HandError(
                f"hand {hand.name}: the approach trajectory needs one velocity per finger joint "
                f"(nv - 6 = {hand.model.nv - 6}, nq_fingers = {hand.nq_fingers})"
            )
        self.hand = hand
        self._kin = CasadiKinematics(hand.model)
        self._evaluators: dict[tuple[tuple[int, ...], bool], _FlatEvaluator] = {}

    def prepare(self, fingers: Sequence[str]) -> None:
        """Build now the evaluators of ``fingers``' tip frames (positions, and with Jacobians) that the
        first query would build (~0.04 s for two fingers): in a process whose forked workers then query
        them, they are built once instead of once per worker. The values are the same either way.
        """
        for jacobians in (True, False):
            self._evaluator(fingers, jacobians)

    def _evaluator(self, fingers: Sequence[str], jacobians: bool) -> tuple[_FlatEvaluator, list[int]]:
        """The evaluator of the distinct tip frames of ``fingers`` and each finger's slot in it."""
        tips = [self.hand.fingers[name].tip_frame_id for name in fingers]
        fids = tuple(sorted(set(tips)))
        key = (fids, jacobians)
        ev = self._evaluators.get(key)
        if ev is None:
            ev = self._evaluators[key] = _FlatEvaluator(self._kin, fids, jacobians)
        return ev, [fids.index(t) for t in tips]

    def points(
        self, world_T_wrist: np.ndarray, q: np.ndarray, fingers: Sequence[str], local: Sequence[np.ndarray]
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        """World points ``(n, 3)`` and their Jacobians ``(3, nq_fingers)`` w.r.t. the finger joints.

        Args:
            world_T_wrist: ``(4, 4)`` wrist pose (fixed).
            q: ``(nq_fingers,)`` finger joints [rad].
            fingers: finger of each point.
            local: ``(3,)`` point in that finger's tip frame [m], one per finger.
        """
        ev, slots = self._evaluator(fingers, True)
        ev(self.hand.q_model(world_T_wrist, q))
        pts, jacs = [], []
        for k, v in zip(slots, local, strict=True):
            R, pf = ev.placement(k)
            J = ev.jacobian(k)
            p = pf + R @ np.asarray(v, dtype=float)
            r = p - pf
            skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
            pts.append(p)
            jacs.append((J[:3] - skew @ J[3:])[:, 6:])
        return np.array(pts), jacs

    def positions(
        self, world_T_wrist: np.ndarray, q: np.ndarray, fingers: Sequence[str], local: Sequence[np.ndarray]
    ) -> np.ndarray:
        """World points ``(n, 3)`` [m] of :meth:`points` (the same values), without the Jacobians."""
        ev, slots = self._evaluator(fingers, False)
        ev(self.hand.q_model(world_T_wrist, q))
        pts = []
        for k, v in zip(slots, local, strict=True):
            R, pf = ev.placement(k)
            pts.append(pf + R @ np.asarray(v, dtype=float))
        return np.array(pts)


class _FlatEvaluator:
    """``q (nq,) ->`` the placements ``(R (3, 3), p (3,))`` of frames ``fids`` (and, with
    ``jacobians``, their ``(6, nv)`` frame Jacobians) as one dense CasADi output evaluated through
    ``Function.buffer``; :meth:`placement` and :meth:`jacobian` return C-ordered copies of the last
    evaluation (the same values as the per-frame functions of
    :class:`~p2popt.kinematics.CasadiKinematics`: the same expression graph).
    """

    def __init__(self, kin: CasadiKinematics, fids: tuple[int, ...], jacobians: bool) -> None:
        q = ca.SX.sym("q", kin.nq)
        outs = []
        for R, p in kin.frame_placements(list(fids), q):
            outs += [ca.vec(ca.densify(R)), ca.densify(p)]
        if jacobians:
            outs += [ca.vec(ca.densify(kin.frame_jacobian(fid, q))) for fid in fids]
        f = ca.Function("tip_points", [q], [ca.densify(ca.vertcat(*outs))])
        self.n, self.nv = len(fids), kin.nv
        self._in, self._out = np.zeros(kin.nq), np.zeros(f.sparsity_out(0).nnz())
        self._buffer, self._trigger = f.buffer()
        self._buffer.set_arg(0, memoryview(self._in))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, q: np.ndarray) -> None:
        self._in[:] = q
        self._trigger()

    def placement(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        o = 12 * k
        return self._out[o : o + 9].reshape(3, 3, order="F").copy(), self._out[o + 9 : o + 12].copy()

    def jacobian(self, k: int) -> np.ndarray:
        size = 6 * self.nv
        o = 12 * self.n + size * k
        return self._out[o : o + size].reshape(6, self.nv, order="F").copy()


def damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Damped pseudo-inverse ``J^T (J J^T + lambda^2 I)^-1`` ``(n, m)`` of ``J`` ``(m, n)``.

    The inverse is LAPACK's ``gesv`` with the identity as right-hand side (NumPy's ``inv`` kernel, which
    is ``solve(A, I)``'s, bit for bit), called without ``np.linalg``'s per-call argument checks (~60 us,
    most of a 3 x 3 inverse): ``J J^T + lambda^2 I`` is symmetric positive definite for ``lambda > 0``,
    so never singular.
    """
    m = J.shape[0]
    return J.T @ _inverse(J @ J.T + damping**2 * np.eye(m))


def parallel_motion(
    kin: PointKinematics,
    world_T_wrist: np.ndarray,
    q_grasp: np.ndarray,
    tracked: Sequence[TrackedPoint],
    targets: np.ndarray,
    step: float = 0.25e-3,
    damping: float = 1e-3,
    polish: int = 3,
) -> np.ndarray:
    """Integrate the damped pseudo-inverse line motion from the grasp through along-line targets.

    For each tracked point ``j`` (on finger ``f_j``) and each step ``delta_s`` along the schedule,
    ``dq_f = J_j^+ (delta_s u_j + (a_j + s u_j - p_j(q)))``: the feed-forward ``delta_s J^+ u``
    (``-a J_thumb^+ d`` for the thumb of a pinch) plus the drift back to the line. Joints are
    clipped to their limits; the wrist and the untracked fingers do not move.

    Args:
        kin: point kinematics of the hand.
        world_T_wrist: ``(4, 4)`` fixed wrist pose.
        q_grasp: ``(nq_fingers,)`` grasp joints [rad].
        tracked: the tracked points (one finger each).
        targets: ``(K, n_tracked)`` along-line coordinates [m] visited in order from the grasp
            (``s = 0``).
        step: largest along-line increment per integration step [m].
        damping: ``lambda`` [m].
        polish: extra correction iterations at every target.

    Returns:
        ``(K, nq_fingers)`` configurations at the targets.
    """
    hand = kin.hand
    q = np.asarray(q_grasp, dtype=float).copy()
    lower, upper = hand.lower, hand.upper
    fingers = [tp.finger for tp in tracked]
    local = [tp.point_tip for tp in tracked]
    idx = [hand.fingers[f].q_indices for f in fingers]
    s_now = np.zeros(len(tracked))
    out = []
    for target in np.atleast_2d(targets):
        n_sub = max(1, int(np.ceil(np.max(np.abs(target - s_now)) / step)))
        path = [s_now + (target - s_now) * (m / n_sub) for m in range(1, n_sub + 1)]
        path += [target] * polish
        for s in path:
            pts, jacs = kin.points(world_T_wrist, q, fingers, local)
            for j, tp in enumerate(tracked):
                err = tp.anchor + s[j] * tp.direction - pts[j]
                q[idx[j]] = _clamped_step(q[idx[j]], jacs[j][:, idx[j]], err, damping, lower[idx[j]], upper[idx[j]])
        s_now = np.asarray(target, dtype=float)
        out.append(q.copy())
    return np.array(out)


def _clamped_step(
    q: np.ndarray, J: np.ndarray, err: np.ndarray, damping: float, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """One damped least-squares step ``q + J^+ err`` that drops joints driven past a limit.

    A joint whose step would leave ``[lower, upper]`` is put on that limit and its column removed;
    the remaining joints re-solve for the rest of ``err`` (joint clamping).
    """
    # the loop's first pass, every joint free (the same arithmetic: its correction term is err - 0), and
    # the usual case: no joint driven past a limit
    trial = q + damped_pinv(J, damping) @ err
    over = (trial < lower) | (trial > upper)
    if not over.any():
        return trial
    out = q.copy()
    out[over] = np.clip(trial[over], lower[over], upper[over])
    free = ~over
    for _ in range(len(q) - 1):  # the other passes
        rest = err - J[:, ~free] @ (out[~free] - q[~free])
        trial = q.copy()
        trial[~free] = out[~free]
        if free.any():
            trial[free] = q[free] + damped_pinv(J[:, free], damping) @ rest
        over = free & ((trial < lower) | (trial > upper))
        if not over.any():
            return trial
        out[over] = np.clip(trial[over], lower[over], upper[over])
        free &= ~over
    return np.clip(out, lower, upper)


def _pads_centroid(hand: Hand, grasp: Grasp, finger: str) -> tuple[np.ndarray, list]:
    contacts = [c for c in grasp.contacts if c.finger == finger]
    if not contacts:
        raise BadInputError(f"grasp of start {grasp.start} has no {finger} contact to track")
    f = hand.fingers[finger]
    return f.pads[[c.pad for c in contacts]].mean(axis=0), contacts


def pinch_tracks(hand: Hand, grasp: Grasp, settings: ApproachSettings) -> tuple[TrackedPoint, ...]:
    """Thumb and index lines of a precision grasp: ``d = unit(c_index - c_thumb)``.

    The thumb retreats along ``-d``, the index along ``+d``, each by ``opening / 2``; each squeezes to
    ``squeeze / 2`` past the surface (measured from its contacts' mean signed distance).
    """
    T = grasp.world_T_wrist
    q = np.asarray(grasp.q)
    out = []
    cents = {}
    for name in ("thumb", "index"):
        v, contacts = _pads_centroid(hand, grasp, name)
        R, p = tip_pose(hand, T, q, name)
        cents[name] = (v, R @ v + p, float(np.mean([c.distance for c in contacts])))
    d = cents["index"][1] - cents["thumb"][1]
    if np.linalg.norm(d) < 1e-6:
        raise BadInputError(f"grasp of start {grasp.start}: thumb and index contacts coincide")
    d /= np.linalg.norm(d)
    for name, u in (("thumb", -d), ("index", d)):
        v, a, phi = cents[name]
        out.append(TrackedPoint(name, v, a, u, 0.5 * settings.opening, squeeze_target(phi, settings)))
    return tuple(out)


def normal_tracks(hand: Hand, grasp: Grasp, settings: ApproachSettings) -> tuple[TrackedPoint, ...]:
    """Lines of a power grasp: every finger's contact centroid along its outward surface normal."""
    T = grasp.world_T_wrist
    q = np.asarray(grasp.q)
    out = []
    for name in hand.fingers:
        if not any(c.finger == name for c in grasp.contacts):
            continue
        v, contacts = _pads_centroid(hand, grasp, name)
        R, p = tip_pose(hand, T, q, name)
        u = -np.mean([c.normal for c in contacts], axis=0)  # contact normals are inward
        u /= np.linalg.norm(u)
        phi = float(np.mean([c.distance for c in contacts]))
        out.append(TrackedPoint(name, v, R @ v + p, u, 0.5 * settings.opening, squeeze_target(phi, settings)))
    return tuple(out)


def squeeze_target(phi: float, s: ApproachSettings) -> float:
    """Along-line end of the squeeze: ``squeeze / 2`` past the surface, at least ``SQUEEZE_FLOOR *
    squeeze`` in (re-aimed with FCL by :meth:`ApproachProblem.squeeze_targets`).
    """
    return -max(0.5 * s.squeeze + phi, SQUEEZE_FLOOR * s.squeeze)


def tip_pose(hand: Hand, world_T_wrist: np.ndarray, q: np.ndarray, finger: str) -> tuple[np.ndarray, np.ndarray]:
    """World rotation ``(3, 3)`` and position ``(3,)`` of a finger's tip frame."""
    T = hand.frame_poses(world_T_wrist, q)[hand.fingers[finger].tip_frame_id]
    return T[:3, :3], T[:3, 3]
