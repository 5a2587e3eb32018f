"""The controller's compiled kernels against their uncompiled Python and against NumPy references."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from p2popt.control import Mode, SyntheticHand, TeleopController, load_sequence
from p2popt.control import kernels as K
from p2popt.hands import load_hand

SHIPPED = Path(__file__).resolve().parents[1] / "examples" / "data" / "teleop_synthetic.npz"


def _np_keypoint_distance(kp, lim, lo, hi):
    """The reference semantics (the NumPy code the kernel replaced)."""
    if not (kp.max() <= lim and kp.min() >= -lim):
        if not (math.isfinite(kp.max()) and math.isfinite(kp.min())):
            return K.KP_NON_FINITE, math.nan
        return K.KP_OUT_OF_RANGE, math.nan
    palm = float(np.linalg.norm(kp[9] - kp[0]))
    if not lo <= palm <= hi:
        return K.KP_OUT_OF_RANGE, math.nan
    return K.KP_OK, float(np.linalg.norm(kp[4] - kp[8]))


def _keypoint_cases():
    rng = np.random.default_rng(3)
    base = SyntheticHand().open_keypoints()
    cases = [base, base + 4.0, base * 0.5, base * 20.0]
    for special in (math.nan, math.inf, -math.inf, 6.0, -5.5, 1e300):
        for _ in range(3):
            kp = base.copy()
            kp[rng.integers(0, 21), rng.integers(0, 3)] = special
            cases.append(kp)
    bad = base.copy()
    bad[3, 1] = 7.0  # out of range first ...
    bad[15, 2] = math.nan  # ... then NaN: NaN wins
    cases.append(bad)
    collapsed = base.copy()
    collapsed[9] = collapsed[0]
    cases.append(collapsed)
    cases += [base + rng.normal(0.0, 0.02, base.shape) for _ in range(20)]
    return cases


@pytest.mark.parametrize("impl", ["compiled", "python"])
def test_keypoint_distance_matches_numpy_reference(impl):
    fn = K.keypoint_distance if impl == "compiled" else K.keypoint_distance.py_func
    for kp in _keypoint_cases():
        code, dist = fn(kp, 5.0, 0.03, 0.30)
        ref_code, ref_dist = _np_keypoint_distance(kp, 5.0, 0.03, 0.30)
        assert code == ref_code
        assert (math.isnan(dist) and math.isnan(ref_dist)) or dist == pytest.approx(ref_dist, rel=1e-14)


def test_state_within_handles_nan_and_bounds():
    lo, hi = np.zeros(4), np.ones(4)
    for q, want in [([0, 0.5, 1, 1], True), ([0, 0.5, 1.0000001, 1], False), ([np.nan, 0, 0, 0], False),
                    ([-np.inf, 0, 0, 0], False), ([0, 0, 0, -1e-12], False)]:
        q = np.asarray(q, dtype=float)
        assert K.state_within(q, lo, hi) is want
        assert K.state_within.py_func(q, lo, hi) is want


def test_operator_frame_kernel_is_a_rotation_and_flags_degenerate_palms():
    kp = SyntheticHand().open_keypoints()
    R = np.zeros((3, 3))
    assert K.operator_frame_into(kp, R)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    R2 = np.zeros((3, 3))
    K.operator_frame_into.py_func(kp, R2)
    assert np.allclose(R, R2, atol=1e-15)
    kp[17] = kp[5]
    assert not K.operator_frame_into(kp, R) and np.isnan(R).all()


def test_finger_extension_of_an_mcp_on_the_wrist_is_nan_and_the_controller_keeps_ticking():
    """A ring MCP keypoint on the wrist (a tracker glitch the range checks let through) gives NaN, not a
    ZeroDivisionError out of the tick: with the tips pinched the controller does not switch to pinch on
    it, and keeps commanding within the limits with no fault."""
    from p2popt.control import Fault

    kp = SyntheticHand().open_keypoints()
    ext = K.finger_extension(kp)
    assert ext > 1.5 and ext == pytest.approx(K.finger_extension.py_func(kp), rel=1e-14)  # an open hand
    bad = kp.copy()
    bad[13] = bad[0]
    bad[8] = bad[4] + [0.005, 0.0, 0.0]  # thumb and index tips 5 mm apart: close enough to pinch
    assert math.isnan(K.finger_extension(bad)) and math.isnan(K.finger_extension.py_func(bad))
    c = TeleopController(load_hand("xhand"))
    q = c.hand.posture("open")
    for _ in range(5):
        q = c.step(bad, q)
        assert c.fault == Fault.NONE and c.mode == Mode.RETARGET
        assert np.all(q >= c.lower) and np.all(q <= c.upper)


def test_integrate_clips_and_refuses_non_finite_steps():
    q = np.array([0.0, 0.5, 1.0])
    lower, upper = np.zeros(3), np.ones(3)
    dq_prev, q_new = np.full(3, 7.0), np.zeros(3)
    idx = np.array([0, 2])
    assert K.integrate(q, np.array([-0.2, 0.3]), idx, lower, upper, dq_prev, q_new, q_new)
    assert np.array_equal(q_new, [0.0, 0.5, 1.0]) and np.array_equal(dq_prev, [0.0, 0.0, 0.0])
    assert K.integrate(q, np.array([0.1, -0.25]), idx, lower, upper, dq_prev, q_new, q_new)
    assert np.allclose(q_new, [0.1, 0.5, 0.75]) and np.allclose(dq_prev, [0.1, 0.0, -0.25])
    dq_prev[:] = 7.0
    out = np.full(3, 9.0)
    assert not K.integrate(q, np.array([np.nan, 0.0]), idx, lower, upper, dq_prev, q_new, out)
    assert np.all(dq_prev == 7.0) and np.all(out == 9.0)  # nothing written
    assert K.integrate(q, np.array([0.1, -0.25]), idx, lower, upper, dq_prev, q_new, out)
    assert np.array_equal(out, q_new)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["xhand", "allegro"])
def test_qp_builders_compiled_equal_python_and_normal_equations(name):
    """Run the shipped sequence, then rebuild the last QP of each mode with the uncompiled kernels."""
    c = TeleopController(load_hand(name))
    seq = load_sequence(SHIPPED)
    q = c.hand.posture("open")
    seen = set()
    for k in range(0, 1200, 3):
        q = c.step(seq.keypoints[k], q)
        if c.fault or c.mode in seen:
            continue
        seen.add(c.mode)
        c.kin.compute(c._q)
        if c.mode == Mode.PINCH:
            Jt, Ji = c.kin.jacobian(c._f_pinch_t), c.kin.jacobian(c._f_pinch_i)
            bufs = [np.zeros_like(a) for a in (c._A_p, c._r_p, c._H_p, c._g_p, c._lb_p, c._ub_p, c._path_point)]
            outs = []
            for fn in (K.pinch_qp, K.pinch_qp.py_func):
                o = [b.copy() for b in bufs]
                o[0][6:] = c._A_p[6:]
                fn(c.target_opening, Jt, Ji, c._pos_t.copy(), c._pos_i.copy(), c._q, c._dq_prev, c._ip, c._path_nodes,
                   c._path_steps, c._path_s0, c._path_ds, c._coef_p, c._limits_p, c._vstep_p, o[0], o[1], c._H_low_p,
                   o[2], o[3], o[4], o[5], o[6])
                outs.append(o)
            A, r, H, g = outs[0][:4]
            # the path point: q_path(s) and the tip targets interpolated between nodes
            assert np.allclose(outs[0][6][: len(c._ip)], c.path.q_at(c.target_opening), atol=1e-12)
            assert np.allclose(outs[0][6][len(c._ip):], np.concatenate(c.path.targets(c.target_opening)), atol=1e-12)
        else:
            J_tips = np.vstack([c.kin.jacobian(f)[:3] for f in c._tip_fids])
            P_tips = np.concatenate([c.kin.position(f) for f in c._tip_fids])
            outs = []
            for fn in (K.retarget_qp, K.retarget_qp.py_func):
                o = [np.zeros_like(a) for a in (c._R_op, c._T_vec, c._A_r, c._r_r, c._H_r, c._g_r, c._lb_r, c._ub_r)]
                o[2][:] = c._A_r
                assert fn(c._kp, J_tips, P_tips, c._q, c._dq_prev, c._vec_D, c._S_w, c._offset_w, c._W_scaled_T,
                          c._w_k3, c._neg_sw, c._all_idx, c._limits_r, c.velocity_step, *o[:4], c._H_low_r, *o[4:])
                outs.append(o)
            A, r, H, g = outs[0][2:6]
        for a, b in zip(*outs, strict=True):
            assert np.allclose(a, b, rtol=1e-12, atol=1e-15)
        assert np.allclose(H, A.T @ A, rtol=1e-12, atol=1e-14) and np.allclose(g, A.T @ r, rtol=1e-12, atol=1e-14)
        if len(seen) == 2:
            break
    assert seen == {Mode.PINCH, Mode.RETARGET}


def _box_qp(H, g, lb, ub, impl=K.box_qp):
    n = len(g)
    x = np.zeros(n)
    it = impl(H, g, lb, ub, x, np.zeros(n), np.zeros(n, np.int64), np.zeros((n, n)), np.zeros(n, np.int64), 4 * n + 20)
    return it, x


@pytest.mark.parametrize("impl", ["compiled", "python"])
def test_box_qp_is_exact_on_random_box_qps(impl):
    """KKT conditions to rounding on random, partly degenerate QPs, and a cost never above that of
    scipy's bounded least squares (which, with equal bounds, sometimes stops at a worse point)."""
    from scipy.optimize import lsq_linear

    f = K.box_qp if impl == "compiled" else K.box_qp.py_func
    rng = np.random.default_rng(5)
    for trial in range(300 if impl == "compiled" else 60):
        n = int(rng.integers(1, 17))
        A = rng.normal(size=(n + 3, n))
        r = rng.normal(size=n + 3) * rng.choice([0.1, 1.0, 10.0])
        lb, ub = -rng.uniform(0, 1, n), rng.uniform(0, 1, n)
        fixed = rng.random(n) < 0.1
        ub[fixed] = lb[fixed]  # equal bounds
        it, x = _box_qp(A.T @ A, A.T @ r, lb, ub, f)
        assert it >= 1, trial
        assert np.all(x >= lb) and np.all(x <= ub)
        H, g = A.T @ A, A.T @ r
        grad = H @ x + g  # KKT: zero on free variables, >= 0 at a lower bound, <= 0 at an upper one
        tol = 1e-10 * max(1.0, np.abs(g).max())
        free = (x > lb) & (x < ub)
        assert np.all(np.abs(grad[free]) < tol), trial
        assert np.all(grad[(x == lb) & (lb < ub)] > -tol) and np.all(grad[(x == ub) & (lb < ub)] < tol), trial
        ref = lsq_linear(A, -r, bounds=(lb, np.maximum(ub, lb + 1e-15)), method="bvls", tol=1e-14).x
        cost = 0.5 * x @ H @ x + g @ x
        assert cost <= 0.5 * ref @ H @ ref + g @ ref + 1e-9 * max(1.0, abs(cost)), trial


