"""The speed-tracking RL task: spaces, camera-only observations, reward, seeding, registration."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vsensor_env.apps.rl import evaluate_policy, speed_tracking_rms
from vsensor_env.envs.speed_tracking_v0 import TASK_ID, make_speed_tracking_env
from vsensor_env.physics.motion import REV_PER_S
from vsensor_env.physics.simulation import PhysicsWarning


# The observation bounds are infinite on purpose (the features are unbounded, scaled to ~1).
@pytest.mark.filterwarnings("ignore:.*infinity:UserWarning")
@pytest.mark.filterwarnings("ignore:.*different from the unwrapped:UserWarning")
def test_registered_and_passes_the_env_checker():
    env = gym.make(TASK_ID)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.observation_space.shape == (4 * 3 + 6,)
    check_env(make_speed_tracking_env(), skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.control == "torque"


def test_observation_layout_comes_from_the_camera():
    env = make_speed_tracking_env(n_frames=4)
    obs, info = env.reset(seed=3)
    frames = obs[:16].reshape(4, 4)
    np.testing.assert_array_equal(frames, np.tile(frames[-1], (4, 1)))  # first frame repeated
    np.testing.assert_allclose(frames[-1], info["points"] / 100.0, rtol=1e-6)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.array([0.2], np.float32))
    frames = obs[:16].reshape(4, 4)
    np.testing.assert_allclose(frames[-1], info["points"] / 100.0, rtol=1e-6)
    assert not np.allclose(frames[0], frames[-1])  # a real history, not copies
    cos_t, sin_t, omega, target, ahead, error = obs[16:]
    theta = math.atan2(info["points"][1], info["points"][0])
    assert cos_t == pytest.approx(math.cos(theta), abs=1e-6)
    assert sin_t == pytest.approx(math.sin(theta), abs=1e-6)
    # The camera speed is the frame-to-frame angle step: close to the true speed at this pose.
    assert omega * REV_PER_S == pytest.approx(info["crank"]["speed"], rel=0.25)
    assert target * REV_PER_S == pytest.approx(info["target_speed"], rel=1e-6)
    assert error == pytest.approx(target - omega, abs=1e-5)
    assert -1.0 <= reward <= 0.0 and not terminated and not truncated


def test_reward_is_the_clipped_scaled_base_reward():
    env = make_speed_tracking_env(reaction_penalty=0.0, reward_clip=4.0)
    env.reset(seed=1)
    _, reward, _, _, info = env.step(np.array([0.0], np.float32))
    err = (info["crank"]["speed"] - info["target_speed"]) / REV_PER_S
    assert reward == pytest.approx(-min(err * err, 4.0) / 4.0, rel=1e-6)
    for _ in range(25):  # full torque: the crank runs away, the clip holds the reward at -1
        _, reward, terminated, _, info = env.step(np.array([1.0], np.float32))
    assert info["crank"]["speed"] > 6 * REV_PER_S and reward == -1.0 and not terminated


def test_an_episode_ends_when_the_physics_no_longer_holds():
    env = make_speed_tracking_env(reaction_penalty=0.0)
    env.reset(seed=1)
    steps, terminated = 0, False
    with pytest.warns(PhysicsWarning):  # full torque until the substeps cannot follow the crank
        while not terminated and steps < 120:
            _, reward, terminated, _, info = env.step(np.array([1.0], np.float32))
            steps += 1
    assert terminated and not info["physics_ok"] and reward == -1.0 and 10 < steps < 120
    env = make_speed_tracking_env(reaction_penalty=0.0, terminate_when_unhealthy=False)
    env.reset(seed=1)
    with pytest.warns(PhysicsWarning):
        for _ in range(steps):
            _, _, terminated, _, info = env.step(np.array([1.0], np.float32))
    assert not terminated and not info["physics_ok"]


def test_episodes_truncate_and_profiles_are_seeded():
    env = make_speed_tracking_env(episode_seconds=0.5)
    env.reset(seed=5)
    steps, truncated = 0, False
    while not truncated:
        _, _, _, truncated, _ = env.step(np.zeros(1, np.float32))
        steps += 1
    assert steps == 30
    a = env.unwrapped.target_speed
    env.reset(seed=6)
    b = env.unwrapped.target_speed
    env.reset(seed=5)
    assert env.unwrapped.target_speed == a and a != b
    speeds = a.speed(np.linspace(0, 5, 301))
    assert speeds.min() >= REV_PER_S - 1e-9 and speeds.max() <= 3 * REV_PER_S + 1e-9
    fixed = make_speed_tracking_env(target=2 * REV_PER_S)
    _, info = fixed.reset(seed=0)
    assert info["target_speed"] == pytest.approx(2 * REV_PER_S)


def test_same_seed_same_returns_and_force_estimates_in_the_obs():
    env = make_speed_tracking_env(episode_seconds=0.5, force_sensor="multibody")
    assert env.observation_space.shape == (22,)
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.1], np.float32))
    np.testing.assert_allclose(obs[-4:], info["reactions_estimate"] / 10.0, rtol=1e-5)
    policy = lambda obs: np.array([np.clip(3.0 * obs[-5], -1, 1)], np.float32)  # noqa: E731
    r1 = evaluate_policy(policy, env, 2, seed=7)[2]
    r2 = evaluate_policy(policy, env, 2, seed=7)[2]
    assert r1 == r2
    # Feedback on the camera's speed error tracks better than no torque at all.
    zero = lambda obs: np.zeros(1, np.float32)  # noqa: E731
    assert speed_tracking_rms(policy, env, 2, seed=7) < 0.5 * speed_tracking_rms(
        zero, env, 2, seed=7
    )


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_frames"):
        make_speed_tracking_env(n_frames=1)
    with pytest.raises(ValueError, match="fixed by the speed-tracking task"):
        make_speed_tracking_env(control="speed")
    with pytest.raises(ValueError, match="min_speed"):
        make_speed_tracking_env(min_speed=3.0, max_speed=1.0)


@pytest.mark.slow
def test_ppo_beats_zero_and_random_policies():
    from vsensor_env.benchmarks.rl import main

    assert main(["--steps", "60000", "--episodes", "5"]) == 0


@pytest.mark.filterwarnings("ignore:.*infinity:UserWarning")
def test_gym_make_max_episode_steps_is_the_one_time_limit():
    """gym.make's max_episode_steps ends the episode where env.spec says (it ended at 300)."""
    env = gym.make(TASK_ID, max_episode_steps=320)
    assert env.spec.max_episode_steps == 320
    env.reset(seed=0)
    zero = np.zeros(1, np.float32)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(zero)
        steps += 1
        assert not terminated
    assert steps == 320
    assert gym.make(TASK_ID).spec.max_episode_steps == 300
    with pytest.raises(ValueError, match="max_episode_steps=N"):
        gym.make(TASK_ID, episode_seconds=10.0)
