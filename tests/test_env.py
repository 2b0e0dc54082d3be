"""FourBarVision-v0 behaves like a first-class Gymnasium environment."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import vsensor_env  # noqa: F401  (registers the env)
from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.physics.dynamics import inverse_dynamics, kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S


def _rollout(env, n=20, seed=3, action=0.2):
    obs, info = env.reset(seed=seed)
    out = [obs]
    infos = [info]
    for k in range(n):
        obs, _, _, _, info = env.step(np.array([action * np.sin(k)], np.float32))
        out.append(obs)
        infos.append(info)
    return np.array(out), infos


def test_make_both_ids_and_spaces():
    for env_id in ("FourBarVision-v0", "vsensor_env:FourBarVision-v0"):
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        assert obs.shape == (4,) and obs.dtype == np.float32
        assert env.observation_space.contains(obs)
        assert env.spec.max_episode_steps == 1800
        assert env.unwrapped.metadata["render_fps"] == 60
        env.close()


def test_render_fps_follows_frame_rate():
    env = FourBarVisionEnv(frame_rate=30.0)
    assert env.metadata["render_fps"] == 30
    assert FourBarVisionEnv.metadata["render_fps"] == 60  # class default untouched


def test_points_are_the_joints_in_mm_at_the_standard_camera():
    env = gym.make("FourBarVision-v0")
    obs, info = env.reset(seed=1, options={"crank_angle": 0.7})
    kin = kinematics(env.unwrapped.mechanism, info["crank"]["angle"])
    expected = 1000.0 * np.concatenate([kin.p1, kin.p2])
    # The standard camera looks perpendicular to the plane, so calibration is exact.
    np.testing.assert_allclose(obs, expected, atol=2e-3)
    assert np.all(info["visible"])
    assert info["mm_per_px"] == pytest.approx(0.68, abs=0.01)


def test_info_reactions_match_closed_form_at_crank_state():
    env = gym.make("FourBarVision-v0")
    _, infos = _rollout(env, n=60)
    mech = env.unwrapped.mechanism
    for info in infos[1:]:
        c = info["crank"]
        ref = inverse_dynamics(mech, c["angle"], c["speed"], c["acceleration"]).reactions
        scale = np.abs(ref).max() + 1.0
        assert np.max(np.abs(info["reactions"] - ref)) < 2e-3 * scale
        assert info["reactions"].shape == (4,)
        assert set(info["camera"]) == {"Xc", "Yc", "Zc", "roll", "Xt", "Yt", "Zt"}
        assert info["points_px"].shape == (3, 2)


def test_speed_action_maps_to_documented_range():
    env = FourBarVisionEnv()
    env.reset(seed=0)
    for action, expected in ((-1.0, 0.0), (1.0, 4 * REV_PER_S), (0.0, 2 * REV_PER_S)):
        _, _, _, _, info = env.step(np.array([action], np.float32))
        assert info["crank"]["speed"] == pytest.approx(expected)
    np.testing.assert_allclose(env.action_for_speed(3 * REV_PER_S), [0.5])


def test_out_of_bounds_action_acts_like_clipped():
    a, _ = _rollout(gym.make("FourBarVision-v0"), action=5.0)
    b, _ = _rollout(gym.make("FourBarVision-v0"), action=1.0)
    np.testing.assert_array_equal(a[1:2], b[1:2])
    env = FourBarVisionEnv()
    env.reset(seed=0)
    ref = FourBarVisionEnv()
    ref.reset(seed=0)
    o1 = env.step(np.array([7.0], np.float32))[0]
    o2 = ref.step(np.array([1.0], np.float32))[0]
    np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad):
    env = FourBarVisionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad], np.float32))


def test_wrong_action_shape_raises():
    env = FourBarVisionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="1 element"):
        env.step(np.zeros(2, np.float32))


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        FourBarVisionEnv().step(np.zeros(1, np.float32))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obs_mode": "video"}, "obs_mode"),
        ({"control": "position"}, "control"),
        ({"render_mode": "human"}, "render_mode"),
        ({"width": 0}, "width"),
        ({"frame_rate": -1.0}, "frame_rate"),
        ({"min_crank_speed": 5.0, "max_crank_speed": 1.0}, "min_crank_speed"),
        ({"lost_marker": "zero"}, "lost_marker"),
        ({"camera_pose": {"Xq": 1.0}}, "unknown keys"),
        ({"mechanism": 3}, "mechanism"),
        ({"mechanism": {"crank_lenght": 0.07}}, "crank_lenght"),
        # The substep stability limit: the speeds and torques a frame rate can resolve.
        ({"frame_rate": 1e-3}, r"max_crank_speed=25.13 rad/s .* frame_rate >= 12.57 Hz"),
        ({"frame_rate": 10.0}, r"frame_rate >= 12.57 Hz or substeps >= 26"),
        ({"initial_crank_speed": 1e4}, "initial_crank_speed"),
        ({"control": "torque", "max_torque": 1e9}, r"max_torque=1e\+09 N m can change"),
        ({"control": "torque", "frame_rate": 1e-3}, "max_torque=3 N m"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourBarVisionEnv(**kwargs)


def test_bad_reset_option():
    with pytest.raises(ValueError, match="reset options"):
        FourBarVisionEnv().reset(seed=0, options={"angle": 1.0})


def test_deterministic_under_seed_and_differs_across_seeds():
    a, ia = _rollout(gym.make("FourBarVision-v0"), seed=11)
    b, ib = _rollout(gym.make("FourBarVision-v0"), seed=11)
    c, _ = _rollout(gym.make("FourBarVision-v0"), seed=12)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(
        np.array([i["reactions"] for i in ia]), np.array([i["reactions"] for i in ib])
    )
    assert not np.array_equal(a, c)


def test_torque_control_runs_and_reports_applied_torque():
    env = gym.make("FourBarVision-v0", control="torque")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5], np.float32))
    assert info["motor_torque"] == pytest.approx(1.5)
    mech = env.unwrapped.mechanism
    c = info["crank"]
    ref = inverse_dynamics(mech, c["angle"], c["speed"], c["acceleration"])
    assert float(ref.torque) == pytest.approx(1.5, abs=0.05)


def test_mechanism_and_world_mapping_exposed():
    mech = FourBarMechanism(crank_length=0.07)
    env = gym.make("FourBarVision-v0", mechanism=mech.to_dict())
    assert env.unwrapped.mechanism == mech
    world = env.unwrapped.mechanism_to_world(np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]))
    assert world.shape == (3, 3)
    np.testing.assert_allclose(world[1] - world[0], [100.0, 0.0, 0.0])
    np.testing.assert_allclose(world[2] - world[0], [0.0, 0.0, 100.0])
    px = env.unwrapped.camera.project(world)
    assert px.shape == (3, 2)


def test_reward_is_speed_tracking():
    env = FourBarVisionEnv(target_speed=2 * REV_PER_S)
    env.reset(seed=0)
    _, reward, terminated, truncated, _ = env.step(env.action_for_speed(2 * REV_PER_S))
    assert reward == pytest.approx(0.0, abs=1e-12)
    _, reward, _, _, _ = env.step(env.action_for_speed(3 * REV_PER_S))
    assert reward == pytest.approx(-1.0)
    assert not terminated and not truncated


def test_time_limit_truncates():
    env = gym.make("FourBarVision-v0", max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(4):
        assert not env.step(np.zeros(1, np.float32))[3]
    assert env.step(np.zeros(1, np.float32))[3]


def test_gymnasium_and_sb3_checkers_pass_without_warnings():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for control in ("speed", "torque"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(gym.make("FourBarVision-v0", control=control).unwrapped)
            sb3_check_env(FourBarVisionEnv(control=control), warn=True)


@pytest.mark.parametrize(
    "make",
    [
        lambda: FourBarVisionEnv(),
        lambda: FourBarVisionEnv(control="torque"),
        lambda: FourBarVisionEnv(obs_mode="dict", width=560, height=300, lost_marker="hold"),
        lambda: gym.make("FourBarVisionPaper-v0"),  # wrappers with their own generators
    ],
)
def test_a_copy_made_mid_episode_resumes_exactly(make):
    import copy

    env = make()
    env.reset(seed=4)
    actions = np.random.default_rng(0).uniform(-0.4, 0.4, (60, 1)).astype(np.float32)
    for a in actions[:20]:
        env.step(a)
    for start, duplicate in ((20, lambda e: pickle.loads(pickle.dumps(e))), (40, copy.deepcopy)):
        clone = duplicate(env)
        for a in actions[start : start + 20]:
            obs, reward, _, _, info = env.step(a)
            obs2, reward2, _, _, info2 = clone.step(a)
            if isinstance(obs, dict):
                np.testing.assert_array_equal(obs["pixels"], obs2["pixels"])
                obs, obs2 = obs["points"], obs2["points"]
            np.testing.assert_array_equal(obs, obs2)
            np.testing.assert_array_equal(info["reactions"], info2["reactions"])
            assert reward == reward2 and info["crank"] == info2["crank"]
            assert info["time"] == info2["time"] and info["time"] > 0.3


def test_info_reports_physics_health_and_warns_once():
    from vsensor_env.physics.simulation import PhysicsWarning

    env = FourBarVisionEnv(control="torque")
    _, info = env.reset(seed=0, options={"crank_speed": 0.0})
    assert info["physics_ok"] is True
    with pytest.warns(PhysicsWarning, match="came apart") as record:
        flags = [env.step(np.ones(1, np.float32))[4]["physics_ok"] for _ in range(40)]
        many = env.step_many(np.ones((5, 1), np.float32))[4]
    assert len(record) == 1
    assert flags[0] and not flags[-1]  # full torque for 0.7 s spins the crank up to ~300 rad/s
    assert many["physics_ok"].shape == (5,) and not many["physics_ok"].all()
    steady = FourBarVisionEnv()
    steady.reset(seed=0)
    assert steady.step_many(np.ones((120, 1), np.float32))[4]["physics_ok"].all()


def test_pickle_round_trip_keeps_behaviour():
    env = FourBarVisionEnv(initial_crank_speed=9.0, control="torque")
    clone = pickle.loads(pickle.dumps(env))
    assert clone.initial_crank_speed == 9.0 and clone.control == "torque"
    a = env.reset(seed=5)[1]
    b = clone.reset(seed=5)[1]
    np.testing.assert_array_equal(a["points"], b["points"])
    assert a["crank"] == b["crank"]


def test_async_vector_env():
    envs = gym.make_vec("FourBarVision-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, info = envs.reset(seed=7)
        assert obs.shape == (2, 4)
        obs, reward, term, trunc, info = envs.step(np.zeros((2, 1), np.float32))
        assert obs.shape == (2, 4) and reward.shape == (2,)
        assert info["reactions"].shape == (2, 4)
    finally:
        envs.close()


def test_pixels_mode_tracks_the_same_points_as_the_fast_path():
    fast = gym.make("FourBarVision-v0")
    pix = gym.make("FourBarVision-v0", obs_mode="dict", render_mode="rgb_array")
    o_fast, _ = fast.reset(seed=4)
    o_pix, info = pix.reset(seed=4)
    for k in range(10):
        a = np.array([0.5 * np.cos(k)], np.float32)
        o_fast, *_ = fast.step(a)
        o_pix, _, _, _, info = pix.step(a)
        assert o_pix["pixels"].shape == (1200, 2240, 3) and o_pix["pixels"].dtype == np.uint8
        # Sub-pixel tracking: 0.05 px at 0.68 mm/px is about 0.03 mm.
        np.testing.assert_allclose(o_pix["points"], o_fast, atol=0.05)
        assert np.max(np.abs(info["measured_px"] - info["points_px"])) < 0.05
    frame = pix.render()
    np.testing.assert_array_equal(frame, o_pix["pixels"])


def test_marker_out_of_frame_is_flagged_not_silent():
    # Aim the camera far to the side so that part of the mechanism leaves the frame.
    pose = {"Xt": 45.55 + 900.0, "Xc": 45.55 + 900.0}
    for mode in ("points", "pixels"):
        env = FourBarVisionEnv(obs_mode=mode, camera_pose=pose)
        obs, info = env.reset(seed=0)
        assert not np.all(info["visible"])
        assert np.isnan(info["points"]).any()
        held = FourBarVisionEnv(obs_mode=mode, camera_pose=pose, lost_marker="hold")
        _, info_h = held.reset(seed=0)
        assert not np.all(info_h["visible"])


def test_pinhole_camera_option():
    env = gym.make("FourBarVision-v0", camera_model="pinhole")
    obs, info = env.reset(seed=2, options={"crank_angle": 1.1})
    kin = kinematics(env.unwrapped.mechanism, info["crank"]["angle"])
    # Perpendicular view of the plane: perspective is a similarity, calibration is exact.
    np.testing.assert_allclose(obs, 1000.0 * np.concatenate([kin.p1, kin.p2]), atol=2e-3)
    tilted = FourBarVisionEnv(camera_model="pinhole", camera_pose={"Xc": 1045.55})
    o_t, _ = tilted.reset(seed=2, options={"crank_angle": 1.1})
    assert np.max(np.abs(o_t - obs)) > 1.0  # perspective distortion of an oblique view
    clone = pickle.loads(pickle.dumps(tilted))
    np.testing.assert_array_equal(clone.reset(seed=2, options={"crank_angle": 1.1})[0], o_t)
    with pytest.raises(ValueError, match="camera_model"):
        FourBarVisionEnv(camera_model="fisheye")
    with pytest.raises(ValueError, match="pinhole"):
        FourBarVisionEnv(focal_length_px=1000.0)


@pytest.mark.parametrize("env_id", sorted(k for k in gym.registry if "Vision" in k))
def test_render_mode_human_is_the_same_on_every_id(env_id):
    """gym.make wraps every id in HumanRendering (two ids raised, one worked)."""
    from gymnasium.wrappers import HumanRendering

    env = gym.make(env_id, render_mode="human")
    assert isinstance(env, HumanRendering) and env.render_mode == "human"
    assert env.unwrapped.render_mode == "rgb_array"
    env.close()
