"""A hand mounted on an arm: one Pinocchio model (arm joints, then hand joints) and its views.

``mount_hand(arm, hand, world_T_base, flange_T_wrist)`` attaches the hand's root (wrist) link to the
arm's flange by the fixed transform ``flange_T_wrist`` and returns an :class:`ArmHand` with

* ``model``: the fixed-base Pinocchio model (universe = the arm's base link), ``nq = n_arm + n_hand``
  (19 for xArm7 + XHand), configuration ``q = [q_arm, q_hand]`` (``q_hand`` in the hand's
  ``joint_names`` order); ``kinematics`` is its CasADi forward kinematics
  (:class:`p2popt.kinematics.CasadiKinematics`, the same generator as the hands');
* ``robot``: the same tree behind a free-flyer root placed at ``world_T_base``, as a
  :class:`~p2popt.hands.model.Hand` whose ``q_fingers`` is ``[q_arm, q_hand]``, whose collision shapes
  are the arm's capsules followed by the hand's, and whose ``arm_q_indices`` name the arm joints: the
  grasp problems take it as they take a hand, with the arm joints as decision variables and the root
  (the base) fixed.

Mount convention (default, the arm YAML's ``mount``): identity, i.e. the hand's wrist frame coincides
with the flange frame: for XHand its z axis (wrist to fingers) points out of the flange along the
flange's z and its palm normal (+x of the wrist frame) along the flange's x.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import pinocchio as pin

from p2popt.arms.model import Arm
from p2popt.errors import BadInputError, HandError
from p2popt.hands.model import Actuators, Hand
from p2popt.kinematics import CasadiKinematics


def _hand_fixed_model(hand: Hand) -> tuple[pin.Model, np.ndarray]:
    """The hand's fixed-base model and ``universe_T_wrist`` ``(4, 4)`` (identity when the wrist is the root)."""
    try:
        model = pin.buildModelFromUrdf(str(hand.urdf_path), True)
    except (RuntimeError, ValueError) as exc:
        raise HandError(f"cannot rebuild hand '{hand.name}' from '{hand.urdf_path}': {exc}") from exc
    if not model.existFrame(hand.wrist_frame):
        raise HandError(f"hand '{hand.name}': wrist frame '{hand.wrist_frame}' not in its URDF")
    fr = model.frames[model.getFrameId(hand.wrist_frame)]
    if fr.parentJoint != 0:
        raise HandError(f"hand '{hand.name}': the wrist frame '{hand.wrist_frame}' must be the URDF's root link")
    return model, np.asarray(fr.placement.homogeneous)


def _combined(arm: Arm, hand: Hand, mount: np.ndarray, free_flyer: bool) -> pin.Model:
    hand_model, u_T_wrist = _hand_fixed_model(hand)
    if free_flyer:
        arm_model = pin.buildModelFromUrdf(str(arm.urdf_path), pin.JointModelFreeFlyer())
    else:
        arm_model = arm.model
    flange = arm_model.getFrameId(arm.flange_link)
    aMb = pin.SE3(mount @ np.linalg.inv(u_T_wrist))
    model = pin.appendModel(arm_model, hand_model, flange, aMb)
    model.name = f"{arm.name}+{hand.name}"
    return model


