"""MuJoCo validation of a hand on an arm: the arm on its base with its servos, no mocap wrist.

**Scene** (:func:`build_arm_scene`): one URDF made of the arm's and the hand's (visual geometry
dropped, mesh paths absolute), the arm base fixed at ``world_T_base`` and the hand's root welded to
the flange by the mount; the arm's collision cylinders become capsules (as p2popt reads them). Every
arm joint has a position servo with the arm YAML's gain, damping, armature and torque limit; the hand
joints get the hand's drives (as :func:`p2popt.sim.scene.build_scene`). Arm and hand bodies are
gravity-compensated (as the xArm's controller does), the object is not. Contacts: the hand touches the
object and the table; the arm's capsules touch the object and the table (never the hand); the object
and the table are built by :func:`p2popt.sim.scene.add_object_and_table`.

**Protocol** (the table protocol, executed by the arm): from the arm's home posture the servo targets
follow the grasp's 19-joint motion (:mod:`p2popt.problems.arm_motion`: approach, descend, pre-grasp,
parallel closing, squeeze, 10 cm lift, linearly interpolated between its samples), then hold still for
``settle`` seconds; then, from that state, each lateral test force (``force_per_kg * mass`` newtons,
``+x, -x, +y, -y``) acts on the object for ``hold_steps`` while gravity pulls (the same hold and
success rule as :class:`p2popt.sim.validate.GraspSimulator`: within ``max_displacement`` and
``max_rotation`` of the object's pose before the hand closed, raised by the lift). The outcome's
``pregrasp_table_penetration`` is the deepest hand-table contact MuJoCo saw while the arm approached and
descended; ``pregrasp_penetration`` (hand-object) is not measured (NaN): the motion was FCL-checked.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from p2popt.arms import ArmHand
from p2popt.errors import BadInputError, HandError
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject
from p2popt.results import Grasp, SolveResult
from p2popt.sim.params import DEFAULT_MASS, SceneParams, directions, effective_actuation
from p2popt.sim.scene import _ROOT_JOINT, OBJECT_BODY, _hand_urdf_for_mujoco, add_object_and_table, set_options
from p2popt.sim.validate import GraspSimulator, ValidationOutcome, with_outcomes

__all__ = ["ArmGraspSimulator", "ArmScene", "arm_hand_for", "arm_hand_urdf", "build_arm_scene", "validate_arm_result"]

_TABLE = "p2popt_table"


@dataclass(eq=False)
class ArmScene:
    """A compiled arm + hand + object + table scene and its address maps.

    Attributes:
        arm_hand: the mounted hand.
        model, data: MuJoCo's model and data.
        joint_qadr: ``(19,)`` qpos addresses of ``arm_hand.joint_names``.
        object_qadr, object_dofadr, object_body: the object's free joint and body.
        arm_geom, hand_geom, object_geom: ``(ngeom,)`` masks; table_geom: the plane's id.
        object_pose0: ``(7,)`` rest pose of the object (position, quaternion wxyz).
    """

    arm_hand: ArmHand
    model: mujoco.MjModel
    data: mujoco.MjData
    joint_qadr: np.ndarray
    object_qadr: int
    object_dofadr: int
    object_body: int
    arm_geom: np.ndarray
    hand_geom: np.ndarray
    object_geom: np.ndarray
    table_geom: int
    object_pose0: np.ndarray

    def set_state(self, q: np.ndarray) -> None:
        """Fresh reset: joints and servo targets at ``q`` ``(19,)``, the object at rest; ``mj_forward``."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.joint_qadr] = q
        d.qpos[self.object_qadr : self.object_qadr + 7] = self.object_pose0
        d.ctrl[:] = q
        mujoco.mj_forward(m, d)

    def set_targets(self, q: np.ndarray) -> None:
        """Servo targets ``(19,)`` [rad]."""
        self.data.ctrl[:] = q

    def joints(self) -> np.ndarray:
        """Current joints ``(19,)`` [rad]."""
        return self.data.qpos[self.joint_qadr].copy()

    def object_pose(self) -> np.ndarray:
        """Current object pose ``(7,)``: position [m], quaternion wxyz."""
        o = self.object_qadr
        return self.data.qpos[o : o + 7].copy()

    def penetration(self) -> dict[str, float]:
        """Deepest current penetration [m] (>= 0) of the arm and the hand into the table and the object."""
        d = self.data
        out = {"arm_table": 0.0, "arm_object": 0.0, "hand_table": 0.0}
        for k in range(d.ncon):
            g1, g2 = d.contact.geom[k]
            dist = float(d.contact.dist[k])
            for a, b in ((g1, g2), (g2, g1)):
                if self.arm_geom[a] and b == self.table_geom:
                    out["arm_table"] = max(out["arm_table"], -dist)
                elif self.arm_geom[a] and self.object_geom[b]:
                    out["arm_object"] = max(out["arm_object"], -dist)
                elif self.hand_geom[a] and b == self.table_geom:
                    out["hand_table"] = max(out["hand_table"], -dist)
        return out


