"""Export grasps to the public DexGraspBench evaluator's grasp files.

DexGraspBench (the BODex benchmark, MuJoCo) reads one ``.npy`` file per grasp holding a pickled dict:

* ``obj_path``: a processed object folder (``info/simplified.json`` with ``mass``, ``density`` and
  ``scale``; ``urdf/meshes/*.obj`` convex collision pieces), ``obj_scale`` (float) and ``obj_pose``
  ``(7,)`` (position [m], quaternion **wxyz**);
* ``pregrasp_qpos``, ``grasp_qpos``, ``squeeze_qpos``: hand ``qpos`` ``(7 + n,)``, the hand root pose
  (position, quaternion wxyz) followed by the finger joints in its model's order.

:func:`export_dexgraspbench` writes these files for a result's grasps, using exactly the motion that
``p2popt validate`` simulates (:func:`p2popt.sim.motion.motion_from_grasp`), so the two simulators
judge the same commands. Objects that are not already DexGraspBench folders are written as one:
the convex pieces p2popt's simulator uses (:func:`p2popt.sim.scene.object_pieces`), in a frame at
the object's centroid with the world's axes -- the same body frame as p2popt's scene -- with
``mass = volume`` at ``density = scale = 1`` so that the evaluator's own mass rule gives its object
mass (100 g). An object loaded from a DexGraspBench folder's ``mesh/*.obj`` is referenced in place
(its own pieces, its ``obj_scale``, ``obj_pose = world_T_source``).

Hand mapping (:data:`DEXGRASPBENCH_HANDS`): DexGraspBench's Allegro is MuJoCo Menagerie's
``wonik_allegro``, whose ``palm`` body sits in the hand root with the quaternion ``(0, 1, 0, 1)/sqrt 2``
(wxyz). So the root pose is p2popt's wrist (``palm_link``) pose with its rotation multiplied on the
right by the inverse of that quaternion, position unchanged; ``joint_k.0`` (k = 0..15) map in order
to ``ffj0-3, mfj0-3, rfj0-3, thj0-3``.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import trimesh

from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject
from p2popt.results import Grasp, SolveResult, quat_wxyz_from_matrix
from p2popt.sim.motion import GraspMotion, Waypoint, motion_from_grasp
from p2popt.sim.params import DEFAULT_MASS, SceneParams

__all__ = [
    "DEXGRASPBENCH_HANDS",
    "DexGraspBenchHand",
    "ExportSummary",
    "dexgraspbench_qpos",
    "export_dexgraspbench",
    "palm_pose_from_qpos",
    "quat_multiply",
]


@dataclass(frozen=True)
class DexGraspBenchHand:
    """How a p2popt hand maps onto a DexGraspBench hand model.

    Attributes:
        name: DexGraspBench's hand configuration name (``hand=<name>`` on its command line).
        joints: p2popt joint names in the order of DexGraspBench's finger ``qpos``.
        dgb_joints: DexGraspBench's joint names, same order (documentation and checks).
        root_T_wrist_quat: ``(4,)`` wxyz rotation of p2popt's wrist link in DexGraspBench's hand root
            (its root pose is the wrist pose times the inverse of this rotation).
        tip_links: p2popt tip links whose origins are DexGraspBench's fingertip points, by its finger
            prefix.
    """

    name: str
    joints: tuple[str, ...]
    dgb_joints: tuple[str, ...]
    root_T_wrist_quat: tuple[float, float, float, float]
    tip_links: dict[str, str] = field(default_factory=dict)


_S = 1.0 / math.sqrt(2.0)

#: p2popt hands that DexGraspBench also ships, by p2popt hand name.
DEXGRASPBENCH_HANDS: dict[str, DexGraspBenchHand] = {
    "allegro": DexGraspBenchHand(
        name="allegro",
        joints=tuple(f"joint_{k}.0" for k in range(16)),
        dgb_joints=tuple(f"{f}j{i}" for f in ("ff", "mf", "rf", "th") for i in range(4)),
        root_T_wrist_quat=(0.0, _S, 0.0, _S),
        tip_links={"ff": "link_3.0_tip", "mf": "link_7.0_tip", "rf": "link_11.0_tip", "th": "link_15.0_tip"},
    ),
}


def _mapping(hand: Hand) -> DexGraspBenchHand:
    m = DEXGRASPBENCH_HANDS.get(hand.name)
    if m is None:
        raise BadInputError(
            f"DexGraspBench has no model of hand '{hand.name}'; exportable hands are: {', '.join(DEXGRASPBENCH_HANDS)}"
        )
    missing = [j for j in m.joints if j not in hand.joint_names]
    if missing:
        raise BadInputError(f"hand '{hand.name}' lacks the joints {', '.join(missing)} that DexGraspBench's model has")
    return m


# ---------------------------------------------------------------------------------------------- quaternions
def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of two quaternions ``(4,)``, **wxyz**."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def _canonical(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with ``w >= 0`` (and, for ``w = 0``, its first non-zero component positive)."""
    q = np.asarray(q, dtype=float) / np.linalg.norm(q)
    for v in q:
        if abs(v) > 1e-12:
            return q if v > 0 else -q
    return q


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in np.asarray(q) / np.linalg.norm(q))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------------------------------------- qpos
def dexgraspbench_qpos(hand: Hand, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> np.ndarray:
    """DexGraspBench hand ``qpos`` ``(7 + n,)`` of a p2popt configuration.

    ``[p, q_root, q_dgb]``: ``p = world_p_wrist`` [m], ``q_root = q_wrist q_0^-1`` (wxyz, ``w >= 0``) with
    ``q_0`` the wrist link's rotation in DexGraspBench's hand root, then the finger joints [rad] in
    DexGraspBench's order.

    Args:
        hand: a hand DexGraspBench also models (:data:`DEXGRASPBENCH_HANDS`).
        world_T_wrist: ``(4, 4)`` wrist pose.
        q_fingers: ``(nq_fingers,)`` joints in ``hand.joint_names`` order [rad].

    Raises:
        BadInputError: the hand has no DexGraspBench model, or ``q_fingers`` has the wrong length.
    """
    m = _mapping(hand)
    q = np.asarray(q_fingers, dtype=float).reshape(-1)
    if q.shape[0] != hand.nq_fingers:
        raise BadInputError(f"hand {hand.name} has {hand.nq_fingers} finger joints, got {q.shape[0]} values")
    T = np.asarray(world_T_wrist, dtype=float)
    q_wrist = quat_wxyz_from_matrix(T[:3, :3])
    q_root = _canonical(quat_multiply(q_wrist, _conj(np.asarray(m.root_T_wrist_quat))))
    index = {n: i for i, n in enumerate(hand.joint_names)}
    joints = np.array([q[index[j]] for j in m.joints])
    return np.concatenate([T[:3, 3], q_root, joints])


def palm_pose_from_qpos(hand: Hand, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`dexgraspbench_qpos`: ``(world_T_wrist (4, 4), q_fingers (nq_fingers,))``.

    Joints DexGraspBench does not model keep the value 0.
    """
    m = _mapping(hand)
    qpos = np.asarray(qpos, dtype=float).reshape(-1)
    if qpos.shape[0] != 7 + len(m.joints):
        raise BadInputError(f"a DexGraspBench {m.name} qpos has {7 + len(m.joints)} values, got {qpos.shape[0]}")
    T = np.eye(4)
    T[:3, :3] = _quat_to_matrix(quat_multiply(qpos[3:7], np.asarray(m.root_T_wrist_quat)))
    T[:3, 3] = qpos[:3]
    q = np.zeros(hand.nq_fingers)
    index = {n: i for i, n in enumerate(hand.joint_names)}
    for j, v in zip(m.joints, qpos[7:], strict=True):
        q[index[j]] = v
    return T, q


# ---------------------------------------------------------------------------------------------- objects
_DGB_OBJECT_FILES = ("info/simplified.json", "urdf/meshes")


def _dexgraspbench_folder(obj: GraspObject) -> Path | None:
    """The DexGraspBench object folder an object was loaded from (``<folder>/mesh/<file>.obj``), if any."""
    src = Path(str(obj.source))
    if not src.is_file() or src.parent.name != "mesh":
        return None
    folder = src.parent.parent
    if all((folder / f).exists() for f in _DGB_OBJECT_FILES):
        return folder.resolve()
    return None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "object"


def _write_object(obj: GraspObject, pieces: list[trimesh.Trimesh], folder: Path) -> np.ndarray:
    """Write a DexGraspBench object folder from world-frame convex pieces; returns ``obj_pose (7,)``.

    The pieces are stored in a frame at the object's centroid with the world's axes (the body frame of
    p2popt's scene); ``info/simplified.json`` has ``mass`` equal to the pieces' volume at ``density``
    and ``scale`` 1, so DexGraspBench's density rule ``obj_mass / volume`` gives its object mass.
    """
    centre = np.asarray(obj.centroid, dtype=float)
    meshes = folder / "urdf" / "meshes"
    meshes.mkdir(parents=True, exist_ok=True)
    for old in meshes.glob("*.obj"):
        old.unlink()
    volume = 0.0
    for k, piece in enumerate(pieces):
        local = trimesh.Trimesh(np.asarray(piece.vertices) - centre, np.asarray(piece.faces), process=False)
        local.export(meshes / f"convex_piece_{k:03d}.obj")
        volume += float(abs(local.volume))
    if not volume > 0:
        raise BadInputError(f"object '{obj.name}' has no volume to export")
    mesh_dir = folder / "mesh"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    whole = trimesh.Trimesh(np.asarray(obj.mesh.vertices) - centre, np.asarray(obj.mesh.faces), process=False)
    whole.export(mesh_dir / "simplified.obj")
    info_dir = folder / "info"
    info_dir.mkdir(parents=True, exist_ok=True)
    lo, hi = whole.bounds
    info = {
        "gravity_center": [0.0, 0.0, 0.0],
        "obb": (hi - lo).tolist(),
        "scale": 1.0,
        "density": 1.0,
        "mass": volume,
        "source": str(obj.source),
    }
    (info_dir / "simplified.json").write_text(json.dumps(info, indent=1))
    return np.concatenate([centre, [1.0, 0.0, 0.0, 0.0]])


# ---------------------------------------------------------------------------------------------- export
@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_dexgraspbench` wrote.

    Attributes:
        out_dir: the export folder (give it to the evaluator as its grasp folder).
        grasp_dir: the sub-folder holding this result's ``.npy`` files.
        files: written grasp files, in the order of ``starts``.
        starts: start index of each exported grasp.
        obj_path: the object folder the files point to.
        skipped: ``(start, reason)`` of grasps not exported.
    """

    out_dir: Path
    grasp_dir: Path
    files: tuple[Path, ...]
    starts: tuple[int, ...]
    obj_path: Path
    skipped: tuple[tuple[int, str], ...] = ()


def grasp_record(
    hand: Hand,
    grasp: Grasp,
    obj_path: str,
    obj_scale: float,
    obj_pose: np.ndarray,
    params: SceneParams | None = None,
    mass: float | None = None,
    com: np.ndarray | None = None,
    motion: GraspMotion | None = None,
) -> dict:
    """DexGraspBench's grasp dict for one grasp: ``motion`` when given, else the motion p2popt derives (its
    force-aware squeeze for an object of ``mass`` [kg] with centre of mass ``com (3,)`` [m] when both are
    given), mapped to its hand.
    """
    if motion is None:
        motion = motion_from_grasp(hand, grasp, params, mass=mass, protocol="free", com=com)

    def qpos(w: Waypoint) -> np.ndarray:
        return dexgraspbench_qpos(hand, w.world_T_wrist, w.q)

    return {
        "obj_path": str(obj_path),
        "obj_scale": float(obj_scale),
        "obj_pose": np.asarray(obj_pose, dtype=float),
        "pregrasp_qpos": qpos(motion.pregrasp),
        "grasp_qpos": qpos(motion.grasp),
        "squeeze_qpos": qpos(motion.squeeze),
    }


def export_dexgraspbench(
    result: SolveResult,
    hand: Hand,
    obj: GraspObject,
    out_dir: str | os.PathLike,
    params: SceneParams | None = None,
    mass: float = DEFAULT_MASS,
    only_valid: bool = True,
    name: str | None = None,
) -> ExportSummary:
    """Write DexGraspBench grasp files for a result's grasps.

    Layout: ``out_dir/<name>/<start>.npy`` (``name`` defaults to ``<hand>-<problem>-<object>``, the object
    being the DexGraspBench folder's name for an object loaded from one), the
    object folder ``out_dir/objects/<object>/`` (unless the object is a DexGraspBench folder), and
    ``out_dir/<name>/manifest.json`` listing each file's start, p2popt validity and, when the result
    was validated, p2popt's simulated verdict. Run the evaluator with ``grasp_dir=out_dir``.

    Args:
        result: the solve result.
        hand: its hand (a hand DexGraspBench models, :data:`DEXGRASPBENCH_HANDS`).
        obj: its object, as reloaded for the result.
        out_dir: export folder (created).
        params: scene parameters deciding the derived pre-grasp/squeeze (as for ``p2popt validate``).
        only_valid: export only the grasps p2popt calls valid.
        name: sub-folder name for this result's grasps.
        mass: object mass [kg] the squeeze is made for (DexGraspBench's ``task.obj_mass``, 100 g standard);
            the squeeze is the one ``p2popt validate --mass`` simulates in the free protocol.

    Raises:
        BadInputError: a hand DexGraspBench does not model, or nothing to export.
    """
    from p2popt.sim.params import check_protocol
    from p2popt.sim.scene import object_pieces
    from p2popt.sim.validate import GraspSimulator

    _mapping(hand)
    check_protocol("free", mass)
    params = params or SceneParams()
    out = Path(out_dir).resolve()
    grasps = [g for g in result.grasps if g.valid or not only_valid]
    if not grasps:
        raise BadInputError(
            f"the result has no {'valid ' if only_valid else ''}grasps to export"
            + (" (use all grasps to export invalid ones too)" if only_valid and result.grasps else "")
        )
    folder = _dexgraspbench_folder(obj)
    if folder is not None:
        obj_path, obj_scale = folder, float(obj.scale)
        T = np.asarray(obj.world_T_source, dtype=float)
        obj_pose = np.concatenate([T[:3, 3], quat_wxyz_from_matrix(T[:3, :3])])
    else:
        obj_path, obj_scale = out / "objects" / _slug(obj.name), 1.0
        pieces, _ = object_pieces(obj, params.decomposition)
        obj_pose = _write_object(obj, pieces, obj_path)
    # DexGraspBench's folders all hold ``mesh/simplified.obj``: name the grasps by the folder
    label = folder.name if folder is not None else obj.name
    sub = out / _slug(name or f"{hand.name}-{result.problem}-{label}")
    sub.mkdir(parents=True, exist_ok=True)
    for old in sub.glob("*.npy"):
        old.unlink()
    # the motion p2popt's simulator runs, fitted to the evaluator's own hand geometry (power grasps)
    sim = GraspSimulator(hand, obj, "free", mass, replace(params, hand_model="dexgraspbench"))
    com = sim.object_com  # where the simulator's squeeze aims
    files, starts, skipped, manifest = [], [], [], []
    for g in grasps:
        try:
            rec = grasp_record(hand, g, str(obj_path), obj_scale, obj_pose, params, mass, com, sim.motion(g))
        except BadInputError as exc:
            skipped.append((g.start, str(exc)))
            continue
        path = sub / f"{g.start:04d}.npy"
        np.save(path, rec, allow_pickle=True)
        files.append(path)
        starts.append(g.start)
        v = g.validation or {}
        manifest.append(
            {
                "file": path.name,
                "start": g.start,
                "valid": g.valid,
                "p2popt_success": v.get("success"),
                "p2popt_mass": v.get("mass"),
                "p2popt_profile": v.get("profile"),
            }
        )
    doc = {
        "hand": hand.name,
        "dexgraspbench_hand": DEXGRASPBENCH_HANDS[hand.name].name,
        "problem": result.problem,
        "object": obj.name,
        "mass": mass,
        "profile": params.profile,
        "obj_path": str(obj_path),
        "grasps": manifest,
        "skipped": [{"start": s, "reason": r} for s, r in skipped],
    }
    (sub / "manifest.json").write_text(json.dumps(doc, indent=1))
    return ExportSummary(out, sub, tuple(files), tuple(starts), obj_path, tuple(skipped))
