"""A virtual sensor is preprocessing plus an estimator, saved as one file: :class:`SensorPipeline`.

Input: the measured points ``[x1, y1, x2, y2]`` [mm] of P1 and P2 relative to P0, one row per
camera frame, as the env observes them, as datasets store them and as ``vsensor track``
measures them from video (the px -> mm stage is the measurement chain,
:mod:`vsensor_env.measurement.chain`, which every input source already runs). Output: the
ground reactions ``[F_xA, F_yA, F_xB, F_yB]`` [N], NaN where there is no estimate, and with
``return_std=True`` a 1-sigma standard deviation per force.

Preprocessing steps (:class:`SelfCalibration` today) are causal maps of a run that refit at a
few frames and then freeze. The estimate at frame k is the estimator run from the start of the
run over the history 0..k mapped with the steps' maps available at frame k: when a step
refits, the estimator restarts on the remapped history (so derivatives do not jump). The batch
path (:meth:`SensorPipeline.predict`) and the streaming path (:meth:`~SensorPipeline.reset` /
:meth:`~SensorPipeline.update`) compute exactly that, and give the same numbers. Offline
(non-causal) estimators see the whole run mapped with steps fitted on the whole run.

Runs are episodes (``episode`` ids) in batch; in streaming, :meth:`~SensorPipeline.reset`
starts one. Estimators are classes with the small interface of :class:`Estimator`; they are
found by type name when a file is loaded (:data:`ESTIMATOR_TYPES`).

File (``save`` / ``load``): a ``torch.save`` zip holding only tensors and plain containers,
loaded with ``torch.load(weights_only=True)``: the format marker, the pipeline's name, kind
and description, the mechanism, the frame rate, the steps and estimator (type, configuration,
fitted state), training information, and the versions. The file's name does not matter.
"""

from __future__ import annotations

import copy
import datetime as _dt
import importlib
import math
import os
import pickle
import platform
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from vsensor_env._files import printable, replace_on_success
from vsensor_env.datasets.windows import episode_runs
from vsensor_env.measurement.self_calibration import (
    DEFAULT_CALIBRATION_FRAMES,
    IDENTITY,
    PlaneCalibration,
    _check_schedule,
    fit_plane_calibration,
)
from vsensor_env.physics.linkage import Linkage, linkage_from_dict
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "ESTIMATOR_TYPES",
    "FORMAT",
    "FORMAT_VERSION",
    "KINDS",
    "N_FORCES",
    "Estimator",
    "SelfCalibration",
    "SensorFileError",
    "SensorPipeline",
    "episode_runs",
]

FORMAT = "fourbarvision-sensor"
FORMAT_VERSION = 1
#: Kinds of sensors, as ``vsensor sensors`` lists them.
KINDS = ("physics", "learned", "reference")
#: Number of forces the default linkage (the four-bar) has, ``[F_xA, F_yA, F_xB, F_yB]``; a
#: sensor reads its own from its linkage (``len(sensor.mechanism.reaction_names)``).
N_FORCES = len(FourBarMechanism.reaction_names)
#: Estimator type name -> "module:Class", imported when a file needs it (torch stays unloaded
#: for the physics sensors).
ESTIMATOR_TYPES: dict[str, str] = {
    "multibody": "vsensor_env.sensors.multibody:MultibodySensor",
    "zoo": "vsensor_env.sensors.learned:ZooEstimator",
    "kalman": "vsensor_env.sensors.kalman:KalmanEstimator",
    "structured": "vsensor_env.sensors.structured:StructuredEstimator",
    "oracle": "vsensor_env.sensors.reference:OracleEstimator",
    "oracle-angle": "vsensor_env.sensors.reference:OracleAngleEstimator",
}


class SensorFileError(ValueError):
    """A file that is not a usable sensor (corrupt, a bare regressor, another format)."""


def _as_points(points: Any, name: str = "points") -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(
            f"{name} must have shape (n, 4) as [x1, y1, x2, y2] mm (P1, P2 relative to P0), "
            f"got {arr.shape}"
        )
    return arr


