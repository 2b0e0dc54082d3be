"""A small, realistic stand-in for the project's datasets, for tests, examples and benchmarks.

A Grashof crank-rocker four-bar (crank 40 mm, coupler 120 mm, rocker 80 mm, ground 100 mm) is
driven by a random multi-sine crank speed (like the paper's training motion, Fig. 6). The
tracked points P1 (crank tip) and P2 (coupler-rocker joint) are exact kinematics; the ground
reactions come from a lumped-mass model (crank and rocker masses at their tips, half of the
coupler at each end, gravity along -y, viscous joint friction), so they depend on the angle,
speed and acceleration of the crank exactly as real reactions do: a model has to infer
velocities and accelerations from the window of positions.

The returned dict follows the ``vsensor_env.datasets.load`` contract: per-frame ``time`` (n,),
``points`` (n, 4) [x1, y1, x2, y2] mm relative to P0, ``reactions`` (n, 4) N, ``episode``
(n,) int, and ``metadata`` (dict).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Link lengths [mm]: crank a, coupler b, rocker c, ground d (P0 at the origin, B at (d, 0)).
LINKS_MM = (40.0, 120.0, 80.0, 100.0)
#: Lumped masses [kg]: crank tip, coupler, rocker tip.
MASSES_KG = (0.3, 0.6, 0.4)
G = 9.81


def _positions(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b, c, d = LINKS_MM
    p1 = np.stack([a * np.cos(theta), a * np.sin(theta)], axis=-1)
    diff = np.array([d, 0.0]) - p1
    dist = np.linalg.norm(diff, axis=-1, keepdims=True)
    along = (b**2 - c**2 + dist**2) / (2 * dist)
    h = np.sqrt(np.maximum(b**2 - along**2, 0.0))
    perp = np.stack([-diff[:, 1], diff[:, 0]], axis=-1) / dist
    p2 = p1 + along * diff / dist + h * perp  # the "upper" assembly branch
    return p1, p2


def make_synthetic(
    n_frames: int = 6000,
    n_episodes: int = 2,
    fps: float = 60.0,
    noise_mm: float = 0.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Frames of ``n_episodes`` independent runs of ``n_frames // n_episodes`` frames each."""
    if n_frames < n_episodes or n_episodes < 1:
        raise ValueError(f"need n_frames >= n_episodes >= 1, got {n_frames}, {n_episodes}")
    rng = np.random.default_rng(seed)
    per = n_frames // n_episodes
    m1, mc, m3 = MASSES_KG
    over = 4  # derivatives of P2 on a 4x finer grid, then subsampled to the camera rate
    times, pts, forces, eps = [], [], [], []
    for e in range(n_episodes):
        t = np.arange(per * over) / (fps * over)
        omega0 = rng.uniform(4.0, 8.0)  # mean crank speed [rad/s]
        amps = rng.uniform(0.5, 2.5, size=4)
        freqs = rng.uniform(0.05, 0.8, size=4)
        phases = rng.uniform(0, 2 * np.pi, size=4)
        arg = 2 * np.pi * freqs[:, None] * t + phases[:, None]
        omega = omega0 + (amps[:, None] * np.sin(arg)).sum(0)
        alpha = (amps[:, None] * 2 * np.pi * freqs[:, None] * np.cos(arg)).sum(0)
        theta = omega0 * t - (amps[:, None] / (2 * np.pi * freqs[:, None]) * np.cos(arg)).sum(0)
        theta += rng.uniform(0, 2 * np.pi)
        p1, p2 = _positions(theta)
        a = LINKS_MM[0] * 1e-3
        # exact crank-tip acceleration [m/s^2]
        s, co = np.sin(theta), np.cos(theta)
        acc1 = np.stack([-a * alpha * s - a * omega**2 * co, a * alpha * co - a * omega**2 * s], -1)
        dt = 1.0 / (fps * over)
        acc2 = np.gradient(np.gradient(p2 * 1e-3, dt, axis=0), dt, axis=0)
        acc_c = 0.5 * (acc1 + acc2)
        fric = 0.05 * np.tanh(omega / 2.0)  # joint friction, N
        f_a = -(m1 * acc1 + 0.5 * mc * acc_c) + np.array([0.0, (m1 + 0.5 * mc) * G])
        f_b = -(m3 * acc2 + 0.5 * mc * acc_c) + np.array([0.0, (m3 + 0.5 * mc) * G])
        f_a[:, 0] += fric
        f_b[:, 0] -= fric
        sl = slice(None, None, over)
        times.append(t[sl])
        pts.append(np.concatenate([p1, p2], axis=1)[sl])
        forces.append(np.concatenate([f_a, f_b], axis=1)[sl])
        eps.append(np.full(per, e, dtype=np.int64))
    points = np.concatenate(pts)
    if noise_mm > 0:
        points = points + rng.normal(0.0, noise_mm, size=points.shape)
    return {
        "time": np.concatenate(times),
        "points": points.astype(np.float32),
        "reactions": np.concatenate(forces).astype(np.float32),
        "episode": np.concatenate(eps),
        "metadata": {
            "source": "zoo.synthetic",
            "links_mm": LINKS_MM,
            "masses_kg": MASSES_KG,
            "fps": fps,
            "noise_mm": noise_mm,
            "seed": seed,
        },
    }


def synthetic_windows(
    n_frames: int = 6000, window: int = 5, **kwargs: Any
) -> tuple[np.ndarray, np.ndarray]:
    """``(X, y)`` windows of :func:`make_synthetic` data (see :func:`zoo.data.make_windows`)."""
    from zoo.data import make_windows

    d = make_synthetic(n_frames=n_frames, **kwargs)
    return make_windows(d["points"], d["reactions"], d["episode"], window=window)
