"""CasADi forward kinematics and frame Jacobians built from a :class:`pinocchio.Model`.

The PyPI wheels of Pinocchio ship no ``pinocchio.casadi`` binding, so this module walks the kinematic
tree of a ``pinocchio.Model`` itself (``model.joints``, ``model.jointPlacements``, ``model.parents``,
``model.frames``) and builds CasADi expressions of the same quantities Pinocchio computes numerically:

* ``world_T_joint`` for every joint, ``world_T_frame`` for every frame (world = the model root, i.e. the
  ``universe`` joint), matching ``pin.forwardKinematics`` / ``pin.framesForwardKinematics``;
* frame Jacobians in ``pin.LOCAL_WORLD_ALIGNED`` convention, matching ``pin.computeFrameJacobian``.

Conventions (the same as Pinocchio's):

* ``q`` is Pinocchio's configuration vector, shape ``(nq, 1)``, ordered by Pinocchio's depth-first joint
  order (``model.idx_qs``); nothing is mapped by name here. Mimic joints (``buildModelFromUrdf(...,
  mimic=True)``) have no entry: their value is ``multiplier * q_mimicked + offset``.
* Revolute angles in radians, prismatic displacements in metres, positions in metres.
* A free-flyer joint takes ``q = [x, y, z, qx, qy, qz, qw]`` (translation in the parent frame, unit
  quaternion in **xyzw** order, as Pinocchio) and velocity ``v = [v_lin, omega]`` (6,), both expressed
  in the joint's own (body) frame.
* A continuous (unbounded revolute) joint takes ``q = [cos(theta), sin(theta)]`` and one velocity.
* A transform is returned as ``(R, p)`` with ``R`` (3, 3) and ``p`` (3, 1) such that
  ``x_world = R @ x_frame + p``.

Fixed URDF joints are not Pinocchio joints: they become frames, which are supported.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from p2popt.errors import BadInputError, FrameNotFoundError, HandError

__all__ = ["SUPPORTED_JOINT_TYPES", "CasadiKinematics"]

Sym = ca.SX | ca.MX | ca.DM

_REVOLUTE_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
_UNBOUNDED_AXES = {"JointModelRUBX": 0, "JointModelRUBY": 1, "JointModelRUBZ": 2}
_PRISMATIC_AXES = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2}
_UNALIGNED = {
    "JointModelRevoluteUnaligned": "revolute",
    "JointModelRevoluteUnboundedUnaligned": "unbounded",
    "JointModelPrismaticUnaligned": "prismatic",
}
_ONE_DOF = {
    **{k: "revolute" for k in _REVOLUTE_AXES},
    **{k: "unbounded" for k in _UNBOUNDED_AXES},
    **{k: "prismatic" for k in _PRISMATIC_AXES},
    **_UNALIGNED,
}

#: Pinocchio joint types :class:`CasadiKinematics` understands. ``JointModelMimic`` is supported when the
#: mimicking joint is one of the one-degree-of-freedom types in this list.
SUPPORTED_JOINT_TYPES: tuple[str, ...] = (*_ONE_DOF, "JointModelFreeFlyer", "JointModelMimic")

_MIMIC_TYPE_RE = re.compile(r"Mimicking joint type:\s*(\w+)")


@dataclass(frozen=True)
class _Joint:
    """How one Pinocchio joint maps ``q`` to its motion (internal).

    ``kind`` is ``"revolute"``, ``"unbounded"``, ``"prismatic"``, ``"free_flyer"`` or ``"constant"``
    (a mimic joint with zero multiplier). ``idx_q``/``idx_v`` address the configuration / velocity
    entries the joint reads (the mimicked joint's, for a mimic). The joint value is
    ``scaling * q + offset`` (identity map for non-mimic joints).
    """

    index: int
    name: str
    kind: str
    axis: np.ndarray  # (3,) unit axis in the joint frame
    idx_q: int
    idx_v: int
    scaling: float
    offset: float
    R_parent_joint: np.ndarray  # (3, 3) jointPlacement rotation
    p_parent_joint: np.ndarray  # (3,) jointPlacement translation [m]
    R_const: np.ndarray | None = None  # (3, 3) for kind "constant"
    p_const: np.ndarray | None = None  # (3,) for kind "constant"

    def value(self, x):
        """Joint value ``scaling * x + offset`` (``x`` itself for a non-mimic joint)."""
        return x if (self.scaling, self.offset) == (1.0, 0.0) else self.scaling * x + self.offset


def _unsupported(model: pin.Model, i: int, detail: str) -> HandError:
    return HandError(
        f"joint '{model.names[i]}' (index {i}) {detail}, which CasadiKinematics does not support; "
        f"supported joint types are: {', '.join(SUPPORTED_JOINT_TYPES)} (mimic only of the one-degree-of-"
        "freedom types). Fixed URDF joints are always fine; replace 'planar'/'floating' joints inside the "
        "tree by chains of revolute/prismatic joints, or use a free-flyer root joint."
    )


def _basis(k: int) -> np.ndarray:
    e = np.zeros(3)
    e[k] = 1.0
    return e


def _log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix with angle in (0, pi) (numeric, for axis probing)."""
    return np.asarray(pin.log3(np.asarray(R, dtype=float))).reshape(3)


def _probe_axis(model: pin.Model, jmodel, kind: str, idx_q: int, scaling: float) -> np.ndarray:
    """Recover the unit axis of a joint whose axis Python cannot read, from its numeric ``calc``.

    Evaluates the joint placement at two values of the variable it reads, 0 and ``delta``, so that the
    joint value changes by ``dtheta = scaling * delta`` (with ``|delta| <= 3 < pi``: no wrap of unbounded
    joints). Revolute: ``axis = log3(R0^T R1) / dtheta``; prismatic: ``axis = (p1 - p0) / dtheta``.
    """
    delta = float(np.clip(1.0 / scaling, -3.0, 3.0))
    dtheta = scaling * delta
    placements = []
    for x in (0.0, delta):
        qfull = pin.neutral(model)
        if kind == "unbounded":
            qfull[idx_q : idx_q + 2] = (np.cos(x), np.sin(x))
        else:
            qfull[idx_q] = x
        jdata = jmodel.createData()
        jmodel.calc(jdata, qfull)
        placements.append(pin.SE3(jdata.M))
    M0, M1 = placements
    if kind == "prismatic":
        axis = (M1.translation - M0.translation) / dtheta
    else:
        axis = _log3(M0.rotation.T @ M1.rotation) / dtheta
    return axis / np.linalg.norm(axis)


def _parse_joint(model: pin.Model, i: int) -> _Joint:
    jvar = model.joints[i]
    jmodel = jvar.extract()
    shortname = jvar.shortname()
    placement = model.jointPlacements[i]
    common = {
        "index": i,
        "name": model.names[i],
        "R_parent_joint": np.array(placement.rotation, dtype=float),
        "p_parent_joint": np.array(placement.translation, dtype=float).reshape(3),
    }
    if shortname == "JointModelFreeFlyer":
        return _Joint(
            kind="free_flyer",
            axis=np.zeros(3),
            idx_q=jvar.idx_q,
            idx_v=jvar.idx_v,
            scaling=1.0,
            offset=0.0,
            **common,
        )
    if shortname in _ONE_DOF:
        kind = _ONE_DOF[shortname]
        if shortname in _REVOLUTE_AXES:
            axis = _basis(_REVOLUTE_AXES[shortname])
        elif shortname in _UNBOUNDED_AXES:
            axis = _basis(_UNBOUNDED_AXES[shortname])
        elif shortname in _PRISMATIC_AXES:
            axis = _basis(_PRISMATIC_AXES[shortname])
        elif hasattr(jmodel, "axis"):
            axis = np.array(jmodel.axis, dtype=float).reshape(3)
        else:  # RevoluteUnboundedUnaligned exposes no axis in Python
            axis = _probe_axis(model, jmodel, kind, jvar.idx_q, 1.0)
        return _Joint(
            kind=kind, axis=axis, idx_q=jvar.idx_q, idx_v=jvar.idx_v, scaling=1.0, offset=0.0, **common
        )
    if shortname == "JointModelMimic":
        # pin >= 3.4 Python exposes scaling/offset and (in str()) the mimicking type, not the inner joint.
        match = _MIMIC_TYPE_RE.search(str(jmodel))
        inner = match.group(1) if match else "an unknown joint type"
        if inner not in _ONE_DOF:
            raise _unsupported(model, i, f"is a JointModelMimic of type {inner}")
        kind = _ONE_DOF[inner]
        scaling, offset = float(jmodel.scaling), float(jmodel.offset)
        idx_q, idx_v = jmodel.idx_q, jmodel.idx_v  # the mimicked joint's entries
        if scaling == 0.0:  # constant joint: value is `offset` whatever q
            jdata = jmodel.createData()
            jmodel.calc(jdata, pin.neutral(model))
            M = pin.SE3(jdata.M)
            return _Joint(
                kind="constant",
                axis=np.zeros(3),
                idx_q=idx_q,
                idx_v=idx_v,
                scaling=0.0,
                offset=offset,
                R_const=np.array(M.rotation),
                p_const=np.array(M.translation),
                **common,
            )
        if inner in _REVOLUTE_AXES:
            axis = _basis(_REVOLUTE_AXES[inner])
        elif inner in _UNBOUNDED_AXES:
            axis = _basis(_UNBOUNDED_AXES[inner])
        elif inner in _PRISMATIC_AXES:
            axis = _basis(_PRISMATIC_AXES[inner])
        else:
            axis = _probe_axis(model, jmodel, kind, idx_q, scaling)
        return _Joint(
            kind=kind, axis=axis, idx_q=idx_q, idx_v=idx_v, scaling=scaling, offset=offset, **common
        )
    raise _unsupported(model, i, f"has type {shortname}")


def _axis_rotation(axis: np.ndarray, c, s):
    """``R = c I + s [a]x + (1 - c) a a^T`` (Rodrigues), exact for basis axes; entries skip zero terms."""
    nz = np.flatnonzero(axis)
    if len(nz) == 1 and abs(axis[nz[0]]) == 1.0:
        k = int(nz[0])
        s = s * float(axis[k])
        i, j = (k + 1) % 3, (k + 2) % 3
        rows = [[0, 0, 0] for _ in range(3)]
        rows[k][k] = 1
        rows[i][i], rows[j][j] = c, c
        rows[i][j], rows[j][i] = -s, s
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    A = np.outer(axis, axis)
    omc = 1 - c
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            e = c if i == j else 0
            if K[i, j] != 0:
                e = e + K[i, j] * s
            if A[i, j] != 0:
                e = e + A[i, j] * omc
            row.append(e)
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows)


