"""Arms: the built-in xArm7 (p2popt's own URDF from public kinematic facts) and any arm URDF with an
arm YAML; a hand mounted on an arm is one Pinocchio model (:func:`mount_hand`).
"""

from p2popt.arms.loader import BUILTIN_ARMS, build_arm, builtin_arm_names, load_arm
from p2popt.arms.model import Arm, Servos, base_pose, pose_from_xyz_rpy
from p2popt.arms.mount import ArmHand, arm_hand_from_record, mount_hand

__all__ = [
    "BUILTIN_ARMS",
    "Arm",
    "ArmHand",
    "arm_hand_from_record",
    "Servos",
    "base_pose",
    "build_arm",
    "builtin_arm_names",
    "load_arm",
    "mount_hand",
    "pose_from_xyz_rpy",
]
