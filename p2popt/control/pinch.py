"""Pinch configuration and the parallel pinch path.

A :class:`PinchConfig` fixes the precision-grasp posture, the thumb and index pinch points (in their
tip-link frames) and the pinch direction ``d`` (unit, thumb -> index, **wrist frame**). It comes from a
``solve precise`` result (:func:`pinch_config_from_result`) or from the hand's default ``pinch``
posture (:func:`default_pinch_config`).

The :class:`PinchPath` is computed once from it: for openings ``s`` on a 1 mm grid the thumb and index
pinch points sit symmetrically on the line through their midpoint ``c`` at the posture,

    p_thumb*(s) = c - (s / 2) d,        p_index*(s) = c + (s / 2) d,

so that the tip distance is exactly ``s`` and both tips move along ``±d`` as ``s`` changes; the joint
configurations reaching them (thumb and index joints only) are stored, and the contiguous range of
openings reached within ``tolerance`` is the usable range ``[s_min, s_max]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from p2popt.control.fingers import FingerKinematics
from p2popt.errors import BadInputError
from p2popt.hands import Hand
from p2popt.results import SolveResult

__all__ = [
    "PinchConfig",
    "PinchPath",
    "compute_pinch_path",
    "default_pinch_config",
    "feasible_direction",
    "pinch_config_from_result",
]

#: Below this pad separation [m] the pinch direction is taken from the pad normals, not the points.
_TOUCHING = 3e-3


@dataclass(frozen=True, eq=False)
class PinchConfig:
    """What the pinch controller opens and closes.

    Attributes:
        q: ``(nq_fingers,)`` precision-grasp posture [rad] (thumb and index joints are used).
        thumb_point: ``(3,)`` thumb pinch point in the thumb tip-link frame [m].
        index_point: ``(3,)`` index pinch point in the index tip-link frame [m].
        direction: ``(3,)`` unit pinch direction ``d``, thumb -> index, in the wrist frame.
        opening: thumb-index pinch point distance at ``q`` [m].
        source: ``posture:pinch`` or ``result:<file>#start<k>``.
    """

    q: np.ndarray
    thumb_point: np.ndarray
    index_point: np.ndarray
    direction: np.ndarray
    opening: float
    source: str


def _pinch_points(hand: Hand, q: np.ndarray, thumb_point: np.ndarray, index_point: np.ndarray):
    poses = hand.frame_poses(np.eye(4), q)
    Tt = poses[hand.thumb.tip_frame_id]
    Ti = poses[hand.index.tip_frame_id]
    return Tt[:3, :3] @ thumb_point + Tt[:3, 3], Ti[:3, :3] @ index_point + Ti[:3, 3], Tt, Ti


def default_pinch_config(hand: Hand) -> PinchConfig:
    """Pinch configuration from the hand's ``pinch`` posture and primary pads (row 0).

    ``d`` is the unit vector from the thumb pad point to the index pad point; when the pads (nearly)
    touch (closer than 3 mm) it is the bisector of the two outward pad normals, ``unit(n_t - n_i)``.
    """
    q = hand.posture("pinch")
    tp = hand.thumb.pads[0].copy()
    ip = hand.index.pads[0].copy()
    pt, pi, Tt, Ti = _pinch_points(hand, q, tp, ip)
    gap = pi - pt
    s0 = float(np.linalg.norm(gap))
    if s0 >= _TOUCHING:
        d = gap / s0
    else:
        d = Tt[:3, :3] @ hand.thumb.pad_normals[0] - Ti[:3, :3] @ hand.index.pad_normals[0]
        d = d / np.linalg.norm(d)
    return PinchConfig(q=q, thumb_point=tp, index_point=ip, direction=d, opening=s0, source="posture:pinch")


def pinch_config_from_result(hand: Hand, result: SolveResult | str, start: int | None = None) -> PinchConfig:
    """Pinch configuration from a ``solve precise`` result.

    The posture is the grasp's ``q``; the pinch points are the centroids of the used pad candidates of
    thumb and index (tip-link frames); ``d = unit(index contacts centroid - thumb contacts centroid)``,
    rotated from the world into the wrist frame with the grasp's wrist pose (results store
    quaternions **wxyz**).

    Args:
        hand: the hand the result was computed for.
        result: a :class:`SolveResult` or the path of its JSON file.
        start: the grasp's ``start`` index; default the best valid grasp.

    Raises:
        BadInputError: not a precise result, another hand, no valid grasp, unknown start, or missing
            thumb/index contacts (the message says what to pass instead).
    """
    src = ""
    if not isinstance(result, SolveResult):
        src = str(result)
        result = SolveResult.load(result)
    if result.problem != "precise":
        raise BadInputError(f"pinch result must come from 'solve precise', this one is '{result.problem}'")
    if tuple(result.joint_names) != tuple(hand.joint_names):
        raise BadInputError(
            f"pinch result was computed for hand '{result.hand}' (joints {', '.join(result.joint_names)}), "
            f"not for '{hand.name}'; pass the matching --hand or drop the result to use the default pinch"
        )
    if start is None:
        grasp = result.best
        if grasp is None:
            raise BadInputError(
                "pinch result has no valid grasp; solve again or drop it to use the hand's default pinch posture"
            )
    else:
        found = [g for g in result.grasps if g.start == start]
        if not found:
            raise BadInputError(
                f"pinch result has no start {start}; starts are {', '.join(str(g.start) for g in result.grasps)}"
            )
        grasp = found[0]
    cents = {}
    points = {}
    for finger in ("thumb", "index"):
        cs = [c for c in grasp.contacts if c.finger == finger]
        if not cs:
            raise BadInputError(f"grasp {grasp.start} of the pinch result has no {finger} contact")
        pads = hand.fingers[finger].pads
        if any(not 0 <= c.pad < len(pads) for c in cs):
            raise BadInputError(f"grasp {grasp.start}: a {finger} contact names a pad this hand does not have")
        cents[finger] = np.mean([c.point for c in cs], axis=0)
        points[finger] = np.mean([pads[c.pad] for c in cs], axis=0)
    gap_world = cents["index"] - cents["thumb"]
    s0 = float(np.linalg.norm(gap_world))
    if s0 < 1e-6:
        raise BadInputError(f"grasp {grasp.start}: thumb and index contacts coincide, no pinch direction")
    d = grasp.world_T_wrist[:3, :3].T @ (gap_world / s0)
    q = hand.clip(np.asarray(grasp.q, dtype=float))
    return PinchConfig(
        q=q,
        thumb_point=points["thumb"],
        index_point=points["index"],
        direction=d / np.linalg.norm(d),
        opening=s0,
        source=f"result:{src or result.object.get('name', '?')}#start{grasp.start}",
    )


@dataclass(frozen=True, eq=False)
class PinchPath:
    """The parallel pinch path, thumb and index joints only.

    Attributes:
        indices: ``(n_p,)`` indices into ``q_fingers`` of the thumb and index joints (sorted).
        center: ``(3,)`` midpoint ``c`` of the pinch points at the posture, wrist frame [m].
        direction: ``(3,)`` unit ``d`` (thumb -> index), wrist frame, as used.
        direction_change: angle between the configured ``d`` and the one used [rad] (see
            :func:`feasible_direction`).
        s: ``(K,)`` openings of the grid [m], spacing ``ds``, ``s[0] = s_min``.
        q: ``(K, n_p)`` joint values at the nodes [rad].
        p_thumb: ``(K, 3)`` thumb pinch point at the nodes, wrist frame [m].
        p_index: ``(K, 3)`` index pinch point at the nodes, wrist frame [m].
        gap_error: ``(K,)`` ``|p_index - p_thumb - s d|`` at the nodes [m].
        lateral: ``(K,)`` distance of the nodes' midpoint from the line ``c + t d`` [m]; zero when both
            pads move exactly along ``±d``.
        s_min: smallest reachable opening [m]; ``s_max``: largest [m].
        ds: grid spacing [m].
    """

    indices: np.ndarray
    center: np.ndarray
    direction: np.ndarray
    direction_change: float
    s: np.ndarray
    q: np.ndarray
    p_thumb: np.ndarray
    p_index: np.ndarray
    gap_error: np.ndarray
    lateral: np.ndarray
    s_min: float
    s_max: float
    ds: float

    def node(self, s: float) -> tuple[int, float]:
        """Grid cell ``k`` and fraction ``f`` in ``[0, 1]`` of opening ``s`` (clamped to the range)."""
        if len(self.s) == 1:
            return 0, 0.0
        x = (min(max(s, self.s_min), self.s_max) - self.s_min) / self.ds
        k = min(int(x), len(self.s) - 2)
        return k, x - k

    def q_at(self, s: float) -> np.ndarray:
        """Joint values ``(n_p,)`` at opening ``s`` (linear interpolation)."""
        k, f = self.node(s)
        return self.q[k] if len(self.s) == 1 else (1.0 - f) * self.q[k] + f * self.q[k + 1]

    def targets(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Thumb and index pinch-point targets ``(3,)`` at opening ``s`` (wrist frame) [m]."""
        k, f = self.node(s)
        if len(self.s) == 1:
            return self.p_thumb[0].copy(), self.p_index[0].copy()
        return (
            (1.0 - f) * self.p_thumb[k] + f * self.p_thumb[k + 1],
            (1.0 - f) * self.p_index[k] + f * self.p_index[k + 1],
        )


