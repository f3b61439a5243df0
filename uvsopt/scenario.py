"""Scenario files: TOML -> validated settings -> world, task and runner -> metrics.

A scenario is a TOML file (shipped under ``scenarios/`` or anywhere on disk). Every key has a
type and a default in :data:`SCHEMA`; unknown keys and values of the wrong type are refused
with a :class:`~uvsopt.errors.ScenarioError` that names the key. ``--set a.b=value`` overrides
take TOML values (``--set camera.mount_rpy=[0.05,-0.04,0.1]``).

This module is configuration only: the simulated world of a scenario is built by
:mod:`uvsopt.sim.setup`, and :func:`uvsopt.run.run_scenario` runs it.
"""

from __future__ import annotations

import copy
import logging
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uvsopt.errors import ScenarioError
from uvsopt.resources import shipped_dir

log = logging.getLogger(__name__)

SCENARIOS_DIR = shipped_dir("scenarios")

#: Scenario kinds, one runner each (:data:`uvsopt.runners.RUNNERS`, which a test compares).
KINDS = ("servo", "jacobian", "planning", "trifocal", "fault_campaign", "video", "replanning")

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
        "perturb_focal": 0.0,
        "perturb_center_px": 0.0,
        "perturb_mount_rad": 0.0,
    },
    "target": dict(_OBJECT),
    # appear_step / slide_from / slide_steps / velocity: an obstacle that appears or moves
    # during the run (uvsopt.sim.dynamic); such an obstacle is in no memory.
    "obstacles": [dict(_OBJECT, tracked=[0], shape="triangle", center=[0.0, 0.0, 0.3],
                       appear_step=0, slide_from=[0.0], slide_steps=0, velocity=[0.0])],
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
        # Draw only goals whose image shows every tracked obstacle vertex (inside the draw, so
        # such goals are not refused one whole draw at a time).
        "goal_obstacles_in_view": False,
        # Random configurations tried by a goal draw before it gives up (rare goal kinds need
        # more).
        "goal_draws": 10000,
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
        "model": "linear",
        "curvature": "none",
        "continuity_px": 0.0,
        "extrapolation_sd": 0.0,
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
        "obstacle_tag_size": 0.0,
        "clutter_from_step": 0,
        "hand": [[0.0]],
        "hand_frames": 3,
    },
    # Time (uvsopt.sim.timing, uvsopt.control.timing, uvsopt.control.watchdog): all zero is a
    # run without timing, as before.
    "timing": {
        "frame_period_s": 1.0 / 30.0,
        "latency_frames": 0,
        "joint_lag_s": 0.0,
        "accel_limit": 0.0,
        "drop_rate": 0.0,
        "jitter_s": 0.0,
        "latency_aware": True,
        "max_age_s": 0.2,
        "lag_model_s": 0.0,
        "watchdog_lost_s": 0.0,
        "watchdog_stale_s": 0.0,
        "watchdog_budget_s": 0.0,
        "watchdog_max_speed": 0.0,
        "watchdog_max_accel": 0.0,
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


def scenario_defaults() -> dict[str, Any]:
    """Every scenario key's default value, as a fresh nested mapping."""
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
    d["pixels"]["hand"] = []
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
    cfg = _merge("", scenario_defaults(), raw, SCHEMA)
    for key, value in _override_items(overrides):
        cfg = _merge("", cfg, _nest(key.split("."), value), SCHEMA)
    if not cfg["name"]:
        cfg["name"] = path.stem
    if cfg["kind"] not in KINDS:
        raise ScenarioError(f"kind must be one of {sorted(KINDS)}, got {cfg['kind']!r}")
    return cfg


#: Names that moved: name -> (module, name there).
_MOVED = {
    "build_world": ("uvsopt.sim.setup", "build_world"),
    "goal_image": ("uvsopt.sim.setup", "goal_image"),
    "image_rotation_deg": ("uvsopt.sim.setup", "image_rotation_deg"),
    "random_goal": ("uvsopt.sim.setup", "random_goal"),
    "task_goal": ("uvsopt.sim.setup", "task_goal"),
    "run_scenario": ("uvsopt.run", "run_scenario"),
    "RunOutput": ("uvsopt.run", "RunOutput"),
    "write_metrics": ("uvsopt.run", "write_metrics"),
}


def __getattr__(name: str) -> Any:
    # Deprecated aliases of the names that moved out of this module (imported on use: the
    # module of run_scenario builds on this one).
    if name in _MOVED:
        module, attr = _MOVED[name]
        import importlib
        import warnings

        warnings.warn(f"uvsopt.scenario.{name} moved to {module}.{attr}", DeprecationWarning,
                      stacklevel=2)
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
