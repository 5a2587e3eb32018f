"""CasADi kinematics (p2popt.kinematics) against Pinocchio, finite differences and error messages."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import p2popt
from p2popt import robots
from p2popt.errors import BadInputError, FrameNotFoundError, HandError
from p2popt.kinematics import SUPPORTED_JOINT_TYPES, CasadiKinematics

N_CONFIGS = 200
TOL_FK = 1e-10
TOL_J = 1e-9
HANDS_DATA = Path(p2popt.__file__).parent / "hands" / "data"

# A two-branch tree exercising every supported one-dof joint kind: fixed joints (frames), revolute about
# an unaligned axis, prismatic, continuous (cos/sin) about basis and unaligned axes, and three mimic
# joints with multiplier/offset (revolute-X mimicking an unaligned revolute, unaligned prismatic
# mimicking a prismatic, unaligned continuous mimicking a continuous one with a non-integer multiplier).
INLINE_URDF = """<?xml version="1.0"?>
<robot name="kin_test_hand">
  <link name="base_link"/><link name="palm"/>
  <link name="a1_link"/><link name="a2_link"/><link name="a3_link"/><link name="a4_link"/>
  <link name="a5_link"/><link name="a_tip"/>
  <link name="b1_link"/><link name="b2_link"/><link name="b3_link"/><link name="b4_link"/><link name="b_tip"/>
  <joint name="palm_mount" type="fixed">
    <parent link="base_link"/><child link="palm"/><origin xyz="0.01 -0.02 0.05" rpy="0.3 -0.2 0.7"/>
  </joint>
  <joint name="a1" type="revolute">
    <parent link="palm"/><child link="a1_link"/><origin xyz="0.03 0.01 0.02" rpy="0.1 0.2 -0.3"/>
    <axis xyz="0.3 -0.5 0.81"/><limit lower="-1.2" upper="1.4" effort="1" velocity="1"/>
  </joint>
  <joint name="a2" type="prismatic">
    <parent link="a1_link"/><child link="a2_link"/><origin xyz="0.04 0 0" rpy="0 0.4 0"/>
    <axis xyz="0 1 0"/><limit lower="-0.02" upper="0.03" effort="1" velocity="1"/>
  </joint>
  <joint name="a3" type="revolute">
    <parent link="a2_link"/><child link="a3_link"/><origin xyz="0.03 0.005 0" rpy="0 0 0.2"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="a1" multiplier="-1.3" offset="0.2"/>
  </joint>
  <joint name="a4" type="prismatic">
    <parent link="a3_link"/><child link="a4_link"/><origin xyz="0.02 0 0.01" rpy="-0.5 0 0"/>
    <axis xyz="0.6 0 0.8"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
    <mimic joint="a2" multiplier="0.7" offset="-0.01"/>
  </joint>
  <joint name="a5" type="revolute">
    <parent link="a4_link"/><child link="a5_link"/><origin xyz="0.02 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="a_tip_joint" type="fixed">
    <parent link="a5_link"/><child link="a_tip"/><origin xyz="0.015 0.002 -0.001" rpy="0 0 0"/>
  </joint>
  <joint name="b1" type="continuous">
    <parent link="palm"/><child link="b1_link"/><origin xyz="-0.02 0.03 0.01" rpy="0 0 1.0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="b2" type="continuous">
    <parent link="b1_link"/><child link="b2_link"/><origin xyz="0.03 0 0" rpy="0.2 0 0"/>
    <axis xyz="0 0.8 -0.6"/>
    <mimic joint="b1" multiplier="0.5" offset="0.4"/>
  </joint>
  <joint name="b3" type="revolute">
    <parent link="b2_link"/><child link="b3_link"/><origin xyz="0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-0.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="b4" type="continuous">
    <parent link="b3_link"/><child link="b4_link"/><origin xyz="0.01 0.002 0" rpy="0.1 0 0"/>
    <axis xyz="0.48 0.6 0.64"/>
  </joint>
  <joint name="b_tip_joint" type="fixed">
    <parent link="b4_link"/><child link="b_tip"/><origin xyz="0.02 0 0" rpy="0 0.3 0"/>
  </joint>
</robot>
"""

PLANAR_URDF = """<?xml version="1.0"?>
<robot name="planar_test">
  <link name="base_link"/><link name="l1"/><link name="slider_link"/>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="table_slider" type="planar">
    <parent link="l1"/><child link="slider_link"/><axis xyz="0 0 1"/>
  </joint>
