r"""Force-aware squeeze: contact forces that resist the test wrenches, and the joint command that makes them.

A grasp's contacts ``i = 1..k`` (points ``p_i`` [m], inward unit normals ``n_i``, tangents ``t1_i, t2_i``)
carry forces the hand applies on the object, ``y_i = (N_i, a_i, b_i, tau_i)``: normal force ``N_i`` [N],
tangential forces ``a_i, b_i`` [N] along ``t1_i, t2_i`` and a torsional torque ``tau_i`` [N m] about
``n_i`` (soft-finger contact; MuJoCo's ``condim = 4``). Their wrench on the object about the centre of
mass ``c`` is ``G y = sum_i [f_i; (p_i - c) x f_i + tau_i n_i]`` with ``f_i = N_i n_i + a_i t1_i + b_i t2_i``.

**Friction cone, linearised (inner, conservative).** MuJoCo's elliptic soft-finger cone is
``(|t| / mu)^2 + (tau / mu_t)^2 <= N^2``. We impose, for ``m`` tangent directions ``e_j`` at angles
``2 pi j / m`` and both signs of the torque, ``(e_j . t) / (mu cos(pi / m)) + |tau| / mu_t <= N``: the
regular ``m``-gon inscribed in the sliding circle combined with a diamond inscribed in the ellipse, so every
admissible force is inside the true cone. Without torsion (``mu_t = 0``, point contacts) ``tau = 0``.

**Test wrenches.** The protocol's external wrenches on the object at ``c``: free protocol, forces of
``force_per_kg * m`` newtons along ``+-x, +-y, +-z``; table protocol, the four lateral ones plus gravity
``m g`` each (and gravity alone). Each is scaled by the safety factor ``S``.

**Response model.** A grasp held by stiff position loops answers a disturbance ``w`` like an elastic grasp
with equal contact stiffness: the particular (least-norm) contact forces ``r = -G^+ w`` (no internal
component). The squeeze supplies the internal (grip) forces ``y_g`` (``G y_g = 0``) that keep every contact
inside its cone under every response: ``y_g`` and ``y_g + S r_w`` in the cones for all test wrenches ``w``.

**Actuators.** A finger pushing with ``f_i`` and twisting with ``tau_i n_i`` at a contact needs the joint
torques ``J_i^T f_i + J_{w,i}^T n_i tau_i`` (point and angular Jacobians of the contact on its finger); the
palm's contacts are carried by the wrist. Every joint torque, at the squeeze and under every scaled test
wrench, must stay within the actuator force limit, and the squeeze command
``q_squeeze = q + tau_g / K_p`` (position loops: ``K_p (q_cmd - q) = tau``) within the joint limits.

**The problem.** Two small LPs (HiGHS; the cones are linearised, no SOCP): the first finds the largest
factor ``s*`` of the test wrenches that some grip resists within the actuator and joint limits; the second
designs the grip for ``min(S, s*)``, minimising the summed grip normal forces (plus 1 % of the tangential
and torsional magnitudes). The **margin** of the commanded squeeze is the largest factor of the test
wrenches it resists (closed form, the constraints being linear in it).
A grasp is **force-valid** when its margin is at least ``min_margin``; otherwise the reason says whether
the actuators (naming the joint and the torque it would need) or the contact geometry is the limit.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin

from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.results import Contact, Grasp, SolveResult

__all__ = [
    "DEFAULT_KP",
    "DEFAULT_KP_PRISMATIC",
    "ForceSettings",
    "SqueezeForces",
    "actuator_arrays",
    "attach_squeeze",
    "contact_jacobians",
    "squeeze_forces",
    "squeeze_records",
    "protocol_wrenches",
]

#: Position gain of revolute joints when the hand declares none [N m / rad] (DexGraspBench's kp).
DEFAULT_KP = 5.0
#: Position gain of prismatic joints when the hand declares none [N / m].
DEFAULT_KP_PRISMATIC = 500.0
#: Largest safety factor the LP looks for (bounds the problem when nothing limits the squeeze) [-].
_S_CAP = 1.0e3
#: Feasibility tolerance of the checks on the LP solutions [N or N m].
_TOL = 1e-7
#: Relative excess over the safety factor that a grip's closed-form margin must show before the
#: largest-factor LP is skipped (far above the LP's tolerances, so that LP would also say ``s* > S``).
_SURE = 1e-4


@dataclass(frozen=True)
class ForceSettings:
    """Parameters of the force-aware squeeze.

    Attributes:
        mass: object mass [kg].
        protocol: ``free`` (six forces, no gravity) or ``table`` (four lateral forces plus gravity).
        force_per_kg: test force per kilogram of object [N/kg] (the protocol's ``10 m`` newtons).
        gravity: gravitational acceleration of the table protocol [m/s^2].
        mu: sliding friction coefficient [-] (as simulated: 0.6).
        torsion: torsional friction coefficient ``mu_t`` [m] (MuJoCo ``condim = 4``: 0.02); 0 for point
            contacts.
        safety: safety factor ``S`` the squeeze is designed for [-].
        min_margin: smallest margin of a force-valid grasp [-] (1: the commanded squeeze resists the test
            wrenches themselves under the response model).
        cone_edges: tangent directions ``m`` of the linearised cone [-].
    """

    mass: float = 0.1
    protocol: str = "free"
    force_per_kg: float = 10.0
    gravity: float = 9.81
    mu: float = 0.6
    torsion: float = 0.02
    safety: float = 2.0
    min_margin: float = 1.0
    cone_edges: int = 8

    def check(self) -> None:
        """Raise :class:`BadInputError` naming the first invalid value."""
        for name in ("mass", "force_per_kg", "mu", "safety", "min_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise BadInputError(f"ForceSettings.{name} must be a positive number, got {v!r}")
        for name in ("gravity", "torsion"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise BadInputError(f"ForceSettings.{name} must be a non-negative number, got {v!r}")
        if self.protocol not in ("free", "table"):
            raise BadInputError(f"ForceSettings.protocol must be 'free' or 'table', not {self.protocol!r}")
        if int(self.cone_edges) < 3:
            raise BadInputError(f"ForceSettings.cone_edges must be >= 3, got {self.cone_edges!r}")


@dataclass(frozen=True)
class SqueezeForces:
    """The force-aware squeeze of one grasp.

    Attributes:
        valid: the commanded squeeze resists the test wrenches with ``margin >= min_margin`` within the
            actuator and joint limits.
        reason: empty when valid, else why not (the actuator and joint, or the contact geometry).
        margin: largest factor of the test wrenches the commanded squeeze resists [-].
        safety: factor the squeeze was designed for: ``S``, or ``s*`` when ``S`` is out of reach [-].
        limiting: the test wrench that sets the margin (``+x`` ... ``-z``, ``gravity``).
        normal: ``(k,)`` grip normal forces [N] per contact (order of the grasp's contacts).
        forces: ``(k, 3)`` grip forces on the object, world frame [N].
        torsion: ``(k,)`` grip torsional torques about the inward normals [N m].
        joint_torque: ``(nq_fingers,)`` actuator torques of the squeeze [N m or N].
        dq: ``(nq_fingers,)`` squeeze command minus grasp, ``joint_torque / kp`` [rad or m].
        q_squeeze: ``(nq_fingers,)`` the squeeze command [rad or m].
        actuator_usage: largest ``|torque| / limit`` over joints, at the squeeze and under every scaled
            test wrench [-].
        settings: the settings used (JSON form).
        unloaded: fingers left without force (they touch but do not push), when the grasp holds only so.
    """

    valid: bool
    reason: str
    margin: float
    safety: float
    limiting: str
    normal: np.ndarray
    forces: np.ndarray
    torsion: np.ndarray
    joint_torque: np.ndarray
    dq: np.ndarray
    q_squeeze: np.ndarray
    actuator_usage: float
    settings: dict
    unloaded: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """JSON-ready form stored in :attr:`p2popt.results.Grasp.squeeze`."""

        def f(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "valid": self.valid,
            "reason": self.reason,
            "margin": f(self.margin),
            "safety": f(self.safety),
            "limiting": self.limiting,
            "normal": [float(v) for v in self.normal],
            "forces": [[float(v) for v in r] for r in self.forces],
            "torsion": [float(v) for v in self.torsion],
            "joint_torque": [float(v) for v in self.joint_torque],
            "dq": [float(v) for v in self.dq],
            "q_squeeze": [float(v) for v in self.q_squeeze],
            "actuator_usage": f(self.actuator_usage),
            "settings": dict(self.settings),
            "unloaded": list(self.unloaded),
        }


# ---------------------------------------------------------------------------------------------- inputs
def protocol_wrenches(settings: ForceSettings) -> dict[str, np.ndarray]:
    """External wrenches ``(6,)`` on the object at its centre of mass ``[force N; torque N m]``, by name."""
    f = settings.force_per_kg * settings.mass
    axes = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}
    out: dict[str, np.ndarray] = {}
    weight = np.array([0.0, 0.0, -settings.mass * settings.gravity])
    for name, a in axes.items():
        if settings.protocol == "table" and name[1] == "z":
            continue
        force = f * np.asarray(a, dtype=float)
        if settings.protocol == "table":
            force = force + weight
        out[name] = np.concatenate([force, np.zeros(3)])
    if settings.protocol == "table":
        out["gravity"] = np.concatenate([weight, np.zeros(3)])
    return out


def actuator_arrays(
    hand: Hand, kp: float = DEFAULT_KP, kp_prismatic: float = DEFAULT_KP_PRISMATIC, effort_limits: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Position gains and force limits ``(nq_fingers,)`` of the hand's actuators.

    From ``hand.actuators`` (``kp``, ``force_limit``) when the hand declares them, else ``kp`` for revolute
    and ``kp_prismatic`` for prismatic joints and the URDF effort limits (``inf`` where none is given or
    ``effort_limits`` is off).
    """
    act = getattr(hand, "actuators", None)
    if act is not None and getattr(act, "kp", None) is not None:
        gains = np.asarray(act.kp, dtype=float).copy()
        lim = getattr(act, "force_limit", None)
        limit = np.full(hand.nq_fingers, np.inf) if lim is None else np.asarray(lim, dtype=float).copy()
    else:
        m = hand.model
        gains = np.empty(hand.nq_fingers)
        limit = np.full(hand.nq_fingers, np.inf)
        for k, name in enumerate(hand.joint_names):
            jid = m.getJointId(name)
            prismatic = m.joints[jid].shortname().startswith("JointModelP")
            gains[k] = kp_prismatic if prismatic else kp
            e = float(m.effortLimit[m.idx_vs[jid]])
            if effort_limits and math.isfinite(e) and e > 0:
                limit[k] = e
    if not effort_limits:
        limit[:] = np.inf
    if gains.shape != (hand.nq_fingers,) or not np.all(gains > 0):
        raise BadInputError(f"hand {hand.name}: actuator gains must be {hand.nq_fingers} positive numbers")
    return gains, np.where(limit > 0, limit, np.inf)


def contact_jacobians(
    hand: Hand, world_T_wrist: np.ndarray, q: np.ndarray, contacts: Sequence[Contact]
) -> tuple[np.ndarray, np.ndarray]:
    """Point and angular Jacobians of the contacts on their fingers w.r.t. the finger joints.

    Returns:
        ``(Jv (k, 3, nq_fingers), Jw (k, 3, nq_fingers))``, world frame: the velocity of the finger-fixed
        point at ``contact.point`` and the angular velocity of the finger's tip link. Palm contacts (a
        ``finger`` that is not one of the hand's fingers) get zeros: the wrist carries them.
    """
    m = hand.model
    data = _jacobian_data(hand)  # every output below is recomputed from q
    qm = hand.q_model(world_T_wrist, q)
    pin.computeJointJacobians(m, data, qm)
    pin.updateFramePlacements(m, data)
    k, nq = len(contacts), hand.nq_fingers
    Jv, Jw = np.zeros((k, 3, nq)), np.zeros((k, 3, nq))
    for i, c in enumerate(contacts):
        finger = hand.fingers.get(c.finger)
        if finger is None:
            continue
        fid = finger.tip_frame_id
        J = pin.getFrameJacobian(m, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, 6:]
        r = np.asarray(c.point, dtype=float) - data.oMf[fid].translation
        Jv[i] = J[:3] - _skew(r) @ J[3:]
        Jw[i] = J[3:]
        others = _other_joints(hand, c.finger)
        Jv[i][:, others] = 0.0  # only the contact's own finger pushes it
        Jw[i][:, others] = 0.0
    return Jv, Jw


@functools.lru_cache(maxsize=64)
def _other_joints(hand: Hand, finger: str) -> np.ndarray:
    """``(nq_fingers,)`` bool, read-only: the finger joints not of ``finger`` (made once per hand and finger)."""
    mask = np.zeros(hand.nq_fingers, dtype=bool)
    mask[np.asarray(hand.fingers[finger].q_indices, dtype=int)] = True
    others = ~mask
    others.setflags(write=False)
    return others


@functools.lru_cache(maxsize=16)
def _jacobian_data(hand: Hand) -> pin.Data:
    """The Pinocchio data :func:`contact_jacobians` computes into, made once per hand (``createData`` costs
    ~0.2 ms, as much as the Jacobians); its joint and frame placements and Jacobians are recomputed from
    the configuration on every call.
    """
    return hand.model.createData()


@functools.lru_cache(maxsize=16)
def _default_actuators(hand: Hand) -> tuple[np.ndarray, np.ndarray]:
    """:func:`actuator_arrays` of ``hand`` with the default gains, made once per hand (read-only)."""
    kp, limit = actuator_arrays(hand)
    kp.setflags(write=False)
    limit.setflags(write=False)
    return kp, limit


@functools.lru_cache(maxsize=32)
def _wrenches(settings: ForceSettings) -> tuple[tuple[str, ...], tuple[np.ndarray, ...]]:
    """:func:`protocol_wrenches` of ``settings`` as ``(names, wrenches)``, made once per settings (read-only)."""
    out = protocol_wrenches(settings)
    for w in out.values():
        w.setflags(write=False)
    return tuple(out), tuple(out.values())


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of two ``(3,)`` vectors: ``np.cross``'s products and differences, without its per-call
    axis handling (the same values).
    """
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic tangent basis of a unit normal: ``t1 = n x e / |n x e|`` with ``e`` the world axis least
    aligned with ``n`` (the first on ties), ``t2 = n x t1``.
    """
    a0, a1, a2 = abs(float(n[0])), abs(float(n[1])), abs(float(n[2]))
    e = _AXES[0 if a0 <= a1 and a0 <= a2 else 1 if a1 <= a2 else 2]  # argmin |n_i|, the first on ties
    t1 = _cross(n, e)
    t1 /= _norm(t1)
    return t1, _cross(n, t1)


#: The world axes (rows, read-only) :func:`_tangents` crosses a normal with.
_AXES = np.eye(3)
_AXES.setflags(write=False)


@functools.lru_cache(maxsize=32)
def _cone_block(cone_edges: int, mu: float, torsion: float) -> np.ndarray:
    """One contact's cone rows ``(1 + m or 1 + 2 m, 4)`` on its ``(N, a, b, tau)`` (see :func:`_build`),
    made once per settings (read-only).
    """
    m = int(cone_edges)
    mu_in = mu * math.cos(math.pi / m)
    block = [[-1.0, 0.0, 0.0, 0.0]]
    for j in range(m):
        th = 2.0 * math.pi * j / m
        for sign in ((1.0, -1.0) if torsion > 0 else (0.0,)):
            block.append([-1.0, math.cos(th) / mu_in, math.sin(th) / mu_in, sign / torsion if torsion > 0 else 0.0])
    out = np.array(block)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------------------------------- problem
@dataclass(frozen=True)
class _Model:
    """Linear maps of the force variables ``y (4k,)``."""

    G: np.ndarray  # (6, 4k) wrench on the object about c
    B: np.ndarray  # (k, 3, 4) local -> world force of each contact
    T: np.ndarray  # (nq, 4k) joint torques
    C: np.ndarray  # (nc, 4k) cone rows: C y <= 0
    tor_eq: np.ndarray  # (ne, 4k) rows forced to zero (torsion without torsional friction)


def _build(
    points: np.ndarray, normals: np.ndarray, com: np.ndarray, Jv: np.ndarray, Jw: np.ndarray, s: ForceSettings
) -> _Model:
    k = len(points)
    nq = Jv.shape[2]
    G = np.zeros((6, 4 * k))
    B = np.zeros((k, 3, 4))
    T = np.zeros((nq, 4 * k))
    # one contact's cone rows on its (N, a, b, tau): N >= 0, then per edge j (and torque sign)
    # -N + (cos th_j a + sin th_j b) / mu_in (+- tau / mu_t) <= 0, mu_in = mu cos(pi / m)
    block = _cone_block(int(s.cone_edges), float(s.mu), float(s.torsion))
    nb = len(block)
    C = np.zeros((nb * k, 4 * k))
    eq = np.zeros((0 if s.torsion > 0 else k, 4 * k))
    for i in range(k):
        ni = normals[i]
        n = ni / _norm(ni)
        t1, t2 = _tangents(n)
        r = points[i] - com
        Bi = B[i]
        Bi[:, 0], Bi[:, 1], Bi[:, 2] = n, t1, t2
        cols = slice(4 * i, 4 * i + 4)
        G[:3, cols] = Bi[:, :3] @ _EYE34  # the product, not a copy: the same signed zeros
        G[3:, cols] = np.array([_cross(r, n), _cross(r, t1), _cross(r, t2), n]).T
        JvT = Jv[i].T
        T[:, cols] = np.array([JvT @ n, JvT @ t1, JvT @ t2, Jw[i].T @ n]).T
        C[nb * i : nb * (i + 1), cols] = block
        if s.torsion <= 0:
            eq[i, 4 * i + 3] = 1.0
    return _Model(G, B, T, C, eq)


#: ``np.eye(3, 4)`` (read-only).
_EYE34 = np.eye(3, 4)
_EYE34.setflags(write=False)


def _inequalities(
    mdl: _Model, responses: list[np.ndarray], q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    kp: np.ndarray, limit: np.ndarray, actuators: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Rows ``A y + s (D) <= b`` of the constraints on the grip ``y``; the ``D`` column multiplies a common
    factor ``s`` of the responses (unit responses given). Returns ``(A, D, b)``.
    """
    A, D, b = [], [], []
    C = mdl.C
    A.append(C)
    D.append(np.zeros(len(C)))
    b.append(np.zeros(len(C)))
    for r in responses:
        A.append(C)
        D.append(C @ r)
        b.append(np.zeros(len(C)))
    if actuators:
        fin = np.isfinite(limit)
        Tl = mdl.T[fin]
        lim, neg = limit[fin], -Tl  # -x is 1.0 * -x and -1.0 * x, bit for bit (signed zeros too)
        for r in [np.zeros(mdl.G.shape[1]), *responses]:
            tr = Tl @ r
            A += (Tl, neg)
            D += (tr, -tr)
            b += (lim, lim)
        # joint limits of the command q + T y / kp
        A.append(mdl.T / kp[:, None])
        D.append(np.zeros(len(q)))
        b.append(np.maximum(upper - q, 0.0))
        A.append(-mdl.T / kp[:, None])
        D.append(np.zeros(len(q)))
        b.append(np.maximum(q - lower, 0.0))
    return np.vstack(A), np.concatenate(D), np.concatenate(b)


def _max_factor(A: np.ndarray, D: np.ndarray, b: np.ndarray, mdl: _Model) -> tuple[float, np.ndarray | None]:
    """LP: the largest ``s <= _S_CAP`` with a grip ``y`` (``G y = 0``) satisfying ``A y + s D <= b``."""
    nv = A.shape[1]
    c = np.zeros(nv + 1)
    c[-1] = -1.0
    A_ub = np.hstack([A, D[:, None]])
    E = np.vstack([mdl.G, mdl.tor_eq]) if len(mdl.tor_eq) else mdl.G
    A_eq = np.hstack([E, np.zeros((len(E), 1))])
    lb = np.full(nv + 1, -np.inf)
    ub = np.full(nv + 1, np.inf)
    lb[-1], ub[-1] = 0.0, _S_CAP
    x = _highs_lp(c, A_ub, b, A_eq, lb, ub)
    if x is None:
        return 0.0, None
    return float(x[-1]), x[:-1]


def _min_grip(A: np.ndarray, D: np.ndarray, b: np.ndarray, s: float, mdl: _Model, torsion: float) -> np.ndarray | None:
    """LP (HiGHS): the lightest grip ``y`` with ``G y = 0`` and ``A y <= b - s D``.

    Minimises the summed grip normal forces plus 1 % of the summed tangential magnitudes ``|a| + |b|`` and
    torsional ``|tau| / mu_t`` (auxiliary variables), so the squeeze carries no needless internal shear or
    twist. (A least-norm QP was the first choice: proxsuite and OSQP both declared these small problems
    primal infeasible at points HiGHS and a direct check show feasible, so the design is an LP.)
    """
    nv = A.shape[1]
    na = len(A)
    frame, c, lb, ub = _grip_lp(na, nv, float(torsion))
    A_ub = frame.copy()  # [[A, 0], [I, -I], [-I, -I]]
    A_ub[:na, :nv] = A
    b_ub = np.concatenate([b - s * D, np.zeros(2 * nv)])
    E = np.vstack([mdl.G, mdl.tor_eq]) if len(mdl.tor_eq) else mdl.G
    A_eq = np.hstack([E, np.zeros((len(E), nv))])
    x = _highs_lp(c, A_ub, b_ub, A_eq, lb, ub)
    if x is None or nv // 4 == 0:
        return None
    return np.asarray(x[:nv], dtype=float)


@functools.lru_cache(maxsize=32)
def _grip_lp(na: int, nv: int, torsion: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The parts of :func:`_min_grip`'s LP that depend only on its size, made once per size (read-only): the
    inequality matrix ``(na + 2 nv, 2 nv)`` with the rows ``|y_j| <= u_j`` (``[[0, 0], [I, -I], [-I, -I]]``;
    the first ``na`` rows take ``A``), the costs ``(2 nv,)`` (1 per normal force, 0.01 per tangential and
    ``0.01 / torsion`` per torsional magnitude ``u_j``) and the bounds ``(2 nv,)`` (``y`` free, ``u >= 0``).
    """
    w = np.zeros(nv)
    w[0::4] = 1.0
    pen = np.zeros(nv)
    pen[1::4] = pen[2::4] = 0.01
    pen[3::4] = 0.01 / torsion if torsion > 0 else 0.0
    frame = np.zeros((na + 2 * nv, 2 * nv))
    diag = np.arange(nv)
    frame[na + diag, diag] = 1.0
    frame[na + diag, nv + diag] = -1.0
    frame[na + nv + diag, diag] = -1.0
    frame[na + nv + diag, nv + diag] = -1.0
    lb = np.concatenate([np.full(nv, -np.inf), np.zeros(nv)])
    parts = (frame, np.concatenate([w, pen]), lb, np.full(2 * nv, np.inf))
    for a in parts:
        a.setflags(write=False)
    return parts


#: The HiGHS instance the LPs of one squeeze (or of every grasp of one :func:`attach_squeeze`) share,
#: inside :func:`_one_highs` (``None`` outside: each LP makes its own).
_SHARED_HIGHS: contextvars.ContextVar[Any] = contextvars.ContextVar("p2popt_squeeze_highs", default=None)


def _new_highs() -> Any:
    """A HiGHS instance with the squeeze's options (presolve on, dual simplex strategy, no output), or
    ``None`` when HiGHS refuses the options.
    """
    from scipy.optimize._highspy import _core as h

    highs = h._Highs()
    opts = h.HighsOptions()
    opts.presolve = "on"
    opts.highs_debug_level = h.HighsDebugLevel.kHighsDebugLevelNone
    opts.log_to_console = False
    opts.output_flag = False
    opts.simplex_strategy = h.simplex_constants.SimplexStrategy.kSimplexStrategyDual
    if highs.passOptions(opts) == h.HighsStatus.kError:
        return None
    return highs


@contextlib.contextmanager
def _one_highs() -> Iterator[None]:
    """Inside the block the squeeze's LPs are solved one after the other by one HiGHS instance (its model
    cleared before each: the same solutions as fresh instances, ~0.6 ms less per LP); nested blocks use
    the outer instance.
    """
    if _SHARED_HIGHS.get() is not None:
        yield
        return
    token = _SHARED_HIGHS.set(_new_highs())
    try:
        yield
    finally:
        _SHARED_HIGHS.reset(token)


def _highs_lp(
    c: np.ndarray, A_ub: np.ndarray, b_ub: np.ndarray, A_eq: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> np.ndarray | None:
    """``argmin c^T x`` s.t. ``A_ub x <= b_ub``, ``A_eq x = 0``, ``lb <= x <= ub`` (dense arrays), or ``None``.

    What ``scipy.optimize.linprog(..., method="highs")`` computes, without its per-call Python: the same
    HiGHS model (the rows ``[A_ub; A_eq]`` in compressed-column form, infinite bounds as HiGHS's
    infinity), the same options (presolve on, dual simplex strategy, no output), and the same
    acceptance (HiGHS reports optimal and the point passes linprog's check: bounds, inequality slacks
    and equality residuals within ``10 sqrt(1e-9)``), so the same solutions.
    """
    from scipy.optimize._highspy import _core as h

    highs = _SHARED_HIGHS.get()
    if highs is None:
        highs = _new_highs()
    else:
        highs.clearModel()  # model, basis and solution cleared, options kept: a fresh instance's solutions
    n_ub = len(A_ub)
    M = np.vstack((A_ub, A_eq)).T  # row j: column j of the constraint matrix
    col, row = np.nonzero(M)
    start = np.zeros(M.shape[0] + 1, dtype=np.int32)
    np.cumsum(np.bincount(col, minlength=M.shape[0]), out=start[1:])
    big = h.kHighsInf

    def finite(v: np.ndarray) -> np.ndarray:  # +-inf as HiGHS's infinity
        v = np.array(v, dtype=float)
        inf = np.isinf(v)
        v[inf] = np.sign(v[inf]) * big
        return v

    rhs = np.concatenate([finite(b_ub), np.zeros(len(A_eq))])
    lhs = np.concatenate([np.full(n_ub, -big), np.zeros(len(A_eq))])
    if highs is None:
        return None
    # the model from arrays (no element-wise copies into a HighsLp); no integer columns
    status = highs.passModel(
        len(c), len(rhs), len(col), int(h.MatrixFormat.kColwise), int(h.ObjSense.kMinimize), 0.0,
        np.asarray(c, dtype=float), finite(lb), finite(ub), lhs, rhs, start, row.astype(np.int32),
        np.ascontiguousarray(M[col, row]), np.zeros(len(c), dtype=np.int32),
    )  # fmt: skip
    if status == h.HighsStatus.kError:
        return None
    if highs.run() == h.HighsStatus.kError or highs.getModelStatus() != h.HighsModelStatus.kOptimal:
        return None
    sol = highs.getSolution()
    x = np.array(sol.col_value, dtype=float)
    act = np.array(sol.row_value, dtype=float)
    tol = math.sqrt(1e-9) * 10
    if math.isnan(highs.getObjectiveValue()):  # the info's objective_function_value
        return None
    # linprog's checks (no NaN; bounds, slacks and equality residuals within tol) as comparisons that hold:
    # a NaN fails each of them, so this rejects exactly the points those checks reject
    if not ((x >= lb - tol).all() and (x <= ub + tol).all()):
        return None
    if not ((rhs[:n_ub] - act[:n_ub] >= -tol).all() and (np.abs(act[n_ub:]) <= tol).all()):
        return None
    return x


def _margin(A: np.ndarray, D: np.ndarray, b: np.ndarray, y: np.ndarray, tags: list[str]) -> tuple[float, str]:
    """Largest factor ``s <= _S_CAP`` with ``A y + s D <= b`` for the fixed grip ``y`` (over the rows with
    ``D > 1e-15``: ``min max(b - A y, 0) / D``), and the tag of the binding row (the first on ties; ``""``
    when no row binds below the cap).
    """
    rows = np.flatnonzero(D > 1e-15)
    if len(rows) == 0:
        return _S_CAP, ""
    v = np.maximum((b - A @ y)[rows], 0.0) / D[rows]
    i = int(np.argmin(v))
    if not v[i] < _S_CAP:
        return _S_CAP, ""
    return float(v[i]), tags[rows[i]]


def _room(A: np.ndarray, D: np.ndarray, b: np.ndarray, y: np.ndarray, s: float) -> float:
    """Largest scale ``l`` with ``l (A y + s D) <= b`` on the rows with ``b > 0`` (``inf`` when none binds);
    rows with ``b = 0`` keep their sign under any ``l >= 0``.
    """
    val = A @ y + s * D
    rows = (b > 0.0) & (val > 0.0)
    return float(np.min(b[rows] / val[rows])) if np.any(rows) else math.inf


def _fits(A: np.ndarray, D: np.ndarray, b: np.ndarray, y: np.ndarray, s: float) -> bool:
    """Whether the grip ``y`` meets ``A y + s D <= b`` within ``_TOL`` (relative to the largest ``|b|``)."""
    return not np.max(A @ y + s * D - b) > _TOL * max(1.0, np.abs(b).max())


def _row_tags(mdl: _Model, names: list[str], actuators: bool, limit: np.ndarray, nq: int) -> list[str]:
    nc = len(mdl.C)
    tags = ["squeeze"] * nc
    for n in names:
        tags += [n] * nc
    if actuators:
        fin = int(np.isfinite(limit).sum())
        for n in ["squeeze", *names]:
            tags += [n] * (2 * fin)
        tags += ["joint limit"] * (2 * nq)
    return tags


def squeeze_forces(
    hand: Hand,
    world_T_wrist: np.ndarray,
    q: np.ndarray,
    contacts: Sequence[Contact],
    com: np.ndarray,
    settings: ForceSettings | None = None,
    kp: np.ndarray | None = None,
    force_limit: np.ndarray | None = None,
) -> SqueezeForces:
    """The force-aware squeeze of a grasp (see the module docstring for the problem).

    Args:
        hand: the hand.
        world_T_wrist: ``(4, 4)`` wrist pose.
        q: ``(nq_fingers,)`` finger joints of the grasp.
        contacts: the grasp's contacts (points on the pads, inward object normals).
        com: ``(3,)`` object centre of mass, world frame [m].
        settings: protocol, friction and safety.
        kp: ``(nq_fingers,)`` position gains (default :func:`actuator_arrays`).
        force_limit: ``(nq_fingers,)`` actuator force limits, ``inf`` for none (default
            :func:`actuator_arrays`).

    Raises:
        BadInputError: bad settings, no contacts, or arrays of the wrong shape.
    """
    s = settings or ForceSettings()
    s.check()
    q = np.asarray(q, dtype=float).reshape(-1)
    d_kp, d_lim = _default_actuators(hand)
    kp = d_kp if kp is None else np.asarray(kp, dtype=float).reshape(-1)
    limit = d_lim if force_limit is None else np.asarray(force_limit, dtype=float).reshape(-1)
    nq = hand.nq_fingers
    if q.shape != (nq,) or kp.shape != (nq,) or limit.shape != (nq,):
        raise BadInputError(f"hand {hand.name}: q, kp and force_limit need {nq} values each")
    if not contacts:
        raise BadInputError("a force-aware squeeze needs at least one contact")
    points = np.array([c.point for c in contacts], dtype=float)
    normals = np.array([c.normal for c in contacts], dtype=float)
    com = np.asarray(com, dtype=float).reshape(3)
    Jv, Jw = contact_jacobians(hand, world_T_wrist, q, contacts)
    base = _build(points, normals, com, Jv, Jw, s)
    with _one_highs():
        out = _solve(hand, q, kp, limit, s, base, frozenset())
        fingers = [f for f in dict.fromkeys(c.finger for c in contacts) if f in hand.fingers]
        if not out.valid and len(fingers) > 2:
            # a finger that cannot push (e.g. a joint at its limit) may just touch: try each finger unloaded
            for f in fingers:
                idx = frozenset(i for i, c in enumerate(contacts) if c.finger == f)
                alt = _solve(hand, q, kp, limit, s, base, idx, unloaded=(f,))
                if alt.margin > out.margin + 1e-9:
                    out = alt if alt.valid or not out.valid else out
    return out


def _solve(
    hand: Hand, q: np.ndarray, kp: np.ndarray, limit: np.ndarray, s: ForceSettings, base: _Model,
    exclude: frozenset[int], unloaded: tuple[str, ...] = (),
) -> SqueezeForces:  # fmt: skip
    """The squeeze with the contacts in ``exclude`` carrying no force."""
    nq = hand.nq_fingers
    mdl = base
    if exclude:
        rows = np.zeros((4 * len(exclude), base.G.shape[1]))
        for r, (i, j) in enumerate((i, j) for i in sorted(exclude) for j in range(4)):
            rows[r, 4 * i + j] = 1.0
        mdl = replace(base, tor_eq=np.vstack([base.tor_eq, rows]))
    names_, values = _wrenches(s)
    wrenches = dict(zip(names_, values, strict=True))
    names = list(names_)
    # least-norm response over the variables not held at zero (torsion of point contacts, unloaded contacts)
    keep = ~np.any(np.abs(mdl.tor_eq) > 0, axis=0) if len(mdl.tor_eq) else np.ones(mdl.G.shape[1], dtype=bool)
    Gp = np.zeros((mdl.G.shape[1], 6))
    Gp[keep] = np.linalg.pinv(mdl.G[:, keep], rcond=1e-10)
    responses = [-(Gp @ w) for w in wrenches.values()]
    settings_dict = _settings_dict(s)
    lower, upper = hand.lower, hand.upper
    A, D, b = _inequalities(mdl, responses, q, lower, upper, kp, limit, actuators=True)
    tags = _row_tags(mdl, names, True, limit, nq)
    unbalanced = [n for n, w, r in zip(names, values, responses, strict=True)
                  if _norm(mdl.G @ r + w) > 1e-6 * max(1.0, _norm(w))]  # fmt: skip

    # The grip LP at the full safety factor first. Every row is A y + s D <= b with b >= 0 and G y = 0 is
    # homogeneous, so when that grip y meets the rows at s it also meets them at (l y, l s) for the room
    # l = min b_i / (A y + s D)_i over the rows with b_i > 0 (closed form): when l s is clearly beyond S,
    # the largest factor s* is above S, the design factor min(S, s*) is S and this grip is the design's own
    # LP solution; the largest-factor LP, whose grip is only a failed design's fallback, is not solved.
    shrink = 1.0 - 1e-6
    y_full = _min_grip(A, D, b, s.safety * shrink, mdl, s.torsion)
    if y_full is not None and _fits(A, D, b, y_full, s.safety * shrink) and (
        _room(A, D, b, y_full, s.safety * shrink) * shrink >= 1.0 + _SURE
    ):
        design, y = s.safety, y_full
    else:
        s_star, y_lp = _max_factor(A, D, b, mdl)
        design = min(s.safety, s_star)
        y = None
        if y_lp is not None:
            y = y_full if design == s.safety else _min_grip(A, D, b, design * shrink, mdl, s.torsion)
        if y is None or not _fits(A, D, b, y, design * shrink):
            y = y_lp if y_lp is not None else np.zeros(mdl.G.shape[1])
    margin, limiting = _margin(A, D, b, y, tags)
    if unbalanced:
        margin, limiting = 0.0, unbalanced[0]

    reason = ""
    if unbalanced:
        reason = (
            f"the contacts cannot balance the test wrench {unbalanced[0]} at all (they span too few wrench "
            "directions)"
        )
    elif margin < s.min_margin:
        reason = _why(mdl, responses, names, q, lower, upper, kp, limit, s, hand, margin, limiting)
    tau = mdl.T @ y
    dq = tau / kp
    usage = 0.0
    fin = np.isfinite(limit)
    if fin.any():
        Tf, lf = mdl.T[fin], limit[fin]
        for r in [np.zeros_like(y), *(margin * rr for rr in responses)] if margin < _S_CAP else [np.zeros_like(y)]:
            usage = max(usage, float(np.max(np.abs(Tf @ (y + r)) / lf)))
    yk = y.reshape(-1, 4)
    forces = np.einsum("kij,kj->ki", mdl.B, yk)
    return SqueezeForces(
        valid=not reason,
        reason=reason,
        margin=margin,
        safety=design,
        limiting=limiting,
        normal=yk[:, 0].copy(),
        forces=forces,
        torsion=yk[:, 3].copy(),
        joint_torque=tau,
        dq=dq,
        q_squeeze=np.clip(q + dq, np.minimum(lower, q), np.maximum(upper, q)),
        actuator_usage=usage,
        settings=settings_dict,
        unloaded=unloaded,
    )


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm`` of a vector (``sqrt(v . v)``, the same value) without its per-call overhead."""
    return math.sqrt(v.dot(v))


def _settings_dict(s: ForceSettings) -> dict:
    return {
        "mass": float(s.mass), "protocol": s.protocol, "force_per_kg": float(s.force_per_kg),
        "gravity": float(s.gravity), "mu": float(s.mu), "torsion": float(s.torsion), "safety": float(s.safety),
        "min_margin": float(s.min_margin), "cone_edges": int(s.cone_edges),
    }  # fmt: skip


def _why(mdl, responses, names, q, lower, upper, kp, limit, s, hand, margin, limiting) -> str:
    """Why the margin is below ``min_margin``: the actuators (and which joint), or the contact geometry."""
    A0, D0, b0 = _inequalities(mdl, responses, q, lower, upper, kp, limit, actuators=False)
    s_free, _ = _max_factor(A0, D0, b0, mdl)
    if s_free < s.min_margin:
        return (
            f"the contacts cannot resist the test wrench {limiting or names[0]} even with an unlimited squeeze "
            f"(margin {s_free:.2f} < {s.min_margin:g} with mu = {s.mu:g}, torsional friction {s.torsion:g} m)"
        )
    y = _min_grip(A0, D0, b0, s.min_margin, mdl, s.torsion)
    detail = ""
    if y is not None:
        worst, where = 0.0, ""
        for name, r in zip(["squeeze", *names], [np.zeros_like(y), *(s.min_margin * rr for rr in responses)],
                           strict=True):  # fmt: skip
            tau = mdl.T @ (y + r)
            ratio = np.abs(tau) / limit
            j = int(np.argmax(ratio))
            if ratio[j] > worst:
                unit = _unit(hand, j)
                worst = float(ratio[j])
                where = f"{hand.joint_names[j]} needs {abs(tau[j]):.3g} {unit} ({name}), limit {limit[j]:.3g} {unit}"
        cmd = q + (mdl.T @ y) / kp
        over = np.nonzero((cmd > upper + 1e-9) | (cmd < lower - 1e-9))[0]
        if worst > 1.0:
            detail = f": {where}"
        elif len(over):
            j = int(over[0])
            detail = f": the squeeze command of {hand.joint_names[j]} ({cmd[j]:.3f}) is past its joint limit"
    return (
        f"needs more than the actuators allow to resist the test wrenches (margin {margin:.2f} < "
        f"{s.min_margin:g}){detail}"
    )


def _unit(hand: Hand, j: int) -> str:
    """``N m`` for a revolute joint, ``N`` for a prismatic one."""
    m = hand.model
    return "N" if m.joints[m.getJointId(hand.joint_names[j])].shortname().startswith("JointModelP") else "N m"


# ---------------------------------------------------------------------------------------------- results
def object_com(obj) -> np.ndarray:
    """Centre of mass ``(3,)`` of a uniform-density object, world frame [m] (hull centroid when the mesh is
    not watertight).
    """
    mesh = obj.mesh
    if getattr(obj, "watertight", False) and mesh.volume > 0:
        return np.asarray(mesh.center_mass, dtype=float)
    return np.asarray(obj.centroid, dtype=float)


def squeeze_of_grasp(
    hand: Hand, grasp: Grasp, com: np.ndarray, settings: ForceSettings | None = None,
    kp: np.ndarray | None = None, force_limit: np.ndarray | None = None,
) -> SqueezeForces:  # fmt: skip
    """:func:`squeeze_forces` of a grasp record."""
    q = np.asarray(grasp.q, dtype=float)
    return squeeze_forces(hand, grasp.world_T_wrist, q, grasp.contacts, com, settings, kp, force_limit)


def _with_squeeze_knots(grasp: Grasp, q_squeeze: np.ndarray) -> Grasp:
    """The grasp's trajectory with its squeeze knots set to the force-aware command: linear from the last
    ``grasp`` knot to ``q_squeeze``, the wrist held at the grasp knot's pose.
    """
    traj = grasp.trajectory
    if traj is None:
        return grasp
    idx = [i for i, ph in enumerate(traj.phase) if ph == "squeeze"]
    g_idx = [i for i, ph in enumerate(traj.phase) if ph == "grasp"]
    if not idx or not g_idx:
        return grasp
    g = g_idx[-1]
    q0 = np.asarray(traj.q[g], dtype=float)
    dq = np.asarray(q_squeeze, dtype=float) - np.asarray(grasp.q, dtype=float)
    qs, ws, wq = list(traj.q), list(traj.wrist_position), list(traj.wrist_quaternion_wxyz)
    for m, i in enumerate(idx, start=1):
        qs[i] = tuple(float(v) for v in q0 + dq * m / len(idx))
        ws[i], wq[i] = traj.wrist_position[g], traj.wrist_quaternion_wxyz[g]
    traj = replace(traj, q=tuple(qs), wrist_position=tuple(ws), wrist_quaternion_wxyz=tuple(wq))
    return replace(grasp, trajectory=traj)


def squeeze_records(grasps: Sequence[Grasp], hand: Hand, obj, settings: ForceSettings) -> tuple[Grasp, ...]:
    """``grasps`` with the squeeze of every valid grasp with contacts recorded (``Grasp.squeeze``, as
    :func:`attach_squeeze` computes it for ``obj``'s centre of mass), nothing else changed (validity,
    trajectory): a batch computes them in the task that solved the grasps, and :func:`attach_squeeze` of
    the same settings then takes the recorded squeezes up instead of computing them again (the same result).
    """
    settings.check()
    com = object_com(obj)
    out = []
    with _one_highs():
        for g in grasps:
            if g.valid and g.contacts:
                g = replace(g, squeeze=squeeze_of_grasp(hand, g, com, settings).to_dict())
            out.append(g)
    return tuple(out)


def attach_squeeze(
    result: SolveResult, hand: Hand, obj, settings: ForceSettings | None = None, mark_invalid: bool = True
) -> SolveResult:
    """Compute the force-aware squeeze of every valid grasp of a result and record it.

    Each valid grasp gets ``Grasp.squeeze`` (:meth:`SqueezeForces.to_dict`), and its trajectory's squeeze
    knots become the command. With ``mark_invalid`` a grasp whose squeeze is not force-valid becomes
    invalid with the reason (``result.valid`` / ``result.best`` are then force-valid grasps only); the
    settings go to ``result.extra["squeeze"]``.
    """
    s = settings or ForceSettings(protocol="table" if obj.on_table else "free")
    s.check()
    com = object_com(obj)
    grasps = []
    n_ok = n = 0
    with _one_highs():  # one HiGHS instance for the LPs of every grasp
        for g in result.grasps:
            if not g.valid or not g.contacts:
                grasps.append(g)
                continue
            if g.squeeze is not None and g.squeeze.get("settings") == _settings_dict(s):
                # computed before (ahead of the trajectories, or by squeeze_records where the grasp was
                # solved): the same squeeze, only the squeeze knots to update
                n += 1
                n_ok += bool(g.squeeze["valid"])
                g2 = _with_squeeze_knots(g, np.asarray(g.squeeze["q_squeeze"], dtype=float))
                if mark_invalid and not g.squeeze["valid"]:
                    g2 = replace(g2, valid=False, reason=f"squeeze: {g.squeeze['reason']}")
                grasps.append(g2)
                continue
            sq = squeeze_of_grasp(hand, g, com, s)
            n += 1
            n_ok += sq.valid
            g2 = replace(_with_squeeze_knots(g, sq.q_squeeze), squeeze=sq.to_dict())
            if mark_invalid and not sq.valid:
                g2 = replace(g2, valid=False, reason=f"squeeze: {sq.reason}")
            grasps.append(g2)
    if mark_invalid:
        grasps.sort(key=lambda g: not g.valid)
    extra = {**result.extra, "squeeze": {"computed": n, "force_valid": n_ok, "com": com.tolist(), **_settings_dict(s)}}
    reason = result.reason
    if mark_invalid and n and not n_ok:
        reason = f"none of the {n} valid grasps can resist the test wrenches (see each grasp's reason)"
    return replace(result, grasps=tuple(grasps), extra=extra, reason=reason)
