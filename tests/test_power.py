"""Power grasps (DFC force closure, all fingers and the palm) and their approach trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from p2popt.collision import CollisionWorld, deepest_self_penetration, power_self_pairs, validity_self_pairs
from p2popt.grasp import q1_epsilon
from p2popt.objects import load_object
from p2popt.problems.power import POWER_PENETRATION_MAX, PowerGraspProblem, PowerSettings, force_closure
from p2popt.problems.trajectories import attach_trajectories
from p2popt.results import SolveResult

MU = 0.5
# a valid start of seed 0 is within these many starts (measured: xhand sphere 10/10 valid, xhand box
# 3/10, allegro sphere 4/10, allegro box 5/10 over starts 0-9)
MAX_STARTS = 6
#: the start of seed 0 tried first per (hand, object), measured valid (an invalid start costs 2-3 s of
#: rounds, a valid one ~1 s); the others of the first MAX_STARTS follow in order when it is not
FIRST_TRY = {("xhand", "box-50x50x120mm"): 2, ("allegro", "sphere-60mm"): 1, ("allegro", "box-50x50x120mm"): 3}


def _first_valid(problem, seed=0, first=0):
    """``(grasp, tried)``: the first valid of starts ``first, 0, 1, ..., MAX_STARTS - 1`` of ``seed``."""
    tried = []
    for k in dict.fromkeys([first, *range(MAX_STARTS)]):
        g = problem.solve_start(k, seed)
        tried.append(g)
        if g.valid:
            return g, tried
    return None, tried


@pytest.fixture(scope="module")
def power_grasps(hands):
    out = {}
    for hand_name in ("xhand", "allegro"):
        for obj_name in ("sphere-60mm", "box-50x50x120mm"):
            hand, obj = hands(hand_name), load_object(obj_name)
            problem = PowerGraspProblem(hand, obj)
            out[(hand_name, obj_name)] = (
                hand, obj, problem, *_first_valid(problem, first=FIRST_TRY.get((hand_name, obj_name), 0))
            )
    return out


@pytest.mark.slow
@pytest.mark.parametrize("hand_name", ["xhand", "allegro"])
@pytest.mark.parametrize("obj_name", ["sphere-60mm", "box-50x50x120mm"])
def test_power_grasp_is_force_closure(power_grasps, hand_name, obj_name):
    """Q1 of the friction-cone edges > 0 (recomputed from the recorded contacts), the edge wrench
    matrix has full rank, and a fresh FCL world measures <= 1 mm penetration."""
    hand, obj, problem, g, tried = power_grasps[(hand_name, obj_name)]
    assert g is not None, [t.reason for t in tried]
    pts = np.array([c.point for c in g.contacts])
    n_in = np.array([c.normal for c in g.contacts])
    fingers = {c.finger for c in g.contacts} - {"palm"}
    assert "thumb" in fingers and len(fingers) >= 3
    assert q1_epsilon(pts, n_in, MU, problem.origin) > 0.0
    fc = force_closure(pts, n_in, MU, problem.origin)
    assert fc["sigma_min"] > 1e-3 and fc["q1"] == pytest.approx(g.metrics.q1)
    assert np.all(np.abs([c.distance for c in g.contacts]) <= 1e-3)
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(hand, pieces, table=False, self_pairs=validity_self_pairs(hand))
    world.set_configuration(g.world_T_wrist, np.array(g.q))
    pen = world.penetration()
    assert max(pen.values()) <= POWER_PENETRATION_MAX, pen
    q = np.array(g.q)
    assert np.all(q >= hand.lower) and np.all(q <= hand.upper)


def test_force_closure_known_answers():
    """Two antipodal point contacts cannot resist a torque about their line (Q1 = 0); four contacts at
    the vertices of a regular tetrahedron on a unit sphere, pushing to the centre, are force closure."""
    p2 = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert force_closure(p2, -p2, MU, np.zeros(3))["q1"] == 0.0
    tet = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float) / np.sqrt(3)
    fc = force_closure(tet, -tet, MU, np.zeros(3))
    assert fc["q1"] > 0.05 and fc["sigma_min"] > 0.1
    # frictionless, pure normal forces through the centre resist no torque at all
    assert force_closure(tet, -tet, 1e-9, np.zeros(3))["q1"] < 1e-6


def test_power_self_pairs_skip_overlaps_in_open_posture(hands):
    hand = hands("allegro")
    pairs = power_self_pairs(hand)
    world = CollisionWorld(hand, self_pairs=pairs)
    world.set_configuration(np.eye(4), hand.posture("open"))
    assert pairs and all(w.distance >= 1e-3 for w in world.witnesses(object_=False, table=False))
    assert all(hand.shapes[a].finger != hand.shapes[b].finger for a, b in pairs)


def _crossed_allegro(hand):
    """Allegro joints ``(16,)`` with the index and middle fingers abducted toward each other (0.47 rad
    each) and flexed (MCP 1.0 rad, PIP/DIP 0.4 rad): their proximal links cross."""
    q = hand.posture("open").copy()
    qi, qm = hand.fingers["index"].q_indices, hand.fingers["middle"].q_indices
    q[qi[0]], q[qm[0]] = -0.47, 0.47
    q[qi[1]] = q[qm[1]] = 1.0
    q[qi[2:]] = q[qm[2:]] = 0.4
    return q


def test_validity_self_pairs_cover_every_finger_link_but_adjacent_ones(hands):
    """Every shape pair of different fingers (palm included) that is not parent-child and not touching
    in the open posture is checked: a superset of the NLP's distal pairs; none penetrates when open."""
    hand = hands("allegro")
    pairs = validity_self_pairs(hand)
    assert set(power_self_pairs(hand)) < set(pairs)
    links = {(hand.shapes[a].link, hand.shapes[b].link) for a, b in pairs}
    assert ("link_1.0", "link_5.0") in links and ("link_2.0", "link_6.0") in links  # index/middle proximal
    assert ("palm_link", "link_0.0") not in links and ("palm_link", "link_4.0") not in links  # parent-child
    world = CollisionWorld(hand, self_pairs=pairs)
    world.set_configuration(np.eye(4), hand.posture("open"))
    assert deepest_self_penetration(world) == (0.0, None)


