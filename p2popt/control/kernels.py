"""Compiled (numba) kernels of the controller's hot path.

Each tick of :class:`~p2popt.control.controller.TeleopController` is a handful of Pinocchio and
proxsuite calls with small-array arithmetic in between. On the 2-core machines this project is
measured on, every NumPy call on a 3-16 element array costs 1-2 µs of interpreter and dispatch
overhead, which made the ~40 such calls of a tick cost more than the QP. These kernels do that glue in
one compiled call each (validation, path interpolation, least-squares stacking, ``H = A^T A``,
``g = A^T r``, bounds, integration), so a tick is: validate -> Pinocchio Jacobians -> build QP ->
proxsuite -> integrate.

Every kernel is a plain Python function compiled with ``numba.njit``; its uncompiled version is
``kernel.py_func`` (the tests compare the two). Arrays are float64; shapes are given per kernel. The
compiled code is cached on disk (``cache=True``), so only the first import on a machine compiles
(a few seconds).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "box_qp",
    "chain_points",
    "finger_extension",
    "integrate",
    "keypoint_distance",
    "operator_frame_into",
    "pinch_qp",
    "point_jacobians",
    "retarget_qp",
    "retarget_targets",
    "state_within",
]

_jit = numba.njit(cache=True, nogil=True, boundscheck=False)

#: :func:`keypoint_distance` result codes
KP_OK, KP_NON_FINITE, KP_OUT_OF_RANGE = 0, 1, 2


@_jit
def state_within(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """``True`` when every ``lo[i] <= q[i] <= hi[i]`` (NaN compares false). Shapes ``(n,)``."""
    for i in range(q.shape[0]):
        v = q[i]
        if not (lo[i] <= v <= hi[i]):
            return False
    return True


@_jit
def keypoint_distance(kp: np.ndarray, lim: float, palm_lo: float, palm_hi: float) -> tuple[int, float]:
    """Validate ``(21, 3)`` keypoints [m]; returns ``(code, thumb-index tip distance)``.

    ``code`` is ``KP_NON_FINITE`` if any coordinate is NaN/inf, else ``KP_OUT_OF_RANGE`` if any
    ``|coordinate| > lim`` or the palm length ``|kp[9] - kp[0]|`` is outside ``[palm_lo, palm_hi]``,
    else ``KP_OK`` with the distance ``|kp[4] - kp[8]|``.
    """
    out = False
    for i in range(kp.shape[0]):
        for j in range(3):
            v = kp[i, j]
            if not (-lim <= v <= lim):
                if not math.isfinite(v):
                    return KP_NON_FINITE, math.nan
                out = True
    if out:
        return KP_OUT_OF_RANGE, math.nan
    a0, a1, a2 = kp[9, 0] - kp[0, 0], kp[9, 1] - kp[0, 1], kp[9, 2] - kp[0, 2]
    palm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if not (palm_lo <= palm <= palm_hi):
        return KP_OUT_OF_RANGE, math.nan
    b0, b1, b2 = kp[4, 0] - kp[8, 0], kp[4, 1] - kp[8, 1], kp[4, 2] - kp[8, 2]
    return KP_OK, math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)


@_jit
def finger_extension(kp: np.ndarray) -> float:
    """Mean of ``|tip - wrist| / |MCP - wrist|`` over the middle, ring and little fingers of ``(21, 3)``
    keypoints: ~1.9 for an open hand, ~0.8 for a fist (NaN for a degenerate palm).
    """
    total = 0.0
    for mcp in (9, 13, 17):
        t0, t1, t2 = kp[mcp + 3, 0] - kp[0, 0], kp[mcp + 3, 1] - kp[0, 1], kp[mcp + 3, 2] - kp[0, 2]
        m0, m1, m2 = kp[mcp, 0] - kp[0, 0], kp[mcp, 1] - kp[0, 1], kp[mcp, 2] - kp[0, 2]
        m = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if not m > 0.0:  # an MCP on the wrist (not a division by zero)
            return math.nan
        total += math.sqrt(t0 * t0 + t1 * t1 + t2 * t2) / m
    return total / 3.0


@_jit
def operator_frame_into(kp: np.ndarray, R: np.ndarray) -> bool:
    """Operator hand frame ``tracker_R_hand`` ``(3, 3)`` of ``(21, 3)`` keypoints, written into ``R``.

    Columns: ``x`` = unit(middle MCP - wrist), ``y`` = unit(index MCP - little MCP) orthogonalised
    against ``x``, ``z = x × y``. Returns ``False`` (and fills ``R`` with NaN) for a degenerate palm.
    """
    x0, x1, x2 = kp[9, 0] - kp[0, 0], kp[9, 1] - kp[0, 1], kp[9, 2] - kp[0, 2]
    y0, y1, y2 = kp[5, 0] - kp[17, 0], kp[5, 1] - kp[17, 1], kp[5, 2] - kp[17, 2]
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if not nx > 1e-9:
        R[:, :] = math.nan
        return False
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    p = y0 * x0 + y1 * x1 + y2 * x2
    y0, y1, y2 = y0 - p * x0, y1 - p * x1, y2 - p * x2
    ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if not ny > 1e-9:
        R[:, :] = math.nan
        return False
    y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    R[0, 0], R[0, 1], R[0, 2] = x0, y0, x1 * y2 - x2 * y1
    R[1, 0], R[1, 1], R[1, 2] = x1, y1, x2 * y0 - x0 * y2
    R[2, 0], R[2, 1], R[2, 2] = x2, y2, x0 * y1 - x1 * y0
    return True


@_jit
def _normal_equations(A: np.ndarray, r: np.ndarray, m_top: int, H_low: np.ndarray, H: np.ndarray, g: np.ndarray):
    """``H = A[:m_top]^T A[:m_top] + H_low`` and ``g = A^T r``; ``H_low = A[m_top:]^T A[m_top:]`` is
    constant (the rows below ``m_top`` never change).
    """
    m, n = A.shape
    for i in range(n):
        for j in range(i, n):
            s = H_low[i, j]
            for k in range(m_top):
                s += A[k, i] * A[k, j]
            H[i, j] = s
            H[j, i] = s
        s = 0.0
        for k in range(m):
            s += A[k, i] * r[k]
        g[i] = s


@_jit
def _box(limits: np.ndarray, q: np.ndarray, idx: np.ndarray, step: np.ndarray, lb: np.ndarray, ub: np.ndarray):
    """``lb = clip(lower - q[idx], -step, step)``, ``ub = clip(upper - q[idx], -step, step)``."""
    for j in range(idx.shape[0]):
        qj = q[idx[j]]
        lo = limits[0, j] - qj
        hi = limits[1, j] - qj
        s = step[j]
        lb[j] = -s if lo < -s else (s if lo > s else lo)
        ub[j] = -s if hi < -s else (s if hi > s else hi)


@_jit
def pinch_qp(
    s: float,
    Jt: np.ndarray,
    Ji: np.ndarray,
    pt: np.ndarray,
    pi: np.ndarray,
    q: np.ndarray,
    dq_prev: np.ndarray,
    ip: np.ndarray,
    path: np.ndarray,
    steps: np.ndarray,
    path_s0: float,
    path_ds: float,
    coef: np.ndarray,
    limits: np.ndarray,
    vstep: np.ndarray,
    A: np.ndarray,
    r: np.ndarray,
    H_low: np.ndarray,
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    point: np.ndarray,
) -> None:
    """Build the pinch QP of a tick (see :class:`~p2popt.control.controller.TeleopController`).

    Path: ``point = [q_path(s) | p_t*(s) | p_i*(s)]`` (``(n_p + 6,)``) interpolated linearly in the node
    table ``path`` ``(K, n_p + 6)`` with ``steps = diff(path)`` ``(max(K-1, 1), n_p + 6)``, spacing
    ``path_ds`` from ``path_s0``. Least squares ``||A dq + r||^2`` over the thumb/index joints ``ip``
    ``(n_p,)``: rows 0-2 ``Jt[:3, ip]``, rows 3-5 ``Ji[:3, ip]`` (Jacobians ``(6, nv)``, LOCAL_WORLD_ALIGNED)
    with ``r[:6] = [pt; pi] - [p_t*; p_i*]`` (each tip's error clamped to ``coef[3]`` [m] when the pair
    exceeds it); ``r[6:6+n_p] = coef[0] dq_prev[ip]``, ``r[6+n_p:6+2n_p] = coef[1] (q[ip] - q_path)``, the
    last ``n_p`` residuals zero (rows of ``A`` below 6 are constant, ``H_low`` their Gram matrix).
    ``coef = [-sqrt(w_smooth)/c, sqrt(w_post)/c, unused, max_tip_step]``. Bounds as :func:`_box`.
    """
    npv = ip.shape[0]
    # path interpolation (s is already clamped to the path's range)
    x = (s - path_s0) / path_ds
    k = int(x)
    last = steps.shape[0] - 1
    if k > last:
        k = last
    if k < 0:
        k = 0
    f = x - k
    if path.shape[0] == 1:
        f = 0.0
    for j in range(point.shape[0]):
        point[j] = path[k, j] + f * steps[k, j]
    # tip rows
    for j in range(npv):
        c = ip[j]
        for a in range(3):
            A[a, j] = Jt[a, c]
            A[3 + a, j] = Ji[a, c]
    e2t = 0.0
    e2i = 0.0
    for a in range(3):
        rt = pt[a] - point[npv + a]
        ri = pi[a] - point[npv + 3 + a]
        r[a] = rt
        r[3 + a] = ri
        e2t += rt * rt
        e2i += ri * ri
    m2 = coef[3] * coef[3]
    if e2t + e2i > m2:  # one of the tips is more than max_tip_step off: clamp each
        if e2t > m2:
            sc = math.sqrt(m2 / e2t)
            for a in range(3):
                r[a] *= sc
        if e2i > m2:
            sc = math.sqrt(m2 / e2i)
            for a in range(3):
                r[3 + a] *= sc
    for j in range(npv):
        c = ip[j]
        r[6 + j] = coef[0] * dq_prev[c]
        r[6 + npv + j] = coef[1] * (q[c] - point[j])
        r[6 + 2 * npv + j] = 0.0
    # the 6 tip rows on top, as a run-time count (a literal 6 would compile a second _normal_equations)
    _normal_equations(A, r, r.shape[0] - 3 * npv, H_low, H, g)
    _box(limits, q, ip, vstep, lb, ub)


@_jit
def retarget_qp(
    kp: np.ndarray,
    J_tips: np.ndarray,
    P_tips: np.ndarray,
    q: np.ndarray,
    dq_prev: np.ndarray,
    D: np.ndarray,
    S_w: np.ndarray,
    offset_w: np.ndarray,
    W_T: np.ndarray,
    w_k3: np.ndarray,
    neg_sw: float,
    all_idx: np.ndarray,
    limits: np.ndarray,
    vstep: np.ndarray,
    R: np.ndarray,
    T: np.ndarray,
    A: np.ndarray,
    r: np.ndarray,
    H_low: np.ndarray,
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> bool:
    """Build the vector-retargeting QP of a tick; ``False`` when the operator palm is degenerate.

    Operator vectors ``V = D kp`` ``(k, 3)`` (tracker frame) become robot-frame targets
    ``T = w ∘ (V R W_T)`` with ``R = operator_frame(kp)`` and ``W_T = (scale wrist_R_hand)^T``. The robot
    fingertips' stacked translational Jacobians ``J_tips`` ``(3 n_f, n)`` (rows ``3f..3f+2``: finger ``f``)
    and positions ``P_tips`` ``(3 n_f,)`` give ``A[:3k] = S_w J_tips``,
    ``r[:3k] = S_w P_tips - offset_w - vec(T)``, ``r[3k:3k+n] = neg_sw dq_prev``, the rest zero. Then the
    normal equations (:func:`_normal_equations`) and the bounds (:func:`_box`). Arrays, not tuples of
    per-finger arrays, so one compiled version serves every hand.
    """
    if not retarget_targets(kp, D, W_T, w_k3, R, T):
        return False
    _retarget_rows(q, dq_prev, S_w, offset_w, T, neg_sw, all_idx, limits, vstep, J_tips, P_tips, A, r, H_low, H, g,
                   lb, ub)
    return True


@_jit
def retarget_targets(kp: np.ndarray, D: np.ndarray, W_T: np.ndarray, w_k3: np.ndarray, R: np.ndarray,
                     T: np.ndarray) -> bool:
    """The robot-frame target vectors ``T`` of :func:`retarget_qp`; ``False`` for a degenerate palm."""
    if not operator_frame_into(kp, R):
        return False
    nk = D.shape[0]
    for v in range(nk):
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        for i in range(kp.shape[0]):
            d = D[v, i]
            if d != 0.0:
                t0 += d * kp[i, 0]
                t1 += d * kp[i, 1]
                t2 += d * kp[i, 2]
        h0 = t0 * R[0, 0] + t1 * R[1, 0] + t2 * R[2, 0]
        h1 = t0 * R[0, 1] + t1 * R[1, 1] + t2 * R[2, 1]
        h2 = t0 * R[0, 2] + t1 * R[1, 2] + t2 * R[2, 2]
        for a in range(3):
            T[v, a] = w_k3[v, a] * (h0 * W_T[0, a] + h1 * W_T[1, a] + h2 * W_T[2, a])
    return True


@_jit
def _retarget_rows(q, dq_prev, S_w, offset_w, T, neg_sw, all_idx, limits, vstep, J_tips, P_tips, A, r, H_low, H, g,
                   lb, ub):
    """The least-squares rows, normal equations and bounds of :func:`retarget_qp` from the stacked
    fingertip Jacobians ``J_tips`` and positions ``P_tips``.
    """
    n = q.shape[0]
    k3 = S_w.shape[0]
    for i in range(k3):
        s = -offset_w[i] - T[i // 3, i % 3]
        for c in range(n):
            A[i, c] = 0.0
        for j in range(S_w.shape[1]):
            w = S_w[i, j]
            if w != 0.0:
                s += w * P_tips[j]
                for c in range(n):
                    A[i, c] += w * J_tips[j, c]
        r[i] = s
    for c in range(n):
        r[k3 + c] = neg_sw * dq_prev[c]
    for i in range(k3 + n, r.shape[0]):
        r[i] = 0.0
    _normal_equations(A, r, k3, H_low, H, g)
    _box(limits, q, all_idx, vstep, lb, ub)


@_jit
def integrate(
    q: np.ndarray, x: np.ndarray, idx: np.ndarray, lower: np.ndarray, upper: np.ndarray,
    dq_prev: np.ndarray, q_new: np.ndarray, out: np.ndarray,
) -> bool:
    """``q_new = clip(q + dq, lower, upper)`` with ``dq[idx] = x`` and zero elsewhere, copied into ``out``
    (which may be ``q_new``); then ``dq_prev = q_new - q``. Returns ``False`` (writing nothing) if ``x``
    holds NaN/inf.
    """
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return False
    for i in range(q.shape[0]):
        q_new[i] = q[i]
    for j in range(idx.shape[0]):
        c = idx[j]
        v = q[c] + x[j]
        q_new[c] = lower[c] if v < lower[c] else (upper[c] if v > upper[c] else v)
    for i in range(q.shape[0]):
        dq_prev[i] = q_new[i] - q[i]
        out[i] = q_new[i]
    return True


@_jit
def _solve_free(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, state: np.ndarray, x: np.ndarray,
                L: np.ndarray, free: np.ndarray) -> bool:
    """The minimiser of ``1/2 x^T H x + g^T x`` with the variables of ``state`` -1/+1 fixed at ``lb``/``ub``,
    written into ``x``; ``False`` if ``H`` restricted to the free variables is not positive definite.
    """
    n = H.shape[0]
    m = 0
    for i in range(n):
        if state[i] == 0:
            free[m] = i
            m += 1
        else:
            x[i] = lb[i] if state[i] < 0 else ub[i]
    # Cholesky H_FF = L L^T (lower triangle of L), right-hand side -(g_F + H_FW x_W) in column m of L's rows
    for a in range(m):
        i = free[a]
        s = -g[i]
        for j in range(n):
            if state[j] != 0:
                s -= H[i, j] * x[j]
        x[i] = s  # rhs, replaced by the solution below
    for a in range(m):
        ia = free[a]
        for b in range(a + 1):
            ib = free[b]
            s = H[ia, ib]
            for k in range(b):
                s -= L[a, k] * L[b, k]
            if a == b:
                if not s > 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, b] = s / L[b, b]
    for a in range(m):  # forward: L y = rhs
        s = x[free[a]]
        for k in range(a):
            s -= L[a, k] * x[free[k]]
        x[free[a]] = s / L[a, a]
    for a in range(m - 1, -1, -1):  # backward: L^T z = y
        s = x[free[a]]
        for k in range(a + 1, m):
            s -= L[k, a] * x[free[k]]
        x[free[a]] = s / L[a, a]
    return True


@_jit
def box_qp(H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray, x: np.ndarray, xn: np.ndarray,
           state: np.ndarray, L: np.ndarray, free: np.ndarray, max_iter: int) -> int:
    """Exact minimiser of ``1/2 x^T H x + g^T x`` s.t. ``lb <= x <= ub`` (``H`` ``(n, n)`` symmetric
    positive definite, ``lb <= ub``) by a primal active-set method, written into ``x`` ``(n,)``.

    Start: the unconstrained minimiser clipped into the box, the clipped variables fixed at their
    bounds. Each iteration minimises over the free variables with the fixed ones at their bounds
    (a Cholesky solve); if that point leaves the box, step to the first bound hit and fix that
    variable; otherwise, if a fixed variable's multiplier has the wrong sign (the gradient ``H x + g``
    pulls it into the box), release the worst one; else ``x`` satisfies the KKT conditions and is the
    solution. The cost decreases strictly every iteration, so the method terminates.

    Workspace: ``xn`` ``(n,)``, ``state`` int64 ``(n,)``, ``L`` ``(n, n)``, ``free`` int64 ``(n,)``.

    Returns:
        The iterations (>= 1) on success; -1 when ``max_iter`` was reached, -2 when ``H`` is not
        positive definite or the data are not finite (``x`` is then unusable).
    """
    n = H.shape[0]
    scale = 1.0
    for i in range(n):
        if not (math.isfinite(g[i]) and math.isfinite(lb[i]) and math.isfinite(ub[i])) or lb[i] > ub[i]:
            return -2
        if abs(g[i]) > scale:
            scale = abs(g[i])
        state[i] = 0
    tol = 1e-13 * scale
    if not _solve_free(H, g, lb, ub, state, xn, L, free):
        return -2
    for i in range(n):
        v = xn[i]
        if v <= lb[i]:
            state[i] = -1
            x[i] = lb[i]
        elif v >= ub[i]:
            state[i] = 1
            x[i] = ub[i]
        else:
            x[i] = v
    for it in range(1, max_iter + 1):
        if not _solve_free(H, g, lb, ub, state, xn, L, free):
            return -2
        alpha = 1.0
        block = -1
        side = 0
        for i in range(n):
            if state[i] != 0:
                continue
            p = xn[i] - x[i]
            if p < 0.0 and xn[i] < lb[i]:
                a = (lb[i] - x[i]) / p
                if a < alpha:
                    alpha, block, side = a, i, -1
            elif p > 0.0 and xn[i] > ub[i]:
                a = (ub[i] - x[i]) / p
                if a < alpha:
                    alpha, block, side = a, i, 1
        if block >= 0:
            if alpha < 0.0:
                alpha = 0.0
            for i in range(n):
                if state[i] == 0:
                    x[i] += alpha * (xn[i] - x[i])
            state[block] = side
            x[block] = lb[block] if side < 0 else ub[block]
            continue
        for i in range(n):
            x[i] = xn[i]
        worst = -1
        worst_v = tol
        for i in range(n):
            if state[i] == 0 or lb[i] == ub[i]:
                continue
            grad = g[i]
            for j in range(n):
                grad += H[i, j] * x[j]
            v = -grad if state[i] < 0 else grad  # > 0: the bound holds x back from a lower cost
            if v > worst_v:
                worst_v, worst = v, i
        if worst < 0:
            for i in range(n):
                if not math.isfinite(x[i]):
                    return -2
            return it
        state[worst] = 0
    return -1


@_jit
def point_jacobians(J: np.ndarray, rots: tuple, trans: tuple, local: np.ndarray, mask: np.ndarray,
                    J_out: np.ndarray, P_out: np.ndarray) -> None:
    """Positions and translational Jacobians of points fixed to joints, from one
    ``computeJointJacobians``.

    ``J`` ``(6, nv)``: the joints' world-frame Jacobian columns (``data.J``: linear velocity of the
    point at the origin, then angular velocity); ``rots[f]`` ``(3, 3)`` / ``trans[f]`` ``(3,)``: the
    placement of point ``f``'s parent joint (``data.oMi``); ``local`` ``(k, 3)``: the point in that
    joint's frame; ``mask`` ``(k, nv)``: 1 for the columns of the joint's supporting joints.
    Writes ``P_out[f] = R t_local + t`` and ``J_out[f] = mask ∘ (J_v + J_w × p)`` (``(3, nv)``, the
    ``LOCAL_WORLD_ALIGNED`` linear rows of Pinocchio's frame Jacobian).
    """
    nv = J.shape[1]
    for f in range(local.shape[0]):
        R = rots[f]
        t = trans[f]
        p0 = R[0, 0] * local[f, 0] + R[0, 1] * local[f, 1] + R[0, 2] * local[f, 2] + t[0]
        p1 = R[1, 0] * local[f, 0] + R[1, 1] * local[f, 1] + R[1, 2] * local[f, 2] + t[1]
        p2 = R[2, 0] * local[f, 0] + R[2, 1] * local[f, 1] + R[2, 2] * local[f, 2] + t[2]
        P_out[f, 0] = p0
        P_out[f, 1] = p1
        P_out[f, 2] = p2
        for c in range(nv):
            if mask[f, c] == 0.0:
                J_out[f, 0, c] = 0.0
                J_out[f, 1, c] = 0.0
                J_out[f, 2, c] = 0.0
                continue
            w0, w1, w2 = J[3, c], J[4, c], J[5, c]
            J_out[f, 0, c] = J[0, c] + w1 * p2 - w2 * p1
            J_out[f, 1, c] = J[1, c] + w2 * p0 - w0 * p2
            J_out[f, 2, c] = J[2, c] + w0 * p1 - w1 * p0


@_jit
def chain_points(q: np.ndarray, parent: np.ndarray, jtype: np.ndarray, axis: np.ndarray, R0: np.ndarray,
                 p0: np.ndarray, qidx: np.ndarray, pj: np.ndarray, pl: np.ndarray, psup: np.ndarray,
                 oR: np.ndarray, op: np.ndarray, J: np.ndarray, P: np.ndarray) -> None:
    """Forward kinematics of a fixed-base chain of revolute/prismatic joints and the positions and
    translational Jacobians of points fixed to its joints (what Pinocchio's ``computeJointJacobians``
    + ``getFrameJacobian(LOCAL_WORLD_ALIGNED)[:3]`` give, in one call).

    Joints ``j = 1..nj-1`` in topological order (joint 0 is the fixed base): ``parent`` ``(nj,)``,
    ``jtype`` ``(nj,)`` (0 revolute, 1 prismatic), unit ``axis`` ``(nj, 3)`` in the joint frame, fixed
    placement in the parent joint's frame ``R0`` ``(nj, 3, 3)``, ``p0`` ``(nj, 3)`` [m], configuration
    index ``qidx`` ``(nj,)``. ``oMi[j] = oMi[parent] * (R0, p0) * motion(axis, q[qidx[j]])`` lands in
    ``oR`` ``(nj, 3, 3)``, ``op`` ``(nj, 3)``. Points: parent joint ``pj`` ``(k,)``, position in its frame
    ``pl`` ``(k, 3)``, ``psup`` ``(k, nj)`` 1 for the joints supporting it. Writes ``P[3f:3f+3]`` (the
    point) and ``J[3f:3f+3]`` ``(3, n)``: ``w_j x (p - o_j)`` for a revolute joint with world axis
    ``w_j`` through ``o_j``, ``w_j`` for a prismatic one.
    """
    nj = parent.shape[0]
    Rp = np.empty((3, 3))
    Rq = np.empty((3, 3))
    p = np.empty(3)
    for a in range(3):
        for b in range(3):
            oR[0, a, b] = 1.0 if a == b else 0.0
        op[0, a] = 0.0
    for j in range(1, nj):
        pa = parent[j]
        for a in range(3):
            for b in range(3):
                Rp[a, b] = oR[pa, a, 0] * R0[j, 0, b] + oR[pa, a, 1] * R0[j, 1, b] + oR[pa, a, 2] * R0[j, 2, b]
            op[j, a] = oR[pa, a, 0] * p0[j, 0] + oR[pa, a, 1] * p0[j, 1] + oR[pa, a, 2] * p0[j, 2] + op[pa, a]
        x = q[qidx[j]]
        u0, u1, u2 = axis[j, 0], axis[j, 1], axis[j, 2]
        if jtype[j] == 0:
            c = math.cos(x)
            s = math.sin(x)
            t = 1.0 - c
            Rq[0, 0] = c + t * u0 * u0
            Rq[0, 1] = t * u0 * u1 - s * u2
            Rq[0, 2] = t * u0 * u2 + s * u1
            Rq[1, 0] = t * u1 * u0 + s * u2
            Rq[1, 1] = c + t * u1 * u1
            Rq[1, 2] = t * u1 * u2 - s * u0
            Rq[2, 0] = t * u2 * u0 - s * u1
            Rq[2, 1] = t * u2 * u1 + s * u0
            Rq[2, 2] = c + t * u2 * u2
            for a in range(3):
                for b in range(3):
                    oR[j, a, b] = Rp[a, 0] * Rq[0, b] + Rp[a, 1] * Rq[1, b] + Rp[a, 2] * Rq[2, b]
        else:
            for a in range(3):
                for b in range(3):
                    oR[j, a, b] = Rp[a, b]
                op[j, a] += (Rp[a, 0] * u0 + Rp[a, 1] * u1 + Rp[a, 2] * u2) * x
    n = J.shape[1]
    for f in range(pj.shape[0]):
        jf = pj[f]
        for a in range(3):
            p[a] = oR[jf, a, 0] * pl[f, 0] + oR[jf, a, 1] * pl[f, 1] + oR[jf, a, 2] * pl[f, 2] + op[jf, a]
            P[3 * f + a] = p[a]
            for c in range(n):
                J[3 * f + a, c] = 0.0
        for k in range(1, nj):
            if psup[f, k] == 0.0:
                continue
            w0 = oR[k, 0, 0] * axis[k, 0] + oR[k, 0, 1] * axis[k, 1] + oR[k, 0, 2] * axis[k, 2]
            w1 = oR[k, 1, 0] * axis[k, 0] + oR[k, 1, 1] * axis[k, 1] + oR[k, 1, 2] * axis[k, 2]
            w2 = oR[k, 2, 0] * axis[k, 0] + oR[k, 2, 1] * axis[k, 1] + oR[k, 2, 2] * axis[k, 2]
            c = qidx[k]
            if jtype[k] == 0:
                d0, d1, d2 = p[0] - op[k, 0], p[1] - op[k, 1], p[2] - op[k, 2]
                J[3 * f, c] += w1 * d2 - w2 * d1
                J[3 * f + 1, c] += w2 * d0 - w0 * d2
                J[3 * f + 2, c] += w0 * d1 - w1 * d0
            else:
                J[3 * f, c] += w0
                J[3 * f + 1, c] += w1
                J[3 * f + 2, c] += w2
