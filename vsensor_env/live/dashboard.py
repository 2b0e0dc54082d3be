"""A live dashboard: a local web page with the frame, the forces and the tracking health.

``vsensor watch SOURCE --dashboard [PORT]`` serves it on ``http://127.0.0.1:PORT/``. The
server is the standard library's (``http.server``, one thread per request) and the page is one
self-contained HTML file with plain JavaScript drawing on ``<canvas>``: nothing is fetched from
outside, so it works offline and behind a plant's firewall. The page polls ``/state.json``
(about 10 times a second) and shows

* the latest frame (``/frame.jpg``, at most 960 px wide, refreshed up to 10 times a second)
  with the tracked markers drawn over it, a lost marker crossed out;
* the four forces with their ±2σ band (for sensors that report a std), scrolling over the last
  ``history_s`` seconds;
* the tracking health: markers lost, each marker's confidence (where the tracker reports one)
  and how it was found, the calibration state (and mm/px), the frame rate, the latency from a
  frame's arrival to its forces, and the frames dropped.

Endpoints: ``/`` (the page), ``/state.json?since=K`` (the run's facts and the frames after
frame K still in the history), ``/frame.jpg`` (the latest frame; 404 before the first).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

__all__ = ["Dashboard"]

_MAX_IMAGE_WIDTH = 960
_IMAGE_PERIOD_S = 0.1


def _nums(a: Any) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(a, float).ravel()]


class Dashboard:
    """The dashboard server (module docstring): give :meth:`show` to
    :class:`~vsensor_env.live.LiveSensor` as ``preview``.

    Arguments:
        port: TCP port (0: a free one; :attr:`url` says which).
        host: the address to listen on; ``127.0.0.1`` (default) keeps it on this machine.
        history_s: seconds of forces the page keeps and plots.
    """

    def __init__(self, *, port: int = 8765, host: str = "127.0.0.1", history_s: float = 10.0):
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"--dashboard port {port!r} must be an integer in 0..65535")
        self._lock = threading.Lock()
        self._history: deque[list] = deque(maxlen=max(60, int(history_s * 240)))
        self._arrivals: deque[float] = deque(maxlen=240)
        self._latency: deque[float] = deque(maxlen=240)
        self._latest: dict[str, Any] | None = None
        self._image: np.ndarray | None = None
        self._image_points: list = []  # the tracked points of the frame in _image [px]
        self._image_at = 0.0
        self._image_size = [0, 0]
        self.history_s = float(history_s)
        self.info: dict[str, Any] = {}
        try:
            self._server = ThreadingHTTPServer((host, port), self._handler())
        except OSError as exc:
            raise ValueError(
                f"--dashboard cannot listen on {host}:{port} ({exc.strerror or exc}); give "
                "another port"
            ) from exc
        self._server.daemon_threads = True
        self.host, self.port = host, self._server.server_address[1]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self, **info: Any) -> Dashboard:
        """Serve in a background thread; ``info`` (sensor, source, ...) goes into the state."""
        self.info = {k: v for k, v in info.items()}
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="vsensor-dashboard", daemon=True
        )
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._server.shutdown()
        self._server.server_close()

    # ------------------------------------------------------------------ fed per frame
    def show(self, image: np.ndarray | None, frame: Any) -> None:
        """Take a processed frame (``LiveSensor(preview=...)``): cheap; the image (None: keep
        the last one) is only downscaled (not encoded) and at most every 0.1 s."""
        now = time.perf_counter()
        record = [frame.index, frame.time_s, *_nums(frame.forces)]
        std = frame.forces_std
        record += _nums(std) if std is not None else [None] * 4
        with self._lock:
            self._arrivals.append(now)
            if not frame.held:
                self._latency.append(frame.latency_s)
            if np.isfinite(frame.forces).any() or not self._history:
                self._history.append(record)
            self._latest = {
                "frame": frame.index,
                "time_s": frame.time_s,
                "forces_N": _nums(frame.forces),
                "forces_std_N": None if std is None else _nums(std),
                "points_px": [_nums(p) for p in frame.points_px],
                "visible": [bool(v) for v in frame.visible],
                "confidence": None if frame.confidence is None else _nums(frame.confidence),
                "tracker": list(frame.tracker),
                "calibration": frame.calibration.to_dict(),
                "dropped_total": frame.dropped_total,
                "image_size": self._image_size
                if image is None
                else [image.shape[1], image.shape[0]],
            }
            self._image_size = self._latest["image_size"]
            due = image is not None and (
                self._image is None or now - self._image_at >= _IMAGE_PERIOD_S
            )
        if due:
            self._set_image(image, now, self._latest["points_px"], self._latest["visible"])

    def _set_image(self, image: np.ndarray, now: float, points: list, visible: list) -> None:
        import cv2

        h, w = image.shape[:2]
        if w > _MAX_IMAGE_WIDTH:
            size = (_MAX_IMAGE_WIDTH, max(1, round(h * _MAX_IMAGE_WIDTH / w)))
            small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        else:
            small = image.copy()
        with self._lock:
            self._image, self._image_at = small, now
            self._image_points = [p if v else None for p, v in zip(points, visible)]

    # ------------------------------------------------------------------ served
    def state(self, since: int = -1) -> dict[str, Any]:
        """What ``/state.json`` serves (module docstring)."""
        with self._lock:
            arrivals = list(self._arrivals)
            latency = list(self._latency)
            history = [r for r in self._history if r[0] > since]
            latest = dict(self._latest) if self._latest else None
        now = time.perf_counter()
        recent = [t for t in arrivals if now - t <= 2.0]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else None
        return {
            **self.info,
            "history_s": self.history_s,
            "latest": latest,
            "frame_rate_hz": rate,
            "latency_ms": None if not latency else 1000.0 * float(np.median(latency[-60:])),
            "history": history,
        }

    def jpeg(self) -> tuple[bytes, list] | None:
        """The latest frame as JPEG and the tracked points of that frame (None: no frame)."""
        import cv2

        with self._lock:
            image, points = self._image, self._image_points
        if image is None:
            return None
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
        return (buf.tobytes(), points) if ok else None

    def _handler(self):
        dashboard = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # no access log on stderr
                pass

            def _send(self, code: int, ctype: str, body: bytes, extra=()) -> None:
                self.send_response(code)
                for key, value in extra:
                    self.send_header(key, value)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:
                url = urlsplit(self.path)
                try:
                    if url.path in ("/", "/index.html"):
                        self._send(200, "text/html; charset=utf-8", PAGE.encode())
                    elif url.path == "/state.json":
                        since = parse_qs(url.query).get("since", ["-1"])[0]
                        try:
                            k = int(since)
                        except ValueError:
                            self._send(400, "text/plain", b"since must be a frame number")
                            return
                        body = json.dumps(dashboard.state(k), allow_nan=False).encode()
                        self._send(200, "application/json", body)
                    elif url.path == "/frame.jpg":
                        got = dashboard.jpeg()
                        if got is None:
                            self._send(404, "text/plain", b"no frame yet")
                        else:  # the markers of this very frame, to draw over it
                            points = ("X-Points", json.dumps(got[1], allow_nan=False))
                            self._send(200, "image/jpeg", got[0], extra=[points])
                    else:
                        self._send(404, "text/plain", b"not found")
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the browser went away

        return Handler


PAGE = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>FourBarVision live</title>
<style>
 body { font: 14px system-ui, sans-serif; margin: 12px; background: #f6f6f4; color: #222; }
 h1 { font-size: 18px; margin: 0 0 8px; }
 #top { display: flex; gap: 16px; align-items: flex-start; flex-wrap: wrap; }
 .card { background: #fff; border: 1px solid #ddd; border-radius: 6px; padding: 8px; }
 table { border-collapse: collapse; } td { padding: 2px 8px; } td.k { color: #666; }
 .bad { color: #b00020; font-weight: 600; } .ok { color: #1b7f3b; font-weight: 600; }
 #status { color: #666; margin-bottom: 6px; }
</style></head>
<body>
<h1>FourBarVision live: ground reactions from the camera</h1>
<div id="status">connecting...</div>
<div id="top">
 <div class="card"><canvas id="view" width="560" height="300"></canvas></div>
 <div class="card"><table id="health">
  <tr><td class="k">sensor</td><td id="sensor">-</td></tr>
  <tr><td class="k">source</td><td id="source">-</td></tr>
  <tr><td class="k">frame</td><td id="frame">-</td></tr>
  <tr><td class="k">time</td><td id="time">-</td></tr>
  <tr><td class="k">frame rate</td><td id="rate">-</td></tr>
  <tr><td class="k">latency</td><td id="latency">-</td></tr>
  <tr><td class="k">dropped</td><td id="dropped">-</td></tr>
  <tr><td class="k">markers lost</td><td id="lost">-</td></tr>
  <tr><td class="k">confidence</td><td id="confidence">-</td></tr>
  <tr><td class="k">tracker</td><td id="tracker">-</td></tr>
  <tr><td class="k">calibration</td><td id="calibration">-</td></tr>
  <tr><td class="k">F_xA F_yA F_xB F_yB</td><td id="forces">-</td></tr>
 </table></div>
</div>
<div class="card" style="margin-top:12px"><canvas id="plot" width="1000" height="400"
  data-updates="0" data-points="0"></canvas></div>
<script>
"use strict";
const NAMES = ["F_xA", "F_yA", "F_xB", "F_yB"];
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
const MARKER_COLORS = ["#ff3030", "#30d030", "#3060ff"];
let history = [], last = -1, info = null, img = new Image(), imgReady = false, imgBusy = false;
let imgPoints = [];
img.onload = () => { imgReady = true; imgBusy = false; };
img.onerror = () => { imgBusy = false; };
async function loadImage() {  // the frame with the points tracked in it (X-Points header)
  imgBusy = true;
  try {
    const resp = await fetch("frame.jpg", {cache: "no-store"});
    if (!resp.ok) { imgBusy = false; return; }
    const points = JSON.parse(resp.headers.get("X-Points") || "[]");
    const url = URL.createObjectURL(await resp.blob());
    img.onload = () => { URL.revokeObjectURL(url); imgPoints = points; imgReady = true;
                         imgBusy = false; };
    img.src = url;
  } catch (e) { imgBusy = false; }
}
const $ = (id) => document.getElementById(id);
const fmt = (v, d) => (v === null || v === undefined) ? "-" : v.toFixed(d);

function drawView(latest) {
  const c = $("view"), g = c.getContext("2d");
  g.fillStyle = "#333"; g.fillRect(0, 0, c.width, c.height);
  if (!latest) return;
  const [w, h] = latest.image_size, s = Math.min(c.width / w, c.height / h);
  if (imgReady) g.drawImage(img, 0, 0, w * s, h * s);
  imgPoints.forEach((p, i) => {
    if (p === null || p[0] === null) return;
    const x = p[0] * s, y = p[1] * s;
    g.strokeStyle = MARKER_COLORS[i]; g.lineWidth = 2;
    g.beginPath(); g.arc(x, y, 9, 0, 2 * Math.PI); g.stroke();
    g.fillStyle = "#fff"; g.font = "12px sans-serif"; g.fillText("P" + i, x + 11, y - 8);
  });
  latest.visible.forEach((v, i) => {
    if (v) return;
    g.fillStyle = "#ff5050"; g.font = "bold 13px sans-serif";
    g.fillText("P" + i + " lost", 8, 18 + 16 * i);
  });
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d"), W = c.width, H = c.height;
  g.clearRect(0, 0, W, H);
  const span = info ? info.history_s : 10;
  const tEnd = history.length ? history[history.length - 1][1] : 0, t0 = tEnd - span;
  const rows = history.filter((r) => r[1] >= t0);
  const left = 70, right = 10, band = H / 4;
  let drawn = 0;
  for (let j = 0; j < 4; j++) {
    const top = j * band + 6, bottom = (j + 1) * band - 14;
    let lo = Infinity, hi = -Infinity;
    rows.forEach((r) => {
      const f = r[2 + j], s = r[6 + j] || 0;
      if (f !== null) { lo = Math.min(lo, f - 2 * s); hi = Math.max(hi, f + 2 * s); }
    });
    if (!isFinite(lo)) { lo = -1; hi = 1; }
    if (hi - lo < 1e-6) { hi += 0.5; lo -= 0.5; }
    const X = (t) => left + (t - t0) / span * (W - left - right);
    const Y = (v) => bottom - (v - lo) / (hi - lo) * (bottom - top);
    g.strokeStyle = "#ccc"; g.strokeRect(left, top, W - left - right, bottom - top);
    g.fillStyle = "#444"; g.font = "12px sans-serif";
    g.fillText(NAMES[j] + " [N]", 4, top + 12);
    g.fillText(hi.toFixed(1), 4, top + 26); g.fillText(lo.toFixed(1), 4, bottom);
    // the +-2 sigma band, then the estimate
    g.fillStyle = COLORS[j] + "40"; g.beginPath(); let open = false;
    const seg = [];
    rows.forEach((r) => { if (r[2 + j] !== null && r[6 + j] !== null) seg.push(r); });
    seg.forEach((r, k) => { const x = X(r[1]), y = Y(r[2 + j] + 2 * r[6 + j]);
      if (k === 0) g.moveTo(x, y); else g.lineTo(x, y); open = true; });
    for (let k = seg.length - 1; k >= 0; k--) {
      const r = seg[k]; g.lineTo(X(r[1]), Y(r[2 + j] - 2 * r[6 + j])); }
    if (open) { g.closePath(); g.fill(); }
    g.strokeStyle = COLORS[j]; g.lineWidth = 1.5; g.beginPath(); let pen = false;
    rows.forEach((r) => {
      const f = r[2 + j];
      if (f === null) { pen = false; return; }
      if (!pen) { g.moveTo(X(r[1]), Y(f)); pen = true; } else g.lineTo(X(r[1]), Y(f));
      drawn++;
    });
    g.stroke();
  }
  g.fillStyle = "#444";
  g.fillText("t = " + fmt(t0, 1) + " s", left, H - 2);
  g.fillText(fmt(tEnd, 1) + " s", W - right - 50, H - 2);
  c.dataset.updates = String(Number(c.dataset.updates) + 1);
  c.dataset.points = String(drawn);
  c.dataset.last = String(last);
}

function showHealth(st) {
  const L = st.latest;
  $("sensor").textContent = st.sensor || "-";
  $("source").textContent = st.source || "-";
  $("rate").textContent = st.frame_rate_hz ? st.frame_rate_hz.toFixed(1) + " fps" : "-";
  $("latency").textContent = st.latency_ms !== null ? st.latency_ms.toFixed(1) + " ms" : "-";
  if (!L) return;
  $("frame").textContent = String(L.frame);
  $("time").textContent = L.time_s.toFixed(2) + " s";
  $("dropped").textContent = String(L.dropped_total);
  const lost = L.visible.filter((v) => !v).length;
  $("lost").innerHTML = '<span class="' + (lost ? "bad" : "ok") + '">' + lost + " of 3</span>";
  $("confidence").textContent = L.confidence ? L.confidence.map((v) => fmt(v, 2)).join("  ")
    : "not reported by this tracker";
  $("tracker").textContent = L.tracker.join("  ");
  const cal = L.calibration;
  $("calibration").innerHTML = '<span class="' + (cal.state === "calibrated" ? "ok" : "bad")
    + '">' + cal.state + "</span>" + (cal.mm_per_px ? " " + cal.mm_per_px.toFixed(4) + " mm/px"
    : " " + cal.revolutions.toFixed(2) + " rev");
  $("forces").textContent = L.forces_N.map((v) => fmt(v, 2)).join("  ");
}

async function poll() {
  try {
    const st = await (await fetch("state.json?since=" + last, {cache: "no-store"})).json();
    info = st;
    st.history.forEach((r) => history.push(r));
    if (history.length) last = history[history.length - 1][0];
    const keep = history.length ? history[history.length - 1][1] - st.history_s - 1 : 0;
    while (history.length && history[0][1] < keep) history.shift();
    $("status").textContent = "live: " + (st.latest ? "frame " + st.latest.frame : "waiting");
    showHealth(st);
    drawView(st.latest);
    drawPlot();
    if (st.latest && !imgBusy) loadImage();
  } catch (e) {
    $("status").textContent = "connection lost: " + e;
  }
  setTimeout(poll, 100);
}
poll();
</script>
</body></html>
"""