def test_crossed_fingers_are_an_invalid_power_grasp(hands):
    """Index and middle crossed (real Allegro model, FCL): the distal-only NLP pairs see nothing, the
    validity check finds the proximal links interpenetrating by ~23 mm and says which ones."""
    hand = hands("allegro")
    q = _crossed_allegro(hand)
    nlp_world = CollisionWorld(hand, self_pairs=power_self_pairs(hand))
    nlp_world.set_configuration(np.eye(4), q)
    assert nlp_world.penetration()["self"] <= POWER_PENETRATION_MAX
    problem = PowerGraspProblem(hand, load_object("sphere-60mm"))
    ev = problem.evaluate(np.eye(4), q)
    assert not ev.valid
    assert ev.metrics.penetration_self > 0.015
    assert "self penetration (22." in ev.reason and "(index) / link_6.0 (middle)" in ev.reason, ev.reason
    assert problem.evaluate(np.eye(4), hand.posture("open")).metrics.penetration_self == 0.0


@pytest.mark.slow
def test_no_valid_power_grasp_has_fingers_interpenetrating(hands):
    """`solve power --hand allegro --object cylinder-30x80mm --starts 16 --seed 0 --rounds 24`: start 8
    used to end valid at round 23 with the middle and ring links overlapping by 7.2 mm (FCL; the
    distal-only pairs saw 0 mm). Now a valid end has no link pair of different fingers deeper than
    ``penetration_max``, and the recorded self penetration is that depth."""
    hand = hands("allegro")
    problem = PowerGraspProblem(hand, load_object("cylinder-30x80mm"), PowerSettings(rounds=24))
    g = problem.solve_start(8, seed=0)
    world = CollisionWorld(hand, self_pairs=validity_self_pairs(hand))
    world.set_configuration(g.world_T_wrist, np.array(g.q))
    depth, _ = deepest_self_penetration(world)
    assert g.metrics.penetration_self == pytest.approx(depth, abs=1e-9)
    assert not g.valid or depth <= POWER_PENETRATION_MAX, (g.reason, depth)
    if depth > POWER_PENETRATION_MAX:
        assert "self penetration" in g.reason


@pytest.mark.slow
def test_power_result_has_trajectory_and_round_trips(power_grasps, tmp_path):
    """A solve's best valid power grasp gets its approach trajectory (open -> pre-grasp -> grasp ->
    squeeze, every finger with a contact backing off along its normal) and survives JSON."""
    hand, obj, problem, g, _ = power_grasps[("xhand", "sphere-60mm")]
    result = problem.solve(starts=1, seed=0)
    assert result.success, result.reason
    result = attach_trajectories(result, hand, obj, max_grasps=1)
    traj = result.best.trajectory
    assert traj is not None, result.extra["trajectories"]
    assert list(dict.fromkeys(traj.phase)) == ["open", "pregrasp", "grasp", "squeeze"]
    Q = np.array(traj.q)
    assert Q.shape == (len(traj.t), hand.nq_fingers)
    assert np.all(Q >= hand.lower) and np.all(Q <= hand.upper)
    k_grasp = max(k for k, p in enumerate(traj.phase) if p == "grasp")
    np.testing.assert_allclose(Q[k_grasp], result.best.q, atol=1e-9)
    back = SolveResult.load(result.save(tmp_path / "power.json"))
    assert back.problem == "power"
    assert back.best.metrics.q1 == pytest.approx(result.best.metrics.q1)
    np.testing.assert_allclose(np.array(back.best.trajectory.q), Q)
