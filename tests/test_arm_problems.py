"""Grasp problems of a hand on an arm: arm joints as variables, the wrist as the arm's FK, FCL rows
for arm-table/object/hand, the reach check, and the FCL re-check of every valid grasp."""

from __future__ import annotations

import numpy as np
import pytest

from p2popt import tol
from p2popt.arms import base_pose, load_arm, mount_hand
from p2popt.cli import main
from p2popt.collision import CollisionWorld
from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.problems.arm import ArmGraspProblem


@pytest.fixture(scope="module")
def arm_hand():
    return mount_hand(load_arm("xarm7"), load_hand("xhand"), base_pose(-0.45, 0.0, 0.0))


@pytest.fixture(scope="module")
def cube_problem(arm_hand):
    return ArmGraspProblem("precise", arm_hand, load_object("cube-20mm", table=True))


@pytest.fixture(scope="module")
def cube_result(cube_problem):
    return cube_problem.solve(starts=3, seed=0)


def test_the_mounted_nlp_has_the_arm_joints_and_arm_rows(cube_problem, arm_hand):
    m = cube_problem.mounted
    # variables: root pose (6, held fixed by a zero trust radius) + 7 arm joints + thumb and index joints
    assert m.nx == 6 + 7 + 6
    np.testing.assert_array_equal(m.var_idx[:7], np.arange(7))
    assert np.all(m.radius[:6] == 0) and np.all(np.isfinite(m.radius[6:]))
    np.testing.assert_allclose(m.lbx[6:13], arm_hand.arm.lower)
    np.testing.assert_allclose(m.ubx[6:13], arm_hand.arm.upper)
    arm = set(arm_hand.robot.shapes_of(["arm"]))
    assert len(arm) == 8
    rows = m.witness_rows.plain
    assert all((i, "table") in rows for i in arm)  # arm-table rows
    assert all((i, "object:0") in rows for i in arm)  # arm-object rows
    arm_hand_pairs = [p for p in m.world.self_pairs if (p[0] in arm) != (p[1] in arm)]
    assert arm_hand_pairs  # arm-hand rows
    # the flange and the wrist link touch by construction: that pair is not a row
    flange = next(i for i in arm if arm_hand.robot.shapes[i].link == "link7")
    palm = arm_hand.robot.shapes_of(["palm"])[0]
    assert (min(flange, palm), max(flange, palm)) not in m.world.self_pairs


@pytest.mark.slow
def test_valid_grasps_are_the_arm_fk_and_clear_of_the_table(cube_result, arm_hand):
    valid = cube_result.valid
    assert valid, cube_result.reason
    assert cube_result.extra["arm"]["name"] == "xarm7"
    np.testing.assert_allclose(cube_result.extra["arm"]["world_T_base"], arm_hand.world_T_base)
    robot = arm_hand.robot
    arm_shapes = robot.shapes_of(["arm"])
    obj = load_object("cube-20mm", table=True)
    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(robot, pieces, table=True)  # an independent FCL scene: arm capsules, table, object
    for g in valid:
        q_arm = np.asarray(g.arm["q"])
        assert np.all(q_arm >= arm_hand.arm.lower - 1e-9) and np.all(q_arm <= arm_hand.arm.upper + 1e-9)
        np.testing.assert_allclose(arm_hand.wrist_pose(q_arm), g.world_T_wrist, atol=1e-9)
        world.set_frame_poses(arm_hand.frame_poses(np.concatenate([q_arm, g.q])))
        ws = world.witnesses(shapes=arm_shapes, activation=0.0, self_collision=False)
        table = max([0.0] + [-w.distance for w in ws if w.other == "table"])
        objp = max([0.0] + [-w.distance for w in ws if w.other.startswith("object")])
        assert table <= tol.PENETRATION_MAX and objp <= tol.PENETRATION_MAX
        assert g.arm["penetration_table"] == pytest.approx(table, abs=1e-9)
        # the contacts are the pads of the hand at the arm's wrist pose
        pts, _ = arm_hand.hand.pad_points_world(g.world_T_wrist, np.asarray(g.q), "thumb", [g.contacts[0].pad])
        np.testing.assert_allclose(pts[0], g.contacts[0].point, atol=1e-9)


def test_an_object_out_of_reach_is_exit_1_with_the_reason(capsys):
    code = main(["solve", "precise", "--object", "cube-20mm", "--arm", "xarm7", "--base", "-1.2,0,0", "--out", ""])
    err = capsys.readouterr().err
    assert code == 1
    assert "out of reach" in err and "from the xarm7 shoulder" in err and "0.70 m" in err


def test_bad_arm_options_are_exit_2(capsys):
    assert main(["solve", "precise", "--object", "cube-20mm", "--arm", "xarm7", "--base", "1,2"]) == 2
    assert "--base needs 3 or 4" in capsys.readouterr().err
    assert main(["solve", "power", "--object", "cube-20mm", "--arm", "ur5"]) == 2
    assert "valid: xarm7" in capsys.readouterr().err


@pytest.mark.slow
def test_a_base_sunk_under_the_table_is_reachable_only_through_it():
    ah = mount_hand(load_arm("xarm7"), load_hand("xhand"), base_pose(-0.45, 0.0, -0.3))
    problem = ArmGraspProblem("precise", ah, load_object("cube-20mm", table=True))
    result = problem.solve(starts=2, seed=0)
    assert not result.success
    assert "reachable only through the table" in result.reason
    carried = [g for g in result.grasps if g.arm.get("stage") == "arm"]
    assert carried and all(g.arm["penetration_table"] > tol.PENETRATION_MAX for g in carried)
