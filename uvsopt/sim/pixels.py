"""The world through pixels: every reading is a rendered frame run through the vision tracker.

:class:`PixelWorld` is a :class:`~uvsopt.sim.world.World` whose ``read`` renders the camera
image at q (:mod:`uvsopt.sim.renderer`) and tracks it with the robot's own front end
(:class:`uvsopt.vision.AprilTagTracker`, one tag per target point, its centre as the point).
Everything that reads the camera -- the servo, the exploration that builds memories, the
planner's execution, the taught goal image -- then sees features born in the image; nothing is
injected (the ``[tracker]`` table's noise and outliers do not apply to the target). A reading's
``outlier`` flags a tracked point farther than ``outlier_px`` from its true projection: outliers
are counted from the image.

The obstacles' tracked vertices are still read from their projection with the tracker's noise
(they carry no markers).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_rng, check_choice, check_positive
from uvsopt.errors import InputError
from uvsopt.sim.camera import CameraMount, PinholeCamera
from uvsopt.sim.image_faults import ImageFaultLayer
from uvsopt.sim.renderer import RENDERERS, PixelScene, Renderer, make_renderer, pixel_scene
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Scene
from uvsopt.sim.tracker import Tracker
from uvsopt.sim.world import Reading, StepRecord, World
from uvsopt.vision import AprilTagTracker, AprilTagTrackerSettings

__all__ = ["PixelSettings", "PixelWorld", "pixel_world", "pixel_errors", "outlier_labels",
           "contact_sheet"]

Array = NDArray[np.float64]

@dataclass(frozen=True)
class PixelSettings:
    """How the simulated camera renders and tracks (a scenario's ``[pixels]`` table).

    Attributes
    ----------
    renderer : str
        "auto" (MuJoCo if a GL context can be had, else OpenCV), "mujoco" or "opencv".
    tag_size : float
        Tag side in metres; 0: half the smallest distance between two target points.
    detect_every : int
        The tracker detects every this many frames, optical flow in between.
    gate_px : float
        The tracker's association gate.
    outlier_px : float
        A tracked point farther than this from its true projection is an image-born outlier.
    distractors : tuple of (3,) arrays
        World centres of look-alike tags in the target's plane.
    distractor_ids : tuple of int
        Their codes (a target point's code makes a true look-alike).
    cover : array (V, 3) or None
        A world polygon drawn in front of the target that neither the scene's obstacles nor the
        controller know of (a cable, a hand): it covers tags, and the judge does not count it.
    seed : int
        Seed of the background texture.
    obstacle_tag_size : float
        Side (m) of a tag stuck on each tracked obstacle vertex; the tag tracker's centre of it
        is that vertex's reading. 0: the vertices' projections plus the tracker's noise.
    clutter_from_step : int
        0: the cover and distractors are in every frame. k > 0: they are absent from every
        frame (the memory's exploration, the goal image) until :meth:`PixelWorld.begin_servo`,
        and appear in a servo's frames from its k-th reading on (a strip stuck on the target, a
        look-alike laid beside it, while the arm moves).
    hand : array (V, 3) or None
        A world polygon in front of the target shown in the ``hand_frames`` frames from the
        clutter's appearance on (the hand that lays the strip and the look-alike: it covers a
        tag while it passes, so that the tracker has to find that tag again); needs
        ``clutter_from_step`` > 0.
    hand_frames : int
    """

    renderer: str = "auto"
    tag_size: float = 0.0
    detect_every: int = 5
    gate_px: float = 30.0
    outlier_px: float = 3.0
    distractors: tuple[Array, ...] = ()
    distractor_ids: tuple[int, ...] = ()
    cover: Array | None = None
    seed: int = 0
    obstacle_tag_size: float = 0.0
    clutter_from_step: int = 0
    hand: Array | None = None
    hand_frames: int = 3

    def __post_init__(self) -> None:
        check_choice(self.renderer, "pixels.renderer", RENDERERS)
        check_positive(self.tag_size, "pixels.tag_size", allow_zero=True)
        check_positive(self.detect_every, "pixels.detect_every", integer=True)
        check_positive(self.gate_px, "pixels.gate_px")
        check_positive(self.outlier_px, "pixels.outlier_px")
        check_positive(self.obstacle_tag_size, "pixels.obstacle_tag_size", allow_zero=True)
        check_positive(self.clutter_from_step, "pixels.clutter_from_step", integer=True,
                       allow_zero=True)
        check_positive(self.hand_frames, "pixels.hand_frames", integer=True, allow_zero=True)
        if self.hand is not None and self.clutter_from_step == 0:
            raise InputError("pixels.hand needs pixels.clutter_from_step > 0 (the hand passes "
                             f"when the clutter appears), got clutter_from_step = "
                             f"{self.clutter_from_step}")

    @property
    def has_clutter(self) -> bool:
        """Whether a cover or a distractor is set."""
        return self.cover is not None or bool(self.distractors)


@dataclass
class _Kept:
    index: int
    image: NDArray[np.uint8]
    s: Array
    s_true: Array
    s_pred: Array | None = None


class PixelWorld(World):
    """A world whose camera readings come from rendered frames and the vision tracker.

    Parameters
    ----------
    robot, camera, scene, mount, tracker
        As for :class:`~uvsopt.sim.world.World` (the tracker's noise applies to obstacles only).
    pixels : PixelSettings
    viewpoint : array (3,)
        A camera centre the target is seen from (the start camera's): which side tags face.

    Attributes
    ----------
    renderer : Renderer
        The renderer that runs (``renderer.backend`` says which).
    vision : AprilTagTracker
        The front end turning frames into s.
    n_reads : int
        Frames rendered so far.
    """

    def __init__(
        self,
        robot: Robot,
        camera: PinholeCamera,
        scene: Scene,
        *,
        pixels: PixelSettings,
        viewpoint: Array,
        mount: CameraMount | None = None,
        tracker: Tracker | None = None,
    ) -> None:
        super().__init__(robot, camera, scene, mount=mount, tracker=tracker)
        self.pixels = pixels
        self.pixel_scene: PixelScene = pixel_scene(
            scene.target,
            tuple(o.polygon for o in scene.obstacles) + (
                () if pixels.cover is None else (pixels.cover,)),
            viewpoint,
            tag_size=pixels.tag_size, distractors=pixels.distractors,
            distractor_ids=pixels.distractor_ids, seed=pixels.seed,
            obstacle_tag_size=pixels.obstacle_tag_size,
            obstacle_tracked=tuple(o.tracked for o in scene.obstacles),
        )
        self.renderer: Renderer = make_renderer(camera, self.pixel_scene, pixels.renderer)
        # Without the cover and the distractors (the same plate): the frames before they appear.
        self.clean_renderer: Renderer = self.renderer
        if pixels.clutter_from_step > 0 and pixels.has_clutter:
            n_obs = len(scene.obstacles)
            clean = replace(self.pixel_scene,
                            tags=self.pixel_scene.tags[: self.pixel_scene.n_target_tags],
                            obstacles=self.pixel_scene.obstacles[:n_obs])
            self.clean_renderer = make_renderer(camera, clean, pixels.renderer)
        self.hand_renderer: Renderer | None = None
        if pixels.hand is not None and pixels.hand_frames > 0:
            handed = replace(self.pixel_scene,
                             obstacles=(*self.pixel_scene.obstacles, pixels.hand))
            self.hand_renderer = make_renderer(camera, handed, pixels.renderer)
        self.servo_frames: int | None = None
        #: A fault on the rendered frames before they are tracked (the fault campaign's).
        self.image_faults: ImageFaultLayer | None = None
        self.vision = AprilTagTracker(
            [t.tag_id for t in self.pixel_scene.tags[: scene.n_points]],
            AprilTagTrackerSettings(detect_every=pixels.detect_every, gate_px=pixels.gate_px),
        )
        # the obstacles' vertex tags, tracked by a tracker of their own (their readings are the
        # obstacle features, not target features)
        self.obstacle_vision: AprilTagTracker | None = None
        if self.pixel_scene.obstacle_tags:
            self.obstacle_vision = AprilTagTracker(
                [t.tag_id for t in self.pixel_scene.obstacle_tags],
                AprilTagTrackerSettings(detect_every=pixels.detect_every,
                                        gate_px=pixels.gate_px),
            )
        self.n_reads = 0
        self._obstacle_err: list[Array] = []
        self._obstacle_lost: list[NDArray[np.bool_]] = []
        self._writers: list[Any] = []
        self._recorded: list[Array] = []

    def begin_servo(self) -> None:
        """A servo run starts: its frames are counted, and the clutter appears from
        ``pixels.clutter_from_step`` on (nothing changes when that is 0)."""
        self.servo_frames = 0

    def end_servo(self) -> None:
        """Back to the frames without clutter (when ``clutter_from_step`` > 0)."""
        self.servo_frames = None

    @property
    def clutter_shown(self) -> bool:
        """Whether the next frame shows the cover and the distractors."""
        k = self.pixels.clutter_from_step
        return k == 0 or (self.servo_frames is not None and self.servo_frames >= k)

    def _renderer_at(self, step: int | None) -> Renderer:
        """The renderer of servo frame ``step`` (None: outside a servo)."""
        k = self.pixels.clutter_from_step
        if k == 0:
            return self.renderer
        if step is None or step < k:
            return self.clean_renderer
        if self.hand_renderer is not None and step < k + self.pixels.hand_frames:
            return self.hand_renderer
        return self.renderer

    def frame(self, q: Array) -> NDArray[np.uint8]:
        """The rendered camera image (H, W, 3) BGR at ``q`` (no tracking)."""
        return self.renderer.render(self.camera_pose(q)).image

    def read(
        self, q: Array, rng: np.random.Generator | int | None = None, *, outliers: bool = True
    ) -> Reading:
        """Render the frame at ``q`` and track it; ``outliers`` is ignored (none injected)."""
        rng = as_rng(rng)
        gt = self.ground_truth(q)
        renderer = self._renderer_at(self.servo_frames)
        if self.servo_frames is not None:
            self.servo_frames += 1
        image = renderer.render(gt.camera_pose).image
        if self.image_faults is not None:
            tags = self.pixel_scene.tags[: self.pixel_scene.n_target_tags]
            corners = np.array([self.camera.project_world(t.corners, gt.camera_pose)
                                .reshape(4, 2) for t in tags])
            image = self.image_faults.apply(image, corners)
        s = np.asarray(self.vision.track(image), float)
        err = np.linalg.norm((s - gt.s_true).reshape(-1, 2), axis=1)
        with np.errstate(invalid="ignore"):
            outlier = err > self.pixels.outlier_px
        noise = self.tracker.settings.noise_px
        obstacles = []
        if self.obstacle_vision is not None:
            tracked = np.asarray(self.obstacle_vision.track(image), float)
            ends = np.cumsum([0, *(2 * v for v in self.obstacle_sizes)])
            obstacles = [tracked[a:b].copy() for a, b in zip(ends[:-1], ends[1:], strict=True)]
            truth = np.concatenate(self.true_obstacle_features(q)).reshape(-1, 2)
            self._obstacle_err.append(np.linalg.norm(tracked.reshape(-1, 2) - truth, axis=1))
            self._obstacle_lost.append(~np.isfinite(tracked.reshape(-1, 2)).all(axis=1)
                                       & self.camera.in_image(truth))
        else:
            for so in self.true_obstacle_features(q):
                so = so + (rng.normal(0.0, noise, so.shape) if noise > 0 else 0.0)
                seen = self.camera.in_image(so.reshape(-1, 2))
                so[np.repeat(~seen, 2)] = np.nan
                obstacles.append(so)
        self.n_reads += 1
        for writer in self._writers:
            writer.write(image)
        if self._writers:
            self._recorded.append(s.copy())
        return Reading(s=s, s_obstacles=tuple(obstacles), s_true=gt.s_true, outlier=outlier)

    def start_recording(self, videos: Mapping[Path, str], fps: float = 30.0) -> None:
        """Write every frame read from now on to each video file (path -> fourcc, e.g. "FFV1").

        The tracker starts afresh, so a replay of the file by a new tracker sees what it saw.
        """
        self.stop_recording()
        size = self.camera.image_size
        for path, fourcc in videos.items():
            if not (isinstance(fourcc, str) and len(fourcc) == 4):
                raise InputError(f"fourcc must be a 4-character code such as 'FFV1', got "
                                 f"{fourcc!r}")
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), fps, size)
            if not writer.isOpened():
                raise InputError(f"cv2.VideoWriter cannot write {fourcc!r} to {path}; try FFV1 "
                                 f"(lossless) in an .avi file")
            self._writers.append(writer)
        self._recorded = []
        self.vision.reset()
        if self.obstacle_vision is not None:
            self.obstacle_vision.reset()

    def stop_recording(self) -> Array:
        """Close the videos; the features (frames, M) tracked live from the recorded frames."""
        for writer in self._writers:
            writer.release()
        self._writers = []
        m = self.n_features
        return np.array(self._recorded).reshape(-1, m)

    def report(
        self, log: list[StepRecord], out_dir: Path | None = None, *,
        s_goal: Array | None = None, n_frames: int = 12,
        predict: Callable[[Array], Array] | None = None,
    ) -> dict[str, Any]:
        """Image-born error metrics of a run's log; writes ``frames.png`` into ``out_dir``.

        Parameters
        ----------
        log : list of StepRecord
            The run's steps (a :class:`~uvsopt.sim.world.SimulatedSystem` log).
        out_dir : Path, optional
            Where the contact sheet goes; None: no picture.
        s_goal : array (M,), optional
            The goal image, drawn on the sheet.
        n_frames : int
            Frames on the sheet, evenly spaced over the run.
        predict : callable q (N,) -> s (M,), optional
            What the method predicts the image to be at a logged joint vector (the memory's
            first-order transfer, decision side), drawn on the sheet beside the tracked points;
            called at the sheet's frames only.
        """
        err, lost = pixel_errors(log, self.camera)
        tracked = np.isfinite(err)
        metrics: dict[str, Any] = {
            "pixel_renderer": self.renderer.backend,
            "pixel_frames": int(self.n_reads),
            "pixel_error_median_px": float(np.median(err[tracked])) if tracked.any() else None,
            "pixel_error_p95_px": float(np.percentile(err[tracked], 95)) if tracked.any()
            else None,
            "pixel_error_max_px": float(err[tracked].max()) if tracked.any() else None,
            "image_outliers": int((err[tracked] > self.pixels.outlier_px).sum()),
            "image_outlier_steps": int(((err > self.pixels.outlier_px) & tracked).any(1).sum()),
            "image_lost_points": int(lost.sum()),
        }
        if self._obstacle_err:
            # every frame read (memory, goal, servo), obstacle vertex tags against the true
            # projections of the vertices
            oe = np.concatenate(self._obstacle_err)
            seen = np.isfinite(oe)
            metrics.update(
                obstacle_pixel_error_median_px=float(np.median(oe[seen])) if seen.any() else None,
                obstacle_pixel_error_max_px=float(oe[seen].max()) if seen.any() else None,
                obstacle_image_outliers=int((oe[seen] > self.pixels.outlier_px).sum()),
                obstacle_vertices_lost=int(np.concatenate(self._obstacle_lost).sum()),
                obstacle_vertex_reads=int(oe.size),
            )
        if out_dir is not None:
            if log:
                picks = np.unique(np.linspace(0, len(log) - 1, min(n_frames, len(log)))
                                  .round().astype(int))
                # the frames are rendered again from the logged poses: rendering is exact and
                # deterministic, so nothing needs keeping while the run goes
                # a log row is a servo step (the clutter's appearance is counted in them)
                kept = [_Kept(int(i), np.asarray(cv2.resize(
                    self._renderer_at(int(i)).render(
                        log[i].camera_pose).image, None, fx=0.5, fy=0.5,
                    interpolation=cv2.INTER_AREA), np.uint8), log[i].s, log[i].s_true,
                    None if predict is None else np.asarray(predict(log[i].q), float))
                    for i in picks]
                sheet = contact_sheet(kept, s_goal)
                path = Path(out_dir) / "frames.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(path), sheet)
                metrics["contact_sheet"] = path.name
        return metrics


def pixel_world(
    table: Mapping[str, Any], robot: Robot, camera: PinholeCamera, scene: Scene,
    mount: CameraMount, tracker: Tracker, start_camera: Array,
) -> PixelWorld:
    """The :class:`PixelWorld` of a scenario's ``[pixels]`` table.

    ``distractors`` are centres in the start camera's frame, like the target's ``center``.
    """
    from uvsopt.errors import ScenarioError

    R, t = start_camera[:3, :3], start_camera[:3, 3]
    centres = []
    for i, c in enumerate(table["distractors"]):
        if len(c) != 3:
            raise ScenarioError(f"pixels.distractors[{i}] must have 3 numbers, got {c}")
        centres.append(R @ np.asarray(c, float) + t)
    if len(table["distractor_ids"]) != len(centres):
        raise ScenarioError(
            f"pixels.distractor_ids must give one code per distractor ({len(centres)}), got "
            f"{table['distractor_ids']}"
        )
    polygons = {}
    for key in ("cover", "hand"):
        polygons[key] = None
        if table[key]:
            P = np.asarray(table[key], float)
            if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
                raise ScenarioError(f"pixels.{key} must be >= 2 points [x, y, z], got "
                                    f"{table[key]}")
            polygons[key] = P @ R.T + t
    settings = PixelSettings(
        renderer=table["renderer"], tag_size=table["tag_size"],
        detect_every=table["detect_every"], gate_px=table["gate_px"],
        outlier_px=table["outlier_px"], distractors=tuple(centres),
        distractor_ids=tuple(int(i) for i in table["distractor_ids"]),
        cover=polygons["cover"], clutter_from_step=table["clutter_from_step"],
        hand=polygons["hand"], hand_frames=table["hand_frames"],
        obstacle_tag_size=table["obstacle_tag_size"],
    )
    return PixelWorld(robot, camera, scene, pixels=settings, viewpoint=start_camera[:3, 3],
                      mount=mount, tracker=tracker)


def pixel_errors(log: list[StepRecord], camera: PinholeCamera) -> tuple[Array, NDArray[np.bool_]]:
    """Per step and point: distance of the tracked point to its true projection, and lost flags.

    Returns
    -------
    err : ndarray (steps, m)
        Pixels; NaN where the point was not tracked.
    lost : ndarray (steps, m) bool
        Not tracked although truly in the image and not hidden.
    """
    s = np.array([r.s for r in log]).reshape(len(log), -1, 2)
    st = np.array([r.s_true for r in log]).reshape(len(log), -1, 2)
    err = np.linalg.norm(s - st, axis=2)
    occluded = np.array([r.occluded for r in log])
    inside = np.array([camera.in_image(x) for x in st])
    lost = ~np.isfinite(err) & inside & ~occluded
    return err, lost


def outlier_labels(
    log: list[StepRecord], labelled: NDArray[np.bool_], outlier_px: float = 3.0
) -> dict[str, Any]:
    """The estimator's per-step outlier labels scored against the image-born truth.

    A tracked (finite) point farther than ``outlier_px`` from its true projection is a true
    outlier; the estimator labels a tracked point when it replaces it (a lost point, NaN, is
    replaced too, but needs no label: it is counted apart).

    Parameters
    ----------
    log : list of StepRecord
        The run's steps (readings and their ground truth), one per loop step from the first.
    labelled : ndarray (T, m) bool
        The loop's ``replaced`` flags (:class:`uvsopt.control.loop.LoopResult`); rows beyond
        the shorter of the two are ignored.
    outlier_px : float

    Returns
    -------
    dict
        ``image_outliers`` (true outlier point-steps), ``labelled_outliers`` (tracked
        point-steps labelled), ``labelled_true_outliers`` (both), ``label_precision`` and
        ``label_recall`` (None when undefined), ``lost_point_steps`` (NaN readings),
        ``label_steps`` (T scored).
    """
    labelled = np.asarray(labelled, bool)
    n = min(len(log), len(labelled))
    if n == 0:
        return {"image_outliers": 0, "labelled_outliers": 0, "labelled_true_outliers": 0,
                "label_precision": None, "label_recall": None, "lost_point_steps": 0,
                "label_steps": 0}
    s = np.array([r.s for r in log[:n]]).reshape(n, -1, 2)
    st = np.array([r.s_true for r in log[:n]]).reshape(n, -1, 2)
    if labelled.shape[1] != s.shape[1]:
        raise InputError(f"labelled must have one column per point ({s.shape[1]}), got shape "
                         f"{labelled.shape}")
    err = np.linalg.norm(s - st, axis=2)
    tracked = np.isfinite(err)
    with np.errstate(invalid="ignore"):
        truth = tracked & (err > outlier_px)
    said = tracked & labelled[:n]
    tp = int((truth & said).sum())
    return {
        "image_outliers": int(truth.sum()),
        "labelled_outliers": int(said.sum()),
        "labelled_true_outliers": tp,
        "label_precision": tp / int(said.sum()) if said.any() else None,
        "label_recall": tp / int(truth.sum()) if truth.any() else None,
        "lost_point_steps": int((~tracked).sum()),
        "label_steps": n,
    }


def contact_sheet(frames: list[Any], s_goal: Array | None = None, columns: int = 4) -> Any:
    """A grid of half-size frames with tracked (green circles), true (red crosses), predicted
    (yellow diamonds, a frame's ``s_pred`` when it has one) and goal (blue circles) points."""
    tiles = []
    for f in frames:
        img = f.image.copy()
        for colour, pts, mark in (((255, 120, 0), s_goal, None),
                                  ((0, 220, 255), getattr(f, "s_pred", None),
                                   cv2.MARKER_DIAMOND),
                                  ((0, 0, 255), f.s_true, cv2.MARKER_CROSS),
                                  ((0, 220, 0), f.s, None)):
            if pts is None:
                continue
            for u, v in np.asarray(pts, float).reshape(-1, 2) * 0.5:
                if not (np.isfinite(u) and np.isfinite(v)) or abs(u) > 1e4 or abs(v) > 1e4:
                    continue
                c = (int(round(u)), int(round(v)))
                if mark is not None:
                    cv2.drawMarker(img, c, colour, mark, 9, 1)
                else:
                    cv2.circle(img, c, 5, colour, 1)
        cv2.putText(img, f"step {f.index}", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1)
        tiles.append(img)
    h, w = tiles[0].shape[:2]
    while len(tiles) % columns:
        tiles.append(np.zeros((h, w, 3), np.uint8))
    rows = [np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(rows)

