"""vsensor watch tracks a live stream as vsensor track tracks the recording: the machine's
ArUco fiducials, a marker model, the camera's exposure (motion blur) and each marker's own
tracking noise (a codec's) reach the live tracker and sensor the same way, so watch's CSV
equals track's on the same frames (real mp4s); a
rolling shutter's markers, resampled over the run by track, are resampled causally by watch,
as accurately; a shaking camera's rotation, fitted over the run by track, is fitted on the
first frames by watch."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from vsensor_env.apps.video import FORCE_COLUMNS, STD_COLUMNS, render_video
from vsensor_env.cli import main

# Columns compared: forces, std, the tracker's confidences, pixels, mm, time.
COLUMNS = (
    *FORCE_COLUMNS, *STD_COLUMNS, "confidence_P0", "confidence_P1", "confidence_P2",
    "u0_px", "v0_px", "u1_px", "v1_px", "u2_px", "v2_px", "x1_mm", "y1_mm", "x2_mm", "y2_mm",
    "time_s",
)  # fmt: skip
EXPOSURE_S = 1.0 / 120.0


def _rows(path) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [r[k] for r in rows] for k in rows[0]}


def _machine(path, **camera) -> str:
    lines = ["[camera]", "width = 1120", "height = 600"]
    lines += [f"{k} = {v!r}" for k, v in camera.items()]
    path.write_text("\n".join([*lines, "", "[markers]", 'type = "aruco"', ""]))
    return str(path)


def _track_and_watch(video, tmp_path, *flags) -> tuple[dict, dict]:
    track, watch = tmp_path / "track.csv", tmp_path / "watch.csv"
    common = ["--sensor", "kalman", *flags, "--quiet"]
    assert main(["track", str(video), "--out", str(track), *common]) == 0
    assert main(["watch", str(video), "--csv", str(watch), *common]) == 0
    return _rows(track), _rows(watch)


def _assert_same(ref: dict, got: dict, n: int) -> None:
    assert got["frame"] == ref["frame"] and len(ref["frame"]) == n
    for col in COLUMNS:
        assert got[col] == ref[col], col  # exactly what vsensor track writes
    assert set(got["dropped"]) == {"0"} and set(got["calibration"]) == {"calibrated"}


@pytest.fixture(scope="module")
def aruco(tmp_path_factory):
    folder = tmp_path_factory.mktemp("aruco")
    return render_video(folder / "aruco.mp4", 1.5, width=1120, height=600, seed=3,
                        fiducials="aruco").video  # fmt: skip


def test_watch_tracks_a_machines_aruco_fiducials_as_track_does(aruco, tmp_path):
    ref, got = _track_and_watch(aruco, tmp_path, "--machine", _machine(tmp_path / "m.toml"))
    _assert_same(ref, got, 90)
    assert set(got["confidence_P1"]) == {"1.000"}  # the aligned fiducials, not colour discs
    # --marker-type aruco without a machine: the same tracker.
    (tmp_path / "flag").mkdir()
    ref2, got2 = _track_and_watch(aruco, tmp_path / "flag", "--marker-type", "aruco")
    _assert_same(ref2, got2, 90)
    assert got2["u1_px"] == got["u1_px"]


def test_watch_with_a_marker_model_tracks_as_track_does(tmp_path):
    video = render_video(tmp_path / "clip.mp4", 1.5, width=560, height=300, seed=5).video
    model = tmp_path / "markers.json"
    assert main(["calibrate-markers", str(video), "--out", str(model), "--quiet"]) == 0
    ref, got = _track_and_watch(video, tmp_path, "--marker-model", str(model))
    _assert_same(ref, got, 90)


@pytest.fixture(scope="module")
def blurred_aruco(tmp_path_factory):
    folder = tmp_path_factory.mktemp("blur")
    return render_video(folder / "blur.mp4", 1.5, width=1120, height=600, seed=1,
                        fiducials="aruco", imaging=f"exposure_s={EXPOSURE_S}").video  # fmt: skip


def test_watch_models_the_exposure_of_a_blurred_aruco_clip_as_track_does(blurred_aruco, tmp_path):
    machine = _machine(tmp_path / "m.toml", exposure_s=EXPOSURE_S)
    ref, got = _track_and_watch(blurred_aruco, tmp_path, "--machine", machine)
    _assert_same(ref, got, 90)
    # Told the exposure, every marker is found from the first frames on (aruco.md: without it
    # the crank's smeared marker is lost on about a quarter of the frames).
    assert all(c != "0.000" for c in got["confidence_P1"][5:])


def test_watch_fits_an_unstated_exposure_of_a_blurred_aruco_clip_as_track_does(
    blurred_aruco, tmp_path
):
    # Stated nowhere, the exposure is fitted on the first frames (held for the calibration),
    # and those frames are tracked again told it, as track tracks the whole clip told it.
    machine = _machine(tmp_path / "m.toml")
    ref, got = _track_and_watch(blurred_aruco, tmp_path, "--machine", machine, "--max-frames", "40")
    _assert_same(ref, got, 40)
    assert all(c != "0.000" for c in got["confidence_P1"][5:])


def test_watch_weighs_a_codecs_noisier_marker_as_track_does(tmp_path):
    # H.264 at CRF 32 scatters the green P1 (the grey bar's luma) more than P0 and P2, and the
    # footage tracker's confidence varies from frame to frame: each marker's noise, read
    # causally, and the confidence reach the sensor live as they do over the recording.
    from vsensor_env.apps.video import track_video

    video = render_video(tmp_path / "h264.mp4", 3.0, width=560, height=300, seed=3,
                         imaging="noise=2,h264_crf=32").video  # fmt: skip
    assert any("unequal noise" in m for m in track_video(video, "kalman").messages)
    ref, got = _track_and_watch(video, tmp_path)
    _assert_same(ref, got, 180)
    partly = [(0.0 < float(c) < 1.0) for k in "012" for c in got[f"confidence_P{k}"]]
    assert sum(partly) >= 20  # markers the tracker is not sure of


def test_watch_takes_a_rolling_shutters_markers_at_the_frame_time(tmp_path):
    # track resamples with a spline over the whole run; watch on the line through each
    # marker's last two samples (causal), with the rocker pivot fitted on the calibration.
    from vsensor_env.apps.video import read_csv_columns, track_video
    from vsensor_env.live import LiveSensor

    rep = render_video(tmp_path / "rs.mp4", 2.0, width=560, height=300, seed=3,
                       imaging="readout_s=0.013")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    true = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)

    def worst(forces) -> float:  # worst-force NRMSE [%] after the filter's first half second
        err = forces[30:] - true[30:]
        return float(np.max(np.sqrt(np.mean(err**2, axis=0)) / np.ptp(true, axis=0)) * 100)

    ref = track_video(rep.video, "kalman", readout_s=0.013)
    got = {}
    for readout in (0.0, 0.013):
        with LiveSensor(rep.video, "kalman", readout_s=readout) as live:
            got[readout] = np.array([f.forces for f in live])
    assert got[0.013].shape == ref.forces.shape
    # track 0.28 %, watch 0.32 %, watch without the readout 4.95 %
    assert worst(got[0.013]) < 1.5 * worst(ref.forces) and worst(got[0.013]) < 0.1 * worst(got[0])
    with pytest.raises(ValueError, match="fit"):
        LiveSensor(rep.video, "kalman", readout_s="fit")


def test_watch_refuses_a_mirrored_video_as_track_does(tmp_path, capsys):
    import cv2

    rep = render_video(tmp_path / "clip.mp4", 1.0, width=560, height=300, seed=3)
    cap = cv2.VideoCapture(str(rep.video))
    writer = cv2.VideoWriter(str(tmp_path / "m.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 60.0,
                             (560, 300))  # fmt: skip
    while (got := cap.read())[0]:
        writer.write(cv2.flip(got[1], 1))
    cap.release()
    writer.release()
    capsys.readouterr()
    for cmd in (["track", "--out"], ["watch", "--csv"]):
        out = tmp_path / f"{cmd[0]}.csv"
        args = [cmd[0], str(tmp_path / "m.mp4"), cmd[1], str(out), "--sensor", "kalman"]
        assert main([*args, "--quiet"]) == 2
        assert "the video looks mirrored left-right" in capsys.readouterr().err, cmd[0]


def test_watch_takes_a_shaking_cameras_rotation_out(tmp_path):
    # track fits the rotation over the whole run; watch on the first 2 s, then frame by frame.
    from vsensor_env.apps.video import read_csv_columns
    from vsensor_env.live import LiveSensor
    from vsensor_env.live.stream import STABILISER_FRAMES

    rep = render_video(tmp_path / "vib.mp4", 3.0, width=1120, height=600, seed=3,
                       imaging="vibration_px=2,vibration_deg=0.2")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    true = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)[STABILISER_FRAMES:]
    worst, notes = {}, {}
    for stabilise in (False, True):
        with LiveSensor(rep.video, "kalman", stabilise=stabilise) as live:
            forces = np.array([f.forces for f in live])[STABILISER_FRAMES:]
        err = np.sqrt(np.mean((forces - true) ** 2, axis=0)) / np.ptp(true, axis=0)
        worst[stabilise], notes[stabilise] = float(err.max()), live.messages
    assert worst[True] < 0.7 * worst[False]  # from frame 120: 0.35 -> 0.17 %
    assert any("rotation about P0 is taken out from frame 120" in m for m in notes[True])
