"""``vsensor evaluate``: accuracy of a trained zoo model, or of the multibody sensor, on a
dataset: per-force RMSE (paper Table 6 layout), NRMSE, R^2 and MAE, as markdown and JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="per-force RMSE/NRMSE/R2/MAE of a model or the multibody sensor on a dataset",
        description=__doc__,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--model", help="zoo checkpoint (.pt) to evaluate")
    what.add_argument(
        "--estimator",
        choices=["multibody", "multibody-cal"],
        help="a baseline instead of a model (multibody-cal: with the camera self-calibration)",
    )
    p.add_argument("--data", required=True, help="dataset file (e.g. Dataset 3, .npz)")
    p.add_argument(
        "--window",
        type=int,
        default=None,
        help="frames per window (default: the model's own; must match it)",
    )
    p.add_argument(
        "--preprocess",
        choices=["auto", "none", "self-calibrate"],
        default="auto",
        help="input preprocessing; auto reads MODEL.json next to the checkpoint "
        "(written by `vsensor reproduce`), else none",
    )
    p.add_argument(
        "--cutoff-hz", type=float, default=None, help="multibody sensor low-pass cutoff [Hz]"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument(
        "--out", default=None, help="folder for metrics.md and metrics.json (default: print only)"
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from vsensor_env import datasets
    from vsensor_env.apps.reproduce import frame_rate_of, mechanism_of, predict_frames
    from vsensor_env.evaluation.metrics import (
        common_finite_mask,
        force_metrics,
        metrics_table,
        write_metrics,
    )
    from vsensor_env.sensors.multibody import DEFAULT_CUTOFF_HZ, MultibodySensor

    path = Path(args.data)
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist")
    data = datasets.load(path)
    meta: dict = {"data": str(path)}
    if args.model:
        import torch

        import zoo

        if args.threads < 1:
            raise ValueError(f"--threads={args.threads} must be at least 1")
        torch.set_num_threads(args.threads)
        model = zoo.load(args.model)
        if args.window is not None and args.window != model.window_:
            raise ValueError(
                f"--window={args.window} but the model was trained on {model.window_}-frame "
                "windows; leave --window out or pass that value"
            )
        preprocess = args.preprocess
        if preprocess == "auto":
            side = Path(args.model).with_suffix(".json")
            preprocess = (
                json.loads(side.read_text()).get("preprocess", "none") if side.is_file() else "none"
            )
        pred = predict_frames(model, data, calibrate=preprocess == "self-calibrate")
        label = Path(args.model).stem
        meta.update(model=str(args.model), window=int(model.window_), preprocess=preprocess)
    else:
        cutoff = DEFAULT_CUTOFF_HZ if args.cutoff_hz is None else args.cutoff_hz
        sensor = MultibodySensor(
            mechanism_of(data),
            frame_rate=frame_rate_of(data),
            cutoff_hz=cutoff,
            self_calibrate=args.estimator == "multibody-cal",
        )
        pred = sensor.predict_points(data["points"])
        label = args.estimator
        meta.update(sensor.to_dict())
    ref = np.asarray(data["reactions"], dtype=float)
    mask = common_finite_mask(pred)
    results = {label: force_metrics(ref[mask], pred[mask])}
    meta["evaluated_frames"] = int(mask.sum())
    for metric in ("rmse", "nrmse_pct", "r2", "mae"):
        print(metrics_table(results, metric))
        print()
    if args.out:
        md, js = write_metrics(args.out, results, title=f"{label} on {path.name}", meta=meta)
        print(f"wrote {md} and {js}")
    return 0
