"""The simulated world and the task of a validated scenario: world, start, goal, goal image.

What the runners build from a scenario table (:func:`uvsopt.scenario.load_scenario`) on the
simulator's side: the robot, camera, target, obstacles and tracker (:func:`build_world`), and
the goal of the task (:func:`task_goal`, :func:`random_goal`, :func:`goal_image`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uvsopt.constraints import polygon_signed_distance
from uvsopt.errors import ScenarioError
from uvsopt.sim.camera import CameraMount, PinholeCamera, rpy_matrix
from uvsopt.sim.robot import Robot
from uvsopt.sim.scene import Obstacle, Scene, planar_points
from uvsopt.sim.tracker import Tracker, TrackerSettings
from uvsopt.sim.world import World

__all__ = ["build_world", "goal_image", "image_rotation_deg", "perturbed_camera", "random_goal",
           "task_goal"]


def _place(obj: Mapping[str, Any], start_camera: np.ndarray, key: str) -> np.ndarray:
    """World points (n, 3) of a target or obstacle table."""
    frame = obj["frame"]
    if frame not in ("world", "start_camera"):
        raise ScenarioError(f"{key}.frame must be 'world' or 'start_camera', got {frame!r}")
    R, t = (np.eye(3), np.zeros(3)) if frame == "world" else (start_camera[:3, :3],
                                                                start_camera[:3, 3])
    if "points" in obj:
        local = np.asarray(obj["points"], float)
        if local.ndim != 2 or local.shape[1] != 3:
            raise ScenarioError(f"{key}.points must be an array of [x, y, z], got {obj['points']}")
        return local @ R.T + t
    for name, n in (("center", 3), ("normal", 3)):
        if len(obj[name]) != n:
            raise ScenarioError(f"{key}.{name} must have {n} numbers, got {obj[name]}")
    center = R @ np.asarray(obj["center"], float) + t
    normal = R @ np.asarray(obj["normal"], float)
    return planar_points(obj["shape"], center, normal, obj["size"], obj["rotation"])


def perturbed_camera(
    c: Mapping[str, Any], seed: int, draw: int = 0
) -> tuple[PinholeCamera, CameraMount, dict[str, Any]]:
    """The camera and mount of a scenario's camera table with its per-seed perturbation.

    ``perturb_focal`` a scales fx and fy each by ``1 + U(-a, a)``, ``perturb_center_px`` b
    shifts cx and cy each by ``U(-b, b)``, ``perturb_mount_rad`` c rotates the mount by
    ``U(0, c)`` about a uniformly random axis (after its nominal rotation). The draw comes
    from its own generator of ``seed`` (and ``draw``, the how-manieth draw for that seed), so
    the other random numbers of a run do not change.

    Returns
    -------
    camera, mount, info
        ``info`` records what was drawn (empty when nothing is perturbed).
    """
    from scipy.spatial.transform import Rotation

    a, b, c_rad = (float(c[k]) for k in ("perturb_focal", "perturb_center_px",
                                          "perturb_mount_rad"))
    for key, v, hi in (("perturb_focal", a, 0.9), ("perturb_center_px", b, None),
                       ("perturb_mount_rad", c_rad, np.pi)):
        if not v >= 0.0 or (hi is not None and v >= hi):
            raise ScenarioError(f"camera.{key} must be >= 0{f' and < {hi:g}' if hi else ''}, "
                                f"got {v!r}")
    fx, fy, cx, cy = float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"])
    rpy = tuple(float(x) for x in c["mount_rpy"])
    info: dict[str, Any] = {}
    if a or b or c_rad:
        rng = np.random.default_rng([int(seed), 0xCA3E7A, int(draw)])
        sf = 1.0 + rng.uniform(-a, a, 2)
        dc = rng.uniform(-b, b, 2)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = float(rng.uniform(0.0, c_rad))
        R = rpy_matrix(np.array(rpy)) @ Rotation.from_rotvec(angle * axis).as_matrix()
        fx, fy, cx, cy = fx * sf[0], fy * sf[1], cx + dc[0], cy + dc[1]
        rpy = tuple(float(x) for x in Rotation.from_matrix(R).as_euler("xyz"))
        info = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "mount_rotation_rad": angle,
                "mount_rpy": list(rpy)}
    camera = PinholeCamera(fx, fy, cx, cy, c["width"], c["height"])
    return camera, CameraMount(c["mount_link"], tuple(c["mount_xyz"]), rpy), info


def build_world(cfg: Mapping[str, Any], seed: int = 0,
                draw: int = 0) -> tuple[Any, np.ndarray]:
    """The simulated world and the start configuration of a validated scenario.

    ``seed`` and ``draw`` draw the camera's perturbation (:func:`perturbed_camera`), when the
    scenario asks for one; the scene is placed relative to the nominal start camera either way.
    """

    r, c, tr = cfg["robot"], cfg["camera"], cfg["tracker"]
    robot = Robot.load(r["model"], locked_joints=r["locked_joints"] or None)
    q0 = np.asarray(r["start"], float) if r["start"] else robot.neutral()
    if q0.shape != (robot.n_joints,):
        raise ScenarioError(
            f"robot.start must have {robot.n_joints} joint values for {r['model']}, got "
            f"{len(q0)}"
        )
    if not robot.within_limits(q0):
        raise ScenarioError(f"robot.start {q0.tolist()} is outside the joint limits")
    for name in ("mount_xyz", "mount_rpy"):
        if len(c[name]) != 3:
            raise ScenarioError(f"camera.{name} must have 3 numbers, got {c[name]}")
    nominal = CameraMount(c["mount_link"], tuple(c["mount_xyz"]), tuple(c["mount_rpy"]))
    if c["mount_link"] not in robot.frame_names():
        raise ScenarioError(
            f"camera.mount_link must be a frame of {r['model']}, got {c['mount_link']!r}"
        )
    camera, mount, _ = perturbed_camera(c, seed, draw)
    start_camera = robot.frame_pose(q0, nominal.link) @ nominal.link_from_camera
    target = _place(cfg["target"], start_camera, "target")
    obstacles = []
    for i, o in enumerate(cfg["obstacles"]):
        poly = _place(o, start_camera, f"obstacles[{i}]")
        tracked = tuple(o.get("tracked", [])) or tuple(range(len(poly)))
        obstacles.append(Obstacle(poly, tracked, name=f"obstacle{i}"))
    tracker = Tracker(
        TrackerSettings(
            noise_px=tr["noise_px"],
            outlier_rate=tr["outlier_rate"],
            outlier_types=tuple(tr["outlier_types"]),
            offset_px=tr["offset_px"],
            lost_value=tr["lost_value"],
            border_px=tr["border_px"],
        )
    )
    scene = Scene(target, tuple(obstacles))
    if cfg["pixels"]["enabled"]:
        # Rendering (MuJoCo, OpenCV) and tracking load only for scenarios that see pixels.
        from uvsopt.sim.pixels import pixel_world

        return pixel_world(cfg["pixels"], robot, camera, scene, mount, tracker, start_camera), q0
    world = World(robot, camera, scene, mount=mount, tracker=tracker)
    return world, q0


def image_rotation_deg(s_from: np.ndarray, s_to: np.ndarray) -> float:
    """Rotation (degrees, (-180, 180]) of an image point set about its centroid, s (M,) -> s (M,).

    The circular mean of each point's angle change about the centroid: the in-plane (roll)
    part of the motion between two images of the same target.
    """
    a = s_from.reshape(-1, 2) - np.mean(s_from.reshape(-1, 2), axis=0)
    b = s_to.reshape(-1, 2) - np.mean(s_to.reshape(-1, 2), axis=0)
    ang = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1))
    return float(np.degrees(np.angle(np.mean(np.exp(1j * ang)))))


def _straight_path_occlusion(world: Any, q0: np.ndarray, q1: np.ndarray, n: int = 21) -> float:
    """Smallest signed distance (px) of a target point to an obstacle's image polygon along the
    straight image-space path from the image at ``q0`` to the image at ``q1`` (sim side)."""
    polys = [o.polygon for o in world.scene.obstacles if len(o.polygon) >= 3]
    if not polys:
        return float("inf")
    T0, T1 = world.camera_pose(q0), world.camera_pose(q1)
    s0, s1 = world.true_features(q0), world.true_features(q1)
    ends = [(world.camera.project_world(P, T0), world.camera.project_world(P, T1)) for P in polys]
    best = float("inf")
    for a in np.linspace(0.0, 1.0, n):
        s = ((1 - a) * s0 + a * s1).reshape(-1, 2)
        for p0, p1 in ends:
            d = polygon_signed_distance(s, (1 - a) * p0 + a * p1).d
            best = min(best, float(np.nanmin(d)))
    return best


def random_goal(
    world: Any,
    q0: np.ndarray,
    rng: np.random.Generator,
    px_range: Sequence[float] = (30.0, 60.0),
    fov_margin_px: float = 40.0,
    max_tries: int = 200,
    *,
    box: Sequence[float] | None = None,
    rotation_deg: Sequence[float] | None = None,
    border_px: Sequence[float] | None = None,
    occlusion_margin_px: float = 0.0,
    path_occlusion_px: Sequence[float] | None = None,
    obstacles_in_view: bool = False,
) -> np.ndarray:
    """A goal configuration whose image moves each point ``px_range`` pixels from the start's.

    Sim side only: the goal *configuration* records the goal image and judges the run; the
    controller is given only that image.

    By default a random joint direction is scaled until the mean point displacement is drawn
    from ``px_range``. With ``box`` (rad, one half-width per joint, or one for all) the goal is
    drawn uniformly in ``q0 +- box`` instead (up to ``50 * max_tries`` draws, cheap rejection).
    Either way the goal is kept only when every point moves within ``px_range``, every point is
    at least ``fov_margin_px`` inside the image and unoccluded, the joints are 0.05 rad inside
    their limits, and -- when given -- the image rotates about the target's centroid by an angle
    whose magnitude is in ``rotation_deg``, the smallest FOV margin is in ``border_px``, every
    target point is at least ``occlusion_margin_px`` from every obstacle's image, and the
    straight image-space path from the start image to the goal image (target points and
    obstacle vertices moving linearly, as the pseudo-inverse law roughly moves them) comes
    within ``path_occlusion_px`` of an obstacle (negative: it covers a target point), and --
    with ``obstacles_in_view`` -- every tracked obstacle vertex projects inside the image.
    """
    lo, hi = float(px_range[0]), float(px_range[1])
    s0_flat = world.true_features(q0)
    s0 = s0_flat.reshape(-1, 2)
    half = None if box is None or not np.any(np.asarray(box, float) > 0) else np.broadcast_to(
        np.asarray(box, float), q0.shape)

    def accept(q: np.ndarray) -> bool:
        if not world.robot.within_limits(q, 0.05):
            return False
        # cheap refusals first (the projection alone); a point behind the camera is refused
        # below whatever its projection says
        s = world.true_features(q).reshape(-1, 2)
        if not np.all(np.isfinite(s)):
            return False
        fast_margin = float(np.min(world.camera.fov_margin(s)))
        if fast_margin < fov_margin_px or (border_px is not None and border_px[1] > 0 and not (
                border_px[0] <= fast_margin <= border_px[1])):
            return False
        if obstacles_in_view and not all(
            world.camera.in_image(so.reshape(-1, 2)).all()
            for so in world.true_obstacle_features(q)
        ):
            return False
        gt = world.ground_truth(q)
        if not np.all(np.isfinite(gt.s_true)) or gt.occluded.any():
            return False
        disp = np.linalg.norm(gt.s_true.reshape(-1, 2) - s0, axis=1)
        margin = float(np.min(gt.fov_margin_px))
        if not (np.all((disp >= lo - 1) & (disp <= hi + 1)) and margin >= fov_margin_px):
            return False
        if border_px is not None and border_px[1] > 0 and not (
            border_px[0] <= margin <= border_px[1]
        ):
            return False
        if rotation_deg is not None and rotation_deg[1] > 0:
            roll = abs(image_rotation_deg(s0_flat, gt.s_true))
            if not rotation_deg[0] <= roll <= rotation_deg[1]:
                return False
        if occlusion_margin_px > 0 and not gt.occlusion_margin_px >= occlusion_margin_px:
            return False
        if path_occlusion_px is not None and (path_occlusion_px[0] or path_occlusion_px[1]):
            d = _straight_path_occlusion(world, q0, q)
            if not path_occlusion_px[0] <= d <= path_occlusion_px[1]:
                return False
        return True

    if half is not None:
        for _ in range(50 * max_tries):
            q = q0 + rng.uniform(-half, half)
            if accept(q):
                return q
    else:
        for _ in range(max_tries):
            d = rng.normal(size=q0.shape)
            d /= np.linalg.norm(d)
            want = rng.uniform(lo, hi)
            a, b = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (a + b)
                disp = np.linalg.norm(
                    world.true_features(q0 + mid * d).reshape(-1, 2) - s0, axis=1
                )
                if np.nanmean(disp) < want:
                    a = mid
                else:
                    b = mid
            q = q0 + 0.5 * (a + b) * d
            if accept(q):
                return q
    raise ScenarioError(
        f"could not draw a goal moving every point {lo}-{hi} px with all points "
        f"{fov_margin_px} px inside the image"
        + (f", rotated by {list(rotation_deg)} deg" if rotation_deg and rotation_deg[1] else "")
        + (f", nearest the border {list(border_px)} px" if border_px and border_px[1] else "")
        + (f", straight path occlusion {list(path_occlusion_px)} px"
           if path_occlusion_px and (path_occlusion_px[0] or path_occlusion_px[1]) else "")
        + (", every tracked obstacle vertex in the image" if obstacles_in_view else "")
        + "; check the task table"
    )


def task_goal(
    world: Any, q0: np.ndarray, task: Mapping[str, Any], rng: np.random.Generator
) -> np.ndarray:
    """The goal configuration of a scenario's ``[task]`` table (sim side).

    ``task.goal`` when given (checked against the joints), otherwise :func:`random_goal` with
    the table's ``goal_*`` settings, drawing from ``rng``.
    """
    if task["goal"]:
        q_goal = np.asarray(task["goal"], float)
        if q_goal.shape != q0.shape:
            raise ScenarioError(f"task.goal must have {len(q0)} values, got {len(q_goal)}")
        return q_goal
    if not (isinstance(task["goal_draws"], int) and task["goal_draws"] >= 50):
        raise ScenarioError(f"task.goal_draws must be an integer >= 50, got "
                            f"{task['goal_draws']!r}")
    return random_goal(world, q0, rng, task["goal_px"], task["goal_fov_margin_px"],
                       max_tries=task["goal_draws"] // 50,
                       box=task["goal_box"], rotation_deg=task["goal_rotation_deg"],
                       border_px=task["goal_border_px"],
                       occlusion_margin_px=task["goal_occlusion_margin_px"],
                       path_occlusion_px=task["goal_path_occlusion_px"],
                       obstacles_in_view=task["goal_obstacles_in_view"])


def goal_image(
    world: Any, q_goal: np.ndarray, task: Mapping[str, Any], rng: np.random.Generator
) -> np.ndarray:
    """Teach by showing: the mean of ``task.goal_frames`` tracker readings at the goal
    configuration (M,), the only thing of the goal the controller is told."""
    return np.nanmean(
        [world.read(q_goal, rng, outliers=False).s for _ in range(task["goal_frames"])], axis=0
    )

