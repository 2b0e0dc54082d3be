"""Gymnasium wrappers: the paper's thirteen measurement-uncertainty sources and a law follower.

Uncertainty sources (paper section 2.3, Tables 3 and 5), each a wrapper usable on its own:

* :class:`CameraPoseUncertainty`: camera position ``dXc, dYc, dZc`` [mm], roll ``droll`` [deg]
  and target ``dXt, dZt`` [mm], drawn at reset and held for the episode;
* :class:`CentroidNoise`: detected-centroid offsets ``du1, dv1, du2, dv2, du3, dv3`` [px] of
  P0, P1, P2, drawn for every observation (the reset one included) and added before px -> mm;
* :class:`CrankLengthError`: the error ``dL`` [mm] of the crank length that the px -> mm
  calibration assumes, drawn at reset;
* :class:`MeasurementUncertainty`: all thirteen at once, Table 3 by default (plus, optionally,
  the marker dropouts);
* :class:`MarkerDropout`: bursts of frames in which one marker is lost (not one of the paper's
  sources; off unless asked for).

**Specs.** Every source takes a *spec*: ``Gaussian(std, mean=0.0)``, ``Fixed(value)``, or
``None`` / ``"off"``. A bare number is read as ``Gaussian(std=number)``. Units are those of the
source (mm, deg or px, as in the paper's tables). :data:`TABLE3` holds the paper's training
distributions and :data:`TABLE5` the fixed values of its test dataset;
:meth:`MeasurementUncertainty.paper_test` builds the Table 5 configuration.

**What is never touched.** The wrappers only call the env's measurement hooks
(``set_camera_pose``, ``set_calibration_length``, ``set_centroid_offsets``); the physics, the
ground-truth ``info["reactions"]`` and ``info["crank"]`` are those of the unwrapped env.

**Seeding.** Each source has its own generator,
``np.random.default_rng(np.random.SeedSequence([seed, STREAM_KEYS[source]]))``, rebuilt
whenever ``reset(seed=seed)`` gets an integer seed; ``reset()`` without a seed continues the
stream (a first unseeded reset uses fresh OS entropy), as Gymnasium does for ``np_random``.
The base env's ``np_random`` is never drawn from, so wrapping does not change the physics
stream. Every draw takes standard normals in a fixed order whatever the specs (six per pose
attempt, one for dL, six per frame for the centroids), so switching one source off or fixing
it leaves the other sources' values unchanged. The same seed gives the same values with the
individual wrappers stacked or with :class:`MeasurementUncertainty`.

**Reported values.** ``info["uncertainty"]`` gathers what the active sources applied:
``camera_offset`` (dict dXc, dYc, dZc [mm], droll [deg], dXt, dZt [mm]), ``pose_resamples``
(rejected draws this episode), ``pose_in_frame`` (bool), ``crank_length_error_mm`` and
``centroid_offsets_px`` ((3, 2) rows P0, P1, P2, columns du, dv).

**Out-of-frame poses.** About 20 % of Table 3 poses push a marker out of the 2240 x 1200 frame
at some point of a crank revolution (for the default mechanism). With
``out_of_frame="resample"`` (default) a pose is accepted only if P0, the whole P1 circle and
the whole P2 arc stay at least one marker radius inside the frame (:func:`pose_in_frame`); it
is redrawn otherwise, at most ``max_attempts`` times. ``out_of_frame="keep"`` keeps every
pose, and the env flags hidden markers in ``info["visible"]`` (their coordinates are NaN).

**Ready-made env.** ``gym.make("FourBarVisionPaper-v0")`` is ``FourBarVision-v0`` wrapped in
:class:`MeasurementUncertainty` with Table 3; ``gym.make("FourBarVisionPaper-v0",
uncertainty="paper_test")`` uses Table 5, and ``uncertainty={...}`` passes keyword arguments
to :class:`MeasurementUncertainty`. See :func:`make_uncertain_env`.

:class:`MotionLawFollower` runs a crank-speed law (e.g. the paper's ``Steps`` test law) as a
sequence of speed actions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from vsensor_env.physics.motion import MotionLaw, as_law, law_speed_bounds
from vsensor_env.uncertainty.sources import (
    CameraPoseSource,
    CentroidSource,
    CrankLengthSource,
    MarkerDropoutSource,
    _check_seed,
    dropout_spec,
)
from vsensor_env.uncertainty.specs import Fixed, SpecLike
from vsensor_env.uncertainty.tables import TABLE3, TABLE5

__all__ = [
    "CameraPoseUncertainty",
    "CentroidNoise",
    "CrankLengthError",
    "MarkerDropout",
    "MeasurementUncertainty",
    "MotionLawFollower",
    "measurement_sources",
]


# ------------------------------------------------------------------------------ wrappers
_HOOKS = (
    "set_camera_pose",
    "set_calibration_length",
    "set_centroid_offsets",
    "camera",
    "mechanism",
)


class _UncertaintyWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Applies a list of sources through the env's measurement hooks and reports them."""

    def __init__(
        self, env: gym.Env, *, pose=None, length=None, centroid=None, dropout=None
    ) -> None:
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        hooks = _HOOKS + (("set_lost_markers", "frame_rate") if dropout is not None else ())
        missing = [h for h in hooks if not hasattr(base, h)]
        if missing:
            raise ValueError(
                f"{type(self).__name__} needs a FourBarVisionEnv (hooks {list(hooks)}); "
                f"{type(base).__name__} lacks {missing}"
            )
        self._pose: CameraPoseSource | None = pose
        self._length: CrankLengthSource | None = length
        self._centroid: CentroidSource | None = centroid
        self._dropout: MarkerDropoutSource | None = dropout
        if pose is not None:
            pose.bind(base.camera, base.mechanism)
        if dropout is not None:
            dropout.bind(base.frame_rate)
        self._base_length_m = float(base.mechanism.crank_length)
        self._report: dict[str, Any] = {}

    def _sources(self):
        return [
            s for s in (self._pose, self._length, self._centroid, self._dropout) if s is not None
        ]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            _check_seed(seed)
        for source in self._sources():
            source.seed(seed)
        base = self.env.unwrapped
        report: dict[str, Any] = {}
        if self._pose is not None:
            pose, offsets, resamples, inside = self._pose.draw()
            base.set_camera_pose(pose)
            report.update(camera_offset=offsets, pose_resamples=resamples, pose_in_frame=inside)
        if self._length is not None:
            dl_mm = self._length.draw()
            base.set_calibration_length(self._base_length_m + dl_mm / 1000.0)
            report["crank_length_error_mm"] = dl_mm
        self._report = report
        self._set_centroids()
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._add_report(info)

    def step(self, action):
        self._set_centroids()
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._add_report(info)

    def step_many(self, actions: Any, **kwargs: Any):
        """``n`` steps at once (see ``FourBarVisionEnv.step_many``), with the same draws as n
        :meth:`step` calls; ``info["uncertainty"]["centroid_offsets_px"]`` is (n, 3, 2)."""
        self._set_centroids(len(actions))
        obs, reward, terminated, truncated, info = self.env.step_many(actions, **kwargs)
        return obs, reward, terminated, truncated, self._add_report(info)

    def _set_centroids(self, n: int | None = None) -> None:
        """Per-frame draws for the next observation (``n=None``) or ``n`` of them."""
        if self._centroid is not None:
            offsets = self._centroid.draw(1 if n is None else n)
            offsets = offsets[0] if n is None else offsets
            self.env.unwrapped.set_centroid_offsets(offsets)
            self._offsets = offsets
        if self._dropout is not None:
            lost = self._dropout.draw(1 if n is None else n)
            lost = lost[0] if n is None else lost
            self.env.unwrapped.set_lost_markers(lost)
            self._lost = lost

    def _add_report(self, info: dict[str, Any]) -> dict[str, Any]:
        out = info.setdefault("uncertainty", {})
        for key, value in self._report.items():
            out[key] = dict(value) if isinstance(value, dict) else value
        if self._centroid is not None:
            out["centroid_offsets_px"] = self._offsets.copy()
        if self._dropout is not None:
            out["lost_markers"] = self._lost.copy()
        return info

    @property
    def uncertainty_config(self) -> dict[str, Any]:
        """The specs of the active sources, JSON-serialisable."""
        out: dict[str, Any] = {}
        for source in self._sources():
            out[source.name] = source.to_dict()
        return out


