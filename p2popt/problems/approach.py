r"""Approach trajectories: open posture -> pre-grasp -> grasp -> squeeze, as one NLP over knots.

Every tracked finger point (one per moving finger: the centroid of the pads that touch the object)
moves on a *line* through its grasp position ``a_j`` with unit retreat direction ``u_j`` (pointing
away from the object). Its along-line coordinate is ``s_j = u_j^T (p_j(q) - a_j)`` and its lateral
deviation ``||(I - u_j u_j^T)(p_j(q) - a_j)||``.

* **Precision grasps** (thumb and index): ``d = unit(c_index - c_thumb)`` from the thumb contacts'
  centroid to the index contacts' centroid; the thumb retreats along ``-d`` and the index along
  ``+d``, each by ``opening / 2`` (``opening`` = 15 mm total by default), and squeezes past the
  surface by ``squeeze / 2``.
* **Power grasps** (all fingers): each contact retreats along the outward surface normal (the
  signed-distance gradient) by ``opening / 2`` and squeezes inward along it.

The initial guess is the damped pseudo-inverse motion with the wrist fixed: for the thumb of a
precision grasp ``dq_thumb = -a J_thumb^+ d`` and for the index ``dq_index = a J_index^+ d``, in
general ``dq_j = J_j^+ (delta_s u_j + e_j)`` with ``J_j`` the ``(3, n_j)`` Jacobian of the tracked
point w.r.t. its finger's joints (``J^+ = J^T (J J^T + lambda^2 I)^-1``), integrated in steps of
``step`` along the line, with ``e_j`` the drift back to the line (closed-loop inverse kinematics).

The NLP over ``T = 1 + n_transfer + n_approach + n_squeeze`` knots has, per knot, the wrist pose
(position ``t_k`` and Cayley vector ``w_k``, ``R_k = R_grasp cay(w_k)``) and the moving joints
``q_k``; the other joints stay at the grasp's values::

    min  w_smooth sum_k ||z_{k+1} - z_k||^2 + w_acc sum_k ||z_{k+1} - 2 z_k + z_{k-1}||^2
         + w_lateral sum ||lateral_jk||^2 [mm^2] + w_open ||q_0 - q_open||^2 + w_wrist ||z_wrist - z_grasp||^2
    s.t. |s_j(q_k) - s_jk| <= along_tol                 (knots from the pre-grasp on)
         |e^T lateral_j(q_k)| <= 0.9 lateral_max cos(pi/8)   (same knots, ``lateral_hard``; e: the two
                                                  axes normal to u_j and their diagonals, an octagon)
         |q_{k+1} - q_k| <= v_max dt_k                   (velocity limits)
         n^T (p(q_k) - w) >= margin                      (FCL witnesses, object / table / self)
         q_lower <= q_k <= q_upper,  knot of the grasp = the grasp

with ``z = [t / wrist_length, 2 w, q]``. The wrist is pinned to the grasp pose (``wrist="fixed"``)
whenever the fixed-wrist line motion is kinematically possible; when it is not -- typically the
pinch holds the index abduction at its limit, so the index cannot follow ``+d`` -- ``wrist="auto"``
lets the wrist move as well, penalised (the ``wrist`` field of the result says which).

The collision rows are the witness linearisation of :mod:`p2popt.problems.precise` (refreshed between
rounds, per-round trust region); no pair is asked to be cleaner than at the validated grasp, and at
squeeze knots the tracked tips' links may overlap each other by ``0.9 penetration_max``. The
squeeze is aimed with FCL so that the tip shapes end ``squeeze / 2`` inside the object (default
0.8 mm total: 0.4 mm per finger, inside the 0.5 mm validity bound, so *every* knot passes the FCL
check) and re-aimed between rounds; a grasp whose tips are already too deep for any squeeze within
the bound is reported as such (``success=False``, "no room to squeeze") without solving. Knot 0 is
the open posture when that is collision-free at the grasp's wrist pose, otherwise the nearest
collision-free configuration (the ``w_open`` term).

The objective is a sum of squares, declared as the NLP's residuals: the default solver is the SQP
with its Gauss-Newton model (:data:`~p2popt.problems.approach_settings.APPROACH_SOLVER`), IPOPT the
reference (:data:`~p2popt.problems.approach_settings.APPROACH_IPOPT`).

Phases: knot 0 is ``open``; knots ``1..n_transfer`` are ``pregrasp`` (the last one *is* the
pre-grasp pose); the next ``n_approach`` are ``grasp`` (the last is the grasp); the rest ``squeeze``.
Collisions are checked at the knots, not between them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from p2popt import tol
from p2popt.collision import CollisionWorld, default_self_pairs
from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.objects import GraspObject
from p2popt.problems.approach_schedule import ApproachSchedule
from p2popt.problems.approach_settings import (
    HOPELESS,
    NLP_FRACTION,
    PHASES,
    ApproachResult,
    ApproachSettings,
)
from p2popt.problems.core import Evaluation
from p2popt.problems.lines import (
    PointKinematics,
    TrackedPoint,
    damped_pinv,
    normal_tracks,
    parallel_motion,
    pinch_tracks,
)
from p2popt.problems.params import ParamPack
from p2popt.problems.rotation import cayley, cayley_np
from p2popt.problems.rounds import RoundInput, run_rounds
from p2popt.problems.settings import SolverOptions
from p2popt.problems.solver import NLP, NLPSolver, SolverCall, make_solver
from p2popt.problems.witness import MM, WitnessRows, margin_bound
from p2popt.results import Grasp, Trajectory, quat_wxyz_from_matrix

#: Validity bound of a power grasp's (and its trajectory's) penetration [m].
POWER_PENETRATION_MAX = tol.POWER_PENETRATION_MAX


@dataclass(frozen=True, eq=False)
class _State:
    """A round's state: the knot values ``(T nz,)`` and the tracked points (squeeze ends re-aimed)."""

    X: np.ndarray
    tracked: tuple[TrackedPoint, ...]


