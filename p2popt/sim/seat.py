r"""Seating a pinch on the simulated hand's own fingertips.

A precision grasp is optimised against the hand's URDF collision model (Allegro: 12 mm tip spheres). The
simulator that judges it may model the fingertips differently -- DexGraspBench's Allegro has box + capsule
tips reaching up to 2.3 mm (fingers) and 0.7 mm (thumb) further -- so at the optimised joints the simulated
pads already sit ``g_i`` inside (or outside) the object, by different amounts per finger. The pre-grasp ->
grasp -> squeeze motion then hits the object with one pad before the other, pushes the free object
sideways and turns it before the grip is established (measured in DexGraspBench on Allegro pinches:
index first, 1-20 degrees of object rotation before any test force).

**Seating.** Measure the signed distance ``g_i(q)`` between each pinch finger's simulated collision
geometry (the pad link and its parent) and the object (MuJoCo ``mj_geomDistance``, negative inside) and
move each pad along its pinch line (thumb along ``-d``, index along ``+d``, the parallel motion of
:func:`p2popt.problems.lines.parallel_motion`) by ``s_i = g_0 - g_i`` so that both pads stand at the same
gap ``g_0`` (default 0: touching). A few fixed-point iterations ``s_i <- s_i + (g_0 - g_i(q(s)))`` absorb
the tips' curvature. The seated grasp then gets

* the **pre-grasp** of the parallel motion: both pads ``opening / 2`` further out along the line, so
  that under the joint-space interpolation of the protocol both arrive at the same time;
* the **force-aware squeeze** of :mod:`p2popt.forces` designed at the seated joints,
  ``q_squeeze = q_seat + K_p^{-1} J(q_seat)^T f``.

A pad that cannot reach the gap within its joint limits keeps its best offset; the record says how far
off each pad ended (:attr:`Seating.residual`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from p2popt.hands.model import Hand
from p2popt.problems.approach_settings import ApproachSettings
from p2popt.problems.lines import parallel_motion, pinch_tracks
from p2popt.results import Grasp
from p2popt.sim.motion import _point_kinematics

__all__ = ["PINCH_FINGERS", "Seating", "pad_contacts", "pad_gaps", "seat_pinch"]

#: The fingers of a pinch, in the order of the offsets (thumb first, as :func:`pinch_tracks`).
PINCH_FINGERS = ("thumb", "index")
#: Farthest distance a gap is measured to [m] (a pad farther than this reports this value).
_DIST_MAX = 0.05


@dataclass(frozen=True)
class Seating:
    """How a pinch was seated on the simulated fingertips.

    Attributes:
        q: ``(nq_fingers,)`` seated finger joints [rad].
        offsets: ``(2,)`` along-line retreat of the thumb and the index pad from the grasp [m]
            (negative: pushed towards the object).
        gaps_before: ``(2,)`` simulated thumb and index gaps at the grasp's joints [m] (negative inside).
        gaps: ``(2,)`` the gaps at the seated joints [m].
        residual: ``max |gaps - g_0|`` [m].
    """

    q: np.ndarray
    offsets: np.ndarray
    gaps_before: np.ndarray
    gaps: np.ndarray
    residual: float

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "offsets": [float(v) for v in self.offsets],
            "gaps_before": [float(v) for v in self.gaps_before],
            "gaps": [float(v) for v in self.gaps],
            "residual": float(self.residual),
        }


def pad_gaps(scene, world_T_wrist: np.ndarray, q: np.ndarray, fingers: Sequence[str] = PINCH_FINGERS) -> np.ndarray:
    """Signed distances ``(len(fingers),)`` [m] between each finger's simulated pad geometry and the object.

    The pad geometry is every colliding geom of the body carrying the finger's tip link (the distal link
    with its fused tip) in the compiled scene (:class:`p2popt.sim.scene.Scene`); the object is all of its
    pieces. Negative: penetrating. The scene's state is reset to the configuration (object at rest).
    """
    scene.set_state(world_T_wrist, np.asarray(q, dtype=float))
    m, d = scene.model, scene.data
    obj = np.nonzero(scene.object_geom)[0]
    out = np.empty(len(fingers))
    for k, name in enumerate(fingers):
        geoms = _pad_geoms(scene, name)
        best = _DIST_MAX
        for g in geoms:
            for o in obj:
                best = min(best, float(mujoco.mj_geomDistance(m, d, int(g), int(o), _DIST_MAX, None)))
        out[k] = best
    return out


def pad_contacts(
    scene, world_T_wrist: np.ndarray, q: np.ndarray, fingers: Sequence[str] = PINCH_FINGERS
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Nearest points of each finger's simulated pad geometry to the object: ``(point on the object (3,) [m],
    inward object normal (3,), gap [m])`` per finger.

    The normal is the direction of the shortest segment from the pad to the object (``mj_geomDistance``),
    so measure it with the pads apart (e.g. at the pre-grasp), where that direction is well defined.
    """
    scene.set_state(world_T_wrist, np.asarray(q, dtype=float))
    m, d = scene.model, scene.data
    obj = np.nonzero(scene.object_geom)[0]
    out = []
    fromto = np.zeros(6)
    for name in fingers:
        best, seg = _DIST_MAX, None
        for g in _pad_geoms(scene, name):
            for o in obj:
                dist = float(mujoco.mj_geomDistance(m, d, int(g), int(o), _DIST_MAX, fromto))
                if dist < best:
                    best, seg = dist, fromto.copy()
        if seg is None:
            raise ValueError(f"the simulated {name} pad is farther than {_DIST_MAX} m from the object")
        a, b = seg[:3], seg[3:]
        n = b - a if best > 0 else a - b
        norm = float(np.linalg.norm(n))
        out.append((b.copy(), n / norm if norm > 0 else np.zeros(3), best))
    return out


