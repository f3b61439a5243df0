"""Robot loader: forward kinematics against standard DH, Jacobians, limits, reduction, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError, InputTypeError
from uvsopt.sim.robot import (
    CAMERA_FRAME,
    MODELS_DIR,
    Robot,
    RobotSpec,
    example_robot_data_dir,
    resolve_urdf,
)

DEG = np.pi / 180

# Published parameters, typed here independently of the URDFs: (a, alpha, d) per joint.
# Barrett WAM Arm User's Manual D1001 AH.00, Table 4 (4-DOF), tool d = 0.35; Table 6 limits.
WAM_DH = [(0.0, -np.pi / 2, 0.0), (0.0, np.pi / 2, 0.0), (0.045, -np.pi / 2, 0.55),
          (-0.045, np.pi / 2, 0.0)]
WAM_TOOL_D = 0.35
WAM_LIMITS = [(-2.6, 2.6), (-2.0, 2.0), (-2.8, 2.8), (-0.9, 3.1)]
# Corke's Robotics Toolbox mdl_puma560 (standard DH) and its qlim.
PUMA_DH = [(0.0, np.pi / 2, 0.0), (0.4318, 0.0, 0.0), (0.0203, -np.pi / 2, 0.15005),
           (0.0, np.pi / 2, 0.4318), (0.0, -np.pi / 2, 0.0), (0.0, 0.0, 0.0)]
PUMA_LIMITS_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]


def dh(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st_, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([
        [ct, -st_ * ca, st_ * sa, a * ct],
        [st_, ct * ca, -ct * sa, a * st_],
        [0.0, sa, ca, d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def dh_frames(table: list[tuple[float, float, float]], q: np.ndarray) -> list[np.ndarray]:
    """World poses of DH frames 1..n."""
    T, out = np.eye(4), []
    for (a, alpha, d), theta in zip(table, q, strict=True):
        T = T @ dh(a, alpha, d, theta)
        out.append(T)
    return out


def rot_z(angle: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def random_q(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(robot.lower, robot.upper)


@pytest.fixture(scope="module")
def wam() -> Robot:
    return Robot.load("wam4")


@pytest.fixture(scope="module")
def puma() -> Robot:
    return Robot.load("puma560")


@pytest.fixture(scope="module")
def ur5() -> Robot:
    return Robot.load("ur5")


# --------------------------------------------------------------------------- known answers


def test_wam_zero_pose_is_the_vertical_arm(wam):
    # at q = 0 the 4-DOF WAM stands straight up: 0.55 m upper arm + 0.35 m forearm
    T = wam.frame_pose(np.zeros(4), "wam_tool")
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 0.9], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


def test_puma_zero_pose_matches_corke(puma):
    # Corke's p560.fkine(qz): identity rotation at (a2 + a3, -d3, d4)
    T = puma.frame_pose(np.zeros(6), "puma_tool")
    np.testing.assert_allclose(T[:3, 3], [0.4521, -0.15005, 0.4318], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
    "robot_name, table, prefix, tool_d",
    [("wam", WAM_DH, "wam", WAM_TOOL_D), ("puma", PUMA_DH, "puma", 0.0)],
)
def test_forward_kinematics_matches_standard_dh(request, robot_name, table, prefix, tool_d):
    robot = request.getfixturevalue(robot_name)
    rng = np.random.default_rng(7)
    n = len(table)
    configs = [np.zeros(n), robot.neutral(), robot.lower.copy(), robot.upper.copy()]
    configs += [random_q(robot, rng) for _ in range(25)]
    for q in configs:
        frames = dh_frames(table, q)
        tool = frames[-1] @ dh(0.0, 0.0, tool_d, 0.0)
        np.testing.assert_allclose(robot.frame_pose(q, f"{prefix}_tool"), tool, atol=1e-12)
        # the camera: same origin, optical axis = tool z, turned -90 deg about it
        np.testing.assert_allclose(robot.frame_pose(q, CAMERA_FRAME), tool @ rot_z(-np.pi / 2),
                                   atol=1e-12)
        # every link frame: DH frame i = link_i * Tz(d_i) Tx(a_i) Rx(alpha_i)
        for i, ((a, alpha, d), T_dh) in enumerate(zip(table, frames, strict=True), start=1):
            link = robot.frame_pose(q, f"{prefix}_link{i}")
            np.testing.assert_allclose(link @ dh(a, alpha, d, 0.0), T_dh, atol=1e-12)


def test_camera_looks_along_the_forearm(wam):
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = random_q(wam, rng)
        link4 = wam.frame_pose(q, "wam_link4")  # on the elbow axis
        forearm_start = link4[:3, 3] - 0.045 * link4[:3, 0]  # DH frame 4: a4 = -0.045 along x
        cam = wam.frame_pose(q, CAMERA_FRAME)
        forearm = cam[:3, 3] - forearm_start
        np.testing.assert_allclose(np.linalg.norm(forearm), 0.35, atol=1e-12)
        np.testing.assert_allclose(cam[:3, 2], forearm / 0.35, atol=1e-12)


def test_neutral_is_inside_the_limits_and_looks_forward(wam, puma, ur5):
    for robot in (wam, puma, ur5):
        q = robot.neutral()
        assert q.shape == (robot.n_joints,)
        assert robot.within_limits(q)
    for robot in (wam, puma):
        cam = robot.frame_pose(robot.neutral(), CAMERA_FRAME)
        assert cam[0, 2] > 0.5  # optical axis towards +x, the workspace in front of the base
        assert cam[2, 1] < -0.5  # image y points down in the world: an upright image


# --------------------------------------------------------------------------- Jacobians


def local_twist_fd(robot: Robot, q: np.ndarray, frame: str, h: float = 1e-6) -> np.ndarray:
    """[v; w] in the frame's own axes from central differences of frame_pose."""
    T = robot.frame_pose(q, frame)
    R = T[:3, :3]
    J = np.empty((6, len(q)))
    for j in range(len(q)):
        e = np.zeros(len(q))
        e[j] = h
        dT = (robot.frame_pose(q + e, frame) - robot.frame_pose(q - e, frame)) / (2 * h)
        J[:3, j] = R.T @ dT[:3, 3]
        W = R.T @ dT[:3, :3]  # skew-symmetric to first order
        J[3:, j] = [W[2, 1], W[0, 2], W[1, 0]]
    return J


