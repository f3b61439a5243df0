"""Random exploration: the simulated robot moves through random joint targets and records.

The source fills its visual-motor memory this way (10 Hz, about 3,000 samples in 5 minutes).
Readings go through the tracker (noise, losses, outliers), and the joints are stored as read
(with the joint-reading noise, when there is any), as a real exploration's would.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng, check_positive
from uvsopt.errors import InputError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.sim.world import World

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Exploration:
    """The readings of one exploration, aligned on q."""

    q: Array                         # (P, N) joints as read (with the joint-reading noise)
    s: Array                         # (P, M) target readings
    s_obstacles: tuple[Array, ...]   # each (P, 2 V_tracked)
    s_true: Array                    # (P, M) ground truth
    outlier: NDArray[np.bool_]       # (P, m) injected tracker outliers (ground truth)
    q_true: Array                    # (P, N) true joints (ground truth, for judging only)

    def databases(self, repeat_tol: float = 1e-6) -> tuple[VisualMotorDatabase,
                                                           list[VisualMotorDatabase]]:
        """The target database and one database per obstacle, sharing their q."""
        N, M = self.q.shape[1], self.s.shape[1]
        target = VisualMotorDatabase(N, M, repeat_tol=repeat_tol)
        target.extend(self.q, self.s)
        obstacles = []
        for so in self.s_obstacles:
            db = VisualMotorDatabase(N, so.shape[1], repeat_tol=repeat_tol)
            db.extend(self.q, so)
            obstacles.append(db)
        return target, obstacles


def explore(
    world: World,
    q_center: Array,
    radius: float | Sequence[float],
    n_samples: int,
    *,
    rate_hz: float = 10.0,
    speed: float = 0.3,
    joint_margin: float = 0.05,
    joint_noise: float = 0.0,
    rng: np.random.Generator | int | None = None,
    progress: bool = False,
) -> Exploration:
    """Move through random joint targets within ``q_center +- radius`` and record readings.

    Parameters
    ----------
    world : World
        The simulated world (data only).
    q_center : array (N,)
        Centre of the explored box of joint space.
    radius : float or array (N,)
        Half-width of the box in radians (intersected with the joint limits less the margin).
    n_samples : int
        Number of readings to record.
    rate_hz, speed : float
        Recording rate and joint speed (rad/s, infinity norm): one reading every
        ``speed / rate_hz`` radians of motion.
    joint_margin : float
        Distance (rad) kept from the joint limits.
    joint_noise : float
        Standard deviation (rad) of the noise on each recorded joint reading: the memory
        stores the joints as read, not the true ones.
    rng : Generator, int or None
    progress : bool
        Show a progress bar.
    """
    rng = as_rng(rng)
    N = world.n_joints
    qc = as_array(q_center, "q_center", (N,))
    r = np.broadcast_to(np.asarray(radius, float), (N,))
    if np.any(r <= 0) or not np.all(np.isfinite(r)):
        raise InputError(f"radius must be positive and finite, got {np.asarray(radius).tolist()}")
    check_positive(n_samples, "n_samples", integer=True)
    check_positive(rate_hz, "rate_hz")
    check_positive(speed, "speed")
    check_positive(joint_noise, "joint_noise", allow_zero=True)
    lo = np.maximum(qc - r, world.robot.lower + joint_margin)
    hi = np.minimum(qc + r, world.robot.upper - joint_margin)
    if np.any(lo >= hi):
        raise InputError("q_center +- radius does not intersect the joint limits less the margin")
    step = speed / rate_hz
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_samples, desc="exploring", unit="sample", leave=False)
    Q, QT, S, ST, OUT = [], [], [], [], []
    SO: list[list[Array]] = [[] for _ in world.scene.obstacles]
    q = np.clip(qc, lo, hi)
    goal = rng.uniform(lo, hi)
    while len(Q) < n_samples:
        d = goal - q
        dist = float(np.max(np.abs(d)))
        if dist <= step:
            q = goal
            goal = rng.uniform(lo, hi)
        else:
            q = q + d * (step / dist)
        reading = world.read(q, rng)
        Q.append(q + rng.normal(0.0, joint_noise, N) if joint_noise > 0 else q.copy())
        QT.append(q.copy())
        S.append(reading.s)
        ST.append(reading.s_true)
        OUT.append(reading.outlier)
        for k, so in enumerate(reading.s_obstacles):
            SO[k].append(so)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return Exploration(
        q=np.array(Q), s=np.array(S), s_obstacles=tuple(np.array(x) for x in SO),
        s_true=np.array(ST), outlier=np.array(OUT), q_true=np.array(QT),
    )
