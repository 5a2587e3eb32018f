"""Loading arms: the built-in xArm7, or any arm URDF with an arm YAML.

An arm YAML (see ``p2popt/arms/data/xarm7/xarm7.yaml``) names the URDF (relative to the YAML), the
base and flange links, the arm joints (base to flange), the home posture, the joint speed limit,
the servo gains, the reach and the default hand mount. ``collision: capsules`` reads every collision
``<cylinder>`` of the URDF as a capsule of the same radius and segment length (URDF has no capsule);
``collision: as-is`` keeps the URDF's shapes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
import yaml

from p2popt.arms.model import Arm, pose_from_xyz_rpy
from p2popt.errors import BadInputError, FrameNotFoundError, HandError
from p2popt.hands.model import Actuators, CollisionShape
from p2popt.hands.sources import shape_geometry

DATA_DIR = Path(__file__).resolve().parent / "data"
BUILTIN_ARMS = {"xarm7": DATA_DIR / "xarm7" / "xarm7.yaml"}


def builtin_arm_names() -> list[str]:
    """Names accepted by :func:`load_arm` besides YAML paths."""
    return list(BUILTIN_ARMS)


def load_arm(spec: str | os.PathLike = "xarm7") -> Arm:
    """Load a built-in arm by name or an arm from its YAML configuration.

    Raises:
        BadInputError: unknown name / missing file (the message lists the built-ins).
        HandError: a URDF Pinocchio cannot parse, or names the model does not have (listed).
    """
    spec_s = str(spec)
    if spec_s in BUILTIN_ARMS:
        path = BUILTIN_ARMS[spec_s]
    elif spec_s.lower().endswith((".yaml", ".yml")):
        path = Path(spec_s)
        if not path.is_file():
            raise BadInputError(f"arm configuration '{spec_s}' does not exist")
    else:
        raise BadInputError(
            f"unknown arm {spec_s!r}; valid: {', '.join(BUILTIN_ARMS)} or an arm YAML (see docs/arm.md)"
        )
    try:
        cfg = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise BadInputError(f"arm configuration '{path}' is not valid YAML: {exc}") from exc
    if not isinstance(cfg, dict):
        raise BadInputError(f"arm configuration '{path}' must be a mapping")
    return build_arm(cfg, path.resolve().parent, source=spec_s)


def _vector(cfg: dict, key: str, n: int, default=None) -> np.ndarray:
    v = cfg.get(key, default)
    if v is None:
        raise BadInputError(f"arm configuration needs '{key}' ({n} numbers or one)")
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise BadInputError(f"arm configuration '{key}' must be {n} finite numbers or one, got {v!r}")
    return arr


def build_arm(cfg: dict, base_dir: Path, source: str = "") -> Arm:
    """Build an :class:`Arm` from a parsed arm YAML whose relative paths start at ``base_dir``."""
    urdf = cfg.get("urdf")
    if not urdf:
        raise BadInputError("arm configuration needs 'urdf' (the arm's URDF, relative to the YAML)")
    urdf_path = (Path(base_dir) / str(urdf)).resolve()
    if not urdf_path.is_file():
        raise HandError(f"arm URDF '{urdf_path}' does not exist")
    try:
        model = pin.buildModelFromUrdf(str(urdf_path))
    except (RuntimeError, ValueError) as exc:
        raise HandError(f"Pinocchio cannot parse '{urdf_path}': {exc}") from exc
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    for key in ("base_link", "flange_link"):
        name = cfg.get(key)
        if not name:
            raise BadInputError(f"arm configuration needs '{key}'")
        if name not in links:
            raise FrameNotFoundError(name, links, key.replace("_", " "))
    if model.frames[model.getFrameId(cfg["base_link"])].parentJoint != 0:
        raise HandError(f"arm base link '{cfg['base_link']}' must be the URDF's root link")
    names = [model.names[j] for j in range(1, model.njoints)]
    joints = tuple(cfg.get("joints") or names)
    if list(joints) != names or any(model.nqs[j] != 1 for j in range(1, model.njoints)):
        raise HandError(
            f"arm joints {list(joints)} must be the URDF's one-degree-of-freedom joints in order: {names}"
        )
    n = len(joints)
    home = np.clip(_vector(cfg, "home", n, 0.0), model.lowerPositionLimit, model.upperPositionLimit)
    vel = _vector(cfg, "velocity_limit", n, list(model.velocityLimit))
    if np.any(vel <= 0):
        raise BadInputError("arm configuration 'velocity_limit' must be positive [rad/s]")
    servo_cfg = cfg.get("servos") or {}
    servos = Actuators(
        kp=_vector(servo_cfg, "kp", n, 100.0),
        damping=_vector(servo_cfg, "damping", n, 1.0),
        armature=_vector(servo_cfg, "armature", n, 0.0),
        force_limit=_vector(servo_cfg, "force_limit", n, list(model.effortLimit)),
        source=str(servo_cfg.get("source", "")),
    )
    mode = cfg.get("collision", "capsules")
    if mode not in ("capsules", "as-is"):
        raise BadInputError(f"arm configuration 'collision' must be 'capsules' or 'as-is', not {mode!r}")
    shapes = _shapes(model, urdf_path, capsules=mode == "capsules")
    reach = cfg.get("reach") or {}
    reach_origin = reach.get("origin", cfg["base_link"])
    if reach_origin not in links:
        raise FrameNotFoundError(reach_origin, links, "reach origin link")
    mount = cfg.get("mount") or {}
    return Arm(
        name=str(cfg.get("name") or urdf_path.stem),
        urdf_path=urdf_path,
        model=model,
        base_link=cfg["base_link"],
        flange_link=cfg["flange_link"],
        joint_names=joints,
        home=home,
        velocity_limit=vel,
        servos=servos,
        shapes=tuple(shapes),
        reach_origin=reach_origin,
        reach=float(reach.get("distance", np.inf)),
        mount=pose_from_xyz_rpy(mount.get("xyz", (0, 0, 0)), mount.get("rpy", (0, 0, 0))),
        source=source,
        extra={"config": cfg},
    )


def _shapes(model: pin.Model, urdf_path: Path, capsules: bool) -> list[CollisionShape]:
    try:
        geom = pin.buildGeomFromUrdf(
            model, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=[str(urdf_path.parent)]
        )
    except (RuntimeError, ValueError, OSError) as exc:
        raise HandError(f"cannot load collision geometry of '{urdf_path}': {exc}") from exc
    out = []
    for go in geom.geometryObjects:
        kind, size, verts = shape_geometry(go)
        if capsules and kind == "cylinder":
            r, length = size
            kind, size = "capsule", (r, length)
            verts = trimesh.creation.capsule(height=length, radius=r, count=[12, 12]).vertices
        out.append(CollisionShape.from_geometry(model, go, "arm", kind, size, verts))
    return out


__all__ = ["BUILTIN_ARMS", "build_arm", "builtin_arm_names", "load_arm"]
