"""Tests of p2popt.forces: the force-aware squeeze against hand-computed pinches, actuator limits, Jacobians."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from p2popt.errors import BadInputError
from p2popt.forces import (
    ForceSettings,
    actuator_arrays,
    attach_squeeze,
    contact_jacobians,
    protocol_wrenches,
    squeeze_forces,
)
from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.results import Contact, Grasp, GraspMetrics, SolveResult, Trajectory

GRIPPER = Path(__file__).resolve().parents[1] / "tests" / "data" / "pinch_gripper"
#: Slide position at which a pad face touches the 20 mm cube [m] (see tests/test_sim.py).
TOUCH = 0.018
EYE = np.eye(4)


@pytest.fixture(scope="module")
def gripper():
    return load_hand(GRIPPER / "pinch_gripper.urdf", GRIPPER / "pinch_gripper.yaml")


def pads(z: float = 0.0) -> tuple[Contact, Contact]:
    """The two flat pads on the sides y = -/+ 10 mm of a 20 mm cube at the origin, at height ``z``."""
    return (
        Contact("thumb", 0, (0.0, -0.01, z), (0.0, 1.0, 0.0), 0.0),
        Contact("index", 0, (0.0, 0.01, z), (0.0, -1.0, 0.0), 0.0),
    )


def test_cube_pinch_matches_the_hand_computed_grip(gripper):
    """Two pads, 100 g, 1 N test forces, safety 2, mu 0.6 in an inscribed 8-gon: the lateral tests need
    2 mu cos(pi/8) N >= 2 x 1 N, so N = 1 / (0.6 cos(pi/8)) = 1.8040 N per pad, and each slide is commanded
    N / kp = 1.8040 / 500 m past the contact."""
    s = ForceSettings(mass=0.1, safety=2.0, mu=0.6, torsion=0.02, cone_edges=8)
    q = np.full(2, TOUCH)
    sq = squeeze_forces(gripper, EYE, q, pads(), np.zeros(3), s)
    n_hand = 2.0 * 1.0 / (2.0 * 0.6 * math.cos(math.pi / 8))
    assert sq.valid and sq.reason == ""
    assert sq.normal == pytest.approx([n_hand, n_hand], rel=1e-5)
    assert sq.forces[0] == pytest.approx([0.0, n_hand, 0.0], rel=1e-5, abs=1e-9)  # thumb pushes +y
    assert sq.forces[1] == pytest.approx([0.0, -n_hand, 0.0], rel=1e-5, abs=1e-9)
    assert np.abs(sq.torsion).max() < 1e-9
    assert sq.margin == pytest.approx(2.0, rel=1e-5)
    assert sq.dq == pytest.approx([n_hand / 500.0] * 2, rel=1e-5)  # K_p dq = J^T f, J = the slide axis
    assert sq.q_squeeze == pytest.approx(q + n_hand / 500.0, rel=1e-6)
    assert sq.joint_torque == pytest.approx([n_hand, n_hand], rel=1e-5)
    # the most loaded slide: the squeeze plus half the doubled axial test force, of its 20 N limit
    assert sq.actuator_usage == pytest.approx((n_hand + 0.5 * 2.0 * 1.0) / 20.0, rel=1e-5)


def test_pinch_line_off_the_centre_of_mass_needs_torsion(gripper):
    """Pads 5 mm above the centre of mass: the lateral test force along x twists the cube about the pinch
    axis by F r; each pad takes half as torsion, so N = (S F / 2) / (mu cos(pi/8)) + (S F r / 2) / mu_t."""
    s = ForceSettings(mass=0.1, safety=2.0, mu=0.6, torsion=0.02)
    r = 0.005
    sq = squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(r), np.zeros(3), s)
    n_hand = 1.0 / (0.6 * math.cos(math.pi / 8)) + (2.0 * 1.0 * r / 2.0) / 0.02
    assert sq.valid
    assert sq.normal == pytest.approx([n_hand, n_hand], rel=1e-5)
    # point contacts (no torsional friction) cannot resist that twist at any squeeze
    flat = squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(r), np.zeros(3), replace(s, torsion=0.0))
    assert not flat.valid and "cannot" in flat.reason and flat.margin == 0.0


def test_a_grasp_needing_more_than_the_actuators_is_invalid_with_the_reason(gripper):
    """The slides' 20 N limit: a 2 kg cube (20 N test forces) needs 20 / (2 x 0.6 cos(pi/8)) + 10 = 28 N of
    a slide at margin 1, so the grasp is invalid and the reason names the slide and the needed force. The
    best squeeze it can command is bounded by the slides' travel: 12 mm x 500 N/m = 6 N per pad, which
    resists 2 x 0.6 cos(pi/8) x 6 / 20 = 0.333 of the lateral test forces."""
    sq = squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(), np.zeros(3), ForceSettings(mass=2.0))
    assert not sq.valid
    assert "actuators" in sq.reason and "_slide needs 28" in sq.reason and "limit 20" in sq.reason
    assert sq.normal == pytest.approx([6.0, 6.0], rel=1e-5)
    assert sq.q_squeeze == pytest.approx(gripper.upper)
    assert sq.margin == pytest.approx(2 * 0.6 * math.cos(math.pi / 8) * 6.0 / 20.0, rel=1e-5)
    # an explicit lower limit gives the same verdict at 100 g
    kp, _ = actuator_arrays(gripper)
    weak = squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(), np.zeros(3), force_limit=np.full(2, 1.0), kp=kp)
    assert not weak.valid and "limit 1" in weak.reason


def test_joint_limits_bound_the_squeeze_command(gripper):
    """A slide 1 mm from its upper limit can press only kp x 1 mm = 0.5 N: below the 1.804 N needed."""
    q = np.full(2, 0.029)
    sq = squeeze_forces(gripper, EYE, q, pads(), np.zeros(3), ForceSettings())
    assert np.all(sq.q_squeeze <= gripper.upper + 1e-12)
    assert not sq.valid and sq.margin < 1.0


def _linprog_reference(c, A_ub, b_ub, A_eq, lb, ub):
    """``scipy.optimize.linprog`` (HiGHS) of the LP ``_highs_lp`` solves: its solution, or None."""
    from scipy.optimize import linprog

    bounds = [(None if math.isinf(a) else a, None if math.isinf(b) else b) for a, b in zip(lb, ub, strict=True)]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=np.zeros(len(A_eq)), bounds=bounds, method="highs")
    return res.x if res.status == 0 else None


def test_the_squeeze_lps_give_linprogs_solutions(gripper, monkeypatch):
    """Every LP of the squeezes above (feasible, actuator-limited, torsion-free infeasible, the reason's
    LPs) and an infeasible one: HiGHS called directly returns exactly what linprog returns."""
    import p2popt.forces as F

    seen = []
    real = F._highs_lp

    def recording(*args):  # the real solver; the arguments are kept to re-solve with linprog
        seen.append([np.array(a, dtype=float) for a in args])
        return real(*args)

    monkeypatch.setattr(F, "_highs_lp", recording)
    squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(), np.zeros(3), ForceSettings())
    squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(0.005), np.zeros(3), ForceSettings(torsion=0.0))
    squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(), np.zeros(3), ForceSettings(mass=2.0))
    squeeze_forces(gripper, EYE, np.full(2, 0.029), pads(0.003), np.zeros(3), ForceSettings(protocol="table"))
    assert len(seen) >= 8
    # x >= 1 and x <= -1: infeasible for both
    seen.append([np.array([1.0]), np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]), np.zeros((0, 1)),
                 np.array([-np.inf]), np.array([np.inf])])  # fmt: skip
    for case in seen:
        mine, ref = real(*case), _linprog_reference(*case)
        assert (mine is None) == (ref is None)
        if ref is not None:
            np.testing.assert_array_equal(mine, ref)


def test_lps_sharing_one_highs_instance_give_fresh_instances_solutions(gripper, monkeypatch):
    """The LPs of several squeezes solved one after the other by one HiGHS instance (``_one_highs``, as
    ``squeeze_forces`` and ``attach_squeeze`` do), in two orders, give exactly the solutions of a fresh
    instance per LP, and the squeeze records are the same inside and outside a shared block."""
    import p2popt.forces as F

    seen = []
    real = F._highs_lp

    def recording(*args):
        seen.append([np.array(a, dtype=float) for a in args])
        return real(*args)

    monkeypatch.setattr(F, "_highs_lp", recording)
    cases = [
        (np.full(2, TOUCH), pads(), ForceSettings()),
        (np.full(2, TOUCH), pads(0.005), ForceSettings(torsion=0.0)),
        (np.full(2, TOUCH), pads(), ForceSettings(mass=2.0)),
        (np.full(2, 0.029), pads(0.003), ForceSettings(protocol="table")),
    ]
    alone = [squeeze_forces(gripper, EYE, q, c, np.zeros(3), s).to_dict() for q, c, s in cases]
    with F._one_highs():
        shared = [squeeze_forces(gripper, EYE, q, c, np.zeros(3), s).to_dict() for q, c, s in cases]
    assert shared == alone
    monkeypatch.setattr(F, "_highs_lp", real)
    assert len(seen) >= 16
    fresh = [real(*case) for case in seen]
    for order in (range(len(seen)), reversed(range(len(seen)))):
        with F._one_highs():
            assert F._SHARED_HIGHS.get() is not None
            for k in order:
                x = real(*seen[k])
                assert (x is None) == (fresh[k] is None)
                if x is not None:
                    np.testing.assert_array_equal(x, fresh[k])
    assert F._SHARED_HIGHS.get() is None


def test_the_largest_factor_lp_is_skipped_only_where_the_design_grip_proves_it(gripper, monkeypatch):
    """The squeeze solves the design LP at the safety factor first and skips the largest-factor LP when
    that grip, scaled, resists beyond S (so s* > S). Across safety factors on both sides of s* (and the
    infeasible, actuator-limited and table cases) every record is the one of both LPs solved, and the
    skip happens where s* is clearly above S and nowhere else."""
    import p2popt.forces as F

    cases = [
        (np.full(2, TOUCH), pads(), ForceSettings(safety=safety))
        for safety in (0.5, 1.5, 2.0, 3.0, 10.0)
    ] + [
        (np.full(2, TOUCH), pads(0.005), ForceSettings()),
        (np.full(2, TOUCH), pads(0.005), ForceSettings(torsion=0.0)),
        (np.full(2, TOUCH), pads(), ForceSettings(mass=2.0)),
        (np.full(2, 0.029), pads(0.003), ForceSettings(protocol="table")),
    ]
    calls = []
    real_max = F._max_factor

    def counted(*args):
        calls.append(1)
        return real_max(*args)

    monkeypatch.setattr(F, "_max_factor", counted)
    fast, skipped = [], []
    for q, c, s in cases:
        calls.clear()
        fast.append(squeeze_forces(gripper, EYE, q, c, np.zeros(3), s).to_dict())
        skipped.append(not calls)
    monkeypatch.setattr(F, "_room", lambda *args: 0.0)  # never skip: both LPs, as before the shortcut
    both = [squeeze_forces(gripper, EYE, q, c, np.zeros(3), s).to_dict() for q, c, s in cases]
    assert fast == both
    # the cube pinch resists up to s* = 6.67 at 100 g (the slides' travel, see the actuator test), so S = 1.5,
    # 2 and 3 skip and S = 10 does not; at S = 0.5 the margin is below 1 and the reason's own LP runs
    assert skipped[1:5] == [True, True, True, False] and both[4]["safety"] < 10.0
    assert not skipped[7]  # 2 kg: s* = 0.333


def test_the_squeeze_cross_product_is_numpys():
    """``forces._cross`` gives ``np.cross``'s values bit for bit (signed zeros too), axes and zeros included."""
    import p2popt.forces as F

    rng = np.random.default_rng(1)
    for trial in range(5000):
        a, b = rng.normal(size=3) * 10.0 ** rng.uniform(-6, 2), rng.normal(size=3) * 10.0 ** rng.uniform(-6, 2)
        if trial % 5 == 0:
            b = np.eye(3)[trial % 3]
        if trial % 7 == 0:
            a[trial % 3] = 0.0
        x, y = np.cross(a, b), F._cross(a, b)
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))