def _quat_xyzw_to_R(x, y, z, w):
    """Rotation matrix of quaternion (x, y, z, w), the same formula as Eigen (assumes unit norm)."""
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return ca.vertcat(
        ca.horzcat(1 - (tyy + tzz), txy - twz, txz + twy),
        ca.horzcat(txy + twz, 1 - (txx + tzz), tyz - twx),
        ca.horzcat(txz - twy, tyz + twx, 1 - (txx + tyy)),
    )


def _compose(Ra, pa, Rb, pb):
    """``(Ra, pa) * (Rb, pb) = (Ra Rb, Ra pb + pa)``; stays NumPy while both sides are numeric."""
    if isinstance(Ra, np.ndarray) and isinstance(Rb, np.ndarray):
        return Ra @ Rb, Ra @ pb + pa
    Ra, pa, Rb, pb = (ca.DM(x) if isinstance(x, np.ndarray) else x for x in (Ra, pa, Rb, pb))
    return ca.mtimes(Ra, Rb), ca.mtimes(Ra, pb) + pa


class CasadiKinematics:
    """Symbolic forward kinematics and frame Jacobians of a Pinocchio model.

    Every method taking ``q`` accepts a CasADi ``SX`` or ``MX`` column (or a numeric ``DM`` / NumPy
    array, evaluated right away) of ``nq`` entries and returns expressions of the same CasADi type.
    One tree walk gives all joint placements; it is reused while the same (unmodified) ``q`` object is
    passed again, so calling :meth:`frame_placement` and :meth:`frame_jacobian` for many frames with one
    ``q`` builds a single shared expression graph.

    Attributes:
        model: The Pinocchio model (not copied; do not modify it afterwards).
        nq: Size of the configuration vector (mimic joints excluded).
        nv: Size of the velocity vector (mimic joints excluded).

    Raises:
        HandError: At construction, if the model has a joint of an unsupported type (the message names the
            joint, its type and the supported types).
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        self.nq: int = int(model.nq)
        self.nv: int = int(model.nv)
        self._joints: list[_Joint | None] = [None] + [_parse_joint(model, i) for i in range(1, model.njoints)]
        self._parents: list[int] = [int(p) for p in model.parents]
        self._supports: list[list[int]] = [[int(j) for j in s if j > 0] for s in model.supports]
        self._frame_ids = {}
        for fid, frame in enumerate(model.frames):
            self._frame_ids.setdefault(frame.name, fid)  # first match, like model.getFrameId(name)
        self._cache: tuple | None = None  # (q, snapshot of q, joint placements)
        self._motion: tuple = (None, {})  # (joint placements, {joint: point_motion's column})

    # ------------------------------------------------------------------ frames
    def frame_id(self, name: str) -> int:
        """Index of the frame called ``name`` in ``model.frames`` (the first one if several share it).

        Raises:
            FrameNotFoundError: No frame has that name; the message lists every frame name.
        """
        try:
            return self._frame_ids[name]
        except KeyError:
            raise FrameNotFoundError(name, self._frame_ids, what="frame") from None

    def _fid(self, frame: str | int) -> int:
        if isinstance(frame, str):
            return self.frame_id(frame)
        fid = int(frame)
        if not 0 <= fid < len(self.model.frames):
            raise FrameNotFoundError(
                f"#{frame}", [f"#{k} {f.name}" for k, f in enumerate(self.model.frames)], what="frame index"
            )
        return fid

    # ------------------------------------------------------------------ walk
    def _as_q(self, q) -> Sym:
        if not isinstance(q, (ca.SX, ca.MX, ca.DM)):
            q = ca.DM(np.asarray(q, dtype=float).reshape(-1, 1))
        if q.shape == (1, self.nq) and self.nq != 1:
            q = q.T
        if q.shape != (self.nq, 1):
            raise BadInputError(
                f"q has shape {q.shape}, but model '{self.model.name}' needs a column of nq = {self.nq} "
                "entries (Pinocchio's configuration order; mimic joints have no entry)"
            )
        return q

    def _joint_motion(self, jt: _Joint, q: Sym):
        """``joint_T_child``: the joint's own transform as ``(R, p)``."""
        if jt.kind == "constant":
            return jt.R_const, jt.p_const.reshape(3, 1)
        if jt.kind == "free_flyer":
            k = jt.idx_q
            return _quat_xyzw_to_R(q[k + 3], q[k + 4], q[k + 5], q[k + 6]), q[k : k + 3]
        if jt.kind == "prismatic":
            d = jt.value(q[jt.idx_q])
            nz = np.flatnonzero(jt.axis)
            p = ca.vertcat(*[d * float(a) if k in nz else 0 for k, a in enumerate(jt.axis)])
            return np.eye(3), p
        if jt.kind == "unbounded":
            c, s = q[jt.idx_q], q[jt.idx_q + 1]
            if (jt.scaling, jt.offset) != (1.0, 0.0):
                theta = jt.value(ca.atan2(s, c))  # mimicked angle taken in (-pi, pi]
                c, s = ca.cos(theta), ca.sin(theta)
        else:  # revolute
            theta = jt.value(q[jt.idx_q])
            c, s = ca.cos(theta), ca.sin(theta)
        return _axis_rotation(jt.axis, c, s), np.zeros((3, 1))

    def _walk(self, q) -> list:
        """World placements of all joints, ``[(R, p)] * njoints``; entry 0 is the universe (identity)."""
        q = self._as_q(q)
        symbolic = isinstance(q, (ca.SX, ca.MX))
        if symbolic and self._cache is not None:
            q_cached, snapshot, placements = self._cache
            if q is q_cached and ca.is_equal(q, snapshot, 1):
                return placements
        oMi: list = [(np.eye(3), np.zeros((3, 1)))]
        for i in range(1, self.model.njoints):
            jt = self._joints[i]
            R_par, p_par = oMi[self._parents[i]]
            R_a, p_a = _compose(R_par, p_par, jt.R_parent_joint, jt.p_parent_joint.reshape(3, 1))
            oMi.append(_compose(R_a, p_a, *self._joint_motion(jt, q)))
        kind = type(q)
        placements = [
            (
                kind(ca.DM(R)) if isinstance(R, np.ndarray) else R,
                kind(ca.DM(p)) if isinstance(p, np.ndarray) else p,
            )
            for R, p in oMi
        ]
        if symbolic:
            self._cache = (q, type(q)(q), placements)
        return placements

    def joint_placements(self, q: Sym) -> list[tuple[Sym, Sym]]:
        """World placement ``world_T_joint`` of every joint.

        Args:
            q: Configuration, ``(nq, 1)`` SX/MX (or numeric).

        Returns:
            ``njoints`` pairs ``(R (3, 3), p (3, 1) [m])`` indexed like ``model.joints``; entry 0 is the
            universe (identity). Matches ``pin.forwardKinematics(model, data, q); data.oMi``.
        """
        return list(self._walk(q))

    def frame_placements(self, frames: Sequence[str | int], q: Sym) -> list[tuple[Sym, Sym]]:
        """World placements ``world_T_frame = world_T_parentjoint * frame.placement`` of several frames.

        Args:
            frames: Frame names or indices into ``model.frames``.
            q: Configuration, ``(nq, 1)`` SX/MX (or numeric).

        Returns:
            One ``(R (3, 3), p (3, 1) [m])`` per frame, from one shared tree walk. Matches
            ``pin.framesForwardKinematics(model, data, q); data.oMf``.

        Raises:
            FrameNotFoundError: A frame name or index is not in the model.
        """
        fids = [self._fid(f) for f in frames]
        oMi = self._walk(q)
        return [self._frame_from_walk(oMi, fid) for fid in fids]

    def _frame_from_walk(self, oMi: list, fid: int) -> tuple[Sym, Sym]:
        frame = self.model.frames[fid]
        R_j, p_j = oMi[frame.parentJoint]
        M = frame.placement
        return _compose(R_j, p_j, np.array(M.rotation), np.array(M.translation).reshape(3, 1))

    def frame_placement(self, frame: str | int, q: Sym) -> tuple[Sym, Sym]:
        """World placement ``world_T_frame`` of one frame as ``(R (3, 3), p (3, 1) [m])``.

        See :meth:`frame_placements`.
        """
        return self.frame_placements([frame], q)[0]

    # ------------------------------------------------------------------ Jacobians
    def frame_jacobian(self, frame: str | int, q: Sym) -> Sym:
        """Frame Jacobian in ``LOCAL_WORLD_ALIGNED`` convention, shape ``(6, nv)``.

        ``J @ v = [v_f; omega]``: the velocity [m/s] of the frame origin and the angular velocity [rad/s],
        both in world axes, for the generalised velocity ``v`` (Pinocchio's, of size ``nv``). For a joint
        ``j`` supporting the frame, with world rotation ``R_j``, origin ``p_j`` and joint-frame axis ``a``:
        revolute column ``[(R_j a) x (p_f - p_j); R_j a]``, prismatic column ``[R_j a; 0]``; a free flyer
        gives ``[R_j, -[p_f - p_j]x R_j; 0, R_j]`` (body-frame velocity). A mimic joint adds
        ``multiplier`` times its column to the mimicked joint's column. Matches
        ``pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)``.

        Args:
            frame: Frame name or index.
            q: Configuration, ``(nq, 1)`` SX/MX (or numeric).

        Returns:
            ``(6, nv)`` expression, rows ``[linear (3); angular (3)]``, of the same CasADi type as ``q``.

        Raises:
            FrameNotFoundError: The frame is not in the model.
        """
        fid = self._fid(frame)
        oMi = self._walk(q)
        _, p_f = self._frame_from_walk(oMi, fid)
        cols: list = [None] * self.nv

        def add(k: int, col) -> None:
            cols[k] = col if cols[k] is None else cols[k] + col

        for j in self._supports[self.model.frames[fid].parentJoint]:
            jt = self._joints[j]
            if jt.kind == "constant":
                continue
            R_j, p_j = oMi[j]
            r = p_f - p_j
            if jt.kind == "free_flyer":
                for k in range(3):
                    e = R_j[:, k]
                    add(jt.idx_v + k, ca.vertcat(e, ca.DM.zeros(3, 1)))
                    add(jt.idx_v + 3 + k, ca.vertcat(ca.cross(e, r), e))
                continue
            a = ca.mtimes(R_j, ca.DM(jt.axis))  # joint axis in world axes
            if jt.scaling != 1.0:  # mimic: d(value)/d(v_mimicked) = scaling
                a = jt.scaling * a
            if jt.kind == "prismatic":
                add(jt.idx_v, ca.vertcat(a, ca.DM.zeros(3, 1)))
            else:
                add(jt.idx_v, ca.vertcat(ca.cross(a, r), a))
        kind = type(p_f)
        zero = kind.zeros(6, 1)
        if not cols:
            return kind.zeros(6, 0)
        return ca.horzcat(*[zero if c is None else c for c in cols])

    def point_motion(self, frame: str | int, q: Sym, q_indices: Sequence[int]) -> list[tuple[int, Sym, Sym]]:
        """How every point fixed on a frame moves with the configuration entries ``q_indices``.

        For a point ``x`` (root coordinates [m]) rigidly attached to ``frame``,
        ``dx / dq[i] = lin_i + ang_i x`` (cross product), summed over the entries returned for ``i``
        (a mimic joint adds its own entry for the mimicked one): revolute ``ang = s a``,
        ``lin = s p_j x a`` (world axis ``a`` and origin ``p_j`` of the joint, ``s`` the mimic
        multiplier, 1 otherwise), prismatic ``ang = 0``, ``lin = s a``. Entries of ``q`` outside
        ``q_indices`` (held fixed) and joints not supporting the frame give nothing. The same columns as
        :meth:`frame_jacobian`, in a form shared by all points of the frame, so that the Jacobian of
        ``n^T x`` costs one cross product ``x n`` and a dot product per column.

        Returns:
            ``[(i, lin (3, 1), ang (3, 1) or None)]``: ``ang`` is ``None`` for a prismatic joint.

        Raises:
            HandError: A joint moving one of ``q_indices`` and supporting the frame is not revolute or
                prismatic (or a mimic of one): a free flyer's or an unbounded joint's ``q`` entries are not
                velocities.
        """
        fid = self._fid(frame)
        oMi = self._walk(q)
        wanted = set(int(i) for i in q_indices)
        out: list[tuple[int, Sym, Sym]] = []
        for j in self._supports[self.model.frames[fid].parentJoint]:
            jt = self._joints[j]
            if jt.kind == "constant":
                continue
            width = 7 if jt.kind == "free_flyer" else 2 if jt.kind == "unbounded" else 1
            if not wanted.intersection(range(jt.idx_q, jt.idx_q + width)):
                continue
            if jt.kind not in ("revolute", "prismatic"):
                raise HandError(
                    f"joint '{jt.name}' ({jt.kind}) moves q[{jt.idx_q}]: point_motion needs revolute or "
                    "prismatic joints"
                )
            if self._motion[0] is not oMi:  # the columns of one walk are shared by all its frames
                self._motion = (oMi, {})
            columns = self._motion[1]
            if j not in columns:
                R_j, p_j = oMi[j]
                a = ca.mtimes(R_j, ca.DM(jt.axis))
                if jt.scaling != 1.0:
                    a = jt.scaling * a
                columns[j] = (jt.idx_q, a, None) if jt.kind == "prismatic" else (jt.idx_q, ca.cross(p_j, a), a)
            out.append(columns[j])
        return out

    # ------------------------------------------------------------------ compiled functions
    def _output_names(self, prefixes: Sequence[str], fids: Sequence[int]) -> list[str]:
        names, seen = [], set()
        for fid in fids:
            base = self.model.frames[fid].name
            tag = base if base not in seen else f"{base}#{fid}"
            seen.add(base)
            names += [f"{pre}_{tag}" for pre in prefixes]
        return names

    def functions(self, frames: Sequence[str | int]) -> ca.Function:
        """A CasADi function ``q (nq, 1) -> [R_f1 (3, 3), p_f1 (3, 1), R_f2, p_f2, ...]``.

        Outputs are named ``R_<frame>`` and ``p_<frame>`` (world_T_frame, metres). Built on ``SX`` from a
        single walk; evaluate numerically (``f(q)``, ``f.map(n)``) or call it on ``MX`` inside an NLP.

        Raises:
            FrameNotFoundError: A frame is not in the model.
        """
        fids = [self._fid(f) for f in frames]
        q = ca.SX.sym("q", self.nq)
        outs = [x for Rp in self.frame_placements(fids, q) for x in Rp]
        return ca.Function("frame_placements", [q], outs, ["q"], self._output_names(["R", "p"], fids))

    def jacobian_function(self, frames: Sequence[str | int]) -> ca.Function:
        """A CasADi function ``q (nq, 1) -> [J_f1 (6, nv), J_f2, ...]`` (``LOCAL_WORLD_ALIGNED``).

        Outputs are named ``J_<frame>``; see :meth:`frame_jacobian` for the convention.

        Raises:
            FrameNotFoundError: A frame is not in the model.
        """
        fids = [self._fid(f) for f in frames]
        q = ca.SX.sym("q", self.nq)
        outs = [self.frame_jacobian(fid, q) for fid in fids]
        return ca.Function("frame_jacobians", [q], outs, ["q"], self._output_names(["J"], fids))
