"""One flag vocabulary over the whole argparse tree (every command and every ``perf`` target):
one spelling per meaning, and every old spelling a hidden alias that warns."""

from __future__ import annotations

import argparse
import importlib
import re
from collections import defaultdict

import pytest

from vsensor_env.cli import build_parser, main
from vsensor_env.commands._io import _DeprecatedOption
from vsensor_env.commands.perf import TARGETS


def _parsers() -> dict[str, argparse.ArgumentParser]:
    """Every listed command's parser, and each perf target's (they parse their own options)."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    listed = {a.dest for a in sub._choices_actions}
    parsers = {name: p for name, p in sub.choices.items() if name in listed}
    for target, module in TARGETS.items():
        parsers[f"perf {target}"] = importlib.import_module(module).build_parser()
    return parsers


def _visible(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        a
        for a in parser._actions
        if a.option_strings and a.help != argparse.SUPPRESS and a.dest != "help"
    ]


def test_one_spelling_per_option_and_per_meaning() -> None:
    spellings, meanings = defaultdict(set), defaultdict(set)
    for name, parser in _parsers().items():
        for action in _visible(parser):
            assert len(action.option_strings) == 1, (name, action.option_strings)
            (flag,) = action.option_strings
            spellings[action.dest].add(flag)
            meanings[flag].add(action.dest)
    two_spellings = {dest: flags for dest, flags in spellings.items() if len(flags) > 1}
    two_meanings = {flag: dests for flag, dests in meanings.items() if len(dests) > 1}
    assert not two_spellings and not two_meanings, (two_spellings, two_meanings)
    # The words the issue found twice: only the first of each pair is shown anywhere.
    for new, old in [("--workers", "--jobs"), ("--num-envs", "--n-envs"),
                     ("--frame-rate", "--fps"), ("--sensor", "--estimator"),
                     ("--quiet", "--no-progress"), ("--time-budget", "--timeout"),
                     ("--marker-type", "--markers"), ("--data", "--train-data"),
                     ("--max-epochs", "--train-epochs"), ("--pruner", "--no-prune")]:  # fmt: skip
        assert new in meanings and old not in meanings, (new, old)


def test_model_is_a_zoo_model_and_sensor_a_sensor() -> None:
    for name, parser in _parsers().items():
        flags = {a.option_strings[0]: a for a in _visible(parser)}
        if "--model" in flags:
            assert name in ("train", "tune"), name  # a zoo model: mlp, cnn1d, gru, ...
            assert "--sensor" not in flags
    # bench video/track/evaluate: --model is the old spelling of --sensor, hidden and warning.


def test_perf_targets_write_figures_with_out() -> None:
    written = [n for n, p in _parsers().items() if any(a.dest == "out" for a in _visible(p))]
    assert {"perf physics", "perf analytic", "perf env", "perf sensors", "perf tune",
            "perf zoo"} <= set(written)  # fmt: skip
    assert all(a.dest != "json" for p in _parsers().values() for a in _visible(p) if a.nargs != 0)


#: Hidden options that are not old spellings, and why.
HIDDEN_ON_PURPOSE = {
    ("reproduce", "--smoke"): "a profile of seconds for the tests, not results to read",
}


def test_every_hidden_option_is_an_old_spelling_that_warns(capsys) -> None:
    checked = 0
    for name, parser in _parsers().items():
        visible = {a.option_strings[0]: a.dest for a in _visible(parser)}
        for action in parser._actions:
            if not action.option_strings or action.help != argparse.SUPPRESS:
                continue
            if (name, action.option_strings[0]) in HIDDEN_ON_PURPOSE:
                continue
            assert isinstance(action, _DeprecatedOption), (name, action.option_strings)
            new = action.new.split()[0]  # --no-prune: --pruner none
            assert visible.get(new) == action.dest, (name, action.option_strings)
            namespace = argparse.Namespace()
            value = None if action.nargs == 0 else "4"
            action(parser, namespace, value, action.option_strings[0])
            assert getattr(namespace, action.dest) == (action.const if value is None else "4")
            err = capsys.readouterr().err
            assert f"warning: {action.option_strings[0]} is deprecated; use {action.new}" in err
            checked += 1
    assert checked >= 14


def test_old_spellings_parse_like_the_new_ones(capsys) -> None:
    from vsensor_env.benchmarks import physics, zoo

    parser = build_parser()
    old = parser.parse_args(
        ["tune", "--model", "mlp", "--data", "d.npz", "--out", "b.json", "--timeout", "60"]
    )
    new = parser.parse_args(
        ["tune", "--model", "mlp", "--data", "d.npz", "--out", "b.json", "--time-budget", "60"]
    )
    assert vars(old) == vars(new) and new.time_budget == 60.0
    tune = ["tune", "--model", "mlp", "--data", "d.npz", "--out", "b.json"]
    assert vars(parser.parse_args([*tune, "--no-prune"])) == vars(
        parser.parse_args([*tune, "--pruner", "none"])
    )
    old = parser.parse_args(["track", "v.mp4", "--sensor", "kalman", "--out", "f.csv",
                             "--markers", "aruco", "--fps", "30"])  # fmt: skip
    new = parser.parse_args(["track", "v.mp4", "--sensor", "kalman", "--out", "f.csv",
                             "--marker-type", "aruco", "--frame-rate", "30"])  # fmt: skip
    assert vars(old) == vars(new) and new.frame_rate == 30.0
    assert physics.build_parser().parse_args(["--json", "f.json"]).out == "f.json"
    args = zoo.build_parser().parse_args(["--train-data", "d.npz", "--train-epochs", "5"])
    assert (args.data, args.max_epochs) == ("d.npz", 5)
    err = capsys.readouterr().err
    old_flags = ("--no-prune", "--timeout", "--markers", "--fps", "--json", "--train-data",
                 "--train-epochs")  # fmt: skip
    for flag in old_flags:
        assert f"{flag} is deprecated" in err, flag


def test_bench_is_the_old_name_of_perf(tmp_path, monkeypatch, capsys) -> None:
    from vsensor_env.commands import perf

    (tmp_path / "probe_target.py").write_text("def main(argv):\n    print(argv)\n    return 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(perf.TARGETS, "probe", "probe_target")
    assert main(["perf", "probe", "--repeats", "1"]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == "['--repeats', '1']" and captured.err == ""
    assert main(["bench", "probe", "--repeats", "1"]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == "['--repeats', '1']"
    assert "warning: bench is deprecated; use vsensor perf" in captured.err
    assert not re.search(r"\bbench\b", build_parser().format_help())  # not listed


@pytest.mark.parametrize("command", ["train", "tune", "evaluate"])
def test_data_given_a_dataset_number_says_how_to_make_the_file(
    tmp_path, monkeypatch, capsys, command
):
    """--data is a file; --dataset (generate) the paper's number: --data 2 says so."""
    extra = {"train": ["--out", str(tmp_path / "m.pt")],
             "tune": ["--model", "mlp", "--out", str(tmp_path / "b.json")],
             "evaluate": ["--sensor", "multibody"]}[command]  # fmt: skip
    monkeypatch.chdir(tmp_path)  # where no file "2" exists
    assert main([command, "--data", "2", *extra]) == 2
    err = capsys.readouterr().err
    assert "--data takes a dataset file: make Dataset 2 with vsensor generate --dataset 2" in err


def test_perf_out_is_never_overwritten_without_force(tmp_path, capsys) -> None:
    """As every command's --out: checked before the work, replaced only with --force."""
    existing = tmp_path / "figures.json"
    existing.write_text("{}")
    for target in ("physics", "analytic", "env", "sensors", "tune", "zoo"):
        assert main(["perf", target, "--out", str(existing)]) == 2, target
        assert "exists; pass --force to overwrite it" in capsys.readouterr().err, target
    assert main(["perf", "physics", "--out", str(tmp_path / "no" / "f.json")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert existing.read_text() == "{}"
