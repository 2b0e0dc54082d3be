"""Every built-in sensor, on both mechanisms, against the sensor contract
(:mod:`vsensor_env.sensors.checks`, scikit-learn's parametrize_with_checks style)."""

from __future__ import annotations

import pytest

from vsensor_env.datasets.generation import generate
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.slider_crank import SliderCrankMechanism
from vsensor_env.sensors.checks import SENSOR_CHECKS
from vsensor_env.sensors.registry import available_sensors, make_sensor

MECHANISMS = {"four-bar": FourBarMechanism(), "slider-crank": SliderCrankMechanism()}
#: Another linkage of each type: what the mismatch check offers the sensor.
OTHERS = {"four-bar": SliderCrankMechanism(), "slider-crank": FourBarMechanism()}
#: Trained on a four-bar's data: refused, with a one-line error, for a slider-crank
#: (structured retargets: its physics head takes any linkage).
FOUR_BAR_ONLY = {"paper-model2"}
NAMES = [entry.name for entry in available_sensors()]


@pytest.fixture(scope="module")
def runs():
    # A short Dataset-3-like episode per mechanism (Table 5 camera error, 2 px noise).
    return {k: generate(3, seed=1, seconds=3.5, mechanism=m, progress=False)
            for k, m in MECHANISMS.items()}  # fmt: skip


@pytest.fixture(scope="module")
def sensors():
    cache = {}

    def get(name, linkage):
        if (name, linkage) not in cache:
            cache[name, linkage] = make_sensor(name, mechanism=MECHANISMS[linkage])
        return cache[name, linkage]

    return get


@pytest.mark.parametrize("check", SENSOR_CHECKS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("linkage", sorted(MECHANISMS))
@pytest.mark.parametrize("name", NAMES)
def test_builtin_sensor_contract(name, linkage, check, runs, sensors, tmp_path):
    if linkage != "four-bar" and name in FOUR_BAR_ONLY:
        with pytest.raises(ValueError, match=r"four-bar.*slider-crank|slider-crank.*four-bar"):
            make_sensor(name, mechanism=MECHANISMS[linkage])
        return
    check(sensors(name, linkage), runs[linkage], other=OTHERS[linkage], tmp_path=tmp_path)
