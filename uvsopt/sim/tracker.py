"""The simulated feature tracker: turns true projections into readings.

Gaussian pixel noise; NaN for points outside the image or hidden by an obstacle; and the three
outlier types of docs/method.md section 4 (lost, offset, swap), injected with a seeded generator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_choice, check_positive
from uvsopt.errors import InputError

Array = NDArray[np.float64]

OUTLIER_TYPES = ("lost", "offset", "swap")


@dataclass(frozen=True)
class TrackerSettings:
    """How the simulated tracker corrupts readings.

    Attributes
    ----------
    noise_px : float
        Standard deviation of the Gaussian pixel noise on every coordinate.
    outlier_rate : float
        Fraction of readings (frames) in which one point is an outlier.
    outlier_types : tuple of str
        Types drawn from uniformly for each outlier: "lost", "offset", "swap".
    offset_px : float
        Size of the offset outlier (the source: 100 px).
    lost_value : str
        How a lost point reads: "nan" (this project's marker) or "zero" (the source's).
    border_px : float
        Points closer than this to the image border are lost (trackers fail near the border).
    """

    noise_px: float = 0.5
    outlier_rate: float = 0.0
    outlier_types: tuple[str, ...] = ("lost",)
    offset_px: float = 100.0
    lost_value: str = "nan"
    border_px: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self.noise_px, "tracker.noise_px", allow_zero=True)
        check_positive(self.offset_px, "tracker.offset_px", allow_zero=True)
        check_positive(self.border_px, "tracker.border_px", allow_zero=True)
        if not 0.0 <= float(self.outlier_rate) <= 1.0:
            raise InputError(f"tracker.outlier_rate must be in [0, 1], got {self.outlier_rate!r}")
        for t in self.outlier_types:
            check_choice(t, "tracker.outlier_types[]", OUTLIER_TYPES)
        check_choice(self.lost_value, "tracker.lost_value", ("nan", "zero"))


def corrupt_point(
    s: Array, point: int, kind: str, rng: np.random.Generator, *,
    offset_px: float = 100.0, lost_value: str = "nan", other: int | None = None,
) -> None:
    """Turn point ``point`` of the feature vector ``s`` (M,) into an outlier, in place.

    "lost": both coordinates NaN (or 0); "offset": moved by ``offset_px`` in a random
    direction; "swap": slid onto another point ``other`` (default: the next point), the
    source's model of a wrong association, which barely changes the feature vector's norm.
    """
    i = 2 * point
    if kind == "lost":
        s[i : i + 2] = np.nan if lost_value == "nan" else 0.0
    elif kind == "offset":
        a = rng.uniform(0.0, 2.0 * np.pi)
        s[i : i + 2] += offset_px * np.array([np.cos(a), np.sin(a)])
    elif kind == "swap":
        m = len(s) // 2
        j = (point + 1) % m if other is None else other
        s[i : i + 2] = s[2 * j : 2 * j + 2]
    else:
        raise InputError(f"kind must be one of {list(OUTLIER_TYPES)}, got {kind!r}")


def inject_outliers(
    S: Array,
    kind: str,
    fraction: float,
    rng: np.random.Generator | int | None = None,
    *,
    points: Sequence[int] | None = None,
    offset_px: float = 100.0,
    lost_value: str = "nan",
) -> tuple[Array, NDArray[np.bool_]]:
    """Corrupt a fraction of the rows of ``S`` (P, M) with one outlier type (docs/method.md §4).

    Exactly ``round(fraction * P)`` rows are chosen without replacement; in each, one point
    (drawn from ``points``, default all points) is corrupted. For "swap", the source's model:
    point 2 (index 1) slides onto point 1 (index 0) unless ``points`` says otherwise.

    Returns
    -------
    S_out : array (P, M)
        A corrupted copy.
    mask : bool array (P, m)
        Which point of which row was corrupted.
    """
    S = as_array(S, "S", (None, None), allow_nan=True, copy=True)
    check_choice(kind, "kind", OUTLIER_TYPES)
    if not 0.0 <= float(fraction) <= 1.0:
        raise InputError(f"fraction must be in [0, 1], got {fraction!r}")
    rng = as_rng(rng)
    P, M = S.shape
    m = M // 2
    mask = np.zeros((P, m), bool)
    n_bad = int(round(fraction * P))
    rows = rng.choice(P, size=n_bad, replace=False) if n_bad else np.zeros(0, int)
    if kind == "swap" and points is None:
        choices = np.array([1])
    else:
        choices = np.arange(m) if points is None else np.asarray(points, int)
    if np.any((choices < 0) | (choices >= m)):
        raise InputError(f"points must index the {m} image points, got {list(choices)}")
    for r in rows:
        p = int(rng.choice(choices))
        other = 0 if (kind == "swap" and p == 1 and points is None) else None
        corrupt_point(S[r], p, kind, rng, offset_px=offset_px, lost_value=lost_value, other=other)
        mask[r, p] = True
    return S, mask


class Tracker:
    """Reads features from true projections: noise, visibility losses and outliers."""

    def __init__(self, settings: TrackerSettings | None = None) -> None:
        self.settings = settings or TrackerSettings()

    def read(
        self,
        s_true: Array,
        visible: NDArray[np.bool_],
        rng: np.random.Generator,
        *,
        outliers: bool = True,
    ) -> tuple[Array, NDArray[np.bool_]]:
        """One reading of the target.

        Parameters
        ----------
        s_true : array (M,)
            True projections in pixels.
        visible : bool array (m,)
            Ground-truth visibility (in front, inside the image, not occluded).
        rng : numpy.random.Generator
        outliers : bool
            Whether this frame may carry an injected outlier (a scenario can start them late).

        Returns
        -------
        s : array (M,)
            The reading: noisy, NaN where not tracked, with injected outliers.
        outlier : bool array (m,)
            Which points were corrupted by an injected outlier (ground truth, for judging).
        """
        st = self.settings
        s = s_true + (rng.normal(0.0, st.noise_px, s_true.shape) if st.noise_px > 0 else 0.0)
        m = len(s) // 2
        s = s.copy()
        lost = ~visible
        lost_idx = np.repeat(lost, 2)
        s[lost_idx] = np.nan
        outlier = np.zeros(m, bool)
        if outliers and st.outlier_rate > 0 and rng.random() < st.outlier_rate:
            tracked = np.flatnonzero(visible)
            if len(tracked):
                p = int(rng.choice(tracked))
                kind = str(rng.choice(list(st.outlier_types)))
                corrupt_point(s, p, kind, rng, offset_px=st.offset_px, lost_value=st.lost_value)
                outlier[p] = True
        return s, outlier
