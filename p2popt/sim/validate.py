"""The validation protocols: does a grasp hold its object in MuJoCo under external forces?

**Free protocol** (DexGraspBench's force-closure test): gravity off, no table. For each of the six
directions ``+x, -x, +y, -y, +z, -z`` from a fresh reset: the hand starts at the pre-grasp, the wrist
target and the joint targets are interpolated pre-grasp -> grasp and then grasp -> squeeze
(``interp_outer`` waypoints x ``interp_inner`` steps each), then a force of ``force_per_kg * mass``
newtons along the direction acts on the object for ``hold_steps`` steps (2 s).

**Table protocol** (the paper's lift test): gravity on, the object resting on the table ``z = 0``,
hand bodies gravity-compensated. For each lateral direction ``+x, -x, +y, -y`` from a fresh reset:
pre-grasp -> grasp -> squeeze -> lift the wrist by ``lift_height``, then the lateral force for
``hold_steps`` steps while gravity keeps pulling.

A direction succeeds when the object's final pose is within ``max_displacement`` and ``max_rotation``
(angle ``2 acos |q_w|`` of the relative quaternion) of its pose **before the hand closed** (raised by
``lift_height`` on the table), so slips while closing and squeezing count. The grasp succeeds when every
direction does. A hand-object (or hand-table) penetration deeper than ``max_pregrasp_penetration`` at the
pre-grasp fails the grasp before any simulation. A simulation that raises or diverges is a failure with
the reason recorded, never dropped.

The MuJoCo model is built once per hand/object pair (:class:`GraspSimulator`) and reset between
directions and grasps; MuJoCo is deterministic, so the same inputs give the same outcome.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.objects import GraspObject
from p2popt.results import Grasp, SolveResult, quat_wxyz_from_matrix
from p2popt.sim.motion import GraspMotion, Waypoint, is_pinch, motion_from_grasp, seated_motion
from p2popt.sim.params import DEFAULT_MASS, SceneParams, directions
from p2popt.sim.scene import Scene, build_scene

__all__ = [
    "DirectionOutcome",
    "GraspSimulator",
    "ValidationOutcome",
    "hand_and_object",
    "rotation_angle",
    "validate_grasps",
    "validate_result",
    "with_outcomes",
]


@dataclass(frozen=True)
class DirectionOutcome:
    """One force direction of one grasp.

    Attributes:
        direction: ``+x``, ``-x``, ``+y``, ``-y``, ``+z`` or ``-z``.
        force: ``(3,)`` external force on the object [N], world frame.
        status: ``held``, ``failed``, ``not run`` (skipped after an earlier failure or a failed
            pre-filter) or ``error`` (the simulation raised or diverged).
        displacement: object translation from its reference pose when the direction ended [m].
        rotation: object rotation from its reference pose when it ended [rad].
        steps: simulation steps run with the force on in this direction.
        detail: what went wrong; empty when held (``settled`` when ``settle_exit`` ended it early).
    """

    direction: str
    force: tuple[float, float, float]
    status: str
    displacement: float = math.nan
    rotation: float = math.nan
    steps: int = 0
    detail: str = ""

    @property
    def success(self) -> bool:
        """The object was held in this direction."""
        return self.status == "held"

    def to_dict(self) -> dict:
        """JSON-ready form (NaN becomes ``None``)."""
        return {
            "direction": self.direction,
            "force": list(self.force),
            "status": self.status,
            "success": self.success,
            "displacement": _finite_or_none(self.displacement),
            "rotation": _finite_or_none(self.rotation),
            "steps": self.steps,
            "detail": self.detail,
        }


@dataclass(frozen=True)
class ValidationOutcome:
    """The physics-validation outcome of one grasp.

    Attributes:
        success: held in every direction (and passed the pre-grasp penetration filter).
        reason: empty on success, else why it failed.
        protocol: ``free`` or ``table``.
        mass: object mass [kg].
        motion: where pre-grasp and squeeze came from (:attr:`GraspMotion.source`).
        pregrasp_penetration: deepest hand-object penetration at the pre-grasp [m].
        pregrasp_table_penetration: deepest hand-table penetration at the pre-grasp [m] (table only).
        directions: per-direction outcomes, in protocol order.
        wall_time: simulation wall time of this grasp [s] (motion derivation included).
        approach_steps: steps of the approach (pre-grasp -> grasp -> squeeze [-> lift]), simulated once
            and restored for every direction (``share_approach``) or once per direction.
        steps: simulation steps actually run for this grasp (approaches plus holds).
        squeeze: the force-aware squeeze that was commanded (:meth:`p2popt.forces.SqueezeForces.to_dict`:
            grip forces, joint torques, margin), when it was used.
    """

    success: bool
    reason: str
    protocol: str
    mass: float
    motion: str
    pregrasp_penetration: float
    pregrasp_table_penetration: float
    directions: tuple[DirectionOutcome, ...] = field(default_factory=tuple)
    wall_time: float = 0.0
    approach_steps: int = 0
    steps: int = 0
    squeeze: dict | None = None

    def to_dict(self) -> dict:
        """JSON-ready form stored in :attr:`p2popt.results.Grasp.validation`."""
        return {
            "squeeze": self.squeeze,
            "success": self.success,
            "reason": self.reason,
            "protocol": self.protocol,
            "mass": self.mass,
            "motion": self.motion,
            "pregrasp_penetration": _finite_or_none(self.pregrasp_penetration),
            "pregrasp_table_penetration": _finite_or_none(self.pregrasp_table_penetration),
            "directions": [d.to_dict() for d in self.directions],
            "wall_time": self.wall_time,
            "approach_steps": self.approach_steps,
            "steps": self.steps,
        }


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def rotation_angle(quat_a: np.ndarray, quat_b: np.ndarray) -> float:
    """Angle [rad] of the rotation between two unit quaternions (any order, wxyz or xyzw alike).

    ``2 acos |q_w|`` of ``q_a^-1 q_b``, whose scalar part is the dot product ``q_a . q_b``; the
    absolute value makes ``q`` and ``-q`` the same rotation.
    """
    w = abs(float(np.dot(quat_a, quat_b))) / (np.linalg.norm(quat_a) * np.linalg.norm(quat_b))
    return 2.0 * math.acos(min(1.0, w))


def _slerp(qa: np.ndarray, qb: np.ndarray, s: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (shortest arc), ``s`` in [0, 1]."""
    dot = float(np.dot(qa, qb))
    if dot < 0.0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + s * (qb - qa)
        return q / np.linalg.norm(q)
    theta = math.acos(dot)
    return (math.sin((1 - s) * theta) * qa + math.sin(s * theta) * qb) / math.sin(theta)


