"""``vsensor perf slider-crank``: the second mechanism's fidelity and accuracy figures.

* Fidelity: the pymunk slider-crank's reactions against the closed form at the simulated crank
  state, RMS and max error in % of each component's half peak-to-peak, on laws the settings
  were not tuned on (the four-bar's defaults: 20 substeps, 10 iterations), on the default and
  on a tilted, offset, off-centre mechanism; and the third reference, the energy balance: the
  closed form's drive power against the rate of its mechanical energy.
* Accuracy: ``kalman`` (and ``multibody-cal``, ``kalman-smoother``, and ``structured``, the
  shipped four-bar sensor retargeted) on Dataset-3-like tests
  (the paper's step law, Table 5 camera error, 2 px noise) of the slider-crank and of the
  four-bar, NRMSE [% of each force's peak-to-peak] over every estimated frame from frame 0,
  mean over ``--seeds``; the slider-crank's ratio to the four-bar's.
* ``--video``: ``kalman`` through a rendered mp4 (the step law, Table 5 camera error; real
  encode, decode and HSV tracking), on both mechanisms, against points mode on seed 0.
* ``--model2-seconds S``: also trains the paper's Model 2 (Table 4 preset) on the slider-crank's
  Dataset 2 for at most S seconds of one core and scores it on the same tests (slow: the paper's
  3000 s dataset, ~1 s an epoch).

Exit status 0 when the fidelity target (0.01 % RMS) is met.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

__all__ = ["FIDELITY_TARGET_PCT", "main"]

#: Issue 23: pymunk within 0.01 % RMS of half peak-to-peak of the closed form.
FIDELITY_TARGET_PCT = 0.01


def _odd_mechanism():
    from vsensor_env.physics.slider_crank import SliderCrankMechanism

    return SliderCrankMechanism(
        crank_length=0.06, rod_length=0.25, offset=-0.03, guide_angle=1.2,
        masses=(0.3, 0.9, 0.5), com_fractions=(0.3, 0.6), gravity=(1.0, -9.7),
    )  # fmt: skip


def _fidelity(seconds: float) -> bool:
    from vsensor_env.physics.motion import REV_PER_S, Chirp, ConstantSpeed, MultiSine, Steps
    from vsensor_env.physics.simulation import simulate_law
    from vsensor_env.physics.slider_crank import (
        SliderCrankMechanism,
        inverse_dynamics,
        kinematics,
        mechanical_energy,
    )

    ok = True
    laws = {
        "multi-sine seed 3": MultiSine.random(3),
        "Steps (paper test law)": Steps(),
        "chirp 0.1-2 Hz": Chirp(2 * REV_PER_S, 1 * REV_PER_S, 0.1, 2.0, seconds),
        "constant 3 rev/s": ConstantSpeed(3 * REV_PER_S),
    }
    print(f"fidelity: pymunk vs closed form, {seconds:g} s each (% of half peak-to-peak)")
    for label, mech in (("default", SliderCrankMechanism()), ("tilted/offset", _odd_mechanism())):
        for name, law in laws.items():
            out = simulate_law(law, seconds, mechanism=mech, initial_angle=0.4)
            c = out["crank"]
            ref = inverse_dynamics(mech, c[:, 0], c[:, 1], c[:, 2]).reactions
            err = out["reactions"] - ref
            half = np.ptp(ref, axis=0) / 2
            rms = np.sqrt(np.mean(err**2, axis=0)) / half * 100
            mx = np.max(np.abs(err), axis=0) / half * 100
            ok &= bool(rms.max() <= FIDELITY_TARGET_PCT)
            print(
                f"  {label:13s} {name:24s} RMS % " + " ".join(f"{v:.5f}" for v in rms)
                + "  max % " + " ".join(f"{v:.4f}" for v in mx)
                + f"  loop {out['loop_closure_error'].max() * 1e3:.5f} mm"
            )  # fmt: skip
        # Third reference: tau w = dE/dt (the guide does no work), central differences.
        t = np.linspace(0.0, 2.0, 80001)
        th, w, al = 12 * t + 0.8 * np.sin(2 * t), 12 + 1.6 * np.cos(2 * t), -3.2 * np.sin(2 * t)
        power = inverse_dynamics(mech, th, w, al).torque * w
        d_energy = np.gradient(mechanical_energy(mech, kinematics(mech, th, w, al)), t[1] - t[0])
        gap = np.max(np.abs(d_energy - power)[2:-2]) / np.ptp(power) * 100
        print(f"  {label:13s} energy balance: max |dE/dt - tau w| = {gap:.2e} % of the power range")
    print(f"  [{'PASS' if ok else 'FAIL'}: RMS <= {FIDELITY_TARGET_PCT} %]")
    return ok


def _nrmse(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    return np.sqrt(np.nanmean((pred - true) ** 2, axis=0)) / np.ptp(true, axis=0) * 100


def _d3_scores(mechanism, seeds: int, sensors: dict) -> dict[str, np.ndarray]:
    from vsensor_env.datasets.generation import generate
    from vsensor_env.sensors.registry import make_sensor

    scores: dict[str, list[np.ndarray]] = {}
    for seed in range(seeds):
        data = generate(3, seed=seed, mechanism=mechanism, progress=False)
        for name, sensor in sensors.items():
            s = make_sensor(name, mechanism=mechanism) if sensor is None else sensor
            scores.setdefault(name, []).append(_nrmse(s.predict_dataset(data), data["reactions"]))
    return {k: np.mean(v, axis=0) for k, v in scores.items()}


def _video(kind: str, seconds: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """kalman's NRMSE [%] through a rendered, tracked video of a Dataset-3-like run, and in
    points mode on Dataset 3 seed 0."""
    import tempfile
    from pathlib import Path

    from vsensor_env.apps.video import (
        force_columns,
        read_csv_columns,
        render_video,
        track_video,
        truth_paths,
    )
    from vsensor_env.datasets.generation import generate
    from vsensor_env.machine import Machine
    from vsensor_env.physics.motion import Steps
    from vsensor_env.sensors.registry import make_sensor

    machine = Machine.default(kind)
    mech = machine.mechanism
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{kind}.mp4"
        render_video(out, seconds, uncertainty="paper_test", machine=machine, law=Steps(), seed=0)
        report = track_video(out, "kalman", machine=machine)
        truth = read_csv_columns(truth_paths(out)[0])
    true = np.stack([truth[c] for c in force_columns(mech.reaction_names)], 1)[: report.n_frames]
    d3 = generate(3, seed=0, mechanism=mech, progress=False)
    points = make_sensor("kalman", mechanism=mech).predict_dataset(d3)
    return _nrmse(report.forces, true), _nrmse(points, d3["reactions"])


def _model2(mechanism, budget_s: float):
    import torch

    import zoo
    from vsensor_env.datasets.generation import generate
    from vsensor_env.sensors.registry import sensor_from_regressor
    from vsensor_env.sensors.training import train_sensor
    from zoo.presets import preset

    torch.set_num_threads(1)
    start = time.perf_counter()
    d2 = generate(2, seed=0, mechanism=mechanism, progress=False)
    print(f"  Dataset 2 of the slider-crank: {d2['points'].shape[0]} frames in "
          f"{time.perf_counter() - start:.0f} s")  # fmt: skip
    p = preset("paper-model2")
    reg = zoo.make(p["model"], **p["params"], threads=1, seed=0)
    sensor = sensor_from_regressor(reg, preprocess="none", mechanism=mechanism,
                                   window=p["window"], name="model2-slider")  # fmt: skip
    train_sensor(sensor, d2, time_budget_s=budget_s, source="slider-crank Dataset 2 seed 0")
    info = sensor.info
    print(f"  Model 2 trained: {info['epochs']} epochs in {info['train_seconds']:.0f} s "
          f"(stop: {info['stop_reason']}, best epoch {info['best_epoch']})")  # fmt: skip
    return sensor


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vsensor perf slider-crank",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seconds", type=float, default=20.0, help="per fidelity run (default 20)")
    p.add_argument("--seeds", type=int, default=5, help="Dataset-3 seeds (default 5: 0-4)")
    p.add_argument("--video", action="store_true", help="also through rendered videos (slow)")
    p.add_argument(
        "--model2-seconds", type=float, default=None,
        help="also train Model 2 on the slider-crank's Dataset 2 for at most this long",
    )  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (args.seconds > 0 and args.seeds >= 1):
        raise ValueError("--seconds must be positive and --seeds at least 1")
    if args.model2_seconds is not None and not (
        math.isfinite(args.model2_seconds) and args.model2_seconds > 0
    ):
        raise ValueError(f"--model2-seconds={args.model2_seconds} must be positive")

    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.physics.slider_crank import SliderCrankMechanism

    ok = _fidelity(args.seconds)
    slider, four_bar = SliderCrankMechanism(), FourBarMechanism()
    # structured: the shipped four-bar sensor retargeted (its state correction; no std head).
    names = {"kalman": None, "kalman-smoother": None, "multibody-cal": None, "structured": None}
    if args.model2_seconds is not None:
        print("\nModel 2 on the slider-crank (paper Table 4 preset)")
        names["model2"] = _model2(slider, args.model2_seconds)
    print(
        f"\naccuracy: Dataset-3-like tests, seeds 0-{args.seeds - 1}, NRMSE % per force from "
        "frame 0 (estimated frames), mean over seeds"
    )
    s_scores = _d3_scores(slider, args.seeds, names)
    f_scores = _d3_scores(four_bar, args.seeds, {"kalman": None, "structured": None})
    for name, v in s_scores.items():
        print(f"  slider-crank {name:16s} F_xA/F_yA/F_N " + " / ".join(f"{x:.3f}" for x in v)
              + f"   worst {v.max():.3f}")  # fmt: skip
    for name, v in f_scores.items():
        print(f"  four-bar     {name:16s} F_xA/F_yA/F_xB/F_yB " + " / ".join(f"{x:.3f}" for x in v)
              + f"   worst {v.max():.3f}")  # fmt: skip
    ratio = s_scores["kalman"].max() / f_scores["kalman"].max()
    r_s = s_scores["structured"].max() / s_scores["kalman"].max()
    print(f"  structured (retargeted) / kalman worst force on the slider-crank: {r_s:.2f}")
    print(f"  kalman worst force, slider-crank / four-bar: {ratio:.2f} (target <= 1.5)")
    if "model2" in s_scores:
        r2 = s_scores["kalman"].max() / s_scores["model2"].max()
        print(f"  kalman / Model 2 worst force on the slider-crank: {r2:.2f} (target <= 0.5)")
    if args.video:
        print("\nthrough a rendered video (Steps law, Table 5 camera, 15 s; kalman, frame 0 on)")
        for kind in ("slider-crank", "four-bar"):
            video, points = _video(kind)
            print(
                f"  {kind:12s} video worst {video.max():.3f} % ("
                + " / ".join(f"{x:.3f}" for x in video)
                + f"), points mode seed 0 worst "
                f"{points.max():.3f} %: ratio {video.max() / points.max():.2f} (target <= 1.5)"
            )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
