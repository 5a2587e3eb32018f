"""Settings and records of the approach trajectory (:mod:`p2popt.problems.approach`): the settings,
the tracked points and the result.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from p2popt import tol
from p2popt.errors import BadInputError
from p2popt.problems.settings import (
    Margins,
    SolverOptions,
    TrustRegion,
    check_bool,
    check_choice,
    check_int,
    check_number,
)
from p2popt.results import Trajectory

__all__ = [
    "APPROACH_IPOPT",
    "APPROACH_SOLVER",
    "HOPELESS",
    "NLP_FRACTION",
    "PHASES",
    "ApproachResult",
    "ApproachSettings",
    "TrackedPoint",
]

#: The NLP bounds lateral deviations by this fraction of ``lateral_max``, so that the solver's
#: constraint tolerance never turns an active bound into a failed check.
NLP_FRACTION = 0.9
#: A mode still this many tolerances off its lines after ``hopeless_after`` rounds is given up.
HOPELESS = 4.0
#: Phase names, in order.
PHASES = ("open", "pregrasp", "grasp", "squeeze")


#: IPOPT settings of the approach NLP (constraint tolerances 0.1 um / 10 um): the reference path.
APPROACH_IPOPT = SolverOptions(
    # 80 per round (150 before: those iterations went to rounds that crawl and fail anyway)
    max_iter=80, tol=1e-6, acceptable_tol=1e-4, acceptable_iter=5, constr_viol_tol=1e-7,
    acceptable_constr_viol_tol=1e-5,
)
#: The approach NLP's default solver: the dense SQP (:mod:`p2popt.problems.sqp`) with the Gauss-Newton
#: model of the least-squares objective made positive definite by a diagonal shift (``sqp_projection``),
#: at most 15 iterations per round, a round also ending once the merit moved by less than 1e-3 of itself in
#: two iterations; same tolerances as :data:`APPROACH_IPOPT`.
APPROACH_SOLVER = replace(
    APPROACH_IPOPT, solver="sqp", sqp_hessian="gauss-newton", sqp_projection="shift", sqp_max_iter=15,
    stall_tol=1e-3, stall_iter=2,
)


@dataclass(frozen=True)
class ApproachSettings:
    """Settings of the approach trajectory (lengths in metres, times in seconds), checked field by field.

    Attributes:
        opening: total opening at the pre-grasp: each tracked point retreats ``opening / 2``.
        squeeze: total squeeze: each tracked point goes ``squeeze / 2`` past the object surface.
        squeeze_slack: extra penetration allowed for the tip shapes at squeeze knots, in the NLP
            and the check, over ``squeeze / 2``.
        lateral_max: largest lateral deviation from the lines (hard constraint and check).
        lateral_hard: constrain the lateral deviation (precision grasps); otherwise it is only a
            cost and reported (power grasps, whose two-joint fingers cannot follow any 3-D line).
        along_tol: tolerance of the along-line coordinate around its schedule (at most a quarter of
            the schedule's step between neighbouring knots).
        n_transfer: knots from the open posture to the pre-grasp (the last is the pre-grasp).
        n_approach: knots from the pre-grasp to the grasp (the last is the grasp).
        n_squeeze: knots of the squeeze.
        t_transfer: duration of the transfer phase (lengthened when the velocity limits need it).
        t_approach: duration of the approach phase.
        t_squeeze: duration of the squeeze.
        speed_fraction: the initial guess uses at most this fraction of the velocity limits when the
            phase durations are chosen.
        step: integration step of the pseudo-inverse motion along the line.
        damping: ``lambda`` of the damped pseudo-inverse [m].
        rounds: maximum witness-refresh rounds.
        hopeless_after: rounds after which a mode still ``HOPELESS`` tolerances off its lines stops.
        wrist: ``fixed`` (the wrist stays at the grasp pose), ``free`` (it moves with the fingers,
            penalised) or ``auto`` (fixed when the fixed-wrist line motion works, else free).
        wrist_length: wrist translations are divided by this in the smoothness and ``w_wrist``
            terms, so 1 radian of a joint weighs like ``wrist_length`` of wrist travel [m].
        w_wrist: weight of the wrist's deviation from the grasp pose (scaled as above).
        w_smooth: weight of the joint path length term [1/rad^2].
        w_acc: weight of the joint acceleration (second difference) term.
        w_lateral: weight of the squared lateral deviation [1/mm^2].
        w_open: weight pulling knot 0 to the open posture (when that posture collides).
        penetration_max: validity bound of every knot's FCL penetration (object, table, self).
        solver: NLP solver options: :data:`APPROACH_SOLVER` (the SQP), or :data:`APPROACH_IPOPT`
            (the IPOPT reference).
        fallback: solver options of a second attempt when the first solver's trajectory fails a
            check, e.g. :data:`APPROACH_IPOPT` (the SQP's failures solved again by IPOPT: a success
            rate at least IPOPT's alone, at IPOPT's cost on every failure); ``None`` (default), or
            the same solver as ``solver``: no second attempt.
        trust: per-round trust region.
        margins: lower bounds of the linearised distances.
    """

    opening: float = 15e-3
    squeeze: float = 0.8e-3
    squeeze_slack: float = 0.1e-3
    lateral_max: float = 0.5e-3
    lateral_hard: bool = True
    along_tol: float = 0.02e-3
    n_transfer: int = 4
    n_approach: int = 4
    n_squeeze: int = 3
    t_transfer: float = 1.0
    t_approach: float = 0.6
    t_squeeze: float = 0.3
    speed_fraction: float = 0.5
    step: float = 0.25e-3
    damping: float = 1e-3
    rounds: int = 6
    hopeless_after: int = 4
    wrist: str = "auto"
    wrist_length: float = 0.05
    w_wrist: float = 1.0
    w_smooth: float = 1.0
    w_acc: float = 1.0
    w_lateral: float = 1e-2
    w_open: float = 10.0
    penetration_max: float = tol.PENETRATION_MAX
    solver: SolverOptions = APPROACH_SOLVER
    fallback: SolverOptions | None = None
    trust: TrustRegion = TrustRegion(translation=5e-3, rotation=0.1, joint=0.3)
    margins: Margins = Margins(object=0.0, table=0.0, self_collision=0.0, activation=0.02)

    def __post_init__(self) -> None:
        o = "ApproachSettings"
        check_number(o, "opening", self.opening, 0.0, 0.2, low_open=True, unit="m")
        check_number(o, "squeeze", self.squeeze, 0.0, 0.02, low_open=True, unit="m")
        check_number(o, "squeeze_slack", self.squeeze_slack, 0.0, 0.01, unit="m")
        check_number(o, "lateral_max", self.lateral_max, 0.0, 0.05, low_open=True, unit="m")
        check_bool(o, "lateral_hard", self.lateral_hard)
        check_number(o, "along_tol", self.along_tol, 0.0, 0.01, low_open=True, unit="m")
        for name in ("n_transfer", "n_approach", "n_squeeze"):
            check_int(o, name, getattr(self, name), 1)
        for name in ("t_transfer", "t_approach", "t_squeeze"):
            check_number(o, name, getattr(self, name), 0.0, 600.0, low_open=True, unit="s")
        check_number(o, "speed_fraction", self.speed_fraction, 0.0, 1.0, low_open=True)
        check_number(o, "step", self.step, 0.0, 0.01, low_open=True, unit="m")
        check_number(o, "damping", self.damping, 0.0, 1.0, unit="m")
        check_int(o, "rounds", self.rounds, 1)
        check_int(o, "hopeless_after", self.hopeless_after, 1)
        check_choice(o, "wrist", self.wrist, ("auto", "fixed", "free"))
        check_number(o, "wrist_length", self.wrist_length, 0.0, 10.0, low_open=True, unit="m")
        for name in ("w_wrist", "w_smooth", "w_acc", "w_lateral", "w_open"):
            check_number(o, name, getattr(self, name), 0.0)
        check_number(o, "penetration_max", self.penetration_max, 0.0, 0.01, unit="m")
        if self.fallback is not None and not isinstance(self.fallback, SolverOptions):
            raise BadInputError(f"{o}.fallback must be a SolverOptions or None, got {self.fallback!r}")
        for name, kind in (("solver", SolverOptions), ("trust", TrustRegion), ("margins", Margins)):
            if not isinstance(getattr(self, name), kind):
                raise BadInputError(f"{o}.{name} must be a {kind.__name__}, got {getattr(self, name)!r}")

    def check(self) -> None:
        """Re-run the field checks (they already ran at construction)."""
        self.__post_init__()

    @property
    def n_knots(self) -> int:
        """Total number of knots ``T``."""
        return 1 + self.n_transfer + self.n_approach + self.n_squeeze

    @property
    def grasp_knot(self) -> int:
        """Index of the grasp knot."""
        return self.n_transfer + self.n_approach

    def phases(self) -> tuple[str, ...]:
        """Phase of every knot, ``(T,)``."""
        return (
            ("open",) + ("pregrasp",) * self.n_transfer + ("grasp",) * self.n_approach + ("squeeze",) * self.n_squeeze
        )


@dataclass(frozen=True)
class TrackedPoint:
    """A finger point that moves along a line through its grasp position.

    Attributes:
        finger: finger name.
        point_tip: ``(3,)`` the point in the finger's tip frame [m] (centroid of the used pads).
        anchor: ``(3,)`` its world position at the grasp [m].
        direction: ``(3,)`` unit world retreat direction (away from the object).
        s_pregrasp: along-line coordinate at the pre-grasp [m], > 0.
        s_squeeze: along-line coordinate at the end of the squeeze [m], < 0.
    """

    finger: str
    point_tip: np.ndarray
    anchor: np.ndarray
    direction: np.ndarray
    s_pregrasp: float
    s_squeeze: float


@dataclass(frozen=True)
class ApproachResult:
    """An approach trajectory and its checks.

    Attributes:
        success: every check passed (``reason`` lists the failed ones otherwise).
        status: the NLP solver's status of the kept round.
        reason: failed checks, ``"; "``-separated.
        trajectory: the trajectory (also when a check failed: it is the solver's last iterate).
        initial: the pseudo-inverse initial guess as a trajectory.
        max_lateral: largest lateral deviation over the line knots [m].
        max_along_error: largest along-line schedule error [m].
        penetration: deepest FCL penetration over the knots [m] by body: ``object``, ``table``,
            ``self``, and ``object_squeeze`` (squeeze knots only; ``object`` excludes them).
        max_speed_ratio: largest ``|dq/dt| / v_max`` over joints and segments.
        monotone: every tracked point's along-line coordinate decreases strictly from the
            pre-grasp to the end of the squeeze.
        max_wrist_shift: largest distance of the wrist from its grasp position [m].
        wrist: ``fixed`` or ``free``: how the returned trajectory was solved.
        tracked: the tracked points.
        solve_time: wall time [s]; ``iterations``: NLP iterations; ``rounds``: rounds used (both
            over every attempt).
        solver: the NLP solver of the returned trajectory (``sqp``, or ``ipopt`` when the fallback
            produced it); empty when nothing was solved.
    """

    success: bool
    status: str
    reason: str
    trajectory: Trajectory
    initial: Trajectory
    max_lateral: float
    max_along_error: float
    penetration: dict
    max_speed_ratio: float
    monotone: bool
    max_wrist_shift: float
    wrist: str
    tracked: tuple[TrackedPoint, ...]
    solve_time: float
    iterations: int
    rounds: int
    solver: str = ""

    def summary(self) -> dict:
        """JSON-friendly figures (no arrays)."""
        return {
            "success": self.success,
            "status": self.status,
            "reason": self.reason,
            "max_lateral": self.max_lateral,
            "max_along_error": self.max_along_error,
            "penetration": dict(self.penetration),
            "max_speed_ratio": self.max_speed_ratio,
            "monotone": self.monotone,
            "max_wrist_shift": self.max_wrist_shift,
            "wrist": self.wrist,
            "solve_time": self.solve_time,
            "iterations": self.iterations,
            "rounds": self.rounds,
            "solver": self.solver,
        }
