r"""Precision-grasp synthesis: a thumb-index grasp minimising ``E_precise = ||G c||_2``.

Decision variables ``x = [t (3), w (3), q_thumb, q_index]``: the wrist position ``t`` [m], a Cayley
rotation vector ``w`` about the round's nominal wrist rotation ``R0`` (``R = R0 cay(w)``, see
:mod:`p2popt.problems.rotation`, re-centred every round), and the thumb and index joints [rad]. The
other fingers are fixed at a posture (``tucked`` by default).

Objective (``x_i`` pad contacts in the world, ``c_i`` inward object normals at ``x_i`` from the
smooth signed distance of :mod:`p2popt.surface`, ``n_i`` the pads' outward normals, ``L`` half the
object's largest extent, which makes the torque rows of ``G c`` comparable to the force rows)::

    w_E (||sum c_i||^2 + ||sum (x_i - o) x c_i||^2 / L^2) + w_align sum_i (1 - n_i^T c_i)
        + w_reg (||q - q_ref||^2 + ||w||^2)      (q_ref: the round's starting joints)

Both rows vanish together for a balanced grasp, so the minimisers with ``E_precise = 0`` are the
same as for ``||G c||^2``. The reported ``E_precise`` is the paper's unscaled ``||G c||_2``.

Constraints (rows in metres, the problem's declared row unit, :mod:`p2popt.problems.witness`):
    * contacts on the surface: ``|phi(x_i)| <= contact_band`` (smooth SDF, inside the 1 mm check);
    * no penetration: for every hand shape vs. every object piece, the table and checked
      self-collision pairs, the FCL witness linearisation ``n_k^T (p_k(x) - w_k) >= margin``
      with witness data refreshed between rounds (sequential convexification, TrajOpt-style);
    * joint limits as variable bounds, a per-round trust region (:mod:`p2popt.problems.rounds`).

The NLP is built once (CasADi SX); every start and every round only changes parameters.
The final grasp is re-checked with FCL and the real mesh (:func:`evaluate_grasp`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from p2popt import tol
from p2popt.collision import CollisionWorld, default_self_pairs
from p2popt.errors import BadInputError
from p2popt.grasp import antipodal_angles, e_precise, normals_angle, wrench_residual
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.objects import (
    GraspObject,
    object_record,  # re-exported: results record objects this way
)
from p2popt.problems.core import Evaluation
from p2popt.problems.params import ParamPack
from p2popt.problems.pinch_starts import PinchStarts, StartGuess, pad_clearance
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
from p2popt.problems.starts import failure_summary, solve_starts
from p2popt.problems.witness import WitnessRows, margin_bound
from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult, quat_wxyz_from_matrix
from p2popt.surface import SmoothPolytopeSDF, local_sdf_expr, select_planes

#: Solver settings of the precision grasp: the dense SQP with the Gauss-Newton model of the
#: objective (more valid grasps per CPU second than IPOPT, see ``docs/throughput.md``; IPOPT stays
#: selectable with ``solver="ipopt"``); short rounds that stop once the iterate is acceptable and
#: the objective has stalled (the answer is re-checked with FCL and the mesh anyway, and the next
#: round refreshes the witnesses), warm-started from the previous round's primal-dual point.
PRECISE_SOLVER = SolverOptions(
    solver="sqp",
    sqp_hessian="gauss-newton",
    sqp_max_iter=6,  # short SQP rounds: the witnesses are refreshed sooner (more valid grasps per CPU second)
    max_iter=20,
    tol=1e-6,
    acceptable_tol=1e-2,
    acceptable_iter=2,
    acceptable_obj_change_tol=1e-4,
    constr_viol_tol=1e-4,
    acceptable_constr_viol_tol=1e-4,
    warm_start=True,
    warm_mu_init=1e-4,
    stall_tol=1e-3,  # SQP: a crawl toward a degenerate pinch ends the round (the validity check decides)
    stall_iter=2,
)


@dataclass(frozen=True)
class PreciseSettings:
    """Settings of the precision-grasp problem (lengths in metres), checked field by field.

    Attributes:
        contacts_per_finger: ``n``, pad candidates used per finger (1 = classic two-point pinch).
        mu: friction coefficient of the antipodal validity test.
        rounds: maximum collision-refresh rounds per start.
        w_energy: weight of the (squared, torque-scaled) grasp energy.
        w_align: weight of the pad-normal alignment term.
        w_reg: weight of the regulariser.
        clearance: extra thumb-index aperture over the object's width in the initial guess [m].
        others_posture: posture name for the fixed fingers.
        e_target: a valid grasp is refined in further rounds until the solver converges or its
            E_precise is at most this.
        pad_sampling: ``primary`` uses the first ``n`` pad candidates of each finger in every
            start; ``random`` gives odd starts (n = 1) a random candidate of each pad; ``auto`` is
            ``random`` with a table and ``primary`` otherwise, except that a start (n = 1, pads not
            drawn at random) pinching a flat face longer than the fingertip is wide takes each finger's flush
            pad (:func:`~p2popt.problems.pinch_starts.flush_pad`, see ``docs/precise.md``).
        abandon_after: rounds after which a start still far from an antipodal pinch is given up.
        solver: NLP solver options (:data:`PRECISE_SOLVER`).
        trust: per-round trust region.
        margins: lower bounds of the linearised distances (a negative object margin allows that
            much penetration inside the NLP; the validity check allows 0.5 mm).
        surface: smooth signed-distance model at the contacts.
    """

    contacts_per_finger: int = 1
    mu: float = tol.FRICTION_MU
    rounds: int = 6
    w_energy: float = 1.0
    w_align: float = 1e-4
    w_reg: float = 1e-5
    clearance: float = 6e-3
    others_posture: str = "tucked"
    e_target: float = 1e-4
    pad_sampling: str = "auto"
    abandon_after: int = 3
    solver: SolverOptions = PRECISE_SOLVER
    trust: TrustRegion = TrustRegion(translation=5e-3, rotation=0.1, joint=0.3)
    margins: Margins = Margins(object=-0.1e-3, table=0.0, self_collision=0.0, activation=0.03)
    surface: SurfaceModel = SurfaceModel(contact_band=(-0.1e-3, 0.3e-3))

    def __post_init__(self) -> None:
        o = "PreciseSettings"
        check_int(o, "contacts_per_finger", self.contacts_per_finger, 1)
        check_number(o, "mu", self.mu, 0.0, 10.0, low_open=True)
        check_int(o, "rounds", self.rounds, 1)
        for name in ("w_energy", "w_align", "w_reg"):
            check_number(o, name, getattr(self, name), 0.0)
        check_number(o, "clearance", self.clearance, 0.0, 0.1, unit="m")
        if not isinstance(self.others_posture, str) or not self.others_posture:
            raise BadInputError(f"{o}.others_posture must be a posture name, got {self.others_posture!r}")
        check_number(o, "e_target", self.e_target, 0.0)
        check_choice(o, "pad_sampling", self.pad_sampling, ("primary", "random", "auto"))
        check_int(o, "abandon_after", self.abandon_after, 1)
        for name, kind in (("solver", SolverOptions), ("trust", TrustRegion), ("margins", Margins)):
            if not isinstance(getattr(self, name), kind):
                raise BadInputError(f"{o}.{name} must be a {kind.__name__}, got {getattr(self, name)!r}")
        if not isinstance(self.surface, SurfaceModel):
            raise BadInputError(f"{o}.surface must be a SurfaceModel, got {self.surface!r}")

    def check(self) -> None:
        """Re-run the field checks (they already ran at construction)."""
        self.__post_init__()


@dataclass(frozen=True)
class GraspTerm:
    """An extra objective term of the precision grasp, e.g. a learned ``E_phys = -f(P, q, o)``.

    ``weight * build(q_ti)`` is added to the NLP objective, ``q_ti`` the ``(nv, 1)`` SX thumb then index
    joints [rad]; ``build`` must return a scalar SX expression (smooth, so IPOPT gets exact derivatives).

    Attributes:
        name: the term's name.
        build: ``(q_ti SX) -> scalar SX``.
        weight: its weight in the objective.
    """

    name: str
    build: Callable[[ca.SX], ca.SX]
    weight: float = 1.0


@dataclass(frozen=True, eq=False)
class _State:
    """A round's state: nominal wrist rotation, wrist position and thumb/index joints (and, once
    computed, the world poses of every model frame there, which its check and the next round's
    linearisation share).
    """

    R0: np.ndarray
    t: np.ndarray
    qv: np.ndarray
    frames: list[np.ndarray | None] | None = field(default=None, compare=False)


@functools.lru_cache(maxsize=8)
def _shared_nlp(
    hand: Hand, settings: PreciseSettings, n_planes: int, n_pieces: int, table: bool,
    self_pairs: tuple[tuple[int, int], ...], var_idx: tuple[int, ...],
) -> list:
    """The NLP and solver built for problems of this hand, settings, contact plane count, collision layout
    (object pieces, table, self pairs) and variable joints (a list :meth:`PreciseGraspProblem._build` fills
    with its first build), one per process: their NLPs are the same expression, and the solver keeps no
    state between solves (a start's result depends only on its seed and index).
    """
    return []


class PreciseGraspProblem:
    """Thumb-index precision grasp NLP for one hand and one object, built once.

    Args:
        hand: the hand.
        obj: the object (world frame; ``obj.on_table`` adds the table unless ``table`` says otherwise).
        settings: :class:`PreciseSettings`.
        table: override whether the support plane ``z = 0`` is in the collision world.
        q_others: finger posture ``(nq_fingers,)`` whose non-thumb/index entries stay fixed.
        terms: extra objective terms (:class:`GraspTerm`).
    """

    name = "precise"

    def __init__(
        self,
        hand: Hand,
        obj: GraspObject,
        settings: PreciseSettings | None = None,
        table: bool | None = None,
        q_others: np.ndarray | None = None,
        terms: Sequence[GraspTerm] = (),
    ) -> None:
        self.hand = hand
        self.terms = tuple(terms)
        self.obj = obj
        self.settings = settings or PreciseSettings()
        self.table = obj.on_table if table is None else bool(table)
        n = self.settings.contacts_per_finger
        for f in (hand.thumb, hand.index):
            if len(f.pads) < n:
                raise BadInputError(
                    f"hand {hand.name}: {f.name} has {len(f.pads)} pad candidates, fewer than contacts_per_finger={n}"
                )
        self.q_base = hand.posture(self.settings.others_posture) if q_others is None else hand.clip(q_others)
        # a hand on an arm: the arm joints are decision variables too, its root (the arm base) stays put
        self.var_idx = np.concatenate(
            [np.asarray(hand.arm_q_indices, dtype=int), hand.thumb.q_indices, hand.index.q_indices]
        ).astype(int)
        self.planes = obj.planes()
        self.sdf = SmoothPolytopeSDF(self.planes, self.settings.surface.sharpness)
        self.origin = np.asarray(obj.mesh.centroid, dtype=float)
        self.torque_length = max(0.5 * float(obj.max_extent), 1e-3)
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        self.self_pairs = default_self_pairs(hand)
        self.world = CollisionWorld(hand, pieces, table=self.table, self_pairs=self.self_pairs)
        # the validity check measures every thumb/index link against every other finger
        # (the same FCL scene and placement: a round's check and the next round's witnesses share queries)
        self.check_world = self.world.sharing(default_self_pairs(hand, distal=None, other_fingers=None))
        s = self.settings
        self.starts = PinchStarts(
            hand, obj, self.q_base, self.var_idx, self.table, n, s.clearance, s.pad_sampling, self.world
        )
        self.apertures = self.starts.apertures
        # the frames a round reads: the hand shapes' (placement, witnesses) and the fingertips' (contacts)
        self._frame_ids = tuple(sorted({sh.frame_id for sh in hand.shapes} | {hand.thumb.tip_frame_id,
                                                                            hand.index.tip_frame_id}))
        self.max_aperture = self.starts.max_aperture
        # the validity check's mesh queries (smooth-shaded copy, per-face edge vectors and bounds) are made
        # once here, with the problem: a batch builds in the parent process, so its workers inherit them
        obj.closest(np.asarray(obj.mesh.vertices[:1], dtype=float))
        self._build()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        s = self.settings
        hand = self.hand
        nv = len(self.var_idx)
        self.n_planes = min(s.surface.max_planes, max(len(b) for _, b in self.planes))
        self.witness_rows = WitnessRows(hand, self.world, range(len(hand.shapes)))
        # the NLP reads of the object only its plane count and its collision world's layout (pieces,
        # table, self pairs): problems of the same hand and settings on objects alike in those share
        # one NLP and solver (the same functions, so the same iterates), built once per process
        shared = None if self.terms else _shared_nlp(
            hand, s, self.n_planes, self.world.n_pieces, self.world.table, tuple(self.world.self_pairs),
            tuple(int(i) for i in self.var_idx),
        )
        if not shared:
            built = self._build_nlp()
            if shared is not None:
                shared.append(built)
        else:
            built = shared[0]
        self._params, self._terms_f, self.nlp, self.solver, self.n_slots, self.n_contacts = built
        self.nx = self.nlp.n_x
        self.np = self._params.size
        self._pad_layouts: dict[tuple[tuple[int, ...], tuple[int, ...]], _PadLayout] = {}
        lower, upper = hand.lower[self.var_idx], hand.upper[self.var_idx]
        c = self.origin
        reach = 0.5
        self.lbx = np.concatenate([c - reach, -np.full(3, 2.0), lower])
        self.ubx = np.concatenate([c + reach, np.full(3, 2.0), upper])
        self.radius = np.concatenate(
            [np.full(3, s.trust.translation), np.full(3, s.trust.rotation), np.full(nv, s.trust.joint)]
        )
        if hand.arm_q_indices:  # the root is the arm base: fixed (trust radius 0), the wrist is the arm's FK
            self.radius[:6] = 0.0
            self.lbx[:3], self.ubx[:3] = -np.inf, np.inf

    def _build_nlp(self) -> tuple:
        """The NLP (CasADi SX, module docstring) and its solver: ``(parameter pack, terms function, NLP,
        solver, witness slots, contacts)``.
        """
        s = self.settings
        hand = self.hand
        n = s.contacts_per_finger
        nqf = hand.nq_fingers
        nv = len(self.var_idx)
        kin = CasadiKinematics(hand.model)

        x = ca.SX.sym("x", 6 + nv)
        t, w, qv = x[0:3], x[3:6], x[6:]
        P = ParamPack()
        P_R0 = P.add("R0", 3, 3)
        P_qbase = P.add("q_base", nqf)
        P_qref = P.add("q_ref", nv)
        P_origin = P.add("origin", 3)
        # the torque scale as parameters (its values below), so the functions of every object with
        # the same plane count are the same expression (one compiled copy serves them all)
        P_L2 = P.add("torque_length_sq", 1)
        P_rL = P.add("torque_weight", 1)
        P_pads = P.add("pads", 3, 2 * n)
        P_padn = P.add("pad_normals", 3, 2 * n)
        K = self.n_planes
        P_A = [P.add(f"A{k}", K, 3) for k in range(2 * n)]
        P_b = [P.add(f"b{k}", K) for k in range(2 * n)]
        P_wit = self.witness_rows.parameters(P.add)

        qf = ca.SX(P_qbase)
        for k, i in enumerate(self.var_idx):
            qf[int(i)] = qv[k]
        q_model = ca.vertcat(ca.DM([0, 0, 0, 0, 0, 0, 1]), qf)
        R = ca.mtimes(P_R0, cayley(w))

        frames = sorted({hand.thumb.tip_frame_id, hand.index.tip_frame_id} | {sh.frame_id for sh in hand.shapes})
        placements = dict(zip(frames, kin.frame_placements(frames, q_model), strict=True))

        world = {}
        for fid, (Rf, pf) in placements.items():  # world placement of every frame used, once
            world[fid] = (ca.mtimes(R, Rf), ca.mtimes(R, pf) + t)

        def world_point(fid: int, v: ca.SX) -> ca.SX:
            Rw, pw = world[fid]
            return ca.mtimes(Rw, v) + pw

        def world_dir(fid: int, v: ca.SX) -> ca.SX:
            return ca.mtimes(world[fid][0], v)

        contact_x, contact_c, contact_phi, align = [], [], [], 0
        for k in range(2 * n):
            fid = hand.thumb.tip_frame_id if k < n else hand.index.tip_frame_id
            xk = world_point(fid, P_pads[:, k])
            phi, c = local_sdf_expr(xk, P_A[k], P_b[k], s.surface.sharpness)
            contact_x.append(xk)
            contact_c.append(c)
            contact_phi.append(phi)
            align += 1.0 - ca.dot(world_dir(fid, P_padn[:, k]), c)
        force = sum(contact_c[1:], contact_c[0])
        torque = sum((ca.cross(xk - P_origin, ck) for xk, ck in zip(contact_x, contact_c, strict=True)), ca.SX.zeros(3))
        # torques in units of the object's half size, so both rows of G c weigh alike
        f = (
            s.w_energy * (ca.sumsqr(force) + ca.sumsqr(torque) / P_L2)
            + s.w_align * align
            + s.w_reg * (ca.sumsqr(qv - P_qref) + ca.sumsqr(w))
        )
        for term in self.terms:
            e = term.build(qv)
            if not isinstance(e, ca.SX) or e.numel() != 1:
                raise BadInputError(f"grasp term '{term.name}' must return a scalar casadi SX expression")
            f = f + term.weight * e
        terms_f = ca.Function("precise_terms", [qv], [ca.vertcat(*[t.build(qv) for t in self.terms])
                                                            if self.terms else ca.SX(0, 1)])
        # the same objective as residuals, f = ||r||^2 (1 - n^T c = ||n - c||^2 / 2 for unit n, c):
        # the SQP backend's Gauss-Newton model; extra grasp terms leave it the exact Hessian
        residual = None if self.terms else ca.vertcat(
            np.sqrt(s.w_energy) * force,
            P_rL * torque,
            *[
                np.sqrt(0.5 * s.w_align) * (world_dir(hand.thumb.tip_frame_id if k < n else hand.index.tip_frame_id,
                                                      P_padn[:, k]) - contact_c[k])
                for k in range(2 * n)
            ],
            np.sqrt(s.w_reg) * (qv - P_qref),
            np.sqrt(s.w_reg) * w,
        )
        g_slots = self.witness_rows.rows(*P_wit, world_point)
        g = ca.vertcat(*contact_phi, *g_slots)
        from p2popt.problems.sqp import DOMINATOR_FREE_FLAGS  # its copies compile 4x faster without them

        nlp = NLP("precise", x, P.vector(), f, g, residual=residual, compile_flags=DOMINATOR_FREE_FLAGS)
        return P, terms_f, nlp, make_solver(nlp, s.solver), len(g_slots), 2 * n

    # ------------------------------------------------------------------ starts
    def initial_guess(self, start: int, seed: int) -> StartGuess:
        """Deterministic initial guess of start ``start`` for ``seed`` (:mod:`p2popt.problems.pinch_starts`)."""
        return self.starts.guess(start, seed)

    def _approach(self, li: int) -> np.ndarray:
        return self.starts.approach(li)

    # ------------------------------------------------------------------ solving
    def _params_at(self, state: _State, guess: StartGuess, frames: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Parameter vector and witness lower bounds [m] at a state (the world must be at ``frames``)."""
        s = self.settings
        layout = self._pad_layout(guess)
        pads, padn = layout.pads, layout.normals
        values = {
            "R0": state.R0,
            "q_base": self.q_base,
            "q_ref": state.qv,  # q_ref = the round's start: a proximal term
            "origin": self.origin,
            "torque_length_sq": self.torque_length**2,
            "torque_weight": np.sqrt(s.w_energy) / self.torque_length,
            "pads": pads,
            "pad_normals": padn,
        }
        for k, fid in enumerate(layout.frame_ids):
            xk = frames[fid][:3, :3] @ pads[:, k] + frames[fid][:3, 3]
            values[f"A{k}"], values[f"b{k}"] = select_planes(self.planes, xk, self.n_planes)
        m = s.margins
        bound = margin_bound(m.object, m.table, m.self_collision)
        values["slots"], values["self"], lb = self.witness_rows.fill(frames, m.activation, bound)
        return self._params.pack(values), lb

    def _pad_layout(self, guess: StartGuess) -> _PadLayout:
        """The pad arrays of a start's pad choice (:class:`_PadLayout`), made once per choice."""
        key = (guess.pads_thumb, guess.pads_index)
        layout = self._pad_layouts.get(key)
        if layout is None:
            hand = self.hand
            thumb, index = hand.thumb.pads[list(key[0])], hand.index.pads[list(key[1])]
            layout = _PadLayout(
                pads=np.vstack([thumb, index]).T,
                normals=np.vstack(
                    [hand.thumb.pad_normals[list(key[0])], hand.index.pad_normals[list(key[1])]]
                ).T,
                frame_ids=(hand.thumb.tip_frame_id,) * len(key[0]) + (hand.index.tip_frame_id,) * len(key[1]),
                thumb=thumb,
                index=index,
            )
            for a in (layout.pads, layout.normals, thumb, index):
                a.setflags(write=False)
            self._pad_layouts[key] = layout
        return layout

    def _frames(self, state: _State) -> list[np.ndarray | None]:
        """World poses ``(4, 4)`` at a state of the model frames the rounds read (the hand shapes' and the
        fingertips'; ``None`` for the others), computed once per state.
        """
        if state.frames is None:
            view = self.hand.frame_poses_view(*self._configuration(state))
            frames: list[np.ndarray | None] = [None] * len(view)
            for i in self._frame_ids:
                frames[i] = view[i]
            object.__setattr__(state, "frames", frames)
        return state.frames

    def _configuration(self, state: _State) -> tuple[np.ndarray, np.ndarray]:
        """Wrist pose ``(4, 4)`` and full finger vector of a state."""
        q_full = self.q_base.copy()
        q_full[self.var_idx] = state.qv
        T = _EYE4.copy()
        T[:3, :3], T[:3, 3] = state.R0, state.t
        return T, q_full

    def evaluate(self, world_T_wrist: np.ndarray, q: np.ndarray, guess: StartGuess) -> Evaluation:
        """Check a grasp with FCL and the real mesh (:func:`evaluate_grasp`)."""
        return evaluate_grasp(self, world_T_wrist, q, guess)

    def solve_start(self, start: int, seed: int = 0, guess: StartGuess | None = None) -> Grasp:
        """Solve one start (all rounds) and evaluate it; never raises on solver failure.

        Each round takes FCL witnesses at the current iterate, solves the NLP inside the trust
        region and re-checks the result. The start ends at a valid round that converged (or reached
        ``e_target``) and was not cut short by the trust region, when it is hopeless after
        ``abandon_after`` rounds, or after ``rounds``; it returns the best checked round (valid
        first, then lowest ``E_precise``).
        """
        s = self.settings
        t0 = time.perf_counter()
        guess = guess or self.initial_guess(start, seed)
        state0 = _State(guess.world_T_wrist[:3, :3].copy(), guess.world_T_wrist[:3, 3].copy(), guess.q[self.var_idx])
        out = run_rounds(
            self.solver, _Hooks(self, guess), state0, s.rounds, rank=lambda ev: (not ev.valid, ev.metrics.e_precise)
        )
        T, q_full = self._configuration(out.state)
        ev = out.evaluation
        if ev.figures.get("penetration") == "skipped":
            ev = _evaluate(self, T, q_full, guess, self._frames(out.state))
        else:  # the round's check, its record made
            ev = _completed(self, ev)
        if _penetration_only(ev) and not self.hand.arm_q_indices:
            backed = _backed_out(self, T, q_full, guess, ev)
            if backed is not None:
                q_full, ev = backed
        return Grasp(
            start=start,
            valid=ev.valid,
            reason=ev.reason,
            solver_success=out.success,
            status=out.status,
            wrist_position=tuple(float(v) for v in T[:3, 3]),
            wrist_quaternion_wxyz=tuple(float(v) for v in quat_wxyz_from_matrix(T[:3, :3])),
            q=tuple(float(v) for v in q_full),
            contacts=ev.contacts,
            metrics=ev.metrics,
            solve_time=time.perf_counter() - t0,
            iterations=out.iterations,
            rounds=out.rounds,
        )

    def solve(
        self,
        starts: int = 16,
        seed: int = 0,
        progress: Callable[[int, Grasp], None] | None = None,
        solved: Mapping[int, Grasp] | None = None,
    ) -> SolveResult:
        """Solve ``starts`` starts and return every start's record, best valid grasps first.

        ``solved``: records of starts solved elsewhere, taken instead of solving them again
        (:func:`~p2popt.problems.starts.solve_starts`).
        """
        result = solve_starts(self, starts, seed, _rank, progress, solved)
        if not result.success:
            result = replace(result, reason=self.diagnose(result))
        return result

    def diagnose(self, result: SolveResult) -> str:
        """Why no start produced a valid grasp, naming the geometric blocker when there is one."""
        width = float(self.obj.min_width)
        if width + 1e-3 > self.max_aperture:
            return (
                f"object is {width * 1e3:.1f} mm wide at its narrowest but the {self.hand.name} "
                f"thumb-index aperture is at most {self.max_aperture * 1e3:.1f} mm"
            )
        n = len(result.grasps)
        msg = f"no valid grasp in {n} starts ({failure_summary(result.grasps, n)})"
        if self.table:
            height = float(self.obj.mesh.bounds[1, 2])
            reach = {f: pad_clearance(self.hand, f) for f in ("thumb", "index")}
            finger, below = max(reach.items(), key=lambda kv: kv[1])
            if below > height:
                msg += (
                    f"; the object is {height * 1e3:.1f} mm tall on the table, but with its pad normal "
                    f"horizontal the {self.hand.name} {finger} fingertip reaches at least {below * 1e3:.1f} mm "
                    "below its pad: the rounded fingertip cannot touch the side faces without entering the table"
                )
        return msg


@dataclass(frozen=True, eq=False)
class _PadLayout:
    """The arrays of one pad choice (the thumb's and the index's pads of a start), read-only.

    Attributes:
        pads: ``(3, n)`` pad points in their tip frames [m], the thumb's first (the NLP's ``pads`` block).
        normals: ``(3, n)`` their outward pad normals in the tip frames (the ``pad_normals`` block).
        frame_ids: each pad's tip frame (model frame index).
        thumb: ``(n_thumb, 3)`` the thumb's pad points in its tip frame [m].
        index: ``(n_index, 3)`` the index's pad points in its tip frame [m].
    """

    pads: np.ndarray
    normals: np.ndarray
    frame_ids: tuple[int, ...]
    thumb: np.ndarray
    index: np.ndarray


class _Hooks:
    """The round loop's hooks (:func:`~p2popt.problems.rounds.run_rounds`) of one start of ``problem``
    from ``guess``.
    """

    __slots__ = ("guess", "problem")

    def __init__(self, problem: PreciseGraspProblem, guess: StartGuess) -> None:
        self.problem, self.guess = problem, guess

    def linearise(self, st: _State) -> RoundInput:
        problem = self.problem
        lo, hi = problem.settings.surface.contact_band
        frames = problem._frames(st)
        problem.world.set_frame_poses(frames, key=frames)  # placed already when the check ran here
        p, lb_slots = problem._params_at(st, self.guess, frames)
        lbg = np.concatenate([np.full(problem.n_contacts, lo), lb_slots])
        ubg = np.concatenate([np.full(problem.n_contacts, hi), np.full(problem.n_slots, np.inf)])
        x0 = np.concatenate([st.t, np.zeros(3), st.qv])
        return RoundInput(x0, p, problem.lbx, problem.ubx, lbg, ubg, problem.radius)

    def advance(self, st: _State, x: np.ndarray) -> _State:
        return _State(st.R0 @ cayley_np(x[3:6]), x[0:3], x[6:])

    def evaluate(self, st: _State) -> Evaluation:
        # FCL only where the contact checks pass: a round's verdict, its rank and the stop
        # rules are the same; the kept state's full record is made by solve_start
        problem = self.problem
        return _evaluate(problem, *problem._configuration(st), self.guess, problem._frames(st), lazy=True)

    def stop(self, index: int, ev: Evaluation, call: SolverCall, at_trust: bool) -> bool:
        s = self.problem.settings
        if ev.valid and (call.success or ev.metrics.e_precise <= s.e_target) and not at_trust:
            return True  # valid, converged or good enough, not cut short by the trust region
        # far from any antipodal pinch after several rounds: spend the time on other starts
        return index + 1 >= s.abandon_after and _hopeless(ev.metrics, s.mu)


def _hopeless(m: GraspMetrics, mu: float) -> bool:
    """A start whose contacts are > 5 mm off the surface or > 2 friction-cone angles from antipodal."""
    cone = float(np.arctan(mu))
    return m.max_contact_distance > 5e-3 or max(m.antipodal_angle_thumb, m.antipodal_angle_index) > 2 * cone


#: Depth [m] a fingertip that penetrates the object is backed out to by :func:`_backed_out` (the check
#: allows ``tol.PENETRATION_MAX``, 0.5 mm).
BACK_OUT_DEPTH = 0.4e-3
#: Back-out steps at most (each linearises every penetrating finger again).
BACK_OUT_STEPS = 2


def _penetration_only(ev: Evaluation) -> bool:
    """An invalid check whose every reason is the object's penetration (contacts on the surface, antipodal)."""
    return not ev.valid and all(r.startswith("object penetration") for r in ev.reasons)


def _backed_out(
    problem: PreciseGraspProblem, world_T_wrist: np.ndarray, q: np.ndarray, guess: StartGuess, ev: Evaluation
) -> tuple[np.ndarray, Evaluation] | None:
    """A start's kept state that fails the check by the object's penetration alone, with each penetrating
    finger backed out, when that makes it valid: ``(q (nq_fingers,), evaluation)``, else ``None``.

    The rounds' witness rows hold one point of each link: on a flat face a tip link that the pinch's
    kinematics tilt (XHand on the 12 mm toast: 7-16 degrees) dips another corner in, and the rounds swap
    corners (0.5-1.9 mm from round to round) with the pads within the contact band. Here each finger ``f``
    (thumb, index) whose shapes enter the object by ``d_f > BACK_OUT_DEPTH`` (FCL) moves its joints by the
    least-norm ``dq_f = J_f^+ (d_f - BACK_OUT_DEPTH) n_f``, ``J_f`` ``(3, k)`` [m/rad] the Jacobian of its
    (first) pad point and ``n_f`` its contact's outward normal (the mean one of its contacts), up to
    :data:`BACK_OUT_STEPS` times; the wrist and the other joints stay. The result is the same full check's
    (:func:`_evaluate`): a contact moved beyond ``tol.CONTACT_DISTANCE_MAX`` or a tip that stays inside
    leaves the start invalid.
    """
    hand = problem.hand
    pads = {"thumb": guess.pads_thumb[0], "index": guess.pads_index[0]}
    n_out = {f: -np.mean([c.normal for c in ev.contacts if c.finger == f], axis=0) for f in pads}
    q = q.copy()
    for _ in range(BACK_OUT_STEPS):
        frames = hand.frame_poses(world_T_wrist, q)
        problem.check_world.set_frame_poses(frames, key=frames)
        moved = False
        for f, pad in pads.items():
            depth = -problem.check_world.min_distance(hand.shapes_of([f]), activation=0.0, table=False)
            if depth <= BACK_OUT_DEPTH:
                continue
            finger = hand.fingers[f]
            J = _pad_jacobian(hand, world_T_wrist, q, finger, pad)
            q[finger.q_indices] += np.linalg.pinv(J) @ (n_out[f] * (depth - BACK_OUT_DEPTH))
            moved = True
        if not moved:
            break
        q = hand.clip(q)
    out = _evaluate(problem, world_T_wrist, q, guess)
    return (q, out) if out.valid else None


def _pad_jacobian(hand: Hand, world_T_wrist: np.ndarray, q: np.ndarray, finger, pad: int) -> np.ndarray:
    """Jacobian ``(3, k)`` [m/rad] of the world position of ``finger``'s pad ``pad`` with respect to its ``k``
    joints: ``J_v - [p - o]_x J_w`` of the tip frame's Jacobian in world-aligned axes (Pinocchio), ``p`` the
    pad point and ``o`` the frame's origin.
    """
    import pinocchio as pin

    data = hand.model.createData()
    fid = int(finger.tip_frame_id)
    J = pin.computeFrameJacobian(hand.model, data, hand.q_model(world_T_wrist, q), fid,
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, 6:]
    r = data.oMf[fid].rotation @ finger.pads[pad]  # p - o
    cols = J[:, np.asarray(finger.q_indices)]
    return cols[:3] - np.cross(r, cols[3:].T).T


def _rank(g: Grasp) -> tuple:
    m = g.metrics
    return (not g.valid, m.e_precise if np.isfinite(m.e_precise) else np.inf, g.start)


def evaluate_grasp(
    problem: PreciseGraspProblem,
    world_T_wrist: np.ndarray,
    q: np.ndarray,
    guess: StartGuess,
) -> Evaluation:
    """Check a thumb-index grasp against FCL and the real mesh (the precision-grasp validity rule).

    Valid when FCL penetration (object, table, checked link pairs) <= ``tol.PENETRATION_MAX``,
    every used contact is within ``tol.CONTACT_DISTANCE_MAX`` of the mesh surface, and the pinch
    line is within ``atan(mu)`` of both (mean) inward normals.
    """
    return _evaluate(problem, world_T_wrist, q, guess)


def _evaluate(
    problem: PreciseGraspProblem,
    world_T_wrist: np.ndarray,
    q: np.ndarray,
    guess: StartGuess,
    frames: list[np.ndarray] | None = None,
    lazy: bool = False,
) -> Evaluation:
    """:func:`evaluate_grasp` with the frame poses of ``(world_T_wrist, q)`` when known.

    ``lazy`` (a round's check) leaves out what the verdict, the rank (``E_precise``) and the stop rules do
    not read: the FCL penetration queries when the contact-distance or antipodal check already fails (the
    verdict is then invalid either way; such a record has NaN penetrations, no penetration reasons and
    ``figures["penetration"] == "skipped"``), and, of every round, the wrench residual, the normals' angle
    and the contact records (NaN and empty; :func:`_completed` makes them for the round kept, from the same
    arrays, so its record is the full check's).
    """
    hand, obj, mu = problem.hand, problem.obj, problem.settings.mu
    if frames is None:
        frames = hand.frame_poses(world_T_wrist, q)  # one forward kinematics for all checks
    layout = problem._pad_layout(guess)
    Tt, Ti = frames[hand.thumb.tip_frame_id], frames[hand.index.tip_frame_id]
    pts_t = layout.thumb @ Tt[:3, :3].T + Tt[:3, 3]  # the pads in the world
    pts_i = layout.index @ Ti[:3, :3].T + Ti[:3, 3]
    pts = np.vstack([pts_t, pts_i])
    _, sd, n_out = obj.closest(pts)
    n_in = -np.asarray(n_out)
    k = len(pts_t)
    e = e_precise(pts, n_in, problem.origin)
    if len(pts) == 2:  # one contact per finger: the means are the rows themselves, bit for bit (x / 1 = x)
        nt, ni, mt, mi = n_in[0], n_in[1], pts[0], pts[1]
    else:
        nt, ni, mt, mi = n_in[:k].mean(axis=0), n_in[k:].mean(axis=0), pts_t.mean(axis=0), pts_i.mean(axis=0)
    a_t, a_i = antipodal_angles(mt, nt, mi, ni)
    pending = _Pending(pts, n_in, sd, nt, ni, k, guess.pads_thumb + guess.pads_index)
    cone = float(np.arctan(mu))
    max_distance = float(np.max(np.abs(sd)))
    off_surface = max_distance > tol.CONTACT_DISTANCE_MAX
    skip = lazy and (off_surface or max(a_t, a_i) > cone)
    if skip:
        pen = {"object": np.nan, "table": np.nan, "self": np.nan}
    else:
        problem.check_world.set_frame_poses(frames, key=frames)
        pen = problem.check_world.penetration()
    metrics = GraspMetrics(
        e_precise=e,
        wrench_residual=np.nan,
        max_contact_distance=max_distance,
        penetration_object=pen["object"],
        penetration_table=pen["table"],
        penetration_self=pen["self"],
        antipodal_angle_thumb=a_t,
        antipodal_angle_index=a_i,
        normals_angle=np.nan,
    )
    reasons = []
    lim = tol.PENETRATION_MAX
    if pen["object"] > lim:
        reasons.append(f"object penetration ({pen['object'] * 1e3:.2f} mm)")
    if pen["table"] > lim:
        reasons.append(f"table penetration ({pen['table'] * 1e3:.2f} mm)")
    if pen["self"] > lim:
        reasons.append(f"self penetration ({pen['self'] * 1e3:.2f} mm)")
    if metrics.max_contact_distance > tol.CONTACT_DISTANCE_MAX:
        reasons.append(f"contact off surface ({metrics.max_contact_distance * 1e3:.2f} mm)")
    if max(a_t, a_i) > cone:
        reasons.append(f"not antipodal ({np.degrees(max(a_t, a_i)):.1f} deg > {np.degrees(cone):.1f} deg)")
    figures = {"penetration": "skipped"} if skip else {}
    ev = Evaluation(not reasons, tuple(reasons), (), metrics, figures)
    if lazy:
        return replace(ev, figures={**figures, _PENDING: pending})
    return _completed(problem, ev, pending)


#: ``np.eye(4)`` (read-only; copied where a pose is filled in).
_EYE4 = np.eye(4)
_EYE4.setflags(write=False)

#: The key of a round check's figures (:func:`_evaluate` with ``lazy``) that holds what its record needs.
_PENDING = "pending record"


@dataclass(frozen=True, eq=False)
class _Pending:
    """What a check's record is made from (:func:`_completed`): the pads' world points ``(k, 3)`` [m], the
    inward normals ``(k, 3)`` and signed distances ``(k,)`` [m] at their closest mesh points, the mean inward
    normals of the thumb's and the index's contacts ``(3,)``, the thumb's contact count and every contact's pad.
    """

    points: np.ndarray
    normals: np.ndarray
    distances: np.ndarray
    thumb_normal: np.ndarray
    index_normal: np.ndarray
    n_thumb: int
    pad_ids: tuple[int, ...]


def _completed(problem: PreciseGraspProblem, ev: Evaluation, pending: _Pending | None = None) -> Evaluation:
    """The check ``ev`` with its record made (the wrench residual, the normals' angle, the contacts) from
    ``pending`` (default: the one a round check keeps in its figures); a check without one is returned as is.
    """
    if pending is None:
        pending = ev.figures.get(_PENDING)
        if pending is None:
            return ev
    pts, n_in, k, pad_ids = pending.points, pending.normals, pending.n_thumb, pending.pad_ids
    pts_l, n_l, sd_l = pts.tolist(), n_in.tolist(), pending.distances.tolist()  # Python floats, the same values
    contacts = tuple(
        Contact("thumb" if j < k else "index", int(pad_ids[j]), tuple(pts_l[j]), tuple(n_l[j]), sd_l[j])
        for j in range(len(pts))
    )
    metrics = replace(
        ev.metrics,
        wrench_residual=wrench_residual(pts, n_in, problem.origin),
        normals_angle=normals_angle(pending.thumb_normal, pending.index_normal),
    )
    figures = {key: v for key, v in ev.figures.items() if key != _PENDING}
    return replace(ev, contacts=contacts, metrics=metrics, figures=figures)


def solve_precise(
    hand: Hand,
    obj: GraspObject,
    starts: int = 16,
    seed: int = 0,
    settings: PreciseSettings | None = None,
    progress: Callable[[int, Grasp], None] | None = None,
) -> SolveResult:
    """Build the problem and solve ``starts`` starts (convenience wrapper)."""
    return PreciseGraspProblem(hand, obj, settings).solve(starts, seed, progress)


__all__: Sequence[str] = [
    "PRECISE_SOLVER",
    "GraspTerm",
    "PreciseGraspProblem",
    "PreciseSettings",
    "StartGuess",
    "evaluate_grasp",
    "object_record",
    "pad_clearance",
    "solve_precise",
]
