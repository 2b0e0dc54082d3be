"""Dataset generation: runs of the env itself, recorded frame by frame.

**One path.** Every episode of a dataset is one episode of ``FourBarVision-v0``, wrapped in
:class:`~vsensor_env.envs.wrappers.MeasurementUncertainty` (with the dataset's specs) and
:class:`~vsensor_env.envs.wrappers.MotionLawFollower`, reset with ``seed=episode_seed[e]`` and
``options={"time_offset": t0_e, "crank_angle": angle_e}``, then advanced ``frames - 1`` steps
with :meth:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv.step_many`: the env's own physics
calls, uncertainty draws and measurement chain, batched over the frames. Any env setting works
(``env_kwargs``: pinhole camera, another resolution or frame rate, another mechanism).
``mode="pixels"`` renders every frame and runs the HSV tracker (about 1-2 ms per 2240 x 1200
frame); the images are not stored.

**Physics.** ``physics="pymunk"`` (the env's default) or ``"analytic"`` (the same as
``env_kwargs={"physics": ...}``). With the analytic backend the episode's ``step_many`` computes
the physics of all its frames in one closed-form pass (the commands are known in advance), and
Dataset 2 takes about a second on one core instead of about ten; its reactions agree with
pymunk's within 0.01 % RMS of each component's half peak-to-peak (``vsensor perf datasets``).

**Episodes.** Episode ``e`` covers law time ``t0_e = e * episode_seconds``; its crank angle
starts where one continuous run of the law would be (the commanded speed ramps integrated as
the kinematic crank moves, :func:`~vsensor_env.physics.simulation.speed_ramp_angles`), so
consecutive episodes join up in time and angle and the whole law is used once. The physics
restarts at each episode start from the law's state (consistent velocities, zero acceleration
at that first frame); windows never cross an episode boundary.

Two entry points: :func:`generate` for the paper's Datasets 1-3
(:mod:`~vsensor_env.datasets.definitions`) and :func:`simulate_dataset` for any law and
uncertainty (the benchmark's scenarios use it). Both record in the metadata everything
:func:`regenerate` needs to produce the same arrays again.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from vsensor_env.datasets.definitions import dataset_definition, training_law_record
from vsensor_env.datasets.format import EPISODE_ARRAYS, FORMAT, FORMAT_VERSION, FRAME_ARRAYS
from vsensor_env.physics.linkage import Linkage, as_linkage
from vsensor_env.physics.motion import MotionLaw, MultiSine, law_from_dict, law_speed_bounds
from vsensor_env.physics.simulation import speed_ramp_angles
from vsensor_env.uncertainty.sources import dropout_spec
from vsensor_env.uncertainty.specs import as_spec, spec_to_dict
from vsensor_env.uncertainty.tables import POSE_OFFSETS
from vsensor_env.vision.camera import POSE_KEYS

__all__ = ["MODES", "generate", "regenerate", "simulate_dataset", "uncertainty_json"]

MODES = ("points", "pixels")

#: Env arguments a dataset may not set: generation decides them.
_FIXED_ENV_KEYS = ("obs_mode", "control", "render_mode", "mechanism", "machine")
#: Frames per step_many call (bounds memory; the progress bar moves per block).
_BLOCK = 2000


def _spec_json(value: Any, key: str = "") -> Any:
    """A spec (or a per-coordinate mapping of specs, for centroids) as JSON."""
    if key == "dropout":
        return dropout_spec(value) or {"type": "off"}
    if isinstance(value, Mapping) and "type" not in value:
        return {k: spec_to_dict(as_spec(v, k)) for k, v in value.items()}
    return spec_to_dict(as_spec(value))


def uncertainty_json(uncertainty: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The ``uncertainty`` argument of :func:`simulate_dataset` as the JSON its metadata records
    (specs as dicts; the same datasets for both)."""
    if uncertainty is None:
        return None
    return {k: _spec_json(v, k) for k, v in uncertainty.items()}


