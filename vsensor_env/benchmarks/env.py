"""``vsensor perf env``: environment speed and tracking accuracy.

Prints (medians of repeats):

* steps/s through ``gym.make("FourBarVision-v0")`` with its default wrappers, points mode;
* single env and native vector env side by side, points mode, for ``FourBarVision-v0`` and
  ``FourBarVisionPaper-v0`` (all thirteen uncertainty sources): the single env through
  ``gym.make`` on its default pymunk physics and with ``physics="analytic"``, and
  ``gym.make_vec(..., num_envs=N)`` (the native vector env, analytic backend). The vector env
  runs whole episodes of 1800 steps, so each timed window includes one autoreset of all N
  envs (new camera poses, dL, calibrations). Process CPU time (steadier on a shared machine)
  and wall time;
* render + track frames/s at full resolution (2240 x 1200), for the renderer and tracker alone
  and through the env in pixels mode (physics included);
* the noise-free tracking error against the projected truth, in px RMS.

``--imaging SPEC`` instead runs the pixels mode with that imaging model (real footage: the
footage tracker, as ``vsensor track``), and prints the frames with all three markers located,
the tracking error and the step rate, beside the plain HSV tracker's figures on the same frames.

Targets (one core): >= 10,000 steps/s in points mode (issue 3), >= 240 frames/s render +
track, <= 0.1 px RMS; vector env (issue 17) >= 1,000,000 env steps/s for
``FourBarVisionPaper-v0`` at N = 1024 and >= 100x the single env's steps/s (same id, default
physics) at N = 1024 for both ids.

``--backend torch [--device cuda]`` instead times the torch backend of the native vector env
(``gym.make_vec("FourBarVisionPaper-v0", backend="torch", tensors=True)``: all sources on,
device-native random numbers off the CPU) against the numpy backend at the same N on one core,
``--backend-steps`` steps each, wall time (the device synchronised). Targets (issue 27, on a
GPU): >= 5e7 env steps/s at N = 65536 and >= 20x the numpy backend.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "TARGET_PIXELS_FPS",
    "TARGET_POINTS_SPS",
    "TARGET_TORCH_ENVS",
    "TARGET_TORCH_RATIO",
    "TARGET_TORCH_SPS",
    "TARGET_TRACK_RMS_PX",
    "TARGET_VECTOR_ENVS",
    "TARGET_VECTOR_RATIO",
    "TARGET_VECTOR_SPS",
    "VECTOR_IDS",
    "imaging_pixels_figures",
    "main",
    "render_track_figures",
]

TARGET_POINTS_SPS = 10_000.0
TARGET_PIXELS_FPS = 240.0
TARGET_TRACK_RMS_PX = 0.1
TARGET_VECTOR_SPS = 1_000_000.0
TARGET_VECTOR_RATIO = 100.0
TARGET_VECTOR_ENVS = 1024
VECTOR_IDS = ("FourBarVision-v0", "FourBarVisionPaper-v0")
TARGET_TORCH_SPS = 5e7
TARGET_TORCH_RATIO = 20.0
TARGET_TORCH_ENVS = 65536


def _median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1e3) if samples else float("nan")


def render_track_figures(
    n_frames: int = 600,
    width: int = 2240,
    height: int = 1200,
    *,
    seed: int = 0,
    crank_speed_rad_s: float = 2.0 * math.pi,
    fps: float = 60.0,
) -> dict[str, float]:
    """Render and track ``n_frames`` frames of the default linkage at the Table 1 pose.

    The crank turns at ``crank_speed_rad_s`` sampled at ``fps``, with a random start angle and a
    random sub-pixel jitter of the whole image (so that positions do not repeat). Returns the
    median milliseconds per frame for ``render_ms``, ``track_ms`` and ``total_ms``, ``fps``
    (1000 / total_ms), the tracking error against the projected truth (``rms_px`` over the
    visible markers' coordinates, ``max_px``), the fraction of markers reported lost, and the
    frame size.
    """
    from vsensor_env.physics.dynamics import kinematics
    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.vision.camera import OrthographicCamera, joint_points_px
    from vsensor_env.vision.render import FrameRenderer
    from vsensor_env.vision.tracking import MarkerTracker

    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"n_frames={n_frames!r} must be a positive integer")
    rng = np.random.default_rng(seed)
    mech = FourBarMechanism()
    camera = OrthographicCamera().pixel_scaled(width, height)
    renderer = FrameRenderer(camera, mech)
    tracker = MarkerTracker(expected_radius_px=renderer.marker_radius_px)
    theta = rng.uniform(0, 2 * math.pi) + crank_speed_rad_s * np.arange(n_frames) / fps
    kin = kinematics(mech, theta)
    px = joint_points_px(camera, mech, kin.p1, kin.p2)
    px = px + rng.uniform(-0.5, 0.5, (n_frames, 1, 2))
    t_render, t_track, t_total, errors, lost = [], [], [], [], 0
    for k in range(n_frames):
        t0 = time.perf_counter()
        frame = renderer.render(px[k])
        t1 = time.perf_counter()
        result = tracker.track(frame)
        t2 = time.perf_counter()
        t_render.append(t1 - t0)
        t_track.append(t2 - t1)
        t_total.append(t2 - t0)
        vis = result.visible
        lost += int((~vis).sum())
        errors.append((result.centroids[vis] - px[k, :3][vis]).ravel())
    err = np.concatenate(errors) if errors else np.empty(0)
    total = _median_ms(t_total)
    return {
        "render_ms": _median_ms(t_render),
        "track_ms": _median_ms(t_track),
        "total_ms": total,
        "fps": 1e3 / total,
        "rms_px": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        "max_px": float(np.abs(err).max()) if err.size else float("nan"),
        "lost_fraction": lost / (3 * n_frames),
        "n_frames": int(n_frames),
        "width": int(width),
        "height": int(height),
    }


def _single_runner(env_id: str, physics: str, steps: int):
    """One env through ``gym.make`` (default wrappers, reset by hand at truncation): a function
    that times ``steps`` steps and returns ``(steps/s CPU, steps/s wall)``."""
    import gymnasium as gym

    import vsensor_env  # noqa: F401

    env = gym.make(env_id, physics=physics)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, 1)).astype(np.float32)

    def run() -> tuple[float, float]:
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(steps):
            if env.step(actions[k])[3]:
                env.reset()
        return steps / max(time.process_time() - c0, 1e-9), steps / (time.perf_counter() - w0)

    return run


def _vector_runner(env_id: str, num_envs: int):
    """The native vector env: a function that times one whole episode (1800 steps), which
    includes one autoreset of every env (the first episode runs here, untimed)."""
    import gymnasium as gym

    import vsensor_env  # noqa: F401

    env = gym.make_vec(env_id, num_envs=num_envs)
    steps = env.unwrapped.max_episode_steps
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (64, num_envs, 1)).astype(np.float32)

    def run() -> tuple[float, float]:
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(steps):
            env.step(actions[k % 64])
        n = steps * num_envs
        return n / max(time.process_time() - c0, 1e-9), n / (time.perf_counter() - w0)

    run()  # warm-up: the first episode has no autoreset
    return run


def _interleaved(runners: dict, rounds: int) -> dict[str, dict[str, float]]:
    """Medians of ``rounds`` runs of each runner, taken in turn, so that every figure sees the
    same load on a shared machine (their ratios are the steadier for it)."""
    runs: dict[str, list] = {name: [] for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            runs[name].append(run())
    return {
        name: {
            "cpu": statistics.median(r[0] for r in rs),
            "wall": statistics.median(r[1] for r in rs),
            "cpu_range": [min(r[0] for r in rs), max(r[0] for r in rs)],
        }
        for name, rs in runs.items()
    }


def _vector_report(args: argparse.Namespace) -> tuple[dict, bool]:
    """Single env and vector env side by side, measured in turn."""
    n, ok = args.num_envs, True
    print(
        f"\nsingle env vs native vector env, points mode, one core (env steps/s; median CPU "
        f"time, wall in brackets; {args.vector_repeats} rounds, each of {args.steps} single-env "
        f"steps and one whole vector-env episode with its autoreset, N = {n})"
    )
    print(f"  {'id':24s} {'single pymunk':>15s} {'single analytic':>17s} {'vector':>16s} {'x':>7s}")
    out: dict = {}
    for env_id in VECTOR_IDS:
        figs = _interleaved(
            {
                "single_pymunk": _single_runner(env_id, "pymunk", args.steps),
                "single_analytic": _single_runner(env_id, "analytic", args.steps),
                "vector": _vector_runner(env_id, n),
            },
            args.vector_repeats,
        )
        pym, ana, vec = figs["single_pymunk"], figs["single_analytic"], figs["vector"]
        ratio = vec["cpu"] / pym["cpu"]
        passed = ratio >= TARGET_VECTOR_RATIO and (
            env_id != "FourBarVisionPaper-v0" or vec["cpu"] >= TARGET_VECTOR_SPS
        )
        judged = n == TARGET_VECTOR_ENVS  # the targets are set at N = 1024
        ok &= passed or not judged
        print(
            f"  {env_id:24s} {pym['cpu']:>15,.0f} {ana['cpu']:>17,.0f} {vec['cpu']:>16,.0f} "
            f"{ratio:>6.0f}x  {_status(passed) if judged else '-'}"
        )
        walls = [f"[{fig['wall']:,.0f}]" for fig in (pym, ana, vec)]
        print(
            f"  {'':24s} {walls[0]:>15s} {walls[1]:>17s} {walls[2]:>16s} "
            f"{vec['wall'] / pym['wall']:>6.0f}x"
        )
        out[env_id] = {**figs, "ratio_cpu": ratio, "num_envs": n}
    print(
        f"  targets at N = {TARGET_VECTOR_ENVS}: vector FourBarVisionPaper-v0 >= "
        f"{TARGET_VECTOR_SPS:,.0f} env steps/s; >= {TARGET_VECTOR_RATIO:.0f}x the single env "
        "(default physics, CPU time) for both ids"
    )
    return out, ok


def _backend_runner(backend: str, num_envs: int, steps: int, device: str = "cpu"):
    """The native vector env of ``FourBarVisionPaper-v0`` on a backend: a function that times
    ``steps`` steps and returns env steps/s (wall, the device synchronised)."""
    import gymnasium as gym

    import vsensor_env  # noqa: F401

    if backend == "numpy":
        env = gym.make_vec("FourBarVisionPaper-v0", num_envs=num_envs)
        actions = np.random.default_rng(0).uniform(-1, 1, (64, num_envs, 1))
        sync = lambda: None  # noqa: E731
    else:
        import torch

        env = gym.make_vec(
            "FourBarVisionPaper-v0", num_envs=num_envs, backend="torch", device=device,
            tensors=True,
        )  # fmt: skip
        gen = torch.Generator(device=env.device).manual_seed(0)
        actions = torch.rand((64, num_envs, 1), generator=gen, device=env.device,
                             dtype=torch.float64) * 2 - 1  # fmt: skip
        sync = torch.cuda.synchronize if env.device.type == "cuda" else (lambda: None)
    env.reset(seed=0)
    for k in range(min(steps, 20)):
        env.step(actions[k % 64])  # warm-up: allocations, kernels, caches

    def run() -> float:
        sync()
        t0 = time.perf_counter()
        for k in range(steps):
            env.step(actions[k % 64])
        sync()
        return steps * num_envs / (time.perf_counter() - t0)

    return run


def _backend_report(args: argparse.Namespace) -> tuple[dict, bool]:
    """Torch backend on ``--device`` against the numpy backend on one core, same N."""
    from zoo.base import resolve_device

    device = str(resolve_device(args.device))
    n, steps = args.num_envs, args.backend_steps
    name = device
    if device.startswith("cuda"):
        import torch

        name = f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    runs = {"numpy": [], "torch": []}
    numpy_run = _backend_runner("numpy", n, steps)
    torch_run = _backend_runner("torch", n, steps, device)
    for _ in range(args.vector_repeats):
        runs["numpy"].append(numpy_run())
        runs["torch"].append(torch_run())
    np_sps, t_sps = (statistics.median(runs[k]) for k in ("numpy", "torch"))
    ratio = t_sps / np_sps
    judged = n == TARGET_TORCH_ENVS and device.startswith("cuda")
    ok = t_sps >= TARGET_TORCH_SPS and ratio >= TARGET_TORCH_RATIO
    verdict = _status(ok) if judged else "-"
    print(
        f"\nnative vector env, FourBarVisionPaper-v0 (all sources), N = {n}, {steps} steps, "
        f"wall time, median of {args.vector_repeats}:"
    )
    print(f"  numpy backend, one CPU core : {np_sps:>16,.0f} env steps/s")
    print(f"  torch backend, {name:13s}: {t_sps:>16,.0f} env steps/s  ({ratio:.1f}x)  {verdict}")
    print(
        f"  targets on a GPU at N = {TARGET_TORCH_ENVS}: >= {TARGET_TORCH_SPS:.0e} env steps/s "
        f"and >= {TARGET_TORCH_RATIO:.0f}x the numpy backend"
    )
    return {"device": name, "num_envs": n, "steps": steps, "numpy_sps": np_sps,
            "torch_sps": t_sps, "ratio": ratio}, ok or not judged  # fmt: skip


def _pixels_mode(steps: int, repeats: int) -> tuple[list[float], float, float]:
    import gymnasium as gym

    import vsensor_env  # noqa: F401

    env = gym.make("FourBarVision-v0", obs_mode="pixels")
    rates = []
    errors = []
    for r in range(repeats):
        env.reset(seed=r)
        t0 = time.perf_counter()
        for k in range(steps):
            _, _, _, _, info = env.step(np.array([np.sin(0.05 * k)], np.float32))
            if r == 0:
                errors.append(info["measured_px"] - info["points_px"])
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    err = np.asarray(errors)
    return rates, float(np.sqrt(np.nanmean(err**2))), float(np.nanmax(np.abs(err)))


def imaging_pixels_figures(
    imaging: str,
    n_frames: int = 600,
    width: int = 2240,
    height: int = 1200,
    *,
    seed: int = 0,
) -> dict[str, float]:
    """The env's pixels mode with an ``imaging`` spec (real footage, tracked by the footage
    tracker as ``vsensor track`` tracks it), ``n_frames`` steps of a varying crank speed:
    the env's steps/s (medians of wall and CPU time per step: physics, imaging, tracking),
    the fraction of frames with all three markers located (``located_pct``), the tracking
    error of the located markers against the env's true projection (``rms_px``, ``max_px``)
    and the mean confidence; and, for comparison, the plain HSV tracker (the pixels mode's
    before issue 21) on the same frames: ``hsv_located_pct`` and ``hsv_wrong_pct`` (markers it
    reported more than 3 marker radii from the truth, in % of the markers it reported)."""
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.vision.tracking import MarkerTracker

    env = FourBarVisionEnv(obs_mode="pixels", width=width, height=height, imaging=imaging)
    obs, info = env.reset(seed=seed)
    radius = env._renderer.marker_radius_px
    hsv = MarkerTracker(expected_radius_px=radius)
    steps, frames, wall, cpu = [info], [hsv.track(obs)], [], []
    for k in range(1, n_frames):
        w, c = time.perf_counter(), time.process_time()
        obs, _, _, _, info = env.step(np.array([np.sin(0.05 * k)], np.float32))
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
        steps.append(info)
        frames.append(hsv.track(obs))  # outside the env's timing
    env.close()
    visible = np.array([i["visible"] for i in steps])
    err = np.array([i["measured_px"] - i["points_px"] for i in steps])[visible]
    truth = np.array([i["points_px"] for i in steps])
    hsv_vis = np.array([r.visible for r in frames])
    hsv_err = np.hypot(*(np.array([r.centroids for r in frames]) - truth).transpose(2, 0, 1))
    wrong = hsv_vis & ~(np.nan_to_num(hsv_err, nan=np.inf) <= 3.0 * radius)
    return {
        "imaging": imaging,
        "steps_per_s": 1.0 / float(np.median(wall)) if wall else float("nan"),
        "steps_per_cpu_s": 1.0 / float(np.median(cpu)) if cpu else float("nan"),
        "located_pct": 100.0 * float(visible.all(axis=1).mean()),
        "rms_px": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        "max_px": float(np.abs(err).max()) if err.size else float("nan"),
        "confidence_mean": float(np.mean([i["confidence"] for i in steps])),
        "hsv_located_pct": 100.0 * float(hsv_vis.all(axis=1).mean()),
        "hsv_wrong_pct": 100.0 * float(wrong.sum() / max(1, hsv_vis.sum())),
        "n_frames": int(n_frames),
        "width": int(width),
        "height": int(height),
    }


def _status(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_figures_out_argument

    parser = argparse.ArgumentParser(
        prog="vsensor perf env",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--steps", type=int, default=6000, help="points-mode steps per repeat")
    parser.add_argument("--frames", type=int, default=600, help="pixels-mode frames per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="repeats (the median is quoted)")
    parser.add_argument("--num-envs", type=int, default=1024, help="vector env size N")
    parser.add_argument(
        "--vector-repeats", type=int, default=5, help="rounds of the side-by-side (median)"
    )
    parser.add_argument(
        "--vector-only", action="store_true", help="only the single-vs-vector comparison"
    )
    parser.add_argument(
        "--backend", choices=("numpy", "torch"), default="numpy",
        help="torch: time the vector env's torch backend against numpy (module docstring)",
    )  # fmt: skip
    parser.add_argument("--device", default="cpu", help="torch backend's device (cpu, cuda, ...)")
    parser.add_argument(
        "--backend-steps", type=int, default=300, help="steps per round of the backend timing"
    )
    parser.add_argument(
        "--imaging", metavar="SPEC", action="append", default=None,
        help="only the pixels mode with this imaging spec (repeatable; e.g. phone or "
        "background=coffee,distractors=1): the footage tracker's located frames and error, "
        "against the HSV tracker's on the same frames (imaging_pixels_figures)",
    )  # fmt: skip
    add_figures_out_argument(parser)
    return parser


def _imaging_report(args: argparse.Namespace) -> tuple[list[dict], bool]:
    """``--imaging``: the footage-tracked pixels mode of each spec; ok when every spec has all
    three markers located on >= 99 % of the frames (issue 21)."""
    rows = [imaging_pixels_figures(spec, n_frames=args.frames) for spec in args.imaging]
    print(f"FourBarVision-v0 pixels mode with imaging, 2240 x 1200, {args.frames} frames")
    for r in rows:
        ok = r["located_pct"] >= 99.0
        print(
            f"  {r['imaging']}: all three located {r['located_pct']:.1f} % of frames, "
            f"{r['rms_px']:.3f} px RMS ({r['max_px']:.3f} max), confidence "
            f"{r['confidence_mean']:.3f}; {r['steps_per_s']:,.1f} steps/s "
            f"({r['steps_per_cpu_s']:,.1f} per CPU s)  {_status(ok)}"
        )
        print(
            f"    HSV tracker on the same frames: all three {r['hsv_located_pct']:.1f} %, "
            f"{r['hsv_wrong_pct']:.1f} % of its markers wrong (> 3 marker radii off)"
        )
    return rows, all(r["located_pct"] >= 99.0 for r in rows)


def _one_report(
    args: argparse.Namespace, key: str, report: Callable[[argparse.Namespace], tuple[Any, bool]]
) -> int:
    """Run one ``report(args) -> (figures, ok)``, write ``{key: figures}`` to ``--out`` if given;
    the exit status (1 where a figure misses its target)."""
    from vsensor_env.commands._io import write_figures

    figures, ok = report(args)
    if args.out:
        write_figures(args.out, {key: figures})
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(parser, argv)
    if min(args.steps, args.frames, args.repeats, args.num_envs, args.vector_repeats) < 1:
        parser.error(
            "--steps, --frames, --repeats, --num-envs and --vector-repeats must be positive"
        )
    modes = [f for f, on in (("--backend torch", args.backend == "torch"),
                             ("--imaging", bool(args.imaging)),
                             ("--vector-only", args.vector_only)) if on]  # fmt: skip
    if len(modes) > 1:  # each is a report of its own: one would silently be skipped
        parser.error(f"{' and '.join(modes)} are separate reports; give one of them")
    # One core, on purpose: the targets are per core.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)

    if args.backend == "torch":
        import torch

        torch.set_num_threads(1)  # on purpose: the CPU figures are per core
        return _one_report(args, "backend", _backend_report)
    if args.imaging:
        return _one_report(args, "imaging", _imaging_report)
    if args.vector_only:
        return _one_report(args, "vector", _vector_report)

    points = _single_runner("FourBarVision-v0", "pymunk", args.steps)
    sps = _interleaved({"points": points}, args.repeats)["points"]
    rt = [render_track_figures(n_frames=args.frames, seed=r) for r in range(args.repeats)]
    env_fps, env_rms, env_max = _pixels_mode(args.frames, max(1, args.repeats // 2))
    figures = {
        "points_steps_per_s": sps["cpu"],
        "points_steps_per_s_wall": sps["wall"],
        "render_ms": statistics.median(r["render_ms"] for r in rt),
        "track_ms": statistics.median(r["track_ms"] for r in rt),
        "render_track_fps": statistics.median(r["fps"] for r in rt),
        "render_track_rms_px": statistics.median(r["rms_px"] for r in rt),
        "pixels_env_steps_per_s": statistics.median(env_fps),
        "pixels_env_rms_px": env_rms,
        "pixels_env_max_px": env_max,
    }
    checks = [
        figures["points_steps_per_s"] >= TARGET_POINTS_SPS,
        figures["render_track_fps"] >= TARGET_PIXELS_FPS,
        max(figures["render_track_rms_px"], env_rms) <= TARGET_TRACK_RMS_PX,
    ]
    print(f"FourBarVision-v0 benchmark (one core, medians of {args.repeats} repeats)")
    print(
        f"  points mode via gym.make : {figures['points_steps_per_s']:>10,.0f} steps/s  "
        f"(CPU time; wall {sps['wall']:,.0f}; target >= {TARGET_POINTS_SPS:,.0f})  "
        f"{_status(checks[0])}"
    )
    print(
        f"  render + track 2240x1200 : {figures['render_track_fps']:>10,.0f} frames/s "
        f"(render {figures['render_ms']:.2f} ms, track {figures['track_ms']:.2f} ms; "
        f"target >= {TARGET_PIXELS_FPS:.0f})  "
        f"{_status(checks[1])}"
    )
    print(
        f"  pixels mode env step     : {figures['pixels_env_steps_per_s']:>10,.0f} steps/s "
        f"(physics + render + track + copy of the frame)"
    )
    print(
        f"  tracking error           : {figures['render_track_rms_px']:.4f} px RMS "
        f"(env: {env_rms:.4f} RMS, {env_max:.4f} max; target <= {TARGET_TRACK_RMS_PX})  "
        f"{_status(checks[2])}"
    )
    figures["vector"], ok = _vector_report(args)
    if args.out:
        write_figures(args.out, figures)
    return 0 if ok and all(checks) else 1
