"""Streaming outputs of a live sensor: CSV and JSON lines flushed per frame, and MQTT.

Every output takes :class:`~vsensor_env.live.stream.LiveFrame` objects (``write``) and is closed
at the end (``close``; also as a context manager). Each frame is written whole and flushed, so a
reader (``tail -f``, a pipe, a plant program) sees it at once and an interrupted run leaves a
file of complete rows.

* :class:`CsvOutput`: the columns of ``vsensor track``'s forces CSV (the tracker's
  per-marker confidence included), formatted the same way, then ``dropped`` (frames missing
  right before the row), ``calibration`` and ``latency_ms``.
* :class:`JsonLinesOutput`: one JSON object per line (:meth:`LiveFrame.to_dict`; NaN as null).
* :class:`MqttOutput`: the same JSON object published per frame to an MQTT broker
  (``paho-mqtt``, the ``live`` extra), QoS 1 by default so that the broker acknowledges each
  frame; ``<topic>/status`` holds a retained ``online``/``offline`` (the broker's last will if
  the connection drops).

``-`` as a path is standard output (logs go to standard error), so
``vsensor watch ... --jsonl - | other-program`` works.
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any
from urllib.parse import urlsplit

import numpy as np

__all__ = ["CsvOutput", "JsonLinesOutput", "MqttOutput", "parse_mqtt_url"]


class _Output:
    def write(self, frame: Any) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _open(path: str | Path) -> tuple[IO[str], bool]:
    if str(path) == "-":
        return sys.stdout, False
    return Path(path).open("w", newline=""), True


class CsvOutput(_Output):
    """CSV rows flushed per frame (module docstring)."""

    def __init__(
        self,
        path: str | Path,
        *,
        has_std: bool,
        undistorted: bool = False,
        confidence=True,
        names: Sequence[str] | None = None,
    ) -> None:
        """``names``: the linkage's reactions, the force columns (None: the four-bar's; a
        slider-crank has three)."""
        from vsensor_env.apps.video import forces_csv_header
        from vsensor_env.physics.mechanism import FourBarMechanism

        names = FourBarMechanism.reaction_names if names is None else tuple(names)

        self._fh, self._owned = _open(path)
        self._rows = csv.writer(self._fh)
        self._undistorted, self._confidence = undistorted, confidence
        self._rows.writerow(
            forces_csv_header(has_std, undistorted, confidence, names=names)
            + ["dropped", "calibration", "latency_ms"]
        )
        self._fh.flush()

    def write(self, frame: Any) -> None:
        from vsensor_env.apps.video import forces_csv_row

        conf = None
        if self._confidence:
            conf = np.full(3, np.nan) if frame.confidence is None else frame.confidence
        row = forces_csv_row(
            frame.index, frame.time_s, frame.forces, frame.forces_std, frame.visible,
            frame.points_px, frame.points_mm,
            frame.undistorted_px if self._undistorted else None, confidence=conf,
        )  # fmt: skip
        self._rows.writerow(
            row + [frame.dropped, frame.calibration.state, f"{1000.0 * frame.latency_s:.3f}"]
        )
        self._fh.flush()

    def close(self) -> None:
        if self._owned and not self._fh.closed:
            self._fh.close()


class JsonLinesOutput(_Output):
    """One JSON object per frame and line, flushed (module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self._fh, self._owned = _open(path)

    def write(self, frame: Any) -> None:
        self._fh.write(json.dumps(frame.to_dict(), allow_nan=False, separators=(",", ":")))
        self._fh.write("\n")
        self._fh.flush()

    def close(self) -> None:
        if self._owned and not self._fh.closed:
            self._fh.close()


def parse_mqtt_url(url: str) -> tuple[str, int, str]:
    """``mqtt://host[:port]/topic/path`` -> ``(host, port, topic)`` (port 1883 by default)."""
    parts = urlsplit(url)
    if parts.scheme != "mqtt" or not parts.hostname:
        raise ValueError(f"--mqtt {url!r} must look like mqtt://HOST[:PORT]/TOPIC")
    try:
        port = parts.port or 1883
    except ValueError as exc:
        raise ValueError(f"--mqtt {url!r}: bad port ({exc})") from exc
    topic = parts.path.lstrip("/") or "vsensor/forces"
    if any(ch in topic for ch in "+#"):
        raise ValueError(f"--mqtt topic {topic!r} must not hold the wildcards + or #")
    return parts.hostname, port, topic


class MqttOutput(_Output):
    """Each frame's JSON record published to ``topic`` on an MQTT broker (module docstring).

    Arguments:
        host, port: the broker.
        topic: where frames go; ``<topic>/status`` gets ``online`` / ``offline`` (retained).
        qos: 0 (fire and forget), 1 (acknowledged, the default) or 2.
        client_id: the MQTT client id (default: one the broker assigns).
        connect_timeout_s: how long to wait for the broker at the start.
    """

    def __init__(
        self,
        host: str,
        port: int = 1883,
        topic: str = "vsensor/forces",
        *,
        qos: int = 1,
        client_id: str = "",
        connect_timeout_s: float = 5.0,
    ) -> None:
        try:
            import paho.mqtt.client as mqtt
        except ImportError as exc:
            raise ValueError(
                "MQTT needs paho-mqtt: pip install 'fourbarvision[live]' (or paho-mqtt)"
            ) from exc
        import threading

        if qos not in (0, 1, 2):
            raise ValueError(f"qos={qos!r} must be 0, 1 or 2")
        self.topic, self.qos = topic, qos
        self.status_topic = f"{topic}/status"
        self.published = 0
        self._last = None
        self._connected = threading.Event()
        self._client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id)
        self._client.will_set(self.status_topic, "offline", qos=1, retain=True)
        self._client.on_connect = lambda *a, **k: self._connected.set()
        try:
            self._client.connect(host, int(port), keepalive=30)
        except OSError as exc:
            raise ValueError(f"cannot reach the MQTT broker {host}:{port} ({exc})") from exc
        self._client.loop_start()
        if not self._connected.wait(connect_timeout_s):
            self._client.loop_stop()
            raise ValueError(f"the MQTT broker {host}:{port} did not accept the connection")
        self._client.publish(self.status_topic, "online", qos=1, retain=True)

    def write(self, frame: Any) -> None:
        payload = json.dumps(frame.to_dict(), allow_nan=False, separators=(",", ":"))
        self._last = self._client.publish(self.topic, payload, qos=self.qos)
        self.published += 1

    def close(self, timeout_s: float = 10.0) -> None:
        """Wait until the broker has the frames published, say ``offline``, disconnect."""
        if self._client is None:
            return
        try:
            info = self._client.publish(self.status_topic, "offline", qos=1, retain=True)
            info.wait_for_publish(timeout_s)  # QoS 1 is in order: the frames are acknowledged
        except (RuntimeError, ValueError):
            pass  # the connection is gone: nothing more to deliver
        self._client.disconnect()
        self._client.loop_stop()
        self._client = None
