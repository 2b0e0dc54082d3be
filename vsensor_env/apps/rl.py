"""Helpers for the reinforcement-learning task ``FourBarVisionSpeedTracking-v0``: scoring a
policy on seeded episodes (its return and its crank-speed tracking error)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from vsensor_env.physics.motion import REV_PER_S

__all__ = ["evaluate_policy", "speed_tracking_rms"]


def evaluate_policy(
    policy: Any, env: gym.Env, episodes: int, *, seed: int = 0
) -> tuple[float, float, list[float]]:
    """Mean and std of the episode return of ``policy(obs) -> action`` over seeded episodes.

    Episode ``i`` is reset with ``seed + i``, so different policies see the same profiles.
    """
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    returns = []
    for i in range(int(episodes)):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns)), float(np.std(returns)), returns


def speed_tracking_rms(policy: Any, env: gym.Env, episodes: int, *, seed: int = 0) -> float:
    """RMS crank-speed error ``omega - omega*`` [rev/s] of ``policy`` over seeded episodes
    (the true speed from ``info``; same episodes as :func:`evaluate_policy`)."""
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} must be an integer >= 1")
    errors = []
    for i in range(int(episodes)):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            errors.append((info["crank"]["speed"] - info["target_speed"]) / REV_PER_S)
            done = terminated or truncated
    return float(np.sqrt(np.mean(np.square(errors))))
