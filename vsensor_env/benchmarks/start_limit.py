"""``vsensor perf start-limit``: how close ``kalman`` gets, at the start of a run, to what any
causal estimator can do there (issue 22, "the first revolution").

On the default suite's constant-speed scenarios (``const-1rps``, ``const-3rps``,
``turning-short``: the same runs, seeds and 2 px centroid noise) it scores, with the
benchmark's own scoring function (:func:`~vsensor_env.evaluation.metrics.score_estimates`),
from frame 0 and after the 30-frame warm-up:

- ``kalman``, the built-in sensor, as the benchmark runs it;
- ``camera-known``: the same filter given the true camera (the points mapped through the plane
  map fitted on the noise-free projection; no calibration left to learn);
- ``line-fit``, a bound: the camera known *and* the speed known to be constant. At frame k the
  crank angle and speed are the least-squares line through the angles measured at frames
  0..k (each frame's angle fitted to both joints), the acceleration 0. For a constant speed
  under white angle noise that line is the best unbiased causal estimate, so no causal sensor
  that does not know the speed beforehand can beat its figure from frame 0.

What it shows: from frame 0 even the bound is 1.6-2.6x its own post-warm-up figure on these
runs, because the first frames' speed comes from a few noisy angles; a sensor's start is
judged against the bound's figure from frame 0, not against its own steady state.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import numpy as np

__all__ = [
    "SCENARIOS", "build_parser", "camera_known_points", "line_fit_forces", "main",
    "measured_crank_angles", "score_from_frame_0", "start_figures",
]  # fmt: skip

#: The default-suite scenarios whose motion is a constant speed (where the bound applies).
SCENARIOS = ("const-1rps", "const-3rps", "turning-short")
#: Gauss-Newton iterations of each frame's angle on both joints.
_ANGLE_ITERATIONS = 5


def _true_map(points_mm: np.ndarray, path_mm: np.ndarray) -> np.ndarray:
    """The 2 x 2 plane map ``measured = M @ true`` fitted on the joints' true paths [mm]."""
    true = np.concatenate([path_mm[:, :2], path_mm[:, 2:]])
    measured = np.concatenate([points_mm[:, :2], points_mm[:, 2:]])
    ok = np.isfinite(measured).all(axis=1)
    m_t, *_ = np.linalg.lstsq(true[ok], measured[ok], rcond=None)  # measured = true @ M'
    return m_t.T


def camera_known_points(mechanism: Any, data: Any) -> np.ndarray:
    """A scenario's (n, 4) measured points [mm] as a sensor given the true camera sees them:
    mapped back through the plane map fitted on the joints' noise-free paths, so only the
    centroid noise (and lost frames) is left."""
    points = np.asarray(data["points"], dtype=float)
    truth_path, _ = _path_mm(mechanism, np.asarray(data["crank"], dtype=float)[:, 0])
    inv = np.linalg.inv(_true_map(points, truth_path))
    return np.concatenate([points[:, :2] @ inv.T, points[:, 2:] @ inv.T], axis=1)