def _as_row(row: Any) -> np.ndarray:
    arr = np.asarray(row, dtype=float).reshape(-1)
    if arr.shape != (4,):
        raise ValueError(
            f"a frame must have 4 values [x1, y1, x2, y2] mm, got shape {np.shape(row)}"
        )
    return arr


# ====================================================================== steps
class SelfCalibration:
    """Camera self-calibration of each run from the known kinematics (a preprocessing step).

    Fits ``measured = M p + t`` (:func:`~vsensor_env.measurement.self_calibration.
    fit_plane_calibration`) on frames ``0..f-1`` of the run at each ``f`` of
    ``calibration_frames``, starting from the previous fit, and maps points into the
    mechanism frame with the latest map; before the first fit the map is the identity.
    """

    type_name: ClassVar[str] = "self_calibration"

    def __init__(
        self,
        mechanism: Linkage,
        *,
        calibration_frames: Sequence[int] = DEFAULT_CALIBRATION_FRAMES,
    ) -> None:
        self.mechanism = mechanism
        self.calibration_frames = _check_schedule(calibration_frames)

    @property
    def refit_frames(self) -> tuple[int, ...]:
        """Frame counts of a run after which the step refits (then it freezes)."""
        return self.calibration_frames

    def initial_map(self) -> PlaneCalibration:
        return IDENTITY

    def fit(self, points: np.ndarray, previous: PlaneCalibration) -> PlaneCalibration | None:
        """The map fitted on ``points`` (the run so far), or None when it cannot be fitted
        yet (too many lost markers): the previous map stays."""
        try:
            return fit_plane_calibration(points, self.mechanism, initial=previous)
        except ValueError:
            return None

    def config(self) -> dict[str, Any]:
        return {"calibration_frames": list(self.calibration_frames)}

    @classmethod
    def from_config(cls, config: Mapping[str, Any], *, mechanism: Linkage) -> SelfCalibration:
        return cls(mechanism, calibration_frames=config["calibration_frames"])

    def __repr__(self) -> str:
        return f"SelfCalibration(calibration_frames={self.calibration_frames})"


#: Step type name -> class.
STEP_TYPES: dict[str, type] = {SelfCalibration.type_name: SelfCalibration}


def _apply_maps(maps: Sequence[Any], points: np.ndarray) -> np.ndarray:
    for m in maps:
        points = m.to_mechanism(points)
    return points


# ====================================================================== estimators
class Estimator:
    """What a pipeline needs from an estimator (subclass it, or match it).

    Attributes:
        type_name: the name files store (a key of :data:`ESTIMATOR_TYPES`).
        kind: ``"physics"``, ``"learned"`` or ``"reference"``.
        window: frames needed since the start of a run before estimates are finite.
        causal: whether the estimate at frame k uses only frames <= k (streaming possible).
        requires: per-frame inputs beside the points, passed by keyword (e.g. ``("crank",)``
            for the reference sensors that read the true crank state).
    """

    type_name: ClassVar[str] = ""
    kind: ClassVar[str] = "physics"
    window: int = 1
    causal: bool = True
    requires: tuple[str, ...] = ()
    #: Optional per-frame inputs it takes beside the points (e.g. ``("confidence",)``: the
    #: tracker's (n, 3) confidence in P0, P1, P2, which widens a marker's measurement std).
    accepts: tuple[str, ...] = ()
    supports_std: ClassVar[bool] = False

    def predict_run(self, points: np.ndarray, *, return_std: bool = False, **inputs: Any):
        """Forces (n, F) [N], F the linkage's reactions, for ONE run of (preprocessed) points
        (n, 4) [mm]."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget everything: the next :meth:`update` is frame 0 of a new run."""
        raise NotImplementedError

    def update(self, row: np.ndarray, *, return_std: bool = False, **inputs: Any):
        """Forces (F,) [N] for ONE more frame (4,) [mm]."""
        raise NotImplementedError

    def restart(self, history: np.ndarray, *, return_std: bool = False, **inputs: Any):
        """Forget the run and continue as if ``history`` (m, 4) had been fed frame by frame;
        the output for its last frame. Estimators with a short memory may do it faster."""
        self.reset()
        out = None
        for k, row in enumerate(history):
            frame_inputs = {name: value[k] for name, value in inputs.items()}
            out = self.update(row, return_std=return_std, **frame_inputs)
        return out

    def to(self, device: str) -> Estimator:
        """Run batched work on ``device`` (``"cpu"``, ``"cuda"``, ...); returns ``self``.

        Physics and reference estimators are numpy and run on the CPU whatever the device: this
        default does nothing. A learned estimator moves its network (batch prediction only:
        one frame at a time stays in numpy on the CPU, where it is fastest)."""
        return self

    def offline(self) -> Estimator | None:
        """The non-causal counterpart for recorded data (e.g. the Kalman filter's smoother),
        or None when there is none. A non-causal estimator returns itself."""
        return None if self.causal else self

    def config(self) -> dict[str, Any]:
        """JSON-able settings: the keyword arguments that rebuild it beside the mechanism and
        frame rate (the default :meth:`from_config` passes them back to the constructor)."""
        return {}

    def state(self) -> dict[str, Any]:
        """Fitted state (tensors and plain containers) saved in the sensor file."""
        return {}

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any],
        *,
        mechanism: Linkage,
        frame_rate: float,
        state: Mapping[str, Any] | None = None,
    ) -> Estimator:
        """Rebuild from :meth:`config` (and :meth:`state` for fitted estimators)."""
        return cls(mechanism, frame_rate=frame_rate, **config)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.config().items())
        return f"{type(self).__name__}({args})"


