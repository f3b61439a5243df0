"""Scenario files: TOML -> validated settings -> world, task and runner -> metrics.

A scenario is a TOML file (shipped under ``scenarios/`` or anywhere on disk). Every key has a
type and a default in :data:`SCHEMA`; unknown keys and values of the wrong type are refused
with a :class:`~uvsopt.errors.ScenarioError` that names the key. ``--set a.b=value`` overrides
take TOML values (``--set camera.mount_rpy=[0.05,-0.04,0.1]``).

This module joins the two sides of the boundary: it builds the simulated world (ground truth)
and hands the controller only its readings.
"""

from __future__ import annotations

import copy
import json
import logging
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.errors import ScenarioError

log = logging.getLogger(__name__)

SCENARIOS_DIR = Path(__file__).resolve().parent.parent / "scenarios"

_OBJECT = {
    "shape": "square",
    "size": 0.1,
    "frame": "start_camera",
    "center": [0.0, 0.0, 0.6],
    "normal": [0.0, 0.0, -1.0],
    "rotation": 0.0,
    "points": [[0.0]],
}

#: Every key a scenario may set, with its default (the default fixes the type).
SCHEMA: dict[str, Any] = {
    "name": "",
    "description": "",
    "kind": "servo",
    "robot": {
        "model": "wam4",
        "locked_joints": {"": 0.0},
        "start": [0.0],
        "joint_noise": 0.0,
    },
    "camera": {
        "fx": 600.0,
        "fy": 600.0,
        "cx": 320.0,
        "cy": 240.0,
        "width": 640,
        "height": 480,
        "mount_link": "camera_link",
        "mount_xyz": [0.0, 0.0, 0.0],
        "mount_rpy": [0.0, 0.0, 0.0],
    },
    "target": dict(_OBJECT),
    "obstacles": [dict(_OBJECT, tracked=[0], shape="triangle", center=[0.0, 0.0, 0.3])],
    "task": {
        "goal": [0.0],
        "goal_px": [30.0, 60.0],
        "goal_fov_margin_px": 40.0,
        "goal_frames": 10,
        # Goals drawn uniformly in q0 +- goal_box (rad, per joint) instead of along a random
        # direction; all zeros: off. goal_rotation_deg / goal_border_px: ranges [lo, hi] of the
        # goal image's rotation about the target centroid and of its smallest FOV margin
        # (hi = 0: no condition).
        "goal_box": [0.0],
        "goal_rotation_deg": [0.0, 0.0],
        "goal_border_px": [0.0, 0.0],
        # Smallest occlusion margin of the goal image (px; 0: only unoccluded), and the range
        # [lo, hi] of the smallest occlusion margin along the straight image path from the
        # start image to the goal image (negative: that path covers a target point; [0, 0]: off).
        "goal_occlusion_margin_px": 0.0,
        "goal_path_occlusion_px": [0.0, 0.0],
    },
    "tracker": {
        "noise_px": 0.5,
        "outlier_rate": 0.0,
        "outlier_types": ["lost"],
        "offset_px": 100.0,
        "lost_value": "nan",
        "border_px": 0.0,
        "outlier_start_step": 0,
    },
    "database": {
        "samples": 0,
        "center": [0.0],
        "radius": 0.1,
        "rate_hz": 10.0,
        "speed": 0.3,
        "outlier_fraction": 0.0,
        "outlier_types": ["lost"],
        "repeat_tol": 1e-6,
        # Per-joint half-widths of the explored box (rad); all zeros: ``radius`` for every joint.
        "joint_radius": [0.0],
    },
    "controller": {
        "jacobian": "broyden",
        "law": "pinv",
        "gain": 0.3,
        "max_step": 0.05,
        "alpha": 0.5,
        "delta": 0.02,
        "max_steps": 300,
        "tol_px": 1.2,
        "settle_steps": 10,
        "min_step": 0.01,
        "estimator": "gm",
        "k": 100,
        "grow": True,
        "variants": [""],
        "mu": 1.0,
        "joint_margin": 0.05,
        "zeta_fov": 10.0,
        "zeta_vov": 10.0,
        "influence_fov": 40.0,
        "influence_vov": 40.0,
        "xi": 15.0,
        "prediction_tol_px": 0.0,
        "slack_weight": 1e4,
        "solver": "qpoases",
    },
    "pixels": {
        "enabled": False,
        "renderer": "auto",
        "tag_size": 0.0,
        "detect_every": 5,
        "gate_px": 30.0,
        "outlier_px": 3.0,
        "distractors": [[0.0]],
        "distractor_ids": [0],
        "cover": [[0.0]],
    },
    "experiment": {"": 0.0},
}

