"""The 19-joint motion of an arm grasp: home -> pre-grasp -> parallel closing -> squeeze -> lift,
timed under the joint speed limits, collision-free, the closing on the pinch line in the world."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from p2popt import tol
from p2popt.arms import load_arm, mount_hand
from p2popt.errors import BadInputError
from p2popt.hands import load_hand
from p2popt.objects import load_object_record
from p2popt.problems.arm_motion import ArmMotionSettings, attach_arm_motions, min_jerk_timing, plan_arm_motion
from p2popt.results import SolveResult

DATA = Path(__file__).parent / "data" / "xarm7_cube_result.json"


@pytest.fixture(scope="module")
def setup():
    result = SolveResult.load(DATA)
    arm = result.extra["arm"]
    base, mount = np.array(arm["world_T_base"]), np.array(arm["flange_T_wrist"])
    ah = mount_hand(load_arm("xarm7"), load_hand("xhand"), base, mount)
    obj, _ = load_object_record(result.object)
    grasp = result.valid[0]
    return ah, obj, grasp, result


@pytest.fixture(scope="module")
def motion(setup):
    ah, obj, grasp, _ = setup
    return plan_arm_motion(ah, obj, grasp)


def test_min_jerk_timing_analytic():
    # one joint, 1 rad at a 1 rad/s limit, half speed: T = 1.875 / 0.5 s, peak 0.5 rad/s mid-way
    t, q, piece = min_jerk_timing(np.array([[0.0], [1.0]]), np.array([1.0]), 0.5, 1e-3)
    assert t[-1] == pytest.approx(3.75, abs=1e-3)
    v = np.diff(q[:, 0]) / np.diff(t)
    assert v.max() == pytest.approx(0.5, rel=1e-3) and v.max() <= 0.5 + 1e-12
    assert q[0, 0] == 0.0 and q[-1, 0] == pytest.approx(1.0)
    assert np.all(piece == 0)


def test_motion_is_executable(setup, motion):
    ah, _, grasp, _ = setup
    assert motion.success, motion.reason
    assert motion.q.shape[1] == 19
    # starts at the arm's home posture, ends 10 cm above the grasp with the hand still squeezing
    np.testing.assert_allclose(motion.q[0, :7], ah.arm.home, atol=1e-12)
    lift = [k for k, p in enumerate(motion.phase) if p == "lift"]
    assert lift and lift[-1] == len(motion.phase) - 1
    W_end = ah.wrist_pose(motion.q[-1, :7])
    assert W_end[2, 3] - grasp.trajectory.wrist_position[-1][2] == pytest.approx(0.10, abs=1e-6)
    np.testing.assert_allclose(motion.q[lift, 7:], np.asarray(grasp.trajectory.q[-1])[None].repeat(len(lift), 0))
    assert list(dict.fromkeys(motion.phase)) == ["approach", "pregrasp", "descend", "grasp", "squeeze", "lift"]
    # every joint within its limits
    lo = np.concatenate([ah.arm.lower, ah.hand.lower])
    hi = np.concatenate([ah.arm.upper, ah.hand.upper])
    assert np.all(motion.q >= lo - 1e-9) and np.all(motion.q <= hi + 1e-9)


def test_velocities_never_exceed_the_limits(setup, motion):
    ah = setup[0]
    v = np.abs(np.diff(motion.q, axis=0)) / np.diff(motion.t)[:, None]
    ratio = v / ah.velocity_limit
    assert ratio.max() <= ArmMotionSettings().speed_fraction + 1e-9
    assert ratio[:, :7].max() > 0.3  # the arm does move at a good part of its (halved) limit
    np.testing.assert_allclose(ah.velocity_limit[:7], np.pi, atol=1e-5)


def test_parallel_closing_keeps_the_pads_on_line_d_in_the_world(setup, motion):
    ah, _, grasp, _ = setup
    thumb = [c for c in grasp.contacts if c.finger == "thumb"]
    index = [c for c in grasp.contacts if c.finger == "index"]
    ct = np.mean([c.point for c in thumb], axis=0)
    ci = np.mean([c.point for c in index], axis=0)
    d = (ci - ct) / np.linalg.norm(ci - ct)
    closing = [k for k, p in enumerate(motion.phase) if p == "grasp"]
    assert len(closing) >= 5
    worst, travel = 0.0, {"thumb": [], "index": []}
    for k in closing:
        frames = ah.frame_poses(motion.q[k])  # the full 19-joint chain from the arm base
        for name, cs, c0 in (("thumb", thumb, ct), ("index", index, ci)):
            f = ah.robot.fingers[name]
            T = frames[f.tip_frame_id]
            p = (f.pads[[c.pad for c in cs]] @ T[:3, :3].T + T[:3, 3]).mean(axis=0)
            r = p - c0
            worst = max(worst, float(np.linalg.norm(r - (r @ d) * d)))
            travel[name].append(float(r @ d))
    assert worst <= 0.5e-3, worst
    # thumb comes in along +d from -7.5 mm, index along -d from +7.5 mm: a real closing motion
    assert min(travel["thumb"]) < -5e-3 and max(travel["index"]) > 5e-3
    assert np.all(np.diff(travel["thumb"]) >= -1e-6) and np.all(np.diff(travel["index"]) <= 1e-6)


def test_approach_is_collision_free(setup, motion):
    ah, obj, _, _ = setup
    from p2popt.collision import CollisionWorld

    pieces = [(np.asarray(p.vertices), np.asarray(p.faces)) for p in obj.pieces]
    world = CollisionWorld(ah.robot, pieces, table=True)
    approach = [k for k, p in enumerate(motion.phase) if p in ("approach", "descend")]
    for k in approach[::3]:
        world.set_frame_poses(ah.frame_poses(motion.q[k]))
        pen = world.penetration()
        assert pen["object"] <= tol.PENETRATION_MAX and pen["table"] <= tol.PENETRATION_MAX
    assert motion.figures["penetration_approach"] <= tol.PENETRATION_MAX


def test_attach_writes_the_motion_into_the_record(setup, tmp_path):
    ah, obj, _, result = setup
    out = attach_arm_motions(result, ah, obj, ArmMotionSettings(dt=0.1))  # coarse samples: a short test
    path = out.save(tmp_path / "r.json")
    back = SolveResult.load(path)
    tr = back.valid[0].arm["trajectory"]
    assert tr["success"] and len(tr["q"][0]) == 19 and len(tr["t"]) == len(tr["phase"])
    assert back.extra["arm"]["trajectory_joint_names"][:7] == [f"joint{k}" for k in range(1, 8)]
    with pytest.raises(BadInputError, match="no arm joints"):
        plan_arm_motion(ah, obj, result.valid[0].__class__(**{**result.valid[0].__dict__, "arm": None}))


@pytest.mark.slow
def test_show_draws_the_arm_and_animates_the_motion(setup, motion):
    import dataclasses

    import meshcat

    from p2popt.viz import ARM_RGB, GraspViewer, show_result

    class Window:  # meshcat's window without a server: records the commands
        web_url = "http://recording.invalid/static/"

        def __init__(self) -> None:
            self.commands: list[dict] = []

        def send(self, command) -> None:
            self.commands.append(command.lower())

    ah, _, grasp, result = setup
    g = dataclasses.replace(grasp, arm={**grasp.arm, "trajectory": motion.to_dict()})
    window = Window()
    viewer = GraspViewer(meshcat.Visualizer(window=window))
    show_result(dataclasses.replace(result, grasps=(g,)), 0, viewer=viewer, hand=ah.hand, animate=False)
    # the animation show_result adds (at 30 fps), here at 5 fps to keep the test short
    viewer.add_joint_trajectory(motion.t, motion.q, motion.phase, ah.world_T_base, name="robot", fps=5,
                                wrist_frame=ah.hand.wrist_frame)
    drawn = {c["path"] for c in window.commands if c["type"] == "set_object"}
    assert any("/robot/link4/" in p for p in drawn) and any("/robot/right_hand_link/" in p for p in drawn)
    arm_cmd = next(c for c in window.commands if c["type"] == "set_object" and "/robot/link2/" in c["path"])
    c = arm_cmd["object"]["materials"][0]["color"]
    assert abs(((c >> 16) & 255) / 255.0 - ARM_RGB[0]) < 0.01
    (anim,) = [c for c in window.commands if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    flange = {t["name"]: t["keys"] for t in clips["/meshcat/p2popt/robot/link7"]["tracks"]}
    assert len(flange[".position"]) >= 5 * motion.t[-1]
    t_last = (len(flange[".position"]) - 1) / 5.0  # the last animation frame's time
    q_last = np.array([np.interp(t_last, motion.t, motion.q[:, j]) for j in range(19)])
    end = ah.frame_poses(q_last)[ah.robot.frame_id("link7")]
    np.testing.assert_allclose(flange[".position"][-1]["value"], end[:3, 3], atol=1e-6)
    obj = {t["name"]: t["keys"] for t in clips["/meshcat/p2popt/object"]["tracks"]}
    assert obj[".position"][-1]["value"][2] == pytest.approx(0.10, abs=2e-3)  # carried up by the lift
