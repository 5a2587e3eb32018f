"""Write the example object meshes under ``examples/objects/``.

* ``nut.obj``: the built-in ``m4-nut`` in metres.
* ``nut_mm.obj``: the same nut in millimetres (load it with ``scale=0.001`` / ``--scale 0.001``).

Run with p2popt importable (``pip install -e .``, or ``PYTHONPATH=.`` in the repository root):
``python tools/write_example_objects.py [--out DIR]``. The default output folder is this
repository's ``examples/objects/``, whatever the working directory.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import trimesh

from p2popt.objects import make_builtin

#: Default output folder, found relative to this file (not the working directory).
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "examples" / "objects"


def write_obj(mesh: trimesh.Trimesh, path: Path, digits: int, header: str) -> None:
    """Write vertices and faces only (no normals, colours or materials) to an OBJ file.

    Args:
        mesh: The mesh to write.
        path: Output file.
        digits: Decimal places of the vertex coordinates.
        header: Comment written at the top of the file.
    """
    text = trimesh.exchange.obj.export_obj(
        mesh, include_normals=False, include_color=False, include_texture=False, digits=digits, header=header
    )
    path.write_text(text)


def main(argv: list[str] | None = None) -> None:
    """Write ``nut.obj`` (metres) and ``nut_mm.obj`` (millimetres)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    nut = make_builtin("m4-nut")
    write_obj(
        nut, args.out / "nut.obj", digits=15, header="p2popt builtin m4-nut (ISO 4032 M4 hex nut), metres"
    )
    nut_mm = nut.copy()
    nut_mm.apply_scale(1000.0)
    write_obj(
        nut_mm,
        args.out / "nut_mm.obj",
        digits=12,
        header="p2popt builtin m4-nut (ISO 4032 M4 hex nut), millimetres",
    )
    print(f"wrote {args.out / 'nut.obj'} and {args.out / 'nut_mm.obj'}")


if __name__ == "__main__":
    main()
