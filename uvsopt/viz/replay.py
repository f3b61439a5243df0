"""One-call helpers around the viewer: a run's page (``scene.html``) and the replay of a run.

:func:`record_scene` is what a runner calls to write ``DIR/scene.html``; :func:`replay` plays a
finished run's folder in the live viewer (``uvsopt view DIR``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array
from uvsopt.errors import InputError
from uvsopt.sim.world import World
from uvsopt.viz.meshcat import Viewer

__all__ = ["camera_images", "record_scene", "replay"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


def record_scene(
    path: str | os.PathLike[str],
    world: World,
    log: Sequence[Any],
    *,
    s_goal: Any,
    q_goal: Any = None,
    paths: Mapping[str, Any] | None = None,
    trees: Mapping[str, Any] | None = None,
    replaced: Any = None,
    fps: float = 30.0,
    max_frames: int = 300,
    n_images: int = 24,
) -> Path:
    """Write a run's recorded scene as one self-contained page (``DIR/scene.html``).

    What every runner calls; no server is started. Arguments are those of
    :meth:`Viewer.record`; when the world sees through pixels (a
    :class:`~uvsopt.sim.pixels.PixelWorld`), ``n_images`` of its camera frames, evenly spaced
    over the run, are rendered again from the logged poses (rendering is deterministic) and
    shown on the camera's image plane.

    Returns
    -------
    Path
        The page written.
    """
    viewer = Viewer(world)
    images = camera_images(world, [r.camera_pose for r in log], n_images)
    viewer.record(log, s_goal=s_goal, q_goal=q_goal, paths=paths, trees=trees,
                  replaced=replaced, images=images, fps=fps, max_frames=max_frames)
    return viewer.save_html(path)


def camera_images(
    world: World, camera_poses: Sequence[Any], n_images: int, scale: float = 0.5
) -> dict[int, NDArray[np.uint8]]:
    """Rendered camera frames at ``n_images`` steps spread evenly over a run (first and last
    kept), by step index, at ``scale`` of the camera's size; empty for a world that renders no
    frames (one that is not a :class:`~uvsopt.sim.pixels.PixelWorld`) or ``n_images`` = 0."""
    from uvsopt.sim.pixels import PixelWorld

    if not isinstance(world, PixelWorld) or n_images <= 0 or len(camera_poses) == 0:
        return {}
    import cv2

    picks = np.unique(np.linspace(0, len(camera_poses) - 1, min(n_images, len(camera_poses)))
                      .round().astype(int))
    out: dict[int, NDArray[np.uint8]] = {}
    for i in picks:
        image = world.renderer.render(np.asarray(camera_poses[i], np.float64)).image
        out[int(i)] = np.asarray(cv2.resize(image, None, fx=scale, fy=scale,
                                            interpolation=cv2.INTER_AREA), np.uint8)
    return out


def _load_run(run_dir: Path) -> tuple[World, dict[str, Array]]:
    """The world and the recorded arrays of a finished run's folder."""
    from uvsopt.sim.setup import build_world

    run_dir = Path(run_dir)
    need = [run_dir / "scenario.json", run_dir / "trajectory.npz"]
    missing = [p.name for p in need if not p.is_file()]
    if missing:
        raise InputError(
            f"run_dir must be the folder of a finished run (with scenario.json and "
            f"trajectory.npz, written by `uvsopt run`); {run_dir} lacks {missing}"
        )
    try:
        cfg = json.loads(need[0].read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"run_dir: {need[0]} is not valid JSON ({e})") from e
    world, _ = build_world(cfg)
    with np.load(need[1]) as npz:
        arrays = {k: np.asarray(npz[k]) for k in npz.files}
    for key in ("q", "s", "s_true", "camera_pose", "s_goal"):
        if key not in arrays:
            raise InputError(f"run_dir: {need[1]} has no {key!r} array (has {sorted(arrays)})")
    return world, arrays


def replay(
    run_dir: str | os.PathLike[str],
    *,
    zmq_url: str | None = None,
    block: bool = True,
    fps: float = 30.0,
    max_frames: int = 300,
) -> Viewer:
    """Replay a finished run (``uvsopt view DIR``) as an animation in the live viewer.

    The world is rebuilt from ``run_dir/scenario.json`` and the run read from
    ``run_dir/trajectory.npz``; the recording is sent to the server, so a browser that connects
    at any time can play and scrub it.

    Parameters
    ----------
    run_dir : path-like
        A run's output folder.
    zmq_url : str, optional
        A running meshcat server; default: start one on 127.0.0.1.
    block : bool
        Serve until interrupted (Ctrl-C), then stop the server. With False, return at once
        with the viewer open; the caller closes it.
    fps, max_frames
        As in :meth:`Viewer.record`.

    Returns
    -------
    Viewer
        The viewer (closed when ``block`` is True).
    """
    world, arrays = _load_run(Path(run_dir))
    viewer = Viewer(world, zmq_url=zmq_url)
    viewer.record_arrays(
        q=as_array(arrays["q"], "q", (None, world.n_joints)),
        s=as_array(arrays["s"], "s", (None, world.n_features), allow_nan=True),
        s_true=as_array(arrays["s_true"], "s_true", (None, world.n_features), allow_nan=True),
        camera_pose=as_array(arrays["camera_pose"], "camera_pose", (None, 4, 4)),
        s_goal=arrays["s_goal"], q_goal=arrays.get("q_goal"), paths=None, trees=None,
        replaced=arrays.get("replaced"), fps=fps, max_frames=max_frames,
        images=camera_images(world, list(arrays["camera_pose"]), 24),
    )
    url = viewer.open()
    if not block:
        return viewer
    # The one message a user of `uvsopt view` must see, whatever the log level.
    logger.warning("replaying %s at %s (Ctrl-C to stop)", run_dir, url)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
    return viewer

