"""Each problem's witness rows, evaluated by its own NLP at the linearisation point, equal the
independent distance there: FCL's signed distance for precise, power and approach (a fresh collision
world), the exact plane distance of the watched hull vertices for the plane design (Pinocchio FK)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from p2popt.collision import CollisionWorld
from p2popt.objects import load_object
from p2popt.problems.settings import with_options


class Recording:
    """A solver that records what each call was given and solves with the problem's own solver."""

    def __init__(self, inner):
        self.inner, self.nlp, self.options, self.calls = inner, inner.nlp, inner.options, []

    def solve(self, x0, p, lbx, ubx, lbg, ubg, lam_x0=None, lam_g0=None):
        self.calls.append((np.array(x0, float), np.array(p, float), np.array(lbg, float)))
        return self.inner.solve(x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0)


def _rows(problem, call):
    x0, p, lbg = call
    g = ca.Function("g", [problem.nlp.x, problem.nlp.p], [problem.nlp.g])
    return np.asarray(g(x0, p)).ravel(), lbg


def _compare(problem, g, lbg, offset, T, q, pieces, table):
    """Rows ``offset + slot`` against a fresh FCL world at ``(T, q)``; returns how many were compared."""
    world = CollisionWorld(problem.hand, pieces, table=table, self_pairs=problem.self_pairs)
    world.set_configuration(T, q)
    rows, n = problem.witness_rows, 0
    for w in world.witnesses():
        if w.other.startswith("shape:"):
            slot = len(rows.plain) + rows.pairs[(w.shape, int(w.other.split(":")[1]))]
        else:
            slot = rows.plain.get((w.shape, w.other))
            if slot is None:
                continue
        if np.isfinite(lbg[offset + slot]):
            # rows are ``row_unit`` per metre (millimetres for power and approach)
            assert g[offset + slot] / problem.nlp.row_unit == pytest.approx(w.distance, abs=1e-9), (w.shape, w.other)
            n += 1
    return n


def _pieces(obj):
    return [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]


@pytest.mark.slow
@pytest.mark.parametrize("table", [False, True])
def test_precise_rows_equal_fcl(hands, table):
    from p2popt.problems.precise import PreciseGraspProblem, PreciseSettings

    obj = load_object("cube-20mm", table=table)
    pb = PreciseGraspProblem(hands("xhand"), obj, with_options(PreciseSettings(), rounds=1))
    pb.solver = Recording(pb.solver)
    guess = pb.initial_guess(0, 0)
    pb.solve_start(0, 0, guess=guess)
    g, lbg = _rows(pb, pb.solver.calls[0])
    assert _compare(pb, g, lbg, pb.n_contacts, guess.world_T_wrist, guess.q, _pieces(obj), table) >= 3


@pytest.mark.slow
def test_power_rows_equal_fcl(hands):
    from p2popt.problems.power import PowerGraspProblem, PowerSettings

    obj = load_object("sphere-60mm")
    pb = PowerGraspProblem(hands("xhand"), obj, with_options(PowerSettings(), rounds=1))
    pb.solver = Recording(pb.solver)
    guess = pb.initial_guess(0, 0)
    pb.solve_start(0, 0, guess=guess)
    g, lbg = _rows(pb, pb.solver.calls[0])
    # the first round linearises at the start with its fingertips snapped onto the object:
    # x0 = [t, w = 0 (the round's nominal rotation is the start's), q, slacks]
    x0 = pb.solver.calls[0][0]
    assert np.allclose(x0[3:6], 0.0)
    T = guess.world_T_wrist.copy()
    T[:3, 3] = x0[:3]
    q = x0[6 : 6 + len(guess.q)]  # then the contacts' slacks
    assert np.allclose(q, pb.snap_fingers(guess.world_T_wrist, guess.q))
    assert _compare(pb, g, lbg, 2 * pb.n_contacts, T, q, _pieces(obj), False) >= 3


