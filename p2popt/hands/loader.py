"""Loading hands: built-ins (xhand, inspire, allegro) and user URDF/MJCF models + YAML configurations.

A hand configuration (YAML) names the wrist link, the fingers (tip link, actuated joints, pad
candidates in the tip-link frame) and named postures; see ``p2popt/hands/data/xhand/xhand.yaml``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

from p2popt.errors import FrameNotFoundError, HandError
from p2popt.hands import shape_cache
from p2popt.hands.model import DEFAULT_ACTUATORS, FINGER_ORDER, Actuators, CollisionShape, Finger, Hand, _is_mimic
from p2popt.hands.sources import is_mjcf, model_files
from p2popt.hands.sources import shape_geometry as _shape_geometry

DATA_DIR = Path(__file__).resolve().parent / "data"
BUILTIN_HANDS = {
    "xhand": DATA_DIR / "xhand" / "xhand.yaml",
    "inspire": DATA_DIR / "inspire" / "inspire.yaml",
    "allegro": DATA_DIR / "allegro.yaml",
}
_ERD_PREFIX = "example-robot-data:"


#: libyaml's safe loader when PyYAML has it (the same documents, ~10x faster on a hand's config).
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

def builtin_hand_names() -> list[str]:
    """Names accepted by :func:`load_hand` besides URDF paths."""
    return list(BUILTIN_HANDS)


def load_hand(spec: str | os.PathLike = "xhand", config: str | os.PathLike | None = None) -> Hand:
    """Load a built-in hand by name, or a user hand from a URDF, an MJCF or a YAML configuration.

    Args:
        spec: ``xhand`` (default), ``inspire``, ``allegro``; a path to a ``.urdf`` or an MJCF
            (``.xml``) file; or a hand configuration ``.yaml`` whose ``urdf:`` / ``mjcf:`` entry names
            the model (relative to the YAML).
        config: YAML hand configuration for a model path. It defaults to a ``.yaml`` of the same name
            next to the model (as ``p2popt hand init`` suggests and ``p2popt design plane`` writes);
            without one, a configuration is drafted (:func:`p2popt.hands.draft.draft_config`, with
            a warning). An optional override for built-ins.

    Raises:
        HandError: unknown name, missing files, a model p2popt cannot use (the message says what is
            missing), or a configuration naming links/joints the model does not have (the message
            lists the valid names).
    """
    spec_s = str(spec)
    model_path: Path | None = None
    if spec_s in BUILTIN_HANDS:
        config = config if config is not None else BUILTIN_HANDS[spec_s]
    elif spec_s.lower().endswith((".yaml", ".yml")) and config is None:
        config = spec_s
    elif spec_s.lower().endswith(".urdf") or is_mjcf(spec_s):
        model_path = Path(spec_s)
        if not model_path.is_file():
            raise HandError(f"hand model '{spec_s}' does not exist")
        if config is None and model_path.with_suffix(".yaml").is_file():
            config = model_path.with_suffix(".yaml")  # a configuration saved next to the model
    else:
        raise HandError(
            f"unknown hand '{spec_s}'; valid hands are: {', '.join(BUILTIN_HANDS)}, or a path to a .urdf, "
            "an MJCF .xml or a hand configuration .yaml"
        )
    if config is None:  # a bare URDF/MJCF: draft the configuration (once per model content)
        import warnings

        cfg = drafted_config(model_path)
        warnings.warn(
            f"no hand configuration for '{spec_s}': using a drafted one (review it with "
            f"'p2popt hand init {spec_s} --out {model_path.with_suffix('.yaml').name}')",
            stacklevel=2,
        )
        config_dir = model_path.resolve().parent
    else:
        config_path = Path(config)
        if not config_path.is_file():
            raise HandError(f"hand configuration '{config_path}' does not exist")
        try:
            cfg = yaml.load(config_path.read_text(), Loader=_YAML_LOADER)
        except yaml.YAMLError as exc:
            raise HandError(f"hand configuration '{config_path}' is not valid YAML: {exc}") from exc
        if not isinstance(cfg, dict):
            raise HandError(f"hand configuration '{config_path}' must be a mapping with keys urdf, fingers, ...")
        config_dir = config_path.parent
    if model_path is None:
        urdf_path, package_dirs, mjcf_path = _resolve_model(cfg, config_dir)
        name = cfg.get("name", spec_s if spec_s in BUILTIN_HANDS else Path(spec_s).stem)
    else:
        urdf_path, package_dirs, mjcf_path = model_files(model_path)
        name = cfg.get("name", model_path.stem)
    return build_hand(urdf_path, cfg, name=name, package_dirs=package_dirs, source=spec_s, mjcf_path=mjcf_path)


def drafted_config(model_path: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> dict:
    """The drafted configuration of a bare URDF/MJCF (:func:`p2popt.hands.draft.draft_config`), cached.

    Drafting searches a pinch posture (seconds); a model is drafted once and the configuration kept
    in ``<cache>/drafts/<stem>-<key>.yaml`` (``<cache>`` = ``cache_dir``, ``$P2POPT_CACHE_DIR`` or
    ``~/.cache/p2popt``). The key hashes what the draft depends on: the model file's name and
    bytes, the collision meshes its (for MJCF: its URDF rewrite's) geometry names, and the drafting
    code itself, so an edited model, mesh or drafter is drafted afresh.

    Raises:
        HandError: as :func:`p2popt.hands.draft.draft_config` (failures are not cached).
    """
    import hashlib
    import xml.etree.ElementTree as ET

    from p2popt.hands import draft as drafter
    from p2popt.hands import sources
    from p2popt.hands.mjcf import _default_cache, _write_atomic

    model_path = Path(model_path)
    urdf_path, package_dirs, _ = model_files(model_path)
    h = hashlib.sha256(b"p2popt-draft\0" + model_path.name.encode() + b"\0")
    for src in (drafter.__file__, sources.__file__, model_path, urdf_path):
        h.update(Path(src).read_bytes())
    try:
        robot = ET.parse(urdf_path).getroot()
        meshes = [m.get("filename", "") for c in robot.iter("collision") for m in c.iter("mesh")]
    except ET.ParseError:
        meshes = []  # draft_config says what is wrong with the file
    for uri in meshes:
        mesh = resolve_mesh_uri(uri, urdf_path.parent, tuple(package_dirs))
        h.update(mesh.read_bytes() if mesh is not None else uri.encode())
    path = (Path(cache_dir) if cache_dir is not None else _default_cache()) / "drafts"
    path = path / f"{model_path.stem}-{h.hexdigest()[:16]}.yaml"
    if path.is_file():
        try:
            cfg = yaml.safe_load(path.read_text())
            if isinstance(cfg, dict) and "fingers" in cfg:
                return cfg
        except yaml.YAMLError:
            pass  # a damaged cache entry: draft again
    cfg = drafter.draft_config(model_path).config
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(path, yaml.safe_dump(cfg, sort_keys=False))
    except OSError:
        pass  # an unwritable cache only costs the next load a new draft
    return cfg


def _resolve_model(cfg: dict, base: Path) -> tuple[Path, list[Path], Path | None]:
    if isinstance(cfg.get("mjcf"), str):
        path = (base / cfg["mjcf"]).resolve()
        if not path.is_file():
            raise HandError(f"hand MJCF '{path}' (the configuration's 'mjcf' entry) does not exist")
        return model_files(path)
    urdf_path, package_dirs = _resolve_urdf(cfg.get("urdf"), base)
    return urdf_path, package_dirs, None


def _resolve_urdf(entry: object, base: Path) -> tuple[Path, list[Path]]:
    if not isinstance(entry, str):
        raise HandError("hand configuration needs 'urdf: <path relative to the YAML file>' (or 'mjcf: ...')")
    if entry.startswith(_ERD_PREFIX):
        from p2popt.robots import example_robot_data_share, example_robot_urdf

        path = example_robot_urdf(entry[len(_ERD_PREFIX) :])
        return path, [example_robot_data_share(), path.parent]
    path = (base / entry).resolve()
    if not path.is_file() and (DATA_DIR / entry).is_file():  # built-in configs may name data/-relative paths
        path = (DATA_DIR / entry).resolve()
    return path, [path.parent]


def build_hand(
    urdf_path: str | os.PathLike,
    cfg: dict,
    *,
    name: str,
    package_dirs: list[Path] | None = None,
    source: str = "",
    mjcf_path: Path | None = None,
) -> Hand:
    """Build a :class:`Hand` from a URDF and an already-parsed configuration mapping.

    ``mjcf_path`` marks a hand whose URDF was converted from that MJCF (the simulator then uses it).
    """
    urdf_path = Path(urdf_path)
    if not urdf_path.is_file():
        raise HandError(f"hand URDF '{urdf_path}' does not exist")
    package_dirs = [Path(p) for p in (package_dirs or [urdf_path.resolve().parent])]
    try:
        model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer(), True)
    except (RuntimeError, ValueError) as exc:
        raise HandError(f"Pinocchio cannot parse '{urdf_path}': {exc}") from exc
    link_names = [f.name for f in model.frames if f.type == pin.FrameType.BODY]

    wrist = cfg.get("wrist_frame")
    if wrist is None:
        raise HandError("hand configuration needs 'wrist_frame' (the root link of the hand)")
    if not model.existFrame(wrist):
        raise FrameNotFoundError(wrist, link_names, "link")

    fingers_cfg = cfg.get("fingers")
    if not isinstance(fingers_cfg, dict) or "thumb" not in fingers_cfg or "index" not in fingers_cfg:
        raise HandError("hand configuration needs 'fingers' with at least 'thumb' and 'index' entries")
    joint_ids = {model.names[j]: j for j in range(2, model.njoints)}
    actuated = {n: j for n, j in joint_ids.items() if model.nqs[j] > 0 and not _is_mimic(model.joints[j])}
    fingers: dict[str, Finger] = {}
    order = [n for n in FINGER_ORDER if n in fingers_cfg] + [n for n in fingers_cfg if n not in FINGER_ORDER]
    for fname in order:
        fcfg = fingers_cfg[fname] or {}
        tip = fcfg.get("tip_link")
        if tip is None:
            raise HandError(f"finger '{fname}' needs 'tip_link'")
        if not model.existFrame(tip):
            raise FrameNotFoundError(tip, link_names, f"{fname} tip link")
        joints = tuple(fcfg.get("joints", []))
        for jn in joints:
            if jn not in actuated:
                raise FrameNotFoundError(jn, actuated, f"{fname} joint (actuated)")
        pads_cfg = fcfg.get("pads") or []
        if fname in ("thumb", "index") and not pads_cfg:
            raise HandError(f"finger '{fname}' needs at least one pad: pads: [{{point: [x,y,z], normal: [..]}}]")
        pads = np.array([p["point"] for p in pads_cfg], dtype=float).reshape(-1, 3)
        normals = np.array([p["normal"] for p in pads_cfg], dtype=float).reshape(-1, 3)
        if len(pads) and (not np.all(np.isfinite(pads)) or not np.all(np.isfinite(normals))):
            raise HandError(f"finger '{fname}': pad points and normals must be finite numbers")
        norms = np.linalg.norm(normals, axis=1) if len(normals) else np.ones(0)
        if np.any(norms < 1e-9):
            raise HandError(f"finger '{fname}': pad normals must be non-zero vectors")
        normals = normals / norms[:, None] if len(normals) else normals
        fingers[fname] = Finger(
            name=fname,
            tip_link=tip,
            tip_frame_id=model.getFrameId(tip),
            joints=joints,
            q_indices=np.array([model.idx_qs[actuated[j]] - 7 for j in joints], dtype=int),
            pads=pads,
            pad_normals=normals,
        )

    shapes = _collision_shapes(model, urdf_path, package_dirs, fingers, actuated)
    if not shapes:
        raise HandError(f"hand URDF '{urdf_path}' has no collision geometry; p2popt needs it")

    nqf = model.nq - 7
    postures: dict[str, np.ndarray] = {}
    lower = model.lowerPositionLimit[7:]
    upper = model.upperPositionLimit[7:]
    for pname, values in (cfg.get("postures") or {}).items():
        q = np.clip(np.zeros(nqf), lower, upper)
        for jn, v in (values or {}).items():
            if jn not in actuated:
                raise FrameNotFoundError(jn, actuated, f"joint in posture '{pname}'")
            q[model.idx_qs[actuated[jn]] - 7] = float(v)
        postures[pname] = np.clip(q, lower, upper)
    postures.setdefault("open", np.clip(np.zeros(nqf), lower, upper))
    postures.setdefault("pinch", postures["open"].copy())
    if "tucked" not in postures:
        postures["tucked"] = postures["open"].copy()
    else:  # tucked only lists the other fingers; thumb/index take the pinch values
        tucked = postures["pinch"].copy()
        idx = [i for f in fingers.values() if f.name not in ("thumb", "index") for i in f.q_indices]
        tucked[idx] = postures["tucked"][idx]
        postures["tucked"] = tucked

    actuators = _actuators(cfg.get("actuators"), model, actuated)
    return Hand(
        name=name,
        urdf_path=urdf_path.resolve(),
        package_dirs=tuple(package_dirs),
        model=model,
        wrist_frame=wrist,
        fingers=fingers,
        shapes=tuple(shapes),
        postures=postures,
        source=source,
        extra={"config": cfg},
        actuators=actuators,
        mjcf_path=Path(mjcf_path).resolve() if mjcf_path is not None else None,
    )


def _actuators(block: object, model: pin.Model, actuated: dict[str, int]) -> Actuators:
    """Per-joint drives from a hand YAML ``actuators`` block (see :class:`~p2popt.hands.model.Actuators`).

    Each of ``kp``, ``damping``, ``armature``, ``force_limit`` is a number for every joint or a
    ``{joint_name: number}`` map (other joints keep the default); ``force_limit: null`` means the URDF
    ``effort`` limit (unlimited when the URDF gives none). Prismatic joints take ``kp_prismatic``.
    """
    if block is None:
        block = {}
    if not isinstance(block, dict):
        raise HandError(
            "hand configuration 'actuators' must be a mapping with kp, damping, armature, force_limit, source"
        )
    unknown = sorted(set(block) - set(DEFAULT_ACTUATORS) - {"joints"})
    if unknown:
        raise HandError(
            f"unknown key(s) {', '.join(unknown)} in 'actuators'; valid keys are: {', '.join(DEFAULT_ACTUATORS)}"
        )
    names = [model.names[j] for j in sorted(actuated.values(), key=lambda j: model.idx_qs[j])]
    slide = np.array([model.joints[actuated[n]].shortname().startswith("JointModelP") for n in names])
    effort = np.array([float(model.effortLimit[model.idx_vs[actuated[n]]]) for n in names])
    effort = np.where(np.isfinite(effort) & (effort > 0), effort, np.inf)

    def values(key: str, default: np.ndarray, allow_null: bool = False) -> np.ndarray:
        v = block.get(key, None)
        out = default.copy()
        if v is None:
            return out
        if isinstance(v, dict):
            for jn, x in v.items():
                if jn not in actuated:
                    raise FrameNotFoundError(jn, actuated, f"joint in actuators.{key}")
                if x is None and allow_null:
                    continue
                out[names.index(jn)] = _number(key, x)
            return out
        return np.full(len(names), _number(key, v))

    kp_rev = values("kp", np.full(len(names), DEFAULT_ACTUATORS["kp"]))
    kp_sl = values("kp_prismatic", np.full(len(names), DEFAULT_ACTUATORS["kp_prismatic"]))
    kp = np.where(slide, kp_sl, kp_rev)
    damping = values("damping", np.full(len(names), DEFAULT_ACTUATORS["damping"]))
    armature = values("armature", np.full(len(names), DEFAULT_ACTUATORS["armature"]))
    force = values("force_limit", effort, allow_null=True)
    if np.any(kp <= 0) or np.any(damping < 0) or np.any(armature < 0) or np.any(force <= 0):
        raise HandError("actuators: kp and force_limit must be positive, damping and armature non-negative")
    source = str(block.get("source", DEFAULT_ACTUATORS["source"]))
    return Actuators(kp=kp, damping=damping, armature=armature, force_limit=force, source=source)


def _number(key: str, x: object) -> float:
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise HandError(f"actuators.{key} must be a number or a {{joint: number}} map, got {x!r}") from None
    if not np.isfinite(v):
        raise HandError(f"actuators.{key} must be finite, got {x!r}")
    return v


def _collision_shapes(
    model: pin.Model, urdf_path: Path, package_dirs: list[Path], fingers: dict[str, Finger], actuated: dict
) -> list[CollisionShape]:
    """The hand's collision shapes (Pinocchio's collision geometry of the URDF, each shape's kind, size
    and convex hull), from the disk cache when it holds them for these files
    (:mod:`p2popt.hands.shape_cache`), each assigned to the finger whose joint moves it (else ``palm``).
    """
    mesh_files = _collision_mesh_files(urdf_path, package_dirs)
    key = shape_cache.shapes_key(urdf_path, mesh_files) if mesh_files is not None else None
    records = shape_cache.load_shapes(key) if key is not None else None
    if records is None:
        records, used = _build_shapes(model, urdf_path, package_dirs)
        if key is not None and used <= set(mesh_files):  # the cache key covers every file the shapes read
            shape_cache.store_shapes(key, records)
    joint_finger = {}
    for f in fingers.values():
        for jn in f.joints:
            joint_finger[actuated[jn]] = f.name
    shapes = []
    for r in records:
        finger = "palm"
        j = r.parent_joint
        while j > 1:
            if j in joint_finger:
                finger = joint_finger[j]
                break
            j = model.parents[j]
        shapes.append(CollisionShape(
            name=r.name, link=r.link, frame_id=r.frame_id, link_T_shape=r.link_T_shape, kind=r.kind, size=r.size,
            vertices=r.vertices, faces=r.faces, finger=finger,
        ))  # fmt: skip
    return shapes


def _build_shapes(
    model: pin.Model, urdf_path: Path, package_dirs: list[Path]
) -> tuple[list[shape_cache.ShapeRecord], set[Path]]:
    """The shapes of Pinocchio's collision geometry of the URDF, and the mesh files they were read from."""
    try:
        geom = pin.buildGeomFromUrdf(
            model, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in package_dirs]
        )
    except (RuntimeError, ValueError, OSError) as exc:
        raise HandError(f"cannot load collision geometry of '{urdf_path}': {exc}") from exc
    records, used = [], set()
    for go in geom.geometryObjects:
        kind, size, verts = _shape_geometry(go)
        if kind == "convex":
            used.add(Path(go.meshPath).resolve())
        shape = CollisionShape.from_geometry(model, go, "palm", kind, size, verts)
        records.append(shape_cache.ShapeRecord(
            shape.name, shape.link, shape.frame_id, int(go.parentJoint), shape.link_T_shape, shape.kind, shape.size,
            shape.vertices, shape.faces,
        ))  # fmt: skip
    return records, used


