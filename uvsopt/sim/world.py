"""One object tying robot, camera, scene and tracker together; and the simulated system.

:class:`World` answers ground-truth questions (camera pose, true features, true Jacobian,
occlusion) for generating data and judging runs. :class:`SimulatedSystem` is what a controller
talks to: it implements the two small protocols of :mod:`uvsopt.control.loop` (read joints and
command a step; read features) and records the ground truth of every step for the judge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng
from uvsopt.constraints import polygon_signed_distance
from uvsopt.sim.camera import CameraMount, PinholeCamera
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Obstacle, Scene
from uvsopt.sim.tracker import Tracker

Array = NDArray[np.float64]


def _median(x: Array) -> float:
    """``np.median`` of a short 1-D array, the same number, without its overhead."""
    v = np.sort(x)
    n = len(v)
    return float(v[n // 2]) if n % 2 else float((v[n // 2 - 1] + v[n // 2]) / 2.0)


@dataclass(frozen=True)
class Reading:
    """One reading of the camera: target features and each obstacle's tracked features."""

    s: Array                       # (M,) measured target features, NaN = not tracked
    s_obstacles: tuple[Array, ...]  # each (2 V_tracked,)
    s_true: Array                  # (M,) true projections (ground truth, for judging)
    outlier: NDArray[np.bool_]     # (m,) injected outliers (ground truth)


@dataclass(frozen=True)
class GroundTruth:
    """What the judge knows about one configuration."""

    camera_pose: Array             # (4, 4) world from camera
    s_true: Array                  # (M,)
    fov_margin_px: Array           # (m,) distance of each true point to the image border
    occluded: NDArray[np.bool_]    # (m,) hidden by an obstacle
    occlusion_margin_px: float     # min signed image distance of a target point to an obstacle
    in_front: NDArray[np.bool_]    # (m,)


class World:
    """The simulated eye-in-hand world. Data only: never hand it to a controller."""

    def __init__(
        self,
        robot: Robot,
        camera: PinholeCamera,
        scene: Scene,
        *,
        mount: CameraMount | None = None,
        tracker: Tracker | None = None,
    ) -> None:
        self.robot = robot
        self.camera = camera
        self.scene = scene
        self.mount = mount or CameraMount()
        self.tracker = tracker or Tracker()
        self._link_from_camera = self.mount.link_from_camera

    def with_obstacles(self, obstacles: tuple[Obstacle, ...]) -> World:
        """This world (robot, camera, target, mount, tracker) with ``obstacles`` instead of its
        own."""
        return World(self.robot, self.camera, Scene(self.scene.target, tuple(obstacles)),
                     mount=self.mount, tracker=self.tracker)

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    @property
    def n_features(self) -> int:
        return 2 * self.scene.n_points

    @property
    def obstacle_sizes(self) -> tuple[int, ...]:
        """Number of tracked vertices of each obstacle."""
        return tuple(len(o.tracked) for o in self.scene.obstacles)

    def camera_pose(self, q: Array) -> Array:
        """World-from-camera transform (4, 4), optical axis +z."""
        return self.robot.frame_pose(q, self.mount.link) @ self._link_from_camera

    def true_features(self, q: Array) -> Array:
        """True projections (M,) of the target points, pixels (NaN behind the camera)."""
        return self.camera.project_world(self.scene.target, self.camera_pose(q)).ravel()

    def true_obstacle_features(self, q: Array) -> tuple[Array, ...]:
        """True projections of each obstacle's tracked vertices, each (2 V_tracked,)."""
        T = self.camera_pose(q)
        return tuple(
            self.camera.project_world(o.tracked_points, T).ravel() for o in self.scene.obstacles
        )

    def true_jacobian(self, q: Array, eps: float = 1e-6) -> Array:
        """The true visual-motor Jacobian (M, N) by central differences of the projection."""
        q = as_array(q, "q", (self.n_joints,))
        J = np.empty((self.n_features, self.n_joints))
        for j in range(self.n_joints):
            dq = np.zeros(self.n_joints)
            dq[j] = eps
            J[:, j] = (self.true_features(q + dq) - self.true_features(q - dq)) / (2 * eps)
        return J

    def true_obstacle_jacobians(self, q: Array, eps: float = 1e-6) -> tuple[Array, ...]:
        """True Jacobians of each obstacle's features, each (2 V_tracked, N)."""
        cols = []
        for j in range(self.n_joints):
            dq = np.zeros(self.n_joints)
            dq[j] = eps
            plus, minus = self.true_obstacle_features(q + dq), self.true_obstacle_features(q - dq)
            cols.append([(p - m) / (2 * eps) for p, m in zip(plus, minus, strict=True)])
        return tuple(
            np.stack([cols[j][k] for j in range(self.n_joints)], axis=1)
            for k in range(len(self.scene.obstacles))
        )

    def ground_truth(self, q: Array) -> GroundTruth:
        """Camera pose, true features, FOV margins and occlusion at ``q``."""
        T = self.camera_pose(q)
        R, C = T[:3, :3], T[:3, 3]
        target_cam = (self.scene.target - C) @ R
        in_front = target_cam[:, 2] > 1e-6
        px = self.camera.project(target_cam)
        margin = np.inf
        target_depth = _median(target_cam[:, 2])
        for obs in self.scene.obstacles:
            if len(obs.polygon) < 3:
                continue
            poly_cam = (obs.polygon - C) @ R
            if np.any(poly_cam[:, 2] <= 1e-6) or not np.all(in_front):
                continue
            # An obstacle behind the target plane cannot hide it: only count closer ones.
            if _median(poly_cam[:, 2]) < target_depth:
                d = polygon_signed_distance(px, self.camera.project(poly_cam))[0]
                margin = min(margin, float(np.min(d)))
        occluded = self.scene.occluded(C) & in_front
        return GroundTruth(
            camera_pose=T,
            s_true=px.ravel(),
            fov_margin_px=np.where(in_front, self.camera.fov_margin(px), -np.inf),
            occluded=occluded,
            occlusion_margin_px=margin,
            in_front=in_front,
        )

    def visible(self, q: Array) -> NDArray[np.bool_]:
        """Ground-truth visibility (m,) of each target point: in front, in image, not hidden."""
        gt = self.ground_truth(q)
        px = gt.s_true.reshape(-1, 2)
        border = self.tracker.settings.border_px
        return gt.in_front & self.camera.in_image(px, border) & ~gt.occluded

    def read(
        self, q: Array, rng: np.random.Generator | int | None = None, *, outliers: bool = True
    ) -> Reading:
        """A tracker reading at ``q``: noisy target and obstacle features with outliers."""
        rng = as_rng(rng)
        gt = self.ground_truth(q)
        px = gt.s_true.reshape(-1, 2)
        border = self.tracker.settings.border_px
        visible = gt.in_front & self.camera.in_image(px, border) & ~gt.occluded
        s, outlier = self.tracker.read(gt.s_true, visible, rng, outliers=outliers)
        noise = self.tracker.settings.noise_px
        obstacles = []
        for so in self.true_obstacle_features(q):
            so = so + (rng.normal(0.0, noise, so.shape) if noise > 0 else 0.0)
            seen = self.camera.in_image(so.reshape(-1, 2))
            so[np.repeat(~seen, 2)] = np.nan
            obstacles.append(so)
        return Reading(s=s, s_obstacles=tuple(obstacles), s_true=gt.s_true, outlier=outlier)


