"""The QP's ds/dt term: an obstacle that moves by itself, known answers on a one-joint toy."""

import numpy as np
import pytest

from uvsopt.control.qp import QPServo, QPSettings

# One target point at u = 100; the joint moves it by -50 px/rad in u. An obstacle square to its
# left, u in [60, 80], does not move with the joint but drifts +8 px per step toward the point.
S = np.array([100.0, 240.0])
J = np.array([[-50.0], [0.0]])
OBSTACLE = np.array([60.0, 230.0, 80.0, 230.0, 80.0, 250.0, 60.0, 250.0])
DRIFT = np.tile([8.0, 0.0], 4)
GOAL = np.array([0.0, 240.0])  # to the left, through the obstacle: the servo presses on it


@pytest.fixture()
def servo():
    st = QPSettings(zeta_fov=5.0, zeta_vov=10.0, influence_vov=40.0, xi=15.0, dq_max=1.0,
                    joint_margin=0.0)
    return QPServo(1, 2, [-10.0], [10.0], (640, 480), obstacle_sizes=[4], settings=st)


def next_margin(dq, drift):
    """The true margin after the step: the point moved by J dq, the obstacle by its drift."""
    u = S[0] + J[0, 0] * dq[0]
    return u - (80.0 + drift)


def test_with_ds_dt_the_damper_bounds_the_true_approach(servo):
    res = servo.step_unchecked(np.zeros(1), S, GOAL, J, [OBSTACLE], [np.zeros((8, 1))],
                               None, [DRIFT])
    # Margin 20 px, zeta 10, kappa = 15 / 30: the damper allows 5 px of approach in all, so
    # the point must move 3 px away from the obstacle's own 8 px.
    assert next_margin(res.dq, 8.0) == pytest.approx(15.0, abs=1e-3)
    assert res.status == "ok"


def test_without_ds_dt_the_obstacle_motion_eats_the_margin(servo):
    res = servo.step_unchecked(np.zeros(1), S, GOAL, J, [OBSTACLE], [np.zeros((8, 1))])
    # The damper allows 5 px toward a still obstacle; it moved 8 px too: 7 px, below zeta.
    assert next_margin(res.dq, 8.0) == pytest.approx(7.0, abs=1e-3)


def test_zero_drift_is_the_still_obstacle(servo):
    a = servo.step_unchecked(np.zeros(1), S, GOAL, J, [OBSTACLE], [np.zeros((8, 1))])
    b = servo.step_unchecked(np.zeros(1), S, GOAL, J, [OBSTACLE], [np.zeros((8, 1))], None,
                             [np.zeros(8)])
    np.testing.assert_allclose(a.dq, b.dq, atol=1e-9)
