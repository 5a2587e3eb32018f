"""Meshcat views of hands, objects, grasps and trajectories.

(Module length: one viewer class and the pure framing geometry it needs -- occlusion tests, view
directions, coarse hulls -- each tested on its own; they change together, so they stay in one file.)

A :class:`GraspViewer` draws into a meshcat scene (a live viewer served on ``127.0.0.1``, or a
self-contained static page). Typical use::

    from p2popt.results import SolveResult
    from p2popt.viz import show_result

    with show_result(SolveResult.load("nut.json")) as viewer:
        viewer.save_html("nut.html")          # opens offline in any browser

Scene layout (meshcat paths below ``/meshcat/p2popt``):

* ``hand/<link>/<k>``: hand geometry, each link node posed at ``world_T_link``;
* ``object``, ``table``, ``contacts/<i>/{point,normal}``, ``extra/<name>``.

Framing: meshcat 0.3.2 orbits its camera about the viewer origin and has no command to move that
orbit target. :meth:`GraspViewer.frame` therefore translates the whole ``p2popt`` node by
``-target`` (so the framed point sits at the viewer origin) and places the camera at
``/Cameras/default/rotated/<object>`` at a distance that fits the framed sphere in the vertical
field of view. Coordinates shown by the viewer are world coordinates minus ``target``.

Colours are chosen so that a screenshot can be checked automatically: the hand is blue
(:data:`HAND_RGB`), the object orange (:data:`OBJECT_RGB`), the background and table nearly grey.

All lengths are metres. Quaternions in result records are **wxyz**.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from p2popt.errors import BadInputError, P2POptError

if TYPE_CHECKING:  # pragma: no cover
    import meshcat

    from p2popt.hands import Hand
    from p2popt.objects import GraspObject
    from p2popt.results import Contact, Grasp, SolveResult, Trajectory

#: Hand colour (RGB in [0, 1]): saturated blue, hue 220 degrees.
HAND_RGB = (0.10, 0.33, 0.92)
#: Colour of an arm's links (a hand mounted on an arm).
ARM_RGB = (0.78, 0.78, 0.8)
#: Object colour: orange, hue 30 degrees.
OBJECT_RGB = (1.00, 0.50, 0.00)
#: Table colour: light warm grey (saturation < 0.1).
TABLE_RGB = (0.80, 0.78, 0.75)
#: Contact point colour: red.
CONTACT_RGB = (0.90, 0.05, 0.10)
#: Contact normal (inward, the push on the object) colour: green.
NORMAL_RGB = (0.05, 0.70, 0.20)
#: Default colour of extra meshes (contact plane, fingertip covers): violet, half transparent.
EXTRA_RGBA = (0.60, 0.20, 0.85, 0.55)
#: Background gradient, top and bottom (neutral greys).
BACKGROUND_TOP_RGB = (1.0, 1.0, 1.0)
BACKGROUND_BOTTOM_RGB = (0.80, 0.81, 0.83)

#: Hand geometry kinds accepted by :func:`hand_link_meshes`.
GEOMETRIES = ("collision", "visual")
#: Vertical field of view of meshcat's default camera [deg].
CAMERA_FOV_DEG = 75.0
#: Edges sharper than this stay sharp when shading meshes [rad].
_SHADING_CREASE = 0.6
#: meshcat's default grid is 20 m wide with 0.5 m cells; scaled by this it has 1 cm cells.
_GRID_SCALE = 0.02
_ROOT = "p2popt"
#: Headless Chromium flags that render meshcat's WebGL page without a GPU (see STACK_NOTES).
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
)
_HIDE_CONTROLS = "<style>.dg.main { display: none !important; }</style>"


# --------------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LinkMesh:
    """A mesh rigidly attached to a hand frame.

    Attributes:
        name: geometry name (unique within the hand).
        link: name of the frame the mesh moves with.
        frame_id: Pinocchio frame index of ``link``.
        mesh: triangle mesh in the ``link`` frame [m].
        rgb: colour from the URDF material (visual geometry) or ``None``.
    """

    name: str
    link: str
    frame_id: int
    mesh: trimesh.Trimesh
    rgb: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class ExtraMesh:
    """An additional mesh to draw: a contact plane, fingertip covers, a support...

    Attributes:
        mesh: triangle mesh [m], in the world frame, or in the frame of ``link`` when given.
        rgba: colour and opacity in [0, 1].
        link: hand link the mesh is attached to (it then follows the hand and its animation).
    """

    mesh: trimesh.Trimesh
    rgba: tuple[float, float, float, float] = EXTRA_RGBA
    link: str | None = None


@dataclass(frozen=True)
class CameraView:
    """Where :meth:`GraspViewer.frame` put the camera.

    Attributes:
        target: ``(3,)`` framed point in the world [m] (drawn at the viewer origin).
        position: ``(3,)`` camera position in the world [m].
        radius: radius of the framed sphere about ``target`` [m].
        fov_deg: vertical field of view [deg].
    """

    target: tuple[float, float, float]
    position: tuple[float, float, float]
    radius: float
    fov_deg: float = CAMERA_FOV_DEG

    @property
    def distance(self) -> float:
        """Camera-to-target distance [m]."""
        return float(np.linalg.norm(np.subtract(self.position, self.target)))


# --------------------------------------------------------------------------------------------------
# Geometry helpers (pure functions, no meshcat)
# --------------------------------------------------------------------------------------------------


def hand_link_meshes(hand: Hand, geometry: str = "collision") -> list[LinkMesh]:
    """Meshes of a hand's links, each in its link frame.

    Args:
        hand: the hand.
        geometry: ``collision`` (the convex shapes p2popt optimises with, ``hand.shapes``) or
            ``visual`` (the URDF's visual geometry: boxes, cylinders, spheres, capsules and mesh
            files resolved with ``hand.package_dirs``).

    Returns:
        One :class:`LinkMesh` per geometry object.

    Raises:
        BadInputError: unknown ``geometry``, a URDF without visual geometry, or a visual mesh file
            that cannot be read (the message suggests ``geometry="collision"``).
    """
    if geometry == "collision":
        return [
            LinkMesh(s.name, s.link, s.frame_id, s.trimesh(frame="link")) for s in hand.shapes
        ]
    if geometry != "visual":
        raise BadInputError(f"unknown geometry {geometry!r}; valid: {', '.join(GEOMETRIES)}")
    return _visual_meshes(hand)


def _visual_meshes(hand: Hand) -> list[LinkMesh]:
    import pinocchio as pin

    try:
        gmodel = pin.buildGeomFromUrdf(
            hand.model, str(hand.urdf_path), pin.GeometryType.VISUAL,
            package_dirs=[str(p) for p in hand.package_dirs],
        )
    except (RuntimeError, ValueError) as exc:
        raise BadInputError(
            f"cannot read the visual geometry of hand {hand.name} ({exc}); use --geometry collision"
        ) from exc
    out = []
    for g in gmodel.geometryObjects:
        frame = hand.model.frames[g.parentFrame]
        # GeometryObject.placement is relative to the parent joint; express it in the frame.
        link_T_geom = (frame.placement.inverse() * g.placement).homogeneous
        mesh = _geometry_mesh(g, hand.name)
        mesh.apply_transform(np.asarray(link_T_geom))
        rgb = tuple(float(c) for c in np.asarray(g.meshColor)[:3])
        out.append(LinkMesh(g.name, frame.name, int(g.parentFrame), mesh, rgb))
    if not out:
        raise BadInputError(f"hand {hand.name}'s URDF has no visual geometry; use --geometry collision")
    return out


def _geometry_mesh(g: Any, hand_name: str) -> trimesh.Trimesh:
    """Triangle mesh of one Pinocchio geometry object in its own frame."""
    kind = type(g.geometry).__name__
    shape = g.geometry
    if kind == "Box":
        return trimesh.creation.box(extents=2.0 * np.asarray(shape.halfSide))
    if kind == "Sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=float(shape.radius))
    if kind == "Cylinder":
        return trimesh.creation.cylinder(radius=float(shape.radius), height=2.0 * float(shape.halfLength))
    if kind == "Capsule":
        return trimesh.creation.capsule(height=2.0 * float(shape.halfLength), radius=float(shape.radius))
    path = Path(g.meshPath)
    if not path.is_file():
        raise BadInputError(
            f"visual mesh '{g.meshPath}' of hand {hand_name} ({g.name}) does not exist; use --geometry collision"
        )
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - any reader failure is a bad mesh file
        raise BadInputError(
            f"cannot read visual mesh '{path}' of hand {hand_name}: {exc}; use --geometry collision"
        ) from exc
    mesh.apply_scale(np.asarray(g.meshScale, dtype=float))
    return mesh


def arrow_mesh(tail: np.ndarray, head: np.ndarray, radius: float) -> trimesh.Trimesh:
    """An arrow from ``tail`` to ``head`` (world points ``(3,)`` [m]), shaft radius ``radius`` [m].

    The cone takes the last ``min(0.35 L, 6 radius)`` of the length ``L`` and is 2.2 radii wide.
    """
    tail, head = np.asarray(tail, dtype=float), np.asarray(head, dtype=float)
    axis = head - tail
    length = float(np.linalg.norm(axis))
    if length < 1e-12:
        raise BadInputError("arrow needs distinct tail and head points")
    cone_len = min(0.35 * length, 6.0 * radius)
    shaft = trimesh.creation.cylinder(radius=radius, height=length - cone_len, sections=16)
    shaft.apply_translation([0.0, 0.0, (length - cone_len) / 2.0])
    cone = trimesh.creation.cone(radius=2.2 * radius, height=cone_len, sections=16)
    cone.apply_translation([0.0, 0.0, length - cone_len])
    arrow = trimesh.util.concatenate([shaft, cone])
    T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis / length)
    T[:3, 3] = tail
    arrow.apply_transform(T)
    return arrow


def view_direction(
    target: np.ndarray,
    pinch_axis: np.ndarray | None = None,
    palm_point: np.ndarray | None = None,
    up: Sequence[float] = (0.0, 0.0, 1.0),
) -> np.ndarray:
    """Unit direction ``(3,)`` from the target towards the camera.

    Looks at a pinch across its axis (thumb and index contacts side by side) from the side away
    from the palm and a little from above; falls back to a three-quarter view ``(1, -1, 0.8)``.

    Args:
        target: ``(3,)`` framed point [m].
        pinch_axis: ``(3,)`` thumb-to-index direction, or ``None``.
        palm_point: ``(3,)`` a point of the palm (the wrist), or ``None``.
        up: world up direction.
    """
    up = np.asarray(up, dtype=float)
    d = np.array([1.0, -1.0, 0.8])
    if palm_point is not None:
        away = np.asarray(target, dtype=float) - np.asarray(palm_point, dtype=float)
        if np.linalg.norm(away) > 1e-9:
            away /= np.linalg.norm(away)
            d = away + 0.6 * up
    if pinch_axis is not None and np.linalg.norm(pinch_axis) > 1e-9:
        u = np.asarray(pinch_axis, dtype=float) / np.linalg.norm(pinch_axis)
        perp = d - (d @ u) * u
        if np.linalg.norm(perp) < 1e-6:  # looking along the pinch: pick any perpendicular
            perp = np.cross(u, up if abs(u @ up) < 0.9 else np.array([1.0, 0.0, 0.0]))
        d = perp / np.linalg.norm(perp) + 0.25 * u
    return d / np.linalg.norm(d)


def unoccluded_direction(
    target: np.ndarray,
    distance: float,
    preferred: np.ndarray,
    occluders: Sequence[trimesh.Trimesh],
    probes: np.ndarray | None = None,
    n_candidates: int = 400,
    min_elevation: float | None = None,
) -> np.ndarray:
    """The camera direction closest to ``preferred`` from which the framed points are visible.

    Candidates are ``n_candidates`` directions spread evenly over the sphere (a Fibonacci lattice).
    A candidate ``d`` puts the camera at ``target + distance d``; it scores the fraction of the
    segments from ``target`` and each probe point to the camera that no occluder triangle crosses
    (a camera inside a finger scores 0). Among the best-scoring candidates the one with the largest
    ``d . preferred`` wins.

    Args:
        target: ``(3,)`` framed point [m].
        distance: camera distance from ``target`` [m].
        preferred: ``(3,)`` preferred direction (unit).
        occluders: meshes that may hide the view (the hand, the table), world frame.
        probes: ``(k, 3)`` further points that should be visible (e.g. the object's box corners).
        n_candidates: number of directions tried.
        min_elevation: smallest ``d_z`` allowed (e.g. ``0.05`` to stay above a table).

    Returns:
        ``(3,)`` unit direction from the target towards the camera.
    """
    preferred = np.asarray(preferred, dtype=float)
    preferred = preferred / np.linalg.norm(preferred)
    if not occluders:
        return preferred
    cand = np.vstack([preferred, _sphere_directions(n_candidates)])
    if min_elevation is not None:
        cand = cand[cand[:, 2] >= min_elevation]
    starts = np.vstack([np.asarray(target, dtype=float)[None, :], np.zeros((0, 3)) if probes is None else probes])
    cams = np.asarray(target, dtype=float) + distance * cand  # (c, 3)
    origins = np.repeat(starts[None, :, :], len(cand), axis=0).reshape(-1, 3)
    ends = np.repeat(cams[:, None, :], len(starts), axis=1).reshape(-1, 3)
    blocked = segments_hit_convex(origins, ends, [coarse_hull(m) for m in occluders])
    visible = 1.0 - blocked.reshape(len(cand), len(starts)).mean(axis=1)
    best = visible >= visible.max() - 1e-9
    score = np.where(best, cand @ preferred, -np.inf)
    return cand[int(np.argmax(score))]


def segments_hit_convex(origins: np.ndarray, ends: np.ndarray, hulls: Sequence[trimesh.Trimesh]) -> np.ndarray:
    """Which segments cross the interior of any of the convex meshes (Cyrus-Beck clipping).

    For a hull ``{x : n_j . x <= d_j}`` and the segment ``x(t) = o + t (e - o)``, ``t`` in
    ``[0, 1]``: entering planes (``n_j . v < 0``) raise ``t_in``, leaving ones lower ``t_out``;
    the segment hits when ``t_in < t_out``.

    Args:
        origins: ``(s, 3)`` segment starts [m].
        ends: ``(s, 3)`` segment ends [m].
        hulls: convex meshes (their face planes are used; see :func:`coarse_hull` for speed).

    Returns:
        ``(s,)`` bool, True where a segment enters a hull.
    """
    origins, ends = np.asarray(origins, dtype=float), np.asarray(ends, dtype=float)
    v = ends - origins
    hit = np.zeros(len(origins), dtype=bool)
    for hull in hulls:
        # prefilter: segments passing within the hull's bounding sphere
        centre = 0.5 * (hull.bounds[0] + hull.bounds[1])
        r = float(np.max(np.linalg.norm(hull.vertices - centre, axis=1)))
        s = np.clip(np.einsum("ij,ij->i", centre - origins, v) / np.maximum(np.einsum("ij,ij->i", v, v), 1e-30), 0, 1)
        near = np.linalg.norm(origins + s[:, None] * v - centre, axis=1) < r
        near &= ~hit
        if not np.any(near):
            continue
        n, d = _planes(hull)
        o, vn = origins[near], v[near]
        num = d[None, :] - o @ n.T  # (s, f): >= 0 where the start is inside plane j
        den = vn @ n.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        t_in = np.max(np.where(den < 0, t, 0.0), axis=1, initial=0.0)
        t_out = np.min(np.where(den > 0, t, 1.0), axis=1, initial=1.0)
        parallel_out = np.any((np.abs(den) < 1e-15) & (num < 0), axis=1)
        hit[np.flatnonzero(near)] = (t_in < t_out - 1e-9) & ~parallel_out
    return hit


def _planes(hull: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Distinct face planes ``n . x <= d`` of a convex mesh: normals ``(f, 3)``, offsets ``(f,)``."""
    n = np.asarray(hull.face_normals, dtype=float)
    d = np.einsum("ij,ij->i", n, np.asarray(hull.triangles_center, dtype=float))
    scale = max(float(np.max(hull.extents)), 1e-9)
    _, keep = np.unique(np.round(np.column_stack([n, d / scale]), 6), axis=0, return_index=True)
    return n[keep], d[keep]


def coarse_hull(mesh: trimesh.Trimesh, max_vertices: int = 96) -> trimesh.Trimesh:
    """Convex hull of at most ``max_vertices`` of the hull's vertices (farthest-point sampling).

    Inscribed in the true hull; on a rounded 10 mm fingertip the faces sag by ~0.1 mm, which is
    plenty for occlusion tests at a fraction of the planes.
    """
    hull = mesh.convex_hull
    v = np.asarray(hull.vertices, dtype=float)
    if len(v) <= max_vertices:
        return hull
    chosen = [int(np.argmax(np.linalg.norm(v - v.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(v - v[chosen[0]], axis=1)
    for _ in range(max_vertices - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(v - v[chosen[-1]], axis=1))
    return trimesh.Trimesh(v[chosen]).convex_hull


def _sphere_directions(n: int) -> np.ndarray:
    """``n`` unit vectors ``(n, 3)`` spread evenly over the sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z**2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def frame_sphere(points: np.ndarray, margin: float = 1.6, min_radius: float = 0.01) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` and radius [m] of a sphere framing ``points`` ``(k, 3)``.

    The centre is the middle of the axis-aligned bounding box; the radius is ``margin`` times the
    largest distance of a point to it, at least ``min_radius``.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise BadInputError("nothing finite to frame")
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1)))
    return centre, max(margin * radius, min_radius)


# --------------------------------------------------------------------------------------------------
# The viewer
# --------------------------------------------------------------------------------------------------


class GraspViewer:
    """A meshcat scene of hands, objects, contacts, extra meshes and trajectories.

    Args:
        visualizer: an existing ``meshcat.Visualizer`` to draw into; by default a new one is
            started (a local server subprocess, about 1-3 s), which :meth:`close` stops.

    The viewer is a context manager: ``with GraspViewer() as v: ...`` closes the server it started.
    """

    def __init__(self, visualizer: meshcat.Visualizer | None = None) -> None:
        import meshcat

        self._owns_server = visualizer is None
        if visualizer is None:
            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL; we report it
                visualizer = meshcat.Visualizer()
        self.vis = visualizer
        self.root = visualizer[_ROOT]
        self._hands: dict[str, tuple[Hand, list[LinkMesh], list[str]]] = {}
        self._focus: list[np.ndarray] = []  # points the camera must frame
        self._scene: list[np.ndarray] = []  # every drawn point (for the grid height)
        self._pinch_axis: np.ndarray | None = None
        self._palm: np.ndarray | None = None
        self._grid_z: float | None = None
        self._occluders: list[trimesh.Trimesh] = []  # what may hide the framed points
        self._probes: list[np.ndarray] = []  # points that should stay visible
        self.view: CameraView | None = None
        self.vis["/Background"].set_property("top_color", list(BACKGROUND_TOP_RGB))
        self.vis["/Background"].set_property("bottom_color", list(BACKGROUND_BOTTOM_RGB))
        self.vis["/Axes"].set_property("visible", False)

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        """URL of the live viewer (open it in a browser)."""
        return self.vis.url()

    def close(self) -> None:
        """Stop the meshcat server this viewer started (no-op for a borrowed visualizer)."""
        proc = getattr(self.vis.window, "server_proc", None)
        if self._owns_server and proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        with contextlib.suppress(Exception):
            self.vis.window.zmq_socket.close(linger=0)

    def __enter__(self) -> GraspViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ drawing
    def add_mesh(
        self,
        path: str,
        mesh: trimesh.Trimesh,
        rgba: Sequence[float],
        on_top: bool = False,
        focus: bool = False,
    ) -> None:
        """Draw ``mesh`` (world frame [m]) at ``p2popt/<path>``.

        Args:
            path: node path below the ``p2popt`` root.
            mesh: triangle mesh.
            rgba: colour (3 values) or colour and opacity (4 values), in [0, 1].
            on_top: draw through other geometry (no depth test), for markers.
            focus: include the mesh in what :meth:`frame` frames by default.
        """
        self.root[path].set_object(_geometry(mesh), _material(rgba, on_top))
        verts = np.asarray(mesh.vertices, dtype=float)
        self._scene.append(verts)
        if focus:
            self._focus.append(verts)

    def add_object(self, obj: GraspObject | trimesh.Trimesh, rgb: Sequence[float] = OBJECT_RGB) -> None:
        """Draw the object (a :class:`~p2popt.objects.GraspObject` or a world-frame mesh)."""
        mesh = obj if isinstance(obj, trimesh.Trimesh) else obj.mesh
        self.add_mesh("object", mesh, rgb, focus=True)
        lo, hi = np.asarray(mesh.bounds, dtype=float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        self._probes.append(0.5 * (lo + hi) + 0.7 * (corners - 0.5 * (lo + hi)))

    def add_table(self, half_width: float | None = None, thickness: float = 0.004) -> None:
        """Draw the table: a slab whose top is the plane ``z = 0``.

        Args:
            half_width: half side of the square slab [m]; default 3x the drawn scene, >= 5 cm.
            thickness: slab thickness [m].
        """
        centre = np.zeros(3)
        if self._scene:
            pts = np.vstack(self._scene)
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            if half_width is None:
                half_width = 3.0 * float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        half_width = max(0.05, half_width or 0.0)
        slab = trimesh.creation.box(extents=[2 * half_width, 2 * half_width, thickness])
        slab.apply_translation([centre[0], centre[1], -thickness / 2.0])
        self.root["table"].set_object(_geometry(slab), _material(TABLE_RGB))
        self._occluders.append(slab)
        self._grid_z = -thickness - 1e-4

    def add_hand(
        self,
        hand: Hand,
        world_T_wrist: np.ndarray,
        q_fingers: np.ndarray,
        geometry: str = "collision",
        rgb: Sequence[float] | None = HAND_RGB,
        name: str = "hand",
        attached: Mapping[str, ExtraMesh] | None = None,
    ) -> None:
        """Draw a hand at a configuration.

        Args:
            hand: the hand.
            world_T_wrist: ``(4, 4)`` wrist pose.
            q_fingers: ``(hand.nq_fingers,)`` finger joints [rad].
            geometry: ``collision`` or ``visual`` (see :func:`hand_link_meshes`).
            rgb: colour of every link; ``None`` keeps the URDF colours (visual geometry).
            name: node name; several hands can be drawn under different names.
            attached: extra meshes given in a link's frame (``ExtraMesh.link`` set), e.g. covers.
        """
        meshes = hand_link_meshes(hand, geometry)
        links = sorted({m.link for m in meshes} | {e.link for e in (attached or {}).values() if e.link})
        for link in links:
            hand.frame_id(link)  # FrameNotFoundError lists the valid names
        arm_links = {sh.link for sh in hand.shapes if sh.finger == "arm"}  # a hand on an arm: the arm in grey
        for k, m in enumerate(meshes):
            colour = rgb if rgb is not None else (m.rgb or HAND_RGB)
            if m.link in arm_links:
                colour = ARM_RGB
            self.root[f"{name}/{m.link}/{k}"].set_object(_geometry(m.mesh), _material(colour))
        for key, extra in (attached or {}).items():
            if not extra.link:
                raise BadInputError(f"attached mesh '{key}' needs ExtraMesh.link (or draw it with add_extra)")
            self.root[f"{name}/{extra.link}/extra_{key}"].set_object(_geometry(extra.mesh), _material(extra.rgba))
        self._hands[name] = (hand, meshes, links)
        poses = self.set_hand(world_T_wrist, q_fingers, name=name)
        for m in meshes:
            world_mesh = m.mesh.copy()
            world_mesh.apply_transform(poses[m.frame_id])
            self._scene.append(np.asarray(world_mesh.vertices))
            self._occluders.append(world_mesh)
        self._palm = np.asarray(world_T_wrist, dtype=float)[:3, 3].copy()

    def set_hand(self, world_T_wrist: np.ndarray, q_fingers: np.ndarray, name: str = "hand") -> list[np.ndarray]:
        """Move a drawn hand to a new configuration; returns the world poses of all frames."""
        if name not in self._hands:
            raise BadInputError(f"no hand named '{name}' is drawn; drawn: {', '.join(self._hands) or 'none'}")
        hand, _, links = self._hands[name]
        poses = hand.frame_poses(world_T_wrist, q_fingers)
        for link in links:
            self.root[f"{name}/{link}"].set_transform(poses[hand.frame_id(link)])
        return poses

    def add_contacts(
        self, contacts: Iterable[Contact], arrow_length: float | None = None, radius: float | None = None
    ) -> None:
        """Draw contacts as red points and their inward normals as green arrows.

        Each arrow starts at the contact point and points along the inward object normal (the
        direction the finger pushes the object). Markers are drawn through other geometry.

        Args:
            contacts: :class:`~p2popt.results.Contact` records.
            arrow_length: arrow length [m]; default 60 % of the framed size, in [3 mm, 3 cm].
            radius: point radius [m]; default arrow_length / 8.
        """
        contacts = list(contacts)
        if not contacts:
            return
        pts = np.array([c.point for c in contacts], dtype=float)
        size = self._focus_size(pts)
        arrow_length = arrow_length or float(np.clip(0.6 * size, 3e-3, 3e-2))
        radius = radius or arrow_length / 8.0
        for i, c in enumerate(contacts):
            p, n = np.asarray(c.point, dtype=float), np.asarray(c.normal, dtype=float)
            n = n / max(np.linalg.norm(n), 1e-12)
            ball = trimesh.creation.icosphere(subdivisions=2, radius=radius)
            ball.apply_translation(p)
            self.add_mesh(f"contacts/{i}/point", ball, CONTACT_RGB, on_top=True)
            self.add_mesh(
                f"contacts/{i}/normal", arrow_mesh(p, p + arrow_length * n, radius / 2.5), NORMAL_RGB, on_top=True
            )
        self._focus.append(pts)
        thumb = [c.point for c in contacts if c.finger == "thumb"]
        index = [c.point for c in contacts if c.finger == "index"]
        if thumb and index:
            self._pinch_axis = np.mean(index, axis=0) - np.mean(thumb, axis=0)

    def add_extra(self, name: str, extra: ExtraMesh | trimesh.Trimesh) -> None:
        """Draw an extra world-frame mesh (contact plane, cover...) at ``extra/<name>``."""
        extra = extra if isinstance(extra, ExtraMesh) else ExtraMesh(extra)
        if extra.link:
            raise BadInputError(f"extra mesh '{name}' is attached to link {extra.link}: pass it to add_hand")
        self.add_mesh(f"extra/{name}", extra.mesh, extra.rgba)

    def add_trajectory(
        self,
        trajectory: Trajectory,
        name: str = "hand",
        fps: int = 30,
        play: bool = True,
        carry_object: bool = True,
    ) -> int:
        """Animate a drawn hand along a trajectory (meshcat animation, "Animations" panel).

        Joints and the wrist position are interpolated linearly between knots, the wrist
        orientation by normalised linear interpolation of the (sign-aligned) **wxyz** quaternions,
        and forward kinematics is evaluated at every animation frame. In ``lift`` phases the object
        and the contact markers move rigidly with the wrist when ``carry_object``.

        Args:
            trajectory: :class:`~p2popt.results.Trajectory`.
            name: the drawn hand to move.
            fps: animation frames per second.
            play: start playing when the page opens.
            carry_object: move the object with the wrist during ``lift``.

        Returns:
            The number of animation frames.
        """
        import meshcat.animation

        from p2popt.results import pose_matrix

        if name not in self._hands:
            raise BadInputError(f"no hand named '{name}' is drawn; call add_hand first")
        hand, _, links = self._hands[name]
        t = np.asarray(trajectory.t, dtype=float)
        q = np.asarray(trajectory.q, dtype=float).reshape(len(t), -1)
        pos = np.asarray(trajectory.wrist_position, dtype=float).reshape(len(t), 3)
        quat = np.asarray(trajectory.wrist_quaternion_wxyz, dtype=float).reshape(len(t), 4)
        if len(t) < 2 or not np.all(np.diff(t) > 0):
            raise BadInputError("trajectory needs >= 2 knots with increasing times")
        for k in range(1, len(quat)):  # same hemisphere, so interpolation takes the short way
            if quat[k] @ quat[k - 1] < 0:
                quat[k] = -quat[k]
        phase = list(trajectory.phase)
        lift = [i for i, p in enumerate(phase) if p == "lift"]
        world_T_grip = pose_matrix(pos[lift[0] - 1], quat[lift[0] - 1]) if lift and lift[0] > 0 else None
        times = np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)
        anim = meshcat.animation.Animation(default_framerate=fps)
        carried = [p for p in ("object", "contacts") if carry_object and world_T_grip is not None]
        for f, tf in enumerate(times):
            qf = np.array([np.interp(tf, t, q[:, j]) for j in range(q.shape[1])])
            pf = np.array([np.interp(tf, t, pos[:, j]) for j in range(3)])
            wf = np.array([np.interp(tf, t, quat[:, j]) for j in range(4)])
            world_T_wrist = pose_matrix(pf, wf)
            poses = hand.frame_poses(world_T_wrist, qf)
            with anim.at_frame(self.root, f) as frame:
                for link in links:
                    frame[f"{name}/{link}"].set_transform(poses[hand.frame_id(link)])
                if carried:
                    moved = world_T_wrist @ np.linalg.inv(world_T_grip) if tf >= t[lift[0] - 1] else np.eye(4)
                    for p in carried:
                        frame[p].set_transform(moved)
        self.vis.set_animation(anim, play=play, repetitions=1)
        return len(times)

    def add_joint_trajectory(
        self,
        t: Sequence[float],
        q: np.ndarray,
        phase: Sequence[str],
        world_T_root: np.ndarray,
        name: str = "robot",
        fps: int = 30,
        play: bool = True,
        carry_object: bool = True,
        wrist_frame: str | None = None,
    ) -> int:
        """Animate a drawn hand (or a hand on an arm) along joint samples with a fixed root pose.

        ``q`` ``(T, nq_fingers)`` is interpolated linearly in time (for an arm + hand: the 19-joint motion of
        :mod:`p2popt.problems.arm_motion`); during ``lift`` samples the object and the contact markers move
        rigidly with ``wrist_frame`` from the first lift sample on, when ``carry_object``.

        Returns:
            The number of animation frames.
        """
        import meshcat.animation

        if name not in self._hands:
            raise BadInputError(f"no hand named '{name}' is drawn; call add_hand first")
        hand, _, links = self._hands[name]
        t = np.asarray(t, dtype=float)
        q = np.asarray(q, dtype=float).reshape(len(t), -1)
        if len(t) < 2 or not np.all(np.diff(t) > 0):
            raise BadInputError("trajectory needs >= 2 samples with increasing times")
        phase = list(phase)
        lift = [i for i, p in enumerate(phase) if p == "lift"]
        wf = hand.frame_id(wrist_frame or hand.wrist_frame)
        grip = None
        if carry_object and lift and lift[0] > 0:
            grip = hand.frame_poses(world_T_root, q[lift[0] - 1])[wf]
        times = np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)
        anim = meshcat.animation.Animation(default_framerate=fps)
        for f, tf in enumerate(times):
            qf = np.array([np.interp(tf, t, q[:, j]) for j in range(q.shape[1])])
            poses = hand.frame_poses(world_T_root, qf)
            with anim.at_frame(self.root, f) as frame:
                for link in links:
                    frame[f"{name}/{link}"].set_transform(poses[hand.frame_id(link)])
                if grip is not None:
                    moved = poses[wf] @ np.linalg.inv(grip) if tf >= t[lift[0] - 1] else np.eye(4)
                    for p in ("object", "contacts"):
                        frame[p].set_transform(moved)
        self.vis.set_animation(anim, play=play, repetitions=1)
        return len(times)

    # ------------------------------------------------------------------ camera
    def _focus_size(self, extra_points: np.ndarray | None = None) -> float:
        pts = [*self._focus] + ([extra_points] if extra_points is not None else [])
        if not pts:
            return 0.02
        allp = np.vstack(pts)
        return float(np.max(allp.max(axis=0) - allp.min(axis=0)))

    def frame(
        self,
        points: np.ndarray | None = None,
        what: str = "grasp",
        margin: float | None = None,
        direction: Sequence[float] | None = None,
        min_radius: float = 0.03,
    ) -> CameraView:
        """Point the camera at the scene and fit it in the view.

        Args:
            points: ``(k, 3)`` world points to frame; default: the object and the contacts
                (``what="grasp"``) or everything drawn (``what="all"``).
            what: ``grasp`` or ``all`` (ignored when ``points`` is given).
            margin: framed radius over the points' radius about their box centre (default 1.6 for
                ``grasp``, 1.1 for ``all``).
            direction: ``(3,)`` from the target towards the camera; default: the unoccluded
                direction (:func:`unoccluded_direction`) closest to :func:`view_direction`.
            min_radius: smallest framed radius [m].

        Returns:
            The :class:`CameraView` (also kept as ``self.view``).
        """
        if points is None:
            if what not in ("grasp", "all"):
                raise BadInputError(f"frame what={what!r}; valid: grasp, all")
            source = self._focus if what == "grasp" and self._focus else self._scene
            if not source:
                raise BadInputError("nothing drawn to frame")
            points = np.vstack(source)
        if margin is None:
            margin = 1.1 if what == "all" else 1.6
        target, radius = frame_sphere(points, margin, min_radius)
        distance = radius / np.sin(np.radians(CAMERA_FOV_DEG) / 2.0)
        if direction is None:
            d = unoccluded_direction(
                target, distance, view_direction(target, self._pinch_axis, self._palm), self._occluders,
                probes=np.vstack(self._probes) if self._probes else None,
                min_elevation=0.05 if self._grid_z is not None else None,
            )
        else:
            d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
        offset = distance * d  # camera - target, world frame (z up)
        # the p2popt node moves the target to the origin, about which meshcat's camera orbits
        self.root.set_transform(_translation(-target))
        cam = self.vis["/Cameras/default/rotated/<object>"]
        # "rotated" is world rotated +90 deg about x (three.js is y-up): (x, y, z)_world -> (x, z, -y)
        cam.set_property("position", [float(offset[0]), float(offset[2]), float(-offset[1])])
        cam.set_property("near", float(distance / 100.0))
        cam.set_property("far", float(distance * 100.0))
        # a 1 cm grid under everything drawn (or just under the table)
        zmin = float(np.vstack(self._scene)[:, 2].min()) if self._scene else 0.0
        grid_z = self._grid_z if self._grid_z is not None else zmin - 1e-3
        grid = np.diag([_GRID_SCALE, _GRID_SCALE, _GRID_SCALE, 1.0])
        grid[:3, 3] = [-target[0], -target[1], grid_z - target[2]]
        self.vis["/Grid"].set_transform(grid)
        self.view = CameraView(tuple(target.tolist()), tuple((target + offset).tolist()), float(radius))
        return self.view

    # ------------------------------------------------------------------ output
    def static_html(self) -> str:
        """Self-contained HTML page of the scene (meshcat's static export; opens offline)."""
        return self.vis.static_html()

    def save_html(self, path: str | os.PathLike, controls: bool = True) -> Path:
        """Write :meth:`static_html` to ``path``; returns the path.

        Args:
            path: output file.
            controls: keep meshcat's control panel (``False`` hides it, e.g. for screenshots).
        """
        path = Path(path)
        if not path.resolve().parent.is_dir():
            raise BadInputError(f"cannot write '{path}': folder '{path.parent}' does not exist")
        html = self.static_html()
        if not controls:
            html = html.replace("</head>", _HIDE_CONTROLS + "</head>", 1)
        path.write_text(html, encoding="utf-8")
        return path

    def notebook(self, height: int = 480, live: bool = False) -> Any:
        """The scene for a Jupyter cell: a static snapshot (default) or the live viewer iframe.

        Make it the last expression of the cell. The static snapshot is embedded in the notebook
        and keeps working after the kernel stops; the live iframe follows later drawing calls.
        """
        return self.vis.jupyter_cell(height=height) if live else self.vis.render_static(height=height)

    def serve(self, seconds: float | None = None) -> None:
        """Keep the live viewer running for ``seconds`` (``None``: until Ctrl-C)."""
        end = None if seconds is None else time.monotonic() + seconds
        try:
            while end is None or time.monotonic() < end:
                time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
        except KeyboardInterrupt:
            pass


# --------------------------------------------------------------------------------------------------
# Screenshots
# --------------------------------------------------------------------------------------------------


def find_chromium() -> str | None:
    """Path of a Chromium executable on ``PATH`` (``chromium``, ``chromium-browser``), or ``None``."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(
    html_path: str | os.PathLike,
    png_path: str | os.PathLike,
    size: tuple[int, int] = (800, 600),
    chromium: str | None = None,
    budget_ms: int = 8000,
    timeout: float = 120.0,
) -> Path:
    """Render a (static meshcat) page with headless Chromium and save a PNG screenshot.

    WebGL runs on SwiftShader (no GPU needed); ``budget_ms`` of virtual time lets the page load its
    embedded scene and play animations before the shot.

    Args:
        html_path: the page.
        png_path: output PNG.
        size: window ``(width, height)`` in pixels.
        chromium: executable (default :func:`find_chromium`).
        budget_ms: virtual time before the screenshot [ms].
        timeout: wall-time limit [s].

    Raises:
        P2POptError: no Chromium, or Chromium failed (its stderr is in the message).
    """
    chromium = chromium or find_chromium()
    if chromium is None:
        raise P2POptError("no Chromium found: install it (Debian: apt-get install chromium) to take screenshots")
    png_path = Path(png_path).resolve()
    with tempfile.TemporaryDirectory(prefix="p2popt-chromium-") as profile:
        cmd = [
            chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}",
            f"--virtual-time-budget={int(budget_ms)}", f"--screenshot={png_path}", Path(html_path).resolve().as_uri(),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0 or not png_path.is_file():
        raise P2POptError(f"chromium failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return png_path


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------


def reload_object(record: Mapping[str, Any], source: str | os.PathLike | None = None) -> tuple[trimesh.Trimesh, bool]:
    """Reload the object of a result's ``object`` record, posed as it was solved.

    The object is reloaded with :func:`p2popt.objects.load_object` from ``source``
    (``builtin:NAME`` or a path), ``scale`` and ``on_table``. If the reloaded pose differs from the
    stored ``world_T_source`` (the file changed, or p2popt's resting-pose rule did), the mesh is
    moved to the stored pose and a warning says so.

    Args:
        record: ``SolveResult.object``.
        source: load this mesh file or built-in instead of the recorded source (a moved file).

    Returns:
        ``(mesh, on_table)``: the world-frame mesh [m] and whether a table was used.

    Raises:
        BadInputError: the record misses fields; MeshError: the mesh cannot be reloaded.
    """
    from p2popt.objects import load_object_record

    obj, stored = load_object_record(record, source)
    mesh = obj.mesh.copy()
    if not np.allclose(obj.world_T_source, stored, atol=1e-7):
        warnings.warn(
            f"object '{obj.source}' reloads in a different pose than it was solved in; drawing it in the "
            "stored pose",
            stacklevel=2,
        )
        mesh.apply_transform(stored @ np.linalg.inv(obj.world_T_source))
    return mesh, bool(obj.on_table)


def show_result(
    result: SolveResult,
    grasp: int = 0,
    geometry: str = "collision",
    viewer: GraspViewer | None = None,
    hand: Hand | None = None,
    hand_config: str | os.PathLike | None = None,
    obj: GraspObject | trimesh.Trimesh | str | os.PathLike | None = None,
    extras: Mapping[str, ExtraMesh | trimesh.Trimesh] | None = None,
    animate: bool = True,
    frame: str = "grasp",
    hand_rgb: Sequence[float] | None = HAND_RGB,
) -> GraspViewer:
    """Draw one grasp of a result: hand, object, table, contacts, extras, trajectory; frame it.

    Args:
        result: a :class:`~p2popt.results.SolveResult`.
        grasp: index into ``result.grasps`` (sorted: valid first, best first).
        geometry: hand geometry, ``collision`` or ``visual``.
        viewer: draw into this viewer (default: start a new one).
        hand: the hand (default: reloaded from ``result.hand_source`` and ``hand_config``).
        hand_config: YAML hand configuration for a URDF ``hand_source``.
        obj: the object, or the path / built-in name to reload it from (default: the recorded
            source; see :func:`reload_object`).
        extras: extra meshes (contact plane, covers); link-attached ones move with the hand.
        animate: add the grasp's trajectory, when it has one, as an animation (for a result of
            ``solve --arm``: the arm and the hand are drawn on the arm's base and the 19-joint motion,
            home to lift, is animated).
        frame: ``grasp`` (object and contacts) or ``all`` (everything drawn).
        hand_rgb: hand colour; ``None`` uses the URDF materials (visual geometry).

    Returns:
        The viewer (close it, or use it as a context manager).
    """
    g = select_grasp(result, grasp)
    if hand is None:
        from p2popt.hands import load_hand

        hand = load_hand(result.hand_source, hand_config)
    if tuple(hand.joint_names) != tuple(result.joint_names):
        raise BadInputError(
            f"result was solved for joints {', '.join(result.joint_names)} but hand {hand.name} has "
            f"{', '.join(hand.joint_names)}; pass the hand (and --hand-config) used for the solve"
        )
    on_table = bool(result.settings.get("table", result.object.get("on_table", False)))
    if obj is None or isinstance(obj, (str, os.PathLike)):
        mesh, _ = reload_object(result.object, obj)
    else:
        mesh = obj if isinstance(obj, trimesh.Trimesh) else obj.mesh
    extras = dict(extras or {})
    attached = {k: (e if isinstance(e, ExtraMesh) else ExtraMesh(e)) for k, e in extras.items()}
    attached = {k: e for k, e in attached.items() if e.link}
    arm_hand = None
    if result.extra.get("arm") and g.arm and "q" in g.arm:
        from p2popt.arms import arm_hand_from_record

        arm_hand = arm_hand_from_record(result.extra["arm"], hand)
    viewer = viewer or GraspViewer()
    try:
        viewer.add_object(mesh)
        if arm_hand is not None:  # the arm and the hand as one robot on its base
            q_all = np.concatenate([np.asarray(g.arm["q"], dtype=float), np.asarray(g.q)])
            viewer.add_hand(
                arm_hand.robot, arm_hand.world_T_base, q_all, geometry="collision", rgb=hand_rgb or HAND_RGB,
                attached=attached, name="robot",
            )
        else:
            viewer.add_hand(
                hand, g.world_T_wrist, np.asarray(g.q), geometry=geometry, rgb=hand_rgb, attached=attached
            )
        viewer.add_contacts(g.contacts)
        for k, e in extras.items():
            if k not in attached:
                viewer.add_extra(k, e)
        if on_table:
            viewer.add_table()
        viewer.frame(what=frame)
        motion = (g.arm or {}).get("trajectory") if arm_hand is not None else None
        if animate and motion is not None:
            viewer.add_joint_trajectory(
                motion["t"], np.asarray(motion["q"]), motion["phase"], arm_hand.world_T_base, name="robot",
                wrist_frame=hand.wrist_frame,
            )
        elif animate and g.trajectory is not None and arm_hand is None:
            viewer.add_trajectory(g.trajectory)
    except BaseException:
        viewer.close()
        raise
    return viewer


def select_grasp(result: SolveResult, index: int) -> Grasp:
    """``result.grasps[index]`` with a helpful error when out of range."""
    n = len(result.grasps)
    if n == 0:
        raise BadInputError("the result has no grasps to show")
    if not -n <= index < n:
        raise BadInputError(f"grasp {index} does not exist: the result has {n} grasps (0..{n - 1})")
    return result.grasps[index]


# --------------------------------------------------------------------------------------------------
# meshcat helpers
# --------------------------------------------------------------------------------------------------


def _geometry(mesh: trimesh.Trimesh) -> Any:
    """Meshcat geometry of a mesh, vertices split at creases so flat faces look flat."""
    import meshcat.geometry as mg

    shaded = trimesh.graph.smooth_shade(mesh, angle=_SHADING_CREASE)
    return mg.TriangularMeshGeometry(np.asarray(shaded.vertices), np.asarray(shaded.faces))


def _material(rgba: Sequence[float], on_top: bool = False) -> Any:
    import meshcat.geometry as mg

    rgba = tuple(float(c) for c in rgba)
    r, g, b = (int(round(255 * min(max(c, 0.0), 1.0))) for c in rgba[:3])
    opacity = rgba[3] if len(rgba) > 3 else 1.0
    kwargs: dict[str, Any] = {}
    if on_top:  # transparent objects render after opaque ones; without depth test they stay visible
        kwargs = {"depthTest": False, "transparent": True}
    return mg.MeshPhongMaterial(color=(r << 16) | (g << 8) | b, opacity=opacity, shininess=20, **kwargs)


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


__all__ = [
    "CHROMIUM_FLAGS",
    "CONTACT_RGB",
    "EXTRA_RGBA",
    "GEOMETRIES",
    "HAND_RGB",
    "NORMAL_RGB",
    "OBJECT_RGB",
    "TABLE_RGB",
    "CameraView",
    "ExtraMesh",
    "GraspViewer",
    "LinkMesh",
    "arrow_mesh",
    "coarse_hull",
    "find_chromium",
    "frame_sphere",
    "hand_link_meshes",
    "reload_object",
    "screenshot",
    "segments_hit_convex",
    "select_grasp",
    "unoccluded_direction",
    "show_result",
    "view_direction",
]
