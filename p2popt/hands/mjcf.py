"""MJCF hands: MuJoCo's own parser is the source of truth for the kinematic tree.

:func:`mjcf_to_urdf` compiles an MJCF file with MuJoCo (``MjSpec``), takes the hand's body tree from
the compiled ``MjModel`` and writes an equivalent URDF (plus OBJ files of the collision and visual
meshes, exactly as MuJoCo compiled them) into a content-addressed cache folder. Pinocchio then builds
the very same :class:`~p2popt.hands.Hand` from it as from any URDF; the simulator keeps using the MJCF
itself (:func:`scene_spec`), with its own contact and actuator parameters.

Mapping (MuJoCo -> URDF, all in the MuJoCo body frames, metres and radians):

* **bodies** -> links of the same name; the hand's root body (the one top-level body whose subtree
  has hinge or slide joints) is the wrist link. A free joint on the root body is ignored (the hand
  is floating anyway); a free or ball joint anywhere else is an error.
* **joints**: a body ``b`` with parent ``p``, placement ``B`` (``body_pos``, ``body_quat``) and hinge
  joints ``j`` with anchors ``a_j``, axes ``u_j`` and reference angles ``r_j`` moves as
  ``X_b = X_p B  prod_j T(a_j) R(u_j, q_j - r_j) T(-a_j)`` (MuJoCo's ``mj_kinematics``). Each joint
  becomes a URDF joint with origin ``... T(a_j) R(u_j, -r_j)`` and axis ``u_j`` (intermediate links
  ``<body>__<joint>`` for anchors off the body origin or several joints in one body), so that the
  URDF angle equals MuJoCo's ``qpos``. Slide joints likewise with ``T(u_j (q_j - r_j))``.
  Limits are ``jnt_range`` (``[-pi, pi]`` / ``[-1, 1] m`` when unlimited).
* **couplings**: an active joint equality ``y - y0 = c0 + c1 (x - x0)`` (``polycoef``; higher terms
  must be zero) becomes ``<mimic joint="x" multiplier="c1" offset="y0 + c0 - c1 x0">`` on ``y``;
  chains of couplings are flattened onto the first leader.
* **geometry**: geoms with ``contype`` or ``conaffinity`` set are collision geometry, the others
  visual (the collision geoms double as visual when there are none). Boxes, spheres and cylinders
  map to URDF primitives; capsules, ellipsoids and meshes become OBJ meshes of MuJoCo's compiled
  vertices.
"""

from __future__ import annotations

import hashlib
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from p2popt.errors import HandError

__all__ = ["MjcfHand", "load_mjcf_spec", "mjcf_to_urdf", "scene_spec"]

#: Velocity limit written for MJCF joints, which have none [rad/s or m/s].
DEFAULT_VELOCITY = 10.0
#: Effort limit written when a joint has neither an actuator force range nor an actuator [N m or N].
DEFAULT_EFFORT = 10.0
_J = mujoco.mjtJoint
_G = mujoco.mjtGeom
_MOVING = {int(_J.mjJNT_HINGE), int(_J.mjJNT_SLIDE)}
_LIMITED = {True: mujoco.mjtLimited.mjLIMITED_TRUE, False: mujoco.mjtLimited.mjLIMITED_FALSE}


@dataclass(frozen=True)
class MjcfHand:
    """An MJCF hand converted for Pinocchio.

    Attributes:
        mjcf_path: the MJCF file.
        urdf_path: the equivalent URDF (cache folder).
        root_body: the hand's root body (= wrist link).
        notes: what the conversion left out (ignored geoms, couplings the kinematic model does not see).
    """

    mjcf_path: Path
    urdf_path: Path
    root_body: str
    notes: tuple[str, ...]


def load_mjcf_spec(path: str | os.PathLike) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
    """Parse and compile an MJCF file; unnamed bodies and joints get names ``body<k>`` / ``joint<k>``.

    ``balanceinertia`` is switched on: it only replaces inertias MuJoCo would reject (MuJoCo's own
    ``mj_saveLastXML`` of a URDF it balanced, e.g. Allegro's, does not compile otherwise).

    Raises:
        HandError: missing file, or MuJoCo's parser/compiler message.
    """
    path = Path(path)
    if not path.is_file():
        raise HandError(f"hand MJCF '{path}' does not exist")
    try:
        spec = mujoco.MjSpec.from_file(str(path.resolve()))
        spec.compiler.balanceinertia = True
        for k, b in enumerate(spec.bodies):
            if not b.name:
                b.name = f"body{k}"
        for k, j in enumerate(spec.joints):
            if not j.name:
                j.name = f"joint{k}"
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        raise HandError(f"MuJoCo cannot load hand MJCF '{path}': {_one_line(exc)}") from exc
    for b in spec.bodies:
        for j in b.joints:
            if j.type == _J.mjJNT_FREE and b.parent.name != "world":
                raise HandError(
                    f"hand MJCF '{path}': free joint '{j.name}' inside the hand (body '{b.name}'); a hand is one "
                    "kinematic tree whose root body alone may float"
                )
    try:
        model = spec.compile()
    except Exception as exc:
        raise HandError(f"MuJoCo cannot compile hand MJCF '{path}': {_one_line(exc)}") from exc
    return spec, model


