r"""Fit a power grasp's motion to the simulated hand's geometry: touch at the grasp, close along the normals.

A grasp is optimised on the hand's collision shapes (for Allegro, the URDF's 12 mm tip spheres); the
simulated hand may differ (DexGraspBench's Allegro has box + capsule tips reaching 2.3 mm further). Measured
on the public evaluator, three things made Allegro power grasps lose their object *before* any test force:
contacts pressing up to 2.6 mm into the object at the grasp pose (the position loops push it away), the palm
touching it already at the pre-grasp (the hand's reaction to the closing fingers shoves it), and fingers
sweeping sideways into it while closing. :func:`fit_motion` removes all three, in the simulated scene's own
geometry (MuJoCo signed distances ``d`` between hand and object geoms, ``mj_geomDistance``, negative when
penetrating, with witness points):

* **grasp**: each hand *part* -- the palm (every link no finger joint moves) and each finger -- that touches
  at the grasp (``d < band``, or a contact of the grasp) is brought to ``d = 0``: the palm by translating the
  wrist along its contact normal ``n`` by ``-n d``; a finger by Gauss-Newton steps on its own joints along
  the normal, ``dq = -J^T n (0 - d) / |J^T n|^2`` (``J`` the ``(3, n_joints)`` point Jacobian of the
  witness on the finger's link, ``n`` from hand to object), clipped to the joint limits. A finger that is
  not a contact but penetrates is lifted to ``d = 0`` the same way.
* **pre-grasp**: the fitted grasp with the wrist retracted ``palm_gap`` along the palm's normal (when the
  palm is a contact) and every contact finger opened along its contact normal to ``finger_gap``
  (steps of at most ``step_max``), so that the linear joint interpolation of the protocol closes each pad
  onto the object along the normal and all contacts arrive together; the other fingers keep their grasp
  joints (measured: an idle index sweeping 1.5 rad while the others close swings the light, softly welded
  hand and knocks the object); one that would then touch (a wrapping finger that the palm's retraction pulls
  into the object's far side) is opened along its normal like the contact fingers, or takes the motion's
  pre-grasp if it still penetrates.
* **squeeze**: the fitted grasp plus the motion's squeeze command relative to the grasp (the force-aware
  ``K_p^-1 J^T f``), within the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from p2popt.results import Grasp
from p2popt.sim.motion import GraspMotion, Waypoint

__all__ = ["FIT_SUFFIX", "PALM", "ContactFitter", "FitReport"]

#: Name of the hand part made of the links no finger joint moves.
PALM = "palm"
#: Suffix of a motion's source once fitted.
FIT_SUFFIX = ", fitted to the simulated hand"
#: Search radius of the distance queries [m].
_DIST_MAX = 0.05


@dataclass(frozen=True)
class FitReport:
    """What :meth:`ContactFitter.fit` did.

    Attributes:
        parts: the hand parts fitted at the grasp (``palm`` and finger names).
        before: ``{part: d}`` signed distances at the grasp before the fit [m].
        after: ``{part: d}`` after the fit [m].
        wrist_shift: ``(3,)`` wrist translation of the grasp [m].
        dq: ``(nq_fingers,)`` joint change of the grasp [rad or m].
    """

    parts: tuple[str, ...]
    before: dict
    after: dict
    wrist_shift: np.ndarray
    dq: np.ndarray


class ContactFitter:
    """Fits motions to one compiled scene (:class:`p2popt.sim.scene.Scene`); built once per scene.

    Args:
        scene: the scene (its model and data are used for the queries; its state is overwritten).
        band: a part closer than this at the grasp is a contact [m].
        palm_gap: pre-grasp retraction of the wrist along the palm's contact normal [m].
        finger_gap: pre-grasp distance of each contact finger along its normal [m].
        step_max: largest distance change of one Gauss-Newton step [m].
        iterations: Gauss-Newton iterations per stage.
        tol: distance tolerance of the fit [m].
    """

    def __init__(
        self,
        scene,
        band: float = 1e-3,
        palm_gap: float = 5e-3,
        finger_gap: float = 8e-3,
        step_max: float = 4e-3,
        iterations: int = 10,
        tol: float = 5e-5,
    ) -> None:
        self.scene = scene
        self.band, self.palm_gap, self.finger_gap = float(band), float(palm_gap), float(finger_gap)
        self.step_max, self.iterations, self.tol = float(step_max), int(iterations), float(tol)
        m = scene.model
        hand = scene.hand
        joint_finger: dict[int, str] = {}
        self._dof: dict[str, np.ndarray] = {}
        self._qidx: dict[str, np.ndarray] = {}
        for name, f in hand.fingers.items():
            idx = np.asarray(f.q_indices, dtype=int)
            self._qidx[name] = idx
            jids = [m.joint(hand.joint_names[i]).id for i in idx]
            self._dof[name] = np.array([m.jnt_dofadr[j] for j in jids], dtype=int)
            for j in jids:
                joint_finger[j] = name
        # mimic followers move with their leaders: d q_follower / d q_leader from the polynomial
        dof = {int(m.jnt_qposadr[j]): int(m.jnt_dofadr[j]) for j in range(m.njnt)}
        self._mimic = [(dof[mm.follower_qadr], dof[mm.leader_qadr], mm.poly, mm.leader_qadr) for mm in scene.mimics]
        part_of_body: dict[int, str] = {}
        for b in range(m.nbody):
            part, k = PALM, b
            while k > 0:
                hit = [joint_finger[j] for j in range(m.body_jntadr[k], m.body_jntadr[k] + m.body_jntnum[k])
                       if j in joint_finger]  # fmt: skip
                if hit:
                    part = hit[0]
                    break
                k = int(m.body_parentid[k])
            part_of_body[b] = part
        hand_geoms = np.nonzero(scene.hand_geom)[0]
        self.parts: dict[str, np.ndarray] = {}
        for g in hand_geoms:
            self.parts.setdefault(part_of_body[int(m.geom_bodyid[g])], []).append(int(g))
        self.parts = {k: np.asarray(v, dtype=int) for k, v in self.parts.items()}
        self._object_geoms = np.nonzero(scene.object_geom)[0]
        self.lower, self.upper = np.asarray(hand.lower, dtype=float), np.asarray(hand.upper, dtype=float)

    # ------------------------------------------------------------------ queries
    def distances(self, world_T_wrist: np.ndarray, q: np.ndarray) -> dict[str, tuple]:
        """Nearest signed distance of each part to the object at a configuration.

        Returns:
            ``{part: (d [m], point on the hand (3,), normal from hand to object (3,), hand geom id)}``.
        """
        sc = self.scene
        sc.set_state(world_T_wrist, q)
        m, d = sc.model, sc.data
        out = {}
        ft = np.zeros(6)
        for part, geoms in self.parts.items():
            best = None
            for g in geoms:
                for o in self._object_geoms:
                    dist = mujoco.mj_geomDistance(m, d, int(g), int(o), _DIST_MAX, ft)
                    if dist >= _DIST_MAX:
                        continue
                    if best is None or dist < best[0]:
                        a, b = ft[:3].copy(), ft[3:].copy()
                        v = b - a
                        nv = float(np.linalg.norm(v))
                        n = v / nv * (1.0 if dist >= 0 else -1.0) if nv > 1e-9 else None
                        best = (float(dist), a, n, int(g))
            if best is not None:
                out[part] = best
        return out

    def _jacobian(self, finger: str, point: np.ndarray, geom: int) -> np.ndarray:
        """``(3, n_joints)`` point Jacobian of ``point`` on the geom's body w.r.t. the finger's joints."""
        m, d = self.scene.model, self.scene.data
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, point, int(m.geom_bodyid[geom]))
        for follower, leader, poly, leader_qadr in self._mimic:
            x = float(d.qpos[leader_qadr])
            slope = float(sum(k * poly[k] * x ** (k - 1) for k in range(1, len(poly))))
            jacp[:, leader] += slope * jacp[:, follower]
        return jacp[:, self._dof[finger]]

    # ------------------------------------------------------------------ fitting
    def _fingers_to(
        self, T: np.ndarray, q: np.ndarray, targets: dict[str, float], normals: dict, only_closer: set[str]
    ) -> np.ndarray:
        """Gauss-Newton on each finger's joints toward ``d = targets[finger]`` (``only_closer``: only lift)."""
        q = q.copy()
        for _ in range(self.iterations):
            dist = self.distances(T, q)
            worst = 0.0
            for f, target in targets.items():
                if f not in dist or f == PALM:
                    continue
                dd, p, n, g = dist[f]
                n = n if n is not None else normals.get(f)
                if n is None:
                    continue
                err = target - dd
                if f in only_closer and err <= 0:
                    continue
                worst = max(worst, abs(err))
                if abs(err) <= self.tol:
                    continue
                err = float(np.clip(err, -self.step_max, self.step_max))
                Jn = -(n @ self._jacobian(f, p, g))
                nn = float(Jn @ Jn)
                if nn < 1e-12:
                    continue
                idx = self._qidx[f]
                q[idx] = np.clip(q[idx] + Jn * err / nn, self.lower[idx], self.upper[idx])
            if worst <= self.tol:
                break
        return q

    def fit(self, grasp: Grasp, motion: GraspMotion) -> tuple[GraspMotion, FitReport]:
        """The motion fitted to the scene's geometry (module docstring); the scene's state is overwritten."""
        T = motion.grasp.world_T_wrist.copy()
        q0 = np.asarray(motion.grasp.q, dtype=float)
        q = q0.copy()
        start = self.distances(T, q)
        contact_parts = {c.finger if c.finger in self.parts else PALM for c in grasp.contacts}
        parts = tuple(p for p in self.parts if p in start and (start[p][0] < self.band or p in contact_parts))
        normals = {c.finger: np.asarray(c.normal, dtype=float) for c in grasp.contacts}
        normals[PALM] = normals.get("palm")
        n_palm = None
        if PALM in parts:  # the wrist: pure translation along the palm normal, a few passes
            for _ in range(3):
                dd, _, n, _ = self.distances(T, q)[PALM]
                n = n if n is not None else normals.get(PALM)
                if n is None:
                    break
                n_palm = n
                if abs(dd) <= self.tol:
                    break
                T[:3, 3] -= n * (0.0 - dd)
        fingers = [p for p in self.parts if p != PALM]
        targets = {f: 0.0 for f in fingers if f in parts or (f in start and start[f][0] < 0.0)}
        q = self._fingers_to(T, q, targets, normals, only_closer={f for f in targets if f not in parts})
        after = {p: v[0] for p, v in self.distances(T, q).items()}
        dq = q - q0
        # pre-grasp: the motion's, shifted like the grasp, then palm retracted and contact fingers opened
        pre = motion.pregrasp
        T_pre = T.copy()
        T_pre[:3, 3] += pre.world_T_wrist[:3, 3] - motion.grasp.world_T_wrist[:3, 3]
        T_pre[:3, :3] = pre.world_T_wrist[:3, :3] @ motion.grasp.world_T_wrist[:3, :3].T @ T[:3, :3]
        if n_palm is not None:
            T_pre[:3, 3] -= n_palm * self.palm_gap
        open_f = [f for f in fingers if f in parts]
        q_pre = self._fingers_to(T_pre, q, {f: self.finger_gap for f in open_f}, normals, only_closer=set(open_f))
        # fingers without contact hold their grasp joints (a finger sweeping through a large angle while the
        # others close swings the hand and knocks the object), unless they would touch at the pre-grasp
        pre_dist = self.distances(T_pre, q_pre)
        near = [f for f in fingers if f not in open_f and f in pre_dist and pre_dist[f][0] < self.band]
        if near:  # e.g. a wrapping finger pulled into the object's far side by the palm's retraction
            q_pre = self._fingers_to(T_pre, q_pre, {f: self.finger_gap for f in near}, normals, only_closer=set(near))
            pre_dist = self.distances(T_pre, q_pre)
            q_motion = np.clip(np.asarray(pre.q, dtype=float) + dq, self.lower, self.upper)
            for f in near:
                if pre_dist[f][0] < 0.0:
                    q_pre[self._qidx[f]] = q_motion[self._qidx[f]]
        sq = motion.squeeze
        q_sq = np.clip(q + (np.asarray(sq.q, dtype=float) - q0), self.lower, self.upper)
        T_sq = T.copy()
        T_sq[:3, 3] += sq.world_T_wrist[:3, 3] - motion.grasp.world_T_wrist[:3, 3]
        fitted = GraspMotion(
            Waypoint(T_pre, q_pre), Waypoint(T, q), Waypoint(T_sq, q_sq), motion.source + FIT_SUFFIX, motion.forces
        )
        before = {p: v[0] for p, v in start.items()}
        return fitted, FitReport(parts, before, after, T[:3, 3] - motion.grasp.world_T_wrist[:3, 3], dq)
