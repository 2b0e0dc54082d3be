"""A native vector env: N four-bar linkages stepped together with numpy, one process, no loop.

``gym.make_vec("FourBarVision-v0", num_envs=N)`` (and ``FourBarVisionPaper-v0``; the
registered ``vector_entry_point``, so ``vectorization_mode="vector_entry_point"`` is the
default) returns a :class:`FourBarVisionVectorEnv`. It is N copies of the single env with
``physics="analytic"``, batched stage by stage with the single env's own code:

* **physics**: :class:`~vsensor_env.physics.analytic.AnalyticBatch` (speed control: the exact
  kinematic crank and the closed-form reactions; torque control: RK4 on the crank equation);
* **camera**: :class:`~vsensor_env.vision.camera.PlaneProjection` whose nine coefficients are
  (N,) arrays, one camera pose per env (its arithmetic is float/array generic);
* **measurement**: :func:`~vsensor_env.measurement.chain.measure` on (N,) arrays, each env
  holding its fixed pivot P0 where it is hidden, as the single env does (its Version History);
* **reward, actions, spaces, validation**: a prototype single env (``self.prototype``) whose
  methods take arrays (``command_for_action``, the reward);
* **uncertainty**: N sets of the seeded sources of
  :class:`~vsensor_env.envs.wrappers.MeasurementUncertainty`, one generator per source per env.
  Camera pose and dL are drawn at each env's (auto)reset and applied through the prototype's
  own hooks (``set_camera_pose``, ``set_calibration_length``), out-of-frame poses resampled per
  env; centroid offsets are drawn in blocks of :data:`CENTROID_BLOCK` frames per env (a
  generator fills sequentially, so a block equals that many single draws).

  A reset under uncertainty therefore costs what the single env's does, per env (issue 26
  measured it, ``FourBarVisionPaper-v0``: about 2.5 ms per env against 0.03 ms without
  uncertainty, loaded machine): four seeded generators, a pose drawn by rejection against the
  frame, the camera built from it and the crank-length calibration, each in env ``i``'s own
  stream order, which is what keeps env ``i`` equal to the single env. Kept on purpose: it is
  once per episode, about 5 % of the 1800 steps' cost (33 us per env per step).

So env ``i`` equals ``gym.make(id, physics="analytic", **kwargs)`` reset with seed ``seed + i``
(a test checks observations, rewards, truncations and every info entry against Gymnasium's
``SyncVectorEnv`` of those single envs, autoresets included).

**Gymnasium 1.x conventions.** ``reset(seed=int)`` seeds env ``i`` with ``seed + i``, a list
gives one seed per env, ``None`` continues each env's streams (fresh entropy the first time);
``options`` takes ``crank_angle`` / ``crank_speed`` (a number or one per env) and
``reset_mask`` (booleans (N,): reset only those envs). ``autoreset_mode`` is any
:class:`gymnasium.vector.AutoresetMode` (default ``NEXT_STEP``; ``SAME_STEP`` puts
``final_obs`` and ``final_info`` in the info). ``max_episode_steps`` truncates as ``gym.make``'s
``TimeLimit`` does (``gym.make_vec`` passes the registered 1800). ``info`` holds every key of
the single env's info as an array with a leading N axis, each with its ``_key`` mask.

**Limits.** Points mode only (``obs_mode="points"``; pixels need one rendered frame per env:
use ``vectorization_mode="sync"`` or ``"async"``), no ``render_mode``, and ``physics`` must be
``"analytic"`` (pymunk steps one space per env: use ``vectorization_mode="sync"``).

The stable-baselines3 ``VecEnv`` interface is :class:`vsensor_env.envs.sb3.SB3VecEnv`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv, _batch_info
from vsensor_env.envs.paper_v0 import uncertainty_kwargs
from vsensor_env.envs.wrappers import measurement_sources
from vsensor_env.measurement.chain import measure
from vsensor_env.physics.analytic import AnalyticBatch, BatchState
from vsensor_env.physics.simulation import PhysicsHealth
from vsensor_env.uncertainty.sources import _check_seed
from vsensor_env.uncertainty.tables import POSE_OFFSETS
from vsensor_env.vision.camera import POSE_KEYS, PlaneProjection

__all__ = ["CENTROID_BLOCK", "FourBarVisionVectorEnv", "make_paper_vector_env"]

#: Frames of centroid offsets drawn per env at a time (6 normals each).
CENTROID_BLOCK = 256
_RESET_OPTIONS = ("crank_angle", "crank_speed", "reset_mask")


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


class FourBarVisionVectorEnv(VectorEnv):
    """N ``FourBarVision-v0`` envs on the analytic backend, batched (module docstring).

    Arguments:
        num_envs: N.
        uncertainty: as ``FourBarVisionPaper-v0``'s (``"paper"``, ``"paper_test"``, a dict of
            :class:`~vsensor_env.envs.wrappers.MeasurementUncertainty` arguments) or None (the
            ideal measurement of ``FourBarVision-v0``, the default).
        max_episode_steps: truncate each episode after this many steps (None: never).
        autoreset_mode: a :class:`gymnasium.vector.AutoresetMode` or its value.
        physics: must be ``"analytic"``.
        env_kwargs: the single env's arguments (:class:`FourBarVisionEnv`).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        uncertainty: str | Mapping[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        physics: str = "analytic",
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} must be a positive integer")
        if physics != "analytic":
            raise ValueError(
                f"physics={physics!r}: the native vector env runs the analytic backend only; "
                "for pymunk use gym.make_vec(..., vectorization_mode='sync')"
            )
        if env_kwargs.get("obs_mode", "points") != "points":
            raise ValueError(
                f"obs_mode={env_kwargs['obs_mode']!r}: the native vector env has points mode "
                "only; for frames use gym.make_vec(..., vectorization_mode='sync' or 'async')"
            )
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(
                f"render_mode={env_kwargs['render_mode']!r}: the native vector env does not "
                "render; use gym.make_vec(..., vectorization_mode='sync')"
            )
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or int(max_episode_steps) != max_episode_steps
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps={max_episode_steps!r} must be None or >= 1")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError as exc:
            raise ValueError(
                f"autoreset_mode={autoreset_mode!r} must be one of "
                f"{[m.value for m in AutoresetMode]}"
            ) from exc
        self.num_envs = n = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None

        #: The single env whose code every stage reuses (validation, spaces, actions, reward,
        #: camera and calibration hooks).
        self.prototype = proto = FourBarVisionEnv(physics="analytic", **env_kwargs)
        self.mechanism, self.control, self.frame_rate = (
            proto.mechanism, proto.control, proto.frame_rate,
        )  # fmt: skip
        self.single_observation_space = proto.observation_space
        self.single_action_space = proto.action_space
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._batch = AnalyticBatch(
            proto.mechanism,
            num_envs=n,
            frame_rate=proto.frame_rate,
            substeps=proto.simulation.substeps,
            control=proto.control,
        )

        # Uncertainty: one set of sources per env (each with its own generators).
        self.uncertainty_kwargs = uncertainty_kwargs(uncertainty)
        self._pose_sources = self._length_sources = self._centroid_sources = None
        if self.uncertainty_kwargs is not None:
            sets = [measurement_sources(**self.uncertainty_kwargs) for _ in range(n)]
            self._pose_sources = [s[0] for s in sets]
            self._length_sources = [s[1] for s in sets]
            self._centroid_sources = [s[2] for s in sets]
            for source in self._pose_sources:
                source.bind(proto.camera, proto.mechanism)
        self._base_pose = proto.camera_pose
        self._base_length_m = float(proto.mechanism.crank_length)

        # Per-env camera and calibration: (9, N) homographies, (N,) scales, (7, N) poses.
        self._h = np.repeat(np.array(proto._projection.h)[:, None], n, axis=1)
        self._mm = np.full(n, proto.mm_per_px)
        base = [getattr(self._base_pose, k) for k in POSE_KEYS]
        self._pose = np.repeat(np.array(base)[:, None], n, axis=1)
        self._offsets = np.zeros((len(POSE_OFFSETS), n))
        self._resamples = np.zeros(n, dtype=np.int64)
        self._in_frame = np.ones(n, dtype=bool)
        self._dl_mm = np.zeros(n)
        self._refresh_camera()

        self._np_randoms: list[np.random.Generator | None] = [None] * n
        self._cbuf = np.zeros((n, CENTROID_BLOCK, 3, 2))  # env-major: refilled in place
        self._cpos = np.full(n, CENTROID_BLOCK, dtype=np.int64)
        self._envs = np.arange(n)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._last_points = np.full((n, 4), np.nan)
        self._pivot_px = (np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64))  # P0 held
        self._obs: np.ndarray | None = None
        self._all = _read_only(np.ones(n, dtype=bool))
        self._health = PhysicsHealth(proto.mechanism)
        self._none = _read_only(np.zeros(n, dtype=bool))

    # ------------------------------------------------------------------ gym API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env (or those of ``options["reset_mask"]``); see the module docstring."""
        n = self.num_envs
        seeds = self._seeds(seed)
        options = dict(options or {})
        unknown = set(options) - set(_RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: {_RESET_OPTIONS}")
        mask = options.pop("reset_mask", None)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (n,) or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be booleans of shape ({n},) with a True value, "
                    f"got {mask.dtype} of shape {mask.shape}"
                )
            if self._obs is None:
                raise ValueError("the first reset() resets every env: drop 'reset_mask'")
        full = mask is None
        mask = self._all if full else mask
        self._reset_envs(mask, seeds, options, full=full)
        return self._observe_reset(mask, full=full)

    def _observe_reset(self, mask: np.ndarray, *, full: bool) -> tuple[np.ndarray, dict]:
        """The observations and info after :meth:`_reset_envs` reset the envs of ``mask``."""
        offsets = self._take_centroids(None if full else mask)
        obs, info = self._observe(self._batch.state, offsets)
        self._elapsed = np.where(mask, 0, self._elapsed)
        self._autoreset = np.where(mask, False, self._autoreset)
        if not full:
            obs = np.where(mask[:, None], obs, self._obs)
            info = _masked(info, mask)
        self._obs = obs
        return obs, info

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """One frame of every env (autoresets per ``autoreset_mode``)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        commands = self._commands(actions)
        mode = self.autoreset_mode
        again = self._autoreset
        if mode is AutoresetMode.DISABLED and again.any():
            raise RuntimeError(
                f"envs {np.flatnonzero(again)[:8].tolist()} ended; with autoreset_mode=DISABLED "
                "reset them first: reset(options={'reset_mask': ...})"
            )
        batch = self._batch
        state = (
            batch.step_speed(commands) if self.control == "speed" else batch.step_torque(commands)
        )
        restart = mode is AutoresetMode.NEXT_STEP and again.any()
        if restart:
            self._reset_envs(again, [None] * self.num_envs, {}, full=False)
            state = batch.state
        offsets = self._take_centroids(None)
        obs, info = self._observe(state, offsets)
        reward = self.prototype._reward(state)
        self._elapsed += 1
        if restart:
            self._elapsed[again] = 0
            reward = np.where(again, 0.0, reward)
        terminated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is None:
            truncated = terminated.copy()
        else:
            truncated = self._elapsed >= self.max_episode_steps
        done = terminated | truncated
        if mode is AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = obs[i]
            final_info = _masked(info, done)
            self._reset_envs(done, [None] * self.num_envs, {}, full=False)
            fresh = offsets
            if offsets is not None:
                fresh = offsets.copy()
                fresh[done] = self._take_centroids(done)[done]
            obs, info = self._observe(batch.state, fresh)
            self._elapsed[done] = 0
            info.update(final_obs=final_obs, _final_obs=done, final_info=final_info)
            info["_final_info"] = done
            done = self._none
        self._autoreset = done
        self._obs = obs
        return obs, reward, terminated, truncated, info

    def render(self) -> None:
        return None

    # ------------------------------------------------------------------ internals
    def _seeds(self, seed: Any) -> list[int | None]:
        n = self.num_envs
        if seed is None:
            return [None] * n
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [_check_seed(seed) + i for i in range(n)]
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed has {len(seeds)} entries; num_envs={n} needs one per env")
        return [None if s is None else _check_seed(s) for s in seeds]

    def _commands(self, actions: Any) -> np.ndarray:
        """(N,) speed commands [rad/s] or torques [N m] from (N, 1) actions."""
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape not in ((n, 1), (n,)):
            raise ValueError(f"actions must have shape ({n}, 1), got {np.shape(actions)}")
        a = a.reshape(n)
        finite = np.isfinite(a)
        if not finite.all():
            bad = np.flatnonzero(~finite)[:8]
            raise ValueError(
                f"actions of envs {bad.tolist()} are {a[bad].tolist()}: they must be finite; "
                "allowed range is [-1, 1]"
            )
        return self.prototype.command_for_action(a)

    def _reset_envs(
        self, mask: np.ndarray, seeds: list, options: dict[str, Any], *, full: bool
    ) -> None:
        """Draw the new episodes of the envs in ``mask`` (per env: the streams of the single
        env, in its order) and reset their physics."""
        n, proto = self.num_envs, self.prototype
        angle_opt = options.get("crank_angle")
        speed = options.get("crank_speed", proto.initial_crank_speed)
        speed = np.broadcast_to(np.asarray(speed, dtype=float), (n,))
        angles = np.zeros(n)
        if angle_opt is not None:
            angles[:] = np.broadcast_to(np.asarray(angle_opt, dtype=float), (n,))
        unc = self.uncertainty_kwargs is not None
        if unc:
            h, mm, pose = self._h.copy(), self._mm.copy(), self._pose.copy()
            offsets, resamples = self._offsets.copy(), self._resamples.copy()
            in_frame, dl_mm = self._in_frame.copy(), self._dl_mm.copy()
        for i in np.flatnonzero(mask):
            s = seeds[i]
            if s is not None or self._np_randoms[i] is None:
                self._np_randoms[i] = seeding.np_random(s)[0]
            if unc:
                sources = (self._pose_sources[i], self._length_sources[i])
                for source in (*sources, self._centroid_sources[i]):
                    source.seed(s)
                if s is not None:
                    self._cpos[i] = CENTROID_BLOCK  # a new stream: drop the drawn block
                cam_pose, off, resamples[i], in_frame[i] = sources[0].draw()
                proto.set_camera_pose(cam_pose)
                dl_mm[i] = sources[1].draw()
                proto.set_calibration_length(self._base_length_m + dl_mm[i] / 1000.0)
                h[:, i], mm[i] = proto._projection.h, proto.mm_per_px
                pose[:, i] = [getattr(cam_pose, k) for k in POSE_KEYS]
                offsets[:, i] = [off[k] for k in POSE_OFFSETS]
            if angle_opt is None:
                angles[i] = self._np_randoms[i].uniform(0.0, 2.0 * np.pi)
        if unc:
            self._h, self._mm, self._pose = h, mm, pose
            self._offsets, self._resamples, self._in_frame, self._dl_mm = (
                offsets, resamples, in_frame, dl_mm,
            )  # fmt: skip
            self._refresh_camera()
        self._batch.reset(angles, speed, 0.0, mask=None if full else mask)
        self._last_points = np.where(mask[:, None], np.nan, self._last_points)
        self._pivot_px = tuple(np.where(mask, 0, h) for h in self._pivot_px)

    def _refresh_camera(self) -> None:
        """The batched projection and the info arrays of the cameras in force (new arrays,
        so infos handed out before keep their values)."""
        proto = self.prototype
        self._projection = PlaneProjection(  # a pose moves the camera, the lens stays
            tuple(self._h), proto.width, proto.height, proto._projection.pivot_b,
            lens=proto._projection.lens,
        )  # fmt: skip
        self._camera_info = {k: _read_only(self._pose[j].copy()) for j, k in enumerate(POSE_KEYS)}
        self._mm_info = _read_only(self._mm.copy())
        report = {}
        if self._pose_sources is not None:
            report = {
                "camera_offset": {
                    k: _read_only(self._offsets[j].copy()) for j, k in enumerate(POSE_OFFSETS)
                },
                "pose_resamples": _read_only(self._resamples.copy()),
                "pose_in_frame": _read_only(self._in_frame.copy()),
                "crank_length_error_mm": _read_only(self._dl_mm.copy()),
            }
        self._report = report

    def _take_centroids(self, mask: np.ndarray | None) -> np.ndarray | None:
        """The next centroid offsets (N, 3, 2) [px] of every env (of ``mask``'s envs only; the
        others' rows are zero and their streams untouched), refilling blocks as needed."""
        if self._centroid_sources is None:
            return None
        pos, buf, sources = self._cpos, self._cbuf, self._centroid_sources
        if mask is None:
            for i in np.flatnonzero(pos >= CENTROID_BLOCK):
                sources[i].draw(CENTROID_BLOCK, out=buf[i])
                pos[i] = 0
            first = pos[0]
            # Envs usually stay in step (same episode lengths): then a step is one slice.
            out = buf[:, first].copy() if (pos == first).all() else buf[self._envs, pos]
            pos += 1
            return out
        envs = np.flatnonzero(mask)
        for i in envs[pos[envs] >= CENTROID_BLOCK]:
            sources[i].draw(CENTROID_BLOCK, out=buf[i])
            pos[i] = 0
        out = np.zeros((self.num_envs, 3, 2))
        out[envs] = buf[envs, pos[envs]]
        pos[envs] += 1
        return out

    def _observe(self, state: BatchState, offsets: np.ndarray | None):
        """Observations (N, 4) float32 and the batched info, as the single env's."""
        proto = self.prototype
        p1, p2 = state.p1, state.p2
        true = self._projection.joints(p1[:, 0], p1[:, 1], p2[:, 0], p2[:, 1])
        offsets_px = None
        if offsets is not None:  # six contiguous (N,) rows: du1, dv1, ..., dv3
            offsets_px = tuple(offsets.reshape(self.num_envs, 6).T.copy())
        m = measure(
            true, width=proto.width, height=proto.height, mm_per_px=self._mm,
            offsets_px=offsets_px, undistort=proto._undistort, pivot_px=self._pivot_px,
        )  # fmt: skip
        self._pivot_px = m.pivot_px
        points = np.stack(m.points, -1)
        if proto.lost_marker == "hold":
            points = np.where(np.isnan(points), self._last_points, points)
        self._last_points = points
        return points.astype(np.float32), self._info(state, true, m, points, offsets)

    def _info(self, state: BatchState, true: tuple, m: Any, points: Any, offsets: Any) -> dict:
        """The batched info of one step, every entry with its ``_key`` mask (numpy arrays, or
        the torch backend's tensors)."""
        a = self._all
        info = _batch_info(
            state, true, m, points, camera={**self._camera_info, **{"_" + k: a for k in POSE_KEYS}},
            mm_per_px=self._mm_info, health=self._health,
        )  # fmt: skip
        info["crank"].update({"_" + k: a for k in ("angle", "speed", "acceleration")})
        if self._pose_sources is not None:
            unc = {
                **self._report,
                "camera_offset": {
                    **self._report["camera_offset"],
                    **{"_" + k: a for k in POSE_OFFSETS},
                },
                "centroid_offsets_px": offsets,
            }
            unc.update({"_" + k: a for k in list(unc)})
            info["uncertainty"] = unc
        info.update({"_" + k: a for k in list(info)})
        return info


def _masked(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """``info`` restricted to the envs of ``mask``, as Gymnasium's ``_add_info`` builds it: the
    other envs' entries zero (None for objects) and every ``_key`` mask equal to ``mask``."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _masked(value, mask)
        else:
            arr = np.asarray(value)
            shape = (-1,) + (1,) * (arr.ndim - 1)
            fill = None if arr.dtype == object else 0
            out[key] = np.where(mask.reshape(shape), arr, np.array(fill, dtype=arr.dtype))
        out["_" + key] = mask.copy()
    return out


def make_paper_vector_env(
    num_envs: int = 1, *, uncertainty: str | Mapping[str, Any] | None = "paper", **kwargs: Any
) -> FourBarVisionVectorEnv:
    """Vector entry point of ``FourBarVisionPaper-v0``: :class:`FourBarVisionVectorEnv` with
    the paper's uncertainty (Table 3 by default; the presets of
    :func:`~vsensor_env.envs.paper_v0.make_uncertain_env`)."""
    return FourBarVisionVectorEnv(num_envs, uncertainty=uncertainty, **kwargs)
