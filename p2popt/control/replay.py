"""Replay a keypoint sequence through a :class:`~p2popt.control.TeleopController`, summarise it, and
optionally show it live in meshcat (imported only when asked for, so replay runs headless).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from p2popt.control.controller import Fault, Mode, TeleopController
from p2popt.control.sequence import KeypointSequence
from p2popt.errors import BadInputError

__all__ = ["ReplayResult", "replay", "show_replay"]

REPLAY_FORMAT = "p2popt.teleop_replay/1"


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """Commands and diagnostics of a replay, one row per tick.

    Attributes:
        hand: hand name; ``joint_names``: order of ``q``.
        t: ``(T,)`` time stamps [s].
        q: ``(T, nq_fingers)`` commands [rad].
        mode: ``(T,)`` :class:`Mode` values after each tick.
        fault: ``(T,)`` :class:`Fault` values of each tick (0 when it ran normally).
        operator_distance: ``(T,)`` operator thumb-index distance used [m] (NaN on faulted ticks).
        target_opening: ``(T,)`` pinch opening ``s`` [m] (NaN in retarget mode).
        tip_distance: ``(T,)`` commanded thumb-index pinch-point distance [m].
        tick_time: ``(T,)`` wall time of each ``step`` call [s].
        velocity_step: ``(nq_fingers,)`` per-tick joint change limit [rad].
        lower: ``(nq_fingers,)`` lower joint limits [rad]; ``upper``: upper limits.
    """

    hand: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    mode: np.ndarray
    fault: np.ndarray
    operator_distance: np.ndarray
    target_opening: np.ndarray
    tip_distance: np.ndarray
    tick_time: np.ndarray
    velocity_step: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def summary(self) -> dict:
        """Figures of the replay: tick counts, mode switches, faults, latency, limit margins."""
        pinch = self.mode == Mode.PINCH
        us = self.tick_time * 1e6
        dq = np.abs(np.diff(self.q, axis=0))
        ratio = float((dq / self.velocity_step).max()) if len(self.q) > 1 else 0.0
        outside = float(max((self.lower - self.q).max(), (self.q - self.upper).max(), 0.0))
        track = np.abs(self.tip_distance - self.target_opening)[pinch]

        def stats(sel: np.ndarray) -> tuple[float, float]:
            if not sel.any():
                return (float("nan"), float("nan"))
            return (float(np.median(us[sel])), float(np.percentile(us[sel], 99)))

        return {
            "hand": self.hand,
            "ticks": int(len(self.t)),
            "pinch_ticks": int(pinch.sum()),
            "mode_switches": int(np.count_nonzero(np.diff(self.mode))),
            "fault_ticks": int(np.count_nonzero(self.fault)),
            "pinch_tick_us": stats(pinch & (self.fault == 0)),
            "retarget_tick_us": stats(~pinch & (self.fault == 0)),
            "max_step_over_limit": ratio,
            "max_outside_limits": outside,
            "pinch_tracking_error_median": float(np.median(track)) if track.size else float("nan"),
        }

    def summary_lines(self) -> list[str]:
        """Human-readable summary, one line per figure."""
        s = self.summary()
        lines = [
            f"hand: {s['hand']}, {s['ticks']} ticks, {s['pinch_ticks']} in pinch mode, "
            f"{s['mode_switches']} mode switches, {s['fault_ticks']} faulted ticks",
            "pinch tick: median {:.1f} us, p99 {:.1f} us".format(*s["pinch_tick_us"]),
            "retarget tick: median {:.1f} us, p99 {:.1f} us".format(*s["retarget_tick_us"]),
            f"largest per-tick joint change: {s['max_step_over_limit']:.3f} x the velocity limit; "
            f"largest excursion outside the joint limits: {s['max_outside_limits']:.1e} rad",
            f"pinch opening tracking error (median): {s['pinch_tracking_error_median'] * 1e3:.2f} mm",
        ]
        faults = self.fault[self.fault != 0]
        if faults.size:
            kinds = sorted({Fault(int(f)).name or str(int(f)) for f in faults})
            lines.append(f"faults: {', '.join(kinds)}")
        return lines

    def save(self, path: str | os.PathLike) -> Path:
        """Write the replay as ``.npz`` (format ``p2popt.teleop_replay/1``, arrays as named here)."""
        path = Path(path)
        np.savez_compressed(
            path,
            format=np.array(REPLAY_FORMAT),
            hand=np.array(self.hand),
            joint_names=np.array(self.joint_names),
            t=self.t,
            q=self.q,
            mode=self.mode,
            fault=self.fault,
            operator_distance=self.operator_distance,
            target_opening=self.target_opening,
            tip_distance=self.tip_distance,
            tick_time=self.tick_time,
        )
        return path


def replay(
    controller: TeleopController,
    sequence: KeypointSequence,
    q0: np.ndarray | None = None,
    measurement: str = "keypoints",
) -> ReplayResult:
    """Run every frame of a sequence through the controller, the robot following exactly.

    Args:
        controller: the controller (it is reset first).
        sequence: the keypoint sequence.
        q0: initial finger joints [rad]; default the hand's ``open`` posture.
        measurement: ``keypoints`` (default) or ``distance`` (feed only the thumb-index distance).

    Returns:
        A :class:`ReplayResult`; ``q_current`` of each tick is the previous command.
    """
    if measurement not in ("keypoints", "distance"):
        raise BadInputError(f"measurement must be 'keypoints' or 'distance', not {measurement!r}")
    hand = controller.hand
    n_t = len(sequence)
    q = np.array(hand.posture("open") if q0 is None else q0, dtype=float)
    controller.reset()
    out_q = np.zeros((n_t, hand.nq_fingers))
    mode = np.zeros(n_t, dtype=np.int8)
    fault = np.zeros(n_t, dtype=np.int16)
    dist = np.full(n_t, np.nan)
    opening = np.full(n_t, np.nan)
    tick = np.zeros(n_t)
    frames = sequence.keypoints if measurement == "keypoints" else sequence.thumb_index_distance()
    clock = time.perf_counter
    cmd = np.zeros(hand.nq_fingers)
    for k in range(n_t):
        m = frames[k]
        t0 = clock()
        controller.step(m, q, out=cmd)
        tick[k] = clock() - t0
        q[:] = cmd
        out_q[k] = cmd
        mode[k] = controller.mode
        fault[k] = controller.fault
        dist[k] = controller.operator_distance if controller.fault == Fault.NONE else np.nan
        opening[k] = controller.target_opening
    tips = np.array([controller.tip_distance(x) for x in out_q])
    return ReplayResult(
        hand=hand.name,
        joint_names=tuple(hand.joint_names),
        t=sequence.t.copy(),
        q=out_q,
        mode=mode,
        fault=fault,
        operator_distance=dist,
        target_opening=opening,
        tip_distance=tips,
        tick_time=tick,
        velocity_step=controller.velocity_step.copy(),
        lower=controller.lower.copy(),
        upper=controller.upper.copy(),
    )


def show_replay(
    controller: TeleopController,
    sequence: KeypointSequence,
    result: ReplayResult,
    speed: float = 1.0,
    fps: float = 30.0,
    viewer=None,
    log=print,
):
    """Animate a replay in meshcat (:class:`p2popt.viz.GraspViewer`): the hand's collision shapes at
    the commanded joints and the operator keypoints as the retargeting sees them (mapped into the robot
    wrist frame, drawn 0.2 m beside the hand).

    Args:
        controller: the controller used for the replay (for the keypoint mapping).
        sequence: the replayed sequence.
        result: the replay.
        speed: playback speed (1 = real time; 0 = as fast as possible).
        fps: frames drawn per second of sequence time.
        viewer: a :class:`~p2popt.viz.GraspViewer` to draw into; default start one (its URL is logged).
        log: where to write the viewer URL.

    Returns:
        The viewer (``close()`` stops the server it started).
    """
    import trimesh

    from p2popt.viz import GraspViewer

    hand = controller.hand
    own = viewer is None
    viewer = viewer or GraspViewer()
    try:
        log(f"meshcat viewer: {viewer.url}")
        viewer.add_hand(hand, np.eye(4), result.q[0], name="robot")
        ball = trimesh.creation.icosphere(subdivisions=1, radius=0.004)
        for j in range(21):
            viewer.add_mesh(f"operator/{j}", ball, (0.2, 0.4, 0.8))
        beside = np.array([0.0, 0.2, 0.0])
        finite = [k for k in range(len(sequence)) if np.all(np.isfinite(sequence.keypoints[k]))]
        frame_pts = [np.array(list(controller.fingertips(result.q[0]).values()))]
        if finite:
            frame_pts.append(controller.operator_in_wrist(sequence.keypoints[finite[0]]) + beside)
        viewer.frame(points=np.vstack(frame_pts), margin=1.3)
        step = max(1, int(round((1.0 / max(sequence.dt, 1e-6)) / fps)))
        t_start = time.perf_counter()
        T = np.eye(4)
        for k in range(0, len(sequence), step):
            viewer.set_hand(np.eye(4), result.q[k], name="robot")
            kp = sequence.keypoints[k]
            if np.all(np.isfinite(kp)):
                pts = controller.operator_in_wrist(kp) + beside
                for j in range(21):
                    T[:3, 3] = pts[j]
                    viewer.root[f"operator/{j}"].set_transform(T)
            if speed > 0:
                wait = (sequence.t[k] - sequence.t[0]) / speed - (time.perf_counter() - t_start)
                if wait > 0:
                    time.sleep(wait)
    except BaseException:
        if own:
            viewer.close()
        raise
    return viewer


def replay_file(
    file: str | os.PathLike,
    hand: str = "xhand",
    hand_config: str | os.PathLike | None = None,
    pinch_result: str | os.PathLike | None = None,
    show: bool = False,
    out: str | os.PathLike | None = None,
    measurement: str = "keypoints",
    speed: float = 1.0,
    log=print,
) -> ReplayResult:
    """Load a hand and a keypoint file, replay it, print the summary, optionally save/show it.

    This is what ``p2popt teleop replay`` and ``examples/teleop_replay.py`` run.

    Args:
        file: ``p2popt.keypoints/1`` ``.npz`` file.
        hand: built-in hand name or URDF path.
        hand_config: YAML hand configuration (with a URDF path).
        pinch_result: ``solve precise`` result JSON giving the pinch posture and direction (default:
            the hand's ``pinch`` posture).
        show: animate in meshcat afterwards.
        out: write the replay ``.npz`` here.
        measurement: ``keypoints`` or ``distance``.
        speed: meshcat playback speed.
        log: line printer.
    """
    from p2popt.control.pinch import pinch_config_from_result
    from p2popt.control.sequence import load_sequence
    from p2popt.hands import load_hand

    seq = load_sequence(file)
    h = load_hand(hand, hand_config)
    pinch = pinch_config_from_result(h, pinch_result) if pinch_result else None
    ctrl = TeleopController(h, pinch)
    log(
        f"controller: {h.name}, pinch from {ctrl.pinch.source}, openings "
        f"{ctrl.s_min * 1e3:.0f}-{ctrl.s_max * 1e3:.0f} mm, d adjusted by "
        f"{np.degrees(ctrl.path.direction_change):.1f} deg; {len(seq)} frames from {seq.source}"
    )
    result = replay(ctrl, seq, measurement=measurement)
    for line in result.summary_lines():
        log(line)
    if out:
        log(f"wrote {result.save(out)}")
    if show:
        with show_replay(ctrl, seq, result, speed=speed, log=log):
            log("playback finished; closing the viewer")
    return result
