"""Draft a hand configuration from a bare URDF or MJCF: wrist, fingers, thumb, pads and postures.

:func:`draft_config` reads the kinematic tree and the collision geometry and decides:

* **wrist**: the root link (the MJCF's root body).
* **fingers**: one per leaf of the joint tree: the chain of joints from the palm to that leaf
  (joints shared by several leaves, e.g. a wrist, belong to no finger). The **tip link** is the
  link moved by the leaf joint that carries collision geometry (the one reaching farthest from the
  joint when several do).
* **thumb**: the finger whose workspace best opposes the others. For fingers ``i, j`` with tip
  points sampled over their joint ranges (``P_i``, ``P_j``, centre of the tip geometry, wrist frame)
  and bases ``b_i, b_j`` (first joint), ``r_ij = min ||P_i - P_j|| / ||b_i - b_j||``: parallel
  fingers never come closer than their bases (``r ~ 1``), an opposing thumb reaches the others' tips
  (``r << 1``). The thumb minimises the mean ``r_ij``; the **index** is the finger whose base is
  nearest the thumb's; middle, ring, little follow by distance from the index.
* **pinch**: a thumb-index posture where the tip geometries touch (MuJoCo signed distance 0), each
  tip facing the other along the direction its last joint closes it, joints near the open posture
  (:func:`_pinch`).
* **pads**: rays cast on each tip's collision geometry along the direction that faces the opposing
  finger at the pinch (from the tip's centre towards the other tip's, kept in the finger's flexion
  plane; thumb -> index, fingers -> thumb): the central ray's hit is the primary pad, rays offset
  across the tip give further candidates; normals are the geometry's outward normals at the hits.
  When the thumb's and index's central hits do not face each other at the pinch (the tips meet end
  to end, so the facing direction crosses the index's pad obliquely and says nothing about where it
  is), the index's primary pad is its pulp instead -- the point of its tip a closing finger presses
  with first: the support point, along the closing direction, of the tip geometry's section by the
  flexion plane -- and the thumb candidate that meets it best at the pinch becomes the thumb's
  primary (:func:`_pulp`, :func:`_best_pair`).
* **postures**: ``open`` = each joint 10 % of the way from the value nearest 0 to the middle of its
  range; ``tucked`` = the non-thumb/index fingers 90 % of the way to the far end of flexion.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
import yaml

from p2popt.errors import HandError
from p2popt.hands.model import FINGER_ORDER, _is_mimic
from p2popt.hands.sources import model_files, shape_geometry

__all__ = ["Draft", "draft_config", "draft_yaml"]

#: Workspace samples per finger for the thumb test.
N_SAMPLES = 400
#: Pinch search weights: pads facing each other along both tips' closing directions, joints near ``open``.
W_ALIGN, W_REG = 3.0, 0.2
#: Pad candidates: lateral ray offsets as fractions of the tip's half width.
_OFFSETS = (0.35, 0.7)


@dataclass
class Draft:
    """A drafted hand configuration.

    Attributes:
        config: the configuration mapping (the YAML schema of :func:`p2popt.hands.load_hand`).
        decisions: what was decided and why, one line each.
        checks: what the user should check.
    """

    config: dict
    decisions: list[str] = field(default_factory=list)
    checks: list[str] = field(default_factory=list)


@dataclass
class _Chain:
    leaf: int  # Pinocchio joint id of the leaf
    joints: list[int]  # finger joint ids, base to tip (shared joints removed)
    actuated: list[str]
    tip_link: str = ""
    tip_frame: int = -1
    tip_shapes: list = field(default_factory=list)  # (vertices in tip-link frame, kind, size, link_T_shape)
    name: str = ""


def draft_config(path: str | os.PathLike, seed: int = 0) -> Draft:
    """Draft the configuration of the hand model at ``path`` (``.urdf`` or MJCF ``.xml``).

    Raises:
        HandError: the model cannot be read, has no fingers or only one, or a finger's tip link has no
            collision geometry (the message names what is missing).
    """
    path = Path(path)
    if not path.is_file():
        raise HandError(f"hand model '{path}' does not exist")
    urdf_path, package_dirs, mjcf_path = model_files(path)
    try:
        model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer(), True)
        geom = pin.buildGeomFromUrdf(
            model, str(urdf_path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in package_dirs]
        )
    except (RuntimeError, ValueError, OSError) as exc:
        raise HandError(f"Pinocchio cannot read hand '{path}': {exc}") from exc
    draft = Draft(config={})
    what = "MJCF" if mjcf_path is not None else "URDF"
    wrist = _root_link(urdf_path)
    draft.decisions.append(f"wrist = '{wrist}': the root {'body' if mjcf_path else 'link'} of the {what}")

    chains = _chains(model, path)
    _tips(model, geom, chains, path)
    samples = _workspace(model, chains, seed)
    thumb, par, ratio = _pick_thumb(model, chains, samples)
    names = _name_fingers(chains, thumb, samples)
    fingers = {c.name: c for c in chains}
    score_txt = ", ".join(f"{c.name} {par[k]:.2f}/{ratio[k]:.2f}" for k, c in enumerate(chains))
    draft.decisions.append(
        f"{len(chains)} fingers (leaf chains of the joint tree): "
        + ", ".join(f"{c.name} -> tip '{c.tip_link}' ({len(c.actuated)} actuated)" for c in chains)
    )
    draft.decisions.append(
        f"thumb = the chain to '{fingers['thumb'].tip_link}': its workspace opposes the others' best: its "
        "distal joint axis is the least parallel to theirs (its tip sweeps across their paths) and its tips "
        "come closest to theirs relative to the distance of the bases (mean |cos| / mean closest-approach "
        f"ratio, lower opposes better: {score_txt})"
    )
    draft.decisions.append(
        f"index = the chain to '{fingers['index'].tip_link}': the end of the row of the other fingers' bases "
        "that is nearer the thumb"
        + (f"; then {', '.join(n for n in names if n not in ('thumb', 'index'))} along that row"
           if len(names) > 2 else "")
    )
    shared = _shared_joints(model, chains)
    if shared:
        draft.decisions.append(f"joints shared by several fingers (held at their posture): {', '.join(shared)}")

    lower, upper = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    qidx = {model.names[j]: model.idx_qs[j] - 7 for j in range(2, model.njoints) if not _is_mimic(model.joints[j])}
    q_open = _open_posture(lower, upper)
    q_pinch, gap = _pinch(model, fingers["thumb"], fingers["index"], q_open, lower, upper, qidx, seed)
    draft.decisions.append(
        f"pinch: thumb and index tips {'touch' if gap <= 2e-4 else f'come within {gap * 1e3:.1f} mm'}, facing "
        "each other along the directions their last joints close them, with the joints near the open posture"
    )
    pads = {}
    for c in chains:
        other = fingers["index"] if c.name == "thumb" else fingers["thumb"]
        pads[c.name] = _pads(model, c, other, q_pinch)
    pulp = _pulp(model, fingers["index"], q_open, lower, upper, qidx)
    pads["thumb"], pads["index"], why = _best_pair(model, fingers["thumb"], fingers["index"], q_pinch, pads, pulp)
    draft.decisions.append(
        "pads: rays cast on each tip's collision geometry towards the opposing finger at the pinch "
        f"(thumb -> index, fingers -> thumb), normals from the geometry; the first is the primary pad ({why})"
    )
    tucked = {}
    for c in chains:
        if c.name in ("thumb", "index"):
            continue
        for jn in c.actuated:
            i = qidx[jn]
            tucked[jn] = _tucked_value(lower[i], upper[i])
    draft.decisions.append(
        "postures: open = 10 % from the joint value nearest 0 towards mid-range; tucked = other fingers 90 % "
        "towards their far limit; pinch = the touching posture above"
    )

    base = path.resolve().parent
    cfg: dict = {"name": path.stem}
    cfg["mjcf" if mjcf_path is not None else "urdf"] = path.name
    cfg["wrist_frame"] = wrist
    cfg["fingers"] = {}
    for n in names:
        c = fingers[n]
        cfg["fingers"][n] = {
            "tip_link": c.tip_link,
            "joints": list(c.actuated),
            "pads": [{"point": _r(p), "normal": _r(nrm, 4)} for p, nrm in pads[n]],
        }
    cfg["postures"] = {
        "open": {jn: round(float(q_open[i]), 4) for jn, i in qidx.items()},
        "pinch": {
            jn: round(float(q_pinch[qidx[jn]]), 4) for n in ("thumb", "index") for jn in fingers[n].actuated
        },
        "tucked": tucked,
    }
    del base
    draft.config = cfg
    draft.checks += [
        "the thumb and index are the chains named above (swap the finger names if not)",
        "pads[0] of thumb and index is where a pinch should touch; move it along the pad if the geometry is "
        "a coarse box",
        "the open posture clears the object and tucked keeps the other fingers out of a thumb-index pinch",
        f"the joint limits MuJoCo/Pinocchio read from the {what}"
        + (" (MJCF joints have no velocity limit: 10 rad/s is assumed)" if mjcf_path is not None else ""),
    ]
    return draft


def draft_yaml(draft: Draft) -> str:
    """The drafted configuration as commented YAML."""
    lines = ["# p2popt hand configuration drafted by 'p2popt hand init'; edit freely.", "#"]
    lines += [f"# decided: {d}" for d in draft.decisions]
    lines += [f"# check:   {c}" for c in draft.checks]
    lines.append("")
    return "\n".join(lines) + yaml.safe_dump(draft.config, sort_keys=False, default_flow_style=None, width=110)


# ------------------------------------------------------------------------------------------ steps
def _r(v, nd: int = 6) -> list[float]:
    return [round(float(x), nd) + 0.0 for x in v]


def _root_link(urdf_path: Path) -> str:
    robot = ET.parse(urdf_path).getroot()
    children = {j.find("child").get("link") for j in robot.findall("joint") if j.find("child") is not None}
    roots = [link.get("name") for link in robot.findall("link") if link.get("name") not in children]
    if len(roots) != 1:
        raise HandError(f"hand model '{urdf_path}' must have exactly one root link, found {roots}")
    return roots[0]


def _chains(model: pin.Model, path: Path) -> list[_Chain]:
    children = {j: [] for j in range(model.njoints)}
    for j in range(2, model.njoints):
        children[model.parents[j]].append(j)
    leaves = [j for j in range(2, model.njoints) if not children[j]]
    if not leaves:
        raise HandError(f"hand '{path}' has no fingers: it has no joints below its root link")
    paths = {}
    for leaf in leaves:
        p, j = [], leaf
        while j > 1:
            p.append(j)
            j = model.parents[j]
        paths[leaf] = p[::-1]
    count: dict[int, int] = {}
    for p in paths.values():
        for j in p:
            count[j] = count.get(j, 0) + 1
    chains = []
    for leaf, p in paths.items():
        own = [j for j in p if count[j] == 1]
        act = [model.names[j] for j in own if not _is_mimic(model.joints[j]) and model.nqs[j] > 0]
        if act:
            chains.append(_Chain(leaf=leaf, joints=own, actuated=act))
    if not chains:
        raise HandError(f"hand '{path}' has no fingers: no chain of actuated joints ends in a leaf link")
    if len(chains) == 1:
        raise HandError(
            f"hand '{path}' has only one finger (joints {', '.join(chains[0].actuated)}); p2popt needs two "
            "opposing fingers (a thumb and an index)"
        )
    return chains


def _shared_joints(model: pin.Model, chains: list[_Chain]) -> list[str]:
    own = {j for c in chains for j in c.joints}
    return [model.names[j] for j in range(2, model.njoints) if j not in own and not _is_mimic(model.joints[j])]


def _tips(model: pin.Model, geom: pin.GeometryModel, chains: list[_Chain], path: Path) -> None:
    """Tip link of each chain: a link moved by the leaf joint that has collision geometry."""
    by_frame: dict[int, list] = {}
    for go in geom.geometryObjects:
        by_frame.setdefault(int(go.parentFrame), []).append(go)
    for c in chains:
        frames = [
            f for f in range(model.nframes)
            if model.frames[f].parentJoint == c.leaf and model.frames[f].type == pin.FrameType.BODY
        ]
        best, reach = None, -1.0
        for f in frames:
            shapes = []
            for go in by_frame.get(f, []):
                link_T = np.asarray((model.frames[f].placement.inverse() * go.placement).homogeneous)
                mesh = _shape_mesh(go)
                mesh.apply_transform(link_T)
                shapes.append(mesh)
            if not shapes:
                continue
            joint_T_link = np.asarray(model.frames[f].placement.homogeneous)
            v = np.vstack([m.vertices for m in shapes]) @ joint_T_link[:3, :3].T + joint_T_link[:3, 3]
            r = float(np.max(np.linalg.norm(v, axis=1)))
            if r > reach:
                best, reach, c.tip_shapes = f, r, shapes
        if best is None:
            names = ", ".join(model.frames[f].name for f in frames)
            raise HandError(
                f"hand '{path}': the finger ending at joint '{model.names[c.leaf]}' has no collision geometry on "
                f"its tip (links {names}); p2popt needs the tip's shape for contacts"
            )
        c.tip_frame, c.tip_link = best, model.frames[best].name


def _shape_mesh(go: pin.GeometryObject) -> trimesh.Trimesh:
    """Convex hull of a Pinocchio collision object in its own frame."""
    _, _, verts = shape_geometry(go)
    return trimesh.Trimesh(verts).convex_hull


def _place(model: pin.Model, data: pin.Data, q_fingers: np.ndarray) -> None:
    """Place ``data``'s frames with the wrist (free flyer) at the world origin and the fingers at
    ``q_fingers`` (rad).
    """
    q = pin.neutral(model)
    q[:7] = [0, 0, 0, 0, 0, 0, 1]
    q[7:] = q_fingers
    pin.framesForwardKinematics(model, data, q)


def _workspace(model: pin.Model, chains: list[_Chain], seed: int) -> dict:
    """Tip-centre samples ``(N, 3)`` (wrist frame) and base points of every chain."""
    rng = np.random.default_rng(seed)
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    data = model.createData()
    centres = {id(c): np.mean(np.vstack([m.vertices for m in c.tip_shapes]), axis=0) for c in chains}
    pts = {id(c): np.zeros((N_SAMPLES, 3)) for c in chains}
    q = pin.neutral(model)
    q[:7] = [0, 0, 0, 0, 0, 0, 1]
    for k in range(N_SAMPLES):
        q[7:] = rng.uniform(lo, hi)
        pin.framesForwardKinematics(model, data, q)
        for c in chains:
            pts[id(c)][k] = data.oMf[c.tip_frame].act(centres[id(c)])
    q[7:] = np.clip(0.0, lo, hi)
    pin.framesForwardKinematics(model, data, q)
    bases = {id(c): np.asarray(data.oMi[c.joints[0]].translation).copy() for c in chains}
    axes = {}
    for c in chains:  # axis of the leaf (distal) joint, wrist frame
        M = data.oMi[c.leaf]
        R = np.asarray(M.rotation)
        axes[id(c)] = R @ _joint_axis(model, c.leaf)
    return {"tips": pts, "bases": bases, "centres": centres, "axes": axes}


def _joint_axis(model: pin.Model, j: int) -> np.ndarray:
    """Unit axis of a revolute/prismatic joint in its own frame (by differentiation)."""
    jm = model.joints[j]
    name = jm.shortname()
    for k, ax in enumerate("XYZ"):
        if name.endswith(ax) or f"R{ax}" in name or f"P{ax}" in name:
            e = np.zeros(3)
            e[k] = 1.0
            return e
    try:
        return np.asarray(jm.extract().axis, dtype=float)
    except AttributeError:
        return np.array([0.0, 0.0, 1.0])


def _pick_thumb(model: pin.Model, chains: list[_Chain], s: dict) -> tuple[_Chain, np.ndarray, np.ndarray]:
    """The chain whose tips sweep across the others' (flexion axis least parallel to theirs) and come
    closest to them relative to the distance of the bases; returns it, the axis scores and the ratios.
    """
    n = len(chains)
    r = np.ones((n, n))
    for a in range(n):
        for b in range(a + 1, n):
            A, B = s["tips"][id(chains[a])], s["tips"][id(chains[b])]
            d = np.sqrt(np.min(np.sum((A[:, None, :] - B[None, :, :]) ** 2, axis=2)))
            base = np.linalg.norm(s["bases"][id(chains[a])] - s["bases"][id(chains[b])])
            r[a, b] = r[b, a] = min(d / max(base, 1e-6), 1.0)
    axes = [s["axes"][id(c)] for c in chains]
    par = np.array([np.mean([abs(float(axes[a] @ axes[b])) for b in range(n) if b != a]) for a in range(n)])
    ratio = np.array([np.mean([r[a, b] for b in range(n) if b != a]) for a in range(n)])
    score = par * (0.5 + ratio)
    # ties (a symmetric gripper): more actuated joints, then tree order
    order = sorted(range(n), key=lambda a: (round(float(score[a]), 3), -len(chains[a].actuated), a))
    return chains[order[0]], par, ratio


def _name_fingers(chains: list[_Chain], thumb: _Chain, s: dict) -> list[str]:
    """Index = the end of the line of the other fingers' bases nearer the thumb, then in line order."""
    thumb.name = "thumb"
    rest = [c for c in chains if c is not thumb]
    B = np.array([s["bases"][id(c)] for c in rest])
    tb = s["bases"][id(thumb)]
    if len(rest) > 1:
        centre = B.mean(axis=0)
        u = np.linalg.svd(B - centre)[2][0]
        t = (B - centre) @ u
        if (tb - centre) @ u < 0:
            t = -t
        order = list(np.argsort(-t))
    else:
        order = [0]
    names = []
    spare = list(FINGER_ORDER[1:])
    for k, i in enumerate(order):
        c = rest[i]
        c.name = spare[k] if k < len(spare) else f"finger{k + 2}"
        names.append(c.name)
    return ["thumb", *names]


