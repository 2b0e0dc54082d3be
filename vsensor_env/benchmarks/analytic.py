"""``vsensor perf analytic``: the batched analytic physics against pymunk, and its throughput.

* Speed control: the analytic backend and pymunk driven by the same per-frame speed commands
  (a multi-sine and the Steps law), reactions compared as RMS and max % of each component's half
  peak-to-peak. Target: RMS <= 0.01 %.
* Torque control: both under the PD + gravity-compensation loop of ``vsensor perf physics``
  (each controller sees its own backend's state, so neither drifts away). pymunk converges to
  the analytic trajectory at first order in its substep; shown at 20 (the env default), 160
  and 320 substeps, plus the Richardson extrapolation ``2 R(320) - R(160)``. Target: RMS <= 0.1 %
  at 320 substeps. Also the analytic scheme's own convergence (RK4 steps per frame against 32).
* Throughput: batched steps/s at N = 1, 64, 1024, 4096 on one core (numpy's elementwise loops
  are single-threaded), median of ``--repeats`` runs of process CPU time (the steadier figure on
  a shared machine) and wall time. Aim: speed control <= 0.4 ms per batched step at N = 1024,
  the physics' share of a 1 ms vector-env step.

Exit status 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Any

import numpy as np

from vsensor_env.physics.mechanism import FourBarMechanism

#: The reaction components the benchmarks report (the four-bar's).
COMPONENTS = FourBarMechanism.reaction_names

__all__ = [
    "SIZES",
    "SPEED_RMS_TARGET_PCT",
    "SPEED_STEP_AIM_S",
    "TORQUE_RMS_TARGET_PCT",
    "main",
    "reaction_errors",
    "run_pd",
    "run_speed_commands",
]

#: Targets of issue 17 (% of half peak-to-peak, and seconds per batched step).
SPEED_RMS_TARGET_PCT = 0.01
TORQUE_RMS_TARGET_PCT = 0.1
SPEED_STEP_AIM_S = 0.4e-3
SIZES = (1, 64, 1024, 4096)


def run_speed_commands(sim, law, frames: int) -> dict[str, np.ndarray]:
    """Drive ``sim`` (either backend) with ``law``'s speed at each next frame instant."""
    from vsensor_env.physics.simulation import states_to_arrays

    states = [sim.reset(0.0, law.speed(0.0), law.acceleration(0.0))]
    fr = sim.frame_rate
    states.extend(sim.step_speed(law.speed((k + 1) / fr)) for k in range(frames))
    return states_to_arrays(states)


def run_pd(sim, seconds: float, speed: float = 4 * math.pi) -> dict[str, np.ndarray]:
    """PD control of ``sim``'s crank angle about a ramp at ``speed`` [rad/s], plus gravity
    compensation: the torque-mode loop of ``vsensor perf physics``, for either backend."""
    from vsensor_env.physics.dynamics import inverse_dynamics
    from vsensor_env.physics.simulation import states_to_arrays

    mech, fr = sim.mechanism, sim.frame_rate
    state = sim.reset(0.3, speed, 0.0)
    states = [state]
    for k in range(int(round(seconds * fr))):
        gravity = float(inverse_dynamics(mech, state.crank_angle, 0.0, 0.0).torque)
        torque = (
            1.0 * (0.3 + speed * k / fr - state.crank_angle)
            + 0.1 * (speed - state.crank_speed)
            + gravity
        )
        state = sim.step_torque(torque)
        states.append(state)
    return states_to_arrays(states)


def reaction_errors(value: np.ndarray, ref: np.ndarray) -> dict[str, list[float]]:
    """RMS and max |value - ref| per reaction component, % of ref's half peak-to-peak."""
    err = np.asarray(value) - np.asarray(ref)
    half = np.ptp(ref, axis=0) / 2
    return {
        "rms_pct": (np.sqrt(np.mean(err**2, axis=0)) / half * 100).tolist(),
        "max_pct": (np.max(np.abs(err), axis=0) / half * 100).tolist(),
    }


def _print_errors(name: str, fig: dict, target: float | None = None) -> bool:
    ok = target is None or max(fig["rms_pct"]) <= target
    verdict = "" if target is None else f"   [{'PASS' if ok else 'FAIL'}: RMS <= {target} %]"
    print(f"  {name}{verdict}")
    print("    " + "".join(f"{c:>10s}" for c in ("", *COMPONENTS)))
    print("    " + f"{'RMS %':>10s}" + "".join(f"{v:10.4f}" for v in fig["rms_pct"]))
    print("    " + f"{'max %':>10s}" + "".join(f"{v:10.4f}" for v in fig["max_pct"]))
    return ok


