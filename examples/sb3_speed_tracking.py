"""Train PPO (Stable-Baselines3) to follow a crank-speed profile with a torque motor.

CleanRL-style: one readable file, run top to bottom. The task is ``FourBarVisionSpeedTracking-v0``
(:mod:`vsensor_env.envs.speed_tracking_v0`), made with ``gym.make``: the agent sees only the
camera (stacked tracked points, the crank angle and speed measured from them) and the target
speed, and sets the crank motor torque; the reward penalises the speed error and the ground
reactions. Evaluation is stable-baselines3's own ``evaluate_policy``.

    python examples/sb3_speed_tracking.py                 # ~100k steps, a couple of minutes
    python examples/sb3_speed_tracking.py --smoke         # a few seconds, for CI
    python examples/sb3_speed_tracking.py --save ppo.zip  # keep the policy

It prints the trained policy's mean return against a zero-torque and a random policy on the same
seeded evaluation episodes (same target profiles).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from vsensor_env.apps.args import parse_dataclass_args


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
    # --smoke: tiny sizes; flags given on the command line still win
    return parse_dataclass_args(
        Args,
        argv,
        description=__doc__.split("\n\n")[0],
        smoke=dict(
            total_timesteps=512,
            n_envs=2,
            n_steps=128,
            batch_size=64,
            n_epochs=1,
            eval_episodes=1,
            episode_seconds=1.0,
        ),
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    import vsensor_env  # noqa: F401  (registers FourBarVisionSpeedTracking-v0)

    torch.set_num_threads(args.threads)
    env_id = "FourBarVisionSpeedTracking-v0"
    # gym.make's own time limit, in frames (60 fps), and the task's reward weight
    env_kwargs = {
        "max_episode_steps": round(args.episode_seconds * 60),
        "reaction_penalty": args.reaction_penalty,
    }

    # 1. Training envs: n_envs copies of gym.make(env_id) in this process, seeds seed + i.
    vec_env = make_vec_env(env_id, n_envs=args.n_envs, seed=args.seed, env_kwargs=env_kwargs)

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

    # 3. Evaluation with SB3's evaluate_policy on episodes that training never used: the eval
    #    env is re-seeded (10_000) before each policy, so all see the same target profiles.
    eval_env = make_vec_env(env_id, n_envs=1, env_kwargs=env_kwargs)
    space = gym.make(env_id).action_space
    space.seed(args.seed)

    class Baseline:
        """A policy that ignores what it sees: SB3's predict() signature."""

        def __init__(self, act):
            self.act = act

        def predict(self, obs, state=None, episode_start=None, deterministic=False):
            return np.stack([self.act() for _ in range(len(obs))]), state

    policies = {
        "trained": model,
        "zero": Baseline(lambda: np.zeros(space.shape, space.dtype)),
        "random": Baseline(space.sample),
    }
    print(
        f"PPO, {args.total_timesteps} steps in {train_s:.1f} s "
        f"({args.total_timesteps / train_s:.0f} steps/s, {args.threads} torch thread(s))"
    )
    print(f"mean return over {args.eval_episodes} episode(s) of {args.episode_seconds} s:")
    for name, policy in policies.items():
        eval_env.seed(10_000)
        mean, std = evaluate_policy(policy, eval_env, n_eval_episodes=args.eval_episodes)
        print(f"  {name:8s} {mean:9.2f} +- {std:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
