"""A hand wearing its fingertip covers: URDF, hand configuration and :class:`~p2popt.hands.Hand`.

:func:`hand_with_design` turns a hand and a design file into a new hand whose thumb and index tip
links carry the cover mesh as collision and visual geometry, whose pad candidates are spread over
the flat faces (all with the face normal) and whose ``pinch`` posture is the design posture (flat
faces together); the other fingers' ``tucked`` posture is the one the plane was designed with. The
candidates (:func:`~p2popt.design.covers.shared_face_candidates`) sit near the edge of the faces'
overlap beyond which the rest of the hand reaches least: the first three form a 1 mm triangle
there, so ``--contacts 3`` pinches a flat object on a table with the faces' lower edges. When the
faces do not overlap, :func:`~p2popt.design.covers.face_candidates` spreads them per face. It
writes, next to the cover STLs (or into ``out_dir``)::

    <hand>_covers.urdf   the original URDF with the tip links' geometry replaced (mesh paths absolute)
    <hand>_covers.yaml   the hand configuration for it

so every command can load it again: ``--hand <dir>/<hand>_covers.urdf --hand-config
<dir>/<hand>_covers.yaml`` (or ``--hand <name> --design design.json``).
"""

from __future__ import annotations

import copy
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yaml

from p2popt.design.covers import (
    Cover,
    covers_of_entry,
    export_cover,
    face_candidates,
    shared_face_candidates,
)
from p2popt.design.record import load_design
from p2popt.errors import BadInputError
from p2popt.hands.loader import build_hand, resolve_mesh_uri
from p2popt.hands.model import Hand

__all__ = ["COVER_RGBA", "covers_of", "hand_with_design", "write_covered_urdf"]

#: Visual colour of the covers in the written URDF (violet, like the viewer's extra meshes).
COVER_RGBA = (0.60, 0.20, 0.85, 1.0)
_FINGERS = ("thumb", "index")


def covers_of(hand: Hand, design: dict, rank: int = 0) -> dict[str, Cover]:
    """Build the thumb and index covers of design ``rank`` of a loaded design file."""
    try:
        entry = design["designs"][rank]
    except (IndexError, KeyError):
        raise BadInputError(
            f"design {rank} does not exist: the file has {len(design.get('designs', []))} designs"
        ) from None
    return covers_of_entry(hand, entry, design.get("wall_thickness"))


def write_covered_urdf(hand: Hand, meshes_m: dict[str, Path], path: str | os.PathLike) -> Path:
    """Write ``hand``'s URDF with the tip links' visual and collision geometry replaced by covers.

    Args:
        hand: the bare hand.
        meshes_m: per finger, the cover STL in metres (tip-link frame).
        path: the URDF to write.

    Mesh file names of the original URDF that resolve (:func:`~p2popt.hands.resolve_mesh_uri`) become
    absolute paths; ``package://`` URIs that do not stay (the returned hand keeps the original
    package folders).
    """
    try:
        tree = ET.parse(hand.urdf_path)
    except (ET.ParseError, OSError) as exc:
        raise BadInputError(f"cannot read the hand URDF '{hand.urdf_path}': {exc}") from exc
    root = tree.getroot()
    base = Path(hand.urdf_path).resolve().parent
    for mesh in root.iter("mesh"):
        found_path = resolve_mesh_uri(mesh.get("filename", ""), base, hand.package_dirs)
        if found_path is not None:
            mesh.set("filename", str(found_path))
    links = {hand.fingers[f].tip_link: f for f in meshes_m}
    found = set()
    for link in root.findall("link"):
        f = links.get(link.get("name"))
        if f is None:
            continue
        found.add(f)
        for child in list(link):
            if child.tag in ("visual", "collision"):
                link.remove(child)
        for tag in ("visual", "collision"):
            el = ET.SubElement(link, tag, {"name": f"{f}_cover"})
            ET.SubElement(el, "origin", {"xyz": "0 0 0", "rpy": "0 0 0"})
            geom = ET.SubElement(el, "geometry")
            ET.SubElement(geom, "mesh", {"filename": str(Path(meshes_m[f]).resolve())})
            if tag == "visual":
                mat = ET.SubElement(el, "material", {"name": "p2popt_cover"})
                ET.SubElement(mat, "color", {"rgba": " ".join(f"{c:g}" for c in COVER_RGBA)})
    missing = set(meshes_m) - found
    if missing:
        raise BadInputError(
            f"the URDF has no <link> for the tip links of {', '.join(sorted(missing))} "
            f"({', '.join(hand.fingers[f].tip_link for f in sorted(missing))})"
        )
    path = Path(path)
    ET.indent(tree)
    tree.write(path, encoding="unicode", xml_declaration=True)
    return path


