"""pymunk model of the four-bar and recovery of its ground reactions as vectors.

The crank is driven in one of two ways:

* ``control="speed"``: the crank is a kinematic body that follows a motion law exactly (the paper
  imposes a motion law on the crank). The coupler and rocker are dynamic bodies held by pymunk
  pivot joints.
* ``control="torque"``: the crank is a dynamic body pinned to the ground at A, and a motor torque
  is applied to it; this is the mode for reinforcement learning.

Reactions. ``Constraint.impulse`` in pymunk is only a magnitude, so the force vectors are derived
from pymunk's own dynamics: each dynamic body's velocity before and after the last substep gives
its linear and angular acceleration, and the same 9 Newton-Euler equations as the closed form
(:func:`vsensor_env.physics.dynamics.solve_newton_euler`) are solved with those accelerations and
the bodies' own lever arms. The crank's acceleration is the prescribed one (speed control) or its
own velocity change (torque control). Forces are sampled at the frame instant, not averaged.

Time staggering. pymunk moves the bodies with their current velocities first and then solves the
joints for the new velocities (symplectic Euler). After a substep the positions belong to its end
instant and the velocities to half a substep later, so the velocity change over the last substep
is the acceleration at the frame instant, and the torque-mode crank speed is reported as the mean
of its speeds before and after the last substep.

Kinematic crank. Its reference point is the joint P1 and it is placed exactly on the circle about
A before every substep, with the velocity of the chord it will travel in the *next* substep. The
joint solve hands that chord velocity to the coupler, so the coupler's end of P1 travels the same
chord instead of the tangent: this removes the crank's centripetal term (a w^2) from the joint
drift, which otherwise dominates the loop-closure error. What remains is the coupler's and
rocker's own rotation over a substep, ``h^2 w^2 r / 2``.

Fidelity settings (``vsensor perf physics``): ``error_bias=0`` makes pymunk remove the whole joint
error at every substep; 20 substeps of a 60 Hz frame and 10 solver iterations keep the speed-mode
reactions within 0.01 % RMS (0.05 % max) of the closed form and the joints within 0.003 mm at
3 rev/s. Torque mode is less exact, about 0.08 % RMS under PD control at 2 rev/s, falling as
1 / substeps^2; it needs the 10 iterations (5 give 0.7 %). The substep length is constant,
because pymunk's warm start assumes it.

Speed. The per-substep calls go straight to pymunk's C functions (``pymunk._chipmunk_cffi.lib``):
``Space.step`` and the property wrappers only add Python bookkeeping that this model does not
use (no shapes, callbacks or additions during a step), about 0.5 us of a 1 us substep.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import pymunk
from pymunk._chipmunk_cffi import lib as _cp

from vsensor_env.physics import joints
from vsensor_env.physics.dynamics import kinematics, solve_newton_euler
from vsensor_env.physics.linkage import DEFAULT_LINKAGE_TYPE
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import MotionLaw

__all__ = [
    "CONTROLS",
    "DEFAULT_ITERATIONS",
    "DEFAULT_SUBSTEPS",
    "FourBarSimulation",
    "FrameSimulation",
    "FrameState",
    "PymunkCrankSimulation",
    "SimulationUsageError",
    "pymunk_simulation",
    "register_simulation",
    "simulate_law",
    "speed_ramp_angles",
    "states_to_arrays",
    "torque_substeps",
]

CONTROLS = ("speed", "torque")
#: Default pymunk steps per frame and solver iterations (see ``vsensor perf physics --sweep``).
DEFAULT_SUBSTEPS = 20
DEFAULT_ITERATIONS = 10
#: Frames of a motion law evaluated per vectorised call (amortises numpy overhead).
_LAW_BLOCK = 128
#: Largest angle [rad] a link may turn in one substep. The joint drift of a substep grows as
#: its square: with 20 substeps the speed-mode reactions are 0.03 % RMS off the closed form at
#: 0.021 rad (4 rev/s at 60 fps), 0.5 % at 0.084, 1.2 % at 0.126, 4 % at 0.21 and 49 % at
#: 0.84 rad. Faster settings are refused (:meth:`FrameSimulation.check_speed`).
MAX_SUBSTEP_ROTATION = 0.1
#: Loop-closure error, as a fraction of the crank length, beyond which a frame's physics is
#: reported broken (:class:`PhysicsHealth`). A healthy run stays under 1e-4 (4 um at 4 rev/s);
#: 1 % of the crank means reactions several per cent off, and a blown-up run reaches metres.
LOOP_CLOSURE_TOLERANCE = 0.01


class PhysicsWarning(RuntimeWarning):
    """The simulated linkage has come apart (loop-closure error past its tolerance): the
    reactions and observations of those frames are not physical."""


def _mechanism_scales(mechanism: Any) -> tuple[float, float, float]:
    """``(link ratio, least reduced inertia [kg m^2], largest static torque [N m])`` over a
    crank revolution: the fastest link turns ``ratio`` times as fast as the crank (at least
    1), and the crank equation ``tau = M alpha + G`` at rest bounds the torque's effect. The
    mechanism's own ``speed_scales()`` where it has one, else :func:`_protocol_scales`."""
    own = getattr(mechanism, "speed_scales", None)
    return own() if own is not None else _protocol_scales(mechanism)