#: Elastic SQP iterations in a row that end an approach round (its witness rows are refreshed and the
#: squeeze ends re-aimed before the next): the linearised rows were inconsistent at every one of them.
ELASTIC_LIMIT = 2


def _approach_solver(nlp: NLP, options: SolverOptions) -> NLPSolver:
    """The approach NLP's solver: IPOPT as the options say, or the SQP as the options say (the default's
    Gauss-Newton model made positive definite by a diagonal shift,
    :data:`~p2popt.problems.approach_settings.APPROACH_SOLVER`) with the
    pinned knots (grasp, open posture) left out of its QPs and each QP warm-started from the previous
    active set.
    """
    if options.solver != "sqp":
        return make_solver(nlp, options)
    from p2popt.problems.sqp import SqpSolver, sqp_settings

    settings = replace(sqp_settings(options, nlp.row_unit), eliminate_fixed=True, warm_qp=True,
                       elastic_limit=ELASTIC_LIMIT)
    return SqpSolver(nlp, settings)


def _normal_to(u: np.ndarray) -> np.ndarray:
    """A unit vector normal to the unit vector ``u`` ``(3,)``."""
    u = np.asarray(u, dtype=float)
    e = np.eye(3)[int(np.argmin(np.abs(u)))]
    v = e - u * (u @ e)
    return v / np.linalg.norm(v)


