"""Render a hand with its fingertip covers to a PNG for the docs (meshcat static pages + headless Chromium).

Run from the repository root::

    p2popt design plane --hand xhand --out /tmp/d/design.json --stl-dir /tmp/d/covers
    p2popt solve precise --design /tmp/d/design.json --object m4-nut --table --contacts 3 --out /tmp/d/nut.json
    python tools/covers_screenshot.py /tmp/d/design.json docs/xhand_covers.png --result /tmp/d/nut.json

Left panel: the hand at the design posture, covers drawn half-transparent on the tip links and the
contact plane as a thin violet square. Right panel (with ``--result``): the best grasp of a
``solve precise --design`` result, framed on the object.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from p2popt.design import covers_of, hand_with_design, load_design
from p2popt.hands import load_hand
from p2popt.results import SolveResult
from p2popt.viz import ExtraMesh, GraspViewer, screenshot, show_result


def _plane_patch(point: np.ndarray, normal: np.ndarray, size: float = 0.05) -> trimesh.Trimesh:
    """A ``size`` x ``size`` x 0.2 mm box centred on ``point``, thin along ``normal`` (world frame)."""
    box = trimesh.creation.box((size, size, 2e-4))
    z = np.asarray(normal) / np.linalg.norm(normal)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = point
    box.apply_transform(T)
    return box


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, draw the panels, take the screenshots; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("design", type=Path, help="design JSON (p2popt design plane --out)")
    parser.add_argument("png", type=Path, help="output PNG")
    parser.add_argument("--hand", default=None, help="hand (default: the design's)")
    parser.add_argument("--hand-config", default=None)
    parser.add_argument("--result", type=Path, default=None, help="a solve precise --design result to show too")
    parser.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"), help="panel size")
    args = parser.parse_args(argv)
    design = load_design(args.design)
    hand = load_hand(args.hand or design["hand_source"], args.hand_config)
    entry = design["designs"][0]
    covers = covers_of(hand, design)
    q = np.asarray(entry["q"])
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        with GraspViewer() as viewer:
            attached = {
                f"{f}_cover": ExtraMesh(c.mesh, rgba=(0.60, 0.20, 0.85, 0.6), link=c.link) for f, c in covers.items()
            }
            viewer.add_hand(hand, np.eye(4), q, attached=attached)
            plane = entry["plane_wrist"]
            viewer.add_extra("plane", ExtraMesh(_plane_patch(np.array(plane["point"]), np.array(plane["normal"])),
                                                rgba=(0.60, 0.20, 0.85, 0.25)))
            # look along the plane (the flat faces edge-on, meeting), framed on the two covers
            poses = hand.frame_poses(np.eye(4), q)
            pts = np.vstack([c.mesh.vertices @ poses[hand.frame_id(c.link)][:3, :3].T
                             + poses[hand.frame_id(c.link)][:3, 3] for c in covers.values()])
            n = np.array(plane["normal"])
            side = np.cross(n, pts.mean(axis=0))
            side = side / np.linalg.norm(side) + 0.25 * n
            viewer.frame(points=pts, margin=2.0, direction=side / np.linalg.norm(side))
            page = viewer.save_html(Path(tmp) / "design.html", controls=False)
            panels.append(Image.open(screenshot(page, Path(tmp) / "design.png", size=tuple(args.size))))
        if args.result is not None:
            covered = hand_with_design(hand, args.design)
            result = SolveResult.load(args.result)
            with show_result(result, 0, hand=covered, animate=False) as viewer:
                viewer.frame(what="grasp")
                page = viewer.save_html(Path(tmp) / "grasp.html", controls=False)
                panels.append(Image.open(screenshot(page, Path(tmp) / "grasp.png", size=tuple(args.size))))
        w, h = args.size
        sheet = Image.new("RGB", (len(panels) * (w + 8) - 8, h), "white")
        for i, panel in enumerate(panels):
            sheet.paste(panel.convert("RGB"), (i * (w + 8), 0))
        sheet.save(args.png, optimize=True)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
