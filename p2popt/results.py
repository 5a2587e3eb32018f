"""Result records of p2popt solves, and their JSON form.

Records are small frozen dataclasses. A failed start is still a record (``valid=False`` with the
solver status and the reason), never ``None``. Quaternions in records and JSON are **wxyz**.
"""

from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from p2popt.errors import BadInputError

FORMAT = "p2popt.result/1"


@dataclass(frozen=True)
class Contact:
    """A contact between a finger pad and the object.

    Attributes:
        finger: ``thumb``, ``index``, ...
        pad: index of the pad candidate in ``hand.fingers[finger].pads``.
        point: ``(3,)`` pad point in the world [m].
        normal: ``(3,)`` inward unit object normal at the closest surface point (real mesh).
        distance: signed distance of ``point`` to the object surface [m] (positive outside).
    """

    finger: str
    pad: int
    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    distance: float


@dataclass(frozen=True)
class GraspMetrics:
    """Quality and feasibility figures of a grasp, all measured on the real object mesh with FCL.

    Attributes:
        e_precise: ``||G c||_2`` with inward mesh normals (torques about the object centroid).
        wrench_residual: smallest net wrench of non-negative normal forces (see ``grasp.wrench_residual``).
        max_contact_distance: largest ``|signed distance|`` of a used contact to the surface [m].
        penetration_object: deepest hand-object penetration [m], FCL, >= 0.
        penetration_table: deepest hand-table penetration [m], >= 0 (0 without a table).
        penetration_self: deepest penetration between checked hand link pairs [m].
        antipodal_angle_thumb: angle between thumb->index line and the thumb-side inward normal [rad].
        antipodal_angle_index: angle between index->thumb line and the index-side inward normal [rad].
        normals_angle: angle between the thumb-side and index-side mean inward normals [rad].
        q1: Ferrari-Canny epsilon of the friction-cone edge wrenches (power grasps; ``None`` else).
        sigma_min: smallest singular value of the edge wrench matrix (power grasps; ``None`` else).
    """

    e_precise: float
    wrench_residual: float
    max_contact_distance: float
    penetration_object: float
    penetration_table: float
    penetration_self: float
    antipodal_angle_thumb: float
    antipodal_angle_index: float
    normals_angle: float
    q1: float | None = None
    sigma_min: float | None = None


@dataclass(frozen=True)
class Trajectory:
    """An executable joint trajectory.

    Attributes:
        t: ``(T,)`` time stamps [s].
        q: ``(T, nq_fingers)`` finger joints [rad].
        wrist_position: ``(T, 3)`` [m].
        wrist_quaternion_wxyz: ``(T, 4)``.
        phase: ``(T,)`` phase of each knot: ``open``, ``pregrasp``, ``grasp``, ``squeeze``, ``lift``.
    """

    t: tuple[float, ...]
    q: tuple[tuple[float, ...], ...]
    wrist_position: tuple[tuple[float, ...], ...]
    wrist_quaternion_wxyz: tuple[tuple[float, ...], ...]
    phase: tuple[str, ...]


