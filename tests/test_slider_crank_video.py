"""vsensor render and vsensor track on a slider-crank: a real mp4 encoded and decoded."""

from __future__ import annotations

import numpy as np

from vsensor_env.apps.video import read_csv_columns, render_video, truth_paths
from vsensor_env.cli import main
from vsensor_env.machine import Machine


def test_track_a_rendered_slider_crank_video_against_its_truth(tmp_path, capsys):
    machine_file = tmp_path / "press.toml"
    assert main(["init", "--type", "slider-crank", "--out", str(machine_file)]) == 0
    # A smaller frame of the same view (1.5 mm/px) keeps the test quick.
    text = machine_file.read_text().replace("width = 2240", "width = 1024")
    machine_file.write_text(text.replace("height = 1200", "height = 560"))
    machine = Machine.from_file(machine_file)
    video = tmp_path / "press.mp4"
    render_video(video, 2.5, machine=machine, seed=2)
    truth = read_csv_columns(truth_paths(video)[0])
    assert {"F_xA_N", "F_yA_N", "F_N_N"} <= set(truth) and "F_xB_N" not in truth
    out = tmp_path / "forces.csv"
    argv = ["track", str(video), "--sensor", "kalman", "--machine", str(machine_file),
            "--out", str(out), "--truth", str(truth_paths(video)[0])]  # fmt: skip
    capsys.readouterr()
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "RMSE vs truth" in text and "F_N" in text
    forces = read_csv_columns(out)
    est = np.stack([forces[c] for c in ("F_xA_N", "F_yA_N", "F_N_N")], 1)
    true = np.stack([truth[c] for c in ("F_xA_N", "F_yA_N", "F_N_N")], 1)
    late = slice(60, None)  # after the filter's first second
    nrmse = np.sqrt(np.mean((est[late] - true[late]) ** 2, 0)) / np.ptp(true[late], 0) * 100
    assert nrmse.max() < 1.0, nrmse
