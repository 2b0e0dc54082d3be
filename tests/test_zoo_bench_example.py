"""The zoo benchmark and the training example run (tiny settings) and print their figures."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from vsensor_env.benchmarks import zoo as bench

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


def test_bench_prints_latency_and_throughput(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench.json"
    assert (
        bench.main(["--repeats", "30", "--rounds", "1", "--batch", "512", "--json", str(out)]) == 0
    )
    text = capsys.readouterr().out
    assert "p50 us" in text and "samples/s" in text and "target p50 <= 100 us" in text
    res = json.loads(out.read_text())
    for key in ("mlp/predict_one (numpy)", "gru/stream_step (numpy)", "cnn1d/predict (torch)"):
        assert 0 < res[key]["p50_us"] <= res[key]["p99_us"]
    assert res["mlp/throughput_sps"] > 0


def test_bench_times_a_gru_epoch_on_windows_and_on_whole_runs(tmp_path: Path, capsys) -> None:
    from vsensor_env import datasets

    path = tmp_path / "d2.npz"
    d = datasets.generate(2, seed=0, seconds=8.0, episode_seconds=4.0, physics="analytic",
                          progress=False)  # fmt: skip
    datasets.save(path, d)
    res = bench._gru_epoch(str(path), 1)
    text = capsys.readouterr().out
    assert "30-frame windows (422 windows)" in text and "whole runs (2 runs, TBPTT 30)" in text
    assert res["runs"] == 2 and res["windows_s"] > 0 and res["sequences_s"] > 0
    assert res["ratio"] == res["windows_s"] / res["sequences_s"]