class _Table3:
    """The default of :class:`CameraPoseUncertainty`'s deviations: Table 3 when none is given."""

    def __repr__(self) -> str:
        return "TABLE3"


_TABLE3 = _Table3()


class CameraPoseUncertainty(_UncertaintyWrapper):
    """Camera position [mm], roll [deg] and target [mm] deviations, drawn at each reset.

    Deviations are taken around the pose the env has when the wrapper is built (Table 1 for
    the default env), so they never accumulate over episodes.

    With no deviation given, all six follow Table 3. Give some and the others are **off**, as
    in :class:`CentroidNoise`'s mapping: ``droll=Fixed(4.6), dXc=Fixed(-809.8)`` is exactly
    that camera, not those two plus Table 3's random rest. To keep Table 3 for the others,
    pass them: ``**{k: TABLE3[k] for k in POSE_OFFSETS}, droll=Fixed(4.6)``.

    Arguments:
        dXc, dYc, dZc: camera position deviations [mm] (specs, see the module docstring).
        droll: roll deviation [deg] (sign convention: :mod:`vsensor_env.vision.camera`).
        dXt, dZt: target deviations [mm]; the target stays in the mechanism plane.
        out_of_frame: ``"resample"`` (default) or ``"keep"``.
        margin_px: frame margin of the in-frame check [px]; default the marker radius.
        max_attempts: draws tried per reset before a ``ValueError``.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        dXc: SpecLike | _Table3 = _TABLE3,
        dYc: SpecLike | _Table3 = _TABLE3,
        dZc: SpecLike | _Table3 = _TABLE3,
        droll: SpecLike | _Table3 = _TABLE3,
        dXt: SpecLike | _Table3 = _TABLE3,
        dZt: SpecLike | _Table3 = _TABLE3,
        out_of_frame: str = "resample",
        margin_px: float | None = None,
        max_attempts: int = 1000,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, dXc=dXc, dYc=dYc, dZc=dZc, droll=droll, dXt=dXt, dZt=dZt,
            out_of_frame=out_of_frame, margin_px=margin_px, max_attempts=max_attempts,
        )  # fmt: skip
        specs = dict(dXc=dXc, dYc=dYc, dZc=dZc, droll=droll, dXt=dXt, dZt=dZt)
        given = {k: v for k, v in specs.items() if v is not _TABLE3}
        specs = given if given else {k: TABLE3[k] for k in specs}  # absent keys: off
        source = CameraPoseSource(
            specs, out_of_frame=out_of_frame, margin_px=margin_px, max_attempts=max_attempts
        )
        super().__init__(env, pose=source)


class CentroidNoise(_UncertaintyWrapper):
    """Pixel offsets on the detected P0, P1, P2, drawn for every observation.

    ``noise`` is one spec for all six coordinates (default Table 3: 2 px std) or a mapping
    ``{"du1": ..., "dv3": ...}`` (names of :data:`CENTROID_OFFSETS`; missing ones are off).
    The offsets go through ``set_centroid_offsets`` before px -> mm, in both observation modes.
    """

    def __init__(
        self, env: gym.Env, *, noise: SpecLike | Mapping[str, SpecLike] = TABLE3["centroid"]
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, noise=noise)
        super().__init__(env, centroid=CentroidSource(noise))


class CrankLengthError(_UncertaintyWrapper):
    """Error dL [mm] of the crank length used by the px -> mm calibration, drawn at reset.

    The calibration assumes ``L + dL``, so every measured point is scaled by ``(L + dL) / L``.
    Default: Table 3 (0.5 mm std).
    """

    def __init__(self, env: gym.Env, *, delta_L_mm: SpecLike = TABLE3["delta_L_mm"]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, delta_L_mm=delta_L_mm)
        super().__init__(env, length=CrankLengthSource(delta_L_mm))


class MarkerDropout(_UncertaintyWrapper):
    """Bursts of frames in which one marker is lost, drawn per frame (reset frame included).

    A lost marker is what the tracker reports for a marker it cannot see: ``info["visible"]``
    is False for it and its coordinates are NaN (or held, with ``lost_marker="hold"``).
    ``info["uncertainty"]["lost_markers"]`` holds the (3,) flags drawn. See
    :class:`~vsensor_env.uncertainty.sources.MarkerDropoutSource` for the burst model.

    Arguments:
        rate_hz: burst starts per second of burst-free time [1/s].
        mean_duration_s: mean burst length [s].
        markers: which markers may be lost (0 = P0, 1 = P1, 2 = P2).
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        rate_hz: float = 0.5,
        mean_duration_s: float = 0.2,
        markers: Any = (0, 1, 2),
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, rate_hz=rate_hz, mean_duration_s=mean_duration_s, markers=markers
        )
        super().__init__(
            env, dropout=MarkerDropoutSource(rate_hz, mean_duration_s, markers=markers)
        )