def test_box_qp_refuses_unusable_problems():
    H = np.eye(3)
    g = np.ones(3)
    lb, ub = -np.ones(3), np.ones(3)
    assert _box_qp(np.diag([1.0, -1.0, 1.0]), g, lb, ub)[0] == -2  # not positive definite
    assert _box_qp(H, np.array([1.0, math.nan, 0.0]), lb, ub)[0] == -2
    assert _box_qp(H, g, ub, lb)[0] == -2  # lb > ub
    A = np.random.default_rng(0).normal(size=(20, 12))
    n = 12
    x = np.zeros(n)
    assert K.box_qp(A.T @ A, np.full(n, 5.0), -0.01 * np.ones(n), 0.01 * np.ones(n), x, np.zeros(n),
                    np.zeros(n, np.int64), np.zeros((n, n)), np.zeros(n, np.int64), 1) == -1  # iteration cap


@pytest.mark.slow
def test_controller_qps_never_need_proxsuite_on_the_shipped_sequence():
    from p2popt.control.loop import loop_settings

    seq = load_sequence(SHIPPED)
    for rate in (100.0, 1000.0):
        c = TeleopController(load_hand("xhand"), settings=loop_settings(rate))
        q = c.hand.posture("open")
        for k in range(len(seq)):
            q = c.step(seq.keypoints[k], q)
        qps = c.qp_solvers
        assert qps[Mode.PINCH].active_set_misses == 0 and qps[Mode.RETARGET].active_set_misses == 0
        assert c.fault_ticks == 0


