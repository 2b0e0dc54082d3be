"""The :class:`Machine`: a validated machine description and what the rest of the package
takes from it (the mechanism, the env's arguments, the camera, the marker colours)."""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from vsensor_env.machine.files import read_machine_data
from vsensor_env.machine.four_bar import FOUR_BAR_SECTION, grashof_class
from vsensor_env.machine.schema import (
    CAMERA_DEFAULTS,
    DRIVE_DEFAULTS,
    FORMAT,
    FORMAT_VERSION,
    POSE_KEYS,
    SCHEMA,
    MachineFileError,
    Reader,
)
from vsensor_env.machine.sections import mechanism_section
from vsensor_env.machine.slider_crank import SLIDER_CRANK_SECTION
from vsensor_env.physics.linkage import DEFAULT_LINKAGE_TYPE, Linkage, linkage_types
from vsensor_env.physics.motion import REV_PER_S
from vsensor_env.vision.camera import (
    DISTORTION_KEYS,
    STANDARD_POSE,
    CameraPose,
    distort_normalized,
    make_camera,
)
from vsensor_env.vision.markers import MARKER_TYPES

__all__ = [
    "Machine",
    "as_machine",
    "grashof_class",
    "sensor_machine_warning",
]

_DEFAULT_COLORS = ["red", "green", "blue"]
#: The machine-file sections of the built-in linkages (importing them registers them).
BUILT_IN_SECTIONS = (FOUR_BAR_SECTION, SLIDER_CRANK_SECTION)