#: Keys whose value is an open table (any key, values of the given default's type).
_OPEN_TABLES = {"robot.locked_joints", "experiment"}
#: Keys whose value is a list of tables, each checked against the default's first item.
_TABLE_LISTS = {"obstacles"}


def _type_name(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _check_value(key: str, value: Any, default: Any) -> Any:
    """Check ``value`` against the type of ``default``; return it (ints widened to float)."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"{key} must be a boolean, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{key} must be a number, got {_type_name(value)} {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{key} must be an integer, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ScenarioError(f"{key} must be a string, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ScenarioError(f"{key} must be an array, got {_type_name(value)} {value!r}")
        item_default = default[0] if default else 0.0
        return [_check_value(f"{key}[{i}]", v, item_default) for i, v in enumerate(value)]
    raise ScenarioError(f"{key}: no type rule for default {default!r}")  # pragma: no cover


def _strip_index(key: str) -> str:
    import re

    return re.sub(r"\[\d+\]", "", key)


def _merge(key: str, base: Any, override: Any, schema: Any) -> Any:
    """Merge ``override`` onto ``base`` under ``schema``, refusing unknown keys."""
    if isinstance(schema, dict):
        if not isinstance(override, dict):
            raise ScenarioError(f"{key or 'scenario'} must be a table, got {override!r}")
        if _strip_index(key) in _OPEN_TABLES:
            # Open tables take any key. The experiment table holds a runner's own settings,
            # which the runner checks (see uvsopt.runners); the others are typed by SCHEMA.
            item = next(iter(schema.values()))
            out = dict(base) if isinstance(base, dict) else {}
            for k, v in override.items():
                out[k] = v if key == "experiment" else _check_value(f"{key}.{k}", v, item)
            return out
        out = dict(base)
        for k, v in override.items():
            sub = f"{key}.{k}" if key else k
            if k not in schema:
                valid = ", ".join(sorted(schema))
                raise ScenarioError(f"unknown scenario key {sub!r}; valid keys here: {valid}")
            out[k] = _merge(sub, base.get(k), v, schema[k])
        return out
    if _strip_index(key) in _TABLE_LISTS:
        if not isinstance(override, list) or not all(isinstance(x, dict) for x in override):
            raise ScenarioError(f"{key} must be an array of tables, got {override!r}")
        item = schema[0]
        defaults = {k: v for k, v in item.items() if k != "points"}
        return [
            _merge(f"{key}[{i}]", dict(defaults), x, item) for i, x in enumerate(override)
        ]
    return _check_value(key, override, schema)


def _defaults() -> dict[str, Any]:
    d = copy.deepcopy(SCHEMA)
    d["robot"]["locked_joints"] = {}
    d["robot"]["start"] = []
    d["task"]["goal"] = []
    d["database"]["center"] = []
    d["controller"]["variants"] = []
    d["target"].pop("points")
    d["obstacles"] = []
    d["experiment"] = {}
    d["pixels"]["distractors"] = []
    d["pixels"]["distractor_ids"] = []
    d["pixels"]["cover"] = []
    return d


def _override_items(overrides: Any) -> list[tuple[str, Any]]:
    """(dotted key, value) pairs from "key=value" strings or a mapping of dotted keys."""
    if isinstance(overrides, Mapping):
        bad = [k for k in overrides if not isinstance(k, str) or not k]
        if bad:
            raise ScenarioError(f"override keys must be dotted strings like 'camera.fx', "
                                f"got {bad[0]!r}")
        return list(overrides.items())
    if isinstance(overrides, (str, bytes)) or not isinstance(overrides, Sequence):
        raise ScenarioError(
            f"overrides must be a sequence of 'key=value' strings or a mapping, got "
            f"{type(overrides).__name__} {overrides!r}"
        )
    out = []
    for item in overrides:
        parts, value = parse_override(item)
        out.append((".".join(parts), value))
    return out


def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse one ``--set key=value`` (value in TOML syntax; a bare word is a string)."""
    if not isinstance(item, str):
        raise ScenarioError(f"an override must be a 'key=value' string, got "
                            f"{type(item).__name__} {item!r}")
    if "=" not in item:
        raise ScenarioError(f"--set takes key=value, got {item!r}")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set needs a key before '=', got {item!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def _nest(path: list[str], value: Any) -> dict[str, Any]:
    out: Any = value
    for p in reversed(path):
        out = {p: out}
    return out


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario's file by name, or the given path."""
    if not isinstance(name_or_path, (str, Path)):
        raise ScenarioError(
            f"scenario must be a shipped name or a path to a TOML file, got "
            f"{type(name_or_path).__name__} {name_or_path!r}"
        )
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    shipped = SCENARIOS_DIR / f"{name_or_path}.toml"
    if shipped.exists():
        return shipped
    raise ScenarioError(
        f"scenario {str(name_or_path)!r} is neither a TOML file nor a shipped scenario; "
        f"shipped: {', '.join(list_scenarios())}"
    )


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))


