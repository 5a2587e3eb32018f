"""The executed motion of a grasp: pre-grasp -> grasp -> squeeze waypoints.

A result's grasp is static. The simulation needs where the hand starts (pre-grasp, open enough not to
touch) and how hard it closes (squeeze, commanded past the contact so the position actuators press).

**Squeeze** (``SceneParams.squeeze = "force"``, the default, whenever the simulator passes the object's
centre of mass): the force-aware squeeze of :mod:`p2popt.forces` -- grip forces inside the friction cones
that resist the protocol's test wrenches at the simulated mass with ``squeeze_safety``, commanded through
the position gains, ``q_squeeze = q + K_p^-1 J^T f`` (within actuator force and joint limits). It is
recorded in :attr:`GraspMotion.forces`. The pre-grasp follows the rules below. With
``squeeze = "depth"`` (or no centre of mass) the squeeze follows the older geometric rules below.
:func:`motion_from_grasp` takes them from the grasp's trajectory when the solve computed one (the last
knot of each of its ``pregrasp``, ``grasp`` and ``squeeze`` phases; for a precision grasp the squeeze
is by default derived as below, deep enough to grip, keeping the trajectory's pre-grasp and grasp --
``SceneParams(trajectory_squeeze=True)`` uses the trajectory's shallow squeeze pose as the command)
and otherwise derives them the DexGraspBench way from the static grasp:

* a precision grasp (contacts on the thumb and the index only): **parallel opening** along the unit
  pinch direction ``d`` from the thumb contacts' centroid to the index contacts' centroid. At the
  pre-grasp each pad is moved ``pregrasp_opening / 2`` outward (thumb along ``-d``, index along
  ``+d``); at the squeeze each pad is commanded ``squeeze_depth`` past its contact (thumb ``+d``,
  index ``-d``). Each finger's joints follow by the approach module's damped pseudo-inverse line
  motion (:func:`p2popt.problems.lines.parallel_motion`), within joint limits (a limit can cut the
  motion short); the wrist stays put.
* any other grasp: **joint-space scaling** about the open posture,
  ``q_pre = q_open + scale_pregrasp (q - q_open)`` and ``q_squeeze = q_open + scale_squeeze (q - q_open)``
  (0.9 x / 1.1 x of ``q`` when the open posture is zero), clipped to the joint limits.

The record says which was used (:attr:`GraspMotion.source`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from p2popt.errors import BadInputError
from p2popt.forces import ForceSettings, SqueezeForces, actuator_arrays, squeeze_forces
from p2popt.hands.model import Hand
from p2popt.problems.approach_settings import ApproachSettings
from p2popt.problems.lines import PointKinematics, parallel_motion, pinch_tracks
from p2popt.results import Grasp, pose_matrix
from p2popt.sim.params import SceneParams

__all__ = [
    "GraspMotion",
    "Waypoint",
    "force_settings",
    "force_squeeze",
    "is_pinch",
    "motion_from_grasp",
    "parallel_offsets",
    "seated_motion",
]

#: Motion sources recorded in outcomes.
SOURCE_TRAJECTORY = "trajectory"
SOURCE_TRAJECTORY_SQUEEZE = "trajectory, squeeze derived"
SOURCE_PARALLEL = "derived: parallel opening along d"
SOURCE_SCALED = "derived: joint scaling"
#: Suffix of the source when the squeeze is the force-aware command.
FORCE_SQUEEZE = ", force squeeze"

#: Gauss-Newton polish iterations at each end point of the pad motion.
_POLISH = 3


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
        source: ``trajectory``, ``trajectory, squeeze derived``,
            ``derived: parallel opening along d`` or ``derived: joint scaling`` (where the pre-grasp
            came from), followed by ``, force squeeze`` when the squeeze is the force-aware command.
        forces: the force-aware squeeze (grip forces, margin) when it made the squeeze command.
        seating: how a pinch's pads were seated on the simulated fingertips
            (:class:`p2popt.sim.seat.Seating`), when they were.
    """

    pregrasp: Waypoint
    grasp: Waypoint
    squeeze: Waypoint
    source: str
    forces: SqueezeForces | None = None
    seating: object | None = None


@lru_cache(maxsize=16)
def _point_kinematics(hand: Hand) -> PointKinematics:
    return PointKinematics(hand)


