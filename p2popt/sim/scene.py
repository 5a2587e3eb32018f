"""MuJoCo scene of one hand and one object, built in code once and reset between trials.

:func:`build_scene` turns a :class:`~p2popt.hands.Hand` and a :class:`~p2popt.objects.GraspObject`
into a compiled ``MjModel``:

* **Hand**: the hand's URDF parsed by MuJoCo (visual geometry dropped, mesh paths made absolute,
  ``balanceinertia`` on so that inertias MuJoCo would reject, e.g. Allegro's, compile), its root link
  a free body welded to a mocap body (``p2popt_wrist_target``) that the protocol moves. Every
  actuated joint gets a position actuator (``act:<joint>``, ctrl in ``hand.joint_names`` order);
  URDF mimic joints become MuJoCo joint-equality constraints, so they follow their leader. Hand
  bodies are gravity-compensated. Hand geoms use the protocol's stiff ``solref``/``solimp``.
* **Object**: a free body ``p2popt_object`` whose frame is at the object's centroid with the world's
  axes, made of convex mesh pieces (the object's pieces, or CoACD parts for a non-convex mesh), with a
  uniform density giving the requested mass.
* **Table** (table protocol only): the plane ``z = 0``.

Quaternions crossing into MuJoCo are **wxyz**. :class:`Scene` keeps the address maps needed to put a
hand configuration ``(world_T_wrist, q_fingers)`` into ``qpos``/``ctrl``/``mocap`` and to read the
object pose back.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

from p2popt import tol
from p2popt.errors import BadInputError, HandError
from p2popt.hands.loader import resolve_mesh_uri
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject, coacd_parts
from p2popt.results import quat_wxyz_from_matrix
from p2popt.sim.params import DEFAULT_MASS, SceneParams, check_protocol, effective_actuation

__all__ = ["OBJECT_BODY", "WRIST_TARGET", "Scene", "add_object_and_table", "build_scene", "object_pieces"]

#: Name of the mocap body that drives the wrist.
WRIST_TARGET = "p2popt_wrist_target"
#: Name of the object body.
OBJECT_BODY = "p2popt_object"
_ROOT_JOINT = "p2popt_root"
_TABLE = "p2popt_table"
#: A mesh whose volume is within this fraction of its hull's volume is treated as convex [-].
_CONVEX_VOLUME_RATIO = 0.999
#: CoACD settings for simulation pieces: the project's concavity threshold with a shallower tree search
#: than CoACD's defaults (M4 nut: 11 pieces in 3 s instead of 10 in 36 s, hulls 2.6 % over the mesh volume).
_COACD_SEARCH = {
    "threshold": tol.COACD_CONCAVITY,
    "resolution": 500,
    "mcts_iterations": 30,
    "mcts_nodes": 10,
    "mcts_max_depth": 2,
    "seed": 0,
}
#: Simulation pieces already computed in this process, keyed by mesh content.

_INTEGRATORS = {
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


@dataclass(frozen=True)
class _Mimic:
    """A joint following another: ``q_follower = sum_k poly[k] q_leader^k``."""

    follower_qadr: int
    leader_qadr: int
    poly: np.ndarray


@dataclass(eq=False)
class Scene:
    """A compiled scene and the index maps to drive it.

    Attributes:
        hand: the hand.
        obj: the object.
        protocol: ``free`` (gravity off, no table) or ``table`` (gravity on, table at ``z = 0``).
        mass: object mass [kg].
        params: the scene parameters.
        model: the compiled ``MjModel`` (shared by every trial).
        data: its ``MjData`` (reset for every trial).
        finger_qadr: ``(nq_fingers,)`` qpos addresses of ``hand.joint_names``.
        root_qadr: qpos address of the hand's free joint (position, then quaternion wxyz).
        object_qadr: qpos address of the object's free joint.
        object_dofadr: qvel address of the object's free joint (linear velocity, world frame, then
            angular velocity, body frame).
        object_body: body id of the object (its ``xfrc_applied`` row takes the external force).
        mocap: mocap index of the wrist target.
        hand_geom: ``(ngeom,)`` bool, geoms of the hand that collide.
        object_geom: ``(ngeom,)`` bool, geoms of the object.
        table_geom: geom id of the table, or -1.
        object_pose0: ``(7,)`` rest pose of the object ``[p (3) m, quat wxyz (4)]``.
        n_pieces: number of convex pieces of the object.
        decomposition: how the pieces were obtained (``pieces``, ``hull`` or ``coacd``).
    """

    hand: Hand
    obj: GraspObject
    protocol: str
    mass: float
    params: SceneParams
    model: mujoco.MjModel
    data: mujoco.MjData
    finger_qadr: np.ndarray
    root_qadr: int
    object_qadr: int
    object_dofadr: int
    object_body: int
    mocap: int
    hand_geom: np.ndarray
    object_geom: np.ndarray
    table_geom: int
    object_pose0: np.ndarray
    n_pieces: int
    decomposition: str
    mimics: tuple[_Mimic, ...] = ()

    def set_state(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray) -> None:
        """Fresh reset: hand at ``(world_T_wrist (4, 4), q_fingers (nq_fingers,))`` with the mocap target
        and the position targets there, object at rest, no applied forces; runs ``mj_forward``.
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        pos = np.asarray(world_T_wrist[:3, 3], dtype=float)
        quat = quat_wxyz_from_matrix(world_T_wrist[:3, :3])
        r = self.root_qadr
        d.qpos[r : r + 3] = pos
        d.qpos[r + 3 : r + 7] = quat
        d.qpos[self.finger_qadr] = q_fingers
        for mm in self.mimics:
            d.qpos[mm.follower_qadr] = np.polyval(mm.poly[::-1], d.qpos[mm.leader_qadr])
        o = self.object_qadr
        d.qpos[o : o + 7] = self.object_pose0
        d.mocap_pos[self.mocap] = pos
        d.mocap_quat[self.mocap] = quat
        d.ctrl[:] = q_fingers
        mujoco.mj_forward(m, d)

    def set_targets(self, position: np.ndarray, quat_wxyz: np.ndarray, q_fingers: np.ndarray) -> None:
        """Move the wrist target to ``position (3,)``, ``quat_wxyz (4,)`` and the joint targets to
        ``q_fingers (nq_fingers,)`` [rad or m].
        """
        self.data.mocap_pos[self.mocap] = position
        self.data.mocap_quat[self.mocap] = quat_wxyz
        self.data.ctrl[:] = q_fingers

    def object_pose(self) -> np.ndarray:
        """Current object pose ``(7,)``: position [m] and quaternion wxyz."""
        o = self.object_qadr
        return self.data.qpos[o : o + 7].copy()

    def penetration(self) -> tuple[float, float]:
        """Deepest current ``(hand-object, hand-table)`` penetration [m] (>= 0) from MuJoCo's contacts."""
        d = self.data
        n = d.ncon
        if n == 0:
            return 0.0, 0.0
        geoms = d.contact.geom[:n]
        dist = d.contact.dist[:n]
        g1, g2 = geoms[:, 0], geoms[:, 1]
        hand1, hand2 = self.hand_geom[g1], self.hand_geom[g2]
        ho = (hand1 & self.object_geom[g2]) | (hand2 & self.object_geom[g1])
        ht = (hand1 & (g2 == self.table_geom)) | (hand2 & (g1 == self.table_geom))
        pen_o = float(max(0.0, -dist[ho].min())) if ho.any() else 0.0
        pen_t = float(max(0.0, -dist[ht].min())) if ht.any() else 0.0
        return pen_o, pen_t


