"""M-estimators: textbook identities, the constants' efficiencies, the registry, the MAD scale."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation import (
    ESTIMATORS,
    Cauchy,
    GemanMcClure,
    Huber,
    MEstimator,
    TukeyBiweight,
    get_estimator,
    mad_scale,
)

U = np.linspace(-12.0, 12.0, 2401)
SMOOTH = [name for name in ESTIMATORS if name != "l1"]


@pytest.mark.parametrize("name", list(ESTIMATORS))
class TestEveryEstimator:
    """The shared check suite every registered estimator must pass."""

    def test_psi_is_the_derivative_of_rho(self, name):
        est = ESTIMATORS[name]
        h = 1e-6
        u = U[np.abs(np.abs(U) - est.c) > 1e-3]  # away from kinks (Huber, biweight at c)
        u = u[np.abs(u) > 1e-3]  # and away from L1's kink at 0
        numeric = (est.rho(u + h) - est.rho(u - h)) / (2 * h)
        np.testing.assert_allclose(est.psi(u), numeric, rtol=1e-5, atol=1e-7)

    def test_weight_is_psi_over_u(self, name):
        est = ESTIMATORS[name]
        u = U[np.abs(U) > 1e-3]
        np.testing.assert_allclose(est.weight(u), est.psi(u) / u, rtol=1e-12, atol=1e-15)

    def test_symmetry_and_origin(self, name):
        est = ESTIMATORS[name]
        np.testing.assert_allclose(est.rho(-U), est.rho(U), atol=0)
        np.testing.assert_allclose(est.psi(-U), -est.psi(U), atol=0)
        assert est.rho(0.0) == 0.0
        assert np.all(est.rho(U) >= 0)
        assert np.all(est.weight(U) >= 0)

    def test_vectorised_shapes(self, name):
        est = ESTIMATORS[name]
        u = np.arange(24.0).reshape(2, 3, 4) / 3
        for f in (est.rho, est.psi, est.weight):
            assert f(u).shape == (2, 3, 4)
            assert f(u).dtype == np.float64
        assert np.ndim(est.weight(1.5)) == 0

    def test_registry_round_trip(self, name):
        est = get_estimator(name)
        assert isinstance(est, MEstimator)
        assert est.name == name
        assert get_estimator(est) is est


@pytest.mark.parametrize("name", SMOOTH)
def test_quadratic_near_zero(name):
    est = ESTIMATORS[name]
    u = np.array([1e-4, -2e-4])
    np.testing.assert_allclose(est.rho(u), 0.5 * u * u, rtol=1e-6)
    assert est.weight(0.0) == 1.0


def test_gm_weights_match_the_formula_of_the_spec():
    sigma = 2.7
    x = np.linspace(-20, 20, 81)
    gm = GemanMcClure()
    spec_weight = 2 * sigma**2 / (x**2 + sigma**2) ** 2
    np.testing.assert_allclose((2 / sigma**2) * gm.weight(x / sigma), spec_weight, rtol=1e-12)
    spec_rho = x**2 / (x**2 + sigma**2)
    np.testing.assert_allclose(2 * gm.rho(x / sigma), spec_rho, rtol=1e-12, atol=1e-15)
    spec_psi = 2 * x * sigma**2 / (x**2 + sigma**2) ** 2  # d rho_spec / dx
    np.testing.assert_allclose((2 / sigma) * gm.psi(x / sigma), spec_psi, rtol=1e-12,
                               atol=1e-15)


@pytest.mark.parametrize(
    ("est", "u_max"),
    [(GemanMcClure(), 1 / np.sqrt(3)), (TukeyBiweight(), 4.6851 / np.sqrt(5))],
)
def test_influence_peaks_at_the_inflection_point(est, u_max):
    """psi' = 0 where rho inflects: u = sigma/sqrt(3) for GM, c/sqrt(5) for the biweight."""
    u = np.linspace(0, 4, 400001)
    assert u[np.argmax(est.psi(u))] == pytest.approx(u_max, abs=1e-4)


def _gaussian_efficiency(est: MEstimator) -> float:
    """Asymptotic efficiency of the location M-estimator at the normal, E[psi']^2 / E[psi^2]."""
    phi = lambda u: np.exp(-u * u / 2) / np.sqrt(2 * np.pi)
    h = 1e-5
    dpsi = lambda u: (est.psi(u + h) - est.psi(u - h)) / (2 * h)
    pts = [-est.c, est.c] if est.c > 1.01 else None
    a = integrate.quad(lambda u: float(dpsi(u)) * phi(u), -12, 12, points=pts, limit=200)[0]
    b = integrate.quad(lambda u: float(est.psi(u)) ** 2 * phi(u), -12, 12, points=pts)[0]
    return a * a / b


@pytest.mark.parametrize("est", [Huber(), TukeyBiweight(), Cauchy()])
def test_default_constants_give_95_percent_efficiency(est):
    assert _gaussian_efficiency(est) == pytest.approx(0.95, abs=0.002)


def test_huber_and_biweight_closed_forms():
    h = Huber()
    np.testing.assert_allclose(h.rho([1.0, 3.0]), [0.5, 1.345 * 3 - 0.5 * 1.345**2])
    np.testing.assert_allclose(h.weight([1.0, 2.69]), [1.0, 0.5])
    bw = TukeyBiweight()
    assert bw.weight(4.6851) == 0.0 and bw.weight(10.0) == 0.0
    assert bw.rho(10.0) == pytest.approx(4.6851**2 / 6)
    assert Cauchy().weight(2.385) == pytest.approx(0.5)


def test_custom_constant_scales_the_argument():
    np.testing.assert_allclose(GemanMcClure(c=2.0).weight(U), GemanMcClure().weight(U / 2))


def test_unknown_estimator_lists_the_valid_names():
    with pytest.raises(InputError, match=r"estimator must be one of \['bw', 'cauchy', 'gm'"):
        get_estimator("tukey")
    with pytest.raises(InputTypeError, match="estimator must be a name"):
        get_estimator(3)


class TestMadScale:
    def test_known_value(self):
        # median 3, |x - 3| = [2, 1, 0, 1, 97], median 1
        assert mad_scale([1, 2, 3, 4, 100]) == pytest.approx(1.482602218505602)

    def test_about_zero(self):
        assert mad_scale([-1.0, 2.0, -3.0], center=False) == pytest.approx(2 * 1.4826, rel=1e-4)

    def test_nan_is_left_out(self):
        assert mad_scale([1, np.nan, 2, 3, 4, 100, np.nan]) == mad_scale([1, 2, 3, 4, 100])

    def test_all_equal_gives_a_positive_floor(self):
        s = mad_scale([5.0, 5.0, 5.0])
        assert 0 < s < 1e-6
        assert mad_scale(np.zeros(4)) > 0

    def test_all_nan_gives_nan(self):
        assert np.isnan(mad_scale([np.nan, np.nan]))

    def test_axis(self):
        x = np.array([[1.0, 2, 3, 4, 100], [np.nan] * 5])
        out = mad_scale(x, axis=1)
        assert out.shape == (2,)
        assert out[0] == pytest.approx(1.4826022185)
        assert np.isnan(out[1])

    def test_consistent_for_gaussian_data(self):
        x = np.random.default_rng(0).normal(3.0, 2.5, size=200_000)
        assert mad_scale(x) == pytest.approx(2.5, rel=0.01)
