"""The paper's Datasets 1-3: generation, a self-describing file format, loading and windows.

Datasets (paper sections 3.1 and 3.2):

=====  ===================================  =======  ===========  ===============================
id     motion law                           seconds  episodes     measurement
=====  ===================================  =======  ===========  ===============================
1      multi-sine (Fig. 6), seeded          3000     1 of 3000 s  ideal: Table 1 camera, no noise
2      the same multi-sine                  3000     100 of 30 s  Table 3: pose and dL per episode,
                                                                  centroid noise per frame
3      ``Steps`` (Fig. 7)                   15       1            Table 5 pose and dL (fixed),
                                                                  2 px centroid noise per frame
=====  ===================================  =======  ===========  ===============================

At 60 fps, 3000 s are 180,000 frames (Dataset 1 gives 179,996 windows of 5 frames).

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

**File format** (``FORMAT_VERSION`` 1): an uncompressed ``.npz`` (numpy's zip of ``.npy``
arrays, readable with ``np.load(path, allow_pickle=False)``) holding the arrays of
:data:`FRAME_ARRAYS` (one row per frame) and :data:`EPISODE_ARRAYS` (one row per episode), and
``metadata_json``, a uint8 array of UTF-8 JSON (decode with
``json.loads(bytes(z["metadata_json"]))``). The metadata records the format, the dataset id,
the package version, the mechanism, camera and env settings, the motion law, the uncertainty
specs, the seeds and the generation arguments; ``generate(**metadata["generation"])``
regenerates the same arrays. Per-episode values are expanded per frame with
``data["episode_camera_offset"][data["episode"]]``. Files are written to a temporary file in the
target directory and moved into place, so an interrupted write never leaves a partial file.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.camera import CameraPose, joint_points_px
from vsensor_env.measurement import (
    calibrate_mm_per_px,
    in_frame,
    joints_px,
    px_to_points_mm,
)
from vsensor_env.mechanism import FourBarMechanism
from vsensor_env.motion import MotionLaw, MultiSine, Steps, law_from_dict
from vsensor_env.simulation import FourBarSimulation, states_to_arrays
from vsensor_env.wrappers import (
    POSE_OFFSETS,
    TABLE3,
    CameraPoseSource,
    CentroidSource,
    CrankLengthSource,
    follower_speed_commands,
    law_speed_bounds,
    paper_test_kwargs,
    spec_to_dict,
)

FORMAT = "fourbarvision-dataset"
FORMAT_VERSION = 1
MODES = ("points", "pixels")

#: Per-frame arrays: name -> (trailing shape, dtype, description with unit).
FRAME_ARRAYS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "time": ((), "float64", "law time [s] of the frame (t0 of its episode + k / frame_rate)"),
    "episode": ((), "int32", "episode index of the frame (0-based, non-decreasing)"),
    "points": (
        (4,),
        "float64",
        "measured [x1, y1, x2, y2] mm of P1, P2 relative to P0 (NaN: lost)",
    ),
    "measured_px": ((3, 2), "float64", "measured centroids (u, v) px of P0, P1, P2 (NaN: lost)"),
    "true_px": ((3, 2), "float64", "true projected centroids (u, v) px of P0, P1, P2"),
    "visible": ((3,), "bool", "marker found in the frame, per P0, P1, P2"),
    "centroid_offsets_px": ((3, 2), "float64", "centroid noise (du, dv) px added to P0, P1, P2"),
    "reactions": ((4,), "float64", "ground reactions [F_xA, F_yA, F_xB, F_yB] N (ground truth)"),
    "crank": ((3,), "float64", "crank angle [rad, unwrapped], speed [rad/s], accel. [rad/s^2]"),
}
#: Per-episode arrays: name -> (trailing shape, dtype, description with unit).
EPISODE_ARRAYS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "episode_start": ((), "int64", "index of the episode's first frame"),
    "episode_seed": ((), "int64", "reset seed of the episode (all sources derive from it)"),
    "episode_time_offset": ((), "float64", "law time t0 [s] at the episode's first frame"),
    "episode_crank_angle0": ((), "float64", "crank angle [rad] at the episode's first frame"),
    "episode_camera_offset": ((6,), "float64", "dXc, dYc, dZc mm, droll deg, dXt, dZt mm"),
    "episode_camera_pose": ((7,), "float64", "camera pose Xc, Yc, Zc mm, roll deg, Xt, Yt, Zt mm"),
    "episode_pose_resamples": ((), "int64", "out-of-frame camera draws rejected"),
    "episode_crank_length_error_mm": ((), "float64", "dL [mm] assumed by the calibration"),
    "episode_mm_per_px": ((), "float64", "px -> mm scale of the calibration [mm/px]"),
}
#: Keys every loaded dataset has (the zoo relies on them).
REQUIRED_KEYS = ("time", "points", "reactions", "episode")

_POSE_KEYS = ("Xc", "Yc", "Zc", "roll", "Xt", "Yt", "Zt")


# ------------------------------------------------------------------------- definitions
def _training_law(seed: int) -> MultiSine:
    """The Fig. 6 training law: a seeded multi-sine within [0.5, 3] rev/s (0.005-0.5 Hz)."""
    return MultiSine.random(seed)


def dataset_definition(dataset: int, seed: int) -> dict[str, Any]:
    """Law, duration, episode length and uncertainty specs of Dataset 1, 2 or 3."""
    if dataset == 1:
        return {
            "law": _training_law(seed),
            "seconds": 3000.0,
            "episode_seconds": None,
            "uncertainty": None,
            "description": "Dataset 1: ideal training data (multi-sine law, Table 1 camera)",
        }
    if dataset == 2:
        return {
            "law": _training_law(seed),
            "seconds": 3000.0,
            "episode_seconds": 30.0,
            "uncertainty": dict(TABLE3),
            "description": "Dataset 2: training data with Table 3 uncertainties "
            "(pose and dL per episode, centroid noise per frame)",
        }
    if dataset == 3:
        return {
            "law": Steps(),
            "seconds": 15.0,
            "episode_seconds": None,
            "uncertainty": paper_test_kwargs(),
            "description": "Dataset 3: test data (steps law, Table 5 camera and dL, "
            "2 px centroid noise per frame)",
        }
    raise ValueError(f"dataset={dataset!r} must be 1, 2 or 3")


def _env_settings(mechanism: FourBarMechanism) -> dict[str, Any]:
    """The settings of a default ``FourBarVisionEnv``: the fast path must use the same."""
    from vsensor_env.env import FourBarVisionEnv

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
    from vsensor_env.camera import OrthographicCamera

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
        from vsensor_env.render import FrameRenderer
        from vsensor_env.tracking import MarkerTracker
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


# ------------------------------------------------------------------------ save / load
def _validate(data: Mapping[str, Any], source: str) -> None:
    missing = [k for k in (*FRAME_ARRAYS, *EPISODE_ARRAYS, "metadata") if k not in data]
    if missing:
        raise ValueError(f"{source}: missing arrays {missing}")
    n = np.shape(data["time"])[0] if np.ndim(data["time"]) == 1 else -1
    if n < 1:
        raise ValueError(
            f"{source}: 'time' must be a non-empty 1-D array, got {np.shape(data['time'])}"
        )
    e = np.shape(data["episode_start"])[0] if np.ndim(data["episode_start"]) == 1 else -1
    for names, rows in ((FRAME_ARRAYS, n), (EPISODE_ARRAYS, e)):
        for name, (shape, _, _) in names.items():
            got = np.shape(data[name])
            if got != (rows, *shape):
                raise ValueError(
                    f"{source}: array {name!r} has shape {got}, expected {(rows, *shape)}"
                )
    ep = np.asarray(data["episode"])
    if e < 1 or ep[0] != 0 or np.any(np.diff(ep) < 0) or ep[-1] != e - 1:
        raise ValueError(f"{source}: 'episode' must rise from 0 to {e - 1} without decreasing")
    meta = data["metadata"]
    if not isinstance(meta, Mapping):
        raise ValueError(f"{source}: metadata must be a dict, got {type(meta).__name__}")
    if meta.get("frames") not in (None, n):
        raise ValueError(f"{source}: metadata says {meta.get('frames')} frames, arrays have {n}")


def save(path: str | os.PathLike, data: Mapping[str, Any]) -> Path:
    """Write a dataset to ``path`` (``.npz``, see the module docstring), atomically."""
    path = Path(path)
    _validate(data, str(path))
    arrays = {name: np.asarray(data[name]) for name in (*FRAME_ARRAYS, *EPISODE_ARRAYS)}
    meta = json.dumps(data["metadata"], sort_keys=True, allow_nan=True)
    arrays["metadata_json"] = np.frombuffer(meta.encode("utf-8"), dtype=np.uint8)
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise FileNotFoundError(f"directory {str(directory)!r} of {str(path)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would have
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:  # Ctrl-C included: never leave the temporary file behind
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def load(path: str | os.PathLike) -> dict[str, Any]:
    """Read a dataset written by :func:`save`; arrays plus the ``metadata`` dict.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not a readable dataset (truncated, corrupt, wrong format or
            version, missing arrays or inconsistent shapes); the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"dataset file {str(path)!r} does not exist")
    name = str(path)
    if not zipfile.is_zipfile(path):  # also catches truncation: the zip directory is at the end
        raise ValueError(f"{name}: truncated or corrupt dataset file (not a complete .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = set(z.files)
            if "metadata_json" not in files:
                raise ValueError(f"{name}: no 'metadata_json' entry; not a FourBarVision dataset")
            meta = json.loads(bytes(z["metadata_json"]).decode("utf-8"))
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise ValueError(f"{name}: metadata format is not {FORMAT!r}")
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                raise ValueError(
                    f"{name}: format_version {version!r} is not supported (this package reads "
                    f"version {FORMAT_VERSION}); regenerate it or upgrade fourbarvision"
                )
            data: dict[str, Any] = {}
            for key in (*FRAME_ARRAYS, *EPISODE_ARRAYS):
                if key not in files:
                    raise ValueError(f"{name}: missing array {key!r}")
                data[key] = z[key]
    except (zipfile.BadZipFile, OSError, EOFError, KeyError, UnicodeDecodeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith(name):
            raise  # one of ours, already explicit
        raise ValueError(f"{name}: truncated or corrupt dataset file ({exc})") from exc
    for key, (_, dtype, _) in {**FRAME_ARRAYS, **EPISODE_ARRAYS}.items():
        if data[key].dtype != np.dtype(dtype):
            raise ValueError(f"{name}: array {key!r} has dtype {data[key].dtype}, expected {dtype}")
    data["metadata"] = meta
    _validate(data, name)
    return data


# ----------------------------------------------------------------------------- windows
def make_windows(
    points: np.ndarray,
    reactions: np.ndarray,
    episode: np.ndarray | None = None,
    window: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Sliding windows of ``window`` frames that never cross an episode boundary.

    Returns ``X`` (m, window, 4) float32, the points of frames ``i - window + 1 .. i``, and
    ``y`` (m, 4) float32, the reactions of frame ``i``, in frame order. One episode of n frames
    gives ``n - window + 1`` windows (179,996 for 180,000 frames and window 5); the paper's
    flat (m, 20) input is ``X.reshape(m, -1)``. Episodes are runs of equal ``episode`` ids;
    episodes shorter than ``window`` give none. Windows with lost markers keep their NaNs.

    Raises:
        ValueError: bad shapes or window, or no episode with ``window`` frames.
    """
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window={window!r} must be an integer >= 1")
    window = int(window)
    pts = np.asarray(points)
    reac = np.asarray(reactions)
    if pts.ndim != 2 or reac.ndim != 2 or reac.shape[0] != pts.shape[0]:
        raise ValueError(
            f"points (n, 4) and reactions (n, 4) expected, got {pts.shape} and {reac.shape}"
        )
    n = pts.shape[0]
    ep = np.zeros(n, np.int64) if episode is None else np.asarray(episode)
    if ep.shape != (n,):
        raise ValueError(f"episode must have shape ({n},), got {ep.shape}")
    # start index of the run each frame belongs to
    new_run = np.ones(n, bool)
    new_run[1:] = ep[1:] != ep[:-1]
    run_start = np.maximum.accumulate(np.where(new_run, np.arange(n), 0))
    ends = np.flatnonzero(np.arange(n) - run_start >= window - 1)
    if ends.size == 0:
        raise ValueError(f"no episode has {window} or more frames (n={n})")
    idx = ends[:, None] + np.arange(1 - window, 1)
    return pts[idx].astype(np.float32), reac[ends].astype(np.float32)


# ------------------------------------------------------------------ windows from files
def drop_nonfinite(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove windows with NaN/inf (e.g. frames where a marker was lost); returns the count."""
    ok = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(y).all(axis=1)
    n_bad = int((~ok).sum())
    return (X[ok], y[ok], n_bad) if n_bad else (X, y, 0)


def load_windows(path: str | Path, window: int = 5) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(X, y, metadata)`` from a file, without windows that contain NaN/inf.

    Accepted: a ``.npz`` holding ready windows ``X`` (m, window, features) and ``y`` (m, 4), or a
    dataset (per-frame ``points``/``reactions``/``episode``) read by
    ``vsensor_env.datasets.load`` and cut into windows of ``window`` frames. Windows with lost
    markers (NaN) are dropped; ``metadata["dropped_windows"]`` says how many.
    """
    X, y, meta = _load_windows_raw(Path(path), window)
    X, y, n_bad = drop_nonfinite(X, y)
    meta["dropped_windows"] = n_bad
    if len(X) == 0:
        raise ValueError(f"{str(path)!r}: every window contains NaN/inf values")
    return X, y, meta


def _load_windows_raw(path: Path, window: int) -> tuple[np.ndarray, np.ndarray, dict]:
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                if "X" in z.files and "y" in z.files:
                    return np.asarray(z["X"]), np.asarray(z["y"]), {"source": str(path)}
        except (OSError, ValueError, EOFError):
            pass  # not a windows file: the dataset loader below says what is wrong with it
    d = load(path)
    missing = [k for k in ("points", "reactions") if k not in d]
    if missing:
        raise ValueError(
            f"{str(path)!r} has no {', '.join(missing)}; expected a dataset (points, reactions, "
            "episode) or windows (X, y)"
        )
    X, y = make_windows(d["points"], d["reactions"], d.get("episode"), window=window)
    meta = d.get("metadata", {})
    return X, y, dict(meta) if isinstance(meta, dict) else {"metadata": str(meta)}