#: State saved after the approach and restored for every direction (everything mj_step reads).
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


class _Diverged(RuntimeError):
    """MuJoCo flagged an unstable simulation (bad accelerations) or produced non-finite state."""


#: Largest gap error of a seated pinch's pads [m]; a pinch that cannot be seated closer is run unseated.
SEAT_TOLERANCE = 5e-4


class GraspSimulator:
    """Runs a validation protocol on grasps of one hand and one object, on one compiled model.

    Args:
        hand: the hand.
        obj: the object (on the table for the table protocol).
        protocol: ``free`` or ``table``.
        mass: object mass [kg].
        params: scene and protocol parameters.

    Attributes:
        scene: the compiled :class:`~p2popt.sim.scene.Scene` (built once here).
    """

    def __init__(
        self,
        hand: Hand,
        obj: GraspObject,
        protocol: str = "free",
        mass: float = DEFAULT_MASS,
        params: SceneParams | None = None,
    ) -> None:
        self.params = params or SceneParams()
        self.scene: Scene = build_scene(hand, obj, protocol, mass, self.params)
        self.hand, self.obj, self.protocol, self.mass = hand, obj, protocol, float(mass)
        self._directions = directions(protocol)
        self._fitter = None

    # ------------------------------------------------------------------ public
    def validate(self, grasp: Grasp) -> ValidationOutcome:
        """Validate a grasp record (pre-grasp and squeeze from its trajectory or derived).

        Raises:
            BadInputError: the grasp does not fit the hand or is not finite.
        """
        t0 = time.perf_counter()
        motion = self.motion(grasp)
        out = self.run(motion)
        squeeze = motion.forces.to_dict() if motion.forces is not None else None
        return replace(out, wall_time=time.perf_counter() - t0, squeeze=squeeze)

    def motion(self, grasp: Grasp) -> GraspMotion:
        """The motion this simulator runs for a grasp: :func:`~p2popt.sim.motion.motion_from_grasp` (the
        force-aware squeeze for this scene's mass and protocol), then made for the simulated hand's own
        geometry: a thumb-index pinch seated on its fingertips with ``params.seat`` (:mod:`p2popt.sim.seat`:
        pre-grasp, grasp and squeeze re-made at the seated joints, unless a pad would move more than
        ``params.seat_max`` or cannot get within :data:`SEAT_TOLERANCE` of the gap), any other grasp
        fitted with ``params.fit_contacts`` (:mod:`p2popt.sim.fit`); the squeeze of such a grasp resists test
        forces of at least ``params.squeeze_min_force`` newtons (its safety factor scaled up for light objects).

        Raises:
            BadInputError: the grasp does not fit the hand or is not finite.
        """
        p = self.params
        motion = motion_from_grasp(self.hand, grasp, p, mass=self.mass, protocol=self.protocol, com=self.object_com)
        if not grasp.contacts:
            return motion
        if is_pinch(grasp):
            if not p.seat:
                return motion
            from p2popt.sim.seat import pad_gaps, seat_pinch

            T = grasp.world_T_wrist
            seating = seat_pinch(self.hand, grasp, lambda q: pad_gaps(self.scene, T, q), p.seat_gap)
            if np.max(np.abs(seating.offsets)) > p.seat_max or seating.residual > SEAT_TOLERANCE:
                return motion  # the pads miss the object (or cannot reach it): not a model difference
            contacts = self._seated_contacts(grasp, seating) if p.seat_contacts else None
            return seated_motion(
                self.hand, grasp, seating, p, self.mass, self.protocol, self.object_com, contacts=contacts
            )
        boost = p.squeeze_min_force / (p.force_per_kg * self.mass)
        if boost > 1.0 and motion.forces is not None:  # a light object: grip as for the floor force
            strong = replace(p, squeeze_safety=p.squeeze_safety * boost)
            motion = motion_from_grasp(
                self.hand, grasp, strong, mass=self.mass, protocol=self.protocol, com=self.object_com
            )
        if not p.fit_contacts:
            return motion
        from p2popt.sim.fit import ContactFitter

        if self._fitter is None:
            self._fitter = ContactFitter(self.scene, palm_gap=p.pregrasp_palm_gap, finger_gap=p.pregrasp_finger_gap)
        fitted, _ = self._fitter.fit(grasp, motion)
        return fitted

    def _seated_contacts(self, grasp: Grasp, seating) -> tuple | None:
        """The pinch's contacts as the simulated pads make them once seated: the nearest points of each pad to
        the object and the object's normal there, measured with both pads ``seat_opening / 2`` out along the
        line (where the nearest-point direction is defined); ``None`` when that fails.
        """
        from p2popt.results import Contact
        from p2popt.sim.motion import parallel_offsets
        from p2popt.sim.seat import PINCH_FINGERS, pad_contacts

        g = replace(grasp, q=tuple(float(v) for v in seating.q))
        (q_open,) = parallel_offsets(self.hand, g, [0.5 * max(self.params.seat_opening, 1e-3)])
        try:
            near = pad_contacts(self.scene, g.world_T_wrist, q_open)
        except ValueError:
            return None
        out = []
        for finger, (point, normal, gap) in zip(PINCH_FINGERS, near, strict=True):
            if not gap > 0 or not np.linalg.norm(normal) > 0:
                return None
            own = [c for c in grasp.contacts if c.finger == finger]
            ref = np.mean([c.normal for c in own], axis=0)
            if float(normal @ ref) < np.cos(np.radians(30.0)) * np.linalg.norm(ref):
                return None  # flat on flat: the nearest points are not where the pad presses
            pad = own[0].pad
            out.append(Contact(finger, pad, tuple(float(v) for v in point), tuple(float(v) for v in normal), 0.0))
        line = np.asarray(out[1].point) - np.asarray(out[0].point)
        cos = np.cos(np.radians(15.0)) * np.linalg.norm(line)
        if not (line @ np.asarray(out[0].normal) > cos and -line @ np.asarray(out[1].normal) > cos):
            return None  # not an opposed pair (flat on flat: the nearest points are arbitrary)
        return tuple(out)

    @property
    def object_com(self) -> np.ndarray:
        """Centre of mass ``(3,)`` of the simulated object at rest, world frame [m] (from MuJoCo's model)."""
        sc = self.scene
        return sc.object_pose0[:3] + sc.model.body_ipos[sc.object_body]

    def run(self, motion: GraspMotion) -> ValidationOutcome:
        """Run the protocol on an explicit motion; never raises on a simulation failure."""
        t0 = time.perf_counter()
        sc, p = self.scene, self.params
        base = {"protocol": self.protocol, "mass": self.mass, "motion": motion.source}
        try:
            sc.set_state(motion.pregrasp.world_T_wrist, motion.pregrasp.q)
            pen_o, pen_t = sc.penetration()
        except Exception as exc:  # noqa: BLE001 - a grasp whose simulation raises is a failure
            return ValidationOutcome(
                False,
                f"simulation error: {type(exc).__name__}: {exc}",
                **base,
                pregrasp_penetration=math.nan,
                pregrasp_table_penetration=math.nan,
                directions=self._not_run(),
                wall_time=time.perf_counter() - t0,
            )
        base.update(pregrasp_penetration=pen_o, pregrasp_table_penetration=pen_t)
        limit = p.max_pregrasp_penetration
        if pen_o > limit or pen_t > limit:
            what = "hand-object" if pen_o > limit else "hand-table"
            depth = pen_o if pen_o > limit else pen_t
            reason = f"pre-grasp {what} penetration {depth * 1e3:.1f} mm > {limit * 1e3:.1f} mm"
            return ValidationOutcome(
                False, reason, **base, directions=self._not_run("pre-grasp filter"), wall_time=time.perf_counter() - t0
            )
        reference = sc.object_pose()  # before the hand closes
        if self.protocol == "table":
            reference[2] += p.lift_height
        # The approach (pre-grasp -> grasp -> squeeze [-> lift]) is the same in every direction: simulate
        # it once and restore its end state for each direction. MuJoCo is deterministic, so this equals a
        # fresh reset and a re-run of the approach per direction, bit for bit (tests/test_sim.py checks).
        try:
            approach_steps = self._approach(motion)
            state = self._save()
        except Exception as exc:  # noqa: BLE001 - a grasp whose simulation raises is a failure
            why = f"{type(exc).__name__}: {exc}"
            return ValidationOutcome(
                False, f"approach: {why}", **base, directions=self._not_run(why), wall_time=time.perf_counter() - t0
            )
        results: list[DirectionOutcome] = []
        failed = False
        simulated = approach_steps
        for k, (name, unit) in enumerate(self._directions.items()):
            force = tuple(float(v) for v in p.force_per_kg * self.mass * np.asarray(unit))
            if failed and p.stop_on_failure:
                results.append(DirectionOutcome(name, force, "not run", detail="an earlier direction failed"))
                continue
            if p.share_approach:
                self._restore(state)
            elif k > 0:  # DexGraspBench's way: fresh reset and the whole approach again
                try:
                    simulated += self._approach(motion)
                except Exception as exc:  # noqa: BLE001
                    results.append(DirectionOutcome(name, force, "error", detail=f"{type(exc).__name__}: {exc}"))
                    failed = True
                    continue
            res = self._hold(name, force, reference)
            simulated += res.steps
            failed = failed or not res.success
            results.append(res)
        bad = [r for r in results if r.status in ("failed", "error")]
        reason = "; ".join(f"{r.direction}: {r.detail}" for r in bad)
        return ValidationOutcome(
            not bad,
            reason,
            **base,
            directions=tuple(results),
            wall_time=time.perf_counter() - t0,
            approach_steps=approach_steps,
            steps=simulated,
        )

    # ------------------------------------------------------------------ internals
    def _not_run(self, why: str = "") -> tuple[DirectionOutcome, ...]:
        f = self.params.force_per_kg * self.mass
        return tuple(
            DirectionOutcome(n, tuple(float(v) * f for v in u), "not run", detail=why)
            for n, u in self._directions.items()
        )

    def _move(self, a: Waypoint, b: Waypoint) -> int:
        """Interpolate wrist target (lerp + slerp) and joint targets from ``a`` to ``b``; returns steps."""
        sc, p = self.scene, self.params
        m, d = sc.model, sc.data
        pa, pb = a.world_T_wrist[:3, 3], b.world_T_wrist[:3, 3]
        qa, qb = quat_wxyz_from_matrix(a.world_T_wrist[:3, :3]), quat_wxyz_from_matrix(b.world_T_wrist[:3, :3])
        for j in range(1, p.interp_outer + 1):
            s = j / p.interp_outer
            sc.set_targets(pa + s * (pb - pa), _slerp(qa, qb, s), a.q + s * (b.q - a.q))
            mujoco.mj_step(m, d, p.interp_inner)
        return p.interp_outer * p.interp_inner

    def _check_stable(self) -> None:
        d = self.scene.data
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0 or not np.all(np.isfinite(d.qpos)):
            raise _Diverged(f"simulation diverged at t = {d.time:.3f} s (MuJoCo reset the state)")

    def _approach(self, motion: GraspMotion) -> int:
        """Reset to the pre-grasp and run pre-grasp -> grasp -> squeeze (-> lift); returns the steps."""
        sc, p = self.scene, self.params
        sc.set_state(motion.pregrasp.world_T_wrist, motion.pregrasp.q)
        steps = self._move(motion.pregrasp, motion.grasp)
        steps += self._move(motion.grasp, motion.squeeze)
        if self.protocol == "table":
            T = motion.squeeze.world_T_wrist.copy()
            T[2, 3] += p.lift_height
            steps += self._move(motion.squeeze, Waypoint(T, motion.squeeze.q))
        self._check_stable()
        return steps

    def _save(self) -> np.ndarray:
        m, d = self.scene.model, self.scene.data
        state = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, state, _STATE)
        return state

    def _restore(self, state: np.ndarray) -> None:
        m, d = self.scene.model, self.scene.data
        mujoco.mj_resetData(m, d)  # clears warnings and derived quantities too
        mujoco.mj_setState(m, d, state, _STATE)

    def _settled(self, dpos: float, ang: float, remaining: float) -> bool:
        """The object has come to rest so firmly that it cannot leave the limits in ``remaining`` s."""
        p, sc = self.params, self.scene
        v = sc.data.qvel[sc.object_dofadr : sc.object_dofadr + 6]
        speed, spin = float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))
        return (
            speed < p.settle_speed
            and spin < p.settle_spin
            and dpos + speed * remaining < p.max_displacement
            and ang + spin * remaining < p.max_rotation
        )

    def _hold(self, name: str, force: tuple[float, float, float], reference: np.ndarray) -> DirectionOutcome:
        """Apply ``force`` [N] on the object for ``hold_steps`` and judge the final pose."""
        sc, p = self.scene, self.params
        m, d = sc.model, sc.data
        held, dpos, ang, done = True, math.nan, math.nan, 0
        try:
            d.xfrc_applied[sc.object_body, :3] = force
            while done < p.hold_steps:
                n = min(p.check_every, p.hold_steps - done)
                mujoco.mj_step(m, d, n)
                done += n
                self._check_stable()
                pose = sc.object_pose()
                dpos = float(np.linalg.norm(pose[:3] - reference[:3]))
                ang = rotation_angle(pose[3:], reference[3:])
                held = dpos < p.max_displacement and ang < p.max_rotation
                if not held:
                    break
                if p.settle_exit and self._settled(dpos, ang, (p.hold_steps - done) * m.opt.timestep):
                    return DirectionOutcome(name, force, "held", dpos, ang, done, "settled")
        except Exception as exc:  # noqa: BLE001 - a raising or diverging simulation is a failure
            return DirectionOutcome(name, force, "error", steps=done, detail=f"{type(exc).__name__}: {exc}")
        if held:
            return DirectionOutcome(name, force, "held", dpos, ang, done)
        detail = (
            f"moved {dpos * 1e3:.1f} mm, turned {math.degrees(ang):.1f} deg after "
            f"{done * m.opt.timestep:.2f} s of force"
        )
        return DirectionOutcome(name, force, "failed", dpos, ang, done, detail)