@lru_cache(maxsize=64)
def _protocol_scales(mechanism: Any) -> tuple[float, float, float]:
    """:func:`_mechanism_scales` from the linkage protocol alone: the link ratio is the fastest
    turning of the line between any two markers (a rigid link's rate where they share one)."""
    th = np.linspace(0.0, 2.0 * np.pi, 721)
    pos, jac = mechanism.joint_positions(th), mechanism.joint_jacobian(th)
    ratio = 1.0
    for i in range(pos.shape[-2]):
        for j in range(i + 1, pos.shape[-2]):
            d, dd = pos[:, j] - pos[:, i], jac[:, j] - jac[:, i]
            r2 = np.sum(d * d, -1)
            if np.min(r2) > 1e-18:
                rate = (d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0]) / r2
                ratio = max(ratio, float(np.abs(rate).max()))
    inertia, bias = joints.crank_equation(mechanism, th, 0.0)
    return ratio, float(np.min(inertia)), float(np.max(np.abs(bias)))


class PhysicsHealth:
    """Watches the loop-closure error of a simulation: :meth:`check` says, per frame, whether
    the linkage still holds together (error within :data:`LOOP_CLOSURE_TOLERANCE` of the crank
    length, and finite), and warns once (:class:`PhysicsWarning`) the first time it does not."""

    def __init__(self, mechanism: FourBarMechanism) -> None:
        self.limit_m = LOOP_CLOSURE_TOLERANCE * mechanism.crank_length
        self.warned = False

    def check(self, loop_closure_error: Any, time_s: Any = None) -> Any:
        """True where the physics holds; a bool for a float error [m], an array for an array."""
        if isinstance(loop_closure_error, float):
            ok = loop_closure_error <= self.limit_m  # NaN compares False
            if not ok and not self.warned:
                self._warn(loop_closure_error, time_s)
            return ok
        err = np.asarray(loop_closure_error, dtype=float)
        ok = err <= self.limit_m
        if not self.warned and not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            self._warn(float(err.flat[i]), None if time_s is None else np.asarray(time_s).flat[i])
        return ok

    def _warn(self, error: float, time_s: Any) -> None:
        self.warned = True
        when = "" if time_s is None else f" at t = {float(time_s):.4g} s"
        warnings.warn(
            f"the simulated linkage came apart{when}: loop-closure error {1000 * error:.4g} mm "
            f"(limit {1000 * self.limit_m:.3g} mm, {100 * LOOP_CLOSURE_TOLERANCE:g} % of the "
            "crank); reactions and observations from such frames are not physical "
            "(info['physics_ok'] is False). The crank turns too fast for the substep: lower the "
            "speeds or torques, or raise substeps (warned once)",
            PhysicsWarning,
            stacklevel=5,
        )


class SimulationUsageError(ValueError, RuntimeError):
    """A simulation used out of order (before :meth:`FourBarSimulation.reset`) or with the wrong
    control method. A ``ValueError`` for the command line, and a ``RuntimeError`` for callers
    that treat misuse as a state error."""


@dataclass(frozen=True, slots=True)
class FrameState:
    """Everything the simulation knows at one frame instant. SI units.

    ``reactions`` is ``(F_xA, F_yA, F_xB, F_yB)`` [N], the force the ground exerts on the
    mechanism. ``crank_angle`` [rad] is unwrapped (continuous over revolutions). ``p1``, ``p2``
    are the joint positions [m] in the mechanism plane (A at the origin). ``loop_closure_error``
    [m] is the largest separation between the two bodies' anchors at any joint.
    """

    time: float
    crank_angle: float
    crank_speed: float
    crank_acceleration: float
    reactions: tuple[float, float, float, float]
    joint_p1: tuple[float, float]
    joint_p2: tuple[float, float]
    motor_torque: float
    p1: tuple[float, float]
    p2: tuple[float, float]
    loop_closure_error: float


def _finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}={value!r} must be a finite number") from exc
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be finite")
    return value