def _open_posture(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    z = np.clip(0.0, lower, upper)
    return z + 0.1 * (0.5 * (lower + upper) - z)


def _tucked_value(lo: float, hi: float) -> float:
    mid = 0.5 * (lo + hi)
    if abs(abs(lo) - abs(hi)) <= 0.1 * max(abs(lo), abs(hi), 1e-9):  # symmetric: abduction, stay central
        return round(float(mid), 4)
    far = hi if abs(hi) >= abs(lo) else lo
    return round(float(mid + 0.9 * (far - mid)), 4)


class _TipPair:
    """Signed distance [m] between two tips' convex collision geometry (MuJoCo's ``mj_geomDistance``,
    negative when they overlap), each tip placed by its link pose.
    """

    def __init__(self, a: list[trimesh.Trimesh], b: list[trimesh.Trimesh]) -> None:
        import mujoco

        self._mj = mujoco
        spec = mujoco.MjSpec()
        self.geoms: list[list[int]] = [[], []]
        k = 0
        for side, shapes in enumerate((a, b)):
            body = spec.worldbody.add_body(name=f"tip{side}", mocap=True)
            for mesh in shapes:
                name = f"m{k}"
                spec.add_mesh(name=name, uservert=mesh.vertices.ravel().tolist(), userface=mesh.faces.ravel().tolist())
                body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, contype=0, conaffinity=0)
                self.geoms[side].append(k)
                k += 1
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._ft = np.zeros(6)

    def distance(self, Ta: pin.SE3, Tb: pin.SE3, cap: float = 0.1) -> float:
        for side, T in enumerate((Ta, Tb)):
            self.data.mocap_pos[side] = T.translation
            self.data.mocap_quat[side] = pin.Quaternion(T.rotation).coeffs()[[3, 0, 1, 2]]
        self._mj.mj_kinematics(self.model, self.data)
        return min(
            self._mj.mj_geomDistance(self.model, self.data, i, j, cap, self._ft)
            for i in self.geoms[0]
            for j in self.geoms[1]
        )


