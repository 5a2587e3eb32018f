"""The executed motion of a grasp: pre-grasp -> grasp -> squeeze waypoints.

A result's grasp is static. The simulation needs where the hand starts (pre-grasp, open enough not to
touch) and how hard it closes (squeeze, commanded past the contact so the position actuators press).
:func:`motion_from_grasp` takes them from the grasp's trajectory when the solve computed one (the last
knot of each of its ``pregrasp``, ``grasp`` and ``squeeze`` phases) and otherwise derives them the
DexGraspBench way from the static grasp:

* a precision grasp (contacts on the thumb and the index only): **parallel opening** along the unit
  pinch direction ``d`` from the thumb contacts' centroid to the index contacts' centroid. At the
  pre-grasp each pad is moved ``pregrasp_opening / 2`` outward (thumb along ``-d``, index along
  ``+d``); at the squeeze each pad is commanded ``squeeze_depth`` past its contact (thumb ``+d``,
  index ``-d``). Each finger's joints follow by damped least squares on its pad point, within joint
  limits (a limit can cut the motion short); the wrist stays put.
* any other grasp: **joint-space scaling** about the open posture,
  ``q_pre = q_open + scale_pregrasp (q - q_open)`` and ``q_squeeze = q_open + scale_squeeze (q - q_open)``
  (0.9 x / 1.1 x of ``q`` when the open posture is zero), clipped to the joint limits.

The record says which was used (:attr:`GraspMotion.source`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.results import Grasp, pose_matrix
from p2popt.sim.params import SceneParams

__all__ = ["GraspMotion", "Waypoint", "motion_from_grasp", "parallel_offset"]

#: Motion sources recorded in outcomes.
SOURCE_TRAJECTORY = "trajectory"
SOURCE_TRAJECTORY_SQUEEZE = "trajectory (squeeze derived: parallel)"
SOURCE_PARALLEL = "derived: parallel opening along d"
SOURCE_SCALED = "derived: joint scaling"

#: Damping of the least-squares pad steps [m].
_DLS_DAMPING = 1e-3
#: Largest number of Gauss-Newton iterations, and the pad error that ends them [m].
_ITERATIONS, _IK_TOLERANCE = 10, 1e-5


@dataclass(frozen=True)
class Waypoint:
    """A hand configuration: wrist pose ``(4, 4)`` in the world and finger joints ``(nq_fingers,)``."""

    world_T_wrist: np.ndarray
    q: np.ndarray


@dataclass(frozen=True)
class GraspMotion:
    """Pre-grasp, grasp and squeeze waypoints, and where they came from.

    Attributes:
        pregrasp: start of every trial (the hand is reset here).
        grasp: the static grasp.
        squeeze: the final, tightened command.
        source: ``trajectory``, ``trajectory (squeeze derived: parallel)``,
            ``derived: parallel opening along d`` or ``derived: joint scaling``.
    """

    pregrasp: Waypoint
    grasp: Waypoint
    squeeze: Waypoint
    source: str


@lru_cache(maxsize=32)
def _pad_kinematics(hand: Hand, finger: str) -> ca.Function:
    """``(q_model (nq,), v (3,)) -> [x (3); vec(J) (3 n)]`` for the point ``v`` of a finger's tip frame.

    ``x = R v + p`` is the point in the world [m] and ``J = J_lin - [R v]x J_ang`` its ``(3, n)``
    Jacobian w.r.t. the finger's ``n`` joints (columns of the LOCAL_WORLD_ALIGNED frame Jacobian),
    stacked column by column after ``x``: one output, one conversion per call.
    """
    f = hand.fingers[finger]
    kin = CasadiKinematics(hand.model)
    q = ca.SX.sym("q", hand.model.nq)
    v = ca.SX.sym("v", 3)
    R, p = kin.frame_placement(f.tip_frame_id, q)
    J = kin.frame_jacobian(f.tip_frame_id, q)
    r = ca.mtimes(R, v)
    J_point = J[:3, :] - ca.mtimes(ca.skew(r), J[3:, :])
    cols = [int(6 + i) for i in f.q_indices]
    return ca.Function(f"pad_{finger}", [q, v], [ca.vertcat(r + p, ca.vec(J_point[:, cols]))])


def parallel_offset(
    hand: Hand,
    world_T_wrist: np.ndarray,
    q: np.ndarray,
    d: np.ndarray,
    s_thumb: float,
    s_index: float,
    pads_thumb: tuple[int, ...] = (0,),
    pads_index: tuple[int, ...] = (0,),
) -> np.ndarray:
    """Finger joints moving the thumb pad by ``s_thumb d`` and the index pad by ``s_index d``.

    Gauss-Newton with damped least squares on each finger's own joints and joint clamping, until the
    pad is within ``_IK_TOLERANCE`` of its target or a joint limit stalls it; the wrist and the other
    fingers do not move. Only the end point matters: the protocol interpolates the joint targets
    linearly between waypoints.

    Args:
        hand: the hand.
        world_T_wrist: ``(4, 4)`` wrist pose.
        q: ``(nq_fingers,)`` starting finger joints.
        d: ``(3,)`` unit direction in the world.
        s_thumb: signed thumb-pad displacement along ``d`` [m].
        s_index: signed index-pad displacement along ``d`` [m].
        pads_thumb: thumb pad candidates whose centroid is moved.
        pads_index: index pad candidates whose centroid is moved.

    Returns:
        ``(nq_fingers,)`` finger joints.
    """
    q = hand.clip(q)
    q_model = hand.q_model(world_T_wrist, q)  # the wrist part stays fixed
    lo, hi = hand.lower, hand.upper
    for finger, pads, s in ((hand.thumb, pads_thumb, s_thumb), (hand.index, pads_index, s_index)):
        idx = np.asarray(finger.q_indices, dtype=int)
        kin = _pad_kinematics(hand, finger.name)
        v = finger.pads[list(pads)].mean(axis=0)

        def point(idx=idx, kin=kin, v=v) -> tuple[np.ndarray, np.ndarray]:
            q_model[7:] = q
            out = np.asarray(kin(q_model, v)).ravel()
            return out[:3], out[3:].reshape(len(idx), 3).T

        x, J = point()
        goal = x + s * d
        best = np.inf
        for _ in range(_ITERATIONS):
            err = goal - x
            size = float(np.linalg.norm(err))
            if size < _IK_TOLERANCE or size > 0.99 * best:  # reached, or stalled on a joint limit
                break
            best = size
            q[idx] = _clamped_dls(q[idx], J, err, lo[idx], hi[idx])
            x, J = point()
    return q


def _clamped_dls(q: np.ndarray, J: np.ndarray, err: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``q + J^+ err`` (damped least squares) with joint clamping: a joint the step would drive past a
    limit is held at that limit and the others re-solve for the remaining error.

    Args:
        q: ``(n,)`` joints [rad or m].
        J: ``(3, n)`` Jacobian of the point w.r.t. ``q``.
        err: ``(3,)`` point error [m].
        lo: ``(n,)`` lower joint limits.
        hi: ``(n,)`` upper joint limits.
    """
    out = q.copy()
    free = np.ones(len(q), dtype=bool)
    for _ in range(len(q)):
        rest = err - J[:, ~free] @ (out[~free] - q[~free])
        Jf = J[:, free]
        trial = out.copy()
        trial[free] = q[free] + Jf.T @ np.linalg.solve(Jf @ Jf.T + _DLS_DAMPING**2 * np.eye(3), rest)
        over = free & ((trial < lo) | (trial > hi))
        if not over.any():
            return trial
        out[over] = np.clip(trial[over], lo[over], hi[over])
        free &= ~over
        if not free.any():
            break
    return np.clip(out, lo, hi)


