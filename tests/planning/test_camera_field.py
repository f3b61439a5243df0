"""The camera field: cameras fitted to samples' readings of known points, in a pinhole world.

The samples' readings are exact projections of 7 known points (4 on one plane, 3 on another)
by a camera that turns and moves with 3 joints, so the field's camera must reproduce the
projections anywhere its samples cover, and a few wrong points among the readings must not
move it.
"""

import numpy as np
import pytest
from pinhole_world import KNOWN, NEW, image

from uvsopt.errors import InputError
from uvsopt.planning.camera_field import (
    CameraFieldSettings,
    fit_camera_field,
    robust_resect_batch,
)
from uvsopt.planning.obstacle_model import ObstacleModelSettings, exploration_motions
from uvsopt.planning.projective_model import FieldObstacleModel, ProjectiveObstacleModel
from uvsopt.projective import project, projective_structure


def samples(n=1500, spread=0.3, seed=0):
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-spread, spread, (n, 3))
    return Q, np.array([image(q, KNOWN) for q in Q])


def structure(Y):
    """The known points' structure from the first views, and the image normalisation."""
    centre = Y[:20].reshape(-1, 2).mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((Y[:20].reshape(-1, 2) - centre) ** 2, axis=1))))
    X, _, _ = projective_structure((Y[:20] - centre) / scale)
    return X, centre, scale


def explore(model):
    """The exploratory motion from q = 0 with exact readings; the last joints and step + 1."""
    q, t = np.zeros(3), 0
    for dq in [np.zeros(3), *exploration_motions(3, 0.01)]:
        q = q + dq
        model.observe(t, q, image(q, NEW).ravel(), known=image(q, KNOWN).ravel())
        t += 1
    return q, t


def field_error(field, X, centre, scale, q_c, Q):
    cam = field.local(q_c)
    assert cam is not None
    y = project(cam.cameras(Q), X) * scale + centre
    return np.abs(y - np.array([image(q, KNOWN) for q in Q])).max()


def test_the_fitted_camera_reproduces_the_projections_around_its_centre():
    Q, Y = samples()
    X, centre, scale = structure(Y)
    field = fit_camera_field(X, Q, (Y - centre) / scale, scale, CameraFieldSettings(k=600))
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20, 3))
    near = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    assert field_error(field, X, centre, scale, np.zeros(3), near) < 0.05
    # The linear field is worse (the camera's entries are not linear in the joints).
    lin = fit_camera_field(X, Q, (Y - centre) / scale, scale,
                           CameraFieldSettings(k=600, degree=1))
    assert field_error(lin, X, centre, scale, np.zeros(3), near) > 0.2