def load_scenario(
    name_or_path: str | Path, overrides: Sequence[str] | Mapping[str, Any] = ()
) -> dict[str, Any]:
    """Load, merge onto defaults, apply overrides and validate a scenario.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped scenario name (see :func:`list_scenarios`) or a path to a TOML file.
    overrides : sequence of "key=value" strings, or a mapping of dotted keys to values
    """
    path = resolve_scenario_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML ({e})") from e
    except (UnicodeDecodeError, OSError) as e:
        raise ScenarioError(f"{path}: cannot be read as UTF-8 TOML text ({e})") from e
    cfg = _merge("", _defaults(), raw, SCHEMA)
    for key, value in _override_items(overrides):
        cfg = _merge("", cfg, _nest(key.split("."), value), SCHEMA)
    if not cfg["name"]:
        cfg["name"] = path.stem
    from uvsopt.runners import RUNNERS

    if cfg["kind"] not in RUNNERS:
        raise ScenarioError(f"kind must be one of {sorted(RUNNERS)}, got {cfg['kind']!r}")
    return cfg


@dataclass
class RunOutput:
    """What :func:`run_scenario` returns: the metrics and where the files went."""

    metrics: dict[str, Any]
    out_dir: Path
    files: list[Path]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if np.isfinite(v) else None
    return x


def write_metrics(path: Path, metrics: Mapping[str, Any]) -> None:
    """Write metrics.json (NaN and infinity written as null, keys in insertion order)."""
    path.write_text(json.dumps(_jsonable(dict(metrics)), indent=2) + "\n")