def _palmar(model, c: _Chain, q_fingers, lower, upper, qidx) -> np.ndarray:
    """Unit direction (tip-link frame) in which the tip centre moves as the finger's last actuated
    joint closes (towards its far limit): the side of the tip that faces what the finger grasps.
    """
    data = model.createData()
    centre = np.mean(np.vstack([m.vertices for m in c.tip_shapes]), axis=0)

    def at(qf):
        _place(model, data, qf)
        M = data.oMf[c.tip_frame]
        return M.act(centre), np.asarray(M.rotation).copy()

    p0, R0 = at(q_fingers)
    dq = np.zeros(len(q_fingers))
    for jn in c.actuated[-1:]:
        i = qidx[jn]
        far = _tucked_value(lower[i], upper[i])
        dq[i] = np.sign(far - 0.5 * (lower[i] + upper[i]))
    if not np.any(dq):
        return np.array([1.0, 0.0, 0.0])
    p1, _ = at(q_fingers + 1e-5 * dq)
    v = R0.T @ (p1 - p0)
    return v / max(np.linalg.norm(v), 1e-12)


def _pinch(model, thumb: _Chain, index: _Chain, q0, lower, upper, qidx, seed) -> tuple[np.ndarray, float]:
    """Thumb/index joints bringing their tip geometries into contact pad to pad.

    Minimises ``(gap / (0.05 s))^2 + W_ALIGN [(1 - d.p_t) + (1 + d.p_i)] + W_REG |(x - x_open) / span|^2``
    over the thumb and index joints ``x`` (kept inside their ranges by a tanh map), with ``gap`` the
    signed distance of the tip geometries, ``s`` the index tip's half size, ``d`` the unit line from
    the thumb tip's centre to the index tip's and ``p_t``, ``p_i`` the tips' closing directions
    (:func:`_palmar`); Powell from ``open`` and five random starts.
    """
    from scipy.optimize import minimize

    idx = np.array([qidx[j] for j in thumb.actuated + index.actuated], dtype=int)
    lo, hi = lower[idx], upper[idx]
    mid, span = 0.5 * (lo + hi), np.maximum(hi - lo, 1e-6)
    x_ref = np.asarray(q0, dtype=float)[idx]
    centres, palm = {}, {}
    for c in (thumb, index):
        centres[id(c)] = np.mean(np.vstack([m.vertices for m in c.tip_shapes]), axis=0)
        palm[id(c)] = _palmar(model, c, q0, lower, upper, qidx)
    pair = _TipPair(thumb.tip_shapes, index.tip_shapes)
    data = model.createData()
    scale = 0.5 * float(np.ptp(np.vstack([m.vertices for m in index.tip_shapes]), axis=0).max())

    def evaluate(x):
        qf = np.array(q0, dtype=float)
        qf[idx] = x
        _place(model, data, qf)
        Mt, Mi = data.oMf[thumb.tip_frame], data.oMf[index.tip_frame]
        gap = pair.distance(Mt, Mi)
        ct, pt = Mt.act(centres[id(thumb)]), Mt.rotation @ palm[id(thumb)]
        ci, pi = Mi.act(centres[id(index)]), Mi.rotation @ palm[id(index)]
        d = (ci - ct) / max(np.linalg.norm(ci - ct), 1e-12)
        return gap, (1.0 - d @ pt) + (1.0 + d @ pi)

    def cost(u):
        x = mid + 0.5 * span * np.tanh(u)
        g, mis = evaluate(x)
        return (g / (0.05 * scale)) ** 2 + W_ALIGN * mis + W_REG * float(np.sum(((x - x_ref) / span) ** 2))

    rng = np.random.default_rng(seed)
    best_u, best_c = None, math.inf
    for k in range(6):
        u0 = np.zeros(len(idx)) if k == 0 else rng.normal(0.0, 0.8, len(idx))
        res = minimize(cost, u0, method="Powell", options={"xtol": 1e-4, "ftol": 1e-9, "maxfev": 4000})
        if res.fun < best_c:
            best_u, best_c = res.x, float(res.fun)
    x = mid + 0.5 * span * np.tanh(best_u)
    q = np.array(q0, dtype=float)
    q[idx] = x
    return q, max(0.0, evaluate(x)[0])


