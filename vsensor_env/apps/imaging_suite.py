"""The imaging suite of ``vsensor benchmark --suite imaging``: real-camera effects through the
real encoder and decoder, tracked as ``vsensor track`` tracks a user's video.

Each scenario is a video rendered by :func:`~vsensor_env.apps.video.render_video` with one
imaging effect (:mod:`vsensor_env.vision.imaging`), or the combined ``phone`` preset, written
as mp4 (OpenCV's ``mp4v`` encoder), decoded and tracked by
:func:`~vsensor_env.apps.video.track_video` for every sensor asked for, and scored against the
render's truth with the benchmark's scoring
(:func:`~vsensor_env.evaluation.metrics.score_estimates`): the worst-force NRMSE [% of each
force's peak-to-peak] on the frames after :data:`~vsensor_env.apps.benchmark.WARMUP_FRAMES`
where the sensor gives an estimate, with the share of those frames that have one, and the
same from frame 0. Beside it: the markers
located per frame [%] (all three found; in occlusion scenarios, on the frames outside the
occlusion), the NRMSE's ratio to the same video without the effect (``clean`` for colour
markers, ``aruco-clean`` for fiducials), and the frames with a *confident wrong* force (error
above 5 % of peak-to-peak and outside the sensor's reported 2 sigma, or any such error for a
sensor without a std). A marker counts as located when the tracker finds it within 3 marker
radii of where the camera shows it (the truth at its row's time under a rolling shutter, plus
the vibration's amplitude): a distractor taken for a marker is not located.

Videos are cached under ``DIR/videos`` with their definition and re-rendered when it changes,
so re-running the suite after a tracker change re-tracks the same videos. The frames are
1120 x 600 px (the Table 1 camera's view at half resolution: markers of 6.6 px radius), 8 s
at 60 fps of a seeded random multi-sine law: the same video but one effect, scenario to
scenario.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import replace_on_success

__all__ = ["IMAGING_SUITE_VERSION", "ImagingScenario", "imaging_scenarios", "run_imaging_suite"]

#: 2: a motion-blurred fiducial is drawn as a smooth smear (instants 0.5 px apart), not copies.
IMAGING_SUITE_VERSION = 2
WIDTH, HEIGHT, SECONDS, SEED = 1120, 600, 8.0, 1
#: Error above this share of peak-to-peak counts as wrong (issue 21's confident-wrong rule).
WRONG_FRACTION = 0.05


@dataclass(frozen=True)
class ImagingScenario:
    """One video: an imaging spec string and a marker type, and what it tests."""

    name: str
    title: str
    imaging: str
    markers: str = "color"  # or "aruco"
    occlusion: tuple[float, float] | None = None  # (start, duration) [s] not counted

    def description(self) -> dict[str, Any]:
        return {
            "name": self.name, "title": self.title, "imaging": self.imaging,
            "markers": self.markers, "suite_version": IMAGING_SUITE_VERSION,
            "width": WIDTH, "height": HEIGHT, "seconds": SECONDS, "seed": SEED,
        }  # fmt: skip


def imaging_scenarios() -> list[ImagingScenario]:
    """The suite: one scenario per effect and the combined phone video, for colour markers
    and fiducials (version :data:`IMAGING_SUITE_VERSION`)."""
    effects = [
        ("clean", "no effect: the renderer's ideal frames through mp4", "none"),
        ("photo", "a real photograph behind the linkage (coffee: reds near P0's hue)",
         "background=coffee"),
        ("distractors", "three marker-coloured objects, 3 marker radii, in the scene",
         "distractors=3"),
        ("light", "brightness gradient +-30 % and 10 % mains flicker", "gradient=0.3,flicker=0.1"),
        ("auto-exposure", "auto-exposure steps of x1.25 at 0.5 /s", "exposure_step=0.25"),
        ("cast", "warm white-balance cast (red x1.25, blue x0.75)", "red_gain=1.25,blue_gain=0.75"),
        ("shading", "markers lit from one side: 50 % of the light lost across a disc",
         "shading=0.5"),
        ("noise", "sensor noise, 4 grey levels", "noise=4"),
        ("jpeg", "JPEG quality 25, 4:2:0 chroma, over 2 grey levels of noise",
         "noise=2,jpeg_quality=25"),
        ("h264", "H.264 (libx264, CRF 32, 4:2:0) instead of mp4v, over 2 grey levels of noise",
         "noise=2,h264_crf=32"),
        ("defocus", "defocus: a 2 px disc", "defocus_px=2"),
        ("motion-blur", "1/120 s exposure", "exposure_s=0.008333"),
        ("vibration", "camera vibration +-2 px and +-0.2 deg at about 8 Hz",
         "vibration_px=2,vibration_deg=0.2"),
        ("occlusion", "a foreign object hides P1 for 0.5 s from t = 3 s",
         "occlusion_marker=P1,occlusion_start_s=3,occlusion_s=0.5"),
        ("bar-occlusion", "the coupler in front of the crank hides P0 where it crosses it",
         "bar_in_front=coupler"),
        ("rolling-shutter", "rolling shutter, 30 ms readout", "readout_s=0.03"),
        ("phone", "the phone video: photo, light, cast, noise, JPEG, defocus, vibration",
         "phone"),
    ]  # fmt: skip
    out = []
    for name, title, spec in effects:
        occ = (3.0, 0.5) if name == "occlusion" else None
        out.append(ImagingScenario(name, title, spec, occlusion=occ))
    for name, title, spec in effects:
        if name in ("clean", "noise", "jpeg", "h264", "motion-blur", "vibration", "phone"):
            out.append(ImagingScenario(f"aruco-{name}", f"ArUco markers; {title}", spec, "aruco"))
    return out


def _machine(scenario: ImagingScenario):
    """The scenario's machine file, as its user would write it: the camera's resolution,
    marker type and what the camera's data sheet states (exposure and rolling-shutter
    readout, ``camera.exposure_s`` / ``camera.readout_s``), which renders the effect and
    tells ``track`` its model."""
    from vsensor_env.machine import Machine
    from vsensor_env.vision.imaging import as_imaging

    camera: dict[str, Any] = {"width": WIDTH, "height": HEIGHT}
    spec = as_imaging(scenario.imaging)
    for key in ("exposure_s", "readout_s"):
        if spec is not None and getattr(spec, key) > 0:
            camera[key] = getattr(spec, key)
    data: dict[str, Any] = {"camera": camera}
    if scenario.markers == "aruco":
        data["markers"] = {"type": "aruco"}
    return Machine(data, source=f"the imaging suite's {scenario.name} camera")


def _video(scenario: ImagingScenario, folder: Path, log: Callable[[str], None]):
    """The scenario's mp4 and truth CSV, rendered unless cached with the same definition."""
    from vsensor_env.apps.video import render_video, truth_paths

    video = folder / f"{scenario.name}.mp4"
    truth, meta = truth_paths(video)
    desc_path = folder / f"{scenario.name}.json"
    desc = scenario.description()
    if video.is_file() and truth.is_file() and desc_path.is_file():
        if json.loads(desc_path.read_text()) == desc:
            return video, truth, 0.0
    t0 = time.perf_counter()
    for path in (video, truth, meta):
        path.unlink(missing_ok=True)
    render_video(video, SECONDS, seed=SEED, machine=_machine(scenario),
                 imaging=scenario.imaging)  # fmt: skip
    desc_path.write_text(json.dumps(desc, indent=2))
    seconds = time.perf_counter() - t0
    log(f"rendered {scenario.name} in {seconds:.1f} s")
    return video, truth, seconds