def _one_line(exc: Exception) -> str:
    return "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())


def hand_root(model: mujoco.MjModel, path: Path) -> int:
    """Body id of the hand's root: the one top-level body whose subtree has hinge/slide joints.

    Raises:
        HandError: no such body (no fingers), several, or a free/ball joint inside the hand.
    """
    top = _top_ancestors(model)
    moving = {j for j in range(model.njnt) if int(model.jnt_type[j]) in _MOVING}
    roots = sorted({top[model.jnt_bodyid[j]] for j in moving})
    if not roots:
        raise HandError(f"hand MJCF '{path}' has no fingers: no hinge or slide joint in any body")
    if len(roots) > 1:
        names = ", ".join(model.body(b).name for b in roots)
        hint = (
            " (the palm seems fused into the world body: when MuJoCo converts a URDF, set "
            '<compiler fusestatic="false"/> so the root link stays a body)'
            if any(model.geom_bodyid == 0)
            else "; keep only the hand"
        )
        raise HandError(f"hand MJCF '{path}' has several jointed top-level bodies ({names}){hint}")
    root = roots[0]
    for j in range(model.njnt):
        b = int(model.jnt_bodyid[j])
        if top[b] != root:
            continue
        kind = model.jnt_type[j]
        if kind == _J.mjJNT_FREE and b != root:
            raise HandError(
                f"hand MJCF '{path}': free joint '{model.joint(j).name}' inside the hand (body "
                f"'{model.body(b).name}'); a hand is one kinematic tree whose root body "
                f"'{model.body(root).name}' alone may float"
            )
        if kind == _J.mjJNT_BALL:
            raise HandError(
                f"hand MJCF '{path}': ball joint '{model.joint(j).name}' (body '{model.body(b).name}') is not "
                "supported; use hinge joints"
            )
    return root


