"""Reading hand model files without a configuration: the URDF behind a URDF or MJCF file and the
geometry of one Pinocchio collision object (shared by the loader and the configuration drafter).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh

from p2popt.errors import HandError

#: File suffixes read as MJCF.
MJCF_SUFFIXES = (".xml", ".mjcf")


def is_mjcf(path: str | os.PathLike) -> bool:
    """Whether ``path`` names an MJCF file (by suffix)."""
    return str(path).lower().endswith(MJCF_SUFFIXES)

__all__ = ["model_files", "shape_geometry"]


def model_files(path: str | os.PathLike) -> tuple[Path, list[Path], Path | None]:
    """``(urdf_path, package_dirs, mjcf_path)`` of a URDF or MJCF hand model file.

    An MJCF file is compiled by MuJoCo and rewritten as URDF (:func:`p2popt.hands.mjcf.mjcf_to_urdf`).
    """
    path = Path(path)
    if is_mjcf(path):
        from p2popt.hands.mjcf import mjcf_to_urdf  # MuJoCo is imported only for MJCF hands

        conv = mjcf_to_urdf(path)
        return conv.urdf_path, [conv.urdf_path.parent], conv.mjcf_path
    return path, [path.resolve().parent], None


def shape_geometry(go: pin.GeometryObject) -> tuple[str, tuple, np.ndarray]:
    """``(kind, size, vertices (m, 3))`` of a Pinocchio collision object in its own frame [m]."""
    g = go.geometry
    tname = type(g).__name__
    if tname == "Box":
        size = 2.0 * np.asarray(g.halfSide, dtype=float)
        return "box", tuple(size), trimesh.creation.box(size).vertices
    if tname == "Sphere":
        r = float(g.radius)
        return "sphere", (r,), trimesh.creation.icosphere(subdivisions=2, radius=r).vertices
    if tname == "Cylinder":
        r, h = float(g.radius), 2.0 * float(g.halfLength)
        return "cylinder", (r, h), trimesh.creation.cylinder(radius=r, height=h, sections=24).vertices
    if tname == "Capsule":
        r, h = float(g.radius), 2.0 * float(g.halfLength)
        return "capsule", (r, h), trimesh.creation.capsule(height=h, radius=r, count=[12, 12]).vertices
    path = go.meshPath
    if not path or not Path(path).is_file():
        raise HandError(f"collision mesh of '{go.name}' not found: '{path}' (type {tname})")
    mesh = trimesh.load(path, force="mesh", process=True)
    scale = np.asarray(go.meshScale, dtype=float)
    verts = np.asarray(mesh.vertices, dtype=float) * scale
    return "convex", (), verts
