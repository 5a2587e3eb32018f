"""The MuJoCo scene of a hand on an arm: the same kinematics as Pinocchio, the published servos, the
arm touching the table and the object but not the hand, and a posture held under gravity."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from p2popt.arms import base_pose, load_arm, mount_hand
from p2popt.hands import load_hand
from p2popt.objects import load_object
from p2popt.sim.arm import build_arm_scene


@pytest.fixture(scope="module")
def scene():
    ah = mount_hand(load_arm("xarm7"), load_hand("xhand"), base_pose(-0.45, 0.05, 0.0, 0.3))
    return build_arm_scene(ah, load_object("cube-20mm", table=True), mass=0.1)


def test_no_mocap_the_arm_base_is_fixed_and_the_kinematics_match_pinocchio(scene):
    ah, m, d = scene.arm_hand, scene.model, scene.data
    assert m.nmocap == 0 and m.neq == 0
    assert m.nq == 19 + 7  # the arm and hand joints, and the object's free joint
    assert m.nu == 19
    rng = np.random.default_rng(4)
    lo = np.concatenate([ah.arm.lower, ah.hand.lower])
    hi = np.concatenate([ah.arm.upper, ah.hand.upper])
    for _ in range(5):
        q = rng.uniform(np.maximum(lo, -np.pi), np.minimum(hi, np.pi))
        scene.set_state(q)
        frames = ah.frame_poses(q)
        for link in (ah.arm.flange_link, ah.hand.wrist_frame, ah.hand.thumb.tip_link, ah.hand.index.tip_link):
            b = m.body(link).id
            T = frames[ah.robot.frame_id(link)]
            np.testing.assert_allclose(d.xpos[b], T[:3, 3], atol=1e-9)
            np.testing.assert_allclose(d.xmat[b].reshape(3, 3), T[:3, :3], atol=1e-9)


def test_servos_are_the_published_ones(scene):
    ah, m = scene.arm_hand, scene.model
    s = ah.arm.servos
    for i, jn in enumerate(ah.arm.joint_names):
        a = m.actuator(f"act:{jn}")
        j = m.joint(jn)
        assert a.gainprm[0] == pytest.approx(s.kp[i])
        assert m.dof_damping[j.dofadr[0]] == pytest.approx(s.damping[i])
        assert m.dof_armature[j.dofadr[0]] == pytest.approx(s.armature[i])
        np.testing.assert_allclose(a.forcerange, [-s.force_limit[i], s.force_limit[i]])


def test_arm_geoms_meet_table_and_object_but_not_the_hand(scene):
    m = scene.model
    arm = np.flatnonzero(scene.arm_geom)
    hand = np.flatnonzero(scene.hand_geom)
    obj = np.flatnonzero(scene.object_geom)
    assert len(arm) == 8 and len(hand) >= 13 and len(obj) >= 1
    assert all(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in arm)

    def meets(a, b):
        return bool((m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a]))

    assert all(meets(a, scene.table_geom) and meets(a, obj[0]) for a in arm)
    assert not any(meets(a, h) for a in arm for h in hand)
    assert all(meets(h, obj[0]) and meets(h, scene.table_geom) for h in hand)


def test_servos_hold_the_home_posture_under_gravity(scene):
    ah, m, d = scene.arm_hand, scene.model, scene.data
    q = np.concatenate([ah.arm.home, ah.hand.posture("open")])
    scene.set_state(q)
    mujoco.mj_step(m, d, int(0.5 / m.opt.timestep))
    assert np.abs(scene.joints()[:7] - ah.arm.home).max() < 1e-3
    assert m.opt.gravity[2] < 0
    # the object rests on the table, untouched
    np.testing.assert_allclose(scene.object_pose()[:3], scene.object_pose0[:3], atol=1e-3)


@pytest.mark.slow
def test_the_arm_lifts_and_holds_a_stored_nut_pinch(tmp_path):
    """A stored xArm7 + covered-XHand pinch of the M4 nut: its 19-joint motion is planned again and the arm
    executes it in MuJoCo (servos, gravity, the 10 cm lift by the arm, four lateral forces at 100 g)."""
    from pathlib import Path

    from p2popt.arms import arm_hand_from_record
    from p2popt.design import hand_with_design
    from p2popt.objects import load_object_record
    from p2popt.problems.arm_motion import attach_arm_motions
    from p2popt.results import SolveResult
    from p2popt.sim.arm import validate_arm_result

    data = Path(__file__).parent / "data"
    result = SolveResult.load(data / "xarm7_nut_covers_result.json")
    hand = hand_with_design(load_hand("xhand"), data / "xhand_design.json", out_dir=tmp_path)
    ah = arm_hand_from_record(result.extra["arm"], hand)
    obj, _ = load_object_record(result.object)
    result = attach_arm_motions(result, ah, obj)
    assert result.grasps[0].arm["trajectory"]["success"]
    simulated, outcomes = validate_arm_result(result, ah, obj, mass=0.1)
    out = outcomes[0]
    assert out.success, out.reason
    assert [d.direction for d in out.directions] == ["+x", "-x", "+y", "-y"]
    assert all(d.displacement < 0.05 for d in out.directions)
    assert simulated.grasps[0].validation["protocol"] == "table"