</robot>
"""

ERD_ROBOTS = {
    "allegro": "allegro_hand_description/urdf/allegro_right_hand.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
}
OUR_HANDS = {
    "xhand": HANDS_DATA / "xhand" / "xhand_right.urdf",
    "inspire": HANDS_DATA / "inspire" / "inspire_right.urdf",
}


def _urdf_path(name: str, tmp_path: Path) -> Path:
    if name == "inline":
        path = tmp_path / "kin_test_hand.urdf"
        path.write_text(INLINE_URDF)
        return path
    if name in OUR_HANDS:
        path = OUR_HANDS[name]
        if not path.is_file():
            pytest.skip(f"{path.relative_to(HANDS_DATA.parents[1])} is not in the tree yet")
        return path
    try:
        return robots.example_robot_urdf(ERD_ROBOTS[name])
    except HandError as exc:
        pytest.skip(f"example-robot-data unavailable: {exc}")


def _load(name: str, free_flyer: bool, tmp_path: Path) -> pin.Model:
    path = str(_urdf_path(name, tmp_path))
    if free_flyer:
        return pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer(), mimic=True)
    return pin.buildModelFromUrdf(path, mimic=True)


def random_configurations(model: pin.Model, n: int, rng: np.random.Generator) -> np.ndarray:
    """(nq, n) configurations: uniform within position limits (+-pi where unbounded), cos/sin for
    continuous joints, translation in [-1, 1]^3 and a uniform unit xyzw quaternion for a free flyer."""
    Q = np.zeros((model.nq, n))
    for jmodel in model.joints[1:]:
        if jmodel.nq == 0:  # mimic joint: no configuration entry
            continue
        k = jmodel.idx_q
        if jmodel.shortname() == "JointModelFreeFlyer":
            Q[k : k + 3] = rng.uniform(-1.0, 1.0, (3, n))
            quat = rng.normal(size=(4, n))
            Q[k + 3 : k + 7] = quat / np.linalg.norm(quat, axis=0)
        elif jmodel.nq == 2:
            theta = rng.uniform(-np.pi, np.pi, n)
            Q[k], Q[k + 1] = np.cos(theta), np.sin(theta)
        else:
            lo, hi = model.lowerPositionLimit[k], model.upperPositionLimit[k]
            lo = lo if np.isfinite(lo) and lo > -1e3 else -np.pi
            hi = hi if np.isfinite(hi) and hi < 1e3 else np.pi
            Q[k] = rng.uniform(lo, hi, n)
    return Q


def _tip_frames(model: pin.Model) -> list[int]:
    """The last frame on every leaf joint plus one frame in the middle of the list."""
    leaves = [j for j in range(1, model.njoints) if len(model.children[j]) == 0]
    tips = [max(f for f in range(model.nframes) if model.frames[f].parentJoint == j) for j in leaves]
    return sorted({*tips, model.nframes // 2})


def _unstack(mat: ca.DM, rows: int, cols: int, n: int) -> np.ndarray:
    """Split the horizontal concatenation of n (rows, cols) blocks of a mapped output into (n, rows, cols)."""
    return np.asarray(mat).reshape(rows, n, cols).transpose(1, 0, 2)


MODELS = ["inline", "xhand", "inspire", "allegro", "xarm7"]


@pytest.mark.slow
@pytest.mark.parametrize("free_flyer", [False, True], ids=["fixed", "freeflyer"])
@pytest.mark.parametrize("name", MODELS)
def test_matches_pinocchio(name: str, free_flyer: bool, tmp_path: Path) -> None:
    model = _load(name, free_flyer, tmp_path)
    kin = CasadiKinematics(model)
    assert (kin.nq, kin.nv) == (model.nq, model.nv)
    rng = np.random.default_rng(20240611 + 7 * MODELS.index(name) + free_flyer)
    Q = random_configurations(model, N_CONFIGS, rng)

    frames = list(range(model.nframes))
    fk = kin.functions(frames).map(N_CONFIGS)(Q)
    tips = _tip_frames(model)
    jac = kin.jacobian_function(tips).map(N_CONFIGS)(Q)
    jac = [jac] if len(tips) == 1 else jac

    R_ca = [_unstack(fk[2 * f], 3, 3, N_CONFIGS) for f in frames]
    p_ca = [np.asarray(fk[2 * f + 1]).T for f in frames]
    J_ca = [_unstack(J, 6, model.nv, N_CONFIGS) for J in jac]

    data = model.createData()
    err_R = err_p = err_J = 0.0
    for k in range(N_CONFIGS):
        q = Q[:, k]
        pin.framesForwardKinematics(model, data, q)
        for f in frames:
            err_R = max(err_R, np.abs(R_ca[f][k] - data.oMf[f].rotation).max())
            err_p = max(err_p, np.abs(p_ca[f][k] - data.oMf[f].translation).max())
        for t, f in enumerate(tips):
            J_pin = pin.computeFrameJacobian(model, data, q, f, pin.LOCAL_WORLD_ALIGNED).reshape(6, model.nv)
            err_J = max(err_J, np.abs(J_ca[t][k] - J_pin).max())
    assert err_R < TOL_FK, f"rotation error {err_R:.3g}"
    assert err_p < TOL_FK, f"position error {err_p:.3g} m"
    assert err_J < TOL_J, f"Jacobian error {err_J:.3g}"


def test_mimic_multiplier_and_offset(tmp_path: Path) -> None:
    """Mimic semantics checked independently of Pinocchio's mimic support: the mimic model at q must
    equal the model without mimic joints at q with a3 = -1.3 a1 + 0.2, a4 = 0.7 a2 - 0.01 and
    angle(b2) = 0.5 angle(b1) + 0.4."""
    model = _load("inline", False, tmp_path)
    kinds = [j.shortname() for j in model.joints]
    assert kinds.count("JointModelMimic") == 3
    assert {
        "JointModelRevoluteUnaligned",
        "JointModelPY",
        "JointModelRUBZ",
        "JointModelRevoluteUnboundedUnaligned",
    } <= set(kinds)
    kin = CasadiKinematics(model)
    assert (kin.nq, kin.nv) == (8, 6)  # a1, a2, a5, b1 (cos, sin), b3, b4 (cos, sin)

    full = pin.buildModelFromUrdf(str(tmp_path / "kin_test_hand.urdf"))  # every joint independent
    assert full.nq == 12

    def iq(m: pin.Model, name: str) -> int:
        return m.joints[m.getJointId(name)].idx_q

    frames = ["a_tip", "b_tip", "a4_link", "b2_link"]
    fk = kin.functions(frames)
    data = full.createData()
    for q in random_configurations(model, 20, np.random.default_rng(4)).T:
        q_full = np.zeros(full.nq)
        for name in ("a1", "a2", "a5", "b3"):
            q_full[iq(full, name)] = q[iq(model, name)]
        for name in ("b1", "b4"):
            q_full[iq(full, name) : iq(full, name) + 2] = q[iq(model, name) : iq(model, name) + 2]
        k_b1 = iq(model, "b1")
        q_full[iq(full, "a3")] = -1.3 * q[iq(model, "a1")] + 0.2
        q_full[iq(full, "a4")] = 0.7 * q[iq(model, "a2")] - 0.01
        theta_b2 = 0.5 * np.arctan2(q[k_b1 + 1], q[k_b1]) + 0.4
        q_full[iq(full, "b2") : iq(full, "b2") + 2] = np.cos(theta_b2), np.sin(theta_b2)
        pin.framesForwardKinematics(full, data, q_full)
        out = fk(q)
        for t, name in enumerate(frames):
            oMf = data.oMf[full.getFrameId(name)]
            np.testing.assert_allclose(np.asarray(out[2 * t]), oMf.rotation, atol=1e-12)
            np.testing.assert_allclose(np.asarray(out[2 * t + 1]).ravel(), oMf.translation, atol=1e-12)


@pytest.mark.slow
def test_jacobian_linear_part_is_position_derivative() -> None:
    """Revolute chain, fixed base (q = v): J_lin = dp/dq (symbolic and central differences), and the
    angular part satisfies dR/dq_i R^T = [J_ang[:, i]]x (central differences)."""
    try:
        model = pin.buildModelFromUrdf(str(robots.example_robot_urdf(ERD_ROBOTS["xarm7"])))
    except HandError as exc:
        pytest.skip(f"example-robot-data unavailable: {exc}")
    kin = CasadiKinematics(model)
    frame = "link_eef"
    q = ca.SX.sym("q", kin.nq)
    R, p = kin.frame_placement(frame, q)
    J = kin.frame_jacobian(frame, q)
    check = ca.Function("check", [q], [ca.jacobian(p, q) - J[:3, :]])
    fk = kin.functions([frame])
    jf = kin.jacobian_function([frame])
    rng = np.random.default_rng(11)
    h = 1e-6
    for q0 in random_configurations(model, 20, rng).T:
        assert np.abs(np.asarray(check(q0))).max() < 1e-12
        J0 = np.asarray(jf(q0))
        for i in range(kin.nq):
            dq = np.zeros(kin.nq)
            dq[i] = h
            Rp, pp = (np.asarray(x) for x in fk(q0 + dq))
            Rm, pm = (np.asarray(x) for x in fk(q0 - dq))
            np.testing.assert_allclose(((pp - pm) / (2 * h)).ravel(), J0[:3, i], atol=1e-8)
            R0 = np.asarray(fk(q0)[0])
            W = (Rp - Rm) / (2 * h) @ R0.T
            omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
            np.testing.assert_allclose(omega, J0[3:, i], atol=1e-8)


def test_point_motion_is_the_derivative_of_every_point_on_the_frame(tmp_path: Path) -> None:
    """``point_motion``'s columns: ``dx/dq_i = sum (lin + ang x x)`` for points fixed on a frame moved by
    revolute and prismatic joints and their mimics (a3 mimics a1, a4 mimics a2): central differences of
    the placement, three points per frame; the continuous branch's entries are refused."""
    model = _load("inline", False, tmp_path)
    kin = CasadiKinematics(model)
    q = ca.SX.sym("q", kin.nq)
    idx = [model.joints[model.getJointId(n)].idx_q for n in ("a1", "a2", "a5")]
    for frame in ("a_tip", "a4_link", "a2_link"):
        cols = kin.point_motion(frame, q, idx)
        assert {i for i, _, _ in cols} <= set(idx)
        motion = ca.Function("m", [q], [ca.horzcat(*[c[1] for c in cols]),
                                        ca.horzcat(*[c[2] if c[2] is not None else ca.DM.zeros(3) for c in cols])])
        fk = kin.functions([frame])
        rng = np.random.default_rng(3)
        h = 1e-6
        for q0 in random_configurations(model, 5, rng).T:
            L, W = (np.asarray(a) for a in motion(q0))
            R0, p0 = (np.asarray(a) for a in fk(q0))
            for v in rng.normal(scale=0.02, size=(3, 3)):
                x0 = R0 @ v + p0.ravel()
                for i in idx:
                    dq = np.zeros(kin.nq)
                    dq[i] = h
                    Rp, pp = (np.asarray(a) for a in fk(q0 + dq))
                    Rm, pm = (np.asarray(a) for a in fk(q0 - dq))
                    fd = ((Rp - Rm) @ v + (pp - pm).ravel()) / (2 * h)
                    mine = sum(L[:, k] + np.cross(W[:, k], x0) for k, c in enumerate(cols) if c[0] == i)
                    np.testing.assert_allclose(mine if cols else 0.0, fd, atol=1e-8)
    b1 = model.joints[model.getJointId("b1")].idx_q
    with pytest.raises(HandError, match="revolute or prismatic"):
        kin.point_motion("b_tip", q, [b1])
    assert kin.point_motion("a_tip", q, [b1]) == []  # an entry that does not move the frame