def _episode_env(task: Mapping[str, Any]):
    """The wrapped env of one episode (a top-level function, so workers can build it)."""
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.envs.wrappers import MeasurementUncertainty, MotionLawFollower

    obs_mode = "points" if task["mode"] == "points" else "pixels"
    env = FourBarVisionEnv(
        **task["plant"], obs_mode=obs_mode, control="speed", **task["env_kwargs"]
    )
    if task["uncertainty"] is not None:
        env = MeasurementUncertainty(env, **task["uncertainty"], **task["pose_options"])
    return MotionLawFollower(env, law_from_dict(task["law"]), check_horizon_s=task["seconds"])


def _run_episode(task: dict[str, Any], progress: Callable[[int], None] | None = None) -> dict:
    """One episode: reset the wrapped env, then ``step_many`` to the end."""
    env = _episode_env(task)
    options = {"time_offset": task["time_offset"], "crank_angle": task["crank_angle0"]}
    _, first = env.reset(seed=task["seed"], options=options)
    infos = []
    left = task["frames"] - 1
    while left > 0:
        n = min(_BLOCK, left)
        infos.append(env.step_many(n, observations=False)[-1])
        left -= n
        if progress is not None:
            progress(n)
    if progress is not None:
        progress(1)  # the reset frame
    env.close()

    def frames(key: str, get=lambda i, k: i[k]) -> np.ndarray:
        head = np.asarray(get(first, key))[None]
        return np.concatenate([head, *(np.asarray(get(i, key)) for i in infos)])

    unc = first.get("uncertainty", {})
    offsets = unc.get("camera_offset", dict.fromkeys(POSE_OFFSETS, 0.0))
    crank = np.stack(
        [frames(k, lambda i, key: i["crank"][key]) for k in ("angle", "speed", "acceleration")],
        -1,
    )
    n = task["frames"]
    centroid = (
        frames("centroid_offsets_px", lambda i, k: i["uncertainty"][k])
        if "centroid_offsets_px" in unc
        else np.zeros((n, 3, 2))
    )
    return {
        "time": task["time_offset"] + np.arange(n) / task["frame_rate"],
        "points": frames("points"),
        "measured_px": frames("measured_px"),
        "true_px": frames("points_px"),
        "visible": frames("visible"),
        "centroid_offsets_px": centroid,
        "reactions": frames("reactions"),
        "crank": crank,
        "episode_camera_offset": np.array([offsets[k] for k in POSE_OFFSETS]),
        "episode_camera_pose": np.array([first["camera"][k] for k in POSE_KEYS]),
        "episode_pose_resamples": unc.get("pose_resamples", 0),
        "episode_crank_length_error_mm": unc.get("crank_length_error_mm", 0.0),
        "episode_mm_per_px": first["mm_per_px"],
    }


def _run_tasks(tasks: list[dict], workers: int, progress: bool, total: int, label: str) -> list:
    bar = None
    if progress:
        from vsensor_env._progress import progress_bar

        bar = progress_bar(total, unit="frame", desc=label)
    try:
        if workers == 1 or len(tasks) == 1:
            update = bar.update if bar is not None else None
            return [_run_episode(t, update) for t in tasks]
        return _run_in_processes(tasks, min(workers, len(tasks)), bar)
    finally:
        if bar is not None:
            bar.close()


def _run_in_processes(tasks: list[dict], workers: int, bar: Any) -> list:
    """:func:`_run_episode` over ``tasks`` in ``workers`` spawned processes, in task order
    (:func:`vsensor_env._processes.run_in_processes`)."""
    from vsensor_env._processes import run_in_processes

    def done(index: int, result: Any) -> None:
        if bar is not None:
            bar.update(tasks[index]["frames"])

    return run_in_processes(
        _run_episode, tasks, workers, on_done=done, what="generation worker", item="episode",
        flag="--workers",
    )  # fmt: skip


