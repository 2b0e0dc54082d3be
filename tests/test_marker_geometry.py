"""The marker-geometry check: an oblique Table 3 camera passes (its crank circle is an
ellipse), every swapped colour order and a linkage 5 % wrong are refused with the fix named."""

from __future__ import annotations

from dataclasses import replace
from itertools import permutations

import numpy as np
import pytest

from vsensor_env.apps.video import (
    MarkerGeometryError,
    check_marker_geometry,
    render_video,
    track_video,
)
from vsensor_env.measurement.marker_geometry import fit_ellipse, geometry_problem
from vsensor_env.physics.mechanism import FourBarMechanism

MECH = FourBarMechanism()
COLORS = ("red", "green", "blue")


@pytest.fixture(scope="module")
def oblique(tmp_path_factory):
    """Table 3 camera of seed 7: |P1 - P0| varies by about a third in the image."""
    out = tmp_path_factory.mktemp("geometry") / "seed7.mp4"
    return render_video(out, 2.5, width=1120, height=600, uncertainty="paper", seed=7)


def test_fit_ellipse_recovers_an_ellipse_and_the_noise():
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2 * np.pi, 400)
    rot = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    pts = np.column_stack([120 * np.cos(t), 80 * np.sin(t)]) @ rot.T + [3.0, -2.0]
    normal = pts - [3.0, -2.0]
    ellipse = fit_ellipse(pts + rng.normal(0, 0.1, pts.shape))
    np.testing.assert_allclose(ellipse.centre, [3.0, -2.0], atol=0.05)
    assert ellipse.mean_radius == pytest.approx(100.0, rel=1e-3)
    assert 0.05 < ellipse.residual_px < 0.12  # the radial part of 0.1 px noise per axis
    circle = normal @ ellipse.circle_map(80.0).T
    np.testing.assert_allclose(np.linalg.norm(circle, axis=1), 80.0, rtol=1e-3)
    assert fit_ellipse(pts[:5]) is None  # too few points to fit


@pytest.fixture(scope="module")
def tracked(oblique):
    return track_video(oblique.video, "multibody", check_geometry=False).points_px


def test_an_oblique_table3_camera_passes_and_every_swap_is_refused(oblique, tracked):
    report = track_video(oblique.video, "multibody-cal")
    assert np.isfinite(report.forces).any() and report.visible.mean() > 0.99
    lengths = {"crank_length_mm": 80.0, "coupler_length_mm": 300.0, "linkage": MECH}
    for order in permutations(range(3)):
        problem = geometry_problem(tracked[:, list(order)], **lengths)
        assert (problem is None) == (order == (0, 1, 2)), (order, problem)
    # P1 and P2 swapped, tracked as a user would: P2's arc is centred on B, not on P0.
    with pytest.raises(MarkerGeometryError, match="does not circle P0.*red,green,blue"):
        track_video(oblique.video, "multibody", marker_colors="red,blue,green")


@pytest.mark.parametrize("crank_mm", [70.0, 76.0, 84.0])
def test_a_linkage_5_percent_wrong_is_refused_with_the_fix(tracked, crank_mm):
    """The video shows an 80 mm crank; a machine (or sensor) for another crank is refused."""
    wrong = replace(MECH, crank_length=crank_mm / 1000.0)
    with pytest.raises(MarkerGeometryError, match="--machine, or --crank-length-mm"):
        check_marker_geometry(tracked, crank_length_mm=crank_mm, coupler_length_mm=300.0,
                              linkage=wrong)  # fmt: skip


def test_a_wrong_crank_length_is_refused_by_track(oblique):
    with pytest.raises(MarkerGeometryError, match="marker P2 is .* off by -8"):
        track_video(oblique.video, "multibody", crank_length_mm=73.0)


def test_the_right_linkage_passes_with_noisy_points(tracked):
    px = tracked + np.random.default_rng(1).normal(0, 0.5, tracked.shape)
    assert geometry_problem(px, crank_length_mm=80.0, coupler_length_mm=300.0, linkage=MECH) is None
