"""The design file (``design.json``): a contact-plane design, its energies and its cover STLs.

Format ``p2popt.design/1`` (lengths metres, angles radians, JSON floats)::

    {"format": "p2popt.design/1", "version", "hand", "hand_source", "joint_names",
     "seed", "inits", "settings", "wall_thickness", "wall_time", "workers", "n_success",
     "normals_spread_deg": angle between the top-10 normals,
     "designs": [ {"rank", "start", "success", "status", "energies": {att, rep, mani, ..., total},
                   "energies_smooth", "pad_clearance", "pad_distance", "max_crossing", "iterations", "polish_rounds",
                   "q": [nq_fingers], "plane_wrist": {"point", "normal"},
                   "plane_tips": {"thumb"|"index": {"link", "point", "normal", "outward_normal"}}} ...],
     "covers": {"thumb"|"index": {"link", "stl_mm", "stl_m", "stl_print_mm", "volume_m3",
                                  "face_area_m2", "wall_thickness", "candidates": [[x, y, z], ...]}},
     "covered_hand": {"urdf", "yaml"}}

``plane_wrist.normal`` points from the thumb side to the index side; in a tip frame,
``outward_normal`` points out of that finger's flat face (``+n`` for the thumb, ``-n`` for the index).
File paths are stored relative to the design file's folder when they lie below it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from p2popt.errors import BadInputError
from p2popt.hands.model import Hand
from p2popt.results import _jsonable

if TYPE_CHECKING:  # pragma: no cover - the plane NLP (casadi) loads only when a design runs
    from p2popt.problems.plane import PlaneDesign, PlaneResult

__all__ = ["FORMAT", "design_dict", "load_design", "plane_in_tips", "save_design"]

FORMAT = "p2popt.design/1"


_PATH_KEYS = ("stl_mm", "stl_m", "stl_print_mm", "urdf", "yaml")


def _path_entries(d: dict) -> list[dict]:
    """The dictionaries of a design file that hold file paths."""
    out = [c for c in d.get("covers", {}).values() if isinstance(c, dict)]
    if isinstance(d.get("covered_hand"), dict):
        out.append(d["covered_hand"])
    return out


def plane_in_tips(hand: Hand, design: PlaneDesign) -> dict[str, dict]:
    """The design's plane in the thumb and index tip-link frames.

    Returns:
        Per finger ``{"link", "point" (3,), "normal" (3,), "outward_normal" (3,)}`` [m], where
        ``normal`` is the wrist-frame ``n`` expressed in the tip frame.
    """
    from p2popt.problems.plane import SIDES

    poses = hand.frame_poses(np.eye(4), np.asarray(design.q))  # wrist_T_frame (wrist = hand root)
    n, p = np.asarray(design.normal), np.asarray(design.point)
    out = {}
    for f in ("thumb", "index"):
        fin = hand.fingers[f]
        T = poses[fin.tip_frame_id]
        R, t = T[:3, :3], T[:3, 3]
        n_tip = R.T @ n
        out[f] = {
            "link": fin.tip_link,
            "point": R.T @ (p - t),
            "normal": n_tip,
            "outward_normal": -SIDES[f] * n_tip,
        }
    return out


def _design_entry(hand: Hand, d: PlaneDesign, rank: int) -> dict:
    return {
        "rank": rank,
        "start": d.start,
        "success": d.success,
        "status": d.status,
        "energies": d.energies,
        "energies_smooth": d.energies_smooth,
        "pad_clearance": list(d.pad_clearance),
        "pad_distance": list(d.pad_distance),
        "max_crossing": d.max_crossing,
        "iterations": d.iterations,
        "polish_rounds": d.polish_rounds,
        "solve_time": d.solve_time,
        "q": list(d.q),
        **({"term_vars": {k: list(v) for k, v in d.term_vars.items()}} if d.term_vars else {}),
        "plane_wrist": {"point": list(d.point), "normal": list(d.normal)},
        "plane_tips": plane_in_tips(hand, d),
    }


def design_dict(result: PlaneResult, hand: Hand, covers: dict[str, dict] | None = None) -> dict:
    """JSON-ready design file content from a :class:`PlaneResult` and (optionally) cover entries."""
    d = {
        "format": FORMAT,
        "version": result.version,
        "hand": result.hand,
        "hand_source": result.hand_source,
        "joint_names": list(result.joint_names),
        "seed": result.seed,
        "inits": result.inits,
        "settings": result.settings,
        "wall_thickness": result.settings.get("wall_thickness"),
        "wall_time": result.wall_time,
        "workers": result.workers,
        "n_success": result.n_success,
        "normals_spread_deg": float(np.degrees(result.normals_spread(10))),
        "designs": [_design_entry(hand, x, k) for k, x in enumerate(result.designs)],
        "covers": covers or {},
    }
    return _jsonable(d)


def save_design(path: str | os.PathLike, content: dict) -> Path:
    """Write a design file; STL paths below its folder are stored relative to it."""
    path = Path(path)
    base = path.resolve().parent
    content = json.loads(json.dumps(_jsonable({k: v for k, v in content.items() if k != "_path"})))
    for entry in _path_entries(content):
        for key in _PATH_KEYS:
            if entry.get(key):
                p = Path(entry[key]).resolve()
                try:
                    entry[key] = str(p.relative_to(base))
                except ValueError:
                    entry[key] = str(p)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(content, indent=1, allow_nan=False))
    except OSError as exc:
        raise BadInputError(f"cannot write the design file '{path}': {exc}") from exc
    return path


def load_design(path: str | os.PathLike) -> dict:
    """Read and check a design file; STL paths come back absolute.

    Raises:
        BadInputError: missing file, invalid JSON, wrong format or missing fields (the message says which).
    """
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"design file '{path}' does not exist; write one with 'p2popt design plane --out'")
    try:
        d: Any = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInputError(f"design file '{path}' is not valid JSON: {exc}") from exc
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise BadInputError(f'\'{path}\' is not a p2popt design file (expected "format": "{FORMAT}")')
    try:
        designs = d["designs"]
        if not designs:
            raise ValueError("'designs' is empty")
        for e in designs:
            for f in ("thumb", "index"):
                tip = e["plane_tips"][f]
                if len(tip["point"]) != 3 or len(tip["outward_normal"]) != 3:
                    raise ValueError(f"plane_tips.{f} needs 3-vectors")
            if len(e["q"]) != len(d["joint_names"]):
                raise ValueError("'q' and 'joint_names' differ in length")
    except (KeyError, TypeError, ValueError) as exc:
        raise BadInputError(f"design file '{path}' is malformed: missing or invalid field {exc}") from exc
    base = path.resolve().parent
    for entry in _path_entries(d):
        for key in _PATH_KEYS:
            if entry.get(key):
                entry[key] = str((base / entry[key]).resolve())
    d["_path"] = str(path.resolve())
    return d
