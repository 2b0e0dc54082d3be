"""Train, save, evaluate and deploy a virtual force sensor, in one readable file (CleanRL style).

    python examples/train_sensor.py --smoke                 # seconds: a short Dataset 2
    python examples/train_sensor.py --data ds2.npz --model gru --window 30

Steps: load (or generate) training data -> build a sensor (preprocessing + a zoo regressor)
-> train it through its preprocessing, so training sees what inference sees -> save ONE file
-> reload it and score it on Dataset 3 next to the built-in multibody sensor -> run it online
inside a Gymnasium env, where its streaming estimates equal its batch ones.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import zoo
from vsensor_env import datasets
from vsensor_env.apps.args import parse_dataclass_args
from vsensor_env.envs.wrappers import MeasurementUncertainty, MotionLawFollower
from vsensor_env.evaluation.metrics import common_finite_mask, force_metrics, metrics_table
from vsensor_env.physics.motion import Steps
from vsensor_env.sensors import (
    SensorPipeline,
    VirtualForceSensor,
    make_sensor,
    sensor_from_regressor,
)
from vsensor_env.sensors.training import train_sensor
from vsensor_env.uncertainty.tables import paper_test_kwargs


@dataclass
class Args:
    data: str = ""
    """dataset .npz from vsensor generate; empty: generate Dataset 2 here"""
    model: str = "gru"
    """zoo model: mlp, cnn1d or gru"""
    window: int = 30
    """frames per window"""
    preprocess: str = "self-calibrate"
    """none (the paper's protocol) or self-calibrate"""
    n_layers: int = 1
    n_neurons: int = 64
    lr: float = 3e-3
    batch_size: int = 256
    max_epochs: int = 200
    patience: int = 20
    time_budget: float = 600.0
    """wall-time cap on training [s] (the best epoch is kept)"""
    seed: int = 0
    threads: int = 1
    """torch threads (set on purpose: small networks run fastest on one)"""
    out: str = "runs/sensor.pt"
    """where to save the sensor file (its folder is created)"""
    smoke: bool = False
    """tiny run that finishes in seconds (CI)"""


# --smoke: a few seconds on one core; flags given on the command line still win
SMOKE = dict(window=10, n_neurons=16, max_epochs=3, patience=3, time_budget=30.0)
args = parse_dataclass_args(Args, description=__doc__.splitlines()[0], smoke=SMOKE)
torch.set_num_threads(args.threads)

# 1. Training data: per-frame points (n, 4) mm and true reactions (n, 4) N, in episodes.
if args.data:
    train = datasets.load(args.data)
else:
    seconds = 60.0 if args.smoke else 600.0
    train = datasets.generate(2, seed=args.seed, seconds=seconds, progress=False)
print(f"{len(train['time'])} training frames in {train['metadata']['episodes']} episodes")

# 2. The sensor: preprocessing steps + an unfitted regressor, for the data's linkage and fps.
regressor = zoo.make(
    args.model, n_layers=args.n_layers, n_neurons=args.n_neurons, lr=args.lr,
    batch_size=args.batch_size, max_epochs=args.max_epochs, patience=args.patience,
    seed=args.seed, threads=args.threads,
)  # fmt: skip
sensor = sensor_from_regressor(
    regressor, preprocess=args.preprocess, window=args.window,
    mechanism=datasets.dataset_mechanism(train), frame_rate=datasets.dataset_frame_rate(train),
)  # fmt: skip

# 3. Train through the preprocessing (the self-calibration runs per episode, as at inference).
t0 = time.perf_counter()
train_sensor(sensor, train, time_budget_s=args.time_budget, source="training data")
print(f"{sensor.name}: {sensor.info['epochs']} epochs in {time.perf_counter() - t0:.1f} s")

# 4. One file: architecture, weights, scalers, preprocessing, mechanism, frame rate, versions.
Path(args.out).parent.mkdir(parents=True, exist_ok=True)
sensor.save(args.out)
sensor = SensorPipeline.load(args.out)
print(f"saved and reloaded {args.out}: {sensor.to_dict()['steps']}")

# 5. Score it on Dataset 3 (the paper's test), next to the multibody sensor, on the same frames.
test = datasets.generate(3, seed=args.seed + 2, progress=False)
preds = {
    sensor.name: sensor.predict_dataset(test),
    "multibody-cal": make_sensor("multibody-cal").predict_dataset(test),
}
mask = common_finite_mask(*preds.values())
results = {k: force_metrics(test["reactions"][mask], v[mask]) for k, v in preds.items()}
print(metrics_table(results, "nrmse_pct"))

# 6. Deploy: the same file inside a Gymnasium loop; streaming equals the batch path.
env = MotionLawFollower(
    MeasurementUncertainty(gym.make("FourBarVision-v0").unwrapped, **paper_test_kwargs()), Steps()
)
env = VirtualForceSensor(env, sensor=args.out)
obs, info = env.reset(seed=1)
points, online = [info["points"]], [info["reactions_estimate"]]  # the float64 measurement
t0 = time.perf_counter()
for _ in range(300):
    obs, _, _, _, info = env.step(None)
    points.append(info["points"])
    online.append(info["reactions_estimate"])
dt = (time.perf_counter() - t0) / 300
offline = sensor.predict(np.array(points))
np.testing.assert_array_equal(np.array(online), offline)
print(f"streamed 300 frames through VirtualForceSensor, {dt * 1e6:.0f} us per step; equal to batch")