def _under_front_bar(truth: dict[str, np.ndarray], scenario: ImagingScenario) -> np.ndarray:
    """(n,) True on the frames where the scenario's front bar covers part of a marker it
    does not carry (only the crank and the coupler: the rocker never crosses a marker of the
    default linkage)."""
    from vsensor_env.apps.video import PX_COLUMNS
    from vsensor_env.vision.imaging import as_imaging
    from vsensor_env.vision.markers import DEFAULT_MARKER_RADIUS_MM
    from vsensor_env.vision.render import DEFAULT_LINK_WIDTH_MM

    px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)
    spec = as_imaging(scenario.imaging)
    bar = None if spec is None else spec.bar_in_front
    ends = {"crank": (0, 1, 2), "coupler": (1, 2, 0)}.get(bar)
    if ends is None:
        return np.zeros(px.shape[0], bool)
    i, j, hidden = ends
    a, b, p = px[:, i], px[:, j], px[:, hidden]
    d = b - a
    u = np.clip(np.sum((p - a) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
    dist = np.linalg.norm(p - (a + u[:, None] * d), axis=1)
    scale = _machine(scenario).camera().scale_mm_per_px
    reach = (DEFAULT_MARKER_RADIUS_MM + DEFAULT_LINK_WIDTH_MM / 2.0) / scale + 2.0
    return dist < reach


def _near_truth(report: Any, truth: dict[str, np.ndarray], scenario: ImagingScenario):
    """(n, 3) True where a tracked marker is within 3 marker radii of where the camera shows
    it: the truth at its row's time under a rolling shutter, give or take the vibration."""
    from vsensor_env.apps.video import PX_COLUMNS
    from vsensor_env.vision.imaging import as_imaging

    n = report.n_frames
    px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)
    spec = as_imaging(scenario.imaging)
    from vsensor_env.vision.markers import DEFAULT_MARKER_RADIUS_MM

    tolerance = 3.0 * DEFAULT_MARKER_RADIUS_MM / _machine(scenario).camera().scale_mm_per_px
    if spec is not None:
        tolerance += (
            spec.vibration_px + math.radians(spec.vibration_deg) * math.hypot(WIDTH, HEIGHT) / 2.0
        )
        if spec.readout_s > 0:  # the truth at t + readout * v / H, interpolated between frames
            t = truth["time_s"]
            shifted = t[:, None] + spec.readout_s * px[..., 1] / HEIGHT
            px = np.stack(
                [np.stack([np.interp(shifted[:, j], t, px[:, j, a]) for a in (0, 1)], -1)
                 for j in range(3)], axis=1,
            )  # fmt: skip
    dist = np.linalg.norm(report.points_px - px[:n], axis=-1)
    return np.nan_to_num(dist, nan=np.inf) <= tolerance


def _score(report: Any, truth: dict[str, np.ndarray], scenario: ImagingScenario) -> dict:
    from vsensor_env.apps.benchmark import WARMUP_FRAMES
    from vsensor_env.apps.video import FORCE_COLUMNS
    from vsensor_env.evaluation.metrics import score_estimates

    n = report.n_frames
    ref = np.stack([truth[c][:n] for c in FORCE_COLUMNS], axis=1)
    t = np.arange(n) / report.fps
    counted = np.ones(n, bool)  # frames on which markers can be seen
    if scenario.occlusion is not None:
        start, length = scenario.occlusion
        counted = ~((t >= start) & (t < start + length))
    counted &= ~_under_front_bar(truth, scenario)[:n]
    right = _near_truth(report, truth, scenario)
    located = float((report.visible & right)[counted].all(axis=1).mean())
    pred, std = report.forces, report.forces_std
    # The one scoring function of the benchmark, vsensor evaluate and vsensor track --truth.
    warm = score_estimates(ref, pred, std, warmup_frames=WARMUP_FRAMES)
    first = score_estimates(ref, pred, std, warmup_frames=0)
    out: dict[str, Any] = {
        "located_pct": 100.0 * located,
        "found_pct": 100.0 * float(report.visible[counted].all(axis=1).mean()),
        "estimate_fraction": warm["estimate_fraction"],
        "messages": list(report.messages),
    }
    if "worst_nrmse_pct" not in warm:
        out["reason"] = "fewer than 2 estimates after the warm-up"
        return out
    valid = warm["mask"]
    err = np.abs(pred[valid] - ref[valid])
    wrong = err > WRONG_FRACTION * np.ptp(ref[valid], axis=0)
    if std is not None:
        wrong &= ~(err <= 2.0 * std[valid])
    out.update(
        metrics=warm["metrics"], worst_force=warm["worst_force"],
        worst_nrmse_pct=warm["worst_nrmse_pct"],
        worst_nrmse_pct_from_frame_0=first.get("worst_nrmse_pct"),
        confident_wrong_frames=int(wrong.any(axis=1).sum()),
    )  # fmt: skip
    return out


def run_imaging_suite(
    sensors: Sequence[str],
    out_dir: str | Path,
    *,
    scenarios: Sequence[str] | None = None,
    command: str | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Render (or reuse), track and score every scenario for each sensor (built-in names or
    sensor files); write ``imaging.md`` and ``imaging.json`` into ``out_dir``."""
    from vsensor_env.apps.video import MarkerGeometryError, read_csv_columns, track_video

    say = log or (lambda msg: None)
    chosen = imaging_scenarios()
    if scenarios:
        known = {s.name: s for s in chosen}
        unknown = [n for n in scenarios if n not in known]
        if unknown:
            raise ValueError(
                f"unknown scenario(s) {unknown} in suite 'imaging'; available: {', '.join(known)}"
            )
        chosen = [known[n] for n in dict.fromkeys(scenarios)]
    out = Path(out_dir)
    folder = out / "videos"
    folder.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results: dict[str, dict[str, Any]] = {s: {} for s in sensors}
    described = []
    for sc in chosen:
        video, truth_csv, render_s = _video(sc, folder, say)
        truth = read_csv_columns(truth_csv)
        described.append({**sc.description(), "render_s": render_s})
        for sensor in sensors:
            t0 = time.perf_counter()
            machine = _machine(sc)
            try:
                report = track_video(video, sensor, machine=machine)
            except MarkerGeometryError as exc:
                # Refused, as a user's run would be; the markers located come from a run
                # without the check (its forces are not scored).
                unchecked = track_video(video, sensor, machine=machine, check_geometry=False)
                located = _score(unchecked, truth, sc)["located_pct"]
                results[sensor][sc.name] = {
                    "located_pct": located,
                    "reason": f"refused: {str(exc).splitlines()[0]}",
                }
                continue
            except ValueError as exc:
                results[sensor][sc.name] = {"reason": f"failed: {str(exc).splitlines()[0]}"}
                continue
            res = _score(report, truth, sc)
            res["track_s"] = time.perf_counter() - t0
            results[sensor][sc.name] = res
        say(f"scored {sc.name}")
    for sensor in sensors:  # the ratio to the same video without the effect
        for sc in chosen:
            res = results[sensor][sc.name]
            base = results[sensor].get("aruco-clean" if sc.markers == "aruco" else "clean", {})
            if "worst_nrmse_pct" in res and base.get("worst_nrmse_pct"):
                res["ratio_to_clean"] = res["worst_nrmse_pct"] / base["worst_nrmse_pct"]
    from vsensor_env import __version__

    report = {
        "format": "fourbarvision-imaging-suite",
        "suite": {"name": "imaging", "version": IMAGING_SUITE_VERSION, "scenarios": described},
        "command": command,
        "package_version": __version__,
        "results": results,
        "total_s": time.perf_counter() - t_start,
    }
    with replace_on_success(out / "imaging.json", out / "imaging.md") as (js, md):
        js.write_text(json.dumps(report, indent=2, default=float))
        md.write_text(render_imaging_table(report))
    say(f"done in {report['total_s']:.1f} s: {out / 'imaging.md'}")
    return report


def _cell(res: dict[str, Any]) -> str:
    text = f"{res['worst_nrmse_pct']:.2f}"
    if "ratio_to_clean" in res:
        text += f" ({res['ratio_to_clean']:.1f}x)"
    return text


def render_imaging_table(report: dict[str, Any]) -> str:
    """``imaging.md``: per scenario, markers located and each sensor's worst-force NRMSE."""
    sensors = list(report["results"])
    lines = [
        f"# Imaging suite (version {report['suite']['version']})",
        "",
        *([f"Made with `{report['command']}`", ""] if report.get("command") else []),
        "Videos through the real mp4 encoder and decoder, tracked as `vsensor track` does. "
        "Markers located: frames with all three markers found within 3 marker radii of where "
        "the camera shows them [%] (occlusion: outside it). "
        "NRMSE: worst force [% of peak-to-peak] after the warm-up, where the sensor gives an "
        "estimate, and its ratio to the same video without the effect; in brackets the share "
        "of frames with an estimate when below 100 %; the same NRMSE from frame 0. Wrong: "
        "frames with an error above 5 % of peak-to-peak outside the reported 2 sigma.",
        "",
        "| scenario | what | " + " | ".join(
            f"{s}: located [%] | {s}: NRMSE [%] | {s}: from frame 0 [%] | {s}: wrong"
            for s in sensors
        ) + " |",
        "|---|---|" + "---:|---:|---:|---:|" * len(sensors),
    ]  # fmt: skip
    for sc in report["suite"]["scenarios"]:
        cells = []
        for s in sensors:
            res = report["results"][s].get(sc["name"], {})
            located = res.get("located_pct")
            nrmse = _cell(res) if "worst_nrmse_pct" in res else res.get("reason", "n/a")
            frac = res.get("estimate_fraction")
            if "worst_nrmse_pct" in res and frac is not None and frac < 0.9995:
                nrmse += f" [{100 * frac:.0f} %]"
            first = res.get("worst_nrmse_pct_from_frame_0")
            cells += [
                "-" if located is None else f"{located:.1f}",
                nrmse.replace("|", "/"),
                "-" if first is None else f"{first:.2f}",
                str(res.get("confident_wrong_frames", "-")),
            ]
        lines.append(f"| {sc['name']} | {sc['title'].replace('|', '/')} | " + " | ".join(cells)
                     + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def effect_figure(path: str | Path, *, seed: int = SEED) -> Path:
    """One frame per scenario's effect (colour markers, and the fiducials' phone frame), cropped
    around the linkage and tiled into one small labelled PNG (docs/imaging.md's figure)."""
    import cv2

    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.vision.imaging import ImagingModel, as_imaging
    from vsensor_env.vision.render import FrameRenderer

    tiles = []
    shown = [s for s in imaging_scenarios() if s.markers == "color"]
    shown.append(next(s for s in imaging_scenarios() if s.name == "aruco-phone"))
    for sc in shown:
        spec = as_imaging(sc.imaging)
        machine = _machine(sc)
        env = FourBarVisionEnv(machine=machine, exposure_s=0.0 if spec is None else spec.exposure_s)
        angle = _crossing_angle(env.unwrapped.mechanism) if sc.name == "bar-occlusion" else 1.0
        env.reset(seed=seed, options={"crank_angle": angle, "crank_speed": 15.0})
        cam, mech = env.unwrapped.camera, env.unwrapped.mechanism
        front = {"front_bar": spec.bar_in_front} if spec is not None else {}
        renderer = FrameRenderer(cam, mech, fiducials=machine.fiducials, **front)
        t = 3.2 if sc.name == "occlusion" else 0.5
        if spec is None:
            frame = renderer.render(env.unwrapped.exposed_joint_pixels(), copy=True)
        else:
            model = ImagingModel(spec, width=WIDTH, height=HEIGHT, seed=seed,
                                 marker_radius_px=renderer.marker_radius_px,
                                 marker_colors=renderer.marker_colors)  # fmt: skip
            if spec.background is not None or spec.distractors:
                from vsensor_env.vision.imaging import marker_paths_px

                scene = model.background(marker_paths_px(cam, mech), renderer.background_color)
                renderer = FrameRenderer(
                    cam, mech, background=scene, fiducials=machine.fiducials, **front
                )
            for k in range(3):  # a few frames in: flicker, steps and vibration under way
                frame = model.render(renderer, env.unwrapped.exposed_joint_pixels, t + k / 60)
        env.close()
        pts = env.unwrapped.joint_pixels()
        cx, cy = (int(v) for v in pts.mean(axis=0))
        x0, y0 = max(0, min(WIDTH - 560, cx - 280)), max(0, min(HEIGHT - 330, cy - 165))
        crop = frame[y0 : y0 + 330, x0 : x0 + 560]
        tile = cv2.resize(crop, (336, 198), interpolation=cv2.INTER_AREA)
        cv2.rectangle(tile, (0, 0), (336, 20), (0, 0, 0), -1)
        cv2.putText(tile, sc.name, (5, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                    cv2.LINE_AA)  # fmt: skip
        tiles.append(tile)
    cols = 4
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    grid = np.vstack(rows)
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def _crossing_angle(mechanism: Any) -> float:
    """The crank angle [rad] at which the coupler passes closest to A (over P0's marker)."""
    from vsensor_env.physics.dynamics import kinematics

    theta = np.linspace(0.0, 2.0 * math.pi, 3600, endpoint=False)
    kin = kinematics(mechanism, theta)
    p1, p2 = np.asarray(kin.p1), np.asarray(kin.p2)
    d = p2 - p1
    u = np.clip(np.sum(-p1 * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
    return float(theta[np.argmin(np.linalg.norm(p1 + u[:, None] * d, axis=1))])
