r"""Grasps of a hand on an arm: the arm joints are decision variables, the wrist is the arm's kinematics.

:class:`ArmGraspProblem` wraps a registered grasp problem (``precise`` or ``power``) twice, both built
once:

* on the free hand, which gives each start a grasp with a floating wrist (the problem's own starts and
  rounds);
* on the mounted hand (:func:`p2popt.arms.mount_hand`, a :class:`~p2popt.hands.model.Hand` whose root is
  the arm base and whose first joints are the arm's), where the same NLP has the variables
  ``x = [q_arm (7), hand joints]`` (the root pose is fixed), the wrist pose is
  ``world_T_base * base_T_flange(q_arm) * flange_T_wrist``, the arm joints are bounded by their limits
  and FCL witness rows keep the arm's capsules off the table (``z = 0``), off the object and off the
  hand (the non-penetration rows of :mod:`p2popt.problems.witness`, refreshed between rounds).

Each start solves the free hand first, turns its wrist pose into arm joints by inverse kinematics
(:meth:`~p2popt.arms.ArmHand.ik`; the nearest reachable pose when it is out of reach) and re-solves
the mounted problem from there. The record is the hand's view (the wrist pose from the arm's FK, the
hand joints) plus ``Grasp.arm``: the arm joints and the arm's own FCL penetrations.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from p2popt import tol
from p2popt.arms import ArmHand
from p2popt.collision import CollisionWorld
from p2popt.errors import BadInputError
from p2popt.objects import GraspObject
from p2popt.problems import get_problem
from p2popt.problems.core import Evaluation
from p2popt.problems.starts import failure_summary, solve_starts
from p2popt.results import Grasp, SolveResult, quat_wxyz_from_matrix

__all__ = ["ArmGraspProblem", "arm_penetration"]


def arm_penetration(world: CollisionWorld, arm_shapes: list[int]) -> dict[str, float]:
    """Deepest penetration [m, >= 0] of the arm's shapes into the table, the object and the hand (the
    world must be at the configuration).
    """
    out = {"penetration_table": 0.0, "penetration_object": 0.0, "penetration_hand": 0.0}
    for w in world.witnesses(shapes=arm_shapes, activation=0.0):
        key = (
            "penetration_object"
            if w.other.startswith("object")
            else ("penetration_table" if w.other == "table" else "penetration_hand")
        )
        out[key] = max(out[key], -w.distance)
    return out


class ArmGraspProblem:
    """A grasp problem of a hand on an arm (module docstring), built once.

    Args:
        problem: ``precise`` or ``power``.
        arm_hand: the mounted hand (its base pose included).
        obj: the object; it rests on the table (the table is in the collision world).
        settings: the problem's settings (its settings class).
    """

    def __init__(self, problem: str, arm_hand: ArmHand, obj: GraspObject, settings=None) -> None:
        spec = get_problem(problem, kind="grasp")
        if not obj.on_table:
            raise BadInputError("a grasp with an arm needs the object on the table (--table)")
        self.name = spec.name
        self.spec = spec
        self.arm_hand = arm_hand
        self.hand = arm_hand.hand
        self.obj = obj
        self.table = True
        self.settings = settings if settings is not None else spec.settings_class()()
        self.free = spec.build(arm_hand.hand, obj, settings=self.settings)
        self.mounted = spec.build(arm_hand.robot, obj, settings=self.settings)
        robot = arm_hand.robot
        self.arm_shapes = robot.shapes_of(["arm"])
        arm_set = set(self.arm_shapes)
        world = getattr(self.mounted, "check_world", None) or self.mounted.world
        pairs = [p for p in world.self_pairs if p[0] in arm_set or p[1] in arm_set]
        pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
        self.arm_world = CollisionWorld(robot, pieces, table=True, self_pairs=pairs)

    # ------------------------------------------------------------------ solving
    def _mounted_guess(self, start: int, seed: int, q_arm: np.ndarray, q_hand: np.ndarray):
        guess = self.free.initial_guess(start, seed)
        q = np.concatenate([q_arm, q_hand])
        return replace(guess, world_T_wrist=self.arm_hand.world_T_base.copy(), q=q)

    def arm_figures(self, q: np.ndarray) -> dict[str, float]:
        """The arm's FCL penetrations [m] at combined joints ``q`` ``(19,)``."""
        self.arm_world.set_frame_poses(self.arm_hand.frame_poses(q))
        return arm_penetration(self.arm_world, self.arm_shapes)

    def solve_start(self, start: int, seed: int = 0) -> Grasp:
        """Solve one start: free hand, inverse kinematics, mounted problem (module docstring)."""
        t0 = time.perf_counter()
        ah = self.arm_hand
        g = self.free.solve_start(start, seed)
        if not g.valid:
            q_arm, _, _ = ah.ik(g.world_T_wrist)
            return replace(
                g,
                solve_time=time.perf_counter() - t0,
                arm={"q": [float(v) for v in q_arm], "stage": "free hand"},
            )
        q_arm, pe, re = ah.ik(g.world_T_wrist)
        guess = self._mounted_guess(start, seed, q_arm, np.asarray(g.q))
        gm = self.mounted.solve_start(start, seed, guess=guess)
        q_arm, q_hand = ah.split(np.asarray(gm.q))
        W = ah.wrist_pose(q_arm)
        figures = self.arm_figures(np.asarray(gm.q))
        reason = gm.reason
        worst = max(figures.values())
        valid = gm.valid
        if worst > tol.PENETRATION_MAX:
            valid = False
            if "arm" not in reason:
                parts = [f"{k.split('_')[1]} {v * 1e3:.2f} mm" for k, v in figures.items() if v > tol.PENETRATION_MAX]
                reason = "; ".join(x for x in (reason, "arm penetration (" + ", ".join(parts) + ")") if x)
        return Grasp(
            start=start,
            valid=valid,
            reason=reason,
            solver_success=gm.solver_success,
            status=gm.status,
            wrist_position=tuple(float(v) for v in W[:3, 3]),
            wrist_quaternion_wxyz=tuple(float(v) for v in quat_wxyz_from_matrix(W[:3, :3])),
            q=tuple(float(v) for v in q_hand),
            contacts=gm.contacts,
            metrics=gm.metrics,
            solve_time=time.perf_counter() - t0,
            iterations=g.iterations + gm.iterations,
            rounds=g.rounds + gm.rounds,
            arm={
                "q": [float(v) for v in q_arm],
                "stage": "arm",
                "ik_start_error": {"position": pe, "rotation": re},
                **figures,
            },
        )

    def evaluate(self, q: np.ndarray) -> Evaluation:
        """The arm's FCL check at combined joints ``q``: valid when no arm penetration exceeds 0.5 mm."""
        figures = self.arm_figures(q)
        bad = [f"{k} {v * 1e3:.2f} mm" for k, v in figures.items() if v > tol.PENETRATION_MAX]
        return Evaluation(not bad, tuple(bad), figures=figures)

    def solve(
        self, starts: int = 16, seed: int = 0, progress: Callable[[int, Grasp], None] | None = None
    ) -> SolveResult:
        """Solve ``starts`` starts; the result's ``extra["arm"]`` records the arm, base pose and mount."""

        def rank(g: Grasp) -> tuple:
            e = g.metrics.e_precise
            return (not g.valid, e if np.isfinite(e) else np.inf, g.start)

        result = solve_starts(self, starts, seed, rank, progress)
        result = replace(result, extra={**result.extra, "arm": self.arm_hand.describe()})
        if not result.success:
            result = replace(result, reason=self.diagnose(result))
        return result

    def diagnose(self, result: SolveResult) -> str:
        """Why no start gave a valid grasp: out of reach, only through the table, or the hand's reasons."""
        ah = self.arm_hand
        far = ah.unreachable(np.asarray(self.obj.mesh.vertices))
        if far:
            return far
        n = len(result.grasps)
        mounted = [g for g in result.grasps if g.arm and g.arm.get("stage") == "arm"]
        table = [g.arm["penetration_table"] for g in mounted]
        msg = f"no valid grasp in {n} starts ({failure_summary(result.grasps, n)})"
        if mounted and min(table) > tol.PENETRATION_MAX:
            d = ah.shoulder_distance(np.asarray(self.obj.mesh.vertices))
            msg = (
                f"object reachable only through the table: every grasp of the {len(mounted)} starts whose hand "
                f"grasp the {ah.arm.name} carried puts the arm at least {min(table) * 1e3:.1f} mm into the "
                f"table (object {d:.3f} m from the shoulder, reach {ah.arm.reach:.2f} m); " + msg
            )
        return msg
