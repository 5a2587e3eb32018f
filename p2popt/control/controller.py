"""Real-time teleoperation controller: vector retargeting with a pinch mode (proxsuite QPs).

(Module length: the settings, the status record and the controller whose tick is one hot path kept
in one class for latency; the compiled kernels, QP and kinematics live in their own modules.)

Every tick, :meth:`TeleopController.step` takes an operator measurement -- 21 keypoints ``(21, 3)``
[m] (MediaPipe/MANO order, see :mod:`p2popt.control.keypoints`) or a scalar thumb-index distance [m]
-- and the robot's finger joints, and returns the next finger joint command ``(nq_fingers,)`` [rad].

Modes (hysteresis on the operator thumb-index distance ``D``):

* **retarget** -- vector retargeting: the robot's wrist -> fingertip and thumb -> fingertip vectors
  match the operator's, scaled and rotated into the robot wrist frame. One Gauss-Newton step per tick::

      min_dq  sum_k ||J_k dq - e_k||^2 + w ||dq - dq_prev||^2 + lambda ||dq||^2

  with ``e_k`` the vector errors and ``J_k`` their Jacobians, all fingers free.
* **pinch** -- entered when ``D < enter_distance`` (and, with keypoints, the other three fingers are
  not curled into a fist: ``fist_extension``), left when ``D > exit_distance``. ``D`` maps
  monotonically to an opening ``s = clip(s_min + gain (D - closed_distance), s_min, s_max)`` and the
  thumb and index pinch points track the :class:`~p2popt.control.pinch.PinchPath` targets
  ``p_t*(s)``, ``p_i*(s)`` (which move along ``∓d``)::

      min_dq  ||J_t dq - v_t||^2 + ||J_i dq - v_i||^2 + w ||dq - dq_prev||^2 + w_p ||q + dq - q_path(s)||^2

  over the thumb and index joints only (the other fingers are held), ``v = p* - p`` clamped to
  ``max_tip_step`` per tick.

Both QPs are box-constrained: ``max(-v_max dt, lower - q) <= dq <= min(v_max dt, upper - q)``. ``dq`` is
the joint change of this tick [rad]; costs are divided by the mean squared Jacobian column norm so the
weights are dimensionless. The QPs are dense problems of fixed size, built once
(:class:`~p2popt.control.qp.BoxQP`), solved exactly by a compiled active-set kernel
(``qp_method="active_set"``, ~5 µs) with persistent proxsuite solvers behind it for a QP the kernel
does not finish; ``qp_method="proxsuite"`` solves every QP with proxsuite, by default started from the
unconstrained minimiser with a tiny proximal parameter (``qp_rho``), measured faster than warm starts
from the previous tick (``pinch_warm_start``, ``retarget_warm_start``).
Jacobians come from Pinocchio on a fixed-base copy of the hand (wrist at the identity; one
``computeJointJacobians`` per tick, the tracked points' Jacobians assembled from it in one compiled
call, :class:`~p2popt.control.fingers.PointSet`, or per frame for hands with mimic joints;
:class:`~p2popt.control.fingers.FingerKinematics`).

The controller integrates on its own last command (``q_current`` seeds the first tick and is checked
every tick). Safety: a malformed, non-finite or out-of-range measurement, an implausible
``q_current`` or a failed QP holds the last command and sets :attr:`TeleopController.fault`; every
command is clipped into the joint limits and lies within ``v_max dt`` of the previous one, so mode
switches are smooth too.

The hot path preallocates its arrays and does its arithmetic in compiled kernels
(:mod:`p2popt.control.kernels`): a tick is one validation kernel, the Pinocchio Jacobian calls, one
kernel building the QP, the proxsuite solve and one integration kernel. The remaining per-tick
allocations are the Jacobian arrays the Pinocchio bindings return.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields

import numpy as np

from p2popt.control import kernels
from p2popt.control.fingers import FingerKinematics
from p2popt.control.keypoints import FINGER_TIPS, N_KEYPOINTS, SyntheticHand, operator_frame
from p2popt.control.pinch import PinchConfig, PinchPath, compute_pinch_path, default_pinch_config
from p2popt.control.qp import ACTIVE_SET_SOLVED, QP_METHODS, BoxQP
from p2popt.errors import BadInputError
from p2popt.hands import Hand

__all__ = ["ControllerSettings", "ControllerStatus", "Fault", "Mode", "TeleopController"]


class Mode(enum.IntEnum):
    """Controller mode."""

    RETARGET = 0
    PINCH = 1


class Fault(enum.IntFlag):
    """Why the last tick held its command (``Fault.NONE`` when it did not)."""

    NONE = 0
    #: measurement is not a scalar or a (21, 3) array of numbers
    MALFORMED_MEASUREMENT = 1
    #: measurement holds NaN or inf
    NON_FINITE_MEASUREMENT = 2
    #: measurement is finite but implausible (coordinates, palm size or distance out of range)
    OUT_OF_RANGE_MEASUREMENT = 4
    #: q_current has the wrong shape, is non-finite or far outside the joint limits
    BAD_STATE = 8
    #: the QP did not solve (the solver's status is in ``status().qp_status``)
    QP_FAILED = 16


# hot-path aliases: module globals are cheaper to look up than enum members and module attributes
_NONE = Fault.NONE
_BAD_STATE = Fault.BAD_STATE
_QP_FAILED = Fault.QP_FAILED
_MALFORMED = Fault.MALFORMED_MEASUREMENT
_NON_FINITE = Fault.NON_FINITE_MEASUREMENT
_OUT_OF_RANGE = Fault.OUT_OF_RANGE_MEASUREMENT
_PINCH, _RETARGET = Mode.PINCH, Mode.RETARGET
_KP_OK, _KP_NON_FINITE = kernels.KP_OK, kernels.KP_NON_FINITE
_F64 = np.dtype(np.float64)
_AS_SOLVED = ACTIVE_SET_SOLVED
_KP_SHAPE = (N_KEYPOINTS, 3)
_state_within = kernels.state_within
_keypoint_distance = kernels.keypoint_distance
_integrate = kernels.integrate
_finger_extension = kernels.finger_extension
_pinch_qp = kernels.pinch_qp
_retarget_qp = kernels.retarget_qp


@dataclass(frozen=True)
class ControllerSettings:
    """Settings of :class:`TeleopController` (SI units).

    Attributes:
        dt: tick period [s].
        velocity_scale: fraction of the hand's joint velocity limits used [-].
        default_velocity_limit: velocity limit of joints whose model has none (0 or non-finite) [rad/s].
        enter_distance: operator thumb-index distance below which pinch mode starts [m].
        exit_distance: distance above which pinch mode ends [m] (> ``enter_distance``).
        fist_extension: with keypoint measurements, pinch mode is not entered while the operator's
            middle, ring and little fingers are curled: mean ``|tip - wrist| / |MCP - wrist|`` of the
            three below this (open hand ~1.9, the shipped power close ~0.8; 0 disables). A fist whose
            thumb tip lands near the index tip is a power grasp, not a pinch.
        closed_distance: operator distance mapped to the smallest robot opening [m].
        pinch_gain: robot opening per operator opening [-] (``s = s_min + gain (D - closed)``).
        min_opening: smallest robot opening used [m] (also clamped to the reachable path).
        max_opening: largest robot opening used [m] (also clamped to the reachable path).
        max_tip_step: largest pinch-point error fed to the pinch QP per tick [m].
        smooth_weight: weight ``w`` of ``||dq - dq_prev||^2`` in retarget mode [-, relative].
        pinch_smooth_weight: the same in pinch mode, kept small: the term acts like joint-space momentum
            and bends the pads off ``±d`` when the opening reverses (0.05 gives ~20 deg transients,
            0.002 keeps them below ~3 deg).
        posture_weight: weight ``w_p`` of ``||q + dq - q_path(s)||^2`` in pinch mode [-, relative].
        damping: weight ``lambda`` of ``||dq||^2`` [-, relative].
        retarget_scale: robot/operator hand size ratio; ``None`` = finger-length ratio of the robot's
            ``open`` posture to an average adult hand.
        pair_weight: weight of the thumb -> finger vectors relative to the wrist -> fingertip ones [-].
        adjust_direction: use the closest direction the pads can follow (see
            :func:`p2popt.control.pinch.feasible_direction`) instead of the configured ``d``.
        max_coordinate: largest accepted |keypoint coordinate| [m].
        palm_length_range: accepted wrist -> middle-MCP distance ``(min, max)`` [m].
        max_distance: largest accepted scalar thumb-index distance [m].
        state_tolerance: how far ``q_current`` may lie outside the joint limits [rad].
        qp_eps_abs: proxsuite absolute tolerance (solutions are clipped into the box anyway).
        pinch_warm_start: warm start the pinch QP from the previous tick's solution instead of the
            unconstrained minimiser (see :class:`~p2popt.control.qp.BoxQP`). Off: with ``qp_rho`` the
            unconstrained start takes 0.2 iterations a tick on average, the warm start 3.6.
        retarget_warm_start: the same for the retarget QP. Off by default: measured on the shipped
            sequence, the unconstrained minimiser is the better start for this 12-16 variable QP
            (Allegro retarget tick median 181 µs vs 297 µs warm-started, and the warm start stalled
            at the iteration cap on 2 of 1200 ticks, which the fallback solver then had to rescue).
        qp_max_iter: proxsuite iteration cap of each QP's solver (its fallback gets 4x).
        qp_rho: proxsuite proximal parameter of the QPs started from the unconstrained minimiser (warm
            started ones keep proxsuite's default 1e-6, which they need to stay accurate).
        qp_method: ``active_set`` (exact compiled active-set solver, proxsuite when it does not finish;
            measured on XHand's retarget QP ~5 µs vs proxsuite's 7-11 iterations, ~100 µs) or
            ``proxsuite`` (every QP by proxsuite; the ``qp_*`` tolerances and warm starts above apply
            to proxsuite only).
    """

    dt: float = 0.01
    velocity_scale: float = 1.0
    default_velocity_limit: float = 3.0
    enter_distance: float = 0.040
    exit_distance: float = 0.060
    fist_extension: float = 1.3
    closed_distance: float = 0.020
    pinch_gain: float = 1.0
    min_opening: float = 0.0
    max_opening: float = 0.08
    max_tip_step: float = 0.005
    smooth_weight: float = 0.05
    pinch_smooth_weight: float = 0.002
    posture_weight: float = 0.01
    damping: float = 1e-3
    retarget_scale: float | None = None
    pair_weight: float = 1.0
    adjust_direction: bool = True
    max_coordinate: float = 5.0
    palm_length_range: tuple[float, float] = (0.03, 0.30)
    max_distance: float = 0.5
    state_tolerance: float = 0.2
    qp_eps_abs: float = 1e-10
    pinch_warm_start: bool = False
    retarget_warm_start: bool = False
    qp_max_iter: int = 50
    qp_rho: float = 1e-12
    qp_method: str = "active_set"

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise BadInputError(f"controller setting {f.name} must be finite, got {v}")
        positive = ("dt", "velocity_scale", "default_velocity_limit", "max_tip_step", "pinch_gain",
                    "max_coordinate", "max_distance", "qp_eps_abs", "qp_rho")
        for name in positive:
            if not getattr(self, name) > 0:
                raise BadInputError(f"controller setting {name} must be > 0, got {getattr(self, name)}")
        non_negative = ("fist_extension", "smooth_weight", "pinch_smooth_weight", "posture_weight", "damping",
                        "pair_weight", "state_tolerance")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise BadInputError(f"controller setting {name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.closed_distance < self.enter_distance < self.exit_distance:
            raise BadInputError(
                "pinch thresholds must satisfy 0 <= closed_distance < enter_distance < exit_distance, got "
                f"{self.closed_distance}, {self.enter_distance}, {self.exit_distance} m"
            )
        if not 0 <= self.min_opening < self.max_opening:
            raise BadInputError(f"need 0 <= min_opening < max_opening, got {self.min_opening}, {self.max_opening}")
        lo, hi = self.palm_length_range
        if not 0 < lo < hi:
            raise BadInputError(
                f"palm_length_range must be (min, max) with 0 < min < max, got {self.palm_length_range}"
            )
        if self.retarget_scale is not None and not self.retarget_scale > 0:
            raise BadInputError(f"retarget_scale must be > 0 or None, got {self.retarget_scale}")
        if self.qp_method not in QP_METHODS:
            raise BadInputError(f"qp_method must be one of {', '.join(QP_METHODS)}, got {self.qp_method!r}")
        if self.qp_max_iter < 1:
            raise BadInputError(f"qp_max_iter must be >= 1, got {self.qp_max_iter}")


@dataclass(frozen=True)
class ControllerStatus:
    """Snapshot of the controller after a tick (built on request, not every tick).

    Attributes:
        tick: ticks run since the last reset.
        mode: current mode.
        fault: fault of the last tick (``Fault.NONE`` if it did not hold).
        fault_ticks: ticks that held because of a fault since the last reset.
        operator_distance: last valid operator thumb-index distance [m] (NaN before any).
        target_opening: pinch opening ``s`` of the last pinch tick [m] (NaN in retarget mode).
        opening_range: usable openings ``(s_min, s_max)`` [m].
        qp_status: status of the last QP solved (``ACTIVE_SET_SOLVED`` or proxsuite's).
        qp_iterations: its iteration count (active-set iterations, or proxsuite's).
        mode_switches: mode changes since the last reset.
    """

    tick: int
    mode: Mode
    fault: Fault
    fault_ticks: int
    operator_distance: float
    target_opening: float
    opening_range: tuple[float, float]
    qp_status: str
    qp_iterations: int
    mode_switches: int


class TeleopController:
    """Retarget/pinch teleoperation controller for one hand, built once, stepped every tick.

    Args:
        hand: the robot hand.
        pinch: pinch configuration; default :func:`~p2popt.control.pinch.default_pinch_config`.
        settings: controller settings.

    Example:
        >>> ctrl = TeleopController(load_hand("xhand"))          # doctest: +SKIP
        >>> q_cmd = ctrl.step(keypoints, q_measured)               # doctest: +SKIP
        >>> if ctrl.fault: print(ctrl.fault)                       # doctest: +SKIP
    """

    def __init__(self, hand: Hand, pinch: PinchConfig | None = None, settings: ControllerSettings | None = None):
        self.hand = hand
        self.settings = st = settings or ControllerSettings()
        self.pinch = pinch or default_pinch_config(hand)
        n = hand.nq_fingers
        self.n = n
        self.lower = hand.lower
        self.upper = hand.upper
        vmax = hand.velocity_limit * st.velocity_scale
        bad = ~np.isfinite(vmax) | (vmax <= 0)
        vmax[bad] = st.default_velocity_limit * st.velocity_scale
        #: largest joint change per tick ``v_max dt`` [rad], ``(nq_fingers,)``
        self.velocity_step = vmax * st.dt
        self._lo_state = self.lower - st.state_tolerance
        self._hi_state = self.upper + st.state_tolerance
        self._state_tmp = np.zeros(n)
        self._palm_lo, self._palm_hi = (float(v) for v in st.palm_length_range)
        self._max_coordinate = float(st.max_coordinate)
        self._max_distance = float(st.max_distance)
        self._enter, self._exit = float(st.enter_distance), float(st.exit_distance)
        self._gain, self._closed = float(st.pinch_gain), float(st.closed_distance)
        self._fist = float(st.fist_extension)
        self._shape_n = (n,)

        # ---- pinch path and opening map
        self.path: PinchPath = compute_pinch_path(
            hand, self.pinch, st.min_opening, st.max_opening, adjust_direction=st.adjust_direction
        )
        self.s_min = max(self.path.s_min, st.min_opening)
        self.s_max = min(self.path.s_max, st.max_opening)

        # ---- kinematics (fixed base, wrist frame) with the tracked points
        self.kin = kin = FingerKinematics(hand)
        self._f_pinch_t = kin.add_point("pinch_thumb", "thumb", self.pinch.thumb_point)
        self._f_pinch_i = kin.add_point("pinch_index", "index", self.pinch.index_point)
        self.retarget_fingers = tuple(f for f in hand.fingers if f in FINGER_TIPS)
        if "thumb" not in self.retarget_fingers or len(self.retarget_fingers) < 2:
            raise BadInputError(f"hand {hand.name}: retargeting needs a thumb and at least one other finger")
        self._f_tip = {}
        for name in self.retarget_fingers:
            f = hand.fingers[name]
            pt = f.pads[0] if len(f.pads) else np.zeros(3)
            self._f_tip[name] = kin.add_point(f"tip_{name}", name, pt)
        self._tip_fids = tuple(self._f_tip[f] for f in self.retarget_fingers)

        # ---- cost normalisation: mean squared Jacobian column norm at the postures
        self._ip = ip = self.path.indices
        self._np = npv = len(ip)
        self._setup_retarget()
        c_p = 1.0 / math.sqrt(self._mean_jj_pinch(self.pinch.q))
        c_r = 1.0 / math.sqrt(self._mean_jj_retarget(hand.posture("open")))
        sw, pw, dw = math.sqrt(st.smooth_weight), math.sqrt(st.posture_weight), math.sqrt(st.damping)
        swp = math.sqrt(st.pinch_smooth_weight)
        self._neg_sw = -sw

        # ---- pinch QP over the thumb + index joints, as a stacked least-squares problem
        #   rows 0-5: [J_t; J_i] dq + (p - p*)            (p - p* clamped to max_tip_step per tip)
        #   next n_p: sqrt(w)   / c_p (dq - dq_prev)
        #   next n_p: sqrt(w_p) / c_p (dq + q - q_path(s))
        #   last n_p: sqrt(lambda) / c_p dq
        #   H = A^T A, g = A^T r   (min 1/2 dq^T H dq + g^T dq); the whole cost is the normalised one
        #   divided by c_p^2, so the tip rows need no scaling per tick
        self._qp_pinch = BoxQP(npv, st.qp_eps_abs / c_p**2, st.qp_max_iter, st.pinch_warm_start, rho=st.qp_rho,
                              method=st.qp_method)
        eye = np.eye(npv) / c_p
        self._A_p = np.vstack([np.zeros((6, npv)), swp * eye, pw * eye, dw * eye])
        self._r_p = np.zeros(6 + 3 * npv)
        self._H_p = np.zeros((npv, npv))
        self._g_p = np.zeros(npv)
        self._bounds_p = np.zeros((2, npv))  # rows: lower, upper bound of dq
        self._lb_p = self._bounds_p[0]
        self._ub_p = self._bounds_p[1]
        self._limits_p = np.vstack([self.lower[ip], self.upper[ip]])
        self._x_p = np.zeros(npv)
        self._vstep_p = self.velocity_step[ip].copy()
        self._pos_t = kin.live_position(self._f_pinch_t)  # live views of the pinch points (or None)
        self._pos_i = kin.live_position(self._f_pinch_i)
        # one compiled call for all tracked points after computeJointJacobians (None with mimic joints)
        self._pinch_points = kin.point_set([self._f_pinch_t, self._f_pinch_i])
        self._tip_points = kin.point_set(list(self._tip_fids))
        if self._tip_points is not None:  # the point set's arrays as the retarget QP's stacked (3 n_f, n) / (3 n_f,)
            self._tip_J = self._tip_points.J.reshape(-1, self._tip_points.J.shape[2])
            self._tip_P = self._tip_points.P.reshape(-1)
        #: constant Gram matrix of the pinch rows below the tip rows, and the pinch coefficients
        self._H_low_p = np.ascontiguousarray(self._A_p[6:].T @ self._A_p[6:])
        self._coef_p = np.array([-swp / c_p, pw / c_p, 0.0, st.max_tip_step])
        P = self.path
        # path nodes as one row per node: [q_path (n_p) | p_thumb* (3) | p_index* (3)], and their steps
        nodes = np.hstack([P.q, P.p_thumb, P.p_index])
        self._path_nodes = nodes
        self._path_steps = np.diff(nodes, axis=0) if len(P.s) > 1 else np.zeros((1, npv + 6))
        self._path_point = np.zeros(npv + 6)
        self._path_ds = float(P.ds)
        self._path_s0 = float(P.s[0])

        # ---- retarget QP over all joints, stacked the same way
        #   rows 0..3K-1: c_r sqrt(w_k) (J_k dq - e_k);  then sqrt(w) (dq - dq_prev);  then sqrt(lambda) dq
        self._qp_ret = BoxQP(n, st.qp_eps_abs, st.qp_max_iter, st.retarget_warm_start, rho=st.qp_rho,
                            method=st.qp_method)
        k3 = self._vec_S.shape[0]
        wv = c_r * self._vec_sqrt_w  # per-row weight c_r sqrt(w_k)
        self._S_w = wv[:, None] * self._vec_S
        self._offset_w = wv * self._wrist_offset
        self._w_k3 = wv.reshape(-1, 3)
        self._T_vec = np.zeros((k3 // 3, 3))
        self._W_scaled_T = np.ascontiguousarray((self.retarget_scale * self.wrist_R_hand).T)
        self._bounds_r = np.zeros((2, n))
        self._limits_r = np.vstack([self.lower, self.upper])
        eye = np.eye(n)
        self._A_r = np.vstack([np.zeros((k3, n)), sw * eye, dw * eye])
        self._r_r = np.zeros(k3 + 2 * n)
        self._r_vec = self._r_r[:k3]
        self._r_smooth_r = self._r_r[k3 : k3 + n]
        self._H_r = np.zeros((n, n))
        self._g_r = np.zeros(n)
        self._lb_r = self._bounds_r[0]
        self._ub_r = self._bounds_r[1]
        self._x_r = np.zeros(n)
        self._H_low_r = np.ascontiguousarray(self._A_r[k3:].T @ self._A_r[k3:])
        self._all_idx = np.arange(n, dtype=np.intp)
        self._x_zero = np.zeros(n)

        # ---- state
        self._kp_buf = np.zeros((N_KEYPOINTS, 3))
        self._kp = self._kp_buf
        self._R_op = np.zeros((3, 3))
        self._q = np.zeros(n)
        self._q_new = np.zeros(n)
        self._dq_prev = np.zeros(n)
        # the tick's QP solution and the joints it moves (set by the mode's tick, read by step)
        self._x_tick, self._idx_tick = self._x_zero, self._all_idx
        #: one compiled call per tick (p2popt.control.fused), or None (mimic joints, proxsuite QPs)
        self._fused_p = self._fused_r = None
        self._fused_done = False
        if st.qp_method == "active_set":
            self._setup_fused()
        self._warm_up()
        self.reset()

    # ------------------------------------------------------------------ set-up helpers
    def _setup_retarget(self) -> None:
        hand, kin, st = self.hand, self.kin, self.settings
        q_open = hand.posture("open")
        names = self.retarget_fingers
        knuckle = {f: kin.joint_origin(hand.fingers[f].joints[0], q_open) for f in names}
        tips = dict(zip(names, kin.positions(q_open, [self._f_tip[f] for f in names]), strict=True))
        long_fingers = [f for f in names if f != "thumb"]
        ref = "middle" if "middle" in names else long_fingers[0]
        x = tips[ref] - knuckle[ref]
        finger_length = float(np.linalg.norm(x))
        x = x / finger_length
        first = "index" if "index" in names else long_fingers[0]
        last = long_fingers[-1]
        y = knuckle[first] - knuckle[last]
        y = y - (y @ x) * x
        if np.linalg.norm(y) < 1e-6:
            raise BadInputError(f"hand {hand.name}: cannot build a palm frame from the finger knuckles")
        y = y / np.linalg.norm(y)
        #: rotation of the robot hand frame (same construction as the operator's) in the wrist frame
        self.wrist_R_hand = np.column_stack([x, y, np.cross(x, y)])
        human = SyntheticHand()
        k_open = human.open_keypoints()
        human_ref = {"index": 5, "middle": 9, "ring": 13, "little": 17}[ref]
        human_length = float(np.linalg.norm(k_open[human_ref + 3] - k_open[human_ref]))
        self.retarget_scale = st.retarget_scale or finger_length / human_length
        #: robot point standing for the operator's wrist keypoint, wrist frame [m]
        self.virtual_wrist = knuckle[ref] - self.retarget_scale * self.wrist_R_hand @ k_open[human_ref]
        # vectors: wrist -> every tip, thumb tip -> every other tip
        a_idx, b_idx, rob_a, rob_b, weights = [], [], [], [], []
        for f in names:
            a_idx.append(0)
            b_idx.append(FINGER_TIPS[f])
            rob_a.append(None)
            rob_b.append(f)
            weights.append(1.0)
        for f in long_fingers:
            a_idx.append(FINGER_TIPS["thumb"])
            b_idx.append(FINGER_TIPS[f])
            rob_a.append("thumb")
            rob_b.append(f)
            weights.append(st.pair_weight)
        k, nf = len(a_idx), len(names)
        col = {f: i for i, f in enumerate(names)}
        # robot vectors = S @ [p_tip_f ...] (- virtual wrist): S stacks +I / -I blocks, (3k, 3nf)
        S = np.zeros((3 * k, 3 * nf))
        wrist_offset = np.zeros(3 * k)
        for i, (a, b) in enumerate(zip(rob_a, rob_b, strict=True)):
            S[3 * i : 3 * i + 3, 3 * col[b] : 3 * col[b] + 3] = np.eye(3)
            if a is None:
                wrist_offset[3 * i : 3 * i + 3] = self.virtual_wrist
            else:
                S[3 * i : 3 * i + 3, 3 * col[a] : 3 * col[a] + 3] -= np.eye(3)
        # operator vectors = D @ keypoints, (k, 21)
        D = np.zeros((k, N_KEYPOINTS))
        D[np.arange(k), b_idx] += 1.0
        D[np.arange(k), a_idx] -= 1.0
        self._vec_S, self._vec_D, self._wrist_offset = S, D, wrist_offset
        self._vec_sqrt_w = np.sqrt(np.repeat(np.asarray(weights), 3))
        self._J_tips = np.zeros((3 * nf, self.n))
        self._P_tips = np.zeros(3 * nf)

    def _mean_jj_pinch(self, q: np.ndarray) -> float:
        self.kin.compute(q)
        jt = self.kin.jacobian(self._f_pinch_t)[:3, self._ip]
        A = np.vstack([jt, self.kin.jacobian(self._f_pinch_i)[:3, self._ip]])
        return max(float(np.mean(np.sum(A * A, axis=0))), 1e-8)

    def _setup_fused(self) -> None:
        """Bind the fused pinch and retarget ticks to this controller's arrays (see
        :mod:`p2popt.control.fused`); they then must never be re-bound (``_q`` is updated in place).
        """
        from p2popt.control.fused import FusedTick

        kin, n = self.kin, self.n
        chain_p = kin.chain_points([self._f_pinch_t, self._f_pinch_i])
        chain_r = kin.chain_points(list(self._tip_fids))
        if chain_p is None or chain_r is None:
            return
        i64 = np.int64
        self.lower = np.ascontiguousarray(self.lower, dtype=float)
        self.upper = np.ascontiguousarray(self.upper, dtype=float)
        self._ip = np.ascontiguousarray(self._ip, dtype=i64)
        self._all_idx = np.ascontiguousarray(self._all_idx, dtype=i64)
        self._path_nodes = np.ascontiguousarray(self._path_nodes, dtype=float)
        self._path_steps = np.ascontiguousarray(self._path_steps, dtype=float)
        self._s_fused = np.zeros(1)
        npv = self._np
        max_iter = 4 * n + 20

        def chain(c):
            parent, jtype, axis, R0, p0, qidx, pj, pl, psup = c.tables
            floats = dict(axis=axis, R0=R0, p0=p0, pl=pl, psup=psup, oR=c.oR, op=c.op, J=c.J, P=c.P)
            ints = dict(parent=parent, jtype=jtype, qidx=qidx, pj=pj)
            return floats, ints, len(c.frame_ids), parent.shape[0]

        fl, it, k, nj = chain(chain_p)
        fl.update(s=self._s_fused, q=self._q, dq_prev=self._dq_prev, path=self._path_nodes, steps=self._path_steps,
                  path_sd=np.array([self._path_s0, self._path_ds]), coef=self._coef_p, limits=self._limits_p,
                  vstep=self._vstep_p, A=self._A_p, r=self._r_p, H_low=self._H_low_p, H=self._H_p, g=self._g_p,
                  lb=self._lb_p, ub=self._ub_p, point=self._path_point, xa=np.zeros(npv), xn=np.zeros(npv),
                  L=np.zeros((npv, npv)), x=self._x_p, lower=self.lower, upper=self.upper, q_new=self._q_new)
        nodes, steps = self._path_nodes, self._path_steps
        it.update(dims=np.array([n, nj, k, npv, self._A_p.shape[0], nodes.shape[0], nodes.shape[1], steps.shape[0],
                                 max_iter], dtype=i64),
                  ip=self._ip, state=np.zeros(npv, dtype=i64), free=np.zeros(npv, dtype=i64))
        fused_p = FusedTick("pinch", fl, it)
        fl, it, k, nj = chain(chain_r)
        self._neg_sw_buf = np.array([self._neg_sw])
        fl.update(kp=self._kp_buf, q=self._q, dq_prev=self._dq_prev, D=self._vec_D, S_w=self._S_w,
                  offset_w=self._offset_w, W_T=self._W_scaled_T, w_k3=self._w_k3, neg_sw=self._neg_sw_buf,
                  limits=self._limits_r, vstep=self.velocity_step, R=self._R_op, T=self._T_vec, A=self._A_r,
                  r=self._r_r, H_low=self._H_low_r, H=self._H_r, g=self._g_r, lb=self._lb_r, ub=self._ub_r,
                  xa=np.zeros(n), xn=np.zeros(n), L=np.zeros((n, n)), x=self._x_r, lower=self.lower,
                  upper=self.upper, q_new=self._q_new)
        it.update(dims=np.array([n, nj, k, self._A_r.shape[0], N_KEYPOINTS, self._vec_D.shape[0], self._S_w.shape[0],
                                 self._S_w.shape[1], max_iter], dtype=i64),
                  all_idx=self._all_idx, state=np.zeros(n, dtype=i64), free=np.zeros(n, dtype=i64))
        fused_r = FusedTick("retarget", fl, it)
        self._fused_p, self._fused_r = fused_p, fused_r

    def _mean_jj_retarget(self, q: np.ndarray) -> float:
        self._fill_retarget_jacobian(q)
        A = (self._vec_sqrt_w[:, None] * self._vec_S) @ self._J_tips
        return max(float(np.mean(np.sum(A * A, axis=0))), 1e-8)

    # ------------------------------------------------------------------ state
    def _warm_up(self) -> None:
        """Run one retarget and one pinch tick on a synthetic hand so the compiled kernels are loaded
        (or compiled, the first time on a machine) here and not inside the first real ticks (~10 ms).
        """
        kp = SyntheticHand().open_keypoints()
        q = self.hand.posture("open")
        self.reset(q)
        q = self.step(kp, q)
        self.step(0.5 * (self.settings.closed_distance + self.settings.enter_distance), q)
        for qp in (self._qp_pinch, self._qp_ret):
            qp.fallbacks = qp.failures = 0

    def reset(self, q_current: np.ndarray | None = None) -> None:
        """Forget the state: mode ``RETARGET``, no previous command (the next step seeds from its
        ``q_current``, or from ``q_current`` given here).
        """
        self._initialised = False
        self.mode = Mode.RETARGET
        #: fault of the last tick (``Fault.NONE`` when the tick ran normally)
        self.fault = Fault.NONE
        self.fault_ticks = 0
        self.ticks = 0
        self.mode_switches = 0
        #: last valid operator thumb-index distance [m]
        self.operator_distance = math.nan
        #: pinch opening of the last pinch tick [m] (NaN in retarget mode)
        self.target_opening = math.nan
        self._dq_prev[:] = 0.0
        if q_current is not None:
            self._seed(q_current)

    def _seed(self, q_current) -> None:
        q = np.asarray(q_current, dtype=float).reshape(-1)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise BadInputError(
                f"the first q_current must be {self.n} finite joint values of hand {self.hand.name} "
                f"(order {', '.join(self.hand.joint_names)}); got shape {np.shape(q_current)}"
            )
        if np.any(q < self._lo_state) or np.any(q > self._hi_state):
            worst = int(np.argmax(np.maximum(self.lower - q, q - self.upper)))
            raise BadInputError(
                f"q_current[{worst}] ({self.hand.joint_names[worst]}) = {q[worst]:.3f} rad is outside its limits "
                f"[{self.lower[worst]:.3f}, {self.upper[worst]:.3f}] by more than {self.settings.state_tolerance} rad; "
                "check the joint order"
            )
        np.clip(q, self.lower, self.upper, out=self._q)
        self._initialised = True

    def settle(self) -> None:
        """Forget the last tick's joint change (the memory of the smoothing term ``||dq - dq_prev||^2``),
        e.g. after an input gap, so the next tick does not continue a motion from before it.
        """
        self._dq_prev.fill(0.0)

    @property
    def q_command(self) -> np.ndarray:
        """The last command ``(nq_fingers,)`` [rad] (copy)."""
        return self._q.copy()

    @property
    def qp_solvers(self) -> dict[Mode, BoxQP]:
        """The persistent QP of each mode (counters ``fallbacks``/``failures``, tolerance ``eps_abs``)."""
        return {Mode.PINCH: self._qp_pinch, Mode.RETARGET: self._qp_ret}

    @property
    def opening_range(self) -> tuple[float, float]:
        """Usable pinch openings ``(s_min, s_max)`` [m]."""
        return (self.s_min, self.s_max)

    def opening_for(self, distance: float) -> float:
        """Robot opening ``s`` [m] for an operator thumb-index distance [m] (the pinch map)."""
        s = self.s_min + self.settings.pinch_gain * (distance - self.settings.closed_distance)
        return min(max(s, self.s_min), self.s_max)

    def status(self) -> ControllerStatus:
        """A snapshot record of the controller state."""
        qp = self._qp_pinch if self.mode == Mode.PINCH else self._qp_ret
        return ControllerStatus(
            tick=self.ticks,
            mode=self.mode,
            fault=self.fault,
            fault_ticks=self.fault_ticks,
            operator_distance=self.operator_distance,
            target_opening=self.target_opening,
            opening_range=self.opening_range,
            qp_status=str(qp.status).rsplit(".", 1)[-1],
            qp_iterations=int(qp.iterations),
            mode_switches=self.mode_switches,
        )

    # ------------------------------------------------------------------ the tick
    def step(self, measurement, q_current, out: np.ndarray | None = None) -> np.ndarray:
        """Run one tick.

        Args:
            measurement: ``(21, 3)`` keypoints [m] (MediaPipe order, tracker frame) or a scalar
                thumb-index distance [m]. With a scalar, retarget mode holds the command (there is
                nothing to retarget); pinch mode works as with keypoints.
            q_current: ``(nq_fingers,)`` measured finger joints [rad], ``hand.joint_names`` order. The
                first tick after a reset starts from it (it must be finite and within the limits up to
                ``state_tolerance``); later ticks integrate on the last command and only check it.
            out: optional ``(nq_fingers,)`` array to write the command into (no allocation).

        Returns:
            The command ``(nq_fingers,)`` [rad]: within the joint limits and within
            ``velocity_step`` of the previous command. ``out`` if given, else a new array.

        Raises:
            BadInputError: only on the first tick after a reset, when ``q_current`` is unusable (there
                is no safe command to hold yet).
        """
        if not self._initialised:
            self._seed(q_current)
        self.ticks += 1
        fault = self._check_state(q_current)
        if fault is not _NONE:
            return self._hold(fault, out)
        distance, keypoints, fault = self._read(measurement)
        if fault is not _NONE:
            return self._hold(fault, out)
        self.operator_distance = distance
        mode = self.mode
        if mode is _RETARGET:
            if distance < self._enter and (not keypoints or _finger_extension(self._kp) >= self._fist):
                self.mode = mode = _PINCH
                self.mode_switches += 1
        elif distance > self._exit:
            self.mode = mode = _RETARGET
            self.mode_switches += 1
        if mode is _PINCH:
            fault = self._pinch_tick(distance)
        else:
            self.target_opening = math.nan
            fault = self._retarget_tick() if keypoints else self._zero_tick()
        if fault is not _NONE:
            return self._hold(fault, out)
        self.fault = _NONE
        if self._fused_done:  # the fused tick has integrated into _q already
            self._fused_done = False
            if out is None:
                return self._q.copy()
            out[:] = self._q
            return out
        q_new = self._q_new
        direct = type(out) is np.ndarray and out.dtype is _F64 and out.shape == self._shape_n
        # q_new = clip(q + dq) (also into out), dq_prev = q_new - q; a NaN/inf solution writes nothing
        if not _integrate(self._q, self._x_tick, self._idx_tick, self.lower, self.upper, self._dq_prev, q_new,
                          out if direct else q_new):
            return self._hold(_QP_FAILED, out)
        if self._fused_p is not None:  # the fused ticks are bound to these arrays: keep them in place
            self._q[:] = q_new
            q_new = self._q
        else:
            self._q, self._q_new = q_new, self._q
        if direct:
            return out
        if out is None:
            return q_new.copy()
        out[:] = q_new
        return out

    def _hold(self, fault: Fault, out: np.ndarray | None) -> np.ndarray:
        self.fault = fault
        self.fault_ticks += 1
        self._dq_prev.fill(0.0)
        if out is None:
            return self._q.copy()
        out[:] = self._q
        return out

    def _zero_tick(self) -> Fault:
        self._x_tick, self._idx_tick = self._x_zero, self._all_idx
        return _NONE

    def _check_state(self, q) -> Fault:
        if type(q) is not np.ndarray or q.dtype is not _F64 or not q.flags.carray:
            try:
                q = np.asarray(q)
            except (TypeError, ValueError, OverflowError):
                return _BAD_STATE
            if q.dtype.kind not in "fiu" or q.shape != self._shape_n:
                return _BAD_STATE
            q_in, q = q, self._state_tmp
            np.copyto(q, q_in, casting="unsafe")
        elif q.shape != self._shape_n:
            return _BAD_STATE
        if not _state_within(q, self._lo_state, self._hi_state):  # NaN fails too
            return _BAD_STATE
        return _NONE

    def _read(self, m) -> tuple[float, bool, Fault]:
        """Validate a measurement; returns (distance, is_keypoints, fault)."""
        tm = type(m)
        if tm is float:
            return self._read_distance(m)
        if tm is not np.ndarray:
            if isinstance(m, (float, int, np.floating, np.integer)) and not isinstance(m, bool):
                try:
                    return self._read_distance(float(m))
                except OverflowError:
                    return math.nan, False, _OUT_OF_RANGE
            try:
                m = np.asarray(m)  # no dtype: numeric strings stay strings and are rejected below
            except (TypeError, ValueError, OverflowError):
                return math.nan, False, _MALFORMED
        if m.dtype.kind not in "fiu":
            return math.nan, False, _MALFORMED
        if m.shape != _KP_SHAPE:
            if m.size == 1:
                return self._read_distance(float(m.reshape(())))
            return math.nan, False, _MALFORMED
        if m.dtype is _F64 and m.flags.carray:
            kp = m  # read only, within this tick
        else:  # other dtypes and layouts are copied (the kernels are compiled for one array type)
            kp = self._kp_buf
            np.copyto(kp, m, casting="unsafe")
        self._kp = kp
        code, distance = _keypoint_distance(kp, self._max_coordinate, self._palm_lo, self._palm_hi)
        if code == _KP_OK:
            return distance, True, _NONE
        if code == _KP_NON_FINITE:
            return math.nan, True, _NON_FINITE
        return math.nan, True, _OUT_OF_RANGE

    def _read_distance(self, d: float) -> tuple[float, bool, Fault]:
        if 0.0 <= d <= self._max_distance:  # NaN fails
            return d, False, _NONE
        if not math.isfinite(d):
            return math.nan, False, _NON_FINITE
        return math.nan, False, _OUT_OF_RANGE

    # ------------------------------------------------------------------ pinch tick
    def _pinch_tick(self, distance: float) -> Fault:
        s_min, s_max = self.s_min, self.s_max
        s = s_min + self._gain * (distance - self._closed)
        s = s_min if s < s_min else (s_max if s > s_max else s)
        self.target_opening = s
        fused = self._fused_p
        if fused is not None:
            self._s_fused[0] = s
            code = fused()
            if code > 0:
                qp = self._qp_pinch
                qp.status, qp.iterations = _AS_SOLVED, code
                self._fused_done = True
                return _NONE
            if code == -3:
                return _QP_FAILED
            # the box-QP kernel did not finish: the QP is built, solve it with proxsuite
            if not self._qp_pinch.solve(self._H_p, self._g_p, self._lb_p, self._ub_p, self._x_p):
                return _QP_FAILED
            self._x_tick, self._idx_tick = self._x_p, self._ip
            return _NONE
        kin = self.kin
        q = self._q
        kin.compute(q)  # kinematics at the last command
        points = self._pinch_points
        if points is not None:
            points.update()
            Jt, Ji = points.jacobians
            pt, pi = points.positions
        else:
            Jt = kin.jacobian(self._f_pinch_t)
            Ji = kin.jacobian(self._f_pinch_i)
            pt, pi = self._pos_t, self._pos_i
            if pt is None or pi is None:
                pt, pi = kin.position(self._f_pinch_t).copy(), kin.position(self._f_pinch_i).copy()
        H, g, lb, ub = self._H_p, self._g_p, self._lb_p, self._ub_p
        _pinch_qp(
            s, Jt, Ji, pt, pi, q, self._dq_prev, self._ip, self._path_nodes, self._path_steps,
            self._path_s0, self._path_ds, self._coef_p, self._limits_p, self._vstep_p,
            self._A_p, self._r_p, self._H_low_p, H, g, lb, ub, self._path_point,
        )
        if not self._qp_pinch.solve(H, g, lb, ub, self._x_p):
            return _QP_FAILED
        self._x_tick, self._idx_tick = self._x_p, self._ip
        return _NONE

    # ------------------------------------------------------------------ retarget tick
    def _fill_retarget_jacobian(self, q: np.ndarray) -> None:
        """Fill ``_J_tips`` (stacked fingertip Jacobians, rows 3f..3f+2) and ``_P_tips`` at ``q`` (set-up, and
        the retarget tick of a hand without a :class:`~p2popt.control.fingers.PointSet`).
        """
        kin = self.kin
        kin.compute(q)
        J, P = self._J_tips, self._P_tips
        for f, fid in enumerate(self._tip_fids):
            J[3 * f : 3 * f + 3] = kin.jacobian(fid)[:3]
            P[3 * f : 3 * f + 3] = kin.position(fid)

    def _retarget_tick(self) -> Fault:
        fused = self._fused_r
        if fused is not None:
            if self._kp is not self._kp_buf:
                np.copyto(self._kp_buf, self._kp)
            code = fused()
            if code > 0:
                qp = self._qp_ret
                qp.status, qp.iterations = _AS_SOLVED, code
                self._fused_done = True
                return _NONE
            if code == -4:
                return _OUT_OF_RANGE  # collinear palm keypoints: no hand frame
            if code == -3:
                return _QP_FAILED
            if not self._qp_ret.solve(self._H_r, self._g_r, self._lb_r, self._ub_r, self._x_r):
                return _QP_FAILED
            self._x_tick, self._idx_tick = self._x_r, self._all_idx
            return _NONE
        points = self._tip_points
        if points is not None:
            self.kin.compute(self._q)
            points.update()
            J_tips, P_tips = self._tip_J, self._tip_P
        else:
            self._fill_retarget_jacobian(self._q)
            J_tips, P_tips = self._J_tips, self._P_tips
        ok = _retarget_qp(
            self._kp, J_tips, P_tips, self._q, self._dq_prev, self._vec_D, self._S_w, self._offset_w,
            self._W_scaled_T, self._w_k3, self._neg_sw, self._all_idx, self._limits_r, self.velocity_step,
            self._R_op, self._T_vec, self._A_r, self._r_r, self._H_low_r, self._H_r, self._g_r, self._lb_r,
            self._ub_r,
        )
        if not ok:
            return _OUT_OF_RANGE  # collinear palm keypoints: no hand frame
        if not self._qp_ret.solve(self._H_r, self._g_r, self._lb_r, self._ub_r, self._x_r):
            return _QP_FAILED
        self._x_tick, self._idx_tick = self._x_r, self._all_idx
        return _NONE

    # ------------------------------------------------------------------ helpers (not for the hot path)
    def last_qp(self, mode: Mode) -> dict[str, np.ndarray]:
        """Copies of the last QP of a mode: ``A``, ``r`` (stacked least squares ``||A dq + r||^2``),
        ``H = A^T A``, ``g = A^T r``, bounds ``lb``, ``ub``, solution ``x`` and the variables' indices
        into ``q_fingers`` (for diagnostics, tests and solver comparisons).
        """
        if mode == Mode.PINCH:
            d = dict(A=self._A_p, r=self._r_p, H=self._H_p, g=self._g_p, lb=self._lb_p, ub=self._ub_p, x=self._x_p,
                     indices=self._ip)
        else:
            d = dict(A=self._A_r, r=self._r_r, H=self._H_r, g=self._g_r, lb=self._lb_r, ub=self._ub_r, x=self._x_r,
                     indices=np.arange(self.n))
        return {k: np.array(v, copy=True) for k, v in d.items()}

    def pinch_points(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Thumb and index pinch points ``(3,)`` at finger joints ``q`` (wrist frame) [m]."""
        p = self.kin.positions(q, [self._f_pinch_t, self._f_pinch_i])
        return p[0], p[1]

    def tip_distance(self, q: np.ndarray) -> float:
        """Distance between the thumb and index pinch points at ``q`` [m]."""
        pt, pi = self.pinch_points(q)
        return float(np.linalg.norm(pi - pt))

    def fingertips(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Retargeted fingertip points ``(3,)`` per finger at ``q`` (wrist frame) [m]."""
        p = self.kin.positions(q, [self._f_tip[f] for f in self.retarget_fingers])
        return dict(zip(self.retarget_fingers, p, strict=True))

    def operator_in_wrist(self, keypoints: np.ndarray) -> np.ndarray:
        """Operator keypoints mapped into the robot wrist frame as the retargeting sees them ``(21, 3)`` [m]:
        the wrist keypoint at :attr:`virtual_wrist`, scaled by :attr:`retarget_scale`.
        """
        kp = np.asarray(keypoints, dtype=float)
        R = operator_frame(kp)
        M = self.retarget_scale * self.wrist_R_hand @ R.T
        return (kp - kp[0]) @ M.T + self.virtual_wrist
