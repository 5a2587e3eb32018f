"""Objects to grasp: built-in shapes and mesh files, scaled to metres and posed in the world frame.

(Module length: loading, validation, built-in shapes, stable poses, convex pieces and the surface
queries of one record, :class:`GraspObject`; every other layer depends on this one record.)

:func:`load_object` turns a built-in name (``"m4-nut"``, ``"sphere-30mm"``, ...) or a mesh file
(OBJ, STL, PLY, OFF, GLB/glTF) into a :class:`GraspObject`: a validated triangle mesh in metres in
the world frame, its convex pieces (for signed-distance collision checks) and the pose that put it
there.

Conventions:
    * Units are SI: metres everywhere, also for the built-in names' ``mm`` dimensions once parsed.
    * The *source frame* is the file's (or built-in's) own frame after scaling by ``scale``.
    * Centring: the object is first translated so that the centre of mass of its **convex hull's
      volume** (uniform density) is at the origin. This point exists for every solid mesh, even one
      with holes, and equals the bounding-box centre for the symmetric built-ins.
    * ``world_T_source`` is the (4, 4) homogeneous transform with
      ``p_world = world_T_source @ [p_source, 1]``; it includes the centring translation.
    * The table is the plane ``z = 0`` with the object above it (``z >= 0``).
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from p2popt import tol
from p2popt.errors import BadInputError, MeshError

__all__ = [
    "DECOMPOSITIONS",
    "SUPPORTED_EXTENSIONS",
    "GraspObject",
    "MeshWarning",
    "builtin_names",
    "coacd_parts",
    "load_object",
    "load_object_record",
    "make_builtin",
    "object_record",
]

#: Mesh file extensions :func:`load_object` reads (lower case, with the dot).
SUPPORTED_EXTENSIONS = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
#: Valid values of ``load_object(..., decomposition=...)``.
DECOMPOSITIONS = ("hull", "coacd")

#: Number of side facets of the built-in cylinders (pen, battery, ``cylinder-*``).
_CYLINDER_SECTIONS = 64
#: Number of segments of the built-in nut's bore (a multiple of 6: 8 per hexagon side).
_NUT_BORE_SEGMENTS = 48
#: Icosphere subdivisions of the ``sphere-*`` built-ins (642 vertices, 1280 faces).
_SPHERE_SUBDIVISIONS = 3
#: Seed of CoACD's internal random search (fixed, so decompositions are reproducible).
_COACD_SEED = 0
#: Decompositions already computed in this process, keyed by mesh content and CoACD settings (a pure,
#: content-addressed memo: the same mesh and settings always give the same parts).
_COACD_CACHE: dict[str, tuple[tuple[np.ndarray, np.ndarray], ...]] = {}


class MeshWarning(UserWarning):
    """A mesh was loaded but has a defect (e.g. not watertight) that can make results unreliable."""


# --------------------------------------------------------------------------------------------------
# The object record
# --------------------------------------------------------------------------------------------------



def winding_inside(triangles: np.ndarray, points: np.ndarray, chunk: int = 200_000) -> np.ndarray:
    """Inside test ``(k,)`` of points ``(k, 3)`` [m] against a closed, consistently oriented triangle mesh
    ``(F, 3, 3)`` [m] by its generalised winding number ``w(p) = sum_f Omega_f(p) / (4 pi)``, ``Omega_f``
    the signed solid angle of face ``f`` seen from ``p`` (van Oosterom and Strackee:
    ``tan(Omega / 2) = a . (b x c) / (|a||b||c| + (a . b)|c| + (b . c)|a| + (c . a)|b|)`` with ``a, b, c``
    the corners relative to ``p``). ``|w|`` is 1 inside and 0 outside whatever the orientation; inside is
    ``|w| > 1/2``. Unlike a ray test it draws nothing at random: a point on the surface (``|w| ~ 1/2``) gets
    the same answer on every run. ``chunk`` bounds ``k x F`` per vectorised pass.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    tri = np.asarray(triangles, dtype=float)
    out = np.zeros(len(pts), dtype=bool)
    step = max(1, chunk // max(len(tri), 1))
    for lo in range(0, len(pts), step):
        rel = tri[None, :, :, :] - pts[lo : lo + step, None, None, :]  # (m, F, 3, 3)
        a, b, c = rel[:, :, 0], rel[:, :, 1], rel[:, :, 2]
        la, lb, lc = (np.sqrt(np.einsum("mfi,mfi->mf", v, v)) for v in (a, b, c))
        det = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
        den = (
            la * lb * lc
            + np.einsum("mfi,mfi->mf", a, b) * lc
            + np.einsum("mfi,mfi->mf", b, c) * la
            + np.einsum("mfi,mfi->mf", c, a) * lb
        )
        w = np.sum(np.arctan2(det, den), axis=1) / (2.0 * np.pi)
        out[lo : lo + step] = np.abs(w) > 0.5
    return out

#: Two candidate faces are equally close to a point when their distances differ by at most this [m]
#: (round-off: the same edge or vertex reached from two faces); the face facing the point wins.
_TIE_DISTANCE = 1e-12
#: Meshes with at most this many faces test every face for each closest-point query; larger ones cull.
_DENSE_FACES = 4096
#: Point x face pairs per vectorised pass of the closest-point test.
_DENSE_CHUNK = 200_000


@dataclass(frozen=True, eq=False)
class _MeshQuery:
    """What the closest-point, normal and inside queries of a mesh need, made once: ``(F, 3, 3)``
    triangles ``(a, b, c)``, ``(F, 3)`` face normals and vertex indices, ``(V, 3)`` vertex normals,
    whether the mesh is a closed outward-oriented volume, and per face the edge vectors
    ``ab = b - a``, ``ac = c - a`` ``(F, 3)``, their Gram entries ``ab.ab, ab.ac, ac.ac`` ``(F,)``
    [m^2], the centroid ``(F, 3)`` [m] and the largest corner distance from it ``(F,)`` [m].
    """

    triangles: np.ndarray
    face_normals: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    is_volume: bool
    ab: np.ndarray
    ac: np.ndarray
    gram: np.ndarray
    centre: np.ndarray
    radius: np.ndarray

    @classmethod
    def of(cls, triangles, face_normals, faces, vertex_normals, is_volume: bool) -> _MeshQuery:
        tri = np.ascontiguousarray(triangles, dtype=float)
        ab, ac = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        centre = tri.mean(axis=1)
        return cls(
            triangles=tri,
            face_normals=np.ascontiguousarray(face_normals, dtype=float),
            faces=np.asarray(faces),
            vertex_normals=np.ascontiguousarray(vertex_normals, dtype=float),
            is_volume=bool(is_volume),
            ab=ab,
            ac=ac,
            gram=np.stack([np.einsum("ij,ij->i", u, v) for u, v in ((ab, ab), (ab, ac), (ac, ac))]),
            centre=centre,
            radius=np.sqrt(np.max(np.einsum("fki,fki->fk", tri - centre[:, None], tri - centre[:, None]), axis=1)),
        )


def closest_on_triangles(
    query: _MeshQuery, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of ``points`` ``(k, 3)`` [m] on a triangle set ``query`` (exact, every face).

    Per face ``(a, b, c)`` the closest point of the triangle is found from the Voronoi region of ``p``
    (Ericson, *Real-Time Collision Detection*, 5.1.5): with ``d1 = ab.ap``, ``d2 = ac.ap`` and the
    same products taken from ``b`` and ``c`` (``d3 = d1 - ab.ab``, ``d4 = d2 - ab.ac``,
    ``d5 = d1 - ab.ac``, ``d6 = d2 - ac.ac``), the regions are, first match first: vertex ``a``
    (``d1 <= 0, d2 <= 0``), vertex ``b`` (``d3 >= 0, d4 <= d3``), edge ``ab`` (``vc = d1 d4 - d3 d2
    <= 0, d1 >= 0, d3 <= 0``), vertex ``c`` (``d6 >= 0, d5 <= d6``), edge ``ac`` (``vb = d5 d2 - d1 d6
    <= 0, d2 >= 0, d6 <= 0``), edge ``bc`` (``va = d3 d6 - d5 d4 <= 0, d4 - d3 >= 0, d5 - d6 >= 0``),
    else the face's interior (``v = vb / (va + vb + vc)``, ``w = vc / (va + vb + vc)``); the closest
    point is ``a + v ab + w ac``.

    Faces within ``_TIE_DISTANCE`` of the smallest distance share the closest point (an edge or a
    vertex): the one whose normal is most aligned with ``p - closest`` is reported (the face the
    point is in front of), the first such face on a tie of that too; a point on the surface takes
    the first closest face.

    Small meshes test every face at once; on meshes over ``_DENSE_FACES`` faces each point tests only
    the faces a bound leaves: a face's centroid ``m_f`` lies on it, so ``U = min_f |p - m_f|`` bounds
    the distance from above, and ``|p - m_f| - r_f`` (``r_f`` the largest corner distance from
    ``m_f``) bounds the distance to face ``f`` from below.

    Returns:
        ``(closest (k, 3) [m], distance (k,) [m], face (k,) int, barycentric (k, 3))``, the
        barycentric coordinates of ``closest`` on ``triangles[face]``.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    n_faces = len(query.radius)
    if n_faces <= _DENSE_FACES:
        step = max(1, _DENSE_CHUNK // n_faces)
        parts = [_closest_among(query, pts[lo : lo + step], slice(None)) for lo in range(0, len(pts), step)]
    else:
        parts = []
        for p in pts:
            dc = np.linalg.norm(query.centre - p, axis=1)
            parts.append(_closest_among(query, p[None], np.flatnonzero(dc - query.radius <= dc.min())))
    if len(parts) == 1:
        return parts[0]
    return tuple(np.concatenate(col) for col in zip(*parts, strict=True))  # type: ignore[return-value]


def _closest_among(
    query: _MeshQuery, pts: np.ndarray, faces: slice | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`closest_on_triangles` of ``pts`` ``(k, 3)`` over the faces ``faces`` (a slice or indices)."""
    a, ab, ac = query.triangles[faces, 0], query.ab[faces], query.ac[faces]
    g00, g01, g11 = query.gram[0, faces], query.gram[1, faces], query.gram[2, faces]
    ap = pts[:, None, :] - a[None]  # (k, F, 3)
    d1 = np.einsum("kfi,fi->kf", ap, ab)
    d2 = np.einsum("kfi,fi->kf", ap, ac)
    d3, d4 = d1 - g00, d2 - g01
    d5, d6 = d1 - g01, d2 - g11
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    e, f = d4 - d3, d5 - d6
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den  # the face's interior
        # regions in reverse order of precedence: a later assignment overrides an earlier one
        m = (va <= 0.0) & (e >= 0.0) & (f >= 0.0)  # edge bc
        t = e / (e + f)
        v, w = np.where(m, 1.0 - t, v), np.where(m, t, w)
        m = (vb <= 0.0) & (d2 >= 0.0) & (d6 <= 0.0)  # edge ac
        v, w = np.where(m, 0.0, v), np.where(m, d2 / g11, w)
        m = (d6 >= 0.0) & (d5 <= d6)  # vertex c
        v, w = np.where(m, 0.0, v), np.where(m, 1.0, w)
        m = (vc <= 0.0) & (d1 >= 0.0) & (d3 <= 0.0)  # edge ab
        v, w = np.where(m, d1 / g00, v), np.where(m, 0.0, w)
        m = (d3 >= 0.0) & (d4 <= d3)  # vertex b
        v, w = np.where(m, 1.0, v), np.where(m, 0.0, w)
        m = (d1 <= 0.0) & (d2 <= 0.0)  # vertex a
        v, w = np.where(m, 0.0, v), np.where(m, 0.0, w)
    diff = ap - v[..., None] * ab - w[..., None] * ac  # p - closest
    d = np.sqrt(np.einsum("kfi,kfi->kf", diff, diff))
    d[~np.isfinite(d)] = np.inf  # a degenerate (zero-area) face whose interior formula failed
    best = d.min(axis=1, keepdims=True)
    rows = np.arange(len(pts))
    pick = np.argmin(d, axis=1)
    tied = d <= best + _TIE_DISTANCE
    # every row holds its smallest distance, so no row has a tie when there are only len(pts) of them
    several = np.count_nonzero(tied, axis=1) > 1 if np.count_nonzero(tied) > len(pts) else None
    if several is not None and np.any(several & (best[:, 0] > _TIE_DISTANCE)):
        facing = np.einsum("kfi,fi->kf", diff, query.face_normals[faces]) / np.maximum(d, _TIE_DISTANCE)
        facing = np.where(tied, facing, -np.inf)
        pick = np.where(several & (best[:, 0] > _TIE_DISTANCE), np.argmax(facing, axis=1), pick)
    vp, wp = v[rows, pick], w[rows, pick]
    face = np.arange(len(query.radius))[faces][pick]
    closest = query.triangles[face, 0] + vp[:, None] * query.ab[face] + wp[:, None] * query.ac[face]
    return closest, d[rows, pick], face, np.array([1.0 - vp - wp, vp, wp]).T


@dataclass(frozen=True, eq=False)
class GraspObject:
    """A rigid object to grasp, in metres, in the world frame.

    Build it with :func:`load_object`. The record is frozen; treat ``mesh`` and ``pieces`` as
    read-only too (trimesh meshes cannot be frozen; copy them before editing).

    Attributes:
        name: Short name: the built-in name (``"m4-nut"``) or the file stem.
        mesh: The object's triangle mesh in the world frame [m] (already scaled and posed).
        pieces: Convex pieces covering ``mesh``, world frame [m]. One piece, the convex hull, for
            ``decomposition="hull"``; the CoACD parts for ``decomposition="coacd"``.
        world_T_source: (4, 4) float homogeneous transform applied to the scaled source mesh,
            ``p_world = world_T_source @ [p_source, 1]`` (includes the centring translation).
        source: ``"builtin:<name>"`` or the resolved absolute path of the mesh file.
        scale: Factor applied to the source's coordinates to get metres (1.0 when none was given).
        on_table: True when the object rests on the table plane ``z = 0`` (its lowest point at 0).
        watertight: True when every mesh edge is shared by exactly two faces (a closed solid).
    """

    name: str
    mesh: trimesh.Trimesh
    pieces: tuple[trimesh.Trimesh, ...]
    world_T_source: np.ndarray
    source: str
    scale: float
    on_table: bool
    watertight: bool

    def __getstate__(self) -> dict:
        """The fields for pickling, with cache-free copies of the meshes and without the derived query
        structures (trimesh's cached r-trees and ray intersectors do not survive pickling: an unpickled
        copy said no point was inside and ``closest`` failed); they are made again on first use.
        """
        state = {f.name: self.__dict__[f.name] for f in fields(self)}
        state["mesh"] = self.mesh.copy()
        state["pieces"] = tuple(p.copy() for p in self.pieces)
        return state

    # ---- geometry summaries ---------------------------------------------------------------------

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float: axis-aligned bounding box ``[min_xyz, max_xyz]`` in the world frame [m]."""
        return np.array(self.mesh.bounds, dtype=float)

    @property
    def extent(self) -> np.ndarray:
        """(3,) float: side lengths of the world-frame axis-aligned bounding box [m]."""
        return np.array(self.mesh.extents, dtype=float)

    @property
    def max_extent(self) -> float:
        """Largest side of the world-frame axis-aligned bounding box [m]."""
        return float(np.max(self.mesh.extents))

    @property
    def centroid(self) -> np.ndarray:
        """(3,) float: centre of mass of the convex hull's volume, world frame [m].

        This is the point :func:`load_object` puts at the origin in a free pose without ``pose``.
        """
        return np.array(self.mesh.convex_hull.center_mass, dtype=float)

    @cached_property
    def min_width(self) -> float:
        """Smallest width of the object over the directions of its convex hull's facet normals [m].

        ``min_n (max_v n.v - min_v n.v)`` over the hull's (merged) facet normals ``n`` and the
        vertices ``v``. This is the exact minimum width for prisms and boxes and an upper bound of
        it for general convex shapes (where the minimum can also lie along an edge-edge
        direction). The M4 nut gives its thickness, 3.2 mm.
        """
        normals, _ = _convex_planes(self.mesh.convex_hull)
        proj = np.asarray(self.mesh.vertices) @ normals.T
        return float(np.min(proj.max(axis=0) - proj.min(axis=0)))

    # ---- half-spaces --------------------------------------------------------------------------------

    @cached_property
    def _planes(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        return tuple(_convex_planes(piece) for piece in self.pieces)

    def planes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Half-space description of each convex piece, world frame.

        Coplanar adjacent triangles are merged (trimesh facets), so a box gives 6 rows and the
        hexagonal nut's hull 8. ``b`` is the largest ``A x`` over the piece's vertices, so every
        vertex satisfies ``A x <= b`` up to rounding.

        Returns:
            One ``(A, b)`` per piece, in the order of ``pieces``: ``A`` (m, 3) float unit outward
            normals and ``b`` (m,) float offsets [m], with the piece being ``{x : A x <= b}``.
        """
        return [(a.copy(), b.copy()) for a, b in self._planes]

    # ---- surface queries ----------------------------------------------------------------------------

    def surface_points(self, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample points uniformly by area on the mesh surface, deterministically.

        Args:
            n: Number of points, >= 1.
            seed: Seed of the random generator; the same ``(n, seed)`` gives the same points.

        Returns:
            ``(points, normals)``: (n, 3) float points on the surface, world frame [m], and (n, 3)
            float unit outward normals of the faces they lie on.

        Raises:
            BadInputError: ``n`` is not a positive integer.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise BadInputError(f"surface_points needs a positive integer number of points, got {n!r}")
        points, face_index = trimesh.sample.sample_surface(self.mesh, int(n), seed=seed)
        normals = np.asarray(self.mesh.face_normals)[face_index]
        return np.asarray(points, dtype=float), np.array(normals, dtype=float)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest points on the real (non-convexified) mesh surface, with signed distances.

        The closest point is the exact nearest point over every face (:func:`closest_on_triangles`;
        where an edge or vertex is shared, the face the point is in front of). The sign is the side of
        that face for watertight meshes, with the winding number (:func:`winding_inside`) where the
        closest point is on an edge or vertex or within 1 um; for meshes with holes, the side of the
        closest face.

        Args:
            points: (k, 3) float query points in the world frame [m].

        Returns:
            ``(closest, signed_distance, normals)``: (k, 3) float closest surface points [m];
            (k,) float distances to them [m], positive OUTSIDE the object and negative inside;
            (k, 3) float unit outward surface normals at the closest points: the crease-aware
            interpolated ("Phong") normal, which equals the face normal on flat faces and follows
            the underlying smooth surface on finely tessellated curved ones (see
            :meth:`surface_normals`).

        Raises:
            BadInputError: ``points`` is not a finite (k, 3) array.
        """
        query = np.asarray(points, dtype=float)
        if query.ndim != 2 or query.shape[1] != 3 or not np.isfinite(query).all():
            raise BadInputError(f"closest() needs a finite (k, 3) array of points, got shape {query.shape}")
        if len(query) == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
        smooth = self._smooth_query
        closest, distance, face_id, bary = closest_on_triangles(smooth, query)
        face_normals = smooth.face_normals[face_id]
        normals = self._interpolated_normals(face_id, bary)
        side = np.einsum("ij,ij->i", query - closest, face_normals)
        if self.watertight:
            # The nearest surface point in a face's interior is reached along the face normal, so on
            # a closed outward-oriented surface the side of that face is the inside test; points
            # whose nearest point is on an edge or vertex, or within 1 um of the surface, take the
            # winding number (a closed, consistently oriented mesh) or else trimesh's ray test.
            inside = side < 0.0
            unsure = (bary <= 1e-6).any(axis=1) | (np.abs(side) <= 1e-6) | (not smooth.is_volume)
            if unsure.any():
                if smooth.is_volume:
                    inside[unsure] = winding_inside(self._mesh_triangles, query[unsure])
                else:
                    inside[unsure] = np.asarray(self.mesh.contains(query[unsure]), dtype=bool)
        else:
            inside = side < 0.0
        signed = np.where(inside, -distance, distance)
        return closest, signed, normals

    @cached_property
    def _mesh_triangles(self) -> np.ndarray:
        """The real mesh's triangles ``(F, 3, 3)`` [m] (the inside test's winding number)."""
        return np.array(self.mesh.triangles, dtype=float)

    @cached_property
    def _smooth_query(self) -> _MeshQuery:
        smooth = self._smooth_mesh
        return _MeshQuery.of(
            smooth.triangles, smooth.face_normals, smooth.faces, smooth.vertex_normals,
            self.watertight and self.mesh.is_volume,
        )

    def _interpolated_normals(self, face_id: np.ndarray, bary: np.ndarray) -> np.ndarray:
        q = self._smooth_query
        n = np.einsum("ij,ijk->ik", bary, q.vertex_normals[q.faces[face_id]])
        # sqrt(sum of squares) per row: what np.linalg.norm(n, axis=1) computes, without its wrapper
        return n / np.maximum(np.sqrt(np.add.reduce(n * n, axis=1, keepdims=True)), 1e-15)

    def surface_normals(self, surface_points: np.ndarray, face_id: np.ndarray) -> np.ndarray:
        """Crease-aware interpolated outward normals ``(k, 3)`` at points on faces ``face_id``
        of the smooth-shaded copy of the mesh (same surface, vertices split at creases).

        Vertex normals are averaged only over faces meeting at less than ``tol.CREASE_ANGLE``
        (trimesh's smooth shading splits sharper edges), then interpolated barycentrically. On a
        box or a nut this is the face normal; on an icosphere it is the radial direction.
        """
        face_id = np.asarray(face_id)
        bary = trimesh.triangles.points_to_barycentric(self._smooth_query.triangles[face_id], surface_points)
        return self._interpolated_normals(face_id, bary)

    @cached_property
    def _smooth_mesh(self) -> trimesh.Trimesh:
        return trimesh.graph.smooth_shade(self.mesh, angle=tol.CREASE_ANGLE)


# --------------------------------------------------------------------------------------------------
# Built-in objects
# --------------------------------------------------------------------------------------------------

_MM = 1e-3
_NUM = r"(\d+(?:\.\d+)?)"


def _hex_nut(
    across_flats: float, thickness: float, bore_diameter: float, bore_segments: int
) -> trimesh.Trimesh:
    """Hexagonal prism with a polygonal through bore, axis along z, centred at the origin.

    Corners of the hexagon lie on the x axis (across corners along x, across flats along y); the
    bore polygon's vertices lie on the bore circle. Built directly in float64 (no boolean), so the
    dimensions are exact to rounding and the vertex order is fixed.

    Args:
        across_flats: Distance between opposite flats [m].
        thickness: Height along z [m].
        bore_diameter: Diameter of the circle through the bore polygon's vertices [m].
        bore_segments: Number of bore segments, a multiple of 6.

    Returns:
        A watertight, consistently wound mesh with outward normals.
    """
    per_side = bore_segments // 6
    r_corner = 0.5 * across_flats / math.cos(math.pi / 6.0)
    r_bore = 0.5 * bore_diameter
    half = 0.5 * thickness
    a_hex = np.arange(6) * (math.pi / 3.0)
    a_bore = np.arange(bore_segments) * (2.0 * math.pi / bore_segments)
    hex_xy = r_corner * np.column_stack([np.cos(a_hex), np.sin(a_hex)])
    bore_xy = r_bore * np.column_stack([np.cos(a_bore), np.sin(a_bore)])

    def lift(xy: np.ndarray, z: float) -> np.ndarray:
        return np.column_stack([xy, np.full(len(xy), z)])

    vertices = np.vstack([lift(hex_xy, half), lift(hex_xy, -half), lift(bore_xy, half), lift(bore_xy, -half)])
    nb = bore_segments

    def ht(k: int) -> int:
        return k % 6

    def hb(k: int) -> int:
        return 6 + k % 6

    def bt(j: int) -> int:
        return 12 + j % nb

    def bb(j: int) -> int:
        return 12 + nb + j % nb

    faces: list[list[int]] = []
    for k in range(6):  # outer flats, normals pointing away from the axis
        faces += [[hb(k), hb(k + 1), ht(k + 1)], [hb(k), ht(k + 1), ht(k)]]
    for j in range(nb):  # bore wall, normals pointing at the axis
        faces += [[bb(j), bt(j + 1), bb(j + 1)], [bb(j), bt(j), bt(j + 1)]]
    for k in range(6):  # annular caps: per hexagon side a middle triangle and two fans
        mid = per_side * k + per_side // 2
        top = [[ht(k), ht(k + 1), bt(mid)]]
        top += [[ht(k), bt(j + 1), bt(j)] for j in range(per_side * k, mid)]
        top += [[ht(k + 1), bt(j + 1), bt(j)] for j in range(mid, per_side * (k + 1))]
        faces += top
        faces += [[_to_bottom(c, nb) for c in reversed(tri)] for tri in top]
    return trimesh.Trimesh(vertices=vertices, faces=np.asarray(faces, dtype=np.int64), process=False)


def _to_bottom(index: int, nb: int) -> int:
    """Map a top-ring vertex index of :func:`_hex_nut` to the vertex below it."""
    return index + 6 if index < 6 else index + nb


def _m4_nut() -> trimesh.Trimesh:
    """ISO 4032 M4 hex nut: 7.0 mm across flats, 3.2 mm thick, 4.1 mm bore, no chamfers."""
    return _hex_nut(7.0 * _MM, 3.2 * _MM, 4.1 * _MM, _NUT_BORE_SEGMENTS)


def _nut(across_flats: float, thickness: float, bore_diameter: float) -> trimesh.Trimesh:
    """Hex nut of the given across-flats width, thickness and bore diameter [m] (48-gon bore).

    Raises:
        MeshError: the bore does not leave a wall (``bore_diameter >= across_flats``).
    """
    if bore_diameter >= across_flats:
        raise MeshError(
            f"a nut's bore ({bore_diameter / _MM:g} mm) must be narrower than its across-flats width "
            f"({across_flats / _MM:g} mm)"
        )
    return _hex_nut(across_flats, thickness, bore_diameter, _NUT_BORE_SEGMENTS)


def _cylinder(diameter: float, length: float) -> trimesh.Trimesh:
    """Closed cylinder along z, centred at the origin [m]."""
    return trimesh.creation.cylinder(radius=0.5 * diameter, height=length, sections=_CYLINDER_SECTIONS)


def _box(x: float, y: float, z: float) -> trimesh.Trimesh:
    """Axis-aligned box with side lengths ``(x, y, z)``, centred at the origin [m]."""
    return trimesh.creation.box(extents=(x, y, z))


def _sphere(diameter: float) -> trimesh.Trimesh:
    """Icosphere (vertices on the sphere) of the given diameter, centred at the origin [m]."""
    return trimesh.creation.icosphere(subdivisions=_SPHERE_SUBDIVISIONS, radius=0.5 * diameter)


def _asparagus() -> trimesh.Trimesh:
    """Spear of 10 mm diameter and 180 mm length along z: flat cut end at -z, rounded tip at +z."""
    radius, length = 5.0 * _MM, 180.0 * _MM
    z_tip = 0.5 * length
    arc = np.linspace(0.0, 0.5 * math.pi, 9)
    profile = [[0.0, -z_tip], [radius, -z_tip]]
    profile += [[radius * math.cos(t), z_tip - radius + radius * math.sin(t)] for t in arc[:-1]]
    profile += [[0.0, z_tip]]
    return trimesh.creation.revolve(np.asarray(profile), sections=_CYLINDER_SECTIONS)


#: Fixed-name built-ins (see :func:`builtin_names` for their dimensions).
_NAMED: dict[str, Callable[[], trimesh.Trimesh]] = {
    "m4-nut": _m4_nut,
    "pen": lambda: _cylinder(10.0 * _MM, 140.0 * _MM),
    "aa-battery": lambda: _cylinder(14.5 * _MM, 50.5 * _MM),
    "toast": lambda: _box(100.0 * _MM, 100.0 * _MM, 12.0 * _MM),
    "asparagus": _asparagus,
}

#: Parametric families: (pattern shown to users, regex of the name, builder taking metres).
_FAMILIES: tuple[tuple[str, re.Pattern[str], Callable[..., trimesh.Trimesh]], ...] = (
    ("sphere-<D>mm", re.compile(rf"sphere-{_NUM}mm"), _sphere),
    ("box-<X>x<Y>x<Z>mm", re.compile(rf"box-{_NUM}x{_NUM}x{_NUM}mm"), _box),
    ("cube-<S>mm", re.compile(rf"cube-{_NUM}mm"), lambda s: _box(s, s, s)),
    ("cylinder-<D>x<L>mm", re.compile(rf"cylinder-{_NUM}x{_NUM}mm"), _cylinder),
    ("nut-<F>x<T>x<B>mm", re.compile(rf"nut-{_NUM}x{_NUM}x{_NUM}mm"), lambda f, t, b: _nut(f, t, b)),
)


def builtin_names() -> list[str]:
    """Names of the built-in objects, including the parametric family patterns.

    Fixed names (dimensions in mm; long or symmetry axis along z):

    * ``m4-nut``: ISO 4032 M4 hex nut, 7.0 across flats, 3.2 thick, 4.1 through bore (48-gon).
    * ``pen``: cylinder 10 diameter x 140.
    * ``aa-battery``: cylinder 14.5 diameter x 50.5.
    * ``toast``: box 100 x 100 x 12 (x, y, z; sharp edges).
    * ``asparagus``: cylinder 10 diameter x 180 with a hemispherical tip at +z.

    Families (``<...>`` are millimetres, decimals allowed, e.g. ``sphere-12.5mm``):

    * ``sphere-<D>mm``: icosphere (3 subdivisions) of diameter D.
    * ``box-<X>x<Y>x<Z>mm``: box with sides X, Y, Z along x, y, z.
    * ``cube-<S>mm``: cube of side S.
    * ``cylinder-<D>x<L>mm``: cylinder of diameter D and length L along z (64 sides).
    * ``nut-<F>x<T>x<B>mm``: hex nut F across flats, T thick (along z), with a B through bore
      (48-gon); ``m4-nut`` is ``nut-7x3.2x4.1mm``.

    Returns:
        The fixed names followed by the family patterns.
    """
    return [*_NAMED, *(pattern for pattern, _, _ in _FAMILIES)]


def _builtin_builder(name: str) -> Callable[[], trimesh.Trimesh] | None:
    """The zero-argument builder for ``name``, or None when it is not a built-in name."""
    if name in _NAMED:
        return _NAMED[name]
    for _, regex, build in _FAMILIES:
        match = regex.fullmatch(name)
        if match is not None:
            dims = [float(g) * _MM for g in match.groups()]
            if min(dims) <= 0.0:
                raise MeshError(f"built-in '{name}' needs positive dimensions, got {match.groups()} mm")
            return lambda dims=dims, build=build: build(*dims)
    return None


def _builtin_list() -> str:
    return ", ".join(builtin_names())


def make_builtin(name: str) -> trimesh.Trimesh:
    """Build a built-in object mesh.

    Args:
        name: A fixed name or a family instance from :func:`builtin_names`, e.g. ``"m4-nut"``,
            ``"sphere-30mm"``, ``"box-20x30x40mm"``, ``"cylinder-12.5x80mm"``.

    Returns:
        A new watertight mesh in metres, centred at the origin, long/symmetry axis along z.

    Raises:
        MeshError: ``name`` is not a built-in (the message lists them) or has a zero dimension.
    """
    build = _builtin_builder(str(name))
    if build is None:
        raise MeshError(f"unknown built-in object '{name}'; built-ins are: {_builtin_list()}")
    return build()


# --------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------


def _read_mesh_file(path: Path, spec: str) -> trimesh.Trimesh:
    """Read and validate a mesh file; concatenate all meshes of a scene (GLB/glTF).

    Args:
        path: Resolved path of the file.
        spec: The path as the user gave it (for messages).

    Returns:
        The mesh with duplicate vertices merged, in the file's units.

    Raises:
        MeshError: missing, empty, unsupported, unparseable, face-less or non-finite.
    """
    exts = ", ".join(SUPPORTED_EXTENSIONS)
    if not path.is_file():
        what = "is a directory, not a mesh file" if path.is_dir() else "does not exist"
        raise MeshError(
            f"'{spec}' is not a built-in object and the mesh file '{path}' {what}; "
            f"give an existing mesh file ({exts}) or a built-in: {_builtin_list()}"
        )
    if path.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise MeshError(f"'{path}' has an unsupported extension '{path.suffix}'; supported formats: {exts}")
    if path.stat().st_size == 0:
        raise MeshError(f"mesh file '{path}' is empty (0 bytes); re-export the mesh ({exts})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scene = trimesh.load_scene(str(path), process=False)
        geometries = scene.dump(concatenate=False)
    except Exception as exc:  # trimesh raises many exception types on malformed files
        raise MeshError(
            f"cannot read '{path}' as a mesh ({type(exc).__name__}: {exc}); "
            f"check the file is a valid mesh in one of: {exts}"
        ) from exc
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not meshes:
        n_points = sum(len(getattr(g, "vertices", ())) for g in geometries)
        if n_points > 0:
            raise MeshError(
                f"'{path}' has {n_points} vertices but no faces (a point cloud?); p2popt needs a triangle "
                "mesh: reconstruct a surface (e.g. Poisson in MeshLab/Open3D) and export it with faces"
            )
        raise MeshError(
            f"'{path}' contains no triangle mesh (unparseable or empty file); "
            f"check it is a valid mesh in one of: {exts}"
        )
    vertices = np.vstack([np.asarray(m.vertices, dtype=float) for m in meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    faces = np.vstack(
        [np.asarray(m.faces, dtype=np.int64) + off for m, off in zip(meshes, offsets, strict=True)]
    )
    bad = ~np.all(np.isfinite(vertices), axis=1)
    if np.any(bad):
        raise MeshError(
            f"'{path}': {int(bad.sum())} of {len(vertices)} vertices are not finite (NaN or inf); "
            "repair or re-export the mesh"
        )
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=True)


def _check_scale(scale: float | None) -> float | None:
    if scale is None:
        return None
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)):
        raise BadInputError(f"scale must be a positive number (e.g. 0.001 for millimetres), got {scale!r}")
    value = float(scale)
    if not math.isfinite(value) or value <= 0.0:
        raise BadInputError(
            f"scale must be a positive finite number (e.g. 0.001 for millimetres), got {scale!r}"
        )
    return value


def _check_pose(pose: np.ndarray | None) -> np.ndarray | None:
    if pose is None:
        return None
    matrix = np.asarray(pose, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise BadInputError(f"pose must be a finite (4, 4) homogeneous transform, got shape {matrix.shape}")
    rotation = matrix[:3, :3]
    off = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
    if (
        not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=tol.POSE_ORTHONORMALITY)
        or off > tol.POSE_ORTHONORMALITY
        or np.linalg.det(rotation) < 0.0
    ):
        raise BadInputError(
            "pose must be a rigid transform: a rotation block R with R^T R = I (deviation "
            f"{off:.2g}), det R = +1 and last row [0, 0, 0, 1]"
        )
    return matrix


def _check_extent(mesh: trimesh.Trimesh, what: str, scale: float | None, builtin: bool) -> None:
    """Reject meshes whose largest bounding-box side is outside the allowed object sizes."""
    size = float(np.max(mesh.extents))
    lo, hi = tol.MIN_OBJECT_EXTENT, tol.MAX_OBJECT_EXTENT
    if lo <= size <= hi:
        return
    limits = f"objects must be {lo * 1e3:g} mm to {hi:g} m across"
    if scale is not None:
        raise MeshError(
            f"{what}: after --scale {scale:g} the mesh is {size:.3g} m across; {limits}: "
            "check the scale (millimetres: 0.001)"
        )
    if builtin:
        raise MeshError(f"{what}: the built-in is {size:.3g} m across; {limits}")
    if size > hi:
        raise MeshError(
            f"{what}: mesh is {size:.3g} m across; "
            "if it is in millimetres pass --scale 0.001 (centimetres: --scale 0.01)"
        )
    raise MeshError(f"{what}: mesh is {size:.3g} m across; {limits}: pass --scale to convert it to metres")


def _translation(offset: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = offset
    return matrix


def _content_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 of a mesh's float64 vertices and int64 faces (exact content, not tolerance-based)."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def coacd_parts(
    mesh: trimesh.Trimesh, hint: str = "use decomposition='hull' instead", **search
) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """CoACD convex parts ``(vertices (k, 3) [m], faces (m, 3))`` of ``mesh``, memoised per mesh content
    and settings.

    Args:
        mesh: the mesh to decompose.
        hint: what the error message tells the user to do instead.
        **search: ``coacd.run_coacd`` settings; default ``threshold=tol.COACD_CONCAVITY, seed=0``
            (the objects' full search; the simulator passes a faster one).

    Raises:
        MeshError: CoACD failed or returned no parts.
    """
    search = {"threshold": tol.COACD_CONCAVITY, "seed": _COACD_SEED, **search}
    key = f"{_content_hash(mesh)}:{sorted(search.items())}"
    if key not in _COACD_CACHE:
        import coacd

        coacd.set_log_level("error")
        name = mesh.metadata.get("name", "this mesh")
        try:
            parts = coacd.run_coacd(
                coacd.Mesh(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)),
                **search,
            )
        except Exception as exc:  # CoACD's C++ errors surface as assorted Python exceptions
            raise MeshError(f"CoACD failed on {name} ({exc}); {hint}") from exc
        if not parts:
            raise MeshError(f"CoACD returned no convex parts for {name}; {hint}")
        _COACD_CACHE[key] = tuple((np.array(v, dtype=float), np.array(f, dtype=np.int64)) for v, f in parts)
    return _COACD_CACHE[key]


def _convex_planes(piece: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with unit outward normals ``A`` (m, 3) and offsets ``b`` (m,) of a convex mesh.

    Faces merged into trimesh facets give one row each; every other face gives its own row.
    ``b`` is the maximum of ``A x`` over the piece's vertices.
    """
    facets = piece.facets
    in_facet = np.zeros(len(piece.faces), dtype=bool)
    for facet in facets:
        in_facet[facet] = True
    facet_normals = np.asarray(piece.facets_normal, dtype=float).reshape(-1, 3)
    normals = np.vstack([facet_normals, np.asarray(piece.face_normals)[~in_facet]])
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = (np.asarray(piece.vertices) @ normals.T).max(axis=0)
    return normals, offsets


def _stable_pose(centred: trimesh.Trimesh, hull: trimesh.Trimesh, watertight: bool) -> np.ndarray:
    """Most stable resting transform of ``centred`` on the plane ``z = 0``.

    trimesh's quasi-static drop model (``compute_stable_poses``) gives each resting facet of the
    hull a probability. Sampling is switched off (``sigma=0``, one sample, ``seed=0``), so the
    result is deterministic. A faceted round body splits one physical resting state over many
    facets (a 64-gon cylinder's side over 64 poses), so poses whose centre of mass rests at the
    same height (within 1e-6 of the object size) are pooled first: the pool with the largest
    total probability wins, and within it the single most probable pose (first on ties). An AA
    battery therefore lies on its side although each side facet alone is less probable than an
    end cap.

    The centre of mass is the mesh's own (uniform density) for watertight meshes and the hull's
    otherwise.

    Returns:
        (4, 4) float transform taking ``centred`` to rest on ``z = 0``.
    """
    com = np.asarray(hull.center_mass, dtype=float)
    if watertight:
        com_mesh = np.asarray(centred.center_mass, dtype=float)
        margin = np.einsum("ij,ij->i", com_mesh - hull.triangles_center, hull.face_normals)
        if np.all(np.isfinite(com_mesh)) and np.all(margin < 0.0):
            com = com_mesh
    transforms, probs = trimesh.poses.compute_stable_poses(
        centred, center_mass=com, sigma=0.0, n_samples=1, seed=0
    )
    transforms = np.asarray(transforms, dtype=float)
    probs = np.asarray(probs, dtype=float)
    heights = transforms[:, 2, :3] @ com + transforms[:, 2, 3]
    gap = 1e-6 * float(np.max(hull.extents))
    order = np.argsort(heights, kind="stable")
    pool = np.empty(len(heights), dtype=int)
    pool[order] = np.concatenate([[0], np.cumsum(np.diff(heights[order]) > gap)])
    best_pool = int(np.argmax(np.bincount(pool, weights=probs)))
    members = np.flatnonzero(pool == best_pool)
    return transforms[members[int(np.argmax(probs[members]))]]


def load_object(
    spec: str | os.PathLike,
    *,
    scale: float | None = None,
    table: bool = False,
    pose: np.ndarray | None = None,
    decomposition: str = "hull",
) -> GraspObject:
    """Load a built-in or a mesh file as a validated, posed :class:`GraspObject`.

    Steps: read (or build) the mesh, multiply its coordinates by ``scale``, check its size, move
    the convex hull's volume centroid to the origin, then pose it:

    * ``table=False``: ``world_T_source = pose @ T(-c)`` (``pose`` defaults to the identity).
    * ``table=True`` without ``pose``: the most stable resting pose (trimesh
      ``compute_stable_poses`` with sampling off, highest probability first; deterministic),
      then translated so that the lowest point is at ``z = 0`` and the hull centroid at
      ``x = y = 0``.
    * ``table=True`` with ``pose``: ``pose`` is applied, then the object is moved along z only so
      that its lowest point is at ``z = 0``.

    Args:
        spec: A built-in name (see :func:`builtin_names`, also accepted as ``builtin:NAME``, the
            form results record) or the path of a mesh file. A string equal to a built-in name is
            the built-in, even if a file of that name exists.
        scale: Factor from the file's units to metres (0.001 for millimetres). Without it, meshes
            over ``tol.MAX_OBJECT_EXTENT`` (1 m) are rejected as probably in millimetres.
        table: Rest the object on the table plane ``z = 0``.
        pose: (4, 4) float rigid transform applied after centring (see above).
        decomposition: ``"hull"`` (one convex piece: the hull) or ``"coacd"`` (approximate convex
            decomposition at concavity ``tol.COACD_CONCAVITY``; seconds per mesh, cached per
            mesh content within the process).

    Returns:
        The object in the world frame.

    Raises:
        BadInputError: bad ``scale``, ``pose`` or ``decomposition``.
        MeshError: unknown name / missing file (the message lists the built-ins), empty,
            unreadable, face-less, non-finite, flat, or too large/small a mesh.

    Warns:
        MeshWarning: the mesh is not watertight (signed distances near holes are unreliable).
    """
    scale = _check_scale(scale)
    pose = _check_pose(pose)
    if decomposition not in DECOMPOSITIONS:
        raise BadInputError(
            f"unknown decomposition {decomposition!r}; valid decompositions are: {', '.join(DECOMPOSITIONS)}"
        )

    if isinstance(spec, str) and spec.startswith("builtin:"):
        spec = spec.removeprefix("builtin:")
        if _builtin_builder(spec) is None:
            raise MeshError(f"unknown built-in object 'builtin:{spec}'; built-ins are: {', '.join(builtin_names())}")
    build = _builtin_builder(spec) if isinstance(spec, str) else None
    if build is not None:
        name, source = str(spec), f"builtin:{spec}"
        mesh = build()
    else:
        path = Path(os.fspath(spec)).expanduser().resolve()
        name, source = path.stem, str(path)
        mesh = _read_mesh_file(path, os.fspath(spec))

    if scale is not None:
        mesh.apply_scale(scale)
    _check_extent(mesh, f"'{source}'", scale, builtin=build is not None)

    watertight = bool(mesh.is_watertight)
    if watertight:
        if not mesh.is_winding_consistent:
            trimesh.repair.fix_winding(mesh)
        if mesh.volume < 0.0:
            mesh.invert()
    else:
        warnings.warn(
            f"'{source}' is not watertight (open edges or holes): inside tests and signed distances use "
            "face orientation and can be wrong near the holes; repair it (e.g. MeshLab, "
            "trimesh.repair.fill_holes) for reliable results",
            MeshWarning,
            stacklevel=2,
        )

    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            hull = mesh.convex_hull
            hull_volume = float(hull.volume)
    except Exception as exc:  # qhull raises on flat or degenerate input
        raise MeshError(f"'{source}': cannot build the convex hull ({exc}); is the mesh flat?") from exc
    if not hull_volume > tol.MIN_OBJECT_VOLUME:
        raise MeshError(
            f"'{source}': the mesh is flat (convex hull volume {hull_volume:.3g} m^3); "
            "p2popt needs a solid object"
        )

    source_T_centred = _translation(-np.asarray(hull.center_mass, dtype=float))
    if table and pose is None:
        centred = mesh.copy()
        centred.apply_transform(source_T_centred)
        rest = _stable_pose(centred, centred.convex_hull, watertight)
        world_T_source = rest @ source_T_centred
        lowest = _transformed(hull.vertices, world_T_source)[:, 2].min()
        centre = world_T_source[:3, :3] @ hull.center_mass + world_T_source[:3, 3]
        world_T_source = _translation([-centre[0], -centre[1], -lowest]) @ world_T_source
    else:
        world_T_source = (np.eye(4) if pose is None else pose) @ source_T_centred
        if table:
            lowest = _transformed(hull.vertices, world_T_source)[:, 2].min()
            world_T_source = _translation([0.0, 0.0, -lowest]) @ world_T_source

    if decomposition == "hull":
        source_pieces = [hull]
    else:
        source_pieces = [trimesh.Trimesh(v, f, process=True).convex_hull for v, f in coacd_parts(mesh)]

    world_mesh = mesh.copy()
    world_mesh.apply_transform(world_T_source)
    pieces = []
    for piece in source_pieces:
        world_piece = piece.copy()
        world_piece.apply_transform(world_T_source)
        pieces.append(world_piece)
    world_T_source = world_T_source.copy()
    world_T_source.setflags(write=False)
    return GraspObject(
        name=name,
        mesh=world_mesh,
        pieces=tuple(pieces),
        world_T_source=world_T_source,
        source=source,
        scale=1.0 if scale is None else scale,
        on_table=bool(table),
        watertight=watertight,
    )


def _transformed(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (n, 3) points."""
    return np.asarray(points, dtype=float) @ matrix[:3, :3].T + matrix[:3, 3]


def object_record(obj: GraspObject) -> dict:
    """JSON description of an object, as results store it (enough to reload it in the same pose)."""
    return {
        "name": obj.name,
        "source": obj.source,
        "scale": float(obj.scale),
        "on_table": bool(obj.on_table),
        "world_T_source": np.asarray(obj.world_T_source).tolist(),
        "extent": np.asarray(obj.extent).tolist(),
    }


def load_object_record(record, source: str | os.PathLike | None = None) -> tuple[GraspObject, np.ndarray]:
    """Reload the object of an :func:`object_record` (a result's ``object`` field).

    Args:
        record: the record (``source``, ``scale``, ``on_table``, ``world_T_source``).
        source: load this mesh file or built-in instead of the recorded source (a moved file).

    Returns:
        ``(obj, stored)``: the object as :func:`load_object` gives it now, and the stored
        ``world_T_source`` ``(4, 4)`` it was solved in. They differ when the file changed (or the
        resting-pose rule did); the caller decides whether to re-pose or refuse.

    Raises:
        BadInputError: a malformed record, or the object cannot be reloaded (the message names it).
    """
    try:
        src = str(record["source"] if source is None else source)
        scale = float(record.get("scale", 1.0))
        on_table = bool(record.get("on_table", False))
        stored = np.asarray(record["world_T_source"], dtype=float).reshape(4, 4)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise BadInputError(f"the result's object record is malformed: missing or invalid {exc}") from exc
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # mesh warnings were shown when the problem was solved
            obj = load_object(src, scale=scale, table=on_table)
    except BadInputError as exc:
        raise BadInputError(f"cannot reload the result's object '{src}': {exc}") from exc
    return obj, stored
