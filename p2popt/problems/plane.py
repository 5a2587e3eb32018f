r"""Fingertip contact-plane design: a plane shared by thumb and index, optimised with a pinch posture.

No object is present. The decision variables are the plane ``P = {x | n^T (x - p) = 0}`` and the
thumb and index joints ``q`` [rad]; everything is expressed in the **wrist frame** (the hand's
root link, ``q_model = [0, 0, 0, 0, 0, 0, 1, q_fingers]``). The other fingers stay at a posture
(``tucked`` by default).

Parametrisation: ``x = [n (3), s, q_thumb, q_index]`` with ``n^T n = 1`` (an equality constraint)
and ``p = m(q) + s n``, ``m`` the midpoint of the two primary pads. This removes the two in-plane
directions of ``p``, which change nothing, so IPOPT sees a non-singular problem; the reported ``p``
is that point. ``n`` points from the thumb side to the index side: the thumb lies in
``phi(x) = n^T (x - p) <= 0`` and the index in ``phi >= 0`` (``sigma_thumb = -1``,
``sigma_index = +1``; the clearance of a point ``v`` of finger ``F`` is ``c(v) = sigma_F phi(v)``).

Cover walls: the plane is where the **outer** faces of the fingertip covers meet
(:mod:`p2popt.design`). Pads and tip-link surface points are therefore taken on the tip hull grown
by ``wall_thickness`` (pad ``x_i + t n_i``; with ``wall_thickness=0`` the bare fingertips are
designed). Middle links are taken bare.

Energies (SI units; each weighted and reported separately, plain and as optimised)::

    E_att   = sum_i |phi(x_i)|                                 [m]  candidate pads of thumb and index
    E_rep   = sum_{v in S(F)} [c(v) < 0] (-c(v))                [m]  surface samples, distal + middle
    E_mani  = -(||J_thumb^T n||_2 + ||J_index^T n||_2)          [m/rad]
    E_pinch = ||(I - n n^T)(c_thumb - c_index)||_2              [m]  pad centroids face each other
    E_k     = extra terms (E_phys = -f(P, q, o), a later learned surrogate), see PlaneTerm
    E       = w_att E_att + w_rep E_rep + w_mani E_mani + w_pinch E_pinch + sum_k w_k E_k

``J_F`` is the ``(3, n_joints_F)`` linear Jacobian of finger ``F``'s primary pad point (wrist
axes) with respect to its own joints, so ``||J_F^T n||`` is the pad's speed along ``n`` per unit
joint speed: how well the finger can push along the plane normal. ``E_pinch`` is not in the
paper's list: without it the XHand optimum had both pads on ``P`` but 73 mm apart along it
(``w_pinch = 0`` restores the three-term energy).

Formulation (``_build``): each sampled rigid chunk gets lifted variables ``(R^T n, n^T (p_k - m) - s)``
so that every sample's plane distance is linear in them, and ``|phi|`` and ``[z > 0] z`` are written
exactly with slack variables (``formulation="epigraph"``, default; IPOPT treats the many sample
terms like an LP). ``formulation="hinge"`` minimises ``E_rep`` through a C1 quadratic hinge of
width ``hinge_width`` instead (the paper's smooth hinge; slower). The reported ``E_rep`` is the true
indicator sum; ``max_crossing`` is checked on every hull vertex, and the kept designs are polished
with the deepest vertices as witness points. ``self_penetration`` (FCL, the other fingers) ranks
penetrating designs last.

The NLP is built once (CasADi SX, IPOPT); each start only changes ``x0`` and the parameters
(weights, fixed fingers, extra-term parameters). :meth:`ContactPlaneProblem.solve` runs the
multi-start (1,000 deterministic starts by default), optionally in worker processes, and keeps the
``top_k`` designs by total energy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import casadi as ca
import numpy as np

from p2popt import tol
from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.problems.core import Evaluation
from p2popt.problems.plane_geometry import PlaneGeometry, hinge
from p2popt.problems.plane_multistart import PlaneMultiStart
from p2popt.problems.plane_records import (
    BASE_ENERGIES,
    F_SCALE,
    FINGERS,
    FORMULATIONS,
    PINCH_EPS,
    PLANE_SOLVER,
    S_SCALE,
    SIDES,
    PlaneDesign,
    PlaneResult,
    PlaneSettings,
    PlaneSymbols,
    PlaneTerm,
)
from p2popt.problems.rounds import RoundInput, run_rounds
from p2popt.problems.solver import NLP, make_solver

__all__ = [
    "FORMULATIONS",
    "PLANE_SOLVER",
    "SIDES",
    "ContactPlaneProblem",
    "PlaneDesign",
    "PlaneResult",
    "PlaneSettings",
    "PlaneSymbols",
    "PlaneTerm",
    "solve_plane",
]


class ContactPlaneProblem(PlaneGeometry, PlaneMultiStart):
    """The contact-plane design NLP of one hand, built once and solved from many starts.

    Args:
        hand: the hand (needs ``thumb`` and ``index`` fingers with pads).
        settings: :class:`PlaneSettings`.
        terms: extra energy terms (:class:`PlaneTerm`), e.g. a learned ``E_phys``.

    Raises:
        BadInputError: invalid settings, duplicate term names, or fingers without geometry.
    """

    name = "plane"

    def __init__(self, hand: Hand, settings: PlaneSettings | None = None, terms: Sequence[PlaneTerm] = ()) -> None:
        self.hand = hand
        self.settings = settings or PlaneSettings()
        self.terms = tuple(terms)
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names) or set(names) & {*BASE_ENERGIES, "total"}:
            raise BadInputError(f"extra term names must be unique and not att/rep/mani/pinch/total, got {names}")
        for t in self.terms:
            if len(t.default_params) != t.n_params:
                raise BadInputError(f"term '{t.name}': default_params needs {t.n_params} values")
            if not len(t.lower) == len(t.upper) == len(t.start) == t.n_vars:
                raise BadInputError(f"term '{t.name}': lower, upper and start need n_vars = {t.n_vars} values each")
        self.q_base = hand.posture(self.settings.others_posture)
        self.var_idx = np.concatenate([hand.thumb.q_indices, hand.index.q_indices]).astype(int)
        self.n_thumb = len(hand.thumb.q_indices)
        self._samples()
        self._collision_world()
        self._build()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        """Build the NLP (see the module docstring) and the numeric helper functions, once.

        Lifting: every sampled chunk ``k`` (a rigid shape on frame ``(R_k, p_k)``) gets variables
        ``y_k = (a_k, b_k)`` with the equality constraints ``a_k = R_k^T n``,
        ``b_k = n^T (p_k - m) - s``, so that a sample ``v`` (link frame) has the plane distance
        ``phi = v^T a_k + b_k``: linear in ``y``. The hundreds of sample terms then cost IPOPT no
        second derivatives; the nonlinearity is in ``4 K`` lifting constraints and ``E_mani``.
        ``formulation="epigraph"`` (default) also writes ``|phi|`` and ``max(z, 0)`` exactly with
        slacks (``t_i >= +-c_i``, ``r_v >= z_v``, ``r_v >= 0``), which IPOPT's barrier handles like
        an LP; ``formulation="smooth"`` minimises the smoothed sums directly (no slacks).
        """
        s, hand = self.settings, self.hand
        nqf = hand.nq_fingers
        nv = len(self.var_idx)
        kin = CasadiKinematics(hand.model)
        self.kinematics = kin

        core = ca.SX.sym("core", 4 + nv)
        n, sft, qv = core[0:3], core[3] * S_SCALE, core[4:]
        P_w = ca.SX.sym("w", len(BASE_ENERGIES) + len(self.terms))
        P_qbase = ca.SX.sym("q_base", nqf)
        P_terms = [ca.SX.sym(f"o_{t.name}", t.n_params) for t in self.terms]
        V_terms = [ca.SX.sym(f"v_{t.name}", t.n_vars) for t in self.terms]
        V_all = ca.vertcat(*V_terms) if V_terms else ca.SX(0, 1)
        self.n_term_vars = int(V_all.shape[0])
        W = s.witnesses
        n_chunks = sum(len(self.surface[f]) for f in FINGERS)
        P_wit = ca.SX.sym("witness", 3 * W * n_chunks)
        p_all = ca.vertcat(P_w, P_qbase, *P_terms, P_wit)

        qf = ca.SX(P_qbase)
        for k, i in enumerate(self.var_idx):
            qf[int(i)] = qv[k]
        q_model = ca.vertcat(ca.DM([0, 0, 0, 0, 0, 0, 1]), qf)
        frames = sorted(
            {hand.fingers[f].tip_frame_id for f in FINGERS} | {fid for f in FINGERS for fid, _ in self.surface[f]}
        )
        place = dict(zip(frames, kin.frame_placements(frames, q_model), strict=True))

        pads, tips = {}, {}
        for f in FINGERS:
            R, p = place[hand.fingers[f].tip_frame_id]
            tips[f] = (R, p)
            pads[f] = ca.mtimes(R, ca.DM(self.pad_points[f].T)) + ca.repmat(p, 1, len(self.pad_points[f]))
        mid = 0.5 * (pads["thumb"][:, 0] + pads["index"][:, 0])
        point = mid + sft * n

        # chunks: (finger, link-frame samples); chunk 0 of each finger is the grown tip, pads first
        chunks = [(f, fid, V) for f in FINGERS for fid, V in self.surface[f]]
        lift = []
        for _, fid, _ in chunks:
            R, p = place[fid]
            lift += [ca.mtimes(R.T, n), ca.dot(n, p) - ca.dot(n, mid) - sft]
        lift = ca.vertcat(*lift)
        self.n_chunks = n_chunks
        self._wit_default = np.concatenate([np.tile(V[0], W) for _, _, V in chunks])

        def witness_terms(y):
            """Crossings ``(W n_chunks, 1)`` of the witness points (parameters, link frames) from ``y``."""
            out = []
            for k, (f, _, _) in enumerate(chunks):
                Vw = ca.reshape(P_wit[3 * W * k : 3 * W * (k + 1)], 3, W)
                out.append(-SIDES[f] * (ca.mtimes(Vw.T, y[4 * k : 4 * k + 3]) + y[4 * k + 3]))
            return ca.vertcat(*out)

        def sample_terms(y):
            """Crossings ``z`` (all samples) and pad clearances ``c`` (thumb then index) from ``y``."""
            zs, cs, prim = [], [], []
            for k, (f, _, V) in enumerate(chunks):
                phi = ca.mtimes(ca.DM(V), y[4 * k : 4 * k + 3]) + y[4 * k + 3]
                z = -SIDES[f] * phi
                zs.append(z)
                if self.surface[f][0][1] is V:
                    npd = len(self.pad_points[f])
                    cs.append(-z[:npd])
                    prim.append(-z[0])
            return ca.vertcat(*zs), ca.vertcat(*cs), ca.vertcat(*prim)

        z_true, c_true, clear = sample_terms(lift)  # as functions of the core variables
        self.n_pads = int(c_true.shape[0])

        mani = []
        for f in FINGERS:
            fin = hand.fingers[f]
            J = kin.frame_jacobian(fin.tip_frame_id, q_model)
            R, _ = tips[f]
            r = ca.mtimes(R, ca.DM(self.pad_points[f][0]))
            cols = [self._v_index(j) for j in fin.joints]
            J_pad = J[0:3, cols] - ca.mtimes(ca.skew(r), J[3:6, cols])  # v + w x r
            mani.append(ca.sqrt(ca.sumsqr(ca.mtimes(J_pad.T, n)) + 1e-16))
        e_mani = -(mani[0] + mani[1])

        sym = PlaneSymbols(n, point, qf, pads, tips, hand, kin, q_model,
                           {t.name: v for t, v in zip(self.terms, V_terms, strict=True) if t.n_vars})
        extras = []
        for t, P_t in zip(self.terms, P_terms, strict=True):
            e = t.build(sym, P_t)
            if not isinstance(e, ca.SX) or e.numel() != 1:
                raise BadInputError(f"term '{t.name}' must return a scalar casadi SX expression")
            extras.append(e)
        nb = len(BASE_ENERGIES)
        e_extra = sum((P_w[nb + k] * e for k, e in enumerate(extras)), ca.SX(0))
        # in-plane offset of the pad centroids: the pads face each other across P
        gap = ca.sum2(pads["thumb"]) / pads["thumb"].shape[1] - ca.sum2(pads["index"]) / pads["index"].shape[1]
        gap = gap - n * ca.dot(n, gap)
        e_pinch = ca.sqrt(ca.sumsqr(gap) + PINCH_EPS**2) - PINCH_EPS

        y = ca.SX.sym("y", 4 * n_chunks)
        z_y, c_y, _ = sample_terms(y)
        zw_y = witness_terms(y)
        n_core = 4 + nv
        self.n_core = n_core
        g_eq = ca.vertcat(ca.dot(n, n) - 1.0, y - lift)
        if s.formulation == "epigraph":
            t_att = ca.SX.sym("t", self.n_pads)
            r_rep = ca.SX.sym("r", self.n_surface + W * n_chunks)
            x = ca.vertcat(core, y, t_att, r_rep, V_all)
            att_opt, rep_opt = ca.sum1(t_att), ca.sum1(r_rep)
            g = ca.vertcat(g_eq, t_att - c_y, t_att + c_y, r_rep - ca.vertcat(z_y, zw_y))
            n_ineq = 2 * self.n_pads + self.n_surface + W * n_chunks
        else:  # "hinge"
            t_att = ca.SX.sym("t", self.n_pads)
            x = ca.vertcat(core, y, t_att, V_all)
            att_opt = ca.sum1(t_att)
            rep_opt = ca.sum1(hinge(ca.vertcat(z_y, zw_y), s.hinge_width))
            g = ca.vertcat(g_eq, t_att - c_y, t_att + c_y)
            n_ineq = 2 * self.n_pads
        f_obj = F_SCALE * (P_w[0] * att_opt + P_w[1] * rep_opt + P_w[2] * e_mani + P_w[3] * e_pinch + e_extra)
        self._lbg = np.zeros(g.shape[0])
        self._ubg = np.concatenate([np.zeros(g_eq.shape[0]), np.full(n_ineq, np.inf)])
        self.nlp = NLP("plane", x, p_all, f_obj, g)
        self.solver = make_solver(self.nlp, s.solver)

        att_t = ca.sum1(ca.fabs(c_true))
        rep_t = ca.sum1(ca.fmax(z_true, 0))
        att_s = ca.sum1(ca.sqrt(c_true**2 + s.abs_width**2) - s.abs_width)
        rep_s = ca.sum1(hinge(z_true, s.hinge_width))
        total = P_w[0] * att_t + P_w[1] * rep_t + P_w[2] * e_mani + P_w[3] * e_pinch + e_extra
        self._eval = ca.Function(
            "plane_eval",
            [core, p_all, V_all],
            [
                att_t,
                rep_t,
                e_mani,
                e_pinch,
                ca.vertcat(*extras) if extras else ca.SX(0, 1),
                total,
                att_s,
                rep_s,
                clear,
                ca.mmax(z_true),
                point,
                lift,
                c_true,
                z_true,
                witness_terms(lift),
            ],
            ["core", "p", "v"],
            [
                "att",
                "rep",
                "mani",
                "pinch",
                "extra",
                "total",
                "att_smooth",
                "rep_smooth",
                "clearance",
                "crossing",
                "point",
                "lift",
                "c",
                "z",
                "z_witness",
            ],
        )
        self._mani = ca.Function(
            "plane_mani", [core, p_all], [e_mani, ca.gradient(e_mani, core)], ["core", "p"], ["mani", "grad"]
        )
        self._primary = ca.Function(
            "plane_primary",
            [qv, P_qbase],
            [
                pads["thumb"][:, 0],
                pads["index"][:, 0],
                ca.mtimes(tips["thumb"][0], ca.DM(hand.thumb.pad_normals[0])),
                ca.mtimes(tips["index"][0], ca.DM(hand.index.pad_normals[0])),
            ],
            ["q", "q_base"],
            ["thumb", "index", "n_thumb", "n_index"],
        )
        self.nx, self.np = int(x.shape[0]), int(p_all.shape[0])
        lo, hi = hand.lower[self.var_idx], hand.upper[self.var_idx]
        n_slack = self.nx - n_core - 4 * n_chunks - self.n_term_vars
        t_lo = np.concatenate([np.asarray(t.lower, dtype=float) for t in self.terms] or [np.zeros(0)])
        t_hi = np.concatenate([np.asarray(t.upper, dtype=float) for t in self.terms] or [np.zeros(0)])
        self._v_start = np.concatenate([np.asarray(t.start, dtype=float) for t in self.terms] or [np.zeros(0)])
        self.lbx = np.concatenate(
            [np.full(3, -1.5), [-0.1 / S_SCALE], lo, np.full(4 * n_chunks, -np.inf), np.zeros(n_slack), t_lo]
        )
        self.ubx = np.concatenate(
            [np.full(3, 1.5), [0.1 / S_SCALE], hi, np.full(4 * n_chunks, np.inf), np.full(n_slack, np.inf), t_hi]
        )

    def _v_index(self, joint: str) -> int:
        model = self.hand.model
        return int(model.joints[model.getJointId(joint)].idx_v)

    # ------------------------------------------------------------------ parameters and starts
    def params(
        self, weights: dict[str, float] | None = None, term_params: dict[str, Sequence[float]] | None = None
    ) -> np.ndarray:
        """The NLP parameter vector ``(np,)``: weights, fixed fingers, extra-term parameters.

        Args:
            weights: overrides of ``att``, ``rep``, ``mani`` or an extra term's weight.
            term_params: per extra term, its ``n_params`` values (default ``default_params``).
        """
        weights, term_params = dict(weights or {}), dict(term_params or {})
        s = self.settings
        w = {
            "att": s.w_att,
            "rep": s.w_rep,
            "mani": s.w_mani,
            "pinch": s.w_pinch,
            **{t.name: t.weight for t in self.terms},
        }
        unknown = set(weights) - set(w)
        if unknown:
            raise BadInputError(f"unknown energy weights {sorted(unknown)}; valid: {', '.join(w)}")
        w.update(weights)
        extra = []
        for t in self.terms:
            vals = np.asarray(term_params.get(t.name, t.default_params), dtype=float).reshape(-1)
            if vals.size != t.n_params:
                raise BadInputError(f"term '{t.name}' takes {t.n_params} parameters, got {vals.size}")
            extra.append(vals)
        return np.concatenate([[w[k] for k in w], self.q_base, *extra, self._wit_default])

    def _with_witnesses(self, p: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
        """``p`` with the witness slots of every chunk set to ``points[k]`` ``(W, 3)`` (link frame)."""
        W = self.settings.witnesses
        p = np.array(p, dtype=float)
        p[self.np - 3 * W * self.n_chunks :] = np.concatenate([np.asarray(v).reshape(W, 3).ravel() for v in points])
        return p

    def _witnesses_at(self, core: np.ndarray, p: np.ndarray, cross: list[np.ndarray] | None = None) -> np.ndarray:
        """``p`` with each chunk's witnesses at its ``witnesses`` hull vertices nearest to crossing."""
        cross = self.exact_crossings(core, p) if cross is None else cross
        pts, k = [], 0
        for f in FINGERS:
            for V in self.vertices[f]:
                pts.append(V[np.argsort(-cross[k])[: self.settings.witnesses]])
                k += 1
        return self._with_witnesses(p, pts)

    def exact_crossings(self, core: np.ndarray, p: np.ndarray | None = None) -> list[np.ndarray]:
        """Per chunk, the crossings ``z = -sigma_F phi`` ``(m_k,)`` [m] of its hull vertices (exact test)."""
        lift = np.asarray(self._eval(core=core[: self.n_core], p=self.params() if p is None else p)["lift"]).ravel()
        out, k = [], 0
        for f in FINGERS:
            for V in self.vertices[f]:
                a, b = lift[4 * k : 4 * k + 3], lift[4 * k + 3]
                out.append(-SIDES[f] * (V @ a + b))
                k += 1
        return out

    def weights_of(self, p: np.ndarray) -> dict[str, float]:
        """Weights by energy name from a parameter vector."""
        names = [*BASE_ENERGIES, *(t.name for t in self.terms)]
        return {k: float(p[i]) for i, k in enumerate(names)}

    def core_of(self, normal: Sequence[float], point: Sequence[float], q_fingers: Sequence[float]) -> np.ndarray:
        """The core variables ``[n, s, q_thumb, q_index]`` ``(4 + nv,)`` of a plane and a posture.

        Args:
            normal: ``(3,)`` plane normal in the wrist frame (normalised here).
            point: ``(3,)`` any point of the plane, wrist frame [m].
            q_fingers: ``(nq_fingers,)`` finger joints [rad].
        """
        n = np.asarray(normal, dtype=float)
        n = n / np.linalg.norm(n)
        qv = np.asarray(q_fingers, dtype=float)[self.var_idx]
        xt, xi, _, _ = (np.asarray(v).ravel() for v in self._primary(qv, self.q_base))
        s = float(n @ (np.asarray(point, dtype=float) - 0.5 * (xt + xi)))
        return np.concatenate([n, [s / S_SCALE], qv])

    def full_x(
        self, core: np.ndarray, p: np.ndarray | None = None, margin: float = 1e-4, v: np.ndarray | None = None
    ) -> np.ndarray:
        """The NLP variables ``(nx,)`` for given core variables: lifted values, slacks ``margin`` inside,
        then the extra terms' variables ``v`` (default: their ``start`` values).
        """
        v = self._v_start if v is None else np.asarray(v, dtype=float)
        out = self._eval(core=core, p=self.params() if p is None else p, v=v)
        parts = [np.asarray(core, dtype=float), np.asarray(out["lift"]).ravel()]
        if self.settings.formulation in ("epigraph", "hinge"):
            parts.append(np.abs(np.asarray(out["c"]).ravel()) + margin)
        if self.settings.formulation == "epigraph":
            z = np.concatenate([np.asarray(out["z"]).ravel(), np.asarray(out["z_witness"]).ravel()])
            parts.append(np.maximum(z, 0.0) + margin)
        parts.append(v)
        return np.concatenate(parts)

    def initial_guess(self, start: int, seed: int = 0) -> np.ndarray:
        """Deterministic core ``x0`` ``(4 + nv,)`` of start ``start`` for ``seed``.

        Start 0 is the ``pinch`` posture. Otherwise, with probability ``random_fraction`` the thumb
        and index joints are uniform within their limits, else a point of the pinch -> open
        interpolation plus Gaussian noise of ``noise`` rad. The plane normal starts along the primary
        pads' facing direction ``n_thumb - n_index`` (the thumb -> index line when they look the same
        way), the plane half-way between the thumb's and the index's extents along it.
        """
        s, hand = self.settings, self.hand
        rng = np.random.default_rng([int(seed), int(start)])
        lo, hi = hand.lower[self.var_idx], hand.upper[self.var_idx]
        pinch = hand.posture("pinch")[self.var_idx]
        opened = hand.posture("open")[self.var_idx]
        if start == 0:
            qv = pinch.copy()
        elif rng.random() < s.random_fraction:
            qv = rng.uniform(lo, hi)
        else:
            lam = rng.uniform(0.0, 0.6)
            qv = pinch + lam * (opened - pinch) + rng.normal(size=len(pinch)) * s.noise
        qv = np.clip(qv, lo, hi)
        xt, xi, nt, ni = (np.asarray(v).ravel() for v in self._primary(qv, self.q_base))
        d = nt - ni  # the pads' facing direction (thumb pad normal, minus the index's)
        if np.linalg.norm(d) < 0.5:  # the pads look the same way: use the thumb -> index line
            d = xi - xt
        if np.linalg.norm(d) < 1e-6:
            d = rng.normal(size=3)
        core = np.concatenate([d / np.linalg.norm(d), [0.0], qv])
        z = np.asarray(self._eval(core=core, p=self.params())["z"]).ravel()
        # z = -sigma phi at s = 0; the thumb's samples reach up to max phi, the index's down to min phi
        k = sum(len(V) for _, V in self.surface["thumb"])
        top, bottom = float(np.max(z[:k])), float(np.max(z[k:]))  # thumb: phi = z; index: phi = -z
        core[3] = 0.5 * (top - bottom) / S_SCALE
        return core

    # ------------------------------------------------------------------ solving
    def evaluate(self, core: np.ndarray, p: np.ndarray | None = None, v: np.ndarray | None = None) -> Evaluation:
        """Energies and checks of core variables ``(4 + nv,)``: valid when every energy is finite and no
        watched hull vertex crosses the plane by more than ``tol.PENETRATION_MAX``; the figures are
        ``energies``, ``energies_smooth``, ``clearance``, ``pad_distance``, ``crossing`` (exact, hull
        vertices), ``crossing_samples`` and ``point`` (see :class:`PlaneDesign`); ``v`` are the extra
        terms' variables (default: their ``start`` values).
        """
        p = self.params() if p is None else p
        v = self._v_start if v is None else np.asarray(v, dtype=float)
        out = self._eval(core=np.asarray(core, dtype=float)[: self.n_core], p=p, v=v)
        extra = np.asarray(out["extra"]).ravel()
        c, kt = np.asarray(out["c"]).ravel(), len(self.pad_points["thumb"])
        energies = {
            "att": float(out["att"]),
            "rep": float(out["rep"]),
            "mani": float(out["mani"]),
            "pinch": float(out["pinch"]),
            **{t.name: float(v) for t, v in zip(self.terms, extra, strict=True)},
            "total": float(out["total"]),
        }
        figures = {
            "energies": energies,
            "energies_smooth": {"att": float(out["att_smooth"]), "rep": float(out["rep_smooth"])},
            "clearance": tuple(float(v) for v in np.asarray(out["clearance"]).ravel()),
            "pad_distance": (float(np.min(np.abs(c[:kt]))), float(np.min(np.abs(c[kt:])))),
            "crossing": max(0.0, max(float(z.max()) for z in self.exact_crossings(core, p))),
            "crossing_samples": max(0.0, float(out["crossing"])),
            "point": np.asarray(out["point"]).ravel(),
        }
        reasons = []
        if not all(math.isfinite(v) for v in energies.values()):
            reasons.append("non-finite energy")
        if figures["crossing"] > tol.PENETRATION_MAX:
            reasons.append(f"a finger crosses the plane by {figures['crossing'] * 1e3:.2f} mm")
        return Evaluation(not reasons, tuple(reasons), figures=figures)

    def mani_and_gradient(self, core: np.ndarray, p: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """``E_mani`` [m/rad] and its exact gradient ``(4 + nv,)`` with respect to the core variables."""
        out = self._mani(core=core, p=self.params() if p is None else p)
        return float(out["mani"]), np.asarray(out["grad"]).ravel()

    def split(self, core: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """``(n (3,), s [m], q_fingers (nq_fingers,))`` from the core variables."""
        q = self.q_base.copy()
        q[self.var_idx] = core[4 : self.n_core]
        return np.array(core[0:3], dtype=float), float(core[3]) * S_SCALE, q

    def solve_start(
        self,
        start: int,
        seed: int = 0,
        x0: np.ndarray | None = None,
        p: np.ndarray | None = None,
        polish: bool = False,
        v0: np.ndarray | None = None,
    ) -> PlaneDesign:
        """Solve one start; never raises on solver failure (the record says what happened).

        Args:
            start: start index.
            seed: seed of the starts.
            x0: core initial guess ``(4 + nv,)`` (default :meth:`initial_guess`).
            p: NLP parameters (default :meth:`params`).
            polish: run the polish rounds (see :class:`PlaneSettings`) after the solve.
            v0: initial values of the extra terms' variables (default: their ``start`` values).
        """
        t0 = time.perf_counter()
        s = self.settings
        core0 = self.initial_guess(start, seed) if x0 is None else np.asarray(x0, dtype=float)[: self.n_core]
        p = self.params() if p is None else np.asarray(p, dtype=float)
        v0 = self._v_start.copy() if v0 is None else np.asarray(v0, dtype=float)
        problem = self
        nv_all = self.n_term_vars
        radius = np.full(self.nx, np.inf)  # no trust region: the plane NLP is solved globally each round

        class Hooks:
            """Round 0 is the solve; polish rounds re-solve with the deepest hull vertices as witnesses."""

            def linearise(self, st):
                core, p_now, v = st
                # the vertices nearest to crossing at the current core are watched exactly
                self.p = problem._witnesses_at(core, p_now)
                return RoundInput(
                    problem.full_x(core, self.p, v=v), self.p, problem.lbx, problem.ubx, problem._lbg, problem._ubg,
                    radius,
                )

            def advance(self, st, x):
                return (x[: problem.n_core].copy(), self.p, x[len(x) - nv_all :].copy() if nv_all else st[2])

            def evaluate(self, st):
                if not polish:
                    return Evaluation(True)
                crossing = max(float(z.max()) for z in problem.exact_crossings(st[0], st[1]))
                return Evaluation(crossing <= s.polish_tol, figures={"crossing": crossing})

            def stop(self, index, ev, call, at_trust):
                return not (polish and call.success) or ev.valid

        # a failed solve keeps its iterate; a failed polish round ends the start and keeps the last design
        out = run_rounds(
            self.solver,
            Hooks(),
            (core0, p, v0),
            1 + s.polish_rounds if polish else 1,
            accept=lambda current, candidate, call: current is None or call.success,
            stop_on_reject=True,
        )
        core, p, v = out.state[0].copy(), out.state[1], np.asarray(out.state[2], dtype=float)
        success = bool(out.log) and all(r.success for r in out.log)
        status = out.log[-1].status if out.log else out.status
        iters, rounds = out.iterations, max(out.rounds - 1, 0)
        nrm = float(np.linalg.norm(core[0:3]))
        if nrm > 1e-9:
            core[0:3] /= nrm
        ev = self.evaluate(core, p, v).figures
        n, _, q = self.split(core)
        term_vars, k = {}, 0
        for t in self.terms:
            if t.n_vars:
                term_vars[t.name] = tuple(float(x) for x in v[k : k + t.n_vars])
                k += t.n_vars
        return PlaneDesign(
            start=int(start),
            success=success and all(math.isfinite(v) for v in ev["energies"].values()),
            status=status,
            normal=tuple(float(v) for v in n),
            point=tuple(float(v) for v in ev["point"]),
            q=tuple(float(v) for v in q),
            energies=ev["energies"],
            energies_smooth=ev["energies_smooth"],
            pad_clearance=ev["clearance"],
            pad_distance=ev["pad_distance"],
            max_crossing=ev["crossing"],
            self_penetration=self.self_penetration(q),
            iterations=iters,
            solve_time=time.perf_counter() - t0,
            polish_rounds=rounds,
            term_vars=term_vars,
        )

def solve_plane(
    hand: Hand,
    inits: int = 1000,
    seed: int = 0,
    settings: PlaneSettings | None = None,
    terms: Sequence[PlaneTerm] = (),
    top_k: int = 10,
    workers: int = 1,
) -> PlaneResult:
    """Build the plane NLP and run the multi-start (convenience wrapper)."""
    return ContactPlaneProblem(hand, settings, terms).solve(inits, seed, top_k=top_k, workers=workers)
