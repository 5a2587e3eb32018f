"""Pre-grasp approach trajectories: parallel thumb-index motion, limits, collisions and the squeeze."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from p2popt import tol
from p2popt.collision import CollisionWorld, default_self_pairs
from p2popt.kinematics import CasadiKinematics
from p2popt.objects import load_object
from p2popt.problems.approach_settings import ApproachSettings
from p2popt.problems.lines import PointKinematics, damped_pinv, parallel_motion, pinch_tracks
from p2popt.problems.precise import PreciseGraspProblem
from p2popt.problems.trajectories import approach_problem_for, attach_trajectories
from p2popt.results import SolveResult, pose_matrix

LATERAL_MAX = 0.5e-3  # required bound on the deviation from the +-d lines [m]


def _pads_centroid_world(hand, T, q, finger, pads):
    pts, _ = hand.pad_points_world(T, q, finger, list(pads))
    return pts.mean(axis=0)


@pytest.fixture(scope="module")
def pinch_trajectories(hands, root):
    """Precision grasps (seed 0) of the nut and a 10 mm cylinder and their approach trajectories."""
    hand = hands("xhand")
    out = {}
    for name, spec in (("nut", root / "examples" / "objects" / "nut.obj"), ("cylinder", "cylinder-10x60mm")):
        obj = load_object(spec)
        result = PreciseGraspProblem(hand, obj).solve(starts=6, seed=0)
        assert result.success, result.reason
        out[name] = (obj, attach_trajectories(result, hand, obj, max_grasps=3))
    return hand, out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nut", "cylinder"])
def test_pinch_approach_acceptance(pinch_trajectories, name):
    """Tips on the +-d lines within 0.5 mm, no knot penetrates > 0.5 mm (fresh FCL world), joint
    position and velocity limits hold, the pre-grasp opens by 15 mm and the squeeze closes monotonically."""
    hand, out = pinch_trajectories
    obj, result = out[name]
    with_traj = [g for g in result.grasps if g.trajectory is not None]
    assert with_traj, result.extra.get("trajectories")
    for g in with_traj:
        _check_pinch_trajectory(hand, obj, g, g.trajectory)


def _check_pinch_trajectory(hand, obj, g, traj):
    """The acceptance checks of a pinch approach, with a fresh FCL world and the pads' own kinematics."""
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=obj.on_table, self_pairs=default_self_pairs(hand))
    phase = np.array(traj.phase)
    t = np.array(traj.t)
    Q = np.array(traj.q)
    poses = [pose_matrix(p, w) for p, w in zip(traj.wrist_position, traj.wrist_quaternion_wxyz, strict=True)]
    assert list(dict.fromkeys(phase)) == ["open", "pregrasp", "grasp", "squeeze"]
    k_pre = int(np.nonzero(phase == "pregrasp")[0][-1])
    k_grasp = int(np.nonzero(phase == "grasp")[0][-1])
    # the grasp knot is the solved grasp
    np.testing.assert_allclose(Q[k_grasp], g.q, atol=1e-9)
    np.testing.assert_allclose(poses[k_grasp], g.world_T_wrist, atol=1e-9)
    pads = {f: [c.pad for c in g.contacts if c.finger == f] for f in ("thumb", "index")}
    c_t = np.mean([c.point for c in g.contacts if c.finger == "thumb"], axis=0)
    c_i = np.mean([c.point for c in g.contacts if c.finger == "index"], axis=0)
    d = (c_i - c_t) / np.linalg.norm(c_i - c_t)
    dist = []
    for k in range(k_pre, len(Q)):
        p_t = _pads_centroid_world(hand, poses[k], Q[k], "thumb", pads["thumb"])
        p_i = _pads_centroid_world(hand, poses[k], Q[k], "index", pads["index"])
        for p, c in ((p_t, c_t), (p_i, c_i)):
            rel = p - c
            assert np.linalg.norm(rel - d * (rel @ d)) <= LATERAL_MAX
        dist.append(np.linalg.norm(p_i - p_t))
    dist = np.array(dist)
    # pre-grasp: 15 mm wider than the grasp along d (each tip 7.5 mm back on its line)
    assert dist[0] - dist[k_grasp - k_pre] == pytest.approx(15e-3, abs=1.2e-3)
    # approach and squeeze: the thumb-index distance falls at every knot
    assert np.all(np.diff(dist) < 0)
    assert dist[-1] < dist[k_grasp - k_pre]
    for k in range(len(Q)):
        world.set_configuration(poses[k], Q[k])
        pen = world.penetration()
        assert max(pen["object"], pen["table"]) <= tol.PENETRATION_MAX, (k, pen)
        assert pen["self"] <= tol.PENETRATION_MAX, (k, pen)
    assert np.all(Q >= hand.lower) and np.all(Q <= hand.upper)
    speed = np.abs(np.diff(Q, axis=0)) / np.diff(t)[:, None]
    assert np.all(speed <= hand.velocity_limit[None, :])
    assert np.all(np.diff(t) > 0)


