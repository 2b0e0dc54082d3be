"""The native vector env on torch tensors: N four-bars stepped on a CPU or a GPU.

``gym.make_vec("FourBarVisionPaper-v0", num_envs=N, backend="torch", device="cuda")`` (or
:class:`FourBarVisionTorchVectorEnv` directly) is :class:`~vsensor_env.envs.vector.
FourBarVisionVectorEnv` with every per-step stage on torch tensors of the chosen device, by the
same code: the closed-form crank physics (``dynamics._loop`` and the Newton-Euler elimination
with torch's elementary functions, ``analytic.rk4_crank`` in torque control), the per-env
camera (:class:`~vsensor_env.vision.camera.PlaneProjection` with tensor coefficients), the
measurement chain (:func:`~vsensor_env.measurement.chain.measure`), the reward and the info.
Resets (the camera-pose and crank-length draws, one seeded generator per source per env) run on
the CPU as in the numpy env, and their results are copied to the device.

Random numbers (``rng``):

* ``"numpy"`` (the default on the CPU): the centroid offsets come from the numpy env's own
  per-env generators, in blocks of :data:`~vsensor_env.envs.vector.CENTROID_BLOCK` frames, so
  env ``i`` equals the numpy vector env's env ``i`` (and a single env seeded ``seed + i``) to
  float64 rounding (``tests/test_vector_torch.py``: 1e-9 relative over 1000 steps with every
  uncertainty source on).
* ``"torch"`` (the default on a GPU): the offsets are drawn on the device by one torch
  generator seeded from ``reset(seed=...)``: the same distributions without a host-to-device
  copy per block, but not env-by-env equal to the numpy streams.

``tensors=True`` returns observations, rewards, flags and infos as torch tensors on the device
(for torch-native RL loops, no copies); the default returns numpy arrays, the Gymnasium
``VectorEnv`` contract. ``dtype=torch.float32`` runs the closed form, the camera and the chain
in float32 (half the memory traffic on a GPU) while the integrated crank state stays float64
(in float32 the angle would drift ~1e-5 rad per second of simulated time); the reactions then
agree with float64 to about 1e-6 of their span (``tests/test_vector_torch.py``).

Limits: the four-bar linkage, an ideal lens (no distortion) and the autoreset modes
``NEXT_STEP`` (default) and ``DISABLED``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from vsensor_env.envs.vector import FourBarVisionVectorEnv, _masked
from vsensor_env.measurement.chain import measure
from vsensor_env.physics.analytic import TABLE_SIZE, BatchState, _crank_table, rk4_crank
from vsensor_env.physics.dynamics import _forces, _loop, _torch_fns
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import PlaneProjection
from zoo.base import resolve_device

__all__ = ["RNGS", "FourBarVisionTorchVectorEnv"]

#: The state fields computed per frame (time and the loop-closure error are known on the CPU).
_FIELDS = tuple(f.name for f in fields(BatchState))[1:-1]
#: Fields kept in float64 whatever the env's dtype (the integrated crank state and its drive).
_CRANK = ("crank_angle", "crank_speed", "crank_acceleration", "motor_torque")
_STATE = torch.float64

#: Where the per-frame random numbers come from (module docstring).
RNGS = ("numpy", "torch")


class FourBarVisionTorchVectorEnv(FourBarVisionVectorEnv):
    """:class:`FourBarVisionVectorEnv` with its per-step stages on torch tensors (module
    docstring).

    Arguments:
        num_envs, uncertainty, max_episode_steps, autoreset_mode, physics, env_kwargs: as
            :class:`FourBarVisionVectorEnv`.
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"`` or ``"auto"``.
        rng: ``"numpy"`` or ``"torch"``; default ``"numpy"`` on the CPU, ``"torch"`` elsewhere.
        tensors: return torch tensors instead of numpy arrays.
        dtype: ``torch.float64`` (default) or ``torch.float32``.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        device: str = "cpu",
        rng: str | None = None,
        tensors: bool = False,
        dtype: torch.dtype = torch.float64,
        uncertainty: str | Mapping[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        physics: str = "analytic",
        **env_kwargs: Any,
    ) -> None:
        super().__init__(
            num_envs, uncertainty=uncertainty, max_episode_steps=max_episode_steps,
            autoreset_mode=autoreset_mode, physics=physics, **env_kwargs,
        )  # fmt: skip
        self._check_supported(dtype)
        self.device = resolve_device(device)
        self.rng = rng if rng is not None else ("numpy" if self.device.type == "cpu" else "torch")
        if self.rng not in RNGS:
            raise ValueError(f"rng={rng!r} must be one of {RNGS}")
        self.tensors = bool(tensors)
        self.dtype = dtype
        self._like = {"dtype": dtype, "device": self.device}
        table = _crank_table(self.mechanism, TABLE_SIZE) if self.control == "torque" else None
        # The crank's integrated state (angle, speed) and the table that steers it stay float64
        # whatever ``dtype``: in float32 the angle would drift by ~1e-5 rad per second.
        self._table_t = None if table is None else tuple(self._tensor(a, _STATE) for a in table)
        self._generator: torch.Generator | None = None
        self._centroid_spec: tuple[torch.Tensor, torch.Tensor] | None = None
        self._state_t: BatchState | None = None
        self._frames = np.zeros(self.num_envs, dtype=np.int64)  # since each env's reset
        nan = torch.full((self.num_envs, 4), float("nan"), **self._like)
        self._last_points_t = nan
        zeros = torch.zeros(self.num_envs, **self._like)
        # The fixed pivot held while hidden: sums of P0's measured pixels and their count.
        self._pivot_t = (zeros, zeros.clone(), torch.zeros(self.num_envs, dtype=torch.int64,
                                                           device=self.device))  # fmt: skip

    def _check_supported(self, dtype: torch.dtype) -> None:
        if not isinstance(self.mechanism, FourBarMechanism):
            raise ValueError(
                f"the torch backend runs the four-bar only, not a {type(self.mechanism).__name__}"
                "; use the numpy vector env (backend='numpy')"
            )
        if self.prototype._projection.lens is not None:
            raise ValueError(
                "the torch backend needs an ideal lens (no distortion); use the numpy vector "
                "env (backend='numpy') for a camera with a lens"
            )
        if self.autoreset_mode is AutoresetMode.SAME_STEP:
            raise ValueError(
                "the torch backend supports autoreset_mode NEXT_STEP and DISABLED; use the numpy "
                "vector env for SAME_STEP"
            )
        if dtype not in (torch.float64, torch.float32):
            raise ValueError(f"dtype={dtype!r} must be torch.float64 or torch.float32")

    # ------------------------------------------------------------------ gym API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """As :meth:`FourBarVisionVectorEnv.reset`; also seeds the device generator."""
        if self.rng == "torch" and (seed is not None or self._generator is None):
            first = seed if isinstance(seed, int | np.integer) or seed is None else seed[0]
            self._generator = torch.Generator(device=self.device)
            if first is None:
                self._generator.seed()
            else:
                self._generator.manual_seed(int(first))
        return super().reset(seed=seed, options=options)

    def _observe_reset(self, mask: np.ndarray, *, full: bool) -> tuple[Any, dict[str, Any]]:
        self._adopt(mask)
        obs, info = self._observe_t(self._take_offsets(None if full else mask))
        self._elapsed = np.where(mask, 0, self._elapsed)
        self._autoreset = np.where(mask, False, self._autoreset)
        if not full:
            obs = torch.where(self._tensor(mask, torch.bool)[:, None], obs, self._obs_t)
            info = _masked_t(info, mask)
        self._obs_t = obs
        self._obs = obs  # marks the env as reset for the base class's checks
        return self._out(obs), self._out(info)

    def step(self, actions: Any) -> tuple[Any, Any, Any, Any, dict[str, Any]]:
        """One frame of every env on the device (autoresets per ``autoreset_mode``)."""
        if self._state_t is None:
            raise RuntimeError("call reset() before step()")
        again = self._autoreset
        if self.autoreset_mode is AutoresetMode.DISABLED and again.any():
            raise RuntimeError(
                f"envs {np.flatnonzero(again)[:8].tolist()} ended; with autoreset_mode=DISABLED "
                "reset them first: reset(options={'reset_mask': ...})"
            )
        commands = self._commands_t(actions)
        self._physics_step(commands)
        self._frames += 1
        restart = self.autoreset_mode is AutoresetMode.NEXT_STEP and again.any()
        if restart:
            self._reset_envs(again, [None] * self.num_envs, {}, full=False)
            self._adopt(again)
        obs, info = self._observe_t(self._take_offsets(None))
        target = self._tensor(self.prototype.target_speed.speed(info["time"]), _STATE)
        reward = self.prototype._reward(self._state_t, target)
        self._elapsed += 1
        if restart:
            self._elapsed[again] = 0
            reward = torch.where(self._tensor(again, torch.bool), 0.0, reward)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = (
            terminated.copy()
            if self.max_episode_steps is None
            else self._elapsed >= self.max_episode_steps
        )
        self._autoreset = terminated | truncated
        self._obs_t = obs
        return (self._out(obs), self._out(reward), self._out(terminated), self._out(truncated),
                self._out(info))  # fmt: skip

    # ------------------------------------------------------------------ internals
    def _tensor(self, value: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        arr = np.asarray(value)
        if not arr.flags.writeable:  # the numpy env's read-only info arrays: torch wants a copy
            arr = arr.copy()
        return torch.as_tensor(arr, dtype=dtype or self.dtype, device=self.device)

    def _out(self, value: Any) -> Any:
        """``value`` as the caller wants it: tensors on the device, or numpy arrays."""
        if isinstance(value, dict):
            return {k: self._out(v) for k, v in value.items()}
        if self.tensors:
            if not isinstance(value, np.ndarray):
                return value
            # A copy of the read-only info arrays: torch has no read-only tensors.
            return torch.as_tensor(value if value.flags.writeable else value.copy(),
                                   device=self.device)  # fmt: skip
        return value.cpu().numpy() if isinstance(value, torch.Tensor) else value

    def _adopt(self, mask: np.ndarray) -> None:
        """Take the state of the envs in ``mask`` from the numpy batch, which has just reset
        them on the CPU (so a reset state is the numpy env's to the bit); refresh the cameras."""
        numpy_state = self._batch.state
        fresh = BatchState(None, *(
            self._tensor(getattr(numpy_state, f), _STATE if f in _CRANK else None) for f in _FIELDS
        ), None)  # fmt: skip
        if self._state_t is None or mask.all():
            self._state_t = fresh
        else:
            new = self._tensor(mask, torch.bool)
            self._state_t = BatchState(None, *(
                torch.where(new if a.dim() == 1 else new[:, None], a, b)
                for a, b in ((getattr(fresh, f), getattr(self._state_t, f)) for f in _FIELDS)
            ), None)  # fmt: skip
        self._frames = np.where(mask, 0, self._frames)
        h = torch.as_tensor(self._h, **self._like)
        proto = self.prototype
        self._projection_t = PlaneProjection(
            tuple(h), proto.width, proto.height, proto._projection.pivot_b
        )
        self._mm_t = torch.as_tensor(self._mm, **self._like)
        self._last_points_t = self._last_points_t.masked_fill(
            self._tensor(mask, torch.bool)[:, None], float("nan")
        )
        new = self._tensor(mask, torch.bool)
        self._pivot_t = tuple(h.masked_fill(new, 0) for h in self._pivot_t)

    def _commands_t(self, actions: Any) -> torch.Tensor:
        """(N,) speed commands [rad/s] or torques [N m] from (N, 1) actions on the device."""
        n = self.num_envs
        if isinstance(actions, torch.Tensor):
            a = actions.to(dtype=_STATE, device=self.device)
            if tuple(a.shape) not in ((n, 1), (n,)):
                raise ValueError(f"actions must have shape ({n}, 1), got {tuple(a.shape)}")
            a = a.reshape(n)
            if not bool(torch.isfinite(a).all()):
                raise ValueError("actions must be finite; allowed range is [-1, 1]")
            return self.prototype.command_for_action(a)
        # numpy actions: the numpy env's own arithmetic
        return self._tensor(self._commands(actions), _STATE)

    def _physics_step(self, commands: torch.Tensor) -> None:
        """One frame of the analytic physics (:class:`AnalyticBatch`'s formulas) on tensors."""
        s, batch = self._state_t, self._batch
        if self.control == "speed":
            start = s.crank_speed
            accel = (commands - start) * batch.frame_rate
            angle = s.crank_angle + (0.5 * batch.frame_dt) * (start + commands)
            self._state_t = self._solve(angle, commands, accel)
            return
        theta, speed = rk4_crank(
            self._table_t, s.crank_angle, s.crank_speed, commands, h=batch.dt,
            substeps=batch.substeps,
        )  # fmt: skip
        if not bool(torch.isfinite(theta).all() & torch.isfinite(speed).all()):
            raise FloatingPointError(
                f"the crank state overflowed; torques that large need more substeps than "
                f"{batch.substeps} per frame"
            )
        self._state_t = self._forward(theta, speed, commands)

    def _solve(self, angle, speed, accel) -> BatchState:
        """The state at a crank state by the closed-form inverse dynamics on the device."""
        th, w, al = self._geometry_angle(angle), speed.to(self.dtype), accel.to(self.dtype)
        lp = _loop(self.mechanism, th, w, al, _torch_fns())
        fa, f12, f23, fb, tau = _forces(self.mechanism, lp, al)
        return self._pack(lp, angle, speed, accel, (fa, f12, f23, fb), tau.to(_STATE))

    def _geometry_angle(self, angle: torch.Tensor) -> torch.Tensor:
        """The crank angle for the closed form: as it is in float64; in float32 reduced to one
        revolution first (in float64), else an angle of hundreds of radians loses ~1e-4 rad."""
        if self.dtype == _STATE:
            return angle
        return torch.remainder(angle, 2.0 * math.pi).to(self.dtype)

    def _forward(self, theta, speed, tau) -> BatchState:
        """The state at a crank angle and speed under a torque: ``dynamics.forward_dynamics``
        (the forces are linear in the crank acceleration: one geometry pass at 0 and 1)."""
        unit = torch.tensor([0.0, 1.0], **self._like)[:, None]
        th, w = self._geometry_angle(theta), speed.to(self.dtype)
        lp = _loop(self.mechanism, th, w, unit, _torch_fns())
        fa, f12, f23, fb, t = _forces(self.mechanism, lp, unit)
        alpha = (tau.to(self.dtype) - t[0]) / (t[1] - t[0])

        def at(pair):
            return tuple(p[0] + alpha * (p[1] - p[0]) for p in pair)

        forces = (at(fa), at(f12), at(f23), at(fb))
        return self._pack(lp, theta, speed, alpha.to(_STATE), forces, tau)

    def _pack(self, lp, angle, speed, accel, forces, torque) -> BatchState:
        fa, f12, f23, fb = forces
        return BatchState(
            None,  # the time is known on the CPU (frames since each reset)
            angle, speed, accel,
            torch.stack([fa[0], fa[1], fb[0], fb[1]], -1),
            torch.stack(f12, -1), torch.stack(f23, -1), torque,
            torch.stack([lp.p1x, lp.p1y], -1),
            torch.stack([lp.p2x, lp.p2y], -1),
            None,
        )  # fmt: skip

    def _take_offsets(self, mask: Any) -> torch.Tensor | None:
        """Centroid offsets (N, 3, 2) [px] on the device (``rng``: numpy blocks or torch)."""
        if self._centroid_sources is None:
            return None
        if self.rng == "numpy":
            offsets = self._take_centroids(None if mask is None else np.asarray(mask))
            return torch.as_tensor(offsets, **self._like)
        if self._centroid_spec is None:  # every env's source has the same specs
            source = self._centroid_sources[0]
            self._centroid_spec = (self._tensor(source._shift), self._tensor(source._scale))
        shift, scale = self._centroid_spec
        z = torch.randn((self.num_envs, 6), generator=self._generator, **self._like)
        out = (shift + scale * z).reshape(-1, 3, 2)
        if mask is not None:
            out = out * self._tensor(np.asarray(mask))[:, None, None]
        return out

    def _observe_t(self, offsets: torch.Tensor | None) -> tuple[torch.Tensor, dict[str, Any]]:
        """Observations (N, 4) float32 and the info, as :meth:`FourBarVisionVectorEnv._observe`
        (``time``, ``loop_closure_error`` and the masks stay numpy: they are known here)."""
        proto, n, s = self.prototype, self.num_envs, self._state_t
        true = self._projection_t.joints(s.p1[:, 0], s.p1[:, 1], s.p2[:, 0], s.p2[:, 1])
        offsets_px = None if offsets is None else tuple(offsets.reshape(n, 6).T)
        m = measure(
            true, width=proto.width, height=proto.height, mm_per_px=self._mm_t,
            offsets_px=offsets_px, pivot_px=self._pivot_t,
        )  # fmt: skip
        self._pivot_t = m.pivot_px
        points = torch.stack(m.points, -1)
        if proto.lost_marker == "hold":
            points = torch.where(torch.isnan(points), self._last_points_t, points)
        self._last_points_t = points
        time_s = self._frames * self._batch.frame_dt
        zeros = np.zeros(n)
        host = BatchState(time_s, s.crank_angle, s.crank_speed, s.crank_acceleration,
                          s.reactions, s.joint_p1, s.joint_p2, s.motor_torque, s.p1, s.p2,
                          zeros)  # fmt: skip
        return points.to(torch.float32), self._info(host, true, m, points, offsets)


def _masked_t(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """:func:`~vsensor_env.envs.vector._masked` for an info holding tensors."""
    host = _to_numpy(info)
    return _masked(host, mask)


def _to_numpy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _to_numpy(v) for k, v in value.items()}
    return value.cpu().numpy() if isinstance(value, torch.Tensor) else value
