"""Reproduce the paper's section 3 in one readable file (CleanRL style: top to bottom).

    python examples/reproduce_paper.py --smoke          # seconds, for CI
    python examples/reproduce_paper.py                  # a few minutes (300 s datasets)
    python examples/reproduce_paper.py --seconds 3000 --max-epochs 1000 --patience 50  # paper

Steps: generate Datasets 1-3; train Model 1 (Dataset 1) and Model 2 (Dataset 2) with the
paper's Table 4 hyperparameters; run the multibody virtual sensor; compare RMSE (Table 6),
NRMSE and R^2 (Figure 10) on Dataset 3. ``vsensor reproduce`` does the same and more (our CNN
and GRU models, caching, figures, JSON report).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

import zoo
from vsensor_env import datasets
from vsensor_env.apps.args import parse_dataclass_args
from vsensor_env.evaluation.metrics import (
    PAPER_TABLE6_RMSE,
    common_finite_mask,
    force_metrics,
    metrics_table,
)
from vsensor_env.sensors import make_sensor, sensor_from_regressor
from vsensor_env.sensors.multibody import DEFAULT_CUTOFF_HZ


@dataclass
class Args:
    seed: int = 0
    """base seed; Dataset k uses seed + k - 1"""
    seconds: float = 300.0
    """length of Datasets 1 and 2 [s] (paper: 3000)"""
    max_epochs: int = 60
    """epoch limit of Models 1 and 2 (paper: 1000)"""
    patience: int = 10
    """early-stopping patience [epochs] (paper: 50)"""
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    """low-pass cutoff of the multibody sensor [Hz]"""
    threads: int = 1
    """torch threads (set on purpose: small MLPs are fastest on one)"""
    smoke: bool = False
    """tiny sizes that finish in seconds (CI)"""


def parse_args() -> Args:
    # --smoke: tiny sizes; flags given on the command line still win
    return parse_dataclass_args(
        Args,
        description=__doc__.splitlines()[0],
        smoke=dict(seconds=40.0, max_epochs=2, patience=2),
    )


args = parse_args()
torch.set_num_threads(args.threads)
t0 = time.perf_counter()

# 1. Datasets (paper 3.1-3.2): 1 ideal, 2 with Table 3 uncertainties, 3 the steps test law.
data = {
    k: datasets.generate(
        k, seed=args.seed + k - 1, seconds=args.seconds if k < 3 else None, progress=False
    )
    for k in (1, 2, 3)
}
test = data[3]
print(
    f"datasets ready in {time.perf_counter() - t0:.1f} s "
    f"({len(data[1]['time'])}, {len(data[2]['time'])}, {len(test['time'])} frames)"
)

# 2. Models 1 and 2: 5-frame MLPs with the Table 4 hyperparameters, as sensors that read the
#    points as measured (the paper's protocol: no preprocessing).
predictions: dict[str, np.ndarray] = {}
for label, preset, k in (("Model 1", "paper-model1", 1), ("Model 2", "paper-model2", 2)):
    p = zoo.preset(preset)
    model = zoo.make(
        p["model"],
        **p["params"],
        max_epochs=args.max_epochs,
        patience=args.patience,
        seed=args.seed,
        threads=args.threads,
    )
    sensor = sensor_from_regressor(model, preprocess="none", window=p["window"], name=label)
    sensor.fit(data[k]["points"], data[k]["reactions"], episode=data[k]["episode"])
    print(f"{label}: {model.history_['n_epochs']} epochs, t = {time.perf_counter() - t0:.1f} s")
    # Forces at every frame of Dataset 3; the first window - 1 frames have none (NaN).
    predictions[label] = sensor.predict_dataset(test)

# 3. The multibody virtual sensor (paper 3.3): angle -> filtered derivatives -> dynamics.
multibody = make_sensor("multibody", mechanism=datasets.dataset_mechanism(test),
                        cutoff_hz=args.cutoff_hz)  # fmt: skip
predictions["Multibody"] = multibody.predict_dataset(test)

# 4. Metrics on the same frames for everyone.
mask = common_finite_mask(*predictions.values())
ref = np.asarray(test["reactions"])[mask]
results = {name: force_metrics(ref, pred[mask]) for name, pred in predictions.items()}
print()
print(metrics_table(results, "rmse", reference=PAPER_TABLE6_RMSE))
print()
print(metrics_table(results, "nrmse_pct"))
print()
print(metrics_table(results, "r2"))
better = [
    f
    for f in results["Model 1"]
    if f != "mean" and results["Model 2"][f]["rmse"] < results["Model 1"][f]["rmse"]
]
print(
    f"\nModel 2 beats Model 1 on: {', '.join(better) or 'no force'} "
    f"(paper: all four). Total {time.perf_counter() - t0:.1f} s."
)