def _path_mm(mechanism: Any, crank_angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from vsensor_env.physics.joints import joint_path

    parts = joint_path(mechanism, crank_angle)
    return 1000.0 * np.stack(parts[:4], axis=1), 1000.0 * np.stack(parts[4:], axis=1)


def measured_crank_angles(mechanism: Any, points_mm: np.ndarray) -> np.ndarray:
    """Each frame's crank angle [rad] fitted to P1 and P2 (points in the mechanism frame),
    NaN where a joint is lost: the frames with both are unwrapped in order, so a lost frame
    neither stops the fit nor turns the angles after it by a multiple of 2 pi."""
    seen = np.isfinite(points_mm).all(axis=1)
    points = points_mm[seen]
    theta = np.unwrap(np.arctan2(points[:, 1], points[:, 0]))
    for _ in range(_ANGLE_ITERATIONS):
        path, slope = _path_mm(mechanism, theta)
        theta = theta + ((points - path) * slope).sum(1) / (slope * slope).sum(1)
    out = np.full(len(points_mm), np.nan)
    out[seen] = theta
    return out


def line_fit_forces(mechanism: Any, points_mm: np.ndarray, frame_rate: float) -> np.ndarray:
    """The bound's reactions (n, forces) [N]: at frame k, the crank state of the least-squares
    line through the angles of frames 0..k (those with both joints seen; NaN at frames 0 and 1
    and until two frames are seen)."""
    from vsensor_env.physics.joints import ground_reactions

    theta = measured_crank_angles(mechanism, points_mm)
    n = theta.size
    seen = np.isfinite(theta)
    t = np.arange(n) / frame_rate
    t_seen, y = np.where(seen, t, 0.0), np.where(seen, theta, 0.0)
    # Running sums of the normal equations of theta = a + b t, over the frames seen.
    s_t, s_tt = np.cumsum(t_seen), np.cumsum(t_seen * t_seen)
    s_y, s_ty = np.cumsum(y), np.cumsum(t_seen * y)
    count = np.cumsum(seen).astype(float)
    det = count * s_tt - s_t * s_t
    with np.errstate(invalid="ignore", divide="ignore"):
        speed = (count * s_ty - s_t * s_y) / det
        offset = (s_y - speed * s_t) / count
    angle = offset + speed * t
    ok = np.isfinite(angle) & np.isfinite(speed) & (np.arange(n) >= 2)
    out = np.full((n, len(mechanism.reaction_names)), np.nan)
    out[ok] = np.stack(ground_reactions(mechanism, angle[ok], speed[ok], np.zeros(ok.sum())), -1)
    return out


def score_from_frame_0(data: Any, forces: np.ndarray, names: Any) -> tuple[float, float]:
    """Worst-force NRMSE [%] of ``forces`` on a scenario from frame 0 and after the warm-up,
    by the benchmark's scoring function."""
    from vsensor_env.apps.benchmark import WARMUP_FRAMES, run_frames
    from vsensor_env.evaluation.metrics import score_estimates

    ref = np.asarray(data["reactions"], dtype=float)
    index = run_frames(data)
    first = score_estimates(ref, forces, run_frame=index, warmup_frames=0, names=names)
    warm = score_estimates(ref, forces, run_frame=index, warmup_frames=WARMUP_FRAMES, names=names)
    return first["worst_nrmse_pct"], warm["worst_nrmse_pct"]


def start_figures(names: tuple[str, ...] = SCENARIOS) -> dict[str, dict[str, tuple]]:
    """``{scenario: {estimator: (worst NRMSE % from frame 0, after the warm-up)}}``."""
    from vsensor_env.apps.benchmark import default_scenarios
    from vsensor_env.physics.linkage import linkage_from_dict
    from vsensor_env.sensors.kalman import KALMAN_ONLINE, KalmanEstimator
    from vsensor_env.sensors.registry import make_sensor

    chosen = {s.name: s for s in default_scenarios() if s.name in names}
    unknown = sorted(set(names) - set(chosen))
    if unknown:
        raise ValueError(f"scenarios {unknown} are not in the default suite")
    out: dict[str, dict[str, tuple]] = {}
    for name in names:
        data = chosen[name].generate()
        mech = linkage_from_dict(data["metadata"]["mechanism"])
        fs = float(data["metadata"]["frame_rate"])
        points = np.asarray(data["points"], dtype=float)
        known = camera_known_points(mech, data)
        names_f = mech.reaction_names
        filt = {k: v for k, v in KALMAN_ONLINE.items() if k != "calibrate"}
        out[name] = {
            "kalman": score_from_frame_0(
                data, make_sensor("kalman", mechanism=mech, frame_rate=fs).predict(points), names_f
            ),
            "camera-known": score_from_frame_0(
                data, KalmanEstimator(mech, frame_rate=fs, **filt).predict_run(known), names_f
            ),
            "line-fit": score_from_frame_0(data, line_fit_forces(mech, known, fs), names_f),
        }
    return out


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import figures_parser

    return figures_parser("vsensor perf start-limit", __doc__)


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    figures = start_figures()
    print("worst-force NRMSE [%] from frame 0 / after the 30-frame warm-up (ratio)")
    print(f"  {'scenario':14s} {'kalman':>20s} {'camera-known':>20s} {'line-fit bound':>20s}")
    for name, row in figures.items():
        cells = [f"{a:.2f} / {b:.2f} ({a / b:.2f}x)" for a, b in row.values()]
        print(f"  {name:14s} " + " ".join(f"{c:>20s}" for c in cells))
    if args.out:
        write_figures(args.out, {k: {e: list(v) for e, v in r.items()} for k, r in figures.items()})
    return 0