def _one_sided_bounds(hand: Hand, q: np.ndarray, idx: np.ndarray, margin: float = 1e-4):
    lb = np.where(q[idx] <= hand.lower[idx] + margin, 0.0, -np.inf)
    ub = np.where(q[idx] >= hand.upper[idx] - margin, 0.0, np.inf)
    return lb, ub


def feasible_direction(hand: Hand, config: PinchConfig) -> np.ndarray:
    """The unit direction closest to ``config.direction`` along which, to first order, the index pad
    can move by ``+d`` and the thumb pad by ``-d`` at the posture, joints at a limit moving only
    away from it.

    Solves ``min ||J_i x_i - d0||^2 + rho^2 ||J_t x_t + J_i x_i||^2 + eps ||x||^2`` with one-sided
    bounds on ``x`` and returns ``unit(J_i x_i)``. With joints at their limits in the posture (XHand's
    default pinch has the index abduction, index distal and thumb distal joints at a limit) the
    pad-normal bisector is not a direction both pads can follow; this one is.
    """
    kin = FingerKinematics(hand)
    ft = kin.add_point("dir_thumb", "thumb", config.thumb_point)
    fi = kin.add_point("dir_index", "index", config.index_point)
    ti = np.asarray(hand.index.q_indices, dtype=int)
    tt = np.asarray(hand.thumb.q_indices, dtype=int)
    kin.compute(config.q)
    Ji = kin.jacobian(fi)[:3, ti]
    Jt = kin.jacobian(ft)[:3, tt]
    lbi, ubi = _one_sided_bounds(hand, config.q, ti)
    lbt, ubt = _one_sided_bounds(hand, config.q, tt)
    rho = 30.0
    n = len(ti) + len(tt)
    A = np.block([[Ji, np.zeros((3, len(tt)))], [rho * Ji, rho * Jt], [1e-3 * np.eye(n)]])
    b = np.concatenate([config.direction, np.zeros(3 + n)])
    x = lsq_linear(A, b, bounds=(np.r_[lbi, lbt], np.r_[ubi, ubt])).x
    d = Ji @ x[: len(ti)]
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        return config.direction.copy()
    return d / norm


