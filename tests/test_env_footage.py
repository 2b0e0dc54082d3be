"""The env's pixels mode with an imaging model tracks its frames as ``vsensor track`` tracks real
footage (the footage tracker of :func:`~vsensor_env.vision.camera_tracking.camera_tracker`,
its per-marker confidence in ``info["confidence"]``); an ideal render keeps the plain HSV
tracker, exact on a flat background."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.vision.tracking import MarkerTracker

SIZE = {"width": 560, "height": 300}
#: A real photograph behind the linkage, and a red object (P0's colour) in the scene.
PHOTO = "background=coffee,distractors=1"


def _rollout(imaging, *, seed=0, steps=89, obs_mode="pixels", env=None):
    env = env or FourBarVisionEnv(obs_mode=obs_mode, imaging=imaging, **SIZE)
    obs, info = env.reset(seed=seed)
    frames, infos = [obs], [info]
    for k in range(steps):
        obs, _, _, _, info = env.step(np.array([0.3 * np.sin(0.1 * k)]))
        frames.append(obs)
        infos.append(info)
    return env, frames, infos


def _stack(infos, key):
    return np.array([i[key] for i in infos])


@pytest.mark.parametrize("spec", [PHOTO, "distractors=1"])
def test_pixels_mode_tracks_footage_where_the_hsv_tracker_fails(spec):
    env, frames, infos = _rollout(spec)
    visible = _stack(infos, "visible")
    assert visible.all(axis=1).mean() >= 0.99
    err = _stack(infos, "measured_px") - _stack(infos, "points_px")
    assert np.abs(err[visible]).max() < 0.3  # px, against the env's true projection
    # The points in mm are the ideal ones (the points mode's, same seed and actions) to the
    # tracking error.
    _, ideal, _ = _rollout(None, obs_mode="points")
    assert np.abs(_stack(infos, "points") - np.array(ideal)).max() < 0.3 * env.mm_per_px
    assert _stack(infos, "confidence").min() > 0.9
    # The plain HSV tracker on the same frames loses P0 (the photo's reds), or takes the red
    # object for it.
    hsv = MarkerTracker(expected_radius_px=env.unwrapped._renderer.marker_radius_px)
    results = [hsv.track(f) for f in frames]
    p0_err = np.array(
        [np.hypot(*(r.centroids[0] - i["points_px"][0])) for r, i in zip(results, infos)]
    )
    assert np.nan_to_num(p0_err, nan=np.inf).min() > 20.0  # never within 20 px of P0


def test_the_footage_trackers_confidence_is_in_info_and_seeded_resets_repeat():
    spec = f"{PHOTO},occlusion_marker=P1,occlusion_start_s=0.5,occlusion_s=0.4"
    env, frames, infos = _rollout(spec)
    conf, visible = _stack(infos, "confidence"), _stack(infos, "visible")
    hidden = (_stack(infos, "time") >= 0.5) & (_stack(infos, "time") < 0.9)
    assert not visible[hidden, 1].any() and (conf[hidden, 1] == 0.0).all()
    assert visible[~hidden].all() and conf[~hidden].min() > 0.9
    # Same seed, same frames and measurements: another env, and the same env reset again
    # (the tracker forgets what it learnt).
    for again in (_rollout(spec), _rollout(spec, env=env)):
        np.testing.assert_array_equal(np.array(again[1]), np.array(frames))
        for key in ("points", "measured_px", "confidence"):
            np.testing.assert_array_equal(_stack(again[2], key), _stack(infos, key))
    # step_many measures as n steps do.
    env.reset(seed=0)
    obs, _, _, _, info = env.step_many(np.array([[0.3 * np.sin(0.1 * k)] for k in range(89)]))
    np.testing.assert_array_equal(obs, np.array(frames[1:]))
    np.testing.assert_array_equal(info["confidence"], conf[1:])
    np.testing.assert_array_equal(info["points"], _stack(infos[1:], "points"))


def test_an_ideal_render_reports_full_confidence_where_a_marker_is_seen():
    _, _, infos = _rollout(None, steps=5)
    np.testing.assert_array_equal(_stack(infos, "confidence"), _stack(infos, "visible"))
    _, _, points = _rollout(None, steps=1, obs_mode="points")
    assert "confidence" not in points[0]  # no tracker in points mode


@pytest.mark.parametrize("other", [["--vector-only"], ["--backend", "torch"]])
def test_perf_env_refuses_two_reports_at_once(other, capsys):
    # --imaging, --vector-only and --backend torch are separate reports: given two, one of
    # them would be skipped without a word.
    from vsensor_env.benchmarks.env import main

    with pytest.raises(SystemExit) as exc:
        main(["--imaging", "phone", "--frames", "2", *other])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--imaging" in err and other[0] in err and "give one of them" in err
