"""Operator hand keypoints: the MANO/MediaPipe 21-point order, the operator hand frame, and a
synthetic right hand that generates keypoint sequences for tests and examples.

Keypoint order (MediaPipe Hands, also the MANO joint order used by hand trackers)::

    0 wrist
    1 thumb CMC   2 thumb MCP   3 thumb IP    4 thumb tip
    5 index MCP   6 index PIP   7 index DIP   8 index tip
    9 middle MCP 10 middle PIP 11 middle DIP 12 middle tip
   13 ring MCP   14 ring PIP   15 ring DIP   16 ring tip
   17 little MCP 18 little PIP 19 little DIP 20 little tip

Keypoints are ``(21, 3)`` float arrays in metres, in any tracker (camera/world) frame.

The **operator hand frame** is built from the palm keypoints of a right hand: ``x`` points from the
wrist to the middle MCP (along the fingers), ``y`` from the little MCP towards the index MCP
(towards the thumb), orthogonalised against ``x``, and ``z = x × y`` (the back of the hand; fingers
flex towards ``-z``). The robot hand frame of :mod:`p2popt.control.controller` is built the same
way from the robot's knuckles, so vectors map with one rotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from p2popt.control.kernels import operator_frame_into
from p2popt.errors import BadInputError

__all__ = [
    "FINGER_TIPS",
    "KNUCKLES",
    "N_KEYPOINTS",
    "WRIST",
    "SyntheticHand",
    "operator_frame",
]

#: Number of keypoints in a measurement.
N_KEYPOINTS = 21
#: Index of the wrist keypoint.
WRIST = 0
#: Fingertip keypoint of each finger.
FINGER_TIPS = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "little": 20}
#: Knuckle (MCP; CMC for the thumb) keypoint of each finger.
KNUCKLES = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "little": 17}
_FINGER_CHAINS = {
    "thumb": (1, 2, 3, 4),
    "index": (5, 6, 7, 8),
    "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16),
    "little": (17, 18, 19, 20),
}


_KNUCKLES = np.array(
    [
        [0.030, 0.028, -0.012],
        [0.090, 0.022, 0.0],
        [0.095, 0.0, 0.0],
        [0.088, -0.020, 0.0],
        [0.079, -0.038, 0.0],
    ]
)
_SEGMENTS = np.array(
    [
        [0.042, 0.032, 0.027],
        [0.044, 0.025, 0.021],
        [0.049, 0.029, 0.022],
        [0.046, 0.027, 0.021],
        [0.036, 0.020, 0.019],
    ]
)
_SPLAY = np.array([0.0, 0.08, 0.0, -0.08, -0.16])


def operator_frame(keypoints: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rotation of the operator hand frame in the tracker frame.

    Args:
        keypoints: ``(21, 3)`` keypoints [m], MediaPipe order, right hand.
        out: optional ``(3, 3)`` array to write into.

    Returns:
        ``tracker_R_hand`` ``(3, 3)``: columns are the hand-frame axes ``x`` (wrist -> middle MCP),
        ``y`` (little MCP -> index MCP, orthogonalised) and ``z = x × y`` in tracker coordinates.
        Degenerate palms (coincident or collinear palm keypoints) give NaN entries; callers check.
    """
    R = np.empty((3, 3)) if out is None else out
    operator_frame_into(np.asarray(keypoints, dtype=float), R)
    return R