def compute_pinch_path(
    hand: Hand,
    config: PinchConfig,
    min_opening: float = 0.0,
    max_opening: float = 0.08,
    ds: float = 1e-3,
    tolerance: float = 1e-4,
    adjust_direction: bool = True,
) -> PinchPath:
    """Compute the parallel pinch path node by node (bounded Gauss-Newton from the posture).

    At each opening ``s`` it solves, in priority order (weights 10, 1, 0.1), for the thumb and index
    joints: the gap ``p_index - p_thumb = s d`` (exact when reachable), the midpoint on the line
    ``c + t d`` (both pads move along ``±d``), and the midpoint at ``c`` (a symmetric split), within
    joint limits. Nodes are accepted while the gap error is below ``tolerance``.

    Args:
        hand: the hand.
        config: pinch configuration.
        min_opening: smallest opening considered [m].
        max_opening: largest opening considered [m].
        ds: grid spacing [m].
        tolerance: largest gap error [m] for a node to count as reached.
        adjust_direction: replace ``d`` by :func:`feasible_direction` (recommended; the change is
            reported as ``direction_change``).

    Raises:
        BadInputError: bad range, or not even the posture's own opening is reachable.
    """
    if not (0.0 <= min_opening < max_opening) or ds <= 0:
        raise BadInputError(
            f"pinch opening range must satisfy 0 <= min < max and ds > 0, got [{min_opening}, {max_opening}], "
            f"ds={ds}"
        )
    d0 = config.direction / np.linalg.norm(config.direction)
    d = feasible_direction(hand, config) if adjust_direction else d0
    change = float(np.arccos(np.clip(d @ d0, -1.0, 1.0)))
    kin = FingerKinematics(hand)
    ft = kin.add_point("path_thumb", "thumb", config.thumb_point)
    fi = kin.add_point("path_index", "index", config.index_point)
    idx = np.array(sorted(set(hand.thumb.q_indices) | set(hand.index.q_indices)), dtype=int)
    lower, upper = hand.lower[idx], hand.upper[idx]
    q_full = config.q.copy()
    p0 = kin.positions(q_full, [ft, fi])
    center = 0.5 * (p0[0] + p0[1])
    perp = np.eye(3) - np.outer(d, d)
    w_gap, w_lat, w_along, damp = 10.0, 1.0, 0.1, 1e-3

    def reach(s: float, q_start: np.ndarray):
        q = q_start.copy()
        for _ in range(40):
            q_full[idx] = q
            kin.compute(q_full)
            Jt = kin.jacobian(ft)[:3, idx]
            Ji = kin.jacobian(fi)[:3, idx]
            pt, pi = kin.position(ft).copy(), kin.position(fi).copy()
            e_gap = s * d - (pi - pt)
            e_mid = center - 0.5 * (pt + pi)
            Jm = 0.5 * (Ji + Jt)
            A = np.vstack([w_gap * (Ji - Jt), w_lat * perp @ Jm, w_along * (d @ Jm)[None, :], damp * np.eye(len(idx))])
            b = np.concatenate([w_gap * e_gap, w_lat * perp @ e_mid, [w_along * (d @ e_mid)], np.zeros(len(idx))])
            lb = np.maximum(lower - q, -0.2)
            ub = np.minimum(upper - q, 0.2)
            dq = lsq_linear(A, b, bounds=(lb, np.maximum(ub, lb + 1e-12)), method="bvls").x
            q = np.clip(q + dq, lower, upper)
            if np.linalg.norm(dq) < 1e-10:
                break
        q_full[idx] = q
        pt, pi = kin.positions(q_full, [ft, fi])
        mid = 0.5 * (pt + pi)
        return q, pt, pi, float(np.linalg.norm(s * d - (pi - pt))), float(np.linalg.norm(perp @ (mid - center)))

    n_nodes = int(np.floor((max_opening - min_opening) / ds + 1e-9)) + 1
    grid = min_opening + ds * np.arange(n_nodes)
    k0 = int(np.clip(round((config.opening - min_opening) / ds), 0, n_nodes - 1))
    nodes: dict[int, tuple] = {k0: reach(grid[k0], config.q[idx])}
    if nodes[k0][3] > tolerance:
        raise BadInputError(
            f"hand {hand.name}: the pinch points cannot open to the posture's own opening "
            f"{grid[k0] * 1e3:.1f} mm along d (gap error {nodes[k0][3] * 1e3:.2f} mm); check the pinch posture"
        )
    for step in (1, -1):
        k = k0
        while 0 <= k + step < n_nodes:
            node = reach(grid[k + step], nodes[k][0])
            if node[3] > tolerance:
                break
            k += step
            nodes[k] = node
    ks = sorted(nodes)
    return PinchPath(
        indices=idx,
        center=center,
        direction=d,
        direction_change=change,
        s=grid[ks].copy(),
        q=np.array([nodes[k][0] for k in ks]),
        p_thumb=np.array([nodes[k][1] for k in ks]),
        p_index=np.array([nodes[k][2] for k in ks]),
        gap_error=np.array([nodes[k][3] for k in ks]),
        lateral=np.array([nodes[k][4] for k in ks]),
        s_min=float(grid[ks[0]]),
        s_max=float(grid[ks[-1]]),
        ds=float(ds),
    )