def validate_grasps(
    hand: Hand,
    obj: GraspObject,
    grasps: Sequence[Grasp],
    protocol: str = "free",
    mass: float = DEFAULT_MASS,
    params: SceneParams | None = None,
    progress: Callable[[int, ValidationOutcome], None] | None = None,
) -> list[ValidationOutcome]:
    """Validate grasps of one hand on one object in MuJoCo (one model build for all of them).

    Args:
        hand: the hand the grasps were computed for.
        obj: the object, as loaded for the solve (on the table for ``protocol="table"``).
        grasps: grasp records (e.g. ``SolveResult.grasps``).
        protocol: ``free`` (gravity off, 6 directions) or ``table`` (gravity on, lift, 4 lateral
            directions).
        mass: object mass [kg] (default DexGraspBench's standard 100 g).
        params: scene and protocol parameters.
        progress: called with ``(i, outcome)`` after each grasp.

    Returns:
        One :class:`ValidationOutcome` per grasp, in order.

    Raises:
        BadInputError: bad protocol/mass/parameters, a grasp not fitting the hand, or a non-finite
            configuration.
    """
    sim = GraspSimulator(hand, obj, protocol, mass, params)
    out = []
    for i, g in enumerate(grasps):
        res = sim.validate(g)
        out.append(res)
        if progress is not None:
            progress(i, res)
    return out


