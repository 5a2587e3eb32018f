"""Arm models: a serial arm with a base link, a flange, position servos and capsule collision shapes.

Conventions:
    * ``arm.model`` is a fixed-base Pinocchio model whose universe frame is the arm's base link
      (``world_T_base`` places it in the world); ``q_arm`` holds the arm joints in ``arm.joint_names``
      order (Pinocchio's), radians.
    * Collision shapes are capsules (``kind = "capsule"``, ``size = (radius, segment length)``,
      axis = the shape frame's z), attached to arm links; ``finger = "arm"``.
    * All lengths are metres, all angles radians, times seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from p2popt.errors import BadInputError
from p2popt.hands.model import Actuators, CollisionShape

#: The arm joints' position servos: the same record as a hand's actuators, ``(n_joints,)`` each, in
#: ``arm.joint_names`` order (kp [N m/rad], damping [N m s/rad], armature [kg m^2], force limit [N m]).
Servos = Actuators


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm loaded from a URDF and an arm YAML (:func:`p2popt.arms.load_arm`).

    Attributes:
        name: ``xarm7`` or the YAML's ``name``.
        urdf_path: the URDF.
        model: fixed-base Pinocchio model (universe = base link), ``nq = len(joint_names)``.
        base_link: the link bolted to the world.
        flange_link: the tool flange link (a hand mounts there).
        joint_names: the arm joints, base to flange (Pinocchio's order).
        home: ``(n,)`` home posture [rad].
        velocity_limit: ``(n,)`` largest joint speed [rad/s].
        servos: the joints' position servos (:class:`~p2popt.hands.model.Actuators`, ``arm.joint_names`` order).
        shapes: capsule collision shapes (frame ids index ``model.frames``).
        reach_origin: the frame the reach is measured from (fixed relative to the base).
        reach: how far the flange can get from ``reach_origin`` [m].
        mount: default ``flange_T_wrist`` ``(4, 4)`` of a mounted hand.
        source: what the arm was loaded from.
    """

    name: str
    urdf_path: Path
    model: pin.Model
    base_link: str
    flange_link: str
    joint_names: tuple[str, ...]
    home: np.ndarray
    velocity_limit: np.ndarray
    servos: Actuators
    shapes: tuple[CollisionShape, ...]
    reach_origin: str
    reach: float
    mount: np.ndarray
    source: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def nq(self) -> int:
        """Number of arm joints."""
        return int(self.model.nq)

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits ``(n,)`` [rad]."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits ``(n,)`` [rad]."""
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of ``name`` in ``arm.model``."""
        if not self.model.existFrame(name):
            raise BadInputError(f"arm {self.name} has no frame {name!r}")
        return int(self.model.getFrameId(name))

    def frame_poses(self, q_arm: np.ndarray, world_T_base: np.ndarray | None = None) -> list[np.ndarray]:
        """World poses ``(4, 4)`` of every frame of ``arm.model`` (Pinocchio forward kinematics)."""
        q_arm = self.check_q(q_arm)
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q_arm)
        B = np.eye(4) if world_T_base is None else np.asarray(world_T_base, dtype=float)
        return [B @ np.asarray(d.homogeneous) for d in data.oMf]

    def flange_pose(self, q_arm: np.ndarray, world_T_base: np.ndarray | None = None) -> np.ndarray:
        """World pose ``(4, 4)`` of the flange."""
        return self.frame_poses(q_arm, world_T_base)[self.frame_id(self.flange_link)]

    def reach_point(self, world_T_base: np.ndarray | None = None) -> np.ndarray:
        """World position ``(3,)`` of the reach origin (the shoulder) [m]."""
        return self.frame_poses(self.home, world_T_base)[self.frame_id(self.reach_origin)][:3, 3]

    def check_q(self, q_arm: np.ndarray) -> np.ndarray:
        """``q_arm`` as a float array of the right size (raises :class:`BadInputError` otherwise)."""
        q = np.asarray(q_arm, dtype=float).reshape(-1)
        if q.shape[0] != self.nq:
            raise BadInputError(f"arm {self.name} has {self.nq} joints, got {q.shape[0]} values")
        return q

    def describe(self) -> dict:
        """A JSON-friendly summary."""
        return {
            "name": self.name,
            "source": self.source or str(self.urdf_path),
            "base_link": self.base_link,
            "flange_link": self.flange_link,
            "joint_names": list(self.joint_names),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "velocity_limit": self.velocity_limit.tolist(),
            "home": self.home.tolist(),
            "reach": {"origin": self.reach_origin, "distance": self.reach},
            "servos": self.servos.to_dict(),
        }


def pose_from_xyz_rpy(xyz, rpy) -> np.ndarray:
    """Homogeneous ``(4, 4)`` pose from a translation [m] and URDF roll-pitch-yaw [rad] (``R = Rz Ry Rx``)."""
    xyz = np.asarray(xyz, dtype=float).reshape(3)
    rpy = np.asarray(rpy, dtype=float).reshape(3)
    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    T[:3, 3] = xyz
    return T


def base_pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """``world_T_base`` ``(4, 4)`` of an arm standing upright at ``(x, y, z)`` [m], turned by ``yaw`` [rad]."""
    return pose_from_xyz_rpy((x, y, z), (0.0, 0.0, yaw))


__all__ = ["Arm", "Servos", "base_pose", "pose_from_xyz_rpy"]