@dataclass(frozen=True)
class Grasp:
    """One optimisation start and the grasp it produced.

    Attributes:
        start: start index (with the seed, it reproduces the initial guess).
        valid: all validity checks passed (see ``reason`` otherwise).
        reason: empty when valid, else the failed checks.
        solver_success: IPOPT reported success in the last round.
        status: IPOPT's return status of the last round.
        wrist_position: ``(3,)`` [m].
        wrist_quaternion_wxyz: ``(4,)`` unit quaternion, **wxyz**.
        q: ``(nq_fingers,)`` finger joints [rad], order ``SolveResult.joint_names``.
        contacts: used contacts.
        metrics: measured figures.
        solve_time: wall time of this start [s], all rounds and checks included.
        iterations: IPOPT iterations summed over rounds.
        rounds: collision-refresh rounds used.
        trajectory: executable approach (open -> pre-grasp -> grasp -> squeeze) when computed.
        validation: physics-validation outcome when run.
        squeeze: force-aware squeeze when computed (:meth:`p2popt.forces.SqueezeForces.to_dict`: grip
            forces, joint torques, the squeeze command and the margin against the test wrenches).
        arm: for a hand on an arm (``solve --arm``): ``q`` the arm joints [rad] (``SolveResult.extra["arm"]
            ["joint_names"]`` order; the wrist pose above is their forward kinematics), the arm's own FCL
            penetrations [m] (``penetration_table``, ``penetration_object``, ``penetration_hand``), and,
            when computed, ``trajectory`` (the 19-joint motion, :mod:`p2popt.problems.arm_motion`).
    """

    start: int
    valid: bool
    reason: str
    solver_success: bool
    status: str
    wrist_position: tuple[float, ...]
    wrist_quaternion_wxyz: tuple[float, ...]
    q: tuple[float, ...]
    contacts: tuple[Contact, ...]
    metrics: GraspMetrics
    solve_time: float
    iterations: int
    rounds: int
    trajectory: Trajectory | None = None
    validation: dict | None = None
    squeeze: dict | None = None
    arm: dict | None = None

    @property
    def world_T_wrist(self) -> np.ndarray:
        """Wrist pose ``(4, 4)``."""
        return pose_matrix(self.wrist_position, self.wrist_quaternion_wxyz)


