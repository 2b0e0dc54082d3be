"""pymunk model of the four-bar and recovery of its ground reactions as vectors.

The crank is driven in one of two ways:

* ``control="speed"``: the crank is a kinematic body whose angular velocity is prescribed at every
  substep, so it follows a motion law exactly (the paper imposes a motion law on the crank). The
  coupler and rocker are dynamic bodies held by pymunk pivot joints.
* ``control="torque"``: the crank is a dynamic body pinned to the ground at A, and a motor torque
  is applied to it; this is the mode for reinforcement learning.

Reactions. ``Constraint.impulse`` in pymunk is only a magnitude, so the force vectors are derived
from pymunk's own dynamics: each dynamic body's velocity before and after the last substep gives
its linear and angular acceleration, and the same 9 Newton-Euler equations as the closed form
(:func:`vsensor_env.dynamics.solve_newton_euler`) are solved with those accelerations and the
bodies' own lever arms. The crank's acceleration is the prescribed one (speed control) or its own
velocity change (torque control). Forces are sampled at the frame instant, not averaged over the
frame.

Fidelity settings (measured with ``vsensor bench physics``): ``error_bias=0`` makes pymunk remove
the whole joint error at every substep (its default leaves joints drifting by about a millimetre);
20 substeps of 60 Hz keep the loop-closure error below 0.01 mm, and 10 solver iterations converge
the three pivot joints. The substep length is constant, because pymunk's warm start assumes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from vsensor_env.dynamics import kinematics, solve_newton_euler
from vsensor_env.mechanism import FourBarMechanism
from vsensor_env.motion import MotionLaw

CONTROLS = ("speed", "torque")
#: Frames of a motion law evaluated per vectorised call (amortises numpy overhead).
_LAW_BLOCK = 128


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


class FourBarSimulation:
    """A pymunk four-bar stepped one camera frame at a time.

    Arguments:
        mechanism: the linkage; defaults to :class:`FourBarMechanism`'s defaults.
        frame_rate: frames per second [Hz]; one call to a ``step_*`` method advances one frame.
        substeps: pymunk steps per frame (constant length ``1 / (frame_rate * substeps)``).
        iterations: pymunk solver iterations per step.
        error_bias: pymunk joint error left after one second; 0 corrects it fully each step.
        control: ``"speed"`` (kinematic crank following a speed law) or ``"torque"``.

    The physics is built afresh by :meth:`reset`, which must be called first.
    """

    def __init__(self, mechanism: FourBarMechanism | None = None, *, frame_rate: float = 60.0,
                 substeps: int = 20, iterations: int = 10, error_bias: float = 0.0,
                 control: str = "speed") -> None:
        self.mechanism = mechanism if mechanism is not None else FourBarMechanism()
        if not isinstance(self.mechanism, FourBarMechanism):
            raise ValueError(f"mechanism={mechanism!r} must be a FourBarMechanism")
        frame_rate = _finite("frame_rate", frame_rate)
        if frame_rate <= 0:
            raise ValueError(f"frame_rate={frame_rate} Hz must be positive")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps={substeps!r} must be a positive integer")
        if int(iterations) != iterations or iterations < 1:
            raise ValueError(f"iterations={iterations!r} must be a positive integer")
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
        self._law_cache: tuple[int, list, list, list] | None = None

    # ------------------------------------------------------------------ building
    def reset(self, crank_angle: float = 0.0, crank_speed: float = 0.0,
              crank_acceleration: float = 0.0) -> FrameState:
        """Build a fresh pymunk space with the linkage assembled at the given crank state.

        The dynamic bodies start with the velocities that the crank state implies, so no
        transient is excited. Time restarts at 0.
        """
        angle = _finite("crank_angle", crank_angle)
        speed = _finite("crank_speed", crank_speed)
        accel = _finite("crank_acceleration", crank_acceleration)
        m = self.mechanism
        a, c, r = m.crank_length, m.coupler_length, m.rocker_length
        f1, f2, f3 = m.com_fractions
        kin = kinematics(m, angle, speed, accel)

        space = pymunk.Space()
        space.gravity = m.gravity
        space.iterations = self.iterations

        if self.control == "speed":
            crank = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            crank.position = m.pivot_a
            crank.angle = angle
            crank.angular_velocity = speed
            self._crank_a_local = (0.0, 0.0)
            self._crank_p1_local = (a, 0.0)
        else:
            crank = pymunk.Body(m.masses[0], m.inertias[0])
            crank.position = tuple(kin.com_pos[0])
            crank.angle = angle
            crank.velocity = tuple(kin.com_vel[0])
            crank.angular_velocity = speed
            self._crank_a_local = (-f1 * a, 0.0)
            self._crank_p1_local = ((1.0 - f1) * a, 0.0)
        coupler = pymunk.Body(m.masses[1], m.inertias[1])
        coupler.position = tuple(kin.com_pos[1])
        coupler.angle = float(kin.coupler_angle)
        coupler.velocity = tuple(kin.com_vel[1])
        coupler.angular_velocity = float(kin.coupler_speed)
        rocker = pymunk.Body(m.masses[2], m.inertias[2])
        rocker.position = tuple(kin.com_pos[2])
        rocker.angle = float(kin.rocker_angle)
        rocker.velocity = tuple(kin.com_vel[2])
        rocker.angular_velocity = float(kin.rocker_speed)

        self._coupler_p1_local = (-f2 * c, 0.0)
        self._coupler_p2_local = ((1.0 - f2) * c, 0.0)
        self._rocker_p2_local = ((1.0 - f3) * r, 0.0)
        self._rocker_b_local = (-f3 * r, 0.0)
        joints = [
            pymunk.PivotJoint(crank, coupler, self._crank_p1_local, self._coupler_p1_local),
            pymunk.PivotJoint(coupler, rocker, self._coupler_p2_local, self._rocker_p2_local),
            pymunk.PivotJoint(space.static_body, rocker, m.pivot_b, self._rocker_b_local),
        ]
        if self.control == "torque":
            joints.append(pymunk.PivotJoint(space.static_body, crank, m.pivot_a,
                                            self._crank_a_local))
        for joint in joints:
            joint.error_bias = self.error_bias
        space.add(crank, coupler, rocker, *joints)

        self._space, self._crank, self._coupler, self._rocker = space, crank, coupler, rocker
        self._time = 0.0
        self._frame = 0
        self._speed = speed
        self._law = None
        self._law_cache = None
        # Accelerations at t=0 come from the closed form: no pymunk step has happened yet.
        acc = kin.com_acc
        self._state = self._make_state(
            ((float(acc[0, 0]), float(acc[0, 1])), (float(acc[1, 0]), float(acc[1, 1])),
             (float(acc[2, 0]), float(acc[2, 1]))),
            (accel, float(kin.coupler_acceleration), float(kin.rocker_acceleration)),
            angle, speed, accel, applied_torque=None,
        )
        return self._state

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> FrameState:
        """The state at the current frame instant."""
        if self._state is None:
            raise RuntimeError("call reset() before using the simulation")
        return self._state

    @property
    def time(self) -> float:
        """Simulated time [s] of the current frame (frame index / frame_rate)."""
        return self._frame * self.frame_dt

    @property
    def frame(self) -> int:
        return self._frame

    @property
    def space(self) -> pymunk.Space:
        if self._space is None:
            raise RuntimeError("call reset() before using the simulation")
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
        start = self._speed
        n = self.substeps
        step = (target - start) / n
        speeds = [start + step * (k + 0.5) for k in range(n)]
        return self._advance_kinematic(speeds, target, (target - start) * self.frame_rate)

    def step_law(self, law: MotionLaw) -> FrameState:
        """Advance one frame with the crank following ``law`` exactly.

        The kinematic crank turns at the law's speed at each substep midpoint, which integrates
        the angle to second order; the reported speed and acceleration are the law's values at
        the frame instant. Laws are evaluated in vectorised blocks of frames for speed.
        """
        self._require("speed")
        speeds, end_speed, end_acc = self._law_samples(law)
        return self._advance_kinematic(speeds, end_speed, end_acc)

    def step_torque(self, torque: float) -> FrameState:
        """Advance one frame with a constant motor torque [N m] on the crank (``torque`` mode)."""
        self._require("torque")
        torque = _finite("torque", torque)
        crank, coupler, rocker, space, dt = (self._crank, self._coupler, self._rocker,
                                             self._space, self.dt)
        for _ in range(self.substeps - 1):
            crank.torque = torque
            space.step(dt)
        v1, w1 = crank.velocity, crank.angular_velocity
        v2, w2 = coupler.velocity, coupler.angular_velocity
        v3, w3 = rocker.velocity, rocker.angular_velocity
        crank.torque = torque
        space.step(dt)
        self._frame += 1
        nv1, nw1 = crank.velocity, crank.angular_velocity
        nv2, nv3 = coupler.velocity, rocker.velocity
        com_acc = (((nv1.x - v1.x) / dt, (nv1.y - v1.y) / dt),
                   ((nv2.x - v2.x) / dt, (nv2.y - v2.y) / dt),
                   ((nv3.x - v3.x) / dt, (nv3.y - v3.y) / dt))
        alphas = ((nw1 - w1) / dt, (coupler.angular_velocity - w2) / dt,
                  (rocker.angular_velocity - w3) / dt)
        self._speed = nw1
        self._state = self._make_state(com_acc, alphas, crank.angle, nw1, alphas[0],
                                       applied_torque=torque)
        return self._state

    # ------------------------------------------------------------------ internals
    def _require(self, control: str) -> None:
        if self._space is None:
            raise RuntimeError("call reset() before stepping the simulation")
        if self.control != control:
            method = {"speed": "step_speed()/step_law()", "torque": "step_torque()"}[self.control]
            raise RuntimeError(
                f"this simulation has control={self.control!r}; use {method}, or build it with "
                f"control={control!r}"
            )

    def _law_samples(self, law: MotionLaw) -> tuple[list, float, float]:
        frame = self._frame
        cache = self._law_cache
        if law is not self._law or cache is None or not (cache[0] <= frame < cache[0] + _LAW_BLOCK):
            n = self.substeps
            frames = frame + np.arange(_LAW_BLOCK)
            t_mid = (frames[:, None] * n + np.arange(n) + 0.5) * self.dt
            t_end = (frames + 1) * self.frame_dt
            mid = np.asarray(law.speed(t_mid.ravel()), dtype=float).reshape(_LAW_BLOCK, n)
            end_speed = np.asarray(law.speed(t_end), dtype=float)
            end_acc = np.asarray(law.acceleration(t_end), dtype=float)
            if not (np.all(np.isfinite(mid)) and np.all(np.isfinite(end_speed))
                    and np.all(np.isfinite(end_acc))):
                raise ValueError(
                    f"motion law {law!r} returned a non-finite speed or acceleration between "
                    f"t={frame * self.frame_dt:.4f} s and t={t_end[-1]:.4f} s"
                )
            cache = (frame, mid.tolist(), end_speed.tolist(), end_acc.tolist())
            self._law, self._law_cache = law, cache
        i = frame - cache[0]
        return cache[1][i], cache[2][i], cache[3][i]

    def _advance_kinematic(self, speeds: list, end_speed: float, end_acc: float) -> FrameState:
        crank, coupler, rocker, space, dt = (self._crank, self._coupler, self._rocker,
                                             self._space, self.dt)
        for w in speeds[:-1]:
            crank.angular_velocity = w
            space.step(dt)
        v2, w2 = coupler.velocity, coupler.angular_velocity
        v3, w3 = rocker.velocity, rocker.angular_velocity
        crank.angular_velocity = speeds[-1]
        space.step(dt)
        self._frame += 1
        nv2, nv3 = coupler.velocity, rocker.velocity
        angle = crank.angle
        m = self.mechanism
        f1a = m.com_fractions[0] * m.crank_length
        ct, st = math.cos(angle), math.sin(angle)
        w = end_speed
        com_acc = ((f1a * (-end_acc * st - w * w * ct), f1a * (end_acc * ct - w * w * st)),
                   ((nv2.x - v2.x) / dt, (nv2.y - v2.y) / dt),
                   ((nv3.x - v3.x) / dt, (nv3.y - v3.y) / dt))
        alphas = (end_acc, (coupler.angular_velocity - w2) / dt,
                  (rocker.angular_velocity - w3) / dt)
        self._speed = end_speed
        self._state = self._make_state(com_acc, alphas, angle, end_speed, end_acc,
                                       applied_torque=None)
        return self._state

    def _make_state(self, com_acc, alphas, angle, speed, accel, applied_torque) -> FrameState:
        m = self.mechanism
        crank, coupler, rocker = self._crank, self._coupler, self._rocker
        cc, cr, rr = crank.position, coupler.position, rocker.position
        # World positions of every anchor, from each body's own pose.
        ca = crank.local_to_world(self._crank_a_local)
        cp1 = crank.local_to_world(self._crank_p1_local)
        kp1 = coupler.local_to_world(self._coupler_p1_local)
        kp2 = coupler.local_to_world(self._coupler_p2_local)
        rp2 = rocker.local_to_world(self._rocker_p2_local)
        rb = rocker.local_to_world(self._rocker_b_local)
        if self.control == "speed":
            # The kinematic crank's reference point is A; its centre of mass is along the link.
            f1 = m.com_fractions[0]
            c1x, c1y = ca.x + f1 * (cp1.x - ca.x), ca.y + f1 * (cp1.y - ca.y)
        else:
            c1x, c1y = cc.x, cc.y
        arms = {
            "crank_a": (ca.x - c1x, ca.y - c1y),
            "crank_p1": (cp1.x - c1x, cp1.y - c1y),
            "coupler_p1": (kp1.x - cr.x, kp1.y - cr.y),
            "coupler_p2": (kp2.x - cr.x, kp2.y - cr.y),
            "rocker_p2": (rp2.x - rr.x, rp2.y - rr.y),
            "rocker_b": (rb.x - rr.x, rb.y - rr.y),
        }
        fa, f12, f23, fb, tau = solve_newton_euler(m, arms, com_acc, alphas)
        ax_, ay_ = m.pivot_a
        bx, by = m.pivot_b
        loop = max(
            math.hypot(cp1.x - kp1.x, cp1.y - kp1.y),
            math.hypot(kp2.x - rp2.x, kp2.y - rp2.y),
            math.hypot(rb.x - bx, rb.y - by),
            math.hypot(ca.x - ax_, ca.y - ay_),
        )
        return FrameState(
            time=self._frame * self.frame_dt,
            crank_angle=angle,
            crank_speed=speed,
            crank_acceleration=accel,
            reactions=(fa[0], fa[1], fb[0], fb[1]),
            joint_p1=f12,
            joint_p2=f23,
            motor_torque=tau if applied_torque is None else applied_torque,
            p1=((cp1.x + kp1.x) / 2, (cp1.y + kp1.y) / 2),
            p2=((kp2.x + rp2.x) / 2, (kp2.y + rp2.y) / 2),
            loop_closure_error=loop,
        )


def simulate_law(law: MotionLaw, duration: float, *, mechanism: FourBarMechanism | None = None,
                 initial_angle: float = 0.0, **settings) -> dict[str, np.ndarray]:
    """Run a speed-controlled simulation of ``law`` for ``duration`` seconds.

    Returns per-frame arrays (frames 0..n, n = round(duration * frame_rate)): ``time``,
    ``crank`` (angle, speed, acceleration), ``reactions`` (n+1, 4), ``p1``, ``p2`` [m],
    ``motor_torque`` and ``loop_closure_error``.
    """
    duration = _finite("duration", duration)
    if duration <= 0:
        raise ValueError(f"duration={duration} s must be positive")
    sim = FourBarSimulation(mechanism, control="speed", **settings)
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
