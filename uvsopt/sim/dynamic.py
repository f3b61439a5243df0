"""Obstacles that appear or move during a run: their schedule, and the simulated system with them.

A scene so far was frozen: every obstacle there from the first frame and in every memory. Here
an obstacle may

- **appear** at a step (``appear_step``): before it, it is not in the scene (it hides nothing and
  its tracked vertices read NaN);
- **slide in** (``slide_from``, ``slide_steps``): from its place offset by ``slide_from`` it moves
  linearly to its place over ``slide_steps`` steps, usually from outside the view, so that its
  vertices enter the image one by one;
- **keep moving** (``velocity``): after the slide, it translates by ``velocity`` every step.

Steps are the simulated system's commands (step 0 is the reading before the first command).
:class:`ChangingSystem` is :class:`~uvsopt.sim.world.SimulatedSystem` with such obstacles: it
moves them before every reading and records, per step, whether each is present and fully in
view (ground truth, for the judge). The obstacles with a schedule come after the static ones in
every reading, as the decision side has memories only of the static ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, as_rng
from uvsopt.errors import InputError
from uvsopt.sim.scene import Obstacle, Scene
from uvsopt.sim.world import Reading, SimulatedSystem, StepRecord, World

__all__ = ["ChangingSystem", "ObstacleMotion", "obstacle_at", "split_world"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ObstacleMotion:
    """When an obstacle appears and how it moves (world frame, metres, steps).

    Attributes
    ----------
    appear_step : int
        First step at which the obstacle is in the scene (0: from the start).
    slide_from : array (3,)
        Offset (m) of where it appears from its final place; zero: placed there.
    slide_steps : int
        Steps of the slide from ``place + slide_from`` to ``place`` (0: no slide).
    velocity : array (3,)
        Translation (m per step) after the slide ends; zero: it stays.
    """

    appear_step: int = 0
    slide_from: Array = field(default_factory=lambda: np.zeros(3))
    slide_steps: int = 0
    velocity: Array = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if isinstance(self.appear_step, bool) or not isinstance(self.appear_step, int) or (
                self.appear_step < 0):
            raise InputError(f"appear_step must be an integer >= 0, got {self.appear_step!r}")
        if isinstance(self.slide_steps, bool) or not isinstance(self.slide_steps, int) or (
                self.slide_steps < 0):
            raise InputError(f"slide_steps must be an integer >= 0, got {self.slide_steps!r}")
        object.__setattr__(self, "slide_from", as_array(self.slide_from, "slide_from", (3,),
                                                        copy=True))
        object.__setattr__(self, "velocity", as_array(self.velocity, "velocity", (3,),
                                                      copy=True))

    @property
    def dynamic(self) -> bool:
        """Whether the obstacle is not simply there, still, from the start."""
        return bool(self.appear_step > 0 or np.any(self.slide_from) or np.any(self.velocity))

    @property
    def in_place_step(self) -> int:
        """The step at which the slide ends."""
        return self.appear_step + self.slide_steps

    def offset(self, step: int) -> Array | None:
        """Translation (3,) of the obstacle from its place at ``step``; None before it appears."""
        if step < self.appear_step:
            return None
        if step < self.in_place_step:
            frac = (step - self.appear_step) / self.slide_steps
            return (1.0 - frac) * self.slide_from
        return (step - self.in_place_step) * self.velocity


def obstacle_at(obstacle: Obstacle, motion: ObstacleMotion, step: int) -> Obstacle | None:
    """The obstacle where it is at ``step`` (None: not in the scene yet)."""
    off = motion.offset(step)
    if off is None:
        return None
    return Obstacle(obstacle.polygon + off, obstacle.tracked, name=obstacle.name)


def split_world(world: World, motions: Sequence[ObstacleMotion]) -> tuple[World, list[int]]:
    """The world of the static obstacles only (what exploration sees), and the dynamic ones.

    Returns
    -------
    World
        The same robot, camera, mount and tracker, with only the obstacles whose motion is
        not :attr:`ObstacleMotion.dynamic`.
    list of int
        Indices (in ``world.scene.obstacles``) of the dynamic obstacles.
    """
    if len(motions) != len(world.scene.obstacles):
        raise InputError(f"motions must hold one ObstacleMotion per obstacle "
                         f"({len(world.scene.obstacles)}), got {len(motions)}")
    dynamic = [i for i, m in enumerate(motions) if m.dynamic]
    static = tuple(o for i, o in enumerate(world.scene.obstacles) if i not in dynamic)
    return world.with_obstacles(static), dynamic


@dataclass
class ObstacleRecord:
    """Ground truth of the dynamic obstacles at one step (for the judge)."""

    present: NDArray[np.bool_]       # (K_dyn,) in the scene
    in_view: NDArray[np.bool_]       # (K_dyn,) every tracked vertex projects inside the image
    s_true: tuple[Array, ...]        # each (2 V_k,) true projections (NaN when absent)


class ChangingSystem(SimulatedSystem):
    """The simulated arm and camera, with obstacles that appear and move (see the module notes).

    Parameters
    ----------
    world : World
        The world of the static obstacles (:func:`split_world`).
    q : array (N,)
        Start joints.
    obstacles : sequence of Obstacle
        The dynamic obstacles at their place.
    motions : sequence of ObstacleMotion
        One per dynamic obstacle.
    rng, joint_noise, outlier_start_step
        As for :class:`SimulatedSystem`.
    placers : sequence of callables ``q -> Obstacle`` (or None), optional
        Per dynamic obstacle: called with the true joints at the step it appears, its return
        is the obstacle at its place from then on (a scenario that puts it on the arm's way).

    ``read_obstacle_features`` returns the static obstacles' vertices, then the dynamic ones'
    (NaN while absent or out of the image). ``obstacle_log[t]`` is the dynamic obstacles' ground
    truth at reading ``t`` (the same rows as ``log``).
    """

    def __init__(self, world: World, q: Array, obstacles: Sequence[Obstacle],
                 motions: Sequence[ObstacleMotion], *,
                 rng: np.random.Generator | int | None = None, joint_noise: float = 0.0,
                 outlier_start_step: int = 0,
                 placers: Sequence[Callable[[Array], Obstacle] | None] = ()) -> None:
        if len(obstacles) != len(motions):
            raise InputError(f"motions must hold one ObstacleMotion per obstacle "
                             f"({len(obstacles)}), got {len(motions)}")
        self.base_world = world
        self.dynamic_obstacles = tuple(obstacles)
        self.placers = list(placers) + [None] * (len(obstacles) - len(placers))
        self.motions = tuple(motions)
        self.obstacle_log: list[ObstacleRecord] = []
        # A world of its own: its scene is changed before every reading.
        own = World(world.robot, world.camera, world.scene, mount=world.mount,
                    tracker=world.tracker)
        super().__init__(own, q, rng=as_rng(rng), joint_noise=joint_noise,
                         outlier_start_step=outlier_start_step)

    @property
    def step(self) -> int:
        """Index of the current reading (0 before the first command)."""
        return len(self.log) - 1

    def scene_at(self, step: int) -> tuple[Scene, list[int]]:
        """The scene at ``step`` and which dynamic obstacles are in it."""
        static = self.base_world.scene.obstacles
        present, placed = [], []
        for k, (o, m) in enumerate(zip(self.dynamic_obstacles, self.motions, strict=True)):
            now = obstacle_at(o, m, step)
            if now is not None:
                present.append(k)
                placed.append(now)
        return Scene(self.base_world.scene.target, (*static, *placed)), present

    def _record(self, outside: bool) -> None:
        step = len(self.log)
        for k, placer in enumerate(self.placers):
            if placer is not None and step == self.motions[k].appear_step:
                # Placed where it is put at the step it appears (e.g. on the arm's way).
                obstacles = list(self.dynamic_obstacles)
                obstacles[k] = placer(self.q.copy())
                self.dynamic_obstacles = tuple(obstacles)
        scene, present = self.scene_at(step)
        self.world.scene = scene
        reading = self.world.read(self.q, self.rng,
                                  outliers=len(self.log) >= self.outlier_start_step)
        n_static = len(self.base_world.scene.obstacles)
        static_s = reading.s_obstacles[:n_static]
        dyn_s: list[Array] = []
        true_all = self.world.true_obstacle_features(self.q)
        dyn_true: list[Array] = []
        in_view = np.zeros(len(self.dynamic_obstacles), bool)
        for k, o in enumerate(self.dynamic_obstacles):
            if k in present:
                j = n_static + present.index(k)
                dyn_s.append(reading.s_obstacles[j])
                dyn_true.append(true_all[j])
                in_view[k] = bool(self.world.camera.in_image(true_all[j].reshape(-1, 2)).all())
            else:
                dyn_s.append(np.full(2 * len(o.tracked), np.nan))
                dyn_true.append(np.full(2 * len(o.tracked), np.nan))
        self._last = Reading(s=reading.s, s_obstacles=(*static_s, *dyn_s),
                             s_true=reading.s_true, outlier=reading.outlier)
        gt = self.world.ground_truth(self.q)
        self.log.append(StepRecord(
            q=self.q.copy(), s=reading.s.copy(), s_true=gt.s_true, camera_pose=gt.camera_pose,
            occluded=gt.occluded, fov_margin_px=gt.fov_margin_px,
            occlusion_margin_px=gt.occlusion_margin_px, commanded_outside_limits=outside,
        ))
        is_present = np.zeros(len(self.dynamic_obstacles), bool)
        is_present[present] = True
        self.obstacle_log.append(ObstacleRecord(is_present, in_view, tuple(dyn_true)))

    def fully_in_view_step(self, k: int = 0) -> int | None:
        """First reading at which dynamic obstacle ``k`` was fully in view (None: never)."""
        for t, rec in enumerate(self.obstacle_log):
            if rec.in_view[k]:
                return t
        return None
