"""Constrained servoing from a scenario file of one's own: the QP step keeps a target point
clear of an obstacle that the straight image path drives across it.

The scenario is written here as TOML (any file on disk works the same way:
``uvsopt run path/to/mine.toml``). The method (``gm+qp``: robust memory Jacobian, QP step with
the occlusion margin) runs beside the unconstrained baseline (``gm+pinv``) on the same world
and goal, and both are judged by the simulator's ground truth.

Usage: ``python docs/examples/constrained_servoing.py [--quick] [--out DIR]``
(``--quick`` records a smaller memory: the test suite's mode).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import uvsopt

SCENARIO = """
description = "A square target; a tracked triangle between it and the camera on the way"
kind = "servo"

[robot]
model = "wam4"
start = [0.0, 0.6, 0.0, 1.9]

[target]
shape = "square"
size = 0.12
frame = "start_camera"          # placed relative to the camera at the start
center = [0.0, 0.0, 0.5]

[[obstacles]]
shape = "triangle"
size = 0.04
frame = "start_camera"
center = [0.03, -0.052, 0.25]
normal = [0.0, 0.0, -1.0]
tracked = [0, 1, 2]             # the tracker follows all three vertices

[task]                          # a goal whose straight image path crosses the triangle
goal_box = [0.2, 0.2, 0.2, 0.2]
goal_px = [0.0, 1000.0]
goal_fov_margin_px = 40.0
goal_occlusion_margin_px = 18.0
goal_path_occlusion_px = [-12.0, -2.0]

[tracker]
noise_px = 0.5

[database]                      # the memory recorded by random exploration before servoing
samples = 5000
radius = 0.22

[controller]
variants = ["gm+qp", "gm+pinv"] # the method first, then the baseline
gain = 0.2
max_step = 0.05
k = 100
max_steps = 300
tol_px = 1.2
settle_steps = 10
zeta_vov = 14.0                 # occlusion safety distance, px
prediction_tol_px = 3.0
"""


def main() -> None:
    ap = argparse.ArgumentParser(description="constrained servoing from one's own scenario")
    ap.add_argument("--quick", action="store_true", help="a smaller memory (the tests' mode)")
    ap.add_argument("--out", type=Path, default=None, help="output folder")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="uvsopt-constrained-"))
    path = out / "my_occlusion.toml"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(SCENARIO)
    overrides = ["database.samples=3000"] if args.quick else []
    run = uvsopt.run_scenario(path, seed=0, out=out / "run", overrides=overrides)
    m = run.metrics
    base = m["baselines"]["gm+pinv"]
    print(f"gm+qp  : {m['status']}, final error {m['final_image_error_px']:.2f} px, "
          f"min occlusion margin {m['min_occlusion_margin_px']:.1f} px, "
          f"occluded steps {m['occluded_steps']}")
    print(f"gm+pinv: {base['status']}, occluded steps {base['occluded_steps']}")
    print(f"figures and the recorded 3-D scene: {run.out_dir}")
    # The method succeeds with the margin kept; the straight path covers the point.
    assert m["success"] and m["occluded_steps"] == 0 and m["min_occlusion_margin_px"] > 0
    assert base["occluded_steps"] > 0


if __name__ == "__main__":
    main()
