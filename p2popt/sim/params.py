"""Scene and protocol parameters of the MuJoCo validation, in one documented dataclass.

The defaults follow the public DexGraspBench MuJoCo evaluation (the BODex benchmark) so that success
rates compare with published ones: 4 ms ``implicitfast`` steps, elliptic friction cones with
``impratio = 10`` and two no-slip iterations, ``condim = 4`` contacts with friction ``(0.6, 0.02)``
(sliding, torsional), stiff hand contacts (``solref = (0.005, 1)``, ``solimp = (0.5, 0.99, 1e-4)``),
pre-grasp -> grasp -> squeeze each interpolated in 10 x 10 steps, then a force of ``10 m`` newtons on
the object for 500 steps (2 s), success when the object moved less than 5 cm and turned less than 15
degrees in every direction, and no more than 1 cm of hand-object penetration at the pre-grasp.

Units are SI: metres, radians, seconds, kilograms, newtons.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from p2popt.errors import BadInputError

#: Protocols :func:`p2popt.sim.validate_grasps` runs.
PROTOCOLS = ("free", "table")

#: Unit force directions of the free protocol (world frame), in the order they are run.
FREE_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}

#: Lateral force directions of the table protocol (gravity supplies the vertical load).
TABLE_DIRECTIONS: dict[str, tuple[float, float, float]] = {k: v for k, v in FREE_DIRECTIONS.items() if k[1] in "xy"}


@dataclass(frozen=True)
class SceneParams:
    """Everything that defines the simulated scene and the test protocol.

    Physics (MuJoCo ``<option>`` and contact parameters):

    Attributes:
        timestep: integration step [s].
        integrator: MuJoCo integrator name (``implicitfast``, ``implicit``, ``Euler``, ``RK4``).
        cone: friction cone, ``elliptic`` or ``pyramidal``.
        impratio: ratio of frictional to normal constraint impedance [-].
        noslip_iterations: no-slip solver iterations after the main solver [-].
        condim: contact dimensionality of every geom (4: sliding + torsional friction).
        friction: ``(sliding, torsional)`` friction coefficients of every geom [-, m].
        hand_solref: ``(timeconst [s], dampratio [-])`` of the hand geoms' contacts.
        hand_solimp: ``(dmin, dmax, width [m])`` of the hand geoms' contacts.
        gravity: gravitational acceleration of the table protocol [m/s^2] (the free protocol has
            gravity off). Hand bodies are gravity-compensated (``gravcomp = 1``), as a real arm would.
        self_collision: let hand links collide with each other. Off by default: URDF collision
            boxes of neighbouring links often overlap at rest, and the grasp optimiser already checks
            self-penetration with FCL.

    Hand actuation (one position actuator per actuated joint; mimic joints follow through MuJoCo's
    joint-equality constraints built from the URDF ``<mimic>`` tags). ``None`` takes each joint's
    value from the hand's YAML ``actuators`` block (:attr:`p2popt.hands.Hand.actuators`, which says
    where its numbers come from); a number overrides it for every joint:

    Attributes:
        kp: position gain of revolute joints [N m / rad].
        kp_prismatic: position gain of prismatic joints [N / m].
        joint_damping: viscous damping of every finger joint [N m s / rad or N s / m].
        armature: rotor inertia added to every finger joint [kg m^2 or kg].
        joint_frictionloss: dry friction of every finger joint [N m or N]. It replaces the URDF's
            ``<dynamics friction>`` (Allegro's 5-12 N m would stall its position loops).
        use_effort_limits: clamp actuator torques to the hand's ``force_limit`` (the URDF ``effort``
            unless its YAML says otherwise).
        hand_model: ``urdf`` (the URDF's links, inertias and collision shapes) or ``dexgraspbench``
            (for Allegro, DexGraspBench's MuJoCo Menagerie model: link masses and inertias from the
            visual meshes at 800 kg/m^3, box + capsule fingertips reaching 2.3 mm (fingers) and 0.7 mm
            (thumb) beyond the URDF's 12 mm spheres, links colliding with each other except the palm with
            the finger bases; other hands keep their URDF model).
        profile: name of the profile these parameters came from (:func:`profile_params`); recorded
            with every outcome.

    Protocol:

    Attributes:
        interp_outer: waypoints per interpolated phase (pre-grasp -> grasp, grasp -> squeeze, lift).
        interp_inner: simulation steps per waypoint.
        hold_steps: steps simulated with the external force on (500 x 4 ms = 2 s).
        check_every: the displacement is checked every this many hold steps; a direction stops early
            once it has failed (its outcome cannot change back).
        force_per_kg: external force magnitude per kilogram of object [N/kg] (force = 10 m).
        max_displacement: largest object translation of a success [m].
        max_rotation: largest object rotation of a success [rad]; the angle is ``2 acos |q_w|`` of the
            relative quaternion.
        max_pregrasp_penetration: deeper hand-object (and, on the table, hand-table) penetration at the
            pre-grasp fails the grasp before simulating [m].
        lift_height: how far the table protocol lifts the wrist after the squeeze [m].
        stop_on_failure: skip the remaining directions once one has failed (faster; the skipped
            directions are reported as not run).
        settle_exit: end a direction early, as held, once the object has settled: its speed is below
            ``settle_speed`` and its spin below ``settle_spin``, and even drifting at that rate for the
            rest of the hold would keep it inside both limits. Off by default (the published protocol
            always runs all ``hold_steps``); ``benchmarks/opt_sr.py`` reports how often it agrees.
        settle_speed: object speed below which it counts as settled [m/s].
        settle_spin: object angular speed below which it counts as settled [rad/s].
        share_approach: simulate the approach once per grasp and restore its final state (MuJoCo's
            full integration state) for every direction. MuJoCo is deterministic, so this gives the
            same outcome, bit for bit, as DexGraspBench's fresh reset and re-run of the approach per
            direction (``False``), in a fraction of the steps.

    Pre-grasp and squeeze derived from a static grasp (used when the result has no trajectory):

    Attributes:
        pregrasp_opening: total thumb-index opening of a precision grasp's pre-grasp, each pad moving
            half of it along ``-/+ d`` (``d`` from the thumb to the index contacts) [m].
        squeeze_depth: how far each pad of a precision grasp is commanded past its contact along
            ``+/- d`` [m].
        trajectory_squeeze: use a precision grasp's trajectory squeeze knot as given. ``False``
            (default) keeps the trajectory's pre-grasp and grasp and commands the squeeze
            ``squeeze_depth`` per pad past the contact instead: the approach NLP's squeeze (0.4 mm per
            pad, kept within its penetration check) is a pose, too shallow a command for position
            actuators (measured: ``p2popt solve precise --object examples/objects/nut.obj --starts 6
            --validate`` kept 0 of its 2 grasps with trajectories with ``True``, both hold with
            ``False``). Power grasps always use their trajectory's squeeze.
        squeeze: how the squeeze command is made: ``force`` (default) from the force-aware squeeze of
            :mod:`p2popt.forces` (grip forces that resist this protocol's test wrenches at the object's
            mass with ``squeeze_safety``, through the position gains: ``K_p dq = J^T f``), for every
            grasp with contacts; ``depth`` the older geometric rule (precision grasps ``squeeze_depth``
            past the contacts, power grasps their trajectory's squeeze or joint scaling).
        squeeze_safety: safety factor of the force-aware squeeze on the test wrenches [-].
        seat: seat a precision grasp's thumb and index pads on the simulated hand's own fingertips
            before simulating (:mod:`p2popt.sim.seat`): each pad moved along the pinch line until it
            stands ``seat_gap`` from the object in the simulated model, the pre-grasp the parallel
            opening from there (both pads arrive together) and the squeeze designed at the seated joints.
        seat_gap: gap of both seated pads [m] (0: touching; negative: a pre-load of that depth).
        seat_opening: total thumb-index opening of a seated pinch's pre-grasp, each pad ``seat_opening / 2``
            out along the line [m]. Smaller than ``pregrasp_opening``: the pads close slowly, so the
            position loops' tracking lag (which differs between thumb and index) cannot let one pad strike
            and spin a light free object before the other arrives. Measured on the public evaluator
            (Allegro pinches on the pen, the M4 nut and the 20 mm cube, 40 grasps, 100 g): 10 hold at 4 mm,
            12 at 2 mm, 13 at 1 mm (a pre-load ``seat_gap = -0.5 mm``: 5; ``squeeze_safety`` 3: 8, 1.5: 9).
        seat_contacts: design a seated pinch's force-aware squeeze for the contacts the simulated pads make
            (nearest points of each pad to the object and the object's normal there, measured 1 mm out along
            the line) instead of the solver's contact points on its own fingertip model.
        seat_max: largest seating move of a pad [m]. Seating corrects the difference between two models
            of the same fingertips (2.3 mm for DexGraspBench's Allegro), not a grasp whose pads miss the
            object: a pinch needing more (or whose pads cannot reach the gap within 0.5 mm) is
            simulated unseated.
        scale_pregrasp: other grasps: pre-grasp joints ``q_open + s (q - q_open)`` [-].
        scale_squeeze: other grasps: squeeze joints ``q_open + s (q - q_open)`` [-].

    Power grasps in the simulated hand's geometry (:mod:`p2popt.sim.fit`):

    Attributes:
        fit_contacts: fit every grasp that is not a thumb-index pinch to the simulated hand: its
            contacts touch at ``d = 0`` at the grasp (wrist along the palm normal, fingers along their
            contact normals), the pre-grasp opens them along their normals, the squeeze keeps its
            command relative to the grasp.
        pregrasp_palm_gap: pre-grasp retraction of the wrist along the palm's contact normal [m].
        pregrasp_finger_gap: pre-grasp distance of each contact finger along its normal [m].
        squeeze_min_force: the force-aware squeeze of such a grasp resists test forces of at least this
            magnitude [N] (its safety factor times ``squeeze_min_force / (force_per_kg m)`` when that is
            above 1): grip forces of a few tenths of a newton drown in the position loops' errors
            (measured on the public evaluator, Allegro power grasps at 30 g: 11/16 hold with the 0.3 N
            test force's own squeeze, see docs/validation.md).

    Object:

    Attributes:
        primitives: simulate pieces that are boxes or spheres (the ``cube-*``, ``box-*`` and
            ``sphere-*`` built-ins) as MuJoCo's analytic box / sphere geoms instead of meshes.
        decomposition: collision pieces of the object: ``auto`` (the object's own pieces when it has
            several, else its convex hull when the mesh is convex, else a CoACD decomposition),
            ``pieces`` (always the object's pieces) or ``coacd``.
    """

    timestep: float = 0.004
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 2
    condim: int = 4
    friction: tuple[float, float] = (0.6, 0.02)
    hand_solref: tuple[float, float] = (0.005, 1.0)
    hand_solimp: tuple[float, float, float] = (0.5, 0.99, 0.0001)
    gravity: float = 9.81
    self_collision: bool = False
    kp: float | None = None
    kp_prismatic: float | None = None
    joint_damping: float | None = None
    armature: float | None = None
    joint_frictionloss: float = 0.0
    use_effort_limits: bool = True
    hand_model: str = "urdf"
    profile: str = "p2popt"
    interp_outer: int = 10
    interp_inner: int = 10
    hold_steps: int = 500
    check_every: int = 50
    force_per_kg: float = 10.0
    max_displacement: float = 0.05
    max_rotation: float = math.radians(15.0)
    max_pregrasp_penetration: float = 0.01
    lift_height: float = 0.10
    stop_on_failure: bool = False
    share_approach: bool = True
    settle_exit: bool = False
    settle_speed: float = 1e-4
    settle_spin: float = 1e-2
    pregrasp_opening: float = 0.015
    squeeze_depth: float = 0.003
    trajectory_squeeze: bool = False
    squeeze: str = "force"
    squeeze_safety: float = 2.0
    seat: bool = True
    seat_gap: float = 0.0
    seat_opening: float = 0.002
    seat_max: float = 0.003
    seat_contacts: bool = True
    scale_pregrasp: float = 0.9
    scale_squeeze: float = 1.1
    primitives: bool = True
    decomposition: str = "auto"
    fit_contacts: bool = True
    pregrasp_palm_gap: float = 0.005
    pregrasp_finger_gap: float = 0.008
    squeeze_min_force: float = 1.0

    def check(self) -> None:
        """Raise :class:`BadInputError` naming the first invalid value."""
        positive = (
            "timestep",
            "impratio",
            "kp",
            "kp_prismatic",
            "force_per_kg",
            "squeeze_safety",
            "max_displacement",
            "max_rotation",
            "max_pregrasp_penetration",
        )
        for name in positive:
            v = getattr(self, name)
            if v is None and name in _FROM_HAND:
                continue
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise BadInputError(f"SceneParams.{name} must be a positive number, got {v!r}")
        for name in (
            "joint_damping",
            "armature",
            "joint_frictionloss",
            "gravity",
            "lift_height",
            "pregrasp_opening",
            "squeeze_depth",
            "seat_opening",
            "seat_max",
            "pregrasp_palm_gap",
            "pregrasp_finger_gap",
            "squeeze_min_force",
        ):
            v = getattr(self, name)
            if v is None and name in _FROM_HAND:
                continue
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v >= 0):
                raise BadInputError(f"SceneParams.{name} must be a non-negative number, got {v!r}")
        for name in ("interp_outer", "interp_inner", "hold_steps", "check_every"):
            if int(getattr(self, name)) < 1:
                raise BadInputError(f"SceneParams.{name} must be >= 1, got {getattr(self, name)!r}")
        if not (isinstance(self.seat_gap, (int, float, np.floating)) and np.isfinite(self.seat_gap)):
            raise BadInputError(f"SceneParams.seat_gap must be a finite number of metres, got {self.seat_gap!r}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise BadInputError(f"SceneParams.cone must be 'elliptic' or 'pyramidal', not {self.cone!r}")
        if self.integrator not in ("implicitfast", "implicit", "Euler", "RK4"):
            raise BadInputError(
                f"SceneParams.integrator must be implicitfast, implicit, Euler or RK4, not {self.integrator!r}"
            )
        if self.condim not in (1, 3, 4, 6):
            raise BadInputError(f"SceneParams.condim must be 1, 3, 4 or 6, got {self.condim!r}")
        if self.hand_model not in HAND_MODELS:
            raise BadInputError(
                f"SceneParams.hand_model must be one of {', '.join(HAND_MODELS)}, not {self.hand_model!r}"
            )
        if self.squeeze not in ("force", "depth"):
            raise BadInputError(f"SceneParams.squeeze must be 'force' or 'depth', not {self.squeeze!r}")
        if self.decomposition not in ("auto", "pieces", "coacd"):
            raise BadInputError(f"SceneParams.decomposition must be auto, pieces or coacd, not {self.decomposition!r}")

    def to_dict(self) -> dict:
        """JSON-ready copy of the parameters."""
        return asdict(self)


#: Actuation fields whose ``None`` means "from the hand's YAML".
_FROM_HAND = ("kp", "kp_prismatic", "joint_damping", "armature")
#: Hand models the scene can build (:attr:`SceneParams.hand_model`).
HAND_MODELS = ("urdf", "dexgraspbench")
#: Default object mass of the validation [kg]: DexGraspBench's standard (its main branch; 30 g before).
DEFAULT_MASS = 0.1

#: Validation profiles (:func:`profile_params`).
PROFILES: dict[str, str] = {
    "p2popt": "each hand's own drives from its YAML (gains, damping, armature, force limits) and its URDF model",
    "dexgraspbench": (
        "the public evaluator's modelling choices: kp 5 N m/rad (500 N/m on slides), damping 0.1, no armature, "
        "no torque limits, objects as convex meshes, and for Allegro its MuJoCo Menagerie model (light links, "
        "capsule fingertips, self-collision)"
    ),
}


def profile_params(profile: str = "p2popt", **overrides) -> SceneParams:
    """Scene parameters of a named validation profile (see :data:`PROFILES`), with field overrides.

    Raises:
        BadInputError: unknown profile or field.
    """
    if profile not in PROFILES:
        raise BadInputError(f"unknown validation profile {profile!r}; valid profiles are: {', '.join(PROFILES)}")
    base: dict = {"profile": profile}
    if profile == "dexgraspbench":
        base.update(
            kp=5.0, kp_prismatic=500.0, joint_damping=0.1, armature=0.0, use_effort_limits=False,
            hand_model="dexgraspbench", primitives=False,
        )  # fmt: skip
    fields = SceneParams.__dataclass_fields__
    bad = sorted(set(overrides) - set(fields))
    if bad:
        raise BadInputError(f"unknown scene parameter(s) {', '.join(bad)}; valid: {', '.join(fields)}")
    base.update(overrides)
    return SceneParams(**base)


def effective_actuation(hand, params: SceneParams | None = None):
    """The joint drives the simulator uses for ``hand`` under ``params``
    (:class:`p2popt.hands.model.Actuators`, arrays in ``hand.joint_names`` order).

    A number in ``params.kp`` / ``kp_prismatic`` / ``joint_damping`` / ``armature`` overrides the hand's
    YAML value for every revolute (prismatic) joint; ``use_effort_limits=False`` makes the force limits
    infinite.
    """
    from p2popt.hands.model import DEFAULT_ACTUATORS, Actuators

    params = params or SceneParams()
    a = hand.actuators
    n = hand.nq_fingers
    if a is None:
        a = Actuators(
            kp=np.full(n, DEFAULT_ACTUATORS["kp"]), damping=np.full(n, DEFAULT_ACTUATORS["damping"]),
            armature=np.zeros(n), force_limit=np.full(n, np.inf), source=DEFAULT_ACTUATORS["source"],
        )  # fmt: skip
    slide = _prismatic(hand)
    kp = a.kp.copy()
    if params.kp is not None:
        kp[~slide] = params.kp
    if params.kp_prismatic is not None:
        kp[slide] = params.kp_prismatic
    damping = a.damping.copy() if params.joint_damping is None else np.full(n, float(params.joint_damping))
    armature = a.armature.copy() if params.armature is None else np.full(n, float(params.armature))
    force = a.force_limit.copy() if params.use_effort_limits else np.full(n, np.inf)
    overridden = [k for k in _FROM_HAND if getattr(params, k) is not None]
    source = (
        a.source if not overridden else f"{a.source}; overridden by profile {params.profile}: {', '.join(overridden)}"
    )
    return Actuators(kp=kp, damping=damping, armature=armature, force_limit=force, source=source)


def _prismatic(hand) -> np.ndarray:
    model = hand.model
    out = []
    for name in hand.joint_names:
        j = model.getJointId(name)
        out.append(model.joints[j].shortname().startswith("JointModelP"))
    return np.array(out, dtype=bool)


def check_protocol(protocol: str, mass: float) -> None:
    """Raise :class:`BadInputError` for an unknown protocol or a non-positive mass [kg]."""
    if protocol not in PROTOCOLS:
        raise BadInputError(f"unknown protocol {protocol!r}; valid protocols are: {', '.join(PROTOCOLS)}")
    if not (isinstance(mass, (int, float, np.floating)) and np.isfinite(mass) and mass > 0):
        raise BadInputError(f"object mass must be a positive number of kilograms, got {mass!r}")


def directions(protocol: str) -> dict[str, tuple[float, float, float]]:
    """Force directions of a protocol, by name."""
    return FREE_DIRECTIONS if protocol == "free" else TABLE_DIRECTIONS
