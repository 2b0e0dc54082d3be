"""The virtual force sensor as a Gymnasium wrapper: estimated ground reactions, online.

:class:`VirtualForceSensor` runs a sensor (:class:`~vsensor_env.sensors.pipeline.SensorPipeline`)
on the environment's measured points, frame by frame, and puts its estimate
``[F_xA, F_yA, F_xB, F_yB]`` [N] into ``info`` next to the true ``info["reactions"]`` (and, with
``add_to_obs=True``, into the observation)::

    env = VirtualForceSensor(gym.make("FourBarVisionPaper-v0"), sensor="multibody-cal")
    obs, info = env.reset(seed=0)
    info["reactions_estimate"]    # NaN until the sensor's window is full, then (4,) N
    info["reactions_std"]         # its 1-sigma std (4,) N, for sensors that report one

The sensor is a built-in name (``vsensor sensors``), a sensor file, or a pipeline object. It
is checked against the env: a sensor made for another mechanism or frame rate is refused with
a message that names both. Its streaming path (``reset`` at every env reset, ``update`` at every
step) gives the same forces as its batch ``predict`` on the same frames.

Episode start: estimates are NaN until the sensor's ``window`` frames with finite points have
arrived since ``reset`` (the reset frame counts as the first); what a frame with a lost marker
gives depends on the sensor (window models: NaN until a full window of real measurements again).

Each wrapper works on its **own deep copy** of the sensor, so envs of a vector env built from
one ``partial(VirtualForceSensor, sensor=s)`` never share streaming state.
"""

from __future__ import annotations

import copy
import math
import os
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vsensor_env.sensors.pipeline import SensorPipeline

__all__ = ["VirtualForceSensor"]


def _resolve(sensor: Any, estimator: Any, env: gym.Env) -> SensorPipeline:
    from vsensor_env.sensors.registry import load_sensor

    base = env.unwrapped
    mechanism = getattr(base, "mechanism", None)
    frame_rate = getattr(base, "frame_rate", None)
    if estimator is not None:
        if sensor is not None:
            raise ValueError("give sensor= (estimator= is its old name), not both")
        sensor = estimator
    if sensor is None:
        raise ValueError(
            "give sensor=: a built-in name (vsensor sensors), a sensor file or a SensorPipeline"
        )
    if not isinstance(sensor, SensorPipeline | str | os.PathLike):
        raise ValueError(
            f"sensor={sensor!r} is not a sensor: a bare regressor does not say how its inputs "
            "were preprocessed; wrap it with vsensor_env.sensors.sensor_from_regressor(model, "
            "preprocess='none'|'self-calibrate')"
        )
    if isinstance(sensor, SensorPipeline):
        sensor = copy.deepcopy(sensor)  # own streaming state, never shared across envs
    return load_sensor(sensor, mechanism=mechanism, frame_rate=frame_rate, source="this env")


