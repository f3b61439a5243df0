import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvsopt.errors import InputError
from uvsopt.sim.tracker import Tracker, TrackerSettings, inject_outliers


def _clean(P=200, m=4, seed=0):
    return np.random.default_rng(seed).uniform(50, 400, (P, 2 * m))


@given(fraction=st.floats(0.0, 1.0), seed=st.integers(0, 10_000),
       kind=st.sampled_from(["lost", "offset", "swap"]))
@settings(max_examples=40, deadline=None)
def test_injection_hits_requested_rate_and_only_chosen_points(fraction, seed, kind):
    S = _clean()
    out, mask = inject_outliers(S, kind, fraction, seed)
    assert mask.sum() == round(fraction * len(S))
    assert (mask.sum(axis=1) <= 1).all()
    changed = ~np.isclose(out, S, equal_nan=False)
    # Exactly the masked points' coordinates changed; nothing else.
    np.testing.assert_array_equal(changed.reshape(len(S), -1, 2).any(axis=2), mask)


def test_offset_is_100px_and_lost_is_nan_and_swap_slides_point2_onto_point1():
    S = _clean()
    off, mo = inject_outliers(S, "offset", 0.3, 1)
    r, p = np.argwhere(mo)[0]
    np.testing.assert_allclose(np.linalg.norm(off[r, 2 * p:2 * p + 2] - S[r, 2 * p:2 * p + 2]),
                               100.0)
    lost, ml = inject_outliers(S, "lost", 0.3, 1)
    assert np.isnan(lost[ml.repeat(2, axis=1)]).all()
    assert not np.isnan(lost[~ml.repeat(2, axis=1)]).any()
    sw, ms = inject_outliers(S, "swap", 0.3, 1)
    assert ms[:, 1].sum() == ms.sum()
    rows = ms[:, 1]
    np.testing.assert_array_equal(sw[rows, 2:4], S[rows, 0:2])


def test_zero_lost_value():
    out, m = inject_outliers(_clean(), "lost", 0.5, 3, lost_value="zero")
    assert (out[m.repeat(2, axis=1)] == 0).all()


def test_tracker_rate_and_noise():
    tr = Tracker(TrackerSettings(noise_px=0.5, outlier_rate=0.25, outlier_types=("offset",)))
    rng = np.random.default_rng(0)
    s_true = np.array([100.0, 100.0, 200.0, 100.0, 200.0, 200.0, 100.0, 200.0])
    vis = np.ones(4, bool)
    n_out, resid = 0, []
    for _ in range(4000):
        s, out = tr.read(s_true, vis, rng)
        n_out += out.any()
        resid.append((s - s_true).reshape(-1, 2)[~out])
    assert abs(n_out / 4000 - 0.25) < 0.03
    assert abs(np.std(np.concatenate(resid)) - 0.5) < 0.02


def test_tracker_invisible_points_are_nan():
    tr = Tracker(TrackerSettings(noise_px=0.0))
    s, _ = tr.read(np.arange(8.0), np.array([True, False, True, False]), np.random.default_rng())
    assert np.isnan(s[[2, 3, 6, 7]]).all() and np.isfinite(s[[0, 1, 4, 5]]).all()


@pytest.mark.parametrize("kwargs, match", [
    ({"outlier_rate": 1.5}, "tracker.outlier_rate"),
    ({"outlier_types": ("bogus",)}, "tracker.outlier_types"),
    ({"noise_px": -1.0}, "tracker.noise_px"),
])
def test_bad_settings(kwargs, match):
    with pytest.raises(InputError, match=match):
        TrackerSettings(**kwargs)


def test_bad_injection_arguments():
    with pytest.raises(InputError, match="kind"):
        inject_outliers(_clean(), "bogus", 0.1)
    with pytest.raises(InputError, match="fraction"):
        inject_outliers(_clean(), "lost", 2.0)