@dataclass
class StepRecord:
    """Ground truth of one executed step, recorded by the simulated system for the judge."""

    q: Array
    s: Array
    s_true: Array
    camera_pose: Array
    occluded: NDArray[np.bool_]
    fov_margin_px: Array
    occlusion_margin_px: float
    commanded_outside_limits: bool


@dataclass
class SimulatedSystem:
    """The simulated arm and camera as a controller sees them (the loop's two protocols).

    ``read_joints``/``command`` are the arm; ``read_features``/``read_obstacle_features`` the
    camera. Commands are clipped to the joint limits as a real arm's controller would, and a
    command that asked to leave them is counted (a joint-limit violation of the controller).
    """

    world: World
    q: Array
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    joint_noise: float = 0.0
    outlier_start_step: int = 0
    log: list[StepRecord] = field(default_factory=list)
    _last: Reading | None = None

    def __post_init__(self) -> None:
        self.q = as_array(self.q, "q", (self.world.n_joints,), copy=True)
        self.rng = as_rng(self.rng)
        self._record(False)

    def _record(self, outside: bool) -> None:
        self._last = self.world.read(
            self.q, self.rng, outliers=len(self.log) >= self.outlier_start_step
        )
        gt = self.world.ground_truth(self.q)
        self.log.append(
            StepRecord(
                q=self.q.copy(), s=self._last.s.copy(), s_true=gt.s_true,
                camera_pose=gt.camera_pose, occluded=gt.occluded,
                fov_margin_px=gt.fov_margin_px, occlusion_margin_px=gt.occlusion_margin_px,
                commanded_outside_limits=outside,
            )
        )

    # --- arm protocol -------------------------------------------------------------------
    def read_joints(self) -> Array:
        q = self.q.copy()
        if self.joint_noise > 0:
            q += self.rng.normal(0.0, self.joint_noise, q.shape)
        return q

    def command(self, dq: Array) -> None:
        dq = as_array(dq, "dq", (self.world.n_joints,))
        target = self.q + dq
        robot = self.world.robot
        outside = bool(np.any(target < robot.lower - 1e-9) or np.any(target > robot.upper + 1e-9))
        self.q = np.clip(target, robot.lower, robot.upper)
        self._record(outside)

    # --- camera protocol ----------------------------------------------------------------
    @property
    def last_reading(self) -> Reading:
        """The reading at the current configuration (recorded at every command)."""
        if self._last is None:  # pragma: no cover - set in __post_init__
            raise RuntimeError("SimulatedSystem has no reading yet")
        return self._last

    def read_features(self) -> Array:
        return self.last_reading.s.copy()

    def read_obstacle_features(self) -> tuple[Array, ...]:
        return tuple(s.copy() for s in self.last_reading.s_obstacles)