class VirtualForceSensor(gym.Wrapper):
    """Adds a virtual force sensor's online estimate of the ground reactions.

    Arguments:
        env: a ``FourBarVision-v0`` env (possibly wrapped). The sensor reads ``info["points"]``,
            the float64 measurement (the observation holds its float32 copy), so that it sees
            exactly what a dataset of the same run stores.
        sensor: a built-in sensor name, a sensor file or a
            :class:`~vsensor_env.sensors.pipeline.SensorPipeline` (deep-copied). ``estimator``
            is its former name and still accepted.
        key: the ``info`` key of the estimate, ``(4,)`` [N], NaN when there is none.
        std_key: the ``info`` key of its 1-sigma std ``(4,)`` [N], set when the sensor reports
            one (``supports_std``: the Kalman and multibody sensors); None: never.
        add_to_obs: also put the estimate in the observation: concatenated after the points
            (``Box(8,)``) in points mode, as an extra key of the ``Dict`` in dict mode, and as
            ``Dict(pixels=..., <key>=Box(4,))`` in pixels mode.
        obs_fill: value that stands for a NaN estimate in the observation (policies cannot
            take NaN); ``info[key]`` always keeps the NaN. ``None`` keeps NaN in the obs too.
    """

    def __init__(
        self,
        env: gym.Env,
        sensor: Any = None,
        *,
        estimator: Any = None,
        key: str = "reactions_estimate",
        std_key: str | None = "reactions_std",
        add_to_obs: bool = False,
        obs_fill: float | None = 0.0,
    ) -> None:
        super().__init__(env)
        if not isinstance(key, str) or not key:
            raise ValueError(f"key={key!r} must be a non-empty string")
        if std_key is not None and (not isinstance(std_key, str) or not std_key or std_key == key):
            raise ValueError(f"std_key={std_key!r} must be None or a string other than key")
        if obs_fill is not None and not math.isfinite(float(obs_fill)):
            raise ValueError(f"obs_fill={obs_fill!r} must be finite or None")
        obs_mode = getattr(env.unwrapped, "obs_mode", None)
        if obs_mode not in ("points", "pixels", "dict"):
            raise ValueError(
                f"env obs_mode={obs_mode!r}: VirtualForceSensor needs a FourBarVision env with "
                "obs_mode 'points', 'pixels' or 'dict'"
            )
        self.sensor = _resolve(sensor, estimator, env)
        if not self.sensor.causal:
            raise ValueError(
                f"sensor {self.sensor.name!r} is offline (it needs the whole run); an online "
                "wrapper needs a causal sensor"
            )
        self.obs_mode = obs_mode
        self.key = key
        supports = self.sensor.supports_std
        self.std_key = std_key if supports else None
        self.last_std = np.full(self.sensor.n_forces, np.nan)
        self.add_to_obs = bool(add_to_obs)
        self.obs_fill = None if obs_fill is None else float(obs_fill)
        self.last_estimate = np.full(self.sensor.n_forces, np.nan)
        if self.add_to_obs:
            self.observation_space = self._obs_space(env.observation_space)

    def _obs_space(self, inner: spaces.Space) -> spaces.Space:
        shape = (self.sensor.n_forces,)
        force_space = spaces.Box(-np.inf, np.inf, shape=shape, dtype=np.float32)
        if self.obs_mode == "points":
            return spaces.Box(
                np.concatenate([inner.low, force_space.low]).astype(np.float32),
                np.concatenate([inner.high, force_space.high]).astype(np.float32),
                dtype=np.float32,
            )
        if self.obs_mode == "dict":
            if self.key in inner.spaces:
                raise ValueError(f"key={self.key!r} is already an observation key")
            return spaces.Dict({**inner.spaces, self.key: force_space})
        return spaces.Dict({"pixels": inner, self.key: force_space})

    def _observe(self, obs: Any, info: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        extra = {}
        if "crank" in self.sensor.requires:  # reference sensors read the simulator's truth
            c = info["crank"]
            extra["crank"] = np.array([c["angle"], c["speed"], c["acceleration"]])
        if self.std_key is None:
            estimate = np.asarray(self.sensor.update(info["points"], **extra), dtype=np.float64)
        else:
            out = self.sensor.update(info["points"], return_std=True, **extra)
            estimate = np.asarray(out[0], dtype=np.float64)
            self.last_std = np.asarray(out[1], dtype=np.float64)
            info[self.std_key] = self.last_std
        self.last_estimate = estimate
        info[self.key] = estimate
        if not self.add_to_obs:
            return obs, info
        value = estimate.astype(np.float32)
        if self.obs_fill is not None:
            value = np.where(np.isfinite(value), value, np.float32(self.obs_fill))
        if self.obs_mode == "points":
            return np.concatenate([np.asarray(obs, np.float32), value]), info
        if self.obs_mode == "dict":
            return {**obs, self.key: value}, info
        return {"pixels": obs, self.key: value}, info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.sensor.reset()
        return self._observe(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._observe(obs, info)
        return obs, reward, terminated, truncated, info