def hand_with_design(
    hand: Hand,
    design: str | os.PathLike | dict,
    rank: int = 0,
    out_dir: str | os.PathLike | None = None,
    candidates: int = 13,
    spacing: float = 1.0e-3,
    name: str | None = None,
) -> Hand:
    """The hand wearing the covers of a design (see the module docstring).

    Args:
        hand: the bare hand the design was made for.
        design: a design file path (``p2popt design plane --out``) or its loaded content.
        rank: which of the file's designs (0 = best).
        out_dir: where to write the URDF/YAML (and STLs if the file has none); default: the folder
            of the design's cover STLs, else ``<design stem>_hand/`` next to the file, else a new
            temporary folder.
        candidates: pad candidates per flat face (``n > 1``; ``--contacts n`` uses the first ``n``).
        spacing: ring spacing of the candidates [m].
        name: name of the covered hand and stem of its URDF/YAML (default ``<hand>_covers``).

    Returns:
        The covered hand; ``hand.extra["design"]`` holds the design path, rank and cover meshes.

    Raises:
        BadInputError: unreadable design, a design for other joints, or unbuildable covers.
    """
    path = None
    if not isinstance(design, dict):
        path = Path(design)
        design = load_design(path)
    elif "_path" in design:
        path = Path(design["_path"])
    if list(design["joint_names"]) != list(hand.joint_names):
        raise BadInputError(
            f"the design was made for joints {', '.join(design['joint_names'])} ({design.get('hand')}), "
            f"but hand {hand.name} has {', '.join(hand.joint_names)}; pass the same --hand as for "
            "'p2popt design plane'"
        )
    if candidates < 2:
        raise BadInputError("a flat face needs at least 2 contact candidates")
    covers = covers_of(hand, design, rank)
    files = design.get("covers", {})
    if out_dir is None:
        stl = files.get("thumb", {}).get("stl_m")
        if stl and rank == 0:
            out_dir = Path(stl).parent
        elif path is not None:
            out_dir = path.resolve().parent / f"{path.stem}_hand"
        else:
            out_dir = Path(tempfile.mkdtemp(prefix="p2popt_design_"))
    out_dir = Path(out_dir)
    meshes = {}
    for f, cov in covers.items():
        stl = files.get(f, {}).get("stl_m")
        if rank == 0 and stl and Path(stl).is_file():
            meshes[f] = Path(stl)
        else:
            meshes[f] = export_cover(cov, out_dir)["m"]
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInputError(f"cannot create '{out_dir}': {exc}") from exc
    name = name or f"{hand.name}_covers"
    urdf = write_covered_urdf(hand, meshes, out_dir / f"{name}.urdf")

    cfg = copy.deepcopy(hand.extra.get("config", {}))
    cfg["name"] = name
    cfg["urdf"] = urdf.name
    entry = design["designs"][rank]
    q = np.asarray(entry["q"], dtype=float)
    poses = hand.frame_poses(np.eye(4), q)
    wrist_T_tip = {f: poses[hand.fingers[f].tip_frame_id] for f in _FINGERS}
    tips = {hand.fingers[f].tip_link for f in _FINGERS}
    rest = [
        s.vertices_in_link() @ poses[s.frame_id][:3, :3].T + poses[s.frame_id][:3, 3]
        for s in hand.shapes
        if s.link not in tips
    ]
    shared = shared_face_candidates(
        covers,
        wrist_T_tip,
        np.asarray(entry["plane_wrist"]["normal"]),
        candidates,
        spacing,
        obstacles=np.vstack(rest) if rest else None,
    )
    for f, cov in covers.items():
        pts = shared[f] if shared is not None else face_candidates(cov, candidates, spacing)
        if len(pts) < 2:
            raise BadInputError(f"the {f} cover's flat face is too small for {candidates} contact candidates")
        fcfg = cfg.setdefault("fingers", {}).setdefault(f, {})
        fcfg["pads"] = [
            {"point": [round(float(v), 7) for v in x], "normal": [round(float(v), 7) for v in cov.outward_normal]}
            for x in pts
        ]
    pinch = dict(cfg.get("postures", {}).get("pinch") or {})
    for f in _FINGERS:
        for j, i in zip(hand.fingers[f].joints, hand.fingers[f].q_indices, strict=True):
            pinch[j] = round(float(q[i]), 6)
    cfg.setdefault("postures", {})["pinch"] = pinch
    # the other fingers keep the posture the plane was designed with (solve precise holds them there)
    others = {j: round(float(q[i]), 6) for o in hand.others() for j, i in zip(o.joints, o.q_indices, strict=True)}
    if others:
        cfg["postures"]["tucked"] = others
    yaml_path = out_dir / f"{name}.yaml"
    header = (
        f"# {hand.name} with fingertip covers (p2popt design, rank {rank}"
        + (f", {path}" if path is not None else "")
        + "); pads on the covers' flat faces, pinch = the design posture.\n"
    )
    yaml_path.write_text(header + yaml.safe_dump(cfg, sort_keys=False))
    package_dirs = [out_dir, *hand.package_dirs]
    covered = build_hand(urdf, cfg, name=name, package_dirs=package_dirs, source=str(urdf))
    covered.extra.update(
        {
            "design": {"path": str(path) if path else None, "rank": rank, "yaml": str(yaml_path)},
            "covers": covers,
            "bare_hand": hand.name,
        }
    )
    return covered
