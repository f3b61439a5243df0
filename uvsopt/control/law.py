"""The uncalibrated visual servoing law (docs/method.md section 1, (4.3)).

One discrete step is ``dq = -lambda * pinv(J) @ (s - s_goal)``. Rows whose features are not
tracked (NaN) are left out of the step rather than fed in as numbers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive

Array = NDArray[np.float64]


def uvs_step(
    J: Array,
    s: Array,
    s_goal: Array,
    gain: float = 0.3,
    *,
    max_step: float | None = None,
    rcond: float = 1e-6,
) -> Array:
    """One step of the pseudo-inverse UVS law.

    Parameters
    ----------
    J : array (M, N)
        Estimated visual-motor Jacobian.
    s, s_goal : array (M,)
        Current and goal features in pixels; NaN coordinates are left out.
    gain : float
        The gain lambda (0 < lambda <= 1 for a discrete step).
    max_step : float, optional
        If given, the step is scaled down so that its largest joint change is at most this
        (radians); the direction is kept.
    rcond : float
        Relative cut-off of small singular values in the pseudo-inverse.

    Returns
    -------
    dq : array (N,)
    """
    J = as_array(J, "J", (None, None))
    M, N = J.shape
    s = as_array(s, "s", (M,), allow_nan=True)
    s_goal = as_array(s_goal, "s_goal", (M,))
    check_positive(gain, "gain")
    if max_step is not None:
        check_positive(max_step, "max_step")
    return uvs_step_unchecked(J, s, s_goal, gain, max_step, rcond)


def uvs_step_unchecked(
    J: Array, s: Array, s_goal: Array, gain: float, max_step: float | None = None,
    rcond: float = 1e-6,
) -> Array:
    """:func:`uvs_step` of float arrays ``J`` (M, N), ``s``, ``s_goal`` (M,), unchecked.

    The planner's hot path: the caller guarantees the shapes and a positive gain and step.
    """
    e = s - s_goal
    rows = np.isfinite(e) & np.isfinite(J).all(axis=1)
    if rows.all():
        A = J
    elif rows.any():
        A, e = J[rows], e[rows]
    else:
        return np.zeros(J.shape[1])
    # numpy.linalg.pinv's arithmetic, without its wrappers (this runs at every planner step).
    u, sv, vt = np.linalg.svd(A, full_matrices=False)
    large = sv > rcond * np.max(sv)
    sv = np.divide(1.0, sv, where=large, out=sv)
    sv[~large] = 0.0
    dq = -gain * (np.matmul(vt.T, np.multiply(sv[:, None], u.T)) @ e)
    if max_step is not None:
        peak = float(np.max(np.abs(dq)))
        if peak > max_step:
            dq *= max_step / peak
    return dq


def image_error_rms(s: Array, s_goal: Array) -> float:
    """RMS over tracked points of the point-to-goal distance in pixels (NaN if none tracked)."""
    d = (np.asarray(s, float) - np.asarray(s_goal, float)).reshape(-1, 2)
    per_point = np.sqrt((d**2).sum(axis=1))
    per_point = per_point[np.isfinite(per_point)]
    n = len(per_point)
    # (the sum over n is np.mean's own arithmetic, without its dispatch)
    return float(np.sqrt(np.add.reduce(per_point**2) / n)) if n else float("nan")
