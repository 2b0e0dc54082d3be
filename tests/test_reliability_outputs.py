"""Issue 26 items 6, 7, 9 and 11 (full disk): an output is verified, whole, never silently
lost to a concurrent writer, and SIGTERM cleans up like Ctrl-C. Disk-full faults are a real
file-size limit (RLIMIT_FSIZE) on a real subprocess."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vsensor_env import datasets
from vsensor_env._files import OutputExistsError, replace_on_success
from vsensor_env.cli import main

LINUX = sys.platform.startswith("linux")
RENDER = ["render", "--seconds", "0.2", "--width", "320", "--height", "200"]


@pytest.fixture(scope="module")
def d3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "d3.npz"
    return datasets.save(path, datasets.generate(3, seconds=1.0, progress=False))


def _vsensor(*args: str, fsize: int | None = None, cwd: Path | None = None):
    """``vsensor ARGS`` in a subprocess, with a file-size limit of ``fsize`` bytes (SIGXFSZ
    ignored, so that writes past it fail with EFBIG as on a full disk)."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return subprocess.run(
        [sys.executable, "-m", "vsensor_env.cli", *args], capture_output=True, text=True,
        preexec_fn=limit if fsize else None, cwd=cwd, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip


def _one_line_error(proc, command: str) -> str:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith(f"vsensor {command}:")]
    assert len(lines) == 1, proc.stderr
    return lines[0]


# ------------------------------------------------------------------- 6: verified videos
@pytest.mark.parametrize("suffix", [".gif", ".png", ".jpg", ""])
def test_render_takes_video_containers_only(tmp_path, capsys, suffix):
    assert main([*RENDER, "--out", str(tmp_path / f"demo{suffix}")]) == 2
    err = capsys.readouterr().err
    assert "the video (mp4v) can be written as .mp4, .mkv, .avi" in err
    assert list(tmp_path.iterdir()) == []  # no image sequence, no hidden .partial files


@pytest.mark.skipif(not LINUX, reason="RLIMIT_FSIZE")
def test_a_video_cut_short_by_a_file_size_limit_is_an_error(tmp_path):
    """Probe 6: 'wrote big.mp4 (120 frames)', exit 0, 0 readable frames."""
    proc = _vsensor("render", "--seconds", "1", "--width", "640", "--height", "360",
                    "--out", str(tmp_path / "big.mp4"), fsize=60_000)  # fmt: skip
    line = _one_line_error(proc, "render")
    assert "could not be written whole" in line and "file-size limit" in line, line
    assert "wrote" not in proc.stdout
    assert list(tmp_path.iterdir()) == []


