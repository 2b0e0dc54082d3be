"""The keys of a machine file, what each allows, and the checks that name them in errors."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from vsensor_env.vision.camera import DISTORTION_KEYS, POSE_KEYS

__all__ = [
    "CAMERA_DEFAULTS",
    "DRIVE_DEFAULTS",
    "FORMAT",
    "FORMAT_VERSION",
    "LENGTH_KEYS",
    "POSE_KEYS",
    "SCHEMA",
    "SLIDER_CRANK_KEYS",
    "MachineFileError",
    "Reader",
    "allowed",
]

FORMAT = "fourbarvision-machine"
FORMAT_VERSION = 1

LENGTH_KEYS = ("ground_length", "crank_length", "coupler_length", "rocker_length")

#: What an absent ``[camera]`` key (or env argument) means: the paper's Table 1 camera, 60 fps.
CAMERA_DEFAULTS: dict[str, Any] = {
    "model": "orthographic",
    "width": 2240,
    "height": 1200,
    "frame_rate": 60.0,
    "afov_deg": 28.0,
}
#: The drive's command range when ``[drive]`` does not say [rev/s].
DRIVE_DEFAULTS: dict[str, float] = {"min_crank_speed_rev_s": 0.0, "max_crank_speed_rev_s": 4.0}

#: The ``[mechanism]`` keys of a slider-crank (``type = "slider-crank"``).
SLIDER_CRANK_KEYS: dict[str, str] = {
    "type": '"slider-crank"',
    "crank_length": "a length in (0, 50] m (A to P1)",
    "rod_length": "a length in (0, 50] m (P1 to P2), > crank_length + |offset|",
    "offset": "a distance in [-50, 50] m of the guide line from A, along the guide's normal",
    "guide_angle_deg": "an angle in [-360, 360] deg: the guide's direction from +x",
    "gravity": "2 numbers [m/s^2] with |g| <= 100",
    "slider_size": "2 sizes in (0, 10] m (block length along the guide, height across)",
    "slider_mass": "a mass in (0, 1e5] kg (the slider with its pin); with [mechanism.bars]",
    "masses": "3 masses in (0, 1e5] kg (crank, rod, slider)",
    "inertias": "2 inertias in (0, 1e5] kg m^2 (crank, rod) about each centre of mass",
    "com_fractions": "2 numbers in [-1, 2] (centre of mass along the crank from A, the rod "
    "from P1)",
    "bars": "table",
}

#: Every key of a machine file: table -> {key: what it allows}. A value ``"table"`` is a
#: sub-table with an entry of its own. Keys not listed here are errors.
SCHEMA: dict[str, dict[str, str]] = {
    "": {
        "format": f'"{FORMAT}"',
        "version": f"{FORMAT_VERSION}",
        "name": "a string",
        "mechanism": "table",
        "camera": "table",
        "drive": "table",
        "markers": "table",
    },
    "mechanism": {
        "type": '"four-bar" (the default) or "slider-crank" (its own keys: the table '
        '"mechanism (slider-crank)")',
        **{k: "a length in (0, 50] m" for k in LENGTH_KEYS},
        "branch": "+1 or -1",
        "gravity": "2 numbers [m/s^2] with |g| <= 100",
        "pivot_a": "[0, 0] (A is the origin)",
        "pivot_b": "[ground_length, 0] (x runs along A -> B)",
        "masses": "3 masses in (0, 1e5] kg (crank, coupler, rocker)",
        "inertias": "3 inertias in (0, 1e5] kg m^2 about each centre of mass",
        "com_fractions": "3 numbers in [-1, 2] (centre of mass along each link)",
        "bars": "table",
    },
    "mechanism.bars": {
        "section": "2 sizes in (0, 1] m (in-plane width, thickness)",
        "density": "a density in (0, 30000] kg/m^3",
    },
    "camera": {
        "model": '"orthographic" or "pinhole"',
        "width": "an integer in [16, 16384] px",
        "height": "an integer in [16, 16384] px",
        "frame_rate": "a frame rate in (0, 10000] Hz",
        "afov_deg": "an angle in (0, 180) deg",
        "focal_px": "a focal length in (0, 1e6] px (pinhole only)",
        "principal_px": "[cx, cy] inside the image [px], OpenCV's convention (pinhole only)",
        "distortion": "table",
        "pose": "table",
        "calibration": "table",
        "readout_s": "a rolling-shutter readout time in [0, 1] s: row v is exposed at "
        "t + readout_s * v / height (0: a global shutter)",
        "exposure_s": "an exposure time in [0, 1 / frame_rate] s: each frame integrates the "
        "light over [t - exposure_s, t] (motion blur; 0: none modelled)",
    },
    "mechanism (slider-crank)": SLIDER_CRANK_KEYS,
    "camera.distortion": {k: "a number in [-10, 10] (pinhole only)" for k in DISTORTION_KEYS},
    "camera.pose": {
        k: "a finite angle [deg]" if k == "roll" else "a finite position [mm]" for k in POSE_KEYS
    },  # fmt: skip
    "camera.calibration": {
        "rms_px": "the reprojection error [px] (written by vsensor calibrate-camera)",
        "views": "the number of checkerboard views used",
        "board": "[inner corners across, inner corners down, square size mm]",
        "source": "the video or folder calibrated from",
        "created": "when (ISO 8601)",
    },
    "drive": {
        "min_crank_speed_rev_s": "a speed [rev/s] in (-frame_rate/2, max_crank_speed_rev_s)",
        "max_crank_speed_rev_s": "a speed [rev/s] in (min_crank_speed_rev_s, frame_rate/2)",
    },
    "markers": {
        "colors": "3 colours (P0, P1, P2): names, #RRGGBB or [R, G, B]; fully saturated, "
        "hues >= 60 deg apart",
        "type": '"color" (discs of the colours) or "aruco" (printed ArUco/AprilTag markers)',
        "dictionary": 'a cv2.aruco dictionary name, e.g. "DICT_4X4_50", "DICT_APRILTAG_36h11" '
        "(type aruco)",
        "size_mm": "the printed black square's side in (0, 1000] mm (type aruco)",
        "ids": "3 distinct marker ids (P0, P1, P2) of the dictionary (type aruco)",
    },
}


class MachineFileError(ValueError):
    """A machine file that cannot be used; the message names the file and the key."""


def allowed(key: str) -> str:
    """What :data:`SCHEMA` allows for a dotted key such as ``camera.pose.Yc`` or
    ``mechanism.masses[1]``."""
    table, _, name = key.split("[")[0].rpartition(".")
    return SCHEMA.get(table, {}).get(name, "see vsensor_env.machine.SCHEMA")


class Reader:
    """Checks the values of one machine description; errors name the file and the key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> MachineFileError:
        return MachineFileError(f"{self.source}: {key}: {message}")

    def table(self, data: Any, table: str) -> dict[str, Any]:
        """``data`` as the table ``table`` (``""``: the top level), unknown keys refused."""
        if not isinstance(data, Mapping):
            raise self.fail(table or "file", f"{data!r} is not a table")
        keys = SCHEMA[table]
        unknown = sorted(set(data) - set(keys))
        if unknown:
            where = f"[{table}]" if table else "the top level"
            key = f"{table}.{unknown[0]}" if table else unknown[0]
            raise self.fail(key, f"unknown key in {where}; allowed keys: {', '.join(keys)}")
        return dict(data)

    def number(
        self,
        key: str,
        value: Any,
        lo: float = -math.inf,
        hi: float = math.inf,
        *,
        closed: bool = False,
        what: str | None = None,
    ) -> float:
        """A finite number in ``(lo, hi]`` (``[lo, hi]`` when ``closed``)."""
        text = what or allowed(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"{value!r} is not a number; allowed: {text}")
        x = float(value)
        if not (math.isfinite(x) and (lo <= x if closed else lo < x) and x <= hi):
            raise self.fail(key, f"{value!r} is out of range; allowed: {text}")
        return x

    def integer(self, key: str, value: Any, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.fail(key, f"{value!r}; allowed: {allowed(key)}")
        return int(value)

    def numbers(self, key: str, value: Any, n: int, *args: Any, **kwargs: Any) -> list[float]:
        """A list of ``n`` numbers, each checked as :meth:`number`."""
        if not isinstance(value, list | tuple) or len(value) != n:
            raise self.fail(key, f"{value!r} is not a list of {n}; allowed: {allowed(key)}")
        kwargs.setdefault("what", allowed(key))
        return [self.number(f"{key}[{i}]", v, *args, **kwargs) for i, v in enumerate(value)]
