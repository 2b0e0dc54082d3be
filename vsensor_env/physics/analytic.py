"""Analytic four-bar physics, batched over N linkages of one mechanism (the vector-env fast path).

Model. The four-bar has one degree of freedom, the crank angle ``theta``. Everything at a frame
instant follows from the crank state ``(theta, w, alpha)`` through the closed form of
:mod:`~vsensor_env.physics.dynamics`: joint positions from the loop closure, link velocities and
accelerations from its derivatives, the nine Newton-Euler unknowns (ground reactions, joint forces,
driving torque) by elimination. There are no joints to drift apart: the loop closure error is zero
by construction.

* ``control="speed"``: the crank is kinematic and follows the command exactly as
  ``FourBarSimulation.step_speed`` makes
  it: the speed ramps linearly from its current value to the target over the frame, the angle is
  the ramp's exact integral ``theta + T (w_0 + w_1) / 2``, and the reported acceleration is the
  ramp's slope ``(w_1 - w_0) / T`` (the left limit at the frame instant). The reactions are
  ``dynamics.inverse_dynamics`` at that state. No time stepping happens, so the
  result is exact to rounding; pymunk's substeps approximate the same thing.
* ``control="torque"``: the crank obeys ``M(theta) alpha + C(theta) w^2 + G(theta) = tau``
  (``dynamics.crank_equation``: the inverse dynamics is linear in ``alpha`` and in
  ``w^2`` at a fixed angle, so ``M`` is the torque per unit acceleration, ``G`` the torque at rest
  and ``C`` the torque per unit squared speed, without a formula of their own). The torque is
  constant over the frame. ``(theta, w)`` is integrated by classical Runge-Kutta (RK4) with
  ``substeps`` equal steps per frame: explicit, 4 evaluations per step, global error O(h^4), and
  the energy of a free linkage drifts at least as fast down (h^4 to h^5 measured, see
  ``tests/test_analytic.py``). A symplectic scheme would bound the energy error for ever, but with
  ``M(theta)`` (a non-separable Hamiltonian) it is implicit, or explicit and of order 1 like
  pymunk's; frames are short and a controller acts every frame, so accuracy per evaluation wins.
  With 4 steps per 60 Hz frame the reactions under PD control are within 0.0016 % RMS of a
  32-step solution at 2 rev/s, 0.02 % at 4 rev/s and 0.1 % at 6 rev/s (the error grows as
  ``(w h)^4``; raise ``substeps`` for faster cranks: 8 give 0.01 % at 6 rev/s). At the frame
  instant the acceleration and every force come from the closed form
  (``dynamics.forward_dynamics``), so the reported state satisfies the inverse
  dynamics with the applied torque exactly.

  pymunk in torque mode converges to this trajectory at first order in its substep (symplectic
  Euler): under the same PD loop at 2 rev/s its reactions are up to 1.3 % RMS off (worst
  component) at its default 20 substeps, 0.08 % at 320, and the Richardson extrapolation of 160
  and 320 substeps is within 0.003 % (``vsensor perf analytic``). pymunk's 0.08 % figure is
  the consistency of its reactions with its own crank state, not the accuracy of the
  trajectory.

Inside the RK4 stages ``1/M``, ``C/M`` and ``G/M`` are read from a per-mechanism table of
:data:`TABLE_SIZE` angles over a revolution, sampled from ``crank_equation`` and interpolated
linearly (relative error below 4e-7; the reactions under PD control move by 2e-5 % RMS, a
hundred times below the scheme's error at 4 steps). A stage then costs about ten array operations
instead of a closed-form pass: a torque step at N = 1024 takes 0.8 ms instead of 5 ms. 2^14
angles (0.8 MB) stay in a core's L2 cache; 2^16 were 35 % slower for a 20 times smaller error
that nothing needs. The table only steers the integration; what is reported is the closed form.

Which backend where. ``FourBarSimulation`` (pymunk) stays the single
env's default: it is an independent multibody model, the check that the closed form and the
sensors built on it are right. This module is exact for the kinematic crank and is the fast path
for vector envs and dataset generation: :class:`AnalyticBatch` steps N linkages per numpy call
(the physics of :mod:`vsensor_env.envs.vector`), :class:`AnalyticSimulation` is one linkage
behind ``FourBarSimulation``'s interface (``FourBarVisionEnv(physics="analytic")``; its
:meth:`~AnalyticSimulation.step_speeds` computes a whole run of speed commands in one pass, the
fast path of ``step_many``), and env ``i`` of a batch equals an :class:`AnalyticSimulation`
driven with the same commands, bit for bit. One linkage as arrays of one costs numpy's
per-call overhead: the single analytic env is slower than pymunk's (about 6k against 17k
steps/s); it is the vector env's reference, not a speed path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from vsensor_env.physics.joints import crank_equation, forward_dynamics, inverse_dynamics
from vsensor_env.physics.linkage import linkage_types
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import MotionLaw
from vsensor_env.physics.simulation import (
    CONTROLS,
    DEFAULT_SUBSTEPS,
    FrameSimulation,
    FrameState,
    SimulationUsageError,
    _finite,
)

__all__ = [
    "DEFAULT_TORQUE_SUBSTEPS",
    "TABLE_SIZE",
    "AnalyticBatch",
    "AnalyticSimulation",
    "BatchState",
    "rk4_crank",
    "table_acceleration",
]

#: RK4 steps per frame in torque control (see the module notes).
DEFAULT_TORQUE_SUBSTEPS = 4
#: Angles per revolution of the crank-equation table used inside the RK4 stages (a power of 2).
TABLE_SIZE = 1 << 14


@dataclass(frozen=True, slots=True)
class BatchState:
    """The state of N linkages at their frame instants; :class:`FrameState`'s fields as arrays.

    Shapes: ``time``, ``crank_angle``, ``crank_speed``, ``crank_acceleration``, ``motor_torque``
    and ``loop_closure_error`` (N,); ``reactions`` (N, 4) ``[F_xA, F_yA, F_xB, F_yB]`` [N];
    ``joint_p1``, ``joint_p2`` (N, 2) the forces of the crank on the coupler and of the coupler
    on the rocker [N]; ``p1``, ``p2`` (N, 2) the joint positions [m]. SI units. A new object per
    step: arrays handed out earlier are never overwritten.
    """

    time: np.ndarray
    crank_angle: np.ndarray
    crank_speed: np.ndarray
    crank_acceleration: np.ndarray
    reactions: np.ndarray
    joint_p1: np.ndarray
    joint_p2: np.ndarray
    motor_torque: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    loop_closure_error: np.ndarray

    @classmethod
    def from_frames(cls, states: list[FrameState], *, n_reactions: int = 0) -> BatchState:
        """Stack :class:`FrameState` records (e.g. ``n`` frames of one linkage) along axis 0;
        ``n_reactions`` is the reactions' width when ``states`` is empty."""
        n = len(states)

        def col(name: str, width: int = 0) -> np.ndarray:
            arr = np.array([getattr(s, name) for s in states], dtype=float)
            return arr.reshape((n, width) if width else (n,))

        return cls(
            col("time"),
            col("crank_angle"),
            col("crank_speed"),
            col("crank_acceleration"),
            col("reactions", len(states[0].reactions) if states else n_reactions),
            col("joint_p1", 2),
            col("joint_p2", 2),
            col("motor_torque"),
            col("p1", 2),
            col("p2", 2),
            col("loop_closure_error"),
        )

    def frame_state(self, index: int) -> FrameState:
        """Linkage ``index`` as a :class:`FrameState` of Python floats."""
        i = int(index)
        return FrameState(
            float(self.time[i]),
            float(self.crank_angle[i]),
            float(self.crank_speed[i]),
            float(self.crank_acceleration[i]),
            tuple(self.reactions[i].tolist()),
            tuple(self.joint_p1[i].tolist()),
            tuple(self.joint_p2[i].tolist()),
            float(self.motor_torque[i]),
            tuple(self.p1[i].tolist()),
            tuple(self.p2[i].tolist()),
            float(self.loop_closure_error[i]),
        )


