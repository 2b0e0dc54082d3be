"""Lens distortion: the camera model against OpenCV, one distortion for the camera and the plane
projection, undistortion, distorted rendering that tracks, and checkerboard calibration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import (
    CameraPose,
    PinholeCamera,
    joint_points_px,
    mechanism_to_world,
)
from vsensor_env.vision.checkerboard import Checkerboard, board_views, calibrate, render_board
from vsensor_env.vision.render import FrameRenderer
from vsensor_env.vision.tracking import MarkerTracker

MECH = FourBarMechanism(0.45, 0.10, 0.40, 0.35)
POSE = CameraPose(45.55, -1585.0, 80.14, 0.0, 45.55, 15.0, 80.14)
LENS = (-0.2, 0.03, 1e-3, -5e-4, 0.0)


def _camera(width=960, height=540, distortion=LENS, principal=None) -> PinholeCamera:
    return PinholeCamera(
        POSE, 2400.0 * width / 1920, width=width, height=height, principal_px=principal,
        distortion=distortion,
    )  # fmt: skip


def test_projection_equals_opencv_project_points():
    cam = _camera(principal=(470.3, 281.7))
    rng = np.random.default_rng(0)
    world = POSE.target_mm + rng.uniform(-400, 400, (50, 3)) * [1.0, 0.5, 1.0]
    # OpenCV's camera: x right, y down, z forward; its principal point is ours - 0.5.
    rot = np.stack([cam.right, -cam.up, cam.forward])
    rvec = cv2.Rodrigues(rot)[0]
    tvec = -rot @ POSE.camera_mm
    k = cam.lens.opencv_matrix()
    expected, _ = cv2.projectPoints(world, rvec, tvec, k, np.array(LENS))
    np.testing.assert_allclose(cam.project(world), expected.reshape(-1, 2) + 0.5, atol=1e-8)
    # The ideal camera is the same without the lens, and the lens moves points by pixels.
    ideal, _ = cv2.projectPoints(world, rvec, tvec, k, None)
    np.testing.assert_allclose(cam.ideal.project(world), ideal.reshape(-1, 2) + 0.5, atol=1e-8)
    assert np.abs(cam.project(world) - cam.ideal.project(world)).max() > 5.0


def test_plane_projection_uses_the_cameras_lens_for_floats_and_arrays():
    cam = _camera()
    proj = cam.plane_projection(MECH)
    assert proj.lens is cam.lens
    kin = kinematics(MECH, np.linspace(0, 2 * np.pi, 37))
    pts = np.vstack([kin.p1, kin.p2, [[0.0, 0.0], [MECH.ground_length, 0.0]]])
    direct = cam.project(mechanism_to_world(pts, MECH))
    u, v = proj(pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(np.stack([u, v], -1), direct, atol=1e-8)
    uf, vf = proj(float(pts[3, 0]), float(pts[3, 1]))
    assert isinstance(uf, float) and (uf, vf) == (u[3], v[3])
    # Undistortion gives the ideal lens's pixels back, floats and arrays alike.
    ideal = cam.ideal.project(mechanism_to_world(pts, MECH))
    back = proj.undistort((u, v))
    np.testing.assert_allclose(np.stack(back, -1), ideal, atol=1e-7)
    assert proj.undistort((uf, vf)) == pytest.approx(tuple(ideal[3]), abs=1e-7)
    np.testing.assert_allclose(np.stack(proj.undistorted(pts[:, 0], pts[:, 1]), -1), ideal)


def test_undistort_round_trip_over_the_frame_keeps_nan():
    cam = _camera()
    grid = np.stack(np.meshgrid(np.linspace(0, 960, 25), np.linspace(0, 540, 15)), -1)
    ideal = cam.undistort_px(grid)
    back = np.stack(cam.lens.distort(ideal[..., 0], ideal[..., 1]), -1)
    np.testing.assert_allclose(back, grid, atol=1e-9)
    pts = np.array([[10.0, 20.0], [np.nan, 5.0]])
    out = cam.undistort_px(pts)
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all()


def test_env_undistorts_before_the_measurement_chain():
    kw = dict(camera_model="pinhole", width=960, height=540, focal_length_px=1200.0,
              camera_pose=POSE.to_dict(), mechanism=MECH, frame_rate=30.0)  # fmt: skip
    bent, ideal = FourBarVisionEnv(**kw, distortion=LENS), FourBarVisionEnv(**kw)
    for env in (bent, ideal):
        env.reset(seed=2)
    for _ in range(5):
        a = np.array([0.3], np.float32)
        ob, _, _, _, ib = bent.step(a)
        oi, _, _, _, ii = ideal.step(a)
        # The lens moves the markers in the image, and undistortion takes it out again.
        assert np.abs(ib["points_px"] - ii["points_px"]).max() > 0.3
        np.testing.assert_allclose(ob, oi, atol=1e-4)
        px = ib["measured_px"]
        naive = (px[1:] - px[0]) * [1.0, -1.0] * bent.mm_per_px
        assert np.abs(naive.ravel() - ob).max() > 0.2  # what the lens does without it [mm]
    assert bent.mm_per_px == ideal.mm_per_px
    # step_many (arrays) agrees with step (floats).
    bent.reset(seed=2)
    _, _, _, _, many = bent.step_many(np.full((5, 1), 0.3, np.float32))
    assert np.abs(many["points"][-1] - ob).max() < 1e-4


def test_distorted_frames_track_back_to_the_ideal_centroids():
    cam = _camera()
    renderer = FrameRenderer(cam, MECH)
    tracker = MarkerTracker()
    theta = np.linspace(0, 2 * np.pi, 40, endpoint=False) + 0.01
    kin = kinematics(MECH, theta)
    seen = joint_points_px(cam, MECH, kin.p1, kin.p2)
    ideal = joint_points_px(cam.ideal, MECH, kin.p1, kin.p2)
    errors = []
    for k in range(len(theta)):
        frame = renderer.render(seen[k])
        if k % 13 == 0:  # the fast path (only changed tiles re-warped) equals a full render
            assert np.array_equal(frame, renderer.render_full(seen[k]))
        result = tracker.track(frame)
        assert result.visible.all()
        errors.append(cam.undistort_px(result.centroids) - ideal[k, :3])
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 0.05, rms


def test_checkerboard_calibration_recovers_the_lens():
    cam = _camera(distortion=(-0.2, 0.0, 0.0, 0.0, 0.0))
    board = Checkerboard(9, 6, 30.0)
    views = board_views(cam, board, 12, seed=1)
    images = [cv2.cvtColor(render_board(cam, board, v), cv2.COLOR_RGB2GRAY) for v in views]
    result = calibrate(images, board)
    assert result.views == 12 and not result.skipped
    assert abs(result.focal_px / cam.focal_px - 1.0) < 0.01
    assert result.rms_px <= 0.3
    assert result.distortion[0] == pytest.approx(-0.2, abs=0.03)
    # OpenCV's principal point is ours minus 0.5 px.
    assert np.allclose(result.principal_px, np.array(cam.principal_px) - 0.5, atol=3.0)
    with pytest.raises(ValueError, match="at least 5 views"):
        calibrate([np.full((540, 960), 36, np.uint8)] * 5, board)


def test_env_pixels_mode_tracks_through_the_lens_like_points_mode():
    kw = dict(camera_model="pinhole", width=960, height=540, focal_length_px=1200.0,
              camera_pose=POSE.to_dict(), mechanism=MECH, frame_rate=30.0)  # fmt: skip
    kw["distortion"] = LENS
    points, pixels = FourBarVisionEnv(**kw), FourBarVisionEnv(**kw, obs_mode="pixels")
    op, _ = points.reset(seed=4)
    _, ix = pixels.reset(seed=4)
    for _ in range(8):
        op, _, _, _, ip = points.step(np.array([0.2], np.float32))
        frame, _, _, _, ix = pixels.step(np.array([0.2], np.float32))
    assert frame.shape == (540, 960, 3) and ix["visible"].all()
    # Tracked in the distorted frame, undistorted, converted: the analytic points to 0.05 mm
    # (about 0.04 px at 1.33 mm/px).
    np.testing.assert_allclose(ix["points"], op, atol=0.05)
    assert np.abs(ix["measured_px"] - ip["points_px"]).max() < 0.1