class ApproachProblem(ApproachSchedule):
    """The approach NLP for one hand, object and set of moving / tracked fingers, built once.

    Decision variables per knot ``k``: the wrist position ``t_k`` [m], a Cayley vector ``w_k``
    (``R_k = R_grasp cay(w_k)``) and the moving joints ``q_k`` [rad]. The wrist is pinned to the
    grasp pose by bounds unless the fixed-wrist line motion is kinematically impossible (a joint
    it needs sits at a limit, typically the index abduction of a pinch): then, with ``wrist="auto"``,
    the wrist moves too, penalised by ``w_wrist``.

    Args:
        hand: the hand.
        obj: the object (world frame).
        tracked_fingers: fingers with a tracked point (one each), in the order of the tracks.
        moving_fingers: fingers whose joints are decision variables (default: ``tracked_fingers``).
        settings: :class:`ApproachSettings`.
        table: whether the table ``z = 0`` is in the collision world (default ``obj.on_table``).
        self_pairs: checked hand shape pairs (default :func:`~p2popt.collision.default_self_pairs`).
    """

    name = "approach"

    def __init__(
        self,
        hand: Hand,
        obj: GraspObject,
        tracked_fingers: Sequence[str],
        moving_fingers: Sequence[str] | None = None,
        settings: ApproachSettings | None = None,
        table: bool | None = None,
        self_pairs: Sequence[tuple[int, int]] | None = None,
    ) -> None:
        self.hand = hand
        self.obj = obj
        self.settings = settings or ApproachSettings()
        self.table = obj.on_table if table is None else bool(table)
        self.tracked_fingers = tuple(tracked_fingers)
        moving = tuple(moving_fingers) if moving_fingers is not None else self.tracked_fingers
        for name in (*self.tracked_fingers, *moving):
            if name not in hand.fingers:
                raise BadInputError(f"hand {hand.name} has no finger '{name}'; fingers: {', '.join(hand.fingers)}")
        if not set(self.tracked_fingers) <= set(moving):
            raise BadInputError("every tracked finger must be a moving finger")
        self.moving_fingers = moving
        self.var_idx = np.sort(np.concatenate([hand.fingers[f].q_indices for f in moving])).astype(int)
        self.moving_shapes = tuple(range(len(hand.shapes)))  # the wrist may move: every shape is checked
        pairs = default_self_pairs(hand) if self_pairs is None else self_pairs
        moving_joint_shapes = set(hand.shapes_of(list(moving)))
        self.self_pairs = tuple((a, b) for a, b in pairs if a in moving_joint_shapes or b in moving_joint_shapes)
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        self.world = CollisionWorld(hand, pieces, table=self.table, self_pairs=self.self_pairs)
        self.kin = PointKinematics(hand)
        tip_frames = {hand.fingers[f].tip_frame_id: f for f in self.tracked_fingers}
        self._tip_shapes = {i for i, sh in enumerate(hand.shapes) if sh.frame_id in tip_frames}
        self._tip_others = {f"shape:{i}" for i in self._tip_shapes}
        vlim = hand.velocity_limit[self.var_idx]
        self.v_max = np.where(np.isfinite(vlim) & (vlim > 0), vlim, np.inf)
        self._build()

    @property
    def squeeze_limit(self) -> float:
        """Largest allowed tip-object penetration at squeeze knots [m]:
        ``max(penetration_max, squeeze / 2 + squeeze_slack)``.
        """
        s = self.settings
        return max(s.penetration_max, 0.5 * s.squeeze + s.squeeze_slack)

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        s = self.settings
        hand = self.hand
        nv, T, g_knot = len(self.var_idx), s.n_knots, s.grasp_knot
        nz = 6 + nv
        n_track = len(self.tracked_fingers)
        kin = CasadiKinematics(hand.model)
        P = ParamPack()
        P_R = P.add("R_grasp", 3, 3)
        P_t = P.add("t_grasp", 3)
        P_qbase = P.add("q_base", hand.nq_fingers)
        P_qopen = P.add("q_open", nv)
        P_local = P.add("local", 3, n_track)
        P_anchor = P.add("anchor", 3, n_track)
        P_dir = P.add("direction", 3, n_track)
        P_e1 = P.add("lateral_axis", 3, n_track)  # a unit vector normal to each direction
        P_s = P.add("s", n_track, T)
        self.witness_rows = WitnessRows(hand, self.world, self.moving_shapes, unit=MM)
        P_wit = [self.witness_rows.parameters(P.add, str(k)) for k in range(T)]
        self._params = P

        x = ca.SX.sym("x", nz * T)
        Z = ca.reshape(x, nz, T)
        frames = sorted(
            {hand.fingers[f].tip_frame_id for f in self.tracked_fingers} | {sh.frame_id for sh in hand.shapes}
        )
        tip_of = [hand.fingers[f].tip_frame_id for f in self.tracked_fingers]
        self._line_knots = [k for k in range(s.n_transfer, T) if k != g_knot]
        self._slot_knots = [k for k in range(T) if k != g_knot]

        # one knot's rows built once as functions of its variables and parameters, called at every knot
        # (CasADi expands the calls into the same SX graph; building them knot by knot in Python
        # cost 0.8 s)
        z_k, s_k = ca.SX.sym("z", nz), ca.SX.sym("s", n_track)
        R_g, q_b = ca.SX.sym("R", 3, 3), ca.SX.sym("q_base", hand.nq_fingers)
        loc, anc, dirs, e1s = (ca.SX.sym(n, 3, n_track) for n in ("local", "anchor", "direction", "axis"))
        plain_k = ca.SX.sym("plain", *P_wit[0][0].shape)
        self_k = ca.SX.sym("self", *P_wit[0][1].shape)
        t_k, R_k = z_k[0:3], ca.mtimes(R_g, cayley(z_k[3:6]))
        qf = ca.SX(q_b)
        for m, i in enumerate(self.var_idx):
            qf[int(i)] = z_k[6 + m]
        walk = kin.frame_placements(frames, ca.vertcat(ca.DM([0, 0, 0, 0, 0, 0, 1]), qf))
        placements = dict(zip(frames, walk, strict=True))

        def world_point(fid: int, v):
            Rf, pf = placements[fid]
            return ca.mtimes(R_k, ca.mtimes(Rf, v) + pf) + t_k

        def world_vector(fid: int, n):
            return ca.mtimes(R_k, ca.mtimes(placements[fid][0], n))

        k_along, k_lat, k_res = [], [], []
        for j in range(n_track):
            rel = world_point(tip_of[j], loc[:, j]) - anc[:, j]
            along = ca.dot(dirs[:, j], rel)
            lat_vec = (rel - along * dirs[:, j]) * MM  # [mm]
            k_res.append(lat_vec)
            k_along.append((along - s_k[j]) * MM)
            e1 = e1s[:, j]
            e2 = ca.cross(dirs[:, j], e1)
            for axis in (e1, e2, (e1 + e2) / np.sqrt(2.0), (e1 - e2) / np.sqrt(2.0)):
                k_lat.append(ca.dot(axis, lat_vec))  # [mm]: the faces of an octagon around the line
        # each with its Jacobian with respect to the knot's variables, made once on the knot's small graph
        # (one function per kind, so a knot's rows and Jacobian share their nodes)
        k_line = [ca.vertcat(*rows) for rows in (k_along, k_lat, k_res)]
        line_rows = ca.Function(
            "line_rows", [z_k, s_k, R_g, q_b, loc, anc, dirs, e1s],
            [*k_line, *(ca.jacobian(r, z_k) for r in k_line)],
        )
        # hand pairs: the witness plane turns with the second shape's link (both links move)
        k_slot = ca.vertcat(*self.witness_rows.rows(plain_k, self_k, world_point, world_vector))
        slot_rows = ca.Function("slot_rows", [z_k, R_g, q_b, plain_k, self_k], [k_slot, ca.jacobian(k_slot, z_k)])

        def at_knot(J, k: int):
            """A knot's Jacobian block ``(rows, nz)`` placed in the columns of knot ``k`` of ``x``."""
            return ca.horzcat(ca.SX(J.size1(), k * nz), J, ca.SX(J.size1(), (T - 1 - k) * nz))

        g_along, g_lat, g_slots, lat_res = [], [], [], []
        J_along, J_lat, J_slots, J_res = [], [], [], []
        for k in range(T):
            if k in self._line_knots:
                a_k, l_k, r_k, *J_k = line_rows(Z[:, k], P_s[:, k], P_R, P_qbase, P_local, P_anchor, P_dir, P_e1)
                g_along.append(a_k)
                g_lat.append(l_k)
                lat_res.append(r_k)
                for out, J in zip((J_along, J_lat, J_res), J_k, strict=True):
                    out.append(at_knot(J, k))
            if k in self._slot_knots:
                w_k, Jw_k = slot_rows(Z[:, k], P_R, P_qbase, *P_wit[k])
                g_slots.append(w_k)
                J_slots.append(at_knot(Jw_k, k))
        lat_cost = ca.sumsqr(ca.vertcat(*lat_res)) if lat_res else 0  # [mm^2]
        scale = ca.DM([1.0 / s.wrist_length] * 3 + [2.0] * 3 + [1.0] * nv)
        Zs = Z * ca.repmat(scale, 1, T)  # wrist in units of wrist_length and ~radians, like the joints
        dZ = Zs[:, 1:] - Zs[:, :-1]
        ddZ = dZ[:, 1:] - dZ[:, :-1]
        wrist_dev = ca.sumsqr(Zs[0:3, :] - ca.repmat(P_t / s.wrist_length, 1, T)) + ca.sumsqr(Zs[3:6, :])
        f = (
            s.w_smooth * ca.sumsqr(dZ)
            + s.w_acc * ca.sumsqr(ddZ)
            + s.w_lateral * lat_cost
            + s.w_open * ca.sumsqr(Z[6:, 0] - P_qopen)
            + s.w_wrist * wrist_dev
        )
        # the same objective as residuals, f = ||r||^2 (the SQP's Gauss-Newton model)
        res_head = ca.vertcat(np.sqrt(s.w_smooth) * ca.vec(dZ), np.sqrt(s.w_acc) * ca.vec(ddZ))  # affine in x
        res_lat = np.sqrt(s.w_lateral) * ca.vertcat(*lat_res) if lat_res else ca.SX(0, 1)
        res_tail = ca.vertcat(  # affine in x
            np.sqrt(s.w_open) * (Z[6:, 0] - P_qopen),
            np.sqrt(s.w_wrist) * ca.vec(Zs[0:3, :] - ca.repmat(P_t / s.wrist_length, 1, T)),
            np.sqrt(s.w_wrist) * ca.vec(Zs[3:6, :]),
        )
        residual = ca.vertcat(res_head, res_lat, res_tail)
        dQ = ca.reshape(Z[6:, 1:] - Z[6:, :-1], -1, 1)
        g_along, g_lat, g_slots = ca.vertcat(*g_along), ca.vertcat(*g_lat), ca.vertcat(*g_slots)
        self.n_along, self.n_lat, self.n_slot_rows = g_along.numel(), g_lat.numel(), g_slots.numel()
        g = ca.vertcat(g_along, g_lat, g_slots, dQ)
        # the Jacobians from the knots' blocks (the affine rows by automatic differentiation, cheap on
        # their small graphs) instead of differentiating the whole 12-knot graph
        derivatives = {
            "jac_g": ca.vertcat(*J_along, *J_lat, *J_slots, ca.jacobian(dQ, x)),
            "jac_residual": ca.vertcat(
                ca.jacobian(res_head, x),
                np.sqrt(s.w_lateral) * ca.vertcat(*J_res) if J_res else ca.SX(0, nz * T),
                ca.jacobian(res_tail, x),
            ),
        }
        # rows in millimetres (lateral rows mm^2): the conditioning the approach rounds were tuned with
        self.nlp = NLP("approach", x, P.vector(), f, g, row_unit=MM, residual=residual, derivatives=derivatives,
                       derivatives_form="approach knot blocks 1")
        self.solver = _approach_solver(self.nlp, s.solver)
        self._fallback: NLPSolver | None = None  # built on first need
        self.nz, self.nx = nz, nz * T

    # ------------------------------------------------------------------ solving
    def _slot_values(
        self, k: int, frames: list[np.ndarray], at_grasp: dict[tuple[int, str], float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Witness parameters and lower bounds [m] of knot ``k`` (the world must be at that knot).

        Margins from the settings; the tracked tips may enter the object by ``NLP_FRACTION *
        squeeze_limit`` at squeeze knots; and a pair already closer than that at the (validated) grasp,
        ``at_grasp[(shape, other)]`` [m], may stay as close: no knot must be cleaner than its grasp.
        """
        s = self.settings
        m = s.margins
        plain = margin_bound(m.object, m.table, m.self_collision)
        squeeze = k > s.grasp_knot

        def bound(w) -> float:
            b = plain(w)
            if squeeze and w.shape in self._tip_shapes and w.other.startswith("object"):
                b = -NLP_FRACTION * self.squeeze_limit
            elif squeeze and w.shape in self._tip_shapes and w.other in self._tip_others:
                b = -NLP_FRACTION * s.penetration_max  # the closing tips' links, within the check's bound
            return min(b, at_grasp.get((w.shape, w.other), np.inf) - 1e-6)

        return self.witness_rows.fill(frames, m.activation, bound, self_normals_local=True)

    def solve_start(self, grasp: Grasp, q_open: np.ndarray | None = None) -> ApproachResult:
        """The approach of one solved grasp: its tracked lines (along the pinch axis when thumb and index
        are tracked, else along the contact normals) and :meth:`solve`.
        """
        if self.tracked_fingers == ("thumb", "index"):
            tracked = pinch_tracks(self.hand, grasp, self.settings)
        else:
            tracked = tuple(tp for tp in normal_tracks(self.hand, grasp, self.settings))
        return self.solve(grasp.world_T_wrist, np.asarray(grasp.q), tracked, q_open)

    def solve(
        self,
        world_T_wrist: np.ndarray,
        q_grasp: np.ndarray,
        tracked: Sequence[TrackedPoint],
        q_open: np.ndarray | None = None,
    ) -> ApproachResult:
        """Solve the approach of one grasp; never raises on solver failure.

        With ``settings.wrist == "auto"`` the wrist stays at the grasp pose when the fixed-wrist
        pseudo-inverse guess stays on the lines (within ``lateral_max``) and that solve passes its
        checks; otherwise the NLP is solved again with the wrist free.

        Args:
            world_T_wrist: ``(4, 4)`` grasp wrist pose.
            q_grasp: ``(nq_fingers,)`` grasp joints [rad].
            tracked: one :class:`TrackedPoint` per ``tracked_fingers``, same order.
            q_open: ``(nq_fingers,)`` open posture (default ``hand.posture("open")``; only the
                moving joints are used).
        """
        s = self.settings
        t0 = time.perf_counter()
        hand = self.hand
        if [tp.finger for tp in tracked] != list(self.tracked_fingers):
            raise BadInputError(
                f"tracked points must be for {', '.join(self.tracked_fingers)} in this order, "
                f"got {', '.join(tp.finger for tp in tracked)}"
            )
        T_g = np.asarray(world_T_wrist, dtype=float)
        q_grasp = hand.clip(q_grasp)
        tracked = self.squeeze_targets(T_g, q_grasp, tracked)
        q_open_full = q_grasp.copy()
        q_open_full[self.var_idx] = hand.clip(hand.posture("open") if q_open is None else q_open)[self.var_idx]
        Q0 = self.initial_guess(T_g, q_grasp, tracked, q_open_full)
        t_knots = self.times(Q0)
        Z0 = np.zeros((s.n_knots, self.nz))
        Z0[:, 0:3] = T_g[:3, 3]
        Z0[:, 6:] = Q0[:, self.var_idx]
        initial = self.trajectory(T_g, Z0, q_grasp, t_knots)
        room = self._squeeze_room(T_g, q_grasp, tracked)
        if room:
            figures = dict(self.evaluate([T_g] * s.n_knots, Q0, t_knots, tracked).figures)
            return ApproachResult(
                success=False,
                status="not run",
                reason=room,
                trajectory=initial,
                initial=initial,
                tracked=tuple(tracked),
                wrist="fixed",
                solve_time=time.perf_counter() - t0,
                iterations=0,
                rounds=0,
                **figures,
            )
        if s.wrist == "auto":
            _, _, lateral = self.line_coordinates([T_g] * s.n_knots, Q0, tracked)
            fits = not s.lateral_hard or lateral[self._line_knots].max() <= s.lateral_max
            modes = ("fixed", "free") if fits else ("free",)
        else:
            modes = (s.wrist,)
        total_iters, total_rounds = 0, 0
        for name, solver in self._solvers():
            used_solver = name
            for mode in modes:
                Z, status, iters, rounds, ev, used = self._solve_mode(
                    solver, mode, T_g, q_grasp, q_open_full, tracked, Z0, t_knots
                )
                total_iters += iters
                total_rounds += rounds
                if ev.valid:
                    break
            if ev.valid:
                break
        ok, reasons, figures = ev.valid, ev.reasons, dict(ev.figures)
        return ApproachResult(
            success=ok,
            status=status,
            reason="; ".join(reasons),
            trajectory=self.trajectory(T_g, Z, q_grasp, t_knots),
            initial=initial,
            tracked=used,
            wrist=mode,
            solve_time=time.perf_counter() - t0,
            iterations=total_iters,
            rounds=total_rounds,
            solver=used_solver,
            **figures,
        )

    def _solvers(self):
        """``(name, solver)``: the solver, then the fallback (built on first need) when it is another one."""
        yield self.settings.solver.solver, self.solver
        fb = self.settings.fallback
        if fb is not None and fb.solver != self.settings.solver.solver:
            if self._fallback is None:
                self._fallback = _approach_solver(self.nlp, fb)
            yield fb.solver, self._fallback

    def _solve_mode(
        self,
        solver: NLPSolver,
        mode: str,
        T_g: np.ndarray,
        q_grasp: np.ndarray,
        q_open_full: np.ndarray,
        tracked: Sequence[TrackedPoint],
        Z0: np.ndarray,
        t_knots: np.ndarray,
    ) -> tuple[np.ndarray, str, int, int, Evaluation, tuple[TrackedPoint, ...]]:
        """Witness-refresh rounds with the wrist ``fixed`` or ``free``; returns ``(Z, status,
        iterations, rounds, evaluation, tracked points with the squeeze ends used)``.
        """
        s, hand = self.settings, self.hand
        T, nz, nv, g = s.n_knots, self.nz, len(self.var_idx), s.grasp_knot
        lower, upper = hand.lower[self.var_idx], hand.upper[self.var_idx]
        reach = np.concatenate([np.full(3, 0.1), np.full(3, 1.0)])  # wrist within 10 cm / ~90 deg
        if mode == "fixed":
            reach = np.zeros(6)
        z_g = np.concatenate([T_g[:3, 3], np.zeros(3), q_grasp[self.var_idx]])
        lb_knot = np.concatenate([z_g[:6] - reach, lower])
        ub_knot = np.concatenate([z_g[:6] + reach, upper])
        base_lbx, base_ubx = np.tile(lb_knot, (T, 1)), np.tile(ub_knot, (T, 1))
        base_lbx[g], base_ubx[g] = z_g, z_g
        self.world.set_configuration(T_g, q_open_full)
        if max(self.world.penetration().values()) <= 0.0:  # the open posture is free: knot 0 is it
            base_lbx[0, 6:] = base_ubx[0, 6:] = q_open_full[self.var_idx]
        base_lbx, base_ubx = base_lbx.ravel(), base_ubx.ravel()
        vel_bound = (self.v_max[:, None] * np.diff(t_knots)[None, :]).T.ravel()
        fixed = {
            "R_grasp": T_g[:3, :3],
            "t_grasp": T_g[:3, 3],
            "q_base": q_grasp,
            "q_open": q_open_full[self.var_idx],
            "local": np.array([tp.point_tip for tp in tracked]).T,
            "anchor": np.array([tp.anchor for tp in tracked]).T,
            "direction": np.array([tp.direction for tp in tracked]).T,
            "lateral_axis": np.array([_normal_to(tp.direction) for tp in tracked]).T,
            "s": self.schedule(tracked),
        }
        # the octagon inscribed in the circle of radius NLP_FRACTION * lateral_max
        r_lat = NLP_FRACTION * s.lateral_max * MM * np.cos(np.pi / 8)
        ub_lat = np.full(self.n_lat, r_lat if s.lateral_hard else np.inf)
        trust = np.concatenate(
            [np.full(3, s.trust.translation), np.full(3, s.trust.rotation), np.full(nv, s.trust.joint)]
        )
        trust = np.tile(trust, T)
        d_grasp = [getattr(self._tip_witness(T_g, q_grasp, tp.finger), "distance", None) for tp in tracked]
        self.world.set_configuration(T_g, q_grasp)
        at_grasp = {(w.shape, w.other): w.distance for w in self.world.witnesses(activation=0.0)}
        problem = self

        class Hooks:
            def linearise(self, st: _State) -> RoundInput:
                poses, Q = problem._unpack(st.X, T_g, q_grasp)
                values = {**fixed, "s": problem.schedule(st.tracked)}
                lb_slots = []
                for k in range(T):
                    frames = hand.frame_poses(poses[k], Q[k])
                    problem.world.set_frame_poses(frames)
                    values[f"slots{k}"], values[f"self{k}"], lb = problem._slot_values(k, frames, at_grasp)
                    if k in problem._slot_knots:
                        lb_slots.append(lb)
                tol_along = problem._along_tolerance(values["s"]) * MM
                lbg = np.concatenate([-tol_along, -ub_lat, np.concatenate(lb_slots) * MM, -vel_bound])
                ubg = np.concatenate([tol_along, ub_lat, np.full(problem.n_slot_rows, np.inf), vel_bound])
                return RoundInput(st.X, problem._params.pack(values), base_lbx, base_ubx, lbg, ubg, trust)

            def advance(self, st: _State, x: np.ndarray) -> _State:
                return _State(np.clip(x, base_lbx, base_ubx), st.tracked)  # IPOPT relaxes bounds by ~1e-8

            def evaluate(self, st: _State) -> Evaluation:
                poses, Q = problem._unpack(st.X, T_g, q_grasp)
                return problem.evaluate(poses, Q, t_knots, st.tracked)

            def stop(self, index: int, ev: Evaluation, call: SolverCall, at_trust: bool) -> bool:
                if ev.valid and call.success and not at_trust:
                    return True
                far = ev.figures["max_along_error"] > HOPELESS * s.along_tol + 1e-4 or (
                    s.lateral_hard and ev.figures["max_lateral"] > HOPELESS * s.lateral_max
                )
                return index + 1 >= s.hopeless_after and far  # still far from the lines: give up this mode

        def reaim(st: _State) -> _State:
            poses, Q = problem._unpack(st.X, T_g, q_grasp)
            return _State(st.X, problem._reaim(st.tracked, d_grasp, poses[-1], Q[-1]))

        state0 = _State(np.clip(Z0.ravel(), base_lbx, base_ubx), tuple(tracked))
        out = run_rounds(solver, Hooks(), state0, s.rounds, between=reaim)
        return out.state.X.reshape(T, nz), out.status, out.iterations, out.rounds, out.evaluation, out.state.tracked

    def _along_tolerance(self, sched: np.ndarray) -> np.ndarray:
        """Tolerance [m] of every along-line row (line knots in order, tracked points inside):
        ``along_tol``, but at most a quarter of the schedule's step to the neighbouring knots, so
        that staying inside the bands keeps the approach and the squeeze strictly monotone.
        """
        s = self.settings
        out = []
        for k in self._line_knots:
            for j in range(sched.shape[0]):
                steps = [abs(sched[j, k] - sched[j, m]) for m in (k - 1, k + 1) if s.n_transfer <= m < s.n_knots]
                out.append(min([s.along_tol] + [0.25 * d for d in steps]))
        return np.array(out)

    def _unpack(self, X: np.ndarray, T_g: np.ndarray, q_grasp: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Wrist poses ``(4, 4)`` and full joint vectors ``(T, nq_fingers)`` of a decision vector."""
        Z = np.asarray(X).reshape(self.settings.n_knots, self.nz)
        poses = []
        for z in Z:
            P = np.eye(4)
            P[:3, :3], P[:3, 3] = T_g[:3, :3] @ cayley_np(z[3:6]), z[0:3]
            poses.append(P)
        Q = np.repeat(np.asarray(q_grasp, dtype=float)[None, :], len(Z), axis=0)
        Q[:, self.var_idx] = Z[:, 6:]
        return poses, Q

    # ------------------------------------------------------------------ checks
    def line_coordinates(
        self, poses: Sequence[np.ndarray], Q: np.ndarray, tracked: Sequence[TrackedPoint]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tracked points ``(T, n, 3)`` [m], their along-line coordinates ``(T, n)`` and lateral
        deviations ``(T, n)`` [m] for wrist poses ``(T,)`` of ``(4, 4)`` and joints ``(T, nq_fingers)``.
        """
        fingers = [tp.finger for tp in tracked]
        local = [tp.point_tip for tp in tracked]
        pts = np.array([self.kin.positions(P, q, fingers, local) for P, q in zip(poses, Q, strict=True)])
        a = np.array([tp.anchor for tp in tracked])
        u = np.array([tp.direction for tp in tracked])
        rel = pts - a[None]
        along = np.einsum("knj,nj->kn", rel, u)
        lateral = np.linalg.norm(rel - along[..., None] * u[None], axis=2)
        return pts, along, lateral

    def evaluate(
        self, poses: Sequence[np.ndarray], Q: np.ndarray, t: np.ndarray, tracked: Sequence[TrackedPoint]
    ) -> Evaluation:
        """Check a trajectory (wrist poses ``(T,)`` of ``(4, 4)``, joints ``(T, nq_fingers)``, times
        ``(T,)``) with FCL and the kinematics.

        Returns:
            The evaluation; its ``figures`` are the :class:`ApproachResult` figure fields.
        """
        s, hand = self.settings, self.hand
        g = s.grasp_knot
        _, along, lateral = self.line_coordinates(poses, Q, tracked)
        sched = self.schedule(tracked)
        lk = self._line_knots
        max_lat = float(lateral[lk].max())
        max_along = float(np.abs(along[lk] - sched.T[lk]).max())
        pen = {"object": 0.0, "table": 0.0, "self": 0.0, "object_squeeze": 0.0}
        for k, (P, q) in enumerate(zip(poses, Q, strict=True)):
            if k == g:
                continue
            self.world.set_configuration(P, q)
            pk = self.world.penetration()
            key = "object_squeeze" if k > g else "object"
            pen[key] = max(pen[key], pk["object"])
            pen["table"] = max(pen["table"], pk["table"])
            pen["self"] = max(pen["self"], pk["self"])
        speed = np.abs(np.diff(Q, axis=0)) / np.diff(t)[:, None]
        vlim = hand.velocity_limit
        vlim = np.where(np.isfinite(vlim) & (vlim > 0), vlim, np.inf)
        speed_ratio = float(np.max(speed / vlim[None, :]))
        monotone = bool(np.all(np.diff(along[s.n_transfer :], axis=0) < 0))
        wrist_shift = float(max(np.linalg.norm(P[:3, 3] - poses[g][:3, 3]) for P in poses))
        reasons = []
        if s.lateral_hard and max_lat > s.lateral_max:
            reasons.append(f"off the line ({max_lat * 1e3:.2f} mm > {s.lateral_max * 1e3:.2f} mm)")
        if max_along > s.along_tol + 1e-5:
            reasons.append(f"along-line schedule missed by {max_along * 1e3:.2f} mm")
        lim, lim_sq = s.penetration_max, self.squeeze_limit
        for key, bound in (("object", lim), ("table", lim), ("self", lim), ("object_squeeze", lim_sq)):
            if pen[key] > bound:
                reasons.append(f"{key.replace('_', ' ')} penetration ({pen[key] * 1e3:.2f} mm)")
        if np.any(Q < hand.lower) or np.any(Q > hand.upper):
            reasons.append("joint limits violated")
        if speed_ratio > 1.0:
            reasons.append(f"velocity limits exceeded ({speed_ratio:.2f} x)")
        if not monotone:
            reasons.append("approach/squeeze not monotone")
        figures = {
            "max_lateral": max_lat,
            "max_along_error": max_along,
            "penetration": pen,
            "max_speed_ratio": speed_ratio,
            "monotone": monotone,
            "max_wrist_shift": wrist_shift,
        }
        return Evaluation(not reasons, tuple(reasons), figures=figures)

    def trajectory(self, T_g: np.ndarray, Z: np.ndarray, q_grasp: np.ndarray, t: np.ndarray) -> Trajectory:
        """A :class:`~p2popt.results.Trajectory` from knot values ``Z`` ``(T, 6 + n_moving)``
        (quaternions **wxyz**).
        """
        poses, Q = self._unpack(Z, T_g, q_grasp)
        return Trajectory(
            t=tuple(float(v) for v in t),
            q=tuple(tuple(float(v) for v in row) for row in Q),
            wrist_position=tuple(tuple(float(v) for v in P[:3, 3]) for P in poses),
            wrist_quaternion_wxyz=tuple(tuple(float(v) for v in quat_wxyz_from_matrix(P[:3, :3])) for P in poses),
            phase=self.settings.phases(),
        )


__all__: Sequence[str] = [
    "PHASES",
    "POWER_PENETRATION_MAX",
    "ApproachProblem",
    "ApproachResult",
    "ApproachSettings",
    "PointKinematics",
    "TrackedPoint",
    "damped_pinv",
    "normal_tracks",
    "parallel_motion",
    "pinch_tracks",
]
