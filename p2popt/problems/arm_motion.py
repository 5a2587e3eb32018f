r"""The executable motion of a hand on an arm: home -> pre-grasp -> parallel closing -> squeeze -> lift.

For a solved grasp with its hand approach trajectory (:mod:`p2popt.problems.trajectories`: knots
``open``, ``pregrasp``, ``grasp``, ``squeeze`` with the wrist pose and the hand joints at each), the
19-joint motion ``q(t) = [q_arm(t), q_hand(t)]`` is, in order of its phases:

* ``approach``: from the arm's home posture (hand open, the trajectory's first knot) to a *hover*
  pose, the pre-grasp knot's wrist pose backed off by ``h`` along ``u = unit(wrist - pinch centre +
  0.5 |wrist - pinch centre| e_z)`` (away from the object and up), linear in joint space;
* ``pregrasp``: at the hover pose the hand takes its pre-grasp shape (the last ``pregrasp`` knot of the
  hand trajectory, 7.5 mm off each contact), away from the table and the object; when the descent with
  that shape collides (a power pre-shape wrapping the object), the hand descends open to the trajectory's
  first knot instead and the ``pregrasp`` motion follows the descent;
* ``descend``: the wrist on the straight line from the hover pose to the pre-grasp knot (inverse
  kinematics at ``descend_steps`` points, each continued from the previous one);
* ``grasp``/``squeeze``: the hand trajectory's knots from the pre-grasp on, the arm joints from inverse
  kinematics of each knot's wrist pose (to 1e-9 m), so that in the world the pads follow the hand
  trajectory: ``grasp`` the parallel closing (for a pinch the thumb along ``+d`` and the index along
  ``-d`` onto the contacts), ``squeeze`` toward the squeeze command (a sample is labelled by the knot it
  moves toward); the pads move at most ``pad_speed`` (at full speed);
* ``lift``: the wrist straight up by ``lift`` (0.10 m) at ``lift_steps`` points, the hand holding the
  squeeze command.

Time: each phase group (approach with the pre-shaping, descend, closing, lift) is a piecewise-linear path in joint space
through its knots, traversed with a minimum-jerk profile that starts and ends at rest. With
``tau_k = max(max_j |dq_kj| / v_j, pad travel / pad_speed)`` the duration of piece ``k`` at the full joint
speed limits ``v``,
``sigma`` the path parameter in those units and ``S = sum tau_k``, ``sigma(t) = S m(t / T)`` with
``m(s) = 10 s^3 - 15 s^4 + 6 s^5`` whose peak rate is ``1.875 S / T``; ``T = 1.875 S / speed_fraction``
keeps every joint within ``speed_fraction`` of its limit at every instant (and the wrist within
``speed_fraction * wrist_speed`` on the descent and the lift). Sampled every ``dt``.

Collisions: FCL at every sample (arm capsules and hand shapes against the table and the object,
arm against hand): approach and descend must stay clear (penetration at most 0.5 mm); while the hand
opens and closes the arm and the hand against the table are checked; during the squeeze and the lift
(whose hand joints are servo targets past the contacts, not poses the fingers reach) only the arm. A hover distance
whose approach collides is replaced by the next of ``hover``; when none is clear the motion says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from p2popt import tol
from p2popt.arms import ArmHand
from p2popt.collision import TABLE, CollisionWorld, default_self_pairs
from p2popt.errors import BadInputError
from p2popt.objects import GraspObject
from p2popt.problems.settings import check_int, check_number
from p2popt.results import Grasp, SolveResult, pose_matrix

__all__ = ["ArmMotion", "ArmMotionSettings", "attach_arm_motions", "min_jerk_timing", "plan_arm_motion"]


@dataclass(frozen=True)
class ArmMotionSettings:
    """Settings of the arm motion (metres, seconds), checked at construction.

    Attributes:
        speed_fraction: largest joint speed as a fraction of each joint's limit.
        dt: sampling period of the trajectory [s].
        hover: back-off distances of the hover pose tried in order [m].
        descend_steps: inverse-kinematics points of the straight descent.
        lift: height of the lift [m].
        lift_steps: inverse-kinematics points of the lift.
        pad_speed: largest thumb/index pad speed at full speed while the hand moves [m/s] (the peak is
            ``speed_fraction`` of it): the closing is a slow, controlled motion, not the fingers' top speed.
        wrist_speed: largest wrist speed at full speed on the straight descent and lift [m/s] (the peak is
            ``speed_fraction`` of it; a lift at the arm's joint limits would accelerate the object at > 1 g).
    """

    speed_fraction: float = 0.5
    dt: float = 0.02
    hover: tuple[float, ...] = (0.08, 0.15, 0.25)
    descend_steps: int = 16
    lift: float = 0.10
    lift_steps: int = 16
    pad_speed: float = 0.05
    wrist_speed: float = 0.1

    def __post_init__(self) -> None:
        o = "ArmMotionSettings"
        check_number(o, "speed_fraction", self.speed_fraction, 0.0, 1.0, low_open=True)
        check_number(o, "dt", self.dt, 0.0, 1.0, low_open=True, unit="s")
        if not self.hover:
            raise BadInputError(f"{o}.hover needs at least one distance [m]")
        for k, h in enumerate(self.hover):
            check_number(o, f"hover[{k}]", h, 0.0, 1.0, unit="m")
        check_int(o, "descend_steps", self.descend_steps, 1)
        check_number(o, "lift", self.lift, 0.0, 1.0, unit="m")
        check_int(o, "lift_steps", self.lift_steps, 1)
        check_number(o, "pad_speed", self.pad_speed, 0.0, 10.0, low_open=True, unit="m/s")
        check_number(o, "wrist_speed", self.wrist_speed, 0.0, 10.0, low_open=True, unit="m/s")


@dataclass(frozen=True, eq=False)
class ArmMotion:
    """A time-parametrised 19-joint motion.

    Attributes:
        success: collision-free, reachable (inverse kinematics within 1e-6 m / 1e-5 rad) and within limits.
        reason: why not (empty on success).
        t: ``(T,)`` time stamps [s].
        q: ``(T, n_arm + n_hand)`` joints [rad], ``ArmHand.joint_names`` order.
        phase: ``(T,)`` phase of each sample.
        figures: measured figures (largest speed ratio, penetrations per phase group [m], IK errors, hover).
    """

    success: bool
    reason: str
    t: np.ndarray
    q: np.ndarray
    phase: tuple[str, ...]
    figures: dict

    def to_dict(self) -> dict:
        """JSON-ready form (``Grasp.arm["trajectory"]``)."""
        return {
            "success": self.success,
            "reason": self.reason,
            "t": [round(float(v), 6) for v in self.t],
            "q": [[round(float(v), 9) for v in row] for row in self.q],
            "phase": list(self.phase),
            "figures": self.figures,
        }


def min_jerk_timing(
    knots: np.ndarray, v_max: np.ndarray, speed_fraction: float, dt: float, tau_min: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample a piecewise-linear joint path with a minimum-jerk profile (module docstring).

    Args:
        knots: ``(K, n)`` joint knots (``K >= 1``).
        v_max: ``(n,)`` joint speed limits [rad/s].
        speed_fraction: fraction of the limits the peak may reach.
        dt: sampling period [s].
        tau_min: ``(K - 1,)`` smallest full-speed duration of each piece [s] (e.g. a pad speed limit).

    Returns:
        ``(t (T,), q (T, n), piece (T,))``: times from 0 [s], joints, and the index ``k`` of the piece
        ``knots[k] -> knots[k + 1]`` each sample lies on (the last knot: ``K - 2``; one knot: 0).
    """
    knots = np.asarray(knots, dtype=float)
    if len(knots) == 1:
        return np.zeros(1), knots.copy(), np.zeros(1, dtype=int)
    tau = np.max(np.abs(np.diff(knots, axis=0)) / v_max, axis=1)
    if tau_min is not None:
        tau = np.maximum(tau, np.asarray(tau_min, dtype=float))
    S = float(tau.sum())
    if S <= 0.0:
        return np.zeros(1), knots[-1:].copy(), np.array([len(knots) - 2])
    T = 1.875 * S / speed_fraction
    n = max(int(np.ceil(T / dt)), 2)
    t = np.linspace(0.0, T, n + 1)
    s = t / T
    sigma = S * (10 * s**3 - 15 * s**4 + 6 * s**5)
    cum = np.concatenate([[0.0], np.cumsum(tau)])
    piece = np.clip(np.searchsorted(cum, sigma, side="right") - 1, 0, len(tau) - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(tau[piece] > 0, (sigma - cum[piece]) / tau[piece], 1.0)
    frac = np.clip(frac, 0.0, 1.0)
    q = knots[piece] + frac[:, None] * (knots[piece + 1] - knots[piece])
    return t, q, piece


class _Checker:
    """FCL at a combined configuration: the deepest penetration [m] per body pair group."""

    def __init__(self, arm_hand: ArmHand, obj: GraspObject) -> None:
        robot = arm_hand.robot
        self.arm_hand = arm_hand
        self.arm = set(robot.shapes_of(["arm"]))
        self.arm_list = sorted(self.arm)
        self.hand_list = [i for i in range(len(robot.shapes)) if i not in self.arm]
        pairs = [p for p in default_self_pairs(robot) if (p[0] in self.arm) != (p[1] in self.arm)]
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        self.world = CollisionWorld(robot, pieces, table=True, self_pairs=pairs)

    def __call__(self, q: np.ndarray, hand_object: bool = True) -> dict[str, float]:
        self.world.set_frame_poses(self.arm_hand.frame_poses(q))
        out = {"arm_table": 0.0, "arm_object": 0.0, "arm_hand": 0.0, "hand_table": 0.0, "hand_object": 0.0}
        if hand_object:
            ws = self.world.witnesses(activation=0.0)
        else:  # the hand holds the object: arm against everything, the hand against the table only
            ws = self.world.witnesses(shapes=self.arm_list, activation=0.0)
            ws += self.world.witnesses(shapes=self.hand_list, activation=0.0, object_=False, self_collision=False)
        for w in ws:
            who = "arm" if w.shape in self.arm else "hand"
            if w.other == TABLE:
                key = f"{who}_table"
            elif w.other.startswith("object"):
                key = f"{who}_object"
            else:
                key = "arm_hand"
            out[key] = max(out[key], -w.distance)
        return out


def _worst(checks: list[dict[str, float]], keys: tuple[str, ...]) -> float:
    return max([0.0] + [c[k] for c in checks for k in keys])


def plan_arm_motion(
    arm_hand: ArmHand, obj: GraspObject, grasp: Grasp, settings: ArmMotionSettings | None = None
) -> ArmMotion:
    """The 19-joint motion of a solved arm grasp (module docstring); never raises for a bad plan.

    Raises:
        BadInputError: the grasp has no arm joints or no hand trajectory.
    """
    s = settings or ArmMotionSettings()
    if not grasp.arm or "q" not in grasp.arm:
        raise BadInputError(f"start {grasp.start} has no arm joints (solve with --arm)")
    if grasp.trajectory is None:
        raise BadInputError(f"start {grasp.start} has no hand trajectory to execute")
    ah = arm_hand
    v = ah.velocity_limit
    tr = grasp.trajectory
    W = [pose_matrix(p, qw) for p, qw in zip(tr.wrist_position, tr.wrist_quaternion_wxyz, strict=True)]
    qh = np.asarray(tr.q, dtype=float)
    ik_worst = [0.0, 0.0]

    def ik(T: np.ndarray, q0: np.ndarray) -> np.ndarray:
        q, pe, re = ah.ik(T, q0=q0, local=True, iters=100)
        if pe > 1e-6 or re > 1e-5:  # the continuation lost the pose: a full solve
            q, pe, re = ah.ik(T, q0=q0)
        ik_worst[0], ik_worst[1] = max(ik_worst[0], pe), max(ik_worst[1], re)
        return q

    # closing: the hand trajectory's knots, the arm from IK (continued from the grasp's arm joints)
    q_grasp = np.asarray(grasp.arm["q"], dtype=float)
    k_grasp = max(i for i, p in enumerate(tr.phase) if p == "grasp")
    arm_knots = [None] * len(W)
    arm_knots[k_grasp] = ik(W[k_grasp], q_grasp)
    for k in range(k_grasp - 1, -1, -1):
        arm_knots[k] = ik(W[k], arm_knots[k + 1])
    for k in range(k_grasp + 1, len(W)):
        arm_knots[k] = ik(W[k], arm_knots[k - 1])
    close_all = np.hstack([np.array(arm_knots), qh])
    # lift: straight up, the hand holding the squeeze command
    lift = [close_all[-1]]
    for j in range(1, s.lift_steps + 1):
        T = W[-1].copy()
        T[2, 3] += s.lift * j / s.lift_steps
        lift.append(np.concatenate([ik(T, lift[-1][: ah.n_arm]), qh[-1]]))
    lift = np.array(lift)

    check = _Checker(ah, obj)
    contacts = np.array([c.point for c in grasp.contacts]).reshape(-1, 3)
    centre = contacts.mean(axis=0) if len(contacts) else np.asarray(obj.mesh.centroid)
    home = np.concatenate([ah.arm.home, qh[0]])
    # first choice: the hand takes its pre-grasp shape at the hover pose, above everything, and descends with
    # it (between the hand trajectory's open and pre-grasp knots the fingers sweep, a motion checked at its
    # knots only, which near the table can dip into it); when that descent collides (a wrapping power
    # pre-shape), the hand descends open to the trajectory's first knot and closes from there
    pre = [i for i, p in enumerate(tr.phase) if p == "pregrasp"]
    best = None
    outward = -np.sum([c.normal for c in grasp.contacts], axis=0) if grasp.contacts else np.zeros(3)
    ik_fixed = list(ik_worst)  # the closing and the lift; each descent adds its own
    for k_start, u, h in _candidates(W, pre[-1] if pre else 0, centre, outward, s.hover):
        W0 = W[k_start]
        ik_worst[0], ik_worst[1] = ik_fixed
        # IK continued outward from the knot keeps the descent on one branch
        down = np.array(list(reversed(_continued(ah, ik, W0, u, h, s.descend_steps, arm_knots[k_start],
                                                 qh[k_start]))))
        hover_open = np.concatenate([down[0][: ah.n_arm], qh[0]])
        pads = np.array([_pad_points(ah, q) for q in (hover_open, down[0])])
        tau = np.array([0.0, float(np.max(np.linalg.norm(pads[1] - pads[0], axis=1))) / s.pad_speed])
        knots_a = np.array([home, hover_open, down[0]])
        t_a, q_a, piece_a = min_jerk_timing(knots_a, v, s.speed_fraction, s.dt, tau)
        t_d, q_d, _ = min_jerk_timing(down, v, s.speed_fraction, s.dt, _wrist_tau(ah, down, s.wrist_speed))
        checks = [check(q) for q in np.vstack([q_a, q_d])]
        pen = _worst(checks, ("arm_table", "arm_object", "arm_hand", "hand_table", "hand_object"))
        if ik_worst[0] > 1e-6 or ik_worst[1] > 1e-5:  # a hover pose out of reach is no candidate
            pen = np.inf
        cand = (pen, h, k_start, (t_a, q_a, piece_a), (t_d, q_d), tuple(ik_worst))
        if best is None or pen < best[0]:
            best = cand
        if best[0] <= tol.PENETRATION_MAX:
            break
    pen_approach, hover, k_start, (t_a, q_a, piece_a), (t_d, q_d), (ik_worst[0], ik_worst[1]) = best
    if not np.isfinite(pen_approach):  # every hover pose out of reach: report the reach, not a collision
        pen_approach = 0.0
    close = close_all[k_start:]
    phase_knots = list(tr.phase[k_start:])
    phase_a = ["approach" if p == 0 else "pregrasp" for p in piece_a]
    pads = np.array([_pad_points(ah, q) for q in close])  # (K, n_pads, 3)
    tau_pads = np.max(np.linalg.norm(np.diff(pads, axis=0), axis=2), axis=1) / s.pad_speed
    t_c, q_c, piece = min_jerk_timing(close, v, s.speed_fraction, s.dt, tau_pads)
    phase_c = [phase_knots[min(int(p) + 1, len(phase_knots) - 1)] for p in piece]
    t_l, q_l, _ = min_jerk_timing(lift, v, s.speed_fraction, s.dt, _wrist_tau(ah, lift, s.wrist_speed))
    checks_c = [check(q, hand_object=False) for q in q_c]
    checks_l = [check(q, hand_object=False) for q in q_l]
    # the squeeze knots (and the lift, which holds them) are servo targets past the contacts, not poses the
    # fingers reach: there only the arm is checked; the hand against the table where it gets (open, closing)
    reached = [c for c, ph in zip(checks_c, phase_c, strict=True) if ph != "squeeze"]
    pen_close = max(
        _worst(checks_c, ("arm_table", "arm_object", "arm_hand")), _worst(reached, ("hand_table",))
    )
    pen_lift = _worst(checks_l, ("arm_table", "arm_hand"))
    t_parts, q_parts, phases = [t_a], [q_a], list(phase_a)
    t0 = float(t_a[-1])
    t_parts.append(t_d[1:] + t0)
    q_parts.append(q_d[1:])
    phases += ["descend"] * len(t_d[1:])
    t0 = float(t_parts[-1][-1]) if len(t_d) > 1 else t0
    t_parts.append(t_c[1:] + t0)
    q_parts.append(q_c[1:])
    phases += phase_c[1:]
    t0 = float(t_parts[-1][-1]) if len(t_parts[-1]) else t0
    t_parts.append(t_l[1:] + t0)
    q_parts.append(q_l[1:])
    phases += ["lift"] * len(t_l[1:])
    t = np.concatenate(t_parts)
    q = np.vstack(q_parts)
    rate = np.abs(np.diff(q, axis=0)) / np.maximum(np.diff(t), 1e-12)[:, None] / v
    ratio = float(rate.max()) if len(rate) else 0.0
    lo = np.concatenate([ah.arm.lower, ah.hand.lower])
    hi = np.concatenate([ah.arm.upper, ah.hand.upper])
    limits_ok = bool(np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9))
    reasons = []
    if pen_approach > tol.PENETRATION_MAX:
        reasons.append(f"approach collides ({pen_approach * 1e3:.2f} mm at the best hover distance {hover:.2f} m)")
    if pen_close > tol.PENETRATION_MAX:
        reasons.append(f"closing collides ({pen_close * 1e3:.2f} mm, arm or table)")
    if pen_lift > tol.PENETRATION_MAX:
        reasons.append(f"lift collides ({pen_lift * 1e3:.2f} mm)")
    if ik_worst[0] > 1e-6 or ik_worst[1] > 1e-5:
        reasons.append(f"wrist pose out of reach (IK error {ik_worst[0] * 1e3:.2f} mm, {ik_worst[1]:.1e} rad)")
    if not limits_ok:
        reasons.append("joint limit exceeded")
    figures = {
        "duration": float(t[-1]),
        "max_speed_ratio": ratio,
        "speed_fraction": s.speed_fraction,
        "hover": float(hover),
        "descend_to_knot": int(k_start),
        "penetration_approach": pen_approach,
        "penetration_closing": pen_close,
        "penetration_lift": pen_lift,
        "ik_position_error": ik_worst[0],
        "ik_rotation_error": ik_worst[1],
        "lift": s.lift,
    }
    return ArmMotion(not reasons, "; ".join(reasons), t, q, tuple(phases), figures)


def _candidates(W: list, k_pre: int, centre: np.ndarray, outward: np.ndarray, hovers) -> list:
    """Descents tried in order: ``(knot the descent ends at, unit back-off direction, distance [m])``.

    Knots: the pre-grasp knot (the hand pre-shaped at the hover pose), then the first knot (the hand
    descends open). Directions: away from the pinch centre and up, ``unit(wrist - centre + 0.5 |wrist -
    centre| e_z)``; along the contacts' summed outward normals (the palm side of a power grasp), when they
    do not cancel; straight up.
    """
    out = []
    for k in dict.fromkeys([k_pre, 0]):
        w = W[k][:3, 3] - centre
        dirs = [w + np.array([0.0, 0.0, 0.5]) * np.linalg.norm(w)]
        if np.linalg.norm(outward) > 0.5:
            dirs.append(outward / np.linalg.norm(outward) + np.array([0.0, 0.0, 0.2]))
        dirs.append(np.array([0.0, 0.0, 1.0]))
        for d in dirs:
            for h in hovers:
                out.append((k, d / np.linalg.norm(d), float(h)))
    return out


def _wrist_tau(ah: ArmHand, knots: np.ndarray, speed: float) -> np.ndarray:
    """Full-speed durations [s] of the pieces of a joint path whose wrist moves at most ``speed`` [m/s]."""
    p = np.array([ah.wrist_pose(q[: ah.n_arm])[:3, 3] for q in knots])
    return np.linalg.norm(np.diff(p, axis=0), axis=1) / speed


def _pad_points(ah: ArmHand, q: np.ndarray) -> np.ndarray:
    """World positions ``(k, 3)`` of the thumb's and index's pad candidates at combined joints ``q``."""
    frames = ah.frame_poses(q)
    out = []
    for name in ("thumb", "index"):
        f = ah.robot.fingers[name]
        T = frames[f.tip_frame_id]
        out.append(f.pads @ T[:3, :3].T + T[:3, 3])
    return np.vstack(out)


def _continued(ah: ArmHand, ik, W0: np.ndarray, u: np.ndarray, h: float, steps: int, q_first, q_hand) -> list:
    """Knots of the descent from the hover pose to ``W0``, solved from ``W0`` outward (hover first after
    reversal).
    """
    out = [np.concatenate([q_first, q_hand])]
    for j in range(1, steps + 1):
        T = W0.copy()
        T[:3, 3] += u * h * j / steps
        out.append(np.concatenate([ik(T, out[-1][: ah.n_arm]), q_hand]))
    return out


def attach_arm_motions(
    result: SolveResult, arm_hand: ArmHand, obj: GraspObject, settings: ArmMotionSettings | None = None
) -> SolveResult:
    """Add ``Grasp.arm["trajectory"]`` (:meth:`ArmMotion.to_dict`) to every valid grasp with a hand trajectory."""
    grasps = []
    for g in result.grasps:
        if g.valid and g.trajectory is not None and g.arm and "q" in g.arm:
            motion = plan_arm_motion(arm_hand, obj, g, settings)
            g = replace(g, arm={**g.arm, "trajectory": motion.to_dict()})
        grasps.append(g)
    extra = dict(result.extra)
    if "arm" in extra:
        extra["arm"] = {**extra["arm"], "trajectory_joint_names": list(arm_hand.joint_names)}
    return replace(result, grasps=tuple(grasps), extra=extra)
