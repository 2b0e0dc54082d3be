"""An exposure stated nowhere is fitted for colour discs from their blobs' shape: a disc of
radius r smeared over a straight path of length L has a second moment of r^2 / 4 + L^2 / 12
along it and r^2 / 4 across, so L, over the marker's travel in a frame, is the exposure."""

from __future__ import annotations

import cv2
import numpy as np
from footage import confident_wrong_frames

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns, render_video, track_video
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera_tracking import camera_tracker
from vsensor_env.vision.tracking import fit_exposure_fraction


def test_an_unstated_exposure_of_colour_discs_is_fitted_from_their_smear(tmp_path):
    # Not told the 1/120 s exposure, kalman takes the blurred discs' centroids (the middle
    # of the exposure, a quarter of a frame late) for the frame time: confident wrong forces.
    exposure = 1.0 / 120.0
    rep = render_video(tmp_path / "blur.mp4", 1.5, width=1120, height=600, seed=1,
                       imaging=f"exposure_s={exposure}")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    report = track_video(rep.video, "kalman")
    assert abs(report.exposure_s / exposure - 1.0) < 0.1
    assert any("motion-blurred and no exposure was stated" in m for m in report.messages)
    assert confident_wrong_frames(report, forces) == 0
    # Stated sharp (0), the same video gives what an unstated exposure gave before the fit.
    sharp = track_video(rep.video, "kalman", exposure_s=0.0)
    assert sharp.exposure_s == 0.0 and confident_wrong_frames(sharp, forces) >= 3


def test_sharp_colour_discs_fit_to_no_exposure(tmp_path):
    rep = render_video(tmp_path / "sharp.mp4", 0.5, width=1120, height=600, seed=1)
    cap = cv2.VideoCapture(str(rep.video))
    frames = [cap.read()[1] for _ in range(30)]
    tracker = camera_tracker((0.0, 120.0, 240.0), 25.0, 40.0, FourBarMechanism(), frame_rate=60)
    fraction, n = fit_exposure_fraction(tracker, frames)
    assert fraction == 0.0 and n >= 32
    report = track_video(rep.video, "kalman", exposure_s="fit")
    assert report.exposure_s == 0.0
    assert any("exposure fitted from the markers' smear: 0 (sharp" in m for m in report.messages)