def _pad_geoms(scene, finger: str) -> np.ndarray:
    """Colliding geoms of the body that carries the finger's pad: the body of the joint moving its tip
    link (static tip links are fused into it), or the tip link's own body.
    """
    m, hand = scene.model, scene.hand
    tip = hand.fingers[finger].tip_link
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, tip)
    if bid < 0:
        pm = hand.model
        jname = pm.names[pm.frames[hand.fingers[finger].tip_frame_id].parentJoint]
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, jname)
        if jid < 0:
            raise ValueError(f"the simulated hand has no body for the {finger} pad ('{tip}')")
        bid = int(m.jnt_bodyid[jid])
    sel = (m.geom_bodyid == bid) & scene.hand_geom
    if not sel.any():
        raise ValueError(f"the simulated {finger} pad (body of '{tip}') has no colliding geometry")
    return np.nonzero(sel)[0]


def seat_pinch(
    hand: Hand,
    grasp: Grasp,
    gaps: Callable[[np.ndarray], np.ndarray],
    gap: float = 0.0,
    iterations: int = 4,
    tol: float = 2e-5,
) -> Seating:
    """Move the thumb and index pads of a pinch along its line until both stand at ``gap`` [m].

    Args:
        hand: the hand.
        grasp: a thumb-index grasp (the wrist and the other fingers stay).
        gaps: ``q (nq_fingers,) -> (2,)`` simulated thumb and index gaps [m] (e.g. :func:`pad_gaps`).
        gap: the gap both pads should stand at [m] (0: touching).
        iterations: fixed-point iterations.
        tol: stop when both gaps are within this of ``gap`` [m].
    """
    kin = _point_kinematics(hand)
    tracks = pinch_tracks(hand, grasp, ApproachSettings())
    T, q0 = grasp.world_T_wrist, np.asarray(grasp.q, dtype=float)
    g0 = np.asarray(gaps(q0), dtype=float)
    s = np.zeros(2)
    q, g = q0.copy(), g0.copy()
    best = (float(np.max(np.abs(g - gap))), q.copy(), s.copy(), g.copy())
    for _ in range(int(iterations)):
        if np.max(np.abs(g - gap)) <= tol:
            break
        s = s + (gap - g)
        q = parallel_motion(kin, T, q0, tracks, s[None, :], step=max(float(np.max(np.abs(s))), 1e-6), polish=3)[0]
        g = np.asarray(gaps(q), dtype=float)
        err = float(np.max(np.abs(g - gap)))
        if err < best[0]:
            best = (err, q.copy(), s.copy(), g.copy())
    err, q, s, g = best
    return Seating(q=q, offsets=s, gaps_before=g0, gaps=g, residual=err)


def seated_grasp(grasp: Grasp, seating: Seating) -> Grasp:
    """The grasp record at the seated joints (same contacts and wrist)."""
    return replace(grasp, q=tuple(float(v) for v in seating.q))
