"""Settings and records of the contact-plane design (:mod:`p2popt.problems.plane`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from p2popt import tol
from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.kinematics import CasadiKinematics
from p2popt.problems.settings import SolverOptions, check_choice, check_int, check_number

__all__ = [
    "BASE_ENERGIES",
    "FINGERS",
    "FORMULATIONS",
    "PLANE_SOLVER",
    "SIDES",
    "PlaneDesign",
    "PlaneResult",
    "PlaneSettings",
    "PlaneSymbols",
    "PlaneTerm",
    "rank_design",
]

#: Side of the plane each finger lies on: ``sigma_F`` in ``c(v) = sigma_F n^T (v - p) >= 0``.
SIDES = {"thumb": -1.0, "index": 1.0}
FINGERS = ("thumb", "index")
BASE_ENERGIES = ("att", "rep", "mani", "pinch")
#: NLP formulations of the same energies (see :meth:`ContactPlaneProblem._build`).
FORMULATIONS = ("epigraph", "hinge")
#: Smoothing of the pinch distance at 0 [m]: ``sqrt(g^2 + eps^2) - eps`` is quadratic below it.
PINCH_EPS = 5e-4
#: The plane offset variable is in centimetres (``s = 0.01 x[3]`` m), like the joints' radians in size.
S_SCALE = 0.01
#: IPOPT minimises the objective in millimetres (energies are lengths), without its own scaling.
F_SCALE = 1000.0

#: IPOPT settings of the plane NLP: no NLP scaling and no MUMPS scalings (their cost is a third of an
#: iteration on this small, well-scaled system); rows are metres or unitless (IPOPT's default tolerances).
PLANE_SOLVER = SolverOptions(
    max_iter=150,
    tol=1e-4,
    acceptable_tol=1e-4,
    acceptable_iter=5,
    constr_viol_tol=1e-4,
    acceptable_constr_viol_tol=1e-2,
    scaling="none",
    linear_solver_scaling=False,
)


@dataclass(frozen=True)
class PlaneSettings:
    """Settings of the contact-plane design problem (lengths in metres, angles in radians), checked
    field by field.

    Attributes:
        wall_thickness: cover wall ``t``: pads and tip-link surfaces are grown by it (0 = bare tips).
        pads: candidate pads per finger in ``E_att`` (the first ``pads`` of each finger; ``None`` = all).
        bodies_per_finger: distal bodies per finger whose surfaces enter ``E_rep`` (2 = distal + middle).
        surface_points: surface samples per collision shape (box corners and small hulls' vertices
            are added).
        w_att: weight of ``E_att`` [1/m].
        w_rep: weight of ``E_rep`` [1/m].
        w_mani: weight of ``E_mani`` [rad/m].
        w_pinch: weight of ``E_pinch`` [1/m] (0 gives the bare three-term energy).
        hinge_width: width ``w`` of the quadratic ``E_rep`` hinge (``formulation="hinge"``, and the
            reported ``energies_smooth``).
        abs_width: smoothing ``a`` of ``|.|`` in the reported ``energies_smooth["att"]``.
        others_posture: posture of the fingers other than thumb and index (the one ``solve precise``
            uses, ``tucked``).
        others_side: ``index`` or ``thumb``: the other fingers' distal bodies must lie on that finger's
            side of the plane as well (they enter ``E_rep``): a conservative way to keep the thumb out
            of them. ``None`` (default) leaves them out of the NLP; every design's FCL
            ``self_penetration`` is checked instead and penetrating designs rank last.
        random_fraction: share of starts drawn uniformly within the joint limits; the others perturb
            the pinch -> open interpolation by ``noise``.
        noise: standard deviation of the joint perturbation of the pinch-like starts [rad].
        sample_seed: seed of the surface sampling (the problem, not the starts).
        formulation: ``epigraph`` (exact ``|.|`` and hinge with slack variables, the default) or
            ``hinge`` (exact ``|.|``, smooth hinge of width ``hinge_width`` for ``E_rep``: slower).
        witnesses: witness points per sampled shape (NLP parameters) used by the polish rounds.
        polish_rounds: polish rounds of the kept designs: while a hull vertex crosses the plane by
            more than ``polish_tol``, the deepest vertices become witness points and the design is
            re-solved from where it stopped (samples miss the sag ``h^2 / 8 rho`` between them).
        polish_tol: crossing [m] that ends polishing.
        solver: NLP solver options (:data:`PLANE_SOLVER`).
    """

    wall_thickness: float = 1.5e-3
    pads: int | None = None
    bodies_per_finger: int = 2
    surface_points: int = 16
    w_att: float = 1.0
    w_rep: float = 100.0
    w_mani: float = 0.02
    w_pinch: float = 1.0
    hinge_width: float = 1e-4
    abs_width: float = 1e-4
    others_posture: str = "tucked"
    others_side: str | None = None
    random_fraction: float = 0.5
    noise: float = 0.3
    sample_seed: int = 0
    formulation: str = "epigraph"
    witnesses: int = 4
    polish_rounds: int = 6
    polish_tol: float = 5e-5
    solver: SolverOptions = PLANE_SOLVER

    def __post_init__(self) -> None:
        o = "PlaneSettings"
        check_number(o, "wall_thickness", self.wall_thickness, 0.0, 0.02, high_open=True, unit="m")
        if self.pads is not None:
            check_int(o, "pads", self.pads, 1)
        check_int(o, "bodies_per_finger", self.bodies_per_finger, 1)
        check_int(o, "surface_points", self.surface_points, 4)
        for name in ("w_att", "w_rep", "w_mani", "w_pinch"):
            check_number(o, name, getattr(self, name), 0.0)
        check_number(o, "hinge_width", self.hinge_width, 0.0, 0.01, low_open=True, unit="m")
        check_number(o, "abs_width", self.abs_width, 0.0, 0.01, low_open=True, unit="m")
        if not isinstance(self.others_posture, str) or not self.others_posture:
            raise BadInputError(f"{o}.others_posture must be a posture name, got {self.others_posture!r}")
        check_choice(o, "others_side", self.others_side, (None, "thumb", "index"))
        check_number(o, "random_fraction", self.random_fraction, 0.0, 1.0)
        check_number(o, "noise", self.noise, 0.0, 10.0, unit="rad")
        check_int(o, "sample_seed", self.sample_seed, 0)
        check_choice(o, "formulation", self.formulation, FORMULATIONS)
        check_int(o, "witnesses", self.witnesses, 1)
        check_int(o, "polish_rounds", self.polish_rounds, 0)
        check_number(o, "polish_tol", self.polish_tol, 0.0, 0.01, low_open=True, unit="m")
        if not isinstance(self.solver, SolverOptions):
            raise BadInputError(f"{o}.solver must be a SolverOptions, got {self.solver!r}")

    def check(self) -> None:
        """Re-run the field checks (they already ran at construction)."""
        self.__post_init__()


@dataclass(frozen=True)
class PlaneSymbols:
    """The symbols an extra energy term is built from (CasADi ``SX``, wrist frame, metres).

    Attributes:
        normal: ``(3, 1)`` unit plane normal ``n`` (thumb side to index side).
        point: ``(3, 1)`` plane point ``p``.
        q_fingers: ``(nq_fingers, 1)`` all finger joints (thumb/index variables, others fixed).
        pads: per finger, ``(3, k)`` pad points in the wrist frame (grown by the wall thickness).
        tips: per finger, tip-link placement ``(R (3, 3), t (3, 1))`` in the wrist frame.
        hand: the hand; ``kinematics``: its :class:`~p2popt.kinematics.CasadiKinematics`, for
            further frames (call it with ``q_model``).
        q_model: ``(nq, 1)`` Pinocchio configuration ``[0, 0, 0, 0, 0, 0, 1, q_fingers]``.
        term_vars: per extra term with ``n_vars > 0``, its ``(n_vars, 1)`` decision variables.
    """

    normal: ca.SX
    point: ca.SX
    q_fingers: ca.SX
    pads: dict[str, ca.SX]
    tips: dict[str, tuple[ca.SX, ca.SX]]
    hand: Hand
    kinematics: CasadiKinematics
    q_model: ca.SX
    term_vars: dict[str, ca.SX] = field(default_factory=dict)


@dataclass(frozen=True)
class PlaneTerm:
    """An extra energy term of the plane NLP, e.g. ``E_phys = -f(P, q, o)`` from a learned surrogate.

    The term is added as ``weight * build(symbols, params)`` to the objective and reported under
    ``name`` like the built-in terms. ``params`` is an ``(n_params, 1)`` SX parameter of the NLP
    (an object descriptor ``o``, say): it can change between solves without rebuilding (see
    ``term_params`` of :meth:`ContactPlaneProblem.solve`). ``build`` must return a scalar SX
    expression; a surrogate given as a CasADi ``Function`` works if it can be called on SX (built on
    SX, or an MX function after ``.expand()``). Example::

        mlp = ca.Function.load("phys.casadi")           # (normal, point, q, o) -> score
        phys = PlaneTerm("phys", lambda s, o: -mlp(s.normal, s.point, s.q_fingers, o),
                         weight=0.1, n_params=8, default_params=(0.0,) * 8)
        ContactPlaneProblem(hand, terms=[phys])

    Attributes:
        name: key in the reported energies (not ``att``, ``rep``, ``mani`` or ``total``).
        build: ``(PlaneSymbols, params SX) -> scalar SX``.
        weight: default weight.
        n_params: size of the term's parameter vector.
        default_params: its default value, ``n_params`` floats.
        n_vars: decision variables the term adds to the NLP (``symbols.term_vars[name]``, e.g. one posture
            per object of a batch); their values are reported in :attr:`PlaneDesign.term_vars`.
        lower: ``n_vars`` lower bounds; upper: ``n_vars`` upper bounds; start: ``n_vars`` initial values.
    """

    name: str
    build: Callable[[PlaneSymbols, ca.SX], ca.SX]
    weight: float = 1.0
    n_params: int = 0
    default_params: tuple[float, ...] = ()
    n_vars: int = 0
    lower: tuple[float, ...] = ()
    upper: tuple[float, ...] = ()
    start: tuple[float, ...] = ()


@dataclass(frozen=True)
class PlaneDesign:
    """One start of the plane NLP and the design it reached.

    Attributes:
        start: start index (with the seed, it reproduces the initial guess).
        success: IPOPT converged (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
        status: IPOPT's return status.
        normal: ``(3,)`` unit plane normal in the wrist frame, thumb side to index side.
        point: ``(3,)`` plane point in the wrist frame [m] (the primary pads' midpoint projected).
        q: ``(nq_fingers,)`` finger joints [rad], the hand's ``joint_names`` order.
        energies: unweighted ``att``, ``rep`` (true indicator), ``mani``, extra terms, and the
            weighted ``total`` used for ranking.
        energies_smooth: ``att`` and ``rep`` as IPOPT minimised them (smoothed).
        pad_clearance: ``(thumb, index)`` signed clearance ``sigma_F phi`` of the primary pads [m]
            (negative: on the wrong side).
        pad_distance: ``(thumb, index)`` distance to the plane of each finger's nearest pad
            candidate [m]: where the finger touches the plane.
        max_crossing: deepest crossing to the wrong side [m] of a hull vertex of the watched shapes
            (grown tips, middle links, other fingers), 0 when none.
        iterations: IPOPT iterations (polish rounds included).
        solve_time: wall time [s].
        polish_rounds: polish rounds run (0: not polished).
        self_penetration: deepest FCL penetration [m] at ``q`` between the thumb/index shapes (tips
            grown by the wall) and the other fingers, and between thumb and index; designs beyond
            ``tol.PENETRATION_MAX`` rank after the others (the plane only separates thumb from index).
        term_vars: values of the extra terms' decision variables (:attr:`PlaneTerm.n_vars`), by term.
    """

    start: int
    success: bool
    status: str
    normal: tuple[float, ...]
    point: tuple[float, ...]
    q: tuple[float, ...]
    energies: dict[str, float]
    energies_smooth: dict[str, float]
    pad_clearance: tuple[float, float]
    pad_distance: tuple[float, float]
    max_crossing: float
    iterations: int
    solve_time: float
    polish_rounds: int = 0
    self_penetration: float = 0.0
    term_vars: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def total(self) -> float:
        """Weighted total energy (``inf`` for a non-finite design)."""
        v = self.energies.get("total", math.inf)
        return v if math.isfinite(v) else math.inf

    def plane_in_frame(self, frame_T_wrist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plane ``(point (3,), normal (3,))`` in another frame, given ``frame_T_wrist`` ``(4, 4)``."""
        T = np.asarray(frame_T_wrist, dtype=float)
        return T[:3, :3] @ np.asarray(self.point) + T[:3, 3], T[:3, :3] @ np.asarray(self.normal)


@dataclass(frozen=True)
class PlaneResult:
    """A multi-start plane design: the ``top_k`` designs by total energy, best first.

    Attributes:
        hand: hand name; ``hand_source``: built-in name or URDF path; ``joint_names``: ``q`` order.
        seed: seed of the starts; ``inits``: number of starts.
        settings: the :class:`PlaneSettings` and weights used.
        designs: the best designs (converged first, then by total energy).
        n_success: starts IPOPT converged on.
        totals: ``(inits,)`` total energy of every start, sorted (``inf`` for failed evaluations).
        wall_time: wall time of the multi-start [s]; ``workers``: processes used.
        version: p2popt version.
    """

    hand: str
    hand_source: str
    joint_names: tuple[str, ...]
    seed: int
    inits: int
    settings: dict
    designs: tuple[PlaneDesign, ...]
    n_success: int
    totals: tuple[float, ...]
    wall_time: float
    workers: int
    version: str
    extra: dict = field(default_factory=dict)

    @property
    def best(self) -> PlaneDesign:
        """The best design (raises :class:`~p2popt.errors.NoSolutionError` when no start converged)."""
        from p2popt.errors import NoSolutionError

        if not self.designs or not self.designs[0].success:
            raise NoSolutionError(
                f"no plane design converged in {self.inits} starts; try more --inits, or check that the "
                "thumb and index can reach each other (hand configuration, joint limits)"
            )
        return self.designs[0]

    def normals_spread(self, k: int = 10) -> float:
        """Largest angle [rad] between the normals of the best ``k`` converged designs."""
        ns = np.array([d.normal for d in self.designs if d.success][:k])
        if len(ns) < 2:
            return 0.0
        return float(np.arccos(np.clip(ns @ ns.T, -1.0, 1.0)).max())


def rank_design(d: PlaneDesign) -> tuple:
    """Ranking key: converged first, then designs without self-penetration, then by total energy."""
    return (not d.success, d.self_penetration > tol.PENETRATION_MAX, d.total, d.start)
