"""Camera model checks against hand-computed projections (paper section 2.2, Table 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import (
    MECHANISM_PLANE_Y_MM,
    STANDARD_POSE,
    CameraPose,
    OrthographicCamera,
    PinholeCamera,
    joint_points_px,
    markers_visible,
    mechanism_to_world,
    placement_origin_mm,
    swept_bounds_m,
    world_to_mechanism,
)

TARGET = np.array([45.55, 15.0, 80.14])
# d = 15 + 3041.43 mm; visible width 2 d tan(14 deg) over 2240 px.
D_STD = 3056.43
SCALE_STD = 2.0 * D_STD * math.tan(math.radians(14.0)) / 2240.0


def test_standard_pose_is_table_1():
    assert STANDARD_POSE.to_dict() == {
        "Xc": 45.55, "Yc": -3041.43, "Zc": 80.14, "roll": 0.0,
        "Xt": 45.55, "Yt": 15.0, "Zt": 80.14,
    }  # fmt: skip
    assert CameraPose.from_dict(STANDARD_POSE.to_dict()) == STANDARD_POSE


def test_offset_moves_only_the_paper_parameters():
    pose = STANDARD_POSE.offset(dXc=1, dYc=2, dZc=3, droll=4, dXt=5, dZt=6)
    assert pose.to_dict() == pytest.approx(
        {
            "Xc": 46.55,
            "Yc": -3039.43,
            "Zc": 83.14,
            "roll": 4.0,
            "Xt": 50.55,
            "Yt": 15.0,
            "Zt": 86.14,
        }  # fmt: skip
    )


def test_visible_width_and_scale():
    cam = OrthographicCamera()
    assert cam.distance_mm == pytest.approx(D_STD)
    assert cam.visible_width_mm == pytest.approx(1524.107, abs=1e-3)
    assert cam.scale_mm_per_px == pytest.approx(SCALE_STD)
    assert cam.scale_mm_per_px == pytest.approx(0.6804, abs=1e-4)
    assert cam.visible_height_mm == pytest.approx(1200 * SCALE_STD)
    # Twice as far: twice as wide, even though the projection is orthographic.
    far = cam.with_pose(STANDARD_POSE.offset(dYc=-D_STD))
    assert far.visible_width_mm == pytest.approx(2 * cam.visible_width_mm)


def test_standard_projection_by_hand():
    cam = OrthographicCamera()
    u0, v0 = 1120.0, 600.0
    np.testing.assert_allclose(cam.project(TARGET), [u0, v0], atol=1e-9)
    pts = TARGET + np.array([[100.0, 0, 0], [0, 0, 100.0], [-30.0, 0, -40.0], [0, 500.0, 0]])
    expected = [
        [u0 + 100 / SCALE_STD, v0],  # +X is image right
        [u0, v0 - 100 / SCALE_STD],  # +Z is image up: v decreases
        [u0 - 30 / SCALE_STD, v0 + 40 / SCALE_STD],
        [u0, v0],  # depth does not matter in an orthographic view
    ]
    np.testing.assert_allclose(cam.project(pts), expected, atol=1e-9)
    # Leading shapes are kept.
    assert cam.project(np.zeros((2, 5, 3))).shape == (2, 5, 2)


def test_roll_sign_convention():
    # +90 deg: camera turned counter-clockwise, image content turned clockwise.
    cam = OrthographicCamera(STANDARD_POSE.offset(droll=90.0))
    k = 100 / SCALE_STD
    np.testing.assert_allclose(cam.project(TARGET + [100.0, 0, 0]), [1120, 600 + k], atol=1e-9)
    np.testing.assert_allclose(cam.project(TARGET + [0, 0, 100.0]), [1120 + k, 600], atol=1e-9)
    cam30 = OrthographicCamera(STANDARD_POSE.offset(droll=30.0))
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    np.testing.assert_allclose(
        cam30.project(TARGET + [100.0, 0, 0]), [1120 + k * c, 600 + k * s], atol=1e-9
    )


def test_camera_and_target_translation():
    cam = OrthographicCamera(STANDARD_POSE.offset(dXc=50.0, dXt=50.0))
    np.testing.assert_allclose(cam.project(TARGET), [1120 - 50 / SCALE_STD, 600], atol=1e-9)
    cam = OrthographicCamera(STANDARD_POSE.offset(dZc=-20.0, dZt=-20.0))
    np.testing.assert_allclose(cam.project(TARGET), [1120, 600 - 20 / SCALE_STD], atol=1e-9)
    # Moving the target alone tilts the view: the target still maps to the centre.
    cam = OrthographicCamera(STANDARD_POSE.offset(dXt=200.0, dZt=-100.0))
    np.testing.assert_allclose(cam.project(TARGET + [200.0, 0, -100.0]), [1120, 600], atol=1e-9)


def test_tilted_view_by_hand():
    # Camera 45 deg to the side: forward = (1, 1, 0)/sqrt2, right = (1, -1, 0)/sqrt2, up = +Z.
    pose = CameraPose(Xc=-1000, Yc=-1000, Zc=0, roll=0, Xt=0, Yt=0, Zt=0)
    cam = OrthographicCamera(pose)
    np.testing.assert_allclose(cam.right, [2**-0.5, -(2**-0.5), 0], atol=1e-12)
    np.testing.assert_allclose(cam.up, [0, 0, 1], atol=1e-12)
    scale = 2 * 1000 * math.sqrt(2) * math.tan(math.radians(14)) / 2240
    # (100, 0, 0) lies 100/sqrt2 mm right of the target on the image plane.
    np.testing.assert_allclose(
        cam.project([100.0, 0, 0]), [1120 + 100 / math.sqrt(2) / scale, 600], atol=1e-9
    )
    # A point on the viewing line projects to the centre.
    np.testing.assert_allclose(cam.project([500.0, 500.0, 0]), [1120, 600], atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("kind", ["ortho", "pinhole"])
def test_unproject_round_trip_in_plane(seed, kind):
    rng = np.random.default_rng(seed)
    # Table 3 deviations: camera 1000 mm, roll 5 deg, target 200 mm.
    pose = STANDARD_POSE.offset(
        *rng.normal(0, 1000, 3), droll=rng.normal(0, 5), dXt=rng.normal(0, 200),
        dZt=rng.normal(0, 200),
    )  # fmt: skip
    cam = OrthographicCamera(pose) if kind == "ortho" else PinholeCamera(pose)
    pts = np.column_stack(
        [rng.uniform(-300, 400, 50), np.full(50, MECHANISM_PLANE_Y_MM), rng.uniform(-200, 300, 50)]
    )
    px = cam.project(pts)
    np.testing.assert_allclose(cam.unproject_to_plane(px, MECHANISM_PLANE_Y_MM), pts, atol=1e-6)
    # And pixels -> plane -> pixels.
    some_px = rng.uniform(0, [2240, 1200], (20, 2))
    back = cam.project(cam.unproject_to_plane(some_px))
    np.testing.assert_allclose(back, some_px, atol=1e-6)


def test_pixel_scaled_keeps_the_field_of_view():
    cam = OrthographicCamera()
    small = cam.pixel_scaled(560, 300)
    assert small.visible_width_mm == pytest.approx(cam.visible_width_mm)
    assert small.scale_mm_per_px == pytest.approx(4 * cam.scale_mm_per_px)
    p = TARGET + [123.0, 0, -45.0]
    np.testing.assert_allclose(small.project(p), cam.project(p) / 4, atol=1e-9)
    pin = PinholeCamera()
    np.testing.assert_allclose(pin.pixel_scaled(560, 300).project(p), pin.project(p) / 4)


def test_pinhole_by_hand():
    cam = PinholeCamera(focal_px=5000.0)
    # 100 mm at the target depth D_STD: 5000 * 100 / D_STD px.
    np.testing.assert_allclose(
        cam.project(TARGET + [100.0, 0, 0]), [1120 + 5000 * 100 / D_STD, 600], atol=1e-9
    )
    # Twice the depth, half the offset.
    np.testing.assert_allclose(
        cam.project(TARGET + [100.0, D_STD, 0]), [1120 + 2500 * 100 / D_STD, 600], atol=1e-9
    )
    assert np.isnan(cam.project(STANDARD_POSE.camera_mm - [0, 10, 0])).all()
    # The default focal length reproduces the orthographic scale at the target.
    assert PinholeCamera().scale_mm_per_px == pytest.approx(SCALE_STD)
    assert PinholeCamera(focal_mm=8.0, pixel_pitch_mm=0.002).focal_px == pytest.approx(4000)


def test_markers_visible_margin():
    cam = OrthographicCamera()
    pts = np.array([[0, 0], [10, 10], [2229.9, 1189.9], [2230, 600], [np.nan, 5], [-1, 5]])
    np.testing.assert_array_equal(
        markers_visible(cam, pts, margin_px=10), [False, True, True, False, False, False]
    )
    np.testing.assert_array_equal(markers_visible(cam, pts[:3], margin_px=0), [True, True, True])


def test_mechanism_placement_centres_the_swept_area():
    mech = FourBarMechanism()
    xmin, xmax, ymin, ymax = swept_bounds_m(mech)
    assert (xmin, xmax, ymin) == pytest.approx((-0.08, 0.30, -0.08))
    x0, z0 = placement_origin_mm(mech)
    assert x0 + 500 * (xmin + xmax) == pytest.approx(STANDARD_POSE.Xt)
    assert z0 + 500 * (ymin + ymax) == pytest.approx(STANDARD_POSE.Zt)
    theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    kin = kinematics(mech, theta)
    world = mechanism_to_world(kin.p2, mech)
    assert np.all(world[:, 1] == MECHANISM_PLANE_Y_MM)
    mid_x = (min(world[:, 0].min(), x0 - 80) + max(world[:, 0].max(), x0 + 300)) / 2
    assert mid_x == pytest.approx(STANDARD_POSE.Xt, abs=1e-6)
    np.testing.assert_allclose(world_to_mechanism(world, mech), kin.p2, atol=1e-12)
    np.testing.assert_allclose(mechanism_to_world([0.0, 0.0], mech), [x0, 15.0, z0])
    # The whole default linkage is in the standard frame with a wide margin.
    px = joint_points_px(OrthographicCamera(), mech, kin.p1, kin.p2)
    assert px.shape == (720, 4, 2)
    assert markers_visible(OrthographicCamera(), px, margin_px=200).all()
    np.testing.assert_allclose(px[:, 0], np.broadcast_to(px[0, 0], (720, 2)))


def test_explicit_origin():
    mech = FourBarMechanism()
    world = mechanism_to_world([[0.1, 0.2]], mech, origin_mm=(10.0, 20.0))
    np.testing.assert_allclose(world, [[110.0, 15.0, 220.0]])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: OrthographicCamera(afov_deg=0), "afov_deg"),
        (lambda: OrthographicCamera(afov_deg=180), "afov_deg"),
        (lambda: OrthographicCamera(width=0), "width"),
        (lambda: OrthographicCamera(height=12.5), "height"),
        (lambda: CameraPose(1, 2, 3, float("nan"), 4, 5, 6), "roll"),
        (lambda: CameraPose("x", 2, 3, 0, 4, 5, 6), "Xc"),
        (lambda: OrthographicCamera(CameraPose(0, 0, 1000, 0, 0, 0, 0)), "Z axis"),
        (lambda: OrthographicCamera(CameraPose(1, 2, 3, 0, 1, 2, 3)), "coincides"),
        (lambda: OrthographicCamera().project([1.0, 2.0]), r"shape \(3,\)"),
        (lambda: OrthographicCamera().unproject_to_plane([[1.0, 2.0, 3.0]]), "points_px"),
        (lambda: markers_visible(OrthographicCamera(), [[1.0, 2.0]], margin_px=-1), "margin_px"),
        (lambda: PinholeCamera(focal_px=-5), "focal"),
        (lambda: PinholeCamera(focal_mm=8.0), "pixel_pitch_mm"),
        (lambda: CameraPose.from_dict({"Xc": 1}), "missing"),
    ],
)
def test_bad_inputs_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_view_parallel_to_plane_cannot_unproject():
    cam = OrthographicCamera(CameraPose(-1000, 15, 0, 0, 0, 15, 0))
    with pytest.raises(ValueError, match="parallel"):
        cam.unproject_to_plane([[1000.0, 600.0]])