@dataclass(frozen=True, eq=False)
class ArmHand:
    """A hand on an arm (see the module docstring).

    Attributes:
        arm: the arm.
        hand: the free-floating hand (the view every hand-level tool takes).
        mount: ``flange_T_wrist`` ``(4, 4)``.
        world_T_base: the arm base's world pose ``(4, 4)``.
        model: fixed-base Pinocchio model, ``q = [q_arm, q_hand]``.
        robot: the mounted hand as a :class:`Hand` (free-flyer root at the base).
    """

    arm: Arm
    hand: Hand
    mount: np.ndarray
    world_T_base: np.ndarray
    model: pin.Model
    robot: Hand

    @property
    def n_arm(self) -> int:
        """Number of arm joints."""
        return self.arm.nq

    @property
    def nq(self) -> int:
        """Joints of the combined model (``n_arm + hand.nq_fingers``)."""
        return int(self.model.nq)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Arm joints then hand joints."""
        return tuple(self.arm.joint_names) + tuple(self.hand.joint_names)

    @property
    def velocity_limit(self) -> np.ndarray:
        """``(nq,)`` joint speed limits [rad/s]: the arm YAML's, then the hand URDF's."""
        return np.concatenate([self.arm.velocity_limit, self.hand.velocity_limit])

    @cached_property
    def kinematics(self) -> CasadiKinematics:
        """CasADi forward kinematics of :attr:`model` (base frame)."""
        return CasadiKinematics(self.model)

    def q(self, q_arm: np.ndarray, q_hand: np.ndarray) -> np.ndarray:
        """``[q_arm, q_hand]`` ``(nq,)``."""
        q_hand = np.asarray(q_hand, dtype=float).reshape(-1)
        if q_hand.shape[0] != self.hand.nq_fingers:
            raise BadInputError(f"hand {self.hand.name} has {self.hand.nq_fingers} joints, got {q_hand.shape[0]}")
        return np.concatenate([self.arm.check_q(q_arm), q_hand])

    def split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q_arm, q_hand)`` of a combined configuration."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape[0] != self.nq:
            raise BadInputError(f"{self.model.name} has {self.nq} joints, got {q.shape[0]} values")
        return q[: self.n_arm].copy(), q[self.n_arm :].copy()

    def wrist_pose(self, q_arm: np.ndarray) -> np.ndarray:
        """World pose ``(4, 4)`` of the hand's wrist for arm joints ``q_arm``: ``world_T_flange @ mount``."""
        return self.arm.flange_pose(q_arm, self.world_T_base) @ self.mount

    def frame_poses(self, q: np.ndarray) -> list[np.ndarray]:
        """World poses ``(4, 4)`` of every frame of :attr:`robot` at combined joints ``q``."""
        return self.robot.frame_poses(self.world_T_base, q)

    def ik(
        self,
        world_T_wrist: np.ndarray,
        q0: np.ndarray | None = None,
        iters: int = 200,
        tol: float = 1e-9,
        seeds: int = 6,
        local: bool = False,
    ) -> tuple[np.ndarray, float, float]:
        """Arm joints placing the wrist at ``world_T_wrist`` (damped least squares, within the limits).

        Each seed (``q0``, the home posture, then home with joint 1 turned toward the target and
        ``seeds - 2`` deterministic perturbations) runs Gauss-Newton steps on the flange's SE(3) log
        error with a pull toward the home posture in the null space; the seed with the smallest error
        (then the one nearest to home) wins. ``local=True`` (a continuation along a path) starts from
        ``q0`` only and pulls toward ``q0`` in the null space, so consecutive poses get nearby joints.

        Returns:
            ``(q_arm (n,), position error [m], rotation error [rad])``.
        """
        arm = self.arm
        target = np.linalg.inv(self.world_T_base) @ np.asarray(world_T_wrist, dtype=float) @ np.linalg.inv(self.mount)
        oMdes = pin.SE3(target)
        model, data = arm.model, arm.model.createData()
        fid = arm.frame_id(arm.flange_link)
        lo, hi = arm.lower, arm.upper
        yaw = float(np.arctan2(target[1, 3], target[0, 3]))
        starts = [] if q0 is None else [arm.check_q(q0)]
        rest = arm.home if not (local and q0 is not None) else starts[0]
        h = arm.home.copy()
        starts.append(h)
        h1 = h.copy()
        h1[0] = yaw
        starts.append(h1)
        rng = np.random.default_rng(0)
        while len(starts) < seeds + (q0 is not None):
            starts.append(np.clip(h1 + rng.normal(0.0, 0.6, arm.nq), lo, hi))
        if local and q0 is not None:
            starts = starts[:1]
        best = None
        for q in starts:
            q = np.clip(q.copy(), lo, hi)
            for _ in range(iters):
                pin.framesForwardKinematics(model, data, q)
                err = pin.log6(data.oMf[fid].actInv(oMdes)).vector  # in the flange frame
                if err @ err < tol**2:
                    break
                J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
                lam = 1e-8 + 1e-3 * float(err @ err)
                JJt = J @ J.T + lam * np.eye(6)
                dq = J.T @ np.linalg.solve(JJt, err)
                N = np.eye(arm.nq) - J.T @ np.linalg.solve(JJt, J)
                dq += N @ (0.05 * (rest - q))
                q = np.clip(q + dq, lo, hi)
            pin.framesForwardKinematics(model, data, q)
            M = data.oMf[fid].actInv(oMdes)
            pe, re = float(np.linalg.norm(M.translation)), float(np.linalg.norm(pin.log3(M.rotation)))
            key = (round(pe + 0.1 * re, 6), float(np.linalg.norm(q - rest)))
            if best is None or key < best[0]:
                best = (key, q, pe, re)
        return best[1], best[2], best[3]

    def shoulder_distance(self, points: np.ndarray) -> float:
        """Smallest distance [m] from the arm's reach origin (shoulder) to ``points`` ``(k, 3)``."""
        c = self.arm.reach_point(self.world_T_base)
        return float(np.min(np.linalg.norm(np.asarray(points, dtype=float).reshape(-1, 3) - c, axis=1)))

    @cached_property
    def hand_reach(self) -> float:
        """Largest distance [m] from the flange to a thumb or index pad over the hand's postures."""
        best = 0.0
        for q in self.hand.postures.values():
            for f in ("thumb", "index"):
                pts, _ = self.hand.pad_points_world(self.mount, q, f)
                best = max(best, float(np.max(np.linalg.norm(pts, axis=1))))
        return best

    def unreachable(self, points: np.ndarray) -> str:
        """Why the thumb and index cannot touch any of ``points`` ``(k, 3)`` [m], or ``""``.

        The flange stays within ``arm.reach`` of the shoulder, the pads within :attr:`hand_reach`
        of the flange.
        """
        d = self.shoulder_distance(points)
        limit = self.arm.reach + self.hand_reach
        if d > limit:
            return (
                f"object out of reach: its nearest point is {d:.3f} m from the {self.arm.name} shoulder "
                f"({self.arm.reach_origin}), but the arm reaches {self.arm.reach:.2f} m and the "
                f"{self.hand.name} pads {self.hand_reach:.3f} m beyond the flange ({limit:.3f} m in all)"
            )
        return ""

    def describe(self) -> dict:
        """The result JSON's ``arm`` block (names, base pose, mount)."""
        return {
            "name": self.arm.name,
            "source": self.arm.source or str(self.arm.urdf_path),
            "joint_names": list(self.arm.joint_names),
            "world_T_base": np.asarray(self.world_T_base).tolist(),
            "flange_T_wrist": np.asarray(self.mount).tolist(),
            "flange_link": self.arm.flange_link,
            "base_link": self.arm.base_link,
            "velocity_limit": self.arm.velocity_limit.tolist(),
            "home": self.arm.home.tolist(),
        }