class MeasurementUncertainty(_UncertaintyWrapper):
    """All thirteen sources of the paper at once; defaults are Table 3.

    Each argument takes a spec (``Gaussian(std)``, ``Fixed(value)``, a number = std, or
    ``None``/``"off"``). ``centroid`` may also be a mapping per coordinate (see
    :class:`CentroidNoise`). Draws equal those of the three single wrappers for the same seed.
    ``dropout`` (default off) adds the marker dropouts of :class:`MarkerDropout`, as a mapping
    ``{"rate_hz": ..., "mean_duration_s": ...[, "markers": ...]}``, so that datasets
    (whose ``uncertainty`` are these arguments) can carry them.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        dXc: SpecLike = TABLE3["dXc"],
        dYc: SpecLike = TABLE3["dYc"],
        dZc: SpecLike = TABLE3["dZc"],
        droll: SpecLike = TABLE3["droll"],
        dXt: SpecLike = TABLE3["dXt"],
        dZt: SpecLike = TABLE3["dZt"],
        centroid: SpecLike | Mapping[str, SpecLike] = TABLE3["centroid"],
        delta_L_mm: SpecLike = TABLE3["delta_L_mm"],
        dropout: Mapping[str, Any] | str | None = None,
        out_of_frame: str = "resample",
        margin_px: float | None = None,
        max_attempts: int = 1000,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, dXc=dXc, dYc=dYc, dZc=dZc, droll=droll, dXt=dXt, dZt=dZt, centroid=centroid,
            delta_L_mm=delta_L_mm, dropout=dropout, out_of_frame=out_of_frame,
            margin_px=margin_px, max_attempts=max_attempts,
        )  # fmt: skip
        pose, length, centroid_source = measurement_sources(
            dXc=dXc, dYc=dYc, dZc=dZc, droll=droll, dXt=dXt, dZt=dZt, centroid=centroid,
            delta_L_mm=delta_L_mm, out_of_frame=out_of_frame, margin_px=margin_px,
            max_attempts=max_attempts,
        )  # fmt: skip
        spec = dropout_spec(dropout)
        drops = None if spec is None else MarkerDropoutSource(
            spec["rate_hz"], spec["mean_duration_s"], markers=spec["markers"]
        )  # fmt: skip
        super().__init__(
            env, pose=pose, length=length, centroid=centroid_source, dropout=drops
        )  # fmt: skip

    @classmethod
    def paper_test(
        cls,
        env: gym.Env,
        *,
        centroid: SpecLike | Mapping[str, SpecLike] = TABLE3["centroid"],
        **kwargs: Any,
    ) -> MeasurementUncertainty:
        """Table 5: the paper's fixed test camera offsets and dL, plus per-frame centroid noise."""
        fixed = {k: Fixed(v) for k, v in TABLE5.items()}
        return cls(env, centroid=centroid, **{**fixed, **kwargs})


