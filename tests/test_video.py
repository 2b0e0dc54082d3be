"""Video round trip: render a compressed video, track it, compare with the ground truth; and the
failure paths (truncated video, painted-out marker, unreadable file)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsensor_env.apps.video import (
    FORCE_COLUMNS,
    MM_COLUMNS,
    PX_COLUMNS,
    read_csv_columns,
    render_video,
    track_video,
)
from vsensor_env.cli import main
from vsensor_env.vision.markers import parse_marker_colors

W, H = 1120, 600  # half resolution: marker radius ~6.6 px, fast enough for CI


def _truth(report) -> dict[str, np.ndarray]:
    return read_csv_columns(report.truth_csv)


def _px(cols: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([cols[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)


def _forces(cols: dict[str, np.ndarray]) -> np.ndarray:
    return np.stack([cols[c] for c in FORCE_COLUMNS], axis=1)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    out = tmp_path_factory.mktemp("video") / "clip.mkv"
    return render_video(out, 2.0, width=W, height=H, seed=3)


def test_render_writes_video_truth_and_metadata(clip):
    cap = cv2.VideoCapture(str(clip.video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == W
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(60.0)
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == clip.n_frames == 120
    truth = _truth(clip)
    assert truth["frame"].tolist() == list(range(120))
    np.testing.assert_allclose(truth["time_s"], np.arange(120) / 60.0, atol=1e-6)
    assert np.ptp(truth["F_yA_N"]) > 5.0  # a moving linkage
    meta = json.loads(clip.meta_json.read_text())
    assert meta["camera_model"] == "orthographic" and meta["width"] == W
    assert meta["crank_length_mm"] == pytest.approx(80.0)


def test_round_trip_tracks_within_a_pixel_and_recovers_the_forces(clip):
    report = track_video(clip.video, "multibody")
    truth = _truth(clip)
    assert report.complete and report.messages == []
    err = report.points_px - _px(truth)
    assert np.sqrt(np.mean(err**2)) < 0.2 and np.abs(err).max() < 1.0  # px, after mp4v
    meta = json.loads(clip.meta_json.read_text())
    assert report.mm_per_px == pytest.approx(meta["mm_per_px"], rel=2e-3)
    # One revolution at 0.5-3 rev/s: about 20-120 frames.
    assert 15 <= report.calibration_frames <= 120
    mm = np.stack([truth[c] for c in MM_COLUMNS], axis=1)
    assert np.abs(report.points_mm - mm).max() < 1.5  # mm
    f_err = report.forces[5:] - _forces(truth)[5:]
    spans = np.ptp(_forces(truth), axis=0)
    assert (np.sqrt(np.mean(f_err**2, axis=0)) < 0.05 * spans).all()


@pytest.mark.parametrize(
    "colors, wrong",
    [
        ("green,red,blue", "marker P0 moves by 1.1"),  # P0 and P1 swapped: forces 24-63 % off
        ("blue,green,red", "marker P0 moves by 0.3"),  # P0 and P2 swapped
        ("red,blue,green", "marker P1 does not circle P0"),  # P1 and P2 swapped
        ("0,240,120", "marker P1 does not circle P0"),  # hues: the fix keeps the user's form
    ],
)
def test_swapped_marker_colours_are_refused_with_the_fix(clip, colors, wrong):
    from vsensor_env.apps.video import MarkerGeometryError

    right = "0,120,240" if colors[0].isdigit() else "red,green,blue"
    with pytest.raises(MarkerGeometryError, match=wrong) as info:
        track_video(clip.video, "multibody", marker_colors=colors)
    assert f"the video fits --marker-colors {right};" in str(info.value)
    # The check can be skipped; the forces then are what the swapped points give.
    report = track_video(clip.video, "multibody", marker_colors=colors, check_geometry=False)
    assert np.isfinite(report.forces).any()


def test_a_crank_length_that_does_not_match_the_video_is_refused(clip):
    from vsensor_env.apps.video import MarkerGeometryError

    # The px -> mm scale is fitted on the crank; with 800 mm the coupler comes out 3 m long.
    with pytest.raises(
        MarkerGeometryError, match=r"marker P2 is (299\d|300\d)-30\d\d mm from P1.*--crank"
    ):
        track_video(clip.video, "multibody", crank_length_mm=800.0)


def test_cli_swapped_colours_fail_before_any_force_is_written(clip, tmp_path, capsys):
    out = tmp_path / "f.csv"
    args = ["track", str(clip.video), "--sensor", "multibody", "--out", str(out)]
    assert main([*args, "--marker-colors", "green,red,blue"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--marker-colors red,green,blue" in err
    assert not out.exists()
    assert main([*args, "--marker-colors", "green,red,blue", "--no-geometry-check"]) == 0


def test_pinhole_camera_with_a_perturbed_pose_still_tracks(tmp_path):
    rep = render_video(
        tmp_path / "p.mkv", 0.5, width=W, height=H, camera="pinhole", uncertainty="paper_test"
    )
    meta = json.loads(rep.meta_json.read_text())
    assert meta["camera_model"] == "pinhole" and meta["focal_length_px"] > 0
    assert meta["camera_pose"]["Xc"] != pytest.approx(45.55)  # Table 5 offsets applied
    report = track_video(rep.video, "multibody")
    assert np.abs(report.points_px - _px(_truth(rep))).max() < 1.0


def test_cli_round_trip_with_a_zoo_model_and_custom_colours(tmp_path, capsys):
    import zoo

    video = tmp_path / "c.mkv"
    colors = "yellow,cyan,magenta"
    args = ["render", "--out", str(video), "--seconds", "1.5", "--width", str(W)]
    assert main([*args, "--height", str(H), "--marker-colors", colors, "--seed", "1"]) == 0
    truth_csv = tmp_path / "c_truth.csv"
    truth = read_csv_columns(truth_csv)
    mm = np.stack([truth[c] for c in MM_COLUMNS], axis=1)
    windows = np.lib.stride_tricks.sliding_window_view(mm, 5, axis=0).transpose(0, 2, 1)
    model = zoo.make("mlp", n_layers=2, n_neurons=16, max_epochs=2, threads=1)
    model.fit(np.ascontiguousarray(windows), _forces(truth)[4:])
    zoo.save(model, tmp_path / "m.pt")
    out, plot = tmp_path / "f.csv", tmp_path / "f.png"
    # A bare regressor file does not say how its inputs were preprocessed: never guessed.
    rc = main(["track", str(video), "--model", str(tmp_path / "m.pt"), "--out", str(out)])
    assert rc == 2 and "bare zoo regressor checkpoint" in capsys.readouterr().err
    assert not out.exists()
    rc = main(
        ["track", str(video), "--model", str(tmp_path / "m.pt"), "--preprocess", "none"]
        + ["--out", str(out), "--marker-colors", colors, "--plot", str(plot)]
        + ["--truth", str(truth_csv)]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "RMSE vs truth" in printed and "frames/s" in printed
    forces = read_csv_columns(out)
    assert forces["frame"].shape == (90,)
    assert np.isnan(forces["F_xA_N"][:4]).all() and np.isfinite(forces["F_xA_N"][4:]).all()
    assert (forces["visible_P2"] == 1).all()
    assert plot.stat().st_size > 10_000
    # The default colours do not match these markers: a clear message, no forces, rc 1.
    rc = main(["track", str(video), "--sensor", "multibody", "--out", str(out)])
    assert rc == 2 and "exists; pass --force" in capsys.readouterr().err  # nothing overwritten
    rc = main(["track", str(video), "--sensor", "multibody", "--out", str(out), "--force"])
    assert rc == 1
    assert "never found" in capsys.readouterr().err


def test_truncated_video_gives_partial_results_and_a_message(clip, tmp_path, capsys):
    data = clip.video.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: len(data) // 2])
    report = track_video(cut, "multibody")
    assert 30 <= report.n_frames < 120 and report.expected_frames == 120
    assert any("ended early" in m for m in report.messages)
    truth = _truth(clip)
    good = report.visible.all(axis=1)
    assert good[:-2].all()  # the last decoded frame may be damaged by the cut
    err = report.points_px[good] - _px(truth)[: report.n_frames][good]
    assert np.abs(err).max() < 1.0
    out = tmp_path / "cut.csv"
    assert main(["track", str(cut), "--model", "multibody", "--out", str(out)]) == 0
    assert "ended early" in capsys.readouterr().err
    assert read_csv_columns(out)["frame"].shape == (report.n_frames,)


def test_truncated_mp4_and_garbage_files_fail_cleanly(clip, tmp_path, capsys):
    mp4 = render_video(tmp_path / "a.mp4", 0.5, width=W, height=H).video
    data = mp4.read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 100)
    for name in ("cut.mp4", "junk.mp4"):
        with pytest.raises(ValueError, match="cannot open"):
            track_video(tmp_path / name)
        rc = main(["track", str(tmp_path / name), "--model", "multibody", "--out", "x.csv"])
        assert rc == 2 and "moov atom" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError):
        track_video(tmp_path / "missing.mkv")


def test_painted_out_marker_is_reported_lost_for_good(clip, tmp_path):
    truth_px = _px(_truth(clip))
    cap = cv2.VideoCapture(str(clip.video))
    out = tmp_path / "painted.mkv"
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), 60.0, (W, H))
    k = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if k >= 70:  # paint P2's marker over with the background grey
            u, v = truth_px[k, 2]
            cv2.circle(frame, (int(u), int(v)), 14, (36, 36, 36), -1)
        writer.write(frame)
        k += 1
    cap.release()
    writer.release()
    report = track_video(out, "multibody")
    assert report.n_frames == 120
    assert report.visible[:70].all() and not report.visible[70:, 2].any()
    assert report.visible[:, :2].all()
    assert any("P2 lost for good from frame 70" in m for m in report.messages)
    assert np.isfinite(report.forces[:70]).all()
    # The multibody sensor needs only the crank (P1), so it goes on; P2's coordinates are NaN.
    assert np.isnan(report.points_mm[70:, 2:]).all()


def test_marker_colour_parsing():
    assert parse_marker_colors("red, green ,blue") == (0.0, 120.0, 240.0)
    assert parse_marker_colors("#ffff00,180,magenta") == (60.0, 180.0, 300.0)
    with pytest.raises(ValueError, match="need three"):
        parse_marker_colors("red,green")
    with pytest.raises(ValueError, match="not a name"):
        parse_marker_colors("red,green,#808080")
    with pytest.raises(ValueError, match="seconds"):
        render_video(Path("x.mp4"), 0.0)


def test_an_fps_override_is_reported(clip):
    report = track_video(clip.video, "multibody", fps=30.0)
    assert any("overrides the 60 Hz the video states" in m for m in report.messages)
    assert not any("overrides" in m for m in track_video(clip.video, "multibody").messages)


def test_track_writes_the_std_and_plots_its_band(clip, tmp_path):
    """A sensor with a std (kalman) gets F_*_std_N columns in the CSV; one without, none."""
    from vsensor_env.apps.video import STD_COLUMNS, plot_forces, write_forces_csv

    report = track_video(clip.video, "kalman")
    path = write_forces_csv(report, tmp_path / "forces.csv")
    cols = read_csv_columns(path)
    std = np.stack([cols[c] for c in STD_COLUMNS], axis=1)
    np.testing.assert_allclose(std, report.forces_std, atol=1e-6)
    # kalman's start-up window: estimates (and their std) from the third frame on
    assert np.isfinite(std[2:]).all() and (std[2:] > 0).all()
    # The truth lies within the +-2 sigma band on most frames (a 2 s clip, after 30 frames).
    inside = np.abs(report.forces - _forces(_truth(clip)))[30:] <= 2 * report.forces_std[30:]
    assert inside.mean() > 0.8, inside.mean(axis=0)
    assert plot_forces(report, tmp_path / "f.png").stat().st_size > 10_000
    plain = track_video(clip.video, "paper-model2")
    assert plain.forces_std is None
    assert STD_COLUMNS[0] not in read_csv_columns(write_forces_csv(plain, tmp_path / "p.csv"))


def test_offline_tracking_runs_the_smoother_of_the_sensor(clip, tmp_path):
    """--offline: kalman becomes its smoother (the same forces as 'kalman-smoother', closer to
    the truth than the causal filter); a sensor without an offline form is refused."""
    from vsensor_env.cli import main

    truth = _forces(_truth(clip))
    causal = track_video(clip.video, "kalman")
    offline = track_video(clip.video, "kalman", offline=True)
    smoother = track_video(clip.video, "kalman-smoother")
    np.testing.assert_array_equal(offline.forces, smoother.forces)
    assert "offline" in offline.sensor
    rms = [np.sqrt(np.nanmean((r.forces - truth)[30:] ** 2)) for r in (causal, offline)]
    assert rms[1] < 0.7 * rms[0], rms
    with pytest.raises(ValueError, match="'paper-model2'.*no offline counterpart"):
        track_video(clip.video, "paper-model2", offline=True)
    out = tmp_path / "f.csv"
    argv = ["track", str(clip.video), "--sensor", "kalman", "--offline", "--out", str(out)]
    assert main(argv) == 0
    np.testing.assert_allclose(_forces(read_csv_columns(out)), smoother.forces, atol=1e-5)