def test_test_wrenches_of_both_protocols():
    free = protocol_wrenches(ForceSettings(mass=0.1))
    assert list(free) == ["+x", "-x", "+y", "-y", "+z", "-z"]
    assert free["-y"] == pytest.approx([0, -1.0, 0, 0, 0, 0])
    table = protocol_wrenches(ForceSettings(mass=0.1, protocol="table", gravity=9.81))
    assert list(table) == ["+x", "-x", "+y", "-y", "gravity"]
    assert table["+x"] == pytest.approx([1.0, 0, -0.981, 0, 0, 0])


def test_bad_settings_are_rejected(gripper):
    with pytest.raises(BadInputError, match="mass"):
        squeeze_forces(gripper, EYE, np.full(2, TOUCH), pads(), np.zeros(3), ForceSettings(mass=0.0))
    with pytest.raises(BadInputError, match="protocol"):
        ForceSettings(protocol="moon").check()
    with pytest.raises(BadInputError, match="contact"):
        squeeze_forces(gripper, EYE, np.full(2, TOUCH), (), np.zeros(3))


@pytest.mark.parametrize("name", ["allegro", "inspire"])
def test_contact_jacobians_match_finite_differences(hands, name):
    """Point Jacobians of pad points (Inspire has mimic joints) against central differences of the FK."""
    hand = hands(name)
    rng = np.random.default_rng(0)
    q = hand.lower + rng.uniform(0.3, 0.7, hand.nq_fingers) * (hand.upper - hand.lower)
    T = EYE.copy()
    T[:3, 3] = [0.01, -0.02, 0.03]
    contacts = []
    for f in ("thumb", "index"):
        p, n = hand.pad_points_world(T, q, f, [0])
        contacts.append(Contact(f, 0, tuple(p[0]), tuple(-n[0]), 0.0))
    Jv, _ = contact_jacobians(hand, T, q, contacts)
    h = 1e-6
    for i, f in enumerate(("thumb", "index")):
        num = np.zeros((3, hand.nq_fingers))
        for j in range(hand.nq_fingers):
            dq = np.zeros(hand.nq_fingers)
            dq[j] = h
            plus, minus = hand.pad_points_world(T, q + dq, f, [0])[0][0], hand.pad_points_world(T, q - dq, f, [0])[0][0]
            num[:, j] = (plus - minus) / (2 * h)
        assert Jv[i] == pytest.approx(num, abs=1e-7)


