"""The QP's joint reference term: its closed form, the direction it fixes, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from uvsopt.control.qp import QPServo, QPSettings
from uvsopt.errors import InputError

SIZE = (640, 480)


def _problem(seed: int):  # noqa: ANN202
    rng = np.random.default_rng(seed)
    J = rng.normal(0.0, 300.0, (8, 4))
    s = np.column_stack([rng.uniform(150, 490, 4), rng.uniform(150, 330, 4)]).ravel()
    return rng, J, s


def test_closed_form_with_an_image_error() -> None:
    rng, J, s = _problem(0)
    s_goal = s + rng.normal(0.0, 3.0, s.size)
    q = np.array([0.1, -0.2, 0.05, 0.3])
    q_ref = q + np.array([0.01, -0.02, 0.015, 0.0])
    st_ = QPSettings()
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE, settings=st_)
    w = 3e4
    servo.set_joint_reference(q_ref, w)
    res = servo.step(q, s, s_goal, J)
    # d/d dq of ||J dq + lam e||^2 + mu ||dq||^2 + w ||dq + lam (q - q_ref)||^2 = 0
    A = J.T @ J + (st_.mu + w) * np.eye(4)
    b = -st_.lam * (J.T @ (s - s_goal)) - w * st_.lam * (q - q_ref)
    expected = np.linalg.solve(A, b)
    assert res.status == "ok" and not res.bound_active.any()
    np.testing.assert_allclose(res.dq, expected, atol=1e-7)
    r = J @ res.dq + st_.lam * (s - s_goal)
    j = res.dq + st_.lam * (q - q_ref)
    assert res.objective == pytest.approx(r @ r + st_.mu * res.dq @ res.dq + w * j @ j,
                                          rel=1e-6)


def test_it_moves_a_joint_the_image_does_not_see_and_turns_off() -> None:
    _, J, s = _problem(1)
    J[:, 2] = 0.0  # joint 2 changes no feature: the image term leaves it alone
    q = np.zeros(4)
    q_ref = np.array([0.0, 0.0, 0.1, 0.0])
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE, settings=QPSettings())
    assert servo.step(q, s, s, J).dq[2] == pytest.approx(0.0, abs=1e-9)
    servo.set_joint_reference(q_ref, 1e4)
    dq = servo.step(q, s, s, J).dq
    # alone in its direction: w lam (q_ref - q) / (w + mu)
    assert dq[2] == pytest.approx(0.3 * 0.1 * 1e4 / (1e4 + 1.0), rel=1e-6)
    np.testing.assert_allclose(dq[[0, 1, 3]], 0.0, atol=1e-9)
    servo.set_joint_reference(None, 0.0)
    assert servo.step(q, s, s, J).dq[2] == pytest.approx(0.0, abs=1e-9)


def test_bad_reference_is_refused() -> None:
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE)
    with pytest.raises(InputError, match="q_ref"):
        servo.set_joint_reference(np.zeros(3), 1.0)
    with pytest.raises(InputError, match="weight"):
        servo.set_joint_reference(np.zeros(4), -1.0)


def test_the_reference_fades_out_near_the_goal_image() -> None:
    _, J, s = _problem(2)
    J[:, 1] = 0.0  # joint 1 changes no feature: only the reference moves it
    q = np.zeros(4)
    q_ref = np.array([0.0, 0.1, 0.0, 0.0])
    servo = QPServo(4, 8, -2 * np.ones(4), 2 * np.ones(4), SIZE, settings=QPSettings())
    servo.set_joint_reference(q_ref, 1e4, fade_px=20.0)
    full = 0.3 * 0.1 * 1e4 / (1e4 + 1.0)

    def joint1(rms: float) -> float:
        goal = s + rms  # every coordinate off by rms: that RMS image error
        return float(servo.step(q, s, goal, J).dq[1])

    assert joint1(25.0) == pytest.approx(full, rel=1e-6)        # at least fade_px: full
    w_half = 1e4 * (12.5 - 5.0) / 15.0                           # linear between 5 and 20 px
    assert joint1(12.5) == pytest.approx(0.3 * 0.1 * w_half / (w_half + 1.0), rel=1e-6)
    assert joint1(4.0) == pytest.approx(0.0, abs=1e-9)          # below fade_px / 4: off