def test_wrong_points_in_the_readings_do_not_move_the_camera():
    Q, Y = samples()
    X, centre, scale = structure(Y)
    st = CameraFieldSettings(k=600)
    clean = fit_camera_field(X, Q, (Y - centre) / scale, scale, st).local(np.zeros(3))
    rng = np.random.default_rng(2)
    bad = Y.copy()
    rows = rng.choice(len(Q), size=len(Q) // 5, replace=False)
    for r in rows:  # one point offset by 100 px, slid onto another, or lost
        p = rng.integers(7)
        kind = rng.integers(3)
        if kind == 0:
            a = rng.uniform(0, 2 * np.pi)
            bad[r, p] += 100.0 * np.array([np.cos(a), np.sin(a)])
        elif kind == 1:
            bad[r, p] = bad[r, (p + 1) % 7]
        else:
            bad[r, p] = np.nan
    noisy = fit_camera_field(X, Q, (bad - centre) / scale, scale, st).local(np.zeros(3))
    assert clean is not None and noisy is not None
    Qt = rng.uniform(-0.1, 0.1, (20, 3))
    y1 = project(clean.cameras(Qt), X) * scale + centre
    y2 = project(noisy.cameras(Qt), X) * scale + centre
    assert np.abs(y1 - y2).max() < 0.05


def test_robust_resection_leaves_out_a_wrong_point():
    Q, Y = samples(n=30)
    X, centre, scale = structure(Y)
    y = (Y - centre) / scale
    P_clean, inl_clean = robust_resect_batch(X, y, 3.0 / scale)
    assert inl_clean.all()
    y_bad = y.copy()
    y_bad[:, 5] += 100.0 / scale
    P_bad, inl_bad = robust_resect_batch(X, y_bad, 3.0 / scale)
    assert not inl_bad[:, 5].any() and inl_bad[:, [0, 1, 2, 3, 4, 6]].all()
    r = np.abs(project(P_bad, X) - project(P_clean, X)).max() * scale
    assert r < 0.1  # the structure of exact views is exact to about 0.03 px
    # Five points in view: no camera. (With six, one wrong point is not always seen: a single
    # redundant equation; the field's refit leaves such samples out.)
    y_five = y.copy()
    y_five[:, 5:] = np.nan
    P5, inl5 = robust_resect_batch(X, y_five, 3.0 / scale)
    assert np.isnan(P5).all() and not inl5.any()


def test_samples_that_see_only_one_plane_fix_no_camera():
    Q, Y = samples(n=400)
    X, centre, scale = structure(Y)
    y = (Y - centre) / scale
    y[:, 4:] = np.nan  # the near triangle out of view in every sample
    field = fit_camera_field(X, Q, y, scale, CameraFieldSettings(k=300))
    assert field.local(np.zeros(3)) is None


def test_bad_input_is_refused():
    Q, Y = samples(n=20)
    X, _, _ = structure(Y)
    with pytest.raises(InputError, match="same P"):
        fit_camera_field(X, Q[:5], Y, 1.0)
    with pytest.raises(InputError, match="degree"):
        CameraFieldSettings(degree=3)
    with pytest.raises(InputError, match=r"\(n, 4\)"):
        robust_resect_batch(X[:, :3], Y, 1.0)


def test_the_field_model_predicts_a_new_obstacle_exactly_far_from_its_readings():
    Q, Y = samples()

    def known_batch(Qb):
        return np.array([image(q, KNOWN) for q in np.atleast_2d(Qb)])

    def views(q):
        return Y[:20]

    st = ObstacleModelSettings(delta=0.01, velocity=False)
    model = FieldObstacleModel(3, 4, known_batch, views, Q, Y, st,
                               CameraFieldSettings(k=600))
    q, t = explore(model)
    assert model.ready and model.camera is not None
    assert isinstance(model, ProjectiveObstacleModel)
    rng = np.random.default_rng(4)
    for _ in range(5):
        d = rng.normal(size=3)
        qq = q + 0.15 * d / np.linalg.norm(d)
        err = np.abs(model.predict_at(qq, t - 1, clip=False) - image(qq, NEW).ravel()).max()
        assert err < 0.2


def test_beyond_its_support_the_field_model_takes_a_camera_fitted_near_the_state():
    """States farther from the current joints than the current fit's samples reach get the
    camera fitted around the nearest grid point (the samples' exact readings), not the one
    resected from the memory's predicted images (off by 3 px on the points off the plane)."""
    Q, Y = samples()

    def known_batch(Qb):
        out = np.array([image(q, KNOWN) for q in np.atleast_2d(Qb)])
        out[:, 4:] += 3.0
        return out

    def views(q):
        return Y[:20]

    st = ObstacleModelSettings(delta=0.01, velocity=False, trust_radius=0.5)
    model = FieldObstacleModel(3, 4, known_batch, views, Q, Y, st, CameraFieldSettings(k=300))
    q, t = explore(model)
    assert model.ready and model.camera is not None
    far = np.array([[0.17, 0.17, 0.17], [-0.17, 0.17, -0.17], [0.17, -0.17, 0.15]])
    assert (np.linalg.norm(far - model.camera.q_c, axis=1) > model.camera.radius).all()
    got = np.array([model.predict_at(x, t - 1) for x in far])
    truth = np.array([image(x, NEW).ravel() for x in far])
    assert np.abs(got - truth).max() < 0.5
    # The memory-resected camera there is worse.
    resected = ProjectiveObstacleModel.cameras(model, far)
    assert np.isfinite(resected).all()
    y = project(resected, model.X) * model.scale + model.centre + model.offset.reshape(1, 4, 2)
    assert np.abs(y.reshape(3, -1) - truth).max() > 1.0
