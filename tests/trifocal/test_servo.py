"""Tests of uvsopt.trifocal.servo: the tensor task's features, the exploration and the servo.

Known answers come from exact synthetic cameras (numpy only): the depth-normalised tensor is
the true tensor of the cameras divided by their true mean depth ratio, up to one factor fixed
for the task; the goal-image metric is the first-order image motion. The closed loop runs on
a free-flying camera (joints = translation and rotation vector), so it needs no robot model.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from uvsopt.control.law import image_error_rms
from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.trifocal.features import nonzero_mask
from uvsopt.trifocal.servo import (
    TensorTask,
    TrifocalServo,
    TrifocalSettings,
    explore_start,
    tensor_task,
)
from uvsopt.trifocal.tensor import tensor_from_cameras, tensor_to_vector

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def rotation(axis_angle) -> np.ndarray:
    """The rotation matrix of a rotation vector (SciPy's, independent of the package)."""
    return Rotation.from_rotvec(np.asarray(axis_angle, float)).as_matrix()


def camera(q) -> np.ndarray:
    """Pixel camera K [R | t] of a pose q = (centre (3,), rotation vector (3,)), world->camera
    rotation R = rotation(q[3:])^T."""
    C, R = np.asarray(q[:3], float), rotation(q[3:])
    return K @ np.column_stack([R.T, -R.T @ C])


def project(P, X) -> np.ndarray:
    y = np.column_stack([X, np.ones(len(X))]) @ P.T
    return (y[:, :2] / y[:, 2:]).ravel()


def depth(P, X) -> np.ndarray:
    return (np.column_stack([X, np.ones(len(X))]) @ P.T)[:, 2]


def scene(rng, n=12) -> np.ndarray:
    return np.column_stack([rng.uniform(-0.1, 0.1, (n, 2)), rng.uniform(0.7, 1.1, n)])


Q_START = np.zeros(6)
Q_GOAL = np.array([0.05, 0.04, 0.12, 0.05, -0.04, 0.3])


def true_scaled_tensor(task: TensorTask, q, X) -> np.ndarray:
    """The tensor of the normalised true cameras divided by their mean true depth ratio."""
    Ps = [task.norm.T1 @ camera(Q_START), task.norm.T2 @ camera(q), task.norm.T3 @ camera(Q_GOAL)]
    w = np.mean(depth(camera(q), X) / depth(camera(Q_GOAL), X))
    return tensor_to_vector(tensor_from_cameras(*Ps)) / w


# --- the feature map: known answers --------------------------------------------------------


@pytest.mark.parametrize("n", [12, 6])
def test_tensor_is_the_true_depth_normalised_tensor_up_to_one_factor(n):
    rng = np.random.default_rng(0)
    X = scene(rng, n)
    explored = np.array([project(camera(rng.uniform(-0.03, 0.03, 6)), X) for _ in range(40)])
    task = tensor_task(project(camera(Q_START), X), project(camera(Q_GOAL), X),
                       explored=explored)
    assert task.structure == ("two_view" if n >= 8 else "six_point")
    ratios = []
    for _ in range(5):
        q = Q_GOAL * rng.uniform(0.0, 1.0) + rng.uniform(-0.05, 0.05, 6)
        ours, truth = task.tensor(project(camera(q), X)), true_scaled_tensor(task, q, X)
        big = np.abs(truth) > 1e-3 * np.abs(truth).max()
        ratios.append(ours[big] / truth[big])
    ratios = np.concatenate(ratios)
    # One factor (the projective frame's scale) for every element of every frame.
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-6)


def test_goal_features_and_scale_feature():
    rng = np.random.default_rng(1)
    X = scene(rng)
    s_goal = project(camera(Q_GOAL), X)
    task = tensor_task(project(camera(Q_START), X), s_goal)
    np.testing.assert_allclose(task.features(s_goal), task.tau_goal, atol=1e-12)
    assert task.n_features == 28 and task.features(s_goal).shape == (28,)
    tensor = task.tensor(s_goal)
    assert task.scale_weight == pytest.approx(np.linalg.norm(tensor))
    assert task.tau_goal[-1] == pytest.approx(task.scale_weight * np.log(task.scale_weight))
    np.testing.assert_allclose(task.pixel_error(task.tau_goal), 0.0, atol=1e-12)


def test_pixel_metric_is_the_first_order_image_motion():
    rng = np.random.default_rng(2)
    X = scene(rng)
    s_goal = project(camera(Q_GOAL), X)
    task = tensor_task(project(camera(Q_START), X), s_goal)
    for _ in range(5):
        dq = rng.normal(size=6) * 1e-5
        s = project(camera(Q_GOAL + dq), X)
        predicted = task.pixel_error(task.features(s))
        np.testing.assert_allclose(predicted, s - s_goal, rtol=2e-3, atol=1e-8)
        assert np.linalg.norm(predicted) / np.sqrt(len(X)) == pytest.approx(
            image_error_rms(s, s_goal), rel=2e-3)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6))
