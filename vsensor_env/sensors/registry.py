"""Sensors by name: the built-in ones, the shipped pretrained files, and any sensor file.

>>> from vsensor_env.sensors import make_sensor, load_sensor, available_sensors
>>> sensor = make_sensor("multibody-cal")                 # a built-in, for the default linkage
>>> same = load_sensor("runs/gru.pt", frame_rate=60.0)    # a file, checked against the data

``vsensor sensors`` prints :func:`available_sensors`: name, kind (``physics``, ``learned`` or
``reference``) and a short description.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vsensor_env.machine import CAMERA_DEFAULTS, as_machine
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.pipeline import (
    KINDS,
    SelfCalibration,
    SensorFileError,
    SensorPipeline,
    _mechanism_mismatch,
)

__all__ = [
    "PREPROCESS",
    "SensorEntry",
    "available_sensors",
    "load_sensor",
    "make_sensor",
    "models_exposure",
    "register_sensor",
    "sensor_from_regressor",
    "with_exposure",
]

#: Preprocessing choices for a regressor turned into a sensor.
PREPROCESS = ("none", "self-calibrate")


@dataclass(frozen=True)
class SensorEntry:
    """A sensor available by name: built by ``build(mechanism, frame_rate)`` and/or read from
    ``path`` (a shipped, pretrained sensor file; with a ``build``, the one it starts from)."""

    name: str
    kind: str
    description: str
    build: Callable[..., SensorPipeline] | None = None
    path: Path | None = None


_REGISTRY: dict[str, SensorEntry] = {}


def register_sensor(
    name: str,
    *,
    kind: str,
    description: str,
    build: Callable[..., SensorPipeline] | None = None,
    path: str | os.PathLike | None = None,
) -> None:
    """Make a sensor available by ``name``: ``build(mechanism, frame_rate, **options)`` makes
    it, ``path`` is a shipped sensor file used as it is; with both, ``build`` makes it from
    that file (e.g. retargeted to another linkage or frame rate)."""
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r} must be one of {KINDS}")
    if build is None and path is None:
        raise ValueError("give build=, path=, or both")
    where = None if path is None else Path(path)
    _REGISTRY[name] = SensorEntry(name, kind, description, build, where)


def available_sensors() -> list[SensorEntry]:
    """Every sensor available by name, in registration order."""
    return list(_REGISTRY.values())


def _plant(machine: Any, mechanism: Any, frame_rate: float | None) -> tuple[Any, float | None]:
    """``(mechanism, frame_rate)`` of the plant ``machine`` (a Machine, a machine file or its
    dict), or the ones given when there is none."""
    if machine is None:
        return mechanism, frame_rate
    if mechanism is not None or frame_rate is not None:
        raise ValueError(
            "give machine= or mechanism= / frame_rate=, not both: the machine sets them"
        )
    plant = as_machine(machine)
    return plant.mechanism, plant.frame_rate


def make_sensor(
    name: str,
    *,
    mechanism: FourBarMechanism | None = None,
    frame_rate: float | None = None,
    machine: Any = None,
    **options: Any,
) -> SensorPipeline:
    """The sensor ``name`` for ``mechanism`` (default linkage) at ``frame_rate`` [Hz] (default
    60), or for the plant ``machine`` (its linkage and frame rate); ``options`` go to its
    estimator (e.g. ``cutoff_hz`` of the multibody sensors)."""
    entry = _REGISTRY.get(name)
    if entry is None:
        raise ValueError(
            f"unknown sensor {name!r}; available: {', '.join(_REGISTRY)} (or give a sensor file)"
        )
    mechanism, frame_rate = _plant(machine, mechanism, frame_rate)
    frame_rate = CAMERA_DEFAULTS["frame_rate"] if frame_rate is None else frame_rate
    mech = FourBarMechanism() if mechanism is None else mechanism
    if entry.build is not None:
        return entry.build(mech, float(frame_rate), **options)
    if options:
        raise ValueError(f"sensor {name!r} is a trained file: it takes no options {options}")
    sensor = SensorPipeline.load(entry.path)
    sensor.check_compatible(mechanism=mech, frame_rate=frame_rate, source="the request")
    return sensor


def load_sensor(
    spec: Any,
    *,
    mechanism: FourBarMechanism | None = None,
    frame_rate: float | None = None,
    source: str = "the data",
    preprocess: str | None = None,
    machine: Any = None,
) -> SensorPipeline:
    """A sensor from a :class:`SensorPipeline`, a built-in name or a sensor file, checked to
    be made for ``mechanism`` and ``frame_rate`` (a one-line error names both otherwise), or
    for the plant ``machine`` (its linkage and frame rate).

    ``preprocess`` (``"none"`` or ``"self-calibrate"``) is only for a bare zoo regressor
    checkpoint (the first release's model files), which does not record its preprocessing:
    without it such a file is refused, never silently taken as one or the other.
    """
    if preprocess is not None and preprocess not in PREPROCESS:
        raise ValueError(f"preprocess={preprocess!r} must be one of {PREPROCESS}")
    mechanism, frame_rate = _plant(machine, mechanism, frame_rate)
    if isinstance(spec, SensorPipeline):
        sensor = spec
    elif isinstance(spec, str) and spec in _REGISTRY:
        if preprocess is not None:
            raise ValueError(f"preprocess is only for bare regressor files, not for {spec!r}")
        return make_sensor(spec, mechanism=mechanism, frame_rate=frame_rate or 60.0)
    elif isinstance(spec, str | os.PathLike):
        try:
            sensor = SensorPipeline.load(spec)
        except SensorFileError as exc:
            if preprocess is None or "bare zoo regressor" not in str(exc):
                raise
            import zoo

            sensor = sensor_from_regressor(
                zoo.load(spec), preprocess=preprocess, mechanism=mechanism,
                frame_rate=60.0 if frame_rate is None else frame_rate, name=Path(spec).stem,
            )  # fmt: skip
        else:
            if preprocess is not None:
                raise ValueError(
                    f"preprocess is only for bare regressor files; {str(spec)!r} is a sensor "
                    "that records its own preprocessing"
                )
    else:
        raise ValueError(
            f"sensor={spec!r} must be a SensorPipeline, a sensor file or a built-in name "
            f"({', '.join(_REGISTRY)})"
        )
    sensor.check_compatible(mechanism=mechanism, frame_rate=frame_rate, source=source)
    return sensor


def sensor_from_regressor(
    regressor: Any,
    *,
    preprocess: str,
    mechanism: FourBarMechanism | None = None,
    frame_rate: float = 60.0,
    window: int | None = None,
    mode: str = "window",
    name: str | None = None,
    description: str = "",
    info: dict[str, Any] | None = None,
) -> SensorPipeline:
    """A learned sensor around a zoo regressor (fitted, or to be trained with ``fit``).

    ``preprocess`` must be said, because the regressor alone does not know it: ``"none"``
    (points as measured, the paper's protocol) or ``"self-calibrate"`` (the camera
    self-calibration step first). A fitted regressor must estimate as many forces as the
    mechanism has reactions (an unfitted one learns that from its training data).
    """
    from vsensor_env.sensors.learned import ZooEstimator

    if preprocess not in PREPROCESS:
        raise ValueError(f"preprocess={preprocess!r} must be one of {PREPROCESS}")
    mech = FourBarMechanism() if mechanism is None else mechanism
    n_forces = len(mech.reaction_names)
    if getattr(regressor, "n_outputs_", n_forces) != n_forces:
        raise ValueError(
            f"this {regressor.name!r} estimates {regressor.n_outputs_} forces but the "
            f"{mech.type} has {n_forces} ({', '.join(mech.reaction_names)})"
        )
    steps = (SelfCalibration(mech),) if preprocess == "self-calibrate" else ()
    estimator = ZooEstimator(regressor, window=window, mode=mode)
    label = name or f"{regressor.name}-w{estimator.window}" + ("-cal" if steps else "")
    return SensorPipeline(
        estimator,
        mechanism=mech,
        frame_rate=frame_rate,
        steps=steps,
        name=label,
        description=description
        or f"zoo {regressor.name} over {estimator.window} frames"
        + (", self-calibrated points" if steps else ""),
        info=info,
    )


def models_exposure(sensor: SensorPipeline) -> bool:
    """True when the sensor's estimator models the camera's exposure (motion blur) in its
    measurement model (``exposure_s`` in its config: kalman, its smoother, structured)."""
    return "exposure_s" in sensor.estimator.config()


def with_exposure(sensor: SensorPipeline, exposure_s: float) -> SensorPipeline:
    """``sensor`` with its estimator's measurement model set to the camera's exposure
    ``exposure_s`` [s] (the centroid of a blurred marker is its mean position over
    ``[t - exposure_s, t]``), its learned state kept; returned reset. A sensor that does not
    model the exposure (:func:`models_exposure` False) raises ``ValueError``."""
    if not models_exposure(sensor):
        raise ValueError(
            f"sensor {sensor.name!r} does not model the camera's exposure (motion blur); "
            "kalman, kalman-smoother and structured do"
        )
    est = sensor.estimator
    if est.config()["exposure_s"] != float(exposure_s):
        sensor.estimator = type(est).from_config(
            {**est.config(), "exposure_s": float(exposure_s)}, mechanism=sensor.mechanism,
            frame_rate=sensor.frame_rate, state=est.state(),
        )  # fmt: skip
    sensor.reset()
    return sensor


# ---------------------------------------------------------------------- built-in sensors
def _multibody(calibrate: bool) -> Callable[..., SensorPipeline]:
    def build(mechanism: FourBarMechanism, frame_rate: float, **options: Any) -> SensorPipeline:
        from vsensor_env.sensors.multibody import DEFAULT_ERROR_MODELS, MultibodySensor

        entry = _REGISTRY["multibody-cal" if calibrate else "multibody"]
        options.setdefault("error_model", DEFAULT_ERROR_MODELS[entry.name])
        return SensorPipeline(
            MultibodySensor(mechanism, frame_rate=frame_rate, **options),
            mechanism=mechanism,
            frame_rate=frame_rate,
            steps=(SelfCalibration(mechanism),) if calibrate else (),
            name=entry.name,
            description=entry.description,
        )

    return build


def _oracle(angle_only: bool) -> Callable[..., SensorPipeline]:
    def build(mechanism: FourBarMechanism, frame_rate: float, **options: Any) -> SensorPipeline:
        from vsensor_env.sensors.reference import OracleAngleEstimator, OracleEstimator

        cls = OracleAngleEstimator if angle_only else OracleEstimator
        entry = _REGISTRY["oracle-angle" if angle_only else "oracle"]
        return SensorPipeline(
            cls(mechanism, frame_rate=frame_rate, **options),
            mechanism=mechanism,
            frame_rate=frame_rate,
            name=entry.name,
            description=entry.description,
        )

    return build


register_sensor(
    "multibody",
    kind="physics",
    description="the paper's multibody sensor: crank angle from P1, Butterworth-filtered "
    "derivatives (3 Hz), closed-form inverse dynamics",
    build=_multibody(False),
)
register_sensor(
    "multibody-cal",
    kind="physics",
    description="the multibody sensor on self-calibrated points (the camera's distortion of "
    "the plane fitted from the known kinematics)",
    build=_multibody(True),
)


def _kalman(smoother: bool) -> Callable[..., SensorPipeline]:
    def build(mechanism: FourBarMechanism, frame_rate: float, **options: Any) -> SensorPipeline:
        from vsensor_env.sensors.kalman import KALMAN_ONLINE, KalmanEstimator

        entry = _REGISTRY["kalman-smoother" if smoother else "kalman"]
        if smoother:  # offline: the batch self-calibration fitted on the whole run
            steps: tuple = (SelfCalibration(mechanism),)
        else:  # causal: the camera correction estimated with the crank state, from frame 0
            steps = ()
            options = {**KALMAN_ONLINE, **options}
        return SensorPipeline(
            KalmanEstimator(mechanism, frame_rate=frame_rate, smoother=smoother, **options),
            mechanism=mechanism,
            frame_rate=frame_rate,
            steps=steps,
            name=entry.name,
            description=entry.description,
        )

    return build


register_sensor(
    "kalman",
    kind="physics",
    description="IMM extended Kalman filter on the crank state (P1 and P2 through the exact "
    "kinematics, self-calibrated points), closed-form inverse dynamics; causal, with std",
    build=_kalman(False),
)
register_sensor(
    "kalman-smoother",
    kind="physics",
    description="the Kalman model smoothed over the whole run (RTS, offline: recorded video)",
    build=_kalman(True),
)
register_sensor(
    "paper-model2",
    kind="learned",
    description="the paper's Model 2, pretrained and shipped: Table 4 MLP (10 x 88, window 5) "
    "on the points as measured, trained on Dataset 2 (60 fps, default linkage)",
    path=Path(__file__).resolve().parent / "pretrained" / "paper-model2.pt",
)


def _shipped_structured(path: Path) -> Callable[..., SensorPipeline]:
    def build(
        mechanism: FourBarMechanism, frame_rate: float, *, exposure_s: float | None = None,
        **options: Any,
    ) -> SensorPipeline:  # fmt: skip
        if options:
            raise ValueError(
                f"sensor 'structured' is a trained file: it takes no options {options} "
                "(only exposure_s)"
            )
        from vsensor_env.sensors.structured import with_joint_calibration

        sensor = SensorPipeline.load(path)
        # The file's filter on the built-in kalman sensor's settings: the camera correction
        # estimated with the crank state from frame 0 instead of the batch refits (the same
        # networks: they read the filter's state).
        sensor = with_joint_calibration(sensor)
        if _mechanism_mismatch(sensor.mechanism, mechanism) or not math.isclose(
            frame_rate, sensor.frame_rate, rel_tol=1e-6
        ):
            from vsensor_env.sensors.structured import retarget_sensor

            # The physics head takes any linkage: same networks, this mechanism's filter,
            # inverse dynamics and self-calibration; the history keeps its duration. Another
            # reaction set (a slider-crank) keeps the state correction, not the std head.
            sensor = retarget_sensor(sensor, mechanism=mechanism, frame_rate=frame_rate)
        if exposure_s is not None:  # the camera's motion blur, modelled by its filter
            with_exposure(sensor, float(exposure_s))
        return sensor

    return build


_STRUCTURED_FILE = Path(__file__).resolve().parent / "pretrained" / "structured.pt"
register_sensor(
    "structured",
    kind="learned",
    description="ours, pretrained and shipped: the kalman filter's crank state corrected by a "
    "small MLP over 96 frames of its output, closed-form inverse dynamics; trained on a "
    "randomised-law Dataset 2 (60 fps, default linkage), retargeted to any other linkage or "
    "frame rate without retraining; with std (not on another reaction set: a slider-crank)",
    build=_shipped_structured(_STRUCTURED_FILE),
    path=_STRUCTURED_FILE,
)
register_sensor(
    "oracle",
    kind="reference",
    description="closed-form reactions of the TRUE crank state: zero error, checks the pipeline",
    build=_oracle(False),
)
register_sensor(
    "oracle-angle",
    kind="reference",
    description="the multibody sensor's differentiation on the TRUE crank angle: its lag alone",
    build=_oracle(True),
)