def set_options(spec: mujoco.MjSpec, params: SceneParams, gravity: bool = True) -> None:
    """Set ``spec.option`` from ``params``: timestep [s], integrator, friction cone, impratio, noslip
    iterations, and gravity ``(0, 0, -params.gravity)`` [m/s^2] (zero when ``gravity`` is false).
    """
    opt = spec.option
    opt.timestep = params.timestep
    opt.integrator = _INTEGRATORS[params.integrator]
    opt.cone = _CONES[params.cone]
    opt.impratio = params.impratio
    opt.noslip_iterations = params.noslip_iterations
    opt.gravity = [0.0, 0.0, -params.gravity] if gravity else [0.0, 0.0, 0.0]


# ---------------------------------------------------------------------------------------------- URDF
def _hand_urdf_for_mujoco(hand: Hand, keep_visual: bool = False) -> tuple[str, str]:
    """The hand URDF rewritten for MuJoCo, and the name of its root link.

    Visual elements are removed (kept as non-colliding geoms with ``keep_visual``), mesh file names
    made absolute, any ``<mujoco>`` block replaced by a
    compiler block with ``balanceinertia``, and a ``floating`` joint from a dummy world link makes the
    root link a free body (MuJoCo otherwise fuses a URDF root into the world).
    """
    try:
        robot = ET.parse(hand.urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise HandError(f"cannot read hand URDF '{hand.urdf_path}': {exc}") from exc
    for block in robot.findall("mujoco"):
        robot.remove(block)
    if not keep_visual:
        for link in robot.findall("link"):
            for vis in link.findall("visual"):
                link.remove(vis)
    urdf_dir = hand.urdf_path.parent
    for mesh in robot.iter("mesh"):
        fn = mesh.get("filename", "")
        path = resolve_mesh_uri(fn, urdf_dir, hand.package_dirs)
        if path is None:
            raise HandError(
                f"collision mesh '{fn}' of hand URDF '{hand.urdf_path}' not found (looked next to the URDF "
                f"and in {', '.join(str(p) for p in hand.package_dirs)})"
            )
        mesh.set("filename", str(path))
    children = {j.find("child").get("link") for j in robot.findall("joint") if j.find("child") is not None}
    roots = [link.get("name") for link in robot.findall("link") if link.get("name") not in children]
    if len(roots) != 1:
        raise HandError(f"hand URDF '{hand.urdf_path}' must have exactly one root link, found {roots}")
    root = roots[0]
    block = ET.Element("mujoco")
    ET.SubElement(
        block,
        "compiler",
        balanceinertia="true",
        discardvisual="false" if keep_visual else "true",
        strippath="false",
        fusestatic="true",
    )
    robot.insert(0, block)
    ET.SubElement(robot, "link", name="p2popt_world")
    joint = ET.SubElement(robot, "joint", name=_ROOT_JOINT, type="floating")
    ET.SubElement(joint, "parent", link="p2popt_world")
    ET.SubElement(joint, "child", link=root)
    return ET.tostring(robot, encoding="unicode"), root


# ------------------------------------------------------------------- DexGraspBench's Allegro model
#: DexGraspBench's Allegro (MuJoCo Menagerie ``wonik_allegro``) distal collision geometry, in the distal
#: link frame [m]: ``distal link -> (box half sizes, box centre z, tip link, capsule radius, capsule half
#: length, capsule centre z)``. Its other collision boxes equal the URDF's.
DEXGRASPBENCH_ALLEGRO_TIPS: dict[str, tuple[tuple[float, float, float], float, str, float, float, float]] = {
    "link_3.0": ((0.0098, 0.01375, 0.008), 0.008, "link_3.0_tip", 0.012, 0.010, 0.019),
    "link_7.0": ((0.0098, 0.01375, 0.008), 0.008, "link_7.0_tip", 0.012, 0.010, 0.019),
    "link_11.0": ((0.0098, 0.01375, 0.008), 0.008, "link_11.0_tip", 0.012, 0.010, 0.019),
    "link_15.0": ((0.0098, 0.01375, 0.0157), 0.0157, "link_15.0_tip", 0.012, 0.008, 0.035),
}
#: Links Menagerie's Allegro excludes from colliding with the palm (the finger bases and the thumb's first two).
DEXGRASPBENCH_ALLEGRO_EXCLUDE = ("link_0.0", "link_4.0", "link_8.0", "link_12.0", "link_13.0")
#: Density of DexGraspBench's (Menagerie's) Allegro links, applied to the visual meshes [kg/m^3].
DEXGRASPBENCH_ALLEGRO_DENSITY = 800.0


def _gains(hand: Hand, params: SceneParams) -> tuple[float, float]:
    """One revolute and one prismatic position gain for a hand (the median of its drives)."""
    from p2popt.hands.model import DEFAULT_ACTUATORS
    from p2popt.sim.params import _prismatic

    kp = effective_actuation(hand, params).kp
    slide = _prismatic(hand)
    rev = float(np.median(kp[~slide])) if (~slide).any() else float(DEFAULT_ACTUATORS["kp"])
    pri = float(np.median(kp[slide])) if slide.any() else float(DEFAULT_ACTUATORS["kp_prismatic"])
    return rev, pri


def _has_links(hand: Hand, table: dict) -> bool:
    names = {f.name for f in hand.model.frames}
    return all(k in names and v[2] in names for k, v in table.items())


def _dexgraspbench_allegro(spec: mujoco.MjSpec) -> set[str]:
    """Turn the URDF Allegro of ``spec`` (parsed with its visuals) into DexGraspBench's model.

    Link masses and inertias come from the visual meshes at 800 kg/m^3 (collision geoms massless,
    ``inertiafromgeom``), the distal boxes are shortened and the 12 mm tip spheres become Menagerie's
    capsules; the hand's links collide with each other except the palm with the finger bases and the
    thumb's first two links, as there. Returns the names given to the (non-colliding) visual geoms.
    """
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    visual: set[str] = set()
    for k, g in enumerate(spec.geoms):
        if g.contype == 0 and g.conaffinity == 0:
            g.name = g.name or f"p2popt_visual{k}"
            g.density = DEXGRASPBENCH_ALLEGRO_DENSITY
            visual.add(g.name)
        else:
            g.density = 0.0
    bodies = {b.name: b for b in spec.bodies}
    for distal, (half, zc, tip, r, hl, zcap) in DEXGRASPBENCH_ALLEGRO_TIPS.items():
        boxes = [g for g in bodies[distal].geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX]
        spheres = [g for g in bodies[tip].geoms if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
        tip_body = bodies[tip]
        if len(boxes) != 1 or len(spheres) != 1 or not np.allclose(tip_body.quat, [1, 0, 0, 0]):
            raise HandError(
                f"hand URDF link '{distal}' does not have the Allegro layout DexGraspBench's model replaces"
            )
        boxes[0].size = list(half)
        boxes[0].pos = [0.0, 0.0, zc]
        sph = spheres[0]
        sph.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        sph.size = [r, hl, 0.0]
        sph.pos = (np.array([0.0, 0.0, zcap]) - np.asarray(tip_body.pos)).tolist()
    for link in DEXGRASPBENCH_ALLEGRO_EXCLUDE:  # Menagerie's palm-finger exclusions (it self-collides otherwise)
        spec.add_exclude(bodyname1="palm_link", bodyname2=link)
    return visual


# ------------------------------------------------------------------------------------------- object
def object_pieces(obj: GraspObject, decomposition: str = "auto") -> tuple[list[trimesh.Trimesh], str]:
    """Convex collision pieces of an object for simulation, world frame [m].

    Args:
        obj: the object.
        decomposition: ``auto`` (the object's pieces when there are several, its hull when the mesh is
            convex, else CoACD), ``pieces`` or ``coacd``.

    Returns:
        The pieces and the name of the method used (``pieces``, ``hull`` or ``coacd``).
    """
    if decomposition == "pieces" or (decomposition == "auto" and len(obj.pieces) > 1):
        return list(obj.pieces), "pieces"
    if decomposition == "auto":
        hull = obj.mesh.convex_hull
        if not obj.watertight or obj.mesh.volume >= _CONVEX_VOLUME_RATIO * hull.volume:
            return [hull], "hull"
    return [piece.copy() for piece in _coacd_pieces(obj.mesh)], "coacd"


def _coacd_pieces(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, ...]:
    """CoACD convex pieces of ``mesh`` with the simulator's fast search settings (memoised by
    :func:`p2popt.objects.coacd_parts`).
    """
    hint = "simulate with SceneParams(decomposition='pieces') instead"
    parts = coacd_parts(mesh, hint, **_COACD_SEARCH)
    return tuple(trimesh.Trimesh(v, f, process=True).convex_hull for v, f in parts)


# -------------------------------------------------------------------------------------------- build
def build_scene(
    hand: Hand,
    obj: GraspObject,
    protocol: str = "free",
    mass: float = DEFAULT_MASS,
    params: SceneParams | None = None,
) -> Scene:
    """Build and compile the MuJoCo scene of ``hand`` and ``obj`` (do this once per pair).

    Args:
        hand: the hand.
        obj: the object, world frame (on the table, ``obj.on_table``, for the table protocol).
        protocol: ``free`` or ``table``.
        mass: object mass [kg].
        params: scene parameters (defaults: the DexGraspBench protocol).

    Raises:
        BadInputError: unknown protocol, bad mass or parameters, or the table protocol for an object
            that is not on the table.
        HandError: the hand URDF cannot be compiled by MuJoCo.
    """
    params = params or SceneParams()
    params.check()
    check_protocol(protocol, mass)
    table = protocol == "table"
    if table and not obj.on_table:
        raise BadInputError(
            f"the table protocol needs an object resting on the table; '{obj.name}' was loaded without "
            "--table (solve with --table, or validate with --protocol free)"
        )
    own: set[str] = set()  # joints whose actuator, damping and armature come from the hand's own MJCF
    visual: set[str] = set()  # non-colliding geoms kept for their mass (DexGraspBench's Allegro model)
    dgb_model = False
    if hand.mjcf_path is not None:  # an MJCF hand: start from its model (contact and actuator parameters kept)
        from p2popt.hands.mjcf import scene_spec

        kp, kp_slide = _gains(hand, params)
        spec, root_link, own = scene_spec(hand, _ROOT_JOINT, kp, kp_slide)
    else:
        dgb_model = params.hand_model == "dexgraspbench" and _has_links(hand, DEXGRASPBENCH_ALLEGRO_TIPS)
        xml, root_link = _hand_urdf_for_mujoco(hand, keep_visual=dgb_model)
        try:
            spec = mujoco.MjSpec.from_string(xml)
        except Exception as exc:  # MuJoCo raises ValueError with the compiler's message
            raise HandError(f"MuJoCo cannot parse hand URDF '{hand.urdf_path}': {exc}") from exc
        if dgb_model:
            visual = _dexgraspbench_allegro(spec)

    set_options(spec, params, gravity=table)

    friction = [params.friction[0], params.friction[1], 0.0001]
    for g in spec.geoms if hand.mjcf_path is None else ():  # so far only the hand's geoms exist
        if g.name in visual:
            continue
        g.contype = 1
        g.conaffinity = 1 if params.self_collision or dgb_model else 0  # DexGraspBench's hand self-collides
        g.condim = params.condim
        g.friction = friction
        g.solref = list(params.hand_solref)
        g.solimp = [*params.hand_solimp, 0.5, 2.0]
    for b in spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    actuated = set(hand.joint_names)
    drives = effective_actuation(hand, params)
    index = {jn: i for i, jn in enumerate(hand.joint_names)}
    for j in spec.joints:
        if j.name == _ROOT_JOINT or j.name in own or (hand.mjcf_path is not None and j.name not in actuated):
            continue
        i = index.get(j.name)  # a mimic follower takes the hand's typical values
        damping = drives.damping[i] if i is not None else float(np.median(drives.damping))
        armature = drives.armature[i] if i is not None else float(np.median(drives.armature))
        j.damping = [float(damping), 0.0, 0.0]  # linear term only
        j.armature = float(armature)
        j.frictionloss = params.joint_frictionloss
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE  # limits live on the actuators
    for jn in hand.joint_names if hand.mjcf_path is None else ():  # scene_spec added an MJCF hand's actuators
        j = spec.joint(jn)
        if j is None:
            raise HandError(f"joint '{jn}' of hand {hand.name} is not in MuJoCo's model of '{hand.urdf_path}'")
        i = index[jn]
        act = spec.add_actuator(name=f"act:{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(drives.kp[i]))
        act.ctrlrange = list(j.range)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        f = float(drives.force_limit[i])
        if np.isfinite(f):
            act.forcerange = [-f, f]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        else:
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE

    spec.worldbody.add_body(name=WRIST_TARGET, mocap=True)
    weld = spec.add_equality(
        type=mujoco.mjtEq.mjEQ_WELD, name1=WRIST_TARGET, name2=root_link, objtype=mujoco.mjtObj.mjOBJ_BODY
    )
    weld_data = np.array(weld.data, dtype=float)  # [anchor (3), relpos (3), relquat wxyz (4), torquescale, ...]
    weld_data[0:10] = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0]  # the root sits exactly on the target
    weld.data = weld_data

    pieces, method, centre = add_object_and_table(spec, obj, mass, params, table)

    try:
        model = spec.compile()
    except Exception as exc:
        raise HandError(f"MuJoCo cannot compile the scene of hand {hand.name} and '{obj.name}': {exc}") from exc
    data = mujoco.MjData(model)

    finger_qadr = np.array([model.jnt_qposadr[model.joint(jn).id] for jn in hand.joint_names], dtype=int)
    mimics = []
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
            continue
        follower, leader = int(model.eq_obj1id[e]), int(model.eq_obj2id[e])
        if model.joint(follower).name in actuated or leader < 0:
            continue
        mimics.append(
            _Mimic(int(model.jnt_qposadr[follower]), int(model.jnt_qposadr[leader]), model.eq_data[e, :5].copy())
        )
    object_body = model.body(OBJECT_BODY).id
    geom_body = model.geom_bodyid
    object_geom = geom_body == object_body
    hand_geom = (geom_body != 0) & ~object_geom & (model.geom_contype != 0)
    table_geom = model.geom(_TABLE).id if table else -1
    object_joint = model.joint(f"{OBJECT_BODY}_free").id
    object_qadr = int(model.jnt_qposadr[object_joint])
    return Scene(
        hand=hand,
        obj=obj,
        protocol=protocol,
        mass=float(mass),
        params=params,
        model=model,
        data=data,
        finger_qadr=finger_qadr,
        root_qadr=int(model.jnt_qposadr[model.joint(_ROOT_JOINT).id]),
        object_qadr=object_qadr,
        object_dofadr=int(model.jnt_dofadr[object_joint]),
        object_body=object_body,
        mocap=int(model.body_mocapid[model.body(WRIST_TARGET).id]),
        hand_geom=hand_geom,
        object_geom=object_geom,
        table_geom=table_geom,
        object_pose0=np.concatenate([centre, [1.0, 0.0, 0.0, 0.0]]),
        n_pieces=len(pieces),
        decomposition=method,
        mimics=tuple(_sorted_mimics(mimics)),
    )


def add_object_and_table(
    spec: mujoco.MjSpec, obj: GraspObject, mass: float, params: SceneParams, table: bool
) -> tuple[list, str, np.ndarray]:
    """Add the object (free body :data:`OBJECT_BODY` at its centroid, convex pieces of uniform density
    giving ``mass`` [kg]) and, with ``table``, the plane ``z = 0`` to a scene spec.

    Returns:
        ``(pieces, decomposition method, centre (3,) [m])``.
    """
    friction = [params.friction[0], params.friction[1], 0.0001]
    pieces, method = object_pieces(obj, params.decomposition)
    shapes = [(_primitive(piece) if params.primitives else None, piece) for piece in pieces]
    volume = float(sum(_volume(prim, piece) for prim, piece in shapes))
    if not volume > 0:
        raise BadInputError(f"object '{obj.name}' has no volume to simulate")
    centre = np.asarray(obj.centroid, dtype=float)
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=centre.tolist(), quat=[1, 0, 0, 0])
    body.add_freejoint(name=f"{OBJECT_BODY}_free")
    for k, (primitive, piece) in enumerate(shapes):
        name = f"{OBJECT_BODY}_piece{k}"
        geom = {"name": name, "density": mass / volume, "contype": 1, "conaffinity": 1}
        geom.update(condim=params.condim, friction=friction)
        if primitive is not None:
            kind, size, world_T_geom = primitive
            centre_T_geom = world_T_geom.copy()
            centre_T_geom[:3, 3] -= centre
            body.add_geom(
                type=kind,
                size=size,
                pos=centre_T_geom[:3, 3].tolist(),
                quat=quat_wxyz_from_matrix(centre_T_geom[:3, :3]).tolist(),
                **geom,
            )
            continue
        spec.add_mesh(
            name=name,
            uservert=(np.asarray(piece.vertices) - centre).ravel().tolist(),
            userface=np.asarray(piece.faces).ravel().tolist(),
        )
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, **geom)
    if table:
        spec.worldbody.add_geom(
            name=_TABLE,
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0, 0, 1],
            contype=1,
            conaffinity=1,
            condim=params.condim,
            friction=friction,
        )

    return pieces, method, centre


