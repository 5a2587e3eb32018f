"""The design dataset of the physics surrogate: simulated precision grasps on many contact-plane designs.

A design dataset is a batch folder (:mod:`p2popt.batch`) made by ``p2popt design dataset``:

1. **Planes.** Plane 0 is the optimised design of the hand (:func:`p2popt.design.run_plane_design`,
   ``inits`` starts of the plane NLP). Planes ``k >= 1`` are sampled around it with ``plane_seed``:
   the normal is tilted by an angle ``theta ~ U(0, tilt)`` about a uniformly random axis
   perpendicular to it, and the plane is shifted along its new normal by ``delta ~ U(-offset, offset)``
   (``n_k = Rot(a, theta) n_0``, ``p_k = p_0 + delta n_k``), with the optimised posture ``q_0`` kept as
   the design posture. Every plane gets printable covers and a covered hand
   (``planes/pNNN/<hand>_pNNN.urdf`` + ``.yaml``); a plane whose covers cannot be built is recorded
   with the reason and gets no grasps.
2. **Grasps.** On every covered hand and training object, one batch job of ``starts`` precise
   (thumb-index) starts, object on a table (the table protocol), each valid grasp simulated by the
   MuJoCo validator at ``mass`` (100 g by default).
3. **Records.** One record per ``(plane, object, start)`` (:func:`read_records`): the plane
   (``normal``, ``offset = n^T p`` [m], ``point``), the grasp posture ``q`` (all finger joints, the hand's
   ``joint_names`` order) and ``q_ti`` (thumb then index joints, the surrogate's input), the object, the
   start, whether the optimiser found a valid grasp and the outcome ``held``: the start gave a valid
   grasp that holds in simulation (every start counts, as in Opt. SR).

Resuming: planes whose covered hand files exist are not rebuilt, batch jobs whose result file is
complete are skipped (:func:`p2popt.batch.run_batch`), and records are always read back from the
result files, so an interruption loses only running jobs and never repeats a record.
``phys.json`` in the folder records the planes, the objects and every setting.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from p2popt.batch import BatchJob
from p2popt.errors import BadInputError, P2POptError

__all__ = [
    "DESCRIPTION",
    "RECORDS",
    "describe_phys",
    "phys_jobs",
    "prepare_planes",
    "read_records",
    "sample_planes",
]

#: Dataset description written next to the batch results.
DESCRIPTION = "phys.json"
#: Records written (derived from the result files) after every run.
RECORDS = "records.jsonl"
FORMAT = "p2popt-phys-dataset/1"


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation of ``v`` (3,) about the unit ``axis`` (3,) by ``angle`` [rad]."""
    return v * np.cos(angle) + np.cross(axis, v) * np.sin(angle) + axis * (axis @ v) * (1.0 - np.cos(angle))


def sample_planes(
    normal: Sequence[float],
    point: Sequence[float],
    n_planes: int,
    tilt: float = np.radians(25.0),
    offset: float = 3e-3,
    seed: int = 0,
) -> list[dict]:
    """Plane 0 = ``(normal, point)``; planes 1..n-1 sampled around it (module docstring).

    Args:
        normal: (3,) unit normal of the optimised plane (wrist frame).
        point: (3,) its point [m].
        n_planes: planes in all (>= 1).
        tilt: largest tilt of the normal [rad].
        offset: largest shift along the normal [m].
        seed: seed of the sampling.

    Returns:
        Per plane ``{"normal", "point", "offset" (n^T p), "tilt_deg", "shift_mm"}``.
    """
    if n_planes < 1:
        raise BadInputError(f"a design dataset needs at least 1 plane, got {n_planes}")
    n0 = np.asarray(normal, dtype=float)
    n0 = n0 / np.linalg.norm(n0)
    p0 = np.asarray(point, dtype=float)
    rng = np.random.default_rng(seed)
    out = [{"normal": n0, "point": p0, "tilt_deg": 0.0, "shift_mm": 0.0}]
    for _ in range(n_planes - 1):
        a = rng.normal(size=3)
        a -= n0 * (a @ n0)
        a /= np.linalg.norm(a)
        theta = float(rng.uniform(0.0, tilt))
        delta = float(rng.uniform(-offset, offset))
        n = _rotate(n0, a, theta)
        out.append({"normal": n, "point": p0 + delta * n, "tilt_deg": float(np.degrees(theta)),
                    "shift_mm": delta * 1e3})
    return [
        {**d, "normal": [float(v) for v in d["normal"]], "point": [float(v) for v in d["point"]],
         "offset": float(np.dot(d["normal"], d["point"]))}
        for d in out
    ]


