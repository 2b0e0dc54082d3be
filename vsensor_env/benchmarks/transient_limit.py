"""``vsensor perf transient-limit``: how close ``kalman`` gets, through acceleration jumps and
fast speed content, to a linear filter told the motion's schedule (issue 22, item 4).

On the default suite's transient scenarios (the same runs, seeds and 2 px centroid noise) it
scores, with the benchmark's scoring function, from frame 0 and after the 30-frame warm-up,
and gives the worst single frame after frame 5 [% of peak-to-peak]:

- ``kalman``, the built-in sensor, as the benchmark runs it;
- ``schedule-told``: a Kalman filter on the crank state (angle, speed, acceleration) given the
  true camera (:func:`~vsensor_env.benchmarks.start_limit.camera_known_points`), the true
  angle-noise variance and, at each frame, the variance of the acceleration's change set to
  ``scale`` times the square of the true change: it knows *when* and *by how much* the
  acceleration moves, not in which direction. Its ``scale`` is chosen per scenario and per
  figure from :data:`SCALES` (the best one shown), so it is tuned on the answer.

It is a reference, not a proof of a limit: the filter is the best *linear* estimate only if the
changes were Gaussian with that variance, and a non-linear sensor (the IMM's mode switching)
can beat it where the motion is not (a standstill). Where even it has frames above 10 % of
peak-to-peak, the onset of a jump costs that much to any filter of this class at this noise:
the angle measured at 2 px shows an acceleration change only after several frames.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import numpy as np

__all__ = [
    "SCALES", "SCENARIOS", "build_parser", "main", "schedule_told_forces", "transient_figures",
    "worst_frame_pct",
]  # fmt: skip

#: The default-suite scenarios whose speed jumps, ripples or dips.
SCENARIOS = ("start-rest", "accel-corners", "steps-fast", "ramps", "ripple-2hz", "speed-dip")
#: The schedule-told filter's scales of the acceleration change's variance (the best is shown).
SCALES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
#: The first frame the worst-frame figure looks at (issue 22: "no frame after frame 5").
FIRST_JUDGED_FRAME = 5
#: The schedule-told filter's prior std of the start speed [rad/s] and acceleration [rad/s^2].
_START_STD = (50.0, 50.0)


def schedule_told_forces(
    mechanism: Any,
    crank_angles: np.ndarray,
    frame_rate: float,
    acceleration_change: np.ndarray,
    angle_noise_var: float,
) -> np.ndarray:
    """(n, forces) [N]: the reactions of a constant-acceleration Kalman filter on the measured
    ``crank_angles`` [rad] (NaN: lost) whose acceleration gains the variance
    ``acceleration_change[k]`` [rad^2/s^4] between frames k - 1 and k (module docstring);
    NaN at frames 0 and 1."""
    dt = 1.0 / frame_rate
    step = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    n = crank_angles.size
    state = np.array([crank_angles[0], 0.0, 0.0])
    cov = np.diag([angle_noise_var, _START_STD[0] ** 2, _START_STD[1] ** 2])
    states = np.empty((n, 3))
    for k in range(n):
        if k:
            state, cov = step @ state, step @ cov @ step.T
            cov[2, 2] += acceleration_change[k]
        if np.isfinite(crank_angles[k]):
            gain = cov[:, 0] / (cov[0, 0] + angle_noise_var)
            state = state + gain * (crank_angles[k] - state[0])
            cov = cov - np.outer(gain, cov[0])
        states[k] = state
    from vsensor_env.physics.joints import ground_reactions

    out = np.full((n, len(mechanism.reaction_names)), np.nan)
    out[2:] = np.stack(ground_reactions(mechanism, *states[2:].T), -1)
    return out


def worst_frame_pct(reactions: np.ndarray, forces: np.ndarray, first: int = FIRST_JUDGED_FRAME):
    """The largest error of any force at any frame from ``first`` on [% of that force's
    peak-to-peak]; frames without an estimate are skipped."""
    err = np.abs(forces - reactions) / np.ptp(reactions, axis=0) * 100.0
    return float(np.nanmax(err[first:]))


def _figures(data: Any, reactions: np.ndarray, forces: np.ndarray, names: Any) -> tuple:
    from vsensor_env.benchmarks.start_limit import score_from_frame_0

    return (*score_from_frame_0(data, forces, names), worst_frame_pct(reactions, forces))


def _schedule_told(mech: Any, data: Any, reactions: np.ndarray, fs: float) -> tuple:
    """The schedule-told filter's figures, each at its best scale: ``(from frame 0, after the
    warm-up, worst frame)`` and the scales that gave them."""
    from vsensor_env.benchmarks.start_limit import camera_known_points, measured_crank_angles

    crank = np.asarray(data["crank"], dtype=float)
    angles = measured_crank_angles(mech, camera_known_points(mech, data))  # NaN: lost
    noise_var = float(np.nanvar(angles - crank[:, 0]))  # told the truth
    change = np.zeros(len(crank))
    change[1:] = np.diff(crank[:, 2]) ** 2
    rows = [
        _figures(data, reactions, schedule_told_forces(mech, angles, fs, s * change, noise_var),
                 mech.reaction_names)
        for s in SCALES
    ]  # fmt: skip
    best = [int(np.argmin([r[j] for r in rows])) for j in range(3)]
    return tuple(rows[b][j] for j, b in enumerate(best)), tuple(SCALES[b] for b in best)


def transient_figures(names: tuple[str, ...] = SCENARIOS) -> dict[str, dict[str, Any]]:
    """``{scenario: {"kalman": (from frame 0, after the warm-up, worst frame), "schedule-told":
    (the same, each at its best scale), "scales": (those scales)}}`` [%]."""
    from vsensor_env.apps.benchmark import default_scenarios
    from vsensor_env.physics.linkage import linkage_from_dict
    from vsensor_env.sensors.registry import make_sensor

    chosen = {s.name: s for s in default_scenarios() if s.name in names}
    unknown = sorted(set(names) - set(chosen))
    if unknown:
        raise ValueError(f"scenarios {unknown} are not in the default suite")
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        data = chosen[name].generate()
        mech = linkage_from_dict(data["metadata"]["mechanism"])
        fs = float(data["metadata"]["frame_rate"])
        reactions = np.asarray(data["reactions"], dtype=float)
        kalman = make_sensor("kalman", mechanism=mech, frame_rate=fs)
        forces = kalman.predict(np.asarray(data["points"], dtype=float))
        told, scales = _schedule_told(mech, data, reactions, fs)
        out[name] = {
            "kalman": _figures(data, reactions, forces, mech.reaction_names),
            "schedule-told": told,
            "scales": scales,
        }
    return out


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import figures_parser

    return figures_parser("vsensor perf transient-limit", __doc__)


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    figures = transient_figures()
    print(
        "worst-force NRMSE [%] from frame 0 / after the 30-frame warm-up, worst frame after "
        f"frame {FIRST_JUDGED_FRAME} [% of peak-to-peak]"
    )
    print(f"  {'scenario':14s} {'kalman':>22s} {'schedule-told filter':>24s}  its scales")
    for name, row in figures.items():
        cells = ["{:.2f} / {:.2f} / {:.1f}".format(*row[k]) for k in ("kalman", "schedule-told")]
        scales = " / ".join(f"{s:g}" for s in row["scales"])
        print(f"  {name:14s} {cells[0]:>22s} {cells[1]:>24s}  {scales}")
    if args.out:
        write_figures(args.out, {k: {e: list(v) for e, v in r.items()} for k, r in figures.items()})
    return 0