class FrameSimulation:
    """What the two four-bar backends stepped one camera frame at a time share (pymunk's
    :class:`FourBarSimulation`, the analytic ``AnalyticSimulation``): the current
    :attr:`state` and :attr:`time`, and the speeds and torques a fixed substep resolves: no
    link may turn more than :data:`MAX_SUBSTEP_ROTATION` in a substep. pymunk's constraint
    solver and the analytic backend's RK4 share the bound (RK4 on the crank equation: reactions
    within 0.001 % at 0.1 rad per substep, 0.8 % at 0.2 rad, as the crank angle error
    accumulates).

    Needs ``mechanism``, ``frame_rate``, ``frame_dt``, ``dt``, ``substeps``, ``_state`` and a
    ``frame`` property.
    """

    mechanism: FourBarMechanism
    frame_rate: float
    frame_dt: float
    dt: float
    substeps: int
    _state: FrameState | None

    @property
    def frame(self) -> int:
        raise NotImplementedError

    def _scales(self) -> tuple[float, float, float]:
        """``(link ratio, least reduced inertia, largest static torque)`` of the mechanism
        (:func:`_mechanism_scales`)."""
        return _mechanism_scales(self.mechanism)

    @property
    def state(self) -> FrameState:
        """The state at the current frame instant."""
        if self._state is None:
            raise SimulationUsageError("call reset() before using the simulation")
        return self._state

    @property
    def time(self) -> float:
        """Simulated time [s] of the current frame (frame index / frame_rate)."""
        return self.frame * self.frame_dt

    @property
    def speed_limit(self) -> float:
        """The fastest crank speed [rad/s] this simulation resolves: no link turns more than
        :data:`MAX_SUBSTEP_ROTATION` in a substep."""
        return MAX_SUBSTEP_ROTATION / (self.dt * self._scales()[0])

    def check_speed(self, speed: float, *, what: str = "crank speed") -> None:
        """Raise ``ValueError`` if a crank speed [rad/s] is beyond :attr:`speed_limit`, naming
        the frame rate and the substeps that would resolve it."""
        speed = abs(float(speed))
        if speed <= self.speed_limit * (1.0 + 1e-12):
            return
        per_sub = speed * self._scales()[0] / MAX_SUBSTEP_ROTATION  # substeps/s
        subs = math.ceil(per_sub / self.frame_rate)
        raise ValueError(
            f"{what}={speed:.4g} rad/s is faster than the {self.speed_limit:.4g} rad/s that "
            f"frame_rate={self.frame_rate:g} Hz with substeps={self.substeps} resolves (a link "
            f"may turn at most {MAX_SUBSTEP_ROTATION} rad per substep); use frame_rate >= "
            f"{per_sub / self.substeps:.4g} Hz or substeps >= {subs}"
        )

    def check_torque(self, max_torque: float) -> None:
        """Raise ``ValueError`` if ``max_torque`` [N m] (plus gravity) can change the crank
        speed in one frame by more than :attr:`speed_limit`, from the least reduced inertia
        over a revolution: such a run blows up within its first frame of full torque."""
        _, inertia, bias = self._scales()
        gain = (abs(float(max_torque)) + bias) / inertia * self.frame_dt
        if gain <= self.speed_limit * (1.0 + 1e-12):
            return
        torque_ok = self.speed_limit * inertia / self.frame_dt - bias
        subs = torque_substeps(self.mechanism, self.frame_rate, max_torque)
        # the gain falls as 1 / frame_rate while the limit rises with it
        fps = self.frame_rate * math.sqrt(gain / self.speed_limit)
        fix = f"max_torque <= {torque_ok:.3g} N m, " if torque_ok > 0 else ""
        raise ValueError(
            f"max_torque={max_torque:g} N m can change the crank speed by {gain:.4g} rad/s in "
            f"one frame, beyond the {self.speed_limit:.4g} rad/s that frame_rate="
            f"{self.frame_rate:g} Hz with substeps={self.substeps} resolves (a link may turn at "
            f"most {MAX_SUBSTEP_ROTATION} rad per substep); use {fix}frame_rate >= {fps:.4g} Hz "
            f"or substeps >= {subs}"
        )


def torque_substeps(mechanism: FourBarMechanism, frame_rate: float, max_torque: float) -> int:
    """The fewest substeps per frame at which :meth:`FrameSimulation.check_torque` accepts
    ``max_torque`` [N m] at ``frame_rate`` [Hz]."""
    ratio, inertia, bias = _mechanism_scales(mechanism)
    gain = (abs(float(max_torque)) + bias) / inertia / float(frame_rate)
    return max(1, math.ceil(gain * ratio / (MAX_SUBSTEP_ROTATION * float(frame_rate)) - 1e-12))


