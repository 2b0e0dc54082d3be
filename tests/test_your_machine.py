"""The documented workflow (docs/your_machine.md) end to end on a second linkage, small: init
and edit a machine file, check it, calibrate the lens on rendered checkerboards, generate and
train, render a test video of the machine and track it with built-in and trained sensors."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns
from vsensor_env.cli import main
from vsensor_env.evaluation.metrics import force_metrics
from vsensor_env.machine import Machine
from vsensor_env.sensors import SensorPipeline

#: What a plant engineer edits in the template (half of 1920 x 1080, so focal 2400 / 2).
EDITS = {
    r"^name = .*": 'name = "press linkage"',
    r"^ground_length = .*": "ground_length = 0.45",
    r"^crank_length = .*": "crank_length = 0.10",
    r"^coupler_length = .*": "coupler_length = 0.40",
    r"^rocker_length = .*": "rocker_length = 0.35",
    r"^section = .*": "section = [0.04, 0.015]",
    r"^model = .*": 'model = "pinhole"',
    r"^width = .*": "width = 960",
    r"^height = .*": "height = 540",
    r"^frame_rate = .*": "frame_rate = 30.0",
    r"^# focal_px = .*": "focal_px = 1200.0",
    r"^Yc = .*": "Yc = -1585.0",
}


def _edit(path: Path, edits: dict[str, str]) -> None:
    text = path.read_text()
    for pattern, line in edits.items():
        text, n = re.subn(pattern, line, text, count=1, flags=re.M)
        assert n == 1, pattern
    path.write_text(text)


def _nrmse(forces_csv: Path, truth_csv: Path, skip_s: float = 1.0) -> float:
    """Worst-force NRMSE [%] against the render's truth, after the filters' start-up."""
    est, truth = read_csv_columns(forces_csv), read_csv_columns(truth_csv)
    pred = np.stack([est[c] for c in FORCE_COLUMNS], 1)
    true = np.stack([truth[c] for c in FORCE_COLUMNS], 1)[: len(pred)]
    ok = np.isfinite(pred).all(1) & (est["time_s"] >= skip_s)
    metrics = force_metrics(true[ok], pred[ok])
    return max(metrics[f]["nrmse_pct"] for f in ("F_xA", "F_yA", "F_xB", "F_yB"))


def test_your_machine_workflow(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # 1. init, edit, check. The true camera has k1 = -0.2; the engineer's file does not know
    # the lens yet and guesses the focal length from the data sheet.
    assert main(["init", "--out", "truth.toml"]) == 0
    _edit(Path("truth.toml"), {**EDITS, r"^k1 = .*": "k1 = -0.2"})
    assert main(["check", "truth.toml"]) == 0
    shutil.copy("truth.toml", "machine.toml")
    _edit(Path("machine.toml"), {r"^k1 = .*": "k1 = 0.0", r"^focal_px = .*": "focal_px = 1150.0"})
    assert main(["check", "machine.toml"]) == 0
    capsys.readouterr()

    # 2. Checkerboard footage of the real camera, calibrated into the machine file.
    board = ["--checkerboard", "--views", "10", "--square-mm", "30"]
    assert main(["render", "--machine", "truth.toml", *board, "--out", "board"]) == 0
    calibrate = ["calibrate-camera", "board", "--board", "9x6", "--square-mm", "30"]
    assert main([*calibrate, "--machine", "machine.toml"]) == 0
    capsys.readouterr()
    machine = Machine.from_file("machine.toml")
    camera = machine.camera()
    assert abs(camera.focal_px / 1200.0 - 1.0) < 0.01
    assert machine.to_dict()["camera"]["calibration"]["rms_px"] <= 0.3
    assert camera.lens.k1 == pytest.approx(-0.2, abs=0.03)

    # 3. Training data of this machine, and a (tiny) trained sensor.
    generate = ["generate", "--dataset", "2", "--seconds", "40", "--episode-seconds", "10"]
    assert main([*generate, "--machine", "machine.toml", "--out", "d2.npz", "--no-progress"]) == 0
    train = ["train", "--data", "d2.npz", "--machine", "machine.toml", "--model", "mlp"]
    train += ["--set", "n_neurons=16", "--max-epochs", "3", "--preprocess", "self-calibrate"]
    assert main([*train, "--quiet", "--out", "sensor.pt"]) == 0
    sensor = SensorPipeline.load("sensor.pt")
    assert sensor.machine == machine.to_dict() and sensor.frame_rate == 30.0

    # 4. A video of the real machine (true lens), tracked with the calibrated machine file.
    assert main(["render", "--machine", "truth.toml", "--out", "test.mp4", "--seconds", "4"]) == 0
    capsys.readouterr()
    track = ["track", "test.mp4", "--machine", "machine.toml", "--truth", "test_truth.csv"]
    assert main([*track, "--sensor", "kalman", "--out", "kalman.csv"]) == 0
    printed = capsys.readouterr().out
    rms = float(re.search(r"undistorted centroids vs truth: ([\d.]+) px RMS", printed)[1])
    assert rms <= 0.2
    assert "centroids undistorted" in printed and "machine 'press linkage'" in printed
    kalman = _nrmse(Path("kalman.csv"), Path("test_truth.csv"))
    assert kalman < 2.0, kalman
    assert main([*track, "--sensor", "sensor.pt", "--out", "trained.csv"]) == 0
    trained = read_csv_columns("trained.csv")
    assert np.isfinite(trained["F_xA_N"][10:]).all()
    # Without the machine the built-in sensor assumes the default linkage, whose forces would
    # be far off: the marker-geometry check refuses the run and names the fix (issue 26).
    capsys.readouterr()
    assert main(["track", "test.mp4", "--sensor", "kalman", "--out", "default.csv"]) == 2
    err = capsys.readouterr().err
    assert "do not move like the linkage" in err and "--machine" in err
    assert not Path("default.csv").exists()