def prepare_planes(
    hand_spec: str,
    folder: str | os.PathLike,
    n_planes: int,
    tilt: float,
    offset: float,
    plane_seed: int = 0,
    inits: int = 50,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """Design the optimised plane, sample the others and build every plane's covered hand (resumable).

    Returns:
        Per plane ``{"index", "normal", "point", "offset", "tilt_deg", "shift_mm", "q_design",
        "hand": URDF path or None, "error": why the covers failed or ""}``.
    """
    from p2popt import __version__
    from p2popt.design.run import export_design
    from p2popt.hands import load_hand
    from p2popt.problems.plane import ContactPlaneProblem, PlaneDesign, PlaneResult

    say = progress or (lambda _m: None)
    folder = Path(folder)
    hand = load_hand(hand_spec)
    built: list = []

    def plane_problem():  # built only when a plane still needs it (a resumed dataset skips it)
        if not built:
            built.append(ContactPlaneProblem(hand))
        return built[0]

    base_file = folder / "planes" / "optimised.json"
    if base_file.is_file():
        base = json.loads(base_file.read_text())
    else:
        result = plane_problem().solve(inits, seed=0, top_k=1, workers=1)
        best = result.best
        base = {"normal": list(best.normal), "point": list(best.point), "q": list(best.q), "inits": inits,
                "energies": dict(best.energies)}
        base_file.parent.mkdir(parents=True, exist_ok=True)
        base_file.write_text(json.dumps(base, indent=1) + "\n")
        say(f"optimised plane: n = {np.round(best.normal, 4).tolist()} ({inits} starts)")
    samples = sample_planes(base["normal"], base["point"], n_planes, tilt, offset, plane_seed)
    q0 = np.asarray(base["q"], dtype=float)
    planes = []
    for k, smp in enumerate(samples):
        name = f"{hand.name}_p{k:03d}"
        pdir = folder / "planes" / f"p{k:03d}"
        urdf = pdir / f"{name}.urdf"
        status = pdir / "status.json"
        entry = {"index": k, **smp, "q_design": [float(v) for v in q0]}
        if status.is_file():
            planes.append({**entry, **json.loads(status.read_text())})
            continue
        problem = plane_problem()
        core = problem.core_of(smp["normal"], smp["point"], q0)
        ev = problem.evaluate(core).figures
        design = PlaneDesign(
            start=k, success=True, status="sampled" if k else "optimised", normal=tuple(smp["normal"]),
            point=tuple(float(v) for v in ev["point"]), q=tuple(float(v) for v in q0), energies=ev["energies"],
            energies_smooth=ev["energies_smooth"], pad_clearance=ev["clearance"], pad_distance=ev["pad_distance"],
            max_crossing=ev["crossing"], iterations=0, solve_time=0.0,
            self_penetration=problem.self_penetration(q0),
        )
        result = PlaneResult(hand.name, hand.source or str(hand.urdf_path), tuple(hand.joint_names), plane_seed, 1,
                             {"wall_thickness": problem.settings.wall_thickness}, (design,), 1, (design.total,), 0.0, 1,
                             __version__)
        try:
            export_design(hand, result, pdir / "design.json", pdir, name=name)
            state = {"hand": str(urdf.resolve()), "error": "", "crossing_mm": ev["crossing"] * 1e3}
        except P2POptError as exc:
            state = {"hand": None, "error": str(exc), "crossing_mm": ev["crossing"] * 1e3}
        pdir.mkdir(parents=True, exist_ok=True)
        status.write_text(json.dumps(state) + "\n")
        say(f"plane {k}: tilt {smp['tilt_deg']:.1f} deg, shift {smp['shift_mm']:+.2f} mm, "
            + ("covers built" if state["hand"] else f"no covers ({state['error']})"))
        planes.append({**entry, **state})
    return planes


def phys_jobs(planes: Sequence[dict], objects: Sequence[str], starts: int, mass: float) -> list[BatchJob]:
    """One precise table job of ``starts`` starts per (plane with covers, object), plane by plane."""
    return [
        BatchJob("precise", p["hand"], o, 0, starts=starts, table=True, validate=True, mass=mass)
        for p in planes
        if p.get("hand")
        for o in objects
    ]


def describe_phys(hand: str, planes: Sequence[dict], objects: Sequence[str], settings: dict) -> dict:
    """The ``phys.json`` content: hand, planes (with their cover status), objects, settings, versions."""
    import mujoco

    import p2popt
    from p2popt.sim.params import SceneParams

    return {
        "format": FORMAT,
        "hand": hand,
        "objects": list(objects),
        "settings": dict(settings),
        "planes": [dict(p) for p in planes],
        "validator": {"protocol": "table", "mass": settings.get("mass"), "params": SceneParams().to_dict(),
                      "mujoco": mujoco.__version__},
        "p2popt": getattr(p2popt, "__version__", "unknown"),
    }


def write_phys_description(folder: str | os.PathLike, desc: dict) -> None:
    """Write ``phys.json``; an existing one must have the same hand, objects and settings.

    Raises:
        BadInputError: the folder holds another design dataset.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / DESCRIPTION
    if path.is_file():
        old = json.loads(path.read_text())
        for key in ("hand", "objects", "settings"):
            if old.get(key) != json.loads(json.dumps(desc[key])):
                raise BadInputError(f"'{folder}' already holds a design dataset with another {key}; use another --out")
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(desc, indent=1) + "\n")
    tmp.replace(path)


def read_description(folder: str | os.PathLike) -> dict:
    """``phys.json`` of a design dataset (BadInputError when the folder is not one)."""
    path = Path(folder) / DESCRIPTION
    if not path.is_file():
        raise BadInputError(f"'{folder}' is not a design dataset (no {DESCRIPTION}); make one with "
                            "'p2popt design dataset'")
    desc = json.loads(path.read_text())
    if desc.get("format") != FORMAT:
        raise BadInputError(f"'{path}' is not a p2popt design dataset (format {desc.get('format')!r})")
    return desc


def read_records(folder: str | os.PathLike, write: bool = False) -> list[dict]:
    """The records of every finished job, ordered by (plane, object, start) (module docstring).

    Args:
        folder: the dataset folder.
        write: also (re)write ``records.jsonl`` atomically.
    """
    from p2popt.hands import load_hand
    from p2popt.results import SolveResult

    folder = Path(folder)
    desc = read_description(folder)
    s = desc["settings"]
    planes = desc["planes"]
    jobs = phys_jobs(planes, desc["objects"], int(s["starts"]), float(s["mass"]))
    by_hand = {p["hand"]: p for p in planes if p.get("hand")}
    bare = load_hand(desc["hand"])
    ti = np.concatenate([bare.thumb.q_indices, bare.index.q_indices]).astype(int)
    out = []
    for job in jobs:
        path = job.path(folder)
        if not path.is_file():
            continue
        res = SolveResult.load(path)
        p = by_hand[job.hand]
        for g in sorted(res.grasps, key=lambda g: g.start):
            q = np.asarray(g.q, dtype=float)
            out.append({
                "plane": int(p["index"]),
                "normal": p["normal"],
                "offset": p["offset"],
                "point": p["point"],
                "object": job.object,
                "start": int(g.start),
                "q": q.tolist(),
                "q_ti": q[ti].tolist(),
                "valid_pre_sim": bool(g.valid or g.validation is not None),
                "held": bool(g.valid),
                "reason": g.reason,
            })
    if write:
        tmp = folder / (RECORDS + ".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in out))
        tmp.replace(folder / RECORDS)
    return out
