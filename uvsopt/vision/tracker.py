"""The tracker protocol of the vision front end: an image in, a feature vector s out."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@runtime_checkable
class FeatureTracker(Protocol):
    """Turns camera frames into image features, one frame after the other.

    ``track(image)`` returns s of shape (M,) = ``[u1, v1, u2, v2, ...]`` in pixels (OpenCV's
    convention: pixel (row i, column j) centred at (j, i)); NaN for a point not seen in this
    frame. ``n_features`` is M.
    """

    @property
    def n_features(self) -> int: ...

    def track(self, image: Any) -> Array: ...