@pytest.mark.slow
def test_approach_rows_equal_fcl_at_every_knot(hands):
    from p2popt.problems.approach_settings import ApproachSettings
    from p2popt.problems.precise import PreciseGraspProblem
    from p2popt.problems.trajectories import approach_problem_for, tracks_for

    hand, obj = hands("xhand"), load_object("cylinder-10x60mm")
    grasp = next(g for g in (PreciseGraspProblem(hand, obj).solve_start(k, 0) for k in range(6)) if g.valid)
    ap = approach_problem_for("precise", hand, obj, ApproachSettings(rounds=1, wrist="free"))
    ap.solver = Recording(ap.solver)
    T_g, q_g = grasp.world_T_wrist, hand.clip(np.asarray(grasp.q))
    res = ap.solve(T_g, q_g, tracks_for("precise", hand, grasp, ap.settings))
    assert ap.solver.calls, res.reason
    g, lbg = _rows(ap, ap.solver.calls[0])
    poses, Q = ap._unpack(ap.solver.calls[0][0], T_g, q_g)
    n = 0
    for block, k in enumerate(ap._slot_knots):
        offset = ap.n_along + ap.n_lat + block * ap.witness_rows.n_rows
        n += _compare(ap, g, lbg, offset, poses[k], Q[k], _pieces(obj), obj.on_table)
    assert n >= len(ap._slot_knots)


@pytest.mark.slow
def test_plane_witness_rows_equal_the_exact_vertex_distance(hands):
    from p2popt.problems.plane import SIDES, ContactPlaneProblem
    from p2popt.problems.plane_records import FINGERS

    hand = hands("xhand")
    pb = ContactPlaneProblem(hand)
    core = pb.initial_guess(3, 0)
    p = pb._witnesses_at(core, pb.params())
    z = np.asarray(pb._eval(core=core, p=p)["z_witness"]).ravel()
    n, s, q = pb.split(core)
    point = np.asarray(pb._eval(core=core, p=p)["point"]).ravel()
    frames = hand.frame_poses(np.eye(4), q)
    W = pb.settings.witnesses
    wit = p[pb.np - 3 * W * pb.n_chunks :].reshape(-1, W, 3)
    k = 0
    for f in FINGERS:
        for fid, _ in pb.surface[f]:
            T = frames[fid]
            for v, zk in zip(wit[k], z[W * k : W * (k + 1)], strict=True):
                exact = -SIDES[f] * float(n @ (T[:3, :3] @ v + T[:3, 3] - point))
                assert zk == pytest.approx(exact, abs=1e-9)
            k += 1
    assert k == pb.n_chunks