def test_mx_and_sx_agree(tmp_path: Path) -> None:
    model = _load("inline", True, tmp_path)
    kin = CasadiKinematics(model)
    q_mx = ca.MX.sym("q", kin.nq)
    R_mx, p_mx = kin.frame_placement("a_tip", q_mx)
    J_mx = kin.frame_jacobian("b_tip", q_mx)
    assert isinstance(R_mx, ca.MX) and isinstance(J_mx, ca.MX)
    f_mx = ca.Function("f_mx", [q_mx], [R_mx, p_mx, J_mx])
    f_sx_fk = kin.functions(["a_tip"])
    f_sx_j = kin.jacobian_function(["b_tip"])
    for q0 in random_configurations(model, 5, np.random.default_rng(5)).T:
        R1, p1, J1 = f_mx(q0)
        R2, p2 = f_sx_fk(q0)
        np.testing.assert_allclose(np.asarray(R1), np.asarray(R2), atol=1e-14)
        np.testing.assert_allclose(np.asarray(p1), np.asarray(p2), atol=1e-14)
        np.testing.assert_allclose(np.asarray(J1), np.asarray(f_sx_j(q0)), atol=1e-14)


def test_numeric_q_and_joint_placements(tmp_path: Path) -> None:
    model = _load("inline", False, tmp_path)
    kin = CasadiKinematics(model)
    q0 = random_configurations(model, 1, np.random.default_rng(9))[:, 0]
    data = model.createData()
    pin.forwardKinematics(model, data, q0)
    oMi = kin.joint_placements(q0)  # numeric q: evaluated right away
    assert len(oMi) == model.njoints
    for i, (R, p) in enumerate(oMi):
        np.testing.assert_allclose(np.asarray(R), data.oMi[i].rotation, atol=1e-12)
        np.testing.assert_allclose(np.asarray(p).ravel(), data.oMi[i].translation, atol=1e-12)
    # row vector accepted; wrong size rejected with the expected size in the message
    R_row, _ = kin.frame_placement("a_tip", q0.reshape(1, -1))
    R_col, _ = kin.frame_placement("a_tip", q0)
    np.testing.assert_array_equal(np.asarray(R_row), np.asarray(R_col))
    with pytest.raises(BadInputError, match="nq = 8"):
        kin.frame_placement("a_tip", np.zeros(9))