def _estimator_class(type_name: str) -> type:
    if type_name not in ESTIMATOR_TYPES:
        raise SensorFileError(
            f"unknown estimator type {type_name!r}; known: {', '.join(sorted(ESTIMATOR_TYPES))} "
            "(a newer fourbarvision may know it)"
        )
    module, _, cls = ESTIMATOR_TYPES[type_name].partition(":")
    return getattr(importlib.import_module(module), cls)


def _nan_forces(n: int | None = None, forces: int = N_FORCES) -> np.ndarray:
    return np.full(forces if n is None else (n, forces), np.nan)


# ====================================================================== the pipeline
def _own_frame_rate(estimator: Any, frame_rate: float | None) -> float | None:
    """The frame rate the pipeline keeps itself: None when the estimator owns one (which a
    given ``frame_rate`` must then equal), else ``frame_rate``, checked."""
    own = getattr(estimator, "frame_rate", None)
    if own is not None:
        if frame_rate is not None and float(frame_rate) != float(own):
            raise ValueError(
                f"frame_rate={frame_rate!r} Hz contradicts the estimator's {own!r} Hz (it owns "
                "the frame rate); leave frame_rate out or build the estimator for it"
            )
        return None
    if frame_rate is None:
        raise ValueError(
            f"frame_rate is required: estimator {type(estimator).__name__} has none of its own"
        )
    fps = float(frame_rate)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
    return fps


def _mechanism_mismatch(a: Linkage, b: Linkage) -> list[str]:
    da, db = a.to_dict(), b.to_dict()
    if a.type != b.type:
        return [f"type {a.type!r} vs {b.type!r}"]
    out = []
    for key in (k for k in da if k != "type"):
        va, vb = np.asarray(da[key], dtype=float), np.asarray(db.get(key), dtype=float)
        if va.shape != vb.shape or not np.allclose(va, vb, rtol=1e-9, atol=1e-12):
            out.append(f"{key} {da[key]} vs {db.get(key)}")
    return out


