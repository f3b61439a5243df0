"""M-estimators (rho, psi, weight) and the MAD scale, for the robust Jacobian (docs/method.md §3).

Convention
----------
Every function takes the *scaled* residual ``u = x / sigma``, where ``x`` is a residual (or a
residual norm, which is how the Jacobian estimator uses them) and ``sigma`` a robust scale.
Each estimator is normalised the way the robust-statistics literature does it:

- ``rho(u)`` behaves like ``u**2 / 2`` near 0 (L1 excepted: ``rho = |u|``),
- ``psi(u) = d rho / d u`` (the influence function),
- ``weight(u) = psi(u) / u``, so ``weight(0) = 1`` (L1 excepted).

Only ratios of weights matter to iteratively reweighted least squares, so this normalisation
changes no estimate. The tuning constant ``c`` acts as ``u / c``; the defaults are the classical
95 %-Gaussian-efficiency constants for a one-dimensional residual.

Geman-McClure with ``c = 1`` is the source's form (docs/method.md §3):
``rho(x; sigma) = x**2 / (x**2 + sigma**2)``
equals ``2 * rho(x / sigma)`` here, and its weight ``2 sigma**2 / (x**2 + sigma**2)**2`` equals
``(2 / sigma**2) * weight(x / sigma)`` (a constant factor).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uvsopt.errors import InputError, InputTypeError

__all__ = [
    "MAD_CONSISTENCY",
    "MEstimator",
    "LeastSquares",
    "L1",
    "Huber",
    "TukeyBiweight",
    "GemanMcClure",
    "Cauchy",
    "ESTIMATORS",
    "get_estimator",
    "mad_scale",
]

#: 1 / Phi^-1(3/4): makes the MAD a consistent estimate of a Gaussian standard deviation.
MAD_CONSISTENCY = 1.482602218505602

# Below this |u| the L1 weight 1/|u| is clamped, so an exact fit gives finite weights.
_L1_FLOOR = 1e-6


def _as_u(u: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(u, dtype=np.float64)


@dataclass(frozen=True)
class MEstimator:
    """Base of the M-estimators: ``rho``, ``psi`` and ``weight`` of the scaled residual ``u``.

    Subclasses override the three functions; all are vectorised over arrays of any shape.

    Attributes
    ----------
    name : str
        Registry name (``"gm"``, ``"bw"``, ...).
    c : float
        Tuning constant, applied as ``u / c``.
    """

    name: str = "ls"
    c: float = 1.0

    #: Whether large residuals get (close to) zero weight; the Jacobian estimator runs its
    #: robust machinery (initial weights, iterations) only for estimators that down-weight.
    robust = True
    #: Whether ``weight`` stays within [0, 1] (L1's ``1 / |u|`` does not).
    bounded = True

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        """Loss of the scaled residuals ``u`` (any shape)."""
        raise NotImplementedError

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        """Influence function ``d rho / d u`` of the scaled residuals ``u`` (any shape)."""
        raise NotImplementedError

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        """IRLS weight ``psi(u) / u`` of the scaled residuals ``u`` (any shape), 1 at 0."""
        raise NotImplementedError


@dataclass(frozen=True)
class LeastSquares(MEstimator):
    """Least squares: ``rho = u**2 / 2``; the local least-squares (LLS) baseline."""

    name: str = "ls"
    c: float = 1.0
    robust = False

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return 0.5 * u * u

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        return _as_u(u).copy()

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        return np.ones_like(_as_u(u))


@dataclass(frozen=True)
class L1(MEstimator):
    """Least absolute deviations: ``rho = |u|``; bounded influence, not redescending."""

    name: str = "l1"
    c: float = 1.0
    bounded = False

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        return np.abs(_as_u(u) / self.c)

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        return np.sign(_as_u(u)) / self.c

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        a = np.abs(_as_u(u))
        return 1.0 / (self.c * np.maximum(a, _L1_FLOOR))


@dataclass(frozen=True)
class Huber(MEstimator):
    """Huber: quadratic for ``|u| <= c``, linear beyond; ``c = 1.345`` (95 % efficiency)."""

    name: str = "huber"
    c: float = 1.345

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        a = np.abs(_as_u(u))
        c = self.c
        return np.where(a <= c, 0.5 * a * a, c * a - 0.5 * c * c)

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        return np.clip(_as_u(u), -self.c, self.c)

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        a = np.abs(_as_u(u))
        with np.errstate(divide="ignore"):
            return np.where(a <= self.c, 1.0, self.c / a)


@dataclass(frozen=True)
class TukeyBiweight(MEstimator):
    """Tukey's biweight (BW): redescending, zero beyond ``c = 4.6851`` (95 % efficiency)."""

    name: str = "bw"
    c: float = 4.6851

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        t = np.minimum((_as_u(u) / self.c) ** 2, 1.0)
        return (self.c**2 / 6.0) * (1.0 - (1.0 - t) ** 3)

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return u * self.weight(u)

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        t = np.minimum((_as_u(u) / self.c) ** 2, 1.0)
        return (1.0 - t) ** 2


