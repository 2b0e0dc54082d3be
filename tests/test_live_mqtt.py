"""MQTT publishing of a live sensor, through a real mosquitto broker on loopback: every frame
arrives, in order, with the forces of the stream."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from vsensor_env.cli import main

sys.path.insert(0, str(Path(__file__).parent))
from test_live import clip  # noqa: E402,F401  (the rendered clip fixture)

mqtt = pytest.importorskip("paho.mqtt.client", reason="paho-mqtt is in the dev and live extras")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    exe = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin:/usr/local/sbin")
    if exe is None:
        pytest.skip("mosquitto is not installed (.ci/install installs Debian's mosquitto)")
    port = _free_port()
    conf = tmp_path_factory.mktemp("mqtt") / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
    proc = subprocess.Popen([exe, "-c", str(conf)], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 10
    while time.time() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            if proc.poll() is not None:
                pytest.fail(f"mosquitto exited: {proc.stderr.read()}")
            time.sleep(0.05)
    yield port
    proc.terminate()
    proc.wait(timeout=10)


class _Subscriber:
    def __init__(self, port: int, topic: str) -> None:
        self.messages: list[tuple[str, bytes]] = []
        self.ready = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        self.client.on_connect = lambda c, *a: c.subscribe(f"{topic}/#", qos=1)
        self.client.on_subscribe = lambda *a: self.ready.set()
        self.client.on_message = lambda c, u, m: self.messages.append((m.topic, m.payload))
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()
        assert self.ready.wait(10), "the subscription was not acknowledged"

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def test_every_frame_arrives_in_order_through_a_real_broker(clip, broker, tmp_path, capsys):  # noqa: F811
    sub = _Subscriber(broker, "plant/linkage1")
    try:
        out = tmp_path / "w.jsonl"
        url = f"mqtt://127.0.0.1:{broker}/plant/linkage1"
        argv = [
            "watch",
            str(clip["pngs"]),
            "--frame-rate",
            "60",
            "--mqtt",
            url,
            "--jsonl",
            str(out),
        ]
        assert main(argv) == 0
        deadline = time.time() + 10
        while time.time() < deadline and sum(t == "plant/linkage1" for t, _ in sub.messages) < 120:
            time.sleep(0.05)
    finally:
        sub.close()
    frames = [json.loads(p) for t, p in sub.messages if t == "plant/linkage1"]
    assert [f["frame"] for f in frames] == list(range(120))
    assert frames == [json.loads(line) for line in out.read_text().splitlines()]
    status = [p.decode() for t, p in sub.messages if t == "plant/linkage1/status"]
    assert status[-1] == "offline" and "online" in status


def test_an_unreachable_broker_is_one_line(clip, capsys):  # noqa: F811
    url = f"mqtt://127.0.0.1:{_free_port()}/x"
    assert main(["watch", str(clip["pngs"]), "--frame-rate", "60", "--mqtt", url]) == 2
    assert "cannot reach the MQTT broker" in capsys.readouterr().err
    assert main(["watch", str(clip["pngs"]), "--frame-rate", "60", "--mqtt", "tcp://h/x"]) == 2
    assert "mqtt://HOST[:PORT]/TOPIC" in capsys.readouterr().err
