"""pymunk model of the slider-crank, the independent check of its closed form.

The same construction as the four-bar's (:mod:`vsensor_env.physics.simulation`, whose module
notes explain the kinematic crank, the time staggering and the fidelity settings): the crank is
a kinematic body placed through its pin P1 along chords (``control="speed"``) or a dynamic body
pinned at A and driven by a motor torque (``control="torque"``). The rod is a dynamic body; the
slider is a dynamic body of infinite moment of inertia (it cannot turn) whose centre, the piston
pin P2, a ``GrooveJoint`` holds on the guide line.

Reactions: each dynamic body's velocity change over the last substep gives its acceleration,
and the closed form's own Newton-Euler elimination
(:func:`vsensor_env.physics.slider_crank.solve_newton_euler`) is solved with those accelerations
and the bodies' own lever arms. ``vsensor bench physics``-style figures (``python -m
vsensor_env.benchmarks.slider_crank``): within 0.01 % RMS of half peak-to-peak of the closed
form over laws the settings were not tuned on.
"""

from __future__ import annotations

import math
from typing import Any

import pymunk
from pymunk._chipmunk_cffi import lib as _cp

from vsensor_env.physics.simulation import (
    DEFAULT_ITERATIONS,
    DEFAULT_SUBSTEPS,
    FrameState,
    PymunkCrankSimulation,
    _finite,
    register_simulation,
)
from vsensor_env.physics.slider_crank import (
    SliderCrankMechanism,
    kinematics,
    solve_newton_euler,
)

__all__ = ["SliderCrankSimulation"]


