"""Arms: the xArm7 URDF against the published facts, the hand mount, CasADi vs Pinocchio, IK, loading."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from p2popt.arms import base_pose, load_arm, mount_hand, pose_from_xyz_rpy
from p2popt.errors import BadInputError, FrameNotFoundError
from p2popt.hands import load_hand

# The facts table, typed in independently of the URDF: (body, position in parent, quaternion wxyz
# as listed (unnormalised), joint range); every joint turns about its own frame's z.
FACTS = [
    ("link1", (0, 0, 0.267), (1, 0, 0, 0), (-6.28319, 6.28319)),
    ("link2", (0, 0, 0), (1, -1, 0, 0), (-2.059, 2.0944)),
    ("link3", (0, -0.293, 0), (1, 1, 0, 0), (-6.28319, 6.28319)),
    ("link4", (0.0525, 0, 0), (1, 1, 0, 0), (-0.19198, 3.927)),
    ("link5", (0.0775, -0.3425, 0), (1, 1, 0, 0), (-6.28319, 6.28319)),
    ("link6", (0, 0, 0), (1, 1, 0, 0), (-1.69297, 3.14159)),
    ("link7", (0.076, 0.097, 0), (1, -1, 0, 0), (-6.28319, 6.28319)),
]


def _quat_matrix(wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(wxyz, float) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _facts_fk(q: np.ndarray) -> dict[str, np.ndarray]:
    """World poses of link1..link7 from the facts table (base at the origin)."""
    T = np.eye(4)
    out = {}
    for (body, pos, quat, _), qi in zip(FACTS, q, strict=True):
        A = np.eye(4)
        A[:3, :3], A[:3, 3] = _quat_matrix(quat), pos
        c, s = np.cos(qi), np.sin(qi)
        Rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        T = T @ A @ Rz
        out[body] = T
    return out


@pytest.fixture(scope="module")
def arm():
    return load_arm("xarm7")


@pytest.fixture(scope="module")
def mounted(arm):
    mount = pose_from_xyz_rpy((0.01, -0.02, 0.03), (0.1, -0.2, 0.3))
    return mount_hand(arm, load_hand("xhand"), base_pose(-0.45, 0.1, 0.0, 0.4), mount)


def _random_q(model: pin.Model, rng: np.random.Generator) -> np.ndarray:
    lo = np.maximum(model.lowerPositionLimit, -np.pi)
    hi = np.minimum(model.upperPositionLimit, np.pi)
    return rng.uniform(lo, hi)


def test_xarm7_urdf_matches_the_facts_table(arm):
    assert arm.joint_names == tuple(f"joint{k}" for k in range(1, 8))
    lo, hi = np.array([f[3] for f in FACTS]).T
    np.testing.assert_allclose(arm.lower, lo, atol=1e-12)
    np.testing.assert_allclose(arm.upper, hi, atol=1e-12)
    np.testing.assert_allclose(arm.velocity_limit, np.pi, atol=1e-5)
    rng = np.random.default_rng(3)
    worst_p = worst_r = 0.0
    for _ in range(50):
        q = rng.uniform(lo, hi)
        ref = _facts_fk(q)
        poses = arm.frame_poses(q)
        for body, T in ref.items():
            M = poses[arm.frame_id(body)]
            worst_p = max(worst_p, float(np.max(np.abs(M[:3, 3] - T[:3, 3]))))
            worst_r = max(worst_r, float(np.max(np.abs(M[:3, :3] - T[:3, :3]))))
    assert worst_p < 1e-9 and worst_r < 1e-9, (worst_p, worst_r)
    # the published home posture puts the flange 0.4 m out and 0.4 m up, pointing down
    T = arm.flange_pose(arm.home)
    np.testing.assert_allclose(T[:3, 3], [0.3999, 0.0, 0.3998], atol=2e-4)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-3)


def test_capsules_and_servos(arm):
    assert [s.kind for s in arm.shapes] == ["capsule"] * 8
    assert all(0.04 <= s.size[0] <= 0.05 for s in arm.shapes)  # tubes 80-100 mm across
    np.testing.assert_allclose(arm.servos.kp, [1500, 1500, 1000, 1000, 1000, 800, 800])
    np.testing.assert_allclose(arm.servos.force_limit, [50, 50, 30, 30, 30, 20, 20])
    np.testing.assert_allclose(arm.servos.armature, 0.1)
    # the base capsule stands clear of the table it is bolted to
    poses = arm.frame_poses(arm.home)
    low = np.inf
    for s in arm.shapes:
        T = poses[s.frame_id] @ s.link_T_shape
        low = min(low, float(np.min(s.vertices @ T[2, :3] + T[2, 3])))
    assert low > 0.0


def test_servos_are_the_hands_actuator_record_and_an_unlimited_one_stays_json(arm, root, tmp_path):
    from dataclasses import replace

    from p2popt.hands.model import Actuators
    from p2popt.results import SolveResult

    assert type(arm.servos) is Actuators
    limit = arm.servos.force_limit.copy()
    limit[-1] = np.inf  # an unlimited servo on the last joint
    free = replace(arm, servos=replace(arm.servos, force_limit=limit))
    doc = json.loads(json.dumps(free.describe(), allow_nan=False))  # strict JSON: no "Infinity"
    assert doc["servos"]["force_limit"] == [50, 50, 30, 30, 30, 20, None]
    assert doc["servos"]["kp"] == arm.servos.kp.tolist() and doc["servos"]["source"] == arm.servos.source
    # an arm result carrying those servos round-trips through the result JSON
    result = SolveResult.load(root / "tests" / "data" / "xarm7_cube_result.json")
    arm_block = {**result.extra["arm"], "servos": free.servos.to_dict()}
    back = SolveResult.load(replace(result, extra={**result.extra, "arm": arm_block}).save(tmp_path / "r.json"))
    assert back.extra["arm"]["servos"] == doc["servos"]
    assert back.extra["arm"]["name"] == "xarm7" and len(back.grasps) == len(result.grasps)


def test_mounted_model_is_one_19_dof_model_with_the_mount(mounted):
    ah = mounted
    assert ah.nq == 19 and ah.robot.nq_fingers == 19 and ah.robot.arm_q_indices == tuple(range(7))
    assert ah.joint_names == ah.robot.joint_names
    m, d = ah.model, ah.model.createData()
    fl, wr = m.getFrameId(ah.arm.flange_link), m.getFrameId(ah.hand.wrist_frame)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = _random_q(m, rng)
        pin.framesForwardKinematics(m, d, q)
        flange_T_wrist = np.linalg.inv(d.oMf[fl].homogeneous) @ d.oMf[wr].homogeneous
        np.testing.assert_allclose(flange_T_wrist, ah.mount, atol=1e-12)
        # the free-flyer view at the base agrees, and the hand's own model agrees at that wrist pose
        q_arm, q_hand = ah.split(q)
        frames = ah.frame_poses(q)
        W = ah.wrist_pose(q_arm)
        np.testing.assert_allclose(frames[ah.robot.frame_id(ah.hand.wrist_frame)], W, atol=1e-12)
        hf = ah.hand.frame_poses(W, q_hand)
        for f in ah.hand.fingers.values():
            np.testing.assert_allclose(frames[ah.robot.fingers[f.name].tip_frame_id], hf[f.tip_frame_id], atol=1e-12)
        np.testing.assert_allclose(ah.world_T_base @ d.oMf[wr].homogeneous, W, atol=1e-12)


def test_casadi_kinematics_of_the_mounted_model_match_pinocchio(mounted):
    ah = mounted
    kin = ah.kinematics
    frames = [ah.arm.flange_link, ah.hand.wrist_frame, ah.hand.thumb.tip_link, ah.hand.index.tip_link]
    fk = kin.functions(frames)
    jac = kin.jacobian_function(frames)
    m, d = ah.model, ah.model.createData()
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = _random_q(m, rng)
        pin.framesForwardKinematics(m, d, q)
        pin.computeJointJacobians(m, d, q)
        out = fk(q)
        Js = jac(q)
        Js = Js if isinstance(Js, (list, tuple)) else [Js]
        for k, name in enumerate(frames):
            fid = m.getFrameId(name)
            np.testing.assert_allclose(np.asarray(out[2 * k]), d.oMf[fid].rotation, atol=1e-12)
            np.testing.assert_allclose(np.asarray(out[2 * k + 1]).ravel(), d.oMf[fid].translation, atol=1e-12)
            J = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
            np.testing.assert_allclose(np.asarray(Js[k]), J, atol=1e-12)


def test_ik_reaches_a_pose_of_its_own_arm(mounted):
    ah = mounted
    rng = np.random.default_rng(5)
    q_true = np.clip(ah.arm.home + rng.normal(0, 0.3, 7), ah.arm.lower, ah.arm.upper)
    q, pe, re = ah.ik(ah.wrist_pose(q_true))
    assert pe < 1e-6 and re < 1e-6
    np.testing.assert_allclose(ah.wrist_pose(q), ah.wrist_pose(q_true), atol=1e-6)
    assert np.all(q >= ah.arm.lower) and np.all(q <= ah.arm.upper)


def test_reach_reason(mounted):
    ah = mounted
    near = ah.arm.reach_point(ah.world_T_base) + np.array([0.5, 0.0, -0.25])
    assert ah.unreachable(near[None]) == ""
    far = ah.world_T_base[:3, 3] + np.array([1.2, 0.0, 0.01])
    msg = ah.unreachable(far[None])
    assert "out of reach" in msg and "0.70 m" in msg


def test_bad_arms_are_one_line_errors(tmp_path, arm):
    with pytest.raises(BadInputError, match="valid: xarm7"):
        load_arm("ur5")
    cfg = (arm.urdf_path.parent / "xarm7.yaml").read_text().replace("flange_link: link7", "flange_link: link9")
    cfg = cfg.replace("urdf: xarm7.urdf", f"urdf: {arm.urdf_path}")
    p = tmp_path / "bad.yaml"
    p.write_text(cfg)
    with pytest.raises(FrameNotFoundError, match="link7"):
        load_arm(p)
    with pytest.raises(BadInputError, match="rigid"):
        mount_hand(arm, load_hand("xhand"), np.ones((4, 4)))
