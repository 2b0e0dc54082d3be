"""``vsensor completion``: scripts generated from the parser, checked by the real shells."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from vsensor_env.cli import build_parser, main
from vsensor_env.commands.completion import completion_script


@pytest.fixture(scope="module")
def bash_script(tmp_path_factory):
    path = tmp_path_factory.mktemp("completion") / "vsensor.bash"
    path.write_text(completion_script(build_parser(), "bash"))
    return path


def _complete(script, *words: str) -> list[str]:
    """What real bash completes for ``vsensor WORDS`` (the last word is being typed)."""
    line = " ".join(("vsensor", *words))
    program = (
        f"source {script}\n"
        f"COMP_WORDS=(vsensor {' '.join(repr(w) for w in words)})\n"
        f"COMP_CWORD={len(words)}\nCOMP_LINE={line!r}\nCOMP_POINT={len(line)}\n"
        '_vsensor vsensor "${COMP_WORDS[COMP_CWORD]}" "${COMP_WORDS[COMP_CWORD-1]}"\n'
        'printf "%s\\n" "${COMPREPLY[@]}"\n'
    )
    out = subprocess.run(["bash", "--norc", "-c", program], capture_output=True, text=True,
                         check=True, timeout=30)  # fmt: skip
    return out.stdout.split()


def test_the_bash_script_is_valid_bash(bash_script) -> None:
    subprocess.run(["bash", "-n", str(bash_script)], check=True, timeout=30)


def test_bash_completes_commands_options_and_choices(bash_script) -> None:
    assert _complete(bash_script, "ca") == ["calibrate-camera", "calibrate-markers"]
    assert "benchmark" in _complete(bash_script, "") and "completion" in _complete(bash_script, "")
    assert _complete(bash_script, "track", "--sen") == ["--sensor"]
    assert _complete(bash_script, "generate", "--dataset", "") == ["1", "2", "3"]
    assert _complete(bash_script, "completion", "") == ["bash", "zsh", "fish"]
    assert "physics" in _complete(bash_script, "perf", "")
    assert _complete(bash_script, "perf", "physics", "") == []  # the target is given
    assert _complete(bash_script, "perf", "physics", "--ho") == ["--hours"]  # its options
    assert _complete(bash_script, "perf", "env", "--backend", "") == ["numpy", "torch"]
    assert _complete(bash_script, "perf", "--q") == ["--quiet"]
    assert _complete(bash_script, "be") == ["benchmark"]  # not the old name bench
    assert _complete(bash_script, "render", "--qu") == ["--quiet"]
    # Deprecated spellings are not offered; options are the command's own.
    assert _complete(bash_script, "generate", "--no-") == []
    assert _complete(bash_script, "track", "--model") == []  # hidden old --sensor
    assert "--marker-colors" not in _complete(bash_script, "generate", "--")


def test_the_command_prints_each_shell_script(capsys) -> None:
    for shell in ("bash", "zsh", "fish"):
        assert main(["completion", shell]) == 0
        text = capsys.readouterr().out
        assert "vsensor" in text and "calibrate-camera" in text, shell
    assert main(["completion", "bash"]) == 0
    assert capsys.readouterr().out == completion_script(build_parser(), "bash")


@pytest.mark.skipif(shutil.which("zsh") is None, reason="zsh is not installed")
def test_the_zsh_script_is_valid_zsh(tmp_path) -> None:
    path = tmp_path / "_vsensor"
    path.write_text(completion_script(build_parser(), "zsh"))
    subprocess.run(["zsh", "-n", str(path)], check=True, timeout=30)


@pytest.mark.skipif(shutil.which("fish") is None, reason="fish is not installed")
def test_the_fish_script_is_valid_fish(tmp_path) -> None:
    path = tmp_path / "vsensor.fish"
    path.write_text(completion_script(build_parser(), "fish"))
    subprocess.run(["fish", "--no-execute", str(path)], check=True, timeout=30)
