"""vsensor watch fits an exposure stated nowhere as vsensor track fits it: from the markers'
smear on the frames it holds for the px -> mm calibration, told to the tracker and the sensor
before their first forces (a real mp4 blurred over 1/120 s at 60 fps, colour discs)."""

from __future__ import annotations

import csv
import re
from types import SimpleNamespace

import numpy as np
import pytest
from footage import confident_wrong_frames

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns, render_video
from vsensor_env.cli import main
from vsensor_env.live import LiveSensor

EXPOSURE_S = 1.0 / 120.0
FITTED = "the markers are motion-blurred and no exposure was stated: exposure"


@pytest.fixture(scope="module")
def blurred(tmp_path_factory):
    folder = tmp_path_factory.mktemp("blur")
    rep = render_video(folder / "blur.mp4", 2.0, width=560, height=300, seed=1,
                       imaging=f"exposure_s={EXPOSURE_S}")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    return rep.video, np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)


def _watch(video, **kw) -> tuple[LiveSensor, SimpleNamespace]:
    with LiveSensor(video, "kalman", **kw) as live:
        frames = list(live)
    forces = SimpleNamespace(forces=np.array([f.forces for f in frames]),
                             forces_std=np.array([f.forces_std for f in frames]))  # fmt: skip
    return live, forces


def test_an_unstated_exposure_is_fitted_live_and_no_force_is_confidently_wrong(blurred):
    video, truth = blurred
    live, got = _watch(video)
    assert confident_wrong_frames(got, truth) == 0  # 12 before watch fitted it
    assert abs(live.exposure_s / EXPOSURE_S - 1.0) < 0.15  # 8.04 ms for 8.33 ms
    assert live.sensor.estimator.exposure_s == live.exposure_s  # told before its first frame
    assert [m for m in live.messages if m.startswith(FITTED)]
    # Stated sharp, the same stream gives what an unstated exposure gave before the fit.
    sharp, wrong = _watch(video, exposure_s=0.0)
    assert sharp.exposure_s == 0.0 and sharp.sensor.estimator.exposure_s == 0.0
    assert not any("fitted" in m for m in sharp.messages)
    assert confident_wrong_frames(wrong, truth) >= 3  # 12


def _rows(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_watch_fits_as_track_does_and_says_so_once(blurred, tmp_path, capsys):
    video, _ = blurred
    shared = ["--sensor", "kalman", "--quiet"]
    assert main(["track", str(video), "--out", str(tmp_path / "t.csv"), *shared]) == 0
    capsys.readouterr()
    assert main(["watch", str(video), "--csv", str(tmp_path / "w.csv"), *shared]) == 0
    err = capsys.readouterr().err
    assert err.count(FITTED) == 1 and "camera.exposure_s" in err
    track, watch = _rows(tmp_path / "t.csv"), _rows(tmp_path / "w.csv")
    assert len(watch) == len(track) == 120
    # Colour discs are tracked alike whatever the exposure: watch's CSV is track's.
    assert all(w[k] == t[k] for t, w in zip(track, watch) for k in t)


def test_a_stated_exposure_is_taken_as_stated_and_fit_is_asked_for(blurred, tmp_path, capsys):
    video, _ = blurred
    stated, _ = _watch(video, exposure_s=0.008)
    assert stated.exposure_s == stated.sensor.estimator.exposure_s == 0.008
    assert not any("fitted" in m for m in stated.messages)
    asked, _ = _watch(video, exposure_s="fit")
    assert abs(asked.exposure_s / EXPOSURE_S - 1.0) < 0.15
    assert any(m.startswith("the markers are motion-blurred: exposure") for m in asked.messages)
    out = str(tmp_path / "w.csv")
    assert main(["watch", str(video), "--csv", out, "--exposure-s", "fit", "--quiet"]) == 0
    said = re.search(r"the markers are motion-blurred: exposure (\d+\.\d\d) ms fitted",
                     capsys.readouterr().err)  # fmt: skip
    assert said and abs(float(said[1]) / (1000 * EXPOSURE_S) - 1.0) < 0.15


def test_bad_exposures_are_refused_with_what_is_allowed(blurred, capsys):
    video, _ = blurred
    with pytest.raises(SystemExit):
        main(["watch", str(video), "--csv", "-", "--exposure-s", "short"])
    assert "'short' is neither an exposure time [s] nor 'fit'" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"exposure_s='auto' must be a time \[s\] or 'fit'"):
        LiveSensor(video, "kalman", exposure_s="auto")
    with pytest.raises(ValueError, match=r"exposure_s=0.02 s must lie in \[0, 1 / frame_rate"):
        LiveSensor(video, "kalman", exposure_s=0.02)  # longer than a 60 fps frame


def test_sharp_markers_fit_no_exposure_and_are_tracked_as_before(tmp_path):
    video = render_video(tmp_path / "sharp.mp4", 1.5, width=560, height=300, seed=1).video
    unstated, forces = _watch(video)
    assert unstated.exposure_s == 0.0 and not any("exposure" in m for m in unstated.messages)
    _, stated = _watch(video, exposure_s=0.0)  # what an unstated exposure gave before the fit
    np.testing.assert_array_equal(forces.forces, stated.forces)
    asked, _ = _watch(video, exposure_s="fit")
    assert asked.exposure_s == 0.0
    assert any(m.startswith("exposure fitted from the markers' smear: 0 (sharp") for m in
               asked.messages)  # fmt: skip