@pytest.mark.slow
def test_ipopt_reference_and_sqp_default_pass_the_same_checks_and_repeat(pinch_trajectories):
    """The approach NLP's default solver (SQP) and the IPOPT reference both give nut trajectories that
    pass the acceptance checks; solving the same grasp again gives the identical trajectory."""
    from p2popt.problems.approach_settings import APPROACH_IPOPT, APPROACH_SOLVER

    hand, out = pinch_trajectories
    obj, result = out["nut"]
    assert ApproachSettings().solver == APPROACH_SOLVER and APPROACH_SOLVER.solver == "sqp"
    g = next(g for g in result.grasps if g.trajectory is not None)
    runs = {}
    for options in (APPROACH_SOLVER, APPROACH_IPOPT):
        problem = approach_problem_for("precise", hand, obj, ApproachSettings(solver=options), obj.on_table)
        tracked = pinch_tracks(hand, g, problem.settings)
        first = problem.solve(g.world_T_wrist, np.asarray(g.q), tracked)
        assert first.success, (options.solver, first.reason)
        _check_pinch_trajectory(hand, obj, g, first.trajectory)
        runs[options.solver] = (problem, tracked, first)
    problem, tracked, first = runs["sqp"]
    again = problem.solve(g.world_T_wrist, np.asarray(g.q), tracked)
    assert again.trajectory == first.trajectory and again.iterations == first.iterations
    # the default-solver trajectory attached by the solve is this one
    np.testing.assert_array_equal(np.array(first.trajectory.q), np.array(g.trajectory.q))
    assert first.solver == "sqp" and runs["ipopt"][2].solver == "ipopt"
    # fallback: an SQP cut to one iteration in one round fails; with the IPOPT fallback the same
    # settings give IPOPT's trajectory, which passes the checks
    weak = dict(solver=replace(APPROACH_SOLVER, sqp_max_iter=1), rounds=1)
    alone = approach_problem_for("precise", hand, obj, ApproachSettings(**weak), obj.on_table)
    failed = alone.solve(g.world_T_wrist, np.asarray(g.q), tracked)
    assert not failed.success and failed.solver == "sqp"
    rescued = approach_problem_for(
        "precise", hand, obj, ApproachSettings(**weak, fallback=APPROACH_IPOPT), obj.on_table
    ).solve(g.world_T_wrist, np.asarray(g.q), tracked)
    assert rescued.success and rescued.solver == "ipopt" and rescued.iterations > failed.iterations
    _check_pinch_trajectory(hand, obj, g, rescued.trajectory)


@pytest.mark.slow
def test_trajectory_round_trips_through_json(pinch_trajectories, tmp_path):
    _, out = pinch_trajectories
    _, result = out["nut"]
    back = SolveResult.load(result.save(tmp_path / "r.json"))
    a = next(g for g in result.grasps if g.trajectory is not None)
    b = next(g for g in back.grasps if g.start == a.start)
    np.testing.assert_allclose(np.array(b.trajectory.q), np.array(a.trajectory.q))
    assert b.trajectory.phase == a.trajectory.phase
    assert back.extra["trajectories"][str(a.start)]["success"]


def test_point_jacobian_matches_pinocchio_and_finite_differences(hands):
    """J_p = J_lin - [p - p_f]x J_ang of a pad point vs Pinocchio's frame Jacobian and central differences."""
    hand = hands("xhand")
    kin = PointKinematics(hand)
    rng = np.random.default_rng(3)
    data = hand.model.createData()
    for _ in range(5):
        q = rng.uniform(hand.lower, hand.upper)
        T = np.eye(4)
        T[:3, :3] = pin.exp3(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3) * 0.1
        v = hand.thumb.pads[0]
        p, (J,) = kin.points(T, q, ["thumb"], [v])
        qm = hand.q_model(T, q)
        fid = hand.thumb.tip_frame_id
        Jf = pin.computeFrameJacobian(hand.model, data, qm, fid, pin.LOCAL_WORLD_ALIGNED)
        pin.framesForwardKinematics(hand.model, data, qm)
        r = data.oMf[fid].rotation @ v
        J_pin = (Jf[:3] - pin.skew(r) @ Jf[3:])[:, 6:]
        np.testing.assert_allclose(J, J_pin, atol=1e-10)
        h = 1e-6
        for j in range(hand.nq_fingers):
            e = np.zeros(hand.nq_fingers)
            e[j] = h
            fd = (kin.points(T, q + e, ["thumb"], [v])[0] - kin.points(T, q - e, ["thumb"], [v])[0])[0] / (2 * h)
            np.testing.assert_allclose(J[:, j], fd, atol=1e-7)
        np.testing.assert_allclose(p[0], hand.pad_points_world(T, q, "thumb", [0])[0][0], atol=1e-12)


