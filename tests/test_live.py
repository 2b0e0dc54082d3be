"""Live sources and the streaming API: a rendered video streamed through an image folder and a
local HTTP/MJPEG server gives vsensor track's forces; dropped frames are counted and given to
the sensor as lost frames; JSON lines go to stdout; SIGTERM leaves complete files."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsensor_env.apps.video import FORCE_COLUMNS, STD_COLUMNS, read_csv_columns, render_video
from vsensor_env.cli import main
from vsensor_env.live import LiveSensor
from vsensor_env.live.sources import FrameGrabber, ImageFolderSource

sys.path.insert(0, str(Path(__file__).parent))
from live_helpers import MjpegServer, decode_frames  # noqa: E402

W, H = 560, 300  # quarter resolution: every marker still tracked, and fast


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live")
    rep = render_video(folder / "clip.mkv", 2.0, width=W, height=H, seed=3)
    frames = decode_frames(rep.video)
    pngs = folder / "frames"
    pngs.mkdir()
    for k, f in enumerate(frames):  # lossless: the folder holds the video's decoded frames
        cv2.imwrite(str(pngs / f"frame{k}.png"), f)
    jpegs = [cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes() for f in frames]
    (folder / "clip.mjpeg").write_bytes(b"".join(jpegs))  # the MJPEG stream as a file
    return {"report": rep, "pngs": pngs, "jpegs": jpegs, "folder": folder}


def _track_csv(video, out, *extra) -> dict:
    assert main(["track", str(video), "--sensor", "kalman", "--out", str(out), *extra]) == 0
    return _rows(out)


def _rows(path) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [r[k] for r in rows] for k in rows[0]}


def _truth_nrmse(frames, report) -> np.ndarray:
    truth = read_csv_columns(report.truth_csv)
    true = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    idx = np.array([f.index for f in frames])
    est = np.array([f.forces for f in frames])
    keep = idx >= 30  # after the filter's first half second
    err = est[keep] - true[idx[keep]]
    return 100 * np.sqrt(np.nanmean(err**2, axis=0)) / np.ptp(true, axis=0)


def test_an_image_folder_streams_the_forces_of_vsensor_track(clip, tmp_path, capsys):
    ref = _track_csv(clip["report"].video, tmp_path / "track.csv")
    out = tmp_path / "watch.csv"
    assert (
        main(["watch", str(clip["pngs"]), "--frame-rate", "60", "--csv", str(out), "--quiet"]) == 0
    )
    got = _rows(out)
    assert got["frame"] == ref["frame"] and len(ref["frame"]) == 120
    columns = (*FORCE_COLUMNS, *STD_COLUMNS, "u1_px", "v2_px", "x1_mm", "y2_mm", "time_s")
    for col in (*columns, "confidence_P0", "confidence_P2"):
        assert got[col] == ref[col], col  # exactly what vsensor track writes
    assert set(got["dropped"]) == {"0"} and set(got["calibration"]) == {"calibrated"}
    assert "120 frames, 0 dropped" in capsys.readouterr().err


def test_watch_scores_against_the_truth_as_track_does_and_refuses_a_bad_truth(
    clip, tmp_path, capsys
):
    truth, video = str(clip["report"].truth_csv), str(clip["report"].video)
    track = ["track", video, "--sensor", "kalman", "--out", str(tmp_path / "t.csv")]
    assert main([*track, "--truth", truth]) == 0
    want = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("RMSE vs truth")]
    argv = ["watch", str(clip["pngs"]), "--frame-rate", "60", "--quiet"]
    assert main([*argv, "--csv", str(tmp_path / "w.csv"), "--truth", truth]) == 0
    got = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("RMSE vs truth")]
    assert len(want) == 1 and got == want  # the same frames, forces and scoring
    assert "from frame 0 (the first estimate at frame 2)" in got[0]
    # A truth that is not one fails before the run, and is never overwritten by an output.
    assert main([*argv, "--csv", "-", "--truth", str(tmp_path / "none.csv")]) == 2
    assert "--truth" in capsys.readouterr().err
    assert main([*argv, "--csv", truth, "--force", "--truth", truth]) == 2
    assert "--csv" in capsys.readouterr().err and Path(truth).stat().st_size > 1000


def test_the_api_gives_the_tracked_forces_to_float_rounding(clip):
    from vsensor_env.apps.video import track_video

    ref = track_video(clip["report"].video, "kalman")
    with LiveSensor(str(clip["pngs"] / "*.png"), "kalman", frame_rate=60.0) as live:
        frames = list(live)
    assert [f.index for f in frames] == list(range(120)) and live.dropped == 0
    np.testing.assert_array_equal(np.array([f.points_px for f in frames]), ref.points_px)
    np.testing.assert_array_equal(np.array([f.points_mm for f in frames]), ref.points_mm)
    # the sensor's streaming path (update) and batch path (predict): the same arithmetic in
    # another order (scalar vs vectorised inverse dynamics), equal to 1e-12 N
    np.testing.assert_allclose(np.array([f.forces for f in frames]), ref.forces, rtol=0, atol=1e-9)
    f = frames[-1]
    assert f.calibration.state == "calibrated" and f.calibration.mm_per_px == ref.mm_per_px
    assert f.visible.all() and f.tracker == ("roi", "roi", "roi") and f.latency_s > 0
    record = json.loads(json.dumps(f.to_dict(), allow_nan=False))
    assert record["frame"] == 119 and len(record["forces_N"]) == 4


def test_a_lost_p0_is_held_in_a_live_stream_as_vsensor_track_holds_it(clip, tmp_path, capsys):
    from vsensor_env.apps.video import track_video

    # P0 painted over (an occlusion) in frames during and after the px -> mm calibration, in
    # a lossless video: both commands read the same frames.
    frames = decode_frames(clip["report"].video)
    p0 = track_video(clip["report"].video, "kalman").points_px[:, 0]
    background = [int(c) for c in np.median(frames[0].reshape(-1, 3), axis=0)]
    hidden = [*range(30, 40), *range(90, 100)]
    for k in hidden:
        cv2.circle(frames[k], (int(round(p0[k, 0])), int(round(p0[k, 1]))), 9, background, -1)
    video = tmp_path / "p0_hidden.mkv"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 60.0, (W, H))
    for f in frames:
        writer.write(f)
    writer.release()
    ref = _track_csv(video, tmp_path / "track.csv")
    out = tmp_path / "watch.csv"
    assert main(["watch", str(video), "--csv", str(out), "--quiet"]) == 0
    got = _rows(out)
    lost = [k for k, u in enumerate(ref["u0_px"]) if not math.isfinite(float(u or "nan"))]
    assert lost == hidden  # P0 is lost there, P1 and P2 are not
    assert all(math.isfinite(float(ref["x1_mm"][k])) for k in hidden)  # held: P1 still in mm
    assert got["frame"] == ref["frame"] and len(ref["frame"]) == 120
    for col in (*FORCE_COLUMNS, *STD_COLUMNS, "u0_px", "x1_mm", "y1_mm", "x2_mm", "y2_mm"):
        assert got[col] == ref[col], col


def test_an_mjpeg_stream_over_http_gives_the_forces_of_the_same_file(clip, tmp_path):
    ref = _track_csv(clip["folder"] / "clip.mjpeg", tmp_path / "track.csv", "--frame-rate", "60")
    with MjpegServer(clip["jpegs"]) as server:  # unpaced; lossless: TCP waits for us
        with LiveSensor(server.url, "kalman", frame_rate=60.0, lossless=True) as live:
            frames = list(live)
    assert len(frames) == server.sent == 120 and live.dropped == 0
    forces = [[f"{v:.6f}" for v in fr.forces] for fr in frames]
    assert forces == [[ref[c][k] for c in FORCE_COLUMNS] for k in range(120)]


def test_frames_dropped_when_processing_falls_behind_are_counted_and_lost(clip):
    def run(delay_s: float) -> tuple[list, LiveSensor, MjpegServer]:
        with MjpegServer(clip["jpegs"], fps=60.0) as server:
            with LiveSensor(server.url, "kalman", frame_rate=60.0, max_queue=1) as live:
                frames = []
                for f in live:
                    frames.append(f)
                    if not f.held:  # a consumer slower than the camera, once it streams
                        time.sleep(delay_s)
        return frames, live, server

    frames, live, server = run(0.025)
    idx = np.array([f.index for f in frames])
    assert live.dropped > 20 and np.all(np.diff(idx) >= 1)
    assert live.dropped == live._grabber.dropped == sum(f.dropped for f in frames)
    assert len(frames) + live.dropped == idx[-1] + 1 == server.sent == 120
    assert np.array_equal(np.diff(idx) - 1, [f.dropped for f in frames[1:]])
    with MjpegServer(clip["jpegs"]) as server:  # the undropped run: every frame
        with LiveSensor(server.url, "kalman", frame_rate=60.0, lossless=True) as live:
            full = list(live)
    assert len(full) == 120
    worst_full = _truth_nrmse(full, clip["report"]).max()
    worst_dropped = _truth_nrmse(frames, clip["report"]).max()
    assert worst_dropped <= 1.5 * worst_full, (worst_dropped, worst_full)


def test_a_video_file_in_real_time_is_paced_at_its_frame_rate(clip):
    start = time.perf_counter()
    with LiveSensor(clip["report"].video, "kalman", realtime=True, max_frames=30) as live:
        frames = list(live)
    # a loaded machine may fall behind real time: then overdue frames are skipped and counted
    assert len(frames) + live.dropped == 30
    assert time.perf_counter() - start >= 29 / 60.0
    assert [f.time_s for f in frames] == [f.index / 60.0 for f in frames]


def test_jsonl_to_stdout_keeps_the_logs_on_stderr(clip, capsys):
    assert main(["watch", str(clip["pngs"]), "--frame-rate", "60", "--jsonl", "-"]) == 0
    out, err = capsys.readouterr()
    lines = [json.loads(line) for line in out.splitlines()]
    assert [r["frame"] for r in lines] == list(range(120))
    assert lines[-1]["calibration"]["state"] == "calibrated" and None not in lines[-1]["forces_N"]
    assert "watching" in err and "frames, 0 dropped" in err


def test_sigterm_stops_cleanly_with_complete_files(clip, tmp_path):
    out, jl = tmp_path / "live.csv", tmp_path / "live.jsonl"
    cmd = [sys.executable, "-m", "vsensor_env.cli", "watch", str(clip["report"].video),
           "--realtime", "--csv", str(out), "--jsonl", str(jl), "--quiet"]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 60
    while time.time() < deadline and (not jl.exists() or jl.stat().st_size < 200):
        time.sleep(0.05)  # until frames stream (after the calibration revolution)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 0, err
    assert "stopped by SIGTERM" in err
    rows = _rows(out)
    n = len(rows["frame"])
    assert 0 < n < 120 and all(v != "" for col in rows.values() for v in col)
    records = [json.loads(line) for line in jl.read_text().splitlines()]
    assert len(records) == n


def test_bad_sources_are_refused_in_one_line(tmp_path, capsys):
    assert main(["watch", str(tmp_path / "none.mp4"), "--csv", "-"]) == 2
    assert "neither a camera index" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["watch", str(tmp_path / "empty"), "--frame-rate", "60", "--csv", "-"]) == 2
    assert "holds no image" in capsys.readouterr().err
    assert main(["watch", "http://127.0.0.1:9/none.mjpg", "--frame-rate", "60", "--csv", "-"]) == 2
    assert "cannot be opened" in capsys.readouterr().err
    assert main(["watch", str(tmp_path / "empty")]) == 2
    assert "give at least one output" in capsys.readouterr().err
    for source in ("0", "rtsp://127.0.0.1/stream"):  # vsensor track says where these go
        assert main(["track", source, "--sensor", "kalman", "--out", str(tmp_path / "f.csv")]) == 2
        assert f"vsensor watch {source} " in capsys.readouterr().err


def test_the_grabber_drops_the_oldest_frame_when_full(clip):
    class Burst(ImageFolderSource):
        live = True

    grabber = FrameGrabber(Burst(clip["pngs"], frame_rate=60.0), max_queue=3)
    while not grabber.finished and grabber.read_count < 120:
        time.sleep(0.01)
    time.sleep(0.05)
    got = []
    while (frame := grabber.get(timeout=1.0)) is not None:
        got.append(frame.seq)
    grabber.close()
    assert got == [117, 118, 119] and grabber.dropped == 117


def test_watch_serves_the_dashboard_while_it_runs(clip, capsys, monkeypatch):
    import urllib.request

    from vsensor_env.live.dashboard import Dashboard

    seen = {}
    start = Dashboard.start

    def start_and_read(self, **info):  # read the page while the watch runs
        start(self, **info)
        seen["page"] = urllib.request.urlopen(self.url, timeout=10).read().decode()
        seen["info"] = info
        return self

    monkeypatch.setattr(Dashboard, "start", start_and_read)
    argv = ["watch", str(clip["pngs"]), "--frame-rate", "60", "--dashboard", "0", "--quiet"]
    assert main(argv) == 0
    script = seen["page"].split("<script>")[1]
    assert '<canvas id="plot"' in seen["page"] and "http" not in script  # nothing external
    assert seen["info"]["sensor"] == "kalman"
    assert "dashboard: http://127.0.0.1:" in capsys.readouterr().err


def test_a_slow_cpu_calibrates_a_file_on_the_same_frames(clip):
    """The calibration timeout runs in the frames' own time: a file held up by a slow CPU
    (here a preview that takes 50 ms a frame: 1 s of wall clock by frame 20, before the first
    revolution ends in the source time at frame 30 or so)
    still calibrates on the first revolution, as on a fast one (it took ``now`` before)."""

    def slow(image, frame) -> None:
        time.sleep(0.05)

    with LiveSensor(str(clip["pngs"] / "*.png"), "kalman", frame_rate=60.0) as live:
        fast = list(live)
    with LiveSensor(str(clip["pngs"] / "*.png"), "kalman", frame_rate=60.0, preview=slow,
                    calibration_timeout_s=1.0) as live:  # fmt: skip
        slow_frames = list(live)
    assert fast[-1].calibration.frames / 60.0 < 1.0  # the revolution ends before the timeout
    assert slow_frames[-1].calibration == fast[-1].calibration
    np.testing.assert_array_equal([f.forces for f in slow_frames], [f.forces for f in fast])
