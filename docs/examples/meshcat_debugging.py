"""Debugging a servo run in meshcat: watch each step live, then keep the recording.

A live viewer (a meshcat server on 127.0.0.1, opened in a browser at the printed address)
shows the arm, the camera, its image and the goal image at every step of a Broyden servo on the
4-DOF WAM, through the loop's ``callbacks``; afterwards the whole run is recorded as an
animation and saved as one self-contained HTML page, which opens without a server.

Usage: ``python docs/examples/meshcat_debugging.py [--quick] [--out DIR]``
(without ``--quick`` the viewer stays up until Ctrl-C; ``--quick``, the test suite's mode,
closes it at the end).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import uvsopt
from uvsopt.scenario import load_scenario
from uvsopt.sim.setup import build_world
from uvsopt.sim.world import SimulatedSystem
from uvsopt.viz.meshcat import Viewer


def main() -> None:
    ap = argparse.ArgumentParser(description="watch a servo run in meshcat")
    ap.add_argument("--quick", action="store_true", help="close the viewer at the end")
    ap.add_argument("--out", type=Path, default=None, help="where the HTML page goes")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="uvsopt-meshcat-"))
    out.mkdir(parents=True, exist_ok=True)

    world, q0 = build_world(load_scenario("broyden_wam4"))
    q_goal = q0 + np.array([0.05, -0.04, 0.06, 0.05])
    s_goal = world.true_features(q_goal)  # the goal image (teach by showing)
    arm = SimulatedSystem(world, q0, rng=np.random.default_rng(0))

    viewer = Viewer(world)
    print(f"meshcat viewer at {viewer.open()}")  # open this address in a browser
    viewer.show(arm.q, s=arm.read_features(), s_goal=s_goal)
    steps = []

    def draw(t: int, q: np.ndarray, s: np.ndarray) -> None:
        # What the controller saw at step t; the viewer adds the true camera and image.
        viewer.show(arm.q, s=s, s_goal=s_goal)
        steps.append(t)

    J0 = uvsopt.orthogonal_motions(arm, arm, delta=0.02)
    result = uvsopt.run_servo(arm, arm, s_goal, uvsopt.BroydenSource(J0),
                              settings=uvsopt.LoopSettings(max_steps=100, tol_px=1.0),
                              callbacks=[draw])
    print(f"servo: {result.status} after {len(steps)} steps, "
          f"final image error {result.error_px[-1]:.2f} px")

    # The whole run as an animation (play and scrub it in the viewer's controls), saved too.
    viewer.record(arm.log, s_goal=s_goal, q_goal=q_goal)
    page = viewer.save_html(out / "servo.html")
    print(f"recorded scene: {page}")
    assert result.converged and len(steps) == len(result.error_px) - 1
    assert "MeshCat.Viewer" in page.read_text()
    try:
        while not args.quick:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()


if __name__ == "__main__":
    main()
