"""``vsensor evaluate``: accuracy of a sensor on a dataset: per-force RMSE (paper Table 6
layout), NRMSE, R^2 and MAE, as markdown and JSON.

The sensor is a sensor file (``vsensor train`` writes them) or a built-in name
(``vsensor sensors`` lists them)::

    vsensor evaluate --sensor runs/gru-w30-cal.pt --data ds3.npz --out runs/eval
    vsensor evaluate --sensor multibody-cal --data ds3.npz
    vsensor evaluate --sensor kalman --data mine_d3.npz --machine machine.toml

For a sensor that reports a standard deviation (``kalman``, ``kalman-smoother``, ``multibody``,
``multibody-cal``), the calibration of that std is added per force on the frames that have one
(coverage of the 1- and 2-sigma intervals, their mean widths, the Gaussian NLL;
``vsensor_env.evaluation.metrics.calibration_metrics``), and ``--out`` also gets
``reliability.png``, the observed against nominal coverage.

Frames: every frame of each run where the sensor gives an estimate, from frame 0 (what a
user of the sensor gets), or from ``--warmup-frames N`` on; the scoring is the benchmark's own
(``vsensor_env.evaluation.metrics.score_estimates``) and the first line printed says which
frames were scored.

``--model`` and ``--estimator`` are the first release's names for ``--sensor`` (deprecated: they
warn). A bare zoo
regressor checkpoint is not a sensor (it does not record its preprocessing): pass
``--preprocess none`` or ``--preprocess self-calibrate`` with it to say which.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vsensor_env.commands._io import (
    OneSensor,
    add_deprecated_alias,
    add_device_argument,
    add_quiet_argument,
)
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="per-force RMSE/NRMSE/R2/MAE of a sensor on a dataset",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--sensor", action=OneSensor, help="sensor file, or a built-in name (vsensor sensors)"
    )
    add_deprecated_alias(what, "--model", "--sensor")
    add_deprecated_alias(what, "--estimator", "--sensor")
    p.add_argument("--data", required=True, help="dataset file (e.g. Dataset 3, .npz)")
    p.add_argument(
        "--preprocess",
        choices=("none", "self-calibrate"),
        default=None,
        help="only for a bare zoo regressor checkpoint: the preprocessing it was trained with",
    )
    p.add_argument(
        "--warmup-frames",
        type=int,
        default=0,
        help="skip this many frames at the start of each run (default 0: score from frame 0; "
        "the benchmark's warm-up is 30)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_device_argument(p, what="a learned sensor predicts (batched)")
    p.add_argument(
        "--out", default=None, help="folder for metrics.md and metrics.json (default: print only)"
    )
    add_machine_argument(p)
    add_quiet_argument(p)
    p.add_argument("--force", action="store_true", help="overwrite metrics files in --out")


def run(args: argparse.Namespace) -> int:
    from vsensor_env import datasets
    from vsensor_env.apps.benchmark import run_frames
    from vsensor_env.commands._io import check_device, check_output_folder, check_threads
    from vsensor_env.evaluation.metrics import (
        calibration_table,
        metrics_table,
        reliability_curve,
        score_estimates,
        scored_frames_text,
        write_metrics,
    )
    from vsensor_env.machine import sensor_machine_warning
    from vsensor_env.sensors.registry import load_sensor

    check_threads(args.threads)
    try:  # learned sensors only: the physics ones run without torch (the [learned] extra)
        import torch
    except ModuleNotFoundError:
        torch = None
    if torch is not None:
        torch.set_num_threads(args.threads)  # on purpose: one sample at a time is fastest on one
    if args.out:
        sensor_file = args.sensor
        check_output_folder(
            args.out, ("metrics.md", "metrics.json"), force=args.force,
            what="metrics.md/.json", inputs={"--data": args.data, "--sensor": sensor_file},
        )  # fmt: skip
    path = Path(args.data)
    data = datasets.load(path)
    machine = machine_from_args(args)
    if machine is not None:
        datasets.check_machine_matches(machine, data, path.name)
    spec = args.sensor
    sensor = load_sensor(
        spec,
        preprocess=args.preprocess,
        mechanism=datasets.dataset_mechanism(data),
        frame_rate=datasets.dataset_frame_rate(data),
        source=path.name,
    ).to(check_device(args.device))
    warning = sensor_machine_warning(sensor, machine)
    if warning:
        print(f"vsensor evaluate: warning: {warning}", file=sys.stderr)
    has_std = sensor.supports_std
    if has_std:
        pred, std = sensor.predict_dataset(data, return_std=True)
    else:
        pred, std = sensor.predict_dataset(data), None
    ref = data["reactions"]
    index = run_frames(data)
    names = sensor.mechanism.reaction_names
    score = score_estimates(
        ref, pred, run_frame=index, warmup_frames=args.warmup_frames, names=names
    )
    if "metrics" not in score:
        raise ValueError(f"sensor {sensor.name!r} gave fewer than 2 estimates on {path.name}")
    label = Path(spec).stem if Path(spec).is_file() else spec
    print(f"{label} on {path.name}: scored {scored_frames_text(score)}")
    print()
    results = {label: score["metrics"]}
    curve = None
    # The std's calibration on the frames that have one (e.g. not a multibody run's frame 0).
    with_std = None
    if std is not None:
        scored = score_estimates(
            ref, pred, std, run_frame=index, warmup_frames=args.warmup_frames, names=names
        )
        with_std = scored["mask"]
    if with_std is not None and "calibration" in scored:
        curve = reliability_curve(ref[with_std], pred[with_std], std[with_std], names=names)
        for force in (*names, "mean"):
            results[label][force].update(scored["calibration"][force])
    meta = {
        "data": str(path),
        "sensor": str(spec),
        "warmup_frames": int(args.warmup_frames),
        "first_scored_frame": score["first_frame"],
        "evaluated_frames": score["scored_frames"],
        **({} if with_std is None else {"frames_with_std": int(with_std.sum())}),
        "sensor_description": sensor.to_dict(),
    }
    for metric in ("rmse", "nrmse_pct", "r2", "mae"):
        print(metrics_table(results, metric))
        print()
    if curve is not None:
        print(calibration_table(results[label]))
        print()
    if args.out:
        appendix, figures = "", []
        if curve is not None:
            from functools import partial

            from vsensor_env.evaluation.plots import plot_reliability

            appendix = "\n" + calibration_table(results[label])
            appendix += "\n\n![reliability](reliability.png)\n"
            draw = partial(
                plot_reliability, {label: curve},
                title=f"{label} on {path.name}: reliability of the std",
            )  # fmt: skip
            figures = [("reliability.png", draw)]
        md, js = write_metrics(
            args.out, results, title=f"{label} on {path.name}", meta=meta,
            appendix=appendix, figures=figures, overwrite=args.force,
        )  # fmt: skip
        print(f"wrote {md} and {js}")
        if figures:
            print(f"wrote {md.parent / 'reliability.png'}")
    return 0