def mjcf_to_urdf(path: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> MjcfHand:
    """Convert an MJCF hand to an equivalent URDF (see the module docstring for the mapping).

    Args:
        path: the MJCF file.
        cache_dir: where to write ``<stem>-<hash>/<stem>.urdf`` and its meshes (default
            ``$P2POPT_CACHE_DIR`` or ``~/.cache/p2popt``, sub-folder ``mjcf``); the folder name is a
            hash of the content, so an unchanged model is written once.

    Raises:
        HandError: MuJoCo cannot load the file, it has no hand (see :func:`hand_root`), or a
            coupling p2popt cannot express.
    """
    path = Path(path)
    _, model = load_mjcf_spec(path)
    root = hand_root(model, path)
    tree = [b for b in range(1, model.nbody) if _top_ancestors(model)[b] == root]
    notes: list[str] = []
    robot = ET.Element("robot", name=path.stem)
    meshes: dict[str, str] = {}  # file name -> OBJ text
    colours: dict[tuple, str] = {}

    def mesh_file(tag: str, verts: np.ndarray, faces: np.ndarray) -> str:
        text = _obj_text(verts, faces)
        name = f"meshes/{tag}_{hashlib.sha256(text.encode()).hexdigest()[:10]}.obj"
        meshes[name] = text
        return name

    for b in tree:
        _link(robot, model, b, mesh_file, colours, notes)
    mimic = _couplings(model, path, set(tree), notes)
    for b in tree:
        if b != root:
            _joints(robot, model, b, mimic)
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT and _eq_in_tree(model, e, set(tree)):
            notes.append(
                f"equality '{model.equality(e).name or e}' ({mujoco.mjtEq(int(model.eq_type[e])).name}) is simulated "
                "but not part of the kinematic model"
            )
    if model.ntendon:
        notes.append(f"{model.ntendon} tendon(s) are simulated but not part of the kinematic model")

    urdf_text = ET.tostring(robot, encoding="unicode")
    digest = hashlib.sha256(urdf_text.encode())
    for name in sorted(meshes):
        digest.update(meshes[name].encode())
    base = Path(cache_dir) if cache_dir is not None else _default_cache()
    folder = base / "mjcf" / f"{path.stem}-{digest.hexdigest()[:16]}"
    urdf_path = folder / f"{path.stem}.urdf"
    if not urdf_path.is_file():
        (folder / "meshes").mkdir(parents=True, exist_ok=True)
        for name, text in meshes.items():
            _write_atomic(folder / name, text)
        _write_atomic(urdf_path, urdf_text)
    return MjcfHand(path.resolve(), urdf_path, model.body(root).name, tuple(notes))


# ------------------------------------------------------------------------------------------ helpers
def _default_cache() -> Path:
    env = os.environ.get("P2POPT_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "p2popt"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _top_ancestors(model: mujoco.MjModel) -> np.ndarray:
    """``top[b]``: the world child whose subtree holds body ``b`` (0 for the world)."""
    top = np.zeros(model.nbody, dtype=int)
    for b in range(1, model.nbody):
        p = int(model.body_parentid[b])
        top[b] = b if p == 0 else top[p]
    return top


def _num(v: float) -> str:
    return repr(float(v)) if v != 0 else "0"


def _vec(v) -> str:
    return " ".join(_num(x) for x in v)


def _quat_to_R(q) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def _rpy(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw of ``R = Rz(y) Ry(p) Rx(r)``."""
    p = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if abs(math.cos(p)) > 1e-9:
        r = math.atan2(R[2, 1], R[2, 2])
        y = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        r = 0.0
        y = math.atan2(-R[0, 1], R[1, 1])
    return np.array([r, p, y])


def _T(R=None, p=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def _axis_angle(u: np.ndarray, a: float) -> np.ndarray:
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=_vec(T[:3, 3]), rpy=_vec(_rpy(T[:3, :3])))


def _link(robot, model, b, mesh_file, colours, notes) -> None:
    link = ET.SubElement(robot, "link", name=model.body(b).name)
    inertial = ET.SubElement(link, "inertial")
    _origin(inertial, _T(_quat_to_R(model.body_iquat[b]), model.body_ipos[b]))
    ET.SubElement(inertial, "mass", value=_num(max(float(model.body_mass[b]), 0.0)))
    I = model.body_inertia[b]  # noqa: E741 - the usual symbol
    ET.SubElement(inertial, "inertia", ixx=_num(I[0]), iyy=_num(I[1]), izz=_num(I[2]), ixy="0", ixz="0", iyz="0")
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == b]
    collide = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]
    visual = [g for g in geoms if g not in collide] or collide
    for tag, ids in (("collision", collide), ("visual", visual)):
        for g in ids:
            geom = _geometry(model, g, mesh_file)
            if geom is None:
                if tag == "collision":
                    notes.append(
                        f"geom '{model.geom(g).name or g}' ({_G(int(model.geom_type[g])).name}) of body "
                        f"'{model.body(b).name}' has no URDF counterpart and is left out"
                    )
                continue
            el = ET.SubElement(link, tag, name=model.geom(g).name or f"{model.body(b).name}_geom{g}")
            _origin(el, _T(_quat_to_R(model.geom_quat[g]), model.geom_pos[g]))
            el.append(geom)
            if tag == "visual":
                rgba = tuple(float(c) for c in model.geom_rgba[g])
                mname = colours.setdefault(rgba, f"mjcf_colour{len(colours)}")
                mat = ET.SubElement(el, "material", name=mname)
                ET.SubElement(mat, "color", rgba=_vec(rgba))


def _geometry(model, g, mesh_file) -> ET.Element | None:
    kind, size = _G(int(model.geom_type[g])), model.geom_size[g]
    geom = ET.Element("geometry")
    if kind == _G.mjGEOM_BOX:
        ET.SubElement(geom, "box", size=_vec(2.0 * size))
    elif kind == _G.mjGEOM_SPHERE:
        ET.SubElement(geom, "sphere", radius=_num(size[0]))
    elif kind == _G.mjGEOM_CYLINDER:
        ET.SubElement(geom, "cylinder", radius=_num(size[0]), length=_num(2.0 * size[1]))
    elif kind in (_G.mjGEOM_CAPSULE, _G.mjGEOM_ELLIPSOID):
        if kind == _G.mjGEOM_CAPSULE:
            m = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 16])
        else:
            m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
            m.apply_scale(size)
        ET.SubElement(geom, "mesh", filename=mesh_file(_G(kind).name[7:].lower(), m.vertices, m.faces))
    elif kind == _G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        verts = model.mesh_vert[v0 : v0 + nv]
        faces = model.mesh_face[f0 : f0 + nf]
        tag = model.mesh(mid).name or f"mesh{mid}"
        ET.SubElement(geom, "mesh", filename=mesh_file(tag, verts, faces))
    else:
        return None
    return geom


def _couplings(model, path, tree: set[int], notes: list[str]) -> dict[int, tuple[int, float, float]]:
    """``{follower joint: (leader joint, multiplier, offset)}`` from active joint equalities, flattened."""
    direct: dict[int, tuple[int, float, float]] = {}
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        y, x = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        if model.jnt_bodyid[y] not in tree:
            continue
        name = model.joint(y).name
        if not model.eq_active0[e]:
            notes.append(f"inactive joint equality on '{name}' ignored")
            continue
        c = np.asarray(model.eq_data[e, :5], dtype=float)
        if x < 0:
            notes.append(f"joint '{name}' is held at a fixed value by an equality; the kinematic model keeps it free")
            continue
        if np.any(np.abs(c[2:]) > 1e-12):
            raise HandError(
                f"hand MJCF '{path}': the coupling of joint '{name}' to '{model.joint(x).name}' is a polynomial "
                f"of degree > 1 ({c.tolist()}); p2popt models linear couplings only"
            )
        y0, x0 = float(model.qpos0[model.jnt_qposadr[y]]), float(model.qpos0[model.jnt_qposadr[x]])
        direct[y] = (x, float(c[1]), y0 + float(c[0]) - float(c[1]) * x0)
    flat: dict[int, tuple[int, float, float]] = {}
    for y in direct:
        leader, m, o = direct[y]
        seen = {y}
        while leader in direct:  # y = m (m2 z + o2) + o
            if leader in seen:
                raise HandError(f"hand MJCF '{path}': joint couplings form a cycle through '{model.joint(y).name}'")
            seen.add(leader)
            leader, m2, o2 = direct[leader]
            m, o = m * m2, m * o2 + o
        flat[y] = (leader, m, o)
    return flat


def _eq_in_tree(model, e, tree: set[int]) -> bool:
    kind = mujoco.mjtEq(int(model.eq_type[e]))
    if kind in (mujoco.mjtEq.mjEQ_CONNECT, mujoco.mjtEq.mjEQ_WELD):
        ids = [model.eq_obj1id[e], model.eq_obj2id[e]]
        if model.eq_objtype[e] == mujoco.mjtObj.mjOBJ_SITE:
            ids = [model.site_bodyid[i] for i in ids if i >= 0]
        return any(int(i) in tree for i in ids)
    return True


def _joints(robot, model, b, mimic) -> None:
    """URDF joints from body ``b``'s parent link to link ``b`` (see the module docstring)."""
    name = model.body(b).name
    parent = model.body(int(model.body_parentid[b])).name
    T = _T(_quat_to_R(model.body_quat[b]), model.body_pos[b])
    jids = [j for j in range(model.njnt) if model.jnt_bodyid[j] == b and model.jnt_type[j] != _J.mjJNT_FREE]
    prev_anchor = np.zeros(3)
    for k, j in enumerate(jids):
        jname = model.joint(j).name
        axis = np.asarray(model.jnt_axis[j], dtype=float)
        ref = float(model.qpos0[model.jnt_qposadr[j]])
        hinge = model.jnt_type[j] == _J.mjJNT_HINGE
        if hinge:
            anchor = np.asarray(model.jnt_pos[j], dtype=float)
            T = T @ _T(p=anchor - prev_anchor) @ _T(R=_axis_angle(axis, -ref))
            prev_anchor = anchor
        else:
            T = T @ _T(p=-ref * axis / np.linalg.norm(axis))
        last = k == len(jids) - 1
        child = name if last and not np.any(prev_anchor) else f"{name}__{jname}"
        if child != name:
            ET.SubElement(robot, "link", name=child)
        el = ET.SubElement(robot, "joint", name=jname, type="revolute" if hinge else "prismatic")
        ET.SubElement(el, "parent", link=parent)
        ET.SubElement(el, "child", link=child)
        _origin(el, T)
        ET.SubElement(el, "axis", xyz=_vec(axis / np.linalg.norm(axis)))
        if model.jnt_limited[j]:
            lo, hi = (float(v) for v in model.jnt_range[j])
        else:
            lo, hi = (-math.pi, math.pi) if hinge else (-1.0, 1.0)
        ET.SubElement(el, "limit", lower=_num(lo), upper=_num(hi), effort=_num(_effort(model, j)),
                      velocity=_num(DEFAULT_VELOCITY))
        if j in mimic:
            leader, m, o = mimic[j]
            ET.SubElement(el, "mimic", joint=model.joint(leader).name, multiplier=_num(m), offset=_num(o))
        parent, T = child, np.eye(4)
    if not jids:
        el = ET.SubElement(robot, "joint", name=f"{name}_fixed", type="fixed")
        ET.SubElement(el, "parent", link=parent)
        ET.SubElement(el, "child", link=name)
        _origin(el, T)
    elif parent != name:
        el = ET.SubElement(robot, "joint", name=f"{name}_anchor", type="fixed")
        ET.SubElement(el, "parent", link=parent)
        ET.SubElement(el, "child", link=name)
        _origin(el, _T(p=-prev_anchor))


def _effort(model, j) -> float:
    if model.jnt_actfrclimited[j]:
        return float(np.max(np.abs(model.jnt_actfrcrange[j])))
    for a in range(model.nu):
        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == j:
            if model.actuator_forcelimited[a]:
                return float(np.max(np.abs(model.actuator_forcerange[a])) * abs(model.actuator_gear[a, 0]))
    return DEFAULT_EFFORT


def _obj_text(verts: np.ndarray, faces: np.ndarray) -> str:
    lines = [f"v {_vec(v)}" for v in np.asarray(verts, dtype=float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=int)]
    return "\n".join(lines) + "\n"


# -------------------------------------------------------------------------------------------- scene
def scene_spec(hand, root_joint: str, kp: float, kp_prismatic: float) -> tuple[mujoco.MjSpec, str, set[str]]:
    """The MJCF of an MJCF hand, ready to receive a simulation scene.

    The hand keeps its own geoms (friction, ``solref``, ``solimp``, ``condim``), joints (damping,
    armature, friction loss) and equalities. The root body gets a free joint named ``root_joint``
    (an existing one is renamed); world geoms, other top-level bodies, keyframes and the MJCF's
    actuators are removed, and one position actuator ``act:<joint>`` per ``hand.joint_names`` is added
    in that order (ctrl = joint target [rad or m]): a joint driven by an MJCF position actuator keeps
    its gains (``kp``, bias, force and control ranges); any other joint gets ``kp`` (``kp_prismatic``
    for slides) and the joint's range as control range.

    Returns:
        The spec, the root body name and the names of the joints whose actuator came from the MJCF.
    """
    spec, model = load_mjcf_spec(hand.mjcf_path)
    root = hand_root(model, Path(hand.mjcf_path))
    root_name = model.body(root).name
    own: dict[str, dict] = {}
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        gain, bias = model.actuator_gainprm[a], model.actuator_biasprm[a]
        position = (
            model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
            and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_AFFINE
            and abs(bias[1] + gain[0]) <= 1e-9 * max(1.0, abs(gain[0]))
            and abs(bias[0]) <= 1e-12
            and abs(model.actuator_gear[a, 0] - 1.0) <= 1e-12
            and model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
        )
        if position:
            own[model.joint(int(model.actuator_trnid[a, 0])).name] = {
                "gainprm": gain.copy(),
                "biasprm": bias.copy(),
                "forcerange": model.actuator_forcerange[a].copy(),
                "forcelimited": bool(model.actuator_forcelimited[a]),
                "ctrlrange": model.actuator_ctrlrange[a].copy(),
                "ctrllimited": bool(model.actuator_ctrllimited[a]),
            }
    for act in list(spec.actuators):
        spec.delete(act)
    for key in list(spec.keys):
        spec.delete(key)
    for g in list(spec.worldbody.geoms):
        spec.delete(g)
    for body in list(spec.worldbody.bodies):
        if body.name != root_name:
            spec.delete(body)
    rb = spec.body(root_name)
    free = [j for j in rb.joints if j.type == _J.mjJNT_FREE]
    if free:
        free[0].name = root_joint
    else:
        rb.add_freejoint(name=root_joint)
    for jn in hand.joint_names:
        j = spec.joint(jn)
        if j is None:
            raise HandError(f"joint '{jn}' of hand {hand.name} is not in '{hand.mjcf_path}'")
        act = spec.add_actuator(name=f"act:{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        if jn in own:
            o = own[jn]
            act.set_to_position(kp=float(o["gainprm"][0]))
            act.gainprm = o["gainprm"]
            act.biasprm = o["biasprm"]
            act.forcerange = o["forcerange"].tolist()
            act.forcelimited = _LIMITED[o["forcelimited"]]
            act.ctrlrange = o["ctrlrange"].tolist()
            act.ctrllimited = _LIMITED[o["ctrllimited"]]
        else:
            act.set_to_position(kp=kp_prismatic if j.type == _J.mjJNT_SLIDE else kp)
            jid = model.joint(jn).id
            act.ctrlrange = model.jnt_range[jid].tolist()
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return spec, root_name, set(own)