def test_walk_is_shared_for_the_same_q(tmp_path: Path) -> None:
    kin = CasadiKinematics(_load("inline", False, tmp_path))
    q = ca.SX.sym("q", kin.nq)
    oMi_1 = kin.joint_placements(q)
    oMi_2 = kin.joint_placements(q)
    assert all(a[0] is b[0] for a, b in zip(oMi_1, oMi_2, strict=True))
    other = ca.SX.sym("q2", kin.nq)
    oMi_3 = kin.joint_placements(other)
    assert not ca.depends_on(ca.vec(oMi_3[-1][0]), q)
    assert ca.depends_on(ca.vec(oMi_3[-1][0]), other)


def test_unknown_frame_lists_valid_names(tmp_path: Path) -> None:
    kin = CasadiKinematics(_load("inline", False, tmp_path))
    with pytest.raises(FrameNotFoundError) as info:
        kin.frame_placement("thumb_tip", ca.SX.sym("q", kin.nq))
    message = str(info.value)
    assert "thumb_tip" in message and "a_tip" in message and "palm_mount" in message
    with pytest.raises(FrameNotFoundError, match="a_tip"):
        kin.functions(["a_tip", "nope"])
    with pytest.raises(FrameNotFoundError, match="#999"):
        kin.frame_jacobian(999, ca.SX.sym("q", kin.nq))
    assert kin.frame_id("a_tip") == kin.model.getFrameId("a_tip")


