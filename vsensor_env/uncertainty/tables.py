"""The paper's uncertainty tables: Table 3 (training distributions) and Table 5 (test values).

Thirteen sources (paper section 2.3): the camera position ``dXc, dYc, dZc`` [mm], roll
``droll`` [deg] and target ``dXt, dZt`` [mm]; the detected-centroid offsets ``du1 .. dv3`` [px]
of P0, P1, P2; and the error ``dL`` [mm] of the crank length used by the px -> mm calibration.
"""

from __future__ import annotations

from typing import Any

from vsensor_env.uncertainty.specs import Fixed, Gaussian

__all__ = [
    "CENTROID_OFFSETS",
    "POSE_OFFSETS",
    "TABLE3",
    "TABLE5",
    "paper_test_kwargs",
]

#: Names of the camera-pose deviations, in draw order: mm, mm, mm, deg, mm, mm.
POSE_OFFSETS = ("dXc", "dYc", "dZc", "droll", "dXt", "dZt")
#: Names of the centroid offsets [px], in draw order ((3, 2) row-major: P0, P1, P2 x du, dv).
CENTROID_OFFSETS = ("du1", "dv1", "du2", "dv2", "du3", "dv3")

#: Table 3 (paper): the distributions of the thirteen sources for Dataset 2. Camera offsets and
#: dL in mm, roll in degrees, centroids in px. ``centroid`` applies to all six coordinates.
TABLE3: dict[str, Gaussian] = {
    "dXc": Gaussian(1000.0),
    "dYc": Gaussian(1000.0),
    "dZc": Gaussian(1000.0),
    "droll": Gaussian(5.0),
    "dXt": Gaussian(200.0),
    "dZt": Gaussian(200.0),
    "centroid": Gaussian(2.0),
    "delta_L_mm": Gaussian(0.5),
}

#: Table 5 (paper): the values sampled for the test dataset (mm, deg). The paper gives no
#: centroid values; its test data draws them per frame (Table 3's 2 px std).
TABLE5: dict[str, float] = {
    "dXc": -809.8,
    "dYc": -388.9,
    "dZc": 915.1,
    "dXt": 76.8,
    "dZt": -281.3,
    "droll": 4.6,
    "delta_L_mm": -0.34,
}

#: Per-source constants mixed with the reset seed: every source has its own stream.


def paper_test_kwargs() -> dict[str, Any]:
    """Keyword arguments of :class:`MeasurementUncertainty` for Table 5 (fixed values)."""
    return {**{k: Fixed(v) for k, v in TABLE5.items()}, "centroid": TABLE3["centroid"]}
