"""What every scenario key means: unit and description, and the docs/scenarios.md generator.

``SCHEMA`` in :mod:`uvsopt.scenario` fixes each key's type and default; this table says what it
is for. A test checks that every key of the schema is described here and that
docs/scenarios.md is the output of :func:`scenarios_markdown`.
"""

from __future__ import annotations

from typing import Any

#: dotted key -> (unit, description)
KEY_DOCS: dict[str, tuple[str, str]] = {
    "name": ("", "scenario name (default: the file's stem)"),
    "description": ("", "one line shown by `uvsopt list`"),
    "kind": ("", "which runner: `servo`, `jacobian`, `planning`, `replanning`, `trifocal`, ..."),
    "robot.model": ("", "`wam4`, `puma560`, `ur5` or a path to a URDF"),
    "robot.locked_joints": ("rad", "joints fixed at a value, e.g. `{wam_j3 = 0.0}` (E9, 3-DOF)"),
    "robot.start": ("rad", "start configuration (empty: the robot's neutral configuration)"),
    "robot.joint_noise": ("rad", "standard deviation of noise on the joint readings"),
    "camera.fx": ("px", "focal length along u"),
    "camera.fy": ("px", "focal length along v"),
    "camera.cx": ("px", "principal point u"),
    "camera.cy": ("px", "principal point v"),
    "camera.width": ("px", "image width"),
    "camera.height": ("px", "image height"),
    "camera.mount_link": ("", "robot frame the camera is fixed to (eye-in-hand)"),
    "camera.mount_xyz": ("m", "camera position in the mount frame"),
    "camera.mount_rpy": ("rad", "camera orientation in the mount frame (roll, pitch, yaw)"),
    "camera.perturb_focal": ("", "per seed, fx and fy are each scaled by 1 + U(-a, a) "
                             "(the scene is placed with the nominal camera; 0: off)"),
    "camera.perturb_center_px": ("px", "per seed, cx and cy are each shifted by U(-b, b)"),
    "camera.perturb_mount_rad": ("rad", "per seed, the mount is rotated by U(0, c) about a "
                                 "random axis"),
    "target.shape": ("", "`square`, `rectangle`, `triangle`, `line`, `six` (general position)"),
    "target.size": ("m", "edge length of the unit layout"),
    "target.frame": ("", "`start_camera` (relative to the camera at the start) or `world`"),
    "target.center": ("m", "centre of the planar object in that frame"),
    "target.normal": ("", "plane normal in that frame"),
    "target.rotation": ("rad", "in-plane rotation"),
    "target.points": ("m", "explicit points `[[x, y, z], ...]` in that frame (overrides shape)"),
    "obstacles": ("", "array of tables `[[obstacles]]`, each with the target's keys and `tracked`"),
    "obstacles.tracked": ("", "indices of the tracked vertices (default: all)"),
    "obstacles.appear_step": ("", "first step at which the obstacle is in the scene (0: from the "
                                  "start; > 0: it appears mid-run and is in no memory)"),
    "obstacles.slide_from": ("m", "offset (in its frame) from which it slides to its place "
                                  "(`[0.0]`: placed there)"),
    "obstacles.slide_steps": ("", "steps of the slide from `slide_from` to its place"),
    "obstacles.velocity": ("m/step", "translation per step after the slide (in its frame; "
                                     "`[0.0]`: it stays)"),
    "task.goal": ("rad", "goal configuration that records the goal image (empty: random)"),
    "task.goal_px": ("px", "range of the per-point image displacement of a random goal"),
    "task.goal_fov_margin_px": ("px", "a random goal keeps every point this far inside the image"),
    "task.goal_frames": ("", "tracker frames averaged into the goal image (teach by showing)"),
    "task.goal_box": ("rad", "draw random goals uniformly in start +- box per joint (0: off)"),
    "task.goal_rotation_deg": ("deg", "range of the goal image's rotation about the centroid"),
    "task.goal_border_px": ("px", "range of the goal image's smallest FOV margin (hi 0: off)"),
    "task.goal_occlusion_margin_px": ("px", "a random goal keeps this image distance to obstacles"),
    "task.goal_path_occlusion_px": ("px", "range of the straight path's worst occlusion margin "
                                          "(hi 0: off; negative: the direct path occludes)"),
    "task.goal_obstacles_in_view": ("", "a random goal shows every tracked obstacle vertex"),
    "task.goal_draws": ("", "configurations a goal draw tries (box; 1/50 as directions)"),
    "tracker.noise_px": ("px", "Gaussian noise on every coordinate"),
    "tracker.outlier_rate": ("", "fraction of frames with one outlier point"),
    "tracker.outlier_types": ("", "drawn from `lost`, `offset`, `swap` (docs/method.md section 4)"),
    "tracker.offset_px": ("px", "size of an offset outlier"),
    "tracker.lost_value": ("", "a lost point reads `nan` or `zero` (the source's)"),
    "tracker.border_px": ("px", "points closer than this to the border are lost"),
    "tracker.outlier_start_step": ("", "first servo step with tracker outliers (E8: 60)"),
    "database.samples": ("", "readings recorded by random exploration (0: no memory)"),
    "database.center": ("rad", "centre of the explored joint box (empty: the start)"),
    "database.radius": ("rad", "half-width of the explored joint box"),
    "database.joint_radius": ("rad", "per-joint half-widths of the explored box (0: `radius`)"),
    "database.rate_hz": ("Hz", "exploration recording rate"),
    "database.speed": ("rad/s", "exploration joint speed"),
    "database.outlier_fraction": ("", "fraction of stored samples corrupted (one point each)"),
    "database.outlier_types": ("", "types of the stored outliers"),
    "database.repeat_tol": ("rad", "a sample within this of a stored q is rejected as a repeat"),
    "controller.jacobian": ("", "`broyden` or `memory`"),
    "controller.law": ("", "`pinv` ((4.3), docs/method.md) or `qp` (constrained step)"),
    "controller.gain": ("", "the gain lambda of the UVS law (the QP's `lam`)"),
    "controller.max_step": ("rad", "largest joint change per step"),
    "controller.alpha": ("", "Broyden update rate"),
    "controller.delta": ("rad", "orthogonal exploratory motion per joint"),
    "controller.max_steps": ("", "step budget"),
    "controller.tol_px": ("px", "RMS image error counted as converged"),
    "controller.settle_steps": ("", "consecutive steps under tolerance to stop"),
    "controller.min_step": ("rad", "Broyden: smaller steps are not used for an update"),
    "controller.estimator": ("", "M-estimator: `gm`, `bw`, `huber`, `cauchy`, `l1`, `ls`"),
    "controller.k": ("", "neighbours per robust estimate"),
    "controller.model": ("", "neighbourhood model of the memory's robust fit: `linear` (first "
                         "order), `auto` (second order where rows suffice, order chosen per "
                         "point by cross-validation), `quadratic`"),
    "controller.curvature": ("", "first-order fit (`controller.model = \"linear\"`): `refit` "
                             "(its inliers refitted by second-order least squares, kept per "
                             "point where leave-one-out error is smaller) or `none` (default)"),
    "controller.continuity_px": ("px", "keep a reading the memory's fit labels an outlier "
                                 "while it continues a trusted reading within this many px of "
                                 "the motion its Jacobian explains; 0 (default): off"),
    "controller.extrapolation_sd": ("sd", "keep a reading the memory's fit labels an outlier "
                                    "where the neighbours that tracked the point lie beyond "
                                    "this many standard deviations to one side of the query "
                                    "(the fit extrapolates); 0 (default): off"),
    "controller.grow": ("", "append every reading to the memory"),
    "controller.variants": ("", "`<jacobian>+<law>` runs on the same seed, e.g. `gm+qp`, `ls+qp`"),
    "controller.mu": ("px^2/rad^2", "QP damping of the joint step"),
    "controller.joint_margin": ("rad", "joint-limit safety margin"),
    "controller.zeta_fov": ("px", "FOV safety distance (the source: 10 px)"),
    "controller.zeta_vov": ("px", "occlusion safety distance (the source: 10 px)"),
    "controller.influence_fov": ("px", "FOV margin below which the damper engages"),
    "controller.influence_vov": ("px", "occlusion margin below which the damper engages"),
    "controller.xi": ("px/step", "damper gain"),
    "controller.prediction_tol_px": ("px", "robust dampers: a point's observed one-step "
                                     "prediction error beyond this tightens its dampers "
                                     "(0: nominal dampers)"),
    "controller.slack_weight": ("", "weight of the soft image constraints' slack"),
    "controller.solver": ("", "CasADi conic plugin: `qpoases`, `osqp`, `proxqp`, `daqp`"),
    "pixels.enabled": ("", "readings through pixels: render each frame and track its tags "
                       "(target noise and outliers then come from the image only)"),
    "pixels.renderer": ("", "`auto` (MuJoCo when GL is available, else OpenCV), `mujoco`, "
                        "`opencv`"),
    "pixels.tag_size": ("m", "side of the tag36h11 tag on each target point (0: half the "
                        "smallest point spacing)"),
    "pixels.detect_every": ("frames", "tag detection every this many frames, optical flow "
                            "in between"),
    "pixels.gate_px": ("px", "a detection farther than this from a tag's track is refused"),
    "pixels.outlier_px": ("px", "a tracked point this far from its true projection counts as "
                          "an image-born outlier"),
    "pixels.distractors": ("m", "centres of look-alike tags in the target's plane "
                           "(start-camera frame)"),
    "pixels.distractor_ids": ("", "tag36h11 codes of the distractors (point i's tag is code i)"),
    "pixels.cover": ("m", "vertices of a polygon drawn in front of the target that no model "
                     "knows of (start-camera frame; empty: none): partial covering"),
    "pixels.obstacle_tag_size": ("m", "side of a tag36h11 tag stuck on each tracked obstacle "
                                 "vertex, whose tracked centre is that vertex's reading (0: the "
                                 "vertices' projections plus the tracker's noise)"),
    "pixels.clutter_from_step": ("step", "the cover and distractors appear in a servo's frames "
                                 "from this loop step on, and not in the memory's or the goal "
                                 "image's (0: in every frame)"),
    "pixels.hand": ("m", "vertices of a polygon in front of the target shown in the first "
                    "`hand_frames` frames of the clutter (the hand that lays it; start-camera "
                    "frame; empty: none)"),
    "pixels.hand_frames": ("frames", "how many frames the hand is in view"),
    "timing.frame_period_s": ("s", "camera frame period: one servo step per frame; a joint step "
                              "is the velocity step / period held over the frame"),
    "timing.latency_frames": ("frames", "the camera delivers the frame captured this many "
                              "frames ago (stamped with its capture time)"),
    "timing.joint_lag_s": ("s", "time constant tau of the joints' first-order response to a "
                           "velocity command (0: exact)"),
    "timing.accel_limit": ("rad/s^2", "the simulated joints' acceleration limit (0: none)"),
    "timing.drop_rate": ("", "probability that a frame is dropped (the camera repeats its last "
                         "frame, old stamp)"),
    "timing.jitter_s": ("s", "standard deviation of each frame interval"),
    "timing.latency_aware": ("", "the controller predicts stale readings forward and pairs each "
                             "with the joints at its capture time (false: latency-blind)"),
    "timing.max_age_s": ("s", "a reading older than this is not predicted: the step is held"),
    "timing.lag_model_s": ("s", "the controller's model of the joints' time constant (the "
                           "arm's published one): the law acts on the image where the joints "
                           "will coast to (0: off)"),
    "timing.watchdog_lost_s": ("s", "watchdog: zero velocity and stop when no target point is "
                               "measured for longer (0: off)"),
    "timing.watchdog_stale_s": ("s", "watchdog: zero velocity and stop on a reading older "
                                "than this (0: off)"),
    "timing.watchdog_budget_s": ("s", "watchdog: a step computing longer has its command "
                                 "dropped (zero; 0: off)"),
    "timing.watchdog_max_speed": ("rad/s", "watchdog: zero velocity and stop before a command "
                                  "faster than this (0: off)"),
    "timing.watchdog_max_accel": ("rad/s^2", "watchdog: zero velocity and stop before a "
                                  "command changing the velocity faster (0: off)"),
    "experiment": ("", "the runner's own settings (see the runner's `DEFAULTS`)"),
}