@dataclass(frozen=True)
class SyntheticHand:
    """A simple kinematic right hand that produces MediaPipe-ordered keypoints.

    Geometry is an average adult hand in the operator hand frame (metres). Fingers flex in their own
    plane towards the palm (``-z``); the thumb is a 3-segment chain from its CMC whose tip is placed
    at a requested point (a bent-arc inverse kinematics keeps its segment lengths).

    Attributes:
        knuckles: ``(5, 3)`` MCP (CMC for the thumb) positions, order thumb, index, middle, ring, little.
        segments: ``(5, 3)`` segment lengths base to tip per finger [m].
        splay: ``(5,)`` in-palm rotation of each finger about ``z`` [rad] (thumb entry unused).
    """

    knuckles: np.ndarray = field(default_factory=lambda: _KNUCKLES.copy())
    segments: np.ndarray = field(default_factory=lambda: _SEGMENTS.copy())
    splay: np.ndarray = field(default_factory=lambda: _SPLAY.copy())

    def finger_points(self, finger: int, flexion: tuple[float, float, float]) -> np.ndarray:
        """Joint and tip positions ``(4, 3)`` of a long finger (1..4) for three flexion angles [rad]."""
        base = self.knuckles[finger]
        c, s = np.cos(self.splay[finger]), np.sin(self.splay[finger])
        fwd = np.array([c, s, 0.0])
        pts = [base]
        theta = 0.0
        for length, angle in zip(self.segments[finger], flexion, strict=True):
            theta += angle
            direction = np.cos(theta) * fwd + np.array([0.0, 0.0, -np.sin(theta)])
            pts.append(pts[-1] + length * direction)
        return np.array(pts)

    def thumb_points(self, tip_target: np.ndarray, bend_normal: np.ndarray | None = None) -> np.ndarray:
        """Thumb CMC, MCP, IP and tip ``(4, 3)`` with the tip at ``tip_target`` (clamped to reach).

        The chain bends uniformly (equal angle at each joint) in the plane spanned by the CMC -> target
        line and ``bend_normal`` (default: towards the palm, ``-z``).
        """
        base = self.knuckles[0]
        seg = self.segments[0]
        to = np.asarray(tip_target, dtype=float) - base
        dist = float(np.linalg.norm(to))
        reach = float(seg.sum())
        dist = min(max(dist, 0.35 * reach), 0.999 * reach)
        u = to / max(np.linalg.norm(to), 1e-9)
        n = np.array([0.0, 0.0, -1.0]) if bend_normal is None else np.asarray(bend_normal, dtype=float)
        n = n - (n @ u) * u
        if np.linalg.norm(n) < 1e-6:
            n = np.cross(u, [1.0, 0.0, 0.0])
        n = n / np.linalg.norm(n)

        def chain(phi: float) -> np.ndarray:
            # segment k points at angle (k - 1) * phi from the first one, in the (u', n') plane
            angles = np.array([-phi, 0.0, phi])
            return np.stack([np.cos(angles), np.sin(angles)], axis=1) * seg[:, None]

        lo, hi = 0.0, 1.4
        for _ in range(60):  # end-to-end length decreases monotonically with phi on [0, 1.4]
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(chain(mid).sum(axis=0)) > dist:
                lo = mid
            else:
                hi = mid
        seg2d = chain(0.5 * (lo + hi))
        end = seg2d.sum(axis=0)
        # rotate the 2-D chain so that its end lies on +u' (the target direction)
        ang = np.arctan2(end[1], end[0])
        c, s = np.cos(-ang), np.sin(-ang)
        seg2d = seg2d @ np.array([[c, s], [-s, c]])
        # the bend bulges away from the palm: sign so that joints lie on the -n side
        pts2d = np.vstack([np.zeros(2), np.cumsum(seg2d, axis=0)])
        pts = base + np.outer(pts2d[:, 0], u) + np.outer(pts2d[:, 1], n)
        return pts

    def keypoints(
        self,
        flexion: np.ndarray,
        thumb_tip: np.ndarray,
        tracker_T_hand: np.ndarray | None = None,
    ) -> np.ndarray:
        """21 keypoints ``(21, 3)`` [m].

        Args:
            flexion: ``(4, 3)`` flexion angles [rad] of index, middle, ring, little (MCP, PIP, DIP).
            thumb_tip: ``(3,)`` thumb tip target in the hand frame [m].
            tracker_T_hand: ``(4, 4)`` pose of the hand frame in the tracker frame (default identity).
        """
        flexion = np.asarray(flexion, dtype=float)
        if flexion.shape != (4, 3):
            raise BadInputError(f"flexion must be (4, 3) angles, got shape {flexion.shape}")
        k = np.zeros((N_KEYPOINTS, 3))
        k[1:5] = self.thumb_points(thumb_tip)
        for f in range(1, 5):
            k[1 + 4 * f : 5 + 4 * f] = self.finger_points(f, tuple(flexion[f - 1]))
        if tracker_T_hand is not None:
            T = np.asarray(tracker_T_hand, dtype=float)
            k = k @ T[:3, :3].T + T[:3, 3]
        return k

    def open_keypoints(self) -> np.ndarray:
        """Keypoints ``(21, 3)`` of the relaxed open hand in the hand frame."""
        return self.keypoints(np.full((4, 3), 0.08), self.rest_thumb_tip())

    def rest_thumb_tip(self) -> np.ndarray:
        """Thumb tip ``(3,)`` of the relaxed open hand (abducted, slightly in front of the palm) [m]."""
        return self.knuckles[0] + np.array([0.060, 0.062, -0.020])

    def finger_tip(self, finger: int, flexion: tuple[float, float, float]) -> np.ndarray:
        """Tip ``(3,)`` of a long finger (1..4) for three flexion angles [rad]."""
        return self.finger_points(finger, flexion)[-1]