def _trajectory_knot(grasp: Grasp, phase: str) -> Waypoint | None:
    traj = grasp.trajectory
    idx = [i for i, ph in enumerate(traj.phase) if ph == phase]
    if not idx:
        return None
    i = idx[-1]
    T = pose_matrix(traj.wrist_position[i], traj.wrist_quaternion_wxyz[i])
    return Waypoint(T, np.asarray(traj.q[i], dtype=float))


def _pinch(grasp: Grasp) -> tuple[np.ndarray, tuple[int, ...], tuple[int, ...]] | None:
    """``(d, thumb pads, index pads)`` of a thumb-index grasp, else ``None``."""
    fingers = {c.finger for c in grasp.contacts}
    if fingers != {"thumb", "index"}:
        return None
    pt = np.mean([c.point for c in grasp.contacts if c.finger == "thumb"], axis=0)
    pi = np.mean([c.point for c in grasp.contacts if c.finger == "index"], axis=0)
    d = pi - pt
    n = float(np.linalg.norm(d))
    if not n > 1e-9:
        return None
    pads_t = tuple(sorted({c.pad for c in grasp.contacts if c.finger == "thumb"}))
    pads_i = tuple(sorted({c.pad for c in grasp.contacts if c.finger == "index"}))
    return d / n, pads_t, pads_i


