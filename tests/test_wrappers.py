"""Uncertainty wrappers and the motion-law follower: each source has its documented effect."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest

import vsensor_env  # noqa: F401  (registers the envs)
from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.envs.wrappers import (
    CameraPoseUncertainty,
    CentroidNoise,
    CrankLengthError,
    MarkerDropout,
    MeasurementUncertainty,
    MotionLawFollower,
)
from vsensor_env.physics.motion import REV_PER_S, ConstantSpeed, MultiSine, Steps
from vsensor_env.uncertainty.sources import CameraPoseSource, MarkerDropoutSource, dropout_spec
from vsensor_env.uncertainty.specs import Fixed, Gaussian, as_spec
from vsensor_env.uncertainty.tables import TABLE5
from vsensor_env.vision.camera import STANDARD_POSE

OFF = dict(dXc=None, dYc=None, dZc=None, droll=None, dXt=None, dZt=None)
ALL_OFF = dict(OFF, centroid=None, delta_L_mm=None)


def _only(**specs):
    """MeasurementUncertainty with every source off except the given ones."""
    return MeasurementUncertainty(FourBarVisionEnv(), **{**ALL_OFF, **specs})


def _reset(env, seed=5, angle=0.9):
    return env.reset(seed=seed, options={"crank_angle": angle})


@pytest.fixture(scope="module")
def standard():
    """Reset observation of the unwrapped env (Table 1 camera, no noise)."""
    obs, info = _reset(FourBarVisionEnv())
    return info


def test_spec_parsing():
    assert as_spec(2.0) == Gaussian(2.0)
    assert as_spec(None) is None and as_spec("off") is None
    assert as_spec(Fixed(-0.34)) == Fixed(-0.34)
    assert as_spec({"type": "gaussian", "std": 5.0, "mean": 1.0}) == Gaussian(5.0, 1.0)
    for bad in (-1.0, "on", True, math.nan, [1.0]):
        with pytest.raises(ValueError):
            as_spec(bad)
    with pytest.raises(ValueError, match="unknown camera offsets"):
        CameraPoseSource({"dYt": 1.0})
    with pytest.raises(ValueError, match="unknown centroid offsets"):
        CentroidNoise(FourBarVisionEnv(), noise={"du4": 1.0})
    with pytest.raises(ValueError, match="out_of_frame"):
        CameraPoseUncertainty(FourBarVisionEnv(), out_of_frame="clip")


@pytest.mark.parametrize("roll_deg", [4.6, -30.0])
def test_roll_rotates_measured_points(standard, roll_deg):
    _, info = _reset(_only(droll=Fixed(roll_deg)))
    th = math.radians(roll_deg)
    # Camera doc: positive roll turns the camera counter-clockwise, so the image (and the
    # measured vectors) turn clockwise by the roll angle.
    rot = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    expected = (standard["points"].reshape(2, 2) @ rot.T).ravel()
    np.testing.assert_allclose(info["points"], expected, atol=1e-6)
    assert info["camera"]["roll"] == roll_deg
    np.testing.assert_array_equal(info["reactions"], standard["reactions"])


def test_crank_length_error_scales_points(standard):
    _, info = _reset(_only(delta_L_mm=Fixed(0.5)))
    np.testing.assert_allclose(info["points"], standard["points"] * 80.5 / 80.0, rtol=1e-12)
    assert info["uncertainty"]["crank_length_error_mm"] == 0.5
    assert info["mm_per_px"] == pytest.approx(standard["mm_per_px"] * 80.5 / 80.0, rel=1e-12)


def test_centroid_noise_moves_points_by_offsets_times_scale(standard):
    env = _only(centroid=Gaussian(2.0))
    _, info = _reset(env)
    off = info["uncertainty"]["centroid_offsets_px"]
    assert off.shape == (3, 2) and np.all(off != 0)
    rel = (off[1:] - off[0]) * standard["mm_per_px"]
    rel[:, 1] *= -1.0  # v runs down, y up
    np.testing.assert_allclose(info["points"] - standard["points"], rel.ravel(), atol=1e-9)
    np.testing.assert_allclose(info["measured_px"], standard["points_px"] + off, atol=1e-9)
    # a fresh draw every frame
    _, _, _, _, info2 = env.step(np.zeros(1, np.float32))
    assert not np.allclose(info2["uncertainty"]["centroid_offsets_px"], off)


def test_centroid_mapping_sets_single_coordinates(standard):
    _, info = _reset(_only(centroid={"dv2": Fixed(3.0)}))
    expected = np.zeros((3, 2))
    expected[1, 1] = 3.0
    np.testing.assert_array_equal(info["uncertainty"]["centroid_offsets_px"], expected)
    # P1 measured 3 px lower: y1 drops by 3 px * scale, nothing else moves
    delta = info["points"] - standard["points"]
    np.testing.assert_allclose(delta, [0, -3 * standard["mm_per_px"], 0, 0], atol=1e-9)


def test_target_offset_translates_image_not_points(standard):
    # Camera and target moved together: the view stays perpendicular to the plane.
    moved = dict(dXc=Fixed(100.0), dXt=Fixed(100.0), dZc=Fixed(-50.0), dZt=Fixed(-50.0))
    _, info = _reset(_only(**moved))
    s = standard["mm_per_px"]
    shift = np.array([-100.0 / s, -50.0 / s])  # content moves opposite to the target; v down
    np.testing.assert_allclose(
        info["points_px"] - standard["points_px"], np.tile(shift, (3, 1)), atol=1e-6
    )
    np.testing.assert_allclose(info["points"], standard["points"], atol=1e-9)
    # The target alone turns the viewing direction: the plane is foreshortened a little.
    _, tilted = _reset(_only(dXt=Fixed(100.0)))
    assert 1e-3 < np.abs(tilted["points"] - standard["points"]).max() < 1.0


def test_camera_distance_changes_scale_not_points(standard):
    _, info = _reset(_only(dYc=Fixed(1000.0)))  # 1 m closer: the view narrows
    d0 = 15.0 - STANDARD_POSE.Yc
    assert info["mm_per_px"] == pytest.approx(standard["mm_per_px"] * (d0 - 1000.0) / d0)
    np.testing.assert_allclose(info["points"], standard["points"], atol=1e-9)


def _run(env, seed, n=10):
    obs, info = env.reset(seed=seed)
    out, infos = [obs], [info]
    for k in range(n):
        obs, _, _, _, info = env.step(np.array([0.3 * math.sin(k)], np.float32))
        out.append(obs)
        infos.append(info)
    return np.array(out), infos


def test_seeds_reproduce_and_differ():
    a, ia = _run(MeasurementUncertainty(FourBarVisionEnv()), seed=11)
    b, ib = _run(MeasurementUncertainty(FourBarVisionEnv()), seed=11)
    c, ic = _run(MeasurementUncertainty(FourBarVisionEnv()), seed=12)
    np.testing.assert_array_equal(a, b)
    assert ia[0]["uncertainty"]["camera_offset"] == ib[0]["uncertainty"]["camera_offset"]
    assert not np.allclose(a, c)
    assert ia[0]["uncertainty"]["camera_offset"] != ic[0]["uncertainty"]["camera_offset"]


def test_unseeded_reset_continues_the_stream():
    env = MeasurementUncertainty(FourBarVisionEnv())
    first = env.reset(seed=3)[1]["uncertainty"]["camera_offset"]
    second = env.reset()[1]["uncertainty"]["camera_offset"]
    assert first != second
    again = env.reset(seed=3)[1]["uncertainty"]["camera_offset"]
    assert again == first and env.reset()[1]["uncertainty"]["camera_offset"] == second


def test_physics_and_ground_truth_untouched():
    plain, ip = _run(FourBarVisionEnv(), seed=21)
    wrapped, iw = _run(MeasurementUncertainty(FourBarVisionEnv()), seed=21)
    assert not np.allclose(plain, wrapped)  # the measurement did change
    for a, b in zip(ip, iw):
        np.testing.assert_array_equal(a["reactions"], b["reactions"])
        assert a["crank"] == b["crank"]  # same random initial angle: np_random untouched


def test_single_wrappers_stack_to_the_combined_one():
    env = FourBarVisionEnv()
    stacked = CentroidNoise(CrankLengthError(CameraPoseUncertainty(env)))
    a, ia = _run(stacked, seed=8)
    b, ib = _run(MeasurementUncertainty(FourBarVisionEnv()), seed=8)
    np.testing.assert_array_equal(a, b)
    for x, y in zip(ia, ib):
        assert x["uncertainty"]["camera_offset"] == y["uncertainty"]["camera_offset"]
        np.testing.assert_array_equal(x["uncertainty"]["centroid_offsets_px"],
                                      y["uncertainty"]["centroid_offsets_px"])  # fmt: skip


def test_fixing_one_source_keeps_the_others():
    a = MeasurementUncertainty(FourBarVisionEnv()).reset(seed=4)[1]["uncertainty"]
    b = MeasurementUncertainty(FourBarVisionEnv(), delta_L_mm=Fixed(0.1), dXc=Fixed(0.0))
    b = b.reset(seed=4)[1]["uncertainty"]
    assert b["camera_offset"]["dYc"] == a["camera_offset"]["dYc"]
    np.testing.assert_array_equal(a["centroid_offsets_px"], b["centroid_offsets_px"])


def test_table5_is_reproduced_exactly():
    env = MeasurementUncertainty.paper_test(FourBarVisionEnv())
    _, info = env.reset(seed=0)
    unc = info["uncertainty"]
    assert unc["camera_offset"] == {k: TABLE5[k] for k in unc["camera_offset"]}
    assert unc["crank_length_error_mm"] == -0.34 and unc["pose_resamples"] == 0
    expected = STANDARD_POSE.offset(**unc["camera_offset"]).to_dict()
    assert info["camera"] == expected
    assert np.all(info["visible"])
    # another seed: same pose and dL, different centroid noise
    _, info2 = env.reset(seed=1)
    assert info2["camera"] == expected
    assert not np.allclose(unc["centroid_offsets_px"], info2["uncertainty"]["centroid_offsets_px"])


def _first_rejected_seed():
    for seed in range(200):
        env = CameraPoseUncertainty(FourBarVisionEnv())
        if env.reset(seed=seed)[1]["uncertainty"]["pose_resamples"] > 0:
            return seed
    raise AssertionError("no Table 3 pose was rejected in 200 seeds (expected ~20 %)")


def test_out_of_frame_resample_and_keep():
    seed = _first_rejected_seed()
    resampled = CameraPoseUncertainty(FourBarVisionEnv())
    info = resampled.reset(seed=seed)[1]
    assert info["uncertainty"]["pose_in_frame"]
    kept = CameraPoseUncertainty(FourBarVisionEnv(), out_of_frame="keep")
    info_k = kept.reset(seed=seed)[1]
    assert not info_k["uncertainty"]["pose_in_frame"]
    assert info_k["uncertainty"]["pose_resamples"] == 0
    # over a revolution the kept pose loses a marker and the env flags it
    lost = False
    for _ in range(40):
        info_k = kept.step(np.zeros(1, np.float32))[-1]
        px = info_k["points_px"]
        inside = (px[:, 0] >= 0) & (px[:, 0] < 2240) & (px[:, 1] >= 0) & (px[:, 1] < 1200)
        np.testing.assert_array_equal(info_k["visible"], inside)
        lost |= not inside.all()
    assert lost


def test_out_of_frame_errors():
    fixed_out = CameraPoseUncertainty(FourBarVisionEnv(), **{**OFF, "dXt": Fixed(700.0)})
    with pytest.raises(ValueError, match="out_of_frame='keep'"):
        fixed_out.reset(seed=0)
    # out of frame whatever the (tiny) random roll: resampling gives up after max_attempts
    off_centre = {**OFF, "dXc": Fixed(700.0), "dXt": Fixed(700.0), "droll": Gaussian(0.1)}
    huge = CameraPoseUncertainty(FourBarVisionEnv(), **off_centre, max_attempts=3)
    with pytest.raises(ValueError, match="in 3 draws"):
        huge.reset(seed=0)


def test_registered_variant_make_pickle_vec():
    env = gym.make("FourBarVisionPaper-v0")
    assert env.spec.id == "FourBarVisionPaper-v0" and env.spec.max_episode_steps == 1800
    obs, info = env.reset(seed=2)
    assert "camera_offset" in info["uncertainty"]
    clone = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(clone.reset(seed=2)[0], obs)
    plain = gym.make("FourBarVision-v0").reset(seed=2)[1]
    assert plain["camera"] == STANDARD_POSE.to_dict() and "uncertainty" not in plain
    test = gym.make("FourBarVisionPaper-v0", uncertainty="paper_test").reset(seed=0)[1]
    assert test["uncertainty"]["camera_offset"]["dZc"] == 915.1
    with pytest.raises(ValueError, match="uncertainty="):
        gym.make("FourBarVisionPaper-v0", uncertainty="table9")
    envs = gym.make_vec("FourBarVisionPaper-v0", num_envs=2, vectorization_mode="sync")
    obs_v, info_v = envs.reset(seed=[2, 3])
    np.testing.assert_array_equal(obs_v[0], obs)
    assert not np.allclose(obs_v[0], obs_v[1])
    envs.close()


def test_follower_tracks_the_law_and_ignores_actions():
    law = Steps()
    env = MotionLawFollower(gym.make("FourBarVision-v0"), law)
    _, info = env.reset(seed=0)
    assert info["crank"]["speed"] == law.speed(0.0)
    for k in range(1, 200):
        action = np.array([-1.0 if k % 2 else 1.0], np.float32)  # must be ignored
        info = env.step(action)[-1]
        assert info["law_time"] == pytest.approx(k / 60.0)
        # float32 actions quantise the command to ~1e-7 of the 8 pi rad/s range
        assert info["crank"]["speed"] == pytest.approx(law.speed(k / 60.0), abs=1e-5)
    _, info = env.reset(seed=0, options={"time_offset": 3.0})
    assert info["crank"]["speed"] == law.speed(3.0)
    assert env.step(None)[-1]["law_time"] == pytest.approx(3.0 + 1 / 60.0)


def test_follower_checks_the_speed_range():
    with pytest.raises(ValueError, match="outside the env's speed-command range"):
        MotionLawFollower(FourBarVisionEnv(), ConstantSpeed(5.0 * REV_PER_S))
    with pytest.raises(ValueError, match="outside"):
        MotionLawFollower(FourBarVisionEnv(max_crank_speed=2.0 * REV_PER_S), MultiSine.random(0))
    MotionLawFollower(FourBarVisionEnv(max_crank_speed=3.0 * REV_PER_S), MultiSine.random(0))
    with pytest.raises(ValueError, match="speed-controlled"):
        MotionLawFollower(FourBarVisionEnv(control="torque"), Steps())


def test_pixels_mode_pose_and_centroid_noise():
    base = FourBarVisionEnv(obs_mode="pixels")
    frame0, info0 = _reset(base)
    env = MeasurementUncertainty(FourBarVisionEnv(obs_mode="pixels"),
                                 **{**ALL_OFF, "dXt": Fixed(60.0)})  # fmt: skip
    frame1, info1 = _reset(env)
    assert not np.array_equal(frame0, frame1)  # the pose moved the rendered image
    # tracked centroids follow the true ones (about 60 mm / 0.68 mm/px = 88 px to the left)
    np.testing.assert_allclose(info1["measured_px"], info1["points_px"], atol=0.1)
    noisy = MeasurementUncertainty(FourBarVisionEnv(obs_mode="pixels"),
                                   **{**ALL_OFF, "centroid": Fixed(1.5)})  # fmt: skip
    frame2, info2 = _reset(noisy)
    np.testing.assert_array_equal(frame2, frame0)  # noise is on the centroids, not the image
    np.testing.assert_allclose(info2["measured_px"], info0["measured_px"] + 1.5, atol=1e-9)


# ----------------------------------------------------------------------------- dropouts
def test_dropout_bursts_follow_the_burst_model():
    src = MarkerDropoutSource(rate_hz=2.0, mean_duration_s=0.1, markers=(1, 2))
    src.bind(60.0)
    src.seed(7)
    lost = src.draw(60 * 600)  # 10 minutes of frames
    assert not lost[:, 0].any() and lost.sum(axis=1).max() == 1  # one marker at a time
    any_lost = lost.any(axis=1)
    edges = np.diff(np.r_[0, any_lost.astype(int), 0])
    lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    # Renewal: bursts of mean 6 frames (geometric), then a gap with a start chance p = 1/30
    # per frame (mean 29 frames). A burst starting right after one (chance p) merges with it.
    p = 2.0 / 60.0
    assert lengths.mean() == pytest.approx(6.0 / (1 - p), rel=0.1)
    assert any_lost.mean() == pytest.approx(6.0 / 35.0, rel=0.1)
    assert lengths.size == pytest.approx(lost.shape[0] * (1 - p) / 35.0, rel=0.1)
    # n single draws give the same flags as one draw of n; reseeding restarts the stream.
    src.seed(7)
    one = np.array([src.draw(1)[0] for _ in range(500)])
    np.testing.assert_array_equal(one, lost[:500])


def test_dropout_hides_markers_and_keeps_the_other_streams():
    spec = {"rate_hz": 3.0, "mean_duration_s": 0.2}
    plain = MotionLawFollower(MeasurementUncertainty.paper_test(FourBarVisionEnv()), Steps())
    drops = MotionLawFollower(
        MeasurementUncertainty.paper_test(FourBarVisionEnv(), dropout=spec), Steps()
    )
    wrapped = MotionLawFollower(MarkerDropout(FourBarVisionEnv(), **spec), Steps())
    for env in (plain, drops, wrapped):
        env.reset(seed=3, options={"crank_angle": 0.2})
    a = plain.step_many(600)[-1]
    b = drops.step_many(600)[-1]
    c = wrapped.step_many(600)[-1]
    lost = b["uncertainty"]["lost_markers"]
    np.testing.assert_array_equal(lost, c["uncertainty"]["lost_markers"])  # same stream alone
    assert 0.05 < lost.any(axis=1).mean() < 0.6
    np.testing.assert_array_equal(b["visible"], ~lost)
    np.testing.assert_array_equal(
        a["uncertainty"]["centroid_offsets_px"], b["uncertainty"]["centroid_offsets_px"]
    )
    # P1 (P2) lost: x1, y1 (x2, y2) are NaN. A lost P0 is held at its last measured position
    # (a fixed pivot), so it hides nothing once it has been seen.
    never = np.arange(len(lost)) < np.argmax(~lost[:, 0])
    hidden1 = lost[:, 1] | never
    hidden2 = lost[:, 2] | never
    np.testing.assert_array_equal(np.isnan(b["points"][:, 0]), hidden1)
    np.testing.assert_array_equal(np.isnan(b["points"][:, 2]), hidden2)
    ok = ~lost.any(axis=1)
    np.testing.assert_array_equal(a["points"][ok], b["points"][ok])
    held = lost[:, 0] & ~lost[:, 1] & ~lost[:, 2] & ~never
    assert held.sum() > 5
    # Referenced to the mean of P0's measured positions: off by one frame's P0 noise (2 px).
    assert np.abs(b["points"][held] - a["points"][held]).max() < 12.0
    np.testing.assert_array_equal(a["reactions"], b["reactions"])


def test_dropout_specs_are_checked():
    assert dropout_spec(None) is None and dropout_spec("off") is None
    assert dropout_spec({"type": "off"}) is None
    spec = dropout_spec({"rate_hz": 1, "mean_duration_s": 0.5})
    assert spec == {"type": "bursts", "rate_hz": 1.0, "mean_duration_s": 0.5, "markers": [0, 1, 2]}
    for bad, match in (
        ({"rate_hz": 1.0}, "mean_duration_s"),
        ({"rate_hz": -1.0, "mean_duration_s": 0.1}, "rate_hz"),
        ({"rate_hz": 1.0, "mean_duration_s": 0.0}, "mean_duration_s"),
        ({"rate_hz": 1.0, "mean_duration_s": 0.1, "markers": [3]}, "markers"),
        ({"rate_hz": 1.0, "mean_duration_s": 0.1, "spam": 1}, "allowed"),
        (3.0, "mapping"),
    ):
        with pytest.raises(ValueError, match=match):
            dropout_spec(bad)
    with pytest.raises(ValueError, match="bool"):
        FourBarVisionEnv().set_lost_markers([1, 0, 0])


def test_camera_pose_keys_not_given_are_off_like_centroid_noise():
    """The README's Table 5 camera: the two given deviations and nothing else (dZc was drawn
    from Table 3, +1537 mm in one run); no keys at all: Table 3, as CentroidNoise()."""
    env = CameraPoseUncertainty(FourBarVisionEnv(), droll=Fixed(4.6), dXc=Fixed(-809.8))
    _, info = env.reset(seed=1)
    got = info["uncertainty"]["camera_offset"]
    assert got == {"dXc": -809.8, "dYc": 0.0, "dZc": 0.0, "droll": 4.6, "dXt": 0.0, "dZt": 0.0}
    _, info = CameraPoseUncertainty(FourBarVisionEnv()).reset(seed=1)
    assert all(v != 0.0 for v in info["uncertainty"]["camera_offset"].values())
    _, info = CentroidNoise(FourBarVisionEnv(), noise={"du1": Fixed(1.0)}).reset(seed=1)
    assert np.count_nonzero(info["uncertainty"]["centroid_offsets_px"]) == 1
