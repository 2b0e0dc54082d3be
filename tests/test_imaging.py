"""The imaging model: real mp4 videos rendered with each effect, decoded by OpenCV and tracked
as `vsensor track` does (nothing mocked), each checked for the effect it must show; seeded
determinism; spec strings and their errors."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from vsensor_env.apps.video import PX_COLUMNS, read_csv_columns, render_video, track_video
from vsensor_env.vision.imaging import (
    BACKGROUNDS,
    PRESETS,
    Imaging,
    ImagingModel,
    as_imaging,
    background_photo,
)

W, H = 1120, 600  # half resolution: marker radius ~6.6 px, fast enough for CI
SECONDS = 1.0
SEED = 3


def _frames(video) -> np.ndarray:
    cap = cv2.VideoCapture(str(video))
    out = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    return np.array(out)


def _truth_px(report) -> np.ndarray:
    cols = read_csv_columns(report.truth_csv)
    return np.stack([cols[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)


_CACHE: dict[str, object] = {}


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """``clip(spec)``: the rendered mp4 of ``spec`` (1 s, 1120 x 600, seed 3), made once."""
    folder = tmp_path_factory.mktemp("imaging")

    def make(spec: str | None, seconds: float = SECONDS):
        key = f"{spec or 'clean'} {seconds}"
        if key not in _CACHE:
            name = f"v{len(_CACHE)}.mp4"
            _CACHE[key] = render_video(
                folder / name, seconds, width=W, height=H, seed=SEED, imaging=spec
            )
        return _CACHE[key]

    yield make
    _CACHE.clear()


def _located(report) -> float:
    return float(report.visible.all(axis=1).mean())


def _background_patch(frames: np.ndarray) -> np.ndarray:
    """A corner patch the linkage never enters (top-left), (n, 40, 40, 3)."""
    return frames[:, 10:50, 10:50].astype(float)


# ------------------------------------------------------------------------- spec strings
def test_spec_strings_round_trip_and_presets():
    spec = Imaging.parse("background=coffee, noise=3, jpeg_quality=30, vibration_px=2")
    assert spec.background == "coffee" and spec.noise == 3.0 and spec.jpeg_quality == 30
    assert spec.to_dict() == {"background": "coffee", "vibration_px": 2.0, "noise": 3.0,
                              "jpeg_quality": 30}  # fmt: skip
    assert as_imaging(spec.to_dict()) == spec == as_imaging(str(spec))
    phone = Imaging.parse("phone,jpeg_quality=20")
    assert phone.jpeg_quality == 20 and phone.background == PRESETS["phone"].background
    for off in (None, "none", "", {}, Imaging()):
        assert as_imaging(off) is None  # the exact clean path


@pytest.mark.parametrize(
    "text, words",
    [
        ("noise=-1", "noise=-1.0 must lie in [0.0, 64.0]"),
        ("nosie=3", "imaging item 'nosie=3'"),
        ("film", "imaging preset 'film' is unknown"),
        ("background=nowhere.jpg", "neither a shipped photo"),
        ("jpeg_quality=abc", "jpeg_quality='abc' must be a number"),
        ("occlusion_marker=P3", "occlusion_marker='P3' must be one of"),
        ("chroma=411", "chroma='411' must be one of"),
    ],
)
def test_bad_specs_fail_with_one_line_naming_the_value(text, words):
    with pytest.raises(ValueError, match=None) as err:
        Imaging.parse(text)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_render_refuses_an_exposure_longer_than_a_frame(tmp_path):
    with pytest.raises(ValueError, match="longer than a frame"):
        render_video(tmp_path / "x.mp4", 0.1, width=W, height=H, imaging="exposure_s=0.02")


# ------------------------------------------------------------------------- determinism
def _frame_with(spec: str, seed: int, t: float = 0.3) -> np.ndarray:
    model = ImagingModel(spec, width=320, height=200, marker_radius_px=6.0, seed=seed)
    frame = np.full((200, 320, 3), 90, np.uint8)
    frame[90:110, 150:170] = (200, 40, 40)
    joints = np.array([[100.0, 100.0], [160.0, 100.0], [220.0, 80.0], [260.0, 120.0]])
    for k in range(3):  # a few frames in: the per-frame draws advance
        out = model.process(frame, t + k / 60.0, joints)
    return out


def test_imaging_is_seeded_and_each_effect_has_its_own_stream():
    spec = "vibration_px=2,vibration_deg=0.2,noise=4,gradient=0.3,flicker=0.1,shading=0.5"
    a, b, c = _frame_with(spec, 7), _frame_with(spec, 7), _frame_with(spec, 8)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 1.0
    # Switching effects on or off leaves the others' draws unchanged.
    one = ImagingModel("vibration_px=2", width=320, height=200, marker_radius_px=6, seed=7)
    many = ImagingModel(spec, width=320, height=200, marker_radius_px=6, seed=7)
    assert one.vibration_at(0.37)[:2] == many.vibration_at(0.37)[:2]
    assert ImagingModel("noise=4", width=320, height=200, marker_radius_px=6).spec.noise == 4.0


def test_no_effect_is_bit_identical_to_the_renderer(clip, tmp_path):
    clean = _frames(clip(None).video)
    again = render_video(tmp_path / "none.mp4", SECONDS, width=W, height=H, seed=SEED,
                         imaging="none")  # fmt: skip
    np.testing.assert_array_equal(_frames(again.video), clean)
    meta = json.loads(clip("noise=3").meta_json.read_text())
    assert meta["imaging"] == {"noise": 3.0} and "imaging" not in json.loads(
        clip(None).meta_json.read_text()
    )


def test_shipped_photos_cover_any_frame():
    for name in BACKGROUNDS:
        img = background_photo(name, 640, 360)
        assert img.shape == (360, 640, 3) and img.dtype == np.uint8 and img.std() > 10


# ------------------------------------------------------------------------- per effect
def test_clean_clip_tracks_every_marker(clip):
    report = track_video(clip(None).video, "multibody")
    assert _located(report) == 1.0
    err = report.points_px - _truth_px(clip(None))
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_photo_background_is_in_the_video(clip):
    rep = clip("background=coffee")
    frames = _frames(rep.video).astype(float)
    photo = background_photo("coffee", W, H).astype(float)
    patch = (slice(0, 150), slice(0, 300))  # top-left: no linkage there
    a, b = frames[5][patch].ravel(), photo[patch].ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.95
    report = track_video(rep.video, "multibody", check_geometry=False)
    assert report.n_frames == rep.n_frames  # decoded and tracked to the end


def test_distractors_are_big_marker_coloured_objects_away_from_the_markers(clip):
    frames = _frames(clip("distractors=3").video)
    clean = _frames(clip(None).video)
    hsv = cv2.cvtColor(frames[0], cv2.COLOR_RGB2HSV)
    chroma = frames[0].max(-1).astype(int) - frames[0].min(-1)
    base = clean[0].max(-1).astype(int) - clean[0].min(-1)
    marker_area = math.pi * 6.6**2
    assert (chroma > 150).sum() > (base > 150).sum() + 3 * 6 * marker_area  # 9x a marker each
    assert hsv[..., 1].max() > 200


def test_sensor_noise_survives_the_encoder_and_is_still_tracked(clip):
    noisy = _background_patch(_frames(clip("noise=6").video))
    clean = _background_patch(_frames(clip(None).video))
    assert clean.std(axis=(1, 2)).mean() < 0.5  # flat grey, per channel
    assert noisy.std(axis=(1, 2)).mean() > 2.0
    report = track_video(clip("noise=6").video, "multibody")
    assert _located(report) >= 0.99


def test_jpeg_blocks_change_the_frames_and_are_still_tracked(clip):
    spec = "jpeg_quality=15,chroma=420,noise=2"
    jpeg, noisy = _frames(clip(spec).video), _frames(clip("noise=2").video)
    assert np.abs(jpeg.astype(int) - noisy).mean() > 0.3
    report = track_video(clip(spec).video, "multibody", check_geometry=False)
    assert report.n_frames == clip(spec).n_frames


def test_light_gradient_and_colour_cast(clip):
    frames = _frames(clip("gradient=0.4").video)[0].astype(float)
    corners = [frames[:40, :40], frames[:40, -40:], frames[-40:, :40], frames[-40:, -40:]]
    means = sorted(c.mean() for c in corners)
    assert means[-1] / means[0] > 1.4  # +-40 % across the diagonal of a 36-grey background
    cast = _background_patch(_frames(clip("red_gain=1.3,blue_gain=0.7").video))
    r, g, b = cast[..., 0].mean(), cast[..., 1].mean(), cast[..., 2].mean()
    assert r / g == pytest.approx(1.3, abs=0.08) and b / g == pytest.approx(0.7, abs=0.08)
    report = track_video(
        clip("red_gain=1.3,blue_gain=0.7").video, "multibody", check_geometry=False
    )
    assert report.n_frames == clip(None).n_frames


def test_flicker_and_auto_exposure_steps_change_the_brightness_over_time(clip):
    flick = _background_patch(_frames(clip("flicker=0.3").video)).mean(axis=(1, 2, 3))
    assert flick.std() / flick.mean() > 0.1
    steps = _background_patch(_frames(clip("exposure_step=0.4,exposure_step_hz=4").video)).mean(
        axis=(1, 2, 3)
    )
    jumps = np.abs(np.diff(steps)) > 5.0  # a step of x1.4 on 36 grey levels: ~10-14 levels
    assert 1 <= jumps.sum() <= 12 and np.median(np.abs(np.diff(steps))) < 1.0


def test_defocus_blurs_edges(clip):
    def sharpness(frames):
        return float(np.mean([cv2.Laplacian(f, cv2.CV_64F).var() for f in frames[:10]]))

    assert sharpness(_frames(clip("defocus_px=3").video)) < 0.3 * sharpness(
        _frames(clip(None).video)
    )
    assert _located(track_video(clip("defocus_px=3").video, "multibody")) >= 0.99


def test_vibration_moves_the_fixed_pivot_in_the_image(clip):
    rep = clip("vibration_px=3,vibration_deg=0.2,vibration_hz=6")
    report = track_video(rep.video, "multibody", check_geometry=False)
    truth = _truth_px(rep)
    p0 = report.points_px[:, 0] - truth[:, 0]
    assert np.ptp(p0[:, 0]) > 3.0 and np.ptp(p0[:, 1]) > 3.0  # +-3 px plus the rotation
    clean = track_video(clip(None).video, "multibody").points_px[:, 0]
    assert np.ptp(clean[:, 0]) < 0.3


def test_a_foreign_object_hides_one_marker_for_its_duration(clip):
    rep = clip("occlusion_marker=P1,occlusion_start_s=0.3,occlusion_s=0.25")
    report = track_video(rep.video, "multibody", check_geometry=False)
    t = np.arange(report.n_frames) / 60.0
    hidden = (t >= 0.3) & (t < 0.55)
    assert not report.visible[hidden, 1].any()
    assert report.visible[~hidden].all()


def test_marker_shading_pulls_centroids_towards_the_lit_side(clip):
    rep = clip("shading=0.7")
    report = track_video(rep.video, "multibody", check_geometry=False)
    model = ImagingModel("shading=0.7", width=W, height=H, marker_radius_px=6.6, seed=SEED)
    err = (report.points_px - _truth_px(rep)).reshape(-1, 2)
    along = err @ model.light_direction  # the light loss grows along this direction
    assert np.nanmean(along) < -0.15


def test_motion_blur_smears_the_moving_markers(clip):
    blurred = _frames(clip("exposure_s=0.006").video)
    clean = _frames(clip(None).video)
    assert np.abs(blurred.astype(int) - clean).max() > 50
    assert _located(track_video(clip("exposure_s=0.006").video, "multibody")) >= 0.99


def test_rolling_shutter_sees_each_marker_at_its_row_time(clip):
    readout = 0.03
    rep = clip(f"readout_s={readout}", seconds=0.5)  # a band of rows per render: slower
    report = track_video(rep.video, "multibody", check_geometry=False)
    truth = _truth_px(rep)
    err = report.points_px - truth
    # Truth at the row's time: t + readout * v / H, to first order truth + velocity * offset.
    velocity = np.gradient(truth, 1.0 / 60.0, axis=0)
    expected = velocity * (readout * truth[..., 1:2] / H)
    inner = slice(2, -2)
    moving = err[inner, 1:]  # P1, P2 (P0 is still)
    assert np.sqrt(np.mean(moving**2)) > 1.0  # a visible effect
    residual = (err - expected)[inner, 1:]
    assert np.sqrt(np.mean(residual**2)) < 0.25 * np.sqrt(np.mean(moving**2))


# ------------------------------------------------------------------------- fiducials
def test_fiducial_markers_render_to_mp4_and_are_found_by_id(tmp_path):
    from vsensor_env.vision.markers import FiducialMarkers

    fid = FiducialMarkers("DICT_4X4_50", 30.0, (7, 3, 11))
    rep = render_video(tmp_path / "fid.mp4", 0.5, width=W, height=H, seed=SEED, fiducials=fid,
                       imaging="noise=2")  # fmt: skip
    assert json.loads(rep.meta_json.read_text())["markers"] == fid.to_dict()
    detector = cv2.aruco.ArucoDetector(fid.aruco_dictionary(), cv2.aruco.DetectorParameters())
    truth = _truth_px(rep)
    errors = []
    for k, frame in enumerate(_frames(rep.video)):
        corners, ids, _ = detector.detectMarkers(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
        found = {int(i): c[0].mean(axis=0) + 0.5 for c, i in zip(corners, ids.ravel())}
        assert sorted(found) == [3, 7, 11]
        errors += [found[marker_id] - truth[k, j] for j, marker_id in enumerate(fid.ids)]
    assert np.sqrt(np.mean(np.square(errors))) < 0.5  # px: placed where the joints are


def test_machine_file_marker_type_and_readout_keys(tmp_path):
    import tomllib

    from vsensor_env.machine import Machine
    from vsensor_env.machine.files import machine_toml

    spec = {"markers": {"type": "aruco", "dictionary": "DICT_APRILTAG_36h11", "size_mm": 40,
                        "ids": [3, 4, 5]}, "camera": {"readout_s": 0.02}}  # fmt: skip
    machine = Machine(spec)
    assert machine.fiducials.ids == (3, 4, 5) and machine.readout_s == 0.02
    again = Machine(tomllib.loads(machine_toml(machine)))
    assert again.fiducials == machine.fiducials and again.readout_s == 0.02
    assert Machine.default().fiducials is None and Machine.default().readout_s == 0.0
    for bad, key in [({"markers": {"type": "qr"}}, "markers.type"),
                     ({"markers": {"size_mm": 30}}, "markers.size_mm"),
                     ({"markers": {"type": "aruco", "ids": [0, 0, 1]}}, "markers.ids"),
                     ({"camera": {"readout_s": 2}}, "camera.readout_s")]:  # fmt: skip
        with pytest.raises(ValueError, match=key):
            Machine(bad)


# ------------------------------------------------------------------------- the suite
def test_imaging_suite_renders_tracks_and_scores_against_the_clean_video(tmp_path, monkeypatch):
    from vsensor_env.apps import imaging_suite

    monkeypatch.setattr(imaging_suite, "SECONDS", 1.5)  # short videos; the same code path
    report = imaging_suite.run_imaging_suite(["kalman"], tmp_path, scenarios=["clean", "noise"])
    clean, noise = (report["results"]["kalman"][n] for n in ("clean", "noise"))
    assert clean["located_pct"] == 100.0 and clean["ratio_to_clean"] == 1.0
    assert 0.0 < clean["worst_nrmse_pct"] < 1.0 and noise["ratio_to_clean"] > 0
    assert (tmp_path / "videos" / "noise.mp4").is_file()
    table = (tmp_path / "imaging.md").read_text()
    assert "| noise | sensor noise, 4 grey levels | 100.0 |" in table and "from frame 0" in table
    # Cached videos are re-tracked, not re-rendered.
    again = imaging_suite.run_imaging_suite(["kalman"], tmp_path, scenarios=["noise"])
    assert again["suite"]["scenarios"][0]["render_s"] == 0.0
    with pytest.raises(ValueError, match="unknown scenario"):
        imaging_suite.run_imaging_suite(["kalman"], tmp_path, scenarios=["fog"])


# ------------------------------------------------------------------------- env and datasets
def _pixels(imaging, seed=4, steps=3, **kwargs):
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    env = FourBarVisionEnv(obs_mode="pixels", width=560, height=300, imaging=imaging, **kwargs)
    obs, _ = env.reset(seed=seed)
    frames = [obs]
    for _ in range(steps):
        frames.append(env.step(np.zeros(1))[0])
    env.close()
    return np.array(frames)


def test_env_pixels_mode_applies_the_imaging_seeded_by_reset():
    spec = "background=rocket,noise=3,vibration_px=1,jpeg_quality=40"
    a, b, c = _pixels(spec), _pixels(spec), _pixels(spec, seed=5)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 1.0
    clean = _pixels(None)
    np.testing.assert_array_equal(_pixels("none"), clean)  # no effect: the exact clean path
    assert np.abs(a.astype(int) - clean).mean() > 10  # a photo behind the linkage
    with pytest.raises(ValueError, match="disagree"):
        _pixels("exposure_s=0.008", exposure_s=0.004)


def test_a_dataset_records_and_reproduces_its_imaging():
    from vsensor_env.datasets.generation import simulate_dataset
    from vsensor_env.physics.motion import ConstantSpeed

    kwargs = {"width": 560, "height": 300, "imaging": "noise=3,gradient=0.2"}
    runs = [
        simulate_dataset(
            ConstantSpeed(12.0),
            seconds=0.2,
            env_kwargs=kwargs,
            seed=2,
            mode="pixels",
            uncertainty={"centroid": "off"},
        )  # fmt: skip
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0]["points"], runs[1]["points"])
    assert runs[0]["metadata"]["generation"]["env_kwargs"]["imaging"] == kwargs["imaging"]


def test_the_coupler_in_front_hides_p0_where_it_crosses_it(clip):
    from vsensor_env.apps.imaging_suite import ImagingScenario, _under_front_bar

    rep = clip("bar_in_front=coupler", seconds=2.0)
    report = track_video(rep.video, "multibody", check_geometry=False)
    truth = read_csv_columns(rep.truth_csv)
    under = _under_front_bar(truth, ImagingScenario("x", "x", "bar_in_front=coupler"))
    assert 3 <= under.sum() < 0.3 * under.size  # it crosses P0 once a revolution
    err = np.linalg.norm(report.points_px[:, 0] - _truth_px(rep)[:, 0], axis=1)
    spoiled = ~report.visible[:, 0] | (np.nan_to_num(err, nan=99.0) > 1.0)
    assert spoiled[under].mean() >= 0.5 and not spoiled[~under].any()


def test_a_machine_with_a_rolling_shutter_renders_it(tmp_path):
    from vsensor_env.machine import Machine

    machine = Machine({"camera": {"width": W, "height": H, "readout_s": 0.02}})
    rep = render_video(tmp_path / "rs.mp4", 0.1, machine=machine, seed=SEED)
    assert json.loads(rep.meta_json.read_text())["imaging"] == {"readout_s": 0.02}
    with pytest.raises(ValueError, match="contradicts the machine's camera"):
        render_video(tmp_path / "x.mp4", 0.1, machine=machine, imaging="readout_s=0.01")


def test_h264_through_libx264_is_decoded_by_opencv_and_tracked(clip):
    rep = clip("noise=2,h264_crf=32")
    cap = cv2.VideoCapture(str(rep.video))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little")
    cap.release()
    assert fourcc == b"h264" and json.loads(rep.meta_json.read_text())["codec"] == "h264"
    h264, mp4v = _frames(rep.video), _frames(clip("noise=2").video)
    assert (
        h264.shape == mp4v.shape and rep.video.stat().st_size < clip("noise=2").video.stat().st_size
    )
    assert np.abs(h264.astype(int) - mp4v).mean() > 0.3  # another encoder's losses
    report = track_video(rep.video, "multibody", check_geometry=False)
    assert report.n_frames == rep.n_frames


def test_imaging_suite_tells_track_the_exposure_and_readout_through_the_machine(
    tmp_path, monkeypatch
):
    from vsensor_env.apps import imaging_suite

    scenarios = {s.name: s for s in imaging_suite.imaging_scenarios()}
    blur = imaging_suite._machine(scenarios["motion-blur"])
    assert blur.exposure_s == pytest.approx(0.008333) and blur.readout_s == 0.0
    assert imaging_suite._machine(scenarios["rolling-shutter"]).readout_s == 0.03
    assert imaging_suite._machine(scenarios["clean"]).exposure_s == 0.0
    monkeypatch.setattr(imaging_suite, "SECONDS", 1.5)
    report = imaging_suite.run_imaging_suite(["kalman"], tmp_path, scenarios=["motion-blur"])
    assert report["results"]["kalman"]["motion-blur"]["worst_nrmse_pct"] < 0.5  # 3 % untold
