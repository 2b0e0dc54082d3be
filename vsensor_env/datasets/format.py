"""The dataset file format: a self-describing ``.npz``, written atomically, read with checks.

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

import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import replace_on_success
from vsensor_env.physics.linkage import as_linkage

__all__ = [
    "EPISODE_ARRAYS",
    "FORMAT",
    "FORMAT_VERSION",
    "FRAME_ARRAYS",
    "REQUIRED_KEYS",
    "check_machine_matches",
    "dataset_frame_rate",
    "dataset_mechanism",
    "load",
    "missing_data_file",
    "save",
]

FORMAT = "fourbarvision-dataset"
FORMAT_VERSION = 1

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
    forces = (len(dataset_mechanism(data).reaction_names),)  # the recorded linkage's reactions
    for names, rows in ((FRAME_ARRAYS, n), (EPISODE_ARRAYS, e)):
        for name, (shape, _, _) in names.items():
            shape = forces if name == "reactions" else shape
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


def save(path: str | os.PathLike, data: Mapping[str, Any], *, overwrite: bool = True) -> Path:
    """Write a dataset to ``path`` (``.npz``, see the module docstring), atomically;
    ``overwrite=False``: never replace a file that appeared meanwhile (another writer)."""
    path = Path(path)
    _validate(data, str(path))
    arrays = {name: np.asarray(data[name]) for name in (*FRAME_ARRAYS, *EPISODE_ARRAYS)}
    meta = json.dumps(data["metadata"], sort_keys=True, allow_nan=True)
    arrays["metadata_json"] = np.frombuffer(meta.encode("utf-8"), dtype=np.uint8)
    if path.is_dir():
        raise ValueError(f"{str(path)!r} is a directory; give a .npz file name")
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise FileNotFoundError(f"directory {str(directory)!r} of {str(path)!r} does not exist")
    # A temporary file moved into place: an interrupted write (Ctrl-C included) never leaves
    # a partial file, nor the temporary one.
    with replace_on_success(path, overwrite=overwrite) as (tmp,), tmp.open("wb") as f:
        np.savez(f, **arrays)
    return path


def missing_data_file(path: str | os.PathLike, what: str = "dataset file") -> FileNotFoundError:
    """The error for a ``--data`` file that does not exist; ``--data 2`` (the paper's dataset
    number, which ``vsensor generate --dataset`` takes) says how to make that file."""
    hint = ""
    if str(path) in ("1", "2", "3"):
        hint = (
            f"; --data takes a dataset file: make Dataset {path} with "
            f"vsensor generate --dataset {path} --out d{path}.npz"
        )
    return FileNotFoundError(f"{what} {str(path)!r} does not exist{hint}")


def load(path: str | os.PathLike) -> dict[str, Any]:
    """Read a dataset written by :func:`save`; arrays plus the ``metadata`` dict.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a directory, or a file that is not a readable dataset (truncated, corrupt,
            wrong format or version, missing arrays or inconsistent shapes); the message names
            the file.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"dataset file {str(path)!r} is a directory; give a .npz file")
    if not path.is_file():
        raise missing_data_file(path)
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


def dataset_mechanism(data: Mapping[str, Any]):
    """The linkage a dataset (a dict from :func:`load` or generation) was recorded on."""
    meta = data.get("metadata") or {}
    mech = meta.get("mechanism") if isinstance(meta, Mapping) else None
    return as_linkage(mech or None)


def dataset_frame_rate(data: Mapping[str, Any]) -> float:
    """The camera frame rate [Hz] of a dataset: its metadata's, else from its time stamps."""
    meta = data.get("metadata") or {}
    if isinstance(meta, Mapping) and meta.get("frame_rate"):
        return float(meta["frame_rate"])
    t = np.asarray(data["time"], dtype=float)
    return float(round(1.0 / np.median(np.diff(t)), 6)) if t.size > 1 else 60.0


def check_machine_matches(machine: Any, data: Mapping[str, Any], source: str) -> None:
    """Raise a one-line ``ValueError`` when a dataset was made for another machine than
    ``machine`` (a :class:`~vsensor_env.machine.Machine`: another mechanism or frame rate, or
    a recorded machine description that differs)."""
    recorded = (data.get("metadata") or {}).get("machine")
    if recorded is not None and recorded != machine.to_dict():
        raise ValueError(
            f"{source} was generated for the machine {recorded.get('name')!r}, not for "
            f"{machine.source!r} ({machine.name!r}); generate it with --machine {machine.source}"
        )
    if dataset_mechanism(data) != machine.mechanism:
        raise ValueError(
            f"{source} holds another mechanism than the machine {machine.source!r}; generate "
            f"it with --machine {machine.source}"
        )
    fps = dataset_frame_rate(data)
    if abs(fps - machine.frame_rate) > 1e-6 * machine.frame_rate:
        raise ValueError(
            f"{source} is at {fps:g} fps but the machine {machine.source!r} at "
            f"{machine.frame_rate:g} fps; generate it with --machine {machine.source}"
        )