# ---------------------------------------------------------------------------------------------- results
def hand_and_object(
    result: SolveResult, hand: str | None = None, hand_config: str | None = None
) -> tuple[Hand, GraspObject]:
    """Reload the hand and the object a result was solved for, checking that they match it.

    Args:
        result: the solve result.
        hand: hand to use instead of ``result.hand_source`` (a built-in name or a URDF path).
        hand_config: YAML configuration of a URDF hand.

    Raises:
        BadInputError: unknown hand, a hand whose joints differ from the result's, an object file
            that is missing or reloads in a different pose than it was solved in.
    """
    from p2popt.hands import load_hand
    from p2popt.objects import load_object_record

    h = load_hand(hand or result.hand_source, hand_config)
    if tuple(h.joint_names) != tuple(result.joint_names):
        raise BadInputError(
            f"the result is from hand '{result.hand}' (joints {', '.join(result.joint_names)}) but hand "
            f"'{h.name}' has joints {', '.join(h.joint_names)}; validate with the hand used for the solve"
        )
    obj, stored = load_object_record(result.object)
    if not np.allclose(obj.world_T_source, stored, atol=1e-7):
        raise BadInputError(
            f"object '{obj.source}' reloads in a different pose than it was solved in (was the file changed?); "
            "solve again before validating"
        )
    return h, obj