def test_the_depth_normalised_camera_has_mean_depth_ratio_one(dq):
    from uvsopt.trifocal.task import _depth_ratio

    rng = np.random.default_rng(3)
    X = scene(rng)
    task = tensor_task(project(camera(Q_START), X), project(camera(Q_GOAL), X))
    tensor = task.tensor(project(camera(Q_GOAL * 0.5 + np.asarray(dq)), X))
    assert _depth_ratio(task._camera_from_tensor @ tensor, task.norm) == pytest.approx(1.0)


def test_features_batch_and_nan_frames():
    rng = np.random.default_rng(4)
    X = scene(rng)
    task = tensor_task(project(camera(Q_START), X), project(camera(Q_GOAL), X))
    S = np.array([project(camera(rng.uniform(-0.02, 0.02, 6)), X) for _ in range(3)])
    S[1, 2:] = np.nan  # one point left: no tensor
    F = task.features_batch(S)
    assert F.shape == (3, task.n_features)
    np.testing.assert_array_equal(F[0], task.features(S[0]))
    assert np.isnan(F[1]).all() and np.isfinite(F[2]).all()


def test_optical_axis_memory_keeps_25_elements():
    # Rotations about and translations along the optical axis leave tau_9 and tau_18 zero in
    # image-normalised coordinates (tests/trifocal/test_features.py); depth scaling keeps
    # zeros zero, and 25 elements still determine the camera.
    rng = np.random.default_rng(5)
    X = scene(rng)
    goal = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.8])
    task = tensor_task(project(camera(Q_START), X), project(camera(goal), X))
    views = [np.array([0, 0, rng.uniform(0.0, 0.3), 0, 0, rng.uniform(0.0, 0.8)])
             for _ in range(20)]
    tensors = np.array([task.tensor(project(camera(q), X)) for q in views])
    mask = nonzero_mask(tensors, 1e-8)
    assert list(np.flatnonzero(~mask) + 1) == [9, 18]
    masked = task.with_mask(mask)
    assert masked.n_features == 26
    np.testing.assert_allclose(masked.tau_goal[:-1], task.tau_goal[:-1][mask])


def test_bad_task_input():
    rng = np.random.default_rng(6)
    X = scene(rng, 12)
    s1, s3 = project(camera(Q_START), X), project(camera(Q_GOAL), X)
    with pytest.raises(InputError, match="even length"):
        tensor_task(s1[:-1], s3[:-1])
    with pytest.raises(InputError, match="at least 6 points, got 5"):
        tensor_task(s1[:10], s3[:10])
    with pytest.raises(InputError, match="needs explored views"):
        tensor_task(s1[:12], s3[:12])
    with pytest.raises(InputError, match="at least 2 views seeing every point of the task, got 0"):
        tensor_task(s1[:12], s3[:12], explored=np.zeros((0, 12)))
    task = tensor_task(s1, s3)
    with pytest.raises(InputError, match="do not .rank"):
        task.with_mask(np.arange(27) < 5)
    with pytest.raises(InputError, match=r"shape \(27,\)"):
        task.with_mask(np.ones(26, bool))


# --- a free-flying camera: the loop's protocols without a robot ----------------------------


class FreeCamera:
    """Joints are the camera pose (centre, rotation vector); readings are exact pixels."""

    def __init__(self, q, X):
        self.q = np.asarray(q, float).copy()
        self.X = X

    def read_joints(self):
        return self.q.copy()

    def command(self, dq):
        self.q = self.q + np.asarray(dq, float)

    def read_features(self):
        return project(camera(self.q), self.X)


def test_explore_start_stays_in_the_box_and_returns():
    rng = np.random.default_rng(7)
    cam = FreeCamera(Q_START, scene(rng))
    ex = explore_start(cam, cam, 50, 0.03, max_step=0.01, rng=8)
    assert ex.q.shape == (50, 6) and ex.s.shape == (50, 24)
    assert np.all(np.abs(ex.q - Q_START) <= 0.03 + 1e-12)
    assert np.all(np.abs(np.diff(ex.q, axis=0)) <= 0.01 + 1e-12)
    np.testing.assert_allclose(cam.q, Q_START, atol=1e-12)
    np.testing.assert_allclose(ex.s[0], project(camera(Q_START), cam.X))
    again = explore_start(FreeCamera(Q_START, cam.X), cam, 50, 0.03, max_step=0.01, rng=8)
    np.testing.assert_array_equal(again.q, ex.q)