def _record(hand, contacts, q) -> SolveResult:
    g = Grasp(
        start=0, valid=True, reason="", solver_success=True, status="synthetic", wrist_position=(0.0, 0.0, 0.0),
        wrist_quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), q=tuple(q), contacts=contacts,
        metrics=GraspMetrics(*([0.0] * 9)), solve_time=0.0, iterations=0, rounds=0,
        trajectory=Trajectory(
            t=(0.0, 0.1, 0.2, 0.3, 0.4), q=tuple(tuple(q - d) for d in (0.01, 0.005, 0.0, 0.0, 0.0)),
            wrist_position=((0.0, 0.0, 0.0),) * 5, wrist_quaternion_wxyz=((1.0, 0.0, 0.0, 0.0),) * 5,
            phase=("open", "pregrasp", "grasp", "squeeze", "squeeze"),
        ),
    )  # fmt: skip
    return SolveResult("precise", hand.name, "test", hand.joint_names, {}, 0, {}, (g, replace(g, start=1)), "0")


def test_attach_squeeze_records_forces_and_sets_the_squeeze_knots(gripper, tmp_path):
    cube = load_object("cube-20mm")
    res = _record(gripper, pads(), np.full(2, TOUCH))
    out = attach_squeeze(res, gripper, cube, ForceSettings(mass=0.1))
    g = out.grasps[0]
    assert g.valid and g.squeeze["valid"] and g.squeeze["margin"] == pytest.approx(2.0, rel=1e-5)
    n_hand = 1.0 / (0.6 * math.cos(math.pi / 8))
    assert g.squeeze["normal"] == pytest.approx([n_hand] * 2, rel=1e-5)
    assert g.trajectory.q[-1] == pytest.approx(g.squeeze["q_squeeze"])  # the last squeeze knot is the command
    assert g.trajectory.q[-2] == pytest.approx(np.full(2, TOUCH) + 0.5 * n_hand / 500.0)
    back = SolveResult.load(out.save(tmp_path / "r.json"))
    assert back.grasps[0].squeeze == g.squeeze  # backwards compatible: an optional field of the grasp
    assert SolveResult.from_dict({**res.to_dict()}).grasps[0].squeeze is None
    # too heavy for the slides: both grasps become invalid, saying why
    heavy = attach_squeeze(res, gripper, cube, ForceSettings(mass=2.0))
    assert not heavy.success and all("squeeze: needs more than the actuators allow" in g.reason for g in heavy.grasps)
    assert "none of the 2 valid grasps can resist the test wrenches" in heavy.reason