def test_a_rendered_video_is_read_back_in_full(tmp_path, monkeypatch):
    import cv2

    from vsensor_env.apps import video

    report = video.render_video(tmp_path / "r.mkv", 0.2, width=320, height=200)
    cap = cv2.VideoCapture(str(report.video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == report.n_frames == 12
    # A writer that silently drops frames (what OpenCV does on a full disk) is caught.
    calls, writer = [], cv2.VideoWriter

    class Dropping:  # the real writer, losing every frame after the ninth
        def __init__(self, *args):
            self._w = writer(*args)

        def isOpened(self):  # noqa: N802
            return self._w.isOpened()

        def write(self, frame):
            calls.append(1)
            if len(calls) < 10:
                self._w.write(frame)

        def release(self):
            self._w.release()

    monkeypatch.setattr(cv2, "VideoWriter", Dropping)
    with pytest.raises(OSError, match="reads back with 9 of 12 frames"):
        video.render_video(tmp_path / "s.mkv", 0.2, width=320, height=200)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mkv", "r_meta.json", "r_truth.csv"]


# ------------------------------------------------------------ 11: whole or not at all
@pytest.mark.skipif(not LINUX, reason="RLIMIT_FSIZE")
def test_train_on_a_full_disk_is_a_one_line_error(tmp_path, d3):
    """Probe 11: torch's inline_container.cc traceback."""
    proc = _vsensor("train", "--data", str(d3), "--out", str(tmp_path / "m.pt"), "--max-epochs",
                    "1", "--set", "n_layers=1", "--set", "n_neurons=4", fsize=4096)  # fmt: skip
    line = _one_line_error(proc, "train")
    assert "cannot write the sensor" in line and "file-size limit" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not LINUX, reason="RLIMIT_FSIZE")
def test_evaluate_under_a_file_size_limit_leaves_no_truncated_figure(tmp_path, d3):
    """Probe 11: a truncated reliability.png was left beside metrics.md (exit 1, traceback)."""
    out = tmp_path / "ev"
    proc = _vsensor("evaluate", "--sensor", "multibody", "--data", str(d3), "--out", str(out),
                    fsize=30_000)  # fmt: skip
    line = _one_line_error(proc, "evaluate")
    assert "reliability.png': File too large" in line and "nothing was written" in line, line
    assert not out.exists() or list(out.iterdir()) == []  # nothing, not part of it
    assert main(["evaluate", "--sensor", "multibody", "--data", str(d3), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "metrics.json",
        "metrics.md",
        "reliability.png",
    ]


# -------------------------------------------------------------- 7: concurrent writers
def test_commit_is_create_exclusive_without_overwrite(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.md"
    with pytest.raises(OutputExistsError, match="b.md' was written by another run"):
        with replace_on_success(a, b, overwrite=False) as (ta, tb):
            ta.write_text("mine")
            tb.write_text("mine")
            b.write_text("theirs")  # the other run commits first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.md"]  # all or none of mine
    assert b.read_text() == "theirs"
    with replace_on_success(a, b, overwrite=[False, True]) as (ta, tb):
        ta.write_text("mine")
        tb.write_text("mine")
    assert a.read_text() == b.read_text() == "mine"


def test_generate_never_replaces_a_dataset_written_meanwhile(tmp_path, monkeypatch, capsys):
    """Probe 7: two generates to one --out both said 'wrote'; one result was gone."""
    out = tmp_path / "d.npz"
    real = datasets.generate

    def generate_while_another_run_finishes(*args, **kwargs):
        data = real(*args, **kwargs)
        datasets.save(out, real(3, seconds=0.5, progress=False))  # the other run: 30 frames
        return data

    monkeypatch.setattr(datasets, "generate", generate_while_another_run_finishes)
    args = ["generate", "--dataset", "3", "--seconds", "1", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "d.npz' was written by another run while this one worked" in err
    assert datasets.load(out)["metadata"]["frames"] == 30  # the other run's result is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]


def test_benchmark_never_replaces_a_leaderboard_written_meanwhile(tmp_path, capsys):
    from vsensor_env.apps import benchmark as bench

    out = tmp_path / "bench"
    racing = []

    def log(msg: str) -> None:  # the other run commits while this one scores
        if msg.startswith("scored") and not racing:
            racing.append(1)
            (out / "leaderboard.json").write_text("{}")
            (out / "leaderboard.md").write_text("theirs")

    with pytest.raises(OutputExistsError, match="was written by another run"):
        bench.run_benchmark(["multibody"], out, suite="smoke", scenarios=["D3-4s"], repeats=1,
                            log=log, overwrite=False)  # fmt: skip
    assert (out / "leaderboard.md").read_text() == "theirs"
    assert sorted(p.name for p in out.iterdir()) == ["leaderboard.json", "leaderboard.md",
                                                     "scenarios"]  # fmt: skip


# ------------------------------------------------------------------------- 9: SIGTERM
@pytest.mark.skipif(not LINUX, reason="signals and process groups")
def test_sigterm_during_render_leaves_no_partial_files(tmp_path):
    """Probe 9: SIGTERM (timeout, systemd, docker stop) left hidden .partial files."""
    cmd = [sys.executable, "-m", "vsensor_env.cli", "render", "--seconds", "60", "--width", "320",
           "--height", "200", "--out", str(tmp_path / "r.mp4")]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not any(".partial" in p.name for p in tmp_path.iterdir()):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_render_never_replaces_a_video_written_meanwhile(tmp_path, monkeypatch, capsys):
    from vsensor_env.vision.render import FrameRenderer

    video, draw, calls = tmp_path / "r.mkv", FrameRenderer.render, []

    def while_another_run_finishes(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            video.write_bytes(b"theirs")
        return draw(self, *args, **kwargs)

    monkeypatch.setattr(FrameRenderer, "render", while_another_run_finishes)
    assert main([*RENDER, "--out", str(video)]) == 2
    assert "r.mkv' was written by another run while this one worked" in capsys.readouterr().err
    assert video.read_bytes() == b"theirs"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mkv"]  # none of the three


def test_sensor_and_metrics_commits_never_replace_another_runs_file(tmp_path):
    from vsensor_env.evaluation.metrics import write_metrics
    from vsensor_env.sensors.registry import make_sensor

    theirs = tmp_path / "s.pt"
    theirs.write_bytes(b"theirs")
    with pytest.raises(OutputExistsError):
        make_sensor("multibody").save(theirs, overwrite=False)
    assert theirs.read_bytes() == b"theirs"
    (tmp_path / "metrics.json").write_text("theirs")
    with pytest.raises(OutputExistsError):
        write_metrics(tmp_path, {}, overwrite=False)
    assert (tmp_path / "metrics.json").read_text() == "theirs"
    assert not (tmp_path / "metrics.md").exists()