@dataclass(frozen=True)
class GemanMcClure(MEstimator):
    """Geman-McClure (GM), the source's choice: weight ``1 / (1 + (u/c)**2)**2``, ``c = 1``.

    Its inflection point sits at ``u = c / sqrt(3)``, tighter than the biweight's, which rejects
    outliers that lie close to the inliers better (docs/method.md section 3).
    """

    name: str = "gm"
    c: float = 1.0

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return 0.5 * u * u / (1.0 + (u / self.c) ** 2)

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return u * self.weight(u)

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        t = np.square(u if self.c == 1.0 else u * (1.0 / self.c))
        t += 1.0
        t *= t
        return 1.0 / t


@dataclass(frozen=True)
class Cauchy(MEstimator):
    """Cauchy (Lorentzian): ``rho = (c**2 / 2) log(1 + (u/c)**2)``, ``c = 2.385`` (95 %)."""

    name: str = "cauchy"
    c: float = 2.385

    def rho(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return 0.5 * self.c**2 * np.log1p((u / self.c) ** 2)

    def psi(self, u: ArrayLike) -> NDArray[np.float64]:
        u = _as_u(u)
        return u * self.weight(u)

    def weight(self, u: ArrayLike) -> NDArray[np.float64]:
        return 1.0 / (1.0 + (_as_u(u) / self.c) ** 2)


#: Registry of the estimators by name, with the constants of docs/method.md section 3.
ESTIMATORS: dict[str, MEstimator] = {
    e.name: e
    for e in (LeastSquares(), L1(), Huber(), TukeyBiweight(), GemanMcClure(), Cauchy())
}


def get_estimator(name: str | MEstimator) -> MEstimator:
    """Return the M-estimator registered under ``name`` (an instance is passed through).

    Parameters
    ----------
    name : str or MEstimator
        One of ``ESTIMATORS`` (``"ls", "l1", "huber", "bw", "gm", "cauchy"``), or an
        :class:`MEstimator` instance, e.g. ``Huber(c=2.0)`` for a custom constant.

    Raises
    ------
    InputError
        For an unknown name; the message lists the valid ones.
    """
    if isinstance(name, MEstimator):
        return name
    if not isinstance(name, str):
        raise InputTypeError(
            f"estimator must be a name or an MEstimator, got {type(name).__name__}: {name!r}"
        )
    try:
        return ESTIMATORS[name]
    except KeyError:
        raise InputError(
            f"estimator must be one of {sorted(ESTIMATORS)}, got {name!r}"
        ) from None


def mad_scale(
    x: ArrayLike,
    axis: int | None = None,
    *,
    center: bool = True,
    floor: float = 1e-9,
) -> Any:
    """Robust scale by the median absolute deviation (4.19), ignoring NaN.

    ``sigma = 1.4826 * median_i |x_i - median_j x_j|``; with ``center=False`` the deviation is
    taken from 0 instead (the usual scale of residuals that are centred by construction).

    Parameters
    ----------
    x : array_like
        Values; NaN entries are left out.
    axis : int or None
        Axis to reduce; ``None`` reduces all entries.
    center : bool
        Subtract the median before taking absolute values.
    floor : float
        Relative lower bound: the result is at least ``floor * max(1, median |x|)``, so an input
        whose values are all equal gives a small positive scale instead of 0.

    Returns
    -------
    float or ndarray
        The scale (shape of ``x`` without ``axis``); NaN where every entry is NaN.
    """
    x = np.asarray(x, dtype=np.float64)
    with warnings.catch_warnings():
        # An all-NaN slice has no scale: NaN is the documented answer, not a warning.
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(x, axis=axis, keepdims=True)
        dev = np.abs(x - med) if center else np.abs(x)
        sigma = MAD_CONSISTENCY * np.nanmedian(dev, axis=axis)
        level = np.nanmedian(np.abs(x), axis=axis)
    # np.maximum propagates NaN, so an all-NaN slice stays NaN.
    sigma = np.maximum(sigma, floor * np.maximum(1.0, level))
    if np.ndim(sigma) == 0:
        return float(sigma)
    return sigma
