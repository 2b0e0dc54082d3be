"""An RL task on FourBarVision: track a crank-speed profile with a torque motor, seen by a camera.

``FourBarVisionSpeedTracking-v0`` (also :func:`make_speed_tracking_env`)

## Description
The crank of the four-bar is driven by a motor torque (``control="torque"``). Each episode draws
a target crank-speed profile (a seeded random multi-sine between ``min_speed`` and ``max_speed``,
the paper's training law) and the agent has to follow it while keeping the ground reactions low.
Gravity and the coupler's inertia load the crank differently at every angle, so a constant torque
does not hold a constant speed: the torque has to follow the crank angle.

## Observations (camera only, no simulator state)
``Box(float32, (4 * n_frames + 6 [+ 4],))``, all of order 1:

* the last ``n_frames`` tracked point rows ``[x1, y1, x2, y2] / 100 mm``, oldest first
  (the episode's first frame repeated until there are ``n_frames``; lost-marker NaNs read 0);
* the camera's crank state: ``cos theta, sin theta`` with ``theta = atan2(y1, x1)`` of the
  tracked crank joint, and ``omega_cam / (1 rev/s)`` from the wrapped frame-to-frame angle
  difference (one frame of points cannot give a speed);
* the target: ``omega*(t) / (1 rev/s)``, ``(omega*(t + dt) - omega*(t)) / (1 rev/s)`` (where
  the profile goes next) and the error ``(omega*(t) - omega_cam) / (1 rev/s)``;
* with ``force_sensor``: the virtual sensor's estimate ``[F_xA, F_yA, F_xB, F_yB] / 10 N``
  (0 until its window is full), from :class:`~vsensor_env.sensors.online.VirtualForceSensor`.

## Actions
``Box(-1, 1, (1,))``: motor torque ``a * max_torque`` [N m] (default 2 N m; about 1.5 N m peaks
are needed to follow the default profiles).

## Reward
The base env's reward
``r = -((omega - omega*) / 1 rev/s)^2 - reaction_penalty * sum(F^2) / 100 N^2``
(true speed and reactions from the simulator: the reward may use what the agent cannot see),
clipped below at ``-reward_clip`` and divided by it, so each step gives a value in ``[-1, 0]``:
the clip keeps a run-away crank (tens of rev/s) from flooding the value function with huge
numbers while it learns. Error of 0.2 rev/s costs 0.01 per step with the defaults.

## Episodes
Start at a uniform random crank angle at the target's initial speed; truncated after
300 frames (5 s at 60 fps): ``gym.make(TASK_ID, max_episode_steps=N)`` sets N frames, as the
spec says; :func:`make_speed_tracking_env` takes ``episode_seconds`` instead. With
``terminate_when_unhealthy``
(default, as in Gymnasium's MuJoCo tasks) an episode terminates, with reward -1, at the first
frame whose physics no longer holds (``info["physics_ok"]`` False: a crank driven so fast that
the simulator's substeps cannot resolve it); its reactions and points would not be physical.

## Version History
* v0: initial version; termination on unhealthy physics (``terminate_when_unhealthy``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vsensor_env.envs.fourbar_v0 import renders_like_the_env
from vsensor_env.physics.motion import REV_PER_S, MotionLaw, MultiSine, as_law

__all__ = [
    "FORCE_SCALE_N",
    "N_TARGET_FEATURES",
    "POINTS_SCALE_MM",
    "TASK_ID",
    "SpeedTrackingObservation",
    "make_registered_env",
    "make_speed_tracking_env",
]

TASK_ID = "FourBarVisionSpeedTracking-v0"
#: Scale of the point observations [mm].
POINTS_SCALE_MM = 100.0
#: Scale of the force observations [N].
FORCE_SCALE_N = 10.0
N_TARGET_FEATURES = 6


class SpeedTrackingObservation(gym.Wrapper):
    """Turns a torque-controlled ``FourBarVision-v0`` into the speed-tracking task.

    Draws the target profile on reset (unless ``target`` fixes one), builds the camera-only
    observation and rescales the reward; see the module docstring for the layout.

    Arguments:
        env: a ``FourBarVision-v0`` env with ``obs_mode="points"`` and ``control="torque"``,
            optionally wrapped by :class:`~vsensor_env.sensors.online.VirtualForceSensor`.
        n_frames: point frames stacked (>= 2: the speed needs two).
        target: ``None`` (a fresh random multi-sine every episode) or a fixed speed [rad/s],
            callable or :class:`~vsensor_env.physics.motion.MotionLaw`.
        min_speed, max_speed: bounds of the random profiles [rad/s].
        max_frequency: highest frequency of the random profiles [Hz].
        reward_clip: see the module docstring (> 0).
        force_key: the ``info`` key of the virtual sensor's estimate to append, or ``None``.
        terminate_when_unhealthy: end the episode (reward -1) once ``info["physics_ok"]`` is
            False.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        n_frames: int = 3,
        target: float | MotionLaw | Any = None,
        min_speed: float = 1.0 * REV_PER_S,
        max_speed: float = 3.0 * REV_PER_S,
        max_frequency: float = 0.5,
        reward_clip: float = 4.0,
        force_key: str | None = None,
        terminate_when_unhealthy: bool = True,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if getattr(base, "obs_mode", None) != "points" or getattr(base, "control", None) != (
            "torque"
        ):
            raise ValueError(
                "SpeedTrackingObservation needs FourBarVision-v0 with obs_mode='points' and "
                f"control='torque', got obs_mode={getattr(base, 'obs_mode', None)!r}, "
                f"control={getattr(base, 'control', None)!r}"
            )
        if isinstance(n_frames, bool) or int(n_frames) != n_frames or n_frames < 2:
            raise ValueError(f"n_frames={n_frames!r} must be an integer >= 2")
        if not (0 < min_speed < max_speed and math.isfinite(max_speed)):
            raise ValueError(
                f"need 0 < min_speed < max_speed [rad/s], got {min_speed}, {max_speed}"
            )
        if not (math.isfinite(max_frequency) and max_frequency > 0):
            raise ValueError(f"max_frequency={max_frequency!r} Hz must be positive")
        if not (math.isfinite(reward_clip) and reward_clip > 0):
            raise ValueError(f"reward_clip={reward_clip!r} must be positive")
        self.n_frames = int(n_frames)
        self.fixed_target = None if target is None else as_law(target)
        self.min_speed, self.max_speed = float(min_speed), float(max_speed)
        self.max_frequency = float(max_frequency)
        self.reward_clip = float(reward_clip)
        self.force_key = force_key
        self.terminate_when_unhealthy = bool(terminate_when_unhealthy)
        self.dt = base.dt
        n = 4 * self.n_frames + N_TARGET_FEATURES + (4 if force_key else 0)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        self._frames = np.zeros((self.n_frames, 4))
        self._theta_prev = math.nan
        self._rng: np.random.Generator | None = None
        self.omega_cam = math.nan
        self.target_law: MotionLaw = self.fixed_target or as_law(base.target_speed)

    # ------------------------------------------------------------------ observation
    def _observe(self, obs: Any, info: dict[str, Any], first: bool) -> np.ndarray:
        points = np.asarray(obs, dtype=np.float64)[:4]
        row = np.nan_to_num(points / POINTS_SCALE_MM, nan=0.0)
        if first:
            self._frames[:] = row
        else:
            self._frames[:-1] = self._frames[1:]
            self._frames[-1] = row
        theta = math.atan2(points[1], points[0])
        if first or not (math.isfinite(theta) and math.isfinite(self._theta_prev)):
            # No previous angle: assume the crank runs at the target speed.
            omega = float(self.target_law.speed(info["time"]))
        else:
            d = (theta - self._theta_prev + math.pi) % (2.0 * math.pi) - math.pi
            omega = d / self.dt
        self._theta_prev = theta
        self.omega_cam = omega
        t = float(info["time"])
        target = float(self.target_law.speed(t))
        ahead = float(self.target_law.speed(t + self.dt))
        c, s = (math.cos(theta), math.sin(theta)) if math.isfinite(theta) else (0.0, 0.0)
        feats = [
            c,
            s,
            omega / REV_PER_S,
            target / REV_PER_S,
            (ahead - target) / REV_PER_S,
            (target - omega) / REV_PER_S,
        ]
        parts = [self._frames.reshape(-1), np.array(feats)]
        if self.force_key:
            forces = np.asarray(info[self.force_key], dtype=np.float64) / FORCE_SCALE_N
            parts.append(np.nan_to_num(forces, nan=0.0))
        return np.concatenate(parts).astype(np.float32)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        base = self.env.unwrapped
        if seed is not None or self._rng is None:
            # The profiles get their own generator, seeded with the episode seed.
            self._rng = np.random.default_rng(seed)
        if self.fixed_target is None:
            self.target_law = MultiSine.random(
                int(self._rng.integers(2**31)),
                min_speed=self.min_speed,
                max_speed=self.max_speed,
                max_frequency=self.max_frequency,
            )
        else:
            self.target_law = self.fixed_target
        # The base env's reward reads its public target_speed attribute.
        base.target_speed = self.target_law
        opts = {"crank_speed": float(self.target_law.speed(0.0)), **(options or {})}
        obs, info = self.env.reset(seed=seed, options=opts)
        info["target_speed"] = float(self.target_law.speed(info["time"]))
        return self._observe(obs, info, first=True), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = max(float(reward), -self.reward_clip) / self.reward_clip
        if self.terminate_when_unhealthy and not info.get("physics_ok", True):
            terminated, reward = True, -1.0
        info["target_speed"] = float(self.target_law.speed(info["time"]))
        return self._observe(obs, info, first=False), reward, terminated, truncated, info