def parallel_offsets(hand: Hand, grasp: Grasp, offsets: Sequence[float]) -> list[np.ndarray]:
    """Finger joints moving the thumb and index pads of a pinch along ``d``, one set per offset.

    Uses the approach module's damped pseudo-inverse line motion
    (:func:`p2popt.problems.lines.parallel_motion`, joint clamping, wrist and other fingers fixed):
    an offset ``s > 0`` retreats each pad by ``s`` (thumb along ``-d``, index along ``+d``), ``s < 0``
    pushes it ``|s|`` past its contact. Joint limits can cut the motion short. Only the end points
    matter here: the protocol interpolates the joint targets linearly between waypoints.

    Args:
        hand: the hand.
        grasp: a thumb-index grasp.
        offsets: along-line offsets [m], each from the grasp.

    Returns:
        ``(nq_fingers,)`` joints for each offset.
    """
    tracks = pinch_tracks(hand, grasp, ApproachSettings())
    T, q = grasp.world_T_wrist, np.asarray(grasp.q, dtype=float)
    out = []
    kin = _point_kinematics(hand)
    for s in offsets:  # one straight step to the end point, then Gauss-Newton polish
        out.append(parallel_motion(kin, T, q, tracks, np.array([[s, s]]), step=max(abs(s), 1e-6), polish=_POLISH)[0])
    return out


def _trajectory_knot(grasp: Grasp, phase: str) -> Waypoint | None:
    traj = grasp.trajectory
    idx = [i for i, ph in enumerate(traj.phase) if ph == phase]
    if not idx:
        return None
    i = idx[-1]
    T = pose_matrix(traj.wrist_position[i], traj.wrist_quaternion_wxyz[i])
    return Waypoint(T, np.asarray(traj.q[i], dtype=float))


def is_pinch(grasp: Grasp) -> bool:
    """Contacts on the thumb and the index only, at distinct points."""
    if {c.finger for c in grasp.contacts} != {"thumb", "index"}:
        return False
    pt = np.mean([c.point for c in grasp.contacts if c.finger == "thumb"], axis=0)
    pi = np.mean([c.point for c in grasp.contacts if c.finger == "index"], axis=0)
    return bool(np.linalg.norm(pi - pt) > 1e-6)


def _check_grasp(hand: Hand, grasp: Grasp) -> None:
    q = np.asarray(grasp.q, dtype=float)
    if q.shape != (hand.nq_fingers,):
        raise BadInputError(
            f"grasp (start {grasp.start}) has {q.size} finger joints but hand {hand.name} has {hand.nq_fingers}"
        )
    if not np.all(np.isfinite(q)) or not np.all(np.isfinite(grasp.wrist_position)):
        raise BadInputError(f"grasp (start {grasp.start}) has a non-finite configuration")


def force_settings(params: SceneParams, mass: float, protocol: str) -> ForceSettings:
    """The force-aware squeeze settings matching a simulated scene: its friction (torsional only with
    ``condim >= 4``), test forces, gravity and ``squeeze_safety``, at ``mass`` [kg].
    """
    return ForceSettings(
        mass=float(mass),
        protocol=protocol,
        force_per_kg=params.force_per_kg,
        gravity=params.gravity,
        mu=float(params.friction[0]),
        torsion=float(params.friction[1]) if params.condim >= 4 else 0.0,
        safety=params.squeeze_safety,
    )


def _gains(hand: Hand, params: SceneParams) -> tuple[np.ndarray, np.ndarray]:
    """Position gains and force limits ``(nq_fingers,)`` the simulator applies to the hand."""
    from p2popt.sim import params as sim_params

    effective = getattr(sim_params, "effective_actuation", None)  # the hand's declared drives, per profile
    if effective is not None:
        act = effective(hand, params)
        return np.asarray(act.kp, dtype=float), np.asarray(act.force_limit, dtype=float)
    return actuator_arrays(hand, params.kp, params.kp_prismatic, params.use_effort_limits)


def force_squeeze(
    hand: Hand, grasp: Grasp, params: SceneParams, mass: float, protocol: str, com: np.ndarray
) -> SqueezeForces:
    """The force-aware squeeze of a grasp in a scene: the scene's gains and force limits
    (``kp``, ``kp_prismatic``, ``use_effort_limits``, or the hand's declared actuators).
    """
    kp, limit = _gains(hand, params)
    return squeeze_forces(
        hand, grasp.world_T_wrist, np.asarray(grasp.q, dtype=float), grasp.contacts, com,
        force_settings(params, mass, protocol), kp, limit,
    )  # fmt: skip