def run_scenario(
    name_or_path: str | Path,
    *,
    seed: int = 0,
    out: str | Path | None = None,
    overrides: Sequence[str] | Mapping[str, Any] = (),
    view: bool = False,
    progress: bool = False,
    workers: int | None = None,
    dask: str | None = None,
) -> RunOutput:
    """Run a scenario and write ``metrics.json``, figures and the recorded scene to ``out``.

    ``workers`` (a local process pool) and ``dask`` (``"local"`` or a scheduler address) run a
    sweep's trials in parallel where the runner has trials (see :mod:`uvsopt.sweep`); the
    numbers do not depend on them.
    """
    import inspect
    import time

    from uvsopt.runners import RUNNERS

    cfg = load_scenario(name_or_path, overrides)
    out_dir = Path(out) if out is not None else Path("runs") / cfg["name"]
    out_dir.mkdir(parents=True, exist_ok=True)
    runner: Callable[..., dict[str, Any]] = RUNNERS[cfg["kind"]]
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if "sweep" in inspect.signature(runner).parameters:
        extra["sweep"] = {"workers": workers, "dask": dask, "progress": progress}
    elif workers not in (None, 1) or dask is not None:
        log.warning("scenario kind %r has no parallel trials; --workers/--dask ignored",
                    cfg["kind"])
    metrics = runner(cfg, seed=seed, out_dir=out_dir, view=view, progress=progress, **extra)
    wall = time.perf_counter() - t0
    ordered = {"scenario": cfg["name"], "seed": seed, **metrics, "wall_time_s": wall}
    write_metrics(out_dir / "metrics.json", ordered)
    (out_dir / "scenario.json").write_text(json.dumps(_jsonable(cfg), indent=2) + "\n")
    files = sorted(p for p in out_dir.iterdir() if p.is_file())
    if view:
        import sys

        from uvsopt.viz.meshcat import replay

        # The live viewer replays the run just recorded; it blocks (until Ctrl-C) only when
        # someone is at a terminal to look at it.
        interactive = sys.stdin.isatty()
        viewer = replay(out_dir, block=interactive)
        if not interactive:
            viewer.close()
    return RunOutput(metrics=ordered, out_dir=out_dir, files=files)


# --- the simulated side: world and task from a validated scenario ----------------------------


def _place(obj: Mapping[str, Any], start_camera: np.ndarray, key: str) -> np.ndarray:
    """World points (n, 3) of a target or obstacle table."""
    from uvsopt.sim.scene import planar_points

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


def build_world(cfg: Mapping[str, Any]) -> tuple[Any, np.ndarray]:
    """The simulated world and the start configuration of a validated scenario."""
    from uvsopt.sim.camera import CameraMount, PinholeCamera
    from uvsopt.sim.robot import Robot
    from uvsopt.sim.scene import Obstacle, Scene
    from uvsopt.sim.tracker import Tracker, TrackerSettings
    from uvsopt.sim.world import World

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
    camera = PinholeCamera(c["fx"], c["fy"], c["cx"], c["cy"], c["width"], c["height"])
    mount = CameraMount(c["mount_link"], tuple(c["mount_xyz"]), tuple(c["mount_rpy"]))
    if c["mount_link"] not in robot.frame_names():
        raise ScenarioError(
            f"camera.mount_link must be a frame of {r['model']}, got {c['mount_link']!r}"
        )
    start_camera = robot.frame_pose(q0, mount.link) @ mount.link_from_camera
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
    from uvsopt.constraints import polygon_signed_distance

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
    within ``path_occlusion_px`` of an obstacle (negative: it covers a target point).
    """
    lo, hi = float(px_range[0]), float(px_range[1])
    s0_flat = world.true_features(q0)
    s0 = s0_flat.reshape(-1, 2)
    half = None if box is None or not np.any(np.asarray(box, float) > 0) else np.broadcast_to(
        np.asarray(box, float), q0.shape)

    def accept(q: np.ndarray) -> bool:
        if not world.robot.within_limits(q, 0.05):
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
    return random_goal(world, q0, rng, task["goal_px"], task["goal_fov_margin_px"],
                       box=task["goal_box"], rotation_deg=task["goal_rotation_deg"],
                       border_px=task["goal_border_px"],
                       occlusion_margin_px=task["goal_occlusion_margin_px"],
                       path_occlusion_px=task["goal_path_occlusion_px"])


def goal_image(
    world: Any, q_goal: np.ndarray, task: Mapping[str, Any], rng: np.random.Generator
) -> np.ndarray:
    """Teach by showing: the mean of ``task.goal_frames`` tracker readings at the goal
    configuration (M,), the only thing of the goal the controller is told."""
    return np.nanmean(
        [world.read(q_goal, rng, outliers=False).s for _ in range(task["goal_frames"])], axis=0
    )
