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


def test_watch_streams_a_slider_cranks_own_forces_and_scores_them_as_track(tmp_path, capsys):
    # A slider-crank has three reactions (F_xA, F_yA, F_N): watch warms its sensor on that
    # linkage, writes those columns, and a frame without an estimate has three NaN forces too.
    import csv

    machine_file = tmp_path / "press.toml"
    assert main(["init", "--type", "slider-crank", "--out", str(machine_file)]) == 0
    text = machine_file.read_text().replace("width = 2240", "width = 1024")
    machine_file.write_text(text.replace("height = 1200", "height = 560"))
    video = tmp_path / "press.mp4"
    render_video(video, 1.5, machine=Machine.from_file(machine_file), seed=2)
    truth = str(truth_paths(video)[0])
    common = ["--sensor", "kalman", "--machine", str(machine_file), "--truth", truth]
    assert main(["track", str(video), "--out", str(tmp_path / "t.csv"), *common]) == 0
    want = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("RMSE vs truth")]
    for frames, out in (("90", "w.csv"), ("2", "short.csv")):  # 2 frames: no calibration
        argv = ["watch", str(video), "--csv", str(tmp_path / out), "--quiet", *common]
        assert main([*argv, "--max-frames", frames]) == 0
        err = capsys.readouterr().err
        with open(tmp_path / out, newline="") as fh:
            header, *rows = list(csv.reader(fh))
        assert "F_N_N" in header and "F_xB_N" not in header and "F_N_std_N" in header
        assert rows and all(len(r) == len(header) for r in rows)
        assert all(r[header.index("visible_P0")] in ("0", "1") for r in rows)
        got = [ln for ln in err.splitlines() if ln.startswith("RMSE vs truth")]
        assert got == (want if frames == "90" else [])  # the whole clip; no estimate
    assert len(want) == 1 and "F_N" in want[0]