def _fixed(robot: ET.Element, name: str, parent: str, child: str, T: np.ndarray) -> None:
    j = ET.SubElement(robot, "joint", name=name, type="fixed")
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    rpy = pin.rpy.matrixToRpy(np.asarray(T[:3, :3], dtype=float))
    ET.SubElement(
        j, "origin", xyz=" ".join(f"{v:.17g}" for v in T[:3, 3]), rpy=" ".join(f"{v:.17g}" for v in rpy)
    )


def arm_hand_urdf(arm_hand: ArmHand) -> str:
    """One URDF of the arm (base at ``world_T_base``) with the hand on its flange, for MuJoCo."""
    hand_xml, root = _hand_urdf_for_mujoco(arm_hand.hand)
    hand = ET.fromstring(hand_xml)
    try:
        arm = ET.parse(arm_hand.arm.urdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise HandError(f"cannot read arm URDF '{arm_hand.arm.urdf_path}': {exc}") from exc
    robot = ET.Element("robot", name=f"p2popt_{arm_hand.arm.name}_{arm_hand.hand.name}")
    ET.SubElement(
        ET.SubElement(robot, "mujoco"),
        "compiler",
        balanceinertia="true",
        discardvisual="true",
        strippath="false",
        fusestatic="false",
    )
    ET.SubElement(robot, "link", name="p2popt_world")
    for el in arm:
        if el.tag in ("link", "joint", "material"):
            for v in el.findall("visual"):
                el.remove(v)
            robot.append(el)
    for el in hand:
        if el.tag == "mujoco" or el.get("name") in ("p2popt_world", _ROOT_JOINT):
            continue
        robot.append(el)
    _fixed(robot, "p2popt_base", "p2popt_world", arm_hand.arm.base_link, arm_hand.world_T_base)
    _fixed(robot, "p2popt_mount", arm_hand.arm.flange_link, root, arm_hand.mount)
    return ET.tostring(robot, encoding="unicode")


def build_arm_scene(
    arm_hand: ArmHand, obj: GraspObject, mass: float = DEFAULT_MASS, params: SceneParams | None = None
) -> ArmScene:
    """Build and compile the arm scene (module docstring); once per arm/hand/object.

    Raises:
        BadInputError: the object is not on the table, or bad parameters.
        HandError: MuJoCo cannot compile the models.
    """
    params = params or SceneParams()
    params.check()
    if not obj.on_table:
        raise BadInputError("the arm scene needs the object resting on the table (solve with --arm)")
    ah = arm_hand
    try:
        spec = mujoco.MjSpec.from_string(arm_hand_urdf(ah))
    except Exception as exc:  # MuJoCo raises ValueError with the compiler's message
        raise HandError(f"MuJoCo cannot parse the {ah.arm.name} + {ah.hand.name} model: {exc}") from exc
    set_options(spec, params)

    friction = [params.friction[0], params.friction[1], 0.0001]
    arm_links = {f.name for f in ah.arm.model.frames if f.type == pin.FrameType.BODY}
    for g in spec.geoms:
        body = g.parent.name
        if body in arm_links:  # the arm: capsules touching the object and the table, never the hand
            if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE  # same (radius, half-length) convention
            g.contype, g.conaffinity = 2, 0
        else:  # the hand, as build_scene
            g.contype = 1
            g.conaffinity = 0 if not params.self_collision else 1
            g.solref = list(params.hand_solref)
            g.solimp = [*params.hand_solimp, 0.5, 2.0]
        g.condim = params.condim
        g.friction = friction
    for b in spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    drives = effective_actuation(ah.hand, params)
    servos = ah.arm.servos
    for i, jn in enumerate(ah.joint_names):
        j = spec.joint(jn)
        if j is None:
            raise HandError(f"joint '{jn}' is not in MuJoCo's model of {ah.arm.name} + {ah.hand.name}")
        if i < ah.n_arm:
            kp, damping, armature, f = (servos.kp[i], servos.damping[i], servos.armature[i], servos.force_limit[i])
        else:
            k = i - ah.n_arm
            kp, damping, armature, f = (drives.kp[k], drives.damping[k], drives.armature[k], drives.force_limit[k])
        j.damping = [float(damping), 0.0, 0.0]
        j.armature = float(armature)
        j.frictionloss = params.joint_frictionloss if i >= ah.n_arm else 0.0
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act = spec.add_actuator(name=f"act:{jn}", target=jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=float(kp))
        act.ctrlrange = list(j.range)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        if np.isfinite(f):
            act.forcerange = [-float(f), float(f)]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    pieces, _, centre = add_object_and_table(spec, obj, mass, params, table=True)
    for g in spec.geoms:  # the object and the table also meet the arm (contype 2)
        if g.name.startswith(OBJECT_BODY) or g.name == _TABLE:
            g.conaffinity = 3
    try:
        model = spec.compile()
    except Exception as exc:
        raise HandError(f"MuJoCo cannot compile the arm scene of '{obj.name}': {exc}") from exc
    data = mujoco.MjData(model)
    qadr = np.array([model.jnt_qposadr[model.joint(jn).id] for jn in ah.joint_names], dtype=int)
    object_body = model.body(OBJECT_BODY).id
    gb = model.geom_bodyid
    arm_bodies = {model.body(n).id for n in arm_links if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) >= 0}
    arm_geom = np.array([b in arm_bodies for b in gb])
    object_geom = gb == object_body
    table_geom = model.geom(_TABLE).id
    hand_geom = (gb != 0) & ~object_geom & ~arm_geom & (model.geom_contype != 0)
    hand_geom[table_geom] = False
    joint = model.joint(f"{OBJECT_BODY}_free").id
    return ArmScene(
        arm_hand=ah,
        model=model,
        data=data,
        joint_qadr=qadr,
        object_qadr=int(model.jnt_qposadr[joint]),
        object_dofadr=int(model.jnt_dofadr[joint]),
        object_body=object_body,
        arm_geom=arm_geom,
        hand_geom=hand_geom,
        object_geom=object_geom,
        table_geom=table_geom,
        object_pose0=np.concatenate([centre, [1.0, 0.0, 0.0, 0.0]]),
    )