def _flat(schema: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in schema.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key not in ("robot.locked_joints", "experiment"):
            out += _flat(v, key + ".")
        elif key == "obstacles":
            out.append((key, []))
            out += [(f"obstacles.{kk}", vv) for kk, vv in v[0].items()
                    if f"obstacles.{kk}" in KEY_DOCS]
        else:
            out.append((key, v))
    return out


def schema_keys() -> list[str]:
    """Every documented-or-not key of the schema, flattened (obstacle keys once)."""
    from uvsopt.scenario import SCHEMA

    return [k for k, _ in _flat(SCHEMA)]


def scenarios_markdown() -> str:
    """docs/scenarios.md: every key with type, default, unit and meaning."""
    from uvsopt.scenario import SCHEMA, scenario_defaults

    defaults = scenario_defaults()

    def default_of(key: str) -> Any:
        node: Any = defaults
        for part in key.split("."):
            if isinstance(node, list):
                return None
            node = node.get(part) if isinstance(node, dict) else None
        return node

    def type_of(v: Any) -> str:
        return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
                dict: "table"}.get(type(v), "")

    lines = [
        "# Scenario files",
        "",
        "A scenario is a TOML file: `uvsopt run my.toml` runs it, `uvsopt run NAME` runs a",
        "shipped one (`uvsopt list`). Every key has a type and a default; unknown keys and",
        "values of the wrong type are refused with an error naming the key. `--set key=value`",
        "overrides any key with a TOML value: `--set camera.fx=480`,",
        "`--set camera.mount_rpy=[0.05,-0.04,0.1]`, `--set experiment.trials=10`.",
        "",
        "Because the method is uncalibrated, changing any camera key (intrinsics, mount) needs no",
        "other change anywhere: the controller never sees these numbers.",
        "",
        "A minimal file:",
        "",
        "```toml",
        'description = "Broyden UVS on the WAM"',
        'kind = "servo"',
        "[robot]",
        'model = "wam4"',
        "start = [0.0, 0.6, 0.0, 1.9]",
        "[target]",
        'shape = "square"',
        "size = 0.12",
        "center = [0.0, 0.0, 0.5]   # 0.5 m in front of the start camera",
        "```",
        "",
        "| key | type | default | unit | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for key, raw in _flat(SCHEMA):
        unit, text = KEY_DOCS.get(key, ("", "(undocumented)"))
        d = default_of(key) if not key.startswith("obstacles") else (
            [] if key == "obstacles" else raw)
        shown = "" if d is None else f"`{d!r}`".replace("'", '"').replace("|", "\\|")
        lines.append(f"| `{key}` | {type_of(raw)} | {shown} | {unit} | {text} |")
    lines += [
        "",
        "Kinds and their `[experiment]` settings: `jacobian` (E1-E6) takes the keys of",
        "`uvsopt.runners.jacobian.DEFAULTS` (`mode`, `trials`, `samples`, `radius`, `k`, `ks`,",
        "`fraction`, `fractions`, `types`, `estimators`, `replacements`, `delta`, `lost_value`,",
        "`model`, `neighbourhood`, `min_seen`, `pool_factor`,",
        "...); the other kinds document theirs in their runner module.",
        "",
    ]
    return "\n".join(lines)