def _pulp(model, c: _Chain, q_open, lower, upper, qidx) -> tuple[np.ndarray, np.ndarray]:
    """The pulp of ``c``'s tip (tip-link frame): the point a closing finger presses with first.

    With ``p`` the closing direction (:func:`_palmar`, at the open posture) and ``a`` the axis of the
    finger's last actuated joint (tip-link frame; ``p`` made orthogonal to it), the pulp is the
    support point ``argmax_x p . x`` of the section of the tip's convex collision hull by the flexion
    plane ``a . (x - centroid) = 0`` (a vertex of that section: where a hull edge crosses the plane, or
    a hull vertex on the plane, within ``1e-12`` of the hull's size). Its
    normal is the mean of the distinct outward normals of the hull faces the point lies on (one on a
    face, two on an edge, the cone's on a vertex).
    """
    data = model.createData()
    _place(model, data, q_open)
    M = data.oMf[c.tip_frame]
    jid = model.getJointId(c.actuated[-1])
    a = M.rotation.T @ (data.oMi[jid].rotation @ _joint_axis(model, jid))
    p = _palmar(model, c, q_open, lower, upper, qidx)
    p = p - (p @ a) * a
    p /= max(np.linalg.norm(p), 1e-12)
    mesh = trimesh.util.concatenate(c.tip_shapes).convex_hull
    edges = mesh.edges_unique
    h = (mesh.vertices - mesh.centroid) @ a
    on = np.abs(h) <= 1e-12 * max(float(np.ptp(mesh.vertices, axis=0).max()), 1e-9)  # hull vertices on the plane
    h = np.where(on, 0.0, h)
    h0, h1 = h[edges[:, 0]], h[edges[:, 1]]
    cross = h0 * h1 < 0  # edges crossing the plane strictly between their ends
    lam = h0[cross] / (h0[cross] - h1[cross])
    v0, v1 = mesh.vertices[edges[cross, 0]], mesh.vertices[edges[cross, 1]]
    x = np.vstack([v0 + lam[:, None] * (v1 - v0), mesh.vertices[on]])  # the section's vertices
    x = x[int(np.argmax(x @ p))]
    normals = mesh.face_normals
    offset = np.einsum("ij,ij->i", normals, mesh.triangles[:, 0])
    off = np.abs(normals @ x - offset)
    incident = off <= max(1e-9, float(off.min()))  # the hull faces whose planes hold x: those it lies on
    n = np.unique(np.round(normals[incident], 6), axis=0).sum(axis=0)
    return x, n / np.linalg.norm(n)