def _check_common(seed: Any, mode: str, workers: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    if mode not in MODES:
        raise ValueError(f"mode={mode!r} must be one of {MODES}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers={workers!r} must be a positive integer")
    return int(seed)


def simulate_dataset(
    law: MotionLaw,
    *,
    seconds: float,
    episode_seconds: float | None = None,
    uncertainty: Mapping[str, Any] | None = None,
    mechanism: Linkage | Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    machine: Any = None,
    physics: str | None = None,
    seed: int = 0,
    mode: str = "points",
    workers: int = 1,
    progress: bool = False,
    description: str = "",
    dataset: int = 0,
    crank_angle: float = 0.0,
) -> dict[str, Any]:
    """Record ``seconds`` of ``law`` through the env (see the module docstring).

    Arguments:
        law: the crank-speed law (a :class:`~vsensor_env.physics.motion.MotionLaw` that
            ``to_dict()`` describes, so that the dataset can be regenerated).
        seconds: duration [s]; ``round(seconds * frame_rate)`` frames.
        episode_seconds: episode length [s]; None for one episode.
        uncertainty: :class:`~vsensor_env.envs.wrappers.MeasurementUncertainty` keyword
            arguments (specs; missing ones keep Table 3, so pass ``"off"`` to switch a source
            off), or None for the ideal measurement.
        mechanism: the linkage (default ``FourBarMechanism()``).
        env_kwargs: further :class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv` arguments
            (``frame_rate``, ``width``, ``height``, ``camera_model``, ``camera_pose``,
            ``focal_length_px``, ``min_crank_speed``, ``max_crank_speed``, ``substeps``, ...).
        machine: a :class:`~vsensor_env.machine.Machine` (the plant: linkage, camera, frame
            rate, drive range, markers) instead of ``mechanism`` and the env arguments it sets;
            the env is built on it as it is (``FourBarVisionEnv(machine=machine)``).
        physics: ``"pymunk"`` or ``"analytic"`` (module docstring); None keeps
            ``env_kwargs``'s choice, else the env's default (pymunk).
        seed: non-negative integer; every episode's seed derives from it.
        mode: ``"points"`` (analytic projection) or ``"pixels"`` (render + HSV tracking).
        workers: processes to spread the episodes over (one episode runs in one process).
        progress: show a tqdm progress bar.
        description: one line for the metadata.
        dataset: the paper's dataset number (0 for others); it enters the episode seeds.
        crank_angle: crank angle [rad] at t = 0 of the law (the first episode's start).

    Returns:
        A dict of per-frame arrays (:data:`~vsensor_env.datasets.format.FRAME_ARRAYS`),
        per-episode arrays (:data:`~vsensor_env.datasets.format.EPISODE_ARRAYS`) and
        ``metadata``.
    """
    seed = _check_common(seed, mode, workers)
    if not isinstance(law, MotionLaw):
        raise ValueError(f"law={law!r} must be a MotionLaw (vsensor_env.physics.motion)")
    law_from_dict(law.to_dict())  # fails now for laws that cannot be recorded (callables)
    if machine is not None and mechanism is not None:
        raise ValueError("give machine= or mechanism=, not both: the machine sets the mechanism")
    mech = machine.mechanism if machine is not None else as_linkage(mechanism)
    plant = {"mechanism": mech} if machine is None else {"machine": machine}
    kwargs = dict(env_kwargs or {})
    if physics is not None:
        if kwargs.get("physics", physics) != physics:
            raise ValueError(
                f"physics={physics!r} contradicts env_kwargs['physics']={kwargs['physics']!r}"
            )
        kwargs["physics"] = physics
    fixed = sorted(set(kwargs) & set(_FIXED_ENV_KEYS))
    if fixed:
        raise ValueError(f"env_kwargs may not set {fixed}: generation decides them")
    imaging = sorted(k for k in ("exposure_s", "pixel_noise") if kwargs.get(k))
    if imaging and mode != "pixels":
        raise ValueError(f"env_kwargs {imaging} act on rendered frames: use mode='pixels'")
    crank_angle = float(crank_angle)
    if not math.isfinite(crank_angle):
        raise ValueError(f"crank_angle={crank_angle!r} rad must be finite")
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    probe = FourBarVisionEnv(**plant, **kwargs)  # checks every setting before any work
    fps = probe.frame_rate
    seconds = float(seconds)
    n_frames = int(round(seconds * fps)) if math.isfinite(seconds) else 0
    if n_frames < 1:
        raise ValueError(f"seconds={seconds!r} must give at least one frame at {fps} fps")
    ep_frames = n_frames
    if episode_seconds is not None:
        ep_s = float(episode_seconds)
        ep_frames = int(round(ep_s * fps)) if math.isfinite(ep_s) else 0
    if ep_frames < 1:
        raise ValueError(f"episode_seconds={episode_seconds!r} must give at least one frame")
    lo, hi = law_speed_bounds(law, 0.0, seconds, fps)
    if lo < probe.min_crank_speed or hi > probe.max_crank_speed:
        raise ValueError(
            f"the law's speed range [{lo:.4g}, {hi:.4g}] rad/s exceeds the env's command range "
            f"[{probe.min_crank_speed:.4g}, {probe.max_crank_speed:.4g}] rad/s; pass "
            "env_kwargs={'min_crank_speed': ..., 'max_crank_speed': ...}"
        )

    starts = np.arange(0, n_frames, ep_frames)
    n_eps = len(starts)
    sizes = np.diff(np.append(starts, n_frames))
    ep_seeds = np.random.SeedSequence([seed, int(dataset)]).generate_state(n_eps, np.uint32)
    # Start angles: the follower's commands integrated as the kinematic crank moves.
    t = np.arange(1, n_frames) / fps
    commands = probe.command_for_action(probe.action_for_speed(np.asarray(law.speed(t)))[:, 0])
    speeds = np.concatenate([[float(law.speed(0.0))], commands])
    angles = speed_ramp_angles(crank_angle, speeds, fps)[starts]
    unc_json = uncertainty_json(uncertainty)
    pose_options = {"out_of_frame": "resample", "margin_px": None, "max_attempts": 1000}
    task_common = {
        "plant": plant,
        "law": law.to_dict(),
        "env_kwargs": kwargs,
        "frame_rate": fps,
        "seconds": seconds,
        "mode": mode,
        "uncertainty": unc_json,
        "pose_options": pose_options,
    }
    tasks = [
        {
            **task_common,
            "frames": int(sizes[e]),
            "time_offset": float(starts[e] / fps),
            "crank_angle0": float(angles[e]),
            "seed": int(ep_seeds[e]),
        }
        for e in range(n_eps)
    ]
    label = f"Dataset {dataset} ({mode})" if dataset else f"{description or 'dataset'} ({mode})"
    results = _run_tasks(tasks, workers, progress, n_frames, label)

    data: dict[str, Any] = {}
    for name in FRAME_ARRAYS:
        if name != "episode":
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

    cam = probe.camera
    camera = {
        "model": type(cam).__name__,
        "pose": cam.pose.to_dict(),
        "afov_deg": cam.afov_deg,
        "width": cam.width,
        "height": cam.height,
        "focal_px": getattr(cam, "focal_px", None),
    }
    # What regenerate() needs, as JSON values: a machine's env arguments are recorded as such.
    if machine is not None:
        made = machine.env_kwargs()
        kwargs = {**{k: v for k, v in made.items() if k != "mechanism"}, **kwargs}
    generation = {
        "law": law.to_dict(),
        "seconds": seconds,
        "episode_seconds": episode_seconds,
        "uncertainty": unc_json,
        "mechanism": mech.to_dict(),
        "env_kwargs": kwargs,
        "seed": seed,
        "mode": mode,
        "description": description,
        "dataset": int(dataset),
        "crank_angle": crank_angle,
    }
    data["metadata"] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "dataset": int(dataset),
        "description": description,
        "package_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "generation": generation,
        "frames": n_frames,
        "episodes": n_eps,
        "episode_frames": ep_frames,
        "frame_rate": fps,
        "mechanism": mech.to_dict(),
        "env": {
            **kwargs,
            "frame_rate": fps,
            "width": probe.width,
            "height": probe.height,
            "min_crank_speed": probe.min_crank_speed,
            "max_crank_speed": probe.max_crank_speed,
            "physics": probe.physics,
            "substeps": probe.simulation.substeps,
            "iterations": getattr(probe.simulation, "iterations", None),
            "error_bias": getattr(probe.simulation, "error_bias", None),
            "camera": camera,
        },
        "camera": camera,
        "law": law.to_dict(),
        "law_seed": seed if isinstance(law, MultiSine) else None,
        "uncertainty": unc_json,
        "camera_offset_columns": list(POSE_OFFSETS),
        "camera_pose_columns": list(POSE_KEYS),
        "out_of_frame": pose_options,
        "seeding": "episode_seed = SeedSequence([seed, dataset]).generate_state(episodes); "
        "each source draws from SeedSequence([episode_seed, "
        "vsensor_env.uncertainty.STREAM_KEYS[source]])",
        "physics": "FourBarVisionEnv.step_many with MotionLawFollower commands: the crank "
        "speed ramps linearly to law.speed(t_{k+1}) over each frame; physics restarts at each "
        "episode start",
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


def generate(
    dataset: int,
    *,
    seed: int = 0,
    seconds: float | None = None,
    episode_seconds: float | None = None,
    mode: str = "points",
    workers: int = 1,
    progress: bool = True,
    mechanism: Linkage | Mapping[str, Any] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    physics: str | None = None,
    training_law: str = "paper",
    machine: Any = None,
) -> dict[str, Any]:
    """Generate the paper's Dataset 1, 2 or 3 (:mod:`~vsensor_env.datasets.definitions`).

    Arguments:
        dataset: 1, 2 or 3.
        seed: non-negative integer; fixes the training law (Datasets 1 and 2 share it) and
            every episode's uncertainty draws.
        seconds: duration [s]; default the paper's (3000, 3000, 15).
        episode_seconds: episode length [s]; default 30 for Dataset 2, one episode otherwise.
        mode, workers, progress, mechanism, env_kwargs, physics: see :func:`simulate_dataset`.
        training_law: ``"paper"`` (the Fig. 6 multi-sine) or ``"randomised"`` (multi-sines,
            steps, chirps and ramps; Datasets 1 and 2 only), recorded in the metadata's
            ``training_law``.
        machine: a :class:`~vsensor_env.machine.Machine` to make the dataset on, instead of
            ``mechanism`` and ``env_kwargs``: its linkage, camera and lens, with the law
            checked against its drive range (:meth:`~vsensor_env.machine.Machine.check_law`);
            recorded in the metadata's ``machine``.
    """
    seed = _check_common(seed, mode, workers)
    definition = dataset_definition(dataset, seed, training_law=training_law, seconds=seconds)
    if machine is not None:
        if mechanism is not None or env_kwargs is not None:
            raise ValueError(
                "give machine= or mechanism= / env_kwargs=, not both: the machine sets them"
            )
        machine.check_law(
            definition["law"],
            definition["seconds"] if seconds is None else seconds,
            what=f"Dataset {dataset}'s law",
            hint=" (drive.min_crank_speed_rev_s, drive.max_crank_speed_rev_s)",
        )
    data = simulate_dataset(
        definition["law"],
        seconds=definition["seconds"] if seconds is None else seconds,
        episode_seconds=(
            definition["episode_seconds"] if episode_seconds is None else episode_seconds
        ),
        uncertainty=definition["uncertainty"],
        mechanism=mechanism,
        env_kwargs=env_kwargs,
        machine=machine,
        physics=physics,
        seed=seed,
        mode=mode,
        workers=workers,
        progress=progress,
        description=definition["description"]
        + ("" if training_law == "paper" else f", {training_law} training law"),
        dataset=int(dataset),
    )
    if dataset in (1, 2):
        data["metadata"]["training_law"] = training_law_record(
            training_law, seed, definition["law"]
        )
    if machine is not None:
        data["metadata"]["machine"] = machine.to_dict()
    return data


def regenerate(metadata: Mapping[str, Any], **overrides: Any) -> dict[str, Any]:
    """Generate a dataset again from its metadata (the same arrays; ``overrides`` change
    arguments of :func:`simulate_dataset`, e.g. ``workers``)."""
    args = dict(metadata["generation"])
    if "law" not in args:  # format 1 files of the paper's datasets record only the request
        args.update(overrides)
        return generate(args.pop("dataset"), **args)
    args.update(overrides)
    return simulate_dataset(law_from_dict(args.pop("law")), **args)