class PymunkCrankSimulation(FrameSimulation):
    """One pymunk stepping for every mechanism: the settings, the space built at a crank
    state (:meth:`reset`), the kinematic crank driven through its joint P1 along chords (module
    notes) by a speed ramp (:meth:`step_speed`) or a motion law (:meth:`step_law`), the motor
    torque (:meth:`step_torque`), the finite-difference accelerations of every dynamic body
    over the last substep, and copies (pickle, deepcopy).

    A mechanism's model says only what is its own:

    * ``_kinematics(mechanism, angle, speed, acceleration)``: its closed-form kinematics (a
      result with ``com_pos``, ``com_vel``, ``com_acc`` of shape (bodies, 2), crank first, and
      ``crank_speed``);
    * ``_link_bodies(kin, half)``: ``(mass, moment, angle, angular speed, angular
      acceleration)`` of each dynamic body after the crank, in the order of ``com_pos``;
    * ``_joints()``: its pymunk joints on ``_crank``, ``_links`` and the static body;
    * ``_make_state(acc, alpha, angle, speed, accel, applied_torque)``: the
      :class:`FrameState` from each body's centre-of-mass acceleration ``acc`` (pairs) and
      angular acceleration ``alpha``, crank first, by its Newton-Euler elimination with the
      bodies' own lever arms.
    """

    _CFFI_HANDLES = ("_cp_space", "_cp_crank", "_cp_links")
    #: The mechanism class the model simulates (its default instance when None is given).
    mechanism_type: type
    _kinematics: Any

    def __init__(
        self,
        mechanism: Any = None,
        *,
        frame_rate: float = 60.0,
        substeps: int = DEFAULT_SUBSTEPS,
        iterations: int = DEFAULT_ITERATIONS,
        error_bias: float = 0.0,
        control: str = "speed",
    ) -> None:
        """Arguments:
        mechanism: the mechanism; defaults to :attr:`mechanism_type`'s defaults.
        frame_rate: frames per second [Hz]; one call to a ``step_*`` method advances one frame.
        substeps: pymunk steps per frame (constant length ``1 / (frame_rate * substeps)``).
        iterations: pymunk solver iterations per step.
        error_bias: pymunk joint error left after one second; 0 corrects it fully each step.
        control: ``"speed"`` (kinematic crank following a speed law) or ``"torque"``.
        """
        kind = self.mechanism_type
        self.mechanism = mechanism if mechanism is not None else kind()
        if not isinstance(self.mechanism, kind):
            raise ValueError(f"mechanism={mechanism!r} must be a {kind.__name__}")
        self._init_settings(frame_rate, substeps, iterations, error_bias, control)
        self._init_anchors()

    def _init_anchors(self) -> None:
        """Set the constant body-local anchors the model's joints and lever arms use."""

    def _init_settings(self, frame_rate, substeps, iterations, error_bias, control) -> None:
        frame_rate = _finite("frame_rate", frame_rate)
        if frame_rate <= 0:
            raise ValueError(f"frame_rate={frame_rate} Hz must be positive")
        for name, value in (("substeps", substeps), ("iterations", iterations)):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, np.integer, float))
                or value != int(value)
                or value < 1
            ):
                raise ValueError(f"{name}={value!r} must be a positive integer")
        error_bias = _finite("error_bias", error_bias)
        if not 0.0 <= error_bias <= 1.0:
            raise ValueError(f"error_bias={error_bias} must lie in [0, 1]")
        if control not in CONTROLS:
            raise ValueError(f"control={control!r} must be one of {CONTROLS}")
        self.frame_rate = frame_rate
        self.substeps = int(substeps)
        self.iterations = int(iterations)
        self.error_bias = error_bias
        self.control = control
        self.frame_dt = 1.0 / frame_rate
        self.dt = self.frame_dt / self.substeps
        self._space: pymunk.Space | None = None
        self._state: FrameState | None = None
        self._law: MotionLaw | None = None
        self._law_cache: tuple | None = None

    # ------------------------------------------------------------------ properties
    @property
    def frame(self) -> int:
        return self._frame

    @property
    def space(self) -> pymunk.Space:
        if self._space is None:
            raise SimulationUsageError("call reset() before using the simulation")
        return self._space

    # ------------------------------------------------------------------ stepping
    def step_speed(self, target_speed: float) -> FrameState:
        """Advance one frame while the crank speed ramps linearly to ``target_speed`` [rad/s].

        The crank's acceleration is constant over the frame and equals
        ``(target_speed - speed) * frame_rate``; the state reported at the frame instant takes
        that value (the left limit, since the next command may change it).
        """
        self._require("speed")
        target = _finite("target_speed", target_speed)
        start, n, h = self._speed, self.substeps, self.dt
        inc = (target - start) / n
        # Boundary angles of a linear ramp, theta_j = theta_0 + h (start j + inc j^2 / 2), for
        # j = 1..n+1; the last one extrapolates the ramp for the next chord (see _run_crank).
        th0, a = self._theta, self.mechanism.crank_length
        cos, sin = math.cos, math.sin
        pts = []
        for j in range(1, n + 2):
            th = th0 + h * j * (start + 0.5 * inc * j)
            pts.append((a * cos(th), a * sin(th)))
        theta_end = th0 + _ramp_increment(start, target, self.frame_dt)
        self._law_cache = None  # a law's precomputed angles assume it drove the crank
        return self._run_crank(
            _chords(pts, h), theta_end, target, (target - start) * self.frame_rate
        )

    def step_law(self, law: MotionLaw) -> FrameState:
        """Advance one frame with the crank following ``law`` exactly.

        The crank angle integrates the law's speed at the substep midpoints (second order); the
        reported speed and acceleration are the law's values at the frame instant. Laws are
        evaluated in vectorised blocks of frames for speed.
        """
        self._require("speed")
        plan, theta_end, end_speed, end_acc = self._law_plan(law)
        return self._run_crank(plan, theta_end, end_speed, end_acc)

    def _require(self, control: str) -> None:
        if self._space is None:
            raise SimulationUsageError("call reset() before stepping the simulation")
        if self.control != control:
            method = {"speed": "step_speed()/step_law()", "torque": "step_torque()"}[self.control]
            raise SimulationUsageError(
                f"this simulation has control={self.control!r}; use {method}, or build it with "
                f"control={control!r}"
            )

    def _law_plan(self, law: MotionLaw) -> tuple[list, float, float, float]:
        frame = self._frame
        cache = self._law_cache
        if law is not self._law or cache is None or not (cache[0] <= frame < cache[0] + _LAW_BLOCK):
            cache = self._build_law_block(law, frame)
            self._law, self._law_cache = law, cache
        i = frame - cache[0]
        return cache[1][i], cache[2][i], cache[3][i], cache[4][i]

    def _build_law_block(self, law: MotionLaw, frame: int) -> tuple:
        """Crank placements for ``_LAW_BLOCK`` frames of ``law`` from the current angle."""
        n, h, a, nb = self.substeps, self.dt, self.mechanism.crank_length, _LAW_BLOCK
        # Substep midpoints of the block plus one (the chord after the block's last substep).
        t_mid = (frame * n + np.arange(nb * n + 1) + 0.5) * h
        mid = np.asarray(law.speed(t_mid), dtype=float)
        t_end = (frame + 1 + np.arange(nb)) * self.frame_dt
        end_speed = np.asarray(law.speed(t_end), dtype=float)
        end_acc = np.asarray(law.acceleration(t_end), dtype=float)
        if not (
            np.all(np.isfinite(mid))
            and np.all(np.isfinite(end_speed))
            and np.all(np.isfinite(end_acc))
        ):
            raise ValueError(
                f"motion law {law!r} returned a non-finite speed or acceleration between "
                f"t={frame * self.frame_dt:.4f} s and t={t_end[-1]:.4f} s"
            )
        theta = self._theta + np.concatenate(([0.0], np.cumsum(h * mid)))  # boundaries 0..nb*n+1
        px, py = a * np.cos(theta), a * np.sin(theta)
        # Substep j: set P1 to 2 P(j+1) - P(j+2), velocity (P(j+2) - P(j+1)) / h.
        vx, vy = (px[2:] - px[1:-1]) / h, (py[2:] - py[1:-1]) / h
        sx, sy = px[1:-1] - h * vx, py[1:-1] - h * vy
        pos = list(zip(sx.tolist(), sy.tolist()))
        vel = list(zip(vx.tolist(), vy.tolist()))
        plans = [(pos[k * n : (k + 1) * n], vel[k * n : (k + 1) * n]) for k in range(nb)]
        theta_end = theta[n::n][:nb].tolist()
        return frame, plans, theta_end, end_speed.tolist(), end_acc.tolist()

    # ------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """Pickle and deepcopy support: the pymunk space travels whole (bodies, joints, time
        step). pymunk does not save its joints' accumulated impulses (the solver's warm start),
        so a copy would start its next substep cold while the original starts warm; copying
        therefore restarts the joints of the original too (fresh ones, same order), and the
        two continue identically. The cost is one cold substep for the original, a change of
        about 1e-11 N (speed control) to 1e-7 N (torque control) in its next frame."""
        if self._space is not None:
            space = self._space
            space.remove(*list(space.constraints))
            space.add(*self._joints())
        return {k: v for k, v in self.__dict__.items() if k not in self._CFFI_HANDLES}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self._space is not None:
            self._bind()

    def _bind(self) -> None:
        """The C handles the per-substep calls use."""
        self._cp_space = self._space._space
        self._cp_crank = self._crank._body
        self._cp_links = tuple(body._body for body in self._links)

    # ------------------------------------------------------------------ building
    def reset(
        self, crank_angle: float = 0.0, crank_speed: float = 0.0, crank_acceleration: float = 0.0
    ) -> FrameState:
        """Build a fresh pymunk space with the mechanism assembled at the given crank state.

        The dynamic bodies start with the velocities that the crank state implies (in speed
        mode half a substep ahead, as pymunk's integrator expects), so no transient is excited.
        In torque mode ``crank_acceleration`` only sets the reported initial state. Time
        restarts at 0.
        """
        angle = _finite("crank_angle", crank_angle)
        speed = _finite("crank_speed", crank_speed)
        accel = _finite("crank_acceleration", crank_acceleration)
        self.check_speed(speed, what="crank_speed")
        m, h = self.mechanism, self.dt
        kin = self._kinematics(m, angle, speed, accel)
        if self.control == "speed":
            # Velocities half a substep ahead of the positions (see the module notes).
            half = self._kinematics(
                m, angle + 0.5 * h * speed + 0.125 * h * h * accel, speed + 0.5 * h * accel, accel
            )
        else:
            # The torque, and so the acceleration, is unknown until the first step: staggering
            # with a guessed acceleration would put the mechanism on another energy level.
            half = kin
        space = pymunk.Space()
        space.gravity = m.gravity
        space.iterations = self.iterations
        if self.control == "speed":
            # Reference point at P1: the crank's only joint is at its origin (module notes).
            a = m.crank_length
            crank = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            crank.position = (a * math.cos(angle), a * math.sin(angle))
            crank.velocity = (-a * speed * math.sin(angle), a * speed * math.cos(angle))
            crank.angular_velocity = speed
        else:
            crank = pymunk.Body(m.masses[0], m.inertias[0])
            crank.position = tuple(kin.com_pos[0])
            crank.velocity = tuple(half.com_vel[0])
            crank.angular_velocity = float(half.crank_speed)
        crank.angle = angle
        links, alpha = [], [accel]
        for i, (mass, moment, body_angle, body_speed, body_acc) in enumerate(
            self._link_bodies(kin, half), 1
        ):
            body = pymunk.Body(mass, moment)
            body.position = tuple(kin.com_pos[i])
            body.angle = body_angle
            body.velocity = tuple(half.com_vel[i])
            body.angular_velocity = body_speed
            links.append(body)
            alpha.append(body_acc)
        self._space, self._crank, self._links = space, crank, tuple(links)
        space.add(crank, *links, *self._joints())
        self._bind()
        self._frame = 0
        self._theta = angle  # speed mode: the crank angle at the frame instant [rad]
        self._speed = speed
        self._accel = accel
        self._law = None
        self._law_cache = None
        # Accelerations at t=0 come from the closed form: no pymunk step has happened yet.
        acc = tuple((float(a[0]), float(a[1])) for a in kin.com_acc)
        self._state = self._make_state(acc, tuple(alpha), angle, speed, accel, None)
        return self._state

    # ------------------------------------------------------------------ stepping
    def step_torque(self, torque: float) -> FrameState:
        """Advance one frame with a constant motor torque [N m] on the crank (``torque`` mode).

        The reported crank acceleration is the crank's own velocity change over the last
        substep, and its speed the mean of the speeds around that substep (the frame instant).
        """
        self._require("torque")
        torque = _finite("torque", torque)
        sp, h, step, set_torque = self._cp_space, self.dt, _cp.cpSpaceStep, _cp.cpBodySetTorque
        cb, links = self._cp_crank, self._cp_links
        get_v, get_w = _cp.cpBodyGetVelocity, _cp.cpBodyGetAngularVelocity
        for _ in range(self.substeps - 1):
            set_torque(cb, torque)  # pymunk clears body torques after every step
            step(sp, h)
        v1, w1 = get_v(cb), get_w(cb)
        before = tuple(map(get_v, links)), tuple(map(get_w, links))
        set_torque(cb, torque)
        step(sp, h)
        self._frame += 1
        nv1, nw1 = get_v(cb), get_w(cb)
        al1 = (nw1 - w1) / h
        speed = 0.5 * (w1 + nw1)
        self._speed, self._accel = speed, al1
        acc, alpha = self._link_accelerations(before, ((nv1.x - v1.x) / h, (nv1.y - v1.y) / h), al1)
        self._state = self._make_state(acc, alpha, _cp.cpBodyGetAngle(cb), speed, al1, torque)
        return self._state

    def _run_crank(
        self, plan: tuple[list, list], theta_end: float, end_speed: float, end_acc: float
    ) -> FrameState:
        """Step one frame with the kinematic crank placed per ``plan``: lists of positions and
        velocities, one per substep, where position + h velocity is the exact P1 at the
        substep's end and velocity is the chord of the following substep."""
        sp, h, step = self._cp_space, self.dt, _cp.cpSpaceStep
        cb, links = self._cp_crank, self._cp_links
        set_p, set_v = _cp.cpBodySetPosition, _cp.cpBodySetVelocity
        get_v, get_w = _cp.cpBodyGetVelocity, _cp.cpBodyGetAngularVelocity
        pos, vel = plan
        last = len(pos) - 1
        for p, v in zip(pos[:last], vel[:last]):
            set_p(cb, p)
            set_v(cb, v)
            step(sp, h)
        before = tuple(map(get_v, links)), tuple(map(get_w, links))
        set_p(cb, pos[last])
        set_v(cb, vel[last])
        step(sp, h)
        # The crank's rotation does not act on its joint (at its origin); keep it in step for
        # anyone who draws the pymunk space.
        _cp.cpBodySetAngle(cb, theta_end)
        _cp.cpBodySetAngularVelocity(cb, end_speed)
        self._frame += 1
        self._theta, self._speed, self._accel = theta_end, end_speed, end_acc
        f1a = self.mechanism.com_fractions[0] * self.mechanism.crank_length
        ct, st = math.cos(theta_end), math.sin(theta_end)
        w = end_speed
        crank_acc = (f1a * (-end_acc * st - w * w * ct), f1a * (end_acc * ct - w * w * st))
        acc, alpha = self._link_accelerations(before, crank_acc, end_acc)
        self._state = self._make_state(acc, alpha, theta_end, end_speed, end_acc, None)
        return self._state

    def _link_accelerations(self, before: tuple, crank_acc: tuple, crank_alpha: float):
        """``(acc, alpha)`` of every body, crank first: each dynamic link's velocity change
        over the last substep (``before``: the links' velocities and angular velocities at
        that substep's start)."""
        h, links = self.dt, self._cp_links
        acc, alpha = [crank_acc], [crank_alpha]
        for v, w, nv, nw in zip(*before, map(_cp.cpBodyGetVelocity, links),
                                map(_cp.cpBodyGetAngularVelocity, links)):  # fmt: skip
            acc.append(((nv.x - v.x) / h, (nv.y - v.y) / h))
            alpha.append((nw - w) / h)
        return tuple(acc), tuple(alpha)


# pymunk model class of each linkage type, filled by @register_simulation in each model's module.
_SIMULATIONS: dict[str, type[PymunkCrankSimulation]] = {}


def register_simulation(linkage_type: str):
    """Class decorator: the pymunk model :func:`pymunk_simulation` builds for ``linkage_type``."""

    def register(cls: type[PymunkCrankSimulation]) -> type[PymunkCrankSimulation]:
        _SIMULATIONS[linkage_type] = cls
        return cls

    return register


def pymunk_simulation(mechanism: Any = None, **settings: Any) -> PymunkCrankSimulation:
    """The pymunk model of ``mechanism`` (a four-bar when None), built with ``settings`` (the
    simulation's keyword arguments: frame_rate, substeps, iterations, error_bias, control)."""
    tag = getattr(type(mechanism), "type", DEFAULT_LINKAGE_TYPE)
    cls = _SIMULATIONS.get(tag)
    if cls is None:
        raise ValueError(f"no pymunk model for linkage type {tag!r}; have: {sorted(_SIMULATIONS)}")
    return cls(mechanism, **settings)


@register_simulation(DEFAULT_LINKAGE_TYPE)
class FourBarSimulation(PymunkCrankSimulation):
    """A pymunk four-bar stepped one camera frame at a time (the arguments of
    :class:`PymunkCrankSimulation`, which does the stepping).

    The physics is built afresh by :meth:`reset`, which must be called first. Stepping before
    it, or with the method of the other control mode, raises :class:`SimulationUsageError`.
    """

    mechanism_type = FourBarMechanism

    def _init_anchors(self) -> None:
        # Body-local anchor abscissae [m] (every anchor lies on its link's x axis), constant.
        m = self.mechanism
        a, c, r = m.crank_length, m.coupler_length, m.rocker_length
        f1, f2, f3 = m.com_fractions
        self._k_p1, self._k_p2 = -f2 * c, (1.0 - f2) * c  # coupler, from its centre of mass
        self._r_p2, self._r_b = (1.0 - f3) * r, -f3 * r  # rocker, from its centre of mass
        self._c_a, self._c_p1 = -f1 * a, (1.0 - f1) * a  # dynamic crank, from its centre

    _kinematics = staticmethod(kinematics)

    def _link_bodies(self, kin: Any, half: Any) -> list[tuple[float, float, float, float, float]]:
        """The coupler and the rocker: mass, moment, angle, angular speed and acceleration."""
        m = self.mechanism
        return [
            (m.masses[1], m.inertias[1], float(kin.coupler_angle), float(half.coupler_speed),
             float(kin.coupler_acceleration)),
            (m.masses[2], m.inertias[2], float(kin.rocker_angle), float(half.rocker_speed),
             float(kin.rocker_acceleration)),
        ]  # fmt: skip

    def _joints(self) -> list[pymunk.Constraint]:
        m, static, crank = self.mechanism, self._space.static_body, self._crank
        coupler, rocker = self._links
        crank_p1 = (0.0, 0.0) if self.control == "speed" else (self._c_p1, 0.0)
        joints = [
            pymunk.PivotJoint(crank, coupler, crank_p1, (self._k_p1, 0.0)),
            pymunk.PivotJoint(coupler, rocker, (self._k_p2, 0.0), (self._r_p2, 0.0)),
            pymunk.PivotJoint(static, rocker, m.pivot_b, (self._r_b, 0.0)),
        ]
        if self.control == "torque":
            joints.append(pymunk.PivotJoint(static, crank, m.pivot_a, (self._c_a, 0.0)))
        for joint in joints:
            joint.error_bias = self.error_bias
        return joints

    # ------------------------------------------------------------------ internals

    def _make_state(self, acc, alpha, angle, speed, accel, applied_torque) -> FrameState:
        m = self.mechanism
        get_p, get_a = _cp.cpBodyGetPosition, _cp.cpBodyGetAngle
        cos, sin, hypot = math.cos, math.sin, math.hypot
        # World anchors from each body's own pose: anchor = position + x_local (cos, sin).
        coupler, rocker = self._cp_links
        kp, kth = get_p(coupler), get_a(coupler)
        rp, rth = get_p(rocker), get_a(rocker)
        kc, ks, rc, rs = cos(kth), sin(kth), cos(rth), sin(rth)
        k1x, k1y = self._k_p1 * kc, self._k_p1 * ks  # coupler P1 arm
        k2x, k2y = self._k_p2 * kc, self._k_p2 * ks  # coupler P2 arm
        r2x, r2y = self._r_p2 * rc, self._r_p2 * rs  # rocker P2 arm
        rbx, rby = self._r_b * rc, self._r_b * rs  # rocker B arm
        cp = get_p(self._cp_crank)
        cth = get_a(self._cp_crank)
        cc, cs = cos(cth), sin(cth)
        if self.control == "speed":
            # Reference point P1; A is a crank length behind it, the centre a fraction along.
            a, f1 = m.crank_length, m.com_fractions[0]
            p1x, p1y = cp.x, cp.y
            ax, ay = p1x - a * cc, p1y - a * cs
            cax, cay = -f1 * a * cc, -f1 * a * cs  # crank A arm
            c1x, c1y = (1.0 - f1) * a * cc, (1.0 - f1) * a * cs  # crank P1 arm
        else:
            cax, cay = self._c_a * cc, self._c_a * cs
            c1x, c1y = self._c_p1 * cc, self._c_p1 * cs
            ax, ay = cp.x + cax, cp.y + cay
            p1x, p1y = cp.x + c1x, cp.y + c1y
        arms = {
            "crank_a": (cax, cay),
            "crank_p1": (c1x, c1y),
            "coupler_p1": (k1x, k1y),
            "coupler_p2": (k2x, k2y),
            "rocker_p2": (r2x, r2y),
            "rocker_b": (rbx, rby),
        }
        fa, f12, f23, fb, tau = solve_newton_euler(m, arms, acc, alpha)
        q1x, q1y = kp.x + k1x, kp.y + k1y  # coupler's end of P1
        q2x, q2y = kp.x + k2x, kp.y + k2y  # coupler's end of P2
        s2x, s2y = rp.x + r2x, rp.y + r2y  # rocker's end of P2
        bx, by = m.pivot_b
        loop = max(
            hypot(p1x - q1x, p1y - q1y),
            hypot(q2x - s2x, q2y - s2y),
            hypot(rp.x + rbx - bx, rp.y + rby - by),
            hypot(ax, ay),  # A is the origin
        )
        # Positional: keyword construction of a frozen dataclass costs twice as much.
        return FrameState(
            self._frame * self.frame_dt,
            angle,
            speed,
            accel,
            (fa[0], fa[1], fb[0], fb[1]),
            f12,
            f23,
            tau if applied_torque is None else applied_torque,
            (0.5 * (p1x + q1x), 0.5 * (p1y + q1y)),
            (0.5 * (q2x + s2x), 0.5 * (q2y + s2y)),
            loop,
        )


def _ramp_increment(start: Any, target: Any, frame_dt: float) -> Any:
    """Crank-angle change [rad] over a frame whose speed ramps linearly from ``start`` to
    ``target`` [rad/s] (floats or arrays): the integral :meth:`FourBarSimulation.step_speed`
    moves the kinematic crank by."""
    return 0.5 * (start + target) * frame_dt


def speed_ramp_angles(angle0: float, speeds: Any, frame_rate: float) -> np.ndarray:
    """Crank angles [rad] at frames 0..n of a kinematic crank commanded per frame, as
    :meth:`FourBarSimulation.step_speed` moves it: ``speeds`` (n + 1,) are the crank speeds
    [rad/s] at the frame instants (the first one the start speed), linear in between."""
    w = np.asarray(speeds, dtype=float)
    inc = _ramp_increment(w[:-1], w[1:], 1.0 / float(frame_rate))
    return float(angle0) + np.concatenate([[0.0], np.cumsum(inc)])


def _chords(points: list, h: float) -> tuple[list, list]:
    """Crank placements from the P1 positions at substep ends 1..n+1 (see :meth:`_run_crank`)."""
    pos, vel = [], []
    for (px, py), (qx, qy) in zip(points[:-1], points[1:]):
        vx, vy = (qx - px) / h, (qy - py) / h
        pos.append((px - h * vx, py - h * vy))
        vel.append((vx, vy))
    return pos, vel


def simulate_law(
    law: MotionLaw,
    duration: float,
    *,
    mechanism: Any = None,
    initial_angle: float = 0.0,
    **settings,
) -> dict[str, np.ndarray]:
    """Run a speed-controlled simulation of ``law`` for ``duration`` seconds on the pymunk
    model of ``mechanism`` (any registered linkage; a default four-bar when None).

    Returns per-frame arrays (frames 0..n, n = round(duration * frame_rate)): ``time``,
    ``crank`` (angle, speed, acceleration), ``reactions`` (n+1, number of reactions), ``p1``,
    ``p2`` [m], ``motor_torque`` and ``loop_closure_error``.
    """
    duration = _finite("duration", duration)
    if duration <= 0:
        raise ValueError(f"duration={duration} s must be positive")
    sim = pymunk_simulation(mechanism, control="speed", **settings)
    n = int(round(duration * sim.frame_rate))
    states = [sim.reset(initial_angle, law.speed(0.0), law.acceleration(0.0))]
    step = sim.step_law
    states.extend(step(law) for _ in range(n))
    return states_to_arrays(states)


def states_to_arrays(states: list[FrameState]) -> dict[str, np.ndarray]:
    """Stack :class:`FrameState` records into per-frame arrays."""
    return {
        "time": np.array([s.time for s in states]),
        "crank": np.array([(s.crank_angle, s.crank_speed, s.crank_acceleration) for s in states]),
        "reactions": np.array([s.reactions for s in states]),
        "p1": np.array([s.p1 for s in states]),
        "p2": np.array([s.p2 for s in states]),
        "motor_torque": np.array([s.motor_torque for s in states]),
        "loop_closure_error": np.array([s.loop_closure_error for s in states]),
    }