def _best_pair(model, thumb: _Chain, index: _Chain, q_fingers, pads, pulp) -> tuple[list, list, str]:
    """Make sure the primary pads meet at the pinch.

    The central hits stay primary when their normals are within 45 degrees of opposed and they lie
    within the index tip's half size ``s`` of each other. Otherwise the index's primary pad is its
    pulp (:func:`_pulp`, given as ``pulp``) and the thumb candidate that meets it best (least
    ``|p_t - p_i| / s + 1 + n_t . n_i`` at the pinch) becomes the thumb's primary.

    Returns:
        The reordered thumb and index candidates and a sentence saying what was done.
    """
    data = model.createData()
    _place(model, data, q_fingers)
    Mt, Mi = data.oMf[thumb.tip_frame], data.oMf[index.tip_frame]
    s = 0.5 * float(np.ptp(np.vstack([m.vertices for m in index.tip_shapes]), axis=0).max())
    T = [(Mt.act(p), Mt.rotation @ n) for p, n in pads["thumb"]]

    def fit(t: int, pi: np.ndarray, ni: np.ndarray) -> float:
        pt, nt = T[t]
        return float(np.linalg.norm(pt - pi)) / s + 1.0 + float(nt @ ni)

    if pads["thumb"] and pads["index"]:
        (pt, nt), (pi, ni) = T[0], (Mi.act(pads["index"][0][0]), Mi.rotation @ pads["index"][0][1])
        if float(nt @ ni) <= -math.cos(math.radians(45)) and float(np.linalg.norm(pt - pi)) <= s:
            return pads["thumb"], pads["index"], "the central hits face each other at the pinch"
    pi, ni = Mi.act(pulp[0]), Mi.rotation @ pulp[1]
    t = pads["thumb"]
    if t:
        a = min(range(len(T)), key=lambda k: fit(k, pi, ni))
        t = [t[a]] + t[:a] + t[a + 1 :]
    return (
        t,
        [pulp, *pads["index"]],
        "the central hits did not face each other (the tips meet end to end): the index's pulp, its most "
        "palmar point along its closing direction, and the thumb candidate meeting it best are primary",
    )


