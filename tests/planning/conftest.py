"""A synthetic visual-motor world for the planner tests, built with numpy only.

Three joints move an eye-in-hand camera over a planar square target (four points, 640 x 480
image) below a triangular obstacle closer to the camera: the obstacle's image moves faster than
the target's (parallax), so joint 0 sweeps it across the target's top row. The straight path
from ``Q_START`` to ``Q_GOAL`` therefore occludes the target; going round (joint 1) does not.
With ``band=True`` the obstacle's image follows the target in v, so every path from
``q0 < 0`` to ``q0 > 0`` crosses the occlusion: the free space is disconnected.

The planner sees only the databases sampled from these maps; the tests judge its paths with
the maps themselves (the ground truth).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from uvsopt.constraints import violations
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning import UVSPlannerSettings, VisualMotorSpace
from uvsopt.problem import VisualMotorProblem

# The projective tests share pinhole_world.py; pytest's importlib mode does not put this
# folder on sys.path by itself.
sys.path.insert(0, str(Path(__file__).resolve().parent))

IMAGE = (640.0, 480.0)
LOWER = np.array([-1.0, -1.0, -1.0])
UPPER = np.array([1.0, 1.0, 1.0])
Q_START = np.array([-0.6, 0.0, 0.0])
Q_GOAL = np.array([0.6, 0.05, 0.2])
_SQUARE = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
_TRIANGLE = np.array([[0, -1], [0.9, 0.6], [-0.9, 0.6]], dtype=float)


def _centre(q: np.ndarray) -> np.ndarray:
    return np.stack(
        [320 + 200 * q[:, 0] + 20 * q[:, 1] * q[:, 2], 240 + 160 * q[:, 1] - 15 * q[:, 0] ** 2],
        axis=1,
    )


def target_features(q: np.ndarray) -> np.ndarray:
    """True target image (B, 8) at joints (B, 3) (or (8,) at (3,))."""
    q2 = np.atleast_2d(q)
    r = 50 * (1 + 0.25 * q2[:, 2])
    th = 0.3 * q2[:, 2]
    c, s = np.cos(th), np.sin(th)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    pts = _centre(q2)[:, None, :] + r[:, None, None] * np.einsum("bij,pj->bpi", R, _SQUARE)
    out = pts.reshape(len(q2), -1)
    return out[0] if np.ndim(q) == 1 else out


def obstacle_features(q: np.ndarray, band: bool = False) -> np.ndarray:
    """True obstacle image (B, 6) at joints (B, 3) (or (6,) at (3,))."""
    q2 = np.atleast_2d(q)
    c = _centre(q2) + np.stack(
        [320 * q2[:, 0], -50 + (0.0 if band else 260.0) * q2[:, 1]], axis=1
    )
    out = (c[:, None, :] + 40 * _TRIANGLE[None]).reshape(len(q2), -1)
    return out[0] if np.ndim(q) == 1 else out


def true_violations(q: np.ndarray, band: bool = False, slack: float = 0.0, margin: float = 0.05):
    """Ground-truth constraint check at q, with the safety distances reduced by ``slack``."""
    return violations(
        target_features(q), [obstacle_features(q, band)], IMAGE, 10.0 - slack, 10.0 - slack,
        q=q, lower=LOWER, upper=UPPER, joint_margin=margin,
    )


def make_databases(
    n: int = 1200,
    seed: int = 0,
    noise: float = 0.3,
    outliers: float = 0.0,
    band: bool = False,
) -> tuple[VisualMotorDatabase, VisualMotorDatabase, np.ndarray]:
    """Target and obstacle databases from random exploration; returns (D_T, D_O, outlier mask).

    ``outliers``: fraction of samples with one target point lost (NaN) or offset by 100 px
    (half each), the source's type 1 and type 2. Obstacle vertices outside the image are not
    tracked (NaN), as with a real tracker.
    """
    rng = np.random.default_rng(seed)
    Q = rng.uniform(LOWER, UPPER, (n, 3))
    S = target_features(Q) + rng.normal(0, noise, (n, 8))
    O = obstacle_features(Q, band) + rng.normal(0, noise, (n, 6))
    uv = O.reshape(n, 3, 2)
    outside = (uv < 0).any(axis=2) | (uv[..., 0] > IMAGE[0]) | (uv[..., 1] > IMAGE[1])
    uv[outside] = np.nan
    bad = rng.random(n) < outliers
    lost = rng.random(n) < 0.5
    point = rng.integers(0, 4, n)
    for i in np.flatnonzero(bad):
        cols = slice(2 * point[i], 2 * point[i] + 2)
        if lost[i]:
            S[i, cols] = np.nan
        else:
            S[i, 2 * point[i]] += 100.0
    target = VisualMotorDatabase(3, 8)
    target.extend(Q, S)
    obstacle = VisualMotorDatabase(3, 6)
    obstacle.extend(Q, O)
    return target, obstacle, bad


class World:
    """The test world: its maps (ground truth), limits and databases.

    ``clean``, ``outliers`` (20 % of the samples with a lost or offset target point) and
    ``band`` (disconnected free space) are (D_T, D_O) pairs of 1,200 samples.
    """

    image = IMAGE
    lower = LOWER
    upper = UPPER
    q_start = Q_START
    q_goal = Q_GOAL
    target_features = staticmethod(target_features)
    obstacle_features = staticmethod(obstacle_features)
    true_violations = staticmethod(true_violations)
    make_databases = staticmethod(make_databases)

    def __init__(self, clean, outliers, band) -> None:
        self.clean, self.outliers, self.band = clean, outliers, band


@pytest.fixture(scope="session")
def world() -> World:
    clean = make_databases(seed=0)[:2]
    dirty = make_databases(seed=1, outliers=0.2)[:2]
    band = make_databases(seed=2, band=True)[:2]
    return World(clean=clean, outliers=dirty, band=band)


class ToyArm:
    """The world side: joints, commands clipped to the limits, noisy readings of the true maps."""

    def __init__(self, world: World, q: np.ndarray, seed: int = 0, band: bool = False) -> None:
        self.world, self.q, self.band = world, np.array(q, float), band
        self.rng = np.random.default_rng(seed)
        self.visited = [self.q.copy()]

    def read_joints(self) -> np.ndarray:
        return self.q.copy()

    def command(self, dq: np.ndarray) -> None:
        self.q = np.clip(self.q + dq, self.world.lower, self.world.upper)
        self.visited.append(self.q.copy())

    def read_features(self) -> np.ndarray:
        return self.world.target_features(self.q) + self.rng.normal(0.0, 0.2, 8)

    def read_obstacle_features(self) -> tuple[np.ndarray, ...]:
        o = self.world.obstacle_features(self.q, self.band) + self.rng.normal(0.0, 0.2, 6)
        uv = o.reshape(3, 2)
        out = (uv < 0).any(axis=1) | (uv[:, 0] > self.world.image[0]) | (
            uv[:, 1] > self.world.image[1])
        uv[out] = np.nan
        return (uv.ravel(),)


@pytest.fixture
def toy_arm(world: World):
    """``toy_arm(q, seed=0, band=False)``: the world's arm and camera at joints ``q``."""
    return lambda q, seed=0, band=False: ToyArm(world, q, seed, band)


@pytest.fixture(scope="module")
def problem(world: World) -> VisualMotorProblem:
    """The clean world as a planning problem (target, triangle, joint box, image)."""
    dt, do = world.clean
    return VisualMotorProblem(dt, [do], world.lower, world.upper, world.image)


@pytest.fixture(scope="module")
def space(problem: VisualMotorProblem) -> VisualMotorSpace:
    """The planner's space on ``problem`` with the tests' small neighbourhoods (K = 30)."""
    return VisualMotorSpace.from_problem(problem, UVSPlannerSettings(k=30))
