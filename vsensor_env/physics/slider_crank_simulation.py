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
and the bodies' own lever arms. ``vsensor perf physics``-style figures (``python -m
vsensor_env.benchmarks.slider_crank``): within 0.01 % RMS of half peak-to-peak of the closed
form over laws the settings were not tuned on.
"""

from __future__ import annotations

import math
from typing import Any

import pymunk
from pymunk._chipmunk_cffi import lib as _cp

from vsensor_env.physics.simulation import (
    FrameState,
    PymunkCrankSimulation,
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
    """A pymunk slider-crank stepped one camera frame at a time (the arguments of
    :class:`~vsensor_env.physics.simulation.PymunkCrankSimulation`, which does the stepping).

    :class:`~vsensor_env.physics.simulation.FrameState` ``reactions`` are ``(F_xA, F_yA,
    F_N)`` [N]; ``joint_p1`` is the crank's force on the rod, ``joint_p2`` the rod's on the
    slider. :meth:`reset` must be called first.
    """

    mechanism_type = SliderCrankMechanism
    _kinematics = staticmethod(kinematics)

    def _init_anchors(self) -> None:
        m = self.mechanism
        a, f1 = m.crank_length, m.com_fractions[0]
        l, f2 = m.rod_length, m.com_fractions[1]
        self._k_p1, self._k_p2 = -f2 * l, (1.0 - f2) * l  # rod anchors, from its centre
        self._c_a, self._c_p1 = -f1 * a, (1.0 - f1) * a  # dynamic crank, from its centre

    def _link_bodies(self, kin: Any, half: Any) -> list[tuple[float, float, float, float, float]]:
        """The rod, and the slider, whose infinite moment of inertia lets the guide hold its
        rotation (its centre of mass is the piston pin P2)."""
        m = self.mechanism
        return [
            (m.masses[1], m.inertias[1], float(kin.rod_angle), float(half.rod_speed),
             float(kin.rod_acceleration)),
            (m.masses[2], math.inf, 0.0, 0.0, 0.0),
        ]  # fmt: skip

    def _joints(self) -> list[pymunk.Constraint]:
        m, static, crank = self.mechanism, self._space.static_body, self._crank
        rod, slider = self._links
        ux, uy = m.guide_direction
        nx, ny = m.guide_normal
        e, reach = m.offset, 2.0 * (m.rod_length + m.crank_length)
        crank_p1 = (0.0, 0.0) if self.control == "speed" else (self._c_p1, 0.0)
        joints = [
            pymunk.PivotJoint(crank, rod, crank_p1, (self._k_p1, 0.0)),
            pymunk.PivotJoint(rod, slider, (self._k_p2, 0.0), (0.0, 0.0)),
            # The guide line s u + e n, longer than the stroke on both sides.
            pymunk.GrooveJoint(
                static,
                slider,
                (-reach * ux + e * nx, -reach * uy + e * ny),
                (reach * ux + e * nx, reach * uy + e * ny),
                (0.0, 0.0),
            ),
        ]
        if self.control == "torque":
            joints.append(pymunk.PivotJoint(static, crank, (0.0, 0.0), (self._c_a, 0.0)))
        for joint in joints:
            joint.error_bias = self.error_bias
        return joints

    def _make_state(self, acc, alpha, angle, speed, accel, applied_torque) -> FrameState:
        m = self.mechanism
        get_p, get_a = _cp.cpBodyGetPosition, _cp.cpBodyGetAngle
        rod, slider = self._cp_links
        rp, rth = get_p(rod), get_a(rod)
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
        fa, f12, f23, fn, tau = solve_newton_euler(m, arms, acc, alpha[:2])
        q1x, q1y = rp.x + k1x, rp.y + k1y  # rod's end of P1
        q2x, q2y = rp.x + k2x, rp.y + k2y  # rod's end of P2
        sp = get_p(slider)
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