@pytest.mark.parametrize("name", ["xhand", "allegro", "inspire"])
def test_point_set_jacobians_equal_pinocchio_frame_jacobians(name):
    """The one-call point Jacobians equal ``getFrameJacobian`` (LOCAL_WORLD_ALIGNED, linear rows) at random
    configurations; hands with mimic joints (inspire) get no point set and keep the per-frame calls."""
    c = TeleopController(load_hand(name))
    kin = c.kin
    if name == "inspire":
        assert c._tip_points is None and c._pinch_points is None
        return
    ps = c._tip_points
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(c.lower, c.upper)
        kin.compute(q)
        ps.update()
        for f, fid in enumerate(ps.frame_ids):
            np.testing.assert_allclose(ps.J[f], kin.jacobian(fid)[:3], atol=1e-13)
            np.testing.assert_allclose(ps.P[f], kin.position(fid), atol=1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["xhand", "allegro"])
def test_compiled_chain_kinematics_equal_pinocchio(name):
    """The fused ticks' own forward kinematics and point Jacobians against Pinocchio at random q."""
    c = TeleopController(load_hand(name))
    kin = c.kin
    fids = [c._f_pinch_t, c._f_pinch_i, *c._tip_fids]
    chain = kin.chain_points(fids)
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(c.lower, c.upper)
        chain.update(q)
        kin.compute(q)
        for f, fid in enumerate(fids):
            np.testing.assert_allclose(chain.J[3 * f : 3 * f + 3], kin.jacobian(fid)[:3], atol=1e-13)
            np.testing.assert_allclose(chain.P[3 * f : 3 * f + 3], kin.position(fid), atol=1e-13)
    assert load_hand("inspire").nq_fingers < len(load_hand("inspire").model.joints) - 1  # mimic joints
    from p2popt.control.fingers import FingerKinematics

    assert FingerKinematics(load_hand("inspire")).chain_points([0]) is None


