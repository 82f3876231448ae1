"""The viewer as a person sees it: headless Chromium opens `testbed view` and the exported HTML.

Needs Debian's chromium (``apt-get install -y chromium``; ``.ci/run`` installs it); skipped without it.
WebGL runs on SwiftShader (no GPU needed). Chromium is driven over its DevTools protocol: the test
polls screenshots until the scene is drawn (``--screenshot`` with ``--virtual-time-budget`` never
returns on the exported page, whose player keeps timers running). Screenshots go to ``$TESTBED_ARTIFACTS`` (default: the
test's tmp folder). With ``TESTBED_README_SCREENSHOT=docs/viewer.png`` the test also writes the
README's screenshot (the viewer's, scaled to 960 x 600, palette PNG); with
``TESTBED_README_EPISODE=runs/demo/episode.npz`` it shows that recording (the demo episode) instead
of the test's own.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import socket
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from testbed.data.recording_reader import read_recording
from tests.viz_episodes import record_episode

CHROMIUM = Path("/usr/bin/chromium") if Path("/usr/bin/chromium").exists() else shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium; "
                                                         ".ci/run installs it)")
WINDOW = (1280, 800)
CLI = "import sys; from testbed.cli import main; sys.exit(main(sys.argv[1:]))"


class _Chromium:
    """Headless Chromium driven over the DevTools protocol (no extra package: ``websockets`` comes with viser)."""

    def __init__(self, profile: Path):
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
               f"--window-size={WINDOW[0]},{WINDOW[1]}", f"--remote-debugging-port={self.port}", "about:blank"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self._id = 0
        deadline = time.time() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=2) as resp:
                    pages = [t for t in json.load(resp) if t["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.time() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.2)
        from websockets.sync.client import connect

        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=10)

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv(timeout=60))
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _screenshot(url: str, out: Path, profile: Path, wait_s: float = 45.0) -> np.ndarray:
    """Open ``url``, wait until the scene is drawn (obstacles and people visible, then one more second for
    the rest to settle) or ``wait_s`` passes, save the PNG to ``out`` and return its RGB pixels."""
    browser = _Chromium(profile)
    try:
        browser.call("Page.enable")
        browser.call("Emulation.setDeviceMetricsOverride", width=WINDOW[0], height=WINDOW[1], deviceScaleFactor=1,
                     mobile=False)
        browser.call("Page.navigate", url=url)
        deadline = time.time() + wait_s
        while True:
            time.sleep(1.0)
            png = browser.screenshot()
            img = _rgb(png)
            if (_obstacle_pixels(img) > 300 and _flow0_pixels(img) > 300) or time.time() > deadline:
                break
        # dismiss notifications (SwiftShader triggers a "software rendering" one) as a person would
        browser.call("Runtime.evaluate", expression="document.querySelectorAll("
                     "'.mantine-Notification-closeButton').forEach(b => b.click())")
        time.sleep(1.0)
        png = browser.screenshot()
    finally:
        browser.close()
    out.write_bytes(png)
    return _rgb(png)


def _obstacle_pixels(img: np.ndarray) -> int:
    """Pixels of the obstacles' brown (150, 120, 95) under any shading: r > g > b, warm, not grey."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > g + 8) & (g > b + 5) & (r - b > 25) & (r - b < 110) & (r > 60) & (r < 230)).sum())


def _flow0_pixels(img: np.ndarray) -> int:
    """Pixels of the first flow's blue (31, 119, 180) under shading."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((b > r + 70) & (b > g + 25) & (g > r + 30)).sum())


def _assert_shows_scene(img: np.ndarray, where: str) -> None:
    assert img.shape[:2] == (WINDOW[1], WINDOW[0]), where
    assert img.std() > 15, f"{where}: the page looks blank (pixel std {img.std():.1f})"
    assert _obstacle_pixels(img) > 300, f"{where}: no obstacles drawn ({_obstacle_pixels(img)} brown pixels)"
    assert _flow0_pixels(img) > 300, f"{where}: no pedestrians drawn ({_flow0_pixels(img)} blue pixels)"


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    folder = Path(os.environ.get("TESTBED_ARTIFACTS") or tmp_path_factory.mktemp("screens"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def test_viewer_and_html_export_render_the_scene(tmp_path, artifacts):
    # TESTBED_README_EPISODE=runs/demo/episode.npz (from `testbed demo --headless`) shows the demo episode
    given = os.environ.get("TESTBED_README_EPISODE")
    episode = Path(given) if given else record_episode(tmp_path / "episode.npz", steps=20)
    rec = read_recording(episode)
    last = rec.frame(rec.num_steps - 1)
    if last.examples is not None and len(last.examples):  # pick the one nearest the robot among those with examples
        ids = np.unique(last.examples.query)
        pos = np.array([last.positions[np.flatnonzero(last.ids == i)[0]] if (last.ids == i).any() else [1e9, 1e9]
                        for i in ids])
        ref = last.robot_position if last.robot_position is not None else pos.mean(axis=0)
        picked = int(ids[np.argmin(np.linalg.norm(pos - ref, axis=1))])
    else:
        picked = int(last.ids[0])
    server = subprocess.Popen([sys.executable, "-c", CLI, "view", str(episode), "--port", "0", "--paused",
                               "--start", "-1", "--select", str(picked)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url, lines, deadline = None, [], time.time() + 60
        while url is None and time.time() < deadline:
            line = server.stdout.readline()
            if not line and server.poll() is not None:
                break
            lines.append(line)
            m = re.search(r"viewer at (http://127\.0\.0\.1:\d+/)", line)
            url = m.group(1) if m else None
        assert url, "the viewer did not start:\n" + "".join(lines)
        live = _screenshot(url, artifacts / "viewer.png", tmp_path / "profile-live")
    finally:
        server.terminate()
        server.wait(timeout=10)
    _assert_shows_scene(live, "viewer")
    panel = live[60:600, 960:1250]
    assert (panel > 240).all(-1).mean() > 0.3, "the GUI panel is missing"

    html = tmp_path / "episode.html"
    subprocess.run([sys.executable, "-c", CLI, "view", str(episode), "--export-html", str(html)], check=True,
                   capture_output=True, timeout=120)
    exported = _screenshot(html.as_uri(), artifacts / "export.png", tmp_path / "profile-html")
    _assert_shows_scene(exported, "exported HTML")

    readme = os.environ.get("TESTBED_README_SCREENSHOT")
    if readme:
        from PIL import Image

        small = Image.open(artifacts / "viewer.png").convert("RGB").resize((960, 600), Image.Resampling.LANCZOS)
        small.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(readme, optimize=True)
