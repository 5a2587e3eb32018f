"""Compiled (numba) distance kernels between convex bodies: GJK with signed-volume sub-simplices.

Each body is a *core* ``C`` grown by a radius ``r >= 0`` (the Minkowski sum ``C + B(r)``), the core
given by its support function ``s_C(d) = argmax_{x in C} d^T x`` in its own frame, placed by a pose
``(R, t)``: world support ``s(d) = R s_C(R^T d) + t``. Kinds (:data:`POLYTOPE` ... :data:`CYLINDER`):

* polytope: a vertex set ``V`` (box corners, a convex mesh's vertices, an object piece's hull, the
  latter in the world frame with the identity pose), ``s(d) = argmax_{v in V} d^T v``;
* box: half extents ``h``, ``s(d) = sign(d) * h`` (componentwise);
* sphere: the point ``0`` grown by ``r``;
* capsule: the segment ``z in [-h_z, h_z]`` grown by ``r``;
* cylinder (solid, axis ``z``, radius ``rho = h_x``, half length ``h_z``, no growth):
  ``s(d) = (rho d_xy / |d_xy|, sign(d_z) h_z)``.

**Distance.** For two bodies ``A = C_A + B(r_A)``, ``B = C_B + B(r_B)`` whose cores are apart, the
distance is ``||v*|| - r_A - r_B`` where ``v*`` is the point of least norm of the Minkowski difference
``D = C_A - C_B`` (support ``s_D(d) = s_A(d) - s_B(-d)``), with witness points ``p_A = a* - r_A n``,
``p_B = b* + r_B n``, ``n = v* / ||v*||`` (from ``B`` toward ``A``), ``a*, b*`` the core points whose
difference is ``v*``. ``v*`` is found by the Gilbert-Johnson-Keerthi iteration (Gilbert, Johnson and
Keerthi 1988): keep a simplex ``W`` of at most four points of ``D`` and ``v`` = its point of least
norm; add ``w = s_D(-v)``; replace ``W`` by the smallest sub-simplex whose hull holds the point of
least norm of ``conv(W + w)``, with barycentric weights ``lambda`` (``v = sum lambda_i w_i``). The
sub-simplex is chosen by *signed volumes* (Montanari, Petrinic and Barbieri 2017): the barycentric
coordinates of the origin's projection on the simplex's affine hull are ratios of signed volumes
(a tetrahedron: ``det[w_j, w_k, w_l]`` style 3x3 determinants; a triangle: signed areas in the
coordinate plane where its normal is largest; a segment: the projection parameter); when they all
share the sign of the whole, the projection is inside, otherwise the nearest point lies on a face
opposite a vertex of the wrong sign, searched recursively, keeping the nearest. A tetrahedron
holding the origin means the cores overlap. The iteration stops when the duality gap
``||v||^2 - v^T w`` falls below ``GJK_REL_TOL ||v||^2`` or ``GJK_ABS_TOL ||v||`` (then ``||v|| - dist`` is
below ``GJK_REL_TOL ||v||`` or ``GJK_ABS_TOL``),
when ``w`` is already in ``W`` or ``v`` stops shrinking (exact for polytopes up to round-off), or
after ``GJK_MAX_ITER`` iterations.

A polytope's support is found by a full scan of its vertices (a few hundred at most here).

**Table.** The half-space ``z <= 0``: the body's lowest point is its support in ``-z`` less its radius,
``p = s(-e_z) - r e_z``; the signed distance is ``p_z`` (negative below the plane), the table's point
``(p_x, p_y, 0)``.

Results per pair: the signed distance [m] (exact while the cores are apart; ``-r_A - r_B`` with
status :data:`OVERLAP` when they are not, where only an upper bound is known) and both witness points
(world frame, metres). The uncompiled functions are ``kernel.py_func``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "BOX",
    "CAPSULE",
    "CYLINDER",
    "OK",
    "OVERLAP",
    "POLYTOPE",
    "SPHERE",
    "TABLE",
    "edge_graph",
    "pair_distances",
    "warm_up",
]

#: the entry point is cached on disk with the helpers compiled into it; the helpers are not cached on their own
_jit = numba.njit(nogil=True, boundscheck=False)
_entry = numba.njit(cache=True, nogil=True, boundscheck=False)

#: body kinds
POLYTOPE, BOX, SPHERE, CAPSULE, CYLINDER = 0, 1, 2, 3, 4
#: the second body index of a pair against the table ``z <= 0``
TABLE = -1
#: pair status: the cores are apart (distance exact), the cores overlap (an upper bound only)
OK, OVERLAP = 0, 1
#: GJK stops when ``||v||^2 - v^T w <= GJK_REL_TOL * ||v||^2`` ...
GJK_REL_TOL = 1e-13
#: ... or below ``GJK_ABS_TOL ||v||`` (then ``||v|| - dist <= GJK_ABS_TOL`` [m]) ...
GJK_ABS_TOL = 1e-11
#: ... or after this many iterations
GJK_MAX_ITER = 128
#: cores closer than this [m] count as overlapping
CORE_EPS = 1e-12


@_jit
def _support(b, d0, d1, d2, kind, half, vstart, vend, V, nstart, nbr, poses, out, start):
    """World support point of body ``b``'s core in world direction ``(d0, d1, d2)`` into ``out (3,)``;
    returns the polytope vertex it is (``start``: where a polytope's walk starts, -1 for a full scan).
    """
    R = poses[b]
    # direction in the body frame: R^T d
    l0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
    l1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
    l2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
    k = kind[b]
    arg = -1
    if k == POLYTOPE:
        if start < 0 or nstart[vstart[b]] == nstart[vend[b]]:
            best, arg = -np.inf, vstart[b]
            for v in range(vstart[b], vend[b]):
                s = V[v, 0] * l0 + V[v, 1] * l1 + V[v, 2] * l2
                if s > best:
                    best, arg = s, v
        else:  # walk the edge graph to a vertex no neighbour of which is higher: the maximum
            arg = start
            best = V[arg, 0] * l0 + V[arg, 1] * l1 + V[arg, 2] * l2
            moved = True
            while moved:
                moved = False
                for e in range(nstart[arg], nstart[arg + 1]):
                    u = nbr[e]
                    s = V[u, 0] * l0 + V[u, 1] * l1 + V[u, 2] * l2
                    if s > best:
                        best, arg, moved = s, u, True
        x, y, z = V[arg, 0], V[arg, 1], V[arg, 2]
    elif k == BOX:
        x = half[b, 0] if l0 >= 0.0 else -half[b, 0]
        y = half[b, 1] if l1 >= 0.0 else -half[b, 1]
        z = half[b, 2] if l2 >= 0.0 else -half[b, 2]
    elif k == SPHERE:
        x, y, z = 0.0, 0.0, 0.0
    elif k == CAPSULE:
        x, y = 0.0, 0.0
        z = half[b, 2] if l2 >= 0.0 else -half[b, 2]
    else:  # CYLINDER
        rxy = math.sqrt(l0 * l0 + l1 * l1)
        if rxy > 0.0:
            x, y = half[b, 0] * l0 / rxy, half[b, 0] * l1 / rxy
        else:
            x, y = 0.0, 0.0
        z = half[b, 2] if l2 >= 0.0 else -half[b, 2]
    out[0] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + R[0, 3]
    out[1] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + R[1, 3]
    out[2] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + R[2, 3]
    return arg


@_jit
def _combine(W, lam, n, v):
    """``v = sum_i lam_i W_i`` over the first ``n`` simplex points; returns ``||v||^2``."""
    v[0] = v[1] = v[2] = 0.0
    for i in range(n):
        v[0] += lam[i] * W[i, 0]
        v[1] += lam[i] * W[i, 1]
        v[2] += lam[i] * W[i, 2]
    return v[0] * v[0] + v[1] * v[1] + v[2] * v[2]


@_jit
def _norm2_of(W, lam, n):
    x = y = z = 0.0
    for m in range(n):
        x += lam[m] * W[m, 0]
        y += lam[m] * W[m, 1]
        z += lam[m] * W[m, 2]
    return x * x + y * y + z * z


@_jit
def _s1d(W, i, j, lam):
    """Least-norm point of segment ``W_i W_j``: weights into ``lam[i], lam[j]`` (others untouched)."""
    t0, t1, t2 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
    tt = t0 * t0 + t1 * t1 + t2 * t2
    if tt <= 0.0:
        lam[i], lam[j] = 1.0, 0.0
        return
    u = -(W[i, 0] * t0 + W[i, 1] * t1 + W[i, 2] * t2) / tt
    if u <= 0.0:
        lam[i], lam[j] = 1.0, 0.0
    elif u >= 1.0:
        lam[i], lam[j] = 0.0, 1.0
    else:
        lam[i], lam[j] = 1.0 - u, u


@_jit
def _keep_nearer(W, cand, n, lam, best):
    """Copy the weights ``cand`` into ``lam`` when their point is nearer the origin than ``best`` (a
    squared norm); returns the new best.
    """
    vv = _norm2_of(W, cand, n)
    if vv < best:
        for m in range(4):
            lam[m] = cand[m]
        return vv
    return best


@_jit
def _edge_into(W, n, i, j, lam, best, tmp):
    """Least-norm point of segment ``W_i W_j`` into ``lam`` (zeros elsewhere) when nearer than
    ``best`` (a squared norm); returns the new best.
    """
    for m in range(4):
        tmp[m] = 0.0
    _s1d(W, i, j, tmp)
    return _keep_nearer(W, tmp, n, lam, best)


@_jit
def _s2d(W, n, i, j, k, lam, tmp):
    """Least-norm point of triangle ``W_i W_j W_k``: weights into ``lam[i], lam[j], lam[k]``, the
    other entries set to zero.
    """
    for m in range(4):
        lam[m] = 0.0
    e10, e11, e12 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
    e20, e21, e22 = W[k, 0] - W[i, 0], W[k, 1] - W[i, 1], W[k, 2] - W[i, 2]
    nx = e11 * e22 - e12 * e21
    ny = e12 * e20 - e10 * e22
    nz = e10 * e21 - e11 * e20
    nn = nx * nx + ny * ny + nz * nz
    if nn <= 1e-24 * (e10 * e10 + e11 * e11 + e12 * e12) * (e20 * e20 + e21 * e21 + e22 * e22):
        best = _edge_into(W, n, i, j, lam, np.inf, tmp)  # degenerate (collinear): the best edge
        best = _edge_into(W, n, j, k, lam, best, tmp)
        _edge_into(W, n, i, k, lam, best, tmp)
        return
    # the origin projected on the plane, and the coordinate plane where the normal is largest
    s = (nx * W[i, 0] + ny * W[i, 1] + nz * W[i, 2]) / nn
    anx, any_, anz = abs(nx), abs(ny), abs(nz)
    if anx >= any_ and anx >= anz:
        x, y = 1, 2
        px, py = ny * s, nz * s
    elif any_ >= anz:
        x, y = 2, 0
        px, py = nz * s, nx * s
    else:
        x, y = 0, 1
        px, py = nx * s, ny * s
    ax, ay, bx, by, cx, cy = W[i, x], W[i, y], W[j, x], W[j, y], W[k, x], W[k, y]
    # signed areas (cyclic axes, so the whole one is the normal's largest component)
    mu = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    ca = (bx - px) * (cy - py) - (by - py) * (cx - px)
    cb = (px - ax) * (cy - ay) - (py - ay) * (cx - ax)
    cc = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    if ca * mu >= 0.0 and cb * mu >= 0.0 and cc * mu >= 0.0:
        lam[i], lam[j], lam[k] = ca / mu, cb / mu, cc / mu
        return
    best = np.inf
    if ca * mu < 0.0:
        best = _edge_into(W, n, j, k, lam, best, tmp)
    if cb * mu < 0.0:
        best = _edge_into(W, n, i, k, lam, best, tmp)
    if cc * mu < 0.0:
        _edge_into(W, n, i, j, lam, best, tmp)


@_jit
def _det3(W, i, j, k):
    return (W[i, 0] * (W[j, 1] * W[k, 2] - W[j, 2] * W[k, 1]) - W[i, 1] * (W[j, 0] * W[k, 2] - W[j, 2] * W[k, 0])
            + W[i, 2] * (W[j, 0] * W[k, 1] - W[j, 1] * W[k, 0]))


@_jit
def _d2(W, i, j):
    return (W[j, 0] - W[i, 0]) ** 2 + (W[j, 1] - W[i, 1]) ** 2 + (W[j, 2] - W[i, 2]) ** 2


@_jit
def _face_into(W, i, j, k, lam, best, tri, tmp):
    _s2d(W, 4, i, j, k, tri, tmp)
    return _keep_nearer(W, tri, 4, lam, best)


@_jit
def _s3d(W, lam, tri, tmp):
    """Least-norm point of tetrahedron ``W_0..W_3``: weights into ``lam``; returns ``True`` when the
    origin is inside (all four weights positive).
    """
    # signed volumes of the tetrahedra with the origin in place of each vertex
    va = _det3(W, 1, 2, 3)
    vb = -_det3(W, 0, 2, 3)
    vc = _det3(W, 0, 1, 3)
    vd = -_det3(W, 0, 1, 2)
    vol = va + vb + vc + vd
    scale = math.sqrt(_d2(W, 0, 1) * _d2(W, 0, 2) * _d2(W, 0, 3))
    degenerate = abs(vol) <= 1e-12 * scale
    fa, fb, fc, fd = va * vol < 0.0, vb * vol < 0.0, vc * vol < 0.0, vd * vol < 0.0
    if not degenerate and not (fa or fb or fc or fd):
        lam[0], lam[1], lam[2], lam[3] = va / vol, vb / vol, vc / vol, vd / vol
        return True
    best = np.inf
    if degenerate or fa:
        best = _face_into(W, 1, 2, 3, lam, best, tri, tmp)
    if degenerate or fb:
        best = _face_into(W, 0, 2, 3, lam, best, tri, tmp)
    if degenerate or fc:
        best = _face_into(W, 0, 1, 3, lam, best, tri, tmp)
    if degenerate or fd:
        _face_into(W, 0, 1, 2, lam, best, tri, tmp)
    return False


@_jit
def _gjk(ba, bb, kind, half, vstart, vend, V, nstart, nbr, poses, out_a, out_b, S, L, P):
    """Least-norm point of ``C_a - C_b`` (cores of bodies ``ba``, ``bb``): returns ``(||v||, overlap)``
    with the core witness points into ``out_a``, ``out_b`` (``S (6, 4, 3)``, ``L (4, 4)``, ``P (3, 3)``:
    scratch).
    """
    W, A, B, W2, A2, B2 = S[0], S[1], S[2], S[3], S[4], S[5]
    lam, lam2, tri, tmp = L[0], L[1], L[2], L[3]
    v, sa, sb = P[0], P[1], P[2]
    # start from the centres' difference
    d0 = poses[ba, 0, 3] - poses[bb, 0, 3]
    d1 = poses[ba, 1, 3] - poses[bb, 1, 3]
    d2 = poses[ba, 2, 3] - poses[bb, 2, 3]
    if d0 * d0 + d1 * d1 + d2 * d2 <= 0.0:
        d0 = 1.0
    ia = _support(ba, -d0, -d1, -d2, kind, half, vstart, vend, V, nstart, nbr, poses, sa, vstart[ba])
    ib = _support(bb, d0, d1, d2, kind, half, vstart, vend, V, nstart, nbr, poses, sb, vstart[bb])
    for c in range(3):
        A[0, c], B[0, c] = sa[c], sb[c]
        W[0, c] = sa[c] - sb[c]
    lam[0] = 1.0
    n = 1
    vv = _combine(W, lam, n, v)
    overlap = False
    for _ in range(GJK_MAX_ITER):
        if vv <= CORE_EPS * CORE_EPS:
            overlap = True
            break
        ia = _support(ba, -v[0], -v[1], -v[2], kind, half, vstart, vend, V, nstart, nbr, poses, sa, ia)
        ib = _support(bb, v[0], v[1], v[2], kind, half, vstart, vend, V, nstart, nbr, poses, sb, ib)
        w0, w1, w2 = sa[0] - sb[0], sa[1] - sb[1], sa[2] - sb[2]
        gap = vv - (v[0] * w0 + v[1] * w1 + v[2] * w2)
        if gap <= GJK_REL_TOL * vv or gap * gap <= GJK_ABS_TOL * GJK_ABS_TOL * vv:
            break
        dup = False
        for m in range(n):
            if W[m, 0] == w0 and W[m, 1] == w1 and W[m, 2] == w2:
                dup = True
        if dup:
            break
        # the simplex with w added; kept only when it brings v closer
        for m in range(n):
            for c in range(3):
                W2[m, c], A2[m, c], B2[m, c] = W[m, c], A[m, c], B[m, c]
        W2[n, 0], W2[n, 1], W2[n, 2] = w0, w1, w2
        for c in range(3):
            A2[n, c], B2[n, c] = sa[c], sb[c]
        n2 = n + 1
        for m in range(4):
            lam2[m] = 0.0
        inside = False
        if n2 == 2:
            _s1d(W2, 0, 1, lam2)
        elif n2 == 3:
            _s2d(W2, 3, 0, 1, 2, lam2, tmp)
        else:
            inside = _s3d(W2, lam2, tri, tmp)
        if inside:
            n = 4
            for m in range(4):
                lam[m] = lam2[m]
                for c in range(3):
                    A[m, c], B[m, c] = A2[m, c], B2[m, c]
            overlap = True
            break
        vv2 = _norm2_of(W2, lam2, n2)
        if vv2 >= vv:  # no progress (round-off): v is as near as it gets
            break
        # keep the sub-simplex with positive weights
        n = 0
        for m in range(n2):
            if lam2[m] > 0.0:
                for c in range(3):
                    W[n, c], A[n, c], B[n, c] = W2[m, c], A2[m, c], B2[m, c]
                lam[n] = lam2[m]
                n += 1
        vv = _combine(W, lam, n, v)
    for c in range(3):
        out_a[c] = 0.0
        out_b[c] = 0.0
        for m in range(n):
            out_a[c] += lam[m] * A[m, c]
            out_b[c] += lam[m] * B[m, c]
    if overlap:
        return 0.0, True
    return math.sqrt(vv), False


@_entry
def pair_distances(kind, radius, half, vstart, vend, V, nstart, nbr, poses, pa, pb, dist, wa, wb, status):
    """Signed distances and witness points of body pairs, one call for all of them.

    Args:
        kind: ``(n_bodies,)`` int64 body kinds.
        radius: ``(n_bodies,)`` growth radius [m] (sphere and capsule radius, else 0).
        half: ``(n_bodies, 3)`` box half extents; capsule ``(0, 0, half length)``; cylinder
            ``(radius, radius, half length)`` [m].
        vstart: ``(n_bodies,)`` int64 first vertex of a polytope in ``V``.
        vend: ``(n_bodies,)`` int64 one past its last vertex.
        V: ``(n_vertices, 3)`` polytope vertices in their bodies' frames [m].
        nstart: ``(n_vertices + 1,)`` int64 the polytopes' edge graphs (:func:`edge_graph`): vertex ``v``'s
            neighbours are ``nbr[nstart[v]:nstart[v + 1]]``; a polytope without edges is scanned in full.
        nbr: ``(n_edges,)`` int64 neighbour vertices.
        poses: ``(n_bodies, 4, 4)`` world poses.
        pa: ``(n_pairs,)`` int64 first body of each pair.
        pb: ``(n_pairs,)`` int64 second body; ``TABLE`` for the half-space ``z <= 0``.
        dist: ``(n_pairs,)`` out: signed distance [m] (an upper bound when ``status`` is ``OVERLAP``).
        wa: ``(n_pairs, 3)`` out: witness point on body ``pa`` [m].
        wb: ``(n_pairs, 3)`` out: witness point on the other body [m].
        status: ``(n_pairs,)`` int64 out: ``OK`` or ``OVERLAP``.
    """
    ca = np.empty(3)
    cb = np.empty(3)
    S, L, P = np.zeros((6, 4, 3)), np.zeros((4, 4)), np.zeros((3, 3))
    for k in range(pa.shape[0]):
        a, b = pa[k], pb[k]
        ra = radius[a]
        if b == TABLE:
            _support(a, 0.0, 0.0, -1.0, kind, half, vstart, vend, V, nstart, nbr, poses, ca, -1)
            z = ca[2] - ra
            dist[k] = z
            wa[k, 0], wa[k, 1], wa[k, 2] = ca[0], ca[1], z
            wb[k, 0], wb[k, 1], wb[k, 2] = ca[0], ca[1], 0.0
            status[k] = OK
            continue
        rb = radius[b]
        dc, overlap = _gjk(a, b, kind, half, vstart, vend, V, nstart, nbr, poses, ca, cb, S, L, P)
        if overlap:
            dist[k] = -ra - rb
            status[k] = OVERLAP
            for c in range(3):
                wa[k, c], wb[k, c] = ca[c], cb[c]
            continue
        status[k] = OK
        dist[k] = dc - ra - rb
        for c in range(3):
            nc = (ca[c] - cb[c]) / dc
            wa[k, c] = ca[c] - ra * nc
            wb[k, c] = cb[c] + rb * nc


def edge_graph(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The edge graph of a triangulated convex polytope: ``(nstart (n_vertices + 1,), nbr)`` with vertex
    ``v``'s neighbours ``nbr[nstart[v]:nstart[v + 1]]`` (int64). On a convex polytope whose vertices are
    all extreme points, a vertex that no neighbour exceeds in a direction is a maximum in that
    direction (the polytope lies in the vertex's cone of edges), so the support walk may stop there.
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.concatenate([e, e[:, ::-1]]), axis=0)
    nstart = np.zeros(n_vertices + 1, dtype=np.int64)
    np.add.at(nstart, e[:, 0] + 1, 1)
    return np.cumsum(nstart), np.ascontiguousarray(e[:, 1])


def warm_up() -> None:
    """Compile (or load from the disk cache) :func:`pair_distances` for its one signature."""
    kind = np.array([BOX, POLYTOPE], dtype=np.int64)
    radius = np.zeros(2)
    half = np.full((2, 3), 0.01)
    V = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]])
    nstart, nbr = edge_graph(np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]), 4)
    vstart = np.array([0, 0], dtype=np.int64)
    vend = np.array([0, 4], dtype=np.int64)
    poses = np.tile(np.eye(4), (2, 1, 1))
    poses[0, 2, 3] = 0.05
    pa = np.array([0, 0], dtype=np.int64)
    pb = np.array([1, TABLE], dtype=np.int64)
    out = np.empty(2), np.empty((2, 3)), np.empty((2, 3)), np.empty(2, dtype=np.int64)
    pair_distances(kind, radius, half, vstart, vend, V, nstart, nbr, poses, pa, pb, *out)