def mount_hand(
    arm: Arm, hand: Hand, world_T_base: np.ndarray | None = None, flange_T_wrist: np.ndarray | None = None
) -> ArmHand:
    """Mount ``hand`` on ``arm`` (see the module docstring).

    Args:
        arm: the arm.
        hand: a free-floating hand whose wrist frame is its URDF's root link.
        world_T_base: the base's world pose ``(4, 4)`` (default identity).
        flange_T_wrist: the mount ``(4, 4)`` (default: the arm YAML's ``mount``).

    Raises:
        HandError: the hand cannot be rebuilt without its free-flyer, or its wrist is not its root.
    """
    if hand.arm_q_indices:
        raise BadInputError(f"hand {hand.name} is already mounted on an arm")
    mount = np.asarray(arm.mount if flange_T_wrist is None else flange_T_wrist, dtype=float)
    base = np.eye(4) if world_T_base is None else np.asarray(world_T_base, dtype=float)
    for name, T in (("flange_T_wrist", mount), ("world_T_base", base)):
        rigid = T.shape == (4, 4) and np.all(np.isfinite(T))
        if not rigid or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise BadInputError(f"{name} must be a (4, 4) rigid transform")
    model = _combined(arm, hand, mount, free_flyer=False)
    ff = _combined(arm, hand, mount, free_flyer=True)
    na = arm.nq
    names = [ff.names[j] for j in range(2, ff.njoints)]
    if names[:na] != list(arm.joint_names) or tuple(names[na:]) != tuple(
        n for n in names[na:] if n in hand.joint_names
    ):
        raise HandError(f"mounting {hand.name} on {arm.name}: unexpected joint order {names}")

    def fid(link: str) -> int:
        return int(ff.getFrameId(link))

    shapes = [replace(s, frame_id=fid(s.link)) for s in arm.shapes]
    shapes += [replace(s, frame_id=fid(s.link)) for s in hand.shapes]
    fingers = {
        n: replace(f, tip_frame_id=fid(f.tip_link), q_indices=np.asarray(f.q_indices, dtype=int) + na)
        for n, f in hand.fingers.items()
    }
    postures = {n: np.concatenate([arm.home, q]) for n, q in hand.postures.items()}
    act = hand.actuators
    actuators = None
    if act is not None:
        s = arm.servos
        actuators = Actuators(
            kp=np.concatenate([s.kp, act.kp]),
            damping=np.concatenate([s.damping, act.damping]),
            armature=np.concatenate([s.armature, act.armature]),
            force_limit=np.concatenate([s.force_limit, act.force_limit]),
            source=f"{arm.name}: {s.source}; {hand.name}: {act.source}",
        )
    robot = Hand(
        name=f"{arm.name}+{hand.name}",
        urdf_path=hand.urdf_path,
        package_dirs=hand.package_dirs,
        model=ff,
        wrist_frame=hand.wrist_frame,
        fingers=fingers,
        shapes=tuple(shapes),
        postures=postures,
        source=f"{arm.source or arm.name}+{hand.source or hand.name}",
        extra={"config": hand.extra.get("config", {}), "arm": arm.name, "hand": hand.name},
        actuators=actuators,
        arm_q_indices=tuple(range(na)),
    )
    if tuple(robot.joint_names) != tuple(arm.joint_names) + tuple(hand.joint_names):
        raise HandError(f"mounting {hand.name} on {arm.name}: joint order {robot.joint_names} is not arm + hand")
    return ArmHand(arm=arm, hand=hand, mount=mount, world_T_base=base, model=model, robot=robot)


def arm_hand_from_record(record: dict | None, hand: Hand) -> ArmHand:
    """Rebuild a mounted hand from a result's ``extra["arm"]`` block (:meth:`ArmHand.describe`).

    Raises:
        BadInputError: no or a malformed arm block.
    """
    from p2popt.arms.loader import load_arm

    if not record:
        raise BadInputError("the result has no arm (solve with --arm)")
    try:
        src = record.get("source") or record["name"]
        base = np.asarray(record["world_T_base"], dtype=float)
        mount = np.asarray(record["flange_T_wrist"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise BadInputError(f"the result's arm record is malformed: {exc}") from exc
    return mount_hand(load_arm(src), hand, base, mount)


__all__ = ["ArmHand", "arm_hand_from_record", "mount_hand"]