class Machine:
    """The plant: one machine description, validated (:mod:`vsensor_env.machine`,
    :data:`SCHEMA`), and frozen.

    It is built once at the edge (a machine file, ``gym.make(..., machine=...)``, ``--machine``,
    or Python: :meth:`from_file`, :meth:`from_dict`, :meth:`default`) and passed whole to the
    env, the vector env, dataset generation, sensors and the benchmark; nothing downstream
    keeps a copy of one of its fields. Attributes: ``mechanism`` (the linkage, a
    :class:`~vsensor_env.physics.linkage.Linkage`), ``frame_rate`` [Hz], ``marker_colors``
    (three RGB triples), ``name``, ``source`` (where it was read); views: :attr:`camera_config`
    (model, intrinsics, lens, pose), :attr:`crank_speed_range` (the drive), :meth:`camera`.
    Another machine is made with :meth:`with_camera` or :meth:`from_dict`.

    Raises:
        MachineFileError: (a ``ValueError``) naming the key and what it allows, for an
            unknown key, a value out of range, a linkage whose crank cannot turn, a lens that
            cannot be inverted over the frame, or a camera that cannot see the linkage.
    """

    def __init__(self, data: Mapping[str, Any], *, source: str = "machine") -> None:
        r = Reader(source)
        self.source = source
        self._data = self._normalise(r, data)
        self.mechanism = self._build_mechanism(r, self._data["mechanism"])
        self.frame_rate = self._data["camera"]["frame_rate"]
        self.marker_colors = self._build_colors(r, self._data["markers"]["colors"])
        #: Printed fiducials at P0, P1, P2 (``[markers] type = "aruco"``), or None: colour discs.
        self.fiducials = None
        if self._data["markers"].get("type") == "aruco":
            from vsensor_env.vision.markers import FiducialMarkers

            mk = self._data["markers"]
            self.fiducials = FiducialMarkers(
                **{k: mk[k] for k in ("dictionary", "size_mm", "ids") if k in mk}
            )
        #: Rolling-shutter readout time [s] (``[camera] readout_s``; 0: a global shutter).
        self.readout_s = float(self._data["camera"].get("readout_s", 0.0))
        #: Exposure time [s] of each frame (``[camera] exposure_s``; 0: not stated, no blur
        #: modelled): the rendered motion blur, and what the sensors' measurement model takes.
        self.exposure_s = float(self._data["camera"].get("exposure_s", 0.0))
        #: Whether the file states the exposure (``exposure_s = 0`` states a sharp camera):
        #: where it does not, ``vsensor track`` fits it from printed markers' smear.
        self.exposure_stated = "exposure_s" in self._data["camera"]
        self._check_drive(r)
        self._check_camera(r)
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(
                f"Machine is frozen: cannot set {name!r}; make another with with_camera(...) "
                "or Machine.from_dict(...)"
            )
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def default(cls, linkage: str = "four-bar") -> Machine:
        """The default linkage (``"four-bar"``, or ``"slider-crank"``: the default
        :class:`~vsensor_env.physics.slider_crank.SliderCrankMechanism`) and the paper's Table 1
        camera: what ``vsensor init [--type ...]`` writes."""
        if linkage == DEFAULT_LINKAGE_TYPE:
            return cls({}, source="the default machine")
        if linkage not in linkage_types():
            allowed = " or ".join(repr(t) for t in linkage_types())
            raise ValueError(f"linkage={linkage!r} must be {allowed}")
        return cls(
            {"name": f"default {linkage}", "mechanism": dict(mechanism_section(linkage).default)},
            source=f"the default {linkage} machine",
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "machine") -> Machine:
        """A machine from a description (a machine file's contents, or :meth:`to_dict`)."""
        return cls(data, source=source)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Machine:
        """Read a ``.toml`` machine file (``.json`` with the same structure works too)."""
        return cls(read_machine_data(path), source=str(path))

    def to_dict(self) -> dict[str, Any]:
        """The full description, every default filled in, as TOML/JSON values; it loads back
        to an equal machine."""
        return copy.deepcopy(self._data)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Machine) and self._data == other._data

    def __hash__(self) -> int:
        return hash(repr(self._data))

    def __repr__(self) -> str:
        return f"Machine({self.name!r}, source={self.source!r})"

    def with_camera(self, **values: Any) -> Machine:
        """A copy with ``[camera]`` keys replaced (a None value removes the key)."""
        data = self.to_dict()
        for key, value in values.items():
            if value is None:
                data["camera"].pop(key, None)
            else:
                data["camera"][key] = value
        return Machine(data, source=self.source)

    # ------------------------------------------------------------------ views
    @property
    def name(self) -> str:
        return self._data["name"]

    @property
    def camera_model(self) -> str:
        return self._data["camera"]["model"]

    @property
    def distortion(self) -> tuple[float, float, float, float, float] | None:
        """``(k1, k2, p1, p2, k3)``, or None for an ideal lens."""
        coeffs = tuple(self._data["camera"]["distortion"][k] for k in DISTORTION_KEYS)
        return coeffs if any(coeffs) else None  # type: ignore[return-value]

    @property
    def camera_config(self) -> dict[str, Any]:
        """The camera as the env's ``camera_config`` groups it (model, size, intrinsics, lens,
        pose; :data:`~vsensor_env.envs.fourbar_v0.CAMERA_CONFIG_KEYS`), as JSON values."""
        kw = self.env_kwargs()
        return {
            "model": kw["camera_model"],
            "pose": kw["camera_pose"],
            "width": kw["width"],
            "height": kw["height"],
            "afov_deg": kw["afov_deg"],
            "focal_length_px": kw["focal_length_px"],
            "principal_px": kw["principal_px"],
            "distortion": kw["distortion"],
        }

    @property
    def crank_speed_range(self) -> tuple[float, float]:
        """The drive's command range ``(min, max)`` [rad/s]."""
        d = self._data["drive"]
        return (d["min_crank_speed_rev_s"] * REV_PER_S, d["max_crank_speed_rev_s"] * REV_PER_S)

    def check_law(self, law: Any, seconds: float, *, what: str = "the law", hint: str = "") -> None:
        """Raise :class:`MachineFileError` when ``law`` runs the crank outside the drive range
        over ``[0, seconds]``; ``what`` names the law and ``hint`` ends the message."""
        from vsensor_env.physics.motion import law_speed_bounds

        lo, hi = law_speed_bounds(law, 0.0, seconds, self.frame_rate)
        have_lo, have_hi = self.crank_speed_range
        if lo < have_lo or hi > have_hi:
            raise MachineFileError(
                f"{self.source}: drive: {what} runs the crank at {lo / REV_PER_S:.3g}.."
                f"{hi / REV_PER_S:.3g} rev/s, outside the drive range {have_lo / REV_PER_S:g}.."
                f"{have_hi / REV_PER_S:g} rev/s; allowed: a range that covers it{hint}"
            )

    def env_kwargs(self) -> dict[str, Any]:
        """:class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv` arguments, as JSON values:
        ``FourBarVisionEnv(**machine.env_kwargs())`` is the machine's env. Those of the default
        machine build exactly the default env."""
        from vsensor_env.vision.markers import DEFAULT_MARKER_COLORS

        cam = self._data["camera"]
        principal = cam.get("principal_px")
        lo, hi = self.crank_speed_range
        colors = self.marker_colors
        return {
            "mechanism": self.mechanism.to_dict(),
            "frame_rate": cam["frame_rate"],
            "width": cam["width"],
            "height": cam["height"],
            "camera_pose": dict(cam["pose"]),
            "camera_model": cam["model"],
            "focal_length_px": cam.get("focal_px"),
            "afov_deg": cam["afov_deg"],
            # The file holds OpenCV's principal point; the package's pixel centres are +0.5.
            "principal_px": None if principal is None else [c + 0.5 for c in principal],
            "distortion": None if self.distortion is None else list(self.distortion),
            "marker_colors": None if colors == DEFAULT_MARKER_COLORS else [list(c) for c in colors],
            "min_crank_speed": lo,
            "max_crank_speed": hi,
        }

    def camera(self):
        """The machine's camera (:func:`~vsensor_env.vision.camera.make_camera`, as the env
        builds it)."""
        kw = self.env_kwargs()
        return make_camera(
            kw["camera_model"], CameraPose.from_dict(kw["camera_pose"]), width=kw["width"],
            height=kw["height"], afov_deg=kw["afov_deg"], focal_px=kw["focal_length_px"],
            principal_px=kw["principal_px"], distortion=kw["distortion"],
        )  # fmt: skip

    # ------------------------------------------------------------------ reading
    def _normalise(self, r: Reader, data: Mapping[str, Any]) -> dict[str, Any]:
        top = r.table(data, "")
        if top.get("format", FORMAT) != FORMAT:
            raise r.fail("format", f"{top['format']!r}; allowed: {FORMAT!r}")
        if top.get("version", FORMAT_VERSION) != FORMAT_VERSION:
            raise r.fail("version", f"{top['version']!r}; allowed: {FORMAT_VERSION}")
        name = top.get("name", "machine" if "mechanism" in top else "default linkage")
        if not isinstance(name, str):
            raise r.fail("name", f"{name!r}; allowed: a string")
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "name": name,
            "mechanism": self._read_mechanism(r, top.get("mechanism")),
            "camera": self._read_camera(r, top.get("camera", {})),
            "drive": self._read_drive(r, top.get("drive", {})),
            "markers": self._read_markers(r, top.get("markers", {})),
        }

    @staticmethod
    def _read_mechanism(r: Reader, raw: Any) -> dict[str, Any]:
        if raw is None:  # no [mechanism] at all: the default linkage
            raw = dict(mechanism_section(DEFAULT_LINKAGE_TYPE).default)
        kind = raw.get("type", DEFAULT_LINKAGE_TYPE) if isinstance(raw, Mapping) else None
        return mechanism_section(kind or DEFAULT_LINKAGE_TYPE, reader=r).read(r, raw)

    @staticmethod
    def _build_mechanism(r: Reader, m: dict[str, Any]) -> Any:
        return mechanism_section(m.get("type", DEFAULT_LINKAGE_TYPE)).build(r, m)

    @staticmethod
    def _read_camera(r: Reader, raw: Any) -> dict[str, Any]:
        c = r.table(raw, "camera")
        model = c.get("model", CAMERA_DEFAULTS["model"])
        if model not in ("orthographic", "pinhole"):
            raise r.fail("camera.model", f"{model!r}; allowed: {SCHEMA['camera']['model']}")
        out: dict[str, Any] = {"model": model}
        default = CAMERA_DEFAULTS
        out["width"] = r.integer("camera.width", c.get("width", default["width"]), 16, 16384)
        out["height"] = r.integer("camera.height", c.get("height", default["height"]), 16, 16384)
        fps = c.get("frame_rate", default["frame_rate"])
        out["frame_rate"] = r.number("camera.frame_rate", fps, 0.0, 1e4)
        afov = c.get("afov_deg", default["afov_deg"])
        out["afov_deg"] = r.number("camera.afov_deg", afov, 0.0, 180.0)
        if out["afov_deg"] == 180.0:
            raise r.fail("camera.afov_deg", f"180.0; allowed: {SCHEMA['camera']['afov_deg']}")
        for key in ("focal_px", "principal_px"):
            if key in c and model != "pinhole":
                raise r.fail(
                    f"camera.{key}", f"given for camera.model = {model!r}; allowed: only with "
                    "camera.model = 'pinhole'",
                )  # fmt: skip
        if "focal_px" in c:
            out["focal_px"] = r.number("camera.focal_px", c["focal_px"], 0.0, 1e6)
        if "principal_px" in c:
            principal = r.numbers("camera.principal_px", c["principal_px"], 2)
            for i, (v, size) in enumerate(zip(principal, (out["width"], out["height"]))):
                if not -0.5 <= v <= size - 0.5:
                    raise r.fail(
                        f"camera.principal_px[{i}]", f"{v!r} px is outside the image; allowed: "
                        f"[-0.5, {size - 0.5}] (OpenCV's convention: pixel centres at integers)",
                    )  # fmt: skip
            out["principal_px"] = principal
        dist = r.table(c.get("distortion", {}), "camera.distortion")
        out["distortion"] = {
            k: r.number(f"camera.distortion.{k}", dist.get(k, 0.0), -10.0, 10.0, closed=True)
            for k in DISTORTION_KEYS
        }
        bent = [k for k, v in out["distortion"].items() if v != 0.0]
        if bent and model != "pinhole":
            raise r.fail(
                f"camera.distortion.{bent[0]}", f"{out['distortion'][bent[0]]!r} for "
                f"camera.model = {model!r}; allowed: 0 (lens distortion needs 'pinhole')",
            )  # fmt: skip
        pose = r.table(c.get("pose", {}), "camera.pose")
        base = STANDARD_POSE.to_dict()
        out["pose"] = {k: r.number(f"camera.pose.{k}", pose.get(k, base[k])) for k in POSE_KEYS}
        if "calibration" in c:
            out["calibration"] = r.table(c["calibration"], "camera.calibration")
        if "readout_s" in c:
            out["readout_s"] = r.number("camera.readout_s", c["readout_s"], 0.0, 1.0, closed=True)
        if "exposure_s" in c:  # a frame cannot be exposed for longer than it lasts
            out["exposure_s"] = r.number(
                "camera.exposure_s", c["exposure_s"], 0.0, 1.0 / out["frame_rate"], closed=True,
                what=f"an exposure time in [0, 1 / camera.frame_rate = "
                f"{1.0 / out['frame_rate']:.6g}] s (0: no motion blur modelled)",
            )  # fmt: skip
        return out

    @staticmethod
    def _read_drive(r: Reader, raw: Any) -> dict[str, Any]:
        d = r.table(raw, "drive")
        return {
            key: r.number(f"drive.{key}", d.get(key, default))
            for key, default in DRIVE_DEFAULTS.items()
        }

    @staticmethod
    def _read_markers(r: Reader, raw: Any) -> dict[str, Any]:
        mk = r.table(raw, "markers")
        colors = mk.get("colors", _DEFAULT_COLORS)
        if not isinstance(colors, list | tuple) or len(colors) != 3:
            raise r.fail("markers.colors", f"{colors!r}; allowed: {SCHEMA['markers']['colors']}")
        out: dict[str, Any] = {
            "colors": [list(c) if isinstance(c, list | tuple) else c for c in colors]
        }
        kind = mk.get("type", "color")
        if kind not in MARKER_TYPES:
            raise r.fail("markers.type", f"{kind!r}; allowed: {SCHEMA['markers']['type']}")
        fiducial_keys = [k for k in ("dictionary", "size_mm", "ids") if k in mk]
        if kind == "color":
            if fiducial_keys:
                raise r.fail(
                    f"markers.{fiducial_keys[0]}", 'given for markers.type = "color"; allowed: '
                    'only with markers.type = "aruco"',
                )  # fmt: skip
            return out
        from vsensor_env.vision.markers import FiducialMarkers

        out.update(type=kind, **{k: mk[k] for k in fiducial_keys})
        try:
            FiducialMarkers(**{k: mk[k] for k in fiducial_keys})
        except ValueError as exc:
            key = next((k for k in fiducial_keys if k in str(exc).split("=")[0]), "type")
            raise r.fail(f"markers.{key}", f"{exc}; allowed: {SCHEMA['markers'][key]}") from None
        return out

    @staticmethod
    def _build_colors(r: Reader, colors: list) -> tuple[tuple[int, int, int], ...]:
        from vsensor_env.vision.markers import marker_rgb
        from vsensor_env.vision.render import check_marker_colors

        try:
            return check_marker_colors(marker_rgb(colors))
        except (ValueError, TypeError) as exc:
            text = SCHEMA["markers"]["colors"]
            raise r.fail("markers.colors", f"{exc}; allowed: {text}") from None

    # ------------------------------------------------------------------ checks
    def _check_drive(self, r: Reader) -> None:
        d = self._data["drive"]
        lo, hi = d["min_crank_speed_rev_s"], d["max_crank_speed_rev_s"]
        half = self.frame_rate / 2.0
        if not hi < half:
            raise r.fail(
                "drive.max_crank_speed_rev_s",
                f"{hi!r} rev/s turns the crank half a revolution or more per frame at "
                f"{self.frame_rate:g} fps (the camera cannot tell which way it turns); "
                f"allowed: (min_crank_speed_rev_s, {half:g}) rev/s",
            )
        if not -half < lo < hi:
            raise r.fail(
                "drive.min_crank_speed_rev_s",
                f"{lo!r} rev/s; allowed: (-{half:g}, max_crank_speed_rev_s = {hi:g}) rev/s",
            )

    def _check_camera(self, r: Reader) -> None:
        from vsensor_env.uncertainty.sources import pose_in_frame

        try:
            camera = self.camera()
            camera.plane_projection(self.mechanism)
        except ValueError as exc:
            raise r.fail(
                "camera.pose",
                f"{exc}; allowed: a camera in front of the mechanism plane, looking at it",
            ) from None
        if camera.lens is not None:
            self._check_lens(r, camera)
        if not pose_in_frame(camera, self.mechanism):
            raise r.fail(
                "camera.pose",
                f"the camera cannot see the whole linkage: {_swept_text(camera, self.mechanism)};"
                " allowed: a pose and field of view that keep P0, the P1 circle and the P2 arc "
                "a marker radius inside the frame (move the camera back: camera.pose.Yc; widen "
                "the view: camera.focal_px or afov_deg; aim it: camera.pose.Xt, Zt)",
            )

    @staticmethod
    def _check_lens(r: Reader, camera) -> None:
        """Undistortion and the renderer need a lens that can be inverted over the frame: its
        radius grows monotonically out to the corners, and OpenCV's inverse gets the border
        back to 1e-3 px."""
        lens = camera.lens
        w, h = camera.width, camera.height
        cu, cv = lens.principal_px
        r_corner = max(math.hypot(u - cu, v - cv) for u in (0, w) for v in (0, h)) / lens.focal_px
        rr = np.linspace(0.0, 4.0 * r_corner, 4001)
        rd = distort_normalized(rr, 0.0, lens.k1, lens.k2, 0.0, 0.0, lens.k3)[0]  # radial part
        grows = np.diff(rd) > 0
        reach = np.flatnonzero(rd >= 1.02 * r_corner)
        coeffs = ", ".join(f"{k} = {v:g}" for k, v in zip(DISTORTION_KEYS, lens.coefficients))
        if reach.size == 0 or not grows[: reach[0]].all():
            stop = rr[int(np.argmin(grows))] if not grows.all() else rr[-1]
            raise r.fail(
                "camera.distortion",
                f"{coeffs}: the distorted radius stops growing at r = {stop:.3g} (normalised), "
                f"before the frame corner at {r_corner:.3g}, so the lens folds the image; "
                "allowed: a distortion whose radius grows monotonically out to the corners",
            )
        t = np.linspace(0.0, 1.0, 64)
        zero, one = 0.0 * t, 0.0 * t + 1.0
        edges = [(t, zero), (t, one), (zero, t), (one, t)]
        border = np.concatenate([np.stack(e, -1) for e in edges]) * (w, h)
        back = np.stack(lens.distort(*lens.undistort(border[:, 0], border[:, 1])), -1)
        err = float(np.max(np.abs(back - border))) if np.isfinite(back).all() else math.inf
        if not err < 1e-3:
            raise r.fail(
                "camera.distortion",
                f"{coeffs}: OpenCV cannot invert this lens over the frame (the border comes "
                f"back {err:.3g} px off); allowed: a distortion invertible out to the border",
            )


