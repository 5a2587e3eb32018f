"""Render a grasp of a p2popt result to a PNG for the docs (meshcat static pages + headless Chromium).

Run from the repository root::

    p2popt solve precise --object examples/objects/nut.obj --out /tmp/nut.json
    python tools/docs_screenshot.py /tmp/nut.json docs/nut_grasp.png

The image has two panels side by side, each the page ``p2popt show RESULT --html`` writes (meshcat's
control panel hidden): the pinch framed as ``show`` frames it (object and contacts), and the whole
hand (``--frame all``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from PIL import Image

from p2popt.results import SolveResult
from p2popt.viz import screenshot, show_result


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, draw the grasp, take the screenshots; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("result", type=Path, help="result JSON")
    parser.add_argument("png", type=Path, help="output PNG")
    parser.add_argument("--grasp", type=int, default=0, help="grasp index (0 = best)")
    parser.add_argument("--geometry", default="collision", choices=["collision", "visual"])
    parser.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"), help="panel size")
    args = parser.parse_args(argv)
    result = SolveResult.load(args.result)
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        with show_result(result, args.grasp, geometry=args.geometry, animate=False) as viewer:
            for what in ("grasp", "all"):
                viewer.frame(what=what)
                page = viewer.save_html(Path(tmp) / f"{what}.html", controls=False)
                panels.append(Image.open(screenshot(page, Path(tmp) / f"{what}.png", size=tuple(args.size))))
                print(f"{what}: {viewer.view}")
        w, h = args.size
        sheet = Image.new("RGB", (2 * w + 8, h), "white")
        for i, panel in enumerate(panels):
            sheet.paste(panel.convert("RGB"), (i * (w + 8), 0))
        sheet.save(args.png, optimize=True)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