def test_squeezes_recorded_apart_are_taken_up_with_the_same_result(gripper, monkeypatch):
    """squeeze_records (what a batch's chunk computes where it solved the grasps) records each valid grasp's
    squeeze and changes nothing else; attach_squeeze then gives the result it computes from scratch, for a
    force-valid squeeze (its knots set) and a force-invalid one (the grasp invalid, saying why)."""
    from p2popt.forces import squeeze_records

    cube = load_object("cube-20mm")
    res = _record(gripper, pads(), np.full(2, TOUCH))
    res = replace(res, grasps=(res.grasps[0], replace(res.grasps[1], valid=False, reason="penetration")))
    import p2popt.forces as forces

    for mass in (0.1, 2.0):
        s = ForceSettings(mass=mass)
        recorded = squeeze_records(res.grasps, gripper, cube, s)
        assert recorded[1] == res.grasps[1]  # an invalid grasp is left alone
        assert replace(recorded[0], squeeze=None) == res.grasps[0] and recorded[0].squeeze is not None
        assert recorded[0].squeeze["valid"] == (mass == 0.1)
        fresh = attach_squeeze(res, gripper, cube, s)
        with monkeypatch.context() as m:  # taken up, not computed again
            m.setattr(forces, "squeeze_of_grasp", lambda *a, **k: pytest.fail("squeezed again"))
            taken_up = attach_squeeze(replace(res, grasps=recorded), gripper, cube, s)
        assert taken_up == fresh
        assert taken_up.grasps[0].valid == (mass == 0.1)


