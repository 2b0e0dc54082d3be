"""Train PPO (Stable-Baselines3) to follow a crank-speed profile with a torque motor.

CleanRL-style: one readable file, run top to bottom. The task is ``FourBarVisionSpeedTracking-v0``
(:mod:`vsensor_env.rl`): the agent sees only the camera (stacked tracked points, the crank angle
and speed measured from them) and the target speed, and sets the crank motor torque; the reward
penalises the speed error and the ground reactions.

    python examples/sb3_speed_tracking.py                 # ~100k steps, a couple of minutes
    python examples/sb3_speed_tracking.py --smoke         # a few seconds, for CI
    python examples/sb3_speed_tracking.py --save ppo.zip  # keep the policy

It prints the trained policy's mean return against a zero-torque and a random policy on the same
seeded evaluation episodes (same target profiles).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass


@dataclass
class Args:
    total_timesteps: int = 100_000
    """environment steps of training"""
    n_envs: int = 8
    """parallel envs (in one process: the env is cheap, PPO's update dominates)"""
    n_steps: int = 256
    """steps per env per rollout"""
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 1e-3
    gamma: float = 0.95
    """short horizon: the speed error responds within a few frames"""
    gae_lambda: float = 0.95
    log_std_init: float = -1.0
    """initial policy std exp(-1) ~ 0.37 of the torque range: explores without spinning away"""
    eval_episodes: int = 10
    episode_seconds: float = 5.0
    reaction_penalty: float = 0.01
    seed: int = 0
    threads: int = 1
    """torch threads, set on purpose (small nets: more threads only add overhead)"""
    save: str = ""
    """path of the trained policy (.zip); empty: do not save"""
    smoke: bool = False
    """tiny run for CI: checks the pipeline, not the learning"""


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        if f.type in ("bool", bool):
            parser.add_argument(f"--{f.name.replace('_', '-')}", action="store_true")
        else:
            kind = {"int": int, "float": float, "str": str}[str(f.type)]
            parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default)
    args = Args(**vars(parser.parse_args(argv)))
    if args.smoke:
        args.total_timesteps, args.n_envs, args.n_steps = 512, 2, 128
        args.batch_size, args.n_epochs, args.eval_episodes = 64, 1, 1
        args.episode_seconds = 1.0
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from vsensor_env.apps.rl import evaluate_policy
    from vsensor_env.envs.speed_tracking_v0 import make_speed_tracking_env

    torch.set_num_threads(args.threads)
    env_kwargs = {
        "episode_seconds": args.episode_seconds,
        "reaction_penalty": args.reaction_penalty,
    }

    # 1. Training envs: n_envs copies in this process, seeded seed .. seed + n_envs - 1.
    vec_env = make_vec_env(
        make_speed_tracking_env, n_envs=args.n_envs, seed=args.seed, env_kwargs=env_kwargs
    )

    # 2. PPO with a small MLP policy.
    model = PPO(
        "MlpPolicy",
        vec_env,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        policy_kwargs={"net_arch": [64, 64], "log_std_init": args.log_std_init},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.total_timesteps)
    train_s = time.perf_counter() - start
    if args.save:
        model.save(args.save)

    # 3. Evaluation on seeded episodes that training never used (seed 10_000 + i).
    eval_env = make_speed_tracking_env(**env_kwargs)
    rng = np.random.default_rng(args.seed)
    policies = {
        "trained": lambda obs: model.predict(obs, deterministic=True)[0],
        "zero": lambda obs: np.zeros(1, np.float32),
        "random": lambda obs: rng.uniform(-1.0, 1.0, 1).astype(np.float32),
    }
    print(
        f"PPO, {args.total_timesteps} steps in {train_s:.1f} s "
        f"({args.total_timesteps / train_s:.0f} steps/s, {args.threads} torch thread(s))"
    )
    print(f"mean return over {args.eval_episodes} episode(s) of {args.episode_seconds} s:")
    for name, policy in policies.items():
        mean, std, _ = evaluate_policy(policy, eval_env, args.eval_episodes, seed=10_000)
        print(f"  {name:8s} {mean:9.2f} +- {std:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