def test_point_kinematics_equals_the_per_frame_functions_bit_for_bit(hands):
    """points/positions (one flat buffered function per set of tips) give exactly the values of
    CasadiKinematics' per-frame placement and Jacobian functions, for any fingers, order and repeats."""
    hand = hands("xhand")
    kin = PointKinematics(hand)
    ck = CasadiKinematics(hand.model)
    fids = sorted({f.tip_frame_id for f in hand.fingers.values()})
    fk, jf = ck.functions(fids), ck.jacobian_function(fids)
    rng = np.random.default_rng(5)
    names = list(hand.fingers)
    for _ in range(20):
        q = rng.uniform(hand.lower, hand.upper)
        T = np.eye(4)
        T[:3, :3] = pin.exp3(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3) * 0.1
        fingers = list(rng.choice(names, size=int(rng.integers(1, 7))))
        local = [rng.normal(size=3) * 0.01 for _ in fingers]
        qm = hand.q_model(T, q)
        F, Js = fk(qm), jf(qm)
        pts, jacs = kin.points(T, q, fingers, local)
        np.testing.assert_array_equal(kin.positions(T, q, fingers, local), pts)
        for name, v, p, J in zip(fingers, local, pts, jacs, strict=True):
            k = fids.index(hand.fingers[name].tip_frame_id)
            R, pf, Jf = np.asarray(F[2 * k]), np.asarray(F[2 * k + 1]).ravel(), np.asarray(Js[k])
            p_ref = pf + R @ v
            r = p_ref - pf
            skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
            np.testing.assert_array_equal(p, p_ref)
            np.testing.assert_array_equal(J, (Jf[:3] - skew @ Jf[3:])[:, 6:])


def test_damped_pinv():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 4)) * 0.05
    np.testing.assert_allclose(damped_pinv(J, 1e-9), np.linalg.pinv(J), atol=1e-8)
    # damping shrinks the step: ||J^+_lambda x|| < ||J^+ x||
    x = rng.normal(size=3)
    assert np.linalg.norm(damped_pinv(J, 0.02) @ x) < np.linalg.norm(np.linalg.pinv(J) @ x)


@pytest.mark.slow
def test_parallel_motion_opens_along_d(pinch_trajectories):
    """The pseudo-inverse motion alone (wrist fixed) moves each tip along its line: the tips separate by
    the commanded amount and a joint that meets its limit stays on it."""
    hand, out = pinch_trajectories
    obj, result = out["cylinder"]
    s = ApproachSettings()
    g = result.valid[0]
    tracked = pinch_tracks(hand, g, s)
    kin = PointKinematics(hand)
    targets = np.array([[a, a] for a in (1e-3, 2e-3, 3e-3)])
    Q = parallel_motion(kin, g.world_T_wrist, np.array(g.q), tracked, targets)
    assert np.all(Q >= hand.lower) and np.all(Q <= hand.upper)
    d0 = np.linalg.norm(tracked[1].anchor - tracked[0].anchor)
    for q, (a, _) in zip(Q, targets, strict=True):
        pts, _ = kin.points(g.world_T_wrist, q, ["thumb", "index"], [tp.point_tip for tp in tracked])
        along = [(pts[j] - tp.anchor) @ tp.direction for j, tp in enumerate(tracked)]
        assert np.linalg.norm(pts[1] - pts[0]) > d0
        # on or short of the target (short only where a joint limit blocked the motion)
        assert all(x <= a + 1e-5 for x in along)
        assert max(along) > 0.5 * a


@pytest.mark.slow
def test_no_room_to_squeeze_is_a_failed_record(pinch_trajectories):
    """A grasp whose tips are already 1 mm inside the object leaves no room for a squeeze within the
    0.5 mm bound: the answer is a record with success=False and the reason, not an exception."""
    hand, out = pinch_trajectories
    obj, result = out["cylinder"]
    g = result.valid[0]
    ap = approach_problem_for("precise", hand, obj)
    tracked = pinch_tracks(hand, g, ap.settings)
    deep = parallel_motion(ap.kin, g.world_T_wrist, np.array(g.q), tracked, np.array([[-1e-3, -1e-3]]))[0]
    res = ap.solve(g.world_T_wrist, deep, tracked)
    assert not res.success
    assert "no room to squeeze" in res.reason
    assert res.iterations == 0 and res.trajectory.phase[0] == "open"


def test_approach_sqp_takes_its_projection_from_the_options():
    """The approach's SQP always leaves pinned knots out and warm-starts its QPs; the Hessian projection is
    the options' (the default's shift of the Gauss-Newton model; eigenvalue clipping where an exact Hessian,
    which the shift would leave indefinite, is asked for)."""
    from p2popt.problems.approach import _approach_solver
    from p2popt.problems.approach_settings import APPROACH_IPOPT, APPROACH_SOLVER
    from p2popt.problems.solver import NLP

    x = ca.SX.sym("x", 2)
    r = ca.vertcat(x[0] - 1.0, x[1] * x[0])
    nlp = NLP("tiny", x, ca.SX(0, 1), ca.sumsqr(r), x[0] + x[1], residual=r)
    default = _approach_solver(nlp, APPROACH_SOLVER).settings
    assert (default.projection, default.hessian, default.eliminate_fixed, default.warm_qp) == (
        "shift", "gauss-newton", True, True)
    exact = _approach_solver(nlp, replace(APPROACH_IPOPT, solver="sqp")).settings
    assert (exact.projection, exact.hessian, exact.eliminate_fixed, exact.warm_qp) == ("eigen", "exact", True, True)
