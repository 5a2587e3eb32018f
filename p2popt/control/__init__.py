"""Teleoperation control: retargeting with a pinch mode, keypoint sequences and their replay.

Build a :class:`TeleopController` once from a :class:`~p2popt.hands.Hand` (optionally with a pinch
configuration from a ``solve precise`` result) and call :meth:`TeleopController.step` every tick.
"""

from p2popt.control.controller import ControllerSettings, ControllerStatus, Fault, Mode, TeleopController
from p2popt.control.keypoints import FINGER_TIPS, N_KEYPOINTS, SyntheticHand, operator_frame
from p2popt.control.pinch import (
    PinchConfig,
    PinchPath,
    compute_pinch_path,
    default_pinch_config,
    feasible_direction,
    pinch_config_from_result,
)
from p2popt.control.sequence import FORMAT, KeypointSequence, load_sequence, synthetic_sequence

__all__ = [
    "FINGER_TIPS",
    "FORMAT",
    "N_KEYPOINTS",
    "ControllerSettings",
    "ControllerStatus",
    "Fault",
    "KeypointSequence",
    "Mode",
    "PinchConfig",
    "PinchPath",
    "SyntheticHand",
    "TeleopController",
    "compute_pinch_path",
    "default_pinch_config",
    "feasible_direction",
    "load_sequence",
    "operator_frame",
    "pinch_config_from_result",
    "synthetic_sequence",
]
