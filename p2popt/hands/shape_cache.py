"""Collision shapes of a URDF hand, cached on disk.

Loading a hand builds Pinocchio's collision geometry (its meshes read by assimp into bounding-volume
trees, ~0.07 s for the xhand), reads every collision mesh again with trimesh for its vertices (~0.04 s)
and takes each shape's convex hull (:mod:`p2popt.hands.hulls`): ~0.12 of the xhand's ~0.14 CPU-s of
loading, the same every time for the same files. The shapes the loader makes from them (name, link,
frame, parent joint, placement ``link_T_shape`` ``(4, 4)``, kind, size [m], hull vertices ``(m, 3)``
[m] and faces ``(f, 3)``) are kept in ``$P2POPT_CACHE_DIR/shapes`` (else ``$XDG_CACHE_HOME/p2popt/shapes``,
``~/.cache/p2popt/shapes``) under a hash of everything they are made from: the URDF's bytes, the
bytes of every collision mesh the URDF names (resolved as :func:`p2popt.hands.loader.resolve_mesh_uri`
resolves it; a shape read from another file is not cached) and the pinocchio, trimesh, numpy and scipy
versions (not the files' paths: the same files elsewhere are the same shapes). A changed URDF, mesh or
library therefore builds them again; the stored arrays are the computed ones, so a cached hand's shapes
are the built ones bit for bit. A cache that cannot be read
or written (no folder, a torn or foreign file) only costs the build. Which finger moves a shape is not
stored: the loader assigns it from the parent joint and the configuration each time.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from p2popt.hands.hulls import hull_cache_dir

__all__ = ["SHAPES_FORM", "ShapeRecord", "load_shapes", "shapes_cache_dir", "shapes_key", "store_shapes"]

#: Version of what a cached entry holds and of the loader code that makes it (part of the key).
SHAPES_FORM = "p2popt-shapes-1"


@dataclass(frozen=True)
class ShapeRecord:
    """One collision shape as the loader builds it, before its finger is assigned.

    Attributes:
        name: Pinocchio's geometry object name.
        link: name of the frame the shape is placed in.
        frame_id: that frame's index in the model.
        parent_joint: index of the joint that moves the frame.
        link_T_shape: ``(4, 4)`` placement of the shape in the frame.
        kind: ``box``, ``sphere``, ``cylinder``, ``capsule`` or ``convex``.
        size: kind-specific sizes [m] (``(0,)`` to ``(3,)``).
        vertices: ``(m, 3)`` hull vertices in the shape frame [m].
        faces: ``(f, 3)`` hull triangles.
    """

    name: str
    link: str
    frame_id: int
    parent_joint: int
    link_T_shape: np.ndarray
    kind: str
    size: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray


def shapes_cache_dir() -> Path:
    """Folder of the cached shapes: ``shapes`` beside the hull cache's ``hulls``."""
    return hull_cache_dir().parent / "shapes"


def shapes_key(urdf_path: Path, mesh_files: Sequence[Path]) -> str:
    """The cache key of a URDF's collision shapes: a hash of the URDF's bytes, the bytes of every
    collision mesh file it resolves to (``mesh_files``, in the URDF's order) and the library versions the
    shapes depend on. Not the paths: the same files in another folder (a design's covered hand written to a
    temporary folder each time) are the same shapes.
    """
    import pinocchio
    import scipy
    import trimesh

    h = hashlib.sha256()
    h.update(
        f"{SHAPES_FORM}|pinocchio {pinocchio.__version__}|trimesh {trimesh.__version__}|numpy {np.__version__}|"
        f"scipy {scipy.__version__}|".encode()
    )
    h.update(Path(urdf_path).read_bytes())
    for m in mesh_files:
        data = Path(m).read_bytes()
        h.update(f"|mesh {len(data)}|".encode())
        h.update(data)
    return h.hexdigest()[:40]


def load_shapes(key: str) -> list[ShapeRecord] | None:
    """The shapes stored under ``key``, or ``None`` when there are none (or the file is not an entry)."""
    path = shapes_cache_dir() / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as d:
            names, links, kinds = d["names"].tolist(), d["links"].tolist(), d["kinds"].tolist()
            ids, T, sizes, n_size = d["ids"], d["link_T_shape"], d["sizes"], d["n_size"]
            verts, n_verts, faces, n_faces = d["vertices"], d["n_vertices"], d["faces"], d["n_faces"]
        n = len(names)
        ok = (
            len(links) == len(kinds) == n and ids.shape == (n, 2) and T.shape == (n, 4, 4) and T.dtype == np.float64
            and sizes.shape == (n, 3) and len(n_size) == len(n_verts) == len(n_faces) == n
            and verts.ndim == 2 and verts.shape[1] == 3 and verts.dtype == np.float64 and faces.ndim == 2
            and faces.shape[1] == 3 and int(n_verts.sum()) == len(verts) and int(n_faces.sum()) == len(faces)
        )  # fmt: skip
        if not ok:
            return None
    except (OSError, ValueError, KeyError, EOFError):  # not cached, or a file that is not an entry
        return None
    out = []
    v0 = f0 = 0
    for i in range(n):
        v1, f1 = v0 + int(n_verts[i]), f0 + int(n_faces[i])
        out.append(ShapeRecord(
            names[i], links[i], int(ids[i, 0]), int(ids[i, 1]), T[i].copy(), kinds[i],
            sizes[i, : int(n_size[i])].copy(), verts[v0:v1].copy(), faces[f0:f1].astype(int),
        ))  # fmt: skip
        v0, f0 = v1, f1
    return out


def store_shapes(key: str, shapes: Sequence[ShapeRecord]) -> None:
    """Write ``shapes`` under ``key`` (atomically: a reader sees no file or a whole one); an unwritable
    cache folder is silently skipped.
    """
    sizes = np.zeros((len(shapes), 3))
    for i, s in enumerate(shapes):
        sizes[i, : len(s.size)] = s.size
    arrays = {
        "names": np.array([s.name for s in shapes], dtype=str),
        "links": np.array([s.link for s in shapes], dtype=str),
        "kinds": np.array([s.kind for s in shapes], dtype=str),
        "ids": np.array([[s.frame_id, s.parent_joint] for s in shapes], dtype=np.int64).reshape(-1, 2),
        "link_T_shape": np.array([s.link_T_shape for s in shapes], dtype=np.float64).reshape(-1, 4, 4),
        "sizes": sizes,
        "n_size": np.array([len(s.size) for s in shapes], dtype=np.int64),
        "vertices": np.concatenate([s.vertices for s in shapes]).astype(np.float64) if shapes else np.zeros((0, 3)),
        "n_vertices": np.array([len(s.vertices) for s in shapes], dtype=np.int64),
        "faces": np.concatenate([s.faces for s in shapes]).astype(np.int64) if shapes else np.zeros((0, 3), int),
        "n_faces": np.array([len(s.faces) for s in shapes], dtype=np.int64),
    }
    path = shapes_cache_dir() / f"{key}.npz"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:  # an unwritable cache folder: built each time
        pass