def _collision_mesh_files(urdf_path: Path, package_dirs: list[Path]) -> list[Path] | None:
    """The files of the URDF's ``<collision>`` meshes, in order, resolved as :func:`resolve_mesh_uri`
    resolves them; ``None`` when the URDF cannot be read or a mesh does not resolve (then nothing is
    cached: Pinocchio's own error or resolution decides).
    """
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(urdf_path).getroot()
    except (ET.ParseError, OSError):
        return None
    out = []
    for col in root.iter("collision"):
        for mesh in col.iter("mesh"):
            path = resolve_mesh_uri(mesh.get("filename", ""), urdf_path.parent, tuple(package_dirs))
            if path is None:
                return None
            out.append(path)
    return out


def resolve_mesh_uri(filename: str, urdf_dir: Path, package_dirs: tuple[Path | str, ...] = ()) -> Path | None:
    """Absolute path of a URDF mesh URI, or ``None`` when no such file exists.

    Args:
        filename: the ``<mesh filename=...>`` value: ``package://<pkg>/<path>`` (looked up as
            ``<dir>/<pkg>/<path>`` and ``<dir>/<path>`` in each package folder), ``file://<path>``,
            an absolute path or a path relative to the URDF.
        urdf_dir: folder of the URDF.
        package_dirs: package folders, searched in order.
    """
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        tail = rest.split("/", 1)[1] if "/" in rest else rest
        for base in package_dirs:
            for cand in (Path(base) / rest, Path(base) / tail):
                if cand.is_file():
                    return cand.resolve()
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    path = Path(filename)
    if not path.is_absolute():
        path = urdf_dir / path
    return path.resolve() if path.is_file() else None
