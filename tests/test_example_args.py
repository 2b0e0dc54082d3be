"""The examples' dataclass arguments (vsensor_env.apps.args): help from the field docs, and
--smoke never overriding a flag the user gave."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from vsensor_env.apps.args import field_docs, parse_dataclass_args


@dataclass
class Args:
    max_epochs: int = 200
    """epoch limit"""
    lr: float = 3e-3
    out: str = "runs/sensor.pt"
    """where to save the sensor
    file"""
    smoke: bool = False
    """tiny run for CI"""


SMOKE = {"max_epochs": 3, "out": "smoke.pt"}


def test_smoke_replaces_defaults_but_never_explicit_flags() -> None:
    assert parse_dataclass_args(Args, []) == Args()
    assert parse_dataclass_args(Args, ["--smoke"], smoke=SMOKE) == Args(3, 3e-3, "smoke.pt", True)
    got = parse_dataclass_args(Args, ["--smoke", "--max-epochs", "50"], smoke=SMOKE)
    assert got.max_epochs == 50 and got.out == "smoke.pt"  # explicit flag wins
    assert parse_dataclass_args(Args, ["--lr", "0.1"], smoke=SMOKE).max_epochs == 200


def test_help_keeps_the_field_docs(capsys) -> None:
    assert field_docs(Args) == {
        "max_epochs": "epoch limit",
        "out": "where to save the sensor file",
        "smoke": "tiny run for CI",
    }
    with pytest.raises(SystemExit):
        parse_dataclass_args(Args, ["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--max-epochs MAX_EPOCHS epoch limit (default: 200)" in out
    assert "--smoke tiny run for CI" in out


def test_bad_values_and_smoke_keys_are_refused(capsys) -> None:
    with pytest.raises(SystemExit):
        parse_dataclass_args(Args, ["--max-epochs", "many"])
    assert "invalid int value: 'many'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown fields: epochs"):
        parse_dataclass_args(Args, [], smoke={"epochs": 3})
