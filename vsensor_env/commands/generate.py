"""``vsensor generate``: write the paper's Dataset 1, 2 or 3 to a ``.npz`` file.

Examples::

    vsensor generate --dataset 2 --out data/d2.npz            # 3000 s, Table 3, ~10 s
    vsensor generate --dataset 3 --out data/d3.npz --seed 1   # 15 s steps law, Table 5
    vsensor generate --dataset 2 --out d2_px.npz --mode pixels --seconds 60 --workers 2
    vsensor generate --dataset 2 --machine machine.toml --out mine_d2.npz   # your machine
    vsensor generate --dataset 2 --out data/d2.npz --physics analytic   # closed form, ~1 s
    vsensor generate --dataset 2 --out d2r.npz --training-law randomised   # steps, chirps, ...

See :mod:`vsensor_env.datasets` for the contents and the file format.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from vsensor_env.commands._io import add_deprecated_alias, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "generate",
        help="generate Dataset 1, 2 or 3 of the paper",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--dataset",
        type=int,
        choices=(1, 2, 3),
        required=True,
        help="1: ideal training, 2: Table 3 uncertainties, 3: Table 5 test",
    )
    p.add_argument("--out", type=Path, required=True, help="output file (.npz)")
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the training law and of every draw (default 0)"
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="duration in s (default: the paper's 3000, 3000, 15)",
    )
    p.add_argument(
        "--episode-seconds",
        type=float,
        default=None,
        help="episode length in s (default: 30 for Dataset 2, one episode otherwise)",
    )
    p.add_argument(
        "--workers", type=int, default=1, help="processes to spread the episodes over (default 1)"
    )
    p.add_argument(
        "--mode",
        choices=("points", "pixels"),
        default="points",
        help="points: analytic projection (fast); pixels: render + HSV tracking",
    )
    p.add_argument(
        "--physics",
        choices=("pymunk", "analytic"),
        default=None,
        help="physics backend (default the env's: pymunk; analytic: closed form, ~10x faster)",
    )
    p.add_argument(
        "--training-law",
        choices=("paper", "randomised"),
        default="paper",
        help="Datasets 1-2: the paper's multi-sine, or randomised multi-sines, steps, chirps "
        "and ramps (0.4-3.2 rev/s, up to 90 rad/s^2)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    add_quiet_argument(p)
    add_deprecated_alias(p, "--no-progress", "--quiet", flag=True)
    add_machine_argument(p)


def run(args: argparse.Namespace) -> int:
    from vsensor_env import datasets
    from vsensor_env.commands._io import check_output

    out: Path = check_output(args.out, force=args.force, inputs={"--machine": args.machine})
    if args.seed < 0:
        raise ValueError(f"--seed {args.seed} must be a non-negative integer")
    machine = machine_from_args(args)
    start = time.perf_counter()
    data = datasets.generate(
        args.dataset, seed=args.seed, seconds=args.seconds, episode_seconds=args.episode_seconds,
        mode=args.mode, workers=args.workers, progress=not args.quiet,
        physics=args.physics, training_law=args.training_law, machine=machine,
    )  # fmt: skip
    generated = time.perf_counter() - start
    # Checked again at commit time: a run that wrote --out meanwhile is never replaced.
    datasets.save(out, data, overwrite=args.force)
    meta = data["metadata"]
    size_mb = out.stat().st_size / 1e6
    print(
        f"wrote {out}: dataset {meta['dataset']}, {meta['frames']} frames, "
        f"{meta['episodes']} episode(s), mode {args.mode}, seed {args.seed}"
        + (f", machine {machine.name!r}" if machine is not None else "")
        + "; "
        f"generated in {generated:.1f} s, {size_mb:.1f} MB"
    )
    return 0
