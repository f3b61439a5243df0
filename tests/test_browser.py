"""A run's scene.html and the live viewer, loaded in a real browser (headless Chromium).

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``), so the
test opens no debugging port and needs no client package. It checks what a person would see:
the canvas is not blank, and hiding the robot, the camera frustum or the image plane changes
the picture, so each of them is really drawn; the page's own JavaScript scene tree and
animation are inspected too, and the page fetches nothing from the network.
"""

from __future__ import annotations

import base64
import io
import json
import os
import select
import signal
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

CHROMIUM = Path("/usr/bin/chromium")


def require_chromium(path: Path, env: dict[str, str]) -> None:
    """Skip when Chromium is missing on a developer's machine; fail under CI (``CI=true``),
    where .ci/run installs it, so that a broken install cannot pass as a skip."""
    if path.exists():
        return
    why = f"needs Chromium at {path}: install it with `apt-get install chromium`"
    if env.get("CI", "").strip().lower() in ("1", "true", "yes"):
        pytest.fail(f"CI=true and Chromium is missing: {why}", pytrace=False)
    pytest.skip(why)

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    # WebGL on the CPU (SwiftShader): opted into explicitly, as Chromium now requires.
    "--enable-unsafe-swiftshader",
    "--window-size=1200,800",
    "--hide-scrollbars",
    "--remote-debugging-pipe",
]

# JavaScript helpers evaluated in the page: walk meshcat's scene tree without creating nodes
# (its own find() creates what it does not find).
_JS_HELPERS = """
window.__node = function (path) {
  var n = viewer.scene_tree;
  for (var i = 0; i < path.length; i++) {
    n = n.children[path[i]];
    if (n === undefined) return null;
  }
  return n;
};
window.__count = function (path, kind) {
  var n = window.__node(path);
  if (n === null) return 0;
  var c = 0;
  n.object.traverse(function (o) { if (o[kind]) c += 1; });
  return c;
};
window.__frames = function (k) {
  return new Promise(function (resolve) {
    var step = function () { if (k-- <= 0) resolve(true); else requestAnimationFrame(step); };
    requestAnimationFrame(step);
  });
};
true;
"""


class Chromium:
    """Headless Chromium and one page, driven over the DevTools protocol on a pipe."""

    def __init__(self, profile: Path, timeout_s: float = 30.0) -> None:
        self.timeout_s = timeout_s
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()

        def child_fds() -> None:
            # Chromium reads commands on fd 3 and writes replies on fd 4.
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        with open(profile / "chromium.log", "wb") as log:
            self.proc = subprocess.Popen(
                [str(CHROMIUM), *FLAGS, f"--user-data-dir={profile}", "about:blank"],
                pass_fds=(3, 4), preexec_fn=child_fds, start_new_session=True,
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
            )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)[
            "sessionId"
        ]
        for domain in ("Page", "Network", "Runtime"):
            self.call(f"{domain}.enable", session=True)
        self.call("Emulation.setDeviceMetricsOverride", session=True, width=1200, height=800,
                  deviceScaleFactor=1, mobile=False)

    def _message(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._from_browser], [], [], max(left, 0.0))
            if not ready:
                raise TimeoutError(f"no reply from Chromium within {self.timeout_s} s")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise EOFError("Chromium closed its DevTools pipe")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, *, session: bool = False, **params: Any) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        while True:
            reply = self._message(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", session=True, expression=expression,
                           returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page JavaScript failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None) -> Any:
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.1)
        raise TimeoutError(f"the page never satisfied: {expression}")

    def navigate(self, url: str) -> None:
        self.events.clear()
        self.call("Page.navigate", session=True, url=url)
        self.wait_for("document.readyState === 'complete'")

    def screenshot(self) -> np.ndarray:
        data = self.call("Page.captureScreenshot", session=True, format="png")["data"]
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB"))

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (TimeoutError, EOFError, OSError, RuntimeError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)  # our own process group, started above
            self.proc.wait(timeout=10)
        for fd in (self._to_browser, self._from_browser):
            os.close(fd)


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Chromium]:
    require_chromium(CHROMIUM, dict(os.environ))
    chromium = Chromium(tmp_path_factory.mktemp("chromium-profile"))
    yield chromium
    chromium.close()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from uvsopt.run import run_scenario

    out = tmp_path_factory.mktemp("run")
    run_scenario("broyden_wam4", out=out, overrides=["controller.max_steps=20"])
    return out


