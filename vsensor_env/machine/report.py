"""What a machine file describes, in figures (``vsensor check``), and a preview picture."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.machine.description import Machine
from vsensor_env.machine.sections import mechanism_section
from vsensor_env.physics.motion import REV_PER_S

__all__ = ["format_report", "machine_report", "render_preview"]


def machine_report(machine: Machine, *, speed_rev_s: float = 2.0) -> dict[str, Any]:
    """The figures ``vsensor check`` prints, as JSON values: the linkage's Grashof class and
    transmission angle, the drive's range, the reactions at a constant ``speed_rev_s`` (peaks
    over a revolution, closed-form inverse dynamics), and the camera's scale and coverage."""
    from vsensor_env.measurement.chain import calibrate_mm_per_px
    from vsensor_env.physics.joints import inverse_dynamics
    from vsensor_env.uncertainty.sources import swept_marker_points_mm
    from vsensor_env.vision.markers import DEFAULT_MARKER_RADIUS_MM

    mech = machine.mechanism
    theta = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    omega = speed_rev_s * REV_PER_S
    dyn = inverse_dynamics(mech, theta, omega, 0.0)
    linkage = mechanism_section(mech.type).report(mech)
    forces = mech.reaction_names
    lo, hi = machine.crank_speed_range
    camera = machine.camera()
    swept = camera.project(swept_marker_points_mm(mech))
    edge = np.stack([swept[:, 0], camera.width - swept[:, 0], swept[:, 1],
                     camera.height - swept[:, 1]])  # fmt: skip
    report: dict[str, Any] = {
        "name": machine.name,
        "source": machine.source,
        **linkage,
        "crank_speed_range_rev_s": [lo / REV_PER_S, hi / REV_PER_S],
        "max_turn_per_frame_deg": 360.0 * max(abs(lo), abs(hi)) / REV_PER_S / machine.frame_rate,
        "forces_at_rev_s": float(speed_rev_s),
        "peak_forces_N": dict(zip(forces, np.abs(dyn.reactions).max(0).tolist())),
        "peak_to_peak_N": dict(zip(forces, np.ptp(dyn.reactions, 0).tolist())),
        "peak_torque_N_m": float(np.abs(dyn.torque).max()),
        "camera": {
            "model": machine.camera_model,
            "resolution_px": [camera.width, camera.height],
            "frame_rate_hz": machine.frame_rate,
            "focal_px": getattr(camera, "focal_px", None),
            "afov_deg": camera.afov_deg,
            "distortion": None if machine.distortion is None else list(machine.distortion),
            "mm_per_px_at_target": camera.scale_mm_per_px,
            "mm_per_px_calibration": calibrate_mm_per_px(camera.plane_projection(mech), mech),
            "marker_radius_px": DEFAULT_MARKER_RADIUS_MM / camera.scale_mm_per_px,
            "swept_area_px": [float(swept[:, 0].min()), float(swept[:, 1].min()),
                              float(swept[:, 0].max()), float(swept[:, 1].max())],
            "edge_margin_px": float(edge.min()),
        },
    }  # fmt: skip
    if camera.lens is not None:
        corners = np.array([[0.0, 0.0], [camera.width, 0.0], [0.0, camera.height],
                            [camera.width, camera.height]])  # fmt: skip
        ideal = camera.undistort_px(corners)
        report["camera"]["corner_shift_px"] = float(np.hypot(*(ideal - corners).T).max())
    return report


def format_report(report: Mapping[str, Any]) -> list[str]:
    """The lines ``vsensor check`` prints for a :func:`machine_report`."""
    cam = report["camera"]
    lengths = ", ".join(f"{k.split('_')[0]} {v:g}" for k, v in report["lengths_m"].items())
    masses = ", ".join(f"{k} {v:.4g}" for k, v in report["masses_kg"].items())
    lo, hi = report["crank_speed_range_rev_s"]
    peaks = ", ".join(f"{k} {v:.3g}" for k, v in report["peak_forces_N"].items())
    spans = ", ".join(f"{k} {v:.3g}" for k, v in report["peak_to_peak_N"].items())
    if cam["distortion"] is None:
        lens = "ideal lens"
    else:
        coeffs = ", ".join(f"{v:g}" for v in cam["distortion"])
        lens = f"lens k1, k2, p1, p2, k3 = {coeffs} (corners move {cam['corner_shift_px']:.1f} px)"
    focal = "" if cam["focal_px"] is None else f", focal {cam['focal_px']:.1f} px"
    u0, v0, u1, v1 = cam["swept_area_px"]
    angle = report.get("transmission_angle_deg")
    return [
        f"{report['source']}: {report['name']!r}",
        f"linkage: {report['linkage']}",
        f"  lengths [m]: {lengths}; masses [kg]: {masses}",
        *([] if angle is None else [f"  transmission angle {angle[0]:.1f}..{angle[1]:.1f} deg"]),
        f"drive: crank speed {lo:g}..{hi:g} rev/s, at most {report['max_turn_per_frame_deg']:.1f}"
        " deg of crank turn per frame",
        f"forces at {report['forces_at_rev_s']:g} rev/s (closed-form inverse dynamics): peak |F| "
        f"[N] {peaks}",
        f"  peak-to-peak [N] {spans}; peak torque {report['peak_torque_N_m']:.3g} N m",
        f"camera: {cam['model']}, {cam['resolution_px'][0]} x {cam['resolution_px'][1]} px at "
        f"{cam['frame_rate_hz']:g} fps, AFOV {cam['afov_deg']:.1f} deg{focal}; {lens}",
        f"  {cam['mm_per_px_at_target']:.4f} mm/px at the target "
        f"({cam['mm_per_px_calibration']:.4f} by the crank-length calibration); markers "
        f"{cam['marker_radius_px']:.1f} px in radius",
        f"  the linkage spans u {u0:.0f}..{u1:.0f}, v {v0:.0f}..{v1:.0f} px, "
        f"{cam['edge_margin_px']:.0f} px from the nearest frame edge",
    ]


def render_preview(machine: Machine, path: str | os.PathLike, *, crank_angle: float = 0.6) -> Path:
    """A PNG of the machine as its camera sees it: one frame (lens included) at
    ``crank_angle`` [rad], with the paths of P1 and P2 over a revolution in thin grey."""
    import cv2

    from vsensor_env.vision.camera import joint_points_px
    from vsensor_env.vision.render import FrameRenderer

    mech, camera = machine.mechanism, machine.camera()
    renderer = FrameRenderer(camera, mech, marker_colors=machine.marker_colors)
    now = mech.joint_positions(np.array([crank_angle]))
    frame = renderer.render_full(joint_points_px(camera, mech, now[:, 1], now[:, 2])[0])
    turn = mech.joint_positions(np.linspace(0.0, 2.0 * np.pi, 361))
    paths = joint_points_px(camera, mech, turn[:, 1], turn[:, 2])
    for j in (1, 2):  # OpenCV draws with integer pixel centres, here in 1/16 px
        pts = np.round((paths[:, j] - 0.5) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(frame, [pts], False, (200, 200, 200), 1, cv2.LINE_AA, 4)
    from vsensor_env._files import replace_on_success

    with replace_on_success(path) as (tmp,):  # whole or not at all
        if not cv2.imwrite(str(tmp), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)):
            raise OSError(f"OpenCV cannot write the preview {str(path)!r} (disk full?)")
    return Path(path)
