"""One flag vocabulary across the CLI: --workers, --num-envs, --sensor, --quiet, --machine;
the old spellings still work and warn."""

from __future__ import annotations

import pytest

from vsensor_env.cli import build_parser, main

#: (old argv, new argv): both must parse to the same namespace
ALIASES = [
    (["reproduce", "--out", "r", "--jobs", "3"], ["reproduce", "--out", "r", "--workers", "3"]),
    (["generate", "--dataset", "1", "--out", "d.npz", "--no-progress"],
     ["generate", "--dataset", "1", "--out", "d.npz", "--quiet"]),
    (["track", "v.mp4", "--out", "f.csv", "--model", "kalman"],
     ["track", "v.mp4", "--out", "f.csv", "--sensor", "kalman"]),
    (["evaluate", "--data", "d.npz", "--estimator", "kalman"],
     ["evaluate", "--data", "d.npz", "--sensor", "kalman"]),
]  # fmt: skip


@pytest.mark.parametrize(("old", "new"), ALIASES, ids=[a[0][0] for a in ALIASES])
def test_old_spellings_do_the_same_and_warn(old, new, capsys) -> None:
    parser = build_parser()
    assert vars(parser.parse_args(old)) == vars(parser.parse_args(new))
    err = capsys.readouterr().err
    flag = next(a for a in old if a.startswith("--") and a not in new)
    assert f"warning: {flag} is deprecated; use " in err


def test_bench_targets_speak_the_same_words(capsys) -> None:
    from vsensor_env.benchmarks import rl, video

    assert rl.build_parser().parse_args(["--n-envs", "4"]).num_envs == 4
    assert video.build_parser().parse_args(["--model", "kalman"]).sensor == "kalman"
    assert "is deprecated; use --num-envs" in capsys.readouterr().err


def test_check_takes_the_machine_like_every_other_command(tmp_path, capsys) -> None:
    path = tmp_path / "m.toml"
    assert main(["init", "--out", str(path)]) == 0
    assert main(["check", "--machine", str(path), "--json"]) == 0
    assert '"grashof' in capsys.readouterr().out.lower()
    assert main(["check"]) == 2  # neither: a one-line error
    assert "give the machine file once" in capsys.readouterr().err


def test_help_texts_are_plain_text_and_keep_line_continuations() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "train" in a.choices)
    for name, command in sub.choices.items():
        text = command.format_help()
        assert "``" not in text and ":class:`" not in text and ":func:`" not in text, name
    train = sub.choices["train"].format_help()
    assert "--preprocess self-calibrate \\\n        --set n_neurons=64" in train
