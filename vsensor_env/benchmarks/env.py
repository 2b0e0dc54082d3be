"""``vsensor bench env``: environment speed and tracking accuracy.

Prints (medians of repeats):

* steps/s through ``gym.make("FourBarVision-v0")`` with its default wrappers, points mode;
* render + track frames/s at full resolution (2240 x 1200), for the renderer and tracker alone
  and through the env in pixels mode (physics included);
* the noise-free tracking error against the projected truth, in px RMS.

Targets (issue 3, one core): >= 10,000 steps/s in points mode, >= 240 frames/s render + track,
<= 0.1 px RMS.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

TARGET_POINTS_SPS = 10_000.0
TARGET_PIXELS_FPS = 240.0
TARGET_TRACK_RMS_PX = 0.1


def _points_mode_steps_per_s(steps: int, repeats: int) -> list[float]:
    import gymnasium as gym

    import vsensor_env  # noqa: F401

    env = gym.make("FourBarVision-v0")
    env.reset(seed=0)
    rates = []
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, 1)).astype(np.float32)
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for k in range(steps):
            _, _, _, truncated, _ = env.step(actions[k])
            if truncated:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return rates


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


def _status(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="vsensor bench env",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--steps", type=int, default=6000, help="points-mode steps per repeat")
    parser.add_argument("--frames", type=int, default=600, help="pixels-mode frames per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="repeats (the median is quoted)")
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.frames < 1 or args.repeats < 1:
        parser.error("--steps, --frames and --repeats must be positive")
    # One core, on purpose: the targets are per core.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)

    from vsensor_env.vision.render import bench_render_track

    sps = _points_mode_steps_per_s(args.steps, args.repeats)
    rt = [bench_render_track(n_frames=args.frames, seed=r) for r in range(args.repeats)]
    env_fps, env_rms, env_max = _pixels_mode(args.frames, max(1, args.repeats // 2))
    figures = {
        "points_steps_per_s": statistics.median(sps),
        "render_ms": statistics.median(r["render_ms"] for r in rt),
        "track_ms": statistics.median(r["track_ms"] for r in rt),
        "render_track_fps": statistics.median(r["fps"] for r in rt),
        "render_track_rms_px": statistics.median(r["rms_px"] for r in rt),
        "pixels_env_steps_per_s": statistics.median(env_fps),
        "pixels_env_rms_px": env_rms,
        "pixels_env_max_px": env_max,
    }
    print(f"FourBarVision-v0 benchmark (one core, medians of {args.repeats} repeats)")
    print(
        f"  points mode via gym.make : {figures['points_steps_per_s']:>10,.0f} steps/s  "
        f"(target >= {TARGET_POINTS_SPS:,.0f})  "
        f"{_status(figures['points_steps_per_s'] >= TARGET_POINTS_SPS)}"
    )
    print(
        f"  render + track 2240x1200 : {figures['render_track_fps']:>10,.0f} frames/s "
        f"(render {figures['render_ms']:.2f} ms, track {figures['track_ms']:.2f} ms; "
        f"target >= {TARGET_PIXELS_FPS:.0f})  "
        f"{_status(figures['render_track_fps'] >= TARGET_PIXELS_FPS)}"
    )
    print(
        f"  pixels mode env step     : {figures['pixels_env_steps_per_s']:>10,.0f} steps/s "
        f"(physics + render + track + copy of the frame)"
    )
    print(
        f"  tracking error           : {figures['render_track_rms_px']:.4f} px RMS "
        f"(env: {env_rms:.4f} RMS, {env_max:.4f} max; target <= {TARGET_TRACK_RMS_PX})  "
        f"{_status(max(figures['render_track_rms_px'], env_rms) <= TARGET_TRACK_RMS_PX)}"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=2)
    return 0