@lru_cache(maxsize=16)
def _crank_table(mechanism: FourBarMechanism, size: int) -> tuple[np.ndarray, ...]:
    """``1/M``, ``C/M``, ``G/M`` at ``size`` angles over a revolution and their increments to
    the next angle: value and slope arrays for linear interpolation, read-only."""
    theta = np.arange(size + 1) * (2.0 * math.pi / size)
    inertia, gravity = crank_equation(mechanism, theta, 0.0)
    coriolis = crank_equation(mechanism, theta, 1.0)[1] - gravity
    out = []
    for column in (1.0 / inertia, coriolis / inertia, gravity / inertia):
        for arr in (column[:-1].copy(), np.diff(column)):
            arr.flags.writeable = False
            out.append(arr)
    return tuple(out)


def _positive_int(name: str, value) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer, float))
        or value != int(value)
        or value < 1
    ):
        raise ValueError(f"{name}={value!r} must be a positive integer")
    return int(value)


class AnalyticBatch:
    """N linkages of one mechanism stepped one camera frame per call, with arrays of shape (N,).

    Arguments:
        mechanism: the linkage; defaults to :class:`FourBarMechanism`'s defaults.
        num_envs: N, the number of linkages.
        frame_rate: frames per second [Hz]; one ``step_*`` call advances every linkage a frame.
        substeps: RK4 steps per frame in torque control (default
            :data:`DEFAULT_TORQUE_SUBSTEPS`); speed control is exact and does not use it.
        control: ``"speed"`` (kinematic crank following per-frame speed commands) or
            ``"torque"`` (motor torque on the crank).

    :meth:`reset` must come first; stepping before it, or with the other control mode's method,
    raises ``SimulationUsageError``. Commands are arrays of shape
    (N,) (a scalar applies to all); non-finite values and other shapes raise ``ValueError``.
    """

    def __init__(
        self,
        mechanism: FourBarMechanism | None = None,
        *,
        num_envs: int,
        frame_rate: float = 60.0,
        substeps: int | None = None,
        control: str = "speed",
    ) -> None:
        self.mechanism = mechanism if mechanism is not None else FourBarMechanism()
        if getattr(type(self.mechanism), "type", None) not in linkage_types():
            raise ValueError(f"mechanism={mechanism!r} must be a linkage ({linkage_types()})")
        self.num_envs = _positive_int("num_envs", num_envs)
        frame_rate = _finite("frame_rate", frame_rate)
        if frame_rate <= 0:
            raise ValueError(f"frame_rate={frame_rate} Hz must be positive")
        if control not in CONTROLS:
            raise ValueError(f"control={control!r} must be one of {CONTROLS}")
        self.substeps = _positive_int(
            "substeps", DEFAULT_TORQUE_SUBSTEPS if substeps is None else substeps
        )
        self.frame_rate = frame_rate
        self.control = control
        self.frame_dt = 1.0 / frame_rate
        self.dt = self.frame_dt / self.substeps
        self._state: BatchState | None = None
        self._frame = np.zeros(self.num_envs, dtype=np.int64)
        self._zeros = np.zeros(self.num_envs)
        self._zeros.flags.writeable = False
        self._table = _crank_table(self.mechanism, TABLE_SIZE) if control == "torque" else None

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> BatchState:
        """The state of every linkage at its current frame instant."""
        if self._state is None:
            raise SimulationUsageError("call reset() before using the simulation")
        return self._state

    @property
    def time(self) -> np.ndarray:
        """Simulated time [s] of each linkage's current frame (frame index / frame_rate), (N,)."""
        return self._frame * self.frame_dt

    @property
    def frame(self) -> np.ndarray:
        """Frames since each linkage's last reset, (N,) integers (a copy)."""
        return self._frame.copy()

    # ------------------------------------------------------------------ API
    def reset(
        self, crank_angle=0.0, crank_speed=0.0, crank_acceleration=0.0, *, mask=None
    ) -> BatchState:
        """Put the linkages at the given crank states [rad, rad/s, rad/s^2] and time 0.

        Arrays of shape (N,) or scalars. With ``mask`` (booleans, shape (N,)) only the linkages
        where it is true are reset, the others keep their state and time untouched (the values
        of the arrays where ``mask`` is false are ignored). In torque mode
        ``crank_acceleration`` only sets the reported state, as in ``FourBarSimulation``.
        """
        angle = self._commands("crank_angle", crank_angle)
        speed = self._commands("crank_speed", crank_speed)
        accel = self._commands("crank_acceleration", crank_acceleration)
        if mask is None:
            self._frame = np.zeros(self.num_envs, dtype=np.int64)
            self._state = self._solve(angle, speed, accel)
            return self._state
        if self._state is None:
            raise SimulationUsageError("reset() without a mask must come first")
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != (self.num_envs,):
            raise ValueError(
                f"mask must be booleans of shape ({self.num_envs},), got {mask.dtype} "
                f"of shape {mask.shape}"
            )
        old = self._state
        self._frame = np.where(mask, 0, self._frame)
        fresh = self._solve(angle, speed, accel)
        column = mask[:, None]
        self._state = BatchState(
            *(
                np.where(column if new.ndim == 2 else mask, new, prev)
                for new, prev in zip(_fields(fresh), _fields(old))
            )
        )
        return self._state

    def step_speed(self, target_speeds) -> BatchState:
        """Advance one frame while each crank speed ramps linearly to its target [rad/s], (N,).

        The acceleration is constant over the frame, ``(target - speed) * frame_rate``, and the
        state at the frame instant reports it (the left limit, as ``FourBarSimulation``).
        """
        self._require("speed")
        target = self._commands("target_speed", target_speeds)
        start = self._state.crank_speed
        accel = (target - start) * self.frame_rate
        angle = self._state.crank_angle + (0.5 * self.frame_dt) * (start + target)
        self._frame += 1
        self._state = self._solve(angle, target, accel)
        return self._state

    def step_kinematic(self, crank_angle, crank_speed, crank_acceleration) -> BatchState:
        """Advance one frame to a prescribed crank state at the new frame instant (speed control).

        The general kinematic drive that :meth:`step_speed` specialises; e.g. a motion law's
        integrated angle, speed and acceleration. Arrays of shape (N,) or scalars, SI units.
        """
        self._require("speed")
        angle = self._commands("crank_angle", crank_angle)
        speed = self._commands("crank_speed", crank_speed)
        accel = self._commands("crank_acceleration", crank_acceleration)
        self._frame += 1
        self._state = self._solve(angle, speed, accel)
        return self._state

    def step_torque(self, torques) -> BatchState:
        """Advance one frame with a constant motor torque [N m] on each crank, (N,).

        RK4 over ``substeps`` steps; the reported acceleration is the closed-form forward
        dynamics at the frame instant, and ``motor_torque`` the applied torque.
        """
        self._require("torque")
        tau = self._commands("torque", torques)
        theta, speed = self._state.crank_angle, self._state.crank_speed
        # A blow-up is reported below as one error, not as numpy's overflow warnings.
        with np.errstate(over="ignore", invalid="ignore"):
            theta, speed = self._rk4(theta, speed, tau)
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(speed))):
            bad = np.flatnonzero(~(np.isfinite(theta) & np.isfinite(speed)))
            raise FloatingPointError(
                f"the crank state of linkages {bad[:5].tolist()} overflowed; torques that large "
                f"need more substeps than {self.substeps} per frame"
            )
        alpha, forces = forward_dynamics(self.mechanism, theta, speed, tau)
        self._frame += 1
        self._state = self._pack(theta, speed, alpha, forces, tau)
        return self._state

    # ------------------------------------------------------------------ internals
    def _require(self, control: str) -> None:
        if self._state is None:
            raise SimulationUsageError("call reset() before stepping the simulation")
        if self.control != control:
            method = {"speed": "step_speed()/step_kinematic()", "torque": "step_torque()"}
            raise SimulationUsageError(
                f"this simulation has control={self.control!r}; use {method[self.control]}, or "
                f"build it with control={control!r}"
            )

    def _commands(self, name: str, value) -> np.ndarray:
        """``value`` as a finite float array of shape (N,), a copy; a scalar is repeated."""
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"{name}={value!r} must be numbers of shape ({self.num_envs},)"
            ) from exc
        if arr.shape != (self.num_envs,):
            if arr.ndim != 0:
                raise ValueError(
                    f"{name} has shape {arr.shape}; expected ({self.num_envs},) or a scalar"
                )
            arr = np.full(self.num_envs, float(arr))
        finite = np.isfinite(arr)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            raise ValueError(
                f"{name} must be finite; got {arr[bad[:5]].tolist()} at indices {bad[:5].tolist()}"
            )
        return arr

    def _solve(self, angle: np.ndarray, speed: np.ndarray, accel: np.ndarray) -> BatchState:
        return self._pack(
            angle, speed, accel, inverse_dynamics(self.mechanism, angle, speed, accel)
        )

    def _pack(self, angle, speed, accel, forces, applied_torque=None, *, frames=None) -> BatchState:
        """The state of the envs at their current frames, or along time at ``frames`` (n,)."""
        return BatchState(
            (self._frame if frames is None else frames) * self.frame_dt,
            angle,
            speed,
            accel,
            forces.reactions,
            forces.joint_p1,
            forces.joint_p2,
            forces.torque if applied_torque is None else applied_torque,
            forces.p1,
            forces.p2,
            self._zeros if frames is None else np.zeros(frames.size),
        )

    def _rk4(self, theta, speed, tau):
        """``substeps`` RK4 steps of the crank equation; returns the new angle and speed."""
        return rk4_crank(self._table, theta, speed, tau, h=self.dt, substeps=self.substeps)


