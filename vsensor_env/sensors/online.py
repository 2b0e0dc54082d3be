"""The virtual force sensor as a Gymnasium wrapper: estimated ground reactions, online.

:class:`VirtualForceSensor` runs a force estimator on the environment's tracked points, frame by
frame, and puts the estimate ``[F_xA, F_yA, F_xB, F_yB]`` [N] into ``info`` next to the true
``info["reactions"]`` (and, with ``add_to_obs=True``, into the observation)::

    env = VirtualForceSensor(gym.make("FourBarVision-v0"), estimator=zoo.load("model2.pt"))
    obs, info = env.reset(seed=0)
    info["reactions_estimate"]    # NaN until the model's window is full, then (4,) N

The estimator protocol (:class:`ForceEstimator`) is deliberately small: ``reset()`` at the start
of an episode, ``update(points_row)`` with ONE frame ``[x1, y1, x2, y2]`` [mm] returning ``(4,)``
[N] (NaN when there is no estimate), and ``window`` (frames needed before the first estimate).
:func:`as_estimator` adapts what the project has:

* window models of the zoo (MLP, 1D-CNN, and the GRU with ``gru_mode="window"``):
  :class:`WindowModelEstimator` keeps the last ``window`` frames in a ring buffer and runs the
  model's single-window fast path (``predict_one``) on it, so each estimate equals
  ``model.predict`` on the window ending at that frame;
* the GRU with ``gru_mode="carry"`` (the default): :class:`RecurrentModelEstimator` carries the
  hidden state with the model's streaming API (``reset_stream`` / ``stream_step``), one GRU step
  per frame;
* the multibody sensor (:class:`vsensor_env.baselines.MultibodySensor`, or the string
  ``"multibody"``), which already streams through ``reset()`` / ``update()``;
* a path to a zoo checkpoint, loaded with ``zoo.load`` (also the picklable way to build the
  wrapper inside vector-env workers).

Episode start (documented padding rule): there is **no padding**. Estimates are NaN until
``window`` frames with finite points have arrived since ``reset`` (the reset frame counts as the
first). A frame with a lost marker (NaN points) gives a NaN estimate and restarts that count, so
every finite estimate comes from a window of real measurements: a window model never sees a
made-up frame, and a GRU restarts from the zero state it was trained from. The GRU also waits for
``window`` frames so that its first estimate is exactly ``predict`` on its training window length.

Each wrapper works on its **own deep copy** of the estimator, so envs of a synchronous vector env
built from one ``partial(VirtualForceSensor, estimator=model)`` never share streaming state.
"""

from __future__ import annotations

import copy
import math
import os
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Number of estimated forces: [F_xA, F_yA, F_xB, F_yB].
N_FORCES = 4
#: Number of point features per frame: [x1, y1, x2, y2] mm.
N_POINTS = 4
GRU_MODES = ("carry", "window")


@runtime_checkable
class ForceEstimator(Protocol):
    """What :class:`VirtualForceSensor` needs from an estimator."""

    #: Finite frames needed since ``reset`` before estimates are finite.
    window: int

    def reset(self) -> None:
        """Forget everything: a new episode starts with the next ``update``."""

    def update(self, points_row: Any) -> np.ndarray:
        """One frame ``[x1, y1, x2, y2]`` [mm] -> ``[F_xA, F_yA, F_xB, F_yB]`` [N] (NaN if none)."""


def _row(points_row: Any) -> np.ndarray:
    row = np.asarray(points_row, dtype=np.float64).reshape(-1)
    if row.shape != (N_POINTS,):
        raise ValueError(
            f"points_row must have {N_POINTS} values [x1, y1, x2, y2] mm, got shape "
            f"{np.shape(points_row)}"
        )
    return row


def _nan_forces() -> np.ndarray:
    return np.full(N_FORCES, np.nan)


