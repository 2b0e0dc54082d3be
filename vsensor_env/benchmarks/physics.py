"""``vsensor perf physics``: fidelity, loop closure and speed of the pymunk four-bar.

* Fidelity: pymunk's reactions against the closed-form Newton-Euler reactions evaluated at the
  simulated crank state, RMS and max error in % of each component's half peak-to-peak, for
  ``--seconds`` of a multi-sine law (``step_law``), the Steps law, per-frame speed commands
  (``step_speed``) and torque mode under a PD speed controller with gravity compensation.
* Loop closure: the largest joint separation over ``--hours`` of the multi-sine law.
* Throughput: frames/s of ``step_law`` on one core, median of ``--repeats`` runs, wall clock and
  process CPU time (the machine may be shared: CPU time is the steadier of the two).
* ``--sweep``: the same figures, shorter, over substeps x iterations.

Exit status 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Any

import numpy as np

from vsensor_env.benchmarks.analytic import COMPONENTS

__all__ = [
    "COMPONENTS",
    "FPS_AIM",
    "FPS_TARGET",
    "LOOP_TARGET_MM",
    "MAX_TARGET_PCT",
    "RMS_TARGET_PCT",
    "main",
]

#: Targets of issue 2.
RMS_TARGET_PCT = 0.1
MAX_TARGET_PCT = 1.0
LOOP_TARGET_MM = 0.01
FPS_TARGET = 12_000.0  # 200 x real time at 60 Hz
FPS_AIM = 16_000.0  # the target with a margin


def _errors(arrays: dict, mechanism, skip: int = 0) -> dict[str, Any]:
    """RMS and max error [% of half peak-to-peak] of each reaction component, and loop closure."""
    from vsensor_env.benchmarks.analytic import reaction_errors
    from vsensor_env.physics.dynamics import inverse_dynamics

    crank = arrays["crank"][skip:]
    ref = inverse_dynamics(mechanism, crank[:, 0], crank[:, 1], crank[:, 2]).reactions
    return {
        **reaction_errors(arrays["reactions"][skip:], ref),
        "loop_max_mm": float(arrays["loop_closure_error"].max() * 1e3),
    }


def _run_law(law, seconds: float, settings: dict) -> dict:
    from vsensor_env.physics.simulation import simulate_law

    return simulate_law(law, seconds, **settings)


def _run_speed_commands(law, seconds: float, settings: dict) -> dict:
    from vsensor_env.benchmarks.analytic import run_speed_commands
    from vsensor_env.physics.simulation import FourBarSimulation

    sim = FourBarSimulation(control="speed", **settings)
    return run_speed_commands(sim, law, int(round(seconds * sim.frame_rate)))


def _run_torque_pd(seconds: float, settings: dict, speed: float = 4 * math.pi) -> dict:
    """PD control of the crank angle about a 2 rev/s ramp, plus gravity compensation."""
    from vsensor_env.benchmarks.analytic import run_pd
    from vsensor_env.physics.dynamics import inverse_dynamics
    from vsensor_env.physics.simulation import FourBarSimulation

    sim = FourBarSimulation(control="torque", **settings)
    mech = sim.mechanism
    out = run_pd(sim, seconds, speed)
    # Forward-dynamics check of the reported acceleration: tau = J(theta) alpha + b(theta, w).
    th, w, al = out["crank"][1:].T
    bias = inverse_dynamics(mech, th, w, 0.0).torque
    inertia = (
        inverse_dynamics(mech, th, 0.0, 1.0).torque - inverse_dynamics(mech, th, 0.0, 0.0).torque
    )
    forward = (out["motor_torque"][1:] - bias) / inertia
    out["_acc_check"] = {
        "acc_err_rms_pct": float(np.sqrt(np.mean((forward - al) ** 2)) / (np.ptp(al) / 2) * 100),
        "acc_err_max_pct": float(np.max(np.abs(forward - al)) / (np.ptp(al) / 2) * 100),
        "speed_range": [float(out["crank"][:, 1].min()), float(out["crank"][:, 1].max())],
        "mean_speed": float(out["crank"][:, 1].mean()),
    }
    return out


def _max_loop(law, hours: float, settings: dict) -> tuple[float, float]:
    """Largest loop-closure error [mm] over ``hours`` of ``law``, and the largest speed."""
    from vsensor_env.physics.simulation import FourBarSimulation

    sim = FourBarSimulation(control="speed", **settings)
    worst = sim.reset(0.0, law.speed(0.0), law.acceleration(0.0)).loop_closure_error
    fastest = 0.0
    step = sim.step_law
    for _ in range(int(round(hours * 3600 * sim.frame_rate))):
        s = step(law)
        if s.loop_closure_error > worst:
            worst = s.loop_closure_error
        if s.crank_speed > fastest:
            fastest = s.crank_speed
    return worst * 1e3, fastest


def _throughput(law, frames: int, repeats: int, settings: dict, mode: str = "law") -> dict:
    """Frames/s of one simulation stepping ``frames`` frames, median over ``repeats``."""
    from vsensor_env.physics.simulation import FourBarSimulation

    control = "torque" if mode == "torque" else "speed"
    sim = FourBarSimulation(control=control, **settings)
    sim.reset(0.0, law.speed(0.0), law.acceleration(0.0))
    speeds = law.speed(np.arange(1, frames + 1) / sim.frame_rate).tolist()
    wall, cpu = [], []
    for _ in range(repeats):
        if mode == "law":
            sim.reset(0.0, law.speed(0.0), law.acceleration(0.0))
            w0, c0 = time.perf_counter(), time.process_time()
            step = sim.step_law
            for _ in range(frames):
                step(law)
        elif mode == "speed":
            sim.reset(0.0, law.speed(0.0), law.acceleration(0.0))
            w0, c0 = time.perf_counter(), time.process_time()
            step = sim.step_speed
            for s in speeds:
                step(s)
        else:
            sim.reset(0.0, 4 * math.pi, 0.0)
            w0, c0 = time.perf_counter(), time.process_time()
            step = sim.step_torque
            for k in range(frames):
                step(0.3 * math.sin(k / 30))  # bounded speed: a torque with zero mean
        wall.append(frames / (time.perf_counter() - w0))
        cpu.append(frames / max(time.process_time() - c0, 1e-9))
    return {
        "fps_wall_median": statistics.median(wall),
        "fps_wall_min": min(wall),
        "fps_wall_max": max(wall),
        "fps_cpu_median": statistics.median(cpu),
        "fps_cpu_min": min(cpu),
        "fps_cpu_max": max(cpu),
    }


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _print_fidelity(
    name: str, fig: dict, rms_target: float = RMS_TARGET_PCT, max_target: float = MAX_TARGET_PCT
) -> bool:
    ok = max(fig["rms_pct"]) <= rms_target and max(fig["max_pct"]) <= max_target
    print(f"  {name}")
    print("    " + "".join(f"{c:>10s}" for c in ("", *COMPONENTS)))
    print("    " + f"{'RMS %':>10s}" + "".join(f"{v:10.4f}" for v in fig["rms_pct"]))
    print("    " + f"{'max %':>10s}" + "".join(f"{v:10.4f}" for v in fig["max_pct"]))
    print(
        f"    loop closure max {fig['loop_max_mm']:.4f} mm   "
        f"[{_verdict(ok)}: RMS <= {rms_target} %, max <= {max_target} %]"
    )
    return ok


def _sweep(law, seconds: float, settings: dict) -> list[dict[str, Any]]:
    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.physics.motion import REV_PER_S, ConstantSpeed

    mech = FourBarMechanism()
    rows = []
    print(
        f"\nsettings sweep (multisine {seconds:.0f} s; loop closure at a constant 3 rev/s; "
        "CPU-time fps)"
    )
    print(
        f"  {'substeps':>8s} {'iters':>5s} {'RMS % max':>10s} {'max %':>8s} "
        f"{'torque RMS %':>12s} {'loop mm':>8s} {'fps':>8s}"
    )
    for substeps in (10, 12, 16, 20, 24, 30):
        for iterations in (5, 10, 20):
            s = {**settings, "substeps": substeps, "iterations": iterations}
            fid = _errors(_run_law(law, seconds, s), mech)
            tq = _errors(_run_torque_pd(seconds, s), mech, skip=1)
            loop = _run_law(ConstantSpeed(3 * REV_PER_S), 2.0, s)["loop_closure_error"].max()
            fps = _throughput(law, 1500, 3, s)["fps_cpu_median"]
            row = {
                "substeps": substeps,
                "iterations": iterations,
                "rms_pct": max(fid["rms_pct"]),
                "max_pct": max(fid["max_pct"]),
                "torque_rms_pct": max(tq["rms_pct"]),
                "loop_3rev_mm": loop * 1e3,
                "fps": fps,
            }
            rows.append(row)
            print(
                f"  {substeps:8d} {iterations:5d} {row['rms_pct']:10.4f} {row['max_pct']:8.4f} "
                f"{row['torque_rms_pct']:12.4f} {row['loop_3rev_mm']:8.4f} {fps:8.0f}",
                flush=True,
            )
    return rows


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_figures_out_argument

    p = argparse.ArgumentParser(
        prog="vsensor perf physics",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--seconds",
        type=float,
        default=60.0,
        help="duration of each fidelity run in s (default 60)",
    )
    p.add_argument(
        "--hours",
        type=float,
        default=1.0,
        help="simulated hours for the loop-closure run (default 1)",
    )
    p.add_argument("--repeats", type=int, default=7, help="throughput runs (median; default 7)")
    p.add_argument(
        "--frames", type=int, default=6000, help="frames per throughput run (default 6000)"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="short check: 20 s fidelity, 0.05 h loop closure, 3 repeats",
    )
    p.add_argument("--sweep", action="store_true", help="also sweep substeps x iterations")
    p.add_argument("--substeps", type=int, default=None, help="override the default substeps")
    p.add_argument("--iterations", type=int, default=None, help="override the default iterations")
    p.add_argument("--seed", type=int, default=0, help="seed of the multi-sine law (default 0)")
    add_figures_out_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    if args.quick:
        args.seconds, args.hours, args.repeats = min(args.seconds, 20.0), min(args.hours, 0.05), 3
    if args.seconds <= 0 or args.hours <= 0 or args.repeats < 1 or args.frames < 1:
        raise ValueError("--seconds, --hours, --repeats and --frames must be positive")

    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.physics.motion import MultiSine, Steps
    from vsensor_env.physics.simulation import FourBarSimulation

    settings = {
        k: v
        for k, v in (("substeps", args.substeps), ("iterations", args.iterations))
        if v is not None
    }
    probe = FourBarSimulation(**settings)
    mech = FourBarMechanism()
    law = MultiSine.random(args.seed)
    print(
        f"vsensor perf physics: substeps={probe.substeps}, iterations={probe.iterations}, "
        f"error_bias={probe.error_bias}, frame_rate={probe.frame_rate:g} Hz "
        f"(substep {probe.dt * 1e3:.4f} ms)"
    )
    results: dict[str, Any] = {
        "settings": {
            "substeps": probe.substeps,
            "iterations": probe.iterations,
            "error_bias": probe.error_bias,
            "frame_rate": probe.frame_rate,
        },
        "targets": {
            "rms_pct": RMS_TARGET_PCT,
            "max_pct": MAX_TARGET_PCT,
            "loop_mm": LOOP_TARGET_MM,
            "fps": FPS_TARGET,
            "fps_aim": FPS_AIM,
        },
    }
    passed = True

    print(
        f"\nfidelity: pymunk vs closed form at the simulated crank state, {args.seconds:g} s "
        "each (% of half peak-to-peak)"
    )
    fid = {
        "multisine_step_law": _errors(_run_law(law, args.seconds, settings), mech),
        "steps_step_law": _errors(_run_law(Steps(), args.seconds, settings), mech),
        "multisine_step_speed": _errors(
            _run_speed_commands(MultiSine.random(args.seed + 1), args.seconds, settings), mech
        ),
    }
    passed &= _print_fidelity(f"multi-sine (seed {args.seed}), step_law", fid["multisine_step_law"])
    passed &= _print_fidelity("Steps law (RecurDyn STEP), step_law", fid["steps_step_law"])
    passed &= _print_fidelity(
        f"multi-sine (seed {args.seed + 1}) commanded per frame, step_speed",
        fid["multisine_step_speed"],
    )
    torque_out = _run_torque_pd(args.seconds, settings)
    fid["torque_pd"] = {**_errors(torque_out, mech, skip=1), **torque_out["_acc_check"]}
    tq = fid["torque_pd"]
    passed &= _print_fidelity(
        f"torque mode, PD + gravity compensation about 2 rev/s (speed {tq['speed_range'][0]:.1f}"
        f"..{tq['speed_range'][1]:.1f} rad/s, mean {tq['mean_speed']:.2f})",
        tq,
    )
    print(
        f"    crank acceleration vs forward dynamics of the applied torque: RMS "
        f"{tq['acc_err_rms_pct']:.4f} %, max {tq['acc_err_max_pct']:.4f} % of half range"
    )
    results["fidelity"] = fid

    start = time.perf_counter()
    loop_mm, fastest = _max_loop(law, args.hours, settings)
    loop_ok = loop_mm < LOOP_TARGET_MM
    passed &= loop_ok
    print(
        f"\nloop closure over {args.hours:g} h of the multi-sine (fastest "
        f"{fastest / (2 * math.pi):.2f} rev/s): max {loop_mm:.4f} mm   "
        f"[{_verdict(loop_ok)}: < {LOOP_TARGET_MM} mm]  ({time.perf_counter() - start:.0f} s)"
    )
    results["loop_closure"] = {"hours": args.hours, "max_mm": loop_mm, "fastest_rad_s": fastest}

    print(
        f"\nthroughput on one core ({args.frames} frames x {args.repeats} runs, median; "
        "[min..max] shows the noise of a shared machine)"
    )
    thr = {}
    for mode in ("law", "speed", "torque"):
        thr[mode] = _throughput(law, args.frames, args.repeats, settings, mode)
    for mode, label in (("law", "step_law"), ("speed", "step_speed"), ("torque", "step_torque")):
        t = thr[mode]
        print(
            f"  {label:12s} CPU time {t['fps_cpu_median']:8.0f} frames/s "
            f"({t['fps_cpu_median'] / probe.frame_rate:4.0f} x real time) "
            f"[{t['fps_cpu_min']:.0f}..{t['fps_cpu_max']:.0f}];  wall {t['fps_wall_median']:8.0f} "
            f"[{t['fps_wall_min']:.0f}..{t['fps_wall_max']:.0f}]"
        )
    fps = thr["law"]["fps_cpu_median"]
    fps_ok = fps >= FPS_TARGET
    passed &= fps_ok
    aim = "met" if fps >= FPS_AIM else "not met"
    print(
        f"  step_law {fps:.0f} frames/s = {fps / probe.frame_rate:.0f} x real time   "
        f"[{_verdict(fps_ok)}: >= {FPS_TARGET:.0f}; aim {FPS_AIM:.0f} {aim}]"
    )
    results["throughput"] = thr

    if args.sweep:
        results["sweep"] = _sweep(law, min(args.seconds, 20.0), {})

    results["passed"] = bool(passed)
    print(f"\n{_verdict(passed)}")
    if args.out:
        write_figures(args.out, results)
        print(f"figures written to {args.out}")
    return 0 if passed else 1