def rk4_crank(table: tuple, theta, speed, tau, *, h: float, substeps: int) -> tuple:
    """``substeps`` RK4 steps of ``h`` [s] of the crank equation under a constant torque, the
    accelerations read from ``table`` (:func:`_crank_table`); numpy arrays or torch tensors
    (the torch vector env). Returns the new angle [rad] and speed [rad/s]."""
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(substeps):
        a1 = table_acceleration(table, theta, speed, tau)
        w2 = speed + half * a1
        a2 = table_acceleration(table, theta + half * speed, w2, tau)
        w3 = speed + half * a2
        a3 = table_acceleration(table, theta + half * w2, w3, tau)
        w4 = speed + h * a3
        a4 = table_acceleration(table, theta + h * w3, w4, tau)
        theta = theta + sixth * (speed + 2.0 * (w2 + w3) + w4)
        speed = speed + sixth * (a1 + 2.0 * (a2 + a3) + a4)
    return theta, speed


def table_acceleration(table: tuple, theta, speed, tau):
    """``(tau - C w^2 - G) / M`` from the interpolated crank-equation table (numpy arrays, or
    torch tensors with the table on their device)."""
    inv_m, d_inv_m, c_m, d_c_m, g_m, d_g_m = table
    u = theta * (TABLE_SIZE / (2.0 * math.pi))
    if isinstance(u, np.ndarray):
        cell = np.floor(u)
        i = cell.astype(np.int64)
    else:  # a torch tensor
        cell = u.floor()
        i = cell.long()
    frac = u - cell
    i &= TABLE_SIZE - 1  # periodic; two's complement makes this right for negative angles
    m = inv_m.take(i) + frac * d_inv_m.take(i)
    c = c_m.take(i) + frac * d_c_m.take(i)
    g = g_m.take(i) + frac * d_g_m.take(i)
    return tau * m - (c * (speed * speed) + g)