class SensorPipeline:
    """Preprocessing steps plus one estimator: a virtual force sensor (module docstring).

    Arguments:
        estimator: the estimator (:class:`Estimator` interface).
        mechanism: the linkage the sensor is made for.
        frame_rate: the camera frame rate [Hz] it is made for. It has one owner: an estimator
            with a ``frame_rate`` of its own (the physics ones, which need the frame interval)
            owns it, and this argument may then be left out (if given it must agree); for one
            without (a learned network), the pipeline keeps it. :attr:`frame_rate` reads it.
        steps: preprocessing steps, in order (e.g. ``(SelfCalibration(mechanism),)``).
        name: a short name (``vsensor sensors`` lists built-in ones by it).
        description: one line saying what it is.
        info: JSON-able facts about how it was made (training data, epochs, figures).
        machine: the machine description it was made for (``vsensor init``), if any.
    """

    def __init__(
        self,
        estimator: Any,
        *,
        mechanism: Linkage,
        frame_rate: float | None = None,
        steps: Sequence[Any] = (),
        name: str = "sensor",
        description: str = "",
        info: Mapping[str, Any] | None = None,
        machine: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(mechanism, Linkage):
            raise ValueError(f"mechanism={mechanism!r} must be a linkage (e.g. FourBarMechanism)")
        for attr in ("predict_run", "reset", "update", "config"):
            if not callable(getattr(estimator, attr, None)):
                raise ValueError(
                    f"estimator {type(estimator).__name__} lacks {attr}(); see "
                    "vsensor_env.sensors.pipeline.Estimator for the interface"
                )
        if getattr(estimator, "kind", None) not in KINDS:
            raise ValueError(f"estimator kind {getattr(estimator, 'kind', None)!r} not in {KINDS}")
        self.estimator = estimator
        self.mechanism = mechanism
        self._frame_rate = _own_frame_rate(estimator, frame_rate)
        self.steps = tuple(steps)
        # A name read from a file is a label: it never drives the terminal that prints it.
        self.name = printable(str(name))
        self.description = printable(str(description))
        self.info = dict(info or {})
        self.machine = None if machine is None else dict(machine)
        self._events = sorted({f for s in self.steps for f in s.refit_frames})
        self.reset()

    # ------------------------------------------------------------------ properties
    @property
    def kind(self) -> str:
        return self.estimator.kind

    @property
    def frame_rate(self) -> float:
        """The camera frame rate [Hz] the sensor is made for: its estimator's when the estimator
        has one (then a new estimator, e.g. a retargeted one, brings its own), else the one the
        pipeline was given."""
        own = getattr(self.estimator, "frame_rate", None)
        return float(own) if own is not None else self._frame_rate

    @property
    def reaction_names(self) -> tuple[str, ...]:
        """The forces it estimates, in column order: its linkage's ground reactions."""
        return self.mechanism.reaction_names

    @property
    def n_forces(self) -> int:
        return len(self.mechanism.reaction_names)

    @property
    def window(self) -> int:
        """Frames needed since the start of a run before estimates are finite."""
        return int(getattr(self.estimator, "window", 1))

    @property
    def causal(self) -> bool:
        return bool(getattr(self.estimator, "causal", True))

    @property
    def requires(self) -> tuple[str, ...]:
        return tuple(getattr(self.estimator, "requires", ()))

    @property
    def accepts(self) -> tuple[str, ...]:
        """Optional per-frame inputs of its estimator (:attr:`Estimator.accepts`)."""
        return tuple(getattr(self.estimator, "accepts", ()))

    @property
    def supports_std(self) -> bool:
        """Whether ``return_std=True`` gives a 1-sigma std (the estimator reports one)."""
        return bool(getattr(self.estimator, "supports_std", False))

    def __repr__(self) -> str:
        return (
            f"SensorPipeline(name={self.name!r}, steps={list(self.steps)}, "
            f"estimator={type(self.estimator).__name__}, frame_rate={self.frame_rate:g})"
        )

    def to(self, device: str) -> SensorPipeline:
        """Batch prediction of a learned estimator on ``device`` (:meth:`Estimator.to`);
        returns ``self``. Streaming (:meth:`update`) stays on the CPU."""
        self.estimator.to(device)
        return self

    def offline(self) -> SensorPipeline:
        """This sensor for recorded data: the same preprocessing with the estimator's
        non-causal counterpart (:meth:`Estimator.offline`); itself when it is already offline.

        Raises ``ValueError`` for a sensor that has no offline counterpart."""
        if not self.causal:
            return self
        method = getattr(self.estimator, "offline", None)
        estimator = method() if callable(method) else None
        if estimator is None:
            raise ValueError(
                f"sensor {self.name!r} ({type(self.estimator).__name__}) has no offline "
                "counterpart; sensors built on the 'kalman' estimator have one (e.g. 'kalman', "
                "whose offline form is the 'kalman-smoother')"
            )
        return SensorPipeline(
            estimator,
            mechanism=self.mechanism,
            frame_rate=self.frame_rate,
            steps=[copy.deepcopy(s) for s in self.steps],
            name=f"{self.name}-offline",
            description=f"{self.description} (offline: non-causal over the whole recording)",
            info={**self.info, "offline_of": self.name},
            machine=self.machine,
        )

    def check_compatible(
        self,
        *,
        mechanism: Linkage | None = None,
        frame_rate: float | None = None,
        source: str = "the data",
    ) -> None:
        """Raise a one-line ``ValueError`` when ``source`` is for another mechanism or frame
        rate than this sensor was made for."""
        if mechanism is not None:
            diff = _mechanism_mismatch(self.mechanism, mechanism)
            if diff:
                raise ValueError(
                    f"sensor {self.name!r} was made for another mechanism than {source} "
                    f"(sensor vs data: {'; '.join(diff[:3])}); train one for this mechanism "
                    "(vsensor train --machine ...) or use a physics sensor built for it"
                )
        if frame_rate is not None and not math.isclose(
            float(frame_rate), self.frame_rate, rel_tol=1e-6
        ):
            raise ValueError(
                f"sensor {self.name!r} was made for {self.frame_rate:g} fps but {source} is at "
                f"{float(frame_rate):g} fps; use a sensor made for that frame rate"
            )

    # ------------------------------------------------------------------ segments of a run
    def _refits(self, history: np.ndarray, maps: list) -> bool:
        """Refit the steps due now (after ``len(history)`` frames); True if a map changed."""
        count = history.shape[0]
        changed = False
        for i, step in enumerate(self.steps):
            if count in step.refit_frames:
                new = step.fit(_apply_maps(maps[:i], history), maps[i])
                if new is not None:
                    maps[i] = new
                    changed = True
        return changed

    def _segments(self, points: np.ndarray) -> list[tuple[int, tuple]]:
        """``[(first_frame, maps), ...]`` of one run: where each set of step maps applies."""
        maps = [s.initial_map() for s in self.steps]
        if not self.causal:
            for i, step in enumerate(self.steps):
                new = step.fit(_apply_maps(maps[:i], points), maps[i])
                maps[i] = maps[i] if new is None else new
            return [(0, tuple(maps))]
        segments = [(0, tuple(maps))]
        for f in self._events:
            if f > points.shape[0]:
                break
            if self._refits(points[:f], maps):
                segments.append((f - 1, tuple(maps)))
        return segments

    def _run(self, points: np.ndarray, inputs: Mapping[str, np.ndarray], return_std: bool):
        n = points.shape[0]
        forces, std = _nan_forces(n, self.n_forces), _nan_forces(n, self.n_forces)
        segments = self._segments(points)
        bounds = [k for k, _ in segments[1:]] + [n]
        for (k0, maps), k1 in zip(segments, bounds, strict=True):
            mapped = _apply_maps(maps, points[:k1])
            sliced = {k: v[:k1] for k, v in inputs.items()}
            out = self.estimator.predict_run(mapped, return_std=return_std, **sliced)
            if return_std:
                forces[k0:k1], std[k0:k1] = out[0][k0:k1], out[1][k0:k1]
            else:
                forces[k0:k1] = out[k0:k1]
        return forces, std

    # ------------------------------------------------------------------ batch
    def _check_inputs(self, n: int, inputs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        missing = [k for k in self.requires if k not in inputs]
        if missing:
            raise ValueError(
                f"sensor {self.name!r} is a {self.kind} sensor that needs {missing} beside the "
                "points (the true crank state: only a benchmark or a simulation has it)"
            )
        out = {}
        for key, value in inputs.items():
            if key not in self.requires and key not in self.accepts:
                raise ValueError(f"sensor {self.name!r} takes no input {key!r}")
            arr = np.asarray(value, dtype=float)
            if arr.shape[0] != n:
                raise ValueError(f"input {key!r} has {arr.shape[0]} rows, the points {n}")
            out[key] = arr
        return out

    def _check_std(self, return_std: bool) -> None:
        if return_std and not self.supports_std:
            raise ValueError(
                f"sensor {self.name!r} ({type(self.estimator).__name__}) does not report an "
                "uncertainty; call it with return_std=False"
            )

    def predict(self, points: Any, *, episode: Any = None, return_std: bool = False, **inputs: Any):
        """Forces (n, F) [N], in the order of :attr:`reaction_names`, for every frame of points
        (n, 4) [mm], NaN where there is no estimate; with ``return_std`` also their 1-sigma std
        (n, F) [N].

        ``episode`` (n,) splits the frames into runs (each its own camera pose and
        calibration); without it the points are one run.
        """
        pts = _as_points(points)
        n = pts.shape[0]
        arrays = self._check_inputs(n, inputs)
        self._check_std(return_std)
        forces, std = _nan_forces(n, self.n_forces), _nan_forces(n, self.n_forces)
        for s, e in episode_runs(episode, n):
            f, sd = self._run(pts[s:e], {k: v[s:e] for k, v in arrays.items()}, return_std)
            forces[s:e], std[s:e] = f, sd
        return (forces, std) if return_std else forces

    def predict_dataset(self, data: Mapping[str, Any], *, return_std: bool = False):
        """:meth:`predict` on a dataset dict (``datasets.load`` / ``generate``): checked
        against its mechanism and frame rate, split by its episodes, and given its true crank
        state when the sensor is a reference sensor."""
        from vsensor_env.datasets.format import dataset_frame_rate, dataset_mechanism

        self.check_compatible(
            mechanism=dataset_mechanism(data), frame_rate=dataset_frame_rate(data)
        )
        inputs = {k: data[k] for k in self.requires}
        return self.predict(
            data["points"], episode=data.get("episode"), return_std=return_std, **inputs
        )

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        """Start a new run: the next :meth:`update` is its frame 0."""
        self._maps = [s.initial_map() for s in self.steps]
        self._history: list[np.ndarray] = []
        self._inputs_history: dict[str, list] = {}
        self._count = 0
        self.estimator.reset()

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any):
        """Forces (F,) [N] for ONE more frame ``[x1, y1, x2, y2]`` mm (NaN: lost); with
        ``return_std`` also their std (F,) [N]. Equal to :meth:`predict` frame by frame."""
        if not self.causal:
            raise ValueError(
                f"sensor {self.name!r} is offline (non-causal): it needs the whole run; use "
                "predict() (or vsensor track --offline)"
            )
        if return_std:
            self._check_std(return_std)
        r = _as_row(row)
        if getattr(self.estimator, "requires", ()):  # self.requires, without building a tuple
            missing = [k for k in self.requires if k not in inputs]
            if missing:
                raise ValueError(f"sensor {self.name!r} needs {missing} beside the points")
        self._count += 1
        if not self._maps:  # no preprocessing step: the row goes to the estimator as it is
            return self.estimator.update(r, return_std=return_std, **inputs)
        pending = bool(self._events) and self._count <= self._events[-1]
        if pending:
            self._history.append(r)
            for key, value in inputs.items():
                self._inputs_history.setdefault(key, []).append(np.asarray(value, dtype=float))
            if self._count in self._events:
                history = np.array(self._history)
                if self._refits(history, self._maps):
                    past = {k: np.array(v) for k, v in self._inputs_history.items()}
                    mapped = _apply_maps(self._maps, history)
                    out = self.estimator.restart(mapped, return_std=return_std, **past)
                    self._drop_history_if_done()
                    return out
            self._drop_history_if_done()
        mapped = _apply_maps(self._maps, r[None, :])[0]
        return self.estimator.update(mapped, return_std=return_std, **inputs)

    def _drop_history_if_done(self) -> None:
        if not self._events or self._count >= self._events[-1]:
            self._history, self._inputs_history = [], {}

    # ------------------------------------------------------------------ learning
    def training_runs(
        self, points: Any, reactions: Any, *, episode: Any = None
    ) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """What a learned estimator trains on, seen through the steps exactly as at inference:
        ``[(points (k1, 4), reactions (k1, 4), k0), ...]``, one per segment of each run, where
        the estimates for frames ``k0..k1-1`` come from those (mapped) points."""
        pts = _as_points(points)
        reac = np.asarray(reactions, dtype=float)
        if reac.shape != (pts.shape[0], self.n_forces):
            raise ValueError(
                f"reactions must have shape ({pts.shape[0]}, {self.n_forces}) "
                f"{self.mechanism.reaction_names}, got {reac.shape}"
            )
        out = []
        for s, e in episode_runs(episode, pts.shape[0]):
            run = pts[s:e]
            segments = self._segments(run)
            bounds = [k for k, _ in segments[1:]] + [e - s]
            for (k0, maps), k1 in zip(segments, bounds, strict=True):
                out.append((_apply_maps(maps, run[:k1]), reac[s : s + k1], k0))
        return out

    def fit(
        self,
        points: Any,
        reactions: Any,
        *,
        episode: Any = None,
        epoch_callback: Callable[[int, float, float], None] | None = None,
    ) -> SensorPipeline:
        """Train the estimator (learned sensors) on points (n, 4) mm and true reactions (n, F)
        N, through the preprocessing steps; returns self."""
        fit = getattr(self.estimator, "fit_runs", None)
        if fit is None:
            raise ValueError(f"sensor {self.name!r} ({self.kind}) has nothing to train")
        fit(self.training_runs(points, reactions, episode=episode), epoch_callback=epoch_callback)
        self.reset()
        return self

    # ------------------------------------------------------------------ description and files
    def to_dict(self) -> dict[str, Any]:
        """Every step and the estimator with their settings and fitted state summaries."""
        return {
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "frame_rate_hz": self.frame_rate,
            "mechanism": self.mechanism.to_dict(),
            "steps": [{"type": s.type_name, **s.config()} for s in self.steps],
            "estimator": {
                "type": self.estimator.type_name,
                "window": self.window,
                "causal": self.causal,
                **self.estimator.config(),
            },
            "info": dict(self.info),
            "machine": self.machine,
        }

    def save(self, path: str | os.PathLike, *, overwrite: bool = True) -> Path:
        """Write the sensor to ONE file, atomically (module docstring); returns the path.
        ``overwrite=False``: a file that another run wrote meanwhile is never replaced."""
        import torch

        path = Path(path)
        if path.is_dir():
            raise ValueError(f"{str(path)!r} is a directory; give a file name for the sensor")
        if not path.parent.is_dir():
            raise FileNotFoundError(f"folder {str(path.parent)!r} of {str(path)!r} does not exist")
        from vsensor_env import __version__

        payload = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "mechanism": self.mechanism.to_dict(),
            "frame_rate": self.frame_rate,
            "steps": [{"type": s.type_name, "config": s.config()} for s in self.steps],
            "estimator": {
                "type": self.estimator.type_name,
                "config": self.estimator.config(),
                "state": self.estimator.state(),
            },
            "info": self.info,
            "machine": self.machine,
            "package_version": __version__,
            "versions": {
                "torch": str(torch.__version__),
                "numpy": str(np.__version__),
                "python": platform.python_version(),
            },
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
        with replace_on_success(path, overwrite=overwrite) as (tmp,):
            try:
                torch.save(payload, tmp)
            except RuntimeError as exc:  # torch's writer names no errno: a full disk, a limit
                raise OSError(
                    f"cannot write the sensor {str(path)!r}: {str(exc).splitlines()[0]} (is the "
                    "disk full, or a file-size limit set?); nothing was written"
                ) from None
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SensorPipeline:
        """Read a sensor file (safe loader); any name works, the content decides."""
        payload = _read_payload(Path(path))
        mech = linkage_from_dict(payload["mechanism"])
        fps = float(payload["frame_rate"])
        steps = []
        for entry in payload["steps"]:
            step_cls = STEP_TYPES.get(entry.get("type"))
            if step_cls is None:
                raise SensorFileError(f"{str(path)!r}: unknown step type {entry.get('type')!r}")
            steps.append(step_cls.from_config(entry["config"], mechanism=mech))
        est = payload["estimator"]
        estimator = _estimator_class(est["type"]).from_config(
            est["config"], mechanism=mech, frame_rate=fps, state=est.get("state") or {}
        )
        kind = payload.get("kind")
        if kind is not None and kind != getattr(estimator, "kind", kind):
            raise SensorFileError(
                f"{str(path)!r} says kind {kind!r} but its estimator {est['type']!r} makes a "
                f"{estimator.kind} sensor (a damaged or edited file)"
            )
        return cls(
            estimator,
            mechanism=mech,
            frame_rate=fps,
            steps=steps,
            name=payload.get("name", Path(path).stem),
            description=payload.get("description", ""),
            info=payload.get("info"),
            machine=payload.get("machine"),
        )


def _read_payload(path: Path) -> dict[str, Any]:
    from vsensor_env._extras import require_extra

    torch = require_extra("torch", what=f"the learned sensor {str(path)!r}")

    if path.is_dir():
        raise SensorFileError(f"{str(path)!r} is a directory, not a sensor file")
    if not path.is_file():
        raise FileNotFoundError(
            f"sensor {str(path)!r} is neither a file nor a built-in sensor name "
            "(`vsensor sensors` lists the names)"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SensorFileError(
            f"{str(path)!r} is not a readable sensor file (corrupt, truncated, not a torch file, "
            f"or holding objects a sensor file never has): {first}"
        ) from exc
    if isinstance(payload, dict) and payload.get("format") == "fourbarvision-zoo":
        raise SensorFileError(
            f"{str(path)!r} is a bare zoo regressor checkpoint, not a sensor: it does not say "
            "how its inputs were preprocessed. Say it (--preprocess none|self-calibrate, or "
            "sensor_from_regressor(zoo.load(path), preprocess=...)), or retrain with vsensor "
            "train, which writes sensors"
        )
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise SensorFileError(f"{str(path)!r} is a torch file but not a FourBarVision sensor")
    version = payload.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or version > FORMAT_VERSION:
        raise SensorFileError(
            f"{str(path)!r} has sensor format_version {version!r}; this fourbarvision reads up "
            f"to {FORMAT_VERSION} (upgrade it)"
        )
    if version < 1:  # 1 is the first sensor format there ever was
        raise SensorFileError(
            f"{str(path)!r} has sensor format_version {version!r}; versions start at 1 (the "
            "file was not written by vsensor)"
        )
    missing = [k for k in ("mechanism", "frame_rate", "steps", "estimator") if k not in payload]
    if missing:
        raise SensorFileError(f"{str(path)!r} is missing sensor entries: {', '.join(missing)}")
    _check_payload_types(path, payload)
    return payload


def _check_payload_types(path: Path, payload: Mapping[str, Any]) -> None:
    """Each entry of a sensor file has the type ``save`` writes (a crafted or damaged file gets
    one line naming the entry, not a traceback from deep inside the loader)."""

    def bad(entry: str, value: Any, want: str) -> SensorFileError:
        shown = printable(repr(value))[:80]
        return SensorFileError(f"{str(path)!r}: sensor entry {entry!r} is {shown}; expected {want}")

    checks = [
        ("mechanism", payload["mechanism"], dict, "a mechanism dict"),
        ("estimator", payload["estimator"], dict, "a dict with type, config and state"),
        ("steps", payload["steps"], list | tuple, "a list of preprocessing steps"),
        ("name", payload.get("name", ""), str, "a text label"),
        ("description", payload.get("description", ""), str, "a text"),
        ("info", payload.get("info") or {}, dict, "a dict"),
        ("machine", payload.get("machine") or {}, dict, "a machine dict"),
    ]
    for entry, value, kind, want in checks:
        if not isinstance(value, kind):
            raise bad(entry, value, want)
    fps = payload["frame_rate"]
    if isinstance(fps, bool) or not isinstance(fps, int | float):
        raise bad("frame_rate", fps, "a frame rate in Hz")
    est = payload["estimator"]
    if not isinstance(est.get("type"), str):
        raise bad("estimator.type", est.get("type"), "an estimator type name")
    if not isinstance(est.get("config"), dict):
        raise bad("estimator.config", est.get("config"), "a dict")
    if not isinstance(est.get("state") or {}, dict):
        raise bad("estimator.state", est.get("state"), "a dict")
    for i, step in enumerate(payload["steps"]):
        if not isinstance(step, dict) or not isinstance(step.get("config"), dict):
            raise bad(f"steps[{i}]", step, "a dict with type and config")
    kind = payload.get("kind")
    if kind is not None and kind not in KINDS:
        raise bad("kind", kind, f"one of {KINDS}")
