"""The live dashboard in a real headless Chromium (Debian's chromium and chromium-driver),
driven over the W3C WebDriver protocol on loopback: the page loads, its numbers and its force
plot change as frames stream, and a screenshot is saved (VSENSOR_DASHBOARD_PNG=path keeps it,
as docs/figures/dashboard.png is made)."""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsensor_env.apps.video import render_video
from vsensor_env.live import LiveSensor
from vsensor_env.live.dashboard import Dashboard
from vsensor_env.live.sources import ImageFolderSource

sys.path.insert(0, str(Path(__file__).parent))
from live_helpers import decode_frames  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None or DRIVER is None,
    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)",
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _WebDriver:
    """The few W3C WebDriver calls the test needs, against chromedriver on loopback."""

    def __init__(self, profile: Path) -> None:
        self.port = _free_port()
        self.proc = subprocess.Popen(
            [DRIVER, f"--port={self.port}", "--allowed-ips=127.0.0.1"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        deadline = time.time() + 20
        while True:
            try:
                if self._call("GET", "/status")["value"]["ready"]:
                    break
            except OSError:
                pass
            if time.time() > deadline:
                raise RuntimeError("chromedriver did not start")
            time.sleep(0.1)
        args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                f"--user-data-dir={profile}", "--window-size=1280,960"]  # fmt: skip
        caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome", "goog:chromeOptions": {
            "binary": CHROMIUM, "args": args}}}}  # fmt: skip
        self.session = self._call("POST", "/session", caps)["value"]["sessionId"]

    def _call(self, method: str, path: str, body: dict | None = None) -> dict:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(
            f"http://127.0.0.1:{self.port}{path}", data=data, method=method,
            headers={"Content-Type": "application/json"},
        )  # fmt: skip
        with urllib.request.urlopen(req, timeout=60) as resp:
            return json.loads(resp.read())

    def go(self, url: str) -> None:
        self._call("POST", f"/session/{self.session}/url", {"url": url})

    def js(self, script: str):
        body = {"script": script, "args": []}
        return self._call("POST", f"/session/{self.session}/execute/sync", body)["value"]

    def screenshot(self) -> bytes:
        return base64.b64decode(self._call("GET", f"/session/{self.session}/screenshot")["value"])

    def close(self) -> None:
        try:
            self._call("DELETE", f"/session/{self.session}")
        finally:
            self.proc.terminate()
            self.proc.wait(timeout=10)


_READ = """
const p = document.getElementById('plot');
return {updates: Number(p.dataset.updates), points: Number(p.dataset.points),
        frame: document.getElementById('frame').textContent,
        forces: document.getElementById('forces').textContent,
        calibration: document.getElementById('calibration').textContent,
        lost: document.getElementById('lost').textContent,
        rate: document.getElementById('rate').textContent,
        plot: p.toDataURL().length + ':' + p.toDataURL().slice(-64)};
"""


def test_the_dashboard_page_updates_in_a_headless_browser(tmp_path):
    # Two crank turns at a constant 2 rev/s filmed at 30 fps, played again and again: a
    # machine that keeps running, with no jump where the loop closes.
    rep = render_video(
        tmp_path / "loop.mkv", 1.0, width=560, height=300, law=4 * np.pi, frame_rate=30.0
    )
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, frame in enumerate(decode_frames(rep.video)):
        cv2.imwrite(str(folder / f"{k:03d}.png"), frame)

    class Replay(ImageFolderSource):
        def __init__(self, folder):
            super().__init__(folder, frame_rate=30.0, realtime=True)
            self.files = self.files * 120

    dashboard = Dashboard(port=0).start(
        sensor="kalman", source="a running machine", frame_rate=30.0
    )
    live = LiveSensor(Replay(folder), "kalman", frame_rate=30.0, preview=dashboard.show)
    runner = threading.Thread(target=lambda: [None for _ in live], daemon=True)
    runner.start()
    driver = _WebDriver(tmp_path / "profile")
    try:
        driver.go(dashboard.url)
        deadline, first = time.time() + 30, None
        while time.time() < deadline:
            state = driver.js(_READ)
            if first is None and state["points"] > 0 and state["updates"] >= 2:
                first = state
            elif first is not None and state["updates"] >= first["updates"] + 5:
                break
            time.sleep(0.2)
        assert first is not None, f"the plot never drew a force: {state}"
        later = driver.js(_READ)
        png = driver.screenshot()
    finally:
        driver.close()
        live.stop()
        runner.join(timeout=10)
        dashboard.close()
    assert later["frame"] != first["frame"] and later["forces"] != first["forces"]
    assert later["plot"] != first["plot"], "the force plot did not change"
    assert later["updates"] > first["updates"] and later["points"] > 0
    assert "calibrated" in later["calibration"] and later["lost"].startswith("0 of 3")
    assert later["rate"].endswith("fps")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    (tmp_path / "dashboard.png").write_bytes(png)
    keep = os.environ.get("VSENSOR_DASHBOARD_PNG")
    if keep:
        Path(keep).write_bytes(png)