@pytest.mark.parametrize(
    "robot_name, frames",
    [
        ("wam", [CAMERA_FRAME, "wam_link3", "wam_tool"]),
        ("puma", [CAMERA_FRAME, "puma_link4"]),
        ("ur5", [CAMERA_FRAME, "wrist_2_link"]),
    ],
)
def test_frame_jacobian_matches_finite_differences(request, robot_name, frames):
    robot = request.getfixturevalue(robot_name)
    rng = np.random.default_rng(11)
    for _ in range(5):
        # stay clear of the limits so q +- h is valid
        q = rng.uniform(robot.lower + 0.01, robot.upper - 0.01)
        for frame in frames:
            J = robot.frame_jacobian(q, frame)
            assert J.shape == (6, robot.n_joints)
            np.testing.assert_allclose(J, local_twist_fd(robot, q, frame), atol=1e-7)


def test_wam_jacobian_at_zero_by_hand(wam):
    # vertical arm, tool 0.9 m above the shoulder, tool axes = world axes: J1 spins about z
    # (no tool velocity); J2 (about world y at the shoulder) moves the tool along +x by 0.9
    J = wam.frame_jacobian(np.zeros(4), "wam_tool")
    np.testing.assert_allclose(J[:, 0], [0, 0, 0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(J[:, 1], [0.9, 0, 0, 0, 1, 0], atol=1e-12)


# --------------------------------------------------------------------------- limits


def test_joint_limits_are_the_published_values(wam, puma):
    assert wam.joint_names == ["wam_j1", "wam_j2", "wam_j3", "wam_j4"]
    np.testing.assert_allclose(np.c_[wam.lower, wam.upper], WAM_LIMITS, atol=1e-12)
    assert puma.joint_names == [f"puma_j{i}" for i in range(1, 7)]
    np.testing.assert_allclose(np.c_[puma.lower, puma.upper],
                               np.array(PUMA_LIMITS_DEG) * DEG, atol=1e-9)


def test_limits_are_read_only(wam):
    with pytest.raises(ValueError):
        wam.lower[0] = 0.0


def test_within_limits_and_clip_known_answers(wam):
    q = np.array([3.0, -2.5, 0.0, -1.0])
    np.testing.assert_allclose(wam.clip(q), [2.6, -2.0, 0.0, -0.9])
    np.testing.assert_allclose(wam.clip(q, margin=0.1), [2.5, -1.9, 0.0, -0.8])
    assert not wam.within_limits(q)
    assert wam.within_limits(wam.lower)
    assert not wam.within_limits(wam.lower, margin=0.01)
    assert wam.within_limits(wam.lower + 0.01, margin=0.01)


# hypothesis does not mix with function-scoped fixtures; loading the WAM takes milliseconds
_WAM_FOR_PROPERTIES = Robot.load("wam4")


@settings(max_examples=50, deadline=None)
@given(
    q=st.lists(st.floats(-8, 8, allow_nan=False), min_size=4, max_size=4),
    margin=st.floats(0.0, 0.5),
)
def test_clip_lands_within_limits_and_is_idempotent(q, margin):
    robot = _WAM_FOR_PROPERTIES
    clipped = robot.clip(q, margin)
    assert robot.within_limits(clipped, margin)
    np.testing.assert_array_equal(robot.clip(clipped, margin), clipped)
    if robot.within_limits(q, margin):
        np.testing.assert_array_equal(clipped, q)


# --------------------------------------------------------------------------- other robots


def test_ur5_loads_through_the_same_loader(ur5):
    assert ur5.name == "ur5"
    assert ur5.n_joints == ur5.model.nq == ur5.model.nv == 6
    assert ur5.joint_names[0] == "shoulder_pan_joint"
    assert np.all(np.isfinite(ur5.lower)) and np.all(np.isfinite(ur5.upper))
    assert ur5.visual_model is not None and ur5.visual_model.ngeoms > 0
    q = ur5.neutral()
    np.testing.assert_allclose(ur5.frame_pose(q, CAMERA_FRAME), ur5.frame_pose(q, "tool0"))
    urdf, dirs = resolve_urdf("ur5")
    assert urdf.name == "ur5_robot.urdf" and urdf.is_file()
    assert dirs == [example_robot_data_dir()]
    assert (example_robot_data_dir() / "example-robot-data" / "robots").is_dir()


def test_shipped_models_resolve_into_the_models_folder():
    for name in ("wam4", "puma560"):
        urdf, dirs = resolve_urdf(name)
        assert urdf == MODELS_DIR / f"{name}.urdf" and urdf.is_file()
        assert dirs == [MODELS_DIR]


def test_a_urdf_path_loads_and_is_named_by_its_stem(tmp_path):
    path = tmp_path / "slider.urdf"
    path.write_text(
        '<robot name="slider"><link name="base"/><link name="cart"/>'
        '<joint name="rail" type="prismatic"><parent link="base"/><child link="cart"/>'
        '<axis xyz="1 0 0"/><limit lower="-0.5" upper="1.5" effort="1" velocity="1"/></joint>'
        "</robot>"
    )
    robot = Robot.load(str(path))
    assert robot.name == "slider" and robot.n_joints == 1
    np.testing.assert_allclose(robot.neutral(), [0.5])  # mid-range for unknown joints
    np.testing.assert_allclose(robot.frame_pose([0.25], "cart")[:3, 3], [0.25, 0, 0])


# --------------------------------------------------------------------------- locked joints


def test_reduced_wam_matches_the_full_model_with_q3_fixed(wam):
    q3 = 0.4
    wam3 = Robot.load("wam4", locked_joints={"wam_j3": q3})
    assert wam3.n_joints == 3
    assert wam3.joint_names == ["wam_j1", "wam_j2", "wam_j4"]
    np.testing.assert_allclose(wam3.lower, [-2.6, -2.0, -0.9])
    np.testing.assert_allclose(wam3.upper, [2.6, 2.0, 3.1])
    assert wam3.visual_model.ngeoms == wam.visual_model.ngeoms
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = random_q(wam3, rng)
        full = np.array([q[0], q[1], q3, q[2]])
        for frame in (CAMERA_FRAME, "wam_link4"):
            np.testing.assert_allclose(wam3.frame_pose(q, frame), wam.frame_pose(full, frame),
                                       atol=1e-12)
        np.testing.assert_allclose(wam3.frame_jacobian(q, CAMERA_FRAME),
                                   wam.frame_jacobian(full, CAMERA_FRAME)[:, [0, 1, 3]],
                                   atol=1e-12)


def test_robot_spec_loads_with_its_name_and_owns_its_locked_joints():
    locked = {"wam_j3": 0.0}
    spec = RobotSpec(name="wam3", urdf="wam4", locked_joints=locked)
    locked["wam_j1"] = 1.0
    assert spec.locked_joints == {"wam_j3": 0.0}
    robot = Robot.from_spec(spec)
    assert robot.name == "wam3" and robot.n_joints == 3
    assert RobotSpec("wam4", "wam4").locked_joints == {}


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "call, error, match",
    [
        (lambda r: r.frame_pose(np.zeros(3), CAMERA_FRAME), InputError,
         r"q must have shape \(4,\), got shape \(3,\)"),
        (lambda r: r.frame_jacobian(np.zeros((1, 4)), CAMERA_FRAME), InputError,
         r"q must have shape \(4,\), got shape \(1, 4\)"),
        (lambda r: r.frame_pose([0, np.nan, 0, 0], CAMERA_FRAME), InputError,
         "q must not contain NaN"),
        (lambda r: r.within_limits("zero"), InputTypeError, "q must be an array of numbers"),
        (lambda r: r.frame_pose(np.zeros(4), "hand"), InputError,
         r"frame must be one of the frames of wam4: .*'camera_link'.*got 'hand'"),
        (lambda r: r.frame_jacobian(np.zeros(4), 3), InputTypeError, "frame must be a frame name"),
        (lambda r: r.clip(np.zeros(4), margin=-0.1), InputError, "margin must be >= 0"),
        (lambda r: r.clip(np.zeros(4), margin=2.0), InputError,
         r"margin must be less than half of the smallest joint range \(2\)"),
    ],
)
def test_bad_arguments_name_themselves(wam, call, error, match):
    with pytest.raises(error, match=match):
        call(wam)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"name_or_path": "wam7"}, InputError,
         r"name_or_path must be one of \['puma560', 'ur5', 'wam4'\].*'wam7' \(not a known"),
        ({"name_or_path": "/no/such/robot.urdf"}, InputError, "no such file"),
        ({"name_or_path": 4}, InputTypeError, "name_or_path must be a robot name"),
        ({"name_or_path": "wam4", "locked_joints": {"wam_j9": 0.0}}, InputError,
         r"locked_joints: unknown joints \['wam_j9'\]; the joints are \['wam_j1'"),
        ({"name_or_path": "wam4", "locked_joints": {"wam_j4": 3.5}}, InputError,
         r"locked_joints\['wam_j4'\] must lie within the joint's limits \[-0.9, 3.1\]"),
        ({"name_or_path": "wam4", "locked_joints": {f"wam_j{i}": 0.0 for i in range(1, 5)}},
         InputError, "must leave at least one"),
        ({"name_or_path": "wam4", "locked_joints": {"wam_j3": "0"}}, InputTypeError,
         r"locked_joints\['wam_j3'\] must be a number"),
        ({"name_or_path": "wam4", "locked_joints": [("wam_j3", 0.0)]}, InputTypeError,
         "locked_joints must be a mapping"),
    ],
)
def test_bad_load_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        Robot.load(**kwargs)


def test_unusable_urdfs_are_rejected(tmp_path):
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(InputError, match="could not build a model from .*broken.urdf"):
        Robot.load(str(broken))
    wheel = tmp_path / "wheel.urdf"
    wheel.write_text(
        '<robot name="wheel"><link name="base"/><link name="rim"/>'
        '<joint name="spin" type="continuous"><parent link="base"/><child link="rim"/>'
        '<axis xyz="0 0 1"/></joint></robot>'
    )
    with pytest.raises(InputError, match=r"only 1-DOF joints.*nq=2, nv=1"):
        Robot.load(str(wheel))


def test_bad_robot_spec():
    with pytest.raises(InputError, match="RobotSpec.urdf must be a non-empty str"):
        RobotSpec(name="x", urdf="")
    with pytest.raises(InputTypeError, match="RobotSpec.locked_joints must be a mapping"):
        RobotSpec(name="x", urdf="wam4", locked_joints=None)
    with pytest.raises(InputTypeError, match="spec must be a RobotSpec"):
        Robot.from_spec({"name": "x", "urdf": "wam4"})
