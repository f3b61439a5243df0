"""Image-based visual servoing with the true depths and intrinsics: the calibrated baseline the
trifocal scenarios compare against (simulator side, it needs the ground truth)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = ["interaction_matrix", "normalised_points"]


def normalised_points(s: Array, cam: Any) -> Array:
    x = np.asarray(s, float).reshape(-1, 2)
    return np.column_stack([(x[:, 0] - cam.cx) / cam.fx, (x[:, 1] - cam.cy) / cam.fy])


def interaction_matrix(x: Array, Z: Array) -> Array:
    """The stacked IBVS interaction matrix (2m, 6) of normalised points (m, 2) at depths Z."""
    u, v = x[:, 0], x[:, 1]
    L = np.zeros((len(x), 2, 6))
    L[:, 0] = np.column_stack([-1 / Z, 0 * u, u / Z, u * v, -(1 + u**2), v])
    L[:, 1] = np.column_stack([0 * u, -1 / Z, v / Z, 1 + v**2, -u * v, -u])
    return L.reshape(-1, 6)
