"""Hand model: a Pinocchio model with a floating wrist, fingers, pads and collision shapes.

Conventions:
    * ``hand.model`` has a free-flyer root joint (``root_joint``) followed by the finger joints.
      Its configuration is ``q_model = [t (3), quat xyzw (4), q_fingers (hand.nq_fingers)]``
      (Pinocchio's order, quaternion **xyzw**). p2popt's public records carry the wrist pose as a
      position and a **wxyz** quaternion and the finger joints separately.
    * Mimic joints are kept as mimic joints: ``q_fingers`` holds only the actuated joints.
    * All lengths are metres, all angles radians.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh

from p2popt.errors import BadInputError, FrameNotFoundError

FINGER_ORDER = ("thumb", "index", "middle", "ring", "little")


@dataclass(frozen=True, eq=False)
class Finger:
    """One finger of a hand.

    Attributes:
        name: ``thumb``, ``index``, ``middle``, ``ring`` or ``little``.
        tip_link: name of the link (frame) that carries the pad.
        tip_frame_id: Pinocchio frame index of ``tip_link``.
        joints: actuated joint names of this finger, base to tip.
        q_indices: indices of those joints in ``q_fingers``, shape ``(n_joints,)``.
        pads: contact candidates on the pad, ``(k, 3)`` metres in the ``tip_link`` frame; row 0 is
            the primary contact (the classic pinch point).
        pad_normals: outward unit normals of the pad surface at ``pads``, ``(k, 3)``.
    """

    name: str
    tip_link: str
    tip_frame_id: int
    joints: tuple[str, ...]
    q_indices: np.ndarray
    pads: np.ndarray
    pad_normals: np.ndarray


@dataclass(frozen=True, eq=False)
class CollisionShape:
    """A convex collision shape rigidly attached to a hand link.

    Attributes:
        name: geometry name from the URDF.
        link: name of the frame the shape is attached to.
        frame_id: Pinocchio frame index of ``link``.
        link_T_shape: ``(4, 4)`` placement of the shape in the link frame.
        kind: ``box``, ``sphere``, ``cylinder``, ``capsule`` or ``convex``.
        size: kind-specific sizes in metres: box full extents ``(3,)``, sphere ``(r,)``,
            cylinder/capsule ``(r, length)``, convex ``()``.
        vertices: ``(m, 3)`` vertices of the shape in the **shape** frame (exact for boxes and convex
            meshes, a fine polyhedral sampling for round shapes); used for visualisation, simulation
            and support-point queries.
        faces: ``(f, 3)`` triangles of the convex hull of ``vertices``.
        finger: finger that moves the shape (``thumb``, ``index``, ...) or ``palm``.
    """

    name: str
    link: str
    frame_id: int
    link_T_shape: np.ndarray
    kind: str
    size: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    finger: str

    @classmethod
    def from_geometry(
        cls, model: pin.Model, go: pin.GeometryObject, finger: str, kind: str, size: Sequence[float],
        vertices: np.ndarray,
    ) -> CollisionShape:
        """The shape of Pinocchio geometry object ``go`` on ``model``: placed in its parent frame, with
        the convex hull of ``vertices`` (``(m, 3)``, shape frame) and the given ``kind`` and ``size``.
        """
        from p2popt.hands.hulls import convex_hull

        frame = model.frames[go.parentFrame]
        hull_vertices, hull_faces = convex_hull(vertices)  # trimesh's hull, cached on disk
        return cls(
            name=go.name,
            link=frame.name,
            frame_id=int(go.parentFrame),
            link_T_shape=np.asarray((frame.placement.inverse() * go.placement).homogeneous),
            kind=kind,
            size=np.asarray(size, dtype=float),
            vertices=hull_vertices,
            faces=hull_faces,
            finger=finger,
        )

    def trimesh(self, frame: str = "link") -> trimesh.Trimesh:
        """Convex hull mesh of the shape in the ``link`` (default) or ``shape`` frame."""
        mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        if frame == "link":
            mesh.apply_transform(self.link_T_shape)
        elif frame != "shape":
            raise BadInputError(f"frame must be 'link' or 'shape', not {frame!r}")
        return mesh

    def vertices_in_link(self) -> np.ndarray:
        """Vertices ``(m, 3)`` in the link frame."""
        return self.vertices @ self.link_T_shape[:3, :3].T + self.link_T_shape[:3, 3]


@dataclass(frozen=True, eq=False)
class Actuators:
    """Position-controlled joint drives of a hand, per actuated joint in ``hand.joint_names`` order (an arm's
    servos are the same record, per arm joint: :attr:`p2popt.arms.Arm.servos`).

    Read from the hand YAML's ``actuators`` block (each value a scalar for every joint or a
    ``{joint_name: value}`` map; joints not in a map keep the default), see :data:`DEFAULT_ACTUATORS`.

    Attributes:
        kp: ``(nq_fingers,)`` position gain [N m/rad; N/m for prismatic joints].
        damping: ``(nq_fingers,)`` joint viscous damping [N m s/rad; N s/m].
        armature: ``(nq_fingers,)`` reflected rotor inertia [kg m^2; kg].
        force_limit: ``(nq_fingers,)`` largest actuator torque [N m; N] (``inf``: unlimited).
        source: where the numbers come from.
    """

    kp: np.ndarray
    damping: np.ndarray
    armature: np.ndarray
    force_limit: np.ndarray
    source: str = ""

    def to_dict(self) -> dict:
        """JSON-ready form (``inf`` becomes ``None``)."""
        return {
            "kp": self.kp.tolist(),
            "damping": self.damping.tolist(),
            "armature": self.armature.tolist(),
            "force_limit": [float(v) if np.isfinite(v) else None for v in self.force_limit],
            "source": self.source,
        }


#: Values of a hand YAML without an ``actuators`` block (or a key missing from it): DexGraspBench's
#: position gains (5 N m/rad; 500 N/m for slides, i.e. 5 N m/rad at a 0.1 m lever arm), MuJoCo
#: Menagerie's joint damping (0.1), no armature, the URDF ``effort`` as force limit.
DEFAULT_ACTUATORS = {
    "kp": 5.0,
    "kp_prismatic": 500.0,
    "damping": 0.1,
    "armature": 0.0,
    "force_limit": None,
    "source": "p2popt defaults (DexGraspBench kp, Menagerie damping, no armature, URDF effort limits)",
}


@dataclass(frozen=True, eq=False)
class Hand:
    """A multi-fingered hand with a floating wrist.

    Build one with :func:`p2popt.hands.load_hand`. Instances are immutable; the Pinocchio model is
    shared, so do not modify ``hand.model`` in place.

    Attributes:
        name: ``xhand``, ``inspire``, ``allegro`` or the stem of a user URDF.
        urdf_path: the URDF the model was built from.
        package_dirs: folders used to resolve mesh URIs.
        model: Pinocchio model, free-flyer root + finger joints (mimic joints collapsed).
        wrist_frame: name of the wrist (root) link (on an arm: the hand's wrist link; the root is the base).
        fingers: fingers by name, thumb and index first.
        shapes: collision shapes of all links.
        postures: named finger configurations ``(nq_fingers,)``: ``open``, ``pinch``, ``tucked``.
        source: what the hand was loaded from (built-in name or model path).
        extra: free-form annotations (the configuration mapping, design data).
        mjcf_path: for a hand given as MJCF, that file (``urdf_path`` is then MuJoCo's model
            rewritten as URDF, see :mod:`p2popt.hands.mjcf`; the simulator uses the MJCF itself).
        actuators: the joints' position drives (gains, damping, armature, force limits).
    """

    name: str
    urdf_path: Path
    package_dirs: tuple[Path, ...]
    model: pin.Model
    wrist_frame: str
    fingers: dict[str, Finger]
    shapes: tuple[CollisionShape, ...]
    postures: dict[str, np.ndarray]
    source: str = ""
    extra: dict = field(default_factory=dict)
    actuators: Actuators | None = None
    mjcf_path: Path | None = None
    arm_q_indices: tuple[int, ...] = ()

    # ------------------------------------------------------------------ sizes and names
    @cached_property
    def nq_fingers(self) -> int:
        """Number of actuated finger joints (the free-flyer root excluded; read once: the model is not changed
        after loading).
        """
        return self.model.nq - 7

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """Actuated finger joint names in ``q_fingers`` order (Pinocchio's order)."""
        names = []
        for jid in range(2, self.model.njoints):
            if self.model.nqs[jid] > 0 and not _is_mimic(self.model.joints[jid]):
                names.append(self.model.names[jid])
        if len(names) != self.nq_fingers:
            raise BadInputError(f"hand {self.name}: {len(names)} actuated joints but nq_fingers = {self.nq_fingers}")
        return tuple(names)

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits of ``q_fingers`` [rad or m], ``(nq_fingers,)``."""
        return np.asarray(self.model.lowerPositionLimit[7:], dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits of ``q_fingers`` [rad or m], ``(nq_fingers,)``."""
        return np.asarray(self.model.upperPositionLimit[7:], dtype=float).copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        """Joint velocity limits of ``q_fingers`` [rad/s], ``(nq_fingers,)``."""
        return np.asarray(self.model.velocityLimit[6:], dtype=float).copy()

    @property
    def thumb(self) -> Finger:
        """The thumb."""
        return self.fingers["thumb"]

    @property
    def index(self) -> Finger:
        """The index finger."""
        return self.fingers["index"]

    def others(self) -> list[Finger]:
        """Fingers other than thumb and index."""
        return [f for n, f in self.fingers.items() if n not in ("thumb", "index")]

    def group_indices(self, group: str) -> np.ndarray:
        """Indices into ``q_fingers`` of a finger group.

        Args:
            group: ``thumb``, ``index``, ``others`` (all remaining fingers) or a finger name.
        """
        if group == "others":
            idx = [i for f in self.others() for i in f.q_indices]
            return np.asarray(sorted(idx), dtype=int)
        if group not in self.fingers:
            raise BadInputError(f"unknown finger group '{group}'; valid: others, {', '.join(self.fingers)}")
        return np.asarray(self.fingers[group].q_indices, dtype=int)

    def frame_id(self, name: str) -> int:
        """Pinocchio frame id of ``name`` (raises :class:`FrameNotFoundError` listing valid names)."""
        if not self.model.existFrame(name):
            raise FrameNotFoundError(name, [f.name for f in self.model.frames], "frame")
        return self.model.getFrameId(name)

    def posture(self, name: str) -> np.ndarray:
        """A named finger posture ``(nq_fingers,)`` (copy)."""
        if name not in self.postures:
            raise BadInputError(f"unknown posture '{name}'; valid: {', '.join(self.postures)}")
        return self.postures[name].copy()

    def clip(self, q_fingers: np.ndarray) -> np.ndarray:
        """Clip finger joints into their limits."""
        return np.clip(np.asarray(q_fingers, dtype=float), self.lower, self.upper)

    # ------------------------------------------------------------------ configurations
    def q_model(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> np.ndarray:
        """Pinocchio configuration from a wrist pose and finger joints.

        Args:
            world_T_wrist: ``(4, 4)`` homogeneous wrist pose in the world.
            q_fingers: ``(nq_fingers,)`` finger joints.

        Returns:
            ``(model.nq,)`` configuration ``[t, quat_xyzw, q_fingers]``.
        """
        q_fingers = np.asarray(q_fingers, dtype=float).reshape(-1)
        if q_fingers.shape[0] != self.nq_fingers:
            raise BadInputError(
                f"hand {self.name} has {self.nq_fingers} finger joints, got {q_fingers.shape[0]} values"
            )
        world_T_wrist = np.asarray(world_T_wrist, dtype=float)
        # the last rotation's quaternion is kept (a start's closing and a round's snap ask for one wrist pose
        # many times): the same coefficients, without Pinocchio's conversion again
        key = world_T_wrist[:3, :3].tobytes()
        last = self.__dict__.get("_last_quat")
        if last is not None and last[0] == key:
            coeffs = last[1]
        else:
            quat = pin.Quaternion(world_T_wrist[:3, :3].copy())
            quat.normalize()
            coeffs = quat.coeffs().copy()
            object.__setattr__(self, "_last_quat", (key, coeffs))
        return np.concatenate([world_T_wrist[:3, 3], coeffs, q_fingers])

    def frame_poses(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> list[np.ndarray]:
        """Numeric world poses ``(4, 4)`` of every model frame (Pinocchio forward kinematics)."""
        data = self._fk_data
        pin.framesForwardKinematics(self.model, data, self.q_model(world_T_wrist, q_fingers))
        # tolist() hands the placements over in one call (indexing the vector costs ~5 us per frame)
        return [d.homogeneous for d in data.oMf.tolist()]

    def frame_poses_view(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> Sequence[np.ndarray]:
        """Like :meth:`frame_poses`, but each pose ``(4, 4)`` is read when indexed: cheaper when a few
        frames are needed. Valid until this hand's next kinematics call (it reads the shared data).
        """
        data = self._fk_data
        pin.framesForwardKinematics(self.model, data, self.q_model(world_T_wrist, q_fingers))
        return _PoseView(data.oMf)

    def frame_pose(
        self, world_T_wrist: np.ndarray, q_fingers: np.ndarray, frame_id: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """World rotation ``(3, 3)`` and position ``(3,)`` [m] of one model frame (forward kinematics
        of the joints only, then that frame).
        """
        data = self._fk_data
        pin.forwardKinematics(self.model, data, self.q_model(world_T_wrist, q_fingers))
        M = pin.updateFramePlacement(self.model, data, int(frame_id))
        return M.rotation.copy(), M.translation.copy()

    @cached_property
    def _fk_data(self) -> pin.Data:
        """The Pinocchio data of :meth:`frame_poses`, made once per hand (``createData`` costs ~0.2 ms,
        as much as the kinematics it serves); the poses returned are copies.
        """
        return self.model.createData()

    def pad_points_world(
        self, world_T_wrist: np.ndarray, q_fingers: np.ndarray, finger: str, pads: Sequence[int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """World positions ``(k, 3)`` and outward normals ``(k, 3)`` of a finger's pad candidates."""
        f = self.fingers[finger]
        poses = self.frame_poses(world_T_wrist, q_fingers)
        T = poses[f.tip_frame_id]
        sel = slice(None) if pads is None else list(pads)
        pts = f.pads[sel] @ T[:3, :3].T + T[:3, 3]
        nrm = f.pad_normals[sel] @ T[:3, :3].T
        return pts, nrm

    def shapes_of(self, fingers: Sequence[str]) -> list[int]:
        """Indices into ``shapes`` of the shapes moved by the given fingers (``palm`` allowed)."""
        return [i for i, s in enumerate(self.shapes) if s.finger in fingers]

    def describe(self) -> dict:
        """A JSON-friendly summary (name, source, joints, limits, fingers)."""
        return {
            "name": self.name,
            "source": self.source or str(self.urdf_path),
            "joint_names": list(self.joint_names),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "fingers": {n: {"tip_link": f.tip_link, "joints": list(f.joints)} for n, f in self.fingers.items()},
        }


def _is_mimic(joint: pin.JointModel) -> bool:
    return "Mimic" in joint.shortname()


class _PoseView(Sequence):
    """Homogeneous poses ``(4, 4)`` of Pinocchio placements, converted when indexed (the placements' list,
    references into the data, taken at the first index: one call instead of ~5 us per indexed frame).
    """

    __slots__ = ("_placements", "_list")

    def __init__(self, placements) -> None:
        self._placements = placements
        self._list = None

    def __len__(self) -> int:
        return len(self._placements)

    def __getitem__(self, i):
        items = self._list
        if items is None:
            items = self._list = self._placements.tolist()
        return items[i].homogeneous

