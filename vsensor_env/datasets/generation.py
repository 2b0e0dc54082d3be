"""Dataset generation: the paper's Datasets 1-3 through the env's own physics and measurement.

**Episodes.** A dataset is a sequence of episodes; each one is exactly one episode of
``FourBarVision-v0`` wrapped in :class:`~vsensor_env.wrappers.MeasurementUncertainty` (with the
dataset's specs) and :class:`~vsensor_env.wrappers.MotionLawFollower`, reset with
``seed=episode_seed[e]`` and ``options={"time_offset": t0_e, "crank_angle": angle_e}``, then
stepped ``frames - 1`` times. Episode ``e`` covers law time ``t0_e = e * episode_seconds``; its
crank angle starts where one continuous run of the law would be (the frame-by-frame linear
speed ramps integrated exactly), so consecutive episodes join up in time and angle and the
whole law is used once. Dataset 2 uses 30 s episodes: 100 camera poses (and dL draws) for the
3000 s law, as many as the physics restarts cost nothing. The physics restarts at each episode
start from the law's state (consistent velocities, zero acceleration at that first frame);
windows never cross an episode boundary.

**Fast path.** :func:`generate` does not step the gym env: per episode it runs the pymunk
simulation with the very speed commands the follower would send
(:func:`~vsensor_env.wrappers.follower_speed_commands`), draws the uncertainties with the
wrappers' own sources and seeds, and applies the vectorised measurement chain
(:mod:`vsensor_env.measurement`). The result equals the wrapped env's ``info`` to ~1e-9 mm (a
test checks it). ``mode="pixels"`` renders every frame and runs the HSV tracker instead of the
analytic projection (about 20-30 ms per 2240 x 1200 frame); the images are not stored.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from vsensor_env.datasets.definitions import dataset_definition
from vsensor_env.datasets.format import EPISODE_ARRAYS, FORMAT, FORMAT_VERSION, FRAME_ARRAYS
from vsensor_env.envs.wrappers import follower_speed_commands
from vsensor_env.measurement.chain import calibrate_mm_per_px, in_frame, joints_px, px_to_points_mm
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import MotionLaw, MultiSine, law_from_dict, law_speed_bounds
from vsensor_env.physics.simulation import FourBarSimulation, states_to_arrays
from vsensor_env.uncertainty.sources import CameraPoseSource, CentroidSource, CrankLengthSource
from vsensor_env.uncertainty.specs import spec_to_dict
from vsensor_env.uncertainty.tables import POSE_OFFSETS
from vsensor_env.vision.camera import CameraPose, joint_points_px

MODES = ("points", "pixels")

_POSE_KEYS = ("Xc", "Yc", "Zc", "roll", "Xt", "Yt", "Zt")


def _env_settings(mechanism: FourBarMechanism) -> dict[str, Any]:
    """The settings of a default ``FourBarVisionEnv``: the fast path must use the same."""
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    env = FourBarVisionEnv(mechanism=mechanism)
    cam = env.camera
    return {
        "frame_rate": env.frame_rate,
        "width": env.width,
        "height": env.height,
        "min_crank_speed": env.min_crank_speed,
        "max_crank_speed": env.max_crank_speed,
        "substeps": env.simulation.substeps,
        "iterations": env.simulation.iterations,
        "error_bias": env.simulation.error_bias,
        "camera": {
            "model": type(cam).__name__,
            "pose": cam.pose.to_dict(),
            "afov_deg": cam.afov_deg,
            "width": cam.width,
            "height": cam.height,
        },
    }


def _ramp_angles(law: MotionLaw, angle0: float, n_frames: int, settings: dict) -> np.ndarray:
    """Crank angle [rad] at every frame of one continuous follower run from ``angle0``.

    The crank speed ramps linearly from command to command over each frame, so the angle
    increment of a frame is the trapezoid ``(w_k + w_{k+1}) / 2 * dt`` exactly.
    """
    cmd = follower_speed_commands(
        law,
        0.0,
        n_frames - 1,
        settings["frame_rate"],
        settings["min_crank_speed"],
        settings["max_crank_speed"],
    )
    w = np.concatenate([[float(law.speed(0.0))], cmd])
    inc = 0.5 * (w[:-1] + w[1:]) / settings["frame_rate"]
    return angle0 + np.concatenate([[0.0], np.cumsum(inc)])


# ------------------------------------------------------------------------ one episode
def _camera(settings: dict, pose: CameraPose):
    from vsensor_env.vision.camera import OrthographicCamera

    cam = settings["camera"]
    if cam["model"] != "OrthographicCamera":
        raise ValueError(f"camera model {cam['model']!r} is not supported; only orthographic")
    return OrthographicCamera(pose, cam["afov_deg"], cam["width"], cam["height"])


def _run_episode(task: dict[str, Any], progress: Callable[[int], None] | None = None) -> dict:
    """One episode through the fast path (a top-level function, so workers can run it)."""
    mech = FourBarMechanism.from_dict(task["mechanism"])
    law = law_from_dict(task["law"])
    st = task["settings"]
    n, t0, seed = task["frames"], task["time_offset"], task["seed"]
    base_camera = _camera(st, CameraPose.from_dict(st["camera"]["pose"]))
    unc = task["uncertainty"]

    # Uncertainties, drawn exactly as the wrappers draw them at reset (same sources, seeds).
    pose, offsets, resamples = base_camera.pose, dict.fromkeys(POSE_OFFSETS, 0.0), 0
    dl_mm = 0.0
    centroid = np.zeros((n, 3, 2))
    if unc is not None:
        pose_src = CameraPoseSource({k: unc[k] for k in POSE_OFFSETS}, **task["pose_options"])
        pose_src.bind(base_camera, mech)
        pose_src.seed(seed)
        pose, offsets, resamples, _ = pose_src.draw()
        length_src = CrankLengthSource(unc["delta_L_mm"])
        length_src.seed(seed)
        dl_mm = length_src.draw()
        centroid_src = CentroidSource(unc["centroid"])
        centroid_src.seed(seed)
        centroid = centroid_src.draw(n)  # reset observation, then one per step
    camera = base_camera.with_pose(pose)
    mm_per_px = calibrate_mm_per_px(camera, mech, mech.crank_length + dl_mm / 1000.0)

    # Physics: the env's speed-control path with the follower's commands.
    sim = FourBarSimulation(
        mech,
        frame_rate=st["frame_rate"],
        substeps=st["substeps"],
        iterations=st["iterations"],
        error_bias=st["error_bias"],
        control="speed",
    )
    commands = follower_speed_commands(
        law, t0, n - 1, st["frame_rate"], st["min_crank_speed"], st["max_crank_speed"]
    ).tolist()
    states = [sim.reset(task["crank_angle0"], float(law.speed(t0)), 0.0)]
    step = sim.step_speed
    block = 2000
    for i in range(0, len(commands), block):
        states.extend([step(c) for c in commands[i : i + block]])
        if progress is not None and task["mode"] == "points":
            progress(min(block, len(commands) - i))
    phys = states_to_arrays(states)

    true_px = joints_px(camera, mech, phys["p1"], phys["p2"])
    visible = in_frame(true_px, camera.width, camera.height)
    if task["mode"] == "points":
        measured = true_px + centroid
    else:
        measured, tracked = _track_frames(camera, mech, phys, progress)
        visible &= tracked
        measured = measured + centroid
    measured[~visible] = np.nan
    points = px_to_points_mm(measured, mm_per_px)
    if progress is not None and task["mode"] == "points":
        progress(1)  # the reset frame
    return {
        "time": t0 + np.arange(n) / st["frame_rate"],
        "points": points,
        "measured_px": measured,
        "true_px": true_px,
        "visible": visible,
        "centroid_offsets_px": centroid,
        "reactions": phys["reactions"],
        "crank": phys["crank"],
        "episode_camera_offset": np.array([offsets[k] for k in POSE_OFFSETS]),
        "episode_camera_pose": np.array([pose.to_dict()[k] for k in _POSE_KEYS]),
        "episode_pose_resamples": resamples,
        "episode_crank_length_error_mm": dl_mm,
        "episode_mm_per_px": mm_per_px,
    }


def _track_frames(camera, mech: FourBarMechanism, phys: dict, progress) -> tuple:
    """Render every frame and run the HSV tracker: (measured (n, 3, 2) px, found (n, 3))."""
    try:
        from vsensor_env.vision.render import FrameRenderer
        from vsensor_env.vision.tracking import MarkerTracker
    except ImportError as exc:
        raise ValueError(f"mode='pixels' needs the renderer and the tracker: {exc}") from exc
    renderer = FrameRenderer(camera, mech)
    tracker = MarkerTracker()
    px_all = joint_points_px(camera, mech, phys["p1"], phys["p2"])  # P0, P1, P2, B
    n = px_all.shape[0]
    measured = np.empty((n, 3, 2))
    found = np.empty((n, 3), bool)
    for k in range(n):
        result = tracker.track(renderer.render(px_all[k]))
        measured[k] = np.asarray(result.centroids, dtype=float)
        found[k] = np.asarray(result.visible, dtype=bool)
        if progress is not None and (k % 50 == 49 or k == n - 1):
            progress(50 if k % 50 == 49 else (k + 1) % 50)
    return measured, found


# --------------------------------------------------------------------------- generate
def generate(
    dataset: int,
    *,
    seed: int = 0,
    seconds: float | None = None,
    episode_seconds: float | None = None,
    mode: str = "points",
    workers: int = 1,
    progress: bool = True,
    mechanism: FourBarMechanism | Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Generate Dataset 1, 2 or 3 (see the module docstring) and return it as a dict.

    Arguments:
        dataset: 1, 2 or 3.
        seed: non-negative integer; fixes the training law (Datasets 1 and 2 share it) and
            every episode's uncertainty draws.
        seconds: duration [s]; default the paper's (3000, 3000, 15).
        episode_seconds: episode length [s]; default 30 for Dataset 2, one episode otherwise.
        mode: ``"points"`` (analytic projection) or ``"pixels"`` (render + HSV tracking).
        workers: processes to spread the episodes over (one episode runs in one process).
        progress: show a tqdm progress bar.
        mechanism: linkage (default ``FourBarMechanism()``).

    Returns:
        A dict of per-frame arrays (:data:`FRAME_ARRAYS`), per-episode arrays
        (:data:`EPISODE_ARRAYS`) and ``metadata``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    seed = int(seed)
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} must be one of {MODES}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a positive integer")
    if isinstance(mechanism, Mapping):
        mechanism = FourBarMechanism.from_dict(dict(mechanism))
    mech = mechanism if mechanism is not None else FourBarMechanism()
    definition = dataset_definition(dataset, seed)
    law: MotionLaw = definition["law"]
    seconds = definition["seconds"] if seconds is None else float(seconds)
    if episode_seconds is None:
        episode_seconds = definition["episode_seconds"]
    settings = _env_settings(mech)
    fps = settings["frame_rate"]
    n_frames = int(round(seconds * fps)) if math.isfinite(seconds) else 0
    if n_frames < 1:
        raise ValueError(f"seconds={seconds!r} must give at least one frame at {fps} fps")
    ep_frames = n_frames if episode_seconds is None else int(round(float(episode_seconds) * fps))
    if ep_frames < 1:
        raise ValueError(f"episode_seconds={episode_seconds!r} must give at least one frame")
    lo, hi = law_speed_bounds(law, 0.0, seconds, fps)
    if lo < settings["min_crank_speed"] or hi > settings["max_crank_speed"]:
        raise ValueError(
            f"the law's speed range [{lo:.4g}, {hi:.4g}] rad/s exceeds the env's command range "
            f"[{settings['min_crank_speed']:.4g}, {settings['max_crank_speed']:.4g}] rad/s"
        )

    starts = np.arange(0, n_frames, ep_frames)
    n_eps = len(starts)
    sizes = np.diff(np.append(starts, n_frames))
    ep_seeds = np.random.SeedSequence([seed, dataset]).generate_state(n_eps, np.uint32)
    angles = _ramp_angles(law, 0.0, n_frames, settings)[starts]
    unc = definition["uncertainty"]
    unc_dicts = None if unc is None else {k: _spec_json(v) for k, v in unc.items()}
    pose_options = {"out_of_frame": "resample", "margin_px": None, "max_attempts": 1000}
    tasks = [
        {
            "mechanism": mech.to_dict(),
            "law": law.to_dict(),
            "settings": settings,
            "frames": int(sizes[e]),
            "time_offset": float(starts[e] / fps),
            "crank_angle0": float(angles[e]),
            "seed": int(ep_seeds[e]),
            "mode": mode,
            "uncertainty": unc_dicts,
            "pose_options": pose_options,
        }
        for e in range(n_eps)
    ]
    results = _run_tasks(tasks, workers, progress, n_frames, f"Dataset {dataset} ({mode})")

    data: dict[str, Any] = {}
    for name in FRAME_ARRAYS:
        if name == "episode":
            continue
        data[name] = np.concatenate([r[name] for r in results])
    data["episode"] = np.repeat(np.arange(n_eps, dtype=np.int32), sizes)
    for name in EPISODE_ARRAYS:
        if name in results[0]:
            data[name] = np.array([r[name] for r in results])
    data["episode_start"] = starts.astype(np.int64)
    data["episode_seed"] = ep_seeds.astype(np.int64)
    data["episode_time_offset"] = starts / fps
    data["episode_crank_angle0"] = angles
    for name, (_, dtype, _) in {**FRAME_ARRAYS, **EPISODE_ARRAYS}.items():
        data[name] = np.ascontiguousarray(data[name], dtype=dtype)

    from vsensor_env import __version__

    data["metadata"] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "dataset": int(dataset),
        "description": definition["description"],
        "package_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "generation": {
            "dataset": int(dataset),
            "seed": seed,
            "seconds": seconds,
            "episode_seconds": episode_seconds,
            "mode": mode,
            "mechanism": mech.to_dict(),
        },
        "frames": n_frames,
        "episodes": n_eps,
        "episode_frames": ep_frames,
        "frame_rate": fps,
        "mechanism": mech.to_dict(),
        "env": settings,
        "camera": settings["camera"],
        "law": law.to_dict(),
        "law_seed": seed if isinstance(law, MultiSine) else None,
        "uncertainty": unc_dicts,
        "camera_offset_columns": list(POSE_OFFSETS),
        "camera_pose_columns": list(_POSE_KEYS),
        "out_of_frame": pose_options,
        "seeding": "episode_seed = SeedSequence([seed, dataset]).generate_state(episodes); "
        "each source draws from SeedSequence([episode_seed, "
        "vsensor_env.wrappers.STREAM_KEYS[source]])",
        "physics": "FourBarSimulation speed control with MotionLawFollower commands: the crank "
        "speed ramps linearly to law.speed(t_{k+1}) over each frame; physics "
        "restarts at each episode start",
        "arrays": {
            name: {"per": "frame", "shape": ["n", *shape], "dtype": dtype, "doc": doc}
            for name, (shape, dtype, doc) in FRAME_ARRAYS.items()
        }
        | {
            name: {"per": "episode", "shape": ["episodes", *shape], "dtype": dtype, "doc": doc}
            for name, (shape, dtype, doc) in EPISODE_ARRAYS.items()
        },
    }
    return data


def _spec_json(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: spec_to_dict(v) for k, v in value.items()}
    return spec_to_dict(value)


def _run_tasks(tasks: list[dict], workers: int, progress: bool, total: int, label: str) -> list:
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="frame", desc=label, smoothing=0.1)
    try:
        if workers == 1 or len(tasks) == 1:
            update = bar.update if bar is not None else None
            return [_run_episode(t, update) for t in tasks]
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn: no inherited state (threads, open files) in the workers.
        ctx = mp.get_context("spawn")
        results: list[Any] = [None] * len(tasks)
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as pool:
            futures = {pool.submit(_run_episode, t): i for i, t in enumerate(tasks)}
            from concurrent.futures import as_completed

            for fut in as_completed(futures):
                i = futures[fut]
                results[i] = fut.result()
                if bar is not None:
                    bar.update(tasks[i]["frames"])
        return results
    finally:
        if bar is not None:
            bar.close()


def regenerate(metadata: Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """Generate a dataset again from its metadata (``generate(**metadata["generation"])``)."""
    args = dict(metadata["generation"])
    args.update(overrides)
    return generate(args.pop("dataset"), **args)