def _swept_text(camera, mechanism: Linkage) -> str:
    """Where P0, the P1 circle and the P2 arc land in the frame, in words."""
    from vsensor_env.uncertainty.sources import FRAME_CHECK_SAMPLES, swept_marker_points_mm

    px = camera.project(swept_marker_points_mm(mechanism))
    n = FRAME_CHECK_SAMPLES
    parts = []
    for name, sel in (("P0", slice(0, 1)), ("P1", slice(1, 1 + n)), ("P2", slice(1 + n, None))):
        p = px[sel]
        if not np.isfinite(p).all():
            parts.append(f"{name} is behind the camera")
        else:
            parts.append(
                f"{name} spans u {p[:, 0].min():.0f}..{p[:, 0].max():.0f}, "
                f"v {p[:, 1].min():.0f}..{p[:, 1].max():.0f} px"
            )
    return f"{'; '.join(parts)} of a {camera.width} x {camera.height} px frame"


def as_machine(machine: Machine | str | os.PathLike | Mapping[str, Any]) -> Machine:
    """A :class:`Machine` from itself, a machine file path or a description dict."""
    if isinstance(machine, Machine):
        return machine
    if isinstance(machine, str | os.PathLike):
        return Machine.from_file(machine)
    if isinstance(machine, Mapping):
        return Machine.from_dict(machine)
    raise ValueError(f"machine={machine!r} must be a Machine, a machine file or a dict")


def sensor_machine_warning(sensor: Any, machine: Any) -> str | None:
    """A warning when a sensor file records another machine description than ``machine``
    (same mechanism and frame rate, or :meth:`SensorPipeline.check_compatible` would have
    refused it, but e.g. another camera or lens); None when they agree or none is recorded."""
    recorded = getattr(sensor, "machine", None)
    if machine is None or recorded is None:
        return None
    current = machine.to_dict()
    if recorded == current:
        return None
    diff = sorted(k for k in set(recorded) | set(current) if recorded.get(k) != current.get(k))
    return (
        f"sensor {sensor.name!r} was trained for the machine {recorded.get('name')!r}, whose "
        f"description differs from {machine.source!r} in [{', '.join(diff)}]"
    )