def validate_result(
    result: SolveResult,
    hand: Hand,
    obj: GraspObject,
    protocol: str = "free",
    mass: float = DEFAULT_MASS,
    params: SceneParams | None = None,
    only_valid: bool = True,
    progress: Callable[[int, ValidationOutcome], None] | None = None,
) -> tuple[SolveResult, dict[int, ValidationOutcome]]:
    """Simulate a result's grasps (the valid ones, or all) and return the result with their outcomes.

    With ``only_valid`` the valid grasps that do not hold are marked invalid (see
    :func:`with_outcomes`), as ``solve --validate`` and ``p2popt batch --validate`` do.
    ``progress`` is called with ``(i, outcome)`` after each simulated grasp (``i`` indexes
    ``result.grasps``).

    Returns:
        ``(result, outcomes)``: the updated result (unchanged when nothing was simulated) and the
        outcome by index into ``result.grasps``.
    """
    params = params or SceneParams()
    idx = [i for i, g in enumerate(result.grasps) if g.valid or not only_valid]
    if not idx:
        return result, {}
    step = None if progress is None else (lambda k, out: progress(idx[k], out))
    outs = validate_grasps(hand, obj, [result.grasps[i] for i in idx], protocol, mass, params, step)
    outcomes = dict(zip(idx, outs, strict=True))
    return with_outcomes(result, outcomes, params, keep_only_successes=only_valid), outcomes