def test_one_compiled_version_of_each_kernel_serves_both_paths_and_every_hand():
    """A cold numba cache (CI, a new machine) compiles each kernel once per signature: the fused ticks
    and the per-kernel path (either QP method: the active-set one calls ``box_qp`` too), on hands with
    different finger counts (5 and 4 tips), share one compiled version of every kernel; only
    ``point_jacobians`` (tuples of Pinocchio's live views) compiles one per point count."""
    from numba import types
    from numba.core.registry import CPUDispatcher

    from p2popt.control import ControllerSettings

    for name, method in (("xhand", "active_set"), ("allegro", "proxsuite")):
        c = TeleopController(load_hand(name), settings=ControllerSettings(qp_method=method))
        c._fused_p = c._fused_r = None  # the per-kernel path (after xhand's fused warm-up ticks)
        c._warm_up()
    kernels = {k: v for k, v in vars(K).items() if isinstance(v, CPUDispatcher) and k != "point_jacobians"}
    assert {"box_qp", "chain_points", "pinch_qp", "retarget_qp", "integrate"} <= set(kernels)
    assert {k: len(v.signatures) for k, v in kernels.items() if len(v.signatures) > 1} == {}

    # and with the fused ticks' argument types (C-contiguous float64/int64 arrays, float64/int64 numbers:
    # what their carrays give), so a warm cache holding the fused ticks hides no second version
    def fused_kind(t) -> bool:
        if isinstance(t, types.Array):
            return t.layout == "C" and t.dtype in (types.float64, types.int64)
        return t in (types.float64, types.int64)

    odd = {k: [str(t) for sig in v.signatures for t in sig if not fused_kind(t)] for k, v in kernels.items()}
    assert {k: v for k, v in odd.items() if v} == {}
