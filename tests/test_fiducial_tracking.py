"""Printed ArUco fiducials at P0, P1, P2: rendered into a real mp4, found by id with OpenCV's
own aruco detector, the rest of the chain unchanged."""

from __future__ import annotations

import numpy as np

from vsensor_env.apps.video import (
    FORCE_COLUMNS,
    PX_COLUMNS,
    read_csv_columns,
    render_video,
    track_video,
)


def test_aruco_markers_are_found_by_id_and_give_the_forces(tmp_path):
    rep = render_video(tmp_path / "aruco.mp4", 1.5, width=1120, height=600, seed=3,
                       fiducials="aruco")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    true_px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    report = track_video(rep.video, "kalman", fiducials="aruco")
    assert report.visible.all() and (report.confidence == 1.0).all()
    err = report.points_px - true_px
    assert np.sqrt(np.mean(err**2)) < 0.5 and np.abs(err).max() < 2.0  # px, sub-pixel corners
    # The printed pattern aligned to the frame (ECC): every pixel of the marker weighs in.
    assert np.sqrt(np.mean(err**2)) < 0.1 and np.abs(err).max() < 0.4
    nrmse = np.sqrt(np.mean((report.forces[30:] - forces[30:]) ** 2, axis=0)) / np.ptp(forces, 0)
    assert nrmse.max() < 0.01
    # Read as colour discs, the same video has no marker colours at all.
    assert not track_video(rep.video, "kalman", check_geometry=False).visible[:, 0].any()