def _check_grasp(hand: Hand, grasp: Grasp) -> None:
    q = np.asarray(grasp.q, dtype=float)
    if q.shape != (hand.nq_fingers,):
        raise BadInputError(
            f"grasp (start {grasp.start}) has {q.size} finger joints but hand {hand.name} has {hand.nq_fingers}"
        )
    if not np.all(np.isfinite(q)) or not np.all(np.isfinite(grasp.wrist_position)):
        raise BadInputError(f"grasp (start {grasp.start}) has a non-finite configuration")


def motion_from_grasp(hand: Hand, grasp: Grasp, params: SceneParams | None = None) -> GraspMotion:
    """Pre-grasp, grasp and squeeze of a grasp record (see the module docstring for the rules).

    Raises:
        BadInputError: the grasp does not fit the hand (joint count) or is not finite.
    """
    params = params or SceneParams()
    _check_grasp(hand, grasp)
    T = grasp.world_T_wrist
    q = np.asarray(grasp.q, dtype=float)
    pinch = _pinch(grasp)
    if grasp.trajectory is not None:
        pre = _trajectory_knot(grasp, "pregrasp")
        g = _trajectory_knot(grasp, "grasp") or Waypoint(T, q)
        sq = _trajectory_knot(grasp, "squeeze")
        if pre is not None and sq is not None:
            return GraspMotion(pre, g, sq, SOURCE_TRAJECTORY)
        if pre is not None and pinch is not None:
            d, pads_t, pads_i = pinch
            s = params.squeeze_depth
            q_sq = parallel_offset(hand, g.world_T_wrist, g.q, d, s, -s, pads_t, pads_i)
            return GraspMotion(pre, g, Waypoint(g.world_T_wrist, q_sq), SOURCE_TRAJECTORY_SQUEEZE)
    grasp_wp = Waypoint(T, q)
    if pinch is not None:
        d, pads_t, pads_i = pinch
        a, s = 0.5 * params.pregrasp_opening, params.squeeze_depth
        q_pre = parallel_offset(hand, T, q, d, -a, a, pads_t, pads_i)
        q_sq = parallel_offset(hand, T, q, d, s, -s, pads_t, pads_i)
        return GraspMotion(Waypoint(T, q_pre), grasp_wp, Waypoint(T, q_sq), SOURCE_PARALLEL)
    q_open = hand.posture("open")
    q_pre = hand.clip(q_open + params.scale_pregrasp * (q - q_open))
    q_sq = hand.clip(q_open + params.scale_squeeze * (q - q_open))
    return GraspMotion(Waypoint(T, q_pre), grasp_wp, Waypoint(T, q_sq), SOURCE_SCALED)