class WindowModelEstimator:
    """A zoo window model (anything with ``window_`` and ``predict_one``) run frame by frame.

    The last ``window`` frames live in a doubled ring buffer: frame k is written at slots
    ``k mod w`` and ``k mod w + w``, so the ordered window is always the contiguous view
    ``buf[i + 1 : i + 1 + w]`` and no frame is ever shifted or copied again.
    """

    def __init__(self, model: Any) -> None:
        if not hasattr(model, "predict_one") or not hasattr(model, "window_"):
            raise ValueError(
                f"model {type(model).__name__} is not a fitted zoo window model "
                "(needs window_ and predict_one)"
            )
        self.model = model
        self.window = int(model.window_)
        self._buf = np.zeros((2 * self.window, N_POINTS), np.float32)
        self.reset()

    def reset(self) -> None:
        self._index = -1
        self._run = 0  # consecutive finite frames, up to window

    def update(self, points_row: Any) -> np.ndarray:
        row = _row(points_row)
        w = self.window
        self._index = i = (self._index + 1) % w
        self._buf[i] = row
        self._buf[i + w] = row
        if not np.isfinite(row).all():
            self._run = 0
            return _nan_forces()
        self._run = min(self._run + 1, w)
        if self._run < w:
            return _nan_forces()
        return np.asarray(self.model.predict_one(self._buf[i + 1 : i + 1 + w]), dtype=np.float64)


class RecurrentModelEstimator:
    """A zoo GRU whose hidden state is carried from frame to frame (``stream_step``).

    After ``reset`` the estimate at the ``window``-th frame equals ``predict`` on those frames
    (both start from a zero state); later estimates summarise the whole history since the last
    reset or lost marker, one GRU step per frame.
    """

    def __init__(self, model: Any) -> None:
        if not hasattr(model, "stream_step") or not hasattr(model, "reset_stream"):
            raise ValueError(
                f"model {type(model).__name__} has no streaming API (reset_stream, stream_step)"
            )
        self.model = model
        self.window = int(model.window_)
        self.reset()

    def reset(self) -> None:
        self.model.reset_stream()
        self._run = 0

    def update(self, points_row: Any) -> np.ndarray:
        row = _row(points_row)
        if not np.isfinite(row).all():
            # A NaN would poison the hidden state for good: restart from zero instead.
            self.reset()
            return _nan_forces()
        out = np.asarray(self.model.stream_step(row), dtype=np.float64)
        self._run = min(self._run + 1, self.window)
        return out if self._run >= self.window else _nan_forces()


class _GenericEstimator:
    """Any object with ``reset()`` and ``update(row)``; ``window`` defaults to 1."""

    def __init__(self, obj: Any) -> None:
        self.obj = obj
        self.window = int(getattr(obj, "window", 1))

    def reset(self) -> None:
        self.obj.reset()

    def update(self, points_row: Any) -> np.ndarray:
        row = _row(points_row)
        out = np.asarray(self.obj.update(row), dtype=np.float64).reshape(-1)
        if out.shape != (N_FORCES,):
            raise ValueError(
                f"{type(self.obj).__name__}.update returned shape {out.shape}, expected "
                f"({N_FORCES},) [F_xA, F_yA, F_xB, F_yB]"
            )
        return out


def _multibody(env: gym.Env | None) -> Any:
    from vsensor_env.sensors import multibody as baselines

    if env is None:
        return baselines.MultibodySensor()
    base = env.unwrapped
    return baselines.MultibodySensor(base.mechanism, frame_rate=base.frame_rate)


def as_estimator(
    estimator: Any, *, env: gym.Env | None = None, gru_mode: str = "carry"
) -> ForceEstimator:
    """Adapt a zoo model, a multibody sensor, ``"multibody"`` or a checkpoint path.

    ``env`` gives the mechanism and frame rate for ``"multibody"``. ``gru_mode`` picks how a GRU
    streams: ``"carry"`` (hidden state carried, one step per frame) or ``"window"`` (exact
    window prediction every frame, ``window`` steps per frame).
    """
    if gru_mode not in GRU_MODES:
        raise ValueError(f"gru_mode={gru_mode!r} must be one of {GRU_MODES}")
    if isinstance(estimator, str | os.PathLike):
        if str(estimator) == "multibody":
            return _GenericEstimator(_multibody(env))
        if not os.path.exists(estimator):
            raise FileNotFoundError(
                f"estimator checkpoint {str(estimator)!r} does not exist (give a zoo checkpoint "
                "path or 'multibody')"
            )
        import zoo

        estimator = zoo.load(estimator)
    if hasattr(estimator, "predict_one") and hasattr(estimator, "window_"):
        if gru_mode == "carry" and hasattr(estimator, "stream_window_step"):
            return RecurrentModelEstimator(estimator)  # the GRU
        return WindowModelEstimator(estimator)
    if isinstance(estimator, WindowModelEstimator | RecurrentModelEstimator | _GenericEstimator):
        return estimator
    if callable(getattr(estimator, "reset", None)) and callable(getattr(estimator, "update", None)):
        return _GenericEstimator(estimator)
    raise ValueError(
        f"estimator={estimator!r} is not usable: give a fitted zoo model, an object with "
        "reset() and update(points_row), 'multibody' or a checkpoint path"
    )