def _pads(
    model, c: _Chain, other: _Chain, q_fingers: np.ndarray, target: np.ndarray | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Pad candidates on ``c``'s tip (tip-link frame): ray hits facing ``other`` at ``q_fingers``."""
    data = model.createData()
    _place(model, data, q_fingers)
    M, Mo = data.oMf[c.tip_frame], data.oMf[other.tip_frame]
    mesh = trimesh.util.concatenate(c.tip_shapes).convex_hull
    other_c = Mo.act(np.mean(np.vstack([m.vertices for m in other.tip_shapes]), axis=0) if target is None else target)
    centre = mesh.centroid
    d = M.rotation.T @ (other_c - M.act(centre))
    jid = model.getJointId(c.actuated[-1])  # keep the ray in the finger's flexion plane (normal: that axis)
    a = M.rotation.T @ (data.oMi[jid].rotation @ _joint_axis(model, jid))
    if np.linalg.norm(d - (d @ a) * a) > 0.3 * np.linalg.norm(d):
        d = d - (d @ a) * a
    d /= np.linalg.norm(d)
    e1 = np.cross(d, [1.0, 0, 0] if abs(d[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    ext = mesh.vertices - centre
    w1, w2 = float(np.max(np.abs(ext @ e1))), float(np.max(np.abs(ext @ e2)))
    reach = 2.0 * float(np.max(np.linalg.norm(ext, axis=1)))
    offsets = [(0.0, 0.0)] + [(s * a, s * b) for s in _OFFSETS for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    out = []
    for a, b in offsets:
        origin = centre + a * w1 * e1 + b * w2 * e2 + reach * d
        locs, _, tri = mesh.ray.intersects_location([origin], [-d])
        if not len(locs):
            continue
        k = int(np.argmax(locs @ d))
        n = mesh.face_normals[tri[k]]
        if n @ d < math.cos(math.radians(60)):
            continue
        out.append((locs[k], n / np.linalg.norm(n)))
    return out
