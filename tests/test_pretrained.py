"""The pretrained sensors shipped inside the package load and work."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env import datasets
from vsensor_env.evaluation.metrics import force_metrics
from vsensor_env.sensors import available_sensors, make_sensor


def test_shipped_paper_model2_loads_and_estimates_dataset3():
    entry = {e.name: e for e in available_sensors()}["paper-model2"]
    assert entry.kind == "learned" and entry.path.is_file()
    assert entry.path.stat().st_size < 1_000_000  # small enough to ship
    sensor = make_sensor("paper-model2")
    assert sensor.window == 5 and not sensor.steps  # the paper's protocol: no preprocessing
    data = datasets.generate(3, progress=False)
    pred = sensor.predict_dataset(data)
    assert np.isnan(pred[:4]).all() and np.isfinite(pred[4:]).all()
    nrmse = [force_metrics(data["reactions"][4:], pred[4:])[f]["nrmse_pct"] for f in
             ("F_xA", "F_yA", "F_xB", "F_yB")]  # fmt: skip
    assert max(nrmse) < 3.0, nrmse  # Model 2 on Dataset 3: about 2 % (README)
    with pytest.raises(ValueError, match="60 fps"):
        make_sensor("paper-model2", frame_rate=30.0)