@dataclass(frozen=True)
class SolveResult:
    """All starts of a solve, sorted: valid grasps first, by increasing ``e_precise``.

    Attributes:
        problem: ``precise`` or ``power``.
        hand: hand name; ``hand_source``: built-in name or URDF path; ``joint_names``: q order.
        object: object description (name, source, scale, on_table, world_T_source).
        seed: RNG seed of the starts.
        settings: solver settings used.
        grasps: every start.
        version: p2popt version.
    """

    problem: str
    hand: str
    hand_source: str
    joint_names: tuple[str, ...]
    object: dict
    seed: int
    settings: dict
    grasps: tuple[Grasp, ...]
    version: str
    reason: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def valid(self) -> tuple[Grasp, ...]:
        """The valid grasps, best first."""
        return tuple(g for g in self.grasps if g.valid)

    @property
    def success(self) -> bool:
        """At least one valid grasp."""
        return any(g.valid for g in self.grasps)

    @property
    def best(self) -> Grasp | None:
        """The best valid grasp, or ``None`` when there is none."""
        v = self.valid
        return v[0] if v else None

    def to_dict(self) -> dict:
        """JSON-ready dictionary (floats, lists, strings): ``dataclasses.asdict`` then :func:`_jsonable`, in
        one pass (:func:`_jsonable` takes the dataclasses itself, without ``asdict``'s deep copies).
        """
        return {"format": FORMAT, **_jsonable(self)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the result as JSON; returns the path. The file is written next to ``path`` and renamed
        into place, so an interrupted save never leaves a truncated result behind.
        """
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    @staticmethod
    def load(path: str | os.PathLike) -> SolveResult:
        """Read a result written by :meth:`save` (raises :class:`BadInputError` with the reason)."""
        path = Path(path)
        if not path.is_file():
            raise BadInputError(f"result file '{path}' does not exist")
        try:
            d = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BadInputError(f"result file '{path}' is not valid JSON: {exc}") from exc
        return SolveResult.from_dict(d, source=str(path))

    @staticmethod
    def from_dict(d: Any, source: str = "result") -> SolveResult:
        """Build from :meth:`to_dict` output, checking the structure."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise BadInputError(f'{source} is not a p2popt result (expected "format": "{FORMAT}")')
        try:
            grasps = tuple(_grasp_from(g) for g in d["grasps"])
            return SolveResult(
                problem=d["problem"],
                hand=d["hand"],
                hand_source=d["hand_source"],
                joint_names=tuple(d["joint_names"]),
                object=d["object"],
                seed=int(d["seed"]),
                settings=d["settings"],
                grasps=grasps,
                version=d["version"],
                reason=d.get("reason", ""),
                extra=d.get("extra", {}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise BadInputError(f"{source} is malformed: missing or invalid field {exc}") from exc


def _num(v: Any) -> float:
    """A float field read back from JSON: non-finite values are written as ``null``, read as NaN."""
    return math.nan if v is None else float(v)


#: GraspMetrics fields that may be absent (``None`` means "not computed", not NaN).
_OPTIONAL_METRICS = {f.name for f in fields(GraspMetrics) if f.default is None}


def _metrics_from(m: dict) -> GraspMetrics:
    return GraspMetrics(**{k: (v if k in _OPTIONAL_METRICS and v is None else _num(v)) for k, v in m.items()})


def _grasp_from(g: dict) -> Grasp:
    contacts = tuple(
        Contact(
            c["finger"], int(c["pad"]), tuple(map(_num, c["point"])), tuple(map(_num, c["normal"])), _num(c["distance"])
        )
        for c in g["contacts"]
    )
    traj = g.get("trajectory")
    if traj is not None:
        traj = Trajectory(
            t=tuple(traj["t"]),
            q=tuple(tuple(r) for r in traj["q"]),
            wrist_position=tuple(tuple(r) for r in traj["wrist_position"]),
            wrist_quaternion_wxyz=tuple(tuple(r) for r in traj["wrist_quaternion_wxyz"]),
            phase=tuple(traj["phase"]),
        )
    q = tuple(float(v) for v in g["q"])
    pos = tuple(float(v) for v in g["wrist_position"])
    quat = tuple(float(v) for v in g["wrist_quaternion_wxyz"])
    for name, arr in (("q", q), ("wrist_position", pos), ("wrist_quaternion_wxyz", quat)):
        if not all(math.isfinite(v) for v in arr):
            raise ValueError(f"'{name}' of start {g.get('start')} has non-finite values")
    if len(pos) != 3 or len(quat) != 4:
        raise ValueError("'wrist_position' needs 3 values and 'wrist_quaternion_wxyz' 4")
    return Grasp(
        start=int(g["start"]),
        valid=bool(g["valid"]),
        reason=str(g["reason"]),
        solver_success=bool(g["solver_success"]),
        status=str(g["status"]),
        wrist_position=pos,
        wrist_quaternion_wxyz=quat,
        q=q,
        contacts=contacts,
        metrics=_metrics_from(g["metrics"]),
        solve_time=_num(g["solve_time"]),
        iterations=int(g["iterations"]),
        rounds=int(g["rounds"]),
        trajectory=traj,
        validation=g.get("validation"),
        squeeze=g.get("squeeze"),
        arm=g.get("arm"),
    )


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """The fields of dataclass ``cls`` (what ``dataclasses.asdict`` walks), in order."""
    return tuple(f.name for f in fields(cls))


def _jsonable(x: Any) -> Any:
    """``x`` with dataclass instances as dictionaries of their fields (as ``dataclasses.asdict``), tuples
    and arrays as lists, NumPy scalars as Python ones, non-finite floats as ``None``, paths as strings and
    dictionary keys as strings: what ``json.dumps`` writes.
    """
    cls = type(x)
    if cls is str or cls is int or cls is bool or x is None:
        return x
    if cls is float:
        return x if math.isfinite(x) else None
    if hasattr(cls, "__dataclass_fields__"):  # a dataclass instance (dataclasses.asdict's test)
        return {name: _jsonable(getattr(x, name)) for name in _field_names(cls)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(4,)`` **wxyz** (w >= 0) of a rotation matrix ``(3, 3)``."""
    import pinocchio as pin

    q = pin.Quaternion(np.asarray(R, dtype=float).copy())
    q.normalize()
    x, y, z, w = q.coeffs()
    out = np.array([w, x, y, z])
    return out if w >= 0 else -out


def pose_matrix(position: Any, quat_wxyz: Any) -> np.ndarray:
    """Homogeneous ``(4, 4)`` pose from a position ``(3,)`` and a **wxyz** quaternion ``(4,)``."""
    import pinocchio as pin

    w, x, y, z = (float(v) for v in quat_wxyz)
    q = pin.Quaternion(w, x, y, z)
    if q.norm() < 1e-9:
        raise BadInputError("wrist quaternion has zero norm")
    q.normalize()
    T = np.eye(4)
    T[:3, :3] = q.toRotationMatrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T
