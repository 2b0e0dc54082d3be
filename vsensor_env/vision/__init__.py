"""What the camera sees: projection models, synthetic frames, HSV marker tracking, colours.

* :mod:`~vsensor_env.vision.camera`: orthographic (the paper's) and pinhole cameras, poses,
  the mechanism's placement in the world, the in-frame test;
* :mod:`~vsensor_env.vision.render`: frames of the linkage with coloured markers (OpenCV);
* :mod:`~vsensor_env.vision.tracking`: the HSV marker tracker;
* :mod:`~vsensor_env.vision.markers`: marker colour names, RGB and hues.

Rendering and tracking import OpenCV; import them from their modules.
"""

from __future__ import annotations

from vsensor_env.vision.camera import (
    STANDARD_POSE,
    CameraPose,
    OrthographicCamera,
    PinholeCamera,
    markers_visible,
    mechanism_to_world,
)

__all__ = [
    "STANDARD_POSE",
    "CameraPose",
    "OrthographicCamera",
    "PinholeCamera",
    "markers_visible",
    "mechanism_to_world",
]