def _speed_fidelity(seconds: float, seed: int) -> dict[str, Any]:
    from vsensor_env.physics.analytic import AnalyticSimulation
    from vsensor_env.physics.motion import MultiSine, Steps
    from vsensor_env.physics.simulation import FourBarSimulation

    out = {}
    for name, law in (("multisine", MultiSine.random(seed)), ("steps", Steps())):
        frames = int(round(seconds * 60))
        ref = run_speed_commands(FourBarSimulation(), law, frames)
        ana = run_speed_commands(AnalyticSimulation(), law, frames)
        out[name] = {
            **reaction_errors(ref["reactions"], ana["reactions"]),
            "crank_max_abs_diff": float(np.max(np.abs(ref["crank"] - ana["crank"]))),
            "p2_max_diff_mm": float(np.max(np.abs(ref["p2"] - ana["p2"])) * 1e3),
        }
    return out


def _torque_fidelity(seconds: float) -> dict[str, Any]:
    from vsensor_env.physics.analytic import AnalyticSimulation
    from vsensor_env.physics.simulation import FourBarSimulation

    ana = run_pd(AnalyticSimulation(control="torque"), seconds)["reactions"][1:]
    pym = {
        n: run_pd(FourBarSimulation(control="torque", substeps=n), seconds)["reactions"][1:]
        for n in (20, 160, 320)
    }
    out: dict[str, Any] = {f"pymunk_{n}": reaction_errors(r, ana) for n, r in pym.items()}
    out["richardson_160_320"] = reaction_errors(2 * pym[320] - pym[160], ana)
    ref = run_pd(AnalyticSimulation(control="torque", substeps=32), seconds)["reactions"][1:]
    for n in (2, 4, 8):
        steps = run_pd(AnalyticSimulation(control="torque", substeps=n), seconds)["reactions"][1:]
        out[f"analytic_{n}_vs_32"] = reaction_errors(steps, ref)
    return out


def _throughput(control: str, n: int, frames: int, repeats: int) -> dict[str, float]:
    from vsensor_env.physics.analytic import AnalyticBatch

    rng = np.random.default_rng(0)
    batch = AnalyticBatch(num_envs=n, control=control)
    if control == "speed":
        commands = rng.uniform(0.5 * 2 * math.pi, 3 * 2 * math.pi, (frames, n))
    else:
        commands = rng.uniform(-0.3, 0.3, (frames, n))  # zero mean: the speeds stay bounded
    step = batch.step_speed if control == "speed" else batch.step_torque
    cpu, wall = [], []
    for _ in range(repeats):
        batch.reset(rng.uniform(0, 2 * math.pi, n), rng.uniform(2 * math.pi, 4 * math.pi, n))
        w0, c0 = time.perf_counter(), time.process_time()
        for c in commands:
            step(c)
        cpu.append((time.process_time() - c0) / frames)
        wall.append((time.perf_counter() - w0) / frames)
    s = statistics.median(cpu)
    return {
        "num_envs": n,
        "s_per_step_cpu_median": s,
        "s_per_step_cpu_min": min(cpu),
        "s_per_step_wall_median": statistics.median(wall),
        "steps_per_s": 1.0 / s,
        "env_steps_per_s": n / s,
    }


