"""Convex hulls of collision shapes, cached on disk.

Loading a hand computes the convex hull of every collision shape's vertices (trimesh's Qhull call and
its face repair: ~7 ms per 648-vertex xhand mesh, ~0.1 s per hand). :func:`convex_hull` keeps each hull
in ``$P2POPT_CACHE_DIR/hulls`` (else ``$XDG_CACHE_HOME/p2popt/hulls``, ``~/.cache/p2popt/hulls``) under
a hash of the input vertices (their shape and bytes) and of the numpy, scipy and trimesh versions
(Qhull ships with scipy), so a changed mesh or an upgraded library computes it again; the stored arrays
are the computed ones, so a cached hull is the computed hull bit for bit. A cache that cannot be read
or written (no folder, a torn or foreign file) only costs the computation.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["HULL_FORM", "convex_hull", "hull_cache_dir"]

#: Version of what a cached hull holds (part of the key).
HULL_FORM = "p2popt-hull-1"


def hull_cache_dir() -> Path:
    """Folder of the cached hulls: ``$P2POPT_CACHE_DIR/hulls``, else ``$XDG_CACHE_HOME/p2popt/hulls``
    (``~/.cache/p2popt/hulls``).
    """
    root = os.environ.get("P2POPT_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "p2popt"
    )
    return Path(root) / "hulls"


def _key(vertices: np.ndarray) -> str:
    import scipy
    import trimesh

    h = hashlib.sha256()
    h.update(f"{HULL_FORM}|numpy {np.__version__}|scipy {scipy.__version__}|trimesh {trimesh.__version__}|".encode())
    h.update(f"{vertices.dtype.str}{vertices.shape}|".encode())
    h.update(vertices.tobytes())
    return h.hexdigest()[:40]


def convex_hull(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (m, 3) float, faces (f, 3) int)`` of ``trimesh.Trimesh(vertices).convex_hull``, from
    the disk cache when it holds this input's hull (module docstring).

    Args:
        vertices: ``(n, 3)`` points [m].
    """
    v = np.ascontiguousarray(vertices, dtype=float)
    path = hull_cache_dir() / f"{_key(v)}.npz"
    try:
        with np.load(path, allow_pickle=False) as d:
            hv, hf = d["vertices"], d["faces"]
        if hv.dtype == np.float64 and hv.ndim == 2 and hv.shape[1] == 3 and hf.ndim == 2 and hf.shape[1] == 3:
            return hv, hf.astype(int, copy=False)
    except (OSError, ValueError, KeyError, EOFError):  # not cached, or a file that is not a hull
        pass
    import trimesh

    hull = trimesh.Trimesh(v).convex_hull
    hv, hf = np.asarray(hull.vertices, dtype=float), np.asarray(hull.faces, dtype=int)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp.npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, vertices=hv, faces=hf)
            os.replace(tmp, path)  # atomic: a reader sees no file or a whole one
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:  # an unwritable cache folder: computed each time
        pass
    return hv, hf