def with_outcomes(
    result: SolveResult,
    outcomes: Mapping[int, ValidationOutcome],
    params: SceneParams,
    keep_only_successes: bool = False,
) -> SolveResult:
    """A copy of ``result`` with ``Grasp.validation`` filled for the simulated grasps.

    Args:
        result: the solve result.
        outcomes: outcome by index into ``result.grasps``.
        params: the parameters used (stored once in ``result.extra["validation"]``).
        keep_only_successes: mark valid grasps that failed simulation invalid (``reason`` says why), so
            that ``result.valid`` / ``result.best`` are simulated successes only; every start stays in
            the record (the denominator of the success rate).
    """
    grasps = list(result.grasps)
    protocol = mass = None
    for i, out in outcomes.items():
        g = replace(grasps[i], validation={**out.to_dict(), "profile": params.profile})
        protocol, mass = out.protocol, out.mass
        if keep_only_successes and g.valid and not out.success:
            why = f"failed simulation ({out.protocol}, {out.mass * 1e3:g} g): {out.reason}"
            g = replace(g, valid=False, reason=why)
        grasps[i] = g
    if keep_only_successes:
        grasps.sort(key=lambda g: not g.valid)  # stable: keeps the solver's order within each group
    extra = dict(result.extra)
    if outcomes:
        n_ok = sum(o.success for o in outcomes.values())
        extra["validation"] = {
            "protocol": protocol,
            "mass": mass,
            "simulated": len(outcomes),
            "held": n_ok,
            "profile": params.profile,
            "params": params.to_dict(),
            "mujoco": mujoco.__version__,
        }
    reason = result.reason
    if keep_only_successes and outcomes and not any(g.valid for g in grasps):
        reason = (
            f"none of the {len(outcomes)} valid grasps held in MuJoCo ({protocol} protocol, {mass * 1e3:g} g); "
            "see each grasp's reason"
        )
    return replace(result, grasps=tuple(grasps), extra=extra, reason=reason)
