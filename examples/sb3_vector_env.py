"""Train PPO (Stable-Baselines3) on hundreds of linkages stepped by the native vector env.

CleanRL-style: one readable file, run top to bottom. ``gym.make_vec("FourBarVisionPaper-v0",
num_envs=N)`` steps N linkages (analytic physics, the paper's thirteen uncertainty sources) in
one numpy call; :class:`vsensor_env.envs.sb3.SB3VecEnv` gives it SB3's ``VecEnv`` interface.
The task is the env's default reward: hold the crank at 2 rev/s with a speed command, here
with a penalty on the ground reactions, seeing only the camera's noisy points.

    python examples/sb3_vector_env.py              # 256 envs, ~200k steps, under a minute
    python examples/sb3_vector_env.py --smoke      # a few seconds, for CI

It prints the env's throughput, then the trained policy's mean return against a random policy
and the constant 2 rev/s command (exact speed, but no relief of the reactions) on the same
seeded evaluation episodes.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from vsensor_env.apps.args import parse_dataclass_args


@dataclass
class Args:
    env_id: str = "FourBarVisionPaper-v0"
    num_envs: int = 256
    """linkages stepped together (one process, one numpy call per step)"""
    total_timesteps: int = 200_000
    n_steps: int = 32
    """steps per env per rollout: a rollout is num_envs * n_steps transitions"""
    batch_size: int = 2048
    n_epochs: int = 5
    learning_rate: float = 3e-3
    gamma: float = 0.9
    """short horizon: the speed command acts within one frame"""
    episode_steps: int = 300
    """frames per episode (5 s at 60 fps)"""
    reaction_penalty: float = 0.05
    log_std_init: float = -1.0
    eval_envs: int = 32
    seed: int = 0
    threads: int = 1
    """torch threads, set on purpose (small nets: more threads only add overhead)"""
    smoke: bool = False
    """tiny run for CI: checks the pipeline, not the learning"""


def parse_args(argv: list[str] | None = None) -> Args:
    # --smoke: tiny sizes; flags given on the command line still win
    return parse_dataclass_args(
        Args,
        argv,
        description=__doc__.split("\n\n")[0],
        smoke=dict(
            num_envs=16,
            total_timesteps=1024,
            n_steps=32,
            batch_size=256,
            n_epochs=1,
            episode_steps=40,
            eval_envs=4,
        ),
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    import vsensor_env  # noqa: F401  (registers the ids)
    from vsensor_env.envs.sb3 import SB3VecEnv

    torch.set_num_threads(args.threads)
    env_kwargs = {
        "max_episode_steps": args.episode_steps,
        "reaction_penalty": args.reaction_penalty,
    }

    # 1. The native vector env: throughput of the env alone, random actions.
    probe = gym.make_vec(args.env_id, num_envs=args.num_envs, **env_kwargs)
    probe.reset(seed=args.seed)
    actions = probe.action_space.sample()
    start = time.perf_counter()
    for _ in range(100):
        probe.step(actions)
    sps = 100 * args.num_envs / (time.perf_counter() - start)
    print(f"{args.env_id}, {args.num_envs} envs in one process: {sps:,.0f} env steps/s")

    # 2. PPO on the SB3 adapter (SAME_STEP autoreset, as SB3 expects), with episode stats.
    venv = VecMonitor(SB3VecEnv.make(args.env_id, args.num_envs, seed=args.seed, **env_kwargs))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        policy_kwargs={"net_arch": [64, 64], "log_std_init": args.log_std_init},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.total_timesteps)
    train_s = time.perf_counter() - start
    print(
        f"PPO, {model.num_timesteps} steps in {train_s:.1f} s "
        f"({model.num_timesteps / train_s:,.0f} steps/s with the updates)"
    )

    # 3. Evaluation: one episode on each of eval_envs linkages seeded apart from training.
    evaluation = gym.make_vec(args.env_id, num_envs=args.eval_envs, **env_kwargs)
    rng = np.random.default_rng(args.seed)
    hold = np.zeros((args.eval_envs, 1), np.float32)  # commands exactly 2 rev/s
    policies = {
        "trained": lambda obs: model.predict(obs, deterministic=True)[0],
        "2 rev/s": lambda obs: hold,
        "random": lambda obs: rng.uniform(-1, 1, (args.eval_envs, 1)).astype(np.float32),
    }
    print(f"mean return over {args.eval_envs} episode(s) of {args.episode_steps} steps:")
    for name, policy in policies.items():
        obs, _ = evaluation.reset(seed=10_000)
        total = np.zeros(args.eval_envs)
        for _ in range(args.episode_steps):
            obs, reward, _, _, _ = evaluation.step(policy(obs))
            total += reward
        print(f"  {name:10s} {total.mean():9.2f} +- {total.std():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