def _points_from(obs: Any, info: dict[str, Any], obs_mode: str) -> np.ndarray:
    if obs_mode == "points":
        return np.asarray(obs, dtype=np.float64)
    if obs_mode == "dict":
        return np.asarray(obs["points"], dtype=np.float64)
    return np.asarray(info["points"], dtype=np.float64)


class VirtualForceSensor(gym.Wrapper):
    """Adds a virtual force sensor's online estimate of the ground reactions.

    Arguments:
        env: a ``FourBarVision-v0`` env (possibly wrapped). Points are read from the observation
            (``obs_mode="points"``), ``obs["points"]`` (``"dict"``) or ``info["points"]``
            (``"pixels"``).
        estimator: a fitted zoo model, an object with ``reset()``/``update(points_row)``,
            ``"multibody"``, or a zoo checkpoint path (see :func:`as_estimator`).
        estimator_path: alternative to ``estimator``: a checkpoint loaded in this process, the
            light-weight thing to ship to async vector-env workers.
        key: the ``info`` key of the estimate, ``(4,)`` [N], NaN when there is none.
        add_to_obs: also put the estimate in the observation: concatenated after the points
            (``Box(8,)``) in points mode, as an extra key of the ``Dict`` in dict mode, and as
            ``Dict(pixels=..., <key>=Box(4,))`` in pixels mode.
        obs_fill: value that stands for a NaN estimate in the observation (policies cannot
            take NaN); ``info[key]`` always keeps the NaN. ``None`` keeps NaN in the obs too.
        gru_mode: ``"carry"`` or ``"window"``, see :func:`as_estimator`.

    The estimator is deep-copied, so every wrapper owns its streaming state; it is reset on
    every ``reset``.
    """

    def __init__(
        self,
        env: gym.Env,
        estimator: Any = None,
        *,
        estimator_path: str | os.PathLike | None = None,
        key: str = "reactions_estimate",
        add_to_obs: bool = False,
        obs_fill: float | None = 0.0,
        gru_mode: str = "carry",
    ) -> None:
        super().__init__(env)
        if (estimator is None) == (estimator_path is None):
            raise ValueError("give exactly one of estimator= and estimator_path=")
        if not isinstance(key, str) or not key:
            raise ValueError(f"key={key!r} must be a non-empty string")
        if obs_fill is not None and not math.isfinite(float(obs_fill)):
            raise ValueError(f"obs_fill={obs_fill!r} must be finite or None")
        obs_mode = getattr(env.unwrapped, "obs_mode", None)
        if obs_mode not in ("points", "pixels", "dict"):
            raise ValueError(
                f"env obs_mode={obs_mode!r}: VirtualForceSensor needs a FourBarVision env with "
                "obs_mode 'points', 'pixels' or 'dict'"
            )
        self.obs_mode = obs_mode
        self.key = key
        self.add_to_obs = bool(add_to_obs)
        self.obs_fill = None if obs_fill is None else float(obs_fill)
        source = estimator if estimator is not None else estimator_path
        if not isinstance(source, str | os.PathLike):
            source = copy.deepcopy(source)  # own streaming state, never shared across envs
        self.estimator = as_estimator(source, env=env, gru_mode=gru_mode)
        self.last_estimate = _nan_forces()
        if self.add_to_obs:
            self.observation_space = self._obs_space(env.observation_space)

    def _obs_space(self, inner: spaces.Space) -> spaces.Space:
        force_space = spaces.Box(-np.inf, np.inf, shape=(N_FORCES,), dtype=np.float32)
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
        estimate = self.estimator.update(_points_from(obs, info, self.obs_mode))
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
        self.estimator.reset()
        return self._observe(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._observe(obs, info)
        return obs, reward, terminated, truncated, info