def test_servo_converges_on_a_small_noise_free_task():
    rng = np.random.default_rng(9)
    X = scene(rng)
    cam = FreeCamera(Q_START, X)
    ex = explore_start(cam, cam, 60, 0.03, rng=10)
    task = tensor_task(cam.read_features(), project(camera(Q_GOAL), X), explored=ex.s)
    memory = TrifocalServo.memory_from_readings(task, ex.q, ex.s)
    # Samples within repeat_tol (5 mrad) of a stored one are repeats.
    assert 40 < len(memory) < 60
    assert len(TrifocalServo.memory_from_readings(task, ex.q, ex.s, repeat_tol=0.0)) == 60
    n0 = len(memory)
    # average_steps=0: the per-reading rule alone, which noise-free data meet exactly.
    servo = TrifocalServo(task, memory, TrifocalSettings(max_steps=150, average_steps=0),
                          rng=11)
    result = servo.run(cam, cam)
    assert result.converged, result.status
    assert result.steps < 150
    np.testing.assert_allclose(cam.q, Q_GOAL, atol=1e-5)
    assert result.error_px[-1] < servo.settings.tol_px
    assert result.normalized_error[0] == 1.0 and result.normalized_error[-1] < 1e-4
    assert result.memory_size > n0 and set(result.jacobian_status) == {"ok"}
    assert result.q.shape == (result.steps + 1, 6)
    assert result.tau.shape == (result.steps + 1, task.n_features)


def test_step_reports_lost_tensor_and_holds():
    rng = np.random.default_rng(12)
    X = scene(rng)
    cam = FreeCamera(Q_START, X)
    ex = explore_start(cam, cam, 30, 0.03, rng=13)
    task = tensor_task(cam.read_features(), project(camera(Q_GOAL), X))
    servo = TrifocalServo(task, TrifocalServo.memory_from_readings(task, ex.q, ex.s), rng=0)
    n0 = len(servo.memory)
    s = cam.read_features()
    s[4:] = np.nan
    step = servo.step(cam.read_joints(), s)
    assert step.jacobian_status == "no_tensor" and not step.dq.any()
    assert len(servo.memory) == n0


def test_desired_jacobian_counts_only_once_the_memory_holds_a_sample_near_the_goal():
    # J_d is the memory's estimate at its sample nearest the goal image; far from the goal
    # that is an extrapolation, so its weight is beta only within switch_px / 2 of the goal
    # image (image metric), 0 beyond switch_px.
    rng = np.random.default_rng(15)
    X = scene(rng)
    cam = FreeCamera(Q_START, X)
    ex = explore_start(cam, cam, 40, 0.03, rng=16)
    task = tensor_task(cam.read_features(), project(camera(Q_GOAL), X))
    memory = TrifocalServo.memory_from_readings(task, ex.q, ex.s)
    settings = TrifocalSettings(beta=0.9)
    servo = TrifocalServo(task, memory, settings, rng=0)
    far = servo.step(cam.read_joints(), cam.read_features())
    assert far.beta == 0.0 and far.error_px > settings.switch_px
    # A few readings around the goal enter the memory; the weight is then beta itself.
    for dq in rng.uniform(-0.01, 0.01, (12, 6)):
        q = Q_GOAL + dq
        memory.add(q, task.features(project(camera(q), X)))
    near = servo.step(cam.read_joints(), cam.read_features())
    assert near.beta == pytest.approx(0.9)
    blend = 0.9 * servo.source.J_desired + 0.1 * servo.source.last_J
    np.testing.assert_allclose(near.J, blend, atol=1e-12)


def test_probe_walks_in_its_box_in_bounded_moves_and_returns():
    from uvsopt.trifocal.servo import _Probe

    gen = np.random.default_rng(17)
    centre = np.array([0.3, -0.2, 0.1, 0.0, 0.5, -1.0])
    probe, q, moves = _Probe(centre, 10), centre.copy(), []
    while not probe.done:
        dq = probe.move(q, 0.03, 0.02, gen)
        q = q + dq
        moves.append(dq)
        assert np.all(np.abs(q - centre) <= 0.03 + 1e-12)
        assert len(moves) < 100
    assert np.max(np.abs(moves)) <= 0.02 + 1e-12
    assert len(moves) >= 11  # ten readings in the box, then at least one move back
    np.testing.assert_allclose(q, centre, atol=1e-12)


