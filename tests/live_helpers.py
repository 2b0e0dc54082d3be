"""Helpers of the live tests: a tiny HTTP/MJPEG server on loopback, frames of a video."""

from __future__ import annotations

import http.server
import socketserver
import threading
import time
from collections.abc import Sequence

import cv2
import numpy as np

BOUNDARY = b"vsensorframe"


def decode_frames(video) -> list[np.ndarray]:
    """Every frame of a video, decoded by OpenCV (BGR)."""
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    return frames


class MjpegServer:
    """Serves JPEG frames as ``multipart/x-mixed-replace`` on 127.0.0.1 (what IP cameras do),
    at ``fps`` (None: as fast as the client reads); :attr:`sent` counts the frames written."""

    def __init__(self, jpegs: Sequence[bytes], fps: float | None = None) -> None:
        self.jpegs, self.fps, self.sent = list(jpegs), fps, 0
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def do_GET(self):
                self.send_response(200)
                ctype = "multipart/x-mixed-replace; boundary=" + BOUNDARY.decode()
                self.send_header("Content-Type", ctype)
                self.end_headers()
                start = time.perf_counter()
                try:
                    for k, jpg in enumerate(server.jpegs):
                        if server.fps:
                            delay = start + k / server.fps - time.perf_counter()
                            if delay > 0:
                                time.sleep(delay)
                        head = (
                            b"--" + BOUNDARY + b"\r\nContent-Type: image/jpeg\r\n"
                            b"Content-Length: " + str(len(jpg)).encode() + b"\r\n\r\n"
                        )
                        self.wfile.write(head + jpg + b"\r\n")
                        self.wfile.flush()
                        server.sent += 1
                except (BrokenPipeError, ConnectionResetError):
                    pass

        class Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
            daemon_threads = True

        self._httpd = Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self._httpd.server_address[1]}/video.mjpg"
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