def _changed_pixels(a: np.ndarray, b: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 24))


def _hide(browser: Chromium, path: list[str]) -> np.ndarray:
    """A screenshot with one scene node hidden (then shown again)."""
    node = f"window.__node({json.dumps(path)}).object"
    browser.evaluate(f"{node}.visible = false; viewer.set_dirty(); window.__frames(3)")
    shot = browser.screenshot()
    browser.evaluate(f"{node}.visible = true; viewer.set_dirty(); window.__frames(3)")
    return shot


def test_scene_html_renders_robot_frustum_and_image_plane(
    browser: Chromium, run_dir: Path, tmp_path: Path
) -> None:
    page = run_dir / "scene.html"
    assert page.is_file(), "the servo runner must write scene.html"
    browser.navigate(page.as_uri())
    browser.wait_for("window.uvsopt !== undefined && window.uvsopt.ready")
    browser.evaluate(_JS_HELPERS)

    # Self-contained: everything came from the file itself.
    urls = [e["params"]["request"]["url"] for e in browser.events
            if e["method"] == "Network.requestWillBeSent"]
    assert urls, "the page load was not observed"
    assert all(u.startswith(("file:", "data:")) for u in urls), urls

    meta = browser.evaluate("window.uvsopt.meta")
    root = ["meshcat", "uvsopt"]
    n_robot = browser.evaluate(f"window.__count({json.dumps(root + ['robot'])}, 'isMesh')")
    assert n_robot >= 5, "the WAM's links should be meshes in the scene"
    for part, kind in ((["camera", "frustum"], "isLineSegments"),
                       (["camera", "image", "backdrop"], "isMesh"),
                       (["camera", "image", "fov_band"], "isMesh"),
                       (["world", "target"], "isMesh"),
                       (["goal_camera", "frustum"], "isLineSegments")):
        assert browser.evaluate(f"window.__count({json.dumps(root + part)}, '{kind}')") >= 1, part
    marks = browser.evaluate(
        f"window.__count({json.dumps(root + ['camera', 'image', 'measured'])}, 'isMesh')"
    )
    assert marks == meta["n_points"] == 4

    # The recording: one frame per executed step, played by meshcat's animator.
    steps = len(np.load(run_dir / "trajectory.npz")["q"])
    assert meta["n_frames"] == min(steps, 300)
    duration = browser.evaluate("viewer.animator.duration")
    assert duration == pytest.approx((meta["n_frames"] - 1) / meta["fps"], rel=1e-4)
    assert browser.evaluate("viewer.animator.actions.length") > 5

    # Hold the first frame, so that every screenshot shows the same instant.
    browser.evaluate("viewer.animator.pause(); viewer.animator.seek(0); window.__frames(3)")
    shot = browser.screenshot()
    Image.fromarray(shot).save(tmp_path / "scene.png")
    assert shot.shape[:2] == (800, 1200)
    assert shot.std() > 10 and len(np.unique(shot.reshape(-1, 3), axis=0)) > 200, "blank canvas"
    assert _changed_pixels(shot, _hide(browser, root + ["robot"])) > 5000
    assert _changed_pixels(shot, _hide(browser, root + ["camera", "frustum"])) > 100
    assert _changed_pixels(shot, _hide(browser, root + ["camera", "image", "backdrop"])) > 500
    assert _changed_pixels(shot, _hide(browser, root + ["camera", "image", "goal"])) > 20

    # The animation moves the camera: the last frame shows it elsewhere.
    browser.evaluate(f"viewer.animator.seek({duration}); window.__frames(3)")
    assert _changed_pixels(shot, browser.screenshot()) > 200