def _pymunk_reference(frames: int, repeats: int) -> dict[str, float]:
    """One pymunk env's step_speed and step_torque, for scale (frames/s, CPU time)."""
    from vsensor_env.physics.simulation import FourBarSimulation

    out = {}
    for control in ("speed", "torque"):
        sim = FourBarSimulation(control=control)
        step = sim.step_speed if control == "speed" else sim.step_torque
        values = [
            12.0 + 3.0 * math.sin(k / 30) if control == "speed" else 0.3 * math.sin(k / 30)
            for k in range(frames)
        ]
        rates = []
        for _ in range(repeats):
            sim.reset(0.0, 4 * math.pi, 0.0)
            c0 = time.process_time()
            for v in values:
                step(v)
            rates.append(frames / max(time.process_time() - c0, 1e-9))
        out[control] = statistics.median(rates)
    return out


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_figures_out_argument

    p = argparse.ArgumentParser(
        prog="vsensor perf analytic",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seconds", type=float, default=30.0, help="fidelity runs in s (default 30)")
    p.add_argument("--repeats", type=int, default=7, help="throughput runs (median; default 7)")
    p.add_argument(
        "--frames", type=int, default=200, help="batched steps per throughput run (default 200)"
    )
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=list(SIZES),
        help=f"batch sizes N (default {' '.join(map(str, SIZES))})",
    )
    p.add_argument("--quick", action="store_true", help="short check: 10 s fidelity, 3 repeats")
    p.add_argument("--no-fidelity", action="store_true", help="throughput only")
    p.add_argument("--seed", type=int, default=1, help="seed of the multi-sine law (default 1)")
    add_figures_out_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    if args.quick:
        args.seconds, args.repeats = min(args.seconds, 10.0), min(args.repeats, 3)
    if args.seconds <= 0 or args.repeats < 1 or args.frames < 1 or min(args.sizes) < 1:
        raise ValueError("--seconds, --repeats, --frames and --sizes must be positive")

    from vsensor_env.physics.analytic import DEFAULT_TORQUE_SUBSTEPS, TABLE_SIZE

    print(
        f"vsensor perf analytic: torque control RK4 x {DEFAULT_TORQUE_SUBSTEPS} per 60 Hz frame, "
        f"crank table of {TABLE_SIZE} angles"
    )
    results: dict[str, Any] = {
        "targets": {
            "speed_rms_pct": SPEED_RMS_TARGET_PCT,
            "torque_rms_pct": TORQUE_RMS_TARGET_PCT,
            "speed_step_aim_s": SPEED_STEP_AIM_S,
        }
    }
    passed = True
    if not args.no_fidelity:
        print(
            f"\nspeed control: pymunk (20 substeps) vs analytic, same per-frame commands, "
            f"{args.seconds:g} s each (% of half peak-to-peak)"
        )
        speed = _speed_fidelity(args.seconds, args.seed)
        for name, label in (("multisine", f"multi-sine (seed {args.seed})"), ("steps", "Steps")):
            fig = speed[name]
            passed &= _print_errors(label, fig, SPEED_RMS_TARGET_PCT)
            print(
                f"    crank state max |diff| {fig['crank_max_abs_diff']:.1e}; "
                f"P2 max diff {fig['p2_max_diff_mm']:.4f} mm"
            )
        print(
            f"\ntorque control: PD + gravity compensation about 2 rev/s, {args.seconds:g} s "
            "(% of the analytic reactions' half peak-to-peak)"
        )
        torque = _torque_fidelity(args.seconds)
        _print_errors("pymunk, 20 substeps (env default)", torque["pymunk_20"])
        _print_errors("pymunk, 160 substeps", torque["pymunk_160"])
        passed &= _print_errors("pymunk, 320 substeps", torque["pymunk_320"], TORQUE_RMS_TARGET_PCT)
        _print_errors("Richardson 2 R(320) - R(160)", torque["richardson_160_320"])
        for n in (2, 4, 8):
            _print_errors(f"analytic, {n} RK4 steps vs 32", torque[f"analytic_{n}_vs_32"])
        results["fidelity"] = {"speed": speed, "torque": torque}

    print(
        f"\nthroughput, one core ({args.frames} batched steps x {args.repeats} runs, median CPU "
        "time; wall in brackets)"
    )
    print(f"  {'control':8s} {'N':>6s} {'us/step':>10s} {'steps/s':>10s} {'env-steps/s':>13s}")
    thr: dict[str, list] = {"speed": [], "torque": []}
    for control in ("speed", "torque"):
        for n in args.sizes:
            t = _throughput(control, n, args.frames, args.repeats)
            thr[control].append(t)
            print(
                f"  {control:8s} {n:6d} {t['s_per_step_cpu_median'] * 1e6:10.1f} "
                f"{t['steps_per_s']:10.0f} {t['env_steps_per_s']:13,.0f}   "
                f"[{t['s_per_step_wall_median'] * 1e6:.1f}]",
                flush=True,
            )
    ref = _pymunk_reference(max(args.frames, 600), args.repeats)
    print(
        f"  pymunk, one env for scale: step_speed {ref['speed']:.0f} frames/s, step_torque "
        f"{ref['torque']:.0f} frames/s"
    )
    thr["pymunk_frames_per_s"] = ref
    at_1024 = [t for t in thr["speed"] if t["num_envs"] == 1024]
    if at_1024:
        s = at_1024[0]["s_per_step_cpu_median"]
        ok = s <= SPEED_STEP_AIM_S
        passed &= ok
        print(
            f"  speed control at N = 1024: {s * 1e3:.3f} ms per batched step   "
            f"[{'PASS' if ok else 'FAIL'}: <= {SPEED_STEP_AIM_S * 1e3:.1f} ms]"
        )
    results["throughput"] = thr

    results["passed"] = bool(passed)
    print(f"\n{'PASS' if passed else 'FAIL'}")
    if args.out:
        write_figures(args.out, results)
        print(f"figures written to {args.out}")
    return 0 if passed else 1
