"""The projective transfer model of a new obstacle, against a simulated pinhole camera.

The decision side's callables (the memory's images of the 7 known points) are exact
projections here, so the transfer must be exact up to the readings' noise, where the linear
model is not.
"""

import numpy as np
from pinhole_world import KNOWN, NEW, image

from uvsopt.constraints import signed_distance_unchecked
from uvsopt.planning.obstacle_model import (
    ObstacleModel,
    ObstacleModelSettings,
    exploration_motions,
)
from uvsopt.planning.projective_model import ProjectiveObstacleModel


def known_batch(Q):
    return np.array([image(q, KNOWN) for q in np.atleast_2d(Q)])


def structure_views(q):
    rng = np.random.default_rng(0)
    return np.array([image(q + rng.normal(0, 0.15, 3), KNOWN) for _ in range(20)])


def feed(model, new_at, noise=0.0, walk=0):
    """The exploration from q = 0 (and ``walk`` steps on), readings of the new points."""
    rng = np.random.default_rng(1)
    q, t = np.zeros(3), 0
    steps = [np.zeros(3), *exploration_motions(3, model.settings.delta),
             *[np.array([0.01, -0.005, 0.0])] * walk]
    for dq in steps:
        q = q + dq
        s = image(q, new_at(t)).ravel() + rng.normal(0, noise, 8)
        if isinstance(model, ProjectiveObstacleModel):
            model.observe(t, q, s, known=image(q, KNOWN).ravel() + rng.normal(0, noise, 14))
        else:
            model.observe(t, q, s)
        t += 1
    return q, t - 1


def test_transfer_of_a_still_obstacle_is_exact_far_from_the_readings():
    st = ObstacleModelSettings(delta=0.01, velocity=False)
    proj = ProjectiveObstacleModel(3, 4, known_batch, structure_views, st)
    lin = ObstacleModel(3, 4, st)
    q, t = feed(proj, lambda t: NEW)
    feed(lin, lambda t: NEW)
    assert proj.ready and lin.ready
    rng = np.random.default_rng(2)
    err_p, err_l = [], []
    for _ in range(5):
        d = rng.normal(size=3)
        qq = q + 0.3 * d / np.linalg.norm(d)
        truth = image(qq, NEW).ravel()
        err_p.append(np.abs(proj.predict_at(qq, t, clip=False) - truth).max())
        err_l.append(np.abs(lin.predict_at(qq, t, clip=False) - truth).max())
    assert max(err_p) < 0.05
    assert max(err_l) > 1.0  # the linear model's extrapolation is not exact
    # Its Jacobian at the reading is the finite difference of the truth.
    e = 1e-4
    J = np.column_stack([(image(q + e * np.eye(3)[j], NEW) - image(q, NEW)).ravel() / e
                         for j in range(3)])
    assert np.allclose(proj.J, J, rtol=1e-2, atol=0.5)


def test_noisy_readings_give_a_small_error():
    st = ObstacleModelSettings(delta=0.01, velocity=False)
    proj = ProjectiveObstacleModel(3, 4, known_batch, structure_views, st)
    q, t = feed(proj, lambda t: NEW, noise=0.5, walk=10)
    qq = q + np.array([0.1, 0.05, -0.05])
    err = np.abs(proj.predict_at(qq, t, clip=False) - image(qq, NEW).ravel()).max()
    assert err < 3.0


def test_a_drifting_obstacle_is_predicted_ahead_in_time():
    st = ObstacleModelSettings(delta=0.01, velocity=True, horizon_steps=10)
    proj = ProjectiveObstacleModel(3, 4, known_batch, structure_views, st)
    drift = np.array([0.0, -0.0005, 0.0])
    q, t = feed(proj, lambda t: NEW + t * drift, walk=30)
    assert np.any(proj.velocity)
    qq = q + np.array([0.05, 0.0, 0.05])
    truth = image(qq, NEW + (t + 20) * drift).ravel()
    assert np.abs(proj.predict_at(qq, t + 20, clip=False) - truth).max() < 0.05
    # The still model's image at t + 20 is off by the drift.
    still = image(qq, NEW + t * drift).ravel()
    assert np.abs(still - truth).max() > 1.0


def test_batched_check_equals_the_one_at_a_time_check():
    st = ObstacleModelSettings(delta=0.01, velocity=False, trust_radius=0.3)
    proj = ProjectiveObstacleModel(3, 4, known_batch, structure_views, st)
    q, t = feed(proj, lambda t: NEW)
    rng = np.random.default_rng(3)
    Q = q + rng.normal(0, 0.1, (30, 3))
    S = np.array([image(x, KNOWN[:4]).ravel() for x in Q])
    for zeta in (5.0, 40.0, 80.0):
        batch = proj.free_batch(Q, S, zeta)
        one = np.array([proj.free(x, s, zeta) for x, s in zip(Q, S, strict=True)])
        assert np.array_equal(batch, one)
    # Beyond the trust radius nothing is predicted: free.
    far = q + np.array([0.5, 0.0, 0.0])
    assert np.isnan(proj.predict_at(far, t)).all()
    assert proj.free(far, image(far, KNOWN[:4]).ravel(), 1e6)


def test_free_states_are_the_one_at_a_time_verdicts_still_and_moving():
    """:meth:`free_states` (the planner's and the monitor's batch) gives :meth:`free`'s
    verdicts, for a still obstacle and for a drifting one (its swept image), with per-state
    safety distances, some target points lost, and states beyond the trust radius."""
    rng = np.random.default_rng(5)
    for velocity, drift in ((False, np.zeros(3)), (True, np.array([0.0, -0.002, 0.0]))):
        st = ObstacleModelSettings(delta=0.01, velocity=velocity, horizon_steps=20,
                                   trust_radius=0.25)
        proj = ProjectiveObstacleModel(3, 4, known_batch, structure_views, st)
        q, _ = feed(proj, lambda t, d=drift: NEW + t * d, walk=30 if velocity else 0)
        assert proj.sweeps == velocity
        Q = q + rng.normal(0, 0.15, (60, 3))
        S = np.array([image(x, KNOWN[:4]).ravel() for x in Q])
        S[::7, 2:4] = np.nan
        zeta = rng.uniform(0.0, 120.0, len(Q))
        # half of them just inside the still image's distance: the sweep decides those
        for i in range(1, len(Q), 2):
            poly = proj.predict_at(Q[i], proj.t_ref)
            pts = S[i].reshape(-1, 2)
            pts = pts[np.isfinite(pts).all(axis=1)]
            if np.isfinite(poly).all():
                zeta[i] = signed_distance_unchecked(pts, poly.reshape(-1, 2)).d.min() - 0.5
        got = proj.free_states(Q, S, zeta)
        one = np.array([proj.free(x, s, float(z)) for x, s, z in zip(Q, S, zeta, strict=True)])
        assert np.array_equal(got, one)
        # both verdicts occur, and some states lie beyond the trust radius (free)
        assert got.any() and not got.all()
        assert (np.linalg.norm(Q - proj.q_ref, axis=1) > 0.25).any()
        if velocity:  # the swept image matters for some of them
            now = np.array([proj.free(x, s, float(z), swept=False)
                            for x, s, z in zip(Q, S, zeta, strict=True)])
            assert (now != one).any()