@register_simulation(SliderCrankMechanism.type)
class SliderCrankSimulation(PymunkCrankSimulation):
    """A pymunk slider-crank stepped one camera frame at a time.

    Arguments:
        mechanism: the slider-crank; defaults to :class:`SliderCrankMechanism`'s defaults.
        frame_rate: frames per second [Hz]; one ``step_*`` call advances one frame.
        substeps: pymunk steps per frame.
        iterations: pymunk solver iterations per step.
        error_bias: pymunk joint error left after one second; 0 corrects it fully each step.
        control: ``"speed"`` (kinematic crank following a speed law) or ``"torque"``.

    :class:`~vsensor_env.physics.simulation.FrameState` ``reactions`` are ``(F_xA, F_yA,
    F_N)`` [N]; ``joint_p1`` is the crank's force on the rod, ``joint_p2`` the rod's on the
    slider. :meth:`reset` must be called first.
    """

    def __init__(
        self,
        mechanism: SliderCrankMechanism | None = None,
        *,
        frame_rate: float = 60.0,
        substeps: int = DEFAULT_SUBSTEPS,
        iterations: int = DEFAULT_ITERATIONS,
        error_bias: float = 0.0,
        control: str = "speed",
    ) -> None:
        self.mechanism = mechanism if mechanism is not None else SliderCrankMechanism()
        if not isinstance(self.mechanism, SliderCrankMechanism):
            raise ValueError(f"mechanism={mechanism!r} must be a SliderCrankMechanism")
        self._init_settings(frame_rate, substeps, iterations, error_bias, control)
        m = self.mechanism
        a, f1 = m.crank_length, m.com_fractions[0]
        l, f2 = m.rod_length, m.com_fractions[1]
        self._k_p1, self._k_p2 = -f2 * l, (1.0 - f2) * l  # rod anchors, from its centre
        self._c_a, self._c_p1 = -f1 * a, (1.0 - f1) * a  # dynamic crank, from its centre

    # ------------------------------------------------------------------ copies
    _CFFI_HANDLES = ("_cp_space", "_cp_crank", "_cp_rod", "_cp_slider")

    def __getstate__(self) -> dict[str, Any]:
        """Pickle and deepcopy support, as the four-bar's (its joints restart cold)."""
        if self._space is not None:
            self._restart_joints()
        return {k: v for k, v in self.__dict__.items() if k not in self._CFFI_HANDLES}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self._space is not None:
            self._bind()

    def _bind(self) -> None:
        self._cp_space = self._space._space
        self._cp_crank, self._cp_rod = self._crank._body, self._rod._body
        self._cp_slider = self._slider._body

    def _restart_joints(self) -> None:
        space = self._space
        old = list(space.constraints)
        space.remove(*old)
        space.add(*self._joints())

    def _joints(self) -> list[pymunk.Constraint]:
        m, static = self.mechanism, self._space.static_body
        ux, uy = m.guide_direction
        nx, ny = m.guide_normal
        e, reach = m.offset, 2.0 * (m.rod_length + m.crank_length)
        crank_p1 = (0.0, 0.0) if self.control == "speed" else (self._c_p1, 0.0)
        joints = [
            pymunk.PivotJoint(self._crank, self._rod, crank_p1, (self._k_p1, 0.0)),
            pymunk.PivotJoint(self._rod, self._slider, (self._k_p2, 0.0), (0.0, 0.0)),
            # The guide line s u + e n, longer than the stroke on both sides.
            pymunk.GrooveJoint(
                static,
                self._slider,
                (-reach * ux + e * nx, -reach * uy + e * ny),
                (reach * ux + e * nx, reach * uy + e * ny),
                (0.0, 0.0),
            ),
        ]
        if self.control == "torque":
            joints.append(pymunk.PivotJoint(static, self._crank, (0.0, 0.0), (self._c_a, 0.0)))
        for joint in joints:
            joint.error_bias = self.error_bias
        return joints

    # ------------------------------------------------------------------ building
    def reset(
        self, crank_angle: float = 0.0, crank_speed: float = 0.0, crank_acceleration: float = 0.0
    ) -> FrameState:
        """Build a fresh pymunk space assembled at the given crank state (bodies moving with
        the velocities it implies, half a substep ahead in speed control); time restarts at 0."""
        angle = _finite("crank_angle", crank_angle)
        speed = _finite("crank_speed", crank_speed)
        accel = _finite("crank_acceleration", crank_acceleration)
        self.check_speed(speed, what="crank_speed")
        m, h = self.mechanism, self.dt
        kin = kinematics(m, angle, speed, accel)
        if self.control == "speed":
            half = kinematics(
                m, angle + 0.5 * h * speed + 0.125 * h * h * accel, speed + 0.5 * h * accel, accel
            )
        else:
            half = kin
        space = pymunk.Space()
        space.gravity = m.gravity
        space.iterations = self.iterations
        a = m.crank_length
        if self.control == "speed":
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
        rod = pymunk.Body(m.masses[1], m.inertias[1])
        rod.position = tuple(kin.com_pos[1])
        rod.angle = float(kin.rod_angle)
        rod.velocity = tuple(half.com_vel[1])
        rod.angular_velocity = float(half.rod_speed)
        slider = pymunk.Body(m.masses[2], math.inf)  # the guide holds its rotation
        slider.position = tuple(kin.p2)
        slider.velocity = tuple(half.com_vel[2])
        self._space, self._crank, self._rod, self._slider = space, crank, rod, slider
        space.add(crank, rod, slider, *self._joints())
        self._bind()
        self._frame = 0
        self._theta, self._speed, self._accel = angle, speed, accel
        self._law = None
        self._law_cache = None
        acc = kin.com_acc
        self._state = self._make_state(
            tuple(acc[0]),
            tuple(acc[1]),
            tuple(acc[2]),
            accel,
            float(kin.rod_acceleration),
            angle,
            speed,
            accel,
            None,
        )
        return self._state

    # ------------------------------------------------------------------ stepping
    def step_torque(self, torque: float) -> FrameState:
        """Advance one frame with a constant motor torque [N m] on the crank (``torque`` mode)."""
        self._require("torque")
        torque = _finite("torque", torque)
        sp, h, step, set_torque = self._cp_space, self.dt, _cp.cpSpaceStep, _cp.cpBodySetTorque
        cb, rb, sb = self._cp_crank, self._cp_rod, self._cp_slider
        get_v, get_w = _cp.cpBodyGetVelocity, _cp.cpBodyGetAngularVelocity
        for _ in range(self.substeps - 1):
            set_torque(cb, torque)  # pymunk clears body torques after every step
            step(sp, h)
        v1, w1, v2, w2, v3 = get_v(cb), get_w(cb), get_v(rb), get_w(rb), get_v(sb)
        set_torque(cb, torque)
        step(sp, h)
        self._frame += 1
        nv1, nw1, nv2, nv3 = get_v(cb), get_w(cb), get_v(rb), get_v(sb)
        al1 = (nw1 - w1) / h
        speed = 0.5 * (w1 + nw1)
        self._speed, self._accel = speed, al1
        self._state = self._make_state(
            ((nv1.x - v1.x) / h, (nv1.y - v1.y) / h),
            ((nv2.x - v2.x) / h, (nv2.y - v2.y) / h),
            ((nv3.x - v3.x) / h, (nv3.y - v3.y) / h),
            al1,
            (get_w(rb) - w2) / h,
            _cp.cpBodyGetAngle(cb),
            speed,
            al1,
            torque,
        )
        return self._state

    def _run_crank(
        self, plan: tuple[list, list], theta_end: float, end_speed: float, end_acc: float
    ) -> FrameState:
        """Step one frame with the kinematic crank placed per ``plan`` (see the four-bar's)."""
        sp, h, step = self._cp_space, self.dt, _cp.cpSpaceStep
        cb, rb, sb = self._cp_crank, self._cp_rod, self._cp_slider
        set_p, set_v = _cp.cpBodySetPosition, _cp.cpBodySetVelocity
        get_v, get_w = _cp.cpBodyGetVelocity, _cp.cpBodyGetAngularVelocity
        pos, vel = plan
        last = len(pos) - 1
        for p, v in zip(pos[:last], vel[:last]):
            set_p(cb, p)
            set_v(cb, v)
            step(sp, h)
        v2, w2, v3 = get_v(rb), get_w(rb), get_v(sb)
        set_p(cb, pos[last])
        set_v(cb, vel[last])
        step(sp, h)
        _cp.cpBodySetAngle(cb, theta_end)
        _cp.cpBodySetAngularVelocity(cb, end_speed)
        self._frame += 1
        self._theta, self._speed, self._accel = theta_end, end_speed, end_acc
        nv2, nv3 = get_v(rb), get_v(sb)
        f1a = self.mechanism.com_fractions[0] * self.mechanism.crank_length
        ct, st, w = math.cos(theta_end), math.sin(theta_end), end_speed
        self._state = self._make_state(
            (f1a * (-end_acc * st - w * w * ct), f1a * (end_acc * ct - w * w * st)),
            ((nv2.x - v2.x) / h, (nv2.y - v2.y) / h),
            ((nv3.x - v3.x) / h, (nv3.y - v3.y) / h),
            end_acc,
            (get_w(rb) - w2) / h,
            theta_end,
            end_speed,
            end_acc,
            None,
        )
        return self._state

    def _make_state(
        self, acc1, acc2, acc3, al1, al2, angle, speed, accel, applied_torque
    ) -> FrameState:
        m = self.mechanism
        get_p, get_a = _cp.cpBodyGetPosition, _cp.cpBodyGetAngle
        rp, rth = get_p(self._cp_rod), get_a(self._cp_rod)
        rc, rs = math.cos(rth), math.sin(rth)
        k1x, k1y = self._k_p1 * rc, self._k_p1 * rs  # rod P1 arm
        k2x, k2y = self._k_p2 * rc, self._k_p2 * rs  # rod P2 arm
        cp, cth = get_p(self._cp_crank), get_a(self._cp_crank)
        cc, cs = math.cos(cth), math.sin(cth)
        if self.control == "speed":  # reference point P1 (module notes of the four-bar)
            a, f1 = m.crank_length, m.com_fractions[0]
            p1x, p1y = cp.x, cp.y
            ax, ay = p1x - a * cc, p1y - a * cs
            cax, cay = -f1 * a * cc, -f1 * a * cs
            c1x, c1y = (1.0 - f1) * a * cc, (1.0 - f1) * a * cs
        else:
            cax, cay = self._c_a * cc, self._c_a * cs
            c1x, c1y = self._c_p1 * cc, self._c_p1 * cs
            ax, ay = cp.x + cax, cp.y + cay
            p1x, p1y = cp.x + c1x, cp.y + c1y
        arms = {"crank_a": (cax, cay), "crank_p1": (c1x, c1y), "rod_p1": (k1x, k1y),
                "rod_p2": (k2x, k2y)}  # fmt: skip
        fa, f12, f23, fn, tau = solve_newton_euler(m, arms, (acc1, acc2, acc3), (al1, al2))
        q1x, q1y = rp.x + k1x, rp.y + k1y  # rod's end of P1
        q2x, q2y = rp.x + k2x, rp.y + k2y  # rod's end of P2
        sp = get_p(self._cp_slider)
        nx, ny = m.guide_normal
        loop = max(
            math.hypot(p1x - q1x, p1y - q1y),
            math.hypot(q2x - sp.x, q2y - sp.y),
            abs(nx * sp.x + ny * sp.y - m.offset),  # off the guide line
            math.hypot(ax, ay),  # A is the origin
        )
        return FrameState(
            self._frame * self.frame_dt,
            angle,
            speed,
            accel,
            (fa[0], fa[1], fn),
            f12,
            f23,
            tau if applied_torque is None else applied_torque,
            (0.5 * (p1x + q1x), 0.5 * (p1y + q1y)),
            (0.5 * (q2x + sp.x), 0.5 * (q2y + sp.y)),
            loop,
        )
