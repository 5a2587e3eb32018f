"""Grasp metrics: grasp map, E_precise, wrench residual, antipodality and force closure.

Notation: ``k`` contacts with positions ``x_i`` (world, metres) and **inward** unit object normals
``c_i`` (pointing into the object, the direction a finger pushes). The grasp map with torques about
``origin`` is ``G = [I ... I; [x_1 - o]x ... [x_k - o]x]`` of shape ``(6, 3k)``, and the precision
energy of the paper is ``E_precise = ||G c||_2`` with ``c`` the stacked normals: zero exactly when
unit normal forces balance in force and torque (e.g. an antipodal pinch).
"""

from __future__ import annotations

import math

import numpy as np

try:  # the function from its own module: scipy.optimize's package imports all of scipy.optimize (~0.1 CPU s),
    # which the command line defers (p2popt.cli.deferred); the package's nnls is this same function
    from scipy.optimize._nnls import nnls
except ImportError:  # a SciPy that keeps it elsewhere
    from scipy.optimize import nnls


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` ``(3, 3)`` of ``v`` ``(3,)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def grasp_map(points: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
    """Grasp map ``G`` ``(6, 3k)`` of contact points ``(k, 3)`` with torques about ``origin``: block ``i``
    is ``[I; [x_i - o]x]`` (:func:`skew`).
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float)
    r = points - o
    k = len(points)
    G = np.zeros((6, 3 * k))
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    for d in range(3):
        G[d, d::3] = 1.0
    G[3, 1::3], G[3, 2::3] = -z, y
    G[4, 0::3], G[4, 2::3] = z, -x
    G[5, 0::3], G[5, 1::3] = -y, x
    return G


def e_precise(points: np.ndarray, normals_inward: np.ndarray, origin: np.ndarray | None = None) -> float:
    """``E_precise = ||G c||_2`` [-, mixes force (unitless) and torque (m) rows, as in the paper]."""
    c = np.asarray(normals_inward, dtype=float).reshape(-1)
    v = grasp_map(points, origin) @ c
    return math.sqrt(v.dot(v))  # what np.linalg.norm computes for a vector


def wrench_residual(
    points: np.ndarray, normals_inward: np.ndarray, origin: np.ndarray | None = None
) -> float:
    """Smallest net wrench of non-negative normal forces with mean 1.

    ``min_{f >= 0, sum f = k} ||sum_i f_i [c_i; (x_i - o) x c_i]||_2``: zero when pure normal forces
    can balance each other (no friction needed), as for an antipodal pinch.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    normals = np.atleast_2d(np.asarray(normals_inward, dtype=float))
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float)
    if points.shape != normals.shape:
        raise ValueError(f"wrench_residual: points {points.shape} and normals {normals.shape} differ")
    k = len(points)
    weight = 1e3  # enforces sum f = k strongly in the NNLS
    # column i: [c_i; (x_i - o) x c_i], the cross product as np.cross computes it, in the memory order
    # np.vstack of the transposes gives (a product's rounding depends on it)
    W = np.empty((6, k), order="F")
    W[:3] = normals.T
    r = points - o
    W[3] = r[:, 1] * normals[:, 2] - r[:, 2] * normals[:, 1]
    W[4] = r[:, 2] * normals[:, 0] - r[:, 0] * normals[:, 2]
    W[5] = r[:, 0] * normals[:, 1] - r[:, 1] * normals[:, 0]
    A = np.empty((7, k), order="F")
    A[:6], A[6] = W, weight
    b = np.zeros(7)
    b[6] = weight * k
    f, _ = nnls(A, b)
    v = W @ f
    return math.sqrt(v.dot(v))  # what np.linalg.norm computes for a vector


def antipodal_angles(
    p_thumb: np.ndarray, n_thumb_inward: np.ndarray, p_index: np.ndarray, n_index_inward: np.ndarray
) -> tuple[float, float]:
    """Angles [rad] between the pinch line and each inward normal.

    Returns ``(angle(n_thumb, x_index - x_thumb), angle(n_index, x_thumb - x_index))``; a pinch is
    inside the friction cones when both are below ``atan(mu)``.
    """
    line = np.asarray(p_index, dtype=float) - np.asarray(p_thumb, dtype=float)
    n = math.sqrt(line.dot(line))  # what np.linalg.norm computes for a vector
    if n < 1e-12:
        return float(np.pi), float(np.pi)
    line /= n
    a_t = np.arccos(_clip1(np.dot(_unit(n_thumb_inward), line)))
    a_i = np.arccos(_clip1(np.dot(_unit(n_index_inward), -line)))
    return float(a_t), float(a_i)


def normals_angle(n_a: np.ndarray, n_b: np.ndarray) -> float:
    """Angle [rad] between two normals (pi for an exactly antipodal pair)."""
    return float(np.arccos(_clip1(np.dot(_unit(n_a), _unit(n_b)))))


def friction_cone_edges(normal_inward: np.ndarray, mu: float, m: int = 8) -> np.ndarray:
    """``m`` unit edge directions ``(m, 3)`` of a linearised friction cone around a normal."""
    n = _unit(normal_inward)
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    ang = 2 * np.pi * np.arange(m) / m
    edges = n[None, :] + mu * (np.cos(ang)[:, None] * t1 + np.sin(ang)[:, None] * t2)
    return edges / np.linalg.norm(edges, axis=1, keepdims=True)


def _cone_edges(normals_inward: np.ndarray, mu: float, m: int) -> np.ndarray:
    """:func:`friction_cone_edges` of every normal ``(k, 3)`` at once, ``(k, m, 3)``: the same operations on
    each normal's row (the same values bit for bit), without a Python call per normal.
    """
    n = np.array([_unit(c) for c in np.asarray(normals_inward, dtype=float)]).reshape(-1, 3)
    axes = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t1 = np.cross(n, axes)
    t1 /= np.array([math.sqrt(t.dot(t)) for t in t1])[:, None]  # np.linalg.norm of each row vector
    t2 = np.cross(n, t1)
    ang = 2 * np.pi * np.arange(m) / m
    c, s = np.cos(ang)[None, :, None], np.sin(ang)[None, :, None]
    edges = n[:, None, :] + mu * (c * t1[:, None, :] + s * t2[:, None, :])
    return edges / np.linalg.norm(edges, axis=2, keepdims=True)


def primitive_wrenches(
    points: np.ndarray,
    normals_inward: np.ndarray,
    mu: float,
    origin: np.ndarray | None = None,
    m: int = 8,
    torque_scale: float = 1.0,
) -> np.ndarray:
    """Primitive contact wrenches ``(6, k m)`` of friction-cone edges (torques / ``torque_scale`` [m])."""
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float)
    points, normals_inward = np.atleast_2d(points), np.atleast_2d(normals_inward)
    if len(points) != len(normals_inward):
        raise ValueError(f"{len(points)} points but {len(normals_inward)} normals")
    if len(points) == 0:
        return np.zeros((6, 0))
    E = _cone_edges(normals_inward, mu, m).reshape(-1, 3)  # (k m, 3), contact-major
    r = np.repeat(points - o, m, axis=0)
    return np.concatenate([E, np.cross(r, E) / torque_scale], axis=1).T


def q1_epsilon(
    points: np.ndarray,
    normals_inward: np.ndarray,
    mu: float,
    origin: np.ndarray | None = None,
    m: int = 8,
    torque_scale: float | None = None,
) -> float:
    """Ferrari-Canny Q1 (epsilon) metric: radius of the largest origin ball in the wrench hull.

    Positive if and only if the grasp is force-closure (with linearised cones). Torques are divided
    by ``torque_scale`` (default: the largest contact distance from ``origin``) to be comparable
    to forces. Returns 0 (not negative) for non-closure grasps and degenerate hulls.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    o = points.mean(axis=0) if origin is None else np.asarray(origin, dtype=float)
    if torque_scale is None:
        torque_scale = max(float(np.max(np.linalg.norm(points - o, axis=1))), 1e-6)
    W = primitive_wrenches(points, normals_inward, mu, o, m, torque_scale).T
    return hull_epsilon(W)


def hull_epsilon(W: np.ndarray) -> float:
    """Radius of the largest origin-centred ball inside the convex hull of the rows of ``W`` ``(k, 6)``
    (the Ferrari-Canny Q1 of primitive wrenches); 0 when the origin is outside or the hull degenerate.

    The smallest facet offset of Qhull's hull, built as :class:`scipy.spatial.ConvexHull` builds it
    (option ``Qx`` from 5-D on) but not triangulated: Qhull's triangulation (``Qt``, which
    ``ConvexHull`` requires) gives each simplex of a merged facet that facet's hyperplane, so the offsets,
    and Q1, are the same numbers bit for bit, for ~25 % less CPU (a 6-D hull of 32-40 wrenches has
    1000-1800 triangulated facets).
    """
    from scipy.spatial import QhullError

    W = np.ascontiguousarray(W, dtype=float)
    if W.ndim != 2 or W.shape[1] < 2 or not np.isfinite(W).all():
        return 0.0
    try:
        from scipy.spatial._qhull import _Qhull
    except ImportError:  # scipy's private wrapper moved: the public hull, same offsets
        return _hull_epsilon_triangulated(W)
    try:
        hull = _Qhull(b"i", W, b"Qx" if W.shape[1] >= 5 else b"", required_options=b"")
    except (QhullError, ValueError):
        return 0.0
    try:
        equations = np.asarray(hull.get_hull_facets()[1])
    finally:
        hull.close()
    # equations: n^T w + d <= 0 inside; distance of origin to facet = -d
    return float(max((-equations[:, -1]).min(), 0.0))


def _hull_epsilon_triangulated(W: np.ndarray) -> float:
    """:func:`hull_epsilon` from :class:`scipy.spatial.ConvexHull` (its triangulated facets)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(W)
    except (QhullError, ValueError):
        return 0.0
    d = -hull.equations[:, -1]
    return float(max(d.min(), 0.0))


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:  # sqrt(v . v) is np.linalg.norm of a vector
        return v / max(math.sqrt(v.dot(v)), 1e-15)
    return v / max(float(np.linalg.norm(v)), 1e-15)


def _clip1(c: float) -> np.float64:
    """``c`` clipped to ``[-1, 1]`` (what ``np.clip`` gives for a scalar)."""
    return np.float64(min(max(c, -1.0), 1.0))
