"""stable-baselines3's ``VecEnv`` interface over the native vector env (one process, numpy).

SB3 algorithms take a ``stable_baselines3.common.vec_env.VecEnv``: ``reset() -> obs``,
``step(actions) -> (obs, rewards, dones, infos)`` with ``infos`` a list of one dict per env, and
done envs reset in the same step, their last observation in
``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]`` set when the time
limit (not a termination) ended them. :class:`SB3VecEnv` is that interface over a
:class:`~vsensor_env.envs.vector.FourBarVisionVectorEnv` in Gymnasium's ``SAME_STEP``
autoreset mode, so PPO and friends train on N linkages stepped by one numpy call::

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor
    from vsensor_env.envs.sb3 import SB3VecEnv

    venv = VecMonitor(SB3VecEnv.make("FourBarVisionPaper-v0", num_envs=256, seed=0))
    PPO("MlpPolicy", venv).learn(100_000)

Per-env info dicts are what SB3 needs, and building them is a Python loop over the envs:
only ``terminal_observation`` and ``TimeLimit.truncated`` (done envs) are filled unless
``info_keys`` names top-level keys of the vector env's info to copy per env (costs O(N) per
key and step). ``seed(s)`` and ``set_options`` apply at the next ``reset()``, as in SB3.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from vsensor_env._extras import require_extra
from vsensor_env.envs.vector import FourBarVisionVectorEnv

VecEnv = require_extra(
    "stable_baselines3.common.vec_env", what="vsensor_env.envs.sb3 (SB3VecEnv)"
).VecEnv

__all__ = ["SB3VecEnv"]


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over a :class:`FourBarVisionVectorEnv` (module docstring).

    Arguments:
        venv: the vector env; its ``autoreset_mode`` must be ``SAME_STEP`` (SB3's convention),
            which :meth:`make` sets.
        info_keys: top-level info keys copied into each env's info dict (default none).
    """

    def __init__(self, venv: FourBarVisionVectorEnv, *, info_keys: Sequence[str] = ()) -> None:
        base = getattr(venv, "unwrapped", venv)
        if not isinstance(base, FourBarVisionVectorEnv):
            raise ValueError(
                f"SB3VecEnv needs a FourBarVisionVectorEnv (gym.make_vec of a FourBarVision id), "
                f"got {type(venv).__name__}"
            )
        if base.autoreset_mode is not AutoresetMode.SAME_STEP:
            raise ValueError(
                f"SB3VecEnv needs autoreset_mode=SAME_STEP (SB3 resets done envs in the step), "
                f"got {base.autoreset_mode}; build the env with SB3VecEnv.make(...) or "
                "gym.make_vec(..., autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)"
            )
        self.venv = venv
        self.info_keys = tuple(info_keys)
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    @classmethod
    def make(
        cls,
        env_id: str = "FourBarVision-v0",
        num_envs: int = 64,
        *,
        seed: int | None = None,
        info_keys: Sequence[str] = (),
        **kwargs: Any,
    ) -> SB3VecEnv:
        """``gym.make_vec(env_id, num_envs, autoreset_mode=SAME_STEP, **kwargs)`` wrapped; with
        ``seed``, the first reset seeds env i with ``seed + i``."""
        venv = gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        )
        env = cls(venv, info_keys=info_keys)
        if seed is not None:
            env.seed(seed)
        return env

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        options = self._options[0]
        if any(o != options for o in self._options):
            raise ValueError("SB3VecEnv takes one options dict for every env (set_options(dict))")
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, info = self.venv.reset(seed=seeds, options=dict(options) or None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = self._per_env(info)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_async(actions) must come before step_wait()")
        actions, self._actions = self._actions, None
        obs, reward, terminated, truncated, info = self.venv.step(
            actions.reshape(self.num_envs, -1)
        )
        dones = terminated | truncated
        infos = self._per_env(info)
        if dones.any():
            final = info["final_obs"]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = final[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The vector env's attribute, once per requested env (they share it)."""
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError("the envs of a native vector env share their attributes: set all")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        raise NotImplementedError(
            "a native vector env has no per-env objects; call the method on SB3VecEnv.venv"
        )

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    # ------------------------------------------------------------------ internals
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return list(indices)

    def _per_env(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            values = info[key]
            for i, d in enumerate(infos):
                d[key] = _row(values, i)
        return infos


def _row(value: Any, i: int) -> Any:
    """Env ``i``'s entry of a batched info value (nested dicts without their ``_key`` masks)."""
    if isinstance(value, dict):
        return {k: _row(v, i) for k, v in value.items() if not k.startswith("_")}
    return value[i]
