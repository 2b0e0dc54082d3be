"""Frames, the HSV marker tracker and the px -> mm calibration."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vsensor_env.benchmarks.env import render_track_figures
from vsensor_env.measurement.chain import px_to_points_mm, revolution_window, scale_from_revolution
from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import (
    STANDARD_POSE,
    OrthographicCamera,
    joint_points_px,
    placement_origin_mm,
)
from vsensor_env.vision.render import FrameRenderer
from vsensor_env.vision.tracking import MarkerColor, MarkerTracker

MECH = FourBarMechanism()
CAM = OrthographicCamera()


@pytest.fixture(scope="module")
def renderer() -> FrameRenderer:
    return FrameRenderer(CAM, MECH)


def revolution_px(n: int = 60, camera=CAM) -> np.ndarray:
    kin = kinematics(MECH, np.linspace(0.0, 2 * np.pi, n, endpoint=False))
    return joint_points_px(camera, MECH, kin.p1, kin.p2)


def random_points(rng: np.random.Generator) -> np.ndarray:
    """Joints of the default linkage at a random angle, shifted by a random sub-pixel amount."""
    kin = kinematics(MECH, rng.uniform(0, 2 * np.pi))
    px = joint_points_px(CAM, MECH, kin.p1, kin.p2)
    return px + rng.uniform(-60, 60, 2)


# ---------------------------------------------------------------------- render
def test_frame_layout_and_colours(renderer):
    px = revolution_px(4)[1]
    frame = renderer.render(px)
    assert frame.shape == (1200, 2240, 3) and frame.dtype == np.uint8
    for (u, v), color in zip(px[:3], [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
        # The pixel whose centre is nearest the marker centre (half-integer centres).
        assert tuple(frame[int(v), int(u)]) == color
    assert tuple(frame[5, 5]) == (36, 36, 36)
    mid = (px[1] + px[2]) / 2
    assert tuple(frame[int(mid[1]), int(mid[0])]) == (150, 150, 150)
    # Only the markers carry colour: every other pixel is grey.
    chroma = frame.max(2).astype(int) - frame.min(2)
    coloured = chroma > 0
    near = np.zeros_like(coloured)
    vv, uu = np.mgrid[0:1200, 0:2240] + 0.5
    for u, v in px[:3]:
        near |= (uu - u) ** 2 + (vv - v) ** 2 < (renderer.marker_radius_px + 2) ** 2
    assert not (coloured & ~near).any()


def test_dirty_rectangles_match_full_render(renderer):
    rng = np.random.default_rng(3)
    frames = revolution_px(24)
    for k in range(24):
        pts = frames[k] + rng.uniform(-200, 200, 2)
        if k % 7 == 3:
            pts[2] = [5000.0, -3000.0]  # far out of frame: clipped, never drawn
        if k % 7 == 5:
            pts[1] = np.nan  # e.g. behind a pinhole camera: neither it nor its links drawn
        fast = renderer.render(pts)
        np.testing.assert_array_equal(fast, renderer.render_full(pts))


def test_returned_buffer_semantics(renderer):
    a, b = revolution_px(4)[:2]
    shared = renderer.render(a)
    assert not shared.flags.writeable
    own = renderer.render(a, copy=True)
    out = np.zeros_like(own)
    assert renderer.render(b, out=out) is out
    assert renderer.render(b) is shared  # the persistent buffer, overwritten
    assert (own != shared).any() and (out == shared).all()
    kin = kinematics(MECH, 1.0)
    np.testing.assert_array_equal(
        renderer.render_state(kin.p1, kin.p2, full=True),
        renderer.render_full(joint_points_px(CAM, MECH, kin.p1, kin.p2)),
    )


def test_renderer_rejects_bad_inputs(renderer):
    with pytest.raises(ValueError, match="points_px"):
        renderer.render(np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"marker_colors\[1\]"):
        FrameRenderer(CAM, marker_colors=[(255, 0, 0), (20, 200, 20), (0, 0, 255)])
    with pytest.raises(ValueError, match="60 deg"):
        FrameRenderer(CAM, marker_colors=[(255, 0, 0), (255, 40, 0), (0, 0, 255)])
    with pytest.raises(ValueError, match="background"):
        FrameRenderer(CAM, background=(200, 40, 40))
    with pytest.raises(ValueError, match="link_width_px"):
        FrameRenderer(CAM, link_width_px=2.5)
    with pytest.raises(ValueError, match="out has shape"):
        renderer.render(revolution_px(1)[0], out=np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="mechanism"):
        FrameRenderer(CAM).render_state([0.1, 0], [0.2, 0.2])


# ---------------------------------------------------------------------- tracking
def test_tracking_is_subpixel_accurate(renderer):
    rng = np.random.default_rng(0)
    tracker = MarkerTracker(expected_radius_px=renderer.marker_radius_px)
    errors = []
    for _ in range(150):
        pts = random_points(rng)
        result = tracker.track(renderer.render(pts), predicted_px=pts[:3] + rng.normal(0, 4, 2))
        assert result.all_visible, result.method
        errors.append(result.centroids - pts[:3])
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 0.1, rms
    assert rms < 0.03  # what cv2's anti-aliased discs and chroma weighting actually give


def test_tracking_small_markers_at_low_resolution():
    cam = CAM.pixel_scaled(560, 300)
    renderer = FrameRenderer(cam, MECH)
    tracker = MarkerTracker()
    errors = []
    for pts in revolution_px(40, cam):
        result = tracker.track(renderer.render(pts))
        assert result.all_visible, result.method
        errors.append(result.centroids - pts[:3])
    assert np.sqrt(np.mean(np.square(errors))) < 0.1


def test_track_follows_a_revolution_and_recovers_from_jumps(renderer):
    tracker = MarkerTracker()
    frames = revolution_px(30)
    methods = []
    for k, pts in enumerate(frames):
        if k == 15:
            pts = pts + [400.0, -150.0]  # the whole scene jumps: the ROIs miss
        result = tracker.track(renderer.render(pts))
        assert result.all_visible
        np.testing.assert_allclose(result.centroids, pts[:3], atol=0.1)
        methods.append(result.method)
    assert methods[0] == ("search",) * 3
    assert methods[5] == ("roi",) * 3
    assert "search" in methods[15]


def test_marker_out_of_frame_is_flagged(renderer):
    tracker = MarkerTracker()
    pts = revolution_px(4)[0].copy()
    tracker.track(renderer.render(pts))
    pts[2] = [2400.0, 300.0]
    result = tracker.track(renderer.render(pts))
    assert result.visible.tolist() == [True, True, False]
    assert np.isnan(result.centroids[2]).all() and result.method[2] == "missing"
    # Half cut by the right edge: flagged, not measured wrongly.
    pts[2] = [2240.0 - 3.0, 300.0]
    result = tracker.track(renderer.render(pts))
    assert not result.visible[2] and result.method[2] == "border"
    assert np.isnan(result.centroids[2]).all()
    # Back in view: found again by the full-frame search.
    pts[2] = [2000.0, 300.0]
    result = tracker.track(renderer.render(pts))
    assert result.visible[2] and result.method[2] == "search"
    np.testing.assert_allclose(result.centroids[2], pts[2], atol=0.1)


def test_occluded_markers_are_flagged(renderer):
    pts = revolution_px(4)[2]
    tracker = MarkerTracker(expected_radius_px=renderer.marker_radius_px)
    frame = renderer.render(pts, copy=True)
    assert tracker.track(frame).all_visible
    (u1, v1), (u2, v2) = pts[1], pts[2]
    r = int(renderer.marker_radius_px) + 3
    # P1 fully hidden by a grey occluder, P2 half hidden.
    cv2.rectangle(frame, (int(u1) - r, int(v1) - r), (int(u1) + r, int(v1) + r), (90, 90, 90), -1)
    cv2.rectangle(frame, (int(u2), int(v2) - r), (int(u2) + r, int(v2) + r), (90, 90, 90), -1)
    result = tracker.track(frame)
    assert result.visible.tolist() == [True, False, False]
    assert result.method[1:] == ("missing", "partial")
    assert np.isnan(result.centroids[1:]).all()
    assert not result.lost[0]


def test_two_blobs_of_one_colour_are_ambiguous(renderer):
    pts = revolution_px(4)[0]
    frame = renderer.render(pts, copy=True)
    u, v = pts[1]
    cv2.circle(frame, (int(u) + 30, int(v)), 12, (0, 255, 0), -1)
    result = MarkerTracker().track(frame, predicted_px=pts[:3])
    assert not result.visible[1] and result.method[1] == "ambiguous"


def test_learnt_reference_area_flags_partial():
    renderer = FrameRenderer(CAM)
    tracker = MarkerTracker()  # no expected radius: the area is learnt
    pts = revolution_px(4)[0]
    for _ in range(3):
        assert tracker.track(renderer.render(pts)).all_visible
    frame = renderer.render(pts, copy=True)
    u, v = pts[0]
    cv2.rectangle(frame, (int(u) - 20, int(v)), (int(u) + 20, int(v) + 20), (36, 36, 36), -1)
    assert tracker.track(frame).method[0] == "partial"


def test_custom_colours_and_opencv_ranges():
    colors = [(255, 255, 0), (0, 255, 255), (255, 0, 255)]  # yellow, cyan, magenta
    renderer = FrameRenderer(CAM, marker_colors=colors)
    tracker = MarkerTracker(
        colors=(
            MarkerColor.from_opencv_hsv_range("yellow", (20, 100, 100), (40, 255, 255)),
            MarkerColor("cyan", 180.0),
            MarkerColor.from_opencv_hsv_range("magenta", (140, 60, 60), (160, 255, 255)),
        )
    )
    pts = revolution_px(4)[3]
    result = tracker.track(renderer.render(pts))
    assert result.all_visible
    # A saturation floor drops the faint anti-aliased rim: a slight loss of precision only.
    np.testing.assert_allclose(result.centroids, pts[:3], atol=0.15)
    red = MarkerColor.from_opencv_hsv_range("red", (170, 80, 80), (10, 255, 255))
    assert red.hue_deg == pytest.approx(0.0) and red.hue_tol_deg == pytest.approx(20.0)


def test_tracker_rejects_bad_inputs():
    tracker = MarkerTracker()
    with pytest.raises(ValueError, match="frame_rgb"):
        tracker.track(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="frame_rgb"):
        tracker.track(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match="predicted_px"):
        tracker.track(np.zeros((10, 10, 3), np.uint8), predicted_px=np.zeros(2))
    with pytest.raises(ValueError, match="hue_deg"):
        MarkerColor("x", 400.0)
    with pytest.raises(ValueError, match="search_stride"):
        MarkerTracker(search_stride=0)
    with pytest.raises(ValueError, match="colors"):
        MarkerTracker(colors=(MarkerColor("x", 0.0),))
    blank = MarkerTracker().track(np.zeros((50, 80, 3), np.uint8))
    assert not blank.visible.any() and np.isnan(blank.centroids).all()


# ---------------------------------------------------------------------- calibration
def test_calibration_from_a_revolution():
    theta = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    p0 = np.array([1000.0, 600.0])
    p1 = p0 + 100.0 * np.column_stack([np.cos(theta), -np.sin(theta)])
    p1[5] = np.nan  # a lost sample is ignored
    scale = scale_from_revolution(p0, p1, 80.0)
    assert scale == pytest.approx(0.8)
    # L + dL scales every point by (L + dL) / L.
    scale2 = scale_from_revolution(p0, p1, 80.5)
    pts = np.array([p0, p0 + [10.0, -20.0], p0 + [-5.0, 40.0]])
    np.testing.assert_allclose(px_to_points_mm(pts, scale), [8.0, 16.0, -4.0, -32.0])
    np.testing.assert_allclose(
        px_to_points_mm(pts, scale2), px_to_points_mm(pts, scale) * 80.5 / 80
    )
    assert px_to_points_mm(np.stack([pts, pts]), scale).shape == (2, 4)
    with pytest.raises(ValueError, match="crank_length_mm"):
        scale_from_revolution(p0, p1, 0.0)
    with pytest.raises(ValueError, match="p1_px"):
        scale_from_revolution(p0, p1[0], 80.0)
    with pytest.raises(ValueError, match="pixel positions must have shape"):
        px_to_points_mm(np.zeros((2, 2)), scale)
    with pytest.raises(ValueError, match="mm_per_px"):
        px_to_points_mm(pts, -1.0)


def test_revolution_window_stops_after_one_turn():
    theta = np.linspace(0, 4 * np.pi, 181)
    p0 = np.zeros((181, 2))
    p1 = 100.0 * np.column_stack([np.cos(theta), -np.sin(theta)])
    p1[3] = np.nan  # lost frames are skipped
    idx, turns = revolution_window(p0, p1, revolutions=1.0)
    assert idx[0] == 0 and 3 not in idx and idx[-1] == 90 and turns == pytest.approx(1.0)
    idx, turns = revolution_window(p0[:40], p1[:40], revolutions=1.0)  # a short run: all it has
    assert idx.size == 39 and turns == pytest.approx(39 / 90)


@pytest.mark.parametrize("roll_deg", [0.0, 4.0])
def test_pipeline_recovers_mechanism_mm(roll_deg):
    """Render -> track -> calibrate gives P1, P2 in mm, rotated by -roll (not corrected)."""
    cam = OrthographicCamera(STANDARD_POSE.offset(droll=roll_deg))
    renderer = FrameRenderer(cam, MECH)
    tracker = MarkerTracker()
    kin = kinematics(MECH, np.linspace(0, 2 * np.pi, 36, endpoint=False))
    truth_px = joint_points_px(cam, MECH, kin.p1, kin.p2)
    tracked = np.stack([tracker.track(renderer.render(p)).centroids for p in truth_px])
    scale = scale_from_revolution(tracked[:, 0], tracked[:, 1], 80.0)
    assert scale == pytest.approx(cam.scale_mm_per_px, rel=1e-4)
    mm = px_to_points_mm(tracked, scale).reshape(-1, 2, 2)
    c, s = math.cos(math.radians(-roll_deg)), math.sin(math.radians(-roll_deg))
    rot = np.array([[c, -s], [s, c]])
    expected = np.stack([kin.p1, kin.p2], 1) * 1000.0 @ rot.T
    np.testing.assert_allclose(mm, expected, atol=0.05)
    assert placement_origin_mm(MECH)  # cached placement is reused by the renderer


def test_render_track_figures_reports_figures():
    stats = render_track_figures(n_frames=40, width=1120, height=600)
    assert set(stats) >= {"render_ms", "track_ms", "total_ms", "fps", "rms_px"}
    assert stats["rms_px"] < 0.1 and stats["lost_fraction"] == 0.0
    assert stats["total_ms"] > 0


# ---------------------------------------------------------------------- imaging effects
def test_motion_blur_is_the_average_of_the_exposure():
    renderer = FrameRenderer(CAM, MECH)
    pts = revolution_px(360)[:9]  # 8 degrees of crank travel: a 16 px smear
    sharp = renderer.render(pts[0], copy=True)
    np.testing.assert_array_equal(renderer.render(np.stack([pts[0]] * 5)), sharp)
    blurred = renderer.render(pts, copy=True)
    mean = np.mean([FrameRenderer(CAM, MECH).render_full(p).astype(float) for p in pts], 0)
    assert np.abs(blurred - mean).max() <= 0.5 + 1e-9  # the rounded mean of the 9 frames
    # The chroma-weighted centroid of the smeared marker is the mean of its positions.
    tracker = MarkerTracker(expected_radius_px=renderer.marker_radius_px)
    result = tracker.track(blurred, predicted_px=pts[:, :3].mean(0))
    assert result.all_visible
    np.testing.assert_allclose(result.centroids, pts[:, :3].mean(0), atol=0.05)
    # The next sharp frame restores everything the blurred one touched.
    np.testing.assert_array_equal(renderer.render(pts[0]), sharp)


def test_a_blurred_fiducial_is_a_smooth_smear():
    # The env's instants are about 2 px of marker motion apart: right for a disc's centroid,
    # but a printed fiducial's cells would show as faint copies (up to 23 grey levels off the
    # smear of a continuous exposure). Fiducials are drawn at instants 0.5 px apart instead.
    from vsensor_env.vision.markers import FiducialMarkers

    renderer = FrameRenderer(CAM, MECH, fiducials=FiducialMarkers())
    n = 360 * 16  # 1/16 deg apart
    pts = revolution_px(n)[np.arange(9) * 16]  # 9 instants 1 deg (2 px at P1) apart
    blurred = renderer.render(pts, copy=True).astype(int)
    # The same exposure, [-0.5, 8.5] deg, as 72 instants 1/8 deg apart.
    dense = revolution_px(n)[(np.arange(72) * 2 - 7) % n]
    reference = FrameRenderer(CAM, MECH, fiducials=FiducialMarkers()).render(dense).astype(int)
    assert np.abs(blurred - reference).max() <= 2
    # Colour discs are drawn at the instants given, as before (the test above).


def test_sensor_noise_is_seeded_gaussian():
    def frames(seed):
        r = FrameRenderer(CAM, MECH, read_noise=3.0, noise_rng=np.random.default_rng(seed))
        pts = revolution_px(8)
        return [r.render(p, copy=True) for p in pts[:2]]

    a, b, c = frames(1), frames(1), frames(2)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[0], a[1])
    clean = FrameRenderer(CAM, MECH).render_full(revolution_px(8)[0])
    diff = a[0].astype(float) - clean
    bg = clean == 36  # background grey: far from saturation
    assert abs(diff[bg].mean()) < 0.01 and diff[bg].std() == pytest.approx(3.0, rel=0.02)
    with pytest.raises(ValueError, match="read_noise"):
        FrameRenderer(CAM, MECH, read_noise=-1.0)


def test_env_exposure_lags_by_half_the_exposure_and_pulls_inwards():
    """The measured blur effect (vision.render docstring): at 3 rev/s and e = 1/120 s the crank
    pin's centroid lags by e / 2 and sits r (1 - sinc(w e / 2)) ~ 0.12 px inside its circle."""
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.envs.wrappers import MotionLawFollower
    from vsensor_env.physics.motion import REV_PER_S, ConstantSpeed

    w, e = 3 * REV_PER_S, 1 / 120
    env = FourBarVisionEnv(obs_mode="pixels", exposure_s=e, pixel_noise=1.0)
    follow = MotionLawFollower(env, ConstantSpeed(w))
    follow.reset(seed=0, options={"crank_angle": 0.5})
    info = follow.step_many(40, observations=False)[-1]
    c = info["points_px"][0, 0]
    true, meas = info["points_px"][:, 1] - c, info["measured_px"][:, 1] - c

    def angle(p):
        return np.arctan2(-p[:, 1], p[:, 0])  # v points down

    lag = np.mean(np.angle(np.exp(1j * (angle(true) - angle(meas))))) / w
    assert lag == pytest.approx(e / 2, rel=0.01)
    r = np.hypot(*true.T).mean()
    pull = np.hypot(*meas.T).mean() - r
    assert pull == pytest.approx(r * (math.sin(w * e / 2) / (w * e / 2) - 1), abs=0.02)
    # Same seed, same frames (noise included); an exposure longer than a frame is refused.
    again = MotionLawFollower(FourBarVisionEnv(obs_mode="pixels", exposure_s=e, pixel_noise=1.0),
                              ConstantSpeed(w))  # fmt: skip
    again.reset(seed=0, options={"crank_angle": 0.5})
    np.testing.assert_array_equal(again.step_many(40, observations=False)[-1]["measured_px"],
                                  info["measured_px"])  # fmt: skip
    with pytest.raises(ValueError, match="exposure_s"):
        FourBarVisionEnv(exposure_s=0.02)