def measurement_sources(
    *,
    dXc: SpecLike = TABLE3["dXc"],
    dYc: SpecLike = TABLE3["dYc"],
    dZc: SpecLike = TABLE3["dZc"],
    droll: SpecLike = TABLE3["droll"],
    dXt: SpecLike = TABLE3["dXt"],
    dZt: SpecLike = TABLE3["dZt"],
    centroid: SpecLike | Mapping[str, SpecLike] = TABLE3["centroid"],
    delta_L_mm: SpecLike = TABLE3["delta_L_mm"],
    out_of_frame: str = "resample",
    margin_px: float | None = None,
    max_attempts: int = 1000,
) -> tuple[CameraPoseSource, CrankLengthSource, CentroidSource]:
    """The camera-pose, crank-length and centroid sources of :class:`MeasurementUncertainty`
    for its keyword arguments: one set per linkage (the vector env builds N of them)."""
    pose = CameraPoseSource(
        dict(dXc=dXc, dYc=dYc, dZc=dZc, droll=droll, dXt=dXt, dZt=dZt),
        out_of_frame=out_of_frame, margin_px=margin_px, max_attempts=max_attempts,
    )  # fmt: skip
    return pose, CrankLengthSource(delta_L_mm), CentroidSource(centroid)


class MotionLawFollower(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Runs a crank-speed law as speed actions: the incoming action is ignored.

    At reset the crank starts at ``law.speed(t0)`` (override with ``options["crank_speed"]``);
    each ``step(action)`` discards ``action`` (pass anything, e.g. ``None``) and commands
    ``law.speed(t0 + (k + 1) / frame_rate)`` through ``action_for_speed``, so that frame
    ``k + 1`` ends at the law's speed. ``t0`` is ``time_offset`` or
    ``reset(options={"time_offset": t0})`` (for running a long law as several episodes).
    ``info["law_time"]`` [s] and ``info["commanded_speed"]`` [rad/s] are added.

    The env's crank speed ramps linearly between commands over each frame, so the motion is
    the law sampled at the frame instants and interpolated linearly in between.

    Raises:
        ValueError: if the env is not speed-controlled, or the law's speed range leaves the
            env's ``[min_crank_speed, max_crank_speed]`` (actions are clipped to [-1, 1]).
    """

    def __init__(
        self,
        env: gym.Env,
        law: MotionLaw | Any,
        *,
        time_offset: float = 0.0,
        check_horizon_s: float = 3600.0,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, law=law, time_offset=time_offset, check_horizon_s=check_horizon_s
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if getattr(base, "control", None) != "speed" or not hasattr(base, "action_for_speed"):
            raise ValueError(
                f"MotionLawFollower needs a speed-controlled FourBarVisionEnv "
                f"(control='speed'), got control={getattr(base, 'control', None)!r}"
            )
        if not math.isfinite(time_offset):
            raise ValueError(f"time_offset={time_offset!r} s must be finite")
        self.law = as_law(law)
        self.time_offset = float(time_offset)
        lo, hi = law_speed_bounds(self.law, self.time_offset, check_horizon_s, base.frame_rate)
        vmin, vmax = base.min_crank_speed, base.max_crank_speed
        tol = 1e-9 * max(1.0, abs(vmin), abs(vmax))
        if lo < vmin - tol or hi > vmax + tol:
            raise ValueError(
                f"the law's crank speed spans [{lo:.6g}, {hi:.6g}] rad/s, outside the env's "
                f"speed-command range [{vmin:.6g}, {vmax:.6g}] rad/s (actions are clipped to "
                "[-1, 1]); build the env with min_crank_speed/max_crank_speed covering the law"
            )
        self._t0 = self.time_offset
        self._k = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        t0 = float(options.pop("time_offset", self.time_offset))
        if not math.isfinite(t0):
            raise ValueError(f"time_offset={t0!r} s must be finite")
        options.setdefault("crank_speed", float(self.law.speed(t0)))
        self._t0, self._k = t0, 0
        obs, info = self.env.reset(seed=seed, options=options)
        info["law_time"] = t0
        info["commanded_speed"] = options["crank_speed"]
        return obs, info

    def step(self, action: Any = None):
        base = self.env.unwrapped
        t = self._t0 + (self._k + 1) / base.frame_rate
        speed = float(self.law.speed(t))
        obs, reward, terminated, truncated, info = self.env.step(base.action_for_speed(speed))
        self._k += 1
        info["law_time"] = t
        info["commanded_speed"] = speed
        return obs, reward, terminated, truncated, info

    def step_many(self, n_steps: int, **kwargs: Any):
        """The next ``n_steps`` steps of the law at once, through ``step_many`` of the env
        below (equal to n :meth:`step` calls; ``kwargs`` go to it); ``info["law_time"]`` and
        ``info["commanded_speed"]`` are (n,) arrays."""
        if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer) or n_steps < 0:
            raise ValueError(f"n_steps={n_steps!r} must be a non-negative integer")
        base = self.env.unwrapped
        t = self._t0 + (self._k + 1 + np.arange(int(n_steps))) / base.frame_rate
        speed = np.asarray(self.law.speed(t), dtype=float)
        obs, reward, terminated, truncated, info = self.env.step_many(
            base.action_for_speed(speed), **kwargs
        )
        self._k += int(n_steps)
        info["law_time"] = t
        info["commanded_speed"] = speed
        return obs, reward, terminated, truncated, info

    def commanded_speeds(self, n_steps: int, *, time_offset: float | None = None) -> np.ndarray:
        """The crank speeds [rad/s] that frames 1..n of an episode from ``time_offset`` end at:
        the law through the env's own action mapping (float32 actions, clipping)."""
        base = self.env.unwrapped
        t0 = self.time_offset if time_offset is None else float(time_offset)
        t = t0 + np.arange(1, int(n_steps) + 1) / base.frame_rate
        return base.command_for_action(base.action_for_speed(np.asarray(self.law.speed(t)))[:, 0])