def test_live_viewer_serves_on_localhost(browser: Chromium, run_dir: Path) -> None:
    from uvsopt.sim.setup import build_world
    from uvsopt.viz.meshcat import Viewer

    cfg = json.loads((run_dir / "scenario.json").read_text())
    world, q0 = build_world(cfg)
    with Viewer(world) as viewer:
        url = viewer.open()
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as reply:
            assert reply.status == 200
            assert b"MeshCat" in reply.read()
        viewer.show(q0, s=world.true_features(q0), s_goal=world.true_features(q0))
        browser.navigate(url)
        browser.evaluate("true")
        # The scene arrives over the websocket after the page has loaded.
        browser.wait_for("typeof viewer !== 'undefined'")
        browser.evaluate(_JS_HELPERS)
        browser.wait_for(
            "window.__count(['meshcat', 'uvsopt', 'robot'], 'isMesh') >= 5"
            " && window.__count(['meshcat', 'uvsopt', 'camera', 'frustum'], 'isLineSegments')"
            " >= 1"
        )
        browser.evaluate("window.__frames(3)")
        shot = browser.screenshot()
        assert shot.std() > 10, "blank canvas"
        # A live update reaches the browser: move the arm and watch the camera node follow.
        before = browser.evaluate("window.__node(['meshcat', 'uvsopt', 'camera'])"
                                  ".object.position.toArray()")
        viewer.show(q0 + 0.2)
        browser.wait_for("window.__node(['meshcat', 'uvsopt', 'camera']).object.position"
                         f".distanceTo(new MeshCat.THREE.Vector3({', '.join(map(str, before))}))"
                         " > 1e-3")
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url, timeout=5)


def _dominant(shot: np.ndarray, channel: int) -> int:
    """Pixels whose RGB ``channel`` exceeds both others by 80 or more."""
    c = shot.astype(int)
    others = [k for k in range(3) if k != channel]
    return int(np.count_nonzero((c[:, :, channel] - c[:, :, others].max(axis=2)) > 80))


def test_camera_frames_show_on_the_image_plane(browser: Chromium, run_dir: Path,
                                               tmp_path: Path) -> None:
    from uvsopt.sim.setup import build_world
    from uvsopt.sim.world import SimulatedSystem
    from uvsopt.viz.meshcat import Viewer

    world, q0 = build_world(json.loads((run_dir / "scenario.json").read_text()))
    system = SimulatedSystem(world, q0, rng=np.random.default_rng(0))
    for _ in range(5):
        system.command(np.full(world.n_joints, 0.002))
    red, green = np.zeros((120, 160, 3), np.uint8), np.zeros((120, 160, 3), np.uint8)
    red[:, :, 2], green[:, :, 1] = 230, 230  # BGR frames
    viewer = Viewer(world)
    viewer.record(system.log, s_goal=world.true_features(q0), images={0: red, 3: green})
    page = viewer.save_html(tmp_path / "frames.html")
    browser.navigate(page.as_uri())
    browser.wait_for("window.uvsopt !== undefined && window.uvsopt.ready")
    browser.evaluate(_JS_HELPERS)
    frame = ["meshcat", "uvsopt", "camera", "image", "frame"]

    browser.evaluate("viewer.animator.pause(); viewer.animator.seek(0); window.__frames(3)")
    first = browser.screenshot()
    # The red frame is drawn (the scene has no other saturated red), and it is that node.
    assert _dominant(first, 0) > 300, "the first camera frame is not on the image plane"
    assert _changed_pixels(first, _hide(browser, [*frame, "f0"])) > 300
    duration = browser.evaluate("viewer.animator.duration")
    browser.evaluate(f"viewer.animator.seek({duration}); window.__frames(3)")
    last = browser.screenshot()
    Image.fromarray(last).save(tmp_path / "frames.png")
    assert _dominant(last, 1) > 300 and _dominant(last, 0) < 0.1 * _dominant(first, 0), \
        "at the end the second frame should replace the first"


@pytest.mark.parametrize(("ci", "outcome"), [
    ("true", pytest.fail.Exception), ("1", pytest.fail.Exception),
    ("", pytest.skip.Exception), ("false", pytest.skip.Exception),
])
def test_a_missing_chromium_fails_under_ci_and_skips_elsewhere(
        ci: str, outcome: type[BaseException], tmp_path: Path) -> None:
    with pytest.raises(outcome, match="Chromium"):
        require_chromium(tmp_path / "no-chromium", {"CI": ci})
    require_chromium(Path(__file__), {"CI": ci})  # present: neither