def _primitive(piece: trimesh.Trimesh) -> tuple[int, list[float], np.ndarray] | None:
    """``(geom type, size, world_T_geom (4, 4))`` when a convex piece is a box or a sphere, else None.

    A box: 8 hull vertices filling their oriented bounding box (volumes equal to 1e-6). A sphere: at
    least 100 hull vertices all at one distance ``r`` from the centroid (to 1e-6 relative); the MuJoCo
    sphere has that radius, i.e. it circumscribes the facets (by 0.24 % of ``r`` for a 3-subdivision
    icosphere). Analytic box and sphere contacts are several times cheaper than mesh contacts.
    """
    verts = np.asarray(piece.vertices, dtype=float)
    if len(verts) == 8:
        obb = piece.bounding_box_oriented
        if abs(obb.volume - piece.volume) <= 1e-6 * obb.volume:
            T = np.array(obb.primitive.transform, dtype=float)
            return mujoco.mjtGeom.mjGEOM_BOX, (0.5 * np.asarray(obb.primitive.extents)).tolist(), T
    if len(verts) >= 100:
        c = verts.mean(axis=0)
        r = np.linalg.norm(verts - c, axis=1)
        ball = 4.0 / 3.0 * np.pi * r.max() ** 3
        if r.max() - r.min() <= 1e-6 * r.max() and piece.volume >= 0.98 * ball:
            T = np.eye(4)
            T[:3, 3] = c
            return mujoco.mjtGeom.mjGEOM_SPHERE, [float(r.max()), 0.0, 0.0], T
    return None


def _volume(primitive: tuple | None, piece: trimesh.Trimesh) -> float:
    """Volume [m^3] of a piece as simulated (the analytic primitive's when there is one)."""
    if primitive is None:
        return float(piece.volume)
    kind, size, _ = primitive
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return 8.0 * size[0] * size[1] * size[2]
    return 4.0 / 3.0 * np.pi * size[0] ** 3


def _sorted_mimics(mimics: list[_Mimic]) -> list[_Mimic]:
    """Order mimic joints so that a follower's leader is set before it (chains of mimics)."""
    followers = {m.follower_qadr for m in mimics}
    done: set[int] = set()
    out: list[_Mimic] = []
    pending = list(mimics)
    while pending:
        ready = [m for m in pending if m.leader_qadr not in followers or m.leader_qadr in done]
        if not ready:  # a cycle: keep the given order
            out += pending
            break
        for m in ready:
            out.append(m)
            done.add(m.follower_qadr)
            pending.remove(m)
    return out
