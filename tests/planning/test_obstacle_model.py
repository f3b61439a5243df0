"""The online model of a new obstacle's image motion, against a known affine motion."""

import numpy as np
import pytest

from uvsopt.errors import InputError
from uvsopt.planning.obstacle_model import (
    ObstacleModel,
    ObstacleModelSettings,
    exploration_motions,
    swept_polygon,
)

J_TRUE = np.array([[300.0, -40.0, 10.0], [20.0, 250.0, -30.0],
                   [310.0, -35.0, 12.0], [25.0, 255.0, -28.0],
                   [305.0, -45.0, 8.0], [15.0, 245.0, -33.0]])
A_TRUE = np.array([300.0, 200.0, 340.0, 200.0, 320.0, 240.0])


def truth(q, t, v):
    return A_TRUE + J_TRUE @ q + v * t


def drive(model, v, noise=0.0, seed=0):
    """A servo-like straight motion, then the exploration, feeding the model."""
    rng = np.random.default_rng(seed)
    q, t = np.zeros(3), 0
    direction = np.array([0.01, 0.005, 0.0])
    for _ in range(5):  # a straight motion: rank one, no first estimate from it
        model.observe(t, q, truth(q, t, v) + rng.normal(0, noise, 6))
        q, t = q + direction, t + 1
    assert model.needs_exploration()
    for dq in exploration_motions(3, model.settings.delta):
        q, t = q + dq, t + 1
        model.observe(t, q, truth(q, t, v) + rng.normal(0, noise, 6))
    return q, t


def test_exploration_gives_the_jacobian_of_a_still_obstacle():
    model = ObstacleModel(3, 3, ObstacleModelSettings(delta=0.02))
    assert not model.ready
    q, t = drive(model, np.zeros(6), noise=0.1)  # J error ~ noise / delta per entry
    assert model.ready and model.ready_step is not None
    assert np.abs(model.J - J_TRUE).max() < 0.1 * np.abs(J_TRUE).max()
    np.testing.assert_allclose(model.velocity, 0.0)  # below min_speed: taken as still
    np.testing.assert_allclose(model.predict_at(q, t), truth(q, t, 0.0), atol=1.0)


def test_a_moving_obstacle_has_its_image_velocity_estimated():
    v = np.array([1.5, -0.5, 1.5, -0.5, 1.5, -0.5])
    model = ObstacleModel(3, 3, ObstacleModelSettings(delta=0.02))
    q, t = drive(model, v)
    for _ in range(10):  # the arm holds still: what moves is the obstacle
        t += 1
        model.observe(t, q, truth(q, t, v))
    np.testing.assert_allclose(model.velocity, v, atol=0.05)
    np.testing.assert_allclose(model.J, J_TRUE, atol=6.0)  # 2 % of its largest entry
    # Ten steps ahead, standing still: the obstacle has moved by 10 v.
    np.testing.assert_allclose(model.predict_at(q, t + 10), truth(q, t + 10, v), atol=0.5)


def test_without_velocity_estimation_the_motion_biases_the_prediction():
    v = np.array([1.5, -0.5, 1.5, -0.5, 1.5, -0.5])
    model = ObstacleModel(3, 3, ObstacleModelSettings(delta=0.02, velocity=False))
    q, t = drive(model, v)
    err = np.abs(model.predict_at(q, t + 10) - truth(q, t + 10, v)).max()
    assert err > 10.0  # what the ds/dt term is for


def test_free_and_trust_radius():
    model = ObstacleModel(3, 3, ObstacleModelSettings(delta=0.02, trust_radius=0.2))
    q, t = drive(model, np.zeros(6))
    poly = model.predict_at(q, t).reshape(-1, 2)
    inside = poly.mean(axis=0)
    far = inside + 200.0
    assert not model.free(q, np.r_[inside, far], 10.0)   # one point covered
    assert model.free(q, np.r_[far, far + 5.0], 10.0)
    # Beyond the trust radius the model says nothing.
    assert model.free(q + 0.3, np.r_[inside, far], 10.0)
    assert np.isnan(model.predict_at(q + 0.3, t)).all()


def test_swept_polygon_is_the_hull_of_both_positions():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    hull = swept_polygon(sq, np.tile([1.0, 0.0], 4), 2)
    x, y = hull[:, 0], hull[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
    assert area == pytest.approx(3.0)
    np.testing.assert_array_equal(swept_polygon(sq, np.zeros(8), 5), sq)


def test_settings_refuse_bad_values():
    with pytest.raises(InputError, match="k"):
        ObstacleModelSettings(k=2)
    with pytest.raises(InputError, match="trust_radius"):
        ObstacleModelSettings(trust_radius=0.0)
    with pytest.raises(InputError, match="shape"):
        ObstacleModel(3, 3).observe(0, np.zeros(3), np.zeros(4))


def test_free_batch_agrees_with_free_for_a_still_obstacle():
    # A square obstacle whose image moves 100 px/rad with joint 0 (exact readings).
    from uvsopt.planning.obstacle_model import ObstacleModel, ObstacleModelSettings

    sq = np.array([300.0, 200, 340, 200, 340, 240, 300, 240])
    Jt = np.zeros((8, 2))
    Jt[0::2, 0] = 100.0
    m = ObstacleModel(2, 4, ObstacleModelSettings(velocity=False, trust_radius=0.3))
    rng = np.random.default_rng(0)
    for t in range(12):
        q = rng.uniform(-0.05, 0.05, 2)
        m.observe(t, q, sq + Jt @ q)
    assert m.ready
    Q = rng.uniform(-0.4, 0.4, (200, 2))
    S = np.tile([320.0, 180.0, 360.0, 300.0], (200, 1)) + rng.normal(0, 30, (200, 4))
    z = rng.uniform(0, 20, 200)
    batch = m.free_batch(Q, S, z)
    one = np.array([m.free(q, s, zz) for q, s, zz in zip(Q, S, z, strict=True)])
    assert np.array_equal(batch, one)
    assert (~batch).any() and batch.any()  # the test has both answers
