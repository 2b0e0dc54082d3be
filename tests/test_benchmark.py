"""The scenario benchmark: its suite, its scoring, its files and its errors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from vsensor_env.apps import benchmark as bench
from vsensor_env.cli import main
from vsensor_env.datasets.format import EPISODE_ARRAYS, FRAME_ARRAYS
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S, Steps, law_from_dict
from vsensor_env.sensors import make_sensor


def _peak_acceleration(scenario: bench.Scenario) -> float:
    law = law_from_dict(scenario.law)
    return float(np.abs(law.acceleration(np.linspace(0.0, scenario.seconds, 200_001))).max())


def test_default_suite_covers_the_conditions_it_promises():
    suite = {s.name: s for s in bench.suite_scenarios("default")}
    assert len(suite) == len(bench.default_scenarios())  # unique names
    d3 = [suite[f"D3-s{k}"] for k in range(5)]
    assert {s.law["type"] for s in d3} == {"steps"} and {s.dataset for s in d3} == {3}
    assert len({s.crank_angle for s in d3}) == 5 and d3[0].crank_angle == 0.0
    assert _peak_acceleration(suite["steps-fast"]) >= 2 * _peak_acceleration(suite["D3-s0"])
    chirp = law_from_dict(suite["chirp"].law)
    assert chirp.frequency(suite["chirp"].seconds) >= 1.0
    assert [law_from_dict(suite[n].law).speed(0.0) / REV_PER_S for n in
            ("const-1rps", "const-3rps")] == pytest.approx([1.0, 3.0])  # fmt: skip
    assert suite["ramps"].law["type"] == "piecewise_linear"
    cams = [suite[f"cam-{k}"] for k in range(1, 6)]
    assert len({s.seed for s in cams}) == 5 and all(s.uncertainty["dXc"]["std"] > 0 for s in cams)
    assert suite["pinhole"].env_kwargs == {"camera_model": "pinhole"}
    pix = suite["pixels-blur"]
    assert pix.mode == "pixels" and pix.env_kwargs["exposure_s"] > 0
    assert pix.env_kwargs["pixel_noise"] > 0
    assert suite["dropout"].uncertainty["dropout"]["type"] == "bursts"
    assert suite["30fps"].frame_rate == 30.0 and suite["120fps"].frame_rate == 120.0
    assert set(bench.QUICK) <= set(suite)
    for s in suite.values():  # every description regenerates its scenario
        assert bench.Scenario.from_description(s.description()) == s


def test_a_scenario_generated_twice_is_bit_identical():
    suite = {s.name: s for s in bench.suite_scenarios("default")}
    for name, seconds in (("D3-s3", 3.0), ("ramps", 3.0), ("dropout", 3.0), ("cam-2", 3.0),
                          ("pixels-blur", 0.5)):  # fmt: skip
        scenario = dataclasses.replace(suite[name], seconds=seconds)
        a, b = scenario.generate(), scenario.generate()
        for key in (*FRAME_ARRAYS, *EPISODE_ARRAYS):
            assert np.array_equal(a[key], b[key], equal_nan=True), (name, key)
    full = suite["D3-s0"].generate()  # seed 0 of the suite is the paper's Dataset 3 itself
    from vsensor_env import datasets

    np.testing.assert_array_equal(full["points"], datasets.generate(3, progress=False)["points"])


def test_smoke_suite_writes_the_leaderboard(tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["benchmark", "--sensor", "multibody-cal", "--sensor", "kalman", "--suite", "smoke",
            "--repeats", "1", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    report = json.loads((out / "leaderboard.json").read_text())
    rows = list(report["sensors"])
    assert rows == ["multibody-cal", "kalman", "oracle", "oracle-angle", "paper-model2",
                    "multibody"]  # fmt: skip
    assert report["suite"]["version"] == bench.SUITE_VERSION
    assert [s["name"] for s in report["suite"]["scenarios"]] == ["D3-4s", "dropout-4s"]
    for label in rows:
        for name in ("D3-4s", "dropout-4s"):
            res = report["results"][label][name]
            assert set(res["metrics"]) == {"F_xA", "F_yA", "F_xB", "F_yB", "mean"}
            assert res["scored_frames"] == 240 - bench.WARMUP_FRAMES
    res = report["results"]
    assert res["oracle"]["D3-4s"]["worst_nrmse_pct"] < 0.05
    assert res["multibody"]["D3-4s"]["estimate_fraction"] == 1.0
    # NaN through dropouts: Model 2 reads P1 and P2 over 5 frames; multibody only P1.
    assert res["paper-model2"]["dropout-4s"]["estimate_fraction"] < 0.97
    assert res["kalman"]["dropout-4s"]["estimate_fraction"] == 1.0  # it predicts through them
    assert "calibration" in res["kalman"]["D3-4s"] and "calibration" in res["multibody"]["D3-4s"]
    assert "calibration" not in res["oracle"]["D3-4s"]  # no std
    assert 0.3 < res["kalman"]["D3-4s"]["calibration"]["mean"]["coverage_1sigma"] < 1.0
    assert report["sensors"]["kalman"]["latency_us"]["p50_us"] > 0
    measured = report["suite"]["scenarios"][0]["measured"]
    # The first STEP (1 -> 2.5 rev/s in 0.9 s) peaks at 1.5 x its mean slope.
    peak = 1.5 * 1.5 * REV_PER_S / 0.9
    assert measured["peak_crank_acceleration_rad_s2"] == pytest.approx(peak, rel=0.01)
    md = (out / "leaderboard.md").read_text()
    assert "| sensor | kind | D3-4s | dropout-4s | mean |" in md
    assert "## Calibration of the reported std" in md and "`vsensor benchmark --sensor" in md
    assert (out / "forces_D3-4s.png").is_file() and (out / "reliability_kalman.png").is_file()
    assert "| kalman |" in capsys.readouterr().out
    # A second run reuses the cached scenarios, and needs --force for the leaderboard.
    assert main(args) == 2
    assert main([*args, "--force", "--no-plots", "--scenario", "D3-4s"]) == 0
    again = json.loads((out / "leaderboard.json").read_text())
    assert again["suite"]["scenarios"][0]["cached"] is True


def test_a_changed_scenario_is_regenerated(tmp_path, monkeypatch):
    kwargs = dict(suite="smoke", scenarios=["D3-4s"], repeats=1, plots=False)
    bench.run_benchmark(["multibody"], tmp_path, **kwargs)
    changed = [dataclasses.replace(bench._smoke_scenarios()[0], seconds=2.0)]
    monkeypatch.setattr(bench, "_smoke_scenarios", lambda: changed)
    report = bench.run_benchmark(["multibody"], tmp_path, **kwargs)
    assert report["suite"]["scenarios"][0]["cached"] is False
    assert report["suite"]["scenarios"][0]["measured"]["frames"] == 120


def test_bad_requests_give_one_line_errors(tmp_path, capsys):
    out = str(tmp_path / "b")
    assert main(["benchmark", "--sensor", "no-such-sensor", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no-such-sensor" in err and "vsensor sensors" in err
    assert main(["benchmark", "--sensor", "multibody", "--scenario", "moon", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'moon'" in err and "D3-s0" in err
    other = make_sensor("multibody", mechanism=FourBarMechanism(crank_length=0.09))
    path = other.save(tmp_path / "other.pt")
    assert main(["benchmark", "--sensor", str(path), "--suite", "smoke", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "another mechanism" in err and "crank_length" in err
    assert main(["benchmark", "--sensor", "multibody", "--suite", "huge", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'huge'" in err and "('default', 'quick')" in err
    with pytest.raises(ValueError, match="suite version"):
        bench.Scenario.from_description({**bench._smoke_scenarios()[0].description(),
                                         "suite_version": 0})  # fmt: skip


def test_a_file_sensor_is_not_applicable_at_another_frame_rate(tmp_path):
    scenario = bench._scenario("D3-30fps", "Steps at 30 fps", Steps(), 3.0,
                               env_kwargs={"frame_rate": 30.0})  # fmt: skip
    data = scenario.generate()
    entry = bench._resolve(["paper-model2"], FourBarMechanism())[0]
    assert entry.frame_rate == 60.0 and entry.kind == "learned"
    assert data["metadata"]["frame_rate"] == 30.0
    report = bench.run_benchmark(["paper-model2"], tmp_path, suite="default",
                                 scenarios=["30fps"], repeats=1, plots=False)  # fmt: skip
    res = report["results"]["paper-model2"]["30fps"]
    assert res["applicable"] is False and "60 fps" in res["reason"]
    assert report["results"]["multibody"]["30fps"]["applicable"] is True
    assert "| paper-model2 | learned | n/a | n/a |" in bench.render_leaderboard(report)


def test_quick_suite_from_a_fresh_folder(tmp_path):
    """The README's command, end to end (about 10-20 s on one core)."""
    out = tmp_path / "bench"
    assert main(["benchmark", "--sensor", "multibody", "--sensor", "multibody-cal",
                 "--suite", "quick", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "leaderboard.json").read_text())
    assert [s["name"] for s in report["suite"]["scenarios"]] == list(bench.QUICK)
    summary = report["summary"]
    assert summary["oracle"]["mean_worst_nrmse_pct"] < 0.05
    # The self-calibration helps most under a Table 3 camera draw.
    cam = report["results"]
    assert cam["multibody-cal"]["cam-1"]["worst_nrmse_pct"] < cam["multibody"]["cam-1"][
        "worst_nrmse_pct"]  # fmt: skip
    # A forces figure per scenario, a reliability diagram per sensor with a std.
    assert sorted(report["figures"]) == sorted(
        [f"forces_{n}.png" for n in bench.QUICK]
        + [f"reliability_{s}.png" for s in ("multibody", "multibody-cal")]
    )