class ArmGraspSimulator:
    """The table protocol executed by the arm (module docstring), on one compiled scene.

    Args:
        arm_hand: the mounted hand (base pose and mount included).
        obj: the object on the table.
        mass: object mass [kg].
        params: scene and protocol parameters (force, hold, success limits as the hand's protocol).
        settle: still time after the lift, before the test forces [s].
    """

    protocol = "table"

    def __init__(
        self,
        arm_hand: ArmHand,
        obj: GraspObject,
        mass: float = DEFAULT_MASS,
        params: SceneParams | None = None,
        settle: float = 0.2,
    ) -> None:
        self.params = params or SceneParams()
        self.scene = build_arm_scene(arm_hand, obj, mass, self.params)
        self.arm_hand, self.obj, self.mass, self.settle = arm_hand, obj, float(mass), float(settle)
        self._directions = directions("table")

    # the hold, the stability check and the state save/restore are the hand protocol's
    _hold = GraspSimulator._hold
    _check_stable = GraspSimulator._check_stable
    _settled = GraspSimulator._settled
    _save = GraspSimulator._save
    _restore = GraspSimulator._restore
    _not_run = GraspSimulator._not_run

    def _follow(self, t: np.ndarray, q: np.ndarray) -> tuple[int, dict[str, float]]:
        """Servo targets along ``q(t)`` (linear between samples); returns steps and the worst penetrations."""
        sc = self.scene
        m, d = sc.model, sc.data
        h = m.opt.timestep
        n = int(math.ceil((t[-1] - t[0]) / h))
        worst = {"arm_table": 0.0, "arm_object": 0.0, "hand_table": 0.0}
        for k in range(1, n + 1):
            tk = min(t[0] + k * h, t[-1])
            target = np.array([np.interp(tk, t, q[:, j]) for j in range(q.shape[1])])
            sc.set_targets(target)
            mujoco.mj_step(m, d)
            if k % 5 == 0:
                for key, v in sc.penetration().items():
                    worst[key] = max(worst[key], v)
        self._check_stable()
        return n, worst

    def validate(self, grasp: Grasp) -> ValidationOutcome:
        """Simulate a grasp's arm motion and the lateral test forces; never raises on a simulation failure.

        Raises:
            BadInputError: the grasp has no arm motion (``Grasp.arm["trajectory"]``).
        """
        t0 = time.perf_counter()
        motion = (grasp.arm or {}).get("trajectory")
        if motion is None:
            raise BadInputError(f"start {grasp.start} has no arm motion (solve with --arm)")
        base = {"protocol": "table", "mass": self.mass, "motion": "arm trajectory"}
        if not motion["success"]:
            return ValidationOutcome(
                False, f"no executable arm motion: {motion['reason']}", **base, pregrasp_penetration=math.nan,
                pregrasp_table_penetration=math.nan, directions=self._not_run("no arm motion"),
                wall_time=time.perf_counter() - t0,
            )
        sc, p = self.scene, self.params
        t = np.asarray(motion["t"], dtype=float)
        q = np.asarray(motion["q"], dtype=float)
        phase = list(motion["phase"])
        closing = next(k for k, ph in enumerate(phase) if ph not in ("approach", "descend"))
        try:
            sc.set_state(q[0])
            steps_a, pen_a = self._follow(t[: closing + 1], q[: closing + 1])
            reference = sc.object_pose()  # before the hand closes
            reference[2] += float(motion["figures"].get("lift", p.lift_height))
            steps_b, pen_b = self._follow(t[closing:], q[closing:])
            hold = int(round(self.settle / sc.model.opt.timestep))
            mujoco.mj_step(sc.model, sc.data, hold)
            self._check_stable()
            state = self._save()
        except Exception as exc:  # noqa: BLE001 - a raising or diverging simulation is a failure
            why = f"{type(exc).__name__}: {exc}"
            return ValidationOutcome(
                False, f"arm motion: {why}", **base, pregrasp_penetration=math.nan,
                pregrasp_table_penetration=math.nan, directions=self._not_run(why),
                wall_time=time.perf_counter() - t0,
            )
        approach_steps = steps_a + steps_b + hold
        results, simulated = [], approach_steps
        for name, unit in self._directions.items():
            force = tuple(float(v) for v in p.force_per_kg * self.mass * np.asarray(unit))
            self._restore(state)
            res = self._hold(name, force, reference)
            simulated += res.steps
            results.append(res)
        bad = [r for r in results if r.status in ("failed", "error")]
        reason = "; ".join(f"{r.direction}: {r.detail}" for r in bad)
        out = ValidationOutcome(
            not bad, reason, **base,
            pregrasp_penetration=math.nan, pregrasp_table_penetration=pen_a["hand_table"],
            directions=tuple(results), wall_time=time.perf_counter() - t0,
            approach_steps=approach_steps, steps=simulated,
        )
        return out



