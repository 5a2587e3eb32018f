"""Keypoint sequences: the ``.npz`` format replayed by ``p2popt teleop replay`` and the synthetic
sequence the project ships (reach, pinch, release, power close).

File format ``p2popt.keypoints/1`` (NumPy ``.npz``; see ``examples/data/README.md``):

* ``format``: 0-d string array ``"p2popt.keypoints/1"``.
* ``keypoints``: ``(T, 21, 3)`` float32 or float64, metres, MediaPipe/MANO order (see
  :mod:`p2popt.control.keypoints`), right hand, in the tracker frame. Frames the tracker lost may hold
  NaN; the controller holds its command on them.
* ``t``: ``(T,)`` float64 time stamps [s], non-decreasing.
* ``phase`` (optional): ``(T,)`` string labels of the scripted phases.
* ``handedness`` (optional): 0-d string, ``"right"`` (only right hands are supported).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from p2popt.control.keypoints import N_KEYPOINTS, SyntheticHand
from p2popt.errors import BadInputError

__all__ = ["FORMAT", "KeypointSequence", "load_sequence", "synthetic_sequence"]

FORMAT = "p2popt.keypoints/1"


@dataclass(frozen=True, eq=False)
class KeypointSequence:
    """A recorded (or synthetic) operator hand motion.

    Attributes:
        t: ``(T,)`` time stamps [s].
        keypoints: ``(T, 21, 3)`` float64 keypoints [m], MediaPipe order, tracker frame.
        phase: ``(T,)`` phase labels (empty strings when the file has none).
        source: where it came from (file path or ``synthetic``).
    """

    t: np.ndarray
    keypoints: np.ndarray
    phase: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def dt(self) -> float:
        """Median frame period [s]."""
        return float(np.median(np.diff(self.t))) if len(self) > 1 else 0.0

    def thumb_index_distance(self) -> np.ndarray:
        """Operator thumb-tip to index-tip distance per frame ``(T,)`` [m] (NaN where lost)."""
        return np.linalg.norm(self.keypoints[:, 4] - self.keypoints[:, 8], axis=1)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the sequence as a compressed ``.npz`` (keypoints stored as float32)."""
        path = Path(path)
        np.savez_compressed(
            path,
            format=np.array(FORMAT),
            keypoints=self.keypoints.astype(np.float32),
            t=self.t.astype(np.float64),
            phase=self.phase.astype(str),
            handedness=np.array("right"),
        )
        return path