def make_speed_tracking_env(
    *,
    episode_seconds: float | None = 5.0,
    n_frames: int = 3,
    target: float | MotionLaw | Any = None,
    min_speed: float = 1.0 * REV_PER_S,
    max_speed: float = 3.0 * REV_PER_S,
    max_frequency: float = 0.5,
    max_torque: float = 2.0,
    reaction_penalty: float = 0.01,
    reward_clip: float = 4.0,
    force_sensor: Any = None,
    terminate_when_unhealthy: bool = True,
    **env_kwargs: Any,
) -> gym.Env:
    """The speed-tracking task (see the module docstring).

    ``force_sensor`` (a sensor: a built-in name such as ``"multibody"``, a sensor file or a
    :class:`~vsensor_env.sensors.pipeline.SensorPipeline`) adds the virtual
    sensor's estimates to the observation. Other keyword arguments go to
    :class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv` (``obs_mode`` and ``control`` are
    fixed). ``episode_seconds=None``: no time limit (gym.make adds its own).
    """
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    for name in ("obs_mode", "control"):
        if name in env_kwargs:
            raise ValueError(f"{name} is fixed by the speed-tracking task; do not pass it")
    if episode_seconds is not None and not (math.isfinite(episode_seconds) and episode_seconds > 0):
        raise ValueError(f"episode_seconds={episode_seconds!r} must be positive (or None)")
    env: gym.Env = FourBarVisionEnv(
        obs_mode="points",
        control="torque",
        max_torque=max_torque,
        reaction_penalty=reaction_penalty,
        **env_kwargs,
    )
    force_key = None
    if force_sensor is not None:
        from vsensor_env.sensors.online import VirtualForceSensor

        env = VirtualForceSensor(env, sensor=force_sensor)
        force_key = env.key
    env = SpeedTrackingObservation(
        env,
        n_frames=n_frames,
        target=target,
        min_speed=min_speed,
        max_speed=max_speed,
        max_frequency=max_frequency,
        reward_clip=reward_clip,
        force_key=force_key,
        terminate_when_unhealthy=terminate_when_unhealthy,
    )
    if episode_seconds is None:
        return env
    steps = max(1, int(round(episode_seconds * env.unwrapped.frame_rate)))
    return gym.wrappers.TimeLimit(env, max_episode_steps=steps)


@renders_like_the_env
def make_registered_env(**kwargs: Any) -> gym.Env:
    """``gym.make("FourBarVisionSpeedTracking-v0", ...)``'s entry point: the task without a
    time limit of its own, so that gym.make's ``max_episode_steps`` (default 300 frames, 5 s
    at 60 fps) is the one limit, as ``env.spec`` says."""
    if "episode_seconds" in kwargs:
        raise ValueError(
            f"episode_seconds={kwargs['episode_seconds']!r}: with gym.make the episode length "
            "is gym.make(..., max_episode_steps=N) in frames (300 = 5 s at 60 fps); "
            "episode_seconds is for make_speed_tracking_env"
        )
    return make_speed_tracking_env(episode_seconds=None, **kwargs)
