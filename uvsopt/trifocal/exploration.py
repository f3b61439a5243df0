"""Exploration around the start: small joint motions recorded before the trifocal servo runs.

Controller side: the arm and the camera are driven through their protocols only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng, check_positive
from uvsopt.control.protocols import Arm, Camera

__all__ = ["ExplorationReadings", "explore_start"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ExplorationReadings:
    """Readings of small motions around the start: joints (P, N) and images (P, M)."""

    q: Array
    s: Array


def explore_start(
    arm: Arm,
    camera: Camera,
    n_samples: int,
    radius: float,
    *,
    max_step: float = 0.02,
    rng: Any = None,
) -> ExplorationReadings:
    """Record ``n_samples`` readings of a random walk in ``q0 +- radius``, then return to q0.

    Controller side: the arm and the camera are driven through their protocols only.

    Parameters
    ----------
    arm, camera : Arm, Camera
    n_samples : int
        Readings to record (the start reading is the first).
    radius : float
        Half-width (rad) of the joint box around the start that the walk stays in.
    max_step : float
        Largest joint change per move (rad).
    rng : numpy.random.Generator, int or None

    Returns
    -------
    ExplorationReadings
    """
    check_positive(n_samples, "n_samples", integer=True)
    check_positive(radius, "radius")
    check_positive(max_step, "max_step")
    gen = as_rng(rng)
    q0 = np.asarray(arm.read_joints(), float)
    Q, S = [q0.copy()], [np.asarray(camera.read_features(), float)]
    target = q0 + gen.uniform(-radius, radius, q0.shape)
    while len(Q) < n_samples:
        q = Q[-1]
        d = target - q
        peak = float(np.max(np.abs(d)))
        if peak <= max_step:
            step = d
            target = q0 + gen.uniform(-radius, radius, q0.shape)
        else:
            step = d * (max_step / peak)
        arm.command(step)
        Q.append(np.asarray(arm.read_joints(), float))
        S.append(np.asarray(camera.read_features(), float))
    back = q0 - np.asarray(arm.read_joints(), float)
    while np.max(np.abs(back)) > 1e-12:
        peak = float(np.max(np.abs(back)))
        arm.command(back * min(1.0, max_step / peak))
        back = q0 - np.asarray(arm.read_joints(), float)
        if peak <= max_step:
            break
    return ExplorationReadings(np.array(Q), np.array(S))