def _fields(state: BatchState) -> tuple:
    return tuple(getattr(state, f.name) for f in fields(BatchState))


class AnalyticSimulation(FrameSimulation):
    """One analytic linkage behind ``FourBarSimulation``'s interface.

    A batch of one (:class:`AnalyticBatch`), so a single env on this backend equals env ``i`` of a
    vector env bit for bit. ``substeps``: RK4 steps per frame in torque control (default
    :data:`DEFAULT_TORQUE_SUBSTEPS`); in speed control the midpoint-rule steps with which
    :meth:`step_law` integrates a law's speed (default ``DEFAULT_SUBSTEPS``, as
    ``FourBarSimulation``, which puts the crank at the same angle). :meth:`step_speed` is exact.
    """

    def __init__(
        self,
        mechanism: FourBarMechanism | None = None,
        *,
        frame_rate: float = 60.0,
        substeps: int | None = None,
        control: str = "speed",
    ) -> None:
        if substeps is None:
            substeps = DEFAULT_SUBSTEPS if control == "speed" else DEFAULT_TORQUE_SUBSTEPS
        self._batch = AnalyticBatch(
            mechanism, num_envs=1, frame_rate=frame_rate, substeps=substeps, control=control
        )
        b = self._batch
        self.mechanism, self.frame_rate, self.control = b.mechanism, b.frame_rate, b.control
        self.substeps, self.frame_dt, self.dt = b.substeps, b.frame_dt, b.dt
        self._state: FrameState | None = None

    @property
    def frame(self) -> int:
        return int(self._batch._frame[0])

    @property
    def speed_limit(self) -> float:
        """The fastest crank speed [rad/s] resolved: any in speed control, where the crank
        angle is integrated in closed form; in torque control that of the RK4 substep."""
        return math.inf if self.control == "speed" else super().speed_limit

    def reset(
        self, crank_angle: float = 0.0, crank_speed: float = 0.0, crank_acceleration: float = 0.0
    ) -> FrameState:
        """Put the linkage at the given crank state [rad, rad/s, rad/s^2]; time restarts at 0."""
        values = [
            _finite(name, v)
            for name, v in (
                ("crank_angle", crank_angle),
                ("crank_speed", crank_speed),
                ("crank_acceleration", crank_acceleration),
            )
        ]
        return self._keep(self._batch.reset(*values))

    def step_speed(self, target_speed: float) -> FrameState:
        """Advance one frame while the crank speed ramps linearly to ``target_speed`` [rad/s]."""
        self._batch._require("speed")
        return self._keep(self._batch.step_speed(_finite("target_speed", target_speed)))

    def step_torque(self, torque: float) -> FrameState:
        """Advance one frame with a constant motor torque [N m] on the crank."""
        self._batch._require("torque")
        return self._keep(self._batch.step_torque(_finite("torque", torque)))

    def step_speeds(self, target_speeds) -> BatchState:
        """``n`` frames of :meth:`step_speed` at once, for per-frame targets (n,) [rad/s].

        The commands are known in advance, so the angles are one cumulative sum of the ramp
        integrals and the forces one closed-form pass over the n frame instants. Returns the
        n states as a :class:`BatchState` along time (frame after frame), bit for bit the
        states of n :meth:`step_speed` calls, and leaves the linkage at the last one.
        """
        b = self._batch
        b._require("speed")
        target = np.array(target_speeds, dtype=float).reshape(-1)
        finite = np.isfinite(target)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            raise ValueError(
                f"target_speeds must be finite; got {target[bad[:5]].tolist()} at frames "
                f"{bad[:5].tolist()}"
            )
        n = target.size
        if n == 0:
            return BatchState.from_frames([], n_reactions=len(self.mechanism.reaction_names))
        start = np.empty(n)
        start[0] = b.state.crank_speed[0]
        start[1:] = target[:-1]
        accel = (target - start) * b.frame_rate
        # The same additions, in the same order, as n calls of AnalyticBatch.step_speed.
        increments = (0.5 * b.frame_dt) * (start + target)
        increments[0] += b.state.crank_angle[0]
        angle = np.add.accumulate(increments)
        frames = b._frame[0] + 1 + np.arange(n)
        forces = inverse_dynamics(self.mechanism, angle, target, accel)
        states = b._pack(angle, target, accel, forces, frames=frames)
        b._frame = frames[-1:].copy()
        b._state = BatchState(*(arr[-1:] for arr in _fields(states)))
        self._state = states.frame_state(n - 1)
        return states

    def step_law(self, law: MotionLaw) -> FrameState:
        """Advance one frame with the crank following ``law``: the angle integrates the law's
        speed at ``substeps`` midpoints (as ``FourBarSimulation.step_law``), the reported speed
        and acceleration are the law's at the frame instant."""
        self._batch._require("speed")
        n, h, frame = self.substeps, self.dt, self.frame
        t_mid = (frame * n + np.arange(n) + 0.5) * h
        t_end = (frame + 1) * self.frame_dt
        mid = np.asarray(law.speed(t_mid), dtype=float)
        speed, accel = float(law.speed(t_end)), float(law.acceleration(t_end))
        if not (np.all(np.isfinite(mid)) and math.isfinite(speed) and math.isfinite(accel)):
            raise ValueError(
                f"motion law {law!r} returned a non-finite speed or acceleration between "
                f"t={frame * self.frame_dt:.4f} s and t={t_end:.4f} s"
            )
        angle = self._state.crank_angle + float(np.sum(h * mid))
        return self._keep(self._batch.step_kinematic(angle, speed, accel))

    def _keep(self, batch_state: BatchState) -> FrameState:
        self._state = batch_state.frame_state(0)
        return self._state
