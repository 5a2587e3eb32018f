"""The schedule half of the approach NLP (:mod:`p2popt.problems.approach`): along-line targets, the
pseudo-inverse initial guess, knot times from the velocity limits, and the squeeze aimed with FCL.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from p2popt.problems.approach_settings import NLP_FRACTION, TrackedPoint
from p2popt.problems.lines import SQUEEZE_FLOOR, parallel_motion

__all__ = ["ApproachSchedule"]


class ApproachSchedule:
    """Schedule, initial guess, times and squeeze targets of :class:`~p2popt.problems.approach.ApproachProblem`
    (it provides ``hand``, ``settings``, ``world``, ``kin``, ``var_idx``, ``moving_fingers``,
    ``v_max``, ``squeeze_limit`` and the tip shapes).
    """

    def schedule(self, tracked: Sequence[TrackedPoint]) -> np.ndarray:
        """Along-line targets ``(n_tracked, T)`` [m] (zero before the pre-grasp knot)."""
        s = self.settings
        out = np.zeros((len(tracked), s.n_knots))
        g = s.grasp_knot
        for j, tp in enumerate(tracked):
            out[j, s.n_transfer] = tp.s_pregrasp
            for m in range(1, s.n_approach + 1):
                out[j, s.n_transfer + m] = tp.s_pregrasp * (1 - m / s.n_approach)
            for m in range(1, s.n_squeeze + 1):
                out[j, g + m] = tp.s_squeeze * m / s.n_squeeze
        return out

    def initial_guess(
        self, world_T_wrist: np.ndarray, q_grasp: np.ndarray, tracked: Sequence[TrackedPoint], q_open: np.ndarray
    ) -> np.ndarray:
        """Pseudo-inverse guess ``(T, nq_fingers)`` with the wrist fixed: open -> (joint
        interpolation) -> pre-grasp -> (line motion) -> grasp -> (line motion) -> squeeze.
        """
        s = self.settings
        sched = self.schedule(tracked)
        g = s.grasp_knot
        out = np.repeat(np.asarray(q_grasp, dtype=float)[None, :], s.n_knots, axis=0)
        back = sched[:, s.n_transfer : g][:, ::-1].T  # from the grasp back to the pre-grasp
        q_back = parallel_motion(self.kin, world_T_wrist, q_grasp, tracked, back, s.step, s.damping)
        out[s.n_transfer : g] = q_back[::-1]
        q_sq = parallel_motion(self.kin, world_T_wrist, q_grasp, tracked, sched[:, g + 1 :].T, s.step, s.damping)
        out[g + 1 :] = q_sq
        out[: s.n_transfer] = self._transfer_guess(world_T_wrist, q_open, out[s.n_transfer])
        return out

    def _transfer_guess(self, world_T_wrist: np.ndarray, q_open: np.ndarray, q_pre: np.ndarray) -> np.ndarray:
        """Knots ``0..n_transfer-1`` ``(n_transfer, nq_fingers)`` from the open posture toward the
        pre-grasp: joint interpolation with all fingers together, the thumb first or the thumb last,
        whichever penetrates least (FCL, summed over the knots).
        """
        s = self.settings
        n = s.n_transfer
        lam = np.arange(n) / n
        thumb = np.isin(self.var_idx, self.hand.thumb.q_indices) if "thumb" in self.moving_fingers else None
        warps = [(lam, lam)]
        if thumb is not None and thumb.any() and not thumb.all():
            early, late = np.minimum(2 * lam, 1.0), np.maximum(2 * lam - 1.0, 0.0)
            warps += [(early, late), (late, early)]  # (thumb, others)
        best, best_pen = None, np.inf
        for lt, lo in warps:
            Q = np.repeat(q_open[None, :], n, axis=0)
            for m in range(n):
                w = np.where(thumb, lt[m], lo[m]) if thumb is not None else lo[m]
                Q[m, self.var_idx] = q_open[self.var_idx] + w * (q_pre - q_open)[self.var_idx]
            pen = 0.0
            for q in Q[1:]:
                self.world.set_configuration(world_T_wrist, q)
                pen += sum(self.world.penetration().values())
            if pen < best_pen - 1e-9:
                best, best_pen = Q, pen
        return best

    def squeeze_targets(
        self, world_T_wrist: np.ndarray, q_grasp: np.ndarray, tracked: Sequence[TrackedPoint]
    ) -> tuple[TrackedPoint, ...]:
        """Re-aim each squeeze so that the finger's tip shapes end ``squeeze / 2`` inside the object.

        With the FCL witness of the deepest tip shape at the grasp (distance ``d0`` [m], unit normal
        ``n`` from the object to the hand), moving the point by ``delta`` along ``-u`` changes the
        distance by ``-delta u^T n`` to first order, so ``s_squeeze = -(d0 + squeeze / 2) / u^T n``
        (``u^T n`` clamped to >= 0.5; at least ``SQUEEZE_FLOOR * squeeze`` in).
        """
        s = self.settings
        out = []
        for tp in tracked:
            w = self._tip_witness(world_T_wrist, q_grasp, tp.finger)
            if w is None:
                out.append(tp)
                continue
            rate = max(float(tp.direction @ w.normal), 0.5)
            delta = max((w.distance + 0.5 * s.squeeze) / rate, SQUEEZE_FLOOR * s.squeeze)
            out.append(replace(tp, s_squeeze=-delta))
        return tuple(out)

    def _squeeze_room(self, T_g: np.ndarray, q_grasp: np.ndarray, tracked: Sequence[TrackedPoint]) -> str:
        """Empty when every tip can squeeze ``SQUEEZE_FLOOR * squeeze`` deeper than at the grasp
        within ``NLP_FRACTION * squeeze_limit`` (first order); else why not.
        """
        s = self.settings
        for tp in tracked:
            w = self._tip_witness(T_g, q_grasp, tp.finger)
            if w is None:
                continue
            rate = max(float(tp.direction @ w.normal), 0.0)
            if -w.distance + rate * SQUEEZE_FLOOR * s.squeeze > NLP_FRACTION * self.squeeze_limit:
                return (
                    f"no room to squeeze: the {tp.finger} tip is already {-w.distance * 1e3:.2f} mm inside "
                    f"the object at the grasp (limit {self.squeeze_limit * 1e3:.2f} mm)"
                )
        return ""

    def _tip_witness(self, world_T_wrist: np.ndarray, q: np.ndarray, finger: str):
        """The deepest (or closest) FCL witness of a finger's tip shapes against the object."""
        fid = self.hand.fingers[finger].tip_frame_id
        shapes = [i for i in self._tip_shapes if self.hand.shapes[i].frame_id == fid]
        self.world.set_configuration(world_T_wrist, q)
        ws = self.world.witnesses(shapes=shapes, table=False, self_collision=False)
        return min(ws, key=lambda w: w.distance) if ws else None

    def _reaim(
        self, tracked: Sequence[TrackedPoint], d_grasp: list, pose_end: np.ndarray, q_end: np.ndarray
    ) -> tuple[TrackedPoint, ...]:
        """Secant correction of the squeeze ends from the tip depths reached at the last knot.

        With ``d0`` the tip distance at the grasp and ``d1`` the one reached at ``|s_squeeze|``, the
        depth grows at ``(d0 - d1) / |s_squeeze|`` per metre; aim again for ``-squeeze / 2``. A point
        whose last knot stayed short of its squeeze end (along-line coordinate ``s_end > s_squeeze +
        along_tol``: the round could not reach it, typically the thumb's and the index's links closing
        on each other past a thin object) is aimed no deeper than ``s_end`` (and at least
        ``SQUEEZE_FLOOR * squeeze`` in), so that the next round's schedule is one it can meet.
        """
        s = self.settings
        _, along, _ = self.line_coordinates([pose_end], np.asarray(q_end, dtype=float)[None, :], tracked)
        out = []
        for j, (tp, d0) in enumerate(zip(tracked, d_grasp, strict=True)):
            w = self._tip_witness(pose_end, q_end, tp.finger)
            new = tp
            if not (w is None or d0 is None or abs(w.distance + 0.5 * s.squeeze) < 0.05 * s.squeeze):
                rate = max((d0 - w.distance) / abs(tp.s_squeeze), 0.25)
                delta = max((d0 + 0.5 * s.squeeze) / rate, SQUEEZE_FLOOR * s.squeeze)
                new = replace(tp, s_squeeze=-delta)
            reached = float(along[0, j])
            if reached > tp.s_squeeze + s.along_tol:  # the squeeze end was not reached
                new = replace(new, s_squeeze=min(max(new.s_squeeze, reached), -SQUEEZE_FLOOR * s.squeeze))
            out.append(new)
        return tuple(out)

    def times(self, Q: np.ndarray) -> np.ndarray:
        """Knot times ``(T,)`` [s]: phase durations from the settings, lengthened so that the path
        ``Q`` ``(T, nq_fingers)`` needs at most ``speed_fraction`` of the velocity limits.
        """
        s = self.settings
        spans = [(0, s.n_transfer, s.t_transfer), (s.n_transfer, s.grasp_knot, s.t_approach)]
        spans.append((s.grasp_knot, s.n_knots - 1, s.t_squeeze))
        t = [0.0]
        for a, b, dur in spans:
            dq = np.abs(np.diff(Q[a : b + 1, self.var_idx], axis=0))
            need = np.max(dq / (s.speed_fraction * self.v_max)) if dq.size else 0.0
            dt = max(dur / (b - a), float(need))
            t += [t[-1] + dt * (m + 1) for m in range(b - a)]
        return np.array(t)
