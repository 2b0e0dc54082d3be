"""``FourBarVision-v0``: a four-bar linkage watched by a camera, with its true ground reactions.

The data flow of one step (see ``docs/architecture.md``)::

    action -> crank drive -> pymunk four-bar -> reactions, crank state          -> info
                                     |
                                     v
       joint positions (m) -> world (mm) -> camera -> pixels -> [render -> HSV tracker]
                                                                   |
                     centroid offsets (uncertainty wrappers) ->    v
                                        px -> mm calibration (crank length) -> observation
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces, utils

from vsensor_env.machine import CAMERA_DEFAULTS, DRIVE_DEFAULTS, as_machine
from vsensor_env.measurement.chain import (
    NO_PIVOT,
    calibrate_mm_per_px,
    measure,
    stack_components,
    stack_px,
    unstack_px,
)
from vsensor_env.physics.analytic import DEFAULT_TORQUE_SUBSTEPS, AnalyticSimulation, BatchState
from vsensor_env.physics.joints import moving_joints
from vsensor_env.physics.linkage import Linkage, as_linkage
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S, MotionLaw, as_law
from vsensor_env.physics.simulation import (
    CONTROLS,
    DEFAULT_ITERATIONS,
    DEFAULT_SUBSTEPS,
    FrameState,
    PhysicsHealth,
    PymunkCrankSimulation,
    pymunk_simulation,
    torque_substeps,
)
from vsensor_env.vision.camera import (
    CAMERA_MODELS,
    STANDARD_POSE,
    CameraPose,
    make_camera,
    mechanism_to_world,
)

__all__ = [
    "CAMERA_CONFIG_KEYS",
    "LOST_MARKER_POLICIES",
    "OBS_MODES",
    "PHYSICS",
    "PLANT_DEFAULTS",
    "FourBarVisionEnv",
    "plant_arguments",
]

OBS_MODES = ("points", "pixels", "dict")
LOST_MARKER_POLICIES = ("nan", "hold")
#: Physics backends: the pymunk multibody model (default) or the closed form (fast path).
PHYSICS = ("pymunk", "analytic")


def _as_pose(pose: CameraPose | dict[str, float] | None) -> CameraPose:
    if pose is None:
        return STANDARD_POSE
    if isinstance(pose, CameraPose):
        return pose
    if isinstance(pose, dict):
        allowed = set(STANDARD_POSE.to_dict())
        unknown = set(pose) - allowed
        if unknown:
            raise ValueError(
                f"camera_pose has unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}"
            )
        return CameraPose(**{**STANDARD_POSE.to_dict(), **pose})
    raise ValueError(f"camera_pose={pose!r} must be a CameraPose, a dict or None")


def _reach_mm(mechanism: Any) -> float:
    """A bound [mm] on the measured points of ``mechanism``: four times its ``reach()`` where
    it has one, else four times its extent."""
    reach = getattr(mechanism, "reach", None)
    if reach is not None:
        return 4000.0 * reach()
    x0, y0, x1, y1 = mechanism.swept_bounds()
    return 4000.0 * max(x1 - x0, y1 - y0)


#: ``camera_config`` key -> the env argument it stands for (grouped as Gymnasium MuJoCo's
#: ``default_camera_config``).
CAMERA_CONFIG_KEYS = {
    "model": "camera_model",
    "pose": "camera_pose",
    "width": "width",
    "height": "height",
    "afov_deg": "afov_deg",
    "focal_length_px": "focal_length_px",
    "principal_px": "principal_px",
    "distortion": "distortion",
}
#: The plant arguments when neither they nor a machine are given: the default machine's.
PLANT_DEFAULTS: dict[str, Any] = {
    "mechanism": None,
    "frame_rate": CAMERA_DEFAULTS["frame_rate"],
    "width": CAMERA_DEFAULTS["width"],
    "height": CAMERA_DEFAULTS["height"],
    "camera_pose": None,
    "camera_model": CAMERA_DEFAULTS["model"],
    "focal_length_px": None,
    "afov_deg": CAMERA_DEFAULTS["afov_deg"],
    "principal_px": None,
    "distortion": None,
    "marker_colors": None,
    "min_crank_speed": DRIVE_DEFAULTS["min_crank_speed_rev_s"] * REV_PER_S,
    "max_crank_speed": DRIVE_DEFAULTS["max_crank_speed_rev_s"] * REV_PER_S,
}


def plant_arguments(
    machine: Any, camera_config: Mapping[str, Any] | None = None, **given: Any
) -> dict[str, Any]:
    """The plant arguments of the env (:data:`PLANT_DEFAULTS`' keys): the machine's when one is
    given (a :class:`~vsensor_env.machine.Machine`, a machine file or its dict), else ``given``
    and ``camera_config`` over the defaults. None means "not given".

    Raises:
        ValueError: an argument given together with a machine (the machine file says it),
            one given both flat and in ``camera_config``, or an unknown ``camera_config`` key.
    """
    given = {k: v for k, v in given.items() if v is not None}
    if camera_config is not None:
        if not isinstance(camera_config, Mapping):
            raise ValueError(f"camera_config={camera_config!r} must be a dict or None")
        for key, value in camera_config.items():
            arg = CAMERA_CONFIG_KEYS.get(key)
            if arg is None:
                allowed = ", ".join(CAMERA_CONFIG_KEYS)
                raise ValueError(f"camera_config has unknown key {key!r}; allowed: {allowed}")
            if arg in given:
                raise ValueError(f"camera_config[{key!r}] and {arg}= are both given; pass one")
            if value is not None:
                given[arg] = value
    if machine is None:
        return {**PLANT_DEFAULTS, **given}
    m = as_machine(machine)
    if given:  # the machine file sets these; an argument may not contradict it
        first = next(iter(given))
        raise ValueError(
            f"the machine {m.source!r} sets {', '.join(given)}; do not also pass "
            f"{first}={given[first]!r} (edit the machine file instead)"
        )
    return {**m.env_kwargs(), "mechanism": m.mechanism}


#: The most RK4 steps per frame the analytic torque mode picks by itself; a torque that needs
#: more is refused (pass ``substeps`` to insist).
_MAX_AUTO_RK4_SUBSTEPS = 64


def _check_choices(
    obs_mode: str,
    control: str,
    render_mode: str | None,
    render_modes: list[str],
    plant: Mapping[str, Any],
    physics: str,
    lost_marker: str,
) -> None:
    """Refuse an observation mode, control, render mode, camera lens, physics backend or
    lost-marker policy that the env does not have."""
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode={obs_mode!r} must be one of {OBS_MODES}")
    if control not in CONTROLS:
        raise ValueError(f"control={control!r} must be one of {CONTROLS}")
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f"render_mode={render_mode!r} must be None or one of {render_modes}")
    _check_lens(plant)
    if physics not in PHYSICS:
        raise ValueError(f"physics={physics!r} must be one of {PHYSICS}")
    if lost_marker not in LOST_MARKER_POLICIES:
        raise ValueError(f"lost_marker={lost_marker!r} must be one of {LOST_MARKER_POLICIES}")


def _check_lens(plant: Mapping[str, Any]) -> None:
    """Refuse an unknown camera model, a focal length [px] that is not positive, or a pinhole
    lens argument (focal length, principal point, distortion) on another model."""
    camera_model, focal_length_px = plant["camera_model"], plant["focal_length_px"]
    if camera_model not in CAMERA_MODELS:
        raise ValueError(f"camera_model={camera_model!r} must be one of {CAMERA_MODELS}")
    if focal_length_px is not None:
        if camera_model != "pinhole":
            raise ValueError(f"focal_length_px={focal_length_px!r} needs camera_model='pinhole'")
        if not (math.isfinite(focal_length_px) and focal_length_px > 0):
            raise ValueError(f"focal_length_px={focal_length_px!r} px must be positive")
    for name in ("principal_px", "distortion"):
        value = plant[name]
        if value is not None and camera_model != "pinhole":
            raise ValueError(f"{name}={value!r} needs camera_model='pinhole'")


def _check_magnitudes(
    plant: Mapping[str, Any],
    max_torque: float,
    initial_crank_speed: float,
    reaction_penalty: float,
) -> None:
    """Refuse an image size [px], frame rate [Hz], torque [N m], crank speed [rad/s] or reaction
    weight out of its range."""
    for name in ("width", "height"):
        value = plant[name]
        if int(value) != value or value < 16:
            raise ValueError(f"{name}={value!r} px must be an integer >= 16")
    for name, value in (("frame_rate", plant["frame_rate"]), ("max_torque", max_torque)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}={value!r} must be positive and finite")
    low, high = plant["min_crank_speed"], plant["max_crank_speed"]
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"need finite min_crank_speed < max_crank_speed, got {low}, {high} rad/s")
    if not math.isfinite(initial_crank_speed):
        raise ValueError(f"initial_crank_speed={initial_crank_speed!r} must be finite")
    if not (math.isfinite(reaction_penalty) and reaction_penalty >= 0):
        raise ValueError(f"reaction_penalty={reaction_penalty!r} must be >= 0")


def _exposure_in_force(exposure_s: float, imaging: Any, frame_rate: float) -> float:
    """The exposure [s] of rendered frames: the argument's or the imaging's (they may not
    disagree), within one frame period."""
    if imaging is not None and imaging.exposure_s > 0:
        if exposure_s not in (0.0, imaging.exposure_s):
            raise ValueError(
                f"exposure_s={exposure_s!r} s and imaging exposure_s="
                f"{imaging.exposure_s!r} s disagree; give one of them"
            )
        exposure_s = imaging.exposure_s
    if not (math.isfinite(exposure_s) and 0.0 <= exposure_s <= 1.0 / frame_rate):
        raise ValueError(
            f"exposure_s={exposure_s!r} s must lie in [0, 1 / frame_rate = {1.0 / frame_rate:.6g}]"
        )
    return exposure_s


def _simulation(
    mechanism: Linkage,
    frame_rate: float,
    control: str,
    max_torque: float,
    *,
    physics: str,
    substeps: int | None,
    iterations: int,
) -> AnalyticSimulation | PymunkCrankSimulation:
    """The multibody model stepped once per camera frame [Hz]: the closed form, or pymunk's."""
    if physics == "analytic":
        if control == "torque" and substeps is None:  # enough RK4 steps for max_torque
            need = torque_substeps(mechanism, frame_rate, max_torque)
            substeps = min(max(DEFAULT_TORQUE_SUBSTEPS, need), _MAX_AUTO_RK4_SUBSTEPS)
        return AnalyticSimulation(
            mechanism, frame_rate=frame_rate, substeps=substeps, control=control
        )
    return pymunk_simulation(
        mechanism,
        frame_rate=frame_rate,
        substeps=DEFAULT_SUBSTEPS if substeps is None else substeps,
        iterations=iterations,
        control=control,
    )


def _observation_space(obs_mode: str, mechanism: Any, width: int, height: int) -> spaces.Space:
    """The observations' space: points within the linkage's reach [mm], frames of width x
    height [px], or both."""
    reach_mm = _reach_mm(mechanism)
    points_space = spaces.Box(-reach_mm, reach_mm, shape=(4,), dtype=np.float32)
    if obs_mode == "points":  # no frame-sized bound arrays (8 MB each) in points mode
        return points_space
    pixels_space = spaces.Box(0, 255, shape=(height, width, 3), dtype=np.uint8)
    if obs_mode == "pixels":
        return pixels_space
    return spaces.Dict({"points": points_space, "pixels": pixels_space})


class FourBarVisionEnv(gym.Env, utils.EzPickle):
    r"""A crank-driven four-bar linkage seen by a camera; the task is to know its ground forces.

    ## Description
    A pymunk model of a planar four-bar linkage
    (:class:`~vsensor_env.physics.mechanism.FourBarMechanism`)
    whose crank is driven by a speed command (as the paper imposes a motion law) or by a motor
    torque. An analytic orthographic camera (the paper's Table 1 pose) watches it; markers at
    the crank pivot P0, the crank-coupler joint P1 and the coupler-rocker joint P2 are located in
    pixels, calibrated to millimetres with the known crank length, and expressed relative to P0.
    ``info["reactions"]`` holds the true ground reactions, the quantity a virtual sensor
    estimates from the observations.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``.

    * ``control="speed"`` (default): a crank-speed command. ``a`` maps linearly onto
      ``[min_crank_speed, max_crank_speed]`` rad/s (default 0 to 4 rev/s); the crank speed ramps
      linearly from its current value to the command over the frame.
    * ``control="torque"``: a motor torque ``a * max_torque`` N m on the crank.

    Out-of-range actions act exactly like the clipped action; NaN or infinite actions raise
    ``ValueError``.

    ## Observation Space
    * ``obs_mode="points"`` (default): ``Box(float32, (4,))`` ``[x1, y1, x2, y2]``, the measured P1
      and P2 relative to the measured P0 in mm (x right, y up in the image), the paper's per-frame
      model input. Computed from the analytic projection without rendering (the fast path).
    * ``obs_mode="pixels"``: the rendered ``uint8`` frame ``(height, width, 3)``; the tracked
      points are in ``info["points"]``. With ``imaging`` the frames are real footage and are
      tracked as ``vsensor track`` tracks a video
      (:func:`~vsensor_env.vision.camera_tracking.camera_tracker`: the footage tracker, with
      a colour model learnt from the frames, search gated by the linkage and a per-marker
      confidence); an ideal render (no ``imaging``) is tracked by the plain HSV tracker
      (:class:`~vsensor_env.vision.tracking.MarkerTracker`, exact on a flat background).
    * ``obs_mode="dict"``: ``{"points": ..., "pixels": ...}``.

    A marker outside the frame (or not found by the tracker) is flagged in ``info["visible"]``;
    with ``lost_marker="nan"`` (default) the affected coordinates are NaN, with ``"hold"`` they
    keep their last measured value. P0 is a fixed pivot: while it is lost, P1 and P2 are
    referenced to the mean of its measured positions (not NaN). A NaN observation lies outside
    ``observation_space`` (a Box holds no NaN: ``observation_space.contains(obs)`` is False for
    it, on purpose: a lost marker is not a measurement); give a policy ``lost_marker="hold"`` or
    check ``visible``.

    ## Rewards
    Speed tracking, a simple default for control experiments:
    ``reward = -((crank_speed - target_speed(t)) / speed_scale)^2
    - reaction_penalty * sum(reactions^2) / reaction_scale^2`` with ``speed_scale`` = 1 rev/s
    and ``reaction_scale`` = 10 N. ``target_speed`` defaults to a constant 2 rev/s and
    ``reaction_penalty`` to 0.

    ## Physics
    ``physics="pymunk"`` (default) steps a pymunk multibody model
    (:class:`~vsensor_env.physics.simulation.FourBarSimulation`): an independent check of the
    closed-form dynamics that the sensors rely on. ``physics="analytic"`` uses
    :class:`~vsensor_env.physics.analytic.AnalyticSimulation`: in speed control the exact
    kinematic crank with closed-form reactions (within 0.006 % RMS of pymunk's), in torque
    control RK4 on the crank's equation of motion (pymunk converges to it as its substep
    shrinks). It is the backend of the vector env (:mod:`vsensor_env.envs.vector`), whose env
    ``i`` equals this env with ``physics="analytic"`` and the same seed, and it lets
    :meth:`step_many` compute the physics of all frames at once in speed control. It is not
    the fast choice for ONE env stepped frame by frame: a batch of one pays numpy's per-call
    overhead, about 2.6x pymunk's time per step (690 against 260 us on this project's 2-core
    machine); its speed is in batches (the vector env,
    :meth:`step_many`, ``datasets.generate(..., physics="analytic")``).

    ## Starting State
    The crank angle is uniform in [0, 2 pi) (from the env's seeded generator), the crank speed
    is ``initial_crank_speed`` and its acceleration zero; the coupler and rocker start with the
    consistent velocities. ``reset(options={"crank_angle": ..., "crank_speed": ...})`` overrides
    both. The physics is rebuilt on every reset.

    ## Episode End
    The episode never terminates; ``gym.make`` truncates it after ``max_episode_steps`` (1800
    frames = 30 s at 60 fps).

    ## Arguments
    ``gym.make("FourBarVision-v0", **kwargs)`` accepts:

    | argument | default | meaning |
    |---|---|---|
    | ``mechanism`` | default linkage | a ``FourBarMechanism`` or its ``to_dict()`` |
    | ``obs_mode`` | ``"points"`` | ``"points"``, ``"pixels"`` or ``"dict"`` |
    | ``control`` | ``"speed"`` | ``"speed"`` or ``"torque"`` |
    | ``render_mode`` | ``None`` | ``"rgb_array"`` |
    | ``frame_rate`` | 60 | camera frames per second [Hz], one step per frame |
    | ``width``, ``height`` | 2240, 1200 | image resolution [px] (the AFOV stays 28 deg) |
    | ``camera_pose`` | Table 1 | :class:`~vsensor_env.vision.camera.CameraPose` or dict (mm, deg) |
    | ``camera_model`` | ``"orthographic"`` | the paper's camera, or ``"pinhole"`` (perspective) |
    | ``focal_length_px`` | ``None`` | pinhole focal length [px]; default from the 28 deg AFOV |
    | ``afov_deg`` | 28 | horizontal field of view [deg] (pinhole: when no focal length) |
    | ``principal_px`` | ``None`` | pinhole principal point (u, v) [px]; default image centre |
    | ``distortion`` | ``None`` | pinhole lens ``(k1, k2, p1, p2, k3)`` (OpenCV's model) |
    | ``marker_colors`` | red, green, blue | P0, P1, P2 marker colours (names or RGB) |
    | ``machine`` | ``None`` | the plant: a ``Machine``, a machine file or its dict (``vsensor |
    | | | init``): sets the mechanism, camera, frame rate, crank-speed range and marker colours |
    | ``camera_config`` | ``None`` | the camera arguments grouped (as MuJoCo's |
    | | | ``default_camera_config``): ``model``, ``pose``, ``width``, ``height``, ``afov_deg``, |
    | | | ``focal_length_px``, ``principal_px``, ``distortion`` (``Machine.camera_config``) |
    | ``min_crank_speed``, ``max_crank_speed`` | 0, 8 pi | speed-command range [rad/s] |
    | ``max_torque`` | 3.0 | torque for ``a = 1`` [N m] |
    | ``initial_crank_speed`` | 4 pi | crank speed at reset [rad/s] |
    | ``target_speed`` | 4 pi | reward target: rad/s, a callable or a ``MotionLaw`` |
    | ``reaction_penalty`` | 0.0 | weight of the reaction term of the reward |
    | ``lost_marker`` | ``"nan"`` | ``"nan"`` or ``"hold"`` for markers that are not seen |
    | ``physics`` | ``"pymunk"`` | ``"pymunk"`` or ``"analytic"`` (see Physics) |
    | ``substeps`` | ``None`` | pymunk substeps per frame (default 20); analytic: RK4 steps |
    | | | per frame in torque control (default 4, more if ``max_torque`` needs them, <= 64) |
    | ``iterations`` | 10 | pymunk solver iterations (pymunk only) |
    | ``exposure_s`` | 0.0 | exposure [s] of rendered frames (<= 1 / ``frame_rate``): blur |
    | ``pixel_noise`` | 0.0 | Gaussian sensor noise of rendered frames [grey levels, std] |
    | ``imaging`` | None | real-camera effects on rendered frames: an ``Imaging``, a spec |
    | | | string (``"background=coffee,noise=3"``) or a dict (:mod:`~vsensor_env.vision.imaging`), |
    | | | seeded by ``reset(seed=...)`` |

    The plant arguments (``mechanism``, ``frame_rate``, the camera's, ``marker_colors``,
    ``min_crank_speed``, ``max_crank_speed``) default to None, which means the default
    machine's value listed above (:data:`PLANT_DEFAULTS`); with ``machine`` none of them may be
    given (the machine file says them).

    ``exposure_s`` and ``pixel_noise`` act on rendered frames only (``obs_mode`` "pixels" or
    "dict", and ``render()``): the exposure is ``[t - exposure_s, t]``, ending at the frame
    instant, and the frame is the average over it (:mod:`vsensor_env.vision.render`); the
    crank angle at the sub-frame instants follows from the frame's crank state (exact for the
    speed ramp of speed control, second order in torque control), the joints from the
    closed-form kinematics. The tracked centroid is then the marker's time-averaged position: a
    lag of about half the exposure and a small pull towards the centre of a circular path. The
    noise generator is seeded by ``reset(seed=...)`` (its own stream).

    ## Info
    ``reactions`` (4,) [F_xA, F_yA, F_xB, F_yB] N (ground on mechanism); ``crank``:
    ``{"angle" [rad, unwrapped], "speed" [rad/s], "acceleration" [rad/s^2]}`` at the same instant;
    ``motor_torque`` [N m]; ``time`` [s]; ``points_px`` (3, 2) true pixel positions of P0, P1, P2;
    ``points`` (4,) measured [x1, y1, x2, y2] mm; ``visible`` (3,) bool; ``confidence`` (3,)
    in [0, 1] (pixels and dict modes only: the tracker's confidence in each marker, 0 where it
    is lost; what ``confidence=`` of the kalman, kalman-smoother and structured sensors takes);
    ``camera`` (the pose in force: Xc, Yc, Zc, roll, Xt, Yt, Zt in mm and deg); ``mm_per_px``
    (the calibration); ``loop_closure_error`` [m]; ``physics_ok`` (False once that error passes
    1 % of the crank length: the frame is not physical; a ``PhysicsWarning`` says so once).

    ## Version History
    * v0: initial version (orthographic camera of the paper; optional pinhole camera).
      Observation change (issue 22): P0 is a fixed pivot, so while it is hidden (a dropout, a
      tracker that lost it) the points are referenced to the mean of its measured positions
      instead of being NaN; ``info["visible"]`` and ``info["measured_px"]`` still report it
      lost. Runs without a lost P0 are unchanged, bit for bit.
      Observation change (issue 21): in pixels and dict modes with ``imaging``, the frames are
      tracked by ``vsensor track``'s footage tracker instead of the plain HSV tracker (which
      lost P0 on a real-photo background and took a marker-coloured object for a marker);
      ``info["confidence"]`` is new in those modes. Without ``imaging`` the observations are
      unchanged, bit for bit.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        *,
        machine: Any = None,
        mechanism: Linkage | dict[str, Any] | None = None,
        obs_mode: str = "points",
        control: str = "speed",
        render_mode: str | None = None,
        frame_rate: float | None = None,
        width: int | None = None,
        height: int | None = None,
        camera_pose: CameraPose | dict[str, float] | None = None,
        camera_model: str | None = None,
        focal_length_px: float | None = None,
        min_crank_speed: float | None = None,
        max_crank_speed: float | None = None,
        max_torque: float = 3.0,
        initial_crank_speed: float = 2.0 * REV_PER_S,
        target_speed: float | MotionLaw | Any = 2.0 * REV_PER_S,
        reaction_penalty: float = 0.0,
        lost_marker: str = "nan",
        physics: str = "pymunk",
        substeps: int | None = None,
        iterations: int = DEFAULT_ITERATIONS,
        exposure_s: float = 0.0,
        pixel_noise: float = 0.0,
        afov_deg: float | None = None,
        principal_px: tuple[float, float] | None = None,
        distortion: Any = None,
        marker_colors: Any = None,
        camera_config: Mapping[str, Any] | None = None,
        imaging: Any = None,
    ) -> None:
        # The arguments as given, before any is resolved: EzPickle rebuilds the env from them.
        # Taken first, while the parameters are the only locals.
        arguments = dict(locals())
        del arguments["self"]
        given = {k: arguments.pop(k) for k in PLANT_DEFAULTS}  # the plant's, named once
        utils.EzPickle.__init__(self, **arguments, **given)
        plant = plant_arguments(machine, camera_config, **given)
        mech = plant["mechanism"]
        self.mechanism = self._default_mechanism() if mech is None else as_linkage(mech)
        modes = self.metadata["render_modes"]
        _check_choices(obs_mode, control, render_mode, modes, plant, physics, lost_marker)
        _check_magnitudes(plant, max_torque, initial_crank_speed, reaction_penalty)
        self._set_frame_effects(imaging, exposure_s, pixel_noise, plant["frame_rate"])
        self.obs_mode, self.control, self.render_mode = obs_mode, control, render_mode
        self.lost_marker = lost_marker
        self._set_frame_rate(plant["frame_rate"])
        self._set_drive(plant, max_torque, initial_crank_speed, target_speed, reaction_penalty)
        self._set_camera_intrinsics(plant)
        self._set_simulation(physics, substeps, iterations)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = _observation_space(
            obs_mode, self.mechanism, self.width, self.height
        )
        self._init_measurement()
        self.set_camera_pose(_as_pose(plant["camera_pose"]))

    # ------------------------------------------------------------------ construction
    def _set_frame_effects(
        self, imaging: Any, exposure_s: float, pixel_noise: float, frame_rate: float
    ) -> None:
        """The rendered frames' real-camera effects, exposure [s] and sensor noise [grey
        levels]; their generators are seeded by the first reset."""
        from vsensor_env.vision.imaging import as_imaging

        self.imaging = as_imaging(imaging)
        exposure_s = _exposure_in_force(exposure_s, self.imaging, frame_rate)
        if not (math.isfinite(pixel_noise) and 0.0 <= pixel_noise <= 64.0):
            raise ValueError(f"pixel_noise={pixel_noise!r} grey levels must lie in [0, 64]")
        self.exposure_s = float(exposure_s)
        self.pixel_noise = float(pixel_noise)
        self._noise_rng: np.random.Generator | None = None
        self._imaging_seed: int | None = None
        self._imaging_model = None

    def _set_frame_rate(self, frame_rate: float) -> None:
        """One step per camera frame: the frame rate [Hz], the step dt [s] and the render fps."""
        self.frame_rate = float(frame_rate)
        self.dt = 1.0 / self.frame_rate
        self.metadata = {**type(self).metadata, "render_fps": int(round(self.frame_rate))}

    def _set_drive(
        self,
        plant: Mapping[str, Any],
        max_torque: float,
        initial_crank_speed: float,
        target_speed: Any,
        reaction_penalty: float,
    ) -> None:
        """The crank drive's range [rad/s, N m] and start speed, and the reward's target speed
        and reaction weight."""
        self.min_crank_speed = float(plant["min_crank_speed"])
        self.max_crank_speed = float(plant["max_crank_speed"])
        self.max_torque = float(max_torque)
        self.initial_crank_speed = float(initial_crank_speed)
        self.target_speed = as_law(target_speed)
        self.reaction_penalty = float(reaction_penalty)

    def _set_camera_intrinsics(self, plant: Mapping[str, Any]) -> None:
        """The camera's image size [px], model and lens, and the marker colours it sees."""
        self.width, self.height = int(plant["width"]), int(plant["height"])
        self.camera_model = plant["camera_model"]
        self.focal_length_px = plant["focal_length_px"]
        self.afov_deg = float(plant["afov_deg"])
        principal_px = plant["principal_px"]
        self.principal_px = None if principal_px is None else tuple(principal_px)
        self.distortion = plant["distortion"]
        self.marker_colors = None
        if plant["marker_colors"] is not None:
            from vsensor_env.vision.markers import marker_rgb

            self.marker_colors = marker_rgb(plant["marker_colors"])

    def _set_simulation(self, physics: str, substeps: int | None, iterations: int) -> None:
        """The multibody model stepped once per frame, refused if its substep cannot resolve
        the drive; and the watch on its loop closure."""
        self.physics = physics
        self.simulation = _simulation(
            self.mechanism, self.frame_rate, self.control, self.max_torque,
            physics=physics, substeps=substeps, iterations=iterations,
        )  # fmt: skip
        # The fastest crank this env can drive must be one the substep resolves (at once, not
        # as NaN observations later); the analytic backend's speed mode has no limit.
        if self.control == "speed":
            for name in ("min_crank_speed", "max_crank_speed"):
                self.simulation.check_speed(getattr(self, name), what=name)
        else:
            self.simulation.check_torque(self.max_torque)
        self.simulation.check_speed(self.initial_crank_speed, what="initial_crank_speed")
        # info["physics_ok"] watches what happens at run time.
        self._health = PhysicsHealth(self.mechanism)

    def _init_measurement(self) -> None:
        """The measurement chain before the first reset: the true crank length assumed, no
        offsets or lost markers set, no frame, renderer, tracker or state yet."""
        self._lost: np.ndarray | None = None
        self._assumed_crank_length = self.mechanism.crank_length
        self._centroid_offsets: np.ndarray | None = None
        self._renderer = None
        self._tracker = None
        self._frame: np.ndarray | None = None
        self._last_points = np.full(4, np.nan)
        self._pivot_px = NO_PIVOT  # P0's measured positions so far (the chain's hold_pivot)
        self._state: FrameState | None = None

    @staticmethod
    def _default_mechanism() -> Any:
        """The linkage when none is given (the env id's own mechanism)."""
        return FourBarMechanism()

    # ------------------------------------------------------------------ public helpers
    @property
    def reaction_names(self) -> tuple[str, ...]:
        """Names of ``info["reactions"]``'s entries, in order (the mechanism's)."""
        return self.mechanism.reaction_names

    def mechanism_to_world(self, points_m) -> np.ndarray:
        """(n, 2) mechanism-plane points [m] -> (n, 3) world points [mm] (X = x, Z = y)."""
        return mechanism_to_world(points_m, self.mechanism)

    @property
    def camera(self):
        """The camera in force, with ``project(points_world_mm) -> (n, 2)`` px."""
        return self._camera

    @property
    def camera_pose(self) -> CameraPose:
        return self._camera.pose

    @property
    def mm_per_px(self) -> float:
        """Scale of the px -> mm calibration (from the assumed crank length)."""
        if self._mm_per_px is None:  # computed once per camera pose and length
            self._mm_per_px = calibrate_mm_per_px(
                self._projection, self.mechanism, self._assumed_crank_length
            )
        return self._mm_per_px

    def set_camera_pose(self, pose: CameraPose | dict[str, float]) -> None:
        """Move the camera; the px -> mm calibration is redone at once.

        Used by :class:`~vsensor_env.envs.wrappers.CameraPoseUncertainty` before each reset.
        """
        # Same intrinsics at every pose; a pinhole focal length, if given, overrides the AFOV.
        self._camera = make_camera(
            self.camera_model, _as_pose(pose), width=self.width, height=self.height,
            afov_deg=self.afov_deg, focal_px=self.focal_length_px,
            principal_px=self.principal_px, distortion=self.distortion,
        )  # fmt: skip
        self._projection = self._camera.plane_projection(self.mechanism)
        # Measured centroids are undistorted before px -> mm (None: an ideal lens).
        self._undistort = None if self._projection.lens is None else self._projection.undistort
        self._pose_dict = self._camera.pose.to_dict()
        # Marker sizes in px follow the camera's scale: rebuild the renderer and tracker.
        self._renderer = None
        self._tracker = None
        self._calibrate()

    def set_calibration_length(self, crank_length_m: float) -> None:
        """The crank length [m] that the px -> mm calibration assumes (true length + error)."""
        value = float(crank_length_m)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"crank_length_m={crank_length_m!r} must be positive and finite")
        self._assumed_crank_length = value
        self._calibrate()

    def set_centroid_offsets(self, offsets_px) -> None:
        """Pixel offsets added to the detected P0, P1, P2 of the next observation(s) only.

        ``(3, 2)`` for the next observation, or ``(n, 3, 2)`` for the next ``n`` of a
        :meth:`step_many` call (rows P0, P1, P2; columns du, dv). This is where
        :class:`~vsensor_env.envs.wrappers.CentroidNoise` injects detection noise, before the
        px -> mm conversion, in every observation mode.
        """
        arr = np.asarray(offsets_px, dtype=float)
        if arr.shape[-2:] != (3, 2) or arr.ndim not in (2, 3) or not np.all(np.isfinite(arr)):
            raise ValueError(
                "centroid offsets must be a finite (3, 2) or (n, 3, 2) array of px, got shape "
                f"{arr.shape}"
            )
        self._centroid_offsets = arr

    def set_lost_markers(self, lost: Any) -> None:
        """Markers to report lost (as if the tracker missed them) in the next observation(s)
        only: ``(3,)`` bool for P0, P1, P2, or ``(n, 3)`` for the next ``n`` of a
        :meth:`step_many` call. :class:`~vsensor_env.envs.wrappers.MarkerDropout` uses it."""
        arr = np.asarray(lost)
        if arr.dtype != bool or arr.shape[-1:] != (3,) or arr.ndim not in (1, 2):
            raise ValueError(
                f"lost markers must be a (3,) or (n, 3) bool array, got {arr.dtype} {arr.shape}"
            )
        self._lost = arr

    def action_for_speed(self, crank_speed: Any) -> np.ndarray:
        """The float32 speed-control action(s) that command ``crank_speed`` [rad/s] (may exceed
        [-1, 1]): shape (1,) for a number, ``(n, 1)`` for n speeds."""
        span = self.max_crank_speed - self.min_crank_speed
        speed = np.asarray(crank_speed, dtype=float)
        action = (2.0 * (speed - self.min_crank_speed) / span - 1.0).astype(np.float32)
        return action.reshape(1) if action.ndim == 0 else action.reshape(-1, 1)

    def command_for_action(self, action: Any) -> Any:
        """The crank-speed command [rad/s] (speed control) or motor torque [N m] (torque
        control) that an action in [-1, 1] gives; larger actions act as the clipped ones.
        A float for a float, an array for an array: :meth:`step` and :meth:`step_many` use it."""
        if isinstance(action, float):
            a = min(1.0, max(-1.0, action))
        elif type(action).__module__ == "torch":  # the torch vector env's actions
            a = action.clamp(-1.0, 1.0)
        else:
            a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if self.control == "speed":
            return self.min_crank_speed + (a + 1.0) * 0.5 * (
                self.max_crank_speed - self.min_crank_speed
            )
        return a * self.max_torque

    # ------------------------------------------------------------------ calibration
    def _calibrate(self) -> None:
        # Lazy: a reset that moves the camera and changes the length calibrates once.
        self._mm_per_px = None

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"crank_angle", "crank_speed"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)}; allowed: 'crank_angle', 'crank_speed'"
            )
        angle = options.get("crank_angle")
        if angle is None:
            angle = float(self.np_random.uniform(0.0, 2.0 * np.pi))
        speed = options.get("crank_speed", self.initial_crank_speed)
        if self.pixel_noise > 0 and (seed is not None or self._noise_rng is None):
            from vsensor_env.uncertainty.sources import source_rng

            self._noise_rng = source_rng(seed, "pixel_noise")
            if self._renderer is not None:
                self._renderer.set_noise_rng(self._noise_rng)
        if self.imaging is not None and (seed is not None or self._imaging_seed is None):
            # Like the uncertainty sources: a seeded reset restarts the effects' streams.
            self._imaging_seed = seed if seed is not None else int(self.np_random.integers(2**31))
            self._imaging_model = None  # rebuilt with the renderer, seeded
        self._state = self.simulation.reset(float(angle), float(speed), 0.0)
        self._last_points = np.full(4, np.nan)
        self._pivot_px = NO_PIVOT
        if self._tracker is not None:
            self._tracker.reset()
        obs, info = self._observe(self._state)
        return obs, info

    def step(self, action):
        state = self._advance(action)
        obs, info = self._observe(state)
        return obs, self._reward(state), False, False, info

    def step_many(self, actions: Any, *, observations: bool = True):
        """``n`` steps at once: the same physics calls as ``n`` :meth:`step` calls, and one pass
        of the measurement chain over all ``n`` frames (the fast path of dataset generation).

        Arguments:
            actions: ``(n, 1)`` or ``(n,)`` actions.
            observations: False returns ``obs=None`` and keeps no frame (pixels mode then
                only measures: what dataset generation needs, without n full frames in memory).

        Returns:
            ``(obs, rewards, terminated, truncated, info)`` stacked over the n frames: ``obs``
            (n, ...) as the observation space (points, frames or a dict of both), the rest
            (n,), and ``info`` with the keys of :meth:`step`'s info, each with a leading axis
            of n (``camera`` and ``mm_per_px`` are the episode's). Equal to the n single steps
            (a test checks it).
        """
        acts = np.asarray(actions, dtype=np.float64)
        if acts.ndim == 2 and acts.shape[1] == 1:
            acts = acts[:, 0]
        if acts.ndim != 1:
            raise ValueError(f"actions must have shape (n, 1) or (n,), got {np.shape(actions)}")
        offsets = self._centroid_offsets
        if offsets is not None and offsets.ndim == 3 and offsets.shape[0] != acts.shape[0]:
            raise ValueError(
                f"{offsets.shape[0]} centroid offsets were set for {acts.shape[0]} steps"
            )
        lost = self._lost
        if lost is not None and lost.ndim == 2 and lost.shape[0] != acts.shape[0]:
            raise ValueError(f"{lost.shape[0]} lost-marker rows were set for {acts.shape[0]} steps")
        states = self._advance_many(acts)
        frames, tracked = [], []
        if self.obs_mode != "points":
            for k in range(acts.shape[0]):
                frame, result = self._render_and_track(states.frame_state(k))
                if observations:
                    frames.append(frame.copy())
                tracked.append(result)
        obs, info = self._observe_many(states, frames, tracked)
        if not observations:
            obs = None
        rewards = np.asarray(self._reward(states), dtype=float).reshape(-1)
        done = np.zeros(acts.shape[0], dtype=bool)
        return obs, rewards, done, done.copy(), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._frame is None or self.obs_mode == "points":
            self._frame = self._camera_frame(self._state)
        return self._frame.copy()

    def close(self) -> None:
        self._renderer = None
        self._tracker = None
        self._frame = None

    def __getstate__(self) -> dict[str, Any]:
        # The whole env, mid-episode included: the simulation pickles its pymunk space, so a
        # copy (pickle, deepcopy) resumes exactly where the original is (not EzPickle's
        # constructor arguments, which lose the episode). The renderer is a cache of the
        # background (rebuilt on demand, drawing the same frames).
        return {**self.__dict__, "_renderer": None}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # ------------------------------------------------------------------ internals
    def _advance(self, action: Any) -> FrameState:
        """One frame of physics for one action (the one path of step and step_many)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.size != 1:
            raise ValueError(f"action must have 1 element, got shape {np.shape(action)}")
        value = float(a[0])
        if not math.isfinite(value):
            raise ValueError(f"action={action!r} must be finite; allowed range is [-1, 1]")
        command = self.command_for_action(value)
        if self.control == "speed":
            state = self.simulation.step_speed(command)
        else:
            state = self.simulation.step_torque(command)
        self._state = state
        return state

    def _advance_many(self, acts: np.ndarray) -> BatchState:
        """The frames of ``acts`` (n,): the analytic backend computes all n at once in speed
        control (bit for bit its n single steps), otherwise one :meth:`_advance` per action."""
        batched = getattr(self.simulation, "step_speeds", None)
        if batched is None or self.control != "speed" or acts.size == 0:
            n = len(self.mechanism.reaction_names)
            return BatchState.from_frames([self._advance(a) for a in acts], n_reactions=n)
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not np.all(np.isfinite(acts)):
            bad = acts[~np.isfinite(acts)][0]
            raise ValueError(f"action={bad!r} must be finite; allowed range is [-1, 1]")
        states = batched(self.command_for_action(acts))
        self._state = self.simulation.state
        return states

    def _reward(self, state: FrameState | BatchState, target: Any = None) -> Any:
        """The reward of one frame (a float) or of a :class:`BatchState` (an array): the same
        arithmetic, so the vector env and :meth:`step_many` share it. ``target``: the target
        speed [rad/s] at the state's time when the caller has it (the torch vector env, whose
        state lives on its device); default ``target_speed`` at ``state.time``."""
        reactions = state.reactions
        single = isinstance(reactions, tuple)
        if target is None:
            target = self.target_speed.speed(state.time)
        err = (state.crank_speed - (float(target) if single else target)) / REV_PER_S
        reward = -err * err
        if self.reaction_penalty:
            forces = reactions if single else reactions.T
            squares = forces[0] * forces[0]
            for force in forces[1:]:  # left to right, as the sum was always written
                squares = squares + force * force
            reward -= self.reaction_penalty * squares / 100.0
        return float(reward) if single else reward

    def joint_pixels(self) -> np.ndarray:
        """True pixel positions (4, 2) of P0 (= A), P1, P2 and B now (what the renderer draws)."""
        if self._state is None:
            raise RuntimeError("call reset() before joint_pixels()")
        return self._true_px_all(self._state)

    def _true_px_all(self, state: FrameState) -> np.ndarray:
        """True pixel positions of P0, P1, P2 and B, (4, 2)."""
        u0, v0, u1, v1, u2, v2 = self._projection.joints(*state.p1, *state.p2)
        return np.array([(u0, v0), (u1, v1), (u2, v2), self._projection.pivot_b_px])

    def exposed_joint_pixels(self, offset_s: float = 0.0) -> np.ndarray:
        """What the renderer draws for rows read ``offset_s`` [s] after the frame time (a
        rolling shutter's later rows): the joints (4, 2) px at ``t + offset_s``, or (m, 4, 2)
        over the exposure ending then when ``exposure_s`` > 0 (motion blur)."""
        if self._state is None:
            raise RuntimeError("call reset() before exposed_joint_pixels()")
        return self._frame_px(self._state, float(offset_s))

    def _frame_px(self, state: FrameState, offset_s: float = 0.0) -> np.ndarray:
        """The joints to draw: (4, 2) px at the frame instant (plus ``offset_s``), or (m, 4, 2)
        at m midpoints of the exposure ``[t + offset_s - exposure_s, t + offset_s]``, about
        2 px of marker motion apart."""
        if self.exposure_s <= 0 and offset_s == 0.0:
            return self._true_px_all(state)
        e, w, a = self.exposure_s, state.crank_speed, state.crank_acceleration

        def joints(tau: np.ndarray) -> np.ndarray:
            # tau: seconds before the frame instant. The crank ramps at constant acceleration
            # over the frame: exact in speed control.
            p1, p2 = moving_joints(
                self.mechanism, state.crank_angle - w * tau + 0.5 * a * tau * tau
            )
            u0, v0, u1, v1, u2, v2 = self._projection.joints(p1[:, 0], p1[:, 1], p2[:, 0], p2[:, 1])
            ub, vb = self._projection.pivot_b_px
            out = np.empty((tau.size, 4, 2))
            out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = u0, v0, u1, v1
            out[:, 2, 0], out[:, 2, 1], out[:, 3, 0], out[:, 3, 1] = u2, v2, ub, vb
            return out

        if e <= 0:
            return joints(np.array([-offset_s]))[0]
        ends = joints(np.array([0.0, e]) - offset_s)
        travel = float(np.max(np.hypot(*(ends[1, 1:3] - ends[0, 1:3]).T)))
        m = int(min(32, max(2, math.ceil(travel / 2.0) + 1)))
        return joints(e * (np.arange(m) + 0.5) / m - offset_s)

    def _render_frame(self, px: np.ndarray) -> np.ndarray:
        if self._renderer is None:
            from vsensor_env.vision.render import FrameRenderer

            if self.pixel_noise > 0 and self._noise_rng is None:
                from vsensor_env.uncertainty.sources import source_rng

                self._noise_rng = source_rng(None, "pixel_noise")
            colors = {} if self.marker_colors is None else {"marker_colors": self.marker_colors}
            self._renderer = FrameRenderer(
                self._camera, self.mechanism, read_noise=self.pixel_noise,
                noise_rng=self._noise_rng, **colors,
            )  # fmt: skip
        return self._renderer.render(px)

    def _camera_frame(self, state: FrameState) -> np.ndarray:
        """The frame the camera gives at ``state``: the renderer's (its buffer), or with
        ``imaging`` a new array with the real-camera effects."""
        if self.imaging is None:
            return self._render_frame(self._frame_px(state))
        if self._imaging_model is None or self._renderer is None:
            self._build_imaging()
        return self._imaging_model.render(
            self._renderer, lambda offset: self._frame_px(state, offset), state.time
        )

    def _build_imaging(self) -> None:
        from vsensor_env.vision.imaging import ImagingModel
        from vsensor_env.vision.render import FrameRenderer

        if self._imaging_seed is None:  # rendered before any reset
            self._imaging_seed = int(self.np_random.integers(2**31))
        self._renderer = None
        self._render_frame(self._true_px_all(self._state))  # the plain renderer, for its sizes
        r = self._renderer
        model = ImagingModel(
            self.imaging, width=self.width, height=self.height,
            marker_radius_px=r.marker_radius_px, marker_colors=r.marker_colors,
            seed=self._imaging_seed,
        )  # fmt: skip
        spec = self.imaging
        if spec.background is not None or spec.distractors or spec.bar_in_front is not None:
            from vsensor_env.vision.imaging import marker_paths_px

            swept = marker_paths_px(self._camera, self.mechanism)
            colors = {} if self.marker_colors is None else {"marker_colors": self.marker_colors}
            self._renderer = FrameRenderer(
                self._camera, self.mechanism, read_noise=self.pixel_noise,
                noise_rng=self._noise_rng, background=model.background(swept, r.background_color),
                front_bar=spec.bar_in_front, **colors,
            )  # fmt: skip
        self._imaging_model = model

    def _render_and_track(self, state: FrameState):
        """The rendered frame (the renderer's buffer) and the tracker's result on it."""
        frame = self._camera_frame(state)
        if self._tracker is None:
            self._tracker = self._make_tracker()
        self._frame = frame
        return frame, self._tracker.track(frame)

    def _make_tracker(self) -> Any:
        """The tracker of the rendered frames. With an imaging model the frames are real
        footage, and they get the tracker ``vsensor track`` builds for it
        (:func:`~vsensor_env.vision.camera_tracking.camera_tracker`: the footage tracker,
        its per-marker confidence in ``info["confidence"]``); an ideal render (flat
        background, exact colours) keeps the plain HSV tracker, exact there."""
        if self.imaging is not None:
            from vsensor_env.vision.camera_tracking import (
                FOOTAGE_HUE_TOL_DEG,
                FOOTAGE_MIN_CHROMA,
                camera_tracker,
            )
            from vsensor_env.vision.markers import rgb_hue_deg

            hues = [rgb_hue_deg(c) for c in self._renderer.marker_colors]
            return camera_tracker(
                hues, FOOTAGE_HUE_TOL_DEG, FOOTAGE_MIN_CHROMA, self.mechanism,
                exposure_s=self.exposure_s, frame_rate=self.frame_rate, bgr=False,
            )  # fmt: skip
        from vsensor_env.vision.tracking import DEFAULT_COLORS, MarkerTracker, tracker_colors

        # A distorting lens changes the discs' areas across the frame: learn them instead.
        radius = None if self._camera.lens is not None else self._renderer.marker_radius_px
        colors = tracker_colors(self.marker_colors) if self.marker_colors else DEFAULT_COLORS
        return MarkerTracker(colors=colors, expected_radius_px=radius)

    def _take_found(self, found: Any, n: int | None):
        """The tracker's verdicts (or all True) less the markers set lost for these frames."""
        lost, self._lost = self._lost, None
        if lost is None:
            return found
        if n is None:
            keep = ~lost.reshape(-1, 3)[0]
            base = (True, True, True) if found is None else found
            return tuple(bool(f) and bool(k) for f, k in zip(base, keep))
        keep = ~np.broadcast_to(lost, (n, 3))
        base = (np.ones(n, bool),) * 3 if found is None else found
        return tuple(np.asarray(f, bool) & keep[:, i] for i, f in enumerate(base))

    def _take_offsets(self, n: int | None):
        offsets, self._centroid_offsets = self._centroid_offsets, None
        if offsets is None:
            return None
        if n is None:
            return tuple(float(v) for v in offsets.reshape(-1, 6)[0])
        flat = np.broadcast_to(offsets, (n, 3, 2)).reshape(n, 6)
        return tuple(flat[:, k] for k in range(6))

    def _observe(self, state: FrameState):
        true = self._projection.joints(*state.p1, *state.p2)
        frame, found, source, confidence = None, None, true, None
        if self.obs_mode != "points":
            frame, result = self._render_and_track(state)
            source = tuple(float(v) for v in np.asarray(result.centroids, dtype=float).ravel())
            found = tuple(bool(v) for v in result.visible)
            confidence = np.asarray(result.confidence, dtype=float)
        m = measure(
            source, width=self.width, height=self.height, mm_per_px=self.mm_per_px,
            offsets_px=self._take_offsets(None), found=self._take_found(found, None),
            undistort=self._undistort, pivot_px=self._pivot_px,
        )  # fmt: skip
        self._pivot_px = m.pivot_px
        points = np.array(m.points)
        if self.lost_marker == "hold" and not all(m.visible):
            bad = np.isnan(points)
            points[bad] = self._last_points[bad]
        self._last_points = points
        info = {
            "reactions": np.array(state.reactions),
            "crank": {
                "angle": state.crank_angle,
                "speed": state.crank_speed,
                "acceleration": state.crank_acceleration,
            },
            "motor_torque": state.motor_torque,
            "time": state.time,
            "points_px": np.array(true).reshape(3, 2),
            "points": points,
            "measured_px": np.array(m.measured_px).reshape(3, 2),
            "visible": np.array(m.visible, dtype=bool),
            "camera": dict(self._pose_dict),
            "mm_per_px": self.mm_per_px,
            "loop_closure_error": state.loop_closure_error,
            "physics_ok": self._health.check(state.loop_closure_error, state.time),
        }
        if confidence is not None:  # the tracker's, 0 where the marker is lost
            info["confidence"] = np.where(info["visible"], confidence, 0.0)
        return self._obs(points.astype(np.float32), frame), info

    def _observe_many(self, states: BatchState, frames: list, tracked: list):
        n = states.time.shape[0]
        p1, p2 = states.p1, states.p2
        true = self._projection.joints(p1[:, 0], p1[:, 1], p2[:, 0], p2[:, 1])
        source, found, confidence = true, None, None
        if self.obs_mode != "points":
            centroids = np.array([np.asarray(r.centroids, dtype=float) for r in tracked])
            source = unstack_px(centroids.reshape(n, 3, 2))
            vis = np.array([r.visible for r in tracked], dtype=bool).reshape(n, 3)
            found = (vis[:, 0], vis[:, 1], vis[:, 2])
            confidence = np.array([r.confidence for r in tracked], dtype=float).reshape(n, 3)
        m = measure(
            source, width=self.width, height=self.height, mm_per_px=self.mm_per_px,
            offsets_px=self._take_offsets(n), found=self._take_found(found, n),
            undistort=self._undistort, pivot_px=self._pivot_px, along_time=True,
        )  # fmt: skip
        self._pivot_px = m.pivot_px
        points = np.stack(m.points, -1)
        if self.lost_marker == "hold":
            points = _hold_last(points, self._last_points)
        if n:
            self._last_points = points[-1].copy()
        info = _batch_info(
            states, true, m, points, camera=dict(self._pose_dict), mm_per_px=self.mm_per_px,
            health=self._health,
        )  # fmt: skip
        if self.obs_mode != "points":
            info["confidence"] = np.where(info["visible"], confidence, 0.0)
        pixels = np.array(frames) if frames else None
        return self._obs(points.astype(np.float32), pixels), info

    def _obs(self, points32: np.ndarray, pixels: np.ndarray | None):
        if self.obs_mode == "points" or pixels is None:
            return points32
        if self.obs_mode == "pixels":
            return pixels.copy()
        return {"points": points32, "pixels": pixels.copy()}


def _batch_info(
    states: BatchState,
    true: tuple[np.ndarray, ...],
    m: Any,
    points: np.ndarray,
    *,
    camera: dict[str, Any],
    mm_per_px: Any,
    health: PhysicsHealth,
) -> dict[str, Any]:
    """The info entries of a batch of frames (one env's steps, or one step of a vector env's
    envs) from their states, true pixels ``true``, measurement ``m`` and points [mm]. numpy
    arrays, or torch tensors for the torch vector env (then ``time`` and the loop-closure error
    stay numpy: they are known on the CPU)."""
    visible = stack_components(m.visible, -1)
    return {
        "reactions": states.reactions,
        "crank": {
            "angle": states.crank_angle,
            "speed": states.crank_speed,
            "acceleration": states.crank_acceleration,
        },
        "motor_torque": states.motor_torque,
        "time": states.time,
        "points_px": stack_px(true),
        "points": points,
        "measured_px": stack_px(m.measured_px),
        "visible": visible.astype(bool, copy=False) if isinstance(visible, np.ndarray) else visible,
        "camera": camera,
        "mm_per_px": mm_per_px,
        "loop_closure_error": states.loop_closure_error,
        "physics_ok": health.check(states.loop_closure_error, states.time),
    }


def _hold_last(points: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Forward-fill NaN coordinates of (n, 4) points from the previous frame (``last`` before
    the first), as ``lost_marker="hold"`` does frame by frame."""
    out = np.vstack([last[None, :], points])
    idx = np.where(np.isnan(out), 0, np.arange(out.shape[0])[:, None])
    np.maximum.accumulate(idx, axis=0, out=idx)
    return out[idx, np.arange(out.shape[1])][1:]


def renders_like_the_env(entry_point: Any) -> Any:
    """Give a function entry point the env's ``metadata``: gym.make reads it to wrap
    ``render_mode="human"`` in ``HumanRendering`` (needs pygame: the ``render`` extra), the
    same on every id built on :class:`FourBarVisionEnv`."""
    entry_point.metadata = FourBarVisionEnv.metadata
    return entry_point