def test_unsupported_joint_from_urdf(tmp_path: Path) -> None:
    path = tmp_path / "planar.urdf"
    path.write_text(PLANAR_URDF)
    model = pin.buildModelFromUrdf(str(path))
    assert "JointModelPlanar" in [j.shortname() for j in model.joints]
    with pytest.raises(HandError) as info:
        CasadiKinematics(model)
    message = str(info.value)
    assert "'table_slider'" in message and "JointModelPlanar" in message
    for supported in SUPPORTED_JOINT_TYPES:
        assert supported in message


def test_unsupported_spherical_joint() -> None:
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "wrist_yaw")
    model.addJoint(j1, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(HandError, match=r"'ball'.*JointModelSpherical.*supported joint types.*JointModelRX"):
        CasadiKinematics(model)


def test_example_robot_data_lookup(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    try:
        share = robots.example_robot_data_share()
    except HandError as exc:
        pytest.skip(f"example-robot-data unavailable: {exc}")
    assert (share / "example-robot-data" / "robots" / "allegro_hand_description").is_dir()
    assert robots.example_robot_urdf(ERD_ROBOTS["allegro"]).is_file()
    with pytest.raises(HandError, match="allegro_hand_description"):
        robots.example_robot_urdf("no_such_description/urdf/robot.urdf")
    monkeypatch.setattr(robots, "_candidate_shares", lambda: iter([tmp_path]))
    with pytest.raises(HandError, match="pip install example-robot-data"):
        robots.example_robot_data_share()
