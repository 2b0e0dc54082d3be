"""Live: a camera on a running machine.

* :mod:`~vsensor_env.live.sources`: cameras, stream URLs, image folders, video files in real
  time, read on their own thread (latest frames win when processing falls behind);
* :mod:`~vsensor_env.live.stream`: :class:`LiveSensor`, forces frame by frame (the streaming
  API ``vsensor watch`` is built on);
* :mod:`~vsensor_env.live.outputs`: CSV and JSON lines flushed per frame, MQTT;
"""

from vsensor_env.live.sources import FrameGrabber, FrameSource, open_source
from vsensor_env.live.stream import Calibration, LiveFrame, LiveSensor

__all__ = [
    "Calibration",
    "FrameGrabber",
    "FrameSource",
    "LiveFrame",
    "LiveSensor",
    "open_source",
]
