"""What the loop servoes on: a feature model maps each camera reading to features and says how
far they are from the goal, which units of them were measured, and when they have settled.

:class:`ImagePoints` is the model of image-point features (a unit is one point, two
coordinates, lost or replaced together). The trifocal servo plugs in its tensor features
(:class:`uvsopt.trifocal.servo.TensorFeatures`, a unit is one tensor element).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from uvsopt.control.law import image_error_rms
from uvsopt.control.sources import JacobianEstimate, measured_points
from uvsopt.control.stopping import ReadingSummary

__all__ = ["FeatureModel", "ImagePoints"]

Array = NDArray[np.float64]


@runtime_checkable
class FeatureModel(Protocol):
    """Features from camera readings, and what the stopping rules need to know of them."""

    def features(self, reading: Array) -> Array:
        """The features (F,) of one camera reading (NaN where not known)."""
        ...

    def summarize(self, f: Array, est: JacobianEstimate, f_goal: Array,
                  tol_px: float) -> ReadingSummary:
        """The reading's features ``f`` and the source's estimate, as the rules see them."""
        ...


class ImagePoints:
    """Image points ``[u1, v1, u2, v2, ...]``: the reading is the features.

    The error is the RMS point-to-goal distance of the features servoed on (outlier points
    replaced); a point is measured when tracked and not replaced, and the measured points alone
    decide whether the goal is reached.
    """

    unit_size = 2

    def features(self, reading: Array) -> Array:
        """The reading itself."""
        return reading

    def summarize(self, f: Array, est: JacobianEstimate, f_goal: Array,
                  tol_px: float) -> ReadingSummary:
        """Error of ``est.s``, measured points of ``f``, and whether those are at the goal."""
        measured = measured_points(f, est.replaced)
        sel = np.repeat(measured, 2)
        at_goal = bool(measured.any() and image_error_rms(f[sel], f_goal[sel]) < tol_px)
        return ReadingSummary(image_error_rms(est.s, f_goal), bool(np.isfinite(est.s).any()),
                              int(measured.sum()), measured.size, at_goal)
