"""``vsensor perf rl``: train PPO on the speed-tracking task and compare it with baselines.

Trains Stable-Baselines3 PPO on ``FourBarVisionSpeedTracking-v0`` on the CPU (at most 200k
steps) and prints the trained policy's mean return against a zero-torque policy and a uniformly
random policy over the same seeded evaluation episodes (same target profiles and start angles),
plus the training wall time. Exit status 1 when the trained policy does not beat both baselines
by ``--margin`` (a fraction of the better baseline's |return|).
"""

from __future__ import annotations

import argparse
import time

__all__ = [
    "MAX_STEPS",
    "build_parser",
    "main",
]

MAX_STEPS = 200_000


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_deprecated_alias

    p = argparse.ArgumentParser(prog="vsensor perf rl", description=__doc__)
    p.add_argument("--steps", type=int, default=60_000, help=f"training steps (<= {MAX_STEPS})")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per policy")
    p.add_argument("--num-envs", type=int, default=8, help="training envs (in-process)")
    add_deprecated_alias(p, "--n-envs", "--num-envs", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument(
        "--margin",
        type=float,
        default=0.5,
        help="required improvement over the better baseline, as a fraction of its |return|",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not 1 <= args.steps <= MAX_STEPS:
        raise ValueError(f"--steps={args.steps} must be in 1..{MAX_STEPS}")
    if args.episodes < 1 or args.num_envs < 1 or args.threads < 1:
        raise ValueError("--episodes, --num-envs and --threads must be >= 1")
    if not 0 <= args.margin < 1:
        raise ValueError(f"--margin={args.margin} must be in [0, 1)")

    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from vsensor_env.apps.rl import evaluate_policy, speed_tracking_rms
    from vsensor_env.envs.speed_tracking_v0 import TASK_ID, make_speed_tracking_env

    torch.set_num_threads(args.threads)
    vec_env = make_vec_env(make_speed_tracking_env, n_envs=args.num_envs, seed=args.seed)
    # The tuned settings of examples/sb3_speed_tracking.py.
    model = PPO(
        "MlpPolicy",
        vec_env,
        n_steps=256,
        batch_size=256,
        n_epochs=10,
        learning_rate=1e-3,
        gamma=0.95,
        gae_lambda=0.95,
        policy_kwargs={"net_arch": [64, 64], "log_std_init": -1.0},
        seed=args.seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    train_s = time.perf_counter() - start

    env = make_speed_tracking_env()
    rng = np.random.default_rng(args.seed)
    results, rms = {}, {}
    for name, policy in (
        ("trained", lambda obs: model.predict(obs, deterministic=True)[0]),
        ("zero", lambda obs: np.zeros(1, np.float32)),
        ("random", lambda obs: rng.uniform(-1.0, 1.0, 1).astype(np.float32)),
    ):
        results[name] = evaluate_policy(policy, env, args.episodes, seed=10_000)[:2]
        rms[name] = speed_tracking_rms(policy, env, args.episodes, seed=10_000)

    print(f"{TASK_ID}: PPO, {args.steps} steps, {args.num_envs} envs, {args.threads} thread(s)")
    print(f"training wall time: {train_s:.1f} s ({args.steps / train_s:.0f} steps/s)")
    print(
        f"mean return over {args.episodes} episodes of 5 s = 300 steps "
        "(per-step reward in [-1, 0]):"
    )
    for name, (mean, std) in results.items():
        print(f"  {name:8s} {mean:9.2f} +- {std:.2f}   RMS speed error {rms[name]:7.3f} rev/s")
    best_baseline = max(results["zero"][0], results["random"][0])
    needed = best_baseline + args.margin * abs(best_baseline)
    ok = results["trained"][0] > needed
    print(
        f"trained beats both baselines by >= {args.margin:.0%}: {'yes' if ok else 'NO'} "
        f"(needs > {needed:.2f})"
    )
    return 0 if ok else 1