def load_sequence(path: str | os.PathLike) -> KeypointSequence:
    """Read a ``p2popt.keypoints/1`` file.

    Raises:
        BadInputError: missing file, not an ``.npz``, wrong format tag, or arrays of the wrong shape
            (the message names the field and the expected shape).
    """
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"keypoint sequence '{path}' does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise BadInputError(f"'{path}' is not a NumPy .npz keypoint sequence: {exc}") from exc
    fmt = str(data.get("format", ""))
    if fmt != FORMAT:
        raise BadInputError(
            f"'{path}' is not a p2popt keypoint sequence (format field is {fmt!r}, expected {FORMAT!r}; "
            "see examples/data/README.md)"
        )
    if "keypoints" not in data or "t" not in data:
        raise BadInputError(f"'{path}' needs arrays 'keypoints' (T, 21, 3) and 't' (T,)")
    kp = np.asarray(data["keypoints"], dtype=np.float64)
    t = np.asarray(data["t"], dtype=np.float64)
    if kp.ndim != 3 or kp.shape[1:] != (N_KEYPOINTS, 3):
        raise BadInputError(f"'{path}': 'keypoints' must have shape (T, 21, 3), got {kp.shape}")
    if t.shape != (kp.shape[0],):
        raise BadInputError(f"'{path}': 't' must have shape ({kp.shape[0]},), got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise BadInputError(f"'{path}': 't' must be finite and non-decreasing")
    hand = str(data.get("handedness", "right"))
    if hand != "right":
        raise BadInputError(f"'{path}': only right-hand sequences are supported, got handedness {hand!r}")
    phase = np.asarray(data["phase"]).astype(str) if "phase" in data else np.full(kp.shape[0], "")
    if phase.shape != (kp.shape[0],):
        raise BadInputError(f"'{path}': 'phase' must have shape ({kp.shape[0]},), got {phase.shape}")
    return KeypointSequence(t=t, keypoints=kp, phase=phase, source=str(path))


def _smooth(x: np.ndarray) -> np.ndarray:
    """Smoothstep on [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


#: Phase timeline of the synthetic sequence: (label, start [s], end [s]).
SYNTHETIC_PHASES = (
    ("reach", 0.0, 2.0),
    ("preshape", 2.0, 3.0),
    ("pinch", 3.0, 7.0),
    ("release", 7.0, 8.5),
    ("power", 8.5, 11.0),
    ("open", 11.0, 12.0),
)


def _pinch_distance(t: float) -> float:
    """Scripted operator thumb-index distance during the pinch phase [m] (t in seconds)."""
    if t < 3.8:  # close from 45 mm to 26 mm (enter threshold 40 mm)
        return 0.045 - 0.019 * _smooth((t - 3.0) / 0.8)
    if t < 4.5:
        return 0.026
    if t < 6.0:  # fine modulation 22..30 mm (e.g. adjusting the grip on a nut)
        return 0.026 - 0.004 * np.sin(2.0 * np.pi * (t - 4.5) / 1.5)
    if t < 6.5:  # squeeze
        return 0.026 - 0.006 * _smooth((t - 6.0) / 0.5)
    return 0.020


def synthetic_sequence(rate: float = 100.0, noise: float = 0.001, seed: int = 0) -> KeypointSequence:
    """The shipped synthetic teleoperation sequence: reach, pinch, release, power close, open.

    Timeline (12 s): reach with an open hand while the wrist moves and turns (0-2 s); index pre-shape
    and thumb approach, thumb-index distance 110 -> 45 mm (2-3 s); pinch: close to 26 mm, hold,
    modulate 22-30 mm, squeeze to 20 mm (3-7 s); release to an open hand (7-8.5 s); power close into
    a fist with the thumb wrapped over the fingers, thumb-index distance kept above 50 mm
    (8.5-11 s); open (11-12 s).

    Args:
        rate: frame rate [Hz].
        noise: standard deviation of the Gaussian keypoint jitter [m] (tracker noise).
        seed: seed of the jitter.

    Returns:
        A :class:`KeypointSequence` in a tracker frame ~0.5 m in front of a camera, palm facing down.
    """
    if rate <= 0 or not np.isfinite(rate):
        raise BadInputError(f"rate must be a positive number of frames per second, got {rate}")
    hand = SyntheticHand()
    rng = np.random.default_rng(seed)
    duration = SYNTHETIC_PHASES[-1][2]
    t = np.arange(int(round(duration * rate))) / rate
    kp = np.zeros((t.size, N_KEYPOINTS, 3))
    phase = np.empty(t.size, dtype=object)

    open_flex = np.full((4, 3), 0.08)
    pinch_flex = open_flex.copy()
    pinch_flex[0] = (0.9, 0.8, 0.5)  # index curled towards the thumb
    pinch_flex[1:] = (0.35, 0.45, 0.3)  # the others relaxed
    fist_flex = np.tile([1.35, 1.45, 0.9], (4, 1))
    rest_thumb = hand.rest_thumb_tip()
    index_pinch_tip = hand.finger_tip(1, tuple(pinch_flex[0]))
    # thumb approaches the index tip from the radial/palmar side
    approach = rest_thumb - index_pinch_tip
    approach /= np.linalg.norm(approach)
    fist_thumb = np.array([0.100, -0.015, -0.052])  # over the middle phalanges of middle/ring
    thumb_arc = np.array([0.030, 0.0, -0.020])  # the thumb swings around the fist, not through it

    for k, tk in enumerate(t):
        label = next(lab for lab, a, b in SYNTHETIC_PHASES if a <= tk < b or (lab == "open" and tk >= a))
        phase[k] = label
        if label == "reach":
            flex, thumb = open_flex, rest_thumb
        elif label == "preshape":
            a = _smooth((tk - 2.0) / 1.0)
            flex = (1 - a) * open_flex + a * pinch_flex
            index_tip = hand.finger_tip(1, tuple(flex[0]))
            thumb = (1 - a) * rest_thumb + a * (index_tip + 0.045 * approach)
        elif label == "pinch":
            flex = pinch_flex
            thumb = index_pinch_tip + _pinch_distance(tk) * approach
        elif label == "release":
            a = _smooth((tk - 7.0) / 1.2)
            flex = (1 - a) * pinch_flex + a * open_flex
            index_tip = hand.finger_tip(1, tuple(flex[0]))
            thumb = (1 - a) * (index_tip + 0.020 * approach) + a * rest_thumb
        elif label == "power":
            a = _smooth((tk - 8.5) / 1.2)  # fingers close first, then the thumb wraps over them
            b = _smooth((tk - 9.2) / 1.2)
            flex = (1 - a) * open_flex + a * fist_flex
            thumb = (1 - b) * rest_thumb + b * fist_thumb + np.sin(np.pi * b) * thumb_arc
        else:
            a = _smooth((tk - 11.3) / 0.6)  # the thumb unwraps first, then the fingers open
            b = _smooth((tk - 11.0) / 0.5)
            flex = (1 - a) * fist_flex + a * open_flex
            thumb = (1 - b) * fist_thumb + b * rest_thumb + np.sin(np.pi * b) * thumb_arc
        # wrist: reach forward 25 cm in the first 2 s, then small drifts; palm down, fingers forward
        reach = _smooth(tk / 2.0)
        pos = np.array([0.20 + 0.25 * reach, 0.02 * np.sin(0.7 * tk), 0.45 - 0.05 * reach])
        R = _rot("z", 0.25 * (1 - reach) + 0.05 * np.sin(0.5 * tk)) @ _rot("x", np.pi) @ _rot("y", 0.1 * reach)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = pos
        kp[k] = hand.keypoints(flex, thumb, T)
    kp += rng.normal(0.0, noise, kp.shape)
    return KeypointSequence(t=t, keypoints=kp, phase=phase.astype(str), source="synthetic")
