"""Strip outputs, execution counts and run metadata from notebooks (they are committed clean).

Run from the repository root::

    python tools/strip_notebooks.py                 # every notebook under notebooks/
    python tools/strip_notebooks.py path/to/x.ipynb

``tests/test_notebook_outputs.py`` fails while any notebook under ``notebooks/`` has outputs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]


def strip(path: Path) -> bool:
    """Strip one notebook in place; returns True when it changed."""
    nb = nbformat.read(path, as_version=4)
    changed = False
    for cell in nb.cells:
        if cell.cell_type == "code":
            changed |= bool(cell.outputs) or cell.execution_count is not None
            cell.outputs, cell.execution_count = [], None
        for key in ("execution", "collapsed", "scrolled"):
            changed |= cell.metadata.pop(key, None) is not None
    changed |= nb.metadata.pop("widgets", None) is not None
    if changed:
        nbformat.write(nb, path)
    return changed


def main(argv: list[str] | None = None) -> int:
    """Strip the given notebooks (default: all under ``notebooks/``); returns the exit code."""
    args = sys.argv[1:] if argv is None else argv
    paths = [Path(a) for a in args] or sorted((ROOT / "notebooks").rglob("*.ipynb"))
    for path in paths:
        if ".ipynb_checkpoints" not in path.parts:
            print(f"{'stripped' if strip(path) else 'clean   '} {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