def test_the_simulator_commands_the_force_aware_squeeze_and_it_holds(gripper):
    """At 30 g the pads get 2 x 0.3 N / (2 x 0.6 cos(pi/8)) = 0.541 N, commanded 1.08 mm past the cube; it
    holds in all six directions, the outcome records the squeeze; the old 3 mm rule is still available."""
    from p2popt.sim import GraspSimulator, SceneParams
    from p2popt.sim.motion import FORCE_SQUEEZE

    cube = load_object("cube-20mm")
    g = _record(gripper, pads(), np.full(2, TOUCH)).grasps[0]
    g = replace(g, trajectory=None)
    sim = GraspSimulator(gripper, cube, "free", 0.03)
    out = sim.validate(g)
    assert out.success, out.reason
    assert out.motion.endswith(FORCE_SQUEEZE)
    n_hand = 2 * 0.3 / (2 * 0.6 * math.cos(math.pi / 8))
    assert out.squeeze["normal"] == pytest.approx([n_hand] * 2, rel=1e-5)
    assert out.squeeze["q_squeeze"] == pytest.approx([TOUCH + n_hand / 500.0] * 2, rel=1e-6)
    assert out.to_dict()["squeeze"]["margin"] == pytest.approx(2.0, rel=1e-5)
    old = GraspSimulator(gripper, cube, "free", 0.03, SceneParams(squeeze="depth")).validate(g)
    assert old.squeeze is None and not old.motion.endswith(FORCE_SQUEEZE)