def test_a_stalled_servo_probes_and_a_probe_free_one_does_not():
    # A memory in which the image never changed gives a zero Jacobian, so the law does not
    # move; the servo then probes around itself (its readings are steps and enter the memory).
    rng = np.random.default_rng(18)
    X = scene(rng)
    cam = FreeCamera(Q_START, X)
    ex = explore_start(cam, cam, 40, 0.03, rng=19)
    task = tensor_task(cam.read_features(), project(camera(Q_GOAL), X))
    still = np.repeat(ex.s[:1], len(ex.s), axis=0)
    memory = TrifocalServo.memory_from_readings(task, ex.q, still)
    for stall in (10, 0):
        cam.q = Q_START.copy()
        settings = TrifocalSettings(max_steps=40, stall_steps=stall, probe_samples=8)
        result = TrifocalServo(task, memory.copy(), settings, rng=0).run(cam, cam)
        assert (result.probes > 0) == (stall > 0), (stall, result.probes)
        assert result.q.shape == (result.steps + 1, 6)
        moved = np.abs(result.q - Q_START).max()
        assert (moved > 0.005) == (stall > 0), (stall, moved)


def test_joint_limits_clamp_the_joint_and_solve_for_the_others():
    rng = np.random.default_rng(20)
    X = scene(rng)
    cam = FreeCamera(Q_START, X)
    ex = explore_start(cam, cam, 60, 0.03, rng=21)
    task = tensor_task(cam.read_features(), project(camera(Q_GOAL), X), explored=ex.s)
    memory = TrifocalServo.memory_from_readings(task, ex.q, ex.s)
    # The goal needs joint 5 (rotation about the optical axis) at 0.3; its limit is 0.15.
    lower, upper = np.full(6, -1.0), np.full(6, 1.0)
    upper[5] = 0.2
    settings = TrifocalSettings(max_steps=120, joint_margin=0.05, stall_steps=0)
    servo = TrifocalServo(task, memory, settings, q_limits=(lower, upper), rng=22)
    result = servo.run(cam, cam)
    assert np.all(result.q[:, 5] <= 0.15 + 1e-12)
    assert result.q[-1, 5] == pytest.approx(0.15, abs=1e-3)  # held at the limit
    # clip: a step stays inside the shrunk limits; a joint outside them may only move back.
    np.testing.assert_allclose(servo.clip(np.zeros(6), np.full(6, 2.0)),
                               [0.95, 0.95, 0.95, 0.95, 0.95, 0.15])
    q = np.array([0, 0, 0, 0, 0, 0.18])
    assert servo.clip(q, np.full(6, 0.01))[5] == 0.0
    assert servo.clip(q, np.full(6, -0.01))[5] == pytest.approx(-0.01)
    assert TrifocalServo(task, memory).clip(q, np.full(6, 5.0)).tolist() == [5.0] * 6


def test_joint_limits_must_leave_room():
    rng = np.random.default_rng(23)
    X = scene(rng)
    task = tensor_task(project(camera(Q_START), X), project(camera(Q_GOAL), X))
    memory = VisualMotorDatabase(6, task.n_features)
    with pytest.raises(InputError, match="q_limits must leave more than 2 joint_margin"):
        TrifocalServo(task, memory, q_limits=(np.zeros(6), np.full(6, 0.05)))
    with pytest.raises(InputError, match="q_limits"):
        TrifocalServo(task, memory, q_limits=(np.zeros(5), np.ones(5)))


@pytest.mark.parametrize("kwargs, match", [
    ({"beta": 1.5}, "beta must be in"),
    ({"joint_margin": 0.0}, "joint_margin must be > 0"),
    ({"average_tol_px": 0.0}, "average_tol_px must be > 0"),
    ({"average_steps": -2}, "average_steps must be >= 0"),
    ({"stall_steps": -1}, "stall_steps must be >= 0"),
    ({"probe_samples": 0}, "probe_samples must be > 0"),
    ({"probe_radius": 0.0}, "probe_radius must be > 0"),
    ({"gain": 0.0}, "gain must be > 0"),
    ({"fine_gain": 2.0}, "fine_gain must be in"),
    ({"k": 50, "k_max": 40}, "k_max must be >= k"),
    ({"estimator": "median"}, "estimator must be one of"),
    ({"dither": -0.1}, "dither must be >= 0"),
])
def test_settings_name_the_bad_value(kwargs, match):
    with pytest.raises(InputError, match=match):
        TrifocalSettings(**kwargs)


def test_settings_refuse_a_float_count():
    with pytest.raises(InputTypeError, match="max_steps must be an int"):
        TrifocalSettings(max_steps=1.5)


def test_servo_rejects_a_memory_of_other_features():
    rng = np.random.default_rng(14)
    X = scene(rng)
    task = tensor_task(project(camera(Q_START), X), project(camera(Q_GOAL), X))
    with pytest.raises(InputError, match="memory must store 28 features"):
        TrifocalServo(task, VisualMotorDatabase(6, 24))