def arm_hand_for(result: SolveResult, hand: Hand) -> ArmHand:
    """The mounted hand a result of ``solve --arm`` was solved with (:func:`p2popt.arms.arm_hand_from_record`)."""
    from p2popt.arms import arm_hand_from_record

    return arm_hand_from_record(result.extra.get("arm"), hand)


def validate_arm_result(
    result: SolveResult,
    arm_hand: ArmHand,
    obj: GraspObject,
    mass: float = DEFAULT_MASS,
    params: SceneParams | None = None,
    only_valid: bool = True,
    progress: Callable[[int, ValidationOutcome], None] | None = None,
) -> tuple[SolveResult, dict[int, ValidationOutcome]]:
    """Simulate the arm motions of a result's grasps (the valid ones, or all that have one) and return the
    result with the outcomes (:func:`p2popt.sim.validate.with_outcomes`; with ``only_valid`` a valid grasp
    that is not lifted and held becomes invalid). ``progress(i, outcome)`` after each grasp.
    """
    params = params or SceneParams()
    idx = [
        i for i, g in enumerate(result.grasps)
        if (g.valid or not only_valid) and g.arm and "trajectory" in g.arm
    ]
    if not idx:
        return result, {}
    sim = ArmGraspSimulator(arm_hand, obj, mass, params)
    outcomes = {}
    for i in idx:
        outcomes[i] = sim.validate(result.grasps[i])
        if progress is not None:
            progress(i, outcomes[i])
    return with_outcomes(result, outcomes, params, keep_only_successes=only_valid), outcomes
