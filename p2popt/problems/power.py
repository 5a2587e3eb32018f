r"""Power grasps: the differentiable force-closure (DFC) energy of Liu et al. 2021 over the whole hand.

Decision variables ``x = [t (3), w (3), q (nq_fingers)]``: the wrist position [m], a Cayley vector
about the round's nominal wrist rotation (``R = R0 cay(w)``, as in :mod:`p2popt.problems.precise`)
and **all** finger joints [rad]. Contacts: ``contacts_per_finger`` pad points on every finger.

DFC's energy is ``E = ||G c||_2 + w_dist sum_i |phi(x_i)| + w_pen E_pen`` with ``G`` the grasp map
of all contacts and ``c`` the inward surface normals at the contacts: ``G c = 0`` with ``G`` of full
rank means force closure under friction. Here, as in the precision problem, the distance and
penetration terms are constraints rather than penalties (an exact-penalty equivalent that IPOPT
handles directly), and the force-closure term is torque-scaled::

    min  w_E (||sum c_i||^2 + ||sum (x_i - o) x c_i||^2 / L^2) + w_align sum_i (1 - n_i^T c_i)
         + w_reg (||q - q_ref||^2 + ||w||^2)
    s.t. contact_band[0] <= phi(x_i) <= contact_band[1]      (DFC's distance term)
         n_k^T (p_k(x) - w_k) >= margin                       (DFC's penetration term, FCL witnesses)
         q_lower <= q <= q_upper, per-round trust region

with ``phi``/``c`` the smooth polytope signed distance of :mod:`p2popt.surface` (planes selected
around each contact every round), ``n_i`` the pads' outward normals, ``o`` the object centroid and
``L`` half its largest extent. Witnesses (hand shapes vs object pieces, the table and finger pairs)
are refreshed between rounds.

Validity (checked with FCL and the real mesh): force closure, i.e. the Ferrari-Canny ``Q1`` of the
friction-cone edges (``mu``, 8 edges) is above ``q1_min`` (``Q1 > 0`` if and only if the origin is
inside the wrench hull; the minimum singular value of the edge wrench matrix is reported too, it is
``> 0`` whenever ``Q1 > 0``); hand-object, hand-table and self penetration at most
``penetration_max`` (1 mm), the self penetration over every link pair of different fingers and the
palm that can collide (:func:`~p2popt.collision.validity_self_pairs`: adjacent links and pairs
touching in the open posture left out), the reason naming the deepest pair; every contact within
``tol.CONTACT_DISTANCE_MAX`` of the surface.

Starts: the palm faces the object (palm normal along a sampled approach direction, fingers across the
object's long axis when it is elongated) a few millimetres off its surface, and each finger closes
from the ``open`` posture toward a fist (flexion joints near their limits, the thumb in its ``pinch``
opposition) until it first touches the object (FCL).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from p2popt import tol
from p2popt.collision import CollisionWorld, deepest_self_penetration, power_self_pairs, validity_self_pairs
from p2popt.errors import BadInputError, HandError
from p2popt.grasp import e_precise, hull_epsilon, nnls, primitive_wrenches, wrench_residual
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.objects import GraspObject
from p2popt.problems.core import Evaluation
from p2popt.problems.motion import FrameMotion
from p2popt.problems.params import ParamPack
from p2popt.problems.power_starts import PowerGuess, PowerStarts
from p2popt.problems.rotation import cayley, cayley_np
from p2popt.problems.rounds import RoundInput, run_rounds
from p2popt.problems.settings import (
    Margins,
    SolverOptions,
    SurfaceModel,
    TrustRegion,
    check_choice,
    check_int,
    check_number,
)
from p2popt.problems.solver import NLP, SolverCall, make_solver
from p2popt.problems.sqp import DOMINATOR_FREE_FLAGS, Buffered
from p2popt.problems.starts import failure_summary, solve_starts
from p2popt.problems.witness import MM, WitnessRows, margin_bound
from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult, quat_wxyz_from_matrix
from p2popt.surface import SmoothPolytopeSDF, local_sdf_expr, local_sdf_jacobian_expr, select_planes

#: How the power NLP's first derivatives are formed (:class:`~p2popt.problems.motion.FrameMotion`'s chain
#: rule): part of the compiled copies' cache key, change it when that code changes.
DERIVATIVES_FORM = "power-frame-motion-1"
#: Validity bound of a power grasp's penetration [m].
POWER_PENETRATION_MAX = tol.POWER_PENETRATION_MAX
#: Default lower bound of a force-closure grasp's Q1 (torques scaled by the largest contact radius).
Q1_MIN = 1e-3
#: The NLP keeps this many of each finger's most distal shapes apart from those of the other fingers and
#: the palm (Allegro: 66 pairs). With the two most distal (32 pairs) the rounds' most common rejection was a
#: pair the rows did not see (a middle finger's distal link in the ring's middle link, the index's middle
#: link in the thumb): 125 of 192 starts valid before the squeeze on seeds 0-3 against 145 with three.
SELF_SHAPES = 3
#: NLP settings of the power grasp. Default ``solver="sqp"``: rounds of 8 Gauss-Newton SQP iterations
#: (residuals of the force-closure energy, the alignment and the regulariser; the slack cost is linear)
#: with the QP in variables scaled to the trust region (unscaled, the model's eigenvalue floor lets the
#: steps run to the box and the L1 line search cuts nearly every one: allegro on the 40 mm cube 0 of 6
#: valid starts instead of 4) and the model shifted by its floor (``sqp_projection="shift"``, a
#: Levenberg-Marquardt damping: 34 of 48 benchmark starts valid after the squeeze instead of 30 with the
#: eigenvalues clipped); rounds refresh witnesses and planes and snap the fingertips, and the
#: validity check judges every round. ``solver="ipopt"`` (the reference path): IPOPT rounds of at most
#: 80 iterations (constraint tolerances 0.1 um / 10 um).
POWER_SOLVER = SolverOptions(
    solver="sqp",
    max_iter=80, tol=1e-6, acceptable_tol=1e-4, acceptable_iter=3, constr_viol_tol=1e-7,
    acceptable_constr_viol_tol=1e-5, sqp_hessian="gauss-newton", sqp_max_iter=8, sqp_scale_variables=True,
    sqp_projection="shift",
)



@dataclass(frozen=True)
class PowerSettings:
    """Settings of the power-grasp problem (lengths in metres), checked field by field.

    Attributes:
        contacts_per_finger: pad candidates used per finger (the first ones of each finger's list).
        mu: friction coefficient of the force-closure test.
        q1_min: smallest Q1 of a valid grasp.
        penetration_max: largest FCL penetration of a valid grasp (object, table, self) [m].
        rounds: maximum witness-refresh rounds per start (valid power grasps arrive late: 16 instead of 12
            rounds gave 178 instead of 169 of 192 benchmark starts valid after the squeeze on seeds 4-7).
        w_energy: weight of the torque-scaled force-closure energy.
        w_align: weight of the pad-normal alignment term.
        w_reg: weight of the regulariser.
        w_slack: weight of the elastic contact slack [1/mm] (exact L1 penalty of the upper band).
        palm_contact: the centre of the palm face is a contact candidate too (DFC puts contacts
            anywhere on the hand; without the palm a wrap around a box cannot balance).
        wrap_shift: range of the start's shift of the object from the finger bases toward the wrist,
            in units of its half size along the fingers.
        min_fingers: fingers (the thumb among them) that must touch in a valid grasp.
        standoffs: initial palm-object gaps tried by a start [m] (the one whose closed fingers leave
            the pads nearest to the surface is used).
        touch: a closing finger stops when one of its shapes is this close to the object [m].
        closing: how a start closes the fingers: ``aimed`` (each finger toward the candidate posture
            whose pad lands nearest the object's surface, see
            :meth:`~p2popt.problems.power_starts.PowerStarts._aimed_targets`) or ``fist`` (every
            finger toward a fist, the thumb toward its pinch posture).
        snap: after every round (and at the start) a fingertip up to this far from the object [m] is
            moved onto it (:meth:`~p2popt.problems.power_starts.PowerStarts.snap_fingers`); 0: off.
        joint_margin: the NLP and the snap keep the finger joints this far [rad] inside their limits (joints
            whose range is under 4 margins keep their limits), so that the force squeeze can close a grasp
            further (a joint at its limit cannot): with the starts across an elongated object's axis, 0.05
            rad gave 162 instead of 153 of 192 benchmark starts (seeds 0-3) valid after the squeeze, 169
            instead of 156 on seeds 4-7 (0.1 rad: fewer on the cylinder, the wrap needs the range).
        palm_face_rows: rows per object piece of the piece's vertices nearest the palm box's faces against
            those face planes, turning with the palm (:class:`~p2popt.problems.witness.WitnessRows`' face
            rows); 0 (default): the palm's nearest point only. 8 halves the rejected rounds (11-13 % less CPU
            per start) but more cylinder grasps fail the squeeze (docs/throughput.md, "the palm's face rows").
        solver: NLP solver options (:data:`POWER_SOLVER`).
        derivatives: how the SQP's first derivatives are formed: ``ad`` (CasADi's automatic
            differentiation over the variables) or ``chain`` (the chain rule through the frames' motion,
            :mod:`p2popt.problems.motion`, and the smooth distance's closed-form Jacobian: the same
            derivatives to round-off in a function a half (6 planes) to a quarter (48 planes) the size,
            whose compiled copies cost a third of the compiler's CPU; its round-off moves seeded starts:
            docs/throughput.md, "The power derivatives by the chain rule").
        trust: per-round trust region.
        margins: lower bounds of the linearised distances.
        surface: smooth signed-distance model at the contacts.
    """

    contacts_per_finger: int = 1
    mu: float = tol.FRICTION_MU
    q1_min: float = Q1_MIN
    penetration_max: float = POWER_PENETRATION_MAX
    rounds: int = 16
    w_energy: float = 1.0
    w_align: float = 1e-3
    w_reg: float = 1e-4
    w_slack: float = 10.0
    palm_contact: bool = True
    wrap_shift: tuple[float, float] = (0.0, 0.3)
    min_fingers: int = 3
    standoffs: tuple[float, ...] = (3e-3, 15e-3)
    touch: float = 1e-3
    closing: str = "aimed"
    snap: float = 5e-3
    joint_margin: float = 0.05
    palm_face_rows: int = 0
    solver: SolverOptions = POWER_SOLVER
    derivatives: str = "ad"
    trust: TrustRegion = TrustRegion(translation=8e-3, rotation=0.15, joint=0.3)
    margins: Margins = Margins(object=-0.2e-3, table=0.0, self_collision=0.0, activation=0.02)
    surface: SurfaceModel = SurfaceModel(contact_band=(-0.2e-3, 0.4e-3))

    def __post_init__(self) -> None:
        o = "PowerSettings"
        check_int(o, "contacts_per_finger", self.contacts_per_finger, 1)
        check_number(o, "mu", self.mu, 0.0, 10.0, low_open=True)
        check_number(o, "q1_min", self.q1_min, 0.0, 1.0)
        check_number(o, "penetration_max", self.penetration_max, 0.0, 0.01, unit="m")
        check_int(o, "rounds", self.rounds, 1)
        for name in ("w_energy", "w_align", "w_reg", "w_slack"):
            check_number(o, name, getattr(self, name), 0.0)
        if not isinstance(self.palm_contact, bool):
            raise BadInputError(f"{o}.palm_contact must be true or false, got {self.palm_contact!r}")
        ws = tuple(self.wrap_shift)
        if len(ws) != 2:
            raise BadInputError(f"{o}.wrap_shift must be (low, high), got {self.wrap_shift!r}")
        check_number(o, "wrap_shift[0]", ws[0], -1.0, 1.0)
        check_number(o, "wrap_shift[1]", ws[1], ws[0], 1.0)
        check_int(o, "min_fingers", self.min_fingers, 1)
        if not self.standoffs:
            raise BadInputError(f"{o}.standoffs must name at least one palm-object gap [m]")
        for k, v in enumerate(self.standoffs):
            check_number(o, f"standoffs[{k}]", v, 0.0, 0.2, unit="m")
        check_number(o, "touch", self.touch, 0.0, 0.05, low_open=True, unit="m")
        check_choice(o, "closing", self.closing, ("aimed", "fist"))
        check_choice(o, "derivatives", self.derivatives, ("ad", "chain"))
        check_number(o, "snap", self.snap, 0.0, 0.05, unit="m")
        check_number(o, "joint_margin", self.joint_margin, 0.0, 0.5, unit="rad")
        check_int(o, "palm_face_rows", self.palm_face_rows, 0)
        for name, kind in (
            ("solver", SolverOptions), ("trust", TrustRegion), ("margins", Margins), ("surface", SurfaceModel)
        ):
            if not isinstance(getattr(self, name), kind):
                raise BadInputError(f"{o}.{name} must be a {kind.__name__}, got {getattr(self, name)!r}")

    def check(self) -> None:
        """Re-run the field checks (they already ran at construction)."""
        self.__post_init__()


@functools.lru_cache(maxsize=8)
def _shared_nlp(
    hand: Hand, settings: PowerSettings, n_planes: int, n_pieces: int, table: bool,
    self_pairs: tuple[tuple[int, int], ...],
) -> list:
    """The NLP and solver built for power problems of this hand, settings, contact plane count and collision
    layout (object pieces, table, self pairs) (a list :meth:`PowerGraspProblem._build` fills with its first
    build), one per process: their NLPs are the same expression, and the solver keeps no state between
    solves (a start's result depends only on its seed and index).
    """
    return []


class PowerGraspProblem(PowerStarts):
    """All-finger force-closure grasp NLP for one hand and one object, built once.

    Args:
        hand: the hand.
        obj: the object (world frame).
        settings: :class:`PowerSettings`.
        table: override whether the table ``z = 0`` is in the collision world.
    """

    name = "power"

    def __init__(
        self, hand: Hand, obj: GraspObject, settings: PowerSettings | None = None, table: bool | None = None
    ) -> None:
        self.hand = hand
        self.obj = obj
        self.settings = settings or PowerSettings()
        self.table = obj.on_table if table is None else bool(table)
        n = self.settings.contacts_per_finger
        for f in hand.fingers.values():
            if len(f.pads) < n:
                raise BadInputError(
                    f"hand {hand.name}: {f.name} has {len(f.pads)} pad candidates, fewer than contacts_per_finger={n}"
                )
        self._tip_of = {}
        for f in hand.fingers.values():
            tips = [i for i, sh in enumerate(hand.shapes) if sh.frame_id == f.tip_frame_id]
            self._tip_of[f.name] = tips or hand.shapes_of([f.name])[-1:]
        self._tip_of["palm"] = hand.shapes_of(["palm"])
        self._palm_shapes = hand.shapes_of(["palm"])  # the shapes no snap moves
        self.planes = obj.planes()
        self.sdf = SmoothPolytopeSDF(self.planes, self.settings.surface.sharpness)
        self._palm_geometry()
        # contact candidates: (name, pad index, frame id, point (3,) and outward normal (3,) in that frame)
        specs = [
            (f.name, k, f.tip_frame_id, f.pads[k], f.pad_normals[k]) for f in hand.fingers.values() for k in range(n)
        ]
        if self.settings.palm_contact and self._tip_of["palm"]:
            specs.append(("palm", 0, hand.frame_id(hand.wrist_frame), self.palm_point, self.palm_normal))
        self.specs = tuple(specs)
        self.pads = tuple((sp[0], sp[1]) for sp in specs)
        self.origin = np.asarray(obj.mesh.centroid, dtype=float)
        self.torque_length = max(0.5 * float(obj.max_extent), 1e-3)
        self.self_pairs = power_self_pairs(hand, distal=SELF_SHAPES)
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        self.world = CollisionWorld(hand, pieces, table=self.table, self_pairs=self.self_pairs)
        # the validity check measures every link pair of different fingers (and the palm) that can collide; it
        # shares the NLP world's shapes and placement, so the pairs both measure are measured once
        self.check_world = self.world.sharing(validity_self_pairs(hand))
        self._world_at: list[np.ndarray] | None = None  # the frame poses the world was last fully placed at
        self._object_tables()
        self._build()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        """The NLP, its solver and the bounds. The NLP reads of the object only its plane count and its
        collision world's layout (pieces, table, self pairs; the object's centre and size are parameters):
        problems of the same hand and settings on objects alike in those share one NLP and solver (the same
        functions, so the same iterates), built once per process (:func:`_shared_nlp`).
        """
        s = self.settings
        hand = self.hand
        nqf = hand.nq_fingers
        self.n_planes = min(s.surface.max_planes, max(len(b) for _, b in self.planes))
        faces = {i: s.palm_face_rows for i in self._palm_shapes if hand.shapes[i].kind == "box"}
        self.witness_rows = WitnessRows(
            hand, self.world, range(len(hand.shapes)), unit=MM, face_slots=faces if s.palm_face_rows else None
        )
        world = self.world
        shared = _shared_nlp(hand, s, self.n_planes, world.n_pieces, world.table, tuple(world.self_pairs))
        if not shared:
            shared.append(self._build_nlp())
        self._params, self.nlp, self.solver, self._phi_fn, self.n_contacts = shared[0]
        self.nx = 6 + nqf + self.n_contacts
        # the finger joints keep joint_margin from their limits (where the range allows 4 margins): a grasp
        # with a joint at its limit cannot be squeezed further (the squeeze's command would pass the limit)
        m = np.where(hand.upper - hand.lower > 4 * s.joint_margin, s.joint_margin, 0.0)
        lower, upper = hand.lower + m, hand.upper - m
        self.q_lower, self.q_upper = lower, upper
        reach = 0.5
        n_c = self.n_contacts
        self.lbx = np.concatenate([self.origin - reach, -np.full(3, 2.0), lower, np.zeros(n_c)])
        self.ubx = np.concatenate([self.origin + reach, np.full(3, 2.0), upper, np.full(n_c, np.inf)])
        if hand.arm_q_indices:
            self.lbx[:3], self.ubx[:3] = -np.inf, np.inf

    def _build_nlp(self) -> tuple:
        """The NLP (CasADi SX, module docstring) and its solver: ``(parameter pack, NLP, solver, contact
        rows' function, contacts)``.
        """
        s = self.settings
        hand = self.hand
        nqf = hand.nq_fingers
        kin = CasadiKinematics(hand.model)
        n_c = len(self.pads)
        x = ca.SX.sym("x", 6 + nqf + n_c)
        t, w, q, slack = x[0:3], x[3:6], x[6 : 6 + nqf], x[6 + nqf :]
        P = ParamPack()
        P_R0 = P.add("R0", 3, 3)
        P_qref = P.add("q_ref", nqf)
        P_origin = P.add("origin", 3)
        # the torque scale as parameters (its values in _values), so every object with the same plane
        # count shares one expression and one compiled derivative function
        P_L2 = P.add("torque_length_sq", 1)
        P_rL = P.add("torque_weight", 1)
        K = self.n_planes
        P_A = [P.add(f"A{k}", K, 3) for k in range(n_c)]
        P_b = [P.add(f"b{k}", K) for k in range(n_c)]
        P_wit = self.witness_rows.parameters(P.add)

        R = ca.mtimes(P_R0, cayley(w))
        q_model = ca.vertcat(ca.DM([0, 0, 0, 0, 0, 0, 1]), q)
        frames = sorted({sp[2] for sp in self.specs} | {sh.frame_id for sh in hand.shapes})
        placements = dict(zip(frames, kin.frame_placements(frames, q_model), strict=True))

        def world_point(fid: int, v) -> ca.SX:
            Rf, pf = placements[fid]
            return ca.mtimes(R, ca.mtimes(Rf, v) + pf) + t

        def world_vector(fid: int, v) -> ca.SX:
            return ca.mtimes(R, ca.mtimes(placements[fid][0], v))

        motion = None
        if s.derivatives == "chain":
            try:
                motion = FrameMotion(kin, q_model, nqf, frames, t, w, P_R0, R, x.numel())
            except HandError:  # a joint the chain rule does not cover: automatic differentiation
                motion = None
        derivatives = None
        if motion is None:
            f, contact_rows, residual = self._energy(s, R, placements, world_point, q, w, slack, P_qref,
                                                     P_origin, P_L2, P_rL, P_A, P_b)
            g_slots = self.witness_rows.rows(*P_wit, world_point, face_vector=world_vector)
        else:
            f, contact_rows, residual, J = self._energy_chain(s, R, placements, world_point, motion, x, q, w, slack,
                                                              P_qref, P_origin, P_L2, P_rL, P_A, P_b)
            g_slots, jac_slots = self.witness_rows.rows_and_jacobian(
                *P_wit, world_point, motion.point, face_vector=world_vector, direction_jacobian=motion.direction
            )
            n2 = 2 * n_c
            derivatives = {
                "grad_f": J[0, :].T,
                "jac_g": ca.vertcat(J[1 : 1 + n2, :], *jac_slots),
                "jac_residual": J[1 + n2 :, :],
            }
        g = ca.vertcat(contact_rows, *g_slots)
        nlp = NLP(
            "power", x, P.vector(), f, g, row_unit=MM, residual=residual, derivatives=derivatives,
            derivatives_form=DERIVATIVES_FORM, compile_flags=DOMINATOR_FREE_FLAGS if derivatives else None,
        )  # fmt: skip
        # the contact rows alone, through the function's zero-copy buffer (a round's start slacks)
        phi_fn = Buffered(ca.Function("power_phi", [x, P.vector()], [contact_rows[:n_c]]))
        return P, nlp, make_solver(nlp, s.solver), phi_fn, n_c

    def _energy(self, s, R, placements, world_point, q, w, slack, P_qref, P_origin, P_L2, P_rL, P_A, P_b):
        """The objective ``f``, the contact rows ``(2 n_c,)`` [mm] and the Gauss-Newton residuals, in ``x``."""
        xs, cs, phis, align, align_r = [], [], [], 0, []
        for k, (_, _, fid, point, normal) in enumerate(self.specs):
            xk = world_point(fid, ca.DM(point))
            phi, c = local_sdf_expr(xk, P_A[k], P_b[k], s.surface.sharpness)
            n_pad = ca.mtimes(ca.mtimes(R, placements[fid][0]), ca.DM(normal))
            xs.append(xk)
            cs.append(c)
            phis.append(phi)
            align += 1.0 - ca.dot(n_pad, c)
            align_r.append(np.sqrt(0.5 * s.w_align) * (n_pad - c))
        return self._assemble(s, xs, cs, phis, align, align_r, q, w, slack, P_qref, P_origin, P_L2, P_rL)

    @staticmethod
    def _assemble(s, xs, cs, phis, align, align_r, q, w, slack, P_qref, P_origin, P_L2, P_rL):
        force = sum(cs[1:], cs[0])
        torque = sum((ca.cross(xk - P_origin, ck) for xk, ck in zip(xs, cs, strict=True)), ca.SX.zeros(3))
        f = (
            s.w_energy * (ca.sumsqr(force) + ca.sumsqr(torque) / P_L2)
            + s.w_align * align
            + s.w_reg * (ca.sumsqr(q - P_qref) + ca.sumsqr(w))
            + s.w_slack * ca.sum1(slack)
        )
        # the same objective as residuals, f = ||r||^2 + w_slack sum s (1 - n^T c = ||n - c||^2 / 2 for
        # unit n, c; the slack cost is linear): the SQP backend's Gauss-Newton model
        residual = ca.vertcat(
            np.sqrt(s.w_energy) * force,
            P_rL * torque,
            *align_r,
            np.sqrt(s.w_reg) * (q - P_qref),
            np.sqrt(s.w_reg) * w,
        )
        # rows in millimetres (with metre rows IPOPT's gradient scaling stops these rounds early: allegro
        # on a 60 mm box 3 of 10 valid starts instead of 9); elastic contact rows: phi [mm] - slack <= upper
        # band, slack >= 0 costs w_slack per mm (an exact L1 penalty): every round is feasible even when a
        # pad starts centimetres away
        contact_rows = ca.vertcat(*[p * MM for p in phis], *[p * MM - slack[k] for k, p in enumerate(phis)])
        return f, contact_rows, residual

    def _energy_chain(self, s, R, placements, world_point, motion, x, q, w, slack, P_qref, P_origin, P_L2, P_rL,
                      P_A, P_b):
        """:meth:`_energy` (the same expressions) and the Jacobian ``(1 + 2 n_c + n_r, n_x)`` of
        ``(f, contact rows, residuals)`` by the chain rule: they depend on ``x`` only through the contact
        points ``x_k`` and pad normals ``n_k`` (and ``q``, ``w``, the slacks directly), so they are built on
        symbols for those and for the smooth distance's ``(phi, c)`` and its closed-form Jacobian, whose
        derivatives combine with the frames' motion (:class:`~p2popt.problems.motion.FrameMotion`); then
        the symbols are substituted.
        """
        n_c = len(self.specs)
        Y = [ca.SX.sym(f"y{k}", 3) for k in range(n_c)]  # contact points (world) [m]
        N = [ca.SX.sym(f"n{k}", 3) for k in range(n_c)]  # pad normals (world)
        S = [ca.SX.sym(f"s{k}", 4) for k in range(n_c)]  # smooth distance phi [m] and inward normal c
        JS = [ca.SX.sym(f"js{k}", 4, 3) for k in range(n_c)]  # d(phi, c)/dy
        subs: list[ca.SX] = []  # what each symbol stands for, in x
        for k, (_, _, fid, point, normal) in enumerate(self.specs):
            xk = world_point(fid, ca.DM(point))
            phi, c, jac = local_sdf_jacobian_expr(xk, P_A[k], P_b[k], s.surface.sharpness)
            subs += [xk, ca.mtimes(ca.mtimes(R, placements[fid][0]), ca.DM(normal)), ca.vertcat(phi, c), jac]
        cs = [S[k][1:4] for k in range(n_c)]
        align = 0
        for k in range(n_c):
            align += 1.0 - ca.dot(N[k], cs[k])
        align_r = [np.sqrt(0.5 * s.w_align) * (N[k] - cs[k]) for k in range(n_c)]
        phis = [S[k][0] for k in range(n_c)]
        f, contact_rows, residual = self._assemble(
            s, Y, cs, phis, align, align_r, q, w, slack, P_qref, P_origin, P_L2, P_rL
        )
        model = ca.vertcat(f, contact_rows, residual)
        J = ca.jacobian(model, x)
        for k, (_, _, fid, _, _) in enumerate(self.specs):
            A_y = ca.jacobian(model, Y[k]) + ca.mtimes(ca.jacobian(model, S[k]), JS[k])
            J += motion.point(fid, A_y, Y[k]) + motion.direction(fid, ca.jacobian(model, N[k]), N[k])
        symbols = [v for k in range(n_c) for v in (Y[k], N[k], S[k], JS[k])]
        model, J = ca.substitute([model, J], symbols, subs)
        return model[0], model[1 : 1 + 2 * n_c], model[1 + 2 * n_c :], J

    # ------------------------------------------------------------------ solving
    def contact_points(self, world_T_wrist: np.ndarray, q: np.ndarray) -> np.ndarray:
        """World positions ``(n_candidates, 3)`` [m] of the contact candidates."""
        frames = self.hand.frame_poses(world_T_wrist, q)
        return np.array([frames[fid][:3, :3] @ point + frames[fid][:3, 3] for _, _, fid, point, _ in self.specs])

    def _values(self, R0: np.ndarray, q_ref: np.ndarray, frames: list[np.ndarray]) -> tuple[dict, np.ndarray]:
        """Parameter values and witness lower bounds [m] at the current configuration."""
        s = self.settings
        values = {
            "R0": R0,
            "q_ref": q_ref,
            "origin": self.origin,
            "torque_length_sq": self.torque_length**2,
            "torque_weight": np.sqrt(s.w_energy) / self.torque_length,
        }
        for k, (_, _, fid, point, _) in enumerate(self.specs):
            Tf = frames[fid]
            A, b = select_planes(self.planes, Tf[:3, :3] @ point + Tf[:3, 3], self.n_planes)
            values[f"A{k}"], values[f"b{k}"] = A, b
        m = s.margins
        bound = margin_bound(m.object, m.table, m.self_collision)
        values["slots"], values["self"], lb = self.witness_rows.fill(frames, m.activation, bound)
        return values, lb

    def _phi(self, p: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Smooth signed distances ``(n_contacts,)`` [m] of the contacts at ``x`` (no slacks), with the
        packed parameters ``p``.
        """
        full = np.concatenate([x, np.zeros(self.n_contacts)])
        return self._phi_fn(full, p)[0].ravel() / MM

    def use_collision_kernels(self) -> None:
        """Screen this problem's collision queries with the compiled convex-distance kernels
        (:meth:`~p2popt.collision.CollisionWorld.use_kernels`): the same results (FCL's), less CPU per start;
        imports numba (a batch does this for its power problems, :data:`p2popt.batch.KERNEL_MIN_STARTS`).
        """
        self.world.use_kernels()
        self.check_world.use_kernels()

    def solve_start(self, start: int, seed: int = 0, guess: PowerGuess | None = None) -> Grasp:
        """Solve one start (all rounds) and evaluate it; never raises on solver failure.

        Rounds follow a trust-region rule (TrajOpt-style): a round whose result penetrates more than
        ``penetration_max`` and more than before (the witness linearisation was too optimistic) is
        rejected and the trust region halved; an accepted round doubles it again (up to its size).
        The start ends at the first valid grasp; the record is the last accepted round's.
        """
        s = self.settings
        t0 = time.perf_counter()
        guess = guess or self.initial_guess(start, seed)
        problem = self
        nc, nq = self.n_contacts, len(guess.q)
        lo, hi = s.surface.contact_band
        radius = np.concatenate(
            [
                np.full(3, s.trust.translation),
                np.full(3, s.trust.rotation),
                np.full(nq, s.trust.joint),
                np.full(nc, np.inf),
            ]
        )
        if self.hand.arm_q_indices:  # the root is the arm base: fixed, the wrist is the arm's FK
            radius[:6] = 0.0
        q_ref = guess.q.copy()

        class Hooks:
            def linearise(self, st: _State) -> RoundInput:
                frames = problem._state_frames(st)
                problem._place_world(frames)  # the round check of this state placed it already
                values, lb_slots = problem._values(st.R0, q_ref, frames)
                lbg = np.concatenate([np.full(nc, lo * MM), np.full(nc, -np.inf), lb_slots * MM])
                ubg = np.concatenate([np.full(nc, np.inf), np.full(nc, hi * MM), np.full(len(lb_slots), np.inf)])
                x0_q = np.concatenate([st.t, np.zeros(3), st.q])
                p = problem._params.pack(values)
                phi0 = problem._phi(p, x0_q)
                x0 = np.concatenate([x0_q, np.maximum(phi0 - hi, 0.0) * MM + 1e-3])
                return RoundInput(x0, p, problem.lbx, problem.ubx, lbg, ubg, radius)

            def advance(self, st: _State, x: np.ndarray) -> _State:
                xs = np.clip(x, problem.lbx, problem.ubx)
                R, t = st.R0 @ cayley_np(xs[3:6]), xs[0:3]
                q, frames = problem._snap(_pose(R, t), xs[6 : 6 + nq])  # frames: where the world is placed
                return _State(R, t, q, frames)

            def evaluate(self, st: _State) -> Evaluation:
                return problem.evaluate(_pose(st.R0, st.t), st.q, quick=True, frames=problem._state_frames(st))

            def stop(self, index: int, ev: Evaluation, call: SolverCall, at_trust: bool) -> bool:
                return ev.valid

        def accept(current: Evaluation | None, candidate: Evaluation, call: SolverCall) -> bool:
            pen_now, pen1 = _worst(current.metrics), _worst(candidate.metrics)
            return not (pen1 > s.penetration_max and pen1 > pen_now + 1e-4)

        def refute(current: Evaluation | None, st: _State, x: np.ndarray) -> bool:
            # the snap moves only finger joints: the palm's penetration at x is a lower bound of the
            # candidate's worst one, so a palm that fails accept's test alone rejects the round (the
            # same verdict without the snap and the check; the same poses as advance's placement)
            pen_now = _worst(current.metrics)
            xs = np.clip(x, problem.lbx, problem.ubx)
            T = _pose(st.R0 @ cayley_np(xs[3:6]), xs[0:3])
            pen_palm = problem._palm_penetration(T, xs[6 : 6 + nq])
            return pen_palm > s.penetration_max and pen_palm > pen_now + 1e-4

        q0, frames0 = self._snap(guess.world_T_wrist, guess.q)
        state0 = _State(guess.world_T_wrist[:3, :3].copy(), guess.world_T_wrist[:3, 3].copy(), q0, frames0)
        out = run_rounds(self.solver, Hooks(), state0, s.rounds, accept=accept, evaluate_start=True, refute=refute)
        st, ev = out.state, out.evaluation
        if not ev.valid:  # the record's figures are complete (a valid quick evaluation already is)
            ev = self.evaluate(_pose(st.R0, st.t), st.q)
        return Grasp(
            start=start,
            valid=ev.valid,
            reason=ev.reason,
            solver_success=out.success,
            status=out.status,
            wrist_position=tuple(float(v) for v in st.t),
            wrist_quaternion_wxyz=tuple(float(v) for v in quat_wxyz_from_matrix(st.R0)),
            q=tuple(float(v) for v in st.q),
            contacts=ev.contacts,
            metrics=ev.metrics,
            solve_time=time.perf_counter() - t0,
            iterations=out.iterations,
            rounds=out.rounds,
        )

    def _palm_penetration(self, world_T_wrist: np.ndarray, q: np.ndarray) -> float:
        """Deepest penetration [m, >= 0] of the palm's shapes into the object and the table at a wrist pose
        ``(4, 4)`` and joints ``q`` (the palm's part of :meth:`evaluate`'s figures: the same FCL queries at
        the same poses). Moves only the palm's shapes of the problem's world.
        """
        palm = self._palm_shapes
        if not palm:
            return 0.0
        self.world.place_shapes(self.hand.frame_poses_view(world_T_wrist, q), palm)
        self._world_at = None  # the world is no longer placed at one state's frames
        return max(0.0, -self.world.min_distance(palm, activation=0.0, table=True))

    def _state_frames(self, st: _State) -> list[np.ndarray]:
        """World poses ``(4, 4)`` of every model frame at a round's state (computed once per state: its
        linearisation and its check share them).
        """
        if st.frames is None:
            object.__setattr__(st, "frames", self.hand.frame_poses(_pose(st.R0, st.t), st.q))
        return st.frames

    def _place_world(self, frames: list[np.ndarray]) -> None:
        """Place the NLP world's shapes at ``frames`` unless it was fully placed at these same poses last
        (every other placement of the world resets :attr:`_world_at`).
        """
        if self._world_at is not frames:
            self.world.set_frame_poses(frames)
            self._world_at = frames

    def evaluate(
        self, world_T_wrist: np.ndarray, q: np.ndarray, quick: bool = False, frames: list[np.ndarray] | None = None
    ) -> Evaluation:
        """Check a power grasp with FCL and the real mesh (module docstring for the rule).

        With ``quick`` the force-closure figures (Q1, the singular value; a 6-D hull) are left out
        (NaN) when penetration or the touching fingers already make the grasp invalid: the verdict is
        the same, the figures and the reason are not complete (the rounds use it; a start's record is
        always a full evaluation). ``frames``: the world poses of every model frame at this configuration
        when the caller has them (:meth:`Hand.frame_poses`).

        A finger's contact is the FCL witness of its tip shapes against the object (point on the
        tip, inward normal, signed distance), counted when within ``tol.CONTACT_DISTANCE_MAX``; valid
        when the thumb and at least ``min_fingers - 1`` other fingers touch, the Q1 of all contacts
        (the palm's included) exceeds
        ``q1_min`` and no penetration exceeds ``penetration_max``.
        """
        s = self.settings
        if frames is None:
            frames = self.hand.frame_poses(world_T_wrist, q)
        self._place_world(frames)
        pen = self.world.penetration()
        depth, pair = deepest_self_penetration(self.check_world)
        pen["self"] = max(pen["self"], depth)
        # contact of a finger = FCL witness of its tip shapes vs the object: for a rounded tip on a
        # face this is the face normal, on an edge or a corner the tip's own normal (the physical one)
        rows = []
        for fname, ws in self._tip_witnesses(dict.fromkeys(f for f, _ in self.pads), np.inf).items():
            if ws:
                w = min(ws, key=lambda w: w.distance)
                if abs(w.distance) <= tol.CONTACT_DISTANCE_MAX:
                    pad = next(k for f, k in self.pads if f == fname)
                    rows.append((fname, pad, w.p_hand, -w.normal, w.distance))
        fingers = {r[0] for r in rows if r[0] != "palm"}
        nan = float("nan")
        lim = s.penetration_max
        few = "thumb" not in fingers or len(fingers) < s.min_fingers
        skip_closure = quick and (few or max(pen.values()) > lim)  # invalid whatever Q1 is
        if skip_closure:
            fc, e, wr = {"q1": nan, "sigma_min": nan}, nan, nan
        elif rows:
            pts = np.array([r[2] for r in rows])
            n_in = np.array([r[3] for r in rows])
            # quick: a direction whose wrench support is below q1_min refutes closure without the 6-D hull
            fc = force_closure(pts, n_in, s.mu, self.origin, refute_below=s.q1_min if quick else None)
            e = e_precise(pts, n_in, self.origin)
            wr = wrench_residual(pts, n_in, self.origin)
        else:
            fc, e, wr = {"q1": 0.0, "sigma_min": 0.0}, nan, nan
        contacts = tuple(
            Contact(f, int(k), tuple(float(v) for v in p), tuple(float(v) for v in n), float(d))
            for f, k, p, n, d in rows
        )
        sd = np.array([r[4] for r in rows])
        metrics = GraspMetrics(
            e_precise=e,
            wrench_residual=wr,
            max_contact_distance=float(np.max(np.abs(sd))) if rows else nan,
            penetration_object=pen["object"],
            penetration_table=pen["table"],
            penetration_self=pen["self"],
            antipodal_angle_thumb=nan,
            antipodal_angle_index=nan,
            normals_angle=nan,
            q1=fc["q1"],
            sigma_min=fc["sigma_min"],
        )
        reasons = []
        for key in ("object", "table"):
            if pen[key] > lim:
                reasons.append(f"{key} penetration ({pen[key] * 1e3:.2f} mm)")
        if pen["self"] > lim:
            where = ""
            if depth >= pen["self"] and pair is not None:
                a, b = (self.hand.shapes[i] for i in pair)
                where = f", {a.link} ({a.finger}) / {b.link} ({b.finger})"
            reasons.append(f"self penetration ({pen['self'] * 1e3:.2f} mm{where})")
        if few:
            reasons.append(f"too few fingers touch ({', '.join(sorted(fingers)) or 'none'})")
        if not fc["q1"] > s.q1_min and not skip_closure:  # a NaN Q1 of a full check is no closure
            reasons.append(f"not force closure (Q1 {fc['q1']:.1e} <= {s.q1_min:.0e})")
        return Evaluation(not reasons, tuple(reasons), contacts, metrics)

    def solve(
        self,
        starts: int = 8,
        seed: int = 0,
        progress: Callable[[int, Grasp], None] | None = None,
        solved: Mapping[int, Grasp] | None = None,
    ) -> SolveResult:
        """Solve ``starts`` starts; every start's record, valid grasps first by increasing energy.

        ``solved``: records of starts solved elsewhere, taken instead of solving them again
        (:func:`~p2popt.problems.starts.solve_starts`).
        """
        result = solve_starts(self, starts, seed, _rank, progress, solved)
        if not result.success:
            common = failure_summary(result.grasps, starts)
            result = replace(result, reason=f"no valid power grasp in {starts} starts ({common})")
        return result


def force_closure(
    points: np.ndarray,
    normals_inward: np.ndarray,
    mu: float,
    origin: np.ndarray,
    edges: int = 8,
    refute_below: float | None = None,
) -> dict[str, float]:
    """Force-closure figures of point contacts with Coulomb friction.

    Args:
        points: ``(k, 3)`` contact points [m].
        normals_inward: ``(k, 3)`` inward unit normals.
        mu: friction coefficient.
        origin: ``(3,)`` torque reference [m].
        edges: friction-cone edges per contact.
        refute_below: when given, first look for a unit direction ``u`` whose support
            ``max_i u^T w_i`` over the edge wrenches is below it (:func:`closure_refuted`); if one is
            found ``Q1`` is below it too and both figures are NaN (the 6-D hull is not built).

    Returns:
        ``q1``: Ferrari-Canny epsilon of the edge wrenches (torques divided by the largest contact
        radius), ``> 0`` iff force closure; ``sigma_min``: smallest singular value of the ``(6, k
        edges)`` edge wrench matrix (same scaling; ``> 0`` is necessary, not sufficient).
    """
    points = np.atleast_2d(points)
    scale = max(float(np.max(np.linalg.norm(points - origin, axis=1))), 1e-6)
    W = primitive_wrenches(points, normals_inward, mu, origin, edges, torque_scale=scale)
    if refute_below is not None and closure_refuted(W, refute_below):
        return {"q1": float("nan"), "sigma_min": float("nan")}
    sigma = float(np.linalg.svd(W, compute_uv=False)[-1]) if W.shape[1] >= 6 else 0.0
    return {"q1": hull_epsilon(W.T), "sigma_min": sigma}


#: A direction refutes ``Q1 >= bound`` when its support is below ``bound`` by more than this
#: (the hull's own round-off is far smaller).
REFUTE_MARGIN = 1e-9


def closure_refuted(W: np.ndarray, bound: float) -> bool:
    """Whether the edge wrenches ``W (6, n)`` certainly have ``Q1 < bound``.

    ``Q1`` is the radius of the largest origin-centred ball inside the hull of the columns, so every
    unit direction ``u`` has support ``h(u) = max_i u^T w_i >= Q1``: one direction with ``h(u) <
    bound`` refutes ``Q1 >= bound``. Tried: the 12 axis directions, both smallest left singular
    vectors (a rank-deficient ``W`` has ``h = 0`` along them) and, when the origin is outside the
    hull, the direction from the hull's nearest point to the origin (``h(u) = -distance``; the
    nearest point from non-negative least squares with the convexity row ``sum lambda = 1`` weighted
    by 1e3). Fewer than 7 columns span no 6-D interior: ``Q1 = 0``. ``False`` means undecided.
    """
    n = W.shape[1]
    if n < 7:
        return True
    lim = bound - REFUTE_MARGIN
    if W.max(axis=1).min() < lim or (-W.min(axis=1)).min() < lim:
        return True
    u = np.linalg.svd(W, full_matrices=False)[0][:, -1]
    h = u @ W
    if h.max() < lim or -h.min() < lim:
        return True
    rho = 1e3
    lam = nnls(np.vstack([W, np.full((1, n), rho)]), np.concatenate([np.zeros(6), [rho]]))[0]
    total = float(lam.sum())
    if total <= 0:
        return False
    p = W @ lam / total
    norm = float(np.sqrt(p @ p))
    if norm < 1e-9:
        return False
    return bool(np.max(-(p / norm) @ W) < lim)


def _rank(g: Grasp) -> tuple:
    """Valid grasps first, by increasing energy (a grasp without contacts has a NaN energy: last)."""
    e = g.metrics.e_precise
    return (not g.valid, e if np.isfinite(e) else np.inf, g.start)


@dataclass(frozen=True, eq=False)
class _State:
    """A round's state: nominal wrist rotation, wrist position and all finger joints (and, once computed,
    the world poses of every model frame there).
    """

    R0: np.ndarray
    t: np.ndarray
    q: np.ndarray
    frames: list[np.ndarray] | None = None


def _worst(m: GraspMetrics) -> float:
    return max(m.penetration_object, m.penetration_table, m.penetration_self)


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def solve_power(
    hand: Hand,
    obj: GraspObject,
    starts: int = 8,
    seed: int = 0,
    settings: PowerSettings | None = None,
    progress: Callable[[int, Grasp], None] | None = None,
) -> SolveResult:
    """Build the problem and solve ``starts`` starts (convenience wrapper)."""
    return PowerGraspProblem(hand, obj, settings).solve(starts, seed, progress)


__all__: Sequence[str] = [
    "POWER_PENETRATION_MAX",
    "POWER_SOLVER",
    "Q1_MIN",
    "SELF_SHAPES",
    "PowerGraspProblem",
    "PowerGuess",
    "PowerSettings",
    "closure_refuted",
    "force_closure",
    "power_self_pairs",
    "solve_power",
]