def test_fill_is_the_per_witness_formula_bit_for_bit(hands):
    """``WitnessRows.fill`` (all witnesses in one numpy pass) gives the per-witness formula's values bit
    for bit: link-local points ``R^T (p - t)`` as the 3x3 matrix-vector product, ``n^T w`` as the dot
    product, the table's ``+z`` normal, and each kind's margin as the lower bound (object, table and
    self pairs all present)."""
    from p2popt.collision import TABLE, default_self_pairs
    from p2popt.problems.witness import WitnessRows, margin_bound

    hand = hands("xhand")
    obj = load_object("cube-40mm")
    world = CollisionWorld(hand, _pieces(obj), table=True, self_pairs=default_self_pairs(hand))
    rows = WitnessRows(hand, world, range(len(hand.shapes)))
    bound = margin_bound(0.001, 0.002, 0.003)
    rng = np.random.default_rng(4)
    kinds = set()
    for _ in range(4):
        T = np.eye(4)
        T[:3, 3] = [0.0, -0.09, 0.03] + rng.normal(scale=0.01, size=3)
        q = rng.uniform(hand.lower, hand.upper)
        world.set_configuration(T, q)
        frames = hand.frame_poses(T, q)
        plain, selfv, lb = rows.fill(frames, 0.5, bound)
        ref_plain, ref_self, ref_lb = np.zeros_like(plain), np.zeros_like(selfv), np.full(rows.n_rows, -np.inf)

        def local(i, p, frames=frames):
            F = frames[hand.shapes[i].frame_id]
            return F[:3, :3].T @ (p - F[:3, 3])

        for w in world.witnesses(activation=0.5):
            if w.other.startswith("shape:"):
                b = int(w.other[6:])
                c = rows.pairs[(w.shape, b)]
                ref_self[:, c] = np.concatenate([local(w.shape, w.p_hand), local(b, w.p_other), w.normal])
                ref_lb[len(rows.plain) + c] = 0.003
                kinds.add("self")
                continue
            c = rows.plain[(w.shape, w.other)]
            ref_plain[0:3, c] = local(w.shape, w.p_hand)
            if w.other == TABLE:
                ref_plain[5, c], ref_lb[c] = 1.0, 0.002
                kinds.add("table")
            else:
                ref_plain[3:6, c], ref_plain[6, c], ref_lb[c] = w.normal, w.normal @ w.p_other, 0.001
                kinds.add("object")
        assert np.array_equal(plain, ref_plain) and np.array_equal(selfv, ref_self) and np.array_equal(lb, ref_lb)
        # a bound without margins is called per witness: the same values
        called = rows.fill(frames, 0.5, lambda w, b=bound: b(w))
        assert all(np.array_equal(a, b) for a, b in zip(called, (plain, selfv, lb), strict=True))
    assert kinds == {"self", "table", "object"}


def test_power_palm_face_rows_are_the_vertex_face_gaps(hands):
    """The power NLP's palm face rows, evaluated by the NLP at a start's configuration with the parameters of
    that configuration, are the gaps of the object's vertices nearest the palm box outside its face planes (each
    vertex's largest ``|y_k| - h_k`` in the box frame), computed here from Pinocchio's frame pose, and every such
    gap is at most the vertex's exact distance to the box (a lower bound: the rows keep the box off them)."""
    from p2popt.problems.power import PowerGraspProblem, PowerSettings

    hand, obj = hands("allegro"), load_object("cube-40mm")
    k = 8
    pb = PowerGraspProblem(hand, obj, PowerSettings(palm_face_rows=k))
    assert pb.witness_rows.n_face == k * len(obj.pieces)
    assert PowerGraspProblem(hand, obj).witness_rows.n_face == 0  # the default: the palm's nearest point only
    g_fn = ca.Function("g", [pb.nlp.x, pb.nlp.p], [pb.nlp.g])
    (palm,) = hand.shapes_of(["palm"])
    sh = hand.shapes[palm]
    compared = 0
    for start in range(3):
        guess = pb.initial_guess(start, 0)
        T, q = guess.world_T_wrist, guess.q
        frames = hand.frame_poses(T, q)
        pb.world.set_frame_poses(frames)
        values, lb = pb._values(T[:3, :3], q, frames)
        x0 = np.concatenate([T[:3, 3], np.zeros(3), q, np.zeros(pb.n_contacts)])
        g = np.asarray(g_fn(x0, pb._params.pack(values))).ravel()
        face = g[-k:][np.isfinite(lb[-k:])] / pb.nlp.row_unit
        S = frames[sh.frame_id] @ sh.link_T_shape
        y = (np.asarray(obj.pieces[0].vertices) - S[:3, 3]) @ S[:3, :3]
        out = np.abs(y) - 0.5 * sh.size
        gaps = out.max(axis=1)
        exact = np.where(gaps > 0, np.linalg.norm(np.maximum(out, 0.0), axis=1), gaps)
        assert np.all(gaps <= exact + 1e-12)
        near = np.sort(gaps)[:k]
        assert np.allclose(np.sort(face), near[near <= pb.settings.margins.activation], atol=1e-9)
        compared += len(face)
    assert compared >= 6