def motion_from_grasp(
    hand: Hand,
    grasp: Grasp,
    params: SceneParams | None = None,
    *,
    mass: float | None = None,
    protocol: str = "free",
    com: np.ndarray | None = None,
) -> GraspMotion:
    """Pre-grasp, grasp and squeeze of a grasp record (see the module docstring for the rules).

    Args:
        hand: the hand.
        grasp: the grasp record.
        params: scene parameters.
        mass: simulated object mass [kg] (force-aware squeeze).
        protocol: ``free`` or ``table`` (force-aware squeeze).
        com: ``(3,)`` object centre of mass in the world [m]; the force-aware squeeze needs it (and
            ``mass``), without it the squeeze follows the geometric rules.

    Raises:
        BadInputError: the grasp does not fit the hand (joint count) or is not finite.
    """
    params = params or SceneParams()
    motion = _geometric_motion(hand, grasp, params)
    if params.squeeze != "force" or com is None or mass is None or not grasp.contacts:
        return motion
    sq = force_squeeze(hand, grasp, params, mass, protocol, np.asarray(com, dtype=float))
    T = grasp.world_T_wrist
    base = SOURCE_TRAJECTORY if motion.source == SOURCE_TRAJECTORY_SQUEEZE else motion.source
    return GraspMotion(motion.pregrasp, motion.grasp, Waypoint(T, sq.q_squeeze), base + FORCE_SQUEEZE, sq)


def _geometric_motion(hand: Hand, grasp: Grasp, params: SceneParams) -> GraspMotion:
    _check_grasp(hand, grasp)
    T = grasp.world_T_wrist
    q = np.asarray(grasp.q, dtype=float)
    pinch = is_pinch(grasp)
    if grasp.trajectory is not None:
        pre = _trajectory_knot(grasp, "pregrasp")
        g = _trajectory_knot(grasp, "grasp") or Waypoint(T, q)
        sq = _trajectory_knot(grasp, "squeeze")
        if pre is not None and sq is not None and (params.trajectory_squeeze or not pinch):
            return GraspMotion(pre, g, sq, SOURCE_TRAJECTORY)
        if pre is not None and pinch:
            (q_sq,) = parallel_offsets(hand, grasp, [-params.squeeze_depth])
            return GraspMotion(pre, g, Waypoint(T, q_sq), SOURCE_TRAJECTORY_SQUEEZE)
    grasp_wp = Waypoint(T, q)
    if pinch:
        q_pre, q_sq = parallel_offsets(hand, grasp, [0.5 * params.pregrasp_opening, -params.squeeze_depth])
        return GraspMotion(Waypoint(T, q_pre), grasp_wp, Waypoint(T, q_sq), SOURCE_PARALLEL)
    q_open = hand.posture("open")
    q_pre = hand.clip(q_open + params.scale_pregrasp * (q - q_open))
    q_sq = hand.clip(q_open + params.scale_squeeze * (q - q_open))
    return GraspMotion(Waypoint(T, q_pre), grasp_wp, Waypoint(T, q_sq), SOURCE_SCALED)


#: Motion source of a pinch seated on the simulated fingertips.
SOURCE_SEATED = "seated: parallel opening along d"


def seated_motion(
    hand: Hand,
    grasp: Grasp,
    seating,
    params: SceneParams,
    mass: float,
    protocol: str,
    com: np.ndarray | None,
    contacts: tuple | None = None,
) -> GraspMotion:
    """Pre-grasp, grasp and squeeze of a pinch seated on the simulated fingertips (:mod:`p2popt.sim.seat`).

    Grasp: the seated joints ``seating.q``. Pre-grasp: both pads ``seat_opening / 2`` further out along
    the pinch line (parallel motion). Squeeze: the force-aware squeeze designed at the seated joints
    (``squeeze = "force"`` with ``mass`` and ``com``), for ``contacts`` when given (the contacts the
    simulated pads make), else each pad ``squeeze_depth`` past the seat.
    """
    g = replace(grasp, q=tuple(float(v) for v in seating.q))
    T = g.world_T_wrist
    q = np.asarray(g.q, dtype=float)
    if params.squeeze == "force" and com is not None and mass is not None and g.contacts:
        (q_pre,) = parallel_offsets(hand, g, [0.5 * params.seat_opening])
        design = replace(g, contacts=contacts) if contacts else g
        sq = force_squeeze(hand, design, params, mass, protocol, np.asarray(com, dtype=float))
        return GraspMotion(
            Waypoint(T, q_pre), Waypoint(T, q), Waypoint(T, sq.q_squeeze), SOURCE_SEATED + FORCE_SQUEEZE, sq, seating
        )
    q_pre, q_sq = parallel_offsets(hand, g, [0.5 * params.seat_opening, -params.squeeze_depth])
    return GraspMotion(Waypoint(T, q_pre), Waypoint(T, q), Waypoint(T, q_sq), SOURCE_SEATED, None, seating)
