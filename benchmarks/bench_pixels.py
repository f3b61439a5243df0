"""Speed and exactness of the loop through pixels: render, track, and a whole servo step.

    python benchmarks/bench_pixels.py [--quick] [--out bench_pixels.json]

The world is ``occlusion_demo_pixels``'s (4-DOF WAM, four tag36h11 tags 2.4 cm wide, a textured
wall and the triangle obstacle), 640 x 480. One core (BLAS and Mesa's llvmpipe limited to one
thread; the tag detector runs single-threaded). Measurements, medians in seconds of this
process's CPU time (other jobs on a shared machine do not count; wall-clock medians are printed
beside them and kept in the JSON's meta), each as a ratio against the projection-only reading
timed in the same run on the same poses (``World.read`` of the simulator without pixels:
projection, noise, ground truth):

- ``render``: one frame by the renderer that runs (MuJoCo offscreen, or the OpenCV fallback);
- ``track_flow``: the AprilTag tracker on a frame between detections (optical flow only);
- ``track_detect``: the tracker on a frame that runs the detector (and the flow);
- ``loop_step_pixels``: a whole step of ``run_servo`` through pixels (render, track, the
  Broyden estimate and the pinv law, the arm's command), against ``loop_step_projection``, the
  same servo on the projection-only world.

Then the exactness check: one tag at 100 random poses under asymmetric intrinsics (fx 612,
fy 598, cx 318.3, cy 243.7), rendered by MuJoCo and by the OpenCV fallback and detected; the
corner errors against the projection of the true corners (median and max, pixels).

Last, the obstacle's vertex tags (``pixels.obstacle_tag_size=0.012``): the flagship's triangle
with a 12 mm tag on each vertex, at the start and at random configurations within +-0.1 rad,
each frame tracked afresh by both renderers; the tracked centres against the vertices' true
projections (median and max, pixels, over the vertices read).

The bars: render <= 25 ms, track_flow <= 3 ms, track_detect <= 8 ms, loop_step_pixels
<= 35 ms; corner error median <= 0.15 px, max <= 0.5 px.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

# one core: Mesa's llvmpipe rasterises on one thread (it starts one per core otherwise)
os.environ.setdefault("LP_NUM_THREADS", "1")

import numpy as np

from uvsopt.control.loop import BroydenSource, LoopSettings, orthogonal_motions, run_servo
from uvsopt.scenario import load_scenario
from uvsopt.sim.camera import PinholeCamera, rpy_matrix
from uvsopt.sim.markers import place_tags
from uvsopt.sim.renderer import OpenCVRenderer, make_renderer, pixel_scene
from uvsopt.sim.setup import build_world
from uvsopt.sim.world import SimulatedSystem
from uvsopt.sweep import one_blas_thread
from uvsopt.vision import AprilTagTracker, AprilTagTrackerSettings, detect_tag_list

SCENARIO = "occlusion_demo_pixels"
EXACT_CAMERA = PinholeCamera(fx=612.0, fy=598.0, cx=318.3, cy=243.7, width=640, height=480)
EXACT_TAG = 0.06


#: The clock of every measurement: CPU time of this process (all its threads), so that other
#: jobs on a shared machine do not inflate it; wall-clock medians go to the JSON's meta.
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def episode_poses(world: Any, q0: np.ndarray, n: int, rng: np.random.Generator) -> list[Any]:
    """Joint configurations along a smooth random walk from q0, every tag clear in view.

    A step that would bring a target point within 40 px of the border or of the obstacle is
    turned back (the walk then measures tracking, not losing tags).
    """
    qs = [q0]
    direction = rng.normal(size=q0.shape)
    for _ in range(n - 1):
        direction = 0.9 * direction + 0.1 * rng.normal(size=q0.shape)
        q = qs[-1] + 0.004 * direction / np.linalg.norm(direction)
        gt = world.ground_truth(q)
        if gt.fov_margin_px.min() < 40.0 or gt.occlusion_margin_px < 40.0:
            direction = -direction
            q = qs[-1]
        qs.append(q)
    return qs


def time_reads(world: Any, plain: Any, qs: list[Any], clock: Any) -> dict[str, list[float]]:
    """Per pose: render, track (flow or detection) and the projection-only reading."""
    out: dict[str, list[float]] = {"render": [], "track_flow": [], "track_detect": [],
                                   "projection": []}
    tracker = AprilTagTracker(range(world.scene.n_points), AprilTagTrackerSettings(
        detect_every=world.pixels.detect_every, gate_px=world.pixels.gate_px))
    rng = np.random.default_rng(0)
    for q in qs:
        T = world.camera_pose(q)
        t0 = clock()
        image = world.renderer.render(T).image
        t1 = clock()
        tracker.track(image)
        t2 = clock()
        plain.read(q, rng)
        t3 = clock()
        out["render"].append(t1 - t0)
        out["track_detect" if tracker.detected_ else "track_flow"].append(t2 - t1)
        out["projection"].append(t3 - t2)
    return out


def time_loop(world: Any, q0: np.ndarray, q_goal: np.ndarray, steps: int,
              clock: Any) -> list[float]:
    """Wall time of each step of a Broyden + pinv servo (reading and command included)."""
    system = SimulatedSystem(world, q0, rng=np.random.default_rng(1))
    J0 = orthogonal_motions(system, system)
    s_goal = world.true_features(q_goal)
    system = SimulatedSystem(world, q0, rng=np.random.default_rng(1))
    times: list[float] = []

    class Timed:
        """The arm/camera with the wall time between two commands recorded."""

        def __init__(self) -> None:
            self.t = clock()

        def read_joints(self) -> np.ndarray:
            return system.read_joints()

        def command(self, dq: np.ndarray) -> None:
            system.command(dq)
            now = clock()
            times.append(now - self.t)
            self.t = now

        def read_features(self) -> np.ndarray:
            return system.read_features()

    timed = Timed()
    run_servo(timed, timed, s_goal, BroydenSource(J0),
              settings=LoopSettings(max_steps=steps, tol_px=1e-9, settle_steps=steps + 1))
    return times[1:]


def exact_poses(n: int, seed: int) -> list[np.ndarray]:
    """Camera poses seeing a tag at the origin whole: 0.3-0.9 m away, tilted <= 40 deg."""
    rng = np.random.default_rng(seed)
    corners = place_tags(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([0, 0, 1.0]),
                         EXACT_TAG)[0].corners
    poses: list[np.ndarray] = []
    while len(poses) < n:
        dist, tilt, az = rng.uniform(0.3, 0.9), np.deg2rad(rng.uniform(0, 40)), rng.uniform(-3, 3)
        c = dist * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        z = -c / dist
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1) @ rpy_matrix(
            np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(-3, 3)]))
        T[:3, 3] = c
        if EXACT_CAMERA.in_image(EXACT_CAMERA.project_world(corners, T), margin=10.0).all():
            poses.append(T)
    return poses


def exactness(n: int) -> dict[str, dict[str, float]]:
    """Corner errors (px) of one tag rendered at n random poses and detected, per renderer."""
    scene = pixel_scene(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), (), np.array([0, 0, 1.0]),
                        tag_size=EXACT_TAG)
    poses = exact_poses(n, seed=2026)
    out = {}
    for renderer in (make_renderer(EXACT_CAMERA, scene), OpenCVRenderer(EXACT_CAMERA, scene)):
        errors, missed = [], 0
        for T in poses:
            found = [d for d in detect_tag_list(renderer.render(T).image) if d.tag_id == 0]
            if len(found) != 1:
                missed += 1
                continue
            true = EXACT_CAMERA.project_world(scene.tags[0].corners, T)
            errors.append(np.linalg.norm(found[0].corners - true, axis=1))
        e = np.concatenate(errors)
        out[renderer.backend] = {"median_px": float(np.median(e)), "max_px": float(e.max()),
                                 "poses": n, "missed": missed}
    return out


def obstacle_exactness(n: int) -> dict[str, dict[str, float]]:
    """Vertex errors (px) of the flagship's triangle read from its vertex tags, per renderer."""
    out = {}
    for backend in ("mujoco", "opencv"):
        world, q0 = build_world(load_scenario(SCENARIO, [
            "pixels.obstacle_tag_size=0.012", f'pixels.renderer="{backend}"']))
        rng = np.random.default_rng(0)
        errors = []
        for k in range(n + 1):
            q = q0 + (rng.uniform(-0.1, 0.1, len(q0)) if k else 0.0)
            world.obstacle_vision.reset()
            so = np.concatenate(world.read(q).s_obstacles)
            true = np.concatenate(world.true_obstacle_features(q))
            errors.append(np.linalg.norm((so - true).reshape(-1, 2), axis=1))
        e = np.concatenate(errors)
        seen = np.isfinite(e)
        out[world.renderer.backend] = {"median_px": float(np.median(e[seen])),
                                       "max_px": float(e[seen].max()),
                                       "read": int(seen.sum()), "vertices": int(e.size)}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and steps")
    parser.add_argument("--out", default="", help="write the results as JSON here")
    args = parser.parse_args()
    n_frames, n_steps, n_exact = (60, 30, 30) if args.quick else (300, 150, 100)
    with one_blas_thread():
        cfg = load_scenario(SCENARIO)
        world, q0 = build_world(cfg)
        plain_cfg = load_scenario(SCENARIO, ["pixels.enabled=false"])
        plain, _ = build_world(plain_cfg)
        rng = np.random.default_rng(14)
        qs = episode_poses(world, q0, n_frames, rng)
        q_goal = qs[-1]
        timed: dict[str, Any] = {}
        for name, clock in CLOCKS.items():
            timed[name] = {**time_reads(world, plain, qs, clock),
                           "loop_px": time_loop(world, q0, q_goal, n_steps, clock),
                           "loop_plain": time_loop(plain, q0, q_goal, n_steps, clock)}
        exact = exactness(n_exact)
        obstacle_exact = obstacle_exactness(n_exact // 5)
    reads = timed["cpu"]
    loop_px, loop_plain = reads["loop_px"], reads["loop_plain"]
    proj = float(np.median(reads["projection"]))
    base_loop = float(np.median(loop_plain))

    def row(name: str, values: list[float], baseline: str, base: float) -> dict[str, Any]:
        v = float(np.median(values))
        return {"name": name, "value": v, "unit": "s", "baseline": baseline,
                "baseline_value": base, "ratio": v / base, "n": len(values)}

    results = [
        row("render", reads["render"], "projection_read", proj),
        row("track_flow", reads["track_flow"], "projection_read", proj),
        row("track_detect", reads["track_detect"], "projection_read", proj),
        row("loop_step_pixels", loop_px, "loop_step_projection", base_loop),
    ]
    print(f"renderer: {world.renderer.backend}; {n_frames} frames, {n_steps} loop steps, "
          f"640 x 480, one core; CPU-time medians (wall-clock in brackets)")
    print(f"{'measurement':<20} {'median':>10} {'baseline':>22} {'ratio':>7} {'n':>5}")
    keys = {"render": "render", "track_flow": "track_flow", "track_detect": "track_detect",
            "loop_step_pixels": "loop_px"}
    wall = {name: float(np.median(timed["wall"][k])) for name, k in keys.items()}
    for r in results:
        print(f"{r['name']:<20} {r['value'] * 1e3:>7.2f} ms ({wall[r['name']] * 1e3:6.2f}) "
              f"{r['baseline']:>20} {r['baseline_value'] * 1e3:.3f} ms {r['ratio']:>6.0f} "
              f"{r['n']:>5}")
    for backend, e in exact.items():
        print(f"exactness {backend:<7}: corner error median {e['median_px']:.3f} px, max "
              f"{e['max_px']:.3f} px over {e['poses']} poses ({e['missed']} missed)")
    for backend, e in obstacle_exact.items():
        print(f"obstacle vertex tags {backend:<7}: vertex error median {e['median_px']:.3f} px, "
              f"max {e['max_px']:.3f} px over {e['read']} of {e['vertices']} vertices read")
    if args.out:
        meta = {"machine": platform.platform(), "python": platform.python_version(),
                "renderer": world.renderer.backend, "exactness": exact,
                "obstacle_exactness": obstacle_exact,
                "clock": "process CPU time", "wall_clock_medians_s": wall,
                "load_average": os.getloadavg()}
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
