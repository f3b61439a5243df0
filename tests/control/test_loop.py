"""The closed loop on systems with known answers: a linear visual-motor map."""

import numpy as np
import pytest

from uvsopt.control.law import image_error_rms, uvs_step
from uvsopt.control.loop import (
    Arm,
    BroydenSource,
    Camera,
    LoopSettings,
    orthogonal_motions,
    pinv_law,
    run_servo,
)
from uvsopt.errors import InputError


class LinearSystem:
    """s = A q + b: an arm and a camera whose visual-motor map is exactly linear."""

    def __init__(self, A, b, q0, noise=0.0, seed=0):
        self.A, self.b, self.q = A, b, np.array(q0, float)
        self.noise, self.rng = noise, np.random.default_rng(seed)

    def read_joints(self):
        return self.q.copy()

    def command(self, dq):
        self.q = self.q + dq

    def read_features(self):
        return self.A @ self.q + self.b + self.rng.normal(0, self.noise, len(self.b)) * (
            self.noise > 0)


@pytest.fixture
def linear():
    rng = np.random.default_rng(3)
    A = rng.normal(0, 300, (8, 4))
    return LinearSystem(A, rng.uniform(100, 500, 8), np.zeros(4)), A


def test_protocols_are_satisfied_by_a_plain_object(linear):
    system, _ = linear
    assert isinstance(system, Arm) and isinstance(system, Camera)


def test_orthogonal_motions_recover_linear_map_exactly(linear):
    system, A = linear
    J = orthogonal_motions(system, system, delta=0.01)
    np.testing.assert_allclose(J, A, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(system.q, 0.0, atol=1e-15)  # moved back


def test_uvs_step_with_true_jacobian_is_exact_newton_step(linear):
    _, A = linear
    q_goal = np.array([0.1, -0.2, 0.05, 0.3])
    s = np.zeros(8) + 7.0
    s_goal = s + A @ q_goal
    dq = uvs_step(A, s, s_goal, gain=1.0)
    np.testing.assert_allclose(dq, q_goal, atol=1e-10)


def test_uvs_step_skips_untracked_rows_and_caps_step(linear):
    _, A = linear
    e_goal = A @ np.array([0.1, -0.2, 0.05, 0.3])
    s = np.full(8, 7.0)
    s[:2] = np.nan  # point 1 lost: 6 rows still determine the 4 joints
    dq = uvs_step(A, s, np.full(8, 7.0) + e_goal, gain=1.0)
    np.testing.assert_allclose(dq, [0.1, -0.2, 0.05, 0.3], atol=1e-10)
    capped = uvs_step(A, s, np.full(8, 7.0) + e_goal, gain=1.0, max_step=0.01)
    assert np.max(np.abs(capped)) == pytest.approx(0.01)
    np.testing.assert_allclose(capped / np.linalg.norm(capped), dq / np.linalg.norm(dq))


def test_broyden_loop_converges_on_linear_map_from_a_wrong_start(linear):
    system, A = linear
    q_goal = np.array([0.2, -0.1, 0.15, -0.25])
    s_goal = A @ q_goal + system.b
    J0 = A + np.random.default_rng(1).normal(0, 60, A.shape)  # ~20 % wrong
    res = run_servo(system, system, s_goal, BroydenSource(J0, alpha=1.0, min_step=0.0),
                    pinv_law(0.5, max_step=0.1), LoopSettings(max_steps=200, tol_px=1e-6))
    assert res.converged
    np.testing.assert_allclose(system.q, q_goal, atol=1e-6)
    assert image_error_rms(system.read_features(), s_goal) < 1e-6


def test_loop_reports_lost_features():
    class Blind(LinearSystem):
        def read_features(self):
            return np.full(8, np.nan)

    sys_ = Blind(np.eye(8, 4), np.zeros(8), np.zeros(4))
    res = run_servo(sys_, sys_, np.zeros(8), BroydenSource(np.eye(8, 4)),
                    settings=LoopSettings(max_steps=100, lost_patience=5))
    assert res.status == "lost_features"
    np.testing.assert_allclose(sys_.q, 0.0)  # never moved blind


def test_bad_goal_shape(linear):
    system, A = linear
    with pytest.raises(InputError, match="s_goal must have shape"):
        run_servo(system, system, np.zeros(6), BroydenSource(A))


def test_bad_alpha():
    with pytest.raises(InputError, match="alpha"):
        BroydenSource(np.eye(2), alpha=1.5)
