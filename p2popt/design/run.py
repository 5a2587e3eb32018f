"""``p2popt design plane`` as a library call, and :func:`designed_hand` (a cached design per hand)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from p2popt.design.covers import covers_of_entry, export_cover
from p2popt.design.hand import hand_with_design
from p2popt.design.record import design_dict, save_design
from p2popt.hands.model import Hand

if TYPE_CHECKING:  # pragma: no cover - the plane NLP (casadi) loads only when a design runs
    from p2popt.problems.plane import PlaneResult, PlaneSettings, PlaneTerm

__all__ = ["designed_hand", "export_design", "run_plane_design"]


def run_plane_design(
    hand: Hand,
    inits: int = 1000,
    seed: int = 0,
    out: str | os.PathLike = "design.json",
    stl_dir: str | os.PathLike = "covers",
    top_k: int = 10,
    workers: int = 1,
    backend: str = "processes",
    settings: PlaneSettings | None = None,
    terms: Sequence[PlaneTerm] = (),
    progress: Callable[[int, int], None] | None = None,
) -> tuple[PlaneResult, dict, Path]:
    """Design the contact plane of ``hand``, build and export the best design's covers.

    Writes ``out`` (the design file, :mod:`p2popt.design.record`), the cover STLs into ``stl_dir``
    (:func:`~p2popt.design.covers.export_cover`) and, next to them, the covered hand's URDF and
    YAML (:func:`~p2popt.design.hand.hand_with_design`).

    Returns:
        ``(result, content, path)``: the multi-start result, the design file content and its path.

    Raises:
        NoSolutionError: no start converged.
        BadInputError: unwritable paths or unbuildable covers.
    """
    from p2popt.problems.plane import ContactPlaneProblem

    problem = ContactPlaneProblem(hand, settings, terms)
    result = problem.solve(inits, seed, top_k=top_k, workers=workers, backend=backend, progress=progress)
    result.best  # noqa: B018 - raises NoSolutionError with advice when nothing converged
    content, path = export_design(hand, result, out, stl_dir)
    return result, content, path


def export_design(
    hand: Hand,
    result: PlaneResult,
    out: str | os.PathLike = "design.json",
    stl_dir: str | os.PathLike = "covers",
    name: str | None = None,
) -> tuple[dict, Path]:
    """Write the design file of ``result`` (best design first), its covers' STLs and the covered hand.

    Args:
        hand: the bare hand.
        result: a plane design result (its first design is the one the covers are built from).
        out: the design file to write.
        stl_dir: folder of the STLs and of the covered hand's URDF/YAML.
        name: the covered hand's name (default ``<hand>_covers``).

    Returns:
        ``(content, path)``: the design file content and its path.

    Raises:
        BadInputError: unwritable paths or unbuildable covers (:class:`~p2popt.design.covers.CoverError`).
    """
    content = design_dict(result, hand)
    entries = {}
    for f, cover in covers_of_entry(hand, content["designs"][0], content["wall_thickness"]).items():
        paths = export_cover(cover, stl_dir)
        entries[f] = {
            "link": cover.link,
            "stl_mm": str(paths["mm"]),
            "stl_m": str(paths["m"]),
            "stl_print_mm": str(paths["print_mm"]) if "print_mm" in paths else None,
            "print_error": cover.printable_error,
            "volume_m3": float(cover.mesh.volume),
            "face_area_m2": cover.face_area,
            "wall_thickness": cover.wall_thickness,
        }
    content["covers"] = entries
    path = save_design(out, content)
    covered = hand_with_design(hand, path, out_dir=stl_dir, name=name)
    content["covered_hand"] = {
        "urdf": str(Path(covered.urdf_path).resolve()),
        "yaml": str(Path(covered.extra["design"]["yaml"]).resolve()),
    }
    for f, e in entries.items():
        e["candidates"] = covered.fingers[f].pads.tolist()
    path = save_design(out, content)
    return content, path


def _cache_root() -> Path:
    root = os.environ.get("P2POPT_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "p2popt"


def designed_hand(
    hand: Hand,
    obj: object = None,
    inits: int = 200,
    seed: int = 0,
    workers: int = 1,
    settings: PlaneSettings | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> Hand:
    """``hand`` wearing the covers of its best contact-plane design, designed once and cached on disk.

    The design does not depend on the object (``obj`` is accepted for pipeline signatures such as
    ``benchmarks/opt_sr.py``'s ``(hand, obj) -> problem``). The design folder is
    ``<cache>/designs/<hand>-<key>/`` with ``<cache>`` = ``$P2POPT_CACHE`` or ``~/.cache/p2popt`` and
    ``key`` a hash of the hand files, the settings, ``inits`` and ``seed``; concurrent callers each
    write a private folder and the first complete one is kept.

    Raises:
        NoSolutionError: no start of the design converged.
    """
    import hashlib
    import json
    import shutil
    import tempfile
    from dataclasses import asdict

    from p2popt import __version__
    from p2popt.problems.plane import PlaneSettings

    settings = settings or PlaneSettings()
    h = hashlib.sha256()
    h.update(Path(hand.urdf_path).read_bytes())
    h.update(json.dumps(hand.extra.get("config", {}), sort_keys=True, default=str).encode())
    h.update(json.dumps([asdict(settings), inits, seed, __version__], sort_keys=True).encode())
    root = Path(cache_dir) if cache_dir is not None else _cache_root() / "designs"
    final = root / f"{hand.name}-{h.hexdigest()[:16]}"
    if not (final / "design.json").is_file():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{hand.name}-", dir=root))
        try:
            run_plane_design(hand, inits, seed, tmp / "design.json", tmp, workers=workers, settings=settings)
            try:
                tmp.rename(final)
            except OSError:  # another process finished first: keep theirs
                pass
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return hand_with_design(hand, final / "design.json", out_dir=final)
